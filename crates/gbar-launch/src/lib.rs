//! The launch files of `gbar launch FILE [NAME:=VALUE …]`: a ROS 2 YAML launch file parsed
//! ([`parse_launch`], [`substitute`]) and its processes supervised ([`supervise`]) without a ROS 2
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
//!     output: screen           # log (default) | screen | both | own_log | full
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
//! the process's own (`NAME-N-stdout.log`, `NAME-N-stderr.log`, and both in `NAME-N.log`);
//! `full` all of these. (ROS 2's Python API also takes a map of sources to destinations; its
//! YAML front end does not, so a map is refused.) `OVERRIDE_LAUNCH_PROCESS_OUTPUT` in the
//! environment overrides every process's `output`, `emulate_tty:=BOOL` on the command line every
//! process's `emulate_tty`, as in ROS 2. Each process is named `NAME-N` (ROS 2's final name, N its
//! number in the launch). Everything shown goes to standard output, as ROS 2's launch writes
//! it, each line prefixed with `[NAME-N]` and written whole; `launch.log` has the time of each
//! line in front and the launcher's own messages too. The log directory is
//! `LOG_DIR/gbar-launch-<time>-<pid>/`, LOG_DIR being `$ROS_LOG_DIR`, else `$ROS_HOME/log`, else
//! `~/.ros/log` (ROS 2's rule: an empty variable is unset, `~` the home directory).
//!
//! `emulate_tty: true` is ROS 2's too: the process's standard output and error are a pty of the
//! launch's (so that it line-buffers and colours as on a terminal), read and relayed like a
//! pipe. No process gets the keyboard from the file: standard input is empty, and each process
//! runs in a process group of its own. The launch's terminal itself is given to one process by
//! the command line only ([`supervise`]'s `terminal`, `gbar launch FILE --terminal NAME`), so that
//! the file means the same under both launchers; the others' screen output then goes to the
//! launch's log file until it ends, and if it ends without restoring the terminal (killed,
//! crashed, or an exit that left it raw) the launcher restores it.
//!
//! Ctrl-C, SIGTERM, a failure or an `on_exit: shutdown` stops every process as ROS 2's launch
//! does: SIGINT, then SIGTERM after 5 s, then SIGKILL after 5 s more, to its process group; what
//! exited processes left in their groups is stopped at the end, and a launcher killed outright
//! takes its processes and their groups with it (its watchdog, [`watchdog_main`]).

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
    /// The name as the file gives it (`name`, else the command's file name).
    pub name: String,
    /// ROS 2's name for it, `NAME-N` with N its number in the launch (1, 2, …): the prefix of
    /// its lines and the name of its own log files.
    pub final_name: String,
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
}

/// `output:` as written: one of ROS 2's aliases, after substitutions. (ROS 2's Python API also
/// takes a map of sources to destinations; its YAML front end reads a string, so a map in a
/// file would run here and fail under `ros2 launch`: refused.)
fn parse_output(
    v: Option<&Value>,
    at: &dyn Fn(&str) -> String,
    vars: &BTreeMap<String, String>,
    dirname: &Path,
) -> anyhow::Result<Output> {
    const ALIASES: &str = "screen, log, both, own_log or full";
    let Some(v) = v else { return Ok(Output::LOG) };
    if v.is_mapping() {
        bail!(
            "{}: `output` is a map: ROS 2's YAML launch reads a string ({ALIASES}); maps are its Python API's",
            at("executable")
        );
    }
    let name = substitute(&scalar(v)?, vars, dirname).with_context(|| at("executable output"))?;
    Output::alias(&name).ok_or_else(|| anyhow!("{}: `output: {name}`: expected {ALIASES}", at("executable")))
}

/// What a launch file starts, and the given arguments it does not declare (ROS 2's launch
/// accepts them as launch configurations; the launcher says they were ignored).
#[derive(Debug, Clone, PartialEq)]
pub struct Launch {
    pub processes: Vec<Process>,
    pub undeclared: Vec<String>,
    pub declared: Vec<String>,
}

