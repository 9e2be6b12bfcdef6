//! The agent and estimator processes: thin loops that receive, sort, step and publish.
//!
//! Only this module touches iceoryx2 and the wall clock. Each wake-up drains every subscriber
//! (events coalesce), then acts on the world's ticks in order: MEASURE k → publish own
//! information; FUSE k → fuse the listed contributors' information, publish state (agent) or
//! track (estimator); STOP → exit. Wall time only bounds waits (to notice a dead world).
//!
//! An agent that answered step k - 1 and whose measurement of k reads no peer track measures
//! as soon as its observation of k arrives, which the world sends right after the agent's
//! `State` of k - 1 (the MEASURE tick then finds it done); it reads its peers' states of k - 1,
//! which only its phase law needs, at FUSE k. An agent that merges peer tracks measures at the
//! MEASURE tick, after the world's state relay. Both read the same messages as at the tick, so
//! the results do not depend on which path was taken (`docs/architecture.md`).

use std::time::{Duration, Instant};

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use standoff_core::estimation::Contribution;
use standoff_core::kinematics::Pose;
use standoff_core::nalgebra::Vector2;
use standoff_core::sensor::Measurement;
use standoff_protocol::msg::{self, Hello, Info, Obs, State, Tick, Track, obs_flags, role, tick_kind};
use standoff_protocol::scenario::Scenario;
use standoff_protocol::service::{
    self, Inbox, Ipc, Qos, RunId, ServiceError, Wake, Waker, names, open_pubsub, open_pubsub_slice, spec,
};

use crate::agent::{Agent, Decision};
use crate::config;
use crate::filter::TrackFilter;
use crate::inbox::{self, Accepted, PeerState, Reject, RejectCounts};
use crate::link::{Channel, LinkModel};
use crate::peers::PeerBook;
use crate::profile::{self, Part};

/// Exit codes of agent and estimator processes.
pub mod exit {
    /// The world said STOP.
    pub const OK: i32 = 0;
    /// Bad arguments.
    pub const USAGE: i32 = 2;
    /// iceoryx2 failure.
    pub const IPC: i32 = 3;
    /// No scenario/world within the wait limit, or the world vanished.
    pub const WORLD_LOST: i32 = 4;
    /// SIGINT/SIGTERM.
    pub const TERMINATED: i32 = 5;
}

/// Errors of the role shells.
#[derive(Debug, thiserror::Error)]
pub enum ShellError {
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
    /// The scenario is unusable.
    #[error("scenario: {0}")]
    Scenario(String),
}

/// How many steps beyond the newest tick a relayed message may be kept for later (the world
/// keeps the estimator within 3 steps); a message further ahead cannot be genuine.
const AHEAD: u64 = 8;

/// Rejection counters and their rate-limited log.
struct Rejections {
    id: u32,
    counts: RejectCounts,
    logged: u32,
}

impl Rejections {
    fn reject(&mut self, who: u32, what: &str, r: Reject) {
        self.counts.add(r);
        // Log the first few of each process, then stay quiet: a rogue peer must not flood stderr.
        if self.logged < 20 {
            self.logged += 1;
            eprintln!("node {}: rejected {what} from sender {who}: {}", self.id, r.name());
        }
    }
}

