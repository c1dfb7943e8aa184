//! Paths with quantum reflections from the source to a chamber point, and their current.
//!
//! Seed paper, Section V: J = J_dir + Σ_s J_QR^(s), one term for a single specular reflection
//! on each surface s. For a chamber point R and a time of flight t the reflected paths are found in
//! closed form (physics.md, "Detection current"):
//!
//! - on a horizontal plane z = h (floor, ceiling, either face of either disk) the horizontal
//!   motion is unchanged, v_h = R_h / t, and the bounce time τ_b ∈ (0, t) solves the cubic
//!   g τ_b³ − (3/2) g t τ_b² − (2h − Z − ½ g t²) τ_b + h t = 0
//!   (from z(τ_b) = h, then z(t) = Z after reversing the vertical velocity w at the bounce);
//! - on the wall a path from the axis returns radially through the axis, so a wall point is
//!   reached from the opposite side with |v_h| = 3 R_c / t, and a floor or ceiling point at radius
//!   ρ by two paths, |v_h| = (2 R_c ∓ ρ) / t (before or after re-crossing the axis).
//!
//! Beyond the seed, in the open cylinder (no floor, see [`models_multiple_wall_bounces`]), paths
//! with any number n of wall reflections and at most one on a horizontal plane are modelled too.
//! A radial path stays radial: its horizontal speed |v_h|, and so its normal speed at every wall
//! bounce, are unchanged; unfolded it is a straight line of length (2n + 1) R_c to a wall point,
//! 2n R_c ± ρ to a floor or ceiling point, launched towards R for n even (away for n odd) on the
//! wall. The vertical motion does not see the wall bounces, so a plane bounce among them has the
//! bounce times of the cubic above, and |v_h| = (path length)/t. There slow atoms bounce across
//! many times and fall for seconds (2.3 % of the wall events of `paper-walls.toml` with
//! reflection have two or more reflections, most of the rest of them after the wall bounces one
//! on a disk); left to the uniform floor of [`crate::likelihood::multiple_reflection_density`]
//! these deep events, which carry much information on g (∂z/∂g = −T²/2), made the likelihood
//! about 15× too sharp (68 % intervals covering 22 % of the draws). Paths with two or more plane
//! bounces stay outside the model (about 0.1 % of the chamber events of `paper-walls.toml` with
//! reflection).
//!
//! Each candidate is accepted only if following it with the geometry's exact first-hit solver
//! meets the intended surface at every bounce, and R at t after the last. Its current is
//!   j = p(v0) · |∂v0/∂r| · (v·n) · Π_bounces |r|²(v⊥) · (1 − |r|²(at R)),
//! (the last factor is 1 once the simulator's `max_reflections` is reached) with the spatial
//! Jacobian of the reflected family at time t:
//! - plane bounce: |∂r/∂v0| = t² |t + 2 g τ_b (t − τ_b) / w| (horizontal t², vertical ∂z/∂v_z0);
//! - wall bounces: |∂r/∂v0| = t · t ρ / |v_h| (the concave wall refocuses the paths on the axis;
//!   the radius ρ of R grows by t per unit of |v_h| whatever the number of bounces);
//! - wall and plane bounces: the product of the two, (t ρ / |v_h|) |t + 2 g τ_b (t − τ_b) / w|.

use crate::event::Surface;
use crate::physics::geometry::{Face, Vec3};
use crate::physics::reflection::specular;
use crate::simulate::Model;

/// One reflected path to R at t.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReflectedPath {
    /// Launch velocity, m/s.
    pub v0: Vec3,
    /// The face it is (first) reflected on.
    pub bounce: Face,
    /// How many reflections.
    pub bounces: u32,
    /// The horizontal surface (floor, ceiling or a disk) of the path's one plane bounce, if
    /// any; its other bounces are on the wall.
    pub plane: Option<Surface>,
    /// First bounce time, s.
    pub t_bounce_s: f64,
    /// Π |r|²(v⊥) over the bounces.
    pub bounce_probability: f64,
    /// The normal speed at each wall bounce (the horizontal speed of a radial path), m/s; 0
    /// without one.
    pub wall_speed_m_s: f64,
    /// The normal speed at the plane bounce, m/s; 0 without one.
    pub plane_speed_m_s: f64,
    /// Velocity on arrival at R, m/s.
    pub v_arrival: Vec3,
    /// 1 / |∂r/∂v0| at time t, s⁻³.
    pub inverse_jacobian: f64,
}

