//! The running likelihood of g on a grid, and the estimators read from it.
//!
//! [`Accumulator::add`] validates one event and folds log J(R, T; g_k) into log L(g_k) for every
//! grid point, O(grid points) per event. At any moment [`Accumulator::estimate`] gives the seed's
//! estimator ǧ = ∫ g ℓ(g) dg (eq. MeanEstimator), the standard deviation of ℓ, the maximum of the
//! likelihood on the grid, central 68 % and 95 % credible intervals, and the support
//! [g_min, g_max] where L > 0; no estimate before an event is used (the flat likelihood of no
//! data would only give the centre of the grid). Numerics are in log space; the normalised ℓ = L / ∫ L dg is formed
//! only when read, with the trapezoidal rule on the grid.
//!
//! Validation before use: finite numbers, T > 0, the point on its declared surface within
//! [`SURFACE_TOLERANCE_M`]. Disk events are counted but carry no information on g and are not
//! used. An event whose current vanishes for every g of the grid is refused as impossible (never
//! folded in as −∞, which would erase the likelihood). Two accumulators over the same grid merge
//! by adding log L, so sharded streams combine.

use std::fmt;

use crate::config::Config;
use crate::event::Event;
use crate::likelihood::CurrentModel;
use crate::nuisance::{Folded, Marginal, NuisanceSummary};

/// How far from its declared surface a detected point may lie, m: 1 mm. A detector reports
/// positions rounded and calibrated (0.1 mm rounding moves a wall point by up to 87 µm off the
/// cylinder); a valid event is projected onto its surface before the likelihood
/// ([`Accumulator::projected`]), which moves it by less than the shadow edges move for a change
/// of g of 0.01 m/s². Farther off, the event is refused as off its surface.
pub const SURFACE_TOLERANCE_M: f64 = 1e-3;

/// The uniform g grid g_k = first + k step, k = 0 … points − 1 (m/s²).
#[derive(Debug, Clone, PartialEq)]
pub struct Grid {
    pub g_m_s2: Vec<f64>,
}

impl Grid {
    pub fn uniform(g_min: f64, g_max: f64, points: usize) -> Grid {
        assert!(points >= 2 && g_max > g_min, "grid needs 2 points and g_max > g_min");
        let step = (g_max - g_min) / (points - 1) as f64;
        Grid {
            g_m_s2: (0..points).map(|k| g_min + step * k as f64).collect(),
        }
    }

    pub fn from_config(config: &Config) -> Grid {
        let e = config.estimator();
        Grid::uniform(e.g_min_m_s2(), e.g_max_m_s2(), e.grid_points() as usize)
    }

    pub fn len(&self) -> usize {
        self.g_m_s2.len()
    }

    pub fn is_empty(&self) -> bool {
        self.g_m_s2.is_empty()
    }

    pub fn first(&self) -> f64 {
        self.g_m_s2[0]
    }

    pub fn step(&self) -> f64 {
        self.g_m_s2[1] - self.g_m_s2[0]
    }
}

/// Why an event was not folded in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Rejection {
    /// A coordinate or the time is NaN or infinite.
    NonFinite,
    /// Detected time T ≤ 0.
    NonPositiveTime,
    /// The point is not on the surface it declares.
    OffSurface,
    /// The current vanishes for every g of the grid.
    Impossible,
    /// The record could not be decoded (bad number, unknown surface name, wrong field count,
    /// a message of the wrong length).
    Malformed,
    /// A message with a surface code that is none of the `SURFACE_*` constants.
    UnknownSurface,
    /// A message of another run than the one being estimated.
    WrongRun,
    /// An event id at or beyond the end of its run (the source said how many events the run
    /// has), or more than `ID_WINDOW` (the live estimator's, `gbar_live::estimator::ID_WINDOW`) beyond the ids received so far
    /// (a foreign writer: it could otherwise fake millions of missing events).
    IdOutOfRange,
}

impl Rejection {
    pub const ALL: [Rejection; 8] = [
        Rejection::NonFinite,
        Rejection::NonPositiveTime,
        Rejection::OffSurface,
        Rejection::Impossible,
        Rejection::Malformed,
        Rejection::UnknownSurface,
        Rejection::WrongRun,
        Rejection::IdOutOfRange,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            Rejection::NonFinite => "non_finite",
            Rejection::NonPositiveTime => "non_positive_time",
            Rejection::OffSurface => "off_surface",
            Rejection::Impossible => "impossible_for_every_g",
            Rejection::Malformed => "malformed",
            Rejection::UnknownSurface => "unknown_surface",
            Rejection::WrongRun => "wrong_run",
            Rejection::IdOutOfRange => "event_id_out_of_range",
        }
    }
}

