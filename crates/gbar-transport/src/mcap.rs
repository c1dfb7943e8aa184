//! Recordings of live runs as MCAP files with the ROS 2 profile: messages CDR-encoded (with the
//! 4-byte encapsulation header ROS 2 uses), schemas `ros2msg` taken from `msg/` (with the
//! definitions they depend on), topics `/gbar/events`, `/gbar/estimate`, `/gbar/likelihood`,
//! `/gbar/run_info`. Foxglove and `ros2 bag` (MCAP storage) open them.

use std::collections::BTreeMap;
use std::io::{BufWriter, Seek, Write};
use std::path::Path;

use serde::Serialize;
use serde::de::DeserializeOwned;

use gbar_live::msg::{AnnihilationEvent, GravityEstimate, Likelihood, RosMessage, RunInfo};
use gbar_live::names::{ESTIMATE_TOPIC, EVENTS_TOPIC, LIKELIHOOD_TOPIC, RUN_INFO_TOPIC};

/// CDR little-endian encapsulation header (XCDR1), as in ROS 2 bags.
const CDR_LE_HEADER: [u8; 4] = [0, 1, 0, 0];

/// The `ros2msg` schema of a message: its `.msg` text, then each definition it uses.
pub fn ros2msg_schema<M: RosMessage>() -> String {
    let mut s = M::DEFINITION.to_string();
    if M::DEFINITION.contains("builtin_interfaces/Time") {
        s.push_str(
            "\n================================================================================\n\
             MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n",
        );
    }
    s
}

/// The CDR bytes of a message, with the encapsulation header.
pub fn to_cdr<M: Serialize>(m: &M) -> Vec<u8> {
    let mut out = CDR_LE_HEADER.to_vec();
    out.extend(rustdds::cdr_encoding::to_vec::<M, byteorder::LittleEndian>(m).expect("gbar messages always serialise"));
    out
}

/// Decode CDR bytes with the encapsulation header.
pub fn from_cdr<M: DeserializeOwned>(bytes: &[u8]) -> Result<M, String> {
    match bytes.get(0..4) {
        Some(h) if h == CDR_LE_HEADER => {}
        Some(h) => {
            return Err(format!(
                "unsupported CDR encapsulation {h:?} (expected little-endian CDR)"
            ));
        }
        None => return Err("a message shorter than its CDR header".into()),
    }
    rustdds::cdr_encoding::from_bytes::<M, byteorder::LittleEndian>(&bytes[4..])
        .map(|(m, _)| m)
        .map_err(|e| e.to_string())
}

/// Why a recording could not be written or read.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {message}")]
pub struct McapError {
    pub path: String,
    pub message: String,
}

/// Writes a run.
pub struct Recorder<W: Write + Seek> {
    writer: mcap::Writer<W>,
    events: u16,
    estimate: u16,
    likelihood: u16,
    run_info: u16,
    sequence: u32,
    /// Messages written per topic.
    pub counts: BTreeMap<&'static str, u64>,
}

impl Recorder<BufWriter<std::fs::File>> {
    pub fn create(path: &Path) -> Result<Self, McapError> {
        let err = |e: &dyn std::fmt::Display| McapError {
            path: path.display().to_string(),
            message: e.to_string(),
        };
        let f = std::fs::File::create(path).map_err(|e| err(&e))?;
        Recorder::new(BufWriter::new(f)).map_err(|e| err(&e))
    }
}

impl<W: Write + Seek> Recorder<W> {
    pub fn new(w: W) -> Result<Self, mcap::McapError> {
        let mut writer = mcap::WriteOptions::new()
            .profile("ros2")
            .library(concat!("gbar ", env!("CARGO_PKG_VERSION")))
            .create(w)?;
        let mut channel = |topic: &str, name: String, schema: String| -> Result<u16, mcap::McapError> {
            let id = writer.add_schema(&name, "ros2msg", schema.as_bytes())?;
            writer.add_channel(id, topic, "cdr", &BTreeMap::new())
        };
        let events = channel(
            EVENTS_TOPIC,
            AnnihilationEvent::ros_type_name(),
            ros2msg_schema::<AnnihilationEvent>(),
        )?;
        let estimate = channel(
            ESTIMATE_TOPIC,
            GravityEstimate::ros_type_name(),
            ros2msg_schema::<GravityEstimate>(),
        )?;
        let likelihood = channel(
            LIKELIHOOD_TOPIC,
            Likelihood::ros_type_name(),
            ros2msg_schema::<Likelihood>(),
        )?;
        let run_info = channel(RUN_INFO_TOPIC, RunInfo::ros_type_name(), ros2msg_schema::<RunInfo>())?;
        Ok(Recorder {
            writer,
            events,
            estimate,
            likelihood,
            run_info,
            sequence: 0,
            counts: BTreeMap::new(),
        })
    }

