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
//! integral over the recoil direction, evaluated by its plane-wave expansion in spherical
//! harmonics ([`HarmonicDensity`]: the Funk–Hecke theorem turns each term into a modified
//! spherical Bessel function, so an evaluation costs a few hundred operations); a direct
//! quadrature ([`VelocityModel::log_density_numerical`]) is the reference and the fallback.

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
    /// The harmonic expansion of the density for a non-isotropic trap (built by
    /// [`VelocityModel::new`]); used only while it belongs to these σ, v_r and ε, so a model whose
    /// fields are edited afterwards falls back to the quadrature, never to a wrong density.
    pub expansion: Option<&'static HarmonicDensity>,
}

impl VelocityModel {
    /// The model of trap spreads `sigma_m_s`, recoil `recoil_m_s` and polarisation `polarisation`,
    /// with the harmonic expansion of its density when the trap is not isotropic.
    pub fn new(sigma_m_s: [f64; 3], recoil_m_s: f64, polarisation: Vec3) -> VelocityModel {
        let mut m = VelocityModel {
            sigma_m_s,
            recoil_m_s,
            polarisation,
            expansion: None,
        };
        if !m.is_isotropic() && recoil_m_s > 0.0 {
            m.expansion = HarmonicDensity::shared(&m);
        }
        m
    }

