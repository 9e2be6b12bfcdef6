//! Dispatch from the command line to the role or experiment.

use std::io::Write;
use std::time::Duration;

use anyhow::Result;
use standoff_protocol::msg::StepKind;
use standoff_protocol::scenario;
use standoff_protocol::service::{self, RunId};
use standoff_world::shell::{self as world, Expect};

use crate::cli::{Command, Exit, RunArgs, ScenarioArgs};
use crate::{recorder, report, run};

fn run_id(text: &str) -> Result<RunId, i32> {
    RunId::new(text).map_err(|e| {
        standoff_protocol::elog!("standoff: {e}");
        Exit::Invalid.code()
    })
}

/// What every `standoff` process does before its command: termination signals unblocked
/// (and, for a command that [`handles`](Command::handles_termination) them, caught into the
/// flag the roles watch), iceoryx2's log quieted, and the process tied to its parent's life.
///
/// # Errors
/// A signal mask or handler that cannot be set.
pub fn prepare(handles_termination: bool) -> Result<()> {
    crate::interrupt::unblock_termination()?;
    // iceoryx2 logs at info level by default; keep stderr for what the user needs.
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    // The roles shut down on SIGINT/SIGTERM (the lab's drivers have their own `Interrupt`; the
    // one-shot commands end on them as any tool does).
    if handles_termination {
        service::catch_termination()?;
    }
    crate::interrupt::follow_parent()?;
    Ok(())
}

