//! Likelihood throughput: one N = 1000 draw of paper-walls.toml (about 590 chamber events) folded
//! into a 601-point g grid, in `exact` and `fast` modes.
//!
//! Baseline measured in the same run: `j0_only`, the bare direct current j0 evaluated once per
//! (event, grid point), the floor of any mode. Evaluations per second = events × 601 / time.
//! The targets: fast ≥ 2e7 evaluations/s per core; exact draw < 17 ms.
//!
//! `per_event_update_1000_points`: one `Accumulator::add` (a live estimator's update, on one
//! thread) at 1000 grid points, in both modes, without and with quantum reflection.
//!
//! `nuisance_run_n1000`: the analysis of one N = 1000 draw of paper-chamber.toml (fast mode, the
//! configuration's adaptive grid) with θ fixed (the baseline) and with the disk height
//! marginalised (`[estimator] nuisance`, 15 nodes that follow the posterior of θ): the ratio is
//! the cost of the marginalisation, re-layings of the nodes included.
//!
//! `trap_n1000_exact`: the same draw analysis (paper-chamber.toml, exact mode) with the isotropic
//! 1 MHz trap and with per-axis frequencies 0.8, 1.0, 1.3 MHz (the velocity density's harmonic
//! expansion instead of its closed form): the ratio is the per-axis trap's cost.
//!
//! Run: `cargo bench --bench likelihood`.

use std::path::PathBuf;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use gbar::config::{Config, CurrentMode};
use gbar::estimate::{Accumulator, Grid};
use gbar::likelihood::CurrentModel;
use gbar::simulate::{Model, Simulator};

fn bench(c: &mut Criterion) {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("launch_configs/paper-walls.toml");
    let config = Config::load(&path).unwrap();
    let sim = Simulator::from_config(&config);
    let (events, _) = sim.simulate(1, 1000);
    let chamber: Vec<_> = events
        .iter()
        .filter(|e| e.event.surface.is_chamber())
        .map(|e| e.event)
        .collect();
    let grid = Grid::from_config(&config);
    let all: Vec<_> = events.iter().map(|e| e.event).collect();
    let evaluations = (chamber.len() * grid.len()) as u64;

    let mut g = c.benchmark_group("likelihood_draw_n1000");
    g.sample_size(10);
    g.throughput(Throughput::Elements(evaluations));
    let model = Model::from_config(&config);
    let cm = CurrentModel::new(model, CurrentMode::Exact, 0.0);
    let prepared: Vec<_> = chamber.iter().map(|e| cm.prepare(e)).collect();
    g.bench_function("j0_only", |b| {
        b.iter(|| {
            let mut s = 0.0;
            for p in &prepared {
                for &gk in &grid.g_m_s2 {
                    s += cm.j0(p, p.t_s, gk);
                }
            }
            s
        })
    });
    for mode in [CurrentMode::Fast, CurrentMode::Exact] {
        g.bench_function(format!("{mode}"), |b| {
            b.iter(|| {
                let mut acc = Accumulator::new(CurrentModel::new(model, mode, 0.0), grid.clone());
                acc.add_batch(&all);
                acc.estimate().unwrap().g_mean_m_s2
            })
        });
    }
    g.finish();

    // Per-event update cost of a live accumulator (one `add`), 1000 grid points, each mode, with
    // and without quantum reflection (closed chamber presets).
    let mut g = c.benchmark_group("per_event_update_1000_points");
    for (preset, label) in [("paper-chamber.toml", "no_qr"), ("paper-chamber-qr.toml", "qr")] {
        let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("launch_configs")
            .join(preset);
        let config = Config::load(&path).unwrap();
        let sim = Simulator::from_config(&config);
        let (events, _) = sim.simulate(2, 2000);
        let chamber: Vec<_> = events
            .iter()
            .filter(|e| e.event.surface.is_chamber())
            .map(|e| e.event)
            .collect();
        let grid = Grid::uniform(8.81, 10.81, 1000);
        g.throughput(Throughput::Elements(1000));
        for mode in [CurrentMode::Fast, CurrentMode::Exact] {
            let current = CurrentModel::from_config_with_mode(&config, mode);
            let mut acc = Accumulator::new(current, grid.clone());
            let mut i = 0;
            g.bench_function(format!("{mode}_{label}"), |b| {
                b.iter(|| {
                    i = (i + 1) % chamber.len();
                    acc.add(&chamber[i])
                })
            });
        }
    }
    g.finish();

    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("launch_configs/paper-chamber.toml");
    let base = Config::load(&path).unwrap();
    let fixed = base.variant(|raw| raw.estimator.mode = CurrentMode::Fast).unwrap();
    let marginal = fixed
        .variant(|raw| {
            raw.estimator.nuisance = vec![gbar::config::RawNuisance {
                key: "disks.height_m".into(),
                sigma: 1e-3,
                points: Some(15),
            }]
        })
        .unwrap();
    let (events, _) = Simulator::from_config(&fixed).simulate(3, 1000);
    let all: Vec<_> = events.iter().map(|e| e.event).collect();
    let mut g = c.benchmark_group("nuisance_run_n1000");
    g.sample_size(10);
    for (label, config) in [("fixed_theta", &fixed), ("disks_height_15_nodes", &marginal)] {
        let template = Accumulator::from_config(config);
        g.bench_function(label, |b| {
            b.iter(|| {
                let mut acc = template.clone();
                acc.add_batch(&all);
                acc.estimate().unwrap().g_mean_m_s2
            })
        });
    }
    g.finish();

    // A trap with per-axis frequencies (a real Paul trap's 0.8, 1.0, 1.3 MHz) against the
    // isotropic 1 MHz trap: one N = 1000 draw of paper-chamber.toml analysed in its `exact` mode
    // on its 601-point grid, as `gbar estimate` does. The ratio is the cost of the density's
    // harmonic expansion against the closed form (issue 17: within 2×).
    let per_axis = base
        .variant(|raw| {
            raw.source.trap_frequency_hz = None;
            raw.source.trap_frequencies_hz = Some([0.8e6, 1.0e6, 1.3e6]);
        })
        .unwrap();
    let mut g = c.benchmark_group("trap_n1000_exact");
    g.sample_size(10);
    for (label, config) in [("isotropic_1MHz", &base), ("per_axis_0.8_1.0_1.3MHz", &per_axis)] {
        let (events, _) = Simulator::from_config(config).simulate(4, 1000);
        let all: Vec<_> = events.iter().map(|e| e.event).collect();
        let template = Accumulator::from_config(config);
        g.bench_function(label, |b| {
            b.iter(|| {
                let mut acc = template.clone();
                acc.add_batch(&all);
                acc.estimate().unwrap().g_mean_m_s2
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
