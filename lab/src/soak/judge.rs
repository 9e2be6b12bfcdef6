//! Whether a soak run passes: a pure function of its plan and of what the shell observed
//! ([`judge`]), one [`Failure`] per broken invariant, each with its details.
//!
//! The invariants, in the order they are checked:
//! - [`Invariant::Ends`]: the run ended within its wall-time limit (the watchdog did not kill
//!   it), and its world ran every step of the scenario or stopped where the plan empties the
//!   swarm or kills the recorder.
//! - [`Invariant::Exit`]: exit code and outcome are documented ones, agree with each other
//!   and with the plan's prediction; no process died of a signal.
//! - [`Invariant::Samples`]: the recorder lost no sample: `telemetry.csv` holds one row per
//!   agent for every step the world published (its own count, `timing.json`), steps 0, 1, ...
//!   each once, and `summary.json` counts the same steps with no missing one. A killed
//!   recorder loses what it had not written out: its telemetry holds whole steps 0, 1, ... up
//!   to at most the world's last (a row per agent each), and the summary counts them.
//! - [`Invariant::Report`]: `summary.json` is what its files give when computed again with
//!   the report's own code (`report::summary_from_files`), to the last digit.
//! - [`Invariant::Files`]: `run.mcap` is a complete recording (`salvage::mcap_complete`), and
//!   `standoff report DIR` and `standoff plot DIR` read the directory of a run that lost its
//!   recorder.
//! - [`Invariant::Fates`]: every agent's fate is the plan's, every planned fault up to the
//!   end was executed and none failed. Of a run that lost its recorder, each fate is one of
//!   the stages on the agent's planned way to its fate at the stop (the files lose what the
//!   recorder had not written out), and its files hold no more executed faults than ran
//!   before the recorder's kill.
//! - [`Invariant::Leftovers`]: no process naming the run, no iceoryx2 node and no `/dev/shm`
//!   entry of the run remain.
//! - [`Invariant::Panics`]: no `panicked at` on the run's stderr.
//! - [`Invariant::Estimates`]: every agent alive at the last step kept a finite estimate with
//!   a positive definite covariance while it took part, and its NEES stayed bounded
//!   ([`NEES_MAX`] at any step, [`NEES_MEAN_MAX`] on average).
//!
//! What it does not judge: how good the tracking is (the Monte Carlo does), wall times.

use standoff_core::estimation::{self, Gaussian};
use standoff_launch::report::Summary;

use super::plan::{Expected, Outcome, RunPlan};
use crate::mc::RunData;

/// Largest NEES (4 degrees of freedom) of a surviving agent's estimate at any step it took
/// part in. A consistent filter's NEES is chi-square with mean 4 (0.1 % above 18.5); the
/// bound is far beyond what faults do to a working filter (a rejoining agent's first steps,
/// message losses) and below what a diverged or grossly over-confident one gives
/// (`docs/paper-errata.md`, erratum 11: NEES ~1e5).
pub const NEES_MAX: f64 = 1e3;
/// Largest mean NEES of a surviving agent over the steps it took part in (the nominal 4 and
/// the 4.2 of `docs/fusion.md` ten times over).
pub const NEES_MEAN_MAX: f64 = 40.0;

/// The exit codes `docs/cli.md` documents for `standoff run`.
pub const RUN_EXIT_CODES: [i32; 7] = [0, 3, 4, 5, 6, 7, 9];

/// An invariant of a soak run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Invariant {
    /// The run ended in time and ran its steps.
    Ends,
    /// Exit code and outcome.
    Exit,
    /// No sample lost.
    Samples,
    /// The summary agrees with the telemetry.
    Report,
    /// `run.mcap` complete; a partial run readable.
    Files,
    /// Fates and faults as planned.
    Fates,
    /// Nothing of the run left.
    Leftovers,
    /// No panic.
    Panics,
    /// Estimates finite, NEES bounded.
    Estimates,
}

impl Invariant {
    /// Every invariant, in the order of `soak.csv`'s columns.
    pub const ALL: [Invariant; 9] = [
        Invariant::Ends,
        Invariant::Exit,
        Invariant::Samples,
        Invariant::Report,
        Invariant::Files,
        Invariant::Fates,
        Invariant::Leftovers,
        Invariant::Panics,
        Invariant::Estimates,
    ];

