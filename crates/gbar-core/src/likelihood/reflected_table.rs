//! The reflected current of one event over a range of g, tabulated once per event.
//!
//! Which reflected paths reach a chamber point R at (t, g) depends on t and g only through the
//! scaled time s = t √|g| (see `CurrentModel::reflected_pieces`), and each path at (t, g) is the
//! path found at (s, ±1 m/s²) run λ = √|g| times faster: launch velocity λ v0', Jacobian
//! λ⁻³ |∂r/∂v0'|, normal speeds λ v⊥' ([`ReflectedPath::current`]). So
//!
//!   j_QR(s/λ, ±λ²) = Σ_paths p(λ v0') λ³ |∂v0'/∂r| (λ v'·n) Π|r|²(λ v⊥') (1 − |r|²(λ v'·n)),
//!
//! the paths' geometry (cubic roots, first-hit checks: the costly part) a function of s alone,
//! and λ entering in closed form. On a piece [s_a, s_b] of constant path set each path's
//! current is smooth, except at an end where it goes as a power of √(s − s_a): at a fold (two
//! paths merging) |∂r/∂v0| vanishes as √(s − s_a) and the current diverges as its inverse; a
//! path arriving grazing has a current vanishing with its flux. In θ ∈ [0, 1] with
//!
//!   s = s_a + (s_b − s_a) sin²(πθ/2),
//!
//! √(s − s_a) and √(s_b − s) are analytic (∝ θ and 1 − θ near the ends), so a path's current is
//! θ^p0 (1 − θ)^p1 times an analytic positive function, the integers p0, p1 read from its ratio
//! at θ = 10⁻³ and 2·10⁻³ (0 where paths appear or vanish, −1 at a fold, 1 or 2 grazing). Each
//! path's H(θ, λ) = ln(θ^(−p0) (1 − θ)^(−p1) j(s(θ)/λ, ±λ²)) is interpolated by a tensor
//! Chebyshev series in θ and λ over the λ range of the grid, to [`TABLE_LOG_TOLERANCE`] (its
//! last coefficients in each direction; else more nodes, else the piece is halved, else it is
//! evaluated path by path as before). Summing the paths' currents, not fitting ln of their sum,
//! keeps each interpolant smooth where paths of different weights cross.
//!
//! A grid then needs the paths' geometry at a few dozen scaled times per piece, instead of at
//! every node of every convolution of every g. The table's paths are those of the pieces, pruned
//! at the grid's smallest |g| (see [`for_each_path`]).

use crate::event::Surface;
use crate::likelihood::reflected::{ReflectedPath, Signature, for_each_path, scaled_j_reflected};
use crate::numerics::chebyshev_coefficients;
use crate::physics::geometry::Vec3;
use crate::simulate::Model;
use std::f64::consts::PI;

/// Largest error of each path's H (its current's relative error), as estimated from the
/// series' last coefficients.
pub const TABLE_LOG_TOLERANCE: f64 = 1e-11;

/// Chebyshev nodes tried in θ, then in λ.
const THETA_NODES: [usize; 3] = [16, 32, 64];
const LAMBDA_NODES: [usize; 3] = [6, 12, 24];

/// A piece that no size fits is halved (in s) at most this many times before it is evaluated
/// path by path.
const MAX_SPLITS: u32 = 3;

/// One piece of constant path set, [s_a, s_b] in scaled time, and its interpolants (one part,
/// or several when it had to be split).
#[derive(Debug, Clone)]
pub struct TablePiece {
    pub s_a: f64,
    pub s_b: f64,
    parts: Vec<Part>,
}

/// A part of a piece and the interpolants of its paths (`None`: evaluated path by path).
#[derive(Debug, Clone)]
struct Part {
    s_a: f64,
    s_b: f64,
    fit: Option<Vec<TensorChebyshev>>,
}

/// One path's H(θ, λ) = ln(θ^(−p0) (1 − θ)^(−p1) j(s(θ)/λ, ±λ²)) as Σ c_ij T_i(x) T_j(u),
/// x = 2θ − 1, u the position of λ in [λ_a, λ_b].
#[derive(Debug, Clone)]
struct TensorChebyshev {
    /// The path's current goes as θ^p0 at θ → 0 and (1 − θ)^p1 at θ → 1.
    p0: i32,
    p1: i32,
    n_theta: usize,
    n_lambda: usize,
    /// Row-major, c[i * n_lambda + j].
    coeffs: Vec<f64>,
}

