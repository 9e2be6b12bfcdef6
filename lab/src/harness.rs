//! The in-process swarm: the world's truth, every agent's and the estimator's pure step
//! functions in one loop, with no process and no IPC. The compute floor of `standoff scale`
//! times it, `examples/in_process_swarm.rs` prints what it does, and the centralized-filter
//! test compares its agents with a filter written on the core.
//!
//! One step k is the swarm's lockstep step without the transport: the world observes; each
//! agent validates its peers' states of k - 1 (`inbox::accept_state`), predicts and turns its
//! measurement into information (`Agent::measure`, the MEASURE half); each agent validates its
//! peers' information (`inbox::accept_info`, sender order), fuses and decides (`Agent::decide`),
//! the estimator does the same without a body (the FUSE half); then the world integrates the
//! commands ([`Harness::advance`]); a caller times the three calls or reads between them. Messages go through their wire types, as in the swarm.
//!
//! Invariants: deterministic (the world's seeded streams; sums in sender order); full
//! communication, no faults. What it does not do: timing (the caller measures the halves).

use anyhow::{Result, anyhow};
use standoff_agents::agent::{Agent, Decision};
use standoff_agents::config;
use standoff_agents::filter::{PeerTrack, TrackFilter};
use standoff_agents::inbox::{self, Accepted};
use standoff_agents::peers::PeerBook;
use standoff_core::estimation::Contribution;
use standoff_core::kinematics::Pose;
use standoff_core::nalgebra::Vector2;
use standoff_core::sensor::Measurement;
use standoff_protocol::msg::{Info, State};
use standoff_protocol::scenario::Scenario;
use standoff_world::world::World;

/// N agents, the estimator and the world's truth of one scenario, stepped in one process.
pub struct Harness {
    world: World,
    agents: Vec<Agent>,
    estimator: TrackFilter,
    est_peers: PeerBook,
    tracks: Vec<PeerTrack>,
    /// Every agent's `State` of the step before, as the world would relay it.
    states: Vec<Option<State>>,
    /// Every agent's `Info` of this step, in sender order.
    infos: Vec<Info>,
    /// Every agent's own accepted information of this step.
    own: Vec<Option<Accepted>>,
    /// The observations of this step, by agent.
    z: Vec<Measurement>,
    /// The robots' poses at this step, by agent.
    poses: Vec<Pose>,
    decisions: Vec<Option<Decision>>,
}

/// Contributions and raw measurements of accepted messages, in sender order.
fn split(accepted: &[Accepted]) -> (Vec<Contribution>, Vec<(Vector2<f64>, Measurement)>) {
    accepted.iter().map(|a| (a.contribution, (a.origin, a.z))).unzip()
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
            world: World::new(s),
            agents,
            estimator: TrackFilter::new(fcfg),
            est_peers: PeerBook::new(),
            tracks: Vec::with_capacity(n),
            states: vec![None; n],
            infos: Vec::with_capacity(n),
            own: vec![None; n],
            z: Vec::with_capacity(n),
            poses: Vec::with_capacity(n),
            decisions: vec![None; n],
        })
    }

    /// The MEASURE half of step k: observations, the peers' states of k - 1, prediction, own
    /// information.
    pub fn measure(&mut self, k: u64) {
        let n32 = self.agents.len() as u32;
        self.world.observe_into(&mut self.z);
        self.poses.clear();
        self.poses.extend(self.world.robots().iter().map(|r| Pose {
            x: r.x,
            y: r.y,
            psi: r.psi,
        }));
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
        let with_tracks = self.estimator.wants_peer_tracks(k);
        for st in self.states.iter().flatten() {
            if let Ok(p) = inbox::accept_state(st, k, n32, with_tracks) {
                self.est_peers.observe(p);
            }
        }
        self.tracks.clear();
        if with_tracks {
            self.est_peers.tracks_into(&mut self.tracks, |_| {});
        }
        let _ = self.estimator.begin_step(k, &self.tracks);
    }

    /// The FUSE half of step k: every agent validates its peers' information, fuses and
    /// decides (its command goes to the world); the estimator fuses.
    pub fn fuse(&mut self, k: u64) {
        let n = self.agents.len();
        let n32 = n as u32;
        let mask = all_mask(n);
        let mut accepted = Vec::with_capacity(n);
        for (i, agent) in self.agents.iter_mut().enumerate() {
            let mut seen = 1u64 << i;
            accepted.clear();
            for m in &self.infos {
                if m.sender as usize == i {
                    accepted.extend(self.own[i]);
                } else if let Ok(Some(a)) = inbox::accept_info(m, k, n32, &mut seen) {
                    accepted.push(a);
                }
            }
            let (parts, raw) = split(&accepted);
            let d = agent.decide(k, mask, &parts, &raw, false);
            self.world.set_command(i, d.answer.u1, d.answer.u2);
            self.states[i] = Some(d.to_wire(k, i as u32, 0));
            self.decisions[i] = Some(d);
        }
        let mut seen = 0u64;
        accepted.clear();
        accepted.extend(
            self.infos
                .iter()
                .filter_map(|m| inbox::accept_info(m, k, n32, &mut seen).ok().flatten()),
        );
        let (parts, raw) = split(&accepted);
        let _ = self.estimator.fuse(k, &parts, &raw, false);
    }

    /// The world integrates the commands over one period.
    pub fn advance(&mut self) {
        self.world.advance();
    }

    /// The world's truth.
    pub fn world(&self) -> &World {
        &self.world
    }

    /// Agent i's decision of the last FUSE half (`None` before the first).
    pub fn decision(&self, i: usize) -> Option<&Decision> {
        self.decisions.get(i).and_then(Option::as_ref)
    }

    /// The observations of the last MEASURE half, with the robots' poses, by agent.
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
