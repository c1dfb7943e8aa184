//! Quantum reflection of antihydrogen on the Casimir–Polder potential of a surface.
//!
//! Seed paper, Section V, eq. interpolation (Dufour, Guérout, Lambrecht, Reynaud):
//!   |r|² = exp(−4κ / (1 + α κ^(2/3) / (1 + β/κ))),  κ = M |b| v⊥ / ħ,
//! with |b| = 28.75 nm for a perfect mirror, α = 0.7088, β = 0.5163 (|r|² ≈ 0.22 at v⊥ = 1 m/s).
//! The reflection is specular: the velocity component along the surface normal is reversed.

use crate::config::Config;
use crate::constants::{ANTIHYDROGEN_MASS_KG, HBAR_J_S, QR_ALPHA, QR_BETA};
use crate::physics::geometry::Vec3;

/// Quantum-reflection model of the chamber and disk surfaces.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QuantumReflection {
    /// Whether atoms can be reflected at all.
    pub enabled: bool,
    /// |b|, imaginary part of the scattering length, m.
    pub scattering_length_m: f64,
    /// The simulator follows at most this many reflections of one atom; it annihilates at the
    /// next hit after the cap.
    pub max_reflections: u32,
}

impl QuantumReflection {
    pub fn from_config(config: &Config) -> QuantumReflection {
        let p = config.physics();
        QuantumReflection {
            enabled: p.quantum_reflection(),
            scattering_length_m: p.qr_scattering_length_m(),
            max_reflections: p.max_reflections(),
        }
    }

    /// Reflection probability |r|² for a normal speed `v_perp_m_s` (sign ignored); 0 when disabled.
    #[inline]
    pub fn probability(&self, v_perp_m_s: f64) -> f64 {
        if !self.enabled {
            return 0.0;
        }
        reflection_probability(v_perp_m_s, self.scattering_length_m)
    }

    /// The probability that an atom reaching a surface with normal speed `v_perp_m_s` after
    /// `reflections` reflections annihilates there: 1 − |r|², or 1 once the simulator's cap
    /// [`Self::max_reflections`] is reached (it then annihilates at the next hit).
    #[inline]
    pub fn annihilation_probability(&self, v_perp_m_s: f64, reflections: u32) -> f64 {
        if reflections >= self.max_reflections {
            return 1.0;
        }
        1.0 - self.probability(v_perp_m_s)
    }
}

/// |r|² of the interpolation formula for a normal speed `v_perp_m_s` and scattering length `b_m`.
#[inline]
pub fn reflection_probability(v_perp_m_s: f64, b_m: f64) -> f64 {
    let kappa = ANTIHYDROGEN_MASS_KG * b_m * v_perp_m_s.abs() / HBAR_J_S;
    if kappa == 0.0 {
        return 1.0;
    }
    // 1 + β/κ written as (κ + β)/κ so that κ → 0 stays finite.
    let denom = 1.0 + QR_ALPHA * kappa.powf(2.0 / 3.0) * kappa / (kappa + QR_BETA);
    (-4.0 * kappa / denom).exp()
}

/// Specular bounce: v − 2 (v·n) n for a unit normal n.
#[inline]
pub fn specular(v: &Vec3, n: &Vec3) -> Vec3 {
    v - n * (2.0 * v.dot(n))
}
