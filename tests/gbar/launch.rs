//! `gbar launch`: the live demo's launch files run, prefixed, logged, stopped as ROS 2 users
//! expect (the parser's own cases are unit tests of the gbar-launch crate).

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::support::*;

// ---- gbar launch ----

/// `gbar launch FILE`, its logs under `logs` (`ROS_LOG_DIR`), not the user's `~/.ros/log`.
fn launch_cmd(file: &Path, logs: &Path) -> Command {
    let mut c = Command::new(gbar_bin());
    c.arg("launch").arg(file).env("ROS_LOG_DIR", logs);
    c
}

/// The one launch directory under `logs` and its `launch.log`.
fn launch_log(logs: &Path) -> (std::path::PathBuf, String) {
    let dirs: Vec<_> = std::fs::read_dir(logs)
        .unwrap_or_else(|e| panic!("no log directory {}: {e}", logs.display()))
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(dirs.len(), 1, "one directory per launch: {dirs:?}");
    let text = std::fs::read_to_string(dirs[0].join("launch.log")).unwrap_or_default();
    (dirs[0].clone(), text)
}

#[test]
fn launch_runs_the_replay_file_prefixes_each_line_and_ends_with_the_estimate() {
    let dir = tempfile::tempdir().unwrap();
    let config = preset("paper-walls.toml");
    let (_, reference) = reference(&config, SEED, ATOMS);
    let csv = write_csv(dir.path(), &config, SEED, ATOMS);
    let p = prefix("launch");
    let out = Proc::start(
        dir.path(),
        "launch",
        launch_cmd(&preset_path("replay.launch.yaml"), &dir.path().join("logs"))
            .arg(format!("events:={}", csv.display()))
            .arg(format!("prefix:={p}")),
    )
    .finish(Duration::from_secs(90));
    // Everything on the screen is on standard output, as ROS 2's launch writes it: its own
    // lines, the estimator's (`output: screen`) and the source's standard error (`log`).
    assert!(
        out.contains("[launch] started estimator-1") && out.contains("[launch] source-2 finished"),
        "{out}"
    );
    assert!(
        out.lines().any(|l| l.starts_with("[source-2] gbar source: published")),
        "{out}"
    );
    for line in out.lines() {
        assert!(
            ["[estimator-1] ", "[source-2] ", "[launch] "]
                .iter()
                .any(|p| line.starts_with(p)),
            "unprefixed line `{line}`"
        );
    }
    let used = format!("used {}", reference.counts().used);
    assert!(out.contains(&used), "{out}");
    let g = format!("g_mean = {:.6} m/s²", reference.estimate().unwrap().g_mean_m_s2);
    assert!(out.contains(&g), "{out}");
}

#[test]
fn launch_stops_everything_and_fails_when_one_process_fails() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("fail.launch.yaml");
    std::fs::write(
        &file,
        "launch:\n- executable: {name: sleeper, cmd: sleep 60}\n\
         - executable: {name: broken, cmd: gbar estimator --config /nonexistent.toml}\n",
    )
    .unwrap();
    let start = Instant::now();
    let o = launch_cmd(&file, &dir.path().join("logs")).output().unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(1), "{out}");
    assert!(start.elapsed() < Duration::from_secs(15), "{out}");
    assert!(
        out.contains("[broken-2] gbar: error") && out.contains("broken-2 failed"),
        "{out}"
    );
    assert!(!pid_alive(started_pid(&out, "sleeper-1")), "{out}");
}

fn started_pid(out: &str, name: &str) -> i32 {
    let line = out
        .lines()
        .find(|l| l.starts_with(&format!("[launch] started {name} (pid ")))
        .unwrap_or_else(|| panic!("no start line for {name}: {out}"));
    line.rsplit("pid ")
        .next()
        .unwrap()
        .trim_end_matches(')')
        .parse()
        .unwrap()
}

fn pid_alive(pid: i32) -> bool {
    // Reaped children vanish from /proc; a zombie would still count as stopped.
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| !s.contains(") Z "))
}

