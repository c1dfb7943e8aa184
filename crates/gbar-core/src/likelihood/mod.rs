//! The detection current J(R, T; g) of a chamber event, the term of the seed's likelihood
//! (eq. def_likelihood): log L(g) = Σ_i log J(R_i, T_i; g).
//!
//! Direct paths: j(R, t) = λ_g(R, t) j0(R, t) (eq. J_obs), with the exact shadow λ of
//! [`crate::likelihood::shadow`], convolved with the logistic law of the photodetachment time (eq. logistic):
//!
//!   J(R, T) = ∫ j(R, T − t0) δ_τ(t0) dt0 = Σ_intervals ∫_{t_lo}^{t_hi} j0(R, t) δ_τ(T − t) dt.
//!
//! Two evaluations ([`CurrentMode`]):
//! - `exact`: each allowed interval is integrated separately (never across a step) in the
//!   variable y = (T − t)/τ, limited to |y| < 25 (weight < 1.4e-11 beyond), by Gauss rules for
//!   the logistic weight itself ([`crate::likelihood::logistic_gauss`]): three evaluations of j0 when the
//!   interval covers the window or has one end in it (whole-line or half-line rule, exact for
//!   polynomials of degree 5), fixed panels ([`PANEL_EDGES`]) when both ends are inside. Relative
//!   accuracy ~2e-8 (the degree-6 term for j0 varying on 10 ms with τ = 500 µs), also for events
//!   deep in a shadow's tail;
//! - `fast`: the seed's J_τ (eq. J_tau_app), J ≈ j0(R, T) Σ [θ_τ(T − t_lo) − θ_τ(T − t_hi)],
//!   accurate when τ is small against the time scale of j0.
//!
//! Units: R in m, T and t in s, g in m/s², J in m⁻² s⁻¹ per initial atom.
//!
//! Quantum reflection (seed Section V): with `physics.quantum_reflection = true`, J = J_dir +
//! Σ_s J_QR^(s). Every term carries the probability 1 − |r|²(v⊥ at R) that the atom annihilates
//! at R, and each reflected term (see [`crate::likelihood::reflected`]) the probability |r|² at its bounce.
//! In `exact` mode the reflected terms' own steps are located (sampled, then bisected) and the
//! pieces convolved separately, in both modes. The paths [`crate::likelihood::reflected::is_modelled`] does
//! not hold (two or more reflections; in the open cylinder two or more on horizontal surfaces)
//! are given a uniform density floor ([`multiple_reflection_density`]) or, optionally, a map
//! ([`MultipleReflectionMap`]).
//! Without either, an event that only they can explain has J = 0 for every g of the grid and is
//! refused as impossible (counted by the accumulator, never folded in as −∞).
//!
//! The detector's time resolution (`[detector] time_resolution_s`, σ_t) adds a Gaussian to the
//! spread of T: every convolution then takes the kernel k = δ_τ ⊛ N(0, σ_t²) of
//! [`crate::likelihood::time_kernel`] instead of δ_τ. In `exact` mode, an allowed interval
//! covering the window takes k's own three-point rule, and any other by Gauss–Legendre panels
//! weighted by k; in `fast` mode each step is smoothed by k's distribution function H in place
//! of θ_τ. Without a time resolution every line below is the logistic's, bit for bit.
//!
//! The detector's position resolution (`[detector] position_resolution_m`, σ_x) smooths the
//! shadow along the surface: the direct current is then that of
//! [`crate::likelihood::position_kernel`] (the allowed set smoothed by σ_x, each boundary with its
//! slope, j0's variation to first order, the truncation at the surface's edges), in both modes.
//! Not yet with quantum reflection (the configuration is refused).
//!
//! The detector's efficiencies (`[detector] efficiency_*`, ε_s per surface): each event's current
//! is multiplied by ε_s / ε̄(g), ε̄ the mean efficiency of the chamber's events at g
//! ([`crate::likelihood::efficiency`]), so that the share of the surfaces' events moving with g
//! does not bias ǧ. Without efficiencies nothing changes, bit for bit.
//!
//! Background: an optional uniform density b (configuration `estimator.background_per_m2_s`, in
//! the same units as J) is added, J + b, so that a detector background event cannot make the
//! likelihood vanish.

pub mod current;
pub mod disk_count;
pub mod efficiency;
pub mod logistic_gauss;
pub mod map;
pub mod position_kernel;
pub mod reflected;
pub mod reflected_table;
pub mod shadow;
pub mod time_kernel;

pub use map::{
    FLOOR_ATOMS, MAP_ATOMS, MAP_BINS, MAP_EMPTY_BIN_FRACTION, MAP_SLOPE_STEP_M_S2, MultipleReflectionMap,
    multiple_reflection_density,
};

use crate::config::CurrentMode;
use crate::event::{Event, Surface};
use crate::likelihood::efficiency::MeanEfficiency;
use crate::likelihood::logistic_gauss::{WHOLE_NODE, WHOLE_W0, WHOLE_W1};
use crate::likelihood::position_kernel::Smearing;
use crate::likelihood::reflected_table::ReflectedTable;
use crate::likelihood::shadow::AllowedQ;
use crate::likelihood::time_kernel::TimeKernel;
use crate::numerics::gauss_legendre;
use crate::physics::geometry::Vec3;
use crate::physics::photodetachment::logistic_cdf;
use crate::simulate::Model;

/// Half-width of the convolution window, in units of τ (the logistic weight is below 1.4e-11
/// beyond it).
pub const WINDOW_TAUS: f64 = crate::likelihood::logistic_gauss::Y_MAX;

/// Gauss–Legendre nodes per panel where a narrow allowed interval lies within the window.
pub const EXACT_NODES: usize = 6;

/// Panel edges in y = (T − t)/τ for that case (symmetric), at most 4 wide: six nodes integrate
/// e^(−y) on such a panel to 1e-8 of the panel's own mass.
pub const PANEL_EDGES: [f64; 9] = [0.0, 1.0, 2.5, 5.0, 9.0, 13.0, 17.0, 21.0, WINDOW_TAUS];

