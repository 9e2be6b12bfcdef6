//! Every conversion between a wire message (`standoff_protocol::msg`) and the core's values,
//! written once: each encoder here has its decoder beside it, documented as its inverse and
//! held to it by a round-trip test.
//!
//! Invariants:
//! - matrices cross the wire row-major in plain arrays (`[[f64; 2]; 2]`, `[[f64; 4]; 4]`), the
//!   target state in the order `[x, y, vx, vy]` (erratum 5);
//! - an absent optional component travels as NaN with its presence bit cleared
//!   ([`obs_flags`]), so a receiver never reads a stale number as a measurement;
//! - every function is pure and allocation-free, cheap enough for every message of every step.
//!
//! Deliberately not here: deciding whether a peer's message may be trusted (finite, symmetric,
//! PSD, stale, duplicate, unknown sender): that is the receivers' trust boundary
//! (`agents/src/inbox.rs`), which calls these decoders once a message has passed its checks.
//! The decoders that build a checked core type (a [`Gaussian`], a [`Contribution`]) return the
//! core's own error for content that type refuses.
#![allow(non_snake_case)]

use standoff_core::estimation::{Contribution, EstimationError, Gaussian};
use standoff_core::kinematics::Pose;
use standoff_core::nalgebra::{Matrix2, Matrix4, Vector2, Vector4};
use standoff_core::sensor::Measurement;
use standoff_protocol::msg::{self, ESTIMATOR_ID, Info, Obs, State, TelemetryRow, Track, obs_flags, state_flags};

/// A pose as the wire's `[x, y, psi]` (m, m, rad); the inverse of [`pose_from_wire`].
pub fn pose_to_wire(p: &Pose) -> [f64; 3] {
    [p.x, p.y, p.psi]
}

/// The pose of the wire's `[x, y, psi]`; the inverse of [`pose_to_wire`].
pub fn pose_from_wire(w: &[f64; 3]) -> Pose {
    Pose {
        x: w[0],
        y: w[1],
        psi: w[2],
    }
}

/// A 2x2 matrix as the wire's row-major array; the inverse of [`matrix2_from_wire`].
pub fn matrix2_to_wire(m: &Matrix2<f64>) -> [[f64; 2]; 2] {
    [[m[(0, 0)], m[(0, 1)]], [m[(1, 0)], m[(1, 1)]]]
}

/// The 2x2 matrix of the wire's row-major array; the inverse of [`matrix2_to_wire`].
pub fn matrix2_from_wire(w: &[[f64; 2]; 2]) -> Matrix2<f64> {
    Matrix2::from_row_slice(&msg::flat2(w))
}

/// A target estimate as the wire's `(mean [x, y, vx, vy], row-major covariance)`; the inverse
/// of [`gaussian_from_wire`].
pub fn gaussian_to_wire(g: &Gaussian) -> ([f64; 4], [[f64; 4]; 4]) {
    let m = g.mean();
    let c = g.cov();
    let mut cov = [[0.0; 4]; 4];
    for (r, row) in cov.iter_mut().enumerate() {
        for (col, v) in row.iter_mut().enumerate() {
            *v = c[(r, col)];
        }
    }
    ([m[0], m[1], m[2], m[3]], cov)
}

/// The target estimate of the wire's mean and covariance; the inverse of [`gaussian_to_wire`]
/// (bit for bit: an exactly symmetric covariance is stored unchanged).
///
/// # Errors
/// [`EstimationError`] when the content is not a Gaussian (non-finite, not symmetric positive
/// definite), as [`Gaussian::new`] checks it.
pub fn gaussian_from_wire(mean: &[f64; 4], cov: &[[f64; 4]; 4]) -> Result<Gaussian, EstimationError> {
    Gaussian::new(Vector4::from_row_slice(mean), Matrix4::from_row_slice(&msg::flat4(cov)))
}

/// A measurement as the wire's `([range, bearing], presence flags)`, NaN where a component is
/// absent; the inverse of [`measurement_from_wire`].
pub fn measurement_to_wire(z: &Measurement) -> ([f64; 2], u32) {
    let flags = z.range.map_or(0, |_| obs_flags::RANGE) | z.bearing.map_or(0, |_| obs_flags::BEARING);
    ([z.range.unwrap_or(f64::NAN), z.bearing.unwrap_or(f64::NAN)], flags)
}

