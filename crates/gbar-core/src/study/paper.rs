//! The statistics behind the seed paper's figures and tables, as `gbar study paper` computes
//! them from the draws of a [`Study`](super::Study): means with their Monte Carlo error, the
//! draw-by-draw differences of two analyses of the same draws, the standardised histogram of
//! ǧ (seed Fig. 8) with its Gauss and Laplace references, and the verdict of a coverage cell
//! against the targets of the published intervals.

use super::DrawResult;

/// Mean of `x` and its standard error s/√n (sample standard deviation s, n − 1 in the
/// denominator). NaN error for fewer than two values.
pub fn mean_and_se(x: &[f64]) -> (f64, f64) {
    let n = x.len() as f64;
    let m = x.iter().sum::<f64>() / n;
    let v = x.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / (n - 1.0);
    (m, (v / n).sqrt())
}

/// The draw-by-draw differences (ǧ_a − ǧ_b)/`scale` of two analyses of the same draws (paired by
/// draw index; draws missing from `b` are skipped), in the order of `a`. Pairing removes the
/// spread common to both analyses: the error of the mean difference is that of the shift alone.
pub fn paired_differences(a: &[DrawResult], b: &[DrawResult], scale: f64) -> Vec<f64> {
    let by_draw: std::collections::HashMap<u64, f64> = b.iter().map(|r| (r.draw, r.g_mean_m_s2)).collect();
    a.iter()
        .filter_map(|r| by_draw.get(&r.draw).map(|gb| (r.g_mean_m_s2 - gb) / scale))
        .collect()
}

/// The density histogram of the standardised values u = (x − mean)/s over [lo, hi) in `bins`
/// equal bins: (bin centre, count / (n · width)), so that it compares directly with a unit
/// density. Values outside the range count in n but in no bin.
pub fn standardised_histogram(values: &[f64], lo: f64, hi: f64, bins: usize) -> Vec<(f64, f64)> {
    let n = values.len() as f64;
    let m = values.iter().sum::<f64>() / n;
    let sd = (values.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
    let w = (hi - lo) / bins as f64;
    let mut counts = vec![0.0; bins];
    for x in values {
        let u = (x - m) / sd;
        if u >= lo && u < hi {
            counts[(((u - lo) / w) as usize).min(bins - 1)] += 1.0;
        }
    }
    counts
        .iter()
        .enumerate()
        .map(|(i, c)| (lo + (i as f64 + 0.5) * w, c / (n * w)))
        .collect()
}

/// The unit Gauss density, the reference of the seed's Fig. 8.
pub fn unit_gauss_density(u: f64) -> f64 {
    (-0.5 * u * u).exp() / (2.0 * std::f64::consts::PI).sqrt()
}

/// The Laplace density of unit variance (scale 1/√2), the seed's heavy-tailed reference.
pub fn unit_laplace_density(u: f64) -> f64 {
    let b = std::f64::consts::FRAC_1_SQRT_2;
    (-u.abs() / b).exp() / (2.0 * b)
}

/// The coverage targets of the published intervals (issue 13): the 68 % interval must contain
/// g0 in 68 ± 2 % of repeated experiments, the 95 % one in 95 ± 1 %. (content, tolerance).
pub const COVERAGE_TARGETS: [(f64, f64); 2] = [(0.68, 0.02), (0.95, 0.01)];

/// What a coverage cell shows against its target.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CoverageVerdict {
    /// Within the tolerance (widened by two binomial standard errors), resolved.
    Meets,
    /// Beyond the tolerance by more than two binomial standard errors.
    Short,
    /// Consistent, but the cell's error exceeds the tolerance: too few draws to tell.
    Unresolved,
}

/// Whether a coverage `c` measured over `draws` draws is consistent with `target` ± `tolerance`:
/// within the tolerance widened by two binomial standard errors at the target (not at `c`,
/// whose error vanishes when every draw covers). A cell whose error exceeds the tolerance does
/// not resolve the target, and says so.
pub fn coverage_verdict(c: f64, draws: u64, (target, tolerance): (f64, f64)) -> CoverageVerdict {
    let se = (target * (1.0 - target) / draws as f64).sqrt();
    if (c - target).abs() > tolerance + 2.0 * se {
        CoverageVerdict::Short
    } else if se > tolerance {
        CoverageVerdict::Unresolved
    } else {
        CoverageVerdict::Meets
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn draw(index: u64, g: f64) -> DrawResult {
        DrawResult {
            atoms: 10,
            draw: index,
            n_used: 10,
            g_mean_m_s2: g,
            g_std_m_s2: 0.1,
            g_mle_m_s2: g,
            ci68_covers: true,
            ci95_covers: true,
            truncated: false,
        }
    }

    #[test]
    fn mean_and_error_of_known_values() {
        let (m, se) = mean_and_se(&[1.0, 2.0, 3.0, 4.0]);
        assert_eq!(m, 2.5);
        // s² = 5/3, se = √(5/3 / 4)
        assert!((se - (5.0f64 / 12.0).sqrt()).abs() < 1e-15);
    }

    #[test]
    fn paired_differences_match_draws_by_index_not_by_position() {
        let a = [draw(0, 10.0), draw(1, 11.0), draw(2, 12.0)];
        let b = [draw(2, 9.0), draw(0, 9.5)];
        assert_eq!(paired_differences(&a, &b, 0.5), vec![1.0, 6.0]);
    }

    #[test]
    fn the_standardised_histogram_is_a_density_of_the_values_in_range() {
        let values: Vec<f64> = (0..1000).map(|i| (i as f64 * 0.618_033_988_75).fract()).collect();
        let h = standardised_histogram(&values, -5.0, 5.0, 50);
        let w = 10.0 / 50.0;
        let mass: f64 = h.iter().map(|(_, d)| d * w).sum();
        assert!((mass - 1.0).abs() < 1e-12, "every value is within ±5 s: mass {mass}");
        let sum_g: f64 = (0..2001)
            .map(|i| unit_gauss_density(-10.0 + i as f64 * 0.01) * 0.01)
            .sum();
        let sum_l: f64 = (0..4001)
            .map(|i| unit_laplace_density(-20.0 + i as f64 * 0.01) * 0.01)
            .sum();
        assert!(
            (sum_g - 1.0).abs() < 1e-6 && (sum_l - 1.0).abs() < 1e-3,
            "{sum_g} {sum_l}"
        );
    }

    #[test]
    fn coverage_verdicts_against_the_targets() {
        let t95 = COVERAGE_TARGETS[1];
        // 2000 draws: se 0.0049 < 0.01, resolved.
        assert_eq!(coverage_verdict(0.950, 2000, t95), CoverageVerdict::Meets);
        assert_eq!(coverage_verdict(0.925, 2000, t95), CoverageVerdict::Short);
        // 100 draws: se 0.022 > 0.01, not resolved unless far off.
        assert_eq!(coverage_verdict(0.94, 100, t95), CoverageVerdict::Unresolved);
        assert_eq!(coverage_verdict(0.85, 100, t95), CoverageVerdict::Short);
    }
}
