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
    /// How long the run is held at most for a reader of the events that died (until a restarted
    /// one replaces it) or an estimator that stops journaling (flow control, see
    /// [`EventSink::may_send`]); then the source goes on, and says that the events beyond the
    /// transport's history may be missing for that reader. Zero: never held.
    pub hold_timeout: Duration,
}

/// What the source published.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SourceSummary {
    pub events: u64,
    /// True when stopped (signal) before the end of the run.
    pub interrupted: bool,
    /// `(asked, connected)` when `wait_for_readers` timed out and the run was published to
    /// fewer readers of the events than asked for.
    pub short_of_readers: Option<(usize, usize)>,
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
struct Publisher<'s, 'l> {
    sinks: &'s mut [Box<dyn EventSink>],
    options: SourceOptions,
    start: Instant,
    next_id: u64,
    since_flush: u32,
    /// When the sinks were last asked for dead readers, and how many they had.
    readers_checked: Option<(Instant, usize)>,
    /// Since when the run is held (dead readers, or no credit), and why it was said.
    held: Option<Hold>,
    /// The hold timed out: events go on until the readers are well again.
    gave_up: bool,
    log: &'l mut dyn FnMut(String),
}

/// A hold of the run in progress.
struct Hold {
    since: Instant,
    /// The dead readers were reported (at once), the missing credit (after [`SLOW_ESTIMATOR`]).
    said_dead: bool,
    said_slow: bool,
}

/// Wake the readers at least every this many events when publishing as fast as possible.
const FLUSH_EVERY: u32 = 64;
/// How often the sinks are asked for readers that died ([`EventSink::dead_readers`]): what
/// is published meanwhile, at most this long times the rate, must fit in the history.
pub const DEAD_READER_CHECK: Duration = Duration::from_millis(10);
/// Waiting this long for the estimator's journal (flow control) is worth a line of the log;
/// shorter waits are the normal pace of an estimator slower than the source.
const SLOW_ESTIMATOR: Duration = Duration::from_secs(5);

impl Publisher<'_, '_> {
    /// Readers of the events that died and are not yet replaced, summed over the sinks (asked
    /// at most every [`DEAD_READER_CHECK`]).
    fn dead_readers(&mut self) -> usize {
        match self.readers_checked {
            Some((at, n)) if at.elapsed() < DEAD_READER_CHECK => n,
            _ => {
                let n = self.sinks.iter_mut().map(|s| s.dead_readers()).sum();
                self.readers_checked = Some((Instant::now(), n));
                n
            }
        }
    }

    /// Give up on the dead readers of every sink.
    fn release_dead_readers(&mut self) {
        for s in self.sinks.iter_mut() {
            s.release_dead_readers();
        }
        self.readers_checked = None;
    }