    /// Its name in `soak.csv` and the summary.
    pub fn name(self) -> &'static str {
        match self {
            Invariant::Ends => "ends",
            Invariant::Exit => "exit",
            Invariant::Samples => "samples",
            Invariant::Report => "report",
            Invariant::Files => "files",
            Invariant::Fates => "fates",
            Invariant::Leftovers => "leftovers",
            Invariant::Panics => "panics",
            Invariant::Estimates => "estimates",
        }
    }
}

/// One broken invariant of one run.
#[derive(Debug, Clone, PartialEq)]
pub struct Failure {
    /// Which.
    pub invariant: Invariant,
    /// What was seen, one line.
    pub detail: String,
}

/// What the soak's shell saw of one run.
#[derive(Debug, Clone, Default)]
pub struct Observation {
    /// The watchdog killed it.
    pub stuck: bool,
    /// The launcher's exit code (`None`: killed by a signal).
    pub exit: Option<i32>,
    /// The signal that ended the launcher, if one did.
    pub signal: Option<i32>,
    /// `summary.json`, or why it could not be read.
    pub summary: Option<Result<Summary, String>>,
    /// The summary computed again from the run's files, or why it could not be.
    pub rederived: Option<Result<Summary, String>>,
    /// The steps the world published (`timing.json`), if it wrote its count.
    pub world_steps: Option<u64>,
    /// `telemetry.csv`, or why it could not be read.
    pub telemetry: Option<Result<RunData, String>>,
    /// Whether `run.mcap` is a complete recording (`None`: not read).
    pub mcap_complete: Option<bool>,
    /// The commands run on the directory after the run (`standoff report DIR`, `standoff
    /// plot DIR`: for a run that lost its recorder), each with its result.
    pub readers: Vec<(String, Result<(), String>)>,
    /// Processes naming the run after it ended.
    pub leftover_processes: Vec<u32>,
    /// iceoryx2 nodes of the run after it ended (alive, dead).
    pub leftover_nodes: (usize, usize),
    /// `/dev/shm` entries of the run after it ended.
    pub leftover_shm: Vec<String>,
    /// The `panicked at` lines of its stderr.
    pub panics: Vec<String>,
}

/// The verdict on one run.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Verdict {
    /// Every broken invariant (empty: the run passes).
    pub failures: Vec<Failure>,
    /// Telemetry rows the world published that `telemetry.csv` lacks (a killed recorder's
    /// aside).
    pub lost_samples: u64,
    /// Steps the world published that a killed recorder took with it (not lost samples: it
    /// could not write them out).
    pub unrecorded_steps: u64,
    /// The largest NEES of a surviving agent (NaN when none was computed).
    pub max_nees: f64,
    /// Processes of the run left after it ended.
    pub leftover_processes: usize,
    /// `/dev/shm` entries of the run left after it ended.
    pub leftover_shm: usize,
    /// Panics on its stderr.
    pub panics: usize,
}

impl Verdict {
    /// Whether `inv` holds.
    pub fn holds(&self, inv: Invariant) -> bool {
        !self.failures.iter().any(|f| f.invariant == inv)
    }

    fn fail(&mut self, invariant: Invariant, detail: String) {
        self.failures.push(Failure { invariant, detail });
    }
}

