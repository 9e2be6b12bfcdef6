//! The Monte Carlo statistics: a pure function of the parsed runs ([`statistics`]), no IO.
//! Per step across the runs: the RMSE of agent 0 and of every alive agent, the posterior
//! Cramer-Rao bound along each run's actual trajectory (from the truth, and from agent 0's
//! first posterior), the average NEES and its chi-square band, the phase-spacing error; over
//! the settled window the same pooled, the standoff violations and the phase statistics.
//!
//! Invariants: the runs are ordered by seed here, and every sum runs in (seed, step, agent)
//! order, so the same runs give the same digits whatever order they came in. Means, RMS and
//! percentiles come from [`crate::stats`] only.
#![allow(non_snake_case)]

use std::collections::BTreeMap;

use standoff_bridge::scenario::{sensor_model, sensor_noise};
use standoff_core::estimation::{self, CvModel, EstimationError, Gaussian};
use standoff_core::nalgebra::{Matrix2, Matrix4, Vector2, Vector4};
use standoff_core::phase;
use standoff_core::sensor::{SensorModel, SensorNoise};
use standoff_launch::report;
use standoff_protocol::scenario::Scenario;

use super::{NEES_CONFIDENCE, NEES_DOF};
use crate::stats::{mean_of_sum, percentile, rms_of_sum};

/// One agent's telemetry row, as far as the statistics need it.
#[derive(Debug, Clone, PartialEq)]
pub struct AgentRow {
    /// Agent id.
    pub agent: u32,
    /// The agent answered this step (`alive = 1`).
    pub alive: bool,
    /// The robot's true position, m.
    pub robot: Vector2<f64>,
    /// True target state `[x, y, vx, vy]`.
    pub target: Vector4<f64>,
    /// The agent's estimate after its update (NaN when it has none).
    pub est: Vector4<f64>,
    /// Its full covariance (state order `[x, y, vx, vy]`).
    pub cov: Matrix4<f64>,
    /// Phase angle on the pattern, rad (NaN when undefined).
    pub phase: f64,
}

/// The rows of one step, sorted by agent id.
#[derive(Debug, Clone, PartialEq)]
pub struct StepRows {
    /// Step number k.
    pub step: u64,
    /// Simulated time, s.
    pub t: f64,
    /// One row per agent.
    pub rows: Vec<AgentRow>,
}

/// One parsed run: its seed and its steps in increasing order.
#[derive(Debug, Clone, PartialEq)]
pub struct RunData {
    /// The run's seed.
    pub seed: u64,
    /// Steps, increasing (gaps are allowed: rows the recorder lost).
    pub steps: Vec<StepRows>,
}

/// What the statistics need from the scenario.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct McConfig {
    /// The filter's CV model (its Q: the bound is for the model the filter assumes).
    pub cv: CvModel,
    /// Sensor model.
    pub model: SensorModel,
    /// Sensor noise.
    pub noise: SensorNoise,
    /// Fisher information of the filter's initial prior, before the first measurement: the
    /// velocity prior `I / init_sigma_v^2`, and for sensors that start from a cue also the
    /// position prior `I / prior_sigma^2` (a range-bearing filter starts from its first fix,
    /// a flat position prior).
    pub prior_information: Matrix4<f64>,
    /// Standoff distance r_off, m.
    pub r_off: f64,
    /// Start of the settled window, s.
    pub settle_t: f64,
    /// Confidence of the NEES band.
    pub confidence: f64,
}

impl McConfig {
    /// The configuration of a validated scenario.
    ///
    /// # Errors
    /// [`EstimationError::InvalidParameter`] if `ts` or the filter's q is invalid (validated
    /// scenarios have neither).
    pub fn from_scenario(s: &Scenario) -> Result<Self, EstimationError> {
        let model = sensor_model(s.sensor.model);
        let vi = 1.0 / s.estimator.init_sigma_v.powi(2);
        let pi = if model == SensorModel::RangeBearing {
            0.0
        } else {
            1.0 / s.estimator.prior_sigma.powi(2)
        };
        Ok(Self {
            cv: CvModel::new(s.ts, s.estimator.q)?,
            model,
            noise: sensor_noise(s),
            prior_information: Matrix4::from_diagonal(&Vector4::new(pi, pi, vi, vi)),
            r_off: s.guidance.standoff,
            settle_t: report::SETTLE_T,
            confidence: NEES_CONFIDENCE,
        })
    }
}

