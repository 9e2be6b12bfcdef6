//! Property tests of the filter algebra: information filter == Kalman filter, fusion independent
//! of the order of contributions, covariances symmetric positive definite through long random
//! predict/update sequences, covariance intersection conservative, PCRLB == Kalman covariance
//! for linear measurements.
#![allow(non_snake_case)]

use nalgebra::{Matrix2, Matrix4, SMatrix, Vector2, Vector4};
use proptest::prelude::*;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use standoff_core::estimation::{
    Contribution, CrlbPoint, CvModel, Gaussian, contribution_ekf, contribution_two_step, covariance_intersection,
    fuse_fix, information_update, init_from_fix, kalman_update, measurement_information, pcrlb_bound, pcrlb_init,
    pcrlb_step, predict,
};
use standoff_core::sensor::{self, NegativeRange, SensorModel, SensorNoise};

/// A covariance `D (B B^T + c I) D` with D scaling position (m) and velocity (m/s) separately,
/// like a tracking covariance. The condition number stays below about 2e6, so the information
/// form (two inversions) agrees with the covariance form to ~eps * cond, well inside 1e-9.
fn spd4() -> impl Strategy<Value = Matrix4<f64>> {
    (
        prop::array::uniform16(-1.0..1.0f64),
        0.1..1.0f64,
        1.0..50.0f64,
        0.5..10.0f64,
    )
        .prop_map(|(b, c, sp, sv)| {
            let B = Matrix4::from_row_slice(&b);
            let D = Matrix4::from_diagonal(&Vector4::new(sp, sp, sv, sv));
            let M = D * (B * B.transpose() + Matrix4::identity() * c) * D;
            (M + M.transpose()) * 0.5
        })
}

/// A measurement covariance from a Cholesky factor with std between 0.5 and 50 m.
fn spd2() -> impl Strategy<Value = Matrix2<f64>> {
    (0.5..50.0f64, -30.0..30.0f64, 0.5..50.0f64).prop_map(|(a, b, d)| {
        let L = Matrix2::new(a, 0.0, b, d);
        L * L.transpose()
    })
}

fn vec4(scale: f64) -> impl Strategy<Value = Vector4<f64>> {
    prop::array::uniform4(-1.0..1.0f64).prop_map(move |v| Vector4::from_row_slice(&v) * scale)
}

/// `|a - b|max <= tol * max(|a|max, floor)`.
fn close<const R: usize, const C: usize>(a: &SMatrix<f64, R, C>, b: &SMatrix<f64, R, C>, tol: f64, floor: f64) -> bool {
    (a - b).amax() <= tol * a.amax().max(floor)
}

fn min_eigenvalue4(M: &Matrix4<f64>) -> f64 {
    M.symmetric_eigen().eigenvalues.min()
}

