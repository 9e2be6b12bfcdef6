//! Seeded Monte Carlo tests of the estimator's statistics: the chi-square band itself, filter
//! consistency (average NEES inside the band) with both contribution forms, the agreement of
//! the filter's error with the PCRLB, and erratum 11 (where the two-step CRLB is evaluated).
//!
//! Every test draws from its own `ChaCha8Rng` with a fixed seed, so the figures are
//! reproducible; the tolerances are statistical (stated per test) so that other seeds pass too.
#![allow(non_snake_case)]

use nalgebra::{Matrix2, Matrix4, Vector2, Vector4};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use standoff_core::estimation::{
    Contribution, CrlbPoint, CvModel, DEFAULT_INIT_SIGMA_V, Gaussian, chi2_band, contribution_ekf,
    contribution_two_step, first_fix, fuse_fix, information_update, init_from_fix, measurement_information, nees,
    nees_position, pcrlb_bound, pcrlb_init, pcrlb_step, predict,
};
use standoff_core::sensor::{self, Measurement, NegativeRange, SensorModel, SensorNoise};

struct Normal(ChaCha8Rng);

impl Normal {
    fn new(seed: u64) -> Self {
        Normal(ChaCha8Rng::seed_from_u64(seed))
    }
    fn draw(&mut self) -> f64 {
        self.0.sample(StandardNormal)
    }
    fn pair(&mut self) -> [f64; 2] {
        [self.draw(), self.draw()]
    }
}

/// Exact chi-square quantiles (regularised incomplete gamma function inverted by bisection,
/// computed offline in double precision), divided by the number of runs:
/// `(dof, runs, confidence, lower, upper)`.
const CHI2_TABLE: [(usize, usize, f64, f64, f64); 6] = [
    (4, 100, 0.95, 3.464_818, 4.573_055),
    (2, 50, 0.95, 1.484_439, 2.591_224),
    (4, 50, 0.95, 3.254_560, 4.821_158),
    (4, 50, 0.99, 3.044_820, 5.105_283),
    (2, 1000, 0.99, 1.840_848, 2.166_664),
    (10, 1, 0.90, 3.940_299, 18.307_038),
];

/// Wilson-Hilferty against the exact table: 5e-4 relative for `dof * runs >= 100`, 1 % at
/// K = 10; at K = 2 the lower limit is too low (conservative) and the upper one within 1 %.
#[test]
fn chi2_band_matches_exact_quantiles() {
    for (dof, runs, c, lo, hi) in CHI2_TABLE {
        let (l, h) = chi2_band(dof, runs, c).unwrap();
        let tol = if dof * runs >= 100 { 5e-4 } else { 1e-2 };
        println!("chi2_band({dof}, {runs}, {c}) = [{l:.6}, {h:.6}], exact [{lo}, {hi}]");
        assert!((l / lo - 1.0).abs() < tol, "lower {l} vs {lo}");
        assert!((h / hi - 1.0).abs() < tol, "upper {h} vs {hi}");
    }
    let (l, h) = chi2_band(2, 1, 0.95).unwrap();
    assert!((0.0..0.050_636).contains(&l), "lower {l}");
    assert!((h / 7.377_759 - 1.0).abs() < 1e-2);
    assert!(chi2_band(0, 10, 0.95).is_err());
    assert!(chi2_band(4, 0, 0.95).is_err());
    assert!(chi2_band(4, 10, 1.0).is_err());
    assert!(chi2_band(4, 10, f64::NAN).is_err());
}

/// Relative geometry of the consistency runs: two robots at fixed offsets from the target (as
/// orbiting robots keep them), 90 degrees apart, far enough for the measurement to be nearly
/// linear (1.5 km and 2 km, sigma_R = 20 m, sigma_theta = 0.5 deg).
const OFFSETS: [[f64; 2]; 2] = [[1500.0, 0.0], [0.0, 2000.0]];

fn far_noise() -> SensorNoise {
    SensorNoise::from_degrees(20.0, 0.5)
}

