//! Integration tests of gbar: one test binary, one module per part, shared helpers here.
//!
//! Every statistical test uses a fixed seed and a tolerance derived from the expected Monte Carlo
//! error (stated next to it). The biggest checks are `#[ignore]`d: run them with
//! `cargo nextest run --run-ignored ignored-only` (or `cargo test -- --ignored`).

mod bad_input;
mod chaos;
mod cli;
mod config;
mod current;
mod fisher;
mod geometry;
mod intervals;
mod likelihood;
mod live;
mod monitor;
mod msg;
mod reflection;
mod simulate;
mod study;
mod trust;
mod velocity;

use std::path::PathBuf;

use gbar::config::Config;

/// Path of a shipped preset in launch_configs/.
pub fn preset_path(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("launch_configs")
        .join(name)
}

/// A shipped preset, validated.
pub fn preset(name: &str) -> Config {
    Config::load(&preset_path(name)).unwrap_or_else(|e| panic!("{e}"))
}

/// Gauss–Legendre rule on [a, b].
pub fn gl(n: usize, a: f64, b: f64) -> Vec<(f64, f64)> {
    let (x, w) = gbar::numerics::gauss_legendre(n);
    x.iter()
        .zip(&w)
        .map(|(x, w)| (0.5 * (a + b) + 0.5 * (b - a) * x, 0.5 * (b - a) * w))
        .collect()
}

/// Pearson χ² of observed counts against expected counts; bins expected below 5 are pooled
/// into one. Returns (χ², degrees of freedom).
pub fn chi2(observed: &[f64], expected: &[f64]) -> (f64, usize) {
    let (mut o_pool, mut e_pool) = (0.0, 0.0);
    let mut chi2 = 0.0;
    let mut bins = 0usize;
    for (&o, &e) in observed.iter().zip(expected) {
        if e < 5.0 {
            o_pool += o;
            e_pool += e;
        } else {
            chi2 += (o - e) * (o - e) / e;
            bins += 1;
        }
    }
    if e_pool >= 5.0 {
        chi2 += (o_pool - e_pool) * (o_pool - e_pool) / e_pool;
        bins += 1;
    }
    (chi2, bins.saturating_sub(1))
}

/// Upper bound for a χ² with `dof` degrees of freedom that a correct model exceeds with
/// probability below about 1e-4 (normal approximation plus margin: dof + 4.5 √(2 dof)).
pub fn chi2_limit(dof: usize) -> f64 {
    dof as f64 + 4.5 * (2.0 * dof as f64).sqrt()
}
