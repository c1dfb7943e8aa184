//! The estimator node's state and loop: each event of the run is validated like `gbar estimate`
//! does, folded into the running likelihood once (events are identified by `(run_id,
//! event_id)`; a second copy is counted as a duplicate and ignored), and the estimate is
//! published after each update, or at most `max_rate_hz` times a second and always after the
//! last event of a burst.

use std::collections::{BTreeSet, VecDeque};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crate::config::Config;
use crate::estimate::{Accumulator, Outcome, Rejection, estimate_from_normalised, normalise};
use crate::msg::{AnnihilationEvent, GravityEstimate, Likelihood, RunInfo, Time};
use std::path::{Path, PathBuf};

use super::journal::{Fsync, Journal, JournalError};

use super::{EstimateSink, EventInput, Incoming, TransportError};

/// The set of event ids seen, kept as "all ids below `below`" plus the ids above it, so memory
/// stays small when ids arrive nearly in order.
#[derive(Debug, Clone, Default)]
pub struct IdTracker {
    below: u64,
    above: BTreeSet<u64>,
}

impl IdTracker {
    /// Record `id`; false when it was seen before.
    pub fn insert(&mut self, id: u64) -> bool {
        if id < self.below || !self.above.insert(id) {
            return false;
        }
        while self.above.first() == Some(&self.below) {
            self.above.pop_first();
            self.below += 1;
        }
        true
    }

    /// Number of distinct ids seen.
    pub fn distinct(&self) -> u64 {
        self.below + self.above.len() as u64
    }

    /// Ids below the largest seen that were never seen (lost, or still on their way).
    pub fn missing(&self) -> u64 {
        match self.above.last() {
            None => 0,
            Some(&max) => max + 1 - self.distinct(),
        }
    }
}

/// What happened to one received item.
#[derive(Debug, Clone, PartialEq)]
pub enum Received {
    /// Folded in (or, for a disk event, counted).
    Accepted(Outcome),
    /// Accepted and journaled, waiting to be folded in.
    Queued,
    /// Refused, with the reason.
    Rejected(Rejection),
    /// An event already received for this run.
    Duplicate,
    /// A run announcement: accepted (the run is now followed), or refused with why.
    RunInfo(Result<(), String>),
}

/// The running estimate of one run.
#[derive(Debug)]
pub struct LiveEstimator {
    acc: Accumulator,
    run_id: Option<u32>,
    ids: IdTracker,
    n_duplicate: u64,
    analysis_toml: String,
    /// Accepted (and journaled) events waiting to be folded in, in order.
    to_fold: VecDeque<(AnnihilationEvent, crate::event::Event)>,
    journal_dir: Option<(PathBuf, Fsync)>,
    journal: Option<Journal>,
    notes: Vec<String>,
    /// Runs announced with another analysis: their events are refused.
    refused_runs: BTreeSet<u32>,
}

