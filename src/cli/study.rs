//! `gbar study`: Monte Carlo studies of the estimator (dispersion against N), sharding, merging.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use serde_json::json;

use gbar::config::CurrentMode;
use gbar::fisher::fisher;
use gbar::simulate::Simulator;
use gbar::study::{DrawResult, Partial, Shard, Study, merge, summarise};

use super::{Failure, MAX_DRAWS, MAX_FISHER_ATOMS, MAX_HELD_ATOMS, bad_input, count, load_config};

#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// The spread of ǧ against the number of atoms N (seed, Section IV).
    Dispersion(DispersionArgs),
    /// σ√N against the photodetachment time scale τ for several N (seed, last figure of IV).
    Tau(TauArgs),
    /// The same draws with and without quantum reflection (seed, Section V).
    Qr(QrArgs),
    /// σ√N/g and the Cramér–Rao bound against the detector's position and time resolution,
    /// with and without the disks: where the shadow edges' gain vanishes.
    Resolution(ResolutionArgs),
    /// The bias of ǧ per unit of each model parameter (events simulated with θ ± δθ, analysed
    /// with θ, the same atoms) and the tolerance on each that keeps it below 0.1 % and 0.1 σ.
    Systematics(SystematicsArgs),
    /// The coverage and width of the interval marginalised over the configuration's
    /// `[estimator] nuisance` parameters, their true values drawn from the priors, against the
    /// interval with them fixed at the configured values and with them known.
    Nuisance(NuisanceArgs),
    /// Combine the partial results of shards into the result of the whole study.
    Merge(MergeArgs),
    /// Every figure of the seed paper and REPORT.md.
    Paper(super::paper::Args),
}

#[derive(Debug, clap::Args)]
pub struct DispersionArgs {
    /// Experiment configuration (TOML).
    #[arg(long)]
    config: PathBuf,
    #[command(flatten)]
    common: Common,
    /// Run only the K-th of N slices of the draws (1-based), for batch clusters.
    #[arg(long)]
    shard: Option<Shard>,
    /// Print the summary as one JSON object.
    #[arg(long)]
    json: bool,
    /// Directory for the results: partial-K-of-N.json (the draws), and for a whole study
    /// dispersion.json and dispersion.csv.
    #[arg(long)]
    out: Option<PathBuf>,
}

#[derive(Debug, clap::Args)]
pub struct TauArgs {
    /// Experiment configuration (TOML); its source.tau_s is replaced by each --taus value.
    #[arg(long)]
    config: PathBuf,
    #[command(flatten)]
    common: Common,
    /// Photodetachment time scales τ, s, comma-separated.
    #[arg(long, value_delimiter = ',', required = true)]
    taus: Vec<f64>,
    #[arg(long)]
    json: bool,
    /// Directory for tau.json.
    #[arg(long)]
    out: Option<PathBuf>,
}

#[derive(Debug, clap::Args)]
pub struct QrArgs {
    /// Experiment configuration (TOML); run with quantum reflection off and on.
    #[arg(long)]
    config: PathBuf,
    #[command(flatten)]
    common: Common,
    /// Atoms simulated for the fractions per surface.
    #[arg(long, default_value_t = 1_000_000)]
    fraction_atoms: u64,
    #[arg(long)]
    json: bool,
    /// Directory for qr.json.
    #[arg(long)]
    out: Option<PathBuf>,
}

#[derive(Debug, clap::Args)]
pub struct ResolutionArgs {
    /// Experiment configuration (TOML); its [detector] resolutions are replaced by each setting
    /// (its efficiencies kept).
    #[arg(long)]
    config: PathBuf,
    #[command(flatten)]
    common: Common,
    /// Position resolutions σ_x, m, comma-separated, each with no time resolution.
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true, default_values_t = gbar::study::resolution::POSITION_RESOLUTIONS_M)]
    position_resolutions: Vec<f64>,
    /// Time resolutions σ_t, s, comma-separated, each with no position resolution.
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true, default_values_t = gbar::study::resolution::TIME_RESOLUTIONS_S)]
    time_resolutions: Vec<f64>,
    #[arg(long)]
    json: bool,
    /// Directory for resolution.json.
    #[arg(long)]
    out: Option<PathBuf>,
}

