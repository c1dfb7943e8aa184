//! `gbar study nuisance`: what marginalising nuisance parameters (`[estimator] nuisance`,
//! [`crate::nuisance`]) buys and costs, when the true values are not the configured ones.
//!
//! For each draw the true value of every nuisance parameter is drawn from its prior (the
//! Gaussian N(configured value, σ²) truncated at ±[`NUISANCE_SPAN_SIGMAS`] σ, as the estimate's
//! nodes are), N atoms are simulated with those values, and their events are analysed three
//! ways:
//! - marginalised over the parameters (the estimate of the configuration);
//! - with the parameters fixed at their configured values (what the estimate would be without
//!   the nuisance entries: its interval undercovers, since it ignores the parameters' error);
//! - with the parameters at their true values (what a perfectly known θ would give).
//!
//! The study reports how often each 68 % interval covers the true g and how much wider the
//! marginal interval is than the other two: the cost of not knowing θ.

use rand::{RngExt, SeedableRng};
use rand_distr::StandardNormal;
use serde::Serialize;

use crate::config::{Config, ConfigError, CurrentMode, NUISANCE_SPAN_SIGMAS};
use crate::estimate::Accumulator;
use crate::simulate::Simulator;

use super::draw_seed;

/// Issue 16's check of the marginal interval: it covers g in 68 ± 3 % of draws.
pub const COVERAGE_TARGET: (f64, f64) = (0.68, 0.03);

/// One draw: the true values, and what each analysis's 68 % interval did.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NuisanceDraw {
    pub draw: u64,
    /// The seed of the simulation (`gbar simulate --seed`, with the true values configured).
    pub simulation_seed: u64,
    /// The true value of each nuisance parameter, in the configuration's order and units.
    pub truth: Vec<f64>,
    /// Chamber events used by the marginal estimate.
    pub n_used: u64,
    pub marginal_covers: bool,
    /// `None` when the events exclude the configured values (no θ-fixed estimate).
    pub fixed_covers: Option<bool>,
    pub truth_covers: bool,
    /// The marginal 68 % interval's width over the θ-fixed one's (`None` without the latter).
    pub width_over_fixed: Option<f64>,
    /// The marginal 68 % interval's width over that of the true θ.
    pub width_over_truth: f64,
    /// A parameter's posterior was cut at its prior's limit (the estimate warns).
    pub at_prior_limit: bool,
    /// The posterior of θ lay on too few nodes (the estimate warns), and on how many.
    pub coarse: bool,
    pub effective_nodes: f64,
}

/// `config` without its nuisance entries and with the parameters at `values` (validated again):
/// the model the events of a draw are simulated with.
pub fn truth_config(config: &Config, values: &[f64]) -> Result<Config, ConfigError> {
    let nuisance = config.estimator().nuisance();
    config.variant(|raw| {
        raw.estimator.nuisance.clear();
        for (p, v) in nuisance.iter().zip(values) {
            p.parameter().set_value(raw, *v);
        }
    })
}

/// The truth of draw `index`: each parameter from its truncated prior, from the draw's own seed
/// (so that a draw does not depend on the others or on the thread count), and the seed of its
/// simulation.
pub fn draw_truth(config: &Config, atoms: u64, seed: u64, index: u64) -> (Vec<f64>, u64) {
    let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(draw_seed(seed, atoms, index));
    let values = config
        .estimator()
        .nuisance()
        .iter()
        .map(|p| {
            let z: f64 = loop {
                let z: f64 = rng.sample(StandardNormal);
                if z.abs() < NUISANCE_SPAN_SIGMAS {
                    break z;
                }
            };
            p.mean() + p.sigma() * z
        })
        .collect();
    (values, rng.random())
}