/// Runs a product command (`None`: `run` on the embedded paper scenario); returns the process
/// exit code. Call [`prepare`] first.
///
/// Every role returns from its loop (never `process::exit` inside), so its iceoryx2 node is
/// dropped and cleaned before the process ends.
///
/// # Errors
/// Failures that are not a documented exit code.
pub fn dispatch(command: Option<Command>) -> Result<i32> {
    match command {
        None => run::run(&RunArgs::default()),
        Some(Command::Run(a)) => run::run(&a),
        Some(Command::Scenario { name }) => match scenario::embedded(&name) {
            Some(text) => {
                let mut out = std::io::stdout().lock();
                // A closed pipe (`| head`) is not an error worth a message.
                let _ = out.write_all(text.as_bytes());
                Ok(Exit::Ok.code())
            }
            None => {
                let names: Vec<&str> = scenario::EMBEDDED.iter().map(|(n, _)| *n).collect();
                standoff_protocol::elog!("standoff: no embedded scenario {name:?}; known: {}", names.join(", "));
                Ok(Exit::Invalid.code())
            }
        },
        Some(Command::Check { file }) => {
            let args = ScenarioArgs {
                scenario: Some(file.display().to_string()),
                ..ScenarioArgs::default()
            };
            match run::load_scenario(&args) {
                Ok(s) => {
                    println!(
                        "{}: ok ({}, {}, {})",
                        file.display(),
                        run::count(s.agents.len(), "agent"),
                        run::count(s.steps() as usize + 1, "step"),
                        run::count(s.faults.len(), "fault")
                    );
                    Ok(Exit::Ok.code())
                }
                Err(lines) => {
                    for l in lines {
                        standoff_protocol::elog!("standoff: {l}");
                    }
                    Ok(Exit::Invalid.code())
                }
            }
        }
        Some(Command::World(a)) => {
            let run = match run_id(&a.run) {
                Ok(r) => r,
                Err(c) => return Ok(c),
            };
            let s = match &a.scenario_json {
                Some(p) => {
                    let text = std::fs::read_to_string(p)?;
                    let s: scenario::Scenario = serde_json::from_str(&text)?;
                    if let Err(e) = s.validate() {
                        for i in e.issues {
                            standoff_protocol::elog!("standoff: {}: {i}", p.display());
                        }
                        return Ok(Exit::Invalid.code());
                    }
                    s
                }
                None => match run::load_scenario(&a.scenario) {
                    Ok(s) => s,
                    Err(lines) => {
                        for l in lines {
                            standoff_protocol::elog!("standoff: {l}");
                        }
                        return Ok(Exit::Invalid.code());
                    }
                },
            };
            let expect = Expect {
                estimator: a.expect_estimator,
                recorder: a.expect_recorder,
                timing: a.timing_out.clone(),
                step: StepKind::null_if(a.null_step),
            };
            let code = match world::run(&run, &s, expect) {
                Ok(c) => c.code(),
                Err(world::WorldError::Startup(m)) => {
                    standoff_protocol::elog!("world: {m}");
                    Exit::Startup.code()
                }
                Err(world::WorldError::Service(e)) => {
                    standoff_protocol::elog!("world: {e}");
                    e.exit().code()
                }
                Err(e) => {
                    standoff_protocol::elog!("world: {e}");
                    Exit::Ipc.code()
                }
            };
            Ok(last_out(&run, code))
        }
        Some(Command::Agent {
            run,
            id,
            wait_ms,
            null_step,
        }) => {
            let run = match run_id(&run) {
                Ok(r) => r,
                Err(c) => return Ok(c),
            };
            crate::sched::apply(crate::sched::Policy::Batch, &format!("agent:{id}"));
            let code = match standoff_agents::shell::run_agent(
                &run,
                id,
                Duration::from_millis(wait_ms),
                StepKind::null_if(null_step),
            ) {
                Ok(c) => c.code(),
                Err(e) => {
                    standoff_protocol::elog!("agent:{id}: {e}");
                    e.exit().code()
                }
            };
            Ok(last_out(&run, code))
        }
        Some(Command::Estimator {
            run,
            wait_ms,
            null_step,
        }) => {
            let run = match run_id(&run) {
                Ok(r) => r,
                Err(c) => return Ok(c),
            };
            let code = match standoff_agents::shell::run_estimator(
                &run,
                Duration::from_millis(wait_ms),
                StepKind::null_if(null_step),
            ) {
                Ok(c) => c.code(),
                Err(e) => {
                    standoff_protocol::elog!("estimator: {e}");
                    e.exit().code()
                }
            };
            Ok(last_out(&run, code))
        }
        Some(Command::Record {
            run,
            out,
            wait_ms,
            null_step,
        }) => {
            let run = match run_id(&run) {
                Ok(r) => r,
                Err(c) => return Ok(c),
            };
            // `SCHED_IDLE` from its first tick on (`recorder::run`).
            let code = recorder::run(&run, &out, Duration::from_millis(wait_ms), StepKind::null_if(null_step));
            code.map(|c| last_out(&run, c))
        }
        Some(Command::Plot { dir }) => {
            if let Some(code) = refuse_missing_run_dir(&dir) {
                return Ok(code);
            }
            for p in crate::plot::plot_run(&dir)? {
                println!("{}", p.display());
            }
            Ok(Exit::Ok.code())
        }
        Some(Command::Report { dir }) => {
            if let Some(code) = refuse_missing_run_dir(&dir) {
                return Ok(code);
            }
            let s = recorder::read_summary(&dir)?;
            print!("{}", report::table(&s, f64::NAN));
            Ok(Exit::Ok.code())
        }
    }
}

/// `Exit::Invalid` with a one-line reason when `dir` is not a directory: a run directory that
/// does not exist is bad input, not an internal failure.
fn refuse_missing_run_dir(dir: &std::path::Path) -> Option<i32> {
    if dir.is_dir() {
        return None;
    }
    standoff_protocol::elog!("standoff: {}: no such run directory", dir.display());
    Some(Exit::Invalid.code())
}

/// A role's last act, after its node is gone: if it was the run's last process, nothing of the
/// run stays in shared memory (`service::remove_run_leftovers`; a no-op while any other node of
/// the run exists). Each role checks after dropping its own node, so whichever checks last
/// cleans, also when the launcher was killed outright and cannot.
fn last_out(run: &RunId, code: i32) -> i32 {
    if let Err(e) = service::remove_run_leftovers(run) {
        standoff_protocol::elog!("standoff: run {run}: shared memory not cleaned: {e}");
    }
    code
}