    pub fn from_config(config: &Config) -> VelocityModel {
        let s = config.source();
        let f = s.trap_frequencies_hz();
        VelocityModel::new(
            [
                trap_velocity_sigma_m_s(f[0]),
                trap_velocity_sigma_m_s(f[1]),
                trap_velocity_sigma_m_s(f[2]),
            ],
            recoil_speed_m_s(s.excess_energy_j()),
            Vec3::from(s.polarisation_vector()),
        )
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

    /// ln p(v): closed form for an isotropic trap, the harmonic expansion otherwise (the
    /// quadrature when the expansion does not exist or does not belong to this model).
    pub fn log_density(&self, v: &Vec3) -> f64 {
        if self.is_isotropic() {
            return log_density_isotropic(v, self.sigma_m_s[0], self.recoil_m_s, &self.polarisation);
        }
        if let Some(h) = self.expansion
            && h.belongs_to(self)
            && let Some(l) = h.log_density(v)
        {
            return l;
        }
        self.log_density_numerical(v)
    }

    /// ln p(v) by quadrature over the recoil direction n:
    /// p(v) = ∫ dΩ (3/4π)(n·ε)² Π_i N(v_i − v_r n_i; σ_i).
    /// The polar axis is put along w = Σ⁻¹ v, where the integrand peaks (width ~ 1/κ in cos θ), and
    /// cos θ = 1 − 2 s² concentrates Gauss–Legendre nodes there; the azimuth uses the trapezoidal
    /// rule, exact to spectral accuracy for a periodic integrand.
    pub fn log_density_numerical(&self, v: &Vec3) -> f64 {
        let (nodes, weights) = gauss_legendre_01();
        self.log_density_quadrature(v, nodes, weights, 32)
    }

    /// [`Self::log_density_numerical`] with the given Gauss–Legendre `nodes` and `weights` on
    /// [0, 1] in s and `n_phi` azimuths (a finer rule is the tests' reference).
    pub fn log_density_quadrature(&self, v: &Vec3, nodes: &[f64], weights: &[f64], n_phi: usize) -> f64 {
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
        let n_phi_f = n_phi as f64;
        // exponent(n) = −Σ (v_i − v_r n_i)² / 2σ_i²; collect terms with a running max (log-sum-exp).
        let mut terms: Vec<(f64, f64)> = Vec::with_capacity(nodes.len() * n_phi);
        let mut max_e = f64::NEG_INFINITY;
        for (&sn, &ws) in nodes.iter().zip(weights.iter()) {
            let u = 1.0 - 2.0 * sn * sn; // cos θ
            let du = 4.0 * sn; // |du/ds|
            let sin_t = (1.0 - u * u).max(0.0).sqrt();
            for k in 0..n_phi {
                let phi = 2.0 * PI * (k as f64) / n_phi_f;
                let n = e3 * u + (e1 * phi.cos() + e2 * phi.sin()) * sin_t;
                let mut e = 0.0;
                for i in 0..3 {
                    let d = v[i] - vr * n[i];
                    e -= 0.5 * d * d * inv_var[i];
                }
                let c = n.dot(&self.polarisation);
                let wgt = ws * du * (2.0 * PI / n_phi_f) * 3.0 / (4.0 * PI) * c * c;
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

/// The density of v0 for a trap with per-axis spreads σ_i, by the plane-wave expansion of the
/// integral over the recoil direction n:
///
///   p(v) = (2π)^(−3/2) / (σx σy σz) · exp(−Σ v_i² / 2σ_i²) · J(b),   b = v_r Σ⁻¹ v,
///   J(b) = ∫ dΩ f(n) e^(b·n),   f(n) = (3/4π)(n·ε)² exp(−(v_r²/2) Σ n_i² / σ_i²).
///
/// f is smooth and even on the sphere: f = Σ_lm c_lm Y_lm (real spherical harmonics, even l
/// only), and by the Funk–Hecke theorem ∫ dΩ Y_lm(n) e^(b·n) = 4π i_l(|b|) Y_lm(b̂), i_l the
/// modified spherical Bessel function, so
///
///   J(b) = 4π Σ_lm c_lm i_l(|b|) Y_lm(b̂).
///
/// The polar axis of the harmonics is ε (then only the anisotropy across ε makes m ≠ 0 terms).
/// The c_lm come from a product quadrature on the sphere (exact for the band the series keeps);
/// the series stops where every further coefficient is below 1e-11 of c_00 (ln p then equals a
/// fine quadrature to about 1e-11, tests/gbar/velocity.rs) (degree 40 at most:
/// beyond, no expansion and the quadrature is used). An evaluation is a Bessel recurrence, the
/// Legendre recurrences of the columns m kept and the sum, evaluated as e^|b| × (a sum of order
/// 1/|b|), so that nothing overflows.
#[derive(Debug, Clone, PartialEq)]
pub struct HarmonicDensity {
    /// The model it expands (σ, v_r, ε): [`HarmonicDensity::belongs_to`].
    sigma_m_s: [f64; 3],
    recoil_m_s: f64,
    polarisation: Vec3,
    /// The frame of the harmonics: e3 = ε, e1, e2 across it.
    frame: [Vec3; 3],
    /// Highest degree kept (even).
    l_max: usize,
    /// Highest order kept.
    m_max: usize,
    /// c_lm of cos(mφ) and of sin(mφ), at [m][l] (zero where dropped).
    cos_coefficients: Vec<Vec<f64>>,
    sin_coefficients: Vec<Vec<f64>>,
    /// Orders with a kept coefficient.
    used_m: Vec<usize>,
    /// The Legendre recurrences' constants: P̄_m^m = diagonal[m] sin^m θ, and for l > m
    /// P̄_l^m = a[m][l] z P̄_{l−1}^m + b[m][l] P̄_{l−2}^m (zero beyond l_max, for Clenshaw's sum).
    diagonal: Vec<f64>,
    recurrence_a: Vec<Vec<f64>>,
    recurrence_b: Vec<Vec<f64>>,
    /// Whether the order has a kept sin(mφ) coefficient.
    has_sin: Vec<bool>,
}

/// The largest degree of the expansion; and the threshold under which a coefficient is dropped,
/// relative to c_00.
const HARMONIC_L_CAP: usize = 40;
const HARMONIC_DROP: f64 = 1e-11;

impl HarmonicDensity {
    /// The expansion of `model`'s density, or `None` when its series does not end by degree
    /// [`HARMONIC_L_CAP`] (an extreme anisotropy: the quadrature is then used).
    pub fn build(model: &VelocityModel) -> Option<HarmonicDensity> {
        let e3 = model.polarisation.normalize();
        let (e1, e2) = orthonormal_basis(&e3);
        let frame = [e1, e2, e3];
        let s = model.sigma_m_s;
        let vr = model.recoil_m_s;
        let a = [
            0.5 * vr * vr / (s[0] * s[0]),
            0.5 * vr * vr / (s[1] * s[1]),
            0.5 * vr * vr / (s[2] * s[2]),
        ];
        let cap = HARMONIC_L_CAP + 2;
        // Product rule: Gauss–Legendre in cos θ, trapezoidal in φ; exact for the band kept.
        let (zs, wz) = crate::numerics::gauss_legendre(2 * cap);
        let n_phi = 4 * cap;
        let mut cos_c = vec![vec![0.0; cap + 1]; cap + 1];
        let mut sin_c = vec![vec![0.0; cap + 1]; cap + 1];
        let mut p = vec![vec![0.0; cap + 1]; cap + 1];
        // cos mφ and sin mφ at the azimuths of the rule.
        let trig: Vec<Vec<(f64, f64)>> = (0..n_phi)
            .map(|k| {
                let phi = 2.0 * PI * k as f64 / n_phi as f64;
                (0..=cap).map(|m| (m as f64 * phi).sin_cos()).collect()
            })
            .collect();
        for (&z, &w) in zs.iter().zip(&wz) {
            let st = (1.0 - z * z).max(0.0).sqrt();
            normalised_legendre(z, st, cap, cap, &mut p);
            for t in &trig {
                let (sp, cp) = t[1];
                // n in the frame, then in the trap's axes.
                let n = e1 * (st * cp) + e2 * (st * sp) + e3 * z;
                let q = a[0] * n.x * n.x + a[1] * n.y * n.y + a[2] * n.z * n.z;
                let f = 3.0 / (4.0 * PI) * z * z * (-q).exp();
                let wf = w * (2.0 * PI / n_phi as f64) * f;
                for (m, &(sm, cm)) in t.iter().enumerate() {
                    let scale = if m == 0 { 1.0 } else { std::f64::consts::SQRT_2 };
                    for l in m..=cap {
                        let y = scale * p[m][l];
                        cos_c[m][l] += wf * y * cm;
                        sin_c[m][l] += wf * y * sm;
                    }
                }
            }
        }
        let c00 = cos_c[0][0];
        let keep = |c: f64| c.abs() > HARMONIC_DROP * c00.abs();
        let (mut l_max, mut m_max) = (0, 0);
        for m in 0..=cap {
            for l in m..=cap {
                // f is even: odd degrees vanish (to rounding).
                if l % 2 == 1 {
                    cos_c[m][l] = 0.0;
                    sin_c[m][l] = 0.0;
                }
                if !keep(cos_c[m][l]) {
                    cos_c[m][l] = 0.0;
                }
                if !keep(sin_c[m][l]) {
                    sin_c[m][l] = 0.0;
                }
                if cos_c[m][l] != 0.0 || sin_c[m][l] != 0.0 {
                    l_max = l_max.max(l);
                    m_max = m_max.max(m);
                }
            }
        }
        if l_max > HARMONIC_L_CAP {
            return None;
        }
        cos_c.truncate(m_max + 1);
        sin_c.truncate(m_max + 1);
        for c in cos_c.iter_mut().chain(sin_c.iter_mut()) {
            c.truncate(l_max + 1);
        }
        let used_m = (0..=m_max)
            .filter(|&m| cos_c[m].iter().chain(&sin_c[m]).any(|&c| c != 0.0))
            .collect();
        let has_sin = (0..=m_max).map(|m| sin_c[m].iter().any(|&c| c != 0.0)).collect();
        let mut diagonal = vec![1.0 / (4.0 * PI).sqrt(); m_max + 1];
        for m in 1..=m_max {
            let mf = m as f64;
            diagonal[m] = diagonal[m - 1] * ((2.0 * mf + 1.0) / (2.0 * mf)).sqrt();
        }
        let (mut recurrence_a, mut recurrence_b) = (
            vec![vec![0.0; l_max + 3]; m_max + 1],
            vec![vec![0.0; l_max + 3]; m_max + 1],
        );
        for m in 0..=m_max {
            let mf = m as f64;
            for l in m + 1..=l_max {
                let lf = l as f64;
                let a = ((4.0 * lf * lf - 1.0) / (lf * lf - mf * mf)).sqrt();
                let b = (((lf - 1.0) * (lf - 1.0) - mf * mf) / (4.0 * (lf - 1.0) * (lf - 1.0) - 1.0)).sqrt();
                recurrence_a[m][l] = a;
                recurrence_b[m][l] = -a * b;
            }
        }
        Some(HarmonicDensity {
            sigma_m_s: s,
            recoil_m_s: vr,
            polarisation: model.polarisation,
            frame,
            l_max,
            m_max,
            cos_coefficients: cos_c,
            sin_coefficients: sin_c,
            used_m,
            diagonal,
            recurrence_a,
            recurrence_b,
            has_sin,
        })
    }

    /// The expansion of `model`, built once per distinct (σ, v_r, ε) in a process and shared.
    pub fn shared(model: &VelocityModel) -> Option<&'static HarmonicDensity> {
        static BUILT: std::sync::Mutex<Vec<&'static HarmonicDensity>> = std::sync::Mutex::new(Vec::new());
        let mut built = BUILT.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(h) = built.iter().find(|h| h.belongs_to(model)) {
            return Some(*h);
        }
        let h: &'static HarmonicDensity = Box::leak(Box::new(HarmonicDensity::build(model)?));
        built.push(h);
        Some(h)
    }

    /// Whether this expansion is that of `model`'s σ, v_r and ε.
    pub fn belongs_to(&self, model: &VelocityModel) -> bool {
        self.sigma_m_s == model.sigma_m_s
            && self.recoil_m_s == model.recoil_m_s
            && self.polarisation == model.polarisation
    }

    /// The degree and order of the truncated series.
    pub fn degree_and_order(&self) -> (usize, usize) {
        (self.l_max, self.m_max)
    }

    /// ln p(v); `None` if the truncated sum is not positive (it never is in practice: then the
    /// caller uses the quadrature).
    pub fn log_density(&self, v: &Vec3) -> Option<f64> {
        let s = self.sigma_m_s;
        let vr = self.recoil_m_s;
        let inv_var = [1.0 / (s[0] * s[0]), 1.0 / (s[1] * s[1]), 1.0 / (s[2] * s[2])];
        let log_norm = -1.5 * (2.0 * PI).ln() - (s[0] * s[1] * s[2]).ln();
        let gauss = -0.5 * (v.x * v.x * inv_var[0] + v.y * v.y * inv_var[1] + v.z * v.z * inv_var[2]);
        let b = Vec3::new(v.x * inv_var[0], v.y * inv_var[1], v.z * inv_var[2]) * vr;
        let r = b.norm();
        let [e1, e2, e3] = self.frame;
        let (x, y, z) = if r > 0.0 {
            (b.dot(&e1) / r, b.dot(&e2) / r, b.dot(&e3) / r)
        } else {
            (0.0, 0.0, 1.0)
        };
        let mut bessel = [0.0; HARMONIC_L_CAP + 1];
        scaled_spherical_bessel_i(r, self.l_max, &mut bessel);
        let st = (x * x + y * y).sqrt();
        let (c1, s1) = if st > 0.0 { (x / st, y / st) } else { (1.0, 0.0) };
        // Legendre columns by recurrence, with cos mφ and sin mφ, summed against ĩ_l c_lm.
        let z = z.clamp(-1.0, 1.0);
        let (mut cm, mut sm) = (1.0, 0.0);
        let mut st_m = 1.0; // sin^m θ
        let mut sum = 0.0;
        let mut next_used = 0;
        for m in 0..=self.m_max {
            if m > 0 {
                st_m *= st;
                (cm, sm) = (cm * c1 - sm * s1, sm * c1 + cm * s1);
            }
            if self.used_m.get(next_used) != Some(&m) {
                continue;
            }
            next_used += 1;
            let (cc, sc) = (&self.cos_coefficients[m], &self.sin_coefficients[m]);
            let (ra, rb) = (&self.recurrence_a[m], &self.recurrence_b[m]);
            // Clenshaw's sum of Σ_l d_l P̄_l^m, d_l = ĩ_l c_lm, along the recurrence
            // P̄_l = A_l P̄_{l−1} + B_l P̄_{l−2} (A_l = a_l z, B_l = b_l):
            // y_l = d_l + A_{l+1} y_{l+1} + B_{l+2} y_{l+2} from l_max down to m; the sum is P̄_m^m y_m.
            let (mut c1, mut c2, mut s1, mut s2) = (0.0, 0.0, 0.0, 0.0);
            if self.has_sin[m] {
                for l in (m..=self.l_max).rev() {
                    let (a, b) = (ra[l + 1] * z, rb[l + 2]);
                    let yc = bessel[l] * cc[l] + a * c1 + b * c2;
                    let ys = bessel[l] * sc[l] + a * s1 + b * s2;
                    (c2, c1, s2, s1) = (c1, yc, s1, ys);
                }
            } else {
                // ε along a trap axis: the sin(mφ) terms vanish by symmetry.
                for l in (m..=self.l_max).rev() {
                    let yc = bessel[l] * cc[l] + ra[l + 1] * z * c1 + rb[l + 2] * c2;
                    (c2, c1) = (c1, yc);
                }
            }
            let p_mm = self.diagonal[m] * st_m;
            let (a_cos, a_sin) = (p_mm * c1, p_mm * s1);
            sum += if m == 0 {
                a_cos
            } else {
                std::f64::consts::SQRT_2 * (a_cos * cm + a_sin * sm)
            };
        }
        let j_scaled = 4.0 * PI * sum; // J(b) e^(−|b|)
        (j_scaled > 0.0).then(|| log_norm + gauss + r + j_scaled.ln())
    }
}

/// Fully normalised associated Legendre functions P̄_l^m(z) (∫ over the sphere of
/// (P̄_l^m cos mφ)² · 2 = 1 for m > 0, of (P̄_l^0)² = 1), without the Condon–Shortley phase, for
/// m ≤ `m_max`, l ≤ `l_max`, into `p[m][l]`; `st` = √(1 − z²).
fn normalised_legendre(z: f64, st: f64, l_max: usize, m_max: usize, p: &mut [Vec<f64>]) {
    let mut diagonal = 1.0 / (4.0 * PI).sqrt();
    for (m, column) in p.iter_mut().enumerate().take(m_max.min(l_max) + 1) {
        let mf = m as f64;
        if m > 0 {
            diagonal *= ((2.0 * mf + 1.0) / (2.0 * mf)).sqrt() * st;
        }
        column[m] = diagonal;
        for l in m + 1..=l_max {
            let lf = l as f64;
            let a = ((4.0 * lf * lf - 1.0) / (lf * lf - mf * mf)).sqrt();
            let prev2 = if l >= m + 2 { column[l - 2] } else { 0.0 };
            let bb = (((lf - 1.0) * (lf - 1.0) - mf * mf) / (4.0 * (lf - 1.0) * (lf - 1.0) - 1.0)).sqrt();
            column[l] = a * (z * column[l - 1] - bb * prev2);
        }
    }
}

/// e^(−r) i_l(r) for l = 0..=`l_max` into `out`, the modified spherical Bessel functions
/// (i_0 = sinh r / r). Upward recurrence where it is stable (r above l_max), Miller's backward
/// recurrence normalised by i_0 otherwise; the series below r = 1e-3.
pub fn scaled_spherical_bessel_i(r: f64, l_max: usize, out: &mut [f64]) {
    if r < 1e-3 {
        // i_l(r) = r^l / (2l+1)!! [1 + (r²/2)/(2l+3) + (r²/2)²/(2 (2l+3)(2l+5))], times e^−r.
        let h = 0.5 * r * r;
        let e = (-r).exp();
        let mut lead = 1.0; // r^l / (2l+1)!!
        for (l, o) in out.iter_mut().enumerate().take(l_max + 1) {
            if l > 0 {
                lead *= r / (2 * l + 1) as f64;
            }
            let (a, b) = ((2 * l + 3) as f64, (2 * l + 5) as f64);
            *o = e * lead * (1.0 + h / a + h * h / (2.0 * a * b));
        }
        return;
    }
    let e2 = (-2.0 * r).exp();
    let inv_r = 1.0 / r;
    let i0 = (1.0 - e2) * 0.5 * inv_r;
    if r > l_max as f64 + 1.0 {
        out[0] = i0;
        if l_max >= 1 {
            out[1] = (1.0 + e2) * 0.5 * inv_r - i0 * inv_r;
        }
        for l in 1..l_max {
            out[l + 1] = out[l - 1] - (2 * l + 1) as f64 * inv_r * out[l];
        }
        return;
    }
    let start = l_max + 30;
    let (mut above, mut here) = (0.0f64, 1e-280f64); // t_{l+1}, t_l at l = start
    for l in (1..=start).rev() {
        let below = above + (2 * l + 1) as f64 * inv_r * here;
        (above, here) = (here, below);
        if l - 1 <= l_max {
            out[l - 1] = here;
        }
        if here.abs() > 1e250 {
            // Rescale what is stored and the recurrence.
            above *= 1e-250;
            here *= 1e-250;
            for o in out.iter_mut().take(l_max + 1).skip(l - 1) {
                *o *= 1e-250;
            }
        }
    }
    let norm = i0 / out[0];
    for o in out.iter_mut().take(l_max + 1) {
        *o *= norm;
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
