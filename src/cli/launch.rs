//! `gbar launch FILE [NAME:=VALUE …]`: the flags; the launch file's format and the supervisor
//! are in the `gbar-launch` crate.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, anyhow};
use gbar_launch::{parse_launch, supervise};

use super::{Failure, bad_input};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// A ROS 2 launch file in the YAML format, e.g. launch_configs/live-demo.launch.yaml.
    file: PathBuf,
    /// Launch arguments, `NAME:=VALUE` (as with `ros2 launch`).
    arguments: Vec<String>,
    /// Give the launch's terminal (keyboard and screen) to the process of this name, e.g. the
    /// monitor of the live demo; the others' screen output then goes to the launch's log. Not
    /// in the launch file, which stays the one ROS 2's launch runs (`emulate_tty` is its pty).
    #[arg(long, value_name = "NAME")]
    terminal: Option<String>,
}

pub fn run(a: Args) -> Result<(), Failure> {
    let text = std::fs::read_to_string(&a.file).with_context(|| format!("cannot read {}", a.file.display()))?;
    let mut given = BTreeMap::new();
    for arg in &a.arguments {
        let (k, v) = arg
            .split_once(":=")
            .ok_or_else(|| bad_input(anyhow!("launch argument `{arg}`: expected NAME:=VALUE")))?;
        given.insert(k.to_string(), v.to_string());
    }
    let dirname = a
        .file
        .canonicalize()
        .ok()
        .and_then(|p| p.parent().map(Path::to_path_buf))
        .unwrap_or_else(|| PathBuf::from("."));
    let launch =
        parse_launch(&text, &dirname, &given).map_err(|e| bad_input(e.context(format!("{}", a.file.display()))))?;
    // ROS 2's launch takes arguments the file does not declare (as launch configurations):
    // taken, and said, since a misspelt one then changes nothing.
    for k in &launch.undeclared {
        eprintln!(
            "[launch] warning: argument `{k}` is not declared by {} (it declares {}); ignored",
            a.file.display(),
            if launch.declared.is_empty() {
                "none".to_string()
            } else {
                launch.declared.join(", ")
            }
        );
    }
    let processes = launch.processes;
    if let Some(name) = &a.terminal {
        let same: Vec<&str> = processes
            .iter()
            .filter(|p| &p.name == name)
            .map(|p| p.final_name.as_str())
            .collect();
        if same.len() > 1 {
            return Err(bad_input(anyhow!(
                "--terminal {name}: {} processes are named {name} ({}): give one of those",
                same.len(),
                same.join(", ")
            )));
        }
    }
    let terminal = match &a.terminal {
        None => None,
        Some(name) => Some(
            processes
                .iter()
                .position(|p| &p.name == name || &p.final_name == name)
                .ok_or_else(|| {
                    let names: Vec<&str> = processes.iter().map(|p| p.name.as_str()).collect();
                    bad_input(anyhow!(
                        "--terminal {name}: {} starts no process of that name (it starts {})",
                        a.file.display(),
                        names.join(", ")
                    ))
                })?,
        ),
    };
    let me = std::env::current_exe().context("cannot find the gbar executable")?;
    let code = supervise(&processes, &me, super::interrupt_flag(), terminal)?;
    if code == 0 {
        Ok(())
    } else {
        Err(Failure {
            code,
            error: anyhow!("a launched process failed"),
        })
    }
}
