//! From raw measurements to contributions, the instantaneous fix of eqs. (25)-(26), the filter
//! initialisation, and covariance intersection for tracks of unknown correlation.
#![allow(non_snake_case)]

use nalgebra::{Matrix2, Matrix4, Vector2, Vector4};

use super::{
    Contribution, EstimationError, Gaussian, all_finite, check_symmetric, cholesky, eig2_sym, spd_inverse, symmetrize,
};
use crate::angle::wrap_pi;
use crate::sensor::{self, Measurement, SensorModel, SensorNoise};

/// Default standard deviation of the initial velocity, m/s (erratum 9: the paper gives no
/// initialisation). 20 m/s covers ground targets up to about 40 m/s at two sigma; the paper's
/// target moves at 10 m/s.
pub const DEFAULT_INIT_SIGMA_V: f64 = 20.0;

/// Rank tolerance of [`fuse_fix`]: the position counts as unobservable when the smallest
/// eigenvalue of the fused information is at most this times the largest. One bearing-only
/// measurement computes with a ratio near `1e-16`; two bearing-only robots whose lines of sight
/// differ by an angle `a` give about `a^2 / 4`, so the threshold sits at a few microradians.
pub const OBSERVABILITY_TOL: f64 = 1e-12;

/// Where the Jacobian of the two-step CRLB (eq. 24) is evaluated (erratum 11).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum CrlbPoint {
    /// At the filter's predicted target position (the default). The weight then does not depend
    /// on the current noise, and the fused track is consistent (NEES near its dof).
    #[default]
    Predicted,
    /// At the robot's own inverted estimate `p_hat` (eq. 23), the literal reading of the paper.
    /// The cross-range variance becomes `(r_meas sigma_theta)^2` while the cross-range error is
    /// about `r_true * bearing noise`: a short noisy range claims far too much confidence.
    /// Kept for comparison and for the first fix, when no prediction exists.
    OwnInverse,
    /// At the predicted position, with the exact second-order covariance of the inverted fix
    /// (converted measurements): cross-range variance `(r^2 + sigma_r^2) sigma_theta^2`. Not in
    /// the paper; consistent where the CRLB weight is over-confident (large sigma_r / r).
    Converted,
}

/// One raw measurement as an EKF contribution, linearised at the predicted target position
/// `x_pred`: `I = H^T R^-1 H`, `i = H^T R^-1 (z - h(x_pred) + H x_pred)`, with the rows of H
/// from [`sensor::jacobian_range`] and [`sensor::jacobian_bearing`] (eqs. 6, 24).
///
/// Serves all three sensor models: it uses the components that both `model` has and `z`
/// carries, so a range-bearing measurement whose range was dropped (erratum 10,
/// [`sensor::NegativeRange::DropRange`]) gives the bearing-only contribution, and an empty
/// measurement gives [`Contribution::zero`]. The bearing residual is wrapped to `[-pi, pi)`,
/// so a target near the 0 / 2pi cut is not seen as a full turn away.
///
/// # Errors
/// [`EstimationError::Sensor`] for invalid noise or `x_pred == robot`;
/// [`EstimationError::NonFinite`] for non-finite measurement values.
pub fn contribution_ekf(
    model: SensorModel,
    noise: &SensorNoise,
    robot: Vector2<f64>,
    z: &Measurement,
    x_pred: Vector2<f64>,
) -> Result<Contribution, EstimationError> {
    noise.validate(model)?;
    let predicted = sensor::h(SensorModel::RangeBearing, robot, x_pred);
    let mut I = Matrix2::zeros();
    let mut i = Vector2::zeros();
    if let (true, Some(r)) = (model.has_range(), z.range) {
        let H = sensor::jacobian_range(robot, x_pred)?;
        let w = 1.0 / (noise.sigma_range * noise.sigma_range);
        let residual = r - predicted.range.unwrap_or(0.0);
        // The linearised measurement z - h(x0) + H x0 is what a linear sensor would have read.
        let pseudo = residual + (H * x_pred)[0];
        I += H.transpose() * H * w;
        i += H.transpose() * (w * pseudo);
    }
    if let (true, Some(b)) = (model.has_bearing(), z.bearing) {
        let H = sensor::jacobian_bearing(robot, x_pred)?;
        let w = 1.0 / (noise.sigma_bearing * noise.sigma_bearing);
        let residual = wrap_pi(b - predicted.bearing.unwrap_or(0.0));
        let pseudo = residual + (H * x_pred)[0];
        I += H.transpose() * H * w;
        i += H.transpose() * (w * pseudo);
    }
    Contribution::new(i, I)
}

