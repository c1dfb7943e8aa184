//! Nuisance parameters: the estimate of g marginalised over up to two parameters of the model
//! known only to a Gaussian prior (`[estimator] nuisance`, issue 16 §3).
//!
//! For parameters θ (a disk's height, the excess energy, …; the table is
//! [`crate::config::parameters::PARAMETERS`]) with prior π(θ), the posterior of g is
//!
//!   ℓ(g) ∝ ∫ π(θ) Π_i J(R_i, T_i; g, θ) / P_c(g, θ) dθ,
//!
//! with P_c(g, θ) the probability that an atom annihilates in the chamber (not on the disks):
//! each factor J / P_c is the density of a chamber event given that the atom reached the chamber,
//! so the likelihood compares values of θ fairly. (The seed's Π J of a fixed model is P_c^N times
//! it; P_c moves with the disks' size and the velocities, and N ln P_c would pull θ towards
//! whatever lets more atoms reach the chamber, by tens of units of log-likelihood at N = 1000.)
//! Without quantum reflection every atom missing the disks reaches the chamber, so
//! P_c = 1 − P_disk, computed per node by [`crate::likelihood::disk_count`] (2 million sampled
//! launch velocities, the same for every node when only the disks move) at Chebyshev points of g
//! and interpolated. (With efficiencies below 1 each event's current is ε_s J / ε̄, whose integral
//! over the chamber is P_c too: the same normalisation.)
//!
//! The integral is the trapezoidal rule on K nodes per parameter ([`NuisanceConfig::nodes`]:
//! 15 by default, uniform over ±3 σ of the prior at the start), and for two parameters on their
//! product: [`Marginal`] keeps log L_j(g) = Σ_i ln(J/P_c)(g, θ_j) for every node j and forms
//! ln ℓ(g) = ln Σ_j w_j L_j(g), w_j the prior's weight of the node. The events soon confine θ
//! far more than its prior does (a disk's height to a tenth of a millimetre at N ≈ 1000): the
//! nodes then follow the posterior of θ, as the g grid follows that of g (see [`Marginal`]).
//!
//! Cost: one event costs K + 1 evaluations of the current (K² + 1 for two parameters; the one is
//! the θ-fixed model, kept for comparison), and each re-laying of the nodes builds K models and
//! analyses every event again (a few times per run). The estimate without nuisance parameters
//! does not change, bit for bit.
//!
//! The θ-fixed estimate (θ at the configured values, with the same normalisation) is kept beside
//! the marginal, so that the report can say how much wider the marginal interval is; and the
//! posterior of θ (its mean and spread, and the effective number of nodes it spreads over).

use rayon::prelude::*;
use serde::Serialize;

use crate::config::{Config, CurrentMode, NuisanceConfig};
use crate::estimate::{Estimate, Grid, estimate_from_log_likelihood};
use crate::event::Event;
use crate::likelihood::{CurrentModel, PreparedEvent, disk_count};
use crate::numerics::Chebyshev;
use crate::physics::geometry::Vec3;

/// ln P_c(g) is interpolated on segments of g at most this wide, m/s², each from its values at
/// [`CHAMBER_PROBABILITY_NODES`] Chebyshev points (as the mean efficiency,
/// [`crate::likelihood::efficiency`]): ln P_c varies on scales of m/s².
pub const CHAMBER_PROBABILITY_SEGMENT_M_S2: f64 = 8.0;
pub const CHAMBER_PROBABILITY_NODES: usize = 16;

/// One node θ_j of the nuisance parameters: its model, prior weight and the table of ln P_c.
#[derive(Debug, Clone)]
pub struct Node {
    /// θ_j, one value per nuisance parameter (in the keys' units).
    pub values: Vec<f64>,
    /// ln w_j, the prior's weight of the node in the trapezoidal rule (up to a constant).
    pub log_weight: f64,
    pub current: CurrentModel,
    /// ln P_c on equal segments of `table_range`, or `None` without disks (P_c = 1).
    ln_pc_table: Option<std::sync::Arc<Vec<Chebyshev>>>,
    table_range: (f64, f64),
    /// log L_j on the grid: Σ over the events of ln(J/P_c).
    log_l: Vec<f64>,
    /// ln P_c(g_k, θ_j) on the grid.
    ln_pc: Vec<f64>,
}

