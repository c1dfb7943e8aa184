//! The names of the live nodes' channels, one source of truth for every transport and file
//! format: iceoryx2 service names (under the configuration's `transport.iox2_prefix`) and ROS 2
//! topic names (DDS adds the `rt/` prefix). `msg/README.md` and `msg/include/gbar_shm.h` document
//! the same names for peers in other languages.

/// iceoryx2 service of the annihilation events (`AnnihilationEvent.msg`).
pub const EVENTS_SERVICE: &str = "gbar/events";
/// iceoryx2 service of the current estimate (`GravityEstimate.msg`).
pub const ESTIMATE_SERVICE: &str = "gbar/estimate";
/// iceoryx2 service of the likelihood over the grid (`Likelihood.msg`).
pub const LIKELIHOOD_SERVICE: &str = "gbar/likelihood";
/// iceoryx2 service of the run's announcement and end (`RunInfo.msg`); its readers are woken
/// through the event service of `gbar/events`.
pub const RUN_INFO_SERVICE: &str = "gbar/run_info";

/// ROS 2 topic of the annihilation events.
pub const EVENTS_TOPIC: &str = "/gbar/events";
/// ROS 2 topic of the current estimate (latched: transient-local).
pub const ESTIMATE_TOPIC: &str = "/gbar/estimate";
/// ROS 2 topic of the likelihood over the grid.
pub const LIKELIHOOD_TOPIC: &str = "/gbar/likelihood";
/// ROS 2 topic of the run's announcement and end.
pub const RUN_INFO_TOPIC: &str = "/gbar/run_info";
