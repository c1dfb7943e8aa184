//! Live runs: no event lost, hidden, doubled or invented — a live number is exact, or it says
//! what is missing (issue 12). Each test here reproduces a silent failure found by running the
//! nodes as a user would, with the real processes over iceoryx2 and the real journal files.

use std::process::Command;
use std::time::{Duration, Instant};

use gbar::live::estimator::{IdTracker, LiveEstimator, Received, Seen};
use gbar::live::journal::{Fsync, RECORD_BYTES, header, path_of};
use gbar::msg::{RunInfo, RunState, Time};

use crate::support::{Proc, echo_cmd, estimator_cmd_idle, gbar_bin, message, prefix, reference};
use crate::{preset, preset_path};

fn end_of_run(run_id: u32, n_events: u64) -> RunInfo {
    let config = preset("paper-walls.toml");
    RunInfo::start(Time::now(), run_id, config.to_toml_string()).end(Time::now(), n_events, false)
}

#[test]
fn no_event_used_means_no_estimate_not_the_grid_centre() {
    // Before this fix the first message of a run carried ǧ = 9.81 ± 0.577 (the centre and the
    // spread of a uniform ℓ on [8.81, 10.81]) as if it were an estimate.
    let config = preset("paper-walls.toml");
    let live = LiveEstimator::new(&config, None);
    let (e, l) = live.messages(Time::now());
    assert_eq!(e.n_used, 0);
    for (name, x) in [
        ("g_mean", e.g_mean_m_s2),
        ("g_std", e.g_std_m_s2),
        ("g_mle", e.g_mle_m_s2),
        ("ci68_low", e.ci68_low_m_s2),
        ("ci95_high", e.ci95_high_m_s2),
    ] {
        assert!(x.is_nan(), "{name} = {x} with no event used");
    }
    assert_eq!(e.state(), RunState::NoEstimate);
    assert_eq!(l.likelihood.len(), config.estimator().grid_points() as usize);
}

#[test]
fn the_end_of_run_makes_a_lost_tail_count_as_missing() {
    let config = preset("paper-walls.toml");
    let (events, _) = reference(&config, 3, 40);
    let mut live = LiveEstimator::new(&config, None);
    // The first 30 of 40 events arrive; the tail is lost.
    for (i, e) in events.iter().take(30).enumerate() {
        live.on_event(&message(1, i as u64, e)).unwrap();
    }
    let before = live.estimate_msg(Time::now());
    assert_eq!(before.n_missing, 0, "nothing below the largest id is missing");
    assert!(
        matches!(before.state(), RunState::Open { n_missing: 0 }),
        "{:?}",
        before.state()
    );
    // The end says the run had 40 events: 10 missing, exactly.
    let n = events.len() as u64;
    assert_eq!(live.on_run_info(&end_of_run(1, n)), Received::RunInfo(Ok(())));
    let after = live.estimate_msg(Time::now());
    assert!(after.run_ended);
    assert_eq!(after.n_run_events, n);
    assert_eq!(after.n_missing, n - 30);
    assert_eq!(
        after.state(),
        RunState::Incomplete {
            n_missing: n - 30,
            n_run_events: n
        }
    );
    // The rest arrives late: complete. An id beyond the end is refused, not counted.
    for (i, e) in events.iter().enumerate().skip(30) {
        live.on_event(&message(1, i as u64, e)).unwrap();
    }
    assert_eq!(
        live.on_event(&message(1, n, &events[0])).unwrap(),
        Received::Rejected(gbar::estimate::Rejection::IdOutOfRange)
    );
    let done = live.estimate_msg(Time::now());
    assert_eq!(done.state(), RunState::Complete { n_run_events: n });
    assert_eq!(done.n_missing, 0);
}

#[test]
fn a_second_copy_with_another_content_is_a_conflict_not_a_duplicate() {
    let config = preset("paper-walls.toml");
    let (a, _) = reference(&config, 1, 10);
    let (b, _) = reference(&config, 2, 10);
    let mut live = LiveEstimator::new(&config, None);
    for (i, e) in a.iter().enumerate() {
        live.on_event(&message(1, i as u64, e)).unwrap();
    }
    let used = live.accumulator().counts().used;
    // The same events again: duplicates (a restarted source).
    assert_eq!(live.on_event(&message(1, 0, &a[0])).unwrap(), Received::Duplicate);
    // Another source on the same run id: its events conflict with the first copies.
    assert_eq!(live.on_event(&message(1, 1, &b[1])).unwrap(), Received::Conflict);
    let e = live.estimate_msg(Time::now());
    assert_eq!((e.n_duplicate, e.n_conflicting), (1, 1));
    assert_eq!(e.n_used, used, "the conflicting copy is not folded in");
    assert_eq!(e.state(), RunState::Conflict { n_conflicting: 1 });
}

