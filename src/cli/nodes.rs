//! `gbar source`, `gbar estimator`, `gbar echo`: the live nodes on iceoryx2 and ROS 2.

use std::io::{BufReader, Write};
use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;

use gbar::config::Config;
use gbar::live::estimator::{Hooks, LiveEstimator, LoopOptions, Received};
use gbar::live::journal::Fsync;
use gbar::live::replay::Replay;
use gbar::live::source::{EventStream, SourceOptions};
use gbar::live::{EstimateInput, EstimateSink, EventSink, Incoming};
use gbar::transport::{Transport, parse_list};

use super::log::node_log;
use super::{Failure, bad_input, load_config, rate_hz, seconds, speed_factor};

/// Where the nodes talk, overriding the configuration's `[transport]`.
#[derive(Debug, Clone, clap::Args)]
pub struct TransportArgs {
    /// iceoryx2 prefix (isolates parallel setups; default `[transport] iox2_prefix`, `gbar_`).
    #[arg(long)]
    iox2_prefix: Option<String>,
    /// ROS 2 domain id (default `[transport] ros_domain_id`, else ROS_DOMAIN_ID, else 0).
    #[arg(long)]
    domain_id: Option<u16>,
}

impl TransportArgs {
    /// For a command that needs only `[transport]`: the given configuration (or the built-in
    /// defaults) with these overrides.
    pub(super) fn transport_config(&self, path: Option<&std::path::Path>, node: &str) -> Result<Config, Failure> {
        let config = match path {
            Some(p) => load_config(p)?,
            None => Config::from_toml_str(TRANSPORT_ONLY_CONFIG, gbar::config::Origin::Inline)
                .expect("the built-in configuration is valid"),
        };
        self.apply(config, node)
    }

    /// The configuration with the ROS 2 parameters of node `node` (`--ros-args -p`,
    /// `--params-file`) and these overrides, validated again.
    pub(super) fn apply(&self, config: Config, node: &str) -> Result<Config, Failure> {
        super::ros_args::topics(node).map_err(|e| bad_input(anyhow::anyhow!(e)))?;
        let params = super::ros_args::parameters(node).map_err(|e| bad_input(anyhow::anyhow!(e)))?;
        let config = if params.is_empty() {
            config
        } else {
            config
                .with_parameters(&params, &super::ros_args::describe(&params))
                .map_err(|e| bad_input(e.into()))?
        };
        if self.iox2_prefix.is_none() && self.domain_id.is_none() {
            return Ok(config);
        }
        config
            .variant(|raw| {
                if let Some(p) = &self.iox2_prefix {
                    raw.transport.iox2_prefix = p.clone();
                }
                if let Some(d) = self.domain_id {
                    raw.transport.ros_domain_id = Some(d);
                }
            })
            .map_err(|e| bad_input(anyhow::Error::new(e).context("--iox2-prefix / --domain-id")))
    }
}

fn transports(s: &str, flag: &str) -> Result<Vec<Transport>, Failure> {
    parse_list(s).map_err(|e| bad_input(anyhow::anyhow!("{flag}: {e}")))
}

#[derive(Debug, clap::Args)]
pub struct SourceArgs {
    /// Experiment configuration (TOML), published as RunInfo.
    #[arg(long)]
    config: PathBuf,
    /// Atoms to simulate (ignored with --replay).
    #[arg(long, default_value_t = 1000)]
    atoms: u64,
    /// Events per second (default: as fast as the readers take them).
    #[arg(long)]
    rate: Option<f64>,
    /// Seed of the simulation: publishes exactly the events of `gbar simulate --seed S --atoms N`.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Run id stamped on every message.
    #[arg(long, default_value_t = 1)]
    run_id: u32,
    /// Replay an event CSV or an MCAP recording (`gbar record`) instead of simulating.
    #[arg(long)]
    replay: Option<PathBuf>,
    /// Replay a recording with its original spacing divided by X (default 1).
    #[arg(long, conflicts_with = "as_fast_as_possible")]
    speed: Option<f64>,
    /// Replay a recording as fast as the readers take it.
    #[arg(long)]
    as_fast_as_possible: bool,
    /// Transports to publish on.
    #[arg(long, default_value = "iox2,ros2")]
    transport: String,
    /// Wait until this many readers of the events are connected (all transports together) first.
    #[arg(long)]
    wait_for_readers: Option<usize>,
    /// How long --wait-for-readers waits at most, s.
    #[arg(long, default_value_t = 30.0)]
    wait_timeout: f64,
    /// How long the run is held at most, s, for a reader of the events that was killed (until a
    /// restarted one replaces it), an estimator that stops journaling, or a reader's full queue
    /// (iceoryx2); then the source goes on without that reader and says so. 0: never held.
    #[arg(long, default_value_t = 60.0)]
    hold_timeout: f64,
    #[command(flatten)]
    transport_args: TransportArgs,
}

