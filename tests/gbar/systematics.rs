//! `gbar study systematics` and `gbar study resolution`: the bias per unit of a model parameter
//! from paired draws against an independent pair of studies, and what the detector's resolution
//! does to the information on g.

use gbar::config::CurrentMode;
use gbar::fisher::fisher;
use gbar::simulate::Model;
use gbar::study::resolution::{Setting, edge_gain, with_resolution, without_disks};
use gbar::study::systematics::{Analysis, derivative, parameter, unpaired_derivative};

use crate::support::gbar;

#[test]
fn each_paired_derivative_agrees_with_an_independent_pair_of_studies() {
    // paper-chamber (fast mode), N = 1000, 40 and 80 draws. The paired derivative (the same atoms at
    // θ ± δθ) and the unpaired one (two studies with different atoms) estimate the same finite
    // difference: they agree within 3 standard errors of their difference. The steps are large
    // enough for the unpaired difference itself to be resolved (more than 4 of its standard
    // errors), so that a wrong paired derivative (a sign, a factor 2) fails.
    let config = crate::preset("paper-chamber.toml");
    let analysis = Analysis::new(&config, CurrentMode::Fast);
    for (key, step, draws) in [
        ("disks.radius_m", 2e-3, 40),
        ("disks.height_m", 1e-3, 80),
        // The source's height against the disks' mid-plane: the shadow edges on the wall move
        // by about (1 − R_c/R_d) δz, both the same way.
        ("source.offset_z_m", 5e-4, 40),
    ] {
        let p = parameter(key).unwrap().with_step(step);
        let d = derivative(&analysis, &p, 1000, draws, 31).unwrap();
        let (u, use_) = unpaired_derivative(&analysis, &p, 1000, draws, 32).unwrap();
        eprintln!(
            "{key}: paired {:+.4e} ± {:.2e}, unpaired {u:+.4e} ± {use_:.2e}; σ(ǧ) {:.4}, tolerances {:.3e} / {:.3e}",
            d.dg_dtheta, d.dg_dtheta_se, d.g_std_m_s2, d.tolerance_0p1_percent, d.tolerance_0p1_sigma
        );
        assert_eq!(d.draws, draws);
        assert!(
            (d.dg_dtheta - u).abs() < 3.0 * (d.dg_dtheta_se.powi(2) + use_.powi(2)).sqrt(),
            "{key}: paired {d:?}, unpaired {u} ± {use_}"
        );
        assert!(u.abs() > 4.0 * use_, "{key}: the effect is not resolved: {u} ± {use_}");
        // The tolerances follow from the derivative.
        let upper = d.dg_dtheta.abs() + 2.0 * d.dg_dtheta_se;
        assert!((d.tolerance_0p1_percent - 1e-3 * 9.81 / upper).abs() < 1e-9 * d.tolerance_0p1_percent);
    }
}

#[test]
fn a_source_offset_across_the_axis_biases_g_evenly_and_the_study_measures_its_curvature() {
    // Mirrored in x, the chamber, the disks and the p-wave recoil are the same experiment: events
    // from a source at x = +δ and at x = −δ give the same ǧ on average, so dǧ/dx vanishes at the
    // axis whatever the bias. The study measures the bias on one side, b(δ) = ǧ(δ) − ǧ(0) from
    // the same atoms, as the curvature b/δ²; its unpaired check (other atoms) agrees. A step of
    // 2 mm, 60 draws of N = 1000: the one-sided bias is resolved, the central difference is not.
    use gbar::study::systematics::{estimates, shifted};
    let config = crate::preset("paper-chamber.toml");
    let analysis = Analysis::new(&config, CurrentMode::Fast);
    let p = parameter("source.offset_x_m").unwrap().with_step(2e-3);
    assert!(p.symmetric && p.simulated_only);
    let d = derivative(&analysis, &p, 1000, 60, 41).unwrap();
    let (u, use_) = unpaired_derivative(&analysis, &p, 1000, 60, 42).unwrap();
    let plus = estimates(&shifted(&config, &p, 2e-3).unwrap(), &analysis, 1000, 60, 41);
    let minus = estimates(&shifted(&config, &p, -2e-3).unwrap(), &analysis, 1000, 60, 41);
    let central: Vec<f64> = plus
        .iter()
        .zip(&minus)
        .filter_map(|(a, b)| Some((*a)? - (*b)?))
        .collect();
    let n = central.len() as f64;
    let mean = central.iter().sum::<f64>() / n;
    let se = (central.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0) / n).sqrt();
    eprintln!(
        "offset x ± 2 mm: curvature {:+.4e} ± {:.2e} m/s² per m² (unpaired {u:+.4e} ± {use_:.2e}); central difference {mean:+.5} ± {se:.5} m/s²",
        d.dg_dtheta, d.dg_dtheta_se
    );
    assert!(d.even);
    assert!(
        mean.abs() < 3.0 * se,
        "the central difference should vanish: {mean} ± {se}"
    );
    assert!(
        d.dg_dtheta.abs() > 3.0 * d.dg_dtheta_se,
        "the one-sided bias is resolved: {d:?}"
    );
    assert!(
        (d.dg_dtheta - u).abs() < 3.0 * (d.dg_dtheta_se.powi(2) + use_.powi(2)).sqrt(),
        "paired {d:?}, unpaired {u} ± {use_}"
    );
    // The tolerance of an even bias: |c| δ² below the bound.
    let upper = d.dg_dtheta.abs() + 2.0 * d.dg_dtheta_se;
    assert!((d.tolerance_0p1_percent - (1e-3 * 9.81 / upper).sqrt()).abs() < 1e-9 * d.tolerance_0p1_percent);
}