#[test]
fn a_foreign_id_far_beyond_the_run_neither_wraps_nor_fakes_missing_events() {
    let mut ids = IdTracker::default();
    assert_eq!(ids.insert(u64::MAX, 7), Seen::New);
    assert_eq!(
        ids.missing(),
        u64::MAX,
        "ids 0 .. 2^64-2 are below it: no wrap to a small number"
    );
    let config = preset("paper-walls.toml");
    let (events, _) = reference(&config, 1, 3);
    let mut live = LiveEstimator::new(&config, None);
    live.on_event(&message(1, 0, &events[0])).unwrap();
    assert_eq!(
        live.on_event(&message(1, u64::MAX, &events[1])).unwrap(),
        Received::Rejected(gbar::estimate::Rejection::IdOutOfRange)
    );
    let e = live.estimate_msg(Time::now());
    assert_eq!(e.n_missing, 0);
    assert_eq!(e.n_rejected, 1);
}

#[test]
fn one_flipped_bit_costs_one_journal_record_which_then_counts_as_missing() {
    let dir = tempfile::tempdir().unwrap();
    let config = preset("paper-walls.toml");
    let (events, _) = reference(&config, 5, 400);
    let n = events.len() as u64;
    {
        let mut live = LiveEstimator::new(&config, Some(2))
            .with_journal(dir.path(), Fsync::Never)
            .unwrap();
        for (i, e) in events.iter().enumerate() {
            live.on_event(&message(2, i as u64, e)).unwrap();
        }
        live.accept_run_info(&end_of_run(2, n)).unwrap();
    }
    // One bit of record 100 flipped (a bad sector): before, the journal was cut there and the
    // 300 good records after it were lost, shown as "a torn tail", with n_missing 0.
    let path = path_of(dir.path(), 2);
    let mut bytes = std::fs::read(&path).unwrap();
    bytes[header(&config.analysis_toml_string()).len() + 100 * RECORD_BYTES + 33] ^= 0x04;
    std::fs::write(&path, &bytes).unwrap();
    let mut live = LiveEstimator::new(&config, Some(2))
        .with_journal(dir.path(), Fsync::Never)
        .unwrap();
    let notes = live.take_notes().join("\n");
    assert!(notes.contains("CORRUPTION") && notes.contains("record 100"), "{notes}");
    assert!(!notes.contains("torn"), "{notes}");
    live.fold(usize::MAX);
    let e = live.estimate_msg(Time::now());
    assert!(e.run_ended, "the end of run is journaled too");
    assert_eq!(e.n_missing, 1, "exactly the damaged record is missing");
    assert_eq!(e.n_received, n - 1);
}

#[test]
fn a_journal_of_another_configuration_is_set_aside_not_replayed() {
    let dir = tempfile::tempdir().unwrap();
    let walls = preset("paper-walls.toml");
    let (events, _) = reference(&walls, 5, 50);
    {
        let mut live = LiveEstimator::new(&walls, Some(3))
            .with_journal(dir.path(), Fsync::Never)
            .unwrap();
        for (i, e) in events.iter().enumerate() {
            live.on_event(&message(3, i as u64, e)).unwrap();
        }
    }
    // The same run id under another analysis: before, its events were folded in silently
    // under the wrong model.
    let chamber = preset("paper-chamber.toml");
    let mut live = LiveEstimator::new(&chamber, Some(3))
        .with_journal(dir.path(), Fsync::Never)
        .unwrap();
    let notes = live.take_notes().join("\n");
    assert!(
        notes.contains("another analysis configuration") && notes.contains("kept aside"),
        "{notes}"
    );
    assert_eq!(live.pending(), 0, "nothing replayed");
    let aside: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.file_name().to_string_lossy().into_owned()))
        .filter(|n| n.starts_with("run-3.gbarj.other-config-"))
        .collect();
    assert_eq!(aside.len(), 1, "the old journal is kept, renamed");
    let kept = std::fs::metadata(dir.path().join(&aside[0])).unwrap().len() as usize;
    assert_eq!(
        kept,
        header(&walls.analysis_toml_string()).len() + events.len() * RECORD_BYTES
    );
}

/// `gbar estimator` over iceoryx2 prefix `p`, exiting after `idle_s` idle seconds.
fn estimator(p: &str, idle_s: &str) -> Command {
    let mut c = estimator_cmd_idle("iox2", "iox2", idle_s);
    c.args(["--iox2-prefix", p]);
    c
}

/// `gbar source` of `atoms` atoms (seed 11, paper-walls) over `transport`, waiting up to
/// `wait_s` seconds for one reader; the caller adds the transport's own arguments.
fn source_over(transport: &str, atoms: u64, wait_s: u32) -> Command {
    let mut c = Command::new(gbar_bin());
    c.args(["source", "--config"])
        .arg(preset_path("paper-walls.toml"))
        .args(["--atoms", &atoms.to_string(), "--seed", "11", "--transport", transport])
        .args(["--wait-for-readers", "1", "--wait-timeout", &wait_s.to_string()]);
    c
}

fn source(p: &str, atoms: u64) -> Command {
    let mut c = source_over("iox2", atoms, 20);
    c.args(["--iox2-prefix", p]);
    c
}

