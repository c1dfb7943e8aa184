//! Initial velocity of an atom: the ion's trap ground state plus the photodetachment recoil.
//!
//! Model of Rousselle et al., "Analysis of the timing of freely falling antihydrogen"
//! (arXiv:2111.02815), summarised in `shared/docs/physics.md`:
//!
//! * v_trap: ground state of a harmonic trap of frequency f per axis, Gaussian with standard
//!   deviation σ_i = sqrt(ħ ω_i / 2M), ω_i = 2π f_i (0.4449 m/s at 1 MHz);
//! * v_rec: recoil of speed v_r = sqrt(2 m_e δE) / M (1.768 m/s at 30 µeV) in a direction n drawn
//!   from the near-threshold p-wave law (3/4π)(n·ε)², ε the laser polarisation;
//! * v0 = v_trap + v_rec.
//!
//! For an isotropic trap the density of v0 has the closed form
//!   p(v) = (2πσ²)^(−3/2) exp(−(|v|² + v_r²)/2σ²) · 3 [i1(κ)/κ + i2(κ) c²],
//!   κ = v_r |v| / σ², c = v̂·ε,
//! with the modified spherical Bessel functions i1, i2. It is evaluated in log space (κ reaches 20
//! and more) with the power series for small κ. For a non-isotropic trap the density is the
//! integral over the recoil direction, done numerically ([`VelocityModel::density`]).

use std::f64::consts::PI;

use rand::{Rng, RngExt};
use rand_distr::StandardNormal;

use crate::config::Config;
use crate::constants::{ANTIHYDROGEN_MASS_KG, ELECTRON_MASS_KG, HBAR_J_S};
use crate::physics::geometry::Vec3;

/// Trap ground-state velocity spread σ_v = sqrt(ħω / 2M) for a trap frequency `f_hz`, in m/s.
pub fn trap_velocity_sigma_m_s(f_hz: f64) -> f64 {
    (HBAR_J_S * 2.0 * PI * f_hz / (2.0 * ANTIHYDROGEN_MASS_KG)).sqrt()
}

/// Photodetachment recoil speed v_r = sqrt(2 m_e δE) / M for an excess energy `delta_e_j` (J), m/s.
pub fn recoil_speed_m_s(delta_e_j: f64) -> f64 {
    (2.0 * ELECTRON_MASS_KG * delta_e_j).sqrt() / ANTIHYDROGEN_MASS_KG
}

/// σ beyond the recoil speed past which the density of v0 is taken as zero
/// ([`VelocityModel::speed_bound_m_s`]).
pub const SPEED_BOUND_SIGMAS: f64 = 9.0;

/// Velocity model of an atom at the photodetachment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VelocityModel {
    /// σ per axis (x, y, z), m/s.
    pub sigma_m_s: [f64; 3],
    /// Recoil speed v_r, m/s.
    pub recoil_m_s: f64,
    /// Polarisation unit vector ε.
    pub polarisation: Vec3,
}

impl VelocityModel {
    pub fn from_config(config: &Config) -> VelocityModel {
        let s = config.source();
        let f = s.trap_frequencies_hz();
        VelocityModel {
            sigma_m_s: [
                trap_velocity_sigma_m_s(f[0]),
                trap_velocity_sigma_m_s(f[1]),
                trap_velocity_sigma_m_s(f[2]),
            ],
            recoil_m_s: recoil_speed_m_s(s.excess_energy_j()),
            polarisation: Vec3::from(s.polarisation_vector()),
        }
    }

    /// A speed no atom reaches but with a density below 1e-17 of the peak's: the recoil plus
    /// [`SPEED_BOUND_SIGMAS`] of the largest σ (v0 = v_r n + a Gaussian of σ per axis, so
    /// |v0| − v_r is beyond 9 σ with a probability density below e^−40).
    pub fn speed_bound_m_s(&self) -> f64 {
        let sigma = self.sigma_m_s.iter().fold(0.0f64, |a, &b| a.max(b));
        self.recoil_m_s + SPEED_BOUND_SIGMAS * sigma
    }

    pub fn is_isotropic(&self) -> bool {
        self.sigma_m_s[0] == self.sigma_m_s[1] && self.sigma_m_s[1] == self.sigma_m_s[2]
    }

    /// Draw v0. Consumes exactly three normal and two uniform variates from `rng`.
    #[inline]
    pub fn sample<R: Rng + ?Sized>(&self, rng: &mut R) -> Vec3 {
        let gx: f64 = rng.sample(StandardNormal);
        let gy: f64 = rng.sample(StandardNormal);
        let gz: f64 = rng.sample(StandardNormal);
        let n = sample_p_wave_direction(rng, &self.polarisation);
        Vec3::new(
            self.sigma_m_s[0] * gx + self.recoil_m_s * n.x,
            self.sigma_m_s[1] * gy + self.recoil_m_s * n.y,
            self.sigma_m_s[2] * gz + self.recoil_m_s * n.z,
        )
    }