#[test]
fn a_resolution_costs_information_and_blurs_the_edges_gain() {
    // The Cramér–Rao bound can only grow when the detector adds noise (a reported point is the
    // true one plus an independent error: the information on g cannot increase). paper-chamber,
    // fast mode, 60 000 atoms: each bound to about 3 %. (The edges' gain G is printed: the bound
    // without disks comes from the few slowest atoms and has a 20 % error at this size.)
    let config = crate::preset("paper-chamber.toml");
    let bound = |s: Setting| {
        let cfg = with_resolution(&config, s).unwrap();
        let with = fisher(&Model::from_config(&cfg), CurrentMode::Fast, 60_000, 3);
        let bare = fisher(
            &Model::from_config(&without_disks(&cfg).unwrap()),
            CurrentMode::Fast,
            60_000,
            3,
        );
        (with, edge_gain(&with, &bare))
    };
    let (perfect, (g0, g0_se)) = bound(Setting {
        position_resolution_m: 0.0,
        time_resolution_s: 0.0,
    });
    for s in [
        Setting {
            position_resolution_m: 3e-3,
            time_resolution_s: 0.0,
        },
        Setting {
            position_resolution_m: 0.0,
            time_resolution_s: 1e-3,
        },
    ] {
        let (r, (g, g_se)) = bound(s);
        eprintln!(
            "{s:?}: CRB {:.4} ± {:.4} (perfect {:.4} ± {:.4}), G {g:.3} ± {g_se:.3} (perfect {g0:.3} ± {g0_se:.3})",
            r.crb_rel_sigma_sqrt_n,
            r.crb_rel_sigma_sqrt_n_se,
            perfect.crb_rel_sigma_sqrt_n,
            perfect.crb_rel_sigma_sqrt_n_se
        );
        let se = (r.crb_rel_sigma_sqrt_n_se.powi(2) + perfect.crb_rel_sigma_sqrt_n_se.powi(2)).sqrt();
        assert!(
            r.crb_rel_sigma_sqrt_n > perfect.crb_rel_sigma_sqrt_n + 3.0 * se,
            "{s:?}: the bound did not grow"
        );
    }
}

#[test]
fn the_studies_run_from_the_command_line_and_refuse_what_they_cannot_run() {
    let dir = tempfile::tempdir().unwrap();
    let chamber = crate::preset_path("paper-chamber.toml");
    let walls = crate::preset_path("paper-walls.toml");
    let o = gbar()
        .args(["study", "systematics", "--config"])
        .arg(&chamber)
        .args([
            "--parameters",
            "source.tau_s",
            "--atoms",
            "200",
            "--draws",
            "4",
            "--seed",
            "1",
            "--json",
            "--mode",
            "fast",
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let row = &v["rows"][0];
    assert_eq!(row["key"], "source.tau_s", "{v}");
    assert_eq!(row["atoms"], 200);
    for k in [
        "dg_dtheta",
        "dg_dtheta_se",
        "tolerance_0p1_percent",
        "tolerance_0p1_sigma",
    ] {
        assert!(row[k].as_f64().is_some_and(f64::is_finite), "{k}: {row}");
    }
    for (config, params, why) in [
        (&chamber, "source.tau", "unknown parameter `source.tau`"),
        (&walls, "chamber.floor_z_m", "has no chamber.floor_z_m"),
    ] {
        let o = gbar()
            .args(["study", "systematics", "--config"])
            .arg(config)
            .args(["--parameters", params, "--atoms", "100", "--draws", "2", "--seed", "1"])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{err}");
        assert!(err.contains(why), "{err}");
    }
    let o = gbar()
        .args(["study", "resolution", "--config"])
        .arg(&chamber)
        .args([
            "--atoms",
            "100",
            "--draws",
            "3",
            "--seed",
            "1",
            "--mode",
            "fast",
            "--fisher-atoms",
            "4000",
            "--position-resolutions",
            "1e-3",
            "--time-resolutions",
            "2e-4",
            "--json",
            "--out",
        ])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let rows = v["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 3, "perfect, σ_x, σ_t: {v}");
    assert_eq!(rows[1]["position_resolution_m"], 1e-3);
    assert_eq!(rows[2]["time_resolution_s"], 2e-4);
    for r in rows {
        assert!(r["edge_gain"].as_f64().is_some_and(|g| g > 0.0), "{r}");
    }
    assert!(dir.path().join("resolution.json").exists());
    // Beyond what the likelihood models (σ_t ≤ 3 τ = 1.5 ms here): refused before anything runs.
    let o = gbar()
        .args(["study", "resolution", "--config"])
        .arg(&chamber)
        .args([
            "--atoms",
            "100",
            "--draws",
            "3",
            "--seed",
            "1",
            "--time-resolutions",
            "2e-3",
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("detector.time_resolution_s") && err.contains("σ_t = 0.002 s"),
        "{err}"
    );
}