impl Node {
    /// The node θ = `values` of `config` (whose nuisance entries are `parameters`).
    fn build(
        config: &Config,
        mode: CurrentMode,
        range: (f64, f64),
        parameters: &[NuisanceConfig],
        values: Vec<f64>,
        log_weight: f64,
        pc: &ChamberProbability,
    ) -> Node {
        let node_config = config
            .variant(|raw| {
                raw.estimator.nuisance.clear();
                for (p, &x) in parameters.iter().zip(&values) {
                    p.parameter().set_value(raw, x);
                }
            })
            .expect("the configuration was validated at the ends of every parameter's prior range");
        let current = CurrentModel::from_config_with_mode(&node_config, mode);
        let ln_pc_table = match pc {
            ChamberProbability::Same(t) => t.clone(),
            _ => Self::chamber_probability_table(&current, range, pc),
        };
        Node {
            values,
            log_weight,
            current,
            ln_pc_table,
            table_range: range,
            log_l: Vec::new(),
            ln_pc: Vec::new(),
        }
    }

    /// ln P_c of `current` interpolated on `range`.
    fn chamber_probability_table(
        current: &CurrentModel,
        range: (f64, f64),
        pc: &ChamberProbability,
    ) -> Option<std::sync::Arc<Vec<Chebyshev>>> {
        current.model.geometry.has_disks().then(|| {
            let k = ((range.1 - range.0) / CHAMBER_PROBABILITY_SEGMENT_M_S2).ceil().max(1.0) as usize;
            let width = (range.1 - range.0) / k as f64;
            let bounds: Vec<(f64, f64)> = (0..k)
                .map(|i| (range.0 + i as f64 * width, range.0 + (i + 1) as f64 * width))
                .collect();
            let points: Vec<f64> = bounds
                .iter()
                .flat_map(|&(a, b)| Chebyshev::nodes(a, b, CHAMBER_PROBABILITY_NODES))
                .collect();
            // One pass over the sampled velocities for every point (they must increase).
            let mut order: Vec<usize> = (0..points.len()).collect();
            order.sort_by(|&i, &j| points[i].total_cmp(&points[j]));
            let sorted: Vec<f64> = order.iter().map(|&i| points[i]).collect();
            let ln_disk = match pc {
                ChamberProbability::Velocities(v) => disk_count::log_disk_probability_of(&current.model, v, &sorted),
                _ => disk_count::log_disk_probability(&current.model, &sorted),
            };
            let mut ln_pc = vec![0.0; points.len()];
            for (&i, l) in order.iter().zip(&ln_disk) {
                ln_pc[i] = (-l.exp()).ln_1p();
            }
            std::sync::Arc::new(
                bounds
                    .iter()
                    .zip(ln_pc.chunks(CHAMBER_PROBABILITY_NODES))
                    .map(|(&(a, b), v)| Chebyshev::from_values(a, b, v))
                    .collect(),
            )
        })
    }

    /// ln P_c(g), interpolated (held at the range's ends beyond it).
    pub fn ln_chamber_probability(&self, g: f64) -> f64 {
        let Some(t) = &self.ln_pc_table else { return 0.0 };
        let (a, b) = self.table_range;
        let g = g.clamp(a, b);
        let i = (((g - a) / (b - a) * t.len() as f64) as usize).min(t.len() - 1);
        t[i].eval(g)
    }

    /// Start again on `grid` with no event (ln P_c on it).
    fn reset(&mut self, grid: &Grid) {
        self.log_l = vec![0.0; grid.len()];
        self.ln_pc = grid.g_m_s2.iter().map(|&g| self.ln_chamber_probability(g)).collect();
    }

