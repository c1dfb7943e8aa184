//! The density of the chamber events whose paths the likelihood does not model (two or more
//! reflections; in the open cylinder two or more on horizontal surfaces, see
//! [`crate::likelihood::reflected::is_modelled`]): the uniform floor
//! ([`multiple_reflection_density`], the default) and the map by surface, position and time
//! ([`MultipleReflectionMap`], `estimator.multiple_reflection_map = true`). Either is added to
//! the modelled current J so that such an event never makes the likelihood vanish.

use crate::event::Surface;
use crate::simulate::Model;

/// Atoms simulated for the multiple-reflection map.
pub const MAP_ATOMS: u64 = 2_000_000;
/// The map's atoms are simulated in parallel chunks of this many.
const MAP_CHUNK: u64 = 100_000;
const MAP_CHUNKS: u64 = MAP_ATOMS.div_ceil(MAP_CHUNK);
/// Bins of the map: along the surface (z on the wall, r² on floor and ceiling) and in time.
pub const MAP_BINS: (usize, usize) = (24, 40);
/// The surfaces of the map, in the order of its histograms.
const MAP_SURFACES: [Surface; 3] = [Surface::Wall, Surface::Floor, Surface::Ceiling];
/// Where the map has no simulated event: this fraction of the uniform floor.
pub const MAP_EMPTY_BIN_FRACTION: f64 = 0.25;
/// The smallest weight of the map (far from g0, where the linear P₂(g) would reach zero).
const MAP_MIN_WEIGHT: f64 = 0.05;

/// The density of chamber events along the paths [`crate::likelihood::reflected::is_modelled`] does not
/// hold, by surface, position and time:
/// histograms of [`MAP_ATOMS`] simulated atoms at the model's g (fixed seed), in m⁻² s⁻¹ per
/// atom. Where a multiply-reflected event falls, the uniform floor can be far below the real
/// density of such events, and the modelled terms at some other g then pull ǧ towards that g
/// (the study `gbar study paper --only qr-bias` shows it); the map puts the density where these
/// events are. Its shape is computed at the configuration's g0; its size follows g, as
/// P₂(g)/P₂(g0) ≈ 1 + κ (g − g0) with P₂ the probability of a multiply-reflected chamber event
/// and κ = d ln P₂/dg from paired simulations (the same atoms at g0 ± [`MAP_SLOPE_STEP_M_S2`]).
/// Without that factor the likelihood's total probability of a chamber event, ∫ J + P₂, would
/// lack the g-dependence of P₂ (about −6 % per m/s² in `paper-chamber-qr.toml`), and the
/// modelled terms, which integrate to P_chamber(g) − P₂(g), would pull ǧ upwards by the
/// expected score N dP₂/dg / I(g).
#[derive(Debug, Clone)]
pub struct MultipleReflectionMap {
    /// One per [`MAP_SURFACES`].
    surfaces: [Option<SurfaceHistogram>; 3],
    empty_bin_per_m2_s: f64,
    /// The g the map was simulated at, m/s².
    g0_m_s2: f64,
    /// κ = d ln P₂/dg, per m/s².
    dln_probability_dg: f64,
    /// κ_c = d ln P_c/dg, per m/s², P_c the probability of a chamber event.
    dln_chamber_probability_dg: f64,
}

/// Half the step of the paired simulations that give κ = d ln P₂/dg, m/s².
pub const MAP_SLOPE_STEP_M_S2: f64 = 0.5;

#[derive(Debug, Clone)]
struct SurfaceHistogram {
    u_min: f64,
    u_step: f64,
    t_min: f64,
    t_step: f64,
    /// Densities, `MAP_BINS.1` per u bin.
    density: Vec<f64>,
}

