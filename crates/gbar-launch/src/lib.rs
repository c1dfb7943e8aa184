//! The launch files of `gbar launch FILE [NAME:=VALUE …]`: a ROS 2 YAML launch file parsed
//! ([`parse`], [`substitute`]) and its processes supervised ([`supervise`]) without a ROS 2
//! installation, the way ROS 2's own `launch` runs the same file. Supported (the part of the
//! format gbar's launch files use):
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
//!     output: screen           # log (default) | screen | both | own_log | full, or a map
//!     emulate_tty: true        # its standard output and error on a pty
//!     on_exit: shutdown        # when it exits, stop the others and end the launch
//! ```
//!
//! Substitutions: `$(var NAME)`, `$(env NAME)`, `$(env NAME DEFAULT)`, `$(dirname)` (the launch
//! file's directory). A command starting with `gbar` runs this very binary.
//!
//! `output` is ROS 2's (launch/logging `get_output_loggers`): `log`, the default, writes standard
//! output and error to the launch's log file and standard error to the screen as well; `screen`
//! both to the screen; `both` both to the screen and the log file; `own_log` each to a file of
//! the process's own (`NAME-stdout.log`, `NAME-stderr.log`, and both in `NAME.log`); `full` all
//! of these; or a map `{stdout: …, stderr: …, both: …}` of `screen`, `log`, `own_log` (one or a
//! list). On the screen each line is prefixed with `[name]`, in the files too, and the launch's
//! log file `launch.log` has the time of each line in front. The log directory is
//! `LOG_DIR/gbar-launch-<time>-<pid>/`, LOG_DIR being `$ROS_LOG_DIR`, else `$ROS_HOME/log`, else
//! `~/.ros/log` (ROS 2's rule).
//!
//! `emulate_tty: true` is ROS 2's too: the process's standard output and error are a pty of the
//! launch's (so that it line-buffers and colours as on a terminal), read and relayed like a
//! pipe. No process gets the keyboard from the file: standard input is empty, and each process
//! runs in a process group of its own. The launch's terminal itself is given to one process by
//! the command line only ([`supervise`]'s `terminal`, `gbar launch FILE --terminal NAME`), so that
//! the file means the same under both launchers; the others' screen output then goes to the
//! launch's log file until it lets the terminal go.
//!
//! Ctrl-C or SIGTERM stops every process (SIGTERM, then SIGKILL after 10 s); when one exits with
//! a failure the others are stopped and the launch fails.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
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
    /// `emulate_tty: true`: standard output and error on a pty.
    pub emulate_tty: bool,
    /// `on_exit: shutdown`: its exit ends the launch.
    pub shutdown_on_exit: bool,
}

/// Where a process's output goes (ROS 2's `output`), normalised as ROS 2's launch does: the
/// destinations of standard output, of standard error, and of both.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Output {
    pub both: Destinations,
    pub stdout: Destinations,
    pub stderr: Destinations,
}

/// A set of ROS 2 output destinations.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Destinations {
    /// `screen`: the launch's standard output or error, prefixed.
    pub screen: bool,
    /// `log`: the launch's log file, `launch.log`.
    pub log: bool,
    /// `own_log`: a log file of the process's own.
    pub own_log: bool,
}

impl Destinations {
    const SCREEN: Self = Destinations {
        screen: true,
        log: false,
        own_log: false,
    };
    const LOG: Self = Destinations {
        screen: false,
        log: true,
        own_log: false,
    };
    const OWN_LOG: Self = Destinations {
        screen: false,
        log: false,
        own_log: true,
    };
    const NONE: Self = Destinations {
        screen: false,
        log: false,
        own_log: false,
    };

    fn or(self, o: Self) -> Self {
        Destinations {
            screen: self.screen || o.screen,
            log: self.log || o.log,
            own_log: self.own_log || o.own_log,
        }
    }
}

impl Output {
    /// ROS 2's default, `log`.
    pub const LOG: Self = Output {
        both: Destinations::LOG,
        stdout: Destinations::NONE,
        stderr: Destinations::SCREEN,
    };
    pub const SCREEN: Self = Output {
        both: Destinations::SCREEN,
        stdout: Destinations::NONE,
        stderr: Destinations::NONE,
    };

