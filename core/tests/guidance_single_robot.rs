//! The paper's single-robot example (Section III, Figs. 3-5), simulated in-process.
//!
//! Known static target at the origin (`target_vel = 0`, no wind), the Fig. 3 transform
//! `M = [[212.13, -106.07], [212.13, 106.07]]` (a 300 m x 150 m ellipse at 45 degrees) with
//! `r_d = 1`, `v0 = 20` m/s, `omega_max = 0.3` rad/s, speed band 15-25 m/s (the speed stays at
//! `v0`: no phase control with one robot), start at [800, 800] m with heading 0 (east; the paper
//! does not give it, erratum 9). The controller runs every `Ts = 1` s and its commands are held
//! over the period while the kinematics (eq. 1) are integrated with RK4 sub-steps; `d_m` (Fig. 5)
//! is checked at every sub-step, not only at the samples.
#![allow(non_snake_case)]

use standoff_core::ellipse::mahalanobis_dm;
use standoff_core::field::{FeedForward, GuidanceParams, guidance};
use standoff_core::kinematics::{Limits, Pose, integrate};
use standoff_core::nalgebra::{Matrix2, Vector2};

const TS: f64 = 1.0;
const SUBSTEPS: u32 = 10;
const V0: f64 = 20.0;

struct Trace {
    /// (t, d_m) at every sub-step.
    dm: Vec<(f64, f64)>,
    /// Largest |u2| commanded.
    max_u2: f64,
    /// Every u1 commanded.
    u1: Vec<f64>,
}

fn fig3() -> Matrix2<f64> {
    Matrix2::new(212.13, -106.07, 212.13, 106.07)
}

fn limits() -> Limits {
    Limits {
        v_min: 15.0,
        v_max: 25.0,
        omega_max: 0.3,
    }
}

fn simulate(feedforward: FeedForward, duration: f64) -> Trace {
    let M = fig3();
    let params = GuidanceParams {
        feedforward,
        ..GuidanceParams::default()
    };
    assert_eq!(params.r_d, 1.0);
    assert_eq!(params.lambda, 0.5);
    let zero = Vector2::zeros();
    let mut pose = Pose {
        x: 800.0,
        y: 800.0,
        psi: 0.0,
    };
    let mut trace = Trace {
        dm: Vec::new(),
        max_u2: 0.0,
        u1: Vec::new(),
    };
    let steps = (duration / TS).round() as usize;
    let h = TS / f64::from(SUBSTEPS);
    for k in 0..steps {
        let t = k as f64 * TS;
        let cmd = guidance(&pose, zero, zero, zero, &M, V0, &limits(), &params, TS)
            .unwrap_or_else(|e| panic!("guidance failed at t = {t}: {e}"));
        trace.max_u2 = trace.max_u2.max(cmd.u2.abs());
        trace.u1.push(cmd.u1);
        for j in 0..SUBSTEPS {
            let tj = t + f64::from(j) * h;
            trace.dm.push((tj, mahalanobis_dm(&M, pose.position(), 1.0).unwrap()));
            // Commands held over the control period (zero-order hold); one RK4 step per
            // sub-interval is the same scheme as integrate(.., TS, SUBSTEPS).
            pose = integrate(&pose, cmd.u1, cmd.u2, zero, h, 1);
        }
    }
    trace
}

fn band(trace: &Trace, from: f64) -> (f64, f64) {
    trace
        .dm
        .iter()
        .filter(|(t, _)| *t >= from)
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &(_, d)| {
            (lo.min(d), hi.max(d))
        })
}

/// First time after which |d_m| stays within `tol` for the rest of the run.
fn settle_time(trace: &Trace, tol: f64) -> f64 {
    let mut settled = f64::NAN;
    for &(t, d) in &trace.dm {
        if d.abs() > tol {
            settled = f64::NAN;
        } else if settled.is_nan() {
            settled = t;
        }
    }
    settled
}

#[test]
fn guidance_single_robot_paper_example_with_analytic_feedforward() {
    let trace = simulate(FeedForward::Analytic, 400.0);
    let (lo, hi) = band(&trace, 150.0);
    let settle = settle_time(&trace, 0.05);
    eprintln!(
        "analytic: d_m in [{lo:.5}, {hi:.5}] after 150 s; settled (|d_m| <= 0.05) at {settle} s; max |u2| {:.4}",
        trace.max_u2
    );
    // Starts well outside the pattern (r' ~ 3.8).
    assert!(trace.dm[0].1 > 10.0);
    assert!(settle <= 100.0, "not converged within 100 s (settled at {settle} s)");
    assert!(lo >= -0.05 && hi <= 0.05, "d_m band after 150 s: [{lo}, {hi}]");
    assert!(trace.max_u2 <= 0.3 + 1e-12, "|u2| exceeded omega_max: {}", trace.max_u2);
    assert!(trace.u1.iter().all(|&u| u == V0), "speed must stay at v0 for one robot");
}

#[test]
fn guidance_single_robot_paper_example_with_numeric_feedforward() {
    // The corrected eq. (15) (erratum 8), reported for comparison with the paper's Fig. 5.
    let trace = simulate(FeedForward::Numeric, 400.0);
    let (lo, hi) = band(&trace, 150.0);
    eprintln!(
        "numeric: d_m in [{lo:.5}, {hi:.5}] after 150 s; settled (|d_m| <= 0.05) at {} s; max |u2| {:.4}",
        settle_time(&trace, 0.05),
        trace.max_u2
    );
    assert!(trace.max_u2 <= 0.3 + 1e-12);
    assert!(lo > -0.5 && hi < 0.5, "numeric feed-forward diverged: [{lo}, {hi}]");
}

#[test]
fn guidance_single_robot_without_feedforward_lags_outside_the_pattern() {
    // Without psi_d' in eq. (4) the heading lags the field, so the robot is carried outside
    // the ellipse; this is what catches a missing or broken feed-forward.
    let trace = simulate(FeedForward::None, 400.0);
    let (lo, hi) = band(&trace, 150.0);
    eprintln!(
        "none: d_m in [{lo:.5}, {hi:.5}] after 150 s; max |u2| {:.4}",
        trace.max_u2
    );
    assert!(
        lo > 0.1,
        "without feed-forward d_m should sit above +0.1, got [{lo}, {hi}]"
    );
    assert!(trace.max_u2 <= 0.3 + 1e-12);
}
