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
    let err = std::fs::read_to_string(dir.path().join("launch.err")).unwrap();
    assert!(
        err.contains("[launch] started estimator") && err.contains("[launch] source finished"),
        "{err}"
    );
    assert!(
        err.lines().any(|l| l.starts_with("[source   ] gbar source: published")),
        "{err}"
    );
    for line in out.lines() {
        assert!(line.starts_with("[estimator] "), "unprefixed line `{line}`");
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
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(start.elapsed() < Duration::from_secs(15), "{err}");
    assert!(
        err.contains("[broken ] gbar: error") && err.contains("broken failed"),
        "{err}"
    );
    assert!(!pid_alive(started_pid(&err, "sleeper")), "{err}");
}

fn started_pid(stderr: &str, name: &str) -> i32 {
    let line = stderr
        .lines()
        .find(|l| l.starts_with(&format!("[launch] started {name} (pid ")))
        .unwrap_or_else(|| panic!("no start line for {name}: {stderr}"));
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
fn launch_stops_every_process_on_sigterm() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("long.launch.yaml");
    let p = prefix("sigterm");
    std::fs::write(
        &file,
        format!(
            "launch:\n- arg: {{name: config}}\n- executable: {{name: sleeper, cmd: sleep 60}}\n\
             - executable:\n    name: estimator\n    cmd: gbar estimator --config $(var config) --publish iox2 --iox2-prefix {p}\n"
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
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        use std::io::BufRead;
        let mut all = String::new();
        for line in std::io::BufReader::new(stderr).lines().map_while(Result::ok) {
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
    let rest = rx.recv_timeout(Duration::from_secs(5)).unwrap_or_default();
    assert!(status.success(), "{ready}{rest}");
    assert!(!pid_alive(started_pid(&ready, "sleeper")));
    assert!(!pid_alive(started_pid(&ready, "estimator")));
    // The estimator stopped cleanly: it printed its final estimate, which (standard output,
    // ROS 2's default `output: log`) is in the launch's log, not on the screen.
    let out = std::io::read_to_string(child.stdout.take().unwrap()).unwrap();
    assert!(!out.contains("[estimator] events 0"), "{out}");
    let (_, log) = launch_log(&logs);
    assert!(log.contains("[estimator] events 0"), "{log}");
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
    let o = launch_cmd(&file, &dir.path().join("logs"))
        .arg("undeclared:=1")
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("not declared"));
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
    std::fs::write(
        &file,
        "launch:\n\
         - executable: {name: quiet, cmd: \"sh -c 'echo out-of-quiet; echo err-of-quiet >&2; sleep 60'\"}\n\
         - executable: {name: loud, cmd: \"sh -c 'echo to-both'\", output: both}\n\
         - executable: {name: own, cmd: \"sh -c 'echo o; echo e >&2'\", output: own_log}\n\
         - executable: {name: bytes, cmd: \"printf 'x\\\\377y\\\\nafter\\\\n'\", output: screen}\n\
         - executable:\n    name: tty\n    output: screen\n    emulate_tty: true\n    cmd: >-\n      \
             sh -c 'test -t 1 && echo stdout is a terminal; test -t 2 && echo stderr is a terminal >&2;\n      \
             test -t 0 || echo no keyboard'\n\
         - executable: {name: piped, cmd: \"sh -c 'test -t 1 || echo stdout is a pipe'\", output: screen}\n\
         - executable: {name: last, cmd: \"sh -c 'sleep 2'\", on_exit: shutdown}\n",
    )
    .unwrap();
    let started = Instant::now();
    let o = launch_cmd(&file, &logs).stdin(Stdio::null()).output().unwrap();
    let (out, err) = (String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "{out}{err}");
    // `quiet` sleeps 60 s: the launch ended when `last` exited, stopping it.
    assert!(started.elapsed() < Duration::from_secs(30), "{err}");
    assert!(err.contains("last has on_exit: shutdown"), "{err}");
    // `log`, ROS 2's default: standard output to the launch's log only, standard error to both.
    assert!(
        !out.contains("out-of-quiet") && err.contains("[quiet] err-of-quiet"),
        "{out}{err}"
    );
    assert!(out.contains("[loud ] to-both"), "{out}");
    // A byte that is not UTF-8 does not end the relay (it used to: the rest was lost).
    assert!(
        out.contains("[bytes] x\u{fffd}y\n") && out.contains("[bytes] after\n"),
        "{out}"
    );
    // emulate_tty: a pty for standard output and error (its \r\n read as a line's end), no
    // keyboard; without it, a pipe.
    assert!(out.contains("[tty  ] stdout is a terminal\n"), "{out}");
    assert!(err.contains("[tty  ] stderr is a terminal\n"), "{err}");
    assert!(out.contains("[tty  ] no keyboard\n"), "{out}");
    assert!(out.contains("[piped] stdout is a pipe\n"), "{out}");
    assert!(!out.contains('\r') && !err.contains('\r'), "{out:?}{err:?}");
    // own_log: files of its own, in nothing else.
    assert!(!out.contains("[own") && !err.contains("[own"), "{out}{err}");
    let (run_dir, log) = launch_log(&logs);
    let stamped = |line: &str| {
        log.lines().any(|l| {
            l.split_once(' ')
                .is_some_and(|(t, rest)| t.parse::<f64>().is_ok_and(|t| t > 1.7e9) && rest == line)
        })
    };
    for line in ["[quiet] out-of-quiet", "[quiet] err-of-quiet", "[loud] to-both"] {
        assert!(stamped(line), "`{line}` is not in launch.log after its time:\n{log}");
    }
    assert!(log.contains("[launch] started quiet (pid "), "{log}");
    assert!(
        !log.contains("[own]") && !log.contains("[tty]") && !log.contains("[bytes]"),
        "{log}"
    );
    let read = |name: &str| std::fs::read_to_string(run_dir.join(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
    assert_eq!(read("own-stdout.log"), "[own] o\n");
    assert_eq!(read("own-stderr.log"), "[own] e\n");
    let both = read("own.log");
    assert!(both.contains("[own] o\n") && both.contains("[own] e\n"), "{both}");
    assert!(!run_dir.join("quiet.log").exists() && !run_dir.join("loud-stdout.log").exists());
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
        err.contains("[launch] not in a terminal: monitor runs as the launch file says"),
        "{err}"
    );
    assert!(err.contains("[launch] monitor has on_exit: shutdown"), "{err}");
    // The source's and the estimator's log lines (standard error) are on the screen, as ROS 2's
    // `output: log` has them; the estimator's final estimate (standard output) in launch.log.
    assert!(err.contains("[source   ] gbar source: published 120 events"), "{err}");
    let (_, log) = launch_log(&logs);
    let summary = log
        .lines()
        .rev()
        .find_map(|l| {
            l.split_once(" [estimator] ")
                .map(|(_, s)| s)
                .filter(|s| s.starts_with("gbar estimator: run") && s.contains(" used "))
        })
        .unwrap_or_else(|| panic!("no final estimate in launch.log:\n{log}"));
    // The monitor's lines, prefixed, end with the estimator gone and the same numbers.
    let last = out
        .lines()
        .rfind(|l| l.starts_with("[monitor  ] "))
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
