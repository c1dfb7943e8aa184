//! The direct current j = λ j0 against the simulator (walls-only geometry, no quantum reflection).

use std::f64::consts::PI;

use gbar::current::j_direct;
use gbar::event::Surface;
use gbar::physics::geometry::Vec3;
use gbar::simulate::{Model, Simulator};

use crate::{chi2, chi2_limit, gl, preset};

/// The z interval of wall points that a direct path at time of flight t reaches between the disks
/// (the main disk condition, inverted for z at fixed t): −H_d < a z + ½ g a (1 − a) t² < H_d.
fn z_window(m: &Model, t: f64) -> (f64, f64) {
    let geo = &m.geometry;
    let a = geo.disk_radius_m / geo.chamber_radius_m;
    let k = 0.5 * m.g_m_s2 * a * (1.0 - a);
    (
        (-geo.disk_height_m - k * t * t) / a,
        (geo.disk_height_m - k * t * t) / a,
    )
}

/// ∫ dφ R_c j(R(φ, z), t) by the trapezoidal rule (periodic integrand).
fn ring(m: &Model, z: f64, t: f64, n_phi: usize) -> f64 {
    let rc = m.geometry.chamber_radius_m;
    let mut s = 0.0;
    for k in 0..n_phi {
        let phi = 2.0 * PI * (k as f64 + 0.5) / n_phi as f64;
        s += j_direct(
            m,
            Surface::Wall,
            &Vec3::new(rc * phi.cos(), rc * phi.sin(), z),
            t,
            m.g_m_s2,
        );
    }
    s * rc * 2.0 * PI / n_phi as f64
}

/// P_wall = ∫ dt ∫ dz ∫ dφ R_c j, in u = 1/t (smooth as t → ∞), z over the window at each t.
fn wall_probability(m: &Model, n: usize) -> f64 {
    let mut total = 0.0;
    let panels = 12;
    let u_max = 20.0; // t > 0.05 s: no atom reaches the wall sooner (|v_h| < 5 m/s)
    for ip in 0..panels {
        let (ua, ub) = (
            u_max * ip as f64 / panels as f64,
            u_max * (ip + 1) as f64 / panels as f64,
        );
        for (u, wu) in gl(n, ua, ub) {
            let t = 1.0 / u;
            let (za, zb) = z_window(m, t);
            for (z, wz) in gl(2 * n, za, zb) {
                total += wu * wz * t * t * ring(m, z, t, 4 * n);
            }
        }
    }
    total
}

#[test]
fn integral_of_the_wall_current_equals_the_simulated_wall_fraction() {
    let config = preset("paper-walls.toml");
    let sim = Simulator::from_config(&config);
    let m = &sim.model;
    let coarse = wall_probability(m, 12);
    let fine = wall_probability(m, 16);
    let quadrature_error = (fine - coarse).abs();
    assert!(quadrature_error < 2e-4, "quadrature not converged: {coarse} vs {fine}");

    let atoms = 2_000_000u64;
    let (_, summary) = sim.simulate(2024, atoms);
    let p_sim = summary.fraction(Surface::Wall);
    let sigma = (p_sim * (1.0 - p_sim) / atoms as f64).sqrt();
    assert!(
        (fine - p_sim).abs() < 4.0 * sigma + quadrature_error,
        "∫ j dS dt = {fine:.5}, simulated wall fraction {p_sim:.5} ± {sigma:.5}"
    );
}

#[test]
fn histogram_of_wall_events_in_z_and_time_of_flight_follows_the_current() {
    let config = preset("paper-walls.toml");
    let sim = Simulator::from_config(&config);
    let m = &sim.model;
    let atoms = 1_000_000u64;
    let (events, _) = sim.simulate(77, atoms);
    let (nz, nt) = (16usize, 16usize);
    let (z0, z1, t0, t1) = (-0.5, 0.3, 0.05, 0.45);
    let mut observed = vec![0.0; nz * nt];
    for e in events.iter().filter(|e| e.event.surface == Surface::Wall) {
        let (z, t) = (e.event.position_m.z, e.tof_s);
        if z >= z0 && z < z1 && t >= t0 && t < t1 {
            observed[((z - z0) / (z1 - z0) * nz as f64) as usize * nt + ((t - t0) / (t1 - t0) * nt as f64) as usize] +=
                1.0;
        }
    }
    let mut expected = vec![0.0; nz * nt];
    for iz in 0..nz {
        let (za, zb) = (
            z0 + (z1 - z0) * iz as f64 / nz as f64,
            z0 + (z1 - z0) * (iz + 1) as f64 / nz as f64,
        );
        for it in 0..nt {
            let (ta, tb) = (
                t0 + (t1 - t0) * it as f64 / nt as f64,
                t0 + (t1 - t0) * (it + 1) as f64 / nt as f64,
            );
            let mut p = 0.0;
            for (t, wt) in gl(8, ta, tb) {
                // Integrate z only over the part of the bin inside the shadow window: no
                // quadrature across the step.
                let (wa, wb) = z_window(m, t);
                let (a, b) = (za.max(wa), zb.min(wb));
                if a < b {
                    for (z, wz) in gl(6, a, b) {
                        p += wt * wz * ring(m, z, t, 48);
                    }
                }
            }
            expected[iz * nt + it] = p * atoms as f64;
        }
    }
    let (x2, dof) = chi2(&observed, &expected);
    assert!(dof > 60, "too few populated bins: {dof}");
    assert!(x2 < chi2_limit(dof), "χ² = {x2:.1} for {dof} degrees of freedom");
}

#[test]
fn disk_step_times_bound_the_simulated_shadow_edges() {
    let config = preset("paper-walls.toml");
    let sim = Simulator::from_config(&config);
    let geo = sim.model.geometry;
    let g = sim.model.g_m_s2;
    let (events, _) = sim.simulate(5, 500_000);
    let (mut closest_lo, mut closest_hi) = (f64::INFINITY, f64::INFINITY);
    let mut n = 0;
    for e in events.iter().filter(|e| e.event.surface == Surface::Wall) {
        n += 1;
        let (lo, hi) = geo
            .wall_disk_window(e.event.position_m.z, g)
            .expect("a wall event has an open window");
        let t = e.tof_s;
        assert!(
            t > lo * (1.0 - 1e-12) && t < hi * (1.0 + 1e-12),
            "event {} at t = {t} outside its window ({lo}, {hi})",
            e.event.event_id
        );
        if lo > 0.0 {
            closest_lo = closest_lo.min((t - lo) / t);
        }
        closest_hi = closest_hi.min((hi - t) / t);
    }
    // Both edges are densely populated: with ~3e5 wall events the nearest event lies within a
    // relative 1e-4 of each edge (the edge density is O(1) per unit relative time per event).
    assert!(n > 250_000);
    assert!(
        closest_lo < 1e-4 && closest_hi < 1e-4,
        "nearest events to the edges: {closest_lo:e}, {closest_hi:e}"
    );
}
