//! The agent and estimator processes: thin loops that receive, sort, step and publish, generic
//! over the step they run ([`crate::step`]): the real one, or the null step of the IPC floor,
//! chosen once at start ([`StepKind`]) and monomorphised, so the floor is this very code with
//! the work taken out.
//!
//! Only this module touches iceoryx2 and the wall clock. Each wake-up drains every subscriber
//! (events coalesce), then acts on the world's ticks in order. Latency 1: STEP k → read the
//! state relay of k - 1 (the peers' states and the information each carries), fuse it, measure
//! k, decide, publish the state with the own information inside (agent), or publish the team
//! track of k - 1 (estimator). Latency 0: MEASURE k → publish own information; FUSE k → fuse
//! the listed contributors' information, publish state (agent) or track (estimator). STOP →
//! exit. Wall time only bounds waits (to notice a dead world).
//!
//! With latency 0, an agent that answered step k - 1 and whose measurement of k reads no peer track measures
//! as soon as its observation of k arrives, which the world sends right after the agent's
//! `State` of k - 1 (the MEASURE tick then finds it done); it reads its peers' states of k - 1,
//! which only its phase law needs, at FUSE k. An agent that merges peer tracks measures at the
//! MEASURE tick, after the world's state relay. Both read the same messages as at the tick, so
//! the results do not depend on which path was taken (`docs/architecture.md`).
//!
//! Parts: `common` (ports, relays, the wait for ticks, shared by both roles), `relay` (the
//! ordered reading of the world's relays), `agent` and `estimator` (each role's loop).

use std::time::Duration;

use standoff_protocol::exit::Exit;
use standoff_protocol::msg::{self, StepKind, role};
use standoff_protocol::service::{self, RunId, ServiceError};
use standoff_protocol::startup::StartupError;

use crate::agent::Agent;
use crate::step::{Estimator, NullStep, StepError};
use common::{Common, Identity};

mod agent;
mod common;
mod estimator;
mod relay;

/// Errors of the role shells.
#[derive(Debug, thiserror::Error)]
pub enum ShellError {
    /// iceoryx2 refused a service.
    #[error(transparent)]
    Service(#[from] ServiceError),
    /// The start-up failed (scenario, hello).
    #[error(transparent)]
    Startup(#[from] StartupError),
    /// The scenario does not make a step for this role.
    #[error("scenario: {0}")]
    Step(#[from] StepError),
}

impl ShellError {
    /// The exit a role ends with on this error.
    pub fn exit(&self) -> Exit {
        match self {
            ShellError::Step(_) => Exit::Invalid,
            ShellError::Startup(StartupError::Scenario(_)) => Exit::Invalid,
            ShellError::Service(e) => e.exit(),
            _ => Exit::Ipc,
        }
    }
}

/// Runs agent `id` of `run` with the step `step` until the world stops: [`Exit::Ok`] on STOP,
/// [`Exit::WorldLost`] when no world published a scenario within `wait` or the world vanished,
/// [`Exit::Interrupted`] on SIGINT/SIGTERM.
///
/// # Errors
/// [`ShellError`] for iceoryx2 failures, an unusable scenario, or an agent the scenario does
/// not have.
pub fn run_agent(run: &RunId, id: u32, wait: Duration, step: StepKind) -> Result<Exit, ShellError> {
    let listener = service::agent_listener_name(id);
    let who = Identity {
        node: &service::agent_node_name(id),
        id,
        role: role::AGENT,
        listener: Some(&listener),
        step,
    };
    let Some((c, s)) = Common::open(run, &who, wait)? else {
        return Ok(Exit::WorldLost);
    };
    // The shell's own check, whichever the step: the agent's ports are named by its id.
    if id as usize >= s.agents.len() {
        return Err(StepError::NoSuchAgent {
            id,
            agents: s.agents.len(),
        }
        .into());
    }
    match step {
        StepKind::Full => agent::run::<Agent>(c, &s, run),
        StepKind::Null => agent::run::<NullStep>(c, &s, run),
    }
}

/// Runs the estimator of `run` with the step `step`: the same filter as the agents, no body;
/// publishes the track. Exits as [`run_agent`].
///
/// # Errors
/// [`ShellError`] for iceoryx2 failures and an unusable scenario.
pub fn run_estimator(run: &RunId, wait: Duration, step: StepKind) -> Result<Exit, ShellError> {
    let who = Identity {
        node: "estimator",
        id: msg::ESTIMATOR_ID,
        role: role::ESTIMATOR,
        listener: None,
        step,
    };
    let Some((c, s)) = Common::open(run, &who, wait)? else {
        return Ok(Exit::WorldLost);
    };
    match step {
        StepKind::Full => estimator::run::<Estimator>(c, &s, run),
        StepKind::Null => estimator::run::<NullStep>(c, &s, run),
    }
}
