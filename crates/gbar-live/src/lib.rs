//! The live nodes, independent of any transport: the source (events of a simulation or a
//! recording, in order, at a rate) and the estimator (a running likelihood updated per event,
//! exactly-once per `(run_id, event_id)`). The transports (the `gbar-transport` crate) implement the
//! traits below; the binary wires them together.

pub mod estimator;
pub mod journal;
pub mod monitor;
pub mod msg;
pub mod names;
pub mod recorder;
pub mod replay;
pub mod source;
pub mod type_hash;

use std::fmt;
use std::str::FromStr;
use std::time::Duration;

use crate::msg::{AnnihilationEvent, GravityEstimate, Likelihood, RunInfo};

/// Why a transport call failed, with what was being done.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// A call of the transport library failed; `library` holds its error.
    #[error("{transport}: {what}: {library}")]
    Library {
        /// `iceoryx2` or `ROS 2`.
        transport: &'static str,
        /// What was being done, e.g. `publishing on gbar/events`.
        what: String,
        library: LibraryError,
    },
    /// The transport works but gbar refuses to go on: a setting it cannot use, a second
    /// estimator on the same channels, a reader that never acknowledged; `message` says what to
    /// do.
    #[error("{transport}: {what}: {message}")]
    Refused {
        transport: &'static str,
        what: String,
        message: String,
    },
}

/// The error of a transport library call. It shows as the library's own name for it (its
/// `Debug` form, e.g. iceoryx2's `ExceedsMaxSupportedPublishers`, which users search for), and
/// keeps the error itself ([`LibraryError::error`]). It is part of the message, not a
/// `source()`: error printers that follow the chain (anyhow's `{:#}`, as `gbar` prints) would
/// otherwise print the library's error twice, once by name and once by its own text.
#[derive(Debug)]
pub struct LibraryError {
    name: String,
    error: Box<dyn std::error::Error + Send + Sync + 'static>,
}

impl LibraryError {
    /// The library's error.
    pub fn error(&self) -> &(dyn std::error::Error + Send + Sync + 'static) {
        &*self.error
    }
}

impl fmt::Display for LibraryError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.name)
    }
}

impl std::error::Error for LibraryError {}

impl TransportError {
    /// A failed library call: the library's error is kept (`library`).
    pub fn library(
        transport: &'static str,
        what: impl Into<String>,
        error: impl std::error::Error + Send + Sync + 'static,
    ) -> Self {
        TransportError::Library {
            transport,
            what: what.into(),
            library: LibraryError {
                name: format!("{error:?}"),
                error: Box::new(error),
            },
        }
    }

    /// A refusal with its explanation.
    pub fn new(transport: &'static str, what: impl Into<String>, message: impl std::fmt::Display) -> Self {
        TransportError::Refused {
            transport,
            what: what.into(),
            message: message.to_string(),
        }
    }
}

/// Where a source publishes.
pub trait EventSink {
    /// Announce the run (before its first event) or end it (`info.ended`, after its last
    /// event). A transport delivers the end after every event published before it.
    fn run_info(&mut self, info: &RunInfo) -> Result<(), TransportError>;
    /// Publish one event. May block while the readers are full (backpressure), never drops.
    fn event(&mut self, event: &AnnihilationEvent) -> Result<(), TransportError>;
    /// Wake the readers for what was published (called after each burst).
    fn flush(&mut self) -> Result<(), TransportError>;
    /// Number of readers of the events currently connected.
    fn readers(&mut self) -> usize;
    /// Readers of the events that died without closing and that no live reader has replaced
    /// yet. Where what a dead reader had not taken survives only in the transport's history
    /// (iceoryx2: the last `EVENTS_HISTORY` events, handed to the reader that replaces it),
    /// the source holds the run until they are replaced, so that nothing is lost meanwhile.
    fn dead_readers(&mut self) -> usize {
        0
    }
    /// Give up on the [`Self::dead_readers`]: the source goes on without them.
    fn release_dead_readers(&mut self) {}
    /// The source's hold timeout: no send blocks longer on one reader's full queue.
    fn set_hold_timeout(&mut self, _hold: Duration) {}
    /// Whether `event` may be sent now (flow control). Where a restarted estimator recovers
    /// what it had not journaled from the transport's history (iceoryx2), the source stays
    /// within that history of what the estimator has journaled; the source retries later.
    fn may_send(&mut self, _event: &AnnihilationEvent) -> bool {
        true
    }
    /// Before exiting: wait (at most `timeout`) until the readers hold everything published.
    fn finish(&mut self, timeout: Duration) -> Result<(), TransportError>;
}