#[test]
fn a_reader_started_before_an_as_fast_as_possible_source_gets_every_event() {
    // Before: a reader started 0.1 s before a source of more than 4096 events (the reader's
    // queue) got only ids 0..4095 in about one run in four, the source reporting success.
    let dir = tempfile::tempdir().unwrap();
    let config = preset("paper-walls.toml");
    let (events, _) = reference(&config, 11, 8000);
    for round in 0..6 {
        let p = prefix(&format!("early{round}"));
        let echo = Proc::start(
            dir.path(),
            &format!("echo{round}"),
            Command::new(gbar_bin())
                .args(["echo", "events", "--timeout", "30", "--iox2-prefix", &p])
                .args(["--count", &events.len().to_string()]),
        );
        std::thread::sleep(Duration::from_millis(100));
        Proc::start(dir.path(), &format!("source{round}"), &mut source(&p, 8000)).finish(Duration::from_secs(60));
        let (code, out, err) = echo.finish_any(Duration::from_secs(60));
        assert_eq!(out.lines().count(), events.len(), "round {round}: {err}");
        assert_eq!(code, Some(0), "round {round}: {err}");
    }
}

#[test]
fn an_estimator_restarted_after_the_run_says_it_has_not_seen_the_end() {
    // Before: killed 1.2 s into a run and restarted after the source ended, the estimator
    // reported the 3564 events it had as the run (n_missing 0, exit 0).
    let dir = tempfile::tempdir().unwrap();
    let p = prefix("tail");
    let journal = dir.path().join("journal");
    let est = Proc::start(
        dir.path(),
        "est1",
        estimator(&p, "30")
            .args(["--run-id", "1", "--journal-dir"])
            .arg(&journal),
    );
    // The source holds the run for the killed estimator 1 s (--hold-timeout), then goes on
    // and ends the run before the estimator is restarted.
    let src = Proc::start(
        dir.path(),
        "source",
        source(&p, 3000).args(["--rate", "2000", "--hold-timeout", "1"]),
    );
    std::thread::sleep(Duration::from_millis(600));
    drop(est); // SIGKILL mid-run
    src.finish(Duration::from_secs(60));
    let src_err = std::fs::read_to_string(dir.path().join("source.err")).unwrap();
    assert!(
        src_err.contains("reader(s) of the events died") && src_err.contains("for 1.0 s (1 dead reader(s)"),
        "the source says it held the run for the dead estimator, then went on: {src_err}"
    );
    let (code, out, err) = Proc::start(
        dir.path(),
        "est2",
        estimator(&p, "1")
            .args(["--run-id", "1", "--journal-dir"])
            .arg(&journal),
    )
    .finish_any(Duration::from_secs(60));
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap_or_else(|e| panic!("{e}: {out}\n{err}"));
    let n = v["n_used"].as_u64().unwrap();
    assert!(n > 0, "the journal was replayed: {v}");
    assert_eq!(v["run_ended"], false, "{v}");
    assert_eq!(v["complete"], false, "{v}");
    assert!(v["run_state"].as_str().unwrap().starts_with("RUN OPEN"), "{v}");
    assert_eq!(code, Some(4), "a run not known to be whole is not a success: {err}");
    assert!(err.contains("not that of a whole run"), "{err}");
}

#[test]
fn a_whole_run_over_iceoryx2_ends_complete_and_a_late_reader_gets_the_idle_state_at_once() {
    let dir = tempfile::tempdir().unwrap();
    let p = prefix("idle");
    let config = preset("paper-walls.toml");
    let (events, reference) = reference(&config, 11, 500);
    let est = Proc::start(dir.path(), "estimator", &mut estimator(&p, "8"));
    Proc::start(dir.path(), "source", &mut source(&p, 500)).finish(Duration::from_secs(60));
    std::thread::sleep(Duration::from_millis(1500));
    // The estimator is idle now (the run is over). Before: a reader that joined now got
    // nothing until the next event, i.e. never in a quiet run.
    let t0 = Instant::now();
    let (code, out, err) =
        Proc::start(dir.path(), "echo", &mut echo_cmd("estimate", "1", "3", &p)).finish_any(Duration::from_secs(30));
    let took = t0.elapsed();
    assert_eq!(code, Some(0), "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["n_used"], reference.counts().used, "{v}");
    assert_eq!(v["run_ended"], true);
    assert_eq!(v["n_run_events"], events.len() as u64);
    assert_eq!(v["n_missing"], 0);
    // Process start-up included; the estimator hands the state over within 50 ms.
    assert!(took < Duration::from_secs(2), "{took:?}");
    let (code, out, err) = est.finish_any(Duration::from_secs(60));
    assert_eq!(code, Some(0), "{err}");
    let j: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(j["complete"], true, "{j}");
    assert!(err.contains("COMPLETE"), "{err}");
}

#[test]
fn a_source_that_publishes_to_fewer_readers_than_it_waited_for_says_so_and_exits_5() {
    // Before: the source said "fewer than 2 readers connected ...; publishing anyway" and exited
    // 0, so a shift script that starts it with --wait-for-readers could not tell.
    let dir = tempfile::tempdir().unwrap();
    let echo = |p: &str, name: &str| {
        let mut c = Command::new(gbar_bin());
        c.args(["echo", "events", "--timeout", "30", "--count", "50", "--iox2-prefix", p]);
        Proc::start(dir.path(), name, &mut c)
    };
    let source = |p: &str, name: &str, readers: &str, wait_s: &str| {
        let mut c = Command::new(gbar_bin());
        c.args(["source", "--config"])
            .arg(preset_path("paper-walls.toml"))
            .args([
                "--atoms",
                "50",
                "--seed",
                "11",
                "--transport",
                "iox2",
                "--iox2-prefix",
                p,
            ])
            .args(["--wait-for-readers", readers, "--wait-timeout", wait_s]);
        Proc::start(dir.path(), name, &mut c)
    };
    let p = prefix("fewer_readers");
    let reader = echo(&p, "echo");
    let (code, _, err) = source(&p, "source", "2", "2").finish_any(Duration::from_secs(60));
    assert_eq!(code, Some(5), "{err}");
    assert!(err.contains("published run 1 to 1 of the 2 readers asked for"), "{err}");
    // The one reader there got the whole run all the same.
    let (code, out, err) = reader.finish_any(Duration::from_secs(60));
    assert_eq!(code, Some(0), "{err}");
    assert_eq!(out.lines().count(), 50, "{out}");
    // With the readers asked for, the same run exits 0.
    let p = prefix("enough_readers");
    let reader = echo(&p, "echo2");
    source(&p, "source2", "1", "20").finish(Duration::from_secs(60));
    reader.finish(Duration::from_secs(60));
}

#[test]
fn echo_that_times_out_before_its_count_fails() {
    let dir = tempfile::tempdir().unwrap();
    let p = prefix("echo_to");
    let (code, _, err) =
        Proc::start(dir.path(), "echo", &mut echo_cmd("estimate", "1", "0.5", &p)).finish_any(Duration::from_secs(30));
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("only 0 of the 1"), "{err}");
}