#[derive(Debug, clap::Args)]
pub struct SystematicsArgs {
    /// Experiment configuration (TOML): the model the events are analysed with.
    #[arg(long)]
    config: PathBuf,
    #[command(flatten)]
    common: Common,
    /// The parameters to vary (configuration keys, comma-separated; default: every one the
    /// configuration has, of disks.height_m, disks.radius_m, chamber.radius_m,
    /// chamber.floor_z_m, source.excess_energy_ueV, source.trap_frequency_hz, source.tau_s,
    /// detector.time_resolution_s).
    #[arg(long, value_delimiter = ',')]
    parameters: Option<Vec<String>>,
    #[arg(long)]
    json: bool,
    /// Directory for systematics.json.
    #[arg(long)]
    out: Option<PathBuf>,
}

#[derive(Debug, clap::Args)]
pub struct NuisanceArgs {
    /// Experiment configuration (TOML) with `[estimator] nuisance` entries: the priors the true
    /// values are drawn from and the estimate marginalises over.
    #[arg(long)]
    config: PathBuf,
    #[command(flatten)]
    common: Common,
    #[arg(long)]
    json: bool,
    /// Directory for nuisance.json.
    #[arg(long)]
    out: Option<PathBuf>,
}

#[derive(Debug, clap::Args)]
pub struct MergeArgs {
    /// The partial-K-of-N.json files of all shards.
    #[arg(required = true)]
    parts: Vec<PathBuf>,
    /// Directory for dispersion.json, dispersion.csv and partial-1-of-1.json.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print the summary as one JSON object.
    #[arg(long)]
    json: bool,
}

pub fn run(c: Command) -> Result<(), Failure> {
    // Install the Ctrl-C handler before any work, so that an early interrupt is handled too.
    super::interrupt_flag();
    match c {
        Command::Dispersion(a) => dispersion(a),
        Command::Tau(a) => tau(a),
        Command::Qr(a) => qr(a),
        Command::Resolution(a) => resolution(a),
        Command::Systematics(a) => systematics(a),
        Command::Nuisance(a) => nuisance(a),
        Command::Merge(a) => merge_parts(a),
        Command::Paper(a) => super::paper::run(a),
    }
}

fn dispersion(a: DispersionArgs) -> Result<(), Failure> {
    let config = super::analysable(load_config(&a.config)?)?;
    let (partial, _) = run_dispersion(&config, &a.common, a.shard.unwrap_or(Shard::WHOLE))?;
    finish(&partial, a.out.as_deref(), a.json)
}

/// The flags shared by the studies.
#[derive(Debug, Clone, clap::Args)]
pub struct Common {
    /// Numbers of atoms per draw, comma-separated (e.g. 100,1000,10000).
    #[arg(long, value_delimiter = ',', required = true)]
    atoms: Vec<u64>,
    /// Independent draws per N.
    #[arg(long)]
    draws: u64,
    /// Seed of the study (each draw's seed derives from it, N and the draw index).
    #[arg(long)]
    seed: u64,
    /// Evaluation of the current (default: the configuration's estimator.mode).
    #[arg(long)]
    mode: Option<CurrentMode>,
    /// Atoms for the Fisher information behind the Cramér–Rao and min-max columns.
    #[arg(long, default_value_t = 1_000_000)]
    fisher_atoms: u64,
}

impl Common {
    /// Refuse counts that cannot be run: at least 2 draws (a spread), and no more atoms or
    /// draws than memory holds (see [`MAX_HELD_ATOMS`], [`MAX_DRAWS`], [`MAX_FISHER_ATOMS`]).
    fn validate(&self) -> Result<(), Failure> {
        for &n in &self.atoms {
            count(
                n,
                "--atoms",
                1,
                MAX_HELD_ATOMS,
                "atoms per draw, whose events are held in memory",
            )?;
        }
        count(
            self.draws,
            "--draws",
            2,
            MAX_DRAWS,
            "draws per N, whose results are held in memory",
        )?;
        count(
            self.fisher_atoms,
            "--fisher-atoms",
            1,
            MAX_FISHER_ATOMS,
            "atoms of the Fisher Monte Carlo",
        )?;
        Ok(())
    }
}