proptest! {
    /// The information update with `(R^-1 z, R^-1)` is the Kalman update with (z, R): same mean
    /// and covariance to 1e-9 relative (mean relative to the prior's position scale).
    #[test]
    fn information_update_equals_kalman_update(
        P in spd4(), x in vec4(5000.0), dz in prop::array::uniform2(-100.0..100.0f64), R in spd2(),
    ) {
        let prior = Gaussian::new(x, P).unwrap();
        let z = prior.position() + Vector2::new(dz[0], dz[1]);
        let kf = kalman_update(&prior, z, &R).unwrap();
        let c = Contribution::from_position(z, &R).unwrap();
        let inf = information_update(&prior, &c).unwrap();
        let scale = prior.mean().amax().max(P.amax().sqrt());
        prop_assert!((kf.mean() - inf.mean()).amax() <= 1e-9 * scale,
            "mean {} vs {}", kf.mean(), inf.mean());
        prop_assert!(close(&kf.cov(), &inf.cov(), 1e-9, 0.0), "cov {} vs {}", kf.cov(), inf.cov());
        // The update can only reduce uncertainty.
        prop_assert!(min_eigenvalue4(&(P - kf.cov())) >= -1e-9 * P.amax());
    }

    /// Contributions add: the sum (and the filter update with it) does not depend on the order
    /// of the robots' messages beyond rounding.
    #[test]
    fn fusion_is_independent_of_order(
        seed in any::<u64>(), n in 2usize..12, rotate in 0usize..12,
        P in spd4(),
    ) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let noise = SensorNoise::from_degrees(50.0, 3.0);
        let target = Vector2::new(120.0, -340.0);
        let x_pred = target + Vector2::new(15.0, -8.0);
        let parts: Vec<Contribution> = (0..n)
            .map(|k| {
                let angle = rng.random_range(0.0..std::f64::consts::TAU);
                let dist = rng.random_range(100.0..3000.0);
                let robot = target + dist * Vector2::new(angle.cos(), angle.sin());
                let model = [SensorModel::RangeBearing, SensorModel::Bearing, SensorModel::Range][k % 3];
                let draws = [rng.sample(StandardNormal), rng.sample(StandardNormal)];
                let z = sensor::simulate(model, &noise, NegativeRange::Keep, robot, target, draws);
                contribution_ekf(model, &noise, robot, &z, x_pred).unwrap()
            })
            .collect();
        let forward = Contribution::sum(&parts);
        let mut reversed = parts.clone();
        reversed.reverse();
        let mut rotated = parts.clone();
        rotated.rotate_left(rotate % n);
        let prior = Gaussian::new(Vector4::new(x_pred.x, x_pred.y, 3.0, -1.0), P).unwrap();
        let base = information_update(&prior, &forward).unwrap();
        for other in [Contribution::sum(&reversed), Contribution::sum(&rotated)] {
            prop_assert!(close(&forward.I(), &other.I(), 1e-12, 0.0));
            prop_assert!(close(&forward.i(), &other.i(), 1e-12, 0.0));
            let post = information_update(&prior, &other).unwrap();
            prop_assert!((base.mean() - post.mean()).amax() <= 1e-9 * base.mean().amax().max(1.0));
            prop_assert!(close(&base.cov(), &post.cov(), 1e-9, 0.0));
        }
    }

    /// With two robots the fused two-step fix is exactly eqs. (25)-(26).
    #[test]
    fn two_step_fix_equals_eqs_25_26(
        seed in any::<u64>(), a1 in 0.0..std::f64::consts::TAU, a2 in 0.0..std::f64::consts::TAU,
        d1 in 150.0..2000.0f64, d2 in 150.0..2000.0f64,
    ) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let noise = SensorNoise::from_degrees(200.0, 5.0);
        let target = Vector2::new(40.0, 10.0);
        let x_pred = Vector2::new(60.0, -5.0);
        let robots = [
            target + d1 * Vector2::new(a1.cos(), a1.sin()),
            target + d2 * Vector2::new(a2.cos(), a2.sin()),
        ];
        let mut p_hat = Vec::new();
        let mut P_i = Vec::new();
        let mut parts = Vec::new();
        for robot in robots {
            let draws = [rng.sample(StandardNormal), rng.sample(StandardNormal)];
            let z = sensor::simulate(SensorModel::RangeBearing, &noise, NegativeRange::Keep, robot, target, draws);
            p_hat.push(sensor::invert(robot, &z).unwrap());
            P_i.push(sensor::crlb(SensorModel::RangeBearing, &noise, robot, x_pred).unwrap());
            parts.push(contribution_two_step(&noise, robot, &z, x_pred, CrlbPoint::Predicted).unwrap());
        }
        let inv = |M: &Matrix2<f64>| M.try_inverse().unwrap();
        let P_fused = inv(&(inv(&P_i[0]) + inv(&P_i[1])));
        let p_fused = P_fused * (inv(&P_i[0]) * p_hat[0] + inv(&P_i[1]) * p_hat[1]);
        let (p, P) = fuse_fix(&Contribution::sum(&parts)).unwrap();
        prop_assert!((p - p_fused).amax() <= 1e-9 * p_fused.amax().max(P_fused.amax().sqrt()));
        prop_assert!(close(&P, &P_fused, 1e-9, 0.0));
    }

    /// Long random predict/update sequences (random sample times, process noise, robot counts,
    /// sensor models, Kalman and information updates, skipped updates) never fail and leave a
    /// covariance that is exactly symmetric with positive eigenvalues.
    #[test]
    fn covariance_stays_symmetric_positive_definite(seed in any::<u64>()) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut normal = move || -> f64 { rng.sample(StandardNormal) };
        let mut rng2 = ChaCha8Rng::seed_from_u64(seed ^ 0xA5A5);
        let noise = SensorNoise::from_degrees(rng2.random_range(1.0..300.0), rng2.random_range(0.1..10.0));
        let mut truth = Vector4::new(0.0, 0.0, 10.0, 0.0);
        let first = sensor::simulate(SensorModel::RangeBearing, &noise, NegativeRange::Keep,
            Vector2::new(2000.0, 0.0), truth.fixed_rows::<2>(0).into_owned(), [normal(), normal()]);
        let p0 = sensor::invert(Vector2::new(2000.0, 0.0), &first).unwrap();
        let P0 = sensor::crlb(SensorModel::RangeBearing, &noise, Vector2::new(2000.0, 0.0), p0).unwrap();
        let mut est = init_from_fix(p0, &P0, 20.0).unwrap();
        for step in 0..300 {
            let model = CvModel::new(rng2.random_range(0.1..5.0), rng2.random_range(1e-3..10.0)).unwrap();
            truth = model.propagate(&truth, [normal(), normal()]);
            est = predict(&est, &model).unwrap();
            let pos = truth.fixed_rows::<2>(0).into_owned();
            let x_pred = est.position();
            match rng2.random_range(0..10) {
                0 => {} // no measurement this step
                1 => {
                    // A fused fix through the Kalman form.
                    let R = Matrix2::new(400.0, 50.0, 50.0, 900.0);
                    let z = pos + Vector2::new(20.0 * normal(), 30.0 * normal());
                    est = kalman_update(&est, z, &R).unwrap();
                }
                _ => {
                    let robots = rng2.random_range(1..5);
                    let mut parts = Vec::new();
                    for k in 0..robots {
                        let angle = rng2.random_range(0.0..std::f64::consts::TAU);
                        let robot = pos + rng2.random_range(1000.0..3000.0) * Vector2::new(angle.cos(), angle.sin());
                        // Robot 0 always measures range and bearing so the track stays near the
                        // truth (otherwise the prediction may wander onto a robot).
                        let model = if k == 0 { SensorModel::RangeBearing }
                            else { [SensorModel::RangeBearing, SensorModel::Bearing, SensorModel::Range][rng2.random_range(0..3)] };
                        let z = sensor::simulate(model, &noise, NegativeRange::Keep, robot, pos, [normal(), normal()]);
                        parts.push(contribution_ekf(model, &noise, robot, &z, x_pred).unwrap());
                    }
                    est = information_update(&est, &Contribution::sum(&parts)).unwrap();
                }
            }
            let P = est.cov();
            prop_assert_eq!(P, P.transpose(), "step {}: not exactly symmetric", step);
            prop_assert!(min_eigenvalue4(&P) > 0.0, "step {}: eigenvalue {}", step, min_eigenvalue4(&P));
            prop_assert!(P.cholesky().is_some());
        }
    }

    /// Covariance intersection: weight in [0, 1], never more confident than naive fusion
    /// (`P_ci^-1 <= P_a^-1 + P_b^-1`), no larger determinant than either input, and consistent
    /// for an arbitrary cross-correlation `P_ab = P_a^1/2 C P_b^T/2`, `|C| <= 1`.
    #[test]
    fn covariance_intersection_is_conservative(
        Pa in spd4(), Pb in spd4(), xa in vec4(100.0), xb in vec4(100.0),
        c in prop::array::uniform16(-1.0..1.0f64), rho in -1.0..1.0f64,
    ) {
        let a = Gaussian::new(xa, Pa).unwrap();
        let b = Gaussian::new(xb, Pb).unwrap();
        let (ci, w) = covariance_intersection(&a, &b).unwrap();
        prop_assert!((0.0..=1.0).contains(&w));
        let inv = |M: &Matrix4<f64>| M.try_inverse().unwrap();
        let (Ya, Yb, Yci) = (inv(&Pa), inv(&Pb), inv(&ci.cov()));
        let gap = Ya + Yb - Yci;
        prop_assert!(min_eigenvalue4(&((gap + gap.transpose()) * 0.5)) >= -1e-9 * (Ya + Yb).amax());
        let det = ci.cov().determinant();
        prop_assert!(det <= Pa.determinant() * (1.0 + 1e-9) && det <= Pb.determinant() * (1.0 + 1e-9));

        // Any cross-correlation: scale a random C to spectral norm |rho| <= 1.
        let C = Matrix4::from_row_slice(&c);
        let norm = C.singular_values().max();
        let C = if norm > 0.0 { C * (rho / norm) } else { C };
        let Sa = Pa.cholesky().unwrap().l();
        let Sb = Pb.cholesky().unwrap().l();
        let Pab = Sa * C * Sb.transpose();
        let P = ci.cov();
        let K1 = P * Ya * w;
        let K2 = P * Yb * (1.0 - w);
        let actual = K1 * Pa * K1.transpose() + K1 * Pab * K2.transpose()
            + K2 * Pab.transpose() * K1.transpose() + K2 * Pb * K2.transpose();
        let margin = P - actual;
        prop_assert!(min_eigenvalue4(&((margin + margin.transpose()) * 0.5)) >= -1e-9 * P.amax(),
            "CI not consistent: min eigenvalue {}", min_eigenvalue4(&margin));
    }

    /// With a constant (linear) measurement information the PCRLB recursion reproduces the
    /// Kalman filter covariance step by step; the bound stays positive definite.
    #[test]
    fn pcrlb_equals_kalman_covariance_for_linear_measurements(
        P0 in spd4(), R in spd2(), ts in 0.1..5.0f64, q in 0.0..5.0f64,
    ) {
        let model = CvModel::new(ts, q).unwrap();
        let I_meas = R.try_inverse().unwrap();
        let mut J = pcrlb_init(&P0).unwrap();
        let mut est = Gaussian::new(Vector4::zeros(), P0).unwrap();
        for step in 0..60 {
            J = pcrlb_step(&J, &model, &I_meas).unwrap();
            // The KF covariance does not depend on the data; z = prediction for simplicity.
            est = predict(&est, &model).unwrap();
            est = kalman_update(&est, est.position(), &R).unwrap();
            let bound = pcrlb_bound(&J).unwrap();
            prop_assert!(close(&est.cov(), &bound, 1e-8, 0.0), "step {}: {} vs {}", step, est.cov(), bound);
            prop_assert!(min_eigenvalue4(&J) > 0.0);
        }
    }
}

