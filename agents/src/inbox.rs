//! Acceptance of peer messages: what a receiver refuses before anything reaches the filter.
//!
//! A peer message is rejected (counted by reason, logged by the shell, never fused) when it is
//! non-finite (the reason names the field), carries a non-symmetric or non-positive-semidefinite information matrix or
//! covariance, belongs to another step than the one being fused, is a duplicate of a sender
//! already accepted for that step, or names a sender that is not an agent of the scenario.
//! Receivers sort accepted contributions by sender id, so the fused sum never depends on
//! arrival order.
//!
//! The checks are here; the conversions of what passed them to core values are
//! `standoff_bridge::wire`'s, the inverses of the encoders the senders use.

use standoff_bridge::wire;
use standoff_core::estimation::Gaussian;
use standoff_protocol::msg::{self, Info, State};

/// The field of a peer message a check refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Field {
    /// `Info::i`, the information vector.
    I,
    /// `Info::info`, the information matrix.
    Info,
    /// `Info::origin`, the robot's position when it measured.
    Origin,
    /// `Info::z`, the raw measurement (a component flagged present).
    Z,
    /// `State::phase`.
    Phase,
    /// `State::next` (flagged present).
    Next,
    /// `State::team_mean` (flagged present).
    TeamMean,
    /// `State::team_cov` (flagged present).
    TeamCov,
}

/// Why a peer message was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Reject {
    /// NaN or infinity in the field named.
    NonFinite(Field),
    /// Information matrix or covariance not symmetric / not PSD.
    NotPsd,
    /// For an older step than the one being processed.
    Stale,
    /// For a later step than the one being processed.
    Future,
    /// A second message of the same sender for the same step.
    Duplicate,
    /// The sender id is not an agent of this scenario.
    UnknownSender,
}

impl Reject {
    /// A reason of every counter, in counter order (the non-finite one for any field).
    pub const ALL: [Reject; 6] = [
        Reject::NonFinite(Field::I),
        Reject::NotPsd,
        Reject::Stale,
        Reject::Future,
        Reject::Duplicate,
        Reject::UnknownSender,
    ];

    /// The counter of this reason ([`RejectCounts`]): one for every non-finite field.
    pub fn index(self) -> usize {
        match self {
            Reject::NonFinite(_) => 0,
            Reject::NotPsd => 1,
            Reject::Stale => 2,
            Reject::Future => 3,
            Reject::Duplicate => 4,
            Reject::UnknownSender => 5,
        }
    }

    /// A short name for logs, with the field of a non-finite value.
    pub fn name(self) -> &'static str {
        match self {
            Reject::NonFinite(Field::I) => "non-finite i",
            Reject::NonFinite(Field::Info) => "non-finite info",
            Reject::NonFinite(Field::Origin) => "non-finite origin",
            Reject::NonFinite(Field::Z) => "non-finite z",
            Reject::NonFinite(Field::Phase) => "non-finite phase",
            Reject::NonFinite(Field::Next) => "non-finite next",
            Reject::NonFinite(Field::TeamMean) => "non-finite team_mean",
            Reject::NonFinite(Field::TeamCov) => "non-finite team_cov",
            Reject::NotPsd => "not symmetric PSD",
            Reject::Stale => "stale step",
            Reject::Future => "future step",
            Reject::Duplicate => "duplicate",
            Reject::UnknownSender => "unknown sender",
        }
    }
}

/// Rejection counters by reason.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RejectCounts([u32; 6]);

impl RejectCounts {
    /// Counts one rejection.
    pub fn add(&mut self, r: Reject) {
        self.0[r.index()] += 1;
    }
    /// Total rejections.
    pub fn total(&self) -> u32 {
        self.0.iter().sum()
    }
    /// Count for one reason.
    pub fn get(&self, r: Reject) -> u32 {
        self.0[r.index()]
    }
}

