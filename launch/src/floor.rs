//! The two floors `standoff scale` compares the swarm with (see `docs/performance.md`).
//!
//! - **IPC floor** ([`floor_world`], [`floor_agent`]): real processes exchanging the swarm's
//!   lockstep pattern over the same iceoryx2 services, QoS and event wake-ups as the roles
//!   (`standoff_protocol::service`), with no math. Per step k the world relays the previous
//!   step's `State`s as one slice and publishes the MEASURE tick; the agents already have their
//!   observations of k, sent with a single wake-up each (`Waker::wake_one` on the listener
//!   named `agent-<i>`) as soon as their `State` of k - 1 was in, so the tick wakes nobody
//!   (step 0 sends the observations and wakes the swarm with it). Every agent answers its
//!   observation with an `Info` on the uplink and wakes the world with its own event id; the
//!   world waits for all N samples, relays them as one slice, sends FUSE and wakes the swarm;
//!   every agent drains the state relay (the peers' states of k - 1) and the info relay,
//!   answers with a `State` and wakes the world, which sends that agent its next observation;
//!   the world waits for all N states, sends the step's telemetry slice, and keeps the floor's
//!   estimator and recorder ([`crate::floor_side`]) within their windows as the world does, so
//!   the floor carries every message and wake-up of the swarm's steady state (the swarm keeps
//!   the MEASURE barrier for a degraded agent, which reads its peers' tracks before it
//!   measures: in the paper scenario its first 10 steps). What the swarm costs beyond this is
//!   its math, its files and its shells' bookkeeping. Its `timing.csv` halves mean less than
//!   with two barriers: most `Info`s are in before the MEASURE tick is published.
//! - **IPC broadcast** (`--pattern broadcast`, mode `ipc_broadcast` of `standoff scale`): the
//!   swarm's former pattern, for comparison. Every agent subscribes to every peer's `Info` and `State`
//!   directly; the world waits for every sample *and* the sender's notification (sent after
//!   `send()` returned, so the sample is in every peer's queue). Every agent then receives N-1
//!   samples per kind instead of one slice, so deliveries grow as N^2, and every subscriber
//!   scans N publisher connections per `receive` (iceoryx2 looks for data from the first
//!   connection on, every call).
//! - **IPC two barriers** (`--pattern two-barriers`, mode `ipc_two_barriers` of `standoff
//!   scale`): the swarm's pattern before it sent observations ahead, for comparison. Every step the world
//!   sends the N observations with the MEASURE tick and wakes the swarm; the agents read the
//!   state relay and measure at that tick. The same messages; per step two fan-outs instead of
//!   one fan-out and N single wake-ups.
//! - **Bare barrier** (`--pattern barrier`, mode `ipc_barrier`): the barrier the issue's
//!   reference figures are for. Per step one tick wakes the swarm, and every agent answers with
//!   one `State` and wakes the world with its own event id; no observations, relays, estimator
//!   or recorder. It measures the host.
//! - **One wake-up** (`--pattern one-wake`, mode `ipc_one_wake`): the floor of a protocol the
//!   swarm does not have. The world relays a slice of every robot's raw observation (an `Info`
//!   each) and the states of the step before with the FUSE tick, and wakes the swarm once; each
//!   agent reads both relays and answers with its `State` alone. No MEASURE half.
//! - **Compute floor** ([`floor_compute`]): the agents' and the estimator's step functions and
//!   the world's truth in one process with no IPC: per step the world observes, every agent
//!   validates its peers' previous states (`inbox::accept_state`), predicts and turns its
//!   measurement into information (`Agent::measure`), validates its peers' information
//!   (`inbox::accept_info`), fuses and decides (`Agent::decide`); the estimator does the same
//!   without a body; the world integrates. This is the work the swarm must do whatever the
//!   transport, serialised on one core.
//!
//! Invariants: every wait is event-driven (`Inbox::wait_ids` with a timeout that only bounds
//! how long a silent peer is tolerated), never a sleep or a spin; a wake-up with nothing new
//! (iceoryx2 can report a notification whose bits a previous drain already consumed) is
//! counted and waited through, never taken for silence. Wall time is measured around each step
//! and written to `timing.csv` (the world's format, `standoff_protocol::timing`), plus a small JSON
//! file of counters.
//!
//! Deliberately not here: fault tolerance (a floor that misses its deadline fails loudly; it is
//! a benchmark, not a swarm), the content of telemetry and tracks (zeros), files. The broadcast
//! floor keeps the former pattern without estimator and recorder.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use iceoryx2::port::notifier::ListenerKey;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::Node;
use standoff_agents::agent::Agent;
use standoff_agents::config;
use standoff_agents::filter::{PeerTrack, TrackFilter};
use standoff_agents::inbox::{self, Accepted};
use standoff_agents::peers::PeerBook;
use standoff_agents::profile::{self, Part};
use standoff_core::estimation::Contribution;
use standoff_core::kinematics::Pose;
use standoff_core::nalgebra::Vector2;
use standoff_core::sensor::Measurement;
use standoff_protocol::exit::Exit;
use standoff_protocol::msg::{self, Hello, Info, Obs, Progress, State, TelemetryRow, Tick, Track, role, tick_kind};
use standoff_protocol::scenario::Scenario;
use standoff_protocol::service::{
    self, Inbox, Ipc, PubSubSpec, Qos, RunId, Wake, Waker, names, open_pubsub, open_pubsub_slice, spec,
};
use standoff_protocol::timing::{self, StepTiming};
use standoff_world::world::World;

/// Exit code of a floor process whose peers fell silent past the deadline.
pub const EXIT_DEADLINE: i32 = 4;

/// `standoff floor-world` (hidden): the IPC floor's clock.
#[derive(Debug, Clone, clap::Args)]
pub struct FloorWorldArgs {
    /// Run id (iceoryx2 prefix `so_<id>_`), shared with the floor agents.
    #[arg(long)]
    pub run: String,
    /// Number of floor agents to wait for (1..=64).
    #[arg(long)]
    pub agents: usize,
    /// Steps after step 0 (the world runs steps 0..=K, as the real world does).
    #[arg(long)]
    pub steps: u64,
    /// Write each step's wall-clock duration and its halves here (`timing.csv`, the world's
    /// format) and the counters beside it (same stem, `.json`).
    #[arg(long)]
    pub timing_out: Option<PathBuf>,
    /// How long to wait for every agent's hello, ms.
    #[arg(long, default_value_t = 60_000)]
    pub startup_ms: u64,
    /// How long one half-step may wait for the last answer before the floor fails, ms.
    #[arg(long, default_value_t = 10_000)]
    pub deadline_ms: u64,
    /// Which message pattern to exchange (see the module documentation).
    #[arg(long, value_enum, default_value_t = Pattern::Relay)]
    pub pattern: Pattern,
}

