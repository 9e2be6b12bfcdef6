//! The world process: owns the lockstep clock, publishes observations, collects answers,
//! executes the fault plan, notices dead or hung agents, and integrates the truth. A dead
//! recorder stops the run (`Exit::RecorderLost`): nothing after it would be recorded.
//!
//! Only this shell touches iceoryx2, signals and the wall clock. What it steps is a
//! [`Physics`]: the truth ([`World`]) or the null step's [`NullWorld`], chosen once from
//! [`Expect::step`] and monomorphised, so the IPC floor runs this very loop. Who takes part
//! and what a fault does are decided by [`Membership`] and [`FaultPlan`] (pure, tested
//! without processes); this shell executes their [`Action`]s.
//!
//! Wall-clock time only bounds how long the world waits for an answer before it checks whether
//! the silent process died (iceoryx2 dead-node detection) or hangs (missed deadline); it never
//! enters the simulation, so planned faults, which the world executes at step boundaries, keep
//! a run byte-identical.
//!
//! Each step is one of two shapes, by the scenario's `[comms] latency`
//! (`docs/architecture.md`, "One lockstep step k"): latency 1 (`Shell::step_one_wake`), one
//! STEP tick and one wake-up per agent, every packet of a step relayed at the next; latency 0
//! (`Shell::step_two_wakes`), the paper's instant fusion with a MEASURE and a FUSE tick.
//!
//! With latency 0, one barrier per step where it can: an agent's next observation depends only on its own
//! command, so as soon as an agent's `State` of step k is in, the world sends it its
//! observation of k + 1 and wakes it alone; it measures while its peers still decide, and the
//! MEASURE tick of k + 1 then wakes nobody if every live agent has its observation. An agent
//! whose next measurement reads its peers' tracks (it says so in its `State`), a step with a
//! fault due and realtime mode keep the barrier (`docs/architecture.md`, "One barrier per
//! step").

mod act;
mod flow;
mod ports;

use std::time::{Duration, Instant};

use iceoryx2::identifiers::UniqueNodeId;
use iceoryx2::port::notifier::ListenerKey;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use standoff_bridge::wire;
use standoff_core::kinematics::Pose;
use standoff_core::nalgebra::Vector4;
use standoff_core::sensor::Measurement;
use standoff_protocol::exit::Exit;
use standoff_protocol::msg::{self, Info, State, StepKind, TelemetryRow, Tick, state_flags, stop_reason, tick_kind};
use standoff_protocol::scenario::{Scenario, TimeMode};
use standoff_protocol::service::{self, Ipc, Qos, RunId, ServiceError, Wake};
use standoff_protocol::timing::{self, StepTiming};

use crate::fault_plan::FaultPlan;
use crate::membership::{Action, HelloCounts, Membership, RecorderWatch, Status};
use crate::owners::{Owners, Verdict};
use crate::physics::{NullWorld, Physics};
use crate::relay::{Kept, RelayBuffer};
use crate::world::World;
use ports::Ports;

/// Errors of the world shell.
#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    /// iceoryx2 refused something.
    #[error(transparent)]
    Service(#[from] ServiceError),
    /// A port operation failed.
    #[error("{what}: {reason}")]
    Port {
        /// Which operation.
        what: &'static str,
        /// iceoryx2's reason.
        reason: String,
    },
    /// Roles missing at start-up.
    #[error("start-up: {0}")]
    Startup(String),
}

/// What the world runs and which roles it waits for before step 0 besides the agents.
#[derive(Debug, Clone, Default)]
pub struct Expect {
    /// Wait for the estimator's hello.
    pub estimator: bool,
    /// Wait for the recorder's hello, and keep the recorder within its window.
    pub recorder: bool,
    /// Write the wall-clock duration of every step (ns) to this CSV file at the end, and the
    /// world's [`TimingSummary`] beside it (same stem, `.json`), for `standoff scale`; wall
    /// time never enters the simulation.
    pub timing: Option<std::path::PathBuf>,
    /// The full step (the truth) or the null step (the IPC floor: the same protocol, no
    /// math). Only roles whose hello announces the same kind are admitted, so in a floor the
    /// estimator and the recorder the world waits for must announce the null step too.
    pub step: StepKind,
}

