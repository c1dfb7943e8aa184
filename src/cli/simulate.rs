//! `gbar simulate`: events to CSV, a summary on stderr.

use std::fs::File;
use std::io::{BufWriter, IsTerminal, Write};
use std::path::PathBuf;

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};

use gbar::event::Surface;
use gbar::io::csv::write_simulation;
use gbar::simulate::{Simulator, Summary};

use super::{Failure, bad_input, is_stdout, load_config};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Experiment configuration (TOML), e.g. launch_configs/paper-chamber-qr.toml.
    #[arg(long)]
    config: PathBuf,
    /// Number of atoms to simulate (one event per atom).
    #[arg(long)]
    atoms: u64,
    /// Seed of the run: the same seed gives the same file, whatever the thread count.
    #[arg(long)]
    seed: u64,
    /// Override the configuration's g, m/s².
    #[arg(long, allow_hyphen_values = true)]
    g: Option<f64>,
    /// Output CSV file, `-` for standard output.
    #[arg(long)]
    out: PathBuf,
}

pub fn run(a: Args) -> Result<(), Failure> {
    let mut config = load_config(&a.config)?;
    if let Some(g) = a.g {
        config = config
            .with_g(g)
            .map_err(|e| bad_input(anyhow::Error::new(e).context("--g")))?;
    }
    let sim = Simulator::from_config(&config);

    let mut out: Box<dyn Write> = if is_stdout(&a.out) {
        Box::new(BufWriter::with_capacity(1 << 20, std::io::stdout().lock()))
    } else {
        let f = File::create(&a.out).with_context(|| format!("cannot create {}", a.out.display()))?;
        Box::new(BufWriter::with_capacity(1 << 20, f))
    };
    let progress = if std::io::stderr().is_terminal() && a.atoms >= 2_000_000 {
        let pb = ProgressBar::new(a.atoms);
        pb.set_style(
            ProgressStyle::with_template(
                "{elapsed_precise} [{bar:40}] {human_pos}/{human_len} atoms {per_sec} eta {eta}",
            )
            .expect("valid template")
            .progress_chars("=> "),
        );
        Some(pb)
    } else {
        None
    };
    let summary = write_simulation(&sim, a.seed, a.atoms, &mut out, |n| {
        if let Some(pb) = &progress {
            pb.inc(n);
        }
    });
    if let Some(pb) = &progress {
        pb.finish_and_clear();
    }
    let summary = summary.with_context(|| format!("writing {}", a.out.display()))?;
    out.flush().with_context(|| format!("writing {}", a.out.display()))?;
    eprint!("{}", render_summary(&summary, a.seed, config.physics().g_m_s2()));
    Ok(())
}

fn render_summary(s: &Summary, seed: u64, g: f64) -> String {
    let mut text = format!("gbar simulate: seed {seed}, {} atoms, g = {g} m/s²\n", s.atoms);
    for surface in Surface::ALL {
        text += &format!(
            "  {:<11} {:>12} events  {:>8.4} %\n",
            surface.as_str(),
            s.count(surface),
            100.0 * s.fraction(surface)
        );
    }
    text += &format!(
        "  chamber     {:>12} events  {:>8.4} %\n",
        s.chamber(),
        100.0 * s.chamber_fraction()
    );
    text += &format!(
        "  chamber events quantum-reflected first: {} ({:.4} %)\n",
        s.chamber_reflected,
        100.0 * s.chamber_reflected_fraction()
    );
    if s.escaped > 0 {
        text += &format!("  escaped (never met a surface, not written): {}\n", s.escaped);
    }
    let missed: u64 = s.undetected.iter().sum();
    if missed > 0 {
        let per: Vec<String> = Surface::ALL
            .iter()
            .filter(|x| s.undetected[x.code() as usize] > 0)
            .map(|x| format!("{} {}", x.as_str(), s.undetected[x.code() as usize]))
            .collect();
        text += &format!(
            "  missed by the detector (its efficiencies, not written): {missed} ({})\n",
            per.join(", ")
        );
    }
    text
}
