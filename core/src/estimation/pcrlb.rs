//! Posterior Cramer-Rao lower bound (PCRLB) of the target state for the CV model with the
//! robots' nonlinear range/bearing measurements: the recursion of Tichavsky, Muravchik and
//! Nehorai (IEEE Trans. Signal Processing 46(5), 1998) specialised to linear Gaussian dynamics
//! `x[k+1] = F x[k] + w`, `w ~ N(0, Q)`:
//!
//! `J[k+1] = (Q + F J[k]^-1 F^T)^-1 + E[H^T R^-1 H]`,
//!
//! the measurement term summed over the robots and evaluated at the true target position
//! (for one given truth trajectory this is the bound conditional on it; the expectation over
//! trajectories is the caller's average). The form with `(Q + F J^-1 F^T)^-1` needs no `Q^-1`,
//! so the rank-two Q of eq. (5) and `q = 0` are fine. With a constant measurement information
//! the recursion is exactly the Kalman filter's covariance recursion in information form,
//! which is how it is tested. The bound on the error covariance is `J^-1` ([`pcrlb_bound`]).
#![allow(non_snake_case)]

use nalgebra::{Matrix2, Matrix4, Vector2};

use super::{Contribution, CvModel, EstimationError, check_symmetric, embed_matrix, spd_inverse, symmetrize};
use crate::sensor::{self, SensorModel, SensorNoise};

/// Initial Fisher information `J0 = P0^-1` of the prior.
///
/// # Errors
/// [`EstimationError::NonFinite`], [`EstimationError::NotSymmetric`],
/// [`EstimationError::NotPositiveDefinite`] or [`EstimationError::Singular`] for `P0`.
pub fn pcrlb_init(P0: &Matrix4<f64>) -> Result<Matrix4<f64>, EstimationError> {
    check_symmetric(P0, "initial covariance")?;
    spd_inverse(P0, "initial covariance")
}

/// One step of the PCRLB recursion: `J' = (Q + F J^-1 F^T)^-1 + [I_meas 0; 0 0]`, where
/// `I_meas` is the measurement information about the position at the **true** target position
/// of step k+1, summed over the robots ([`measurement_information`]).
///
/// # Errors
/// [`EstimationError::NotPositiveDefinite`] / [`EstimationError::Singular`] if J or the
/// predicted covariance cannot be inverted; [`EstimationError::NotPositiveSemidefinite`],
/// [`EstimationError::NotSymmetric`] or [`EstimationError::NonFinite`] for `I_meas`.
pub fn pcrlb_step(J: &Matrix4<f64>, model: &CvModel, I_meas: &Matrix2<f64>) -> Result<Matrix4<f64>, EstimationError> {
    // Reuse the contribution checks (finite, symmetric, PSD) for the measurement information.
    let I_meas = Contribution::new(Vector2::zeros(), *I_meas)?.I();
    check_symmetric(J, "Fisher information")?;
    let P = spd_inverse(J, "Fisher information")?;
    let F = model.F();
    let P_pred = symmetrize(&(F * P * F.transpose() + model.Q()));
    let J_pred = spd_inverse(&P_pred, "predicted bound covariance")?;
    Ok(symmetrize(&(J_pred + embed_matrix(&I_meas))))
}

/// The bound itself: every unbiased estimator's error covariance is at least `J^-1`.
///
/// # Errors
/// [`EstimationError::NotPositiveDefinite`] / [`EstimationError::Singular`] if J cannot be
/// inverted.
pub fn pcrlb_bound(J: &Matrix4<f64>) -> Result<Matrix4<f64>, EstimationError> {
    check_symmetric(J, "Fisher information")?;
    spd_inverse(J, "Fisher information")
}

/// Measurement information of all robots about the target position at `at`:
/// `sum_j H_j^T R^-1 H_j` ([`sensor::information`] per robot), summed in slice order (sort by
/// robot id for reproducible bits). The `I_meas` of [`pcrlb_step`] when `at` is the truth.
///
/// # Errors
/// [`EstimationError::Sensor`] if a robot sits on `at` or the noise is invalid.
pub fn measurement_information(
    model: SensorModel,
    noise: &SensorNoise,
    robots: &[Vector2<f64>],
    at: Vector2<f64>,
) -> Result<Matrix2<f64>, EstimationError> {
    let mut I = Matrix2::zeros();
    for robot in robots {
        I += sensor::information(model, noise, *robot, at)?;
    }
    Ok(I)
}
