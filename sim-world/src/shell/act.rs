//! The shell's hands for [`Membership`]: hellos in, [`Action`]s out (events, signals, waits for
//! a death or a hello, restart requests), start-up and the fault plan's execution.

use std::time::{Duration, Instant};

use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::PayloadHeader;
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use standoff_protocol::msg::{Hello, StepKind, SupervisorRequest, WorldEvent, role};
use standoff_protocol::service::{self, Wake};

use super::{Shell, WorldError, step_name};
use crate::membership::{Action, Event, Heard, Sig};
use crate::physics::Physics;

/// Who a hello says it is, for a log line.
fn who(h: &Hello) -> String {
    match h.role {
        role::AGENT => format!("agent:{}", h.sender),
        role::ESTIMATOR => "the estimator".to_owned(),
        role::RECORDER => "the recorder".to_owned(),
        r => format!("role {r} (sender {})", h.sender),
    }
}

impl<P: Physics> Shell<P> {
    /// Does what `a` says; returns its outcome for the awaited operations (see [`Action`]),
    /// `true` for the others.
    pub(super) fn execute(&mut self, a: Action) -> bool {
        match a {
            Action::Event(e) => {
                self.event(e);
                true
            }
            Action::Log(line) => {
                standoff_protocol::elog!("world: {line}");
                true
            }
            Action::Signal { pid, signal } => {
                let sig = match signal {
                    Sig::Kill => Signal::SIGKILL,
                    Sig::Stop => Signal::SIGSTOP,
                    Sig::Continue => Signal::SIGCONT,
                };
                // A pid of 0 or beyond i32 would signal a process group: never a role.
                i32::try_from(pid)
                    .ok()
                    .filter(|&p| p > 0)
                    .is_some_and(|p| kill(Pid::from_raw(p), sig).is_ok())
            }
            Action::AwaitDeath { pid } => self.await_death(pid),
            Action::CleanupDeadNodes => {
                let _ = service::cleanup_dead_nodes(&self.run);
                true
            }
            Action::AwaitHello { agent, not_pid } => self.await_hello(agent, not_pid),
            Action::RequestRestart { agent } => self.request_restart(agent),
            Action::ForgetEstimatorProgress => {
                self.estimator_step = None;
                true
            }
        }
    }

    fn event(&mut self, e: Event) {
        let e = WorldEvent {
            step: self.world.step(),
            t: self.world.time(),
            kind: e.kind,
            node: e.node,
            fault: e.fault,
            detail: e.detail,
        };
        let _ = self.p.events.send_copy(e);
        self.p.wake_recorder.wake();
        self.p.wake_launcher.wake();
    }

    /// Reads every pending hello into the membership; returns the agents that announced
    /// themselves. A hello of the other step kind is logged once per process.
    pub(super) fn drain_hellos(&mut self) -> u64 {
        let mut agents = 0;
        // The run's live nodes, read once per drain when a hello needs checking.
        let mut nodes = None;
        while let Ok(Some(sample)) = self.p.hello.receive() {
            let (h, node) = (*sample, sample.header().node_id().value());
            drop(sample);
            if !self.hello_is_genuine(&h, node, &mut nodes) {
                continue;
            }
            match self.members.hello(&h) {
                Heard::Agent(i) => {
                    agents |= 1 << i;
                    self.owners.bind(i, node);
                }
                Heard::Mismatch { theirs, first: true } => standoff_protocol::elog!(
                    "world: ignoring the hello of {} (pid {}): it runs the {} step, this world the {} step",
                    who(&h),
                    h.pid,
                    step_name(theirs),
                    step_name(P::STEP)
                ),
                _ => {}
            }
        }
        agents
    }

    /// A hello counts only from the node of the role it announces, in the process it names
    /// (the node `service::create_role_node` keeps for one process; the pid is the one faults
    /// signal): anybody else's is ignored and logged once per node. An agent's hello from its
    /// owner's node needs no check.
    fn hello_is_genuine(&mut self, h: &Hello, node: u128, nodes: &mut Option<Vec<service::NodeOwner>>) -> bool {
        let Some(expected) = service::role_node_name(h.role, h.sender) else {
            return true;
        };
        if h.role == role::AGENT && self.owners.owner(h.sender) == Some(node) {
            return true;
        }
        let nodes = nodes.get_or_insert_with(|| service::alive_nodes(&self.run).unwrap_or_default());
        let sender = nodes.iter().find(|o| o.id == node);
        if sender.is_some_and(|o| o.name == expected && o.pid == h.pid) {
            return true;
        }
        if self.refused_hellos.len() < crate::owners::MAX_IMPOSTORS && self.refused_hellos.insert(node) {
            let from = sender.map_or_else(|| "a node that is gone".to_owned(), ToString::to_string);
            standoff_protocol::elog!(
                "world: ignoring a hello as {} (pid {}) from {from}: only the node {expected:?} of that pid speaks for it",
                who(h),
                h.pid
            );
        }
        false
    }