/// The measurement of the wire's `[range, bearing]` and presence flags: a component is present
/// exactly when its flag is set, whatever its value (a receiver that must not trust it checks
/// it is finite); the inverse of [`measurement_to_wire`].
pub fn measurement_from_wire(z: &[f64; 2], flags: u32) -> Measurement {
    Measurement {
        range: (flags & obs_flags::RANGE != 0).then_some(z[0]),
        bearing: (flags & obs_flags::BEARING != 0).then_some(z[1]),
    }
}

/// Robot `agent`'s observation of step `step`: its own pose and noisy measurement, from the
/// world to that agent; the inverse of [`obs_from_wire`].
pub fn obs_message(step: u64, agent: u32, pose: &Pose, z: &Measurement) -> Obs {
    let ([range, bearing], flags) = measurement_to_wire(z);
    Obs {
        step,
        agent,
        flags,
        pose: pose_to_wire(pose),
        range,
        bearing,
    }
}

/// The pose and measurement an agent reads from its observation; the inverse of
/// [`obs_message`]. A component flagged present but not finite is read as absent: the
/// observation comes from the simulator, not a peer, and an agent measures what it can rather
/// than rejecting its own sensor.
pub fn obs_from_wire(o: &Obs) -> (Pose, Measurement) {
    let z = Measurement {
        range: (o.flags & obs_flags::RANGE != 0 && o.range.is_finite()).then_some(o.range),
        bearing: (o.flags & obs_flags::BEARING != 0 && o.bearing.is_finite()).then_some(o.bearing),
    };
    (pose_from_wire(&o.pose), z)
}

/// What an `Info` message carries in core values: one robot's measurement information and the
/// raw measurement behind it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InfoContent {
    /// The information `(i, I)` of the measurement.
    pub contribution: Contribution,
    /// Where the robot was when it measured, m.
    pub origin: Vector2<f64>,
    /// What it measured.
    pub z: Measurement,
}

/// The `Info` message of agent `sender` for step `step`; `None` says "no measurement this
/// step" (`valid = 0`, every number blank). The inverse of [`info_from_wire`].
pub fn info_message(step: u64, sender: u32, content: Option<InfoContent>) -> Info {
    let mut m = Info {
        step,
        sender,
        valid: 0,
        i: [0.0; 2],
        info: [[0.0; 2]; 2],
        origin: [f64::NAN; 2],
        z: [f64::NAN; 2],
        zflags: 0,
        _pad: 0,
    };
    if let Some(a) = content {
        let iv = a.contribution.i();
        m.valid = 1;
        m.i = [iv[0], iv[1]];
        m.info = matrix2_to_wire(&a.contribution.I());
        m.origin = [a.origin[0], a.origin[1]];
        (m.z, m.zflags) = measurement_to_wire(&a.z);
    }
    m
}

/// The information of an `Info` message (meaningful when `valid` is set); half of
/// [`info_from_wire`].
///
/// # Errors
/// [`EstimationError`] for content [`Contribution::new`] refuses (non-finite, not symmetric
/// PSD).
pub fn contribution_from_wire(m: &Info) -> Result<Contribution, EstimationError> {
    Contribution::new(Vector2::new(m.i[0], m.i[1]), matrix2_from_wire(&m.info))
}

/// The robot position and raw measurement of an `Info` message, unchecked; the other half of
/// [`info_from_wire`].
pub fn raw_from_wire(m: &Info) -> (Vector2<f64>, Measurement) {
    (
        Vector2::new(m.origin[0], m.origin[1]),
        measurement_from_wire(&m.z, m.zflags),
    )
}

/// The content of an `Info` message, `None` when it carries no measurement; the inverse of
/// [`info_message`].
///
/// # Errors
/// As [`contribution_from_wire`].
pub fn info_from_wire(m: &Info) -> Result<Option<InfoContent>, EstimationError> {
    if m.valid == 0 {
        return Ok(None);
    }
    let contribution = contribution_from_wire(m)?;
    let (origin, z) = raw_from_wire(m);
    Ok(Some(InfoContent {
        contribution,
        origin,
        z,
    }))
}

/// An agent's answer for one step in core values: what its `State` message carries.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Answer {
    /// Commanded airspeed u1, m/s.
    pub u1: f64,
    /// Commanded turn rate u2, rad/s.
    pub u2: f64,
    /// Phase angle on the own ellipse, rad (NaN without a track).
    pub phase: f64,
    /// Ellipse transform M (zero without a track).
    pub M: Matrix2<f64>,
    /// The posterior after the step's update, if the agent has a track.
    pub posterior: Option<Gaussian>,
    /// The track missed information recently.
    pub degraded: bool,
    /// The next measurement reads the peers' tracks ([`state_flags::READS_PEER_TRACKS`]).
    pub reads_peer_tracks: bool,
    /// Contributions fused in the step (into the team track).
    pub fused: u32,
    /// Where the robot will be at the next step under this command.
    pub next: Option<Vector2<f64>>,
    /// The team track and its step (every contribution of that step fused).
    pub team: Option<(u64, Gaussian)>,
}

