//! Range/bearing sensor of each robot: the measurement function h (eq. 6), its Jacobians, the
//! noisy simulated sensor, the Fisher information H^T R^-1 H, the inversion h^-1 (eq. 23) and the
//! Cramer-Rao bound (eq. 24).
//!
//! Conventions (errata 1, 6, 10, 11 in `docs/paper-errata.md`):
//! - Range and bearing go **from the robot to the target**; the bearing is the inertial angle
//!   `atan2(y_t - y_r, x_t - x_r)` (erratum 1). Bearings are reported in `[0, 2pi)`, the range
//!   of headings and phases in this crate; residuals are formed with [`crate::angle::wrap_pi`].
//! - `sigma_range` (m) and `sigma_bearing` (rad) are standard deviations, not variances
//!   (erratum 6). The scenario gives the bearing in degrees; convert with
//!   [`SensorNoise::from_degrees`].
//! - The noise of the two components is independent, so R is diagonal and the information of a
//!   range/bearing pair is the sum of two rank-one parts: the range part points along the line
//!   of sight, the bearing part across it. A single-component model (range only, bearing only)
//!   therefore has rank-one information and no CRLB ([`SensorError::Unobservable`]).
//! - Negative simulated ranges (erratum 10) are treated as chosen by [`NegativeRange`].
//!
//! Everything here is about the target **position** only; the filter embeds it into the
//! `[x, y, vx, vy]` state (see `crate::estimation`).
//!
//! This module does not build random numbers: [`simulate`] takes standard-normal draws from the
//! caller, so the world process owns the seeded streams.
#![allow(non_snake_case)]

use nalgebra::{Matrix2, RowVector2, Vector2};
use thiserror::Error;

use crate::angle::wrap_2pi;

/// Which components a robot's sensor measures (the three cases discussed under eq. (6)).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SensorModel {
    /// Range and bearing, e.g. a conventional radar: both variances finite.
    RangeBearing,
    /// Bearing only, e.g. an EO/IR camera (sigma_R = infinity in the paper's wording).
    Bearing,
    /// Range only, pure trilateration (sigma_theta = infinity in the paper's wording).
    Range,
}

impl SensorModel {
    /// Whether this model measures the range.
    pub const fn has_range(self) -> bool {
        matches!(self, SensorModel::RangeBearing | SensorModel::Range)
    }

    /// Whether this model measures the bearing.
    pub const fn has_bearing(self) -> bool {
        matches!(self, SensorModel::RangeBearing | SensorModel::Bearing)
    }
}

/// Standard deviations of the additive white noise v of eq. (6) (erratum 6: standard
/// deviations, not variances). Components that the model does not measure are ignored and may
/// hold anything; those it measures must be finite and positive (checked where used).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SensorNoise {
    /// Range noise standard deviation sigma_R, metres.
    pub sigma_range: f64,
    /// Bearing noise standard deviation sigma_theta, radians.
    pub sigma_bearing: f64,
}

impl SensorNoise {
    /// Noise from a range std in metres and a bearing std in **degrees**, as the scenario file
    /// gives them (the paper's sigma_r = 200 m, sigma_theta = 5 deg).
    pub fn from_degrees(sigma_range: f64, sigma_bearing_deg: f64) -> Self {
        SensorNoise {
            sigma_range,
            sigma_bearing: sigma_bearing_deg.to_radians(),
        }
    }

    /// Checks the components that `model` uses: finite and strictly positive.
    ///
    /// # Errors
    /// [`SensorError::InvalidNoise`] naming the offending component.
    pub fn validate(&self, model: SensorModel) -> Result<(), SensorError> {
        let ok = |s: f64| s.is_finite() && s > 0.0;
        if model.has_range() && !ok(self.sigma_range) {
            return Err(SensorError::InvalidNoise {
                what: "sigma_range",
                value: self.sigma_range,
            });
        }
        if model.has_bearing() && !ok(self.sigma_bearing) {
            return Err(SensorError::InvalidNoise {
                what: "sigma_bearing",
                value: self.sigma_bearing,
            });
        }
        Ok(())
    }
}

