//! The shadow of the disks (and of the floor and ceiling) on the chamber, as allowed intervals of
//! time of flight for a fixed detection point.
//!
//! A direct path from the source to a chamber point R after a time of flight t has
//! v0 = R/t + ½ g t ẑ (physics.md). Its horizontal distance grows linearly, ρ(t') = ρ_R t'/t, so
//! with s = t'/t = ρ/ρ_R ∈ [0, 1] its height is
//!
//!   z(s) = Z s + q s (1 − s),   q = ½ g t²,   Z = z_R,
//!
//! a parabola in s whose only dependence on t and g is through q. Whether the path reaches R
//! first (λ = 1) is therefore a property of q alone: the set A_R of allowed q is computed once per
//! event, independently of g, and for any g the allowed times of flight are the t ≥ 0 with
//! ½ g t² ∈ A_R. The boundaries of A_R are the step times t_s of the seed paper; for a wall point
//! the main pair is z(a) = ±H_d with a = R_d/R_c, i.e. t² = 2(±H_d − a z)/(g a (1 − a)) as in
//! physics.md, and the rarely active apex conditions are included exactly.
//!
//! Construction: λ can only change where one of a few closed-form equations in q holds (the path
//! meets a disk rim, its extremum touches a disk plane, the floor or the ceiling, or the extremum
//! crosses the rim or an end of the path). Between consecutive candidates λ is constant and is
//! decided exactly at the midpoint.

use crate::event::Surface;
use crate::physics::geometry::{Geometry, Vec3};

/// A union of disjoint open intervals of q = ½ g t² (m), sorted; bounds may be infinite.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct AllowedQ {
    pub intervals: Vec<(f64, f64)>,
}

impl AllowedQ {
    /// Whether q lies in the set.
    pub fn contains(&self, q: f64) -> bool {
        self.intervals.iter().any(|&(a, b)| q > a && q < b)
    }

    /// Allowed time-of-flight intervals (t_lo, t_hi) ⊂ (0, ∞) for a given g, sorted.
    pub fn time_intervals(&self, g_m_s2: f64, out: &mut Vec<(f64, f64)>) {
        out.clear();
        if g_m_s2 == 0.0 {
            // q = 0 whatever t: all or nothing.
            if self.contains(0.0) {
                out.push((0.0, f64::INFINITY));
            }
            return;
        }
        let t_of = |q: f64| (2.0 * q / g_m_s2).max(0.0).sqrt();
        if g_m_s2 > 0.0 {
            for &(a, b) in &self.intervals {
                if b > 0.0 {
                    out.push((t_of(a.max(0.0)), if b.is_infinite() { f64::INFINITY } else { t_of(b) }));
                }
            }
        } else {
            // q decreases from 0 as t grows: walk the intervals from the top down.
            for &(a, b) in self.intervals.iter().rev() {
                if a < 0.0 {
                    out.push((t_of(b.min(0.0)), if a.is_infinite() { f64::INFINITY } else { t_of(a) }));
                }
            }
        }
    }
}

/// Path shape z(s) = Z s + q s (1 − s) on [0, 1].
#[inline]
fn z_of(z_end: f64, q: f64, s: f64) -> f64 {
    z_end * s + q * s * (1.0 - s)
}

/// (min, max) of z(s) over [s0, s1], interior extremum included.
fn extremes(z_end: f64, q: f64, s0: f64, s1: f64) -> (f64, f64) {
    let (a, b) = (z_of(z_end, q, s0), z_of(z_end, q, s1));
    let (mut lo, mut hi) = (a.min(b), a.max(b));
    if q != 0.0 {
        let s_star = 0.5 * (1.0 + z_end / q);
        if s_star > s0 && s_star < s1 {
            let e = z_of(z_end, q, s_star);
            lo = lo.min(e);
            hi = hi.max(e);
        }
    }
    (lo, hi)
}