#[test]
fn launch_stops_every_process_on_sigterm_with_sigint_first_as_ros2_launch_does() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("long.launch.yaml");
    let p = prefix("sigterm");
    // `polite` says which signal reached it first (ROS 2's launch sends SIGINT, then SIGTERM
    // after 5 s; gbar launch sent SIGTERM only).
    std::fs::write(
        &file,
        format!(
            "launch:\n- arg: {{name: config}}\n- executable: {{name: sleeper, cmd: sleep 60}}\n\
             - executable:\n    name: estimator\n    cmd: gbar estimator --config $(var config) --publish iox2 --iox2-prefix {p}\n\
             - executable:\n    name: polite\n    output: screen\n    cmd: >-\n      \
             sh -c 'trap \"echo got SIGINT; exit 0\" INT; trap \"echo got SIGTERM; exit 0\" TERM;\n      \
             while true; do sleep 0.05; done'\n"
        ),
    )
    .unwrap();
    let logs = dir.path().join("logs");
    let mut child = launch_cmd(&file, &logs)
        .arg(format!("config:={}", preset_path("paper-walls.toml").display()))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Wait until the estimator says it is ready, then signal the launcher.
    let stdout = child.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        use std::io::BufRead;
        let mut all = String::new();
        for line in std::io::BufReader::new(stdout).lines().map_while(Result::ok) {
            all.push_str(&line);
            all.push('\n');
            if line.contains("estimator: ready") {
                let _ = tx.send(all.clone());
            }
        }
        let _ = tx.send(all);
    });
    let ready = rx
        .recv_timeout(Duration::from_secs(30))
        .expect("the estimator gets ready");
    let start = Instant::now();
    unsafe {
        libc::kill(child.id() as i32, libc::SIGTERM);
    }
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(start.elapsed() < Duration::from_secs(15), "launch did not stop");
        std::thread::sleep(Duration::from_millis(20));
    };
    let out = rx.recv_timeout(Duration::from_secs(5)).unwrap_or_default();
    assert!(status.success(), "{out}");
    assert!(!pid_alive(started_pid(&ready, "sleeper-1")));
    assert!(!pid_alive(started_pid(&ready, "estimator-2")));
    assert!(
        out.contains("[polite-3] got SIGINT") && !out.contains("got SIGTERM"),
        "{out}"
    );
    // The estimator stopped cleanly: it printed its final estimate, which (standard output,
    // ROS 2's default `output: log`) is in the launch's log, not on the screen.
    assert!(!out.contains("[estimator-2] events 0"), "{out}");
    let (_, log) = launch_log(&logs);
    assert!(log.contains("[estimator-2] events 0"), "{log}");
}

