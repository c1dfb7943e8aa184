//! The detector's position resolution in the likelihood (`[detector] position_resolution_m`,
//! σ_x): the current at a reported point against a brute-force average of the perfect-position
//! current over the Gaussian error along the surface; `fast` against `exact`; unbiased
//! estimates on events simulated with it.

use gbar::config::{Config, CurrentMode, Origin};
use gbar::event::{Event, Surface};
use gbar::likelihood::{CurrentModel, PreparedEvent};
use gbar::physics::detector::{distance_to_edge_m, moved_along};
use gbar::simulate::Simulator;

use crate::preset_path;

/// The preset `name` with a `[detector]` section of `lines`.
pub(crate) fn with_detector_lines(name: &str, lines: &str) -> Config {
    let text = std::fs::read_to_string(preset_path(name)).unwrap();
    Config::from_toml_str(&format!("{text}\n[detector]\n{lines}\n"), Origin::Inline).unwrap_or_else(|e| panic!("{e}"))
}

fn with_position_resolution(name: &str, sigma_m: f64) -> Config {
    with_detector_lines(name, &format!("position_resolution_m = {sigma_m:e}"))
}

/// Composite Simpson nodes and weights over [a, b] with `n` (even) intervals.
fn simpson(a: f64, b: f64, n: usize) -> Vec<(f64, f64)> {
    let h = (b - a) / n as f64;
    (0..=n)
        .map(|k| (a + k as f64 * h, crate::support::simpson_weight(k, n) * h / 3.0))
        .collect()
}

/// ∫∫ φ_σ(u) φ_σ(v) J_0(R + (u, v), T; g) du dv, J_0 the exact current of a perfect position:
/// the definition of the current with a position resolution (far from the surface's edges).
/// Along the wall's arc J_0 is smooth (the shadow is axisymmetric): 24 Gauss–Hermite nodes;
/// across the shadow's steps composite Simpson over ±8σ, fine enough for steps τ wide.
fn brute_force(perfect: &CurrentModel, e: &Event, g: f64, sigma: f64) -> f64 {
    let geo = &perfect.model.geometry;
    let phi = |x: f64| (-0.5 * (x / sigma).powi(2)).exp() / ((2.0 * std::f64::consts::PI).sqrt() * sigma);
    let fine: Vec<(f64, f64)> = simpson(-8.0 * sigma, 8.0 * sigma, 1600)
        .into_iter()
        .map(|(x, w)| (x, w * phi(x)))
        .collect();
    let (z, w) = gbar::likelihood::time_kernel::gauss_hermite(24);
    let smooth: Vec<(f64, f64)> = z.iter().zip(&w).map(|(z, w)| (sigma * z, *w)).collect();
    let (us, vs) = match e.surface {
        Surface::Wall => (smooth, fine),
        // On the floor and the ceiling the steps are radial: fine in both coordinates.
        _ => {
            let coarse: Vec<(f64, f64)> = simpson(-8.0 * sigma, 8.0 * sigma, 400)
                .into_iter()
                .map(|(x, w)| (x, w * phi(x)))
                .collect();
            (coarse.clone(), coarse)
        }
    };
    let mut scratch = Vec::new();
    let mut sum = 0.0;
    for &(u, wu) in &us {
        for &(v, wv) in &vs {
            let mut moved = *e;
            moved.position_m = moved_along(geo, e.surface, &e.position_m, u, v);
            let p = perfect.prepare(&moved);
            sum += wu * wv * perfect.current(&p, g, &mut scratch);
        }
    }
    sum
}

/// The relative second derivative of j0 along the surface at the event, max over the two
/// coordinates and the detected time's neighbourhood: the size of what the first-order model
/// leaves out is σ² / 2 times it.
fn j0_curvature(cm: &CurrentModel, e: &Event, g: f64) -> f64 {
    let geo = &cm.model.geometry;
    let h = 1e-3;
    let j = |du: f64, dv: f64| {
        let mut m = *e;
        m.position_m = moved_along(geo, e.surface, &e.position_m, du, dv);
        let p = cm.prepare(&m);
        cm.j0(&p, e.t_s, g)
    };
    let j00 = j(0.0, 0.0);
    let d2u = (j(h, 0.0) - 2.0 * j00 + j(-h, 0.0)) / (h * h);
    let d2v = (j(0.0, h) - 2.0 * j00 + j(0.0, -h)) / (h * h);
    (d2u.abs() + d2v.abs()) / j00
}

