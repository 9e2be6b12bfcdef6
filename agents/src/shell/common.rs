//! What the agent and the estimator shells share: their node, wake-up inbox, the world's clock
//! and relays, the hello, the reading of relayed peer messages, and the wait for the next ticks.
//!
//! Invariants: after construction nothing here allocates in a steady step (every buffer is
//! sized for [`AHEAD`] steps of full relays and reused); every wait is on the role's own inbox,
//! with a timeout only to say hello again or to notice that the world is gone.

use std::time::{Duration, Instant};

use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use standoff_core::estimation::Contribution;
use standoff_core::nalgebra::Vector2;
use standoff_core::sensor::Measurement;
use standoff_protocol::exit::Exit;
use standoff_protocol::msg::{self, Info, State, StepKind, Tick};
use standoff_protocol::scenario::Scenario;
use standoff_protocol::service::{self, Inbox, Ipc, Qos, RunId, Wake, names};
use standoff_protocol::startup::{Fetched, Greeter, HelloCadence, fetch_scenario};
use standoff_protocol::topic;

use super::ShellError;
use super::relay::{AHEAD, Rejections, TakeInfo, drain_relay};
use crate::inbox::{self, Accepted, PeerState, Reject};
use crate::link::{Channel, LinkModel};
use crate::step::FuseInput;

/// Who a role is, for its node, its hello and its logs.
pub(super) struct Identity<'a> {
    /// Its iceoryx2 node name.
    pub node: &'a str,
    /// Its sender id.
    pub id: u32,
    /// Its [`msg::role`].
    pub role: u32,
    /// The name of its wake-up listener, when the world must be able to wake it alone
    /// (agents: [`service::agent_listener_name`]).
    pub listener: Option<&'a str>,
    /// The step it runs, announced in every hello.
    pub step: StepKind,
}

impl Identity<'_> {
    /// How the role names itself in its log lines: `agent:<id>` as in faults and reports, or
    /// the role's node name (`estimator`).
    pub fn label(&self) -> String {
        if self.role == msg::role::AGENT {
            format!("agent:{}", self.id)
        } else {
            self.node.to_owned()
        }
    }
}

/// The ports, buffers and counters of one role's shell.
pub(super) struct Common {
    run: RunId,
    pub id: u32,
    /// The role's name in its log lines ([`Identity::label`]).
    label: String,
    /// Agents in the scenario.
    pub n: u32,
    link: LinkModel,
    pub node: Node<Ipc>,
    inbox: Inbox,
    /// The hello and the world's wake-up.
    pub greeter: Greeter,
    /// When the next hello is due while the role asks to be taken in.
    cadence: HelloCadence,
    tick: Subscriber<Ipc, Tick, ()>,
    /// The world's relay of every `Info` of a step (one slice per step).
    info: Subscriber<Ipc, [Info], ()>,
    /// The world's relay of every `State` of a step.
    state: Subscriber<Ipc, [State], ()>,
    pub rej: Rejections,
    /// How long a role waits without a tick before it checks that the world is alive.
    idle: Duration,
    /// The ticks of one wake-up ([`Common::next_batch`]); our side of the hot loop never
    /// allocates (iceoryx2's `send_copy` does, 48 bytes per sample: docs/performance.md).
    ticks: Vec<Tick>,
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
    /// The contributions of the last [`Common::take_contributions`], in sender order.
    pub contributions: Vec<Contribution>,
    /// Their raw measurements, when asked for.
    pub raw: Vec<(Vector2<f64>, Measurement)>,
    notes: u64,
    /// Newest step of any tick received: peer messages beyond it cannot be genuine.
    latest_tick: u64,
    /// The world's node ([`Fetched::world`]): ticks, observations and relays from any other
    /// node are not the world's, and are dropped unread.
    pub world: u128,
    /// Samples dropped for not being the world's.
    foreign: u64,
}

impl Common {
    /// Creates the role's node and inbox, fetches the scenario (waiting up to `wait`), and
    /// opens the common ports. `None` (logged) when no world published a scenario in time.
    ///
    /// # Errors
    /// [`ShellError`] when iceoryx2 fails or the scenario is unreadable.
    pub fn open(run: &RunId, who: &Identity<'_>, wait: Duration) -> Result<Option<(Self, Scenario)>, ShellError> {
        let node = service::create_role_node(run, who.node)?;
        let boot = Qos::for_swarm(msg::MAX_AGENTS);
        let inbox = match who.listener {
            Some(port) => Inbox::named(&node, run, names::EV_SWARM, port, boot.slots, &boot)?,
            None => Inbox::new(&node, run, names::EV_SWARM, boot.slots, &boot)?,
        };
        // Status for a role started by hand (the launcher sends a role's stdout nowhere).
        println!(
            "{}: waiting up to {} ms for the world of run {run}",
            who.label(),
            wait.as_millis()
        );
        let Some(Fetched { scenario: s, world }) = fetch_scenario(&node, run, &inbox, wait)? else {
            standoff_protocol::elog!(
                "{}: no world published a scenario for run {run} within {} ms",
                who.node,
                wait.as_millis()
            );
            return Ok(None);
        };
        let qos = Qos::for_swarm(s.agents.len());
        let greeter = Greeter::open(&node, run, &qos, who.role, who.id, who.step)?;
        let cap = qos.relay_capacity();
        let pending_cap = cap * (AHEAD as usize + 1);
        let c = Common {
            run: run.clone(),
            id: who.id,
            label: who.label(),
            n: s.agents.len() as u32,
            link: LinkModel::new(&s),
            greeter,
            cadence: HelloCadence::new(),
            tick: topic::TICK.subscriber_buffered(&node, run, &qos, service::TICKS_PER_ROLE)?,
            info: topic::INFO_RELAY.subscriber(&node, run, &qos)?,
            state: topic::STATE_RELAY.subscriber(&node, run, &qos)?,
            node,
            inbox,
            rej: Rejections::new(who.label()),
            idle: Duration::from_millis(s.timing.deadline_ms.max(500) * 2),
            ticks: Vec::with_capacity(service::TICKS_PER_ROLE),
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
            world,
            foreign: 0,
        };
        println!(
            "{}: run {run}: scenario {} ({} agents); saying hello",
            c.label,
            s.name,
            s.agents.len()
        );
        Ok(Some((c, s)))
    }

