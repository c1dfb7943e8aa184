//! The live estimator without a transport: exactly-once folding, gaps, runs, its loop's rate
//! limit, and property tests of the decoders and the validator (foreign writers).

use std::time::{Duration, Instant};

use gbar::config::Config;
use gbar::estimate::{Accumulator, Rejection};
use gbar::live::estimator::{LiveEstimator, Received};
use gbar::msg::{AnnihilationEvent, RunInfo, Time};

use crate::support::*;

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