/// Parse a launch file's text into the processes it starts. `dirname` is the file's directory,
/// `given` the command-line arguments; `emulate_tty:=true|false` among them sets every
/// process's `emulate_tty`, and `OVERRIDE_LAUNCH_PROCESS_OUTPUT` in the environment every
/// process's `output`, as in ROS 2.
pub fn parse_launch(text: &str, dirname: &Path, given: &BTreeMap<String, String>) -> anyhow::Result<Launch> {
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
    if out.is_empty() {
        bail!("the launch file starts no process");
    }
    if let Some(v) = given.get("emulate_tty") {
        let on = match v.as_str() {
            "true" | "True" => true,
            "false" | "False" => false,
            o => bail!("launch argument `emulate_tty:={o}`: expected true or false"),
        };
        for p in &mut out {
            p.emulate_tty = on;
        }
    }
    let undeclared = given
        .keys()
        .filter(|k| !declared.contains(k) && k.as_str() != "emulate_tty")
        .cloned()
        .collect();
    Ok(Launch {
        processes: out,
        undeclared,
        declared,
    })
}

/// One `executable:` action: its command (with `args`) split as a shell would, name, cwd, env,
/// output, pty and exit policy. `at` names the action in errors; `earlier` are the processes
/// before it (its number is theirs plus one).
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
    let final_name = format!("{name}-{}", earlier.len() + 1);
    // ROS 2's ExecuteLocal: the environment's OVERRIDE_LAUNCH_PROCESS_OUTPUT over the file's.
    let output = match std::env::var("OVERRIDE_LAUNCH_PROCESS_OUTPUT") {
        Ok(o) if !o.is_empty() => {
            parse_output(Some(&Value::String(o)), at, vars, dirname).context("in OVERRIDE_LAUNCH_PROCESS_OUTPUT")?
        }
        _ => parse_output(body.get("output"), at, vars, dirname)?,
    };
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
        final_name,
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

/// One line to a file, in one write.
fn append(f: &SharedFile, line: &str) {
    if let Ok(mut f) = f.lock() {
        let _ = f.write_all(format!("{line}\n").as_bytes());
    }
}

/// One line to the screen: ROS 2's launch writes everything it shows (the processes' standard
/// output and error, and its own messages) to its standard output, each line in one write so
/// that the lines of several processes never mix.
fn screen(line: &str) {
    let mut o = std::io::stdout().lock();
    let _ = o.write_all(format!("{line}\n").as_bytes());
    let _ = o.flush();
}

/// The time in front of each line of `launch.log`, as ROS 2's launch writes it (`{created:.7f}`).
fn stamp() -> String {
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64());
    format!("{t:.7}")
}

/// The launcher's own messages: on the screen and in `launch.log`, except that while a process
/// has the terminal the screen's copy waits until it has let it go.
struct Say {
    deferred: Option<Vec<String>>,
    log: SharedFile,
}

impl Say {
    fn line(&mut self, m: String) {
        append(&self.log, &format!("{} {m}", stamp()));
        match &mut self.deferred {
            Some(d) => d.push(m),
            None => screen(&m),
        }
    }

    /// The terminal is free again: print what waited.
    fn release(&mut self) {
        for m in self.deferred.take().unwrap_or_default() {
            screen(&m);
        }
    }
}

/// The terminal's settings while a process has it, to restore them if it ends without doing
/// so itself (killed, crashed): its modes, and the normal screen with the cursor shown.
struct SavedTerminal(libc::termios);

impl SavedTerminal {
    fn save() -> Option<SavedTerminal> {
        let mut t: libc::termios = unsafe { std::mem::zeroed() };
        (unsafe { libc::tcgetattr(libc::STDIN_FILENO, &mut t) } == 0).then_some(SavedTerminal(t))
    }

    /// Whether the terminal's modes are not the saved ones (a process that ended without
    /// restoring them, whatever its exit code).
    fn changed(&self) -> bool {
        let mut now: libc::termios = unsafe { std::mem::zeroed() };
        if unsafe { libc::tcgetattr(libc::STDIN_FILENO, &mut now) } != 0 {
            return false;
        }
        (now.c_iflag, now.c_oflag, now.c_lflag) != (self.0.c_iflag, self.0.c_oflag, self.0.c_lflag)
    }

