//! The detection current of direct paths: j0 and the shadow function λ.
//!
//! For a point R on a chamber surface with outward normal n and a time of flight t, the direct
//! trajectory from the source is unique: v0 = R/t + ½ g t ẑ. The current, atoms per unit area and
//! unit time (physics.md, "Detection current"; seed paper eq. J_obs), is
//!   j0(R, t) = p(v0) (v(t)·n) / t³,  v(t) = v0 − g t ẑ,
//! the 1/t³ being the Jacobian of v0 ↦ R at fixed t, and v·n the flux through the surface.
//! With obstacles j = λ_g(R, t) j0, λ = 1 when that trajectory meets R before any other surface.

use crate::event::Surface;
use crate::physics::geometry::Vec3;
use crate::simulate::Model;

/// Launch velocity of the direct path reaching `r_m` after a time of flight `t_s`.
#[inline]
pub fn launch_velocity(r_m: &Vec3, t_s: f64, g_m_s2: f64) -> Vec3 {
    Vec3::new(r_m.x / t_s, r_m.y / t_s, r_m.z / t_s + 0.5 * g_m_s2 * t_s)
}

/// j0(R, t) without obstacles, in atoms m⁻² s⁻¹ per initial atom; 0 when the path would cross the
/// surface outwards-in (v·n ≤ 0) or t ≤ 0.
pub fn j0(model: &Model, surface: Surface, r_m: &Vec3, t_s: f64, g_m_s2: f64) -> f64 {
    j0_through(model, r_m, &model.geometry.chamber_normal(surface, r_m), t_s, g_m_s2).0
}

/// j0(R, t) for a surface of outward normal `normal` at R, with the flux v(t)·n (the normal speed
/// at R); (0, flux) when t ≤ 0 or the flux is not positive. The one implementation of j0.
#[inline]
pub fn j0_through(model: &Model, r_m: &Vec3, normal: &Vec3, t_s: f64, g_m_s2: f64) -> (f64, f64) {
    if t_s <= 0.0 {
        return (0.0, 0.0);
    }
    let v0 = launch_velocity(r_m, t_s, g_m_s2);
    let flux = v0.x * normal.x + v0.y * normal.y + (v0.z - g_m_s2 * t_s) * normal.z;
    if flux <= 0.0 {
        return (0.0, flux);
    }
    (model.velocity.density(&v0) * flux / (t_s * t_s * t_s), flux)
}

/// λ_g(R, t): whether the direct path to `r_m` at `t_s` meets `surface` there first (exact, by
/// following the path with the geometry's first-hit solver).
pub fn lambda(model: &Model, surface: Surface, r_m: &Vec3, t_s: f64, g_m_s2: f64) -> bool {
    if t_s <= 0.0 {
        return false;
    }
    let v0 = launch_velocity(r_m, t_s, g_m_s2);
    match model.geometry.first_hit(&Vec3::zeros(), &v0, g_m_s2, None) {
        Some(hit) => hit.face.surface() == surface && (hit.dt_s - t_s).abs() <= 1e-9 * t_s,
        None => false,
    }
}

/// j(R, t) = λ j0, the direct current with obstacles.
pub fn j_direct(model: &Model, surface: Surface, r_m: &Vec3, t_s: f64, g_m_s2: f64) -> f64 {
    if lambda(model, surface, r_m, t_s, g_m_s2) {
        j0(model, surface, r_m, t_s, g_m_s2)
    } else {
        0.0
    }
}