/// Reads a relay and hands every message to `one` in stable (step, sender) order.
///
/// `with_earlier` first puts what waited from earlier calls into `scratch` (they arrived first).
/// The usual case then costs no copy: nothing waited, and one relay slice, already sorted by
/// the world, arrived since the last call: its messages are handled in place, in shared
/// memory. Otherwise every message is copied after the earlier ones and the list is sorted
/// stably first.
fn drain_relay<T: Copy + std::fmt::Debug + ZeroCopySend, K: Ord>(
    sub: &Subscriber<Ipc, [T], ()>,
    scratch: &mut Vec<T>,
    key: impl Fn(&T) -> K,
    mut one: impl FnMut(&T),
    with_earlier: impl FnOnce(&mut Vec<T>),
) {
    debug_assert!(scratch.is_empty());
    let first = sub.receive().ok().flatten();
    let second = first.as_ref().and_then(|_| sub.receive().ok().flatten());
    with_earlier(scratch);
    let fast =
        second.is_none() && scratch.is_empty() && first.as_ref().is_none_or(|b| b.payload().is_sorted_by_key(&key));
    if fast {
        if let Some(b) = &first {
            b.payload().iter().for_each(&mut one);
        }
        return;
    }
    for b in first.iter().chain(second.iter()) {
        scratch.extend_from_slice(b.payload());
    }
    drop((first, second));
    while let Ok(Some(b)) = sub.receive() {
        scratch.extend_from_slice(b.payload());
    }
    if !scratch.is_sorted_by_key(&key) {
        scratch.sort_by_key(&key);
    }
    scratch.iter().for_each(&mut one);
    scratch.clear();
}

/// One FUSE step's look at the relayed `Info`s.
struct TakeInfo<'a> {
    k: u64,
    contributors: u64,
    own: Option<(u32, Option<Accepted>)>,
    /// The own contribution, until its place in sender order comes.
    own_waiting: Option<(u32, Accepted)>,
    horizon: u64,
    n: u32,
    id: u32,
    link: &'a LinkModel,
    seen: u64,
    contributions: &'a mut Vec<Contribution>,
    /// Filled only when the filter will read it ([`TrackFilter::wants_raw`]).
    raw: Option<&'a mut Vec<(Vector2<f64>, Measurement)>>,
    pending: &'a mut Vec<Info>,
    rej: &'a mut Rejections,
}

impl TakeInfo<'_> {
    /// Appends an accepted contribution. They come in sender order (the relay is sorted by
    /// (step, sender), duplicates are refused), so only the own one needs placing.
    fn push(&mut self, sender: u32, a: Accepted) {
        if let Some((me, own)) = self.own_waiting
            && me < sender
        {
            self.own_waiting = None;
            self.push(me, own);
        }
        self.contributions.push(a.contribution);
        if let Some(raw) = self.raw.as_deref_mut() {
            raw.push((a.origin, a.z));
        }
    }

    /// Appends the own contribution if no peer's came after it.
    fn finish(&mut self) {
        if let Some((me, own)) = self.own_waiting.take() {
            self.push(me, own);
        }
    }

    fn one(&mut self, m: &Info) {
        let k = self.k;
        if self.own.is_some_and(|(me, _)| m.sender == me && m.step == k) {
            return; // our own broadcast
        }
        if m.step > k {
            if m.step <= self.horizon {
                self.pending.push(*m);
            } else {
                self.rej.reject(m.sender, "info", Reject::Future);
            }
            return;
        }
        if m.step == k && m.sender < self.n && self.contributors & (1 << m.sender) == 0 {
            return; // the world did not list it (late): not fused by anyone
        }
        if m.sender < self.n && self.link.lost(m.sender, self.id, m.step, Channel::Info) {
            return;
        }
        match inbox::accept_info(m, k, self.n, &mut self.seen) {
            Ok(Some(a)) => self.push(m.sender, a),
            Ok(None) => {}
            Err(r) => self.rej.reject(m.sender, "info", r),
        }
    }
}

fn port<E: std::fmt::Debug>(what: &'static str) -> impl Fn(E) -> ShellError {
    move |e| ShellError::Port {
        what,
        reason: format!("{e:?}"),
    }
}

