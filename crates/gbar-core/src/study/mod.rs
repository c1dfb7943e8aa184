//! Monte Carlo studies of the estimator: many independent draws of N atoms, each analysed like
//! `gbar estimate`, summarised per N (seed paper, Sections III and IV).
//!
//! Every draw has its own seed, derived from (study seed, N, draw index) only ([`draw_seed`]),
//! so a study is reproducible bit for bit whatever the number of threads, and can be split into
//! shards (`--shard K/N` takes the draws d with d mod N = K − 1) whose per-draw results merge into
//! exactly the unsharded study: the summary of a set of draws is computed from the draws sorted
//! by (N, index), never from partial sums.

pub mod figures;
pub mod nuisance;
pub mod paper;
pub mod resolution;
pub mod systematics;

use serde::{Deserialize, Serialize};

use crate::estimate::{Accumulator, Grid};
use crate::likelihood::CurrentModel;
use crate::numerics::splitmix64;
use crate::simulate::{Simulator, Summary};

/// The seed of draw `index` of size `atoms` in a study with seed `seed`.
pub fn draw_seed(seed: u64, atoms: u64, index: u64) -> u64 {
    splitmix64(
        splitmix64(seed)
            ^ splitmix64(atoms.wrapping_mul(0xA24B_AED4_963E_E407))
            ^ splitmix64(index.wrapping_add(0x9FB2_1C65_1E98_DF25)),
    )
}

/// The result of one draw.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DrawResult {
    pub atoms: u64,
    pub draw: u64,
    /// Chamber events used.
    pub n_used: u64,
    pub g_mean_m_s2: f64,
    pub g_std_m_s2: f64,
    pub g_mle_m_s2: f64,
    /// Whether the central 68 % interval contains the simulated g.
    pub ci68_covers: bool,
    /// Whether the central 95 % interval contains the simulated g (absent in shards written
    /// before it existed: false).
    #[serde(default)]
    pub ci95_covers: bool,
    /// Whether the grid cut the likelihood (see [`crate::estimate::Estimate::truncated`]).
    pub truncated: bool,
}

/// Which simulated events a draw analyses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Selection {
    /// Every event, as an experiment sees them.
    #[default]
    All,
    /// Only the events along the paths the likelihood models ([`crate::likelihood::reflected::is_modelled`]:
    /// the direct path and one reflection, in the open cylinder also any number of wall
    /// reflections with at most one on a horizontal surface). A diagnostic only a simulation can
    /// make: with the same draws as `All`, the difference is
    /// the effect of the paths the model leaves out.
    ModelledPaths,
}

/// Simulates and analyses draws.
#[derive(Debug, Clone)]
pub struct Study {
    pub simulator: Simulator,
    pub current: CurrentModel,
    pub grid: Grid,
    pub adaptive_limits_m_s2: Option<(f64, f64)>,
    /// Add N_disk ln P_disk(g) (`[estimator] disk_count_term`).
    pub disk_count_term: bool,
    /// The nuisance parameters marginalised (`[estimator] nuisance`; built once, cloned per draw).
    pub nuisance: Option<crate::nuisance::Marginal>,
    pub seed: u64,
    pub selection: Selection,
}

impl Study {
    /// The study of `config` analysed in `mode`: draws analysed exactly as `gbar estimate`
    /// and the live estimator analyse events (the same [`Accumulator::with_settings`]).
    pub fn from_config(
        config: &crate::config::Config,
        mode: crate::config::CurrentMode,
        seed: u64,
        selection: Selection,
    ) -> Study {
        let e = config.estimator();
        let grid = Grid::from_config(config);
        let range = crate::estimate::analysis_range_m_s2(&grid, e.adaptive_limits_m_s2());
        Study {
            simulator: Simulator::from_config(config),
            current: CurrentModel::from_config_with_mode(config, mode),
            grid,
            adaptive_limits_m_s2: e.adaptive_limits_m_s2(),
            disk_count_term: e.disk_count_term(),
            nuisance: crate::nuisance::Marginal::from_config(config, mode, range),
            seed,
            selection,
        }
    }

