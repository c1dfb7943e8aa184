//! Event CSV files: `event_id,x_m,y_m,z_m,t_s,surface,tof_s,reflections`.
//!
//! Floats are written in the shortest form that reads back to the same bits (zmij, a Schubfach-based formatter), so a CSV
//! round trip is lossless and two runs with the same seed give byte-identical files. The reader
//! needs only the detector columns `event_id,x_m,y_m,z_m,t_s,surface` (in any order); any other
//! column (the simulation truth `tof_s`, `reflections`, or a detector's own) is ignored.
//!
//! The reader takes a UTF-8 byte-order mark before the header (as spreadsheets write it), refuses
//! a row that is not UTF-8 with its line number and reads on, and quotes at most
//! [`crate::text::EXCERPT_CHARS`] characters of a bad field in its messages.

use std::io::{BufRead, Write};

use crate::event::{Event, SimEvent, Surface};
use crate::physics::geometry::Vec3;
use crate::simulate::{Simulator, Summary};
use crate::text::excerpt;

/// The header line written by `gbar simulate`.
pub const HEADER: &str = "event_id,x_m,y_m,z_m,t_s,surface,tof_s,reflections";

/// The columns a reader needs.
pub const REQUIRED_COLUMNS: [&str; 6] = ["event_id", "x_m", "y_m", "z_m", "t_s", "surface"];

/// Append the CSV rows of `events` to `out` (no header).
pub fn format_rows(events: &[SimEvent], out: &mut Vec<u8>) {
    let mut f = zmij::Buffer::new();
    let mut i = itoa::Buffer::new();
    for e in events {
        let ev = &e.event;
        out.extend_from_slice(i.format(ev.event_id).as_bytes());
        for x in [ev.position_m.x, ev.position_m.y, ev.position_m.z, ev.t_s] {
            out.push(b',');
            out.extend_from_slice(f.format(x).as_bytes());
        }
        out.push(b',');
        out.extend_from_slice(ev.surface.as_str().as_bytes());
        out.push(b',');
        out.extend_from_slice(f.format(e.tof_s).as_bytes());
        out.push(b',');
        out.extend_from_slice(i.format(e.reflections as u64).as_bytes());
        out.push(b'\n');
    }
}

/// Simulate `atoms` atoms of the run `seed` and write them as CSV (header first) to `w`, in atom
/// order, formatting in parallel; `progress` is called with the number of atoms done per chunk.
pub fn write_simulation<W: Write>(
    sim: &Simulator,
    seed: u64,
    atoms: u64,
    w: &mut W,
    mut progress: impl FnMut(u64),
) -> std::io::Result<Summary> {
    writeln!(w, "{HEADER}")?;
    // A detector that misses atoms numbers the events it reports: the rows are then renumbered
    // 0, 1, 2, … in order (as the live source numbers what it publishes), which needs the count
    // of the chunks before, so they are formatted in order. Otherwise `event_id` is the atom's
    // index, already consecutive, and chunks are formatted in parallel.
    let renumber = sim.model.detector.has_efficiencies();
    let mut next_id = 0u64;
    sim.run_ordered(
        seed,
        atoms,
        |events| {
            if renumber {
                return (Vec::new(), events.to_vec());
            }
            let mut buf = Vec::with_capacity(events.len() * 110);
            format_rows(events, &mut buf);
            (buf, Vec::new())
        },
        |(mut buf, mut events), s| {
            if renumber {
                for e in &mut events {
                    e.event.event_id = next_id;
                    next_id += 1;
                }
                format_rows(&events, &mut buf);
            }
            w.write_all(&buf)?;
            progress(s.atoms);
            Ok(())
        },
    )
}

/// Write a header and `events` to `w`.
pub fn write_events<W: Write>(w: &mut W, events: &[SimEvent]) -> std::io::Result<()> {
    writeln!(w, "{HEADER}")?;
    let mut buf = Vec::with_capacity(events.len() * 100);
    format_rows(events, &mut buf);
    w.write_all(&buf)
}

/// Why a CSV file or row was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CsvError {
    #[error("line {line}: cannot read: {message}")]
    Io { line: u64, message: String },
    #[error("line 1: the header lacks the column `{column}` (it needs {needed})", needed = REQUIRED_COLUMNS.join(","))]
    MissingColumn { column: &'static str },
    #[error("the file is empty: expected a header line")]
    Empty,
    #[error("line {line}: expected {expected} fields, found {found}")]
    FieldCount { line: u64, expected: usize, found: usize },
    /// `byte`: 1-based position in the line of the first byte that is not UTF-8.
    #[error("line {line}: not UTF-8 text (byte {byte} of the line)")]
    NotUtf8 { line: u64, byte: usize },
    #[error("line {line}: column `{column}`: cannot parse `{}` as {kind}", excerpt(value))]
    BadValue {
        line: u64,
        column: &'static str,
        value: String,
        kind: &'static str,
    },
    #[error("line {line}: column `surface`: {source}")]
    BadSurface {
        line: u64,
        #[source]
        source: crate::event::UnknownSurface,
    },
}