/// The message pattern of an IPC floor (module documentation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Pattern {
    /// The swarm's: the world's relays, one barrier per step, estimator and recorder traffic.
    Relay,
    /// The swarm's former step: every observation sent with the MEASURE tick.
    TwoBarriers,
    /// The swarm's former all-to-all peer messages, without estimator and recorder.
    Broadcast,
    /// The bare world → agents → world barrier of the reference figures: one tick that
    /// wakes the swarm, one answer per agent; no observations, relays, estimator or recorder.
    Barrier,
    /// A protocol the swarm does not have, for comparison: one wake-up per agent and step. The
    /// world relays every robot's raw observation as one slice with the states of the step
    /// before and wakes the swarm once; each agent would compute every peer's information
    /// itself and answers with its `State` alone. The relay's and estimator's and recorder's
    /// traffic as in `Relay`.
    OneWake,
}

impl Pattern {
    /// Observations go out as the states come, each agent woken alone.
    fn one_barrier(self) -> bool {
        self == Pattern::Relay
    }

    /// The world relays the peer messages and carries the estimator's and recorder's traffic.
    pub(crate) fn relayed(self) -> bool {
        matches!(self, Pattern::Relay | Pattern::TwoBarriers | Pattern::OneWake)
    }

    /// The world sends each agent its own observation (not the bare barrier, nor one wake-up,
    /// whose observations travel in the relay).
    fn sends_obs(self) -> bool {
        !matches!(self, Pattern::Barrier | Pattern::OneWake)
    }

    /// The agents read the peers' previous states at the FUSE tick (not at MEASURE).
    fn states_at_fuse(self) -> bool {
        matches!(self, Pattern::Relay | Pattern::OneWake)
    }

    /// The value of `--pattern` that selects this pattern (clap's name of the variant).
    pub(crate) fn arg(self) -> String {
        clap::ValueEnum::to_possible_value(&self).map_or_else(String::new, |v| v.get_name().to_owned())
    }

    /// The name of the mode of `standoff scale` that runs this pattern.
    pub(crate) fn mode_name(self) -> &'static str {
        match self {
            Pattern::Relay => "ipc_floor",
            Pattern::TwoBarriers => "ipc_two_barriers",
            Pattern::Broadcast => "ipc_broadcast",
            Pattern::Barrier => "ipc_barrier",
            Pattern::OneWake => "ipc_one_wake",
        }
    }
}

/// `standoff floor-agent` (hidden): one IPC floor agent.
#[derive(Debug, Clone, clap::Args)]
pub struct FloorAgentArgs {
    /// Run id, shared with the floor world.
    #[arg(long)]
    pub run: String,
    /// Agent id (0-based).
    #[arg(long)]
    pub id: u32,
    /// Number of agents of the floor (fixes the services' QoS).
    #[arg(long)]
    pub agents: usize,
    /// How long to wait without a tick before giving up, ms.
    #[arg(long, default_value_t = 60_000)]
    pub wait_ms: u64,
    /// Which message pattern to exchange (see the module documentation).
    #[arg(long, value_enum, default_value_t = Pattern::Relay)]
    pub pattern: Pattern,
}

/// `standoff floor-compute` (hidden): the compute floor.
#[derive(Debug, Clone, clap::Args)]
pub struct FloorComputeArgs {
    /// Scenario file or embedded name (default: paper), as for `standoff run`.
    pub scenario: Option<String>,
    /// Number of agents (the scenario's robots are replaced as `run --agents` does).
    #[arg(long)]
    pub agents: usize,
    /// Steps after step 0.
    #[arg(long)]
    pub steps: u64,
    /// Override the scenario's seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Write each step's wall-clock duration and its halves here (`timing.csv`, the world's
    /// format) and the counters beside it (same stem, `.json`).
    #[arg(long)]
    pub timing_out: Option<PathBuf>,
}

/// Shape of the `Info` and `State` services: the swarm's uplink (the world alone reads), or with
/// `broadcast` one every agent reads too.
fn peer_spec(q: &Qos, broadcast: bool) -> PubSubSpec {
    if broadcast {
        PubSubSpec {
            subscribers: q.slots,
            ..spec::info(q)
        }
    } else {
        spec::info(q)
    }
}

pub(crate) fn ipc<E: std::fmt::Debug>(what: &'static str) -> impl Fn(E) -> anyhow::Error {
    move |e| anyhow!("{what}: {e:?}")
}

fn all_mask(n: usize) -> u64 {
    if n >= 64 { u64::MAX } else { (1u64 << n) - 1 }
}

pub(crate) fn check_agents(n: usize) -> Result<()> {
    if n == 0 || n > msg::MAX_AGENTS {
        bail!("--agents {n}: must be 1..={}", msg::MAX_AGENTS);
    }
    Ok(())
}

/// Writes `timing.csv` (the world's format, [`standoff_protocol::timing`]) and the counters as
/// `<stem>.json`.
fn write_timing(path: &Path, steps: &[StepTiming], counters: &serde_json::Value) -> Result<()> {
    std::fs::write(path, timing::to_csv(steps)).with_context(|| format!("writing {}", path.display()))?;
    let json = path.with_extension("json");
    std::fs::write(&json, counters.to_string() + "\n").with_context(|| format!("writing {}", json.display()))?;
    Ok(())
}

/// Wake-up counters of one waiting process.
#[derive(Debug, Default, Clone, Copy)]
struct WakeStats {
    /// Returns from `Inbox::wait_ids`.
    wakeups: u64,
    /// Of those, returns that reported nothing although the timeout had not passed.
    empty: u64,
}

impl WakeStats {
    fn wait(&mut self, inbox: &Inbox, slice: Duration, notified: &mut u64) -> Wake {
        let t0 = Instant::now();
        let w = inbox.wait_ids(slice, notified);
        self.wakeups += 1;
        if w == Wake::Timeout && t0.elapsed() < slice {
            self.empty += 1;
        }
        w
    }
}

/// The world's relay publishers of the `Info` and the `State` slices.
type Batches = (Publisher<Ipc, [Info], ()>, Publisher<Ipc, [State], ()>);

