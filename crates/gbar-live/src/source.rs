//! The source node's loop: announce the run, then publish each event in order, numbered
//! consecutively from 0, at a fixed rate or as fast as the readers take them.
//!
//! A simulated run publishes exactly the events `gbar simulate` writes for the same seed and
//! number of atoms (disk events included), in the same order: both come from
//! [`Simulator::run_ordered`].

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crate::msg::{AnnihilationEvent, RunInfo, Time};
use gbar_core::config::Config;
use gbar_core::event::Event;
use gbar_core::simulate::Simulator;

use super::{EventSink, TransportError};

/// How the source runs.
#[derive(Debug, Clone, Copy)]
pub struct SourceOptions {
    pub run_id: u32,
    /// Events per second (None: as fast as the readers take them).
    pub rate_hz: Option<f64>,
    /// Replay with the recorded spacing divided by this factor (None: not by recorded times).
    pub speed: Option<f64>,
    /// Before publishing, wait until this many readers of the events are connected (summed over
    /// the transports), for at most the given time (then publish anyway).
    pub wait_for_readers: Option<(usize, Duration)>,
    /// After the last event, how long to wait at most for the readers to hold everything.
    pub finish_timeout: Duration,
}

/// What the source published.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SourceSummary {
    pub events: u64,
    /// True when stopped (signal) before the end of the run.
    pub interrupted: bool,
}

/// Why the source stopped early.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    #[error(transparent)]
    Transport(#[from] TransportError),
    #[error("{0}")]
    Input(String),
}

/// One replayed event with its time since the first (if recorded), or why it cannot be sent.
pub type ReplayItem = Result<(Event, Option<Duration>), String>;

/// The events of a run, in order.
pub enum EventStream<'a> {
    /// Simulate `atoms` atoms from `seed`.
    Simulate { seed: u64, atoms: u64 },
    /// Replay events (from a CSV file or a recording), each with its time since the first one
    /// when known: `Err` items are reported through the log and leave a gap in the event ids.
    Replay(Box<dyn Iterator<Item = ReplayItem> + 'a>),
}

/// Publishes events on every sink with pacing and batching of wake-ups.
struct Publisher<'s> {
    sinks: &'s mut [Box<dyn EventSink>],
    options: SourceOptions,
    start: Instant,
    next_id: u64,
    since_flush: u32,
}

/// Wake the readers at least every this many events when publishing as fast as possible.
const FLUSH_EVERY: u32 = 64;

impl Publisher<'_> {
    fn publish(
        &mut self,
        event: Option<&Event>,
        at: Option<Duration>,
        stop: &AtomicBool,
    ) -> Result<bool, TransportError> {
        // The id is taken only once the event is published (or skipped): a stopped source's
        // end of run then counts exactly the events it published.
        let id = self.next_id;
        let Some(event) = event else {
            self.next_id += 1;
            return Ok(true);
        };
        let due_s = match (self.options.speed, at, self.options.rate_hz) {
            (Some(speed), Some(t), _) => Some(t.as_secs_f64() / speed),
            (_, _, Some(rate)) => Some(id as f64 / rate),
            _ => None,
        };
        // Checked: a due time no Instant can hold (the CLI bounds rate and speed, so only
        // after ~10^11 years) is never reached, and the event waits until stopped.
        let due = due_s.map(|s| {
            Duration::try_from_secs_f64(s)
                .ok()
                .and_then(|d| self.start.checked_add(d))
        });
        if let Some(due) = due {
            loop {
                if stop.load(Ordering::Relaxed) {
                    return Ok(false);
                }
                let now = Instant::now();
                let left = match due {
                    Some(due) if now >= due => break,
                    Some(due) => due - now,
                    None => Duration::MAX,
                };
                std::thread::sleep(left.min(Duration::from_millis(50)));
            }
        } else if stop.load(Ordering::Relaxed) {
            return Ok(false);
        }
        let m = AnnihilationEvent::from_event(self.options.run_id, id, Time::now(), event);
        for s in self.sinks.iter_mut() {
            s.event(&m)?;
        }
        self.next_id += 1;
        self.since_flush += 1;
        if due.is_some() || self.since_flush >= FLUSH_EVERY {
            self.flush()?;
        }
        Ok(true)
    }

    fn flush(&mut self) -> Result<(), TransportError> {
        self.since_flush = 0;
        for s in self.sinks.iter_mut() {
            s.flush()?;
        }
        Ok(())
    }
}

