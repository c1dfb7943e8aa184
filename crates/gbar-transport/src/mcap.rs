//! Recordings of live runs as MCAP files with the ROS 2 profile: messages CDR-encoded (with the
//! 4-byte encapsulation header ROS 2 uses), schemas `ros2msg` taken from `msg/` (with the
//! definitions they depend on), topics `/gbar/events`, `/gbar/estimate`, `/gbar/likelihood`,
//! `/gbar/run_info`. Foxglove and `ros2 bag` (MCAP storage) open them.
//!
//! As rosbag2 writes them: each channel carries the QoS its writers offer
//! (`offered_qos_profiles`, the YAML of rosbag2's metadata version 9), so that a replay publishes
//! `/gbar/estimate` latched again; the summary holds rosbag2's metadata record. A recording is
//! one `.mcap` file, or a rosbag2 bag directory (`metadata.yaml` and one MCAP file,
//! [`Recorder::create_bag`]) as `ros2 bag record -o DIR` writes it.

use std::collections::BTreeMap;
use std::io::{BufWriter, Seek, Write};
use std::path::Path;

use serde::Serialize;
use serde::de::DeserializeOwned;

use gbar_live::msg::{AnnihilationEvent, GravityEstimate, Likelihood, RosMessage, RunInfo};
use gbar_live::names::{TopicNames, WriterQos, writer_qos};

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

/// rosbag2's serialisation of a writer's QoS (`offered_qos_profiles`, metadata version 9:
/// enums by name, the infinite durations as rmw gives them).
pub fn offered_qos_profiles_yaml(q: WriterQos) -> String {
    let infinite = "\n    sec: 9223372036\n    nsec: 854775807";
    format!(
        "- history: keep_last\n  depth: {}\n  reliability: reliable\n  durability: {}\n  \
         deadline:{infinite}\n  lifespan:{infinite}\n  liveliness: automatic\n  \
         liveliness_lease_duration:{infinite}\n  avoid_ros_namespace_conventions: false\n",
        q.depth,
        if q.transient_local {
            "transient_local"
        } else {
            "volatile"
        }
    )
}

/// One topic of a recording: its name, type and QoS, the messages written.
#[derive(Debug, Clone)]
struct Topic {
    /// The topic's name in the recording (gbar's, or as remapped).
    name: String,
    /// What its writers offer (that of the canonical name).
    qos: WriterQos,
    ros_type: String,
    /// REP-2011 hash of the type (`RIHS01_…`).
    type_hash: String,
    channel: u16,
    count: u64,
}

/// Writes a run.
pub struct Recorder<W: Write + Seek> {
    writer: mcap::Writer<W>,
    topics: [Topic; 4],
    sequence: u32,
    /// First and last log time, ns since the Unix epoch.
    span_ns: Option<(u64, u64)>,
    /// When a bag: its directory and the MCAP file's name in it.
    bag: Option<(std::path::PathBuf, String)>,
}

const EVENTS: usize = 0;
const ESTIMATE: usize = 1;
const LIKELIHOOD: usize = 2;
const RUN_INFO: usize = 3;

/// Whether `path` names an MCAP file (`.mcap`, in any case) rather than a bag directory.
pub fn is_mcap_file_name(path: &Path) -> bool {
    path.extension().is_some_and(|e| e.eq_ignore_ascii_case("mcap"))
}

/// The message for a path whose parent directory is missing (`NotFound` on creation).
fn missing_parent(path: &Path, e: std::io::Error) -> String {
    match path.parent().filter(|p| !p.as_os_str().is_empty() && !p.exists()) {
        Some(parent) => format!("the directory {} does not exist (create it first)", parent.display()),
        None => e.to_string(),
    }
}

impl Recorder<BufWriter<std::fs::File>> {
    /// A recording of the topics named `names` (the recording node's, remapped or not).
    pub fn create(path: &Path, names: &TopicNames) -> Result<Self, McapError> {
        let err = |e: &dyn std::fmt::Display| McapError {
            path: path.display().to_string(),
            message: e.to_string(),
        };
        let f = std::fs::File::create_new(path).map_err(|e| match e.kind() {
            std::io::ErrorKind::AlreadyExists => {
                err(&"the file exists: a recording is never overwritten (remove it, or choose another --out)")
            }
            std::io::ErrorKind::NotFound => err(&missing_parent(path, e)),
            _ => err(&e),
        })?;
        Recorder::new(BufWriter::new(f), names).map_err(|e| err(&e))
    }

