//! Phase coordination of N robots (eq. 18 and its ring generalisation), simulated in-process.
//!
//! 1. Points on a circle of radius R whose phase advances at `speed / R`, each point's speed from
//!    `phase::phase_speed` with the others' phases: from random starts (seeded ChaCha) the ring
//!    converges to the desired spacing (90 degrees for two, 2pi/N for more).
//! 2. For two robots, the role-symmetric `phase_speed` reproduces the literal eq. (18)
//!    (`two_robot_speeds`) trajectory when robot 1 starts as the follower.
//! 3. The whole chain — `phase_angle`, `phase_speed`, `guidance`, `integrate` — on a circular
//!    pattern with three robots.
#![allow(non_snake_case)]

use std::f64::consts::{FRAC_PI_2, PI, TAU};

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use standoff_core::angle::{wrap_2pi, wrap_pi};
use standoff_core::ellipse::mahalanobis_dm;
use standoff_core::field::{GuidanceParams, guidance};
use standoff_core::kinematics::{Limits, Pose, integrate};
use standoff_core::nalgebra::{Matrix2, Vector2};
use standoff_core::phase::{
    PhaseParams, desired_spacing, phase_angle, phase_speed, ring_gaps, spacing_error, two_robot_speeds,
};

const R: f64 = 300.0;
const V0: f64 = 20.0;

fn limits() -> Limits {
    Limits {
        v_min: 15.0,
        v_max: 25.0,
        omega_max: 0.2,
    }
}

/// One explicit-Euler step of the ring: every point's speed from the others' current phases.
fn ring_step(phases: &mut [f64], params: &PhaseParams, limits: &Limits, dt: f64) {
    let speeds: Vec<f64> = (0..phases.len())
        .map(|i| {
            let peers: Vec<f64> = phases
                .iter()
                .enumerate()
                .filter(|(j, _)| *j != i)
                .map(|(_, &p)| p)
                .collect();
            phase_speed(phases[i], &peers, params, V0, limits)
        })
        .collect();
    for (p, u) in phases.iter_mut().zip(&speeds) {
        *p = wrap_2pi(*p + u / R * dt);
    }
}

#[test]
fn guidance_ring_converges_to_desired_spacing_from_random_starts() {
    let params = PhaseParams::default();
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed_0001);
    for n in [2usize, 3, 4, 6] {
        for trial in 0..20 {
            let mut phases: Vec<f64> = (0..n).map(|_| rng.random_range(0.0..TAU)).collect();
            let start = spacing_error(&phases);
            let dt = 0.5;
            for _ in 0..(4000.0 / dt) as usize {
                ring_step(&mut phases, &params, &limits(), dt);
            }
            let err = spacing_error(&phases);
            assert!(
                err < 1e-3,
                "N = {n}, trial {trial}: spacing error {err} rad after 4000 s (start {start})"
            );
            // Every gap (ring ordered by phase) at the desired spacing; for N = 2 one gap is
            // pi/2, the other 3pi/2.
            let mut sorted = phases.clone();
            sorted.sort_by(f64::total_cmp);
            let min_gap = (0..n)
                .map(|i| wrap_2pi(sorted[(i + 1) % n] - sorted[i]))
                .fold(f64::INFINITY, f64::min);
            assert!(
                (min_gap - desired_spacing(n)).abs() < 2e-3,
                "N = {n}: min gap {min_gap}"
            );
            // At the fixed point everybody flies v0 (N >= 3) / the gap is steady (N = 2).
            for i in 0..n {
                let peers: Vec<f64> = (0..n).filter(|&j| j != i).map(|j| phases[j]).collect();
                let u = phase_speed(phases[i], &peers, &params, V0, &limits());
                assert!((u - V0).abs() < 0.02, "N = {n}: speed {u} at the fixed point");
            }
        }
    }
}

#[test]
fn guidance_ring_two_robots_follow_eq_18() {
    // Wide limits: eq. (18) itself has no saturation.
    let wide = Limits {
        v_min: 0.0,
        v_max: 100.0,
        omega_max: 1.0,
    };
    let params = PhaseParams::default();
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed_0002);
    for _ in 0..20 {
        let theta1 = rng.random_range(0.0..TAU);
        // Robot 2 ahead by (0, pi): robot 1 is the follower, as eq. (18) assumes.
        let gap = rng.random_range(0.05..(PI - 0.05));
        let mut a = [theta1, wrap_2pi(theta1 + gap)];
        let mut b = a;
        let dt = 0.5;
        for _ in 0..2000 {
            ring_step(&mut a, &params, &wide, dt);
            let (u1, u2) = two_robot_speeds(b[0], b[1], FRAC_PI_2, &params, V0);
            b = [wrap_2pi(b[0] + u1 / R * dt), wrap_2pi(b[1] + u2 / R * dt)];
            assert!(wrap_pi(a[0] - b[0]).abs() < 1e-9 && wrap_pi(a[1] - b[1]).abs() < 1e-9);
        }
        let g = wrap_2pi(b[1] - b[0]);
        assert!((g - FRAC_PI_2).abs() < 1e-6, "eq. (18) gap {g}");
    }
}

