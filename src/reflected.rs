//! Paths with one quantum reflection from the source to a chamber point, and their current.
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
//! Each candidate is accepted only if following it with the geometry's exact first-hit solver
//! meets the intended surface first, and R at t after the bounce. Its current is
//!   j = p(v0) · |∂v0/∂r| · (v·n) · |r|²(bounce) · (1 − |r|²(at R)),
//! with the spatial Jacobian of the reflected family at time t:
//! - plane bounce: |∂r/∂v0| = t² |t + 2 g τ_b (t − τ_b) / w| (horizontal t², vertical ∂z/∂v_z0);
//! - wall bounce: |∂r/∂v0| = t · t ρ / |v_h| (the concave wall refocuses the paths on the axis).

use crate::event::Surface;
use crate::physics::geometry::{Face, Vec3};
use crate::physics::reflection::specular;
use crate::simulate::Model;

/// One reflected path to R at t.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReflectedPath {
    /// Launch velocity, m/s.
    pub v0: Vec3,
    /// The face it is reflected on.
    pub bounce: Face,
    /// Bounce time, s.
    pub t_bounce_s: f64,
    /// Normal speed at the bounce, m/s.
    pub v_perp_bounce_m_s: f64,
    /// Velocity on arrival at R, m/s.
    pub v_arrival: Vec3,
    /// 1 / |∂r/∂v0| at time t, s⁻³.
    pub inverse_jacobian: f64,
}

/// Follow v0 from the source: it must meet `bounce_surface` first, then, reflected, meet
/// `target` at R at time t. Returns the path, its inverse Jacobian given by `jacobian(t_bounce)`.
#[allow(clippy::too_many_arguments)]
fn follow(
    model: &Model,
    v0: Vec3,
    bounce_surface: Surface,
    target: Surface,
    r: &Vec3,
    t: f64,
    g: f64,
    jacobian: impl Fn(f64) -> f64,
) -> Option<ReflectedPath> {
    let geo = &model.geometry;
    let first = geo.first_hit(&Vec3::zeros(), &v0, g, None)?;
    if first.face.surface() != bounce_surface || first.dt_s >= t {
        return None;
    }
    let v1 = specular(&first.velocity, &first.normal);
    let second = geo.first_hit(&first.position, &v1, g, Some(first.face))?;
    let tol = 1e-9 * t.max(1e-3);
    if second.face.surface() != target || (first.dt_s + second.dt_s - t).abs() > tol {
        return None;
    }
    if (second.position - r).norm() > 1e-7 {
        return None;
    }
    Some(ReflectedPath {
        v0,
        bounce: first.face,
        t_bounce_s: first.dt_s,
        v_perp_bounce_m_s: first.velocity.dot(&first.normal),
        v_arrival: second.velocity,
        inverse_jacobian: 1.0 / jacobian(first.dt_s),
    })
}

/// At most this many single-reflection paths exist to one point (3 roots on each of 4 planes,
/// 2 through the axis).
pub const MAX_PATHS: usize = 14;

/// The single-reflection paths to a point (a fixed-size list, no allocation).
#[derive(Debug, Clone, Copy)]
pub struct Paths {
    items: [ReflectedPath; MAX_PATHS],
    len: usize,
}

impl Paths {
    fn new() -> Paths {
        let zero = ReflectedPath {
            v0: Vec3::zeros(),
            bounce: Face::Wall,
            t_bounce_s: 0.0,
            v_perp_bounce_m_s: 0.0,
            v_arrival: Vec3::zeros(),
            inverse_jacobian: 0.0,
        };
        Paths {
            items: [zero; MAX_PATHS],
            len: 0,
        }
    }
    fn push(&mut self, p: ReflectedPath) {
        self.items[self.len] = p;
        self.len += 1;
    }
    pub fn as_slice(&self) -> &[ReflectedPath] {
        &self.items[..self.len]
    }
}