/// The `State` message of agent `sender` for step `step`, with the sender's count of refused
/// peer messages; a missing posterior travels as NaN with [`state_flags::HAS_TRACK`] cleared.
/// The inverse of [`answer_from_wire`] (which leaves the count in the message).
pub fn state_message(step: u64, sender: u32, a: &Answer, rejected: u32) -> State {
    let (mean, cov) = a
        .posterior
        .as_ref()
        .map_or(([f64::NAN; 4], [[f64::NAN; 4]; 4]), gaussian_to_wire);
    let (team_mean, team_cov) = a
        .team
        .as_ref()
        .map_or(([f64::NAN; 4], [[f64::NAN; 4]; 4]), |(_, g)| gaussian_to_wire(g));
    let next = a.next.map_or([f64::NAN; 2], |p| [p.x, p.y]);
    let flag = |on: bool, bit: u32| if on { bit } else { 0 };
    State {
        step,
        sender,
        flags: flag(a.posterior.is_some(), state_flags::HAS_TRACK)
            | flag(a.degraded, state_flags::DEGRADED)
            | flag(a.reads_peer_tracks, state_flags::READS_PEER_TRACKS)
            | flag(a.team.is_some(), state_flags::HAS_TEAM)
            | flag(a.next.is_some(), state_flags::HAS_NEXT),
        u1: a.u1,
        u2: a.u2,
        phase: a.phase,
        m: matrix2_to_wire(&a.M),
        mean,
        cov,
        rejected,
        fused: a.fused,
        next,
        info: info_message(step, sender, None),
        team_step: a.team.map_or(0, |(k, _)| k),
        team_mean,
        team_cov,
    }
}

/// Whether a `State` says it carries a track ([`state_flags::HAS_TRACK`]).
pub fn has_track(m: &State) -> bool {
    m.flags & state_flags::HAS_TRACK != 0
}

/// Whether a `State` says its sender's track is degraded ([`state_flags::DEGRADED`]).
pub fn is_degraded(m: &State) -> bool {
    m.flags & state_flags::DEGRADED != 0
}

/// The answer a `State` message carries, its posterior checked as a Gaussian; the inverse of
/// [`state_message`]. (A receiver that needs only the phase reads it without this: see
/// `agents/src/inbox.rs`.)
///
/// # Errors
/// As [`gaussian_from_wire`], when the message says it has a track.
pub fn answer_from_wire(m: &State) -> Result<Answer, EstimationError> {
    let posterior = if has_track(m) {
        Some(gaussian_from_wire(&m.mean, &m.cov)?)
    } else {
        None
    };
    let team = if m.flags & state_flags::HAS_TEAM != 0 {
        Some((m.team_step, gaussian_from_wire(&m.team_mean, &m.team_cov)?))
    } else {
        None
    };
    Ok(Answer {
        u1: m.u1,
        u2: m.u2,
        phase: m.phase,
        M: matrix2_from_wire(&m.m),
        posterior,
        degraded: is_degraded(m),
        reads_peer_tracks: m.flags & state_flags::READS_PEER_TRACKS != 0,
        fused: m.fused,
        next: (m.flags & state_flags::HAS_NEXT != 0).then(|| Vector2::from(m.next)),
        team,
    })
}

/// The estimator's `Track` message of step `step`, `fused` contributions in; the inverse of
/// [`track_from_wire`].
pub fn track_message(step: u64, fused: u32, g: &Gaussian) -> Track {
    let (mean, cov) = gaussian_to_wire(g);
    Track {
        step,
        sender: ESTIMATOR_ID,
        fused,
        mean,
        cov,
    }
}

/// The estimate a `Track` message carries; the inverse of [`track_message`].
///
/// # Errors
/// As [`gaussian_from_wire`].
pub fn track_from_wire(t: &Track) -> Result<Gaussian, EstimationError> {
    gaussian_from_wire(&t.mean, &t.cov)
}

/// The truth the world adds to an agent's answer in its telemetry row.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Truth {
    /// The robot's true pose at t (before the step's command is applied).
    pub pose: Pose,
    /// The command `(u1, u2)` applied over the step.
    pub command: (f64, f64),
    /// The true target `[x, y, vx, vy]` at t.
    pub target: Vector4<f64>,
}