    /// Density p(v) of v0, in (m/s)^−3.
    pub fn density(&self, v: &Vec3) -> f64 {
        self.log_density(v).exp()
    }

    /// ln p(v): closed form for an isotropic trap, numerical integration over the recoil
    /// direction otherwise.
    pub fn log_density(&self, v: &Vec3) -> f64 {
        if self.is_isotropic() {
            log_density_isotropic(v, self.sigma_m_s[0], self.recoil_m_s, &self.polarisation)
        } else {
            self.log_density_numerical(v)
        }
    }

    /// ln p(v) by quadrature over the recoil direction n:
    /// p(v) = ∫ dΩ (3/4π)(n·ε)² Π_i N(v_i − v_r n_i; σ_i).
    /// The polar axis is put along w = Σ⁻¹ v, where the integrand peaks (width ~ 1/κ in cos θ), and
    /// cos θ = 1 − 2 s² concentrates Gauss–Legendre nodes there; the azimuth uses the trapezoidal
    /// rule, exact to spectral accuracy for a periodic integrand.
    pub fn log_density_numerical(&self, v: &Vec3) -> f64 {
        let s = self.sigma_m_s;
        let vr = self.recoil_m_s;
        let inv_var = [1.0 / (s[0] * s[0]), 1.0 / (s[1] * s[1]), 1.0 / (s[2] * s[2])];
        let log_norm = -1.5 * (2.0 * PI).ln() - (s[0] * s[1] * s[2]).ln();
        if vr == 0.0 {
            let q: f64 = (0..3).map(|i| v[i] * v[i] * inv_var[i]).sum();
            return log_norm - 0.5 * q;
        }
        let w = Vec3::new(v.x * inv_var[0], v.y * inv_var[1], v.z * inv_var[2]);
        let e3 = if w.norm() > 0.0 { w.normalize() } else { Vec3::z() };
        let (e1, e2) = orthonormal_basis(&e3);
        let (nodes, weights) = gauss_legendre_01();
        const N_PHI: usize = 32;
        // exponent(n) = −Σ (v_i − v_r n_i)² / 2σ_i²; collect terms with a running max (log-sum-exp).
        let mut terms: Vec<(f64, f64)> = Vec::with_capacity(nodes.len() * N_PHI);
        let mut max_e = f64::NEG_INFINITY;
        for (&sn, &ws) in nodes.iter().zip(weights.iter()) {
            let u = 1.0 - 2.0 * sn * sn; // cos θ
            let du = 4.0 * sn; // |du/ds|
            let sin_t = (1.0 - u * u).max(0.0).sqrt();
            for k in 0..N_PHI {
                let phi = 2.0 * PI * (k as f64) / (N_PHI as f64);
                let n = e3 * u + (e1 * phi.cos() + e2 * phi.sin()) * sin_t;
                let mut e = 0.0;
                for i in 0..3 {
                    let d = v[i] - vr * n[i];
                    e -= 0.5 * d * d * inv_var[i];
                }
                let c = n.dot(&self.polarisation);
                let wgt = ws * du * (2.0 * PI / N_PHI as f64) * 3.0 / (4.0 * PI) * c * c;
                if wgt > 0.0 {
                    max_e = max_e.max(e);
                    terms.push((e, wgt));
                }
            }
        }
        let sum: f64 = terms.iter().map(|&(e, w)| w * (e - max_e).exp()).sum();
        log_norm + max_e + sum.ln()
    }
}

/// Draw a unit vector n with density (3/4π)(n·ε)² on the sphere: the cosine u = n·ε has density
/// (3/2)u² on [−1, 1], so |u| = U^(1/3) with a random sign, and the azimuth is uniform.
#[inline]
pub fn sample_p_wave_direction<R: Rng + ?Sized>(rng: &mut R, eps: &Vec3) -> Vec3 {
    let a: f64 = rng.random();
    let b: f64 = rng.random();
    // One uniform gives both the sign and |u|: a in [0, 1/2) → negative, [1/2, 1) → positive.
    let (sign, m) = if a < 0.5 { (-1.0, 2.0 * a) } else { (1.0, 2.0 * a - 1.0) };
    let u = sign * m.cbrt();
    let s = (1.0 - u * u).max(0.0).sqrt();
    let (sp, cp) = (2.0 * PI * b).sin_cos();
    if eps.x == 1.0 {
        // ε = x̂: basis (ŷ, ẑ, x̂).
        Vec3::new(u, s * cp, s * sp)
    } else if eps.z == 1.0 {
        Vec3::new(s * cp, s * sp, u)
    } else {
        let (e1, e2) = orthonormal_basis(eps);
        eps * u + (e1 * cp + e2 * sp) * s
    }
}

