//! The configuration file as written: one struct per section, serde, unknown keys refused,
//! the defaults of every optional key.

use serde::{Deserialize, Serialize};

use crate::constants::QR_SCATTERING_LENGTH_PERFECT_MIRROR_M;

use super::*;

/// `[chamber]` as written in the file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawChamber {
    pub radius_m: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub floor_z_m: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ceiling_z_m: Option<f64>,
}

/// `[disks]` as written in the file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawDisks {
    pub radius_m: f64,
    pub height_m: f64,
}

/// `[source]` as written in the file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawSource {
    /// Isotropic trap frequency f, in Hz.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trap_frequency_hz: Option<f64>,
    /// Per-axis trap frequencies (fx, fy, fz), in Hz; excludes `trap_frequency_hz`.
    #[serde(default, skip_serializing_if = "Option::is_none", deserialize_with = "three_numbers")]
    pub trap_frequencies_hz: Option<[f64; 3]>,
    #[allow(non_snake_case)]
    #[serde(rename = "excess_energy_ueV")]
    pub excess_energy_uev: f64,
    pub polarisation: Polarisation,
    pub tau_s: f64,
    /// Position of the source (the ion trap) relative to the chamber's axis and the disks'
    /// mid-plane, (x, y, z) in m. Absent: the origin, where the likelihood takes it. Simulated
    /// only: the analyses refuse an offset (`gbar study systematics` measures what one costs).
    #[serde(default, skip_serializing_if = "Option::is_none", deserialize_with = "three_numbers")]
    pub offset_m: Option<[f64; 3]>,
    /// Tilt α of the laser polarisation from its nominal axis, in degrees, in the x–z plane:
    /// horizontal ε = (cos α, 0, sin α), vertical ε = (sin α, 0, cos α). Absent: 0. Simulated only,
    /// as `offset_m`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub polarisation_tilt_deg: Option<f64>,
}

/// An array of exactly three numbers (a TOML array of four would otherwise lose its fourth
/// without a word).
fn three_numbers<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<[f64; 3]>, D::Error> {
    let v: Vec<f64> = Deserialize::deserialize(d)?;
    <[f64; 3]>::try_from(v.as_slice())
        .map(Some)
        .map_err(|_| serde::de::Error::custom(format!("expected an array of 3 numbers (x, y, z), not {}", v.len())))
}

/// `[physics]` as written in the file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawPhysics {
    pub g_m_s2: f64,
    #[serde(default)]
    pub quantum_reflection: bool,
    /// Cap on the number of quantum reflections the simulator follows for one atom.
    #[serde(default = "default_max_reflections")]
    pub max_reflections: u32,
    /// |b|, imaginary part of the scattering length of the surfaces, in m.
    #[serde(default = "default_scattering_length")]
    pub qr_scattering_length_m: f64,
}

/// `[detector]` as written in the file: how the detector reports an annihilation. Absent (or all
/// defaults): the perfect detector of the seed, which reports the true point and time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawDetector {
    /// Standard deviation of the reported position along the surface, in m: z and the azimuthal
    /// arc on the wall, x and y on the floor, the ceiling and the disks (Gaussian, truncated to
    /// the surface). 0: exact.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub position_resolution_m: f64,
    /// Standard deviation of the reported time, in s (Gaussian). 0: exact.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub time_resolution_s: f64,
    /// Probability that an annihilation on the wall is reported, 0 to 1. 1: every one.
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub efficiency_wall: f64,
    /// The same on the floor.
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub efficiency_floor: f64,
    /// The same on the ceiling.
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub efficiency_ceiling: f64,
    /// The same on the two disks.
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub efficiency_disks: f64,
}

fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

fn one() -> f64 {
    1.0
}

fn is_one(x: &f64) -> bool {
    *x == 1.0
}

impl Default for RawDetector {
    fn default() -> RawDetector {
        RawDetector {
            position_resolution_m: 0.0,
            time_resolution_s: 0.0,
            efficiency_wall: 1.0,
            efficiency_floor: 1.0,
            efficiency_ceiling: 1.0,
            efficiency_disks: 1.0,
        }
    }
}

