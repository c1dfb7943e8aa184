//! The live nodes: the estimator's state (exactly-once, gaps, runs), and the real processes
//! over the real transports: `gbar source` → `gbar estimator` over iceoryx2 and over ROS 2
//! (DDS), and Python peers written with the `iceoryx2` and `cyclonedds` packages alone.
//!
//! Every DDS test enters a network namespace of its own first (`unshare(CLONE_NEWNET)`, then
//! `ip link set lo up`), so no DDS packet can leave the machine; every iceoryx2 test uses its
//! own prefix. Processes are bounded by timeouts; readiness is awaited (the source's
//! `--wait-for-readers`), not slept for.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use gbar::config::Config;
use gbar::estimate::{Accumulator, Rejection};
use gbar::event::Event;
use gbar::live::estimator::{LiveEstimator, Received};
use gbar::msg::{AnnihilationEvent, RunInfo, Time};
use gbar::simulate::Simulator;

use crate::{preset, preset_path};

pub(crate) fn gbar_bin() -> &'static str {
    env!("CARGO_BIN_EXE_gbar")
}

/// The project venv's Python with the peers' packages (installed by ./scripts/test).
pub(crate) fn python() -> PathBuf {
    let p = std::env::var_os("GBAR_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python"));
    assert!(
        p.exists(),
        "{} not found: run ./scripts/test, which installs the Python peers (python/requirements.txt) into .venv",
        p.display()
    );
    p
}

pub(crate) fn peer(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("python/peers").join(name)
}

/// Move this test (and every process it starts) into a network namespace of its own with only
/// loopback up: DDS discovery then cannot reach any real interface.
pub(crate) fn enter_private_network() {
    let r = unsafe { libc::unshare(libc::CLONE_NEWNET) };
    assert_eq!(
        r,
        0,
        "DDS tests need a network namespace of their own (unshare(CLONE_NEWNET), as root): {}",
        std::io::Error::last_os_error()
    );
    let st = Command::new("ip")
        .args(["link", "set", "lo", "up"])
        .status()
        .expect("ip runs");
    assert!(st.success(), "ip link set lo up failed");
}

/// `gbar echo WHAT --count COUNT --timeout TIMEOUT_S` over iceoryx2 prefix `p`.
pub(crate) fn echo_cmd(what: &str, count: &str, timeout_s: &str, p: &str) -> Command {
    let mut c = Command::new(gbar_bin());
    c.args([
        "echo",
        what,
        "--count",
        count,
        "--timeout",
        timeout_s,
        "--iox2-prefix",
        p,
    ]);
    c
}

/// A unique iceoryx2 prefix per test and process.
pub(crate) fn prefix(test: &str) -> String {
    format!("gbt_{test}_{}_", std::process::id())
}

/// A process whose stdout and stderr go to files (no pipe can fill up and block it).
pub(crate) struct Proc {
    name: String,
    child: Child,
    out: PathBuf,
    err: PathBuf,
}

impl Proc {
    pub(crate) fn start(dir: &Path, name: &str, cmd: &mut Command) -> Proc {
        let out = dir.join(format!("{name}.out"));
        let err = dir.join(format!("{name}.err"));
        let child = cmd
            .stdin(Stdio::null())
            .stdout(std::fs::File::create(&out).unwrap())
            .stderr(std::fs::File::create(&err).unwrap())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {name}: {e}"));
        Proc {
            name: name.to_string(),
            child,
            out,
            err,
        }
    }

    /// Wait for a successful exit within `timeout`; returns stdout. Kills and panics (with
    /// stderr) otherwise.
    pub(crate) fn finish(mut self, timeout: Duration) -> String {
        let status = self.wait(timeout);
        let err = std::fs::read_to_string(&self.err).unwrap_or_default();
        assert!(
            status.success(),
            "{} failed ({status}):\n{err}{}",
            self.name,
            self.others_stderr()
        );
        std::fs::read_to_string(&self.out).unwrap()
    }

    /// Wait for the exit within `timeout` (killed and panics otherwise); (exit code, stdout,
    /// stderr), for a test of what a failure says.
    pub(crate) fn finish_any(mut self, timeout: Duration) -> (Option<i32>, String, String) {
        let status = self.wait(timeout);
        let out = std::fs::read_to_string(&self.out).unwrap_or_default();
        let err = std::fs::read_to_string(&self.err).unwrap_or_default();
        (status.code(), out, err)
    }

