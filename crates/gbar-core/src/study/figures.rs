//! The numbers behind each figure and table of the seed paper (Rousselle et al.,
//! arXiv:2111.06722), as `gbar study paper` draws and reports them. Every function here computes;
//! none plots or writes: the binary turns the results into SVG, PNG, CSV and REPORT.md.
//!
//! Functions that run Monte Carlo draws take the draw runner as an argument ([`RunDraws`]): the
//! binary passes [`super::run_draws`] with its progress bar and Ctrl-C flag, a test passes it with
//! neither. Every seed is explicit, so each figure is reproducible bit for bit.

use crate::config::{Config, ConfigError, CurrentMode};
use crate::constants::G0_M_S2;
use crate::estimate::{Accumulator, Grid};
use crate::event::{Event, Surface};
use crate::fisher::{FisherReport, fisher};
use crate::likelihood::{CurrentModel, current::j_direct, reflected::is_modelled};
use crate::physics::geometry::Vec3;
use crate::simulate::{Model, Simulator, Summary};

use super::paper::{mean_and_se, paired_differences};
use super::{DrawResult, DrawRun, Row, Selection, Study, draw_seed, summarise};

/// Runs the jobs (N, draw index) of a study: [`super::run_draws`] with the caller's progress
/// report and stop flag.
pub type RunDraws<'a> = &'a dyn Fn(&Study, &[(u64, u64)]) -> DrawRun;

/// `n` evenly spaced values from `lo` to `hi`, both included (n ≥ 2).
pub fn linspace(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    (0..n).map(|i| lo + (hi - lo) * i as f64 / (n - 1) as f64).collect()
}

/// A quantity on the wall line X = 0, Y = R_c against height and time (the seed's maps):
/// `values[i][k]` at height `zs_m[i]` and time `ts_s[k]`.
#[derive(Debug, Clone, PartialEq)]
pub struct WallMap {
    pub zs_m: Vec<f64>,
    pub ts_s: Vec<f64>,
    pub values: Vec<Vec<f64>>,
}

impl WallMap {
    fn compute(model: &Model, zs_m: Vec<f64>, ts_s: Vec<f64>, at: impl Fn(Vec3, f64) -> f64 + Sync) -> WallMap {
        use rayon::prelude::*;
        let rc = model.geometry.chamber_radius_m;
        let values = zs_m
            .par_iter()
            .map(|&z| ts_s.iter().map(|&t| at(Vec3::new(0.0, rc, z), t)).collect())
            .collect();
        WallMap { zs_m, ts_s, values }
    }
}

/// Seed Fig. 2: the direct current j(z, t) on the wall (seed Eq. 8 with the disks' shadow), per
/// atom, at the model's g and τ = 0.
pub fn wall_current_map(model: &Model, zs_m: Vec<f64>, ts_s: Vec<f64>) -> WallMap {
    WallMap::compute(model, zs_m, ts_s, |r, t| {
        j_direct(model, Surface::Wall, &r, t, model.g_m_s2)
    })
}

/// Seed Fig. 3: at one wall point, j(t) before and J(T) after the convolution with the
/// photodetachment spread τ (exact quadrature), each as (time, current) pairs.
#[derive(Debug, Clone, PartialEq)]
pub struct CurrentCut {
    pub j: Vec<(f64, f64)>,
    pub big_j: Vec<(f64, f64)>,
}

