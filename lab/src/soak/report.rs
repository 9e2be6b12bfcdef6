//! The soak's outputs: `soak.csv` (one row per run) and the Markdown summary, both pure
//! functions of the plans, verdicts and wall times (the shell writes them).

use std::fmt::Write as _;

use super::judge::{Invariant, Verdict};
use super::plan::{ACTIONS, RunPlan, fault_spec};
use standoff_protocol::scenario::FaultAction;

/// One judged run.
#[derive(Debug, Clone)]
pub struct RunResult {
    /// Its plan.
    pub plan: RunPlan,
    /// `summary.json`'s outcome (`stuck`, `none` without a summary).
    pub outcome: String,
    /// The launcher's exit code (`None`: a signal or the watchdog).
    pub exit: Option<i32>,
    /// Wall time, s.
    pub wall_s: f64,
    /// Executed faults by kind, in the order of [`ACTIONS`] (from `summary.json`'s events; a
    /// killed recorder's own kill is never among them).
    pub executed: [usize; ACTIONS.len()],
    /// The verdict.
    pub verdict: Verdict,
}

/// The header of `soak.csv`.
pub fn csv_header() -> Vec<String> {
    let mut h: Vec<String> = [
        "run",
        "seed",
        "agents",
        "latency",
        "mode",
        "duration",
        "faults",
        "specs",
        "outcome",
        "exit_code",
        "wall_s",
    ]
    .map(str::to_owned)
    .to_vec();
    h.extend(Invariant::ALL.iter().map(|i| i.name().to_owned()));
    h.extend(["lost_samples", "unrecorded_steps", "max_nees", "failures"].map(str::to_owned));
    h
}

/// The `soak.csv` record of one run.
pub fn csv_record(r: &RunResult) -> Vec<String> {
    let p = &r.plan;
    let specs: Vec<String> = p.faults.iter().map(fault_spec).collect();
    let mut v = vec![
        p.index.to_string(),
        p.seed.to_string(),
        p.agents.to_string(),
        p.latency.to_string(),
        mode(p).to_owned(),
        p.duration.to_string(),
        p.faults.len().to_string(),
        specs.join(" "),
        r.outcome.clone(),
        r.exit.map_or_else(|| "signal".to_owned(), |c| c.to_string()),
        format!("{:.3}", r.wall_s),
    ];
    v.extend(
        Invariant::ALL
            .iter()
            .map(|i| if r.verdict.holds(*i) { "ok" } else { "FAIL" }.to_owned()),
    );
    v.push(r.verdict.lost_samples.to_string());
    v.push(r.verdict.unrecorded_steps.to_string());
    v.push(if r.verdict.max_nees.is_finite() {
        format!("{:.2}", r.verdict.max_nees)
    } else {
        String::new()
    });
    let details: Vec<String> = r
        .verdict
        .failures
        .iter()
        .map(|f| format!("{}: {}", f.invariant.name(), f.detail))
        .collect();
    v.push(details.join(" | "));
    v
}

impl RunResult {
    /// Whether the run ended for its recorder's death (in a soak: its planned kill ran).
    pub fn recorder_lost(&self) -> bool {
        self.outcome == standoff_launch::salvage::OUTCOME
    }
}

fn mode(p: &RunPlan) -> &'static str {
    if p.realtime { "realtime" } else { "lockstep" }
}

fn action_name(a: FaultAction) -> &'static str {
    match a {
        FaultAction::Kill => "kill",
        FaultAction::Stop => "stop",
        FaultAction::Continue => "continue",
        FaultAction::Restart => "restart",
        FaultAction::Drop => "drop",
    }
}

/// What the soak ran, for the summary's heading.
#[derive(Debug, Clone)]
pub struct SoakInfo {
    /// The command that reproduces it.
    pub command: String,
    /// Runs planned.
    pub planned_runs: usize,
    /// Whether a Ctrl-C or SIGTERM cut it short.
    pub interrupted: bool,
    /// Wall time of the whole soak, s.
    pub wall_s: f64,
}