/// Agent `agent`'s telemetry row of step `step` at time `t`: the world's truth and the agent's
/// latest `State` (`None` before its first: NaN estimate, no flags). A state of an earlier step
/// (the agent did not answer this one) reports its last estimate but no contribution fused now.
/// The truth's inverse is [`truth_from_row`]; the state's fields are copied as they came.
pub fn telemetry_row(step: u64, t: f64, agent: u32, alive: bool, truth: &Truth, state: Option<&State>) -> TelemetryRow {
    let nan4 = [f64::NAN; 4];
    let target = &truth.target;
    TelemetryRow {
        step,
        t,
        agent,
        alive: u32::from(alive),
        pose: pose_to_wire(&truth.pose),
        u: [truth.command.0, truth.command.1],
        target: [target[0], target[1], target[2], target[3]],
        est: state.map_or(nan4, |s| s.mean),
        cov: state.map_or([nan4; 4], |s| s.cov),
        m: state.map_or([[f64::NAN; 2]; 2], |s| s.m),
        phase: state.map_or(f64::NAN, |s| s.phase),
        flags: state.map_or(0, |s| s.flags),
        rejected: state.map_or(0, |s| s.rejected),
        fused: state.map_or(0, |s| if s.step == step { s.fused } else { 0 }),
        _pad: 0,
        team_step: state.map_or(0, |s| s.team_step),
        team: state.map_or(nan4, |s| s.team_mean),
        team_cov: state.map_or([nan4; 4], |s| s.team_cov),
    }
}