/// How the world woke the swarm, over a run.
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct Counters {
    /// Observations sent ahead of their step's MEASURE tick, each with a single wake-up.
    pub obs_ahead: u64,
    /// Ticks that woke every listener: latency 0's MEASURE ticks when no live agent had its
    /// observation yet, latency 1's STEP ticks (every one).
    pub measure_fanouts: u64,
    /// Agents the MEASURE tick woke alone (they had no observation yet, their peers had).
    pub measure_singles: u64,
}

/// What the world writes beside `timing.csv` (`timing.json`).
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct TimingSummary {
    /// Steps timed (the rows of `timing.csv`).
    pub steps: usize,
    /// `"full"` or `"null"`: the step this world ran.
    pub step: &'static str,
    /// How it woke the swarm.
    #[serde(flatten)]
    pub counters: Counters,
    /// The processes that said hello, by the step kind they announced.
    pub hellos: HelloCounts,
}

/// The name of a step kind in `timing.json`.
pub fn step_name(k: StepKind) -> &'static str {
    match k {
        StepKind::Full => "full",
        StepKind::Null => "null",
    }
}

/// Runs the world of `scenario` under `run` to the end, with the step `expect.step` names.
/// Returns how the run ended: [`Exit::Ok`], [`Exit::NoAgents`], [`Exit::Interrupted`] or
/// [`Exit::RecorderLost`] (the recorder it waits for died: the run stops at that step).
///
/// # Errors
/// [`WorldError`] for iceoryx2 failures and start-up timeouts.
pub fn run(run: &RunId, scenario: &Scenario, expect: Expect) -> Result<Exit, WorldError> {
    match expect.step {
        StepKind::Full => run_with::<World>(run, scenario, expect),
        StepKind::Null => run_with::<NullWorld>(run, scenario, expect),
    }
}

fn run_with<P: Physics>(run: &RunId, scenario: &Scenario, expect: Expect) -> Result<Exit, WorldError> {
    let node = service::create_role_node(run, "world")?;
    let n = scenario.agents.len();
    let qos = Qos::for_swarm(n);
    let p = Ports::open(&node, run, scenario)?;
    let timed_steps = if expect.timing.is_some() {
        scenario.steps() as usize + 1
    } else {
        0
    };
    let mut w = Shell::<P> {
        run: run.clone(),
        s: scenario.clone(),
        world: P::new(scenario),
        members: Membership::new(n, P::STEP, expect.estimator, expect.recorder),
        plan: FaultPlan::new(scenario),
        last: vec![None; n],
        recorder_step: None,
        recorder_watch: RecorderWatch::new(RecorderWatch::EVERY),
        estimator_step: None,
        timing: expect.timing,
        deadline: Duration::from_millis(scenario.timing.deadline_ms),
        p,
        _node: node,
        rows: Vec::with_capacity(n),
        recorder_window: qos.recorder_window as u64,
        recorder_wake_every: qos.recorder_wake_every() as u64,
        relay_info: RelayBuffer::new(n, qos.relay_capacity() - n),
        relay_state: RelayBuffer::new(n, qos.relay_capacity() - n),
        observations: Vec::with_capacity(n),
        sup_seq: 0,
        step_ns: Vec::with_capacity(timed_steps),
        keys: Vec::new(),
        keyed: Vec::new(),
        answered: 0,
        next_ahead: 0,
        send_ahead: false,
        prev_contributors: 0,
        counters: Counters::default(),
        owners: Owners::new(n),
        refused_hellos: std::collections::BTreeSet::new(),
    };
    w.startup()?;
    let code = w.main_loop();
    w.finish(code);
    Ok(code)
}

