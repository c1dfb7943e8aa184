//! Experiment configuration: the TOML file, parsed ([`RawConfig`]) then validated ([`Config`]).
//!
//! Two stages, as in ripgrep's flag handling: [`RawConfig`] mirrors the file one to one (serde,
//! unknown keys refused), and [`Config::from_raw`] checks every value and builds a [`Config`]
//! whose fields cannot hold an invalid value (they are private and only readable). Every error
//! names the file and the key (`chamber.radius_m`), the value found and what was expected.
//!
//! Units are SI and are part of every key name (`radius_m`, `tau_s`, `g_m_s2`); the one exception
//! demanded by usage is `excess_energy_ueV` (micro-electronvolts), converted on validation.
//!
//! ```toml
//! [chamber]
//! radius_m = 0.25
//! floor_z_m = -0.30      # optional: no key, no floor
//! ceiling_z_m = 0.30     # optional: no key, no ceiling
//! [disks]
//! radius_m = 0.02        # 0 = no disks
//! height_m = 0.01        # disks at z = +height and z = -height
//! [source]
//! trap_frequency_hz = 1.0e6           # or trap_frequencies_hz = [fx, fy, fz]
//! excess_energy_ueV = 30.0
//! polarisation = "horizontal"         # or "vertical"
//! tau_s = 200e-6
//! [physics]
//! g_m_s2 = 9.81
//! quantum_reflection = false
//! max_reflections = 1000
//! [estimator]
//! g_min_m_s2 = 8.81
//! g_max_m_s2 = 10.81
//! grid_points = 601
//! mode = "exact"                      # or "fast"
//! ```

use std::fmt;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::constants::{ELEMENTARY_CHARGE_C, QR_SCATTERING_LENGTH_PERFECT_MIRROR_M};

/// Where a configuration came from, for error messages.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Origin {
    File(PathBuf),
    /// Built in code or read from a string (e.g. a `RunInfo` message).
    Inline,
}

impl fmt::Display for Origin {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Origin::File(p) => write!(f, "{}", p.display()),
            Origin::Inline => write!(f, "<inline configuration>"),
        }
    }
}

/// Why a configuration was refused.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{origin}: cannot read the file: {source}")]
    Io {
        origin: Origin,
        #[source]
        source: std::io::Error,
    },
    /// Syntax error, unknown key or wrong type; toml's message names the key and the line.
    #[error("{origin}: {message}")]
    Parse { origin: Origin, message: String },
    /// A value of the right type outside its allowed range.
    #[error("{origin}: key `{key}` = {value}: {expected}")]
    Invalid {
        origin: Origin,
        key: &'static str,
        value: String,
        expected: String,
    },
}

/// Laser polarisation ε of the photodetachment laser.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Polarisation {
    /// ε = x̂: recoils preferably horizontal, between the disks (the seed's default).
    Horizontal,
    /// ε = ẑ.
    Vertical,
}

/// Evaluation of the current convolved with the photodetachment time spread (see `likelihood`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CurrentMode {
    /// Piecewise numerical convolution between the step times.
    Exact,
    /// The seed's J_τ approximation: J0 times the logistic-smoothed steps.
    Fast,
}

impl std::str::FromStr for CurrentMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "exact" => Ok(CurrentMode::Exact),
            "fast" => Ok(CurrentMode::Fast),
            other => Err(format!("unknown mode `{other}`, expected `exact` or `fast`")),
        }
    }
}

impl fmt::Display for CurrentMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            CurrentMode::Exact => "exact",
            CurrentMode::Fast => "fast",
        })
    }
}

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
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trap_frequencies_hz: Option<[f64; 3]>,
    #[allow(non_snake_case)]
    #[serde(rename = "excess_energy_ueV")]
    pub excess_energy_uev: f64,
    pub polarisation: Polarisation,
    pub tau_s: f64,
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
fn default_g_limits(g_min_m_s2: f64, g_max_m_s2: f64) -> (f64, f64) {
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

/// Chamber surfaces: a vertical cylinder around the source, optionally closed by a floor and a
/// ceiling. Validated: `radius_m > 0`, `floor_z_m < -disk height`, `ceiling_z_m > disk height`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChamberConfig {
    radius_m: f64,
    floor_z_m: Option<f64>,
    ceiling_z_m: Option<f64>,
}

