//! Geometry of the free-fall chamber and first hit of a ballistic path on its surfaces.
//!
//! Frame: origin at the source (the ion in its trap), z up, gravity (0, 0, −g). Units: m, s.
//! The chamber is a vertical cylinder of radius R_c around the z axis, optionally closed by a
//! floor plane z = z_floor < 0 and a ceiling plane z = z_ceil > 0. Two thin horizontal disks of
//! radius R_d are centred on the axis at z = ±H_d (seed paper, Section II, Fig. 1).
//!
//! A ballistic path r(t) = p + v t − ½ g t² ẑ meets a horizontal plane at the roots of a
//! quadratic in t and the cylinder at the roots of another (the horizontal motion is linear), so
//! the first hit is exact for any g: g > 0, g = 0 (straight lines) and g < 0 (upward fall).

use nalgebra::Vector3;

use crate::config::Config;
use crate::event::Surface;

/// A 3-vector in m, m/s or m/s².
pub type Vec3 = Vector3<f64>;

/// Which side of a surface an atom meets: needed for reflections on the two-faced disks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Face {
    /// The inner side of the cylinder wall (normal pointing radially out).
    Wall,
    /// The floor, met from above (normal −ẑ).
    Floor,
    /// The ceiling, met from below (normal +ẑ).
    Ceiling,
    /// A disk met from above (its upper face, normal −ẑ into the disk).
    DiskTop(Surface),
    /// A disk met from below (its lower face, normal +ẑ into the disk).
    DiskBottom(Surface),
}

impl Face {
    /// The surface this face belongs to.
    pub fn surface(self) -> Surface {
        match self {
            Face::Wall => Surface::Wall,
            Face::Floor => Surface::Floor,
            Face::Ceiling => Surface::Ceiling,
            Face::DiskTop(s) | Face::DiskBottom(s) => s,
        }
    }
}

/// The first surface a path meets.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// Time from the start of the path to the hit, s.
    pub dt_s: f64,
    /// The face met.
    pub face: Face,
    /// Point of impact, m (snapped exactly onto the surface).
    pub position: Vec3,
    /// Velocity at impact, m/s.
    pub velocity: Vec3,
    /// Unit normal pointing into the surface: v·n > 0 for the incoming atom.
    pub normal: Vec3,
}

/// Chamber and disks, validated (see [`crate::config`]).
/// How far inside the edges where the wall meets the floor and the ceiling a point is placed by
/// [`Geometry::project_onto`] (a wall point above the floor's plane and below the ceiling's, a
/// floor or ceiling point inside the wall's radius), m: 1 nm, far below any detector's
/// resolution.
pub const WALL_EDGE_INSET_M: f64 = 1e-9;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Geometry {
    pub chamber_radius_m: f64,
    pub floor_z_m: Option<f64>,
    pub ceiling_z_m: Option<f64>,
    /// 0 when there are no disks.
    pub disk_radius_m: f64,
    pub disk_height_m: f64,
}

/// Real roots of a t² + b t + c = 0 in increasing order (none, one or two); `a` may be zero.
/// Uses the cancellation-free form q = −(b + sign(b) √Δ)/2, roots q/a and c/q.
pub fn quadratic_roots(a: f64, b: f64, c: f64) -> ([f64; 2], usize) {
    if a == 0.0 {
        if b == 0.0 {
            return ([0.0; 2], 0);
        }
        return ([-c / b, 0.0], 1);
    }
    let disc = b * b - 4.0 * a * c;
    if disc < 0.0 {
        return ([0.0; 2], 0);
    }
    let sq = disc.sqrt();
    let q = -0.5 * (b + if b >= 0.0 { sq } else { -sq });
    if q == 0.0 {
        // b = 0 and c = 0: double root at 0.
        return ([0.0, 0.0], 2);
    }
    let (r1, r2) = (q / a, c / q);
    if r1 <= r2 { ([r1, r2], 2) } else { ([r2, r1], 2) }
}

impl Geometry {
    pub fn from_config(config: &Config) -> Geometry {
        let c = config.chamber();
        let d = config.disks();
        Geometry {
            chamber_radius_m: c.radius_m(),
            floor_z_m: c.floor_z_m(),
            ceiling_z_m: c.ceiling_z_m(),
            disk_radius_m: d.radius_m(),
            disk_height_m: d.height_m(),
        }
    }

    pub fn has_disks(&self) -> bool {
        self.disk_radius_m > 0.0
    }

    /// z of a disk's plane.
    pub fn disk_z_m(&self, disk: Surface) -> f64 {
        match disk {
            Surface::DiskUpper => self.disk_height_m,
            Surface::DiskLower => -self.disk_height_m,
            _ => unreachable!("not a disk: {disk:?}"),
        }
    }