/// [`CurrentCut`] of `config` at height `z_m` on the wall (X = 0, Y = R_c) with τ = `tau_s`.
pub fn current_cut(config: &Config, z_m: f64, tau_s: f64, ts_s: &[f64]) -> Result<CurrentCut, ConfigError> {
    let model = Model::from_config(config);
    let conv = config.variant(|r| r.source.tau_s = tau_s)?;
    let cm = CurrentModel::from_config_with_mode(&conv, CurrentMode::Exact);
    let r = Vec3::new(0.0, model.geometry.chamber_radius_m, z_m);
    let g = model.g_m_s2;
    let mut scratch = Vec::new();
    let j = ts_s
        .iter()
        .map(|&t| (t, j_direct(&model, Surface::Wall, &r, t, g)))
        .collect();
    let big_j = ts_s
        .iter()
        .map(|&t| {
            let p = cm.prepare(&Event {
                event_id: 0,
                position_m: r,
                t_s: t,
                surface: Surface::Wall,
            });
            (t, cm.current(&p, g, &mut scratch))
        })
        .collect();
    Ok(CurrentCut { j, big_j })
}

/// The zones of seed Fig. 6: where an event at (z, t) tells g from 1.2 g and 0.8 g by the
/// shadow alone. The value of each zone is its code in the figure.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ShadowZone {
    /// In the disks' shadow at g0: no direct event there.
    Shadow = 0,
    /// Allowed at g0, 1.2 g0 and 0.8 g0.
    Allowed = 1,
    /// Allowed at g0 but shadowed at 1.2 g0.
    ShadowedAtHigherG = 2,
    /// Allowed at g0 and 1.2 g0 but shadowed at 0.8 g0.
    ShadowedAtLowerG = 3,
}

/// The [`ShadowZone`] of a wall point at height `z_m` and time of flight `t_s`, for the model's
/// g0: the fall q = g t²/2 against the allowed intervals of that point (seed Eq. 7).
pub fn shadow_zone(model: &Model, z_m: f64, t_s: f64) -> ShadowZone {
    let r = Vec3::new(0.0, model.geometry.chamber_radius_m, z_m);
    let allowed = model.geometry.allowed_q(Surface::Wall, &r);
    let lam = |g: f64| allowed.contains(0.5 * g * t_s * t_s);
    let g0 = model.g_m_s2;
    if !lam(g0) {
        ShadowZone::Shadow
    } else if !lam(1.2 * g0) {
        ShadowZone::ShadowedAtHigherG
    } else if !lam(0.8 * g0) {
        ShadowZone::ShadowedAtLowerG
    } else {
        ShadowZone::Allowed
    }
}

/// Seed Fig. 6's zones as a map of zone codes.
pub fn shadow_zone_map(model: &Model, zs_m: Vec<f64>, ts_s: Vec<f64>) -> WallMap {
    WallMap::compute(model, zs_m, ts_s, |r, t| shadow_zone(model, r.z, t) as u8 as f64)
}

/// Seed Fig. 11: the wall current with quantum reflection, the direct term (inside the allowed
/// intervals) plus the singly reflected paths, per atom, at τ = 0 and the model's g.
pub fn qr_wall_current_map(model: &Model, zs_m: Vec<f64>, ts_s: Vec<f64>) -> WallMap {
    let cm = CurrentModel::new(*model, CurrentMode::Fast, 0.0);
    let g = model.g_m_s2;
    WallMap::compute(model, zs_m, ts_s, |r, t| {
        let p = cm.prepare(&Event {
            event_id: 0,
            position_m: r,
            t_s: 1.0,
            surface: Surface::Wall,
        });
        let direct = if p.allowed.contains(0.5 * g * t * t) {
            cm.j0(&p, t, g)
        } else {
            0.0
        };
        direct + cm.j_reflected(&p, t, g)
    })
}

/// The fixed grid the paper's dispersion studies use for N atoms: ±30/√N m/s² around the
/// configuration's g (at least ±0.15, at most ±5), about 12 standard deviations of ǧ for
/// σ√N/g ≈ 0.25, in 401 points (at least 7 per σ). Fixed, not adaptive: the range is chosen for
/// N beforehand (the draws it cuts are counted as `truncated_draws`), and the adaptive grid's
/// re-grids would cost several times the analysis with quantum reflection.
pub fn grid_for(config: &Config, atoms: u64) -> Result<Config, ConfigError> {
    let half = (30.0 / (atoms as f64).sqrt()).clamp(0.15, 5.0);
    let g0 = config.physics().g_m_s2();
    config.variant(|r| {
        r.estimator.g_min_m_s2 = g0 - half;
        r.estimator.g_max_m_s2 = g0 + half;
        r.estimator.grid_points = 401;
        r.estimator.adaptive = false;
    })
}

