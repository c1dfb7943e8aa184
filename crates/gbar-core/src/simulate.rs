//! Monte Carlo event simulator: N atoms in, one annihilation event per atom out.
//!
//! Each atom i of a run with seed S draws from its own random stream, seeded from (S, i) only
//! ([`atom_rng`]), so a run is reproducible bit for bit whatever the number of threads or the
//! chunking, and the live source node can generate atom i alone. Per atom, in this order: the
//! initial velocity (3 normal + 2 uniform variates), the photodetachment time t0 (1 uniform), then
//! one uniform per surface met while quantum reflection is on.
//!
//! The trajectory is followed exactly from surface to surface ([`Geometry::first_hit`]); at each
//! hit the atom is quantum-reflected with probability |r|²(v⊥) (specular bounce) up to the
//! configured cap, and otherwise annihilates there. Disk annihilations are events too. The
//! detector then reports the annihilation with its resolution ([`Detector::report`]) or misses
//! it ([`Detector::detects`], the efficiency of the surface): its draws come last, so runs with
//! and without a detector share their trajectories. `tof_s` stays the truth. An event's
//! `event_id` here is its atom's index, so a missed atom leaves a gap; what a detector reports
//! (the CSV of `gbar simulate`, the live source) is numbered consecutively.

use rand::{Rng, RngExt, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;
use rayon::prelude::*;

use crate::config::Config;
use crate::event::{Event, SimEvent, Surface};
use crate::numerics::splitmix64;
use crate::physics::detector::Detector;
use crate::physics::geometry::{Face, Geometry, Vec3};
use crate::physics::photodetachment::Photodetachment;
use crate::physics::reflection::{QuantumReflection, specular};
use crate::physics::velocity::VelocityModel;

/// Everything the simulation needs, built from a validated [`Config`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Model {
    pub geometry: Geometry,
    pub velocity: VelocityModel,
    pub photodetachment: Photodetachment,
    pub reflection: QuantumReflection,
    /// What the detector reports of each annihilation.
    pub detector: Detector,
    /// Gravity acceleration used by the simulator, m/s² (acceleration (0, 0, −g)).
    pub g_m_s2: f64,
    /// Where the atoms start: the source's position, m (`source.offset_m`; the origin unless a
    /// study of its tolerance moves it).
    pub source_m: Vec3,
}

impl Model {
    pub fn from_config(config: &Config) -> Model {
        Model {
            geometry: Geometry::from_config(config),
            velocity: VelocityModel::from_config(config),
            photodetachment: Photodetachment {
                tau_s: config.source().tau_s(),
            },
            reflection: QuantumReflection::from_config(config),
            detector: Detector::from_config(config),
            g_m_s2: config.physics().g_m_s2(),
            source_m: Vec3::from(config.source().offset_m()),
        }
    }
}

/// The random stream of atom `index` in a run with `seed`.
#[inline]
pub fn atom_rng(seed: u64, index: u64) -> Xoshiro256PlusPlus {
    Xoshiro256PlusPlus::seed_from_u64(splitmix64(seed).wrapping_add(index.wrapping_mul(0x9E37_79B9_7F4A_7C15)))
}

/// The fate of one atom.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Fate {
    Annihilated(SimEvent),
    /// Never meets a surface: only an exactly vertical launch in a chamber without floor or
    /// ceiling (probability zero in exact arithmetic). Counted, not written.
    Escaped,
    /// Annihilated where the detector missed it (its efficiency): the truth, counted, not
    /// written.
    Undetected(SimEvent),
}

/// Counts of a simulated run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Summary {
    pub atoms: u64,
    /// Reported annihilations (the events) per surface, indexed by [`Surface::code`].
    pub per_surface: [u64; 5],
    /// Annihilations the detector missed, per surface.
    pub undetected: [u64; 5],
    /// Chamber events (wall, floor, ceiling) that were reflected at least once before.
    pub chamber_reflected: u64,
    pub escaped: u64,
}

impl Summary {
    pub fn add(&mut self, fate: &Fate) {
        self.atoms += 1;
        match fate {
            Fate::Annihilated(e) => {
                self.per_surface[e.event.surface.code() as usize] += 1;
                if e.event.surface.is_chamber() && e.reflections > 0 {
                    self.chamber_reflected += 1;
                }
            }
            Fate::Escaped => self.escaped += 1,
            Fate::Undetected(e) => self.undetected[e.event.surface.code() as usize] += 1,
        }
    }