/// Reads the run's scenario from the world (history 1), waiting up to `wait`.
///
/// # Errors
/// [`ShellError`] when iceoryx2 fails or the blob is malformed.
pub fn fetch_scenario(
    node: &Node<Ipc>,
    run: &RunId,
    inbox: &Inbox,
    wait: Duration,
) -> Result<Option<Scenario>, ShellError> {
    let boot = Qos::for_swarm(msg::MAX_AGENTS);
    let svc = open_pubsub_slice::<u8>(node, run, names::SCENARIO, spec::scenario(&boot), &boot)?;
    let sub = svc
        .subscriber_builder()
        .history_request(1)
        .create()
        .map_err(port("scenario subscriber"))?;
    let t0 = Instant::now();
    loop {
        if let Ok(Some(s)) = sub.receive() {
            let sc = Scenario::from_blob(s.payload()).map_err(|e| ShellError::Scenario(e.to_string()))?;
            return Ok(Some(sc));
        }
        if t0.elapsed() > wait {
            return Ok(None);
        }
        if inbox.wait(Duration::from_millis(100)) == Wake::Terminate {
            return Ok(None);
        }
    }
}

struct Common {
    run: RunId,
    id: u32,
    n: u32,
    link: LinkModel,
    node: Node<Ipc>,
    inbox: Inbox,
    wake_world: Waker,
    tick: Subscriber<Ipc, Tick, ()>,
    /// The world's relay of every `Info` of a step (one slice per step).
    info: Subscriber<Ipc, [Info], ()>,
    /// The world's relay of every `State` of a step.
    state: Subscriber<Ipc, [State], ()>,
    hello: Publisher<Ipc, Hello, ()>,
    rej: Rejections,
    /// Relayed `Info`s not fused yet (their step has not come, or they are being sorted).
    pending_info: Vec<Info>,
    /// Relayed `State`s of steps not processed yet (an estimator that lags behind the world).
    pending_states: Vec<State>,
    /// Most messages of one kind kept pending: [`AHEAD`] steps of full relays.
    pending_cap: usize,
    // Scratch buffers, reused every step so the hot path does not allocate.
    info_earlier: Vec<Info>,
    state_earlier: Vec<State>,
    info_scratch: Vec<Info>,
    state_scratch: Vec<State>,
    contributions: Vec<Contribution>,
    raw: Vec<(Vector2<f64>, Measurement)>,
    notes: u64,
    /// Newest step of any tick received: peer messages beyond it cannot be genuine.
    latest_tick: u64,
}

impl Common {
    /// Opens the role's common ports; `listener` names its wake-up listener so that the world
    /// can wake it alone (agents: [`service::agent_listener_name`]).
    fn open(
        run: &RunId,
        name: &str,
        id: u32,
        listener: Option<&str>,
        wait: Duration,
    ) -> Result<Option<(Self, Scenario)>, ShellError> {
        let node = service::create_node(run, name)?;
        let boot = Qos::for_swarm(msg::MAX_AGENTS);
        let inbox = match listener {
            Some(port) => Inbox::named(&node, run, names::EV_SWARM, port, boot.slots, &boot)?,
            None => Inbox::new(&node, run, names::EV_SWARM, boot.slots, &boot)?,
        };
        let Some(s) = fetch_scenario(&node, run, &inbox, wait)? else {
            return Ok(None);
        };
        let qos = Qos::for_swarm(s.agents.len());
        let tick = open_pubsub::<Tick>(&node, run, names::TICK, spec::tick(&qos), &qos)?;
        let info = open_pubsub_slice::<Info>(&node, run, names::INFO_RELAY, spec::relay(&qos), &qos)?;
        let state = open_pubsub_slice::<State>(&node, run, names::STATE_RELAY, spec::relay(&qos), &qos)?;
        let hello = open_pubsub::<Hello>(&node, run, names::HELLO, spec::hello(&qos), &qos)?;
        let cap = qos.relay_capacity();
        let pending_cap = cap * (AHEAD as usize + 1);
        let c = Common {
            run: run.clone(),
            id,
            n: s.agents.len() as u32,
            link: LinkModel::new(&s),
            wake_world: Waker::new(&node, run, names::EV_WORLD, boot.slots, &boot)?,
            tick: tick
                .subscriber_builder()
                .buffer_size(service::TICKS_PER_ROLE)
                .create()
                .map_err(port("tick subscriber"))?,
            info: info
                .subscriber_builder()
                .create()
                .map_err(port("info relay subscriber"))?,
            state: state
                .subscriber_builder()
                .create()
                .map_err(port("state relay subscriber"))?,
            hello: hello.publisher_builder().create().map_err(port("hello publisher"))?,
            node,
            inbox,
            rej: Rejections {
                id,
                counts: RejectCounts::default(),
                logged: 0,
            },
            pending_info: Vec::with_capacity(pending_cap),
            pending_states: Vec::with_capacity(pending_cap),
            pending_cap,
            info_earlier: Vec::with_capacity(pending_cap),
            state_earlier: Vec::with_capacity(pending_cap),
            info_scratch: Vec::with_capacity(2 * pending_cap),
            state_scratch: Vec::with_capacity(2 * pending_cap),
            contributions: Vec::with_capacity(cap),
            raw: Vec::with_capacity(cap),
            notes: 0,
            latest_tick: 0,
        };
        Ok(Some((c, s)))
    }

