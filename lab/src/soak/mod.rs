//! `standoff soak`: random faults against whole swarms, and invariants checked after each run.
//!
//! The plan ([`plan::plan_soak`]: run sizes, latencies, modes, durations and the planned
//! `--fault`s of every run) is a pure function of `--seed`; each run is a child `standoff run`
//! of this executable with its own run id and directory, under a watchdog
//! ([`wall_limit`]) that kills it and counts it as stuck; then [`judge::judge`], pure too,
//! checks its invariants against what the plan predicts. `docs/reliability.md` (*Soak*)
//! describes both and has today's summary.
//!
//! Here: the command and the shell (spawning, the watchdog, reading a run's files and what
//! it left in `/proc` and `/dev/shm`); `plan` the runs, `judge` the invariants, `report`
//! `soak.csv` and `summary.md`.
//!
//! What it does not do: run two swarms at once (a soak's runs must not starve each other
//! into deadline misses on two cores), or keep the files of a run that passed (`--keep`).

pub mod judge;
pub mod plan;
pub mod report;

use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use standoff_launch::cli::Exit;
use standoff_launch::interrupt::Interrupt;
use standoff_launch::{recorder, report as run_report};
use standoff_protocol::service::{self, RunId};

use judge::{Observation, judge};
use plan::{ACTIONS, RunPlan};
use report::{RunResult, SoakInfo};
use standoff_launch::procs::{descendants, processes_of};

/// `standoff soak`.
#[derive(Debug, clap::Args)]
pub struct SoakArgs {
    /// Planned faults in total, spread over as many runs as they take (1 to 6 a run).
    #[arg(long)]
    pub faults: usize,
    /// Seed of the plan: the same seed gives the same runs and faults.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output directory (default: runs/soak-<seed>): `soak.csv`, `summary.md`, and
    /// `runs/run-NNNN/` of every run that failed.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Keep the files of every run, not only of those that failed.
    #[arg(long)]
    pub keep: bool,
    /// Print no progress (failures and the summary are still printed).
    #[arg(long)]
    pub quiet: bool,
}

/// How long a run may take before the watchdog kills it and counts it as stuck: a minute of
/// margin over what it needs (the realtime duration; 8 s more for each stop nothing undoes,
/// which the launcher's shutdown waits out before SIGCONT + SIGTERM).
pub fn wall_limit(p: &RunPlan) -> Duration {
    let realtime = if p.realtime { u64::from(p.duration) } else { 0 };
    Duration::from_secs(60 + realtime + 8 * p.unresolved_stops() as u64)
}

fn sigkill(pid: u32) {
    let _ = kill(Pid::from_raw(pid as i32), Signal::SIGKILL);
}

/// Kills what a run left and removes its iceoryx2 resources with iceoryx2's own calls, so
/// that one broken run does not pile up on the machine (its leftovers were counted first).
fn clean_up(run: &RunId) {
    let left = processes_of(run.as_str());
    for &p in &left {
        sigkill(p);
    }
    // The killed are reaped by whoever adopted them; wait (bounded) until they are gone.
    let t0 = Instant::now();
    while !processes_of(run.as_str()).is_empty() && t0.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(20));
    }
    let _ = service::remove_run_leftovers(run);
}

fn status_parts(st: &ExitStatus) -> (Option<i32>, Option<i32>) {
    use std::os::unix::process::ExitStatusExt;
    (st.code(), st.signal())
}