struct Shell<P: Physics> {
    run: RunId,
    s: Scenario,
    world: P,
    members: Membership,
    plan: FaultPlan,
    /// Per agent, its last `State` (its command, estimate and phase for the telemetry).
    last: Vec<Option<State>>,
    recorder_step: Option<u64>,
    /// When to check the recorder for death next.
    recorder_watch: RecorderWatch,
    estimator_step: Option<u64>,
    timing: Option<std::path::PathBuf>,
    deadline: Duration,
    p: Ports,
    /// Owns every port of the world: kept alive for the whole run.
    _node: Node<Ipc>,
    rows: Vec<TelemetryRow>,
    recorder_window: u64,
    recorder_wake_every: u64,
    /// Every `Info` received since the last relay.
    relay_info: RelayBuffer<Info>,
    /// Every `State` received since the last relay.
    relay_state: RelayBuffer<State>,
    /// This step's measurements (reused: the hot path does not allocate).
    observations: Vec<Measurement>,
    sup_seq: u64,
    step_ns: Vec<StepTiming>,
    /// The agents' named listeners on the swarm's wake-up service, by agent id, to wake one
    /// alone (`Waker::wake_one`); refreshed when an agent joins (a restart has a new one).
    keys: Vec<Option<ListenerKey>>,
    /// Per agent, the pid of its process if it was alive when `keys` was last refreshed.
    keyed: Vec<Option<u32>>,
    /// Agents whose `State` of the current step is in (the first one counts).
    answered: u64,
    /// Agents sent their observation of the next step during this one.
    next_ahead: u64,
    /// This step's answers may be followed at once by the next observation.
    send_ahead: bool,
    /// Latency 1: the agents whose `Info` of the previous step came (the STEP tick lists them).
    prev_contributors: u64,
    counters: Counters,
    /// Whose messages speak for each agent ([`Owners`]).
    owners: Owners,
    /// Nodes whose hello was refused (each logged once).
    refused_hellos: std::collections::BTreeSet<u128>,
}

impl<P: Physics> Shell<P> {
    fn tick(&self, kind: u32, mask: u64, contributors: u64, reason: u32) {
        self.publish_tick(kind, mask, contributors, reason, true);
    }

    /// Publishes a tick, and wakes every listener on the swarm's service if `wake` (else the
    /// receivers read it when something else wakes them).
    fn publish_tick(&self, kind: u32, mask: u64, contributors: u64, reason: u32, wake: bool) {
        let t = Tick {
            step: self.world.step(),
            t: self.world.time(),
            kind,
            n_agents: self.members.len() as u32,
            alive_mask: mask,
            contributor_mask: contributors,
            sender: msg::WORLD_ID,
            reason,
        };
        if let Err(e) = self.p.tick.send_copy(t) {
            standoff_protocol::elog!("world: tick {kind} at step {} not sent: {e:?}", t.step);
        }
        if wake {
            self.p.wake_swarm.wake();
        }
    }

    /// Refreshes the agents' listener keys when an agent joined or a process was replaced since
    /// the last refresh (a restarted agent has a new listener; a kill and a restart can fall
    /// in one step, so the alive mask alone does not tell).
    /// Allocates only when it refreshes (`Waker::agent_keys`), not in a steady step.
    fn refresh_keys(&mut self) {
        let n = self.members.len();
        if self.keyed.len() != n {
            self.keyed = vec![None; n];
        }
        let mut joined = false;
        for (i, before) in self.keyed.iter_mut().enumerate() {
            let now = self.members.alive_pid(i);
            joined |= now.is_some() && now != *before;
            *before = now;
        }
        if joined {
            self.keys = self.p.wake_swarm.agent_keys(n);
        }
    }

    /// Sends agent `i` its observation of step `k`; false (logged) if it could not be sent.
    fn send_obs(&self, i: usize, k: u64, pose: Pose, m: Measurement) -> bool {
        match self.p.obs[i].send_copy(wire::obs_message(k, i as u32, &pose, &m)) {
            Ok(_) => true,
            Err(e) => {
                standoff_protocol::elog!("world: observation for agent:{i} at step {k} not sent: {e:?}");
                false
            }
        }
    }