/// The draws `0..draws` of N = `atoms` atoms, in parallel on rayon's pool, in draw order.
/// `config` must marginalise at least one parameter. A draw whose marginal or true-θ analysis
/// gives no estimate (no chamber event, or every g excluded) is left out; `failed` counts them.
/// Once `stop` is set no new draw starts (`not_started` counts them); the finished ones are
/// kept.
pub fn run(
    config: &Config,
    mode: CurrentMode,
    (atoms, draws, seed): (u64, u64, u64),
    stop: &std::sync::atomic::AtomicBool,
    progress: &(dyn Fn() + Sync),
) -> Result<NuisanceRun, String> {
    if config.estimator().nuisance().is_empty() {
        return Err(
            "the configuration marginalises no parameter: add [estimator] nuisance = [{ key = …, sigma = … }]".into(),
        );
    }
    // Building the marginal accumulator lays out the nodes and their chamber probabilities
    // (seconds): once, then cloned per draw.
    let template = Accumulator::from_config_with_mode(config, mode);
    let g0 = config.physics().g_m_s2();
    let covers = |ci: (f64, f64)| ci.0 < g0 && g0 < ci.1;
    let width = |ci: (f64, f64)| ci.1 - ci.0;
    // A draw: its record, or `None` without a marginal or true-θ estimate.
    let draw = |d: u64| -> Result<Option<NuisanceDraw>, String> {
        let (truth, simulation_seed) = draw_truth(config, atoms, seed, d);
        let truth_cfg =
            truth_config(config, &truth).map_err(|e| format!("draw {d}: the true values {truth:?}: {e}"))?;
        let (events, _) = Simulator::from_config(&truth_cfg).simulate(simulation_seed, atoms);
        let mut marginal = template.clone();
        let mut known = Accumulator::from_config_with_mode(&truth_cfg, mode);
        for e in &events {
            marginal.add(&e.event);
            known.add(&e.event);
        }
        let (Some(e), Some(k)) = (marginal.estimate(), known.estimate()) else {
            return Ok(None);
        };
        let s = marginal
            .nuisance_summary()
            .expect("a marginal accumulator has a summary");
        Ok(Some(NuisanceDraw {
            draw: d,
            simulation_seed,
            truth,
            n_used: marginal.counts().used,
            marginal_covers: covers(e.ci68_m_s2),
            fixed_covers: s.fixed.map(|f| covers(f.ci68_m_s2)),
            truth_covers: covers(k.ci68_m_s2),
            width_over_fixed: s.ci68_width_ratio(&e),
            width_over_truth: width(e.ci68_m_s2) / width(k.ci68_m_s2),
            at_prior_limit: s.at_prior_limit(),
            coarse: s.is_coarse(),
            effective_nodes: s.effective_nodes,
        }))
    };
    let indices: Vec<u64> = (0..draws).collect();
    let outcomes = super::run_stoppable(&indices, stop, progress, |&d| draw(d));
    let mut run = NuisanceRun {
        draws: Vec::new(),
        failed: 0,
        not_started: 0,
    };
    for o in outcomes {
        match o.transpose()? {
            Some(Some(d)) => run.draws.push(d),
            Some(None) => run.failed += 1,
            None => run.not_started += 1,
        }
    }
    Ok(run)
}

/// What [`run`] did.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NuisanceRun {
    pub draws: Vec<NuisanceDraw>,
    /// Draws without a marginal or a true-θ estimate.
    pub failed: u64,
    /// Draws not started because of a stop request.
    pub not_started: u64,
}

/// The median and quartiles of some values, interpolated linearly between the order statistics
/// (the sample quantile at q is x₍ₖ₎ + f (x₍ₖ₊₁₎ − x₍ₖ₎), k + f = q (n − 1)); NaN for none.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Quartiles {
    pub median: f64,
    pub q1: f64,
    pub q3: f64,
}

impl Quartiles {
    pub fn of(values: impl Iterator<Item = f64>) -> Quartiles {
        let mut v: Vec<f64> = values.collect();
        v.sort_by(f64::total_cmp);
        let at = |q: f64| {
            if v.is_empty() {
                return f64::NAN;
            }
            let h = q * (v.len() - 1) as f64;
            let k = h.floor() as usize;
            match v.get(k + 1) {
                Some(next) => v[k] + (h - k as f64) * (next - v[k]),
                None => v[k],
            }
        };
        Quartiles {
            median: at(0.5),
            q1: at(0.25),
            q3: at(0.75),
        }
    }
}

