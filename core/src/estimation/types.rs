//! The two value types of the estimator: a state estimate in covariance form ([`Gaussian`]) and
//! one measurement's information about the target position ([`Contribution`]).
#![allow(non_snake_case)]

use nalgebra::{Cholesky, Matrix2, Matrix4, Vector2, Vector4};

use super::{EstimationError, all_finite, check_symmetric, eig2_sym, symmetrize};

/// Relative symmetry tolerance of the constructors: `max |A - A^T| <= SYMMETRY_TOL * max |A|`.
///
/// Loose enough for matrices that crossed a wire or a text file, tight enough that a transposed
/// or half-filled matrix is caught. Accepted matrices are symmetrised exactly.
pub const SYMMETRY_TOL: f64 = 1e-9;

/// Relative PSD tolerance of [`Contribution::new`]: the smallest eigenvalue must be at least
/// `-PSD_TOL` times the largest. A rank-one information `H^T R^-1 H` computes with a smallest
/// eigenvalue of order `1e-16` times the largest, of either sign.
pub const PSD_TOL: f64 = 1e-10;

/// A Gaussian estimate of the target state `[x, y, vx, vy]` (Section IV: the estimate
/// `x_bar_t` and its error covariance P).
///
/// Invariant: the mean is finite, the covariance finite, exactly symmetric and positive definite
/// (its Cholesky factorisation exists). Only [`Gaussian::new`] builds one.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Gaussian {
    mean: Vector4<f64>,
    cov: Matrix4<f64>,
}

impl Gaussian {
    /// Builds an estimate after checking that `mean` and `cov` are finite, that `cov` is
    /// symmetric to the relative tolerance [`SYMMETRY_TOL`] (it is then stored exactly
    /// symmetrised) and positive definite (Cholesky).
    ///
    /// # Errors
    /// [`EstimationError::NonFinite`], [`EstimationError::NotSymmetric`],
    /// [`EstimationError::NotPositiveDefinite`].
    pub fn new(mean: Vector4<f64>, cov: Matrix4<f64>) -> Result<Self, EstimationError> {
        if !all_finite(&mean) {
            return Err(EstimationError::NonFinite { what: "state mean" });
        }
        check_symmetric(&cov, "state covariance")?;
        let cov = symmetrize(&cov);
        // Finite and exactly symmetric now: factorise directly.
        if Cholesky::new(cov).is_none() {
            return Err(EstimationError::NotPositiveDefinite {
                what: "state covariance",
            });
        }
        Ok(Gaussian { mean, cov })
    }

    /// The state mean `[x, y, vx, vy]`.
    pub fn mean(&self) -> Vector4<f64> {
        self.mean
    }

    /// The 4x4 error covariance P.
    pub fn cov(&self) -> Matrix4<f64> {
        self.cov
    }

    /// The position part `[x, y]` of the mean.
    pub fn position(&self) -> Vector2<f64> {
        self.mean.fixed_rows::<2>(0).into_owned()
    }

    /// The velocity part `[vx, vy]` of the mean.
    pub fn velocity(&self) -> Vector2<f64> {
        self.mean.fixed_rows::<2>(2).into_owned()
    }

    /// The position covariance `P_p = P(1:2, 1:2)` of eq. (20), the input of the ellipse.
    pub fn position_cov(&self) -> Matrix2<f64> {
        self.cov.fixed_view::<2, 2>(0, 0).into_owned()
    }

    /// The velocity covariance `P(3:4, 3:4)`.
    pub fn velocity_cov(&self) -> Matrix2<f64> {
        self.cov.fixed_view::<2, 2>(2, 2).into_owned()
    }
}

/// One measurement's information about the target **position**, in information form:
/// `I = H^T R^-1 H` and `i = H^T R^-1 (z - h(x0) + H x0)` for a linearisation at `x0`.
///
/// For an exactly linear position measurement `z = p + v`, `v ~ N(0, R)`, this is
/// `(R^-1 z, R^-1)`. For the paper's two-step form it is `(P^-1 p_hat, P^-1)` with `p_hat` from
/// eq. (23) and `P` from eq. (24). Information from independent measurements adds, which is
/// eqs. (25)-(26) generalised from two robots to N ([`Contribution::sum`]).
///
/// Invariant: `i` and `I` finite, `I` exactly symmetric and positive semidefinite (smallest
/// eigenvalue at least `-PSD_TOL` times the largest). `I` may be singular: a bearing-only or
/// range-only measurement informs one direction only.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Contribution {
    i: Vector2<f64>,
    I: Matrix2<f64>,
}

