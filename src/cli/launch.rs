//! `gbar launch FILE [NAME:=VALUE …]`: run a ROS 2 YAML launch file without a ROS 2
//! installation. Supported (the part of the format gbar's launch files use):
//!
//! ```yaml
//! launch:
//! - arg: {name: config, default: "$(dirname)/paper-walls.toml"}
//! - executable:
//!     cmd: gbar estimator --config $(var config)
//!     name: estimator          # the prefix of its output lines
//!     args: "--json"           # appended to cmd
//!     cwd: /some/dir
//!     env: [{name: RUST_LOG, value: info}]
//! ```
//!
//! Substitutions: `$(var NAME)`, `$(env NAME)`, `$(env NAME DEFAULT)`, `$(dirname)` (the launch
//! file's directory). A command starting with `gbar` runs this very binary. Each output line is
//! prefixed with `[name]`. Ctrl-C or SIGTERM stops every process (SIGTERM, then SIGKILL after
//! 10 s); when one exits with a failure the others are stopped and the launch fails.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use anyhow::{Context, anyhow, bail};
use serde_yaml_ng::Value;

use super::{Failure, bad_input};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// A ROS 2 launch file in the YAML format, e.g. launch_configs/live-demo.launch.yaml.
    file: PathBuf,
    /// Launch arguments, `NAME:=VALUE` (as with `ros2 launch`).
    arguments: Vec<String>,
}

/// One process to start.
#[derive(Debug, Clone, PartialEq)]
pub struct Process {
    pub name: String,
    pub argv: Vec<String>,
    pub cwd: Option<PathBuf>,
    pub env: Vec<(String, String)>,
}

/// Parse a launch file's text into the processes it starts. `dirname` is the file's directory,
/// `given` the command-line arguments.
pub fn parse(text: &str, dirname: &Path, given: &BTreeMap<String, String>) -> anyhow::Result<Vec<Process>> {
    let doc: Value = serde_yaml_ng::from_str(text).context("not valid YAML")?;
    let actions = doc
        .get("launch")
        .and_then(Value::as_sequence)
        .ok_or_else(|| anyhow!("expected a top-level `launch:` list"))?;
    let mut vars: BTreeMap<String, String> = BTreeMap::new();
    let mut declared = Vec::new();
    let mut out = Vec::new();
    for (i, action) in actions.iter().enumerate() {
        let at = |what: &str| format!("launch[{i}] ({what})");
        let map = action
            .as_mapping()
            .filter(|m| m.len() == 1)
            .ok_or_else(|| anyhow!("launch[{i}]: expected one action such as `executable:` or `arg:`"))?;
        let (kind, body) = map.iter().next().expect("one entry");
        let kind = kind.as_str().unwrap_or("");
        match kind {
            "arg" => {
                let name = str_field(body, "name").with_context(|| at("arg"))?;
                declared.push(name.clone());
                let value = match given.get(&name) {
                    Some(v) => v.clone(),
                    None => match body.get("default") {
                        Some(d) => substitute(&scalar(d).with_context(|| at("arg default"))?, &vars, dirname)
                            .with_context(|| at("arg default"))?,
                        None => bail!(
                            "{}: argument `{name}` has no default; give it as {name}:=VALUE",
                            at("arg")
                        ),
                    },
                };
                vars.insert(name, value);
            }
            "executable" => {
                let cmd = substitute(
                    &str_field(body, "cmd").with_context(|| at("executable"))?,
                    &vars,
                    dirname,
                )
                .with_context(|| at("executable cmd"))?;
                let mut argv = shlex::split(&cmd)
                    .ok_or_else(|| anyhow!("{}: unbalanced quotes in `{cmd}`", at("executable cmd")))?;
                if let Some(a) = body.get("args") {
                    let a = substitute(&scalar(a)?, &vars, dirname).with_context(|| at("executable args"))?;
                    argv.extend(shlex::split(&a).ok_or_else(|| anyhow!("{}: unbalanced quotes", at("args")))?);
                }
                if argv.is_empty() {
                    bail!("{}: empty command", at("executable"));
                }
                let name = match body.get("name") {
                    Some(n) => substitute(&scalar(n)?, &vars, dirname)?,
                    None => Path::new(&argv[0])
                        .file_name()
                        .map_or("process".into(), |n| n.to_string_lossy().into_owned()),
                };
                let cwd = match body.get("cwd") {
                    Some(c) => Some(PathBuf::from(substitute(&scalar(c)?, &vars, dirname)?)),
                    None => None,
                };
                let mut env = Vec::new();
                if let Some(list) = body.get("env") {
                    for e in list
                        .as_sequence()
                        .ok_or_else(|| anyhow!("{}: `env` must be a list of {{name, value}}", at("executable")))?
                    {
                        env.push((
                            str_field(e, "name").with_context(|| at("env"))?,
                            substitute(&str_field(e, "value").with_context(|| at("env"))?, &vars, dirname)?,
                        ));
                    }
                }
                if out.iter().any(|p: &Process| p.name == name) {
                    bail!("{}: two processes are named `{name}`", at("executable"));
                }
                out.push(Process { name, argv, cwd, env });
            }
            "node" | "include" | "group" | "let" | "set_env" => bail!(
                "{}: `{kind}` actions need a ROS 2 installation (`ros2 launch`); gbar launch runs `executable` and `arg`",
                at(kind)
            ),
            other => bail!("launch[{i}]: unknown action `{other}`"),
        }
    }
    for k in given.keys() {
        if !declared.contains(k) {
            bail!(
                "launch argument `{k}` is not declared by the file (declared: {})",
                declared.join(", ")
            );
        }
    }
    if out.is_empty() {
        bail!("the launch file starts no process");
    }
    Ok(out)
}

