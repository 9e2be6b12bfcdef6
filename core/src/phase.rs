//! Phase coordination of N robots on the loiter pattern by differential speed commands
//! (eq. 18, generalised to a ring of N).
//!
//! The phase of a robot is the angle of `x' = M^-1 x_r`, its position in the coordinates where
//! the pattern is the circle of radius `r_d` (eq. 10). There the motion is the circle field of
//! eq. (8), which always turns counter-clockwise, so **the phase increases for every robot
//! whatever the sign of `det M`**; only the picture in `x_r` is mirrored (clockwise) when
//! `det M < 0`. The ring is therefore ordered by increasing phase, and "ahead" always means
//! "at larger phase, modulo 2pi". Ring order is by phase, never by robot id.
//!
//! The desired spacing is `2pi/N` for `N >= 3` (the splay state), and `pi/2` for two robots:
//! two range-bearing sensors 90 degrees apart give the D-optimal geometry, while 180 degrees is
//! no better than a single sensor (both lines of sight are collinear).
//!
//! The gain `k` (m/s of airspeed per rad of phase error, times `r_d`) is not in the paper
//! (erratum 9); its default of 5 m/s/rad saturates the 15-25 m/s speed band at about one
//! radian of error.
//!
//! What it does not do: no communication (the caller collects the peers' latest phases), no
//! failure detection (a lost peer simply drops out of `peer_phases`), no speed scaling (the
//! resulting speed goes through eq. 17 in `field::guidance`).
#![allow(non_snake_case)]

use std::f64::consts::{FRAC_PI_2, PI, TAU};

use nalgebra::{Matrix2, Vector2};

use crate::angle::{wrap_2pi, wrap_pi};
use crate::field::{GuidanceError, invert};
use crate::kinematics::{Limits, clamp_keep_nan};

/// The phase angle of a robot on the pattern: the angle of `M^-1 x_r` in `[0, 2pi)`
/// (the `theta_i` of eq. 18, measured in the pattern's own circle coordinates so that it
/// advances uniformly-in-field for any ellipse). `0` at the centre.
///
/// # Errors
/// [`GuidanceError::SingularTransform`] if `M` is singular or not finite;
/// [`GuidanceError::NonFinite`] for a non-finite `x_r`.
pub fn phase_angle(M: &Matrix2<f64>, x_r: Vector2<f64>) -> Result<f64, GuidanceError> {
    circle_coordinates(M, x_r).map(angle_of)
}

/// `M^-1 x_r`: a relative position in the pattern's own circle coordinates, whose angle is the
/// phase ([`phase_angle`] = [`angle_of`] of it).
///
/// # Errors
/// As [`phase_angle`].
pub fn circle_coordinates(M: &Matrix2<f64>, x_r: Vector2<f64>) -> Result<Vector2<f64>, GuidanceError> {
    if !(x_r.x.is_finite() && x_r.y.is_finite()) {
        return Err(GuidanceError::NonFinite {
            what: "relative position x_r",
        });
    }
    Ok(invert(M).ok_or(GuidanceError::SingularTransform)? * x_r)
}

/// The angle of a vector in circle coordinates, in `[0, 2pi)`.
pub fn angle_of(xp: Vector2<f64>) -> f64 {
    wrap_2pi(xp.y.atan2(xp.x))
}

/// The desired phase spacing between neighbours for `n` robots: `0` for `n <= 1`, `pi/2` for
/// `n = 2` (D-optimal for two range-bearing sensors; `pi` would make their lines of sight
/// collinear), `2pi/n` for `n >= 3`.
pub fn desired_spacing(n: usize) -> f64 {
    match n {
        0 | 1 => 0.0,
        2 => FRAC_PI_2,
        _ => TAU / n as f64,
    }
}

/// Phase controller gains.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PhaseParams {
    /// Speed gain `k` of eq. (18), m/s per rad (per metre of `r_d`). Not given by the paper
    /// (erratum 9).
    pub k: f64,
    /// The pattern radius `r_d` of eq. (18); `1.0` because `M` carries the scale (erratum 4).
    pub r_d: f64,
}