/// Follow v0 from the source: it must be reflected `wall_bounces` times on the wall and, if
/// `plane` is given, once on that surface, in any order, then meet `target` at R at time t.
/// Returns the path, its inverse Jacobian given by `jacobian(first bounce time)`. On the wall the
/// normal speed of a radial path is its horizontal speed at every bounce, so |r|² there is the
/// caller's `wall_probability`.
#[allow(clippy::too_many_arguments)]
fn follow(
    model: &Model,
    v0: Vec3,
    wall_bounces: u32,
    wall_probability: f64,
    plane: Option<Surface>,
    target: Surface,
    r: &Vec3,
    t: f64,
    g: f64,
    jacobian: impl Fn(f64) -> f64,
) -> Option<ReflectedPath> {
    let geo = &model.geometry;
    let (mut p, mut v, mut leaving, mut elapsed) = (Vec3::zeros(), v0, None, 0.0);
    let (mut first_face, mut t_first, mut probability) = (Face::Wall, 0.0, 1.0);
    let mut plane_speed = 0.0;
    let (mut walls_left, mut plane_left) = (wall_bounces, plane);
    let bounces = wall_bounces + u32::from(plane.is_some());
    for k in 0..bounces {
        let hit = geo.first_hit(&p, &v, g, leaving)?;
        elapsed += hit.dt_s;
        if elapsed >= t {
            return None;
        }
        if hit.face == Face::Wall && walls_left > 0 {
            walls_left -= 1;
            probability *= wall_probability;
        } else if plane_left == Some(hit.face.surface()) {
            plane_left = None;
            plane_speed = hit.velocity.dot(&hit.normal).abs();
            probability *= model.reflection.probability(plane_speed);
        } else {
            return None;
        }
        if k == 0 {
            (first_face, t_first) = (hit.face, hit.dt_s);
        }
        v = specular(&hit.velocity, &hit.normal);
        (p, leaving) = (hit.position, Some(hit.face));
    }
    let last = geo.first_hit(&p, &v, g, leaving)?;
    let tol = 1e-9 * t.max(1e-3);
    if last.face.surface() != target || (elapsed + last.dt_s - t).abs() > tol {
        return None;
    }
    if (last.position - r).norm() > 1e-7 {
        return None;
    }
    Some(ReflectedPath {
        v0,
        bounce: first_face,
        bounces,
        plane,
        t_bounce_s: t_first,
        bounce_probability: probability,
        wall_speed_m_s: if wall_bounces > 0 { v0.xy().norm() } else { 0.0 },
        plane_speed_m_s: plane_speed,
        v_arrival: last.velocity,
        inverse_jacobian: 1.0 / jacobian(t_first),
    })
}

/// Whether the model holds the paths with several wall reflections (and a plane bounce among
/// them): in the open cylinder (no floor) only. There slow atoms fall for seconds and those paths
/// decide the calibration; in a closed chamber the floor ends the fall, and the direct and
/// singly-reflected paths with the multiple-reflection map for the rest keep the intervals
/// calibrated (`paper-chamber-qr.toml`, N = 200: 68 % / 95 % coverage 0.690 / 0.930 with the map,
/// 0.615 / 0.895 with a uniform floor instead), while the full set of paths costs 14 to 25 times
/// more per event there.
pub fn models_multiple_wall_bounces(model: &Model) -> bool {
    model.geometry.floor_z_m.is_none()
}

/// Whether the likelihood's model holds a simulated event's path: the direct path, one
/// reflection, and in the open cylinder any number of wall reflections with at most one on a
/// horizontal surface.
pub fn is_modelled(model: &Model, e: &crate::event::SimEvent) -> bool {
    if models_multiple_wall_bounces(model) {
        e.reflections - e.wall_reflections <= 1
    } else {
        e.reflections <= 1
    }
}

/// The largest number of wall reflections followed by [`for_each_path`] (with the configured
/// `max_reflections` as the other cap).
pub const MAX_WALL_BOUNCES: u32 = 64;