    /// Agent `i` answered step k: send it its observation of k + 1 now and wake it alone,
    /// unless this step keeps the barrier. An agent not sent ahead (no listener key, a failed
    /// send or wake-up) gets its observation, again or first, with a MEASURE tick that wakes
    /// the swarm at the next step; a single wake-up that reports success but reaches nobody
    /// (iceoryx2 drops a disconnected listener silently) is covered by [`Shell::collect`],
    /// which wakes the swarm again after every silent slice.
    fn send_ahead_to(&mut self, i: usize, flags: u32) {
        if !self.send_ahead || flags & state_flags::READS_PEER_TRACKS != 0 || self.members.status(i) != Status::Alive {
            return;
        }
        let Some(Some(key)) = self.keys.get(i) else {
            return;
        };
        let Some((pose, z)) = self.world.observe_ahead(i) else {
            return;
        };
        if self.send_obs(i, self.world.step() + 1, pose, z) && self.p.wake_swarm.wake_one(key) {
            self.next_ahead |= 1 << i;
            self.counters.obs_ahead += 1;
        }
    }

    /// Wakes the agents of `agents` each alone; wakes the whole swarm instead if one of them
    /// has no listener key or its wake-up fails (the waiting agent must hear the tick).
    fn wake_each(&mut self, agents: u64) {
        let all_alone = (0..self.members.len())
            .filter(|i| agents & (1 << i) != 0)
            .all(|i| matches!(self.keys.get(i), Some(Some(key)) if self.p.wake_swarm.wake_one(key)));
        if all_alone {
            self.counters.measure_singles += u64::from(agents.count_ones());
        } else {
            self.p.wake_swarm.wake();
            self.counters.measure_fanouts += 1;
        }
    }

    /// Waits until every agent in `expect` answered, checking silent ones for death every
    /// 100 ms and declaring them unresponsive at the deadline. An agent counts as answered when
    /// its sample is here: the world is the uplink's only reader and relays what it received
    /// itself, so no peer can be missing a sample the world has seen.
    fn collect<F: FnMut(&mut Self) -> u64>(
        &mut self,
        expect: u64,
        realtime: Option<Duration>,
        mut drain: F,
    ) -> (u64, bool) {
        let t0 = Instant::now();
        let mut seen = drain(self);
        loop {
            let done = seen;
            let live = self.members.alive_mask();
            if done & expect & live == expect & live {
                return (done, false);
            }
            let elapsed = t0.elapsed();
            if let Some(budget) = realtime
                && elapsed >= budget
            {
                return (done, false);
            }
            if elapsed >= self.deadline {
                for i in 0..self.members.len() {
                    if expect & !done & (1 << i) != 0 {
                        self.lose_or_exclude(i, true);
                    }
                }
                return (done, false);
            }
            let slice = Duration::from_millis(100).min(self.deadline - elapsed);
            let wake = self.p.inbox.wait(slice);
            if wake == Wake::Terminate {
                return (done, true);
            }
            seen |= drain(self);
            // Real silence (a whole slice without news) or a cleaned-up dead notifier: is a
            // silent agent dead? An early empty wake-up (a coalesced notification whose bit an
            // earlier drain consumed) is not silence, and listing the run's nodes is costly.
            let silent = wake == Wake::PeerDied || (wake == Wake::Timeout && t0.elapsed() >= elapsed + slice);
            if silent && seen & expect != expect {
                // A live agent whose single wake-up was lost (`Shell::send_ahead_to`) has its
                // observation but sleeps: wake everyone again (nothing happens to the others).
                self.p.wake_swarm.wake();
                for i in 0..self.members.len() {
                    if expect & !seen & (1 << i) != 0 {
                        self.lose_or_exclude(i, false);
                    }
                }
            }
        }
    }

    /// Marks a silent agent lost if its process died, or unresponsive if `deadline_passed`
    /// ([`Membership::silent`]).
    fn lose_or_exclude(&mut self, i: usize, deadline_passed: bool) {
        let dead = self
            .members
            .to_probe(i)
            .is_some_and(|pid| service::pid_has_dead_node(&self.run, pid).unwrap_or(false));
        let actions = self.members.silent(i, self.world.step(), dead, deadline_passed);
        self.execute_all(actions);
    }

