//! The scenario: what a run simulates, as TOML, read in two stages.
//!
//! Stage 1 ([`parse`]) walks the TOML document and collects *every* unknown key, wrong type and
//! malformed value with its TOML path (serde's derive stops at the first error, and a user
//! fixing a file wants all of them at once). Stage 2 ([`Scenario::validate`]) checks the
//! physics and cross-references (sigmas positive, `v_min <= v0 <= v_max`, every robot faster than
//! target plus wind, faults naming existing nodes) and again collects everything. Nothing is
//! spawned before both stages pass.
//!
//! Units: metres, seconds, radians except keys ending in `_deg`. Defaults are the paper's
//! (Section V) where it gives a value, and documented choices where it does not
//! (`docs/paper-errata.md`, erratum 9); `docs/scenario.md` lists them all. Stage 1 lives in
//! the private module `parse`.

use serde::{Deserialize, Serialize};

use crate::msg::MAX_AGENTS;

mod parse;
pub use parse::{load, parse, parse_all, parse_fault_spec, with_stage_two};

/// One problem found in a scenario, with the TOML path of the offending key.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Issue {
    /// TOML path, e.g. `agents[1].v_min`.
    pub path: String,
    /// What is wrong and what is expected.
    pub message: String,
}

impl std::fmt::Display for Issue {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.path, self.message)
    }
}

/// Every problem of one scenario file.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{} problem(s) in the scenario", issues.len())]
pub struct ScenarioError {
    /// All issues, in document order.
    pub issues: Vec<Issue>,
}

/// Errors of the bincode scenario blob.
#[derive(Debug, thiserror::Error)]
pub enum BlobError {
    /// The blob's format version is not one this build reads.
    #[error("scenario blob has format version {found}, this build reads only {expected}")]
    Version {
        /// Version in the blob.
        found: u32,
        /// Version this build writes.
        expected: u32,
    },
    /// The blob is larger than [`MAX_BLOB_BYTES`]; it was not decoded.
    #[error("scenario blob of {len} bytes is larger than the limit of {MAX_BLOB_BYTES} bytes")]
    TooLarge {
        /// The blob's length, bytes.
        len: usize,
    },
    /// The blob is truncated or malformed (or claims more than [`MAX_BLOB_BYTES`] of content).
    #[error("scenario blob is malformed: {0}")]
    Malformed(String),
    /// The blob decodes to a scenario that fails validation (a blob may come from any process
    /// of the run, so a role checks what it is given as `check` checks a file).
    #[error("scenario blob holds an invalid scenario: {}", issues_line(.0))]
    Invalid(ScenarioError),
}

/// Every issue on one line, `; `-separated.
fn issues_line(e: &ScenarioError) -> String {
    e.issues.iter().map(Issue::to_string).collect::<Vec<_>>().join("; ")
}

/// How the world's clock advances.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TimeMode {
    /// The world waits for every live agent each step: deterministic.
    Lockstep,
    /// The world ticks at wall-clock rate and holds the latest command (zero-order hold).
    Realtime,
}

/// Which components the sensor measures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SensorKind {
    /// Range and bearing (the paper's).
    RangeBearing,
    /// Bearing only (passive sensing).
    Bearing,
    /// Range only (trilateration).
    Range,
}

/// What the simulated sensor does with a noisy range that comes out negative (erratum 10).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NegativeRangePolicy {
    /// Report the signed value (unbiased; what the filter's Gaussian model assumes).
    Keep,
    /// Report zero.
    Clamp,
    /// Report bearing only for that step.
    DropRange,
}

/// How a robot turns its measurement into information.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FusionForm {
    /// The paper's two steps: invert (eq 23), weight by the CRLB (eq 24). Range-bearing only.
    TwoStep,
    /// The raw measurement linearised at the predicted target (EKF); any sensor model.
    Ekf,
}

/// Where eq (24)'s Jacobian is evaluated (erratum 11).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CrlbAt {
    /// At the filter's predicted target position (consistent; default).
    Predicted,
    /// At the robot's own inverted estimate (the paper's literal reading; over-confident).
    OwnInverse,
    /// At the predicted position with the fix's exact second-order covariance (not in the paper).
    Converted,
}

/// Heading feed-forward of eq (4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FeedForwardKind {
    /// Exact derivative of the desired heading along the relative motion.
    Analytic,
    /// Eq (15) with erratum 8's correction.
    Numeric,
    /// None (shows why the paper needs one).
    None,
}

/// Which loiter pattern is built from the covariance.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PatternKind {
    /// Eq (22): semi-axes stretched by r_off (not a guarantee for elongated ellipses).
    Paper,
    /// Grown until every point is at least r_off from the confidence ellipse (erratum 12).
    Guaranteed,
}