/// The first panel edge above `y` (−25 … 25).
#[inline]
fn next_panel_edge(y: f64) -> f64 {
    if y < 0.0 {
        // Mirror: the next edge above y < 0 is −(the largest edge below |y|).
        let m = -y;
        let mut e = 0.0;
        for &p in PANEL_EDGES.iter() {
            if p < m {
                e = p;
            }
        }
        -e
    } else {
        PANEL_EDGES.iter().copied().find(|&p| p > y).unwrap_or(f64::INFINITY)
    }
}

/// Λ_τ(T) = Σ_intervals θ_τ(T − t_lo) − θ_τ(T − t_hi): the allowed windows smoothed by the
/// spread of t0 (the seed's eq. J_tau_app).
#[inline]
fn smoothed_steps(intervals: &[(f64, f64)], t_det: f64, tau: f64) -> f64 {
    intervals
        .iter()
        .map(|&(a, b)| logistic_cdf(t_det - a, tau) - logistic_cdf(t_det - b, tau))
        .sum()
}

/// Whether T lies inside one of the allowed intervals (τ = 0).
#[inline]
fn inside(intervals: &[(f64, f64)], t_det: f64) -> bool {
    intervals.iter().any(|&(a, b)| t_det > a && t_det < b)
}

/// Lattice step, in τ at Earth's g, of the scaled time at which the set of reflected paths is
/// sampled to find the steps of the reflected terms (see `CurrentModel::reflected_pieces`).
pub const REFLECTED_SAMPLE_STEP_TAUS: f64 = 2.0;

/// At most this many changes of the set of reflected paths are located within one lattice step
/// of [`REFLECTED_SAMPLE_STEP_TAUS`].
const MAX_CHANGES_PER_STEP: usize = 64;

/// How far beyond the convolution window, in τ (or σ_t), the reflected current of a grid is
/// tabulated: the half-line rules' nodes lie within a few τ of it.
const REFLECTED_TABLE_MARGIN_TAUS: f64 = 16.0;

/// The reference gravity and the factor √|g| of the scaled time s = t √|g| (see
/// `CurrentModel::reflected_pieces`); g = 0 keeps t itself.
fn scaled_time(g: f64) -> (f64, f64) {
    if g == 0.0 {
        (0.0, 1.0)
    } else {
        (g.signum(), g.abs().sqrt())
    }
}

/// The g-independent part of an event's current: where it is, and its allowed set A_R.
#[derive(Debug, Clone, PartialEq)]
pub struct PreparedEvent {
    pub surface: Surface,
    pub r_m: Vec3,
    pub t_s: f64,
    /// Outward normal of the surface at R.
    pub normal: Vec3,
    pub allowed: AllowedQ,
    /// The g-independent density added to the modelled current at this event: the configured
    /// background, plus the uniform multiple-reflection floor when there is no map.
    pub floor_per_m2_s: f64,
    /// With the multiple-reflection map: its density at R and T (at the map's g; scaled with g
    /// by [`MultipleReflectionMap::weight`]). 0 without a map.
    pub map_per_m2_s: f64,
    /// With a position resolution: the allowed set smoothed by it
    /// ([`crate::likelihood::position_kernel`]). None for a perfect position.
    pub smearing: Option<Smearing>,
}

/// Evaluates J(R, T; g) for a configuration.
#[derive(Debug, Clone)]
pub struct CurrentModel {
    pub model: Model,
    pub mode: CurrentMode,
    pub background_per_m2_s: f64,
    /// With quantum reflection and `estimator.multiple_reflection_map`: the density of events
    /// along unmodelled paths ([`crate::likelihood::reflected::is_modelled`]) by position and time, added to
    /// the background per event.
    pub multiple_reflection_map: Option<std::sync::Arc<MultipleReflectionMap>>,
    /// Gauss–Legendre nodes and weights on [−1, 1] for each panel of the `exact` convolution.
    nodes: Vec<(f64, f64)>,
    /// The spread of T around the time of flight: the logistic of τ, with the detector's
    /// Gaussian time resolution when there is one.
    pub kernel: TimeKernel,
    /// Gauss–Legendre nodes and weights on [−1, 1] for the panels weighted by the kernel.
    resolved_nodes: Vec<(f64, f64)>,
    /// With detector efficiencies below 1: the chamber's mean efficiency ε̄(g)
    /// ([`efficiency`]); each event's current is multiplied by ε_s / ε̄(g).
    pub mean_efficiency: Option<std::sync::Arc<MeanEfficiency>>,
}

/// Panels of the `exact` convolution weighted by a kernel with a time resolution: this many,
/// uniform, over the whole window (each at most 1.34 τ wide for σ_t ≤ 3 τ), of
/// [`RESOLVED_NODES`] nodes.
const RESOLVED_PANELS: usize = 80;
const RESOLVED_NODES: usize = 8;

/// The range of g on which ε̄ is computed for a model built without a configuration: g0 ± |g0|
/// (at least ± 1 m/s²).
pub fn default_efficiency_range(g0_m_s2: f64) -> (f64, f64) {
    let w = g0_m_s2.abs().max(1.0);
    (g0_m_s2 - w, g0_m_s2 + w)
}

impl CurrentModel {
    /// The model's current; with detector efficiencies below 1, ε̄ is computed on
    /// [`default_efficiency_range`] of the model's g.
    pub fn new(model: Model, mode: CurrentMode, background_per_m2_s: f64) -> CurrentModel {
        let range = default_efficiency_range(model.g_m_s2);
        Self::with_efficiency_range(model, mode, background_per_m2_s, range, range)
    }

