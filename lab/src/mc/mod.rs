//! `standoff mc`: Monte Carlo over seeds. Runs the whole multi-process swarm K times (seeds
//! `seed0 .. seed0 + K`, J swarms at a time, each a child `standoff run` of this executable),
//! then compares the runs' errors with the posterior Cramer-Rao bound along their actual
//! trajectories and checks the filter's consistency (NEES against its chi-square band), for
//! both of an agent's tracks: the guidance track and the team track (every agent's
//! information of `team_step` fused), each scored at the step it is of.
//! The method and its choices are in `docs/montecarlo.md`.
//!
//! Invariants: the statistics ([`statistics`]) are a pure function of the parsed runs, which it
//! orders by seed itself, and every sum runs in (seed, step, agent) order, so the same runs give
//! a byte-identical `mc.csv` however the children were scheduled. A run that fails (non-zero
//! exit, unreadable telemetry) is named with its seed and reason on stderr and in `report.md`
//! and excluded; more than 10 % failures make the command fail.
//!
//! What it does not do: no watchdog of its own over a child (each `standoff run` has its own
//! deadlines and supervisor); no statistics of the estimator process (agent 0's estimate
//! stands for the swarm: with full communication every agent holds the same track, and the
//! pooled figures over all alive agents are reported beside it).
//!
//! Here: the command (arguments, the children, the driver); `stats` the pure statistics,
//! `read` the runs' telemetry, `report` `mc.csv`, `report.md` and the figures.

mod read;
mod report;
mod stats;

use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Mutex, PoisonError};
use std::time::Instant;

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use standoff_launch::cli::{Exit, ScenarioArgs};
use standoff_launch::interrupt::Interrupt;
use standoff_launch::{recorder, run};

pub use read::read_telemetry;
pub use report::{Failure, MC_HEADER, ReportInfo, plot, report_markdown, write_csv};
pub use stats::{
    AgentRow, McConfig, McStats, PhaseStats, RunData, Settled, StandoffStats, StepRows, StepStats, Track, TrackSettled,
    TrackStep, statistics,
};

/// Confidence of the NEES band.
pub const NEES_CONFIDENCE: f64 = 0.95;
/// Degrees of freedom of the full-state NEES (`[x, y, vx, vy]`).
pub const NEES_DOF: usize = 4;
/// Largest share of failed runs that still counts as a successful Monte Carlo.
pub const MAX_FAILED_SHARE: f64 = 0.10;

/// `standoff mc`.
#[derive(Debug, clap::Args)]
pub struct McArgs {
    /// The scenario and its overrides (`--seed` does not apply: use `--seed0`).
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Number of runs (seeds seed0 .. seed0 + runs).
    #[arg(long, default_value_t = 100)]
    pub runs: usize,
    /// Runs at a time (each is a whole swarm of processes).
    #[arg(long, default_value_t = 2)]
    pub jobs: usize,
    /// Output directory (default: runs/mc-<scenario name>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// First seed.
    #[arg(long, default_value_t = 1)]
    pub seed0: u64,
    /// Do not show progress or print the table (failures are still reported).
    #[arg(long)]
    pub quiet: bool,
}

fn exit_text(st: &ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (st.code(), st.signal()) {
        (Some(c), _) => format!("exit {c}"),
        (None, Some(sig)) => format!("signal {sig}"),
        _ => "unknown status".into(),
    }
}

fn last_line(path: &Path) -> Option<String> {
    let text = std::fs::read_to_string(path).ok()?;
    text.lines().rev().find(|l| !l.trim().is_empty()).map(str::to_owned)
}

/// The `standoff run` arguments that reproduce the scenario choice of `a`, seed aside.
fn scenario_passthrough(a: &ScenarioArgs) -> Vec<String> {
    let mut v = Vec::new();
    if let Some(s) = &a.scenario {
        v.push(s.clone());
    }
    if let Some(n) = a.agents {
        v.extend(["--agents".into(), n.to_string()]);
    }
    for f in &a.faults {
        v.extend(["--fault".into(), f.clone()]);
    }
    if let Some(d) = a.duration {
        v.extend(["--duration".into(), d.to_string()]);
    }
    if a.realtime {
        v.push("--realtime".into());
    }
    if let Some(l) = a.latency {
        v.extend(["--latency".into(), l.to_string()]);
    }
    v
}

