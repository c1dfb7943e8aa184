//! `gbar launch`: the live demo's launch files run, prefixed, logged, stopped as ROS 2 users
//! expect (the parser's own cases are unit tests of the gbar-launch crate).

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::support::*;

// ---- gbar launch ----

fn launch_cmd(file: &Path) -> Command {
    let mut c = Command::new(gbar_bin());
    c.arg("launch").arg(file);
    c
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
        launch_cmd(&preset_path("replay.launch.yaml"))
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
    let o = launch_cmd(&file).output().unwrap();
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
    let mut child = launch_cmd(&file)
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
    // The estimator stopped cleanly: it printed its final estimate.
    let out = std::io::read_to_string(child.stdout.take().unwrap()).unwrap();
    assert!(out.contains("[estimator] events 0"), "{out}");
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
            "expected screen, log or both",
        ),
        (
            "launch:\n- executable: {cmd: sleep 1, on_exit: restart}\n",
            "supports `on_exit: shutdown` only",
        ),
        (
            "launch:\n- executable: {cmd: sleep 1, name: a, emulate_tty: true}\n\
             - executable: {cmd: sleep 1, name: b, emulate_tty: true}\n",
            "only one process can have the terminal",
        ),
    ] {
        let file = dir.path().join("bad.launch.yaml");
        std::fs::write(&file, text).unwrap();
        let o = launch_cmd(&file).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{text}: {err}");
        assert!(err.contains(why), "{text}: {err}");
    }
    let file = dir.path().join("ok.launch.yaml");
    std::fs::write(&file, "launch:\n- executable: {cmd: sleep 0}\n").unwrap();
    let o = launch_cmd(&file).arg("undeclared:=1").output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("not declared"));
}

#[test]
fn launch_writes_log_outputs_to_ros_log_dir_and_ends_when_an_on_exit_shutdown_process_exits() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("l.launch.yaml");
    std::fs::write(
        &file,
        "launch:\n\
         - executable: {name: quiet, cmd: \"sh -c 'echo to-the-log; sleep 60'\", output: log}\n\
         - executable: {name: loud, cmd: \"sh -c 'echo to-both'\", output: both}\n\
         - executable: {name: last, cmd: \"sh -c 'sleep 0.5'\", on_exit: shutdown}\n",
    )
    .unwrap();
    let started = Instant::now();
    let o = launch_cmd(&file)
        .env("ROS_LOG_DIR", dir.path().join("logs"))
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let (out, err) = (String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "{out}{err}");
    // `quiet` sleeps 60 s: the launch ended when `last` exited, stopping it.
    assert!(started.elapsed() < Duration::from_secs(30), "{err}");
    assert!(err.contains("last has on_exit: shutdown"), "{err}");
    assert!(!out.contains("to-the-log") && out.contains("[loud ] to-both"), "{out}");
    let run_dir = std::fs::read_dir(dir.path().join("logs"))
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    assert_eq!(
        std::fs::read_to_string(run_dir.join("quiet.log")).unwrap(),
        "to-the-log\n"
    );
    assert_eq!(std::fs::read_to_string(run_dir.join("loud.log")).unwrap(), "to-both\n");
    assert!(!run_dir.join("last.log").exists());
}