    /// The model's current, with ε̄ (if the detector needs it) computed on `range` (m/s²), finely
    /// where it meets `fine`.
    pub fn with_efficiency_range(
        model: Model,
        mode: CurrentMode,
        background_per_m2_s: f64,
        range: (f64, f64),
        fine: (f64, f64),
    ) -> CurrentModel {
        let (x, w) = gauss_legendre(EXACT_NODES);
        let nodes = x.iter().zip(&w).map(|(&x, &w)| (x, w)).collect();
        let (x, w) = gauss_legendre(RESOLVED_NODES);
        let resolved_nodes = x.iter().zip(&w).map(|(&x, &w)| (x, w)).collect();
        CurrentModel {
            model,
            mode,
            background_per_m2_s,
            multiple_reflection_map: None,
            nodes,
            kernel: TimeKernel::new(model.photodetachment.tau_s, model.detector.time_resolution_s),
            resolved_nodes,
            mean_efficiency: model.detector.has_efficiencies().then(|| {
                std::sync::Arc::new(MeanEfficiency::with_atoms(
                    &model,
                    range.0,
                    range.1,
                    fine,
                    efficiency::EFFICIENCY_ATOMS,
                    efficiency::EFFICIENCY_SEED,
                ))
            }),
        }
    }

    /// The model of a configuration, in its `estimator.mode`.
    pub fn from_config(config: &crate::config::Config) -> CurrentModel {
        Self::from_config_with_mode(config, config.estimator().mode())
    }

    /// The model of a configuration in the given mode. With quantum reflection on, the density
    /// floor for multiple reflections ([`multiple_reflection_density`], or the configured
    /// `estimator.multiple_reflection_density_per_m2_s`) is added to the background.
    /// ε̄ (with efficiencies below 1) is computed on [−L, L], L the largest |g| the estimate's
    /// grid and prior reach, which holds the sign's posterior too ([`crate::shift`]); finely on
    /// the estimate's prior.
    pub fn from_config_with_mode(config: &crate::config::Config, mode: CurrentMode) -> CurrentModel {
        let e = config.estimator();
        let model = Model::from_config(config);
        let floor = if model.reflection.enabled {
            e.multiple_reflection_density_per_m2_s()
                .unwrap_or_else(|| multiple_reflection_density(&model))
        } else {
            0.0
        };
        let (lo, hi) = e.g_limits_m_s2();
        let l = [lo, hi, e.g_min_m_s2(), e.g_max_m_s2()]
            .iter()
            .fold(0.0_f64, |m, g| m.max(g.abs()));
        let range = (-l, l);
        let fine = (lo.min(e.g_min_m_s2()), hi.max(e.g_max_m_s2()));
        if model.reflection.enabled && e.multiple_reflection_map() {
            let mut m = CurrentModel::with_efficiency_range(model, mode, e.background_per_m2_s(), range, fine);
            m.multiple_reflection_map = Some(std::sync::Arc::new(MultipleReflectionMap::simulate(
                &model,
                MAP_EMPTY_BIN_FRACTION * floor,
            )));
            return m;
        }
        CurrentModel::with_efficiency_range(model, mode, e.background_per_m2_s() + floor, range, fine)
    }

    /// The g-independent part of a chamber event (call once per event).
    pub fn prepare(&self, event: &Event) -> PreparedEvent {
        let geo = &self.model.geometry;
        let allowed = geo.allowed_q(event.surface, &event.position_m);
        let sigma_x = self.model.detector.position_resolution_m;
        PreparedEvent {
            surface: event.surface,
            r_m: event.position_m,
            t_s: event.t_s,
            normal: geo.chamber_normal(event.surface, &event.position_m),
            smearing: (sigma_x > 0.0).then(|| Smearing::new(geo, event.surface, &event.position_m, &allowed, sigma_x)),
            allowed,
            floor_per_m2_s: self.background_per_m2_s,
            map_per_m2_s: self.multiple_reflection_map.as_ref().map_or(0.0, |m| m.density(event)),
        }
    }

    /// Λ(T) = Σ_intervals H(T − t_lo) − H(T − t_hi), the allowed windows smoothed by the spread
    /// of T (the seed's eq. J_tau_app; H = θ_τ without a time resolution).
    #[inline]
    fn smoothed(&self, intervals: &[(f64, f64)], t_det: f64) -> f64 {
        if !self.kernel.has_resolution() {
            return smoothed_steps(intervals, t_det, self.model.photodetachment.tau_s);
        }
        intervals
            .iter()
            .map(|&(a, b)| self.kernel.cdf_difference(t_det - a, t_det - b))
            .sum()
    }

    /// The density added to the modelled terms at g: the floor, plus the map's density scaled by
    /// the map's weight at g (so that the total probability of a chamber event follows g).
    #[inline]
    fn unmodelled(&self, ev: &PreparedEvent, g: f64) -> f64 {
        match &self.multiple_reflection_map {
            Some(m) if ev.map_per_m2_s > 0.0 => ev.floor_per_m2_s + ev.map_per_m2_s * m.weight(g),
            _ => ev.floor_per_m2_s,
        }
    }

    /// j0(R, t; g) = p(v0) (v(t)·n) / t³ for the prepared point.
    #[inline]
    pub fn j0(&self, ev: &PreparedEvent, t_s: f64, g: f64) -> f64 {
        self.j0_at(&ev.r_m, &ev.normal, t_s, g)
    }

    /// j0 at the point `r_m` of outward normal `normal`, with the annihilation probability.
    #[inline]
    fn j0_at(&self, r_m: &Vec3, normal: &Vec3, t_s: f64, g: f64) -> f64 {
        let (j0, flux) = crate::likelihood::current::j0_through(&self.model, r_m, normal, t_s, g);
        if j0 == 0.0 {
            return 0.0;
        }
        // With quantum reflection the atom annihilates at R only with probability 1 − |r|².
        j0 * self.model.reflection.annihilation_probability(flux, 0)
    }