/// One measurement z of eq. (6). Which components are present follows the [`SensorModel`]
/// (and, for a simulated range-bearing sensor with [`NegativeRange::DropRange`], whether the
/// range was dropped this step). Range in metres, bearing in radians.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Measurement {
    /// Measured range, metres; `None` if not measured this step.
    pub range: Option<f64>,
    /// Measured inertial bearing from robot to target, radians; `None` if not measured.
    pub bearing: Option<f64>,
}

impl Measurement {
    /// A measurement with no component at all: it carries no information.
    pub const EMPTY: Measurement = Measurement {
        range: None,
        bearing: None,
    };

    /// Whether neither component is present.
    pub const fn is_empty(&self) -> bool {
        self.range.is_none() && self.bearing.is_none()
    }
}

/// What the simulated sensor does with a range that noise made negative (erratum 10: with
/// sigma_range = 200 m about 5 % of ranges near 330 m come out negative).
///
/// The decision and its consequences:
/// - [`Keep`](NegativeRange::Keep) (default) reports the signed value `r_true + sigma * n`.
///   This is exactly the linear-Gaussian sensor the filter assumes: the range is unbiased, and
///   the inversion `p = robot + r [cos b, sin b]` (eq. 23) with a negative `r` lands on the
///   far side of the robot, which is where the additive-noise model says such a reading
///   points. Nothing downstream needs a special case. The price is a physically odd reading.
/// - [`Clamp`](NegativeRange::Clamp) reports `max(0, r)`, what a real ranging device might
///   show. The range becomes biased upwards (by about 4 m at 330 m / 200 m) and the noise is no
///   longer Gaussian; an inversion of a zero range puts the target on the robot.
/// - [`DropRange`](NegativeRange::DropRange) discards the range of that step: a range-bearing
///   sensor then delivers a bearing-only measurement, a range-only sensor an empty one. Unbiased
///   in the sense that only valid readings pass, but the selection itself biases the kept ranges
///   upwards (short true ranges lose more readings) and the two-step inversion cannot use a
///   bearing-only measurement (callers fall back to the EKF contribution).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum NegativeRange {
    /// Report the signed value (unbiased; the filter's model). The default.
    #[default]
    Keep,
    /// Report `max(0, r)`.
    Clamp,
    /// Omit the range component for that step.
    DropRange,
}

/// Errors of the sensor functions.
#[derive(Clone, Copy, Debug, PartialEq, Error)]
pub enum SensorError {
    /// The robot and the evaluation point coincide: the range is zero, the bearing and the
    /// Jacobians are undefined.
    #[error("robot and evaluation point coincide: bearing and Jacobian are undefined")]
    Coincident,
    /// An input or a result is NaN or infinite.
    #[error("non-finite value in {what}")]
    NonFinite {
        /// Which quantity.
        what: &'static str,
    },
    /// A noise standard deviation used by the model is not finite and positive.
    #[error("invalid sensor noise: {what} = {value} (must be finite and > 0)")]
    InvalidNoise {
        /// Which component.
        what: &'static str,
        /// The offending value.
        value: f64,
    },
    /// The measurement lacks a component the operation needs.
    #[error("measurement has no {what}")]
    MissingComponent {
        /// The missing component ("range" or "bearing").
        what: &'static str,
    },
    /// The model's information is rank one (single-component sensor): no CRLB exists.
    #[error("position unobservable from one {model:?} measurement (rank-one information)")]
    Unobservable {
        /// The model asked for.
        model: SensorModel,
    },
}

