//! Sensor model tests: Jacobians against finite differences of h (eq. 6), the CRLB (eq. 24)
//! against a Monte Carlo of the inversion (eq. 23), and the treatment of negative ranges
//! (erratum 10).
#![allow(non_snake_case)]

use std::f64::consts::PI;

use nalgebra::{Matrix2, Vector2};
use proptest::prelude::*;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use standoff_core::angle::wrap_pi;
use standoff_core::estimation::{Contribution, contribution_ekf};
use standoff_core::sensor::{self, Measurement, NegativeRange, SensorError, SensorModel, SensorNoise};

const PAPER: SensorNoise = SensorNoise {
    sigma_range: 200.0,
    sigma_bearing: 5.0 * PI / 180.0,
};

fn range_of(robot: Vector2<f64>, p: Vector2<f64>) -> f64 {
    sensor::h(SensorModel::Range, robot, p).range.unwrap_or(f64::NAN)
}

fn bearing_of(robot: Vector2<f64>, p: Vector2<f64>) -> f64 {
    sensor::h(SensorModel::Bearing, robot, p).bearing.unwrap_or(f64::NAN)
}

proptest! {
    /// The analytic Jacobian rows equal central differences of h. Step `1e-5 r`: truncation
    /// error O(step^2 / r^2) ~ 1e-10 and rounding eps r / step ~ 2e-11, both relative to |H|,
    /// so a tolerance of 1e-7 relative catches any wrong sign, factor or swapped component.
    #[test]
    fn jacobians_match_central_differences(
        rx in -2000.0..2000.0f64, ry in -2000.0..2000.0f64,
        dist in 1.0..3000.0f64, angle in 0.0..(2.0 * PI),
    ) {
        let robot = Vector2::new(rx, ry);
        let at = robot + dist * Vector2::new(angle.cos(), angle.sin());
        let step = 1e-5 * dist;
        let Hr = sensor::jacobian_range(robot, at).unwrap();
        let Hb = sensor::jacobian_bearing(robot, at).unwrap();
        for k in 0..2 {
            let mut e = Vector2::zeros();
            e[k] = step;
            let dr = (range_of(robot, at + e) - range_of(robot, at - e)) / (2.0 * step);
            // Differences of bearings are wrapped: the [0, 2pi) cut must not look like a jump.
            let db = wrap_pi(bearing_of(robot, at + e) - bearing_of(robot, at - e)) / (2.0 * step);
            prop_assert!((Hr[k] - dr).abs() <= 1e-7 * Hr.norm(), "range k={} {} vs {}", k, Hr[k], dr);
            prop_assert!((Hb[k] - db).abs() <= 1e-7 * Hb.norm(), "bearing k={} {} vs {}", k, Hb[k], db);
        }
        // |H_r| = 1 and |H_b| = 1/r.
        prop_assert!((Hr.norm() - 1.0).abs() < 1e-12);
        prop_assert!((Hb.norm() * dist - 1.0).abs() < 1e-9);
    }

    /// h^-1(h(p)) = p for every geometry (eq. 23 inverts eq. 6).
    #[test]
    fn invert_roundtrips_h(
        rx in -2000.0..2000.0f64, ry in -2000.0..2000.0f64,
        tx in -2000.0..2000.0f64, ty in -2000.0..2000.0f64,
    ) {
        let robot = Vector2::new(rx, ry);
        let target = Vector2::new(tx, ty);
        let p = sensor::invert(robot, &sensor::h(SensorModel::RangeBearing, robot, target)).unwrap();
        prop_assert!((p - target).norm() < 1e-9);
    }

    /// Range-bearing information is the sum of its two rank-one parts, with eigenvalues
    /// 1/sigma_R^2 along and 1/(r sigma_theta)^2 across the line of sight.
    #[test]
    fn information_is_sum_of_rank_one_parts(
        dist in 10.0..5000.0f64, angle in 0.0..(2.0 * PI),
    ) {
        let robot = Vector2::new(17.0, -3.0);
        let at = robot + dist * Vector2::new(angle.cos(), angle.sin());
        let rb = sensor::information(SensorModel::RangeBearing, &PAPER, robot, at).unwrap();
        let r = sensor::information(SensorModel::Range, &PAPER, robot, at).unwrap();
        let b = sensor::information(SensorModel::Bearing, &PAPER, robot, at).unwrap();
        prop_assert!((rb - r - b).amax() <= 1e-15 * rb.amax());
        prop_assert!(r.determinant().abs() <= 1e-12 * r.amax().powi(2));
        prop_assert!(b.determinant().abs() <= 1e-12 * b.amax().powi(2));
        let u = (at - robot) / dist;
        let n = Vector2::new(-u.y, u.x);
        let along = (u.transpose() * rb * u)[0];
        let across = (n.transpose() * rb * n)[0];
        prop_assert!((along * PAPER.sigma_range.powi(2) - 1.0).abs() < 1e-9);
        prop_assert!((across * (dist * PAPER.sigma_bearing).powi(2) - 1.0).abs() < 1e-9);
    }
}