/// A planned fault's action.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultAction {
    /// SIGKILL the node.
    Kill,
    /// Start a killed agent again.
    Restart,
    /// SIGSTOP (a hang).
    Stop,
    /// SIGCONT after a stop.
    Continue,
    /// Lose a share of the node's outgoing peer messages for a while.
    Drop,
}

/// The node a fault acts on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NodeRef {
    /// Agent by id (0-based).
    Agent(u32),
    /// The estimator.
    Estimator,
    /// The recorder (only `kill`: the world then stops the run, `docs/cli.md`).
    Recorder,
}

impl std::fmt::Display for NodeRef {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            NodeRef::Agent(i) => write!(f, "agent:{i}"),
            NodeRef::Estimator => f.write_str("estimator"),
            NodeRef::Recorder => f.write_str("recorder"),
        }
    }
}

impl std::str::FromStr for NodeRef {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "estimator" => return Ok(NodeRef::Estimator),
            "recorder" => return Ok(NodeRef::Recorder),
            _ => {}
        }
        match s.strip_prefix("agent:").map(str::parse::<u32>) {
            Some(Ok(i)) => Ok(NodeRef::Agent(i)),
            _ => Err(format!(
                "{s:?} is not a node: use \"agent:I\" (0-based), \"estimator\" or \"recorder\""
            )),
        }
    }
}

/// The target's truth.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Target {
    /// Start position, m.
    pub position: [f64; 2],
    /// Start velocity, m/s.
    pub velocity: [f64; 2],
    /// White-acceleration intensity of the *true* motion, (m/s^2)^2 (0: constant velocity, as in
    /// the paper's simulation).
    pub q: f64,
    /// Constant turn rate of the true velocity, deg/s (0: straight).
    pub turn_rate_deg: f64,
}

/// Background wind.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Wind {
    /// Wind velocity, m/s (known to the robots: it enters the virtual target, Section II).
    pub velocity: [f64; 2],
}

/// The robots' sensor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sensor {
    /// Measured components.
    pub model: SensorKind,
    /// Range standard deviation, m.
    pub sigma_range: f64,
    /// Bearing standard deviation, deg.
    pub sigma_bearing_deg: f64,
    /// Treatment of negative noisy ranges.
    pub negative_range: NegativeRangePolicy,
}

/// The target filter every agent and the estimator run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Estimator {
    /// White-acceleration intensity of the filter's CV model, (m/s^2)^2.
    pub q: f64,
    /// Confidence scale of the bounding ellipse, eq (19).
    pub n_sigma: f64,
    /// Measurement-to-information form.
    pub fusion: FusionForm,
    /// Where the two-step form evaluates the CRLB.
    pub crlb_at: CrlbAt,
    /// Initial velocity standard deviation, m/s.
    pub init_sigma_v: f64,
    /// For sensors that cannot fix the target alone (bearing, range): prior position
    /// standard deviation around `prior_position`, m.
    pub prior_sigma: f64,
    /// Prior target position for bearing-only / range-only initialisation, m (a cue).
    pub prior_position: [f64; 2],
    /// Peer tracks are merged by covariance intersection when the agent is degraded.
    pub track_exchange: bool,
}

/// Guidance and phase control.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Guidance {
    /// Standoff distance r_off, m.
    pub standoff: f64,
    /// Heading gain lambda of eq (4), 1/s.
    pub lambda: f64,
    /// Phase gain k of eq (18), m/s per rad (r_d = 1).
    pub k: f64,
    /// Heading feed-forward.
    pub feedforward: FeedForwardKind,
    /// Loiter pattern.
    pub pattern: PatternKind,
}

/// One robot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgentSpec {
    /// Start position, m.
    pub position: [f64; 2],
    /// Start heading, deg.
    pub heading_deg: f64,
    /// Nominal airspeed v0, m/s.
    pub v0: f64,
    /// Minimum airspeed, m/s.
    pub v_min: f64,
    /// Maximum airspeed, m/s.
    pub v_max: f64,
    /// Maximum turn rate, rad/s.
    pub omega_max: f64,
}

/// One planned fault.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Fault {
    /// Simulated time, s.
    pub at: f64,
    /// What happens.
    pub action: FaultAction,
    /// To whom.
    pub node: NodeRef,
    /// `drop`: share of messages lost, in [0, 1].
    pub share: f64,
    /// `drop`: how long, s.
    pub duration: f64,
}

/// The simulated radio between the agents.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Comms {
    /// Steps a peer message takes to arrive: `1` (default), a real radio's latency of one
    /// period and one wake-up per agent and step; `0`, instant fusion (the paper's assumption,
    /// two wake-ups per step). `docs/scenario.md`, "Comms".
    pub latency: u32,
}

