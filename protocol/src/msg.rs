//! Wire types: every message that crosses a process boundary on the hot path.
//!
//! Invariants: `#[repr(C)]`, [`ZeroCopySend`], plain arrays only, a versioned type name that is
//! bumped on every layout change (iceoryx2's compatibility check compares only name, size and
//! alignment). Every message carries the `step` it belongs to and its sender id. Conversion to
//! nalgebra happens in the agents' and world's shells, in exactly one place each.
//!
//! Deliberately not here: validation of message *content* against the filter's expectations
//! (finite, symmetric, PSD); that lives with the receivers, which count and log rejections.

use iceoryx2::prelude::*;

/// Largest swarm the wire supports: masks are one `u64`.
pub const MAX_AGENTS: usize = 64;

/// Sender id used by the estimator (agents use `0..MAX_AGENTS`).
pub const ESTIMATOR_ID: u32 = 1000;
/// Sender id used by the world.
pub const WORLD_ID: u32 = 2000;
/// Sender id used by the recorder.
pub const RECORDER_ID: u32 = 3000;

/// What a [`Tick`] asks of the swarm.
pub mod tick_kind {
    /// Step k begins: observations for k are published; agents answer with [`super::Info`].
    pub const MEASURE: u32 = 1;
    /// Every expected [`super::Info`] for k is out: fuse exactly the contributors in the mask,
    /// then answer with [`super::State`].
    pub const FUSE: u32 = 2;
    /// The run is over; every role exits.
    pub const STOP: u32 = 3;
    /// Latency 1 (one wake-up per step): step k begins. The agents' observations of k and the
    /// relays of every message of step k - 1 are out; `contributor_mask` lists the `Info`s of
    /// k - 1 the world saw. Agents answer with their `Info` and `State` of k. After the last
    /// step a FUSE tick of it lets the estimator fuse the last relayed information.
    pub const STEP: u32 = 4;
}

/// The world's clock, broadcast to every role.
#[derive(Debug, Clone, Copy, ZeroCopySend, serde::Serialize)]
#[repr(C)]
#[type_name("standoff::Tick/v1")]
pub struct Tick {
    /// Lockstep step index k; the simulated time is `t = k * ts`.
    pub step: u64,
    /// Simulated time of step k, s.
    pub t: f64,
    /// One of [`tick_kind`].
    pub kind: u32,
    /// Number of agents in the scenario.
    pub n_agents: u32,
    /// Bit i set: agent i takes part in step k (alive, answering, not hung).
    pub alive_mask: u64,
    /// FUSE: bit i set: the world saw agent i's `Info` for step k; STEP: for step k - 1.
    /// Every receiver fuses exactly these, so all agents fuse the same set whatever the
    /// arrival order.
    pub contributor_mask: u64,
    /// Sender id (always [`WORLD_ID`]).
    pub sender: u32,
    /// Reason code for STOP (0 = scenario finished; see `stop_reason`).
    pub reason: u32,
}

/// Why the world stopped.
pub mod stop_reason {
    /// The scenario's duration was reached.
    pub const FINISHED: u32 = 0;
    /// The world was asked to terminate (signal or launcher request).
    pub const TERMINATED: u32 = 1;
    /// Every agent is lost.
    pub const NO_AGENTS: u32 = 2;
    /// The recorder died: the run stops rather than go on unrecorded.
    pub const RECORDER_LOST: u32 = 3;
}

/// One robot's private observation for step k, from the world to that agent only.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("standoff::Obs/v1")]
pub struct Obs {
    /// Step the observation belongs to.
    pub step: u64,
    /// Agent id this observation is for.
    pub agent: u32,
    /// Bit 0: range present; bit 1: bearing present.
    pub flags: u32,
    /// The robot's own pose `[x, y, psi]` (m, m, rad): the paper assumes robots know it.
    pub pose: [f64; 3],
    /// Measured range, m (meaningful when flag bit 0 is set).
    pub range: f64,
    /// Measured bearing, rad, inertial, robot to target (flag bit 1).
    pub bearing: f64,
}

/// Flags of [`Obs`].
pub mod obs_flags {
    /// The range component is present.
    pub const RANGE: u32 = 1;
    /// The bearing component is present.
    pub const BEARING: u32 = 2;
}

