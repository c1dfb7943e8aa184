//! The estimator's run journal: every accepted event is appended, before it is folded in, to
//! an append-only file per run (`DIR/run-<run_id>.gbarj`), and so is the source's end of run
//! when it arrives. A restarted estimator replays it and carries on; events that arrive again
//! are then duplicates.
//!
//! Damage is told apart and never costs more than the damaged record: a record whose CRC fails
//! in the middle of the file (a flipped bit, a bad sector) is dropped alone and reported as
//! corruption, its event then counts as missing; an incomplete or bad last record (a crash in
//! mid-write) is a torn tail, cut off so that appends continue.
//!
//! The header carries the analysis configuration the events were accepted under: a journal
//! written under another configuration is not replayed but set aside (renamed
//! `run-<id>.gbarj.other-config-<unix time>`, never deleted), and a new one started.
//!
//! Format (little-endian): the 8 bytes `GBARJNL2`, u32 record size (64), u32 length L of the
//! analysis configuration, L bytes of it (TOML, UTF-8), u32 CRC-32 of those L bytes; then
//! 64-byte records: u32 kind, a 56-byte payload, u32 CRC-32 (IEEE) of kind and payload.
//! Kind 56 is an event, the payload in the layout of the shared-memory
//! `gbar::AnnihilationEvent` (stamp_ns i64, run_id u32, surface u8, 3 zero bytes, event_id
//! u64, x_m, y_m, z_m, t_s f64); kind [`KIND_RUN_END`] the end of the run (stamp_ns i64, run_id
//! u32, interrupted u8, 3 zero bytes, n_events u64, 32 zero bytes).

use std::fs::{File, OpenOptions};
use std::io::{Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use crate::msg::{AnnihilationEvent, RunInfo, Time};

pub const MAGIC: &[u8; 8] = b"GBARJNL2";
/// The first version's magic (no configuration in the header): such a journal is set aside.
pub const MAGIC_V1: &[u8; 8] = b"GBARJNL1";
pub const PAYLOAD_BYTES: usize = 56;
pub const RECORD_BYTES: usize = 4 + PAYLOAD_BYTES + 4;
/// Record kind of an event (its payload length, as in the first version).
pub const KIND_EVENT: u32 = PAYLOAD_BYTES as u32;
/// Record kind of the end of the run.
pub const KIND_RUN_END: u32 = 0x454E_4452; // "RDNE" little-endian: "REND" read as bytes reversed

/// When the journal is forced to disk (a setting of the configuration's `[journal]`).
pub use gbar_core::config::Fsync;

/// A journal error, with the file.
#[derive(Debug, thiserror::Error)]
pub enum JournalError {
    #[error("journal {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("journal {path}: not a gbar journal ({why})")]
    Foreign { path: PathBuf, why: String },
}

/// One record of a journal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Record {
    Event(AnnihilationEvent),
    /// The source's end of run: `n_events` events, and whether it was interrupted.
    RunEnd {
        stamp: Time,
        run_id: u32,
        n_events: u64,
        interrupted: bool,
    },
}

/// What opening a journal found.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Recovery {
    /// The events of the journal, in order.
    pub events: Vec<AnnihilationEvent>,
    /// The end of run, if the journal holds one: `(n_events, interrupted)`.
    pub run_end: Option<(u64, bool)>,
    /// Bytes cut off at the end: an incomplete or bad last record (a crash in mid-write).
    pub torn_tail_bytes: u64,
    /// Records in the middle of the file whose checksum failed (corruption, not a crash):
    /// their index (0 = first record) and byte offset. Each is dropped alone.
    pub corrupt_records: Vec<(u64, u64)>,
    /// A journal of this run written under another analysis configuration (or by the first
    /// version of the format), moved aside to this path instead of being replayed, and why.
    pub set_aside: Option<(PathBuf, String)>,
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

fn seal(kind: u32, payload: &[u8; PAYLOAD_BYTES]) -> [u8; RECORD_BYTES] {
    let mut r = [0u8; RECORD_BYTES];
    r[0..4].copy_from_slice(&kind.to_le_bytes());
    r[4..4 + PAYLOAD_BYTES].copy_from_slice(payload);
    let crc = crc32fast::hash(&r[0..4 + PAYLOAD_BYTES]);
    r[4 + PAYLOAD_BYTES..].copy_from_slice(&crc.to_le_bytes());
    r
}