    /// ln(J/P_c) of a validated chamber event on `grid`, projected onto this node's surfaces.
    fn log_term(&self, e: &Event, grid: &Grid) -> Vec<f64> {
        let mut out = vec![0.0; grid.len()];
        let mut projected = *e;
        projected.position_m = self.current.model.geometry.project_onto(e.surface, &e.position_m);
        let prepared: PreparedEvent = self.current.prepare(&projected);
        self.current
            .log_current_on_grid(&prepared, &grid.g_m_s2, &mut out, &mut Vec::new());
        for (o, p) in out.iter_mut().zip(&self.ln_pc) {
            *o -= p;
        }
        out
    }

    fn add(&mut self, term: &[f64]) {
        for (a, b) in self.log_l.iter_mut().zip(term) {
            *a += b;
        }
    }

    /// ln (w_j ∫ L_j dg) up to the grid step (−∞ where L_j = 0 on the whole grid).
    fn log_mass(&self) -> f64 {
        let max = self.log_l.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        if max == f64::NEG_INFINITY {
            return f64::NEG_INFINITY;
        }
        self.log_weight + max + self.log_l.iter().map(|x| (x - max).exp()).sum::<f64>().ln()
    }
}

/// The parameters and their priors as a reader is told of them: `disks.height_m ± 0.001 m, …`.
pub fn describe(parameters: &[NuisanceConfig]) -> String {
    let each: Vec<String> = parameters
        .iter()
        .map(|n| format!("{} ± {} {}", n.parameter().key, n.sigma(), n.parameter().unit))
        .collect();
    each.join(", ")
}

/// Below this effective number of nodes the posterior of θ is too coarsely sampled (the nodes
/// keep about 2 to 3 within the posterior's ±2 σ once they have narrowed onto it).
pub const COARSE_NODES: f64 = 1.5;

/// How the nodes get P_c: it depends on θ only through the disks and the source.
#[derive(Debug, Clone)]
enum ChamberProbability {
    /// The parameters move neither: every node has the fixed model's table.
    Same(Option<std::sync::Arc<Vec<Chebyshev>>>),
    /// Only the disks move: the same sampled velocities for every node (common random numbers,
    /// sampled once).
    Velocities(std::sync::Arc<Vec<Vec3>>),
    /// The source moves: each node samples its own velocities (the same random numbers).
    Sampled,
}

/// Log-mass drop below the most probable node beyond which the nodes of a parameter need not
/// extend: e^−8 = 3e-4 (± 4 standard deviations of a Gaussian posterior). Unlike the g grid's
/// [`crate::estimate::ADAPTIVE_LOG_DROP`] (601 points over ± 9 σ), a parameter has few nodes:
/// they must lie where the posterior of θ has its mass.
pub const NODE_LOG_DROP: f64 = 8.0;
/// Refinements of the nodes tried for an event that no node can explain together with the
/// events before it, before it is refused as impossible (each divides the spacing by about
/// (points − 1) / 2).
pub const MAX_REFINEMENTS: usize = 6;

/// What folding an event did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Folded {
    Added,
    /// J = 0 for every node and every g of the grid (a wider grid may help).
    NoneOnGrid,
    /// Possible alone, but no node explains it together with the events before it, even on the
    /// finest nodes tried.
    Inconsistent,
}

/// The nodes of a configuration's nuisance parameters and the running log-likelihood of each on
/// the accumulator's grid. The nodes follow the posterior of θ as the g grid follows that of g:
/// where the events confine θ to a few nodes, the nodes are re-laid, as many, over that region
/// (within [`NODE_LOG_DROP`]) and one former spacing beyond, and every event is analysed again;
/// where they reach the end of the nodes inside the prior's ±3 σ, the nodes widen. An event that
/// no node explains together with the events before it (θ confined between two nodes by the
/// sharp shadow edges) makes the nodes finer around the region the events allowed.
#[derive(Debug, Clone)]
pub struct Marginal {
    pub parameters: Vec<NuisanceConfig>,
    config: Config,
    mode: CurrentMode,
    range: (f64, f64),
    /// The node values of each parameter (uniform, `points` of them).
    axes: Vec<Vec<f64>>,
    /// Their product, the first parameter slowest.
    nodes: Vec<Node>,
    /// θ at the configured values (θ fixed), not part of the marginal.
    fixed: Node,
    /// Every event folded in (validated, as received).
    kept: Vec<Event>,
    pc: ChamberProbability,
}

