//! `gbar study systematics`: what each model parameter must be known to.
//!
//! For a parameter θ of the configuration, events simulated with θ ± δθ are analysed with θ:
//! the bias of ǧ per unit of θ is dǧ/dθ ≈ (ǧ(θ + δθ) − ǧ(θ − δθ)) / 2δθ. The two runs of a draw
//! share their atoms (the same seed: every random variate is the same, only the model differs),
//! so the difference is that of the model alone and its Monte Carlo error is small against the
//! spread of ǧ. From the derivative, the tolerance on θ that keeps the bias below 0.1 % of g,
//! 0.001 |g| / D, and below a tenth of the spread of ǧ at N atoms, 0.1 σ_N / D, with
//! D = |dǧ/dθ| + 2 SE its upper limit (so that a derivative the draws do not resolve gives a
//! tolerance that still holds, not an infinite one).

use rayon::prelude::*;
use serde::Serialize;

pub use crate::config::parameters::{PARAMETERS, Parameter, parameter};
use crate::config::{Config, ConfigError, CurrentMode};
use crate::estimate::Accumulator;
use crate::simulate::Simulator;

/// `config` with the parameter moved by `delta` (validated again).
pub fn shifted(config: &Config, p: &Parameter, delta: f64) -> Result<Config, ConfigError> {
    let x = p.value(config.raw()).unwrap_or(f64::NAN);
    config.variant(|raw| p.set_value(raw, x + delta))
}

/// dǧ/dθ of one parameter at N atoms, from paired draws.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Derivative {
    pub key: &'static str,
    pub unit: &'static str,
    pub value: f64,
    pub step: f64,
    pub atoms: u64,
    /// Draws with an estimate on both sides.
    pub draws: u64,
    /// Draws without: the likelihood vanished on every g (events the analysed model cannot
    /// produce, a step too large for the parameter) or no event was used.
    pub failed_draws: u64,
    /// Whether the derivative is resolved (|dǧ/dθ| > 2 SE); if not, the tolerances are those
    /// of its upper limit.
    pub resolved: bool,
    /// dǧ/dθ, m/s² per unit of θ, and its standard error over the draws.
    pub dg_dtheta: f64,
    pub dg_dtheta_se: f64,
    /// The spread of ǧ over the draws (within θ − δθ and θ + δθ, pooled), m/s².
    pub g_std_m_s2: f64,
    /// |δθ| keeping |bias| below 0.1 % of g, and below 0.1 σ of ǧ at N atoms, from the upper
    /// limit |dǧ/dθ| + 2 SE (for an even bias, of its curvature: √(bound / (|c| + 2 SE))).
    pub tolerance_0p1_percent: f64,
    pub tolerance_0p1_sigma: f64,
    /// The configured value is a symmetry point ([`Parameter::symmetric`]): the bias is even in
    /// δθ, dǧ/dθ vanishes there, and `dg_dtheta` holds instead its curvature
    /// c = (ǧ(θ + δθ) − ǧ(θ)) / δθ² (m/s² per unit²), from the same atoms at θ + δθ and at θ.
    pub even: bool,
}

/// The model the events are analysed with: its configuration and an empty accumulator of it,
/// built once for a whole study (building one computes the mean efficiency and, with quantum
/// reflection, the multiple-reflection map: seconds each).
#[derive(Debug, Clone)]
pub struct Analysis<'a> {
    pub config: &'a Config,
    template: Accumulator,
}

