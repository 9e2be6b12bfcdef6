//! The Monte Carlo statistics: a pure function of the parsed runs ([`statistics`]), no IO.
//! Per step across the runs: for each of an agent's two tracks ([`Track`]: the guidance track
//! and the team track) the RMSE of agent 0 and of every alive agent and agent 0's average NEES
//! with its chi-square band; the posterior Cramer-Rao bound along each run's actual trajectory
//! (from the truth, and from agent 0's first posterior), the phase-spacing error; over the
//! settled window the same pooled, the standoff violations and the phase statistics.
//!
//! Each estimate is scored against the truth of the step it is *of*: the guidance track of the
//! row of step k is of k, the team track of that row of its `team_step` (k - 1 with a latency
//! of one step), whose truth comes from the same agent's row of that step. So both tracks'
//! figures at step j compare with the same bound at j (every agent's measurements up to j);
//! a team track whose step's row the recorder lost is left out.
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
    /// The agent's guidance track after its update, of this row's step (NaN when it has none).
    pub est: Vector4<f64>,
    /// Its full covariance (state order `[x, y, vx, vy]`).
    pub cov: Matrix4<f64>,
    /// The step the team track is of (k - latency; 0 without one).
    pub team_step: u64,
    /// The agent's team track: every agent's information of `team_step` fused (NaN without
    /// one).
    pub team: Vector4<f64>,
    /// Its full covariance.
    pub team_cov: Matrix4<f64>,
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

/// One track's statistics of one step across the runs: its estimates *of* that step. RMSEs
/// are over the runs whose agent 0 has such an estimate (`runs`), or over every alive agent of
/// every run (`_all`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackStep {
    /// Runs whose agent 0 has an estimate of this step.
    pub runs: usize,
    /// Position RMSE of agent 0, m.
    pub rmse_pos: f64,
    /// Velocity RMSE of agent 0, m/s.
    pub rmse_vel: f64,
    /// Position RMSE pooled over every alive agent, m.
    pub rmse_pos_all: f64,
    /// Velocity RMSE pooled over every alive agent, m/s.
    pub rmse_vel_all: f64,
    /// Average NEES of agent 0 (4 dof, full covariance).
    pub nees: f64,
    /// Lower limit of the NEES band for `nees_runs` runs.
    pub nees_lo: f64,
    /// Upper limit of the NEES band.
    pub nees_hi: f64,
    /// Runs in the NEES average (agent 0 estimate with a positive definite covariance).
    pub nees_runs: usize,
}

/// Statistics of one step across the runs. Bounds are
/// `sqrt(mean over runs of trace(block of J^-1))`, the same for both tracks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepStats {
    /// Step number.
    pub step: u64,
    /// Simulated time, s.
    pub t: f64,
    /// The guidance track of this step.
    pub guidance: TrackStep,
    /// The team track of this step (reported one row later with a latency of one step).
    pub team: TrackStep,
    /// PCRLB position RMSE bound (J0 from the prior and the first measurements at the truth), m.
    pub pcrlb_pos: f64,
    /// PCRLB velocity RMSE bound, m/s.
    pub pcrlb_vel: f64,
    /// The same bound with J0 from agent 0's first posterior covariance, m.
    pub pcrlb_pos_post: f64,
    /// Velocity bound with J0 from the first posterior, m/s.
    pub pcrlb_vel_post: f64,
    /// Mean phase-spacing error over the runs with at least two alive agents, deg.
    pub spacing_err_deg: f64,
}

/// One track's averages over the settled window (`t >= settle_t` of the step the estimates
/// are of), pooled over runs and steps: `RMSE = sqrt(sum e^2 / n)`, NEES the plain mean.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackSettled {
    /// Agent 0 position RMSE, m.
    pub rmse_pos: f64,
    /// Agent 0 velocity RMSE, m/s.
    pub rmse_vel: f64,
    /// Pooled position RMSE over alive agents, m.
    pub rmse_pos_all: f64,
    /// Pooled velocity RMSE over alive agents, m/s.
    pub rmse_vel_all: f64,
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