    /// Whether `point` lies on the chamber surface `surface` within `tolerance_m`
    /// (used to validate detector events, which must sit on the surface they declare).
    pub fn on_surface(&self, surface: Surface, point: &Vec3, tolerance_m: f64) -> bool {
        let rho = point.xy().norm();
        let rc = self.chamber_radius_m;
        let z_ok = |z: f64| {
            self.floor_z_m.is_none_or(|f| z >= f - tolerance_m) && self.ceiling_z_m.is_none_or(|c| z <= c + tolerance_m)
        };
        match surface {
            Surface::Wall => (rho - rc).abs() <= tolerance_m && z_ok(point.z),
            Surface::Floor => self
                .floor_z_m
                .is_some_and(|f| (point.z - f).abs() <= tolerance_m && rho <= rc + tolerance_m),
            Surface::Ceiling => self
                .ceiling_z_m
                .is_some_and(|c| (point.z - c).abs() <= tolerance_m && rho <= rc + tolerance_m),
            Surface::DiskUpper | Surface::DiskLower => {
                self.has_disks()
                    && (point.z - self.disk_z_m(surface)).abs() <= tolerance_m
                    && rho <= self.disk_radius_m + tolerance_m
            }
        }
    }

    /// The point of `surface` nearest to `point` (at least [`WALL_EDGE_INSET_M`] inside the edges
    /// where the wall meets the floor and the ceiling): a detector reports positions rounded and
    /// calibrated, a hair off the surface; the analysis uses the point on it, so that nothing
    /// depends on a point lying exactly on a surface (an event one ulp below the floor was
    /// refused for every g). Wall: (x, y) scaled to the radius, z kept between floor and
    /// ceiling; floor, ceiling and disks: z set to the plane's, (x, y) kept within the radius.
    pub fn project_onto(&self, surface: Surface, point: &Vec3) -> Vec3 {
        let rho = point.xy().norm();
        let within = |r_max: f64| {
            if rho > r_max && rho > 0.0 {
                (point.x * r_max / rho, point.y * r_max / rho)
            } else {
                (point.x, point.y)
            }
        };
        match surface {
            Surface::Wall => {
                let rc = self.chamber_radius_m;
                let (x, y) = if rho > 0.0 {
                    (point.x * rc / rho, point.y * rc / rho)
                } else {
                    (rc, 0.0)
                };
                // Onto the wall strictly between floor and ceiling: at the edge itself the path
                // meets the floor at the same instant, and the wall's current there is its limit
                // from above, taken WALL_EDGE_INSET_M inside.
                let mut z = point.z;
                if let Some(f) = self.floor_z_m {
                    z = z.max(f + WALL_EDGE_INSET_M);
                }
                if let Some(c) = self.ceiling_z_m {
                    z = z.min(c - WALL_EDGE_INSET_M);
                }
                Vec3::new(x, y, z)
            }
            Surface::Floor | Surface::Ceiling => {
                let z = match surface {
                    Surface::Floor => self.floor_z_m,
                    _ => self.ceiling_z_m,
                }
                .unwrap_or(point.z);
                // Strictly inside the wall's circle, as wall points are inside its edges: at
                // r = R_c the reflected paths would be traced into the corner itself.
                let (x, y) = within(self.chamber_radius_m - WALL_EDGE_INSET_M);
                Vec3::new(x, y, z)
            }
            Surface::DiskUpper | Surface::DiskLower => {
                let (x, y) = within(self.disk_radius_m);
                Vec3::new(x, y, self.disk_z_m(surface))
            }
        }
    }

    /// Outward unit normal of a chamber surface at `point` (wall: radial; floor: −ẑ; ceiling:
    /// +ẑ): the n of the detection current j = p(v0) (v·n) / t³.
    pub fn chamber_normal(&self, surface: Surface, point: &Vec3) -> Vec3 {
        match surface {
            Surface::Wall => {
                let h = point.xy();
                let n = h.norm();
                Vec3::new(h.x / n, h.y / n, 0.0)
            }
            Surface::Floor => -Vec3::z(),
            Surface::Ceiling => Vec3::z(),
            _ => panic!("chamber_normal: {surface:?} is not a chamber surface"),
        }
    }

