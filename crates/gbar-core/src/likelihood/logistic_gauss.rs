//! Three-point Gauss rules for the logistic weight, whole and truncated.
//!
//! The photodetachment convolution ∫ j0(T − τ y) w(y) dy, w(y) = e^(−y)/(1 + e^(−y))² (the
//! logistic density in units of τ), is needed over the whole line (no step near T) and over a
//! half-line (one step of the shadow within reach). For both, a Gauss rule for the weight itself
//! integrates j0 with three evaluations, exactly for polynomials of degree 5:
//! - whole line: nodes 0, ±π√(7/5), weights 16/21, 5/42 (moments π²/3 and 7π⁴/15);
//! - half-line (y0, ∞): nodes and weights depend on y0; they are computed once on a table of y0
//!   (from the weight's moments, by the orthogonal cubic of the Hankel system) and interpolated
//!   with cubic Lagrange polynomials; the mass θ(−y0) is applied exactly. The half-line
//!   (−∞, y1) follows by the symmetry w(−y) = w(y).
//!
//! A step within reach on both sides (a narrow allowed interval) is left to panel quadrature.

use std::sync::OnceLock;

use crate::numerics::{cubic_roots, gauss_legendre};

/// Half-width of the range of the table, and of the convolution window, in units of τ.
pub const Y_MAX: f64 = 25.0;
/// Table step in y0.
const STEP: f64 = 0.01;

/// Whole-line rule: nodes and weights.
pub const WHOLE_NODE: f64 = std::f64::consts::PI * 1.183_215_956_619_923_2; // π √1.4
pub const WHOLE_W0: f64 = 16.0 / 21.0;
pub const WHOLE_W1: f64 = 5.0 / 42.0;

/// The logistic weight w(y), symmetric and stable for large |y|.
#[inline]
pub fn weight(y: f64) -> f64 {
    let e = (-y.abs()).exp();
    e / ((1.0 + e) * (1.0 + e))
}

/// ∫_{y0}^{∞} w = 1 − θ(y0) = θ(−y0).
#[inline]
fn upper_mass(y0: f64) -> f64 {
    crate::physics::photodetachment::logistic_cdf(-y0, 1.0)
}

/// Nodes (relative to nothing: absolute y) and weights normalised to unit mass.
type Rule = ([f64; 3], [f64; 3]);

struct Table {
    rules: Vec<Rule>,
}

/// The rule for (y0, Y_MAX) from moments by high-order panel quadrature.
fn build_rule(y0: f64) -> Rule {
    let (x, w) = gauss_legendre(10);
    // Panels of width ≤ 1 from y0 to y0 + 40 (and at least to 40): the neglected tail is below
    // e^−40 of the truncated mass; exact to rounding for this weight.
    let hi = (y0 + 40.0).max(40.0);
    let panels = ((hi - y0) / 1.0).ceil().max(1.0) as usize;
    let h = (hi - y0) / panels as f64;
    // Centre for the moments: the mean of the truncated weight.
    let mut raw = [0.0f64; 2];
    let mut pts = Vec::with_capacity(panels * 10);
    for p in 0..panels {
        let (a, b) = (y0 + p as f64 * h, y0 + (p + 1) as f64 * h);
        for (xi, wi) in x.iter().zip(&w) {
            let y = 0.5 * (a + b) + 0.5 * (b - a) * xi;
            let wt = 0.5 * (b - a) * wi * weight(y);
            pts.push((y, wt));
            raw[0] += wt;
            raw[1] += wt * y;
        }
    }
    let c = raw[1] / raw[0];
    let mut mu = [0.0f64; 6];
    for &(y, wt) in &pts {
        let d = y - c;
        let mut p = wt / raw[0];
        for m in mu.iter_mut() {
            *m += p;
            p *= d;
        }
    }
    // Orthogonal cubic r³ + p2 r² + p1 r + p0: Hankel system H p = −(μ3, μ4, μ5).
    let hmat = [[mu[0], mu[1], mu[2]], [mu[1], mu[2], mu[3]], [mu[2], mu[3], mu[4]]];
    let rhs = [-mu[3], -mu[4], -mu[5]];
    let p = solve3(hmat, rhs);
    let (roots, n) = cubic_roots(1.0, p[2], p[1], p[0]);
    assert_eq!(
        n, 3,
        "the orthogonal cubic of a positive weight has three real roots (y0 = {y0})"
    );
    let mut r = [roots[0], roots[1], roots[2]];
    r.sort_by(f64::total_cmp);
    // Weights: Σ w_i r_i^k = μ_k, k = 0, 1, 2.
    let v = [
        [1.0, 1.0, 1.0],
        [r[0], r[1], r[2]],
        [r[0] * r[0], r[1] * r[1], r[2] * r[2]],
    ];
    let wts = solve3(v, [mu[0], mu[1], mu[2]]);
    ([r[0] + c, r[1] + c, r[2] + c], wts)
}

