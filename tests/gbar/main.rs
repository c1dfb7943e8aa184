//! Integration tests of gbar: one test binary, one module per area, the shared helpers in
//! `support`.
//!
//! Every statistical test uses a fixed seed and a tolerance derived from the expected Monte Carlo
//! error (stated next to it). The biggest checks are `#[ignore]`d: run them with
//! `cargo nextest run --run-ignored ignored-only` (or `cargo test -- --ignored`).

mod bad_input;
mod chaos;
mod cli;
mod config;
mod crash;
mod current;
mod detector;
mod efficiency;
mod figures;
mod fisher;
mod geometry;
mod intervals;
mod lab;
mod launch;
mod likelihood;
mod live;
mod mcap;
mod monitor;
mod msg;
mod nuisance;
mod position_resolution;
mod reflection;
mod ros_args;
mod shift;
mod simulate;
mod study;
mod systematics;
mod time_resolution;
mod transports;
mod trust;
mod velocity;

mod support;

pub(crate) use support::{chi2, chi2_limit, gl, preset, preset_path};