/// Wall paths of n bounces are not followed once Π|r|² along them, |r|²(v_h)^n, is below this: a
/// further term is then below 1e-14 of the single-reflection one.
pub const WALL_BOUNCE_CUTOFF: f64 = 1e-16;

/// All modelled reflected paths from the source to the chamber point `r` on `surface` after a
/// time of flight `t` (see the module's notes).
pub fn reflected_paths(model: &Model, surface: Surface, r: &Vec3, t: f64, g: f64) -> Vec<ReflectedPath> {
    let mut out = Vec::new();
    for_each_path(model, surface, r, t, g, g, |p| out.push(*p));
    out
}

/// Calls `f` on each modelled reflected path to `r` on `surface` at `t`, in a fixed order (no
/// allocation).
///
/// Candidates whose launch speed would exceed the velocity model's
/// [`crate::physics::velocity::VelocityModel::speed_bound_m_s`] at gravity `prune_g` (their
/// density is below 1e-17 of the peak), or whose |r|² product would be below
/// [`WALL_BOUNCE_CUTOFF`] there, are not followed. Which paths exist depends on (t, g) only through
/// t √|g| (see `CurrentModel::reflected_pieces`), but speeds do not: the same path at the same
/// t √|g| is launched at speeds that scale as √|g|. Pruning at `prune_g` = g itself gives the
/// paths at (t, g); pruning at the smallest |g| of a grid while following in a scaled frame
/// gives, at every g of the grid, every path that is not negligible there.
pub fn for_each_path(
    model: &Model,
    surface: Surface,
    r: &Vec3,
    t: f64,
    g: f64,
    prune_g: f64,
    mut f: impl FnMut(&ReflectedPath),
) {
    let max_reflections = model.reflection.max_reflections;
    if t <= 0.0 || max_reflections == 0 {
        return;
    }
    let geo = &model.geometry;
    let z = r.z;
    // Speeds of this frame, times `to_prune`, are the speeds at `prune_g`.
    let to_prune = if g == 0.0 || prune_g == 0.0 {
        1.0
    } else {
        (prune_g / g).abs().sqrt()
    };
    let speed_bound = model.velocity.speed_bound_m_s() / to_prune;
    // Horizontal planes: floor, ceiling, the disks' planes (both faces).
    let mut planes: [(f64, Surface); 4] = [(0.0, Surface::Floor); 4];
    let mut n_planes = 0;
    if let Some(f) = geo.floor_z_m {
        planes[n_planes] = (f, Surface::Floor);
        n_planes += 1;
    }
    if let Some(c) = geo.ceiling_z_m {
        planes[n_planes] = (c, Surface::Ceiling);
        n_planes += 1;
    }
    if geo.has_disks() {
        planes[n_planes] = (geo.disk_height_m, Surface::DiskUpper);
        planes[n_planes + 1] = (-geo.disk_height_m, Surface::DiskLower);
        n_planes += 2;
    }
    // The plane bounce times τ_b ∈ (0, t) of each plane (independent of the horizontal motion).
    let mut bounce_times = [([0.0; 3], 0usize); 4];
    for (k, &(h, plane)) in planes[..n_planes].iter().enumerate() {
        if plane == Surface::Ceiling && surface == Surface::Ceiling {
            continue; // reflected down from the ceiling, an atom never rises to it again
        }
        bounce_times[k] = if g == 0.0 {
            let denom = 2.0 * h - z;
            if denom == 0.0 {
                ([0.0; 3], 0)
            } else {
                ([h * t / denom, 0.0, 0.0], 1)
            }
        } else {
            crate::numerics::cubic_roots(g, -1.5 * g * t, -(2.0 * h - z - 0.5 * g * t * t), h * t)
        };
    }
    let rho = r.xy().norm();
    let rc = geo.chamber_radius_m;
    let dir = if rho > 0.0 {
        Vec3::new(r.x / rho, r.y / rho, 0.0)
    } else {
        Vec3::new(1.0, 0.0, 0.0)
    };
    let multiple = models_multiple_wall_bounces(model);
    let max_walls = if multiple {
        max_reflections.min(MAX_WALL_BOUNCES)
    } else {
        1
    };
    for n in 0..=max_walls {
        // The horizontal motion: n = 0 the straight line to R; n ≥ 1 radial through the axis,
        // unfolded a line of length (2n + 1) R_c to a wall point (launched away from R for n
        // odd), 2n R_c + ρ (launched as to the wall) or 2n R_c − ρ (the other way) to a floor or
        // ceiling point.
        if n > 0 && rho == 0.0 {
            break; // R on the axis: the wall refocuses the paths there (a set of measure zero)
        }
        let away = if n % 2 == 1 { -1.0 } else { 1.0 };
        let nf = n as f64;
        let candidates: [(f64, f64); 2] = if surface == Surface::Wall {
            [((2.0 * nf + 1.0) * rc, away), (f64::NAN, 0.0)]
        } else {
            [(2.0 * nf * rc + rho, away), (2.0 * nf * rc - rho, -away)]
        };
        let mut alive = false;
        for (path_length, sign) in candidates {
            if path_length.is_nan() || path_length < 0.0 || (n == 0 && sign < 0.0) {
                continue;
            }
            let u = path_length / t;
            if u > speed_bound {
                continue;
            }
            let wall_probability = if n > 0 { model.reflection.probability(u) } else { 0.0 };
            if n > 1 && model.reflection.probability(u * to_prune).powi(n as i32) < WALL_BOUNCE_CUTOFF {
                continue;
            }
            alive = true;
            let v_h = dir * (sign * u);
            // Horizontal part of |∂r/∂v0|: t² on the straight line, t ρ / |v_h| through the wall.
            let jac_h = if n == 0 { t * t } else { t * rho / u };
            if n > 0 {
                let v0 = Vec3::new(v_h.x, v_h.y, z / t + 0.5 * g * t);
                if v0.norm() <= speed_bound
                    && let Some(path) = follow(model, v0, n, wall_probability, None, surface, r, t, g, |_| t * jac_h)
                {
                    f(&path);
                }
            }
            if n + 1 > max_reflections || (n > 0 && !multiple) {
                continue;
            }
            // With one bounce on a horizontal plane as well.
            for (k, &(h, plane)) in planes[..n_planes].iter().enumerate() {
                let (roots, n_roots) = bounce_times[k];
                for &tb in &roots[..n_roots] {
                    if !(tb > 0.0 && tb < t) {
                        continue;
                    }
                    // The bounce point must lie on the plane's surface (cheap test before
                    // following): its distance from the axis, folded by the wall bounces.
                    let plane_radius = if plane.is_chamber() { rc } else { geo.disk_radius_m };
                    let s = u * tb;
                    let radius = if n == 0 {
                        s
                    } else {
                        ((s + rc).rem_euclid(2.0 * rc) - rc).abs()
                    };
                    if radius > plane_radius {
                        continue;
                    }
                    let v0 = Vec3::new(v_h.x, v_h.y, h / tb + 0.5 * g * tb);
                    let w = v0.z - g * tb;
                    if w == 0.0 || v0.norm() > speed_bound {
                        continue;
                    }
                    let jacobian = |t_b: f64| jac_h * (t + 2.0 * g * t_b * (t - t_b) / w).abs();
                    if let Some(path) = follow(model, v0, n, wall_probability, Some(plane), surface, r, t, g, jacobian)
                    {
                        f(&path);
                    }
                }
            }
        }
        if !alive && n > 1 {
            break; // longer paths are faster still: u and |r|²(u)^n only fall with n
        }
    }
}