pub fn source(a: SourceArgs) -> Result<(), Failure> {
    let node = "gbar_source"; // the name in the code; `-r __node:=` renames it
    let config = a.transport_args.apply(load_config(&a.config)?, node)?;
    if let Some(r) = a.rate {
        rate_hz(r, "--rate")?;
    }
    let wait_timeout = seconds(a.wait_timeout, "--wait-timeout")?;
    let hold_timeout = seconds(a.hold_timeout, "--hold-timeout")?;
    if let Some(x) = a.speed {
        speed_factor(x, "--speed")?;
    }
    let kinds = transports(&a.transport, "--transport")?;
    let stop = super::interrupt_flag();

    let mut nodes = super::ros_args::nodes(&config, node);
    let mut sinks: Vec<Box<dyn EventSink>> = Vec::new();
    for &t in &kinds {
        sinks.push(nodes.event_sink(t)?);
    }
    let _rosout = super::log::to_rosout(nodes.ros_logger());
    drop(nodes);

    // A replayed MCAP file or bag (rather than a CSV file): replayed with its own spacing.
    let is_recording = a
        .replay
        .as_ref()
        .is_some_and(|p| gbar::io::mcap::is_mcap_file_name(p) || p.is_dir());
    let stream = match &a.replay {
        None => EventStream::Simulate {
            seed: a.seed,
            atoms: a.atoms,
        },
        Some(path) => {
            let name = path.display().to_string();
            let replay = if is_recording {
                let rec = gbar::io::mcap::read_run(path, &super::ros_args::topic_names(node).0)
                    .map_err(|e| bad_input(e.into()))?;
                Replay::from_recording(&name, &rec.events, &rec.run_infos)
            } else {
                let file = std::fs::File::open(path).with_context(|| format!("cannot open {name}"))?;
                Replay::from_csv(&name, BufReader::new(file))
            };
            replay.map_err(|e| bad_input(e.into()))?.into_stream()
        }
    };
    let names: Vec<&str> = kinds.iter().map(|t| t.as_str()).collect();
    node_log!(
        Info,
        "gbar source: run {} on {} ({})",
        a.run_id,
        names.join(", "),
        match &a.replay {
            Some(p) => format!("replaying {}", p.display()),
            None => format!("simulating {} atoms, seed {}", a.atoms, a.seed),
        }
    );
    let speed = if is_recording && !a.as_fast_as_possible && a.rate.is_none() {
        Some(a.speed.unwrap_or(1.0))
    } else {
        None
    };
    let options = SourceOptions {
        run_id: a.run_id,
        rate_hz: a.rate,
        speed,
        wait_for_readers: a.wait_for_readers.map(|n| (n, wait_timeout)),
        finish_timeout: Duration::from_secs(10),
        hold_timeout,
    };
    let summary = gbar::live::source::run(&config, stream, &mut sinks, options, &stop, &mut |m| {
        node_log!(Info, "gbar source: {m}")
    })
    .map_err(anyhow::Error::new)?;
    node_log!(
        Info,
        "gbar source: published {} events{}",
        summary.events,
        if summary.interrupted { " (interrupted)" } else { "" }
    );
    match summary.short_of_readers {
        Some((asked, connected)) if !summary.interrupted => Err(Failure {
            code: super::EXIT_FEWER_READERS,
            error: anyhow::anyhow!(
                "published run {} to {connected} of the {asked} readers asked for (--wait-for-readers {asked}, \
                 --wait-timeout {}): a reader started later gets only what the transport still holds",
                a.run_id,
                a.wait_timeout
            ),
        }),
        _ => Ok(()),
    }
}

