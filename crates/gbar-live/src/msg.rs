//! The messages of the live nodes, one Rust type per file of the ROS 2 interface package
//! `msg/` (`gbar_msgs`). Field names, types and order are those of the `.msg` files; a test
//! (`tests/gbar/msg.rs`) parses the files and checks every field against these types, so the
//! two cannot drift. The serde derive gives the CDR encoding ROS 2 uses on the wire (fields in
//! order, `builtin_interfaces/Time` as `int32 sec, uint32 nanosec`).
//!
//! The shared-memory layouts of the same messages (`#[repr(C)]`) live in
//! `transport::iox2`; these types carry no transport dependency.

use serde::{Deserialize, Serialize};

use gbar_core::estimate::Estimate;
use gbar_core::event::{Event, Surface};
use gbar_core::physics::geometry::Vec3;

/// The ROS 2 package that holds the `.msg` files.
pub const PACKAGE: &str = "gbar_msgs";

/// The `.msg` files, embedded (the schemas written into MCAP recordings, and the test's truth).
pub const ANNIHILATION_EVENT_MSG: &str = include_str!("../../../msg/msg/AnnihilationEvent.msg");
pub const GRAVITY_ESTIMATE_MSG: &str = include_str!("../../../msg/msg/GravityEstimate.msg");
pub const LIKELIHOOD_MSG: &str = include_str!("../../../msg/msg/Likelihood.msg");
pub const RUN_INFO_MSG: &str = include_str!("../../../msg/msg/RunInfo.msg");

/// A message type of `gbar_msgs`: its name and `.msg` text.
pub trait RosMessage {
    /// The type name within the package, e.g. `GravityEstimate`.
    const NAME: &'static str;
    /// The text of the `.msg` file.
    const DEFINITION: &'static str;

    /// `gbar_msgs/msg/GravityEstimate`, the name ROS 2 tools show.
    fn ros_type_name() -> String {
        format!("{PACKAGE}/msg/{}", Self::NAME)
    }
    /// `gbar_msgs::msg::dds_::GravityEstimate_`, the DDS type name ROS 2 uses on the wire.
    fn dds_type_name() -> String {
        format!("{PACKAGE}::msg::dds_::{}_", Self::NAME)
    }
    /// The REP-2011 type hash (`RIHS01_…`) of the `.msg` file ([`crate::type_hash`]), which
    /// the ROS 2 endpoints announce and recordings carry.
    fn type_hash() -> String {
        crate::type_hash::TypeLibrary::gbar()
            .type_hash(&Self::ros_type_name())
            .expect("the gbar_msgs types reference only known types")
    }
}

/// `builtin_interfaces/Time`: seconds and nanoseconds since the Unix epoch.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    /// From nanoseconds since the Unix epoch (the shared-memory `stamp_ns`). Saturates at the
    /// range of `sec` (year 2038 for the ROS 2 wire format).
    pub fn from_ns(ns: i64) -> Time {
        let sec = ns.div_euclid(1_000_000_000);
        let nanosec = ns.rem_euclid(1_000_000_000) as u32;
        match i32::try_from(sec) {
            Ok(sec) => Time { sec, nanosec },
            Err(_) if sec < 0 => Time {
                sec: i32::MIN,
                nanosec: 0,
            },
            Err(_) => Time {
                sec: i32::MAX,
                nanosec: 999_999_999,
            },
        }
    }

    /// Nanoseconds since the Unix epoch.
    pub fn as_ns(self) -> i64 {
        self.sec as i64 * 1_000_000_000 + self.nanosec as i64
    }

    /// The system clock now.
    pub fn now() -> Time {
        Time::from_ns(now_ns())
    }
}

/// The system clock, nanoseconds since the Unix epoch.
pub fn now_ns() -> i64 {
    match std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH) {
        Ok(d) => i64::try_from(d.as_nanos()).unwrap_or(i64::MAX),
        Err(e) => -i64::try_from(e.duration().as_nanos()).unwrap_or(i64::MAX),
    }
}

