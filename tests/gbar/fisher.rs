//! Fisher information, edge term and min-max model against independent computations.

use gbar::config::CurrentMode;
use gbar::estimate::{Accumulator, Grid};
use gbar::fisher::fisher;
use gbar::likelihood::CurrentModel;
use gbar::simulate::{Model, Simulator, Summary};
use rayon::prelude::*;

use crate::preset;

#[test]
fn fisher_information_agrees_with_the_edge_term_and_between_seeds() {
    // The seed's decomposition I = I1 + I2 + I3 with I2 (the edge term, computed from the geometry
    // alone, eq. model_un_sur_tau) dominating at τ = 200 µs; I1 is at most the information without
    // disks. So |I − I2| must stay below I(no disks) + 4 combined standard errors (+ the 1e-2 δg
    // discretisation of the volume formula, relative).
    let model = Model::from_config(&preset("paper-walls.toml"));
    let a = fisher(&model, CurrentMode::Fast, 400_000, 1);
    let b = fisher(&model, CurrentMode::Fast, 400_000, 2);
    let mut bare = model;
    bare.geometry.disk_radius_m = 0.0;
    let none = fisher(&bare, CurrentMode::Fast, 400_000, 1);
    let se = (a.information_se.powi(2) + a.edge_term_se.powi(2)).sqrt();
    assert!(
        (a.information - a.edge_term).abs() < none.information + 4.0 * se + 1e-2 * a.edge_term,
        "I = {} ± {}, I2 = {} ± {}, I(no disks) = {}",
        a.information,
        a.information_se,
        a.edge_term,
        a.edge_term_se,
        none.information
    );
    let se2 = (a.information_se.powi(2) + b.information_se.powi(2)).sqrt();
    assert!((a.information - b.information).abs() < 4.0 * se2);
    // The disks help: the Cramér–Rao spread with disks is well below the one without.
    assert!(a.crb_rel_sigma_sqrt_n < 0.5 * none.crb_rel_sigma_sqrt_n);
    assert_eq!(none.f_mm, 0.0);
    assert!(a.unexplained_events == 0);
}

#[test]
fn exact_and_fast_fisher_information_agree() {
    let model = Model::from_config(&preset("paper-walls.toml"));
    let e = fisher(&model, CurrentMode::Exact, 200_000, 3);
    let f = fisher(&model, CurrentMode::Fast, 200_000, 3);
    // Same atoms: the two differ only by the evaluation of J, far less than the Monte Carlo error.
    assert!(
        (e.information - f.information).abs() < 0.5 * e.information_se,
        "exact {e:?}\nfast {f:?}"
    );
}

/// With τ = 0 the likelihood's support [g_min, g_max] is the intersection, over the events, of the
/// g ranges each event allows around g0 (A_R mapped by g = 2q/t²).
fn support(model: &Model, seed: u64, atoms: u64) -> (f64, f64) {
    let sim = Simulator::new(*model);
    let mut events = Vec::new();
    sim.simulate_range(seed, 0, atoms, &mut events, &mut Summary::default());
    let g0 = model.g_m_s2;
    let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
    for e in events.iter().filter(|e| e.event.surface.is_chamber()) {
        let t = e.event.t_s;
        let q0 = 0.5 * g0 * t * t;
        let allowed = model.geometry.allowed_q(e.event.surface, &e.event.position_m);
        let (a, b) = allowed
            .intervals
            .iter()
            .copied()
            .find(|&(a, b)| q0 > a && q0 < b)
            .expect("a simulated event is allowed at g0");
        lo = lo.max(2.0 * a / (t * t));
        hi = hi.min(2.0 * b / (t * t));
    }
    (lo, hi)
}

#[test]
fn min_max_model_predicts_the_support_of_the_likelihood() {
    // Seed eq. for f_{N,max}: g_max − g0 is nearly exponential with mean 1/(N f_max) (likewise
    // g0 − g_min with f_min). 1500 draws of N = 1000 atoms at τ = 0: the standard error of the
    // mean is 2.6 %; the model's own approximations (F linear, N − 1 ≈ N) are below 3 % here,
    // so the tolerance is 4 standard errors + 3 %.
    let config = preset("paper-walls.toml");
    let mut model = Model::from_config(&config);
    model.photodetachment.tau_s = 0.0;
    let report = fisher(&model, CurrentMode::Fast, 2_000_000, 7);
    let n = 1000u64;
    let draws = 1500u64;
    let ranges: Vec<(f64, f64)> = (0..draws)
        .into_par_iter()
        .map(|d| support(&model, 10_000 + d, n))
        .collect();
    let g0 = model.g_m_s2;
    let up: Vec<f64> = ranges.iter().map(|r| r.1 - g0).collect();
    let down: Vec<f64> = ranges.iter().map(|r| g0 - r.0).collect();
    for (name, x, f) in [("g_max", &up, report.f_max), ("g_min", &down, report.f_min)] {
        let m = x.iter().sum::<f64>() / draws as f64;
        let predicted = 1.0 / (n as f64 * f);
        let se = m / (draws as f64).sqrt();
        eprintln!("{name}: mean distance {m:.5} m/s², min-max model {predicted:.5}");
        assert!(
            (m - predicted).abs() < 4.0 * se + 0.03 * predicted,
            "{name}: mean distance {m} vs 1/(N f) = {predicted}"
        );
    }
    // And the likelihood's own support, on a fine grid, is that interval (one draw).
    let mut raw = config.raw().clone();
    raw.source.tau_s = 0.0;
    raw.estimator.g_min_m_s2 = 9.3;
    raw.estimator.g_max_m_s2 = 10.3;
    raw.estimator.grid_points = 2001;
    let cfg = gbar::config::Config::from_raw(raw, gbar::config::Origin::Inline).unwrap();
    let sim = Simulator::from_config(&cfg);
    let (events, _) = sim.simulate(10_000, n);
    let mut acc = Accumulator::new(
        CurrentModel::new(sim.model, CurrentMode::Exact, 0.0),
        Grid::from_config(&cfg),
    );
    for e in &events {
        acc.add(&e.event);
    }
    let est = acc.estimate().unwrap();
    let step = 0.0005;
    assert!(
        (est.support_m_s2.0 - ranges[0].0).abs() <= step && (est.support_m_s2.1 - ranges[0].1).abs() <= step,
        "{:?} vs {:?}",
        est.support_m_s2,
        ranges[0]
    );
}

