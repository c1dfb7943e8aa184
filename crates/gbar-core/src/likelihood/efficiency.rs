//! The detector's efficiencies in the likelihood.
//!
//! With an efficiency ε_s per surface ([`crate::physics::detector`]), a reported chamber event at
//! (R, T) on surface s has the density ε_s J(R, T; g) per atom, and an atom gives a reported
//! chamber event with probability P_det(g) = Σ_s ε_s P_s(g), P_s(g) the probability that it
//! annihilates on s (wall, floor, ceiling). The seed's likelihood Π J (eq. def_likelihood) is
//! kept, with each event's J multiplied by ε_s / ε̄(g), where
//!
//!   ε̄(g) = P_det(g) / P_c(g) = Σ_s ε_s P_s(g) / Σ_s P_s(g)
//!
//! is the mean efficiency of the chamber's events at g. The score of a reported event then has
//! the mean it has with the perfect detector, E[∂_g ln(ε_s J / ε̄)] = ∂_g ln P_c, and the perfect
//! detector's likelihood is unchanged (ε̄ = 1, the factor is not even computed). Without the
//! factor, ǧ is biased as soon as the surfaces' efficiencies differ, since the share of the
//! floor's and the wall's events moves with g (tests/gbar/efficiency.rs measures it).
//!
//! ε̄(g) is computed once per configuration: the same [`EFFICIENCY_ATOMS`] atoms (common random
//! numbers, so that ε̄ is smooth in g) are simulated with every annihilation reported at the
//! Chebyshev points of segments at most [`SEGMENT_WIDTH_M_S2`] wide covering the range of g the
//! analysis may visit, and ln ε̄ is interpolated on each segment. Segments outside the range of
//! the estimate's prior (visited only by the sign's posterior, [`crate::shift`], where a short run
//! has no precision to spare) take [`COARSE_DIVISOR`] times fewer atoms. Beyond the range ε̄ is
//! held at the value of its nearest end. Any geometry and quantum reflection are handled alike, since
//! the simulator itself decides each atom's surface.

use rayon::prelude::*;

use crate::event::Surface;
use crate::numerics::Chebyshev;
use crate::physics::detector::Detector;
use crate::simulate::{Fate, Model, Simulator};

/// Atoms simulated at each point of g (the Monte Carlo error of ε̄'s slope at g0 is then
/// ~1e-4 per m/s² in the presets, a bias of ǧ below 0.01 %: tests/gbar/efficiency.rs).
pub const EFFICIENCY_ATOMS: u64 = 200_000;
/// Segments that do not meet the finely computed range take this many times fewer atoms.
pub const COARSE_DIVISOR: u64 = 8;
/// Widest segment of g with its own interpolant, m/s².
pub const SEGMENT_WIDTH_M_S2: f64 = 8.0;
/// Chebyshev points per segment.
pub const SEGMENT_NODES: usize = 16;
/// Seed of the atoms (fixed: the same ε̄ for every run of a configuration).
pub const EFFICIENCY_SEED: u64 = 0x0EFF_1C1E;

/// ε̄(g) of a model's detector over a range of g.
#[derive(Debug, Clone, PartialEq)]
pub struct MeanEfficiency {
    lo_m_s2: f64,
    hi_m_s2: f64,
    /// ln ε̄ on each of the equal segments of [lo, hi].
    segments: Vec<Chebyshev>,
}

impl MeanEfficiency {
    /// ε̄ of `model`'s detector on [lo, hi] (m/s²), from [`EFFICIENCY_ATOMS`] atoms.
    pub fn new(model: &Model, lo_m_s2: f64, hi_m_s2: f64) -> MeanEfficiency {
        Self::with_atoms(
            model,
            lo_m_s2,
            hi_m_s2,
            (lo_m_s2, hi_m_s2),
            EFFICIENCY_ATOMS,
            EFFICIENCY_SEED,
        )
    }

