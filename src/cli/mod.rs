//! Subcommands of the `gbar` binary. Each parses its flags, loads and validates the
//! configuration (exit code 2 and nothing written when it is refused), then calls the library.

mod estimate;
mod figures;
mod fisher;
mod launch;
mod monitor;
mod nodes;
mod paper;
mod plot;
mod simulate;
mod study;

use std::path::Path;

use clap::{Parser, Subcommand};

use gbar::config::Config;

/// Simulation and statistical analysis of the GBAR antihydrogen free-fall experiment.
#[derive(Debug, Parser)]
#[command(name = "gbar", version, about)]
struct Cli {
    /// Worker threads for parallel work (default: all cores; results do not depend on it).
    #[arg(long, global = true)]
    threads: Option<usize>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Simulate annihilation events and write them as CSV.
    Simulate(simulate::Args),
    /// Estimate g from an event CSV: the likelihood on the configured grid.
    Estimate(estimate::Args),
    /// Fisher information, Cramér–Rao bound, edge term and min-max model of a configuration.
    Fisher(fisher::Args),
    /// Monte Carlo studies of the estimator.
    #[command(subcommand)]
    Study(study::Command),
    /// Live source node: publish a simulated or replayed run on iceoryx2 and ROS 2.
    Source(nodes::SourceArgs),
    /// Live estimator node: fold each event into the running likelihood, publish the estimate.
    Estimator(nodes::EstimatorArgs),
    /// Print a live stream (estimate, likelihood or events) as JSON lines.
    Echo(nodes::EchoArgs),
    /// Record a live run (events, estimates, likelihoods, run info) as an MCAP file (ROS 2 profile).
    Record(nodes::RecordArgs),
    /// The shift crew's live dashboard: estimate, intervals, counts, rate, ℓ(g), history.
    Monitor(monitor::Args),
    /// Draw the likelihood and the estimate history of a recorded run (SVG, PNG, CSV).
    Plot(plot::Args),
    /// Run a ROS 2 YAML launch file (executable actions) without a ROS 2 installation.
    Launch(launch::Args),
}

/// A failure with the exit code it maps to.
pub struct Failure {
    pub code: i32,
    pub error: anyhow::Error,
}

impl<E: Into<anyhow::Error>> From<E> for Failure {
    fn from(e: E) -> Self {
        Failure {
            code: 1,
            error: e.into(),
        }
    }
}

/// Exit code of a refused configuration or input (as for a usage error).
pub const EXIT_BAD_INPUT: i32 = 2;

/// Exit code of `gbar estimate` when the events give no estimate: none was used (an empty file,
/// or every row refused), or their likelihood vanishes on the whole grid. The counts are still
/// printed (in JSON with the estimate fields null).
pub const EXIT_NO_ESTIMATE: i32 = 3;

/// Load and validate a configuration; a refusal is a [`Failure`] with exit code 2.
pub fn load_config(path: &Path) -> Result<Config, Failure> {
    Config::load(path).map_err(|e| Failure {
        code: EXIT_BAD_INPUT,
        error: e.into(),
    })
}

/// A refused input (exit code 2).
pub fn bad_input(error: anyhow::Error) -> Failure {
    Failure {
        code: EXIT_BAD_INPUT,
        error,
    }
}

pub fn main() -> i32 {
    let cli = Cli::parse();
    // Diagnostics of the libraries (RustDDS, ros2-client, iceoryx2's log crate users) on stderr,
    // only when asked for with RUST_LOG (e.g. `RUST_LOG=rustdds=debug`): the default prints
    // nothing, so a dashboard or a JSON stdout stays clean.
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("off")).init();
    if let Some(n) = cli.threads
        && let Err(e) = rayon::ThreadPoolBuilder::new().num_threads(n).build_global()
    {
        eprintln!("gbar: cannot set up {n} threads: {e}");
        return 1;
    }
    let result = match cli.command {
        Command::Simulate(a) => simulate::run(a),
        Command::Estimate(a) => estimate::run(a),
        Command::Fisher(a) => fisher::run(a),
        Command::Study(c) => study::run(c),
        Command::Source(a) => nodes::source(a),
        Command::Estimator(a) => nodes::estimator(a),
        Command::Echo(a) => nodes::echo(a),
        Command::Record(a) => nodes::record(a),
        Command::Monitor(a) => monitor::run(a),
        Command::Plot(a) => plot::run(a),
        Command::Launch(a) => launch::run(a),
    };
    match result {
        Ok(()) => 0,
        Err(f) => {
            eprintln!("gbar: error: {:#}", f.error);
            f.code
        }
    }
}

/// `-` means standard output.
pub fn is_stdout(path: &Path) -> bool {
    path == Path::new("-")
}

/// The flag set by SIGINT / SIGTERM (Ctrl-C, `kill`): long commands poll it and stop cleanly,
/// keeping what is complete. The handler is installed on first use.
pub fn interrupt_flag() -> std::sync::Arc<std::sync::atomic::AtomicBool> {
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};
    static FLAG: std::sync::OnceLock<Arc<AtomicBool>> = std::sync::OnceLock::new();
    FLAG.get_or_init(|| {
        let flag = Arc::new(AtomicBool::new(false));
        let f = flag.clone();
        let _ = ctrlc::set_handler(move || f.store(true, Ordering::SeqCst));
        flag
    })
    .clone()
}