/// The floor world's side of the estimator's and the recorder's traffic (`crate::floor_side`):
/// telemetry out, tracks and progress in, and the flow channel to wait on.
struct Side {
    telemetry: Publisher<Ipc, [TelemetryRow], ()>,
    track: Subscriber<Ipc, Track, ()>,
    progress: Subscriber<Ipc, Progress, ()>,
    flow: Inbox,
    wake_recorder: Waker,
    rows: Vec<TelemetryRow>,
    estimator_step: Option<u64>,
    recorder_step: Option<u64>,
}

/// The floor's telemetry row of agent `agent` at step k: alive, every value zero.
fn blank_row(k: u64, agent: u32) -> TelemetryRow {
    TelemetryRow {
        step: k,
        t: k as f64,
        agent,
        alive: 1,
        pose: [0.0; 3],
        u: [0.0; 2],
        target: [0.0; 4],
        est: [0.0; 4],
        cov: [[0.0; 4]; 4],
        m: [[0.0; 2]; 2],
        phase: 0.0,
        flags: 0,
        rejected: 0,
        fused: 0,
        _pad: 0,
    }
}

impl Side {
    /// One telemetry slice of N rows for step k (zeros: the floor has no state to report).
    fn publish(&mut self, k: u64) -> Result<()> {
        for (i, r) in self.rows.iter_mut().enumerate() {
            *r = blank_row(k, i as u32);
        }
        self.telemetry
            .loan_slice_uninit(self.rows.len())
            .map_err(ipc("telemetry loan"))?
            .write_from_slice(&self.rows)
            .send()
            .map_err(ipc("telemetry send"))?;
        Ok(())
    }

    fn drain(&mut self) {
        while let Ok(Some(t)) = self.track.receive() {
            self.estimator_step = self.estimator_step.max(Some(t.step));
        }
        while let Ok(Some(p)) = self.progress.receive() {
            self.recorder_step = self.recorder_step.max(Some(p.step));
        }
    }

    /// The world's flow control at the end of step k: the estimator's track less than
    /// `estimator_window` steps behind (0: caught up), the recorder's progress within its window
    /// (woken when it must hurry, as the world does), waiting on the flow channel.
    fn flow(&mut self, k: u64, estimator_window: u64, recorder_window: u64, deadline: Duration) -> Result<()> {
        let t0 = Instant::now();
        loop {
            self.drain();
            let estimator_ok = service::within_window(self.estimator_step, k, estimator_window);
            let recorder_ok = service::within_window(self.recorder_step, k, recorder_window);
            if estimator_ok && recorder_ok {
                return Ok(());
            }
            if !recorder_ok {
                self.wake_recorder.wake();
            }
            if t0.elapsed() > deadline {
                bail!(
                    "floor world: step {k}: estimator at {:?}, recorder at {:?} after {} ms",
                    self.estimator_step,
                    self.recorder_step,
                    deadline.as_millis()
                );
            }
            if self.flow.wait(Duration::from_millis(100)) == Wake::Terminate {
                bail!("floor world: terminated at step {k}");
            }
        }
    }
}

struct FloorWorld {
    n: usize,
    inbox: Inbox,
    wake_swarm: Waker,
    tick: Publisher<Ipc, Tick, ()>,
    obs: Vec<Publisher<Ipc, Obs, ()>>,
    info: Subscriber<Ipc, Info, ()>,
    state: Subscriber<Ipc, State, ()>,
    hello: Subscriber<Ipc, Hello, ()>,
    /// The relay publishers (`None` in the broadcast pattern).
    batches: Option<Batches>,
    /// The estimator's and recorder's traffic (`None` in the broadcast pattern).
    side: Option<Side>,
    infos: Vec<Info>,
    states: Vec<State>,
    deadline: Duration,
    stats: WakeStats,
    /// One-barrier pattern: the agents' listener keys, by id (empty otherwise), and the last
    /// step (no observation goes out after it).
    keys: Vec<ListenerKey>,
    last_step: u64,
    /// Agents woken alone (one barrier per step) and MEASURE ticks that woke the swarm.
    single_wakeups: u64,
    measure_fanouts: u64,
    /// Peer `Info`s the agents reported finding at FUSE (sum of `State::fused`).
    peer_infos_seen: u64,
    /// Peer `State`s of the previous step the agents reported finding (at MEASURE, or at FUSE
    /// with one barrier per step; sum of the floor's `State::phase`).
    peer_states_seen: u64,
}

impl FloorWorld {
    fn tick(&self, step: u64, kind: u32, contributors: u64) -> Result<()> {
        self.publish_tick(step, kind, contributors, true)
    }

    /// Publishes a tick, and wakes the swarm with it if `wake`.
    fn publish_tick(&self, step: u64, kind: u32, contributors: u64, wake: bool) -> Result<()> {
        let t = Tick {
            step,
            t: step as f64,
            kind,
            n_agents: self.n as u32,
            alive_mask: all_mask(self.n),
            contributor_mask: contributors,
            sender: msg::WORLD_ID,
            reason: 0,
        };
        self.tick.send_copy(t).map_err(ipc("tick send"))?;
        if wake {
            self.wake_swarm.wake();
        }
        Ok(())
    }

    /// Agent `i`'s observation of step `k` (the floor's constant one).
    fn send_obs(&self, k: u64, i: usize) -> Result<()> {
        let m = Obs {
            step: k,
            agent: i as u32,
            flags: msg::obs_flags::RANGE | msg::obs_flags::BEARING,
            pose: [0.0; 3],
            range: 300.0,
            bearing: 0.0,
        };
        self.obs[i].send_copy(m).map_err(ipc("obs send"))?;
        Ok(())
    }

    fn startup(&mut self, limit: Duration) -> Result<()> {
        let t0 = Instant::now();
        let want = all_mask(self.n);
        let mut seen = 0u64;
        let mut side_seen = 0u8;
        loop {
            while let Ok(Some(h)) = self.hello.receive() {
                if h.role == role::AGENT && (h.sender as usize) < self.n {
                    seen |= 1 << h.sender;
                }
                side_seen |= match h.role {
                    role::ESTIMATOR => 1,
                    role::RECORDER => 2,
                    _ => 0,
                };
            }
            if seen == want && (self.side.is_none() || side_seen == 3) {
                // Every agent has its subscribers: connect now, so the first samples are not lost
                // to lazy connection set-up (as the real world does).
                let _ = self.tick.update_connections();
                for o in &self.obs {
                    let _ = o.update_connections();
                }
                if let Some(side) = &self.side {
                    let _ = side.telemetry.update_connections();
                }
                return Ok(());
            }
            if t0.elapsed() > limit {
                bail!(
                    "floor world: {} of {} agents{} said hello within {} ms",
                    seen.count_ones(),
                    self.n,
                    match (self.side.is_some(), side_seen) {
                        (false, _) | (true, 3) => "",
                        (true, 1) => ", not the recorder,",
                        (true, 2) => ", not the estimator,",
                        _ => ", neither estimator nor recorder,",
                    },
                    limit.as_millis()
                );
            }
            let mut ignored = 0;
            if self.inbox.wait_ids(Duration::from_millis(100), &mut ignored) == Wake::Terminate {
                bail!("floor world: terminated during start-up");
            }
        }
    }

