//! The estimator's run journal: every accepted event is appended, before it is folded in, to
//! an append-only file per run (`DIR/run-<run_id>.gbarj`). A restarted estimator replays it
//! and carries on; events that arrive again are then duplicates. A record torn by a crash in
//! the middle of a write is detected (length and CRC-32) and dropped with a warning; everything
//! before it is kept, and the file is cut back to its last good record so appends continue.
//!
//! Format (little-endian): a 16-byte header `GBARJNL1`, u32 record size (64), u32 zero; then
//! 64-byte records: u32 payload length (56), the 56-byte payload in the layout of the
//! shared-memory `gbar::AnnihilationEvent` (stamp_ns i64, run_id u32, surface u8, 3 zero
//! bytes, event_id u64, x_m, y_m, z_m, t_s f64), u32 CRC-32 (IEEE) of the payload.

use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use crate::msg::{AnnihilationEvent, Time};

pub const MAGIC: &[u8; 8] = b"GBARJNL1";
pub const HEADER_BYTES: usize = 16;
pub const PAYLOAD_BYTES: usize = 56;
pub const RECORD_BYTES: usize = 4 + PAYLOAD_BYTES + 4;

/// When the journal is forced to disk. Every record is written to the operating system at once
/// (a killed process loses nothing); this decides what survives a power cut.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Fsync {
    /// fdatasync after every event (the default: an estimate never shows an event that is not
    /// on disk).
    #[default]
    Event,
    /// fdatasync once per burst, before the estimate that includes it is published.
    Burst,
    /// Leave it to the operating system.
    Never,
}

impl std::str::FromStr for Fsync {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "event" => Ok(Fsync::Event),
            "burst" => Ok(Fsync::Burst),
            "never" => Ok(Fsync::Never),
            _ => Err(format!("unknown fsync policy `{s}`, expected event, burst or never")),
        }
    }
}

impl std::fmt::Display for Fsync {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Fsync::Event => "event",
            Fsync::Burst => "burst",
            Fsync::Never => "never",
        })
    }
}

/// A journal error, with the file.
#[derive(Debug, thiserror::Error)]
pub enum JournalError {
    #[error("journal {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("journal {path}: not a gbar journal ({why})")]
    Foreign { path: PathBuf, why: String },
}

/// What opening a journal found.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Recovery {
    /// The events of the journal, in order.
    pub events: Vec<AnnihilationEvent>,
    /// Bytes dropped at the end (a torn or corrupt record and what followed it).
    pub dropped_bytes: u64,
}

/// An open journal, appending.
#[derive(Debug)]
pub struct Journal {
    file: File,
    path: PathBuf,
    fsync: Fsync,
    unsynced: bool,
}

/// The journal file of a run.
pub fn path_of(dir: &Path, run_id: u32) -> PathBuf {
    dir.join(format!("run-{run_id}.gbarj"))
}

/// Encode one record.
pub fn encode(e: &AnnihilationEvent) -> [u8; RECORD_BYTES] {
    let mut r = [0u8; RECORD_BYTES];
    r[0..4].copy_from_slice(&(PAYLOAD_BYTES as u32).to_le_bytes());
    let p = &mut r[4..4 + PAYLOAD_BYTES];
    p[0..8].copy_from_slice(&e.stamp.as_ns().to_le_bytes());
    p[8..12].copy_from_slice(&e.run_id.to_le_bytes());
    p[12] = e.surface;
    p[16..24].copy_from_slice(&e.event_id.to_le_bytes());
    p[24..32].copy_from_slice(&e.x_m.to_le_bytes());
    p[32..40].copy_from_slice(&e.y_m.to_le_bytes());
    p[40..48].copy_from_slice(&e.z_m.to_le_bytes());
    p[48..56].copy_from_slice(&e.t_s.to_le_bytes());
    let crc = crc32fast::hash(p);
    r[4 + PAYLOAD_BYTES..].copy_from_slice(&crc.to_le_bytes());
    r
}

/// Decode one record; `None` if its length or checksum is wrong.
pub fn decode(r: &[u8]) -> Option<AnnihilationEvent> {
    if r.len() != RECORD_BYTES || u32::from_le_bytes(r[0..4].try_into().ok()?) != PAYLOAD_BYTES as u32 {
        return None;
    }
    let p: &[u8; PAYLOAD_BYTES] = r[4..4 + PAYLOAD_BYTES].try_into().ok()?;
    if crc32fast::hash(p) != u32::from_le_bytes(r[4 + PAYLOAD_BYTES..].try_into().ok()?) {
        return None;
    }
    Some(decode_payload(p))
}