#[test]
fn covariance_intersection_of_identical_tracks_is_identity() {
    let P = Matrix4::from_diagonal(&Vector4::new(400.0, 100.0, 4.0, 9.0));
    let a = Gaussian::new(Vector4::new(1.0, 2.0, 3.0, 4.0), P).unwrap();
    let (ci, w) = covariance_intersection(&a, &a).unwrap();
    assert_eq!(ci, a);
    assert_eq!(w, 0.5);
    // A copy that differs by one ulp goes through the search and still returns a.
    let mut P2 = P;
    P2[(0, 0)] = f64::from_bits(P[(0, 0)].to_bits() + 1);
    let b = Gaussian::new(a.mean(), P2).unwrap();
    let (ci, _) = covariance_intersection(&a, &b).unwrap();
    assert!(close(&ci.cov(), &P, 1e-12, 0.0));
    assert!((ci.mean() - a.mean()).amax() < 1e-12);
    // A track that is worse in every direction gets weight zero: CI returns the better one.
    let worse = Gaussian::new(Vector4::zeros(), P * 4.0).unwrap();
    let (ci, w) = covariance_intersection(&a, &worse).unwrap();
    assert_eq!(w, 1.0);
    assert!(close(&ci.cov(), &P, 1e-12, 0.0));
}

