//! Quantum reflection probability against values worked out by hand.

use gbar::physics::geometry::Vec3;
use gbar::physics::reflection::{reflection_probability, specular};

#[test]
fn reflection_probability_matches_hand_computed_values() {
    // κ = M |b| v⊥ / ħ = 1.6735575e-27 kg × 28.75e-9 m × v⊥ / 1.054571817e-34 J s = 0.456249 × v⊥.
    // At v⊥ = 1 m/s: κ^(2/3) = 0.592508, 1 + β/κ = 1 + 0.5163/0.456249 = 2.131604,
    // denominator 1 + 0.7088 × 0.592508 / 2.131604 = 1.197019, exponent −4κ/den = −1.524626,
    // |r|² = exp(−1.524626) = 0.217718.
    let hand = [(0.01, 0.981_919), (0.1, 0.834_295), (1.0, 0.217_718), (3.0, 0.035_094)];
    for (v, want) in hand {
        let got = reflection_probability(v, 28.75e-9);
        assert!((got - want).abs() < 2e-6, "v⊥ = {v}: {got} vs {want}");
        // The sign of v⊥ does not matter.
        assert_eq!(reflection_probability(-v, 28.75e-9), got);
    }
    // Limits: total reflection as v⊥ → 0, none at high speed.
    assert_eq!(reflection_probability(0.0, 28.75e-9), 1.0);
    assert!(reflection_probability(1e-9, 28.75e-9) > 0.999_999);
    // At 50 m/s: κ = 22.81, 4κ / (1 + 0.7088 × 8.043 / 1.0226) = 13.88, |r|² = 9.4e-7.
    assert!((reflection_probability(50.0, 28.75e-9) / 9.4e-7 - 1.0).abs() < 0.01);
    // Monotonic in the normal speed.
    let mut last = 1.0;
    for k in 1..200 {
        let p = reflection_probability(0.05 * k as f64, 28.75e-9);
        assert!(p < last);
        last = p;
    }
}

#[test]
fn specular_bounce_reverses_the_normal_component_only() {
    let n = Vec3::new(0.6, 0.8, 0.0);
    let v = Vec3::new(1.0, 2.0, -3.0);
    let r = specular(&v, &n);
    assert!((r.dot(&n) + v.dot(&n)).abs() < 1e-15);
    assert!((r.norm() - v.norm()).abs() < 1e-14);
    assert_eq!(r.z, v.z);
}