    /// One of ROS 2's aliases.
    fn alias(name: &str) -> Option<Self> {
        let d = |screen, log, own_log| Destinations { screen, log, own_log };
        Some(match name {
            "screen" => Self::SCREEN,
            "log" => Self::LOG,
            "both" => Output {
                both: d(true, true, false),
                ..Self::default()
            },
            "own_log" => Output {
                both: Destinations::OWN_LOG,
                stdout: Destinations::OWN_LOG,
                stderr: Destinations::OWN_LOG,
            },
            "full" => Output {
                both: d(true, true, true),
                stdout: Destinations::OWN_LOG,
                stderr: Destinations::OWN_LOG,
            },
            _ => return None,
        })
    }

    /// Where standard output (`stderr` false) or standard error go: ROS 2 sends a source to the
    /// screen and to the launch log when its own set or `both` says so, and to its own file
    /// (`NAME-stdout.log`) when its own set says `own_log`.
    pub fn of(&self, stderr: bool) -> Destinations {
        let own = if stderr { self.stderr } else { self.stdout };
        Destinations {
            own_log: own.own_log,
            ..own.or(self.both)
        }
    }

    /// Whether both sources also go to `NAME.log` (`own_log` for `both`).
    pub fn combined_log(&self) -> bool {
        self.both.own_log
    }

    fn any_file(&self) -> bool {
        let (o, e) = (self.of(false), self.of(true));
        o.log || o.own_log || e.log || e.own_log || self.combined_log()
    }
}