/// The paper's two-step contribution of one range-bearing measurement (Section V): the local
/// position estimate `p_hat = h^-1(z)` of eq. (23) weighted by the inverse of the CRLB of
/// eq. (24), `I = P^-1`, `i = P^-1 p_hat`, with the Jacobian evaluated at `x_pred` or at
/// `p_hat` as `at` says (erratum 11; default [`CrlbPoint::Predicted`]).
///
/// `P^-1` is taken directly as [`sensor::information`] (the same matrix, without an inversion).
/// A measurement without a range (dropped, erratum 10) cannot be inverted: callers then use
/// [`contribution_ekf`] for its bearing.
///
/// # Errors
/// [`EstimationError::Sensor`] with `MissingComponent` unless both components are present,
/// `Coincident` if the evaluation point is the robot (with `OwnInverse`, a measured range of
/// exactly zero), `InvalidNoise` for bad noise.
pub fn contribution_two_step(
    noise: &SensorNoise,
    robot: Vector2<f64>,
    z: &Measurement,
    x_pred: Vector2<f64>,
    at: CrlbPoint,
) -> Result<Contribution, EstimationError> {
    let p_hat = sensor::invert(robot, z)?;
    let I = match at {
        CrlbPoint::Predicted => sensor::information(SensorModel::RangeBearing, noise, robot, x_pred)?,
        CrlbPoint::OwnInverse => sensor::information(SensorModel::RangeBearing, noise, robot, p_hat)?,
        CrlbPoint::Converted => converted_information(noise, robot, x_pred)?,
    };
    Contribution::new(I * p_hat, I)
}

/// Information of an inverted range-bearing fix with its exact second-order covariance
/// (converted measurements): the fix `robot + r_m [cos b_m, sin b_m]` has cross-range error
/// `r_m e_b`, whose variance is `(r^2 + sigma_r^2) sigma_b^2`, not the CRLB's `r^2 sigma_b^2`.
/// With sigma_r = 200 m at r = 300 m the CRLB understates it by 44 %, which makes the paper's
/// two-step filter over-confident (position NEES about 4 instead of 2 when the filter's Q
/// matches the truth). Evaluated at the predicted position like [`CrlbPoint::Predicted`].
fn converted_information(
    noise: &SensorNoise,
    robot: Vector2<f64>,
    at: Vector2<f64>,
) -> Result<Matrix2<f64>, EstimationError> {
    let d = at - robot;
    let r2 = d.norm_squared();
    if r2 <= 0.0 || !r2.is_finite() {
        return Err(EstimationError::Sensor(sensor::SensorError::Coincident));
    }
    let u = d / r2.sqrt();
    let n = Vector2::new(-u.y, u.x);
    let (sr, sb) = (noise.sigma_range, noise.sigma_bearing);
    let cross = (r2 + sr * sr) * sb * sb;
    Ok(u * u.transpose() / (sr * sr) + n * n.transpose() / cross)
}

/// The instantaneous position fix of eqs. (25)-(26) from the summed contributions:
/// covariance `P_hat = I^-1` (eq. 26) and position `p_hat = P_hat i` (eq. 25). With the
/// two-step contributions of two robots this is exactly the paper's formula; with N robots and
/// EKF contributions it is its generalisation.
///
/// # Errors
/// [`EstimationError::Unobservable`] if the information is rank deficient
/// ([`OBSERVABILITY_TOL`]), e.g. a single bearing-only robot, or zero.
pub fn fuse_fix(total: &Contribution) -> Result<(Vector2<f64>, Matrix2<f64>), EstimationError> {
    let I = total.I();
    let (lo, hi) = eig2_sym(&I);
    if hi <= 0.0 || lo <= OBSERVABILITY_TOL * hi {
        return Err(EstimationError::Unobservable {
            what: "fused contributions",
        });
    }
    let chol = cholesky(&I, "fused information")?;
    let p = chol.solve(&total.i());
    let P = symmetrize(&chol.inverse());
    if all_finite(&p) && all_finite(&P) {
        Ok((p, P))
    } else {
        Err(EstimationError::NonFinite { what: "fused fix" })
    }
}