impl Marginal {
    /// The nuisance parameters of `config` analysed in `mode`, for a grid that stays within
    /// `range` (m/s²); `None` when the configuration has none. Builds one model per node (in
    /// parallel): each computes what the fixed model does (the mean efficiency, seconds with
    /// efficiencies below 1) and the table of P_c (2 million sampled velocities).
    pub fn from_config(config: &Config, mode: CurrentMode, range: (f64, f64)) -> Option<Marginal> {
        let parameters = config.estimator().nuisance();
        if parameters.is_empty() {
            return None;
        }
        let axes: Vec<Vec<f64>> = parameters
            .iter()
            .map(|p| p.nodes().iter().map(|n| n.0).collect())
            .collect();
        let means: Vec<f64> = parameters.iter().map(|p| p.mean()).collect();
        let moves = |prefix: &str| parameters.iter().any(|p| p.parameter().key.starts_with(prefix));
        // The source's velocities, sampled once (they are the ones the fixed model samples), for
        // every node unless the source moves.
        let model = crate::simulate::Model::from_config(config);
        let sampled = if moves("source.") || !model.geometry.has_disks() {
            ChamberProbability::Sampled
        } else {
            ChamberProbability::Velocities(std::sync::Arc::new(disk_count::sampled_velocities(&model)))
        };
        let fixed = Node::build(config, mode, range, &parameters, means, 0.0, &sampled);
        let pc = if moves("source.") || moves("disks.") {
            sampled
        } else {
            ChamberProbability::Same(fixed.ln_pc_table.clone())
        };
        let mut m = Marginal {
            parameters,
            config: config.clone(),
            mode,
            range,
            axes,
            nodes: Vec::new(),
            fixed,
            kept: Vec::new(),
            pc,
        };
        m.build_nodes();
        Some(m)
    }

    /// The nodes of the current axes, with the prior's trapezoidal weights.
    fn build_nodes(&mut self) {
        let mut combos: Vec<(Vec<f64>, f64)> = vec![(Vec::new(), 0.0)];
        for (p, axis) in self.parameters.iter().zip(&self.axes) {
            let n = axis.len();
            let h = (axis[n - 1] - axis[0]) / (n - 1) as f64;
            combos = combos
                .into_iter()
                .flat_map(|(v, w)| {
                    axis.iter().enumerate().map(move |(i, &x)| {
                        let z = (x - p.mean()) / p.sigma();
                        let end = if i == 0 || i == n - 1 { 0.5 } else { 1.0 };
                        let mut v = v.clone();
                        v.push(x);
                        (v, w + (end * h).ln() - 0.5 * z * z)
                    })
                })
                .collect();
        }
        let (config, mode, range, parameters, pc) = (&self.config, self.mode, self.range, &self.parameters, &self.pc);
        self.nodes = combos
            .into_par_iter()
            .map(|(values, w)| Node::build(config, mode, range, parameters, values, w, pc))
            .collect();
    }

    /// The same nodes (their models shared, not built again) for a grid that stays within another
    /// range of g: only the tables of P_c are computed again. The sign's posterior
    /// ([`crate::shift`]) takes the estimate's nodes so.
    pub(crate) fn for_range(&self, range: (f64, f64)) -> Marginal {
        let mut m = self.clone();
        m.range = range;
        let table = |node: &mut Node, pc: &ChamberProbability| {
            node.ln_pc_table = Node::chamber_probability_table(&node.current, range, pc);
            node.table_range = range;
        };
        if let ChamberProbability::Same(_) = m.pc {
            table(&mut m.fixed, &ChamberProbability::Sampled);
            m.pc = ChamberProbability::Same(m.fixed.ln_pc_table.clone());
            for n in &mut m.nodes {
                n.ln_pc_table = m.fixed.ln_pc_table.clone();
                n.table_range = range;
            }
        } else {
            let pc = m.pc.clone();
            table(&mut m.fixed, &pc);
            m.nodes.par_iter_mut().for_each(|n| table(n, &pc));
        }
        m
    }