/// Runs one seed as a child `standoff run` (tracked by `interrupt`); `Err` is the reason it
/// failed.
fn run_one(exe: &Path, base: &[String], runs_dir: &Path, seed: u64, interrupt: &Interrupt) -> Result<(), String> {
    let dir = runs_dir.join(format!("seed-{seed}"));
    std::fs::create_dir_all(&dir).map_err(|e| format!("creating {}: {e}", dir.display()))?;
    let log = dir.join("stderr.log");
    let err = std::fs::File::create(&log).map_err(|e| format!("creating {}: {e}", log.display()))?;
    let mut cmd = Command::new(exe);
    standoff_launch::interrupt::die_with_me(&mut cmd);
    let mut child = cmd
        .arg("run")
        .args(base)
        .args(["--seed".into(), seed.to_string()])
        .arg("--out")
        .arg(&dir)
        .args(["--quiet", "--no-plots", "--run"])
        .arg(format!("mc{}s{seed}", std::process::id()))
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(err)
        .spawn()
        .map_err(|e| format!("spawning {}: {e}", exe.display()))?;
    interrupt.track(child.id());
    let status = child.wait();
    interrupt.untrack(child.id());
    let status = status.map_err(|e| format!("waiting for the run: {e}"))?;
    if status.success() {
        Ok(())
    } else {
        let tail = last_line(&log).map_or(String::new(), |l| format!(": {l}"));
        Err(format!("{} ({}){tail}", exit_text(&status), log.display()))
    }
}

/// Runs every seed, `jobs` at a time, until done or interrupted; returns the failures
/// (unsorted) and how many runs finished. A run cut short by the interrupt is neither.
fn run_all(
    exe: &Path,
    base: &[String],
    runs_dir: &Path,
    seeds: &[u64],
    jobs: usize,
    pb: &ProgressBar,
    interrupt: &Interrupt,
) -> (Vec<Failure>, usize) {
    let next = AtomicUsize::new(0);
    let finished = AtomicUsize::new(0);
    let failures = Mutex::new(Vec::new());
    std::thread::scope(|scope| {
        for _ in 0..jobs.min(seeds.len()) {
            scope.spawn(|| {
                while let Some(&seed) = seeds.get(next.fetch_add(1, Ordering::Relaxed)) {
                    if interrupt.requested() {
                        break;
                    }
                    let ran = run_one(exe, base, runs_dir, seed, interrupt);
                    if interrupt.requested() {
                        break;
                    }
                    if let Err(reason) = ran {
                        pb.suspend(|| standoff_protocol::elog!("standoff mc: seed {seed} failed: {reason}"));
                        failures
                            .lock()
                            .unwrap_or_else(PoisonError::into_inner)
                            .push(Failure { seed, reason });
                    }
                    finished.fetch_add(1, Ordering::Relaxed);
                    pb.inc(1);
                }
            });
        }
    });
    (
        failures.into_inner().unwrap_or_else(PoisonError::into_inner),
        finished.into_inner(),
    )
}

