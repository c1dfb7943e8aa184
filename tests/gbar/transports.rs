//! The real processes over the real transports: `gbar source` → `gbar estimator` over
//! iceoryx2 and over ROS 2 (DDS), Python peers written with the `iceoryx2` and `cyclonedds`
//! packages alone, lost datagrams, late discovery, and floods of a million events.
//!
//! Every DDS test enters a network namespace of its own first (`unshare(CLONE_NEWNET)`, then
//! `ip link set lo up`), so no DDS packet can leave the machine; every iceoryx2 test uses its
//! own prefix. Processes are bounded by timeouts; readiness is awaited (the source's
//! `--wait-for-readers`), not slept for.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use crate::support::*;

// ---- processes over iceoryx2 ----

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
    let pid = est.pid();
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

#[test]
fn a_transport_library_error_is_named_once_in_what_gbar_prints() {
    // Found by the adversarial pass of issue 14: with the library's error kept as the source,
    // `gbar: error:` printed it twice ("…: ExceedsMaxSupportedPublishers:
    // PublisherCreateError::ExceedsMaxSupportedPublishers"). gbar/events takes 4 publishers.
    let dir = tempfile::tempdir().unwrap();
    let p = prefix("pub_limit");
    let holders: Vec<Proc> = (0..4)
        .map(|k| {
            Proc::start(
                dir.path(),
                &format!("source{k}"),
                source_cmd_atoms("iox2", 1, 10).args(["--iox2-prefix", &p]),
            )
        })
        .collect();
    // The four hold their publishers while they wait for a reader (up to 20 s).
    std::thread::sleep(Duration::from_millis(1500));
    let fifth = Proc::start(
        dir.path(),
        "source4",
        source_cmd_atoms("iox2", 1, 10).args(["--iox2-prefix", &p]),
    );
    let (code, _, err) = fifth.finish_any(Duration::from_secs(30));
    assert_eq!(code, Some(1), "{err}");
    assert_eq!(err.matches("ExceedsMaxSupportedPublishers").count(), 1, "{err}");
    assert!(
        err.contains("gbar: error: iceoryx2: creating a publisher on gbar/events: ExceedsMaxSupportedPublishers"),
        "{err}"
    );
    drop(holders);
}

/// Start the Python peer that creates `gbar/events` before gbar does (`create-first`), and wait
/// until the service exists.
fn peer_creating_events_first(dir: &Path, p: &str, foreign_type: bool) -> Proc {
    let mut cmd = Command::new(python());
    cmd.arg(peer("iox2_peer.py"))
        .args(["create-first", "--prefix", p, "--timeout", "30"]);
    if foreign_type {
        cmd.arg("--foreign-type");
    }
    let name = if foreign_type {
        "py_foreign_type"
    } else {
        "py_default_limits"
    };
    let first = Proc::start(dir, name, &mut cmd);
    let out = dir.join(format!("{name}.out"));
    let deadline = Instant::now() + Duration::from_secs(30);
    while !std::fs::read_to_string(&out).unwrap_or_default().contains("created") {
        assert!(Instant::now() < deadline, "the Python peer did not create gbar/events");
        std::thread::sleep(Duration::from_millis(50));
    }
    first
}

#[test]
fn a_peer_that_created_the_events_service_first_with_other_settings_is_named_with_what_to_use() {
    // Issue 15: a lab process that opens gbar/events first with iceoryx2's default limits (2
    // publishers) or its own type name makes `gbar source` fail with the library's name for it
    // alone (`DoesNotSupportRequestedAmountOfPublishers`, `IncompatibleTypes`); the message must
    // say what happened and which settings a peer must use.
    let dir = tempfile::tempdir().unwrap();
    for (foreign_type, library_name) in [
        (false, "DoesNotSupportRequestedAmountOfPublishers"),
        (true, "IncompatibleTypes"),
    ] {
        let p = prefix(if foreign_type { "first_type" } else { "first_limits" });
        let mut first = peer_creating_events_first(dir.path(), &p, foreign_type);
        let source = Proc::start(
            dir.path(),
            "source",
            source_cmd_atoms("iox2", 1, 5).args(["--iox2-prefix", &p]),
        );
        let (code, _, err) = source.finish_any(Duration::from_secs(30));
        first.kill();
        assert_eq!(code, Some(1), "{err}");
        for needed in [
            library_name,
            "gbar/events",
            &format!("prefix `{p}`"),
            "another process",
            "msg/include/gbar_shm.h",
            "GBAR_EVENTS_MAX_PUBLISHERS",
            "GBAR_ANNIHILATION_EVENT_TYPE_NAME",
        ] {
            assert!(err.contains(needed), "the message lacks `{needed}`:\n{err}");
        }
    }
}

