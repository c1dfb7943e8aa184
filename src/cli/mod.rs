//! Subcommands of the `gbar` binary. Each parses its flags, loads and validates the
//! configuration (exit code 2 and nothing written when it is refused), then calls the library.

mod estimate;
mod figures;
mod fisher;
mod launch;
mod log;
mod monitor;
mod nodes;
mod paper;
mod plot;
mod ros_args;
mod simulate;
mod study;

use std::path::Path;

use clap::{Parser, Subcommand};

use gbar::config::Config;

/// Simulation and statistical analysis of the GBAR antihydrogen free-fall experiment.
#[derive(Debug, Parser)]
#[command(name = "gbar", version, about)]
struct Cli {
    /// Worker threads for parallel work, 1 to 1024 (default: all cores; results do not depend
    /// on it).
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
    /// Internal: the guard `gbar launch` starts to stop its processes if it is killed.
    #[command(name = "launch-watchdog", hide = true)]
    LaunchWatchdog,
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
/// Exit code of an estimator that stopped on its own with a run that is not whole: events
/// missing, conflicting copies, or no end of run received.
pub const EXIT_RUN_INCOMPLETE: i32 = 4;
/// Exit code of a source that published its run, but to fewer readers of the events than
/// `--wait-for-readers` asked for (they had not connected within `--wait-timeout`).
pub const EXIT_FEWER_READERS: i32 = 5;

/// Exit code of `gbar estimate` when the events give no estimate: none was used (an empty file,
/// or every row refused), or their likelihood vanishes on the whole grid. The counts are still
/// printed (in JSON with the estimate fields null). The estimator node exits with it too when
/// it stops on its own having used no event.
pub const EXIT_NO_ESTIMATE: i32 = 3;

/// Load and validate a configuration; a refusal is a [`Failure`] with exit code 2.
pub fn load_config(path: &Path) -> Result<Config, Failure> {
    Config::load(path).map_err(|e| Failure {
        code: EXIT_BAD_INPUT,
        error: e.into(),
    })
}

/// A configuration the likelihood models (see [`Config::check_analysable`]), for the commands
/// that analyse events or compute the Fisher information; a refusal has exit code 2.
pub fn analysable(config: Config) -> Result<Config, Failure> {
    config.check_analysable().map_err(|e| bad_input(e.into()))?;
    Ok(config)
}

/// A refused input (exit code 2).
pub fn bad_input(error: anyhow::Error) -> Failure {
    Failure {
        code: EXIT_BAD_INPUT,
        error,
    }
}

// ---- The bounds of numeric flags: one validator per kind, used by every flag of that kind. ----

/// The longest time a flag may give (`--exit-when-idle`, `--timeout`, `--wait-timeout`,
/// `--status-every`), s: one year. No run lasts longer, and `Instant::now() + d` then never
/// overflows (it panics near 10^19 s, and `Duration::from_secs_f64` beyond 1.8·10^19 s).
pub const MAX_SECONDS: f64 = 365.25 * 86_400.0;

/// The lowest rate a flag may give (`--rate`, `--max-rate`), per second: one per
/// [`MAX_SECONDS`], so that the interval 1/rate is a time as bounded as any other.
pub const MIN_RATE_HZ: f64 = 1.0 / MAX_SECONDS;

/// The highest rate a flag may give, per second: one per nanosecond, the resolution of a
/// `Duration` (above it the interval 1/rate would round to zero).
pub const MAX_RATE_HZ: f64 = 1e9;

/// The range of `gbar source --speed`. At the slowest a recorded second lasts 11.6 days, and
/// even a recording spanning the 584 years of its u64 nanosecond stamps stays, divided by it, a
/// time an `Instant` can hold; at the fastest a recorded hour takes 3.6 ms (faster still is
/// `--as-fast-as-possible`).
pub const SPEED_RANGE: (f64, f64) = (1e-6, 1e6);

/// The most worker threads (`--threads`). Results do not depend on the count and the work is
/// CPU-bound, so more threads than cores only cost memory (a stack and scratch buffers each);
/// 1024 is above the core count of any machine this runs on, and far below the kernel's
/// thread limits, which a pool of 100 000 threads runs into (it never finishes starting).
pub const MAX_THREADS: usize = 1024;

/// The most atoms per draw of a study (`--atoms`), and in the fractions of `study qr`
/// (`--fraction-atoms`): their events are held in memory (64 bytes each: 640 MB at the bound,
/// for each draw in progress, one per thread). The studies of the seed go up to 10 000.
pub const MAX_HELD_ATOMS: u64 = 10_000_000;

/// The most draws per N of a study (`--draws`): the draws' results are held in memory.
pub const MAX_DRAWS: u64 = 1_000_000;

/// The most atoms of a Fisher-information Monte Carlo (`fisher --atoms`, `--fisher-atoms`): the
/// atoms are not held, but the sums of each chunk of 8192 are collected before they are added
/// (50 MB at the bound, which already takes hours; the default is 3·10^6).
pub const MAX_FISHER_ATOMS: u64 = 10_000_000_000;

/// A number for a message: plain when moderate, in exponent form otherwise (1e20, not twenty
/// digits).
fn number(x: f64) -> String {
    if x != 0.0 && x.is_finite() && !(1e-3..1e6).contains(&x.abs()) {
        format!("{x:e}")
    } else {
        format!("{x}")
    }
}

/// A time flag, s: finite, from 0 to [`MAX_SECONDS`] (one year).
pub fn seconds(x: f64, flag: &str) -> Result<std::time::Duration, Failure> {
    if (0.0..=MAX_SECONDS).contains(&x) {
        Ok(std::time::Duration::from_secs_f64(x))
    } else {
        Err(bad_input(anyhow::anyhow!(
            "{flag}: expected a number of seconds from 0 to {MAX_SECONDS} (one year), got {}",
            number(x)
        )))
    }
}

/// A rate flag, per second: from [`MIN_RATE_HZ`] (one a year) to [`MAX_RATE_HZ`] (one a
/// nanosecond), so that 1/rate is a valid, non-zero time of at most a year.
pub fn rate_hz(x: f64, flag: &str) -> Result<f64, Failure> {
    if (MIN_RATE_HZ..=MAX_RATE_HZ).contains(&x) {
        Ok(x)
    } else {
        Err(bad_input(anyhow::anyhow!(
            "{flag}: expected a rate per second from {} (one a year) to {} (one a nanosecond), got {}",
            number(MIN_RATE_HZ),
            number(MAX_RATE_HZ),
            number(x)
        )))
    }
}

/// A replay speed flag (`--speed`): within [`SPEED_RANGE`].
pub fn speed_factor(x: f64, flag: &str) -> Result<f64, Failure> {
    let (lo, hi) = SPEED_RANGE;
    if (lo..=hi).contains(&x) {
        Ok(x)
    } else {
        Err(bad_input(anyhow::anyhow!(
            "{flag}: expected a factor from {} to {} (a recording's spacing is divided by it), got {}",
            number(lo),
            number(hi),
            number(x)
        )))
    }
}

/// A count flag (atoms, draws, threads): within `lo..=hi`; `why` says what the bounds protect.
pub fn count<T: PartialOrd + std::fmt::Display + Copy>(
    n: T,
    flag: &str,
    lo: T,
    hi: T,
    why: &str,
) -> Result<T, Failure> {
    if lo <= n && n <= hi {
        Ok(n)
    } else {
        Err(bad_input(anyhow::anyhow!(
            "{flag}: expected {lo} to {hi} ({why}), got {n}"
        )))
    }
}

pub fn main() -> i32 {
    let args = match ros_args::split(std::env::args_os().collect()) {
        Ok(a) => a,
        Err(e) => {
            eprintln!("gbar: error: {e}");
            return EXIT_BAD_INPUT;
        }
    };
    let cli = Cli::parse_from(args);
    // Diagnostics of the libraries (RustDDS, ros2-client, iceoryx2's log crate users) on stderr,
    // only when asked for with RUST_LOG (e.g. `RUST_LOG=rustdds=debug`): the default prints
    // nothing, so a dashboard or a JSON stdout stays clean.
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("off")).init();
    if matches!(
        cli.command,
        Command::Simulate(_) | Command::Estimate(_) | Command::Fisher(_) | Command::Study(_) | Command::Plot(_)
    ) {
        // The offline commands are filters: `gbar estimate … | head -3` must end quietly when
        // the reader closes the pipe, as `cat` does, not panic in println! (Rust ignores
        // SIGPIPE by default). Not for the nodes: a peer that closes a socket must not kill them.
        // SAFETY: setting a signal's disposition to the default before any thread is started.
        unsafe {
            libc::signal(libc::SIGPIPE, libc::SIG_DFL);
        }
    }
    if let Some(n) = cli.threads {
        if let Err(f) = count(
            n,
            "--threads",
            1,
            MAX_THREADS,
            "more threads than cores only cost memory",
        ) {
            eprintln!("gbar: error: {:#}", f.error);
            return f.code;
        }
        if let Err(e) = rayon::ThreadPoolBuilder::new().num_threads(n).build_global() {
            eprintln!("gbar: cannot set up {n} threads: {e}");
            return 1;
        }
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
        Command::LaunchWatchdog => std::process::exit(gbar_launch::watchdog_main()),
    };
    match result {
        Ok(()) => 0,
        // A node's stdout closed by its reader (`gbar monitor --plain | head -3`): the reader
        // has what it wanted; end quietly, as a filter does.
        Err(f) if is_broken_pipe(&f.error) => 0,
        Err(f) => {
            // Not eprintln!: with stderr closed too (`2>&1 | head`) it would panic (exit 101).
            use std::io::Write as _;
            let _ = writeln!(std::io::stderr(), "gbar: error: {:#}", f.error);
            f.code
        }
    }
}

/// Whether `e` is a write to a pipe whose reader has gone.
fn is_broken_pipe(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
    })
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