/// `AnnihilationEvent.msg`: one annihilation detected on a surface.
///
/// `event_id` numbers the events of a run consecutively from 0 (a gap means a lost event); for
/// a simulated run it is the event's row in the CSV `gbar simulate` writes, not the atom index
/// (atoms that meet no surface leave no event).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AnnihilationEvent {
    pub stamp: Time,
    pub run_id: u32,
    pub event_id: u64,
    pub x_m: f64,
    pub y_m: f64,
    pub z_m: f64,
    /// Detected time since the photodetachment trigger, s.
    pub t_s: f64,
    /// One of the `SURFACE_*` codes; any other value is refused by the estimator.
    pub surface: u8,
}

impl AnnihilationEvent {
    pub const SURFACE_WALL: u8 = Surface::Wall as u8;
    pub const SURFACE_FLOOR: u8 = Surface::Floor as u8;
    pub const SURFACE_CEILING: u8 = Surface::Ceiling as u8;
    pub const SURFACE_DISK_UPPER: u8 = Surface::DiskUpper as u8;
    pub const SURFACE_DISK_LOWER: u8 = Surface::DiskLower as u8;

    /// The message of `event`, numbered `event_id` in run `run_id`.
    pub fn from_event(run_id: u32, event_id: u64, stamp: Time, event: &Event) -> AnnihilationEvent {
        AnnihilationEvent {
            stamp,
            run_id,
            event_id,
            x_m: event.position_m.x,
            y_m: event.position_m.y,
            z_m: event.position_m.z,
            t_s: event.t_s,
            surface: event.surface.code(),
        }
    }

    /// The detector event, or `None` for an unknown surface code.
    pub fn to_event(&self) -> Option<Event> {
        Some(Event {
            event_id: self.event_id,
            position_m: Vec3::new(self.x_m, self.y_m, self.z_m),
            t_s: self.t_s,
            surface: Surface::from_code(self.surface)?,
        })
    }
}

impl RosMessage for AnnihilationEvent {
    const NAME: &'static str = "AnnihilationEvent";
    const DEFINITION: &'static str = ANNIHILATION_EVENT_MSG;
}

/// `GravityEstimate.msg`: the current estimate of g. Before any event is used the estimates
/// are NaN. See [`GravityEstimate::state`] for what the counts say of the run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GravityEstimate {
    pub stamp: Time,
    pub run_id: u32,
    pub n_received: u64,
    pub n_used: u64,
    pub n_rejected: u64,
    pub n_duplicate: u64,
    /// Second copies of an id whose content differs from the first (the first is kept).
    pub n_conflicting: u64,
    /// Ids never received: below the largest seen while the run is open, exact once ended.
    pub n_missing: u64,
    /// The source's end of run was received.
    pub run_ended: bool,
    /// When `run_ended`: the run's events are the ids `0..n_run_events`.
    pub n_run_events: u64,
    /// The likelihood does not vanish at an end of the grid: the intervals are cut there.
    pub truncated: bool,
    pub g_mean_m_s2: f64,
    pub g_std_m_s2: f64,
    pub g_mle_m_s2: f64,
    pub ci68_low_m_s2: f64,
    pub ci68_high_m_s2: f64,
    pub ci95_low_m_s2: f64,
    pub ci95_high_m_s2: f64,
    /// P(g < 0 | events) with a flat prior on ±`sign_prior_limit_m_s2` (NaN before any event).
    pub p_g_negative: f64,
    pub sign_prior_limit_m_s2: f64,
    /// The target relative precision, NaN without one.
    pub target_rel_precision: f64,
    /// Further chamber events to reach it (0 once reached; NaN without a target or estimate).
    pub events_to_target: f64,
    /// How many nuisance parameters (`[estimator] nuisance`) the estimate is marginalised over.
    pub nuisance_count: u8,
    /// A nuisance parameter's posterior is cut at its prior's limit: do not use the interval.
    pub nuisance_at_prior_limit: bool,
    /// The marginal 68 % interval's width over that with the nuisance parameters fixed (NaN
    /// without nuisance parameters, an estimate or a θ-fixed estimate).
    pub nuisance_ci68_width_ratio: f64,
    /// The nuisance parameters' posterior lies on too few nodes (more points needed).
    pub nuisance_coarse: bool,
}

