//! The current J(R, T; g) and the running likelihood against the simulator and brute force.

use gbar::config::CurrentMode;
use gbar::estimate::{Accumulator, Grid, Outcome};
use gbar::event::{Event, Surface};
use gbar::likelihood::CurrentModel;
use gbar::physics::geometry::Vec3;
use gbar::physics::photodetachment::Photodetachment;
use gbar::simulate::{Model, Simulator, atom_rng};
use rand::RngExt;
use rayon::prelude::*;

use crate::preset;

/// The allowed set A_R (closed-form step times) must agree with the exact first-hit shadow for
/// random chamber points, times and g of either sign.
#[test]
fn allowed_q_agrees_with_the_first_hit_shadow() {
    let model = Model::from_config(&preset("paper-chamber.toml"));
    let geo = model.geometry;
    let mut checked = 0;
    for i in 0..4000u64 {
        let mut rng = atom_rng(17, i);
        let phi = 2.0 * std::f64::consts::PI * rng.random::<f64>();
        let (surface, r) = match i % 3 {
            0 => (
                Surface::Wall,
                Vec3::new(0.25 * phi.cos(), 0.25 * phi.sin(), -0.3 + 0.6 * rng.random::<f64>()),
            ),
            1 => {
                let rho = 0.25 * rng.random::<f64>().sqrt();
                (Surface::Floor, Vec3::new(rho * phi.cos(), rho * phi.sin(), -0.30))
            }
            _ => {
                let rho = 0.25 * rng.random::<f64>().sqrt();
                (Surface::Ceiling, Vec3::new(rho * phi.cos(), rho * phi.sin(), 0.30))
            }
        };
        let allowed = geo.allowed_q(surface, &r);
        for g in [9.81, -9.81, 2.0] {
            for _ in 0..20 {
                let t = 0.02 + 0.8 * rng.random::<f64>();
                let q = 0.5 * g * t * t;
                let exact = gbar::current::lambda(&model, surface, &r, t, g);
                let near_boundary = allowed
                    .intervals
                    .iter()
                    .any(|&(a, b)| (q - a).abs() < 1e-7 || (q - b).abs() < 1e-7);
                if !near_boundary {
                    assert_eq!(
                        allowed.contains(q),
                        exact,
                        "{surface:?} at {r:?}, t {t}, g {g}: A_R = {allowed:?}"
                    );
                    checked += 1;
                }
            }
        }
    }
    assert!(checked > 200_000);
}

/// Brute-force convolution: trapezoid over a fine grid of λ j0 δ_τ with the first-hit λ.
fn brute_force_current(model: &Model, ev: &Event, g: f64) -> f64 {
    let tau = model.photodetachment.tau_s;
    let pd = Photodetachment { tau_s: tau };
    let n = 400_000;
    let (a, b) = (ev.t_s - 40.0 * tau, ev.t_s + 40.0 * tau);
    let h = (b - a) / n as f64;
    let mut s = 0.0;
    for k in 0..=n {
        let t = a + k as f64 * h;
        let w = if k == 0 || k == n { 0.5 } else { 1.0 };
        s += w * gbar::current::j_direct(model, ev.surface, &ev.position_m, t, g) * pd.density(ev.t_s - t);
    }
    s * h
}

#[test]
fn exact_current_matches_brute_force_convolution_near_the_edges() {
    let config = preset("paper-chamber.toml"); // τ = 500 µs, floor and ceiling
    let sim = Simulator::from_config(&config);
    let current = CurrentModel::new(sim.model, CurrentMode::Exact, 0.0);
    let (events, _) = sim.simulate(31, 4000);
    let mut scratch = Vec::new();
    let mut tested = 0;
    // Events closest to a step (relative to τ) are the hard cases; take every chamber event
    // within 3τ of an edge, at g0 and at a shifted g.
    for e in events.iter().filter(|e| e.event.surface.is_chamber()) {
        let p = current.prepare(&e.event);
        let mut near = false;
        p.allowed.time_intervals(9.81, &mut scratch);
        for &(a, b) in &scratch {
            near |= (e.event.t_s - a).abs() < 3.0 * 500e-6 || (e.event.t_s - b).abs() < 3.0 * 500e-6;
        }
        if !near {
            continue;
        }
        for g in [9.81, 9.9] {
            let exact = current.current(&p, g, &mut scratch);
            let brute = brute_force_current(&sim.model, &e.event, g);
            // The trapezoid errs by at most h |jump| at each step of λ, with h = 80τ / 4e5 and a
            // jump of j0 δ_τ ≤ j0 / 4τ: a relative 5e-5 per step. Two steps at most in the window.
            let j0 = current.j0(&p, e.event.t_s, g);
            let tolerance = 2.0 * (80.0 * 500e-6 / 400_000.0) * j0 / (4.0 * 500e-6) + 1e-9 * brute;
            assert!(
                (exact - brute).abs() <= tolerance,
                "event {}: exact {exact} vs brute {brute} (tolerance {tolerance})",
                e.event.event_id
            );
        }
        tested += 1;
        if tested == 25 {
            break;
        }
    }
    assert!(tested >= 10, "only {tested} edge events");
}

#[test]
fn exact_minus_fast_is_the_second_order_term_away_from_the_edges() {
    // Away from the steps, J_exact = ∫ j0(T − t0) δ_τ(t0) dt0 = j0(T) + (π²τ²/6) j0''(T) + O(τ⁴),
    // and J_fast = j0(T): their difference must be the second-order term, with j0'' by central
    // differences (step 2 ms; its error and the O(τ⁴) terms stay below 20 % of the term).
    let config = preset("paper-walls.toml");
    let sim = Simulator::from_config(&config);
    let exact = CurrentModel::new(sim.model, CurrentMode::Exact, 0.0);
    let fast = CurrentModel::new(sim.model, CurrentMode::Fast, 0.0);
    let tau = config.source().tau_s();
    let (events, _) = sim.simulate(32, 3000);
    let mut scratch = Vec::new();
    let mut tested = 0;
    for e in events.iter().filter(|e| e.event.surface.is_chamber()) {
        let p = exact.prepare(&e.event);
        let t = e.event.t_s;
        p.allowed.time_intervals(9.81, &mut scratch);
        if scratch
            .iter()
            .any(|&(a, b)| (t - a).abs() < 40.0 * tau || (t - b).abs() < 40.0 * tau)
        {
            continue;
        }
        let (je, jf) = (
            exact.current(&p, 9.81, &mut scratch),
            fast.current(&p, 9.81, &mut scratch),
        );
        let h = 2e-3;
        let d2 = (exact.j0(&p, t + h, 9.81) - 2.0 * exact.j0(&p, t, 9.81) + exact.j0(&p, t - h, 9.81)) / (h * h);
        let predicted = std::f64::consts::PI.powi(2) * tau * tau / 6.0 * d2;
        assert!(
            ((je - jf) - predicted).abs() < 0.2 * predicted.abs() + 1e-6 * je,
            "event {}: exact − fast = {:e}, second-order term {predicted:e} (J = {je})",
            e.event.event_id,
            je - jf
        );
        tested += 1;
    }
    assert!(tested > 1000);
}

fn analyse(
    config: &gbar::config::Config,
    mode: CurrentMode,
    events: &[gbar::event::SimEvent],
    grid: &Grid,
) -> Accumulator {
    analyse_with(&CurrentModel::from_config_with_mode(config, mode), events, grid)
}

fn analyse_with(current: &CurrentModel, events: &[gbar::event::SimEvent], grid: &Grid) -> Accumulator {
    let mut acc = Accumulator::new(current.clone(), grid.clone());
    for e in events {
        acc.add(&e.event);
    }
    acc
}

