//! Lyapunov guidance vector fields for circular and elliptical loiter patterns (Section III),
//! the speed scale that absorbs the virtual target's motion (eqs. 16-17), and the heading
//! controller that follows the field (eq. 4).
//!
//! The chain, for one robot at relative position `x_r = p - p_t`:
//!
//! 1. `f'(x_r) = M f(M^-1 x_r)` — the circle field of eq. (8) (with `alpha = 1`) pulled back
//!    through the linear map `M` (eq. 10). Its limit cycle is the ellipse
//!    `x_r^T (M M^T)^-1 x_r = r_d^2` (Theorem 1 with erratum 2: `M M^T`, not `M^T M`).
//! 2. `alpha > 0` from eq. (17), so that the air velocity `alpha f' + T` has the commanded
//!    airspeed `v`, where `T = target velocity - wind` is the virtual target (Section II).
//!    Then the relative velocity is exactly `alpha f'` and Theorem 1 still applies.
//! 3. `psi_d` = direction of `alpha f' + T` (eq. 16), `u2 = psi_d' - lambda (psi - psi_d)` (eq. 4)
//!    with the feed-forward `psi_d'` analytic (exact chain rule) or numeric (eq. 15 corrected
//!    per erratum 8).
//!
//! Invariants: `|f(x)| = v0` everywhere for the circle field (the two components of eq. 8 are a
//! rotation of the unit radial vector), so `v0` only sets the scale of `alpha`; `alpha f'` and
//! everything downstream of it are independent of `v0`. Headings are in `[0, 2pi)`, heading
//! errors in `[-pi, pi)`.
//!
//! Errors are typed ([`GuidanceError`]): a singular `M`, no positive root of eq. (17) (the
//! virtual target at least as fast as the robot), a zero field, non-finite input. Nothing here
//! panics on numerical trouble.
//!
//! What it does not do: no estimation (the caller supplies the target position, velocity and
//! `M`), no phase coordination (see `phase`), no choice of `M` (see `ellipse`).
#![allow(non_snake_case)]

use nalgebra::{Matrix2, Vector2};

use crate::angle::{wrap_2pi, wrap_pi};
use crate::kinematics::{Limits, Pose, clamp_keep_nan};

/// Why a guidance quantity could not be computed.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum GuidanceError {
    /// The transform `M` of eq. (10) is singular (or so ill-conditioned that `M^-1 x_r` is
    /// meaningless), or not finite.
    #[error("transform M is singular, ill-conditioned or not finite")]
    SingularTransform,
    /// Eq. (17) has no unique positive root: the virtual target (target velocity minus wind)
    /// is at least as fast as the robot's commanded airspeed.
    #[error("no positive root of eq. (17): virtual target speed {target_speed} m/s >= robot speed {speed} m/s")]
    NoPositiveRoot {
        /// `|T|`, m/s.
        target_speed: f64,
        /// The commanded airspeed `v`, m/s.
        speed: f64,
    },
    /// The guidance field vanishes at this point, so eq. (17) cannot be scaled to any speed.
    #[error("the guidance field is zero here; eq. (17) has no solution")]
    ZeroField,
    /// The field's derivative is undefined at the pattern centre (`M^-1 x_r = 0`), where the
    /// circle field of eq. (8) is discontinuous.
    #[error("field derivative undefined at the centre of the loiter pattern")]
    AtCentre,
    /// An input was NaN or infinite.
    #[error("non-finite input: {what}")]
    NonFinite {
        /// Which input.
        what: &'static str,
    },
    /// The numeric feed-forward needs a positive, finite time step.
    #[error("time step must be positive and finite, got {dt}")]
    InvalidTimeStep {
        /// The offending step, s.
        dt: f64,
    },
}

/// Inverse of a 2x2 matrix, or `None` when it is singular in floating point.
///
/// `|det| / ||M||_F^2` is about `sigma_min / sigma_max`; below `1e-12` the inverse would
/// amplify rounding by more than `1e12`, which for a loiter pattern means "degenerate ellipse".
pub(crate) fn invert(M: &Matrix2<f64>) -> Option<Matrix2<f64>> {
    let det = M.determinant();
    let scale = M.norm_squared();
    if !det.is_finite() || !scale.is_finite() || det.abs() <= 1e-12 * scale {
        return None;
    }
    Some(Matrix2::new(M[(1, 1)], -M[(0, 1)], -M[(1, 0)], M[(0, 0)]) / det)
}

fn invert_or_err(M: &Matrix2<f64>) -> Result<Matrix2<f64>, GuidanceError> {
    invert(M).ok_or(GuidanceError::SingularTransform)
}

fn finite2(v: &Vector2<f64>) -> bool {
    v.x.is_finite() && v.y.is_finite()
}

