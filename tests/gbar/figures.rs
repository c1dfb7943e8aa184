//! The numbers behind the paper's figures (gbar::study::figures): what each figure must show, not
//! how it is drawn.

use gbar::config::CurrentMode;
use gbar::simulate::Model;
use gbar::study::figures::{ShadowZone, geometry_sketch, likelihood_samples, linspace, shadow_limits, shadow_zone};

use crate::support::preset;

/// Seed Fig. 4 at N = 10: the grid of the panel holds every draw's likelihood whole (before,
/// a fixed g0 ± 5 m/s² cut draws that still rose at 14.8 m/s²).
#[test]
fn every_likelihood_panel_shows_each_likelihood_whole() {
    let walls = preset("paper-walls.toml").variant(|r| r.source.tau_s = 500e-6).unwrap();
    // The paper's seed for this figure (2021 ^ 0x11) and two more.
    for seed in [2021 ^ 0x11, 7, 8] {
        let samples = likelihood_samples(&walls, CurrentMode::Fast, 10, 5, seed).unwrap();
        for (d, s) in samples.iter().enumerate() {
            let max = s.iter().map(|p| p.1).fold(0.0, f64::max);
            assert!(max > 0.0, "seed {seed} draw {d}: no likelihood");
            let (first, last) = (s[0].1, s[s.len() - 1].1);
            assert!(
                first <= 1e-3 * max && last <= 1e-3 * max,
                "seed {seed} draw {d}: ℓ at the ends {first}, {last} of max {max} on [{}, {}]",
                s[0].0,
                s[s.len() - 1].0
            );
            // The panel stays on positive g.
            assert!(s[0].0 > 0.0);
        }
    }
}

/// Seed Fig. 1: each drawn path starts at the source and ends on a surface of the chamber.
#[test]
fn the_geometry_sketch_draws_each_path_from_the_source_to_a_surface() {
    let model = Model::from_config(&preset("paper-chamber-qr.toml"));
    let geo = model.geometry;
    let sketch = geometry_sketch(&model, 200, 3);
    assert_eq!(sketch.paths.len(), 200);
    let mut on = [0usize; 3]; // wall, disk, floor or ceiling
    for p in &sketch.paths {
        assert_eq!(p[0], (0.0, 0.0));
        let (s, z) = *p.last().unwrap();
        let tol = 1e-9;
        if (s.abs() - geo.chamber_radius_m).abs() < tol {
            on[0] += 1;
        } else if (z.abs() - geo.disk_height_m).abs() < tol && s.abs() <= geo.disk_radius_m {
            on[1] += 1;
        } else if (z - geo.floor_z_m.unwrap()).abs() < tol || (z - geo.ceiling_z_m.unwrap()).abs() < tol {
            on[2] += 1;
        } else {
            panic!("a path ends at ({s}, {z}), on no surface");
        }
    }
    // About 56 % of the atoms reach the wall and 43 % a disk (the simulator's counts).
    assert!(on[0] > 80 && on[1] > 50, "{on:?}");
    let names: Vec<&str> = sketch.surfaces.iter().map(|s| s.0.as_str()).collect();
    for n in ["wall", "floor", "ceiling", "upper disk", "lower disk"] {
        assert!(names.contains(&n), "{names:?}");
    }
}

/// Seed Fig. 11's dotted lines: on each side of a limit point the shadow zone at g0 changes
/// between the shadow and an allowed zone.
#[test]
fn the_shadow_limits_lie_where_the_shadow_begins_or_ends() {
    let model = Model::from_config(&preset("paper-chamber-qr.toml"));
    let lines = shadow_limits(&model, &linspace(-0.3, 0.3, 301));
    assert!(lines.len() >= 2, "{} lines", lines.len());
    let mut checked = 0;
    for line in &lines {
        for &(t, z) in line {
            let before = shadow_zone(&model, z, t * (1.0 - 1e-6)) == ShadowZone::Shadow;
            let after = shadow_zone(&model, z, t * (1.0 + 1e-6)) == ShadowZone::Shadow;
            assert_ne!(before, after, "no shadow edge at t = {t} s, z = {z} m");
            checked += 1;
        }
    }
    // The upper edge reaches the wall below z ≈ +0.12 m, the lower below z ≈ −0.13 m: about
    // (0.42 + 0.17) / 0.6 of the 301 heights each have one point.
    assert!(checked > 250, "{checked}");
}
