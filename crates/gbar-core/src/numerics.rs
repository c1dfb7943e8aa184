//! Small numerical tools shared by the physics and statistics modules.

/// Gauss–Legendre nodes and weights on [−1, 1] with `n` points (Newton iteration on P_n,
/// Golub–Welsch-free; accurate to rounding for n up to a few hundred).
pub fn gauss_legendre(n: usize) -> (Vec<f64>, Vec<f64>) {
    assert!(n >= 1, "gauss_legendre needs at least one node");
    let mut x = vec![0.0; n];
    let mut w = vec![0.0; n];
    let nf = n as f64;
    for i in 0..n.div_ceil(2) {
        // Tricomi's initial guess for the i-th root.
        let mut z = (std::f64::consts::PI * (i as f64 + 0.75) / (nf + 0.5)).cos();
        let mut dp = 0.0;
        for _ in 0..100 {
            let (mut p0, mut p1) = (1.0, z);
            for k in 2..=n {
                let kf = k as f64;
                let p2 = ((2.0 * kf - 1.0) * z * p1 - (kf - 1.0) * p0) / kf;
                p0 = p1;
                p1 = p2;
            }
            let pn = if n == 1 { z } else { p1 };
            let pn1 = if n == 1 { 1.0 } else { p0 };
            dp = nf * (z * pn - pn1) / (z * z - 1.0);
            let dz = pn / dp;
            z -= dz;
            if dz.abs() < 1e-16 {
                break;
            }
        }
        if n == 1 {
            dp = 1.0;
            z = 0.0;
        }
        x[i] = -z;
        x[n - 1 - i] = z;
        let wi = 2.0 / ((1.0 - z * z) * dp * dp);
        w[i] = wi;
        w[n - 1 - i] = wi;
    }
    if n == 1 {
        w[0] = 2.0;
    }
    (x, w)
}

/// ln(e^a + e^b) without overflow.
#[inline]
pub fn log_add_exp(a: f64, b: f64) -> f64 {
    if a == f64::NEG_INFINITY {
        return b;
    }
    if b == f64::NEG_INFINITY {
        return a;
    }
    let m = a.max(b);
    m + ((a - m).exp() + (b - m).exp()).ln()
}

/// SplitMix64 finaliser: a bijective 64-bit mixer (Steele, Lea & Flood 2014).
#[inline]
pub fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Real roots of a x³ + b x² + c x + d = 0 (a ≠ 0), polished by Newton steps.
pub fn cubic_roots(a: f64, b: f64, c: f64, d: f64) -> ([f64; 3], usize) {
    let (p, q, r) = (b / a, c / a, d / a);
    // Depressed cubic x = y − p/3: y³ + P y + Q = 0.
    let big_p = q - p * p / 3.0;
    let big_q = 2.0 * p * p * p / 27.0 - p * q / 3.0 + r;
    let shift = -p / 3.0;
    let mut roots = [0.0; 3];
    let disc = (big_q / 2.0).powi(2) + (big_p / 3.0).powi(3);
    let n = if disc > 0.0 {
        let s = disc.sqrt();
        roots[0] = (-big_q / 2.0 + s).cbrt() + (-big_q / 2.0 - s).cbrt() + shift;
        1
    } else {
        // Three real roots (trigonometric form).
        let m = 2.0 * (-big_p / 3.0).max(0.0).sqrt();
        let arg = if m == 0.0 {
            0.0
        } else {
            (3.0 * big_q / (big_p * m)).clamp(-1.0, 1.0)
        };
        let theta = arg.acos() / 3.0;
        for (k, root) in roots.iter_mut().enumerate() {
            *root = m * (theta - 2.0 * std::f64::consts::PI * k as f64 / 3.0).cos() + shift;
        }
        3
    };
    for x in roots[..n].iter_mut() {
        for _ in 0..3 {
            let f = ((a * *x + b) * *x + c) * *x + d;
            let df = (3.0 * a * *x + 2.0 * b) * *x + c;
            if df != 0.0 {
                *x -= f / df;
            }
        }
    }
    (roots, n)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gauss_legendre_integrates_polynomials_exactly() {
        for n in [1, 2, 5, 24, 64] {
            let (x, w) = gauss_legendre(n);
            // ∫_{-1}^{1} x^k dx = 2/(k+1) for even k, 0 for odd k, exact for k < 2n.
            for k in 0..(2 * n) {
                let got: f64 = x.iter().zip(&w).map(|(x, w)| w * x.powi(k as i32)).sum();
                let want = if k % 2 == 0 { 2.0 / (k as f64 + 1.0) } else { 0.0 };
                assert!((got - want).abs() < 1e-13, "n={n} k={k}: {got} vs {want}");
            }
        }
    }
}

/// The Chebyshev coefficients c_j = (2 − δ_j0)/n Σ_k v_k cos(π j (k + ½)/n) of the values v_k
/// at the n Chebyshev points of the first kind, cos(π (k + ½)/n). The cosine matrix is computed
/// once per n up to 64 (the per-event tables of [`crate::likelihood::reflected_table`] take many).
pub fn chebyshev_coefficients(values: &[f64]) -> Vec<f64> {
    use std::sync::OnceLock;
    const CACHED: usize = 64;
    static MATRICES: [OnceLock<Vec<f64>>; CACHED + 1] = [const { OnceLock::new() }; CACHED + 1];
    let n = values.len();
    let make = || {
        let nf = n as f64;
        (0..n * n)
            .map(|i| {
                let (j, k) = (i / n, i % n);
                (std::f64::consts::PI * j as f64 * (k as f64 + 0.5) / nf).cos() * if j == 0 { 1.0 } else { 2.0 } / nf
            })
            .collect::<Vec<f64>>()
    };
    let owned;
    let m: &[f64] = if n <= CACHED {
        MATRICES[n].get_or_init(make)
    } else {
        owned = make();
        &owned
    };
    (0..n).map(|j| (0..n).map(|k| m[j * n + k] * values[k]).sum()).collect()
}