#[test]
fn a_second_estimator_on_one_prefix_refuses_to_start() {
    let dir = tempfile::tempdir().unwrap();
    let p = prefix("two_est");
    let first = Proc::start(dir.path(), "first", &mut estimator(&p, "20"));
    std::thread::sleep(Duration::from_millis(800));
    let (code, _, err) = Proc::start(dir.path(), "second", &mut estimator(&p, "2")).finish_any(Duration::from_secs(30));
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("another estimator already publishes"), "{err}");
    drop(first);
}

/// The files of iceoryx2 prefix `p` in /dev/shm.
fn shm_files(p: &str) -> Vec<std::path::PathBuf> {
    std::fs::read_dir("/dev/shm")
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|f| f.file_name().unwrap().to_string_lossy().starts_with(p))
        .collect()
}

/// Run `sh -c script` as the unprivileged user `nobody` (setpriv, as root).
fn as_nobody(script: &str) -> std::process::Output {
    Command::new("setpriv")
        .args(["--reuid=65534", "--regid=65534", "--clear-groups", "sh", "-c", script])
        .output()
        .expect("setpriv runs (util-linux)")
}

#[test]
fn another_user_can_neither_write_gbars_shared_memory_nor_stop_its_nodes() {
    use std::os::unix::fs::PermissionsExt;
    let dir = tempfile::tempdir().unwrap();
    let p = prefix("sec");
    let run = |name: &str, p: &str| {
        Proc::start(dir.path(), name, &mut estimator(p, "0.3")).finish_any(Duration::from_secs(30))
    };
    let (code, _, err) = run("first", &p);
    assert_eq!(code, Some(3), "{err}");
    // Before: iceoryx2's node-id counter `<prefix>…_node.0_10_0.global_mgmt` was
    // -rw-rw-rw-, and `nobody` writing 4 bytes into it made every later node fail with
    // UnableToGenerateUniqueNodeId.
    let files = shm_files(&p);
    assert!(!files.is_empty());
    for f in &files {
        let mode = std::fs::metadata(f).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode & 0o077, 0, "{} is {mode:o}: reachable by other users", f.display());
        let o = as_nobody(&format!("printf abcd > '{}'", f.display()));
        assert!(!o.status.success(), "nobody wrote into {}", f.display());
        let o = as_nobody(&format!("cat '{}' > /dev/null", f.display()));
        assert!(!o.status.success(), "nobody read {}", f.display());
    }
    let (code, _, err) = run("second", &p);
    assert_eq!(code, Some(3), "gbar still starts: {err}");

    // Another user creating the management file of a prefix first is refused with a message
    // that names the file and its owner (not UnableToGenerateUniqueNodeId).
    let mgmt = files
        .iter()
        .find(|f| f.to_string_lossy().ends_with(".global_mgmt"))
        .expect("the management file");
    let name = mgmt.file_name().unwrap().to_string_lossy().replace(&p, "");
    let p2 = prefix("sec2");
    let squatted = format!("/dev/shm/{p2}{name}");
    let o = as_nobody(&format!(
        "printf 'xxxxxxxxxxxxxxxx' > '{squatted}'; chmod 644 '{squatted}'"
    ));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (code, _, err) = run("squatted", &p2);
    let _ = std::fs::remove_file(&squatted);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains(&squatted) && err.contains("uid 65534"), "{err}");
}