impl Default for PhaseParams {
    fn default() -> Self {
        Self { k: 5.0, r_d: 1.0 }
    }
}

/// The two-robot speed law of eq. (18), literally:
/// `u_1 = v0 + k (theta2 - theta1 - theta_D) r_d`, `u_2 = v0 - k (theta2 - theta1 - theta_D) r_d`.
///
/// It drives `theta2 - theta1` to `+theta_D`: robot 2 is meant to lead. The phase error
/// `theta2 - theta1 - theta_D` is wrapped into `[-pi, pi)` before use, so the command does not
/// depend on how the phases happen to be represented modulo `2pi` and stays bounded by
/// `k pi r_d`; the law then has its single unstable equilibrium opposite the goal. No speed
/// limits are applied here (see [`phase_speed`]).
pub fn two_robot_speeds(theta1: f64, theta2: f64, theta_D: f64, params: &PhaseParams, v0: f64) -> (f64, f64) {
    let e = wrap_pi(theta2 - theta1 - theta_D);
    let du = params.k * e * params.r_d;
    (v0 + du, v0 - du)
}

/// The gaps to the nearest peers along the direction of motion: `(gap ahead, gap behind)`,
/// each in `[0, 2pi)`, where "ahead" is the nearest peer at larger phase (modulo `2pi`).
///
/// Independent of the order of `peer_phases`. With one peer the two gaps add to `2pi`. A peer at
/// exactly the robot's phase gives `0` for both. `None` when there are no peers.
pub fn ring_gaps(own_phase: f64, peer_phases: &[f64]) -> Option<(f64, f64)> {
    if peer_phases.is_empty() {
        return None;
    }
    // min over an unordered set is order-independent (min is commutative and associative).
    let ahead = peer_phases
        .iter()
        .map(|&p| wrap_2pi(p - own_phase))
        .fold(f64::INFINITY, f64::min);
    let behind = peer_phases
        .iter()
        .map(|&p| wrap_2pi(own_phase - p))
        .fold(f64::INFINITY, f64::min);
    Some((ahead, behind))
}

/// The airspeed that coordinates this robot's phase with its peers', clamped to
/// `[v_min, v_max]` (eq. 2). The result goes into eq. (17) as the commanded speed.
///
/// - No peers: `v0`.
/// - One peer (N = 2), eq. (18) seen from this robot, with the roles chosen by geometry: the
///   robot whose gap ahead is `<= pi` is the follower and flies `v0 + k r_d (gap_ahead - pi/2)`;
///   the other, the leader, flies `v0 - k r_d (gap_behind - pi/2)`. Both see the same gap `g`
///   between them, so this is exactly eq. (18) with the follower as robot 1 and
///   `theta_D = pi/2`; it drives the gap to 90 degrees whichever robot happens to be in front.
/// - N >= 3: `v0 + k r_d (gap_ahead - gap_behind) / 2`, a discrete-Laplacian consensus on the
///   gaps that balances every gap to `2pi/N` (the splay state).
///
/// Independent of the order of `peer_phases`. Allocation-free and linear in the number of
/// peers: two passes of `min` over the slice, no sorting (the agents call it every step).
pub fn phase_speed(own_phase: f64, peer_phases: &[f64], params: &PhaseParams, v0: f64, limits: &Limits) -> f64 {
    let kr = params.k * params.r_d;
    let u = match ring_gaps(own_phase, peer_phases) {
        None => v0,
        Some((ahead, behind)) if peer_phases.len() == 1 => {
            if ahead <= PI {
                v0 + kr * (ahead - FRAC_PI_2)
            } else {
                v0 - kr * (behind - FRAC_PI_2)
            }
        }
        Some((ahead, behind)) => v0 + kr * 0.5 * (ahead - behind),
    };
    clamp_keep_nan(u, limits.v_min, limits.v_max)
}