/// `J x` with `J = [[0, 1], [-1, 0]]`: the clockwise quarter-turn that appears in eq. (8).
fn quarter_cw(x: Vector2<f64>) -> Vector2<f64> {
    Vector2::new(x.y, -x.x)
}

/// The circular Lyapunov guidance field of eq. (8) with `alpha = 1`:
///
/// ```text
/// f(x) = -(v0 / r) [ x (r^2 - r_d^2)/(r^2 + r_d^2) + y 2 r r_d/(r^2 + r_d^2) ;
///                    y (r^2 - r_d^2)/(r^2 + r_d^2) - x 2 r r_d/(r^2 + r_d^2) ]
/// ```
///
/// Far away it points at the centre; on the circle `r = r_d` it is tangent and turns
/// counter-clockwise (a left-turn loiter); its magnitude is `v0` everywhere.
///
/// At `r = 0` eq. (8) has no limit (it tends to `v0` times the unit vector of the direction of
/// approach, radially outward). We return `[v0, 0]`, the limit along the `+x` axis: finite,
/// of the right magnitude, and it pushes a robot that sits exactly at the centre outward
/// instead of stalling it. Evaluated with the unit vector `x / r` and the ratio `r / r_d` so
/// that nothing overflows or cancels for very small or large `r`.
pub fn circle_field(x: Vector2<f64>, r_d: f64, v0: f64) -> Vector2<f64> {
    let r = x.norm();
    if r == 0.0 {
        return Vector2::new(v0, 0.0);
    }
    let xh = x / r;
    let s = r * r + r_d * r_d;
    // Radial and tangential weights: cos and sin of the field's angle to the inward normal.
    let c_rad = (r * r - r_d * r_d) / s;
    let c_tan = 2.0 * r * r_d / s;
    -v0 * (xh * c_rad + quarter_cw(xh) * c_tan)
}

/// Jacobian `df/dx` of the circle field of eq. (8) (`alpha = 1`).
///
/// Writing `f = -v0 (a(r) x + b(r) J x)` with `a = (r^2 - r_d^2) / (r (r^2 + r_d^2))`,
/// `b = 2 r_d / (r^2 + r_d^2)`:
/// `df/dx = -v0 [a I + b J + (a' x + b' J x) x^T / r]`, with
/// `a' = (-r^4 + 4 r^2 r_d^2 + r_d^4) / (r^2 (r^2 + r_d^2)^2)` and
/// `b' = -4 r_d r / (r^2 + r_d^2)^2`.
///
/// # Errors
/// [`GuidanceError::AtCentre`] at `x = 0`, where the field is discontinuous.
pub fn circle_field_jacobian(x: Vector2<f64>, r_d: f64, v0: f64) -> Result<Matrix2<f64>, GuidanceError> {
    let r = x.norm();
    if r == 0.0 {
        return Err(GuidanceError::AtCentre);
    }
    let xh = x / r;
    let r2 = r * r;
    let d2 = r_d * r_d;
    let s = r2 + d2;
    let a = (r2 - d2) / (r * s);
    let b = 2.0 * r_d / s;
    // a' r and b' r, so that the rank-one term can use the unit vector xh = x / r.
    let ap_r = (-r2 * r2 + 4.0 * r2 * d2 + d2 * d2) / (r * s * s);
    let bp_r = -4.0 * r_d * r2 / (s * s);
    let J = Matrix2::new(0.0, 1.0, -1.0, 0.0);
    let radial = xh * xh.transpose();
    let D = Matrix2::identity() * a + J * b + radial * ap_r + J * radial * bp_r;
    Ok(-v0 * D)
}

/// The elliptical guidance field of Theorem 1, eq. (10): `f'(x_r) = M f(M^-1 x_r)`.
///
/// Its limit cycle is `x_r^T (M M^T)^-1 x_r = r_d^2` (erratum 2). In the transformed
/// coordinates `x' = M^-1 x_r` the motion `x_r' = f'` becomes `x'' = f(x')`, the circle field,
/// so the pattern is traversed counter-clockwise in `x_r` when `det M > 0` and clockwise when
/// `det M < 0` (a reflection), while the phase of `x'` always increases.
///
/// # Errors
/// [`GuidanceError::SingularTransform`] if `M` is singular or not finite.
pub fn ellipse_field(M: &Matrix2<f64>, x_r: Vector2<f64>, r_d: f64, v0: f64) -> Result<Vector2<f64>, GuidanceError> {
    let Minv = invert_or_err(M)?;
    Ok(M * circle_field(Minv * x_r, r_d, v0))
}