fn scalar(v: &Value) -> anyhow::Result<String> {
    match v {
        Value::String(s) => Ok(s.clone()),
        Value::Number(n) => Ok(n.to_string()),
        Value::Bool(b) => Ok(b.to_string()),
        _ => bail!("expected a string, found {v:?}"),
    }
}

fn str_field(v: &Value, key: &str) -> anyhow::Result<String> {
    scalar(v.get(key).ok_or_else(|| anyhow!("missing `{key}`"))?).with_context(|| format!("`{key}`"))
}

/// Expand `$(var X)`, `$(env X [default])`, `$(dirname)`.
pub fn substitute(s: &str, vars: &BTreeMap<String, String>, dirname: &Path) -> anyhow::Result<String> {
    let mut out = String::new();
    let mut rest = s;
    while let Some(start) = rest.find("$(") {
        out.push_str(&rest[..start]);
        let end = rest[start..]
            .find(')')
            .ok_or_else(|| anyhow!("unclosed substitution in `{s}`"))?
            + start;
        let inner: Vec<&str> = rest[start + 2..end].split_whitespace().collect();
        match inner.as_slice() {
            ["var", name] => out.push_str(
                vars.get(*name)
                    .ok_or_else(|| anyhow!("`$(var {name})`: no argument `{name}` declared before"))?,
            ),
            ["env", name] => {
                out.push_str(&std::env::var(name).map_err(|_| anyhow!("`$(env {name})`: the variable is not set"))?)
            }
            ["env", name, default @ ..] => out.push_str(&std::env::var(name).unwrap_or_else(|_| default.join(" "))),
            ["dirname"] => out.push_str(&dirname.to_string_lossy()),
            _ => bail!(
                "unsupported substitution `{}` (supported: var, env, dirname)",
                &rest[start..=end]
            ),
        }
        rest = &rest[end + 1..];
    }
    out.push_str(rest);
    Ok(out)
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
    let processes =
        parse(&text, &dirname, &given).map_err(|e| bad_input(e.context(format!("{}", a.file.display()))))?;
    let code = supervise(&processes)?;
    if code == 0 {
        Ok(())
    } else {
        Err(Failure {
            code,
            error: anyhow!("a launched process failed"),
        })
    }
}