#[test]
fn crlb_is_unobservable_for_single_component_models() {
    let (robot, at) = (Vector2::zeros(), Vector2::new(100.0, 0.0));
    for model in [SensorModel::Range, SensorModel::Bearing] {
        assert_eq!(
            sensor::crlb(model, &PAPER, robot, at),
            Err(SensorError::Unobservable { model })
        );
    }
    assert_eq!(
        sensor::information(SensorModel::RangeBearing, &PAPER, at, at),
        Err(SensorError::Coincident)
    );
    assert_eq!(sensor::jacobian_bearing(at, at), Err(SensorError::Coincident));
}

/// Far from the target the inversion is nearly linear and the CRLB of eq. (24) is the actual
/// covariance of the inverted measurements.
///
/// Geometry: 2 km range, sigma_R = 20 m, sigma_theta = 0.5 deg (cross-range std 17.5 m), line
/// of sight at 35 deg so the covariance has off-diagonal terms. Nonlinearity: the range bias
/// r sigma^2 / 2 = 0.08 m and the cross-range variance excess sigma_R^2 sigma_theta^2 are below
/// 1e-3 relative. Tolerance: with N = 20000 Gaussian samples the whitened sample covariance
/// W = L^-1 S L^-T has diagonal std sqrt(2/N) = 0.010 and off-diagonal std sqrt(1/N) = 0.0071,
/// so |W - I| < 0.05 is a 5-sigma (diagonal) / 7-sigma (off-diagonal) bound; the same 5-sigma
/// argument gives 5 % on each eigenvalue (each eigen-direction variance has std sqrt(2/N)). A
/// CRLB off by a factor in either direction (e.g. variance vs std, degrees vs radians, a
/// Jacobian at the wrong point) fails by far more.
#[test]
fn crlb_matches_monte_carlo_far_from_target() {
    const N: usize = 20_000;
    let noise = SensorNoise::from_degrees(20.0, 0.5);
    let robot = Vector2::new(300.0, -150.0);
    let los = 35.0_f64.to_radians();
    let target = robot + 2000.0 * Vector2::new(los.cos(), los.sin());
    let P = sensor::crlb(SensorModel::RangeBearing, &noise, robot, target).unwrap();

    let mut rng = ChaCha8Rng::seed_from_u64(0x5EED_C41B);
    let samples: Vec<Vector2<f64>> = (0..N)
        .map(|_| {
            let draws = [rng.sample(StandardNormal), rng.sample(StandardNormal)];
            let z = sensor::simulate(
                SensorModel::RangeBearing,
                &noise,
                NegativeRange::Keep,
                robot,
                target,
                draws,
            );
            sensor::invert(robot, &z).unwrap()
        })
        .collect();
    let mean = samples.iter().sum::<Vector2<f64>>() / N as f64;
    let S = samples
        .iter()
        .map(|p| (p - mean) * (p - mean).transpose())
        .sum::<Matrix2<f64>>()
        / (N - 1) as f64;

    let L = P.cholesky().unwrap().l();
    let L_inv = L.try_inverse().unwrap();
    let W = L_inv * S * L_inv.transpose();
    let dev = (W - Matrix2::identity()).amax();
    println!("whitened sample covariance {W}, max deviation {dev:.4}");
    assert!(dev < 0.05, "sample covariance departs from the CRLB: W = {W}");

    // Eigenvalues (along and across the line of sight) within 5 %.
    let eig_P = P.symmetric_eigen();
    for k in 0..2 {
        let v = eig_P.eigenvectors.column(k);
        let ratio = (v.transpose() * S * v)[0] / eig_P.eigenvalues[k];
        println!("eigen-direction {k}: sample/CRLB variance ratio {ratio:.4}");
        assert!((ratio - 1.0).abs() < 0.05, "eigenvalue {k}: ratio {ratio}");
    }

    // The inversion is unbiased to within 5 standard errors (std of the whitened mean
    // 1/sqrt(N) = 0.0071 per axis, plus the 0.004 range bias).
    let bias = L_inv * (mean - target);
    assert!(bias.amax() < 5.0 / (N as f64).sqrt() + 0.004, "bias {bias}");
}