impl CsvError {
    /// 1-based line number of the offending row, if the error concerns one row.
    pub fn line(&self) -> Option<u64> {
        match self {
            CsvError::Io { line, .. }
            | CsvError::FieldCount { line, .. }
            | CsvError::NotUtf8 { line, .. }
            | CsvError::BadValue { line, .. }
            | CsvError::BadSurface { line, .. } => Some(*line),
            CsvError::MissingColumn { .. } => Some(1),
            CsvError::Empty => None,
        }
    }

    /// Whether the error concerns one row (the rest of the file can still be read).
    pub fn is_row_error(&self) -> bool {
        matches!(
            self,
            CsvError::FieldCount { .. }
                | CsvError::NotUtf8 { .. }
                | CsvError::BadValue { .. }
                | CsvError::BadSurface { .. }
        )
    }
}

/// The UTF-8 encoding of U+FEFF, the byte-order mark some programs write first.
const BYTE_ORDER_MARK: &[u8] = b"\xEF\xBB\xBF";

/// Reads events row by row: `Ok(event)` or a row error (with its line number); a bad header or
/// an I/O error ends the iteration.
pub struct EventReader<R> {
    reader: R,
    /// The bytes of the current line.
    buf: Vec<u8>,
    columns: [usize; 6],
    n_fields: usize,
    line: u64,
    done: bool,
}

/// Read one line into `buf` (cleared first) without its `\n` or `\r\n`; false at the end.
fn read_line<R: BufRead>(reader: &mut R, buf: &mut Vec<u8>) -> std::io::Result<bool> {
    buf.clear();
    if reader.read_until(b'\n', buf)? == 0 {
        return Ok(false);
    }
    if buf.last() == Some(&b'\n') {
        buf.pop();
    }
    if buf.last() == Some(&b'\r') {
        buf.pop();
    }
    Ok(true)
}

/// The line as text, or where it stops being UTF-8.
fn utf8(buf: &[u8], line: u64) -> Result<&str, CsvError> {
    std::str::from_utf8(buf).map_err(|e| CsvError::NotUtf8 {
        line,
        byte: e.valid_up_to() + 1,
    })
}

impl<R: BufRead> EventReader<R> {
    /// Read the header of `reader` (after a byte-order mark, if any).
    pub fn new(mut reader: R) -> Result<Self, CsvError> {
        let mut buf = Vec::new();
        match read_line(&mut reader, &mut buf) {
            Ok(false) => return Err(CsvError::Empty),
            Err(e) => {
                return Err(CsvError::Io {
                    line: 1,
                    message: e.to_string(),
                });
            }
            Ok(true) => {}
        }
        let header = utf8(buf.strip_prefix(BYTE_ORDER_MARK).unwrap_or(&buf), 1)?;
        let names: Vec<&str> = header.split(',').map(str::trim).collect();
        let mut columns = [0usize; 6];
        for (k, want) in REQUIRED_COLUMNS.iter().enumerate() {
            columns[k] = names
                .iter()
                .position(|n| n == want)
                .ok_or(CsvError::MissingColumn { column: want })?;
        }
        let n_fields = names.len();
        Ok(EventReader {
            reader,
            buf,
            columns,
            n_fields,
            line: 1,
            done: false,
        })
    }

    fn parse_row(&self, row: &str) -> Result<Event, CsvError> {
        let line = self.line;
        let fields: Vec<&str> = row.split(',').map(str::trim).collect();
        if fields.len() != self.n_fields {
            return Err(CsvError::FieldCount {
                line,
                expected: self.n_fields,
                found: fields.len(),
            });
        }
        let f = |k: usize| -> Result<f64, CsvError> {
            let s = fields[self.columns[k]];
            s.parse::<f64>().map_err(|_| CsvError::BadValue {
                line,
                column: REQUIRED_COLUMNS[k],
                value: s.to_string(),
                kind: "a number",
            })
        };
        let id_s = fields[self.columns[0]];
        let event_id = id_s.parse::<u64>().map_err(|_| CsvError::BadValue {
            line,
            column: "event_id",
            value: id_s.to_string(),
            kind: "an unsigned integer",
        })?;
        let position_m = Vec3::new(f(1)?, f(2)?, f(3)?);
        let t_s = f(4)?;
        let surface: Surface = fields[self.columns[5]]
            .parse()
            .map_err(|source| CsvError::BadSurface { line, source })?;
        Ok(Event {
            event_id,
            position_m,
            t_s,
            surface,
        })
    }
}

impl<R: BufRead> Iterator for EventReader<R> {
    /// `(line number, event or row error)`.
    type Item = Result<(u64, Event), CsvError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.done {
            return None;
        }
        loop {
            let mut buf = std::mem::take(&mut self.buf);
            let more = read_line(&mut self.reader, &mut buf);
            self.line += 1;
            let item = match more {
                Ok(false) => None,
                Err(e) => {
                    self.done = true;
                    Some(Err(CsvError::Io {
                        line: self.line,
                        message: e.to_string(),
                    }))
                }
                Ok(true) => match utf8(&buf, self.line) {
                    Err(e) => Some(Err(e)),
                    Ok(row) if row.trim().is_empty() => {
                        self.buf = buf;
                        continue;
                    }
                    Ok(row) => Some(self.parse_row(row).map(|e| (self.line, e))),
                },
            };
            self.buf = buf;
            return item;
        }
    }
}