#[test]
fn launch_refuses_files_it_cannot_run() {
    let dir = tempfile::tempdir().unwrap();
    for (text, why) in [
        (
            "launch:\n- node: {pkg: demo, exec: talker}\n",
            "need a ROS 2 installation",
        ),
        (
            "launch:\n- executable: {cmd: gbar source --config $(var nope)}\n",
            "no argument `nope`",
        ),
        (
            "launch:\n- arg: {name: x}\n- executable: {cmd: sleep 1}\n",
            "has no default",
        ),
        ("nothing: here\n", "top-level `launch:`"),
        (
            "launch:\n- executable: {cmd: \"sleep $(find-pkg-share x)\"}\n",
            "unsupported substitution",
        ),
        (
            "launch:\n- executable: {cmd: sleep 1, output: journal}\n",
            "expected screen, log, both, own_log or full",
        ),
        (
            "launch:\n- executable: {cmd: sleep 1, on_exit: restart}\n",
            "supports `on_exit: shutdown` only",
        ),
        (
            "launch:\n- executable: {cmd: sleep 1, output: {stdout: screen}}\n",
            "ROS 2's YAML launch reads a string",
        ),
    ] {
        let file = dir.path().join("bad.launch.yaml");
        std::fs::write(&file, text).unwrap();
        let o = launch_cmd(&file, &dir.path().join("logs")).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{text}: {err}");
        assert!(err.contains(why), "{text}: {err}");
    }
    let file = dir.path().join("ok.launch.yaml");
    std::fs::write(&file, "launch:\n- executable: {cmd: sleep 0}\n").unwrap();
    // An argument the file does not declare: taken as ROS 2's launch takes it, and said.
    let o = launch_cmd(&file, &dir.path().join("logs"))
        .arg("undeclared:=1")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains("warning: argument `undeclared` is not declared by")
            && err.contains("(it declares none); ignored"),
        "{err}"
    );
    // The terminal goes to one process: a name two processes share is refused.
    let twins = dir.path().join("twins.launch.yaml");
    std::fs::write(
        &twins,
        "launch:\n- executable: {name: x, cmd: sleep 0}\n- executable: {name: x, cmd: sleep 0}\n",
    )
    .unwrap();
    let o = launch_cmd(&twins, &dir.path().join("logs"))
        .args(["--terminal", "x"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("2 processes are named x (x-1, x-2): give one of those"),
        "{err}"
    );
    // The terminal goes to a process the file starts, by name.
    let o = launch_cmd(&file, &dir.path().join("logs"))
        .args(["--terminal", "monitor"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("--terminal monitor") && err.contains("starts no process of that name (it starts sleep)"),
        "{err}"
    );
}

#[test]
fn launch_routes_each_output_as_ros2_launch_does_and_ends_when_an_on_exit_shutdown_process_exits() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("l.launch.yaml");
    let logs = dir.path().join("logs");
    // Each process is named NAME-N as ROS 2's launch names it; `sh` twice without a name is
    // sh-8 and sh-9 (a file ROS 2 runs, which was refused for two processes named `sh`).
    std::fs::write(
        &file,
        "launch:\n\
         - arg: {name: where, default: screen}\n\
         - executable: {name: quiet, cmd: \"sh -c 'echo out-of-quiet; echo err-of-quiet >&2; sleep 60'\"}\n\
         - executable: {name: loud, cmd: \"sh -c 'echo to-both'\", output: both}\n\
         - executable: {name: own, cmd: \"sh -c 'echo o; echo e >&2'\", output: own_log}\n\
         - executable: {name: bytes, cmd: \"printf 'x\\\\377y\\\\nafter\\\\n'\", output: \"$(var where)\"}\n\
         - executable:\n    name: tty\n    output: screen\n    emulate_tty: true\n    cmd: >-\n      \
             sh -c 'test -t 1 && echo stdout is a terminal; test -t 2 && echo stderr is a terminal >&2;\n      \
             test -t 0 || echo no keyboard; printf no-line-end'\n\
         - executable: {name: piped, cmd: \"sh -c 'test -t 1 || echo stdout is a pipe'\", output: screen}\n\
         - executable: {name: last, cmd: \"sh -c 'sleep 2'\", on_exit: shutdown}\n\
         - executable: {cmd: \"sh -c 'echo first sh'\", output: screen}\n\
         - executable: {cmd: \"sh -c 'echo second sh'\", output: screen}\n",
    )
    .unwrap();
    let started = Instant::now();
    let o = launch_cmd(&file, &logs).stdin(Stdio::null()).output().unwrap();
    let (out, err) = (String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "{out}{err}");
    // Everything shown is on standard output, as ROS 2's launch writes it.
    assert_eq!(err, "", "{out}");
    // `quiet` sleeps 60 s: the launch ended when `last` exited, stopping it.
    assert!(started.elapsed() < Duration::from_secs(30), "{out}");
    assert!(out.contains("last-7 has on_exit: shutdown"), "{out}");
    // `log`, ROS 2's default: standard output to the launch's log only, standard error to both.
    assert!(
        !out.contains("out-of-quiet") && out.contains("[quiet-1] err-of-quiet\n"),
        "{out}"
    );
    assert!(out.contains("[loud-2] to-both\n"), "{out}");
    // A process's lines come before its end is announced.
    let (line, end) = (out.find("[loud-2] to-both"), out.find("[launch] loud-2 finished"));
    assert!(line.is_some() && end.is_some() && line < end, "{out}");
    // A byte that is not UTF-8 does not end the relay (it used to: the rest was lost); the
    // output `$(var where)` is substituted.
    assert!(
        out.contains("[bytes-4] x\u{fffd}y\n") && out.contains("[bytes-4] after\n"),
        "{out}"
    );
    // emulate_tty: a pty for standard output and error (its \r\n read as a line's end), no
    // keyboard; without it, a pipe. The last text without a line end is a line too.
    assert!(out.contains("[tty-5] stdout is a terminal\n"), "{out}");
    assert!(out.contains("[tty-5] stderr is a terminal\n"), "{out}");
    assert!(out.contains("[tty-5] no keyboard\n"), "{out}");
    assert!(out.contains("[tty-5] no-line-end\n"), "{out}");
    assert!(out.contains("[piped-6] stdout is a pipe\n"), "{out}");
    assert!(
        out.contains("[sh-8] first sh\n") && out.contains("[sh-9] second sh\n"),
        "{out}"
    );
    assert!(!out.contains('\r'), "{out:?}");
    // Each line whole: every line of the screen starts with a tag.
    for line in out.lines() {
        assert!(line.starts_with('['), "a line broken or merged: `{line}` in\n{out}");
    }
    // own_log: files of its own, in nothing else.
    assert!(!out.contains("[own"), "{out}");
    let (run_dir, log) = launch_log(&logs);
    let stamped = |line: &str| {
        log.lines().any(|l| {
            l.split_once(' ')
                .is_some_and(|(t, rest)| t.parse::<f64>().is_ok_and(|t| t > 1.7e9) && rest == line)
        })
    };
    for line in ["[quiet-1] out-of-quiet", "[quiet-1] err-of-quiet", "[loud-2] to-both"] {
        assert!(stamped(line), "`{line}` is not in launch.log after its time:\n{log}");
    }
    assert!(log.contains("[launch] started quiet-1 (pid "), "{log}");
    assert!(
        !log.contains("[own-3]") && !log.contains("[tty-5]") && !log.contains("[bytes-4]"),
        "{log}"
    );
    let read = |name: &str| std::fs::read_to_string(run_dir.join(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
    assert_eq!(read("own-3-stdout.log"), "[own-3] o\n");
    assert_eq!(read("own-3-stderr.log"), "[own-3] e\n");
    let both = read("own-3.log");
    assert!(both.contains("[own-3] o\n") && both.contains("[own-3] e\n"), "{both}");
    assert!(!run_dir.join("quiet-1.log").exists() && !run_dir.join("loud-2-stdout.log").exists());
}

#[test]
fn processes_follow_ros2_launchs_overrides_and_die_with_a_killed_launcher() {
    let dir = tempfile::tempdir().unwrap();
    let logs = dir.path().join("logs");
    let file = dir.path().join("o.launch.yaml");
    std::fs::write(
        &file,
        "launch:\n- executable: {name: p, cmd: \"sh -c 'test -t 1 && echo on a pty; echo shown'\", output: screen}\n",
    )
    .unwrap();
    // OVERRIDE_LAUNCH_PROCESS_OUTPUT=log over the file's `screen`, and emulate_tty:=true over
    // every process's emulate_tty (ROS 2's ExecuteLocal).
    let o = launch_cmd(&file, &logs)
        .env("OVERRIDE_LAUNCH_PROCESS_OUTPUT", "log")
        .arg("emulate_tty:=true")
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success() && !out.contains("shown"), "{out}");
    let (_, log) = launch_log(&logs);
    assert!(log.contains("[p-1] on a pty") && log.contains("[p-1] shown"), "{log}");
    // An empty ROS_LOG_DIR counts as unset, and ROS_HOME's `~` is the home directory.
    let home = tempfile::tempdir().unwrap();
    let o = Command::new(gbar_bin())
        .arg("launch")
        .arg(&file)
        .env("ROS_LOG_DIR", "")
        .env("ROS_HOME", "~/ros-home")
        .env("HOME", home.path())
        .current_dir(dir.path())
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(home.path().join("ros-home/log").is_dir(), "no ~/ros-home/log");
    let here: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(
        !here.iter().any(|n| n == "~" || n.starts_with("gbar-launch")),
        "{here:?}"
    );
    // A launcher killed with SIGKILL takes its processes with it, and what they started (a
    // shell's background job; the first pass stopped the shell only, and with SIGTERM only,
    // which `stubborn` ignores).
    let file = dir.path().join("k.launch.yaml");
    std::fs::write(
        &file,
        "launch:\n- executable: {name: sleeper, cmd: \"sh -c 'sleep 61 & echo job $!; sleep 60'\", output: screen}\n\
         - executable:\n    name: stubborn\n    output: screen\n    cmd: >-\n      \
             sh -c 'trap \"\" INT TERM; echo ready; while true; do sleep 0.05; done'\n",
    )
    .unwrap();
    let mut child = launch_cmd(&file, &logs).stdout(Stdio::piped()).spawn().unwrap();
    let mut seen = String::new();
    {
        use std::io::BufRead;
        let mut r = std::io::BufReader::new(child.stdout.take().unwrap());
        while !(seen.contains("[sleeper-1] job ") && seen.contains("[stubborn-2] ready")) {
            let mut line = String::new();
            assert!(r.read_line(&mut line).unwrap() > 0, "{seen}");
            seen.push_str(&line);
        }
    }
    let job: i32 = seen
        .lines()
        .find_map(|l| l.strip_prefix("[sleeper-1] job "))
        .unwrap()
        .trim()
        .parse()
        .unwrap();
    let pids = [started_pid(&seen, "sleeper-1"), started_pid(&seen, "stubborn-2"), job];
    unsafe { libc::kill(child.id() as i32, libc::SIGKILL) };
    let _ = child.wait();
    let deadline = Instant::now() + Duration::from_secs(8);
    while pids.iter().any(|&p| pid_alive(p)) && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20));
    }
    for p in pids {
        assert!(!pid_alive(p), "pid {p} outlived its killed launcher:\n{seen}");
    }
}

