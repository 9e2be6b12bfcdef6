//! The Monte Carlo's outputs: `mc.csv` (one row per step, shortest round-trip digits, so the
//! same statistics give the same bytes; the team track's columns appended after the guidance
//! track's), `report.md` (the settled figures of both tracks and the run facts) and the three
//! figures (`mc_position`, `mc_velocity`, `mc_nees`, drawn with
//! `standoff_launch::plot::line_chart`). Pure formatting of [`McStats`]: nothing here is
//! computed from the runs.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use standoff_launch::report;
use standoff_protocol::scenario::{FusionForm, Scenario};

use super::stats::{McStats, StepStats, TrackSettled};
use super::{NEES_CONFIDENCE, NEES_DOF};

/// Columns of `mc.csv`: the headline set first (the guidance track's RMSE, the bound, its
/// NEES), then the extras, then the team track's figures of the same step (`team_*`: the
/// estimates *of* that step, beside the same bound).
pub const MC_HEADER: &[&str] = &[
    "t",
    "rmse_pos",
    "rmse_vel",
    "pcrlb_pos",
    "pcrlb_vel",
    "nees",
    "nees_lo",
    "nees_hi",
    "spacing_err_deg",
    "runs",
    "step",
    "rmse_pos_all",
    "rmse_vel_all",
    "pcrlb_pos_post",
    "pcrlb_vel_post",
    "nees_runs",
    "team_rmse_pos",
    "team_rmse_vel",
    "team_rmse_pos_all",
    "team_rmse_vel_all",
    "team_nees",
    "team_nees_lo",
    "team_nees_hi",
    "team_runs",
    "team_nees_runs",
];

/// Writes `mc.csv` (shortest round-trip float formatting: deterministic).
///
/// # Errors
/// File errors.
pub fn write_csv(path: &Path, stats: &McStats) -> Result<()> {
    let mut w = csv::Writer::from_path(path).with_context(|| format!("creating {}", path.display()))?;
    w.write_record(MC_HEADER)?;
    for s in &stats.steps {
        let f = |v: f64| v.to_string();
        let (g, tm) = (&s.guidance, &s.team);
        w.write_record([
            f(s.t),
            f(g.rmse_pos),
            f(g.rmse_vel),
            f(s.pcrlb_pos),
            f(s.pcrlb_vel),
            f(g.nees),
            f(g.nees_lo),
            f(g.nees_hi),
            f(s.spacing_err_deg),
            g.runs.to_string(),
            s.step.to_string(),
            f(g.rmse_pos_all),
            f(g.rmse_vel_all),
            f(s.pcrlb_pos_post),
            f(s.pcrlb_vel_post),
            g.nees_runs.to_string(),
            f(tm.rmse_pos),
            f(tm.rmse_vel),
            f(tm.rmse_pos_all),
            f(tm.rmse_vel_all),
            f(tm.nees),
            f(tm.nees_lo),
            f(tm.nees_hi),
            tm.runs.to_string(),
            tm.nees_runs.to_string(),
        ])?;
    }
    w.flush()?;
    Ok(())
}

/// A run that did not make it into the statistics.
#[derive(Debug, Clone, PartialEq)]
pub struct Failure {
    /// Its seed.
    pub seed: u64,
    /// Exit status or read error, and the last line of its stderr.
    pub reason: String,
}

/// What the report says besides the statistics.
#[derive(Debug, Clone)]
pub struct ReportInfo {
    /// Scenario as named on the command line.
    pub scenario: String,
    /// The scenario (seed aside).
    pub s: Scenario,
    /// Runs asked for.
    pub requested: usize,
    /// First seed.
    pub seed0: u64,
    /// Runs at a time.
    pub jobs: usize,
    /// Failed runs, by seed.
    pub failures: Vec<Failure>,
    /// Wall time of the runs, s.
    pub wall_runs: f64,
    /// Wall time of the whole command, s.
    pub wall_total: f64,
}

fn fmt3(v: f64) -> String {
    if v.is_finite() { format!("{v:.3}") } else { "n/a".into() }
}

fn pct(v: f64) -> String {
    if v.is_finite() {
        format!("{:.1} %", 100.0 * v)
    } else {
        "n/a".into()
    }
}

