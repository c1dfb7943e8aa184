//! The detector's efficiency per surface (`[detector] efficiency_wall`, `efficiency_floor`,
//! `efficiency_ceiling`, `efficiency_disks`): the simulator reports each annihilation with its
//! surface's probability, the likelihood divides each event's current by the chamber's mean
//! efficiency ε̄(g), and the live source numbers the events it reports, not the atoms.

use std::process::Command;

use gbar::config::{Config, CurrentMode, Origin};
use gbar::estimate::{Accumulator, Grid};
use gbar::event::Surface;
use gbar::likelihood::CurrentModel;
use gbar::likelihood::efficiency::{MeanEfficiency, mean_efficiency_at};
use gbar::simulate::{Model, Simulator};

use crate::position_resolution::with_detector_lines;
use crate::preset_path;
use crate::support::gbar_bin;

/// The efficiencies of the tests below: every surface different, the floor's the lowest.
const EFFICIENCIES: &str =
    "efficiency_wall = 0.8\nefficiency_floor = 0.3\nefficiency_ceiling = 0.6\nefficiency_disks = 0.5";

#[test]
fn efficiencies_are_validated_and_a_section_of_ones_is_the_perfect_detector() {
    let text = std::fs::read_to_string(preset_path("paper-chamber.toml")).unwrap();
    let walls = std::fs::read_to_string(preset_path("paper-walls.toml")).unwrap();
    let refused = |text: &str, section: &str| {
        Config::from_toml_str(&format!("{text}\n[detector]\n{section}\n"), Origin::Inline)
            .expect_err(section)
            .to_string()
    };
    for (base, section, why) in [
        (&text, "efficiency_floor = 1.5", "expected a probability from 0 to 1"),
        (&text, "efficiency_disks = -0.1", "expected a probability from 0 to 1"),
        (&text, "efficiency_wall = nan", "detector.efficiency_wall"),
        (
            &walls,
            "efficiency_floor = 0.5",
            "the chamber has no floor (chamber.floor_z_m)",
        ),
        (&walls, "efficiency_ceiling = 0.5", "the chamber has no ceiling"),
        (&walls, "efficiency_wall = 0.0", "must see some of the chamber"),
        (
            &text,
            "efficiency_wall = 0\nefficiency_floor = 0\nefficiency_ceiling = 0",
            "must see some of the chamber",
        ),
    ] {
        let e = refused(base, section);
        assert!(e.contains(why), "{section}: {e}");
    }
    // The disk-count term counts every atom's fate: refused with a detector that misses some.
    let e = Config::from_toml_str(
        &format!("{text}disk_count_term = true\n\n[detector]\nefficiency_disks = 0.9\n"),
        Origin::Inline,
    )
    .expect_err("disk count with efficiencies")
    .to_string();
    assert!(
        e.contains("estimator.disk_count_term") && e.contains("efficiency below 1"),
        "{e}"
    );
    // Written back with the run (the section travels in RunInfo), and read again the same.
    let config = with_detector_lines("paper-chamber.toml", EFFICIENCIES);
    let again = Config::from_toml_str(&config.to_toml_string(), Origin::Inline).unwrap();
    assert_eq!(again.detector(), config.detector());
    assert_eq!(config.detector().efficiency(Surface::DiskLower), 0.5);
    // Ones are the perfect detector: the same events bit for bit, and no section written.
    let ones = with_detector_lines(
        "paper-chamber.toml",
        "efficiency_wall = 1.0\nefficiency_floor = 1.0\nefficiency_ceiling = 1\nefficiency_disks = 1",
    );
    assert!(ones.detector().is_perfect());
    assert!(!ones.to_toml_string().contains("[detector]"));
    let base = crate::preset("paper-chamber.toml");
    assert_eq!(
        Simulator::from_config(&ones).simulate(3, 20_000).0,
        Simulator::from_config(&base).simulate(3, 20_000).0
    );
    assert!(CurrentModel::from_config(&ones).mean_efficiency.is_none());
}