    fn say_hello(&self, role_id: u32, last_step: Option<u64>) {
        let h = Hello {
            role: role_id,
            sender: self.id,
            pid: std::process::id(),
            flags: 0,
            last_step: last_step.unwrap_or(u64::MAX),
        };
        let _ = self.hello.send_copy(h);
        self.wake_world.wake();
    }

    /// Logs a per-step problem: the first 10, then every 100th, so a persistent fault cannot
    /// flood stderr.
    fn note(&mut self, text: std::fmt::Arguments<'_>) {
        self.notes += 1;
        if self.notes <= 10 || self.notes.is_multiple_of(100) {
            eprintln!("{text} [{} so far]", self.notes);
        }
    }

    fn reject(&mut self, who: u32, what: &str, r: Reject) {
        self.rej.reject(who, what, r);
    }

    /// Throws away the relayed information of steps this node does not take part in (it is
    /// excluded and asks to rejoin): nothing of it will be fused here.
    fn discard_info(&mut self) {
        while let Ok(Some(_)) = self.info.receive() {}
        self.pending_info.clear();
    }

    /// Accepted contributions of step k from the listed contributors, in sender id order, into
    /// `self.contributions` and, `with_raw`, `self.raw` (else left empty). Returns whether a
    /// listed contributor's message is missing here.
    fn take_contributions(
        &mut self,
        k: u64,
        contributors: u64,
        own: Option<(u32, Option<Accepted>)>,
        with_raw: bool,
    ) -> bool {
        // What waited from earlier calls goes in front of this call's relays; new arrivals for
        // later steps collect in the (now empty) pending list.
        std::mem::swap(&mut self.pending_info, &mut self.info_earlier);
        let earlier = &mut self.info_earlier;
        self.contributions.clear();
        self.raw.clear();
        let mut take = TakeInfo {
            k,
            contributors,
            own,
            own_waiting: own.and_then(|(me, c)| c.map(|c| (me, c))),
            horizon: self.latest_tick + AHEAD,
            n: self.n,
            id: self.id,
            link: &self.link,
            seen: own.map_or(0, |(me, _)| 1 << me),
            contributions: &mut self.contributions,
            raw: with_raw.then_some(&mut self.raw),
            pending: &mut self.pending_info,
            rej: &mut self.rej,
        };
        let by_key = |m: &Info| (m.step, m.sender);
        drain_relay(
            &self.info,
            &mut self.info_scratch,
            by_key,
            |m| take.one(m),
            |scratch| {
                scratch.append(earlier);
            },
        );
        take.finish();
        contributors & !take.seen != 0
    }

