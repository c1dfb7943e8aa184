//! `gbar fisher`: Fisher information, Cramér–Rao bound, edge term and min-max model.

use std::path::PathBuf;

use serde_json::json;

use gbar::config::CurrentMode;
use gbar::fisher::{FisherReport, fisher, information_is_finite};
use gbar::simulate::Model;

use super::{Failure, MAX_FISHER_ATOMS, count, load_config};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Experiment configuration (TOML); the information is computed at its physics.g_m_s2.
    #[arg(long)]
    config: PathBuf,
    /// Simulated atoms for the Monte Carlo integrals (the standard errors scale as 1/√N).
    #[arg(long, default_value_t = 3_000_000)]
    atoms: u64,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Evaluation of the current (default: the configuration's estimator.mode).
    #[arg(long)]
    mode: Option<CurrentMode>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

pub fn run(a: Args) -> Result<(), Failure> {
    let config = super::analysable(load_config(&a.config)?)?;
    count(a.atoms, "--atoms", 1, MAX_FISHER_ATOMS, "atoms of the Monte Carlo")?;
    let mode = a.mode.unwrap_or(config.estimator().mode());
    let model = Model::from_config(&config);
    let with = fisher(&model, mode, a.atoms, a.seed);
    let mut bare = model;
    bare.geometry.disk_radius_m = 0.0;
    let without = fisher(&bare, mode, a.atoms, a.seed);
    if a.json {
        println!(
            "{}",
            json!({ "with_disks": to_json(&with, &model), "no_disks": to_json(&without, &bare), "mode": mode.to_string(),
            "crb_rel_sigma_sqrt_n": with.crb_rel_sigma_sqrt_n })
        );
    } else {
        print!("{}", to_text("with the disks", &with, &model));
        print!("{}", to_text("without the disks", &without, &bare));
    }
    Ok(())
}

fn to_json(r: &FisherReport, model: &Model) -> serde_json::Value {
    json!({
        "information_finite": information_is_finite(model),
        "atoms": r.atoms,
        "seed": r.seed,
        "g_m_s2": r.g_m_s2,
        "tau_s": r.tau_s,
        "chamber_fraction": r.chamber_fraction,
        "mean_tof_s": r.mean_tof_s,
        "fisher_per_atom": r.information,
        "fisher_per_atom_se": r.information_se,
        "crb_rel_sigma_sqrt_n": r.crb_rel_sigma_sqrt_n,
        "crb_rel_sigma_sqrt_n_se": r.crb_rel_sigma_sqrt_n_se,
        "unexplained_events": r.unexplained_events,
        "edge_term_i2": finite(r.edge_term),
        "edge_term_i2_se": finite(r.edge_term_se),
        "edge_delta_g_m_s2": r.edge_delta_g_m_s2,
        "f_max": r.f_max,
        "f_min": r.f_min,
        "f_mm": r.f_mm,
        "minmax_rel_sigma_times_n": finite(r.minmax_rel_sigma_times_n),
        "n_star": finite(r.n_star),
    })
}

fn finite(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

fn to_text(title: &str, r: &FisherReport, model: &Model) -> String {
    let warning = if information_is_finite(model) {
        ""
    } else {
        "  warning: in an open cylinder without disks the information per atom diverges (slowly: atoms launched nearly vertically fall for ever); the values above depend on the atoms and the seed, their errors mean nothing\n"
    };
    format!(
        "{title} (g = {} m/s², τ = {} s, {} atoms, seed {}):\n  chamber fraction {:.4}, mean time of flight {:.4} s\n  \
         Fisher information per atom {:.4e} ± {:.1e} (m/s²)⁻²\n  Cramér–Rao: σ/g × √N ≥ {:.5} ± {:.5}\n  \
         edge term I2 {:.4e} ± {:.1e} (δg = {} m/s²)\n  min-max: f_max {:.5}, f_min {:.5}, f_mm {:.5} per m/s²; σ_mm/g × N = {:.4}; N* ≈ {:.0}\n{warning}",
        r.g_m_s2,
        r.tau_s,
        r.atoms,
        r.seed,
        r.chamber_fraction,
        r.mean_tof_s,
        r.information,
        r.information_se,
        r.crb_rel_sigma_sqrt_n,
        r.crb_rel_sigma_sqrt_n_se,
        r.edge_term,
        r.edge_term_se,
        r.edge_delta_g_m_s2,
        r.f_max,
        r.f_min,
        r.f_mm,
        r.minmax_rel_sigma_times_n,
        r.n_star
    )
}