/// The reflected current of one event: its pieces in scaled time, each tabulated.
#[derive(Debug, Clone)]
pub struct ReflectedTable {
    pub pieces: Vec<TablePiece>,
    lambda_a: f64,
    lambda_b: f64,
    /// The frame and pruning of its paths (see [`TableContext`]).
    pub g_ref: f64,
    pub prune_g: f64,
}

/// A piece's interpolants at one λ: each path's coefficients in θ (scratch space, reused).
#[derive(Debug, Clone, Default)]
pub struct AtLambda {
    /// (s_a, width, paths' range in `paths`; empty: evaluated path by path).
    parts: Vec<(f64, f64, std::ops::Range<usize>)>,
    /// (p0, p1, coefficients' range in `coeffs`).
    paths: Vec<(i32, i32, std::ops::Range<usize>)>,
    coeffs: Vec<f64>,
}

/// What a table is built for: the event's point and the frame of its scaled paths.
pub struct TableContext<'a> {
    pub model: &'a Model,
    pub surface: Surface,
    pub r: &'a Vec3,
    pub normal: &'a Vec3,
    /// ±1 m/s², the sign of the grid's g.
    pub g_ref: f64,
    /// The g at which paths are pruned (see [`for_each_path`]).
    pub prune_g: f64,
}

/// s(θ) on [s_a, s_a + width].
#[inline]
fn s_of_theta(s_a: f64, width: f64, theta: f64) -> f64 {
    s_a + width * (0.5 * PI * theta).sin().powi(2)
}

/// θ^(−p0) (1 − θ)^(−p1).
#[inline]
fn end_weight(theta: f64, p0: i32, p1: i32) -> f64 {
    theta.powi(-p0) * (1.0 - theta).powi(-p1)
}

/// The Chebyshev points of the first kind on [−1, 1].
fn nodes(n: usize) -> Vec<f64> {
    (0..n).map(|k| (PI * (k as f64 + 0.5) / n as f64).cos()).collect()
}

/// Σ_k c_k T_k(x) (Clenshaw).
#[inline]
fn clenshaw(c: &[f64], x: f64) -> f64 {
    let (mut b1, mut b2) = (0.0, 0.0);
    for &ck in c[1..].iter().rev() {
        let b0 = 2.0 * x * b1 - b2 + ck;
        b2 = b1;
        b1 = b0;
    }
    x * b1 - b2 + c[0]
}

impl TensorChebyshev {
    /// From values v[i][j] at (θ node i, λ node j).
    fn from_values(values: &[Vec<f64>], n_lambda: usize, (p0, p1): (i32, i32)) -> TensorChebyshev {
        let n_theta = values.len();
        // Along λ for each θ node, then along θ for each λ coefficient.
        let rows: Vec<Vec<f64>> = values.iter().map(|row| chebyshev_coefficients(row)).collect();
        let mut coeffs = vec![0.0; n_theta * n_lambda];
        for j in 0..n_lambda {
            let column: Vec<f64> = rows.iter().map(|r| r[j]).collect();
            for (i, c) in chebyshev_coefficients(&column).into_iter().enumerate() {
                coeffs[i * n_lambda + j] = c;
            }
        }
        TensorChebyshev {
            p0,
            p1,
            n_theta,
            n_lambda,
            coeffs,
        }
    }

    /// Whether the series has converged in θ and in λ: its last two coefficients in that
    /// direction are below a tenth of [`TABLE_LOG_TOLERANCE`] (the coefficients of an analytic
    /// function fall geometrically, so the omitted ones sum to less than the tolerance).
    fn converged(&self) -> (bool, bool) {
        let (nt, nl) = (self.n_theta, self.n_lambda);
        let small = |c: f64| c.abs() <= 0.1 * TABLE_LOG_TOLERANCE;
        let theta = (nt - 2..nt).all(|i| (0..nl).all(|j| small(self.coeffs[i * nl + j])));
        let lambda = (0..nt).all(|i| (nl - 2..nl).all(|j| small(self.coeffs[i * nl + j])));
        (theta, lambda)
    }

    /// The coefficients in θ at the λ position u, appended to `out`.
    fn append_at(&self, u: f64, out: &mut Vec<f64>) {
        out.extend((0..self.n_theta).map(|i| clenshaw(&self.coeffs[i * self.n_lambda..(i + 1) * self.n_lambda], u)));
    }
}

