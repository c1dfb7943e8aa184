//! The initial-velocity sampler against the closed-form and numerical densities.

use std::f64::consts::PI;

use gbar::physics::geometry::Vec3;
use gbar::physics::velocity::{VelocityModel, recoil_speed_m_s, trap_velocity_sigma_m_s};
use gbar::simulate::atom_rng;

use crate::{chi2, chi2_limit, gl};

fn model(polarisation: Vec3, freqs_hz: [f64; 3]) -> VelocityModel {
    VelocityModel::new(
        freqs_hz.map(trap_velocity_sigma_m_s),
        recoil_speed_m_s(30e-6 * gbar::constants::ELEMENTARY_CHARGE_C),
        polarisation,
    )
}

/// χ² of sampled (|v|, v̂·ε) against the closed-form density. The density depends on v only
/// through |v| and c = v̂·ε, so these two variables test it fully (the azimuth around ε is uniform).
fn chi2_speed_cosine(m: &VelocityModel, seed: u64) {
    let n = 400_000u64;
    let (ns, nc, s_max) = (24usize, 10usize, 4.0);
    let mut observed = vec![0.0; ns * nc + 1];
    for i in 0..n {
        let v = m.sample(&mut atom_rng(seed, i));
        let s = v.norm();
        let c = v.dot(&m.polarisation) / s;
        let k = if s >= s_max {
            ns * nc
        } else {
            ((s / s_max * ns as f64) as usize) * nc + (((c + 1.0) / 2.0 * nc as f64) as usize).min(nc - 1)
        };
        observed[k] += 1.0;
    }
    // A unit vector making cosine c with ε (any azimuth).
    let eps = m.polarisation;
    let perp = if eps.x.abs() > 0.5 { Vec3::y() } else { Vec3::x() };
    let mut expected = vec![0.0; ns * nc + 1];
    let mut total = 0.0;
    for is in 0..ns {
        let (sa, sb) = (is as f64 * s_max / ns as f64, (is + 1) as f64 * s_max / ns as f64);
        for ic in 0..nc {
            let (ca, cb) = (
                -1.0 + 2.0 * ic as f64 / nc as f64,
                -1.0 + 2.0 * (ic + 1) as f64 / nc as f64,
            );
            let mut p = 0.0;
            for (s, ws) in gl(10, sa, sb) {
                for (c, wc) in gl(10, ca, cb) {
                    let dir = eps * c + perp * (1.0 - c * c).sqrt();
                    p += ws * wc * 2.0 * PI * s * s * m.density(&(dir * s));
                }
            }
            expected[is * nc + ic] = p * n as f64;
            total += p;
        }
    }
    expected[ns * nc] = (1.0 - total) * n as f64;
    assert!(
        total > 0.999 && total < 1.0 + 1e-9,
        "density mass inside |v| < {s_max}: {total}"
    );
    let (x2, dof) = chi2(&observed, &expected);
    assert!(x2 < chi2_limit(dof), "χ² = {x2:.1} for {dof} degrees of freedom");
}

#[test]
fn sampled_velocities_follow_the_closed_form_density_horizontal() {
    chi2_speed_cosine(&model(Vec3::x(), [1e6; 3]), 11);
}

#[test]
fn sampled_velocities_follow_the_closed_form_density_vertical() {
    chi2_speed_cosine(&model(Vec3::z(), [1e6; 3]), 12);
}

#[test]
fn numerical_density_equals_closed_form_for_an_isotropic_trap() {
    let m = model(Vec3::x(), [1e6; 3]);
    for (i, v) in [
        Vec3::new(1.7, 0.1, -0.2),
        Vec3::new(0.0, 0.3, 0.1),
        Vec3::new(-2.5, 0.4, 1.0),
        Vec3::new(0.2, 1.9, 0.0),
        Vec3::new(0.0, 0.0, 0.0),
        Vec3::new(4.0, 0.0, 0.0),
    ]
    .iter()
    .enumerate()
    {
        let closed = m.log_density(v);
        let numerical = m.log_density_numerical(v);
        assert!(
            (closed - numerical).abs() < 1e-7,
            "point {i}: ln p closed {closed} vs numerical {numerical}"
        );
    }
}