impl ChamberConfig {
    pub fn radius_m(&self) -> f64 {
        self.radius_m
    }
    pub fn floor_z_m(&self) -> Option<f64> {
        self.floor_z_m
    }
    pub fn ceiling_z_m(&self) -> Option<f64> {
        self.ceiling_z_m
    }
}

/// The two disks at z = ±height. Validated: `0 <= radius_m < chamber radius`, `height_m > 0`
/// when `radius_m > 0`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DisksConfig {
    radius_m: f64,
    height_m: f64,
}

impl DisksConfig {
    pub fn radius_m(&self) -> f64 {
        self.radius_m
    }
    pub fn height_m(&self) -> f64 {
        self.height_m
    }
    /// Disks of zero radius are no disks.
    pub fn present(&self) -> bool {
        self.radius_m > 0.0
    }
}

/// The ion source and the photodetachment. Validated: frequencies > 0, energy >= 0, τ >= 0.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SourceConfig {
    trap_frequencies_hz: [f64; 3],
    excess_energy_j: f64,
    polarisation: Polarisation,
    tau_s: f64,
}

impl SourceConfig {
    /// Trap frequency per axis (x, y, z), in Hz.
    pub fn trap_frequencies_hz(&self) -> [f64; 3] {
        self.trap_frequencies_hz
    }
    /// Whether the trap is isotropic (the closed-form velocity density applies).
    pub fn is_isotropic(&self) -> bool {
        let [fx, fy, fz] = self.trap_frequencies_hz;
        fx == fy && fy == fz
    }
    /// Excess energy δE taken by the positron, in J.
    pub fn excess_energy_j(&self) -> f64 {
        self.excess_energy_j
    }
    pub fn polarisation(&self) -> Polarisation {
        self.polarisation
    }
    /// Logistic scale τ of the photodetachment time, in s.
    pub fn tau_s(&self) -> f64 {
        self.tau_s
    }
}

/// Gravity and quantum reflection. Validated: g finite (any sign) with |g| ≤ [`MAX_ABS_G_M_S2`], |b| > 0.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PhysicsConfig {
    g_m_s2: f64,
    quantum_reflection: bool,
    max_reflections: u32,
    qr_scattering_length_m: f64,
}

impl PhysicsConfig {
    /// The g the simulator uses, in m/s² (positive: atoms fall down).
    pub fn g_m_s2(&self) -> f64 {
        self.g_m_s2
    }
    pub fn quantum_reflection(&self) -> bool {
        self.quantum_reflection
    }
    pub fn max_reflections(&self) -> u32 {
        self.max_reflections
    }
    pub fn qr_scattering_length_m(&self) -> f64 {
        self.qr_scattering_length_m
    }
}

/// The g grid and the evaluation of the likelihood. Validated: `g_min < g_max`, finite, within
/// ±[`MAX_ABS_G_M_S2`], 2 ≤ `grid_points` ≤ [`MAX_GRID_POINTS`] with distinct points, background
/// >= 0.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EstimatorConfig {
    g_min_m_s2: f64,
    g_max_m_s2: f64,
    grid_points: u32,
    mode: CurrentMode,
    background_per_m2_s: f64,
    adaptive: bool,
    g_limits_m_s2: (f64, f64),
    multiple_reflection_density_per_m2_s: Option<f64>,
    multiple_reflection_map: bool,
    disk_count_term: bool,
}