    /// Drains the state relay and hands every accepted peer state of a step before `before` to
    /// `sink`, in (step, sender) order, applying the link model and validation. States of
    /// later steps (a lagging estimator sees the world's next relays early) wait for a later
    /// call, up to [`AHEAD`] steps beyond the newest tick; beyond that they cannot be genuine.
    fn drain_states<F: FnMut(PeerState)>(&mut self, before: u64, with_tracks: bool, mut sink: F) {
        let horizon = self.latest_tick + AHEAD;
        let (id, n, cap) = (self.id, self.n, self.pending_cap);
        // As in `take_contributions`: the earlier ones first, new later-step ones collect anew.
        std::mem::swap(&mut self.pending_states, &mut self.state_earlier);
        let earlier = &mut self.state_earlier;
        let (link, pending, rej) = (&self.link, &mut self.pending_states, &mut self.rej);
        let mut one = |m: &State, pending: &mut Vec<State>| {
            if m.sender == id {
                return;
            }
            if m.step >= before {
                if m.step <= horizon && pending.len() < cap {
                    pending.push(*m);
                } else {
                    rej.reject(m.sender, "state", Reject::Future);
                }
                return;
            }
            if m.sender < n && link.lost(m.sender, id, m.step, Channel::State) {
                return;
            }
            match inbox::accept_state(m, before - 1, n, with_tracks) {
                Ok(s) => sink(s),
                Err(r) => rej.reject(m.sender, "state", r),
            }
        };
        let by_key = |m: &State| (m.step, m.sender);
        drain_relay(
            &self.state,
            &mut self.state_scratch,
            by_key,
            |m| one(m, pending),
            |scratch| {
                scratch.append(earlier);
            },
        );
    }

    /// Waits for the next batch of ticks, or until `ready` (asked after every wake-up) says
    /// there is other work; `Err` with the exit code when the process should exit.
    fn next_ticks(
        &mut self,
        ticks: &mut Vec<Tick>,
        idle: Duration,
        hello: Option<(u32, Option<u64>)>,
        ready: &mut dyn FnMut() -> bool,
    ) -> Result<(), i32> {
        let t0 = Instant::now();
        loop {
            ticks.clear();
            while let Ok(Some(t)) = self.tick.receive() {
                self.latest_tick = self.latest_tick.max(t.step);
                ticks.push(*t);
            }
            if ready() || !ticks.is_empty() {
                return Ok(());
            }
            let slice = if hello.is_some() {
                Duration::from_millis(100)
            } else {
                idle
            };
            match self.inbox.wait(slice) {
                Wake::Terminate => return Err(exit::TERMINATED),
                Wake::Notified => continue,
                Wake::Timeout | Wake::PeerDied => {
                    if let Some((r, last)) = hello {
                        self.say_hello(r, last);
                    }
                    if service::termination_requested() {
                        return Err(exit::TERMINATED);
                    }
                    if t0.elapsed() >= idle && !service::node_alive(&self.run, "world") {
                        eprintln!("node {}: the world is gone; exiting", self.id);
                        return Err(exit::WORLD_LOST);
                    }
                }
            }
        }
    }
}

fn obs_to_measurement(o: &Obs) -> (Pose, Measurement) {
    let pose = Pose {
        x: o.pose[0],
        y: o.pose[1],
        psi: o.pose[2],
    };
    let z = Measurement {
        range: (o.flags & obs_flags::RANGE != 0 && o.range.is_finite()).then_some(o.range),
        bearing: (o.flags & obs_flags::BEARING != 0 && o.bearing.is_finite()).then_some(o.bearing),
    };
    (pose, z)
}

