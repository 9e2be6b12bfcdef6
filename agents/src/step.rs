//! What the role shells ask of a step: the traits [`AgentStep`] and [`EstimatorStep`] (with
//! their common part [`Step`]), each implemented by the real step and by a null step.
//!
//! The shells (`shell/`) are generic over these traits and monomorphised, so the kind is chosen
//! once, when the process starts ([`standoff_protocol::msg::StepKind`]), and no step pays for a
//! branch on it. The real steps are [`Agent`] (measure, fuse, ellipse, phase, guidance) and
//! [`Estimator`] (the same filter without a body). The null step ([`NullStep`], one for both
//! roles) is the IPC floor of `standoff scale`: the same shell, services, QoS,
//! messages (same types and sizes), wake-ups and waits, with the math taken out. It answers
//! every step with zero content of the real shape (a zero information, a state without a track,
//! a zero track), never reads peer tracks or raw measurements, and checks nothing: whatever the
//! shell validates (the inbox's trust boundary) it validates for both kinds alike.
//!
//! Invariants: a null step never asks the shell for work the real step would not (it never
//! wants peer tracks, so it keeps the one-barrier path of a healthy swarm), and a real step's
//! results are bit-identical to the agents' before these traits existed (the same calls in the
//! same order).

use standoff_bridge::wire::{self, Answer, InfoContent};
use standoff_core::estimation::{Contribution, EstimationError};
use standoff_core::nalgebra::{Matrix2, Vector2};
use standoff_core::sensor::Measurement;
use standoff_protocol::msg::{ESTIMATOR_ID, Obs, State, StepKind, Track};
use standoff_protocol::scenario::Scenario;

use crate::agent::{Agent, Prev};
use crate::config;
use crate::filter::{PeerTrack, TrackFilter};
use crate::inbox::PeerState;
use crate::peers::PeerBook;

/// Why a step could not be built from the scenario.
#[derive(Debug, thiserror::Error)]
pub enum StepError {
    /// The scenario has no agent of this id.
    #[error("agent:{id} does not exist (the scenario has {agents} agents)")]
    NoSuchAgent {
        /// The id asked for.
        id: u32,
        /// Agents in the scenario.
        agents: usize,
    },
    /// The filter's configuration cannot be built.
    #[error("filter configuration: {0}")]
    Filter(#[from] EstimationError),
}

/// What the FUSE half of a step gets from its shell.
#[derive(Debug, Clone, Copy)]
pub struct FuseInput<'a> {
    /// The step k.
    pub step: u64,
    /// The agents taking part in step k (the FUSE tick's alive mask).
    pub alive_mask: u64,
    /// The accepted contributions of the listed contributors, in sender order.
    pub parts: &'a [Contribution],
    /// Their raw measurements, filled only when [`Step::wants_raw`].
    pub raw: &'a [(Vector2<f64>, Measurement)],
    /// A listed contributor's message did not arrive.
    pub missed: bool,
    /// The shell's count of refused peer messages so far.
    pub rejected: u32,
}

/// What the agent and the estimator shells both ask of their step.
pub trait Step {
    /// The kind every hello of the role announces.
    const KIND: StepKind;

    /// Whether the MEASURE half of `step` merges the peers' tracks: the shell then reads and
    /// checks them, and measures only after the world's state relay.
    fn wants_peer_tracks(&self, step: u64) -> bool;

    /// Whether the FUSE half reads the contributors' raw measurements (the shell then collects
    /// them).
    fn wants_raw(&self) -> bool;

    /// Records a peer's state that passed the inbox.
    fn observe_peer(&mut self, s: PeerState);
}

/// An agent's step: the MEASURE half from its observation, the FUSE half to its answer.
pub trait AgentStep: Step + Sized {
    /// Agent `id`'s step for scenario `s` (the shell has checked that the agent exists).
    ///
    /// # Errors
    /// [`StepError`] when the scenario's parameters do not make a step.
    fn build(s: &Scenario, id: u32) -> Result<Self, StepError>;