/// Averages over the settled window (`t >= settle_t`), pooled over runs and steps; the
/// bounds `sqrt(mean trace)`, the same for both tracks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Settled {
    /// The guidance track.
    pub guidance: TrackSettled,
    /// The team track.
    pub team: TrackSettled,
    /// PCRLB position bound, m.
    pub pcrlb_pos: f64,
    /// PCRLB velocity bound, m/s.
    pub pcrlb_vel: f64,
    /// PCRLB position bound with J0 from the first posterior, m.
    pub pcrlb_pos_post: f64,
    /// PCRLB velocity bound with J0 from the first posterior, m/s.
    pub pcrlb_vel_post: f64,
}

impl StepStats {
    /// The statistics of `track`.
    pub fn track(&self, track: Track) -> &TrackStep {
        match track {
            Track::Guidance => &self.guidance,
            Track::Team => &self.team,
        }
    }
}

impl Settled {
    /// The settled figures of `track`.
    pub fn track(&self, track: Track) -> &TrackSettled {
        match track {
            Track::Guidance => &self.guidance,
            Track::Team => &self.team,
        }
    }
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

/// Which of an agent's two estimates a statistic is of.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Track {
    /// The guidance track: the team's prediction to k plus the agent's own measurement of k.
    Guidance,
    /// The team track: every agent's information of `team_step` fused.
    Team,
}

impl Track {
    /// Both tracks, in the order of the report.
    pub const ALL: [Track; 2] = [Track::Guidance, Track::Team];

    /// The track's estimate in row `r` of step `s` of `run`, with the step it is of and the
    /// true target at that step (the same agent's row of that step); `None` when the agent is
    /// not alive, has no such estimate, or the recorder lost that row.
    fn scored<'a>(self, run: &'a RunData, s: &'a StepRows, r: &'a AgentRow) -> Option<Scored<'a>> {
        if !r.alive {
            return None;
        }
        let (step, est, cov) = match self {
            Track::Guidance => (s.step, &r.est, &r.cov),
            Track::Team => (r.team_step, &r.team, &r.team_cov),
        };
        if !finite4(est) {
            return None;
        }
        let truth = if step == s.step {
            &r.target
        } else {
            let i = run.steps.binary_search_by_key(&step, |s| s.step).ok()?;
            &run.steps[i].rows.iter().find(|o| o.agent == r.agent)?.target
        };
        Some(Scored { step, est, cov, truth })
    }
}

/// An estimate and the truth of the step it is of.
struct Scored<'a> {
    step: u64,
    est: &'a Vector4<f64>,
    cov: &'a Matrix4<f64>,
    truth: &'a Vector4<f64>,
}

/// One track's per-step sums, in run order.
#[derive(Debug, Clone, Copy, Default)]
struct TrackAcc {
    n0: usize,
    sp0: f64,
    sv0: f64,
    n_all: usize,
    sp_all: f64,
    sv_all: f64,
    nn: usize,
    nees: f64,
}

impl TrackAcc {
    /// Adds agent `agent`'s scored estimate; `Err` when its covariance is not positive
    /// definite (left out of the NEES only).
    fn add(&mut self, agent: u32, x: &Scored<'_>) -> Result<(), EstimationError> {
        let e = x.truth - x.est;
        let (p, v) = (e[0] * e[0] + e[1] * e[1], e[2] * e[2] + e[3] * e[3]);
        self.n_all += 1;
        self.sp_all += p;
        self.sv_all += v;
        if agent != 0 {
            return Ok(());
        }
        self.n0 += 1;
        self.sp0 += p;
        self.sv0 += v;
        let nees = Gaussian::new(*x.est, *x.cov).and_then(|g| estimation::nees(&g, *x.truth))?;
        self.nn += 1;
        self.nees += nees;
        Ok(())
    }