impl MultipleReflectionMap {
    /// Simulate the map for a model (with quantum reflection); `empty_bin_per_m2_s` where a bin
    /// holds no event.
    pub fn simulate(model: &Model, empty_bin_per_m2_s: f64) -> MultipleReflectionMap {
        use rayon::prelude::*;
        // The map is of J, every annihilation counted: the detector's efficiencies enter the
        // current apart ([`crate::likelihood::efficiency`]).
        let full = Model {
            detector: model.detector.with_full_efficiency(),
            ..*model
        };
        let model = &full;
        let sim = crate::simulate::Simulator::new(*model);
        let multi: Vec<crate::event::Event> = (0..MAP_CHUNKS)
            .into_par_iter()
            .flat_map_iter(|c| {
                Self::simulate_chunk(&sim, c)
                    .into_iter()
                    .filter(|e| e.event.surface.is_chamber() && !crate::likelihood::reflected::is_modelled(model, e))
                    .map(|e| e.event)
            })
            .collect();
        let rc = model.geometry.chamber_radius_m;
        let surfaces = MAP_SURFACES.map(|surface| {
            let on: Vec<_> = multi.iter().filter(|e| e.surface == surface).collect();
            if on.len() < 2 {
                return None;
            }
            let u = |e: &crate::event::Event| Self::coordinate(surface, e);
            let span = |f: &dyn Fn(&crate::event::Event) -> f64| {
                let lo = on.iter().map(|e| f(e)).fold(f64::INFINITY, f64::min);
                let hi = on.iter().map(|e| f(e)).fold(f64::NEG_INFINITY, f64::max);
                (lo, (hi - lo).max(1e-6))
            };
            let (u_min, u_span) = span(&u);
            let (t_min, t_span) = span(&|e| e.t_s);
            let (nu, nt) = MAP_BINS;
            // Widen by half a bin on each side so the extreme events fall inside.
            let (u_step, t_step) = (u_span / (nu as f64 - 1.0), t_span / (nt as f64 - 1.0));
            let (u_min, t_min) = (u_min - 0.5 * u_step, t_min - 0.5 * t_step);
            let mut counts = vec![0u64; nu * nt];
            for e in &on {
                let i = (((u(e) - u_min) / u_step) as usize).min(nu - 1);
                let k = (((e.t_s - t_min) / t_step) as usize).min(nt - 1);
                counts[i * nt + k] += 1;
            }
            let area = bin_area(surface, rc, u_step);
            let per = 1.0 / (MAP_ATOMS as f64 * area * t_step);
            Some(SurfaceHistogram {
                u_min,
                u_step,
                t_min,
                t_step,
                density: counts.iter().map(|&c| c as f64 * per).collect(),
            })
        });
        // κ and κ_c from the same atoms at g0 ± δ: only atoms whose path changes differ between
        // the two runs, so the difference is far less noisy than two independent fractions
        // would be. count_at(g) = (chamber events with two or more reflections, chamber events).
        let count_at = |g: f64| -> (usize, usize) {
            let sim = crate::simulate::Simulator::new(Model { g_m_s2: g, ..*model });
            (0..MAP_CHUNKS)
                .into_par_iter()
                .map(|c| {
                    let out = Self::simulate_chunk(&sim, c);
                    let chamber = out.iter().filter(|e| e.event.surface.is_chamber());
                    (
                        chamber
                            .clone()
                            .filter(|e| !crate::likelihood::reflected::is_modelled(model, e))
                            .count(),
                        chamber.count(),
                    )
                })
                .reduce(|| (0, 0), |a, b| (a.0 + b.0, a.1 + b.1))
        };
        let g0 = model.g_m_s2;
        let (lo, hi) = (count_at(g0 - MAP_SLOPE_STEP_M_S2), count_at(g0 + MAP_SLOPE_STEP_M_S2));
        let slope = |lo: usize, hi: usize| {
            if lo > 0 && hi > 0 {
                ((hi as f64).ln() - (lo as f64).ln()) / (2.0 * MAP_SLOPE_STEP_M_S2)
            } else {
                0.0
            }
        };
        MultipleReflectionMap {
            surfaces,
            empty_bin_per_m2_s,
            g0_m_s2: g0,
            dln_probability_dg: slope(lo.0, hi.0),
            dln_chamber_probability_dg: slope(lo.1, hi.1),
        }
    }

    /// Chunk `c` of the map's [`MAP_ATOMS`] atoms (fixed seed: the same atoms at every g).
    fn simulate_chunk(sim: &crate::simulate::Simulator, c: u64) -> Vec<crate::event::SimEvent> {
        let mut out = Vec::new();
        let mut summary = crate::simulate::Summary::default();
        sim.simulate_range(
            FLOOR_SEED ^ 0x004D_4150,
            c * MAP_CHUNK,
            ((c + 1) * MAP_CHUNK).min(MAP_ATOMS),
            &mut out,
            &mut summary,
        );
        out
    }

    /// κ_c = d ln P_c/dg at the map's g, per m/s²: P_c is the probability of a chamber event.
    pub fn dln_chamber_probability_dg(&self) -> f64 {
        self.dln_chamber_probability_dg
    }

    /// P_c(g)/P_c(g0) ≈ 1 + κ_c (g − g0): with the map, the likelihood of a chamber event is the
    /// conditional density J(R, T; g)/P_c(g), normalised over the chamber at every g (with
    /// quantum reflection the disks' count term is not available to do it).
    #[inline]
    pub fn chamber_weight(&self, g: f64) -> f64 {
        (1.0 + self.dln_chamber_probability_dg * (g - self.g0_m_s2)).max(MAP_MIN_WEIGHT)
    }

    /// κ = d ln P₂/dg at the map's g, per m/s².
    pub fn dln_probability_dg(&self) -> f64 {
        self.dln_probability_dg
    }

    /// The map's size at g relative to its g0: 1 + κ (g − g0), kept positive.
    #[inline]
    pub fn weight(&self, g: f64) -> f64 {
        (1.0 + self.dln_probability_dg * (g - self.g0_m_s2)).max(MAP_MIN_WEIGHT)
    }

    /// d weight / dg.
    #[inline]
    pub fn weight_derivative(&self, g: f64) -> f64 {
        self.linear_weight_derivative(self.dln_probability_dg, g)
    }