/// Runs agent `id` of `run` until the world stops. Returns the exit code.
///
/// # Errors
/// [`ShellError`] for iceoryx2 failures and an unusable scenario.
pub fn run_agent(run: &RunId, id: u32, wait: Duration) -> Result<i32, ShellError> {
    let listener = service::agent_listener_name(id);
    let Some((mut c, s)) = Common::open(run, &format!("agent-{id}"), id, Some(&listener), wait)? else {
        eprintln!(
            "agent:{id}: no world published a scenario for run {run} within {} ms",
            wait.as_millis()
        );
        return Ok(exit::WORLD_LOST);
    };
    let Some(params) = config::agent_params(&s, id) else {
        return Err(ShellError::Scenario(format!(
            "agent:{id} does not exist (the scenario has {} agents)",
            s.agents.len()
        )));
    };
    let fcfg = config::filter_config(&s).map_err(|e| ShellError::Scenario(e.to_string()))?;
    let qos = Qos::for_swarm(s.agents.len());
    let obs_svc = open_pubsub::<Obs>(&c.node, run, &names::obs(id), spec::obs(&qos), &qos)?;
    let obs_sub = obs_svc.subscriber_builder().create().map_err(port("obs subscriber"))?;
    let state_svc = open_pubsub::<State>(&c.node, run, names::STATE, spec::state(&qos), &qos)?;
    let state_pub = state_svc
        .publisher_builder()
        .create()
        .map_err(port("state publisher"))?;
    let info_svc = open_pubsub::<Info>(&c.node, run, names::INFO, spec::info(&qos), &qos)?;
    let info_pub = info_svc.publisher_builder().create().map_err(port("info publisher"))?;
    let mut agent = Agent::new(params, TrackFilter::new(fcfg));
    let idle = Duration::from_millis(s.timing.deadline_ms.max(500) * 2);
    let mut last_step: Option<u64> = None;
    let mut own: Option<(u64, Option<Accepted>)> = None;
    let mut participating = false;
    // The newest observation received and not measured yet.
    let mut obs: Option<Obs> = None;
    // Two buffers swapped every round: our side of the hot loop never allocates (iceoryx2's
    // `send_copy` does, 48 bytes per sample: docs/performance.md).
    let mut ticks = Vec::with_capacity(service::TICKS_PER_ROLE);
    let mut batch: Vec<Tick> = Vec::with_capacity(service::TICKS_PER_ROLE);
    c.say_hello(role::AGENT, None);
    loop {
        let hello = (!participating).then_some((role::AGENT, last_step));
        let mut arrived = || receive_newest(&obs_sub, &mut obs);
        if let Err(code) = c.next_ticks(&mut ticks, idle, hello, &mut arrived) {
            return Ok(code);
        }
        std::mem::swap(&mut ticks, &mut batch);
        for t in &batch {
            let k = t.step;
            let me = t.alive_mask & (1u64 << id) != 0;
            match t.kind {
                tick_kind::STOP => {
                    profile::report(&format!("agent:{id}"), last_step.map_or(0, |s| s + 1));
                    return Ok(exit::OK);
                }
                // Measured when its observation arrived (below).
                tick_kind::MEASURE if me && own.is_some_and(|(s, _)| s == k) => {}
                tick_kind::MEASURE if me => {
                    participating = true;
                    let mark = profile::now();
                    // Peer tracks matter only to a degraded agent: read them only then.
                    let with_tracks = agent.filter().wants_peer_tracks(k);
                    c.drain_states(k, with_tracks, |p| agent.observe_peer(p));
                    profile::add(Part::StateRelay, mark);
                    // The world publishes a step's observation before its tick.
                    receive_newest(&obs_sub, &mut obs);
                    // An observation of a later step (a lagging agent in realtime mode) is kept
                    // for its own step.
                    match obs.filter(|o| o.step == k) {
                        Some(o) => {
                            obs = None;
                            own = Some((k, measure(&mut agent, &mut c, &info_pub, &o)));
                        }
                        None => {
                            obs = obs.filter(|o| o.step > k);
                            eprintln!("agent:{id}: no observation for step {k}");
                            own = Some((k, None));
                            send_info(&info_pub, &c, k, id, None);
                        }
                    }
                }
                tick_kind::FUSE if me => {
                    let mine = match own {
                        Some((s, ctr)) if s == k => ctr,
                        _ => None,
                    };
                    let mark = profile::now();
                    // The peers' states of k - 1 (their phases), if not read at MEASURE: the
                    // state relay went out before the MEASURE tick, so this reads the same.
                    c.drain_states(k, false, |p| agent.observe_peer(p));
                    let mark = profile::add(Part::StateRelay, mark);
                    let with_raw = agent.filter().wants_raw();
                    let missed = c.take_contributions(k, t.contributor_mask, Some((id, mine)), with_raw);
                    let mark = profile::add(Part::InfoRelay, mark);
                    let d = agent.decide(k, t.alive_mask, &c.contributions, &c.raw, missed);
                    let mark = profile::add(Part::Decide, mark);
                    send_state(&state_pub, &c, k, id, &d, agent.bad_tracks());
                    profile::add(Part::SendState, mark);
                    last_step = Some(k);
                }
                tick_kind::MEASURE | tick_kind::FUSE => {
                    // Not (or no longer) a participant: ask to (re)join.
                    if participating {
                        participating = false;
                        eprintln!("agent:{id}: excluded at step {k}; asking to rejoin");
                    }
                    c.discard_info();
                }
                _ => {}
            }
        }
        // The observation of the step after the one just answered, sent ahead of its MEASURE
        // tick: measure now unless the measurement reads peer tracks (then the tick, after the
        // world's state relay, starts it).
        if let Some(o) = obs
            && participating
            && last_step.is_some_and(|s| s + 1 == o.step)
            && own.is_none_or(|(s, _)| s < o.step)
            && !agent.filter().wants_peer_tracks(o.step)
        {
            obs = None;
            own = Some((o.step, measure(&mut agent, &mut c, &info_pub, &o)));
        }
    }
}