/// σ |∂²q_b| / |∇q_b| for the ends q_b of the event's allowed set (its largest): how far the
/// shadow's boundaries bend over σ, the order (squared) the model's linear boundaries leave out.
fn boundary_bend(cm: &CurrentModel, e: &Event, sigma: f64) -> f64 {
    let geo = &cm.model.geometry;
    let ends = |du: f64, dv: f64| -> Vec<f64> {
        let p = moved_along(geo, e.surface, &e.position_m, du, dv);
        geo.allowed_q(e.surface, &p)
            .intervals
            .iter()
            .flat_map(|&(a, b)| [a, b])
            .filter(|q| q.is_finite())
            .collect()
    };
    let h = 1e-4;
    let (c, [up, um, vp, vm]) = (
        ends(0.0, 0.0),
        [ends(h, 0.0), ends(-h, 0.0), ends(0.0, h), ends(0.0, -h)],
    );
    if [&up, &um, &vp, &vm].iter().any(|x| x.len() != c.len()) {
        return 0.0;
    }
    (0..c.len())
        .map(|i| {
            let d1 = ((up[i] - um[i]) / (2.0 * h)).hypot((vp[i] - vm[i]) / (2.0 * h));
            let d2 = ((up[i] - 2.0 * c[i] + um[i]) / (h * h)).abs() + ((vp[i] - 2.0 * c[i] + vm[i]) / (h * h)).abs();
            if d1 > 0.0 { sigma * d2 / d1 } else { 0.0 }
        })
        .fold(0.0, f64::max)
}

fn near_a_smoothed_step(p: &PreparedEvent, g: f64, reach_s: f64) -> bool {
    p.smearing
        .as_ref()
        .is_some_and(|sm| sm.step_within(g, p.t_s - reach_s, p.t_s + reach_s))
}

#[test]
fn the_exact_current_with_a_position_resolution_is_the_average_of_the_current_without() {
    // σ_x from 0.3 to 3 mm, in the open cylinder (τ = 200 µs) and the closed chamber (500 µs,
    // floor and ceiling events too, their steps radial and curved). Events simulated with the
    // resolution, mostly near a smoothed step (the hard cases), at three g.
    for name in ["paper-walls.toml", "paper-chamber.toml"] {
        let perfect = CurrentModel::from_config_with_mode(&crate::preset(name), CurrentMode::Exact);
        for sigma in [0.3e-3, 1e-3, 3e-3] {
            let config = with_position_resolution(name, sigma);
            let cm = CurrentModel::from_config_with_mode(&config, CurrentMode::Exact);
            let (events, _) = Simulator::from_config(&config).simulate(11, 3000);
            let tau = config.source().tau_s();
            let (mut near, mut far, mut worst) = (0, 0, (0.0f64, String::new()));
            for s in &events {
                let e = s.event;
                if !e.surface.is_chamber()
                    || distance_to_edge_m(&cm.model.geometry, e.surface, &e.position_m) < 8.0 * sigma
                {
                    continue;
                }
                let p = cm.prepare(&e);
                let is_near = near_a_smoothed_step(&p, 9.81, 10.0 * tau);
                if (is_near && near >= 8) || (!is_near && far >= 3) {
                    continue;
                }
                if is_near {
                    near += 1
                } else {
                    far += 1
                }
                let gs = [9.3, 9.81, 10.4];
                let bend = boundary_bend(&perfect, &e, sigma);
                let values: Vec<(f64, f64)> = gs
                    .iter()
                    .map(|&g| (cm.current(&p, g, &mut Vec::new()), brute_force(&perfect, &e, g, sigma)))
                    .collect();
                // Where J is below 1e-9 of its largest value at these g, the event alone excludes
                // that g by ln 1e9 ≈ 21 units of log-likelihood; there only the absolute error
                // counts, to 1e-9 of that value (the brute force ends at 8 σ: 1e-15 of the mass).
                let scale = values.iter().fold(0.0f64, |m, v| m.max(v.1));
                for (&g, &(got, brute)) in gs.iter().zip(&values) {
                    let rel = got / brute - 1.0;
                    // What the model leaves out, twice: j0's curvature over σ, the bend of the
                    // boundaries over σ (squared); and the brute force's own quadrature error.
                    let allowed = 2.0 * (0.5 * sigma * sigma * j0_curvature(&perfect, &e, g) + bend * bend) + 2e-4;
                    let excess = (got - brute).abs() / (allowed * brute + 1e-9 * scale);
                    eprintln!(
                        "{name} σ {sigma} {:?} z {:.4} T {:.5} g {g}: {got:e} vs {brute:e} ({rel:+.2e}, allowed {allowed:.1e}) {excess:.2}",
                        e.surface, e.position_m.z, e.t_s
                    );
                    if excess > worst.0 {
                        worst = (
                            excess,
                            format!("{name} σ {sigma} {e:?} g {g}: {got:e} vs {brute:e} ({rel:+.2e})"),
                        );
                    }
                }
            }
            assert!(
                near >= 8 && far >= 3,
                "{name} σ {sigma}: {near} events near a step, {far} far"
            );
            assert!(worst.0 < 1.0, "{}", worst.1);
        }
    }
}