/// Judges one run against its plan.
pub fn judge(plan: &RunPlan, o: &Observation) -> Verdict {
    let mut v = Verdict {
        max_nees: f64::NAN,
        ..Verdict::default()
    };
    let expected = plan.expected();
    v.leftover_processes = o.leftover_processes.len();
    v.leftover_shm = o.leftover_shm.len();
    v.panics = o.panics.len();
    check_leftovers(&mut v, o);
    if !o.panics.is_empty() {
        v.fail(
            Invariant::Panics,
            format!("{} panic(s): {}", o.panics.len(), o.panics[0]),
        );
    }
    if o.stuck {
        v.fail(Invariant::Ends, "stuck: killed by the watchdog".into());
        return v;
    }
    let summary = match &o.summary {
        Some(Ok(s)) => Some(s),
        Some(Err(e)) => {
            v.fail(Invariant::Exit, format!("no summary: {e}"));
            None
        }
        None => {
            v.fail(Invariant::Exit, "no summary".into());
            None
        }
    };
    check_exit(&mut v, o, summary, expected.outcome);
    let Some(summary) = summary else { return v };

    // The steps the world ran.
    let want_steps = expected.outcome.stop().unwrap_or(summary.scenario.steps() + 1);
    match o.world_steps {
        Some(w) if w != want_steps => v.fail(
            Invariant::Ends,
            format!("the world published {w} steps; the plan has {want_steps}"),
        ),
        None => v.fail(Invariant::Ends, "the world wrote no step count (timing.json)".into()),
        _ => {}
    }

    match &o.telemetry {
        Some(Ok(data)) => {
            check_samples(&mut v, plan, &expected, o.world_steps, summary, data);
            check_estimates(&mut v, data);
        }
        Some(Err(e)) => v.fail(Invariant::Samples, format!("telemetry.csv unreadable: {e}")),
        None => v.fail(Invariant::Samples, "telemetry.csv not read".into()),
    }
    match &o.rederived {
        Some(Ok(again)) => {
            let diffs = json_diff(summary, again);
            if !diffs.is_empty() {
                v.fail(
                    Invariant::Report,
                    format!(
                        "summary.json differs from its files at {} place(s): {}",
                        diffs.len(),
                        diffs.iter().take(4).cloned().collect::<Vec<_>>().join("; ")
                    ),
                );
            }
        }
        Some(Err(e)) => v.fail(Invariant::Report, format!("the files do not give a summary: {e}")),
        None => v.fail(Invariant::Report, "summary not computed again".into()),
    }
    check_files(&mut v, o, summary, &expected);
    check_fates(&mut v, summary, &expected);
    v
}

/// Whether a run's files are whole and readable: the recording complete; `report` and `plot`
/// read a run that lost its recorder (and any other they were run on).
fn check_files(v: &mut Verdict, o: &Observation, summary: &Summary, expected: &Expected) {
    let mut problems = Vec::new();
    match o.mcap_complete {
        Some(true) => {}
        Some(false) => problems.push("run.mcap is not a complete recording".to_owned()),
        None => problems.push("run.mcap not read".to_owned()),
    }
    let partial = matches!(expected.outcome, Outcome::RecorderLost { .. })
        || summary.outcome == standoff_launch::salvage::OUTCOME;
    if partial {
        for what in ["report", "plot"] {
            if !o.readers.iter().any(|(c, _)| c == what) {
                problems.push(format!("standoff {what} was not run on the directory"));
            }
        }
    }
    for (c, r) in &o.readers {
        if let Err(e) = r {
            problems.push(format!("standoff {c}: {e}"));
        }
    }
    if !problems.is_empty() {
        v.fail(Invariant::Files, problems.join("; "));
    }
}

fn check_leftovers(v: &mut Verdict, o: &Observation) {
    let mut what = Vec::new();
    if !o.leftover_processes.is_empty() {
        what.push(format!("processes {:?}", o.leftover_processes));
    }
    if o.leftover_nodes != (0, 0) {
        what.push(format!(
            "iceoryx2 nodes (alive {}, dead {})",
            o.leftover_nodes.0, o.leftover_nodes.1
        ));
    }
    if !o.leftover_shm.is_empty() {
        what.push(format!(
            "{} /dev/shm entries ({})",
            o.leftover_shm.len(),
            o.leftover_shm[0]
        ));
    }
    if !what.is_empty() {
        v.fail(Invariant::Leftovers, format!("left behind: {}", what.join(", ")));
    }
}

fn check_exit(v: &mut Verdict, o: &Observation, summary: Option<&Summary>, want: Outcome) {
    let Some(code) = o.exit else {
        v.fail(
            Invariant::Exit,
            format!("the launcher died of signal {}", o.signal.unwrap_or(0)),
        );
        return;
    };
    if !RUN_EXIT_CODES.contains(&code) {
        v.fail(
            Invariant::Exit,
            format!("exit {code} is not a documented code of standoff run"),
        );
    }
    let want_code = want.exit().code();
    let outcome = summary.map(|s| s.outcome.as_str());
    if code != want_code || outcome.is_some_and(|x| x != want.name()) {
        v.fail(
            Invariant::Exit,
            format!(
                "exit {code}, outcome {}; the plan predicts exit {want_code}, outcome {}",
                outcome.unwrap_or("(none)"),
                want.name()
            ),
        );
    }
}