    /// The MEASURE half of the observation's step: the own information to broadcast, `None`
    /// when the measurement carries none.
    ///
    /// # Errors
    /// [`EstimationError`] from the prediction; the agent then broadcasts no information.
    fn measure_obs(&mut self, o: &Obs) -> Result<Option<InfoContent>, EstimationError>;

    /// The FUSE half: fuse the listed contributions, decide, and answer.
    fn answer(&mut self, f: &FuseInput<'_>) -> State;

    /// Latency 1, the whole step of the observation `o` (step k = `f.step`): fuse the team's
    /// information of k - 1 (`f.parts`, the own included; empty at k = 0), measure k, decide;
    /// returns the own information of k to broadcast and the answer.
    fn one_wake(&mut self, o: &Obs, f: &FuseInput<'_>) -> (Option<InfoContent>, State);
}

/// The estimator's step: predict at MEASURE, fuse into the published track at FUSE.
pub trait EstimatorStep: Step + Sized {
    /// The estimator's step for scenario `s`.
    ///
    /// # Errors
    /// [`StepError`] when the scenario's parameters do not make a filter.
    fn build(s: &Scenario) -> Result<Self, StepError>;

    /// The MEASURE half of `step`: merge the peers' tracks when degraded, then predict;
    /// `refused` hears of every peer track that is not a valid covariance.
    ///
    /// # Errors
    /// [`EstimationError`] from the prediction or the merge.
    fn predict(&mut self, step: u64, refused: impl FnMut(u32)) -> Result<(), EstimationError>;

    /// The FUSE half: the track after fusing the listed contributions.
    ///
    /// # Errors
    /// [`EstimationError`] when there is no track to publish.
    fn track(&mut self, f: &FuseInput<'_>) -> Result<Track, EstimationError>;
}

impl Step for Agent {
    const KIND: StepKind = StepKind::Full;

    fn wants_peer_tracks(&self, step: u64) -> bool {
        self.filter().wants_peer_tracks(step)
    }

    fn wants_raw(&self) -> bool {
        self.filter().wants_raw()
    }

    fn observe_peer(&mut self, s: PeerState) {
        Agent::observe_peer(self, s);
    }
}

impl AgentStep for Agent {
    fn build(s: &Scenario, id: u32) -> Result<Self, StepError> {
        let params = config::agent_params(s, id).ok_or(StepError::NoSuchAgent {
            id,
            agents: s.agents.len(),
        })?;
        Ok(Agent::new(params, TrackFilter::new(config::filter_config(s)?)))
    }

    fn measure_obs(&mut self, o: &Obs) -> Result<Option<InfoContent>, EstimationError> {
        let (pose, z) = wire::obs_from_wire(o);
        let (_, contribution) = self.measure(o.step, pose, &z)?;
        Ok(contribution.map(|contribution| InfoContent {
            contribution,
            origin: pose.position(),
            z,
        }))
    }

    fn answer(&mut self, f: &FuseInput<'_>) -> State {
        let d = self.decide(f.step, f.alive_mask, f.parts, f.raw, f.missed);
        d.to_wire(f.step, self.params().id, f.rejected + self.bad_tracks())
    }

    fn one_wake(&mut self, o: &Obs, f: &FuseInput<'_>) -> (Option<InfoContent>, State) {
        let (pose, z) = wire::obs_from_wire(o);
        let prev = Prev {
            parts: f.parts,
            raw: f.raw,
            missed: f.missed,
        };
        let (c, d) = self.step_one(o.step, pose, &z, f.alive_mask, prev);
        let info = c.map(|contribution| InfoContent {
            contribution,
            origin: pose.position(),
            z,
        });
        (
            info,
            d.to_wire(o.step, self.params().id, f.rejected + self.bad_tracks()),
        )
    }
}

/// The estimator's real step: the agents' filter and peer book, without a body.
#[derive(Debug, Clone)]
pub struct Estimator {
    filter: TrackFilter,
    peers: PeerBook,
    /// Scratch: the peer tracks of this step, in id order (allocated once).
    tracks: Vec<PeerTrack>,
}

impl Estimator {
    /// An estimator with no track yet.
    pub fn new(filter: TrackFilter) -> Self {
        Self {
            filter,
            peers: PeerBook::new(),
            tracks: Vec::with_capacity(standoff_protocol::msg::MAX_AGENTS),
        }
    }

    /// The filter.
    pub fn filter(&self) -> &TrackFilter {
        &self.filter
    }
}

impl Step for Estimator {
    const KIND: StepKind = StepKind::Full;

    fn wants_peer_tracks(&self, step: u64) -> bool {
        self.filter.wants_peer_tracks(step)
    }

    fn wants_raw(&self) -> bool {
        self.filter.wants_raw()
    }

    fn observe_peer(&mut self, s: PeerState) {
        self.peers.observe(s);
    }
}

impl EstimatorStep for Estimator {
    fn build(s: &Scenario) -> Result<Self, StepError> {
        Ok(Estimator::new(TrackFilter::new(config::filter_config(s)?)))
    }

    fn predict(&mut self, step: u64, refused: impl FnMut(u32)) -> Result<(), EstimationError> {
        self.tracks.clear();
        if self.filter.wants_peer_tracks(step) {
            self.peers.tracks_into(&mut self.tracks, refused);
        }
        self.filter.begin_step(step, &self.tracks).map(|_| ())
    }

    fn track(&mut self, f: &FuseInput<'_>) -> Result<Track, EstimationError> {
        let g = self.filter.fuse(f.step, f.parts, f.raw, f.missed)?;
        Ok(wire::track_message(f.step, f.parts.len() as u32, &g))
    }
}

/// The null step of both roles: for an agent a zero information for every observation and
/// a state without a track (command, phase and ellipse zero) for every FUSE; for the estimator
/// a zero track of every step.
#[derive(Debug, Clone, Copy)]
pub struct NullStep {
    /// The information it broadcasts: zero, which passes every receiver's checks as a real
    /// one does (finite, symmetric PSD), with no raw measurement.
    info: InfoContent,
    /// The blank answer, built once: a step only stamps it.
    blank: State,
}

impl NullStep {
    /// The null step of the node with sender id `id`.
    pub fn new(id: u32) -> Self {
        let blank = Answer {
            u1: 0.0,
            u2: 0.0,
            phase: 0.0,
            M: Matrix2::zeros(),
            posterior: None,
            degraded: false,
            reads_peer_tracks: false,
            fused: 0,
            next: None,
            team: None,
        };
        Self {
            info: InfoContent {
                contribution: Contribution::zero(),
                origin: Vector2::zeros(),
                z: Measurement {
                    range: None,
                    bearing: None,
                },
            },
            blank: wire::state_message(0, id, &blank, 0),
        }
    }
}

impl Step for NullStep {
    const KIND: StepKind = StepKind::Null;

    fn wants_peer_tracks(&self, _step: u64) -> bool {
        false
    }

    fn wants_raw(&self) -> bool {
        false
    }

    fn observe_peer(&mut self, _s: PeerState) {}
}

impl AgentStep for NullStep {
    fn build(_s: &Scenario, id: u32) -> Result<Self, StepError> {
        Ok(NullStep::new(id))
    }

    fn measure_obs(&mut self, _o: &Obs) -> Result<Option<InfoContent>, EstimationError> {
        Ok(Some(self.info))
    }

    fn answer(&mut self, f: &FuseInput<'_>) -> State {
        // The shell's own counts (contributions received, messages refused) stay true: they
        // show that the floor carried the swarm's messages.
        State {
            step: f.step,
            fused: f.parts.len() as u32,
            rejected: f.rejected,
            ..self.blank
        }
    }

    fn one_wake(&mut self, o: &Obs, f: &FuseInput<'_>) -> (Option<InfoContent>, State) {
        let st = State {
            step: o.step,
            fused: f.parts.len() as u32,
            rejected: f.rejected,
            ..self.blank
        };
        (Some(self.info), st)
    }
}

impl EstimatorStep for NullStep {
    fn build(_s: &Scenario) -> Result<Self, StepError> {
        Ok(NullStep::new(ESTIMATOR_ID))
    }

    fn predict(&mut self, _step: u64, _refused: impl FnMut(u32)) -> Result<(), EstimationError> {
        Ok(())
    }

    fn track(&mut self, f: &FuseInput<'_>) -> Result<Track, EstimationError> {
        Ok(Track {
            step: f.step,
            sender: ESTIMATOR_ID,
            fused: f.parts.len() as u32,
            mean: [0.0; 4],
            cov: [[0.0; 4]; 4],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::inbox::{accept_info, accept_state};
    use standoff_protocol::msg::{Info, obs_flags};
    use standoff_protocol::scenario::{embedded, load};

    fn obs(step: u64) -> Obs {
        Obs {
            step,
            agent: 1,
            flags: obs_flags::RANGE | obs_flags::BEARING,
            pose: [800.0, 800.0, 0.0],
            range: 1100.0,
            bearing: -2.3,
        }
    }

    /// The null agent's messages have the real ones' shape and pass every receiver's checks.
    #[test]
    fn null_messages_pass_the_inbox() {
        let mut null = NullStep::new(1);
        let info: Info = wire::info_message(3, 1, null.measure_obs(&obs(3)).expect("no math to fail"));
        let mut seen = 0;
        assert_eq!(accept_info(&info, 3, 2, &mut seen), Ok(Some(null.info)));
        let parts = [Contribution::zero(); 2];
        let fuse = FuseInput {
            step: 3,
            alive_mask: 0b11,
            parts: &parts,
            raw: &[],
            missed: false,
            rejected: 4,
        };
        let st = null.answer(&fuse);
        assert_eq!((st.step, st.sender, st.fused, st.rejected, st.flags), (3, 1, 2, 4, 0));
        let peer = accept_state(&st, 3, 2, true).expect("accepted");
        assert_eq!((peer.track, peer.degraded, peer.phase), (None, false, 0.0));
        assert!(!null.wants_peer_tracks(0) && !null.wants_raw());
        let t = NullStep::new(ESTIMATOR_ID).track(&fuse).expect("a track");
        assert_eq!((t.step, t.sender, t.fused), (3, ESTIMATOR_ID, 2));
        assert_eq!(<NullStep as Step>::KIND, StepKind::Null);
        assert_eq!(<Agent as Step>::KIND, StepKind::Full);
    }

    /// The real agent's step through the trait is the agent's own `measure` and `decide`.
    #[test]
    fn the_real_step_is_the_agent() {
        let s = load(embedded("paper").expect("paper")).expect("valid");
        assert!(matches!(
            <Agent as AgentStep>::build(&s, 2),
            Err(StepError::NoSuchAgent { id: 2, agents: 2 })
        ));
        let mut via_trait = <Agent as AgentStep>::build(&s, 1).expect("agent 1");
        let mut direct = Agent::new(
            config::agent_params(&s, 1).expect("agent 1"),
            TrackFilter::new(config::filter_config(&s).expect("filter")),
        );
        let own = via_trait.measure_obs(&obs(0)).expect("measured").expect("information");
        let (pose, z) = wire::obs_from_wire(&obs(0));
        let (_, c) = direct.measure(0, pose, &z).expect("measured");
        assert_eq!(Some(own.contribution), c);
        let raw = [(own.origin, own.z)];
        let fuse = FuseInput {
            step: 0,
            alive_mask: 0b10,
            parts: &[own.contribution],
            raw: &raw,
            missed: false,
            rejected: 0,
        };
        let st = via_trait.answer(&fuse);
        let d = direct.decide(0, 0b10, &[own.contribution], &raw, false);
        assert_eq!(format!("{st:?}"), format!("{:?}", d.to_wire(0, 1, 0)));
    }
}