/// Whether the symmetric `I` is positive definite by a margin that rounding cannot erase: a
/// positive diagonal and a determinant above `1e-12` of the diagonal's product. Its smaller
/// eigenvalue is then positive in exact arithmetic, and computed within a few ulps of the
/// larger one, far above `-PSD_TOL` times it, so [`Contribution::new`] would accept it anyway.
/// Every agent checks every peer's information each step; this skips the eigenvalues (a
/// `hypot`) for the usual full-rank range-bearing information. Rank-one information (range or
/// bearing only) and anything doubtful take the eigenvalue test.
fn clearly_positive_definite(I: &Matrix2<f64>) -> bool {
    let (a, b, d) = (I[(0, 0)], I[(0, 1)], I[(1, 1)]);
    a > 0.0 && d > 0.0 && a * d - b * b > 1e-12 * (a * d)
}

impl Contribution {
    /// Builds a contribution after checking that `i` and `I` are finite, `I` symmetric
    /// ([`SYMMETRY_TOL`], then stored exactly symmetrised) and positive semidefinite
    /// ([`PSD_TOL`]). This is the check a receiver applies to a peer's message.
    ///
    /// # Errors
    /// [`EstimationError::NonFinite`], [`EstimationError::NotSymmetric`],
    /// [`EstimationError::NotPositiveSemidefinite`].
    pub fn new(i: Vector2<f64>, I: Matrix2<f64>) -> Result<Self, EstimationError> {
        if !all_finite(&i) {
            return Err(EstimationError::NonFinite {
                what: "information vector",
            });
        }
        check_symmetric(&I, "information matrix")?;
        let I = symmetrize(&I);
        if !clearly_positive_definite(&I) {
            let (lo, hi) = eig2_sym(&I);
            // Eigenvalues that overflow (entries near `f64::MAX`) refuse too.
            if !(lo.is_finite() && hi.is_finite()) || lo < -PSD_TOL * hi.abs() {
                return Err(EstimationError::NotPositiveSemidefinite {
                    what: "information matrix",
                    min_eigenvalue: lo,
                });
            }
        }
        Ok(Contribution { i, I })
    }

    /// No information: the identity of [`Contribution::sum`] (an empty measurement, e.g. a
    /// range-only sensor whose range was dropped, erratum 10).
    pub fn zero() -> Self {
        Contribution {
            i: Vector2::zeros(),
            I: Matrix2::zeros(),
        }
    }

    /// The contribution of a linear position measurement `z = p + v`, `v ~ N(0, R)`:
    /// `(R^-1 z, R^-1)`. Used for a fused fix fed to the filter as a measurement (Section V,
    /// "z_k = p_k with R_k = P_k") and in the equivalence tests with [`super::kalman_update`].
    ///
    /// # Errors
    /// [`EstimationError::NonFinite`], [`EstimationError::NotSymmetric`],
    /// [`EstimationError::NotPositiveDefinite`] or [`EstimationError::Singular`] for `R`.
    pub fn from_position(z: Vector2<f64>, R: &Matrix2<f64>) -> Result<Self, EstimationError> {
        if !all_finite(&z) {
            return Err(EstimationError::NonFinite {
                what: "position measurement",
            });
        }
        check_symmetric(R, "measurement covariance")?;
        let I = super::spd_inverse(R, "measurement covariance")?;
        Contribution::new(I * z, I)
    }

    /// The information vector `i = H^T R^-1 (z - h(x0) + H x0)`.
    pub fn i(&self) -> Vector2<f64> {
        self.i
    }

    /// The information matrix `I = H^T R^-1 H`.
    pub fn I(&self) -> Matrix2<f64> {
        self.I
    }

