//! The world process: owns the lockstep clock, publishes observations, collects answers,
//! executes the fault plan, notices dead or hung agents, and integrates the truth.
//!
//! Only this shell touches iceoryx2, signals and the wall clock; the truth is [`World`].
//! Wall-clock time only bounds how long the world waits for an answer before it checks whether
//! the silent process died (iceoryx2 dead-node detection) or hangs (missed deadline); it never
//! enters the simulation, so planned faults, which the world executes at step boundaries, keep
//! a run byte-identical.
//!
//! One barrier per step where it can: an agent's next observation depends only on its own
//! command, so as soon as an agent's `State` of step k is in, the world sends it its
//! observation of k + 1 and wakes it alone; it measures while its peers still decide, and the
//! MEASURE tick of k + 1 then wakes nobody if every live agent has its observation. An agent
//! whose next measurement reads its peers' tracks (it says so in its `State`), a step with a
//! fault due and realtime mode keep the barrier (`docs/architecture.md`, "One barrier per
//! step").

use std::time::{Duration, Instant};

use iceoryx2::port::notifier::ListenerKey;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use standoff_core::kinematics::Pose;
use standoff_core::sensor::Measurement;
use standoff_protocol::msg::{
    self, Hello, Info, Obs, Progress, State, SupervisorRequest, TelemetryRow, Tick, Track, WorldEvent, event_kind,
    obs_flags, role, state_flags, stop_reason, tick_kind,
};
use standoff_protocol::scenario::{FaultAction, NodeRef, Scenario, TimeMode};
use standoff_protocol::service::{
    self, Inbox, Ipc, Qos, RunId, ServiceError, Wake, Waker, names, open_pubsub, open_pubsub_slice, spec,
};
use standoff_protocol::timing::{self, StepTiming};

use crate::relay::{Kept, RelayBuffer};
use crate::world::World;

/// Exit codes of the world process (the launcher reads them).
pub mod exit {
    /// The scenario ran to its end.
    pub const OK: i32 = 0;
    /// Bad arguments or scenario.
    pub const USAGE: i32 = 2;
    /// iceoryx2 failure.
    pub const IPC: i32 = 3;
    /// Not every role announced itself in time.
    pub const STARTUP: i32 = 4;
    /// Stopped by SIGINT/SIGTERM.
    pub const TERMINATED: i32 = 5;
    /// Every agent was lost.
    pub const NO_AGENTS: i32 = 6;
}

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

fn port<E: std::fmt::Debug>(what: &'static str) -> impl Fn(E) -> WorldError {
    move |e| WorldError::Port {
        what,
        reason: format!("{e:?}"),
    }
}