fn check_samples(
    v: &mut Verdict,
    plan: &RunPlan,
    expected: &Expected,
    world_steps: Option<u64>,
    summary: &Summary,
    data: &RunData,
) {
    let n = plan.agents as u64;
    let rows: u64 = data.steps.iter().map(|s| s.rows.len() as u64).sum();
    let recorded = data.steps.len() as u64;
    // A killed recorder loses what it had not written out; the rest must be whole.
    let killed = matches!(expected.outcome, Outcome::RecorderLost { .. });
    let mut problems = Vec::new();
    if let Some(w) = world_steps {
        if killed {
            v.unrecorded_steps = w.saturating_sub(recorded);
        } else {
            v.lost_samples = (w * n).saturating_sub(rows);
            if rows != w * n {
                problems.push(format!("{rows} telemetry rows for {w} published steps of {n} agents"));
            }
        }
        if let Some(s) = data.steps.iter().find(|s| s.step >= w) {
            problems.push(format!("a row of step {} beyond the world's last", s.step));
        }
    }
    if let Some((i, s)) = data.steps.iter().enumerate().find(|(i, s)| s.step != *i as u64) {
        problems.push(format!("telemetry.csv has step {} where step {i} belongs", s.step));
    }
    if let Some(s) = data.steps.iter().find(|s| s.rows.len() as u64 != n) {
        problems.push(format!("step {} has {} rows of {n}", s.step, s.rows.len()));
    }
    if summary.steps != data.steps.len() as u64 {
        problems.push(format!(
            "summary.json counts {} steps, telemetry.csv has {}",
            summary.steps,
            data.steps.len()
        ));
    }
    if !killed && world_steps.is_some_and(|w| w != summary.steps) {
        problems.push(format!("summary.json counts {} steps", summary.steps));
    }
    if summary.missing_steps != 0 {
        problems.push(format!("summary.json reports {} missing steps", summary.missing_steps));
    }
    if !problems.is_empty() {
        v.fail(Invariant::Samples, problems.join("; "));
    }
}

fn check_estimates(v: &mut Verdict, data: &RunData) {
    let Some(last) = data.steps.last() else { return };
    for survivor in last.rows.iter().filter(|r| r.alive) {
        let id = survivor.agent;
        let (mut sum, mut n, mut max, mut max_step) = (0.0, 0usize, f64::NEG_INFINITY, 0);
        for s in &data.steps {
            let Some(r) = s.rows.iter().find(|r| r.agent == id && r.alive) else {
                continue;
            };
            let nees = Gaussian::new(r.est, r.cov).and_then(|g| estimation::nees(&g, r.target));
            match nees {
                Ok(e) if e.is_finite() => {
                    sum += e;
                    n += 1;
                    if e > max {
                        (max, max_step) = (e, s.step);
                    }
                }
                Ok(e) => {
                    v.fail(Invariant::Estimates, format!("agent:{id} at step {}: NEES {e}", s.step));
                    return;
                }
                Err(e) => {
                    v.fail(Invariant::Estimates, format!("agent:{id} at step {}: {e}", s.step));
                    return;
                }
            }
        }
        if n == 0 {
            continue;
        }
        v.max_nees = if v.max_nees.is_nan() { max } else { v.max_nees.max(max) };
        let mean = sum / n as f64;
        if max > NEES_MAX || mean > NEES_MEAN_MAX {
            v.fail(
                Invariant::Estimates,
                format!(
                    "agent:{id}: NEES {max:.1} at step {max_step}, mean {mean:.1} over {n} steps (bounds {NEES_MAX}, {NEES_MEAN_MAX})"
                ),
            );
        }
    }
}