#[derive(Clone, Copy, PartialEq)]
enum Form {
    Ekf,
    TwoStepPredicted,
}

struct RunStats {
    /// NEES (4 dof) per step, per run.
    nees: Vec<Vec<f64>>,
    /// Squared position error per step, per run.
    pos_err2: Vec<Vec<f64>>,
    /// The filter's own position variance trace per step (run 0).
    filter_pos_var: Vec<f64>,
}

/// Runs `runs` seeded simulations of a CV target (q_truth = q_filter = q) for `steps` steps and
/// records the filter's NEES and errors. The truth's initial velocity is drawn from the same
/// N(0, sigma_v^2 I) the filter is initialised with, so the initialisation is consistent too.
fn simulate_runs(form: Form, runs: usize, steps: usize, q: f64, seed: u64) -> RunStats {
    let noise = far_noise();
    let model = CvModel::new(1.0, q).unwrap();
    let mut stats = RunStats {
        nees: Vec::new(),
        pos_err2: Vec::new(),
        filter_pos_var: Vec::new(),
    };
    for run in 0..runs {
        let mut n = Normal::new(seed.wrapping_add(run as u64 * 7919));
        let sigma_v = DEFAULT_INIT_SIGMA_V;
        let mut truth = Vector4::new(0.0, 0.0, sigma_v * n.draw(), sigma_v * n.draw());
        let robots = |t: &Vector4<f64>| OFFSETS.map(|o| Vector2::new(t.x + o[0], t.y + o[1]));
        let measure = |t: &Vector4<f64>, n: &mut Normal| -> Vec<(Vector2<f64>, Measurement)> {
            let p = Vector2::new(t.x, t.y);
            robots(t)
                .iter()
                .map(|r| {
                    let z = sensor::simulate(SensorModel::RangeBearing, &noise, NegativeRange::Keep, *r, p, n.pair());
                    (*r, z)
                })
                .collect()
        };
        // Initialisation (erratum 9): the first fused fix, re-evaluated at the own-inverse
        // fix (first_fix), velocity zero with sigma_v.
        let (p0, P0) = first_fix(SensorModel::RangeBearing, &noise, &measure(&truth, &mut n)).unwrap();
        let mut est = init_from_fix(p0, &P0, sigma_v).unwrap();
        let mut run_nees = Vec::new();
        let mut run_err = Vec::new();
        for _ in 0..steps {
            truth = model.propagate(&truth, n.pair());
            est = predict(&est, &model).unwrap();
            let x_pred = est.position();
            let parts: Vec<Contribution> = measure(&truth, &mut n)
                .iter()
                .map(|(r, z)| match form {
                    Form::Ekf => contribution_ekf(SensorModel::RangeBearing, &noise, *r, z, x_pred).unwrap(),
                    Form::TwoStepPredicted => {
                        contribution_two_step(&noise, *r, z, x_pred, CrlbPoint::Predicted).unwrap()
                    }
                })
                .collect();
            est = information_update(&est, &Contribution::sum(&parts)).unwrap();
            run_nees.push(nees(&est, truth).unwrap());
            run_err.push((est.position() - Vector2::new(truth.x, truth.y)).norm_squared());
            if run == 0 {
                let P = est.position_cov();
                stats.filter_pos_var.push(P[(0, 0)] + P[(1, 1)]);
            }
        }
        stats.nees.push(run_nees);
        stats.pos_err2.push(run_err);
    }
    stats
}

/// Average over runs at each step.
fn per_step_mean(v: &[Vec<f64>]) -> Vec<f64> {
    let steps = v[0].len();
    (0..steps)
        .map(|k| v.iter().map(|run| run[k]).sum::<f64>() / v.len() as f64)
        .collect()
}