#[test]
fn the_live_demo_runs_without_a_terminal_as_ros2_launch_runs_it_and_ends_by_itself() {
    // No terminal (CI, a service, `ros2 launch` in a script): the monitor prints lines, the
    // estimator stops 5 s after the last event, the monitor then ends and with it the demo.
    // `--terminal monitor` asks for a terminal there is not: said, and the file's way kept.
    enter_private_network();
    let dir = tempfile::tempdir().unwrap();
    let logs = dir.path().join("logs");
    let demo = preset_path("live-demo.launch.yaml");
    let p = prefix("demo_plain");
    let started = Instant::now();
    let o = launch_cmd(&demo, &logs)
        .args([
            "atoms:=120",
            "rate:=200",
            &format!("prefix:={p}"),
            "--terminal",
            "monitor",
        ])
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let (out, err) = (String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "{out}{err}");
    assert!(started.elapsed() < Duration::from_secs(60), "{err}");
    assert!(
        out.contains("[launch] not in a terminal: monitor-3 runs as the launch file says"),
        "{out}"
    );
    assert!(out.contains("[launch] monitor-3 has on_exit: shutdown"), "{out}");
    // The source's and the estimator's log lines (standard error) are on the screen, as ROS 2's
    // `output: log` has them; the estimator's final estimate (standard output) in launch.log.
    assert!(out.contains("[source-2] gbar source: published 120 events"), "{out}");
    let (_, log) = launch_log(&logs);
    let summary = log
        .lines()
        .rev()
        .find_map(|l| {
            l.split_once(" [estimator-1] ")
                .map(|(_, s)| s)
                .filter(|s| s.starts_with("gbar estimator: run") && s.contains(" used "))
        })
        .unwrap_or_else(|| panic!("no final estimate in launch.log:\n{log}"));
    // The monitor's lines, prefixed, end with the estimator gone and the same numbers.
    let last = out
        .lines()
        .rfind(|l| l.starts_with("[monitor-3] gbar monitor · GONE"))
        .unwrap_or_else(|| panic!("no monitor line:\n{out}"));
    assert!(last.contains("GONE") && last.contains("received 120"), "{out}");
    let used = |text: &str| {
        let at = text.find("used ").unwrap_or_else(|| panic!("no `used` in {text}")) + 5;
        text[at..]
            .split(|c: char| !c.is_ascii_digit())
            .next()
            .unwrap()
            .to_string()
    };
    assert_eq!(used(last), used(summary), "{last}\n{summary}");
}
