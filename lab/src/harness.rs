//! The in-process swarm: the world's truth, every agent's and the estimator's pure step
//! functions in one loop, with no process and no IPC. The compute floor of `standoff scale`
//! times it, `examples/in_process_swarm.rs` prints what it does, and the centralized-filter
//! test compares its agents with a filter written on the core.
//!
//! One step k is the swarm's lockstep step without the transport, in the order the process
//! shells make their calls, for the scenario's `[comms] latency` ([`Harness::step`] runs it):
//!
//! - **Latency 0** (the paper's instant fusion, two halves). [`Harness::measure`], the MEASURE
//!   half: the world observes; each agent validates its peers' states of k - 1
//!   (`inbox::accept_state`), predicts and turns its measurement into information
//!   (`Agent::measure`); the estimator predicts. [`Harness::fuse`], the FUSE half: each agent
//!   validates its peers' information of k (`inbox::accept_info`, sender order), fuses and
//!   decides (`Agent::decide`); the estimator fuses k. Decisions carry the team track of k.
//! - **Latency 1** (one wake-up per agent, [`Harness::one_wake`]): the world observes; the
//!   estimator validates the states and the information of k - 1 and fuses them
//!   (`begin_step(k - 1)`, `fuse(k - 1)`); each agent validates its peers' states of k - 1
//!   and the team's information of k - 1, then fuses k - 1, predicts to k, measures and
//!   decides in one call (`Agent::step_one`). Its `Info` and `State` of k are relayed at
//!   k + 1. Decisions carry the team track of k - 1 (none at k = 0) and the guidance track of
//!   k; the estimator's track is of k - 1.
//!
//! Then the world integrates the commands ([`Harness::advance`]); a caller times the calls or
//! reads between them. Messages go through their wire types, as in the swarm.
//!
//! Invariants: deterministic (the world's seeded streams; sums in sender order); full
//! communication, no faults, so no node ever misses a message. What it does not do: timing
//! (the caller measures the calls), the world's last FUSE tick of a latency-1 run (which lets
//! the estimator fuse the last step after the timed steps).

use anyhow::{Result, anyhow};
use standoff_agents::agent::{Agent, Decision, Prev};
use standoff_agents::config;
use standoff_agents::filter::{PeerTrack, TrackFilter};
use standoff_agents::inbox::{self, Accepted};
use standoff_agents::peers::PeerBook;
use standoff_core::estimation::{Contribution, Gaussian};
use standoff_core::kinematics::Pose;
use standoff_core::nalgebra::Vector2;
use standoff_core::sensor::Measurement;
use standoff_protocol::msg::{Info, State};
use standoff_protocol::scenario::Scenario;
use standoff_world::world::World;

/// N agents, the estimator and the world's truth of one scenario, stepped in one process.
pub struct Harness {
    /// The scenario's `[comms] latency`: which step [`Harness::step`] runs.
    latency: u32,
    world: World,
    agents: Vec<Agent>,
    estimator: TrackFilter,
    est_peers: PeerBook,
    tracks: Vec<PeerTrack>,
    /// Every agent's `State` of the last step decided, as the world relays it at the next.
    states: Vec<Option<State>>,
    /// Every agent's `Info` of the last step measured, in sender order (fused in the same step
    /// with latency 0, relayed with the next one with latency 1).
    infos: Vec<Info>,
    /// Latency 1: the answers of the step in progress, relayed (swapped in) when it is done,
    /// since the peers still read the messages of the step before.
    sent_states: Vec<Option<State>>,
    sent_infos: Vec<Info>,
    /// Every agent's own accepted information of the last step measured.
    own: Vec<Option<Accepted>>,
    /// Scratch: the contributions one node fuses, in sender order, and their raw measurements.
    parts: Vec<Contribution>,
    raw: Vec<(Vector2<f64>, Measurement)>,
    /// The observations of this step, by agent.
    z: Vec<Measurement>,
    /// The robots' poses at this step, by agent.
    poses: Vec<Pose>,
    decisions: Vec<Option<Decision>>,
}

/// The contributions of step k that one node accepts from `infos`, in sender order, into
/// `parts` and `raw`; an agent (`own`: its id and its own information of k) takes its own in
/// its place, unchecked, as the shell's `take_contributions` does.
fn take_contributions(
    infos: &[Info],
    k: u64,
    n: u32,
    own: Option<(usize, Option<Accepted>)>,
    parts: &mut Vec<Contribution>,
    raw: &mut Vec<(Vector2<f64>, Measurement)>,
) {
    parts.clear();
    raw.clear();
    let mut seen = own.map_or(0, |(me, _)| 1u64 << me);
    for m in infos {
        let accepted = match own {
            Some((me, mine)) if m.sender as usize == me => mine,
            _ => inbox::accept_info(m, k, n, &mut seen).ok().flatten(),
        };
        if let Some(a) = accepted {
            parts.push(a.contribution);
            raw.push((a.origin, a.z));
        }
    }
}

