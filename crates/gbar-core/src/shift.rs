//! What a shift asks of a running estimate, beyond ǧ and its intervals: is antimatter falling
//! down at all (the probability that ḡ < 0), and how many more atoms until the target precision.
//!
//! - **The sign.** The estimate's prior (the adaptive grid's limits, by default [g0/2, 2 g0])
//!   excludes ḡ < 0 by construction, so the sign is asked of its own posterior: a flat prior on
//!   [−L, L], L the largest |g| of the estimate's prior, and the same events. Its likelihood is
//!   kept on an adaptive grid of [`SIGN_GRID_POINTS`] that narrows onto the region within
//!   e^−40 of the maximum ([`crate::estimate::ADAPTIVE_LOG_DROP`]); once that region no longer
//!   reaches 0, P(ḡ < 0) is below e^−40 L / (its width), and reported as 0.
//! - **The target.** The spread of ǧ has the seed's two regimes (Section IV): below N* atoms the
//!   shadow edges alone, σ/g = m/N (the min-max model), beyond it the Cramér–Rao bound,
//!   σ/g = c/√N ([`crate::fisher`] gives both, per atom): σ/g ≈ max(m/N, c/√N). The target
//!   σ = p |ǧ| is expected after N = max(m/p, (c/p)²) atoms, less the events used; 0 once the
//!   current σ is at the target. (Measured in tests/gbar/shift.rs: the two in quadrature
//!   overshoot, the Cramér–Rao rate alone promises too few events for a short run.)

use crate::estimate::{Accumulator, Grid, Outcome};
use crate::event::Event;
use crate::likelihood::CurrentModel;

/// Points of the sign posterior's grid (odd: g = 0 is one of them at the start).
pub const SIGN_GRID_POINTS: usize = 401;

/// The posterior of a flat prior on [−L, L] for the sign of ḡ.
#[derive(Debug, Clone)]
pub struct SignPosterior {
    acc: Accumulator,
    limit_m_s2: f64,
}

impl SignPosterior {
    /// The sign posterior of `current` on [−limit, limit] (m/s²).
    pub fn new(current: CurrentModel, limit_m_s2: f64) -> SignPosterior {
        let l = limit_m_s2.abs();
        let grid = Grid::uniform(-l, l, SIGN_GRID_POINTS);
        SignPosterior {
            acc: Accumulator::new_adaptive(current, grid, (-l, l)),
            limit_m_s2: l,
        }
    }

    /// The sign posterior of the events `estimate` will be given, on [−limit, limit] (m/s²):
    /// its model, and its nuisance parameters' nodes when it marginalises some (as the estimate
    /// is marginalised), shared rather than built again (the mean efficiency and every node's
    /// model take seconds). Call before the estimate has any event.
    pub fn for_estimate(estimate: &Accumulator, limit_m_s2: f64) -> SignPosterior {
        assert_eq!(
            estimate.counts().received,
            0,
            "the sign posterior starts with the estimate"
        );
        let mut sign = SignPosterior::new(estimate.current_model().clone(), limit_m_s2);
        if let Some(m) = estimate.marginal() {
            let l = sign.limit_m_s2;
            sign.acc = sign.acc.with_nuisance(m.for_range((-l, l)));
        }
        sign
    }

    /// The prior's half-width L, m/s².
    pub fn limit_m_s2(&self) -> f64 {
        self.limit_m_s2
    }

    /// Fold in an event the estimate used.
    pub fn add(&mut self, e: &Event) -> Outcome {
        self.acc.add(e)
    }

    /// P(ḡ < 0 | the events): the normalised likelihood's mass below 0 (trapezoids of its linear
    /// interpolant); `None` before any event or where the likelihood vanishes on the whole grid.
    pub fn probability_negative(&self) -> Option<f64> {
        if !self.acc.has_information() {
            return None;
        }
        let ell = self.acc.normalised()?;
        let g = &self.acc.grid().g_m_s2;
        let mut mass = 0.0;
        for k in 0..g.len() - 1 {
            let (a, b) = (g[k], g[k + 1]);
            if a >= 0.0 {
                break;
            }
            let (la, lb) = (ell[k], ell[k + 1]);
            if b <= 0.0 {
                mass += 0.5 * (la + lb) * (b - a);
            } else {
                // The part of [a, b] below 0, under the linear interpolant.
                let l0 = la + (lb - la) * (0.0 - a) / (b - a);
                mass += 0.5 * (la + l0) * (0.0 - a);
            }
        }
        Some(mass.clamp(0.0, 1.0))
    }
}