/// Jacobian of the elliptical field: `d f'/d x_r = M (df/dx)(M^-1 x_r) M^-1`.
///
/// # Errors
/// [`GuidanceError::SingularTransform`] for a singular `M`; [`GuidanceError::AtCentre`] at
/// `x_r = 0`.
pub fn ellipse_field_jacobian(
    M: &Matrix2<f64>,
    x_r: Vector2<f64>,
    r_d: f64,
    v0: f64,
) -> Result<Matrix2<f64>, GuidanceError> {
    let Minv = invert_or_err(M)?;
    Ok(M * circle_field_jacobian(Minv * x_r, r_d, v0)? * Minv)
}

/// The transformed Lyapunov function of eq. (11): `V'(x_r) = (r'^2 - r_d^2)^2` with
/// `r'^2 = |M^-1 x_r|^2 = x_r^T (M M^T)^-1 x_r`.
///
/// # Errors
/// [`GuidanceError::SingularTransform`] if `M` is singular or not finite.
pub fn lyapunov(M: &Matrix2<f64>, x_r: Vector2<f64>, r_d: f64) -> Result<f64, GuidanceError> {
    let xp = invert_or_err(M)? * x_r;
    let e = xp.norm_squared() - r_d * r_d;
    Ok(e * e)
}

/// The rate of eq. (14) along the scaled field `alpha f'`:
/// `dV'/dt = -4 alpha v0 r' (r'^2 - r_d^2)^2 / (r'^2 + r_d^2)`.
///
/// Non-positive for `alpha >= 0`, zero only on the ellipse and at its centre (Theorem 1).
///
/// # Errors
/// [`GuidanceError::SingularTransform`] if `M` is singular or not finite.
pub fn lyapunov_rate(M: &Matrix2<f64>, x_r: Vector2<f64>, r_d: f64, v0: f64, alpha: f64) -> Result<f64, GuidanceError> {
    let xp = invert_or_err(M)? * x_r;
    let r2 = xp.norm_squared();
    let s = r2 + r_d * r_d;
    if s == 0.0 {
        // r' = 0 with r_d = 0: the numerator vanishes faster than the denominator.
        return Ok(0.0);
    }
    let e = r2 - r_d * r_d;
    Ok(-4.0 * alpha * v0 * r2.sqrt() * e * e / s)
}

/// The speed scale `alpha` of eq. (17): the positive root of
/// `alpha^2 |f|^2 + 2 alpha f.T + |T|^2 - v^2 = 0`, which makes `|alpha f + T| = v` (eq. 16).
///
/// With `c = v^2 - |T|^2 > 0` the product of the roots is `-c / |f|^2 < 0`, so exactly one root
/// is positive. It is evaluated in the cancellation-free form
/// `alpha = c / (f.T + sqrt((f.T)^2 + |f|^2 c))` when `f.T >= 0` and
/// `alpha = (sqrt(...) - f.T) / |f|^2` otherwise; `c` itself as `(v - |T|)(v + |T|)`.
///
/// # Errors
/// - [`GuidanceError::NonFinite`] for NaN or infinite input;
/// - [`GuidanceError::ZeroField`] if `f = 0`;
/// - [`GuidanceError::NoPositiveRoot`] if `|T| >= v` (for `|T| > v` eq. 17 may have two positive
///   roots or none, and neither keeps the paper's convergence guarantee, so both are refused).
pub fn speed_scale(f: Vector2<f64>, T: Vector2<f64>, v: f64) -> Result<f64, GuidanceError> {
    if !finite2(&f) {
        return Err(GuidanceError::NonFinite { what: "field f" });
    }
    if !finite2(&T) {
        return Err(GuidanceError::NonFinite {
            what: "virtual target velocity T",
        });
    }
    if !v.is_finite() {
        return Err(GuidanceError::NonFinite { what: "speed v" });
    }
    let a = f.norm_squared();
    if a == 0.0 {
        return Err(GuidanceError::ZeroField);
    }
    if !a.is_finite() {
        return Err(GuidanceError::NonFinite {
            what: "field f (|f|^2 overflows)",
        });
    }
    // All inputs finite from here on, so plain comparisons cannot meet a NaN.
    let t = T.norm();
    if t >= v {
        return Err(GuidanceError::NoPositiveRoot {
            target_speed: t,
            speed: v,
        });
    }
    let c = (v - t) * (v + t);
    let b = f.dot(&T);
    let sq = (b * b + a * c).sqrt();
    Ok(if b >= 0.0 { c / (b + sq) } else { (sq - b) / a })
}

/// The desired heading of eq. (16): the direction of the air velocity `alpha f' + T`,
/// in `[0, 2pi)`.
pub fn desired_heading(alpha: f64, f: Vector2<f64>, T: Vector2<f64>) -> f64 {
    let g = f * alpha + T;
    wrap_2pi(g.y.atan2(g.x))
}

