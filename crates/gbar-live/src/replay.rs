//! The events of a replay (`gbar source --replay`): an MCAP recording or an event CSV, checked to
//! be one whole run before anything is published.
//!
//! A replay publishes its events numbered 0, 1, … in order, so the k-th event must carry the id
//! k: a file with a duplicated, missing or shifted id (or a refused row) would otherwise be
//! renumbered into a run that looks whole but is not the file's (`gbar estimate` on the file
//! would count the duplicate or the gap). A recording that holds only part of its run (started
//! late, stopped early) would replay as a smaller run that looks whole. Both are refused.
//! Reading the files' bytes is the adapters' work (the MCAP reader in the transport layer).

use std::io::BufRead;
use std::time::Duration;

use gbar_core::csv::EventReader;
use gbar_core::event::Event;

use crate::msg::{AnnihilationEvent, RunInfo};
use crate::source::EventStream;

/// Why a file is not replayed; each message names the file and where in it.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error("{name}: event {event_id} has an unknown surface code {code}: not replayed")]
    UnknownSurface { name: String, event_id: u64, code: u8 },
    #[error(
        "{name}: {at} has event_id {id} where the replay needs {expected} (events numbered 0, 1, … in order, \
         each once): not replayed"
    )]
    OutOfOrder {
        name: String,
        /// "message k" of a recording, "line k" of a CSV.
        at: String,
        id: u64,
        expected: u64,
    },
    #[error(
        "{name}: the recording holds {held} events of run {run_id}, whose source ended it after {n_events}: \
         an incomplete recording is not replayed (it would pass for a whole, smaller run)"
    )]
    Incomplete {
        name: String,
        held: u64,
        run_id: u32,
        n_events: u64,
    },
    /// The CSV's header or a row is refused (the reader's message).
    #[error("{name}: {message}")]
    Csv { name: String, message: String },
}

/// The events of a replay in order, each with its time since the first when recorded.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Replay {
    pub events: Vec<(Event, Option<Duration>)>,
}

impl Replay {
    /// The source's stream of these events.
    pub fn into_stream<'a>(self) -> EventStream<'a> {
        EventStream::Replay(Box::new(self.events.into_iter().map(Ok)))
    }

    /// The events of a recording (`name` is how errors name it): `events` as (log time ns,
    /// message) in log order, and the run's announcements, whose end (if any, and not an
    /// interruption) says how many events the run had.
    pub fn from_recording(
        name: &str,
        events: &[(u64, AnnihilationEvent)],
        run_infos: &[RunInfo],
    ) -> Result<Replay, ReplayError> {
        let first = events.first().map_or(0, |(t, _)| *t);
        let mut out = Vec::with_capacity(events.len());
        for (k, (t, m)) in events.iter().enumerate() {
            let e = m.to_event().ok_or_else(|| ReplayError::UnknownSurface {
                name: name.to_string(),
                event_id: m.event_id,
                code: m.surface,
            })?;
            check_id(name, || format!("message {k}"), k as u64, m.event_id)?;
            out.push((e, Some(Duration::from_nanos(t.saturating_sub(first)))));
        }
        if let Some(end) = run_infos.iter().find(|i| i.ended && !i.interrupted)
            && end.n_events != out.len() as u64
        {
            return Err(ReplayError::Incomplete {
                name: name.to_string(),
                held: out.len() as u64,
                run_id: end.run_id,
                n_events: end.n_events,
            });
        }
        Ok(Replay { events: out })
    }

    /// The events of an event CSV (no recorded times: the source paces them by its rate).
    pub fn from_csv(name: &str, reader: impl BufRead) -> Result<Replay, ReplayError> {
        let csv = |message: String| ReplayError::Csv {
            name: name.to_string(),
            message,
        };
        let rows = EventReader::new(reader).map_err(|e| csv(e.to_string()))?;
        let mut out = Vec::new();
        for (k, row) in rows.enumerate() {
            let (line, e) = row.map_err(|e| csv(format!("{e}: not replayed")))?;
            check_id(name, || format!("line {line}"), k as u64, e.event_id)?;
            out.push((e, None));
        }
        Ok(Replay { events: out })
    }
}

fn check_id(name: &str, at: impl FnOnce() -> String, expected: u64, id: u64) -> Result<(), ReplayError> {
    if id == expected {
        Ok(())
    } else {
        Err(ReplayError::OutOfOrder {
            name: name.to_string(),
            at: at(),
            id,
            expected,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const CSV_HEADER: &str = "event_id,x_m,y_m,z_m,t_s,surface\n";

    #[test]
    fn a_csv_with_a_gap_in_its_ids_is_refused_at_the_line_of_the_gap() {
        let text = format!("{CSV_HEADER}0,0,0.25,0.1,0.2,wall\n2,0,0.25,0.1,0.2,wall\n");
        let err = Replay::from_csv("f.csv", text.as_bytes()).unwrap_err().to_string();
        assert!(
            err.starts_with("f.csv: line 3 has event_id 2 where the replay needs 1"),
            "{err}"
        );
    }

    #[test]
    fn a_whole_csv_replays_every_event_in_order() {
        let text = format!("{CSV_HEADER}0,0,0.25,0.1,0.2,wall\n1,0,0.25,-0.1,0.3,wall\n");
        let r = Replay::from_csv("f.csv", text.as_bytes()).unwrap();
        assert_eq!(r.events.len(), 2);
        assert_eq!(r.events[1].0.event_id, 1);
        assert!(r.events.iter().all(|(_, t)| t.is_none()));
    }
}