#[test]
fn accumulator_is_order_independent_and_merges() {
    let config = preset("paper-walls.toml");
    let sim = Simulator::from_config(&config);
    let (events, _) = sim.simulate(9, 600);
    let grid = Grid::from_config(&config);
    let a = analyse(&config, CurrentMode::Fast, &events, &grid);
    let mut reversed = events.clone();
    reversed.reverse();
    let b = analyse(&config, CurrentMode::Fast, &reversed, &grid);
    let mut left = analyse(&config, CurrentMode::Fast, &events[..250], &grid);
    let right = analyse(&config, CurrentMode::Fast, &events[250..], &grid);
    left.merge(&right).unwrap();
    let (ea, eb, em) = (a.estimate().unwrap(), b.estimate().unwrap(), left.estimate().unwrap());
    for e in [eb, em] {
        assert!((e.g_mean_m_s2 - ea.g_mean_m_s2).abs() < 1e-12);
        assert!((e.g_std_m_s2 - ea.g_std_m_s2).abs() < 1e-12);
        assert_eq!(e.g_mle_m_s2, ea.g_mle_m_s2);
    }
    assert_eq!(a.counts(), left.counts());
    assert!(a.counts().disk > 0 && a.counts().used > 0);
}

#[test]
fn bad_events_are_rejected_with_their_reason() {
    let config = preset("paper-walls.toml");
    let mut acc = Accumulator::from_config(&config);
    let good = Event {
        event_id: 0,
        position_m: Vec3::new(0.25, 0.0, -0.05),
        t_s: 0.17,
        surface: Surface::Wall,
    };
    assert_eq!(acc.add(&good), Outcome::Used);
    let cases = [
        (Event { t_s: f64::NAN, ..good }, "non_finite"),
        (Event { t_s: -0.1, ..good }, "non_positive_time"),
        (
            Event {
                position_m: Vec3::new(0.2, 0.0, -0.05),
                ..good
            },
            "off_surface",
        ),
        (
            Event {
                surface: Surface::Floor,
                ..good
            },
            "off_surface",
        ), // walls-only: no floor
        // Inside the disks' shadow for every g on the grid (z far above the window).
        (
            Event {
                position_m: Vec3::new(0.25, 0.0, 0.2),
                t_s: 0.5,
                ..good
            },
            "impossible_for_every_g",
        ),
    ];
    for (e, reason) in cases {
        match acc.add(&e) {
            Outcome::Rejected(r) => assert_eq!(r.as_str(), reason),
            other => panic!("{e:?}: {other:?}"),
        }
    }
    assert_eq!(acc.counts().used, 1);
    assert_eq!(acc.counts().rejected(), 5);
    assert!(acc.estimate().is_some());
}

/// ǧ of `draws` draws of `atoms` atoms.
fn draws(config: &gbar::config::Config, mode: CurrentMode, atoms: u64, draws: u64, seed: u64) -> Vec<f64> {
    let sim = Simulator::from_config(config);
    let grid = Grid::from_config(config);
    let current = CurrentModel::from_config_with_mode(config, mode);
    (0..draws)
        .into_par_iter()
        .map(|d| {
            let mut events = Vec::new();
            let mut s = gbar::simulate::Summary::default();
            sim.simulate_range(seed + d, 0, atoms, &mut events, &mut s);
            analyse_with(&current, &events, &grid)
                .estimate()
                .expect("an estimate")
                .g_mean_m_s2
        })
        .collect()
}

fn mean_sd(x: &[f64]) -> (f64, f64) {
    let n = x.len() as f64;
    let m = x.iter().sum::<f64>() / n;
    (m, (x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (n - 1.0)).sqrt())
}

#[test]
fn the_mean_estimator_is_unbiased_for_the_three_presets() {
    // 200 draws of N = 1000 atoms (80 with quantum reflection, whose analysis costs three times
    // more: the standard error is then 0.07 % of g): the mean of ǧ is within three standard
    // errors of g0.
    for (name, n_draws) in [
        ("paper-walls.toml", 200),
        ("paper-chamber.toml", 200),
        ("paper-chamber-qr.toml", 80),
    ] {
        let config = preset(name);
        let g = draws(&config, CurrentMode::Fast, 1000, n_draws, 1_000_000);
        let (m, sd) = mean_sd(&g);
        let se = sd / (g.len() as f64).sqrt();
        eprintln!(
            "{name}: mean ǧ {m:.5} ± {se:.5}, relative spread {:.4} %",
            100.0 * sd / 9.81
        );
        assert!((m - 9.81).abs() < 3.0 * se, "{name}: mean ǧ {m} ± {se} (sd {sd})");
        // A loose check that the likelihood is not degenerate: the relative spread lies between
        // 0.2 % and 1 % (the seed reports 0.36 % without and 0.54 % with quantum reflection).
        assert!(
            sd / 9.81 > 0.002 && sd / 9.81 < 0.01,
            "{name}: relative spread {}",
            sd / 9.81
        );
    }
}

#[test]
fn fast_and_exact_estimates_agree_per_draw() {
    // Per draw of N = 1000 (paper-walls), |ǧ_fast − ǧ_exact| < 0.05 σ.
    let config = preset("paper-walls.toml");
    let sim = Simulator::from_config(&config);
    let grid = Grid::from_config(&config);
    for d in 0..6 {
        let (events, _) = sim.simulate(500 + d, 1000);
        let e = analyse(&config, CurrentMode::Exact, &events, &grid).estimate().unwrap();
        let f = analyse(&config, CurrentMode::Fast, &events, &grid).estimate().unwrap();
        assert!(
            (e.g_mean_m_s2 - f.g_mean_m_s2).abs() < 0.05 * e.g_std_m_s2,
            "draw {d}: exact {e:?} fast {f:?}"
        );
    }
}

#[test]
fn negative_gravity_is_recovered() {
    let config = preset("paper-walls.toml").with_g(-9.81).unwrap();
    let mut raw = config.raw().clone();
    raw.estimator.g_min_m_s2 = -10.81;
    raw.estimator.g_max_m_s2 = -8.81;
    let config = gbar::config::Config::from_raw(raw, gbar::config::Origin::Inline).unwrap();
    let sim = Simulator::from_config(&config);
    let (events, _) = sim.simulate(12, 3000);
    let acc = analyse(&config, CurrentMode::Fast, &events, &Grid::from_config(&config));
    let e = acc.estimate().unwrap();
    assert!((e.g_mean_m_s2 + 9.81).abs() < 4.0 * e.g_std_m_s2, "{e:?}");
    assert!(e.g_std_m_s2 < 0.1);
}

/// ∫ dt j0 over the allowed time intervals of a point, t < 1.2 s (beyond, p(v0) < e^-20).
fn time_integral(current: &CurrentModel, surface: Surface, r: Vec3, g: f64, n: usize) -> f64 {
    let ev = Event {
        event_id: 0,
        position_m: r,
        t_s: 1.0,
        surface,
    };
    let p = current.prepare(&ev);
    let mut intervals = Vec::new();
    p.allowed.time_intervals(g, &mut intervals);
    let mut s = 0.0;
    for &(a, b) in &intervals {
        let b = b.min(1.2);
        if a >= b {
            continue;
        }
        // Panels of at most 20 ms: j0 varies on ≥ 10 ms.
        let panels = ((b - a) / 0.02).ceil() as usize;
        for k in 0..panels {
            let (pa, pb) = (
                a + (b - a) * k as f64 / panels as f64,
                a + (b - a) * (k + 1) as f64 / panels as f64,
            );
            for (t, w) in crate::gl(n, pa, pb) {
                s += w * current.j0(&p, t, g);
            }
        }
    }
    s
}