impl TableContext<'_> {
    /// The paths at scaled time s and their signature.
    fn paths(&self, s: f64, out: &mut Vec<ReflectedPath>) -> u64 {
        out.clear();
        let mut sig = Signature::default();
        for_each_path(self.model, self.surface, self.r, s, self.g_ref, self.prune_g, |p| {
            sig.add(p, self.r);
            out.push(*p);
        });
        sig.finish()
    }

    /// Tabulate the pieces (in scaled time; infinite ends clipped to `clip`) for λ in
    /// [λ_a, λ_b].
    pub fn build(&self, pieces: &[(f64, f64)], clip: (f64, f64), lambda: (f64, f64)) -> ReflectedTable {
        let mut out = Vec::with_capacity(pieces.len());
        for &(a, b) in pieces {
            let (a, b) = (a.max(clip.0), b.min(clip.1));
            if b > a {
                let mut parts = Vec::new();
                self.fit_piece(a, b, lambda, 0, &mut parts);
                out.push(TablePiece { s_a: a, s_b: b, parts });
            }
        }
        ReflectedTable {
            pieces: out,
            lambda_a: lambda.0,
            lambda_b: lambda.1,
            g_ref: self.g_ref,
            prune_g: self.prune_g,
        }
    }

    fn fit_piece(&self, s_a: f64, s_b: f64, lambda: (f64, f64), splits: u32, out: &mut Vec<Part>) {
        let width = s_b - s_a;
        // A piece this narrow (or a degenerate λ range) is left to the path-by-path evaluation.
        let fit = if width > 1e-9 * s_b.abs() && lambda.1 > lambda.0 {
            self.try_fit(s_a, width, lambda)
        } else {
            Err(false)
        };
        match fit {
            Ok(f) => out.push(Part { s_a, s_b, fit: Some(f) }),
            Err(true) if splits < MAX_SPLITS => {
                let mid = s_a + 0.5 * width;
                self.fit_piece(s_a, mid, lambda, splits + 1, out);
                self.fit_piece(mid, s_b, lambda, splits + 1, out);
            }
            Err(_) => out.push(Part { s_a, s_b, fit: None }),
        }
    }

    /// The interpolants of a piece's paths, or Err(worth splitting): Err(false) when the path
    /// set is not the same throughout (a narrower piece than the lattice found), or a path's
    /// current vanishes or does not go as a power θ^p, p ∈ {−1, 0, 1, 2}, at an end.
    fn try_fit(&self, s_a: f64, width: f64, lambda: (f64, f64)) -> Result<Vec<TensorChebyshev>, bool> {
        let (la, lb) = lambda;
        let lam = |u: f64| 0.5 * (la + lb) + 0.5 * (lb - la) * u;
        let mut reference = None;
        let mut scratch = Vec::new();
        // The paths at θ, in the order of the signature: the k-th is the same path throughout.
        let mut sample = |theta: f64| -> Result<Vec<ReflectedPath>, bool> {
            let sig = self.paths(s_of_theta(s_a, width, theta), &mut scratch);
            if sig == 0 || *reference.get_or_insert(sig) != sig {
                return Err(false);
            }
            Ok(scratch.clone())
        };
        let j = |p: &ReflectedPath, u: f64| p.current(self.model, self.normal, lam(u));
        // The power of each path's ends: j(θ) / j(2θ) → 2^p at a small θ, p an integer (0
        // where the set of paths changes, −1 at a fold, 1 or 2 where a path arrives grazing).
        const EPS: f64 = 1e-3;
        let ends = [EPS, 2.0 * EPS, 1.0 - EPS, 1.0 - 2.0 * EPS].map(&mut sample);
        let [a0, b0, a1, b1] = ends;
        let (a0, b0, a1, b1) = (a0?, b0?, a1?, b1?);
        let power = |a: &ReflectedPath, b: &ReflectedPath| {
            let p = (j(a, 0.0) / j(b, 0.0)).ln() / 0.5f64.ln();
            let rounded = p.round();
            if p.is_finite() && (p - rounded).abs() < 0.2 && (-1.0..=2.0).contains(&rounded) {
                Ok(rounded as i32)
            } else {
                Err(false)
            }
        };
        let powers: Vec<(i32, i32)> = (0..a0.len())
            .map(|k| Ok((power(&a0[k], &b0[k])?, power(&a1[k], &b1[k])?)))
            .collect::<Result<_, bool>>()?;
        let theta = |x: f64| 0.5 * (1.0 + x);
        let h = |p: &ReflectedPath, (p0, p1): (i32, i32), t: f64, u: f64| (end_weight(t, p0, p1) * j(p, u)).ln();
        let mut fits: Vec<Option<TensorChebyshev>> = vec![None; powers.len()];
        // Each path's λ size, kept from one θ size to the next.
        let mut lambda_size = vec![0usize; powers.len()];
        for &nt in &THETA_NODES {
            let xn = nodes(nt);
            let at_nodes: Vec<_> = xn.iter().map(|&x| sample(theta(x))).collect::<Result<_, _>>()?;
            for (k, fit) in fits.iter_mut().enumerate().filter(|(_, f)| f.is_none()) {
                while lambda_size[k] < LAMBDA_NODES.len() {
                    let nl = LAMBDA_NODES[lambda_size[k]];
                    let un = nodes(nl);
                    let values: Vec<Vec<f64>> = at_nodes
                        .iter()
                        .zip(&xn)
                        .map(|(p, &x)| un.iter().map(|&u| h(&p[k], powers[k], theta(x), u)).collect())
                        .collect();
                    if values.iter().flatten().any(|v| !v.is_finite()) {
                        return Err(false);
                    }
                    let f = TensorChebyshev::from_values(&values, nl, powers[k]);
                    match f.converged() {
                        (_, false) => lambda_size[k] += 1, // more λ nodes
                        (true, true) => {
                            *fit = Some(f);
                            break;
                        }
                        (false, true) => break, // more θ nodes
                    }
                }
                if lambda_size[k] == LAMBDA_NODES.len() {
                    return Err(true);
                }
            }
            if fits.iter().all(Option::is_some) {
                return Ok(fits.into_iter().flatten().collect());
            }
        }
        Err(true)
    }
}

