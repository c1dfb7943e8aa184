//! The detector's position resolution in the likelihood (`[detector] position_resolution_m`,
//! σ_x): the current at a reported point R is the current at the true points R + δ averaged
//! over the Gaussian error δ along the surface,
//!
//!   J_σ(R, T) = ∫ d²δ φ_σ(δ) J(R + δ, T),
//!
//! J being the current of a perfect position (with the time spread, [`crate::likelihood::time_kernel`]).
//!
//! What makes J vary on the scale of σ_x (a millimetre) is the shadow: λ(R + δ, t) jumps where the
//! path's q = ½ g t² crosses a boundary q_b(R + δ) of the allowed set A_{R+δ}
//! ([`crate::likelihood::shadow`]); j0 varies on the scale of the chamber. So, to first order in
//! the variation of j0 and with each boundary linear over the reach of δ (q_b(R + δ) ≈ q_b +
//! ∇q_b·δ; exact for the disks' rims on the wall, where q_b is linear in z),
//!
//!   J_σ(R, T) = e(R) ∫ dt k(T − t) [ j0(R, t) m(q(t)) + σ Σ_b ±φ(x_b) ∂_b j0(R, t) ],
//!
//! - m(q) = P_δ(q ∈ A_{R+δ}) = Σ_intervals Φ((q − q̄_lo)/s_lo) − Φ((q − q̄_hi)/s_hi), s_b = σ |∇q_b|,
//!   q̄_b = q_b + ½ σ² ∇²q_b the mean of q_b(R + δ) to second order (the floor's and the
//!   ceiling's rims are curved in ρ and, along the azimuth, in δ): the allowed set smoothed by
//!   the resolution, a function of q alone, so of (t, g) only through ½ g t² (computed once per
//!   event for every g);
//! - x_b = (q − q_b)/s_b; the sign is − for a lower end, + for an upper one; ∂_b j0 is the
//!   derivative of j0 along the surface in the direction of ∇q_b: the first-order term of j0's
//!   variation, which does not cancel where the shadow cuts the Gaussian;
//! - e(R) the detector's truncation at the surface's edges (a point drawn beyond an edge is drawn
//!   again, see [`crate::physics::detector`]): e = ∫_0^∞ φ(x − y)/Φ(y) dy with x the distance to
//!   the edge in σ, 1 beyond 8 σ (j0 taken constant over σ there).
//!
//! The seed-style `fast` mode takes J_σ ≈ e j0(R, T) Σ_intervals [H_lo(T − t_lo) − H_hi(T − t_hi)]:
//! each step in time smoothed by the time kernel and by a Gaussian of σ_b = s_b / |g t_b| (the
//! step's own time spread, from its slope dq/dt = g t), H_b the distribution function of the two.
//!
//! Not modelled: a boundary that appears or vanishes within the reach of δ (a change of the
//! allowed set's shape there), and the second-order variation of j0 (σ_x² ∂²j0 / j0).

use crate::event::Surface;
use crate::likelihood::shadow::AllowedQ;
use crate::numerics::gauss_legendre;
use crate::physics::detector::{distance_to_edge_m, moved_along};
use crate::physics::geometry::{Geometry, Vec3};
use crate::physics::photodetachment::logistic_cdf;

/// The largest σ_x the likelihood takes (larger ones are simulated, not analysed): the model is
/// checked against a brute-force average up to 3 mm and unbiased at 2 mm (tests/gbar/
/// position_resolution.rs); at 25 mm (a tenth of the chamber's radius) `fast` was measured biased
/// by +0.06 m/s².
pub const MAX_POSITION_RESOLUTION_M: f64 = 5e-3;

/// Beyond this many σ a boundary's smoothing, and an edge's truncation, are taken as complete.
pub const REACH_SIGMAS: f64 = 8.0;

/// Step (m) of the finite differences along the surface: first derivatives.
const STEP_M: f64 = 1e-6;

/// Step (m) of the second differences (larger: they divide by its square).
const STEP2_M: f64 = 1e-4;

/// One end of an allowed interval of q, with how it moves along the surface.
#[derive(Debug, Clone, PartialEq)]
pub struct End {
    /// q̄_b, m: q_b at R and its mean over the position error (±∞ for an unbounded end).
    pub q_m: f64,
    /// s_b = σ |∇q_b|, m: the spread of q_b over the position error (0: a sharp end).
    pub spread_m: f64,
    /// Where j0 is taken for its derivative along ∇q_b: R ± h ê_b with the surface's normals
    /// there, and h.
    pub ahead: (Vec3, Vec3),
    pub behind: (Vec3, Vec3),
    pub h_m: f64,
}

