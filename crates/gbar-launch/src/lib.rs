//! The launch files of `gbar launch FILE [NAME:=VALUE …]`: a ROS 2 YAML launch file parsed
//! ([`parse`], [`substitute`]) and its processes supervised ([`supervise`]) without a ROS 2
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
//!     output: screen           # screen (default) | log | both, as in ROS 2
//!     emulate_tty: true        # see below
//!     on_exit: shutdown        # when it exits, stop the others and end the launch
//! ```
//!
//! Substitutions: `$(var NAME)`, `$(env NAME)`, `$(env NAME DEFAULT)`, `$(dirname)` (the launch
//! file's directory). A command starting with `gbar` runs this very binary. Each output line is
//! prefixed with `[name]` on the screen; with `output: log` (or `both`) it goes to
//! `LOG_DIR/gbar-launch-<time>-<pid>/<name>.log`, LOG_DIR being `$ROS_LOG_DIR`, else
//! `$ROS_HOME/log`, else `~/.ros/log` (ROS 2's rule). Ctrl-C or SIGTERM stops every process
//! (SIGTERM, then SIGKILL after 10 s); when one exits with a failure the others are stopped and
//! the launch fails.
//!
//! `emulate_tty: true` is read as: this process needs the terminal. When the launch runs in a
//! terminal, the process gets it as it is (standard input, output and error, unprefixed: the
//! way `gbar monitor` runs inside the live demo); at most one process may ask for it. Without a
//! terminal it runs like the others.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, anyhow, bail};
use serde_yaml_ng::Value;

/// One process to start.
#[derive(Debug, Clone, PartialEq)]
pub struct Process {
    pub name: String,
    pub argv: Vec<String>,
    pub cwd: Option<PathBuf>,
    pub env: Vec<(String, String)>,
    pub output: Output,
    /// `emulate_tty: true`: the process gets the launch's terminal.
    pub terminal: bool,
    /// `on_exit: shutdown`: its exit ends the launch.
    pub shutdown_on_exit: bool,
}

/// Where a process's output goes (ROS 2's `output`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Output {
    Screen,
    Log,
    Both,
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
            "executable" => out.push(parse_executable(body, &at, &vars, dirname, &out)?),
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

/// One `executable:` action: its command (with `args`) split as a shell would, name, cwd, env,
/// output, terminal and exit policy. `at` names the action in errors; `earlier` are the
/// processes before it (names are unique, one process at most has the terminal).
fn parse_executable(
    body: &Value,
    at: &dyn Fn(&str) -> String,
    vars: &BTreeMap<String, String>,
    dirname: &Path,
    earlier: &[Process],
) -> anyhow::Result<Process> {
    let cmd = substitute(
        &str_field(body, "cmd").with_context(|| at("executable"))?,
        vars,
        dirname,
    )
    .with_context(|| at("executable cmd"))?;
    let mut argv =
        shlex::split(&cmd).ok_or_else(|| anyhow!("{}: unbalanced quotes in `{cmd}`", at("executable cmd")))?;
    if let Some(a) = body.get("args") {
        let a = substitute(&scalar(a)?, vars, dirname).with_context(|| at("executable args"))?;
        argv.extend(shlex::split(&a).ok_or_else(|| anyhow!("{}: unbalanced quotes", at("args")))?);
    }
    if argv.is_empty() {
        bail!("{}: empty command", at("executable"));
    }
    let name = match body.get("name") {
        Some(n) => substitute(&scalar(n)?, vars, dirname)?,
        None => Path::new(&argv[0])
            .file_name()
            .map_or("process".into(), |n| n.to_string_lossy().into_owned()),
    };
    let cwd = match body.get("cwd") {
        Some(c) => Some(PathBuf::from(substitute(&scalar(c)?, vars, dirname)?)),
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
                substitute(&str_field(e, "value").with_context(|| at("env"))?, vars, dirname)?,
            ));
        }
    }
    if earlier.iter().any(|p: &Process| p.name == name) {
        bail!("{}: two processes are named `{name}`", at("executable"));
    }
    let output = match body.get("output").map(scalar).transpose()?.as_deref() {
        None | Some("screen") => Output::Screen,
        Some("log") => Output::Log,
        Some("both") => Output::Both,
        Some(o) => bail!("{}: `output: {o}`: expected screen, log or both", at("executable")),
    };
    let flag = |key: &str| -> anyhow::Result<bool> {
        match body.get(key).map(scalar).transpose()?.as_deref() {
            None | Some("false") | Some("False") => Ok(false),
            Some("true") | Some("True") => Ok(true),
            Some(o) => bail!("{}: `{key}: {o}`: expected true or false", at("executable")),
        }
    };
    let terminal = flag("emulate_tty")?;
    let shutdown_on_exit = match body.get("on_exit").map(scalar).transpose()?.as_deref() {
        None => false,
        Some("shutdown") => true,
        Some(o) => bail!(
            "{}: `on_exit: {o}`: gbar launch supports `on_exit: shutdown` only",
            at("executable")
        ),
    };
    if terminal && earlier.iter().any(|p: &Process| p.terminal) {
        bail!(
            "{}: only one process can have the terminal (emulate_tty)",
            at("executable")
        );
    }
    Ok(Process {
        name,
        argv,
        cwd,
        env,
        output,
        terminal,
        shutdown_on_exit,
    })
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