/// Line of sight from `robot` to `at`: the difference vector and its squared length, checked.
fn line_of_sight(robot: Vector2<f64>, at: Vector2<f64>) -> Result<(Vector2<f64>, f64), SensorError> {
    let d = at - robot;
    if !d.iter().all(|c| c.is_finite()) {
        return Err(SensorError::NonFinite {
            what: "robot or target position",
        });
    }
    let r2 = d.norm_squared();
    // r2 == 0 is the only case where the Jacobians are undefined; tiny but nonzero r2 may
    // overflow 1/r2, which the callers catch as NonFinite.
    if r2 == 0.0 {
        return Err(SensorError::Coincident);
    }
    Ok((d, r2))
}

/// Measurement function h of eq. (6) with erratum 1: range `|p_t - p_r|` and inertial bearing
/// `atan2(y_t - y_r, x_t - x_r)` from the robot to the target, wrapped to `[0, 2pi)`, without
/// noise. Only the components of `model` are present.
///
/// At `robot == target` the range is 0 and the bearing is reported as 0 (atan2(0, 0)); the
/// functions that need a defined bearing ([`information`], the Jacobians) reject that point.
pub fn h(model: SensorModel, robot: Vector2<f64>, target: Vector2<f64>) -> Measurement {
    let d = target - robot;
    Measurement {
        range: model.has_range().then(|| d.norm()),
        bearing: model.has_bearing().then(|| wrap_2pi(d.y.atan2(d.x))),
    }
}

/// Simulated noisy sensor, eq. (6): `z = h(robot, target) + v` with `v` built from the caller's
/// standard-normal `draws` (`draws[0]` scales the range noise, `draws[1]` the bearing noise).
///
/// Both draws are always consumed, whatever the model, so a seeded stream stays aligned across
/// sensor models. The bearing is wrapped to `[0, 2pi)`. A negative noisy range is handled as
/// `negative` says (erratum 10, see [`NegativeRange`]).
///
/// This function does not validate `noise` (it returns no error): a NaN or infinite standard
/// deviation yields a non-finite component, which every consumer in `crate::estimation` rejects.
pub fn simulate(
    model: SensorModel,
    noise: &SensorNoise,
    negative: NegativeRange,
    robot: Vector2<f64>,
    target: Vector2<f64>,
    draws: [f64; 2],
) -> Measurement {
    let truth = h(model, robot, target);
    let range = truth.range.and_then(|r| {
        let noisy = r + noise.sigma_range * draws[0];
        match negative {
            NegativeRange::Keep => Some(noisy),
            NegativeRange::Clamp => Some(noisy.max(0.0)),
            NegativeRange::DropRange => (noisy >= 0.0).then_some(noisy),
        }
    });
    let bearing = truth.bearing.map(|b| wrap_2pi(b + noise.sigma_bearing * draws[1]));
    Measurement { range, bearing }
}

/// Jacobian of the range with respect to the target position, evaluated at `at`: the unit line
/// of sight `(at - robot)^T / r` (the range row of H in eq. 24).
///
/// # Errors
/// [`SensorError::Coincident`] if `at == robot`; [`SensorError::NonFinite`] for non-finite
/// inputs or an overflowing result.
pub fn jacobian_range(robot: Vector2<f64>, at: Vector2<f64>) -> Result<RowVector2<f64>, SensorError> {
    let (d, r2) = line_of_sight(robot, at)?;
    let H = d.transpose() / r2.sqrt();
    finite_row(H)
}

/// Jacobian of the bearing `atan2(dy, dx)` with respect to the target position, evaluated at
/// `at`: `[-dy, dx] / r^2` (the bearing row of H in eq. 24). Its norm is `1/r`: the same angular
/// noise means more cross-range error far away.
///
/// # Errors
/// [`SensorError::Coincident`] if `at == robot`; [`SensorError::NonFinite`] for non-finite
/// inputs or an overflowing result.
pub fn jacobian_bearing(robot: Vector2<f64>, at: Vector2<f64>) -> Result<RowVector2<f64>, SensorError> {
    let (d, r2) = line_of_sight(robot, at)?;
    let H = RowVector2::new(-d.y, d.x) / r2;
    finite_row(H)
}