    /// The single-reflection current j_QR(R, t; g) (0 without quantum reflection).
    #[inline]
    pub fn j_reflected(&self, ev: &PreparedEvent, t_s: f64, g: f64) -> f64 {
        if !self.model.reflection.enabled {
            return 0.0;
        }
        crate::likelihood::reflected::j_reflected(&self.model, ev.surface, &ev.r_m, &ev.normal, t_s, g)
    }

    /// J_QR(R, T; g): the single-reflection current convolved with δ_τ, piece by piece, in both
    /// modes. (Taken at T with no smoothing in `fast` mode, as before, the reflected terms made
    /// `fast` intervals undercover: 57–61 % for 68 % with paper-chamber-qr, N = 1000. The
    /// seed-style product, each path's current at T times its smoothed piece, was tried: its
    /// posterior widths differ from `exact` by up to 7 % per draw of N = 1000, against 0.6 %
    /// for the direct term's, so `fast` integrates the reflected terms as `exact` does.) The
    /// steps of the reflected terms (where a path starts or stops existing) are located first
    /// ([`Self::reflected_pieces`]), and the pieces are convolved like the direct term, never
    /// across a step.
    pub fn reflected_current(&self, ev: &PreparedEvent, g: f64) -> f64 {
        if !self.model.reflection.enabled {
            return 0.0;
        }
        let t_det = ev.t_s;
        if self.kernel.is_delta() {
            return self.j_reflected(ev, t_det, g);
        }
        let w = self.kernel.window_s();
        let (w_lo, w_hi) = (t_det - w, t_det + w);
        let (g_ref, scale) = scaled_time(g);
        let mut pieces = Vec::new();
        self.reflected_pieces(ev, g_ref, g, w_lo * scale, w_hi * scale, &mut pieces);
        self.convolve_reflected(ev, g, &pieces)
    }

    /// The reflected current at g from its pieces in scaled time (see [`Self::reflected_pieces`]).
    fn convolve_reflected(&self, ev: &PreparedEvent, g: f64, pieces_s: &[(f64, f64)]) -> f64 {
        if pieces_s.is_empty() {
            return 0.0;
        }
        let (_, scale) = scaled_time(g);
        let pieces: Vec<(f64, f64)> = pieces_s.iter().map(|&(a, b)| (a / scale, b / scale)).collect();
        self.convolve(&pieces, ev.t_s, |t| self.j_reflected(ev, t, g))
    }

    /// The pieces of scaled time s ∈ [s_lo, s_hi] on which the set of reflected paths to the
    /// event (pruned at `prune_g`, see [`crate::likelihood::reflected::for_each_path`]) is constant and not
    /// empty, into `out`.
    ///
    /// Which paths exist depends on t and g only through s = t √|g|: a trajectory x0 + v0 t +
    /// ½ g t² is the same curve as the one of x0 + (v0/λ) t' + ½ (g/λ²) t'² at t' = λ t, so a
    /// path exists at (t, g) exactly when it exists at (s, ±1 m/s²) (see [`scaled_time`]).
    /// The steps are therefore located once per event for a whole grid of g, instead of once
    /// per grid point: the set is sampled on a fixed lattice of s (step
    /// [`REFLECTED_SAMPLE_STEP_TAUS`] τ √G0, the same for every g and every grid, so that the
    /// grid and the pointwise evaluations find the same pieces) and each change bisected to the
    /// last bits of s. (A piece narrower than the lattice step can be missed.)
    #[allow(clippy::too_many_arguments)]
    fn reflected_pieces(
        &self,
        ev: &PreparedEvent,
        g_ref: f64,
        prune_g: f64,
        s_lo: f64,
        s_hi: f64,
        out: &mut Vec<(f64, f64)>,
    ) {
        out.clear();
        let m = &self.model;
        let sig = |s: f64| crate::likelihood::reflected::signature(m, ev.surface, &ev.r_m, s, g_ref, prune_g);
        // τ, or max(τ, σ_t) with a time resolution.
        let step = REFLECTED_SAMPLE_STEP_TAUS * self.kernel.scale_s() * crate::constants::G0_M_S2.sqrt();
        let (k_lo, k_hi) = ((s_lo / step).floor() as i64, (s_hi / step).ceil() as i64);
        let mut start = f64::NEG_INFINITY;
        let mut s_prev = k_lo as f64 * step;
        let mut sig_prev = sig(s_prev);
        for k in k_lo + 1..=k_hi {
            let s = k as f64 * step;
            let here = sig(s);
            // Bisect each change between s_prev and s, to 1e-13 of s (J_QR then moves by
            // ~1e-13 s / τ relative, far below the other errors); several paths can appear or
            // vanish within one lattice step, so after each change found the rest of the step is
            // searched again until the set found is the one at s.
            let resolution = 1e-13 * s.abs().max(s_prev.abs());
            let mut changes = 0;
            while sig_prev != here && changes < MAX_CHANGES_PER_STEP {
                let (mut a, mut b) = (s_prev, s);
                loop {
                    let mid = 0.5 * (a + b);
                    if b - a <= resolution || mid <= a || mid >= b {
                        break;
                    }
                    if sig(mid) == sig_prev { a = mid } else { b = mid }
                }
                if sig_prev != 0 {
                    out.push((start, a));
                }
                start = a;
                (s_prev, sig_prev) = (b, sig(b));
                changes += 1;
            }
            (s_prev, sig_prev) = (s, here);
        }
        if sig_prev != 0 {
            out.push((start, f64::INFINITY));
        }
    }

    /// J_QR at every point of `grid` into `out` (added to what is there). When the grid's
    /// points share a sign, the steps are located once for the whole grid and each piece is
    /// tabulated ([`Self::reflected_table`]); every g then takes the same convolution as
    /// [`Self::reflected_current`], of the interpolated current instead of the path-by-path one.
    fn add_reflected_on_grid(&self, ev: &PreparedEvent, grid: &[f64], out: &mut [f64]) {
        let Some(table) = self.reflected_table(ev, grid[0], grid[grid.len() - 1]) else {
            for (o, &g) in out.iter_mut().zip(grid) {
                *o += self.reflected_current(ev, g);
            }
            return;
        };
        let mut parts = Default::default();
        for (o, &g) in out.iter_mut().zip(grid) {
            *o += self.reflected_from_table(ev, &table, g, &mut parts);
        }
    }