    /// Republishes the collected `Info`s (or `State`s) as one slice, in sender order, before the
    /// tick that makes the agents read it (as the real world does).
    fn relay(&mut self, states: bool) -> Result<()> {
        let Some((info_pub, state_pub)) = &self.batches else {
            return Ok(());
        };
        if states {
            self.states.sort_by_key(|m| m.sender);
            let s = state_pub
                .loan_slice_uninit(self.states.len())
                .map_err(ipc("state batch loan"))?;
            s.write_from_slice(&self.states)
                .send()
                .map_err(ipc("state batch send"))?;
        } else {
            self.infos.sort_by_key(|m| m.sender);
            let s = info_pub
                .loan_slice_uninit(self.infos.len())
                .map_err(ipc("info batch loan"))?;
            s.write_from_slice(&self.infos).send().map_err(ipc("info batch send"))?;
        }
        Ok(())
    }

    /// Waits until every agent's answer for step `k` is here (and, in the broadcast pattern,
    /// its notification arrived).
    fn collect(&mut self, k: u64, states: bool) -> Result<u64> {
        let want = all_mask(self.n);
        let mut seen = 0u64;
        let mut notified = 0u64;
        let t0 = Instant::now();
        loop {
            if states {
                while let Ok(Some(m)) = self.state.receive() {
                    if m.step == k && (m.sender as usize) < self.n && seen & (1 << m.sender) == 0 {
                        seen |= 1 << m.sender;
                        self.peer_infos_seen += u64::from(m.fused);
                        self.peer_states_seen += m.phase as u64;
                        self.states.push(*m);
                        if !self.keys.is_empty() && k < self.last_step {
                            let i = m.sender as usize;
                            self.send_obs(k + 1, i)?;
                            if !self.wake_swarm.wake_one(&self.keys[i]) {
                                bail!("floor world: step {k}: agent {i}'s listener is gone");
                            }
                            self.single_wakeups += 1;
                        }
                    }
                }
            } else {
                while let Ok(Some(m)) = self.info.receive() {
                    if m.step == k && (m.sender as usize) < self.n && seen & (1 << m.sender) == 0 {
                        seen |= 1 << m.sender;
                        self.infos.push(*m);
                    }
                }
            }
            // The relay needs only the samples (the world itself relays them); the broadcast
            // pattern also needs each sender's notification (its sample is then in every queue).
            let done = if self.batches.is_some() { seen } else { seen & notified };
            if done & want == want {
                return Ok(seen);
            }
            let elapsed = t0.elapsed();
            if elapsed >= self.deadline {
                bail!(
                    "floor world: step {k}: no {} from agents {:#x} within {} ms",
                    if states { "state" } else { "info" },
                    want & !done,
                    self.deadline.as_millis()
                );
            }
            let slice = (self.deadline - elapsed).min(Duration::from_millis(100));
            if self.stats.wait(&self.inbox, slice, &mut notified) == Wake::Terminate {
                bail!("floor world: terminated at step {k}");
            }
        }
    }
}