/// Statistics of one step across the runs. RMSEs are over the runs whose agent 0 answered
/// (`runs`), or over every alive agent of every run (`_all`); bounds are
/// `sqrt(mean over runs of trace(block of J^-1))`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepStats {
    /// Step number.
    pub step: u64,
    /// Simulated time, s.
    pub t: f64,
    /// Runs whose agent 0 has an estimate at this step.
    pub runs: usize,
    /// Position RMSE of agent 0, m.
    pub rmse_pos: f64,
    /// Velocity RMSE of agent 0, m/s.
    pub rmse_vel: f64,
    /// Position RMSE pooled over every alive agent, m.
    pub rmse_pos_all: f64,
    /// Velocity RMSE pooled over every alive agent, m/s.
    pub rmse_vel_all: f64,
    /// PCRLB position RMSE bound (J0 from the prior and the first measurements at the truth), m.
    pub pcrlb_pos: f64,
    /// PCRLB velocity RMSE bound, m/s.
    pub pcrlb_vel: f64,
    /// The same bound with J0 from agent 0's first posterior covariance, m.
    pub pcrlb_pos_post: f64,
    /// Velocity bound with J0 from the first posterior, m/s.
    pub pcrlb_vel_post: f64,
    /// Average NEES of agent 0 (4 dof, full covariance).
    pub nees: f64,
    /// Lower limit of the NEES band for `nees_runs` runs.
    pub nees_lo: f64,
    /// Upper limit of the NEES band.
    pub nees_hi: f64,
    /// Runs in the NEES average (agent 0 estimate with a positive definite covariance).
    pub nees_runs: usize,
    /// Mean phase-spacing error over the runs with at least two alive agents, deg.
    pub spacing_err_deg: f64,
}

/// Averages over the settled window (`t >= settle_t`), pooled over runs and steps:
/// `RMSE = sqrt(sum e^2 / n)`, bound `sqrt(mean trace)`, NEES the plain mean.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Settled {
    /// Agent 0 position RMSE, m.
    pub rmse_pos: f64,
    /// Agent 0 velocity RMSE, m/s.
    pub rmse_vel: f64,
    /// Pooled position RMSE over alive agents, m.
    pub rmse_pos_all: f64,
    /// Pooled velocity RMSE over alive agents, m/s.
    pub rmse_vel_all: f64,
    /// PCRLB position bound, m.
    pub pcrlb_pos: f64,
    /// PCRLB velocity bound, m/s.
    pub pcrlb_vel: f64,
    /// PCRLB position bound with J0 from the first posterior, m.
    pub pcrlb_pos_post: f64,
    /// PCRLB velocity bound with J0 from the first posterior, m/s.
    pub pcrlb_vel_post: f64,
    /// Mean NEES of agent 0.
    pub nees: f64,
    /// NEES band for one step's average over all the runs (lower).
    pub nees_lo: f64,
    /// NEES band (upper).
    pub nees_hi: f64,
    /// Share of settled steps whose average NEES lies inside its band (about 0.95 when
    /// consistent).
    pub nees_share_inside: f64,
    /// Mean NEES before the settled window.
    pub nees_early: f64,
    /// Average NEES at the first step (the filter's initialisation).
    pub nees_first: f64,
}

/// Standoff statistics: the distance of every robot (alive or not: the vehicle still flies) to
/// the true target.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StandoffStats {
    /// Share of runs in which some robot came inside r_off at some step.
    pub runs_inside: f64,
    /// The same, counting only settled steps.
    pub runs_inside_settled: f64,
    /// Share of robot-steps inside r_off (time share).
    pub time_inside: f64,
    /// Smallest separation over all runs, m.
    pub worst_separation: f64,
    /// The seed of that run.
    pub worst_seed: Option<u64>,
    /// Mean over runs of each run's smallest separation, m.
    pub mean_min_separation: f64,
}

