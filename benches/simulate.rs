//! Simulator throughput, atoms per second, with the paper-walls preset (no quantum reflection):
//! the target is at least 3e6 atoms/s written to CSV on the 2-core machine.
//!
//! Measured in the same run, for ratios:
//! - `baseline_write_bytes`: writing the same CSV bytes (already formatted) to a file, the floor
//!   set by the file system;
//! - `simulate_only`: simulation without output;
//! - `simulate_csv_memory` / `simulate_csv_file`: the `gbar simulate` path to memory and to a file.
//!
//! Run: `cargo bench --bench simulate`.

use std::io::Write;
use std::path::PathBuf;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use gbar::config::Config;
use gbar::io::csv::write_simulation;
use gbar::simulate::Simulator;

const ATOMS: u64 = 1_000_000;

fn simulator(name: &str) -> Simulator {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("launch_configs")
        .join(name);
    Simulator::from_config(&Config::load(&path).expect("preset"))
}

fn bench(c: &mut Criterion) {
    let sim = simulator("paper-walls.toml");
    let sim_qr = simulator("paper-chamber-qr.toml");
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("events.csv");

    let mut bytes = Vec::new();
    write_simulation(&sim, 1, ATOMS, &mut bytes, |_| {}).unwrap();

    let mut g = c.benchmark_group("simulate");
    g.sample_size(10);
    g.throughput(Throughput::Elements(ATOMS));
    g.bench_function("baseline_write_bytes", |b| {
        b.iter(|| {
            let mut f = std::io::BufWriter::with_capacity(1 << 20, std::fs::File::create(&file).unwrap());
            f.write_all(&bytes).unwrap();
            f.flush().unwrap();
        })
    });
    g.bench_function("simulate_only", |b| {
        b.iter(|| sim.run_ordered(1, ATOMS, |e| e.len(), |_, _| Ok::<(), ()>(())).unwrap())
    });
    g.bench_function("simulate_csv_memory", |b| {
        b.iter(|| {
            let mut out = Vec::with_capacity(bytes.len());
            write_simulation(&sim, 1, ATOMS, &mut out, |_| {}).unwrap()
        })
    });
    g.bench_function("simulate_csv_file", |b| {
        b.iter(|| {
            let mut f = std::io::BufWriter::with_capacity(1 << 20, std::fs::File::create(&file).unwrap());
            let s = write_simulation(&sim, 1, ATOMS, &mut f, |_| {}).unwrap();
            f.flush().unwrap();
            s
        })
    });
    g.bench_function("simulate_csv_file_quantum_reflection", |b| {
        b.iter(|| {
            let mut f = std::io::BufWriter::with_capacity(1 << 20, std::fs::File::create(&file).unwrap());
            let s = write_simulation(&sim_qr, 1, ATOMS, &mut f, |_| {}).unwrap();
            f.flush().unwrap();
            s
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