    /// Logs a message the relay had no place for (rare: only a flooding process causes it).
    fn relay_dropped(kept: Kept, what: &str, dropped: u64) {
        if kept == Kept::Dropped && (dropped <= 10 || dropped.is_multiple_of(1000)) {
            standoff_protocol::elog!("world: {what} relay full (a flooding publisher?); dropped {dropped} so far");
        }
    }

    /// Whether a message that says it is agent `sender`'s comes from agent `sender`'s own
    /// process ([`Owners`]); a forged one is rejected here, before it can steer a robot or be
    /// relayed, and its sender is named: in the log (the first 10 rejections, then every
    /// 1000th) and, once per impostor and claimed agent, as an `IMPOSTOR` event.
    fn owner_sent(&mut self, sender: u32, node: &UniqueNodeId, what: &str) -> bool {
        let Verdict::Impostor { first } = self.owners.check(sender, node.value()) else {
            return true;
        };
        let n = self.owners.rejected();
        if first || n <= 10 || n.is_multiple_of(1000) {
            let who = service::alive_nodes(&self.run)
                .ok()
                .and_then(|nodes| nodes.into_iter().find(|o| o.id == node.value()))
                .map_or_else(
                    || {
                        format!(
                            "pid {}",
                            service::pid_of_node(node).map_or("?".into(), |p| p.to_string())
                        )
                    },
                    |o| o.to_string(),
                );
            let owner = if (sender as usize) < self.members.len() {
                let pid = self.members.to_probe(sender as usize);
                format!(
                    "not agent:{sender}'s process{}",
                    pid.map_or(String::new(), |p| format!(" (pid {p})"))
                )
            } else {
                format!("the scenario has no agent:{sender}")
            };
            standoff_protocol::elog!(
                "world: rejected {what} claiming to be agent:{sender}'s from {who}: {owner}; {n} rejected so far"
            );
            if first {
                self.execute(Action::Event(crate::membership::Event {
                    kind: msg::event_kind::IMPOSTOR,
                    node: sender,
                    fault: u32::MAX,
                    detail: service::pid_of_node(node).unwrap_or(0),
                }));
            }
        }
        false
    }

    /// Reads the `Info` uplink: every message of an agent's own process is kept for the relay
    /// (the receivers validate its content, as they would on a shared radio channel); returns
    /// the agents whose `Info` for the current step arrived.
    fn drain_info(&mut self) -> u64 {
        let k = self.world.step();
        let mut seen = 0;
        while let Ok(Some(m)) = self.p.info.receive() {
            if !self.owner_sent(m.sender, &m.header().node_id(), "an info") {
                continue;
            }
            let kept = self.relay_info.push(*m, m.step, m.sender, k);
            Self::relay_dropped(kept, "info", self.relay_info.dropped());
            if m.step == k && (m.sender as usize) < self.members.len() {
                seen |= 1 << m.sender;
            }
        }
        seen
    }

    /// Reads the `State` uplink like [`Shell::drain_info`]; the first state of an agent for the
    /// current step carries its command, and is followed by the agent's next observation when
    /// the step allows it ([`Shell::send_ahead_to`]). Returns every agent answered so far.
    fn drain_state(&mut self) -> u64 {
        let k = self.world.step();
        while let Ok(Some(m)) = self.p.state.receive() {
            if !self.owner_sent(m.sender, &m.header().node_id(), "a state") {
                continue;
            }
            let kept = self.relay_state.push(*m, m.step, m.sender, k);
            Self::relay_dropped(kept, "state", self.relay_state.dropped());
            let i = m.sender as usize;
            if m.step == k && i < self.members.len() && self.answered & (1 << i) == 0 {
                self.answered |= 1 << i;
                self.world.set_command(i, m.u1, m.u2);
                self.last[i] = Some(*m);
                let flags = m.flags;
                drop(m);
                self.send_ahead_to(i, flags);
            }
        }
        self.answered
    }

