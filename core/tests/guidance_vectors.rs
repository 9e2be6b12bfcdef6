//! Golden vectors from an independent reimplementation of the paper (`tests/data/vectors.json`):
//! the elliptical field, speed scale, desired heading and its exact rate (keys `field`), and the
//! loiter transform from a covariance (key `ellipse_from_covariance`).
//!
//! The file is required: a missing or malformed file fails the test with a message saying so;
//! it never skips.
#![allow(non_snake_case)]

use std::f64::consts::TAU;

use serde_json::Value;
use standoff_core::angle::wrap_pi;
use standoff_core::ellipse::{loiter_transform, mahalanobis_dm, min_boundary_distance, semi_axes};
use standoff_core::field::{
    desired_heading, desired_velocity, heading_rate_analytic, heading_rate_numeric, lyapunov, lyapunov_rate,
};
use standoff_core::nalgebra::{Matrix2, Vector2};

/// The golden vectors, an independent reimplementation's output kept verbatim in the repository
/// so that a clean clone tests itself.
const VECTORS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/vectors.json");

fn load() -> Value {
    let text = std::fs::read_to_string(VECTORS)
        .unwrap_or_else(|e| panic!("golden vectors are required but {VECTORS} could not be read: {e}"));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{VECTORS} is not valid JSON: {e}"))
}

fn num(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("vectors.json: `{key}` missing or not a number in {v}"))
}

fn vec2(v: &Value, key: &str) -> Vector2<f64> {
    let a = v[key]
        .as_array()
        .unwrap_or_else(|| panic!("vectors.json: `{key}` missing or not an array"));
    assert_eq!(a.len(), 2, "vectors.json: `{key}` must have 2 entries");
    Vector2::new(a[0].as_f64().unwrap(), a[1].as_f64().unwrap())
}

fn mat2(v: &Value, key: &str) -> Matrix2<f64> {
    let rows = v[key]
        .as_array()
        .unwrap_or_else(|| panic!("vectors.json: `{key}` missing or not an array"));
    assert_eq!(rows.len(), 2, "vectors.json: `{key}` must be 2x2");
    let r = |i: usize, j: usize| rows[i][j].as_f64().unwrap();
    Matrix2::new(r(0, 0), r(0, 1), r(1, 0), r(1, 1))
}

fn close_vec(a: Vector2<f64>, b: Vector2<f64>, rel: f64) -> bool {
    (a - b).norm() <= rel * b.norm().max(1.0)
}

#[test]
fn guidance_field_golden_vectors() {
    let all = load();
    let cases = all["field"]
        .as_array()
        .expect("vectors.json: `field` missing or not an array");
    assert_eq!(cases.len(), 24, "expected the 24 field cases");
    let mut det_signs = (0, 0);
    for (i, c) in cases.iter().enumerate() {
        let M = mat2(c, "M");
        let r_d = num(c, "r_d");
        let x_r = vec2(c, "x_r");
        let T = vec2(c, "T");
        let v = num(c, "v");
        if M.determinant() > 0.0 {
            det_signs.0 += 1;
        } else {
            det_signs.1 += 1;
        }
        // v0 is arbitrary: alpha f' does not depend on it. Use two values to show that.
        for v0 in [1.0, v] {
            let d = desired_velocity(&M, x_r, r_d, v0, T, v).unwrap_or_else(|e| panic!("case {i}: {e}"));
            let rel = vec2(c, "relative_velocity");
            let air = vec2(c, "inertial_velocity");
            assert!(
                close_vec(d.relative, rel, 1e-10),
                "case {i}: relative {} vs {rel}",
                d.relative
            );
            assert!(close_vec(d.air, air, 1e-10), "case {i}: inertial {} vs {air}", d.air);
            assert!(((d.air).norm() - v).abs() < 1e-10 * v, "case {i}: |alpha f' + T| != v");
            assert!(d.alpha > 0.0, "case {i}: alpha {}", d.alpha);
            // Headings compared modulo 2pi (the file uses (-pi, pi]).
            let psi = num(c, "psi_d");
            assert!(
                wrap_pi(d.psi_d - psi).abs() < 1e-10,
                "case {i}: psi_d {} vs {psi}",
                d.psi_d
            );
            assert!((0.0..TAU).contains(&d.psi_d));
            assert!(wrap_pi(desired_heading(d.alpha, d.field, T) - psi).abs() < 1e-10);

            let want = num(c, "psi_d_rate_along_relative_velocity");
            let got = heading_rate_analytic(&M, x_r, r_d, v0, T, v).unwrap();
            assert!(
                (got - want).abs() <= 1e-8 * want.abs() + 1e-12,
                "case {i}: analytic psi_d rate {got} vs {want}"
            );
            // The corrected eq. (15) converges to the same value for a small step.
            let dt = 1e-4 * M.norm() / v;
            let num_rate = heading_rate_numeric(&M, x_r, r_d, v0, T, v, dt).unwrap();
            assert!(
                (num_rate - want).abs() <= 1e-3 * want.abs() + 1e-8,
                "case {i}: numeric psi_d rate {num_rate} vs {want}"
            );
            // Theorem 1 along the golden relative velocity: V' decreases at the eq. (14) rate.
            let rate = lyapunov_rate(&M, x_r, r_d, v0, d.alpha).unwrap();
            assert!(rate <= 0.0);
            let h = 1e-6 * M.norm() / v;
            let fd =
                (lyapunov(&M, x_r + rel * h, r_d).unwrap() - lyapunov(&M, x_r - rel * h, r_d).unwrap()) / (2.0 * h);
            let dm = mahalanobis_dm(&M, x_r, r_d).unwrap() + r_d * r_d;
            let scale = 4.0 * d.alpha * v0 * dm.sqrt() * (dm + r_d * r_d);
            assert!(
                (fd - rate).abs() <= 1e-6 * (rate.abs() + scale),
                "case {i}: {fd} vs {rate}"
            );
        }
    }
    // The set must exercise both orientations of the limit cycle.
    assert!(det_signs.0 > 0 && det_signs.1 > 0, "det signs {det_signs:?}");
}

#[test]
fn guidance_ellipse_from_covariance_golden_vectors() {
    let all = load();
    let cases = all["ellipse_from_covariance"]
        .as_array()
        .expect("vectors.json: `ellipse_from_covariance` missing or not an array");
    assert!(!cases.is_empty());
    for (i, c) in cases.iter().enumerate() {
        let P = mat2(c, "P");
        let n_sigma = num(c, "n_sigma");
        let r_off = num(c, "r_off");
        let want = mat2(c, "M");
        let M = loiter_transform(&P, n_sigma, r_off).unwrap_or_else(|e| panic!("case {i}: {e}"));
        assert!((M - want).norm() <= 1e-10 * want.norm(), "case {i}: M {M} vs {want}");
        let axes = c["semi_axes"].as_array().expect("semi_axes");
        let (major, minor) = (axes[0].as_f64().unwrap(), axes[1].as_f64().unwrap());
        let s = semi_axes(&M, 1.0);
        assert!(
            (s.major - major).abs() < 1e-9 * major,
            "case {i}: major {} vs {major}",
            s.major
        );
        assert!(
            (s.minor - minor).abs() < 1e-9 * major,
            "case {i}: minor {} vs {minor}",
            s.minor
        );
        // Eq. (22) never gives more than r_off of true clearance (erratum 12).
        let d = min_boundary_distance(&P, n_sigma, &M, 1.0).unwrap();
        assert!(d <= r_off + 1e-9 * major && d > 0.0, "case {i}: clearance {d}");
    }
}
