//! The spread of the detected time around the time of flight, the kernel every current is
//! convolved with: T = t + t0 + ε, with t0 the photodetachment time (logistic of scale τ, the
//! seed's eq. logistic) and ε the detector's time error (Gaussian of standard deviation σ_t,
//! `[detector] time_resolution_s`). Its density is k = δ_τ ⊛ N(0, σ_t²):
//!
//!   J(R, T) = ∫ j(R, T − s) k(s) ds.
//!
//! Without a time resolution k is the logistic density itself and the likelihood uses the
//! logistic's own Gauss rules ([`crate::likelihood::logistic_gauss`]); this module is then not
//! consulted. With one, k and its distribution function H are tabulated once (their logarithms
//! on a fine lattice of |s|, interpolated by cubic Lagrange polynomials), from a 32-point
//! Gauss–Hermite rule over ε when σ_t ≤ τ (the logistic is the smooth factor), else Gauss–Legendre
//! panels over t0 (the Gaussian is). k is symmetric: H(−s) = 1 − H(s).

use std::f64::consts::PI;
use std::sync::Arc;

use crate::numerics::gauss_legendre;
use crate::physics::photodetachment::{Photodetachment, logistic_cdf};

/// The largest σ_t / τ the tabulated kernel and the likelihood's quadrature are validated for.
pub const MAX_RESOLUTION_OVER_TAU: f64 = 3.0;

/// Lattice points on each half of the window.
const TABLE_POINTS: usize = 4096;

/// Nodes of the Gauss–Hermite rule over ε.
const HERMITE_NODES: usize = 32;

/// The time kernel of a configuration.
#[derive(Debug, Clone)]
pub struct TimeKernel {
    pub tau_s: f64,
    pub sigma_s: f64,
    table: Option<Arc<Table>>,
}

/// ln k(i h) and ln H(−i h), i = 0 … TABLE_POINTS.
#[derive(Debug)]
struct Table {
    h: f64,
    ln_density: Vec<f64>,
    ln_cdf_left: Vec<f64>,
}

/// Probabilists' Gauss–Hermite rule (weight the standard normal density, unit mass) by
/// Golub–Welsch: the eigenvalues of the Jacobi matrix of the Hermite polynomials are the nodes,
/// the squared first components of its eigenvectors the weights.
pub fn gauss_hermite(n: usize) -> (Vec<f64>, Vec<f64>) {
    let mut m = nalgebra::DMatrix::<f64>::zeros(n, n);
    for k in 1..n {
        let b = (k as f64).sqrt();
        m[(k, k - 1)] = b;
        m[(k - 1, k)] = b;
    }
    let e = nalgebra::SymmetricEigen::new(m);
    let mut pairs: Vec<(f64, f64)> = (0..n)
        .map(|i| (e.eigenvalues[i], e.eigenvectors[(0, i)].powi(2)))
        .collect();
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
    pairs.into_iter().unzip()
}

/// The standard normal distribution function, Φ(x) = erfc(−x/√2)/2.
fn normal_cdf(x: f64) -> f64 {
    0.5 * libm::erfc(-x / std::f64::consts::SQRT_2)
}

impl TimeKernel {
    pub fn new(tau_s: f64, sigma_s: f64) -> TimeKernel {
        let mut k = TimeKernel {
            tau_s,
            sigma_s,
            table: None,
        };
        if sigma_s > 0.0 && tau_s > 0.0 {
            k.table = Some(Arc::new(k.tabulate()));
        }
        k
    }

    /// No spread at all: J(R, T) = j(R, T).
    pub fn is_delta(&self) -> bool {
        self.tau_s == 0.0 && self.sigma_s == 0.0
    }

    /// Whether the detector's time resolution is in (else k is the logistic alone).
    pub fn has_resolution(&self) -> bool {
        self.sigma_s > 0.0
    }

