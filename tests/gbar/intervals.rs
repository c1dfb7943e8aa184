//! Honest intervals (issue 13): the published ǧ and its intervals are not cut by the grid and
//! cover what they claim.

use gbar::estimate::{Accumulator, Grid};
use gbar::simulate::Simulator;
use rayon::prelude::*;

use crate::preset;

#[test]
fn the_presets_never_give_an_interval_cut_by_the_grid_at_small_n() {
    // Found with `gbar study dispersion`: the presets' grid [8.81, 10.81] cut the likelihood of
    // 312 of 800 draws of N = 100 (paper-walls, exact), and every live run starts there. The
    // accumulator of a preset (what `gbar estimate`, the live estimator and the studies use)
    // must follow the posterior: no draw truncated, and the intervals those of a wide fixed grid
    // fine enough (step 0.0067 m/s² against σ ≈ 0.1 m/s² at N = 100: trapezoid errors are far
    // below the 0.02 σ allowed). Before the fix 3 of the first 20 draws here were cut (the study
    // found 0.39 at N = 100): with 60 draws a pass by chance had a probability below
    // 0.85^60 ≈ 6e-5.
    let config = preset("paper-walls.toml");
    let sim = Simulator::from_config(&config);
    let results: Vec<_> = (0..60u64)
        .into_par_iter()
        .map(|i| {
            let (events, _) = sim.simulate(9000 + i, 100);
            let mut acc = Accumulator::from_config(&config);
            let mut wide = Accumulator::new(acc.current_model().clone(), Grid::uniform(6.0, 14.0, 1201));
            for e in &events {
                acc.add(&e.event);
                wide.add(&e.event);
            }
            (i, acc.estimate().unwrap(), wide.estimate().unwrap())
        })
        .collect();
    let cut: Vec<u64> = results.iter().filter(|(_, a, _)| a.truncated).map(|r| r.0).collect();
    assert!(cut.is_empty(), "draws cut by the grid: {cut:?} of 60");
    for (i, a, w) in &results {
        assert!(!w.truncated, "draw {i}: the reference grid [6, 14] is too narrow");
        for (x, y, what) in [
            (a.g_mean_m_s2, w.g_mean_m_s2, "mean"),
            (a.g_std_m_s2, w.g_std_m_s2, "std"),
            (a.ci68_m_s2.0, w.ci68_m_s2.0, "ci68 low"),
            (a.ci68_m_s2.1, w.ci68_m_s2.1, "ci68 high"),
            (a.ci95_m_s2.0, w.ci95_m_s2.0, "ci95 low"),
            (a.ci95_m_s2.1, w.ci95_m_s2.1, "ci95 high"),
        ] {
            assert!(
                (x - y).abs() < 0.02 * w.g_std_m_s2,
                "draw {i}, {what}: preset's accumulator {x} vs a wide fine grid {y} (σ {})",
                w.g_std_m_s2
            );
        }
    }
}

#[test]
fn with_quantum_reflection_fast_and_exact_agree_per_draw() {
    // `fast` took the reflected terms at T, unconvolved by the photodetachment spread the
    // simulation applies to every path: over draws of N = 1000 (paper-chamber-qr) fast − exact
    // had an RMS of 0.012 m/s² (0.2 σ) and the 68 % interval covered 57–61 %. Convolved in both
    // modes, the two must agree per draw within 0.05 σ, as they do without reflection
    // (likelihood::fast_and_exact_estimates_agree_per_draw). Both modes on one fixed grid of
    // 201 points over [8.6, 11.0] (σ ≈ 0.06 m/s²).
    use gbar::config::CurrentMode;
    use gbar::likelihood::CurrentModel;
    let config = preset("paper-chamber-qr.toml");
    let sim = Simulator::from_config(&config);
    let grid = Grid::uniform(8.6, 11.0, 201);
    let exact_model = CurrentModel::from_config_with_mode(&config, CurrentMode::Exact);
    let fast_model = CurrentModel::from_config_with_mode(&config, CurrentMode::Fast);
    let results: Vec<_> = (0..6u64)
        .into_par_iter()
        .map(|d| {
            let (events, _) = sim.simulate(700 + d, 1000);
            let mut exact = Accumulator::new(exact_model.clone(), grid.clone());
            let mut fast = Accumulator::new(fast_model.clone(), grid.clone());
            for e in &events {
                exact.add(&e.event);
                fast.add(&e.event);
            }
            (d, exact.estimate().unwrap(), fast.estimate().unwrap())
        })
        .collect();
    for (d, e, f) in results {
        assert!(
            !e.truncated && !f.truncated,
            "draw {d}: the test grid cuts the likelihood"
        );
        assert!(
            (e.g_mean_m_s2 - f.g_mean_m_s2).abs() < 0.05 * e.g_std_m_s2,
            "draw {d}: exact {} ± {}, fast {} ± {}",
            e.g_mean_m_s2,
            e.g_std_m_s2,
            f.g_mean_m_s2,
            f.g_std_m_s2
        );
        assert!(
            (e.g_std_m_s2 / f.g_std_m_s2 - 1.0).abs() < 0.05,
            "draw {d}: posterior widths exact {} fast {}",
            e.g_std_m_s2,
            f.g_std_m_s2
        );
    }
}