/// Run the draws of one configuration (the shard's share), with progress and Ctrl-C handling;
/// with the Fisher report of its bounds.
fn run_dispersion(
    config: &gbar::config::Config,
    c: &Common,
    shard: Shard,
) -> Result<(Partial, gbar::fisher::FisherReport), Failure> {
    c.validate()?;
    let mode = c.mode.unwrap_or(config.estimator().mode());
    let study = Study::from_config(config, mode, c.seed, gbar::study::Selection::All);
    let report = fisher(&study.simulator.model, mode, c.fisher_atoms, c.seed);
    eprintln!(
        "gbar study: seed {}, N = {:?}, {} draws each, mode {mode}, τ = {} s, shard {}/{}; Cramér–Rao σ/g √N = {:.5}",
        c.seed,
        c.atoms,
        c.draws,
        config.source().tau_s(),
        shard.index,
        shard.count,
        report.crb_rel_sigma_sqrt_n
    );
    if let Some(m) = &study.nuisance {
        // The Cramér–Rao bound above is that of the fixed model (θ known).
        eprintln!(
            "gbar study: the estimates are marginalised over {} (the bound is that of θ known)",
            gbar::nuisance::describe(&m.parameters)
        );
    }
    let jobs: Vec<(u64, u64)> = c
        .atoms
        .iter()
        .flat_map(|&n| (0..c.draws).filter(|&d| shard.takes(d)).map(move |d| (n, d)))
        .collect();
    let (results, failed, interrupted) = run_jobs(&study, &jobs);
    Ok((
        Partial {
            seed: c.seed,
            atoms: c.atoms.clone(),
            draws: c.draws,
            shard,
            mode: mode.to_string(),
            g_m_s2: study.simulator.model.g_m_s2,
            crb_rel_sigma_sqrt_n: report.crb_rel_sigma_sqrt_n,
            minmax_rel_sigma_times_n: report.minmax_rel_sigma_times_n,
            config_toml: config.to_toml_string(),
            results,
            failed,
            interrupted,
        },
        report,
    ))
}

/// Run the draws `jobs` = (N, draw index) with [`gbar::study::run_draws`], a progress bar on a
/// terminal and Ctrl-C (no new draw starts; the finished draws are kept and the interruption is
/// said on stderr).
pub(super) fn run_with_progress(study: &Study, jobs: &[(u64, u64)]) -> gbar::study::DrawRun {
    let stop = super::interrupt_flag();
    let progress = progress_bar(jobs.len());
    let run = gbar::study::run_draws(study, jobs, &stop, &|| {
        if let Some(pb) = &progress {
            pb.inc(1);
        }
    });
    if let Some(pb) = &progress {
        pb.finish_and_clear();
    }
    if run.interrupted() {
        eprintln!(
            "gbar study: interrupted: {} of {} draws complete, kept",
            run.results.len() + run.failed.len(),
            jobs.len()
        );
    }
    run
}

/// A progress bar of `draws` draws on a terminal's stderr (none otherwise).
fn progress_bar(draws: usize) -> Option<ProgressBar> {
    std::io::stderr().is_terminal().then(|| {
        let pb = ProgressBar::new(draws as u64);
        pb.set_style(
            ProgressStyle::with_template("{elapsed_precise} [{bar:40}] {pos}/{len} draws {per_sec} eta {eta}")
                .expect("valid template")
                .progress_chars("=> "),
        );
        pb
    })
}

/// [`run_with_progress`] as (results, draws without an estimate, interrupted).
pub(super) fn run_jobs(study: &Study, jobs: &[(u64, u64)]) -> (Vec<DrawResult>, Vec<(u64, u64)>, bool) {
    let run = run_with_progress(study, jobs);
    let interrupted = run.interrupted();
    (run.results, run.failed, interrupted)
}

fn tau(a: TauArgs) -> Result<(), Failure> {
    let config = super::analysable(load_config(&a.config)?)?;
    a.common.validate()?;
    if a.taus.iter().any(|t| !(t.is_finite() && *t > 0.0)) {
        return Err(bad_input(anyhow::anyhow!(
            "--taus must all be finite and > 0 (seconds)"
        )));
    }
    let mut rows = Vec::new();
    for &t in &a.taus {
        let cfg = config
            .variant(|raw| raw.source.tau_s = t)
            .map_err(|e| bad_input(e.into()))?;
        let (p, edge) = run_dispersion(&cfg, &a.common, Shard::WHOLE)?;
        for r in summarise(
            &p.results,
            &p.failed,
            p.g_m_s2,
            p.crb_rel_sigma_sqrt_n,
            p.minmax_rel_sigma_times_n,
        ) {
            let mut v = serde_json::to_value(r)?;
            v["tau_s"] = json!(t);
            // The seed's dotted line: the Cramér–Rao bound from the edge term alone.
            v["crb_edge_term_rel_sigma_sqrt_n"] = json!(gbar::fisher::crb_rel_sigma_sqrt_n(p.g_m_s2, edge.edge_term));
            rows.push(v);
        }
    }
    let out = json!({ "study": "tau", "seed": a.common.seed, "draws": a.common.draws, "atoms": a.common.atoms, "taus_s": a.taus, "rows": rows });
    print_and_save(&out, a.out.as_deref(), "tau.json", a.json, |v| {
        let mut s = String::from("  τ (s)      N  σ/g·√N   CRB     CRB(I2)  kurtosis\n");
        for r in v["rows"].as_array().into_iter().flatten() {
            s += &format!(
                "{:>8.1e} {:>6}  {:.4}  {:.4}  {:.4}  {:>6.2}\n",
                r["tau_s"].as_f64().unwrap_or(f64::NAN),
                r["atoms"],
                r["rel_std_sqrt_n"].as_f64().unwrap_or(f64::NAN),
                r["crb_rel_sigma_sqrt_n"].as_f64().unwrap_or(f64::NAN),
                r["crb_edge_term_rel_sigma_sqrt_n"].as_f64().unwrap_or(f64::NAN),
                r["kurtosis"].as_f64().unwrap_or(f64::NAN)
            );
        }
        s
    })
}