/// ∫ J dS dT per chamber surface (wall, floor, ceiling) by quadrature; the t0 convolution keeps
/// the integral over T, so this is ∫ λ j0 dS dt. A_R does not depend on the azimuth, the current
/// does (through the polarisation): trapezoid in φ.
fn chamber_integrals(current: &CurrentModel, n: usize) -> [f64; 3] {
    let geo = current.model.geometry;
    let g = current.model.g_m_s2;
    let rc = geo.chamber_radius_m;
    let (zf, zc) = (geo.floor_z_m.unwrap(), geo.ceiling_z_m.unwrap());
    let n_phi = 24;
    let ring = |surface: Surface, rho: f64, z: f64| -> f64 {
        (0..n_phi)
            .map(|k| {
                let phi = 2.0 * std::f64::consts::PI * (k as f64 + 0.5) / n_phi as f64;
                time_integral(current, surface, Vec3::new(rho * phi.cos(), rho * phi.sin(), z), g, n)
            })
            .sum::<f64>()
            * 2.0
            * std::f64::consts::PI
            / n_phi as f64
    };
    let panels = 4 * n;
    let wall: f64 = (0..panels)
        .into_par_iter()
        .map(|k| {
            let (a, b) = (
                zf + (zc - zf) * k as f64 / panels as f64,
                zf + (zc - zf) * (k + 1) as f64 / panels as f64,
            );
            crate::gl(4, a, b)
                .into_iter()
                .map(|(z, w)| w * rc * ring(Surface::Wall, rc, z))
                .sum::<f64>()
        })
        .sum();
    let disk = |surface: Surface, z: f64| -> f64 {
        (0..panels)
            .into_par_iter()
            .map(|k| {
                let (a, b) = (rc * k as f64 / panels as f64, rc * (k + 1) as f64 / panels as f64);
                crate::gl(4, a, b)
                    .into_iter()
                    .map(|(rho, w)| w * rho * ring(surface, rho, z))
                    .sum::<f64>()
            })
            .sum()
    };
    [wall, disk(Surface::Floor, zf), disk(Surface::Ceiling, zc)]
}

#[test]
fn integral_of_the_current_over_the_chamber_equals_the_simulated_fractions() {
    // Closed chamber, no quantum reflection, for g and −g (then the ceiling takes the floor's
    // share). Tolerance: 4 binomial standard deviations plus the quadrature error (fine − coarse).
    for g in [9.81, -9.81] {
        let config = preset("paper-chamber.toml").with_g(g).unwrap();
        let sim = Simulator::from_config(&config);
        let current = CurrentModel::new(sim.model, CurrentMode::Exact, 0.0);
        let coarse = chamber_integrals(&current, 6);
        let fine = chamber_integrals(&current, 10);
        let atoms = 2_000_000u64;
        let (_, summary) = sim.simulate(4242, atoms);
        for (k, surface) in [Surface::Wall, Surface::Floor, Surface::Ceiling]
            .into_iter()
            .enumerate()
        {
            let quadrature_error = (fine[k] - coarse[k]).abs();
            let p = summary.fraction(surface);
            let sigma = (p * (1.0 - p) / atoms as f64).sqrt();
            eprintln!(
                "g {g}: {surface:?}: ∫ J = {:.6} (± {quadrature_error:.1e}), simulated {p:.6} ± {sigma:.6}",
                fine[k]
            );
            assert!(
                quadrature_error < 3e-4,
                "{surface:?}: quadrature not converged: {coarse:?} vs {fine:?}"
            );
            assert!(
                (fine[k] - p).abs() <= 4.0 * sigma + quadrature_error,
                "g {g}: {surface:?}: ∫ J = {}, simulated {p} ± {sigma}",
                fine[k]
            );
        }
        assert!(summary.fraction(if g > 0.0 { Surface::Floor } else { Surface::Ceiling }) > 0.01);
    }
}

#[test]
fn the_convolved_derivative_matches_the_finite_difference_of_the_current() {
    // ∂J/∂g from current_and_derivative (boundary terms with ∂t_s/∂g = −t_s/2g plus ∂j0/∂g under
    // the integral) against a central difference of J, h = 3e-4 m/s², in both modes, for events
    // near and far from the steps. The difference quotient carries the quadrature noise of J
    // (≤ 3e-8 relative, where a step enters the 25τ window and the rule changes) over 2h:
    // 5e-5 J; its truncation h² J‴/6 stays below 1e-5 J (J varies on δg ≈ 2gτ/t ≈ 0.07 m/s²).
    let config = preset("paper-chamber.toml");
    let sim = Simulator::from_config(&config);
    let (events, _) = sim.simulate(55, 3000);
    let mut scratch = Vec::new();
    for mode in [CurrentMode::Exact, CurrentMode::Fast] {
        let cm = CurrentModel::new(sim.model, mode, 0.0);
        let mut tested = 0;
        let mut large = 0;
        for e in events.iter().filter(|e| e.event.surface.is_chamber()) {
            let p = cm.prepare(&e.event);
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
                    e.event.event_id
                );
                tested += 1;
                large += usize::from((dj / j).abs() > 10.0);
            }
        }
        assert!(
            tested > 2000 && large > 5,
            "{mode}: {tested} tested, {large} near an edge"
        );
    }
}

/// With quantum reflection and the multiple-reflection map the current is
/// (J_model + w₂(g) J_map)/w_c(g); its derivative (for the Fisher information) against a central
/// difference, as above (fast mode). The reflected terms' own derivative is a difference with a
/// far smaller step, which a 3e-4 step does not reproduce next to their steps: events where the
/// model without the map already disagrees so are skipped (and counted), the map's terms are
/// checked on the rest.
#[test]
fn with_the_map_the_derivative_matches_the_finite_difference_of_the_current() {
    let config = preset("paper-chamber-qr.toml");
    let mut raw = config.raw().clone();
    raw.estimator.multiple_reflection_map = true;
    let config = gbar::config::Config::from_raw(raw, gbar::config::Origin::Inline).unwrap();
    let cm = CurrentModel::from_config_with_mode(&config, CurrentMode::Fast);
    let mut plain = cm.clone();
    plain.multiple_reflection_map = None;
    let map = cm.multiple_reflection_map.clone().expect("the map is on");
    assert!(map.dln_chamber_probability_dg() != 0.0 && map.dln_probability_dg() != 0.0);
    let (events, _) = Simulator::from_config(&config).simulate(56, 1500);
    let mut scratch = Vec::new();
    let (mut tested, mut skipped) = (0, 0);
    let h = 3e-4;
    for e in events.iter().filter(|e| e.event.surface.is_chamber()) {
        let p = cm.prepare(&e.event);
        for g in [9.81, 10.3] {
            let (j0, dj0) = plain.current_and_derivative(&p, g, &mut scratch);
            let fd0 = (plain.current(&p, g + h, &mut scratch) - plain.current(&p, g - h, &mut scratch)) / (2.0 * h);
            if (dj0 - fd0).abs() >= 1e-4 * (dj0.abs() + j0) {
                skipped += 1;
                continue;
            }
            let (j, dj) = cm.current_and_derivative(&p, g, &mut scratch);
            let fd = (cm.current(&p, g + h, &mut scratch) - cm.current(&p, g - h, &mut scratch)) / (2.0 * h);
            assert!(
                (dj - fd).abs() < 1e-4 * (dj.abs() + j),
                "event {} g {g}: dJ/dg {dj} vs finite difference {fd} (J = {j})",
                e.event.event_id
            );
            tested += 1;
        }
    }
    assert!(
        tested > 1000 && skipped * 20 < tested,
        "{tested} tested, {skipped} skipped"
    );
}