/// A failure that stops the estimator.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    #[error(transparent)]
    Transport(#[from] TransportError),
    #[error("{0}; the estimator stops rather than fold events it cannot journal")]
    Journal(#[from] JournalError),
}

impl LiveEstimator {
    /// An estimator for `config`; with `run_id`, only that run is followed, otherwise the first
    /// run announced or seen.
    pub fn new(config: &Config, run_id: Option<u32>) -> LiveEstimator {
        LiveEstimator {
            acc: Accumulator::from_config(config),
            run_id,
            ids: IdTracker::default(),
            n_duplicate: 0,
            analysis_toml: config.analysis_toml_string(),
            to_fold: VecDeque::new(),
            journal_dir: None,
            journal: None,
            notes: Vec::new(),
            refused_runs: BTreeSet::new(),
        }
    }

    /// Keep a journal of the accepted events in `dir` (one file per run), and replay the run's
    /// journal as soon as the run is known (at once when `run_id` was given).
    pub fn with_journal(mut self, dir: &Path, fsync: Fsync) -> Result<LiveEstimator, JournalError> {
        self.journal_dir = Some((dir.to_path_buf(), fsync));
        self.open_journal()?;
        Ok(self)
    }

    /// Open the run's journal if it is due, and queue its events (they fold in first).
    fn open_journal(&mut self) -> Result<(), JournalError> {
        let (Some((dir, fsync)), None, Some(run)) = (&self.journal_dir, &self.journal, self.run_id) else {
            return Ok(());
        };
        let (journal, recovery) = Journal::open(dir, run, *fsync)?;
        if recovery.dropped_bytes > 0 {
            self.notes.push(format!(
                "journal {}: dropped a torn or corrupt tail of {} bytes (a crash in mid-write); the {} records before it are kept",
                journal.path().display(),
                recovery.dropped_bytes,
                recovery.events.len()
            ));
        }
        if !recovery.events.is_empty() {
            self.notes.push(format!(
                "journal {}: replaying {} events of run {run}",
                journal.path().display(),
                recovery.events.len()
            ));
        }
        for m in recovery.events {
            if let Some(e) = m.to_event()
                && self.ids.insert(m.event_id)
            {
                self.to_fold.push_back((m, e));
            }
        }
        self.journal = Some(journal);
        Ok(())
    }

    /// Messages for the log (journal recovery), taken once.
    pub fn take_notes(&mut self) -> Vec<String> {
        std::mem::take(&mut self.notes)
    }

    /// Accepted events not yet folded in.
    pub fn pending(&self) -> usize {
        self.to_fold.len()
    }

    /// Fold in up to `max` accepted events; returns those refused at this stage (an event no
    /// g of the grid explains).
    pub fn fold(&mut self, max: usize) -> Vec<(AnnihilationEvent, Rejection)> {
        let mut refused = Vec::new();
        for _ in 0..max.min(self.to_fold.len()) {
            let (m, e) = self.to_fold.pop_front().expect("counted");
            if let Outcome::Rejected(r) = self.acc.add(&e) {
                refused.push((m, r));
            }
        }
        refused
    }

    /// Sync the journal at the end of a burst (per its policy).
    pub fn sync_journal(&mut self) -> Result<(), JournalError> {
        match &mut self.journal {
            Some(j) => j.sync(),
            None => Ok(()),
        }
    }

    pub fn run_id(&self) -> Option<u32> {
        self.run_id
    }

    pub fn accumulator(&self) -> &Accumulator {
        &self.acc
    }

    pub fn n_duplicate(&self) -> u64 {
        self.n_duplicate
    }

    pub fn n_missing(&self) -> u64 {
        self.ids.missing()
    }

    /// A run announcement. The source's configuration must describe the same experiment and
    /// analysis as ours (transport settings aside), else its events would be analysed with the
    /// wrong model: such a run is refused (and its events then count as `wrong_run`).
    pub fn on_run_info(&mut self, info: &RunInfo) -> Received {
        if let Some(id) = self.run_id
            && id != info.run_id
        {
            return Received::RunInfo(Err(format!(
                "run {} announced while following run {id}: ignored",
                info.run_id
            )));
        }
        let theirs = match Config::from_toml_str(&info.config_toml, crate::config::Origin::Inline) {
            Ok(c) => c.analysis_toml_string(),
            Err(e) => {
                self.refused_runs.insert(info.run_id);
                return Received::RunInfo(Err(format!("run {}: its configuration is invalid: {e}", info.run_id)));
            }
        };
        if theirs != self.analysis_toml {
            self.refused_runs.insert(info.run_id);
            return Received::RunInfo(Err(format!(
                "run {}: the source's configuration differs from the estimator's (physics or [estimator]); its events are refused",
                info.run_id
            )));
        }
        self.run_id = Some(info.run_id);
        Received::RunInfo(Ok(()))
    }

    /// [`Self::on_run_info`], opening the run's journal when it starts being followed.
    pub fn accept_run_info(&mut self, info: &RunInfo) -> Result<Received, JournalError> {
        let r = self.on_run_info(info);
        self.open_journal()?;
        Ok(r)
    }

    /// One event: run check, decoding and validation, exactly-once check, journal, then queued
    /// for folding ([`Received::Queued`]). Only a valid event fixes the run (when none was
    /// given or announced) and enters the set of ids, so garbage cannot capture the run or fake
    /// a gap.
    pub fn accept(&mut self, m: &AnnihilationEvent) -> Result<Received, JournalError> {
        if self.run_id.is_some_and(|run| m.run_id != run) || self.refused_runs.contains(&m.run_id) {
            return Ok(self.reject(Rejection::WrongRun));
        }
        let Some(event) = m.to_event() else {
            return Ok(self.reject(Rejection::UnknownSurface));
        };
        if let Err(r) = self.acc.validate(&event) {
            return Ok(self.reject(r));
        }
        if self.run_id.is_none() {
            self.run_id = Some(m.run_id);
            self.open_journal()?;
        }
        if !self.ids.insert(m.event_id) {
            self.n_duplicate += 1;
            return Ok(Received::Duplicate);
        }
        if let Some(j) = &mut self.journal {
            j.append(m)?;
        }
        self.to_fold.push_back((*m, event));
        Ok(Received::Queued)
    }

    /// [`Self::accept`] and fold at once (with everything queued before it).
    pub fn on_event(&mut self, m: &AnnihilationEvent) -> Result<Received, JournalError> {
        match self.accept(m)? {
            Received::Queued => {
                let before = self.to_fold.len() - 1;
                self.fold(before);
                let used = self.acc.counts().used;
                let refused = self.fold(1);
                Ok(match refused.first() {
                    Some((_, r)) => Received::Rejected(*r),
                    None if self.acc.counts().used > used => Received::Accepted(Outcome::Used),
                    None => Received::Accepted(Outcome::Disk),
                })
            }
            r => Ok(r),
        }
    }

    fn reject(&mut self, r: Rejection) -> Received {
        self.acc.reject(r);
        Received::Rejected(r)
    }

    /// A sample that could not be decoded.
    pub fn on_malformed(&mut self) -> Received {
        self.reject(Rejection::Malformed)
    }

    /// Accept one received item (events are queued for folding, see [`Self::fold`]).
    pub fn on_incoming(&mut self, m: &Incoming) -> Result<Received, JournalError> {
        match m {
            Incoming::Event(e) => self.accept(e),
            Incoming::RunInfo(i) => self.accept_run_info(i),
            Incoming::Malformed { .. } => Ok(self.on_malformed()),
        }
    }

    /// The estimate and likelihood messages now, normalising ℓ once for both. `n_received`
    /// counts every event sample received (duplicates included), `n_rejected` those refused
    /// (all reasons). ℓ is uniform before any event is used, all zero if the likelihood vanishes
    /// on the whole grid (the estimates are then NaN).
    pub fn messages(&self, stamp: Time) -> (GravityEstimate, Likelihood) {
        let grid = self.acc.grid();
        let log_l = self.acc.log_likelihood();
        let ell = normalise(log_l, grid.step());
        let estimate = ell.as_ref().map(|ell| estimate_from_normalised(grid, log_l, ell));
        let c = self.acc.counts();
        let run_id = self.run_id.unwrap_or(0);
        let mut m = GravityEstimate::empty(stamp, run_id).with_estimate(estimate.as_ref());
        m.n_received = c.received + self.n_duplicate;
        m.n_used = c.used;
        m.n_rejected = c.rejected();
        m.n_duplicate = self.n_duplicate;
        m.n_missing = self.ids.missing();
        let l = Likelihood {
            stamp,
            run_id,
            n_used: c.used,
            g_first_m_s2: grid.first(),
            g_step_m_s2: grid.step(),
            likelihood: ell.unwrap_or_else(|| vec![0.0; grid.len()]),
        };
        (m, l)
    }

    /// The estimate message now (see [`Self::messages`]).
    pub fn estimate_msg(&self, stamp: Time) -> GravityEstimate {
        self.messages(stamp).0
    }

    /// The normalised likelihood message now (see [`Self::messages`]).
    pub fn likelihood_msg(&self, stamp: Time) -> Likelihood {
        self.messages(stamp).1
    }
}

/// How the loop runs.
#[derive(Debug, Clone, Copy)]
pub struct LoopOptions {
    /// Publish at most this often (None: after every update).
    pub max_rate_hz: Option<f64>,
    /// Stop after this long without any event (None: run until stopped).
    pub exit_when_idle: Option<Duration>,
}

/// Events taken from the transport but not yet folded in are queued, by default at most this
/// many (see [`super::EventInput::max_queued`]): beyond it the estimator stops taking, so
/// iceoryx2's backpressure reaches the source.
pub const QUEUE_CAP: usize = 16_384;
/// Between two looks at the transport, at most this many events are folded in, so the
/// transport's buffers are drained often even when folding is slow.
pub const FOLD_CHUNK: usize = 256;

/// What the loop reports as it goes (all optional).
pub trait Hooks {
    /// A received item and what became of it.
    fn received(&mut self, _m: &Incoming, _r: &Received) {}
    /// An estimate just published.
    fn published(&mut self, _e: &GravityEstimate) {}
    /// A message for the log (journal recovery).
    fn note(&mut self, _message: &str) {}
}

/// Hooks that report nothing.
pub struct Quiet;
impl Hooks for Quiet {}

/// Run the estimator until `stop` is set or the input stays idle for `exit_when_idle`. Each
/// received item is accepted (validated, deduplicated, journaled) as soon as it is taken from
/// the transport, then folded in chunks of [`FOLD_CHUNK`]. The estimate is published after
/// each chunk, or with `max_rate_hz` at most that often, the last update of a burst then going
/// out when the interval ends; the last estimate is always published before returning.
pub fn run(
    state: &mut LiveEstimator,
    input: &mut dyn EventInput,
    sinks: &mut [Box<dyn EstimateSink>],
    options: LoopOptions,
    stop: &AtomicBool,
    hooks: &mut dyn Hooks,
) -> Result<(), LiveError> {
    let min_interval = options
        .max_rate_hz
        .filter(|r| *r > 0.0)
        .map(|r| Duration::from_secs_f64(1.0 / r));
    let mut last_event = Instant::now();
    let mut last_publish: Option<Instant> = None;
    let mut pending = true; // publish the initial state once
    let mut arrived = Vec::new();
    for n in state.take_notes() {
        hooks.note(&n);
    }
    while !stop.load(Ordering::Relaxed) {
        let mut timeout = Duration::from_millis(100);
        if let Some(idle) = options.exit_when_idle {
            let left = idle.saturating_sub(last_event.elapsed());
            if left.is_zero() && state.pending() == 0 {
                break;
            }
            timeout = timeout.min(left);
        }
        if pending && let (Some(min), Some(last)) = (min_interval, last_publish) {
            timeout = timeout.min(min.saturating_sub(last.elapsed()));
        }
        if state.pending() > 0 {
            timeout = Duration::ZERO;
        }
        if state.pending() < input.max_queued() {
            arrived.clear();
            input.wait(timeout, &mut arrived)?;
            if !arrived.is_empty() {
                last_event = Instant::now();
            }
            for m in &arrived {
                let r = state.on_incoming(m)?;
                hooks.received(m, &r);
                pending = true;
            }
            for n in state.take_notes() {
                hooks.note(&n);
            }
        }
        let queued = state.pending();
        for (m, r) in state.fold(FOLD_CHUNK) {
            hooks.received(&Incoming::Event(m), &Received::Rejected(r));
        }
        if state.pending() < queued {
            pending = true;
        }
        // With a rate limit, an update that arrives too soon waits for the end of the interval
        // (the loop's timeout), so the last event of a burst is published at most 1/rate late.
        let due = match (min_interval, last_publish) {
            (Some(min), Some(last)) => last.elapsed() >= min,
            _ => true,
        };
        if pending && due {
            state.sync_journal()?;
            let e = publish(state, sinks)?;
            hooks.published(&e);
            pending = false;
            last_publish = Some(Instant::now());
        }
    }
    state.fold(usize::MAX);
    state.sync_journal()?;
    let e = publish(state, sinks)?;
    hooks.published(&e);
    for s in sinks.iter_mut() {
        if let Err(e) = s.finish(FINISH_TIMEOUT) {
            hooks.note(&format!("the final estimate may not have reached every reader: {e}"));
        }
    }
    Ok(())
}

/// How long the estimator waits at exit for its readers to hold the final estimate.
pub const FINISH_TIMEOUT: Duration = Duration::from_secs(2);

/// Publish the current estimate and likelihood on every sink; returns the estimate published.
pub fn publish(state: &LiveEstimator, sinks: &mut [Box<dyn EstimateSink>]) -> Result<GravityEstimate, TransportError> {
    let (e, l) = state.messages(Time::now());
    for s in sinks.iter_mut() {
        s.publish(&e, &l)?;
    }
    Ok(e)
}