    /// ε̄ on [lo, hi] from `atoms` atoms of the run `seed` in the segments that meet `fine`
    /// (m/s²) and [`COARSE_DIVISOR`] times fewer in the others.
    pub fn with_atoms(
        model: &Model,
        lo_m_s2: f64,
        hi_m_s2: f64,
        fine: (f64, f64),
        atoms: u64,
        seed: u64,
    ) -> MeanEfficiency {
        assert!(lo_m_s2 < hi_m_s2, "the range of g must not be empty");
        let k = ((hi_m_s2 - lo_m_s2) / SEGMENT_WIDTH_M_S2).ceil().max(1.0) as usize;
        let width = (hi_m_s2 - lo_m_s2) / k as f64;
        let bounds: Vec<(f64, f64)> = (0..k)
            .map(|i| (lo_m_s2 + i as f64 * width, lo_m_s2 + (i + 1) as f64 * width))
            .collect();
        let points: Vec<(f64, u64)> = bounds
            .iter()
            .flat_map(|&(a, b)| {
                let n = if b >= fine.0 && a <= fine.1 {
                    atoms
                } else {
                    (atoms / COARSE_DIVISOR).max(1)
                };
                Chebyshev::nodes(a, b, SEGMENT_NODES).into_iter().map(move |g| (g, n))
            })
            .collect();
        let values: Vec<f64> = points
            .par_iter()
            .map(|&(g, n)| mean_efficiency_at(model, g, n, seed).ln())
            .collect();
        let segments = bounds
            .iter()
            .zip(values.chunks(SEGMENT_NODES))
            .map(|(&(a, b), v)| Chebyshev::from_values(a, b, v))
            .collect();
        MeanEfficiency {
            lo_m_s2,
            hi_m_s2,
            segments,
        }
    }

    /// The range of g it was computed on, m/s².
    pub fn range_m_s2(&self) -> (f64, f64) {
        (self.lo_m_s2, self.hi_m_s2)
    }

    /// ln ε̄(g) (held at the nearest end beyond the range).
    pub fn ln_mean(&self, g: f64) -> f64 {
        let g = g.clamp(self.lo_m_s2, self.hi_m_s2);
        let width = (self.hi_m_s2 - self.lo_m_s2) / self.segments.len() as f64;
        let i = (((g - self.lo_m_s2) / width) as usize).min(self.segments.len() - 1);
        self.segments[i].eval(g)
    }

    /// ε̄(g).
    pub fn mean(&self, g: f64) -> f64 {
        self.ln_mean(g).exp()
    }

    /// dε̄/dg, per m/s² (0 beyond the range), by a central difference of the interpolant.
    pub fn mean_derivative(&self, g: f64) -> f64 {
        if g < self.lo_m_s2 || g > self.hi_m_s2 {
            return 0.0;
        }
        let h = 1e-4 * SEGMENT_WIDTH_M_S2;
        let (a, b) = ((g - h).max(self.lo_m_s2), (g + h).min(self.hi_m_s2));
        self.mean(g) * (self.ln_mean(b) - self.ln_mean(a)) / (b - a)
    }
}

/// ε̄(g) = Σ ε_s n_s / Σ n_s over the chamber surfaces, n_s the annihilations on s of `atoms`
/// atoms simulated at `g` with every annihilation reported. Where the chamber gets no event,
/// 1; where it gets events only on surfaces of efficiency 0, half an event's worth (ln ε̄ must
/// stay finite; such a g is then all but excluded).
pub fn mean_efficiency_at(model: &Model, g: f64, atoms: u64, seed: u64) -> f64 {
    let mut m = *model;
    m.g_m_s2 = g;
    // Which surface an atom meets does not depend on how the detector reports it.
    m.detector = Detector::PERFECT;
    let sim = Simulator::new(m);
    let mut counts = [0u64; 5];
    for i in 0..atoms {
        if let Fate::Annihilated(e) = sim.simulate_atom(seed, i) {
            counts[e.event.surface.code() as usize] += 1;
        }
    }
    let chamber = [Surface::Wall, Surface::Floor, Surface::Ceiling];
    let n: u64 = chamber.iter().map(|s| counts[s.code() as usize]).sum();
    if n == 0 {
        return 1.0;
    }
    let reported: f64 = chamber
        .iter()
        .map(|&s| model.detector.efficiency(s) * counts[s.code() as usize] as f64)
        .sum();
    reported.max(
        0.5 * chamber
            .iter()
            .map(|&s| model.detector.efficiency(s))
            .fold(0.0, f64::max),
    ) / n as f64
}
