//! Unicycle kinematics of a robot in wind, eqs. (1)-(3) of the paper.
//!
//! The guidance layer sees each robot as a point moving with commanded airspeed `u1` along its
//! heading `psi`, drifted by the background wind `W`, and turning at the commanded rate `u2`:
//!
//! ```text
//! x'   = u1 cos(psi) + W_x
//! y'   = u1 sin(psi) + W_y          (1)
//! psi' = u2
//! ```
//!
//! Invariants: headings returned by this module are wrapped into `[0, 2pi)`; the commands are
//! held constant over an integration interval (zero-order hold, as the sampled controller of
//! the paper applies them).
//!
//! What it does not do: no actuator dynamics, no wind model (wind is an input), no limit
//! enforcement inside [`integrate`] — clamping to eq. (2) is the caller's job via
//! [`Limits::clamp`], so that a test can integrate any command it likes.

use nalgebra::Vector2;

use crate::angle::wrap_2pi;

/// A robot's planar pose: inertial position `[x, y]` (m) and heading `psi` (rad).
///
/// `psi` is the direction of the airspeed vector (the body's yaw in eq. 1), not of the
/// ground velocity; the two differ by the wind.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    /// Inertial x position, m.
    pub x: f64,
    /// Inertial y position, m.
    pub y: f64,
    /// Heading (yaw), rad; kept in `[0, 2pi)` by this module's functions.
    pub psi: f64,
}

impl Pose {
    /// The inertial position `[x, y]` as a vector.
    pub fn position(&self) -> Vector2<f64> {
        Vector2::new(self.x, self.y)
    }
}

/// Command limits of eq. (2): `0 < v_min <= u1 <= v_max` and `|u2| <= omega_max`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Limits {
    /// Minimum airspeed, m/s.
    pub v_min: f64,
    /// Maximum airspeed, m/s.
    pub v_max: f64,
    /// Maximum turn rate magnitude, rad/s.
    pub omega_max: f64,
}

impl Limits {
    /// Clamps a command pair into the admissible sets `U1 x U2` of eq. (2).
    ///
    /// Written with `max`/`min` rather than `f64::clamp`, which panics when the bounds are
    /// inverted or NaN; a malformed `Limits` therefore yields a bounded (if odd) command
    /// instead of a crash. A NaN command stays NaN so the fault is visible downstream.
    pub fn clamp(&self, u1: f64, u2: f64) -> (f64, f64) {
        let w = self.omega_max.abs();
        (clamp_keep_nan(u1, self.v_min, self.v_max), clamp_keep_nan(u2, -w, w))
    }
}

/// `max`/`min` clamp that lets a NaN value through instead of replacing it by a bound.
pub(crate) fn clamp_keep_nan(u: f64, lo: f64, hi: f64) -> f64 {
    if u.is_nan() { u } else { u.max(lo).min(hi) }
}

/// Time derivative of the pose, eq. (1): `[x', y', psi']`.
///
/// `u1` is the airspeed (m/s), `u2` the turn rate (rad/s), `wind` the background wind
/// velocity `[W_x, W_y]` (m/s).
pub fn pose_rate(pose: &Pose, u1: f64, u2: f64, wind: Vector2<f64>) -> [f64; 3] {
    let (s, c) = pose.psi.sin_cos();
    [u1 * c + wind.x, u1 * s + wind.y, u2]
}

/// Integrates eq. (1) over `dt` seconds with the commands held constant, by classical
/// fourth-order Runge-Kutta on `substeps` equal sub-intervals (`0` is treated as `1`).
///
/// The heading is integrated unwrapped (so no sub-step sees a `2pi` jump) and wrapped into
/// `[0, 2pi)` only on return. With constant commands the exact solution is a circular arc
/// plus the wind drift; RK4's local error is `O(h^5)` in the position, so a handful of
/// sub-steps per second reproduces it to far below a millimetre at the paper's speeds.
pub fn integrate(pose: &Pose, u1: f64, u2: f64, wind: Vector2<f64>, dt: f64, substeps: u32) -> Pose {
    let n = substeps.max(1);
    let h = dt / f64::from(n);
    let mut p = *pose;
    for _ in 0..n {
        let k1 = pose_rate(&p, u1, u2, wind);
        let k2 = pose_rate(&advance(&p, &k1, 0.5 * h), u1, u2, wind);
        let k3 = pose_rate(&advance(&p, &k2, 0.5 * h), u1, u2, wind);
        let k4 = pose_rate(&advance(&p, &k3, h), u1, u2, wind);
        p = Pose {
            x: p.x + h / 6.0 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0]),
            y: p.y + h / 6.0 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1]),
            psi: p.psi + h / 6.0 * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2]),
        };
    }
    Pose {
        psi: wrap_2pi(p.psi),
        ..p
    }
}