impl Geometry {
    /// λ for the direct path to the chamber point `r_m` on `surface` with shape parameter
    /// q = ½ g t² (exact, from the parabola z(s)).
    pub fn direct_path_allowed(&self, surface: Surface, r_m: &Vec3, q: f64) -> bool {
        let z_end = r_m.z;
        let rho = r_m.xy().norm();
        if self.has_disks() {
            let h = self.disk_height_m;
            let s_d = if rho > 0.0 {
                (self.disk_radius_m / rho).min(1.0)
            } else {
                1.0
            };
            // Within the disk radius the path must stay strictly between the disk planes.
            let (lo, hi) = extremes(z_end, q, 0.0, s_d);
            if hi >= h || lo <= -h {
                return false;
            }
        }
        // Ceiling and floor: not met before the end of the path. At a ceiling (floor) point the
        // path ends on that plane and must arrive upwards (downwards): no interior extremum
        // beyond it.
        if let Some(zc) = self.ceiling_z_m {
            let (_, hi) = extremes(z_end, q, 0.0, 1.0);
            let blocked = if surface == Surface::Ceiling {
                hi > zc || (q > 0.0 && q >= z_end)
            } else {
                hi >= zc
            };
            if blocked {
                return false;
            }
        }
        if let Some(zf) = self.floor_z_m {
            let (lo, _) = extremes(z_end, q, 0.0, 1.0);
            let blocked = if surface == Surface::Floor {
                lo < zf || (q < 0.0 && q <= z_end)
            } else {
                lo <= zf
            };
            if blocked {
                return false;
            }
        }
        true
    }

    /// The set A_R of q = ½ g t² for which the direct path reaches `r_m` on `surface` first.
    pub fn allowed_q(&self, surface: Surface, r_m: &Vec3) -> AllowedQ {
        let z = r_m.z;
        let rho = r_m.xy().norm();
        let mut cands: Vec<f64> = vec![0.0, z, -z];
        // The extremum value (Z + q)²/(4q) equals a plane height h: q² + (2Z − 4h) q + Z² = 0.
        let touch = |h: f64, cands: &mut Vec<f64>| {
            let (roots, n) = crate::physics::geometry::quadratic_roots(1.0, 2.0 * z - 4.0 * h, z * z);
            cands.extend_from_slice(&roots[..n]);
        };
        if self.has_disks() {
            let h = self.disk_height_m;
            touch(h, &mut cands);
            touch(-h, &mut cands);
            if rho > self.disk_radius_m {
                let s_d = self.disk_radius_m / rho;
                // Rim: z(s_d) = ±H.
                cands.push((h - z * s_d) / (s_d * (1.0 - s_d)));
                cands.push((-h - z * s_d) / (s_d * (1.0 - s_d)));
                // Extremum at the rim: s* = s_d.
                if (2.0 * s_d - 1.0).abs() > 0.0 {
                    cands.push(z / (2.0 * s_d - 1.0));
                }
            }
        }
        if let Some(zc) = self.ceiling_z_m {
            touch(zc, &mut cands);
        }
        if let Some(zf) = self.floor_z_m {
            touch(zf, &mut cands);
        }
        cands.retain(|c| c.is_finite());
        cands.sort_by(f64::total_cmp);
        cands.dedup();

        // Probe each gap between candidates (and the two unbounded ends) at its midpoint.
        let mut intervals: Vec<(f64, f64)> = Vec::new();
        let push = |a: f64, b: f64, intervals: &mut Vec<(f64, f64)>| {
            if let Some(last) = intervals.last_mut()
                && last.1 == a
            {
                last.1 = b;
                return;
            }
            intervals.push((a, b));
        };
        let span = cands.iter().fold(1.0_f64, |m, c| m.max(c.abs()));
        let first = cands[0];
        if self.direct_path_allowed(surface, r_m, first - span) {
            push(f64::NEG_INFINITY, first, &mut intervals);
        }
        for w in cands.windows(2) {
            if self.direct_path_allowed(surface, r_m, 0.5 * (w[0] + w[1])) {
                push(w[0], w[1], &mut intervals);
            }
        }
        let last = *cands.last().expect("candidates are never empty");
        if self.direct_path_allowed(surface, r_m, last + span) {
            push(last, f64::INFINITY, &mut intervals);
        }
        AllowedQ { intervals }
    }
}
