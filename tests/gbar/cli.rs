//! The `gbar` binary, run as a user would.

use std::process::Command;

use crate::preset_path;
use crate::support::gbar;

#[test]
fn simulate_writes_the_documented_header_and_summary() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("events.csv");
    let o = gbar()
        .args(["simulate", "--config"])
        .arg(preset_path("paper-chamber-qr.toml"))
        .args(["--atoms", "2000", "--seed", "42", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(&out).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("event_id,x_m,y_m,z_m,t_s,surface,tof_s,reflections"));
    assert_eq!(lines.count(), 2000);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        stderr.contains("seed 42") && stderr.contains("disk_upper") && stderr.contains("quantum-reflected"),
        "{stderr}"
    );
    // The reader takes the file back, every row.
    let reader = gbar::io::csv::EventReader::new(std::io::BufReader::new(std::fs::File::open(&out).unwrap())).unwrap();
    let rows: Vec<_> = reader.collect::<Result<_, _>>().unwrap();
    assert_eq!(rows.len(), 2000);
    assert_eq!(rows[7].1.event_id, 7);
}

#[test]
fn same_seed_gives_the_same_csv_with_one_and_two_threads() {
    let run = |threads: &str| {
        let o = gbar()
            .args(["--threads", threads, "simulate", "--config"])
            .arg(preset_path("paper-chamber-qr.toml"))
            .args(["--atoms", "70000", "--seed", "7", "--out", "-"])
            .output()
            .unwrap();
        assert!(o.status.success());
        o.stdout
    };
    let one = run("1");
    let two = run("2");
    assert!(one.len() > 70000 * 50);
    assert!(one == two, "outputs differ between 1 and 2 threads");
}

#[test]
fn g_override_is_applied_and_negative_values_accepted() {
    let o = gbar()
        .args(["simulate", "--config"])
        .arg(preset_path("paper-chamber.toml"))
        .args(["--atoms", "1000", "--seed", "1", "--g", "-9.81", "--out", "-"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stderr).contains("g = -9.81"));
    assert!(String::from_utf8_lossy(&o.stdout).contains("ceiling"));
}

