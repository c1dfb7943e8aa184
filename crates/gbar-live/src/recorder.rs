//! The recorder node's loop, independent of the file format and the transport: everything a
//! live run publishes (events, run announcements and ends, likelihoods, estimates) is written to
//! a [`Recording`] in the order it arrives, each likelihood before its estimate, until a stop
//! request or a silence; per run it keeps the event ids written, so that the end says whether
//! the recording holds the whole run (`gbar source --replay` refuses one that does not).

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crate::estimator::{IdTracker, fingerprint};
use crate::msg::{AnnihilationEvent, GravityEstimate, Likelihood, RunInfo, now_ns};
use crate::{EstimateInput, EventInput, Incoming, TransportError};

/// Where a recorder writes (an MCAP file in `gbar record`). `log_time_ns` is the time of
/// reception, in ns since the Unix epoch.
pub trait Recording {
    type Error: std::error::Error + Send + Sync + 'static;
    fn event(&mut self, m: &AnnihilationEvent, log_time_ns: u64) -> Result<(), Self::Error>;
    fn run_info(&mut self, m: &RunInfo, log_time_ns: u64) -> Result<(), Self::Error>;
    fn likelihood(&mut self, m: &Likelihood, log_time_ns: u64) -> Result<(), Self::Error>;
    fn estimate(&mut self, m: &GravityEstimate, log_time_ns: u64) -> Result<(), Self::Error>;
}

/// Why the recorder stopped before its end.
#[derive(Debug, thiserror::Error)]
pub enum RecordError<E: std::error::Error + Send + Sync + 'static> {
    #[error(transparent)]
    Transport(#[from] TransportError),
    #[error("writing the recording: {0}")]
    Write(#[source] E),
}

/// What a recording holds of one run.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunRecorded {
    pub run_id: u32,
    /// Distinct event ids written.
    pub events: u64,
    /// The number of events the source said the run has, if its (uninterrupted) end was
    /// recorded.
    pub n_run_events: Option<u64>,
    /// Events below `n_run_events` not written (0 when the end is not known).
    pub missing: u64,
}

impl RunRecorded {
    /// Whether the recording holds the whole run: its end, and every event once.
    pub fn is_whole(&self) -> bool {
        self.n_run_events.is_some_and(|n| self.missing == 0 && self.events == n)
    }
}

/// Record until `stop` is set or nothing arrived for `exit_when_idle`. `malformed` is told of
/// each sample that could not be decoded (not recorded). Returns what was recorded of each run.
pub fn run<R: Recording>(
    events: &mut dyn EventInput,
    estimates: &mut dyn EstimateInput,
    out: &mut R,
    stop: &AtomicBool,
    exit_when_idle: Option<Duration>,
    malformed: &mut dyn FnMut(&str),
) -> Result<Vec<RunRecorded>, RecordError<R::Error>> {
    let now = || now_ns().max(0) as u64;
    let mut last = Instant::now();
    let mut batch = Vec::new();
    // Per run: the event ids recorded and the end of run.
    let mut runs: BTreeMap<u32, (IdTracker, Option<u64>)> = BTreeMap::new();
    while !stop.load(Ordering::Relaxed) && exit_when_idle.is_none_or(|i| last.elapsed() < i) {
        batch.clear();
        events.wait(Duration::from_millis(20), &mut batch)?;
        let mut any = !batch.is_empty();
        for m in &batch {
            match m {
                Incoming::Event(e) => {
                    runs.entry(e.run_id).or_default().0.insert(e.event_id, fingerprint(e));
                    out.event(e, now()).map_err(RecordError::Write)?
                }
                Incoming::RunInfo(i) => {
                    if i.ended && !i.interrupted {
                        runs.entry(i.run_id).or_default().1.get_or_insert(i.n_events);
                    }
                    out.run_info(i, now()).map_err(RecordError::Write)?
                }
                Incoming::Malformed { what } => malformed(what),
            }
        }
        let est = estimates.estimates(Duration::ZERO)?;
        // Each likelihood is published just before its estimate: write them in that order.
        for l in estimates.likelihoods()? {
            out.likelihood(&l, now()).map_err(RecordError::Write)?;
            any = true;
        }
        for e in &est {
            out.estimate(e, now()).map_err(RecordError::Write)?;
            any = true;
        }
        if any {
            last = Instant::now();
        }
    }
    Ok(runs
        .iter()
        .map(|(&run_id, (ids, end))| RunRecorded {
            run_id,
            events: ids.distinct(),
            n_run_events: *end,
            missing: end.map_or(0, |n| ids.missing_below(n)),
        })
        .collect())
}
