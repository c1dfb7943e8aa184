//! The detector's response (`[detector]`): what it reports of each annihilation, against the
//! truth of the same atoms. The detector's draws come after the trajectory's in each atom's
//! stream, so a run with a resolution and one without share every trajectory: the difference of
//! each pair of events is the detector's error alone, and its distribution is known exactly.

use std::process::Command;

use gbar::config::{Config, Origin};
use gbar::event::{SimEvent, Surface};
use gbar::simulate::Simulator;

use crate::preset_path;
use crate::support::gbar_bin;

/// The preset `name` with `[detector]` added (`section` its body).
fn with_detector(name: &str, section: &str) -> Config {
    let text = std::fs::read_to_string(preset_path(name)).unwrap();
    Config::from_toml_str(&format!("{text}\n[detector]\n{section}\n"), Origin::Inline).unwrap_or_else(|e| panic!("{e}"))
}

fn events(config: &Config, seed: u64, atoms: u64) -> Vec<SimEvent> {
    Simulator::from_config(config).simulate(seed, atoms).0
}

/// Mean and variance of a sample.
fn moments(x: &[f64]) -> (f64, f64) {
    let n = x.len() as f64;
    let mean = x.iter().sum::<f64>() / n;
    (mean, x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0))
}

/// `x` is a sample of N(0, σ²): its mean, variance and the fraction within ±σ agree with it
/// within 4 standard errors (mean σ/√n, variance σ²√(2/(n−1)), fraction √(p(1−p)/n)).
fn assert_normal(what: &str, x: &[f64], sigma: f64) {
    let n = x.len() as f64;
    let (mean, var) = moments(x);
    assert!(
        mean.abs() < 4.0 * sigma / n.sqrt(),
        "{what}: mean {mean:e} for σ = {sigma:e}, n = {n}"
    );
    let rel = var / (sigma * sigma) - 1.0;
    assert!(
        rel.abs() < 4.0 * (2.0 / (n - 1.0)).sqrt(),
        "{what}: variance off by {rel:+.4} (n = {n})"
    );
    let p = 0.682_689_492_137_085_9;
    let within = x.iter().filter(|v| v.abs() <= sigma).count() as f64 / n;
    assert!(
        (within - p).abs() < 4.0 * (p * (1.0 - p) / n).sqrt(),
        "{what}: {within:.4} within ±σ"
    );
}

#[test]
fn a_perfect_detector_section_simulates_the_events_of_no_section_bit_for_bit() {
    let none = crate::preset("paper-chamber-qr.toml");
    let zero = with_detector(
        "paper-chamber-qr.toml",
        "position_resolution_m = 0.0\ntime_resolution_s = 0.0",
    );
    assert_eq!(events(&none, 5, 20_000), events(&zero, 5, 20_000));
    // The section is not written back when it is the perfect detector (the run's announced
    // configuration stays what it was).
    assert!(!toml::to_string(zero.raw()).unwrap().contains("[detector]"));
}