/// The Markdown summary: the totals table, faults by kind, and every failure with the command
/// that reproduces its run.
pub fn markdown(info: &SoakInfo, results: &[RunResult]) -> String {
    let mut out = String::new();
    let runs = results.len();
    let count = |f: &dyn Fn(&RunResult) -> bool| results.iter().filter(|r| f(r)).count();
    let failing = count(&|r| !r.verdict.failures.is_empty());
    let failures: usize = results.iter().map(|r| r.verdict.failures.len()).sum();
    let _ = writeln!(out, "Command: `{}`", info.command);
    let _ = writeln!(out);
    if info.interrupted {
        let _ = writeln!(out, "**Interrupted** after {runs} of {} runs.", info.planned_runs);
        let _ = writeln!(out);
    }
    let planned: usize = results.iter().map(|r| r.plan.faults.len()).sum();
    let predicted: usize = results.iter().map(|r| r.plan.expected().executed).sum();
    // A recorder's kill is in no file: the run's outcome says it ran.
    let recorder_kills = count(&|r| r.plan.recorder_kill().is_some());
    let recorders_lost = count(&|r| r.recorder_lost());
    let executed: usize = results.iter().map(|r| r.executed.iter().sum::<usize>()).sum::<usize>() + recorders_lost;
    let lockstep = count(&|r| !r.plan.realtime);
    let lat0 = count(&|r| r.plan.latency == 0);
    let _ = writeln!(out, "| | |");
    let _ = writeln!(out, "|---|---:|");
    let _ = writeln!(
        out,
        "| runs (lockstep / realtime; latency 0 / 1) | {runs} ({lockstep} / {}; {lat0} / {}) |",
        runs - lockstep,
        runs - lat0
    );
    let _ = writeln!(out, "| faults planned / executed | {planned} / {executed} |");
    let _ = writeln!(out, "| faults the plans run up to their ends | {predicted} |");
    let _ = writeln!(
        out,
        "| runs that lost their recorder (steps it took along) | {recorders_lost} ({}) |",
        results.iter().map(|r| r.verdict.unrecorded_steps).sum::<u64>()
    );
    let _ = writeln!(out, "| stuck runs | {} |", count(&|r| r.outcome == "stuck"));
    let _ = writeln!(
        out,
        "| lost samples | {} |",
        results.iter().map(|r| r.verdict.lost_samples).sum::<u64>()
    );
    let total = |f: &dyn Fn(&Verdict) -> usize| results.iter().map(|r| f(&r.verdict)).sum::<usize>();
    let _ = writeln!(out, "| leftover processes | {} |", total(&|v| v.leftover_processes));
    let _ = writeln!(out, "| leftover /dev/shm entries | {} |", total(&|v| v.leftover_shm));
    let _ = writeln!(out, "| panics | {} |", total(&|v| v.panics));
    let _ = writeln!(out, "| invariant failures (runs) | {failures} ({failing}) |");
    let max_nees = results
        .iter()
        .map(|r| r.verdict.max_nees)
        .filter(|v| v.is_finite())
        .fold(f64::NAN, f64::max);
    let _ = writeln!(
        out,
        "| largest NEES of a surviving agent | {} |",
        if max_nees.is_finite() {
            format!("{max_nees:.1}")
        } else {
            "n/a".into()
        }
    );
    let _ = writeln!(out, "| wall time | {:.0} s |", info.wall_s);
    let _ = writeln!(out);

    let _ = writeln!(out, "| fault | planned | executed |");
    let _ = writeln!(out, "|---|---:|---:|");
    for (j, a) in ACTIONS.iter().enumerate() {
        let p: usize = results.iter().map(|r| r.plan.count(*a)).sum();
        let e: usize = results.iter().map(|r| r.executed[j]).sum();
        let _ = writeln!(out, "| {} | {p} | {e} |", action_name(*a));
    }
    let _ = writeln!(out, "| kill of the recorder | {recorder_kills} | {recorders_lost} |");
    let _ = writeln!(out);

    let _ = writeln!(out, "| invariant | runs failing |");
    let _ = writeln!(out, "|---|---:|");
    for inv in Invariant::ALL {
        let _ = writeln!(out, "| {} | {} |", inv.name(), count(&|r| !r.verdict.holds(inv)));
    }
    if failing > 0 {
        let _ = writeln!(out);
        let _ = writeln!(out, "### Failures");
        for r in results.iter().filter(|r| !r.verdict.failures.is_empty()) {
            let _ = writeln!(out);
            let _ = writeln!(
                out,
                "- run {} ({} agents, latency {}, {}, outcome {}, exit {}): `standoff run {}`",
                r.plan.index,
                r.plan.agents,
                r.plan.latency,
                mode(&r.plan),
                r.outcome,
                r.exit.map_or_else(|| "signal".to_owned(), |c| c.to_string()),
                r.plan.args().join(" ")
            );
            for f in &r.verdict.failures {
                let _ = writeln!(out, "  - {}: {}", f.invariant.name(), f.detail);
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::soak::judge::Failure;
    use crate::soak::plan::plan_soak;

    fn result(plan: RunPlan, fail: bool) -> RunResult {
        let mut verdict = Verdict {
            max_nees: 3.5,
            ..Verdict::default()
        };
        if fail {
            verdict.leftover_shm = 1;
            verdict.failures.push(Failure {
                invariant: Invariant::Fates,
                detail: "agent:1 is continued, the plan says rejoined".into(),
            });
            verdict.failures.push(Failure {
                invariant: Invariant::Leftovers,
                detail: "left behind: 1 /dev/shm entries (so_x)".into(),
            });
        }
        RunResult {
            executed: [plan.faults.len(), 0, 0, 0, 0],
            plan,
            outcome: "finished".into(),
            exit: Some(0),
            wall_s: 1.25,
            verdict,
        }
    }

    #[test]
    fn the_tables_count_what_the_runs_hold() {
        let plans = plan_soak(1, 12);
        let n = plans.len();
        let results: Vec<RunResult> = plans.into_iter().enumerate().map(|(i, p)| result(p, i == 1)).collect();
        let info = SoakInfo {
            command: "standoff soak --faults 12 --seed 1".into(),
            planned_runs: n,
            interrupted: false,
            wall_s: 9.0,
        };
        let md = markdown(&info, &results);
        assert!(
            md.contains(&format!("| runs (lockstep / realtime; latency 0 / 1) | {n} (")),
            "{md}"
        );
        assert!(md.contains("| faults planned / executed | 12 / 12 |"), "{md}");
        let predicted: usize = results.iter().map(|r| r.plan.expected().executed).sum();
        assert!(
            md.contains(&format!("| faults the plans run up to their ends | {predicted} |")),
            "{md}"
        );
        assert!(md.contains("| kill of the recorder | "), "{md}");
        assert!(md.contains("| invariant failures (runs) | 2 (1) |"), "{md}");
        assert!(md.contains("| leftover /dev/shm entries | 1 |"), "{md}");
        assert!(md.contains("| leftover processes | 0 |"), "{md}");
        assert!(md.contains("| fates | 1 |"), "{md}");
        assert!(md.contains("  - fates: agent:1 is continued"), "{md}");
        assert!(
            md.contains(&format!("`standoff run {}`", results[1].plan.args().join(" "))),
            "{md}"
        );
        let rec = csv_record(&results[1]);
        let header = csv_header();
        assert_eq!(rec.len(), header.len());
        let mut names = header.clone();
        names.sort();
        names.dedup();
        assert_eq!(
            names.len(),
            header.len(),
            "every column has a name of its own: {header:?}"
        );
        assert_eq!(rec[header.iter().position(|h| h == "exit_code").unwrap()], "0");
        assert_eq!(rec[csv_header().iter().position(|h| h == "fates").unwrap()], "FAIL");
        assert_eq!(rec[csv_header().iter().position(|h| h == "samples").unwrap()], "ok");
    }
}