fn all_mask(n: usize) -> u64 {
    if n >= 64 { u64::MAX } else { (1u64 << n) - 1 }
}

impl Harness {
    /// The swarm of a validated scenario, at step 0.
    ///
    /// # Errors
    /// A filter configuration that cannot be built, or an agent the scenario does not have.
    pub fn new(s: &Scenario) -> Result<Self> {
        let n = s.agents.len();
        let fcfg = config::filter_config(s).map_err(|e| anyhow!("filter configuration: {e}"))?;
        let mut agents = Vec::with_capacity(n);
        for i in 0..n as u32 {
            let p = config::agent_params(s, i).ok_or_else(|| anyhow!("agent {i} is not in the scenario"))?;
            agents.push(Agent::new(p, TrackFilter::new(fcfg)));
        }
        Ok(Self {
            latency: s.comms.latency,
            world: World::new(s),
            agents,
            estimator: TrackFilter::new(fcfg),
            est_peers: PeerBook::new(),
            tracks: Vec::with_capacity(n),
            states: vec![None; n],
            infos: Vec::with_capacity(n),
            sent_states: vec![None; n],
            sent_infos: Vec::with_capacity(n),
            own: vec![None; n],
            parts: Vec::with_capacity(n),
            raw: Vec::with_capacity(n),
            z: Vec::with_capacity(n),
            poses: Vec::with_capacity(n),
            decisions: vec![None; n],
        })
    }

    /// The scenario's `[comms] latency` (0 or 1): the step [`Harness::step`] runs.
    pub fn latency(&self) -> u32 {
        self.latency
    }

    /// Step k as the scenario's latency has it: [`Harness::measure`] then [`Harness::fuse`]
    /// with latency 0, [`Harness::one_wake`] with latency 1. The world does not advance.
    pub fn step(&mut self, k: u64) {
        if self.latency == 0 {
            self.measure(k);
            self.fuse(k);
        } else {
            self.one_wake(k);
        }
    }

    /// The MEASURE half of step k with latency 0: observations, the peers' states of k - 1,
    /// prediction, own information.
    ///
    /// The halves run the latency-0 protocol whatever the scenario says; a run uses either
    /// them or [`Harness::one_wake`], not both.
    pub fn measure(&mut self, k: u64) {
        let n32 = self.agents.len() as u32;
        self.observe();
        self.infos.clear();
        for (i, agent) in self.agents.iter_mut().enumerate() {
            let with_tracks = agent.filter().wants_peer_tracks(k);
            for st in self.states.iter().flatten().filter(|st| st.sender as usize != i) {
                if let Ok(p) = inbox::accept_state(st, k, n32, with_tracks) {
                    agent.observe_peer(p);
                }
            }
            let pose = self.poses[i];
            let c = agent.measure(k, pose, &self.z[i]).ok().and_then(|(_, c)| c);
            self.own[i] = c.map(|contribution| Accepted {
                contribution,
                origin: pose.position(),
                z: self.z[i],
            });
            self.infos
                .push(standoff_bridge::wire::info_message(k, i as u32, self.own[i]));
        }
        self.estimator_predict(k, k);
    }

    /// The FUSE half of step k with latency 0: every agent validates its peers' information,
    /// fuses and decides (its command goes to the world); the estimator fuses.
    pub fn fuse(&mut self, k: u64) {
        let n = self.agents.len();
        let n32 = n as u32;
        let mask = all_mask(n);
        for (i, agent) in self.agents.iter_mut().enumerate() {
            take_contributions(
                &self.infos,
                k,
                n32,
                Some((i, self.own[i])),
                &mut self.parts,
                &mut self.raw,
            );
            let d = agent.decide(k, mask, &self.parts, &self.raw, false);
            self.world.set_command(i, d.answer.u1, d.answer.u2);
            self.states[i] = Some(d.to_wire(k, i as u32, 0));
            self.decisions[i] = Some(d);
        }
        self.estimator_fuse(k);
    }