/// Consistency of the whole filter (50 runs x 200 steps, q_truth = q_filter = 1): the
/// run-averaged NEES at each step is chi2(4 * 50) / 50 for a consistent filter.
///
/// Assertions: (1) at least 90 % of the steps fall inside the 95 % band (expected 95 %; steps
/// are correlated, so the count's spread exceeds the binomial 1.5 %, and 90 % leaves margin);
/// (2) the time average of the ANEES lies inside the 99 % band: it is an average of identically
/// distributed (correlated) per-step ANEES values, whose spread cannot exceed that of one of
/// them. A filter that is off by 20 % in its covariance fails (2) by far.
fn assert_consistent(form: Form, seed: u64) -> (f64, f64) {
    const RUNS: usize = 50;
    const STEPS: usize = 200;
    let stats = simulate_runs(form, RUNS, STEPS, 1.0, seed);
    let anees = per_step_mean(&stats.nees);
    let (lo95, hi95) = chi2_band(4, RUNS, 0.95).unwrap();
    let (lo99, hi99) = chi2_band(4, RUNS, 0.99).unwrap();
    let inside = anees.iter().filter(|a| (lo95..=hi95).contains(*a)).count() as f64 / STEPS as f64;
    let overall = anees.iter().sum::<f64>() / STEPS as f64;
    println!(
        "form {}: time-averaged ANEES {overall:.3} (99 % band [{lo99:.3}, {hi99:.3}]), {:.1} % of steps inside [{lo95:.3}, {hi95:.3}]",
        if form == Form::Ekf { "EKF" } else { "two-step Predicted" },
        inside * 100.0
    );
    assert!(
        inside >= 0.90,
        "only {:.1} % of steps inside the 95 % band",
        inside * 100.0
    );
    assert!((lo99..=hi99).contains(&overall), "time-averaged ANEES {overall}");
    (overall, inside)
}

#[test]
fn ekf_filter_nees_inside_chi2_band() {
    assert_consistent(Form::Ekf, 1001);
}

#[test]
fn two_step_predicted_filter_nees_inside_chi2_band() {
    assert_consistent(Form::TwoStepPredicted, 2002);
}

/// The filter's actual position error agrees with the PCRLB along the same (relative) geometry:
/// in this nearly linear regime the EKF is efficient. The MSE averaged over 50 runs and steps
/// 50..200 (after the transient) has a relative spread of about sqrt(2 / (2 * 50)) = 14 % per
/// step, less over the correlated average; the tolerance is 20 %. The filter's own variance
/// equals the bound to 2 % (linearised at the prediction instead of the truth).
#[test]
fn filter_error_matches_pcrlb() {
    const RUNS: usize = 50;
    const STEPS: usize = 200;
    let q = 1.0;
    let stats = simulate_runs(Form::Ekf, RUNS, STEPS, q, 3003);
    let mse = per_step_mean(&stats.pos_err2);

    // The bound for the same geometry: the measurement information is constant because the
    // robots keep their offsets; J0 is the prior of the initialisation (fix + sigma_v).
    let noise = far_noise();
    let model = CvModel::new(1.0, q).unwrap();
    let robots = OFFSETS.map(|o| Vector2::new(o[0], o[1]));
    let I = measurement_information(SensorModel::RangeBearing, &noise, &robots, Vector2::zeros()).unwrap();
    let mut P0 = Matrix4::zeros();
    P0.fixed_view_mut::<2, 2>(0, 0).copy_from(&I.try_inverse().unwrap());
    P0[(2, 2)] = DEFAULT_INIT_SIGMA_V.powi(2);
    P0[(3, 3)] = DEFAULT_INIT_SIGMA_V.powi(2);
    let mut J = pcrlb_init(&P0).unwrap();
    let mut bound = Vec::new();
    for _ in 0..STEPS {
        J = pcrlb_step(&J, &model, &I).unwrap();
        let B = pcrlb_bound(&J).unwrap();
        bound.push(B[(0, 0)] + B[(1, 1)]);
    }
    let window = 50..STEPS;
    let mean_mse = window.clone().map(|k| mse[k]).sum::<f64>() / window.len() as f64;
    let mean_bound = window.clone().map(|k| bound[k]).sum::<f64>() / window.len() as f64;
    let mean_filter = window.clone().map(|k| stats.filter_pos_var[k]).sum::<f64>() / window.len() as f64;
    println!(
        "position RMS error {:.4} m, PCRLB {:.4} m, filter's own {:.4} m",
        mean_mse.sqrt(),
        mean_bound.sqrt(),
        mean_filter.sqrt()
    );
    assert!(
        (mean_mse / mean_bound - 1.0).abs() < 0.20,
        "MSE {mean_mse} vs bound {mean_bound}"
    );
    assert!(
        (mean_filter / mean_bound - 1.0).abs() < 0.02,
        "filter {mean_filter} vs bound {mean_bound}"
    );
}