/// Latencies `[comms] latency` accepts.
pub const LATENCIES: [u32; 2] = [0, 1];

/// Timing of the processes (wall clock; never enters the math).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Timing {
    /// Lockstep or realtime.
    pub mode: TimeMode,
    /// Realtime: simulated seconds per wall second.
    pub realtime_factor: f64,
    /// Wall-clock time the world waits for an answer before it checks whether the silent agent
    /// died or hangs, ms.
    pub deadline_ms: u64,
    /// Wall-clock time the world waits for all agents to announce themselves, ms.
    pub startup_ms: u64,
}

/// A validated scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Name.
    pub name: String,
    /// Seed of every random stream.
    pub seed: u64,
    /// Simulated duration, s.
    pub duration: f64,
    /// Control and measurement period Ts, s.
    pub ts: f64,
    /// RK4 sub-steps per period.
    pub substeps: u32,
    /// Target truth.
    pub target: Target,
    /// Wind.
    pub wind: Wind,
    /// Sensor.
    pub sensor: Sensor,
    /// Filter.
    pub estimator: Estimator,
    /// Guidance.
    pub guidance: Guidance,
    /// Robots.
    pub agents: Vec<AgentSpec>,
    /// Planned faults.
    pub faults: Vec<Fault>,
    /// The radio between the agents.
    pub comms: Comms,
    /// Process timing.
    pub timing: Timing,
}

/// Format version of the bincode scenario blob; readers refuse others.
pub const BLOB_VERSION: u32 = 2;

/// The largest scenario blob a role decodes, bytes, and the most the decoder may claim for the
/// blob's strings: twice the largest scenario file the launcher reads (1 MiB), which a valid
/// scenario's blob never exceeds (64 agents take 3.6 KB; every other value of a blob takes
/// about as many bytes as its text). The limit is what keeps a forged length in a blob from
/// making the decoder allocate it (bincode sizes a string by its claimed length).
pub const MAX_BLOB_BYTES: usize = 2 << 20;

impl Scenario {
    /// The last step K (`duration / ts`, rounded): a run steps k = 0..=K, so it has K + 1
    /// steps (step 0 is the start).
    pub fn steps(&self) -> u64 {
        (self.duration / self.ts).round() as u64
    }

    /// Replaces the robots by `n` copies of the first robot's vehicle, placed evenly on a circle
    /// around the target's start through the first robot's start (the paper's vehicle limits),
    /// each the first one turned about the target: position and heading.
    pub fn with_agent_count(mut self, n: usize) -> Self {
        let proto = self.agents.first().cloned().unwrap_or_else(default_agent);
        let c = self.target.position;
        let d = [proto.position[0] - c[0], proto.position[1] - c[1]];
        let radius = (d[0] * d[0] + d[1] * d[1]).sqrt().max(500.0);
        let a0 = d[1].atan2(d[0]);
        self.agents = (0..n)
            .map(|i| {
                let turn = std::f64::consts::TAU * i as f64 / n.max(1) as f64;
                let a = a0 + turn;
                // Each robot is the first one turned about the target: its heading turns with
                // it, so every robot meets the target as the first does (a copy of the first
                // heading would send the robots on the far side away from it).
                AgentSpec {
                    position: [c[0] + radius * a.cos(), c[1] + radius * a.sin()],
                    heading_deg: (proto.heading_deg + turn.to_degrees()).rem_euclid(360.0),
                    ..proto.clone()
                }
            })
            .collect();
        self
    }