    /// The first face met by the path r(t) = p + v t − ½ g t² ẑ for t > 0, or `None` if it never
    /// meets one (only an exactly vertical path in an open chamber). `leaving` is the face the path
    /// starts on (after a reflection): its departure root t = 0 is skipped.
    pub fn first_hit(&self, p: &Vec3, v: &Vec3, g: f64, leaving: Option<Face>) -> Option<Hit> {
        let mut best_t = f64::INFINITY;
        let mut best_face = None;

        // Wall: |p_h + v_h t|² = R_c². Starting inside, the path leaves through the larger root.
        let a = v.x * v.x + v.y * v.y;
        let b = 2.0 * (p.x * v.x + p.y * v.y);
        let c = p.x * p.x + p.y * p.y - self.chamber_radius_m * self.chamber_radius_m;
        let (roots, n) = quadratic_roots(a, b, c);
        if n > 0 && a > 0.0 {
            let t = roots[n - 1];
            if t > 0.0 && t < best_t {
                best_t = t;
                best_face = Some(Face::Wall);
            }
        }

        // Planes: z(t) − h = (p_z − h) + v_z t − ½ g t².
        let mut plane = |h: f64, wanted: &dyn Fn(f64) -> Option<Face>, skip_departure: bool, radius: Option<f64>| {
            let (roots, n) = quadratic_roots(-0.5 * g, v.z, p.z - h);
            let mut skip = usize::MAX;
            if skip_departure && n > 0 {
                skip = if n == 2 && roots[1].abs() < roots[0].abs() {
                    1
                } else {
                    0
                };
            }
            for (i, &t) in roots[..n].iter().enumerate() {
                if i == skip || t <= 0.0 || t >= best_t {
                    continue;
                }
                let vz = v.z - g * t;
                let Some(face) = wanted(vz) else { continue };
                if let Some(r) = radius {
                    let x = p.x + v.x * t;
                    let y = p.y + v.y * t;
                    if x * x + y * y > r * r {
                        continue;
                    }
                }
                best_t = t;
                best_face = Some(face);
                break;
            }
        };
        if let Some(zf) = self.floor_z_m {
            plane(zf, &|vz| (vz < 0.0).then_some(Face::Floor), false, None);
        }
        if let Some(zc) = self.ceiling_z_m {
            plane(zc, &|vz| (vz > 0.0).then_some(Face::Ceiling), false, None);
        }
        if self.has_disks() {
            for disk in [Surface::DiskUpper, Surface::DiskLower] {
                let leaving_this = matches!(leaving, Some(Face::DiskTop(s) | Face::DiskBottom(s)) if s == disk);
                let face_for = move |vz: f64| {
                    if vz < 0.0 {
                        Some(Face::DiskTop(disk))
                    } else if vz > 0.0 {
                        Some(Face::DiskBottom(disk))
                    } else {
                        None
                    }
                };
                plane(self.disk_z_m(disk), &face_for, leaving_this, Some(self.disk_radius_m));
            }
        }

        let face = best_face?;
        let t = best_t;
        let mut position = Vec3::new(p.x + v.x * t, p.y + v.y * t, p.z + v.z * t - 0.5 * g * t * t);
        let velocity = Vec3::new(v.x, v.y, v.z - g * t);
        let normal = match face {
            Face::Wall => {
                // Snap onto the cylinder so that a reflected path starts exactly on it.
                let rho = position.xy().norm();
                position.x *= self.chamber_radius_m / rho;
                position.y *= self.chamber_radius_m / rho;
                Vec3::new(position.x, position.y, 0.0) / self.chamber_radius_m
            }
            Face::Floor => {
                position.z = self.floor_z_m.expect("floor face implies a floor");
                -Vec3::z()
            }
            Face::Ceiling => {
                position.z = self.ceiling_z_m.expect("ceiling face implies a ceiling");
                Vec3::z()
            }
            Face::DiskTop(s) => {
                position.z = self.disk_z_m(s);
                -Vec3::z()
            }
            Face::DiskBottom(s) => {
                position.z = self.disk_z_m(s);
                Vec3::z()
            }
        };
        Some(Hit {
            dt_s: t,
            face,
            position,
            velocity,
            normal,
        })
    }

    /// Times of flight t for which the direct path from the source to a wall point at height `z_m`
    /// passes between the disks, from the crossing of the radius R_d (physics.md, "Detection
    /// current"): with a = R_d/R_c the path is at height a z + ½ g a (1 − a) t² when it leaves the
    /// disk radius, and it must be strictly between −H_d and +H_d. Returns the allowed interval
    /// (t_lo, t_hi), t_hi possibly infinite, or `None` when no t is allowed.
    ///
    /// This is the main condition only; the rare apex condition (a path whose apex inside R_d lies
    /// above H_d, or for g < 0 whose lowest point lies below −H_d) is left to [`Self::first_hit`].
    pub fn wall_disk_window(&self, z_m: f64, g: f64) -> Option<(f64, f64)> {
        if !self.has_disks() {
            return Some((0.0, f64::INFINITY));
        }
        let a = self.disk_radius_m / self.chamber_radius_m;
        let h = self.disk_height_m;
        let k = 0.5 * g * a * (1.0 - a); // crossing height = a z + k t²
        let z0 = a * z_m;
        if k == 0.0 {
            return (z0.abs() < h).then_some((0.0, f64::INFINITY));
        }
        // Need −h < z0 + k t² < h, i.e. (−h − z0)/k < t² < (h − z0)/k for k > 0 (reversed for k < 0).
        let (lo2, hi2) = if k > 0.0 {
            ((-h - z0) / k, (h - z0) / k)
        } else {
            ((h - z0) / k, (-h - z0) / k)
        };
        if hi2 <= 0.0 {
            return None;
        }
        Some((lo2.max(0.0).sqrt(), hi2.sqrt()))
    }
}