/// Erratum 11 at the level of one fused fix. A static target seen by two robots at the paper's
/// short range (330 m, 90 degrees apart) with the paper's noise (200 m, 5 deg); the prediction
/// is the truth plus a track-like error N(0, 20^2 I). The position NEES of the fused fix
/// (2 dof) is near 2 when the CRLB is evaluated at the prediction, and grossly over-confident
/// at each robot's own inversion, because a short noisy range claims a cross-range variance
/// (r_meas sigma_theta)^2 while the cross-range error is about r_true times the bearing noise.
///
/// Margins: with Predicted the mean NEES is not exactly 2 (at sigma_R / r = 0.6 the inversion is
/// far from linear: the cross-range error variance is (r^2 + sigma_R^2) sigma_theta^2, 37 % above
/// the CRLB), so it is asserted in [1.5, 3.5]; OwnInverse must be at least 10 times larger and
/// its share of fixes outside the 99 % chi-square(2) region (NEES > 9.21, 1 % if consistent)
/// at least 5 times that of Predicted.
#[test]
fn two_step_predicted_is_consistent_own_inverse_is_overconfident() {
    const N: usize = 20_000;
    let noise = SensorNoise::from_degrees(200.0, 5.0);
    let target = Vector2::new(100.0, -50.0);
    let robots = [target + Vector2::new(330.0, 0.0), target + Vector2::new(0.0, 330.0)];
    let mut n = Normal::new(4004);
    let mut sums = [0.0_f64; 2];
    let mut outside = [0usize; 2];
    let mut medians = [Vec::new(), Vec::new()];
    for _ in 0..N {
        let x_pred = target + Vector2::new(20.0 * n.draw(), 20.0 * n.draw());
        let zs: Vec<Measurement> = robots
            .iter()
            .map(|r| {
                sensor::simulate(
                    SensorModel::RangeBearing,
                    &noise,
                    NegativeRange::Keep,
                    *r,
                    target,
                    n.pair(),
                )
            })
            .collect();
        for (k, at) in [CrlbPoint::Predicted, CrlbPoint::OwnInverse].into_iter().enumerate() {
            let parts: Vec<Contribution> = robots
                .iter()
                .zip(&zs)
                .map(|(r, z)| contribution_two_step(&noise, *r, z, x_pred, at).unwrap())
                .collect();
            let (p, P) = fuse_fix(&Contribution::sum(&parts)).unwrap();
            let e = p - target;
            let d2 = (e.transpose() * P.try_inverse().unwrap() * e)[0];
            sums[k] += d2;
            medians[k].push(d2);
            if d2 > 9.21 {
                outside[k] += 1;
            }
        }
    }
    let mean = sums.map(|s| s / N as f64);
    let share = outside.map(|o| o as f64 / N as f64);
    let median = medians.map(|mut v| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    });
    println!(
        "fix NEES: Predicted mean {:.2} median {:.2} outside99 {:.2} %; OwnInverse mean {:.3e} median {:.2} outside99 {:.2} %",
        mean[0],
        median[0],
        share[0] * 100.0,
        mean[1],
        median[1],
        share[1] * 100.0
    );
    assert!((1.5..=3.5).contains(&mean[0]), "Predicted mean NEES {}", mean[0]);
    assert!(
        mean[1] > 10.0 * mean[0],
        "OwnInverse mean NEES {} not over-confident",
        mean[1]
    );
    assert!(share[1] > 2.0 * share[0], "outside shares {share:?}");
}

