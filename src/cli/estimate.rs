//! `gbar estimate`: the likelihood of g from an event CSV.

use std::io::BufReader;
use std::path::PathBuf;

use anyhow::Context;

use gbar::config::CurrentMode;
use gbar::estimate::{Accumulator, Estimate, EstimateReport, IdCounts};
use gbar::io::csv::EventReader;

use super::{EXIT_NO_ESTIMATE, Failure, bad_input, load_config};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Experiment configuration (TOML); its [estimator] section sets the grid and the mode.
    #[arg(long)]
    config: PathBuf,
    /// Event CSV (at least the columns event_id,x_m,y_m,z_m,t_s,surface).
    #[arg(long)]
    events: PathBuf,
    /// Override the configuration's evaluation mode.
    #[arg(long)]
    mode: Option<CurrentMode>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

pub fn run(a: Args) -> Result<(), Failure> {
    let config = super::analysable(load_config(&a.config)?)?;
    let mode = a.mode.unwrap_or(config.estimator().mode());
    let mut acc = Accumulator::from_config_with_mode(&config, mode);

    let file = std::fs::File::open(&a.events).with_context(|| format!("cannot open {}", a.events.display()))?;
    let reader = EventReader::new(BufReader::new(file))
        .map_err(|e| bad_input(anyhow::anyhow!("{}: {e}", a.events.display())))?;
    let name = a.events.display().to_string();
    // Events are folded in batches (parallel evaluation, same result as one by one).
    let mut batch: Vec<(u64, gbar::event::Event)> = Vec::new();
    let flush = |acc: &mut Accumulator, batch: &mut Vec<(u64, gbar::event::Event)>| {
        let events: Vec<_> = batch.iter().map(|(_, e)| *e).collect();
        for ((line, e), outcome) in batch.iter().zip(acc.add_batch(&events)) {
            if let gbar::estimate::Outcome::Rejected(r) = outcome {
                eprintln!("{name}: line {line}: event {} rejected: {r}", e.event_id);
            }
        }
        batch.clear();
    };
    // Exactly once per event id, as the live estimator does; gaps are reported.
    let mut ids = gbar::live::estimator::IdTracker::default();
    let mut n_duplicate = 0u64;
    let mut n_conflicting = 0u64;
    for row in reader {
        match row {
            Ok((line, event)) => {
                use gbar::live::estimator::Seen;
                match ids.insert(event.event_id, gbar::live::estimator::event_fingerprint(&event)) {
                    Seen::New => {}
                    Seen::Duplicate => {
                        eprintln!("{name}: line {line}: event {} appears again: ignored", event.event_id);
                        n_duplicate += 1;
                        continue;
                    }
                    Seen::Conflict => {
                        eprintln!(
                            "{name}: line {line}: CONFLICT: event {} appears again with another content: \
                             ignored (the first is kept)",
                            event.event_id
                        );
                        n_conflicting += 1;
                        continue;
                    }
                }
                batch.push((line, event));
                if batch.len() == 4096 {
                    flush(&mut acc, &mut batch);
                }
            }
            Err(e) if e.is_row_error() => {
                flush(&mut acc, &mut batch);
                eprintln!("{name}: {e}: rejected");
                acc.reject_malformed();
            }
            Err(e) => return Err(anyhow::anyhow!("{name}: {e}").into()),
        }
    }
    flush(&mut acc, &mut batch);

    let estimate = acc.estimate();
    if a.json {
        let ids = IdCounts {
            n_duplicate,
            n_conflicting,
            n_missing: ids.missing(),
        };
        let report = EstimateReport::new(&acc, estimate.as_ref(), mode, ids);
        // Through a Value: its keys in order, as every JSON gbar prints.
        println!("{}", serde_json::to_value(&report).expect("a report serialises"));
    } else {
        print!("{}", to_text(&acc, estimate.as_ref(), mode));
        println!(
            "duplicates {n_duplicate}, conflicting {n_conflicting}, missing {}",
            ids.missing()
        );
    }
    if estimate.is_none() {
        // The counts are printed above; the exit code tells a script there is no estimate.
        let error = if acc.has_information() {
            anyhow::anyhow!("the likelihood of the events of {name} vanishes on the whole grid: no estimate")
        } else {
            anyhow::anyhow!("no event of {name} was used: no estimate")
        };
        return Err(Failure {
            code: EXIT_NO_ESTIMATE,
            error,
        });
    }
    Ok(())
}

