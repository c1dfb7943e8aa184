//! Fisher information on g, the Cramér–Rao bound, the seed's edge term and its min-max model.
//!
//! Seed paper, Section III:
//! - Fisher information per initial atom I(g) = ∫ dS dT (∂_g J)² / J, estimated by Monte Carlo
//!   as I = E[(∂_g log J)² · 1_chamber] over simulated atoms at the configuration's g; the
//!   Cramér–Rao bound is σ_g ≥ 1/√(N I), reported as `crb_rel_sigma_sqrt_n` = 1/(g √I).
//!   ∂_g J is the convolved derivative of [`CurrentModel::current_and_derivative`].
//!   The score is bounded (|∂_g log Λ| ≤ |∂_g t_s|/τ = t_s/2gτ) but heavy-tailed near the edges:
//!   whether the sampled t0 puts T a few τ into the shadow decides a large contribution. For
//!   events whose time of flight lies within 12τ of a step, the contribution is therefore
//!   averaged over t0 given (R, tof) (a Rao–Blackwell estimator, unbiased since the choice depends
//!   on (R, tof) only), which halves the standard error; 3e6 atoms (the default of `gbar fisher`)
//!   give about 2 % on I. The standard error is reported.
//! - The edge term I2 in its volume form (eq. model_un_sur_tau):
//!   I2 ≈ E[t |λ_{g0−δg/2} − λ_{g0+δg/2}|] / (4 g0 τ |δg|), the expectation over impacts
//!   simulated without obstacles and t their time of flight.
//! - The min-max model (τ → 0): F_max(g) = E[λ_g0 (1 − λ_g)] for g > g0 (F_min likewise below),
//!   f_max = F'_max(g0), f_mm the mean of f_max and f_min, σ_mm = 1/(√2 N f_mm) (eq.
//!   min_max_model), and the crossover N* ≈ (⟨T⟩/2τ)/(g f_mm) (eq. limit_N).
//!
//! Everything is computed from the allowed sets A_R of [`crate::likelihood::shadow`], exact for the geometry.

use rayon::prelude::*;

use crate::config::CurrentMode;
use crate::likelihood::CurrentModel;
use crate::physics::geometry::Geometry;
use crate::simulate::{Fate, Model, Simulator};

/// Whether the Fisher information per atom is finite in this geometry. In the open cylinder
/// without disks it is not: an atom whose time of flight is T carries information growing as T²
/// (∂z/∂g = −T²/2 against a spread of z growing as T), and T = R_c/u is long for a small
/// horizontal launch speed u, whose density is ∝ u near 0, so P(T > t) ∝ 1/t² and
/// E[T²] = ∫ t² t⁻³ dt diverges logarithmically. The Monte Carlo value then grows slowly with
/// the number of atoms and is decided by its few slowest atoms (10⁶ atoms: σ/g·√N from 0.21 to
/// 0.56 between seeds), and its standard error means nothing. A floor bounds T; disks stop the
/// nearly vertical launches (to leave the gap between them an atom needs
/// u > R_d √(g / 2H_d), 0.44 m/s in the presets).
pub fn information_is_finite(model: &Model) -> bool {
    model.geometry.floor_z_m.is_some() || model.geometry.has_disks()
}

/// Results of [`fisher`], all per initial atom.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FisherReport {
    pub atoms: u64,
    pub seed: u64,
    pub g_m_s2: f64,
    pub tau_s: f64,
    /// Fraction of atoms annihilating on the chamber surfaces.
    pub chamber_fraction: f64,
    /// Mean time of flight of the chamber events, s.
    pub mean_tof_s: f64,
    /// Fisher information per atom, (m/s²)⁻².
    pub information: f64,
    /// Its Monte Carlo standard error.
    pub information_se: f64,
    /// Relative Cramér–Rao spread times √N: 1/(g √I).
    pub crb_rel_sigma_sqrt_n: f64,
    pub crb_rel_sigma_sqrt_n_se: f64,
    /// Chamber events whose current vanished (not explained by the direct-path model).
    pub unexplained_events: u64,
    /// Edge term I2 (eq. model_un_sur_tau), and its standard error; 0 without disks.
    pub edge_term: f64,
    pub edge_term_se: f64,
    /// δg used for I2, m/s².
    pub edge_delta_g_m_s2: f64,
    /// Min-max model: slopes f_max, f_min, their mean f_mm, per (m/s²) per atom.
    pub f_max: f64,
    pub f_min: f64,
    pub f_mm: f64,
    /// N σ_mm / g = 1/(√2 f_mm g): the min-max relative spread times N.
    pub minmax_rel_sigma_times_n: f64,
    /// Crossover N* ≈ (⟨T⟩ / 2τ) / (g f_mm).
    pub n_star: f64,
}