fn resolution(a: ResolutionArgs) -> Result<(), Failure> {
    use gbar::study::resolution::{Setting, settings, with_resolution, without_disks};
    let config = super::analysable(load_config(&a.config)?)?;
    a.common.validate()?;
    writable_out(a.out.as_deref())?;
    let points = settings(&a.position_resolutions, &a.time_resolutions).map_err(|e| bad_input(anyhow::anyhow!(e)))?;
    // Every setting is checked before any is run: a scan refused at its last point would waste
    // the others.
    let mut configs = Vec::new();
    for &s in &points {
        let cfg = with_resolution(&config, s).map_err(|e| bad_input(e.into()))?;
        cfg.check_analysable().map_err(|e| {
            bad_input(anyhow::anyhow!(
                "{e} (setting σ_x = {} m, σ_t = {} s)",
                s.position_resolution_m,
                s.time_resolution_s
            ))
        })?;
        let bare = without_disks(&cfg).map_err(|e| bad_input(e.into()))?;
        configs.push((s, cfg, bare));
    }
    let mode = a.common.mode.unwrap_or(config.estimator().mode());
    let mut rows = Vec::new();
    for (s, cfg, bare) in &configs {
        let Setting {
            position_resolution_m: sx,
            time_resolution_s: st,
        } = *s;
        eprintln!("gbar study resolution: σ_x = {sx} m, σ_t = {st} s");
        let (p, with_report) = run_dispersion(cfg, &a.common, Shard::WHOLE)?;
        let bare_model = gbar::simulate::Model::from_config(bare);
        // In the open cylinder without disks the information per atom is not finite
        // ([`gbar::fisher::information_is_finite`]): no bound, no gain.
        let bare_report = gbar::fisher::information_is_finite(&bare_model)
            .then(|| fisher(&bare_model, mode, a.common.fisher_atoms, a.common.seed));
        for r in summarise(
            &p.results,
            &p.failed,
            p.g_m_s2,
            with_report.crb_rel_sigma_sqrt_n,
            with_report.minmax_rel_sigma_times_n,
        ) {
            let mut v = serde_json::to_value(r)?;
            v["position_resolution_m"] = json!(sx);
            v["time_resolution_s"] = json!(st);
            v["crb_rel_sigma_sqrt_n_se"] = json!(with_report.crb_rel_sigma_sqrt_n_se);
            let (gain, gain_se) = match &bare_report {
                Some(b) => {
                    v["crb_no_disks_rel_sigma_sqrt_n"] = json!(b.crb_rel_sigma_sqrt_n);
                    v["crb_no_disks_rel_sigma_sqrt_n_se"] = json!(b.crb_rel_sigma_sqrt_n_se);
                    gbar::study::resolution::edge_gain(&with_report, b)
                }
                None => {
                    v["crb_no_disks_rel_sigma_sqrt_n"] = json!(null);
                    v["no_disks_information_finite"] = json!(false);
                    (f64::NAN, f64::NAN)
                }
            };
            v["edge_gain"] = json!(gain);
            v["edge_gain_se"] = json!(gain_se);
            rows.push(v);
        }
        if p.interrupted {
            break;
        }
    }
    let out = json!({
        "study": "resolution",
        "seed": a.common.seed,
        "draws": a.common.draws,
        "atoms": a.common.atoms,
        "mode": mode.to_string(),
        "fisher_atoms": a.common.fisher_atoms,
        "config_toml": config.to_toml_string(),
        "rows": rows,
    });
    print_and_save(&out, a.out.as_deref(), "resolution.json", a.json, |v| {
        let mut s = String::from("  σ_x (mm)  σ_t (µs)      N  σ/g·√N         CRB       CRB no disks  edge gain\n");
        for r in v["rows"].as_array().into_iter().flatten() {
            let f = |k: &str| r[k].as_f64().unwrap_or(f64::NAN);
            s += &format!(
                "  {:>8.2}  {:>8.1}  {:>5}  {:.4}±{:.4}  {:.4}±{:.4}  {:.4}±{:.4}  {:.3}±{:.3}\n",
                1e3 * f("position_resolution_m"),
                1e6 * f("time_resolution_s"),
                r["atoms"],
                f("rel_std_sqrt_n"),
                f("g_std_se_m_s2") / f("g_std_m_s2").max(f64::MIN_POSITIVE) * f("rel_std_sqrt_n"),
                f("crb_rel_sigma_sqrt_n"),
                f("crb_rel_sigma_sqrt_n_se"),
                f("crb_no_disks_rel_sigma_sqrt_n"),
                f("crb_no_disks_rel_sigma_sqrt_n_se"),
                f("edge_gain"),
                f("edge_gain_se"),
            );
        }
        s
    })
}