/// Phase-spacing error over settled steps (`core::phase::spacing_error` of the alive agents'
/// phases, per run and step), deg.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PhaseStats {
    /// Mean, deg.
    pub mean_deg: f64,
    /// 95th percentile (nearest rank), deg.
    pub p95_deg: f64,
    /// Number of (run, step) samples.
    pub samples: usize,
}

/// Everything [`statistics`] computes.
#[derive(Debug, Clone, PartialEq)]
pub struct McStats {
    /// Runs analysed.
    pub runs: usize,
    /// Per step, increasing.
    pub steps: Vec<StepStats>,
    /// Settled averages.
    pub settled: Settled,
    /// Standoff statistics.
    pub standoff: StandoffStats,
    /// Phase statistics.
    pub phase: PhaseStats,
    /// Numerical trouble met on the way (seed and step named), in seed order.
    pub warnings: Vec<String>,
}

/// Per-step sums, in run order.
#[derive(Debug, Clone, Copy, Default)]
struct StepAcc {
    t: f64,
    n0: usize,
    sp0: f64,
    sv0: f64,
    n_all: usize,
    sp_all: f64,
    sv_all: f64,
    nb: usize,
    bp: f64,
    bv: f64,
    nb_post: usize,
    bp_post: f64,
    bv_post: f64,
    nn: usize,
    nees: f64,
    nsp: usize,
    sp_deg: f64,
}

/// Where the PCRLB recursion starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum BoundStart {
    /// `J0 = prior information + measurement information at the true target` of the first
    /// step: the bound for an estimator that knows what the filter knows at the start.
    Truth,
    /// `J0 = P0^-1` of agent 0's first posterior: the filter's own claim, which inherits its
    /// initialisation's over-confidence (erratum 11).
    FirstPosterior,
}

fn embed(I: &Matrix2<f64>) -> Matrix4<f64> {
    let mut M = Matrix4::zeros();
    M.fixed_view_mut::<2, 2>(0, 0).copy_from(I);
    M
}

fn finite4(v: &Vector4<f64>) -> bool {
    v.iter().all(|c| c.is_finite())
}

/// Measurement information of the alive robots of a step about the true target position.
fn step_information(cfg: &McConfig, s: &StepRows) -> Result<Matrix2<f64>, EstimationError> {
    let Some(first) = s.rows.first() else {
        return Ok(Matrix2::zeros());
    };
    let at = Vector2::new(first.target[0], first.target[1]);
    let robots: Vec<Vector2<f64>> = s
        .rows
        .iter()
        .filter(|r| r.alive && r.robot.iter().all(|c| c.is_finite()))
        .map(|r| r.robot)
        .collect();
    estimation::measurement_information(cfg.model, &cfg.noise, &robots, at)
}

fn agent0(s: &StepRows) -> Option<&AgentRow> {
    s.rows.iter().find(|r| r.agent == 0 && r.alive && finite4(&r.est))
}