impl GravityEstimate {
    /// The estimator fields of `e` (NaN for `None`); counts are filled in by the caller.
    pub fn with_estimate(mut self, e: Option<&Estimate>) -> GravityEstimate {
        let nan = f64::NAN;
        self.g_mean_m_s2 = e.map_or(nan, |e| e.g_mean_m_s2);
        self.g_std_m_s2 = e.map_or(nan, |e| e.g_std_m_s2);
        self.g_mle_m_s2 = e.map_or(nan, |e| e.g_mle_m_s2);
        self.ci68_low_m_s2 = e.map_or(nan, |e| e.ci68_m_s2.0);
        self.ci68_high_m_s2 = e.map_or(nan, |e| e.ci68_m_s2.1);
        self.ci95_low_m_s2 = e.map_or(nan, |e| e.ci95_m_s2.0);
        self.ci95_high_m_s2 = e.map_or(nan, |e| e.ci95_m_s2.1);
        self
    }

    /// All counts zero, estimates NaN.
    pub fn empty(stamp: Time, run_id: u32) -> GravityEstimate {
        GravityEstimate {
            stamp,
            run_id,
            n_received: 0,
            n_used: 0,
            n_rejected: 0,
            n_duplicate: 0,
            n_conflicting: 0,
            n_missing: 0,
            run_ended: false,
            n_run_events: 0,
            truncated: false,
            g_mean_m_s2: 0.0,
            g_std_m_s2: 0.0,
            g_mle_m_s2: 0.0,
            ci68_low_m_s2: 0.0,
            ci68_high_m_s2: 0.0,
            ci95_low_m_s2: 0.0,
            ci95_high_m_s2: 0.0,
            p_g_negative: f64::NAN,
            sign_prior_limit_m_s2: f64::NAN,
            target_rel_precision: f64::NAN,
            events_to_target: f64::NAN,
            nuisance_count: 0,
            nuisance_at_prior_limit: false,
            nuisance_ci68_width_ratio: f64::NAN,
            nuisance_coarse: false,
        }
        .with_estimate(None)
    }
}

/// What a [`GravityEstimate`] says of its run, most serious first: the one line a shift crew
/// reads before the numbers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunState {
    /// No estimate (the estimate fields are NaN): no event used yet, or the likelihood vanishes
    /// on the whole grid.
    NoEstimate,
    /// Two different events carried the same id (two sources on one run id?).
    Conflict { n_conflicting: u64 },
    /// The run ended, and this many of its events never arrived.
    Incomplete { n_missing: u64, n_run_events: u64 },
    /// The run ended and every one of its events arrived.
    Complete { n_run_events: u64 },
    /// The run is going on (no end of run received); `n_missing` ids below the largest seen
    /// have not arrived (yet).
    Open { n_missing: u64 },
}

impl RunState {
    /// A short label: `COMPLETE`, `INCOMPLETE: 3 of 5000 events missing`, …
    pub fn label(&self) -> String {
        match *self {
            RunState::NoEstimate => {
                "NO ESTIMATE: no event used yet, or the likelihood vanishes on the whole grid".to_string()
            }
            RunState::Conflict { n_conflicting } => format!(
                "CONFLICT: {n_conflicting} event id(s) received with different contents (two sources on one run id?)"
            ),
            RunState::Incomplete {
                n_missing,
                n_run_events,
            } => format!("INCOMPLETE: {n_missing} of the run's {n_run_events} events missing"),
            RunState::Complete { n_run_events } => format!("COMPLETE: all {n_run_events} events of the run"),
            RunState::Open { n_missing: 0 } => "RUN OPEN: no end of run received yet".to_string(),
            RunState::Open { n_missing } => {
                format!("RUN OPEN: no end of run received yet; {n_missing} earlier id(s) not received")
            }
        }
    }

    /// Whether the estimate is that of the whole run, with nothing missing or mixed in.
    pub fn is_complete(&self) -> bool {
        matches!(self, RunState::Complete { .. })
    }
}