#[test]
fn the_nodes_log_on_rosout_as_well_as_stderr_for_a_cyclonedds_reader() {
    // Issue 15: `enable_rosout(true)` was set, yet a full run published no Log message; rqt_console
    // and bags saw nothing. A Cyclone DDS reader of /rosout (rcl_interfaces/msg/Log, as rclpy
    // subscribes) must see the estimator's lines, named gbar_estimator, while the run goes on.
    enter_private_network();
    let dir = tempfile::tempdir().unwrap();
    // Until the estimator's last line, written just before it exits: it waits for the readers'
    // acknowledgements of its /rosout lines (RosLogger::flush) before it goes.
    let rosout = rosout_reader(dir.path(), "39", "final state of run 1");
    let est = Proc::start(
        dir.path(),
        "estimator",
        estimator_cmd_idle("ros2", "ros2", "3").args(["--domain-id", "39"]),
    );
    Proc::start(
        dir.path(),
        "source",
        source_cmd_atoms("ros2", 1, 300).args(["--domain-id", "39"]),
    )
    .finish(Duration::from_secs(60));
    let lines = rosout.finish(Duration::from_secs(60));
    est.finish_any(Duration::from_secs(60));
    assert!(
        rosout_line(&lines, "final state of run 1: COMPLETE: all 300 events of the run")["name"] == "gbar_estimator"
    );
    let line = rosout_line(&lines, "following run 1");
    assert_eq!(line["name"], "gbar_estimator", "{line}");
    assert_eq!(line["level"], 20, "INFO is 20 in rcl_interfaces/msg/Log: {line}");
    assert!(
        line["sec"].as_i64().unwrap() > 1_700_000_000,
        "a wall-clock stamp: {line}"
    );
}

/// The ROS graph as a Cyclone DDS peer on loopback sees it: node `name`'s entry and the DDS
/// endpoints, once the node lists writers of `writes` and readers of `reads` that discovery knows.
fn ros_graph(dir: &Path, domain: &str, name: &str, writes: &[&str], reads: &[&str]) -> serde_json::Value {
    let peer = Proc::start(
        dir,
        &format!("py_graph_{name}"),
        &mut graph_peer(domain, name, writes, reads),
    );
    graph_of(peer)
}

#[test]
fn the_nodes_endpoints_are_theirs_in_the_ros_graph_and_carry_their_type_hashes() {
    // Issue 15, items 1 and 2: the writers of /gbar/estimate, /gbar/likelihood and /gbar/events
    // were raw DDS writers in no node's ros_discovery_info entry (`ros2 node info` listed none),
    // and no endpoint announced a REP-2011 type hash (empty USER_DATA). A Cyclone DDS peer reads
    // what rmw builds the graph from: ros_discovery_info and the DCPS endpoints.
    use gbar::msg::{AnnihilationEvent, GravityEstimate, Likelihood, RosMessage, RunInfo};
    enter_private_network();
    let dir = tempfile::tempdir().unwrap();
    let typehash = |h: String| format!("typehash={h};");
    // rcl_interfaces/msg/Log's published hash (Jazzy).
    let log = typehash("RIHS01_e28ce254ca8abc06abf92773b74602cdbf116ed34fbaf294fb9f81da9f318eac".into());

    // The source, waiting for a reader of its events.
    let mut source = Proc::start(
        dir.path(),
        "source",
        // Two readers awaited: the peer's own reader of the events does not start the run.
        source_cmd_atoms("ros2", 2, 50).args(["--domain-id", "43"]),
    );
    let g = ros_graph(
        dir.path(),
        "43",
        "gbar_source",
        &["rt/gbar/events", "rt/gbar/run_info", "rt/rosout"],
        &[],
    );
    let w = node_endpoints(&g, true);
    for (topic, hash) in [
        ("rt/gbar/events", typehash(AnnihilationEvent::type_hash())),
        ("rt/gbar/run_info", typehash(RunInfo::type_hash())),
        ("rt/rosout", log.clone()),
    ] {
        assert!(
            w.contains(&(topic.to_string(), hash.clone())),
            "gbar_source should write {topic} with {hash}: {w:?}"
        );
    }
    source.kill();

    // The estimator: its publishers and its subscriptions.
    let est = Proc::start(
        dir.path(),
        "estimator",
        estimator_cmd_idle("ros2", "ros2", "3").args(["--domain-id", "43"]),
    );
    let g = ros_graph(
        dir.path(),
        "43",
        "gbar_estimator",
        &["rt/gbar/estimate", "rt/gbar/likelihood", "rt/rosout"],
        &["rt/gbar/events", "rt/gbar/run_info"],
    );
    let w = node_endpoints(&g, true);
    for (topic, hash) in [
        ("rt/gbar/estimate", typehash(GravityEstimate::type_hash())),
        ("rt/gbar/likelihood", typehash(Likelihood::type_hash())),
        ("rt/rosout", log.clone()),
    ] {
        assert!(
            w.contains(&(topic.to_string(), hash.clone())),
            "gbar_estimator should write {topic} with {hash}: {w:?}"
        );
    }
    let r = node_endpoints(&g, false);
    for (topic, hash) in [
        ("rt/gbar/events", typehash(AnnihilationEvent::type_hash())),
        ("rt/gbar/run_info", typehash(RunInfo::type_hash())),
    ] {
        assert!(
            r.contains(&(topic.to_string(), hash.clone())),
            "gbar_estimator should read {topic} with {hash}: {r:?}"
        );
    }
    est.finish_any(Duration::from_secs(60));
}

