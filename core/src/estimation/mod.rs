//! Target state estimation: the constant-velocity target model (eq. 5), Kalman and information
//! filters, the fusion of N robots' measurements (eqs. 23-26 generalised from two robots to N),
//! covariance intersection, consistency tests (NEES, chi-square bands) and the posterior
//! Cramer-Rao bound (PCRLB).
//!
//! # Invariants
//! - State order `[x, y, vx, vy]` (erratum 5): `P(0..2, 0..2)` is the position block, and every
//!   measurement observes the position only, `H = [I2 0]` after linearisation.
//! - A [`Gaussian`] always has a finite mean and a finite, exactly symmetric, positive definite
//!   covariance; a [`Contribution`] always has finite, exactly symmetric, positive semidefinite
//!   information. Their fields are private and every function returns a new value; there is no
//!   way to build one that breaks these (the constructors check, the filters re-check).
//! - Numerical failure is a typed [`EstimationError`], never a panic and never a silent zero.
//!
//! # The fusion pipeline
//! Each robot turns its own raw measurement into a [`Contribution`] `(i, I)` about the target
//! position, either by linearising at the predicted position ([`contribution_ekf`], which also
//! serves the bearing-only and range-only sensors) or by the paper's two-step form
//! ([`contribution_two_step`]: invert, eq. 23, and weight by the CRLB, eq. 24). Contributions
//! add ([`Contribution::sum`], the information form of eqs. 25-26), so with full communication
//! every robot fuses the same sum and holds the centralised estimate. The sum enters the filter
//! with [`information_update`]; [`fuse_fix`] gives the paper's instantaneous fix itself.
//!
//! Erratum 11: the two-step CRLB must be evaluated at the filter's predicted target position
//! ([`CrlbPoint::Predicted`], the default). Evaluated at the robot's own inverted estimate (the
//! literal reading, [`CrlbPoint::OwnInverse`]) a short noisy range claims a tiny cross-range
//! variance, because the cross-range error scales with the **true** range, and the filter
//! becomes grossly over-confident.
//!
//! The filter's initialisation is not in the paper (erratum 9): [`init_from_fix`] takes the first
//! fused fix for the position and a zero velocity with [`DEFAULT_INIT_SIGMA_V`]. Erratum 11
//! matters there too: [`first_fix`] re-evaluates the first measurements at the own-inverse fix
//! so that the filter does not start over-confident.
//!
//! # What this module does not do
//! No data association, clutter or track management (one target, always detected); no random
//! number generation (truth noise enters as caller-supplied standard-normal draws in
//! [`CvModel::propagate`]); no IO. Summation order is the caller's: sort contributions by sender
//! id before [`Contribution::sum`] so that the floating-point result does not depend on arrival
//! order.
#![allow(non_snake_case)]

mod consistency;
mod filter;
mod fusion;
mod pcrlb;
mod types;

pub use consistency::{chi2_band, nees, nees_position, normal_quantile};
pub use filter::{CvModel, information_update, kalman_update, predict};
pub use fusion::{
    CrlbPoint, DEFAULT_INIT_SIGMA_V, OBSERVABILITY_TOL, contribution_ekf, contribution_two_step,
    covariance_intersection, first_fix, fuse_fix, init_from_fix,
};
pub use pcrlb::{measurement_information, pcrlb_bound, pcrlb_init, pcrlb_step};
pub use types::{Contribution, Gaussian, PSD_TOL, SYMMETRY_TOL};

use nalgebra::{Cholesky, Const, Matrix2, Matrix4, SMatrix, Vector2, Vector4};
use thiserror::Error;

use crate::sensor::SensorError;