/// The information one agent's measurement carries about the target position (information
/// form, so contributions of several robots add), broadcast to peers and the estimator.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("standoff::Info/v2")]
pub struct Info {
    /// Step of the measurement.
    pub step: u64,
    /// Sender agent id.
    pub sender: u32,
    /// 1 when `i`/`I` carry a measurement; 0 when the agent had none this step.
    pub valid: u32,
    /// Information vector `i = H^T R^-1 (z - h(x0) + H x0)`.
    pub i: [f64; 2],
    /// Information matrix `I = H^T R^-1 H`, row-major.
    pub info: [[f64; 2]; 2],
    /// The robot's position when it measured, m.
    pub origin: [f64; 2],
    /// The raw measurement `[range, bearing]` (m, rad), components present per `zflags`
    /// ([`obs_flags`]). Used only by nodes without a prediction yet, to re-linearise every
    /// robot's first measurement at the fused fix (see `estimation::first_fix`).
    pub z: [f64; 2],
    /// Which components of `z` are present.
    pub zflags: u32,
    /// Padding.
    pub _pad: u32,
}

/// An agent's answer for step k: its command (to the world), its phase and ellipse (to peers
/// for phase control), its track (to peers for conservative re-synchronisation) and its team
/// track (telemetry).
///
/// Layout: what every receiver reads every step (step, sender, flags, phase, next; the world's
/// command) fills the first 64-byte line and the information the next 96 bytes, and the type
/// is aligned to 64 bytes, so in a relay slice a healthy receiver touches the first three
/// cache lines of each peer's state; the tracks and the ellipse follow.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[repr(align(64))]
#[type_name("standoff::State/v4")]
pub struct State {
    /// Step this answer belongs to.
    pub step: u64,
    /// Sender agent id.
    pub sender: u32,
    /// [`state_flags`]: a track, degraded, reads peer tracks, a team track, a next position.
    pub flags: u32,
    /// Phase angle on the agent's own ellipse, rad in [0, 2pi).
    pub phase: f64,
    /// Where the robot will be at step + 1 under this command (m): its pose of this step
    /// carried over the period with the command held and the known wind. Peers read their
    /// phase at step + 1 from it (latency 1).
    pub next: [f64; 2],
    /// Commanded airspeed u1, m/s, held over the step.
    pub u1: f64,
    /// Commanded turn rate u2, rad/s, held over the step.
    pub u2: f64,
    /// The step of the team track (k - 1 with latency 1, k with latency 0; meaningful with
    /// [`state_flags::HAS_TEAM`]).
    pub team_step: u64,
    /// Latency 1: the information the agent's measurement of this step carries, its `Info`
    /// (same step and sender), sent in the same sample: one radio packet per robot and step.
    /// With latency 0 the `Info` goes out on its own, earlier, and this one is blank
    /// (`valid = 0`).
    pub info: Info,
    /// The agent's ellipse transform M (row-major); the pattern is x^T (M M^T)^-1 x = r_d^2.
    pub m: [[f64; 2]; 2],
    /// Posterior target state `[x, y, vx, vy]` after the update of this step: the guidance
    /// track (with latency 1 the team track of k - 1 predicted to k plus the own measurement
    /// of k; with latency 0 the team track of k).
    pub mean: [f64; 4],
    /// Posterior covariance, row-major.
    pub cov: [[f64; 4]; 4],
    /// The team track: every contribution of `team_step` fused, `[x, y, vx, vy]`.
    pub team_mean: [f64; 4],
    /// Its covariance, row-major.
    pub team_cov: [[f64; 4]; 4],
    /// Peer messages this agent rejected so far (non-finite, non-PSD, stale, unknown sender).
    pub rejected: u32,
    /// Contributions fused in this step (into the team track of `team_step`).
    pub fused: u32,
}

// The hot fields share the first line.
const _: () = assert!(std::mem::offset_of!(State, team_step) + 8 == 64);
const _: () = assert!(std::mem::size_of::<State>().is_multiple_of(64));