/// The phase-gap error reported in telemetry and the run summary, rad:
///
/// - `n >= 3`: the RMS over the ring (phases sorted) of `gap_i - 2pi/n`;
/// - `n = 2`: `|min gap - pi/2|` (the smaller of the two gaps is the one the controller steers);
/// - `n <= 1`: `0`.
///
/// Independent of the order of `phases`; zero exactly at the desired spacing. Allocates and
/// sorts a copy of `phases`: it is a telemetry metric, not on an agent's step.
pub fn spacing_error(phases: &[f64]) -> f64 {
    let n = phases.len();
    if n <= 1 {
        return 0.0;
    }
    let mut p: Vec<f64> = phases.iter().map(|&x| wrap_2pi(x)).collect();
    p.sort_by(f64::total_cmp);
    if n == 2 {
        let g = p[1] - p[0];
        return (g.min(TAU - g) - FRAC_PI_2).abs();
    }
    let want = desired_spacing(n);
    let mut sum = 0.0;
    for i in 0..n {
        let gap = if i + 1 < n {
            p[i + 1] - p[i]
        } else {
            p[0] + TAU - p[n - 1]
        };
        sum += (gap - want) * (gap - want);
    }
    (sum / n as f64).sqrt()
}

/// A stand-in for the angle of `v` that is cheap and strictly increasing with it: the
/// "diamond angle", in `[0, 4)` for `[0, 2pi)` (0 for the zero vector, as `atan2` gives).
/// Orders directions on the circle exactly as their angles do, without a transcendental call.
pub fn pseudo_angle(v: Vector2<f64>) -> f64 {
    let (x, y) = (v.x, v.y);
    let s = x.abs() + y.abs();
    if s == 0.0 {
        return 0.0;
    }
    match (y >= 0.0, x >= 0.0) {
        (true, true) => y / s,
        (true, false) => 1.0 - x / s,
        (false, false) => 2.0 - y / s,
        (false, true) => 3.0 + x / s,
    }
    .min(4.0_f64.next_down())
}