    /// Analyse every kept event again on `grid` (after a new grid or new nodes).
    pub(crate) fn recompute(&mut self, grid: &Grid) {
        let kept = &self.kept;
        self.nodes
            .par_iter_mut()
            .chain(rayon::iter::once(&mut self.fixed))
            .for_each(|node| {
                node.reset(grid);
                for e in kept {
                    let t = node.log_term(e, grid);
                    node.add(&t);
                }
            });
    }

    /// Fold in a validated chamber event.
    pub(crate) fn fold(&mut self, e: &Event, grid: &Grid) -> Folded {
        for attempt in 0..=MAX_REFINEMENTS {
            let terms: Vec<Vec<f64>> = self.nodes.par_iter().map(|n| n.log_term(e, grid)).collect();
            let possible: Vec<bool> = terms.iter().map(|t| t.iter().any(|&x| x > f64::NEG_INFINITY)).collect();
            if !possible.contains(&true) {
                return if attempt == 0 {
                    Folded::NoneOnGrid
                } else {
                    Folded::Inconsistent
                };
            }
            let alive = self
                .nodes
                .iter()
                .zip(&terms)
                .any(|(n, t)| n.log_l.iter().zip(t).any(|(a, b)| a + b > f64::NEG_INFINITY));
            if alive {
                for (n, t) in self.nodes.iter_mut().zip(&terms) {
                    n.add(t);
                }
                let t = self.fixed.log_term(e, grid);
                self.fixed.add(&t);
                self.kept.push(*e);
                self.adapt(grid);
                return Folded::Added;
            }
            // The event and the events before it allow θ only between two nodes (a shadow's
            // edge moves with θ): finer nodes where the two sets of allowed nodes meet.
            let before: Vec<bool> = self.nodes.iter().map(|n| n.log_mass() > f64::NEG_INFINITY).collect();
            let (a, b) = (self.axis_regions(|j| before[j]), self.axis_regions(|j| possible[j]));
            if a.iter().any(|r| r.0 == usize::MAX) {
                break;
            }
            let bounds = (0..self.axes.len())
                .map(|i| {
                    let axis = &self.axes[i];
                    let h = axis[1] - axis[0];
                    let (lo, hi) = (a[i].0.max(b[i].0), a[i].1.min(b[i].1));
                    let (lo, hi) = (lo.min(hi), lo.max(hi));
                    let (plo, phi) = self.prior_range(i);
                    ((axis[lo] - h).max(plo), (axis[hi] + h).min(phi))
                })
                .collect();
            self.relay(bounds, grid);
        }
        Folded::Inconsistent
    }

    /// Per parameter, the first and last node index whose marginal mass is within
    /// [`NODE_LOG_DROP`] of the largest (`None` when every node is dead).
    fn regions(&self) -> Option<Vec<(usize, usize)>> {
        let mass: Vec<f64> = self.nodes.iter().map(Node::log_mass).collect();
        let max = mass.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        if max == f64::NEG_INFINITY {
            return None;
        }
        Some(self.axis_regions(|j| mass[j] > max - NODE_LOG_DROP))
    }

    /// Per parameter, the range of node indices of the nodes `keep` holds.
    fn axis_regions(&self, keep: impl Fn(usize) -> bool) -> Vec<(usize, usize)> {
        let sizes: Vec<usize> = self.axes.iter().map(Vec::len).collect();
        let mut out = vec![(usize::MAX, 0); sizes.len()];
        for j in (0..self.nodes.len()).filter(|&j| keep(j)) {
            let mut rest = j;
            for a in (0..sizes.len()).rev() {
                let i = rest % sizes[a];
                rest /= sizes[a];
                out[a] = (out[a].0.min(i), out[a].1.max(i));
            }
        }
        out
    }

    /// The prior's range of parameter `a` (the nodes never leave it).
    fn prior_range(&self, a: usize) -> (f64, f64) {
        let p = &self.parameters[a];
        let w = crate::config::NUISANCE_SPAN_SIGMAS * p.sigma();
        (p.mean() - w, p.mean() + w)
    }