/// For a non-isotropic trap the density has no closed form: check that the numerical one is
/// normalised and that the sampler follows it, in a coarse 3-D binning.
#[test]
fn anisotropic_trap_sampler_follows_the_numerical_density() {
    let m = model(Vec3::x(), [0.5e6, 1e6, 2e6]);
    let (nb, lim) = (6usize, [3.5, 3.5, 4.0]);
    let n = 200_000u64;
    let idx = |v: &Vec3| -> Option<usize> {
        let mut k = 0;
        for a in 0..3 {
            let u = (v[a] + lim[a]) / (2.0 * lim[a]);
            if !(0.0..1.0).contains(&u) {
                return None;
            }
            k = k * nb + (u * nb as f64) as usize;
        }
        Some(k)
    };
    let mut observed = vec![0.0; nb * nb * nb + 1];
    for i in 0..n {
        let v = m.sample(&mut atom_rng(5, i));
        observed[idx(&v).unwrap_or(nb * nb * nb)] += 1.0;
    }
    let edges = |a: usize, i: usize| {
        (
            -lim[a] + 2.0 * lim[a] * i as f64 / nb as f64,
            -lim[a] + 2.0 * lim[a] * (i + 1) as f64 / nb as f64,
        )
    };
    let mut expected = vec![0.0; nb * nb * nb + 1];
    let mut total = 0.0;
    for ix in 0..nb {
        for iy in 0..nb {
            for iz in 0..nb {
                let (xa, xb) = edges(0, ix);
                let (ya, yb) = edges(1, iy);
                let (za, zb) = edges(2, iz);
                let mut p = 0.0;
                for (x, wx) in gl(8, xa, xb) {
                    for (y, wy) in gl(8, ya, yb) {
                        for (z, wz) in gl(8, za, zb) {
                            p += wx * wy * wz * m.density(&Vec3::new(x, y, z));
                        }
                    }
                }
                expected[(ix * nb + iy) * nb + iz] = p * n as f64;
                total += p;
            }
        }
    }
    expected[nb * nb * nb] = (1.0 - total).max(0.0) * n as f64;
    // Normalisation: the box holds nearly all of the mass; a quadrature error of 1e-3 would show.
    assert!((total - 1.0).abs() < 2e-3, "∫ p d³v over the box = {total}");
    let (x2, dof) = chi2(&observed, &expected);
    assert!(x2 < chi2_limit(dof), "χ² = {x2:.1} for {dof} degrees of freedom");
}

/// A fine direct quadrature over the recoil direction (160 × 128 nodes, the polar axis where
/// the integrand peaks): the reference of the harmonic expansion.
fn fine_log_density(m: &VelocityModel, v: &Vec3) -> f64 {
    let (nodes, weights): (Vec<f64>, Vec<f64>) = gl(160, 0.0, 1.0).into_iter().unzip();
    m.log_density_quadrature(v, &nodes, &weights, 128)
}

/// Points where the density matters: speeds from 0 to v_r + 5 σ in directions spread over the
/// sphere (a Fibonacci lattice), deterministic.
fn probe_points(m: &VelocityModel) -> Vec<Vec3> {
    let sigma = m.sigma_m_s.iter().fold(0.0f64, |a, &b| a.max(b));
    let mut out = Vec::new();
    let golden = PI * (3.0 - 5f64.sqrt());
    for (k, frac) in [0.0, 0.2, 0.6, 0.9, 1.0, 1.1, 1.4, 2.0].iter().enumerate() {
        let speed = frac * m.recoil_m_s + if *frac >= 2.0 { 1.5 * sigma } else { 0.0 };
        for i in 0..24 {
            let z = 1.0 - 2.0 * (i as f64 + 0.5) / 24.0;
            let r = (1.0 - z * z).sqrt();
            let phi = golden * (i + 7 * k) as f64;
            out.push(Vec3::new(r * phi.cos(), r * phi.sin(), z) * speed);
        }
    }
    out
}

/// The per-axis trap of a real Paul trap (0.8, 1.0, 1.3 MHz): the harmonic expansion of the
/// density equals a fine quadrature to 1e-9 in ln p, for horizontal, vertical and tilted
/// polarisations; and for an isotropic trap it equals the closed form.
#[test]
fn the_harmonic_expansion_of_a_per_axis_trap_equals_a_fine_quadrature() {
    let tilted = Vec3::new(30f64.to_radians().sin(), 0.0, 30f64.to_radians().cos());
    for eps in [Vec3::x(), Vec3::z(), tilted] {
        let m = model(eps, [0.8e6, 1.0e6, 1.3e6]);
        let h = m.expansion.expect("an expansion for a per-axis trap");
        let (l, order) = h.degree_and_order();
        assert!(l <= 40, "degree {l}");
        let mut worst: f64 = 0.0;
        for v in probe_points(&m) {
            let fast = m.log_density(&v);
            let fine = fine_log_density(&m, &v);
            assert!((fast - fine).abs() < 1e-9, "ε {eps:?}, v {v:?}: {fast} against {fine}");
            worst = worst.max((fast - fine).abs());
        }
        eprintln!("ε {eps:?}: degree {l}, order {order}, worst |Δ ln p| {worst:.1e}");
    }
    // The isotropic trap through the expansion (built directly) and the closed form.
    let iso = model(Vec3::x(), [1e6; 3]);
    let h = gbar::physics::velocity::HarmonicDensity::build(&iso).unwrap();
    for v in probe_points(&iso) {
        let closed = iso.log_density(&v);
        let series = h.log_density(&v).unwrap();
        assert!((closed - series).abs() < 1e-10, "v {v:?}: {closed} against {series}");
    }
}

/// A model edited after it was built does not use the expansion of its former self.
#[test]
fn an_edited_velocity_model_does_not_use_a_stale_expansion() {
    let mut m = model(Vec3::x(), [0.8e6, 1.0e6, 1.3e6]);
    let v = Vec3::new(0.3, 1.2, -0.4);
    m.sigma_m_s[2] = trap_velocity_sigma_m_s(1.6e6);
    assert!(!m.expansion.unwrap().belongs_to(&m));
    let fine = fine_log_density(&m, &v);
    assert!(
        (m.log_density(&v) - fine).abs() < 1e-7,
        "{} against {fine}",
        m.log_density(&v)
    );
}
