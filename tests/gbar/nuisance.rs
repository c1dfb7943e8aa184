//! Nuisance parameters (`[estimator] nuisance`): the estimate marginalised over a parameter known
//! to a Gaussian prior. When the true θ is drawn from that prior, the marginal 68 % interval
//! covers the true g 68 % of the time, while the interval of the model with θ fixed at the
//! prior's mean undercovers.

use gbar::config::{Config, CurrentMode, Origin};
use gbar::estimate::Accumulator;
use gbar::simulate::Simulator;
use rand::{RngExt, SeedableRng};
use rayon::prelude::*;

use crate::preset_path;

/// paper-chamber with the fast current (whose ǧ is that of exact to 0.002 m/s²) and `lines`
/// appended to its last section, `[estimator]`.
fn chamber_with(lines: &str) -> String {
    let text = std::fs::read_to_string(preset_path("paper-chamber.toml")).unwrap();
    assert!(
        text.trim_end().ends_with("mode = \"exact\""),
        "the preset ends with [estimator]"
    );
    format!(
        "{}\nmode = \"fast\"\n{lines}\n",
        text.trim_end().trim_end_matches("mode = \"exact\"")
    )
}

#[test]
fn nuisance_parameters_are_validated_naming_the_key_and_the_reason() {
    let walls = std::fs::read_to_string(preset_path("paper-walls.toml")).unwrap();
    let qr = std::fs::read_to_string(preset_path("paper-chamber-qr.toml")).unwrap();
    let refused = |text: String| {
        Config::from_toml_str(&text, Origin::Inline)
            .expect_err(&text)
            .to_string()
    };
    for (text, why) in [
        (
            chamber_with(r#"nuisance = [{ key = "disks.colour", sigma = 1.0 }]"#),
            "expected one of disks.height_m",
        ),
        (
            chamber_with(r#"nuisance = [{ key = "disks.height_m", sigma = 0.0 }]"#),
            "finite and > 0, in m",
        ),
        (
            chamber_with(r#"nuisance = [{ key = "disks.height_m", sigma = nan }]"#),
            "finite and > 0",
        ),
        (
            chamber_with(r#"nuisance = [{ key = "disks.height_m", sigma = 1e-3, points = 4 }]"#),
            "expected an odd number of nodes",
        ),
        (
            chamber_with(r#"nuisance = [{ key = "disks.height_m", sigma = 1e-3, points = 101 }]"#),
            "5 to 41",
        ),
        (
            chamber_with(r#"nuisance = [{ key = "disks.height_m", sigma = 1e-3, points = 3 }]"#),
            "5 to 41",
        ),
        (
            chamber_with(r#"nuisance = [{ key = "disks.height_m", sigma = 1e-3, colour = 1 }]"#),
            "unknown field `colour`",
        ),
        (
            chamber_with(
                r#"nuisance = [{ key = "disks.height_m", sigma = 1e-3 }, { key = "disks.height_m", sigma = 2e-3 }]"#,
            ),
            "each parameter may be named once",
        ),
        (
            chamber_with(
                r#"nuisance = [{ key = "disks.height_m", sigma = 1e-3 }, { key = "disks.radius_m", sigma = 1e-3 }, { key = "source.tau_s", sigma = 1e-5 }]"#,
            ),
            "at most 2 parameters",
        ),
        // A node beyond what the configuration allows: disks of height 1 cm ± 3 × 4 mm.
        (
            chamber_with(r#"nuisance = [{ key = "disks.height_m", sigma = 4e-3 }]"#),
            "the node disks.height_m = -0.002",
        ),
        // A parameter the configuration does not have.
        (
            format!("{walls}\nnuisance = [{{ key = \"chamber.floor_z_m\", sigma = 1e-2 }}]\n"),
            "the configuration does not have this parameter",
        ),
        (
            format!("{qr}\nnuisance = [{{ key = \"disks.height_m\", sigma = 1e-3 }}]\n"),
            "without quantum reflection only",
        ),
        (
            chamber_with("disk_count_term = true\nnuisance = [{ key = \"disks.height_m\", sigma = 1e-3 }]"),
            "not with estimator.disk_count_term",
        ),
    ] {
        let e = refused(text.clone());
        assert!(e.contains(why), "{why:?} not in: {e}");
        assert!(e.contains("estimator.nuisance") || e.contains("colour"), "{e}");
    }
    // Accepted: one or two parameters, the nodes on ±3 σ with the prior's weights.
    let c = Config::from_toml_str(
        &chamber_with(
            r#"nuisance = [{ key = "disks.height_m", sigma = 5e-4, points = 5 }, { key = "source.excess_energy_ueV", sigma = 3.0 }]"#,
        ),
        Origin::Inline,
    )
    .unwrap();
    let n = c.estimator().nuisance();
    assert_eq!(n.len(), 2);
    let nodes = n[0].nodes();
    let values: Vec<f64> = nodes.iter().map(|x| x.0).collect();
    for (v, want) in values.iter().zip([0.0085, 0.00925, 0.01, 0.01075, 0.0115]) {
        assert!((v - want).abs() < 1e-15, "{values:?}");
    }
    let w: Vec<f64> = nodes.iter().map(|x| x.1.exp()).collect();
    assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-14);
    assert!((w[1] / w[2] - (-0.5f64 * 1.5 * 1.5).exp()).abs() < 1e-14, "{w:?}");
    assert!(
        (w[0] / w[2] - 0.5 * (-4.5f64).exp()).abs() < 1e-14,
        "the ends take half a trapezoid: {w:?}"
    );
    // Two parameters take 7 nodes each by default (one alone, 15).
    assert_eq!(n[1].points(), 7);
    // The configuration's text keeps the entries (RunInfo carries it to the monitor).
    assert!(c.to_toml_string().contains("disks.height_m"), "{}", c.to_toml_string());
}

/// One draw of the coverage study: the truth θ drawn from the prior, N atoms simulated with it,
/// analysed with θ marginalised; whether the marginal and the θ-fixed 68 % intervals cover g.
struct Covered {
    marginal: bool,
    /// `false` also when the events exclude the prior's mean (no θ-fixed estimate).
    fixed: bool,
    /// The marginal 68 % interval's width over that of the model with θ at its true value (what
    /// a perfectly known θ would give): the cost of not knowing it.
    truth_width_ratio: f64,
}

fn coverage(key: &str, sigma: f64, atoms: u64, draws: u64, seed: u64) -> Vec<Covered> {
    let config = Config::from_toml_str(
        &chamber_with(&format!("nuisance = [{{ key = \"{key}\", sigma = {sigma} }}]")),
        Origin::Inline,
    )
    .unwrap();
    let template = Accumulator::from_config_with_mode(&config, CurrentMode::Fast);
    let without = config.variant(|raw| raw.estimator.nuisance.clear()).unwrap();
    assert!(template.has_nuisance());
    let p = config.estimator().nuisance()[0];
    let g0 = config.physics().g_m_s2();
    (0..draws)
        .into_par_iter()
        .map(|d| {
            let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(seed ^ (d << 20));
            // θ from the prior the estimate assumes (truncated at ±3 σ, as its nodes are).
            let z: f64 = loop {
                // Box–Muller.
                let (u, v): (f64, f64) = (1.0 - rng.random::<f64>(), rng.random());
                let z = (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos();
                if z.abs() < 3.0 {
                    break z;
                }
            };
            // The truth is a fixed model (its nuisance entries would be validated around it).
            let truth = without
                .variant(|raw| p.parameter().set_value(raw, p.mean() + p.sigma() * z))
                .unwrap();
            let (events, _) = Simulator::from_config(&truth).simulate(rng.random(), atoms);
            let mut acc = template.clone();
            let mut known = Accumulator::from_config_with_mode(&truth, CurrentMode::Fast);
            for e in &events {
                acc.add(&e.event);
                known.add(&e.event);
            }
            let k = known.estimate().expect("the true model explains its events");
            let e = acc
                .estimate()
                .unwrap_or_else(|| panic!("draw {d}: no marginal estimate"));
            let fixed = acc.nuisance_summary().expect("a summary").fixed;
            let covers = |ci: (f64, f64)| ci.0 < g0 && g0 < ci.1;
            Covered {
                marginal: covers(e.ci68_m_s2),
                fixed: fixed.is_some_and(|f| covers(f.ci68_m_s2)),
                truth_width_ratio: (e.ci68_m_s2.1 - e.ci68_m_s2.0) / (k.ci68_m_s2.1 - k.ci68_m_s2.0),
            }
        })
        .collect()
}

/// The marginal interval covers 68 % within 3 binomial standard errors; the interval with θ
/// fixed at the prior's mean covers less, by more than 3 standard errors of the paired
/// difference (McNemar: the draws one covers and the other does not); the marginal interval is
/// wider than that of the true θ.
fn assert_marginal_covers(key: &str, sigma: f64, atoms: u64, draws: u64, seed: u64) {
    let c = coverage(key, sigma, atoms, draws, seed);
    let n = c.len() as f64;
    let marginal = c.iter().filter(|c| c.marginal).count() as f64 / n;
    let fixed = c.iter().filter(|c| c.fixed).count() as f64 / n;
    let se = (0.68 * 0.32 / n).sqrt();
    let discordant = c.iter().filter(|c| c.marginal != c.fixed).count() as f64;
    let se_paired = discordant.sqrt() / n;
    let mut ratios: Vec<f64> = c.iter().map(|c| c.truth_width_ratio).collect();
    ratios.sort_by(f64::total_cmp);
    let median_ratio = ratios[ratios.len() / 2];
    eprintln!(
        "{key} σ = {sigma}, N = {atoms}, {n} draws: 68 % coverage marginal {marginal:.3} ± {se:.3}, θ fixed at the \
         prior's mean {fixed:.3} (paired difference {:.3} ± {se_paired:.3}); marginal width / width at the true θ: \
         median {median_ratio:.3}, quartiles {:.3} {:.3}",
        marginal - fixed,
        ratios[ratios.len() / 4],
        ratios[3 * ratios.len() / 4]
    );
    assert!(
        (marginal - 0.68).abs() < 3.0 * se,
        "marginal coverage {marginal} ± {se}"
    );
    assert!(
        marginal - fixed > 3.0 * se_paired,
        "the θ-fixed interval should undercover: {fixed} against {marginal} ± {se_paired}"
    );
    assert!(median_ratio > 1.0, "{median_ratio}");
}

/// 200 draws of N = 1000 with the disk height's σ = 2 mm: its effect on ǧ (tens of m/s² per m)
/// is then larger than ǧ's spread, so that the θ-fixed interval's undercoverage is resolved (at
/// σ = 1 mm, 200 draws gave 0.605 against the marginal's 0.710, a difference of 2.3 of its
/// standard errors). About 5 s of CPU per draw, 9 minutes on 2 cores.
/// Run with `cargo nextest run --run-ignored ignored-only -E 'test(nuisance)'`.
#[test]
#[ignore]
fn the_marginal_interval_covers_when_the_disk_height_is_drawn_from_its_prior() {
    assert_marginal_covers("disks.height_m", 2e-3, 1000, 200, 0x4E05);
}

#[test]
fn a_live_run_with_a_nuisance_parameter_publishes_the_marginal_estimate() {
    // The estimator of a configuration with the disk height marginalised, fed over iceoryx2 by a
    // source of the same configuration: its final report is `gbar estimate`'s on the same
    // events, marginal interval and nuisance part included, and the run is complete.
    use crate::support::*;
    use std::process::Command;
    const ATOMS: u64 = 800;
    let dir = tempfile::tempdir().unwrap();
    let p = prefix("nuisance");
    let config = Config::from_toml_str(
        &chamber_with(r#"nuisance = [{ key = "disks.height_m", sigma = 5e-4, points = 9 }]"#),
        Origin::Inline,
    )
    .unwrap();
    let path = dir.path().join("nuisance.toml");
    std::fs::write(&path, config.to_toml_string()).unwrap();
    let (events, reference) = reference(&config, SEED, ATOMS);
    let est = Proc::start(dir.path(), "estimator", &mut iox2_estimator_cmd(&path, &p, "3"));
    // The shift's monitor, given the configuration, says that the interval is marginalised.
    let mut mon = Command::new(gbar_bin());
    mon.args(["monitor", "--plain", "--config"])
        .arg(&path)
        .args(["--input", "iox2", "--iox2-prefix", &p]);
    let mon = Proc::start(dir.path(), "monitor", &mut mon);
    let src = Proc::start(dir.path(), "source", &mut iox2_source_cmd(&path, &p, ATOMS, SEED, "30"));
    src.finish(std::time::Duration::from_secs(90));
    let out = est.finish(std::time::Duration::from_secs(90));
    assert_same_estimate(&out, &reference);
    let lines = mon.finish(std::time::Duration::from_secs(60));
    let last = lines.lines().rev().find(|l| l.contains("68 %")).unwrap_or_default();
    assert!(
        last.contains("(marginalised over disks.height_m ± 0.0005 m)"),
        "{lines}"
    );
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["complete"], true, "{v}");
    assert_eq!(v["n_events"], events.len(), "{v}");
    let n = &v["nuisance"];
    let want = reference.nuisance_summary().unwrap();
    assert_eq!(n["parameters"][0]["key"], "disks.height_m", "{v}");
    assert_eq!(
        n["parameters"][0]["posterior_mean"].as_f64().unwrap(),
        want.parameters[0].posterior_mean
    );
    // The events were simulated at the prior's mean: the posterior of the height holds it.
    let (m, s) = (want.parameters[0].posterior_mean, want.parameters[0].posterior_sigma);
    assert!(s > 0.0 && s < 5e-4 && (m - 0.01).abs() < 4.0 * s, "height {m} ± {s}");
    assert!(n["ci68_width_ratio"].as_f64().unwrap() > 0.0, "{n}");
}

#[test]
fn an_estimator_marginalising_follows_a_run_whose_source_fixes_the_parameter() {
    // Which parameters the estimate marginalises is the estimator's choice: a source of the same
    // experiment without the nuisance entry is the same run (its configured values are the
    // priors' means). Another value of the parameter is another experiment, refused.
    use gbar::live::estimator::{LiveEstimator, Received};
    use gbar::msg::{RunInfo, Time};
    let with = Config::from_toml_str(
        &chamber_with(r#"nuisance = [{ key = "disks.height_m", sigma = 1e-3, points = 5 }]"#),
        Origin::Inline,
    )
    .unwrap();
    let without = with.variant(|raw| raw.estimator.nuisance.clear()).unwrap();
    let mut live = LiveEstimator::new(&with, None);
    let r = live.on_run_info(&RunInfo::start(Time::now(), 3, without.to_toml_string()));
    assert_eq!(r, Received::RunInfo(Ok(())));
    let moved = without.variant(|raw| raw.disks.height_m = 0.0105).unwrap();
    let mut live = LiveEstimator::new(&with, None);
    let r = live.on_run_info(&RunInfo::start(Time::now(), 3, moved.to_toml_string()));
    assert!(
        matches!(r, Received::RunInfo(Err(ref why)) if why.contains("differs")),
        "{r:?}"
    );
}

#[test]
fn a_truth_beyond_the_prior_is_flagged_and_a_prior_below_the_resolution_refused() {
    // Events of disks 5 mm higher analysed with a prior of 1 mm around the configured height:
    // the posterior of the height is cut at +3 σ, and the report says so.
    let config = Config::from_toml_str(
        &chamber_with(r#"nuisance = [{ key = "disks.height_m", sigma = 1e-3, points = 9 }]"#),
        Origin::Inline,
    )
    .unwrap();
    let truth = config
        .variant(|raw| {
            raw.estimator.nuisance.clear();
            raw.disks.height_m = 0.015;
        })
        .unwrap();
    let (events, _) = Simulator::from_config(&truth).simulate(11, 600);
    let mut acc = Accumulator::from_config(&config);
    for e in &events {
        acc.add(&e.event);
    }
    let s = acc.nuisance_summary().unwrap();
    assert!(s.parameters[0].at_prior_limit, "{s:?}");
    let report =
        gbar::estimate::EstimateReport::new(&acc, acc.estimate().as_ref(), CurrentMode::Fast, Default::default());
    assert!(report.nuisance.unwrap().at_prior_limit);
    // The same events of the configured height: not flagged.
    let (events, _) = Simulator::from_config(&config).simulate(11, 600);
    let mut acc = Accumulator::from_config(&config);
    for e in &events {
        acc.add(&e.event);
    }
    assert!(!acc.nuisance_summary().unwrap().parameters[0].at_prior_limit);
    // σ = 1e-300 m: nodes that would coincide.
    let e = Config::from_toml_str(
        &chamber_with(r#"nuisance = [{ key = "disks.height_m", sigma = 1e-300 }]"#),
        Origin::Inline,
    )
    .expect_err("a prior below the resolution")
    .to_string();
    assert!(e.contains("narrower than the floating-point resolution"), "{e}");
}
