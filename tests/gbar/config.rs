//! Configuration parsing and validation.

use gbar::config::{Config, ConfigError, Origin};

use crate::{preset, preset_path};

const GOOD: &str = r#"
[chamber]
radius_m = 0.25
floor_z_m = -0.30
ceiling_z_m = 0.30
[disks]
radius_m = 0.02
height_m = 0.01
[source]
trap_frequency_hz = 1.0e6
excess_energy_ueV = 30.0
polarisation = "horizontal"
tau_s = 200e-6
[physics]
g_m_s2 = 9.81
quantum_reflection = false
"#;

fn error_of(text: &str) -> ConfigError {
    Config::from_toml_str(text, Origin::File("bad.toml".into())).expect_err("must be refused")
}

#[test]
fn presets_load_and_round_trip() {
    for name in ["paper-walls.toml", "paper-chamber.toml", "paper-chamber-qr.toml"] {
        let c = preset(name);
        let again = Config::from_toml_str(&c.to_toml_string(), Origin::Inline).unwrap();
        assert_eq!(c.raw(), again.raw(), "{name}");
    }
    let walls = preset("paper-walls.toml");
    assert_eq!(walls.chamber().floor_z_m(), None);
    assert_eq!(walls.source().tau_s(), 200e-6);
    let qr = preset("paper-chamber-qr.toml");
    assert!(qr.physics().quantum_reflection());
    assert_eq!(qr.chamber().ceiling_z_m(), Some(0.30));
    assert!(preset_path("paper-chamber.toml").exists());
}

#[test]
fn the_good_example_is_accepted() {
    let c = Config::from_toml_str(GOOD, Origin::Inline).unwrap();
    assert!((c.source().excess_energy_j() - 30e-6 * 1.602176634e-19).abs() < 1e-36);
    assert!(c.source().is_isotropic());
}

#[test]
fn bad_values_are_refused_with_file_and_key() {
    let cases: &[(&str, &str, &str)] = &[
        ("radius_m = 0.25\nfloor", "radius_m = -0.25\nfloor", "chamber.radius_m"),
        ("[disks]\nradius_m = 0.02", "[disks]\nradius_m = 0.3", "disks.radius_m"),
        ("floor_z_m = -0.30", "floor_z_m = 0.10", "chamber.floor_z_m"),
        ("floor_z_m = -0.30", "floor_z_m = -0.005", "chamber.floor_z_m"),
        ("ceiling_z_m = 0.30", "ceiling_z_m = -0.1", "chamber.ceiling_z_m"),
        ("tau_s = 200e-6", "tau_s = -1e-6", "source.tau_s"),
        (
            "trap_frequency_hz = 1.0e6",
            "trap_frequency_hz = 0.0",
            "source.trap_frequency_hz",
        ),
        (
            "excess_energy_ueV = 30.0",
            "excess_energy_ueV = -1.0",
            "source.excess_energy_ueV",
        ),
        ("g_m_s2 = 9.81", "g_m_s2 = nan", "physics.g_m_s2"),
        ("height_m = 0.01", "height_m = 0.0", "disks.height_m"),
    ];
    for (from, to, key) in cases {
        assert!(GOOD.contains(from), "test case {from}");
        let text = GOOD.replacen(from, to, 1);
        let e = error_of(&text);
        let msg = e.to_string();
        assert!(matches!(e, ConfigError::Invalid { .. }), "{msg}");
        assert!(msg.contains("bad.toml") && msg.contains(key), "{key}: {msg}");
    }
}

#[test]
fn unknown_keys_wrong_types_and_bad_names_are_refused() {
    let cases: &[(&str, &str, &str)] = &[
        ("tau_s = 200e-6", "tau_s = 200e-6\ntau_ms = 0.2", "tau_ms"),
        ("tau_s = 200e-6", "tau_s = \"fast\"", "tau_s"),
        (
            "polarisation = \"horizontal\"",
            "polarisation = \"diagonal\"",
            "polarisation",
        ),
        ("[physics]", "[physic]", "physic"),
    ];
    for (from, to, key) in cases {
        let e = error_of(&GOOD.replacen(from, to, 1));
        let msg = e.to_string();
        assert!(matches!(e, ConfigError::Parse { .. }), "{msg}");
        assert!(msg.contains("bad.toml") && msg.contains(key), "{key}: {msg}");
    }
    // Both trap-frequency forms at once.
    let e = error_of(&GOOD.replacen(
        "trap_frequency_hz = 1.0e6",
        "trap_frequency_hz = 1.0e6\ntrap_frequencies_hz = [1e6, 1e6, 2e6]",
        1,
    ));
    assert!(e.to_string().contains("trap_frequencies_hz"));
}