    /// Stage 2: physics and cross-references. Collects every issue.
    ///
    /// # Errors
    /// [`ScenarioError`] with every issue found.
    pub fn validate(&self) -> Result<(), ScenarioError> {
        let mut v = Vec::new();
        let mut bad = |path: &str, message: String| {
            v.push(Issue {
                path: path.into(),
                message,
            })
        };
        if self.name.is_empty() {
            bad("name", "must not be empty".into());
        }
        if !(self.duration.is_finite() && self.duration > 0.0) {
            bad(
                "duration",
                format!("must be a finite number > 0 s, got {}", self.duration),
            );
        }
        if !(self.ts.is_finite() && self.ts > 0.0) {
            bad("ts", format!("must be a finite number > 0 s, got {}", self.ts));
        } else if self.duration.is_finite() && self.duration / self.ts > 1.0e7 {
            bad("duration", "more than 10^7 steps".into());
        }
        if self.substeps == 0 || self.substeps > 1000 {
            bad("substeps", format!("must be in 1..=1000, got {}", self.substeps));
        }
        let finite2 = |x: &[f64; 2]| x.iter().all(|v| v.is_finite());
        if !finite2(&self.target.position) {
            bad("target.position", "must be finite".into());
        }
        if !finite2(&self.target.velocity) {
            bad("target.velocity", "must be finite".into());
        }
        if !(self.target.q.is_finite() && self.target.q >= 0.0) {
            bad("target.q", format!("must be >= 0, got {}", self.target.q));
        }
        if !self.target.turn_rate_deg.is_finite() {
            bad("target.turn_rate_deg", "must be finite".into());
        }
        if !finite2(&self.wind.velocity) {
            bad("wind.velocity", "must be finite".into());
        }
        let uses_range = self.sensor.model != SensorKind::Bearing;
        let uses_bearing = self.sensor.model != SensorKind::Range;
        // A sigma the model does not use may be anything positive or not, but not NaN or
        // infinite: the scenario is written into scenario.json and summary.json, where JSON has
        // no such number and the run's files would not read back.
        if !(self.sensor.sigma_range.is_finite() && (!uses_range || self.sensor.sigma_range > 0.0)) {
            bad(
                "sensor.sigma_range",
                format!("must be > 0 m, got {}", self.sensor.sigma_range),
            );
        }
        if !(self.sensor.sigma_bearing_deg.is_finite() && (!uses_bearing || self.sensor.sigma_bearing_deg > 0.0)) {
            bad(
                "sensor.sigma_bearing_deg",
                format!("must be > 0 deg, got {}", self.sensor.sigma_bearing_deg),
            );
        }
        if self.estimator.fusion == FusionForm::TwoStep && self.sensor.model != SensorKind::RangeBearing {
            bad(
                "estimator.fusion",
                "\"two_step\" needs sensor.model = \"range_bearing\" (a single bearing or range cannot be inverted); use \"ekf\"".into(),
            );
        }
        if !(self.estimator.q.is_finite() && self.estimator.q >= 0.0) {
            bad("estimator.q", format!("must be >= 0, got {}", self.estimator.q));
        }
        if !(self.estimator.n_sigma.is_finite() && self.estimator.n_sigma > 0.0) {
            bad(
                "estimator.n_sigma",
                format!("must be > 0, got {}", self.estimator.n_sigma),
            );
        }
        if !(self.estimator.init_sigma_v.is_finite() && self.estimator.init_sigma_v > 0.0) {
            bad(
                "estimator.init_sigma_v",
                format!("must be > 0 m/s, got {}", self.estimator.init_sigma_v),
            );
        }
        if !finite2(&self.estimator.prior_position) {
            bad("estimator.prior_position", "must be finite".into());
        }
        if !(self.estimator.prior_sigma.is_finite() && self.estimator.prior_sigma > 0.0) {
            bad(
                "estimator.prior_sigma",
                format!("must be > 0 m, got {}", self.estimator.prior_sigma),
            );
        }
        if !(self.guidance.standoff.is_finite() && self.guidance.standoff > 0.0) {
            bad(
                "guidance.standoff",
                format!("must be > 0 m, got {}", self.guidance.standoff),
            );
        }
        if !(self.guidance.lambda.is_finite() && self.guidance.lambda > 0.0) {
            bad(
                "guidance.lambda",
                format!("must be > 0 1/s, got {}", self.guidance.lambda),
            );
        }
        if !(self.guidance.k.is_finite() && self.guidance.k >= 0.0) {
            bad("guidance.k", format!("must be >= 0, got {}", self.guidance.k));
        }
        if !LATENCIES.contains(&self.comms.latency) {
            bad(
                "comms.latency",
                format!(
                    "must be 0 (instant fusion) or 1 (one period, one wake-up per step), got {}",
                    self.comms.latency
                ),
            );
        }
        if self.agents.is_empty() {
            bad(
                "agents",
                "at least one [[agents]] entry is needed (or --agents N)".into(),
            );
        }
        if self.agents.len() > MAX_AGENTS {
            bad(
                "agents",
                format!("at most {MAX_AGENTS} agents, got {}", self.agents.len()),
            );
        }
        let tx = self.target.velocity[0] - self.wind.velocity[0];
        let ty = self.target.velocity[1] - self.wind.velocity[1];
        let virtual_speed = (tx * tx + ty * ty).sqrt();
        for (i, a) in self.agents.iter().enumerate() {
            let p = |k: &str| format!("agents[{i}].{k}");
            if !finite2(&a.position) {
                bad(&p("position"), "must be finite".into());
            }
            if !a.heading_deg.is_finite() {
                bad(&p("heading_deg"), "must be finite".into());
            }
            if !(a.v_min.is_finite() && a.v_min > 0.0) {
                bad(&p("v_min"), format!("must be > 0 m/s (eq 2), got {}", a.v_min));
            }
            if !(a.v_max.is_finite() && a.v_max >= a.v_min) {
                bad(&p("v_max"), format!("must be >= v_min = {}, got {}", a.v_min, a.v_max));
            }
            if !(a.v0.is_finite() && a.v0 >= a.v_min && a.v0 <= a.v_max) {
                bad(
                    &p("v0"),
                    format!("must lie in [v_min, v_max] = [{}, {}], got {}", a.v_min, a.v_max, a.v0),
                );
            }
            if !(a.omega_max.is_finite() && a.omega_max > 0.0) {
                bad(&p("omega_max"), format!("must be > 0 rad/s, got {}", a.omega_max));
            }
            if a.v_min.is_finite() && a.v_min <= virtual_speed {
                bad(
                    &p("v_min"),
                    format!(
                        "the robot must be faster than target plus wind ({virtual_speed:.2} m/s) at every speed it may fly (eq 17 has no positive root otherwise), got v_min = {}",
                        a.v_min
                    ),
                );
            }
        }
        let n = self.agents.len() as u32;
        for (i, f) in self.faults.iter().enumerate() {
            let p = |k: &str| format!("faults[{i}].{k}");
            if !(f.at.is_finite() && f.at >= 0.0) {
                bad(&p("at"), format!("must be >= 0 s, got {}", f.at));
            } else if f.at > self.duration {
                bad(&p("at"), format!("is after the end of the run ({} s)", self.duration));
            }
            if let NodeRef::Agent(a) = f.node
                && a >= n
            {
                bad(
                    &p("node"),
                    format!("agent:{a} does not exist (agents are 0..={})", n.saturating_sub(1)),
                );
            }
            if f.node == NodeRef::Estimator && matches!(f.action, FaultAction::Restart | FaultAction::Drop) {
                bad(
                    &p("action"),
                    "the estimator can be killed, stopped and continued only".into(),
                );
            }
            // The world never outruns the recorder (no telemetry sample is overwritten), so a
            // stopped recorder would hold the lockstep, and the planned `continue` could never
            // come: the recorder can only die.
            if f.node == NodeRef::Recorder && f.action != FaultAction::Kill {
                bad(
                    &p("action"),
                    "the recorder can be killed only (the run then stops, outcome recorder_lost)".into(),
                );
            }
            if f.action != FaultAction::Drop {
                // Unused, and neither TOML nor `--fault` can set them, but a blob can.
                if !(f.share.is_finite() && f.duration.is_finite()) {
                    bad(&p("share"), "must be finite".into());
                }
            } else {
                if !(f.share.is_finite() && (0.0..=1.0).contains(&f.share)) {
                    bad(&p("share"), format!("must be in [0, 1], got {}", f.share));
                }
                if !(f.duration.is_finite() && f.duration > 0.0) {
                    bad(&p("duration"), format!("must be > 0 s, got {}", f.duration));
                }
            }
        }
        if !(self.timing.realtime_factor.is_finite() && self.timing.realtime_factor > 0.0) {
            bad(
                "timing.realtime_factor",
                format!("must be > 0, got {}", self.timing.realtime_factor),
            );
        }
        if self.timing.deadline_ms == 0 {
            bad("timing.deadline_ms", "must be > 0".into());
        }
        if self.timing.startup_ms == 0 {
            // The world waits this long for every role's hello; 0 can only fail the run.
            bad("timing.startup_ms", "must be > 0".into());
        }
        if v.is_empty() {
            Ok(())
        } else {
            Err(ScenarioError { issues: v })
        }
    }