fn finite_row(H: RowVector2<f64>) -> Result<RowVector2<f64>, SensorError> {
    if H.iter().all(|c| c.is_finite()) {
        Ok(H)
    } else {
        Err(SensorError::NonFinite { what: "Jacobian" })
    }
}

/// Fisher information of one measurement about the target position, `H^T R^-1 H` (the matrix
/// inverted in eq. 24), with H evaluated at the point `at`.
///
/// R is diagonal, so the information is the sum of the range part
/// `H_r^T H_r / sigma_R^2` and the bearing part `H_b^T H_b / sigma_theta^2`, only those of
/// `model` included. Eigenvalues for range-bearing: `1/sigma_R^2` along the line of sight and
/// `1/(r sigma_theta)^2` across it. Matches `core/tests/data/vectors.json` key `range_bearing_information`.
///
/// # Errors
/// [`SensorError::InvalidNoise`] if a used standard deviation is not finite and positive;
/// [`SensorError::Coincident`] if `at == robot`; [`SensorError::NonFinite`] on overflow.
pub fn information(
    model: SensorModel,
    noise: &SensorNoise,
    robot: Vector2<f64>,
    at: Vector2<f64>,
) -> Result<Matrix2<f64>, SensorError> {
    noise.validate(model)?;
    let mut I = Matrix2::zeros();
    if model.has_range() {
        let Hr = jacobian_range(robot, at)?;
        I += Hr.transpose() * Hr / (noise.sigma_range * noise.sigma_range);
    }
    if model.has_bearing() {
        let Hb = jacobian_bearing(robot, at)?;
        I += Hb.transpose() * Hb / (noise.sigma_bearing * noise.sigma_bearing);
    }
    if I.iter().all(|c| c.is_finite()) {
        Ok(I)
    } else {
        Err(SensorError::NonFinite {
            what: "sensor information",
        })
    }
}

/// Inverse measurement function h^-1 of eq. (23): the target position
/// `robot + r [cos b, sin b]` implied by a range-bearing measurement.
///
/// A negative range (kept by [`NegativeRange::Keep`]) is used as is and points behind the
/// robot, consistent with the additive Gaussian model.
///
/// # Errors
/// [`SensorError::MissingComponent`] unless both range and bearing are present;
/// [`SensorError::NonFinite`] for non-finite inputs.
pub fn invert(robot: Vector2<f64>, m: &Measurement) -> Result<Vector2<f64>, SensorError> {
    let r = m.range.ok_or(SensorError::MissingComponent { what: "range" })?;
    let b = m.bearing.ok_or(SensorError::MissingComponent { what: "bearing" })?;
    let p = robot + r * Vector2::new(b.cos(), b.sin());
    if p.iter().all(|c| c.is_finite()) {
        Ok(p)
    } else {
        Err(SensorError::NonFinite {
            what: "inverted measurement",
        })
    }
}

