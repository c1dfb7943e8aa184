//! Nuisance parameters (`[estimator] nuisance`): the estimate marginalised over a parameter known
//! to a Gaussian prior. When the true θ is drawn from that prior, the marginal 68 % interval
//! covers the true g 68 % of the time, while the interval of the model with θ fixed at the
//! prior's mean undercovers.

use gbar::config::{Config, CurrentMode, Origin};
use gbar::estimate::Accumulator;
use gbar::simulate::Simulator;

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
        // The likelihood takes the source at the origin: its offset is varied in simulations only.
        (
            chamber_with(r#"nuisance = [{ key = "source.offset_z_m", sigma = 1e-4 }]"#),
            "varied in simulations only",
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

/// The nuisance study ([`gbar::study::nuisance`], `gbar study nuisance`) of `key` with prior σ
/// `sigma`: the marginal interval covers 68 % within 3 binomial standard errors (issue 16's
/// check), and it is wider than that of the true θ. The θ-fixed interval's undercoverage is
/// printed, not asserted: about 0.1 at these priors, it takes more draws than one prior's 200 to
/// resolve at 3 standard errors (docs/paper-nuisance pools three priors, 600 draws).
fn assert_marginal_covers(key: &str, sigma: f64, atoms: u64, draws: u64, seed: u64) {
    let config = Config::from_toml_str(
        &chamber_with(&format!("nuisance = [{{ key = \"{key}\", sigma = {sigma} }}]")),
        Origin::Inline,
    )
    .unwrap();
    let stop = std::sync::atomic::AtomicBool::new(false);
    let run = gbar::study::nuisance::run(&config, CurrentMode::Fast, (atoms, draws, seed), &stop, &|| {}).unwrap();
    assert_eq!(run.failed, 0, "the true model explains its events");
    let s = gbar::study::nuisance::summarise(&run);
    eprintln!(
        "{key} σ = {sigma}, N = {atoms}: marginal {:.3} ± {:.3}, θ fixed {:.3}, θ true {:.3}, gain {:+.3} ± {:.3}: {s:?}",
        s.marginal_coverage, s.coverage_se, s.fixed_coverage, s.truth_coverage, s.coverage_gain, s.coverage_gain_se
    );
    assert!(
        (s.marginal_coverage - 0.68).abs() < 3.0 * s.coverage_se,
        "marginal coverage {} ± {}",
        s.marginal_coverage,
        s.coverage_se
    );
    assert!(s.width_over_truth.median > 1.0, "{s:?}");
}

/// 200 draws of N = 1000 with the disk height's σ = 2 mm drawn from its prior. About 4 s of CPU
/// per draw, 7 minutes on 2 cores.
/// Run with `cargo nextest run --run-ignored ignored-only -E 'test(the_marginal_interval)'`.
#[test]
#[ignore]
fn the_marginal_interval_covers_when_the_disk_height_is_drawn_from_its_prior() {
    assert_marginal_covers("disks.height_m", 2e-3, 1000, 200, 0x4E05);
}

#[test]
fn the_nuisance_study_reports_draws_that_reproduce_and_refuses_a_configuration_without_priors() {
    // `gbar study nuisance`: each draw's record (true height, simulation seed) reproduces its
    // events and its marginal analysis; the summary counts the draws; a configuration that
    // marginalises nothing is refused, naming the section.
    use crate::support::gbar_bin;
    let dir = tempfile::tempdir().unwrap();
    let config = Config::from_toml_str(
        &chamber_with(r#"nuisance = [{ key = "disks.height_m", sigma = 2e-3, points = 9 }]"#),
        Origin::Inline,
    )
    .unwrap();
    let path = dir.path().join("nuisance.toml");
    std::fs::write(&path, config.to_toml_string()).unwrap();
    let study = |path: &std::path::Path| {
        std::process::Command::new(gbar_bin())
            .args(["study", "nuisance", "--config"])
            .arg(path)
            .args(["--atoms", "300", "--draws", "4", "--seed", "9", "--json"])
            .output()
            .unwrap()
    };
    let o = study(&path);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let row = &v["rows"][0];
    let draws = row["draw_results"].as_array().unwrap();
    assert_eq!(draws.len() as u64 + row["failed"].as_u64().unwrap(), 4, "{row}");
    let covering = draws.iter().filter(|d| d["marginal_covers"] == true).count() as f64;
    assert_eq!(
        row["marginal_coverage"].as_f64().unwrap(),
        covering / draws.len() as f64
    );
    let d = &draws[0];
    let (truth, simulation_seed) = gbar::study::nuisance::draw_truth(&config, 300, 9, d["draw"].as_u64().unwrap());
    assert_eq!(d["truth"][0].as_f64().unwrap(), truth[0], "{d}");
    assert_eq!(d["simulation_seed"].as_u64().unwrap(), simulation_seed, "{d}");
    assert!(
        (truth[0] - 0.01).abs() < 3.0 * 2e-3,
        "from the truncated prior: {truth:?}"
    );
    let truth_config = gbar::study::nuisance::truth_config(&config, &truth).unwrap();
    assert_eq!(truth_config.raw().disks.height_m, truth[0]);
    assert!(truth_config.estimator().nuisance().is_empty());
    let (events, _) = Simulator::from_config(&truth_config).simulate(simulation_seed, 300);
    let mut acc = Accumulator::from_config_with_mode(&config, CurrentMode::Fast);
    for e in &events {
        acc.add(&e.event);
    }
    let e = acc.estimate().unwrap();
    let g0 = config.physics().g_m_s2();
    assert_eq!(d["n_used"].as_u64().unwrap(), acc.counts().used);
    assert_eq!(d["marginal_covers"], e.ci68_m_s2.0 < g0 && g0 < e.ci68_m_s2.1, "{d}");
    let ratio = acc.nuisance_summary().unwrap().ci68_width_ratio(&e).unwrap();
    assert_eq!(d["width_over_fixed"].as_f64().unwrap(), ratio, "{d}");
    // Without priors: refused, exit 2.
    let plain = dir.path().join("plain.toml");
    std::fs::write(
        &plain,
        config
            .variant(|r| r.estimator.nuisance.clear())
            .unwrap()
            .to_toml_string(),
    )
    .unwrap();
    let o = study(&plain);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("[estimator] nuisance is empty"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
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
    // A monitor without the configuration learns it from the estimate itself, as does a lab
    // process reading shared memory (python/gbar_shm.py's layout).
    let mut bare = Command::new(gbar_bin());
    bare.args(["monitor", "--plain", "--input", "iox2", "--iox2-prefix", &p]);
    let bare = Proc::start(dir.path(), "monitor_bare", &mut bare);
    let used = reference.counts().used.to_string();
    let py = Proc::start(
        dir.path(),
        "py_estimate",
        Command::new(python()).arg(peer("iox2_peer.py")).args([
            "read-estimate",
            "--prefix",
            &p,
            "--until-used",
            &used,
            "--timeout",
            "120",
        ]),
    );
    let src = Proc::start(dir.path(), "source", &mut iox2_source_cmd(&path, &p, ATOMS, SEED, "30"));
    src.finish(std::time::Duration::from_secs(90));
    let out = est.finish(std::time::Duration::from_secs(90));
    assert_same_estimate(&out, &reference);
    let summary = reference.nuisance_summary().unwrap();
    let ratio = summary.ci68_width_ratio(&reference.estimate().unwrap()).unwrap();
    let shm: serde_json::Value = serde_json::from_str(py.finish(std::time::Duration::from_secs(60)).trim()).unwrap();
    let e = &shm["estimate"];
    assert_eq!(e["nuisance_count"], 1, "{e}");
    assert_eq!(e["nuisance_at_prior_limit"], 0, "{e}");
    assert_eq!(e["nuisance_ci68_width_ratio"].as_f64().unwrap(), ratio, "{e}");
    let wider = format!("{ratio:.2} × the width with it fixed");
    let lines = mon.finish(std::time::Duration::from_secs(60));
    let last = lines.lines().rev().find(|l| l.contains("68 %")).unwrap_or_default();
    assert!(
        last.contains(&format!(
            "(marginalised over 1 nuisance parameter (in --config: disks.height_m ± 0.0005 m): {wider})"
        )),
        "{lines}"
    );
    let lines = bare.finish(std::time::Duration::from_secs(60));
    let last = lines.lines().rev().find(|l| l.contains("68 %")).unwrap_or_default();
    assert!(
        last.contains(&format!("(marginalised over 1 nuisance parameter: {wider})")),
        "{lines}"
    );
    assert!(!lines.contains("prior's limit"), "{lines}");
    // The coarse warning is shown exactly when the estimate gives it.
    assert_eq!(last.contains("too few nodes"), summary.is_coarse(), "{lines}");
    assert_eq!(e["nuisance_coarse"], u8::from(summary.is_coarse()), "{e}");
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

/// paper-chamber marginalising the disk height with a prior of 1 mm, and the truth of disks
/// 5 mm (5 σ) higher.
fn height_prior_and_a_truth_5_sigma_off() -> (Config, Config) {
    let config = Config::from_toml_str(
        &chamber_with(r#"nuisance = [{ key = "disks.height_m", sigma = 1e-3, points = 9 }]"#),
        Origin::Inline,
    )
    .unwrap();
    let truth = gbar::study::nuisance::truth_config(&config, &[0.015]).unwrap();
    (config, truth)
}

#[test]
fn a_truth_beyond_the_prior_is_flagged_and_a_prior_below_the_resolution_refused() {
    // Events of disks 5 mm higher analysed with a prior of 1 mm around the configured height:
    // the posterior of the height is cut at +3 σ, and the report says so.
    let (config, truth) = height_prior_and_a_truth_5_sigma_off();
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

#[test]
fn a_live_estimate_whose_events_contradict_the_prior_warns_every_monitor() {
    // A recording of a detector whose disks really are 5 mm higher than configured, replayed with
    // the configuration's prior of 1 mm on their height: the estimate flags the posterior cut at
    // the prior's limit, and a monitor that was not given the configuration says not to use the
    // interval.
    use crate::support::*;
    use std::process::Command;
    use std::time::Duration;
    let dir = tempfile::tempdir().unwrap();
    let p = prefix("nuisance_limit");
    let (config, truth) = height_prior_and_a_truth_5_sigma_off();
    let path = dir.path().join("nuisance.toml");
    std::fs::write(&path, config.to_toml_string()).unwrap();
    let truth_path = dir.path().join("truth.toml");
    std::fs::write(&truth_path, truth.to_toml_string()).unwrap();
    let csv = dir.path().join("recorded.csv");
    let o = Command::new(gbar_bin())
        .args(["simulate", "--config"])
        .arg(&truth_path)
        .args(["--atoms", "600", "--seed", "11", "--out"])
        .arg(&csv)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let est = Proc::start(dir.path(), "estimator", &mut iox2_estimator_cmd(&path, &p, "3"));
    let mut bare = Command::new(gbar_bin());
    bare.args(["monitor", "--plain", "--input", "iox2", "--iox2-prefix", &p]);
    let bare = Proc::start(dir.path(), "monitor_bare", &mut bare);
    let mut src = Command::new(gbar_bin());
    src.args(["source", "--config"])
        .arg(&path)
        .arg("--replay")
        .arg(&csv)
        .args([
            "--as-fast-as-possible",
            "--transport",
            "iox2",
            "--wait-for-readers",
            "1",
            "--wait-timeout",
            "30",
            "--iox2-prefix",
            &p,
        ]);
    Proc::start(dir.path(), "source", &mut src).finish(Duration::from_secs(90));
    let out = est.finish(Duration::from_secs(90));
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["nuisance"]["at_prior_limit"], true, "{v}");
    let (code, lines, err) = bare.finish_any(Duration::from_secs(60));
    assert_eq!(code, Some(0), "{err}");
    let warning = "a nuisance parameter's posterior is cut at its prior's limit: do not use the interval";
    let last = lines.lines().rev().find(|l| l.contains("68 %")).unwrap_or_default();
    assert!(last.contains(warning), "{lines}");
    // The monitor's last word, the line a shift copies into the logbook, keeps the warning.
    let exit_line = err
        .lines()
        .rev()
        .find(|l| l.contains("last estimate"))
        .unwrap_or_default();
    assert!(
        exit_line.contains(warning) && exit_line.contains("68 % [") && exit_line.contains("COMPLETE"),
        "{err}"
    );
}

#[test]
fn a_live_estimate_whose_nuisance_posterior_is_too_coarse_says_so() {
    // Two parameters on 7 × 7 nodes and 300 atoms: the events confine the disk radius to less than
    // a node, the posterior lies on about 1.4 nodes, and `gbar estimate` warns that the nodes are
    // too coarse. The live estimate carries the same flag (the monitor then warns).
    use gbar::live::estimator::LiveEstimator;
    use gbar::msg::Time;
    let config = Config::from_toml_str(
        &chamber_with(
            r#"nuisance = [{ key = "disks.height_m", sigma = 1e-3 }, { key = "disks.radius_m", sigma = 1e-3 }]"#,
        ),
        Origin::Inline,
    )
    .unwrap();
    let (events, _) = Simulator::from_config(&config).simulate(9, 300);
    let mut acc = Accumulator::from_config(&config);
    let mut live = LiveEstimator::new(&config, Some(1));
    for (i, e) in events.iter().enumerate() {
        acc.add(&e.event);
        live.on_event(&crate::support::message(1, i as u64, &e.event)).unwrap();
    }
    let s = acc.nuisance_summary().unwrap();
    assert!(s.is_coarse(), "effective nodes {}", s.effective_nodes);
    let m = live.estimate_msg(Time::default());
    assert_eq!(m.nuisance_count, 2);
    assert!(m.nuisance_coarse, "{m:?}");
    assert!(!m.nuisance_at_prior_limit, "{m:?}");
}