    /// Step k with latency 1, one wake-up per agent: observations; the estimator fuses the
    /// team's information of k - 1; every agent takes in its peers' states and the team's
    /// information of k - 1 and runs `Agent::step_one` (its command goes to the world); its
    /// `Info` and `State` of k are relayed at k + 1.
    ///
    /// Runs the latency-1 protocol whatever the scenario says; a run uses either this or the
    /// two halves, not both.
    pub fn one_wake(&mut self, k: u64) {
        let n = self.agents.len();
        let n32 = n as u32;
        let mask = all_mask(n);
        self.observe();
        // The estimator's shell: STEP k > 0 predicts k - 1 and fuses it (nothing at k = 0).
        if let Some(k1) = k.checked_sub(1) {
            self.estimator_predict(k1, k1);
            self.estimator_fuse(k1);
        }
        self.sent_infos.clear();
        for (i, agent) in self.agents.iter_mut().enumerate() {
            self.parts.clear();
            self.raw.clear();
            if let Some(k1) = k.checked_sub(1) {
                // The team step of k - 1 merges peer tracks only when degraded.
                let with_tracks = agent.filter().wants_peer_tracks(k1);
                for st in self.states.iter().flatten().filter(|st| st.sender as usize != i) {
                    if let Ok(p) = inbox::accept_state(st, k1, n32, with_tracks) {
                        agent.observe_peer(p);
                    }
                }
                take_contributions(
                    &self.infos,
                    k1,
                    n32,
                    Some((i, self.own[i])),
                    &mut self.parts,
                    &mut self.raw,
                );
            }
            let prev = Prev {
                parts: &self.parts,
                raw: &self.raw,
                missed: false,
            };
            let pose = self.poses[i];
            let (c, d) = agent.step_one(k, pose, &self.z[i], mask, prev);
            self.own[i] = c.map(|contribution| Accepted {
                contribution,
                origin: pose.position(),
                z: self.z[i],
            });
            self.sent_infos
                .push(standoff_bridge::wire::info_message(k, i as u32, self.own[i]));
            self.world.set_command(i, d.answer.u1, d.answer.u2);
            self.sent_states[i] = Some(d.to_wire(k, i as u32, 0));
            self.decisions[i] = Some(d);
        }
        std::mem::swap(&mut self.infos, &mut self.sent_infos);
        std::mem::swap(&mut self.states, &mut self.sent_states);
    }

    /// The world observes: every robot's pose and measurement of this step.
    fn observe(&mut self) {
        self.world.observe_into(&mut self.z);
        self.poses.clear();
        self.poses.extend(self.world.robots().iter().map(|r| Pose {
            x: r.x,
            y: r.y,
            psi: r.psi,
        }));
    }

    /// The estimator takes in the agents' states (of steps up to `latest`) and predicts to
    /// `to`, merging their tracks when degraded.
    fn estimator_predict(&mut self, latest: u64, to: u64) {
        let n32 = self.agents.len() as u32;
        let with_tracks = self.estimator.wants_peer_tracks(to);
        for st in self.states.iter().flatten() {
            if let Ok(p) = inbox::accept_state(st, latest, n32, with_tracks) {
                self.est_peers.observe(p);
            }
        }
        self.tracks.clear();
        if with_tracks {
            self.est_peers.tracks_into(&mut self.tracks, |_| {});
        }
        let _ = self.estimator.begin_step(to, &self.tracks);
    }

    /// The estimator fuses every agent's information of step k (in `infos`).
    fn estimator_fuse(&mut self, k: u64) {
        let n32 = self.agents.len() as u32;
        take_contributions(&self.infos, k, n32, None, &mut self.parts, &mut self.raw);
        let _ = self.estimator.fuse(k, &self.parts, &self.raw, false);
    }

    /// The world integrates the commands over one period.
    pub fn advance(&mut self) {
        self.world.advance();
    }

    /// The world's truth.
    pub fn world(&self) -> &World {
        &self.world
    }

    /// Agent i's decision of the last step decided (`None` before the first).
    pub fn decision(&self, i: usize) -> Option<&Decision> {
        self.decisions.get(i).and_then(Option::as_ref)
    }

    /// The estimator's track and its step (the swarm's published track): of the last step
    /// with latency 0, of the step before with latency 1 (`None` until it has one).
    pub fn estimator_track(&self) -> Option<&(u64, Gaussian)> {
        self.estimator.posterior()
    }

    /// The observations of the last step, with the robots' poses, by agent.
    pub fn observations(&self) -> impl Iterator<Item = (Pose, Measurement)> + '_ {
        self.poses.iter().copied().zip(self.z.iter().copied())
    }

    /// The number of agents.
    pub fn len(&self) -> usize {
        self.agents.len()
    }

    /// Whether the swarm has no agent.
    pub fn is_empty(&self) -> bool {
        self.agents.is_empty()
    }
}