/// The peers nearest ahead and behind a robot on the ring: `(ahead, behind)` as indices into
/// `peers`, the only two [`phase_speed`] reads ([`ring_gaps`] takes the minimum over all
/// peers). `own` and `peers` are positions relative to the pattern's centre in its circle
/// coordinates (`M^-1 x_r`, as [`phase_angle`] uses). `None` without peers. With one peer both
/// are it. A phase law over N peers then costs N cheap comparisons and two `atan2`s.
pub fn ring_neighbours(own: Vector2<f64>, peers: &[Vector2<f64>]) -> Option<(usize, usize)> {
    let o = pseudo_angle(own);
    let fwd = |p: &Vector2<f64>| {
        let d = pseudo_angle(*p) - o;
        if d < 0.0 { d + 4.0 } else { d }
    };
    let mut ahead: Option<(f64, usize)> = None;
    let mut behind: Option<(f64, usize)> = None;
    for (j, p) in peers.iter().enumerate() {
        let f = fwd(p);
        // Behind: the smallest backward gap, 4 - f (a peer at the own angle is 0 both ways).
        let b = if f == 0.0 { 0.0 } else { 4.0 - f };
        if ahead.is_none_or(|(g, _)| f < g) {
            ahead = Some((f, j));
        }
        if behind.is_none_or(|(g, _)| b < g) {
            behind = Some((b, j));
        }
    }
    Some((ahead?.1, behind?.1))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The neighbours found by pseudo-angles give the phase law exactly what the angles of
    /// all peers give (a second formulation: `atan2` and `ring_gaps` over every peer).
    #[test]
    fn ring_neighbours_are_what_the_phase_law_reads() {
        let params = PhaseParams { k: 5.0, r_d: 1.0 };
        let limits = Limits {
            v_min: 15.0,
            v_max: 25.0,
            omega_max: 0.2,
        };
        let mut x = 88172645463325252_u64;
        let mut rnd = || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        };
        let angle = |v: Vector2<f64>| wrap_2pi(v.y.atan2(v.x));
        for n in 1..40 {
            for _ in 0..50 {
                let own = Vector2::new(rnd(), rnd()) * 300.0;
                let peers: Vec<Vector2<f64>> = (0..n).map(|_| Vector2::new(rnd(), rnd()) * 300.0).collect();
                let all: Vec<f64> = peers.iter().map(|p| angle(*p)).collect();
                let (a, b) = ring_neighbours(own, &peers).expect("peers");
                let near: Vec<f64> = if n == 1 { vec![all[a]] } else { vec![all[a], all[b]] };
                let th = angle(own);
                assert_eq!(ring_gaps(th, &all), ring_gaps(th, &near), "n = {n}");
                assert_eq!(
                    phase_speed(th, &all, &params, 20.0, &limits),
                    phase_speed(th, &near, &params, 20.0, &limits)
                );
            }
        }
        assert_eq!(ring_neighbours(Vector2::new(1.0, 0.0), &[]), None);
        // The pseudo-angle increases with the angle, all the way round.
        let mut last = -1.0;
        for i in 0..1000 {
            let a = std::f64::consts::TAU * i as f64 / 1000.0;
            let p = pseudo_angle(Vector2::new(a.cos(), a.sin()));
            assert!(p > last && p < 4.0, "at {a}: {p} after {last}");
            last = p;
        }
    }

    fn limits() -> Limits {
        Limits {
            v_min: 15.0,
            v_max: 25.0,
            omega_max: 0.2,
        }
    }

    #[test]
    fn phase_angle_increases_along_the_field_for_either_orientation() {
        for M in [
            Matrix2::new(212.13, -106.07, 212.13, 106.07),
            Matrix2::new(212.13, 106.07, 212.13, -106.07), // det < 0: mirrored
        ] {
            let x_r = M * Vector2::new(0.6, 0.8);
            let f = crate::field::ellipse_field(&M, x_r, 1.0, 20.0).unwrap();
            let a = phase_angle(&M, x_r).unwrap();
            let b = phase_angle(&M, x_r + f * 0.1).unwrap();
            assert!(wrap_pi(b - a) > 0.0, "det {}", M.determinant());
        }
        assert_eq!(
            phase_angle(&Matrix2::zeros(), Vector2::new(1.0, 0.0)),
            Err(GuidanceError::SingularTransform)
        );
        let a = phase_angle(&Matrix2::identity(), Vector2::new(0.0, -1.0)).unwrap();
        assert!((a - 1.5 * PI).abs() < 1e-15);
    }

    #[test]
    fn desired_spacing_values() {
        assert_eq!(desired_spacing(0), 0.0);
        assert_eq!(desired_spacing(1), 0.0);
        assert_eq!(desired_spacing(2), FRAC_PI_2);
        assert!((desired_spacing(3) - TAU / 3.0).abs() < 1e-15);
        assert!((desired_spacing(6) - PI / 3.0).abs() < 1e-15);
    }

    #[test]
    fn ring_gaps_wraps_and_ignores_order() {
        assert_eq!(ring_gaps(1.0, &[]), None);
        let (a, b) = ring_gaps(6.0, &[0.5]).unwrap();
        assert!((a - (0.5 + TAU - 6.0)).abs() < 1e-12 && (a + b - TAU).abs() < 1e-12);
        let peers = [3.0, 0.2, 5.0, 1.5];
        let g1 = ring_gaps(1.0, &peers).unwrap();
        let mut rev = peers;
        rev.reverse();
        assert_eq!(g1, ring_gaps(1.0, &rev).unwrap());
        assert!((g1.0 - 0.5).abs() < 1e-12 && (g1.1 - 0.8).abs() < 1e-12);
    }

    #[test]
    fn phase_speed_no_peers_and_clamping() {
        let p = PhaseParams::default();
        assert_eq!(phase_speed(1.0, &[], &p, 20.0, &limits()), 20.0);
        // A huge gap ahead (N >= 3): clamped to v_max; a huge gap behind: to v_min.
        assert_eq!(phase_speed(0.0, &[6.0, 6.1], &p, 20.0, &limits()), 25.0);
        assert_eq!(phase_speed(0.0, &[0.1, 0.2], &p, 20.0, &limits()), 15.0);
        // N = 2: the follower far behind speeds up to v_max, the leader slows to v_min.
        assert_eq!(phase_speed(0.0, &[3.0], &p, 20.0, &limits()), 25.0);
        assert_eq!(phase_speed(3.0, &[0.0], &p, 20.0, &limits()), 15.0);
    }

    #[test]
    fn phase_speed_is_order_independent() {
        let p = PhaseParams::default();
        let peers = [0.3, 4.0, 2.2, 5.5];
        let base = phase_speed(1.0, &peers, &p, 20.0, &limits());
        let perms = [[4.0, 0.3, 5.5, 2.2], [5.5, 2.2, 4.0, 0.3], [2.2, 5.5, 0.3, 4.0]];
        for q in perms {
            assert_eq!(base, phase_speed(1.0, &q, &p, 20.0, &limits()));
        }
    }

    #[test]
    fn two_robot_phase_speed_equals_eq_18_with_follower_as_robot_1() {
        let p = PhaseParams { k: 2.0, r_d: 1.0 };
        let wide = Limits {
            v_min: 0.0,
            v_max: 100.0,
            omega_max: 1.0,
        };
        for i in 0..50 {
            let theta1 = 0.37 * i as f64;
            // Robot 2 ahead of robot 1 by g in (0, pi): robot 1 is the follower. (At g = 0 and
            // g = pi both robots see the same gap ahead and the roles are a tie.)
            let g = PI * (i as f64 + 0.5) / 50.0;
            let theta2 = theta1 + g;
            let (u1, u2) = two_robot_speeds(theta1, theta2, FRAC_PI_2, &p, 20.0);
            let s1 = phase_speed(wrap_2pi(theta1), &[wrap_2pi(theta2)], &p, 20.0, &wide);
            let s2 = phase_speed(wrap_2pi(theta2), &[wrap_2pi(theta1)], &p, 20.0, &wide);
            assert!(
                (u1 - s1).abs() < 1e-9 && (u2 - s2).abs() < 1e-9,
                "g {g}: {u1} {s1} {u2} {s2}"
            );
        }
    }

    #[test]
    fn two_robot_speeds_is_literal_eq_18_with_wrapped_error() {
        let p = PhaseParams { k: 3.0, r_d: 2.0 };
        let (a, b) = two_robot_speeds(0.0, 1.0, 0.5, &p, 20.0);
        assert!((a - 23.0).abs() < 1e-12 && (b - 17.0).abs() < 1e-12);
        // 2pi shifts of either phase change nothing.
        let (c, d) = two_robot_speeds(TAU, 1.0 - TAU, 0.5, &p, 20.0);
        assert!((a - c).abs() < 1e-12 && (b - d).abs() < 1e-12);
    }

    #[test]
    fn spacing_error_values() {
        assert_eq!(spacing_error(&[]), 0.0);
        assert_eq!(spacing_error(&[1.0]), 0.0);
        assert!(spacing_error(&[0.1, 0.1 + FRAC_PI_2]) < 1e-12);
        assert!(spacing_error(&[6.0, 6.0 + FRAC_PI_2 - TAU]) < 1e-12);
        assert!((spacing_error(&[0.0, PI]) - FRAC_PI_2).abs() < 1e-12);
        let splay: Vec<f64> = (0..5).map(|i| 0.3 + TAU * i as f64 / 5.0).collect();
        assert!(spacing_error(&splay) < 1e-12);
        let mut shuffled = vec![splay[3], splay[0], splay[4], splay[1], splay[2]];
        assert!(spacing_error(&shuffled) < 1e-12);
        shuffled[0] += 0.3;
        // Two gaps off by +-0.3: RMS = sqrt(2 * 0.09 / 5).
        assert!((spacing_error(&shuffled) - (0.18f64 / 5.0).sqrt()).abs() < 1e-12);
    }
}
