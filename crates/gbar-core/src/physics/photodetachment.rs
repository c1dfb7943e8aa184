//! Photodetachment time t0: the start of the fall is spread by the laser pulse.
//!
//! The seed paper (eq. logistic) takes t0 logistic with scale τ:
//!   δ_τ(t0) = 1 / (4τ cosh²(t0 / 2τ)),  θ_τ(t0) = ∫_{−∞}^{t0} δ_τ = 1 / (1 + exp(−t0/τ)),
//! variance π²τ²/3. The detector measures T = t + t0, t the time of flight.

use rand::Rng;

/// The logistic law of t0, scale `tau_s` (s); τ = 0 means an exact start (t0 = 0).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Photodetachment {
    pub tau_s: f64,
}

impl Photodetachment {
    /// Density δ_τ(t0), in 1/s (a Dirac at 0 when τ = 0: returns +∞ at 0, 0 elsewhere).
    pub fn density(&self, t0_s: f64) -> f64 {
        if self.tau_s == 0.0 {
            return if t0_s == 0.0 { f64::INFINITY } else { 0.0 };
        }
        let c = (t0_s / (2.0 * self.tau_s)).cosh();
        1.0 / (4.0 * self.tau_s * c * c)
    }

    /// Cumulative distribution θ_τ(t0).
    pub fn cdf(&self, t0_s: f64) -> f64 {
        logistic_cdf(t0_s, self.tau_s)
    }

    /// Draw t0 by inversion, t0 = τ ln(U / (1 − U)). Consumes one uniform variate (also at τ = 0,
    /// so that the random stream does not depend on τ).
    #[inline]
    pub fn sample<R: Rng + ?Sized>(&self, rng: &mut R) -> f64 {
        // U in the open interval (0, 1): 53 random bits plus half a step.
        let u = ((rng.next_u64() >> 11) as f64 + 0.5) * (1.0 / (1u64 << 53) as f64);
        if self.tau_s == 0.0 {
            return 0.0;
        }
        self.tau_s * (u / (1.0 - u)).ln()
    }

    /// Variance π²τ²/3 of t0, s².
    pub fn variance_s2(&self) -> f64 {
        std::f64::consts::PI.powi(2) * self.tau_s * self.tau_s / 3.0
    }
}

/// θ_τ(x) = 1 / (1 + exp(−x/τ)), the Heaviside step for τ = 0 (½ at x = 0).
#[inline]
pub fn logistic_cdf(x: f64, tau: f64) -> f64 {
    if tau == 0.0 {
        return if x > 0.0 {
            1.0
        } else if x < 0.0 {
            0.0
        } else {
            0.5
        };
    }
    let y = x / tau;
    if y >= 0.0 {
        1.0 / (1.0 + (-y).exp())
    } else {
        let e = y.exp();
        e / (1.0 + e)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn density_integrates_to_the_cdf() {
        let p = Photodetachment { tau_s: 2e-4 };
        // Trapezoid of δ_τ from −20τ to x against θ_τ(x).
        let n = 200_000;
        let (a, b) = (-20.0 * p.tau_s, 3.0 * p.tau_s);
        let h = (b - a) / n as f64;
        let mut s = 0.5 * (p.density(a) + p.density(b));
        for i in 1..n {
            s += p.density(a + i as f64 * h);
        }
        assert!((s * h - p.cdf(b)).abs() < 1e-8);
    }
}