/// The truth of a telemetry row; the inverse of [`telemetry_row`]'s truth.
pub fn truth_from_row(r: &TelemetryRow) -> Truth {
    Truth {
        pose: pose_from_wire(&r.pose),
        command: (r.u[0], r.u[1]),
        target: Vector4::from_row_slice(&r.target),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn finite() -> impl Strategy<Value = f64> {
        -1e6..1e6_f64
    }

    fn measurement() -> impl Strategy<Value = Measurement> {
        (proptest::option::of(finite()), proptest::option::of(finite()))
            .prop_map(|(range, bearing)| Measurement { range, bearing })
    }

    /// A symmetric positive definite 4x4 covariance `A A^T + d I`.
    fn gaussian() -> impl Strategy<Value = Gaussian> {
        (
            proptest::array::uniform4(finite()),
            proptest::array::uniform16(-10.0..10.0_f64),
            0.1..100.0_f64,
        )
            .prop_map(|(m, a, d)| {
                let a = Matrix4::from_row_slice(&a);
                let c = a * a.transpose() + Matrix4::identity() * d;
                let c = (c + c.transpose()) * 0.5;
                Gaussian::new(Vector4::from_row_slice(&m), c).expect("SPD by construction")
            })
    }

    fn contribution() -> impl Strategy<Value = Contribution> {
        (finite(), finite(), 1e-6..1.0_f64, 1e-6..1.0_f64, -1.0..1.0_f64).prop_map(|(i0, i1, a, b, r)| {
            let off = r * (a * b).sqrt() * 0.99;
            Contribution::new(Vector2::new(i0, i1), Matrix2::new(a, off, off, b)).expect("PSD by construction")
        })
    }

    proptest! {
        #[test]
        fn obs_round_trips(x in finite(), y in finite(), psi in 0.0..std::f64::consts::TAU, z in measurement(), k: u64, a: u32) {
            let pose = Pose { x, y, psi };
            let o = obs_message(k, a, &pose, &z);
            prop_assert_eq!((o.step, o.agent), (k, a));
            prop_assert_eq!(obs_from_wire(&o), (pose, z));
        }

        #[test]
        fn measurements_round_trip(z in measurement()) {
            let (w, flags) = measurement_to_wire(&z);
            prop_assert_eq!(measurement_from_wire(&w, flags), z);
        }

        #[test]
        fn gaussians_round_trip_bit_for_bit(g in gaussian()) {
            let (mean, cov) = gaussian_to_wire(&g);
            prop_assert_eq!(gaussian_from_wire(&mean, &cov), Ok(g));
            let t = track_message(3, 2, &g);
            prop_assert_eq!((t.step, t.fused, t.sender), (3, 2, ESTIMATOR_ID));
            prop_assert_eq!(track_from_wire(&t), Ok(g));
        }

        #[test]
        fn info_round_trips(c in contribution(), ox in finite(), oy in finite(), z in measurement()) {
            let content = InfoContent { contribution: c, origin: Vector2::new(ox, oy), z };
            let m = info_message(7, 1, Some(content));
            prop_assert_eq!(info_from_wire(&m), Ok(Some(content)));
        }

        #[test]
        fn answers_round_trip(
            u1 in finite(), u2 in -1.0..1.0_f64, phase in 0.0..std::f64::consts::TAU,
            m in proptest::array::uniform4(finite()),
            posterior in proptest::option::of(gaussian()),
            degraded: bool, reads_peer_tracks: bool, fused: u32, rejected: u32,
            next in proptest::option::of((finite(), finite())),
            team in proptest::option::of((0..1000_u64, gaussian())),
        ) {
            let next = next.map(|(x, y)| Vector2::new(x, y));
            let a = Answer {
                u1, u2, phase, M: Matrix2::from_row_slice(&m), posterior, degraded, reads_peer_tracks, fused,
                next, team,
            };
            let s = state_message(9, 4, &a, rejected);
            prop_assert_eq!((s.step, s.sender, s.rejected), (9, 4, rejected));
            prop_assert_eq!(answer_from_wire(&s), Ok(a));
        }
    }

    #[test]
    fn no_measurement_is_a_blank_info() {
        let m = info_message(5, 2, None);
        assert_eq!((m.valid, m.zflags, m.i, m.info), (0, 0, [0.0; 2], [[0.0; 2]; 2]));
        assert!(m.origin.iter().chain(&m.z).all(|v| v.is_nan()));
        assert_eq!(info_from_wire(&m), Ok(None));
    }

    #[test]
    fn an_answer_without_a_track_says_so() {
        let a = Answer {
            u1: 20.0,
            u2: 0.0,
            phase: f64::NAN,
            M: Matrix2::zeros(),
            posterior: None,
            degraded: true,
            reads_peer_tracks: true,
            fused: 0,
            next: None,
            team: None,
        };
        let s = state_message(0, 0, &a, 0);
        assert_eq!(s.flags, state_flags::DEGRADED | state_flags::READS_PEER_TRACKS);
        assert!(!has_track(&s) && is_degraded(&s));
        assert!(s.mean.iter().chain(s.cov.iter().flatten()).all(|v| v.is_nan()));
        let back = answer_from_wire(&s).expect("no track to check");
        assert_eq!(back.posterior, None);
        assert!(back.phase.is_nan());
    }

    #[test]
    fn a_non_finite_observation_component_is_absent() {
        let pose = Pose {
            x: 1.0,
            y: 2.0,
            psi: 0.5,
        };
        let mut o = obs_message(
            1,
            0,
            &pose,
            &Measurement {
                range: Some(300.0),
                bearing: Some(0.1),
            },
        );
        o.range = f64::INFINITY;
        assert_eq!(
            obs_from_wire(&o).1,
            Measurement {
                range: None,
                bearing: Some(0.1)
            }
        );
    }

    #[test]
    fn telemetry_rows_carry_the_truth_and_the_state() {
        let truth = Truth {
            pose: Pose {
                x: 10.0,
                y: -3.0,
                psi: 1.0,
            },
            command: (20.0, 0.05),
            target: Vector4::new(1.0, 2.0, 3.0, 4.0),
        };
        let g = Gaussian::new(Vector4::new(5.0, 6.0, 7.0, 8.0), Matrix4::identity()).expect("SPD");
        let a = Answer {
            u1: 20.0,
            u2: 0.05,
            phase: 2.0,
            M: Matrix2::new(300.0, 1.0, 1.0, 150.0),
            posterior: Some(g),
            degraded: false,
            reads_peer_tracks: false,
            fused: 3,
            next: Some(Vector2::new(30.0, 40.0)),
            team: Some((11, g)),
        };
        let s = state_message(12, 2, &a, 1);
        let r = telemetry_row(12, 12.0, 2, true, &truth, Some(&s));
        assert_eq!(truth_from_row(&r), truth);
        assert_eq!((r.alive, r.est, r.cov, r.m, r.phase), (1, s.mean, s.cov, s.m, 2.0));
        assert_eq!((r.flags, r.rejected, r.fused), (s.flags, 1, 3));
        assert_eq!((r.team_step, r.team, r.team_cov), (11, s.team_mean, s.team_cov));
        // An answer of an earlier step: its estimate, no contribution fused now.
        let late = telemetry_row(13, 13.0, 2, false, &truth, Some(&s));
        assert_eq!((late.alive, late.fused, late.est), (0, 0, s.mean));
        let none = telemetry_row(0, 0.0, 2, true, &truth, None);
        assert!(none.est.iter().all(|v| v.is_nan()) && none.phase.is_nan());
        assert_eq!((none.flags, none.fused), (0, 0));
    }
}