    /// The reflected current of the event for every g in [g_a, g_b], tabulated: its steps
    /// located once (see [`Self::reflected_pieces`]), each piece interpolated in scaled time
    /// and λ = √|g| ([`crate::likelihood::reflected_table`]). `None` without a spread of T or
    /// when the range holds g = 0 or both signs (then J_QR is evaluated g by g).
    pub fn reflected_table(&self, ev: &PreparedEvent, g_a: f64, g_b: f64) -> Option<ReflectedTable> {
        if self.kernel.is_delta() || g_a * g_b <= 0.0 || g_a.is_nan() || g_b.is_nan() {
            return None;
        }
        // The half-line rules put nodes up to a few τ beyond the window: the table reaches
        // further, so that they are interpolated too.
        let reach = self.kernel.window_s() + REFLECTED_TABLE_MARGIN_TAUS * self.kernel.scale_s();
        let (r_lo, r_hi) = (ev.t_s - reach, ev.t_s + reach);
        let (l_a, l_b) = (scaled_time(g_a).1, scaled_time(g_b).1);
        let (l_lo, l_hi) = (l_a.min(l_b), l_a.max(l_b));
        let (s_lo, s_hi) = ((r_lo * l_lo).min(r_lo * l_hi), (r_hi * l_lo).max(r_hi * l_hi));
        let (g_ref, _) = scaled_time(g_a);
        let mut pieces = Vec::new();
        // Pruned where launch speeds are lowest (see [`crate::likelihood::reflected::for_each_path`]).
        let prune_g = if g_a.abs() < g_b.abs() { g_a } else { g_b };
        self.reflected_pieces(ev, g_ref, prune_g, s_lo, s_hi, &mut pieces);
        let context = crate::likelihood::reflected_table::TableContext {
            model: &self.model,
            surface: ev.surface,
            r: &ev.r_m,
            normal: &ev.normal,
            g_ref,
            prune_g,
        };
        Some(context.build(&pieces, (s_lo, s_hi), (l_lo, l_hi)))
    }

    /// J_QR at g (within the range `table` was built for) from the table: the convolution of
    /// [`Self::reflected_current`], piece by piece, of the interpolated current (path by path,
    /// with the table's paths, where a part is not interpolated). `parts` is scratch space.
    pub fn reflected_from_table(
        &self,
        ev: &PreparedEvent,
        table: &ReflectedTable,
        g: f64,
        parts: &mut crate::likelihood::reflected_table::AtLambda,
    ) -> f64 {
        let w = self.kernel.window_s();
        let lambda = scaled_time(g).1;
        // This g's own window in scaled time: the pieces as [`Self::reflected_current`] finds them.
        let (lo, hi) = ((ev.t_s - w) * lambda, (ev.t_s + w) * lambda);
        let mut sum = 0.0;
        for (k, piece) in table.pieces.iter().enumerate() {
            if !(piece.s_b > lo && piece.s_a < hi) {
                continue;
            }
            table.at_lambda(k, lambda, parts);
            let interval = [(piece.s_a / lambda, piece.s_b / lambda)];
            let parts = &*parts;
            sum += self.convolve(&interval, ev.t_s, |t| {
                let s = lambda * t;
                parts
                    .current(s)
                    .unwrap_or_else(|| table.path_by_path(&self.model, ev.surface, &ev.r_m, &ev.normal, s, lambda))
            });
        }
        sum
    }

    /// The direct current with a position resolution, its edge factor included (see
    /// [`crate::likelihood::position_kernel`]): in `exact` mode the convolution of the
    /// smoothed integrand, in `fast` mode j0(T) times the steps smoothed in time.
    fn direct_smeared(&self, ev: &PreparedEvent, sm: &Smearing, g: f64) -> f64 {
        let t_det = ev.t_s;
        let direct = match self.mode {
            CurrentMode::Fast => {
                let lambda = self.smeared_steps(sm, g, t_det);
                if lambda > 0.0 {
                    self.j0(ev, t_det, g) * lambda
                } else {
                    0.0
                }
            }
            CurrentMode::Exact if self.kernel.is_delta() => self.smeared_integrand(ev, sm, t_det, g),
            CurrentMode::Exact => self.convolve_smeared(ev, sm, g),
        };
        direct * sm.edge_factor
    }

    /// j0(R, t) m(q(t)) + σ Σ_b ±φ(x_b) ∂_b j0(R, t), the direct current at t averaged over the
    /// position error (0 for t ≤ 0; never negative).
    fn smeared_integrand(&self, ev: &PreparedEvent, sm: &Smearing, t: f64, g: f64) -> f64 {
        if t <= 0.0 {
            return 0.0;
        }
        let q = 0.5 * g * t * t;
        let m = sm.allowed_probability(q);
        let mut v = if m > 0.0 { self.j0(ev, t, g) * m } else { 0.0 };
        for (end, sign) in sm.ends() {
            let phi = end.density_factor(q);
            if phi > 0.0 {
                let (ahead, behind) = (&end.ahead, &end.behind);
                let d =
                    (self.j0_at(&ahead.0, &ahead.1, t, g) - self.j0_at(&behind.0, &behind.1, t, g)) / (2.0 * end.h_m);
                v += sign * sm.sigma_m * phi * d;
            }
        }
        v.max(0.0)
    }