/// Start every process, relay their output with prefixes, and stop them all on a signal or when
/// one fails. Returns the exit code of the launch.
fn supervise(processes: &[Process]) -> anyhow::Result<i32> {
    let stop = super::interrupt_flag();
    let me = std::env::current_exe().context("cannot find the gbar executable")?;
    let width = processes.iter().map(|p| p.name.len()).max().unwrap_or(0);
    let mut children: Vec<(String, Child)> = Vec::new();
    let mut relays = Vec::new();
    for p in processes {
        let program = if p.argv[0] == "gbar" {
            me.clone()
        } else {
            PathBuf::from(&p.argv[0])
        };
        let mut cmd = Command::new(&program);
        cmd.args(&p.argv[1..])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        if let Some(c) = &p.cwd {
            cmd.current_dir(c);
        }
        for (k, v) in &p.env {
            cmd.env(k, v);
        }
        let mut child = match cmd.spawn() {
            Ok(c) => c,
            Err(e) => {
                eprintln!("[launch] cannot start {} ({}): {e}", p.name, program.display());
                stop_all(&mut children);
                return Ok(1);
            }
        };
        let tag = format!("[{:width$}]", p.name);
        let out = child.stdout.take().expect("piped");
        let err = child.stderr.take().expect("piped");
        relays.push(relay(out, tag.clone(), false));
        relays.push(relay(err, tag, true));
        eprintln!("[launch] started {} (pid {})", p.name, child.id());
        children.push((p.name.clone(), child));
    }
    let mut code = 0;
    let mut running: Vec<bool> = vec![true; children.len()];
    while running.iter().any(|r| *r) {
        if stop.load(Ordering::Relaxed) {
            eprintln!("[launch] stopping every process");
            stop_all(&mut children);
            for (i, (name, child)) in children.iter_mut().enumerate() {
                if running[i]
                    && let Ok(Some(status)) = child.try_wait()
                {
                    eprintln!("[launch] {name} stopped ({status})");
                }
            }
            break;
        }
        let mut failed = None;
        for (i, (name, child)) in children.iter_mut().enumerate() {
            if !running[i] {
                continue;
            }
            if let Some(status) = child.try_wait()? {
                running[i] = false;
                if status.success() {
                    eprintln!("[launch] {name} finished");
                } else {
                    eprintln!("[launch] {name} failed ({status}); stopping the others");
                    failed = Some(i);
                }
            }
        }
        if failed.is_some() {
            code = 1;
            stop_all(&mut children);
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    for r in relays {
        let _ = r.join();
    }
    Ok(code)
}

/// Copy lines from a child's pipe to ours, prefixed.
fn relay(pipe: impl std::io::Read + Send + 'static, tag: String, to_stderr: bool) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        for line in BufReader::new(pipe).lines() {
            let Ok(line) = line else { break };
            if to_stderr {
                let _ = writeln!(std::io::stderr().lock(), "{tag} {line}");
            } else {
                let mut o = std::io::stdout().lock();
                let _ = writeln!(o, "{tag} {line}");
                let _ = o.flush();
            }
        }
    })
}

/// SIGTERM every running child, then SIGKILL those still alive after 10 s.
fn stop_all(children: &mut [(String, Child)]) {
    for (_, c) in children.iter_mut() {
        if c.try_wait().ok().flatten().is_none() {
            unsafe {
                libc::kill(c.id() as libc::pid_t, libc::SIGTERM);
            }
        }
    }
    let deadline = Instant::now() + Duration::from_secs(10);
    for (name, c) in children.iter_mut() {
        loop {
            match c.try_wait() {
                Ok(Some(_)) | Err(_) => break,
                Ok(None) if Instant::now() > deadline => {
                    eprintln!("[launch] {name} ignored SIGTERM for 10 s: killing it");
                    let _ = c.kill();
                    let _ = c.wait();
                    break;
                }
                Ok(None) => std::thread::sleep(Duration::from_millis(20)),
            }
        }
    }
}
