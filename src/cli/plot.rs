//! `gbar plot`: the likelihood and the estimate history of a recorded run (`gbar record`), as
//! SVG and PNG with the CSV of their numbers.

use std::path::PathBuf;

use super::figures::{Figure, Series, Style, save};
use super::{Failure, bad_input, load_config};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// A recording made by `gbar record` (MCAP).
    recording: PathBuf,
    /// Directory of the figures.
    #[arg(long)]
    out: PathBuf,
    /// The run's configuration: adds the Cramér–Rao expectation ǧ ± g/(√(N I)) to the history
    /// (Fisher information by Monte Carlo, about 10 s).
    #[arg(long)]
    config: Option<PathBuf>,
}

pub fn run(a: Args) -> Result<(), Failure> {
    let names = super::ros_args::topics("gbar_plot").map_err(|e| bad_input(anyhow::anyhow!(e)))?;
    let rec = gbar::io::mcap::read(&a.recording, &names).map_err(|e| bad_input(e.into()))?;
    let Some(last) = rec.likelihoods.last() else {
        return Err(bad_input(anyhow::anyhow!(
            "{}: no {} message (record while an estimator runs)",
            a.recording.display(),
            names.likelihood
        )));
    };
    std::fs::create_dir_all(&a.out)?;
    let run = last.run_id;
    let points = last.points();
    save(
        &Figure {
            caption: format!(
                "normalised likelihood ℓ(g) of run {run} after {} events used ({})",
                last.n_used,
                a.recording.display()
            ),
            x_label: "g (m/s²)".into(),
            y_label: "ℓ(g) (s²/m)".into(),
            x_log: false,
            y_log: false,
            series: vec![Series::new("ℓ(g)", points, Style::Line)],
        },
        &a.out,
        "likelihood",
    )?;

    // ǧ ± σ against the events used (one point per published estimate with events).
    let est: Vec<_> = rec
        .estimates
        .iter()
        .filter(|e| e.n_used > 0 && e.g_mean_m_s2.is_finite())
        .collect();
    if est.is_empty() {
        return Err(bad_input(anyhow::anyhow!(
            "{}: no estimate with events",
            a.recording.display()
        )));
    }
    let n = |e: &gbar::msg::GravityEstimate| e.n_used as f64;
    let mut series = vec![
        Series::new("ǧ", est.iter().map(|e| (n(e), e.g_mean_m_s2)).collect(), Style::Line),
        Series::new(
            "ǧ ± σ",
            est.iter()
                .map(|e| (n(e), e.g_mean_m_s2 + e.g_std_m_s2))
                .chain(est.iter().rev().map(|e| (n(e), e.g_mean_m_s2 - e.g_std_m_s2)))
                .collect(),
            Style::Dashed,
        ),
    ];
    if let Some(path) = &a.config {
        let config = super::analysable(load_config(path)?)?;
        let model = gbar::simulate::Model::from_config(&config);
        let report = gbar::fisher::fisher(&model, config.estimator().mode(), 300_000, 1);
        let g0 = model.g_m_s2;
        let c = report.crb_sigma_sqrt_events_m_s2();
        series.push(Series::new(
            format!("g0 ± g0·{:.4}/√N (Cramér–Rao bound, N chamber events)", c / g0),
            est.iter()
                .map(|e| (n(e), g0 + c / n(e).sqrt()))
                .chain(est.iter().rev().map(|e| (n(e), g0 - c / n(e).sqrt())))
                .collect(),
            Style::Points,
        ));
    }
    let final_e = est.last().expect("not empty");
    save(
        &Figure {
            caption: format!(
                "estimate of run {run} against the events used: final ǧ = {:.5} ± {:.5} m/s² after {}",
                final_e.g_mean_m_s2, final_e.g_std_m_s2, final_e.n_used
            ),
            x_label: "events used N".into(),
            y_label: "g (m/s²)".into(),
            x_log: true,
            y_log: false,
            series,
        },
        &a.out,
        "estimate_history",
    )?;
    eprintln!(
        "gbar plot: wrote likelihood and estimate_history (.svg, .png, .csv) in {}",
        a.out.display()
    );
    Ok(())
}