    /// ∫ k(s) f(T − s) ds over the window (t = T − s > 0), f the smoothed integrand: the
    /// [`RESOLVED_PANELS`] uniform panels, each end's step refined at 0, ±½, ±1, ±2, ±3, ±5 and
    /// ±8 of its time spread (at the step itself when sharp), [`RESOLVED_NODES`] nodes each.
    fn convolve_smeared(&self, ev: &PreparedEvent, sm: &Smearing, g: f64) -> f64 {
        const OFFSETS: [f64; 13] = [-8.0, -5.0, -3.0, -2.0, -1.0, -0.5, 0.0, 0.5, 1.0, 2.0, 3.0, 5.0, 8.0];
        let t_det = ev.t_s;
        let w = self.kernel.window_s();
        let (lo, hi) = (-w, w.min(t_det));
        if lo >= hi {
            return 0.0;
        }
        let width = 2.0 * w / RESOLVED_PANELS as f64;
        let mut edges: Vec<f64> = (0..=RESOLVED_PANELS).map(|k| -w + k as f64 * width).collect();
        for (end, _) in sm.ends() {
            if let Some(t_b) = end.time_s(g) {
                let spread = end.time_spread_s(g, t_b);
                for c in OFFSETS {
                    edges.push(t_det - t_b + c * spread);
                    if spread == 0.0 {
                        break;
                    }
                }
            }
        }
        edges.retain(|&e| e > lo && e < hi);
        edges.push(lo);
        edges.push(hi);
        edges.sort_by(f64::total_cmp);
        edges.dedup();
        let mut sum = 0.0;
        for p in edges.windows(2) {
            let (c, h) = (0.5 * (p[0] + p[1]), 0.5 * (p[1] - p[0]));
            for &(x, wt) in &self.resolved_nodes {
                let s = c + h * x;
                sum += wt * h * self.kernel.density(s) * self.smeared_integrand(ev, sm, t_det - s, g);
            }
        }
        sum
    }

    /// Σ_intervals P(q_lo(R + δ) < q(T − t0 − ε) < q_hi(R + δ)) for `fast` mode: each end's step
    /// in time at t_b smoothed by the time kernel and the Gaussian of its time spread.
    fn smeared_steps(&self, sm: &Smearing, g: f64, t_det: f64) -> f64 {
        let tau = self.model.photodetachment.tau_s;
        let sigma_t = self.kernel.sigma_s;
        // P(q_b(R + δ) < q(T − t0 − ε)).
        let below = |end: &position_kernel::End| match end.time_s(g) {
            Some(t_b) => {
                let spread = end.time_spread_s(g, t_b);
                let c = position_kernel::logistic_gauss_cdf(t_det - t_b, tau, sigma_t.hypot(spread));
                // q grows with t for g > 0, falls for g < 0.
                if g > 0.0 { c } else { 1.0 - c }
            }
            None => end.below(0.5 * g * t_det * t_det),
        };
        sm.intervals
            .iter()
            .map(|(lo, hi)| below(lo) - below(hi))
            .sum::<f64>()
            .max(0.0)
    }

    /// ∂j0/∂g at fixed (R, t), by a central difference (j0 is smooth in g at fixed t).
    #[inline]
    pub fn dj0_dg(&self, ev: &PreparedEvent, t_s: f64, g: f64) -> f64 {
        let h = 1e-6 * g.abs().max(1.0);
        (self.j0(ev, t_s, g + h) - self.j0(ev, t_s, g - h)) / (2.0 * h)
    }

    /// ∫ f(t) δ_τ(T − t) dt over the allowed `intervals` (τ > 0), the way of `exact` mode:
    /// in y = (T − t)/τ, an interval covering the window takes the whole-line logistic Gauss rule,
    /// one with a single end inside the window the half-line rule of [`crate::likelihood::logistic_gauss`]
    /// (three evaluations of f each, exact to degree 5), and one with both ends inside panels.
    fn convolve(&self, intervals: &[(f64, f64)], t_det: f64, f: impl Fn(f64) -> f64) -> f64 {
        if self.kernel.has_resolution() {
            return self.convolve_resolved(intervals, t_det, f);
        }
        let tau = self.model.photodetachment.tau_s;
        let mut sum = 0.0;
        for &(a, b) in intervals {
            // y runs opposite to t: the interval (a, b) is y ∈ (y_lo, y_hi).
            let y_lo = (t_det - b) / tau;
            let y_hi = (t_det - a.max(0.0)) / tau;
            if y_lo >= WINDOW_TAUS || y_hi <= -WINDOW_TAUS || y_lo >= y_hi {
                continue;
            }
            let (lo_in, hi_in) = (y_lo > -WINDOW_TAUS, y_hi < WINDOW_TAUS);
            let rule = match (lo_in, hi_in) {
                (false, false) => {
                    let d = WHOLE_NODE * tau;
                    sum += WHOLE_W0 * f(t_det) + WHOLE_W1 * (f(t_det - d) + f(t_det + d));
                    continue;
                }
                (true, false) => crate::likelihood::logistic_gauss::upper_rule(y_lo),
                (false, true) => crate::likelihood::logistic_gauss::lower_rule(y_hi),
                (true, true) => {
                    sum += self.panels(y_lo, y_hi, t_det, &f);
                    continue;
                }
            };
            let (nodes, weights) = rule;
            for k in 0..3 {
                sum += weights[k] * f(t_det - tau * nodes[k]);
            }
        }
        sum
    }

