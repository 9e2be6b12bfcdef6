//! The agent's loop: its observation and its two answers per step, around any [`AgentStep`].

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::PayloadHeader;
use standoff_bridge::wire;
use standoff_protocol::exit::Exit;
use standoff_protocol::msg::{Info, Obs, State, Tick, tick_kind};
use standoff_protocol::scenario::Scenario;
use standoff_protocol::service::{Ipc, Qos, RunId};
use standoff_protocol::topic;

use super::ShellError;
use super::common::Common;
use crate::inbox::Accepted;
use crate::profile::{self, Part};
use crate::step::AgentStep;

/// The agent's own ports beside the common ones.
struct Ports {
    obs: Subscriber<Ipc, Obs, ()>,
    state: Publisher<Ipc, State, ()>,
    /// Latency 0 only: the own information goes out before the state (with latency 1 it rides
    /// in the state).
    info: Option<Publisher<Ipc, Info, ()>>,
}

impl Ports {
    fn open(c: &Common, run: &RunId, s: &Scenario) -> Result<Self, ShellError> {
        let qos = Qos::for_swarm(s.agents.len());
        let (id, node) = (c.id, &c.node);
        Ok(Self {
            obs: topic::obs(id).subscriber(node, run, &qos)?,
            state: topic::STATE.publisher(node, run, &qos)?,
            info: match s.comms.latency {
                0 => Some(topic::INFO.publisher(node, run, &qos)?),
                _ => None,
            },
        })
    }
}

/// What the agent's loop keeps between wake-ups.
struct Progress {
    /// The newest step answered.
    last_step: Option<u64>,
    /// The step measured and its own contribution.
    own: Option<(u64, Option<Accepted>)>,
    /// Taken in by the world (in the last tick's alive mask).
    participating: bool,
    /// The newest observation received and not measured yet.
    obs: Option<Obs>,
    /// The scenario's `[comms] latency`: 0, two ticks per step; 1, one STEP tick.
    latency: u32,
    /// The pose of the last observation (latency 1: a step without its observation decides
    /// from it).
    pose: [f64; 3],
}

/// Runs agent `id` with the step `S` until the world stops.
pub(super) fn run<S: AgentStep>(mut c: Common, s: &Scenario, run: &RunId) -> Result<Exit, ShellError> {
    let id = c.id;
    let mut step = S::build(s, id)?;
    let p = Ports::open(&c, run, s)?;
    let mut at = Progress {
        last_step: None,
        own: None,
        participating: false,
        obs: None,
        latency: s.comms.latency,
        pose: {
            let a = &s.agents[id as usize];
            [a.position[0], a.position[1], a.heading_deg.to_radians()]
        },
    };
    loop {
        let hello = (!at.participating).then_some(at.last_step);
        let world = c.world;
        let mut arrived = || receive_newest(&p.obs, world, &mut at.obs);
        let batch = match c.next_batch(hello, &mut arrived) {
            Ok(b) => b,
            Err(exit) => return Ok(exit),
        };
        // A tick of an older step than the batch's newest is obsolete: the world went on
        // without this agent (it was stopped, or lags in realtime) and takes no answer for it.
        // Answering would fly from a stale pose and broadcast stale information; the agent
        // takes the world's current step instead.
        let newest = batch.iter().map(|t| t.step).max().unwrap_or(0);
        for t in &batch {
            if t.step < newest && t.kind != tick_kind::STOP {
                c.skip_step(t.step, |s| step.observe_peer(s));
                continue;
            }
            if let Some(exit) = on_tick(&mut c, &p, &mut step, &mut at, t) {
                return Ok(exit);
            }
        }
        c.recycle(batch);
        // The observation of the step after the one just answered, sent ahead of its MEASURE
        // tick: measure now unless the measurement reads peer tracks (then the tick, after the
        // world's state relay, starts it).
        if let Some(o) = at.obs
            && at.latency == 0
            && at.participating
            && at.last_step.is_some_and(|s| s + 1 == o.step)
            && at.own.is_none_or(|(s, _)| s < o.step)
            && !step.wants_peer_tracks(o.step)
        {
            at.obs = None;
            at.own = Some((o.step, measure(&mut step, &mut c, &p, &o)));
        }
    }
}

