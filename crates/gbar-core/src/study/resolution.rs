//! `gbar study resolution`: what the detector's resolution costs, and where the gain of the
//! shadow edges vanishes (a design input for GBAR's detector; not in the seed).
//!
//! For each setting (σ_x, σ_t) of `[detector]` the spread of ǧ over draws (σ√N/g, as the
//! dispersion study) and the Cramér–Rao bound of [`crate::fisher`] are computed with the disks
//! and, for the bound, in the same chamber without them. The edges' gain is the ratio of the two
//! bounds, G = CRB(no disks) / CRB(disks): how many times the shadow edges shrink the bound. As
//! the resolution blurs the edges, G falls towards (and below: the disks also stop atoms) 1. The
//! scan runs along the two axes through the perfect detector: σ_x at σ_t = 0, σ_t at σ_x = 0.

use crate::config::{Config, ConfigError};
use crate::fisher::FisherReport;

/// The position resolutions of the default scan, m (up to the likelihood's limit,
/// [`crate::likelihood::position_kernel::MAX_POSITION_RESOLUTION_M`]).
pub const POSITION_RESOLUTIONS_M: [f64; 6] = [0.0, 0.5e-3, 1e-3, 2e-3, 3e-3, 5e-3];
/// The time resolutions of the default scan, s.
pub const TIME_RESOLUTIONS_S: [f64; 5] = [0.0, 1e-4, 2.5e-4, 5e-4, 1e-3];

/// One setting of the detector's resolutions.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Setting {
    pub position_resolution_m: f64,
    pub time_resolution_s: f64,
}

/// The settings of a scan: the perfect detector once, then each σ_x > 0 (σ_t = 0) and each
/// σ_t > 0 (σ_x = 0), in the order given. Refused: a negative or non-finite value.
pub fn settings(position_m: &[f64], time_s: &[f64]) -> Result<Vec<Setting>, String> {
    if let Some(x) = position_m.iter().chain(time_s).find(|x| !(x.is_finite() && **x >= 0.0)) {
        return Err(format!("a resolution must be finite and >= 0, not {x}"));
    }
    let mut out = vec![Setting {
        position_resolution_m: 0.0,
        time_resolution_s: 0.0,
    }];
    out.extend(position_m.iter().filter(|&&x| x > 0.0).map(|&x| Setting {
        position_resolution_m: x,
        time_resolution_s: 0.0,
    }));
    out.extend(time_s.iter().filter(|&&t| t > 0.0).map(|&t| Setting {
        position_resolution_m: 0.0,
        time_resolution_s: t,
    }));
    Ok(out)
}

/// `config` with the detector's resolutions of `s` (its efficiencies kept), validated again.
pub fn with_resolution(config: &Config, s: Setting) -> Result<Config, ConfigError> {
    config.variant(|raw| {
        raw.detector.position_resolution_m = s.position_resolution_m;
        raw.detector.time_resolution_s = s.time_resolution_s;
    })
}

/// `config` without its disks (the chamber, the source and the detector kept).
pub fn without_disks(config: &Config) -> Result<Config, ConfigError> {
    config.variant(|raw| {
        raw.disks.radius_m = 0.0;
        raw.disks.height_m = 0.0;
    })
}

/// G = CRB(no disks) / CRB(disks) and its standard error, the two bounds' errors taken as
/// independent (they come from the same atoms and are correlated: the error is an upper
/// estimate).
pub fn edge_gain(with_disks: &FisherReport, without: &FisherReport) -> (f64, f64) {
    let (a, b) = (without.crb_rel_sigma_sqrt_n, with_disks.crb_rel_sigma_sqrt_n);
    let g = a / b;
    let rel = ((without.crb_rel_sigma_sqrt_n_se / a).powi(2) + (with_disks.crb_rel_sigma_sqrt_n_se / b).powi(2)).sqrt();
    (g, g * rel)
}

/// Where G − 1 has fallen to half its value at the first point, by linear interpolation between
/// the points (x, G) of one axis sorted by x (the first the perfect detector); `None` if it does
/// not fall that far within the scan.
pub fn halving_point(points: &[(f64, f64)]) -> Option<f64> {
    let (_, g0) = *points.first()?;
    let half = 1.0 + 0.5 * (g0 - 1.0);
    points.windows(2).find_map(|w| {
        let ((x1, g1), (x2, g2)) = (w[0], w[1]);
        (g1 >= half && g2 < half).then(|| x1 + (x2 - x1) * (g1 - half) / (g1 - g2))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_halving_point_interpolates_where_the_gain_above_one_halves() {
        // G − 1 = 1, 0.8, 0.4: half (G = 1.5) is reached 3/4 of the way from 1 to 2.
        assert_eq!(halving_point(&[(0.0, 2.0), (1.0, 1.8), (2.0, 1.4)]), Some(1.75));
        assert_eq!(halving_point(&[(0.0, 2.0), (1.0, 1.8)]), None);
        let s = settings(&[0.0, 1e-3], &[2e-4]).unwrap();
        assert_eq!(s.len(), 3);
        assert_eq!(s[1].position_resolution_m, 1e-3);
        assert_eq!(s[2].time_resolution_s, 2e-4);
        assert!(settings(&[-1.0], &[]).is_err());
    }
}
