//! The constant-velocity target model (eq. 5) and the filter steps: prediction, the Kalman update
//! with a position measurement (Section V: "a standard Kalman filter") and the equivalent
//! information update that takes the sum of the robots' contributions.
#![allow(non_snake_case)]

use nalgebra::{Matrix2, Matrix4, Matrix4x2, Vector2, Vector4};

use super::{
    Contribution, EstimationError, Gaussian, all_finite, check_symmetric, cholesky, embed_matrix, embed_vector,
    spd_inverse, symmetrize,
};

/// The discrete constant-velocity target model of eq. (5), reordered to the state
/// `[x, y, vx, vy]` (erratum 5): `x[k+1] = F x[k] + G w[k]`, `E[w w^T] = Q_t = q I2`.
///
/// `q` is the white-acceleration intensity in (m/s^2)^2 (erratum 6; the paper's `Q_t = 1.0 I`).
/// This is the piecewise-constant acceleration model of the paper's G (acceleration constant
/// over a sample), not the continuous white-noise model: `Q = G Q_t G^T` is rank two.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CvModel {
    ts: f64,
    q: f64,
    F: Matrix4<f64>,
    G: Matrix4x2<f64>,
    Q: Matrix4<f64>,
}

impl CvModel {
    /// Builds F, G and `Q = G (q I2) G^T` of eq. (5) for sample time `ts` (s) and acceleration
    /// intensity `q` ((m/s^2)^2). `q = 0` (a deterministic target) is allowed.
    ///
    /// # Errors
    /// [`EstimationError::InvalidParameter`] unless `ts` is finite and positive and `q` finite
    /// and non-negative.
    pub fn new(ts: f64, q: f64) -> Result<Self, EstimationError> {
        if !(ts.is_finite() && ts > 0.0) {
            return Err(EstimationError::InvalidParameter { name: "ts", value: ts });
        }
        if !(q.is_finite() && q >= 0.0) {
            return Err(EstimationError::InvalidParameter { name: "q", value: q });
        }
        #[rustfmt::skip]
        let F = Matrix4::new(
            1.0, 0.0, ts,  0.0,
            0.0, 1.0, 0.0, ts,
            0.0, 0.0, 1.0, 0.0,
            0.0, 0.0, 0.0, 1.0,
        );
        let half = 0.5 * ts * ts;
        #[rustfmt::skip]
        let G = Matrix4x2::new(
            half, 0.0,
            0.0,  half,
            ts,   0.0,
            0.0,  ts,
        );
        let Q = symmetrize(&(G * G.transpose() * q));
        Ok(CvModel { ts, q, F, G, Q })
    }

    /// The sample time `T_s`, s.
    pub fn ts(&self) -> f64 {
        self.ts
    }

    /// The acceleration intensity q of `Q_t = q I2`, (m/s^2)^2.
    pub fn q(&self) -> f64 {
        self.q
    }

    /// The transition matrix F of eq. (5) in `[x, y, vx, vy]` order.
    pub fn F(&self) -> Matrix4<f64> {
        self.F
    }

    /// The noise gain G of eq. (5) in `[x, y, vx, vy]` order.
    pub fn G(&self) -> Matrix4x2<f64> {
        self.G
    }

    /// The process noise covariance `Q = G Q_t G^T`.
    pub fn Q(&self) -> Matrix4<f64> {
        self.Q
    }

    /// One step of the true target motion, eq. (5): `F x + G sqrt(q) w` with `w` the caller's
    /// two standard-normal draws (x then y acceleration). The world process uses this so that
    /// truth and filter share one model (`q_truth = q_filter` makes the filter consistent).
    pub fn propagate(&self, x: &Vector4<f64>, w: [f64; 2]) -> Vector4<f64> {
        self.F * x + self.G * (Vector2::new(w[0], w[1]) * self.q.sqrt())
    }
}

/// Prediction of the filter: `x' = F x`, `P' = F P F^T + Q` (eq. 5 propagated through the
/// moments), symmetrised.
///
/// # Errors
/// [`EstimationError::NonFinite`] or [`EstimationError::NotPositiveDefinite`] if the result
/// overflows or loses definiteness to rounding (neither happens for physical magnitudes: F is
/// invertible, so `F P F^T` is positive definite).
pub fn predict(prior: &Gaussian, model: &CvModel) -> Result<Gaussian, EstimationError> {
    let F = model.F();
    let P = symmetrize(&(F * prior.cov() * F.transpose() + model.Q()));
    Gaussian::new(F * prior.mean(), P)
}