/// Encode one event record.
pub fn encode(e: &AnnihilationEvent) -> [u8; RECORD_BYTES] {
    let mut p = [0u8; PAYLOAD_BYTES];
    p[0..8].copy_from_slice(&e.stamp.as_ns().to_le_bytes());
    p[8..12].copy_from_slice(&e.run_id.to_le_bytes());
    p[12] = e.surface;
    p[16..24].copy_from_slice(&e.event_id.to_le_bytes());
    p[24..32].copy_from_slice(&e.x_m.to_le_bytes());
    p[32..40].copy_from_slice(&e.y_m.to_le_bytes());
    p[40..48].copy_from_slice(&e.z_m.to_le_bytes());
    p[48..56].copy_from_slice(&e.t_s.to_le_bytes());
    seal(KIND_EVENT, &p)
}

/// Encode an end-of-run record.
pub fn encode_run_end(info: &RunInfo) -> [u8; RECORD_BYTES] {
    let mut p = [0u8; PAYLOAD_BYTES];
    p[0..8].copy_from_slice(&info.stamp.as_ns().to_le_bytes());
    p[8..12].copy_from_slice(&info.run_id.to_le_bytes());
    p[12] = info.interrupted as u8;
    p[16..24].copy_from_slice(&info.n_events.to_le_bytes());
    seal(KIND_RUN_END, &p)
}

/// Decode one record; `None` if its kind or checksum is wrong.
pub fn decode_record(r: &[u8]) -> Option<Record> {
    if r.len() != RECORD_BYTES
        || crc32fast::hash(&r[0..4 + PAYLOAD_BYTES]) != u32::from_le_bytes(r[4 + PAYLOAD_BYTES..].try_into().ok()?)
    {
        return None;
    }
    let p: &[u8; PAYLOAD_BYTES] = r[4..4 + PAYLOAD_BYTES].try_into().ok()?;
    match u32::from_le_bytes(r[0..4].try_into().ok()?) {
        KIND_EVENT => Some(Record::Event(decode_payload(p))),
        KIND_RUN_END => Some(Record::RunEnd {
            stamp: Time::from_ns(i64::from_le_bytes(p[0..8].try_into().ok()?)),
            run_id: u32::from_le_bytes(p[8..12].try_into().ok()?),
            interrupted: p[12] != 0,
            n_events: u64::from_le_bytes(p[16..24].try_into().ok()?),
        }),
        _ => None,
    }
}