/// The reflected current Σ_paths p(v0) |∂v0/∂r| (v·n) Π|r|²(bounces) (1 − |r|²(R)) at the
/// chamber point `r` (outward normal `normal`), time of flight `t`, gravity `g`.
pub fn j_reflected(model: &Model, surface: Surface, r: &Vec3, normal: &Vec3, t: f64, g: f64) -> f64 {
    scaled_j_reflected(model, surface, r, normal, t, g, g, 1.0)
}

/// Σ [`ReflectedPath::current`]`(λ)` over the paths to `r` at (t, g), pruned at `prune_g`: with
/// t a scaled time and g = ±1 m/s², the reflected current at (t/λ, ±λ²); [`j_reflected`] at λ = 1.
#[allow(clippy::too_many_arguments)]
pub fn scaled_j_reflected(
    model: &Model,
    surface: Surface,
    r: &Vec3,
    normal: &Vec3,
    t: f64,
    g: f64,
    prune_g: f64,
    lambda: f64,
) -> f64 {
    let mut sum = 0.0;
    for_each_path(model, surface, r, t, g, prune_g, |p| {
        sum += p.current(model, normal, lambda)
    });
    sum
}

impl ReflectedPath {
    /// This path's current p(v0) |∂v0/∂r| (v·n) Π|r|²(bounces) (1 − |r|²(R)) at its chamber
    /// point (outward normal `normal`), 0 if it arrives from outside, with every velocity
    /// multiplied by `lambda`.
    ///
    /// A path found at (t, g) is, with velocities λ times larger, the path to the same point at
    /// (t/λ, λ² g) (the same curve, run λ times faster): its launch velocity λ v0, its Jacobian
    /// λ⁻³ |∂r/∂v0|, its normal speeds λ v⊥. So `current(λ)` of a path found at the scaled time
    /// s = t √|g| and gravity ±1 m/s² is its current at (s/λ, ±λ²), with λ = 1 the current
    /// where it was found ([`j_reflected`]).
    #[inline]
    pub fn current(&self, model: &Model, normal: &Vec3, lambda: f64) -> f64 {
        let flux = lambda * self.v_arrival.dot(normal);
        if flux <= 0.0 {
            return 0.0;
        }
        let qr = &model.reflection;
        let bounce_probability = if lambda == 1.0 {
            self.bounce_probability
        } else {
            let walls = self.bounces - u32::from(self.plane.is_some());
            let wall = if walls > 0 {
                qr.probability(lambda * self.wall_speed_m_s).powi(walls as i32)
            } else {
                1.0
            };
            let plane = if self.plane.is_some() {
                qr.probability(lambda * self.plane_speed_m_s)
            } else {
                1.0
            };
            wall * plane
        };
        model.velocity.density(&(self.v0 * lambda))
            * self.inverse_jacobian
            * lambda.powi(3)
            * flux
            * bounce_probability
            * qr.annihilation_probability(flux, self.bounces)
    }
}