#[test]
fn events_beyond_the_announced_end_flag_the_run_as_a_conflict() {
    // Found by an adversarial run: a source killed after 1483 events of a 3000-event run, then
    // a 1000-event run with the same id; the 483 events past the end stayed folded in and the
    // run showed COMPLETE with the wrong estimate.
    let config = preset("paper-walls.toml");
    let (events, _) = reference(&config, 3, 15);
    let mut live = LiveEstimator::new(&config, None);
    for (i, e) in events.iter().enumerate() {
        live.on_event(&message(1, i as u64, e)).unwrap();
    }
    live.on_run_info(&end_of_run(1, 10));
    let e = live.estimate_msg(Time::now());
    assert_eq!(e.n_conflicting, 5, "{e:?}");
    assert_eq!(e.state(), RunState::Conflict { n_conflicting: 5 });
}

#[test]
fn a_source_stopped_early_leaves_the_run_open_for_its_restart() {
    let config = preset("paper-walls.toml");
    let (events, _) = reference(&config, 3, 20);
    let mut live = LiveEstimator::new(&config, None);
    for (i, e) in events.iter().take(10).enumerate() {
        live.on_event(&message(1, i as u64, e)).unwrap();
    }
    let start = RunInfo::start(Time::now(), 1, config.to_toml_string());
    let r = live.on_run_info(&start.end(Time::now(), 10, true));
    assert!(
        matches!(r, Received::RunInfo(Err(ref why)) if why.contains("stays open")),
        "{r:?}"
    );
    let e = live.estimate_msg(Time::now());
    assert!(!e.run_ended, "an interrupted end does not end the run: {e:?}");
    assert!(matches!(e.state(), RunState::Open { .. }));
    // The restarted source sends the run again and ends it: whole.
    for (i, e) in events.iter().enumerate() {
        live.on_event(&message(1, i as u64, e)).unwrap();
    }
    live.on_run_info(&end_of_run(1, 20));
    assert_eq!(
        live.estimate_msg(Time::now()).state(),
        RunState::Complete { n_run_events: 20 }
    );
}

#[test]
fn a_refused_event_of_the_run_is_counted_as_refused_not_as_missing() {
    let config = preset("paper-walls.toml");
    let (events, _) = reference(&config, 3, 3);
    let mut live = LiveEstimator::new(&config, None);
    live.on_event(&message(1, 0, &events[0])).unwrap();
    let mut bad = message(1, 1, &events[1]);
    bad.t_s = f64::NAN;
    assert!(matches!(live.on_event(&bad).unwrap(), Received::Rejected(_)));
    live.on_event(&message(1, 2, &events[2])).unwrap();
    live.on_run_info(&end_of_run(1, 3));
    let e = live.estimate_msg(Time::now());
    assert_eq!((e.n_rejected, e.n_missing), (1, 0), "{e:?}");
}

#[test]
fn a_replay_whose_ids_are_not_0_1_2_in_order_is_refused_before_publishing() {
    // Found by an adversarial run: a CSV with a duplicated row replayed as a whole run of 301
    // events (the duplicate folded in twice) while `gbar estimate` on the file counted it once.
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("dup.csv");
    let st = Command::new(gbar_bin())
        .args(["simulate", "--config"])
        .arg(preset_path("paper-walls.toml"))
        .args(["--atoms", "20", "--seed", "4", "--out"])
        .arg(&csv)
        .output()
        .unwrap();
    assert!(st.status.success());
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines: Vec<&str> = text.lines().collect();
    lines.insert(5, lines[4]); // row of event 3 twice
    std::fs::write(&csv, lines.join("\n") + "\n").unwrap();
    let p = prefix("replay_ids");
    let (code, _, err) = Proc::start(
        dir.path(),
        "source",
        Command::new(gbar_bin())
            .args(["source", "--config"])
            .arg(preset_path("paper-walls.toml"))
            .args(["--transport", "iox2", "--iox2-prefix", &p, "--replay"])
            .arg(&csv),
    )
    .finish_any(Duration::from_secs(30));
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("event_id 3 where the replay needs 4"), "{err}");
    assert!(!err.contains("published"), "{err}");
}

#[test]
fn a_journal_directory_that_cannot_be_written_is_refused_at_start() {
    // Before: the estimator started, said "ready", and failed only at the first event.
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("not-a-dir");
    std::fs::write(&file, b"x").unwrap();
    let p = prefix("jdir");
    let (code, _, err) = Proc::start(
        dir.path(),
        "estimator",
        estimator(&p, "5").arg("--journal-dir").arg(file.join("journal")),
    )
    .finish_any(Duration::from_secs(30));
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("journal") && !err.contains("ready"), "{err}");
}

