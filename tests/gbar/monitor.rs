//! `gbar monitor` in a real terminal: tmux runs it in a pane (a private tmux server per test),
//! real nodes feed it over iceoryx2 or ROS 2, and the pane's text is compared with what the
//! estimator itself printed. The pane's shell records the monitor's exit code and `stty -a`
//! after it, so "the terminal is left clean" is checked, not assumed.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use gbar::constants::G0_M_S2;
use gbar::live::monitor::Expectation;

use crate::support::{
    Proc, enter_private_network, estimator_cmd_idle, gbar_bin, prefix, python, reference, source_cmd_atoms,
};
use crate::{preset, preset_path};

/// A tmux server of its own (socket `-L name`) with one session running `command`.
struct Tmux {
    socket: String,
}

impl Tmux {
    fn start(name: &str, width: u16, height: u16, command: &str) -> Tmux {
        let t = Tmux {
            socket: format!("gbar-test-{name}-{}", std::process::id()),
        };
        t.run(&[
            "new-session",
            "-d",
            "-s",
            "main",
            "-x",
            &width.to_string(),
            "-y",
            &height.to_string(),
            command,
        ]);
        t
    }

    fn run(&self, args: &[&str]) -> String {
        let out = Command::new("tmux")
            .args(["-L", &self.socket, "-f", "/dev/null"])
            .args(args)
            .output()
            .expect("tmux runs (./scripts/test installs it)");
        assert!(
            out.status.success(),
            "tmux {args:?} failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).into_owned()
    }

    fn screen(&self) -> String {
        self.run(&["capture-pane", "-p", "-t", "main"])
    }

    /// Poll the pane until `ok` holds; panic with the last screen after `timeout`.
    fn wait_for(&self, what: &str, timeout: Duration, ok: impl Fn(&str) -> bool) -> String {
        let deadline = Instant::now() + timeout;
        loop {
            let s = self.screen();
            if ok(&s) {
                return s;
            }
            assert!(
                Instant::now() < deadline,
                "the monitor did not show {what} within {timeout:?}; the pane shows:\n{s}"
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// Poll until `ok` holds and the pane shows every one of `lines`, and return that screen.
    /// tmux can be captured in the middle of a redraw (the top of a new frame over the bottom of
    /// none yet), so a screen that meets `ok` but lacks a line is read again until `timeout`.
    fn wait_for_lines(&self, what: &str, timeout: Duration, ok: impl Fn(&str) -> bool, lines: &[String]) -> String {
        let deadline = Instant::now() + timeout;
        loop {
            let s = self.screen();
            if ok(&s) && lines.iter().all(|l| s.contains(l.as_str())) {
                return s;
            }
            if Instant::now() >= deadline {
                assert!(ok(&s), "the monitor did not show {what} within {timeout:?}:\n{s}");
                assert_shows(&s, lines);
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    fn resize(&self, width: u16, height: u16) {
        self.run(&[
            "resize-window",
            "-t",
            "main",
            "-x",
            &width.to_string(),
            "-y",
            &height.to_string(),
        ]);
    }

    fn keys(&self, keys: &str) {
        self.run(&["send-keys", "-t", "main", keys]);
    }

    fn format(&self, f: &str) -> String {
        self.run(&["display-message", "-p", "-t", "main", f]).trim().to_string()
    }
}

impl Drop for Tmux {
    fn drop(&mut self) {
        let _ = Command::new("tmux").args(["-L", &self.socket, "kill-server"]).output();
    }
}

/// The pane's command: the monitor, then its exit code and the terminal's modes.
fn pane_command(dir: &Path, monitor_args: &str) -> String {
    format!(
        "{} monitor {monitor_args}; echo \"monitor exited with $?\"; stty -a > {}; sleep 600",
        gbar_bin(),
        dir.join("stty.txt").display()
    )
}

/// `gbar <command> --config paper-walls.toml`, the configuration of every run here.
fn node(command: &str) -> Command {
    let mut c = Command::new(gbar_bin());
    c.args([command, "--config"]).arg(preset_path("paper-walls.toml"));
    c
}

/// What the estimator printed (`--json`), as the monitor must show it.
fn expected_lines(v: &serde_json::Value) -> Vec<String> {
    let f = |k: &str| v[k].as_f64().unwrap_or_else(|| panic!("{k} in {v}"));
    let ci = |k: &str, i: usize| v[k][i].as_f64().unwrap();
    vec![
        format!(
            "received {} · used {} · rejected {} · duplicate {} · conflicting 0 · missing {}",
            v["n_events"], v["n_used"], v["n_rejected"], v["n_duplicate"], v["n_missing"]
        ),
        format!("ǧ = {:.4} ± {:.4} m/s²", f("g_mean_m_s2"), f("g_std_m_s2")),
        format!(
            "ǧ/9.81 = {:.5} ± {:.5}",
            f("g_mean_m_s2") / G0_M_S2,
            f("g_std_m_s2") / G0_M_S2
        ),
        format!("68 %  [{:.4}, {:.4}] m/s²", ci("ci68_m_s2", 0), ci("ci68_m_s2", 1)),
        format!("95 %  [{:.4}, {:.4}] m/s²", ci("ci95_m_s2", 0), ci("ci95_m_s2", 1)),
        format!(
            "[{:.5}, {:.5}] × 9.81",
            ci("ci95_m_s2", 0) / G0_M_S2,
            ci("ci95_m_s2", 1) / G0_M_S2
        ),
        format!("maximum of the likelihood {:.4} m/s²", f("g_mle_m_s2")),
    ]
}

fn assert_shows(screen: &str, lines: &[String]) {
    for l in lines {
        assert!(
            screen.contains(l.as_str()),
            "the monitor does not show `{l}`:\n{screen}"
        );
    }
}

/// The pane's width as drawn: the top border line's length.
fn drawn_width(screen: &str) -> usize {
    screen.lines().next().map_or(0, |l| l.chars().count())
}

/// After the monitor exited: code 0, the normal screen back, cursor shown, cooked mode with echo.
fn assert_left_clean(tmux: &Tmux, dir: &Path) {
    tmux.wait_for("its exit code", Duration::from_secs(10), |s| {
        s.contains("monitor exited with")
    });
    let s = tmux.screen();
    assert!(s.contains("monitor exited with 0"), "{s}");
    assert_eq!(tmux.format("#{alternate_on}"), "0", "still on the alternate screen");
    assert_eq!(tmux.format("#{cursor_flag}"), "1", "cursor left hidden");
    let stty_path = dir.join("stty.txt");
    let deadline = Instant::now() + Duration::from_secs(5);
    while !stty_path.exists() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(100));
    let stty = std::fs::read_to_string(&stty_path).unwrap();
    let modes: Vec<&str> = stty.split_whitespace().collect();
    for m in ["icanon", "echo", "isig", "icrnl", "opost"] {
        assert!(modes.contains(&m), "terminal left with -{m} (raw mode):\n{stty}");
    }
}

#[test]
fn monitor_under_tmux_shows_the_estimators_numbers_silent_and_gone_follows_resizes_and_quits_on_q() {
    let dir = tempfile::tempdir().unwrap();
    let p = prefix("monitor");
    let config_path = preset_path("paper-walls.toml");
    let config = preset("paper-walls.toml");
    // Started before the estimator: it waits.
    let tmux = Tmux::start(
        "iox2",
        120,
        40,
        &pane_command(
            dir.path(),
            &format!("--iox2-prefix {p} --config {}", config_path.display()),
        ),
    );
    tmux.wait_for("that it waits for an estimator", Duration::from_secs(20), |s| {
        s.contains("WAITING")
    });
    // The estimator stays 8 s after the last event: longer than the monitor's 5 s to "silent".
    let est = Proc::start(
        dir.path(),
        "estimator",
        node("estimator")
            .args(["--input", "iox2", "--publish", "iox2", "--iox2-prefix", &p])
            .args(["--exit-when-idle", "8", "--json"]),
    );
    let src = Proc::start(
        dir.path(),
        "source",
        node("source")
            .args(["--atoms", "600", "--seed", "31", "--rate", "300", "--transport", "iox2"])
            .args(["--wait-for-readers", "1", "--wait-timeout", "20", "--iox2-prefix", &p]),
    );
    tmux.wait_for("LIVE during the run", Duration::from_secs(20), |s| s.contains("LIVE"));
    src.finish(Duration::from_secs(60));
    tmux.wait_for("SILENT once no estimate came for 5 s", Duration::from_secs(20), |s| {
        s.contains("SILENT")
    });
    let json = est.finish(Duration::from_secs(60));
    let v: serde_json::Value = serde_json::from_str(json.trim()).unwrap();
    let expected = expected_lines(&v);
    // The Cramér–Rao expectation for the configuration, and both plots.
    let n_used = v["n_used"].as_u64().unwrap();
    let crb = Expectation::of(&config).sigma_m_s2(n_used);
    let full: Vec<String> = [
        format!("Cramér–Rao σ ≥ {crb:.4} m/s² at N = {n_used}"),
        format!("after {n_used} events used"),
        "normalised likelihood ℓ(g)".into(),
        "N (log)".into(),
        "events/s · last event".into(),
    ]
    .into_iter()
    .chain(expected.iter().cloned())
    .collect();
    let screen = tmux.wait_for_lines(
        "GONE after the estimator exited",
        Duration::from_secs(20),
        |s| s.contains("GONE"),
        &full,
    );
    assert_eq!(drawn_width(&screen), 120, "{screen}");

    // Smaller: the layout follows, the numbers stay, nothing is drawn beyond the edge.
    tmux.resize(80, 24);
    let small = tmux.wait_for_lines(
        "a redraw at 80 columns",
        Duration::from_secs(10),
        |s| drawn_width(s) == 80,
        &expected[..2],
    );
    assert!(small.lines().all(|l| l.chars().count() <= 80), "{small}");
    assert_eq!(small.lines().count(), 24, "{small}");
    // Larger: the plots come back.
    tmux.resize(160, 50);
    tmux.wait_for_lines(
        "a redraw at 160 columns",
        Duration::from_secs(10),
        |s| drawn_width(s) == 160,
        &[&expected[..], &["normalised likelihood ℓ(g)".into(), "N (log)".into()]].concat(),
    );

    tmux.keys("q");
    assert_left_clean(&tmux, dir.path());
}

#[test]
fn monitor_over_ros2_starts_after_the_run_from_the_latched_state_and_quits_on_ctrl_c() {
    enter_private_network();
    let dir = tempfile::tempdir().unwrap();
    let p = prefix("monitor_ros");
    let config = preset("paper-walls.toml");
    let (_, reference) = reference(&config, 32, 400);
    let est = Proc::start(
        dir.path(),
        "estimator",
        node("estimator")
            .args([
                "--input",
                "iox2",
                "--publish",
                "ros2",
                "--iox2-prefix",
                &p,
                "--domain-id",
                "24",
            ])
            .args(["--exit-when-idle", "6", "--json"]),
    );
    Proc::start(
        dir.path(),
        "source",
        node("source")
            .args([
                "--atoms",
                "400",
                "--seed",
                "32",
                "--rate",
                "4000",
                "--transport",
                "iox2",
            ])
            .args(["--wait-for-readers", "1", "--wait-timeout", "20", "--iox2-prefix", &p]),
    )
    .finish(Duration::from_secs(60));
    // Both monitors join after the last event: the dashboard, and a plain one (no terminal).
    let tmux = Tmux::start(
        "ros2",
        120,
        40,
        &pane_command(dir.path(), "--input ros2 --domain-id 24"),
    );
    let plain = Proc::start(
        dir.path(),
        "plain",
        Command::new(gbar_bin()).args(["monitor", "--input", "ros2", "--domain-id", "24"]),
    );
    let used = format!("used {}", reference.counts().used);
    let latched = tmux.wait_for("the latched final estimate", Duration::from_secs(30), |s| {
        s.contains(&used)
    });
    assert!(latched.contains("ROS 2, domain 24"), "{latched}");
    assert!(latched.contains("Cramér–Rao bound: give --config"), "{latched}");
    let json = est.finish(Duration::from_secs(60));
    let v: serde_json::Value = serde_json::from_str(json.trim()).unwrap();
    assert_eq!(v["n_used"], reference.counts().used);
    let expected = expected_lines(&v);
    tmux.wait_for_lines(
        "GONE after the estimator exited",
        Duration::from_secs(40),
        |s| s.contains("GONE"),
        &expected,
    );
    // Without a terminal the monitor prints lines and ends by itself once the estimator is gone.
    let lines = plain.finish(Duration::from_secs(40));
    let last = lines.lines().last().unwrap_or_default();
    assert!(last.contains("GONE"), "{lines}");
    // The estimate and both intervals (the intervals were missing from the plain line).
    assert_shows(last, &[&expected[..2], &expected[3..5]].concat());

    tmux.keys("C-c");
    assert_left_clean(&tmux, dir.path());
}

/// The number after `key` in `text` (`used 61` → 61).
fn number_after(text: &str, key: &str) -> f64 {
    let at = text.find(key).unwrap_or_else(|| panic!("no `{key}` in:\n{text}")) + key.len();
    let s: String = text[at..]
        .trim_start()
        .chars()
        .take_while(|c| c.is_ascii_digit() || *c == '.' || *c == '-')
        .collect();
    s.parse()
        .unwrap_or_else(|_| panic!("no number after `{key}` in:\n{text}"))
}

#[test]
fn the_live_demo_launched_with_terminal_monitor_gives_the_monitor_the_terminal_logs_the_others_and_ends_on_q() {
    enter_private_network();
    let dir = tempfile::tempdir().unwrap();
    let p = prefix("demo");
    let demo = Path::new(env!("CARGO_MANIFEST_DIR")).join("launch_configs/live-demo.launch.yaml");
    let tmux = Tmux::start(
        "demo",
        120,
        40,
        &format!(
            "ROS_LOG_DIR={logs} {bin} launch {demo} --terminal monitor atoms:=150 rate:=75 prefix:={p}; \
             echo \"launch exited with $?\"; stty -a > {stty}; sleep 600",
            logs = dir.path().join("logs").display(),
            bin = gbar_bin(),
            demo = demo.display(),
            stty = dir.path().join("stty.txt").display(),
        ),
    );
    // The estimator exits 5 s after the last event; the monitor then shows its last state.
    let screen = tmux.wait_for_lines(
        "the end of the demo run",
        Duration::from_secs(60),
        |s| s.contains("GONE"),
        &["received 150 ·".into(), "· used".into(), "ǧ =".into()],
    );
    // Nothing of the other processes is drawn over the dashboard: their lines are in the logs.
    assert!(
        !screen.contains("[estimator]") && !screen.contains("[launch]"),
        "{screen}"
    );
    let logs: Vec<_> = std::fs::read_dir(dir.path().join("logs"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(logs.len(), 1, "one directory per launch: {logs:?}");
    let launch_log = std::fs::read_to_string(logs[0].join("launch.log")).unwrap();
    assert!(
        launch_log.contains("[source-2] gbar source: published 150 events"),
        "{launch_log}"
    );
    let summary = launch_log
        .lines()
        .rev()
        .find_map(|l| {
            l.split_once(" [estimator-1] gbar estimator: run")
                .map(|(_, s)| s)
                .filter(|s| s.contains(" used "))
        })
        .unwrap_or_else(|| panic!("no final estimate in the launch's log:\n{launch_log}"));
    assert_eq!(
        number_after(&screen, "· used"),
        number_after(summary, "used"),
        "{summary}"
    );
    let g_screen = number_after(&screen, "ǧ =");
    let g_log = number_after(summary, "g =");
    assert!(
        (g_screen - g_log).abs() <= 1e-4,
        "{g_screen} on the screen, {g_log} in the log"
    );
    tmux.keys("q");
    tmux.wait_for("the launch's end", Duration::from_secs(20), |s| {
        s.contains("launch exited with")
    });
    let after = tmux.screen();
    assert!(after.contains("launch exited with 0"), "{after}");
    // The launcher's own messages come after the dashboard, not over it.
    assert!(after.contains("[launch] monitor-3 has on_exit: shutdown"), "{after}");
    let stty = std::fs::read_to_string(dir.path().join("stty.txt")).unwrap_or_default();
    assert!(stty.split_whitespace().any(|m| m == "icanon"), "{stty}");
}

#[test]
fn a_process_given_the_terminal_that_dies_leaves_it_as_it_was() {
    // From the adversarial passes: `--terminal` for a process that leaves the terminal raw, on
    // the alternate screen with the cursor hidden, and ends, with a failure or with code 0; the
    // shell came back unusable.
    for code in [3, 0] {
        the_terminal_is_restored_after(code);
    }
}

fn the_terminal_is_restored_after(code: i32) {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("t.launch.yaml");
    std::fs::write(
        &file,
        "launch:\n\
         - executable:\n    name: bad\n    cmd: >-\n      \
             sh -c 'stty raw -echo; printf \"\\033[?1049h\\033[?25l\"; sleep 1; exit CODE'\n\
         - executable: {name: other, cmd: sleep 3, output: screen}\n"
            .replace("CODE", &code.to_string()),
    )
    .unwrap();
    let tmux = Tmux::start(
        &format!("bad{code}"),
        100,
        30,
        &format!(
            "ROS_LOG_DIR={logs} {bin} launch {file} --terminal bad; echo \"launch exited with $?\"; stty -a > {stty}; sleep 600",
            logs = dir.path().join("logs").display(),
            bin = gbar_bin(),
            file = file.display(),
            stty = dir.path().join("stty.txt").display(),
        ),
    );
    tmux.wait_for("the launch's end", Duration::from_secs(30), |s| {
        s.contains("launch exited with")
    });
    let s = tmux.screen();
    let expected = if code == 0 {
        "launch exited with 0"
    } else {
        "launch exited with 1"
    };
    assert!(s.contains(expected), "{s}");
    assert_eq!(
        tmux.format("#{alternate_on}"),
        "0",
        "left on the alternate screen:\n{s}"
    );
    assert_eq!(tmux.format("#{cursor_flag}"), "1", "cursor left hidden");
    let deadline = Instant::now() + Duration::from_secs(5);
    let stty_path = dir.path().join("stty.txt");
    while !stty_path.exists() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(100));
    let stty = std::fs::read_to_string(&stty_path).unwrap();
    let modes: Vec<&str> = stty.split_whitespace().collect();
    for m in ["icanon", "echo", "isig", "opost"] {
        assert!(modes.contains(&m), "terminal left with -{m}:\n{stty}");
    }
}

#[test]
fn after_the_terminal_process_ends_the_others_are_on_the_screen_again() {
    // From the adversarial pass: once the process with the terminal had ended, the others'
    // lines still went to launch.log only.
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("q.launch.yaml");
    std::fs::write(
        &file,
        "launch:\n- executable: {name: quick, cmd: \"sleep 1\"}\n\
         - executable: {name: other, cmd: \"sh -c 'echo before; sleep 3; echo after the terminal'\", output: screen}\n",
    )
    .unwrap();
    let tmux = Tmux::start(
        "quick",
        100,
        30,
        &format!(
            "ROS_LOG_DIR={logs} {bin} launch {file} --terminal quick; echo \"launch exited with $?\"; sleep 600",
            logs = dir.path().join("logs").display(),
            bin = gbar_bin(),
            file = file.display(),
        ),
    );
    tmux.wait_for("the launch's end", Duration::from_secs(30), |s| {
        s.contains("launch exited with 0")
    });
    let s = tmux.screen();
    assert!(s.contains("[other-2] after the terminal"), "{s}");
    // While `quick` had the terminal, `other`'s first line went to launch.log only.
    assert!(!s.contains("[other-2] before"), "{s}");
}

#[test]
fn monitor_exits_when_its_terminal_hangs_up() {
    let p = prefix("monitor_hup");
    let tmux = Tmux::start(
        "hup",
        100,
        30,
        &format!("exec {} monitor --iox2-prefix {p}", gbar_bin()),
    );
    tmux.wait_for("the dashboard", Duration::from_secs(20), |s| s.contains("WAITING"));
    let pid: i32 = tmux.format("#{pane_pid}").parse().unwrap();
    // Closing the terminal (its tmux server) hangs up the pane.
    drop(tmux);
    // Running, or sleeping: not gone and not a zombie waiting to be reaped.
    let running = || {
        std::fs::read_to_string(format!("/proc/{pid}/stat"))
            .ok()
            .and_then(|s| s.rsplit(')').next().map(|r| !r.trim_start().starts_with('Z')))
            .unwrap_or(false)
    };
    let deadline = Instant::now() + Duration::from_secs(10);
    while running() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(50));
    }
    let alive = running();
    if alive {
        unsafe { libc::kill(pid, libc::SIGKILL) };
    }
    assert!(!alive, "the monitor kept running after its terminal hung up");
}

#[test]
fn a_plain_monitor_whose_reader_closes_the_pipe_ends_quietly() {
    // From the adversarial pass: `gbar monitor --plain … 2>&1 | head -3` exited 101 (a panic
    // writing the error about the closed stdout to the closed stderr).
    use std::io::BufRead;
    let p = prefix("mon_pipe");
    let mut child = Command::new(gbar_bin())
        .args(["monitor", "--plain", "--input", "iox2", "--iox2-prefix", &p])
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut first = String::new();
    std::io::BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut first)
        .unwrap();
    assert!(!first.is_empty());
    // Both pipes closed, as `2>&1 | head -1` leaves them; then a run, so that it writes again.
    drop(child.stderr.take());
    let dir = tempfile::tempdir().unwrap();
    let est = Proc::start(
        dir.path(),
        "estimator",
        estimator_cmd_idle("iox2", "iox2", "3").args(["--iox2-prefix", &p]),
    );
    Proc::start(
        dir.path(),
        "source",
        source_cmd_atoms("iox2", 1, 300).args(["--iox2-prefix", &p, "--rate", "100"]),
    )
    .finish(Duration::from_secs(60));
    est.finish_any(Duration::from_secs(60));
    let deadline = std::time::Instant::now() + Duration::from_secs(20);
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "the monitor went on writing to nobody"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    assert_eq!(status.code(), Some(0), "{status}");
}

/// A short run over the iceoryx2 prefix `p`: an estimator that stops 2 s after the last event
/// and a source of 200 atoms; the estimator's final JSON.
fn short_run(dir: &Path, p: &str) -> serde_json::Value {
    let est = Proc::start(
        dir,
        "estimator",
        estimator_cmd_idle("iox2", "iox2", "2").args(["--iox2-prefix", p]),
    );
    Proc::start(
        dir,
        "source",
        source_cmd_atoms("iox2", 1, 200).args(["--iox2-prefix", p, "--rate", "400"]),
    )
    .finish(Duration::from_secs(60));
    serde_json::from_str(est.finish(Duration::from_secs(60)).trim()).unwrap()
}

/// The exit status of `child` within `timeout`; `None` (and the child killed) after it.
fn exit_within(child: &mut std::process::Child, timeout: Duration) -> Option<std::process::ExitStatus> {
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return Some(s);
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            return None;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A pseudo-terminal: (master, slave). The slave is a terminal a process can be given.
fn openpty() -> (std::os::fd::OwnedFd, std::os::fd::OwnedFd) {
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
    assert_eq!(r, 0, "openpty: {}", std::io::Error::last_os_error());
    for fd in [master, slave] {
        unsafe { libc::fcntl(fd, libc::F_SETFD, libc::FD_CLOEXEC) };
    }
    unsafe {
        (
            std::os::fd::OwnedFd::from_raw_fd(master),
            std::os::fd::OwnedFd::from_raw_fd(slave),
        )
    }
}

#[test]
fn a_monitor_run_as_ros2_launch_runs_an_emulate_tty_process_prints_lines_and_ends_by_itself() {
    // ROS 2's launch runs an `emulate_tty: true` process through osrf_pycommon: standard output
    // and error on a pty each, standard input the launch's own (python/peers/launch_peer.py does
    // exactly that). In a terminal the monitor then drew its dashboard into the pty and never
    // ended; without one (no controlling terminal) it died with "No such device or address
    // (os error 6)".
    use std::os::unix::process::CommandExt;
    for in_a_terminal in [true, false] {
        let case = if in_a_terminal {
            "in a terminal"
        } else {
            "without a terminal"
        };
        let dir = tempfile::tempdir().unwrap();
        let p = prefix(if in_a_terminal { "mon_pty_tty" } else { "mon_pty_none" });
        let mut launch = Command::new(python());
        launch
            .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("python/peers/launch_peer.py"))
            .args(["--timeout", "40", "--", gbar_bin()])
            .args(["monitor", "--input", "iox2", "--iox2-prefix", &p])
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped());
        // The launch's terminal: standard input, which the monitor inherits.
        let keyboard = in_a_terminal.then(openpty);
        match &keyboard {
            Some((_, slave)) => launch.stdin(slave.try_clone().unwrap()),
            None => launch.stdin(std::process::Stdio::null()),
        };
        // A session of its own, whose controlling terminal is the keyboard's (a shell's launch)
        // or none (CI, a service manager).
        unsafe {
            launch.pre_exec(move || {
                libc::setsid();
                if in_a_terminal && libc::ioctl(0, libc::TIOCSCTTY, 0) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            })
        };
        let launch = launch.spawn().unwrap();
        let v = short_run(dir.path(), &p);
        let o = launch.wait_with_output().unwrap();
        drop(keyboard);
        let shown = String::from_utf8_lossy(&o.stdout);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            o.status.success() && shown.lines().last() == Some("exit 0"),
            "{case}: the monitor did not end by itself with code 0 once the estimator was gone:\n{shown}{err}"
        );
        assert!(
            !shown.contains("\x1b[?1049h"),
            "{case}: a dashboard was drawn into the pty:\n{shown}"
        );
        let last = shown
            .lines()
            .rfind(|l| l.starts_with("[stdout] ") && l.contains("GONE"))
            .unwrap_or_else(|| panic!("{case}:\n{shown}"));
        assert_shows(last, &expected_lines(&v)[..2]);
    }
}

#[test]
fn a_monitor_on_a_terminal_of_no_size_prints_lines_and_ends_by_itself() {
    // From the adversarial pass: under `script` with nothing behind it (a pty of 0×0, its own
    // keyboard and screen) the monitor drew a dashboard nobody sees and never ended.
    use std::os::unix::process::CommandExt;
    let dir = tempfile::tempdir().unwrap();
    let p = prefix("mon_nosize");
    let (master, slave) = openpty();
    let mut monitor = Command::new(gbar_bin());
    monitor
        .args(["monitor", "--input", "iox2", "--iox2-prefix", &p])
        .stdin(slave.try_clone().unwrap())
        .stdout(slave.try_clone().unwrap())
        .stderr(slave);
    unsafe {
        monitor.pre_exec(|| {
            libc::setsid();
            if libc::ioctl(0, libc::TIOCSCTTY, 0) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        })
    };
    let mut child = monitor.spawn().unwrap();
    drop(monitor);
    let reader = std::thread::spawn(move || {
        use std::io::Read;
        let mut all = Vec::new();
        let _ = std::fs::File::from(master).read_to_end(&mut all);
        String::from_utf8_lossy(&all).into_owned()
    });
    short_run(dir.path(), &p);
    let status = exit_within(&mut child, Duration::from_secs(20));
    let shown = reader.join().unwrap();
    assert!(
        status.is_some_and(|s| s.success()),
        "the monitor did not end by itself ({status:?}):\n{shown}"
    );
    assert!(shown.contains("GONE") && !shown.contains("\x1b[?1049h"), "{shown}");
}
