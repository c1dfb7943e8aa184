//! Chaos: rounds of random start orders and delays of the source, the estimator (with its
//! journal), the monitor, the recorder (whose whole recordings are replayed), `gbar echo` and
//! the Python iceoryx2 peer, with random
//! SIGKILL/SIGTERM and restarts, over iceoryx2 and over ROS 2. After every round the final
//! state is either the whole run — equal to `gbar estimate` on the events the source published
//! — or flagged, and then the difference is exactly what is reported: the events received plus
//! `n_missing` make the run the source announced.
//!
//! Bounded: a few rounds of at most a few thousand events each in the suite; the larger run is
//! `#[ignore]`d (`cargo nextest run --run-ignored ignored-only -E 'test(/chaos/)'`).

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use rand::{RngExt, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;

use gbar::estimate::Accumulator;

use crate::support::{Proc, enter_private_network, estimator_cmd_idle, gbar_bin, peer, prefix, python};
use crate::{preset, preset_path};

#[derive(Clone, Copy, PartialEq)]
enum Transport {
    Iox2,
    Ros2,
}

impl Transport {
    fn name(self) -> &'static str {
        match self {
            Transport::Iox2 => "iox2",
            Transport::Ros2 => "ros2",
        }
    }
}

/// What the rounds saw, for the report.
#[derive(Default, Debug)]
struct Tally {
    rounds: u32,
    events_published: u64,
    complete: u32,
    flagged: u32,
    missing: u64,
    estimator_kills: u32,
    source_stops: u32,
    /// Whole recordings replayed to the same estimate.
    replays: u32,
}

fn node_args(c: &mut Command, t: Transport, p: &str, domain: u16) {
    match t {
        Transport::Iox2 => c.args(["--iox2-prefix", p]),
        Transport::Ros2 => c.args(["--domain-id", &domain.to_string()]),
    };
}