impl fmt::Display for Rejection {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Rejection::NonFinite => "a coordinate or the time is not a finite number",
            Rejection::NonPositiveTime => "the detected time is not > 0",
            Rejection::OffSurface => "the point lies more than 1 mm off its declared surface",
            Rejection::Impossible => "no g of the grid can produce this event",
            Rejection::Malformed => "the record could not be decoded",
            Rejection::UnknownSurface => "the surface code is none of the SURFACE_* constants",
            Rejection::WrongRun => "the run id is not that of the run being estimated",
            Rejection::IdOutOfRange => {
                "the event id is beyond the end of the run, or implausibly far beyond the ids received"
            }
        })
    }
}

/// What happened to one event.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// Folded into the likelihood.
    Used,
    /// A valid disk event: counted, not used.
    Disk,
    Rejected(Rejection),
}

/// The estimate read from the likelihood.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// ǧ, mean of ℓ, m/s².
    pub g_mean_m_s2: f64,
    /// Standard deviation of ℓ, m/s².
    pub g_std_m_s2: f64,
    /// Grid point of largest likelihood, m/s².
    pub g_mle_m_s2: f64,
    /// Central 68 % credible interval of ℓ.
    pub ci68_m_s2: (f64, f64),
    /// Central 95 % credible interval of ℓ.
    pub ci95_m_s2: (f64, f64),
    /// Lowest and highest grid points where L > 0.
    pub support_m_s2: (f64, f64),
    /// Whether ℓ at an end of the grid exceeds 1e-6 of its maximum: the grid cuts the
    /// likelihood, and the estimates are biased towards the grid's centre (widen the grid).
    pub truncated: bool,
}

/// Counts kept by the accumulator.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counts {
    pub received: u64,
    pub used: u64,
    pub disk: u64,
    /// Rejections per [`Rejection`] (indexed in the order of [`Rejection::ALL`]).
    pub rejected_by: [u64; Rejection::ALL.len()],
}

impl Counts {
    pub fn rejected(&self) -> u64 {
        self.rejected_by.iter().sum()
    }
}

/// The running log-likelihood on a grid.
#[derive(Debug, Clone)]
pub struct Accumulator {
    current: CurrentModel,
    grid: Grid,
    log_l: Vec<f64>,
    counts: Counts,
    scratch_log_j: Vec<f64>,
    scratch_intervals: Vec<(f64, f64)>,
    /// With the adaptive grid: the accepted events and the configured range.
    adaptive: Option<Adaptive>,
    /// With the disk-count term: ln P_disk(g_k) on the current grid.
    disk_log_p: Option<Vec<f64>>,
    /// With nuisance parameters: the log-likelihood of every node; `log_l` is then their
    /// marginal ([`crate::nuisance`]).
    nuisance: Option<Box<Marginal>>,
}

/// State of the adaptive grid: every used event is kept (as projected onto its surface, 48
/// bytes), so that log L can be recomputed on a new grid.
#[derive(Debug, Clone)]
struct Adaptive {
    kept: Vec<Event>,
    /// The range the grid may cover (the prior's support).
    range: (f64, f64),
}

/// Log-likelihood drop below the maximum beyond which the grid need not extend (e^−40 ≈ 4e-18).
pub const ADAPTIVE_LOG_DROP: f64 = 40.0;

impl Accumulator {
    pub fn new(current: CurrentModel, grid: Grid) -> Accumulator {
        let n = grid.len();
        Accumulator {
            current,
            grid,
            log_l: vec![0.0; n],
            counts: Counts::default(),
            scratch_log_j: vec![0.0; n],
            scratch_intervals: Vec::new(),
            adaptive: None,
            disk_log_p: None,
            nuisance: None,
        }
    }

