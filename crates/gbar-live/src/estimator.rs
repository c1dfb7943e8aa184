//! The estimator node's state and loop: each event of the run is validated like `gbar estimate`
//! does, folded into the running likelihood once (events are identified by `(run_id,
//! event_id)`; a second copy is counted as a duplicate and ignored), and the estimate is
//! published after each update, or at most `max_rate_hz` times a second and always after the
//! last event of a burst.

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crate::msg::{AnnihilationEvent, GravityEstimate, Likelihood, RunInfo, Time};
use gbar_core::config::Config;
use gbar_core::estimate::{
    Accumulator, EstimateReport, IdCounts, Outcome, Rejection, estimate_from_normalised, normalise,
};
use gbar_core::shift::SignPosterior;
use std::path::{Path, PathBuf};

use super::journal::{Fsync, Journal, JournalError};

use super::{EstimateSink, EventInput, Incoming, TransportError};

/// The ids of a run's events seen, each with the fingerprint of its content, kept as the
/// contiguous ids `0..contiguous.len()` (a vector of fingerprints) plus the ids above them (a
/// map), so memory stays small when ids arrive nearly in order.
#[derive(Debug, Clone, Default)]
pub struct IdTracker {
    contiguous: Vec<u64>,
    above: BTreeMap<u64, u64>,
}

/// What [`IdTracker::insert`] found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Seen {
    /// Not seen before.
    New,
    /// Seen before with the same content.
    Duplicate,
    /// Seen before with another content.
    Conflict,
}

/// The fingerprint of an event's content (position, time, surface; not the stamp, which a
/// restarted source sets anew): two copies of one id with different fingerprints conflict.
pub fn fingerprint(m: &AnnihilationEvent) -> u64 {
    digest([
        m.x_m.to_bits(),
        m.y_m.to_bits(),
        m.z_m.to_bits(),
        m.t_s.to_bits(),
        m.surface as u64,
    ])
}

/// [`fingerprint`] of a detector event (the same value as for its message).
pub fn event_fingerprint(e: &gbar_core::event::Event) -> u64 {
    let p = e.position_m;
    digest([
        p.x.to_bits(),
        p.y.to_bits(),
        p.z.to_bits(),
        e.t_s.to_bits(),
        e.surface.code() as u64,
    ])
}