/// What an estimator receives.
#[derive(Debug, Clone, PartialEq)]
pub enum Incoming {
    Event(AnnihilationEvent),
    RunInfo(RunInfo),
    /// A sample that could not be decoded (wrong length, garbage from a foreign writer).
    Malformed {
        what: String,
    },
}

/// Where an estimator reads.
pub trait EventInput {
    /// Append what has arrived to `out`, waiting at most `timeout` for the first item.
    fn wait(&mut self, timeout: Duration, out: &mut Vec<Incoming>) -> Result<(), TransportError>;
    /// How many received items the estimator may hold before it stops taking more: small where
    /// the transport pushes back on the source (iceoryx2), large where it cannot (DDS keep-last
    /// history, which would overflow).
    fn max_queued(&self) -> usize {
        estimator::QUEUE_CAP
    }
    /// The estimator's journal holds every event of run `run_id` below `below`, and the end of
    /// the run if `end`: tell the source, where it uses that for flow control (see
    /// [`EventSink::may_send`]) and to stay until the run is journaled whole.
    fn journaled(&mut self, _run_id: u32, _below: u64, _end: bool) -> Result<(), TransportError> {
        Ok(())
    }
}

/// Where an estimator publishes.
pub trait EstimateSink {
    fn publish(&mut self, estimate: &GravityEstimate, likelihood: &Likelihood) -> Result<(), TransportError>;
    /// Called at least every [`estimator::IDLE_POLL`] while the estimator waits: hand the
    /// latest estimate to readers that joined since (iceoryx2 delivers its history to a new
    /// subscriber only when the publisher updates its connections).
    fn poll(&mut self) -> Result<(), TransportError> {
        Ok(())
    }
    /// Before exiting: wait (at most `timeout`) until the readers hold the last estimate, so a
    /// reader that joined late or lost a datagram still gets the final state.
    fn finish(&mut self, _timeout: Duration) -> Result<(), TransportError> {
        Ok(())
    }
}

/// Where a reader of the estimator's output (echo, monitor, recorder) reads.
pub trait EstimateInput {
    /// Wait at most `timeout` for new estimates; those received, oldest first.
    fn estimates(&mut self, timeout: Duration) -> Result<Vec<GravityEstimate>, TransportError>;
    /// The likelihoods received since the last call, oldest first, without waiting (each is
    /// published just before its estimate).
    fn likelihoods(&mut self) -> Result<Vec<Likelihood>, TransportError>;
    /// How many estimators publish now (None where the transport cannot tell). An estimator
    /// that died without closing its ports stops counting once the transport notices: at the
    /// next call for iceoryx2 (dead nodes are cleaned up), after the DDS lease for ROS 2.
    fn publishers(&mut self) -> Option<usize> {
        None
    }
}

/// A transport of the live nodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Transport {
    /// iceoryx2 shared memory (this machine).
    Iox2,
    /// ROS 2 topics over DDS.
    Ros2,
}

impl Transport {
    pub fn as_str(self) -> &'static str {
        match self {
            Transport::Iox2 => "iox2",
            Transport::Ros2 => "ros2",
        }
    }
}

impl fmt::Display for Transport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Transport {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "iox2" => Ok(Transport::Iox2),
            "ros2" => Ok(Transport::Ros2),
            _ => Err(format!("unknown transport `{s}`, expected iox2 or ros2")),
        }
    }
}

/// Parse a comma-separated list such as `iox2,ros2` (no repeats, at least one).
pub fn transport_list(s: &str) -> Result<Vec<Transport>, String> {
    let mut out: Vec<Transport> = Vec::new();
    for part in s.split(',') {
        let t: Transport = part.trim().parse()?;
        if out.contains(&t) {
            return Err(format!("transport `{t}` given twice in `{s}`"));
        }
        out.push(t);
    }
    Ok(out)
}
