//! What a shift asks of the running estimate (issue 16, item 4): the probability that ḡ < 0, and
//! how many more events reach a target precision: against an independent integration of the
//! likelihood, and against what that many more events give.

use gbar::config::CurrentMode;
use gbar::likelihood::CurrentModel;
use gbar::live::estimator::{LiveEstimator, Target};
use gbar::live::msg::Time;
use gbar::shift::SignPosterior;
use gbar::simulate::Simulator;

use crate::support::message;

/// P(ḡ < 0) for a flat prior on [−L, L] by direct integration: log L(g) = Σ ln J(R_i, T_i; g) on
/// a lattice of `n` points (composite Simpson), independent of the grid code; with the
/// trapezoid rule's error on the sign grid's lattice, estimated as |T_h − T_2h| (h its cell: the
/// error of a rule of order one or two is at most that difference, a third of it for smooth ℓ).
fn brute_force_p_negative(cm: &CurrentModel, events: &[gbar::event::Event], limit: f64, n: usize) -> (f64, f64) {
    let h = 2.0 * limit / n as f64;
    let prepared: Vec<_> = events.iter().map(|e| cm.prepare(e)).collect();
    let mut scratch = Vec::new();
    let log_l: Vec<f64> = (0..=n)
        .map(|k| {
            let g = -limit + k as f64 * h;
            prepared.iter().map(|p| cm.current(p, g, &mut scratch).ln()).sum()
        })
        .collect();
    let max = log_l.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    // The mass below 0 over the whole, for a rule of weights `w` on every `stride`-th point
    // (n/2 even: g = 0 is the lattice point n/2, counted half on each side).
    let fraction = |stride: usize, w: &dyn Fn(usize) -> f64| {
        let (mut below, mut all) = (0.0, 0.0);
        for k in (0..=n).step_by(stride) {
            let v = w(k) * (log_l[k] - max).exp();
            all += v;
            let g = -limit + k as f64 * h;
            if g < 0.0 {
                below += v;
            } else if g == 0.0 {
                below += 0.5 * v;
            }
        }
        if all > 0.0 { below / all } else { 0.0 }
    };
    let simpson = fraction(1, &|k| crate::support::simpson_weight(k, n));
    // Trapezoids on the sign grid's lattice (stride n/400) and one twice as coarse.
    let trapezoid = |stride: usize| fraction(stride, &|k| if k == 0 || k == n { 0.5 } else { 1.0 });
    let cells = gbar::shift::SIGN_GRID_POINTS - 1;
    assert_eq!(n % (2 * cells), 0);
    (simpson, (trapezoid(n / cells) - trapezoid(2 * n / cells)).abs())
}

#[test]
fn the_probability_that_g_is_negative_is_the_posterior_mass_below_zero() {
    // In paper-walls one event already settles the sign (P < 1e-5: its time of flight with the
    // recoil speed of 1.8 m/s fixes g to a few m/s²); with a hundred times the excess energy
    // (17.7 m/s, times of flight of ~15 ms) the first events leave it open. The first 1 to 64
    // chamber events of two runs of each. The grid's 401 points over ±19.62 m/s² (step 0.098 m/s²)
    // are a trapezoid rule's: P is that rule's, within its error (see brute_force_p_negative) and
    // the grid's interpolation of ln J (1e-10 relative: 1e-8 of P).
    let text = std::fs::read_to_string(crate::preset_path("paper-walls.toml")).unwrap();
    let hot = text.replace("excess_energy_ueV = 30.0", "excess_energy_ueV = 3000.0");
    assert_ne!(hot, text);
    let mut open_question = 0;
    for (config_text, seed) in [(&text, 21), (&text, 22), (&hot, 23), (&hot, 24)] {
        let config = gbar::config::Config::from_toml_str(config_text, gbar::config::Origin::Inline).unwrap();
        let cm = CurrentModel::from_config_with_mode(&config, CurrentMode::Fast);
        let limit = 2.0 * 9.81;
        {
            let (sim, _) = Simulator::from_config(&config).simulate(seed, 200);
            let events: Vec<_> = sim.iter().map(|s| s.event).filter(|e| e.surface.is_chamber()).collect();
            let mut sign = SignPosterior::new(cm.clone(), limit);
            assert_eq!(sign.probability_negative(), None, "no event, no answer");
            let mut added = 0;
            for n in [1usize, 2, 4, 8, 16, 64] {
                while added < n {
                    sign.add(&events[added]);
                    added += 1;
                }
                let got = sign.probability_negative().unwrap();
                let (brute, rule_error) = brute_force_p_negative(&cm, &events[..n], limit, 40_000);
                let tolerance = rule_error + 1e-8;
                eprintln!("seed {seed} N = {n}: P(g < 0) = {got:e}, brute force {brute:e} (bound {tolerance:.1e})");
                assert!((got - brute).abs() < tolerance, "seed {seed} N = {n}: {got} vs {brute}");
                if brute > 0.01 {
                    open_question += 1;
                }
            }
        }
    }
    assert!(
        open_question >= 4,
        "the hot source leaves the sign open for its first events"
    );
}

