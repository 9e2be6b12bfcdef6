//! One robot agent as a pure state machine: `measure` and `decide` are the two halves of a
//! lockstep step; the process shell (`shell.rs`) only moves messages in and out.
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
use standoff_core::estimation::{Contribution, EstimationError};
use standoff_core::field::{self, GuidanceParams};
use standoff_core::kinematics::{Limits, Pose};
use standoff_core::nalgebra::{Matrix2, Vector2};
use standoff_core::phase::{self, PhaseParams};
use standoff_core::sensor::Measurement;
use standoff_protocol::msg::{MAX_AGENTS, State};

use crate::filter::{BeginReport, PeerTrack, TrackFilter};
use crate::inbox::PeerState;
use crate::peers::PeerBook;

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
            track: self.answer.posterior.map(Into::into),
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
    /// Scratch for [`Agent::decide`]: the live peers' phases of this step, in id order.
    peer_phases: Vec<f64>,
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

    /// Second half of step k: fuse the accepted contributions (sorted by sender id) and decide
    /// the command. `alive_mask` lists the agents taking part in step k; `missed` says that a
    /// listed contributor's message did not reach this agent.
    pub fn decide(
        &mut self,
        step: u64,
        alive_mask: u64,
        parts: &[Contribution],
        raw: &[(Vector2<f64>, Measurement)],
        missed: bool,
    ) -> Decision {
        let fused = parts.len() as u32;
        let post = self.filter.fuse(step, parts, raw, missed).ok();
        let degraded = self.filter.degraded(step + 1);
        let reads_peer_tracks = self.filter.wants_peer_tracks(step + 1);
        let p = &self.params;
        let answer = |u1: f64, u2: f64, phase: f64, M: Matrix2<f64>| Answer {
            u1,
            u2,
            phase,
            M,
            posterior: post,
            degraded,
            reads_peer_tracks,
            fused,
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
        let own_phase = match phase::phase_angle(&M, x_r) {
            Ok(a) => a,
            Err(e) => return hold(format!("phase: {e}"), f64::NAN, M),
        };
        // Live peers' latest phases, in id order (the ring itself is ordered by phase). The own
        // state is never recorded (`observe_peer`), so the book holds peers only.
        self.peer_phases.clear();
        self.peer_phases.extend(self.peers.phases(alive_mask));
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
