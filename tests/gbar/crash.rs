//! The run journal, crashes and restarts: an estimator killed mid-stream (20 times), a source
//! killed and restarted, a torn last record: nothing lost, nothing counted twice.

use std::time::Duration;

use gbar::estimate::Accumulator;
use gbar::live::estimator::LiveEstimator;
use gbar::msg::AnnihilationEvent;

use crate::support::*;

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
    // The last restart names the run (as a shift crew would once the source has stopped): on a
    // slow machine the run may be over by then, and an estimator that does not know the run
    // learns it only from a live source.
    let estimator = |n: usize| {
        let mut c = journaled_estimator_cmd("2", &p, &journal);
        if n == 20 {
            c.args(["--run-id", "1"]);
        }
        Proc::start(dir.path(), &format!("estimator{n}"), &mut c)
    };
    let mut est = estimator(0);
    let mut src = Proc::start(
        dir.path(),
        "source",
        source_cmd_atoms("iox2", 1, EVENTS).args(["--iox2-prefix", &p, "--rate", "1000"]),
    );
    // 20 kills at random times, each followed by a restart: every other estimator is killed
    // 60 to 200 ms after it started (on a loaded machine often while it starts, before it
    // subscribed: CI lost 12984 events that way when a starting estimator cleaned its dead
    // predecessor's queue away), the others 60 to 200 ms after they connected to the source.
    let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(2026);
    let mut mid_stream = 0;
    for n in 1..=20 {
        if n % 2 == 0 {
            while src.running() && !est.stderr_contains(&["following run", "ended by its source"]) {
                std::thread::sleep(Duration::from_millis(20));
            }
        }
        std::thread::sleep(Duration::from_millis(rng.random_range(60..200)));
        mid_stream += usize::from(src.running());
        est.kill();
        est = estimator(n);
    }
    // The stream lasts 20 s (at least: the source holds for dead readers); the 20 rounds take
    // some 6 s here.
    assert!(
        mid_stream >= 15,
        "only {mid_stream} of the 20 kills were made while the source ran"
    );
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

/// The estimator dies mid-run and, while it is down, another gbar node of the prefix starts
/// (a shift crew opens a monitor to see what happened), then the estimator is restarted. The
/// source must wait for the estimator, as it does for a slow one: the new node must not clean
/// the dead estimator's queue away and let the source run on to nobody (before: every event
/// sent while the estimator was down beyond the 4096 of the history was missing).
#[test]
fn a_node_started_while_the_estimator_is_down_does_not_let_the_source_lose_events() {
    let (run, mut est, src) = JournaledRun::start("down", 20_000, "5000", "2");
    std::thread::sleep(Duration::from_millis(300));
    est.kill();
    // A monitor joins while no estimator runs; 3 s at 5000 events/s is far beyond the history.
    let mut monitor = Proc::start(
        run.dir.path(),
        "monitor",
        gbar().args(["monitor", "--plain", "--input", "iox2", "--iox2-prefix", &run.p]),
    );
    std::thread::sleep(Duration::from_secs(3));
    let est = run.estimator(1);
    let source_err = run.dir.path().join("source.err");
    src.finish(Duration::from_secs(120));
    let source_log = std::fs::read_to_string(source_err).unwrap();
    let json = est.finish(Duration::from_secs(120));
    monitor.kill();
    assert_same_estimate_after_restarts(&json, &run.reference);
    // The source said that it held the run, and when it went on.
    assert!(source_log.contains("died before event"), "{source_log}");
    assert!(source_log.contains("readers are back after"), "{source_log}");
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
    src.kill();
    // The restarted source publishes the whole run again: what arrived before is duplicate.
    source(1).finish(Duration::from_secs(60));
    let json = est.finish(Duration::from_secs(60));
    assert_same_estimate_after_restarts(&json, &reference);
    let v: serde_json::Value = serde_json::from_str(json.trim()).unwrap();
    assert!(v["n_duplicate"].as_u64().unwrap() > 0, "{v}");
}