/// The fractions of `draws` independent runs of `atoms` atoms at the configuration's g whose 68 %
/// and 95 % intervals contain it, from the configuration's own analysis (what `gbar estimate`,
/// the live estimator and `gbar study paper --only coverage` use: its mode, the adaptive grid, its
/// density floor or map; `Study` builds the model once, a map included). An interval the grid's
/// limits ([G0/2, 2 G0]) cut is counted as published (flagged `truncated`); how many were is
/// printed.
fn coverage(config: &gbar::config::Config, atoms: u64, draws: u64, seed: u64) -> (f64, f64) {
    use gbar::study::{Selection, Study};
    let study = Study::from_config(config, config.estimator().mode(), seed, Selection::All);
    let results: Vec<_> = (0..draws)
        .into_par_iter()
        .map(|d| study.draw(atoms, d).expect("events were analysed"))
        .collect();
    let fraction =
        |f: fn(&gbar::study::DrawResult) -> bool| results.iter().filter(|r| f(r)).count() as f64 / draws as f64;
    eprintln!(
        "N = {atoms}: {} of {draws} draws cut by the grid's limits",
        results.iter().filter(|r| r.truncated).count()
    );
    (fraction(|r| r.ci68_covers), fraction(|r| r.ci95_covers))
}

/// Asserts the targets (68 ± 2 %, 95 ± 1 %) widened by 3 binomial σ of `draws`.
fn assert_covers(what: &str, (c68, c95): (f64, f64), draws: u64) {
    let se = |p: f64| (p * (1.0 - p) / draws as f64).sqrt();
    eprintln!(
        "{what}: 68 % interval covers {c68:.3} (target 0.68 ± 0.02 ± {:.3}), 95 % covers {c95:.3} (0.95 ± 0.01 ± {:.3})",
        3.0 * se(0.68),
        3.0 * se(0.95)
    );
    assert!(
        (c68 - 0.68).abs() < 0.02 + 3.0 * se(0.68),
        "{what}: 68 % coverage {c68}"
    );
    assert!(
        (c95 - 0.95).abs() < 0.01 + 3.0 * se(0.95),
        "{what}: 95 % coverage {c95}"
    );
}

#[test]
fn the_presets_intervals_cover_what_they_claim_at_small_and_large_n() {
    // N = 50 is deep in the non-Gaussian regime of the shadow edges, the larger N closer to the
    // asymptotic one. 200 draws resolve a coverage to ±3.3 % (binomial σ of 0.68), 100 draws
    // (quantum reflection, ten times the cost per event) to ±4.7 %.
    for (name, sizes) in [
        ("paper-walls.toml", [(50u64, 200u64), (500, 200)]),
        ("paper-chamber.toml", [(50, 200), (500, 200)]),
        // With reflection, the preset's multiple-reflection map: with the uniform floor instead
        // the intervals undercovered (N = 200: 0.615 / 0.895 of 200 draws, with the map 0.690 /
        // 0.930). The full table (N = 20 … 10 000) is `the_full_coverage_table_meets_the_targets`.
        ("paper-chamber-qr.toml", [(100, 100), (400, 100)]),
    ] {
        let config = preset(name);
        for (k, (atoms, draws)) in sizes.into_iter().enumerate() {
            let c = coverage(&config, atoms, draws, 40_000 + 1000 * k as u64);
            assert_covers(&format!("{name}, N = {atoms}"), c, draws);
        }
    }
}

#[test]
fn in_the_open_cylinder_with_quantum_reflection_the_intervals_cover_what_they_claim() {
    // Found: paper-walls.toml with quantum reflection, N = 1000, exact: the 68 % interval
    // covered 22 % of 150 draws. Slow atoms bounce across the open cylinder, often once on a
    // disk as well, and fall for seconds; those deep events, left to a uniform density floor,
    // made the likelihood about 15× too sharp. Here 48 draws of N = 200 (about 2 deep
    // multiply-reflected events each): before those paths were modelled the same draws covered
    // 0.42 (68 %) and 0.58 (95 %), `gbar study dispersion --atoms 200 --draws 48 --seed 11`.
    const DRAWS: u64 = 48;
    let mut raw = preset("paper-walls.toml").raw().clone();
    raw.physics.quantum_reflection = true;
    let config = gbar::config::Config::from_raw(raw, gbar::config::Origin::Inline).unwrap();
    let c = coverage(&config, 200, DRAWS, 50_000);
    assert_covers("paper-walls.toml with quantum reflection, N = 200", c, DRAWS);
}

#[test]
#[ignore = "the full coverage table, about 1.5 hours on 2 cores: cargo nextest run --run-ignored ignored-only -E 'test(full_coverage_table)'"]
fn the_full_coverage_table_meets_the_targets() {
    // The table: N ∈ {20, 50, 100, 200, 500, 1000, 10 000} × the three presets and the
    // open cylinder with quantum reflection, analysed with the live estimator's settings, as
    // `gbar study paper --only coverage` computes and reports it. Each cell must lie within the
    // target (68 ± 2 %, 95 ± 1 %) widened by two binomial standard errors of its draws at the
    // target. The cells of few draws (quantum reflection at N = 10 000) only check gross errors.
    let dir = tempfile::tempdir().unwrap();
    let o = crate::support::gbar()
        .args(["study", "paper", "--only", "coverage", "--out"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let csv = std::fs::read_to_string(dir.path().join("coverage.csv")).unwrap();
    let mut short = Vec::new();
    let mut cells = 0;
    for line in csv.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let draws: f64 = f[2].parse().unwrap();
        for (value, target, tolerance) in [(f[3], 0.68, 0.02), (f[5], 0.95, 0.01)] {
            let c: f64 = value.parse().unwrap();
            let se = (target * (1.0 - target) / draws).sqrt();
            cells += 1;
            if (c - target).abs() > tolerance + 2.0 * se {
                short.push(format!(
                    "{} N = {}: {c:.3} against {target} (± {tolerance} ± 2 × {se:.3})",
                    f[0], f[1]
                ));
            }
        }
    }
    assert_eq!(cells, 2 * 4 * 7, "{csv}");
    assert!(short.is_empty(), "cells short of the target:\n{}", short.join("\n"));
}
