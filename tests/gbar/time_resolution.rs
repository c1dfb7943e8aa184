//! The detector's time resolution in the likelihood (`[detector] time_resolution_s`, σ_t): the
//! current convolved with the logistic and the Gaussian, against a brute-force convolution of
//! the current without it; its derivative; the grid evaluation; and unbiased estimates on
//! events simulated with it.

use gbar::config::{Config, CurrentMode, Origin};
use gbar::estimate::{Accumulator, Grid};
use gbar::likelihood::CurrentModel;
use gbar::simulate::{Model, Simulator};
use rayon::prelude::*;

use crate::preset_path;

/// The preset `name` with a time resolution of `sigma_s`.
fn with_time_resolution(name: &str, sigma_s: f64) -> Config {
    with_time_resolution_edited(name, sigma_s, |t| t)
}

/// The same, its text edited by `edit` first.
fn with_time_resolution_edited(name: &str, sigma_s: f64, edit: impl Fn(String) -> String) -> Config {
    let text = edit(std::fs::read_to_string(preset_path(name)).unwrap());
    Config::from_toml_str(
        &format!("{text}\n[detector]\ntime_resolution_s = {sigma_s:e}\n"),
        Origin::Inline,
    )
    .unwrap_or_else(|e| panic!("{e}"))
}

/// ∫ J_0(R, T − ε; g) φ_σ(ε) dε by composite Simpson over ±8σ (2000 intervals), J_0 the exact
/// current without a time resolution: the definition of the current with one.
fn brute_force(without: &CurrentModel, e: &gbar::event::Event, g: f64, sigma: f64) -> f64 {
    let n = 2000;
    let h = 16.0 * sigma / n as f64;
    let mut scratch = Vec::new();
    let mut sum = 0.0;
    for k in 0..=n {
        let eps = -8.0 * sigma + k as f64 * h;
        let mut shifted = *e;
        shifted.t_s -= eps;
        let p = without.prepare(&shifted);
        let phi = (-0.5 * (eps / sigma).powi(2)).exp() / ((2.0 * std::f64::consts::PI).sqrt() * sigma);
        let w = crate::support::simpson_weight(k, n);
        sum += w * phi * without.current(&p, g, &mut scratch);
    }
    sum * h / 3.0
}

/// Whether the event's detected time is within `reach` of a step of its allowed set at g.
fn near_a_step(cm: &CurrentModel, e: &gbar::event::Event, g: f64, reach: f64) -> bool {
    let mut scratch = Vec::new();
    cm.prepare(e).allowed.time_intervals(g, &mut scratch);
    scratch
        .iter()
        .any(|&(a, b)| (e.t_s - a).abs() < reach || (b.is_finite() && (e.t_s - b).abs() < reach))
}

#[test]
fn the_exact_current_with_a_time_resolution_is_the_convolution_of_the_current_without() {
    // τ = 500 µs (paper-chamber) and 200 µs with quantum reflection (paper-chamber-qr: the
    // reflected terms are convolved too); σ_t from a tenth of τ to 2.4 τ. Events near a step
    // are the hard cases: a step within 3 (τ + σ_t) of T, and a few far from every step.
    // Simpson's error over ±8σ with 2000 intervals is below 1e-10 of J (J_0 varies on τ and
    // σ_t/125 ≤ τ/50); the exact J_0 is good to ~2e-8, the panels of k to ~1e-8: 1e-6.
    for (name, sigmas) in [
        ("paper-chamber.toml", [50e-6, 500e-6, 1.2e-3]),
        ("paper-chamber-qr.toml", [20e-6, 200e-6, 480e-6]),
    ] {
        // The multiple-reflection map is a density at (R, T) taken from a simulation, not a
        // current convolved here: the reflected terms are checked with the uniform floor.
        let no_map = |t: String| t.replace("multiple_reflection_map = true", "multiple_reflection_map = false");
        let base = crate::preset(name);
        let tau = base.source().tau_s();
        for sigma in sigmas {
            let config = with_time_resolution_edited(name, sigma, no_map);
            let with = CurrentModel::from_config_with_mode(&config, CurrentMode::Exact);
            // The same density floor for both (with quantum reflection it is estimated from a
            // simulation of the configuration, whose times the resolution spreads).
            let without = CurrentModel::new(Model::from_config(&base), CurrentMode::Exact, with.background_per_m2_s);
            let (events, _) = Simulator::from_config(&config).simulate(41, 3000);
            let (mut near, mut far) = (0, 0);
            let mut scratch = Vec::new();
            for e in events.iter().map(|e| &e.event).filter(|e| e.surface.is_chamber()) {
                let is_near = near_a_step(&without, e, 9.81, 3.0 * (tau + sigma));
                if (is_near && near == 12) || (!is_near && far == 4) {
                    continue;
                }
                for g in [9.81, 10.1] {
                    let j = with.current(&with.prepare(e), g, &mut scratch);
                    let brute = brute_force(&without, e, g, sigma);
                    assert!(
                        (j - brute).abs() <= 1e-6 * brute.abs() + 1e-12 * j.abs().max(1.0),
                        "{name}, σ_t = {sigma}: event {} at g = {g}: J {j:e}, brute force {brute:e}",
                        e.event_id
                    );
                }
                if is_near {
                    near += 1
                } else {
                    far += 1
                }
                if near == 12 && far == 4 {
                    break;
                }
            }
            assert!(near == 12 && far == 4, "{name}, σ_t = {sigma}: {near} near, {far} far");
        }
    }
}