impl FisherReport {
    /// The Cramér–Rao bound per chamber event: after N events (not atoms) σ(ǧ) ≥ this / √N,
    /// m/s². N events come from N / chamber_fraction atoms, each carrying `information`.
    pub fn crb_sigma_sqrt_events_m_s2(&self) -> f64 {
        (self.chamber_fraction / self.information).sqrt()
    }
}

/// Sum of the per-atom Fisher contributions and their squares over chunks.
#[derive(Default, Clone, Copy)]
struct Sums {
    s1: f64,
    s2: f64,
    chamber: u64,
    tof: f64,
    unexplained: u64,
}

const FISHER_CHUNK: u64 = 8192;
/// Events whose time of flight lies within this many τ of a step get the Rao–Blackwell average.
const RB_WINDOW_TAUS: f64 = 12.0;
/// Gauss–Legendre nodes of that average, in the cumulative variable of t0.
const RB_NODES: usize = 32;

/// The Cramér–Rao bound on the relative spread, σ/|g| · √N = 1/(|g| √I), of `information` I per
/// atom (in s⁴/m²) at g = `g_m_s2`: the number the seed's figures draw as lines.
pub fn crb_rel_sigma_sqrt_n(g_m_s2: f64, information: f64) -> f64 {
    1.0 / (g_m_s2.abs() * information.sqrt())
}