/// The Markdown report: one table of the settled figures and the run facts.
pub fn report_markdown(info: &ReportInfo, st: &McStats) -> String {
    let s = &st.settled;
    let mut rows: Vec<(String, String)> = Vec::new();
    let mut row = |k: &str, v: String| rows.push((k.to_owned(), v));
    row(
        "scenario",
        format!(
            "{} ({}), {} agents, {} s",
            info.s.name,
            info.scenario,
            info.s.agents.len(),
            info.s.duration
        ),
    );
    row(
        "runs (K)",
        format!(
            "{} of {} (seeds {}..{}), {} failed",
            st.runs,
            info.requested,
            info.seed0,
            info.seed0 + info.requested as u64 - 1,
            info.failures.len()
        ),
    );
    row(
        "filter q / truth q",
        format!("{} / {} (m/s^2)^2", info.s.estimator.q, info.s.target.q),
    );
    let fusion = match info.s.estimator.fusion {
        FusionForm::TwoStep => format!("two-step, CRLB at {:?}", info.s.estimator.crlb_at).to_lowercase(),
        FusionForm::Ekf => "EKF".to_owned(),
    };
    row("fusion", fusion);
    let settle = report::SETTLE_T;
    let latency = info.s.comms.latency;
    row(
        "comms latency",
        if latency == 0 {
            "0 steps: the team track is the guidance track".to_owned()
        } else {
            format!("{latency} step: guidance track of k = the team's k - {latency} predicted + own measurement of k")
        },
    );
    let g = &s.guidance;
    row(
        &format!("RMSE position, agent 0 (t >= {settle} s)"),
        format!("{} m", fmt3(g.rmse_pos)),
    );
    row("RMSE position, all alive agents", format!("{} m", fmt3(g.rmse_pos_all)));
    row("PCRLB position", format!("{} m", fmt3(s.pcrlb_pos)));
    row("RMSE / PCRLB position", fmt3(g.rmse_pos / s.pcrlb_pos));
    row("RMSE velocity, agent 0", format!("{} m/s", fmt3(g.rmse_vel)));
    row(
        "RMSE velocity, all alive agents",
        format!("{} m/s", fmt3(g.rmse_vel_all)),
    );
    row("PCRLB velocity", format!("{} m/s", fmt3(s.pcrlb_vel)));
    row("RMSE / PCRLB velocity", fmt3(g.rmse_vel / s.pcrlb_vel));
    row(
        "PCRLB pos / vel, J0 from first posterior",
        format!("{} m / {} m/s", fmt3(s.pcrlb_pos_post), fmt3(s.pcrlb_vel_post)),
    );
    let nees_band = |t: &TrackSettled| {
        let inside = t.nees >= t.nees_lo && t.nees <= t.nees_hi;
        format!(
            "{} in [{}, {}] ({}% band, K = {}): {}",
            fmt3(t.nees),
            fmt3(t.nees_lo),
            fmt3(t.nees_hi),
            (100.0 * NEES_CONFIDENCE).round(),
            st.runs,
            if inside { "inside" } else { "OUTSIDE" }
        )
    };
    row("average NEES (4 dof), settled", nees_band(g));
    row("settled steps with NEES inside band", pct(g.nees_share_inside));
    row(
        "average NEES at step 0 / before settling",
        format!("{} / {}", fmt3(g.nees_first), fmt3(g.nees_early)),
    );
    // The team track of step j meets the truth and the bound of j, reported a row later.
    let tm = &s.team;
    row(
        &format!("team track (latency {latency}): RMSE position, agent 0 / all alive"),
        format!(
            "{} m / {} m, RMSE / PCRLB {}",
            fmt3(tm.rmse_pos),
            fmt3(tm.rmse_pos_all),
            fmt3(tm.rmse_pos / s.pcrlb_pos)
        ),
    );
    row(
        "team track: RMSE velocity, agent 0 / all alive",
        format!(
            "{} m/s / {} m/s, RMSE / PCRLB {}",
            fmt3(tm.rmse_vel),
            fmt3(tm.rmse_vel_all),
            fmt3(tm.rmse_vel / s.pcrlb_vel)
        ),
    );
    row("team track: average NEES (4 dof), settled", nees_band(tm));
    row(
        "team track: settled steps with NEES inside band",
        pct(tm.nees_share_inside),
    );
    let so = &st.standoff;
    row(
        &format!("runs with a robot inside r_off = {} m", info.s.guidance.standoff),
        format!("{} (settled: {})", pct(so.runs_inside), pct(so.runs_inside_settled)),
    );
    row("robot time inside r_off", pct(so.time_inside));
    row(
        "worst separation",
        match so.worst_seed {
            Some(seed) => format!("{} m (seed {seed})", fmt3(so.worst_separation)),
            None => "n/a".into(),
        },
    );
    row(
        "mean of per-run minimum separation",
        format!("{} m", fmt3(so.mean_min_separation)),
    );
    row(
        "phase-spacing error, settled: mean / p95",
        format!(
            "{} / {} deg ({} samples)",
            fmt3(st.phase.mean_deg),
            fmt3(st.phase.p95_deg),
            st.phase.samples
        ),
    );
    row(
        "wall time",
        format!(
            "{:.1} s ({:.1} s of runs, {} at a time, {:.2} s per run)",
            info.wall_total,
            info.wall_runs,
            info.jobs,
            info.wall_runs / info.requested.max(1) as f64 * info.jobs as f64
        ),
    );
    let w = rows.iter().map(|(k, _)| k.len()).max().unwrap_or(0);
    let mut out = String::new();
    let _ = writeln!(out, "| {:w$} | value |", "quantity");
    let _ = writeln!(out, "|{}|-------|", "-".repeat(w + 2));
    for (k, v) in &rows {
        let _ = writeln!(out, "| {k:w$} | {v} |");
    }
    if !info.failures.is_empty() {
        let _ = writeln!(out, "\nFailed runs (excluded):\n");
        for f in &info.failures {
            let _ = writeln!(out, "- seed {}: {}", f.seed, f.reason);
        }
    }
    if !st.warnings.is_empty() {
        let _ = writeln!(out, "\nWarnings:\n");
        for wn in &st.warnings {
            let _ = writeln!(out, "- {wn}");
        }
    }
    out
}