/// ∫ dS dt of the single-reflection current per chamber surface: panels of 4 ms in t (3 nodes;
/// the reflected terms' own steps are not located, so the quadrature error is estimated by the
/// caller from two resolutions), 8 azimuths.
fn reflected_integrals(current: &CurrentModel, panels_per_second: usize, n_r: usize, shadow_only: bool) -> [f64; 3] {
    let m = &current.model;
    let geo = m.geometry;
    let g = m.g_m_s2;
    let rc = geo.chamber_radius_m;
    let (zf, zc) = (geo.floor_z_m.unwrap(), geo.ceiling_z_m.unwrap());
    let n_phi = 8;
    let t_nodes = {
        let panels = (1.2 * panels_per_second as f64) as usize;
        let mut v = Vec::new();
        for k in 0..panels {
            let (a, b) = (1.2 * k as f64 / panels as f64, 1.2 * (k + 1) as f64 / panels as f64);
            v.extend(crate::gl(3, a, b));
        }
        v
    };
    let ring = |surface: Surface, rho: f64, z: f64| -> f64 {
        let mut s = 0.0;
        for k in 0..n_phi {
            let phi = 2.0 * std::f64::consts::PI * (k as f64 + 0.5) / n_phi as f64;
            let r = Vec3::new(rho * phi.cos(), rho * phi.sin(), z);
            let normal = geo.chamber_normal(surface, &r);
            let allowed = geo.allowed_q(surface, &r);
            for &(t, w) in &t_nodes {
                if shadow_only && allowed.contains(0.5 * g * t * t) {
                    continue;
                }
                s += w * gbar::reflected::j_reflected(m, surface, &r, &normal, t, g);
            }
        }
        s * 2.0 * std::f64::consts::PI / n_phi as f64
    };
    let wall: f64 = crate::gl(n_r, zf, zc)
        .into_par_iter()
        .map(|(z, w)| w * rc * ring(Surface::Wall, rc, z))
        .sum();
    let disk = |surface: Surface, z: f64| -> f64 {
        crate::gl(n_r, 0.0, rc)
            .into_par_iter()
            .map(|(rho, w)| w * rho * ring(surface, rho, z))
            .sum()
    };
    [wall, disk(Surface::Floor, zf), disk(Surface::Ceiling, zc)]
}

#[test]
fn with_quantum_reflection_the_current_integrates_to_the_simulated_fractions() {
    // The model holds the direct path and one reflection (closed chamber: see
    // gbar::reflected::is_modelled), each weighted by the probability of annihilating at R: its
    // integral must equal the simulated fraction of atoms annihilating on each chamber surface
    // along such a path. Tolerance: 4 binomial σ plus the quadrature error (difference of two
    // resolutions, times 2).
    let config = preset("paper-chamber-qr.toml");
    let sim = Simulator::from_config(&config);
    let current = CurrentModel::new(sim.model, CurrentMode::Exact, 0.0);
    let direct = chamber_integrals(&current, 8);
    let coarse = reflected_integrals(&current, 150, 24, false);
    let fine = reflected_integrals(&current, 250, 40, false);
    let atoms = 1_000_000u64;
    let (events, _) = sim.simulate(777, atoms);
    for (k, surface) in [Surface::Wall, Surface::Floor, Surface::Ceiling]
        .into_iter()
        .enumerate()
    {
        let on = || events.iter().filter(|e| e.event.surface == surface);
        let p0 = on().filter(|e| e.reflections == 0).count() as f64 / atoms as f64;
        let p1 = on().filter(|e| gbar::reflected::is_modelled(&sim.model, e)).count() as f64 / atoms as f64;
        let model = direct[k] + fine[k];
        let q_err = 2.0 * (fine[k] - coarse[k]).abs();
        let sigma = (p1 * (1.0 - p1) / atoms as f64).sqrt();
        eprintln!(
            "{surface:?}: direct {:.6} (sim {p0:.6}), + reflected {:.6} (± {q_err:.1e}) = {model:.6}, simulated modelled paths {p1:.6} ± {sigma:.6}",
            direct[k], fine[k]
        );
        assert!(
            (direct[k] - p0).abs() < 4.0 * (p0 * (1.0 - p0) / atoms as f64).sqrt() + 1e-5,
            "{surface:?}: direct {} vs {p0}",
            direct[k]
        );
        assert!(
            (model - p1).abs() < 4.0 * sigma + q_err + 1e-5,
            "{surface:?}: model {model} vs simulated {p1}"
        );
    }
}

#[test]
fn in_the_open_cylinder_the_multiply_reflected_current_integrates_to_the_simulated_fraction() {
    // paper-walls.toml with quantum reflection: slow atoms bounce across the open cylinder many
    // times, most also once on a disk, and fall for seconds. The reflected current (any number
    // of wall bounces, at most one plane bounce) over the band of wall z ∈ [−1.5, 0.3] m and
    // times of flight below 1.7 s (an atom launched up at 5 m/s is past z = −1.5 m by 1.3 s) must
    // equal the simulated fraction of reflected atoms annihilating there along such paths.
    // Without the multiply-reflected paths the model lacks their fraction, which is checked to
    // be at least twice the tolerance (4 binomial σ plus twice the difference of two
    // resolutions).
    let mut raw = preset("paper-walls.toml").raw().clone();
    raw.physics.quantum_reflection = true;
    let config = gbar::config::Config::from_raw(raw, gbar::config::Origin::Inline).unwrap();
    let sim = Simulator::from_config(&config);
    let m = sim.model;
    let (z_lo, z_hi, t_max) = (-1.5, 0.3, 1.7);
    let rc = m.geometry.chamber_radius_m;
    let integral = |panels: usize, n_z: usize| -> f64 {
        let t_nodes: Vec<(f64, f64)> = (0..panels)
            .flat_map(|k| {
                crate::gl(
                    3,
                    t_max * k as f64 / panels as f64,
                    t_max * (k + 1) as f64 / panels as f64,
                )
            })
            .collect();
        let n_phi = 8;
        crate::gl(n_z, z_lo, z_hi)
            .into_par_iter()
            .map(|(z, wz)| {
                let mut s = 0.0;
                for k in 0..n_phi {
                    let phi = 2.0 * std::f64::consts::PI * (k as f64 + 0.5) / n_phi as f64;
                    let r = Vec3::new(rc * phi.cos(), rc * phi.sin(), z);
                    let normal = m.geometry.chamber_normal(Surface::Wall, &r);
                    for &(t, wt) in &t_nodes {
                        s += wt * gbar::reflected::j_reflected(&m, Surface::Wall, &r, &normal, t, m.g_m_s2);
                    }
                }
                wz * rc * s * 2.0 * std::f64::consts::PI / n_phi as f64
            })
            .sum()
    };
    let (coarse, fine) = (integral(300, 48), integral(500, 80));
    let atoms = 1_000_000u64;
    let (events, _) = sim.simulate(779, atoms);
    let band = || {
        events.iter().filter(|e| {
            e.event.surface == Surface::Wall
                && e.reflections >= 1
                && (z_lo..z_hi).contains(&e.event.position_m.z)
                && e.tof_s < t_max
        })
    };
    let fraction = |n: usize| n as f64 / atoms as f64;
    let p = fraction(band().filter(|e| gbar::reflected::is_modelled(&m, e)).count());
    let p_multi = fraction(
        band()
            .filter(|e| gbar::reflected::is_modelled(&m, e) && e.reflections >= 2)
            .count(),
    );
    let sigma = (p * (1.0 - p) / atoms as f64).sqrt();
    let tolerance = 4.0 * sigma + 2.0 * (fine - coarse).abs() + 1e-5;
    eprintln!(
        "wall band: reflected current {fine:.6} (coarse {coarse:.6}), simulated {p:.6} ± {sigma:.6}, of which ≥ 2 reflections {p_multi:.6}; tolerance {tolerance:.6}"
    );
    // Without them the model would miss p_multi: at twice the tolerance, that fails clearly.
    assert!(
        p_multi > 2.0 * tolerance,
        "the test cannot see the multiply-reflected paths: {p_multi} vs {tolerance}"
    );
    assert!((fine - p).abs() < tolerance, "model {fine} vs simulated {p}");
}