/// Runs the IPC floor's world: waits for every floor agent's hello, runs steps `0..=K` of the
/// lockstep pattern, sends STOP. Returns the process exit code.
///
/// # Errors
/// iceoryx2 failures, a start-up or step deadline passed, an unwritable timing file.
pub fn floor_world(a: &FloorWorldArgs) -> Result<i32> {
    check_agents(a.agents)?;
    let run = RunId::new(&a.run)?;
    let n = a.agents;
    let node = service::create_node(&run, "world")?;
    let boot = Qos::for_swarm(msg::MAX_AGENTS);
    let qos = Qos::for_swarm(n);
    let inbox = Inbox::new(&node, &run, names::EV_WORLD, boot.slots, &boot)?;
    let wake_swarm = Waker::new(&node, &run, names::EV_SWARM, boot.slots, &boot)?;
    let tick = open_pubsub::<Tick>(&node, &run, names::TICK, spec::tick(&qos), &qos)?
        .publisher_builder()
        .create()
        .map_err(ipc("tick publisher"))?;
    let mut obs = Vec::with_capacity(n);
    for i in 0..if a.pattern.sends_obs() { n as u32 } else { 0 } {
        let svc = open_pubsub::<Obs>(&node, &run, &names::obs(i), spec::obs(&qos), &qos)?;
        obs.push(svc.publisher_builder().create().map_err(ipc("obs publisher"))?);
    }
    let broadcast = a.pattern == Pattern::Broadcast;
    let info = open_pubsub::<Info>(&node, &run, names::INFO, peer_spec(&qos, broadcast), &qos)?
        .subscriber_builder()
        .create()
        .map_err(ipc("info subscriber"))?;
    let state = open_pubsub::<State>(&node, &run, names::STATE, peer_spec(&qos, broadcast), &qos)?
        .subscriber_builder()
        .create()
        .map_err(ipc("state subscriber"))?;
    let hello = open_pubsub::<Hello>(&node, &run, names::HELLO, spec::hello(&qos), &qos)?
        .subscriber_builder()
        .create()
        .map_err(ipc("hello subscriber"))?;
    let batches = if !a.pattern.relayed() {
        None
    } else {
        let ip = open_pubsub_slice::<Info>(&node, &run, names::INFO_RELAY, spec::relay(&qos), &qos)?
            .publisher_builder()
            .initial_max_slice_len(qos.relay_capacity())
            .create()
            .map_err(ipc("info relay publisher"))?;
        let sp = open_pubsub_slice::<State>(&node, &run, names::STATE_RELAY, spec::relay(&qos), &qos)?
            .publisher_builder()
            .initial_max_slice_len(qos.relay_capacity())
            .create()
            .map_err(ipc("state relay publisher"))?;
        Some((ip, sp))
    };
    let side = if !a.pattern.relayed() {
        None
    } else {
        Some(Side {
            telemetry: open_pubsub_slice::<TelemetryRow>(&node, &run, names::TELEMETRY, spec::telemetry(&qos), &qos)?
                .publisher_builder()
                .initial_max_slice_len(n)
                .create()
                .map_err(ipc("telemetry publisher"))?,
            track: open_pubsub::<Track>(&node, &run, names::TRACK, spec::track(&qos), &qos)?
                .subscriber_builder()
                .create()
                .map_err(ipc("track subscriber"))?,
            progress: open_pubsub::<Progress>(&node, &run, names::PROGRESS, spec::progress(&qos), &qos)?
                .subscriber_builder()
                .create()
                .map_err(ipc("progress subscriber"))?,
            flow: Inbox::new(&node, &run, names::EV_FLOW, boot.slots, &boot)?,
            wake_recorder: Waker::new(&node, &run, names::EV_RECORDER, boot.slots, &boot)?,
            rows: vec![blank_row(0, 0); n],
            estimator_step: None,
            recorder_step: None,
        })
    };
    let mut w = FloorWorld {
        n,
        inbox,
        wake_swarm,
        tick,
        obs,
        info,
        state,
        hello,
        batches,
        side,
        infos: Vec::with_capacity(n),
        states: Vec::with_capacity(n),
        deadline: Duration::from_millis(a.deadline_ms),
        stats: WakeStats::default(),
        keys: Vec::new(),
        last_step: a.steps,
        single_wakeups: 0,
        measure_fanouts: 0,
        peer_infos_seen: 0,
        peer_states_seen: 0,
    };
    w.startup(Duration::from_millis(a.startup_ms))?;
    if a.pattern.one_barrier() {
        // Every floor agent said hello, so its named listener exists.
        let keys = w.wake_swarm.agent_keys(n);
        if let Some(i) = keys.iter().position(Option::is_none) {
            bail!(
                "floor world: no listener named {} on the swarm's wake-up service",
                service::agent_listener_name(i as u32)
            );
        }
        w.keys = keys.into_iter().flatten().collect();
    }
    let mut step_ns = Vec::with_capacity(a.steps as usize + 1);
    for k in 0..=a.steps {
        let t0 = Instant::now();
        if a.pattern == Pattern::Barrier {
            // One tick wakes the swarm; every agent answers and wakes the world.
            w.states.clear();
            w.tick(k, tick_kind::FUSE, all_mask(n))?;
            w.collect(k, true)?;
            let wall_ns = t0.elapsed().as_nanos() as u64;
            step_ns.push(StepTiming {
                wall_ns,
                measure_ns: 0,
                fuse_ns: wall_ns,
            });
            continue;
        }
        // One barrier: from step 1 on, every observation went out with its agent's state.
        let sent_ahead = a.pattern.one_barrier() && k > 0;
        if !sent_ahead && a.pattern.sends_obs() {
            for i in 0..n {
                w.send_obs(k, i)?;
            }
        }
        // Relay: the states of step k-1 go out with the MEASURE tick of k.
        w.relay(true)?;
        w.states.clear();
        let measure_t0 = Instant::now();
        w.infos.clear();
        let contributors = if a.pattern == Pattern::OneWake {
            // No MEASURE half: the world's slice of every robot's raw observation (an `Info`
            // each, as large) goes out with the FUSE tick.
            w.infos.extend((0..n as u32).map(|i| blank_info(k, i)));
            all_mask(n)
        } else {
            w.publish_tick(k, tick_kind::MEASURE, 0, !sent_ahead)?;
            w.measure_fanouts += u64::from(!sent_ahead);
            w.collect(k, false)?
        };
        let measure_ns = measure_t0.elapsed().as_nanos() as u64;
        w.relay(false)?;
        let fuse_t0 = Instant::now();
        w.tick(k, tick_kind::FUSE, contributors)?;
        w.collect(k, true)?;
        let fuse_ns = fuse_t0.elapsed().as_nanos() as u64;
        if let Some(side) = &mut w.side {
            side.publish(k)?;
        }
        // The world's flow control, inside the timed step as there: the estimator within 3
        // steps, the recorder within its window and woken every few steps.
        if let Some(side) = &mut w.side {
            side.flow(k, 3, qos.recorder_window as u64, w.deadline)?;
            if k.is_multiple_of(qos.recorder_wake_every() as u64) {
                side.wake_recorder.wake();
            }
        }
        step_ns.push(StepTiming {
            wall_ns: t0.elapsed().as_nanos() as u64,
            measure_ns,
            fuse_ns,
        });
    }
    if let Some(side) = &mut w.side {
        side.flow(a.steps, 0, qos.recorder_window as u64, w.deadline)?;
    }
    w.tick(a.steps, tick_kind::STOP, 0)?;
    if let Some(side) = &mut w.side {
        // As the world: the recorder confirms the last rows before our ports go away.
        side.wake_recorder.wake();
        side.flow(a.steps, 0, 0, w.deadline)?;
    }
    if let Some(p) = &a.timing_out {
        let steps = a.steps + 1;
        let counters = serde_json::json!({
            "mode": a.pattern.mode_name(),
            "agents": n,
            "steps": steps,
            "world_wakeups": w.stats.wakeups,
            "world_empty_wakeups": w.stats.empty,
            "single_wakeups": w.single_wakeups,
            "measure_fanouts": w.measure_fanouts,
            "peer_infos_seen": w.peer_infos_seen,
            "peer_states_seen": w.peer_states_seen,
            "peer_states_expected": a.steps * (n as u64) * (n as u64 - 1),
            "peer_infos_expected": steps * (n as u64) * (n as u64 - 1),
        });
        write_timing(p, &step_ns, &counters)?;
    }
    Ok(Exit::Ok.code())
}

/// How a floor agent receives one kind of peer message.
enum PeerFeed<T: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + 'static> {
    /// One subscriber with a connection to every peer's publisher (the broadcast pattern).
    Direct(Subscriber<Ipc, T, ()>),
    /// The world's relay: one slice per half-step.
    Relayed(Subscriber<Ipc, [T], ()>),
}

impl<T: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + 'static> PeerFeed<T> {
    /// Reads everything pending, as a consumer reads it (not just dropped), and counts the
    /// messages `ok` accepts.
    fn count(&self, ok: impl Fn(&T) -> bool) -> u32 {
        let mut n = 0;
        match self {
            PeerFeed::Direct(s) => {
                while let Ok(Some(m)) = s.receive() {
                    n += u32::from(ok(&m));
                }
            }
            PeerFeed::Relayed(s) => n = count_relayed(s, ok),
        }
        n
    }
}

/// Reads every pending slice of a relay as a consumer does and counts the messages `ok`
/// accepts (the floor's stand-in for validating them).
pub(crate) fn count_relayed<T: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend>(
    s: &Subscriber<Ipc, [T], ()>,
    ok: impl Fn(&T) -> bool,
) -> u32 {
    let mut n = 0;
    while let Ok(Some(batch)) = s.receive() {
        n += batch.payload().iter().filter(|m| ok(m)).count() as u32;
    }
    n
}