impl RawDetector {
    /// The perfect detector (what an absent section means).
    pub fn is_perfect(&self) -> bool {
        self.position_resolution_m == 0.0
            && self.time_resolution_s == 0.0
            && [
                self.efficiency_wall,
                self.efficiency_floor,
                self.efficiency_ceiling,
                self.efficiency_disks,
            ]
            .iter()
            .all(is_one)
    }
}

/// `[estimator]` as written in the file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawEstimator {
    #[serde(default = "default_g_min")]
    pub g_min_m_s2: f64,
    #[serde(default = "default_g_max")]
    pub g_max_m_s2: f64,
    #[serde(default = "default_grid_points")]
    pub grid_points: u32,
    #[serde(default = "default_mode")]
    pub mode: CurrentMode,
    /// Uniform detector background, events per m² of chamber surface per s.
    #[serde(default)]
    pub background_per_m2_s: f64,
    /// Let the grid follow the posterior (default): it starts on [g_min_m_s2, g_max_m_s2],
    /// widens up to `g_limits_m_s2` while the likelihood reaches an end, and narrows (same
    /// number of points) where the posterior is narrow. `false`: the fixed grid, which can cut
    /// the likelihood of a short run (the estimate then says `truncated`).
    #[serde(default = "default_adaptive")]
    pub adaptive: bool,
    /// The range the adaptive grid may cover, m/s²: the prior's support. No key = from half
    /// to twice Earth's g, of the grid's sign (and at least [g_min_m_s2,
    /// g_max_m_s2]; a grid across 0 is not widened).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub g_limits_m_s2: Option<Vec<f64>>,
    /// With quantum reflection: the density floor standing for paths with two or more
    /// reflections, m⁻² s⁻¹ per atom; no key = computed from the model (see `likelihood`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub multiple_reflection_density_per_m2_s: Option<f64>,
    /// With quantum reflection: that density as a map over each surface's position and the time
    /// (simulated at the configuration's g, scaled with g; see `likelihood::MultipleReflectionMap`)
    /// instead of one uniform value.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub multiple_reflection_map: bool,
    /// Add N_disk ln P_disk(g) to the likelihood (number of atoms known; no quantum reflection).
    #[serde(default)]
    pub disk_count_term: bool,
    /// Up to two parameters of the model known only to a Gaussian prior, which the estimate
    /// marginalises (see [`crate::nuisance`]); none by default.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub nuisance: Vec<RawNuisance>,
}

/// One entry of `[estimator] nuisance`: a parameter of the model
/// ([`super::parameters::PARAMETERS`]) known to a Gaussian prior around its configured value.
///
/// ```toml
/// [estimator]
/// nuisance = [{ key = "disks.height_m", sigma = 0.5e-3 }]
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawNuisance {
    /// The parameter's configuration key, e.g. `"disks.height_m"`.
    pub key: String,
    /// The prior's standard deviation, in the key's unit (m, µeV, Hz, s).
    pub sigma: f64,
    /// Nodes of the parameter, uniform over ±[`NUISANCE_SPAN_SIGMAS`] σ at the start (odd, so
    /// that the configured value is one); no key = [`DEFAULT_NUISANCE_POINTS`] for one
    /// parameter, [`DEFAULT_NUISANCE_POINTS_OF_TWO`] each for two (their product is analysed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub points: Option<u32>,
}

impl Default for RawEstimator {
    fn default() -> Self {
        RawEstimator {
            g_min_m_s2: default_g_min(),
            g_max_m_s2: default_g_max(),
            grid_points: default_grid_points(),
            mode: default_mode(),
            background_per_m2_s: 0.0,
            adaptive: default_adaptive(),
            g_limits_m_s2: None,
            multiple_reflection_density_per_m2_s: None,
            multiple_reflection_map: false,
            disk_count_term: false,
            nuisance: Vec::new(),
        }
    }
}

fn default_max_reflections() -> u32 {
    1000
}
fn default_scattering_length() -> f64 {
    QR_SCATTERING_LENGTH_PERFECT_MIRROR_M
}
fn default_g_min() -> f64 {
    8.81
}
fn default_g_max() -> f64 {
    10.81
}
fn default_adaptive() -> bool {
    true
}
/// The fewest points the adaptive grid may have: it narrows to about ±9 σ of the posterior
/// (within e^-40 of its maximum, 1.5 times that with its margin), so 101 points keep about 3 per
/// σ (601, the default, about 22).
pub const MIN_ADAPTIVE_GRID_POINTS: u32 = 101;