/// A Chebyshev interpolant of a smooth function on [a, b]: f(x) ≈ Σ_k c_k T_k(u),
/// u = (2x − a − b)/(b − a).
#[derive(Debug, Clone, PartialEq)]
pub struct Chebyshev {
    a: f64,
    b: f64,
    coeffs: Vec<f64>,
}

impl Chebyshev {
    /// The `n` Chebyshev points of the first kind on [a, b], x_k = (a+b)/2 + (b−a)/2 cos(π(k+½)/n).
    pub fn nodes(a: f64, b: f64, n: usize) -> Vec<f64> {
        (0..n)
            .map(|k| 0.5 * (a + b) + 0.5 * (b - a) * (std::f64::consts::PI * (k as f64 + 0.5) / n as f64).cos())
            .collect()
    }

    /// Interpolate `f` at `n` Chebyshev points of the first kind; `None` if a value is not finite.
    pub fn fit(a: f64, b: f64, n: usize, f: impl Fn(f64) -> f64) -> Option<Chebyshev> {
        let mut values = Vec::with_capacity(n);
        for x in Chebyshev::nodes(a, b, n) {
            let v = f(x);
            if !v.is_finite() {
                return None;
            }
            values.push(v);
        }
        Some(Chebyshev::from_values(a, b, &values))
    }

    /// The interpolant through `values` at the points of [`Chebyshev::nodes`]`(a, b, values.len())`.
    pub fn from_values(a: f64, b: f64, values: &[f64]) -> Chebyshev {
        Chebyshev {
            a,
            b,
            coeffs: chebyshev_coefficients(values),
        }
    }

    /// Fit with 8, 16, 32 points until the interpolant matches `f` to `tolerance` (absolute) at
    /// the midpoints between nodes; `None` when 32 points do not suffice or `f` is not finite.
    pub fn fit_checked(a: f64, b: f64, tolerance: f64, f: impl Fn(f64) -> f64) -> Option<Chebyshev> {
        for n in [8usize, 16, 32] {
            let c = Chebyshev::fit(a, b, n, &f)?;
            if c.matches_at_midpoints(&f, tolerance) {
                return Some(c);
            }
        }
        None
    }

    /// Whether the interpolant matches `f` to `tolerance` (absolute) at the midpoints between
    /// its nodes (where `f` must be finite).
    pub fn matches_at_midpoints(&self, f: impl Fn(f64) -> f64, tolerance: f64) -> bool {
        let (a, b, n) = (self.a, self.b, self.coeffs.len());
        (0..n).all(|k| {
            let u = (std::f64::consts::PI * (k as f64 + 1.0) / n as f64).cos();
            let x = 0.5 * (a + b) + 0.5 * (b - a) * u;
            let v = f(x);
            v.is_finite() && (self.eval(x) - v).abs() <= tolerance
        })
    }

    /// Value at x (Clenshaw recurrence).
    #[inline]
    pub fn eval(&self, x: f64) -> f64 {
        let u = (2.0 * x - self.a - self.b) / (self.b - self.a);
        let (mut b1, mut b2) = (0.0, 0.0);
        for &c in self.coeffs[1..].iter().rev() {
            let b0 = 2.0 * u * b1 - b2 + c;
            b2 = b1;
            b1 = b0;
        }
        u * b1 - b2 + self.coeffs[0]
    }

    /// Values at every point of `xs` into `out` (the recurrence runs over all points at once,
    /// which the compiler vectorises).
    pub fn eval_many(&self, xs: &[f64], out: &mut [f64]) {
        let n = xs.len();
        let scale = 2.0 / (self.b - self.a);
        let shift = (self.a + self.b) / (self.b - self.a);
        let mut u = vec![0.0; n];
        let mut b1 = vec![0.0; n];
        let mut b2 = vec![0.0; n];
        for i in 0..n {
            u[i] = xs[i] * scale - shift;
        }
        for &c in self.coeffs[1..].iter().rev() {
            for i in 0..n {
                let b0 = 2.0 * u[i] * b1[i] - b2[i] + c;
                b2[i] = b1[i];
                b1[i] = b0;
            }
        }
        for i in 0..n {
            out[i] = u[i] * b1[i] - b2[i] + self.coeffs[0];
        }
    }
}

#[cfg(test)]
mod chebyshev_tests {
    use super::*;

    #[test]
    fn chebyshev_interpolates_a_smooth_function() {
        let f = |x: f64| (-(x - 9.8).powi(2) / 0.5).exp() + x.ln();
        let c = Chebyshev::fit_checked(8.81, 10.81, 1e-11, f).expect("smooth");
        let xs: Vec<f64> = (0..601).map(|k| 8.81 + 2.0 * k as f64 / 600.0).collect();
        let mut out = vec![0.0; xs.len()];
        c.eval_many(&xs, &mut out);
        for (x, y) in xs.iter().zip(&out) {
            assert!((y - f(*x)).abs() < 1e-10, "{x}: {y} vs {}", f(*x));
            assert!((c.eval(*x) - y).abs() < 1e-13);
        }
    }
}