/// Says hello as `role` and wakes the world, as the real roles do until the first tick.
pub(crate) fn announce(p: &Publisher<Ipc, Hello, ()>, wake_world: &Waker, role: u32, sender: u32) {
    let _ = p.send_copy(Hello {
        role,
        sender,
        pid: std::process::id(),
        flags: 0,
        last_step: u64::MAX,
    });
    wake_world.wake();
}

/// Runs one IPC floor agent until the floor world's STOP. Returns the process exit code.
///
/// # Errors
/// iceoryx2 failures.
pub fn floor_agent(a: &FloorAgentArgs) -> Result<i32> {
    check_agents(a.agents)?;
    let run = RunId::new(&a.run)?;
    let id = a.id;
    if id as usize >= a.agents {
        bail!("--id {id}: the floor has {} agents", a.agents);
    }
    let node = service::create_node(&run, &format!("agent-{id}"))?;
    let boot = Qos::for_swarm(msg::MAX_AGENTS);
    let qos = Qos::for_swarm(a.agents);
    if a.pattern == Pattern::Barrier {
        return barrier_agent(&node, &run, id, &qos, a.wait_ms);
    }
    let broadcast = a.pattern == Pattern::Broadcast;
    // The same ports in the same order as the real agent (`agents::shell`).
    let inbox = if a.pattern.one_barrier() {
        // The world wakes this agent alone when its observation is out.
        Inbox::named(
            &node,
            &run,
            names::EV_SWARM,
            &service::agent_listener_name(id),
            boot.slots,
            &boot,
        )?
    } else {
        Inbox::new(&node, &run, names::EV_SWARM, boot.slots, &boot)?
    };
    let tick = open_pubsub::<Tick>(&node, &run, names::TICK, spec::tick(&qos), &qos)?
        .subscriber_builder()
        .create()
        .map_err(ipc("tick subscriber"))?;
    let info_svc = open_pubsub::<Info>(&node, &run, names::INFO, peer_spec(&qos, broadcast), &qos)?;
    let state_svc = open_pubsub::<State>(&node, &run, names::STATE, peer_spec(&qos, broadcast), &qos)?;
    // Relay: every agent subscribes to the world's two relays only; broadcast: to every peer.
    let (infos, states) = if broadcast {
        (
            PeerFeed::Direct(info_svc.subscriber_builder().create().map_err(ipc("info subscriber"))?),
            PeerFeed::Direct(
                state_svc
                    .subscriber_builder()
                    .create()
                    .map_err(ipc("state subscriber"))?,
            ),
        )
    } else {
        let ib = open_pubsub_slice::<Info>(&node, &run, names::INFO_RELAY, spec::relay(&qos), &qos)?;
        let sb = open_pubsub_slice::<State>(&node, &run, names::STATE_RELAY, spec::relay(&qos), &qos)?;
        (
            PeerFeed::Relayed(ib.subscriber_builder().create().map_err(ipc("info relay subscriber"))?),
            PeerFeed::Relayed(
                sb.subscriber_builder()
                    .create()
                    .map_err(ipc("state relay subscriber"))?,
            ),
        )
    };
    let hello = open_pubsub::<Hello>(&node, &run, names::HELLO, spec::hello(&qos), &qos)?
        .publisher_builder()
        .create()
        .map_err(ipc("hello publisher"))?;
    let wake_world = Waker::new(&node, &run, names::EV_WORLD, boot.slots, &boot)?;
    let obs_sub = open_pubsub::<Obs>(&node, &run, &names::obs(id), spec::obs(&qos), &qos)?
        .subscriber_builder()
        .create()
        .map_err(ipc("obs subscriber"))?;
    let state_pub = state_svc.publisher_builder().create().map_err(ipc("state publisher"))?;
    let info_pub = info_svc.publisher_builder().create().map_err(ipc("info publisher"))?;
    let say_hello = || announce(&hello, &wake_world, role::AGENT, id);
    say_hello();
    let me = 1u64 << id;
    let mut started = false;
    let mut last_tick = Instant::now();
    let idle = Duration::from_millis(a.wait_ms);
    let mut ticks: Vec<Tick> = Vec::with_capacity(8);
    let mut states_seen = 0u32;
    // Peers' states of the step before `k` (sender, step and the phase an agent uses every
    // step), as the agent reads them.
    let count_states =
        |k: u64| states.count(|m| m.step + 1 == k && m.sender != id && m.sender < 64 && m.phase.is_finite());
    // The agent's MEASURE half without math: its information for step k, and the world woken.
    let send_info = |k: u64| -> Result<()> {
        info_pub.send_copy(blank_info(k, id)).map_err(ipc("info send"))?;
        wake_world.wake_as(id);
        Ok(())
    };
    // One barrier: the newest step measured, on its observation's arrival.
    let mut measured: Option<u64> = None;
    loop {
        ticks.clear();
        while let Ok(Some(t)) = tick.receive() {
            ticks.push(*t);
        }
        let mut observed = false;
        if a.pattern.one_barrier() {
            let mut newest: Option<u64> = None;
            while let Ok(Some(o)) = obs_sub.receive() {
                newest = newest.max(Some(o.step));
            }
            if let Some(k) = newest
                && measured < Some(k)
            {
                measured = Some(k);
                observed = true;
                let mark = profile::now();
                send_info(k)?;
                profile::add(Part::SendInfo, mark);
            }
        }
        if ticks.is_empty() {
            if observed {
                last_tick = Instant::now();
                continue;
            }
            if let Some(code) = await_tick(&inbox, id, started, last_tick, idle, say_hello) {
                return Ok(code);
            }
            continue;
        }
        last_tick = Instant::now();
        started = true;
        for t in &ticks {
            let k = t.step;
            match t.kind {
                tick_kind::STOP => {
                    profile::report(&format!("floor agent:{id}"), k + 1);
                    return Ok(Exit::Ok.code());
                }
                // One barrier: the observation, not the tick, starts the MEASURE half.
                tick_kind::MEASURE if a.pattern.one_barrier() => {}
                tick_kind::MEASURE if t.alive_mask & me != 0 => {
                    // Peers' states of the previous step, then the own observation, as the agent.
                    let mark = profile::now();
                    states_seen = count_states(k);
                    let mark = profile::add(Part::StateRelay, mark);
                    while let Ok(Some(_)) = obs_sub.receive() {}
                    let mark = profile::add(Part::Measure, mark);
                    send_info(k)?;
                    profile::add(Part::SendInfo, mark);
                }
                tick_kind::FUSE if t.alive_mask & me != 0 => {
                    let mark = profile::now();
                    let mark = if a.pattern.states_at_fuse() {
                        // The peers' previous states were relayed before this tick, after the
                        // observation that started our MEASURE half.
                        states_seen = count_states(k);
                        profile::add(Part::StateRelay, mark)
                    } else {
                        mark
                    };
                    // Peers' information of step k that the FUSE tick lists.
                    let listed = t.contributor_mask;
                    let fused = infos
                        .count(|m| m.step == k && m.sender != id && m.sender < 64 && listed & (1 << m.sender) != 0);
                    // The floor's own bookkeeping in the phase: the peer states of the previous
                    // step it found.
                    let s = blank_state(k, id, f64::from(states_seen), fused);
                    let mark = profile::add(Part::InfoRelay, mark);
                    state_pub.send_copy(s).map_err(ipc("state send"))?;
                    wake_world.wake_as(id);
                    profile::add(Part::SendState, mark);
                }
                _ => {}
            }
        }
    }
}