/// Position and velocity traces of the bound `J^-1` along one run, one entry per step of the
/// run (`None` before the recursion starts or after it failed), and what went wrong.
fn bound_along(cfg: &McConfig, run: &RunData, start: BoundStart) -> (Vec<Option<(f64, f64)>>, Option<String>) {
    let mut out = vec![None; run.steps.len()];
    let mut J: Option<(u64, Matrix4<f64>)> = None;
    for (i, s) in run.steps.iter().enumerate() {
        let next = (|| -> Result<Option<Matrix4<f64>>, EstimationError> {
            let I = step_information(cfg, s)?;
            match J {
                None => match start {
                    BoundStart::Truth => Ok(Some(cfg.prior_information + embed(&I))),
                    BoundStart::FirstPosterior => match agent0(s) {
                        Some(r) => Ok(Some(estimation::pcrlb_init(&r.cov)?)),
                        None => Ok(None),
                    },
                },
                Some((k, mut J)) => {
                    // Steps the recorder lost carry no information here (the filter had it),
                    // which loosens the bound over the gap; it is reported, not hidden.
                    for _ in k + 1..s.step {
                        J = estimation::pcrlb_step(&J, &cfg.cv, &Matrix2::zeros())?;
                    }
                    Ok(Some(estimation::pcrlb_step(&J, &cfg.cv, &I)?))
                }
            }
        })();
        let bound = next.and_then(|Jn| match Jn {
            Some(Jn) => {
                let B = estimation::pcrlb_bound(&Jn)?;
                Ok(Some((Jn, B)))
            }
            None => Ok(None),
        });
        match bound {
            Ok(Some((Jn, B))) => {
                out[i] = Some((B[(0, 0)] + B[(1, 1)], B[(2, 2)] + B[(3, 3)]));
                J = Some((s.step, Jn));
            }
            Ok(None) => {}
            Err(e) => {
                let what = match start {
                    BoundStart::Truth => "PCRLB",
                    BoundStart::FirstPosterior => "PCRLB (J0 from first posterior)",
                };
                return (
                    out,
                    Some(format!("seed {}: {what} stopped at step {}: {e}", run.seed, s.step)),
                );
            }
        }
    }
    (out, None)
}