/// The launcher's own messages: on stderr, except while a process has the terminal, when they
/// wait until it has let it go.
struct Say {
    deferred: Option<Vec<String>>,
}

impl Say {
    fn line(&mut self, m: String) {
        match &mut self.deferred {
            Some(d) => d.push(m),
            None => eprintln!("{m}"),
        }
    }

    /// The terminal is free again: print what waited.
    fn release(&mut self) {
        for m in self.deferred.take().unwrap_or_default() {
            eprintln!("{m}");
        }
    }
}

/// Start every process, relay their output with prefixes, and stop them all when `stop` is set
/// (the caller's Ctrl-C / SIGTERM flag) or when one fails. A command starting with `gbar` runs
/// the executable `gbar`. Returns the exit code of the launch.
pub fn supervise(processes: &[Process], gbar: &Path, stop: Arc<AtomicBool>) -> anyhow::Result<i32> {
    let me = gbar.to_path_buf();
    let width = processes.iter().map(|p| p.name.len()).max().unwrap_or(0);
    let on_terminal = std::io::stdin().is_terminal() && std::io::stdout().is_terminal();
    // The process that gets the terminal, if any: the others' output then goes to their logs.
    let owner = processes.iter().position(|p| p.terminal).filter(|_| on_terminal);
    let mut say = Say { deferred: None };
    let log_dir = if owner.is_some() || processes.iter().any(|p| p.output != Output::Screen) {
        let dir = log_dir()?;
        std::fs::create_dir_all(&dir).with_context(|| format!("cannot create the log directory {}", dir.display()))?;
        say.line(format!("[launch] logs in {}", dir.display()));
        Some(dir)
    } else {
        None
    };
    if owner.is_some() {
        say.deferred = Some(Vec::new());
    }
    let mut children: Vec<Launched> = Vec::new();
    let mut relays = Vec::new();
    for (i, p) in processes.iter().enumerate() {
        let program = if p.argv[0] == "gbar" {
            me.clone()
        } else {
            PathBuf::from(&p.argv[0])
        };
        let placement = Placement {
            has_terminal: owner == Some(i),
            terminal_taken: owner.is_some(),
            log_dir: log_dir.as_deref(),
            tag: format!("[{:width$}]", p.name),
        };
        match start(p, &program, &placement)? {
            Ok((launched, r)) => {
                say.line(format!("[launch] started {} (pid {})", p.name, launched.child.id()));
                relays.extend(r);
                children.push(launched);
            }
            Err(e) => {
                say.release();
                eprintln!("[launch] cannot start {} ({}): {e}", p.name, program.display());
                stop_all(&mut children);
                return Ok(1);
            }
        }
    }
    let code = watch(&mut children, processes, owner, &stop, &mut say)?;
    say.release();
    // The relays end when the last writer of each pipe is gone; something a process started
    // outside its group could hold a pipe: wait for that 2 s at most.
    let deadline = Instant::now() + Duration::from_secs(2);
    while relays.iter().any(|r| !r.is_finished()) && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20));
    }
    Ok(code)
}