/// Everything the field prescribes at one relative position (eqs. 10, 16, 17 together).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DesiredVelocity {
    /// The elliptical field `f'(x_r)` of eq. (10) (magnitude set by `v0`).
    pub field: Vector2<f64>,
    /// The speed scale `alpha` of eq. (17).
    pub alpha: f64,
    /// The desired relative velocity `alpha f'`.
    pub relative: Vector2<f64>,
    /// The desired air velocity `alpha f' + T` (the inertial velocity when there is no wind),
    /// of magnitude `v`.
    pub air: Vector2<f64>,
    /// Its direction, the desired heading of eq. (16), in `[0, 2pi)`.
    pub psi_d: f64,
}

/// Evaluates eqs. (10), (17) and (16) at `x_r` for airspeed `v` and virtual target `T`.
///
/// # Errors
/// Those of [`ellipse_field`] and [`speed_scale`], and [`GuidanceError::NonFinite`] for a
/// non-finite `x_r`.
pub fn desired_velocity(
    M: &Matrix2<f64>,
    x_r: Vector2<f64>,
    r_d: f64,
    v0: f64,
    T: Vector2<f64>,
    v: f64,
) -> Result<DesiredVelocity, GuidanceError> {
    if !finite2(&x_r) {
        return Err(GuidanceError::NonFinite {
            what: "relative position x_r",
        });
    }
    let field = ellipse_field(M, x_r, r_d, v0)?;
    let alpha = speed_scale(field, T, v)?;
    let relative = field * alpha;
    let air = relative + T;
    Ok(DesiredVelocity {
        field,
        alpha,
        relative,
        air,
        psi_d: wrap_2pi(air.y.atan2(air.x)),
    })
}

/// Which desired-turn-rate feed-forward `psi_d'` enters eq. (4).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum FeedForward {
    /// The exact derivative along the relative motion ([`heading_rate_analytic`]).
    #[default]
    Analytic,
    /// The paper's forward difference, eq. (15) corrected per erratum 8
    /// ([`heading_rate_numeric`]).
    Numeric,
    /// No feed-forward: `u2 = -lambda (psi - psi_d)`. Lags the pattern; kept for comparison.
    None,
}

/// Exact `d psi_d / dt` when `x_r` moves with the relative velocity `w = alpha f'(x_r)`
/// (with `T`, `v`, `M` constant) — the feed-forward term of eq. (4).
///
/// With `g = alpha f' + T` the air velocity, `psi_d = atan2(g)` gives
/// `psi_d' = (g x g') / |g|^2` and `g' = alpha' f' + alpha (df'/dx_r) w`. The scale `alpha`
/// depends on `x_r` through eq. (17); differentiating `|alpha f' + T|^2 = v^2` implicitly gives
/// `alpha' = -alpha (g . f'_dot) / (f' . g)` with `f'_dot = (df'/dx_r) w`, and `f' . g` equals
/// the square root of the discriminant of eq. (17), so it is strictly positive.
///
/// # Errors
/// Those of [`desired_velocity`], and [`GuidanceError::AtCentre`] at the pattern centre.
pub fn heading_rate_analytic(
    M: &Matrix2<f64>,
    x_r: Vector2<f64>,
    r_d: f64,
    v0: f64,
    T: Vector2<f64>,
    v: f64,
) -> Result<f64, GuidanceError> {
    let d = desired_velocity(M, x_r, r_d, v0, T, v)?;
    let Jf = ellipse_field_jacobian(M, x_r, r_d, v0)?;
    let f_dot = Jf * d.relative;
    let g = d.air;
    let fg = d.field.dot(&g);
    let alpha_dot = -d.alpha * g.dot(&f_dot) / fg;
    let g_dot = d.field * alpha_dot + f_dot * d.alpha;
    Ok((g.x * g_dot.y - g.y * g_dot.x) / g.norm_squared())
}

/// Numerical feed-forward, eq. (15) corrected per erratum 8:
/// `psi_d' ~ (psi_d(x_r + dt alpha f'(x_r)) - psi_d(x_r)) / dt`, the heading difference wrapped
/// into `[-pi, pi)`.
///
/// The paper's eq. (15) predicts with `alpha f - v_T`, subtracting the target velocity a second
/// time although the relative velocity is already `alpha f` (erratum 8); that version makes
/// standoff violations much worse and is deliberately not offered. This is a forward difference,
/// first-order accurate in `dt`; [`heading_rate_analytic`] is exact.
///
/// # Errors
/// [`GuidanceError::InvalidTimeStep`] unless `dt` is positive and finite; those of
/// [`desired_velocity`] at either point.
pub fn heading_rate_numeric(
    M: &Matrix2<f64>,
    x_r: Vector2<f64>,
    r_d: f64,
    v0: f64,
    T: Vector2<f64>,
    v: f64,
    dt: f64,
) -> Result<f64, GuidanceError> {
    if !(dt.is_finite() && dt > 0.0) {
        return Err(GuidanceError::InvalidTimeStep { dt });
    }
    let now = desired_velocity(M, x_r, r_d, v0, T, v)?;
    let next = desired_velocity(M, x_r + now.relative * dt, r_d, v0, T, v)?;
    Ok(wrap_pi(next.psi_d - now.psi_d) / dt)
}