    /// Marginalise the nuisance parameters of `marginal` (built for this accumulator's range of
    /// g); call before adding events. Refused with the disk-count term (the configuration
    /// refuses the two together).
    pub fn with_nuisance(mut self, mut marginal: Marginal) -> Accumulator {
        assert!(
            self.disk_log_p.is_none(),
            "nuisance parameters are not marginalised with the disk-count term"
        );
        marginal.recompute(&self.grid);
        self.log_l.iter_mut().for_each(|l| *l = 0.0);
        self.nuisance = Some(Box::new(marginal));
        self
    }

    /// The range of g this accumulator's grid may cover ([`analysis_range_m_s2`] of its start).
    pub fn range_m_s2(&self) -> (f64, f64) {
        match &self.adaptive {
            Some(a) => a.range,
            None => analysis_range_m_s2(&self.grid, None),
        }
    }

    /// Add N_disk ln P_disk(g) to the likelihood (see [`crate::likelihood::disk_count`]); call before adding
    /// events.
    pub fn with_disk_count_term(mut self) -> Accumulator {
        self.disk_log_p = Some(crate::likelihood::disk_count::log_disk_probability(
            &self.current.model,
            &self.grid.g_m_s2,
        ));
        self
    }

    /// An accumulator whose grid follows the posterior within `limits` (m/s²): it starts on
    /// `grid`; while the region where log L is within [`ADAPTIVE_LOG_DROP`] of its maximum
    /// reaches an end of the grid, it widens (up to `limits`); when that region spans less than
    /// a quarter of the grid, it re-grids (same number of points) on it. Each re-grid
    /// recomputes log L from the kept events, so the estimate is that of a fixed grid as fine
    /// as the last one, and the likelihood is cut only where `limits` cut it.
    pub fn new_adaptive(current: CurrentModel, grid: Grid, limits: (f64, f64)) -> Accumulator {
        let range = analysis_range_m_s2(&grid, Some(limits));
        let mut acc = Accumulator::new(current, grid);
        acc.adaptive = Some(Adaptive {
            kept: Vec::new(),
            range,
        });
        acc
    }

    /// The accumulator of a configuration (adaptive unless `estimator.adaptive = false`).
    pub fn from_config(config: &Config) -> Accumulator {
        Self::from_config_with_mode(config, config.estimator().mode())
    }

    /// The accumulator of a configuration with another evaluation mode.
    pub fn from_config_with_mode(config: &Config, mode: crate::config::CurrentMode) -> Accumulator {
        let e = config.estimator();
        let acc = Self::with_settings(
            CurrentModel::from_config_with_mode(config, mode),
            Grid::from_config(config),
            e.adaptive_limits_m_s2(),
            e.disk_count_term(),
        );
        match Marginal::from_config(config, mode, acc.range_m_s2()) {
            Some(m) => acc.with_nuisance(m),
            None => acc,
        }
    }

    /// The one constructor behind `gbar estimate`, the live estimator and the studies: an
    /// accumulator starting on `grid`, adaptive within the given limits or fixed (`None`), with
    /// or without the disk-count term.
    pub fn with_settings(
        current: CurrentModel,
        grid: Grid,
        adaptive_limits_m_s2: Option<(f64, f64)>,
        disk_count_term: bool,
    ) -> Accumulator {
        let acc = match adaptive_limits_m_s2 {
            Some(limits) => Accumulator::new_adaptive(current, grid, limits),
            None => Accumulator::new(current, grid),
        };
        if disk_count_term {
            acc.with_disk_count_term()
        } else {
            acc
        }
    }

    /// The current grid (it moves when the accumulator is adaptive).
    pub fn grid(&self) -> &Grid {
        &self.grid
    }

    pub fn is_adaptive(&self) -> bool {
        self.adaptive.is_some()
    }

    pub fn counts(&self) -> &Counts {
        &self.counts
    }

    pub fn current_model(&self) -> &CurrentModel {
        &self.current
    }

    /// log L(g_k), unnormalised (−∞ where L = 0).
    pub fn log_likelihood(&self) -> &[f64] {
        &self.log_l
    }

    /// Check an event without folding it in.
    pub fn validate(&self, e: &Event) -> Result<(), Rejection> {
        let p = &e.position_m;
        if !(p.x.is_finite() && p.y.is_finite() && p.z.is_finite() && e.t_s.is_finite()) {
            return Err(Rejection::NonFinite);
        }
        if e.t_s <= 0.0 {
            return Err(Rejection::NonPositiveTime);
        }
        if !self
            .current
            .model
            .geometry
            .on_surface(e.surface, p, SURFACE_TOLERANCE_M)
            && !self
                .nuisance
                .as_ref()
                .is_some_and(|m| m.on_some_surface(e.surface, p, SURFACE_TOLERANCE_M))
        {
            return Err(Rejection::OffSurface);
        }
        Ok(())
    }