/// Standard Kalman update with a linear position measurement `z = H x + v`, `H = [I2 0]`,
/// `v ~ N(0, R)` (Section V: the fused fix with `R_k = P_k` "in a standard Kalman filter").
///
/// The covariance uses the Joseph form `(I - K H) P (I - K H)^T + K R K^T`, which stays
/// symmetric positive definite under rounding where `(I - K H) P` may not; the innovation
/// covariance `S = H P H^T + R` is factored by Cholesky, never inverted explicitly.
///
/// # Errors
/// [`EstimationError::NonFinite`] for a non-finite `z` or `R`; [`EstimationError::NotSymmetric`]
/// or [`EstimationError::NotPositiveDefinite`] for `R` or `S`; errors of [`Gaussian::new`] for
/// the result.
pub fn kalman_update(prior: &Gaussian, z: Vector2<f64>, R: &Matrix2<f64>) -> Result<Gaussian, EstimationError> {
    if !all_finite(&z) {
        return Err(EstimationError::NonFinite {
            what: "position measurement",
        });
    }
    check_symmetric(R, "measurement covariance")?;
    cholesky(R, "measurement covariance")?;
    let R = symmetrize(R);
    let P = prior.cov();
    let x = prior.mean();
    // P H^T is the first two columns of P; H P H^T its top-left block.
    let PHt: Matrix4x2<f64> = P.fixed_columns::<2>(0).into_owned();
    let S = prior.position_cov() + R;
    let S_chol = cholesky(&S, "innovation covariance")?;
    // K = P H^T S^-1, computed as (S^-1 H P)^T = (S \ (P H^T)^T)^T since S is symmetric.
    let K: Matrix4x2<f64> = S_chol.solve(&PHt.transpose()).transpose();
    let innovation = z - prior.position();
    let mean = x + K * innovation;
    let mut A = Matrix4::identity();
    {
        let mut block = A.fixed_view_mut::<4, 2>(0, 0);
        block -= &K;
    }
    let cov = symmetrize(&(A * P * A.transpose() + K * R * K.transpose()));
    Gaussian::new(mean, cov)
}

/// Information-filter update with the total contribution of all robots (eqs. 25-26 in
/// information form, embedded in the state): `Y = P^-1 + [I 0; 0 0]`, `y = P^-1 x + [i; 0]`,
/// posterior `P' = Y^-1`, `x' = P' y`.
///
/// Numerically: `P^-1` and `Y^-1` come from Cholesky factors and are symmetrised; the mean is
/// evaluated in the algebraically equal correction form `x' = x + P' ([i; 0] - [I 0; 0 0] x)`
/// instead of `P' y`, which would subtract large nearly equal numbers (absolute positions of
/// kilometres against innovations of metres). With `total = (R^-1 z, R^-1)` the result equals
/// [`kalman_update`] to rounding (relative error of order `eps * cond(P)`). A zero contribution
/// returns the prior up to rounding.
///
/// # Errors
/// [`EstimationError::NotPositiveDefinite`] / [`EstimationError::Singular`] if P or Y cannot be
/// factored or inverted; [`EstimationError::NonFinite`] on overflow.
pub fn information_update(prior: &Gaussian, total: &Contribution) -> Result<Gaussian, EstimationError> {
    let Y_prior = spd_inverse(&prior.cov(), "prior covariance")?;
    let I = embed_matrix(&total.I());
    let Y = symmetrize(&(Y_prior + I));
    let P = spd_inverse(&Y, "posterior information")?;
    let x = prior.mean();
    let mean = x + P * (embed_vector(&total.i()) - I * x);
    Gaussian::new(mean, P)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cv_model_matches_eq5_reordered() {
        let m = CvModel::new(2.0, 0.5).unwrap();
        // Position integrates velocity over ts.
        let x = m.F() * Vector4::new(1.0, 2.0, 3.0, -4.0);
        assert_eq!(x, Vector4::new(7.0, -6.0, 3.0, -4.0));
        // Q = q G G^T: var(x) = q ts^4/4, cov(x, vx) = q ts^3/2, var(vx) = q ts^2, x and y
        // independent.
        let Q = m.Q();
        assert!((Q[(0, 0)] - 0.5 * 16.0 / 4.0).abs() < 1e-15);
        assert!((Q[(0, 2)] - 0.5 * 8.0 / 2.0).abs() < 1e-15);
        assert!((Q[(2, 2)] - 0.5 * 4.0).abs() < 1e-15);
        assert_eq!(Q[(0, 1)], 0.0);
        assert_eq!(Q[(0, 3)], 0.0);
        assert!(CvModel::new(0.0, 1.0).is_err());
        assert!(CvModel::new(1.0, -1.0).is_err());
        assert!(CvModel::new(1.0, f64::NAN).is_err());
    }

    #[test]
    fn propagate_is_f_plus_scaled_g() {
        let m = CvModel::new(1.0, 4.0).unwrap();
        let x = m.propagate(&Vector4::zeros(), [1.0, -1.0]);
        // sqrt(q) = 2: acceleration (2, -2) over one second.
        assert_eq!(x, Vector4::new(1.0, -1.0, 2.0, -2.0));
    }

    #[test]
    fn zero_contribution_keeps_prior() {
        let P = Matrix4::from_diagonal(&Vector4::new(400.0, 300.0, 25.0, 16.0));
        let g = Gaussian::new(Vector4::new(1000.0, -50.0, 10.0, 1.0), P).unwrap();
        let u = information_update(&g, &Contribution::zero()).unwrap();
        assert!((u.mean() - g.mean()).amax() < 1e-9);
        assert!((u.cov() - g.cov()).amax() < 1e-9);
    }
}