/// The study's result: coverages with their binomial errors, the marginal minus θ-fixed
/// coverage with its paired error, and the width ratios.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NuisanceStudy {
    pub draws: u64,
    pub failed: u64,
    /// Coverage of the 68 % intervals. `coverage_se` is the binomial error at the target 68 %,
    /// √(0.68·0.32/n): how far from 68 % an honest interval's coverage falls by chance (one
    /// number for the three; not the error of a coverage far from 68 %).
    pub marginal_coverage: f64,
    pub fixed_coverage: f64,
    pub truth_coverage: f64,
    pub coverage_se: f64,
    /// Draws without a θ-fixed estimate (the events exclude the configured values): counted as
    /// not covering in `fixed_coverage`.
    pub fixed_excluded: u64,
    /// marginal − θ-fixed coverage over the same draws, and its error √(discordant)/n (the draws
    /// one interval covers and the other does not: McNemar's).
    pub coverage_gain: f64,
    pub coverage_gain_se: f64,
    pub width_over_fixed: Quartiles,
    pub width_over_truth: Quartiles,
    pub at_prior_limit: u64,
    /// Draws whose estimate warned that the nodes were too coarse.
    pub coarse: u64,
}

pub fn summarise(run: &NuisanceRun) -> NuisanceStudy {
    let d = &run.draws;
    let n = d.len() as f64;
    let frac = |f: &dyn Fn(&NuisanceDraw) -> bool| d.iter().filter(|x| f(x)).count() as f64 / n;
    let fixed = |x: &NuisanceDraw| x.fixed_covers == Some(true);
    let discordant = d.iter().filter(|x| x.marginal_covers != fixed(x)).count() as f64;
    NuisanceStudy {
        draws: d.len() as u64,
        failed: run.failed,
        marginal_coverage: frac(&|x| x.marginal_covers),
        fixed_coverage: frac(&fixed),
        truth_coverage: frac(&|x| x.truth_covers),
        coverage_se: (0.68 * 0.32 / n).sqrt(),
        fixed_excluded: d.iter().filter(|x| x.fixed_covers.is_none()).count() as u64,
        coverage_gain: frac(&|x| x.marginal_covers) - frac(&fixed),
        coverage_gain_se: discordant.sqrt() / n,
        width_over_fixed: Quartiles::of(d.iter().filter_map(|x| x.width_over_fixed)),
        width_over_truth: Quartiles::of(d.iter().map(|x| x.width_over_truth)),
        at_prior_limit: d.iter().filter(|x| x.at_prior_limit).count() as u64,
        coarse: d.iter().filter(|x| x.coarse).count() as u64,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quartiles_of_known_values() {
        let q = Quartiles::of([5.0, 1.0, 3.0, 2.0, 4.0].into_iter());
        assert_eq!((q.q1, q.median, q.q3), (2.0, 3.0, 4.0));
        // An even count: the median between the two middle values.
        let q = Quartiles::of([0.198, 2.729, 1.526, 1.602].into_iter());
        assert!((q.median - 1.564).abs() < 1e-12, "{q:?}");
        assert!((q.q1 - (0.198 + 0.75 * (1.526 - 0.198))).abs() < 1e-12, "{q:?}");
        assert!((q.q3 - (1.602 + 0.25 * (2.729 - 1.602))).abs() < 1e-12, "{q:?}");
        assert_eq!(Quartiles::of([7.0].into_iter()).q3, 7.0);
        assert!(Quartiles::of(std::iter::empty()).median.is_nan());
    }

    #[test]
    fn the_paired_error_counts_the_discordant_draws() {
        let draw = |m: bool, f: Option<bool>| NuisanceDraw {
            draw: 0,
            simulation_seed: 0,
            truth: vec![],
            n_used: 1,
            marginal_covers: m,
            fixed_covers: f,
            truth_covers: m,
            width_over_fixed: f.map(|_| 1.1),
            width_over_truth: 1.0,
            at_prior_limit: false,
            coarse: false,
            effective_nodes: 3.0,
        };
        let run = NuisanceRun {
            draws: vec![
                draw(true, Some(true)),
                draw(true, Some(false)),
                draw(true, None),
                draw(false, Some(false)),
            ],
            failed: 1,
            not_started: 0,
        };
        let s = summarise(&run);
        assert_eq!((s.marginal_coverage, s.fixed_coverage), (0.75, 0.25));
        assert_eq!(s.fixed_excluded, 1);
        // Two discordant draws of four.
        assert!((s.coverage_gain_se - 2f64.sqrt() / 4.0).abs() < 1e-15);
        assert_eq!(s.width_over_fixed.median, 1.1);
    }
}