fn digest(words: [u64; 5]) -> u64 {
    // SplitMix64 steps over the words: a 64-bit digest, collisions ~2^-64 per pair.
    let mut h: u64 = 0x9E37_79B9_7F4A_7C15;
    for w in words {
        h = (h ^ w).wrapping_add(0x9E37_79B9_7F4A_7C15);
        h = (h ^ (h >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        h = (h ^ (h >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        h ^= h >> 31;
    }
    h
}

impl IdTracker {
    /// Record `id` with the fingerprint of its content.
    pub fn insert(&mut self, id: u64, fingerprint: u64) -> Seen {
        let seen = match self.get(id) {
            Some(f) if f == fingerprint => return Seen::Duplicate,
            Some(_) => return Seen::Conflict,
            None => Seen::New,
        };
        self.above.insert(id, fingerprint);
        let mut below = self.below();
        while let Some(entry) = self.above.first_entry() {
            if *entry.key() != below {
                break;
            }
            self.contiguous.push(entry.remove());
            below += 1;
        }
        seen
    }

    fn get(&self, id: u64) -> Option<u64> {
        match usize::try_from(id) {
            Ok(i) if i < self.contiguous.len() => Some(self.contiguous[i]),
            _ => self.above.get(&id).copied(),
        }
    }

    /// Every id below this one was seen.
    pub fn below(&self) -> u64 {
        self.contiguous.len() as u64
    }

    /// Number of distinct ids seen.
    pub fn distinct(&self) -> u64 {
        self.below() + self.above.len() as u64
    }

    /// Ids below the largest seen that were never seen (lost, or still on their way). Never
    /// wraps: the largest id may be `u64::MAX`.
    pub fn missing(&self) -> u64 {
        match self.above.last_key_value() {
            None => 0,
            // max + 1 − distinct, written so that max = u64::MAX cannot overflow (distinct ≥ 1).
            Some((&max, _)) => max - (self.distinct() - 1),
        }
    }

    /// Ids seen at or above `n`.
    pub fn seen_from(&self, n: u64) -> u64 {
        // Of the distinct ids, those below n are the n not missing below n.
        self.distinct() - (n - self.missing_below(n))
    }

    /// Ids in `0..n` never seen.
    pub fn missing_below(&self, n: u64) -> u64 {
        let seen = self.below().min(n) + self.above.range(self.below()..n.max(self.below())).count() as u64;
        n - seen
    }
}

/// How far beyond the contiguous ids received an event id may be (2^24, about 16 million):
/// further is refused ([`Rejection::IdOutOfRange`]), so a foreign id cannot make billions of
/// events "missing". A real gap that large would be a run of tens of millions of events with
/// most of it lost, far beyond GBAR's runs (hundreds to thousands of atoms).
pub const ID_WINDOW: u64 = 1 << 24;

/// What happened to one received item.
#[derive(Debug, Clone, PartialEq)]
pub enum Received {
    /// Folded in (or, for a disk event, counted).
    Accepted(Outcome),
    /// Accepted and journaled, waiting to be folded in.
    Queued,
    /// Refused, with the reason.
    Rejected(Rejection),
    /// An event already received for this run, with the same content.
    Duplicate,
    /// An event id already received for this run with another content: ignored (the first is
    /// kept) and counted as a conflict.
    Conflict,
    /// A run announcement: accepted (the run is now followed), or refused with why.
    RunInfo(Result<(), String>),
}

/// The estimator's final report: [`EstimateReport`] and the state of its run.
#[derive(Debug, Clone, serde::Serialize)]
pub struct FinalReport {
    #[serde(flatten)]
    pub estimate: EstimateReport,
    /// The run the estimator analysed (None before a run was announced or an event came).
    pub run_id: Option<u32>,
    /// Whether the source's end of run was received.
    pub run_ended: bool,
    /// The number of events of the run, once its end is known.
    pub n_run_events: Option<u64>,
    /// Whether every event of the run was received and none conflicted.
    pub complete: bool,
    /// The run state as the monitor shows it.
    pub run_state: String,
}

/// The running estimate of one run.
#[derive(Debug)]
pub struct LiveEstimator {
    acc: Accumulator,
    run_id: Option<u32>,
    ids: IdTracker,
    n_duplicate: u64,
    n_conflicting: u64,
    /// The source's end of run, once received: the run's events are the ids `0..n_events`.
    run_end: Option<RunInfo>,
    analysis_toml: String,
    /// What a source's run must agree with ([`Config::run_toml_string`]).
    run_toml: String,
    /// Accepted (and journaled) events waiting to be folded in, in order.
    to_fold: VecDeque<(AnnihilationEvent, gbar_core::event::Event)>,
    journal_dir: Option<(PathBuf, Fsync)>,
    journal: Option<Journal>,
    notes: Vec<String>,
    /// Runs announced with another analysis: their events are refused.
    refused_runs: BTreeSet<u32>,
    /// The posterior of the sign of g, on the events used (see [`gbar_core::shift`]).
    sign: SignPosterior,
    /// With a target: the relative precision and the configuration's spread of ǧ.
    target: Option<Target>,
}

/// A target relative precision and the spread of ǧ it is reached with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Target {
    pub rel_precision: f64,
    pub spread: gbar_core::shift::Spread,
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
        let e = config.estimator();
        let (lo, hi) = e.g_limits_m_s2();
        let limit = [lo, hi, e.g_min_m_s2(), e.g_max_m_s2()]
            .iter()
            .fold(0.0f64, |m, g| m.max(g.abs()));
        let acc = Accumulator::from_config(config);
        LiveEstimator {
            sign: SignPosterior::for_estimate(&acc, limit),
            target: None,
            acc,
            run_id,
            ids: IdTracker::default(),
            n_duplicate: 0,
            n_conflicting: 0,
            run_end: None,
            analysis_toml: config.analysis_toml_string(),
            run_toml: config.run_toml_string(),
            to_fold: VecDeque::new(),
            journal_dir: None,
            journal: None,
            notes: Vec::new(),
            refused_runs: BTreeSet::new(),
        }
    }

    /// Say in every estimate how many more events reach `target` (see [`gbar_core::shift`]).
    pub fn with_target(mut self, target: Target) -> LiveEstimator {
        self.target = Some(target);
        self
    }

    /// Keep a journal of the accepted events in `dir` (one file per run), and replay the run's
    /// journal as soon as the run is known (at once when `run_id` was given).
    pub fn with_journal(mut self, dir: &Path, fsync: Fsync) -> Result<LiveEstimator, JournalError> {
        // A directory that cannot hold the journal is refused now, not at the first event.
        let io = |source| JournalError::Io {
            path: dir.to_path_buf(),
            source,
        };
        std::fs::create_dir_all(dir).map_err(io)?;
        let probe = dir.join(format!(".gbar-journal-probe-{}", std::process::id()));
        std::fs::File::create(&probe).map_err(io)?;
        let _ = std::fs::remove_file(&probe);
        self.journal_dir = Some((dir.to_path_buf(), fsync));
        self.open_journal()?;
        Ok(self)
    }

    /// Open the run's journal if it is due, and queue its events (they fold in first).
    fn open_journal(&mut self) -> Result<(), JournalError> {
        let (Some((dir, fsync)), None, Some(run)) = (&self.journal_dir, &self.journal, self.run_id) else {
            return Ok(());
        };
        let (journal, recovery) = Journal::open(dir, run, *fsync, &self.analysis_toml)?;
        let shown = journal.path().display().to_string();
        if let Some((aside, why)) = &recovery.set_aside {
            self.notes.push(format!(
                "journal {shown}: not replayed ({why}); kept aside as {}, and a new journal started",
                aside.display()
            ));
        }
        if !recovery.corrupt_records.is_empty() {
            let (k, at) = recovery.corrupt_records[0];
            self.notes.push(format!(
                "journal {shown}: CORRUPTION: {} record(s) fail their checksum (the first is record {k} at byte {at}); \
                 each was dropped alone, the other records are kept, and their events count as missing unless they come again",
                recovery.corrupt_records.len()
            ));
        }
        if recovery.torn_tail_bytes > 0 {
            self.notes.push(format!(
                "journal {shown}: cut a torn tail of {} bytes (a crash in mid-write); the {} records before it are kept",
                recovery.torn_tail_bytes,
                recovery.events.len()
            ));
        }
        if !recovery.events.is_empty() {
            self.notes.push(format!(
                "journal {shown}: replaying {} events of run {run}",
                recovery.events.len()
            ));
        }
        for m in recovery.events {
            if let Some(e) = m.to_event()
                && self.ids.insert(m.event_id, fingerprint(&m)) == Seen::New
            {
                self.to_fold.push_back((m, e));
            }
        }
        if let Some((n_events, interrupted)) = recovery.run_end
            && !interrupted
        {
            self.run_end =
                Some(RunInfo::start(Time::default(), run, String::new()).end(Time::default(), n_events, interrupted));
        }
        self.journal = Some(journal);
        Ok(())
    }

    /// With a journal: the followed run, the id below which the journal holds (or the
    /// estimator has seen) every event of it, and whether it holds the run's end.
    pub fn journaled_below(&self) -> Option<(u32, u64, bool)> {
        self.journal.as_ref()?;
        Some((self.run_id?, self.ids.below(), self.run_end.is_some()))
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
            // The sign's posterior takes every valid chamber event, also those the estimate's
            // own prior cannot explain (an event of ḡ < 0 is impossible for every g of [g0/2, 2 g0]).
            match self.acc.add(&e) {
                Outcome::Rejected(r) => {
                    if r == Rejection::Impossible {
                        self.sign.add(&e);
                    }
                    refused.push((m, r))
                }
                Outcome::Used => {
                    self.sign.add(&e);
                }
                Outcome::Disk => {}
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

    /// Conflicts: second copies of an id with another content, plus the ids received at or
    /// beyond the end the source announced (folded in before the end arrived: two sources on
    /// one run id, or a run restarted shorter). Either way the estimate is not that of the run.
    pub fn n_conflicting(&self) -> u64 {
        self.n_conflicting + self.run_end.as_ref().map_or(0, |end| self.ids.seen_from(end.n_events))
    }

    /// Ids of the run never received: exact once the end of run is known (`0..n_events`),
    /// otherwise those below the largest id seen.
    pub fn n_missing(&self) -> u64 {
        match &self.run_end {
            Some(end) => self.ids.missing_below(end.n_events),
            None => self.ids.missing(),
        }
    }

    /// The source's end of run, once received.
    pub fn run_end(&self) -> Option<&RunInfo> {
        self.run_end.as_ref()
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
        let theirs = match Config::from_toml_str(&info.config_toml, gbar_core::config::Origin::Inline) {
            Ok(c) => c.run_toml_string(),
            Err(e) => {
                self.refused_runs.insert(info.run_id);
                return Received::RunInfo(Err(format!("run {}: its configuration is invalid: {e}", info.run_id)));
            }
        };
        if theirs != self.run_toml {
            self.refused_runs.insert(info.run_id);
            return Received::RunInfo(Err(format!(
                "run {}: the source's configuration differs from the estimator's (physics or [estimator]); its events are refused",
                info.run_id
            )));
        }
        self.run_id = Some(info.run_id);
        if info.ended {
            if info.interrupted {
                // A source stopped early may be restarted to finish the run (its events then
                // come again as duplicates, then the rest): the run stays open.
                return Received::RunInfo(Err(format!(
                    "run {}: its source was stopped after {} events; the run stays open (a restarted source can complete it)",
                    info.run_id, info.n_events
                )));
            }
            match &self.run_end {
                None => self.run_end = Some(info.clone()),
                Some(first) if first.n_events != info.n_events => {
                    return Received::RunInfo(Err(format!(
                        "run {}: a second end of run says {} events, the first said {}: the first is kept, and the run is flagged",
                        info.run_id, info.n_events, first.n_events
                    )));
                }
                Some(_) => {}
            }
        }
        Received::RunInfo(Ok(()))
    }

    /// [`Self::on_run_info`], opening the run's journal when it starts being followed.
    pub fn accept_run_info(&mut self, info: &RunInfo) -> Result<Received, JournalError> {
        let had_end = self.run_end.is_some();
        let r = self.on_run_info(info);
        self.open_journal()?;
        if !had_end && let (Some(end), Some(j)) = (&self.run_end, &mut self.journal) {
            j.append_run_end(end)?;
        }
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
        let beyond_end = self.run_end.as_ref().is_some_and(|end| m.event_id >= end.n_events);
        let out_of_range = beyond_end || m.event_id - m.event_id.min(self.ids.below()) > ID_WINDOW;
        if let Err(r) = self.acc.validate(&event) {
            // An invalid event of the followed run was received all the same: its id is not
            // missing (it is counted as refused).
            if self.run_id == Some(m.run_id) && !out_of_range {
                self.ids.insert(m.event_id, fingerprint(m));
            }
            return Ok(self.reject(r));
        }
        if out_of_range {
            return Ok(self.reject(Rejection::IdOutOfRange));
        }
        if self.run_id.is_none() {
            self.run_id = Some(m.run_id);
            self.open_journal()?;
        }
        match self.ids.insert(m.event_id, fingerprint(m)) {
            Seen::New => {}
            Seen::Duplicate => {
                self.n_duplicate += 1;
                return Ok(Received::Duplicate);
            }
            Seen::Conflict => {
                self.n_conflicting += 1;
                return Ok(Received::Conflict);
            }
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
        let c = self.acc.counts();
        // No information, no estimate (as for `gbar estimate`, Accumulator::has_information):
        // the uniform ℓ of an empty run would give the grid's centre and half its width as a
        // plausible-looking answer.
        let estimate = ell
            .as_ref()
            .filter(|_| self.acc.has_information())
            .map(|ell| estimate_from_normalised(grid, log_l, ell));
        let run_id = self.run_id.unwrap_or(0);
        let mut m = GravityEstimate::empty(stamp, run_id).with_estimate(estimate.as_ref());
        m.n_received = c.received + self.n_duplicate + self.n_conflicting;
        m.n_used = c.used;
        m.n_rejected = c.rejected();
        m.n_duplicate = self.n_duplicate;
        m.n_conflicting = self.n_conflicting();
        m.n_missing = self.n_missing();
        m.run_ended = self.run_end.is_some();
        m.n_run_events = self.run_end.as_ref().map_or(0, |e| e.n_events);
        m.truncated = estimate.as_ref().is_some_and(|e| e.truncated);
        m.p_g_negative = self.sign.probability_negative().unwrap_or(f64::NAN);
        m.sign_prior_limit_m_s2 = self.sign.limit_m_s2();
        if let Some(n) = self.acc.nuisance_summary() {
            m.nuisance_count = n.parameters.len() as u8;
            m.nuisance_at_prior_limit = n.at_prior_limit();
            m.nuisance_coarse = n.is_coarse();
            m.nuisance_ci68_width_ratio = estimate
                .as_ref()
                .and_then(|e| n.ci68_width_ratio(e))
                .unwrap_or(f64::NAN);
        }
        if let Some(t) = self.target {
            m.target_rel_precision = t.rel_precision;
            // Cut by the grid, σ is not the posterior's: no number to the target (NaN).
            if !m.truncated {
                m.events_to_target = gbar_core::shift::events_to_target(
                    t.rel_precision,
                    &t.spread,
                    m.n_used,
                    m.g_mean_m_s2,
                    m.g_std_m_s2,
                );
            }
        }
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

    /// What the estimator reports at its end (`gbar estimator --json`): the analysis of the
    /// events it used, as `gbar estimate --json` gives it, with the run's state. `truncated` is
    /// that of the last estimate message (false, not null, before an event is used).
    pub fn final_report(&self, mode: gbar_core::config::CurrentMode, stamp: Time) -> FinalReport {
        let m = self.estimate_msg(stamp);
        let state = m.state();
        let ids = IdCounts {
            n_duplicate: self.n_duplicate(),
            n_conflicting: self.n_conflicting(),
            n_missing: self.n_missing(),
        };
        let mut estimate = EstimateReport::new(&self.acc, self.acc.estimate().as_ref(), mode, ids);
        estimate.truncated = Some(m.truncated);
        FinalReport {
            estimate,
            run_id: self.run_id,
            run_ended: m.run_ended,
            n_run_events: m.run_ended.then_some(m.n_run_events),
            complete: state.is_complete(),
            run_state: state.label(),
        }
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
    /// A warning for the log: something the crew should look at (by default, a note).
    fn warning(&mut self, message: &str) {
        self.note(message)
    }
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
    let mut journaled = None;
    for n in state.take_notes() {
        hooks.note(&n);
    }
    while !stop.load(Ordering::Relaxed) {
        let mut timeout = IDLE_POLL;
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
            let now = state.journaled_below();
            if now != journaled
                && let Some((run, below, end)) = now
            {
                input.journaled(run, below, end)?;
                journaled = now;
            }
        }
        let queued = state.pending();
        for (m, r) in state.fold(FOLD_CHUNK) {
            hooks.received(&Incoming::Event(m), &Received::Rejected(r));
        }
        if state.pending() < queued {
            pending = true;
            // Folding (a re-grid can take seconds) is not idleness: the events that arrived
            // meanwhile are still to be taken.
            last_event = Instant::now();
        }
        // With a rate limit, an update that arrives too soon waits for the end of the interval
        // (the loop's timeout), so the last event of a burst is published at most 1/rate late.
        let due = match (min_interval, last_publish) {
            (Some(min), Some(last)) => last.elapsed() >= min,
            _ => true,
        };
        for s in sinks.iter_mut() {
            s.poll()?;
        }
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
            hooks.warning(&format!("the final estimate may not have reached every reader: {e}"));
        }
    }
    Ok(())
}

/// The longest the loop waits before looking at the transport and its sinks again: a reader
/// that joins a quiet run gets the latest estimate within this (see
/// [`super::EstimateSink::poll`]).
pub const IDLE_POLL: Duration = Duration::from_millis(50);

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