#[test]
fn reflected_events_inside_the_direct_shadow_follow_the_reflected_current() {
    // The direct shadow of the disks (λ = 0 at the event's R and time of flight) is reached only
    // by reflected paths: the fraction of atoms annihilating there along a modelled reflected
    // path must equal ∫ j_QR over the shadow. Tolerance as above.
    let config = preset("paper-chamber-qr.toml");
    let sim = Simulator::from_config(&config);
    let current = CurrentModel::new(sim.model, CurrentMode::Exact, 0.0);
    let coarse = reflected_integrals(&current, 150, 24, true);
    let fine = reflected_integrals(&current, 250, 40, true);
    let atoms = 1_000_000u64;
    let (events, _) = sim.simulate(778, atoms);
    let geo = sim.model.geometry;
    for (k, surface) in [Surface::Wall, Surface::Floor].into_iter().enumerate() {
        let in_shadow = events
            .iter()
            .filter(|e| e.event.surface == surface && e.reflections >= 1 && gbar::reflected::is_modelled(&sim.model, e))
            .filter(|e| {
                !geo.allowed_q(surface, &e.event.position_m)
                    .contains(0.5 * 9.81 * e.tof_s * e.tof_s)
            })
            .count() as f64;
        let p = in_shadow / atoms as f64;
        let sigma = (p * (1.0 - p) / atoms as f64).sqrt();
        let q_err = 2.0 * (fine[k] - coarse[k]).abs();
        eprintln!(
            "{surface:?}: reflected into the direct shadow: model {:.6} (± {q_err:.1e}), simulated {p:.6} ± {sigma:.6}",
            fine[k]
        );
        assert!(p > 1e-3, "{surface:?}: too few shadow events to test ({p})");
        assert!(
            (fine[k] - p).abs() < 4.0 * sigma + q_err + 1e-5,
            "{surface:?}: model {} vs simulated {p}",
            fine[k]
        );
    }
}

#[test]
fn the_adaptive_grid_gives_the_estimate_of_a_fixed_fine_grid() {
    // 3000 atoms (walls): σ ≈ 0.018 m/s². The adaptive grid starts on the configured 601 points
    // over 2 m/s² (step 3.3e-3) and narrows; a fixed grid of 4001 points over [9.6, 10.0] (step
    // 1e-4) is the reference. The adaptive grid ends about 1.5 times the region within e^-40 of
    // the maximum (±9 σ), a step of about 0.045 σ: the trapezoid errors of the mean and the
    // standard deviation are below 1e-3 σ; the interval ends, interpolated between grid points
    // from the cumulative sum, move by a few 1e-3 σ at that step (3e-3 σ allowed).
    let config = preset("paper-walls.toml");
    let sim = Simulator::from_config(&config);
    let (events, _) = sim.simulate(321, 3000);
    let current = CurrentModel::from_config_with_mode(&config, CurrentMode::Fast);
    let mut adaptive = Accumulator::new_adaptive(current.clone(), Grid::from_config(&config), (8.81, 10.81));
    let mut fixed = Accumulator::new(current, Grid::uniform(9.6, 10.0, 4001));
    for e in &events {
        assert_eq!(adaptive.add(&e.event), fixed.add(&e.event));
    }
    let (a, f) = (adaptive.estimate().unwrap(), fixed.estimate().unwrap());
    assert!(
        adaptive.grid().step() < 0.5 * Grid::from_config(&config).step(),
        "the grid did not narrow: {:?}",
        adaptive.grid().step()
    );
    for (x, y, what, tolerance_sigma) in [
        (a.g_mean_m_s2, f.g_mean_m_s2, "mean", 1e-3),
        (a.g_std_m_s2, f.g_std_m_s2, "std", 1e-3),
        (a.ci68_m_s2.0, f.ci68_m_s2.0, "ci68 low", 3e-3),
        (a.ci95_m_s2.1, f.ci95_m_s2.1, "ci95 high", 3e-3),
    ] {
        assert!(
            (x - y).abs() < tolerance_sigma * f.g_std_m_s2 + 1e-9,
            "{what}: adaptive {x} vs fixed {y}"
        );
    }
    assert_eq!(adaptive.counts(), fixed.counts());
}

#[test]
fn grid_evaluation_equals_pointwise_current_and_batches_equal_single_adds() {
    // log_current_on_grid interpolates the step-free part in g (checked to 1e-10 at build):
    // every grid value must equal ln J from `current` to 1e-9, in both modes and every preset.
    for name in ["paper-walls.toml", "paper-chamber.toml", "paper-chamber-qr.toml"] {
        let config = preset(name);
        let sim = Simulator::from_config(&config);
        let (events, _) = sim.simulate(61, 300);
        let grid = Grid::from_config(&config);
        for mode in [CurrentMode::Exact, CurrentMode::Fast] {
            let cm = CurrentModel::from_config_with_mode(&config, mode);
            let mut scratch = Vec::new();
            let mut out = vec![0.0; grid.len()];
            for e in events.iter().filter(|e| e.event.surface.is_chamber()).take(40) {
                let p = cm.prepare(&e.event);
                cm.log_current_on_grid(&p, &grid.g_m_s2, &mut out, &mut scratch);
                for (k, &g) in grid.g_m_s2.iter().enumerate() {
                    let j = cm.current(&p, g, &mut scratch);
                    let want = if j > 0.0 { j.ln() } else { f64::NEG_INFINITY };
                    let ok = if want == f64::NEG_INFINITY {
                        out[k] == want
                    } else {
                        (out[k] - want).abs() < 1e-9
                    };
                    assert!(
                        ok,
                        "{name} {mode}: event {} g {g}: grid {} vs pointwise {want}",
                        e.event.event_id, out[k]
                    );
                }
            }
            // A batch gives bit for bit the accumulator of single adds.
            let all: Vec<Event> = events.iter().map(|e| e.event).collect();
            let mut single = Accumulator::new(cm.clone(), grid.clone());
            let outcomes: Vec<_> = all.iter().map(|e| single.add(e)).collect();
            let mut batch = Accumulator::new(cm.clone(), grid.clone());
            assert_eq!(batch.add_batch(&all), outcomes);
            assert_eq!(batch.log_likelihood(), single.log_likelihood());
            assert_eq!(batch.counts(), single.counts());
        }
    }
}