#[test]
fn the_events_to_target_bring_the_spread_to_the_target() {
    // paper-walls, target 0.5 % of g: after N0 = 60 events the estimator says how many more
    // reach it; the same run goes on to that many. Over 32 runs the mean spread there is the
    // target, within three standard errors of the mean. Printed beside: the spread where the
    // Cramér–Rao rate alone would have announced the target (too soon: a run this short is
    // below N*, where the shadow edges' 1/N regime rules).
    let config = crate::preset("paper-walls.toml");
    let model = gbar::simulate::Model::from_config(&config);
    let f = gbar::fisher::fisher(&model, CurrentMode::Fast, 40_000, 3);
    let target = Target {
        rel_precision: 0.005,
        spread: gbar::shift::Spread::from_fisher(&f),
    };
    let crb_only = gbar::shift::Spread {
        minmax_rel_sigma_times_n: f64::INFINITY,
        ..target.spread
    };
    let sim = Simulator::from_config(&config);
    let (mut ratios, mut crb_ratios) = (Vec::new(), Vec::new());
    for run in 0..32u64 {
        let (atoms, _) = sim.simulate(31_000 + run, 6000);
        let events: Vec<_> = atoms
            .iter()
            .map(|s| s.event)
            .filter(|e| e.surface.is_chamber())
            .collect();
        let mut est = LiveEstimator::new(&config, Some(1)).with_target(target);
        for (i, e) in events[..60].iter().enumerate() {
            est.on_event(&message(1, i as u64, e)).unwrap();
        }
        let m = est.estimate_msg(Time::default());
        assert_eq!(m.target_rel_precision, 0.005);
        let announced = m.events_to_target;
        assert!(announced.is_finite() && announced > 0.0, "run {run}: {m:?}");
        let crb = (crb_only.events_for(0.005) - 60.0).max(0.0);
        // The spread at the announced total, and at the Cramér–Rao rate's.
        let mut at = |upto: usize| {
            for (i, e) in events
                .iter()
                .enumerate()
                .take(upto)
                .skip(est.estimate_msg(Time::default()).n_used as usize)
            {
                est.on_event(&message(1, i as u64, e)).unwrap();
            }
            let e = est.estimate_msg(Time::default());
            e.g_std_m_s2 / (0.005 * e.g_mean_m_s2.abs())
        };
        let r_crb = at(60 + crb as usize);
        let r = at(60 + announced as usize);
        eprintln!(
            "run {run}: after 60, {announced} more announced ({crb:.0} by the Cramér–Rao rate); σ/target there {r:.3} ({r_crb:.3})"
        );
        ratios.push(r);
        crb_ratios.push(r_crb);
    }
    let (m, se) = crate::time_resolution::mean_se(&ratios);
    let (mc, sec) = crate::time_resolution::mean_se(&crb_ratios);
    eprintln!("σ/target at the announced total: {m:.3} ± {se:.3}; at the Cramér–Rao rate's: {mc:.3} ± {sec:.3}");
    assert!(
        (m - 1.0).abs() < 3.0 * se,
        "σ/target at the announced total: {m} ± {se}"
    );
}