/// Fisher information and the edge quantities for a model at its g, from `atoms` simulated
/// atoms (and as many simulated without the disks for I2 and the min-max model).
pub fn fisher(model: &Model, mode: CurrentMode, atoms: u64, seed: u64) -> FisherReport {
    let g0 = model.g_m_s2;
    let tau = model.photodetachment.tau_s;
    let sim = Simulator::new(*model);
    let current = CurrentModel::new(*model, mode, 0.0);
    let chunks = atoms.div_ceil(FISHER_CHUNK);
    let (x, w) = crate::numerics::gauss_legendre(RB_NODES);
    let rb: Vec<(f64, f64)> = x.iter().zip(&w).map(|(x, w)| (0.5 * (x + 1.0), 0.5 * w)).collect();
    let rb_nodes = &rb;
    let sums = (0..chunks)
        .into_par_iter()
        .map(|c| {
            let mut s = Sums::default();
            let mut scratch = Vec::new();
            for i in c * FISHER_CHUNK..((c + 1) * FISHER_CHUNK).min(atoms) {
                let Fate::Annihilated(e) = sim.simulate_atom(seed, i) else {
                    continue;
                };
                if !e.event.surface.is_chamber() {
                    continue;
                }
                s.chamber += 1;
                s.tof += e.tof_s;
                let mut p = current.prepare(&e.event);
                p.allowed.time_intervals(g0, &mut scratch);
                // (With a time resolution, T − tof is t0 + ε and the average over t0 alone is
                // not available: the plain score is used, unbiased with a larger variance.)
                let near_step = tau > 0.0
                    && !current.kernel.has_resolution()
                    && scratch.iter().any(|&(a, b)| {
                        (a > 0.0 && (e.tof_s - a).abs() < RB_WINDOW_TAUS * tau)
                            || (b.is_finite() && (b - e.tof_s).abs() < RB_WINDOW_TAUS * tau)
                    });
                let score2 = if near_step {
                    // Rao–Blackwell: average over t0 given (R, tof), in v = θ_τ(t0).
                    let mut acc = 0.0;
                    let mut ok = true;
                    for &(v, w) in rb_nodes {
                        p.t_s = e.tof_s + tau * (v / (1.0 - v)).ln();
                        let (j, dj) = current.current_and_derivative(&p, g0, &mut scratch);
                        if j > 0.0 {
                            acc += w * (dj / j).powi(2);
                        } else {
                            ok = false;
                        }
                    }
                    ok.then_some(acc)
                } else {
                    let (j, dj) = current.current_and_derivative(&p, g0, &mut scratch);
                    (j > 0.0).then(|| (dj / j).powi(2))
                };
                match score2 {
                    Some(x) => {
                        s.s1 += x;
                        s.s2 += x * x;
                    }
                    None => s.unexplained += 1,
                }
            }
            s
        })
        // Collected in chunk order and summed sequentially: the result does not depend on how
        // rayon splits the work (a parallel reduce would associate the sums differently).
        .collect::<Vec<Sums>>()
        .into_iter()
        .fold(Sums::default(), |a, b| Sums {
            s1: a.s1 + b.s1,
            s2: a.s2 + b.s2,
            chamber: a.chamber + b.chamber,
            tof: a.tof + b.tof,
            unexplained: a.unexplained + b.unexplained,
        });
    let n = atoms as f64;
    let information = sums.s1 / n;
    let information_se = ((sums.s2 / n - information * information).max(0.0) / n).sqrt();
    let crb = crb_rel_sigma_sqrt_n(g0, information);
    let crb_se = 0.5 * crb * information_se / information;
    let mean_tof = sums.tof / sums.chamber.max(1) as f64;

    let edge = edge_quantities(model, atoms, seed ^ 0x5EED_ED6E);
    let n_star = if edge.f_mm > 0.0 && tau > 0.0 {
        (mean_tof / (2.0 * tau)) / (g0.abs() * edge.f_mm)
    } else {
        f64::NAN
    };
    FisherReport {
        atoms,
        seed,
        g_m_s2: g0,
        tau_s: tau,
        chamber_fraction: sums.chamber as f64 / n,
        mean_tof_s: mean_tof,
        information,
        information_se,
        crb_rel_sigma_sqrt_n: crb,
        crb_rel_sigma_sqrt_n_se: crb_se,
        unexplained_events: sums.unexplained,
        edge_term: if tau > 0.0 {
            edge.i2_moment / (4.0 * g0.abs() * tau)
        } else {
            f64::INFINITY
        },
        edge_term_se: if tau > 0.0 {
            edge.i2_moment_se / (4.0 * g0.abs() * tau)
        } else {
            f64::NAN
        },
        edge_delta_g_m_s2: edge.delta_g,
        f_max: edge.f_max,
        f_min: edge.f_min,
        f_mm: edge.f_mm,
        minmax_rel_sigma_times_n: 1.0 / (std::f64::consts::SQRT_2 * edge.f_mm * g0.abs()),
        n_star,
    }
}

struct Edge {
    /// E[t |λ_{g0−δ/2} − λ_{g0+δ/2}|] / δ and its standard error.
    i2_moment: f64,
    i2_moment_se: f64,
    delta_g: f64,
    f_max: f64,
    f_min: f64,
    f_mm: f64,
}