/// The big check of issue 3 (about 1.5 min on 2 cores): run with
/// `cargo nextest run --run-ignored ignored-only spread_matches`.
#[test]
#[ignore = "large: 400 draws of 10^4 atoms; run with --run-ignored ignored-only"]
fn spread_matches_the_cramer_rao_bound_at_large_n_and_the_68_interval_covers() {
    // Walls only, τ = 200 µs, N = 1e4 atoms (well above N* ≈ 1800): the spread of ǧ over 400
    // draws must match 1/√(N I) within 10 % (the standard error of a standard deviation from 400
    // draws is 3.5 %, the Fisher information's own error 1 %), and the central 68 % interval must
    // cover g0 in 68 ± 5 % of the draws (binomial standard error 2.3 %).
    let config = preset("paper-walls.toml");
    let mut raw = config.raw().clone();
    raw.estimator.g_min_m_s2 = 9.6;
    raw.estimator.g_max_m_s2 = 10.0;
    raw.estimator.grid_points = 401;
    let config = gbar::config::Config::from_raw(raw, gbar::config::Origin::Inline).unwrap();
    let model = Model::from_config(&config);
    let report = fisher(&model, CurrentMode::Fast, 3_000_000, 11);
    let n = 10_000u64;
    let crb = 1.0 / (n as f64 * report.information).sqrt();
    let sim = Simulator::new(model);
    let grid = Grid::from_config(&config);
    let current = CurrentModel::from_config_with_mode(&config, CurrentMode::Fast);
    let results: Vec<(f64, bool)> = (0..400u64)
        .into_par_iter()
        .map(|d| {
            let mut events = Vec::new();
            sim.simulate_range(90_000 + d, 0, n, &mut events, &mut Summary::default());
            let mut acc = Accumulator::new(current.clone(), grid.clone());
            for e in &events {
                acc.add(&e.event);
            }
            let e = acc.estimate().unwrap();
            (e.g_mean_m_s2, e.ci68_m_s2.0 < 9.81 && 9.81 < e.ci68_m_s2.1)
        })
        .collect();
    let m = results.iter().map(|r| r.0).sum::<f64>() / results.len() as f64;
    let sd = (results.iter().map(|r| (r.0 - m).powi(2)).sum::<f64>() / (results.len() - 1) as f64).sqrt();
    let coverage = results.iter().filter(|r| r.1).count() as f64 / results.len() as f64;
    eprintln!(
        "N = {n}: sd {sd:.5} vs Cramér–Rao {crb:.5} (ratio {:.3}), 68 % coverage {coverage:.3}, mean {m:.5}",
        sd / crb
    );
    assert!((sd / crb - 1.0).abs() < 0.10, "spread {sd} vs CRB {crb}");
    assert!((coverage - 0.68).abs() < 0.05, "coverage {coverage}");
}

#[test]
fn the_open_cylinder_without_disks_says_its_information_is_not_a_number() {
    // Issue 13: the Cramér–Rao bound without disks in the walls-only cylinder varied from 0.27
    // to 0.55 between seeds of 10⁶ atoms, each with a claimed error of a few %: the information
    // per atom diverges there (logarithmically, see gbar::fisher::information_is_finite; the
    // analytic argument is there, a statistical check of a divergence would be a flaky test).
    // Here the flag: on for that geometry only, in `gbar fisher`'s JSON and text.
    use gbar::fisher::information_is_finite;
    let walls = Model::from_config(&crate::preset("paper-walls.toml"));
    let mut bare = walls;
    bare.geometry.disk_radius_m = 0.0;
    assert!(information_is_finite(&walls) && !information_is_finite(&bare));
    let mut closed = Model::from_config(&crate::preset("paper-chamber.toml"));
    closed.geometry.disk_radius_m = 0.0;
    assert!(information_is_finite(&closed));
    let o = crate::support::gbar()
        .args(["fisher", "--atoms", "3000", "--mode", "fast", "--json", "--config"])
        .arg(crate::preset_path("paper-walls.toml"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["no_disks"]["information_finite"], false, "{v}");
    assert_eq!(v["with_disks"]["information_finite"], true, "{v}");
    let o = crate::support::gbar()
        .args(["fisher", "--atoms", "3000", "--mode", "fast", "--config"])
        .arg(crate::preset_path("paper-walls.toml"))
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&o.stdout);
    let (with, without) = text.split_once("without the disks").unwrap();
    assert!(
        !with.contains("diverges") && without.contains("warning: in an open cylinder without disks"),
        "{text}"
    );
}