/// Reads every queued observation into `newest`, keeping the one of the latest step (an older
/// one is never measured). Returns whether one arrived.
fn receive_newest(sub: &Subscriber<Ipc, Obs, ()>, newest: &mut Option<Obs>) -> bool {
    let mut any = false;
    while let Ok(Some(o)) = sub.receive() {
        if newest.is_none_or(|p| p.step <= o.step) {
            *newest = Some(*o);
            any = true;
        }
    }
    any
}

/// The MEASURE half of one step from its observation: predict, turn the own measurement into
/// information, publish it. Returns the own contribution (`None` when it carries none).
fn measure(agent: &mut Agent, c: &mut Common, info_pub: &Publisher<Ipc, Info, ()>, o: &Obs) -> Option<Accepted> {
    let (k, id) = (o.step, c.id);
    let mark = profile::now();
    let (pose, z) = obs_to_measurement(o);
    let contribution = match agent.measure(k, pose, &z) {
        Ok((_, ctr)) => ctr,
        Err(e) => {
            c.note(format_args!("agent:{id}: step {k}: {e}"));
            None
        }
    };
    let mine = contribution.map(|contribution| Accepted {
        contribution,
        origin: pose.position(),
        z,
    });
    let mark = profile::add(Part::Measure, mark);
    send_info(info_pub, c, k, id, mine);
    profile::add(Part::SendInfo, mark);
    mine
}

fn send_info(p: &Publisher<Ipc, Info, ()>, c: &Common, k: u64, id: u32, mine: Option<Accepted>) {
    let m = inbox::info_message(k, id, mine);
    if let Err(e) = p.send_copy(m) {
        eprintln!("agent:{id}: info for step {k} not sent: {e:?}");
    }
    c.wake_world.wake_as(id);
}

fn send_state(p: &Publisher<Ipc, State, ()>, c: &Common, k: u64, id: u32, d: &Decision, bad_tracks: u32) {
    let st = d.to_wire(k, id, c.rej.counts.total() + bad_tracks);
    if let Err(e) = p.send_copy(st) {
        eprintln!("agent:{id}: state for step {k} not sent: {e:?}");
    }
    c.wake_world.wake_as(id);
}