#[test]
fn a_recording_started_late_says_so_and_is_not_replayed_as_a_whole_run() {
    // Found by an adversarial run: a recorder started 1.5 s into an 8000-event run wrote 7302
    // events with no warning, and its replay (renumbered from 0) showed COMPLETE: all 7302.
    let dir = tempfile::tempdir().unwrap();
    let p = prefix("late_rec");
    let reader = Proc::start(dir.path(), "echo", &mut echo_cmd("events", "8000", "30", &p));
    let src = Proc::start(dir.path(), "source", source(&p, 8000).args(["--rate", "4000"]));
    // Join once more than the history (4096 events) has gone by.
    let deadline = Instant::now() + Duration::from_secs(30);
    while std::fs::read_to_string(dir.path().join("echo.out")).map_or(0, |t| t.lines().count()) < 5000 {
        assert!(Instant::now() < deadline, "the run does not progress");
        std::thread::sleep(Duration::from_millis(20));
    }
    let mcap = dir.path().join("late.mcap");
    let rec = Proc::start(
        dir.path(),
        "record",
        Command::new(gbar_bin())
            .args(["record", "--exit-when-idle", "2", "--iox2-prefix", &p, "--out"])
            .arg(&mcap),
    );
    src.finish(Duration::from_secs(60));
    reader.finish_any(Duration::from_secs(60));
    let (code, _, err) = rec.finish_any(Duration::from_secs(60));
    assert_eq!(code, Some(0), "{err}");
    assert!(
        err.contains("WARNING: run 1:") && err.contains("of its 8000 events recorded"),
        "{err}"
    );
    let (code, _, err) = Proc::start(
        dir.path(),
        "replay",
        Command::new(gbar_bin())
            .args(["source", "--config"])
            .arg(preset_path("paper-walls.toml"))
            .args(["--transport", "iox2", "--iox2-prefix", &prefix("late_rec2"), "--replay"])
            .arg(&mcap),
    )
    .finish_any(Duration::from_secs(30));
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("not replayed"), "{err}");
}

#[test]
fn a_late_ros2_reader_gets_the_latest_estimate_not_the_oldest() {
    // Found by an adversarial run: over ROS 2 a late `gbar echo estimate --count 1` printed the
    // run's first estimate (n_used 0, NO ESTIMATE) while the estimator held the whole run: the
    // writer sends a late reader every estimate it still holds, oldest first.
    crate::support::enter_private_network();
    let dir = tempfile::tempdir().unwrap();
    let config = preset("paper-walls.toml");
    let (_, reference) = reference(&config, 11, 2000);
    let ros = |c: &mut Command| {
        c.args(["--domain-id", "31"]);
    };
    let est = Proc::start(dir.path(), "estimator", &mut ros2_estimator("31", "15"));
    let mut s = ros2_source("31", 2000);
    Proc::start(dir.path(), "source", &mut s).finish(Duration::from_secs(60));
    std::thread::sleep(Duration::from_secs(1));
    let mut c = Command::new(gbar_bin());
    c.args(["echo", "estimate", "--input", "ros2", "--count", "1", "--timeout", "20"]);
    ros(&mut c);
    let (code, out, err) = Proc::start(dir.path(), "echo", &mut c).finish_any(Duration::from_secs(40));
    assert_eq!(code, Some(0), "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["n_used"], reference.counts().used, "{v}");
    assert_eq!(v["complete"], true, "{v}");
    drop(est);
}

#[test]
fn a_nan_estimate_is_never_shown_as_a_complete_run() {
    // The state is derived from the numbers: events used whose likelihood vanishes on the whole
    // grid leave NaN estimates, and the run must say NO ESTIMATE, not COMPLETE.
    let config = preset("paper-walls.toml");
    let (events, _) = reference(&config, 3, 5);
    let mut live = LiveEstimator::new(&config, None);
    for (i, e) in events.iter().enumerate() {
        live.on_event(&message(1, i as u64, e)).unwrap();
    }
    live.on_run_info(&end_of_run(1, events.len() as u64));
    let mut e = live.estimate_msg(Time::now());
    assert!(e.state().is_complete(), "{e:?}");
    e.g_mean_m_s2 = f64::NAN;
    assert_eq!(e.state(), RunState::NoEstimate);
}

/// The local addresses (IPv4 address, port) of the UDP sockets process `pid` holds, from
/// /proc (the process's own network namespace): IPv6 sockets are returned as "ipv6".
fn udp_sockets_of(pid: u32) -> Vec<(String, u16)> {
    let mut inodes = std::collections::HashSet::new();
    for fd in std::fs::read_dir(format!("/proc/{pid}/fd")).unwrap().flatten() {
        if let Ok(link) = std::fs::read_link(fd.path()) {
            let l = link.to_string_lossy();
            if let Some(inode) = l.strip_prefix("socket:[").and_then(|s| s.strip_suffix(']')) {
                inodes.insert(inode.to_string());
            }
        }
    }
    let mut out = Vec::new();
    for (table, v6) in [("udp", false), ("udp6", true)] {
        let text = std::fs::read_to_string(format!("/proc/{pid}/net/{table}")).unwrap_or_default();
        for line in text.lines().skip(1) {
            let f: Vec<&str> = line.split_whitespace().collect();
            if f.len() < 10 || !inodes.contains(f[9]) {
                continue;
            }
            let (addr, port) = f[1].split_once(':').unwrap();
            let port = u16::from_str_radix(port, 16).unwrap();
            if v6 {
                out.push(("ipv6".to_string(), port));
            } else {
                // /proc prints the address as one little-endian 32-bit hex number.
                let a = u32::from_str_radix(addr, 16).unwrap().to_le_bytes();
                out.push((std::net::Ipv4Addr::from(a).to_string(), port));
            }
        }
    }
    out
}

#[test]
fn dds_sockets_are_bound_to_the_configured_interface_not_to_every_interface() {
    // Found by an adversarial run: with `dds_interfaces = ["127.0.0.1"]` (the default) every
    // DDS socket of a gbar node was bound to 0.0.0.0, open to datagrams from any interface.
    // A second interface in the namespace makes "every interface" more than loopback.
    crate::support::enter_private_network();
    for cmd in [
        "ip link add gbar0 type veth peer name gbar1",
        "ip addr add 10.77.0.1/24 dev gbar0",
        "ip link set gbar0 up",
        "ip link set gbar1 up",
    ] {
        let args: Vec<&str> = cmd.split(' ').collect();
        assert!(
            Command::new(args[0]).args(&args[1..]).status().unwrap().success(),
            "{cmd}"
        );
    }
    let dir = tempfile::tempdir().unwrap();
    let mut e = Command::new(gbar_bin());
    e.args(["estimator", "--config"])
        .arg(preset_path("paper-walls.toml"))
        .args(["--input", "ros2", "--publish", "ros2", "--exit-when-idle", "30"])
        .args(["--domain-id", "32"]);
    let est = Proc::start(dir.path(), "estimator", &mut e);
    // The participant opens its sockets at start; wait until the node's are all there (the
    // discovery and user-traffic listeners, their multicast twins and the senders).
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut sockets = udp_sockets_of(est.pid());
    while sockets.len() < 3 && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(100));
        sockets = udp_sockets_of(est.pid());
    }
    std::thread::sleep(Duration::from_millis(500));
    sockets = udp_sockets_of(est.pid());
    assert!(sockets.len() >= 3, "the estimator opened no DDS sockets: {sockets:?}");
    for (addr, port) in &sockets {
        assert!(
            addr == "127.0.0.1" || addr == "239.255.0.1",
            "a DDS socket of the loopback-only estimator is bound to {addr}:{port}; all: {sockets:?}"
        );
    }
    // And the node still works on loopback: a reader gets the (empty-run) estimate.
    let mut c = Command::new(gbar_bin());
    c.args(["echo", "estimate", "--input", "ros2", "--count", "1", "--timeout", "20"])
        .args(["--domain-id", "32"]);
    let (code, out, err) = Proc::start(dir.path(), "echo", &mut c).finish_any(Duration::from_secs(40));
    assert_eq!(code, Some(0), "{err}");
    assert!(out.contains("n_used"), "{out}");
    drop(est);
}

