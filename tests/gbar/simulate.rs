//! The simulator: reproducibility, consistency of each event, and the seed's reference fractions.

use gbar::event::Surface;
use gbar::physics::photodetachment::logistic_cdf;
use gbar::simulate::{Fate, Simulator, Summary};
use rayon::prelude::*;

use crate::preset;

#[test]
fn parallel_run_equals_the_atom_by_atom_run() {
    let sim = Simulator::from_config(&preset("paper-chamber-qr.toml"));
    let atoms = 40_000; // more than two chunks
    let (events, summary) = sim.simulate(99, atoms);
    let mut seq = Vec::new();
    let mut seq_summary = Summary::default();
    sim.simulate_range(99, 0, atoms, &mut seq, &mut seq_summary);
    assert_eq!(events, seq);
    assert_eq!(summary, seq_summary);
    assert_eq!(summary.atoms, atoms);
    // A different seed gives different events.
    let (other, _) = sim.simulate(100, 1000);
    assert_ne!(other[..10], events[..10]);
}

#[test]
fn every_event_lies_on_its_surface_and_is_consistent() {
    for name in ["paper-walls.toml", "paper-chamber.toml", "paper-chamber-qr.toml"] {
        let sim = Simulator::from_config(&preset(name));
        let geo = sim.model.geometry;
        let (events, summary) = sim.simulate(3, 100_000);
        assert_eq!(summary.escaped, 0);
        assert_eq!(events.len() as u64, summary.atoms);
        for e in &events {
            let ev = &e.event;
            assert!(
                geo.on_surface(ev.surface, &ev.position_m, 1e-12),
                "{name}: event {} off {:?}: {:?}",
                ev.event_id,
                ev.surface,
                ev.position_m
            );
            assert!(e.tof_s > 0.0 && ev.t_s.is_finite());
            if e.reflections == 0 {
                // A direct path from the axis: horizontal distance = |v_h| t, and the launch
                // velocity rebuilt from (R, t) leads back to R first.
                assert!(
                    gbar::current::lambda(&sim.model, ev.surface, &ev.position_m, e.tof_s, sim.model.g_m_s2)
                        || !ev.surface.is_chamber()
                );
            }
        }
        if !sim.model.reflection.enabled {
            assert!(events.iter().all(|e| e.reflections == 0));
        }
    }
}

#[test]
fn detected_time_minus_time_of_flight_is_logistic() {
    // t_s − tof_s = t0: Kolmogorov–Smirnov against θ_τ. The critical value at α = 1e-3 is
    // 1.95/√n.
    let config = preset("paper-walls.toml");
    let sim = Simulator::from_config(&config);
    let tau = config.source().tau_s();
    let (events, _) = sim.simulate(8, 50_000);
    let mut t0: Vec<f64> = events.iter().map(|e| e.event.t_s - e.tof_s).collect();
    t0.sort_by(f64::total_cmp);
    let n = t0.len() as f64;
    let d = t0.iter().enumerate().map(|(i, &x)| {
        let f = logistic_cdf(x, tau);
        (f - i as f64 / n).abs().max(((i + 1) as f64 / n - f).abs())
    });
    let d = d.fold(0.0, f64::max);
    assert!(d < 1.95 / n.sqrt(), "KS distance {d}");
}

#[test]
fn quantum_reflection_reproduces_the_seed_fractions() {
    // Seed paper, Section V: about 66 % of atoms reach the chamber surfaces, about 18 % of those
    // were reflected first. The seed rounds to the percent; the Monte Carlo error at 4e5 atoms is
    // 0.08 % (chamber) and 0.07 % (reflected), so ±1 % tests the model, not the noise.
    let sim = Simulator::from_config(&preset("paper-chamber-qr.toml"));
    let (_, s) = sim.simulate(2021, 400_000);
    let pc = s.chamber_fraction();
    let fr = s.chamber_reflected_fraction();
    assert!((pc - 0.66).abs() < 0.01, "chamber fraction {pc}");
    assert!((fr - 0.18).abs() < 0.01, "reflected fraction {fr}");
    assert!(s.count(Surface::DiskUpper) > 0 && s.count(Surface::DiskLower) > 0 && s.count(Surface::Floor) > 0);
}

#[test]
fn negative_and_zero_gravity_are_simulated() {
    let config = preset("paper-chamber-qr.toml");
    for g in [-9.81, 0.0] {
        let sim = Simulator::from_config(&config.with_g(g).unwrap());
        let (events, s) = sim.simulate(4, 50_000);
        assert_eq!(s.escaped, 0);
        let geo = sim.model.geometry;
        for e in &events {
            assert!(geo.on_surface(e.event.surface, &e.event.position_m, 1e-12));
        }
        if g < 0.0 {
            // Atoms fall upwards: the ceiling takes what the floor took for g > 0.
            assert!(s.count(Surface::Ceiling) > 10 * s.count(Surface::Floor).max(1), "{s:?}");
        } else {
            // Straight lines: symmetric up/down up to the noise (5σ of a binomial split).
            let (c, f) = (s.count(Surface::Ceiling) as f64, s.count(Surface::Floor) as f64);
            assert!((c - f).abs() < 5.0 * (c + f).sqrt(), "ceiling {c} vs floor {f}");
        }
    }
}