/// Cramer-Rao lower bound of the position error of one measurement, eq. (24):
/// `P = (H^T R^-1 H)^-1` with H evaluated at `at` (erratum 11: where is the caller's choice,
/// see `crate::estimation::CrlbPoint`).
///
/// Computed in closed form rather than by inverting [`information`]: with `u` the unit line of
/// sight and `n` its normal, `P = sigma_R^2 u u^T + (r sigma_theta)^2 n n^T`. This is exact and
/// avoids squaring the condition number (at long range the two variances differ by orders of
/// magnitude).
///
/// # Errors
/// [`SensorError::Unobservable`] for [`SensorModel::Range`] and [`SensorModel::Bearing`]
/// (rank-one information); otherwise the errors of [`information`].
pub fn crlb(
    model: SensorModel,
    noise: &SensorNoise,
    robot: Vector2<f64>,
    at: Vector2<f64>,
) -> Result<Matrix2<f64>, SensorError> {
    if model != SensorModel::RangeBearing {
        return Err(SensorError::Unobservable { model });
    }
    noise.validate(model)?;
    let (d, r2) = line_of_sight(robot, at)?;
    let r = r2.sqrt();
    let u = d / r;
    let n = Vector2::new(-u.y, u.x);
    let cross = r * noise.sigma_bearing;
    let P = u * u.transpose() * (noise.sigma_range * noise.sigma_range) + n * n.transpose() * (cross * cross);
    if P.iter().all(|c| c.is_finite()) {
        Ok(P)
    } else {
        Err(SensorError::NonFinite { what: "CRLB" })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    const NOISE: SensorNoise = SensorNoise {
        sigma_range: 200.0,
        sigma_bearing: 5.0 * PI / 180.0,
    };

    #[test]
    fn h_points_from_robot_to_target() {
        // Erratum 1: target north of robot means bearing +pi/2, not -pi/2.
        let m = h(
            SensorModel::RangeBearing,
            Vector2::new(1.0, 1.0),
            Vector2::new(1.0, 4.0),
        );
        assert_eq!(m.range, Some(3.0));
        assert!((m.bearing.unwrap_or(f64::NAN) - PI / 2.0).abs() < 1e-15);
        // Bearings live in [0, 2pi): south-west is 5pi/4, not -3pi/4.
        let m = h(SensorModel::Bearing, Vector2::zeros(), Vector2::new(-1.0, -1.0));
        assert_eq!(m.range, None);
        assert!((m.bearing.unwrap_or(f64::NAN) - 1.25 * PI).abs() < 1e-15);
        let m = h(SensorModel::Range, Vector2::zeros(), Vector2::new(3.0, 4.0));
        assert_eq!(
            m,
            Measurement {
                range: Some(5.0),
                bearing: None
            }
        );
    }

    #[test]
    fn invert_undoes_h() {
        let robot = Vector2::new(-120.0, 40.0);
        let target = Vector2::new(310.0, -275.0);
        let m = h(SensorModel::RangeBearing, robot, target);
        let p = invert(robot, &m).unwrap_or_else(|e| panic!("{e}"));
        assert!((p - target).norm() < 1e-9);
        assert_eq!(
            invert(robot, &h(SensorModel::Bearing, robot, target)),
            Err(SensorError::MissingComponent { what: "range" })
        );
    }

    #[test]
    fn crlb_is_inverse_of_information() {
        let robot = Vector2::new(10.0, -20.0);
        let at = Vector2::new(-250.0, 130.0);
        let I = information(SensorModel::RangeBearing, &NOISE, robot, at).unwrap_or_else(|e| panic!("{e}"));
        let P = crlb(SensorModel::RangeBearing, &NOISE, robot, at).unwrap_or_else(|e| panic!("{e}"));
        assert!((I * P - Matrix2::identity()).abs().max() < 1e-12);
    }

    #[test]
    fn errors_are_typed() {
        let p = Vector2::new(1.0, 2.0);
        assert_eq!(
            information(SensorModel::RangeBearing, &NOISE, p, p),
            Err(SensorError::Coincident)
        );
        assert_eq!(
            crlb(SensorModel::Bearing, &NOISE, p, Vector2::zeros()),
            Err(SensorError::Unobservable {
                model: SensorModel::Bearing
            })
        );
        let bad = SensorNoise {
            sigma_range: 0.0,
            sigma_bearing: 0.1,
        };
        assert!(matches!(
            information(SensorModel::Range, &bad, p, Vector2::zeros()),
            Err(SensorError::InvalidNoise {
                what: "sigma_range",
                ..
            })
        ));
        // The unused component is not checked.
        assert!(information(SensorModel::Bearing, &bad, p, Vector2::zeros()).is_ok());
        assert!(matches!(
            jacobian_range(Vector2::new(f64::NAN, 0.0), p),
            Err(SensorError::NonFinite { .. })
        ));
    }
}