    fn write<M: Serialize>(
        &mut self,
        channel: u16,
        topic: &'static str,
        m: &M,
        log_time_ns: u64,
        publish_time_ns: i64,
    ) -> Result<(), mcap::McapError> {
        self.sequence += 1;
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: self.sequence,
            log_time: log_time_ns,
            publish_time: publish_time_ns.max(0) as u64,
        };
        self.writer.write_to_known_channel(&header, &to_cdr(m))?;
        *self.counts.entry(topic).or_default() += 1;
        Ok(())
    }

    /// Record an event received at `log_time_ns` (ns since the Unix epoch).
    pub fn event(&mut self, m: &AnnihilationEvent, log_time_ns: u64) -> Result<(), mcap::McapError> {
        self.write(self.events, EVENTS_TOPIC, m, log_time_ns, m.stamp.as_ns())
    }
    pub fn estimate(&mut self, m: &GravityEstimate, log_time_ns: u64) -> Result<(), mcap::McapError> {
        self.write(self.estimate, ESTIMATE_TOPIC, m, log_time_ns, m.stamp.as_ns())
    }
    pub fn likelihood(&mut self, m: &Likelihood, log_time_ns: u64) -> Result<(), mcap::McapError> {
        self.write(self.likelihood, LIKELIHOOD_TOPIC, m, log_time_ns, m.stamp.as_ns())
    }
    pub fn run_info(&mut self, m: &RunInfo, log_time_ns: u64) -> Result<(), mcap::McapError> {
        self.write(self.run_info, RUN_INFO_TOPIC, m, log_time_ns, m.stamp.as_ns())
    }

    /// Write the summary and close.
    pub fn finish(mut self) -> Result<(), mcap::McapError> {
        self.writer.finish()?;
        Ok(())
    }
}

/// The messages of a recording, in log-time order of the file.
#[derive(Debug, Default, Clone)]
pub struct Recording {
    /// (log time ns, event)
    pub events: Vec<(u64, AnnihilationEvent)>,
    pub estimates: Vec<GravityEstimate>,
    pub likelihoods: Vec<Likelihood>,
    pub run_infos: Vec<RunInfo>,
}

/// Read a recording made by [`Recorder`] (or any ROS 2 MCAP with these topics and types).
pub fn read(path: &Path) -> Result<Recording, McapError> {
    let err = |message: String| McapError {
        path: path.display().to_string(),
        message,
    };
    let bytes = std::fs::read(path).map_err(|e| err(e.to_string()))?;
    let mut out = Recording::default();
    for m in mcap::MessageStream::new(&bytes).map_err(|e| err(e.to_string()))? {
        let m = m.map_err(|e| err(e.to_string()))?;
        if m.channel.message_encoding != "cdr" {
            continue;
        }
        let what = |e: String| err(format!("message {} on {}: {e}", m.sequence, m.channel.topic));
        match m.channel.topic.as_str() {
            EVENTS_TOPIC => out.events.push((m.log_time, from_cdr(&m.data).map_err(what)?)),
            ESTIMATE_TOPIC => out.estimates.push(from_cdr(&m.data).map_err(what)?),
            LIKELIHOOD_TOPIC => out.likelihoods.push(from_cdr(&m.data).map_err(what)?),
            RUN_INFO_TOPIC => out.run_infos.push(from_cdr(&m.data).map_err(what)?),
            _ => {}
        }
    }
    Ok(out)
}

impl<W: Write + Seek> gbar_live::recorder::Recording for Recorder<W> {
    type Error = mcap::McapError;
    fn event(&mut self, m: &AnnihilationEvent, log_time_ns: u64) -> Result<(), mcap::McapError> {
        Recorder::event(self, m, log_time_ns)
    }
    fn run_info(&mut self, m: &RunInfo, log_time_ns: u64) -> Result<(), mcap::McapError> {
        Recorder::run_info(self, m, log_time_ns)
    }
    fn likelihood(&mut self, m: &Likelihood, log_time_ns: u64) -> Result<(), mcap::McapError> {
        Recorder::likelihood(self, m, log_time_ns)
    }
    fn estimate(&mut self, m: &GravityEstimate, log_time_ns: u64) -> Result<(), mcap::McapError> {
        Recorder::estimate(self, m, log_time_ns)
    }
}