/// Checks an `Info` message for step `step` in a scenario of `n_agents`; `seen` is the bit mask
/// of senders already accepted for this step.
///
/// # Errors
/// The [`Reject`] reason.
pub fn accept_info(m: &Info, step: u64, n_agents: u32, seen: &mut u64) -> Result<Option<Accepted>, Reject> {
    check_sender(m.sender, n_agents)?;
    check_step(m.step, step)?;
    let bit = 1u64 << m.sender;
    if *seen & bit != 0 {
        return Err(Reject::Duplicate);
    }
    if m.valid == 0 {
        *seen |= bit;
        return Ok(None);
    }
    if !m.i.iter().all(|v| v.is_finite()) {
        return Err(Reject::NonFinite(Field::I));
    }
    if !m.info.iter().flatten().all(|v| v.is_finite()) {
        return Err(Reject::NonFinite(Field::Info));
    }
    let contribution = wire::contribution_from_wire(m).map_err(|_| Reject::NotPsd)?;
    let (origin, z) = wire::raw_from_wire(m);
    if !origin.iter().all(|v| v.is_finite()) {
        return Err(Reject::NonFinite(Field::Origin));
    }
    if !(z.range.is_none_or(f64::is_finite) && z.bearing.is_none_or(f64::is_finite)) {
        return Err(Reject::NonFinite(Field::Z));
    }
    *seen |= bit;
    Ok(Some(Accepted {
        contribution,
        origin,
        z,
    }))
}

/// An accepted peer contribution with the raw measurement behind it: an `Info`'s content
/// ([`wire::InfoContent`]) once it passed [`accept_info`].
pub type Accepted = wire::InfoContent;

/// What a receiver keeps of a peer's `State`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PeerState {
    /// Sender id.
    pub sender: u32,
    /// Step of the state.
    pub step: u64,
    /// Phase angle, rad.
    pub phase: f64,
    /// Where the peer will be at `step + 1` ([`State::next`]), when it said.
    pub next: Option<[f64; 2]>,
    /// The peer's team track, when it has one and the receiver asked for it (finite; checked
    /// to be a covariance when used).
    pub track: Option<PeerTrackWire>,
    /// The peer says its track is degraded.
    pub degraded: bool,
}

/// A peer's posterior as it arrived: every entry finite, but not yet checked to be a valid
/// (symmetric, positive definite) covariance. A receiver needs a peer's track only while its
/// own is degraded, so the check (a 4x4 Cholesky factorisation) is made then, by
/// [`PeerTrackWire::gaussian`], instead of for every peer and every step: receiving stays cheap
/// and linear in the messages, and nothing unchecked reaches a filter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PeerTrackWire {
    /// The step of the track (the peer's `team_step`).
    pub step: u64,
    /// Posterior `[x, y, vx, vy]`.
    pub mean: [f64; 4],
    /// Posterior covariance, row-major.
    pub cov: [[f64; 4]; 4],
}

impl PeerTrackWire {
    /// The track as a validated Gaussian.
    ///
    /// # Errors
    /// [`Reject::NotPsd`] when the covariance is not symmetric positive definite.
    pub fn gaussian(&self) -> Result<Gaussian, Reject> {
        wire::gaussian_from_wire(&self.mean, &self.cov).map_err(|_| Reject::NotPsd)
    }
}

impl PeerTrackWire {
    /// The wire form of a track of `step`.
    pub fn new(step: u64, g: &Gaussian) -> Self {
        let (mean, cov) = wire::gaussian_to_wire(g);
        Self { step, mean, cov }
    }
}