/// One agent of the bare barrier ([`Pattern::Barrier`]): at every tick it answers with one
/// `State` on the uplink and wakes the world with its own event id, until STOP. Returns the
/// process exit code.
///
/// # Errors
/// iceoryx2 failures.
fn barrier_agent(node: &Node<Ipc>, run: &RunId, id: u32, qos: &Qos, wait_ms: u64) -> Result<i32> {
    let boot = Qos::for_swarm(msg::MAX_AGENTS);
    let inbox = Inbox::new(node, run, names::EV_SWARM, boot.slots, &boot)?;
    let tick = open_pubsub::<Tick>(node, run, names::TICK, spec::tick(qos), qos)?
        .subscriber_builder()
        .create()
        .map_err(ipc("tick subscriber"))?;
    let hello = open_pubsub::<Hello>(node, run, names::HELLO, spec::hello(qos), qos)?
        .publisher_builder()
        .create()
        .map_err(ipc("hello publisher"))?;
    let wake_world = Waker::new(node, run, names::EV_WORLD, boot.slots, &boot)?;
    let answer = open_pubsub::<State>(node, run, names::STATE, peer_spec(qos, false), qos)?
        .publisher_builder()
        .create()
        .map_err(ipc("state publisher"))?;
    announce(&hello, &wake_world, role::AGENT, id);
    let mut started = false;
    let mut last_tick = Instant::now();
    let idle = Duration::from_millis(wait_ms);
    loop {
        let mut ticked = false;
        while let Ok(Some(t)) = tick.receive() {
            ticked = true;
            match t.kind {
                tick_kind::STOP => return Ok(Exit::Ok.code()),
                tick_kind::FUSE => {
                    answer
                        .send_copy(blank_state(t.step, id, 0.0, 0))
                        .map_err(ipc("state send"))?;
                    wake_world.wake_as(id);
                }
                _ => {}
            }
        }
        if ticked {
            started = true;
            last_tick = Instant::now();
            continue;
        }
        if let Some(code) = await_tick(&inbox, id, started, last_tick, idle, || {
            announce(&hello, &wake_world, role::AGENT, id)
        }) {
            return Ok(code);
        }
    }
}

/// One wait of a floor agent for its next tick: until a wake-up, or the `idle` limit once
/// started (100 ms slices before, each followed by `say_hello`, as the real agent says hello
/// until its first tick). Returns the exit code when the agent must stop: terminated, or no
/// tick for `idle` since `last_tick`.
fn await_tick(
    inbox: &Inbox,
    id: u32,
    started: bool,
    last_tick: Instant,
    idle: Duration,
    say_hello: impl Fn(),
) -> Option<i32> {
    let slice = if started { idle } else { Duration::from_millis(100) };
    let mut ignored = 0;
    match inbox.wait_ids(slice, &mut ignored) {
        Wake::Terminate => return Some(Exit::Interrupted.code()),
        Wake::Timeout | Wake::PeerDied if !started => say_hello(),
        _ => {}
    }
    if last_tick.elapsed() > idle {
        eprintln!("floor agent {id}: no tick for {} ms; exiting", idle.as_millis());
        return Some(EXIT_DEADLINE);
    }
    None
}

/// The floor's `Info` of agent `sender` at step k (a unit information, a constant measurement).
fn blank_info(k: u64, sender: u32) -> Info {
    Info {
        step: k,
        sender,
        valid: 1,
        i: [0.0; 2],
        info: [[1.0, 0.0], [0.0, 1.0]],
        origin: [0.0; 2],
        z: [300.0, 0.0],
        zflags: msg::obs_flags::RANGE | msg::obs_flags::BEARING,
        _pad: 0,
    }
}

/// The floor's `State` of agent `sender` at step k: no command, track or ellipse; `phase` and
/// `fused` carry what the floor agent counted.
fn blank_state(k: u64, sender: u32, phase: f64, fused: u32) -> State {
    State {
        step: k,
        sender,
        flags: 0,
        u1: 0.0,
        u2: 0.0,
        phase,
        m: [[0.0; 2]; 2],
        mean: [0.0; 4],
        cov: [[0.0; 4]; 4],
        rejected: 0,
        fused,
    }
}

/// Contributions and raw measurements of accepted messages, in sender order.
fn split(accepted: &[Accepted]) -> (Vec<Contribution>, Vec<(Vector2<f64>, Measurement)>) {
    accepted.iter().map(|a| (a.contribution, (a.origin, a.z))).unzip()
}

/// The scenario the compute floor runs: as `standoff run --agents N --duration K*ts` would.
///
/// # Errors
/// One line per scenario problem.
pub fn floor_scenario(scenario: Option<&str>, seed: Option<u64>, agents: usize, steps: u64) -> Result<Scenario> {
    let base = crate::cli::ScenarioArgs {
        scenario: scenario.map(str::to_owned),
        seed,
        ..Default::default()
    };
    let s = crate::run::load_scenario(&base).map_err(|lines| anyhow!("{}", lines.join("; ")))?;
    let args = crate::cli::ScenarioArgs {
        scenario: scenario.map(str::to_owned),
        seed,
        agents: Some(agents),
        duration: Some(steps as f64 * s.ts),
        ..Default::default()
    };
    crate::run::load_scenario(&args).map_err(|lines| anyhow!("{}", lines.join("; ")))
}