#[derive(Debug, clap::Args)]
pub struct EstimatorArgs {
    /// Experiment configuration (TOML): the model and the [estimator] grid and mode.
    #[arg(long)]
    config: PathBuf,
    /// Transport to read the events from.
    #[arg(long, default_value = "iox2")]
    input: Transport,
    /// Transports to publish the estimate and likelihood on.
    #[arg(long, default_value = "iox2,ros2")]
    publish: String,
    /// Publish at most this many times a second (and always after the last event of a burst).
    #[arg(long)]
    max_rate: Option<f64>,
    /// Exit after this many seconds without events.
    #[arg(long)]
    exit_when_idle: Option<f64>,
    /// Follow only this run (default: the first run announced or seen).
    #[arg(long)]
    run_id: Option<u32>,
    /// Journal every accepted event in this directory (one file per run) and replay it on start
    /// (default: `[journal] dir`, else no journal).
    #[arg(long)]
    journal_dir: Option<PathBuf>,
    /// When the journal is forced to disk: event (default), burst or never.
    #[arg(long)]
    fsync: Option<Fsync>,
    /// Log the estimate on stderr at most every this many seconds (0: never).
    #[arg(long, default_value_t = 2.0)]
    status_every: f64,
    /// Print the final estimate as one JSON object (the keys of `gbar estimate --json`).
    #[arg(long)]
    json: bool,
    /// A target relative precision of g (0.01 for 1 %): every estimate then says how many more
    /// chamber events reach it, at the configuration's Fisher information per event.
    #[arg(long)]
    target_precision: Option<f64>,
    #[command(flatten)]
    transport_args: TransportArgs,
}

/// Atoms simulated for the Fisher information behind `--target-precision` (its Monte Carlo
/// error, logged, is several per cent: the announced count is good to ~±15 %).
const TARGET_FISHER_ATOMS: u64 = 50_000;

/// The target of `--target-precision`: the configuration's spread of ǧ at its g, from its Fisher
/// information and min-max model (`fast` mode, [`TARGET_FISHER_ATOMS`] atoms, seed 1).
fn target(config: &gbar::config::Config, rel_precision: f64) -> Result<gbar::live::estimator::Target, Failure> {
    if !(1e-6..1.0).contains(&rel_precision) {
        return Err(super::bad_input(anyhow::anyhow!(
            "--target-precision {rel_precision}: expected a relative precision from 1e-6 to below 1, e.g. 0.01 for 1 %"
        )));
    }
    let model = gbar::simulate::Model::from_config(config);
    let f = gbar::fisher::fisher(&model, gbar::config::CurrentMode::Fast, TARGET_FISHER_ATOMS, 1);
    if !(f.information > 0.0 && f.chamber_fraction > 0.0) {
        return Err(super::bad_input(anyhow::anyhow!(
            "--target-precision: the configuration's Fisher information is {} (no chamber event informs g)",
            f.information
        )));
    }
    let spread = gbar::shift::Spread::from_fisher(&f);
    node_log!(
        Info,
        "gbar estimator: target {:.3} % of g: σ/g ≈ max({:.3}/N, {:.4}/√N) over N atoms ({TARGET_FISHER_ATOMS} \
         simulated, Cramér–Rao term ± {:.1} %): about {:.0} chamber events in all",
        100.0 * rel_precision,
        spread.minmax_rel_sigma_times_n,
        spread.crb_rel_sigma_sqrt_n,
        100.0 * f.crb_rel_sigma_sqrt_n_se / f.crb_rel_sigma_sqrt_n,
        spread.events_for(rel_precision)
    );
    Ok(gbar::live::estimator::Target { rel_precision, spread })
}