/// `gbar source` of `atoms` atoms (seed 11, paper-walls) over ROS 2 in DDS domain `domain`,
/// waiting up to 30 s for one reader.
fn ros2_source(domain: &str, atoms: u64) -> Command {
    let mut c = source_over("ros2", atoms, 30);
    c.args(["--domain-id", domain]);
    c
}

/// `gbar estimator` over ROS 2 in DDS domain `domain`, exiting after `idle_s` idle seconds.
fn ros2_estimator(domain: &str, idle_s: &str) -> Command {
    let mut e = estimator_cmd_idle("ros2", "ros2", idle_s);
    e.args(["--domain-id", domain]);
    e
}

#[test]
fn a_second_ros2_estimator_in_one_domain_refuses_to_start_but_a_restart_after_a_kill_starts() {
    // Two estimators in one DDS domain alternated on /gbar/estimate: readers could not tell
    // them apart. A killed estimator's writer stays discovered until its lease expires, so the
    // restart after a crash (the normal recovery) must still start.
    crate::support::enter_private_network();
    let dir = tempfile::tempdir().unwrap();
    let mut first = Proc::start(dir.path(), "first", &mut ros2_estimator("33", "30"));
    std::thread::sleep(Duration::from_secs(4));
    let (code, _, err) =
        Proc::start(dir.path(), "second", &mut ros2_estimator("33", "2")).finish_any(Duration::from_secs(30));
    assert_eq!(code, Some(1), "the second estimator started: {err}");
    assert!(err.contains("another estimator already publishes"), "{err}");

    // The crash and the restart: the first one's writer is still discovered.
    first.kill();
    let restarted = Proc::start(dir.path(), "restarted", &mut ros2_estimator("33", "20"));
    let mut s = ros2_source("33", 300);
    Proc::start(dir.path(), "source", &mut s).finish(Duration::from_secs(60));
    let mut c = Command::new(gbar_bin());
    c.args(["echo", "estimate", "--input", "ros2", "--count", "1", "--timeout", "20"])
        .args(["--domain-id", "33"]);
    let out = Proc::start(dir.path(), "echo", &mut c).finish(Duration::from_secs(40));
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    let config = preset("paper-walls.toml");
    let (_, reference) = reference(&config, 11, 300);
    assert_eq!(v["n_used"], reference.counts().used, "{v}");
    assert_eq!(v["complete"], true, "{v}");
    restarted.signal(libc::SIGTERM);
}