    pub fn merge(&mut self, other: &Summary) {
        self.atoms += other.atoms;
        for (a, b) in self.per_surface.iter_mut().zip(other.per_surface) {
            *a += b;
        }
        for (a, b) in self.undetected.iter_mut().zip(other.undetected) {
            *a += b;
        }
        self.chamber_reflected += other.chamber_reflected;
        self.escaped += other.escaped;
    }

    pub fn count(&self, s: Surface) -> u64 {
        self.per_surface[s.code() as usize]
    }

    /// Events on the chamber surfaces (wall + floor + ceiling).
    pub fn chamber(&self) -> u64 {
        self.count(Surface::Wall) + self.count(Surface::Floor) + self.count(Surface::Ceiling)
    }

    /// Annihilations on the chamber surfaces the detector missed.
    pub fn chamber_undetected(&self) -> u64 {
        [Surface::Wall, Surface::Floor, Surface::Ceiling]
            .iter()
            .map(|s| self.undetected[s.code() as usize])
            .sum()
    }

    /// Fraction of atoms whose annihilation on `s` is reported.
    pub fn fraction(&self, s: Surface) -> f64 {
        self.count(s) as f64 / self.atoms.max(1) as f64
    }

    /// Fraction of atoms reported on the chamber (the P_c of the seed with a perfect detector).
    pub fn chamber_fraction(&self) -> f64 {
        self.chamber() as f64 / self.atoms.max(1) as f64
    }

    /// Fraction of chamber events that were quantum-reflected first.
    pub fn chamber_reflected_fraction(&self) -> f64 {
        self.chamber_reflected as f64 / self.chamber().max(1) as f64
    }
}

/// Atoms per work unit of the parallel simulator (a unit of scheduling, not of seeding).
pub const CHUNK_ATOMS: u64 = 16_384;

/// The event simulator.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Simulator {
    pub model: Model,
}

impl Simulator {
    pub fn new(model: Model) -> Simulator {
        Simulator { model }
    }

    pub fn from_config(config: &Config) -> Simulator {
        Simulator::new(Model::from_config(config))
    }

    /// Simulate atom `index` of the run with `seed`.
    #[inline]
    pub fn simulate_atom(&self, seed: u64, index: u64) -> Fate {
        let mut rng = atom_rng(seed, index);
        self.simulate_with(&mut rng, index)
    }

    /// Simulate one atom drawing from `rng`; `event_id` labels the event.
    pub fn simulate_with<R: Rng + ?Sized>(&self, rng: &mut R, event_id: u64) -> Fate {
        let m = &self.model;
        let v0 = m.velocity.sample(rng);
        let t0 = m.photodetachment.sample(rng);
        match self.follow(rng, v0, t0, event_id) {
            Fate::Annihilated(mut e) if !m.detector.is_perfect() => {
                if m.detector.has_resolution() {
                    e.event = m.detector.report(rng, &m.geometry, &e.event);
                }
                if m.detector.detects(rng, e.event.surface) {
                    Fate::Annihilated(e)
                } else {
                    Fate::Undetected(e)
                }
            }
            fate => fate,
        }
    }

    /// Follow a path launched from the source with velocity `v0` at photodetachment time `t0`.
    pub fn follow<R: Rng + ?Sized>(&self, rng: &mut R, v0: Vec3, t0: f64, event_id: u64) -> Fate {
        let m = &self.model;
        let g = m.g_m_s2;
        let mut p = m.source_m;
        let mut v = v0;
        let mut tof = 0.0;
        let mut leaving: Option<Face> = None;
        let mut reflections = 0u32;
        let mut wall_reflections = 0u32;
        loop {
            let Some(hit) = m.geometry.first_hit(&p, &v, g, leaving) else {
                return Fate::Escaped;
            };
            tof += hit.dt_s;
            if m.reflection.enabled && reflections < m.reflection.max_reflections {
                let v_perp = hit.velocity.dot(&hit.normal);
                let r2 = m.reflection.probability(v_perp);
                if rng.random::<f64>() < r2 {
                    p = hit.position;
                    v = specular(&hit.velocity, &hit.normal);
                    leaving = Some(hit.face);
                    reflections += 1;
                    wall_reflections += u32::from(hit.face == Face::Wall);
                    continue;
                }
            }
            return Fate::Annihilated(SimEvent {
                event: Event {
                    event_id,
                    position_m: hit.position,
                    t_s: tof + t0,
                    surface: hit.face.surface(),
                },
                tof_s: tof,
                reflections,
                wall_reflections,
            });
        }
    }