    /// [`Self::convolve`] with the kernel of a time resolution: ∫ f(t) k(T − t) dt over the
    /// allowed intervals, in s = T − t within the window (|s| < W). An interval covering the
    /// window takes k's three-point rule (exact for polynomials of degree 5, as the logistic's);
    /// otherwise its part in the window is integrated on the [`RESOLVED_PANELS`] uniform panels
    /// of the window (cut at the interval's ends: never across a step) weighted by k.
    fn convolve_resolved(&self, intervals: &[(f64, f64)], t_det: f64, f: impl Fn(f64) -> f64) -> f64 {
        let w = self.kernel.window_s();
        let width = 2.0 * w / RESOLVED_PANELS as f64;
        let mut sum = 0.0;
        for &(a, b) in intervals {
            let s_lo = (t_det - b).max(-w);
            let s_hi = (t_det - a.max(0.0)).min(w);
            if s_lo >= s_hi {
                continue;
            }
            if t_det - b <= -w && t_det - a.max(0.0) >= w {
                let (d, w0, w1) = self.kernel.whole_line_rule();
                sum += w0 * f(t_det) + w1 * (f(t_det - d) + f(t_det + d));
                continue;
            }
            let mut lo = s_lo;
            while lo < s_hi {
                // The next edge of the uniform lattice −W + k width above lo.
                // (Rounding can put the computed edge at lo itself: then the one after it.)
                let mut next = -w + (((lo + w) / width).floor() + 1.0) * width;
                if next <= lo {
                    next += width;
                }
                let next = next.min(s_hi);
                let (c, h) = (0.5 * (lo + next), 0.5 * (next - lo));
                for &(x, wt) in &self.resolved_nodes {
                    let s = c + h * x;
                    sum += wt * h * self.kernel.density(s) * f(t_det - s);
                }
                lo = next;
            }
        }
        sum
    }

    /// ∫ f(T − τ y) w(y) dy over (y_lo, y_hi) ⊂ (−25, 25), by Gauss–Legendre on fixed panels.
    fn panels(&self, y_lo: f64, y_hi: f64, t_det: f64, f: &impl Fn(f64) -> f64) -> f64 {
        let tau = self.model.photodetachment.tau_s;
        let mut sum = 0.0;
        let mut lo = y_lo;
        while lo < y_hi {
            let next = next_panel_edge(lo).min(y_hi);
            let (c, h) = (0.5 * (lo + next), 0.5 * (next - lo));
            for &(x, w) in &self.nodes {
                let y = c + h * x;
                sum += w * h * crate::likelihood::logistic_gauss::weight(y) * f(t_det - tau * y);
            }
            lo = next;
        }
        sum
    }

    /// J(R, T; g) of the direct paths plus the background density; `scratch` holds the time
    /// intervals between calls (no allocation per call).
    pub fn current(&self, ev: &PreparedEvent, g: f64, scratch: &mut Vec<(f64, f64)>) -> f64 {
        let reflected = self.reflected_current(ev, g);
        self.current_with_reflected(ev, g, reflected, scratch)
    }

    /// [`Self::current`] with J_QR(g) already computed.
    fn current_with_reflected(&self, ev: &PreparedEvent, g: f64, reflected: f64, scratch: &mut Vec<(f64, f64)>) -> f64 {
        ev.allowed.time_intervals(g, scratch);
        let t_det = ev.t_s;
        let direct = if let Some(sm) = &ev.smearing {
            self.direct_smeared(ev, sm, g)
        } else if self.kernel.is_delta() {
            if inside(scratch, t_det) {
                self.j0(ev, t_det, g)
            } else {
                0.0
            }
        } else {
            match self.mode {
                CurrentMode::Fast => {
                    let lambda: f64 = self.smoothed(scratch, t_det);
                    if lambda > 0.0 {
                        self.j0(ev, t_det, g) * lambda
                    } else {
                        0.0
                    }
                }
                CurrentMode::Exact => self.convolve(scratch, t_det, |t| self.j0(ev, t, g)),
            }
        };
        (direct + reflected + self.unmodelled(ev, g)) / self.chamber_weight(ev, g)
    }

    /// What the current is divided by: with the map, P_c(g)/P_c(g0); with efficiencies,
    /// ε̄(g)/ε_s ([`efficiency`]); their product, 1 without either.
    #[inline]
    fn chamber_weight(&self, ev: &PreparedEvent, g: f64) -> f64 {
        let map = self
            .multiple_reflection_map
            .as_ref()
            .map_or(1.0, |m| m.chamber_weight(g));
        match &self.mean_efficiency {
            Some(e) => map * e.mean(g) / self.model.detector.efficiency(ev.surface),
            None => map,
        }
    }

    /// d chamber_weight / dg.
    fn chamber_weight_derivative(&self, ev: &PreparedEvent, g: f64) -> f64 {
        let (w, dw) = self
            .multiple_reflection_map
            .as_ref()
            .map_or((1.0, 0.0), |m| (m.chamber_weight(g), m.chamber_weight_derivative(g)));
        match &self.mean_efficiency {
            Some(e) => (dw * e.mean(g) + w * e.mean_derivative(g)) / self.model.detector.efficiency(ev.surface),
            None => dw,
        }
    }

    /// The direct current where no step lies within the convolution window of T: the
    /// whole-line rule (`exact`) or j0(T) (`fast`), a smooth function of g.
    fn direct_without_steps(&self, ev: &PreparedEvent, g: f64) -> f64 {
        let tau = self.model.photodetachment.tau_s;
        let t = ev.t_s;
        match self.mode {
            CurrentMode::Exact if self.kernel.has_resolution() => {
                let (d, w0, w1) = self.kernel.whole_line_rule();
                w0 * self.j0(ev, t, g) + w1 * (self.j0(ev, t - d, g) + self.j0(ev, t + d, g))
            }
            CurrentMode::Exact if tau > 0.0 => {
                let d = WHOLE_NODE * tau;
                WHOLE_W0 * self.j0(ev, t, g) + WHOLE_W1 * (self.j0(ev, t - d, g) + self.j0(ev, t + d, g))
            }
            _ => self.j0(ev, t, g),
        }
    }

