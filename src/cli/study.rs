//! `gbar study`: Monte Carlo studies of the estimator (dispersion against N), sharding, merging.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use serde_json::json;

use gbar::config::CurrentMode;
use gbar::estimate::Grid;
use gbar::fisher::fisher;
use gbar::likelihood::CurrentModel;
use gbar::simulate::Simulator;
use gbar::study::{DrawResult, Partial, Shard, Study, merge, summarise};

use super::{Failure, bad_input, load_config};

#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// The spread of ǧ against the number of atoms N (seed, Section IV).
    Dispersion(DispersionArgs),
    /// Combine the partial results of shards into the result of the whole study.
    Merge(MergeArgs),
}

#[derive(Debug, clap::Args)]
pub struct DispersionArgs {
    /// Experiment configuration (TOML).
    #[arg(long)]
    config: PathBuf,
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
    match c {
        Command::Dispersion(a) => dispersion(a),
        Command::Merge(a) => merge_parts(a),
    }
}

fn dispersion(a: DispersionArgs) -> Result<(), Failure> {
    let config = load_config(&a.config)?;
    if a.atoms.contains(&0) || a.draws < 2 {
        return Err(bad_input(anyhow::anyhow!(
            "--atoms must all be > 0 and --draws at least 2"
        )));
    }
    let mode = a.mode.unwrap_or(config.estimator().mode());
    let shard = a.shard.unwrap_or(Shard::WHOLE);
    let study = Study {
        simulator: Simulator::from_config(&config),
        current: CurrentModel::from_config_with_mode(&config, mode),
        grid: Grid::from_config(&config),
        adaptive: config.estimator().adaptive(),
        seed: a.seed,
    };
    let report = fisher(&study.simulator.model, mode, a.fisher_atoms, a.seed);
    eprintln!(
        "gbar study dispersion: seed {}, N = {:?}, {} draws each, mode {mode}, shard {}/{}; Cramér–Rao σ/g √N = {:.5}",
        a.seed, a.atoms, a.draws, shard.index, shard.count, report.crb_rel_sigma_sqrt_n
    );

    let jobs: Vec<(u64, u64)> = a
        .atoms
        .iter()
        .flat_map(|&n| (0..a.draws).filter(|&d| shard.takes(d)).map(move |d| (n, d)))
        .collect();
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        // Ctrl-C keeps what is complete: no new draw starts, the finished ones are written.
        let _ = ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst));
    }
    let progress = std::io::stderr().is_terminal().then(|| {
        let pb = ProgressBar::new(jobs.len() as u64);
        pb.set_style(
            ProgressStyle::with_template("{elapsed_precise} [{bar:40}] {pos}/{len} draws {per_sec} eta {eta}")
                .expect("valid template")
                .progress_chars("=> "),
        );
        pb
    });
    let outcomes: Vec<Option<(u64, u64, Option<DrawResult>)>> = jobs
        .par_iter()
        .map(|&(n, d)| {
            if stop.load(Ordering::SeqCst) {
                return None;
            }
            let r = study.draw(n, d);
            if let Some(pb) = &progress {
                pb.inc(1);
            }
            Some((n, d, r))
        })
        .collect();
    if let Some(pb) = &progress {
        pb.finish_and_clear();
    }
    let interrupted = outcomes.iter().any(Option::is_none);
    let mut results = Vec::new();
    let mut failed = Vec::new();
    for (n, d, r) in outcomes.into_iter().flatten() {
        match r {
            Some(r) => results.push(r),
            None => failed.push((n, d)),
        }
    }
    if interrupted {
        eprintln!(
            "gbar study: interrupted: {} of {} draws complete, kept",
            results.len() + failed.len(),
            jobs.len()
        );
    }
    let partial = Partial {
        seed: a.seed,
        atoms: a.atoms.clone(),
        draws: a.draws,
        shard,
        mode: mode.to_string(),
        g_m_s2: study.simulator.model.g_m_s2,
        crb_rel_sigma_sqrt_n: report.crb_rel_sigma_sqrt_n,
        minmax_rel_sigma_times_n: report.minmax_rel_sigma_times_n,
        config_toml: config.to_toml_string(),
        results,
        failed,
        interrupted,
    };
    finish(&partial, a.out.as_deref(), a.json)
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
                "atoms,draws,failed_draws,truncated_draws,mean_chamber_events,g_mean_m_s2,g_std_m_s2,g_std_se_m_s2,rel_std_sqrt_n,bias_m_s2,rel_bias,bias_se_m_s2,kurtosis,range95_low_m_s2,range95_high_m_s2,ci68_coverage,crb_rel_sigma_sqrt_n,minmax_rel_sigma_sqrt_n\n",
            );
            for r in &rows {
                csv += &format!(
                    "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
                    r.atoms,
                    r.draws,
                    r.failed_draws,
                    r.truncated_draws,
                    r.mean_chamber_events,
                    r.g_mean_m_s2,
                    r.g_std_m_s2,
                    r.g_std_se_m_s2,
                    r.rel_std_sqrt_n,
                    r.bias_m_s2,
                    r.rel_bias,
                    r.bias_se_m_s2,
                    r.kurtosis,
                    r.range95_m_s2[0],
                    r.range95_m_s2[1],
                    r.ci68_coverage,
                    r.crb_rel_sigma_sqrt_n,
                    r.minmax_rel_sigma_sqrt_n
                );
            }
            std::fs::write(dir.join("dispersion.csv"), csv)?;
        }
    }
    if print_json {
        println!("{summary}");
    } else {
        println!(
            "    N  draws  σ/g·√N   (±)     CRB     min-max  bias/g      kurtosis  95 % range of ǧ       68 % cover  cut by grid"
        );
        for r in &rows {
            println!(
                "{:>6} {:>5}  {:.4}  {:.4}  {:.4}  {:.4}  {:+.2e}  {:>7.2}  [{:.4}, {:.4}]  {:.3}       {}",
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
                r.truncated_draws
            );
        }
    }
    Ok(())
}