/// Checks a peer's `State` (any step up to `latest_step`, which is the newest that may exist):
/// known sender, finite phase, a finite `next` position if it says it has one and, with
/// `with_track`, a finite team track of a step no later than the state's, kept for a check as
/// a covariance when used ([`PeerTrackWire`]). Without `with_track` (the receiver's own track is
/// healthy, so it will not look at peers' tracks this step) the track is not read at all: a
/// receiver then touches only the first cache line of each peer's state.
///
/// # Errors
/// The [`Reject`] reason.
pub fn accept_state(m: &State, latest_step: u64, n_agents: u32, with_track: bool) -> Result<PeerState, Reject> {
    check_sender(m.sender, n_agents)?;
    if m.step > latest_step {
        return Err(Reject::Future);
    }
    if !m.phase.is_finite() {
        return Err(Reject::NonFinite(Field::Phase));
    }
    let next = if m.flags & msg::state_flags::HAS_NEXT != 0 {
        if !m.next.iter().all(|v| v.is_finite()) {
            return Err(Reject::NonFinite(Field::Next));
        }
        Some(m.next)
    } else {
        None
    };
    let track = if with_track && m.flags & msg::state_flags::HAS_TEAM != 0 {
        if m.team_step > m.step {
            return Err(Reject::Future);
        }
        if !m.team_mean.iter().all(|v| v.is_finite()) {
            return Err(Reject::NonFinite(Field::TeamMean));
        }
        if !m.team_cov.iter().flatten().all(|v| v.is_finite()) {
            return Err(Reject::NonFinite(Field::TeamCov));
        }
        Some(PeerTrackWire {
            step: m.team_step,
            mean: m.team_mean,
            cov: m.team_cov,
        })
    } else {
        None
    };
    Ok(PeerState {
        sender: m.sender,
        step: m.step,
        phase: standoff_core::angle::wrap_2pi(m.phase),
        next,
        track,
        degraded: wire::is_degraded(m),
    })
}

fn check_sender(sender: u32, n_agents: u32) -> Result<(), Reject> {
    if sender < n_agents && (sender as usize) < msg::MAX_AGENTS {
        Ok(())
    } else {
        Err(Reject::UnknownSender)
    }
}

