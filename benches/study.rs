//! `gbar study dispersion --atoms 1000 --draws 300` with paper-walls.toml, exact and fast modes
//! (the library path the command takes), beside the simulation of the same draws alone as the
//! baseline measured in the same run.
//!
//! Run: `cargo bench --bench study`.

use std::path::PathBuf;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use gbar::config::{Config, CurrentMode};
use gbar::estimate::Grid;
use gbar::likelihood::CurrentModel;
use gbar::simulate::{Simulator, Summary};
use gbar::study::{Study, draw_seed};
use rayon::prelude::*;

const DRAWS: u64 = 300;
const ATOMS: u64 = 1000;

fn bench(c: &mut Criterion) {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("launch_configs/paper-walls.toml");
    let config = Config::load(&path).unwrap();
    let mut g = c.benchmark_group("study_dispersion_n1000_300_draws");
    g.sample_size(10);
    g.throughput(Throughput::Elements(DRAWS));
    let sim = Simulator::from_config(&config);
    g.bench_function("baseline_simulate_only", |b| {
        b.iter(|| {
            (0..DRAWS)
                .into_par_iter()
                .map(|d| {
                    let mut events = Vec::new();
                    sim.simulate_range(draw_seed(1, ATOMS, d), 0, ATOMS, &mut events, &mut Summary::default());
                    events.len()
                })
                .sum::<usize>()
        })
    });
    for mode in [CurrentMode::Fast, CurrentMode::Exact] {
        let study = Study {
            simulator: sim,
            current: CurrentModel::from_config_with_mode(&config, mode),
            grid: Grid::from_config(&config),
            adaptive_limits_m_s2: None,
            disk_count_term: false,
            nuisance: None,
            seed: 1,
            selection: gbar::study::Selection::All,
        };
        g.bench_function(format!("{mode}"), |b| {
            b.iter(|| {
                (0..DRAWS)
                    .into_par_iter()
                    .map(|d| study.draw(ATOMS, d).unwrap().g_mean_m_s2)
                    .sum::<f64>()
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