    /// Half-width of the convolution window in s: beyond it k is below ~e^−25 of its peak
    /// (25 τ for the logistic alone; the Gaussian adds 8 σ_t, and its tilt of the logistic's
    /// exponential tail σ_t²/2τ).
    pub fn window_s(&self) -> f64 {
        let (t, s) = (self.tau_s, self.sigma_s);
        if s == 0.0 {
            crate::likelihood::WINDOW_TAUS * t
        } else if t == 0.0 {
            8.0 * s
        } else {
            25.0 * t + 8.0 * s + s * s / (2.0 * t)
        }
    }

    /// A time scale of the kernel, for lattices that must resolve it: max(τ, σ_t) (exactly τ
    /// without a time resolution).
    pub fn scale_s(&self) -> f64 {
        self.tau_s.max(self.sigma_s)
    }

    /// k(s), from first principles (the table is built from it).
    fn density_direct(&self, s: f64) -> f64 {
        let (tau, sigma) = (self.tau_s, self.sigma_s);
        let pd = Photodetachment { tau_s: tau };
        if sigma == 0.0 {
            return pd.density(s);
        }
        let phi = |x: f64| (-0.5 * x * x).exp() / (2.0 * PI).sqrt();
        if tau == 0.0 {
            return phi(s / sigma) / sigma;
        }
        if sigma <= tau {
            let (z, w) = hermite();
            z.iter().zip(w).map(|(z, w)| w * pd.density(s - sigma * z)).sum()
        } else {
            over_logistic(tau, self.logistic_range_s(), |u| phi((s - u) / sigma) / sigma)
        }
    }

    /// H(s) = P(t0 + ε ≤ s), from first principles.
    fn cdf_direct(&self, s: f64) -> f64 {
        let (tau, sigma) = (self.tau_s, self.sigma_s);
        if sigma == 0.0 {
            return logistic_cdf(s, tau);
        }
        if tau == 0.0 {
            return normal_cdf(s / sigma);
        }
        if sigma <= tau {
            let (z, w) = hermite();
            z.iter().zip(w).map(|(z, w)| w * logistic_cdf(s - sigma * z, tau)).sum()
        } else {
            over_logistic(tau, self.logistic_range_s(), |u| normal_cdf((s - u) / sigma))
        }
    }

    /// The t0 that matter for k(s) within the window: up to where the Gaussian tilts the
    /// logistic's tail (s − σ²/τ) and 10 σ beyond, then 15 τ of the logistic (e^−15 of it).
    fn logistic_range_s(&self) -> f64 {
        self.window_s() + 10.0 * self.sigma_s + 15.0 * self.tau_s
    }

    fn tabulate(&self) -> Table {
        let h = self.window_s() / TABLE_POINTS as f64;
        let ln_density = (0..=TABLE_POINTS + 3)
            .map(|i| self.density_direct(i as f64 * h).ln())
            .collect();
        let ln_cdf_left = (0..=TABLE_POINTS + 3)
            .map(|i| self.cdf_direct(-(i as f64) * h).ln())
            .collect();
        Table {
            h,
            ln_density,
            ln_cdf_left,
        }
    }

    /// k(s): 0 beyond the window.
    pub fn density(&self, s: f64) -> f64 {
        match &self.table {
            None => self.density_direct(s),
            Some(t) if s.abs() <= self.window_s() => interpolate(&t.ln_density, s.abs() / t.h).exp(),
            Some(_) => 0.0,
        }
    }

    /// H(s), and 1 − H(s), each to its own relative precision (the tails of both matter).
    fn cdf_and_complement(&self, s: f64) -> (f64, f64) {
        let left = |x: f64| -> f64 {
            // H(−x), x ≥ 0.
            match &self.table {
                None => self.cdf_direct(-x),
                Some(t) if x <= self.window_s() => interpolate(&t.ln_cdf_left, x / t.h).exp(),
                Some(_) => 0.0,
            }
        };
        if s <= 0.0 {
            let c = left(-s);
            (c, 1.0 - c)
        } else {
            let c = left(s);
            (1.0 - c, c)
        }
    }

    /// H(s).
    pub fn cdf(&self, s: f64) -> f64 {
        self.cdf_and_complement(s).0
    }