    /// The exit status within `timeout`; kills and panics (with stderr) otherwise.
    fn wait(&mut self, timeout: Duration) -> std::process::ExitStatus {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                return status;
            }
            if Instant::now() > deadline {
                let _ = self.child.kill();
                let _ = self.child.wait();
                let err = std::fs::read_to_string(&self.err).unwrap_or_default();
                panic!("{} did not finish within {timeout:?}:\n{err}", self.name);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// SIGKILL, and wait for the end.
    pub(crate) fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// The process id.
    pub(crate) fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Send `signal` (e.g. `libc::SIGTERM`).
    pub(crate) fn signal(&self, signal: i32) {
        // SAFETY: kill(2) on our own child's pid.
        unsafe {
            libc::kill(self.child.id() as i32, signal);
        }
    }

    /// The stderr so far of the other processes started in the same directory (for a failure
    /// message: what the peers saw).
    fn others_stderr(&self) -> String {
        let mut out = String::new();
        let Some(dir) = self.err.parent() else { return out };
        let Ok(entries) = std::fs::read_dir(dir) else {
            return out;
        };
        let mut paths: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "err") && *p != self.err)
            .collect();
        paths.sort();
        for p in paths {
            let text = std::fs::read_to_string(&p).unwrap_or_default();
            let tail: Vec<&str> = text.lines().rev().take(12).collect();
            out += &format!("\n--- {} (last lines) ---\n", p.display());
            for l in tail.iter().rev() {
                out += l;
                out += "\n";
            }
        }
        out
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The events `gbar simulate --seed S --atoms N` writes, and `gbar estimate`'s result on them.
pub(crate) fn reference(config: &Config, seed: u64, atoms: u64) -> (Vec<Event>, Accumulator) {
    let (events, _) = Simulator::from_config(config).simulate(seed, atoms);
    let events: Vec<Event> = events.iter().map(|e| e.event).collect();
    let mut acc = Accumulator::from_config(config);
    acc.add_batch(&events);
    (events, acc)
}

fn write_csv(dir: &Path, config: &Config, seed: u64, atoms: u64) -> PathBuf {
    let (events, _) = Simulator::from_config(config).simulate(seed, atoms);
    let path = dir.join("events.csv");
    let mut f = std::fs::File::create(&path).unwrap();
    gbar::io::csv::write_events(&mut f, &events).unwrap();
    path
}

/// The checks every final estimate passes against its reference: the counts of used and disk
/// events, nothing missing, ǧ to 1e-12. Returns the JSON for further checks.
fn assert_estimate_matches(json: &str, reference: &Accumulator) -> serde_json::Value {
    let v: serde_json::Value = serde_json::from_str(json.trim()).unwrap_or_else(|e| panic!("{e}: {json}"));
    let c = reference.counts();
    let e = reference.estimate().unwrap();
    assert_eq!(v["n_used"], c.used, "{v}");
    assert_eq!(v["n_disk"], c.disk, "{v}");
    assert_eq!(v["n_missing"], 0, "{v}");
    let g = v["g_mean_m_s2"].as_f64().unwrap();
    assert!(
        (g - e.g_mean_m_s2).abs() <= 1e-12 * e.g_mean_m_s2.abs(),
        "{g} vs {}",
        e.g_mean_m_s2
    );
    v
}

/// The estimator's final JSON equals the reference: same counts, no duplicate, ǧ and σ to 1e-12.
fn assert_same_estimate(json: &str, reference: &Accumulator) {
    let v = assert_estimate_matches(json, reference);
    let e = reference.estimate().unwrap();
    assert_eq!(v["n_duplicate"], 0, "{v}");
    let s = v["g_std_m_s2"].as_f64().unwrap();
    assert!(
        (s - e.g_std_m_s2).abs() <= 1e-12 * e.g_std_m_s2,
        "{s} vs {}",
        e.g_std_m_s2
    );
}

pub(crate) fn message(run_id: u32, event_id: u64, e: &Event) -> AnnihilationEvent {
    AnnihilationEvent::from_event(run_id, event_id, Time::now(), e)
}

// ---- the estimator's state, without transport ----

#[test]
fn live_estimator_folds_each_event_once_reports_gaps_and_refuses_other_runs() {
    let config = preset("paper-walls.toml");
    let (events, _) = reference(&config, 11, 400);
    let mut live = LiveEstimator::new(&config, None);

    // Garbage first: it must neither capture the run nor enter the ids.
    let mut garbage = message(999, u64::MAX - 3, &events[0]);
    garbage.t_s = f64::NAN;
    assert_eq!(
        live.on_event(&garbage).unwrap(),
        Received::Rejected(Rejection::NonFinite)
    );
    assert_eq!(live.run_id(), None);

    // Ids 0..n with 10..20 missing, 30..40 sent twice, a foreign run and an unknown surface.
    let mut expected = Accumulator::from_config(&config);
    for (i, e) in events.iter().enumerate() {
        if (10..20).contains(&i) {
            continue;
        }
        live.on_event(&message(5, i as u64, e)).unwrap();
        expected.add(e);
        if (30..40).contains(&i) {
            assert_eq!(live.on_event(&message(5, i as u64, e)).unwrap(), Received::Duplicate);
        }
    }
    assert_eq!(live.run_id(), Some(5));
    assert_eq!(
        live.on_event(&message(6, 1000, &events[0])).unwrap(),
        Received::Rejected(Rejection::WrongRun)
    );
    let mut bad_surface = message(5, 1001, &events[0]);
    bad_surface.surface = 7;
    assert_eq!(
        live.on_event(&bad_surface).unwrap(),
        Received::Rejected(Rejection::UnknownSurface)
    );

    let m = live.estimate_msg(Time::now());
    assert_eq!(m.n_duplicate, 10);
    assert_eq!(m.n_missing, 10);
    assert_eq!(m.n_used, expected.counts().used);
    assert_eq!(m.n_rejected, 3);
    // Received: the unique events, the 10 copies and the 3 refused samples.
    assert_eq!(m.n_received, (events.len() - 10 + 10 + 3) as u64);
    // Folding order is the same, so the likelihood is the same to the bit.
    assert_eq!(live.accumulator().log_likelihood(), expected.log_likelihood());
    assert_eq!(m.g_mean_m_s2, expected.estimate().unwrap().g_mean_m_s2);
    let l = live.likelihood_msg(Time::now());
    let integral: f64 = l.likelihood.iter().sum::<f64>() * l.g_step_m_s2;
    assert!((integral - 1.0).abs() < 1e-12, "{integral}");
    assert_eq!(l.likelihood.len(), config.estimator().grid_points() as usize);

    // The gap closes when its events arrive late.
    for (i, e) in events.iter().enumerate().take(20).skip(10) {
        live.on_event(&message(5, i as u64, e)).unwrap();
    }
    assert_eq!(live.n_missing(), 0);
}

#[test]
fn live_estimator_refuses_a_run_announced_with_another_analysis() {
    let config = preset("paper-walls.toml");
    let mut live = LiveEstimator::new(&config, None);
    let other = preset("paper-chamber.toml");
    let r = live.on_run_info(&RunInfo::start(Time::now(), 3, other.to_toml_string()));
    assert!(
        matches!(r, Received::RunInfo(Err(ref why)) if why.contains("differs")),
        "{r:?}"
    );
    assert_eq!(live.run_id(), None);
    // The refused run's events are refused too, and do not make it the followed run.
    let (events, _) = reference(&config, 1, 5);
    assert_eq!(
        live.on_event(&message(3, 0, &events[0])).unwrap(),
        Received::Rejected(Rejection::WrongRun)
    );
    assert_eq!(live.run_id(), None);
    let r = live.on_run_info(&RunInfo::start(Time::now(), 3, "chamber = 1".into()));
    assert!(
        matches!(r, Received::RunInfo(Err(ref why)) if why.contains("invalid")),
        "{r:?}"
    );
    // The same analysis with other transport settings is the same run.
    let mut raw = config.raw().clone();
    raw.transport.iox2_prefix = "elsewhere_".into();
    let same = Config::from_raw(raw, gbar::config::Origin::Inline).unwrap();
    let r = live.on_run_info(&RunInfo::start(Time::now(), 4, same.to_toml_string()));
    assert_eq!(r, Received::RunInfo(Ok(())));
    assert_eq!(live.run_id(), Some(4));
}

// ---- processes over iceoryx2 ----

const ATOMS: u64 = 3000;
const SEED: u64 = 77;

fn estimator_cmd(input: &str, publish: &str) -> Command {
    estimator_cmd_idle(input, publish, "2")
}

/// [`estimator_cmd`] that leaves after `idle_s` seconds without events.
pub(crate) fn estimator_cmd_idle(input: &str, publish: &str, idle_s: &str) -> Command {
    let mut c = Command::new(gbar_bin());
    c.args(["estimator", "--config"])
        .arg(preset_path("paper-walls.toml"))
        .args([
            "--input",
            input,
            "--publish",
            publish,
            "--exit-when-idle",
            idle_s,
            "--json",
        ]);
    c
}

fn source_cmd(transport: &str, readers: usize) -> Command {
    source_cmd_atoms(transport, readers, ATOMS)
}

fn source_cmd_atoms(transport: &str, readers: usize, atoms: u64) -> Command {
    let mut c = Command::new(gbar_bin());
    c.args(["source", "--config"])
        .arg(preset_path("paper-walls.toml"))
        .args(["--atoms", &atoms.to_string(), "--seed", &SEED.to_string()])
        .args(["--transport", transport, "--wait-for-readers", &readers.to_string()])
        .args(["--wait-timeout", "20"]);
    c
}

#[test]
fn iox2_source_to_estimator_equals_gbar_estimate_and_late_readers_get_the_state() {
    let dir = tempfile::tempdir().unwrap();
    let p = prefix("e2e");
    let config = preset("paper-walls.toml");
    let (_, reference) = reference(&config, SEED, ATOMS);
    let est = Proc::start(
        dir.path(),
        "estimator",
        estimator_cmd("iox2", "iox2").args(["--iox2-prefix", &p]),
    );
    // The source runs for about a second; a reader of the events that joins during the run gets
    // it from the start (the publisher's history, 4096 ≥ 3000 events).
    let src = Proc::start(
        dir.path(),
        "source",
        source_cmd("iox2", 1).args(["--iox2-prefix", &p, "--rate", "3000"]),
    );
    let echo_events = Proc::start(
        dir.path(),
        "echo_events",
        Command::new(gbar_bin()).args(["echo", "events", "--count", "5", "--timeout", "20", "--iox2-prefix", &p]),
    );
    src.finish(Duration::from_secs(60));
    // A reader that joins after the run gets the latest estimate (history 1).
    let echo = Proc::start(dir.path(), "echo", &mut echo_cmd("estimate", "1", "20", &p));
    let line = echo.finish(Duration::from_secs(30));
    let v: serde_json::Value = serde_json::from_str(line.trim()).unwrap();
    assert_eq!(v["n_used"], reference.counts().used, "{v}");
    assert_eq!(
        v["g_mean_m_s2"].as_f64().unwrap(),
        reference.estimate().unwrap().g_mean_m_s2
    );
    let out = echo_events.finish(Duration::from_secs(30));
    let ids: Vec<u64> = out
        .lines()
        .map(|l| {
            serde_json::from_str::<serde_json::Value>(l).unwrap()["event_id"]
                .as_u64()
                .unwrap()
        })
        .collect();
    assert_eq!(ids, [0, 1, 2, 3, 4]);
    assert_same_estimate(&est.finish(Duration::from_secs(60)), &reference);
}

#[test]
fn a_bad_ros_domain_id_in_the_environment_is_refused() {
    let o = Command::new(gbar_bin())
        .args(["echo", "estimate", "--input", "ros2", "--timeout", "1"])
        .env("ROS_DOMAIN_ID", "banana")
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("ROS_DOMAIN_ID"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

#[test]
fn python_iceoryx2_peer_reads_our_services_and_feeds_our_estimator() {
    let dir = tempfile::tempdir().unwrap();
    let p = prefix("py");
    let config = preset("paper-walls.toml");
    let (events, reference) = reference(&config, SEED, ATOMS);
    let py = python();

    // 1. Python reads the events our source publishes and the estimate our estimator publishes.
    let est = Proc::start(
        dir.path(),
        "estimator",
        estimator_cmd("iox2", "iox2").args(["--iox2-prefix", &p]),
    );
    let py_events = Proc::start(
        dir.path(),
        "py_events",
        Command::new(&py).arg(peer("iox2_peer.py")).args([
            "read-events",
            "--prefix",
            &p,
            "--count",
            &events.len().to_string(),
        ]),
    );
    let used = reference.counts().used.to_string();
    let py_estimate = Proc::start(
        dir.path(),
        "py_estimate",
        Command::new(&py)
            .arg(peer("iox2_peer.py"))
            .args(["read-estimate", "--prefix", &p, "--until-used", &used]),
    );
    Proc::start(dir.path(), "source", source_cmd("iox2", 2).args(["--iox2-prefix", &p]))
        .finish(Duration::from_secs(60));
    let lines = py_events.finish(Duration::from_secs(60));
    let got: Vec<serde_json::Value> = lines.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(got.len(), events.len());
    for (i, (g, e)) in got.iter().zip(&events).enumerate() {
        assert_eq!(g["event_id"], i as u64);
        assert_eq!(g["run_id"], 1);
        assert_eq!(g["surface"], e.surface.code());
        // JSON floats round-trip: the values are the simulator's to the bit.
        assert_eq!(g["x_m"].as_f64().unwrap(), e.position_m.x, "event {i}");
        assert_eq!(g["z_m"].as_f64().unwrap(), e.position_m.z, "event {i}");
        assert_eq!(g["t_s"].as_f64().unwrap(), e.t_s, "event {i}");
    }
    let v: serde_json::Value = serde_json::from_str(py_estimate.finish(Duration::from_secs(60)).trim()).unwrap();
    let e = reference.estimate().unwrap();
    assert_eq!(v["estimate"]["g_mean_m_s2"].as_f64().unwrap(), e.g_mean_m_s2);
    assert_eq!(v["estimate"]["ci95_high_m_s2"].as_f64().unwrap(), e.ci95_m_s2.1);
    let l = v["likelihood"]["likelihood"].as_array().unwrap();
    assert_eq!(l.len(), config.estimator().grid_points() as usize);
    let step = v["likelihood"]["g_step_m_s2"].as_f64().unwrap();
    let integral: f64 = l.iter().map(|x| x.as_f64().unwrap()).sum::<f64>() * step;
    assert!((integral - 1.0).abs() < 1e-9, "{integral}");
    assert_same_estimate(&est.finish(Duration::from_secs(60)), &reference);

    // 2. Python publishes a CSV's events; our estimator folds them in.
    let csv = write_csv(dir.path(), &config, SEED, ATOMS);
    let est = Proc::start(
        dir.path(),
        "estimator2",
        estimator_cmd("iox2", "iox2").args(["--iox2-prefix", &p]),
    );
    Proc::start(
        dir.path(),
        "py_publish",
        Command::new(&py)
            .arg(peer("iox2_peer.py"))
            .args([
                "publish",
                "--prefix",
                &p,
                "--run-id",
                "9",
                "--wait-readers",
                "1",
                "--csv",
            ])
            .arg(&csv)
            .arg("--config")
            .arg(preset_path("paper-walls.toml")),
    )
    .finish(Duration::from_secs(60));
    // The peer announced and ended the run on gbar/run_info (gbar::RunInfoHeader + the TOML):
    // the estimator knows it whole.
    let json = est.finish(Duration::from_secs(60));
    let j: serde_json::Value = serde_json::from_str(json.trim()).unwrap();
    assert_eq!(j["complete"], true, "{j}");
    assert_eq!(j["run_id"], 9);
    assert_same_estimate(&json, &reference);
}

/// The estimator fed by a peer that sends no end of run (the Python publishers): it stops on
/// its own with the run still open, says so and exits with code 4; returns its JSON.
fn finish_open_run(est: Proc) -> String {
    let (code, out, err) = est.finish_any(Duration::from_secs(60));
    let j: serde_json::Value = serde_json::from_str(out.trim()).unwrap_or_else(|e| panic!("{e}: {out}\n{err}"));
    assert!(j["run_state"].as_str().unwrap().starts_with("RUN OPEN"), "{j}");
    assert_eq!(j["complete"], false);
    assert_eq!(code, Some(4), "{err}");
    out
}

// ---- processes over ROS 2 (DDS), each test in its own network namespace ----

#[test]
fn ros2_source_to_estimator_equals_gbar_estimate_and_late_readers_get_the_state() {
    enter_private_network();
    let dir = tempfile::tempdir().unwrap();
    let config = preset("paper-walls.toml");
    let (_, reference) = reference(&config, SEED, ATOMS);
    // The estimator takes its domain from ROS_DOMAIN_ID, the source from the flag. It stays 10 s
    // after the last event, for the late reader below.
    let est = Proc::start(
        dir.path(),
        "estimator",
        estimator_cmd_idle("ros2", "ros2", "10")
            .args(["--max-rate", "4"])
            .env("ROS_DOMAIN_ID", "21"),
    );
    let used = reference.counts().used.to_string();
    let echo = |name: &str, args: &[&str]| {
        Proc::start(
            dir.path(),
            name,
            Command::new(gbar_bin())
                .args([
                    "echo",
                    "estimate",
                    "--input",
                    "ros2",
                    "--domain-id",
                    "21",
                    "--timeout",
                    "40",
                ])
                .args(args),
        )
    };
    // A reader there from the start follows the estimate until the whole run is in it.
    let early = echo("echo_early", &["--until-used", &used]);
    Proc::start(dir.path(), "source", source_cmd("ros2", 1).args(["--domain-id", "21"]))
        .finish(Duration::from_secs(60));
    let out = early.finish(Duration::from_secs(60));
    let last: serde_json::Value = serde_json::from_str(out.lines().last().expect("one estimate at least")).unwrap();
    assert_eq!(last["n_used"], reference.counts().used, "{last}");
    assert_eq!(
        last["g_mean_m_s2"].as_f64().unwrap(),
        reference.estimate().unwrap().g_mean_m_s2
    );
    // Transient local: a reader that joins after the run gets the state. RustDDS's writer keeps
    // every sample no reader has acknowledged, so a late reader is sent the earlier estimates
    // first (in order), then the final one: read until it arrives. `--max-rate` keeps that
    // history short.
    let late = echo("echo_late", &["--until-used", &used]).finish(Duration::from_secs(60));
    let v: serde_json::Value = serde_json::from_str(late.lines().last().expect("an estimate")).unwrap();
    assert_eq!(v["n_used"], reference.counts().used, "{v}");
    assert_eq!(v["g_mean_m_s2"], last["g_mean_m_s2"], "{v}");
    assert_same_estimate(&est.finish(Duration::from_secs(60)), &reference);
}

#[test]
fn python_cyclonedds_peer_reads_our_topics_and_feeds_our_estimator_past_garbage() {
    enter_private_network();
    let dir = tempfile::tempdir().unwrap();
    let config = preset("paper-walls.toml");
    let (_, reference) = reference(&config, SEED, ATOMS);
    let csv = write_csv(dir.path(), &config, SEED, ATOMS);
    let py = python();
    let est = Proc::start(
        dir.path(),
        "estimator",
        estimator_cmd("ros2", "ros2").args(["--domain-id", "22"]),
    );
    let used = reference.counts().used.to_string();
    let reader = Proc::start(
        dir.path(),
        "py_read",
        Command::new(&py)
            .arg(peer("dds_peer.py"))
            .args(["read-estimate", "--domain", "22", "--until-used", &used]),
    );
    const GARBAGE: u64 = 7;
    Proc::start(
        dir.path(),
        "py_publish",
        Command::new(&py)
            .arg(peer("dds_peer.py"))
            .args(["publish", "--domain", "22", "--run-id", "5", "--wait-readers", "1"])
            .args(["--garbage", &GARBAGE.to_string(), "--csv"])
            .arg(&csv),
    )
    .finish(Duration::from_secs(60));
    let v: serde_json::Value = serde_json::from_str(reader.finish(Duration::from_secs(60)).trim()).unwrap();
    let e = reference.estimate().unwrap();
    assert_eq!(v["estimate"]["g_mean_m_s2"].as_f64().unwrap(), e.g_mean_m_s2, "{v}");
    assert_eq!(v["estimate"]["n_rejected"], GARBAGE, "{v}");
    assert_eq!(v["estimate"]["run_id"], 5);
    let l = v["likelihood"]["likelihood"].as_array().unwrap();
    assert_eq!(l.len(), config.estimator().grid_points() as usize);
    let json = finish_open_run(est);
    let j: serde_json::Value = serde_json::from_str(json.trim()).unwrap();
    assert_eq!(j["n_rejected"], GARBAGE, "{j}");
    assert_same_estimate(&json, &reference);
}

#[test]
fn node_commands_refuse_bad_flags_with_exit_code_2() {
    for args in [
        vec!["source", "--transport", "iox2,carrier-pigeon"],
        vec!["source", "--transport", "iox2,iox2"],
        vec!["source", "--rate", "-3"],
        vec!["source", "--iox2-prefix", "has/slash"],
        vec!["estimator", "--publish", "udp"],
        vec!["estimator", "--max-rate", "0"],
        vec!["estimator", "--domain-id", "999"],
    ] {
        let o = Command::new(gbar_bin())
            .args(&args)
            .arg("--config")
            .arg(preset_path("paper-walls.toml"))
            .output()
            .unwrap();
        assert_eq!(
            o.status.code(),
            Some(2),
            "{args:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        assert!(!o.stderr.is_empty());
    }
}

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

/// An input that hands out a fixed list of events, a few per call, then nothing.
struct ListInput {
    items: Vec<gbar::live::Incoming>,
    per_call: usize,
}

impl gbar::live::EventInput for ListInput {
    fn wait(
        &mut self,
        timeout: Duration,
        out: &mut Vec<gbar::live::Incoming>,
    ) -> Result<(), gbar::live::TransportError> {
        if self.items.is_empty() {
            std::thread::sleep(timeout);
        } else {
            let n = self.per_call.min(self.items.len());
            out.extend(self.items.drain(..n));
            std::thread::sleep(Duration::from_millis(5));
        }
        Ok(())
    }
}

/// Records what is published, with the time.
struct Recorder(std::sync::Arc<std::sync::Mutex<Vec<(Instant, gbar::msg::GravityEstimate)>>>);

impl gbar::live::EstimateSink for Recorder {
    fn publish(
        &mut self,
        e: &gbar::msg::GravityEstimate,
        _: &gbar::msg::Likelihood,
    ) -> Result<(), gbar::live::TransportError> {
        self.0.lock().unwrap().push((Instant::now(), *e));
        Ok(())
    }
}

#[test]
fn estimator_loop_honours_max_rate_and_publishes_the_last_update() {
    use gbar::live::estimator::{LoopOptions, run};
    let config = preset("paper-walls.toml");
    let (events, reference) = reference(&config, 3, 200);
    let items = events
        .iter()
        .enumerate()
        .map(|(i, e)| gbar::live::Incoming::Event(message(1, i as u64, e)))
        .collect();
    let mut input = ListInput { items, per_call: 3 };
    let published = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
    let mut sinks: Vec<Box<dyn gbar::live::EstimateSink>> = vec![Box::new(Recorder(published.clone()))];
    let mut state = LiveEstimator::new(&config, None);
    let stop = std::sync::atomic::AtomicBool::new(false);
    let rate = 20.0;
    let start = Instant::now();
    run(
        &mut state,
        &mut input,
        &mut sinks,
        LoopOptions {
            max_rate_hz: Some(rate),
            exit_when_idle: Some(Duration::from_millis(400)),
        },
        &stop,
        &mut gbar::live::estimator::Quiet,
    )
    .unwrap();
    let elapsed = start.elapsed().as_secs_f64();
    let p = published.lock().unwrap();
    // At most one publication per interval (plus the initial and the final one).
    assert!(
        p.len() as f64 <= rate * elapsed + 2.0,
        "{} publications in {elapsed} s",
        p.len()
    );
    for w in p.windows(2).take(p.len().saturating_sub(2)) {
        assert!(
            w[1].0 - w[0].0 >= Duration::from_secs_f64(0.95 / rate),
            "published too soon"
        );
    }
    // The last event's update is published before the idle exit, not only by the final one.
    let final_used = reference.counts().used;
    let first_complete = p.iter().position(|(_, e)| e.n_used == final_used).unwrap();
    assert!(
        first_complete < p.len() - 1,
        "the burst's last update waited for the exit"
    );
    assert_eq!(
        p.last().unwrap().1.g_mean_m_s2,
        reference.estimate().unwrap().g_mean_m_s2
    );
}

// ---- the journal, crashes and restarts ----

#[test]
fn journal_recovers_from_a_torn_last_record_and_keeps_the_rest() {
    use gbar::live::journal::{Fsync, Journal, JournalError, RECORD_BYTES, header, path_of};
    let dir = tempfile::tempdir().unwrap();
    let config = preset("paper-walls.toml");
    let analysis = config.analysis_toml_string();
    let (events, _) = reference(&config, 4, 100);
    let msgs: Vec<AnnihilationEvent> = events
        .iter()
        .enumerate()
        .map(|(i, e)| message(8, i as u64, e))
        .collect();
    {
        let (mut j, rec) = Journal::open(dir.path(), 8, Fsync::Event, &analysis).unwrap();
        assert!(rec.events.is_empty());
        for m in &msgs {
            j.append(m).unwrap();
        }
    }
    let path = path_of(dir.path(), 8);
    // A crash in mid-write: half a record at the end.
    let mut bytes = std::fs::read(&path).unwrap();
    bytes.extend_from_slice(&gbar::live::journal::encode(&msgs[0])[..RECORD_BYTES / 2]);
    std::fs::write(&path, &bytes).unwrap();
    let (mut j, rec) = Journal::open(dir.path(), 8, Fsync::Burst, &analysis).unwrap();
    assert_eq!(rec.events, msgs, "every whole record is kept, in order, to the bit");
    assert_eq!(rec.torn_tail_bytes, (RECORD_BYTES / 2) as u64);
    assert!(rec.corrupt_records.is_empty(), "a torn tail is not corruption");
    // Appending goes on after the last good record.
    j.append(&msgs[1]).unwrap();
    j.sync().unwrap();
    drop(j);
    let (_, rec) = Journal::open(dir.path(), 8, Fsync::Never, &analysis).unwrap();
    assert_eq!(rec.events.len(), 101);
    assert_eq!(rec.torn_tail_bytes, 0);
    // A flipped bit in record 50: that record alone is dropped, as corruption; the 50 records
    // after it are kept.
    let mut bytes = std::fs::read(&path).unwrap();
    let records_at = header(&analysis).len();
    bytes[records_at + 50 * RECORD_BYTES + 30] ^= 0x10;
    std::fs::write(&path, &bytes).unwrap();
    let (_, rec) = Journal::open(dir.path(), 8, Fsync::Never, &analysis).unwrap();
    assert_eq!(rec.events.len(), 100);
    assert_eq!(rec.events[..50], msgs[..50]);
    assert_eq!(rec.events[50..99], msgs[51..]);
    assert_eq!(rec.corrupt_records, vec![(50, (records_at + 50 * RECORD_BYTES) as u64)]);
    assert_eq!(rec.torn_tail_bytes, 0);
    // Not a journal: refused, not overwritten.
    std::fs::write(path_of(dir.path(), 9), b"event_id,x_m,y_m,z_m,t_s,surface\n").unwrap();
    assert!(matches!(
        Journal::open(dir.path(), 9, Fsync::Event, &analysis),
        Err(JournalError::Foreign { .. })
    ));
}

#[test]
fn restarted_estimator_replays_its_journal_and_ignores_what_comes_again() {
    use gbar::live::journal::Fsync;
    let dir = tempfile::tempdir().unwrap();
    let config = preset("paper-walls.toml");
    let (events, reference) = reference(&config, 12, 600);
    let msgs: Vec<AnnihilationEvent> = events
        .iter()
        .enumerate()
        .map(|(i, e)| message(2, i as u64, e))
        .collect();
    {
        let mut first = LiveEstimator::new(&config, None)
            .with_journal(dir.path(), Fsync::Never)
            .unwrap();
        for m in &msgs[..350] {
            first.on_event(m).unwrap();
        }
    } // a crash: the state is gone, the journal stays
    let mut again = LiveEstimator::new(&config, None)
        .with_journal(dir.path(), Fsync::Never)
        .unwrap();
    // The run is not known until an event of it arrives; then its journal is replayed first.
    for m in &msgs[300..] {
        again.on_event(m).unwrap();
    }
    assert!(again.take_notes().iter().any(|n| n.contains("replaying 350 events")));
    assert_eq!(again.n_duplicate(), 50);
    assert_eq!(again.n_missing(), 0);
    let c = again.accumulator().counts();
    assert_eq!(c.used, reference.counts().used);
    // Same events in the same order: the same likelihood to the bit.
    assert_eq!(again.accumulator().log_likelihood(), reference.log_likelihood());
}

/// The final estimate equals the reference (counts and ǧ to 1e-12), nothing refused,
/// duplicates allowed.
fn assert_same_estimate_after_restarts(json: &str, reference: &Accumulator) {
    let v = assert_estimate_matches(json, reference);
    assert_eq!(v["n_rejected"], 0, "{v}");
}

#[test]
fn estimator_killed_20_times_mid_stream_loses_and_double_counts_nothing() {
    use rand::{RngExt, SeedableRng};
    const EVENTS: u64 = 20_000;
    let dir = tempfile::tempdir().unwrap();
    let journal = dir.path().join("journal");
    let p = prefix("kill");
    let config = preset("paper-walls.toml");
    let (events, reference) = reference(&config, SEED, EVENTS);
    assert_eq!(events.len() as u64, EVENTS, "paper-walls: every atom meets a surface");
    let estimator = |n: usize| {
        Proc::start(
            dir.path(),
            &format!("estimator{n}"),
            estimator_cmd("iox2", "iox2")
                .args(["--iox2-prefix", &p, "--fsync", "never", "--journal-dir"])
                .arg(&journal),
        )
    };
    let mut est = estimator(0);
    let src = Proc::start(
        dir.path(),
        "source",
        source_cmd_atoms("iox2", 1, EVENTS).args(["--iox2-prefix", &p, "--rate", "5000"]),
    );
    // 20 kills at random times over the 4 s stream, each followed by a restart.
    let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(2026);
    for n in 1..=20 {
        std::thread::sleep(Duration::from_millis(rng.random_range(60..200)));
        unsafe {
            libc::kill(est.child.id() as i32, libc::SIGKILL);
        }
        let _ = est.child.wait();
        est = estimator(n);
    }
    src.finish(Duration::from_secs(120));
    let json = est.finish(Duration::from_secs(120));
    // Every restart must have started: a restarted estimator once found the killed one's
    // publisher slot still taken (its node not yet seen dead), refused to start, and the
    // events sent meanwhile reached nobody (14005 of 20000 missing under load).
    for n in 0..=20 {
        let err = std::fs::read_to_string(dir.path().join(format!("estimator{n}.err"))).unwrap();
        assert!(!err.contains("gbar: error"), "estimator{n} failed:\n{err}");
    }
    assert_same_estimate_after_restarts(&json, &reference);
}

#[test]
fn source_killed_and_restarted_mid_run_changes_nothing() {
    const EVENTS: u64 = 6000;
    let dir = tempfile::tempdir().unwrap();
    let p = prefix("srckill");
    let config = preset("paper-walls.toml");
    let (_, reference) = reference(&config, SEED, EVENTS);
    let est = Proc::start(
        dir.path(),
        "estimator",
        estimator_cmd("iox2", "iox2").args(["--iox2-prefix", &p]),
    );
    let source = |n: usize| {
        Proc::start(
            dir.path(),
            &format!("source{n}"),
            source_cmd_atoms("iox2", 1, EVENTS).args(["--iox2-prefix", &p, "--rate", "6000"]),
        )
    };
    let mut src = source(0);
    std::thread::sleep(Duration::from_millis(400));
    unsafe {
        libc::kill(src.child.id() as i32, libc::SIGKILL);
    }
    let _ = src.child.wait();
    // The restarted source publishes the whole run again: what arrived before is duplicate.
    source(1).finish(Duration::from_secs(60));
    let json = est.finish(Duration::from_secs(60));
    assert_same_estimate_after_restarts(&json, &reference);
    let v: serde_json::Value = serde_json::from_str(json.trim()).unwrap();
    assert!(v["n_duplicate"].as_u64().unwrap() > 0, "{v}");
}

// ---- bad input: property tests of the decoders and the validator, foreign writers ----

mod properties {
    use super::*;
    use proptest::prelude::*;

    fn any_message() -> impl Strategy<Value = AnnihilationEvent> {
        (
            any::<u32>(),
            any::<u64>(),
            prop_oneof![any::<f64>(), -1.0..1.0f64, Just(f64::NAN), Just(f64::INFINITY)],
            prop_oneof![any::<f64>(), -1.0..1.0f64],
            prop_oneof![any::<f64>(), -1.0..1.0f64, Just(0.01), Just(-0.01)],
            prop_oneof![any::<f64>(), -1.0..1.0f64, Just(0.0)],
            any::<u8>(),
        )
            .prop_map(|(run_id, event_id, x_m, y_m, z_m, t_s, surface)| AnnihilationEvent {
                stamp: Time::from_ns(0),
                run_id,
                event_id,
                x_m,
                y_m,
                z_m,
                t_s,
                surface,
            })
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

        /// Random and mutated events never panic the estimator, and whatever is folded in is a
        /// valid event: finite, t > 0, on its declared surface, a known surface code.
        #[test]
        fn random_events_never_panic_and_only_valid_ones_are_used(m in any_message(), first in any::<bool>()) {
            let config = preset("paper-walls.toml");
            let mut live = LiveEstimator::new(&config, if first { None } else { Some(m.run_id) });
            let r = live.on_event(&m).unwrap();
            let valid = m.to_event().map(|e| live.accumulator().validate(&e).is_ok()).unwrap_or(false);
            match r {
                Received::Accepted(_) => prop_assert!(valid, "{m:?} was accepted"),
                Received::Rejected(_) => {}
                other => prop_assert!(false, "unexpected {other:?}"),
            }
            let est = live.estimate_msg(Time::now());
            prop_assert_eq!(est.n_received, 1);
            prop_assert!(live.accumulator().log_likelihood().iter().all(|x| !x.is_nan()));
        }

        /// Journal records: any byte string either decodes to exactly what was encoded or is
        /// refused; a flipped bit is always caught by the checksum.
        #[test]
        fn journal_records_survive_or_are_refused(m in any_message(), bit in 0usize..(64 * 8)) {
            use gbar::live::journal::{decode, encode};
            let r = encode(&m);
            let back = decode(&r).unwrap();
            prop_assert_eq!(encode(&back), r);
            let mut bad = r;
            bad[bit / 8] ^= 1 << (bit % 8);
            prop_assert!(decode(&bad).is_none());
        }

        /// CDR bytes from a foreign writer: decoding garbage never panics.
        #[test]
        fn garbage_cdr_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..200)) {
            use rustdds::no_key::DeserializerAdapter;
            // The decoder our ROS 2 subscriptions use (RustDDS's CDR adapter).
            let _ = rustdds::CDRDeserializerAdapter::<AnnihilationEvent>::from_bytes(
                &bytes,
                rustdds::RepresentationIdentifier::CDR_LE,
            );
        }
    }
}

#[test]
fn garbage_on_the_shared_memory_service_is_counted_not_folded() {
    use rand::{Rng, SeedableRng};
    const GARBAGE: usize = 300;
    let dir = tempfile::tempdir().unwrap();
    let p = prefix("garbage");
    let config = preset("paper-walls.toml");
    let (events, reference) = reference(&config, SEED, 500);
    let est = Proc::start(
        dir.path(),
        "estimator",
        estimator_cmd("iox2", "iox2").args(["--iox2-prefix", &p, "--run-id", "1"]),
    );
    let node = gbar::transport::iox2::Iox2::new(&p, "foreign_writer").unwrap();
    let mut publisher = node.event_publisher().unwrap();
    use gbar::live::EventSink;
    let start = Instant::now();
    while publisher.readers() < 1 {
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "the estimator did not subscribe"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    // Random bytes in the layout of gbar::AnnihilationEvent, interleaved with a real run.
    let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(7);
    let garbage = |rng: &mut rand_xoshiro::Xoshiro256PlusPlus| {
        let mut b = [0u8; 56];
        rng.fill_bytes(&mut b);
        let f = |a: usize| f64::from_le_bytes(b[a..a + 8].try_into().unwrap());
        AnnihilationEvent {
            stamp: Time::from_ns(0),
            run_id: u32::from_le_bytes(b[8..12].try_into().unwrap()) | 2, // never run 1
            event_id: u64::from_le_bytes(b[16..24].try_into().unwrap()),
            x_m: f(24),
            y_m: f(32),
            z_m: f(40),
            t_s: f(48),
            surface: b[12],
        }
    };
    let mut sent_garbage = 0;
    for (i, e) in events.iter().enumerate() {
        if i % 2 == 0 && sent_garbage < GARBAGE {
            publisher.event(&garbage(&mut rng)).unwrap();
            sent_garbage += 1;
        }
        publisher.event(&message(1, i as u64, e)).unwrap();
    }
    while sent_garbage < GARBAGE {
        publisher.event(&garbage(&mut rng)).unwrap();
        sent_garbage += 1;
    }
    let start = RunInfo::start(Time::now(), 1, config.to_toml_string());
    publisher
        .run_info(&start.end(Time::now(), events.len() as u64, false))
        .unwrap();
    publisher.finish(Duration::from_secs(1)).unwrap();
    let json = est.finish(Duration::from_secs(60));
    let v: serde_json::Value = serde_json::from_str(json.trim()).unwrap();
    assert_eq!(v["n_rejected"], GARBAGE as u64, "{v}");
    assert_eq!(v["rejected_by"]["wrong_run"], GARBAGE as u64, "{v}");
    assert_eq!(v["n_used"], reference.counts().used, "{v}");
    let g = v["g_mean_m_s2"].as_f64().unwrap();
    assert!((g - reference.estimate().unwrap().g_mean_m_s2).abs() < 1e-12 * g);
}

// ---- floods: a million events over each transport ----

/// Peak resident memory of a process so far (VmHWM), MiB.
fn peak_rss_mib(pid: u32) -> Option<f64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

/// Flood the estimator with 10⁶ events as fast as the source can: every one is received and
/// used or counted (none missing), and the estimator's peak memory stays under `bound_mib`.
fn flood(transport: &str, extra: &[&str], bound_mib: f64) {
    const EVENTS: u64 = 1_000_000;
    let dir = tempfile::tempdir().unwrap();
    // A light analysis (fast mode, 101 points) so the flood takes seconds, not minutes.
    let text = std::fs::read_to_string(preset_path("paper-walls.toml"))
        .unwrap()
        .replace("grid_points = 601", "grid_points = 101")
        .replace("mode = \"exact\"", "mode = \"fast\"");
    let cfg = dir.path().join("flood.toml");
    std::fs::write(&cfg, text).unwrap();
    // Over DDS a loaded machine can stall delivery for seconds (repairs wait for heartbeats):
    // the estimator must not take such a pause for the end of the run.
    let idle = if transport == "ros2" { "10" } else { "3" };
    let mut est_cmd = Command::new(gbar_bin());
    est_cmd
        .args(["estimator", "--config"])
        .arg(&cfg)
        .args([
            "--input",
            transport,
            "--publish",
            transport,
            "--exit-when-idle",
            idle,
            "--json",
        ])
        .args(["--max-rate", "20"])
        .args(extra);
    let est = Proc::start(dir.path(), "estimator", &mut est_cmd);
    let pid = est.child.id();
    let mut src_cmd = Command::new(gbar_bin());
    src_cmd
        .args(["source", "--config"])
        .arg(&cfg)
        .args([
            "--atoms",
            &EVENTS.to_string(),
            "--transport",
            transport,
            "--wait-for-readers",
            "1",
        ])
        .args(extra);
    let src = Proc::start(dir.path(), "source", &mut src_cmd);
    let start = Instant::now();
    let mut peak: f64 = 0.0;
    let src_out = std::thread::spawn(move || src.finish(Duration::from_secs(300)));
    while let Some(m) = peak_rss_mib(pid) {
        peak = peak.max(m);
        if start.elapsed() > Duration::from_secs(300) {
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    src_out.join().unwrap();
    let json = est.finish(Duration::from_secs(300));
    let v: serde_json::Value = serde_json::from_str(json.trim()).unwrap();
    assert_eq!(v["n_events"], EVENTS, "{v}");
    assert_eq!(v["n_missing"], 0, "{v}");
    assert_eq!(v["n_rejected"], 0, "{v}");
    assert_eq!(v["n_duplicate"], 0, "{v}");
    assert_eq!(
        v["n_used"].as_u64().unwrap() + v["n_disk"].as_u64().unwrap(),
        EVENTS,
        "{v}"
    );
    eprintln!(
        "{transport}: 10^6 events in {:.1} s, estimator peak RSS {peak:.0} MiB",
        start.elapsed().as_secs_f64()
    );
    assert!(peak < bound_mib, "peak RSS {peak:.0} MiB above {bound_mib} MiB");
}

#[test]
fn a_million_events_over_iceoryx2_lose_nothing_in_bounded_memory() {
    let p = prefix("flood");
    flood("iox2", &["--iox2-prefix", &p], 100.0);
}

/// `tests/fixtures/lossy_udp.c` built as an LD_PRELOAD library in `dir`.
fn lossy_udp_library(dir: &Path) -> PathBuf {
    let lib = dir.join("lossy_udp.so");
    let out = Command::new("gcc")
        .args(["-shared", "-fPIC", "-O2", "-Wall", "-Werror", "-o"])
        .arg(&lib)
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/lossy_udp.c"))
        .arg("-ldl")
        .output()
        .expect("gcc runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    lib
}

/// RTPS's reliable protocol must repair lost datagrams: here the source and the estimator each
/// drop 20 % of the data, heartbeats and acknowledgements they send (discovery is spared; see
/// the fixture), and the estimator must still get every event exactly once, whatever was lost.
/// (On loopback RustDDS packs up to 64 kB, about a thousand events, in one datagram: a lost
/// datagram is a lost thousand.)
#[test]
fn events_over_ros2_lose_nothing_when_datagrams_are_lost() {
    enter_private_network();
    let dir = tempfile::tempdir().unwrap();
    let lib = lossy_udp_library(dir.path());
    let config = preset("paper-walls.toml");
    const LOSSY_ATOMS: u64 = 20_000;
    let (_, reference) = reference(&config, SEED, LOSSY_ATOMS);
    let lossy = |c: &mut Command, seed: &str| {
        c.env("LD_PRELOAD", &lib)
            .env("LOSSY_UDP_PERCENT", "20")
            .env("LOSSY_UDP_DOMAIN", "25")
            .env("LOSSY_UDP_SEED", seed);
    };
    let mut e = estimator_cmd_idle("ros2", "ros2", "10");
    e.args(["--domain-id", "25"]);
    lossy(&mut e, "1");
    let est = Proc::start(dir.path(), "estimator", &mut e);
    let mut s = source_cmd_atoms("ros2", 1, LOSSY_ATOMS);
    s.args(["--domain-id", "25"]);
    lossy(&mut s, "2");
    Proc::start(dir.path(), "source", &mut s).finish(Duration::from_secs(60));
    let src = std::fs::read_to_string(dir.path().join("source.err")).unwrap();
    assert!(
        !src.contains("fewer than"),
        "the source did not see the estimator: {src}"
    );
    let json = est.finish(Duration::from_secs(60));
    let v: serde_json::Value = serde_json::from_str(json.trim()).unwrap();
    // Both sides did lose datagrams (the shim reports at exit).
    for name in ["source", "estimator"] {
        let err = std::fs::read_to_string(dir.path().join(format!("{name}.err"))).unwrap();
        let dropped: u64 = err
            .lines()
            .find_map(|l| l.strip_prefix("lossy_udp: dropped "))
            .and_then(|r| r.split(' ').next()?.parse().ok())
            .unwrap_or_else(|| panic!("no lossy_udp report from the {name}: {err}"));
        assert!(dropped > 0, "the {name} dropped no datagram: {err}");
    }
    assert_eq!(v["n_events"], LOSSY_ATOMS, "{v}");
    assert_eq!(v["n_missing"], 0, "{v}");
    assert_same_estimate(&json, &reference);
}

/// The estimator learns of the source's events writer late: the first three datagrams the
/// source sends that name the topic (its discovery announcements) are lost, so they come only
/// with the discovery repair while the writer may already be sending. Every event must still
/// reach the estimator's application side. (RustDDS 0.15.1 lost part of a run in about one round
/// in seven here, acknowledging events its DataReader never delivered; four rounds.)
#[test]
fn events_over_ros2_arrive_whole_when_the_writer_is_discovered_late() {
    enter_private_network();
    let dir = tempfile::tempdir().unwrap();
    let lib = lossy_udp_library(dir.path());
    let config = preset("paper-walls.toml");
    let (_, reference) = reference(&config, SEED, ATOMS);
    for round in 0..4 {
        let domain = (27 + round).to_string();
        // Idle 5 s: discovery here can take a few seconds (the repair of what was lost).
        let mut e = estimator_cmd_idle("ros2", "ros2", "5");
        e.args(["--domain-id", &domain]);
        let est = Proc::start(dir.path(), &format!("estimator{round}"), &mut e);
        let mut s = source_cmd("ros2", 1);
        s.args(["--domain-id", &domain])
            .env("LD_PRELOAD", &lib)
            .env("LOSSY_UDP_DROP_FIRST_WITH", "rt/gbar/events")
            .env("LOSSY_UDP_DROP_FIRST_COUNT", "3");
        Proc::start(dir.path(), &format!("source{round}"), &mut s).finish(Duration::from_secs(60));
        let err = std::fs::read_to_string(dir.path().join(format!("source{round}.err"))).unwrap();
        assert!(err.contains("lossy_udp: dropped 3 "), "round {round}: {err}");
        let json = est.finish(Duration::from_secs(60));
        let v: serde_json::Value = serde_json::from_str(json.trim()).unwrap();
        assert_eq!(v["n_events"], ATOMS, "round {round}: {v}");
        assert_same_estimate(&json, &reference);
    }
}

#[test]
fn a_million_events_over_ros2_lose_nothing_in_bounded_memory() {
    enter_private_network();
    flood("ros2", &["--domain-id", "23"], 400.0);
}

// ---- recording (MCAP) and replay ----

#[test]
fn a_recorded_run_is_read_by_the_python_mcap_readers_and_replays_to_the_same_estimate() {
    let dir = tempfile::tempdir().unwrap();
    let p = prefix("rec");
    let config = preset("paper-walls.toml");
    let (events, reference) = reference(&config, SEED, ATOMS);
    let mcap = dir.path().join("run.mcap");
    let est = Proc::start(
        dir.path(),
        "estimator",
        estimator_cmd("iox2", "iox2").args(["--iox2-prefix", &p]),
    );
    let rec = Proc::start(
        dir.path(),
        "record",
        Command::new(gbar_bin())
            .args(["record", "--exit-when-idle", "3", "--iox2-prefix", &p, "--out"])
            .arg(&mcap),
    );
    Proc::start(
        dir.path(),
        "source",
        source_cmd("iox2", 2).args(["--iox2-prefix", &p, "--rate", "3000"]),
    )
    .finish(Duration::from_secs(60));
    assert_same_estimate(&est.finish(Duration::from_secs(60)), &reference);
    rec.finish(Duration::from_secs(60));

    // Independent readers: the Python mcap package with mcap-ros2-support, decoding each
    // message with the schema stored in the file.
    let script = r#"
import json, sys
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
r = make_reader(open(sys.argv[1], 'rb'), decoder_factories=[DecoderFactory()])
out = {'profile': r.get_header().profile, 'events': [], 'estimates': [], 'likelihood_lens': [], 'schemas': {}}
for schema, channel, message, msg in r.iter_decoded_messages():
    out['schemas'][channel.topic] = [schema.name, schema.encoding, channel.message_encoding]
    if channel.topic == '/gbar/events':
        out['events'].append([msg.event_id, msg.x_m, msg.z_m, msg.t_s, msg.surface, msg.stamp.sec])
    elif channel.topic == '/gbar/estimate':
        # NaN (no estimate before any event) is not JSON: null.
        out['estimates'].append([msg.n_used, msg.g_mean_m_s2 if msg.g_mean_m_s2 == msg.g_mean_m_s2 else None])
    elif channel.topic == '/gbar/likelihood':
        out['likelihood_lens'].append(len(msg.likelihood))
print(json.dumps(out))
"#;
    let o = Command::new(python()).args(["-c", script]).arg(&mcap).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["profile"], "ros2");
    assert_eq!(
        v["schemas"]["/gbar/estimate"],
        serde_json::json!(["gbar_msgs/msg/GravityEstimate", "ros2msg", "cdr"])
    );
    let got = v["events"].as_array().unwrap();
    assert_eq!(got.len(), events.len());
    for (i, (g, e)) in got.iter().zip(&events).enumerate() {
        assert_eq!(g[0], i as u64);
        assert_eq!(g[1].as_f64().unwrap(), e.position_m.x, "event {i}");
        assert_eq!(g[2].as_f64().unwrap(), e.position_m.z, "event {i}");
        assert_eq!(g[3].as_f64().unwrap(), e.t_s, "event {i}");
        assert_eq!(g[4], e.surface.code());
        assert!(g[5].as_i64().unwrap() > 1_700_000_000, "stamps are wall-clock times");
    }
    let last = v["estimates"].as_array().unwrap().last().unwrap().clone();
    assert_eq!(last[0], reference.counts().used);
    assert!(
        v["likelihood_lens"]
            .as_array()
            .unwrap()
            .iter()
            .all(|n| *n == config.estimator().grid_points())
    );

    // Replaying the recording through a fresh estimator reproduces the recorded final estimate.
    let p2 = prefix("replay");
    let est = Proc::start(
        dir.path(),
        "estimator2",
        estimator_cmd("iox2", "iox2").args(["--iox2-prefix", &p2]),
    );
    Proc::start(
        dir.path(),
        "replay",
        Command::new(gbar_bin())
            .args(["source", "--config"])
            .arg(preset_path("paper-walls.toml"))
            .args([
                "--transport",
                "iox2",
                "--wait-for-readers",
                "1",
                "--as-fast-as-possible",
            ])
            .args(["--iox2-prefix", &p2, "--replay"])
            .arg(&mcap),
    )
    .finish(Duration::from_secs(60));
    let j: serde_json::Value = serde_json::from_str(est.finish(Duration::from_secs(60)).trim()).unwrap();
    assert_eq!(j["n_used"], last[0]);
    assert_eq!(j["g_mean_m_s2"].as_f64().unwrap(), last[1].as_f64().unwrap());

    // gbar plot draws the recording: the likelihood's CSV is the last recorded likelihood.
    let plots = dir.path().join("plots");
    let o = Command::new(gbar_bin())
        .arg("plot")
        .arg(&mcap)
        .arg("--out")
        .arg(&plots)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for f in [
        "likelihood.svg",
        "likelihood.png",
        "estimate_history.svg",
        "estimate_history.png",
    ] {
        assert!(std::fs::metadata(plots.join(f)).unwrap().len() > 1000, "{f}");
    }
    let csv = std::fs::read_to_string(plots.join("likelihood.csv")).unwrap();
    assert_eq!(
        csv.lines().count(),
        1 + config.estimator().grid_points() as usize,
        "{}",
        &csv[..200]
    );
}

#[test]
fn gbar_estimate_counts_duplicate_and_missing_event_ids_like_the_estimator() {
    let dir = tempfile::tempdir().unwrap();
    let config = preset("paper-walls.toml");
    let csv = write_csv(dir.path(), &config, 5, 300);
    let text = std::fs::read_to_string(&csv).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    // Drop rows 11..=15 (ids 10..14) and repeat rows 31..=33.
    let mut edited: Vec<&str> = Vec::new();
    for (i, l) in lines.iter().enumerate() {
        if (11..=15).contains(&i) {
            continue;
        }
        edited.push(l);
        if (31..=33).contains(&i) {
            edited.push(l);
        }
    }
    // And row 41 (id 40) again with another time: a conflict, not a duplicate.
    let conflicting = {
        let mut f: Vec<String> = lines[41].split(',').map(String::from).collect();
        f[4] = format!("{}", f[4].parse::<f64>().unwrap() * 1.5);
        f.join(",")
    };
    edited.push(&conflicting);
    let path = dir.path().join("edited.csv");
    std::fs::write(&path, edited.join("\n") + "\n").unwrap();
    let o = Command::new(gbar_bin())
        .args(["estimate", "--json", "--config"])
        .arg(preset_path("paper-walls.toml"))
        .arg("--events")
        .arg(&path)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["n_missing"], 5, "{v}");
    assert_eq!(v["n_duplicate"], 3, "{v}");
    assert_eq!(v["n_conflicting"], 1, "{v}");
    assert_eq!(v["n_events"], 295, "{v}");
}
