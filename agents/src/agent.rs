//! One robot agent as a pure state machine: `step_one` is a whole lockstep step with a radio
//! latency of one period (`[comms] latency = 1`), `measure` and `decide` the two halves of one
//! with instant fusion (latency 0); the process shell (`shell/`) only moves messages in and out.
//!
//! The agent sees its own pose and its own noisy measurement only (never truth), fuses every
//! peer contribution the world's FUSE tick lists, builds its loiter ellipse from its own
//! covariance (eqs 20-22), and chooses its speed from the phases of its live peers (eq 18 and
//! the N-robot ring) and its heading from the elliptical field (eqs 10, 16, 17, 4).
//!
//! The steady-state step does not allocate: the peer tracks handed to the filter and the peer
//! phases handed to the phase law are gathered into scratch buffers owned by the agent, sized
//! for [`MAX_AGENTS`] at construction and refilled every step. Only the first fix (the filter's
//! initialisation) and the fallback paths that explain a failure in a `String` allocate. The
//! peers are kept in a [`PeerBook`], which visits only the peers actually heard from, never all
//! `MAX_AGENTS` slots: the step's work is linear in the messages received.
#![allow(non_snake_case)]

use standoff_bridge::wire::{self, Answer};
use standoff_core::ellipse;
use standoff_core::estimation::{Contribution, EstimationError, Gaussian};
use standoff_core::field::{self, GuidanceParams};
use standoff_core::kinematics::{self, Limits, Pose};
use standoff_core::nalgebra::{Matrix2, Vector2};
use standoff_core::phase::{self, PhaseParams};
use standoff_core::sensor::Measurement;
use standoff_protocol::msg::{MAX_AGENTS, State};

use crate::filter::{BeginReport, PeerTrack, TrackFilter};
use crate::inbox::{PeerState, PeerTrackWire};
use crate::peers::{PeerAt, PeerBook};

/// Which loiter pattern the agent builds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pattern {
    /// Eq (22).
    Paper,
    /// Grown to a true offset bound (erratum 12).
    Guaranteed,
}

/// Everything fixed about one agent for a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AgentParams {
    /// Agent id.
    pub id: u32,
    /// Speed and turn limits (eq 2).
    pub limits: Limits,
    /// Nominal airspeed v0.
    pub v0: f64,
    /// Guidance gains.
    pub guidance: GuidanceParams,
    /// Phase control gains.
    pub phase: PhaseParams,
    /// Confidence scale n_sigma (eq 19).
    pub n_sigma: f64,
    /// Standoff distance r_off.
    pub r_off: f64,
    /// Pattern construction.
    pub pattern: Pattern,
    /// Known wind.
    pub wind: Vector2<f64>,
    /// Control period, s.
    pub ts: f64,
}

/// The agent's answer for one step.
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    /// What the `State` message carries: command, phase, ellipse, posterior, flags.
    pub answer: Answer,
    /// A guidance failure that forced the fallback command (hold heading at v0).
    pub guidance_error: Option<String>,
}

impl Decision {
    /// The `State` message an agent publishes with this decision for `step` (the inverse of
    /// [`crate::inbox::accept_state`], by way of [`wire::state_message`]); `rejected` is the
    /// sender's count of refused peer messages.
    pub fn to_wire(&self, step: u64, sender: u32, rejected: u32) -> State {
        wire::state_message(step, sender, &self.answer, rejected)
    }

    /// What a peer keeps of this decision when it receives it intact (in-process swarms and
    /// tests, where no wire is crossed).
    pub fn as_peer_state(&self, sender: u32, step: u64) -> PeerState {
        PeerState {
            sender,
            step,
            phase: self.answer.phase,
            next: self.answer.next.map(|p| [p.x, p.y]),
            track: self.answer.team.map(|(k, g)| PeerTrackWire::new(k, &g)),
            degraded: self.answer.degraded,
        }
    }
}

/// The state of one agent.
#[derive(Debug, Clone)]
pub struct Agent {
    params: AgentParams,
    filter: TrackFilter,
    /// Latest state of each peer (never this agent's own).
    peers: PeerBook,
    pose: Option<Pose>,
    /// Scratch for [`Agent::measure`]: the peer tracks of this step, in id order.
    tracks: Vec<PeerTrack>,
    /// Scratch for [`Agent::decide`]: the live peers' phases of this step, in id order (with
    /// latency 1 only the two the phase law reads).
    peer_phases: Vec<f64>,
    /// Scratch for [`Agent::step_one`]: the live peers' places in circle coordinates.
    peer_xp: Vec<Vector2<f64>>,
    /// Peer tracks refused when they were needed (not a valid covariance).
    bad_tracks: u32,
}