impl EstimatorConfig {
    pub fn g_min_m_s2(&self) -> f64 {
        self.g_min_m_s2
    }
    pub fn g_max_m_s2(&self) -> f64 {
        self.g_max_m_s2
    }
    pub fn grid_points(&self) -> u32 {
        self.grid_points
    }
    pub fn mode(&self) -> CurrentMode {
        self.mode
    }
    pub fn background_per_m2_s(&self) -> f64 {
        self.background_per_m2_s
    }
    pub fn adaptive(&self) -> bool {
        self.adaptive
    }
    /// The range the adaptive grid may cover (see `RawEstimator::g_limits_m_s2`).
    pub fn g_limits_m_s2(&self) -> (f64, f64) {
        self.g_limits_m_s2
    }
    /// The adaptive grid's limits when it is adaptive, `None` for the fixed grid (what
    /// `Accumulator::with_settings` takes).
    pub fn adaptive_limits_m_s2(&self) -> Option<(f64, f64)> {
        self.adaptive.then_some(self.g_limits_m_s2)
    }
    pub fn multiple_reflection_density_per_m2_s(&self) -> Option<f64> {
        self.multiple_reflection_density_per_m2_s
    }
    /// Whether the multiple-reflection density is a map (else uniform).
    pub fn multiple_reflection_map(&self) -> bool {
        self.multiple_reflection_map
    }
    /// Whether disk events add ln P_disk(g) to the likelihood.
    pub fn disk_count_term(&self) -> bool {
        self.disk_count_term
    }
}

/// A validated experiment configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct Config {
    chamber: ChamberConfig,
    disks: DisksConfig,
    source: SourceConfig,
    physics: PhysicsConfig,
    estimator: EstimatorConfig,
    transport: TransportConfig,
    raw: RawConfig,
}

/// The largest ROS 2 / DDS domain id (the RTPS port formula overflows above it).
pub const MAX_ROS_DOMAIN_ID: u16 = 232;

/// The largest |g| a configuration may give (simulated g and the grid's ends), m/s²: about a
/// hundred times the Earth's, far beyond any hypothesis on antimatter gravity, and small enough
/// that the grid's step (g_max − g_min)/(grid_points − 1) is always a finite number.
pub const MAX_ABS_G_M_S2: f64 = 1000.0;

/// The most points the g grid may have. Each event costs O(grid points), the log-likelihood
/// is held per point, and the live nodes' `Likelihood` message carries ℓ on every point (the
/// iceoryx2 service is sized for it): 100 000 points are 800 kB a message, far finer than any
/// estimate needs (the default is 601).
pub const MAX_GRID_POINTS: u32 = 100_000;

/// Where the live nodes talk. Validated: a prefix usable in file names, a domain id ≤ 232,
/// interface addresses that parse.
#[derive(Debug, Clone, PartialEq)]
pub struct TransportConfig {
    iox2_prefix: String,
    ros_domain_id: Option<u16>,
    dds_interfaces: Vec<std::net::IpAddr>,
}

impl TransportConfig {
    pub fn iox2_prefix(&self) -> &str {
        &self.iox2_prefix
    }
    /// The configured domain id, if the file names one.
    pub fn ros_domain_id(&self) -> Option<u16> {
        self.ros_domain_id
    }
    pub fn dds_interfaces(&self) -> &[std::net::IpAddr] {
        &self.dds_interfaces
    }
}