impl End {
    fn unbounded(q_m: f64) -> End {
        End {
            q_m,
            spread_m: 0.0,
            ahead: (Vec3::zeros(), Vec3::zeros()),
            behind: (Vec3::zeros(), Vec3::zeros()),
            h_m: 0.0,
        }
    }

    /// P(q_b(R + δ) < q): Φ((q − q_b)/s_b), a step for a sharp end; 0 or 1 beyond
    /// [`REACH_SIGMAS`] (as in `fast` mode: a point farther into the shadow is not explained by
    /// the resolution, and is not allowed to steer the likelihood by its Gaussian tail).
    #[inline]
    pub fn below(&self, q: f64) -> f64 {
        if self.spread_m > 0.0 && (q - self.q_m).abs() < REACH_SIGMAS * self.spread_m {
            normal_cdf((q - self.q_m) / self.spread_m)
        } else if q > self.q_m {
            1.0
        } else {
            0.0
        }
    }

    /// φ(x_b) = φ((q − q_b)/s_b), the weight of the first-order term; 0 for a sharp end.
    #[inline]
    pub fn density_factor(&self, q: f64) -> f64 {
        if self.spread_m > 0.0 && (q - self.q_m).abs() < REACH_SIGMAS * self.spread_m {
            let x = (q - self.q_m) / self.spread_m;
            (-0.5 * x * x).exp() / (2.0 * std::f64::consts::PI).sqrt()
        } else {
            0.0
        }
    }

    /// The time t_b > 0 at which q(t) = ½ g t² = q_b, if any.
    #[inline]
    pub fn time_s(&self, g: f64) -> Option<f64> {
        let r = 2.0 * self.q_m / g;
        (r.is_finite() && r > 0.0).then(|| r.sqrt())
    }

    /// The standard deviation in time of the step at t_b: s_b / |dq/dt| = s_b / |g t_b|.
    #[inline]
    pub fn time_spread_s(&self, g: f64, t_b: f64) -> f64 {
        self.spread_m / (g * t_b).abs()
    }
}

/// The g-independent part of the position resolution at one event.
#[derive(Debug, Clone, PartialEq)]
pub struct Smearing {
    pub sigma_m: f64,
    /// The allowed intervals of q with their ends.
    pub intervals: Vec<(End, End)>,
    /// e(R), the truncation at the surface's edge.
    pub edge_factor: f64,
}

/// The finite ends of `a` in order, each marked lower (true) or upper.
fn finite_ends(a: &AllowedQ) -> Vec<(f64, bool)> {
    let mut out = Vec::with_capacity(2 * a.intervals.len());
    for &(lo, hi) in &a.intervals {
        if lo.is_finite() {
            out.push((lo, true));
        }
        if hi.is_finite() {
            out.push((hi, false));
        }
    }
    out
}

/// Whether two lists of ends have the same shape (the same ends, in the same roles).
fn same_shape(a: &[(f64, bool)], b: &[(f64, bool)]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.1 == y.1)
}