/// A reader of the events (`gbar echo events`) is killed and never comes back, while the
/// estimator runs on. The source may hold the run for it at most `--hold-timeout`, then must
/// go on: the estimator gets the whole run. Before: once the dead reader's queue was full the
/// source blocked in iceoryx2 for ever (found by an adversarial pass), and with
/// `--hold-timeout 0` at once, saying nothing.
#[test]
fn a_killed_reader_that_never_returns_holds_the_source_no_longer_than_the_hold_timeout() {
    const EVENTS: u64 = 12_000;
    let config = preset("paper-walls.toml");
    let (_, reference) = reference(&config, SEED, EVENTS);
    for hold in ["0", "2"] {
        let dir = tempfile::tempdir().unwrap();
        let p = prefix(&format!("gone{hold}"));
        let est = Proc::start(
            dir.path(),
            "estimator",
            estimator_cmd_idle("iox2", "iox2", "10").args(["--iox2-prefix", &p]),
        );
        let mut echo = Proc::start(dir.path(), "echo", &mut echo_cmd("events", "100000", "60", &p));
        let src = Proc::start(
            dir.path(),
            "source",
            source_cmd_atoms("iox2", 2, EVENTS).args(["--iox2-prefix", &p, "--rate", "4000", "--hold-timeout", hold]),
        );
        est.wait_for_stderr("following run 1", Duration::from_secs(30));
        std::thread::sleep(Duration::from_millis(500));
        echo.kill();
        // 3 s of stream left, the hold, and the 4096 events a full dead queue takes.
        src.finish(Duration::from_secs(40));
        let json = est.finish(Duration::from_secs(60));
        assert_same_estimate(&json, &reference);
    }
}

/// The estimator is killed just before the end of the run and restarted after it: the source,
/// at the end of its run, must wait for it and hand it the rest and the end. Before (an adversarial pass, 6 runs of 6): the source took the killed estimator's last
/// report, older than 2 s, for a stalled estimator, left as the restart appeared, and the
/// restarted estimator ended RUN OPEN.
#[test]
fn an_estimator_killed_at_the_end_of_the_run_and_restarted_gets_the_end() {
    // The run lasts 3.3 s: killed 0.5 s before its last event, restarted 1.5 s after it.
    let (run, mut est, src) = JournaledRun::start("end", 5000, "1500", "5");
    std::thread::sleep(Duration::from_millis(2800));
    est.kill();
    std::thread::sleep(Duration::from_secs(2));
    let est = run.estimator(1);
    src.finish(Duration::from_secs(90));
    let json = est.finish(Duration::from_secs(90));
    assert_same_estimate_after_restarts(&json, &run.reference);
}

/// A run of `events` atoms over iceoryx2 prefix `tag` at `rate` events/s to a journaled
/// estimator (leaving after `idle_s` idle seconds), which the test kills and restarts with
/// [`JournaledRun::estimator`].
struct JournaledRun {
    dir: tempfile::TempDir,
    journal: std::path::PathBuf,
    p: String,
    idle_s: &'static str,
    reference: Accumulator,
}

impl JournaledRun {
    /// The run started: (the run, its first estimator once it follows run 1, the source).
    fn start(tag: &str, events: u64, rate: &str, idle_s: &'static str) -> (JournaledRun, Proc, Proc) {
        let dir = tempfile::tempdir().unwrap();
        let journal = dir.path().join("journal");
        let p = prefix(tag);
        let (_, reference) = reference(&preset("paper-walls.toml"), SEED, events);
        let run = JournaledRun {
            dir,
            journal,
            p,
            idle_s,
            reference,
        };
        let est0 = run.estimator(0);
        let src = Proc::start(
            run.dir.path(),
            "source",
            source_cmd_atoms("iox2", 1, events).args(["--iox2-prefix", &run.p, "--rate", rate]),
        );
        est0.wait_for_stderr("following run 1", Duration::from_secs(30));
        (run, est0, src)
    }

    /// The `n`th start of the journaled estimator (`estimator{n}.err`).
    fn estimator(&self, n: usize) -> Proc {
        Proc::start(
            self.dir.path(),
            &format!("estimator{n}"),
            &mut journaled_estimator_cmd(self.idle_s, &self.p, &self.journal),
        )
    }
}

/// An estimator over iceoryx2 on prefix `p` with its journal in `journal` (no fsync: a killed
/// process loses nothing written), leaving after `idle_s` seconds without events.
fn journaled_estimator_cmd(idle_s: &str, p: &str, journal: &std::path::Path) -> std::process::Command {
    let mut c = estimator_cmd_idle("iox2", "iox2", idle_s);
    c.args(["--iox2-prefix", p, "--fsync", "never", "--journal-dir"])
        .arg(journal);
    c
}