/// Seed Figs. 4 and 12: the normalised likelihood ℓ(g) of `draws` draws of N = `atoms`, each as
/// (g, ℓ) pairs (zeros for a draw whose likelihood vanishes). The grid starts as
/// [`grid_for`]'s and is widened (the same draws again) while some draw's ℓ at an end is above
/// 1e-3 of its maximum, within 0.05 g0 … 6 g0: a panel shows each likelihood whole.
pub fn likelihood_samples(
    config: &Config,
    mode: CurrentMode,
    atoms: u64,
    draws: u64,
    seed: u64,
) -> Result<Vec<Vec<(f64, f64)>>, ConfigError> {
    let g0 = config.physics().g_m_s2();
    let (lo_limit, hi_limit) = (0.05 * g0, 6.0 * g0);
    let mut cfg = grid_for(config, atoms)?;
    loop {
        let samples = likelihood_on_grid(&cfg, mode, atoms, draws, seed);
        let e = cfg.estimator();
        let (lo, hi, points) = (e.g_min_m_s2(), e.g_max_m_s2(), e.grid_points());
        let open = |end: fn(&[(f64, f64)]) -> f64| {
            samples.iter().any(|s| {
                let max = s.iter().map(|p| p.1).fold(0.0, f64::max);
                max > 0.0 && end(s) > 1e-3 * max
            })
        };
        let lo_open = open(|s| s[0].1) && lo > lo_limit;
        let hi_open = open(|s| s[s.len() - 1].1) && hi < hi_limit;
        if !lo_open && !hi_open {
            return Ok(samples);
        }
        let width = hi - lo;
        let new_lo = if lo_open { (lo - width).max(lo_limit) } else { lo };
        let new_hi = if hi_open { (hi + width).min(hi_limit) } else { hi };
        let new_points = ((points as f64 * (new_hi - new_lo) / width).round() as u32).min(2001);
        cfg = cfg.variant(|r| {
            r.estimator.g_min_m_s2 = new_lo;
            r.estimator.g_max_m_s2 = new_hi;
            r.estimator.grid_points = new_points;
        })?;
    }
}

/// [`likelihood_samples`] on the grid of `cfg`.
fn likelihood_on_grid(cfg: &Config, mode: CurrentMode, atoms: u64, draws: u64, seed: u64) -> Vec<Vec<(f64, f64)>> {
    use rayon::prelude::*;
    let sim = Simulator::from_config(cfg);
    let cm = CurrentModel::from_config_with_mode(cfg, mode);
    let grid = Grid::from_config(cfg);
    (0..draws)
        .into_par_iter()
        .map(|d| {
            let mut events = Vec::new();
            sim.simulate_range(
                draw_seed(seed, atoms, d),
                0,
                atoms,
                &mut events,
                &mut Summary::default(),
            );
            let mut acc = Accumulator::new(cm.clone(), grid.clone());
            for e in &events {
                acc.add(&e.event);
            }
            let ell = acc.normalised().unwrap_or_else(|| vec![0.0; grid.len()]);
            grid.g_m_s2.iter().copied().zip(ell).collect()
        })
        .collect()
}

/// Seed Fig. 1: the chamber cut through its axis, with the direct paths of a few simulated atoms.
/// Each path is drawn in its own vertical plane (a path from the axis stays in one): horizontal
/// distance from the axis, signed by the side of the x axis it goes to, and height.
#[derive(Debug, Clone, PartialEq)]
pub struct GeometrySketch {
    /// The surfaces' cuts: (name, polyline), e.g. ("wall", …), ("upper disk", …).
    pub surfaces: Vec<(String, Vec<(f64, f64)>)>,
    /// One polyline per path, from the source to the first surface it meets.
    pub paths: Vec<Vec<(f64, f64)>>,
}