#[test]
fn the_live_estimate_carries_the_sign_and_the_events_to_target_to_shared_memory_peers_and_the_monitor() {
    // gbar estimator --target-precision 0.005 on iceoryx2, a source of 300 atoms, a Python
    // iceoryx2 peer (python/gbar_shm.py's layout) and the plain monitor: the estimate a peer reads
    // carries the sign and the events to the target, those of the same events folded into a
    // LiveEstimator here; the monitor says both.
    use crate::support::{Proc, estimator_cmd_idle, gbar_bin, peer, prefix, python, reference, source_cmd_atoms};
    use std::process::Command;
    use std::time::Duration;
    let dir = tempfile::tempdir().unwrap();
    let p = prefix("shift_live");
    let config = crate::preset("paper-walls.toml");
    let (events, acc) = reference(&config, crate::support::SEED, 300);
    let used = acc.counts().used.to_string();
    let est = Proc::start(
        dir.path(),
        "estimator",
        estimator_cmd_idle("iox2", "iox2", "5").args(["--iox2-prefix", &p, "--target-precision", "0.005"]),
    );
    est.wait_for_stderr("target 0.500 % of g", Duration::from_secs(60));
    let py = Proc::start(
        dir.path(),
        "py_estimate",
        Command::new(python())
            .arg(peer("iox2_peer.py"))
            .args(["read-estimate", "--prefix", &p, "--until-used", &used]),
    );
    let mut monitor = Proc::start(
        dir.path(),
        "monitor",
        Command::new(gbar_bin()).args(["monitor", "--plain", "--input", "iox2", "--iox2-prefix", &p]),
    );
    Proc::start(
        dir.path(),
        "source",
        source_cmd_atoms("iox2", 1, 300).args(["--iox2-prefix", &p]),
    )
    .finish(Duration::from_secs(60));
    let v: serde_json::Value = serde_json::from_str(py.finish(Duration::from_secs(60)).trim()).unwrap();
    est.finish_any(Duration::from_secs(60));
    // The same events here, with the target the estimator logged (the same Fisher run: fast
    // mode, 50 000 atoms, seed 1).
    let f = gbar::fisher::fisher(
        &gbar::simulate::Model::from_config(&config),
        CurrentMode::Fast,
        50_000,
        1,
    );
    let mut live = LiveEstimator::new(&config, Some(1)).with_target(Target {
        rel_precision: 0.005,
        spread: gbar::shift::Spread::from_fisher(&f),
    });
    for (i, e) in events.iter().enumerate() {
        live.on_event(&message(1, i as u64, e)).unwrap();
    }
    let m = live.estimate_msg(Time::default());
    let e = &v["estimate"];
    assert_eq!(e["n_used"].as_u64().unwrap(), m.n_used);
    assert_eq!(e["p_g_negative"].as_f64().unwrap(), m.p_g_negative, "{e}");
    assert_eq!(e["sign_prior_limit_m_s2"].as_f64().unwrap(), 2.0 * 9.81, "{e}");
    assert_eq!(e["target_rel_precision"].as_f64().unwrap(), 0.005, "{e}");
    assert_eq!(e["events_to_target"].as_f64().unwrap(), m.events_to_target, "{e}");
    assert!(m.events_to_target > 0.0, "{m:?}");
    monitor.kill();
    let (_, lines, _) = monitor.finish_any(Duration::from_secs(10));
    let want = format!("target 0.500 %: ≈ {} more chamber events", m.events_to_target);
    assert!(lines.contains("P(ḡ < 0)") && lines.contains(&want), "{want}: {lines}");
}

#[test]
fn events_of_a_negative_g_make_the_sign_negative_even_where_the_estimates_prior_refuses_them() {
    // Antimatter falling up: events simulated at g = −9.81 analysed with paper-walls, whose
    // estimate has the prior [g0/2, 2 g0] and refuses most of them as impossible for every g.
    // The sign's flat prior on ±2 g0 takes them: after 40 events P(ḡ < 0) is ~1. (It used to
    // take only the events the estimate used: an adversarial run saw P(ḡ < 0) = 0.84 after 42
    // such events.)
    let config = crate::preset("paper-walls.toml");
    let text = std::fs::read_to_string(crate::preset_path("paper-walls.toml")).unwrap();
    let falling_up = gbar::config::Config::from_toml_str(
        &text.replace("g_m_s2 = 9.81", "g_m_s2 = -9.81"),
        gbar::config::Origin::Inline,
    )
    .unwrap();
    assert_eq!(falling_up.physics().g_m_s2(), -9.81);
    let (atoms, _) = Simulator::from_config(&falling_up).simulate(3, 400);
    let mut est = LiveEstimator::new(&config, Some(1));
    for (i, s) in atoms.iter().take(40).enumerate() {
        est.on_event(&message(1, i as u64, &s.event)).unwrap();
    }
    let m = est.estimate_msg(Time::default());
    assert!(m.n_rejected > 0, "the estimate's prior refuses some: {m:?}");
    assert!(m.p_g_negative > 0.999, "P(ḡ < 0) = {}: {m:?}", m.p_g_negative);
}