    fn restore(&self) {
        unsafe { libc::tcsetattr(libc::STDIN_FILENO, libc::TCSANOW, &self.0) };
        // Leave the alternate screen, show the cursor.
        let mut o = std::io::stdout().lock();
        let _ = o.write_all(b"\x1b[?1049l\x1b[?25h");
        let _ = o.flush();
    }
}

/// Start every process, relay their output as their `output` says, and stop them all when
/// `stop` is set (the caller's Ctrl-C / SIGTERM flag) or when one fails. A command starting with
/// `gbar` runs the executable `gbar`. `terminal` is the index of the process given the launch's
/// terminal (standard input, output and error as they are, in the launch's process group) when
/// the launch runs in one; until it ends, the others' screen output goes to `launch.log` only.
/// Returns the exit code of the launch.
pub fn supervise(
    processes: &[Process],
    gbar: &Path,
    stop: Arc<AtomicBool>,
    terminal: Option<usize>,
) -> anyhow::Result<i32> {
    let me = gbar.to_path_buf();
    let on_terminal = std::io::stdin().is_terminal() && std::io::stdout().is_terminal();
    // ROS 2's launch always keeps a log directory with its launch.log.
    let dir = log_dir()?;
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create the log directory {}", dir.display()))?;
    let mut say = Say {
        deferred: None,
        log: create_log(&dir, "launch.log")?,
    };
    say.line(format!("[launch] logs in {}", dir.display()));
    let owner = match terminal {
        Some(i) if !on_terminal => {
            say.line(format!(
                "[launch] not in a terminal: {} runs as the launch file says",
                processes[i].final_name
            ));
            None
        }
        t => t,
    };
    let taken = Arc::new(AtomicBool::new(owner.is_some()));
    let saved = owner.and_then(|_| SavedTerminal::save());
    if let Some(i) = owner {
        say.line(format!(
            "[launch] {} has the terminal; the others' output is in launch.log until it ends",
            processes[i].final_name
        ));
        say.deferred = Some(Vec::new());
    }
    let mut children: Vec<Launched> = Vec::new();
    let mut watchdog = Watchdog::start(&me);
    if watchdog.is_none() {
        say.line("[launch] warning: no watchdog: a launcher killed outright would leave its processes running".into());
    }
    for (i, p) in processes.iter().enumerate() {
        let program = if p.argv[0] == "gbar" {
            me.clone()
        } else {
            PathBuf::from(&p.argv[0])
        };
        let placement = Placement {
            has_terminal: owner == Some(i),
            terminal_taken: taken.clone(),
            log_dir: &dir,
            launch_log: say.log.clone(),
            tag: format!("[{}]", p.final_name),
        };
        match start(p, &program, &placement)? {
            Ok(launched) => {
                say.line(format!(
                    "[launch] started {} (pid {})",
                    p.final_name,
                    launched.child.id()
                ));
                if let Some(w) = &mut watchdog {
                    w.guard(launched.child.id(), launched.own_group);
                }
                children.push(launched);
            }
            Err(e) => {
                say.release();
                say.line(format!(
                    "[launch] cannot start {} ({}): {e}",
                    p.final_name,
                    program.display()
                ));
                stop_all(&mut children, &mut say);
                return Ok(1);
            }
        }
    }
    let owner_exit = Owner {
        index: owner,
        taken: &taken,
        saved: saved.as_ref(),
    };
    let code = watch(&mut children, processes, &owner_exit, &stop, &mut say)?;
    say.release();
    // What exited processes left behind in their groups is stopped too.
    for c in &children {
        if c.own_group {
            c.signal(libc::SIGTERM);
        }
    }
    if let Some(w) = watchdog {
        w.done();
    }
    // The relays end when the last writer of each pipe is gone; something a process started
    // outside its group could hold a pipe: wait for that 2 s at most.
    let deadline = Instant::now() + Duration::from_secs(2);
    while children.iter().flat_map(|c| &c.relays).any(|r| !r.is_finished()) && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20));
    }
    Ok(code)
}

