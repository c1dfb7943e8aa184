//! The `gbar` binary, run as a user would.

use std::process::Command;

use crate::preset_path;

fn gbar() -> Command {
    Command::new(env!("CARGO_BIN_EXE_gbar"))
}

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