/// `standoff mc`: runs the seeds, writes `mc.csv`, `report.md` and the figures into the output
/// directory; returns the exit code (`ROLE_FAILED` when more than 10 % of the runs failed).
///
/// # Errors
/// Failures of the command itself (output directory, writing the results).
pub fn mc(a: &McArgs) -> Result<i32> {
    let t0 = Instant::now();
    if a.scenario.seed.is_some() {
        standoff_protocol::elog!("standoff mc: --seed does not apply; the seeds are --seed0 .. --seed0 + --runs");
        return Ok(Exit::Invalid.code());
    }
    if a.scenario.scenario.as_deref() == Some("-") {
        standoff_protocol::elog!("standoff mc: the scenario must be a file or an embedded name, not stdin");
        return Ok(Exit::Invalid.code());
    }
    if a.runs == 0 || a.jobs == 0 {
        standoff_protocol::elog!("standoff mc: --runs and --jobs must be at least 1");
        return Ok(Exit::Invalid.code());
    }
    let s = match run::load_scenario(&a.scenario) {
        Ok(s) => s,
        Err(lines) => {
            for l in lines {
                standoff_protocol::elog!("standoff: {l}");
            }
            return Ok(Exit::Invalid.code());
        }
    };
    let Some(last_seed) = a.seed0.checked_add(a.runs as u64 - 1) else {
        standoff_protocol::elog!("standoff mc: --seed0 + --runs overflows");
        return Ok(Exit::Invalid.code());
    };
    let cfg = McConfig::from_scenario(&s).context("filter model of the scenario")?;
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs").join(format!("mc-{}", s.name)));
    let runs_dir = out.join("runs");
    std::fs::create_dir_all(&runs_dir).with_context(|| format!("creating {}", runs_dir.display()))?;
    let exe = std::env::current_exe().context("locating the standoff executable")?;
    // Before any thread starts, so that every thread leaves SIGINT and SIGTERM to it.
    let interrupt = Interrupt::install()?;
    let seeds: Vec<u64> = (a.seed0..=last_seed).collect();
    let base = scenario_passthrough(&a.scenario);
    let label = a.scenario.scenario.clone().unwrap_or_else(|| "paper".into());
    if !a.quiet {
        standoff_protocol::elog!(
            "standoff mc: {} runs of {label}, {} at a time -> {}",
            a.runs,
            a.jobs,
            out.display()
        );
    }

    let visible = !a.quiet && std::io::IsTerminal::is_terminal(&std::io::stderr());
    let target = if visible {
        ProgressDrawTarget::stderr()
    } else {
        ProgressDrawTarget::hidden()
    };
    let pb = ProgressBar::with_draw_target(Some(a.runs as u64), target);
    if let Ok(style) = ProgressStyle::with_template("{elapsed_precise} [{bar:40}] {pos}/{len} runs, eta {eta}") {
        pb.set_style(style.progress_chars("=> "));
    }
    let t_runs = Instant::now();
    let (mut failures, finished) = run_all(&exe, &base, &runs_dir, &seeds, a.jobs, &pb, &interrupt);
    pb.finish_and_clear();
    let wall_runs = t_runs.elapsed().as_secs_f64();
    if interrupt.requested() {
        // Statistics over whichever seeds happened to finish would not be the experiment asked
        // for; the finished runs stay on disk.
        standoff_protocol::elog!(
            "standoff mc: interrupted after {finished} of {} runs; no statistics written (the runs are in {})",
            a.runs,
            runs_dir.display()
        );
        return Ok(Exit::Interrupted.code());
    }

    failures.sort_by_key(|f| f.seed);
    let mut data = Vec::with_capacity(seeds.len());
    let mut warnings = Vec::new();
    for &seed in &seeds {
        if failures.iter().any(|f| f.seed == seed) {
            continue;
        }
        let dir = runs_dir.join(format!("seed-{seed}"));
        let read = recorder::read_summary(&dir)
            .and_then(|sum| read_telemetry(&dir.join("telemetry.csv"), seed).map(|d| (sum, d)));
        match read {
            Ok((sum, d)) => {
                let mut expect = s.clone();
                expect.seed = seed;
                if sum.scenario != expect {
                    warnings.push(format!(
                        "seed {seed}: the run's scenario differs from the one loaded here"
                    ));
                }
                data.push(d);
            }
            Err(e) => {
                let reason = format!("{e:#}");
                standoff_protocol::elog!("standoff mc: seed {seed} failed: {reason}");
                failures.push(Failure { seed, reason });
            }
        }
    }
    failures.sort_by_key(|f| f.seed);
    let too_many = failures.len() as f64 > MAX_FAILED_SHARE * a.runs as f64;
    if data.is_empty() {
        standoff_protocol::elog!("standoff mc: no run succeeded");
        return Ok(Exit::RoleFailed.code());
    }

    let mut stats = statistics(&cfg, &data);
    warnings.append(&mut stats.warnings);
    stats.warnings = warnings;
    for w in &stats.warnings {
        standoff_protocol::elog!("standoff mc: warning: {w}");
    }
    write_csv(&out.join("mc.csv"), &stats)?;
    if let Err(e) = plot(&out, &stats) {
        standoff_protocol::elog!("standoff mc: figures not drawn: {e:#}");
    }
    let info = ReportInfo {
        scenario: label,
        s,
        requested: a.runs,
        seed0: a.seed0,
        jobs: a.jobs,
        failures,
        wall_runs,
        wall_total: t0.elapsed().as_secs_f64(),
    };
    let md = report_markdown(&info, &stats);
    let report_path = out.join("report.md");
    std::fs::write(&report_path, format!("# Monte Carlo: {}\n\n{md}", info.s.name))
        .with_context(|| format!("writing {}", report_path.display()))?;
    if !a.quiet {
        print!("{md}");
    }
    if too_many {
        standoff_protocol::elog!(
            "standoff mc: {} of {} runs failed (more than {:.0} %)",
            info.failures.len(),
            a.runs,
            100.0 * MAX_FAILED_SHARE
        );
        return Ok(Exit::RoleFailed.code());
    }
    Ok(Exit::Ok.code())
}