fn standard_normal_cdf_approx(x: f64) -> f64 {
    // Abramowitz & Stegun 26.2.17 (error < 7.5e-8), enough for expected values in tests.
    let t = 1.0 / (1.0 + 0.231_641_9 * x.abs());
    let poly =
        t * (0.319_381_530 + t * (-0.356_563_782 + t * (1.781_477_937 + t * (-1.821_255_978 + t * 1.330_274_429))));
    let tail = (-0.5 * x * x).exp() / (2.0 * PI).sqrt() * poly;
    if x >= 0.0 { 1.0 - tail } else { tail }
}

fn simulated_ranges(negative: NegativeRange, n: usize, seed: u64) -> Vec<Option<f64>> {
    let robot = Vector2::zeros();
    let target = Vector2::new(330.0, 0.0);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let draws = [rng.sample(StandardNormal), rng.sample(StandardNormal)];
            sensor::simulate(SensorModel::RangeBearing, &PAPER, negative, robot, target, draws).range
        })
        .collect()
}

/// Erratum 10, `Keep`: the reported range is the signed value, so it is unbiased and about
/// Phi(-330/200) = 4.95 % of the readings at 330 m are negative.
#[test]
fn keep_reports_signed_unbiased_ranges() {
    const N: usize = 100_000;
    let ranges: Vec<f64> = simulated_ranges(NegativeRange::Keep, N, 11)
        .into_iter()
        .map(|r| r.unwrap())
        .collect();
    let mean = ranges.iter().sum::<f64>() / N as f64;
    let negative = ranges.iter().filter(|r| **r < 0.0).count() as f64 / N as f64;
    let expected_negative = standard_normal_cdf_approx(-330.0 / 200.0);
    println!("Keep: mean range {mean:.2} m, negative share {negative:.4} (expected {expected_negative:.4})");
    // 5 standard errors: 200/sqrt(N) = 0.63 m; sqrt(p(1-p)/N) = 6.9e-4.
    assert!((mean - 330.0).abs() < 5.0 * 200.0 / (N as f64).sqrt(), "mean {mean}");
    let se = (expected_negative * (1.0 - expected_negative) / N as f64).sqrt();
    assert!(
        (negative - expected_negative).abs() < 5.0 * se,
        "negative share {negative}"
    );

    // One deterministic reading: 330 - 2 * 200 = -70 m, inverted behind the robot.
    let robot = Vector2::new(10.0, 20.0);
    let z = sensor::simulate(
        SensorModel::RangeBearing,
        &PAPER,
        NegativeRange::Keep,
        robot,
        robot + Vector2::new(330.0, 0.0),
        [-2.0, 0.0],
    );
    assert_eq!(z.range, Some(-70.0));
    let p = sensor::invert(robot, &z).unwrap();
    assert!((p - (robot + Vector2::new(-70.0, 0.0))).norm() < 1e-9);
}