/// Flags of [`State`].
pub mod state_flags {
    /// The agent's filter is initialised; `mean`/`cov` are meaningful.
    pub const HAS_TRACK: u32 = 1;
    /// The track missed information recently (lost messages, rejoin).
    pub const DEGRADED: u32 = 2;
    /// The agent's next measurement will read its peers' tracks of this step (the track
    /// exchange is on and the agent is degraded: it missed information, rejoined or has no
    /// track yet), so it can measure only after the world's state relay: the world must not
    /// send its next observation ahead of the MEASURE tick (`docs/architecture.md`, "One
    /// barrier per step").
    pub const READS_PEER_TRACKS: u32 = 4;
    /// The agent has a team track; `team_step`, `team_mean`, `team_cov` are meaningful.
    pub const HAS_TEAM: u32 = 8;
    /// `next` is meaningful (the agent knew its pose and has a command).
    pub const HAS_NEXT: u32 = 16;
}

/// The estimator's track, for the recorder.
#[derive(Debug, Clone, Copy, ZeroCopySend, serde::Serialize)]
#[repr(C)]
#[type_name("standoff::Track/v1")]
pub struct Track {
    /// Step of the track.
    pub step: u64,
    /// Sender id ([`ESTIMATOR_ID`]).
    pub sender: u32,
    /// Number of contributions fused at this step.
    pub fused: u32,
    /// Posterior `[x, y, vx, vy]`.
    pub mean: [f64; 4],
    /// Posterior covariance, row-major.
    pub cov: [[f64; 4]; 4],
}

/// Roles that announce themselves to the world.
pub mod role {
    /// A robot agent.
    pub const AGENT: u32 = 1;
    /// The estimator.
    pub const ESTIMATOR: u32 = 2;
    /// The recorder.
    pub const RECORDER: u32 = 3;
    /// The launcher (supervisor).
    pub const LAUNCHER: u32 = 4;
}

/// Bits of [`Hello::flags`].
pub mod hello_flags {
    /// The sender runs its role's null step (`--null-step`): the protocol without the math,
    /// the IPC floor of `standoff scale`. The world admits only roles whose null step matches
    /// its own, so a floor never mixes with a swarm.
    pub const NULL_STEP: u32 = 1;
}

/// What a role's step computes: the full step, or the null step of the IPC floor (the same
/// services, messages, sizes and wake-ups with the math taken out).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum StepKind {
    /// The role's real step.
    #[default]
    Full,
    /// The protocol without the math (`--null-step`): the IPC floor `standoff scale` measures.
    Null,
}

impl StepKind {
    /// The [`Hello::flags`] bits that announce this kind.
    pub const fn hello_flags(self) -> u32 {
        match self {
            StepKind::Full => 0,
            StepKind::Null => hello_flags::NULL_STEP,
        }
    }

    /// The kind a [`Hello`] announces.
    pub const fn of_hello(h: &Hello) -> StepKind {
        if h.flags & hello_flags::NULL_STEP != 0 {
            StepKind::Null
        } else {
            StepKind::Full
        }
    }

    /// `Null` for `true` (a role's `--null-step` flag).
    pub const fn null_if(null: bool) -> StepKind {
        if null { StepKind::Null } else { StepKind::Full }
    }
}

/// "I am here and subscribed": sent by a role after all its ports exist, repeated until the
/// world acknowledges it by including the sender in a tick's alive mask (agents) or until the
/// first tick (others).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("standoff::Hello/v2")]
pub struct Hello {
    /// One of [`role`].
    pub role: u32,
    /// Agent id, or the role's sender id.
    pub sender: u32,
    /// OS process id, for fault injection and dead-node identification.
    pub pid: u32,
    /// What the sender runs: [`hello_flags`].
    pub flags: u32,
    /// Last step the sender has processed (`u64::MAX` for none): a restarted or resumed agent
    /// says hello again with it.
    pub last_step: u64,
}