    /// d chamber_weight / dg.
    #[inline]
    pub fn chamber_weight_derivative(&self, g: f64) -> f64 {
        self.linear_weight_derivative(self.dln_chamber_probability_dg, g)
    }

    /// The slope of max(1 + κ (g − g0), [`MAP_MIN_WEIGHT`]).
    #[inline]
    fn linear_weight_derivative(&self, kappa: f64, g: f64) -> f64 {
        if 1.0 + kappa * (g - self.g0_m_s2) > MAP_MIN_WEIGHT {
            kappa
        } else {
            0.0
        }
    }

    /// The probability per atom of a multiply-reflected event on `surface` that the map holds
    /// (the sum of its bins; empty bins count 0): the simulated fraction, by construction.
    pub fn probability(&self, surface: Surface, chamber_radius_m: f64) -> f64 {
        let Some(h) = self.histogram(surface) else {
            return 0.0;
        };
        h.density.iter().sum::<f64>() * bin_area(surface, chamber_radius_m, h.u_step) * h.t_step
    }

    /// The histogram of a chamber surface (None elsewhere, or with too few events).
    fn histogram(&self, surface: Surface) -> Option<&SurfaceHistogram> {
        let slot = MAP_SURFACES.iter().position(|s| *s == surface)?;
        self.surfaces[slot].as_ref()
    }

    fn coordinate(surface: Surface, e: &crate::event::Event) -> f64 {
        match surface {
            Surface::Wall => e.position_m.z,
            _ => e.position_m.x * e.position_m.x + e.position_m.y * e.position_m.y,
        }
    }

    /// The density at a chamber event, m⁻² s⁻¹ per atom.
    pub fn density(&self, e: &crate::event::Event) -> f64 {
        let Some(h) = self.histogram(e.surface) else {
            return self.empty_bin_per_m2_s;
        };
        let (nu, nt) = MAP_BINS;
        let i = (Self::coordinate(e.surface, e) - h.u_min) / h.u_step;
        let k = (e.t_s - h.t_min) / h.t_step;
        if !(i >= 0.0 && k >= 0.0 && (i as usize) < nu && (k as usize) < nt) {
            return self.empty_bin_per_m2_s;
        }
        h.density[i as usize * nt + k as usize].max(self.empty_bin_per_m2_s)
    }
}

/// The area of a map bin `u_step` wide: a band of the wall 2π R_c dz high, or an annulus
/// π d(r²) of the floor or ceiling.
fn bin_area(surface: Surface, chamber_radius_m: f64, u_step: f64) -> f64 {
    match surface {
        Surface::Wall => 2.0 * std::f64::consts::PI * chamber_radius_m * u_step,
        _ => std::f64::consts::PI * u_step,
    }
}

/// Atoms simulated, with a fixed seed, to set the multiple-reflection floor.
pub const FLOOR_ATOMS: u64 = 200_000;
const FLOOR_SEED: u64 = 0x6D75_6C74_6952_6566;

/// The density of chamber events along unmodelled paths ([`crate::likelihood::reflected::is_modelled`]),
/// spread uniformly over the region they occupy: P(unmodelled path) / Σ_s (area of surface s ×
/// time span of those events on s), in m⁻² s⁻¹ per atom (the wall's area is taken over the
/// heights those events reach, so that an open cylinder works too). Without this floor a single
/// such event would set the likelihood to zero wherever the modelled terms cannot produce it,
/// which can be everywhere but a distant g. The floor is about
/// 1e-3 of a typical current, so ordinary events are not affected. Deterministic (fixed seed).
pub fn multiple_reflection_density(model: &Model) -> f64 {
    // A density of J, every annihilation counted (as for the map).
    let sim = crate::simulate::Simulator::new(Model {
        detector: model.detector.with_full_efficiency(),
        ..*model
    });
    let (events, _) = sim.simulate(FLOOR_SEED, FLOOR_ATOMS);
    let multi: Vec<_> = events
        .iter()
        .filter(|e| e.event.surface.is_chamber() && !crate::likelihood::reflected::is_modelled(model, e))
        .collect();
    if multi.is_empty() {
        return 0.0;
    }
    let geo = &model.geometry;
    let rc = geo.chamber_radius_m;
    let mut exposure = 0.0;
    for surface in [Surface::Wall, Surface::Floor, Surface::Ceiling] {
        let on: Vec<_> = multi.iter().filter(|e| e.event.surface == surface).collect();
        if on.is_empty() {
            continue;
        }
        let span = |f: &dyn Fn(&&&crate::event::SimEvent) -> f64| {
            let lo = on.iter().map(f).fold(f64::INFINITY, f64::min);
            let hi = on.iter().map(f).fold(f64::NEG_INFINITY, f64::max);
            (hi - lo).max(1e-3)
        };
        let area = match surface {
            Surface::Wall => 2.0 * std::f64::consts::PI * rc * span(&|e| e.event.position_m.z),
            _ => std::f64::consts::PI * rc * rc,
        };
        exposure += area * span(&|e| e.event.t_s);
    }
    multi.len() as f64 / FLOOR_ATOMS as f64 / exposure
}