#[test]
fn an_unknown_key_is_refused_with_the_whole_list_of_valid_keys() {
    // Found: each line of toml's message was cut to 80 characters, the list of valid keys with
    // it ("expected one of `g_min_m_s2`, `g_max_m_s2`, `grid_poi… (230 bytes)"). The list is
    // our own and bounded: whole. A long unknown key is still cut.
    let e = error_of(&format!("{GOOD}[estimator]\nbogus_key = 3\n")).to_string();
    for key in [
        "bogus_key",
        "g_min_m_s2",
        "grid_points",
        "adaptive",
        "g_limits_m_s2",
        "mode",
    ] {
        assert!(e.contains(&format!("`{key}`")), "{key} missing from: {e}");
    }
    assert!(!e.contains('…'), "{e}");
    let long = "k".repeat(5000);
    let e = error_of(&format!("{GOOD}[estimator]\n{long} = 3\n")).to_string();
    assert!(e.len() < 2000 && e.contains("`grid_points`"), "{e}");
}

#[test]
fn per_axis_trap_frequencies_are_accepted() {
    let c = Config::from_toml_str(
        &GOOD.replacen("trap_frequency_hz = 1.0e6", "trap_frequencies_hz = [1e6, 1e6, 2e6]", 1),
        Origin::Inline,
    )
    .unwrap();
    assert!(!c.source().is_isotropic());
    assert_eq!(c.source().trap_frequencies_hz(), [1e6, 1e6, 2e6]);
}

#[test]
fn estimator_keys_are_validated() {
    for (section, key) in [
        ("g_min_m_s2 = 10.0\ng_max_m_s2 = 9.0", "estimator.g_max_m_s2"),
        ("grid_points = 1", "estimator.grid_points"),
        // Found by an adversarial run: an adaptive grid of 10 points narrowed to a few points
        // across ±9 σ and published ǧ ± 0.0002 with an interval three times too wide.
        ("grid_points = 10", "estimator.grid_points"),
        // Extra elements were ignored.
        ("g_limits_m_s2 = [5.0, 20.0, 6.0]", "estimator.g_limits_m_s2"),
        ("g_limits_m_s2 = [5.0]", "estimator.g_limits_m_s2"),
        ("background_per_m2_s = -1.0", "estimator.background_per_m2_s"),
        (
            "multiple_reflection_density_per_m2_s = -1.0",
            "estimator.multiple_reflection_density_per_m2_s",
        ),
    ] {
        let msg = error_of(&format!("{GOOD}\n[estimator]\n{section}\n")).to_string();
        assert!(msg.contains(key) && msg.contains("bad.toml"), "{key}: {msg}");
    }
    // A coarse fixed grid stays allowed (it flags what it cuts).
    Config::from_toml_str(
        &format!("{GOOD}\n[estimator]\nadaptive = false\ngrid_points = 10\n"),
        Origin::Inline,
    )
    .unwrap();
    let with_qr = GOOD.replacen("quantum_reflection = false", "quantum_reflection = true", 1);
    let msg = error_of(&format!("{with_qr}\n[estimator]\ndisk_count_term = true\n")).to_string();
    assert!(msg.contains("estimator.disk_count_term"), "{msg}");
}

#[test]
fn a_neutral_source_offset_or_tilt_written_out_is_the_same_experiment_and_three_means_three() {
    // `offset_m = [0, 0, 0]` and `polarisation_tilt_deg = 0` are the absent keys: the same text,
    // so that a source and an estimator agree on the run and shards merge (an adversarial run saw
    // every event refused as another experiment's). An array of 4 (or 2) numbers is refused.
    let plain = Config::from_toml_str(GOOD, Origin::Inline).unwrap();
    let with_source = |lines: &str| GOOD.replace("tau_s = 200e-6\n", &format!("tau_s = 200e-6\n{lines}\n"));
    for lines in [
        "offset_m = [0.0, 0.0, 0.0]",
        "offset_m = [-0.0, 0, 0]",
        "polarisation_tilt_deg = 0.0",
        "offset_m = [0.0, 0.0, 0.0]\npolarisation_tilt_deg = -0.0",
    ] {
        let c = Config::from_toml_str(&with_source(lines), Origin::Inline).unwrap();
        assert_eq!(c.analysis_toml_string(), plain.analysis_toml_string(), "{lines}");
        assert!(c.check_analysable().is_ok(), "{lines}");
    }
    for (lines, n) in [
        ("offset_m = [0.0, 0.0, 0.0, 5.0]", 4),
        ("offset_m = [0.0, 0.001]", 2),
        ("trap_frequencies_hz = [1e6, 1e6, 1e6, 1e6]", 4),
    ] {
        // Per-axis frequencies replace the isotropic one.
        let mut text = with_source(lines);
        if lines.starts_with("trap") {
            text = text.replace("trap_frequency_hz = 1.0e6\n", "");
        }
        let e = error_of(&text).to_string();
        assert!(
            e.contains(&format!("expected an array of 3 numbers (x, y, z), not {n}")),
            "{lines}: {e}"
        );
    }
    // The refusal of an offset by the analyses shows the whole offset.
    let moved = Config::from_toml_str(&with_source("offset_m = [0.001, 0.002, -0.003]"), Origin::Inline).unwrap();
    let e = moved.check_analysable().unwrap_err().to_string();
    assert!(e.contains("[1e-3, 2e-3, -3e-3]"), "{e}");
}