#[test]
fn exact_reflected_current_matches_brute_force_convolution() {
    // Reflected events: J_QR in `exact` mode, with its own steps located and the pieces convolved
    // separately, against a trapezoid of j_QR δ_τ on 1e5 points over ±25τ (its error at a step
    // is below h j_QR/4τ per step, h = 50τ/1e5, i.e. 1.25e-4 of j_QR; the tails beyond 25τ
    // weigh 1.4e-11).
    let config = preset("paper-chamber-qr.toml");
    let sim = Simulator::from_config(&config);
    let tau = config.source().tau_s();
    let cm = CurrentModel::new(sim.model, CurrentMode::Exact, 0.0);
    let (events, _) = sim.simulate(901, 3000);
    let pd = Photodetachment { tau_s: tau };
    let mut tested = 0;
    for e in events
        .iter()
        .filter(|e| e.event.surface.is_chamber() && e.reflections == 1)
        .take(12)
    {
        let p = cm.prepare(&e.event);
        for g in [9.81, 9.6] {
            let exact = cm.reflected_current(&p, g);
            let n = 100_000;
            let (a, b) = (e.event.t_s - 25.0 * tau, e.event.t_s + 25.0 * tau);
            let h = (b - a) / n as f64;
            let (mut brute, mut jmax) = (0.0, 0.0f64);
            for k in 0..=n {
                let t = a + k as f64 * h;
                let w = if k == 0 || k == n { 0.5 } else { 1.0 };
                let j = cm.j_reflected(&p, t, g);
                jmax = jmax.max(j);
                brute += w * j * pd.density(e.event.t_s - t);
            }
            brute *= h;
            let tolerance = 4.0 * h * jmax / (4.0 * tau) + 1e-6 * brute + 1e-12;
            assert!(
                (exact - brute).abs() < tolerance,
                "event {} g {g}: exact J_QR {exact} vs brute {brute} (tolerance {tolerance})",
                e.event.event_id
            );
            tested += 1;
        }
    }
    assert!(tested >= 20);
}

#[test]
fn disk_probability_matches_the_simulated_disk_fraction_at_several_g() {
    // P_disk(g) from the closed-form pass intervals of 2e6 common samples against independent
    // simulations (4e5 atoms each): 4 combined binomial σ.
    let config = preset("paper-walls.toml");
    let model = Model::from_config(&config);
    let grid = [-9.81, 5.0, 9.81, 15.0];
    let log_p = gbar::disk_count::log_disk_probability(&model, &grid);
    for (k, &g) in grid.iter().enumerate() {
        let mut m = model;
        m.g_m_s2 = g;
        let (_, s) = Simulator::new(m).simulate(3131, 400_000);
        let sim = (s.count(Surface::DiskUpper) + s.count(Surface::DiskLower)) as f64 / s.atoms as f64;
        let p = log_p[k].exp();
        let sigma = (sim * (1.0 - sim) / 4e5 + p * (1.0 - p) / 2e6).sqrt();
        assert!(
            (p - sim).abs() < 4.0 * sigma,
            "g {g}: P_disk {p} vs simulated {sim} ± {sigma}"
        );
    }
}

#[test]
fn the_disk_count_term_adds_n_disk_ln_p_disk() {
    let config = preset("paper-walls.toml");
    // On the fixed grid, so that both log-likelihoods are on the same points.
    let mut raw = config.raw().clone();
    raw.estimator.adaptive = false;
    let config = gbar::config::Config::from_raw(raw.clone(), gbar::config::Origin::Inline).unwrap();
    raw.estimator.disk_count_term = true;
    let with = gbar::config::Config::from_raw(raw.clone(), gbar::config::Origin::Inline).unwrap();
    let sim = Simulator::from_config(&config);
    let (events, _) = sim.simulate(8, 500);
    let all: Vec<Event> = events.iter().map(|e| e.event).collect();
    let mut plain = Accumulator::from_config_with_mode(&config, CurrentMode::Fast);
    let mut term = Accumulator::from_config_with_mode(&with, CurrentMode::Fast);
    plain.add_batch(&all);
    term.add_batch(&all);
    let grid = Grid::from_config(&config);
    let log_p = gbar::disk_count::log_disk_probability(&sim.model, &grid.g_m_s2);
    let n_disk = plain.counts().disk as f64;
    assert!(n_disk > 100.0);
    for ((&t, &p), &lp) in term.log_likelihood().iter().zip(plain.log_likelihood()).zip(&log_p) {
        let want = p + n_disk * lp;
        assert!((t - want).abs() < 1e-9 * want.abs().max(1.0));
    }
    // Refused with quantum reflection.
    raw.physics.quantum_reflection = true;
    let e = gbar::config::Config::from_raw(raw, gbar::config::Origin::Inline).unwrap_err();
    assert!(e.to_string().contains("estimator.disk_count_term"));
}

/// The map's size follows g as P₂(g), the probability of a chamber event along a path the
/// model does not hold (two or more plane bounces): its slope κ = d ln P₂/dg against independent simulations (another seed, g0 ± 1
/// m/s², 10⁶ atoms each; σ of ln(P₂⁺/P₂⁻) from the two counts, as if unpaired: conservative).
#[test]
fn the_multiple_reflection_map_scales_with_g_as_the_multiply_reflected_fraction() {
    use gbar::likelihood::MultipleReflectionMap;
    let model = gbar::simulate::Model::from_config(&crate::preset("paper-chamber-qr.toml"));
    let map = MultipleReflectionMap::simulate(&model, 0.0);
    const ATOMS: u64 = 1_000_000;
    const STEP: f64 = 1.0;
    // (multiply-reflected chamber events, chamber events) at g
    let count = |g: f64| {
        let m = gbar::simulate::Model { g_m_s2: g, ..model };
        let (events, _) = gbar::simulate::Simulator::new(m).simulate(99, ATOMS);
        let chamber = events.iter().filter(|e| e.event.surface.is_chamber());
        (
            chamber
                .clone()
                .filter(|e| !gbar::reflected::is_modelled(&model, e))
                .count() as f64,
            chamber.count() as f64,
        )
    };
    let ((lo, lo_c), (hi, hi_c)) = (count(model.g_m_s2 - STEP), count(model.g_m_s2 + STEP));
    let kappa = (hi / lo).ln() / (2.0 * STEP);
    let se = (1.0 / hi + 1.0 / lo).sqrt() / (2.0 * STEP);
    let k = map.dln_probability_dg();
    eprintln!("kappa: map {k:.5}, independent {kappa:.5} ± {se:.5} per m/s²");
    // The slope is resolved (not a test of zero against zero) ...
    assert!(kappa.abs() > 4.0 * se, "independent slope {kappa} ± {se} not resolved");
    // ... and the map's equals it.
    assert!((k - kappa).abs() < 4.0 * se, "map {k} vs independent {kappa} ± {se}");
    // The weight is linear around g0 with that slope, and its derivative is κ.
    let g0 = model.g_m_s2;
    assert!((map.weight(g0) - 1.0).abs() < 1e-15);
    assert!((map.weight(g0 + 0.3) - (1.0 + 0.3 * k)).abs() < 1e-12);
    assert_eq!(map.weight_derivative(g0), k);
    // The chamber probability's slope κ_c (the likelihood's normalisation with the map): the
    // same check; it is small here, so only the agreement is asserted.
    let kappa_c = (hi_c / lo_c).ln() / (2.0 * STEP);
    let se_c = (1.0 / hi_c + 1.0 / lo_c).sqrt() / (2.0 * STEP);
    let kc = map.dln_chamber_probability_dg();
    eprintln!("kappa_c: map {kc:.5}, independent {kappa_c:.5} ± {se_c:.5} per m/s²");
    assert!(
        (kc - kappa_c).abs() < 4.0 * se_c,
        "map {kc} vs independent {kappa_c} ± {se_c}"
    );
    assert!((map.chamber_weight(g0 + 0.3) - (1.0 + 0.3 * kc)).abs() < 1e-12);
}