pub fn estimator(a: EstimatorArgs) -> Result<(), Failure> {
    let node = "gbar_estimator"; // the name in the code; `-r __node:=` renames it
    let config = super::analysable(a.transport_args.apply(load_config(&a.config)?, node)?)?;
    if let Some(r) = a.max_rate {
        rate_hz(r, "--max-rate")?;
    }
    let idle = a.exit_when_idle.map(|x| seconds(x, "--exit-when-idle")).transpose()?;
    let status_every = seconds(a.status_every, "--status-every")?;
    let publish = transports(&a.publish, "--publish")?;
    let stop = super::interrupt_flag();
    let grid_points = config.estimator().grid_points() as usize;

    // One node per transport, shared by the input and the publishers.
    let mut nodes = super::ros_args::nodes(&config, node);
    let mut used = publish.clone();
    used.push(a.input);
    nodes.create(&used)?;
    // The state and its journal first, then the input, as close as can be to the loop that
    // takes from it: on iceoryx2 a subscriber must take soon after it subscribes (it keeps the
    // samples of a source that has gone only if it received while the source was there).
    let target = a.target_precision.map(|p| target(&config, p)).transpose()?;
    let mut state = LiveEstimator::new(&config, a.run_id);
    if let Some(t) = target {
        state = state.with_target(t);
    }
    let journal_dir = a
        .journal_dir
        .clone()
        .or_else(|| config.journal().dir().map(PathBuf::from));
    if let Some(dir) = &journal_dir {
        let fsync = a.fsync.unwrap_or(config.journal().fsync());
        state = state.with_journal(dir, fsync).map_err(anyhow::Error::new)?;
        node_log!(Info, "gbar estimator: journal in {} (fsync: {fsync})", dir.display());
    }
    // ROS 2 publishers take long to create; the iceoryx2 one needs the publisher slot that a
    // killed estimator holds until this one has subscribed in its place (see
    // `gbar_transport::iox2::dead_event_readers_to_keep`).
    let mut sinks: Vec<Box<dyn EstimateSink>> = Vec::new();
    for &t in publish.iter().filter(|t| **t != Transport::Iox2) {
        sinks.push(nodes.estimate_sink(t, grid_points)?);
    }
    let mut input = nodes.event_input(a.input)?;
    for &t in publish.iter().filter(|t| **t == Transport::Iox2) {
        sinks.push(nodes.estimate_sink(t, grid_points)?);
    }
    let _rosout = super::log::to_rosout(nodes.ros_logger());
    let names: Vec<&str> = publish.iter().map(|t| t.as_str()).collect();
    node_log!(
        Info,
        "gbar estimator: ready, reading events from {}, publishing on {}",
        a.input,
        names.join(", ")
    );
    let options = LoopOptions {
        max_rate_hz: a.max_rate,
        exit_when_idle: idle,
    };
    let mut hooks = EstimatorLog {
        status_every,
        last_status: None,
    };
    gbar::live::estimator::run(&mut state, &mut *input, &mut sinks, options, &stop, &mut hooks)
        .map_err(anyhow::Error::new)?;
    drop(input);
    drop(sinks);

    let acc = state.accumulator();
    let mode = config.estimator().mode();
    let now = gbar::msg::Time::now();
    let report = state.final_report(mode, now);
    let final_msg = state.estimate_msg(now);
    let run_state = final_msg.state();
    if a.json {
        // Through a Value: its keys in order, as every JSON gbar prints.
        println!("{}", serde_json::to_value(&report).expect("a report serialises"));
    } else {
        print!("{}", super::estimate::to_text(acc, acc.estimate().as_ref(), mode));
        println!(
            "duplicates {}, conflicting {}, missing {}",
            report.estimate.ids.n_duplicate, report.estimate.ids.n_conflicting, report.estimate.ids.n_missing
        );
        println!("run: {}", report.run_state);
    }
    node_log!(
        Info,
        "gbar estimator: final state of run {}: {}",
        final_msg.run_id,
        run_state.label()
    );
    // No run was followed (no source came, and none was named): the journal may hold one that
    // a restart with --run-id replays.
    if a.run_id.is_none()
        && state.journaled_below().is_none()
        && let Some(dir) = &journal_dir
    {
        let mut runs: Vec<u32> = std::fs::read_dir(dir)
            .into_iter()
            .flatten()
            .flatten()
            .filter_map(|e| {
                let name = e.file_name().into_string().ok()?;
                name.strip_prefix("run-")?.strip_suffix(".gbarj")?.parse().ok()
            })
            .collect();
        runs.sort();
        if !runs.is_empty() {
            node_log!(
                Warn,
                "gbar estimator: no source announced a run, so no journal was replayed; {} holds the journal of \
                 run(s) {}: name the run to replay it (--run-id {})",
                dir.display(),
                runs.iter().map(u32::to_string).collect::<Vec<_>>().join(", "),
                runs[runs.len() - 1]
            );
        }
    }
    // Stopped by a signal, the run may well be going on: the state is printed, not an error.
    // Stopped on its own (idle), a run that is not complete is reported by the exit code.
    let by_signal = stop.load(std::sync::atomic::Ordering::Relaxed);
    match run_state {
        _ if by_signal => Ok(()),
        gbar::msg::RunState::Complete { .. } => Ok(()),
        gbar::msg::RunState::NoEstimate => Err(Failure {
            code: super::EXIT_NO_ESTIMATE,
            error: anyhow::anyhow!("no estimate: no event was used, or the likelihood vanishes on the whole grid"),
        }),
        other => Err(Failure {
            code: super::EXIT_RUN_INCOMPLETE,
            error: anyhow::anyhow!("the estimate is not that of a whole run: {}", other.label()),
        }),
    }
}