#[test]
fn with_a_time_resolution_the_grid_and_the_derivative_agree_with_the_pointwise_current() {
    // As without a resolution: the grid's values equal the pointwise current (1e-9 of ln J),
    // and ∂J/∂g (for the Fisher information) the central difference of J (h = 3e-4 m/s², see
    // likelihood::the_convolved_derivative_matches_the_finite_difference_of_the_current).
    let config = with_time_resolution("paper-chamber.toml", 300e-6);
    let sim = Simulator::from_config(&config);
    let (events, _) = sim.simulate(43, 1500);
    let grid = Grid::from_config(&config);
    let mut scratch = Vec::new();
    for mode in [CurrentMode::Exact, CurrentMode::Fast] {
        let cm = CurrentModel::from_config_with_mode(&config, mode);
        let mut out = vec![0.0; grid.len()];
        let (mut tested, mut steep) = (0, 0);
        for e in events.iter().map(|e| &e.event).filter(|e| e.surface.is_chamber()) {
            let p = cm.prepare(e);
            cm.log_current_on_grid(&p, &grid.g_m_s2, &mut out, &mut scratch);
            for (k, &g) in grid.g_m_s2.iter().enumerate().step_by(37) {
                let j = cm.current(&p, g, &mut scratch);
                let expected = if j > 0.0 { j.ln() } else { f64::NEG_INFINITY };
                assert!(
                    (out[k] - expected).abs() < 1e-9 || out[k] == expected,
                    "{mode}: event {} at g = {g}: grid {} pointwise {expected}",
                    e.event_id,
                    out[k]
                );
            }
            for g in [9.81, 10.3] {
                let (j, dj) = cm.current_and_derivative(&p, g, &mut scratch);
                if j <= 0.0 {
                    continue;
                }
                let h = 3e-4;
                let fd = (cm.current(&p, g + h, &mut scratch) - cm.current(&p, g - h, &mut scratch)) / (2.0 * h);
                assert!(
                    (dj - fd).abs() < 1e-4 * (dj.abs() + j),
                    "{mode}: event {} g {g}: dJ/dg {dj} vs finite difference {fd} (J = {j})",
                    e.event_id
                );
                tested += 1;
                steep += usize::from((dj / j).abs() > 10.0);
            }
        }
        assert!(
            tested > 1000 && steep > 3,
            "{mode}: {tested} tested, {steep} near an edge"
        );
    }
}

#[test]
fn a_vanishing_time_resolution_gives_the_current_and_the_information_without_one() {
    let base = crate::preset("paper-chamber.toml");
    let config = with_time_resolution("paper-chamber.toml", 1e-3 * base.source().tau_s());
    // The kernel's variance grows by σ_t² = 1e-6 τ² against π²τ²/3: J moves by ~1e-6. (With a
    // resolution the Fisher information's plain score replaces the Rao–Blackwell average.)
    assert_vanishing_resolution_limit(&base, &config, (44, 7), (1e-5, 0.0), "σ_t → 0");
}