impl Config {
    /// Read, parse and validate a TOML file.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let origin = Origin::File(path.to_path_buf());
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            origin: origin.clone(),
            source,
        })?;
        Self::from_toml_str(&text, origin)
    }

    /// Parse and validate TOML text.
    pub fn from_toml_str(text: &str, origin: Origin) -> Result<Config, ConfigError> {
        RawConfig::parse(text, origin.clone())?.validate(origin)
    }

    /// Check every value of `raw`.
    pub fn from_raw(raw: RawConfig, origin: Origin) -> Result<Config, ConfigError> {
        let v = Validator { origin: &origin };
        let (chamber, disks) = validate_chamber_and_disks(&v, &raw.chamber, &raw.disks)?;
        let source = validate_source(&v, &raw.source)?;
        let physics = validate_physics(&v, &raw.physics)?;
        let estimator = validate_estimator(&v, &raw.estimator, &physics, &disks)?;
        let transport = validate_transport(&v, &raw.transport)?;
        Ok(Config {
            transport,
            chamber,
            disks,
            source,
            physics,
            estimator,
            raw,
        })
    }

    pub fn chamber(&self) -> &ChamberConfig {
        &self.chamber
    }
    pub fn disks(&self) -> &DisksConfig {
        &self.disks
    }
    pub fn source(&self) -> &SourceConfig {
        &self.source
    }
    pub fn physics(&self) -> &PhysicsConfig {
        &self.physics
    }
    pub fn estimator(&self) -> &EstimatorConfig {
        &self.estimator
    }
    pub fn transport(&self) -> &TransportConfig {
        &self.transport
    }

    /// The journal settings.
    pub fn journal(&self) -> &RawJournal {
        &self.raw.journal
    }

    /// The part of the configuration that decides the physics and the analysis (everything but
    /// `[transport]` and `[journal]`), as TOML: two nodes agree on a run when these texts are equal.
    pub fn analysis_toml_string(&self) -> String {
        let mut raw = self.raw.clone();
        raw.transport = RawTransport::default();
        raw.journal = RawJournal::default();
        toml::to_string(&raw).expect("a validated configuration always serialises")
    }

    /// The values as written (a copy to modify and validate again, e.g. to override g).
    pub fn raw(&self) -> &RawConfig {
        &self.raw
    }

    /// The validated configuration as TOML text (published as `RunInfo.config_toml`).
    pub fn to_toml_string(&self) -> String {
        toml::to_string(&self.raw).expect("a validated configuration always serialises")
    }

    /// A copy with another simulated g (validated like the file's value).
    pub fn with_g(&self, g_m_s2: f64) -> Result<Config, ConfigError> {
        self.variant(|raw| raw.physics.g_m_s2 = g_m_s2)
    }

    /// A copy with `edit` applied to the values as written, validated again like a file (origin
    /// inline): how studies derive the variants they scan (another τ, another chamber height).
    pub fn variant(&self, edit: impl FnOnce(&mut RawConfig)) -> Result<Config, ConfigError> {
        let mut raw = self.raw.clone();
        edit(&mut raw);
        Config::from_raw(raw, Origin::Inline)
    }
}

struct Validator<'a> {
    origin: &'a Origin,
}

/// A physically meaningful acceleration: finite, |g| <= [`MAX_ABS_G_M_S2`].
fn physical(g: f64) -> bool {
    g.is_finite() && g.abs() <= MAX_ABS_G_M_S2
}

/// `[chamber]` and `[disks]`: positive sizes, disks inside the chamber, floor and ceiling
/// beyond the disks.
fn validate_chamber_and_disks(
    v: &Validator<'_>,
    c: &RawChamber,
    d: &RawDisks,
) -> Result<(ChamberConfig, DisksConfig), ConfigError> {
    v.check(
        "chamber.radius_m",
        c.radius_m,
        c.radius_m.is_finite() && c.radius_m > 0.0,
        "expected a finite radius > 0",
    )?;

    v.check(
        "disks.radius_m",
        d.radius_m,
        d.radius_m.is_finite() && d.radius_m >= 0.0,
        "expected a finite radius >= 0 (0 = no disks)",
    )?;
    v.check(
        "disks.radius_m",
        d.radius_m,
        d.radius_m < c.radius_m,
        &format!(
            "the disks must be narrower than the chamber (chamber.radius_m = {})",
            c.radius_m
        ),
    )?;
    v.check(
        "disks.height_m",
        d.height_m,
        d.height_m.is_finite() && d.height_m >= 0.0,
        "expected a finite height >= 0",
    )?;
    if d.radius_m > 0.0 {
        v.check(
            "disks.height_m",
            d.height_m,
            d.height_m > 0.0,
            "disks of non-zero radius need a height > 0 (the source sits between them)",
        )?;
    }
    let disk_h = if d.radius_m > 0.0 { d.height_m } else { 0.0 };
    if let Some(f) = c.floor_z_m {
        v.check(
            "chamber.floor_z_m",
            f,
            f.is_finite() && f < 0.0,
            "the floor must lie below the source (z < 0)",
        )?;
        v.check(
            "chamber.floor_z_m",
            f,
            f < -disk_h,
            &format!("the floor must lie below the lower disk (z < -{disk_h})"),
        )?;
    }
    if let Some(cz) = c.ceiling_z_m {
        v.check(
            "chamber.ceiling_z_m",
            cz,
            cz.is_finite() && cz > 0.0,
            "the ceiling must lie above the source (z > 0)",
        )?;
        v.check(
            "chamber.ceiling_z_m",
            cz,
            cz > disk_h,
            &format!("the ceiling must lie above the upper disk (z > {disk_h})"),
        )?;
    }

    Ok((
        ChamberConfig {
            radius_m: c.radius_m,
            floor_z_m: c.floor_z_m,
            ceiling_z_m: c.ceiling_z_m,
        },
        DisksConfig {
            radius_m: d.radius_m,
            height_m: d.height_m,
        },
    ))
}