    /// `e` with its point projected onto its surface
    /// ([`crate::physics::geometry::Geometry::project_onto`]): what is analysed of a valid event.
    pub fn projected(&self, e: &Event) -> Event {
        let mut p = *e;
        p.position_m = self.current.model.geometry.project_onto(e.surface, &e.position_m);
        p
    }

    /// Count a record that could not even be decoded into an event.
    pub fn reject_malformed(&mut self) {
        self.reject(Rejection::Malformed);
    }

    /// Count a record refused before validation (undecodable, of another run, …).
    pub fn reject(&mut self, reason: Rejection) {
        self.counts.received += 1;
        self.counts.rejected_by[reason as usize] += 1;
    }

    /// Validate and fold in many events, computing their log J on the grid in parallel (rayon)
    /// and adding them in order, so the result is bit for bit that of calling [`Self::add`] on
    /// each in turn, whatever the number of threads. An adaptive accumulator adds one by one.
    pub fn add_batch(&mut self, events: &[Event]) -> Vec<Outcome> {
        use rayon::prelude::*;
        if self.adaptive.is_some() || self.nuisance.is_some() {
            return events.iter().map(|e| self.add(e)).collect();
        }
        const CHUNK: usize = 64;
        let n = self.grid.len();
        let mut outcomes = Vec::with_capacity(events.len());
        for chunk in events.chunks(CHUNK * rayon::current_num_threads().max(1)) {
            let this = &*self;
            let computed: Vec<(Result<(), Outcome>, Vec<f64>)> = chunk
                .par_iter()
                .map_init(Vec::new, |scratch, e| match this.validate(e) {
                    Err(r) => (Err(Outcome::Rejected(r)), Vec::new()),
                    Ok(()) if !e.surface.is_chamber() => (Err(Outcome::Disk), Vec::new()),
                    Ok(()) => {
                        let mut lj = vec![0.0; n];
                        let p = this.current.prepare(&this.projected(e));
                        this.current
                            .log_current_on_grid(&p, &this.grid.g_m_s2, &mut lj, scratch);
                        (Ok(()), lj)
                    }
                })
                .collect();
            for (result, lj) in computed {
                self.counts.received += 1;
                let outcome = match result {
                    Err(o) => o,
                    Ok(()) if lj.iter().all(|&x| x == f64::NEG_INFINITY) => Outcome::Rejected(Rejection::Impossible),
                    Ok(()) => {
                        for (l, x) in self.log_l.iter_mut().zip(&lj) {
                            *l += x;
                        }
                        Outcome::Used
                    }
                };
                self.count(outcome);
                outcomes.push(outcome);
            }
        }
        outcomes
    }

    /// Validate `e` and fold it in.
    pub fn add(&mut self, e: &Event) -> Outcome {
        self.counts.received += 1;
        let outcome = match self.validate(e) {
            Err(r) => Outcome::Rejected(r),
            Ok(()) if !e.surface.is_chamber() => Outcome::Disk,
            Ok(()) if self.nuisance.is_some() => self.fold_marginal(e),
            Ok(()) => self.fold(e),
        };
        self.count(outcome);
        outcome
    }

    /// Count an outcome; a disk event adds its ln P_disk(g) when the disk-count term is on.
    fn count(&mut self, outcome: Outcome) {
        match outcome {
            Outcome::Used => self.counts.used += 1,
            Outcome::Disk => {
                self.counts.disk += 1;
                if let Some(d) = &self.disk_log_p {
                    for (l, x) in self.log_l.iter_mut().zip(d) {
                        *l += x;
                    }
                }
            }
            Outcome::Rejected(r) => self.counts.rejected_by[r as usize] += 1,
        }
    }

    /// log J of one prepared event on every point of `grid`, into `out`; whether any is finite.
    fn log_j_on_grid(
        current: &CurrentModel,
        prepared: &crate::likelihood::PreparedEvent,
        grid: &Grid,
        out: &mut [f64],
        scratch: &mut Vec<(f64, f64)>,
    ) -> bool {
        current.log_current_on_grid(prepared, &grid.g_m_s2, out, scratch);
        out.iter().any(|&lj| lj > f64::NEG_INFINITY)
    }