/// Which reflected paths exist at a time of flight: a hash of the ordered list of (first bounce
/// face, launch side, plane bounced on, number of bounces) of the paths found. Constant between
/// the steps of the reflected terms; 0 exactly when there is no path. Pruned at `prune_g` (see
/// [`for_each_path`]).
pub fn signature(model: &Model, surface: Surface, r: &Vec3, t: f64, g: f64, prune_g: f64) -> u64 {
    let mut sig = Signature::default();
    for_each_path(model, surface, r, t, g, prune_g, |p| sig.add(p, r));
    sig.finish()
}

/// The hash of [`signature`], path by path.
#[derive(Debug, Clone, Copy)]
pub struct Signature {
    hash: u64,
    any: bool,
}

impl Default for Signature {
    fn default() -> Signature {
        Signature {
            hash: 0xcbf2_9ce4_8422_2325, // FNV-1a offset basis
            any: false,
        }
    }
}

impl Signature {
    /// Add the next path to the point `r`.
    pub fn add(&mut self, p: &ReflectedPath, r: &Vec3) {
        self.any = true;
        let slot = match p.bounce {
            Face::Wall => 0,
            Face::Floor => 1,
            Face::Ceiling => 2,
            Face::DiskTop(Surface::DiskUpper) => 3,
            Face::DiskBottom(Surface::DiskUpper) => 4,
            Face::DiskTop(_) => 5,
            Face::DiskBottom(_) => 6,
        };
        // The two wall candidates of one n to a floor point differ in launch direction.
        let side = u64::from(p.v0.xy().dot(&r.xy()) > 0.0);
        let plane = match p.plane {
            None => 0,
            Some(Surface::Floor) => 1,
            Some(Surface::Ceiling) => 2,
            Some(Surface::DiskUpper) => 3,
            Some(_) => 4,
        };
        let code = 1 + slot + 8 * side + 16 * plane + 128 * u64::from(p.bounces);
        self.hash = (self.hash ^ code).wrapping_mul(0x0000_0100_0000_01b3);
    }

    /// The signature: 0 exactly when no path was added.
    pub fn finish(&self) -> u64 {
        match (self.any, self.hash) {
            (false, _) => 0,
            (true, 0) => 1, // (a hash of 0 would read as "no path")
            (true, h) => h,
        }
    }
}