/// `[source]`: one trap frequency or three, the excess energy, the photodetachment τ.
fn validate_source(v: &Validator<'_>, s: &RawSource) -> Result<SourceConfig, ConfigError> {
    let freqs = match (s.trap_frequency_hz, s.trap_frequencies_hz) {
        (Some(_), Some(_)) => {
            return Err(v.invalid(
                "source.trap_frequencies_hz",
                "given",
                "give either source.trap_frequency_hz or source.trap_frequencies_hz, not both",
            ));
        }
        (None, None) => {
            return Err(v.invalid(
                "source.trap_frequency_hz",
                "missing",
                "expected the trap frequency in Hz (or trap_frequencies_hz = [fx, fy, fz])",
            ));
        }
        (Some(f), None) => {
            v.check(
                "source.trap_frequency_hz",
                f,
                f.is_finite() && f > 0.0,
                "expected a finite frequency > 0",
            )?;
            [f; 3]
        }
        (None, Some(fs)) => {
            for f in fs {
                v.check(
                    "source.trap_frequencies_hz",
                    f,
                    f.is_finite() && f > 0.0,
                    "expected three finite frequencies > 0",
                )?;
            }
            fs
        }
    };
    v.check(
        "source.excess_energy_ueV",
        s.excess_energy_uev,
        s.excess_energy_uev.is_finite() && s.excess_energy_uev >= 0.0,
        "expected a finite energy >= 0",
    )?;
    v.check(
        "source.tau_s",
        s.tau_s,
        s.tau_s.is_finite() && s.tau_s >= 0.0,
        "expected a finite time scale >= 0",
    )?;

    Ok(SourceConfig {
        trap_frequencies_hz: freqs,
        excess_energy_j: s.excess_energy_uev * 1e-6 * ELEMENTARY_CHARGE_C,
        polarisation: s.polarisation,
        tau_s: s.tau_s,
    })
}

/// `[physics]`: g and the quantum-reflection scattering length.
fn validate_physics(v: &Validator<'_>, p: &RawPhysics) -> Result<PhysicsConfig, ConfigError> {
    v.check(
        "physics.g_m_s2",
        p.g_m_s2,
        physical(p.g_m_s2),
        &format!("expected a finite acceleration (any sign) with |g| <= {MAX_ABS_G_M_S2} m/s²"),
    )?;
    v.check(
        "physics.qr_scattering_length_m",
        p.qr_scattering_length_m,
        p.qr_scattering_length_m.is_finite() && p.qr_scattering_length_m > 0.0,
        "expected a finite length > 0",
    )?;

    Ok(PhysicsConfig {
        g_m_s2: p.g_m_s2,
        quantum_reflection: p.quantum_reflection,
        max_reflections: p.max_reflections,
        qr_scattering_length_m: p.qr_scattering_length_m,
    })
}