    /// Simulate atoms `start..end` of the run with `seed` into `out` (appended), counting into
    /// `summary`.
    pub fn simulate_range(&self, seed: u64, start: u64, end: u64, out: &mut Vec<SimEvent>, summary: &mut Summary) {
        for i in start..end {
            let fate = self.simulate_atom(seed, i);
            summary.add(&fate);
            if let Fate::Annihilated(e) = fate {
                out.push(e);
            }
        }
    }

    /// Simulate `atoms` atoms in parallel (rayon) in chunks of [`CHUNK_ATOMS`]; each chunk's
    /// events go through `map` on a worker thread, and the results reach `consume` in atom order
    /// on the calling thread, with the chunk's counts, while the next chunks are being computed
    /// (so writing overlaps simulating). Memory stays bounded (a few batches in flight).
    /// `consume` may stop the run by returning an error.
    ///
    /// Called from a rayon worker (a simulation inside a parallel loop) the chunks run in order on
    /// that thread, with the same result: waiting there for chunks queued behind the workers'
    /// own jobs deadlocked the pool when every worker did it.
    pub fn run_ordered<T, E, M, C>(&self, seed: u64, atoms: u64, map: M, mut consume: C) -> Result<Summary, E>
    where
        T: Send,
        M: Fn(&[SimEvent]) -> T + Sync,
        C: FnMut(T, &Summary) -> Result<(), E>,
    {
        let chunks = atoms.div_ceil(CHUNK_ATOMS);
        // Chunk `c`'s events through `map`, with its counts.
        let chunk = |c: u64| {
            let start = c * CHUNK_ATOMS;
            let end = (start + CHUNK_ATOMS).min(atoms);
            let mut events = Vec::with_capacity((end - start) as usize);
            let mut summary = Summary::default();
            self.simulate_range(seed, start, end, &mut events, &mut summary);
            (map(&events), summary)
        };
        if rayon::current_thread_index().is_some() {
            let mut total = Summary::default();
            for c in 0..chunks {
                let (t, summary) = chunk(c);
                consume(t, &summary)?;
                total.merge(&summary);
            }
            return Ok(total);
        }
        let batch = (2 * rayon::current_num_threads()) as u64;
        let stop = std::sync::atomic::AtomicBool::new(false);
        let (tx, rx) = std::sync::mpsc::sync_channel::<Vec<(T, Summary)>>(2);
        std::thread::scope(|scope| {
            let producer = scope.spawn(|| {
                let mut first = 0u64;
                while first < chunks && !stop.load(std::sync::atomic::Ordering::Relaxed) {
                    let last = (first + batch).min(chunks);
                    let results: Vec<(T, Summary)> = (first..last).into_par_iter().map(chunk).collect();
                    if tx.send(results).is_err() {
                        break;
                    }
                    first = last;
                }
                drop(tx);
            });
            let mut total = Summary::default();
            let mut outcome = Ok(());
            'batches: for results in rx.iter() {
                for (t, s) in results {
                    if let Err(e) = consume(t, &s) {
                        outcome = Err(e);
                        stop.store(true, std::sync::atomic::Ordering::Relaxed);
                        break 'batches;
                    }
                    total.merge(&s);
                }
            }
            drop(rx);
            producer.join().expect("simulator thread panicked");
            outcome.map(|()| total)
        })
    }

    /// Simulate `atoms` atoms in parallel and return all events in atom order.
    pub fn simulate(&self, seed: u64, atoms: u64) -> (Vec<SimEvent>, Summary) {
        let mut all = Vec::new();
        let summary = self
            .run_ordered(
                seed,
                atoms,
                |ev| ev.to_vec(),
                |ev, _| {
                    all.extend(ev);
                    Ok::<(), std::convert::Infallible>(())
                },
            )
            .unwrap_or_else(|e| match e {});
        (all, summary)
    }
}