/// Two unit vectors completing `e3` (a unit vector) to an orthonormal basis.
pub fn orthonormal_basis(e3: &Vec3) -> (Vec3, Vec3) {
    let helper = if e3.x.abs() < 0.9 { Vec3::x() } else { Vec3::y() };
    let e1 = (helper - e3 * helper.dot(e3)).normalize();
    let e2 = e3.cross(&e1);
    (e1, e2)
}

/// ln of the closed-form isotropic density (see the module documentation).
pub fn log_density_isotropic(v: &Vec3, sigma: f64, vr: f64, eps: &Vec3) -> f64 {
    let var = sigma * sigma;
    let speed2 = v.norm_squared();
    let speed = speed2.sqrt();
    let log_norm = -1.5 * (2.0 * PI * var).ln();
    let c = if speed > 0.0 { v.dot(eps) / speed } else { 0.0 };
    let kappa = vr * speed / var;
    if kappa < 2.0 {
        let (i1_over_k, i2) = bessel_series(kappa);
        log_norm - (speed2 + vr * vr) / (2.0 * var) + (3.0 * (i1_over_k + i2 * c * c)).ln()
    } else {
        // i1(κ)/κ = e^κ/(2κ³) [(κ−1) + (κ+1)e^(−2κ)], i2(κ) = e^κ/(2κ³) [(κ²−3κ+3) − (κ²+3κ+3)e^(−2κ)],
        // and −(|v|² + v_r²)/2σ² + κ = −(|v| − v_r)²/2σ².
        let e2k = (-2.0 * kappa).exp();
        let a = (kappa - 1.0) + (kappa + 1.0) * e2k;
        let b = (kappa * kappa - 3.0 * kappa + 3.0) - (kappa * kappa + 3.0 * kappa + 3.0) * e2k;
        let d = speed - vr;
        log_norm - d * d / (2.0 * var) + (1.5 * (a + b * c * c)).ln() - 3.0 * kappa.ln()
    }
}

/// i1(κ)/κ and i2(κ) by their power series, i_n(x) = x^n Σ_k (x²/2)^k / (k! (2n+2k+1)!!),
/// accurate to rounding for κ < 2.
fn bessel_series(kappa: f64) -> (f64, f64) {
    let h = 0.5 * kappa * kappa;
    let (mut t1, mut t2) = (1.0 / 3.0, 1.0 / 15.0); // k = 0 terms of i1/κ and i2/κ²
    let (mut s1, mut s2) = (t1, t2);
    for k in 1..16 {
        let kf = k as f64;
        t1 *= h / (kf * (2.0 * kf + 3.0));
        t2 *= h / (kf * (2.0 * kf + 5.0));
        s1 += t1;
        s2 += t2;
    }
    (s1, s2 * kappa * kappa)
}

/// 40-point Gauss–Legendre nodes and weights on [0, 1], computed once.
fn gauss_legendre_01() -> &'static (Vec<f64>, Vec<f64>) {
    static GL: std::sync::OnceLock<(Vec<f64>, Vec<f64>)> = std::sync::OnceLock::new();
    GL.get_or_init(|| {
        let (x, w) = crate::numerics::gauss_legendre(40);
        (
            x.iter().map(|x| 0.5 * (x + 1.0)).collect(),
            w.iter().map(|w| 0.5 * w).collect(),
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reference_speeds() {
        // physics.md: σ_v = 0.4449 m/s at 1 MHz, v_r = 1.768 m/s at 30 µeV.
        assert!((trap_velocity_sigma_m_s(1e6) - 0.4449).abs() < 5e-5);
        assert!((recoil_speed_m_s(30e-6 * crate::constants::ELEMENTARY_CHARGE_C) - 1.768).abs() < 5e-4);
    }

    #[test]
    fn series_and_closed_form_agree_at_the_switch() {
        let eps = Vec3::x();
        for &c in &[0.0, 0.5, 1.0] {
            let sigma = 0.4449;
            let vr = 1.768;
            let speed_at = |k: f64| k * sigma * sigma / vr;
            let dir = Vec3::new(c, (1.0 - c * c).sqrt(), 0.0);
            let below = log_density_isotropic(&(dir * speed_at(2.0 - 1e-9)), sigma, vr, &eps);
            let above = log_density_isotropic(&(dir * speed_at(2.0 + 1e-9)), sigma, vr, &eps);
            assert!((below - above).abs() < 1e-8, "c={c}: {below} vs {above}");
        }
    }
}