fn nuisance(a: NuisanceArgs) -> Result<(), Failure> {
    let config = super::analysable(load_config(&a.config)?)?;
    a.common.validate()?;
    writable_out(a.out.as_deref())?;
    let priors = config.estimator().nuisance();
    if priors.is_empty() {
        return Err(bad_input(anyhow::anyhow!(
            "{}: [estimator] nuisance is empty: the study draws the true values of the parameters it names from their priors (e.g. nuisance = [{{ key = \"disks.height_m\", sigma = 1e-3 }}])",
            a.config.display()
        )));
    }
    let described = gbar::nuisance::describe(&priors);
    let mode = a.common.mode.unwrap_or(config.estimator().mode());
    let stop = super::interrupt_flag();
    let mut rows = Vec::new();
    for &n in &a.common.atoms {
        eprintln!(
            "gbar study nuisance: N = {n}, {} draws, the true {described} drawn from the priors",
            a.common.draws
        );
        let pb = progress_bar(a.common.draws as usize);
        let run = gbar::study::nuisance::run(&config, mode, (n, a.common.draws, a.common.seed), &stop, &|| {
            if let Some(pb) = &pb {
                pb.inc(1);
            }
        })
        .map_err(|e| anyhow::anyhow!(e))?;
        if let Some(pb) = &pb {
            pb.finish_and_clear();
        }
        let mut v = serde_json::to_value(gbar::study::nuisance::summarise(&run))?;
        v["atoms"] = json!(n);
        v["not_started"] = json!(run.not_started);
        v["draw_results"] = serde_json::to_value(&run.draws)?;
        rows.push(v);
        if run.not_started > 0 {
            eprintln!(
                "gbar study nuisance: interrupted: {} of {} draws complete, kept",
                a.common.draws - run.not_started,
                a.common.draws
            );
            break;
        }
    }
    let out = json!({
        "study": "nuisance",
        "seed": a.common.seed,
        "draws": a.common.draws,
        "mode": mode.to_string(),
        "nuisance": described,
        "coverage_target": gbar::study::nuisance::COVERAGE_TARGET,
        "interrupted": rows.iter().any(|r| r["not_started"].as_u64().unwrap_or(0) > 0),
        "config_toml": config.to_toml_string(),
        "rows": rows,
    });
    print_and_save(&out, a.out.as_deref(), "nuisance.json", a.json, |v| {
        let mut s = format!("marginalised over {}\n", v["nuisance"].as_str().unwrap_or(""));
        if v["interrupted"] == true {
            s += "INTERRUPTED (Ctrl-C): the study below is partial\n";
        }
        for r in v["rows"].as_array().into_iter().flatten() {
            let f = |k: &str| r[k].as_f64().unwrap_or(f64::NAN);
            let q = |k: &str| {
                let g = |p: &str| r[k][p].as_f64().unwrap_or(f64::NAN);
                format!("median {:.3} (quartiles {:.3}, {:.3})", g("median"), g("q1"), g("q3"))
            };
            s += &format!(
                "N = {}, {} draws ({} without an estimate, {} not started):\n  68 % coverage: marginal {:.3} ± {:.3} (binomial at 68 %), fixed at the configured values {:.3} ({} draws exclude them), true values {:.3}\n  marginal − fixed: {:+.3} ± {:.3} (paired)\n  marginal width / fixed width: {}\n  marginal width / width with the true values: {}\n  draws whose posterior is cut at the prior's limit: {}; on too few nodes: {}\n",
                r["atoms"],
                r["draws"],
                r["failed"],
                r["not_started"],
                f("marginal_coverage"),
                f("coverage_se"),
                f("fixed_coverage"),
                r["fixed_excluded"],
                f("truth_coverage"),
                f("coverage_gain"),
                f("coverage_gain_se"),
                q("width_over_fixed"),
                q("width_over_truth"),
                r["at_prior_limit"],
                r["coarse"],
            );
        }
        s
    })
}