#[test]
fn the_endpoints_every_node_has_carry_the_published_type_hashes_of_their_interfaces() {
    // Issue 15, item 2, the rest: ros2-client's own endpoints (the parameter services,
    // /parameter_events, /clock, ros_discovery_info) announced no type hash, and /clock was
    // typed builtin_interfaces/Time, which no ROS 2 /clock writer matches, nor in the node's entry.
    // The hashes below are
    // Jazzy's published ones (a service's request and reply both carry the service's).
    enter_private_network();
    let dir = tempfile::tempdir().unwrap();
    let hashes = gbar::live::type_hash::TypeLibrary::with_standard_interfaces();
    let typehash = |t: &str| format!("typehash={};", hashes.type_hash(t).unwrap());
    let est = Proc::start(
        dir.path(),
        "estimator",
        estimator_cmd_idle("ros2", "ros2", "3").args(["--domain-id", "43"]),
    );
    let services = [
        ("describe_parameters", "DescribeParameters"),
        ("get_parameter_types", "GetParameterTypes"),
        ("get_parameters", "GetParameters"),
        ("list_parameters", "ListParameters"),
        ("set_parameters", "SetParameters"),
        ("set_parameters_atomically", "SetParametersAtomically"),
    ];
    // Writers: /gbar/estimate, /gbar/likelihood, /rosout, /parameter_events, ros_discovery_info
    // and the seven replies; readers: /gbar/events, /gbar/run_info, /clock and the seven requests
    // (the six parameter services and ~/get_type_description).
    let peer = Proc::start(
        dir.path(),
        "py_graph_standard",
        graph_peer("43", "gbar_estimator", &[], &[]).args(["--standard", "--min-writers", "12", "--min-readers", "10"]),
    );
    let g = graph_of(peer);
    let (w, r) = (node_endpoints(&g, true), node_endpoints(&g, false));
    let mut want_w = vec![
        (
            "rt/parameter_events".to_string(),
            typehash("rcl_interfaces/msg/ParameterEvent"),
        ),
        (
            "ros_discovery_info".to_string(),
            typehash("rmw_dds_common/msg/ParticipantEntitiesInfo"),
        ),
    ];
    let mut want_r = vec![("rt/clock".to_string(), typehash("rosgraph_msgs/msg/Clock"))];
    for (service, srv) in services
        .map(|(service, srv)| (service, format!("rcl_interfaces/srv/{srv}")))
        .into_iter()
        .chain([(
            "get_type_description",
            "type_description_interfaces/srv/GetTypeDescription".to_string(),
        )])
    {
        let h = typehash(&srv);
        want_w.push((format!("rr/gbar_estimator/{service}Reply"), h.clone()));
        want_r.push((format!("rq/gbar_estimator/{service}Request"), h));
    }
    for e in &want_w {
        assert!(w.contains(e), "gbar_estimator should write {e:?}: {w:?}");
    }
    for e in &want_r {
        assert!(r.contains(e), "gbar_estimator should read {e:?}: {r:?}");
    }
    // Every endpoint the node's entry lists exists: the readers of the one-estimator check,
    // dropped after it, were left in the entry.
    for (kind, gids) in [("subscriptions", "readers"), ("publications", "writers")] {
        for gid in g["node"][gids].as_array().unwrap() {
            assert!(
                g[kind].get(gid.as_str().unwrap()).is_some(),
                "{gids} {gid} of the node's entry is no endpoint discovery knows: {g:#}"
            );
        }
    }
    // Spot checks against the published hashes, spelled out.
    assert!(w.contains(&(
        "rr/gbar_estimator/get_parametersReply".to_string(),
        "typehash=RIHS01_bf9803d5c74cf989a5de3e0c2e99444599a627c7ff75f97b8c05b01003675cbc;".to_string()
    )));
    assert!(r.contains(&(
        "rt/clock".to_string(),
        "typehash=RIHS01_692f7a66e93a3c83e71765d033b60349ba68023a8c689a79e48078bcb5c58564;".to_string()
    )));
    est.finish_any(Duration::from_secs(60));
}