    /// Sum of independent contributions: eqs. (25)-(26) in information form, generalised to N
    /// robots (the fix of eq. 25 is `I_sum^-1 i_sum`, its covariance eq. 26 `I_sum^-1`, see
    /// [`super::fuse_fix`]).
    ///
    /// The sum is taken in slice order. Floating-point addition is not associative, so callers
    /// that must agree bit for bit (every agent holding the same estimate, replayable runs)
    /// sort the parts by sender id first; other orders agree to rounding (about `1e-16`
    /// relative). A sum of PSD matrices is PSD, so the invariant holds without a check; an
    /// overflow to infinity (impossible for physical magnitudes) is caught by the filter's
    /// update.
    pub fn sum(parts: &[Contribution]) -> Contribution {
        parts.iter().fold(Contribution::zero(), |acc, c| Contribution {
            i: acc.i + c.i,
            I: acc.I + c.I,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Regression (found by `agents/tests/fuzz.rs`, `info_any_fields`): an information matrix
    /// with an entry above `f64::MAX / 2` passed the checks and was stored symmetrised as
    /// infinity (`(A + A^T) / 2` overflows), so a peer's message put an infinite contribution
    /// into the fusion. Without halving before the sum the stored matrix is infinite.
    #[test]
    fn a_huge_but_finite_information_matrix_stays_finite() {
        let I = Matrix2::new(f64::MAX, 0.0, 2.2e-308, 0.0);
        let c = Contribution::new(Vector2::zeros(), I).unwrap();
        assert!(c.I().iter().all(|v| v.is_finite()), "{:?}", c.I());
        assert_eq!(c.I()[(0, 0)], f64::MAX);
        let g = Gaussian::new(Vector4::zeros(), Matrix4::identity() * f64::MAX);
        assert!(g.is_err() || g.unwrap().cov().iter().all(|v| v.is_finite()));
    }

    /// Regression (found by `agents/tests/fuzz.rs`, `info_any_fields`): an indefinite
    /// information matrix whose eigenvalues overflowed passed the PSD check (`-inf < -inf` and
    /// NaN comparisons are false), so a peer could send negative information. Without the
    /// overflow-free eigenvalues and the refusal of non-finite ones this matrix is accepted.
    #[test]
    fn an_indefinite_information_matrix_whose_eigenvalues_overflow_is_refused() {
        let I = Matrix2::new(0.0, -f64::MAX, -f64::MAX, -1.26e-74);
        assert!(matches!(
            Contribution::new(Vector2::zeros(), I),
            Err(EstimationError::NotPositiveSemidefinite { .. })
        ));
    }

    /// The eigenvalue test alone, the definition the shortcut must agree with.
    fn psd_by_eigenvalues(I: &Matrix2<f64>) -> bool {
        let (lo, hi) = eig2_sym(I);
        lo >= -PSD_TOL * hi.abs()
    }

    proptest::proptest! {
        #[test]
        fn the_positive_definite_shortcut_never_overrides_the_eigenvalue_test(
            a in -1e3f64..1e6, d in -1e3f64..1e6, r in -1.1f64..1.1, exp in -500i32..500,
        ) {
            // Off-diagonal as a fraction of the geometric mean of the diagonal: near-singular
            // and indefinite matrices around |r| = 1 as well as clearly definite ones.
            let scale = 2f64.powi(exp);
            let (a, d) = (a * scale, d * scale);
            let b = r * a.abs().sqrt() * d.abs().sqrt();
            let I = Matrix2::new(a, b, b, d);
            if clearly_positive_definite(&I) {
                proptest::prop_assert!(psd_by_eigenvalues(&I), "{I:?}");
            }
            proptest::prop_assert_eq!(Contribution::new(Vector2::zeros(), I).is_ok(), psd_by_eigenvalues(&I));
        }
    }

    #[test]
    fn gaussian_checks_and_symmetrises() {
        let mut P = Matrix4::identity();
        P[(0, 1)] = 1e-12;
        let g = Gaussian::new(Vector4::new(1.0, 2.0, 3.0, 4.0), P).unwrap();
        assert_eq!(g.cov()[(0, 1)], g.cov()[(1, 0)]);
        assert_eq!(g.cov()[(0, 1)], 0.5e-12);
        assert_eq!(g.position(), Vector2::new(1.0, 2.0));
        assert_eq!(g.velocity(), Vector2::new(3.0, 4.0));
        assert!((g.position_cov() - Matrix2::identity()).amax() < 1e-12);
        let mut bad = Matrix4::identity();
        bad[(3, 3)] = -1.0;
        assert!(matches!(
            Gaussian::new(Vector4::zeros(), bad),
            Err(EstimationError::NotPositiveDefinite { .. })
        ));
        assert!(matches!(
            Gaussian::new(Vector4::new(f64::NAN, 0.0, 0.0, 0.0), Matrix4::identity()),
            Err(EstimationError::NonFinite { .. })
        ));
        let mut asym = Matrix4::identity();
        asym[(0, 1)] = 0.1;
        assert!(matches!(
            Gaussian::new(Vector4::zeros(), asym),
            Err(EstimationError::NotSymmetric { .. })
        ));
    }

    #[test]
    fn contribution_accepts_rank_one_rejects_negative() {
        let h = Vector2::new(0.6, 0.8);
        assert!(Contribution::new(h * 3.0, h * h.transpose()).is_ok());
        assert!(matches!(
            Contribution::new(Vector2::zeros(), Matrix2::new(1.0, 0.0, 0.0, -1e-3)),
            Err(EstimationError::NotPositiveSemidefinite { .. })
        ));
        let parts = [
            Contribution::new(Vector2::new(1.0, 2.0), Matrix2::identity()).unwrap(),
            Contribution::zero(),
            Contribution::new(Vector2::new(-1.0, 0.5), Matrix2::new(2.0, 1.0, 1.0, 2.0)).unwrap(),
        ];
        let s = Contribution::sum(&parts);
        assert_eq!(s.i(), Vector2::new(0.0, 2.5));
        assert_eq!(s.I(), Matrix2::new(3.0, 1.0, 1.0, 3.0));
        assert_eq!(Contribution::sum(&[]), Contribution::zero());
    }
}