    /// H(x) − H(y) for x ≥ y, without the cancellation of two values near 1.
    pub fn cdf_difference(&self, x: f64, y: f64) -> f64 {
        let (hx, cx) = self.cdf_and_complement(x);
        let (hy, cy) = self.cdf_and_complement(y);
        if y > 0.0 { cy - cx } else { hx - hy }
    }

    /// The three-point rule ∫ f(T − s) k(s) ds ≈ w0 f(T) + w1 [f(T − d) + f(T + d)], exact for
    /// polynomials of degree 5 (k symmetric with moments m2 = π²τ²/3 + σ², m4 = 7π⁴τ⁴/15 +
    /// 6 (π²τ²/3) σ² + 3σ⁴): d² = m4/m2, w1 = m2²/(2 m4). (d, w0, w1).
    pub fn whole_line_rule(&self) -> (f64, f64, f64) {
        let (t2, s2) = (self.tau_s * self.tau_s, self.sigma_s * self.sigma_s);
        let m2l = PI * PI * t2 / 3.0;
        let m2 = m2l + s2;
        let m4 = 7.0 * PI.powi(4) * t2 * t2 / 15.0 + 6.0 * m2l * s2 + 3.0 * s2 * s2;
        let w1 = m2 * m2 / (2.0 * m4);
        ((m4 / m2).sqrt(), 1.0 - 2.0 * w1, w1)
    }
}

/// The Gauss–Hermite rule of [`HERMITE_NODES`] nodes, computed once.
pub fn hermite_rule() -> &'static (Vec<f64>, Vec<f64>) {
    hermite()
}

fn hermite() -> &'static (Vec<f64>, Vec<f64>) {
    static RULE: std::sync::OnceLock<(Vec<f64>, Vec<f64>)> = std::sync::OnceLock::new();
    RULE.get_or_init(|| gauss_hermite(HERMITE_NODES))
}

/// ∫ f(u) δ_τ(u) du over |u| ≤ `range`, by 8-point Gauss–Legendre on panels of width τ.
fn over_logistic(tau: f64, range: f64, f: impl Fn(f64) -> f64) -> f64 {
    let (x, w) = gauss_legendre(8);
    let pd = Photodetachment { tau_s: tau };
    let panels = (range / tau).ceil() as i64;
    let mut sum = 0.0;
    for p in -panels..panels {
        let (a, b) = (p as f64 * tau, (p + 1) as f64 * tau);
        let (mid, half) = (0.5 * (a + b), 0.5 * (b - a));
        for (xi, wi) in x.iter().zip(&w) {
            let u = mid + half * xi;
            sum += half * wi * pd.density(u) * f(u);
        }
    }
    sum
}

/// Cubic Lagrange interpolation of `v` (on the lattice 0, 1, 2, …) at `x` ≥ 0.
fn interpolate(v: &[f64], x: f64) -> f64 {
    let i = (x.floor() as usize).clamp(1, v.len() - 3);
    let t = x - i as f64;
    let (a, b, c, d) = (v[i - 1], v[i], v[i + 1], v[i + 2]);
    // Nodes at −1, 0, 1, 2 relative to i.
    -a * t * (t - 1.0) * (t - 2.0) / 6.0 + b * (t + 1.0) * (t - 1.0) * (t - 2.0) / 2.0
        - c * (t + 1.0) * t * (t - 2.0) / 2.0
        + d * (t + 1.0) * t * (t - 1.0) / 6.0
}

#[cfg(test)]
mod tests {
    use super::*;

    /// ∫ f over [a, b] by composite Simpson with `n` (even) intervals: an independent check.
    fn simpson(a: f64, b: f64, n: usize, f: impl Fn(f64) -> f64) -> f64 {
        let h = (b - a) / n as f64;
        let mut s = f(a) + f(b);
        for i in 1..n {
            s += f(a + i as f64 * h) * if i % 2 == 1 { 4.0 } else { 2.0 };
        }
        s * h / 3.0
    }