fn check_fates(v: &mut Verdict, summary: &Summary, expected: &Expected) {
    let mut problems = Vec::new();
    let killed = matches!(expected.outcome, Outcome::RecorderLost { .. });
    for (i, want) in expected.fates.iter().enumerate() {
        let stages = &expected.stages[i];
        match summary.agents.get(i) {
            Some(a) if a.fate == *want => {}
            // The files of a killed recorder may end before the agent's last stage.
            Some(a) if killed && stages.contains(&a.fate.as_str()) => {}
            Some(a) if killed => problems.push(format!(
                "agent:{i} is {}, the plan says {} by the stop",
                a.fate,
                stages.join(" then ")
            )),
            Some(a) => problems.push(format!("agent:{i} is {}, the plan says {want}", a.fate)),
            None => problems.push(format!("agent:{i} is not in summary.json")),
        }
    }
    let executed = summary.events.iter().filter(|e| e.kind == "fault_executed").count();
    if killed {
        // The recorder's own kill is executed after its death: never in its files.
        if executed >= expected.executed {
            problems.push(format!(
                "{executed} faults executed in the files, the plan runs {} before the recorder's kill",
                expected.executed - 1
            ));
        }
    } else if executed != expected.executed {
        problems.push(format!(
            "{executed} faults executed, the plan has {} up to its end",
            expected.executed
        ));
    }
    for e in summary.events.iter().filter(|e| e.kind == "fault_failed") {
        problems.push(format!(
            "fault #{} on {} failed at step {}",
            e.fault.unwrap_or(u32::MAX),
            e.node,
            e.step
        ));
    }
    if !problems.is_empty() {
        v.fail(Invariant::Fates, problems.join("; "));
    }
}