/// The [`GeometrySketch`] of `model` with the first `paths` atoms of the run `seed`.
pub fn geometry_sketch(model: &Model, paths: u64, seed: u64) -> GeometrySketch {
    let geo = &model.geometry;
    let g = model.g_m_s2;
    let traced: Vec<Vec<(f64, f64)>> = (0..paths)
        .filter_map(|i| {
            let v0 = model.velocity.sample(&mut crate::simulate::atom_rng(seed, i));
            let hit = geo.first_hit(&model.source_m, &v0, g, None)?;
            let side = if v0.x < 0.0 { -1.0 } else { 1.0 };
            Some(
                (0..=80)
                    .map(|k| {
                        let t = hit.dt_s * k as f64 / 80.0;
                        let p = model.source_m + v0 * t - Vec3::new(0.0, 0.0, 0.5 * g * t * t);
                        (side * (p.x * p.x + p.y * p.y).sqrt(), p.z)
                    })
                    .collect(),
            )
        })
        .collect();
    let z_of = |f: fn(f64, f64) -> f64, init: f64| traced.iter().flatten().map(|p| p.1).fold(init, f);
    let rc = geo.chamber_radius_m;
    let bottom = geo.floor_z_m.unwrap_or(z_of(f64::min, -0.1));
    let top = geo
        .ceiling_z_m
        .unwrap_or(z_of(f64::max, 0.1).max(2.0 * geo.disk_height_m));
    let mut surfaces = vec![
        ("wall".to_string(), vec![(-rc, bottom), (-rc, top)]),
        ("wall".to_string(), vec![(rc, bottom), (rc, top)]),
    ];
    if let Some(z) = geo.floor_z_m {
        surfaces.push(("floor".into(), vec![(-rc, z), (rc, z)]));
    }
    if let Some(z) = geo.ceiling_z_m {
        surfaces.push(("ceiling".into(), vec![(-rc, z), (rc, z)]));
    }
    if geo.disk_radius_m > 0.0 {
        let (rd, hd) = (geo.disk_radius_m, geo.disk_height_m);
        surfaces.push(("upper disk".into(), vec![(-rd, hd), (rd, hd)]));
        surfaces.push(("lower disk".into(), vec![(-rd, -hd), (rd, -hd)]));
    }
    GeometrySketch {
        surfaces,
        paths: traced,
    }
}

/// The limits of the disks' shadow on the wall line X = 0, Y = R_c at the model's g: for each
/// height of `zs_m`, the times of flight where an allowed interval ends (seed Fig. 11's dotted
/// lines), as polylines (t, z), one per end, broken where that end does not exist.
pub fn shadow_limits(model: &Model, zs_m: &[f64]) -> Vec<Vec<(f64, f64)>> {
    let rc = model.geometry.chamber_radius_m;
    let g = model.g_m_s2;
    let mut by_end: Vec<Vec<Vec<(f64, f64)>>> = Vec::new();
    let mut scratch = Vec::new();
    let mut previous = 0;
    for &z in zs_m {
        let allowed = model.geometry.allowed_q(Surface::Wall, &Vec3::new(0.0, rc, z));
        allowed.time_intervals(g, &mut scratch);
        let ends: Vec<f64> = scratch
            .iter()
            .flat_map(|&(a, b)| [a, b])
            .filter(|t| t.is_finite() && *t > 0.0)
            .collect();
        if ends.len() != previous {
            // A different number of ends: start new pieces.
            by_end.iter_mut().for_each(|pieces| pieces.push(Vec::new()));
            previous = ends.len();
        }
        for (k, &t) in ends.iter().enumerate() {
            while by_end.len() <= k {
                by_end.push(vec![Vec::new()]);
            }
            by_end[k].last_mut().expect("a piece").push((t, z));
        }
    }
    by_end.into_iter().flatten().filter(|p| p.len() >= 2).collect()
}
/// `draws` draws of each N of `atoms` on `config` (analysed in `mode`), with `selection`.
pub fn draws_of(
    run: RunDraws,
    config: &Config,
    mode: CurrentMode,
    atoms: &[u64],
    draws: u64,
    seed: u64,
    selection: Selection,
) -> DrawRun {
    let study = Study::from_config(config, mode, seed, selection);
    let jobs: Vec<(u64, u64)> = atoms.iter().flat_map(|&n| (0..draws).map(move |d| (n, d))).collect();
    run(&study, &jobs)
}