impl GravityEstimate {
    /// What the counts and flags say of the run.
    pub fn state(&self) -> RunState {
        if self.n_conflicting > 0 {
            RunState::Conflict {
                n_conflicting: self.n_conflicting,
            }
        } else if self.run_ended && self.n_missing > 0 {
            RunState::Incomplete {
                n_missing: self.n_missing,
                n_run_events: self.n_run_events,
            }
        } else if self.g_mean_m_s2.is_nan() {
            // No event informs the likelihood yet, or it vanishes on the whole grid: the
            // estimate fields are NaN, and the state says so whatever the counts.
            RunState::NoEstimate
        } else if self.run_ended {
            RunState::Complete {
                n_run_events: self.n_run_events,
            }
        } else {
            RunState::Open {
                n_missing: self.n_missing,
            }
        }
    }
}

impl RosMessage for GravityEstimate {
    const NAME: &'static str = "GravityEstimate";
    const DEFINITION: &'static str = GRAVITY_ESTIMATE_MSG;
}

/// `Likelihood.msg`: the normalised ℓ(g) on the grid g_k = g_first + k g_step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Likelihood {
    pub stamp: Time,
    pub run_id: u32,
    pub n_used: u64,
    pub g_first_m_s2: f64,
    pub g_step_m_s2: f64,
    pub likelihood: Vec<f64>,
}

impl Likelihood {
    /// (g, ℓ(g)) for each grid point, g in m/s².
    pub fn points(&self) -> Vec<(f64, f64)> {
        self.likelihood
            .iter()
            .enumerate()
            .map(|(k, l)| (self.g_first_m_s2 + k as f64 * self.g_step_m_s2, *l))
            .collect()
    }
}

impl RosMessage for Likelihood {
    const NAME: &'static str = "Likelihood";
    const DEFINITION: &'static str = LIKELIHOOD_MSG;
}

/// `RunInfo.msg`: announces a run and its validated configuration (before its first event),
/// and ends it (after its last event, `ended`, with the number of events).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RunInfo {
    pub stamp: Time,
    pub run_id: u32,
    pub config_toml: String,
    /// The source has published its last event.
    pub ended: bool,
    /// When `ended`: the run's events are the ids `0..n_events`.
    pub n_events: u64,
    /// When `ended`: the source was stopped before the end of its input.
    pub interrupted: bool,
}

impl RunInfo {
    /// The announcement of run `run_id` (before its first event).
    pub fn start(stamp: Time, run_id: u32, config_toml: String) -> RunInfo {
        RunInfo {
            stamp,
            run_id,
            config_toml,
            ended: false,
            n_events: 0,
            interrupted: false,
        }
    }

    /// The end of the run this announced, after `n_events` events.
    pub fn end(&self, stamp: Time, n_events: u64, interrupted: bool) -> RunInfo {
        RunInfo {
            stamp,
            ended: true,
            n_events,
            interrupted,
            ..self.clone()
        }
    }
}

impl RosMessage for RunInfo {
    const NAME: &'static str = "RunInfo";
    const DEFINITION: &'static str = RUN_INFO_MSG;
}

/// One field of a `.msg` file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MsgField {
    /// `float64`, `builtin_interfaces/Time`, `float64[]`, …
    pub type_name: String,
    pub name: String,
}

/// One constant of a `.msg` file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MsgConstant {
    pub type_name: String,
    pub name: String,
    pub value: String,
}

/// Parse the fields and constants of a `.msg` text (comments and blank lines skipped).
pub fn parse_msg(text: &str) -> Result<(Vec<MsgField>, Vec<MsgConstant>), String> {
    let mut fields = Vec::new();
    let mut constants = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = raw.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let (type_name, rest) = line
            .split_once(char::is_whitespace)
            .ok_or_else(|| format!("line {}: expected `type name`, found `{line}`", i + 1))?;
        let rest = rest.trim();
        if let Some((name, value)) = rest.split_once('=') {
            constants.push(MsgConstant {
                type_name: type_name.to_string(),
                name: name.trim().to_string(),
                value: value.trim().to_string(),
            });
        } else if rest.split_whitespace().count() == 1 {
            fields.push(MsgField {
                type_name: type_name.to_string(),
                name: rest.to_string(),
            });
        } else {
            return Err(format!(
                "line {}: default values are not used in gbar_msgs: `{line}`",
                i + 1
            ));
        }
    }
    Ok((fields, constants))
}