/// `[estimator]`: the grid (range, points, resolution, adaptive limits), the densities, and the
/// disk-count term (which needs disks and no quantum reflection: `p`, `d` are validated).
fn validate_estimator(
    v: &Validator<'_>,
    e: &RawEstimator,
    p: &PhysicsConfig,
    d: &DisksConfig,
) -> Result<EstimatorConfig, ConfigError> {
    v.check(
        "estimator.g_min_m_s2",
        e.g_min_m_s2,
        physical(e.g_min_m_s2),
        &format!("expected a finite acceleration with |g| <= {MAX_ABS_G_M_S2} m/s²"),
    )?;
    v.check(
        "estimator.g_max_m_s2",
        e.g_max_m_s2,
        physical(e.g_max_m_s2) && e.g_max_m_s2 > e.g_min_m_s2,
        &format!(
            "expected a finite value > estimator.g_min_m_s2 = {} with |g| <= {MAX_ABS_G_M_S2} m/s²",
            e.g_min_m_s2
        ),
    )?;
    v.check(
        "estimator.grid_points",
        e.grid_points,
        (2..=MAX_GRID_POINTS).contains(&e.grid_points),
        &format!("expected 2 to {MAX_GRID_POINTS} grid points (the Likelihood message carries every point)"),
    )?;
    if e.adaptive {
        v.check(
            "estimator.grid_points",
            e.grid_points,
            e.grid_points >= MIN_ADAPTIVE_GRID_POINTS,
            &format!(
                "expected at least {MIN_ADAPTIVE_GRID_POINTS} points for the adaptive grid, which narrows to about ±9 σ of the posterior (fewer leave the posterior unresolved, and its intervals wrong); or adaptive = false for a coarse fixed grid"
            ),
        )?;
    }
    let g_limits_m_s2 = match e.g_limits_m_s2.as_deref() {
        None => default_g_limits(e.g_min_m_s2, e.g_max_m_s2),
        Some(&[lo, hi]) => {
            v.check(
                "estimator.g_limits_m_s2",
                format!("[{lo}, {hi}]"),
                physical(lo) && physical(hi) && lo <= e.g_min_m_s2 && hi >= e.g_max_m_s2,
                &format!(
                    "expected [low, high] with |g| <= {MAX_ABS_G_M_S2} m/s² holding the grid [g_min_m_s2, g_max_m_s2] = [{}, {}]",
                    e.g_min_m_s2, e.g_max_m_s2
                ),
            )?;
            (lo, hi)
        }
        Some(other) => {
            return Err(v.invalid(
                "estimator.g_limits_m_s2",
                format!("{other:?}"),
                "expected two numbers, [low, high]",
            ));
        }
    };
    // Neighbouring grid points must be distinct numbers: the step at least a few units in
    // the last place of the largest |g| of the grid.
    let step = (e.g_max_m_s2 - e.g_min_m_s2) / f64::from(e.grid_points - 1);
    let largest = e.g_min_m_s2.abs().max(e.g_max_m_s2.abs()).max(1.0);
    v.check(
        "estimator.grid_points",
        e.grid_points,
        step.is_finite() && step >= 4.0 * f64::EPSILON * largest,
        &format!(
            "the grid step (g_max_m_s2 - g_min_m_s2) / (grid_points - 1) = {step:e} m/s² is below the floating-point resolution at {largest} m/s²: fewer points or a wider range"
        ),
    )?;
    v.check(
        "estimator.background_per_m2_s",
        e.background_per_m2_s,
        e.background_per_m2_s.is_finite() && e.background_per_m2_s >= 0.0,
        "expected a finite density >= 0",
    )?;
    if let Some(f) = e.multiple_reflection_density_per_m2_s {
        v.check(
            "estimator.multiple_reflection_density_per_m2_s",
            f,
            f.is_finite() && f >= 0.0,
            "expected a finite density >= 0",
        )?;
    }
    if e.disk_count_term {
        v.check(
            "estimator.disk_count_term",
            "true",
            !p.quantum_reflection,
            "the disk-count term is modelled without quantum reflection only (set physics.quantum_reflection = false)",
        )?;
        v.check(
            "estimator.disk_count_term",
            "true",
            d.radius_m > 0.0,
            "the disk-count term needs disks (disks.radius_m > 0)",
        )?;
    }

    Ok(EstimatorConfig {
        g_min_m_s2: e.g_min_m_s2,
        g_max_m_s2: e.g_max_m_s2,
        grid_points: e.grid_points,
        mode: e.mode,
        background_per_m2_s: e.background_per_m2_s,
        adaptive: e.adaptive,
        g_limits_m_s2,
        multiple_reflection_density_per_m2_s: e.multiple_reflection_density_per_m2_s,
        multiple_reflection_map: e.multiple_reflection_map,
        disk_count_term: e.disk_count_term,
    })
}