/// The estimator's log on stderr: rejections with their reason, run changes, journal
/// recovery, and the estimate every `status_every`.
struct EstimatorLog {
    status_every: Duration,
    last_status: Option<(std::time::Instant, u64)>,
}

impl Hooks for EstimatorLog {
    fn received(&mut self, m: &Incoming, r: &Received) {
        match (m, r) {
            (Incoming::RunInfo(i), Received::RunInfo(Ok(()))) if i.ended => node_log!(
                Info,
                "gbar estimator: run {} ended by its source after {} events{}",
                i.run_id,
                i.n_events,
                if i.interrupted {
                    " (the source was stopped early)"
                } else {
                    ""
                }
            ),
            (Incoming::RunInfo(i), Received::RunInfo(Ok(()))) => {
                node_log!(Info, "gbar estimator: following run {}", i.run_id)
            }
            (_, Received::RunInfo(Err(why))) => node_log!(Info, "gbar estimator: {why}"),
            (Incoming::Event(e), Received::Rejected(why)) => {
                node_log!(
                    Warn,
                    "gbar estimator: run {} event {} rejected: {why}",
                    e.run_id,
                    e.event_id
                )
            }
            (Incoming::Malformed { what }, _) => node_log!(Warn, "gbar estimator: undecodable sample rejected: {what}"),
            (Incoming::Event(e), Received::Duplicate) => node_log!(
                Info,
                "gbar estimator: run {} event {} received twice: ignored",
                e.run_id,
                e.event_id
            ),
            (Incoming::Event(e), Received::Conflict) => node_log!(
                Warn,
                "gbar estimator: CONFLICT: run {} event {} received again with another content \
                 (two sources on one run id?): the first copy is kept, the run is flagged",
                e.run_id,
                e.event_id
            ),
            _ => {}
        }
    }

    fn published(&mut self, e: &gbar::msg::GravityEstimate) {
        let due = self
            .last_status
            .is_none_or(|(t, n)| n != e.n_received && t.elapsed() >= self.status_every);
        if due && !self.status_every.is_zero() && e.n_used > 0 {
            self.last_status = Some((std::time::Instant::now(), e.n_received));
            node_log!(
                Info,
                "gbar estimator: run {} events {} used {} rejected {} missing {}: g = {:.5} ± {:.5} m/s² (95 % [{:.5}, {:.5}])",
                e.run_id,
                e.n_received,
                e.n_used,
                e.n_rejected,
                e.n_missing,
                e.g_mean_m_s2,
                e.g_std_m_s2,
                e.ci95_low_m_s2,
                e.ci95_high_m_s2
            );
        }
    }

    fn note(&mut self, message: &str) {
        node_log!(Info, "gbar estimator: {message}");
    }

    fn warning(&mut self, message: &str) {
        node_log!(Warn, "gbar estimator: {message}");
    }
}

/// What `gbar echo` prints.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum EchoWhat {
    Estimate,
    Likelihood,
    Events,
}