    /// Broadcasts what the uplink brought since the last relay as one slice, sorted by
    /// (step, sender), before the tick that makes the receivers read it.
    fn relay<T: Copy + std::fmt::Debug + ZeroCopySend>(
        publisher: &Publisher<Ipc, [T], ()>,
        msgs: &[T],
        what: &str,
        k: u64,
    ) {
        if msgs.is_empty() {
            return;
        }
        match publisher.loan_slice_uninit(msgs.len()) {
            Ok(s) => {
                if let Err(e) = s.write_from_slice(msgs).send() {
                    standoff_protocol::elog!("world: {what} relay of step {k} not sent: {e:?}");
                }
            }
            Err(e) => standoff_protocol::elog!("world: {what} relay of step {k} not loaned: {e:?}"),
        }
    }

    fn relay_info(&mut self) {
        let k = self.world.step();
        let msgs = self.relay_info.take(|m| (m.step, m.sender));
        Self::relay(&self.p.info_relay, msgs, "info", k);
    }

    fn relay_state(&mut self) {
        let k = self.world.step();
        let msgs = self.relay_state.take(|m| (m.step, m.sender));
        Self::relay(&self.p.state_relay, msgs, "state", k);
    }

    fn publish_telemetry(&mut self) {
        let k = self.world.step();
        let t = self.world.time();
        let target = Vector4::from(self.world.target());
        self.rows.clear();
        for (i, st) in self.last.iter().enumerate() {
            let answered = st.is_some_and(|s| s.step == k);
            let alive = self.members.status(i) == Status::Alive && answered;
            // The null physics reports zeros for its truth: the same row, with no content.
            let truth = wire::Truth {
                pose: self.world.pose(i),
                command: self.world.command(i),
                target,
            };
            let row = wire::telemetry_row(k, t, i as u32, alive, &truth, st.as_ref());
            self.rows.push(row);
        }
        match self.p.telemetry.loan_slice_uninit(self.rows.len()) {
            Ok(s) => {
                if let Err(e) = s.write_from_slice(&self.rows).send() {
                    standoff_protocol::elog!("world: telemetry of step {k} not sent: {e:?}");
                }
            }
            Err(e) => standoff_protocol::elog!("world: telemetry of step {k} not loaned: {e:?}"),
        }
        // The recorder reads in batches: waking it every step would cost a context switch per
        // step on the shared cores for nothing (flow control wakes it when it must hurry).
        if k.is_multiple_of(self.recorder_wake_every) {
            self.p.wake_recorder.wake();
        }
    }

    fn main_loop(&mut self) -> Exit {
        let steps = self.s.steps();
        let realtime = self.s.timing.mode == TimeMode::Realtime;
        let period = Duration::from_secs_f64(self.s.ts / self.s.timing.realtime_factor);
        let t_start = Instant::now();
        loop {
            let k = self.world.step();
            if realtime {
                let due = t_start + period.mul_f64(k as f64);
                let now = Instant::now();
                if due > now {
                    // Pacing to the wall clock is the point of realtime mode; a blocking wait on
                    // the inbox would also work but would wake on every notification.
                    std::thread::sleep(due - now);
                }
            }
            let step_t0 = Instant::now();
            // Roles started by hand after us receive the scenario's history on this call.
            let _ = self.p.scenario.update_connections();
            self.execute_faults();
            // A dead recorder (killed by plan or from outside) stops the run before this
            // step goes out: nothing of it would be recorded.
            if self.watch_recorder(t_start) {
                return Exit::RecorderLost;
            }
            self.admit_rejoiners();
            let mask = self.members.alive_mask();
            if mask == 0 {
                standoff_protocol::elog!("world: every agent is lost at step {k}; stopping");
                return Exit::NoAgents;
            }
            self.refresh_keys();
            self.answered = 0;
            let (measure_ns, fuse_ns, term) = if self.s.comms.latency == 0 {
                self.step_two_wakes(mask, realtime, period, steps)
            } else {
                self.step_one_wake(mask, realtime, period)
            };
            if term {
                return Exit::Interrupted;
            }
            if realtime {
                // The step did not wait for the silent: those silent for the deadline are
                // checked for death or excluded, as lockstep does at its deadline.
                let limit = self.deadline.as_secs_f64() / period.as_secs_f64();
                for i in self.members.realtime_overdue(self.answered, limit.ceil() as u64) {
                    self.lose_or_exclude(i, true);
                }
            }
            self.publish_telemetry();
            if !self.flow_control() || service::termination_requested() {
                return Exit::Interrupted;
            }
            if self.members.recorder_lost() {
                return Exit::RecorderLost;
            }
            let last = k >= steps;
            if !last {
                self.world.advance();
            }
            // The step's time runs to here: flow control and the integration are part of it,
            // since the next step cannot start before them (`protocol::timing`).
            if self.timing.is_some() {
                self.step_ns.push(StepTiming {
                    wall_ns: step_t0.elapsed().as_nanos() as u64,
                    measure_ns,
                    fuse_ns,
                });
            }
            if last {
                return Exit::Ok;
            }
        }
    }