impl Smearing {
    /// The smearing at the reported point `r_m` of `surface`, of allowed set `allowed`.
    pub fn new(geometry: &Geometry, surface: Surface, r_m: &Vec3, allowed: &AllowedQ, sigma_m: f64) -> Smearing {
        let ends = finite_ends(allowed);
        // ∂q_b/∂u and ∂q_b/∂v by central differences (one-sided where the shape changes within
        // a step; 0 where it changes on both sides).
        let at = |du: f64, dv: f64| {
            let p = moved_along(geometry, surface, r_m, du, dv);
            finite_ends(&geometry.allowed_q(surface, &p))
        };
        let h = STEP_M;
        let derivative = |plus: Vec<(f64, bool)>, minus: Vec<(f64, bool)>| -> Vec<f64> {
            match (same_shape(&plus, &ends), same_shape(&minus, &ends)) {
                (true, true) => plus.iter().zip(&minus).map(|(p, m)| (p.0 - m.0) / (2.0 * h)).collect(),
                (true, false) => plus.iter().zip(&ends).map(|(p, e)| (p.0 - e.0) / h).collect(),
                (false, true) => ends.iter().zip(&minus).map(|(e, m)| (e.0 - m.0) / h).collect(),
                (false, false) => vec![0.0; ends.len()],
            }
        };
        let du = derivative(at(h, 0.0), at(-h, 0.0));
        let dv = derivative(at(0.0, h), at(0.0, -h));
        // ∇²q_b by second differences (0 where the shape changes within their step).
        let h2 = STEP2_M.min(sigma_m);
        let second = |plus: Vec<(f64, bool)>, minus: Vec<(f64, bool)>| -> Vec<f64> {
            if same_shape(&plus, &ends) && same_shape(&minus, &ends) {
                plus.iter()
                    .zip(&minus)
                    .zip(&ends)
                    .map(|((p, m), e)| (p.0 - 2.0 * e.0 + m.0) / (h2 * h2))
                    .collect()
            } else {
                vec![0.0; ends.len()]
            }
        };
        let d2u = second(at(h2, 0.0), at(-h2, 0.0));
        let d2v = second(at(0.0, h2), at(0.0, -h2));
        let normal = |p: &Vec3| geometry.chamber_normal(surface, p);
        let mut finite = ends.iter().enumerate().map(|(i, &(q, _))| {
            let slope = du[i].hypot(dv[i]);
            let (eu, ev) = if slope > 0.0 {
                (du[i] / slope, dv[i] / slope)
            } else {
                (0.0, 0.0)
            };
            // j0's derivative along ê over a step small against σ and the scale of j0.
            let hd = 1e-3 * sigma_m;
            let ahead = moved_along(geometry, surface, r_m, hd * eu, hd * ev);
            let behind = moved_along(geometry, surface, r_m, -hd * eu, -hd * ev);
            End {
                q_m: q + 0.5 * sigma_m * sigma_m * (d2u[i] + d2v[i]),
                spread_m: sigma_m * slope,
                ahead: (ahead, normal(&ahead)),
                behind: (behind, normal(&behind)),
                h_m: hd,
            }
        });
        let intervals = allowed
            .intervals
            .iter()
            .map(|&(lo, hi)| {
                let lo = if lo.is_finite() {
                    finite.next().expect("an end per finite bound")
                } else {
                    End::unbounded(lo)
                };
                let hi = if hi.is_finite() {
                    finite.next().expect("an end per finite bound")
                } else {
                    End::unbounded(hi)
                };
                (lo, hi)
            })
            .collect();
        let d = distance_to_edge_m(geometry, surface, r_m);
        Smearing {
            sigma_m,
            intervals,
            edge_factor: edge_factor(d / sigma_m),
        }
    }

    /// m(q) = P_δ(q ∈ A_{R+δ}).
    pub fn allowed_probability(&self, q: f64) -> f64 {
        self.intervals.iter().map(|(lo, hi)| lo.below(q) - hi.below(q)).sum()
    }

    /// Every finite end, with the sign of its first-order term (− lower, + upper).
    pub fn ends(&self) -> impl Iterator<Item = (&End, f64)> {
        self.intervals
            .iter()
            .flat_map(|(lo, hi)| [(lo, -1.0), (hi, 1.0)])
            .filter(|(e, _)| e.q_m.is_finite())
    }

    /// Whether some end's smoothed step reaches the times [t_lo, t_hi] at g (beyond
    /// [`REACH_SIGMAS`] of its spread, m is constant there).
    pub fn step_within(&self, g: f64, t_lo: f64, t_hi: f64) -> bool {
        let q = |t: f64| 0.5 * g * t.max(0.0) * t.max(0.0);
        let (qa, qb) = (q(t_lo), q(t_hi));
        let (q_lo, q_hi) = (qa.min(qb), qa.max(qb));
        self.ends().any(|(e, _)| {
            let reach = REACH_SIGMAS * e.spread_m;
            e.q_m + reach >= q_lo && e.q_m - reach <= q_hi
        })
    }
}

/// The standard normal distribution function.
#[inline]
pub fn normal_cdf(x: f64) -> f64 {
    0.5 * libm::erfc(-x / std::f64::consts::SQRT_2)
}

/// e(x) = ∫_0^∞ φ(x − y)/Φ(y) dy: the density of reported points at x σ from an edge, for a
/// uniform true density, when a point drawn beyond the edge is drawn again (1 far from it).
pub fn edge_factor(x: f64) -> f64 {
    if x.is_nan() || x >= REACH_SIGMAS {
        return 1.0;
    }
    let (nodes, weights) = gauss_legendre(8);
    let phi = |z: f64| (-0.5 * z * z).exp() / (2.0 * std::f64::consts::PI).sqrt();
    // Panels of a quarter σ over [0, x + 10]: φ and 1/Φ are smooth on that scale.
    let hi = x.max(0.0) + 10.0;
    let panels = (hi / 0.25).ceil() as usize;
    let w = hi / panels as f64;
    let mut sum = 0.0;
    for p in 0..panels {
        let (c, half) = ((p as f64 + 0.5) * w, 0.5 * w);
        for (xi, wi) in nodes.iter().zip(&weights) {
            let y = c + half * xi;
            sum += half * wi * phi(x - y) / normal_cdf(y);
        }
    }
    sum
}