    /// Logs a per-step problem: the first 10, then every 100th, so a persistent fault cannot
    /// flood stderr.
    pub fn note(&mut self, text: std::fmt::Arguments<'_>) {
        self.notes += 1;
        if self.notes <= 10 || self.notes.is_multiple_of(100) {
            standoff_protocol::elog!("{text} [{} so far]", self.notes);
        }
    }

    /// Counts and logs (rate-limited, [`Common::note`]) a sample on one of the world's services
    /// that another node sent (it is dropped unread).
    pub fn foreign_sample(&mut self, what: &str, n: u64) {
        if n == 0 {
            return;
        }
        self.foreign += n;
        let label = self.label.clone();
        self.note(format_args!("{label}: ignored {n} {what} not from the world"));
    }

    /// Step `k`, which this node does not take part in (it is excluded and asks to rejoin, or
    /// the world went on without it): the relayed information is thrown away (nothing of it
    /// will be fused here), and the peers' states of the steps before k are read into `sink`
    /// (with latency 1 they are the packets that carry the information). Read every step, the
    /// relays hold no backlog when the node is taken in again, so its first step reads only
    /// its peers' states of the step before (their tracks, which it takes), not hundreds of
    /// stale ones; states of k or later wait for their step.
    pub fn skip_step<F: FnMut(PeerState)>(&mut self, k: u64, sink: F) {
        // Thrown away unread, the world's as anybody's.
        while let Ok(Some(_)) = self.info.receive() {}
        self.pending_info.clear();
        self.drain_states(k, false, sink);
    }

    /// Empties the contributions (a step with nothing to fuse).
    pub fn clear_contributions(&mut self) {
        self.contributions.clear();
        self.raw.clear();
    }