    fn fold(&mut self, e: &Event) -> Outcome {
        let projected = self.projected(e);
        let prepared = self.current.prepare(&projected);
        let mut any = Self::log_j_on_grid(
            &self.current,
            &prepared,
            &self.grid,
            &mut self.scratch_log_j,
            &mut self.scratch_intervals,
        );
        if !any && let Some(range) = self.adaptive.as_ref().map(|a| a.range) {
            // Impossible on a narrowed grid: look again on the whole range.
            if (self.grid.first(), self.grid.g_m_s2[self.grid.len() - 1]) != range {
                self.regrid(range.0, range.1);
                any = Self::log_j_on_grid(
                    &self.current,
                    &prepared,
                    &self.grid,
                    &mut self.scratch_log_j,
                    &mut self.scratch_intervals,
                );
            }
        }
        if !any {
            return Outcome::Rejected(Rejection::Impossible);
        }
        for (l, lj) in self.log_l.iter_mut().zip(&self.scratch_log_j) {
            *l += lj;
        }
        if let Some(a) = &mut self.adaptive {
            a.kept.push(projected);
            self.adapt();
        }
        Outcome::Used
    }

    /// [`Self::fold`] with nuisance parameters: every node's term, then the marginal.
    fn fold_marginal(&mut self, e: &Event) -> Outcome {
        let mut marginal = self.nuisance.take().expect("nuisance parameters");
        let mut folded = marginal.fold(e, &self.grid);
        if folded == Folded::NoneOnGrid
            && let Some(range) = self.adaptive.as_ref().map(|a| a.range)
            && (self.grid.first(), self.grid.g_m_s2[self.grid.len() - 1]) != range
        {
            // Impossible on a narrowed grid: look again on the whole range.
            self.nuisance = Some(marginal);
            self.regrid(range.0, range.1);
            marginal = self.nuisance.take().expect("nuisance parameters");
            folded = marginal.fold(e, &self.grid);
        }
        marginal.marginal_log_likelihood(&mut self.log_l);
        self.nuisance = Some(marginal);
        if folded != Folded::Added {
            return Outcome::Rejected(Rejection::Impossible);
        }
        self.adapt();
        Outcome::Used
    }

    /// With nuisance parameters: what the events say of them, and the estimate with them fixed
    /// at the configured values; `None` without nuisance parameters or before any event.
    pub fn nuisance_summary(&self) -> Option<NuisanceSummary> {
        let m = self.nuisance.as_ref()?;
        self.has_information().then(|| m.summary(&self.grid))
    }

    /// The nuisance parameters' nodes, when the estimate is marginalised over some.
    pub(crate) fn marginal(&self) -> Option<&Marginal> {
        self.nuisance.as_deref()
    }

    /// Whether the estimate is marginalised over nuisance parameters.
    pub fn has_nuisance(&self) -> bool {
        self.nuisance.is_some()
    }

    /// Widen or narrow the adaptive grid to the region where log L is significant.
    fn adapt(&mut self) {
        let Some(range) = self.adaptive.as_ref().map(|a| a.range) else {
            return;
        };
        // Each widening at least doubles the grid (or reaches the limits): a few suffice.
        for _ in 0..16 {
            let n = self.grid.len();
            let max = self.log_l.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let Some(first) = self.log_l.iter().position(|&l| l > max - ADAPTIVE_LOG_DROP) else {
                return;
            };
            let last = self
                .log_l
                .iter()
                .rposition(|&l| l > max - ADAPTIVE_LOG_DROP)
                .expect("first exists");
            let (lo, hi) = (self.grid.first(), self.grid.g_m_s2[n - 1]);
            let step = self.grid.step();
            let width = hi - lo;
            // An end may widen if it is not yet at the limit (to rounding: the last point of a
            // uniform grid is computed, and can fall an ulp short of the limit it was made for).
            let near = |x: f64, y: f64| (x - y).abs() <= 1e-12 * x.abs().max(y.abs()).max(1.0);
            let low_open = first == 0 && lo > range.0 && !near(lo, range.0);
            let high_open = last == n - 1 && hi < range.1 && !near(hi, range.1);
            if low_open || high_open {
                let a = if low_open { (lo - width).max(range.0) } else { lo };
                let b = if high_open { (hi + width).min(range.1) } else { hi };
                self.regrid(a, b);
            } else {
                if (last - first + 1) * 4 < n {
                    // The region with a quarter of its width again on each side (the grid is
                    // then 1.5 times the region), so that the next events (the maximum drifts,
                    // the region shrinks) do not reach an end at once: a grid fitted to the
                    // region widened and narrowed again and again, each time recomputing every
                    // event.
                    let (ga, gb) = (self.grid.g_m_s2[first], self.grid.g_m_s2[last]);
                    let margin = 0.25 * (gb - ga) + 2.0 * step;
                    self.regrid((ga - margin).max(range.0), (gb + margin).min(range.1));
                }
                return;
            }
        }
    }

