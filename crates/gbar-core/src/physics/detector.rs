//! The detector's response: what it reports of an annihilation at a true point and time.
//!
//! GBAR's detector reconstructs positions and times with finite resolution. Modelled here
//! (`[detector]`): a Gaussian error of standard deviation σ_x on the position along the surface
//! (z and the azimuthal arc R·φ on the wall; x and y on the floor, the ceiling and the disks),
//! truncated to the surface (a point drawn beyond its edge is drawn again: the detector reports
//! points on its surfaces), and a Gaussian error σ_t on the time. The reported point stays on
//! the surface it was found on. The perfect detector (σ_x = σ_t = 0, the seed's and the default)
//! draws nothing, so that a configuration without `[detector]` simulates the same events bit for
//! bit.

use rand::{Rng, RngExt};
use rand_distr::StandardNormal;

use crate::config::Config;
use crate::event::{Event, Surface};
use crate::physics::geometry::{Geometry, Vec3};

/// The detector's resolution.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detector {
    /// σ_x, along the surface, m.
    pub position_resolution_m: f64,
    /// σ_t, s.
    pub time_resolution_s: f64,
}

/// Draws of a point beyond its surface's edge before the true point is kept (reached only
/// for a σ_x comparable with the surface, which the configuration refuses).
const MAX_REDRAWS: u32 = 1000;

impl Detector {
    pub const PERFECT: Detector = Detector {
        position_resolution_m: 0.0,
        time_resolution_s: 0.0,
    };

    pub fn from_config(config: &Config) -> Detector {
        Detector {
            position_resolution_m: config.detector().position_resolution_m(),
            time_resolution_s: config.detector().time_resolution_s(),
        }
    }

    pub fn is_perfect(&self) -> bool {
        self.position_resolution_m == 0.0 && self.time_resolution_s == 0.0
    }

    /// What the detector reports of the annihilation `truth` (its true point on its surface of
    /// `geometry`, its true time). Draws, in this order: the position's two normal variates
    /// (again while the point falls beyond the surface), then the time's one; none for an exact
    /// coordinate.
    pub fn report<R: Rng + ?Sized>(&self, rng: &mut R, geometry: &Geometry, truth: &Event) -> Event {
        let mut e = *truth;
        let s = self.position_resolution_m;
        if s > 0.0 {
            e.position_m = smeared_point(rng, geometry, truth.surface, &truth.position_m, s);
        }
        if self.time_resolution_s > 0.0 {
            let n: f64 = rng.sample(StandardNormal);
            e.t_s += self.time_resolution_s * n;
        }
        e
    }
}

/// The true point `p` on `surface` moved along it by a Gaussian of σ = `s` in each of its two
/// coordinates, drawn again while beyond the surface's edge.
fn smeared_point<R: Rng + ?Sized>(rng: &mut R, geometry: &Geometry, surface: Surface, p: &Vec3, s: f64) -> Vec3 {
    let mut draw = || -> (f64, f64) { (rng.sample(StandardNormal), rng.sample(StandardNormal)) };
    match surface {
        Surface::Wall => {
            let r = geometry.chamber_radius_m;
            let phi = p.y.atan2(p.x);
            let lo = geometry.floor_z_m.unwrap_or(f64::NEG_INFINITY);
            let hi = geometry.ceiling_z_m.unwrap_or(f64::INFINITY);
            for _ in 0..MAX_REDRAWS {
                let (n_arc, n_z) = draw();
                let z = p.z + s * n_z;
                if (lo..=hi).contains(&z) {
                    let phi = phi + s * n_arc / r;
                    return Vec3::new(r * phi.cos(), r * phi.sin(), z);
                }
            }
            *p
        }
        Surface::Floor | Surface::Ceiling | Surface::DiskUpper | Surface::DiskLower => {
            let radius = if surface.is_chamber() {
                geometry.chamber_radius_m
            } else {
                geometry.disk_radius_m
            };
            for _ in 0..MAX_REDRAWS {
                let (nx, ny) = draw();
                let (x, y) = (p.x + s * nx, p.y + s * ny);
                if x.hypot(y) <= radius {
                    return Vec3::new(x, y, p.z);
                }
            }
            *p
        }
    }
}