    /// Draw `index` of `atoms` atoms; `None` when no event was used or the likelihood vanishes
    /// on the whole grid.
    pub fn draw(&self, atoms: u64, index: u64) -> Option<DrawResult> {
        let mut events = Vec::with_capacity(atoms as usize);
        let seed = draw_seed(self.seed, atoms, index);
        self.simulator
            .simulate_range(seed, 0, atoms, &mut events, &mut Summary::default());
        let mut acc = Accumulator::with_settings(
            self.current.clone(),
            self.grid.clone(),
            self.adaptive_limits_m_s2,
            self.disk_count_term,
        );
        if let Some(m) = &self.nuisance {
            acc = acc.with_nuisance(m.clone());
        }
        for e in &events {
            if self.selection == Selection::All || crate::likelihood::reflected::is_modelled(&self.simulator.model, e) {
                acc.add(&e.event);
            }
        }
        let e = acc.estimate()?;
        let g0 = self.simulator.model.g_m_s2;
        Some(DrawResult {
            atoms,
            draw: index,
            n_used: acc.counts().used,
            g_mean_m_s2: e.g_mean_m_s2,
            g_std_m_s2: e.g_std_m_s2,
            g_mle_m_s2: e.g_mle_m_s2,
            ci68_covers: e.ci68_m_s2.0 < g0 && g0 < e.ci68_m_s2.1,
            ci95_covers: e.ci95_m_s2.0 < g0 && g0 < e.ci95_m_s2.1,
            truncated: e.truncated,
        })
    }
}

/// What [`run_draws`] did: the results, the draws without an estimate, the draws not started.
#[derive(Debug, Clone, Default)]
pub struct DrawRun {
    pub results: Vec<DrawResult>,
    /// The draws (N, index) that gave no estimate (no event used, or a vanishing likelihood).
    pub failed: Vec<(u64, u64)>,
    /// The draws not started because `stop` was set.
    pub not_started: usize,
}

impl DrawRun {
    /// Whether some draws were not run (a stop request).
    pub fn interrupted(&self) -> bool {
        self.not_started > 0
    }
}

/// The draw scheduler of every study: run `jobs`, each (N, draw index), of `study` in parallel
/// on rayon's pool. `progress` is called once per finished draw, from the worker threads (a
/// progress bar, a counter). Once `stop` is set (the binary sets it on Ctrl-C) no new draw
/// starts and the finished ones are kept, so an interrupted study still reports what it has.
/// Results are in the order of `jobs`, whatever the thread count.
pub fn run_draws(
    study: &Study,
    jobs: &[(u64, u64)],
    stop: &std::sync::atomic::AtomicBool,
    progress: &(dyn Fn() + Sync),
) -> DrawRun {
    let outcomes = run_stoppable(jobs, stop, progress, |&(n, d)| (n, d, study.draw(n, d)));
    let mut run = DrawRun::default();
    for outcome in outcomes {
        match outcome {
            None => run.not_started += 1,
            Some((_, _, Some(r))) => run.results.push(r),
            Some((n, d, None)) => run.failed.push((n, d)),
        }
    }
    run
}

/// Run `job` on each of `jobs` in parallel on rayon's pool, calling `progress` after each; once
/// `stop` is set no new job starts (`None` in its place). Results are in the order of `jobs`.
/// The scheduler of [`run_draws`] and of [`nuisance::run`].
pub fn run_stoppable<J: Sync, T: Send>(
    jobs: &[J],
    stop: &std::sync::atomic::AtomicBool,
    progress: &(dyn Fn() + Sync),
    job: impl Fn(&J) -> T + Sync,
) -> Vec<Option<T>> {
    use rayon::prelude::*;
    jobs.par_iter()
        .map(|j| {
            if stop.load(std::sync::atomic::Ordering::SeqCst) {
                return None;
            }
            let r = job(j);
            progress();
            Some(r)
        })
        .collect()
}