#[derive(Debug, clap::Args)]
pub struct EchoArgs {
    /// The stream to print, one JSON object per line.
    what: EchoWhat,
    /// Configuration (for [transport]); default: the built-in transport defaults.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Transport to read from.
    #[arg(long, default_value = "iox2")]
    input: Transport,
    /// Stop after this many messages.
    #[arg(long)]
    count: Option<u64>,
    /// Stop after this many seconds (exit code 1 if --until-used was not reached).
    #[arg(long)]
    timeout: Option<f64>,
    /// `estimate`: stop after the first estimate that has used at least this many events.
    #[arg(long)]
    until_used: Option<u64>,
    #[command(flatten)]
    transport_args: TransportArgs,
}

/// The configuration used when a command needs only `[transport]`.
const TRANSPORT_ONLY_CONFIG: &str = include_str!("../../launch_configs/paper-walls.toml");

pub fn echo(a: EchoArgs) -> Result<(), Failure> {
    let node = "gbar_echo"; // the name in the code; `-r __node:=` renames it
    let config = a.transport_args.transport_config(a.config.as_deref(), node)?;
    let deadline = a
        .timeout
        .map(|t| seconds(t, "--timeout"))
        .transpose()?
        .map(|d| std::time::Instant::now() + d);
    let stop = super::interrupt_flag();
    let mut printed = 0u64;
    let mut out = std::io::stdout().lock();
    let mut emit = |v: serde_json::Value| -> bool {
        let _ = writeln!(out, "{v}");
        let _ = out.flush();
        printed += 1;
        a.count.is_some_and(|c| printed >= c)
    };
    let running =
        || !stop.load(std::sync::atomic::Ordering::Relaxed) && deadline.is_none_or(|d| std::time::Instant::now() < d);
    let slice = Duration::from_millis(100);
    match a.what {
        EchoWhat::Events => {
            let mut input = super::ros_args::nodes(&config, node).event_input(a.input)?;
            let mut batch = Vec::new();
            // Ids seen per run, so that the end of a run says whether it arrived whole.
            let mut seen: std::collections::BTreeMap<u32, gbar::live::estimator::IdTracker> = Default::default();
            'outer: while running() {
                batch.clear();
                input.wait(slice, &mut batch)?;
                for m in &batch {
                    let v = match m {
                        Incoming::Event(e) => {
                            seen.entry(e.run_id)
                                .or_default()
                                .insert(e.event_id, gbar::live::estimator::fingerprint(e));
                            serde_json::to_value(e)?
                        }
                        Incoming::RunInfo(i) if i.ended => {
                            let ids = seen.entry(i.run_id).or_default();
                            let missing = ids.missing_below(i.n_events);
                            node_log!(
                                Info,
                                "gbar echo: run {} ended after {} events{}: {}",
                                i.run_id,
                                i.n_events,
                                if i.interrupted {
                                    " (its source was stopped early)"
                                } else {
                                    ""
                                },
                                if missing == 0 {
                                    "all received".to_string()
                                } else {
                                    format!("{missing} of them not received here")
                                }
                            );
                            continue;
                        }
                        Incoming::RunInfo(_) => continue,
                        Incoming::Malformed { what } => serde_json::json!({ "malformed": what }),
                    };
                    if emit(v) {
                        break 'outer;
                    }
                }
            }
        }
        EchoWhat::Estimate | EchoWhat::Likelihood => {
            let mut input = estimate_reader(&config, a.input, node)?;
            let mut last_used = None;
            'outer2: while running() {
                let estimates = input.estimates(slice)?;
                let reached = a.until_used.is_some_and(|n| estimates.iter().any(|e| e.n_used >= n));
                if let Some(e) = estimates.last() {
                    last_used = Some(e.n_used);
                }
                let values = if a.what == EchoWhat::Estimate {
                    // With what the counts say of the run, as the monitor shows it.
                    let mut values = Vec::new();
                    for e in &estimates {
                        let mut v = serde_json::to_value(e)?;
                        v["run_state"] = serde_json::json!(e.state().label());
                        v["complete"] = serde_json::json!(e.state().is_complete());
                        values.push(v);
                    }
                    values
                } else {
                    input
                        .likelihoods()?
                        .iter()
                        .map(serde_json::to_value)
                        .collect::<Result<Vec<_>, _>>()?
                };
                for v in values {
                    if emit(v) {
                        break 'outer2;
                    }
                }
                if reached {
                    return Ok(());
                }
            }
            if let Some(n) = a.until_used {
                return Err(anyhow::anyhow!(
                    "no estimate with n_used >= {n} arrived (last seen: {})",
                    last_used.map_or("none".to_string(), |u| format!("n_used = {u}"))
                )
                .into());
            }
        }
    }
    // Asked for K messages and stopped (timeout, signal) with fewer: say so, exit code 1.
    if let Some(k) = a.count
        && printed < k
    {
        return Err(anyhow::anyhow!("only {printed} of the {k} messages asked for (--count) arrived").into());
    }
    Ok(())
}

