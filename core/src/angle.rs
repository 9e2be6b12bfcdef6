//! Angle helpers shared by guidance, phase control and the bearing sensor.
//!
//! All angles are radians. Headings and phases are kept in `[0, 2pi)`; differences
//! (heading errors, bearing residuals) in `[-pi, pi)`.

use std::f64::consts::{PI, TAU};

/// `a.rem_euclid(2pi)`, bit for bit, without the floating-point remainder (`fmod`, tens of
/// ns) in the common case: agents wrap every peer's phase and every ring gap each step, and
/// those are within one turn. For `|a| < 2pi` the remainder `a % 2pi` is exactly `a`, and
/// `rem_euclid` adds `2pi` to a negative one (tested below against `rem_euclid`).
fn rem_tau(a: f64) -> f64 {
    if a.abs() < TAU {
        if a < 0.0 { a + TAU } else { a }
    } else {
        a.rem_euclid(TAU)
    }
}

/// Wraps an angle into `[0, 2pi)`.
pub fn wrap_2pi(a: f64) -> f64 {
    let w = rem_tau(a);
    // The remainder can round to exactly TAU for tiny negative inputs.
    if w >= TAU { 0.0 } else { w }
}

/// Wraps an angle difference into `[-pi, pi)`.
pub fn wrap_pi(a: f64) -> f64 {
    let w = rem_tau(a + PI) - PI;
    if w >= PI { -PI } else { w }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wraps_into_ranges() {
        for k in -5..=5 {
            let base = 0.3 + k as f64 * TAU;
            assert!((wrap_2pi(base) - 0.3).abs() < 1e-9);
            assert!((wrap_pi(base + PI) - (-PI + 0.3)).abs() < 1e-9);
        }
        assert!(wrap_2pi(-1e-18) < TAU);
        assert_eq!(wrap_pi(PI), -PI);
    }

    /// The definitions the shortcut must reproduce bit for bit.
    fn wrap_2pi_by_remainder(a: f64) -> f64 {
        let w = a.rem_euclid(TAU);
        if w >= TAU { 0.0 } else { w }
    }

    fn wrap_pi_by_remainder(a: f64) -> f64 {
        let w = (a + PI).rem_euclid(TAU) - PI;
        if w >= PI { -PI } else { w }
    }

    #[test]
    fn the_shortcut_matches_the_remainder_at_the_edges() {
        let edges = [
            0.0,
            -0.0,
            f64::MIN_POSITIVE,
            -f64::MIN_POSITIVE,
            1e-300,
            -1e-300,
            -1e-18,
            TAU,
            -TAU,
            f64::from_bits(TAU.to_bits() - 1),
            -f64::from_bits(TAU.to_bits() - 1),
            f64::from_bits(TAU.to_bits() + 1),
            PI,
            -PI,
            1e300,
            -1e300,
            f64::INFINITY,
            f64::NEG_INFINITY,
        ];
        for a in edges {
            assert_eq!(wrap_2pi(a).to_bits(), wrap_2pi_by_remainder(a).to_bits(), "a = {a:e}");
            assert_eq!(wrap_pi(a).to_bits(), wrap_pi_by_remainder(a).to_bits(), "a = {a:e}");
            assert_eq!(
                wrap_pi(a - PI).to_bits(),
                wrap_pi_by_remainder(a - PI).to_bits(),
                "a = {a:e}"
            );
        }
        assert!(wrap_pi(f64::NAN).is_nan());
        assert!(wrap_2pi(f64::NAN).is_nan());
    }

    proptest::proptest! {
        #[test]
        fn the_shortcut_matches_the_remainder(a in -20.0f64..20.0, tiny in -1e-12f64..1e-12) {
            proptest::prop_assert_eq!(wrap_2pi(a).to_bits(), wrap_2pi_by_remainder(a).to_bits());
            proptest::prop_assert_eq!(wrap_2pi(tiny).to_bits(), wrap_2pi_by_remainder(tiny).to_bits());
            proptest::prop_assert_eq!(wrap_pi(a).to_bits(), wrap_pi_by_remainder(a).to_bits());
            proptest::prop_assert_eq!(wrap_pi(tiny - PI).to_bits(), wrap_pi_by_remainder(tiny - PI).to_bits());
        }
    }
}