/// Decode one event record; `None` if it is not a valid event record.
pub fn decode(r: &[u8]) -> Option<AnnihilationEvent> {
    match decode_record(r)? {
        Record::Event(e) => Some(e),
        Record::RunEnd { .. } => None,
    }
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

/// The header of a journal written under `analysis_toml`.
pub fn header(analysis_toml: &str) -> Vec<u8> {
    let c = analysis_toml.as_bytes();
    let mut h = Vec::with_capacity(20 + c.len());
    h.extend_from_slice(MAGIC);
    h.extend_from_slice(&(RECORD_BYTES as u32).to_le_bytes());
    h.extend_from_slice(&(c.len() as u32).to_le_bytes());
    h.extend_from_slice(c);
    h.extend_from_slice(&crc32fast::hash(c).to_le_bytes());
    h
}

/// What the header of a journal's bytes says.
enum Header {
    /// Fewer bytes than a header (new, or torn while the header was written).
    Incomplete,
    /// A valid header with this configuration, records from this offset.
    Valid { config: String, records_at: usize },
    /// A gbar journal that is not to be replayed here (first version of the format, or a
    /// header whose checksum fails).
    Unusable(String),
}

fn read_header(bytes: &[u8]) -> Result<Header, String> {
    let prefix = &bytes[..bytes.len().min(8)];
    if bytes.len() < 8 {
        return if MAGIC.starts_with(prefix) {
            Ok(Header::Incomplete)
        } else {
            Err("bad magic".into())
        };
    }
    if &bytes[0..8] == MAGIC_V1 {
        return Ok(Header::Unusable(
            "written by the first journal format, without the analysis configuration".into(),
        ));
    }
    if &bytes[0..8] != MAGIC {
        return Err("bad magic".into());
    }
    if bytes.len() < 16 {
        return Ok(Header::Incomplete);
    }
    if u32::from_le_bytes(bytes[8..12].try_into().expect("4")) != RECORD_BYTES as u32 {
        return Err("bad record size".into());
    }
    let len = u32::from_le_bytes(bytes[12..16].try_into().expect("4")) as usize;
    let end = 16 + len + 4;
    if bytes.len() < end {
        return Ok(Header::Incomplete);
    }
    let config = &bytes[16..16 + len];
    if crc32fast::hash(config) != u32::from_le_bytes(bytes[16 + len..end].try_into().expect("4")) {
        return Ok(Header::Unusable("its header's checksum fails".into()));
    }
    match std::str::from_utf8(config) {
        Ok(c) => Ok(Header::Valid {
            config: c.to_string(),
            records_at: end,
        }),
        Err(_) => Ok(Header::Unusable("its configuration is not UTF-8".into())),
    }
}

impl Journal {
    /// Open (or create) the journal of `run_id` in `dir` for events accepted under
    /// `analysis_toml`, and read back its records: corrupt records are dropped one by one, a
    /// torn tail is cut off, and a journal of another configuration is set aside (see the
    /// module documentation).
    pub fn open(
        dir: &Path,
        run_id: u32,
        fsync: Fsync,
        analysis_toml: &str,
    ) -> Result<(Journal, Recovery), JournalError> {
        let path = path_of(dir, run_id);
        let io = |source| JournalError::Io {
            path: path.clone(),
            source,
        };
        std::fs::create_dir_all(dir).map_err(io)?;
        let mut recovery = Recovery::default();
        let mut bytes = std::fs::read(&path)
            .or_else(|e| {
                if e.kind() == std::io::ErrorKind::NotFound {
                    Ok(Vec::new())
                } else {
                    Err(e)
                }
            })
            .map_err(io)?;
        let header_fits = match read_header(&bytes).map_err(|why| JournalError::Foreign {
            path: path.clone(),
            why,
        })? {
            Header::Incomplete => {
                recovery.torn_tail_bytes = bytes.len() as u64;
                None
            }
            Header::Valid { config, records_at } if config == analysis_toml => Some(records_at),
            other => {
                let why = match other {
                    Header::Unusable(why) => why,
                    _ => "written under another analysis configuration".to_string(),
                };
                let aside = dir.join(format!(
                    "run-{run_id}.gbarj.other-config-{}",
                    std::time::SystemTime::now()
                        .duration_since(std::time::UNIX_EPOCH)
                        .map_or(0, |d| d.as_secs())
                ));
                std::fs::rename(&path, &aside).map_err(io)?;
                recovery.set_aside = Some((aside, why));
                bytes.clear();
                None
            }
        };
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(io)?;
        let good_len = match header_fits {
            None => {
                // New, torn in its header, or set aside: start afresh.
                file.set_len(0).map_err(io)?;
                file.seek(SeekFrom::Start(0)).map_err(io)?;
                file.write_all(&header(analysis_toml)).map_err(io)?;
                file.sync_all().map_err(io)?;
                header(analysis_toml).len()
            }
            Some(records_at) => {
                let n_records = (bytes.len() - records_at) / RECORD_BYTES;
                let mut end = records_at;
                let mut bad: Vec<(u64, u64)> = Vec::new();
                for k in 0..n_records {
                    let at = records_at + k * RECORD_BYTES;
                    match decode_record(&bytes[at..at + RECORD_BYTES]) {
                        Some(Record::Event(e)) if e.run_id == run_id => {
                            recovery.events.push(e);
                            end = at + RECORD_BYTES;
                        }
                        Some(Record::RunEnd {
                            run_id: r,
                            n_events,
                            interrupted,
                            ..
                        }) if r == run_id => {
                            // The first end of run holds, as live.
                            recovery.run_end.get_or_insert((n_events, interrupted));
                            end = at + RECORD_BYTES;
                        }
                        _ => bad.push((k as u64, at as u64)),
                    }
                }
                // Bad records after the last good one are the torn tail; those before it are
                // corruption, dropped alone.
                bad.retain(|&(_, at)| (at as usize) < end);
                recovery.corrupt_records = bad;
                recovery.torn_tail_bytes = (bytes.len() - end) as u64;
                if recovery.torn_tail_bytes > 0 {
                    file.set_len(end as u64).map_err(io)?;
                    file.sync_all().map_err(io)?;
                }
                end
            }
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

    fn write(&mut self, record: &[u8; RECORD_BYTES]) -> Result<(), JournalError> {
        let io = |source| JournalError::Io {
            path: self.path.clone(),
            source,
        };
        self.file.write_all(record).map_err(io)?;
        match self.fsync {
            Fsync::Event => self.file.sync_data().map_err(io)?,
            Fsync::Burst => self.unsynced = true,
            Fsync::Never => {}
        }
        Ok(())
    }

    /// Append one event (written to the operating system at once; synced per the policy).
    pub fn append(&mut self, e: &AnnihilationEvent) -> Result<(), JournalError> {
        self.write(&encode(e))
    }

    /// Append the end of the run.
    pub fn append_run_end(&mut self, info: &RunInfo) -> Result<(), JournalError> {
        self.write(&encode_run_end(info))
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