impl<'a> Analysis<'a> {
    /// `config` analysed in `mode`, as `gbar estimate` analyses it.
    pub fn new(config: &'a Config, mode: CurrentMode) -> Analysis<'a> {
        Analysis {
            config,
            template: Accumulator::from_config_with_mode(config, mode),
        }
    }
}

/// ǧ of every draw of `atoms` atoms simulated with `truth` and analysed with `analysis` (on
/// its grid, as `gbar estimate`); `None` for a draw without an estimate. Draw d uses the seed
/// `study::draw_seed(seed, atoms, d)`.
pub fn estimates(truth: &Config, analysis: &Analysis<'_>, atoms: u64, draws: u64, seed: u64) -> Vec<Option<f64>> {
    let sim = Simulator::from_config(truth);
    let template = &analysis.template;
    (0..draws)
        .into_par_iter()
        .map(|d| {
            let (events, _) = sim.simulate(super::draw_seed(seed, atoms, d), atoms);
            let mut acc = template.clone();
            for e in &events {
                acc.add(&e.event);
            }
            acc.estimate().map(|e| e.g_mean_m_s2)
        })
        .collect()
}

/// Mean and standard error of the mean.
fn mean_se(x: &[f64]) -> (f64, f64) {
    let n = x.len() as f64;
    let m = x.iter().sum::<f64>() / n;
    let var = x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
    (m, (var / n).sqrt())
}

/// dǧ/dθ of `p` in the analysed configuration at N = `atoms`, from `draws` paired draws of the
/// study `seed`.
pub fn derivative(
    analysis: &Analysis<'_>,
    p: &Parameter,
    atoms: u64,
    draws: u64,
    seed: u64,
) -> Result<Derivative, ConfigError> {
    let config = analysis.config;
    let value = p.value(config.raw()).unwrap_or(f64::NAN);
    let (plus, minus, scale) = sides(config, p)?;
    let up = estimates(&plus, analysis, atoms, draws, seed);
    let down = estimates(&minus, analysis, atoms, draws, seed);
    let pairs: Vec<(f64, f64)> = up.iter().zip(&down).filter_map(|(a, b)| Some(((*a)?, (*b)?))).collect();
    let slopes: Vec<f64> = pairs.iter().map(|(a, b)| (a - b) / scale).collect();
    let (d, se) = mean_se(&slopes);
    // σ of ǧ within each side (their means differ by the bias), pooled.
    let side = |x: Vec<f64>| {
        let (_, se) = mean_se(&x);
        se * se * x.len() as f64
    };
    let sigma = (0.5 * (side(pairs.iter().map(|p| p.0).collect()) + side(pairs.iter().map(|p| p.1).collect()))).sqrt();
    let g = config.physics().g_m_s2().abs();
    // NaN without two draws (no derivative, no spread); infinite when both sides saw the same
    // events (ǧ does not depend on θ here: the ceiling no atom reaches).
    let tolerance = |bound: f64| {
        if pairs.len() < 2 {
            f64::NAN
        } else if d == 0.0 && se == 0.0 {
            f64::INFINITY
        } else if p.symmetric {
            (bound / (d.abs() + 2.0 * se)).sqrt()
        } else {
            bound / (d.abs() + 2.0 * se)
        }
    };
    Ok(Derivative {
        key: p.key,
        unit: p.unit,
        value,
        step: p.step,
        atoms,
        draws: pairs.len() as u64,
        failed_draws: draws - pairs.len() as u64,
        resolved: d.abs() > 2.0 * se,
        dg_dtheta: d,
        dg_dtheta_se: se,
        g_std_m_s2: sigma,
        tolerance_0p1_percent: tolerance(1e-3 * g),
        tolerance_0p1_sigma: tolerance(0.1 * sigma),
        even: p.symmetric,
    })
}

/// The two models of a paired difference and its divisor: θ ± δθ and 2δθ, or for a parameter
/// whose configured value is a symmetry point, θ + δθ and θ itself and δθ² (the curvature of an
/// even bias: a central difference there is zero whatever the bias).
fn sides(config: &Config, p: &Parameter) -> Result<(Config, Config, f64), ConfigError> {
    if p.symmetric {
        Ok((shifted(config, p, p.step)?, config.clone(), p.step * p.step))
    } else {
        Ok((shifted(config, p, p.step)?, shifted(config, p, -p.step)?, 2.0 * p.step))
    }
}

/// The independent check of [`derivative`]: two studies at θ + δθ and θ − δθ with different
/// atoms (seeds `seed` and `seed + 1`), (mean ǧ₊ − mean ǧ₋) / 2δθ and its standard error. Its
/// error is that of the spread of ǧ, not of the model's effect alone: far larger than the
/// paired one for the same draws.
pub fn unpaired_derivative(
    analysis: &Analysis<'_>,
    p: &Parameter,
    atoms: u64,
    draws: u64,
    seed: u64,
) -> Result<(f64, f64), ConfigError> {
    let (plus, minus, scale) = sides(analysis.config, p)?;
    let up: Vec<f64> = estimates(&plus, analysis, atoms, draws, seed)
        .into_iter()
        .flatten()
        .collect();
    let down: Vec<f64> = estimates(&minus, analysis, atoms, draws, seed.wrapping_add(1))
        .into_iter()
        .flatten()
        .collect();
    let ((a, sa), (b, sb)) = (mean_se(&up), mean_se(&down));
    Ok(((a - b) / scale, (sa * sa + sb * sb).sqrt() / scale))
}