/// The first fused fix when no prediction exists yet (erratum 9: the paper gives no
/// initialisation), for a caller that holds all robots' raw measurements (the Monte Carlo
/// drivers, tests, a centralised estimator).
///
/// Pass 1 fuses the two-step contributions of the range-bearing measurements at their own
/// inversions ([`CrlbPoint::OwnInverse`], the only point available). That fix is a good
/// position but an over-confident covariance (erratum 11), which a filter initialised with it
/// carries for many steps: in a seeded test (two robots at 330 m, paper noise) it raises the
/// mean position NEES over the first 100 steps from about 2.3 to about 68. Pass 2 therefore
/// re-evaluates every measurement at the pass-1 fix, as [`CrlbPoint::Predicted`] would at a
/// prediction: two-step for range-bearing measurements, [`contribution_ekf`] for those that
/// carry one component (bearing-only sensors, dropped ranges), which thus help from the start.
///
/// Robots that exchange only contributions can do the same in two rounds (or accept the
/// over-confident start). Measurements are used in slice order (sort by robot id).
///
/// # Errors
/// [`EstimationError::Unobservable`] if no measurement carries both range and bearing or the
/// fused information is rank deficient; sensor errors (coincident robot and fix, bad noise).
pub fn first_fix(
    model: SensorModel,
    noise: &SensorNoise,
    observations: &[(Vector2<f64>, Measurement)],
) -> Result<(Vector2<f64>, Matrix2<f64>), EstimationError> {
    let mut pass1 = Vec::with_capacity(observations.len());
    for (robot, z) in observations {
        if z.range.is_some() && z.bearing.is_some() {
            // OwnInverse ignores the prediction argument; the robot stands in for it.
            pass1.push(contribution_two_step(noise, *robot, z, *robot, CrlbPoint::OwnInverse)?);
        }
    }
    if pass1.is_empty() {
        return Err(EstimationError::Unobservable {
            what: "first measurements (none carries range and bearing)",
        });
    }
    let (p1, _) = fuse_fix(&Contribution::sum(&pass1))?;
    let mut pass2 = Vec::with_capacity(observations.len());
    for (robot, z) in observations {
        let c = if z.range.is_some() && z.bearing.is_some() {
            contribution_two_step(noise, *robot, z, p1, CrlbPoint::Predicted)?
        } else {
            contribution_ekf(model, noise, *robot, z, p1)?
        };
        pass2.push(c);
    }
    fuse_fix(&Contribution::sum(&pass2))
}

/// Filter initialisation from the first fused fix (not in the paper, erratum 9): mean
/// `[p, 0, 0]`, covariance `blockdiag(P_p, sigma_v^2 I2)`. Position and velocity start
/// uncorrelated; a zero velocity with a standard deviation `sigma_v` (default
/// [`DEFAULT_INIT_SIGMA_V`]) is the uninformative choice for a target of unknown heading.
///
/// # Errors
/// [`EstimationError::InvalidParameter`] unless `sigma_v` is finite and positive; the errors of
/// [`Gaussian::new`] for a non-finite, asymmetric or indefinite `P_p`.
pub fn init_from_fix(p: Vector2<f64>, P_p: &Matrix2<f64>, sigma_v: f64) -> Result<Gaussian, EstimationError> {
    if !(sigma_v.is_finite() && sigma_v > 0.0) {
        return Err(EstimationError::InvalidParameter {
            name: "sigma_v",
            value: sigma_v,
        });
    }
    check_symmetric(P_p, "fix covariance")?;
    let mut P = Matrix4::zeros();
    P.fixed_view_mut::<2, 2>(0, 0).copy_from(P_p);
    P[(2, 2)] = sigma_v * sigma_v;
    P[(3, 3)] = sigma_v * sigma_v;
    Gaussian::new(Vector4::new(p.x, p.y, 0.0, 0.0), P)
}

/// Number of golden-section iterations of [`covariance_intersection`]: the bracket shrinks by
/// 0.618 per step, so 80 steps reach about 1e-17, below any meaningful change of omega. A
/// fixed count keeps the result bit-reproducible.
const CI_ITERATIONS: usize = 80;

