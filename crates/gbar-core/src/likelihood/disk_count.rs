//! The optional disk-count term of the likelihood.
//!
//! The seed's likelihood (eq. def_likelihood) uses the chamber events only. When the number of
//! atoms is known, the atoms annihilated on the disks add a factor P_disk(g) each (their positions
//! and times carry essentially no information, their number a little):
//!   log L(g) += N_disk ln P_disk(g).
//! Off by default (`estimator.disk_count_term`); only without quantum reflection.
//!
//! P_disk(g) = ∫ p(v0) 1[the path meets a disk] d³v0 is computed with the same M sampled launch
//! velocities for every g (common random numbers, so that it is smooth across the grid): for
//! each sample the set of g for which the path passes between the disks is found in closed form.
//! The path z(t) = v_z t − ½ g t² must stay within (−H_d, H_d) until it leaves the disk radius at
//! t_d = R_d / |v_h|:
//! - at t_d: g ∈ (2(v_z t_d − H_d)/t_d², 2(v_z t_d + H_d)/t_d²);
//! - the apex, if reached before t_d (v_z > 0, g > v_z/t_d), must stay below H_d: g > v_z²/2H_d
//!   (and the lowest point, for v_z < 0 and g < v_z/t_d, above −H_d: g < −v_z²/2H_d).
//!
//! The floor, ceiling and wall lie beyond the disks and do not matter.

use crate::simulate::{Model, atom_rng};

/// Sampled atoms for P_disk (its Monte Carlo error is ~3e-4; the variation across the grid is
/// far smoother thanks to the common samples).
pub const DISK_COUNT_ATOMS: u64 = 2_000_000;
const DISK_COUNT_SEED: u64 = 0x0D15_C0C0;

/// ln P_disk(g_k) on a grid.
pub fn log_disk_probability(model: &Model, grid: &[f64]) -> Vec<f64> {
    if !model.geometry.has_disks() {
        return vec![f64::NEG_INFINITY; grid.len()];
    }
    log_disk_probability_of(model, &sampled_velocities(model), grid)
}

/// The [`DISK_COUNT_ATOMS`] launch velocities of `model` that [`log_disk_probability`] uses
/// (to share between models with the same source and other disks).
pub fn sampled_velocities(model: &Model) -> Vec<crate::physics::geometry::Vec3> {
    (0..DISK_COUNT_ATOMS)
        .map(|i| model.velocity.sample(&mut atom_rng(DISK_COUNT_SEED, i)))
        .collect()
}

/// ln P_disk(g_k) on a grid from the given launch velocities of `model`'s source.
pub fn log_disk_probability_of(model: &Model, velocities: &[crate::physics::geometry::Vec3], grid: &[f64]) -> Vec<f64> {
    let n = grid.len();
    let geo = &model.geometry;
    if !geo.has_disks() {
        return vec![f64::NEG_INFINITY; n];
    }
    let (rd, h) = (geo.disk_radius_m, geo.disk_height_m);
    // diff[k] counts the samples passing at grid points ≥ k (difference array).
    let mut diff = vec![0i64; n + 1];
    assert!(grid.windows(2).all(|w| w[0] < w[1]), "the grid must be increasing");
    // Index range of grid points strictly inside (lo, hi).
    let mut add = |lo: f64, hi: f64| {
        if hi <= lo {
            return;
        }
        let a = grid.partition_point(|&g| g <= lo);
        let b = grid.partition_point(|&g| g < hi);
        if a < b {
            diff[a] += 1;
            diff[b] -= 1;
        }
    };
    for v in velocities {
        let vh = v.xy().norm();
        if vh == 0.0 {
            continue; // on the axis: always meets a disk
        }
        let td = rd / vh;
        let (a1, a2) = (2.0 * (v.z * td - h) / (td * td), 2.0 * (v.z * td + h) / (td * td));
        if v.z > 0.0 {
            // Allowed: g ≤ v_z/t_d (apex after t_d) or g > v_z²/2H (apex below H).
            let (c, d) = (v.z / td, v.z * v.z / (2.0 * h));
            add(a1, a2.min(c));
            add(a1.max(d).max(c.min(a2)), a2);
        } else if v.z < 0.0 {
            // Allowed: g ≥ v_z/t_d (lowest point after t_d) or g < −v_z²/2H.
            let (c, d) = (v.z / td, -v.z * v.z / (2.0 * h));
            add(a1.max(c), a2);
            add(a1, a2.min(d).min(c.max(a1)));
        } else {
            add(a1, a2);
        }
    }
    let mut pass = 0i64;
    (0..n)
        .map(|k| {
            pass += diff[k];
            let p_disk = 1.0 - pass as f64 / velocities.len() as f64;
            if p_disk > 0.0 { p_disk.ln() } else { f64::NEG_INFINITY }
        })
        .collect()
}