/// The places where two summaries differ, as `path: a != b` (JSON, so NaN, written as
/// `null`, equals NaN; numbers compare to the last digit).
fn json_diff(a: &Summary, b: &Summary) -> Vec<String> {
    fn walk(path: &str, a: &serde_json::Value, b: &serde_json::Value, out: &mut Vec<String>) {
        use serde_json::Value as V;
        match (a, b) {
            (V::Object(x), V::Object(y)) => {
                for (k, va) in x {
                    match y.get(k) {
                        Some(vb) => walk(&format!("{path}.{k}"), va, vb, out),
                        None => out.push(format!("{path}.{k}: missing")),
                    }
                }
                for k in y.keys().filter(|k| !x.contains_key(*k)) {
                    out.push(format!("{path}.{k}: extra"));
                }
            }
            (V::Array(x), V::Array(y)) if x.len() == y.len() => {
                for (i, (va, vb)) in x.iter().zip(y).enumerate() {
                    walk(&format!("{path}[{i}]"), va, vb, out);
                }
            }
            _ if a != b => out.push(format!("{path}: {a} != {b}")),
            _ => {}
        }
    }
    let (Ok(a), Ok(b)) = (serde_json::to_value(a), serde_json::to_value(b)) else {
        return vec!["a summary does not serialize".into()];
    };
    let mut out = Vec::new();
    walk("", &a, &b, &mut out);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mc::{AgentRow, StepRows};
    use standoff_core::nalgebra::{Matrix4, Vector2, Vector4};
    use standoff_launch::report::Accumulator;
    use standoff_protocol::scenario::{self, Fault, FaultAction, NodeRef};

    fn plan(agents: usize, faults: Vec<Fault>) -> RunPlan {
        RunPlan {
            index: 0,
            seed: 1,
            agents,
            latency: 1,
            realtime: false,
            duration: 10,
            faults,
        }
    }

    fn scenario(p: &RunPlan) -> scenario::Scenario {
        let mut s = scenario::load(scenario::embedded("paper").unwrap())
            .unwrap()
            .with_agent_count(p.agents);
        s.duration = f64::from(p.duration);
        s.faults = p.faults.clone();
        s
    }

    fn data(p: &RunPlan, steps: u64) -> RunData {
        RunData {
            seed: p.seed,
            steps: (0..steps)
                .map(|k| StepRows {
                    step: k,
                    t: k as f64,
                    rows: (0..p.agents as u32)
                        .map(|agent| AgentRow {
                            agent,
                            alive: true,
                            robot: Vector2::new(500.0, 0.0),
                            target: Vector4::new(10.0, -10.0, 1.0, 0.0),
                            est: Vector4::zeros(),
                            cov: Matrix4::identity() * 100.0,
                            team_step: k,
                            team: Vector4::zeros(),
                            team_cov: Matrix4::identity(),
                            phase: 0.0,
                        })
                        .collect(),
                })
                .collect(),
        }
    }

    /// A run that did everything right, as the shell would see it.
    fn good(p: &RunPlan) -> Observation {
        let s = scenario(p);
        let mut acc = Accumulator::new(&s);
        let steps = s.steps() + 1;
        for _ in 0..steps {
            acc.add_step(&[]);
        }
        let mut sum = acc.finish("r", "finished", &s);
        sum.steps = steps;
        Observation {
            exit: Some(0),
            summary: Some(Ok(sum.clone())),
            rederived: Some(Ok(sum)),
            world_steps: Some(steps),
            telemetry: Some(Ok(data(p, steps))),
            mcap_complete: Some(true),
            ..Observation::default()
        }
    }

    #[test]
    fn a_run_that_does_what_its_plan_says_passes() {
        let p = plan(2, vec![]);
        let v = judge(&p, &good(&p));
        assert_eq!(v.failures, []);
        assert_eq!(v.lost_samples, 0);
        // NEES of an error (10, -10, 1, 0) with P = 100 I: 2.01.
        assert!((v.max_nees - 2.01).abs() < 1e-12, "{}", v.max_nees);
    }

    fn broken(p: &RunPlan, o: &Observation) -> Vec<Invariant> {
        let mut v: Vec<Invariant> = judge(p, o).failures.iter().map(|f| f.invariant).collect();
        v.dedup();
        v
    }

    #[test]
    fn each_broken_invariant_is_named() {
        let p = plan(2, vec![]);
        let mut o = good(&p);
        o.stuck = true;
        assert_eq!(broken(&p, &o), [Invariant::Ends]);

        let mut o = good(&p);
        o.exit = Some(7);
        assert_eq!(broken(&p, &o), [Invariant::Exit]);
        o.exit = Some(8);
        let v = judge(&p, &o);
        assert!(v.failures[0].detail.contains("not a documented code"), "{v:?}");
        o.exit = None;
        o.signal = Some(11);
        assert_eq!(broken(&p, &o), [Invariant::Exit]);

        // One row of the last step lost: 1 sample, and the summary no longer matches.
        let mut o = good(&p);
        if let Some(Ok(d)) = &mut o.telemetry {
            d.steps.last_mut().unwrap().rows.pop();
        }
        let v = judge(&p, &o);
        assert_eq!(v.lost_samples, 1);
        assert_eq!(broken(&p, &o), [Invariant::Samples]);

        let mut o = good(&p);
        if let Some(Ok(s)) = &mut o.rederived {
            s.agents[1].rms_position_error = 1.0;
        }
        let v = judge(&p, &o);
        assert_eq!(broken(&p, &o), [Invariant::Report]);
        assert!(
            v.failures[0]
                .detail
                .contains(".agents[1].rms_position_error: null != 1.0"),
            "{v:?}"
        );

        let mut o = good(&p);
        if let Some(Ok(s)) = &mut o.summary {
            s.agents[0].fate = "continued".into();
        }
        // The summary no longer matches its files either.
        assert_eq!(broken(&p, &o), [Invariant::Report, Invariant::Fates]);

        let mut o = good(&p);
        o.mcap_complete = Some(false);
        assert_eq!(broken(&p, &o), [Invariant::Files]);
        o.mcap_complete = None;
        assert_eq!(broken(&p, &o), [Invariant::Files]);

        let mut o = good(&p);
        o.leftover_shm = vec!["so_x_abc".into()];
        o.leftover_nodes = (0, 1);
        assert_eq!(broken(&p, &o), [Invariant::Leftovers]);

        let mut o = good(&p);
        o.panics = vec!["thread 'main' panicked at x.rs:1:1".into()];
        assert_eq!(broken(&p, &o), [Invariant::Panics]);

        let mut o = good(&p);
        if let Some(Ok(d)) = &mut o.telemetry {
            d.steps[3].rows[1].est[0] = f64::NAN;
        }
        assert_eq!(broken(&p, &o), [Invariant::Estimates]);
        let mut o = good(&p);
        if let Some(Ok(d)) = &mut o.telemetry {
            d.steps[3].rows[1].cov = Matrix4::identity() * 1e-3;
        }
        let v = judge(&p, &o);
        assert_eq!(broken(&p, &o), [Invariant::Estimates]);
        assert!(
            v.failures[0].detail.contains("agent:1: NEES 201000.0 at step 3"),
            "{v:?}"
        );
        // An agent that is out at the end is not judged on its estimate.
        if let Some(Ok(d)) = &mut o.telemetry {
            d.steps.last_mut().unwrap().rows[1].alive = false;
        }
        assert!(judge(&p, &o).holds(Invariant::Estimates));
    }

    #[test]
    fn a_planned_end_without_agents_is_the_pass_and_finishing_the_failure() {
        let p = plan(
            1,
            vec![Fault {
                at: 4.0,
                action: FaultAction::Kill,
                node: NodeRef::Agent(0),
                share: 0.2,
                duration: 100.0,
            }],
        );
        let mut o = good(&p);
        assert_eq!(broken(&p, &o), [Invariant::Exit, Invariant::Ends, Invariant::Fates]);
        o.exit = Some(6);
        o.world_steps = Some(4);
        if let Some(Ok(s)) = &mut o.summary {
            s.outcome = "no_agents".into();
            s.steps = 4;
            s.agents[0].fate = "lost".into();
            s.events.push(standoff_launch::report::EventSummary {
                step: 4,
                t: 4.0,
                kind: "fault_executed".into(),
                node: "agent:0".into(),
                fault: Some(0),
            });
            o.rederived = Some(Ok(s.clone()));
        }
        o.telemetry = Some(Ok(data(&p, 4)));
        assert_eq!(judge(&p, &o).failures, []);
    }

    fn event(step: u64, kind: &str, node: &str, fault: u32) -> standoff_launch::report::EventSummary {
        standoff_launch::report::EventSummary {
            step,
            t: step as f64,
            kind: kind.into(),
            node: node.into(),
            fault: Some(fault),
        }
    }

    fn fault(at: f64, action: FaultAction, node: NodeRef) -> Fault {
        Fault {
            at,
            action,
            node,
            share: 0.2,
            duration: 100.0,
        }
    }

    /// A run whose recorder is killed at step 20 of 30, as the shell sees it when everything
    /// went right: exit 9, the world stopped at 20, the files hold the 12 whole steps the
    /// recorder wrote out (and the events it had read: agent 1's kill, not agent 2's stop),
    /// `run.mcap` completed, `report` and `plot` read the directory.
    fn recorder_killed() -> (RunPlan, Observation) {
        let mut p = plan(
            3,
            vec![
                fault(5.0, FaultAction::Kill, NodeRef::Agent(1)),
                fault(15.0, FaultAction::Stop, NodeRef::Agent(2)),
                fault(20.0, FaultAction::Kill, NodeRef::Recorder),
                fault(25.0, FaultAction::Continue, NodeRef::Agent(2)),
            ],
        );
        p.duration = 30;
        let s = scenario(&p);
        let mut acc = Accumulator::new(&s);
        for _ in 0..12 {
            acc.add_step(&[]);
        }
        let mut sum = acc.finish("r", "recorder_lost", &s);
        sum.steps = 12;
        sum.agents[1].fate = "lost".into();
        sum.events = vec![
            event(5, "fault_executed", "agent:1", 0),
            event(5, "agent_lost", "agent:1", 0),
        ];
        let o = Observation {
            exit: Some(9),
            summary: Some(Ok(sum.clone())),
            rederived: Some(Ok(sum)),
            world_steps: Some(20),
            telemetry: Some(Ok(data(&p, 12))),
            mcap_complete: Some(true),
            readers: vec![("report".into(), Ok(())), ("plot".into(), Ok(()))],
            ..Observation::default()
        };
        (p, o)
    }

    fn with_summary(o: &mut Observation, f: impl Fn(&mut Summary)) {
        for s in [&mut o.summary, &mut o.rederived].into_iter().flatten().flatten() {
            f(s);
        }
    }

    #[test]
    fn a_recorder_killed_as_planned_passes_with_the_steps_it_wrote_out() {
        let (p, o) = recorder_killed();
        let v = judge(&p, &o);
        assert_eq!(v.failures, []);
        assert_eq!((v.lost_samples, v.unrecorded_steps), (0, 8));
        // Every stage the files may stop at passes: agent 2's stop written out too.
        let mut o2 = o.clone();
        with_summary(&mut o2, |s| {
            s.agents[2].fate = "stopped".into();
            s.events.push(event(15, "fault_executed", "agent:2", 1));
        });
        assert_eq!(judge(&p, &o2).failures, []);
        // The files of every step the world published (the recorder had written all out).
        let mut o3 = o.clone();
        o3.telemetry = Some(Ok(data(&p, 20)));
        with_summary(&mut o3, |s| s.steps = 20);
        assert_eq!(judge(&p, &o3).failures, []);
    }

    #[test]
    fn each_broken_invariant_of_a_recorder_killed_run_is_named() {
        let (p, good) = recorder_killed();
        let failing = |o: &Observation| {
            let v = judge(&p, o);
            (
                broken(&p, o),
                v.failures
                    .iter()
                    .map(|f| f.detail.clone())
                    .collect::<Vec<_>>()
                    .join(" | "),
            )
        };

        // The world did not stop at the kill: it ran to the scenario's end.
        let mut o = good.clone();
        o.world_steps = Some(31);
        let (inv, why) = failing(&o);
        assert_eq!(inv, [Invariant::Ends], "{why}");
        assert!(why.contains("the world published 31 steps; the plan has 20"), "{why}");

        // Exit 0 and outcome finished where the plan predicts recorder_lost and 9.
        let mut o = good.clone();
        o.exit = Some(0);
        with_summary(&mut o, |s| s.outcome = "finished".into());
        let (inv, why) = failing(&o);
        assert_eq!(inv, [Invariant::Exit], "{why}");
        assert!(why.contains("the plan predicts exit 9, outcome recorder_lost"), "{why}");

        // A step cut in the middle (a row short), a step the world never published, a gap.
        let mut o = good.clone();
        if let Some(Ok(d)) = &mut o.telemetry {
            d.steps.last_mut().unwrap().rows.pop();
        }
        let (inv, why) = failing(&o);
        assert_eq!(inv, [Invariant::Samples], "{why}");
        assert!(why.contains("step 11 has 2 rows of 3"), "{why}");
        let mut o = good.clone();
        o.telemetry = Some(Ok(data(&p, 21)));
        with_summary(&mut o, |s| s.steps = 21);
        let (inv, why) = failing(&o);
        assert_eq!(inv, [Invariant::Samples], "{why}");
        assert!(why.contains("a row of step 20 beyond the world's last"), "{why}");
        let mut o = good.clone();
        if let Some(Ok(d)) = &mut o.telemetry {
            d.steps.remove(4);
        }
        let (inv, why) = failing(&o);
        assert_eq!(inv, [Invariant::Samples], "{why}");
        assert!(why.contains("has step 5 where step 4 belongs"), "{why}");

        // The recording left incomplete; the figures not drawn; report or plot not run.
        let mut o = good.clone();
        o.mcap_complete = Some(false);
        assert_eq!(failing(&o).0, [Invariant::Files]);
        let mut o = good.clone();
        o.readers[1].1 = Err("exit status: 1 (no telemetry rows)".into());
        let (inv, why) = failing(&o);
        assert_eq!(inv, [Invariant::Files], "{why}");
        assert!(
            why.contains("standoff plot: exit status: 1 (no telemetry rows)"),
            "{why}"
        );
        let mut o = good.clone();
        o.readers.clear();
        let (inv, why) = failing(&o);
        assert_eq!(inv, [Invariant::Files], "{why}");
        assert!(why.contains("standoff report was not run"), "{why}");

        // Agent 2's continue comes after the kill and never runs: rejoined is no stage of it.
        let mut o = good.clone();
        with_summary(&mut o, |s| s.agents[2].fate = "rejoined".into());
        let (inv, why) = failing(&o);
        assert_eq!(inv, [Invariant::Fates], "{why}");
        assert!(
            why.contains("agent:2 is rejoined, the plan says ok then stopped by the stop"),
            "{why}"
        );
        // More executed faults in the files than ran before the kill.
        let mut o = good.clone();
        with_summary(&mut o, |s| {
            s.agents[2].fate = "stopped".into();
            s.events.push(event(15, "fault_executed", "agent:2", 1));
            s.events.push(event(25, "fault_executed", "agent:2", 3));
        });
        let (inv, why) = failing(&o);
        assert_eq!(inv, [Invariant::Fates], "{why}");
        assert!(
            why.contains("3 faults executed in the files, the plan runs 2 before"),
            "{why}"
        );
    }
}