    /// The bincode blob the world publishes so that roles started by hand need only the run id.
    /// Begins with [`BLOB_VERSION`].
    pub fn to_blob(&self) -> Vec<u8> {
        let mut out = BLOB_VERSION.to_le_bytes().to_vec();
        // Serialising a plain data struct into a Vec cannot fail.
        if let Ok(body) = bincode::serde::encode_to_vec(self, bincode::config::standard()) {
            out.extend_from_slice(&body);
        }
        out
    }

    /// Reads a blob written by [`Scenario::to_blob`] and validates the scenario (stage 2).
    /// Whatever the blob claims, decoding allocates at most about [`MAX_BLOB_BYTES`] at once.
    ///
    /// # Errors
    /// [`BlobError`] for a blob over the limit, an unknown version, malformed content or an
    /// invalid scenario (with every issue's TOML path).
    pub fn from_blob(bytes: &[u8]) -> Result<Self, BlobError> {
        if bytes.len() > MAX_BLOB_BYTES {
            return Err(BlobError::TooLarge { len: bytes.len() });
        }
        if bytes.len() < 4 {
            return Err(BlobError::Malformed("shorter than its version header".into()));
        }
        let found = u32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]);
        if found != BLOB_VERSION {
            return Err(BlobError::Version {
                found,
                expected: BLOB_VERSION,
            });
        }
        let config = bincode::config::standard().with_limit::<MAX_BLOB_BYTES>();
        let (s, _): (Scenario, usize) =
            bincode::serde::decode_from_slice(&bytes[4..], config).map_err(|e| BlobError::Malformed(e.to_string()))?;
        s.validate().map_err(BlobError::Invalid)?;
        Ok(s)
    }
}