/// `[transport]`: the iceoryx2 prefix, the ROS 2 domain, the DDS interface addresses.
fn validate_transport(v: &Validator<'_>, t: &RawTransport) -> Result<TransportConfig, ConfigError> {
    v.check(
        "transport.iox2_prefix",
        &t.iox2_prefix,
        !t.iox2_prefix.is_empty()
            && t.iox2_prefix.len() <= 64
            && t.iox2_prefix
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b"_-.".contains(&b)),
        "expected 1 to 64 characters among A-Z a-z 0-9 _ - . (it starts file names)",
    )?;
    if let Some(id) = t.ros_domain_id {
        v.check(
            "transport.ros_domain_id",
            id,
            id <= MAX_ROS_DOMAIN_ID,
            &format!("expected a domain id 0..={MAX_ROS_DOMAIN_ID} (the RTPS port formula)"),
        )?;
    }
    let mut dds_interfaces = Vec::with_capacity(t.dds_interfaces.len());
    for a in &t.dds_interfaces {
        match a.parse::<std::net::IpAddr>() {
            // An address named twice is one interface (two would make RustDDS bind 0.0.0.0).
            Ok(ip) if dds_interfaces.contains(&ip) => {}
            Ok(std::net::IpAddr::V4(ip)) if !(ip.is_unspecified() || ip.is_multicast() || ip.is_broadcast()) => {
                dds_interfaces.push(std::net::IpAddr::V4(ip))
            }
            Ok(ip) => {
                return Err(v.invalid(
                    "transport.dds_interfaces",
                    ip,
                    "expected the IPv4 address of a local interface, e.g. \"127.0.0.1\" (not 0.0.0.0, a multicast or broadcast address, or IPv6, which gbar's DDS set-up does not use)",
                ));
            }
            Err(_) => {
                return Err(v.invalid(
                    "transport.dds_interfaces",
                    a,
                    "expected IP addresses of local interfaces, e.g. [\"127.0.0.1\"]",
                ));
            }
        }
    }
    v.check(
        "transport.dds_interfaces",
        "[]",
        !dds_interfaces.is_empty(),
        "expected at least one interface address (\"127.0.0.1\" for this machine only)",
    )?;

    Ok(TransportConfig {
        iox2_prefix: t.iox2_prefix.clone(),
        ros_domain_id: t.ros_domain_id,
        dds_interfaces,
    })
}

impl Validator<'_> {
    /// The refusal of `key` = `value`: a long number is shown in exponent form (1e300, not
    /// 301 digits), other values cut to [`crate::text::EXCERPT_CHARS`] characters.
    fn invalid(&self, key: &'static str, value: impl fmt::Display, expected: &str) -> ConfigError {
        let value = value.to_string();
        let value = match value.parse::<f64>() {
            Ok(x) if value.len() > 24 => format!("{x:e}"),
            _ => crate::text::excerpt(&value).into_owned(),
        };
        ConfigError::Invalid {
            origin: self.origin.clone(),
            key,
            value,
            expected: expected.to_string(),
        }
    }

    fn check(&self, key: &'static str, value: impl fmt::Display, ok: bool, expected: &str) -> Result<(), ConfigError> {
        if ok {
            Ok(())
        } else {
            Err(self.invalid(key, value, expected))
        }
    }
}