/// The probabilities of the seed's Fig. 6 dotted zones: F_max(g_hi) = P(λ_g0 and not λ_g_hi), the
/// impact is allowed at g0 but in the shadow at g_hi > g0, and F_min(g_lo) likewise below, from
/// `atoms` impacts simulated without the disks (seed `seed`). Returns
/// ((F_max, its binomial standard error), (F_min, its error)), per atom.
pub fn min_max_fractions(model: &Model, g_hi: f64, g_lo: f64, atoms: u64, seed: u64) -> ((f64, f64), (f64, f64)) {
    let g0 = model.g_m_s2;
    let sim = free_simulator(model);
    let (hi, lo) = (0..atoms)
        .into_par_iter()
        .map(|i| {
            let Some((_, lam)) = free_impact(&sim, &model.geometry, seed, i) else {
                return (0u64, 0u64);
            };
            if !lam(g0) {
                return (0, 0);
            }
            (u64::from(!lam(g_hi)), u64::from(!lam(g_lo)))
        })
        .reduce(|| (0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
    let n = atoms as f64;
    let with_se = |c: u64| {
        let p = c as f64 / n;
        (p, (p * (1.0 - p) / n).sqrt())
    };
    (with_se(hi), with_se(lo))
}

/// Steps of the min-max fit: F(g0 ± k Δ) for k = 1..=K, Δ = `MINMAX_STEP_REL` |g0|.
const MINMAX_STEPS: usize = 5;
const MINMAX_STEP_REL: f64 = 1e-3;
/// δg of the I2 volume formula, relative to |g0|.
const EDGE_DELTA_REL: f64 = 1e-2;

/// The simulator of the impacts the shadow's quantities are counted on: `model` without the
/// disks and without reflection.
fn free_simulator(model: &Model) -> Simulator {
    let mut free = *model;
    free.geometry.disk_radius_m = 0.0;
    free.reflection.enabled = false;
    Simulator::new(free)
}

/// Atom `index`'s free impact on the chamber, if it reaches it: its time of flight t and λ_g,
/// whether the direct path to its point at t is allowed by the disks of `geo` at g.
fn free_impact(sim: &Simulator, geo: &Geometry, seed: u64, index: u64) -> Option<(f64, impl Fn(f64) -> bool)> {
    let Fate::Annihilated(e) = sim.simulate_atom(seed, index) else {
        return None;
    };
    if !e.event.surface.is_chamber() {
        return None;
    }
    let allowed = geo.allowed_q(e.event.surface, &e.event.position_m);
    let t = e.tof_s;
    Some((t, move |g: f64| allowed.contains(0.5 * g * t * t)))
}

/// I2 and the min-max slopes from impacts simulated without the disks.
fn edge_quantities(model: &Model, atoms: u64, seed: u64) -> Edge {
    let g0 = model.g_m_s2;
    let sim = free_simulator(model);
    let geo = model.geometry;
    let delta = EDGE_DELTA_REL * g0.abs();
    let step = MINMAX_STEP_REL * g0.abs();
    let chunks = atoms.div_ceil(FISHER_CHUNK);
    // (Σ x, Σ x², F_max counts per k, F_min counts per k)
    type Acc = (f64, f64, [u64; MINMAX_STEPS], [u64; MINMAX_STEPS]);
    let zero: Acc = (0.0, 0.0, [0; MINMAX_STEPS], [0; MINMAX_STEPS]);
    let acc = (0..chunks)
        .into_par_iter()
        .map(|c| {
            let mut a = zero;
            for i in c * FISHER_CHUNK..((c + 1) * FISHER_CHUNK).min(atoms) {
                let Some((t, lam)) = free_impact(&sim, &geo, seed, i) else {
                    continue;
                };
                let x = if lam(g0 - 0.5 * delta) != lam(g0 + 0.5 * delta) {
                    t / delta
                } else {
                    0.0
                };
                a.0 += x;
                a.1 += x * x;
                if lam(g0) {
                    for k in 0..MINMAX_STEPS {
                        let d = step * (k + 1) as f64;
                        a.2[k] += u64::from(!lam(g0 + d));
                        a.3[k] += u64::from(!lam(g0 - d));
                    }
                }
            }
            a
        })
        .collect::<Vec<Acc>>()
        .into_iter()
        .fold(zero, |mut a, b| {
            a.0 += b.0;
            a.1 += b.1;
            for k in 0..MINMAX_STEPS {
                a.2[k] += b.2[k];
                a.3[k] += b.3[k];
            }
            a
        });
    let n = atoms as f64;
    let m = acc.0 / n;
    let se = ((acc.1 / n - m * m).max(0.0) / n).sqrt();
    // Least-squares slope through the origin of F(g0 ± kΔ) against kΔ.
    let slope = |counts: &[u64; MINMAX_STEPS]| {
        let (mut sxy, mut sxx) = (0.0, 0.0);
        for (k, &c) in counts.iter().enumerate() {
            let x = step * (k + 1) as f64;
            sxy += x * c as f64 / n;
            sxx += x * x;
        }
        sxy / sxx
    };
    let (f_max, f_min) = (slope(&acc.2), slope(&acc.3));
    Edge {
        i2_moment: m,
        i2_moment_se: se,
        delta_g: delta,
        f_max,
        f_min,
        f_mm: 0.5 * (f_max + f_min),
    }
}