/// Seed Figs. 7, 9, 10 and Fig. 5's points: one summary [`Row`] per N (each N on its
/// [`grid_for`]), with the Cramér–Rao and min-max references from a Fisher run of
/// `fisher_atoms` atoms.
pub fn dispersion_rows(
    run: RunDraws,
    config: &Config,
    mode: CurrentMode,
    atoms: &[u64],
    draws: u64,
    seed: u64,
    fisher_atoms: u64,
) -> Result<(Vec<Row>, FisherReport), ConfigError> {
    let d = dispersion_rows_with_maximum(run, config, mode, atoms, draws, seed, fisher_atoms)?;
    Ok((d.mean, d.report))
}

/// The rows of [`dispersion_rows`] for both estimators of the same draws: the posterior mean ǧ
/// (the seed's) and the maximum of the likelihood.
#[derive(Debug, Clone)]
pub struct Dispersion {
    pub mean: Vec<Row>,
    pub maximum: Vec<Row>,
    pub report: FisherReport,
}

/// [`Dispersion`]: [`dispersion_rows`] with the rows of the likelihood's maximum beside them.
pub fn dispersion_rows_with_maximum(
    run: RunDraws,
    config: &Config,
    mode: CurrentMode,
    atoms: &[u64],
    draws: u64,
    seed: u64,
    fisher_atoms: u64,
) -> Result<Dispersion, ConfigError> {
    let model = Model::from_config(config);
    let report = fisher(&model, mode, fisher_atoms, seed);
    let (mut mean, mut maximum) = (Vec::new(), Vec::new());
    for &n in atoms {
        let r = draws_of(run, &grid_for(config, n)?, mode, &[n], draws, seed, Selection::All);
        let rows = |draws: &[DrawResult]| {
            summarise(
                draws,
                &r.failed,
                model.g_m_s2,
                report.crb_rel_sigma_sqrt_n,
                report.minmax_rel_sigma_times_n,
            )
        };
        mean.extend(rows(&r.results));
        let at_maximum: Vec<DrawResult> = r
            .results
            .iter()
            .map(|d| DrawResult {
                g_mean_m_s2: d.g_mle_m_s2,
                ..*d
            })
            .collect();
        maximum.extend(rows(&at_maximum));
    }
    Ok(Dispersion { mean, maximum, report })
}

/// The line of seed Fig. 5, the Cramér–Rao bound without disks in the open cylinder, which is
/// not a finite number ([`crate::fisher::information_is_finite`]): four independent batches of
/// `batch_atoms` show how far each Monte Carlo value is from a number.
#[derive(Debug, Clone)]
pub struct BareCylinderBound {
    pub batches: Vec<FisherReport>,
    /// σ/g·√N from the batches' mean information.
    pub pooled_crb_rel_sigma_sqrt_n: f64,
}