/// Which draws a shard runs: `index`/`count`, 1-based index.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    pub index: u64,
    pub count: u64,
}

impl Shard {
    pub const WHOLE: Shard = Shard { index: 1, count: 1 };

    pub fn takes(&self, draw: u64) -> bool {
        draw % self.count == self.index - 1
    }
}

impl std::str::FromStr for Shard {
    type Err = String;
    fn from_str(s: &str) -> Result<Shard, String> {
        let (k, n) = s
            .split_once('/')
            .ok_or_else(|| format!("`{s}`: expected K/N, e.g. 3/10"))?;
        let index: u64 = k
            .trim()
            .parse()
            .map_err(|_| format!("`{s}`: K must be a whole number"))?;
        let count: u64 = n
            .trim()
            .parse()
            .map_err(|_| format!("`{s}`: N must be a whole number"))?;
        if count == 0 || index == 0 || index > count {
            return Err(format!("`{s}`: expected 1 <= K <= N"));
        }
        Ok(Shard { index, count })
    }
}

/// Summary of the draws of one N.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Row {
    pub atoms: u64,
    pub draws: u64,
    /// Draws without an estimate: no event used, or the likelihood vanished on the whole grid
    /// (not in the statistics).
    pub failed_draws: u64,
    /// Draws whose likelihood the grid cut (their ǧ is biased towards the grid's centre).
    pub truncated_draws: u64,
    pub mean_chamber_events: f64,
    pub g_mean_m_s2: f64,
    /// Standard deviation of ǧ over the draws.
    pub g_std_m_s2: f64,
    /// Its standard error, from the sample kurtosis κ: σ/2 · √((κ − (D − 3)/(D − 1))/D) for D
    /// draws (the Gaussian formula σ/√(2(D − 1)) understates it by √((κ − 1)/2), 1.5 at the
    /// κ ≈ 5.7 seen at small N).
    pub g_std_se_m_s2: f64,
    /// σ / g × √N.
    pub rel_std_sqrt_n: f64,
    /// Mean ǧ − g and its relative value.
    pub bias_m_s2: f64,
    pub rel_bias: f64,
    /// Standard error of the mean ǧ.
    pub bias_se_m_s2: f64,
    /// E[(ǧ − μ)⁴] / σ⁴ (3 for a Gaussian, 6 for a Laplace distribution).
    pub kurtosis: f64,
    /// Its standard error (jackknife over the draws).
    pub kurtosis_se: f64,
    /// Central 95 % range of ǧ.
    pub range95_m_s2: [f64; 2],
    /// Fraction of draws whose 68 % interval covers g, and its binomial standard error.
    pub ci68_coverage: f64,
    pub ci68_coverage_se: f64,
    /// Fraction of draws whose 95 % interval covers g, and its binomial standard error.
    pub ci95_coverage: f64,
    pub ci95_coverage_se: f64,
    /// The Cramér–Rao relative spread times √N (the same for every N).
    pub crb_rel_sigma_sqrt_n: f64,
    /// The min-max model's relative spread times √N: 1/(√2 f_mm g √N).
    pub minmax_rel_sigma_sqrt_n: f64,
}