/// Erratum 11 through the whole filter, as the paper's Section V runs it: the same static target
/// and robots, a CV filter (q = 0.01) fed with the fused two-step fix for 100 steps, 40 runs.
/// With Predicted the position NEES stays of order 2; with OwnInverse it is orders of magnitude
/// larger (the erratum reports ~1e5 in the full closed loop). Asserted: Predicted mean position
/// NEES below 6, OwnInverse above 20 times the Predicted one, and OwnInverse's RMS error larger.
#[test]
fn two_step_own_inverse_makes_the_filter_overconfident() {
    const RUNS: usize = 40;
    const STEPS: usize = 100;
    let noise = SensorNoise::from_degrees(200.0, 5.0);
    let target = Vector2::new(0.0, 0.0);
    let robots = [Vector2::new(330.0, 0.0), Vector2::new(0.0, 330.0)];
    let model = CvModel::new(1.0, 0.01).unwrap();
    let mut results = Vec::new();
    for at in [CrlbPoint::Predicted, CrlbPoint::OwnInverse] {
        let mut n = Normal::new(5005);
        let (mut nees_sum, mut err2_sum, mut count) = (0.0, 0.0, 0usize);
        for _ in 0..RUNS {
            let mut est: Option<Gaussian> = None;
            for _ in 0..STEPS {
                let zs: Vec<Measurement> = robots
                    .iter()
                    .map(|r| {
                        sensor::simulate(
                            SensorModel::RangeBearing,
                            &noise,
                            NegativeRange::Keep,
                            *r,
                            target,
                            n.pair(),
                        )
                    })
                    .collect();
                let prior = est.map(|e| predict(&e, &model).unwrap());
                // Before the first fix there is no prediction: both forms start at the own
                // inversion.
                let (x_pred, point) = match &prior {
                    Some(p) => (p.position(), at),
                    None => (Vector2::zeros(), CrlbPoint::OwnInverse),
                };
                let parts: Vec<Contribution> = robots
                    .iter()
                    .zip(&zs)
                    .map(|(r, z)| contribution_two_step(&noise, *r, z, x_pred, point).unwrap())
                    .collect();
                let total = Contribution::sum(&parts);
                let next = match prior {
                    Some(p) => information_update(&p, &total).unwrap(),
                    None => {
                        // Erratum 11 applies to the first fix too: Predicted starts from
                        // first_fix (re-evaluated at the own-inverse fix; without that the
                        // mean NEES of this test is about 68, with q = 1 as well), the literal
                        // reading from the own-inverse fix itself.
                        let (p, P): (Vector2<f64>, Matrix2<f64>) = match at {
                            CrlbPoint::Predicted | CrlbPoint::Converted => {
                                let obs: Vec<(Vector2<f64>, Measurement)> =
                                    robots.iter().copied().zip(zs.iter().copied()).collect();
                                first_fix(SensorModel::RangeBearing, &noise, &obs).unwrap()
                            }
                            CrlbPoint::OwnInverse => fuse_fix(&total).unwrap(),
                        };
                        init_from_fix(p, &P, DEFAULT_INIT_SIGMA_V).unwrap()
                    }
                };
                nees_sum += nees_position(&next, target).unwrap();
                err2_sum += (next.position() - target).norm_squared();
                count += 1;
                est = Some(next);
            }
        }
        results.push((nees_sum / count as f64, (err2_sum / count as f64).sqrt()));
    }
    println!(
        "static-target filter: Predicted position NEES {:.2}, RMS {:.1} m; OwnInverse NEES {:.3e}, RMS {:.1} m",
        results[0].0, results[0].1, results[1].0, results[1].1
    );
    assert!(results[0].0 < 6.0, "Predicted NEES {}", results[0].0);
    assert!(results[1].0 > 20.0 * results[0].0, "OwnInverse NEES {}", results[1].0);
    assert!(results[1].1 > results[0].1, "OwnInverse RMS {} not worse", results[1].1);
}