/// Runs one plan as a child `standoff run` into `dir` and observes it.
fn run_one(exe: &Path, p: &RunPlan, dir: &Path, interrupt: &Interrupt) -> Result<(Observation, f64)> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let run_text = format!("sk{}r{}", std::process::id(), p.index);
    let run = RunId::new(&run_text).map_err(|e| anyhow::anyhow!("{e}"))?;
    let log = dir.join("stderr.log");
    let err = std::fs::File::create(&log).with_context(|| format!("creating {}", log.display()))?;
    let mut cmd = Command::new(exe);
    standoff_launch::interrupt::die_with_me(&mut cmd);
    cmd.arg("run")
        .args(["--run", &run_text, "--quiet", "--no-plots", "--timing", "--out"])
        .arg(dir)
        .args(p.args())
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(err);
    let t0 = Instant::now();
    let mut child = cmd.spawn().with_context(|| format!("spawning {}", exe.display()))?;
    let pid = child.id();
    interrupt.track(pid);
    let (tx, rx) = mpsc::channel();
    let waiter = std::thread::spawn(move || {
        let _ = tx.send(child.wait());
    });
    let mut o = Observation::default();
    let status = match rx.recv_timeout(wall_limit(p)) {
        Ok(st) => st,
        Err(_) => {
            o.stuck = true;
            for q in descendants(pid).into_iter().chain([pid]) {
                sigkill(q);
            }
            rx.recv().unwrap_or_else(|_| Err(std::io::Error::other("waiter gone")))
        }
    };
    let _ = waiter.join();
    interrupt.untrack(pid);
    let wall = t0.elapsed().as_secs_f64();
    if let Ok(st) = &status {
        (o.exit, o.signal) = status_parts(st);
    }
    if o.stuck {
        clean_up(&run);
    }
    o.leftover_processes = processes_of(&run_text);
    o.leftover_nodes = service::count_nodes(&run).unwrap_or((usize::MAX, usize::MAX));
    o.leftover_shm = service::shm_entries(&run);
    if !o.leftover_processes.is_empty() || o.leftover_nodes != (0, 0) || !o.leftover_shm.is_empty() {
        clean_up(&run);
    }
    o.panics = std::fs::read_to_string(&log)
        .unwrap_or_default()
        .lines()
        .filter(|l| l.contains("panicked at"))
        .map(str::to_owned)
        .collect();
    let summary = recorder::read_summary(dir).map_err(|e| format!("{e:#}"));
    if let Ok(s) = &summary {
        o.rederived =
            Some(run_report::summary_from_files(dir, &s.run, &s.outcome, &s.scenario).map_err(|e| format!("{e:#}")));
    }
    o.summary = Some(summary);
    o.world_steps = std::fs::read_to_string(dir.join("timing.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .and_then(|j| j["steps"].as_u64());
    o.telemetry = Some(crate::mc::read_telemetry(&dir.join("telemetry.csv"), p.seed).map_err(|e| format!("{e:#}")));
    o.mcap_complete = std::fs::read(dir.join("run.mcap"))
        .ok()
        .map(|b| standoff_launch::salvage::mcap_complete(&b));
    // A partial run must read like any other: its report and its figures, as a user gets them.
    let partial = matches!(p.expected().outcome, plan::Outcome::RecorderLost { .. })
        || matches!(&o.summary, Some(Ok(s)) if s.outcome == standoff_launch::salvage::OUTCOME);
    if partial && !o.stuck {
        let outcome = match &o.summary {
            Some(Ok(s)) => s.outcome.clone(),
            _ => standoff_launch::salvage::OUTCOME.to_owned(),
        };
        for what in ["report", "plot"] {
            let res = read_back(exe, what, dir, interrupt).and_then(|stdout| {
                if what == "report" && !stdout.contains(&outcome) {
                    Err(format!("its table does not say {outcome}"))
                } else {
                    Ok(())
                }
            });
            o.readers.push((what.to_owned(), res));
        }
    }
    Ok((o, wall))
}

/// How long `standoff report DIR` or `standoff plot DIR` may take on a soak run's directory.
const READ_BACK_LIMIT: Duration = Duration::from_secs(60);

/// Runs `standoff <what> DIR` as a child; its stdout, or why it failed (exit code and the
/// last line of its stderr, or the watchdog).
fn read_back(exe: &Path, what: &str, dir: &Path, interrupt: &Interrupt) -> Result<String, String> {
    let mut cmd = Command::new(exe);
    standoff_launch::interrupt::die_with_me(&mut cmd);
    cmd.arg(what)
        .arg(dir)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let child = cmd.spawn().map_err(|e| format!("spawning: {e}"))?;
    let pid = child.id();
    interrupt.track(pid);
    let (tx, rx) = mpsc::channel();
    let waiter = std::thread::spawn(move || {
        let _ = tx.send(child.wait_with_output());
    });
    let out = match rx.recv_timeout(READ_BACK_LIMIT) {
        Ok(out) => out,
        Err(_) => {
            sigkill(pid);
            let _ = rx.recv();
            let _ = waiter.join();
            interrupt.untrack(pid);
            return Err(format!("no answer within {} s", READ_BACK_LIMIT.as_secs()));
        }
    };
    let _ = waiter.join();
    interrupt.untrack(pid);
    let out = out.map_err(|e| format!("waiting: {e}"))?;
    if out.status.success() {
        return Ok(String::from_utf8_lossy(&out.stdout).into_owned());
    }
    let stderr = String::from_utf8_lossy(&out.stderr);
    Err(format!(
        "{} ({})",
        out.status,
        stderr.lines().last().unwrap_or("no message")
    ))
}

/// The planned faults a run's world executed, by kind in the order of [`ACTIONS`].
fn executed_by_kind(o: &Observation) -> [usize; ACTIONS.len()] {
    let mut n = [0; ACTIONS.len()];
    if let Some(Ok(s)) = &o.summary {
        for e in s.events.iter().filter(|e| e.kind == "fault_executed") {
            let action = e
                .fault
                .and_then(|i| s.scenario.faults.get(i as usize))
                .map(|f| f.action);
            if let Some(j) = action.and_then(|a| ACTIONS.iter().position(|b| *b == a)) {
                n[j] += 1;
            }
        }
    }
    n
}

/// `standoff soak`: plans the runs, runs and judges each, writes `soak.csv` and `summary.md`
/// and prints the summary; returns the exit code (`RoleFailed` when an invariant failed).
///
/// # Errors
/// Failures of the command itself (output directory, spawning, writing the results).
pub fn soak(a: &SoakArgs) -> Result<i32> {
    let t0 = Instant::now();
    if a.faults == 0 {
        standoff_protocol::elog!("standoff soak: --faults must be at least 1");
        return Ok(Exit::Invalid.code());
    }
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs").join(format!("soak-{}", a.seed)));
    let runs_dir = out.join("runs");
    std::fs::create_dir_all(&runs_dir).with_context(|| format!("creating {}", runs_dir.display()))?;
    let exe = std::env::current_exe().context("locating the standoff executable")?;
    // Before any thread starts, so that every thread leaves SIGINT and SIGTERM to it.
    let interrupt = Interrupt::install()?;
    let plans = plan::plan_soak(a.seed, a.faults);
    let command = format!("standoff soak --faults {} --seed {}", a.faults, a.seed);
    if !a.quiet {
        standoff_protocol::elog!(
            "standoff soak: {} faults in {} runs (seed {}) -> {}",
            a.faults,
            plans.len(),
            a.seed,
            out.display()
        );
    }
    let mut results: Vec<RunResult> = Vec::with_capacity(plans.len());
    for p in &plans {
        if interrupt.requested() {
            break;
        }
        let dir = runs_dir.join(format!("run-{:04}", p.index));
        let (o, wall) = run_one(&exe, p, &dir, &interrupt)?;
        if interrupt.requested() {
            // Cut short by us, not by a fault: not judged.
            break;
        }
        let verdict = judge(p, &o);
        let outcome = match (&o.summary, o.stuck) {
            (_, true) => "stuck".to_owned(),
            (Some(Ok(s)), _) => s.outcome.clone(),
            _ => "none".to_owned(),
        };
        let r = RunResult {
            plan: p.clone(),
            outcome,
            exit: o.exit,
            wall_s: wall,
            executed: executed_by_kind(&o),
            verdict,
        };
        let line = format!(
            "standoff soak: {}/{} {} agents, latency {}, {} {} s, {} faults -> {}, {wall:.2} s: {}",
            p.index + 1,
            plans.len(),
            p.agents,
            p.latency,
            if p.realtime { "realtime" } else { "lockstep" },
            p.duration,
            p.faults.len(),
            r.outcome,
            if r.verdict.failures.is_empty() { "ok" } else { "FAIL" }
        );
        if !r.verdict.failures.is_empty() {
            standoff_protocol::elog!("{line}");
            standoff_protocol::elog!("  standoff run {}", p.args().join(" "));
            for f in &r.verdict.failures {
                standoff_protocol::elog!("  {}: {}", f.invariant.name(), f.detail);
            }
        } else if !a.quiet {
            standoff_protocol::elog!("{line}");
        }
        if r.verdict.failures.is_empty() && !a.keep {
            let _ = std::fs::remove_dir_all(&dir);
        }
        results.push(r);
    }
    let interrupted = interrupt.requested();
    let mut w = csv::Writer::from_path(out.join("soak.csv")).context("creating soak.csv")?;
    w.write_record(report::csv_header())?;
    for r in &results {
        w.write_record(report::csv_record(r))?;
    }
    w.flush()?;
    let info = SoakInfo {
        command,
        planned_runs: plans.len(),
        interrupted,
        wall_s: t0.elapsed().as_secs_f64(),
    };
    let md = report::markdown(&info, &results);
    let md_path = out.join("summary.md");
    std::fs::write(&md_path, format!("# Soak\n\n{md}")).with_context(|| format!("writing {}", md_path.display()))?;
    print!("{md}");
    if interrupted {
        standoff_protocol::elog!(
            "standoff soak: interrupted after {} of {} runs; the tables cover those",
            results.len(),
            plans.len()
        );
        return Ok(Exit::Interrupted.code());
    }
    if results.iter().any(|r| !r.verdict.failures.is_empty()) {
        return Ok(Exit::RoleFailed.code());
    }
    Ok(Exit::Ok.code())
}