/// Wait until the sinks have `n` readers of the events in all (summed over the transports), at
/// most `timeout`; true if they do.
pub fn wait_for_readers(sinks: &mut [Box<dyn EventSink>], n: usize, timeout: Duration, stop: &AtomicBool) -> bool {
    let deadline = Instant::now() + timeout;
    loop {
        if sinks.iter_mut().map(|s| s.readers()).sum::<usize>() >= n {
            return true;
        }
        if Instant::now() >= deadline || stop.load(Ordering::Relaxed) {
            return false;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Run the source: RunInfo first, then the events; `log` receives warnings (skipped records).
pub fn run(
    config: &Config,
    stream: EventStream<'_>,
    sinks: &mut [Box<dyn EventSink>],
    options: SourceOptions,
    stop: &AtomicBool,
    log: &mut dyn FnMut(String),
) -> Result<SourceSummary, SourceError> {
    if let Some((n, timeout)) = options.wait_for_readers
        && !wait_for_readers(sinks, n, timeout, stop)
    {
        log(format!(
            "fewer than {n} readers connected after {:.1} s; publishing anyway",
            timeout.as_secs_f64()
        ));
    }
    let info = RunInfo::start(Time::now(), options.run_id, config.to_toml_string());
    for s in sinks.iter_mut() {
        s.run_info(&info)?;
    }
    let mut p = Publisher {
        sinks,
        options,
        start: Instant::now(),
        next_id: 0,
        since_flush: 0,
    };
    let mut interrupted = false;
    match stream {
        EventStream::Simulate { seed, atoms } => {
            let sim = Simulator::from_config(config);
            let r = sim.run_ordered(
                seed,
                atoms,
                |events| events.iter().map(|e| e.event).collect::<Vec<Event>>(),
                |events, _| {
                    for e in &events {
                        if !p.publish(Some(e), None, stop).map_err(Some)? {
                            return Err(None::<TransportError>);
                        }
                    }
                    Ok(())
                },
            );
            match r {
                Ok(_) => {}
                Err(None) => interrupted = true,
                Err(Some(e)) => return Err(e.into()),
            }
        }
        EventStream::Replay(rows) => {
            for row in rows {
                match row {
                    Ok((e, at)) => {
                        if !p.publish(Some(&e), at, stop)? {
                            interrupted = true;
                            break;
                        }
                    }
                    Err(message) => {
                        log(format!("event {} not published: {message}", p.next_id));
                        p.publish(None, None, stop)?;
                    }
                }
            }
        }
    }
    p.flush()?;
    let events = p.next_id;
    // The end of the run, after its last event: readers learn how many events it has, so a
    // lost tail shows as missing instead of passing for the end of the run.
    let end = info.end(Time::now(), events, interrupted);
    for s in p.sinks.iter_mut() {
        s.run_info(&end)?;
        s.flush()?;
    }
    // Not every reader acknowledging in time is reported, not fatal: the run is published and
    // its end says how many events it has, so each reader can tell whether it got them all (a
    // reader that died keeps counting over DDS until its lease expires).
    for s in p.sinks.iter_mut() {
        if let Err(e) = s.finish(options.finish_timeout) {
            log(format!(
                "{e}; the end of the run lets each reader tell what it is missing"
            ));
        }
    }
    Ok(SourceSummary { events, interrupted })
}