/// The PCRLB recursion for a target moving at 10 m/s (the paper's CV model with q = 1) seen by
/// two robots at 330 m, 90 degrees apart, the pair turning at 0.02 rad/s, with the paper's
/// noise (200 m, 5 deg), over 300 steps; `each` sees the information matrix and the bound after
/// every step. Returns the final bound.
fn pcrlb_two_robots_at_330_m(mut each: impl FnMut(usize, &Matrix4<f64>, &Matrix4<f64>)) -> Matrix4<f64> {
    let noise = SensorNoise::from_degrees(200.0, 5.0);
    let model = CvModel::new(1.0, 1.0).unwrap();
    let P0 = Matrix4::from_diagonal(&Vector4::new(1e4, 1e4, 400.0, 400.0));
    let mut J = pcrlb_init(&P0).unwrap();
    let mut truth = Vector4::new(0.0, 0.0, 10.0, 0.0);
    for k in 0..300 {
        truth = model.propagate(&truth, [0.0, 0.0]);
        let p = truth.fixed_rows::<2>(0).into_owned();
        let phase = 0.02 * k as f64;
        let robots = [
            p + 330.0 * Vector2::new(phase.cos(), phase.sin()),
            p + 330.0 * Vector2::new(-phase.sin(), phase.cos()),
        ];
        let I = measurement_information(SensorModel::RangeBearing, &noise, &robots, p).unwrap();
        J = pcrlb_step(&J, &model, &I).unwrap();
        each(k, &J, &pcrlb_bound(&J).unwrap());
    }
    pcrlb_bound(&J).unwrap()
}