/// A detector resolution → 0 in `config` against the perfect detector of `base`: the current of
/// each chamber event of 2000 atoms (seed `seeds.0`) at g = 9.81 in both modes agrees within
/// `tolerance.0` J + `tolerance.1`, and the Fisher information per atom (40 000 atoms, seed
/// `seeds.1`, the same atoms for both) within three standard errors of the difference.
pub(crate) fn assert_vanishing_resolution_limit(
    base: &Config,
    config: &Config,
    seeds: (u64, u64),
    tolerance: (f64, f64),
    what: &str,
) {
    let (events, _) = Simulator::from_config(base).simulate(seeds.0, 2000);
    let mut scratch = Vec::new();
    for mode in [CurrentMode::Exact, CurrentMode::Fast] {
        let (a, b) = (
            CurrentModel::from_config_with_mode(base, mode),
            CurrentModel::from_config_with_mode(config, mode),
        );
        for e in events.iter().map(|e| &e.event).filter(|e| e.surface.is_chamber()) {
            let (ja, jb) = (
                a.current(&a.prepare(e), 9.81, &mut scratch),
                b.current(&b.prepare(e), 9.81, &mut scratch),
            );
            assert!(
                (ja - jb).abs() <= tolerance.0 * ja + tolerance.1,
                "{what}, {mode}: event {}: {ja:e} vs {jb:e}",
                e.event_id
            );
        }
    }
    let f = |c: &Config| gbar::fisher::fisher(&Model::from_config(c), CurrentMode::Fast, 40_000, seeds.1);
    let (ia, ib) = (f(base), f(config));
    let se = (ia.information_se.powi(2) + ib.information_se.powi(2)).sqrt();
    assert!(
        (ia.information - ib.information).abs() < 3.0 * se,
        "I = {} ± {} without, {} ± {} with {what}",
        ia.information,
        ia.information_se,
        ib.information,
        ib.information_se
    );
}

/// ǧ of `draws` draws of `atoms` atoms simulated and analysed (fast mode) with `config`, and
/// the same events analysed with `analysed_with`.
pub(crate) fn draws(
    config: &Config,
    analysed_with: &Config,
    atoms: u64,
    draws: u64,
    seed: u64,
) -> (Vec<f64>, Vec<f64>) {
    let sim = Simulator::from_config(config);
    let grid = Grid::from_config(config);
    let (own, other) = (
        CurrentModel::from_config_with_mode(config, CurrentMode::Fast),
        CurrentModel::from_config_with_mode(analysed_with, CurrentMode::Fast),
    );
    (0..draws)
        .into_par_iter()
        .map(|d| {
            let (events, _) = sim.simulate(seed + d, atoms);
            let g = |cm: &CurrentModel| {
                let mut acc = Accumulator::new(cm.clone(), grid.clone());
                for e in &events {
                    acc.add(&e.event);
                }
                acc.estimate().expect("an estimate").g_mean_m_s2
            };
            (g(&own), g(&other))
        })
        .unzip()
}

pub(crate) fn mean_se(x: &[f64]) -> (f64, f64) {
    let n = x.len() as f64;
    let m = x.iter().sum::<f64>() / n;
    (
        m,
        (x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (n - 1.0) / n).sqrt(),
    )
}

#[test]
fn events_with_a_time_resolution_give_an_unbiased_estimate_when_it_is_modelled() {
    // paper-walls (τ = 200 µs) with σ_t = 2 τ: 100 draws of N = 1000. Modelled, the mean of ǧ
    // is within two standard errors of g0 (the standard error is about 0.05 % of g). The same
    // events analysed as if the detector were perfect are printed beside it: measured, the paired
    // difference of the two estimates is +0.0004 ± 0.0007 m/s², not resolved at this size (a
    // Gaussian time error of zero mean moves ǧ little; it widens the likelihood).
    let base = crate::preset("paper-walls.toml");
    let config = with_time_resolution("paper-walls.toml", 2.0 * base.source().tau_s());
    let (modelled, ignored) = draws(&config, &base, 1000, 100, 3_000_000);
    let (m, se) = mean_se(&modelled);
    let (mi, sei) = mean_se(&ignored);
    let diff: Vec<f64> = modelled.iter().zip(&ignored).map(|(a, b)| a - b).collect();
    let (md, sed) = mean_se(&diff);
    eprintln!("modelled: ǧ {m:.5} ± {se:.5}; ignored: {mi:.5} ± {sei:.5}; paired difference {md:+.5} ± {sed:.5}");
    assert!((m - 9.81).abs() < 2.0 * se, "modelled: mean ǧ {m} ± {se}");
}

#[test]
#[ignore = "about 10 minutes on 2 cores: cargo nextest run --run-ignored ignored-only -E 'test(/unbiased_at_scale/)'"]
fn time_resolution_estimates_are_unbiased_at_scale() {
    // 1000 draws of N = 1000 (standard error ~0.02 % of g) and 200 of N = 10 000.
    let base = crate::preset("paper-walls.toml");
    let config = with_time_resolution("paper-walls.toml", 2.0 * base.source().tau_s());
    for (atoms, n) in [(1000, 1000), (10_000, 200)] {
        let (modelled, _) = draws(&config, &config, atoms, n, 4_000_000);
        let (m, se) = mean_se(&modelled);
        eprintln!("N = {atoms}: ǧ {m:.5} ± {se:.5}");
        assert!((m - 9.81).abs() < 2.0 * se, "N = {atoms}: mean ǧ {m} ± {se}");
    }
}