/// The process with the terminal, and what its end gives back.
struct Owner<'a> {
    index: Option<usize>,
    taken: &'a AtomicBool,
    saved: Option<&'a SavedTerminal>,
}

/// Where a process's terminal and output go.
struct Placement<'a> {
    /// It gets the launch's terminal (standard input, output and error as they are).
    has_terminal: bool,
    /// While some process has the terminal the others' screen output goes to `launch.log`.
    terminal_taken: Arc<AtomicBool>,
    log_dir: &'a Path,
    launch_log: SharedFile,
    /// The prefix of its lines on the screen, `[NAME-N]` as ROS 2 writes it.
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
fn start(p: &Process, program: &Path, at: &Placement<'_>) -> anyhow::Result<std::io::Result<Launched>> {
    use std::os::unix::process::CommandExt;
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
        cmd.process_group(0);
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
        let own = |file: String| create_log(at.log_dir, &file);
        let combined = if p.output.combined_log() {
            Some(own(format!("{}.log", p.final_name))?)
        } else {
            None
        };
        for (pipe, stderr) in [(out, false), (err, true)] {
            let d = p.output.of(stderr);
            let suffix = if stderr { "stderr" } else { "stdout" };
            relays.push(relay(
                pipe,
                Relay {
                    name: p.final_name.clone(),
                    tag: at.tag.clone(),
                    screen: d.screen,
                    log: d.log,
                    terminal_taken: at.terminal_taken.clone(),
                    launch_log: at.launch_log.clone(),
                    own: if d.own_log {
                        Some(own(format!("{}-{suffix}.log", p.final_name))?)
                    } else {
                        None
                    },
                    combined: combined.clone(),
                },
            ));
        }
    }
    Ok(Ok(Launched {
        name: p.final_name.clone(),
        child,
        own_group: !at.has_terminal,
        relays,
    }))
}

