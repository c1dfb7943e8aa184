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
//!
//! Each surface also has a detection efficiency ε_s (`efficiency_wall`, `efficiency_floor`,
//! `efficiency_ceiling`, `efficiency_disks`, default 1): an annihilation there is reported with
//! probability ε_s, decided by one uniform variate drawn after the resolution's (none where
//! ε_s = 1). The likelihood then takes the density of a *reported* event,
//! ε_s J / ε̄(g) relative to the perfect detector's ([`crate::likelihood::efficiency`]).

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
    /// ε_s, the probability that an annihilation on a surface is reported, indexed by
    /// [`Surface::code`].
    pub efficiency: [f64; 5],
}

/// Draws of a point beyond its surface's edge before the true point is kept (reached only
/// for a σ_x comparable with the surface, which the configuration refuses).
const MAX_REDRAWS: u32 = 1000;

impl Detector {
    pub const PERFECT: Detector = Detector {
        position_resolution_m: 0.0,
        time_resolution_s: 0.0,
        efficiency: [1.0; 5],
    };

    pub fn from_config(config: &Config) -> Detector {
        Detector {
            position_resolution_m: config.detector().position_resolution_m(),
            time_resolution_s: config.detector().time_resolution_s(),
            efficiency: config.detector().efficiencies(),
        }
    }

    pub fn is_perfect(&self) -> bool {
        !self.has_resolution() && !self.has_efficiencies()
    }

    /// Whether a position or a time is reported with an error.
    pub fn has_resolution(&self) -> bool {
        self.position_resolution_m != 0.0 || self.time_resolution_s != 0.0
    }

    /// Whether some surface reports less than every annihilation.
    pub fn has_efficiencies(&self) -> bool {
        self.efficiency != [1.0; 5]
    }

    /// ε_s of `surface`.
    #[inline]
    pub fn efficiency(&self, surface: Surface) -> f64 {
        self.efficiency[surface.code() as usize]
    }

    /// This detector with every annihilation reported (its resolutions kept).
    pub fn with_full_efficiency(mut self) -> Detector {
        self.efficiency = [1.0; 5];
        self
    }

    /// Whether the annihilation on `surface` is reported: one uniform variate where ε_s < 1,
    /// none where ε_s = 1.
    pub fn detects<R: Rng + ?Sized>(&self, rng: &mut R, surface: Surface) -> bool {
        let eff = self.efficiency(surface);
        eff >= 1.0 || rng.random::<f64>() < eff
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

/// The point `p` of `surface` moved along it by `du` and `dv` (m) in its two coordinates: the
/// azimuthal arc R·φ and z on the wall, x and y on the floor, the ceiling and the disks. The
/// surface is taken as unbounded (see [`on_surface`] for its edges).
pub fn moved_along(geometry: &Geometry, surface: Surface, p: &Vec3, du: f64, dv: f64) -> Vec3 {
    match surface {
        Surface::Wall => {
            let r = geometry.chamber_radius_m;
            let phi = p.y.atan2(p.x) + du / r;
            Vec3::new(r * phi.cos(), r * phi.sin(), p.z + dv)
        }
        Surface::Floor | Surface::Ceiling | Surface::DiskUpper | Surface::DiskLower => {
            Vec3::new(p.x + du, p.y + dv, p.z)
        }
    }
}

/// Whether a point [`moved_along`] `surface` is still within its edges.
pub fn on_surface(geometry: &Geometry, surface: Surface, p: &Vec3) -> bool {
    match surface {
        Surface::Wall => {
            let lo = geometry.floor_z_m.unwrap_or(f64::NEG_INFINITY);
            let hi = geometry.ceiling_z_m.unwrap_or(f64::INFINITY);
            (lo..=hi).contains(&p.z)
        }
        Surface::Floor | Surface::Ceiling => p.x.hypot(p.y) <= geometry.chamber_radius_m,
        Surface::DiskUpper | Surface::DiskLower => p.x.hypot(p.y) <= geometry.disk_radius_m,
    }
}

/// The distance (m) along a chamber surface from `p` to its nearest edge: to the floor or the
/// ceiling on the wall (infinite in the open cylinder), to the wall on the floor and the ceiling.
pub fn distance_to_edge_m(geometry: &Geometry, surface: Surface, p: &Vec3) -> f64 {
    match surface {
        Surface::Wall => {
            let lo = geometry.floor_z_m.map_or(f64::INFINITY, |f| p.z - f);
            let hi = geometry.ceiling_z_m.map_or(f64::INFINITY, |c| c - p.z);
            lo.min(hi)
        }
        Surface::Floor | Surface::Ceiling => geometry.chamber_radius_m - p.x.hypot(p.y),
        Surface::DiskUpper | Surface::DiskLower => geometry.disk_radius_m - p.x.hypot(p.y),
    }
}

/// The true point `p` on `surface` moved along it by a Gaussian of σ = `s` in each of its two
/// coordinates, drawn again while beyond the surface's edge.
fn smeared_point<R: Rng + ?Sized>(rng: &mut R, geometry: &Geometry, surface: Surface, p: &Vec3, s: f64) -> Vec3 {
    for _ in 0..MAX_REDRAWS {
        let (nu, nv): (f64, f64) = (rng.sample(StandardNormal), rng.sample(StandardNormal));
        let q = moved_along(geometry, surface, p, s * nu, s * nv);
        if on_surface(geometry, surface, &q) {
            return q;
        }
    }
    *p
}