impl ReflectedTable {
    /// Piece `k`'s interpolants at gravity λ² g_ref, part by part, into `out` (all parts are
    /// evaluated path by path outside the table's λ range).
    pub fn at_lambda(&self, k: usize, lambda: f64, out: &mut AtLambda) {
        out.parts.clear();
        out.paths.clear();
        out.coeffs.clear();
        let inside = lambda >= self.lambda_a && lambda <= self.lambda_b;
        let u = (2.0 * lambda - self.lambda_a - self.lambda_b) / (self.lambda_b - self.lambda_a);
        for p in &self.pieces[k].parts {
            let first = out.paths.len();
            if let Some(fits) = p.fit.as_ref().filter(|_| inside) {
                for f in fits {
                    let c0 = out.coeffs.len();
                    f.append_at(u, &mut out.coeffs);
                    out.paths.push((f.p0, f.p1, c0..out.coeffs.len()));
                }
            }
            out.parts.push((p.s_a, p.s_b - p.s_a, first..out.paths.len()));
        }
    }

    /// The same pieces with every part evaluated path by path (the reference of the tests).
    pub fn without_fits(&self) -> ReflectedTable {
        let mut t = self.clone();
        for part in t.pieces.iter_mut().flat_map(|p| p.parts.iter_mut()) {
            part.fit = None;
        }
        t
    }

    /// j_QR at (s/λ, λ² g_ref) path by path, with the table's paths (pruned at its `prune_g`).
    pub fn path_by_path(&self, model: &Model, surface: Surface, r: &Vec3, normal: &Vec3, s: f64, lambda: f64) -> f64 {
        scaled_j_reflected(model, surface, r, normal, s, self.g_ref, self.prune_g, lambda)
    }

    /// How many pieces' parts are evaluated path by path, of all parts (for tests and notes).
    pub fn untabulated(&self) -> (usize, usize) {
        let parts = self.pieces.iter().flat_map(|p| &p.parts);
        (parts.clone().filter(|p| p.fit.is_none()).count(), parts.count())
    }
}

impl AtLambda {
    /// j_QR at the scaled time s (`None` where its part is evaluated path by path, or s is at no
    /// part's interior).
    #[inline]
    pub fn current(&self, s: f64) -> Option<f64> {
        let (s_a, width, paths) = self.parts.iter().find(|p| s > p.0 && s < p.0 + p.1)?;
        if paths.is_empty() {
            return None;
        }
        let q = (s - s_a) / width;
        if !(q > 0.0 && q < 1.0) {
            return None;
        }
        let theta = q.sqrt().asin() * (2.0 / PI);
        let x = 2.0 * theta - 1.0;
        Some(
            self.paths[paths.clone()]
                .iter()
                .map(|(p0, p1, c)| clenshaw(&self.coeffs[c.clone()], x).exp() / end_weight(theta, *p0, *p1))
                .sum(),
        )
    }
}