/// [`BareCylinderBound`] of `config` with its disks removed (seeds `seed` … `seed + 3`).
pub fn bare_cylinder_bound(config: &Config, mode: CurrentMode, batch_atoms: u64, seed: u64) -> BareCylinderBound {
    let mut bare = Model::from_config(config);
    bare.geometry.disk_radius_m = 0.0;
    let batches: Vec<FisherReport> = (0..4u64).map(|k| fisher(&bare, mode, batch_atoms, seed + k)).collect();
    let pooled = batches.iter().map(|b| b.information).sum::<f64>() / batches.len() as f64;
    BareCylinderBound {
        pooled_crb_rel_sigma_sqrt_n: crate::fisher::crb_rel_sigma_sqrt_n(bare.g_m_s2, pooled),
        batches,
    }
}

/// One closed chamber of Section V: floor at −h, ceiling at +h, photodetachment τ, quantum
/// reflection on or off (the seed leaves h and τ open).
pub fn closed_chamber(qr: &Config, half_height_m: f64, tau_s: f64, reflection: bool) -> Result<Config, ConfigError> {
    qr.variant(|r| {
        r.chamber.floor_z_m = Some(-half_height_m);
        r.chamber.ceiling_z_m = Some(half_height_m);
        r.source.tau_s = tau_s;
        r.physics.quantum_reflection = reflection;
    })
}

/// Section V's table and Fig. 14 for one setting of quantum reflection: the fates of
/// `fate_atoms` atoms and the summary of `draws` draws of N = 1000.
#[derive(Debug, Clone)]
pub struct QrComparison {
    pub reflection: bool,
    pub fate_atoms: u64,
    pub fates: Summary,
    /// `None` when too few draws completed (an interruption).
    pub row: Option<Row>,
    /// ǧ of each draw (Fig. 14's histogram).
    pub g_mean_m_s2: Vec<f64>,
}

/// [`QrComparison`] of `qr` with reflection `on` and off, the same draws for both.
pub fn qr_comparison(
    run: RunDraws,
    qr: &Config,
    mode: CurrentMode,
    draws: u64,
    seed: u64,
    fates_seed: u64,
) -> Result<Vec<QrComparison>, ConfigError> {
    const ATOMS: u64 = 1000;
    const FATE_ATOMS: u64 = 1_000_000;
    let mut out = Vec::new();
    for on in [true, false] {
        let cfg = qr.variant(|r| r.physics.quantum_reflection = on)?;
        let (_, fates) = Simulator::from_config(&cfg).simulate(fates_seed, FATE_ATOMS);
        let r = draws_of(
            run,
            &grid_for(&cfg, ATOMS)?,
            mode,
            &[ATOMS],
            draws,
            seed,
            Selection::All,
        );
        out.push(QrComparison {
            reflection: on,
            fate_atoms: FATE_ATOMS,
            fates,
            row: summarise(&r.results, &r.failed, G0_M_S2, 0.0, 0.0).first().copied(),
            g_mean_m_s2: r.results.iter().map(|d| d.g_mean_m_s2).collect(),
        });
    }
    Ok(out)
}

/// One point of the Section V scan of chamber height and τ (N = 1000).
#[derive(Debug, Clone, Copy)]
pub struct Section5Choice {
    pub half_height_m: f64,
    pub tau_s: f64,
    /// The fates of 200 000 atoms with reflection.
    pub fates: Summary,
    /// σ/g and its error, without and with quantum reflection (NaN if interrupted).
    pub rel_sigma: [(f64, f64); 2],
}

/// [`Section5Choice`] at (`half_height_m`, `tau_s`): the same `draws` draws with and without
/// reflection.
pub fn section5_choice(
    run: RunDraws,
    qr: &Config,
    mode: CurrentMode,
    (half_height_m, tau_s): (f64, f64),
    draws: u64,
    seed: u64,
    fates_seed: u64,
) -> Result<Section5Choice, ConfigError> {
    let mut rel_sigma = [(f64::NAN, f64::NAN); 2];
    for (k, on) in [false, true].into_iter().enumerate() {
        let cfg = grid_for(&closed_chamber(qr, half_height_m, tau_s, on)?, 1000)?;
        let r = draws_of(run, &cfg, mode, &[1000], draws, seed, Selection::All);
        if let Some(row) = summarise(&r.results, &r.failed, G0_M_S2, 0.0, 0.0).first() {
            rel_sigma[k] = (row.g_std_m_s2 / G0_M_S2, row.g_std_se_m_s2 / G0_M_S2);
        }
    }
    let (_, fates) =
        Simulator::from_config(&closed_chamber(qr, half_height_m, tau_s, true)?).simulate(fates_seed, 200_000);
    Ok(Section5Choice {
        half_height_m,
        tau_s,
        fates,
        rel_sigma,
    })
}