fn check_step(got: u64, want: u64) -> Result<(), Reject> {
    match got.cmp(&want) {
        std::cmp::Ordering::Less => Err(Reject::Stale),
        std::cmp::Ordering::Greater => Err(Reject::Future),
        std::cmp::Ordering::Equal => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use standoff_bridge::wire::info_message;
    use standoff_core::estimation::Contribution;
    use standoff_core::nalgebra::{Matrix2, Matrix4, Vector2, Vector4};
    use standoff_core::sensor::Measurement;

    fn info(sender: u32, step: u64, i: [f64; 2], m: [[f64; 2]; 2]) -> Info {
        Info {
            step,
            sender,
            valid: 1,
            i,
            info: m,
            origin: [0.0; 2],
            z: [300.0, 1.0],
            zflags: 3,
            _pad: 0,
        }
    }

    #[test]
    fn info_message_round_trips_through_accept_info() {
        let c = Contribution::new(Vector2::new(1e-3, 2e-3), Matrix2::new(1e-4, 1e-5, 1e-5, 2e-4)).unwrap();
        let a = Accepted {
            contribution: c,
            origin: Vector2::new(10.0, -5.0),
            z: Measurement {
                range: Some(300.0),
                bearing: Some(0.5),
            },
        };
        let mut seen = 0;
        let back = accept_info(&info_message(7, 1, Some(a)), 7, 2, &mut seen).unwrap();
        assert_eq!(back, Some(a));
        assert_eq!(accept_info(&info_message(7, 0, None), 7, 2, &mut seen), Ok(None));
    }

    #[test]
    fn a_decision_round_trips_through_the_wire() {
        let posterior = Gaussian::new(
            Vector4::new(10.0, -3.0, 1.0, 0.5),
            Matrix4::from_diagonal(&Vector4::new(400.0, 300.0, 4.0, 3.0)),
        )
        .unwrap();
        let team = Gaussian::new(
            Vector4::new(11.0, -2.0, 1.5, 0.25),
            Matrix4::from_diagonal(&Vector4::new(200.0, 100.0, 2.0, 1.0)),
        )
        .unwrap();
        let d = crate::agent::Decision {
            answer: standoff_bridge::wire::Answer {
                u1: 20.0,
                u2: 0.1,
                phase: 1.25,
                M: Matrix2::new(300.0, 10.0, 10.0, 150.0),
                posterior: Some(posterior),
                degraded: true,
                reads_peer_tracks: true,
                fused: 2,
                next: Some(Vector2::new(5.0, 6.0)),
                team: Some((6, team)),
            },
            guidance_error: None,
        };
        let wire = d.to_wire(7, 1, 3);
        assert_eq!((wire.rejected, wire.fused, wire.u1, wire.u2), (3, 2, 20.0, 0.1));
        let f = msg::state_flags::HAS_TRACK
            | msg::state_flags::DEGRADED
            | msg::state_flags::READS_PEER_TRACKS
            | msg::state_flags::HAS_TEAM
            | msg::state_flags::HAS_NEXT;
        assert_eq!(wire.flags, f);
        assert_eq!(accept_state(&wire, 7, 2, true), Ok(d.as_peer_state(1, 7)));
        // Without the track (a healthy receiver), only the phase and the flags come through.
        let lean = accept_state(&wire, 7, 2, false).unwrap();
        assert_eq!(lean.track, None);
        assert_eq!((lean.phase, lean.degraded, lean.next), (1.25, true, Some([5.0, 6.0])));
        // The track checked when it is needed is the team track of its own step, bit for bit.
        let peer = d.as_peer_state(1, 7).track.unwrap();
        assert_eq!((peer.step, peer.gaussian()), (6, Ok(team)));
        // A team track said to be of a later step than its state cannot be genuine.
        let mut forged = wire;
        forged.team_step = 8;
        assert_eq!(accept_state(&forged, 9, 2, true), Err(Reject::Future));
    }

    #[test]
    fn rejects_every_bad_kind() {
        let good = [[1e-4, 0.0], [0.0, 2e-4]];
        let mut seen = 0;
        assert!(
            accept_info(&info(0, 5, [1.0, 2.0], good), 5, 2, &mut seen)
                .unwrap()
                .is_some()
        );
        assert_eq!(
            accept_info(&info(0, 5, [1.0, 2.0], good), 5, 2, &mut seen),
            Err(Reject::Duplicate)
        );
        let mut s = 0;
        assert_eq!(
            accept_info(&info(1, 5, [f64::NAN, 2.0], good), 5, 2, &mut s),
            Err(Reject::NonFinite(Field::I))
        );
        assert_eq!(
            accept_info(&info(1, 5, [1.0, 2.0], [[1.0, 0.5], [0.0, 1.0]]), 5, 2, &mut s),
            Err(Reject::NotPsd)
        );
        assert_eq!(
            accept_info(&info(1, 5, [1.0, 2.0], [[-1.0, 0.0], [0.0, 1.0]]), 5, 2, &mut s),
            Err(Reject::NotPsd)
        );
        assert_eq!(
            accept_info(&info(1, 4, [1.0, 2.0], good), 5, 2, &mut s),
            Err(Reject::Stale)
        );
        assert_eq!(
            accept_info(&info(1, 6, [1.0, 2.0], good), 5, 2, &mut s),
            Err(Reject::Future)
        );
        assert_eq!(
            accept_info(&info(9, 5, [1.0, 2.0], good), 5, 2, &mut s),
            Err(Reject::UnknownSender)
        );
        assert_eq!(
            accept_info(&info(64, 5, [1.0, 2.0], good), 5, 80, &mut s),
            Err(Reject::UnknownSender)
        );
        let mut bad_raw = info(1, 5, [1.0, 2.0], good);
        bad_raw.z = [f64::INFINITY, 1.0];
        assert_eq!(accept_info(&bad_raw, 5, 2, &mut s), Err(Reject::NonFinite(Field::Z)));
        assert_eq!(s, 0, "nothing bad was marked as seen");
        // The log line names the field that was not finite.
        assert_eq!(Reject::NonFinite(Field::Z).name(), "non-finite z");
        let mut bad_origin = info(1, 5, [1.0, 2.0], good);
        bad_origin.origin = [0.0, f64::NAN];
        assert_eq!(
            accept_info(&bad_origin, 5, 2, &mut s),
            Err(Reject::NonFinite(Field::Origin))
        );
    }
}