/// The estimate as the text of `gbar estimate`; without an estimate, the counts and why.
pub(super) fn to_text(acc: &Accumulator, e: Option<&Estimate>, mode: CurrentMode) -> String {
    let c = acc.counts();
    let g = &acc.grid().g_m_s2;
    let mut s = format!(
        "events {} (used {}, disk {}, rejected {}); grid {} .. {} m/s² in {} points, mode {mode}\n",
        c.received,
        c.used,
        c.disk,
        c.rejected(),
        g[0],
        g[g.len() - 1],
        g.len()
    );
    match e {
        None if !acc.has_information() => s += "no estimate: no event was used\n",
        None => s += "no estimate: the likelihood vanishes on the whole grid\n",
        Some(e) => {
            s += &format!(
                "g_mean = {:.6} m/s² ± {:.6} (std of the likelihood)\n",
                e.g_mean_m_s2, e.g_std_m_s2
            );
            s += &format!("g_mle  = {:.6} m/s²\n", e.g_mle_m_s2);
            s += &format!("68 % interval [{:.6}, {:.6}] m/s²\n", e.ci68_m_s2.0, e.ci68_m_s2.1);
            s += &format!("95 % interval [{:.6}, {:.6}] m/s²\n", e.ci95_m_s2.0, e.ci95_m_s2.1);
            s += &format!("support [{:.6}, {:.6}] m/s²\n", e.support_m_s2.0, e.support_m_s2.1);
            if e.truncated && acc.is_adaptive() {
                s += "warning: truncated: the likelihood does not vanish at the adaptive grid's limits (estimator.g_limits_m_s2); the intervals above are cut there\n";
            } else if e.truncated {
                s += "warning: truncated: the likelihood does not vanish at the ends of the grid; the intervals above are cut there (widen estimator.g_min_m_s2 / g_max_m_s2, or set estimator.adaptive = true)\n";
            }
        }
    }
    if let Some(n) = acc.nuisance_summary() {
        let num = super::figures::short_number;
        s += "marginalised over [estimator] nuisance:\n";
        for p in &n.parameters {
            s += &format!(
                "  {} = {} ± {} {} (prior) -> {} ± {} (posterior)\n",
                p.key,
                num(p.prior_mean),
                num(p.prior_sigma),
                p.unit,
                num(p.posterior_mean),
                num(p.posterior_sigma)
            );
            if p.at_prior_limit {
                s += &format!(
                    "  warning: the posterior of {} is cut at its prior's limit (±3 σ): the events want a value the prior excludes (a wrong value or σ in the configuration); the interval of g above is then too narrow and shifted: do not use it\n",
                    p.key
                );
            }
        }
        match n.fixed {
            Some(f) => {
                s += &format!(
                    "  with them fixed at the configured values: g_mean = {:.6} ± {:.6}, 68 % interval [{:.6}, {:.6}] m/s²\n",
                    f.g_mean_m_s2, f.g_std_m_s2, f.ci68_m_s2.0, f.ci68_m_s2.1
                );
                if let Some(r) = e.and_then(|e| n.ci68_width_ratio(e)) {
                    s += &format!("  the marginal 68 % interval is {r:.2} times as wide\n");
                }
            }
            None => s += "  with them fixed at the configured values: no estimate (the events exclude those values)\n",
        }
        if n.is_coarse() {
            s += &format!(
                "  warning: the posterior of the parameters lies on {:.1} nodes: too coarse (more points)\n",
                n.effective_nodes
            );
        }
    }
    s
}