    /// New nodes over [lo, hi] for each parameter (as many as before), every event again.
    fn relay(&mut self, bounds: Vec<(f64, f64)>, grid: &Grid) {
        for (axis, (lo, hi)) in self.axes.iter_mut().zip(bounds) {
            let n = axis.len();
            *axis = (0..n).map(|i| lo + (hi - lo) * i as f64 / (n - 1) as f64).collect();
        }
        self.build_nodes();
        self.recompute(grid);
    }

    /// Narrow each parameter's nodes to where the posterior of θ is, or widen them where it
    /// reaches their end inside the prior's range.
    fn adapt(&mut self, grid: &Grid) {
        let Some(regions) = self.regions() else { return };
        let mut bounds = Vec::with_capacity(self.axes.len());
        let mut change = false;
        for (a, &(first, last)) in regions.iter().enumerate() {
            let axis = &self.axes[a];
            let n = axis.len();
            let h = axis[1] - axis[0];
            let (plo, phi) = self.prior_range(a);
            let near = |x: f64, y: f64| (x - y).abs() <= 1e-9 * h;
            let low_open = first == 0 && !near(axis[0], plo) && axis[0] > plo;
            let high_open = last == n - 1 && !near(axis[n - 1], phi) && axis[n - 1] < phi;
            let width = axis[n - 1] - axis[0];
            if low_open || high_open {
                let lo = if low_open { (axis[0] - width).max(plo) } else { axis[0] };
                let hi = if high_open {
                    (axis[n - 1] + width).min(phi)
                } else {
                    axis[n - 1]
                };
                bounds.push((lo, hi));
                change = true;
            } else if (last - first + 1) * 4 < n {
                // A quarter of the region's width and a spacing beyond it on each side, so
                // that the next events do not reach an end at once (as the g grid).
                let margin = 0.25 * (axis[last] - axis[first]) + h;
                bounds.push(((axis[first] - margin).max(plo), (axis[last] + margin).min(phi)));
                change = true;
            } else {
                bounds.push((axis[0], axis[n - 1]));
            }
        }
        if change {
            self.relay(bounds, grid);
        }
    }

    /// ln Σ_j w_j L_j(g_k) into `out`.
    pub(crate) fn marginal_log_likelihood(&self, out: &mut [f64]) {
        for (k, o) in out.iter_mut().enumerate() {
            let terms = self.nodes.iter().map(|n| n.log_weight + n.log_l[k]);
            let max = terms.clone().fold(f64::NEG_INFINITY, f64::max);
            *o = if max == f64::NEG_INFINITY {
                f64::NEG_INFINITY
            } else {
                max + terms.map(|t| (t - max).exp()).sum::<f64>().ln()
            };
        }
    }

    /// Whether `p` lies on `surface` (within `tolerance_m`) for the fixed model or a node: a disk
    /// or wall event of a true geometry the prior allows is on its surface.
    pub(crate) fn on_some_surface(&self, surface: crate::event::Surface, p: &Vec3, tolerance_m: f64) -> bool {
        std::iter::once(&self.fixed)
            .chain(&self.nodes)
            .any(|n| n.current.model.geometry.on_surface(surface, p, tolerance_m))
    }

    /// Whether `other` marginalises the same parameters.
    pub(crate) fn same_parameters(&self, other: &Marginal) -> bool {
        self.parameters == other.parameters
    }

    /// Add another marginal's events (a merge of sharded streams): its events are analysed on
    /// these nodes.
    pub(crate) fn merge(&mut self, other: &Marginal, grid: &Grid) {
        self.kept.extend_from_slice(&other.kept);
        self.recompute(grid);
        self.adapt(grid);
    }

