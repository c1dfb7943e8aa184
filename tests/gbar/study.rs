//! `gbar study`: reproducibility, sharding and merging, the JSON keys, bad input.

use std::process::Command;

use crate::preset_path;
use crate::support::gbar;

/// The small study that the whole-run and sharded tests share.
const STUDY_ARGS: [&str; 10] = [
    "--atoms",
    "50,300",
    "--draws",
    "12",
    "--seed",
    "5",
    "--mode",
    "fast",
    "--fisher-atoms",
    "50000",
];

fn dispersion(extra: &[&str]) -> std::process::Output {
    let o = gbar()
        .args(extra)
        .args(["study", "dispersion", "--config"])
        .arg(preset_path("paper-walls.toml"))
        .args(STUDY_ARGS)
        .arg("--json")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    o
}

#[test]
fn a_study_is_reproducible_whatever_the_thread_count() {
    let one = dispersion(&["--threads", "1"]).stdout;
    let two = dispersion(&["--threads", "2"]).stdout;
    assert_eq!(String::from_utf8_lossy(&one), String::from_utf8_lossy(&two));
    let v: serde_json::Value = serde_json::from_slice(&one).unwrap();
    let rows = v["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 2);
    for key in [
        "atoms",
        "draws",
        "g_mean_m_s2",
        "g_std_m_s2",
        "rel_std_sqrt_n",
        "bias_m_s2",
        "kurtosis",
        "range95_m_s2",
        "crb_rel_sigma_sqrt_n",
        "minmax_rel_sigma_sqrt_n",
        "ci68_coverage",
    ] {
        assert!(rows[0].get(key).is_some(), "row lacks {key}: {}", rows[0]);
    }
    assert_eq!(rows[1]["atoms"], 300);
    assert_eq!(rows[1]["draws"], 12);
    // σ√N/g at N = 300 is of the order of the seed's (0.1 to 0.5).
    let r = rows[1]["rel_std_sqrt_n"].as_f64().unwrap();
    assert!(r > 0.05 && r < 0.6, "{r}");
}

#[test]
fn shards_merge_into_exactly_the_whole_study() {
    let whole: serde_json::Value = serde_json::from_slice(&dispersion(&[]).stdout).unwrap();
    let dir = tempfile::tempdir().unwrap();
    for k in 1..=3 {
        let o = gbar()
            .args(["study", "dispersion", "--config"])
            .arg(preset_path("paper-walls.toml"))
            .args(STUDY_ARGS)
            .args(["--shard", &format!("{k}/3"), "--out"])
            .arg(dir.path())
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let parts: Vec<_> = (1..=3)
        .map(|k| dir.path().join(format!("partial-{k}-of-3.json")))
        .collect();
    let merged_dir = dir.path().join("merged");
    let o = gbar()
        .args(["study", "merge"])
        .args(&parts)
        .arg("--json")
        .arg("--out")
        .arg(&merged_dir)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let merged: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(merged, whole, "merged shards differ from the whole study");
    assert!(merged_dir.join("dispersion.csv").exists() && merged_dir.join("dispersion.json").exists());

    // A missing shard is refused with a clear message.
    let o = gbar().args(["study", "merge"]).args(&parts[..2]).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("shards missing: [3] of 3"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

#[test]
fn a_study_with_a_bad_configuration_or_arguments_fails_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("bad.toml");
    std::fs::write(
        &cfg,
        std::fs::read_to_string(preset_path("paper-walls.toml"))
            .unwrap()
            .replace("tau_s = 200e-6", "tau_s = -1"),
    )
    .unwrap();
    let o = gbar()
        .args(["study", "dispersion", "--config"])
        .arg(&cfg)
        .args(["--atoms", "10", "--draws", "3", "--seed", "1"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("bad.toml") && e.contains("source.tau_s"), "{e}");
    let o = gbar()
        .args(["study", "dispersion", "--config"])
        .arg(preset_path("paper-walls.toml"))
        .args(["--atoms", "10", "--draws", "3", "--seed", "1", "--shard", "4/3"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("1 <= K <= N"));
}

#[test]
fn tau_and_qr_studies_report_their_rows() {
    let o = gbar()
        .args(["study", "tau", "--config"])
        .arg(preset_path("paper-walls.toml"))
        .args([
            "--atoms",
            "200",
            "--draws",
            "6",
            "--seed",
            "1",
            "--mode",
            "fast",
            "--fisher-atoms",
            "20000",
            "--taus",
            "1e-4,1e-3",
            "--json",
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let rows = v["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 2);
    assert_eq!(rows[1]["tau_s"], 1e-3);
    // The Cramér–Rao spread grows with τ (the edge information scales as 1/τ).
    assert!(
        rows[1]["crb_rel_sigma_sqrt_n"].as_f64().unwrap() > 1.5 * rows[0]["crb_rel_sigma_sqrt_n"].as_f64().unwrap()
    );

    let o = gbar()
        .args(["study", "qr", "--config"])
        .arg(preset_path("paper-chamber-qr.toml"))
        .args([
            "--atoms",
            "200",
            "--draws",
            "4",
            "--seed",
            "1",
            "--mode",
            "fast",
            "--fisher-atoms",
            "20000",
            "--fraction-atoms",
            "200000",
            "--json",
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let with = v["with_qr"]["chamber_fraction"].as_f64().unwrap();
    let without = v["without_qr"]["chamber_fraction"].as_f64().unwrap();
    // Seed, Section V: about 66 % with quantum reflection; reflections bring atoms back from the
    // disks, so more reach the chamber than without (59 %).
    assert!((with - 0.66).abs() < 0.01 && with > without + 0.03, "{with} {without}");
    assert_eq!(v["without_qr"]["chamber_reflected_fraction"], 0.0);
    assert_eq!(v["with_qr"]["rows"][0]["draws"], 4);
}

/// About 4.5 minutes on 2 cores: `cargo nextest run --run-ignored ignored-only paper_quick`.
#[test]
#[ignore = "slow: runs gbar study paper --quick"]
fn paper_quick_writes_every_figure_and_the_report() {
    let dir = tempfile::tempdir().unwrap();
    let o = gbar()
        .args(["study", "paper", "--quick", "--out"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for stem in [
        "fig01_geometry",
        "fig02_wall_current",
        "fig03_current_cut",
        "fig04_likelihood_n10",
        "fig04_likelihood_n10000",
        "fig05_sigma_vs_n_two_tau",
        "fig06_shadow_zones",
        "fig06b_shadow_zone_codes",
        "fig07_sigma_sqrt_n_vs_n",
        "figE1_mean_against_maximum",
        "fig08_histogram_n200",
        "fig08_histogram_n10000",
        "fig09_kurtosis_vs_n",
        "fig10_sigma_vs_tau",
        "fig11_qr_wall_current",
        "fig12_qr_likelihoods",
        "fig13_qr_histogram",
    ] {
        for ext in ["svg", "png", "csv"] {
            let f = dir.path().join(format!("{stem}.{ext}"));
            assert!(
                f.metadata().map(|m| m.len() > 100).unwrap_or(false),
                "missing or empty {}",
                f.display()
            );
        }
    }
    for f in ["section5_choices.csv", "section5_bias.csv"] {
        assert!(dir.path().join(f).exists(), "missing {f}");
    }
    let report = std::fs::read_to_string(dir.path().join("REPORT.md")).unwrap();
    assert!(
        report.contains("chamber fraction, with QR") && report.contains("| 10000 |"),
        "{report}"
    );
}

#[test]
fn paper_parts_run_alone_and_the_bias_part_pairs_the_same_draws() {
    let dir = tempfile::tempdir().unwrap();
    let o = gbar()
        .args(["study", "paper", "--quick", "--only", "nope", "--out"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("unknown part `nope`"));
    let o = gbar()
        .args(["study", "paper", "--quick", "--only", "qr-bias", "--out"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let report = std::fs::read_to_string(dir.path().join("REPORT.md")).unwrap();
    assert!(report.contains("Only the parts qr-bias were run"), "{report}");
    assert!(!report.contains("Section IV"), "{report}");
    // The reported draw-by-draw difference is the mean of the CSV's pairs (30 quick draws).
    let csv = std::fs::read_to_string(dir.path().join("section5_bias.csv")).unwrap();
    let pairs: Vec<(f64, f64)> = csv
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<f64> = l.split(',').map(|x| x.parse().unwrap()).collect();
            (f[1], f[2])
        })
        .collect();
    assert_eq!(pairs.len(), 30, "{csv}");
    // Only the events of multiply-reflected atoms differ, and not in every draw: the pairs are
    // the same draws. (A few multiply-reflected events can move ǧ by several σ: the finding
    // this part reports.)
    assert!(pairs.iter().any(|(a, b)| a != b), "{csv}");
    let close = pairs.iter().filter(|(a, b)| (a - b).abs() < 0.02).count();
    assert!(close > pairs.len() / 2, "{csv}");
    let mean = pairs.iter().map(|(a, b)| (a - b) / 9.81).sum::<f64>() / pairs.len() as f64;
    let line = report
        .lines()
        .find(|l| l.starts_with("| difference, draw by draw"))
        .unwrap_or_else(|| panic!("{report}"));
    assert!(line.contains(&format!("{:+.3} %", 100.0 * mean)), "{line} vs {mean}");
}

#[test]
fn ctrl_c_keeps_the_complete_draws() {
    let child = gbar()
        .args(["study", "dispersion", "--config"])
        .arg(preset_path("paper-walls.toml"))
        .args([
            "--atoms",
            "3000",
            "--draws",
            "100000",
            "--seed",
            "1",
            "--mode",
            "exact",
            "--fisher-atoms",
            "20000",
            "--json",
        ])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Let some draws complete (bounded wait), then interrupt as a terminal's Ctrl-C would.
    std::thread::sleep(std::time::Duration::from_millis(2500));
    let status = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stderr).contains("interrupted"));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["interrupted"], true);
    let done = v["rows"][0]["draws"].as_u64().unwrap();
    assert!((2..100_000).contains(&done), "{done} draws kept");
}

#[test]
fn the_error_of_sigma_follows_the_kurtosis_of_the_draws_and_coverage_has_binomial_errors() {
    // The Monte Carlo error of σ used the Gaussian formula σ/√(2(D − 1)), which understates it
    // by √((κ − 1)/2) when ǧ is heavy-tailed (κ ≈ 5.7 at small N). Laplace-distributed ǧ
    // (κ = 6): over 400 studies of D = 500 draws, the spread of the studies' σ must match the
    // mean reported error. The spread of 400 values has a relative error of about
    // 1/√(2·399)·√((κ_s − 1)/2) ≈ 4 %: 15 % allowed; the Gaussian formula is 37 % low.
    // The jackknife error of the kurtosis against the spread of the 400 kurtoses: 25 % allowed
    // (the jackknife of a fourth moment at D = 500 is itself biased by some 10 %).
    use gbar::study::{DrawResult, summarise};
    use rand::RngExt;
    let (studies, d) = (400u64, 500u64);
    let mut sds = Vec::new();
    let mut kurtoses = Vec::new();
    let mut reported_sd_se = Vec::new();
    let mut reported_k_se = Vec::new();
    for s in 0..studies {
        let mut rng = gbar::simulate::atom_rng(99, s);
        let draws: Vec<DrawResult> = (0..d)
            .map(|i| {
                let u: f64 = rng.random::<f64>() - 0.5;
                let x = -0.05 * u.signum() * (1.0 - 2.0 * u.abs()).ln();
                DrawResult {
                    atoms: 1000,
                    draw: i,
                    n_used: 600,
                    g_mean_m_s2: 9.81 + x,
                    g_std_m_s2: 0.05,
                    g_mle_m_s2: 9.81 + x,
                    ci68_covers: x.abs() < 0.05,
                    ci95_covers: x.abs() < 0.1,
                    truncated: false,
                }
            })
            .collect();
        let row = summarise(&draws, &[], 9.81, f64::NAN, f64::NAN)[0];
        let p = draws.iter().filter(|r| r.ci68_covers).count() as f64 / d as f64;
        assert!((row.ci68_coverage - p).abs() < 1e-15);
        assert!((row.ci68_coverage_se - (p * (1.0 - p) / d as f64).sqrt()).abs() < 1e-15);
        sds.push(row.g_std_m_s2);
        kurtoses.push(row.kurtosis);
        reported_sd_se.push(row.g_std_se_m_s2);
        reported_k_se.push(row.kurtosis_se);
    }
    let mean = |x: &[f64]| x.iter().sum::<f64>() / x.len() as f64;
    let spread = |x: &[f64]| {
        let m = mean(x);
        (x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (x.len() - 1) as f64).sqrt()
    };
    let (sd_spread, sd_se) = (spread(&sds), mean(&reported_sd_se));
    assert!(
        (sd_se / sd_spread - 1.0).abs() < 0.15,
        "error of σ: reported {sd_se:e}, spread of σ over the studies {sd_spread:e}"
    );
    let (k_spread, k_se) = (spread(&kurtoses), mean(&reported_k_se));
    assert!(
        (k_se / k_spread - 1.0).abs() < 0.25,
        "error of the kurtosis: reported {k_se}, spread over the studies {k_spread} (mean κ {})",
        mean(&kurtoses)
    );
}