/// `output:` as written: an alias, or a map of sources to destinations.
fn parse_output(v: Option<&Value>, at: &dyn Fn(&str) -> String) -> anyhow::Result<Output> {
    const ALIASES: &str = "screen, log, both, own_log or full";
    let Some(v) = v else { return Ok(Output::LOG) };
    if let Some(m) = v.as_mapping() {
        let mut out = Output::default();
        for (k, d) in m {
            let source = k.as_str().unwrap_or("");
            let names: Vec<String> = match d {
                Value::Sequence(list) => list.iter().map(scalar).collect::<anyhow::Result<_>>()?,
                d => vec![scalar(d)?],
            };
            let mut set = Destinations::NONE;
            for n in &names {
                set = set.or(match n.as_str() {
                    "screen" => Destinations::SCREEN,
                    "log" => Destinations::LOG,
                    "own_log" => Destinations::OWN_LOG,
                    o => bail!(
                        "{}: `output: {{{source}: {o}}}`: expected screen, log or own_log",
                        at("executable")
                    ),
                });
            }
            match source {
                "stdout" => out.stdout = set,
                "stderr" => out.stderr = set,
                "both" => out.both = set,
                o => bail!(
                    "{}: `output` source `{o}`: expected stdout, stderr or both",
                    at("executable")
                ),
            }
        }
        return Ok(out);
    }
    let name = scalar(v)?;
    Output::alias(&name).ok_or_else(|| anyhow!("{}: `output: {name}`: expected {ALIASES}", at("executable")))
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
/// output, pty and exit policy. `at` names the action in errors; `earlier` are the processes
/// before it (names are unique).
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
    let output = parse_output(body.get("output"), at)?;
    let flag = |key: &str| -> anyhow::Result<bool> {
        match body.get(key).map(scalar).transpose()?.as_deref() {
            None | Some("false") | Some("False") => Ok(false),
            Some("true") | Some("True") => Ok(true),
            Some(o) => bail!("{}: `{key}: {o}`: expected true or false", at("executable")),
        }
    };
    let emulate_tty = flag("emulate_tty")?;
    let shutdown_on_exit = match body.get("on_exit").map(scalar).transpose()?.as_deref() {
        None => false,
        Some("shutdown") => true,
        Some(o) => bail!(
            "{}: `on_exit: {o}`: gbar launch supports `on_exit: shutdown` only",
            at("executable")
        ),
    };
    Ok(Process {
        name,
        argv,
        cwd,
        env,
        output,
        emulate_tty,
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

/// A file several relay threads append lines to.
type SharedFile = Arc<Mutex<std::fs::File>>;

fn create_log(dir: &Path, name: &str) -> anyhow::Result<SharedFile> {
    let path = dir.join(name);
    let f = std::fs::File::create(&path).with_context(|| format!("cannot create {}", path.display()))?;
    Ok(Arc::new(Mutex::new(f)))
}

fn append(f: &SharedFile, line: &str) {
    if let Ok(mut f) = f.lock() {
        let _ = writeln!(f, "{line}");
    }
}

/// The time in front of each line of `launch.log`, as ROS 2's launch writes it (`{created:.7f}`).
fn stamp() -> String {
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64());
    format!("{t:.7}")
}

/// The launcher's own messages: on stderr (and in `launch.log`), except while a process has the
/// terminal, when the screen's copy waits until it has let it go.
struct Say {
    deferred: Option<Vec<String>>,
    log: Option<SharedFile>,
}

impl Say {
    fn line(&mut self, m: String) {
        if let Some(f) = &self.log {
            append(f, &format!("{} {m}", stamp()));
        }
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

/// Start every process, relay their output as their `output` says, and stop them all when
/// `stop` is set (the caller's Ctrl-C / SIGTERM flag) or when one fails. A command starting with
/// `gbar` runs the executable `gbar`. `terminal` is the index of the process given the launch's
/// terminal (standard input, output and error as they are, in the launch's process group) when
/// the launch runs in one; the others' screen output then goes to `launch.log` only. Returns
/// the exit code of the launch.
pub fn supervise(
    processes: &[Process],
    gbar: &Path,
    stop: Arc<AtomicBool>,
    terminal: Option<usize>,
) -> anyhow::Result<i32> {
    let me = gbar.to_path_buf();
    let width = processes.iter().map(|p| p.name.len()).max().unwrap_or(0);
    let on_terminal = std::io::stdin().is_terminal() && std::io::stdout().is_terminal();
    let mut say = Say {
        deferred: None,
        log: None,
    };
    let owner = match terminal {
        Some(i) if !on_terminal => {
            say.line(format!(
                "[launch] not in a terminal: {} runs as the launch file says",
                processes[i].name
            ));
            None
        }
        t => t,
    };
    let log_dir = if owner.is_some() || processes.iter().any(|p| p.output.any_file()) {
        let dir = log_dir()?;
        std::fs::create_dir_all(&dir).with_context(|| format!("cannot create the log directory {}", dir.display()))?;
        say.log = Some(create_log(&dir, "launch.log")?);
        say.line(format!("[launch] logs in {}", dir.display()));
        Some(dir)
    } else {
        None
    };
    if let Some(i) = owner {
        say.line(format!(
            "[launch] {} has the terminal; the others' output is in launch.log",
            processes[i].name
        ));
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
            launch_log: say.log.clone(),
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
                say.line(format!("[launch] cannot start {} ({}): {e}", p.name, program.display()));
                stop_all(&mut children, &mut say);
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
    /// Some process has the terminal: the others' screen output goes to `launch.log` instead.
    terminal_taken: bool,
    log_dir: Option<&'a Path>,
    launch_log: Option<SharedFile>,
    /// The prefix of its lines on the screen, `[name]` padded.
    tag: String,
}

/// A pseudo-terminal (master, slave), both closed on exec: a child gets the slave only as the
/// standard output or error it is given.
fn openpty() -> std::io::Result<(std::os::fd::OwnedFd, std::os::fd::OwnedFd)> {
    use std::os::fd::FromRawFd;
    let (mut master, mut slave) = (-1, -1);
    let r = unsafe {
        libc::openpty(
            &mut master,
            &mut slave,
            std::ptr::null_mut(),
            std::ptr::null(),
            std::ptr::null(),
        )
    };
    if r != 0 {
        return Err(std::io::Error::last_os_error());
    }
    for fd in [master, slave] {
        unsafe { libc::fcntl(fd, libc::F_SETFD, libc::FD_CLOEXEC) };
    }
    Ok(unsafe {
        (
            std::os::fd::OwnedFd::from_raw_fd(master),
            std::os::fd::OwnedFd::from_raw_fd(slave),
        )
    })
}

/// Start one process (`program` with the arguments of `p`) and the threads that relay its
/// output. The outer error is the launch's own (a log file or pty it cannot create); the inner
/// one says the process could not be started.
fn start(
    p: &Process,
    program: &Path,
    at: &Placement<'_>,
) -> anyhow::Result<std::io::Result<(Launched, Vec<std::thread::JoinHandle<()>>)>> {
    let mut cmd = Command::new(program);
    cmd.args(&p.argv[1..]);
    let mut ptys = None;
    if at.has_terminal {
        // In the launch's process group, the terminal's foreground: it may read the keys.
        cmd.stdin(Stdio::inherit())
            .stdout(Stdio::inherit())
            .stderr(Stdio::inherit());
    } else {
        // A process group of its own, so that stopping it stops what it started too.
        std::os::unix::process::CommandExt::process_group(&mut cmd, 0);
        cmd.stdin(Stdio::null());
        if p.emulate_tty {
            // As ROS 2's launch (osrf_pycommon's pty mode): a pty each for output and error.
            let (out_master, out_slave) = openpty().context("cannot open a pty for emulate_tty")?;
            let (err_master, err_slave) = openpty().context("cannot open a pty for emulate_tty")?;
            cmd.stdout(out_slave).stderr(err_slave);
            ptys = Some((out_master, err_master));
        } else {
            cmd.stdout(Stdio::piped()).stderr(Stdio::piped());
        }
    }
    if let Some(c) = &p.cwd {
        cmd.current_dir(c);
    }
    for (k, v) in &p.env {
        cmd.env(k, v);
    }
    let spawned = cmd.spawn();
    // The ptys' slaves are the child's now: closed here, so that its exit ends the relays.
    drop(cmd);
    let mut child = match spawned {
        Ok(c) => c,
        Err(e) => return Ok(Err(e)),
    };
    let mut relays = Vec::new();
    if !at.has_terminal {
        let (out, err): (Box<dyn std::io::Read + Send>, Box<dyn std::io::Read + Send>) = match ptys {
            Some((o, e)) => (Box::new(std::fs::File::from(o)), Box::new(std::fs::File::from(e))),
            None => (
                Box::new(child.stdout.take().expect("piped")),
                Box::new(child.stderr.take().expect("piped")),
            ),
        };
        let own = |file: String| -> anyhow::Result<Option<SharedFile>> {
            at.log_dir.map(|d| create_log(d, &file)).transpose()
        };
        let combined = if p.output.combined_log() {
            own(format!("{}.log", p.name))?
        } else {
            None
        };
        for (pipe, stderr) in [(out, false), (err, true)] {
            let mut d = p.output.of(stderr);
            if at.terminal_taken && d.screen {
                d.screen = false;
                d.log = true;
            }
            let suffix = if stderr { "stderr" } else { "stdout" };
            relays.push(relay(
                pipe,
                Relay {
                    name: p.name.clone(),
                    tag: at.tag.clone(),
                    sink: if stderr { Sink::Stderr } else { Sink::Stdout },
                    screen: d.screen,
                    launch_log: at.launch_log.clone().filter(|_| d.log),
                    own: if d.own_log {
                        own(format!("{}-{suffix}.log", p.name))?
                    } else {
                        None
                    },
                    combined: combined.clone(),
                },
            ));
        }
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
            stop_all(children, say);
            say.release();
            for (i, c) in children.iter_mut().enumerate() {
                if running[i]
                    && let Ok(Some(status)) = c.child.try_wait()
                {
                    say.line(format!("[launch] {} stopped ({status})", c.name));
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
            stop_all(children, say);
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

/// Where the lines of one of a process's outputs go.
struct Relay {
    name: String,
    /// The screen's prefix, `[name]` padded to the longest name.
    tag: String,
    sink: Sink,
    screen: bool,
    /// `launch.log`, each line after its time.
    launch_log: Option<SharedFile>,
    /// `NAME-stdout.log` or `NAME-stderr.log`.
    own: Option<SharedFile>,
    /// `NAME.log`, both outputs.
    combined: Option<SharedFile>,
}

/// Copy lines from a child's pipe or pty to their destinations. Bytes that are not UTF-8 are
/// replaced, not a reason to stop reading (the child would then block on a full pipe); a pty's
/// line ends (`\r\n`) are a line's end. A pty's master reads an error once the child has
/// closed it: the end, as for a pipe.
fn relay(pipe: impl std::io::Read + Send + 'static, r: Relay) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        let mut reader = BufReader::new(pipe);
        let mut bytes = Vec::new();
        loop {
            bytes.clear();
            match reader.read_until(b'\n', &mut bytes) {
                Ok(0) | Err(_) => break,
                Ok(_) => {}
            }
            let text = String::from_utf8_lossy(&bytes);
            let line = text.trim_end_matches(['\n', '\r']);
            let named = format!("[{}] {line}", r.name);
            if let Some(f) = &r.launch_log {
                append(f, &format!("{} {named}", stamp()));
            }
            for f in [&r.own, &r.combined].into_iter().flatten() {
                append(f, &named);
            }
            if !r.screen {
                continue;
            }
            match r.sink {
                Sink::Stderr => {
                    let _ = writeln!(std::io::stderr().lock(), "{} {line}", r.tag);
                }
                Sink::Stdout => {
                    let mut o = std::io::stdout().lock();
                    let _ = writeln!(o, "{} {line}", r.tag);
                    let _ = o.flush();
                }
            }
        }
    })
}

/// SIGTERM every running child (its process group), then SIGKILL those still alive after 10 s.
fn stop_all(children: &mut [Launched], say: &mut Say) {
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
                    say.line(format!("[launch] {} ignored SIGTERM for 10 s: killing it", c.name));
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
    output: screen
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
        // ROS 2's default output is `log`.
        assert_eq!(
            (p[0].output, p[0].emulate_tty, p[0].shutdown_on_exit),
            (Output::LOG, false, false)
        );
        assert_eq!(p[1].name, "monitor");
        assert_eq!(
            (p[1].output, p[1].emulate_tty, p[1].shutdown_on_exit),
            (Output::SCREEN, true, true)
        );
    }

    #[test]
    fn output_sends_each_source_where_ros_2_launch_sends_it() {
        let of = |output: &str| -> Output {
            let text = format!("launch:\n- executable: {{cmd: a, output: {output}}}\n");
            parse(&text, Path::new("."), &given(&[])).unwrap()[0].output
        };
        // (stdout, stderr, NAME.log) as launch/logging/__init__.py's get_output_loggers has them.
        let d = |screen, log, own_log| Destinations { screen, log, own_log };
        let routes = |o: Output| (o.of(false), o.of(true), o.combined_log());
        let none = d(false, false, false);
        assert_eq!(
            routes(of("screen")),
            (d(true, false, false), d(true, false, false), false)
        );
        assert_eq!(routes(of("log")), (d(false, true, false), d(true, true, false), false));
        assert_eq!(routes(of("both")), (d(true, true, false), d(true, true, false), false));
        assert_eq!(
            routes(of("own_log")),
            (d(false, false, true), d(false, false, true), true)
        );
        assert_eq!(routes(of("full")), (d(true, true, true), d(true, true, true), true));
        assert_eq!(
            routes(of("{stdout: screen, stderr: [log, own_log]}")),
            (d(true, false, false), d(false, true, true), false)
        );
        assert_eq!(routes(of("{both: own_log}")), (none, none, true));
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
        let same_name = "launch:\n- executable: {cmd: a, name: n}\n- executable: {cmd: b, name: n}\n";
        assert!(refused(same_name, &[]).contains("two processes are named `n`"));
        assert!(refused("launch: []\n", &[]).contains("starts no process"));
        assert!(
            refused("launch:\n- executable: {cmd: a, output: tty}\n", &[])
                .contains("`output: tty`: expected screen, log, both, own_log or full")
        );
        assert!(
            refused("launch:\n- executable: {cmd: a, output: {stdout: tty}}\n", &[])
                .contains("expected screen, log or own_log")
        );
        assert!(
            refused("launch:\n- executable: {cmd: a, output: {stdin: log}}\n", &[])
                .contains("`output` source `stdin`: expected stdout, stderr or both")
        );
    }
}