/// What the target is reached with: the configuration's two regimes of the spread of ǧ
/// ([`crate::fisher::FisherReport`]), per initial atom.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Spread {
    /// The Cramér–Rao bound σ/g √N (per atom): the spread of a long run.
    pub crb_rel_sigma_sqrt_n: f64,
    /// The min-max model's σ/g × N (per atom, the shadow edges alone): the spread of a short
    /// run, below N* ([`crate::fisher`]); infinite without disks.
    pub minmax_rel_sigma_times_n: f64,
    /// The fraction of atoms that give a chamber event.
    pub chamber_fraction: f64,
}

impl Spread {
    pub fn from_fisher(f: &crate::fisher::FisherReport) -> Spread {
        Spread {
            crb_rel_sigma_sqrt_n: f.crb_rel_sigma_sqrt_n,
            minmax_rel_sigma_times_n: f.minmax_rel_sigma_times_n,
            chamber_fraction: f.chamber_fraction,
        }
    }

    /// The expected σ/g after `events` chamber events: the larger of the two regimes,
    /// max(m/N, c/√N) over N = events / chamber fraction atoms.
    pub fn rel_sigma(&self, events: f64) -> f64 {
        let n = events / self.chamber_fraction;
        (self.minmax_term() / n).max(self.crb_rel_sigma_sqrt_n / n.sqrt())
    }

    fn minmax_term(&self) -> f64 {
        if self.minmax_rel_sigma_times_n.is_finite() {
            self.minmax_rel_sigma_times_n
        } else {
            0.0
        }
    }

    /// The chamber events after which the expected σ/g is `target_rel`: max(m/p, (c/p)²) atoms.
    pub fn events_for(&self, target_rel: f64) -> f64 {
        let (m, c, p) = (self.minmax_term(), self.crb_rel_sigma_sqrt_n, target_rel);
        self.chamber_fraction * (m / p).max((c / p).powi(2))
    }
}

/// The further chamber events expected to bring σ(ǧ) to `target_rel` |ǧ| after `used` events:
/// the configuration's [`Spread::events_for`] less those used; 0 once the current `g_std_m_s2`
/// is at the target; NaN when a number is missing.
pub fn events_to_target(target_rel: f64, spread: &Spread, used: u64, g_mean_m_s2: f64, g_std_m_s2: f64) -> f64 {
    if !(target_rel > 0.0 && g_std_m_s2.is_finite() && g_mean_m_s2.is_finite()) {
        return f64::NAN;
    }
    if g_std_m_s2 <= target_rel * g_mean_m_s2.abs() {
        return 0.0;
    }
    let total = spread.events_for(target_rel);
    if !total.is_finite() {
        return f64::NAN;
    }
    (total - used as f64).max(1.0).ceil()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_spread_model_has_the_two_regimes_and_inverts() {
        let s = Spread {
            crb_rel_sigma_sqrt_n: 0.1,
            minmax_rel_sigma_times_n: 3.5,
            chamber_fraction: 0.5,
        };
        // Short runs: 1/N; long runs: 1/√N.
        assert!((s.rel_sigma(5.0) / (3.5 / 10.0) - 1.0).abs() < 0.01);
        assert!((s.rel_sigma(5e6) / (0.1 / 1e7f64.sqrt()) - 1.0).abs() < 0.01);
        for p in [0.05, 0.005, 0.0005] {
            assert!((s.rel_sigma(s.events_for(p)) / p - 1.0).abs() < 1e-12);
        }
        assert_eq!(events_to_target(0.01, &s, 10, 10.0, 0.05), 0.0);
        assert!(events_to_target(0.01, &s, 10, f64::NAN, 0.5).is_nan());
        assert_eq!(
            events_to_target(0.005, &s, 100, 10.0, 1.0),
            (s.events_for(0.005) - 100.0).ceil()
        );
    }
}