/// Acts on one tick; `Some` with the exit when the agent is done.
fn on_tick<S: AgentStep>(c: &mut Common, p: &Ports, step: &mut S, at: &mut Progress, t: &Tick) -> Option<Exit> {
    let (k, id) = (t.step, c.id);
    let me = t.alive_mask & (1u64 << id) != 0;
    match t.kind {
        tick_kind::STOP => {
            profile::report(&format!("agent:{id}"), at.last_step.map_or(0, |s| s + 1));
            return Some(Exit::Ok);
        }
        tick_kind::STEP if me => {
            at.participating = true;
            one_wake(c, p, step, at, t);
        }
        // Latency 1: only the estimator fuses the last step.
        tick_kind::FUSE if at.latency == 1 => {}
        // Measured when its observation arrived (`run`).
        tick_kind::MEASURE if me && at.own.is_some_and(|(s, _)| s == k) => {}
        tick_kind::MEASURE if me => {
            at.participating = true;
            let mark = profile::now();
            // Peer tracks matter only to a degraded agent: read them only then.
            let with_tracks = step.wants_peer_tracks(k);
            c.drain_states(k, with_tracks, |s| step.observe_peer(s));
            profile::add(Part::StateRelay, mark);
            // The world publishes a step's observation before its tick.
            receive_newest(&p.obs, c.world, &mut at.obs);
            // An observation of a later step (a lagging agent in realtime mode) is kept for its
            // own step.
            match at.obs.filter(|o| o.step == k) {
                Some(o) => {
                    at.obs = None;
                    at.own = Some((k, measure(step, c, p, &o)));
                }
                None => {
                    at.obs = at.obs.filter(|o| o.step > k);
                    c.note(format_args!("agent:{id}: no observation for step {k}"));
                    at.own = Some((k, None));
                    send_info(p, c, k, None);
                }
            }
        }
        tick_kind::FUSE if me => {
            let mine = match at.own {
                Some((s, ctr)) if s == k => ctr,
                _ => None,
            };
            let mark = profile::now();
            // The peers' states of k - 1 (their phases), if not read at MEASURE: the state
            // relay went out before the MEASURE tick, so this reads the same.
            c.drain_states(k, false, |s| step.observe_peer(s));
            let mark = profile::add(Part::StateRelay, mark);
            let with_raw = step.wants_raw();
            let missed = c.take_contributions(k, t.contributor_mask, Some((id, mine)), with_raw);
            let mark = profile::add(Part::InfoRelay, mark);
            let st = step.answer(&c.fuse_input(t, missed));
            let mark = profile::add(Part::Decide, mark);
            if let Err(e) = p.state.send_copy(st) {
                standoff_protocol::elog!("agent:{id}: state for step {k} not sent: {e:?}");
            }
            c.greeter.world().wake_as(id);
            profile::add(Part::SendState, mark);
            at.last_step = Some(k);
        }
        tick_kind::MEASURE | tick_kind::FUSE | tick_kind::STEP => {
            // Not (or no longer) a participant: ask to (re)join.
            if at.participating {
                at.participating = false;
                standoff_protocol::elog!("agent:{id}: excluded at step {k}; asking to rejoin");
            }
            c.skip_step(k, |s| step.observe_peer(s));
        }
        _ => {}
    }
    None
}

/// Latency 1, step k in one wake-up: the peers' states of k - 1 and the information they carry
/// from the world's state relay, the own observation of k; the answer (one `State` carrying
/// the own `Info`, then one wake-up of the world).
fn one_wake<S: AgentStep>(c: &mut Common, p: &Ports, step: &mut S, at: &mut Progress, t: &Tick) {
    let (k, id) = (t.step, c.id);
    let mark = profile::now();
    let mine = match at.own {
        Some((s, ctr)) if s + 1 == k => ctr,
        _ => None,
    };
    let missed = if k > 0 {
        // The team step of k - 1 merges peer tracks only when degraded: read them only then.
        let with_tracks = step.wants_peer_tracks(k - 1);
        let with_raw = step.wants_raw();
        c.take_step(
            k - 1,
            t.contributor_mask,
            Some((id, mine)),
            with_raw,
            with_tracks,
            |s| step.observe_peer(s),
        )
    } else {
        c.clear_contributions();
        false
    };
    let mark = profile::add(Part::InfoRelay, mark);
    receive_newest(&p.obs, c.world, &mut at.obs);
    let o = match at.obs.filter(|o| o.step == k) {
        Some(o) => {
            at.obs = None;
            at.pose = o.pose;
            o
        }
        None => {
            // Kept if it is of a later step (a lagging agent in realtime mode).
            at.obs = at.obs.filter(|o| o.step > k);
            c.note(format_args!("agent:{id}: no observation for step {k}"));
            Obs {
                step: k,
                agent: id,
                flags: 0,
                pose: at.pose,
                range: f64::NAN,
                bearing: f64::NAN,
            }
        }
    };
    let (mine, mut st) = step.one_wake(&o, &c.fuse_input(t, missed));
    // One packet per robot and step: the information rides with the state.
    st.info = wire::info_message(k, id, mine);
    let mark = profile::add(Part::Decide, mark);
    if let Err(e) = p.state.send_copy(st) {
        standoff_protocol::elog!("agent:{id}: state for step {k} not sent: {e:?}");
    }
    c.greeter.world().wake_as(id);
    profile::add(Part::SendState, mark);
    at.own = Some((k, mine));
    at.last_step = Some(k);
}

/// Reads every queued observation into `newest`, keeping the one of the latest step (an older
/// one is never measured). Returns whether one arrived. Only the world's observations count
/// (`world`, its node): one another node wrote on this agent's channel is dropped unread.
fn receive_newest(sub: &Subscriber<Ipc, Obs, ()>, world: u128, newest: &mut Option<Obs>) -> bool {
    let mut any = false;
    while let Ok(Some(o)) = sub.receive() {
        if o.header().node_id().value() == world && newest.is_none_or(|p| p.step <= o.step) {
            *newest = Some(*o);
            any = true;
        }
    }
    any
}

/// The MEASURE half of one step from its observation: the step's own information, published.
/// Returns the own contribution (`None` when it carries none).
fn measure<S: AgentStep>(step: &mut S, c: &mut Common, p: &Ports, o: &Obs) -> Option<Accepted> {
    let (k, id) = (o.step, c.id);
    let mark = profile::now();
    let mine = match step.measure_obs(o) {
        Ok(mine) => mine,
        Err(e) => {
            c.note(format_args!("agent:{id}: step {k}: {e}"));
            None
        }
    };
    let mark = profile::add(Part::Measure, mark);
    send_info(p, c, k, mine);
    profile::add(Part::SendInfo, mark);
    mine
}

fn send_info(p: &Ports, c: &Common, k: u64, mine: Option<Accepted>) {
    let id = c.id;
    if let Some(info) = &p.info
        && let Err(e) = info.send_copy(wire::info_message(k, id, mine))
    {
        standoff_protocol::elog!("agent:{id}: info for step {k} not sent: {e:?}");
    }
    c.greeter.world().wake_as(id);
}