/// Where a process's terminal and output go.
struct Placement<'a> {
    /// It gets the launch's terminal (standard input, output and error as they are).
    has_terminal: bool,
    /// Some process has the terminal: the others' output goes to their logs only.
    terminal_taken: bool,
    log_dir: Option<&'a Path>,
    /// The prefix of its lines on the screen, `[name]` padded.
    tag: String,
}

/// Start one process (`program` with the arguments of `p`) and the threads that relay its
/// output. The outer error is the launch's own (a log file it cannot create); the inner one
/// says the process could not be started.
fn start(
    p: &Process,
    program: &Path,
    at: &Placement<'_>,
) -> anyhow::Result<std::io::Result<(Launched, Vec<std::thread::JoinHandle<()>>)>> {
    let mut cmd = Command::new(program);
    cmd.args(&p.argv[1..]);
    if at.has_terminal {
        // In the launch's process group, the terminal's foreground: it may read the keys.
        cmd.stdin(Stdio::inherit())
            .stdout(Stdio::inherit())
            .stderr(Stdio::inherit());
    } else {
        // A process group of its own, so that stopping it stops what it started too.
        std::os::unix::process::CommandExt::process_group(&mut cmd, 0);
        cmd.stdin(Stdio::null()).stdout(Stdio::piped()).stderr(Stdio::piped());
    }
    if let Some(c) = &p.cwd {
        cmd.current_dir(c);
    }
    for (k, v) in &p.env {
        cmd.env(k, v);
    }
    let mut child = match cmd.spawn() {
        Ok(c) => c,
        Err(e) => return Ok(Err(e)),
    };
    let mut relays = Vec::new();
    if !at.has_terminal {
        let to_log = p.output != Output::Screen || at.terminal_taken;
        let log = match at.log_dir {
            Some(d) if to_log => {
                let path = d.join(format!("{}.log", p.name));
                let f = std::fs::File::create(&path).with_context(|| format!("cannot create {}", path.display()))?;
                Some(std::sync::Arc::new(std::sync::Mutex::new(f)))
            }
            _ => None,
        };
        let screen = p.output != Output::Log && !at.terminal_taken;
        let out = child.stdout.take().expect("piped");
        let err = child.stderr.take().expect("piped");
        relays.push(relay(out, at.tag.clone(), Sink::Stdout, screen, log.clone()));
        relays.push(relay(err, at.tag.clone(), Sink::Stderr, screen, log));
    }
    Ok(Ok((
        Launched {
            name: p.name.clone(),
            child,
            own_group: !at.has_terminal,
        },
        relays,
    )))
}