/// H(s) of the logistic of scale τ convolved with a Gaussian of standard deviation `sigma`:
/// 32-point Gauss–Hermite over the Gaussian when σ ≤ τ; when it is wider, ∫ w(y) Φ((s − τ y)/σ) dy
/// over the logistic: exactly θ below the y where Φ = 1 (to 1e-16), 8-point Gauss–Legendre on
/// panels of at most 2 (w is analytic within π of the real line) up to where Φ = 0. (A Gauss rule
/// of the logistic weight does not do: Φ is a step on the scale σ/τ over the weight's range.)
pub fn logistic_gauss_cdf(s: f64, tau: f64, sigma: f64) -> f64 {
    if sigma == 0.0 {
        return logistic_cdf(s, tau);
    }
    if tau == 0.0 {
        return normal_cdf(s / sigma);
    }
    if sigma <= tau {
        let (z, w) = crate::likelihood::time_kernel::hermite_rule();
        return z.iter().zip(w).map(|(z, w)| w * logistic_cdf(s - sigma * z, tau)).sum();
    }
    const SATURATED: f64 = 8.3;
    let y_a = ((s - SATURATED * sigma) / tau).max(-40.0);
    let y_b = ((s + SATURATED * sigma) / tau).min(40.0);
    let mut sum = logistic_cdf(y_a * tau, tau);
    if y_b <= y_a {
        return sum;
    }
    let panels = ((y_b - y_a) / 2.0).ceil().max(1.0) as usize;
    let width = (y_b - y_a) / panels as f64;
    let (nodes, weights) = panel_rule();
    for p in 0..panels {
        let c = y_a + (p as f64 + 0.5) * width;
        for (xi, wi) in nodes.iter().zip(weights) {
            let y = c + 0.5 * width * xi;
            sum += 0.5 * width * wi * crate::likelihood::logistic_gauss::weight(y) * normal_cdf((s - tau * y) / sigma);
        }
    }
    sum
}

/// The 8-point Gauss–Legendre rule, computed once.
fn panel_rule() -> &'static (Vec<f64>, Vec<f64>) {
    static RULE: std::sync::OnceLock<(Vec<f64>, Vec<f64>)> = std::sync::OnceLock::new();
    RULE.get_or_init(|| gauss_legendre(8))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_edge_factor_keeps_the_reported_points_on_the_surface_and_is_one_far_from_the_edge() {
        // ∫_0^∞ e(x) dx = ∫_0^∞ dy (1/Φ(y)) ∫_0^∞ φ(x − y) dx = ∫_0^∞ dy = the length: a uniform
        // true density keeps its mass. At the edge itself e(0) = ∫_0^∞ φ(y)/Φ(y) dy = ln Φ(∞) −
        // ln Φ(0) = ln 2: fewer points are reported right at the edge, more within a σ of it.
        let (n, h) = (4000, 12.0 / 4000.0);
        let excess: f64 = (0..n).map(|i| (edge_factor((i as f64 + 0.5) * h) - 1.0) * h).sum();
        assert!(excess.abs() < 1e-6, "{excess}");
        assert!(
            (edge_factor(0.0) - std::f64::consts::LN_2).abs() < 1e-10,
            "{}",
            edge_factor(0.0)
        );
        assert!(edge_factor(1.0) > 1.0 && edge_factor(9.0) == 1.0);
        // Near the cut at 8 σ, e − 1 ≈ 1 − Φ(8/√2) ≈ 8e-9.
        assert!((edge_factor(7.9) - 1.0).abs() < 2e-8, "{}", edge_factor(7.9) - 1.0);
    }

    #[test]
    fn the_logistic_gauss_cdf_is_the_convolution() {
        let tau = 100e-6;
        for sigma in [30e-6, 100e-6, 101e-6, 250e-6, 2e-3] {
            for s in [-3.0 * sigma, -tau, 0.0, 0.5 * tau, 2.0 * sigma] {
                // Simpson over the Gaussian, ±12 σ.
                let n = 20_000;
                let h = 24.0 * sigma / n as f64;
                let mut sum = 0.0;
                for k in 0..=n {
                    let e = -12.0 * sigma + k as f64 * h;
                    let w = if k == 0 || k == n {
                        1.0
                    } else if k % 2 == 1 {
                        4.0
                    } else {
                        2.0
                    };
                    let phi = (-0.5 * (e / sigma).powi(2)).exp() / ((2.0 * std::f64::consts::PI).sqrt() * sigma);
                    sum += w * phi * logistic_cdf(s - e, tau);
                }
                let brute = sum * h / 3.0;
                let got = logistic_gauss_cdf(s, tau, sigma);
                assert!((got - brute).abs() < 1e-8, "σ {sigma} s {s}: {got} vs {brute}");
            }
        }
    }
}