/// One round, checked; its outcome is added to `tally`.
fn round(dir: &Path, t: Transport, r: u32, rng: &mut Xoshiro256PlusPlus, tally: &mut Tally) {
    let p = prefix(&format!("chaos{r}"));
    let domain = 40 + (r % 50) as u16;
    let run_id = 100 + r;
    let seed = rng.random_range(1..1_000_000u64);
    let atoms = rng.random_range(800..3000u64);
    let journal = dir.join(format!("journal{r}"));
    let estimator = |n: u32, idle: &str| {
        let mut c = Command::new(gbar_bin());
        c.args(["estimator", "--config"])
            .arg(preset_path("paper-walls.toml"))
            .args([
                "--input",
                t.name(),
                "--publish",
                t.name(),
                "--json",
                "--exit-when-idle",
                idle,
            ])
            .args(["--run-id", &run_id.to_string(), "--fsync", "never", "--journal-dir"])
            .arg(&journal);
        node_args(&mut c, t, &p, domain);
        Proc::start(dir, &format!("r{r}_estimator{n}"), &mut c)
    };
    let mut source_cmd = Command::new(gbar_bin());
    source_cmd
        .args(["source", "--config"])
        .arg(preset_path("paper-walls.toml"))
        .args(["--atoms", &atoms.to_string(), "--seed", &seed.to_string()])
        .args(["--run-id", &run_id.to_string(), "--transport", t.name()])
        .args(["--wait-for-readers", "1", "--wait-timeout", "20"]);
    if rng.random_bool(0.7) {
        source_cmd.args(["--rate", &rng.random_range(1500..6000u32).to_string()]);
    }
    node_args(&mut source_cmd, t, &p, domain);
    let mut monitor_cmd = Command::new(gbar_bin());
    monitor_cmd.args(["monitor", "--plain", "--input", t.name()]);
    node_args(&mut monitor_cmd, t, &p, domain);
    let mcap = dir.join(format!("r{r}.mcap"));
    let mut record_cmd = Command::new(gbar_bin());
    record_cmd
        .args(["record", "--input", t.name(), "--exit-when-idle", "4", "--out"])
        .arg(&mcap);
    node_args(&mut record_cmd, t, &p, domain);
    let mut echo_cmd = Command::new(gbar_bin());
    echo_cmd.args([
        "echo",
        "estimate",
        "--input",
        t.name(),
        "--count",
        "1",
        "--timeout",
        "30",
    ]);
    node_args(&mut echo_cmd, t, &p, domain);

    // Random start order and delays of the estimator, the source and the readers.
    let mut order = [0u8, 1, 2, 3, 4, 5];
    for i in (1..order.len()).rev() {
        order.swap(i, rng.random_range(0..=i));
    }
    let (mut est, mut src, mut monitor, mut echo, mut recorder, mut py) = (None, None, None, None, None, None);
    for who in order {
        std::thread::sleep(Duration::from_millis(rng.random_range(0..300)));
        match who {
            0 => est = Some(estimator(0, "3")),
            1 => src = Some(Proc::start(dir, &format!("r{r}_source"), &mut source_cmd)),
            2 => monitor = Some(Proc::start(dir, &format!("r{r}_monitor"), &mut monitor_cmd)),
            3 => echo = Some(Proc::start(dir, &format!("r{r}_echo"), &mut echo_cmd)),
            4 => recorder = Some(Proc::start(dir, &format!("r{r}_record"), &mut record_cmd)),
            _ if t == Transport::Iox2 => {
                // The Python iceoryx2 peer reads our estimate layout.
                let mut c = Command::new(python());
                c.arg(peer("iox2_peer.py")).args([
                    "read-estimate",
                    "--prefix",
                    &p,
                    "--until-used",
                    "1",
                    "--timeout",
                    "60",
                ]);
                py = Some(Proc::start(dir, &format!("r{r}_py"), &mut c));
            }
            _ => {}
        }
    }
    let mut est = est.unwrap();
    let src = src.unwrap();
    // Faults while the run goes on: the estimator killed and restarted 0–2 times; the source
    // stopped (SIGTERM) early in one round of four.
    let mut n = 0;
    for _ in 0..rng.random_range(0..3u32) {
        std::thread::sleep(Duration::from_millis(rng.random_range(50..400)));
        est.kill();
        tally.estimator_kills += 1;
        n += 1;
        est = estimator(n, "3");
    }
    if rng.random_bool(0.25) {
        std::thread::sleep(Duration::from_millis(rng.random_range(50..300)));
        src.signal(libc::SIGTERM);
        tally.source_stops += 1;
    }
    let (code, _, src_err) = src.finish_any(Duration::from_secs(120));
    assert_eq!(code, Some(0), "round {r}: the source failed:\n{src_err}");
    let published: u64 = src_err
        .lines()
        .find_map(|l| {
            l.strip_prefix("gbar source: published ")?
                .split_whitespace()
                .next()?
                .parse()
                .ok()
        })
        .unwrap_or_else(|| panic!("round {r}: no count from the source:\n{src_err}"));
    let (code, out, err) = est.finish_any(Duration::from_secs(120));
    let j: serde_json::Value =
        serde_json::from_str(out.trim()).unwrap_or_else(|e| panic!("round {r}: {e}: {out}\n{err}"));
    // The reference: `gbar estimate` on the events the source published (ids 0..published).
    let config = preset("paper-walls.toml");
    let (events, _) = gbar::simulate::Simulator::from_config(&config).simulate(seed, atoms);
    let events: Vec<_> = events.iter().take(published as usize).map(|e| e.event).collect();
    let mut reference = Accumulator::from_config(&config);
    reference.add_batch(&events);
    tally.rounds += 1;
    tally.events_published += published;
    if j["complete"] == true {
        assert_eq!(code, Some(0), "round {r}: {err}");
        assert_eq!(j["n_run_events"], published, "round {r}: {j}");
        assert_eq!(j["n_used"], reference.counts().used, "round {r}: {j}");
        let g = j["g_mean_m_s2"].as_f64().unwrap();
        let want = reference.estimate().unwrap().g_mean_m_s2;
        assert!((g - want).abs() <= 1e-12 * want, "round {r}: {g} vs {want}");
        assert_eq!(j["n_conflicting"], 0, "round {r}: {j}");
        tally.complete += 1;
    } else {
        // Flagged: never a silent success, and the counts say exactly what is missing.
        let state = j["run_state"].as_str().unwrap();
        // (Over ROS 2 a restarted estimator gets only new events: restarted after the run, it
        // may have none, and says so.)
        let expected = if state.starts_with("NO ESTIMATE") { 3 } else { 4 };
        assert_eq!(
            code,
            Some(expected),
            "round {r}: a run not known whole must fail: {j}\n{err}"
        );
        assert!(
            state.starts_with("INCOMPLETE") || state.starts_with("RUN OPEN") || state.starts_with("NO ESTIMATE"),
            "round {r}: {j}"
        );
        let received = j["n_events"].as_u64().unwrap();
        if j["run_ended"] == true {
            assert_eq!(j["n_run_events"], published, "round {r}: {j}");
            assert_eq!(received + j["n_missing"].as_u64().unwrap(), published, "round {r}: {j}");
        } else {
            assert!(received <= published, "round {r}: {j}");
        }
        tally.missing += j["n_missing"].as_u64().unwrap();
        tally.flagged += 1;
    }
    // The recorder says whether it holds the whole run; a whole recording replays to the
    // same estimate.
    let (code, _, rec_err) = recorder.unwrap().finish_any(Duration::from_secs(60));
    assert_eq!(code, Some(0), "round {r}: record: {rec_err}");
    if rec_err.contains(&format!("run {run_id}: all {published} events recorded")) {
        let p2 = prefix(&format!("chaos{r}_replay"));
        let est2 = {
            let mut c = estimator_cmd_idle("iox2", "iox2", "2");
            c.args(["--iox2-prefix", &p2]);
            Proc::start(dir, &format!("r{r}_replay_estimator"), &mut c)
        };
        Proc::start(
            dir,
            &format!("r{r}_replay"),
            Command::new(gbar_bin())
                .args(["source", "--config"])
                .arg(preset_path("paper-walls.toml"))
                .args(["--transport", "iox2", "--iox2-prefix", &p2, "--wait-for-readers", "1"])
                .args(["--as-fast-as-possible", "--run-id", &run_id.to_string(), "--replay"])
                .arg(&mcap),
        )
        .finish(Duration::from_secs(60));
        let out = est2.finish(Duration::from_secs(60));
        let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
        assert_eq!(v["complete"], true, "round {r}: replay: {v}");
        assert_eq!(v["n_used"], reference.counts().used, "round {r}: replay: {v}");
        tally.replays += 1;
    }
    if let Some(py) = py {
        let (code, _, py_err) = py.finish_any(Duration::from_secs(90));
        if j["n_used"].as_u64().unwrap() > 0 {
            assert_eq!(code, Some(0), "round {r}: the Python peer: {py_err}");
        }
    }
    // The readers end on their own and saw the estimator's state: the echo got an estimate,
    // the monitor's last line says the same as the estimator.
    let (code, _, echo_err) = echo.unwrap().finish_any(Duration::from_secs(60));
    assert_eq!(code, Some(0), "round {r}: echo: {echo_err}");
    // (Over ROS 2 the monitor notices the estimator gone only after the DDS lease: it is
    // stopped here once it has had time to show the final state.)
    let monitor = monitor.unwrap();
    std::thread::sleep(Duration::from_millis(1500));
    monitor.signal(libc::SIGTERM);
    let (_, mon_out, mon_err) = monitor.finish_any(Duration::from_secs(60));
    let label = j["run_state"].as_str().unwrap();
    let last_with_state = mon_out.lines().rev().find(|l| l.contains(" · run ")).unwrap_or("");
    if j["n_used"].as_u64().unwrap() > 0 {
        assert!(
            last_with_state.contains(label),
            "round {r}: the monitor's last line does not say `{label}`:\n{last_with_state}\n{mon_err}"
        );
    }
}

fn chaos(t: Transport, rounds: u32, seed: u64) {
    if t == Transport::Ros2 {
        enter_private_network();
    }
    let dir = tempfile::tempdir().unwrap();
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let mut tally = Tally::default();
    for r in 0..rounds {
        round(dir.path(), t, r, &mut rng, &mut tally);
    }
    eprintln!("chaos over {}: {tally:?}", t.name());
    assert_eq!(tally.rounds, rounds);
}

#[test]
fn chaos_over_iceoryx2_every_round_is_whole_or_says_what_is_missing() {
    chaos(Transport::Iox2, 5, 12);
}

#[test]
fn chaos_over_ros2_every_round_is_whole_or_says_what_is_missing() {
    chaos(Transport::Ros2, 3, 13);
}

#[test]
#[ignore = "larger chaos run (about 5 minutes): cargo nextest run --run-ignored ignored-only -E 'test(/chaos/)'"]
fn chaos_large_over_iceoryx2() {
    chaos(Transport::Iox2, 40, 2026);
}

#[test]
#[ignore = "larger chaos run: cargo nextest run --run-ignored ignored-only -E 'test(/chaos/)'"]
fn chaos_large_over_ros2() {
    chaos(Transport::Ros2, 15, 2027);
}