    /// Hold `m` while a reader of the events is dead and not yet replaced, or while an
    /// estimator has not journaled enough to take it (flow control), at most
    /// `hold_timeout` in a row; false if stopped meanwhile.
    fn hold(&mut self, m: &AnnihilationEvent, stop: &AtomicBool) -> bool {
        if self.options.hold_timeout.is_zero() {
            // Never held: a dead reader is given up at once (its full queue would block).
            let dead = self.dead_readers();
            if dead > 0 {
                (self.log)(format!(
                    "{dead} reader(s) of the events died before event {}; not held (--hold-timeout 0): \
                     they are given up",
                    m.event_id
                ));
                self.release_dead_readers();
            }
            return true;
        }
        loop {
            if stop.load(Ordering::Relaxed) {
                return false;
            }
            let dead = self.dead_readers();
            let sendable = self.sinks.iter_mut().all(|s| s.may_send(m));
            if dead == 0 && sendable {
                if let Some(h) = self.held.take()
                    && (h.said_dead || h.said_slow)
                {
                    (self.log)(format!(
                        "the readers are back after {:.1} s; the run goes on at event {}",
                        h.since.elapsed().as_secs_f64(),
                        m.event_id
                    ));
                }
                self.gave_up = false;
                return true;
            }
            if self.gave_up {
                return true;
            }
            let h = self.held.get_or_insert(Hold {
                since: Instant::now(),
                said_dead: false,
                said_slow: false,
            });
            let held = h.since.elapsed();
            let timeout = self.options.hold_timeout;
            let mut say = None;
            if dead > 0 && !h.said_dead {
                h.said_dead = true;
                say = Some(format!(
                    "{dead} reader(s) of the events died before event {}; holding the run up to {:.1} s for a \
                     reader to replace them (start the estimator, or the reader, again): what they had not taken \
                     waits in the history",
                    m.event_id,
                    timeout.as_secs_f64()
                ));
            } else if dead == 0 && !sendable && !h.said_slow && held >= SLOW_ESTIMATOR {
                h.said_slow = true;
                say = Some(format!(
                    "event {}: waiting for the estimator to journal what it has received (it is slow or \
                     starting), up to {:.1} s",
                    m.event_id,
                    timeout.as_secs_f64()
                ));
            }
            if let Some(line) = say {
                (self.log)(line);
            }
            if held >= timeout {
                if dead > 0 {
                    self.release_dead_readers();
                }
                let why = if dead > 0 {
                    format!("{dead} dead reader(s) of the events not replaced")
                } else {
                    "the estimator has not journaled what it was sent".to_string()
                };
                (self.log)(format!(
                    "held event {} for {:.1} s ({why}); going on: what is not in the transport's history may be \
                     missing for that reader, and a restarted estimator will say so",
                    m.event_id,
                    timeout.as_secs_f64(),
                ));
                self.held = None;
                self.gave_up = true;
                return true;
            }
            std::thread::sleep(Duration::from_millis(if dead > 0 { 10 } else { 1 }));
        }
    }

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
        let mut m = AnnihilationEvent::from_event(self.options.run_id, id, Time::now(), event);
        if !self.hold(&m, stop) {
            return Ok(false);
        }
        m.stamp = Time::now(); // after any hold
        for s in self.sinks.iter_mut() {
            match s.event(&m) {
                Ok(()) => {}
                // A signal that stops the source can break a send blocked on a full queue
                // (iceoryx2 then reports an internal error): the event may have reached some
                // readers, so it counts, and the run ends as interrupted.
                Err(e) => {
                    // The signal's handler sets the flag from its own thread, possibly just
                    // after the send has failed.
                    std::thread::sleep(Duration::from_millis(200));
                    if stop.load(Ordering::Relaxed) {
                        self.next_id += 1;
                        return Ok(false);
                    }
                    return Err(e);
                }
            }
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
    let mut short_of_readers = None;
    if let Some((n, timeout)) = options.wait_for_readers
        && !wait_for_readers(sinks, n, timeout, stop)
        && !stop.load(Ordering::Relaxed)
    {
        let connected = sinks.iter_mut().map(|s| s.readers()).sum::<usize>();
        log(format!(
            "{connected} of the {n} readers asked for connected after {:.1} s; publishing anyway",
            timeout.as_secs_f64()
        ));
        short_of_readers = Some((n, connected));
    }
    for s in sinks.iter_mut() {
        s.set_hold_timeout(options.hold_timeout);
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
        readers_checked: None,
        held: None,
        gave_up: false,
        log,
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
                        (p.log)(format!("event {} not published: {message}", p.next_id));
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
            (p.log)(format!(
                "{e}; the end of the run lets each reader tell what it is missing"
            ));
        }
    }
    Ok(SourceSummary {
        events,
        interrupted,
        short_of_readers,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::cell::RefCell;
    use std::rc::Rc;

    /// A sink whose only reader died (and is never replaced), or whose estimator never grants
    /// credit; `sent` records the ids it was sent.
    struct Stuck {
        dead: usize,
        credit: bool,
        sent: Rc<RefCell<Vec<u64>>>,
    }

    impl EventSink for Stuck {
        fn run_info(&mut self, _info: &RunInfo) -> Result<(), TransportError> {
            Ok(())
        }
        fn event(&mut self, event: &AnnihilationEvent) -> Result<(), TransportError> {
            self.sent.borrow_mut().push(event.event_id);
            Ok(())
        }
        fn flush(&mut self) -> Result<(), TransportError> {
            Ok(())
        }
        fn readers(&mut self) -> usize {
            1
        }
        fn dead_readers(&mut self) -> usize {
            self.dead
        }
        fn may_send(&mut self, _event: &AnnihilationEvent) -> bool {
            self.credit
        }
        fn finish(&mut self, _timeout: Duration) -> Result<(), TransportError> {
            Ok(())
        }
    }

    /// Run 20 atoms into a [`Stuck`] sink with a hold of 200 ms: (the log, the time taken).
    fn run_stuck(dead: usize, credit: bool) -> (Vec<String>, Duration) {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../launch_configs/paper-walls.toml");
        let config = Config::from_toml_str(
            &std::fs::read_to_string(path).unwrap(),
            gbar_core::config::Origin::Inline,
        )
        .unwrap();
        let sent = Rc::new(RefCell::new(Vec::new()));
        let mut sinks: Vec<Box<dyn EventSink>> = vec![Box::new(Stuck {
            dead,
            credit,
            sent: sent.clone(),
        })];
        let options = SourceOptions {
            run_id: 1,
            rate_hz: None,
            speed: None,
            wait_for_readers: None,
            finish_timeout: Duration::ZERO,
            hold_timeout: Duration::from_millis(200),
        };
        let mut log = Vec::new();
        let t0 = Instant::now();
        let summary = run(
            &config,
            EventStream::Simulate { seed: 1, atoms: 20 },
            &mut sinks,
            options,
            &AtomicBool::new(false),
            &mut |m| log.push(m),
        )
        .unwrap();
        let took = t0.elapsed();
        assert_eq!(summary.events, 20);
        assert_eq!(
            *sent.borrow(),
            (0..20).collect::<Vec<u64>>(),
            "every event sent, in order"
        );
        (log, took)
    }

    #[test]
    fn a_dead_reader_never_replaced_holds_the_run_once_for_the_hold_timeout_then_the_run_goes_on() {
        let (log, took) = run_stuck(1, true);
        assert!(
            log[0].starts_with("1 reader(s) of the events died before event 0"),
            "{log:?}"
        );
        assert!(
            log[1].starts_with("held event 0 for 0.2 s (1 dead reader(s)"),
            "{log:?}"
        );
        assert_eq!(log.len(), 2, "one hold, not one per event: {log:?}");
        assert!(
            took >= Duration::from_millis(200) && took < Duration::from_secs(5),
            "{took:?}"
        );
    }

    #[test]
    fn an_estimator_that_never_journals_holds_the_run_once_for_the_hold_timeout() {
        let (log, took) = run_stuck(0, false);
        assert!(
            log[0].starts_with("held event 0 for 0.2 s (the estimator has not journaled"),
            "{log:?}"
        );
        assert_eq!(log.len(), 1, "{log:?}");
        assert!(
            took >= Duration::from_millis(200) && took < Duration::from_secs(5),
            "{took:?}"
        );
    }
}