    /// log J(R, T; g_k) for every point of `grid` into `out` (−∞ where J = 0): the same values as
    /// [`Self::current`] (to ~1e-10 relative), computed faster. The step-free part of the direct
    /// current is smooth in g, so its logarithm is interpolated across the grid by a Chebyshev
    /// series fitted once per event (checked against direct evaluation to 1e-10 at the
    /// midpoints; where the fit fails, every point is evaluated directly). Points with a step
    /// within the window and the background are added point by point; the reflected terms'
    /// steps are located once for the grid.
    pub fn log_current_on_grid(
        &self,
        ev: &PreparedEvent,
        grid: &[f64],
        out: &mut [f64],
        scratch: &mut Vec<(f64, f64)>,
    ) {
        let (g_lo, g_hi) = (grid[0], grid[grid.len() - 1]);
        let smooth = if !self.kernel.is_delta() && grid.len() > 32 {
            crate::numerics::Chebyshev::fit_checked(g_lo, g_hi, 1e-10, |g| self.direct_without_steps(ev, g).ln())
        } else {
            None
        };
        // J_QR on the whole grid at once (its steps located once), 0 without reflection.
        let mut reflected = vec![0.0; grid.len()];
        if self.model.reflection.enabled {
            self.add_reflected_on_grid(ev, grid, &mut reflected);
        }
        let Some(smooth) = smooth else {
            for ((o, &g), &r) in out.iter_mut().zip(grid).zip(&reflected) {
                let j = self.current_with_reflected(ev, g, r, scratch);
                *o = if j > 0.0 { j.ln() } else { f64::NEG_INFINITY };
            }
            return;
        };
        smooth.eval_many(grid, out);
        let t_det = ev.t_s;
        let w = self.kernel.window_s();
        let (w_lo, w_hi) = (t_det - w, t_det + w);
        for ((o, &g), &r) in out.iter_mut().zip(grid).zip(&reflected) {
            ev.allowed.time_intervals(g, scratch);
            // The interpolant holds when one allowed interval covers the whole window (with a
            // position resolution, also no end's smoothed step within reach of it).
            let covered = scratch.iter().any(|&(a, b)| a <= w_lo && b >= w_hi && w_lo > 0.0)
                && ev.smearing.as_ref().is_none_or(|sm| !sm.step_within(g, w_lo, w_hi));
            let direct = match self.mode {
                // Covered: J = the interpolated step-free current (for `fast`, Λ = 1 to e^−25).
                _ if covered => o.exp() * ev.smearing.as_ref().map_or(1.0, |sm| sm.edge_factor),
                _ if ev.smearing.is_some() => self.direct_smeared(ev, ev.smearing.as_ref().unwrap(), g),
                CurrentMode::Exact => self.convolve(scratch, t_det, |t| self.j0(ev, t, g)),
                CurrentMode::Fast => {
                    // J_τ = j0(T) Λ: Λ from the logistic steps (also their far tails, as in
                    // `current`).
                    let lambda: f64 = self.smoothed(scratch, t_det);
                    if lambda > 0.0 { o.exp() * lambda } else { 0.0 }
                }
            };
            let j = (direct + r + self.unmodelled(ev, g)) / self.chamber_weight(ev, g);
            *o = if j > 0.0 { j.ln() } else { f64::NEG_INFINITY };
        }
    }

    /// J(R, T; g) and ∂J/∂g, for the Fisher information. The step times move exactly as
    /// ∂t_s/∂g = −t_s / 2g (they are t_s = √(2 q_s / g) with q_s fixed by the geometry), giving
    /// the boundary terms of the convolution; the smooth part differentiates j0 under the integral.
    pub fn current_and_derivative(&self, ev: &PreparedEvent, g: f64, scratch: &mut Vec<(f64, f64)>) -> (f64, f64) {
        let j = self.current(ev, g, scratch);
        if ev.smearing.is_some() {
            // With a position resolution every step is smooth in g: a central difference.
            let h = 1e-5 * g.abs().max(1.0);
            let d = (self.current(ev, g + h, scratch) - self.current(ev, g - h, scratch)) / (2.0 * h);
            return (j, d);
        }
        let tau = self.model.photodetachment.tau_s;
        let t_det = ev.t_s;
        let pd = crate::physics::photodetachment::Photodetachment { tau_s: tau };
        let dt_dg = |t: f64| if t.is_finite() && t > 0.0 { -t / (2.0 * g) } else { 0.0 };
        let density = |s: f64| {
            if self.kernel.has_resolution() {
                self.kernel.density(s)
            } else {
                pd.density(s)
            }
        };
        let d = if self.kernel.is_delta() {
            if inside(scratch, t_det) {
                self.dj0_dg(ev, t_det, g)
            } else {
                0.0
            }
        } else {
            let boundary: f64 = match self.mode {
                CurrentMode::Fast => self.j0(ev, t_det, g),
                CurrentMode::Exact => 1.0,
            };
            let mut d = 0.0;
            for &(a, b) in scratch.iter() {
                let ja = if self.mode == CurrentMode::Exact {
                    self.j0(ev, a, g)
                } else {
                    1.0
                };
                let jb = if b.is_finite() && self.mode == CurrentMode::Exact {
                    self.j0(ev, b, g)
                } else {
                    1.0
                };
                if a > 0.0 {
                    d -= boundary * ja * density(t_det - a) * dt_dg(a);
                }
                if b.is_finite() {
                    d += boundary * jb * density(t_det - b) * dt_dg(b);
                }
            }
            d + match self.mode {
                CurrentMode::Fast => {
                    let lambda: f64 = self.smoothed(scratch, t_det);
                    self.dj0_dg(ev, t_det, g) * lambda
                }
                CurrentMode::Exact => self.convolve(scratch, t_det, |t| self.dj0_dg(ev, t, g)),
            }
        };
        // The reflected terms, by a central difference (smooth in g away from their own steps).
        let d_reflected = if self.model.reflection.enabled {
            let h = 1e-6 * g.abs().max(1.0);
            (self.reflected_current(ev, g + h) - self.reflected_current(ev, g - h)) / (2.0 * h)
        } else {
            0.0
        };
        // j is J/w_c (w_c = [`Self::chamber_weight`]); d, d_reflected are of J.
        let d_map = self
            .multiple_reflection_map
            .as_ref()
            .map_or(0.0, |m| ev.map_per_m2_s * m.weight_derivative(g));
        let (w, dw) = (self.chamber_weight(ev, g), self.chamber_weight_derivative(ev, g));
        (j, (d + d_reflected + d_map) / w - j * dw / w)
    }
}