/// Watch the started processes until a stop request (every process stopped), a failure (the
/// others stopped, code 1), an `on_exit: shutdown` process's end (the others stopped, code 0),
/// or the end of them all. `owner` is the index of the process with the terminal.
fn watch(
    children: &mut [Launched],
    processes: &[Process],
    owner: Option<usize>,
    stop: &AtomicBool,
    say: &mut Say,
) -> anyhow::Result<i32> {
    let mut code = 0;
    let mut running: Vec<bool> = vec![true; children.len()];
    while running.iter().any(|r| *r) {
        if stop.load(Ordering::Relaxed) {
            say.line("[launch] stopping every process".into());
            stop_all(children);
            say.release();
            for (i, c) in children.iter_mut().enumerate() {
                if running[i]
                    && let Ok(Some(status)) = c.child.try_wait()
                {
                    eprintln!("[launch] {} stopped ({status})", c.name);
                }
            }
            break;
        }
        let mut failed = false;
        let mut shutdown = false;
        for (i, Launched { name, child, .. }) in children.iter_mut().enumerate() {
            if !running[i] {
                continue;
            }
            if let Some(status) = child.try_wait()? {
                running[i] = false;
                if owner == Some(i) {
                    say.release();
                }
                if status.success() {
                    say.line(format!("[launch] {name} finished"));
                    if processes[i].shutdown_on_exit {
                        say.line(format!("[launch] {name} has on_exit: shutdown; stopping the others"));
                        shutdown = true;
                    }
                } else {
                    say.line(format!("[launch] {name} failed ({status}); stopping the others"));
                    failed = true;
                }
            }
        }
        if failed || shutdown {
            code = i32::from(failed);
            stop_all(children);
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    Ok(code)
}

/// A started process.
struct Launched {
    name: String,
    child: Child,
    /// In a process group of its own (every process but the one with the terminal).
    own_group: bool,
}

impl Launched {
    fn signal(&self, signal: libc::c_int) {
        let pid = self.child.id() as libc::pid_t;
        unsafe {
            libc::kill(if self.own_group { -pid } else { pid }, signal);
        }
    }
}

/// ROS 2's log directory rule, with a directory per launch.
fn log_dir() -> anyhow::Result<PathBuf> {
    let base = match (std::env::var_os("ROS_LOG_DIR"), std::env::var_os("ROS_HOME")) {
        (Some(d), _) => PathBuf::from(d),
        (None, Some(h)) => PathBuf::from(h).join("log"),
        (None, None) => PathBuf::from(std::env::var_os("HOME").ok_or_else(|| anyhow!("HOME is not set"))?)
            .join(".ros")
            .join("log"),
    };
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    Ok(base.join(format!("gbar-launch-{secs}-{}", std::process::id())))
}

#[derive(Clone, Copy)]
enum Sink {
    Stdout,
    Stderr,
}

/// Copy lines from a child's pipe to our screen (prefixed) and/or its log file.
fn relay(
    pipe: impl std::io::Read + Send + 'static,
    tag: String,
    sink: Sink,
    screen: bool,
    log: Option<std::sync::Arc<std::sync::Mutex<std::fs::File>>>,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        for line in BufReader::new(pipe).lines() {
            let Ok(line) = line else { break };
            if let Some(f) = &log
                && let Ok(mut f) = f.lock()
            {
                let _ = writeln!(f, "{line}");
            }
            if !screen {
                continue;
            }
            match sink {
                Sink::Stderr => {
                    let _ = writeln!(std::io::stderr().lock(), "{tag} {line}");
                }
                Sink::Stdout => {
                    let mut o = std::io::stdout().lock();
                    let _ = writeln!(o, "{tag} {line}");
                    let _ = o.flush();
                }
            }
        }
    })
}