/// One agent's row of the telemetry for one step, assembled by the world (which alone knows the
/// truth) from the agent's [`State`]; the recorder writes it as a `telemetry.csv` row.
#[derive(Debug, Clone, Copy, ZeroCopySend, serde::Serialize)]
#[repr(C)]
#[type_name("standoff::TelemetryRow/v2")]
pub struct TelemetryRow {
    /// Step k.
    pub step: u64,
    /// Simulated time, s.
    pub t: f64,
    /// Agent id.
    pub agent: u32,
    /// 1 while the agent takes part; 0 once lost (rows of lost agents carry its last values).
    pub alive: u32,
    /// True pose `[x, y, psi]` at t (before the step's command is applied).
    pub pose: [f64; 3],
    /// Command applied over `[t, t + ts)`.
    pub u: [f64; 2],
    /// True target `[x, y, vx, vy]` at t.
    pub target: [f64; 4],
    /// The agent's posterior `[x, y, vx, vy]` after its update at t.
    pub est: [f64; 4],
    /// The agent's posterior covariance (row-major).
    pub cov: [[f64; 4]; 4],
    /// The agent's ellipse transform M (row-major).
    pub m: [[f64; 2]; 2],
    /// Phase angle, rad in [0, 2pi).
    pub phase: f64,
    /// State flags of the agent ([`state_flags`]).
    pub flags: u32,
    /// Peer messages the agent rejected so far.
    pub rejected: u32,
    /// Contributions the agent fused at this step.
    pub fused: u32,
    /// Padding to keep the layout explicit.
    pub _pad: u32,
    /// The step of the agent's team track (NaN columns without [`state_flags::HAS_TEAM`]).
    pub team_step: u64,
    /// The agent's team track `[x, y, vx, vy]` of `team_step`.
    pub team: [f64; 4],
    /// Its covariance (row-major).
    pub team_cov: [[f64; 4]; 4],
}

/// Something the world noticed or did, for the recorder's summary and the launcher's report.
#[derive(Debug, Clone, Copy, ZeroCopySend, serde::Serialize)]
#[repr(C)]
#[type_name("standoff::WorldEvent/v1")]
pub struct WorldEvent {
    /// Step at which it happened.
    pub step: u64,
    /// Simulated time, s.
    pub t: f64,
    /// One of [`event_kind`].
    pub kind: u32,
    /// Agent id, or [`ESTIMATOR_ID`] / [`RECORDER_ID`].
    pub node: u32,
    /// Index of the planned fault in the scenario, or `u32::MAX` for an unplanned event.
    pub fault: u32,
    /// Extra detail (a pid, a count).
    pub detail: u32,
}

/// Kinds of [`WorldEvent`].
pub mod event_kind {
    /// A planned fault was executed.
    pub const FAULT_EXECUTED: u32 = 1;
    /// An agent was detected dead (iceoryx2 dead node) and marked lost.
    pub const AGENT_LOST: u32 = 2;
    /// An agent missed its deadline while alive (hang) and was excluded.
    pub const AGENT_UNRESPONSIVE: u32 = 3;
    /// An agent (re)joined the swarm.
    pub const AGENT_JOINED: u32 = 4;
    /// A planned fault could not be executed (e.g. restart without a launcher).
    pub const FAULT_FAILED: u32 = 5;
    /// The estimator was detected dead.
    pub const ESTIMATOR_LOST: u32 = 6;
    /// The recorder was detected dead (the world stops the run).
    pub const RECORDER_LOST: u32 = 7;
    /// A process sent messages under agent `node`'s name that it does not own: rejected
    /// (`detail` is its pid; once per impostor and claimed agent).
    pub const IMPOSTOR: u32 = 8;
}

/// A request from the world to the launcher (which owns the child processes).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("standoff::SupervisorRequest/v1")]
pub struct SupervisorRequest {
    /// Request sequence number.
    pub seq: u64,
    /// Step at which the request is made.
    pub step: u64,
    /// Agent id to restart.
    pub agent: u32,
    /// 1 = restart agent.
    pub action: u32,
}

/// The recorder's flow-control report: every row up to `step` is written.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("standoff::Progress/v1")]
pub struct Progress {
    /// Last step fully received.
    pub step: u64,
    /// Sender id.
    pub sender: u32,
    /// Padding.
    pub _pad: u32,
}

/// Converts a row-major 2x2 array to the pair of rows nalgebra's `from_row_slice` wants.
pub fn flat2(m: &[[f64; 2]; 2]) -> [f64; 4] {
    [m[0][0], m[0][1], m[1][0], m[1][1]]
}

/// Row-major 4x4 array flattened.
pub fn flat4(m: &[[f64; 4]; 4]) -> [f64; 16] {
    let mut out = [0.0; 16];
    for (r, row) in m.iter().enumerate() {
        out[r * 4..r * 4 + 4].copy_from_slice(row);
    }
    out
}