/// The heading tracking law of eq. (4): `u2 = psi_d' - lambda (psi - psi_d)`, with the heading
/// error wrapped into `[-pi, pi)` (so the robot turns the short way) and the result clamped to
/// `[-omega_max, omega_max]` (eq. 2). A NaN input yields NaN, not a bound.
pub fn heading_control(psi: f64, psi_d: f64, psi_d_rate: f64, lambda: f64, omega_max: f64) -> f64 {
    let w = omega_max.abs();
    clamp_keep_nan(psi_d_rate - lambda * wrap_pi(psi - psi_d), -w, w)
}

/// Guidance parameters of one robot.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GuidanceParams {
    /// Radius of the circle that `M` stretches into the loiter ellipse. `1.0` because `M`
    /// carries the metric scale (erratum 4; the Fig. 3 example uses `r_d = 1` m).
    pub r_d: f64,
    /// Heading gain `lambda` of eq. (4), 1/s. Not given by the paper (erratum 9); `0.5` makes
    /// the heading error decay with a 2 s time constant, slow enough for a 1 s sampled
    /// controller and fast compared with the orbit period.
    pub lambda: f64,
    /// Which `psi_d'` feed-forward enters eq. (4).
    pub feedforward: FeedForward,
}

impl Default for GuidanceParams {
    fn default() -> Self {
        Self {
            r_d: 1.0,
            lambda: 0.5,
            feedforward: FeedForward::Analytic,
        }
    }
}

/// A guidance output: the commands of eq. (1) and the quantities behind them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Command {
    /// Commanded airspeed, m/s (within the limits).
    pub u1: f64,
    /// Commanded turn rate, rad/s (within `+-omega_max`).
    pub u2: f64,
    /// Desired heading of eq. (16), rad in `[0, 2pi)`.
    pub psi_d: f64,
    /// Speed scale of eq. (17).
    pub alpha: f64,
}