#[test]
fn events_with_a_position_resolution_give_an_unbiased_estimate_when_it_is_modelled() {
    // paper-walls with σ_x = 2 mm (a shadow step then spreads over ~2 ms, ten τ): 150 draws of
    // N = 1000 in `fast` mode. Modelled, the mean of ǧ is within two standard errors of g0
    // (about 0.06 % of g at this size). Analysed as if the position were exact, the same events
    // are printed beside it (their paired difference is the bias of ignoring the resolution).
    let base = crate::preset("paper-walls.toml");
    let config = with_position_resolution("paper-walls.toml", 2e-3);
    let (modelled, ignored) = crate::time_resolution::draws(&config, &base, 1000, 150, 5_000_000);
    let (m, se) = crate::time_resolution::mean_se(&modelled);
    let (mi, sei) = crate::time_resolution::mean_se(&ignored);
    let diff: Vec<f64> = modelled.iter().zip(&ignored).map(|(a, b)| a - b).collect();
    let (md, sed) = crate::time_resolution::mean_se(&diff);
    eprintln!("modelled: ǧ {m:.5} ± {se:.5}; ignored: {mi:.5} ± {sei:.5}; paired difference {md:+.5} ± {sed:.5}");
    assert!((m - 9.81).abs() < 2.0 * se, "modelled: mean ǧ {m} ± {se}");
}

#[test]
fn fast_and_exact_agree_per_draw_with_a_position_resolution() {
    // The seed-style `fast` mode (each step smoothed in time by its own spread) against `exact`
    // on the same events: σ_x = 1 and 3 mm, 3 draws of N = 300 each in paper-walls. The two
    // estimates of a draw differ by much less than the spread of ǧ over draws (~1.1 % of g at
    // N = 300): at most a tenth of it, as fast and exact do without a resolution.
    for sigma in [1e-3, 3e-3] {
        let config = with_position_resolution("paper-walls.toml", sigma);
        let sim = Simulator::from_config(&config);
        let grid = gbar::estimate::Grid::from_config(&config);
        let estimate = |mode: CurrentMode, events: &[gbar::event::SimEvent]| {
            let mut acc =
                gbar::estimate::Accumulator::new(CurrentModel::from_config_with_mode(&config, mode), grid.clone());
            for e in events {
                acc.add(&e.event);
            }
            acc.estimate().expect("an estimate")
        };
        for d in 0..3 {
            let (events, _) = sim.simulate(6_000_000 + d, 300);
            let (f, x) = (
                estimate(CurrentMode::Fast, &events),
                estimate(CurrentMode::Exact, &events),
            );
            let spread = 0.011 * 9.81;
            eprintln!(
                "σ {sigma} draw {d}: fast {:.5} exact {:.5} (σ_g {:.4} / {:.4})",
                f.g_mean_m_s2, x.g_mean_m_s2, f.g_std_m_s2, x.g_std_m_s2
            );
            assert!(
                (f.g_mean_m_s2 - x.g_mean_m_s2).abs() < 0.1 * spread,
                "σ {sigma} draw {d}: fast {f:?} exact {x:?}"
            );
            assert!(
                (f.g_std_m_s2 / x.g_std_m_s2 - 1.0).abs() < 0.1,
                "σ {sigma} draw {d}: widths {} {}",
                f.g_std_m_s2,
                x.g_std_m_s2
            );
        }
    }
}

#[test]
fn a_vanishing_position_resolution_gives_the_current_and_the_information_without_one() {
    let base = crate::preset("paper-chamber.toml");
    let config = with_position_resolution("paper-chamber.toml", 1e-7);
    // σ_x = 0.1 µm moves a step by ~0.1 µs ≪ τ = 500 µs: J by ~1e-4 at most, where the step is
    // steepest (the logistic's slope over τ times the shift).
    crate::time_resolution::assert_vanishing_resolution_limit(&base, &config, (45, 8), (1e-3, 1e-12), "σ_x → 0");
}

#[test]
#[ignore = "about 6 minutes on 2 cores: cargo nextest run --run-ignored ignored-only -E 'test(/position_resolution_estimates_are_unbiased_at_scale/)'"]
fn position_resolution_estimates_are_unbiased_at_scale() {
    // 1000 draws of N = 1000 (standard error ~0.02 % of g) at σ_x = 2 mm.
    let config = with_position_resolution("paper-walls.toml", 2e-3);
    let (modelled, _) = crate::time_resolution::draws(&config, &config, 1000, 1000, 7_000_000);
    let (m, se) = crate::time_resolution::mean_se(&modelled);
    eprintln!("ǧ {m:.5} ± {se:.5}");
    assert!((m - 9.81).abs() < 2.0 * se, "mean ǧ {m} ± {se}");
}