/// Per-N summaries of a set of draws (any order; sorted here so the result does not depend on
/// how the draws were produced). Sizes with fewer than two successful draws are left out.
pub fn summarise(
    draws: &[DrawResult],
    failed: &[(u64, u64)],
    g0: f64,
    crb_rel_sigma_sqrt_n: f64,
    minmax_rel_sigma_times_n: f64,
) -> Vec<Row> {
    let mut sorted = draws.to_vec();
    sorted.sort_by_key(|d| (d.atoms, d.draw));
    let mut sizes: Vec<u64> = sorted
        .iter()
        .map(|d| d.atoms)
        .chain(failed.iter().map(|f| f.0))
        .collect();
    sizes.sort_unstable();
    sizes.dedup();
    // A size needs two successful draws for a spread (an interrupted run may have fewer).
    sizes.retain(|&n| sorted.iter().filter(|d| d.atoms == n).count() >= 2);
    sizes
        .into_iter()
        .map(|n| {
            let these: Vec<&DrawResult> = sorted.iter().filter(|d| d.atoms == n).collect();
            let k = these.len() as f64;
            let g: Vec<f64> = these.iter().map(|d| d.g_mean_m_s2).collect();
            let mean = g.iter().sum::<f64>() / k;
            let var = g.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (k - 1.0);
            let sd = var.sqrt();
            let m4 = g.iter().map(|x| (x - mean).powi(4)).sum::<f64>() / k;
            let m2 = g.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / k;
            // A fraction of the draws and its binomial standard error.
            let fraction = |f: fn(&DrawResult) -> bool| {
                let p = these.iter().filter(|d| f(d)).count() as f64 / k;
                (p, (p * (1.0 - p) / k).sqrt())
            };
            let (ci68_coverage, ci68_coverage_se) = fraction(|d| d.ci68_covers);
            let (ci95_coverage, ci95_coverage_se) = fraction(|d| d.ci95_covers);
            let mut s = g.clone();
            s.sort_by(f64::total_cmp);
            let q = |p: f64| {
                let x = p * (s.len() - 1) as f64;
                let i = x.floor() as usize;
                let f = x - i as f64;
                if i + 1 < s.len() {
                    s[i] * (1.0 - f) + s[i + 1] * f
                } else {
                    s[i]
                }
            };
            Row {
                atoms: n,
                draws: these.len() as u64,
                failed_draws: failed.iter().filter(|f| f.0 == n).count() as u64,
                truncated_draws: these.iter().filter(|d| d.truncated).count() as u64,
                mean_chamber_events: these.iter().map(|d| d.n_used as f64).sum::<f64>() / k,
                g_mean_m_s2: mean,
                g_std_m_s2: sd,
                g_std_se_m_s2: sd_standard_error(sd, m4 / (m2 * m2), k),
                rel_std_sqrt_n: sd / g0.abs() * (n as f64).sqrt(),
                bias_m_s2: mean - g0,
                rel_bias: (mean - g0) / g0.abs(),
                bias_se_m_s2: sd / k.sqrt(),
                kurtosis: m4 / (m2 * m2),
                kurtosis_se: jackknife_kurtosis_se(&g),
                range95_m_s2: [q(0.025), q(0.975)],
                ci68_coverage,
                ci68_coverage_se,
                ci95_coverage,
                ci95_coverage_se,
                crb_rel_sigma_sqrt_n,
                minmax_rel_sigma_sqrt_n: minmax_rel_sigma_times_n / (n as f64).sqrt(),
            }
        })
        .collect()
}

/// The standard error of a sample standard deviation `sd` of `k` values of kurtosis `kurtosis`:
/// Var(s²) = (μ4 − σ⁴ (k − 3)/(k − 1))/k, and s.e.(s) = s.e.(s²)/(2s).
pub fn sd_standard_error(sd: f64, kurtosis: f64, k: f64) -> f64 {
    0.5 * sd * ((kurtosis - (k - 3.0) / (k - 1.0)).max(0.0) / k).sqrt()
}

