//! The Monte Carlo's outputs: `mc.csv` (one row per step, shortest round-trip digits, so the
//! same statistics give the same bytes), `report.md` (the settled figures and the run facts)
//! and the three figures (`mc_position`, `mc_velocity`, `mc_nees`, drawn with
//! `standoff_launch::plot::line_chart`). Pure formatting of [`McStats`]: nothing here is
//! computed from the runs.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use standoff_launch::report;
use standoff_protocol::scenario::{FusionForm, Scenario};

use super::stats::{McStats, StepStats};
use super::{NEES_CONFIDENCE, NEES_DOF};

/// Columns of `mc.csv`: the headline set first (RMSE, bound, NEES), then the extras.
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
        w.write_record([
            f(s.t),
            f(s.rmse_pos),
            f(s.rmse_vel),
            f(s.pcrlb_pos),
            f(s.pcrlb_vel),
            f(s.nees),
            f(s.nees_lo),
            f(s.nees_hi),
            f(s.spacing_err_deg),
            s.runs.to_string(),
            s.step.to_string(),
            f(s.rmse_pos_all),
            f(s.rmse_vel_all),
            f(s.pcrlb_pos_post),
            f(s.pcrlb_vel_post),
            s.nees_runs.to_string(),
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
    row(
        &format!("RMSE position, agent 0 (t >= {settle} s)"),
        format!("{} m", fmt3(s.rmse_pos)),
    );
    row("RMSE position, all alive agents", format!("{} m", fmt3(s.rmse_pos_all)));
    row("PCRLB position", format!("{} m", fmt3(s.pcrlb_pos)));
    row("RMSE / PCRLB position", fmt3(s.rmse_pos / s.pcrlb_pos));
    row("RMSE velocity, agent 0", format!("{} m/s", fmt3(s.rmse_vel)));
    row(
        "RMSE velocity, all alive agents",
        format!("{} m/s", fmt3(s.rmse_vel_all)),
    );
    row("PCRLB velocity", format!("{} m/s", fmt3(s.pcrlb_vel)));
    row("RMSE / PCRLB velocity", fmt3(s.rmse_vel / s.pcrlb_vel));
    row(
        "PCRLB pos / vel, J0 from first posterior",
        format!("{} m / {} m/s", fmt3(s.pcrlb_pos_post), fmt3(s.pcrlb_vel_post)),
    );
    let inside = s.nees >= s.nees_lo && s.nees <= s.nees_hi;
    row(
        "average NEES (4 dof), settled",
        format!(
            "{} in [{}, {}] ({}% band, K = {}): {}",
            fmt3(s.nees),
            fmt3(s.nees_lo),
            fmt3(s.nees_hi),
            (100.0 * NEES_CONFIDENCE).round(),
            st.runs,
            if inside { "inside" } else { "OUTSIDE" }
        ),
    );
    row("settled steps with NEES inside band", pct(s.nees_share_inside));
    row(
        "average NEES at step 0 / before settling",
        format!("{} / {}", fmt3(s.nees_first), fmt3(s.nees_early)),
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
            ("RMSE agent 0".into(), pick(&|s| s.rmse_pos)),
            ("RMSE all agents".into(), pick(&|s| s.rmse_pos_all)),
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
            ("RMSE agent 0".into(), pick(&|s| s.rmse_vel)),
            ("RMSE all agents".into(), pick(&|s| s.rmse_vel_all)),
            ("PCRLB".into(), pick(&|s| s.pcrlb_vel)),
        ],
        &[],
    )?);
    // The first steps' NEES can be orders of magnitude above the band (an over-confident
    // initialisation); clip the plotted values so the band stays readable, and say so.
    let hi = st
        .steps
        .iter()
        .map(|s| s.nees_hi)
        .filter(|v| v.is_finite())
        .fold(0.0, f64::max);
    let cap = (3.0 * hi).max(3.0 * NEES_DOF as f64);
    let clipped = st.steps.iter().any(|s| s.nees > cap);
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
            ("average NEES".into(), pick(&|s| s.nees.min(cap))),
            ("95 % band, low".into(), pick(&|s| s.nees_lo)),
            ("95 % band, high".into(), pick(&|s| s.nees_hi)),
        ],
        &[("expected (4)".into(), NEES_DOF as f64)],
    )?);
    Ok(files)
}