/// Where the bias with quantum reflection comes from (Section V): the same draws of N = 1000
/// analysed with every event and the uniform density floor, with only the events along
/// modelled paths (simulation truth), and with every event and the multiple-reflection map.
#[derive(Debug, Clone)]
pub struct BiasDecomposition {
    /// Fraction of the chamber events of 200 000 atoms on paths the likelihood does not model.
    pub unmodelled_fraction: f64,
    pub all_floor: DrawRun,
    pub modelled_paths: DrawRun,
    pub all_map: DrawRun,
    /// Mean and error of (ǧ_all − ǧ_modelled)/g0, draw by draw.
    pub difference: (f64, f64),
    /// The same with the map.
    pub difference_map: (f64, f64),
}

/// The analysis of [`bias_decomposition`]: a fixed grid of ±2 m/s² in 601 points (about 20 σ at
/// N = 1000: no draw is cut), the uniform floor.
pub fn bias_grid(qr: &Config) -> Result<Config, ConfigError> {
    let g0 = qr.physics().g_m_s2();
    qr.variant(|r| {
        r.estimator.multiple_reflection_map = false;
        r.estimator.g_min_m_s2 = g0 - 2.0;
        r.estimator.g_max_m_s2 = g0 + 2.0;
        r.estimator.grid_points = 601;
        r.estimator.adaptive = false;
    })
}

/// [`BiasDecomposition`] of `qr` (its map setting is replaced by the three analyses).
pub fn bias_decomposition(
    run: RunDraws,
    qr: &Config,
    mode: CurrentMode,
    draws: u64,
    seed: u64,
    fates_seed: u64,
) -> Result<BiasDecomposition, ConfigError> {
    let cfg = bias_grid(qr)?;
    let all_floor = draws_of(run, &cfg, mode, &[1000], draws, seed, Selection::All);
    let modelled_paths = draws_of(run, &cfg, mode, &[1000], draws, seed, Selection::ModelledPaths);
    let map_cfg = cfg.variant(|r| r.estimator.multiple_reflection_map = true)?;
    let all_map = draws_of(run, &map_cfg, mode, &[1000], draws, seed, Selection::All);
    let sim = Simulator::from_config(&cfg);
    let (events, fates) = sim.simulate(fates_seed, 200_000);
    let unmodelled = events
        .iter()
        .filter(|e| e.event.surface.is_chamber() && !is_modelled(&sim.model, e))
        .count();
    let g0 = cfg.physics().g_m_s2();
    let difference = mean_and_se(&paired_differences(&all_floor.results, &modelled_paths.results, g0));
    let difference_map = mean_and_se(&paired_differences(&all_map.results, &modelled_paths.results, g0));
    Ok(BiasDecomposition {
        unmodelled_fraction: unmodelled as f64 / fates.chamber().max(1) as f64,
        all_floor,
        modelled_paths,
        all_map,
        difference,
        difference_map,
    })
}

/// The draws of a coverage cell set: `cells` of (N, draws) of `config` analysed as the live
/// estimator analyses it (its own mode and grid), summarised per N.
pub fn coverage_rows(run: RunDraws, config: &Config, cells: &[(u64, u64)], seed: u64) -> Vec<Row> {
    let study = Study::from_config(config, config.estimator().mode(), seed, Selection::All);
    let jobs: Vec<(u64, u64)> = cells.iter().flat_map(|&(n, d)| (0..d).map(move |i| (n, i))).collect();
    let r = run(&study, &jobs);
    summarise(&r.results, &r.failed, config.physics().g_m_s2(), 0.0, 0.0)
}