    pub(super) fn startup(&mut self) -> Result<(), WorldError> {
        let limit = Duration::from_millis(self.s.timing.startup_ms);
        let t0 = Instant::now();
        // Roles that started before us wait for the scenario's wake-up: wake them at once (the
        // scenario is published), not after a first slice of waiting; the recorder listens on
        // its own service (100 ms of every run's start-up went to its slice).
        self.p.wake_swarm.wake();
        self.p.wake_recorder.wake();
        // Status for a world started by hand (the launcher sends a role's stdout nowhere).
        let missing = self.members.missing();
        let more = if missing.len() > 8 { ", ..." } else { "" };
        println!(
            "world: run {}: waiting up to {} ms for {} roles: {}{more}",
            self.run,
            self.s.timing.startup_ms,
            missing.len(),
            missing[..missing.len().min(8)].join(", "),
        );
        loop {
            self.drain_hellos();
            self.members.admit_at_start();
            if self.members.ready() {
                // Every role has its subscribers; connect our publishers to them now, so the first
                // samples are not lost to lazy connection set-up.
                let _ = self.p.tick.update_connections();
                for o in &self.p.obs {
                    let _ = o.update_connections();
                }
                let _ = self.p.telemetry.update_connections();
                let _ = self.p.events.update_connections();
                let _ = self.p.info_relay.update_connections();
                let _ = self.p.state_relay.update_connections();
                println!("world: run {}: every role is in; stepping", self.run);
                return Ok(());
            }
            if t0.elapsed() > limit {
                let hint = match P::STEP {
                    StepKind::Full => "",
                    StepKind::Null => " running the null step",
                };
                return Err(WorldError::Startup(format!(
                    "no hello from {}{hint} within {} ms",
                    self.members.missing().join(", "),
                    limit.as_millis()
                )));
            }
            let _ = self.p.scenario.update_connections();
            if self.p.inbox.wait(Duration::from_millis(100)) == Wake::Terminate {
                return Err(WorldError::Startup("terminated during start-up".into()));
            }
            // Roles that started before us wait for the scenario's wake-up.
            self.p.wake_swarm.wake();
            self.p.wake_recorder.wake();
        }
    }

    /// Waits (bounded) until the iceoryx2 node of `pid` is reported dead, then cleans it up
    /// with iceoryx2's own calls.
    fn await_death(&self, pid: u32) -> bool {
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(3) {
            if service::pid_has_dead_node(&self.run, pid).unwrap_or(false) {
                let _ = service::cleanup_dead_nodes(&self.run);
                return true;
            }
            // Rare (once per kill): a short bounded sleep while the kernel tears the process down.
            std::thread::sleep(Duration::from_millis(5));
        }
        false
    }

    /// Executes the faults due at this step, in scenario order ([`crate::fault_plan`]), each
    /// as its dialogue with the membership ([`crate::membership::FaultRun`]).
    pub(super) fn execute_faults(&mut self) {
        let k = self.world.step();
        // Copied out (faults are few, and no step without one allocates): executing a fault
        // needs the whole shell.
        for f in self.plan.due(k).to_vec() {
            let mut run = self.members.fault(f);
            let mut answer = false;
            while let Some(a) = run.next(&mut self.members, answer) {
                answer = self.execute(a);
            }
        }
    }

    /// Asks the launcher to restart agent `a`; whether a launcher received the request.
    fn request_restart(&mut self, a: u32) -> bool {
        self.sup_seq += 1;
        let req = SupervisorRequest {
            seq: self.sup_seq,
            step: self.world.step(),
            agent: a,
            action: 1,
        };
        let delivered = self.p.supervisor.send_copy(req).unwrap_or(0);
        self.p.wake_launcher.wake();
        delivered > 0
    }

    /// Waits for a hello from agent `a` (from a pid other than `not_pid` if given). Hellos of
    /// other agents meanwhile are kept by the membership for their readmission.
    fn await_hello(&mut self, a: u32, not_pid: Option<u32>) -> bool {
        let limit = Duration::from_millis(self.s.timing.startup_ms);
        let t0 = Instant::now();
        loop {
            let heard = self.drain_hellos();
            if heard & (1 << a) != 0 && (not_pid.is_none() || self.members.agent_pid(a as usize) != not_pid) {
                return true;
            }
            if t0.elapsed() > limit {
                return false;
            }
            // A restarted role's scenario subscriber gets the history only when our publisher
            // updates its connections.
            let _ = self.p.scenario.update_connections();
            if self.p.inbox.wait(Duration::from_millis(100)) == Wake::Terminate {
                return false;
            }
        }
    }

    /// Agents that were excluded because they missed a deadline and have said hello since.
    pub(super) fn admit_rejoiners(&mut self) {
        self.drain_hellos();
        let actions = self.members.admit_rejoiners();
        self.execute_all(actions);
    }
}