impl Agent {
    /// A fresh agent (no track; it initialises from its first fused fix or a peer's track).
    pub fn new(params: AgentParams, filter: TrackFilter) -> Self {
        Self {
            params,
            filter,
            peers: PeerBook::new(),
            pose: None,
            tracks: Vec::with_capacity(MAX_AGENTS),
            peer_phases: Vec::with_capacity(MAX_AGENTS),
            peer_xp: Vec::with_capacity(MAX_AGENTS),
            bad_tracks: 0,
        }
    }

    /// Peer tracks refused so far because they were not a valid covariance (checked only when
    /// this agent needed them, see [`crate::inbox::PeerTrackWire`]).
    pub fn bad_tracks(&self) -> u32 {
        self.bad_tracks
    }

    /// Parameters.
    pub fn params(&self) -> &AgentParams {
        &self.params
    }

    /// The filter.
    pub fn filter(&self) -> &TrackFilter {
        &self.filter
    }

    /// Records a peer's state (phase and track); only a newer state replaces an older one.
    pub fn observe_peer(&mut self, s: PeerState) {
        if s.sender == self.params.id {
            return;
        }
        self.peers.observe(s);
    }

    /// First half of step k: predict (merging peer tracks if degraded), then turn the own
    /// measurement into information to broadcast. `None` when the measurement carries none.
    ///
    /// # Errors
    /// [`EstimationError`] from the prediction; the agent then has no prior for the step.
    pub fn measure(
        &mut self,
        step: u64,
        pose: Pose,
        z: &Measurement,
    ) -> Result<(BeginReport, Option<Contribution>), EstimationError> {
        self.pose = Some(pose);
        self.tracks.clear();
        if self.filter.wants_peer_tracks(step) {
            // A refused track is counted once: the state keeps its phase, loses the track.
            let bad = &mut self.bad_tracks;
            self.peers.tracks_into(&mut self.tracks, |_| *bad += 1);
        }
        let report = self.filter.begin_step(step, &self.tracks)?;
        let c = if z.is_empty() {
            None
        } else {
            self.filter.contribution(pose.position(), z).ok()
        };
        Ok((report, c))
    }

    /// Second half of step k (latency 0): fuse the accepted contributions (sorted by sender id)
    /// and decide the command. `alive_mask` lists the agents taking part in step k; `missed`
    /// says that a listed contributor's message did not reach this agent.
    pub fn decide(
        &mut self,
        step: u64,
        alive_mask: u64,
        parts: &[Contribution],
        raw: &[(Vector2<f64>, Measurement)],
        missed: bool,
    ) -> Decision {
        let post = self.filter.fuse(step, parts, raw, missed).ok();
        let team = post.map(|g| (step, g));
        self.steer(step, alive_mask, post, team, parts.len() as u32, Peers::Phases)
    }

    /// One whole step k with latency 1: fuse the team's information of k - 1 (`prev`, every
    /// contributor's, the own included, sorted by sender id) into the team track, predict it
    /// to k, add the own measurement of k for the guidance track, and decide from the peers'
    /// positions at k (what they said of k in their states of k - 1). Returns the own
    /// contribution of k, to broadcast, and the decision.
    ///
    /// A team step of k - 1 that reads peer tracks (degraded) first re-predicts k - 1 from
    /// the own track of k - 2 merged with the peers' team tracks of k - 2 (they arrive with
    /// their states of k - 1); the information of k - 1 then goes onto that base. With full
    /// communication every team track is the same, the merge is the identity, and every
    /// agent's team track is the centralized filter's.
    pub fn step_one(
        &mut self,
        step: u64,
        pose: Pose,
        z: &Measurement,
        alive_mask: u64,
        prev: Prev<'_>,
    ) -> (Option<Contribution>, Decision) {
        self.pose = Some(pose);
        let mut fused = 0;
        // Step 0 has no step before it (its `prev` is empty).
        if let Some(k1) = step.checked_sub(1) {
            self.tracks.clear();
            if self.filter.wants_peer_tracks(k1) {
                let bad = &mut self.bad_tracks;
                self.peers.tracks_into(&mut self.tracks, |_| *bad += 1);
            }
            // The prediction of k - 1 stands unless peer tracks change its base or this agent
            // did not predict k - 1 itself (it rejoins).
            let begun = self.tracks.is_empty() && self.filter.prior_step() == Some(k1);
            if begun || self.filter.begin_step(k1, &self.tracks).is_ok() {
                let _ = self.filter.fuse(k1, prev.parts, prev.raw, prev.missed);
                fused = prev.parts.len() as u32;
            }
        }
        let team = self.filter.posterior().copied();
        let c = match self.filter.begin_step(step, &[]) {
            Ok(_) if !z.is_empty() => self.filter.contribution(pose.position(), z).ok(),
            _ => None,
        };
        let guide = self.filter.local(c.as_ref().map(|c| (c, (pose.position(), *z)))).ok();
        (c, self.steer(step, alive_mask, guide, team, fused, Peers::Positions))
    }