/// The Monte Carlo statistics of parsed runs (pure: no IO). The runs are ordered by seed here,
/// so the caller's order does not matter.
pub fn statistics(cfg: &McConfig, runs: &[RunData]) -> McStats {
    let mut order: Vec<&RunData> = runs.iter().collect();
    order.sort_by_key(|r| r.seed);
    let mut acc: BTreeMap<u64, StepAcc> = BTreeMap::new();
    let mut warnings = Vec::new();
    let mut nees_invalid = 0usize;
    let mut phase_settled: Vec<f64> = Vec::new();
    let (mut runs_in, mut runs_in_settled) = (0usize, 0usize);
    let (mut rows_in, mut rows_total) = (0usize, 0usize);
    let mut worst = (f64::INFINITY, None);
    let (mut min_sep_sum, mut min_sep_n) = (0.0, 0usize);

    for run in &order {
        let (bound, w) = bound_along(cfg, run, BoundStart::Truth);
        warnings.extend(w);
        let (bound_post, w) = bound_along(cfg, run, BoundStart::FirstPosterior);
        warnings.extend(w);
        let (mut inside, mut inside_settled) = (false, false);
        let mut run_min = f64::INFINITY;
        for (i, s) in run.steps.iter().enumerate() {
            let a = acc.entry(s.step).or_default();
            a.t = s.t;
            let settled = s.t >= cfg.settle_t;
            if let Some(r) = agent0(s) {
                let e = r.target - r.est;
                a.n0 += 1;
                a.sp0 += e[0] * e[0] + e[1] * e[1];
                a.sv0 += e[2] * e[2] + e[3] * e[3];
                match Gaussian::new(r.est, r.cov).and_then(|g| estimation::nees(&g, r.target)) {
                    Ok(v) => {
                        a.nn += 1;
                        a.nees += v;
                    }
                    Err(_) => nees_invalid += 1,
                }
            }
            let mut phases = Vec::with_capacity(s.rows.len());
            for r in &s.rows {
                let sep = (r.robot - Vector2::new(r.target[0], r.target[1])).norm();
                if sep.is_finite() {
                    rows_total += 1;
                    run_min = run_min.min(sep);
                    if sep < cfg.r_off {
                        rows_in += 1;
                        inside = true;
                        inside_settled |= settled;
                    }
                }
                if !r.alive || !finite4(&r.est) {
                    continue;
                }
                let e = r.target - r.est;
                a.n_all += 1;
                a.sp_all += e[0] * e[0] + e[1] * e[1];
                a.sv_all += e[2] * e[2] + e[3] * e[3];
                if r.phase.is_finite() {
                    phases.push(r.phase);
                }
            }
            if phases.len() >= 2 {
                let e = phase::spacing_error(&phases).to_degrees();
                a.nsp += 1;
                a.sp_deg += e;
                if settled {
                    phase_settled.push(e);
                }
            }
            if let Some(Some((p, v))) = bound.get(i) {
                a.nb += 1;
                a.bp += p;
                a.bv += v;
            }
            if let Some(Some((p, v))) = bound_post.get(i) {
                a.nb_post += 1;
                a.bp_post += p;
                a.bv_post += v;
            }
        }
        runs_in += usize::from(inside);
        runs_in_settled += usize::from(inside_settled);
        if run_min.is_finite() {
            min_sep_sum += run_min;
            min_sep_n += 1;
            if run_min < worst.0 {
                worst = (run_min, Some(run.seed));
            }
        }
    }
    if nees_invalid > 0 {
        warnings.push(format!(
            "{nees_invalid} agent-0 estimates without a positive definite covariance left out of the NEES"
        ));
    }

    let band = |n: usize| {
        if n == 0 {
            (f64::NAN, f64::NAN)
        } else {
            estimation::chi2_band(NEES_DOF, n, cfg.confidence).unwrap_or((f64::NAN, f64::NAN))
        }
    };
    let steps: Vec<StepStats> = acc
        .iter()
        .map(|(&step, a)| {
            let (lo, hi) = band(a.nn);
            StepStats {
                step,
                t: a.t,
                runs: a.n0,
                rmse_pos: rms_of_sum(a.sp0, a.n0),
                rmse_vel: rms_of_sum(a.sv0, a.n0),
                rmse_pos_all: rms_of_sum(a.sp_all, a.n_all),
                rmse_vel_all: rms_of_sum(a.sv_all, a.n_all),
                pcrlb_pos: rms_of_sum(a.bp, a.nb),
                pcrlb_vel: rms_of_sum(a.bv, a.nb),
                pcrlb_pos_post: rms_of_sum(a.bp_post, a.nb_post),
                pcrlb_vel_post: rms_of_sum(a.bv_post, a.nb_post),
                nees: mean_of_sum(a.nees, a.nn),
                nees_lo: lo,
                nees_hi: hi,
                nees_runs: a.nn,
                spacing_err_deg: mean_of_sum(a.sp_deg, a.nsp),
            }
        })
        .collect();

    let mut tot = StepAcc::default();
    let (mut early_nees, mut early_n) = (0.0, 0usize);
    let (mut settled_steps, mut settled_inside) = (0usize, 0usize);
    for (a, st) in acc.values().zip(&steps) {
        if a.t < cfg.settle_t {
            early_nees += a.nees;
            early_n += a.nn;
            continue;
        }
        tot.n0 += a.n0;
        tot.sp0 += a.sp0;
        tot.sv0 += a.sv0;
        tot.n_all += a.n_all;
        tot.sp_all += a.sp_all;
        tot.sv_all += a.sv_all;
        tot.nb += a.nb;
        tot.bp += a.bp;
        tot.bv += a.bv;
        tot.nb_post += a.nb_post;
        tot.bp_post += a.bp_post;
        tot.bv_post += a.bv_post;
        tot.nn += a.nn;
        tot.nees += a.nees;
        if a.nn > 0 {
            settled_steps += 1;
            settled_inside += usize::from(st.nees >= st.nees_lo && st.nees <= st.nees_hi);
        }
    }
    let (lo, hi) = band(order.len());
    let settled = Settled {
        rmse_pos: rms_of_sum(tot.sp0, tot.n0),
        rmse_vel: rms_of_sum(tot.sv0, tot.n0),
        rmse_pos_all: rms_of_sum(tot.sp_all, tot.n_all),
        rmse_vel_all: rms_of_sum(tot.sv_all, tot.n_all),
        pcrlb_pos: rms_of_sum(tot.bp, tot.nb),
        pcrlb_vel: rms_of_sum(tot.bv, tot.nb),
        pcrlb_pos_post: rms_of_sum(tot.bp_post, tot.nb_post),
        pcrlb_vel_post: rms_of_sum(tot.bv_post, tot.nb_post),
        nees: mean_of_sum(tot.nees, tot.nn),
        nees_lo: lo,
        nees_hi: hi,
        nees_share_inside: mean_of_sum(settled_inside as f64, settled_steps),
        nees_early: mean_of_sum(early_nees, early_n),
        nees_first: steps.first().map_or(f64::NAN, |s| s.nees),
    };
    phase_settled.sort_by(f64::total_cmp);
    let n = order.len();
    McStats {
        runs: n,
        steps,
        settled,
        standoff: StandoffStats {
            runs_inside: mean_of_sum(runs_in as f64, n),
            runs_inside_settled: mean_of_sum(runs_in_settled as f64, n),
            time_inside: mean_of_sum(rows_in as f64, rows_total),
            worst_separation: if worst.0.is_finite() { worst.0 } else { f64::NAN },
            worst_seed: worst.1,
            mean_min_separation: mean_of_sum(min_sep_sum, min_sep_n),
        },
        phase: PhaseStats {
            mean_deg: mean_of_sum(phase_settled.iter().sum(), phase_settled.len()),
            p95_deg: percentile(&phase_settled, 0.95),
            samples: phase_settled.len(),
        },
        warnings,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use standoff_core::sensor;

    fn cfg(q: f64) -> McConfig {
        let vi = 1.0 / 400.0;
        McConfig {
            cv: CvModel::new(1.0, q).unwrap(),
            model: SensorModel::RangeBearing,
            noise: SensorNoise::from_degrees(200.0, 5.0),
            prior_information: Matrix4::from_diagonal(&Vector4::new(0.0, 0.0, vi, vi)),
            r_off: 300.0,
            settle_t: 100.0,
            confidence: 0.95,
        }
    }

    fn row(agent: u32, robot: [f64; 2], target: Vector4<f64>, est: Vector4<f64>, cov: Matrix4<f64>) -> AgentRow {
        AgentRow {
            agent,
            alive: true,
            robot: Vector2::new(robot[0], robot[1]),
            target,
            est,
            cov,
            phase: 0.0,
        }
    }

    /// A straight target at 10 m/s, two robots on fixed circles; the estimate is the truth plus
    /// a given error.
    fn synthetic(seed: u64, steps: u64, err: impl Fn(u64) -> Vector4<f64>) -> RunData {
        let steps = (0..steps)
            .map(|k| {
                let t = k as f64;
                let target = Vector4::new(10.0 * t, 0.0, 10.0, 0.0);
                let a = 0.05 * t;
                let r0 = [target[0] + 500.0 * a.cos(), 500.0 * a.sin()];
                let r1 = [target[0] - 400.0 * a.sin(), 400.0 * a.cos()];
                let e = err(k);
                let cov = Matrix4::identity() * 4.0;
                StepRows {
                    step: k,
                    t,
                    rows: vec![row(0, r0, target, target + e, cov), row(1, r1, target, target - e, cov)],
                }
            })
            .collect();
        RunData { seed, steps }
    }

    #[test]
    fn rmse_and_nees_average_over_runs() {
        // Run A: error (3, 4, 0, 0) -> |e_p|^2 = 25, NEES = 25/4; run B: (0, 0, 1, 0) -> 1, 1/4.
        let a = synthetic(7, 3, |_| Vector4::new(3.0, 4.0, 0.0, 0.0));
        let b = synthetic(2, 3, |_| Vector4::new(0.0, 0.0, 1.0, 0.0));
        let st = statistics(&cfg(1.0), &[a.clone(), b.clone()]);
        assert_eq!(st.steps.len(), 3);
        for s in &st.steps {
            assert_eq!(s.runs, 2);
            assert!((s.rmse_pos - 12.5f64.sqrt()).abs() < 1e-12);
            assert!((s.rmse_vel - 0.5f64.sqrt()).abs() < 1e-12);
            // Agent 1 has the opposite error: the pooled RMSE is the same.
            assert!((s.rmse_pos_all - s.rmse_pos).abs() < 1e-12);
            assert!((s.nees - (25.0 / 4.0 + 0.25) / 2.0).abs() < 1e-12);
            let (lo, hi) = estimation::chi2_band(4, 2, 0.95).unwrap();
            assert_eq!((s.nees_lo, s.nees_hi), (lo, hi));
        }
        // Order of the input does not matter, bit for bit (Debug text: NaN != NaN, and the
        // settled window of this short run is empty).
        assert_eq!(format!("{st:?}"), format!("{:?}", statistics(&cfg(1.0), &[b, a])));
    }

    #[test]
    fn pcrlb_along_a_trajectory_is_the_kalman_covariance() {
        // With H = [I 0] and R_k the CRLB at the truth, the PCRLB recursion is the Kalman
        // filter's covariance recursion: run a Kalman filter (Joseph form, core) beside it.
        let c = cfg(0.5);
        let run = synthetic(1, 60, |_| Vector4::zeros());
        let (bound, warn) = bound_along(&c, &run, BoundStart::Truth);
        assert_eq!(warn, None);
        let mut kf: Option<Gaussian> = None;
        for (s, b) in run.steps.iter().zip(&bound) {
            let at = Vector2::new(s.rows[0].target[0], s.rows[0].target[1]);
            let I: Matrix2<f64> = s
                .rows
                .iter()
                .map(|r| sensor::information(c.model, &c.noise, r.robot, at).unwrap())
                .sum();
            let R = I.try_inverse().unwrap();
            let g = match kf {
                // The first step: the fix's covariance and the velocity prior.
                None => estimation::init_from_fix(at, &R, 20.0).unwrap(),
                Some(g) => {
                    let p = estimation::predict(&g, &c.cv).unwrap();
                    estimation::kalman_update(&p, at, &R).unwrap()
                }
            };
            let P = g.cov();
            let (bp, bv) = b.unwrap();
            let (kp, kv) = (P[(0, 0)] + P[(1, 1)], P[(2, 2)] + P[(3, 3)]);
            assert!((bp - kp).abs() < 1e-9 * kp, "step {}: {bp} vs {kp}", s.step);
            assert!((bv - kv).abs() < 1e-9 * kv, "step {}: {bv} vs {kv}", s.step);
            kf = Some(g);
        }
        // A lost step is a prediction without information.
        let mut gap = run.clone();
        gap.steps.remove(10);
        let (gb, _) = bound_along(&c, &gap, BoundStart::Truth);
        assert!(gb[10].unwrap().0 > bound[11].unwrap().0);
        // J0 from the first posterior (4 I) instead.
        let (post, _) = bound_along(&c, &run, BoundStart::FirstPosterior);
        assert!((post[0].unwrap().0 - 8.0).abs() < 1e-12);
    }

    #[test]
    fn settled_window_standoff_and_phase() {
        let mut a = synthetic(1, 120, |k| {
            Vector4::new(if k >= 100 { 2.0 } else { 50.0 }, 0.0, 0.0, 0.0)
        });
        // Robot 1 of run 1 dives inside r_off at step 110; phases give a 30 deg spacing error.
        a.steps[110].rows[1].robot = Vector2::new(a.steps[110].rows[1].target[0] + 100.0, 0.0);
        for s in &mut a.steps {
            s.rows[1].phase = 120f64.to_radians();
        }
        let b = synthetic(2, 120, |_| Vector4::new(2.0, 0.0, 0.0, 0.0));
        let st = statistics(&cfg(1.0), &[a, b]);
        assert!((st.settled.rmse_pos - 2.0).abs() < 1e-12);
        assert!((st.standoff.runs_inside - 0.5).abs() < 1e-12);
        assert!((st.standoff.runs_inside_settled - 0.5).abs() < 1e-12);
        assert!((st.standoff.worst_separation - 100.0).abs() < 1e-9);
        assert_eq!(st.standoff.worst_seed, Some(1));
        assert!((st.standoff.time_inside - 1.0 / 480.0).abs() < 1e-15);
        // Run 1: |120 - 90| = 30 deg; run 2: both phases 0, |0 - 90| = 90 deg.
        assert_eq!(st.phase.samples, 40);
        assert!((st.phase.mean_deg - 60.0).abs() < 1e-9);
        assert!((st.phase.p95_deg - 90.0).abs() < 1e-9);
        assert!(st.settled.pcrlb_pos.is_finite() && st.settled.pcrlb_pos > 0.0);
    }
}