/// Subscribe to the estimate and likelihood as node `node` (the port owns its node).
pub fn estimate_reader(config: &Config, transport: Transport, node: &str) -> Result<Box<dyn EstimateInput>, Failure> {
    Ok(super::ros_args::nodes(config, node).estimate_input(transport)?)
}

#[derive(Debug, clap::Args)]
pub struct RecordArgs {
    /// Where to record: a `.mcap` file (ROS 2 profile: CDR messages, ros2msg schemas, each
    /// topic's QoS), or else a rosbag2 bag directory, created (metadata.yaml and DIR_0.mcap), as
    /// `ros2 bag record -o DIR` writes it.
    #[arg(long)]
    out: PathBuf,
    /// Configuration (for [transport]); default: the built-in transport defaults.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Transport to read from.
    #[arg(long, default_value = "iox2")]
    input: Transport,
    /// Stop after this many seconds without any message (default: on Ctrl-C / SIGTERM only).
    #[arg(long)]
    exit_when_idle: Option<f64>,
    #[command(flatten)]
    transport_args: TransportArgs,
}

/// `gbar record`: the events, estimates, likelihoods and run info of a live run, into MCAP.
pub fn record(a: RecordArgs) -> Result<(), Failure> {
    let node = "gbar_record"; // the name in the code; `-r __node:=` renames it
    let config = a.transport_args.transport_config(a.config.as_deref(), node)?;
    let idle = a.exit_when_idle.map(|x| seconds(x, "--exit-when-idle")).transpose()?;
    let stop = super::interrupt_flag();
    let names = super::ros_args::topic_names(node).0;
    let mut rec = if gbar::io::mcap::is_mcap_file_name(&a.out) {
        gbar::io::mcap::Recorder::create(&a.out, &names)?
    } else {
        gbar::io::mcap::Recorder::create_bag(&a.out, &names)?
    };
    let mut nodes = super::ros_args::nodes(&config, node);
    let mut events = nodes.event_input(a.input)?;
    let mut estimates = nodes.estimate_input(a.input)?;
    let _rosout = super::log::to_rosout(nodes.ros_logger());
    node_log!(Info, "gbar record: recording {} into {}", a.input, a.out.display());
    let runs = gbar::live::recorder::run(&mut *events, &mut *estimates, &mut rec, &stop, idle, &mut |what| {
        node_log!(Warn, "gbar record: undecodable sample not recorded: {what}")
    })
    .map_err(anyhow::Error::new)?;
    let counts: Vec<String> = rec.counts().iter().map(|(t, n)| format!("{t} {n}")).collect();
    rec.finish().map_err(anyhow::Error::new)?;
    let counts = if counts.is_empty() {
        "no message".to_string()
    } else {
        counts.join(", ")
    };
    node_log!(Info, "gbar record: wrote {} ({counts})", a.out.display());
    for r in &runs {
        let run = r.run_id;
        match r.n_run_events {
            Some(n) if r.is_whole() => node_log!(Info, "gbar record: run {run}: all {n} events recorded"),
            Some(n) => node_log!(
                Warn,
                "gbar record: WARNING: run {run}: {} of its {n} events recorded ({} missing): an incomplete \
                 recording, which `gbar source --replay` refuses",
                r.events,
                r.missing
            ),
            None => node_log!(
                Warn,
                "gbar record: WARNING: run {run}: no end of run recorded: {} events, not known to be the whole run",
                r.events
            ),
        }
    }
    Ok(())
}
