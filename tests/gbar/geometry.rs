//! First hits of ballistic paths against brute-force small-step integration.

use gbar::event::Surface;
use gbar::physics::geometry::{Face, Geometry, Vec3};
use gbar::physics::reflection::specular;
use gbar::simulate::atom_rng;
use rand::RngExt;

fn chamber_geometry(closed: bool) -> Geometry {
    Geometry {
        chamber_radius_m: 0.25,
        floor_z_m: closed.then_some(-0.30),
        ceiling_z_m: closed.then_some(0.30),
        disk_radius_m: 0.02,
        disk_height_m: 0.01,
    }
}

/// Step the path with velocity Verlet (exact for a constant acceleration up to rounding) and report
/// the first step whose end lies beyond a surface: (time at the end of the step, surface).
/// Also returns the radius at which a disk plane was crossed, to recognise grazing paths.
fn brute_force(geom: &Geometry, p0: &Vec3, v0: &Vec3, g: f64, dt: f64, t_max: f64) -> Option<(f64, Surface, f64)> {
    let (mut p, mut v) = (*p0, *v0);
    let a = Vec3::new(0.0, 0.0, -g);
    let mut t = 0.0;
    while t < t_max {
        let q = p + v * dt + a * (0.5 * dt * dt);
        let w = v + a * dt;
        t += dt;
        if q.xy().norm() > geom.chamber_radius_m {
            return Some((t, Surface::Wall, 0.0));
        }
        if geom.floor_z_m.is_some_and(|f| q.z < f) {
            return Some((t, Surface::Floor, 0.0));
        }
        if geom.ceiling_z_m.is_some_and(|c| q.z > c) {
            return Some((t, Surface::Ceiling, 0.0));
        }
        for (disk, h) in [
            (Surface::DiskUpper, geom.disk_height_m),
            (Surface::DiskLower, -geom.disk_height_m),
        ] {
            if (p.z - h) * (q.z - h) < 0.0 || (q.z == h && p.z != h) {
                let f = (h - p.z) / (q.z - p.z);
                let rho = (p + (q - p) * f).xy().norm();
                if rho <= geom.disk_radius_m {
                    return Some((t, disk, rho));
                }
            }
        }
        p = q;
        v = w;
    }
    None
}

/// Random paths from the source and, after a specular bounce at each exact hit, from the surface
/// they were reflected on: the exact first hit must agree with the stepped one to one step.
fn check_paths(geom: &Geometry, g: f64, seed: u64) {
    let dt = 1e-5;
    let (mut compared, mut grazing) = (0usize, 0usize);
    for i in 0..150u64 {
        let mut rng = atom_rng(seed, i);
        let mut p = if i % 3 == 0 {
            Vec3::zeros()
        } else {
            // A point inside the chamber, away from the disk planes.
            let r = 0.2 * rng.random::<f64>().sqrt();
            let phi = 2.0 * std::f64::consts::PI * rng.random::<f64>();
            Vec3::new(
                r * phi.cos(),
                r * phi.sin(),
                if geom.floor_z_m.is_some() {
                    -0.25 + 0.5 * rng.random::<f64>()
                } else {
                    -0.2 + 0.4 * rng.random::<f64>()
                },
            )
        };
        let mut v = Vec3::new(
            rng.random::<f64>() * 6.0 - 3.0,
            rng.random::<f64>() * 6.0 - 3.0,
            rng.random::<f64>() * 6.0 - 3.0,
        );
        let mut leaving: Option<Face> = None;
        for _leg in 0..3 {
            let exact = geom.first_hit(&p, &v, g, leaving);
            let brute = brute_force(geom, &p, &v, g, dt, 3.0);
            match (exact, brute) {
                (None, None) => break,
                (Some(h), Some((tb, sb, rho))) => {
                    let near_rim = sb.code() >= 3 && (rho - geom.disk_radius_m).abs() < 4.0 * v.xy().norm() * dt;
                    if h.face.surface() != sb || (h.dt_s - tb).abs() > dt * (1.0 + 1e-9) {
                        assert!(
                            near_rim || h.dt_s > 2.99,
                            "path {i} (g = {g}): exact {:?} at {} s, stepped {sb:?} at {tb} s",
                            h.face,
                            h.dt_s
                        );
                        grazing += 1;
                        break;
                    }
                    compared += 1;
                    assert!(
                        geom.on_surface(h.face.surface(), &h.position, 1e-12),
                        "hit point off its surface: {:?}",
                        h.position
                    );
                    assert!(h.velocity.dot(&h.normal) > 0.0, "normal must point into the surface");
                    p = h.position;
                    v = specular(&h.velocity, &h.normal);
                    leaving = Some(h.face);
                }
                (Some(h), None) => assert!(
                    h.dt_s > 2.99,
                    "path {i}: exact hit {:?} at {} s missed by stepping",
                    h.face,
                    h.dt_s
                ),
                (None, Some((tb, sb, _))) => {
                    panic!("path {i} (g = {g}): stepping hits {sb:?} at {tb} s, exact solver finds none")
                }
            }
        }
    }
    assert!(compared > 250, "only {compared} legs compared");
    assert!(grazing * 50 < compared, "{grazing} grazing paths out of {compared}");
}

#[test]
fn first_hit_matches_stepping_for_positive_g() {
    check_paths(&chamber_geometry(true), 9.81, 1);
    check_paths(&chamber_geometry(false), 9.81, 2);
}

#[test]
fn first_hit_matches_stepping_for_zero_g() {
    check_paths(&chamber_geometry(true), 0.0, 3);
    check_paths(&chamber_geometry(false), 0.0, 4);
}

#[test]
fn first_hit_matches_stepping_for_negative_g() {
    check_paths(&chamber_geometry(true), -9.81, 5);
    check_paths(&chamber_geometry(false), -9.81, 6);
}

#[test]
fn wall_disk_window_matches_the_exact_shadow() {
    // For wall points the window (t_lo, t_hi) from the crossing of R_d must agree with the exact
    // first-hit shadow away from the (rare) apex condition, for g of either sign.
    let geom = chamber_geometry(false);
    for g in [9.81, 4.0, -9.81] {
        for iz in 0..40 {
            let z = -0.4 + 0.8 * iz as f64 / 39.0;
            let window = geom.wall_disk_window(z, g);
            for it in 1..200 {
                let t = 0.4 * it as f64 / 199.0;
                let r = Vec3::new(0.25, 0.0, z);
                let v0 = gbar::current::launch_velocity(&r, t, g);
                let hit = geom
                    .first_hit(&Vec3::zeros(), &v0, g, None)
                    .expect("walls only: every tilted path hits");
                let exact_allowed = hit.face == Face::Wall;
                let window_allowed = window.is_some_and(|(lo, hi)| t > lo && t < hi);
                // The apex condition can only remove points from the window, never add them.
                if exact_allowed {
                    assert!(
                        window_allowed,
                        "g {g} z {z} t {t}: allowed by the path, not by the window {window:?}"
                    );
                } else if window_allowed {
                    let apex_t = v0.z / g;
                    assert!(
                        apex_t > 0.0 && apex_t < t * 0.08,
                        "g {g} z {z} t {t}: window {window:?} allows a blocked path"
                    );
                }
            }
        }
    }
}