#[test]
fn the_detector_reports_each_surfaces_annihilations_with_its_efficiency() {
    // The same 400 000 atoms with and without the efficiencies (their draws come last): the
    // reported events are exactly a subset of the perfect detector's, and on each surface the
    // fraction reported is ε_s within 4 binomial standard errors.
    let config = with_detector_lines("paper-chamber.toml", EFFICIENCIES);
    let base = crate::preset("paper-chamber.toml");
    let atoms = 400_000;
    let (seen, summary) = Simulator::from_config(&config).simulate(11, atoms);
    let (all, perfect) = Simulator::from_config(&base).simulate(11, atoms);
    assert_eq!(summary.atoms, atoms);
    let mut j = 0;
    for e in &seen {
        while all[j].event.event_id != e.event.event_id {
            j += 1;
        }
        assert_eq!(
            *e, all[j],
            "a reported event is the perfect detector's event of the same atom"
        );
    }
    for s in Surface::ALL {
        let (n, k) = (perfect.count(s), summary.count(s));
        assert_eq!(
            k + summary.undetected[s.code() as usize],
            n,
            "{s}: reported + missed = all"
        );
        if n == 0 {
            continue; // the ceiling at +0.30 m: no atom rises that high
        }
        let eff = config.detector().efficiency(s);
        let se = (eff * (1.0 - eff) / n as f64).sqrt();
        let got = k as f64 / n as f64;
        eprintln!("{s}: {k} of {n} reported, {got:.4} for ε = {eff} (± {se:.4})");
        assert!((got - eff).abs() < 4.0 * se, "{s}: {got} reported for ε = {eff}");
    }
    // `gbar simulate` says how many it missed.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("eff.toml");
    std::fs::write(&path, config.to_toml_string()).unwrap();
    let o = Command::new(gbar_bin())
        .args(["simulate", "--config"])
        .arg(&path)
        .args(["--atoms", "2000", "--seed", "1", "--out"])
        .arg(dir.path().join("eff.csv"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains("missed by the detector (its efficiencies, not written)"),
        "{err}"
    );
    // What the detector reports is numbered as reported: 0, 1, 2, … with no gap, so `gbar
    // estimate` finds nothing missing.
    let text = std::fs::read_to_string(dir.path().join("eff.csv")).unwrap();
    let ids: Vec<u64> = text
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap().parse().unwrap())
        .collect();
    assert!(ids.len() < 1800, "{} of 2000 atoms reported", ids.len());
    assert!(
        ids.iter().enumerate().all(|(i, &id)| id == i as u64),
        "ids run 0, 1, 2, …"
    );
    let o = Command::new(gbar_bin())
        .args(["estimate", "--config"])
        .arg(&path)
        .arg("--events")
        .arg(dir.path().join("eff.csv"))
        .args(["--mode", "fast", "--json"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["n_missing"], 0, "{v}");
}

/// ε̄ at g from `atoms` atoms of `seed` and its standard error: ε̄ = Σ ε_s n_s / n, the mean of
/// the efficiency over the n chamber events, whose variance is that of ε_s over them.
fn direct(model: &Model, g: f64, atoms: u64, seed: u64) -> (f64, f64) {
    let mut m = *model;
    m.g_m_s2 = g;
    m.detector = gbar::physics::detector::Detector::PERFECT;
    let (events, _) = Simulator::new(m).simulate(seed, atoms);
    let eff: Vec<f64> = events
        .iter()
        .filter(|e| e.event.surface.is_chamber())
        .map(|e| model.detector.efficiency(e.event.surface))
        .collect();
    let (mean, se) = crate::time_resolution::mean_se(&eff);
    let counted = mean_efficiency_at(model, g, atoms, seed);
    assert!(
        (counted - mean).abs() <= 1e-9 * mean,
        "the two counts agree: {counted} {mean}"
    );
    (mean, se)
}

#[test]
fn the_mean_efficiency_matches_a_direct_simulation_across_the_range() {
    // ε̄(g) of the likelihood (200 000 atoms at each Chebyshev point, 25 000 in the segments
    // beyond the estimate's prior, interpolated) against an
    // independent direct simulation of 400 000 atoms at g between the points: within 4 standard
    // errors of the two samples together (a failure of the interpolation would show as a
    // systematic offset; ε̄ moves by 0.1 over the range).
    let config = with_detector_lines("paper-chamber.toml", EFFICIENCIES);
    let model = Model::from_config(&config);
    let cm = CurrentModel::from_config(&config);
    let me = cm.mean_efficiency.as_ref().expect("efficiencies below 1 give ε̄");
    let (lo, hi) = me.range_m_s2();
    assert!(
        lo <= -19.6 && hi >= 19.6,
        "the range holds the sign's prior: {lo} … {hi}"
    );
    let mut shown = Vec::new();
    for g in [-15.0, -3.3, 2.0, 4.9, 8.81, 9.81, 10.81, 14.0, 19.0] {
        let (d, se) = direct(&model, g, 400_000, 0xD1EC7);
        // The table's atoms at g: 200 000 in the segments meeting the estimate's prior (4.9 …
        // 19.6 m/s²; the segments of [−19.62, 19.62] are 7.85 wide), 25 000 below 3.92.
        let table_atoms = if g < 3.92 { 25_000.0 } else { 200_000.0 };
        let se_table = se * (400_000.0_f64 / table_atoms).sqrt();
        let got = me.mean(g);
        shown.push(format!("g {g}: ε̄ {got:.5}, direct {d:.5} ± {se:.5}"));
        assert!(
            (got - d).abs() < 4.0 * (se * se + se_table * se_table).sqrt(),
            "{}",
            shown.join("\n")
        );
    }
    eprintln!("{}", shown.join("\n"));
    // ε̄ does move with g (otherwise it would not matter): between 8.81 and 10.81 m/s² by more
    // than 20 times the error of a direct value there (2e-4).
    let (a, b) = (me.mean(8.81), me.mean(10.81));
    assert!((b - a).abs() > 20.0 * 2e-4, "ε̄ {a} at 8.81, {b} at 10.81");
}

#[test]
fn estimates_with_efficiencies_are_unbiased_and_would_not_be_without_the_mean_efficiency() {
    // paper-chamber with the efficiencies above: 60 draws of N = 1000 atoms (about 900 reported
    // chamber events), `fast` mode. With ε̄ the mean of ǧ is within 3 standard errors of g0 (a
    // standard error of about 0.07 % of g); the same events analysed as if every surface saw every
    // annihilation are biased by much more (the floor's share of the events grows with g, and the
    // floor sees 0.3 of them), more than 5 standard errors of the paired difference.
    let config = with_detector_lines("paper-chamber.toml", EFFICIENCIES);
    let base = crate::preset("paper-chamber.toml");
    let (modelled, ignored) = crate::time_resolution::draws(&config, &base, 1000, 60, 7_000_000);
    let (m, se) = crate::time_resolution::mean_se(&modelled);
    let diff: Vec<f64> = ignored.iter().zip(&modelled).map(|(a, b)| a - b).collect();
    let (md, sed) = crate::time_resolution::mean_se(&diff);
    eprintln!("with ε̄: ǧ {m:.5} ± {se:.5}; ignoring the efficiencies: {md:+.5} ± {sed:.5} more");
    assert!((m - 9.81).abs() < 3.0 * se, "with ε̄: mean ǧ {m} ± {se}");
    assert!(
        md.abs() > 5.0 * sed,
        "ignoring the efficiencies moves ǧ by {md} ± {sed} only"
    );
}

#[test]
fn the_mean_efficiencys_own_monte_carlo_error_moves_the_estimate_by_far_less_than_its_spread() {
    // The same 3 000 atoms' events analysed with ε̄ from two independent sets of atoms: their
    // difference is √2 times the error ε̄'s Monte Carlo leaves on ǧ. That error, in units of the
    // spread of ǧ, grows as √N (a fixed bias against a spread falling as 1/√N): it must stay
    // below 0.1 σ at N = 10 000, a difference below 0.1 √2 √(3000/10000) = 0.077 σ here.
    // (Measured: 0.033 σ, i.e. 0.04 σ at N = 10 000; ignoring the efficiencies costs 0.3 σ at
    // N = 1000, 1 σ at 10 000.)
    let config = with_detector_lines("paper-chamber.toml", EFFICIENCIES);
    let model = Model::from_config(&config);
    let (events, _) = Simulator::from_config(&config).simulate(5, 3000);
    let grid = Grid::from_config(&config);
    let estimate = |seed: u64| {
        let mut cm = CurrentModel::from_config_with_mode(&config, CurrentMode::Fast);
        let (lo, hi) = cm.mean_efficiency.as_ref().unwrap().range_m_s2();
        cm.mean_efficiency = Some(std::sync::Arc::new(MeanEfficiency::with_atoms(
            &model,
            lo,
            hi,
            config.estimator().g_limits_m_s2(),
            gbar::likelihood::efficiency::EFFICIENCY_ATOMS,
            seed,
        )));
        let mut acc = Accumulator::new(cm, grid.clone());
        for e in &events {
            acc.add(&e.event);
        }
        acc.estimate().unwrap()
    };
    let (a, b) = (estimate(1), estimate(2));
    eprintln!(
        "ǧ {:.5} and {:.5} (σ {:.4})",
        a.g_mean_m_s2, b.g_mean_m_s2, a.g_std_m_s2
    );
    assert!(
        (a.g_mean_m_s2 - b.g_mean_m_s2).abs() < 0.1 * 2.0_f64.sqrt() * 0.3_f64.sqrt() * a.g_std_m_s2,
        "{a:?}\n{b:?}"
    );
}

#[test]
fn a_live_run_with_efficiencies_numbers_the_reported_events_and_misses_none() {
    // paper-walls with a wall that sees 0.7 of its annihilations: the source publishes only the
    // reported events, numbered 0, 1, 2, … (a missed atom is no event, not a gap), so the
    // estimator ends the run complete with nothing missing, and its estimate is `gbar estimate`'s
    // on the events `gbar simulate` writes.
    use crate::support::*;
    let dir = tempfile::tempdir().unwrap();
    let p = prefix("efficiency");
    let config = with_detector_lines("paper-walls.toml", "efficiency_wall = 0.7\nefficiency_disks = 0.2");
    let path = dir.path().join("eff.toml");
    std::fs::write(&path, config.to_toml_string()).unwrap();
    let (events, reference) = reference(&config, SEED, ATOMS);
    assert!(
        (events.len() as f64) < 0.8 * ATOMS as f64,
        "the detector misses atoms: {} events",
        events.len()
    );
    let est = Proc::start(dir.path(), "estimator", &mut iox2_estimator_cmd(&path, &p, "2"));
    let src = Proc::start(dir.path(), "source", &mut iox2_source_cmd(&path, &p, ATOMS, SEED, "20"));
    src.finish(std::time::Duration::from_secs(60));
    let out = est.finish(std::time::Duration::from_secs(60));
    assert_same_estimate(&out, &reference);
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["complete"], true, "{v}");
    assert_eq!(v["n_events"], events.len(), "{v}");
    assert_eq!(v["n_run_events"], events.len(), "{v}");
}