/// Covariance intersection of two estimates whose cross-correlation is unknown (e.g. a peer's
/// track that already contains my own measurements):
/// `P^-1 = w A^-1 + (1 - w) B^-1`, `x = P (w A^-1 a + (1 - w) B^-1 b)`, with the weight
/// `w` in `[0, 1]` that minimises `det P`. Returns the fused estimate and `w` (the weight of
/// `a`).
///
/// The result is consistent for **any** correlation between the inputs' errors (if they are
/// consistent), and never more confident than naive fusion: `P^-1 <= A^-1 + B^-1`.
/// `-ln det(P^-1)` is strictly convex in `w` (log det is strictly concave on positive definite
/// matrices and `P^-1` is affine in `w`), so a golden-section search finds the unique minimiser;
/// the endpoints are compared explicitly. Identical inputs return `a` unchanged with `w = 0.5`
/// (any weight gives the same result). The mean is evaluated as `b + w P A^-1 (a - b)`, equal
/// to the formula above and free of cancellation.
///
/// # Errors
/// [`EstimationError::NotPositiveDefinite`] / [`EstimationError::Singular`] if a covariance
/// cannot be inverted; errors of [`Gaussian::new`] for the result.
pub fn covariance_intersection(a: &Gaussian, b: &Gaussian) -> Result<(Gaussian, f64), EstimationError> {
    if a == b {
        return Ok((*a, 0.5));
    }
    let Ya = spd_inverse(&a.cov(), "first track covariance")?;
    let Yb = spd_inverse(&b.cov(), "second track covariance")?;
    // Cost -ln det(w Ya + (1-w) Yb) = -2 sum ln diag(L); a convex combination of positive
    // definite matrices is positive definite, so the factorisation only fails on overflow.
    let cost = |w: f64| -> Result<f64, EstimationError> {
        let chol = cholesky(&(Ya * w + Yb * (1.0 - w)), "intersection information")?;
        Ok(-2.0 * chol.l_dirty().diagonal().iter().map(|d| d.ln()).sum::<f64>())
    };
    let inv_phi = (5.0_f64.sqrt() - 1.0) / 2.0;
    let (mut lo, mut hi) = (0.0_f64, 1.0_f64);
    let mut x1 = hi - inv_phi * (hi - lo);
    let mut x2 = lo + inv_phi * (hi - lo);
    let mut f1 = cost(x1)?;
    let mut f2 = cost(x2)?;
    for _ in 0..CI_ITERATIONS {
        if f1 <= f2 {
            hi = x2;
            x2 = x1;
            f2 = f1;
            x1 = hi - inv_phi * (hi - lo);
            f1 = cost(x1)?;
        } else {
            lo = x1;
            x1 = x2;
            f1 = f2;
            x2 = lo + inv_phi * (hi - lo);
            f2 = cost(x2)?;
        }
    }
    let mut w = 0.5 * (lo + hi);
    let mut best = cost(w)?;
    // The minimiser may sit on the boundary (one track dominates the other in every
    // direction); the bracket only approaches it, so compare the endpoints exactly.
    for end in [0.0, 1.0] {
        let f = cost(end)?;
        if f < best {
            best = f;
            w = end;
        }
    }
    let P = spd_inverse(&(Ya * w + Yb * (1.0 - w)), "intersection information")?;
    let mean = b.mean() + P * (Ya * (a.mean() - b.mean())) * w;
    Ok((Gaussian::new(mean, P)?, w))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    /// The converted covariance is the fix's real spread at short noisy ranges, where the CRLB
    /// is not: sample covariance of many inverted fixes (a deterministic low-discrepancy noise
    /// sequence through the exact inverse) against both.
    #[test]
    fn converted_covariance_matches_the_spread_of_inverted_fixes() {
        let noise = SensorNoise {
            sigma_range: 200.0,
            sigma_bearing: 5.0 * PI / 180.0,
        };
        let robot = Vector2::new(0.0, 0.0);
        let target = Vector2::new(300.0, 0.0);
        // Box-Muller over a 2-D Halton grid: deterministic, no RNG in the library's tests.
        let halton = |i: u64, b: u64| {
            let (mut f, mut r, mut i) = (1.0, 0.0, i);
            while i > 0 {
                f /= b as f64;
                r += f * (i % b) as f64;
                i /= b;
            }
            r
        };
        let n = 20_000u64;
        let mut cross = 0.0;
        for k in 1..=n {
            let (u1, u2) = (halton(k, 2), halton(k, 3));
            let g = (-2.0 * u1.ln()).sqrt();
            let (er, eb) = (g * (2.0 * PI * u2).cos(), g * (2.0 * PI * u2).sin());
            let z = Measurement {
                range: Some(300.0 + noise.sigma_range * er),
                bearing: Some(noise.sigma_bearing * eb),
            };
            let p = sensor::invert(robot, &z).unwrap();
            cross += (p.y - target.y).powi(2);
        }
        let cross = cross / n as f64;
        let crlb = (300.0 * noise.sigma_bearing).powi(2);
        let conv = (300.0f64.powi(2) + 200.0f64.powi(2)) * noise.sigma_bearing.powi(2);
        assert!(
            (cross / conv - 1.0).abs() < 0.05,
            "sample {cross:.1} vs converted {conv:.1}"
        );
        assert!(
            cross / crlb > 1.35,
            "the CRLB understates the spread: {cross:.1} vs {crlb:.1}"
        );
        let i = converted_information(&noise, robot, target).unwrap();
        assert!((i[(1, 1)] * conv - 1.0).abs() < 1e-12 && (i[(0, 0)] * 200.0f64.powi(2) - 1.0).abs() < 1e-12);
    }

    const NOISE: SensorNoise = SensorNoise {
        sigma_range: 20.0,
        sigma_bearing: PI / 180.0,
    };

    #[test]
    fn noiseless_ekf_contribution_is_consistent_with_truth() {
        // For z = h(x_pred) the linearised measurement is H x_pred, so I x_pred = i.
        let robot = Vector2::new(100.0, -200.0);
        let x = Vector2::new(-350.0, 420.0);
        let z = sensor::h(SensorModel::RangeBearing, robot, x);
        let c = contribution_ekf(SensorModel::RangeBearing, &NOISE, robot, &z, x).unwrap();
        assert!((c.I() * x - c.i()).amax() < 1e-9 * c.i().amax());
        let (p, _) = fuse_fix(&c).unwrap();
        assert!((p - x).amax() < 1e-6);
    }

    #[test]
    fn bearing_only_is_unobservable_alone() {
        let robot = Vector2::zeros();
        let x = Vector2::new(500.0, 10.0);
        let z = sensor::h(SensorModel::Bearing, robot, x);
        let c = contribution_ekf(SensorModel::Bearing, &NOISE, robot, &z, x).unwrap();
        assert_eq!(
            fuse_fix(&c),
            Err(EstimationError::Unobservable {
                what: "fused contributions"
            })
        );
        assert_eq!(
            fuse_fix(&Contribution::zero()),
            Err(EstimationError::Unobservable {
                what: "fused contributions"
            })
        );
    }

    #[test]
    fn bearing_residual_wraps_across_the_cut() {
        // Target just below the +x axis: predicted bearing near 2pi, measured just above 0.
        let robot = Vector2::zeros();
        let x_pred = Vector2::new(1000.0, -1.0);
        let z = Measurement {
            range: None,
            bearing: Some(0.001),
        };
        let c = contribution_ekf(SensorModel::Bearing, &NOISE, robot, &z, x_pred).unwrap();
        // Residual = 0.001 + 0.001 rad = 2 mrad, i.e. about 2 m cross-range at 1 km: the
        // information vector must stay of that order, not of 2pi * 1000 m.
        let H = sensor::jacobian_bearing(robot, x_pred).unwrap();
        let w = 1.0 / (NOISE.sigma_bearing * NOISE.sigma_bearing);
        let expected_residual = (c.i() - c.I() * x_pred).norm() / (H.norm() * w);
        assert!((expected_residual - 0.002).abs() < 1e-6, "{expected_residual}");
    }

    #[test]
    fn two_step_needs_both_components() {
        let z = Measurement {
            range: None,
            bearing: Some(0.3),
        };
        let r = contribution_two_step(
            &NOISE,
            Vector2::zeros(),
            &z,
            Vector2::new(1.0, 1.0),
            CrlbPoint::Predicted,
        );
        assert!(matches!(r, Err(EstimationError::Sensor(_))));
    }

    #[test]
    fn init_from_fix_blocks() {
        let P_p = Matrix2::new(400.0, 30.0, 30.0, 900.0);
        let g = init_from_fix(Vector2::new(5.0, 6.0), &P_p, DEFAULT_INIT_SIGMA_V).unwrap();
        assert_eq!(g.mean(), Vector4::new(5.0, 6.0, 0.0, 0.0));
        assert_eq!(g.position_cov(), P_p);
        assert_eq!(g.velocity_cov(), Matrix2::identity() * 400.0);
        assert_eq!(g.cov()[(0, 2)], 0.0);
        assert!(init_from_fix(Vector2::zeros(), &P_p, 0.0).is_err());
    }
}