    /// Recompute log L from the kept events on a new grid of the same size over [a, b].
    fn regrid(&mut self, a: f64, b: f64) {
        let Some(adaptive) = self.adaptive.take() else { return };
        self.grid = Grid::uniform(a, b, self.grid.len());
        self.log_l.iter_mut().for_each(|l| *l = 0.0);
        if let Some(marginal) = &mut self.nuisance {
            marginal.recompute(&self.grid);
            marginal.marginal_log_likelihood(&mut self.log_l);
            self.adaptive = Some(adaptive);
            return;
        }
        if self.disk_log_p.is_some() {
            let d = crate::likelihood::disk_count::log_disk_probability(&self.current.model, &self.grid.g_m_s2);
            for (l, x) in self.log_l.iter_mut().zip(&d) {
                *l += self.counts.disk as f64 * x;
            }
            self.disk_log_p = Some(d);
        }
        for e in &adaptive.kept {
            let p = self.current.prepare(e);
            Self::log_j_on_grid(
                &self.current,
                &p,
                &self.grid,
                &mut self.scratch_log_j,
                &mut self.scratch_intervals,
            );
            for (l, lj) in self.log_l.iter_mut().zip(&self.scratch_log_j) {
                *l += lj;
            }
        }
        self.adaptive = Some(adaptive);
    }

    /// Combine another accumulator over the same grid and model (sharded streams).
    pub fn merge(&mut self, other: &Accumulator) -> Result<(), MergeError> {
        if self.grid != other.grid {
            return Err(MergeError::GridMismatch);
        }
        if self.disk_log_p.is_some() != other.disk_log_p.is_some() {
            return Err(MergeError::TermMismatch);
        }
        match (&mut self.nuisance, &other.nuisance) {
            (None, None) => {
                for (a, b) in self.log_l.iter_mut().zip(&other.log_l) {
                    *a += b;
                }
            }
            (Some(m), Some(o)) if m.same_parameters(o) => {
                m.merge(o, &self.grid);
                m.marginal_log_likelihood(&mut self.log_l);
            }
            _ => return Err(MergeError::NuisanceMismatch),
        }
        let (c, o) = (&mut self.counts, &other.counts);
        c.received += o.received;
        c.used += o.used;
        c.disk += o.disk;
        for (a, b) in c.rejected_by.iter_mut().zip(o.rejected_by) {
            *a += b;
        }
        Ok(())
    }

    /// The normalised likelihood ℓ(g_k) (∫ ℓ dg = 1 with the trapezoidal rule), or `None` when
    /// L = 0 on the whole grid.
    pub fn normalised(&self) -> Option<Vec<f64>> {
        normalise(&self.log_l, self.grid.step())
    }

    /// Whether some event has informed the likelihood: a used chamber event, or a disk event
    /// with the disk-count term. Before that, log L is flat and its "estimate" would only be
    /// the centre of the grid.
    pub fn has_information(&self) -> bool {
        self.counts.used > 0 || (self.disk_log_p.is_some() && self.counts.disk > 0)
    }

    /// The current estimate, or `None` when no event has informed the likelihood (see
    /// [`Self::has_information`]) or L = 0 on the whole grid.
    pub fn estimate(&self) -> Option<Estimate> {
        if !self.has_information() {
            return None;
        }
        estimate_from_log_likelihood(&self.grid, &self.log_l)
    }
}

/// Refused merge.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum MergeError {
    #[error("the two accumulators have different g grids")]
    GridMismatch,
    #[error("one accumulator has the disk-count term and the other has not")]
    TermMismatch,
    #[error("the two accumulators marginalise different nuisance parameters")]
    NuisanceMismatch,
}

