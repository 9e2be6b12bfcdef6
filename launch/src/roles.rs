//! Dispatch from the command line to the role or experiment.

use std::io::Write;
use std::time::Duration;

use anyhow::Result;
use clap::Parser;
use standoff_protocol::msg::StepKind;
use standoff_protocol::scenario;
use standoff_protocol::service::{self, RunId};
use standoff_world::shell::{self as world, Expect};

use crate::cli::{Cli, Command, RunArgs, ScenarioArgs, code};
use crate::{recorder, report, run};

/// Environment variable: `2` makes the world keep both barriers of the step, sending no
/// observation ahead (for comparisons; the results are the same), `1` (the default) lets it
/// send them ahead (`docs/architecture.md`, "One barrier per step").
pub const BARRIERS_ENV: &str = "STANDOFF_BARRIERS";

/// Whether [`BARRIERS_ENV`] asks for two barriers; any value but `1` and `2` is reported and
/// taken as `1`.
fn two_barriers_from_env() -> bool {
    match std::env::var(BARRIERS_ENV).as_deref() {
        Ok("2") => true,
        Ok("1") | Err(std::env::VarError::NotPresent) => false,
        Ok(other) => {
            eprintln!("world: {BARRIERS_ENV}={other:?} is neither 1 nor 2; using 1");
            false
        }
        Err(e) => {
            eprintln!("world: {BARRIERS_ENV}: {e}; using 1");
            false
        }
    }
}

fn run_id(text: &str) -> Result<RunId, i32> {
    RunId::new(text).map_err(|e| {
        eprintln!("standoff: {e}");
        code::INVALID
    })
}

/// Parses the command line and runs what it names; returns the process exit code.
///
/// Every role returns from its loop (never `process::exit` inside), so its iceoryx2 node is
/// dropped and cleaned before the process ends.
///
/// # Errors
/// Failures that are not a documented exit code.
pub fn main() -> Result<i32> {
    crate::interrupt::unblock_termination()?;
    // iceoryx2 logs at info level by default; keep stderr for what the user needs.
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    let cli = Cli::parse();
    // The roles shut down on SIGINT/SIGTERM (the drivers `scale` and `mc` have their own
    // `Interrupt`; the one-shot commands end on them as any tool does).
    if cli.command.as_ref().is_none_or(Command::handles_termination) {
        service::catch_termination()?;
    }
    crate::interrupt::follow_parent()?;
    match cli.command {
        None => run::run(&RunArgs::default()),
        Some(Command::Run(a)) => run::run(&a),
        Some(Command::Scenario { name }) => match scenario::embedded(&name) {
            Some(text) => {
                let mut out = std::io::stdout().lock();
                // A closed pipe (`| head`) is not an error worth a message.
                let _ = out.write_all(text.as_bytes());
                Ok(code::OK)
            }
            None => {
                let names: Vec<&str> = scenario::EMBEDDED.iter().map(|(n, _)| *n).collect();
                eprintln!("standoff: no embedded scenario {name:?}; known: {}", names.join(", "));
                Ok(code::INVALID)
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
                        "{}: ok ({} agents, {} steps, {} faults)",
                        file.display(),
                        s.agents.len(),
                        s.steps(),
                        s.faults.len()
                    );
                    Ok(code::OK)
                }
                Err(lines) => {
                    for l in lines {
                        eprintln!("standoff: {l}");
                    }
                    Ok(code::INVALID)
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
                            eprintln!("standoff: {}: {i}", p.display());
                        }
                        return Ok(code::INVALID);
                    }
                    s
                }
                None => match run::load_scenario(&a.scenario) {
                    Ok(s) => s,
                    Err(lines) => {
                        for l in lines {
                            eprintln!("standoff: {l}");
                        }
                        return Ok(code::INVALID);
                    }
                },
            };
            let expect = Expect {
                estimator: a.expect_estimator,
                recorder: a.expect_recorder,
                timing: a.timing_out.clone(),
                two_barriers: two_barriers_from_env(),
            };
            match world::run(&run, &s, expect) {
                Ok(c) => Ok(c),
                Err(world::WorldError::Startup(m)) => {
                    eprintln!("world: {m}");
                    Ok(world::exit::STARTUP)
                }
                Err(e) => {
                    eprintln!("world: {e}");
                    Ok(world::exit::IPC)
                }
            }
        }
        Some(Command::Agent { run, id, wait_ms }) => {
            let run = match run_id(&run) {
                Ok(r) => r,
                Err(c) => return Ok(c),
            };
            crate::sched::apply(crate::sched::Policy::Batch, &format!("agent:{id}"));
            match standoff_agents::shell::run_agent(&run, id, Duration::from_millis(wait_ms), StepKind::Full) {
                Ok(c) => Ok(c.code()),
                Err(e) => {
                    eprintln!("agent:{id}: {e}");
                    Ok(e.exit().code())
                }
            }
        }
        Some(Command::Estimator { run, wait_ms }) => {
            let run = match run_id(&run) {
                Ok(r) => r,
                Err(c) => return Ok(c),
            };
            match standoff_agents::shell::run_estimator(&run, Duration::from_millis(wait_ms), StepKind::Full) {
                Ok(c) => Ok(c.code()),
                Err(e) => {
                    eprintln!("estimator: {e}");
                    Ok(e.exit().code())
                }
            }
        }
        Some(Command::Record { run, out, wait_ms }) => {
            let run = match run_id(&run) {
                Ok(r) => r,
                Err(c) => return Ok(c),
            };
            // `SCHED_IDLE` from its first tick on (`recorder::run`).
            recorder::run(&run, &out, Duration::from_millis(wait_ms))
        }
        Some(Command::Mc(a)) => crate::mc::mc(&a),
        Some(Command::Scale(a)) => crate::scale::scale(&a),
        Some(Command::FloorWorld(a)) => crate::floor::floor_world(&a),
        Some(Command::FloorAgent(a)) => {
            crate::sched::apply(crate::sched::Policy::Batch, &format!("floor agent {}", a.id));
            crate::floor::floor_agent(&a)
        }
        Some(Command::FloorEstimator(a)) => crate::floor_side::floor_estimator(&a),
        Some(Command::FloorRecorder(a)) => {
            // `SCHED_IDLE` from its first tick on, as the recorder.
            crate::floor_side::floor_recorder(&a)
        }
        Some(Command::FloorCompute(a)) => crate::floor::floor_compute(&a),
        Some(Command::Plot { dir }) => {
            for p in crate::plot::plot_run(&dir)? {
                println!("{}", p.display());
            }
            Ok(code::OK)
        }
        Some(Command::Report { dir }) => {
            let s = recorder::read_summary(&dir)?;
            print!("{}", report::table(&s, f64::NAN));
            Ok(code::OK)
        }
    }
}