/// The adaptive grid's default range: [G0/2, 2 G0] for a grid of positive g (mirrored for a
/// negative one), widened to hold the starting grid; a grid across g = 0 stays where it is.
/// (ALPHA-g measured ḡ/g = 0.75 ± 0.13 ± 0.16, Nature 621, 716 (2023): half to twice Earth's g
/// holds every value not already excluded.)
pub(super) fn default_g_limits(g_min_m_s2: f64, g_max_m_s2: f64) -> (f64, f64) {
    let (near, far) = (0.5 * crate::constants::G0_M_S2, 2.0 * crate::constants::G0_M_S2);
    if g_min_m_s2 > 0.0 {
        (g_min_m_s2.min(near), g_max_m_s2.max(far))
    } else if g_max_m_s2 < 0.0 {
        (g_min_m_s2.min(-far), g_max_m_s2.max(-near))
    } else {
        (g_min_m_s2, g_max_m_s2)
    }
}
fn default_grid_points() -> u32 {
    601
}
fn default_mode() -> CurrentMode {
    CurrentMode::Exact
}

/// `[transport]` as written: where the live nodes talk (see `msg/README.md`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawTransport {
    /// Prefix of every iceoryx2 file (services, nodes); different prefixes never see each other.
    #[serde(default = "default_iox2_prefix")]
    pub iox2_prefix: String,
    /// ROS 2 domain id; no key = the `ROS_DOMAIN_ID` environment variable, else 0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ros_domain_id: Option<u16>,
    /// IP addresses of the interfaces DDS may use for discovery and traffic. The default is
    /// loopback only: a lab machine must not multicast on its networks unasked.
    #[serde(default = "default_dds_interfaces")]
    pub dds_interfaces: Vec<String>,
}

impl RawJournal {
    pub fn dir(&self) -> Option<&str> {
        self.dir.as_deref()
    }
    pub fn fsync(&self) -> Fsync {
        self.fsync
    }
}

impl Default for RawTransport {
    fn default() -> Self {
        RawTransport {
            iox2_prefix: default_iox2_prefix(),
            ros_domain_id: None,
            dds_interfaces: default_dds_interfaces(),
        }
    }
}

fn default_iox2_prefix() -> String {
    "gbar_".to_string()
}
fn default_dds_interfaces() -> Vec<String> {
    vec!["127.0.0.1".to_string()]
}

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

/// `[journal]` as written: the estimator's run journal (see `live::journal`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawJournal {
    /// Directory of the journal files; no key = no journal unless `--journal-dir` is given.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dir: Option<String>,
    /// `event` (default), `burst` or `never`.
    #[serde(default = "default_fsync")]
    pub fsync: Fsync,
}

fn default_fsync() -> Fsync {
    Fsync::Event
}

/// The whole file as written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawConfig {
    pub chamber: RawChamber,
    pub disks: RawDisks,
    pub source: RawSource,
    pub physics: RawPhysics,
    #[serde(default, skip_serializing_if = "RawDetector::is_perfect")]
    pub detector: RawDetector,
    #[serde(default)]
    pub estimator: RawEstimator,
    #[serde(default)]
    pub transport: RawTransport,
    #[serde(default, skip_serializing_if = "is_default_journal")]
    pub journal: RawJournal,
}

fn is_default_journal(j: &RawJournal) -> bool {
    j.dir.is_none() && j.fsync == default_fsync()
}

impl RawConfig {
    /// Parse TOML text; `origin` is only used in error messages.
    pub fn parse(text: &str, origin: Origin) -> Result<Self, ConfigError> {
        toml::from_str(text).map_err(|e| ConfigError::Parse {
            origin,
            // toml quotes the offending line: each line of its message is cut, except the list
            // of what was expected (the keys or variants of our own sections, a bounded text).
            message: e
                .to_string()
                .trim_end()
                .lines()
                .map(|line| match line.find(", expected ") {
                    Some(at) => format!("{}{}", crate::text::excerpt(&line[..at]), &line[at..]),
                    None => crate::text::excerpt(line).into_owned(),
                })
                .collect::<Vec<_>>()
                .join("\n"),
        })
    }

    /// Validate into a [`Config`].
    pub fn validate(self, origin: Origin) -> Result<Config, ConfigError> {
        Config::from_raw(self, origin)
    }
}
