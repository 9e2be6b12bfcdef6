//! The three measurement-to-information forms side by side in a filter with a matched Q, at
//! three loiter radii: the figures `docs/montecarlo.md` cites for why the two-step form is
//! over-confident at the standoff range and the EKF form is not.
//!
//! Two robots on a circle of radius R around the true target, 90 degrees apart, the pair turning
//! at 20 m/s / R (as loitering robots do, so the geometry sweeps every direction); the paper's
//! sensor (200 m, 5 deg); the truth a CV target with q = 0.01, the filter's q the same; the
//! start the fused first fix with velocity N(0, 20^2 I) on both sides (so the start is
//! consistent and only the form decides). 100 runs of 300 steps, seeds fixed; the figure is the
//! run-averaged 4-dof NEES, averaged over the settled steps 100..300 (the settled ANEES of
//! `standoff mc`). A consistent filter gives 4.
//!
//! The runs are seeded, so the figures are reproducible to the last digit; the stated tolerance
//! (0.3, and 1.0 for the largest figure) is the spread a change of seed gives, so the assertions
//! hold the documented figures without pinning the random stream.
#![allow(non_snake_case)]

use nalgebra::{Vector2, Vector4};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use standoff_core::estimation::{
    Contribution, CrlbPoint, CvModel, DEFAULT_INIT_SIGMA_V, chi2_band, contribution_ekf, contribution_two_step,
    first_fix, information_update, init_from_fix, nees, predict,
};
use standoff_core::sensor::{self, Measurement, NegativeRange, SensorModel, SensorNoise};

const RUNS: usize = 100;
const STEPS: usize = 300;
/// The settled steps, as `standoff mc` settles at t >= 100 s with ts = 1 s.
const SETTLED: usize = 100;
const Q: f64 = 0.01;
/// The robots' speed, for the pair's turn rate around the target.
const SPEED: f64 = 20.0;

#[derive(Clone, Copy, Debug)]
enum Form {
    /// Eqs. (23)-(24), the CRLB at the prediction (the default, erratum 11).
    TwoStep,
    /// Eq. (23) weighted by the converted fix's exact cross-range variance.
    Converted,
    /// The raw measurement linearised at the prediction.
    Ekf,
}

/// The settled ANEES of one form at loiter radius `radius`, over `RUNS` seeded runs.
fn settled_anees(form: Form, radius: f64, seed: u64) -> f64 {
    let noise = SensorNoise::from_degrees(200.0, 5.0);
    let model = CvModel::new(1.0, Q).unwrap();
    let turn = SPEED / radius;
    let mut sum = 0.0;
    for run in 0..RUNS {
        let mut rng = ChaCha8Rng::seed_from_u64(seed.wrapping_add(run as u64 * 7919));
        let mut draw = move || -> f64 { rng.sample(StandardNormal) };
        let sigma_v = DEFAULT_INIT_SIGMA_V;
        let mut truth = Vector4::new(0.0, 0.0, sigma_v * draw(), sigma_v * draw());
        let measure = |t: &Vector4<f64>, k: usize, draw: &mut dyn FnMut() -> f64| {
            let p = Vector2::new(t.x, t.y);
            let a = turn * k as f64;
            [a, a + std::f64::consts::FRAC_PI_2].map(|a| {
                let r = p + radius * Vector2::new(a.cos(), a.sin());
                let z = sensor::simulate(
                    SensorModel::RangeBearing,
                    &noise,
                    NegativeRange::Keep,
                    r,
                    p,
                    [draw(), draw()],
                );
                (r, z)
            })
        };
        let obs: [(Vector2<f64>, Measurement); 2] = measure(&truth, 0, &mut draw);
        let (p0, P0) = first_fix(SensorModel::RangeBearing, &noise, &obs).unwrap();
        let mut est = init_from_fix(p0, &P0, sigma_v).unwrap();
        for k in 1..STEPS {
            truth = model.propagate(&truth, [draw(), draw()]);
            est = predict(&est, &model).unwrap();
            let x_pred = est.position();
            let parts: Vec<Contribution> = measure(&truth, k, &mut draw)
                .iter()
                .map(|(r, z)| match form {
                    Form::TwoStep => contribution_two_step(&noise, *r, z, x_pred, CrlbPoint::Predicted).unwrap(),
                    Form::Converted => contribution_two_step(&noise, *r, z, x_pred, CrlbPoint::Converted).unwrap(),
                    Form::Ekf => contribution_ekf(SensorModel::RangeBearing, &noise, *r, z, x_pred).unwrap(),
                })
                .collect();
            est = information_update(&est, &Contribution::sum(&parts)).unwrap();
            if k >= SETTLED {
                sum += nees(&est, truth).unwrap();
            }
        }
    }
    sum / (RUNS * (STEPS - SETTLED)) as f64
}

/// `docs/montecarlo.md`, finding 2: the documented figure of each (radius, form) and its
/// tolerance. The tolerance is the spread of three other seeds (7007, 8008, 9009 gave
/// 3.88-4.19 where this seed gives 4.0-4.2, and 8.80-9.52 at 150 m for the two-step form).
const DOCUMENTED: [(f64, Form, f64, f64); 9] = [
    (150.0, Form::TwoStep, 8.74, 1.0),
    (150.0, Form::Converted, 4.25, 0.3),
    (150.0, Form::Ekf, 3.96, 0.3),
    (330.0, Form::TwoStep, 4.83, 0.3),
    (330.0, Form::Converted, 4.07, 0.3),
    (330.0, Form::Ekf, 4.01, 0.3),
    (1000.0, Form::TwoStep, 4.23, 0.3),
    (1000.0, Form::Converted, 4.15, 0.3),
    (1000.0, Form::Ekf, 4.13, 0.3),
];

/// The figures, and what the doc reads from them: at the standoff range (330 m) the two-step
/// form lies above the 95 % band of 100 runs ([3.465, 4.573], the band `standoff mc` compares
/// with) while the converted and the EKF forms lie inside it; at 1000 m all three lie inside;
/// at 150 m the two-step form is about twice the expected 4.
#[test]
fn contribution_forms_settled_anees_at_three_radii() {
    let (lo, hi) = chi2_band(4, RUNS, 0.95).unwrap();
    let mut failures = Vec::new();
    let mut got = Vec::new();
    for (radius, form, want, tol) in DOCUMENTED {
        let a = settled_anees(form, radius, 6006);
        println!("R = {radius} m, {form:?}: settled ANEES {a:.3} (documented {want} +- {tol})");
        if (a - want).abs() > tol {
            failures.push(format!("R = {radius} m, {form:?}: {a:.3}, documented {want} +- {tol}"));
        }
        got.push(a);
    }
    assert!(failures.is_empty(), "{failures:#?}");
    let inside = |a: f64| (lo..=hi).contains(&a);
    assert!(got[3] > hi, "two-step at 330 m not above the band: {}", got[3]);
    assert!(
        inside(got[4]) && inside(got[5]),
        "converted, EKF at 330 m: {:?}",
        &got[4..6]
    );
    assert!(got[6..9].iter().all(|&a| inside(a)), "1000 m: {:?}", &got[6..9]);
    assert!(
        got[0] > 2.0 * got[2],
        "150 m: two-step {} against EKF {}",
        got[0],
        got[2]
    );
}
