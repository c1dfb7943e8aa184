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
//!
//! Three files: this one holds the validated configuration and its errors, `raw.rs` the file as
//! written (one struct per section, with the defaults), `validate.rs` one validation per section.

pub mod parameters;
mod raw;
mod validate;

use validate::{
    Validator, validate_chamber_and_disks, validate_detector, validate_estimator, validate_nuisance, validate_physics,
    validate_source, validate_source_position, validate_transport,
};

pub use raw::*;

use std::fmt;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// Where a configuration came from, for error messages.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Origin {
    File(PathBuf),
    /// Built in code or read from a string (e.g. a `RunInfo` message).
    Inline,
    /// A configuration with parameters set over it (`by` says how, e.g. `--ros-args -p
    /// estimator.grid_points:=801`).
    Overridden {
        base: Box<Origin>,
        by: String,
    },
}

impl fmt::Display for Origin {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Origin::File(p) => write!(f, "{}", p.display()),
            Origin::Inline => write!(f, "<inline configuration>"),
            Origin::Overridden { base, by } => write!(f, "{base} with {by}"),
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
    offset_m: [f64; 3],
    polarisation_tilt_deg: f64,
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
    /// Position of the source relative to the chamber's axis and the disks' mid-plane, m
    /// (simulated only; [`Config::check_analysable`]).
    pub fn offset_m(&self) -> [f64; 3] {
        self.offset_m
    }
    /// Tilt of the polarisation from its nominal axis in the x–z plane, degrees (simulated only).
    pub fn polarisation_tilt_deg(&self) -> f64 {
        self.polarisation_tilt_deg
    }
    /// The polarisation unit vector ε: x̂ (horizontal) or ẑ (vertical), tilted by
    /// [`Self::polarisation_tilt_deg`] in the x–z plane. Exactly x̂ or ẑ without a tilt
    /// (sin 0 = 0 and cos 0 = 1 exactly).
    pub fn polarisation_vector(&self) -> [f64; 3] {
        let (s, c) = self.polarisation_tilt_deg.to_radians().sin_cos();
        match self.polarisation {
            Polarisation::Horizontal => [c, 0.0, s],
            Polarisation::Vertical => [s, 0.0, c],
        }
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

/// The detector's response (`[detector]`). Validated: resolutions finite and >= 0, the position
/// resolution below a tenth of the chamber's radius (a resolution the size of the chamber is
/// no position at all), the time resolution at most 1 s; efficiencies within [0, 1], not all
/// zero on the chamber, and set only for surfaces the chamber has.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DetectorConfig {
    position_resolution_m: f64,
    time_resolution_s: f64,
    /// Per surface, indexed by [`crate::event::Surface::code`].
    efficiency: [f64; 5],
}

impl DetectorConfig {
    /// Gaussian σ of the reported position along the surface, in m (0: exact).
    pub fn position_resolution_m(&self) -> f64 {
        self.position_resolution_m
    }
    /// Gaussian σ of the reported time, in s (0: exact).
    pub fn time_resolution_s(&self) -> f64 {
        self.time_resolution_s
    }
    /// The probability that an annihilation on `surface` is reported (1: every one).
    pub fn efficiency(&self, surface: crate::event::Surface) -> f64 {
        self.efficiency[surface.code() as usize]
    }
    /// The efficiencies of every surface, indexed by [`crate::event::Surface::code`].
    pub fn efficiencies(&self) -> [f64; 5] {
        self.efficiency
    }
    /// The seed's perfect detector: every annihilation reported at its true point and time.
    pub fn is_perfect(&self) -> bool {
        self.position_resolution_m == 0.0 && self.time_resolution_s == 0.0 && self.efficiency == [1.0; 5]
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
    nuisance: [Option<NuisanceConfig>; MAX_NUISANCE_PARAMETERS],
}

/// Nuisance parameters the estimate may marginalise at most.
pub const MAX_NUISANCE_PARAMETERS: usize = 2;
/// Nodes per nuisance parameter by default (one parameter; each of two), the fewest and the
/// most allowed. Fewer than 5 misjudge even the prior (3 nodes at 0 and ±3 σ give it a spread of
/// 0.3 σ).
pub const DEFAULT_NUISANCE_POINTS: u32 = 15;
pub const DEFAULT_NUISANCE_POINTS_OF_TWO: u32 = 7;
pub const MIN_NUISANCE_POINTS: u32 = 5;
pub const MAX_NUISANCE_POINTS: u32 = 41;
/// The nodes of a nuisance parameter cover its prior's mean ± this many σ.
pub const NUISANCE_SPAN_SIGMAS: f64 = 3.0;

/// A validated `[estimator] nuisance` entry: the parameter, its prior N(mean, sigma²) (mean =
/// the configured value) and its nodes.
#[derive(Debug, Clone, Copy)]
pub struct NuisanceConfig {
    parameter: parameters::Parameter,
    mean: f64,
    sigma: f64,
    points: u32,
}

impl PartialEq for NuisanceConfig {
    fn eq(&self, o: &Self) -> bool {
        (self.parameter.key, self.mean, self.sigma, self.points) == (o.parameter.key, o.mean, o.sigma, o.points)
    }
}

impl NuisanceConfig {
    pub fn parameter(&self) -> &parameters::Parameter {
        &self.parameter
    }
    /// The prior's mean (the configured value), in the key's unit.
    pub fn mean(&self) -> f64 {
        self.mean
    }
    /// The prior's standard deviation, in the key's unit.
    pub fn sigma(&self) -> f64 {
        self.sigma
    }
    pub fn points(&self) -> u32 {
        self.points
    }
    /// The nodes θ_i = mean + σ x_i, x_i uniform on ±[`NUISANCE_SPAN_SIGMAS`], and the log of
    /// their prior weights: the trapezoidal rule of the Gaussian density, normalised over the
    /// nodes (the prior truncated at ±3 σ).
    pub fn nodes(&self) -> Vec<(f64, f64)> {
        let n = self.points as usize;
        let x = |i: usize| NUISANCE_SPAN_SIGMAS * (2.0 * i as f64 / (n - 1) as f64 - 1.0);
        let w: Vec<f64> = (0..n)
            .map(|i| {
                let end = if i == 0 || i == n - 1 { 0.5 } else { 1.0 };
                end * (-0.5 * x(i) * x(i)).exp()
            })
            .collect();
        let total: f64 = w.iter().sum();
        (0..n)
            .map(|i| (self.mean + self.sigma * x(i), (w[i] / total).ln()))
            .collect()
    }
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
    /// The nuisance parameters the estimate marginalises (none by default).
    pub fn nuisance(&self) -> Vec<NuisanceConfig> {
        self.nuisance.iter().flatten().copied().collect()
    }
}

/// A validated experiment configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct Config {
    chamber: ChamberConfig,
    disks: DisksConfig,
    source: SourceConfig,
    physics: PhysicsConfig,
    detector: DetectorConfig,
    estimator: EstimatorConfig,
    transport: TransportConfig,
    raw: RawConfig,
    /// Where it came from (for the errors of a configuration derived from it).
    origin: Origin,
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
    pub fn from_raw(mut raw: RawConfig, origin: Origin) -> Result<Config, ConfigError> {
        // A neutral value written out is the absent key: one text for one experiment (nodes
        // agree on a run, and shards merge, by comparing the configurations' texts).
        if raw.source.offset_m.is_some_and(|o| o.iter().all(|x| *x == 0.0)) {
            raw.source.offset_m = None;
        }
        if raw.source.polarisation_tilt_deg == Some(0.0) {
            raw.source.polarisation_tilt_deg = None;
        }
        let v = Validator { origin: &origin };
        let (chamber, disks) = validate_chamber_and_disks(&v, &raw.chamber, &raw.disks)?;
        let source = validate_source(&v, &raw.source)?;
        validate_source_position(&v, &source, &chamber, &disks)?;
        let physics = validate_physics(&v, &raw.physics)?;
        let detector = validate_detector(&v, &raw.detector, &chamber)?;
        let mut estimator = validate_estimator(&v, &raw.estimator, &physics, &disks)?;
        for (slot, n) in estimator.nuisance.iter_mut().zip(validate_nuisance(&v, &raw)?) {
            *slot = Some(n);
        }
        if estimator.disk_count_term() {
            v.check(
                "estimator.disk_count_term",
                "true",
                detector.efficiencies() == [1.0; 5],
                "the disk-count term needs every atom's fate reported (the atoms a detector misses are not \
                 counted): not with a [detector] efficiency below 1",
            )?;
        }
        let transport = validate_transport(&v, &raw.transport)?;
        Ok(Config {
            transport,
            chamber,
            disks,
            source,
            physics,
            detector,
            estimator,
            raw,
            origin,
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
    pub fn detector(&self) -> &DetectorConfig {
        &self.detector
    }
    pub fn estimator(&self) -> &EstimatorConfig {
        &self.estimator
    }

    /// Whether the likelihood models this configuration. Simulated only, and refused here: a
    /// source offset and a tilt of the polarisation (the likelihood takes the source at the
    /// origin and ε along its axis); a position resolution with quantum reflection or beyond
    /// the position kernel's limit; a time resolution beyond [`MAX_RESOLUTION_OVER_TAU`](crate::likelihood::time_kernel::MAX_RESOLUTION_OVER_TAU) τ (where
    /// its quadrature is validated). Analysing such events with a likelihood that ignores the
    /// effect would give a biased ǧ, so the analyses refuse the configuration, naming the key.
    pub fn check_analysable(&self) -> Result<(), ConfigError> {
        let d = &self.detector;
        let refuse = |key, value: f64, expected: String| {
            Err(ConfigError::Invalid {
                origin: self.origin.clone(),
                key,
                value: value.to_string(),
                expected,
            })
        };
        if self.source.offset_m != [0.0; 3] {
            let [x, y, z] = self.source.offset_m;
            return Err(ConfigError::Invalid {
                origin: self.origin.clone(),
                key: "source.offset_m",
                value: format!("[{x:e}, {y:e}, {z:e}]"),
                expected: "the likelihood takes the source at the origin (on the chamber's axis, midway between the disks): an \
                 offset is simulated only (gbar simulate, gbar source; gbar study systematics measures what one \
                 costs)"
                    .to_string(),
            });
        }
        if self.source.polarisation_tilt_deg != 0.0 {
            return refuse(
                "source.polarisation_tilt_deg",
                self.source.polarisation_tilt_deg,
                "the likelihood takes the polarisation along its nominal axis: a tilt is simulated only (gbar \
                 simulate, gbar source; gbar study systematics measures what one costs)"
                    .to_string(),
            );
        }
        if d.position_resolution_m > 0.0 && self.physics().quantum_reflection() {
            return refuse(
                "detector.position_resolution_m",
                d.position_resolution_m,
                "the likelihood models the detector's position resolution for the direct paths only, not yet \
                 with quantum reflection (physics.quantum_reflection = true): analyse without one of them"
                    .to_string(),
            );
        }
        let max_x = crate::likelihood::position_kernel::MAX_POSITION_RESOLUTION_M;
        if d.position_resolution_m > max_x {
            return refuse(
                "detector.position_resolution_m",
                d.position_resolution_m,
                format!(
                    "the likelihood's model of the position resolution (its boundaries linear over σ) holds up to {} mm",
                    max_x * 1e3
                ),
            );
        }
        let tau = self.source.tau_s;
        let limit = crate::likelihood::time_kernel::MAX_RESOLUTION_OVER_TAU;
        if d.time_resolution_s > 0.0 && tau > 0.0 && d.time_resolution_s > limit * tau {
            return refuse(
                "detector.time_resolution_s",
                d.time_resolution_s,
                format!(
                    "the likelihood models time resolutions up to {limit} × source.tau_s = {:.1} µs",
                    limit * tau * 1e6
                ),
            );
        }
        Ok(())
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

    /// [`Self::analysis_toml_string`] without `[estimator] nuisance`: what a source's run must
    /// agree with. Which parameters the estimate marginalises is the estimator's choice; their
    /// configured values (the priors' means) are in the text.
    pub fn run_toml_string(&self) -> String {
        let mut raw = self.raw.clone();
        raw.transport = RawTransport::default();
        raw.journal = RawJournal::default();
        raw.estimator.nuisance.clear();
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

    /// A copy with parameters set: each `(key, value)` names a key as `section.key`
    /// (`estimator.grid_points`) and gives its value in TOML (or YAML scalar) syntax (`801`,
    /// `0.3`, `true`, `"exact"`; a value that parses as none of them is taken as a string). The
    /// result is validated as a file is, with the same errors, under the origin `by` over this
    /// configuration's. How ROS 2 parameters (`--ros-args -p`, `--params-file`) reach the
    /// configuration.
    pub fn with_parameters(&self, params: &[(String, String)], by: &str) -> Result<Config, ConfigError> {
        let origin = Origin::Overridden {
            base: Box::new(self.origin.clone()),
            by: by.to_string(),
        };
        let refuse = |message: String| ConfigError::Parse {
            origin: origin.clone(),
            message,
        };
        let mut table = toml::Table::try_from(&self.raw).expect("a validated configuration always serialises");
        for (key, value) in params {
            let Some((section, name)) = key.split_once('.') else {
                return Err(refuse(format!(
                    "parameter `{key}`: a configuration key is `section.key`, e.g. `estimator.grid_points`"
                )));
            };
            let value = toml::from_str::<toml::Table>(&format!("v = {value}"))
                .ok()
                .and_then(|mut t| t.remove("v"))
                .unwrap_or_else(|| toml::Value::String(value.clone()));
            match table
                .entry(section.to_string())
                .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            {
                toml::Value::Table(t) => {
                    t.insert(name.to_string(), value);
                }
                _ => return Err(refuse(format!("parameter `{key}`: `{section}` is not a section"))),
            }
        }
        let text = toml::to_string(&table).expect("a table serialises");
        RawConfig::parse(&text, origin.clone())?.validate(origin)
    }

    /// A copy with `edit` applied to the values as written, validated again like a file (origin
    /// inline): how studies derive the variants they scan (another τ, another chamber height).
    pub fn variant(&self, edit: impl FnOnce(&mut RawConfig)) -> Result<Config, ConfigError> {
        let mut raw = self.raw.clone();
        edit(&mut raw);
        Config::from_raw(raw, Origin::Inline)
    }
}