/// The exact solution of eq. (1) over `dt` with the commands held: a circular arc plus the
/// wind drift `W dt` (a straight line when `u2 = 0`), with the heading wrapped into `[0, 2pi)`.
///
/// Written as `u1 dt sinc(a/2) (cos, sin)(psi + a/2)` with `a = u2 dt`, so it stays accurate
/// as `u2` goes to zero (the radius form `u1/u2 (sin(psi+a) - sin psi)` cancels). An agent
/// uses it to say where it will be at the next step; one evaluation costs two `sin_cos`.
pub fn arc(pose: &Pose, u1: f64, u2: f64, wind: Vector2<f64>, dt: f64) -> Pose {
    let half = 0.5 * u2 * dt;
    // sin(h)/h, with its Taylor series where the quotient loses digits.
    let sinc = if half.abs() < 1e-4 {
        1.0 - half * half / 6.0
    } else {
        half.sin() / half
    };
    let chord = u1 * dt * sinc;
    let (s, c) = (pose.psi + half).sin_cos();
    Pose {
        x: pose.x + chord * c + wind.x * dt,
        y: pose.y + chord * s + wind.y * dt,
        psi: wrap_2pi(pose.psi + u2 * dt),
    }
}

/// One Euler-style stage `p + h k` of the RK4 scheme (heading left unwrapped).
fn advance(p: &Pose, k: &[f64; 3], h: f64) -> Pose {
    Pose {
        x: p.x + h * k[0],
        y: p.y + h * k[1],
        psi: p.psi + h * k[2],
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::TAU;

    /// Closed-form solution of eq. (1) for constant commands: a circular arc of radius
    /// `u1 / u2` (a straight line when `u2 = 0`) plus the wind drift `W t`.
    fn exact(p0: &Pose, u1: f64, u2: f64, w: Vector2<f64>, t: f64) -> Pose {
        let psi = p0.psi + u2 * t;
        let (dx, dy) = if u2.abs() < 1e-300 {
            (u1 * t * p0.psi.cos(), u1 * t * p0.psi.sin())
        } else {
            let r = u1 / u2;
            (r * (psi.sin() - p0.psi.sin()), -r * (psi.cos() - p0.psi.cos()))
        };
        Pose {
            x: p0.x + dx + w.x * t,
            y: p0.y + dy + w.y * t,
            psi: wrap_2pi(psi),
        }
    }

    fn angle_close(a: f64, b: f64, tol: f64) -> bool {
        crate::angle::wrap_pi(a - b).abs() < tol
    }

    #[test]
    fn rk4_matches_circular_arc_with_wind() {
        let p0 = Pose {
            x: 800.0,
            y: -120.0,
            psi: 5.9,
        };
        let w = Vector2::new(3.0, -4.5);
        for &(u1, u2) in &[(20.0, 0.3), (15.0, -0.2), (25.0, 0.0), (18.0, 1e-4)] {
            // Ten seconds in one call (three radians of heading change for u2 = 0.3).
            let got = integrate(&p0, u1, u2, w, 10.0, 100);
            let want = exact(&p0, u1, u2, w, 10.0);
            assert!((got.x - want.x).abs() < 1e-7, "x {} vs {}", got.x, want.x);
            assert!((got.y - want.y).abs() < 1e-7, "y {} vs {}", got.y, want.y);
            assert!(angle_close(got.psi, want.psi, 1e-12));
            assert!((0.0..TAU).contains(&got.psi));
        }
    }

    /// The closed form the agents use is the radius form of the arc (a second formulation)
    /// and RK4's limit, down to turn rates where the radius form cancels.
    #[test]
    fn the_arc_is_the_exact_solution() {
        let w = Vector2::new(-2.0, 6.5);
        for &(psi, u1, u2) in &[
            (0.3, 20.0, 0.2),
            (4.0, 15.0, -0.19),
            (2.0, 25.0, 0.0),
            (6.1, 18.0, 3e-5),
        ] {
            let p0 = Pose {
                x: -50.0,
                y: 700.0,
                psi,
            };
            let got = arc(&p0, u1, u2, w, 1.0);
            let want = exact(&p0, u1, u2, w, 1.0);
            let rk4 = integrate(&p0, u1, u2, w, 1.0, 50);
            for (a, b) in [(got.x, want.x), (got.y, want.y), (got.x, rk4.x), (got.y, rk4.y)] {
                assert!((a - b).abs() < 1e-9, "{a} vs {b} at u2 = {u2}");
            }
            assert!(angle_close(got.psi, want.psi, 1e-14) && (0.0..TAU).contains(&got.psi));
        }
    }

    #[test]
    fn rk4_error_is_fourth_order() {
        // Halving the sub-step must cut the position error by about 2^4 = 16.
        let p0 = Pose {
            x: 0.0,
            y: 0.0,
            psi: 0.4,
        };
        let w = Vector2::new(1.0, 2.0);
        let want = exact(&p0, 20.0, 0.3, w, 10.0);
        let err = |n| {
            let got = integrate(&p0, 20.0, 0.3, w, 10.0, n);
            (got.x - want.x).hypot(got.y - want.y)
        };
        let ratio = err(10) / err(20);
        assert!((12.0..20.0).contains(&ratio), "error ratio {ratio}");
    }

    #[test]
    fn chained_steps_equal_one_long_step() {
        // Commands held over the whole interval: ten 1-s steps must equal one 10-s arc.
        let p0 = Pose {
            x: 0.0,
            y: 0.0,
            psi: 0.0,
        };
        let w = Vector2::new(-2.0, 1.0);
        let mut p = p0;
        for _ in 0..10 {
            p = integrate(&p, 20.0, 0.25, w, 1.0, 8);
        }
        let want = exact(&p0, 20.0, 0.25, w, 10.0);
        assert!((p.x - want.x).abs() < 1e-7 && (p.y - want.y).abs() < 1e-7);
        assert!(angle_close(p.psi, want.psi, 1e-12));
    }

    #[test]
    fn zero_substeps_is_one_substep_and_heading_is_wrapped() {
        let p0 = Pose {
            x: 1.0,
            y: 2.0,
            psi: 6.2,
        };
        let a = integrate(&p0, 20.0, 0.3, Vector2::zeros(), 1.0, 0);
        let b = integrate(&p0, 20.0, 0.3, Vector2::zeros(), 1.0, 1);
        assert_eq!(a, b);
        assert!((0.0..TAU).contains(&a.psi));
        assert!(angle_close(a.psi, 6.5, 1e-12));
    }

    #[test]
    fn pose_rate_is_eq_1() {
        let p = Pose {
            x: 0.0,
            y: 0.0,
            psi: std::f64::consts::FRAC_PI_2,
        };
        let r = pose_rate(&p, 20.0, -0.1, Vector2::new(1.0, 2.0));
        assert!((r[0] - 1.0).abs() < 1e-12 && (r[1] - 22.0).abs() < 1e-12);
        assert_eq!(r[2], -0.1);
    }

    #[test]
    fn limits_clamp_eq_2() {
        let l = Limits {
            v_min: 15.0,
            v_max: 25.0,
            omega_max: 0.3,
        };
        assert_eq!(l.clamp(30.0, -1.0), (25.0, -0.3));
        assert_eq!(l.clamp(10.0, 1.0), (15.0, 0.3));
        assert_eq!(l.clamp(20.0, 0.1), (20.0, 0.1));
        assert!(l.clamp(f64::NAN, 0.0).0.is_nan());
        // Inverted bounds must not panic (f64::clamp would).
        let bad = Limits {
            v_min: 25.0,
            v_max: 15.0,
            omega_max: -0.3,
        };
        let (u1, u2) = bad.clamp(20.0, 1.0);
        assert!(u1.is_finite() && (u2 - 0.3).abs() < 1e-15);
    }
}