/// The range of g an accumulator starting on `grid` may visit: the adaptive limits (widened to
/// hold the grid), or the grid itself when it is fixed (`None`).
pub fn analysis_range_m_s2(grid: &Grid, adaptive_limits_m_s2: Option<(f64, f64)>) -> (f64, f64) {
    let (first, last) = (grid.first(), grid.g_m_s2[grid.len() - 1]);
    match adaptive_limits_m_s2 {
        Some((lo, hi)) => (lo.min(first), hi.max(last)),
        None => (first, last),
    }
}

/// ℓ = L / ∫ L dg on a uniform grid of step `step`, from log L.
pub fn normalise(log_l: &[f64], step: f64) -> Option<Vec<f64>> {
    let max = log_l.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if max == f64::NEG_INFINITY {
        return None;
    }
    let l: Vec<f64> = log_l.iter().map(|&x| (x - max).exp()).collect();
    let n = l.len();
    let integral = step * (l.iter().sum::<f64>() - 0.5 * (l[0] + l[n - 1]));
    Some(l.iter().map(|x| x / integral).collect())
}

/// Read the estimators from log L on a grid.
pub fn estimate_from_log_likelihood(grid: &Grid, log_l: &[f64]) -> Option<Estimate> {
    let ell = normalise(log_l, grid.step())?;
    Some(estimate_from_normalised(grid, log_l, &ell))
}

/// The estimate from log L and its normalised ℓ (from [`normalise`]), for a caller that needs ℓ
/// as well and should not compute it twice.
pub fn estimate_from_normalised(grid: &Grid, log_l: &[f64], ell: &[f64]) -> Estimate {
    let h = grid.step();
    let g = &grid.g_m_s2;
    let n = g.len();
    let w = |k: usize| if k == 0 || k == n - 1 { 0.5 * h } else { h };
    let mean: f64 = (0..n).map(|k| w(k) * g[k] * ell[k]).sum();
    let var: f64 = (0..n).map(|k| w(k) * (g[k] - mean).powi(2) * ell[k]).sum();
    let k_max = (0..n)
        .max_by(|&a, &b| log_l[a].total_cmp(&log_l[b]))
        .expect("non-empty grid");
    let k_lo = (0..n).find(|&k| log_l[k] > f64::NEG_INFINITY).expect("some L > 0");
    let k_hi = (0..n)
        .rev()
        .find(|&k| log_l[k] > f64::NEG_INFINITY)
        .expect("some L > 0");
    // Cumulative trapezoid of ℓ, then linear interpolation of its inverse.
    let mut cdf = vec![0.0; n];
    for k in 1..n {
        cdf[k] = cdf[k - 1] + 0.5 * h * (ell[k - 1] + ell[k]);
    }
    let total = cdf[n - 1];
    let quantile = |p: f64| -> f64 {
        let target = p * total;
        let k = cdf.partition_point(|&c| c < target).clamp(1, n - 1);
        let (c0, c1) = (cdf[k - 1], cdf[k]);
        let f = if c1 > c0 { (target - c0) / (c1 - c0) } else { 0.0 };
        g[k - 1] + f * h
    };
    Estimate {
        g_mean_m_s2: mean,
        g_std_m_s2: var.max(0.0).sqrt(),
        g_mle_m_s2: g[k_max],
        ci68_m_s2: (quantile(0.16), quantile(0.84)),
        ci95_m_s2: (quantile(0.025), quantile(0.975)),
        support_m_s2: (g[k_lo], g[k_hi]),
        truncated: ell[0].max(ell[n - 1]) > 1e-6 * ell[k_max],
    }
}

/// How many events of a stream were seen again (the same id) or are missing from its ids.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct IdCounts {
    /// Seen again with the same content: ignored.
    pub n_duplicate: u64,
    /// Seen again with another content: ignored, the first kept.
    pub n_conflicting: u64,
    /// Ids below the highest seen that never came.
    pub n_missing: u64,
}

/// The grid as reported: first and last point and the number of points (m/s²).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct GridRange {
    pub min: f64,
    pub max: f64,
    pub points: usize,
}