/// Runs the estimator of `run`: the same filter as the agents, no body; publishes the track.
///
/// # Errors
/// [`ShellError`] for iceoryx2 failures and an unusable scenario.
pub fn run_estimator(run: &RunId, wait: Duration) -> Result<i32, ShellError> {
    let Some((mut c, s)) = Common::open(run, "estimator", msg::ESTIMATOR_ID, None, wait)? else {
        eprintln!(
            "estimator: no world published a scenario for run {run} within {} ms",
            wait.as_millis()
        );
        return Ok(exit::WORLD_LOST);
    };
    let fcfg = config::filter_config(&s).map_err(|e| ShellError::Scenario(e.to_string()))?;
    let qos = Qos::for_swarm(s.agents.len());
    let track_svc = open_pubsub::<Track>(&c.node, run, names::TRACK, spec::track(&qos), &qos)?;
    let track_pub = track_svc
        .publisher_builder()
        .create()
        .map_err(port("track publisher"))?;
    let boot = Qos::for_swarm(msg::MAX_AGENTS);
    let wake_flow = Waker::new(&c.node, run, names::EV_FLOW, boot.slots, &boot)?;
    let mut filter = TrackFilter::new(fcfg);
    let mut peers = PeerBook::new();
    let mut tracks = Vec::with_capacity(msg::MAX_AGENTS);
    let idle = Duration::from_millis(s.timing.deadline_ms.max(500) * 2);
    // Two buffers swapped every round: our side of the hot loop never allocates (iceoryx2's
    // `send_copy` does, 48 bytes per sample: docs/performance.md).
    let mut ticks = Vec::with_capacity(service::TICKS_PER_ROLE);
    let mut batch: Vec<Tick> = Vec::with_capacity(service::TICKS_PER_ROLE);
    c.say_hello(role::ESTIMATOR, None);
    let mut greeted = false;
    loop {
        let hello = (!greeted).then_some((role::ESTIMATOR, None));
        if let Err(code) = c.next_ticks(&mut ticks, idle, hello, &mut || false) {
            return Ok(code);
        }
        if !greeted {
            // The first tick comes after every role's hello, so every subscriber of the tracks
            // (world, recorder) exists: connect to them before the first track goes out. A
            // recorder that was starved while it started may not have connected its side yet,
            // and iceoryx2 drops the samples sent before a connection exists (the first tracks
            // were missing from track.csv on a loaded machine).
            let _ = track_pub.update_connections();
        }
        greeted = true;
        std::mem::swap(&mut ticks, &mut batch);
        for t in &batch {
            let k = t.step;
            match t.kind {
                tick_kind::STOP => return Ok(exit::OK),
                tick_kind::MEASURE => {
                    let with_tracks = filter.wants_peer_tracks(k);
                    c.drain_states(k, with_tracks, |p| peers.observe(p));
                    tracks.clear();
                    if with_tracks {
                        peers.tracks_into(&mut tracks, |sender| c.reject(sender, "state track", Reject::NotPsd));
                    }
                    if let Err(e) = filter.begin_step(k, &tracks) {
                        c.note(format_args!("estimator: step {k}: {e}"));
                    }
                }
                tick_kind::FUSE => {
                    let missed = c.take_contributions(k, t.contributor_mask, None, filter.wants_raw());
                    let n = c.contributions.len() as u32;
                    match filter.fuse(k, &c.contributions, &c.raw, missed) {
                        Ok(g) => {
                            let (mean, cov) = inbox::gaussian_to_wire(&g);
                            let _ = track_pub.send_copy(Track {
                                step: k,
                                sender: msg::ESTIMATOR_ID,
                                fused: n,
                                mean,
                                cov,
                            });
                            // The world keeps the estimator within a few steps: tell it on the
                            // flow channel (it listens there only while it waits for us). The
                            // recorder reads the tracks when the world wakes it.
                            wake_flow.wake();
                        }
                        Err(e) => c.note(format_args!("estimator: step {k}: {e}")),
                    }
                }
                _ => {}
            }
        }
    }
}