#[test]
fn a_tool_gets_the_description_and_sources_of_gbars_types_from_get_type_description() {
    // Issue 15, item 2: no ~/get_type_description, so a tool without gbar_msgs could not learn
    // how to decode /gbar/estimate. A Cyclone DDS client asks, as a tool would; it recomputes
    // the hash of each description it is sent itself and compares it with the one the topic's
    // endpoints announce.
    use gbar::msg::{AnnihilationEvent, GravityEstimate, RosMessage};
    enter_private_network();
    let dir = tempfile::tempdir().unwrap();
    let est = Proc::start(
        dir.path(),
        "estimator",
        estimator_cmd_idle("ros2", "ros2", "4").args(["--domain-id", "43", "--ros-args", "-r", "__ns:=/lab"]),
    );
    let types = format!(
        "{},{}@{},{}@RIHS01_00,std_msgs/msg/String",
        GravityEstimate::ros_type_name(),
        AnnihilationEvent::ros_type_name(),
        AnnihilationEvent::type_hash(),
        AnnihilationEvent::ros_type_name(),
    );
    let out = Proc::start(
        dir.path(),
        "py_type_description",
        Command::new(python()).arg(peer("dds_peer.py")).args([
            "type-description",
            "--domain",
            "43",
            "--namespace",
            "/lab",
            "--node",
            "gbar_estimator",
            "--types",
            &types,
            "--timeout",
            "30",
        ]),
    )
    .finish(Duration::from_secs(60));
    let answers: Vec<serde_json::Value> = out.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(answers.len(), 4, "{out}");
    let (estimate, event, wrong_hash, unknown) = (&answers[0], &answers[1], &answers[2], &answers[3]);
    assert_eq!(estimate["successful"], true, "{estimate}");
    assert_eq!(estimate["hash"], GravityEstimate::type_hash(), "{estimate}");
    assert_eq!(
        estimate["referenced"],
        serde_json::json!(["builtin_interfaces/msg/Time"])
    );
    assert_eq!(
        estimate["sources"][GravityEstimate::ros_type_name()],
        gbar::msg::GRAVITY_ESTIMATE_MSG,
        "the .msg file as it is, comments and all"
    );
    assert_eq!(event["successful"], true, "{event}");
    assert_eq!(event["hash"], AnnihilationEvent::type_hash(), "{event}");
    assert_eq!(wrong_hash["successful"], false);
    assert!(
        wrong_hash["failure_reason"].as_str().unwrap().contains("not RIHS01_00"),
        "{wrong_hash}"
    );
    assert_eq!(unknown["successful"], false);
    assert!(
        unknown["failure_reason"]
            .as_str()
            .unwrap()
            .contains("not used by this node"),
        "{unknown}"
    );
    est.finish_any(Duration::from_secs(60));
}

#[test]
fn a_late_keep_all_reader_of_the_estimate_is_sent_the_latest_estimate_only() {
    // From the adversarial pass of issue 15: /gbar/estimate is keep-last 1 (latched), yet a
    // transient-local reader with keep-all history that joined after a run was sent every
    // estimate of the run, oldest first (RustDDS kept every acknowledged sample; the writer's
    // history grew without bound). `ros2 topic echo --once` then showed a stale estimate.
    enter_private_network();
    let dir = tempfile::tempdir().unwrap();
    let config = preset("paper-walls.toml");
    let (_, reference) = reference(&config, SEED, 500);
    let est = Proc::start(
        dir.path(),
        "estimator",
        estimator_cmd_idle("ros2", "ros2", "8").args(["--domain-id", "47"]),
    );
    Proc::start(
        dir.path(),
        "source",
        source_cmd_atoms("ros2", 1, 500).args(["--domain-id", "47"]),
    )
    .finish(Duration::from_secs(60));
    let late = Proc::start(
        dir.path(),
        "py_late",
        Command::new(python())
            .arg(peer("dds_peer.py"))
            .args(["late-estimates", "--domain", "47", "--timeout", "3"]),
    );
    let got: serde_json::Value = serde_json::from_str(late.finish(Duration::from_secs(60)).trim()).unwrap();
    est.finish_any(Duration::from_secs(60));
    assert_eq!(got["count"], 1, "keep-last 1: {got}");
    assert_eq!(
        got["last"]["run_ended"], true,
        "the latest estimate, of the whole run: {got}"
    );
    assert_eq!(got["last"]["n_used"], reference.counts().used, "{got}");
}