#[test]
fn the_multiple_reflection_map_holds_the_simulated_fraction_of_multiply_reflected_events() {
    use gbar::likelihood::{MAP_ATOMS, MultipleReflectionMap};
    let model = gbar::simulate::Model::from_config(&crate::preset("paper-chamber-qr.toml"));
    let map = MultipleReflectionMap::simulate(&model, 0.0);
    // An independent simulation (another seed): the fraction of chamber events along unmodelled
    // paths (two or more plane bounces) per surface against the map's integral, within 4 σ of both samples.
    const ATOMS: u64 = 1_000_000;
    let (events, _) = gbar::simulate::Simulator::new(model).simulate(99, ATOMS);
    let rc = model.geometry.chamber_radius_m;
    for surface in [Surface::Wall, Surface::Floor, Surface::Ceiling] {
        let n = events
            .iter()
            .filter(|e| e.event.surface == surface && !gbar::reflected::is_modelled(&model, e))
            .count() as f64;
        let p_sim = n / ATOMS as f64;
        let p_map = map.probability(surface, rc);
        let se = (p_sim / ATOMS as f64 + p_map / MAP_ATOMS as f64).sqrt();
        // Almost nothing reaches the ceiling after two reflections: only the wall and the floor
        // have enough events to check.
        if surface == Surface::Ceiling {
            assert!(n < 100.0, "{n} events on the ceiling: check them too");
            continue;
        }
        assert!(
            n > 100.0,
            "{surface:?}: too few multiply-reflected events ({n}) to check"
        );
        assert!(
            (p_map - p_sim).abs() < 4.0 * se,
            "{surface:?}: map {p_map:.6} vs simulated {p_sim:.6} ± {se:.6}"
        );
    }
    // Where such events fall, the map's density is above the uniform floor on average: it puts
    // the density where they are.
    let floor = gbar::likelihood::multiple_reflection_density(&model);
    let multi: Vec<_> = events
        .iter()
        .filter(|e| e.event.surface.is_chamber() && !gbar::reflected::is_modelled(&model, e))
        .collect();
    let empty = multi.iter().filter(|e| map.density(&e.event) == 0.0).count();
    eprintln!(
        "{empty} of {} independent multiply-reflected events in empty map bins",
        multi.len()
    );
    assert!(
        empty * 20 < multi.len(),
        "{empty} of {} events fall in empty map bins",
        multi.len()
    );
    let filled = MultipleReflectionMap::simulate(&model, gbar::likelihood::MAP_EMPTY_BIN_FRACTION * floor);
    let mean_log_ratio = multi
        .iter()
        .map(|e| (filled.density(&e.event) / floor).ln())
        .sum::<f64>()
        / multi.len() as f64;
    // (That mean is the Kullback–Leibler divergence of their distribution from uniform: > 0.)
    assert!(
        mean_log_ratio > 0.0,
        "mean ln(map / floor) at the events: {mean_log_ratio}"
    );
}

/// log L on the grid of `config` after folding `events` alone (one by one and in a batch).
fn log_l_of(config: &gbar::config::Config, events: &[Event]) -> (Vec<Outcome>, Vec<f64>) {
    let mut acc = Accumulator::from_config(config);
    let outcomes = acc.add_batch(events);
    (outcomes, acc.log_likelihood().to_vec())
}

#[test]
fn a_point_one_ulp_off_its_surface_is_analysed_as_the_point_on_it() {
    // Issue 13 item 4: a floor event at z = −0.30000000000000004 (one ulp below the floor at
    // −0.30) passed validation and was then refused as "no g of the grid can produce this
    // event", while the same event at −0.29999999999999982 was used.
    let config = preset("paper-chamber.toml");
    let (sim, _) = Simulator::from_config(&config).simulate(3, 20_000);
    let floor = sim
        .iter()
        .map(|s| s.event)
        .find(|e| e.surface == Surface::Floor)
        .expect("floor events in 20 000 atoms");
    let mut off = floor;
    off.position_m.z = -0.30000000000000004;
    let mut on = floor;
    on.position_m.z = -0.3;
    let (o_off, l_off) = log_l_of(&config, &[off]);
    let (o_on, l_on) = log_l_of(&config, &[on]);
    assert_eq!(o_on, vec![Outcome::Used]);
    assert_eq!(o_off, vec![Outcome::Used], "one ulp below the floor");
    assert_eq!(l_off, l_on);
}

#[test]
fn points_moved_off_their_surface_within_the_tolerance_give_the_same_likelihood() {
    // Every surface, ±0.9 mm along the normal (the validation tolerance is 1 mm): the same
    // log J to 1e-9 relative, as for the point on the surface.
    let config = preset("paper-chamber.toml");
    let geometry = Simulator::from_config(&config).model.geometry;
    let (sim, _) = Simulator::from_config(&config).simulate(9, 3000);
    let mut rng = atom_rng(5, 0);
    let mut checked = 0;
    for s in sim.iter().filter(|s| s.event.surface.is_chamber()).take(200) {
        let e = s.event;
        let mut moved = e;
        let d = rng.random_range(-0.9e-3..0.9e-3);
        match e.surface {
            Surface::Wall => {
                let scale = (geometry.chamber_radius_m + d) / e.position_m.xy().norm();
                moved.position_m.x *= scale;
                moved.position_m.y *= scale;
            }
            _ => moved.position_m.z += d,
        }
        let (o0, l0) = log_l_of(&config, &[e]);
        let (o1, l1) = log_l_of(&config, &[moved]);
        assert_eq!(o0, o1, "{e:?} moved by {d:e}");
        for (a, b) in l0.iter().zip(&l1) {
            if a.is_finite() || b.is_finite() {
                assert!(
                    (a - b).abs() <= 1e-9 * a.abs().max(1.0),
                    "{e:?} moved by {d:e}: {a} vs {b}"
                );
            }
        }
        checked += 1;
    }
    assert!(checked >= 100, "{checked}");
}

#[test]
fn a_study_draw_is_analysed_like_gbar_estimate_with_the_disk_count_term() {
    // Issue 13 item 5: Study::draw built its accumulator by hand and ignored
    // `disk_count_term`, so a study analysed something else than `gbar estimate`.
    let config = preset("paper-walls.toml");
    let mut raw = config.raw().clone();
    raw.estimator.disk_count_term = true;
    let with = gbar::config::Config::from_raw(raw, gbar::config::Origin::Inline).unwrap();
    let study = gbar::study::Study::from_config(&with, CurrentMode::Fast, 3, gbar::study::Selection::All);
    let d = study.draw(400, 0).unwrap();
    let mut events = Vec::new();
    study.simulator.simulate_range(
        gbar::study::draw_seed(3, 400, 0),
        0,
        400,
        &mut events,
        &mut gbar::simulate::Summary::default(),
    );
    let mut acc = Accumulator::from_config_with_mode(&with, CurrentMode::Fast);
    for e in &events {
        acc.add(&e.event);
    }
    assert!(acc.counts().disk > 50);
    assert_eq!(d.g_mean_m_s2, acc.estimate().unwrap().g_mean_m_s2);
}