#[test]
fn a_ros2_estimator_paused_and_resumed_still_gets_the_whole_run() {
    // Found by an adversarial run: SIGSTOP then SIGCONT (Ctrl-Z then `fg`, a debugger or strace
    // attaching) interrupted RustDDS's poll with EINTR, and its event and discovery loops ended
    // for good: the node still said "ready" but never received another event (RUN OPEN, exit
    // 4), and a second estimator could start beside it.
    crate::support::enter_private_network();
    let dir = tempfile::tempdir().unwrap();
    let est = Proc::start(dir.path(), "estimator", &mut ros2_estimator("36", "8"));
    std::thread::sleep(Duration::from_secs(3));
    est.signal(libc::SIGSTOP);
    std::thread::sleep(Duration::from_millis(300));
    est.signal(libc::SIGCONT);
    std::thread::sleep(Duration::from_millis(500));
    let mut s = ros2_source("36", 300);
    Proc::start(dir.path(), "source", &mut s).finish(Duration::from_secs(60));
    let out = est.finish(Duration::from_secs(60));
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    let (_, reference) = reference(&preset("paper-walls.toml"), 11, 300);
    assert_eq!(v["n_used"], reference.counts().used, "{v}");
    assert_eq!(v["complete"], true, "{v}");
}

#[test]
fn dds_interfaces_that_are_not_a_local_ipv4_interface_are_refused_with_the_address_named() {
    // Found by an adversarial run: "0.0.0.0", a multicast or broadcast address and IPv6 were
    // accepted (IPv6 then bound 0.0.0.0 and found nobody, silently); an address no interface
    // has failed with "Could not find free ParticipantId".
    crate::support::enter_private_network();
    let dir = tempfile::tempdir().unwrap();
    let base = std::fs::read_to_string(preset_path("paper-walls.toml")).unwrap();
    let with = |list: &str| {
        let path = dir.path().join(format!("cfg{}.toml", list.len()));
        std::fs::write(&path, format!("{base}\n[transport]\ndds_interfaces = {list}\n")).unwrap();
        path
    };
    for (list, code, says) in [
        (r#"["0.0.0.0"]"#, 2, "expected the IPv4 address of a local interface"),
        (
            r#"["239.255.0.1"]"#,
            2,
            "expected the IPv4 address of a local interface",
        ),
        (r#"["::1"]"#, 2, "expected the IPv4 address of a local interface"),
        (
            r#"["10.99.0.1"]"#,
            1,
            "no interface of this host has the address 10.99.0.1",
        ),
    ] {
        let mut e = Command::new(gbar_bin());
        e.args(["estimator", "--config"]).arg(with(list)).args([
            "--input",
            "ros2",
            "--publish",
            "ros2",
            "--exit-when-idle",
            "2",
            "--domain-id",
            "37",
        ]);
        let (got, _, err) = Proc::start(dir.path(), "estimator", &mut e).finish_any(Duration::from_secs(30));
        assert_eq!(got, Some(code), "{list}: {err}");
        assert!(err.contains(says), "{list}: {err}");
    }
}

#[test]
fn a_late_ros2_reader_of_a_busy_estimator_gets_a_fresh_estimate() {
    // Found by an adversarial run: with the estimator publishing after every few events (200
    // events/s from iceoryx2), a late `gbar echo estimate --input ros2 --count 1` printed an
    // estimate 1.5–4.6 s old: the newest of the first 0.3 s of the writer's backlog.
    crate::support::enter_private_network();
    let dir = tempfile::tempdir().unwrap();
    let p = prefix("busy_ros2");
    let mut e = Command::new(gbar_bin());
    e.args(["estimator", "--config"])
        .arg(preset_path("paper-chamber.toml"))
        .args(["--input", "iox2", "--exit-when-idle", "6"])
        .args(["--iox2-prefix", &p, "--domain-id", "38"]);
    let _est = Proc::start(dir.path(), "estimator", &mut e);
    std::thread::sleep(Duration::from_secs(2));
    let mut s = Command::new(gbar_bin());
    s.args(["source", "--config"])
        .arg(preset_path("paper-chamber.toml"))
        .args(["--atoms", "3000", "--seed", "7", "--transport", "iox2", "--rate", "200"])
        .args(["--wait-for-readers", "1", "--wait-timeout", "20", "--iox2-prefix", &p]);
    let src = Proc::start(dir.path(), "source", &mut s);
    std::thread::sleep(Duration::from_secs(4));
    for i in 0..3 {
        let mut c = Command::new(gbar_bin());
        c.args(["echo", "estimate", "--input", "ros2", "--count", "1", "--timeout", "10"])
            .args(["--domain-id", "38"]);
        let out = Proc::start(dir.path(), &format!("echo{i}"), &mut c).finish(Duration::from_secs(30));
        let v: serde_json::Value = serde_json::from_str(out.lines().next().unwrap()).unwrap();
        let stamp_ns = v["stamp"]["sec"].as_i64().unwrap() * 1_000_000_000 + v["stamp"]["nanosec"].as_i64().unwrap();
        let age_s = (gbar::msg::now_ns() - stamp_ns) as f64 * 1e-9;
        assert!(
            age_s < 1.0,
            "echo {i}: the estimate handed out is {age_s:.2} s old: {v}"
        );
    }
    src.finish(Duration::from_secs(60));
}