#[test]
fn guidance_ring_gaps_do_not_depend_on_peer_order() {
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed_0003);
    let params = PhaseParams::default();
    for _ in 0..200 {
        let own = rng.random_range(0.0..TAU);
        let mut peers: Vec<f64> = (0..5).map(|_| rng.random_range(0.0..TAU)).collect();
        let g = ring_gaps(own, &peers);
        let u = phase_speed(own, &peers, &params, V0, &limits());
        peers.rotate_left(2);
        peers.swap(0, 3);
        assert_eq!(g, ring_gaps(own, &peers));
        assert_eq!(u, phase_speed(own, &peers, &params, V0, &limits()));
    }
}

/// Three robots with full guidance on the pattern of `M` around a static target. Returns the
/// largest spacing error and the largest |d_m| over the last 300 s.
fn closed_loop(M: Matrix2<f64>, lim: Limits, duration: f64) -> (f64, f64) {
    let gp = GuidanceParams::default();
    let pp = PhaseParams::default();
    let zero = Vector2::zeros();
    let mut poses = [
        Pose {
            x: 800.0,
            y: 800.0,
            psi: 0.0,
        },
        Pose {
            x: 900.0,
            y: 890.0,
            psi: 0.0,
        },
        Pose {
            x: -700.0,
            y: 100.0,
            psi: 1.0,
        },
    ];
    let mut worst_dm_late: f64 = 0.0;
    let steps = duration as usize;
    let mut worst_err_late: f64 = 0.0;
    for k in 0..steps {
        let phases: Vec<f64> = poses.iter().map(|p| phase_angle(&M, p.position()).unwrap()).collect();
        if k as f64 > duration - 300.0 {
            worst_err_late = worst_err_late.max(spacing_error(&phases));
        }
        let mut next = poses;
        for i in 0..poses.len() {
            let peers: Vec<f64> = (0..poses.len()).filter(|&j| j != i).map(|j| phases[j]).collect();
            let v = phase_speed(phases[i], &peers, &pp, V0, &lim);
            let c = guidance(&poses[i], zero, zero, zero, &M, v, &lim, &gp, 1.0).unwrap();
            assert!(c.u2.abs() <= lim.omega_max + 1e-12);
            assert!((lim.v_min..=lim.v_max).contains(&c.u1));
            next[i] = integrate(&poses[i], c.u1, c.u2, zero, 1.0, 10);
        }
        poses = next;
        if k as f64 > duration - 300.0 {
            for p in &poses {
                worst_dm_late = worst_dm_late.max(mahalanobis_dm(&M, p.position(), 1.0).unwrap().abs());
            }
        }
    }
    (worst_err_late, worst_dm_late)
}

#[test]
fn guidance_ring_closed_loop_three_robots_on_a_circle() {
    let M = Matrix2::identity() * 300.0;
    let (err, dm) = closed_loop(M, limits(), 2000.0);
    eprintln!("closed loop, circle: spacing error {err:.5} rad, worst |d_m| in last 300 s {dm:.5}");
    assert!(err < 0.01, "spacing error {err}");
    assert!(dm < 0.05, "d_m {dm}");
}

#[test]
fn guidance_ring_closed_loop_three_robots_on_the_fig3_ellipse() {
    // On an ellipse the phase of M^-1 x_r does not advance uniformly at constant airspeed
    // (theta' = u / |M t(theta)|, which varies 2:1 around this 300 x 150 m pattern), and the
    // 15-25 m/s band cannot compensate fully, so the gaps breathe around 2pi/3 instead of
    // settling. Measured: RMS gap error up to 0.215 rad over the last 300 s. The bound is a
    // regression guard at that level, not a design target.
    let M = Matrix2::new(212.13, -106.07, 212.13, 106.07);
    // omega_max 0.3 rad/s as in the paper's Fig. 3-5 example: the 75 m radius of curvature at
    // the ends of the major axis needs 0.27 rad/s at 20 m/s.
    let lim = Limits {
        omega_max: 0.3,
        ..limits()
    };
    let (err, dm) = closed_loop(M, lim, 2000.0);
    eprintln!("closed loop, Fig. 3 ellipse: spacing error {err:.5} rad, worst |d_m| in last 300 s {dm:.5}");
    assert!(err < 0.25, "spacing error {err}");
    assert!(dm < 0.05, "d_m {dm}");
}
