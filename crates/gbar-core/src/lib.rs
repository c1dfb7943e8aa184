//! # gbar-core: the physics and statistics of the GBAR antihydrogen free fall
//!
//! GBAR times the free fall of ultra-cold antihydrogen atoms: an ion in a trap loses its extra
//! positron to a laser pulse (the start), the neutral atom flies and falls, and annihilates on a
//! surface of the detection chamber (the stop). Two disks around the trap cast a shadow on the
//! chamber whose edges move with g. This crate implements the model and analysis of Rousselle,
//! Cladé, Guellati-Khélifa, Guérout and Reynaud, "Improving the statistical analysis of
//! anti-hydrogen free fall by using near edge events" (arXiv:2111.06722), the *seed paper*.
//!
//! It is the bottom layer of the workspace (see ARCHITECTURE.md): it talks to no network, no
//! terminal and draws nothing; it never prints. Its only file format is the event CSV.
//!
//! Internal units are SI throughout (m, s, kg, m/s²); names carry them (`radius_m`, `tau_s`).
//! Frame: origin at the source, z up, gravity (0, 0, −g); g may be ≤ 0.
//!
//! ## Map of the modules
//! - [`constants`]: physical constants, one place.
//! - [`config`]: the experiment TOML, parsed then validated into [`config::Config`].
//! - [`physics`]: the model. [`physics::geometry`] (chamber, disks, exact first hit of a
//!   ballistic path), [`physics::velocity`] (trap ground state + p-wave recoil: sampling and the
//!   closed-form density), [`physics::photodetachment`] (logistic start time),
//!   [`physics::reflection`] (quantum reflection probability, specular bounce).
//! - [`event`]: surfaces and annihilation events.
//! - [`simulate`]: the seeded, parallel Monte Carlo simulator.
//! - [`likelihood`]: the current J(R, T; g) convolved with the photodetachment spread, `exact`
//!   and `fast` modes, with its parts:
//!   - [`likelihood::current`]: the detection current j0 and the shadow function λ of direct paths;
//!   - [`likelihood::shadow`]: the allowed times of flight of direct paths for a detection point
//!     (the step times of the disks' shadow), computed once per event for every g;
//!   - [`likelihood::reflected`]: the paths with quantum reflections to a chamber point, and
//!     their current;
//!   - [`likelihood::logistic_gauss`]: Gauss rules for the logistic weight, whole and truncated
//!     at a step (the quadrature of the convolution);
//!   - [`likelihood::disk_count`]: the optional disk-count term N_disk ln P_disk(g);
//!   - [`likelihood::time_kernel`], [`likelihood::position_kernel`]: the detector's time and
//!     position resolution; [`likelihood::efficiency`]: its efficiencies, the chamber's mean
//!     efficiency ε̄(g) each event's current is divided by.
//! - [`estimate`]: the running log-likelihood on a g grid, event validation, and the estimators
//!   (ǧ, σ, maximum, credible intervals, support).
//! - [`fisher`]: Fisher information, Cramér–Rao bound, the edge term I2 and the min-max model.
//! - [`study`]: Monte Carlo studies of the estimator (per-draw seeding, shards, summaries;
//!   [`study::resolution`], the detector's resolution against the bound and the edges' gain;
//!   [`study::systematics`], the bias per unit of each model parameter from paired draws).
//! - [`shift`]: what a shift asks: P(ḡ < 0) and the atoms to a target precision.
//! - [`numerics`]: quadrature and small numerical helpers.
//! - [`text`]: input quoted in messages, cut to a readable length.
//! - [`csv`]: event files (read and written).

pub mod config;
pub mod constants;
pub mod csv;
pub mod estimate;
pub mod event;
pub mod fisher;
pub mod likelihood;
pub mod nuisance;
pub mod numerics;
pub mod physics;
pub mod shift;
pub mod simulate;
pub mod study;
pub mod text;
