//! Golden values for the sensor information `H^T R^-1 H` from an independent reimplementation
//! of the paper, in `tests/data/vectors.json` (key `range_bearing_information`: range and bearing of
//! eq. 6 with respect to the target position, evaluated at the target, sigma_range in metres and
//! sigma_bearing in degrees).
#![allow(non_snake_case)]

use nalgebra::{Matrix2, Vector2};
use serde_json::Value;
use standoff_core::sensor::{self, SensorModel, SensorNoise};

/// The golden vectors, an independent reimplementation's output kept verbatim in the repository
/// so that a clean clone tests itself.
const VECTORS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/vectors.json");

fn load() -> Value {
    let text = std::fs::read_to_string(VECTORS).unwrap_or_else(|e| {
        panic!("golden vectors missing: cannot read {VECTORS}: {e} (shared/ must sit beside the repository)")
    });
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{VECTORS} is not valid JSON: {e}"))
}

fn num(v: &Value, what: &str) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("{what} is not a number: {v}"))
}

fn vec2(v: &Value, what: &str) -> Vector2<f64> {
    Vector2::new(num(&v[0], what), num(&v[1], what))
}

#[test]
fn range_bearing_information_matches_golden_vectors() {
    let all = load();
    let cases = all["range_bearing_information"]
        .as_array()
        .unwrap_or_else(|| panic!("{VECTORS}: key range_bearing_information missing or not an array"));
    assert!(
        cases.len() >= 8,
        "expected at least 8 golden cases, got {}",
        cases.len()
    );
    for (k, case) in cases.iter().enumerate() {
        let target = vec2(&case["target"], "target");
        let robot = vec2(&case["robot"], "robot");
        let noise = SensorNoise::from_degrees(
            num(&case["sigma_range"], "sigma_range"),
            num(&case["sigma_bearing_deg"], "sigma_bearing_deg"),
        );
        let m = &case["information"];
        let expected = Matrix2::new(
            num(&m[0][0], "information"),
            num(&m[0][1], "information"),
            num(&m[1][0], "information"),
            num(&m[1][1], "information"),
        );
        let got = sensor::information(SensorModel::RangeBearing, &noise, robot, target)
            .unwrap_or_else(|e| panic!("case {k}: {e}"));
        // Both sides are the same closed form in double precision: agreement to a few ulps of
        // the largest entry. A swapped sign of the bearing, a variance read as a standard
        // deviation or degrees left unconverted all miss by orders of magnitude.
        let err = (got - expected).amax() / expected.amax();
        assert!(
            err < 1e-12,
            "case {k}: relative error {err:e}\n got {got}\n expected {expected}"
        );
        // The CRLB of eq. (24) is its inverse.
        let P =
            sensor::crlb(SensorModel::RangeBearing, &noise, robot, target).unwrap_or_else(|e| panic!("case {k}: {e}"));
        assert!(
            (P * expected - Matrix2::identity()).amax() < 1e-9,
            "case {k}: crlb is not the inverse"
        );
    }
}
