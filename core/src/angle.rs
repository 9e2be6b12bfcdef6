//! Angle helpers shared by guidance, phase control and the bearing sensor.
//!
//! All angles are radians. Headings and phases are kept in `[0, 2pi)`; differences
//! (heading errors, bearing residuals) in `[-pi, pi)`.

use std::f64::consts::{PI, TAU};

/// Wraps an angle into `[0, 2pi)`.
pub fn wrap_2pi(a: f64) -> f64 {
    let w = a.rem_euclid(TAU);
    // rem_euclid can return exactly TAU for tiny negative inputs through rounding.
    if w >= TAU { 0.0 } else { w }
}

/// Wraps an angle difference into `[-pi, pi)`.
pub fn wrap_pi(a: f64) -> f64 {
    let w = (a + PI).rem_euclid(TAU) - PI;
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
}