fn systematics(a: SystematicsArgs) -> Result<(), Failure> {
    use gbar::study::systematics::{Analysis, PARAMETERS, derivative, parameter, shifted};
    let config = super::analysable(load_config(&a.config)?)?;
    a.common.validate()?;
    writable_out(a.out.as_deref())?;
    let params: Vec<_> = match &a.parameters {
        Some(keys) => keys
            .iter()
            .map(|k| {
                parameter(k).ok_or_else(|| {
                    bad_input(anyhow::anyhow!(
                        "--parameters: unknown parameter `{k}` (parameters: {})",
                        PARAMETERS.iter().map(|p| p.key).collect::<Vec<_>>().join(", ")
                    ))
                })
            })
            .collect::<Result<_, _>>()?,
        None => PARAMETERS
            .iter()
            .copied()
            .filter(|p| p.value(config.raw()).is_some())
            .collect(),
    };
    // Every shifted configuration is checked before any is run.
    for p in &params {
        if p.value(config.raw()).is_none() {
            return Err(bad_input(anyhow::anyhow!(
                "--parameters: this configuration has no {} to vary",
                p.key
            )));
        }
        for delta in [p.step, -p.step] {
            // A simulated-only parameter moves the truth away from what the likelihood models:
            // that is the point, and the events are only simulated.
            shifted(&config, p, delta)
                .and_then(|c| {
                    if p.simulated_only {
                        Ok(c)
                    } else {
                        c.check_analysable().map(|()| c)
                    }
                })
                .map_err(|e| bad_input(anyhow::anyhow!("{} moved by {delta:+e}: {e}", p.key)))?;
        }
    }
    let mode = a.common.mode.unwrap_or(config.estimator().mode());
    let analysis = Analysis::new(&config, mode);
    let stop = super::interrupt_flag();
    let mut rows = Vec::new();
    'all: for p in &params {
        for &n in &a.common.atoms {
            if stop.load(std::sync::atomic::Ordering::SeqCst) {
                break 'all;
            }
            eprintln!("gbar study systematics: {} ± {} at N = {n}", p.key, p.step);
            let d = derivative(&analysis, p, n, a.common.draws, a.common.seed).map_err(|e| bad_input(e.into()))?;
            if d.failed_draws > 0 {
                eprintln!(
                    "gbar study systematics: {} at N = {n}: {} of {} draws without an estimate on both sides (the likelihood vanished on every g: the events moved by δθ = {} are ones the analysed model cannot produce; the derivative uses the others)",
                    p.key, d.failed_draws, a.common.draws, p.step
                );
            }
            rows.push(serde_json::to_value(d)?);
        }
    }
    let out = json!({
        "study": "systematics",
        "seed": a.common.seed,
        "draws": a.common.draws,
        "atoms": a.common.atoms,
        "mode": mode.to_string(),
        "config_toml": config.to_toml_string(),
        "rows": rows,
    });
    print_and_save(&out, a.out.as_deref(), "systematics.json", a.json, |v| {
        let mut s = String::from(
            "  parameter                    value        δθ          N   dǧ/dθ (m/s² per unit)    tol. 0.1 %   tol. 0.1 σ\n",
        );
        for r in v["rows"].as_array().into_iter().flatten() {
            let f = |k: &str| r[k].as_f64().unwrap_or(f64::NAN);
            s += &format!(
                "  {:<26} {:>11.4e} {:>10.2e} {:>6}   {:>+11.4e} ± {:<9.2e} {:>11.3e}  {:>11.3e}  {}{}{}\n",
                r["key"].as_str().unwrap_or("?"),
                f("value"),
                f("step"),
                r["atoms"],
                f("dg_dtheta"),
                f("dg_dtheta_se"),
                f("tolerance_0p1_percent"),
                f("tolerance_0p1_sigma"),
                r["unit"].as_str().unwrap_or(""),
                match (r["draws"].as_u64(), r["resolved"].as_bool()) {
                    (Some(d), _) if d < 2 => "  (fewer than 2 draws with an estimate: no derivative)",
                    _ if f("dg_dtheta") == 0.0 && f("dg_dtheta_se") == 0.0 => {
                        "  (the same events on both sides: ǧ does not depend on it here)"
                    }
                    (_, Some(false)) => "  (not resolved: tolerances from its upper limit |dǧ/dθ| + 2 SE)",
                    _ => "",
                },
                if r["even"] == true {
                    "  (even in δθ, a symmetry point: the column is the curvature (ǧ(θ+δθ) − ǧ(θ))/δθ², per unit²)"
                } else {
                    ""
                }
            );
        }
        s
    })
}