    fn merge(&mut self, o: &TrackAcc) {
        self.n0 += o.n0;
        self.sp0 += o.sp0;
        self.sv0 += o.sv0;
        self.n_all += o.n_all;
        self.sp_all += o.sp_all;
        self.sv_all += o.sv_all;
        self.nn += o.nn;
        self.nees += o.nees;
    }
}

/// Per-step sums, in run order.
#[derive(Debug, Clone, Copy, Default)]
struct StepAcc {
    t: f64,
    /// Indexed like [`Track::ALL`].
    tracks: [TrackAcc; 2],
    nb: usize,
    bp: f64,
    bv: f64,
    nb_post: usize,
    bp_post: f64,
    bv_post: f64,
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
    let mut nees_invalid = [0usize; Track::ALL.len()];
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
            acc.entry(s.step).or_default().t = s.t;
            let settled = s.t >= cfg.settle_t;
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
                for track in Track::ALL {
                    let Some(x) = track.scored(run, s, r) else {
                        continue;
                    };
                    // The step it is of is in this run (its truth came from there), so it has
                    // its time already unless it lies ahead, which no latency makes it.
                    let a = &mut acc.entry(x.step).or_default().tracks[track as usize];
                    if a.add(r.agent, &x).is_err() {
                        nees_invalid[track as usize] += 1;
                    }
                }
                if r.alive && finite4(&r.est) && r.phase.is_finite() {
                    phases.push(r.phase);
                }
            }
            let a = acc.entry(s.step).or_default();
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
    for (track, n) in Track::ALL.into_iter().zip(nees_invalid) {
        if n > 0 {
            let what = match track {
                Track::Guidance => "agent-0 estimates",
                Track::Team => "agent-0 team-track estimates",
            };
            warnings.push(format!(
                "{n} {what} without a positive definite covariance left out of the NEES"
            ));
        }
    }

    let band = |n: usize| {
        if n == 0 {
            (f64::NAN, f64::NAN)
        } else {
            estimation::chi2_band(NEES_DOF, n, cfg.confidence).unwrap_or((f64::NAN, f64::NAN))
        }
    };
    let track_step = |a: &TrackAcc| {
        let (lo, hi) = band(a.nn);
        TrackStep {
            runs: a.n0,
            rmse_pos: rms_of_sum(a.sp0, a.n0),
            rmse_vel: rms_of_sum(a.sv0, a.n0),
            rmse_pos_all: rms_of_sum(a.sp_all, a.n_all),
            rmse_vel_all: rms_of_sum(a.sv_all, a.n_all),
            nees: mean_of_sum(a.nees, a.nn),
            nees_lo: lo,
            nees_hi: hi,
            nees_runs: a.nn,
        }
    };
    let steps: Vec<StepStats> = acc
        .iter()
        .map(|(&step, a)| StepStats {
            step,
            t: a.t,
            guidance: track_step(&a.tracks[Track::Guidance as usize]),
            team: track_step(&a.tracks[Track::Team as usize]),
            pcrlb_pos: rms_of_sum(a.bp, a.nb),
            pcrlb_vel: rms_of_sum(a.bv, a.nb),
            pcrlb_pos_post: rms_of_sum(a.bp_post, a.nb_post),
            pcrlb_vel_post: rms_of_sum(a.bv_post, a.nb_post),
            spacing_err_deg: mean_of_sum(a.sp_deg, a.nsp),
        })
        .collect();

    let (lo, hi) = band(order.len());
    let track_settled = |track: Track| {
        let k = track as usize;
        let mut tot = TrackAcc::default();
        let (mut early_nees, mut early_n) = (0.0, 0usize);
        let (mut settled_steps, mut settled_inside) = (0usize, 0usize);
        for (a, st) in acc.values().zip(&steps) {
            let (ta, ts) = (&a.tracks[k], st.track(track));
            if a.t < cfg.settle_t {
                early_nees += ta.nees;
                early_n += ta.nn;
                continue;
            }
            tot.merge(ta);
            if ta.nn > 0 {
                settled_steps += 1;
                settled_inside += usize::from(ts.nees >= ts.nees_lo && ts.nees <= ts.nees_hi);
            }
        }
        TrackSettled {
            rmse_pos: rms_of_sum(tot.sp0, tot.n0),
            rmse_vel: rms_of_sum(tot.sv0, tot.n0),
            rmse_pos_all: rms_of_sum(tot.sp_all, tot.n_all),
            rmse_vel_all: rms_of_sum(tot.sv_all, tot.n_all),
            nees: mean_of_sum(tot.nees, tot.nn),
            nees_lo: lo,
            nees_hi: hi,
            nees_share_inside: mean_of_sum(settled_inside as f64, settled_steps),
            nees_early: mean_of_sum(early_nees, early_n),
            nees_first: steps.first().map_or(f64::NAN, |s| s.track(track).nees),
        }
    };
    let mut bounds = StepAcc::default();
    for a in acc.values().filter(|a| a.t >= cfg.settle_t) {
        bounds.nb += a.nb;
        bounds.bp += a.bp;
        bounds.bv += a.bv;
        bounds.nb_post += a.nb_post;
        bounds.bp_post += a.bp_post;
        bounds.bv_post += a.bv_post;
    }
    let settled = Settled {
        guidance: track_settled(Track::Guidance),
        team: track_settled(Track::Team),
        pcrlb_pos: rms_of_sum(bounds.bp, bounds.nb),
        pcrlb_vel: rms_of_sum(bounds.bv, bounds.nb),
        pcrlb_pos_post: rms_of_sum(bounds.bp_post, bounds.nb_post),
        pcrlb_vel_post: rms_of_sum(bounds.bv_post, bounds.nb_post),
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
            team_step: 0,
            team: Vector4::repeat(f64::NAN),
            team_cov: Matrix4::repeat(f64::NAN),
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
        for s in st.steps.iter().map(|s| &s.guidance) {
            assert_eq!(s.runs, 2);
            assert!((s.rmse_pos - 12.5f64.sqrt()).abs() < 1e-12);
            assert!((s.rmse_vel - 0.5f64.sqrt()).abs() < 1e-12);
            // Agent 1 has the opposite error: the pooled RMSE is the same.
            assert!((s.rmse_pos_all - s.rmse_pos).abs() < 1e-12);
            assert!((s.nees - (25.0 / 4.0 + 0.25) / 2.0).abs() < 1e-12);
            let (lo, hi) = estimation::chi2_band(4, 2, 0.95).unwrap();
            assert_eq!((s.nees_lo, s.nees_hi), (lo, hi));
        }
        // No team track in these rows: its figures are empty, not zero.
        assert!(st.steps.iter().all(|s| s.team.runs == 0 && s.team.rmse_pos.is_nan()));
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
        assert!((st.settled.guidance.rmse_pos - 2.0).abs() < 1e-12);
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

    /// Gives every row of `run` a team track of step `k - lag`, equal to that step's truth
    /// (the same agent's row) plus `err`, covariance 4 I; the rows of the first `lag` steps
    /// have none.
    fn with_team(mut run: RunData, lag: u64, err: Vector4<f64>) -> RunData {
        let truth: BTreeMap<u64, Vector4<f64>> = run.steps.iter().map(|s| (s.step, s.rows[0].target)).collect();
        for s in &mut run.steps {
            let Some(j) = s.step.checked_sub(lag) else {
                continue;
            };
            for r in &mut s.rows {
                r.team_step = j;
                r.team = truth[&j] + err;
                r.team_cov = Matrix4::identity() * 4.0;
            }
        }
        run
    }

    #[test]
    fn the_team_track_is_scored_against_the_truth_of_its_own_step() {
        let c = cfg(1.0);
        // The target moves 10 m per step: the truth of k - 1 is 10 m off the truth of k.
        let exact = with_team(synthetic(1, 120, |_| Vector4::zeros()), 1, Vector4::zeros());
        let st = statistics(&c, std::slice::from_ref(&exact));
        for s in &st.steps[..119] {
            assert_eq!((s.team.runs, s.team.nees_runs), (1, 1), "step {}", s.step);
            assert_eq!((s.team.rmse_pos, s.team.rmse_vel, s.team.nees), (0.0, 0.0, 0.0));
            assert_eq!(s.team.rmse_pos_all, 0.0);
        }
        // The last step's team track would be reported by a row after the run.
        assert_eq!(st.steps[119].team.runs, 0);
        assert_eq!(st.settled.team.rmse_pos, 0.0);
        assert_eq!(st.settled.team.nees_first, 0.0);

        // The same estimates paired with the truth of the row's own step are 10 m off.
        let mut naive = exact.clone();
        for s in &mut naive.steps {
            for r in &mut s.rows {
                r.team_step = s.step;
            }
        }
        let st = statistics(&c, &[naive]);
        for s in &st.steps[1..] {
            assert!(
                (s.team.rmse_pos - 10.0).abs() < 1e-9,
                "step {}: {}",
                s.step,
                s.team.rmse_pos
            );
            assert!((s.team.nees - 100.0 / 4.0).abs() < 1e-9);
        }

        // An error of (3, 4, 0, 0): 5 m settled, agent 0 and pooled alike, NEES 25 / 4.
        let off = with_team(
            synthetic(1, 120, |_| Vector4::zeros()),
            1,
            Vector4::new(3.0, 4.0, 0.0, 0.0),
        );
        let st = statistics(&c, &[off]);
        let t = &st.settled.team;
        assert!((t.rmse_pos - 5.0).abs() < 1e-12 && (t.rmse_pos_all - 5.0).abs() < 1e-12);
        assert_eq!(t.rmse_vel, 0.0);
        assert!((t.nees - 25.0 / 4.0).abs() < 1e-12);
        // Both tracks of step j meet the same bound.
        assert!(st.settled.pcrlb_pos.is_finite() && st.settled.pcrlb_pos > 0.0);
        assert_eq!(st.settled.guidance.rmse_pos, 0.0);
    }

    #[test]
    fn a_lost_row_drops_the_team_track_that_is_of_its_step() {
        let c = cfg(1.0);
        let mut a = with_team(synthetic(1, 20, |_| Vector4::zeros()), 1, Vector4::zeros());
        let b = with_team(synthetic(2, 20, |_| Vector4::zeros()), 1, Vector4::zeros());
        // Run 1 loses step 5: its guidance track of 5 and the team track of 4 that row
        // carried, and the team track of 5 (in the row of 6) has no truth to meet.
        a.steps.remove(5);
        let st = statistics(&c, &[a, b]);
        let at = |k: u64| st.steps.iter().find(|s| s.step == k).unwrap();
        assert_eq!(at(5).guidance.runs, 1);
        assert_eq!(at(4).team.runs, 1);
        assert_eq!(at(5).team.runs, 1);
        assert_eq!((at(6).team.runs, at(3).team.runs), (2, 2));
        assert!(st.steps.iter().all(|s| s.team.rmse_pos == 0.0 || s.team.runs == 0));
    }

    #[test]
    fn with_no_latency_the_team_figures_are_the_guidance_figures() {
        let c = cfg(1.0);
        let run = |seed| {
            let mut r = synthetic(seed, 120, |k| Vector4::new(1.0 + (k % 7) as f64, -2.0, 0.5, 0.0));
            for s in &mut r.steps {
                for (i, row) in s.rows.iter_mut().enumerate() {
                    row.cov[(0, 0)] += i as f64;
                    (row.team_step, row.team, row.team_cov) = (s.step, row.est, row.cov);
                }
            }
            r
        };
        let st = statistics(&c, &[run(1), run(2)]);
        for s in &st.steps {
            assert_eq!(format!("{:?}", s.guidance), format!("{:?}", s.team), "step {}", s.step);
        }
        assert_eq!(format!("{:?}", st.settled.guidance), format!("{:?}", st.settled.team));
    }
}