/// The event of 56 bytes in the shared-memory layout (any bytes decode; validation is the
/// estimator's).
pub fn decode_payload(p: &[u8; PAYLOAD_BYTES]) -> AnnihilationEvent {
    let f = |a: usize| f64::from_le_bytes(p[a..a + 8].try_into().expect("8 bytes"));
    let u64_at = |a: usize| u64::from_le_bytes(p[a..a + 8].try_into().expect("8 bytes"));
    AnnihilationEvent {
        stamp: Time::from_ns(u64_at(0) as i64),
        run_id: u32::from_le_bytes(p[8..12].try_into().expect("4 bytes")),
        surface: p[12],
        event_id: u64_at(16),
        x_m: f(24),
        y_m: f(32),
        z_m: f(40),
        t_s: f(48),
    }
}

fn header() -> [u8; HEADER_BYTES] {
    let mut h = [0u8; HEADER_BYTES];
    h[0..8].copy_from_slice(MAGIC);
    h[8..12].copy_from_slice(&(RECORD_BYTES as u32).to_le_bytes());
    h
}

impl Journal {
    /// Open (or create) the journal of `run_id` in `dir`, read back its events, and cut off a
    /// torn or corrupt tail.
    pub fn open(dir: &Path, run_id: u32, fsync: Fsync) -> Result<(Journal, Recovery), JournalError> {
        let path = path_of(dir, run_id);
        let io = |source| JournalError::Io {
            path: path.clone(),
            source,
        };
        std::fs::create_dir_all(dir).map_err(io)?;
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(io)?;
        let mut bytes = Vec::new();
        file.read_to_end(&mut bytes).map_err(io)?;
        let mut recovery = Recovery::default();
        let good_len = if bytes.len() < HEADER_BYTES {
            // New, or torn while writing the header: start afresh.
            if !bytes.is_empty() && !MAGIC.starts_with(&bytes[..bytes.len().min(8)]) {
                return Err(JournalError::Foreign {
                    path,
                    why: "bad magic".into(),
                });
            }
            recovery.dropped_bytes = bytes.len() as u64;
            file.set_len(0).map_err(io)?;
            file.seek(SeekFrom::Start(0)).map_err(io)?;
            file.write_all(&header()).map_err(io)?;
            file.sync_all().map_err(io)?;
            HEADER_BYTES
        } else {
            if bytes[0..8] != MAGIC[..]
                || u32::from_le_bytes(bytes[8..12].try_into().expect("4")) != RECORD_BYTES as u32
            {
                return Err(JournalError::Foreign {
                    path,
                    why: "bad magic or record size".into(),
                });
            }
            let mut at = HEADER_BYTES;
            while at + RECORD_BYTES <= bytes.len() {
                match decode(&bytes[at..at + RECORD_BYTES]) {
                    Some(e) if e.run_id == run_id => recovery.events.push(e),
                    _ => break,
                }
                at += RECORD_BYTES;
            }
            recovery.dropped_bytes = (bytes.len() - at) as u64;
            if recovery.dropped_bytes > 0 {
                file.set_len(at as u64).map_err(io)?;
                file.sync_all().map_err(io)?;
            }
            at
        };
        file.seek(SeekFrom::Start(good_len as u64)).map_err(io)?;
        Ok((
            Journal {
                file,
                path,
                fsync,
                unsynced: false,
            },
            recovery,
        ))
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Append one event (written to the operating system at once; synced per the policy).
    pub fn append(&mut self, e: &AnnihilationEvent) -> Result<(), JournalError> {
        let io = |source| JournalError::Io {
            path: self.path.clone(),
            source,
        };
        self.file.write_all(&encode(e)).map_err(io)?;
        match self.fsync {
            Fsync::Event => self.file.sync_data().map_err(io)?,
            Fsync::Burst => self.unsynced = true,
            Fsync::Never => {}
        }
        Ok(())
    }

    /// End of a burst: sync if the policy says so.
    pub fn sync(&mut self) -> Result<(), JournalError> {
        if self.unsynced {
            self.unsynced = false;
            self.file.sync_data().map_err(|source| JournalError::Io {
                path: self.path.clone(),
                source,
            })?;
        }
        Ok(())
    }
}