#[test]
fn an_exactly_vertical_launch_in_an_open_chamber_escapes() {
    let sim = Simulator::from_config(&preset("paper-walls.toml").with_g(9.81).unwrap());
    let mut rng = gbar::simulate::atom_rng(0, 0);
    // Straight down through the hole of... no: the disks block the axis, so go through (0,0) with
    // the disks removed.
    let mut m = sim.model;
    m.geometry.disk_radius_m = 0.0;
    let sim = Simulator::new(m);
    let fate = sim.follow(&mut rng, gbar::physics::geometry::Vec3::new(0.0, 0.0, -1.0), 0.0, 0);
    assert_eq!(fate, Fate::Escaped);
}

#[test]
fn a_simulation_inside_a_parallel_loop_finishes_with_the_same_events() {
    // Found writing the coverage tests: `Simulator::simulate` called from rayon workers (one
    // simulation per draw in a parallel loop) waited for chunks queued behind the workers' own
    // jobs, and the pool deadlocked with every worker waiting. Run in a thread with a deadline
    // so that a regression fails instead of hanging.
    let config = crate::preset("paper-walls.toml");
    let sim = Simulator::from_config(&config);
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let inside: Vec<_> = (0..8u64)
            .into_par_iter()
            .map(|d| sim.simulate(500 + d, 20_000))
            .collect();
        tx.send((sim, inside)).ok();
    });
    let (sim, inside) = rx
        .recv_timeout(std::time::Duration::from_secs(120))
        .expect("simulations inside a parallel loop did not finish in 120 s (deadlock)");
    for (d, (events, summary)) in inside.iter().enumerate() {
        let (alone, alone_summary) = sim.simulate(500 + d as u64, 20_000);
        assert_eq!(events, &alone, "draw {d}: events differ");
        assert_eq!(summary, &alone_summary, "draw {d}: counts differ");
    }
}

#[test]
fn a_source_offset_moves_every_path_and_a_tilt_turns_the_recoil() {
    // [source] offset_m and polarisation_tilt_deg (simulated only). Without disks, floor or
    // ceiling, a vertical offset z0 moves each path by z0 and nothing else: the same seed gives
    // the same events, each z higher by z0 (the wall is vertical).
    use gbar::physics::velocity::VelocityModel;
    let walls = preset("paper-walls.toml");
    let open = walls.variant(|r| r.disks.radius_m = 0.0).unwrap();
    let z0 = 3e-3;
    let moved = open.variant(|r| r.source.offset_m = Some([0.0, 0.0, z0])).unwrap();
    let (a, _) = Simulator::from_config(&open).simulate(7, 2000);
    let (b, _) = Simulator::from_config(&moved).simulate(7, 2000);
    assert_eq!(a.len(), b.len());
    for (a, b) in a.iter().zip(&b) {
        let (pa, pb) = (a.event.position_m, b.event.position_m);
        assert_eq!(
            (a.event.t_s, a.event.surface, pa.x, pa.y),
            (b.event.t_s, b.event.surface, pb.x, pb.y)
        );
        assert!((pb.z - pa.z - z0).abs() < 1e-15, "{a:?} {b:?}");
    }
    // The analyses refuse an offset or a tilt, naming the key; the simulation takes them.
    let e = moved.check_analysable().unwrap_err().to_string();
    assert!(e.contains("source.offset_m") && e.contains("simulated only"), "{e}");
    // A source outside the gap between the disks is refused.
    let e = walls
        .variant(|r| r.source.offset_m = Some([0.0, 0.0, 0.011]))
        .unwrap_err()
        .to_string();
    assert!(e.contains("between the disks"), "{e}");
    // The tilt: the p-wave recoil's second moments v_r² (I/5 + 2 ε εᵀ/5) turn with ε = (cos α, 0,
    // sin α). 200 000 draws with the trap's spread subtracted: each moment to about 0.3 %.
    let alpha = 30f64.to_radians();
    let tilted = walls.variant(|r| r.source.polarisation_tilt_deg = Some(30.0)).unwrap();
    let e = tilted.check_analysable().unwrap_err().to_string();
    assert!(e.contains("source.polarisation_tilt_deg"), "{e}");
    let m = VelocityModel::from_config(&tilted);
    let eps = [alpha.cos(), 0.0, alpha.sin()];
    let perp = [-alpha.sin(), 0.0, alpha.cos()];
    let mut rng = <rand_xoshiro::Xoshiro256PlusPlus as rand::SeedableRng>::seed_from_u64(5);
    let n = 200_000;
    let (mut along, mut across) = (0.0, 0.0);
    for _ in 0..n {
        let v = m.sample(&mut rng);
        along += (v.x * eps[0] + v.z * eps[2]).powi(2);
        across += (v.x * perp[0] + v.z * perp[2]).powi(2);
    }
    let s2 = m.sigma_m_s[0].powi(2);
    let vr2 = m.recoil_m_s.powi(2);
    let (along, across) = ((along / n as f64 - s2) / vr2, (across / n as f64 - s2) / vr2);
    assert!((along - 0.6).abs() < 0.01, "⟨(n·ε)²⟩ = {along}, 3/5 expected");
    assert!((across - 0.2).abs() < 0.01, "⟨(n·ε⊥)²⟩ = {across}, 1/5 expected");
    // No tilt: exactly the nominal axis.
    assert_eq!(
        VelocityModel::from_config(&walls).polarisation,
        gbar::physics::geometry::Vec3::x()
    );
}