/// Which roles the world waits for before step 0 besides the agents.
#[derive(Debug, Clone, Default)]
pub struct Expect {
    /// Wait for the estimator's hello.
    pub estimator: bool,
    /// Wait for the recorder's hello, and keep the recorder within its window.
    pub recorder: bool,
    /// Write the wall-clock duration of every step (ns) to this CSV file at the end, and the
    /// world's wake-up counters beside it (same stem, `.json`), for `standoff scale`; wall
    /// time never enters the simulation.
    pub timing: Option<std::path::PathBuf>,
    /// Keep the MEASURE barrier every step: send no observation ahead (the step as it was
    /// before, for comparisons: `standoff scale --modes swarm_two_barriers`). The results are
    /// the same either way.
    pub two_barriers: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Status {
    /// Not announced yet.
    Pending,
    /// Takes part.
    Alive,
    /// Stopped by a planned fault (excluded until continued).
    Stopped,
    /// Alive but missed a deadline (excluded until it says hello again).
    Unresponsive,
    /// Dead.
    Lost,
}

struct AgentSlot {
    status: Status,
    pid: Option<u32>,
    last: Option<State>,
}

struct Ports {
    scenario: Publisher<Ipc, [u8], ()>,
    tick: Publisher<Ipc, Tick, ()>,
    obs: Vec<Publisher<Ipc, Obs, ()>>,
    info: Subscriber<Ipc, Info, ()>,
    state: Subscriber<Ipc, State, ()>,
    info_relay: Publisher<Ipc, [Info], ()>,
    state_relay: Publisher<Ipc, [State], ()>,
    hello: Subscriber<Ipc, Hello, ()>,
    telemetry: Publisher<Ipc, [TelemetryRow], ()>,
    events: Publisher<Ipc, WorldEvent, ()>,
    supervisor: Publisher<Ipc, SupervisorRequest, ()>,
    progress: Subscriber<Ipc, Progress, ()>,
    track: Subscriber<Ipc, Track, ()>,
    wake_swarm: Waker,
    wake_recorder: Waker,
    wake_launcher: Waker,
    inbox: Inbox,
    /// Recorder progress and estimator tracks wake this one, which the world waits on only in
    /// flow control: they never interrupt a barrier.
    flow: Inbox,
}

/// Runs the world of `scenario` under `run` to the end. Returns the process exit code.
///
/// # Errors
/// [`WorldError`] for iceoryx2 failures and start-up timeouts.
pub fn run(run: &RunId, scenario: &Scenario, expect: Expect) -> Result<i32, WorldError> {
    let node = service::create_node(run, "world")?;
    let n = scenario.agents.len();
    let boot = Qos::for_swarm(msg::MAX_AGENTS);
    let qos = Qos::for_swarm(n);
    // The scenario goes out first (history 1) so that roles started by hand need only the run id.
    let scen_svc = open_pubsub_slice::<u8>(&node, run, names::SCENARIO, spec::scenario(&boot), &boot)?;
    let blob = scenario.to_blob();
    let scen_pub = scen_svc
        .publisher_builder()
        .initial_max_slice_len(blob.len())
        .create()
        .map_err(port("scenario publisher"))?;
    let inbox = Inbox::new(&node, run, names::EV_WORLD, boot.slots, &boot)?;
    let wake_swarm = Waker::new(&node, run, names::EV_SWARM, boot.slots, &boot)?;
    let tick_svc = open_pubsub::<Tick>(&node, run, names::TICK, spec::tick(&qos), &qos)?;
    let mut obs = Vec::with_capacity(n);
    for i in 0..n as u32 {
        let svc = open_pubsub::<Obs>(&node, run, &names::obs(i), spec::obs(&qos), &qos)?;
        obs.push(svc.publisher_builder().create().map_err(port("obs publisher"))?);
    }
    let info_svc = open_pubsub::<Info>(&node, run, names::INFO, spec::info(&qos), &qos)?;
    let state_svc = open_pubsub::<State>(&node, run, names::STATE, spec::state(&qos), &qos)?;
    let info_relay_svc = open_pubsub_slice::<Info>(&node, run, names::INFO_RELAY, spec::relay(&qos), &qos)?;
    let state_relay_svc = open_pubsub_slice::<State>(&node, run, names::STATE_RELAY, spec::relay(&qos), &qos)?;
    let hello_svc = open_pubsub::<Hello>(&node, run, names::HELLO, spec::hello(&qos), &qos)?;
    let tele_svc = open_pubsub_slice::<TelemetryRow>(&node, run, names::TELEMETRY, spec::telemetry(&qos), &qos)?;
    let ev_svc = open_pubsub::<WorldEvent>(&node, run, names::EVENTS, spec::events(&qos), &qos)?;
    let sup_svc = open_pubsub::<SupervisorRequest>(&node, run, names::SUPERVISOR, spec::supervisor(&qos), &qos)?;
    let prog_svc = open_pubsub::<Progress>(&node, run, names::PROGRESS, spec::progress(&qos), &qos)?;
    let track_svc = open_pubsub::<Track>(&node, run, names::TRACK, spec::track(&qos), &qos)?;
    let p = Ports {
        scenario: scen_pub,
        tick: tick_svc.publisher_builder().create().map_err(port("tick publisher"))?,
        obs,
        info: info_svc
            .subscriber_builder()
            .create()
            .map_err(port("info subscriber"))?,
        state: state_svc
            .subscriber_builder()
            .create()
            .map_err(port("state subscriber"))?,
        info_relay: info_relay_svc
            .publisher_builder()
            .initial_max_slice_len(qos.relay_capacity())
            .create()
            .map_err(port("info relay publisher"))?,
        state_relay: state_relay_svc
            .publisher_builder()
            .initial_max_slice_len(qos.relay_capacity())
            .create()
            .map_err(port("state relay publisher"))?,
        hello: hello_svc
            .subscriber_builder()
            .create()
            .map_err(port("hello subscriber"))?,
        telemetry: tele_svc
            .publisher_builder()
            .initial_max_slice_len(n)
            .create()
            .map_err(port("telemetry publisher"))?,
        events: ev_svc.publisher_builder().create().map_err(port("events publisher"))?,
        supervisor: sup_svc
            .publisher_builder()
            .create()
            .map_err(port("supervisor publisher"))?,
        progress: prog_svc
            .subscriber_builder()
            .create()
            .map_err(port("progress subscriber"))?,
        track: track_svc
            .subscriber_builder()
            .create()
            .map_err(port("track subscriber"))?,
        wake_swarm,
        wake_recorder: Waker::new(&node, run, names::EV_RECORDER, boot.slots, &boot)?,
        wake_launcher: Waker::new(&node, run, names::EV_LAUNCHER, boot.slots, &boot)?,
        inbox,
        flow: Inbox::new(&node, run, names::EV_FLOW, boot.slots, &boot)?,
    };
    p.scenario
        .loan_slice_uninit(blob.len())
        .map_err(port("scenario loan"))?
        .write_from_slice(&blob)
        .send()
        .map_err(port("scenario send"))?;
    p.wake_swarm.wake();

    let timed_steps = if expect.timing.is_some() {
        scenario.steps() as usize + 1
    } else {
        0
    };
    let mut w = Shell {
        run: run.clone(),
        s: scenario.clone(),
        world: World::new(scenario),
        agents: (0..n)
            .map(|_| AgentSlot {
                status: Status::Pending,
                pid: None,
                last: None,
            })
            .collect(),
        estimator_pid: None,
        recorder_pid: None,
        recorder_step: None,
        estimator_step: None,
        estimator_live: expect.estimator,
        expect,
        deadline: Duration::from_millis(scenario.timing.deadline_ms),
        p,
        _node: node,
        rows: Vec::with_capacity(n),
        recorder_window: qos.recorder_window as u64,
        recorder_wake_every: qos.recorder_wake_every() as u64,
        relay_info: RelayBuffer::new(n, qos.relay_capacity() - n),
        relay_state: RelayBuffer::new(n, qos.relay_capacity() - n),
        observations: Vec::with_capacity(n),
        events_sent: 0,
        sup_seq: 0,
        step_ns: Vec::with_capacity(timed_steps),
        keys: Vec::new(),
        keyed: Vec::new(),
        answered: 0,
        next_ahead: 0,
        send_ahead: false,
        counters: Counters::default(),
    };
    w.startup()?;
    let code = w.main_loop()?;
    w.finish(code);
    Ok(code)
}

struct Shell {
    run: RunId,
    s: Scenario,
    world: World,
    agents: Vec<AgentSlot>,
    estimator_pid: Option<u32>,
    recorder_pid: Option<u32>,
    recorder_step: Option<u64>,
    estimator_step: Option<u64>,
    /// The estimator is expected to keep up (not killed, stopped or silent past its deadline).
    estimator_live: bool,
    expect: Expect,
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
    events_sent: u64,
    sup_seq: u64,
    step_ns: Vec<StepTiming>,
    /// The agents' named listeners on the swarm's wake-up service, by agent id, to wake one
    /// alone ([`Waker::wake_one`]); refreshed when an agent joins (a restart has a new one).
    keys: Vec<Option<ListenerKey>>,
    /// Per agent, the pid of its process if it was alive when `keys` was last refreshed.
    keyed: Vec<Option<u32>>,
    /// Agents whose `State` of the current step is in (the first one counts).
    answered: u64,
    /// Agents sent their observation of the next step during this one.
    next_ahead: u64,
    /// This step's answers may be followed at once by the next observation.
    send_ahead: bool,
    counters: Counters,
}

/// How the world woke the swarm, over a run (written beside `timing.csv`).
#[derive(Debug, Clone, Copy, Default)]
struct Counters {
    /// Observations sent ahead of their step's MEASURE tick, each with a single wake-up.
    obs_ahead: u64,
    /// MEASURE ticks that woke every listener (no live agent had its observation yet).
    measure_fanouts: u64,
    /// Agents the MEASURE tick woke alone (they had no observation yet, their peers had).
    measure_singles: u64,
}

impl Shell {
    fn alive_mask(&self) -> u64 {
        self.agents
            .iter()
            .enumerate()
            .filter(|(_, a)| a.status == Status::Alive)
            .fold(0, |m, (i, _)| m | (1u64 << i))
    }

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
            n_agents: self.agents.len() as u32,
            alive_mask: mask,
            contributor_mask: contributors,
            sender: msg::WORLD_ID,
            reason,
        };
        if let Err(e) = self.p.tick.send_copy(t) {
            eprintln!("world: tick {kind} at step {} not sent: {e:?}", t.step);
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
        let n = self.agents.len();
        if self.keyed.len() != n {
            self.keyed = vec![None; n];
        }
        let mut joined = false;
        for (a, before) in self.agents.iter().zip(self.keyed.iter_mut()) {
            let now = (a.status == Status::Alive).then_some(a.pid).flatten();
            joined |= now.is_some() && now != *before;
            *before = now;
        }
        if joined {
            self.keys = self.p.wake_swarm.agent_keys(n);
        }
    }