fn default_agent() -> AgentSpec {
    AgentSpec {
        position: [800.0, 800.0],
        heading_deg: 0.0,
        v0: 20.0,
        v_min: 15.0,
        v_max: 25.0,
        omega_max: 0.2,
    }
}

/// Embedded scenarios: (name, TOML text).
pub const EMBEDDED: &[(&str, &str)] = &[
    ("paper", include_str!("../../scenarios/paper.toml")),
    ("paper-original", include_str!("../../scenarios/paper-original.toml")),
    ("single-robot", include_str!("../../scenarios/single-robot.toml")),
    (
        "four-robots-wind",
        include_str!("../../scenarios/four-robots-wind.toml"),
    ),
    ("turning-target", include_str!("../../scenarios/turning-target.toml")),
];

/// The TOML text of an embedded scenario.
pub fn embedded(name: &str) -> Option<&'static str> {
    EMBEDDED.iter().find(|(n, _)| *n == name).map(|(_, t)| *t)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_embedded_scenario_loads() {
        for (name, text) in EMBEDDED {
            let s = load(text).unwrap_or_else(|e| panic!("{name}: {:?}", e.issues));
            assert!(!s.agents.is_empty(), "{name}");
        }
    }

    /// One check reports both stages: an unknown key does not hide a bad value, and a value
    /// stage 1 refused (replaced by its default) is not blamed again by stage 2.
    #[test]
    fn both_stages_report_at_once() {
        let text = format!(
            "typo = 1\n{}",
            embedded("paper")
                .unwrap()
                .replace("sigma_range = 200.0", "sigma_range = -5.0")
                .replace("mode = \"lockstep\"", "mode = \"sometimes\"")
        );
        let issues = load(&text).unwrap_err().issues;
        let paths: Vec<&str> = issues.iter().map(|i| i.path.as_str()).collect();
        assert_eq!(paths, ["timing.mode", "typo", "sensor.sigma_range"], "{issues:?}");
        let (s, stage_one) = parse_all(&text).unwrap();
        assert_eq!(stage_one.len(), 2);
        assert_eq!(s.timing.mode, TimeMode::Lockstep, "the refused value's default");
        assert!(parse("not = [toml").is_err() && parse_all("not = [toml").is_err());
    }

    /// `[comms] latency` defaults to 1, `paper-original` pins the paper's 0, and anything else
    /// is refused with its path, as an unknown key of the table is.
    #[test]
    fn comms_latency_is_0_or_1() {
        let paper = load(embedded("paper").unwrap()).unwrap();
        let original = load(embedded("paper-original").unwrap()).unwrap();
        assert_eq!((paper.comms.latency, original.comms.latency), (1, 0));
        // Apart from its name and the latency, paper-original is the paper scenario.
        let mut same = original.clone();
        same.name = paper.name.clone();
        same.comms = paper.comms.clone();
        assert_eq!(same, paper);
        assert_eq!(parse("").unwrap().comms.latency, 1);
        for (text, path) in [
            ("[comms]\nlatency = 2", "comms.latency"),
            ("[comms]\nlatency = -1", "comms.latency"),
            ("[comms]\ndelay = 1", "comms.delay"),
        ] {
            let issues = load(text).unwrap_err().issues;
            assert!(issues.iter().any(|i| i.path == path), "{text}: {issues:?}");
        }
    }

    #[test]
    fn paper_scenario_has_the_papers_values() {
        let s = load(embedded("paper").unwrap()).unwrap();
        assert_eq!(s.agents.len(), 2);
        assert_eq!(s.agents[1].position, [900.0, 890.0]);
        assert_eq!(s.sensor.sigma_range, 200.0);
        assert_eq!(s.estimator.q, 1.0);
        assert_eq!(s.guidance.standoff, 300.0);
        assert_eq!(s.steps(), 300);
    }

    #[test]
    fn collects_every_issue_with_its_path() {
        let text = r#"
            duration = "long"
            bogus = 1
            [sensor]
            sigma_range = -3.0
            colour = "red"
            [[agents]]
            v_min = 30.0
            v_max = 20.0
            [[faults]]
            at = 10.0
            action = "kill"
            node = "agent:7"
        "#;
        let e = parse(text).unwrap_err();
        let paths: Vec<&str> = e.issues.iter().map(|i| i.path.as_str()).collect();
        assert!(paths.contains(&"duration"), "{paths:?}");
        assert!(paths.contains(&"bogus"), "{paths:?}");
        assert!(paths.contains(&"sensor.colour"), "{paths:?}");
        // Stage 2 on a file without stage-1 problems.
        let text2 = text
            .replace("duration = \"long\"\n", "")
            .replace("bogus = 1\n", "")
            .replace("colour = \"red\"\n", "");
        let e2 = load(&text2).unwrap_err();
        let paths2: Vec<&str> = e2.issues.iter().map(|i| i.path.as_str()).collect();
        for p in [
            "sensor.sigma_range",
            "agents[0].v_max",
            "agents[0].v0",
            "faults[0].node",
        ] {
            assert!(paths2.contains(&p), "{p} missing in {paths2:?}");
        }
    }

    #[test]
    fn too_slow_robot_is_rejected() {
        let text = "[target]\nvelocity = [30.0, 0.0]\n[[agents]]\n";
        let e = load(text).unwrap_err();
        assert!(
            e.issues
                .iter()
                .any(|i| i.path == "agents[0].v_min" && i.message.contains("faster"))
        );
    }

    #[test]
    fn blob_round_trips_and_refuses_other_versions() {
        let s = load(embedded("paper").unwrap()).unwrap();
        let b = s.to_blob();
        assert_eq!(Scenario::from_blob(&b).unwrap(), s);
        let mut bad = b.clone();
        bad[0] = 99;
        assert!(matches!(
            Scenario::from_blob(&bad),
            Err(BlobError::Version { found: 99, .. })
        ));
        assert!(Scenario::from_blob(&b[..10]).is_err());
    }

    #[test]
    fn fault_specs_parse() {
        let f = parse_fault_spec("120:kill:agent:2").unwrap();
        assert_eq!((f.at, f.action, f.node), (120.0, FaultAction::Kill, NodeRef::Agent(2)));
        let f = parse_fault_spec("60:drop:agent:1:0.3:50").unwrap();
        assert_eq!((f.share, f.duration), (0.3, 50.0));
        assert_eq!(parse_fault_spec("50:kill:estimator").unwrap().node, NodeRef::Estimator);
        assert_eq!(parse_fault_spec("50:kill:recorder").unwrap().node, NodeRef::Recorder);
        assert!(parse_fault_spec("50:kill:recorder:1").is_err());
        assert!(parse_fault_spec("x:kill:agent:1").is_err());
        assert!(parse_fault_spec("1:explode:agent:1").is_err());
        // Only a drop has a share and a duration; a kill that names them would ignore them.
        for spec in [
            "120:kill:agent:2:0.5:10",
            "3:stop:estimator:0.1",
            "5:restart:agent:0:1:2",
        ] {
            let e = parse_fault_spec(spec).unwrap_err();
            assert!(e.contains("only a drop"), "{spec}: {e}");
        }
        assert!(parse_fault_spec("1:drop:agent:1:0.5:x").is_err());
    }

    /// The recorder can be killed (the soak kills it); any other fault of it is refused by
    /// name, as the estimator's restart is.
    #[test]
    fn the_recorder_can_be_killed_only() {
        let mut s = load(embedded("paper").unwrap()).unwrap();
        for spec in [
            "10:kill:recorder",
            "20:stop:recorder",
            "30:continue:recorder",
            "40:drop:recorder",
        ] {
            s.faults.push(parse_fault_spec(spec).unwrap());
        }
        let e = s.validate().unwrap_err();
        let paths: Vec<&str> = e.issues.iter().map(|i| i.path.as_str()).collect();
        assert_eq!(
            paths,
            ["faults[1].action", "faults[2].action", "faults[3].action"],
            "{e:?}"
        );
        s.faults.truncate(1);
        assert!(s.validate().is_ok());
        let toml = "[[faults]]\nat = 10.0\naction = \"kill\"\nnode = \"recorder\"\n";
        assert_eq!(parse(toml).unwrap().faults[0].node, NodeRef::Recorder);
    }

    /// Regression (found by `protocol/tests/fuzz.rs`, `scenario_any_key_or_string`): an empty
    /// key gave an issue with an empty path, a key with a dot one that named another path, and
    /// a key or a choice with a newline an issue of two lines. Without the quoting the paths
    /// are `""`, `sensor.a.b` and `a` + newline + `b`.
    #[test]
    fn an_unusual_key_is_quoted_in_its_path_and_every_issue_is_one_line() {
        let text = "\"\" = 1\n\"a\\nb\" = 2\n[sensor]\n\"a.b\" = 3\nmodel = \"x\\ny\"\n";
        let issues = parse(text).unwrap_err().issues;
        let paths: Vec<&str> = issues.iter().map(|i| i.path.as_str()).collect();
        assert_eq!(
            paths,
            ["sensor.model", "sensor.\"a.b\"", "\"\"", "\"a\\nb\""],
            "{issues:?}"
        );
        for i in &issues {
            assert!(!i.to_string().contains('\n'), "{i}");
        }
    }

    /// Regression (found by `protocol/tests/fuzz.rs`, `scenario_value_at_every_key`):
    /// `estimator.prior_position = [nan, 0.0]` passed validation (a NaN prior for bearing- and
    /// range-only starts), and so did a NaN sigma the sensor model does not use; either makes
    /// scenario.json and summary.json unreadable (JSON has no NaN). Without the checks both
    /// load.
    #[test]
    fn a_non_finite_prior_position_or_unused_sigma_is_refused() {
        let paper = embedded("paper").unwrap();
        let text = format!("{paper}\n").replace(
            "track_exchange = true",
            "track_exchange = true\nprior_position = [nan, 0.0]",
        );
        let paths: Vec<String> = load(&text).unwrap_err().issues.into_iter().map(|i| i.path).collect();
        assert_eq!(paths, ["estimator.prior_position"]);
        let text = paper
            .replace("model = \"range_bearing\"", "model = \"bearing\"")
            .replace("sigma_range = 200.0", "sigma_range = nan")
            .replace("fusion = \"two_step\"", "fusion = \"ekf\"");
        let paths: Vec<String> = load(&text).unwrap_err().issues.into_iter().map(|i| i.path).collect();
        assert_eq!(paths, ["sensor.sigma_range"]);
    }

    /// Regression (found by `protocol/tests/fuzz.rs`, `fault_spec_parts`): a drop with parts
    /// after its SHARE:DURATION was accepted and the extra parts ignored. Without the check
    /// both specs parse.
    #[test]
    fn a_drop_with_more_than_share_and_duration_is_refused() {
        for spec in ["0:drop:estimator:0:0:0", "60:drop:agent:1:0.2:100:5"] {
            let e = parse_fault_spec(spec).unwrap_err();
            assert!(e.contains("at most SHARE:DURATION"), "{spec}: {e}");
        }
        assert!(parse_fault_spec("60:drop:agent:1:0.2:100").is_ok());
    }

    #[test]
    fn a_share_or_duration_on_a_fault_that_is_not_a_drop_is_refused() {
        let text = "[[faults]]\nat = 10.0\naction = \"kill\"\nnode = \"agent:1\"\nshare = 0.5\n\n[[faults]]\nat = 20.0\naction = \"drop\"\nnode = \"agent:0\"\nshare = 0.5\nduration = 5.0\n";
        let e = parse(text).unwrap_err();
        let paths: Vec<&str> = e.issues.iter().map(|i| i.path.as_str()).collect();
        assert_eq!(paths, ["faults[0].share"], "{e:?}");
    }

    #[test]
    fn a_zero_start_up_limit_and_an_infinite_duration_are_refused_by_name() {
        let mut s = load(embedded("paper").unwrap()).unwrap();
        s.timing.startup_ms = 0;
        s.duration = f64::INFINITY;
        let e = s.validate().unwrap_err();
        let paths: Vec<&str> = e.issues.iter().map(|i| i.path.as_str()).collect();
        assert!(paths.contains(&"timing.startup_ms"), "{e:?}");
        let d = e
            .issues
            .iter()
            .find(|i| i.path == "duration")
            .expect("a duration issue");
        assert!(d.message.contains("finite"), "{}", d.message);
    }

    #[test]
    fn agent_count_override_places_robots_on_a_ring() {
        let s = load(embedded("paper").unwrap()).unwrap().with_agent_count(5);
        assert_eq!(s.agents.len(), 5);
        s.validate().unwrap();
        let r0 = (s.agents[0].position[0].powi(2) + s.agents[0].position[1].powi(2)).sqrt();
        let r3 = (s.agents[3].position[0].powi(2) + s.agents[3].position[1].powi(2)).sqrt();
        assert!((r0 - r3).abs() < 1e-6);
        // Every robot's heading makes the same angle with its line of sight to the target as the
        // first robot's: none starts flying away while the others close in.
        let off = |a: &AgentSpec| {
            let los = (-a.position[1]).atan2(-a.position[0]).to_degrees();
            (a.heading_deg - los).rem_euclid(360.0)
        };
        for a in &s.agents {
            assert!((off(a) - off(&s.agents[0])).abs() < 1e-9, "{a:?}");
        }
    }
}