/// Errors of the estimation functions. `what` names the matrix or quantity concerned.
#[derive(Clone, Copy, Debug, PartialEq, Error)]
pub enum EstimationError {
    /// A value is NaN or infinite.
    #[error("non-finite value in {what}")]
    NonFinite {
        /// Which quantity.
        what: &'static str,
    },
    /// A matrix that must be symmetric is not, beyond the relative tolerance [`SYMMETRY_TOL`].
    #[error("{what} is not symmetric (relative asymmetry {asymmetry:.3e})")]
    NotSymmetric {
        /// Which matrix.
        what: &'static str,
        /// `max |A - A^T| / max |A|`.
        asymmetry: f64,
    },
    /// A covariance or information matrix that must be positive definite is not (its
    /// Cholesky factorisation fails).
    #[error("{what} is not positive definite")]
    NotPositiveDefinite {
        /// Which matrix.
        what: &'static str,
    },
    /// An information matrix has an eigenvalue below `-PSD_TOL * largest eigenvalue`.
    #[error("{what} is not positive semidefinite (smallest eigenvalue {min_eigenvalue:e})")]
    NotPositiveSemidefinite {
        /// Which matrix.
        what: &'static str,
        /// Its smallest eigenvalue.
        min_eigenvalue: f64,
    },
    /// A positive definite matrix is too ill-conditioned to invert in double precision.
    #[error("{what} is numerically singular")]
    Singular {
        /// Which matrix.
        what: &'static str,
    },
    /// The fused information does not determine the position (rank deficient: one bearing-only
    /// or range-only measurement, or none).
    #[error("target position unobservable from {what} (information rank deficient)")]
    Unobservable {
        /// Which information.
        what: &'static str,
    },
    /// A scalar parameter is outside its domain.
    #[error("invalid parameter {name} = {value}")]
    InvalidParameter {
        /// Parameter name.
        name: &'static str,
        /// The offending value.
        value: f64,
    },
    /// A sensor function failed (coincident robot and target, missing component, bad noise).
    #[error(transparent)]
    Sensor(#[from] SensorError),
}

/// Whether every entry of a fixed-size matrix is finite.
fn all_finite<const R: usize, const C: usize>(m: &SMatrix<f64, R, C>) -> bool {
    m.iter().all(|v| v.is_finite())
}

/// `(A + A^T) / 2`. Used after every product that is symmetric in exact arithmetic, so the
/// rounding asymmetry cannot accumulate over a long run of predict/update cycles. Halved
/// before the sum, so entries above `f64::MAX / 2` (a forged message's) do not overflow to
/// infinity; halving is exact (subnormals aside), so for every other matrix the result is the
/// same bits.
fn symmetrize<const N: usize>(m: &SMatrix<f64, N, N>) -> SMatrix<f64, N, N> {
    m * 0.5 + m.transpose() * 0.5
}

/// Checks finiteness and symmetry (relative to the largest entry) of a square matrix.
fn check_symmetric<const N: usize>(m: &SMatrix<f64, N, N>, what: &'static str) -> Result<(), EstimationError> {
    if !all_finite(m) {
        return Err(EstimationError::NonFinite { what });
    }
    // One pass (this runs for every peer message): the largest entry and the largest
    // difference to the transpose, exactly as `m.amax()` and `(m - m^T).amax()` would.
    let mut scale = 0.0_f64;
    let mut skew = 0.0_f64;
    for r in 0..N {
        for c in 0..N {
            scale = scale.max(m[(r, c)].abs());
            if c > r {
                skew = skew.max((m[(r, c)] - m[(c, r)]).abs());
            }
        }
    }
    if scale == 0.0 {
        return Ok(());
    }
    let asymmetry = skew / scale;
    if asymmetry > SYMMETRY_TOL {
        return Err(EstimationError::NotSymmetric { what, asymmetry });
    }
    Ok(())
}

/// Cholesky factor of a symmetric positive definite matrix (its lower triangle is used after
/// symmetrising).
fn cholesky<const N: usize>(
    m: &SMatrix<f64, N, N>,
    what: &'static str,
) -> Result<Cholesky<f64, Const<N>>, EstimationError> {
    if !all_finite(m) {
        return Err(EstimationError::NonFinite { what });
    }
    Cholesky::new(symmetrize(m)).ok_or(EstimationError::NotPositiveDefinite { what })
}

/// Inverse of a symmetric positive definite matrix through its Cholesky factor, symmetrised.
///
/// The ratio of the smallest to the largest squared diagonal entry of the factor bounds the
/// reciprocal condition number from above; below machine epsilon the inverse carries no
/// correct digit, so it is reported as [`EstimationError::Singular`] rather than returned.
fn spd_inverse<const N: usize>(
    m: &SMatrix<f64, N, N>,
    what: &'static str,
) -> Result<SMatrix<f64, N, N>, EstimationError> {
    let chol = cholesky(m, what)?;
    let diag = chol.l_dirty().diagonal();
    let (lo, hi) = (diag.min(), diag.max());
    if (lo / hi).powi(2) < f64::EPSILON {
        return Err(EstimationError::Singular { what });
    }
    let inv = symmetrize(&chol.inverse());
    if all_finite(&inv) {
        Ok(inv)
    } else {
        Err(EstimationError::Singular { what })
    }
}

/// Embeds a position-block matrix into the 4x4 state space: `[A 0; 0 0]` (H^T A H, H = [I2 0]).
fn embed_matrix(A: &Matrix2<f64>) -> Matrix4<f64> {
    let mut M = Matrix4::zeros();
    M.fixed_view_mut::<2, 2>(0, 0).copy_from(A);
    M
}

/// Embeds a position vector into the state space: `[a; 0]` (H^T a).
fn embed_vector(a: &Vector2<f64>) -> Vector4<f64> {
    Vector4::new(a.x, a.y, 0.0, 0.0)
}

/// Eigenvalues `(min, max)` of a symmetric 2x2 matrix, closed form. The smaller one has an
/// absolute error of about `eps * max(|min|, |max|)`, which is all the PSD and rank tests need.
fn eig2_sym(m: &Matrix2<f64>) -> (f64, f64) {
    // Halved before the sums, so entries up to `f64::MAX` do not overflow here (halving is
    // exact: the same bits as halving the sums, subnormals aside).
    let mean = 0.5 * m[(0, 0)] + 0.5 * m[(1, 1)];
    let half_diff = 0.5 * m[(0, 0)] - 0.5 * m[(1, 1)];
    let radius = half_diff.hypot(0.5 * m[(0, 1)] + 0.5 * m[(1, 0)]);
    (mean - radius, mean + radius)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eig2_matches_known_values() {
        let (lo, hi) = eig2_sym(&Matrix2::new(2.0, 1.0, 1.0, 2.0));
        assert!((lo - 1.0).abs() < 1e-15 && (hi - 3.0).abs() < 1e-15);
    }

    #[test]
    fn spd_inverse_rejects_bad_matrices() {
        assert_eq!(
            spd_inverse(&Matrix2::new(1.0, 2.0, 2.0, 1.0), "m"),
            Err(EstimationError::NotPositiveDefinite { what: "m" })
        );
        assert_eq!(
            spd_inverse(&Matrix2::new(1.0, 0.0, 0.0, 1e-17), "m"),
            Err(EstimationError::Singular { what: "m" })
        );
        assert!(matches!(
            check_symmetric(&Matrix2::new(1.0, 0.5, 0.4, 1.0), "m"),
            Err(EstimationError::NotSymmetric { what: "m", .. })
        ));
    }
}