/// Erratum 10, `Clamp`: no negative reading, and the mean moves up to the mean of a
/// zero-clamped normal, mu Phi(mu/sigma) + sigma phi(mu/sigma) = 334.2 m.
#[test]
fn clamp_reports_zero_and_biases_upwards() {
    const N: usize = 100_000;
    let ranges: Vec<f64> = simulated_ranges(NegativeRange::Clamp, N, 12)
        .into_iter()
        .map(|r| r.unwrap())
        .collect();
    assert!(ranges.iter().all(|r| *r >= 0.0));
    let mean = ranges.iter().sum::<f64>() / N as f64;
    let (mu, sigma) = (330.0_f64, 200.0_f64);
    let a = mu / sigma;
    let expected = mu * standard_normal_cdf_approx(a) + sigma * (-0.5 * a * a).exp() / (2.0 * PI).sqrt();
    println!(
        "Clamp: mean range {mean:.2} m (expected {expected:.2} m, bias {:.2} m)",
        expected - mu
    );
    assert!((mean - expected).abs() < 5.0 * sigma / (N as f64).sqrt(), "mean {mean}");
    assert!(mean > mu + 2.0, "clamping must bias the range upwards");
    let z = sensor::simulate(
        SensorModel::RangeBearing,
        &PAPER,
        NegativeRange::Clamp,
        Vector2::zeros(),
        Vector2::new(330.0, 0.0),
        [-2.0, 0.0],
    );
    assert_eq!(z.range, Some(0.0));
}

/// Erratum 10, `DropRange`: a negative reading leaves a bearing-only measurement, which the
/// EKF contribution treats exactly as a bearing-only sensor; a range-only sensor gives an
/// empty measurement and zero information.
#[test]
fn drop_range_yields_bearing_only_measurement() {
    let robot = Vector2::zeros();
    let target = Vector2::new(330.0, 0.0);
    let z = sensor::simulate(
        SensorModel::RangeBearing,
        &PAPER,
        NegativeRange::DropRange,
        robot,
        target,
        [-2.0, 0.5],
    );
    assert_eq!(z.range, None);
    let b = z.bearing.unwrap();
    assert!((b - 0.5 * PAPER.sigma_bearing).abs() < 1e-15);
    let kept = sensor::simulate(
        SensorModel::RangeBearing,
        &PAPER,
        NegativeRange::DropRange,
        robot,
        target,
        [-1.0, 0.5],
    );
    assert_eq!(kept.range, Some(130.0));

    let x_pred = Vector2::new(300.0, 20.0);
    let from_dropped = contribution_ekf(SensorModel::RangeBearing, &PAPER, robot, &z, x_pred).unwrap();
    let bearing_only = contribution_ekf(SensorModel::Bearing, &PAPER, robot, &z, x_pred).unwrap();
    assert_eq!(from_dropped, bearing_only);
    assert!(from_dropped.I().determinant().abs() < 1e-12 * from_dropped.I().amax().powi(2));

    let empty = sensor::simulate(
        SensorModel::Range,
        &PAPER,
        NegativeRange::DropRange,
        robot,
        target,
        [-2.0, 0.0],
    );
    assert_eq!(empty, Measurement::EMPTY);
    assert_eq!(
        contribution_ekf(SensorModel::Range, &PAPER, robot, &empty, x_pred).unwrap(),
        Contribution::zero()
    );

    // The share of dropped readings is the negative share of Keep, about 5 %.
    let dropped = simulated_ranges(NegativeRange::DropRange, 20_000, 13)
        .iter()
        .filter(|r| r.is_none())
        .count();
    assert!((800..1200).contains(&dropped), "{dropped} of 20000 dropped");
}

/// The bearing is wrapped into [0, 2pi), and both draws are consumed by position whatever the
/// model (draws[1] is always the bearing).
#[test]
fn simulate_wraps_bearing_and_keeps_draw_positions() {
    let robot = Vector2::zeros();
    let target = Vector2::new(500.0, 0.0);
    let z = sensor::simulate(
        SensorModel::Bearing,
        &PAPER,
        NegativeRange::Keep,
        robot,
        target,
        [3.0, -1.0],
    );
    assert_eq!(z.range, None);
    let b = z.bearing.unwrap();
    assert!((0.0..2.0 * PI).contains(&b));
    assert!((b - (2.0 * PI - PAPER.sigma_bearing)).abs() < 1e-12);
    let z = sensor::simulate(
        SensorModel::Range,
        &PAPER,
        NegativeRange::Keep,
        robot,
        target,
        [1.0, 7.0],
    );
    assert_eq!(
        z,
        Measurement {
            range: Some(700.0),
            bearing: None
        }
    );
}