/// Draws the three Monte Carlo figures into `out`; returns the files written.
///
/// # Errors
/// Drawing and file errors.
pub fn plot(out: &Path, st: &McStats) -> Result<Vec<PathBuf>> {
    let pick = |f: &dyn Fn(&StepStats) -> f64| -> Vec<(f64, f64)> { st.steps.iter().map(|s| (s.t, f(s))).collect() };
    let mut files = standoff_launch::plot::line_chart(
        &out.join("mc_position"),
        &format!("Position RMSE vs PCRLB ({} runs)", st.runs),
        "t [s]",
        "position error [m]",
        &[
            ("RMSE agent 0".into(), pick(&|s| s.guidance.rmse_pos)),
            ("RMSE all agents".into(), pick(&|s| s.guidance.rmse_pos_all)),
            ("RMSE team track, agent 0".into(), pick(&|s| s.team.rmse_pos)),
            ("PCRLB".into(), pick(&|s| s.pcrlb_pos)),
        ],
        &[],
    )?;
    files.extend(standoff_launch::plot::line_chart(
        &out.join("mc_velocity"),
        &format!("Velocity RMSE vs PCRLB ({} runs)", st.runs),
        "t [s]",
        "velocity error [m/s]",
        &[
            ("RMSE agent 0".into(), pick(&|s| s.guidance.rmse_vel)),
            ("RMSE all agents".into(), pick(&|s| s.guidance.rmse_vel_all)),
            ("RMSE team track, agent 0".into(), pick(&|s| s.team.rmse_vel)),
            ("PCRLB".into(), pick(&|s| s.pcrlb_vel)),
        ],
        &[],
    )?);
    // The first steps' NEES can be orders of magnitude above the band (an over-confident
    // initialisation); clip the plotted values so the band stays readable, and say so.
    let hi = st
        .steps
        .iter()
        .map(|s| s.guidance.nees_hi)
        .filter(|v| v.is_finite())
        .fold(0.0, f64::max);
    let cap = (3.0 * hi).max(3.0 * NEES_DOF as f64);
    let clipped = st.steps.iter().any(|s| s.guidance.nees.max(s.team.nees) > cap);
    let title = format!(
        "Average NEES, agent 0 ({} runs){}",
        st.runs,
        if clipped {
            format!(", clipped at {cap:.1}")
        } else {
            String::new()
        }
    );
    files.extend(standoff_launch::plot::line_chart(
        &out.join("mc_nees"),
        &title,
        "t [s]",
        "NEES (4 dof)",
        &[
            ("average NEES".into(), pick(&|s| s.guidance.nees.min(cap))),
            ("average NEES, team track".into(), pick(&|s| s.team.nees.min(cap))),
            ("95 % band, low".into(), pick(&|s| s.guidance.nees_lo)),
            ("95 % band, high".into(), pick(&|s| s.guidance.nees_hi)),
        ],
        &[("expected (4)".into(), NEES_DOF as f64)],
    )?);
    Ok(files)
}