/// One guidance step for one robot: eqs. (10), (16), (17) and (4) together.
///
/// `x_r = pose.position() - target_pos`; the virtual target is `T = target_vel - wind`
/// (Section II). The airspeed is `u1 = v` clamped to `[v_min, v_max]`, and eq. (17) is solved
/// for that clamped `u1` (the speed the robot will actually fly), so the air velocity
/// `alpha f' + T` is realisable. The heading follows eq. (16); the turn rate is eq. (4) with the
/// feed-forward chosen in `params` (`dt` is the prediction step of the numeric one and is
/// ignored otherwise), clamped to `omega_max`. The field magnitude `v0` of eq. (8) is set to
/// `u1`; it cancels out of `alpha f'` anyway.
///
/// # Errors
/// Any [`GuidanceError`] of the functions above: singular `M`, `|T| >= u1`, the robot exactly
/// at the pattern centre (analytic feed-forward), a bad `dt` (numeric feed-forward),
/// non-finite input.
#[allow(clippy::too_many_arguments)]
pub fn guidance(
    pose: &Pose,
    target_pos: Vector2<f64>,
    target_vel: Vector2<f64>,
    wind: Vector2<f64>,
    M: &Matrix2<f64>,
    v: f64,
    limits: &Limits,
    params: &GuidanceParams,
    dt: f64,
) -> Result<Command, GuidanceError> {
    if !(pose.x.is_finite() && pose.y.is_finite() && pose.psi.is_finite()) {
        return Err(GuidanceError::NonFinite { what: "pose" });
    }
    if !finite2(&target_pos) {
        return Err(GuidanceError::NonFinite {
            what: "target position",
        });
    }
    let x_r = pose.position() - target_pos;
    let T = target_vel - wind;
    let (u1, _) = limits.clamp(v, 0.0);
    let r_d = params.r_d;
    let d = desired_velocity(M, x_r, r_d, u1, T, u1)?;
    let rate = match params.feedforward {
        FeedForward::Analytic => heading_rate_analytic(M, x_r, r_d, u1, T, u1)?,
        FeedForward::Numeric => heading_rate_numeric(M, x_r, r_d, u1, T, u1, dt)?,
        FeedForward::None => 0.0,
    };
    let u2 = heading_control(pose.psi, d.psi_d, rate, params.lambda, limits.omega_max);
    Ok(Command {
        u1,
        u2,
        psi_d: d.psi_d,
        alpha: d.alpha,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::f64::consts::PI;

    fn fig3() -> Matrix2<f64> {
        Matrix2::new(212.13, -106.07, 212.13, 106.07)
    }

    /// A nonsingular M with bounded condition number: rotation * diag * rotation, optionally
    /// reflected, so proptest explores both orientations.
    fn m_from(th: f64, ph: f64, s1: f64, s2: f64, reflect: bool) -> Matrix2<f64> {
        let rot = |a: f64| Matrix2::new(a.cos(), -a.sin(), a.sin(), a.cos());
        let d = Matrix2::new(s1, 0.0, 0.0, if reflect { -s2 } else { s2 });
        rot(th) * d * rot(ph)
    }

    #[test]
    fn circle_field_has_magnitude_v0_and_loiters_ccw() {
        for &(x, y) in &[(3.0, 4.0), (0.1, -0.2), (1.0, 0.0), (-1e6, 2e6), (1e-9, 0.0)] {
            let f = circle_field(Vector2::new(x, y), 1.0, 20.0);
            assert!((f.norm() - 20.0).abs() < 1e-9, "{f:?}");
        }
        // On the circle: tangent, counter-clockwise.
        let f = circle_field(Vector2::new(1.0, 0.0), 1.0, 20.0);
        assert!(f.x.abs() < 1e-12 && (f.y - 20.0).abs() < 1e-12);
        // Far away: points at the centre.
        let f = circle_field(Vector2::new(1e6, 0.0), 1.0, 20.0);
        assert!(f.x < -19.99);
        // The centre: documented finite value.
        assert_eq!(circle_field(Vector2::zeros(), 1.0, 20.0), Vector2::new(20.0, 0.0));
    }

    #[test]
    fn circle_field_matches_literal_eq_8() {
        let (rd, v0) = (1.3, 17.0);
        let x = Vector2::new(-0.7, 2.1);
        let r = x.norm();
        let s = r * r + rd * rd;
        let lit = Vector2::new(
            x.x * (r * r - rd * rd) / s + x.y * 2.0 * r * rd / s,
            x.y * (r * r - rd * rd) / s - x.x * 2.0 * r * rd / s,
        ) * (-v0 / r);
        assert!((circle_field(x, rd, v0) - lit).norm() < 1e-12);
    }

    #[test]
    fn circle_jacobian_matches_finite_differences() {
        for &(x, y) in &[(0.3, 0.1), (1.0, 0.0), (-2.0, 5.0), (0.0, -0.8)] {
            let x0 = Vector2::new(x, y);
            let J = circle_field_jacobian(x0, 1.0, 20.0).unwrap();
            let h = 1e-6;
            for k in 0..2 {
                let mut e = Vector2::zeros();
                e[k] = h;
                let fd = (circle_field(x0 + e, 1.0, 20.0) - circle_field(x0 - e, 1.0, 20.0)) / (2.0 * h);
                assert!((J.column(k) - fd).norm() < 1e-6, "{J} vs {fd}");
            }
        }
        assert_eq!(
            circle_field_jacobian(Vector2::zeros(), 1.0, 1.0),
            Err(GuidanceError::AtCentre)
        );
    }

    #[test]
    fn singular_transform_is_a_typed_error() {
        let M = Matrix2::new(1.0, 2.0, 2.0, 4.0);
        assert_eq!(
            ellipse_field(&M, Vector2::new(1.0, 1.0), 1.0, 1.0),
            Err(GuidanceError::SingularTransform)
        );
        assert_eq!(
            lyapunov(&Matrix2::zeros(), Vector2::new(1.0, 1.0), 1.0),
            Err(GuidanceError::SingularTransform)
        );
        let bad = Matrix2::new(f64::NAN, 0.0, 0.0, 1.0);
        assert!(lyapunov_rate(&bad, Vector2::new(1.0, 1.0), 1.0, 1.0, 1.0).is_err());
    }

    #[test]
    fn ellipse_field_is_tangent_on_the_pattern() {
        // On x_r = M [cos t, sin t] the field is M times the circle's tangent, i.e. tangent
        // to the ellipse, and V' is stationary.
        let M = fig3();
        for k in 0..16 {
            let t = k as f64 * PI / 8.0;
            let x_r = M * Vector2::new(t.cos(), t.sin());
            let f = ellipse_field(&M, x_r, 1.0, 20.0).unwrap();
            let tangent = M * Vector2::new(-t.sin(), t.cos());
            assert!((f.normalize() - tangent.normalize()).norm() < 1e-9);
            assert!(lyapunov(&M, x_r, 1.0).unwrap() < 1e-20);
        }
    }

    #[test]
    fn speed_scale_errors() {
        let f = Vector2::new(1.0, 0.0);
        assert_eq!(
            speed_scale(f, Vector2::new(20.0, 0.0), 20.0),
            Err(GuidanceError::NoPositiveRoot {
                target_speed: 20.0,
                speed: 20.0
            })
        );
        assert!(matches!(
            speed_scale(f, Vector2::new(0.0, 30.0), 20.0),
            Err(GuidanceError::NoPositiveRoot { .. })
        ));
        assert_eq!(
            speed_scale(Vector2::zeros(), Vector2::zeros(), 20.0),
            Err(GuidanceError::ZeroField)
        );
        assert!(matches!(
            speed_scale(f, Vector2::new(f64::NAN, 0.0), 20.0),
            Err(GuidanceError::NonFinite { .. })
        ));
        // Static target, circle field of magnitude v0 = v: alpha = 1 exactly.
        let a = speed_scale(circle_field(Vector2::new(3.0, 1.0), 1.0, 20.0), Vector2::zeros(), 20.0);
        assert!((a.unwrap() - 1.0).abs() < 1e-15);
    }

    #[test]
    fn heading_control_wraps_and_clamps() {
        // psi = 0.1, psi_d = 2pi - 0.1: error is +0.2 (not -2pi + 0.2), so turn right.
        let u = heading_control(0.1, 2.0 * PI - 0.1, 0.0, 0.5, 1.0);
        assert!((u + 0.1).abs() < 1e-12);
        assert_eq!(heading_control(0.0, 3.0, 0.0, 0.5, 0.3), 0.3);
        assert_eq!(heading_control(0.0, -3.0, 0.0, 0.5, 0.3), -0.3);
        assert!((heading_control(1.0, 1.0, 0.05, 0.5, 0.3) - 0.05).abs() < 1e-15);
        assert!(heading_control(f64::NAN, 1.0, 0.0, 0.5, 0.3).is_nan());
    }

    #[test]
    fn numeric_feedforward_rejects_bad_dt_and_converges_to_analytic() {
        let M = fig3();
        let x_r = Vector2::new(150.0, 280.0);
        let T = Vector2::new(8.0, -3.0);
        assert_eq!(
            heading_rate_numeric(&M, x_r, 1.0, 20.0, T, 20.0, 0.0),
            Err(GuidanceError::InvalidTimeStep { dt: 0.0 })
        );
        let exact = heading_rate_analytic(&M, x_r, 1.0, 20.0, T, 20.0).unwrap();
        let e1 = (heading_rate_numeric(&M, x_r, 1.0, 20.0, T, 20.0, 1e-2).unwrap() - exact).abs();
        let e2 = (heading_rate_numeric(&M, x_r, 1.0, 20.0, T, 20.0, 1e-3).unwrap() - exact).abs();
        // First order: ten times smaller step, about ten times smaller error.
        assert!(e2 < 0.2 * e1 && e2 < 1e-4 * exact.abs().max(1e-3), "{e1} {e2} {exact}");
    }

    #[test]
    fn guidance_clamps_speed_and_uses_virtual_target() {
        let M = fig3();
        let limits = Limits {
            v_min: 15.0,
            v_max: 25.0,
            omega_max: 0.3,
        };
        let pose = Pose {
            x: 500.0,
            y: 100.0,
            psi: 1.0,
        };
        let p = GuidanceParams::default();
        let tp = Vector2::new(50.0, -20.0);
        let c = guidance(
            &pose,
            tp,
            Vector2::new(10.0, 0.0),
            Vector2::new(4.0, 2.0),
            &M,
            40.0,
            &limits,
            &p,
            1.0,
        )
        .unwrap();
        assert_eq!(c.u1, 25.0);
        assert!(c.u2.abs() <= 0.3);
        // Same virtual target T = (6, -2) from a different split between target and wind.
        let c2 = guidance(
            &pose,
            tp,
            Vector2::new(6.0, 0.0),
            Vector2::new(0.0, 2.0),
            &M,
            40.0,
            &limits,
            &p,
            1.0,
        )
        .unwrap();
        assert_eq!(c, c2);
        let d = desired_velocity(&M, pose.position() - tp, 1.0, 25.0, Vector2::new(6.0, -2.0), 25.0).unwrap();
        assert!((c.psi_d - d.psi_d).abs() < 1e-15 && (c.alpha - d.alpha).abs() < 1e-15);
        let fast_target = guidance(
            &pose,
            tp,
            Vector2::new(30.0, 0.0),
            Vector2::zeros(),
            &M,
            20.0,
            &limits,
            &p,
            1.0,
        );
        assert!(matches!(fast_target, Err(GuidanceError::NoPositiveRoot { .. })));
        let numeric = GuidanceParams {
            feedforward: FeedForward::Numeric,
            ..p
        };
        assert!(matches!(
            guidance(
                &pose,
                tp,
                Vector2::zeros(),
                Vector2::zeros(),
                &M,
                20.0,
                &limits,
                &numeric,
                f64::NAN
            ),
            Err(GuidanceError::InvalidTimeStep { .. })
        ));
    }

    proptest! {
        /// Theorem 1: along the scaled elliptical field alpha f', the central finite difference
        /// of V' (eq. 11) equals eq. (14), for any nonsingular M (either orientation).
        #[test]
        fn theorem_1_lyapunov_rate_matches_finite_difference(
            th in 0.0..(2.0 * PI), ph in 0.0..(2.0 * PI),
            s1 in 10.0..500.0f64, ratio in 0.05..1.0f64, reflect: bool,
            rho in 0.05..4.0f64, ang in 0.0..(2.0 * PI),
            alpha in 0.05..3.0f64, v0 in 5.0..30.0f64, r_d in 0.5..2.0f64,
        ) {
            let M = m_from(th, ph, s1, s1 * ratio, reflect);
            // Place the point by its transformed radius r' = rho r_d so inside, on and outside
            // the pattern are all covered irrespective of M's scale.
            let x_r = M * Vector2::new(ang.cos(), ang.sin()) * (rho * r_d);
            let w = ellipse_field(&M, x_r, r_d, v0).unwrap() * alpha;
            // Step so that the displacement is ~1e-5 of the transformed radius.
            let h = 1e-5 * rho * r_d / (alpha * v0);
            let vp = lyapunov(&M, x_r + w * h, r_d).unwrap();
            let vm = lyapunov(&M, x_r - w * h, r_d).unwrap();
            let fd = (vp - vm) / (2.0 * h);
            let exact = lyapunov_rate(&M, x_r, r_d, v0, alpha).unwrap();
            // Scale of the terms that cancel near the pattern, for an absolute floor.
            let r2 = (rho * r_d).powi(2);
            let scale = 4.0 * alpha * v0 * rho * r_d * (r2 + r_d * r_d);
            prop_assert!(exact <= 0.0);
            prop_assert!((fd - exact).abs() <= 1e-6 * (exact.abs() + scale),
                "fd {fd} exact {exact} scale {scale}");
        }

        /// Eq. (17): the positive root gives |alpha f + T| = v, for every field direction and
        /// magnitude and every virtual target slower than the robot; faster ones are refused.
        #[test]
        fn alpha_is_positive_root_of_eq_17(
            fa in 0.0..(2.0 * PI), fm in 1e-3..1e3f64,
            ta in 0.0..(2.0 * PI), tfrac in 0.0..0.999f64, v in 1.0..40.0f64,
        ) {
            let f = Vector2::new(fa.cos(), fa.sin()) * fm;
            let T = Vector2::new(ta.cos(), ta.sin()) * (tfrac * v);
            let alpha = speed_scale(f, T, v).unwrap();
            prop_assert!(alpha > 0.0);
            prop_assert!(((f * alpha + T).norm() - v).abs() <= 1e-12 * v);
            let too_fast = Vector2::new(ta.cos(), ta.sin()) * (v * (1.0 + tfrac));
            let refused = matches!(
                speed_scale(f, too_fast, v),
                Err(GuidanceError::NoPositiveRoot { .. })
            );
            prop_assert!(refused);
        }

        /// The analytic feed-forward equals a fine central difference of psi_d along the
        /// relative motion alpha f' (alpha re-solved at each point, as the robot sees it).
        #[test]
        fn analytic_feedforward_matches_finite_difference(
            th in 0.0..(2.0 * PI), ph in 0.0..(2.0 * PI),
            s1 in 50.0..500.0f64, ratio in 0.1..1.0f64, reflect: bool,
            rho in 0.2..5.0f64, ang in 0.0..(2.0 * PI),
            ta in 0.0..(2.0 * PI), tfrac in 0.0..0.8f64, v in 10.0..30.0f64,
        ) {
            let M = m_from(th, ph, s1, s1 * ratio, reflect);
            let x_r = M * Vector2::new(ang.cos(), ang.sin()) * rho;
            let T = Vector2::new(ta.cos(), ta.sin()) * (tfrac * v);
            let d = desired_velocity(&M, x_r, 1.0, 20.0, T, v).unwrap();
            let exact = heading_rate_analytic(&M, x_r, 1.0, 20.0, T, v).unwrap();
            let h = 1e-4 * rho * s1 * ratio / v;
            let psi = |x| desired_velocity(&M, x, 1.0, 20.0, T, v).unwrap().psi_d;
            let fd = wrap_pi(psi(x_r + d.relative * h) - psi(x_r - d.relative * h)) / (2.0 * h);
            prop_assert!((fd - exact).abs() <= 1e-5 * exact.abs() + 1e-9,
                "fd {fd} exact {exact}");
        }
    }
}