    /// Latency 0, the paper's instant fusion: MEASURE k (observations out, every `Info` of k
    /// in), FUSE k (the info relay out, every `State` of k in). Returns the two phases' wall
    /// times and whether the world was asked to terminate.
    fn step_two_wakes(&mut self, mask: u64, realtime: bool, period: Duration, steps: u64) -> (u64, u64, bool) {
        let k = self.world.step();
        // Agents that received their observation of this step during the previous one.
        let ahead = std::mem::take(&mut self.next_ahead);
        // Robots observed ahead get what was drawn then; the others draw now.
        self.world.observe_into(&mut self.observations);
        for i in 0..self.members.len() {
            if mask & !ahead & (1 << i) != 0 {
                let (pose, m) = (self.world.pose(i), self.observations[i]);
                self.send_obs(i, k, pose, m);
            }
        }
        let measure_t0 = Instant::now();
        // Agents that have their observation are measuring already (or done). The tick
        // wakes the swarm when none has (the first steps, a fault due), and otherwise only
        // the agents still waiting for it (degraded ones), each alone.
        let waiting = mask & !ahead;
        let fan_out = waiting == mask;
        self.publish_tick(tick_kind::MEASURE, mask, 0, 0, fan_out);
        if !fan_out && waiting != 0 {
            self.wake_each(waiting);
        }
        self.counters.measure_fanouts += u64::from(fan_out);
        let budget = realtime.then(|| period / 3);
        let (contributors, term) = self.collect(mask, budget, Self::drain_info);
        let measure_ns = measure_t0.elapsed().as_nanos() as u64;
        if term {
            return (measure_ns, 0, true);
        }
        let mask = self.members.alive_mask();
        self.relay_info();
        // Nothing may change an agent's next observation or its place in the next step
        // between its answer and the next step's start, except a planned fault; realtime
        // mode holds commands by the wall clock, so it keeps the barrier.
        self.send_ahead = !realtime && k < steps && !self.plan.any_due(k + 1);
        let fuse_t0 = Instant::now();
        self.tick(tick_kind::FUSE, mask, contributors & mask, 0);
        let (_, term) = self.collect(mask, budget, Self::drain_state);
        let fuse_ns = fuse_t0.elapsed().as_nanos() as u64;
        if term {
            return (measure_ns, fuse_ns, true);
        }
        // The peers read the states of step k at the MEASURE tick of k + 1.
        self.relay_state();
        (measure_ns, fuse_ns, false)
    }

    /// Latency 1, one wake-up per agent: the observations of k, the relay of every packet of
    /// k - 1 and the STEP tick go out together; every live agent answers with its `State` of k
    /// (its `Info` inside), relayed at the start of k + 1. Returns the step's wall time (as MEASURE;
    /// FUSE 0) and whether the world was asked to terminate.
    fn step_one_wake(&mut self, mask: u64, realtime: bool, period: Duration) -> (u64, u64, bool) {
        let k = self.world.step();
        self.world.observe_into(&mut self.observations);
        for i in 0..self.members.len() {
            if mask & (1 << i) != 0 {
                let (pose, m) = (self.world.pose(i), self.observations[i]);
                self.send_obs(i, k, pose, m);
            }
        }
        let t0 = Instant::now();
        self.relay_info();
        self.relay_state();
        self.tick(tick_kind::STEP, mask, self.prev_contributors, 0);
        self.counters.measure_fanouts += 1;
        let budget = realtime.then(|| period / 2);
        // An agent has answered when its `State` of k is in; that packet carries its
        // information of k (`State::info`), relayed whole. The `Info` uplink is not read.
        let (_, term) = self.collect(mask, budget, Self::drain_state);
        // Every answer carries its sender's information: the answers are the contributors.
        self.prev_contributors = self.answered & self.members.alive_mask();
        (t0.elapsed().as_nanos() as u64, 0, term)
    }