fn qr(a: QrArgs) -> Result<(), Failure> {
    let config = super::analysable(load_config(&a.config)?)?;
    a.common.validate()?;
    count(
        a.fraction_atoms,
        "--fraction-atoms",
        1,
        MAX_HELD_ATOMS,
        "atoms whose events are held in memory",
    )?;
    let mut variants = Vec::new();
    for on in [false, true] {
        let cfg = config
            .variant(|raw| {
                raw.physics.quantum_reflection = on;
                raw.estimator.disk_count_term = false;
            })
            .map_err(|e| bad_input(e.into()))?;
        // The same seeds: the same atoms (initial velocities and t0), reflected or not.
        let (_, s) = Simulator::from_config(&cfg).simulate(a.common.seed, a.fraction_atoms);
        let (p, _) = run_dispersion(&cfg, &a.common, Shard::WHOLE)?;
        let rows = summarise(
            &p.results,
            &p.failed,
            p.g_m_s2,
            p.crb_rel_sigma_sqrt_n,
            p.minmax_rel_sigma_times_n,
        );
        variants.push(json!({
            "quantum_reflection": on,
            "chamber_fraction": s.chamber_fraction(),
            "chamber_reflected_fraction": s.chamber_reflected_fraction(),
            "fraction_atoms": a.fraction_atoms,
            "rows": rows,
        }));
    }
    let out = json!({ "study": "qr", "seed": a.common.seed, "draws": a.common.draws, "atoms": a.common.atoms,
        "without_qr": variants[0], "with_qr": variants[1] });
    print_and_save(&out, a.out.as_deref(), "qr.json", a.json, |v| {
        let mut s = String::new();
        for key in ["without_qr", "with_qr"] {
            let x = &v[key];
            s += &format!(
                "{key}: chamber {:.4}, reflected first {:.4}\n",
                x["chamber_fraction"].as_f64().unwrap_or(f64::NAN),
                x["chamber_reflected_fraction"].as_f64().unwrap_or(f64::NAN)
            );
            for r in x["rows"].as_array().into_iter().flatten() {
                s += &format!(
                    "  N {:>6}: bias/g {:+.2e}, σ/g {:.4} %, 95 % range [{:.4}, {:.4}]\n",
                    r["atoms"],
                    r["rel_bias"].as_f64().unwrap_or(f64::NAN),
                    100.0 * r["g_std_m_s2"].as_f64().unwrap_or(f64::NAN)
                        / v["with_qr"]["rows"][0]["g_mean_m_s2"].as_f64().unwrap_or(f64::NAN),
                    r["range95_m_s2"][0].as_f64().unwrap_or(f64::NAN),
                    r["range95_m_s2"][1].as_f64().unwrap_or(f64::NAN)
                );
            }
        }
        s
    })
}

/// Refuse an output directory that cannot be created, before a study runs (rather than after).
fn writable_out(out: Option<&Path>) -> Result<(), Failure> {
    if let Some(dir) = out {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("--out: cannot create {}", dir.display()))
            .map_err(bad_input)?;
    }
    Ok(())
}

fn print_and_save(
    v: &serde_json::Value,
    out: Option<&Path>,
    name: &str,
    as_json: bool,
    text: impl Fn(&serde_json::Value) -> String,
) -> Result<(), Failure> {
    if let Some(dir) = out {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        std::fs::write(dir.join(name), serde_json::to_string_pretty(v)?)?;
    }
    if as_json {
        println!("{v}");
    } else {
        print!("{}", text(v));
    }
    Ok(())
}

fn merge_parts(a: MergeArgs) -> Result<(), Failure> {
    let mut parts = Vec::new();
    for p in &a.parts {
        let text = std::fs::read_to_string(p).with_context(|| format!("cannot read {}", p.display()))?;
        let part: Partial = serde_json::from_str(&text)
            .map_err(|e| bad_input(anyhow::anyhow!("{}: not a partial study result: {e}", p.display())))?;
        parts.push(part);
    }
    let whole = merge(&parts).map_err(|e| bad_input(e.into()))?;
    finish(&whole, a.out.as_deref(), a.json)
}