/// Solve a 3×3 linear system by Cramer's rule (well conditioned here after centring).
fn solve3(m: [[f64; 3]; 3], b: [f64; 3]) -> [f64; 3] {
    let det = |m: &[[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(&m);
    let mut out = [0.0; 3];
    for (k, o) in out.iter_mut().enumerate() {
        let mut mk = m;
        for row in 0..3 {
            mk[row][k] = b[row];
        }
        *o = det(&mk) / d;
    }
    out
}

fn table() -> &'static Table {
    static TABLE: OnceLock<Table> = OnceLock::new();
    TABLE.get_or_init(|| {
        let n = (2.0 * (Y_MAX + 1.0) / STEP).round() as usize + 1;
        let rules = (0..n).map(|i| build_rule(-(Y_MAX + 1.0) + i as f64 * STEP)).collect();
        Table { rules }
    })
}

/// Gauss rule for w on (y0, ∞), y0 ∈ [−Y_MAX, Y_MAX]: (nodes, weights) with the weights summing
/// to the mass θ(−y0).
pub fn upper_rule(y0: f64) -> Rule {
    let t = table();
    let x = (y0 + Y_MAX + 1.0) / STEP;
    // Cubic Lagrange interpolation on the 4 table entries around x.
    let i = (x.floor() as isize - 1).clamp(0, t.rules.len() as isize - 4) as usize;
    let f = x - i as f64;
    let l = [
        -(f - 1.0) * (f - 2.0) * (f - 3.0) / 6.0,
        f * (f - 2.0) * (f - 3.0) / 2.0,
        -f * (f - 1.0) * (f - 3.0) / 2.0,
        f * (f - 1.0) * (f - 2.0) / 6.0,
    ];
    let mut nodes = [0.0; 3];
    let mut wts = [0.0; 3];
    for (k, lk) in l.iter().enumerate() {
        let (n, w) = &t.rules[i + k];
        for j in 0..3 {
            nodes[j] += lk * n[j];
            wts[j] += lk * w[j];
        }
    }
    let mass = upper_mass(y0);
    let s: f64 = wts.iter().sum();
    for w in wts.iter_mut() {
        *w *= mass / s;
    }
    (nodes, wts)
}

/// Gauss rule for w on (−∞, y1).
pub fn lower_rule(y1: f64) -> Rule {
    let (n, w) = upper_rule(-y1);
    ([-n[0], -n[1], -n[2]], w)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// ∫_{y0}^{∞} f w by brute force.
    fn brute(y0: f64, f: impl Fn(f64) -> f64) -> f64 {
        let n = 200_000;
        let hi = y0.max(-40.0) + 80.0;
        let lo = y0.max(-40.0);
        let h = (hi - lo) / n as f64;
        (0..n)
            .map(|k| lo + (k as f64 + 0.5) * h)
            .map(|y| f(y) * weight(y) * h)
            .sum()
    }

    #[test]
    fn truncated_rules_integrate_degree_five_and_smooth_functions() {
        for &y0 in &[-30.0f64, -25.0, -3.3, -0.7, 0.0, 0.456, 2.0, 7.5, 19.99, 24.0] {
            let y0c = y0.max(-Y_MAX);
            let (n, w) = upper_rule(y0c);
            for k in 0..6 {
                let exact = brute(y0c, |y| y.powi(k));
                let rule: f64 = (0..3).map(|j| w[j] * n[j].powi(k)).sum();
                let scale = brute(y0c, |y| y.abs().max(1.0).powi(k));
                assert!((rule - exact).abs() < 1e-7 * scale, "y0 {y0} k {k}: {rule} vs {exact}");
            }
            // A smooth function varying on 20 τ (j0 on 10 ms with τ = 500 µs): the rule's degree-6
            // error, (m6 − rule's m6) f⁽⁶⁾/720 ≈ 790 × 0.05⁶ / 720 ≈ 1.7e-8 relative, bounds it.
            let f = |y: f64| (0.05 * y).exp() * (1.0 + 0.1 * (0.03 * y).sin());
            let exact = brute(y0c, f);
            let rule: f64 = (0..3).map(|j| w[j] * f(n[j])).sum();
            assert!((rule - exact).abs() < 2e-8 * exact, "y0 {y0}: {rule} vs {exact}");
        }
        // The whole-line limit is the fixed three-point rule (up to 1e-5 in the nodes: the cut at
        // −25 removes only e^−25 of the mass but 25⁵ e^−25 ≈ 1e-4 of the fifth moment).
        let (n, w) = upper_rule(-Y_MAX);
        assert!(
            (n[0] + WHOLE_NODE).abs() < 1e-5 && n[1].abs() < 1e-5 && (w[1] - WHOLE_W0).abs() < 1e-6,
            "{n:?} {w:?}"
        );
    }
}
