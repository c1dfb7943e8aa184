//! # gbar: simulation and statistical analysis of the GBAR antihydrogen free fall
//!
//! The facade of the workspace: it re-exports the layers under the paths the tests, benches and
//! docs use (`gbar::likelihood`, `gbar::live::estimator`, `gbar::transport::iox2`, …), and holds
//! no code of its own. ARCHITECTURE.md draws the layers:
//!
//! - [`gbar_core`] (`crates/gbar-core`): the physics and statistics of the seed paper (Rousselle,
//!   Cladé, Guellati-Khélifa, Guérout and Reynaud, arXiv:2111.06722) — configuration, physics,
//!   simulator, likelihood, estimators, Fisher information, studies, event CSV files. No
//!   network, no terminal, no drawing.
//! - [`gbar_live`] (`crates/gbar-live`): the live nodes without a transport (source, estimator,
//!   run journal, what the monitor shows), the messages, the channel names, the transport traits.
//! - [`gbar_transport`] (`crates/gbar-transport`): iceoryx2, ROS 2 (ros2-client / RustDDS), MCAP.
//! - [`gbar_launch`] (`crates/gbar-launch`): ROS 2 YAML launch files and the process supervisor.
//!
//! The binary `gbar` (src/main.rs, src/cli/) parses flags, prints, draws the figures and the
//! monitor's terminal, and wires the layers together.

pub use gbar_core;
pub use gbar_launch;
pub use gbar_live;
pub use gbar_transport;

/// The parts of the likelihood, also at the top level (`gbar::current`, `gbar::reflected`, …).
pub use gbar_core::likelihood::{current, disk_count, logistic_gauss, reflected, shadow};
pub use gbar_core::{
    config, constants, estimate, event, fisher, likelihood, nuisance, numerics, physics, shift, simulate, study, text,
};

/// The launch files (`gbar_launch`).
pub use gbar_launch as launch;
/// The live nodes (`gbar_live`).
pub use gbar_live as live;
/// The messages of the live nodes (`gbar_live::msg`).
pub use gbar_live::msg;
/// The transport adapters (`gbar_transport`).
pub use gbar_transport as transport;

/// Adapters to files: event CSV files (core) and MCAP recordings (transport).
pub mod io {
    pub use gbar_core::csv;
    pub use gbar_transport::mcap;
}