/// Write the partial result, and for a whole study the summary; print the summary.
fn finish(p: &Partial, out: Option<&Path>, print_json: bool) -> Result<(), Failure> {
    let rows = summarise(
        &p.results,
        &p.failed,
        p.g_m_s2,
        p.crb_rel_sigma_sqrt_n,
        p.minmax_rel_sigma_times_n,
    );
    let summary = json!({
        "study": "dispersion",
        "seed": p.seed,
        "mode": p.mode,
        "draws": p.draws,
        "atoms": p.atoms,
        "shard": format!("{}/{}", p.shard.index, p.shard.count),
        "interrupted": p.interrupted,
        "g_m_s2": p.g_m_s2,
        "crb_rel_sigma_sqrt_n": p.crb_rel_sigma_sqrt_n,
        "minmax_rel_sigma_times_n": p.minmax_rel_sigma_times_n,
        "rows": rows,
    });
    if let Some(dir) = out {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let name = dir.join(format!("partial-{}-of-{}.json", p.shard.index, p.shard.count));
        std::fs::write(&name, serde_json::to_string(p)?).with_context(|| format!("cannot write {}", name.display()))?;
        if p.shard == Shard::WHOLE {
            std::fs::write(dir.join("dispersion.json"), serde_json::to_string_pretty(&summary)?)?;
            let mut csv = String::from(
                "atoms,draws,failed_draws,truncated_draws,mean_chamber_events,g_mean_m_s2,g_std_m_s2,g_std_se_m_s2,rel_std_sqrt_n,bias_m_s2,rel_bias,bias_se_m_s2,kurtosis,kurtosis_se,range95_low_m_s2,range95_high_m_s2,ci68_coverage,ci68_coverage_se,ci95_coverage,ci95_coverage_se,crb_rel_sigma_sqrt_n,minmax_rel_sigma_sqrt_n\n",
            );
            for r in &rows {
                let fields = [
                    r.atoms.to_string(),
                    r.draws.to_string(),
                    r.failed_draws.to_string(),
                    r.truncated_draws.to_string(),
                    r.mean_chamber_events.to_string(),
                    r.g_mean_m_s2.to_string(),
                    r.g_std_m_s2.to_string(),
                    r.g_std_se_m_s2.to_string(),
                    r.rel_std_sqrt_n.to_string(),
                    r.bias_m_s2.to_string(),
                    r.rel_bias.to_string(),
                    r.bias_se_m_s2.to_string(),
                    r.kurtosis.to_string(),
                    r.kurtosis_se.to_string(),
                    r.range95_m_s2[0].to_string(),
                    r.range95_m_s2[1].to_string(),
                    r.ci68_coverage.to_string(),
                    r.ci68_coverage_se.to_string(),
                    r.ci95_coverage.to_string(),
                    r.ci95_coverage_se.to_string(),
                    r.crb_rel_sigma_sqrt_n.to_string(),
                    r.minmax_rel_sigma_sqrt_n.to_string(),
                ];
                csv += &fields.join(",");
                csv.push('\n');
            }
            std::fs::write(dir.join("dispersion.csv"), csv)?;
        }
    }
    if print_json {
        println!("{summary}");
    } else {
        println!(
            "    N  draws  σ/g·√N   (±)     CRB     min-max  bias/g      kurtosis  95 % range of ǧ       68 % cover     95 % cover     cut by grid"
        );
        for r in &rows {
            println!(
                "{:>6} {:>5}  {:.4}  {:.4}  {:.4}  {:.4}  {:+.2e}  {:>7.2}  [{:.4}, {:.4}]  {:.3} ± {:.3}  {:.3} ± {:.3}  {}",
                r.atoms,
                r.draws,
                r.rel_std_sqrt_n,
                r.g_std_se_m_s2 / p.g_m_s2.abs() * (r.atoms as f64).sqrt(),
                r.crb_rel_sigma_sqrt_n,
                r.minmax_rel_sigma_sqrt_n,
                r.rel_bias,
                r.kurtosis,
                r.range95_m_s2[0],
                r.range95_m_s2[1],
                r.ci68_coverage,
                r.ci68_coverage_se,
                r.ci95_coverage,
                r.ci95_coverage_se,
                r.truncated_draws
            );
        }
    }
    Ok(())
}