    /// Ellipse, phase control and guidance from the guidance track `post`, with the team track
    /// `team` and the count `fused` for the answer; the peers' places on the ring come as
    /// `peers` says.
    fn steer(
        &mut self,
        step: u64,
        alive_mask: u64,
        post: Option<Gaussian>,
        team: Option<(u64, Gaussian)>,
        fused: u32,
        peers: Peers,
    ) -> Decision {
        let degraded = self.filter.degraded(step + 1);
        let reads_peer_tracks = self.filter.wants_peer_tracks(step + 1);
        let p = &self.params;
        let next = |u1: f64, u2: f64| {
            self.pose
                .map(|pose| kinematics::arc(&pose, u1, u2, p.wind, p.ts).position())
                .filter(|n| n.iter().all(|v| v.is_finite()))
        };
        let answer = |u1: f64, u2: f64, phase: f64, M: Matrix2<f64>| Answer {
            u1,
            u2,
            phase,
            M,
            posterior: post,
            degraded,
            reads_peer_tracks,
            fused,
            next: next(u1, u2),
            team,
        };
        let hold = |why: String, phase: f64, M: Matrix2<f64>| Decision {
            answer: answer(p.v0, 0.0, phase, M),
            guidance_error: Some(why),
        };
        let (Some(pose), Some(g)) = (self.pose, post) else {
            return hold("no track yet".into(), f64::NAN, Matrix2::zeros());
        };
        let P_pos = g.position_cov();
        let M = match p.pattern {
            Pattern::Paper => ellipse::loiter_transform(&P_pos, p.n_sigma, p.r_off),
            Pattern::Guaranteed => ellipse::guaranteed_transform(&P_pos, p.n_sigma, p.r_off),
        };
        let M = match M {
            Ok(M) => M,
            Err(e) => return hold(format!("ellipse: {e}"), f64::NAN, Matrix2::zeros()),
        };
        let x_r = pose.position() - g.position();
        let own_xp = match phase::circle_coordinates(&M, x_r) {
            Ok(xp) => xp,
            Err(e) => return hold(format!("phase: {e}"), f64::NAN, M),
        };
        let own_phase = phase::angle_of(own_xp);
        // Live peers' phases, in id order (the ring itself is ordered by phase). The own state
        // is never recorded (`observe_peer`), so the book holds peers only.
        self.peer_phases.clear();
        match peers {
            Peers::Phases => self.peer_phases.extend(self.peers.phases(alive_mask)),
            Peers::Positions => {
                // Each live peer's place on the ring in circle coordinates; the phase law reads
                // only the nearest ahead and behind, so only they need their angle.
                let centre = g.position();
                self.peer_xp.clear();
                self.peer_xp
                    .extend(self.peers.at_step(alive_mask, step).filter_map(|at| match at {
                        PeerAt::Position(x) => phase::circle_coordinates(&M, Vector2::from(x) - centre).ok(),
                        PeerAt::Phase(a) => Some(Vector2::new(a.cos(), a.sin())),
                    }));
                if let Some((ahead, behind)) = phase::ring_neighbours(own_xp, &self.peer_xp) {
                    self.peer_phases.push(phase::angle_of(self.peer_xp[ahead]));
                    if self.peer_xp.len() > 1 {
                        self.peer_phases.push(phase::angle_of(self.peer_xp[behind]));
                    }
                }
            }
        }
        let v = phase::phase_speed(own_phase, &self.peer_phases, &p.phase, p.v0, &p.limits);
        match field::guidance(
            &pose,
            g.position(),
            g.velocity(),
            p.wind,
            &M,
            v,
            &p.limits,
            &p.guidance,
            p.ts,
        ) {
            Ok(c) => Decision {
                answer: answer(c.u1, c.u2, own_phase, M),
                guidance_error: None,
            },
            Err(e) => hold(format!("guidance: {e}"), own_phase, M),
        }
    }
}

/// The team's information of the previous step, as [`Agent::step_one`] fuses it.
#[derive(Debug, Clone, Copy)]
pub struct Prev<'a> {
    /// The accepted contributions of the listed contributors, the own included, in sender order.
    pub parts: &'a [Contribution],
    /// Their raw measurements (read only by a filter without a prediction).
    pub raw: &'a [(Vector2<f64>, Measurement)],
    /// A listed contributor's message did not arrive.
    pub missed: bool,
}

/// Where the phase law finds its peers on the ring.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Peers {
    /// Their broadcast phases of the previous step (latency 0).
    Phases,
    /// Their positions at this step, read on the own ellipse (latency 1).
    Positions,
}