/// All single-reflection paths from the source to the chamber point `r` on `surface` after a
/// time of flight `t`.
pub fn reflected_paths(model: &Model, surface: Surface, r: &Vec3, t: f64, g: f64) -> Paths {
    let mut out = Paths::new();
    if t <= 0.0 {
        return out;
    }
    let geo = &model.geometry;
    let z = r.z;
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
    let rho_r = r.xy().norm();
    for &(h, plane) in &planes[..n_planes] {
        if plane == surface {
            continue; // a bounce on the plane of R itself cannot end on it at t
        }
        let (roots, n) = if g == 0.0 {
            let denom = 2.0 * h - z;
            if denom == 0.0 {
                ([0.0; 3], 0)
            } else {
                ([h * t / denom, 0.0, 0.0], 1)
            }
        } else {
            crate::numerics::cubic_roots(g, -1.5 * g * t, -(2.0 * h - z - 0.5 * g * t * t), h * t)
        };
        for &tb in &roots[..n] {
            if !(tb > 0.0 && tb < t) {
                continue;
            }
            // The bounce point must lie on the plane's surface (cheap test before following).
            let plane_radius = if plane.is_chamber() {
                geo.chamber_radius_m
            } else {
                geo.disk_radius_m
            };
            if rho_r * tb / t > plane_radius {
                continue;
            }
            let v0 = Vec3::new(r.x / t, r.y / t, h / tb + 0.5 * g * tb);
            let w = v0.z - g * tb;
            if w == 0.0 {
                continue;
            }
            let jacobian = |t_b: f64| t * t * (t + 2.0 * g * t_b * (t - t_b) / w).abs();
            if let Some(path) = follow(model, v0, plane, surface, r, t, g, jacobian) {
                out.push(path);
            }
        }
    }
    // The wall: radial paths through the axis.
    let rho = r.xy().norm();
    let rc = geo.chamber_radius_m;
    if rho > 0.0 {
        let dir = Vec3::new(r.x / rho, r.y / rho, 0.0);
        let vz0 = z / t + 0.5 * g * t;
        let candidates: [(f64, f64); 2] = if surface == Surface::Wall {
            [(3.0 * rc, -1.0), (f64::NAN, 0.0)]
        } else {
            [(2.0 * rc - rho, 1.0), (2.0 * rc + rho, -1.0)]
        };
        for (path_length, sign) in candidates {
            if !path_length.is_finite() {
                continue;
            }
            let u = path_length / t;
            let v0 = Vec3::new(sign * dir.x * u, sign * dir.y * u, vz0);
            if let Some(path) = follow(model, v0, Surface::Wall, surface, r, t, g, |_| t * t * rho / u) {
                out.push(path);
            }
        }
    }
    out
}

/// The single-reflection current Σ_paths p(v0) |∂v0/∂r| (v·n) |r|²(bounce) (1 − |r|²(R)) at the
/// chamber point `r` (outward normal `normal`), time of flight `t`, gravity `g`.
pub fn j_reflected(model: &Model, surface: Surface, r: &Vec3, normal: &Vec3, t: f64, g: f64) -> f64 {
    let qr = &model.reflection;
    reflected_paths(model, surface, r, t, g)
        .as_slice()
        .iter()
        .map(|p| {
            let flux = p.v_arrival.dot(normal);
            if flux <= 0.0 {
                return 0.0;
            }
            model.velocity.density(&p.v0)
                * p.inverse_jacobian
                * flux
                * qr.probability(p.v_perp_bounce_m_s)
                * (1.0 - qr.probability(flux))
        })
        .sum()
}

/// Which reflected paths exist at a time of flight: 4 bits per bounce face (wall, floor,
/// ceiling, top and bottom of each disk). Constant between the steps of the reflected terms.
pub fn signature(model: &Model, surface: Surface, r: &Vec3, t: f64, g: f64) -> u64 {
    let mut sig = 0u64;
    for p in reflected_paths(model, surface, r, t, g).as_slice() {
        let slot = match p.bounce {
            Face::Wall => 0,
            Face::Floor => 1,
            Face::Ceiling => 2,
            Face::DiskTop(Surface::DiskUpper) => 3,
            Face::DiskBottom(Surface::DiskUpper) => 4,
            Face::DiskTop(_) => 5,
            Face::DiskBottom(_) => 6,
        };
        sig += 1 << (4 * slot);
    }
    sig
}