#[test]
fn a_bad_configuration_exits_2_names_file_and_key_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("broken.toml");
    let text = std::fs::read_to_string(preset_path("paper-walls.toml"))
        .unwrap()
        .replace("radius_m = 0.02", "radius_m = 0.5");
    std::fs::write(&cfg, text).unwrap();
    let out = dir.path().join("never.csv");
    let o = gbar()
        .args(["simulate", "--config"])
        .arg(&cfg)
        .args(["--atoms", "10", "--seed", "1", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        stderr.contains("broken.toml") && stderr.contains("disks.radius_m"),
        "{stderr}"
    );
    assert!(!out.exists(), "nothing may be written for a refused configuration");

    // A missing file is refused the same way.
    let o = gbar()
        .args([
            "simulate",
            "--config",
            "/nonexistent/x.toml",
            "--atoms",
            "1",
            "--seed",
            "1",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("/nonexistent/x.toml"));
}

#[test]
fn estimate_prints_the_documented_json_and_reports_bad_rows() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("events.csv");
    let o = gbar()
        .args(["simulate", "--config"])
        .arg(preset_path("paper-walls.toml"))
        .args(["--atoms", "1000", "--seed", "3", "--out"])
        .arg(&csv)
        .output()
        .unwrap();
    assert!(o.status.success());
    // Append three bad rows: an unknown surface, a point off the wall, a negative time.
    let mut text = std::fs::read_to_string(&csv).unwrap();
    text += "1000,0.25,0,0,0.2,roof,0.2,0\n1001,0.1,0,0,0.2,wall,0.2,0\n1002,0.25,0,-0.05,-1,wall,0.1,0\n";
    std::fs::write(&csv, text).unwrap();
    let o = gbar()
        .args(["estimate", "--config"])
        .arg(preset_path("paper-walls.toml"))
        .arg("--events")
        .arg(&csv)
        .args(["--mode", "fast", "--json"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    for key in [
        "n_events",
        "n_used",
        "n_rejected",
        "g_mean_m_s2",
        "g_std_m_s2",
        "g_mle_m_s2",
        "ci68_m_s2",
        "ci95_m_s2",
        "grid",
        "mode",
    ] {
        assert!(v.get(key).is_some(), "missing {key} in {v}");
    }
    assert_eq!(v["n_events"], 1003);
    assert_eq!(v["n_rejected"], 3);
    assert_eq!(v["mode"], "fast");
    assert_eq!(v["grid"]["points"], 601);
    let g = v["g_mean_m_s2"].as_f64().unwrap();
    let s = v["g_std_m_s2"].as_f64().unwrap();
    assert!((g - 9.81).abs() < 5.0 * s, "{v}");
    let ci = v["ci68_m_s2"].as_array().unwrap();
    assert!(ci[0].as_f64().unwrap() < g && g < ci[1].as_f64().unwrap());
    let stderr = String::from_utf8_lossy(&o.stderr);
    for line in ["line 1002", "line 1003", "line 1004"] {
        assert!(stderr.contains(line), "{line} not reported: {stderr}");
    }
    assert!(
        stderr.contains("roof") && stderr.contains("declared surface") && stderr.contains("not > 0"),
        "{stderr}"
    );
}

#[test]
fn estimate_accepts_detector_files_without_truth_columns() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("detector.csv");
    std::fs::write(&csv, "surface,t_s,z_m,y_m,x_m,event_id,detector_channel\nwall,0.17,-0.05,0,0.25,0,7\ndisk_upper,0.01,0.01,0.001,0.001,1,3\n").unwrap();
    let o = gbar()
        .args(["estimate", "--config"])
        .arg(preset_path("paper-walls.toml"))
        .arg("--events")
        .arg(&csv)
        .arg("--json")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["n_used"], 1);
    assert_eq!(v["n_disk"], 1);
}

#[test]
fn fisher_reports_the_cramer_rao_bound_with_and_without_disks() {
    let o = gbar()
        .args(["fisher", "--config"])
        .arg(preset_path("paper-walls.toml"))
        .args(["--atoms", "100000", "--seed", "2", "--mode", "fast", "--json"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let with = v["with_disks"]["crb_rel_sigma_sqrt_n"].as_f64().unwrap();
    let without = v["no_disks"]["crb_rel_sigma_sqrt_n"].as_f64().unwrap();
    assert_eq!(v["crb_rel_sigma_sqrt_n"].as_f64().unwrap(), with);
    assert!(with > 0.0 && with < 0.5 * without, "{v}");
    for key in [
        "fisher_per_atom",
        "fisher_per_atom_se",
        "edge_term_i2",
        "f_mm",
        "minmax_rel_sigma_times_n",
        "n_star",
    ] {
        assert!(v["with_disks"][key].as_f64().is_some(), "{key} in {v}");
    }
}

#[test]
fn an_offline_command_piped_into_head_ends_quietly() {
    // Found: `gbar estimate … | head -3` panicked ("failed printing to stdout: Broken pipe")
    // with a backtrace on stderr. Filters end as `cat` does when the reader goes: by SIGPIPE,
    // silently. 200 000 events are far more than the pipe's buffer holds.
    let o = Command::new("bash")
        .arg("-c")
        .arg(format!(
            "\"$0\" simulate --config {} --atoms 200000 --seed 1 --out - | head -2 >/dev/null; echo \"status ${{PIPESTATUS[0]}}\" >&2",
            preset_path("paper-walls.toml").display()
        ))
        .arg(env!("CARGO_BIN_EXE_gbar"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!err.contains("panicked") && !err.contains("Broken pipe"), "{err}");
    assert!(err.contains("status 141") || err.contains("status 0"), "{err}");
}