    /// A rosbag2 bag: the directory `dir` (created; it must not exist, as for `ros2 bag record
    /// -o`) holding `<name>_0.mcap` and, once finished, `metadata.yaml`.
    pub fn create_bag(dir: &Path, names: &TopicNames) -> Result<Self, McapError> {
        let err = |e: &dyn std::fmt::Display| McapError {
            path: dir.display().to_string(),
            message: e.to_string(),
        };
        std::fs::create_dir(dir).map_err(|e| match e.kind() {
            std::io::ErrorKind::AlreadyExists => {
                err(&"the directory exists: a bag is never overwritten (remove it, or choose another --out)")
            }
            std::io::ErrorKind::NotFound => err(&missing_parent(dir, e)),
            _ => err(&format!("cannot create the bag directory: {e}")),
        })?;
        let stem = dir
            .file_name()
            .map_or("bag".into(), |n| n.to_string_lossy().into_owned());
        let file = format!("{stem}_0.mcap");
        let mut r = Recorder::create(&dir.join(&file), names)?;
        r.bag = Some((dir.to_path_buf(), file));
        Ok(r)
    }
}

impl<W: Write + Seek> Recorder<W> {
    pub fn new(w: W, names: &TopicNames) -> Result<Self, mcap::McapError> {
        let mut writer = mcap::WriteOptions::new()
            .profile("ros2")
            .library(concat!("gbar ", env!("CARGO_PKG_VERSION")))
            .create(w)?;
        // Each channel as rosbag2 (Jazzy) writes it: the writer's QoS and the type hash.
        let [events, estimate, likelihood, run_info] = names.pairs();
        let mut topic = |(canonical, name): (&'static str, &str),
                         ros_type: String,
                         schema: String,
                         hash: String|
         -> Result<Topic, mcap::McapError> {
            let id = writer.add_schema(&ros_type, "ros2msg", schema.as_bytes())?;
            let qos = writer_qos(canonical).expect("one of gbar's topics");
            let metadata = BTreeMap::from([
                ("offered_qos_profiles".to_string(), offered_qos_profiles_yaml(qos)),
                ("topic_type_hash".to_string(), hash.clone()),
            ]);
            let channel = writer.add_channel(id, name, "cdr", &metadata)?;
            Ok(Topic {
                name: name.to_string(),
                qos,
                ros_type,
                type_hash: hash,
                channel,
                count: 0,
            })
        };
        let topics = [
            topic(
                events,
                AnnihilationEvent::ros_type_name(),
                ros2msg_schema::<AnnihilationEvent>(),
                AnnihilationEvent::type_hash(),
            )?,
            topic(
                estimate,
                GravityEstimate::ros_type_name(),
                ros2msg_schema::<GravityEstimate>(),
                GravityEstimate::type_hash(),
            )?,
            topic(
                likelihood,
                Likelihood::ros_type_name(),
                ros2msg_schema::<Likelihood>(),
                Likelihood::type_hash(),
            )?,
            topic(
                run_info,
                RunInfo::ros_type_name(),
                ros2msg_schema::<RunInfo>(),
                RunInfo::type_hash(),
            )?,
        ];
        Ok(Recorder {
            writer,
            topics,
            sequence: 0,
            span_ns: None,
            bag: None,
        })
    }

    fn write<M: Serialize>(
        &mut self,
        topic: usize,
        m: &M,
        log_time_ns: u64,
        publish_time_ns: i64,
    ) -> Result<(), mcap::McapError> {
        self.sequence += 1;
        let t = &mut self.topics[topic];
        let header = mcap::records::MessageHeader {
            channel_id: t.channel,
            sequence: self.sequence,
            log_time: log_time_ns,
            publish_time: publish_time_ns.max(0) as u64,
        };
        self.writer.write_to_known_channel(&header, &to_cdr(m))?;
        t.count += 1;
        self.span_ns = Some(match self.span_ns {
            None => (log_time_ns, log_time_ns),
            Some((a, b)) => (a.min(log_time_ns), b.max(log_time_ns)),
        });
        Ok(())
    }

    /// Record an event received at `log_time_ns` (ns since the Unix epoch).
    pub fn event(&mut self, m: &AnnihilationEvent, log_time_ns: u64) -> Result<(), mcap::McapError> {
        self.write(EVENTS, m, log_time_ns, m.stamp.as_ns())
    }
    pub fn estimate(&mut self, m: &GravityEstimate, log_time_ns: u64) -> Result<(), mcap::McapError> {
        self.write(ESTIMATE, m, log_time_ns, m.stamp.as_ns())
    }
    pub fn likelihood(&mut self, m: &Likelihood, log_time_ns: u64) -> Result<(), mcap::McapError> {
        self.write(LIKELIHOOD, m, log_time_ns, m.stamp.as_ns())
    }
    pub fn run_info(&mut self, m: &RunInfo, log_time_ns: u64) -> Result<(), mcap::McapError> {
        self.write(RUN_INFO, m, log_time_ns, m.stamp.as_ns())
    }

    /// Messages written per topic, for the topics that have any.
    pub fn counts(&self) -> BTreeMap<&str, u64> {
        self.topics
            .iter()
            .filter(|t| t.count > 0)
            .map(|t| (t.name.as_str(), t.count))
            .collect()
    }

    /// rosbag2's `metadata.yaml` of this recording as the single file `file` (version 9).
    fn bag_metadata(&self, file: &str) -> String {
        let (start, end) = self.span_ns.unwrap_or((0, 0));
        let total: u64 = self.topics.iter().map(|t| t.count).sum();
        let mut topics = String::new();
        for t in &self.topics {
            let qos = offered_qos_profiles_yaml(t.qos);
            let qos: String = qos.lines().map(|l| format!("\n          {l}")).collect();
            topics += &format!(
                "    - topic_metadata:\n        name: {}\n        type: {}\n        serialization_format: cdr\n        \
                 offered_qos_profiles:{qos}\n        type_description_hash: {}\n      message_count: {}\n",
                t.name, t.ros_type, t.type_hash, t.count
            );
        }
        format!(
            "rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: mcap\n  duration:\n    nanoseconds: {d}\n  \
             starting_time:\n    nanoseconds_since_epoch: {start}\n  message_count: {total}\n  topics_with_message_count:\n{topics}  \
             compression_format: \"\"\n  compression_mode: \"\"\n  relative_file_paths:\n    - {file}\n  files:\n    - path: {file}\n      \
             starting_time:\n        nanoseconds_since_epoch: {start}\n      duration:\n        nanoseconds: {d}\n      message_count: {total}\n  \
             custom_data: ~\n  ros_distro: jazzy\n",
            d = end - start
        )
    }

    /// Write the summary (with rosbag2's metadata record) and close; a bag gets its
    /// `metadata.yaml` last, so that a bag with one is whole.
    pub fn finish(mut self) -> Result<(), McapError> {
        let file = self
            .bag
            .as_ref()
            .map_or("recording.mcap".to_string(), |(_, f)| f.clone());
        let metadata = self.bag_metadata(&file);
        let err = |message: String| McapError {
            path: self.bag.as_ref().map_or(file.clone(), |(d, _)| d.display().to_string()),
            message,
        };
        self.writer
            .write_metadata(&mcap::records::Metadata {
                name: "rosbag2".into(),
                metadata: BTreeMap::from([("serialized_metadata".to_string(), metadata.clone())]),
            })
            .map_err(|e| err(e.to_string()))?;
        self.writer.finish().map_err(|e| err(e.to_string()))?;
        if let Some((dir, _)) = &self.bag {
            std::fs::write(dir.join("metadata.yaml"), metadata).map_err(|e| err(format!("metadata.yaml: {e}")))?;
        }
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

/// The MCAP file of a recording: `path` itself, or the one `.mcap` file of a bag directory.
fn recording_file(path: &Path) -> Result<std::path::PathBuf, McapError> {
    if !path.is_dir() {
        return Ok(path.to_path_buf());
    }
    let err = |message: String| McapError {
        path: path.display().to_string(),
        message,
    };
    let mut files: Vec<_> = std::fs::read_dir(path)
        .map_err(|e| err(e.to_string()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| is_mcap_file_name(p))
        .collect();
    match files.len() {
        1 => Ok(files.remove(0)),
        0 => Err(err("a directory without an .mcap file: not a recording".into())),
        n => Err(err(format!(
            "a bag directory of {n} .mcap files: gbar reads bags of one file (name the file to read)"
        ))),
    }
}

/// Read a recording made by [`Recorder`] (or any ROS 2 MCAP with these types): a `.mcap` file
/// or a bag directory holding one.
///
/// Each of gbar's four types is read from the channel of that type; a recording made with
/// remapped names (`/lab_a/events`) reads as one made with gbar's. When several channels carry
/// one type (two labs in one bag), the one named as `names` names it is read, and without one
/// so named the recording is refused, naming the channels.
pub fn read(path: &Path, names: &TopicNames) -> Result<Recording, McapError> {
    read_kinds(
        path,
        names,
        &[Kind::Events, Kind::Estimate, Kind::Likelihood, Kind::RunInfo],
    )
}

/// [`read`], the run only: the events and the run's announcements (what a replay publishes).
/// Channels of the estimate and likelihood are not read, so their names do not matter.
pub fn read_run(path: &Path, names: &TopicNames) -> Result<Recording, McapError> {
    read_kinds(path, names, &[Kind::Events, Kind::RunInfo])
}

#[derive(Clone, Copy, PartialEq)]
enum Kind {
    Events,
    Estimate,
    Likelihood,
    RunInfo,
}

fn read_kinds(path: &Path, names: &TopicNames, wanted: &[Kind]) -> Result<Recording, McapError> {
    let path = &recording_file(path)?;
    let err = |message: String| McapError {
        path: path.display().to_string(),
        message,
    };
    let bytes = std::fs::read(path).map_err(|e| err(e.to_string()))?;
    let [events, estimate, likelihood, run_info] = names.pairs();
    let kinds = [
        (Kind::Events, AnnihilationEvent::ros_type_name(), events),
        (Kind::Estimate, GravityEstimate::ros_type_name(), estimate),
        (Kind::Likelihood, Likelihood::ros_type_name(), likelihood),
        (Kind::RunInfo, RunInfo::ros_type_name(), run_info),
    ];
    let kinds = kinds.iter().filter(|(k, _, _)| wanted.contains(k));
    // The CDR channels of each type (by schema; a channel without a schema by its name).
    let mut channels: BTreeMap<u16, (String, Option<String>)> = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).map_err(|e| err(e.to_string()))? {
        let m = m.map_err(|e| err(e.to_string()))?;
        if m.channel.message_encoding == "cdr" {
            let schema = m.channel.schema.as_ref().map(|s| s.name.clone());
            channels
                .entry(m.channel.id)
                .or_insert((m.channel.topic.clone(), schema));
        }
    }
    let mut chosen: BTreeMap<u16, Kind> = BTreeMap::new();
    for (kind, ros_type, (canonical, name)) in kinds {
        let of_type: Vec<(u16, &str)> = channels
            .iter()
            .filter(|(_, (topic, schema))| match schema {
                Some(schema) => schema == ros_type,
                None => topic == name,
            })
            .map(|(id, (topic, _))| (*id, topic.as_str()))
            .collect();
        let pick = match of_type.iter().find(|(_, topic)| topic == name) {
            Some(c) => Some(c.0),
            None if of_type.len() <= 1 => of_type.first().map(|c| c.0),
            None => {
                let list: Vec<&str> = of_type.iter().map(|c| c.1).collect();
                return Err(err(format!(
                    "{} channels carry {ros_type} ({}) and none is {name}: name the one to read with \
                     --ros-args -r {canonical}:=TOPIC",
                    of_type.len(),
                    list.join(", ")
                )));
            }
        };
        if let Some(id) = pick {
            chosen.insert(id, *kind);
        }
    }
    let mut out = Recording::default();
    for m in mcap::MessageStream::new(&bytes).map_err(|e| err(e.to_string()))? {
        let m = m.map_err(|e| err(e.to_string()))?;
        let Some(kind) = chosen.get(&m.channel.id) else {
            continue;
        };
        let what = |e: String| err(format!("message {} on {}: {e}", m.sequence, m.channel.topic));
        match kind {
            Kind::Events => out.events.push((m.log_time, from_cdr(&m.data).map_err(what)?)),
            Kind::Estimate => out.estimates.push(from_cdr(&m.data).map_err(what)?),
            Kind::Likelihood => out.likelihoods.push(from_cdr(&m.data).map_err(what)?),
            Kind::RunInfo => out.run_infos.push(from_cdr(&m.data).map_err(what)?),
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