    /// Writes the timing files, if asked for.
    fn write_timing(&self) {
        let Some(path) = &self.timing else {
            return;
        };
        if let Err(e) = std::fs::write(path, timing::to_csv(&self.step_ns)) {
            standoff_protocol::elog!("world: cannot write {}: {e}", path.display());
        }
        let json = path.with_extension("json");
        let summary = TimingSummary {
            steps: self.step_ns.len(),
            step: step_name(P::STEP),
            counters: self.counters,
            hellos: self.members.hello_counts(),
        };
        let written = serde_json::to_string(&summary)
            .map_err(std::io::Error::other)
            .and_then(|text| std::fs::write(&json, text + "\n"));
        if let Err(e) = written {
            standoff_protocol::elog!("world: cannot write {}: {e}", json.display());
        }
    }

    fn finish(&mut self, code: Exit) {
        self.write_timing();
        if code == Exit::Ok {
            if self.s.comms.latency == 1 {
                // The last step's information is relayed with no step after it: a FUSE tick
                // lets the estimator fuse it (the agents have nothing left to do).
                self.relay_info();
                self.relay_state();
                let mask = self.members.alive_mask();
                self.tick(tick_kind::FUSE, mask, self.prev_contributors, 0);
            }
            // The estimator's last track must be out before STOP, or the recorder misses it.
            let _ = self.estimator_within(0);
        }
        let reason = match code {
            Exit::Ok => stop_reason::FINISHED,
            Exit::NoAgents => stop_reason::NO_AGENTS,
            Exit::RecorderLost => stop_reason::RECORDER_LOST,
            _ => stop_reason::TERMINATED,
        };
        self.tick(tick_kind::STOP, self.members.alive_mask(), 0, reason);
        self.p.wake_recorder.wake();
        self.p.wake_launcher.wake();
        // Give the recorder the chance to confirm the last rows before our ports go away.
        if self.members.recorder_live() {
            let last = self.world.step();
            let t0 = Instant::now();
            while self.recorder_step.is_none_or(|s| s < last) && t0.elapsed() < Duration::from_secs(5) {
                if self.p.flow.wait(Duration::from_millis(100)) == Wake::Terminate {
                    break;
                }
                self.drain_progress();
            }
        }
    }

    /// Executes actions that need no answer.
    fn execute_all(&mut self, actions: Vec<Action>) {
        for a in actions {
            self.execute(a);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::membership::RoleCounts;

    /// `timing.json` keeps the keys `standoff scale` and the tests read, and says which step
    /// ran and who said hello with which.
    #[test]
    fn the_timing_summary_is_json_with_its_keys() {
        let s = TimingSummary {
            steps: 51,
            step: step_name(StepKind::Null),
            counters: Counters {
                obs_ahead: 7,
                measure_fanouts: 2,
                measure_singles: 3,
            },
            hellos: HelloCounts {
                full: RoleCounts::default(),
                null: RoleCounts {
                    agents: 4,
                    estimators: 1,
                    recorders: 1,
                },
            },
        };
        let v: serde_json::Value = serde_json::from_str(&serde_json::to_string(&s).unwrap()).unwrap();
        assert_eq!(v["steps"], 51);
        assert_eq!(v["step"], "null");
        assert_eq!(
            (
                v["obs_ahead"].as_u64(),
                v["measure_fanouts"].as_u64(),
                v["measure_singles"].as_u64()
            ),
            (Some(7), Some(2), Some(3))
        );
        assert_eq!(v["hellos"]["null"]["agents"], 4);
        assert_eq!(v["hellos"]["full"]["recorders"], 0);
        assert_eq!(step_name(StepKind::Full), "full");
    }
}