#[test]
fn the_detector_reports_each_point_along_its_surface_and_each_time_with_its_resolution() {
    // Walls only: the wall has no edge, so the position's error is the untruncated Gaussian.
    let (sx, st) = (2e-3, 0.4e-3);
    let truth = events(&crate::preset("paper-walls.toml"), 11, 30_000);
    let config = with_detector(
        "paper-walls.toml",
        &format!("position_resolution_m = {sx}\ntime_resolution_s = {st}"),
    );
    let seen = events(&config, 11, 30_000);
    assert_eq!(seen.len(), truth.len());
    let geo = Simulator::from_config(&config).model.geometry;
    let r = geo.chamber_radius_m;
    let (mut dz, mut darc, mut dt) = (Vec::new(), Vec::new(), Vec::new());
    for (s, t) in seen.iter().zip(&truth) {
        // The same atom: the truth a detector does not know is unchanged.
        assert_eq!(
            (s.event.event_id, s.event.surface, s.tof_s, s.reflections),
            (t.event.event_id, t.event.surface, t.tof_s, t.reflections)
        );
        assert!(geo.on_surface(s.event.surface, &s.event.position_m, 1e-12), "{s:?}");
        dt.push(s.event.t_s - t.event.t_s);
        if s.event.surface == Surface::Wall {
            let (p, q) = (s.event.position_m, t.event.position_m);
            dz.push(p.z - q.z);
            let dphi = (p.y.atan2(p.x) - q.y.atan2(q.x) + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                - std::f64::consts::PI;
            darc.push(r * dphi);
        }
    }
    assert!(dz.len() > 15_000, "{} wall events", dz.len());
    assert_normal("Δz on the wall", &dz, sx);
    assert_normal("R Δφ on the wall", &darc, sx);
    assert_normal("Δt", &dt, st);
    // The two coordinates' errors are independent: their correlation is 0 within 4/√n.
    let (n, (mz, vz), (ma, va)) = (dz.len() as f64, moments(&dz), moments(&darc));
    let cov = dz.iter().zip(&darc).map(|(a, b)| (a - mz) * (b - ma)).sum::<f64>() / (n - 1.0);
    assert!((cov / (vz * va).sqrt()).abs() < 4.0 / n.sqrt());
}

#[test]
fn points_near_an_edge_stay_on_their_surface_and_floor_points_move_in_x_and_y() {
    // A closed chamber (few atoms reach its floor and ceiling, most near their edge) and a
    // coarse resolution: points within a few σ of an edge are drawn again until they fall on
    // their surface.
    let sx = 5e-3;
    let truth = events(&crate::preset("paper-chamber.toml"), 12, 200_000);
    let config = with_detector("paper-chamber.toml", &format!("position_resolution_m = {sx}"));
    let seen = events(&config, 12, 200_000);
    let geo = Simulator::from_config(&config).model.geometry;
    let (mut dx, mut dy, mut floor_or_ceiling) = (Vec::new(), Vec::new(), 0);
    for (s, t) in seen.iter().zip(&truth) {
        let (p, q) = (s.event.position_m, t.event.position_m);
        assert!(geo.on_surface(s.event.surface, &p, 1e-12), "{s:?}");
        assert_eq!(s.event.t_s, t.event.t_s, "no time resolution: the time is the truth");
        match s.event.surface {
            Surface::Wall => assert!((geo.floor_z_m.unwrap()..=geo.ceiling_z_m.unwrap()).contains(&p.z)),
            Surface::Floor | Surface::Ceiling => {
                floor_or_ceiling += 1;
                assert_eq!(p.z, q.z);
                assert!(p.x.hypot(p.y) <= geo.chamber_radius_m);
                // Far from the edge the error is the untruncated Gaussian.
                if q.x.hypot(q.y) < geo.chamber_radius_m - 6.0 * sx {
                    dx.push(p.x - q.x);
                    dy.push(p.y - q.y);
                }
            }
            Surface::DiskUpper | Surface::DiskLower => {
                assert!(p.x.hypot(p.y) <= geo.disk_radius_m && p.z == q.z);
            }
        }
    }
    assert!(
        dx.len() > 1_000,
        "{} of {floor_or_ceiling} floor and ceiling events",
        dx.len()
    );
    assert_normal("Δx on the floor and ceiling", &dx, sx);
    assert_normal("Δy on the floor and ceiling", &dy, sx);
}

#[test]
fn a_bad_detector_section_is_refused_and_the_analyses_refuse_what_they_do_not_model() {
    let text = std::fs::read_to_string(preset_path("paper-walls.toml")).unwrap();
    for (section, why) in [
        ("position_resolution_m = -1e-3", "detector.position_resolution_m"),
        (
            "position_resolution_m = 0.03",
            "below a tenth of chamber.radius_m = 0.25",
        ),
        ("time_resolution_s = nan", "detector.time_resolution_s"),
        ("time_resolution_s = 2.0", "at most 1 s"),
        ("efficiency_walls = 0.9", "unknown field `efficiency_walls`"),
    ] {
        let e = Config::from_toml_str(&format!("{text}\n[detector]\n{section}\n"), Origin::Inline)
            .expect_err(section)
            .to_string();
        assert!(e.contains(why), "{section}: {e}");
    }
    // A position resolution is simulated and analysed; with quantum reflection it is not yet in
    // the likelihood (the reflected terms are not smoothed by it): said, exit code 2.
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("smeared.toml");
    std::fs::write(&config, format!("{text}\n[detector]\nposition_resolution_m = 1e-3\n")).unwrap();
    let qr_config = dir.path().join("smeared-qr.toml");
    std::fs::write(
        &qr_config,
        format!(
            "{}\n[detector]\nposition_resolution_m = 1e-3\n",
            text.replace("quantum_reflection = false", "quantum_reflection = true")
        ),
    )
    .unwrap();
    let csv = dir.path().join("run.csv");
    let sim = Command::new(gbar_bin())
        .args(["simulate", "--config"])
        .arg(&config)
        .args(["--atoms", "50", "--seed", "1", "--out"])
        .arg(&csv)
        .output()
        .unwrap();
    assert!(sim.status.success(), "{}", String::from_utf8_lossy(&sim.stderr));
    let o = Command::new(gbar_bin())
        .args(["estimate", "--config"])
        .arg(&config)
        .args(["--events", csv.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for args in [
        vec!["estimate", "--events", csv.to_str().unwrap()],
        vec!["fisher"],
        vec!["estimator", "--exit-when-idle", "1"],
    ] {
        let o = Command::new(gbar_bin())
            .arg(args[0])
            .arg("--config")
            .arg(&qr_config)
            .args(&args[1..])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(
            err.contains("detector.position_resolution_m") && err.contains("not yet with quantum reflection"),
            "{args:?}: {err}"
        );
    }
    // The time resolution is in the likelihood up to 3 τ (τ = 200 µs here).
    let estimate = |section: &str| {
        let config = dir.path().join("timed.toml");
        std::fs::write(&config, format!("{text}\n[detector]\n{section}\n")).unwrap();
        Command::new(gbar_bin())
            .args(["estimate", "--config"])
            .arg(&config)
            .arg("--events")
            .arg(&csv)
            .output()
            .unwrap()
    };
    let o = estimate("time_resolution_s = 1e-4");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = estimate("time_resolution_s = 7e-4");
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("up to 3 × source.tau_s = 600.0 µs"), "{err}");
}