    /// What the data say of θ, and the estimate with θ fixed at the configured values, on `grid`.
    pub fn summary(&self, grid: &Grid) -> NuisanceSummary {
        let log_mass: Vec<f64> = self.nodes.iter().map(Node::log_mass).collect();
        let max = log_mass.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let p: Vec<f64> = log_mass.iter().map(|m| (m - max).exp()).collect();
        let total: f64 = p.iter().sum();
        let p: Vec<f64> = p.iter().map(|x| x / total).collect();
        // The most probable node's index along each parameter.
        let best = p
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map_or(0, |(j, _)| j);
        let best_at = self.axis_regions(|j| j == best);
        let parameters = self
            .parameters
            .iter()
            .enumerate()
            .map(|(i, c)| {
                let mean: f64 = self.nodes.iter().zip(&p).map(|(n, w)| w * n.values[i]).sum();
                let var: f64 = self
                    .nodes
                    .iter()
                    .zip(&p)
                    .map(|(n, w)| w * (n.values[i] - mean).powi(2))
                    .sum();
                let axis = &self.axes[i];
                let (plo, phi) = self.prior_range(i);
                let h = axis[1] - axis[0];
                let at = best_at[i].0;
                let at_prior_limit = (at == 0 && (axis[0] - plo).abs() <= 1e-9 * h)
                    || (at == axis.len() - 1 && (axis[axis.len() - 1] - phi).abs() <= 1e-9 * h);
                NuisanceParameterSummary {
                    key: c.parameter().key,
                    unit: c.parameter().unit,
                    prior_mean: c.mean(),
                    prior_sigma: c.sigma(),
                    points: c.points(),
                    node_range: (axis[0], axis[axis.len() - 1]),
                    posterior_mean: mean,
                    posterior_sigma: var.sqrt(),
                    at_prior_limit,
                }
            })
            .collect();
        NuisanceSummary {
            parameters,
            nodes: self.nodes.len(),
            effective_nodes: 1.0 / p.iter().map(|x| x * x).sum::<f64>(),
            fixed: estimate_from_log_likelihood(grid, &self.fixed.log_l),
        }
    }
}

/// A nuisance parameter's prior and what the events say of it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NuisanceParameterSummary {
    pub key: &'static str,
    pub unit: &'static str,
    pub prior_mean: f64,
    pub prior_sigma: f64,
    pub points: u32,
    /// The range the nodes cover now (they follow the posterior of θ), in the key's unit.
    pub node_range: (f64, f64),
    /// The mean and standard deviation of θ's posterior (on the nodes).
    pub posterior_mean: f64,
    pub posterior_sigma: f64,
    /// The posterior's most probable node is at the end of the prior's ±3 σ: the events want θ
    /// beyond what the prior allows (a wrong configured value or σ), the posterior of θ is cut
    /// there and the interval of g is then too narrow and shifted. Do not trust the estimate.
    pub at_prior_limit: bool,
}

/// The marginalisation's side results.
#[derive(Debug, Clone, PartialEq)]
pub struct NuisanceSummary {
    pub parameters: Vec<NuisanceParameterSummary>,
    /// Nodes of the product.
    pub nodes: usize,
    /// 1 / Σ p_j² of the nodes' posterior masses p_j: how many nodes the posterior of θ spreads
    /// over. Below about 2, the nodes are too coarse for what the data say of θ.
    pub effective_nodes: f64,
    /// The estimate with θ fixed at the configured values (the central node, with the same
    /// normalisation): the marginal interval's width against it is the cost of not knowing θ.
    pub fixed: Option<Estimate>,
}

impl NuisanceSummary {
    /// Some parameter's posterior is cut at its prior's limit
    /// ([`NuisanceParameterSummary::at_prior_limit`]): the estimate is not to be trusted.
    pub fn at_prior_limit(&self) -> bool {
        self.parameters.iter().any(|p| p.at_prior_limit)
    }

    /// The posterior of θ lies on fewer than [`COARSE_NODES`] nodes: too coarse for what the
    /// events say of θ (more points needed).
    pub fn is_coarse(&self) -> bool {
        self.effective_nodes < COARSE_NODES
    }

    /// The width of the marginal estimate `e`'s 68 % interval over that of the estimate with θ
    /// fixed at the configured values: the cost of not knowing θ. `None` when the events
    /// exclude the configured values (no θ-fixed estimate).
    pub fn ci68_width_ratio(&self, e: &Estimate) -> Option<f64> {
        self.fixed
            .map(|f| (e.ci68_m_s2.1 - e.ci68_m_s2.0) / (f.ci68_m_s2.1 - f.ci68_m_s2.0))
    }
}