/// The result of an analysis as `gbar estimate --json` prints it (and the estimator's final
/// `--json`, which adds the run's state): the counts, the estimate, the grid and the settings.
/// Without an estimate (no event used, or a vanishing likelihood) every estimate field is
/// `None` (JSON null) and the counts say why.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct EstimateReport {
    pub n_events: u64,
    pub n_used: u64,
    pub n_disk: u64,
    pub n_rejected: u64,
    /// Rejections by reason, keyed by [`Rejection::as_str`].
    pub rejected_by: std::collections::BTreeMap<&'static str, u64>,
    pub g_mean_m_s2: Option<f64>,
    pub g_std_m_s2: Option<f64>,
    pub g_mle_m_s2: Option<f64>,
    pub ci68_m_s2: Option<[f64; 2]>,
    pub ci95_m_s2: Option<[f64; 2]>,
    pub support_m_s2: Option<[f64; 2]>,
    /// Whether the grid cut the likelihood ([`Estimate::truncated`]).
    pub truncated: Option<bool>,
    pub grid: GridRange,
    /// The evaluation mode of the current.
    pub mode: String,
    /// Whether the grid follows the posterior.
    pub adaptive: bool,
    /// With `[estimator] nuisance`: the estimate above is marginalised over these parameters;
    /// what the events say of them, and the estimate with them fixed.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub nuisance: Option<NuisanceReport>,
    #[serde(flatten)]
    pub ids: IdCounts,
}

/// The nuisance part of [`EstimateReport`].
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct NuisanceReport {
    pub parameters: Vec<crate::nuisance::NuisanceParameterSummary>,
    /// How many nodes the posterior of θ spreads over (below [`crate::nuisance::COARSE_NODES`]:
    /// too coarse, `coarse` is true).
    pub effective_nodes: f64,
    pub coarse: bool,
    /// Some parameter's posterior is cut at its prior's limit
    /// ([`crate::nuisance::NuisanceParameterSummary::at_prior_limit`]): the estimate is not to
    /// be trusted.
    pub at_prior_limit: bool,
    /// With θ fixed at the configured values: ǧ, σ and the 68 % interval (`null` when the
    /// events exclude those values).
    pub fixed_g_mean_m_s2: Option<f64>,
    pub fixed_g_std_m_s2: Option<f64>,
    pub fixed_ci68_m_s2: Option<[f64; 2]>,
    /// The marginal 68 % interval's width over the θ-fixed one's.
    pub ci68_width_ratio: Option<f64>,
}

impl EstimateReport {
    /// The report of `acc` with its estimate `e` (if any), analysed in `mode`.
    pub fn new(acc: &Accumulator, e: Option<&Estimate>, mode: crate::config::CurrentMode, ids: IdCounts) -> Self {
        let c = acc.counts();
        let g = &acc.grid().g_m_s2;
        let pair = |p: (f64, f64)| [p.0, p.1];
        EstimateReport {
            n_events: c.received,
            n_used: c.used,
            n_disk: c.disk,
            n_rejected: c.rejected(),
            rejected_by: Rejection::ALL
                .iter()
                .map(|r| (r.as_str(), c.rejected_by[*r as usize]))
                .collect(),
            g_mean_m_s2: e.map(|e| e.g_mean_m_s2),
            g_std_m_s2: e.map(|e| e.g_std_m_s2),
            g_mle_m_s2: e.map(|e| e.g_mle_m_s2),
            ci68_m_s2: e.map(|e| pair(e.ci68_m_s2)),
            ci95_m_s2: e.map(|e| pair(e.ci95_m_s2)),
            support_m_s2: e.map(|e| pair(e.support_m_s2)),
            truncated: e.map(|e| e.truncated),
            grid: GridRange {
                min: g[0],
                max: g[g.len() - 1],
                points: g.len(),
            },
            mode: mode.to_string(),
            adaptive: acc.is_adaptive(),
            nuisance: acc.nuisance_summary().map(|n| NuisanceReport {
                at_prior_limit: n.at_prior_limit(),
                coarse: n.is_coarse(),
                ci68_width_ratio: e.and_then(|e| n.ci68_width_ratio(e)),
                parameters: n.parameters,
                effective_nodes: n.effective_nodes,
                fixed_g_mean_m_s2: n.fixed.map(|f| f.g_mean_m_s2),
                fixed_g_std_m_s2: n.fixed.map(|f| f.g_std_m_s2),
                fixed_ci68_m_s2: n.fixed.map(|f| pair(f.ci68_m_s2)),
            }),
            ids,
        }
    }
}