    /// Sends agent `i` its observation of step `k`; false (logged) if it could not be sent.
    fn send_obs(&self, i: usize, k: u64, pose: Pose, m: Measurement) -> bool {
        let flags = m.range.map_or(0, |_| obs_flags::RANGE) | m.bearing.map_or(0, |_| obs_flags::BEARING);
        let msg = Obs {
            step: k,
            agent: i as u32,
            flags,
            pose: [pose.x, pose.y, pose.psi],
            range: m.range.unwrap_or(f64::NAN),
            bearing: m.bearing.unwrap_or(f64::NAN),
        };
        match self.p.obs[i].send_copy(msg) {
            Ok(_) => true,
            Err(e) => {
                eprintln!("world: observation for agent:{i} at step {k} not sent: {e:?}");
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
        if !self.send_ahead || flags & state_flags::READS_PEER_TRACKS != 0 || self.agents[i].status != Status::Alive {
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
        let all_alone = (0..self.agents.len())
            .filter(|i| agents & (1 << i) != 0)
            .all(|i| matches!(self.keys.get(i), Some(Some(key)) if self.p.wake_swarm.wake_one(key)));
        if all_alone {
            self.counters.measure_singles += u64::from(agents.count_ones());
        } else {
            self.p.wake_swarm.wake();
            self.counters.measure_fanouts += 1;
        }
    }

    fn event(&mut self, kind: u32, node: u32, fault: u32, detail: u32) {
        let e = WorldEvent {
            step: self.world.step(),
            t: self.world.time(),
            kind,
            node,
            fault,
            detail,
        };
        let _ = self.p.events.send_copy(e);
        self.events_sent += 1;
        self.p.wake_recorder.wake();
        self.p.wake_launcher.wake();
    }

    /// Reads every pending hello; returns the agents that announced themselves.
    fn drain_hellos(&mut self) -> Vec<u32> {
        let mut agents = Vec::new();
        while let Ok(Some(h)) = self.p.hello.receive() {
            match h.role {
                role::AGENT if (h.sender as usize) < self.agents.len() => {
                    self.agents[h.sender as usize].pid = Some(h.pid);
                    agents.push(h.sender);
                }
                role::ESTIMATOR => self.estimator_pid = Some(h.pid),
                role::RECORDER => self.recorder_pid = Some(h.pid),
                _ => {}
            }
        }
        agents.sort_unstable();
        agents.dedup();
        agents
    }

    fn startup(&mut self) -> Result<(), WorldError> {
        let limit = Duration::from_millis(self.s.timing.startup_ms);
        let t0 = Instant::now();
        loop {
            for i in self.drain_hellos() {
                self.agents[i as usize].status = Status::Alive;
            }
            let agents_ok = self.agents.iter().all(|a| a.status == Status::Alive);
            let est_ok = !self.expect.estimator || self.estimator_pid.is_some();
            let rec_ok = !self.expect.recorder || self.recorder_pid.is_some();
            if agents_ok && est_ok && rec_ok {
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
                return Ok(());
            }
            if t0.elapsed() > limit {
                let missing: Vec<String> = self
                    .agents
                    .iter()
                    .enumerate()
                    .filter(|(_, a)| a.status != Status::Alive)
                    .map(|(i, _)| format!("agent:{i}"))
                    .chain((!est_ok).then(|| "estimator".to_owned()))
                    .chain((!rec_ok).then(|| "recorder".to_owned()))
                    .collect();
                return Err(WorldError::Startup(format!(
                    "no hello from {} within {} ms",
                    missing.join(", "),
                    limit.as_millis()
                )));
            }
            let _ = self.p.scenario.update_connections();
            if self.p.inbox.wait(Duration::from_millis(100)) == Wake::Terminate {
                return Err(WorldError::Startup("terminated during start-up".into()));
            }
            // Roles that started before us wait for the scenario's wake-up.
            self.p.wake_swarm.wake();
        }
    }

    fn fault_step(&self, at: f64) -> u64 {
        (at / self.s.ts).round() as u64
    }

    fn faults_due(&self, k: u64) -> bool {
        self.s.faults.iter().any(|f| self.fault_step(f.at) == k)
    }

    fn signal(pid: Option<u32>, sig: Signal) -> bool {
        match pid {
            Some(pid) => kill(Pid::from_raw(pid as i32), sig).is_ok(),
            None => false,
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

    fn execute_faults(&mut self) {
        let k = self.world.step();
        let due: Vec<(usize, (FaultAction, NodeRef))> = self
            .s
            .faults
            .iter()
            .enumerate()
            .filter(|(_, f)| self.fault_step(f.at) == k)
            .map(|(i, f)| (i, (f.action, f.node)))
            .collect();
        for (idx, (action, node)) in due {
            let fi = idx as u32;
            match (action, node) {
                (FaultAction::Kill, NodeRef::Agent(a)) => {
                    let pid = self.agents[a as usize].pid;
                    if Self::signal(pid, Signal::SIGKILL) {
                        // A stopped process dies on SIGKILL too.
                        let _ = pid.map(|p| self.await_death(p));
                        self.agents[a as usize].status = Status::Lost;
                        self.event(event_kind::FAULT_EXECUTED, a, fi, pid.unwrap_or(0));
                        self.event(event_kind::AGENT_LOST, a, fi, pid.unwrap_or(0));
                    } else {
                        self.event(event_kind::FAULT_FAILED, a, fi, 0);
                    }
                }
                (FaultAction::Kill, NodeRef::Estimator) => {
                    let pid = self.estimator_pid;
                    if Self::signal(pid, Signal::SIGKILL) {
                        let _ = pid.map(|p| self.await_death(p));
                        self.estimator_live = false;
                        self.event(event_kind::FAULT_EXECUTED, msg::ESTIMATOR_ID, fi, pid.unwrap_or(0));
                        self.event(event_kind::ESTIMATOR_LOST, msg::ESTIMATOR_ID, fi, pid.unwrap_or(0));
                    } else {
                        self.event(event_kind::FAULT_FAILED, msg::ESTIMATOR_ID, fi, 0);
                    }
                }
                (FaultAction::Stop, NodeRef::Agent(a)) => {
                    if Self::signal(self.agents[a as usize].pid, Signal::SIGSTOP) {
                        self.agents[a as usize].status = Status::Stopped;
                        self.event(event_kind::FAULT_EXECUTED, a, fi, 0);
                    } else {
                        self.event(event_kind::FAULT_FAILED, a, fi, 0);
                    }
                }
                (FaultAction::Stop, NodeRef::Estimator) | (FaultAction::Continue, NodeRef::Estimator) => {
                    let sig = if action == FaultAction::Stop {
                        Signal::SIGSTOP
                    } else {
                        Signal::SIGCONT
                    };
                    let ok = Self::signal(self.estimator_pid, sig);
                    // A stopped estimator is not waited for; a continued one catches up by itself.
                    self.estimator_live = ok && action == FaultAction::Continue;
                    self.estimator_step = None;
                    self.event(
                        if ok {
                            event_kind::FAULT_EXECUTED
                        } else {
                            event_kind::FAULT_FAILED
                        },
                        msg::ESTIMATOR_ID,
                        fi,
                        0,
                    );
                }
                (FaultAction::Continue, NodeRef::Agent(a)) => {
                    if Self::signal(self.agents[a as usize].pid, Signal::SIGCONT) {
                        self.event(event_kind::FAULT_EXECUTED, a, fi, 0);
                        // Deterministic rejoin: wait for its hello before this step goes out.
                        if self.await_hello(a, None) {
                            self.agents[a as usize].status = Status::Alive;
                            self.event(event_kind::AGENT_JOINED, a, fi, 0);
                        } else {
                            self.agents[a as usize].status = Status::Unresponsive;
                        }
                    } else {
                        self.event(event_kind::FAULT_FAILED, a, fi, 0);
                    }
                }
                (FaultAction::Restart, NodeRef::Agent(a)) => {
                    let slot = &self.agents[a as usize];
                    if slot.status != Status::Lost {
                        eprintln!("world: restart of agent:{a} at step {k} ignored: it is not dead");
                        self.event(event_kind::FAULT_FAILED, a, fi, 1);
                        continue;
                    }
                    let old = slot.pid;
                    self.sup_seq += 1;
                    let req = SupervisorRequest {
                        seq: self.sup_seq,
                        step: k,
                        agent: a,
                        action: 1,
                    };
                    let delivered = self.p.supervisor.send_copy(req).unwrap_or(0);
                    self.p.wake_launcher.wake();
                    if delivered == 0 {
                        eprintln!("world: restart of agent:{a} needs the launcher (`standoff run`); none is listening");
                        self.event(event_kind::FAULT_FAILED, a, fi, 2);
                        continue;
                    }
                    self.event(event_kind::FAULT_EXECUTED, a, fi, 0);
                    if self.await_hello(a, old) {
                        self.agents[a as usize].status = Status::Alive;
                        self.event(
                            event_kind::AGENT_JOINED,
                            a,
                            fi,
                            self.agents[a as usize].pid.unwrap_or(0),
                        );
                    } else {
                        eprintln!("world: restarted agent:{a} did not announce itself");
                        self.event(event_kind::FAULT_FAILED, a, fi, 3);
                    }
                }
                (FaultAction::Drop, node) => {
                    // Receivers apply the loss themselves (agents::link); the world only logs it.
                    let id = match node {
                        NodeRef::Agent(a) => a,
                        NodeRef::Estimator => msg::ESTIMATOR_ID,
                    };
                    self.event(event_kind::FAULT_EXECUTED, id, fi, 0);
                }
                (FaultAction::Restart, NodeRef::Estimator) => {
                    self.event(event_kind::FAULT_FAILED, msg::ESTIMATOR_ID, fi, 0);
                }
            }
        }
    }

    /// Waits for a hello from agent `a` (from a pid other than `not_pid` if given).
    fn await_hello(&mut self, a: u32, not_pid: Option<u32>) -> bool {
        let limit = Duration::from_millis(self.s.timing.startup_ms);
        let t0 = Instant::now();
        loop {
            let before = self.agents[a as usize].pid;
            let heard = self.drain_hellos();
            if heard.contains(&a) && (not_pid.is_none() || self.agents[a as usize].pid != not_pid) {
                return true;
            }
            // A hello of another agent is a rejoin request; keep its pid, handle it later.
            let _ = before;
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
    fn admit_rejoiners(&mut self) {
        for a in self.drain_hellos() {
            let slot = &mut self.agents[a as usize];
            if slot.status == Status::Unresponsive {
                slot.status = Status::Alive;
                self.event(event_kind::AGENT_JOINED, a, u32::MAX, 0);
            }
        }
    }

    /// Waits until every agent in `expect` answered, checking silent ones for death every
    /// 100 ms and declaring them unresponsive at the deadline. An agent counts as answered when
    /// its sample is here: the world is the uplink's only reader and relays what it received
    /// itself, so no peer can be missing a sample the world has seen.
    fn collect<F: FnMut(&mut Shell) -> u64>(
        &mut self,
        expect: u64,
        realtime: Option<Duration>,
        mut drain: F,
    ) -> (u64, bool) {
        let t0 = Instant::now();
        let mut seen = drain(self);
        loop {
            let done = seen;
            let live = self.alive_mask();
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
                for i in 0..self.agents.len() {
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
                for i in 0..self.agents.len() {
                    if expect & !seen & (1 << i) != 0 {
                        self.lose_or_exclude(i, false);
                    }
                }
            }
        }
    }

    /// Marks a silent agent lost if its process died, or unresponsive if `deadline_passed`.
    fn lose_or_exclude(&mut self, i: usize, deadline_passed: bool) {
        if self.agents[i].status != Status::Alive {
            return;
        }
        let pid = self.agents[i].pid.unwrap_or(0);
        let dead = pid != 0 && service::pid_has_dead_node(&self.run, pid).unwrap_or(false);
        if dead {
            let _ = service::cleanup_dead_nodes(&self.run);
            self.agents[i].status = Status::Lost;
            eprintln!(
                "world: agent:{i} (pid {pid}) died at step {}; its robot is lost",
                self.world.step()
            );
            self.event(event_kind::AGENT_LOST, i as u32, u32::MAX, pid);
        } else if deadline_passed {
            self.agents[i].status = Status::Unresponsive;
            eprintln!(
                "world: agent:{i} (pid {pid}) missed its deadline at step {}; excluded until it says hello",
                self.world.step()
            );
            self.event(event_kind::AGENT_UNRESPONSIVE, i as u32, u32::MAX, pid);
        }
    }

    /// Logs a message the relay had no place for (rare: only a flooding process causes it).
    fn relay_dropped(kept: Kept, what: &str, dropped: u64) {
        if kept == Kept::Dropped && (dropped <= 10 || dropped.is_multiple_of(1000)) {
            eprintln!("world: {what} relay full (a flooding publisher?); dropped {dropped} so far");
        }
    }

    /// Reads the `Info` uplink: every message is kept for the relay (the receivers validate
    /// them, as they would on a shared radio channel); returns the agents whose `Info` for the
    /// current step arrived.
    fn drain_info(&mut self) -> u64 {
        let k = self.world.step();
        let mut seen = 0;
        while let Ok(Some(m)) = self.p.info.receive() {
            let kept = self.relay_info.push(*m, m.step, m.sender, k);
            Self::relay_dropped(kept, "info", self.relay_info.dropped());
            if m.step == k && (m.sender as usize) < self.agents.len() {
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
            let kept = self.relay_state.push(*m, m.step, m.sender, k);
            Self::relay_dropped(kept, "state", self.relay_state.dropped());
            let i = m.sender as usize;
            if m.step == k && i < self.agents.len() && self.answered & (1 << i) == 0 {
                self.answered |= 1 << i;
                self.world.set_command(i, m.u1, m.u2);
                self.agents[i].last = Some(*m);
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
                    eprintln!("world: {what} relay of step {k} not sent: {e:?}");
                }
            }
            Err(e) => eprintln!("world: {what} relay of step {k} not loaned: {e:?}"),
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

    fn drain_progress(&mut self) {
        while let Ok(Some(m)) = self.p.progress.receive() {
            self.recorder_step = self.recorder_step.max(Some(m.step));
        }
    }

    /// Keeps the estimator within a few steps of the world, so that its tick and information
    /// buffers never overflow (it is not on the agents' critical path, so on 2 shared cores it
    /// would otherwise drift behind). A dead, stopped or silent estimator is not waited for.
    fn estimator_flow(&mut self) -> bool {
        self.estimator_within(3)
    }

    /// Waits until the estimator's track is less than `window` steps behind the world (0:
    /// caught up, the end of a run), unless it is dead, stopped or silent.
    fn estimator_within(&mut self, window: u64) -> bool {
        if !self.estimator_live {
            return true;
        }
        let k = self.world.step();
        let t0 = Instant::now();
        loop {
            while let Ok(Some(t)) = self.p.track.receive() {
                self.estimator_step = self.estimator_step.max(Some(t.step));
            }
            if service::within_window(self.estimator_step, k, window) {
                return true;
            }
            if t0.elapsed() > self.deadline {
                eprintln!("world: the estimator is silent; going on without waiting for it");
                self.estimator_live = false;
                return true;
            }
            let before = Instant::now();
            match self.p.flow.wait(Duration::from_millis(100)) {
                Wake::Terminate => return false,
                Wake::Notified => {}
                // Only real silence (or a cleaned-up dead notifier) is worth a node listing.
                w if w == Wake::PeerDied || before.elapsed() >= Duration::from_millis(100) => {
                    if let Some(pid) = self.estimator_pid
                        && service::pid_has_dead_node(&self.run, pid).unwrap_or(false)
                    {
                        let _ = service::cleanup_dead_nodes(&self.run);
                        self.estimator_live = false;
                        self.event(event_kind::ESTIMATOR_LOST, msg::ESTIMATOR_ID, u32::MAX, pid);
                        return true;
                    }
                }
                _ => {}
            }
        }
    }

    /// Keeps the recorder within its window so that no telemetry sample is overwritten.
    fn flow_control(&mut self) -> bool {
        if !self.estimator_flow() {
            return false;
        }
        if !self.expect.recorder {
            return true;
        }
        let window = self.recorder_window;
        let k = self.world.step();
        self.drain_progress();
        if !service::within_window(self.recorder_step, k, window) {
            // It may be asleep with rows to read (it is woken only every few steps).
            self.p.wake_recorder.wake();
        }
        while !service::within_window(self.recorder_step, k, window) {
            let before = Instant::now();
            let wake = self.p.flow.wait(Duration::from_millis(100));
            if wake == Wake::Terminate || service::termination_requested() {
                return false;
            }
            self.drain_progress();
            let silent = wake == Wake::PeerDied || before.elapsed() >= Duration::from_millis(100);
            if silent
                && let Some(pid) = self.recorder_pid
                && service::pid_has_dead_node(&self.run, pid).unwrap_or(false)
            {
                eprintln!("world: the recorder (pid {pid}) died; going on without it");
                self.expect.recorder = false;
                return true;
            }
        }
        true
    }

    fn publish_telemetry(&mut self) {
        let k = self.world.step();
        let t = self.world.time();
        let target = self.world.target();
        self.rows.clear();
        for (i, a) in self.agents.iter().enumerate() {
            let pose = self.world.robots()[i];
            let (u1, u2) = self.world.commands()[i];
            let st = a.last;
            let answered = st.is_some_and(|s| s.step == k);
            let nan4 = [f64::NAN; 4];
            let row = TelemetryRow {
                step: k,
                t,
                agent: i as u32,
                alive: u32::from(a.status == Status::Alive && answered),
                pose: [pose.x, pose.y, pose.psi],
                u: [u1, u2],
                target: [target[0], target[1], target[2], target[3]],
                est: st.map_or(nan4, |s| s.mean),
                cov: st.map_or([nan4; 4], |s| s.cov),
                m: st.map_or([[f64::NAN; 2]; 2], |s| s.m),
                phase: st.map_or(f64::NAN, |s| s.phase),
                flags: st.map_or(0, |s| s.flags),
                rejected: st.map_or(0, |s| s.rejected),
                fused: st.map_or(0, |s| if s.step == k { s.fused } else { 0 }),
                _pad: 0,
            };
            self.rows.push(row);
        }
        match self.p.telemetry.loan_slice_uninit(self.rows.len()) {
            Ok(s) => {
                if let Err(e) = s.write_from_slice(&self.rows).send() {
                    eprintln!("world: telemetry of step {k} not sent: {e:?}");
                }
            }
            Err(e) => eprintln!("world: telemetry of step {k} not loaned: {e:?}"),
        }
        // The recorder reads in batches: waking it every step would cost a context switch per
        // step on the shared cores for nothing (flow control wakes it when it must hurry).
        if k.is_multiple_of(self.recorder_wake_every) {
            self.p.wake_recorder.wake();
        }
    }

    fn main_loop(&mut self) -> Result<i32, WorldError> {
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
            self.admit_rejoiners();
            let mask = self.alive_mask();
            if mask == 0 {
                eprintln!("world: every agent is lost at step {k}; stopping");
                return Ok(exit::NO_AGENTS);
            }
            self.refresh_keys();
            self.answered = 0;
            // Agents that received their observation of this step during the previous one.
            let ahead = std::mem::take(&mut self.next_ahead);
            // Robots observed ahead get what was drawn then; the others draw now.
            self.world.observe_into(&mut self.observations);
            for i in 0..self.agents.len() {
                if mask & !ahead & (1 << i) != 0 {
                    let (pose, m) = (self.world.robots()[i], self.observations[i]);
                    self.send_obs(i, k, pose, m);
                }
            }
            let measure_t0 = Instant::now();
            // Agents that have their observation are measuring already (or done). The tick
            // wakes the swarm when none has (the first steps, two barriers, a fault due), and
            // otherwise only the agents still waiting for it (degraded ones), each alone.
            let waiting = mask & !ahead;
            let fan_out = waiting == mask;
            self.publish_tick(tick_kind::MEASURE, mask, 0, 0, fan_out);
            if !fan_out && waiting != 0 {
                self.wake_each(waiting);
            }
            self.counters.measure_fanouts += u64::from(fan_out);
            let budget = realtime.then(|| period / 3);
            let (contributors, term) = self.collect(mask, budget, Shell::drain_info);
            let measure_ns = measure_t0.elapsed().as_nanos() as u64;
            if term {
                return Ok(exit::TERMINATED);
            }
            let mask = self.alive_mask();
            self.relay_info();
            // Nothing may change an agent's next observation or its place in the next step
            // between its answer and the next step's start, except a planned fault; realtime
            // mode holds commands by the wall clock, so it keeps the barrier.
            self.send_ahead = !realtime && !self.expect.two_barriers && k < steps && !self.faults_due(k + 1);
            let fuse_t0 = Instant::now();
            self.tick(tick_kind::FUSE, mask, contributors & mask, 0);
            let (_, term) = self.collect(mask, budget, Shell::drain_state);
            let fuse_ns = fuse_t0.elapsed().as_nanos() as u64;
            if term {
                return Ok(exit::TERMINATED);
            }
            // The peers read the states of step k at the MEASURE tick of k + 1.
            self.relay_state();
            self.publish_telemetry();
            if !self.flow_control() || service::termination_requested() {
                return Ok(exit::TERMINATED);
            }
            let last = k >= steps;
            if !last {
                self.world.advance();
            }
            // The step's time runs to here: flow control and the integration are part of it,
            // since the next step cannot start before them (`protocol::timing`).
            if self.expect.timing.is_some() {
                self.step_ns.push(StepTiming {
                    wall_ns: step_t0.elapsed().as_nanos() as u64,
                    measure_ns,
                    fuse_ns,
                });
            }
            if last {
                return Ok(exit::OK);
            }
        }
    }

    fn finish(&mut self, code: i32) {
        if let Some(path) = &self.expect.timing {
            if let Err(e) = std::fs::write(path, timing::to_csv(&self.step_ns)) {
                eprintln!("world: cannot write {}: {e}", path.display());
            }
            let json = path.with_extension("json");
            let c = self.counters;
            let text = format!(
                "{{\"steps\": {}, \"obs_ahead\": {}, \"measure_fanouts\": {}, \"measure_singles\": {}}}\n",
                self.step_ns.len(),
                c.obs_ahead,
                c.measure_fanouts,
                c.measure_singles
            );
            if let Err(e) = std::fs::write(&json, text) {
                eprintln!("world: cannot write {}: {e}", json.display());
            }
        }
        if code == exit::OK {
            // The estimator's last track must be out before STOP, or the recorder misses it.
            let _ = self.estimator_within(0);
        }
        let reason = match code {
            exit::OK => stop_reason::FINISHED,
            exit::NO_AGENTS => stop_reason::NO_AGENTS,
            _ => stop_reason::TERMINATED,
        };
        self.tick(tick_kind::STOP, self.alive_mask(), 0, reason);
        self.p.wake_recorder.wake();
        self.p.wake_launcher.wake();
        // Give the recorder the chance to confirm the last rows before our ports go away.
        if self.expect.recorder {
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
}