    #[test]
    fn the_kernel_is_the_convolution_of_the_logistic_and_the_gaussian() {
        let tau = 200e-6;
        for sigma in [5e-6, 100e-6, 200e-6, 450e-6, 600e-6] {
            let k = TimeKernel::new(tau, sigma);
            let pd = Photodetachment { tau_s: tau };
            let phi = |e: f64| (-0.5 * (e / sigma).powi(2)).exp() / (2.0 * PI).sqrt() / sigma;
            let w = k.window_s();
            // A brute-force convolution at a few points, including the far tails.
            for s in [0.0, 0.3 * tau, -1.7 * tau, 6.0 * tau, 0.5 * w, -0.9 * w] {
                let brute = simpson(-12.0 * sigma, 12.0 * sigma, 20_000, |e| pd.density(s - e) * phi(e));
                let rel = k.density(s) / brute - 1.0;
                assert!(rel.abs() < 1e-7, "σ = {sigma}: k({s}) off by {rel:e}");
                let cdf = simpson(-12.0 * sigma, 12.0 * sigma, 20_000, |e| {
                    logistic_cdf(s - e, tau) * phi(e)
                });
                let (h, c) = k.cdf_and_complement(s);
                assert!(
                    (h / cdf - 1.0).abs() < 1e-7,
                    "σ = {sigma}: H({s}) = {h:e}, brute {cdf:e}"
                );
                let complement = simpson(-12.0 * sigma, 12.0 * sigma, 20_000, |e| {
                    logistic_cdf(e - s, tau) * phi(e)
                });
                assert!(
                    (c / complement - 1.0).abs() < 1e-7,
                    "σ = {sigma}: 1 − H({s}) = {c:e}, brute {complement:e}"
                );
            }
            // Unit mass, and the variance π²τ²/3 + σ² (both by the table, over the window).
            let mass = simpson(-w, w, 40_000, |s| k.density(s));
            assert!((mass - 1.0).abs() < 1e-8, "σ = {sigma}: mass {mass}");
            let var = simpson(-w, w, 40_000, |s| s * s * k.density(s));
            let expected = PI * PI * tau * tau / 3.0 + sigma * sigma;
            assert!((var / expected - 1.0).abs() < 1e-7, "σ = {sigma}: variance {var:e}");
            // The whole-line rule is exact for s⁴ (the fourth moment).
            let (d, w0, w1) = k.whole_line_rule();
            let m4 = simpson(-w, w, 40_000, |s| s.powi(4) * k.density(s));
            assert!(((2.0 * w1 * d.powi(4)) / m4 - 1.0).abs() < 1e-6 && (w0 + 2.0 * w1 - 1.0).abs() < 1e-15);
        }
    }

    #[test]
    fn a_gaussian_alone_and_no_resolution_are_the_limits() {
        let k = TimeKernel::new(0.0, 1e-4);
        assert!((k.density(1e-4) * 1e-4 * (2.0 * PI).sqrt() - (-0.5f64).exp()).abs() < 1e-15);
        assert!((k.cdf(-1e-4) - 0.158_655_253_931_457_05).abs() < 1e-15);
        let l = TimeKernel::new(2e-4, 0.0);
        assert!(!l.has_resolution() && !l.is_delta());
        assert_eq!(l.cdf(3e-4), logistic_cdf(3e-4, 2e-4));
        // The whole-line rule of the logistic alone is the logistic's own.
        let (d, w0, w1) = l.whole_line_rule();
        assert!((d / (crate::likelihood::logistic_gauss::WHOLE_NODE * 2e-4) - 1.0).abs() < 1e-14);
        assert!((w0 - 16.0 / 21.0).abs() < 1e-14 && (w1 - 5.0 / 42.0).abs() < 1e-14);
    }

    #[test]
    fn gauss_hermite_integrates_the_normal_moments() {
        let (z, w) = gauss_hermite(HERMITE_NODES);
        let m = |p: i32| z.iter().zip(&w).map(|(z, w)| w * z.powi(p)).sum::<f64>();
        assert!((m(0) - 1.0).abs() < 1e-13 && m(1).abs() < 1e-13);
        assert!((m(2) - 1.0).abs() < 1e-12 && (m(4) - 3.0).abs() < 1e-11 && (m(6) - 15.0).abs() < 1e-10);
    }
}