/// SIGTERM every running child (its process group), then SIGKILL those still alive after 10 s.
fn stop_all(children: &mut [Launched]) {
    // A process that has exited may have left children in its group: signal the group anyway.
    for c in children.iter_mut() {
        if c.own_group || c.child.try_wait().ok().flatten().is_none() {
            c.signal(libc::SIGTERM);
        }
    }
    let deadline = Instant::now() + Duration::from_secs(10);
    for c in children.iter_mut() {
        loop {
            match c.child.try_wait() {
                Ok(Some(_)) | Err(_) => break,
                Ok(None) if Instant::now() > deadline => {
                    eprintln!("[launch] {} ignored SIGTERM for 10 s: killing it", c.name);
                    c.signal(libc::SIGKILL);
                    let _ = c.child.wait();
                    break;
                }
                Ok(None) => std::thread::sleep(Duration::from_millis(20)),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn given(pairs: &[(&str, &str)]) -> BTreeMap<String, String> {
        pairs.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect()
    }

    const FILE: &str = r#"
launch:
- arg: {name: config, default: "$(dirname)/paper-walls.toml"}
- arg: {name: rate, default: "10"}
- executable:
    cmd: gbar source --config $(var config) --rate $(var rate)
    name: source
    args: "--atoms 300 --label 'two words'"
    env: [{name: RUST_LOG, value: "info"}]
- executable:
    cmd: gbar monitor --config $(var config)
    name: monitor
    output: log
    emulate_tty: true
    on_exit: shutdown
"#;

    #[test]
    fn a_launch_file_gives_its_processes_with_defaults_and_given_arguments() {
        let dir = Path::new("/lab/configs");
        let p = parse(FILE, dir, &given(&[("rate", "2.5")])).unwrap();
        assert_eq!(p.len(), 2);
        assert_eq!(
            p[0].argv,
            [
                "gbar",
                "source",
                "--config",
                "/lab/configs/paper-walls.toml",
                "--rate",
                "2.5",
                "--atoms",
                "300",
                "--label",
                "two words"
            ]
        );
        assert_eq!(p[0].env, [("RUST_LOG".to_string(), "info".to_string())]);
        assert_eq!(
            (p[0].output, p[0].terminal, p[0].shutdown_on_exit),
            (Output::Screen, false, false)
        );
        assert_eq!(p[1].name, "monitor");
        assert_eq!(
            (p[1].output, p[1].terminal, p[1].shutdown_on_exit),
            (Output::Log, true, true)
        );
    }

    #[test]
    fn substitutions_expand_var_env_and_dirname_and_refuse_the_rest() {
        let vars = given(&[("x", "1")]);
        let dir = Path::new("/d");
        assert_eq!(substitute("a$(var x)b$(dirname)", &vars, dir).unwrap(), "a1b/d");
        assert_eq!(
            substitute("$(env GBAR_LAUNCH_TEST_UNSET fall back)", &vars, dir).unwrap(),
            "fall back"
        );
        let e = substitute("$(env GBAR_LAUNCH_TEST_UNSET)", &vars, dir)
            .unwrap_err()
            .to_string();
        assert!(e.contains("not set"), "{e}");
        let e = substitute("$(var y)", &vars, dir).unwrap_err().to_string();
        assert!(e.contains("no argument `y`"), "{e}");
        let e = substitute("$(find-pkg-share gbar)", &vars, dir)
            .unwrap_err()
            .to_string();
        assert!(e.contains("unsupported substitution"), "{e}");
        let e = substitute("$(var x", &vars, dir).unwrap_err().to_string();
        assert!(e.contains("unclosed"), "{e}");
    }

    #[test]
    fn files_it_cannot_run_are_refused_with_the_reason() {
        let dir = Path::new(".");
        let refused = |text: &str, args: &[(&str, &str)]| -> String {
            format!("{:#}", parse(text, dir, &given(args)).unwrap_err())
        };
        assert!(refused("launch:\n- node: {pkg: x, exec: y}\n", &[]).contains("need a ROS 2 installation"));
        assert!(refused("launch:\n- arg: {name: a}\n- executable: {cmd: gbar}\n", &[]).contains("has no default"));
        assert!(refused(FILE, &[("nope", "1")]).contains("is not declared"));
        assert!(refused("launch:\n- executable: {cmd: \"gbar 'x\"}\n", &[]).contains("unbalanced quotes"));
        let two_terminals =
            "launch:\n- executable: {cmd: a, emulate_tty: true}\n- executable: {cmd: b, emulate_tty: true}\n";
        assert!(refused(two_terminals, &[]).contains("only one process can have the terminal"));
        let same_name = "launch:\n- executable: {cmd: a, name: n}\n- executable: {cmd: b, name: n}\n";
        assert!(refused(same_name, &[]).contains("two processes are named `n`"));
        assert!(refused("launch: []\n", &[]).contains("starts no process"));
        assert!(
            refused("launch:\n- executable: {cmd: a, output: tty}\n", &[]).contains("expected screen, log or both")
        );
    }
}