/// The per-draw ǧ of a [`DrawRun`] paired by draw index with two others (Section V's bias CSV):
/// (draw, ǧ of `a`, ǧ of `b`, ǧ of `c`) for the draws present in all three.
pub fn paired_g(a: &DrawRun, b: &DrawRun, c: &DrawRun) -> Vec<(u64, f64, f64, f64)> {
    let by_draw = |r: &DrawRun| -> std::collections::HashMap<u64, f64> {
        r.results.iter().map(|d: &DrawResult| (d.draw, d.g_mean_m_s2)).collect()
    };
    let (bb, cc) = (by_draw(b), by_draw(c));
    a.results
        .iter()
        .filter_map(|d| Some((d.draw, d.g_mean_m_s2, *bb.get(&d.draw)?, *cc.get(&d.draw)?)))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn walls() -> Config {
        Config::load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../launch_configs/paper-walls.toml"))
            .unwrap()
    }

    #[test]
    fn the_shadow_zones_follow_the_allowed_intervals_at_each_g() {
        let model = Model::from_config(&walls());
        let map = shadow_zone_map(&model, linspace(-0.5, 0.3, 40), linspace(0.04, 0.5, 50));
        let rc = model.geometry.chamber_radius_m;
        let mut seen = [0usize; 4];
        for (i, &z) in map.zs_m.iter().enumerate() {
            let allowed = model.geometry.allowed_q(Surface::Wall, &Vec3::new(0.0, rc, z));
            for (k, &t) in map.ts_s.iter().enumerate() {
                let code = map.values[i][k] as usize;
                seen[code] += 1;
                let at = |f: f64| allowed.contains(0.5 * f * model.g_m_s2 * t * t);
                assert_eq!(code == 0, !at(1.0), "z {z} t {t}");
                if code == 2 {
                    assert!(at(1.0) && !at(1.2));
                }
                if code == 3 {
                    assert!(at(1.0) && at(1.2) && !at(0.8));
                }
                if code == 1 {
                    assert!(at(1.0) && at(1.2) && at(0.8));
                }
            }
        }
        // Every zone appears in the seed's window.
        assert!(seen.iter().all(|&c| c > 0), "{seen:?}");
    }

    #[test]
    fn the_convolved_current_keeps_the_cuts_integral() {
        // J = j ⊗ (spread of t0): the convolution moves the current in time, not its integral
        // over T (both inside the plotted window, which holds both shadow edges at z = −0.17 m).
        let ts = linspace(0.02, 0.5, 2400);
        let cut = current_cut(&walls(), -0.17, 500e-6, &ts).unwrap();
        let integral = |p: &[(f64, f64)]| {
            p.windows(2)
                .map(|w| 0.5 * (w[0].1 + w[1].1) * (w[1].0 - w[0].0))
                .sum::<f64>()
        };
        let (a, b) = (integral(&cut.j), integral(&cut.big_j));
        assert!(a > 0.0);
        assert!((a - b).abs() < 1e-3 * a, "∫j {a} against ∫J {b}");
    }

    #[test]
    fn the_paper_grid_is_twelve_sigma_wide_and_fixed() {
        let cfg = grid_for(&walls(), 100).unwrap();
        let e = cfg.estimator();
        assert!((e.g_max_m_s2() - e.g_min_m_s2() - 6.0).abs() < 1e-12);
        assert!(e.adaptive_limits_m_s2().is_none());
        let wide = grid_for(&walls(), 1).unwrap();
        assert!((wide.estimator().g_max_m_s2() - wide.estimator().g_min_m_s2() - 10.0).abs() < 1e-12);
    }
}