/// Watch the started processes until a stop request (every process stopped), a failure (the
/// others stopped, code 1), an `on_exit: shutdown` process's end (the others stopped, code 0),
/// or the end of them all. When the process with the terminal ends, the terminal is given back
/// (restored if it did not end cleanly) and the others' screen output goes to the screen again.
fn watch(
    children: &mut [Launched],
    processes: &[Process],
    owner: &Owner<'_>,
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
        for (i, c) in children.iter_mut().enumerate() {
            if !running[i] {
                continue;
            }
            if let Some(status) = c.child.try_wait()? {
                running[i] = false;
                c.drain(Duration::from_millis(500));
                let name = &c.name;
                if owner.index == Some(i) {
                    if let Some(t) = owner.saved
                        && (!status.success() || t.changed())
                    {
                        t.restore();
                    }
                    owner.taken.store(false, Ordering::Relaxed);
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
    /// The threads relaying its output.
    relays: Vec<std::thread::JoinHandle<()>>,
}

impl Launched {
    /// Wait (at most `timeout`) for the relays of an exited process to pass on its last lines,
    /// so that they come before its exit is announced.
    fn drain(&self, timeout: Duration) {
        let deadline = Instant::now() + timeout;
        while self.relays.iter().any(|r| !r.is_finished()) && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

impl Launched {
    fn signal(&self, signal: libc::c_int) {
        let pid = self.child.id() as libc::pid_t;
        unsafe {
            libc::kill(if self.own_group { -pid } else { pid }, signal);
        }
    }
}

/// A process of its own (`gbar launch-watchdog`, [`watchdog_main`]) that stops the launch's
/// processes if the launcher dies without doing so (SIGKILL, a crash): the launcher tells it
/// each process it starts on a pipe, and `done` at its normal end; the pipe's end without
/// `done` means the launcher is gone. (A parent-death signal would reach only the launcher's
/// direct children, not what they started, and could not escalate to SIGKILL.)
struct Watchdog {
    child: Child,
    pipe: std::process::ChildStdin,
}

impl Watchdog {
    fn start(gbar: &Path) -> Option<Watchdog> {
        use std::os::unix::process::CommandExt;
        let mut child = Command::new(gbar)
            .arg("launch-watchdog")
            .process_group(0)
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .ok()?;
        let pipe = child.stdin.take()?;
        Some(Watchdog { child, pipe })
    }

    /// Guard a started process: its process group (`group`) or itself.
    fn guard(&mut self, pid: u32, group: bool) {
        let _ = writeln!(self.pipe, "{} {pid}", if group { "group" } else { "pid" });
        let _ = self.pipe.flush();
    }

    /// The launch ended normally: nothing to stop.
    fn done(mut self) {
        let _ = writeln!(self.pipe, "done");
        drop(self.pipe);
        let _ = self.child.wait();
    }
}

/// `gbar launch-watchdog`: reads `group PID` and `pid PID` lines on standard input until `done`
/// (exit) or the end of input (the launcher is gone): then SIGTERM to each, SIGKILL 2 s later.
pub fn watchdog_main() -> i32 {
    let mut guarded: Vec<libc::pid_t> = Vec::new();
    let stdin = std::io::stdin();
    for line in stdin.lock().lines() {
        let Ok(line) = line else { break };
        let mut words = line.split_whitespace();
        match (words.next(), words.next().and_then(|p| p.parse::<libc::pid_t>().ok())) {
            (Some("done"), _) => return 0,
            (Some("group"), Some(p)) if p > 0 => guarded.push(-p),
            (Some("pid"), Some(p)) if p > 0 => guarded.push(p),
            _ => {}
        }
    }
    for signal in [libc::SIGTERM, libc::SIGKILL] {
        for &p in &guarded {
            unsafe { libc::kill(p, signal) };
        }
        std::thread::sleep(Duration::from_secs(2));
    }
    0
}

/// ROS 2's log directory rule (`_get_logging_directory`): `$ROS_LOG_DIR`, else `$ROS_HOME/log`,
/// else `~/.ros/log`, an empty variable counting as unset and a leading `~` as the home
/// directory; a directory per launch below it.
fn log_dir() -> anyhow::Result<PathBuf> {
    let var = |k: &str| std::env::var_os(k).filter(|v| !v.is_empty());
    let home = || var("HOME").map(PathBuf::from).ok_or_else(|| anyhow!("HOME is not set"));
    let expand = |p: std::ffi::OsString| -> anyhow::Result<PathBuf> {
        let s = p.to_string_lossy();
        Ok(match s.strip_prefix('~') {
            Some(rest) if rest.is_empty() || rest.starts_with('/') => home()?.join(rest.trim_start_matches('/')),
            _ => PathBuf::from(p),
        })
    };
    let base = match (var("ROS_LOG_DIR"), var("ROS_HOME")) {
        (Some(d), _) => expand(d)?,
        (None, Some(h)) => expand(h)?.join("log"),
        (None, None) => home()?.join(".ros").join("log"),
    };
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    Ok(base.join(format!("gbar-launch-{secs}-{}", std::process::id())))
}

/// Where the lines of one of a process's outputs go.
struct Relay {
    /// `NAME-N`, in the files.
    name: String,
    /// The screen's prefix, `[NAME-N]`.
    tag: String,
    screen: bool,
    /// To `launch.log`, each line after its time.
    log: bool,
    /// While set, screen lines go to `launch.log` instead.
    terminal_taken: Arc<AtomicBool>,
    launch_log: SharedFile,
    /// `NAME-N-stdout.log` or `NAME-N-stderr.log`.
    own: Option<SharedFile>,
    /// `NAME-N.log`, both outputs.
    combined: Option<SharedFile>,
}

/// Copy lines from a child's pipe or pty to their destinations. Bytes that are not UTF-8 are
/// replaced, not a reason to stop reading (the child would then block on a full pipe); a pty's
/// line ends (`\r\n`) are a line's end; what follows the last line end is relayed as a line
/// when the output ends. A pty's master reads an error once the child has closed it: the end,
/// as for a pipe.
fn relay(pipe: impl std::io::Read + Send + 'static, r: Relay) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        let mut reader = BufReader::new(pipe);
        let mut bytes = Vec::new();
        loop {
            bytes.clear();
            let end = !matches!(reader.read_until(b'\n', &mut bytes), Ok(n) if n > 0);
            if bytes.is_empty() {
                break;
            }
            let text = String::from_utf8_lossy(&bytes);
            let line = text.trim_end_matches(['\n', '\r']);
            let named = format!("[{}] {line}", r.name);
            let on_screen = r.screen && !r.terminal_taken.load(Ordering::Relaxed);
            if r.log || (r.screen && !on_screen) {
                append(&r.launch_log, &format!("{} {named}", stamp()));
            }
            for f in [&r.own, &r.combined].into_iter().flatten() {
                append(f, &named);
            }
            if on_screen {
                screen(&format!("{} {line}", r.tag));
            }
            if end {
                break;
            }
        }
    })
}

/// ROS 2's shutdown of a process: SIGINT, SIGTERM after 5 s (`sigterm_timeout`), SIGKILL 5 s
/// later (`sigkill_timeout`), to every running child's process group.
fn stop_all(children: &mut [Launched], say: &mut Say) {
    // A process that has exited may have left children in its group: signal the group anyway.
    for c in children.iter_mut() {
        if c.own_group || c.child.try_wait().ok().flatten().is_none() {
            c.signal(libc::SIGINT);
        }
    }
    let start = Instant::now();
    let mut termed = false;
    loop {
        let running: Vec<usize> = (0..children.len())
            .filter(|&i| matches!(children[i].child.try_wait(), Ok(None)))
            .collect();
        if running.is_empty() {
            break;
        }
        if start.elapsed() > Duration::from_secs(10) {
            for i in running {
                let c = &mut children[i];
                say.line(format!(
                    "[launch] {} ignored SIGINT and SIGTERM for 10 s: killing it",
                    c.name
                ));
                c.signal(libc::SIGKILL);
                let _ = c.child.wait();
            }
            break;
        }
        if start.elapsed() > Duration::from_secs(5) && !termed {
            termed = true;
            for &i in &running {
                say.line(format!(
                    "[launch] {} still running 5 s after SIGINT: SIGTERM",
                    children[i].name
                ));
                children[i].signal(libc::SIGTERM);
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The processes of a launch file.
    fn parse(text: &str, dirname: &Path, given: &BTreeMap<String, String>) -> anyhow::Result<Vec<Process>> {
        parse_launch(text, dirname, given).map(|l| l.processes)
    }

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
        // An argument the file does not declare is taken (as ROS 2 takes it) and named, for the
        // launcher's warning.
        let l = parse_launch(FILE, dir, &given(&[("nope", "1")])).unwrap();
        assert_eq!(
            (l.undeclared, l.declared),
            (vec!["nope".to_string()], vec!["config".to_string(), "rate".to_string()])
        );
        assert!(refused("launch:\n- executable: {cmd: \"gbar 'x\"}\n", &[]).contains("unbalanced quotes"));
        // Two processes of one name run, as ROS 2 runs them: NAME-1 and NAME-2.
        let same_name = "launch:\n- executable: {cmd: a, name: n}\n- executable: {cmd: b, name: n}\n";
        let twins = parse(same_name, dir, &given(&[])).unwrap();
        assert_eq!(
            (twins[0].final_name.as_str(), twins[1].final_name.as_str()),
            ("n-1", "n-2")
        );
        assert!(refused("launch: []\n", &[]).contains("starts no process"));
        assert!(
            refused("launch:\n- executable: {cmd: a, output: tty}\n", &[])
                .contains("`output: tty`: expected screen, log, both, own_log or full")
        );
        // ROS 2's YAML launch reads `output` as a string: a map would run here and fail there.
        assert!(
            refused("launch:\n- executable: {cmd: a, output: {stdout: screen}}\n", &[])
                .contains("`output` is a map: ROS 2's YAML launch reads a string")
        );
    }
}