#[test]
fn positions_rounded_to_a_tenth_of_a_millimetre_as_a_detector_gives_them_are_all_used() {
    // Found by an adversarial run: the events of 200 paper-chamber atoms with x, y, z rounded to
    // 0.1 mm (as a detector reports them) were refused as off their surface but 6 of 112 (the
    // tolerance was 1 µm). Every chamber event must be used, and the estimate must be that of
    // the exact positions within a small fraction of σ (the rounding moves each point by at
    // most 87 µm, against shadow edges that move by millimetres per 0.1 m/s²).
    let config = preset("paper-chamber.toml");
    let (sim, _) = Simulator::from_config(&config).simulate(7, 600);
    let round = |x: f64| (x * 1e4).round() / 1e4;
    let rounded: Vec<Event> = sim
        .iter()
        .map(|s| {
            let mut e = s.event;
            e.position_m =
                gbar::physics::geometry::Vec3::new(round(e.position_m.x), round(e.position_m.y), round(e.position_m.z));
            e
        })
        .collect();
    let exact: Vec<Event> = sim.iter().map(|s| s.event).collect();
    let mut a = Accumulator::from_config(&config);
    let mut b = Accumulator::from_config(&config);
    a.add_batch(&exact);
    let outcomes = b.add_batch(&rounded);
    let refused: Vec<_> = outcomes
        .iter()
        .zip(&rounded)
        .filter(|(o, _)| matches!(o, Outcome::Rejected(_)))
        .collect();
    assert!(
        refused.is_empty(),
        "{} refused, e.g. {:?}",
        refused.len(),
        refused.first()
    );
    assert_eq!(a.counts().used, b.counts().used);
    let (ea, eb) = (a.estimate().unwrap(), b.estimate().unwrap());
    assert!(
        (ea.g_mean_m_s2 - eb.g_mean_m_s2).abs() < 0.05 * ea.g_std_m_s2,
        "exact {ea:?}\nrounded {eb:?}"
    );
}

#[test]
fn a_wall_event_at_the_floors_edge_is_analysed_as_the_wall_just_above_it() {
    // Found by an adversarial run: a wall event at z = −0.30 exactly (the wall meets the floor
    // there; a detector's rounding puts wall events on that line) was refused as impossible for
    // every g, while at z = −0.2999999 it was used. Its current is the limit from the wall.
    let config = preset("paper-chamber.toml");
    let (sim, _) = Simulator::from_config(&config).simulate(3, 20_000);
    let wall = sim
        .iter()
        .map(|s| s.event)
        .filter(|e| e.surface == Surface::Wall)
        .min_by(|a, b| a.position_m.z.total_cmp(&b.position_m.z))
        .expect("wall events");
    let mut at_edge = wall;
    at_edge.position_m.z = -0.30;
    let mut below = wall;
    below.position_m.z = -0.3000004;
    let mut inside = wall;
    inside.position_m.z = -0.2999999;
    let (o_in, l_in) = log_l_of(&config, &[inside]);
    assert_eq!(o_in, vec![Outcome::Used], "{inside:?}");
    for e in [at_edge, below] {
        let (o, l) = log_l_of(&config, &[e]);
        assert_eq!(o, vec![Outcome::Used], "{e:?}");
        for (a, b) in l.iter().zip(&l_in) {
            assert_eq!(a.is_finite(), b.is_finite(), "{e:?}: {a} vs {b} at 0.1 µm inside");
            if a.is_finite() {
                assert!(
                    (a - b).abs() <= 1e-3 * a.abs().max(1.0),
                    "{e:?}: {a} vs {b} at 0.1 µm inside"
                );
            }
        }
    }
}

#[test]
fn a_floor_event_at_or_just_beyond_the_walls_edge_is_analysed_as_the_floor_just_inside_it() {
    // Found by an adversarial run: with quantum reflection a floor event at r = R_c exactly, or a
    // hair beyond (1e-15 … 0.9 mm, accepted within the surface tolerance), got an erratic
    // likelihood (ǧ of one event 8.6–9.8 against 10.33 just inside), because the reflected
    // paths were traced to the corner itself. Every such point is analysed 1 nm inside the edge,
    // as wall points are at the floor's edge.
    let mut raw = preset("paper-chamber-qr.toml").raw().clone();
    raw.estimator.multiple_reflection_map = false;
    raw.estimator.adaptive = false;
    raw.estimator.grid_points = 101;
    let config = gbar::config::Config::from_raw(raw, gbar::config::Origin::Inline).unwrap();
    let (sim, _) = Simulator::from_config(&config).simulate(77, 50_000);
    let floor = sim
        .iter()
        .map(|s| s.event)
        .filter(|e| e.surface == Surface::Floor)
        .max_by(|a, b| a.position_m.xy().norm().total_cmp(&b.position_m.xy().norm()))
        .expect("floor events");
    let rc = config.chamber().radius_m();
    let at_radius = |r: f64| {
        let mut e = floor;
        let rho = e.position_m.xy().norm();
        e.position_m.x *= r / rho;
        e.position_m.y *= r / rho;
        e
    };
    let (o_in, l_in) = log_l_of(&config, &[at_radius(rc - 1e-9)]);
    assert_eq!(o_in, vec![Outcome::Used]);
    for r in [rc - 3e-15, rc, rc + 3e-15, rc + 1e-12, rc + 1e-9, rc + 5e-4, rc + 9e-4] {
        let e = at_radius(r);
        let (o, l) = log_l_of(&config, &[e]);
        assert_eq!(o, vec![Outcome::Used], "r = {r}");
        for (k, (a, b)) in l.iter().zip(&l_in).enumerate() {
            assert_eq!(
                a.is_finite(),
                b.is_finite(),
                "r = {r}, grid point {k}: {a} vs {b} 1 nm inside"
            );
            if a.is_finite() {
                assert!(
                    (a - b).abs() <= 1e-9 * a.abs().max(1.0),
                    "r = {r}, grid point {k}: {a} vs {b} 1 nm inside"
                );
            }
        }
    }
}

#[test]
fn the_tabulated_reflected_current_equals_the_path_by_path_one() {
    // The reflected current of a grid's range from its per-event table against the same pieces
    // and paths evaluated path by path, to 1e-10 of the event's current J (what the likelihood
    // takes the logarithm of), at g inside the range (between grid points too), for the events
    // of the closed chamber and of the open cylinder with quantum reflection (paths with many
    // wall bounces), on a wide range (the adaptive grid's first) and a narrow one.
    let mut open = preset("paper-walls.toml").raw().clone();
    open.physics.quantum_reflection = true;
    let open = gbar::config::Config::from_raw(open, gbar::config::Origin::Inline).unwrap();
    for (name, config) in [
        ("paper-chamber-qr", preset("paper-chamber-qr.toml")),
        ("open cylinder with QR", open),
    ] {
        let sim = Simulator::from_config(&config);
        let cm = CurrentModel::from_config_with_mode(&config, CurrentMode::Exact);
        let (events, _) = sim.simulate(77, 400);
        let (mut untabulated, mut parts, mut worst) = (0, 0, 0.0f64);
        let mut scratch = Default::default();
        for e in events.iter().filter(|e| e.event.surface.is_chamber()).take(40) {
            let p = cm.prepare(&e.event);
            for (g_a, g_b) in [(4.905, 19.62), (8.81, 10.81)] {
                let table = cm.reflected_table(&p, g_a, g_b).expect("one sign, τ > 0");
                let reference = table.without_fits();
                let (u, n) = table.untabulated();
                (untabulated, parts) = (untabulated + u, parts + n);
                for k in 0..7 {
                    let g = g_a + (g_b - g_a) * (0.013 + 0.16 * k as f64);
                    let want = cm.reflected_from_table(&p, &reference, g, &mut scratch);
                    let got = cm.reflected_from_table(&p, &table, g, &mut scratch);
                    let total = cm.current(&p, g, &mut Vec::new());
                    let err = (got - want).abs() / total;
                    worst = worst.max(err);
                    assert!(
                        err <= 1e-10,
                        "{name}: event {} g {g} in [{g_a}, {g_b}]: table {got} vs path by path {want} (J {total})",
                        e.event.event_id
                    );
                }
            }
        }
        println!("{name}: {untabulated} of {parts} parts path by path, worst error {worst:.1e} of J");
        assert!(
            untabulated * 10 < parts,
            "{name}: {untabulated} of {parts} parts not tabulated"
        );
    }
}