/// The PCRLB of the nonlinear problem (information at the true positions of a moving target
/// seen by two robots) is positive definite at every step and, once measurements have arrived,
/// below the prior.
#[test]
fn pcrlb_positive_definite_for_moving_target() {
    let B = pcrlb_two_robots_at_330_m(|k, J, B| {
        assert!(min_eigenvalue4(J) > 0.0 && min_eigenvalue4(B) > 0.0, "step {k}");
        assert_eq!(*B, B.transpose());
    });
    let pos_rms = (B[(0, 0)] + B[(1, 1)]).sqrt();
    let vel_rms = (B[(2, 2)] + B[(3, 3)]).sqrt();
    assert!(pos_rms < 100.0 && vel_rms < 20.0);
}

/// The steady bound `docs/reproduction.md` and `docs/paper-errata.md` (erratum 13) cite: with
/// the paper's Q_t = 1 and noise, two robots at the standoff range cannot be beaten below
/// 19.4 m and 3.76 m/s (RMS), so the paper's "< 10 m, < 0.5 m/s" does not follow from its own
/// parameters. The recursion is deterministic; the tolerance is the documented rounding.
#[test]
fn steady_pcrlb_at_330_m_is_19_4_m_and_3_76_m_per_s() {
    let B = pcrlb_two_robots_at_330_m(|_, _, _| {});
    let pos_rms = (B[(0, 0)] + B[(1, 1)]).sqrt();
    let vel_rms = (B[(2, 2)] + B[(3, 3)]).sqrt();
    println!("steady PCRLB at 330 m, paper noise, q = 1: position {pos_rms:.2} m, velocity {vel_rms:.3} m/s");
    assert!(
        (pos_rms - 19.4).abs() <= 0.05,
        "position bound {pos_rms} m, documented 19.4 m"
    );
    assert!(
        (vel_rms - 3.76).abs() <= 0.005,
        "velocity bound {vel_rms} m/s, documented 3.76 m/s"
    );
}