/// The jackknife standard error of the sample kurtosis m4/m2² of `x` (power sums of the
/// centred values, each left out in turn: O(n)).
pub fn jackknife_kurtosis_se(x: &[f64]) -> f64 {
    let n = x.len();
    if n < 4 {
        return f64::NAN;
    }
    let mean = x.iter().sum::<f64>() / n as f64;
    let c: Vec<f64> = x.iter().map(|v| v - mean).collect();
    let s: [f64; 4] = [1, 2, 3, 4].map(|p| c.iter().map(|v| v.powi(p)).sum::<f64>());
    let m = (n - 1) as f64;
    let leave_out: Vec<f64> = c
        .iter()
        .map(|&v| {
            // Moments of the other n − 1 centred values about their own mean a.
            let (s1, s2, s3, s4) = (s[0] - v, s[1] - v * v, s[2] - v.powi(3), s[3] - v.powi(4));
            let a = s1 / m;
            let m2 = s2 / m - a * a;
            let m4 = (s4 - 4.0 * a * s3 + 6.0 * a * a * s2 - 4.0 * a.powi(3) * s1) / m + a.powi(4);
            m4 / (m2 * m2)
        })
        .collect();
    let mean_k = leave_out.iter().sum::<f64>() / n as f64;
    ((m / n as f64) * leave_out.iter().map(|k| (k - mean_k).powi(2)).sum::<f64>()).sqrt()
}

/// A partial (or whole) study as written to disk, to merge shards.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Partial {
    pub seed: u64,
    pub atoms: Vec<u64>,
    pub draws: u64,
    pub shard: Shard,
    pub mode: String,
    pub g_m_s2: f64,
    pub crb_rel_sigma_sqrt_n: f64,
    pub minmax_rel_sigma_times_n: f64,
    /// The validated configuration (TOML), so that only shards of one study merge.
    pub config_toml: String,
    pub results: Vec<DrawResult>,
    /// (atoms, draw) of draws without an estimate (no event used, or the likelihood vanished).
    pub failed: Vec<(u64, u64)>,
    /// Whether the run was interrupted (some draws missing).
    pub interrupted: bool,
}

/// Why partial results do not merge.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MergeError {
    #[error("no partial results given")]
    Empty,
    #[error("part {index} is of another study ({what} differs)")]
    Mismatch { index: usize, what: &'static str },
    #[error("shard {shard} of {count} appears twice")]
    Duplicate { shard: u64, count: u64 },
    #[error("shards missing: {missing:?} of {count}")]
    Missing { missing: Vec<u64>, count: u64 },
}

/// Merge the shards of one study into the whole (exactly the unsharded result).
pub fn merge(parts: &[Partial]) -> Result<Partial, MergeError> {
    let first = parts.first().ok_or(MergeError::Empty)?;
    let count = first.shard.count;
    let mut seen = vec![false; count as usize];
    for (i, p) in parts.iter().enumerate() {
        let what = if p.seed != first.seed {
            Some("seed")
        } else if p.atoms != first.atoms {
            Some("atoms")
        } else if p.draws != first.draws {
            Some("draws")
        } else if p.mode != first.mode {
            Some("mode")
        } else if p.config_toml != first.config_toml {
            Some("configuration")
        } else if p.shard.count != count {
            Some("shard count")
        } else {
            None
        };
        if let Some(what) = what {
            return Err(MergeError::Mismatch { index: i + 1, what });
        }
        let k = (p.shard.index - 1) as usize;
        if seen[k] {
            return Err(MergeError::Duplicate {
                shard: p.shard.index,
                count,
            });
        }
        seen[k] = true;
    }
    let missing: Vec<u64> = seen
        .iter()
        .enumerate()
        .filter(|(_, s)| !**s)
        .map(|(i, _)| i as u64 + 1)
        .collect();
    if !missing.is_empty() {
        return Err(MergeError::Missing { missing, count });
    }
    let mut results: Vec<DrawResult> = parts.iter().flat_map(|p| p.results.iter().copied()).collect();
    results.sort_by_key(|d| (d.atoms, d.draw));
    let mut failed: Vec<(u64, u64)> = parts.iter().flat_map(|p| p.failed.iter().copied()).collect();
    failed.sort_unstable();
    Ok(Partial {
        shard: Shard::WHOLE,
        results,
        failed,
        interrupted: parts.iter().any(|p| p.interrupted),
        ..first.clone()
    })
}