    /// Accepted contributions of step k from the listed contributors, in sender id order, into
    /// `self.contributions` and, `with_raw`, `self.raw` (else left empty). Returns whether a
    /// listed contributor's message is missing here.
    pub fn take_contributions(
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
            link: Some(&self.link),
            seen: own.map_or(0, |(me, _)| 1 << me),
            contributions: &mut self.contributions,
            raw: with_raw.then_some(&mut self.raw),
            pending: &mut self.pending_info,
            rej: &mut self.rej,
        };
        let by_key = |m: &Info| (m.step, m.sender);
        let foreign = drain_relay(
            &self.info,
            self.world,
            &mut self.info_scratch,
            by_key,
            |m| take.one(m),
            |scratch| {
                scratch.append(earlier);
            },
        );
        take.finish();
        let missed = contributors & !take.seen != 0;
        self.foreign_sample("info relays", foreign);
        missed
    }

    /// Latency 1: reads the state relay once. Every accepted peer state of a step up to `prev`
    /// goes to `sink` (as [`Common::drain_states`] does), and the information the states of
    /// `prev` carry (`State::info`) is gathered as [`Common::take_contributions`] gathers the
    /// info relay's, into `self.contributions` (and `self.raw` `with_raw`), the listed
    /// contributors' only, in sender order. A lost packet loses both. States of later steps
    /// wait for a later call. Returns whether a listed contributor's information is missing.
    #[allow(clippy::too_many_arguments)]
    pub fn take_step<F: FnMut(PeerState)>(
        &mut self,
        prev: u64,
        contributors: u64,
        own: Option<(u32, Option<Accepted>)>,
        with_raw: bool,
        with_tracks: bool,
        mut sink: F,
    ) -> bool {
        let horizon = self.latest_tick + AHEAD;
        let (id, n, cap) = (self.id, self.n, self.pending_cap);
        std::mem::swap(&mut self.pending_states, &mut self.state_earlier);
        let earlier = &mut self.state_earlier;
        self.contributions.clear();
        self.raw.clear();
        let mut take = TakeInfo {
            k: prev,
            contributors,
            own,
            own_waiting: own.and_then(|(me, c)| c.map(|c| (me, c))),
            horizon,
            n,
            id,
            link: None,
            seen: own.map_or(0, |(me, _)| 1 << me),
            contributions: &mut self.contributions,
            raw: with_raw.then_some(&mut self.raw),
            pending: &mut self.pending_info,
            rej: &mut self.rej,
        };
        let (link, pending) = (&self.link, &mut self.pending_states);
        let mut one = |m: &State| {
            if m.step > prev {
                if m.step <= horizon && pending.len() < cap {
                    pending.push(*m);
                } else {
                    take.rej.reject(m.sender, "state", Reject::Future);
                }
                return;
            }
            if m.sender != id && m.sender < n && link.lost(m.sender, id, m.step, Channel::State) {
                return;
            }
            // The packet's information is its sender's of its step, or nobody's.
            if m.info.sender == m.sender && m.info.step == m.step {
                take.one(&m.info);
            } else {
                take.rej.reject(m.sender, "info", Reject::UnknownSender);
            }
            if m.sender == id {
                return;
            }
            match inbox::accept_state(m, prev, n, with_tracks) {
                Ok(s) => sink(s),
                Err(r) => take.rej.reject(m.sender, "state", r),
            }
        };
        let by_key = |m: &State| (m.step, m.sender);
        let foreign = drain_relay(
            &self.state,
            self.world,
            &mut self.state_scratch,
            by_key,
            &mut one,
            |scratch| {
                scratch.append(earlier);
            },
        );
        take.finish();
        let missed = contributors & !take.seen != 0;
        self.foreign_sample("state relays", foreign);
        missed
    }

    /// What the FUSE half of the step gets for FUSE tick `t`, after
    /// [`Common::take_contributions`] (which said whether a listed message was `missed`).
    pub fn fuse_input(&self, t: &Tick, missed: bool) -> FuseInput<'_> {
        FuseInput {
            step: t.step,
            alive_mask: t.alive_mask,
            parts: &self.contributions,
            raw: &self.raw,
            missed,
            rejected: self.rej.counts.total(),
        }
    }

    /// Drains the state relay and hands every accepted peer state of a step before `before` to
    /// `sink`, in (step, sender) order, applying the link model and validation. States of
    /// later steps (a lagging estimator sees the world's next relays early) wait for a later
    /// call, up to [`AHEAD`] steps beyond the newest tick; beyond that they cannot be genuine.
    pub fn drain_states<F: FnMut(PeerState)>(&mut self, before: u64, with_tracks: bool, mut sink: F) {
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
        let foreign = drain_relay(
            &self.state,
            self.world,
            &mut self.state_scratch,
            by_key,
            |m| one(m, pending),
            |scratch| {
                scratch.append(earlier);
            },
        );
        self.foreign_sample("state relays", foreign);
    }

    /// Waits for the next batch of ticks, or until `ready` (asked after every wake-up) says
    /// there is other work, and returns the batch (empty in the second case), to be handed
    /// back with [`Common::recycle`]. While `hello` is `Some(last step)` the role is not taken
    /// in and says hello as [`HelloCadence`] says: at once, then every 100 ms, whether or not
    /// ticks keep waking it (a lockstep world ticks on without an excluded agent). `Err` with
    /// the exit when the process should exit: terminated, or the world is gone.
    pub fn next_batch(
        &mut self,
        hello: Option<Option<u64>>,
        ready: &mut dyn FnMut() -> bool,
    ) -> Result<Vec<Tick>, Exit> {
        let mut ticks = std::mem::take(&mut self.ticks);
        let t0 = Instant::now();
        if hello.is_none() {
            self.cadence.due(false, t0);
        }
        loop {
            let slice = match hello {
                Some(last) => {
                    let now = Instant::now();
                    if self.cadence.due(true, now) {
                        self.greeter.say(last);
                    }
                    self.cadence.wait(now)
                }
                None => self.idle,
            };
            ticks.clear();
            while let Ok(Some(t)) = self.tick.receive() {
                if t.header().node_id().value() != self.world {
                    self.foreign_sample("tick", 1);
                    continue;
                }
                self.latest_tick = self.latest_tick.max(t.step);
                ticks.push(*t);
            }
            if ready() || !ticks.is_empty() {
                return Ok(ticks);
            }
            let exit = match self.inbox.wait(slice) {
                Wake::Terminate => Some(Exit::Interrupted),
                Wake::Notified => None,
                Wake::Timeout | Wake::PeerDied => {
                    if service::termination_requested() {
                        Some(Exit::Interrupted)
                    } else if t0.elapsed() >= self.idle && !service::node_alive(&self.run, "world") {
                        standoff_protocol::elog!("{}: the world is gone; exiting", self.label);
                        Some(Exit::WorldLost)
                    } else {
                        None
                    }
                }
            };
            if let Some(exit) = exit {
                self.ticks = ticks;
                return Err(exit);
            }
        }
    }

    /// Takes back the buffer of [`Common::next_batch`] (so the next batch does not allocate).
    pub fn recycle(&mut self, batch: Vec<Tick>) {
        self.ticks = batch;
    }
}