/// Per-step work of the compute floor; see the module documentation. Returns the wall time of
/// every step `0..=K`, split as the world splits it: MEASURE half (observations, peer states,
/// prediction, own information), FUSE half (validation, fusion, decisions), the rest (the
/// world's integration).
///
/// # Errors
/// An agent that does not exist in the scenario, or a filter configuration that cannot be built.
pub fn compute_steps(s: &Scenario, steps: u64) -> Result<Vec<StepTiming>> {
    let n = s.agents.len();
    let n32 = n as u32;
    let fcfg = config::filter_config(s).map_err(|e| anyhow!("filter configuration: {e}"))?;
    let mut agents = Vec::with_capacity(n);
    for i in 0..n32 {
        let p = config::agent_params(s, i).ok_or_else(|| anyhow!("agent {i} is not in the scenario"))?;
        agents.push(Agent::new(p, TrackFilter::new(fcfg)));
    }
    let mut estimator = TrackFilter::new(fcfg);
    let mut est_peers = PeerBook::new();
    let mut tracks: Vec<PeerTrack> = Vec::with_capacity(n);
    let mut world = World::new(s);
    let mask = all_mask(n);
    let mut states: Vec<Option<State>> = vec![None; n];
    let mut infos: Vec<Info> = Vec::with_capacity(n);
    let mut own: Vec<Option<Accepted>> = vec![None; n];
    let mut step_ns = Vec::with_capacity(steps as usize + 1);
    for k in 0..=steps {
        let t0 = Instant::now();
        let z = world.observe();
        // MEASURE: each agent takes its peers' states of k-1, predicts, measures.
        infos.clear();
        for (i, agent) in agents.iter_mut().enumerate() {
            let with_tracks = agent.filter().wants_peer_tracks(k);
            for st in states.iter().flatten().filter(|st| st.sender as usize != i) {
                if let Ok(p) = inbox::accept_state(st, k, n32, with_tracks) {
                    agent.observe_peer(p);
                }
            }
            let r = world.robots()[i];
            let pose = Pose {
                x: r.x,
                y: r.y,
                psi: r.psi,
            };
            let c = agent.measure(k, pose, &z[i]).ok().and_then(|(_, c)| c);
            own[i] = c.map(|contribution| Accepted {
                contribution,
                origin: pose.position(),
                z: z[i],
            });
            infos.push(standoff_bridge::wire::info_message(k, i as u32, own[i]));
        }
        let with_tracks = estimator.wants_peer_tracks(k);
        for st in states.iter().flatten() {
            if let Ok(p) = inbox::accept_state(st, k, n32, with_tracks) {
                est_peers.observe(p);
            }
        }
        tracks.clear();
        if with_tracks {
            est_peers.tracks_into(&mut tracks, |_| {});
        }
        let _ = estimator.begin_step(k, &tracks);
        let measure_ns = t0.elapsed().as_nanos() as u64;
        let fuse_t0 = Instant::now();
        // FUSE: each agent validates its peers' information (in sender order), fuses, decides.
        for (i, agent) in agents.iter_mut().enumerate() {
            let mut seen = 1u64 << i;
            let mut accepted = Vec::with_capacity(n);
            for m in &infos {
                if m.sender as usize == i {
                    accepted.extend(own[i]);
                } else if let Ok(Some(a)) = inbox::accept_info(m, k, n32, &mut seen) {
                    accepted.push(a);
                }
            }
            let (parts, raw) = split(&accepted);
            let d = agent.decide(k, mask, &parts, &raw, false);
            world.set_command(i, d.answer.u1, d.answer.u2);
            states[i] = Some(d.to_wire(k, i as u32, 0));
        }
        let mut seen = 0u64;
        let accepted: Vec<Accepted> = infos
            .iter()
            .filter_map(|m| inbox::accept_info(m, k, n32, &mut seen).ok().flatten())
            .collect();
        let (parts, raw) = split(&accepted);
        let _ = estimator.fuse(k, &parts, &raw, false);
        let fuse_ns = fuse_t0.elapsed().as_nanos() as u64;
        if k < steps {
            world.advance();
        }
        step_ns.push(StepTiming {
            wall_ns: t0.elapsed().as_nanos() as u64,
            measure_ns,
            fuse_ns,
        });
    }
    Ok(step_ns)
}

/// Reads this process's CPU time (ns, `/proc/self/schedstat`) and peak RSS (kB, `VmHWM`).
fn own_cpu_and_hwm() -> (Option<u64>, Option<u64>) {
    let cpu = std::fs::read_to_string("/proc/self/schedstat")
        .ok()
        .and_then(|t| t.split_whitespace().next().and_then(|v| v.parse().ok()));
    let hwm = std::fs::read_to_string("/proc/self/status").ok().and_then(|t| {
        t.lines()
            .find(|l| l.starts_with("VmHWM:"))
            .and_then(|l| l.split_whitespace().nth(1).and_then(|v| v.parse().ok()))
    });
    (cpu, hwm)
}

/// Runs the compute floor (`standoff floor-compute`). Returns the process exit code.
///
/// # Errors
/// Scenario problems and an unwritable timing file.
pub fn floor_compute(a: &FloorComputeArgs) -> Result<i32> {
    check_agents(a.agents)?;
    let s = floor_scenario(a.scenario.as_deref(), a.seed, a.agents, a.steps)?;
    let (cpu0, _) = own_cpu_and_hwm();
    let step_ns = compute_steps(&s, a.steps)?;
    let (cpu1, hwm) = own_cpu_and_hwm();
    if let Some(p) = &a.timing_out {
        let counters = serde_json::json!({
            "mode": "compute_floor",
            "agents": a.agents,
            "steps": step_ns.len(),
            "cpu_ns": cpu0.zip(cpu1).map(|(a, b)| b.saturating_sub(a)),
            "rss_peak_kb": hwm,
        });
        write_timing(p, &step_ns, &counters)?;
    }
    Ok(Exit::Ok.code())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn masks_cover_every_agent() {
        assert_eq!(all_mask(1), 1);
        assert_eq!(all_mask(4), 0b1111);
        assert_eq!(all_mask(64), u64::MAX);
    }

    #[test]
    fn compute_floor_runs_the_paper_scenario_for_four_agents() {
        let s = floor_scenario(None, None, 4, 20).unwrap();
        assert_eq!(s.agents.len(), 4);
        let t = compute_steps(&s, 20).unwrap();
        assert_eq!(t.len(), 21);
        assert!(
            t.iter()
                .all(|s| s.measure_ns > 0 && s.fuse_ns > 0 && s.wall_ns >= s.measure_ns + s.fuse_ns)
        );
    }
}
