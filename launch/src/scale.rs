//! `standoff scale`: how the lockstep swarm scales with the number of agents N, against two
//! floors (see [`crate::floor`] and `docs/performance.md`):
//!
//! | mode            | what runs                                                                   |
//! |-----------------|-----------------------------------------------------------------------------|
//! | `swarm`         | `standoff run --agents N --timing`: world, N agents, estimator, recorder     |
//! | `ipc_floor`     | `floor-world`, N `floor-agent`s, `floor-estimator`, `floor-recorder`: every |
//! |                 | message and wake-up of the swarm (one barrier per step), no math             |
//! | `compute_floor` | `floor-compute`: every agent's step functions in one process, no IPC         |
//! | `ipc_broadcast` | the IPC floor with all-to-all peer messages instead of the world's relay (the |
//! |                 | swarm's former pattern, for comparison, on request)                          |
//! | `swarm_two_barriers` | the swarm with `STANDOFF_BARRIERS=2`: observations sent with the MEASURE |
//! |                 | tick, two barriers per step (the former step, for comparison, on request)    |
//! | `ipc_two_barriers` | the IPC floor with two barriers per step (observations sent with the     |
//! |                 | MEASURE tick: the swarm's former pattern, for comparison, on request)        |
//! | `ipc_barrier`   | the bare world → agents → world barrier the reference figures are    |
//! |                 | for: one tick waking the swarm, one answer per agent (the host, on request)  |
//! | `ipc_one_wake`  | the IPC floor of a protocol with one wake-up per agent and step: the world   |
//! |                 | relays every raw observation, no `Info` half (for comparison, on request)    |
//!
//! For every N, mode and repeat it spawns the run as a child of this executable, watches it
//! from outside and reads what it wrote:
//! - **step times**: `timing.csv` (`step,wall_ns,measure_ns,fuse_ns`, measured by the world
//!   around each step and its two halves, `standoff_protocol::timing`);
//!   step 0 carries connection set-up and is left out, so K steady steps remain. steps/s is
//!   K / (sum of steady step times), the median over repeats; latency median and p99 pool the
//!   steady steps of all repeats.
//! - **start-up**: an observer node in the run's iceoryx2 prefix listens on the swarm's wake-up
//!   service and tick stream until the first tick (then drops its listener, so it does not wake
//!   during the steps); start-up is spawn → first tick.
//! - **throughput on the wall clock**: the observer's tick subscriber (drained only when the
//!   sampler runs) dates the steps: `wall_steps_per_s` is a cross-check of steps/s by another
//!   clock (the world's steps run from one start to the next, so only the loop's own
//!   bookkeeping lies between them).
//! - **CPU, context switches, memory**: `/proc/<pid>/schedstat` (ns on the CPU), `status`
//!   (`VmHWM`, `RssAnon`, context switches) of every process of the run, sampled every 2N ms
//!   (10..100 ms) while it steps; CPU and switches per agent-step are differences between the
//!   first and the last sample taken while stepping, so start-up and teardown are excluded.
//!   (Sampling is a clock of the instrument, not a wait of the system under test.)
//! - **shared memory**: the apparent and allocated sizes of the `/dev/shm` objects under the
//!   run's prefix `so_<run id>_`, the maximum over the scans.
//! - **messages and bytes per step** follow from the design ([`traffic`]), not from counting.
//!
//! Outputs: `scale.csv`, `scale.md`, `scale_steps.{png,svg}`, `scale_latency.{png,svg}` (log-log;
//! `--replot` draws them again from `scale.csv`) and every run's own directory `MODE-N-R/`.
//!
//! Invariants: the tables are a pure function of the measured runs (sorted by N, mode, repeat);
//! a failed run is reported with its reason and left out of the statistics, and makes the
//! command exit non-zero. What it does not do: pin processes to cores, or assert a time.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use plotters::coord::Shift;
use plotters::prelude::*;
use standoff_protocol::msg::{self, Info, Obs, State, TelemetryRow, Tick, Track, tick_kind};
use standoff_protocol::service::{self, Inbox, Ipc, Qos, RunId, names, open_pubsub, spec};
use standoff_protocol::timing::{self, StepTiming};

use crate::cli::code;
use crate::floor::Pattern;
use crate::interrupt::Interrupt;

/// What one run of the experiment measures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, clap::ValueEnum)]
pub enum Mode {
    /// The real multi-process swarm (`standoff run`).
    #[value(name = "swarm")]
    Swarm,
    /// Bare iceoryx2 processes with every message and wake-up of the swarm (agents, estimator,
    /// recorder; one barrier per step), no math.
    #[value(name = "ipc_floor")]
    IpcFloor,
    /// The step functions in one process, no IPC.
    #[value(name = "compute_floor")]
    ComputeFloor,
    /// The IPC floor with every agent broadcasting to every peer instead of the world's relay
    /// (the swarm's former pattern, for comparison; not run unless asked for).
    #[value(name = "ipc_broadcast")]
    IpcBroadcast,
    /// The IPC floor with two barriers per step: every observation sent with the MEASURE tick,
    /// which wakes the swarm (the swarm's former pattern, for comparison; not run unless asked
    /// for).
    #[value(name = "ipc_two_barriers")]
    IpcTwoBarriers,
    /// The swarm with two barriers per step (`STANDOFF_BARRIERS=2`: the world sends no
    /// observation ahead; the same results), for comparison; not run unless asked for.
    #[value(name = "swarm_two_barriers")]
    SwarmTwoBarriers,
    /// The bare barrier of the reference figures: one tick that wakes the swarm, one
    /// answer per agent that wakes the world; no observations, relays, estimator or recorder.
    /// It measures the host: how fast this machine wakes N processes and hears from them. Not
    /// run unless asked for.
    #[value(name = "ipc_barrier")]
    IpcBarrier,
    /// The IPC floor of a protocol the swarm does not have: the world relays every robot's raw
    /// observation as one slice with the FUSE tick, so each agent is woken once per step and
    /// answers with its `State` alone (no `Info` half); for comparison, not run unless asked for.
    #[value(name = "ipc_one_wake")]
    IpcOneWake,
}

impl Mode {
    /// Whether the run is the real swarm (`standoff run`, with its run directory).
    pub fn is_swarm(self) -> bool {
        matches!(self, Mode::Swarm | Mode::SwarmTwoBarriers)
    }

    /// The message pattern of an IPC floor mode (`None`: the swarm or the compute floor).
    pub fn floor_pattern(self) -> Option<Pattern> {
        match self {
            Mode::IpcFloor => Some(Pattern::Relay),
            Mode::IpcBroadcast => Some(Pattern::Broadcast),
            Mode::IpcTwoBarriers => Some(Pattern::TwoBarriers),
            Mode::IpcBarrier => Some(Pattern::Barrier),
            Mode::IpcOneWake => Some(Pattern::OneWake),
            Mode::Swarm | Mode::SwarmTwoBarriers | Mode::ComputeFloor => None,
        }
    }

    /// The name used on the command line and in the tables.
    pub fn name(self) -> &'static str {
        match self {
            Mode::Swarm => "swarm",
            Mode::IpcFloor => "ipc_floor",
            Mode::ComputeFloor => "compute_floor",
            Mode::IpcBroadcast => "ipc_broadcast",
            Mode::IpcTwoBarriers => "ipc_two_barriers",
            Mode::SwarmTwoBarriers => "swarm_two_barriers",
            Mode::IpcBarrier => "ipc_barrier",
            Mode::IpcOneWake => "ipc_one_wake",
        }
    }

    fn tag(self) -> &'static str {
        match self {
            Mode::Swarm => "sw",
            Mode::IpcFloor => "ip",
            Mode::ComputeFloor => "cp",
            Mode::IpcBroadcast => "ib",
            Mode::IpcTwoBarriers => "i2",
            Mode::SwarmTwoBarriers => "s2",
            Mode::IpcBarrier => "bb",
            Mode::IpcOneWake => "ow",
        }
    }
}

/// `standoff scale`.
#[derive(Debug, Clone, clap::Args)]
pub struct ScaleArgs {
    /// Scenario file or embedded name (default: paper); its first robot is replicated N times.
    pub scenario: Option<String>,
    /// Swarm sizes N, comma-separated (1..=64 each).
    #[arg(long, value_delimiter = ',', default_value = "1,2,4,8,16,32,64")]
    pub agents: Vec<usize>,
    /// Steady lockstep steps per run (step 0, with its connection set-up, comes on top).
    #[arg(long, default_value_t = 1000)]
    pub steps: u64,
    /// Runs per N and mode; the tables give medians over them.
    #[arg(long, default_value_t = 3)]
    pub repeats: usize,
    /// Modes to run, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "swarm,ipc_floor,compute_floor")]
    pub modes: Vec<Mode>,
    /// Output directory (default: runs/scale).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Override the scenario's seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Kill a run that has not finished after this many seconds.
    #[arg(long, default_value_t = 300)]
    pub timeout_s: u64,
    /// Do not print progress.
    #[arg(long)]
    pub quiet: bool,
    /// Run nothing: draw the figures again from `OUT/scale.csv`.
    #[arg(long)]
    pub replot: bool,
    /// Keep every swarm run's `telemetry.csv`, `track.csv` and `run.mcap` (by default they are
    /// removed once the run is measured: 55 MB per 64-agent run of 1000 steps, 0.3 GB for the
    /// default N = 1..64 with 3 repeats; the recorder still writes them, so their cost is
    /// measured).
    #[arg(long)]
    pub keep_telemetry: bool,
}

/// Messages of one lockstep step, from the design (not counted at run time).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Traffic {
    /// Samples published per step.
    pub msgs: u64,
    /// Payload bytes published per step (`size_of` of the wire structs; iceoryx2's per-sample
    /// header is not included).
    pub bytes: u64,
    /// Samples received per step (a broadcast sample counts once per subscriber).
    pub deliveries: u64,
    /// Payload bytes received per step.
    pub delivered_bytes: u64,
    /// Event notifications sent per step (`Notifier::notify` calls).
    pub notifications: u64,
    /// Listener wake-ups those notifications cause per step (one datagram per listener).
    pub wakeups: u64,
}

/// The traffic of one step of `mode` with `n` agents (`docs/performance.md` derives it):
///
/// - `swarm`: the world publishes N `Obs`, 2 `Tick`s (MEASURE, FUSE), the two relay slices (every
///   `Info`, every `State` of the step) and one telemetry slice of N `TelemetryRow`s; every agent
///   publishes one `Info` and one `State` on the uplink; the estimator one `Track`: 3N + 6
///   samples. Ticks reach N agents, the estimator, the recorder and the launcher; the uplink
///   reaches the world only; each relay reaches N agents and the estimator; the track reaches
///   world and recorder: 7N + 11 deliveries. The world wakes the swarm (N agents + estimator
///   listen) once, at FUSE, and each agent alone once, with its next observation; the MEASURE
///   tick wakes nobody (`standoff_world::shell`, a steady step without degraded agents); every
///   agent notifies the world twice, the estimator the world's flow channel once: 3N + 2
///   notifications, 4N + 2 wake-ups. Only what happens every step is counted: the recorder
///   reads in batches, so its `Progress` sample and notification, and the world's wake-up of
///   it, come once every `Qos::recorder_wake_every` steps (16) and are left out.
/// - `ipc_floor`: the same messages and wake-ups (`floor_side`: a floor estimator and recorder
///   beside the floor agents): 3N + 6 samples, 7N + 11 deliveries.
/// - `ipc_two_barriers`: the same samples; the MEASURE tick wakes the swarm instead of the N
///   single wake-ups: N - 1 notifications fewer and one wake-up (the estimator's) more.
/// - `ipc_broadcast`: every agent's `Info` and `State` go to every agent and the world directly
///   (no relay): 3N + 2 samples, 2N² + 5N deliveries.
/// - `ipc_barrier`: one tick to N agents, one `State` from each to the world: N + 1 samples, 2N
///   deliveries; N + 1 notifications, which send 2N datagrams (the tick's to N listeners, and
///   each answer's to the world's).
/// - `ipc_one_wake`: the world publishes one tick, the two relay slices (the N raw observations,
///   an `Info` each in size, and the N `State`s of the step before) and the telemetry slice;
///   every agent one `State`; the estimator one `Track`: N + 5 samples, 4N + 8 deliveries. One
///   fan-out to the N agents and the estimator, N answers and the track to the world: N + 2
///   notifications, 2N + 2 datagrams.
/// - `compute_floor`: nothing crosses a process boundary.
pub fn traffic(mode: Mode, n: u64) -> Traffic {
    let sz = |s: usize| s as u64;
    let (obs, tick, info, state) = (
        sz(size_of::<Obs>()),
        sz(size_of::<Tick>()),
        sz(size_of::<Info>()),
        sz(size_of::<State>()),
    );
    match mode {
        // The relay floor carries every message of the swarm (`floor_side`).
        Mode::Swarm | Mode::IpcFloor => {
            let two = traffic(Mode::IpcTwoBarriers, n);
            Traffic {
                notifications: two.notifications - 1 + n,
                wakeups: two.wakeups - 1,
                ..two
            }
        }
        // Two barriers: two fan-outs to N agents and the estimator per step.
        Mode::IpcTwoBarriers | Mode::SwarmTwoBarriers => {
            let (row, track) = (sz(size_of::<TelemetryRow>()), sz(size_of::<Track>()));
            let tick_subs = n + 3;
            let relay_subs = n + 1;
            Traffic {
                msgs: 3 * n + 6,
                bytes: n * obs + 2 * tick + 2 * n * (info + state) + n * row + track,
                deliveries: n + 2 * tick_subs + 2 * n + 2 * relay_subs + 1 + 2,
                delivered_bytes: n * obs
                    + 2 * tick_subs * tick
                    + n * (info + state)
                    + relay_subs * n * (info + state)
                    + n * row
                    + 2 * track,
                // Ticks (MEASURE, FUSE), the agents' two answers, the estimator's track.
                notifications: 2 + 2 * n + 1,
                wakeups: 2 * (n + 1) + 2 * n + 1,
            }
        }
        Mode::IpcBroadcast => {
            let peer_subs = n + 1;
            Traffic {
                msgs: 3 * n + 2,
                bytes: n * obs + 2 * tick + n * info + n * state,
                deliveries: n + 2 * n + 2 * n * peer_subs,
                delivered_bytes: n * obs + 2 * n * tick + n * peer_subs * (info + state),
                notifications: 2 + 2 * n,
                wakeups: 2 * n + 2 * n,
            }
        }
        Mode::IpcOneWake => {
            let (row, track) = (sz(size_of::<TelemetryRow>()), sz(size_of::<Track>()));
            let tick_subs = n + 3;
            let relay_subs = n + 1;
            Traffic {
                msgs: n + 5,
                bytes: tick + n * (info + state) + n * state + n * row + track,
                deliveries: tick_subs + 2 * relay_subs + n + 1 + 2,
                delivered_bytes: tick_subs * tick + relay_subs * n * (info + state) + n * state + n * row + 2 * track,
                notifications: 1 + n + 1,
                wakeups: (n + 1) + n + 1,
            }
        }
        Mode::IpcBarrier => Traffic {
            msgs: n + 1,
            bytes: tick + n * state,
            deliveries: 2 * n,
            delivered_bytes: n * tick + n * state,
            notifications: 1 + n,
            wakeups: 2 * n,
        },
        Mode::ComputeFloor => Traffic::default(),
    }
}

/// One process's `/proc` counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
struct ProcCounters {
    /// Time on the CPU, ns (`schedstat`).
    cpu_ns: u64,
    /// Voluntary plus involuntary context switches.
    ctxsw: u64,
    /// Peak resident set, kB (`VmHWM`).
    hwm_kb: u64,
    /// Private resident memory, kB (`RssAnon`).
    anon_kb: u64,
}

fn read_counters(pid: u32) -> Option<ProcCounters> {
    let sched = std::fs::read_to_string(format!("/proc/{pid}/schedstat")).ok()?;
    let cpu_ns = sched.split_whitespace().next()?.parse().ok()?;
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let find = |name: &str| -> Option<u64> {
        status
            .lines()
            .find(|l| l.starts_with(name))
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|v| v.parse().ok())
    };
    // A zombie (exited, not yet reaped) has no memory lines: it is gone for the sampler.
    find("VmHWM:")?;
    let field = |name: &str| find(name).unwrap_or(0);
    Some(ProcCounters {
        cpu_ns,
        ctxsw: field("voluntary_ctxt_switches:") + field("nonvoluntary_ctxt_switches:"),
        hwm_kb: field("VmHWM:"),
        anon_kb: field("RssAnon:"),
    })
}

/// The children of `pid` (every thread's list).
fn children_of(pid: u32) -> Vec<u32> {
    let mut out = Vec::new();
    if let Ok(tasks) = std::fs::read_dir(format!("/proc/{pid}/task")) {
        for t in tasks.flatten() {
            if let Ok(text) = std::fs::read_to_string(t.path().join("children")) {
                out.extend(text.split_whitespace().filter_map(|v| v.parse::<u32>().ok()));
            }
        }
    }
    out.sort_unstable();
    out.dedup();
    out
}

/// The role of a `standoff` process: its subcommand (`agent`, `world`, `floor-agent`, ...).
fn role_of(pid: u32) -> String {
    std::fs::read(format!("/proc/{pid}/cmdline"))
        .ok()
        .and_then(|b| {
            b.split(|c| *c == 0)
                .nth(1)
                .map(|s| String::from_utf8_lossy(s).into_owned())
        })
        .unwrap_or_default()
}

fn is_agent(role: &str) -> bool {
    role == "agent" || role == "floor-agent"
}

fn is_world(role: &str) -> bool {
    role == "world" || role == "floor-world" || role == "floor-compute"
}

/// Sum of the apparent and allocated sizes of the `/dev/shm` objects whose name starts with
/// `prefix`, and their count.
fn shm_usage(prefix: &str) -> (u64, u64, u64) {
    use std::os::unix::fs::MetadataExt;
    let mut apparent = 0;
    let mut allocated = 0;
    let mut count = 0;
    if let Ok(dir) = std::fs::read_dir("/dev/shm") {
        for e in dir.flatten() {
            if e.file_name().to_string_lossy().starts_with(prefix)
                && let Ok(m) = e.metadata()
            {
                apparent += m.len();
                allocated += m.blocks() * 512;
                count += 1;
            }
        }
    }
    (apparent, allocated, count)
}

/// What the sampler keeps of one process.
#[derive(Debug, Clone, Default)]
struct ProcTrack {
    role: String,
    /// First sample while stepping: (step, counters).
    first: Option<(u64, ProcCounters)>,
    /// Last sample while stepping.
    last: Option<(u64, ProcCounters)>,
    /// Last sample of any kind (for the memory high-water mark).
    latest: Option<ProcCounters>,
}

/// Watches one run from outside: an iceoryx2 observer in the run's prefix (first tick, current
/// step) and `/proc` samples of its processes.
struct Watch {
    _node: Node<Ipc>,
    tick: Subscriber<Ipc, Tick, ()>,
    inbox: Option<Inbox>,
    step: Option<u64>,
    stopped: bool,
    shm_prefix: String,
    procs: BTreeMap<u32, ProcTrack>,
    /// (wall time since spawn, step) of the first and last sample while stepping.
    first_at: Option<(Duration, u64)>,
    last_at: Option<(Duration, u64)>,
    shm: (u64, u64, u64),
    samples: u64,
}

impl Watch {
    fn new(run: &RunId, n: usize) -> Result<Self> {
        let node = service::create_node(run, "scale-observer")?;
        let boot = Qos::for_swarm(msg::MAX_AGENTS);
        let qos = Qos::for_swarm(n);
        let inbox = Inbox::new(&node, run, names::EV_SWARM, boot.slots, &boot)?;
        let tick = open_pubsub::<Tick>(&node, run, names::TICK, spec::tick(&qos), &qos)?
            .subscriber_builder()
            .create()
            .map_err(|e| anyhow!("observer tick subscriber: {e:?}"))?;
        Ok(Self {
            _node: node,
            tick,
            inbox: Some(inbox),
            step: None,
            stopped: false,
            shm_prefix: run.prefix(),
            procs: BTreeMap::new(),
            first_at: None,
            last_at: None,
            shm: (0, 0, 0),
            samples: 0,
        })
    }

    /// Drains the tick stream; true if a tick arrived.
    fn drain_ticks(&mut self) -> bool {
        let mut any = false;
        while let Ok(Some(t)) = self.tick.receive() {
            any = true;
            self.step = self.step.max(Some(t.step));
            if t.kind == tick_kind::STOP {
                self.stopped = true;
            }
        }
        any
    }

    /// Blocks (event-driven) until the first tick, a child's exit (`done`) or `limit`. Returns
    /// whether a tick came, and the exit report it took from `done` if a child exited first
    /// (the caller must still see it: it may be the lead's).
    fn await_first_tick(
        &mut self,
        limit: Instant,
        done: &mpsc::Receiver<(usize, ExitStatus)>,
    ) -> (bool, Option<(usize, ExitStatus)>) {
        loop {
            if self.drain_ticks() {
                // From now on the observer must not be woken with the swarm.
                self.inbox = None;
                return (true, None);
            }
            if Instant::now() >= limit {
                return (false, None);
            }
            match done.try_recv() {
                Ok(exit) => return (false, Some(exit)),
                Err(mpsc::TryRecvError::Disconnected) => return (false, None),
                Err(mpsc::TryRecvError::Empty) => {}
            }
            match &self.inbox {
                Some(inbox) => {
                    let _ = inbox.wait(Duration::from_millis(100));
                }
                None => return (false, None),
            }
        }
    }

    /// One sample of every process in `pids` (with their roles).
    fn sample(&mut self, since: Duration, pids: &[(u32, String)], with_shm: bool) {
        self.drain_ticks();
        self.samples += 1;
        let stepping = self.step.is_some_and(|s| s >= 1) && !self.stopped;
        let step = self.step.unwrap_or(0);
        for (pid, role) in pids {
            let Some(c) = read_counters(*pid) else { continue };
            let t = self.procs.entry(*pid).or_insert_with(|| ProcTrack {
                role: role.clone(),
                ..ProcTrack::default()
            });
            t.latest = Some(c);
            if stepping {
                if t.first.is_none() {
                    t.first = Some((step, c));
                }
                t.last = Some((step, c));
            }
        }
        if stepping {
            self.first_at.get_or_insert((since, step));
            self.last_at = Some((since, step));
        }
        if with_shm {
            let s = shm_usage(&self.shm_prefix);
            if s.0 > self.shm.0 {
                self.shm = s;
            }
        }
    }
}

/// Every how many samples `/dev/shm` is scanned: its objects are preallocated at start-up, and
/// one scan stats every object of the run (about 9000 at N=64), so a scan now and then suffices.
const SHM_EVERY: u64 = 16;

/// What one run measured.
#[derive(Debug, Clone, Default)]
struct RunResult {
    mode: Option<Mode>,
    n: usize,
    repeat: usize,
    error: Option<String>,
    /// The steady steps (step 0 left out) and their halves (`timing.csv`).
    halves: Vec<StepTiming>,
    startup_s: Option<f64>,
    startup_launcher_s: Option<f64>,
    wall_steps_per_s: Option<f64>,
    cpu_ns_per_agent_step: Option<f64>,
    cpu_ns_per_step: Option<f64>,
    world_cpu_ns_per_step: Option<f64>,
    ctxsw_per_agent_step: Option<f64>,
    rss_agent_kb: Option<u64>,
    rss_anon_agent_kb: Option<u64>,
    rss_world_kb: Option<u64>,
    rss_total_kb: Option<u64>,
    shm: Option<(u64, u64, u64)>,
    counters: Option<serde_json::Value>,
}

impl RunResult {
    fn steps_per_s(&self) -> Option<f64> {
        let total: u64 = self.halves.iter().map(|h| h.wall_ns).sum();
        (total > 0).then(|| self.halves.len() as f64 * 1e9 / total as f64)
    }

    /// The steady step times, µs.
    fn step_us(&self) -> impl Iterator<Item = f64> + '_ {
        self.halves.iter().map(|h| h.wall_ns as f64 / 1e3)
    }
}

/// Reads a `timing.csv`; returns the steady steps (step 0 dropped).
fn read_timing(path: &Path) -> Result<Vec<StepTiming>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut out = timing::from_csv(&text).with_context(|| format!("reading {}", path.display()))?;
    if out.len() < 2 {
        bail!("{}: {} steps recorded", path.display(), out.len());
    }
    out.remove(0);
    Ok(out)
}

/// Puts a finished run's files on disk before the next run starts. A 64-agent swarm run
/// writes about 56 MB (`telemetry.csv`, `run.mcap`), and the kernel writes dirty pages back
/// 30 s later, in the middle of whichever run is then being measured; flushing here keeps
/// each run's file writing in its own run (its recorder pays for the copies) and the
/// write-back between runs. Best effort: a file that cannot be flushed is left alone.
fn settle(dir: &Path) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        if e.file_type().is_ok_and(|t| t.is_file())
            && let Ok(f) = std::fs::File::open(e.path())
        {
            let _ = f.sync_all();
        }
    }
}

/// The files of a swarm run that only a reader of its telemetry needs; `standoff scale` removes
/// them once the run is measured unless `--keep-telemetry`.
const TELEMETRY_FILES: [&str; 3] = ["telemetry.csv", "track.csv", "run.mcap"];

/// Removes a measured swarm run's telemetry files (before [`settle`], so that their dirty
/// pages are dropped instead of written back). Best effort, as `settle`.
fn drop_telemetry(dir: &Path) {
    for f in TELEMETRY_FILES {
        let _ = std::fs::remove_file(dir.join(f));
    }
}

/// Starts one child of a run and tracks it, so that an interrupt of the driver reaches it.
fn spawn(p: &Plan, args: &[String], log: &std::fs::File, env: &[(&str, &str)]) -> Result<Child> {
    let mut cmd = Command::new(p.exe);
    crate::interrupt::die_with_me(&mut cmd);
    let child = cmd
        .args(args)
        .envs(env.iter().copied())
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(log.try_clone().context("duplicating the log file")?)
        .spawn()
        .with_context(|| format!("spawning {} {}", p.exe.display(), args.join(" ")))?;
    p.interrupt.track(child.id());
    Ok(child)
}

/// The last `n` lines of a run's `stderr.log`, joined, for a failure message.
fn log_tail(path: &Path, n: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
    lines[lines.len().saturating_sub(n)..].join(" | ")
}

/// Everything one run needs to be started and watched.
struct Plan<'a> {
    exe: &'a Path,
    a: &'a ScaleArgs,
    mode: Mode,
    n: usize,
    repeat: usize,
    dir: PathBuf,
    run: RunId,
    ts: f64,
    interrupt: &'a Interrupt,
}

/// Starts the children of a plan into `children`; the first child is the one whose exit ends
/// the run. On an error the children started so far are in `children`, for the caller to stop.
fn start(p: &Plan, children: &mut Vec<(String, Child)>) -> Result<()> {
    let log_path = p.dir.join("stderr.log");
    let log = std::fs::File::create(&log_path).with_context(|| format!("creating {}", log_path.display()))?;
    let rid = p.run.as_str().to_owned();
    let steps = p.a.steps.to_string();
    let n = p.n.to_string();
    let timing = p.dir.join("timing.csv").display().to_string();
    match p.mode {
        // The world has one barrier per step and no knob for a second (`STANDOFF_BARRIERS` is
        // gone): the mode stays parseable until the lab drops it, but runs nothing.
        Mode::SwarmTwoBarriers => anyhow::bail!("swarm_two_barriers is gone: the world keeps one barrier per step"),
        Mode::Swarm => {
            let mut args: Vec<String> = vec!["run".into()];
            args.extend(p.a.scenario.iter().cloned());
            if let Some(seed) = p.a.seed {
                args.extend(["--seed".into(), seed.to_string()]);
            }
            args.extend([
                "--agents".into(),
                n,
                "--duration".into(),
                format!("{}", p.a.steps as f64 * p.ts),
                "--timing".into(),
                "--quiet".into(),
                "--no-plots".into(),
                "--out".into(),
                p.dir.display().to_string(),
                "--run".into(),
                rid,
            ]);
            children.push(("launcher".to_owned(), spawn(p, &args, &log, &[])?));
        }
        Mode::IpcFloor | Mode::IpcBroadcast | Mode::IpcTwoBarriers | Mode::IpcBarrier | Mode::IpcOneWake => {
            // Every mode of this arm names its pattern (a unit test holds them to it).
            let pattern = p.mode.floor_pattern().unwrap_or(Pattern::Relay);
            let pattern_args: Vec<String> = vec!["--pattern".into(), pattern.arg()];
            // Agents first, the world last, as the launcher does; the world leads the list.
            for i in 0..p.n {
                let mut args: Vec<String> = vec![
                    "floor-agent".into(),
                    "--run".into(),
                    rid.clone(),
                    "--id".into(),
                    i.to_string(),
                    "--agents".into(),
                    n.clone(),
                ];
                args.extend(pattern_args.iter().cloned());
                children.push(("floor-agent".to_owned(), spawn(p, &args, &log, &[])?));
            }
            // The relay floor carries the estimator's and recorder's traffic too, as the
            // launcher starts them: recorder and estimator before the agents.
            if pattern.relayed() {
                for role in ["floor-recorder", "floor-estimator"] {
                    let args: Vec<String> =
                        vec![role.into(), "--run".into(), rid.clone(), "--agents".into(), n.clone()];
                    let child = spawn(p, &args, &log, &[])?;
                    children.insert(0, (role.to_owned(), child));
                }
            }
            let mut args: Vec<String> = vec![
                "floor-world".into(),
                "--run".into(),
                rid,
                "--agents".into(),
                n,
                "--steps".into(),
                steps,
                "--timing-out".into(),
                timing,
            ];
            args.extend(pattern_args);
            let world = spawn(p, &args, &log, &[])?;
            children.insert(0, ("floor-world".to_owned(), world));
        }
        Mode::ComputeFloor => {
            let mut args: Vec<String> = vec!["floor-compute".into()];
            args.extend(p.a.scenario.iter().cloned());
            if let Some(seed) = p.a.seed {
                args.extend(["--seed".into(), seed.to_string()]);
            }
            args.extend([
                "--agents".into(),
                n,
                "--steps".into(),
                steps,
                "--timing-out".into(),
                timing,
            ]);
            children.push(("floor-compute".to_owned(), spawn(p, &args, &log, &[])?));
        }
    }
    Ok(())
}

/// The pids (and roles) a run consists of right now.
/// The roles of the pids seen so far (a pid's command line is read once).
type Roles = BTreeMap<u32, String>;

fn run_pids(mode: Mode, lead: u32, own: &[(u32, String)], roles: &mut Roles) -> Vec<(u32, String)> {
    match mode {
        Mode::Swarm | Mode::SwarmTwoBarriers => {
            let mut v: Vec<(u32, String)> = children_of(lead)
                .into_iter()
                .map(|p| (p, roles.entry(p).or_insert_with(|| role_of(p)).clone()))
                .collect();
            v.push((lead, "launcher".into()));
            v
        }
        _ => own.to_vec(),
    }
}

fn kill_all(pids: &[(u32, String)], sig: Signal) {
    for (pid, _) in pids {
        let _ = kill(Pid::from_raw(*pid as i32), sig);
    }
}

/// Runs one plan and measures it.
fn measure(p: &Plan) -> RunResult {
    let mut r = RunResult {
        mode: Some(p.mode),
        n: p.n,
        repeat: p.repeat,
        ..RunResult::default()
    };
    if let Err(e) = measure_into(p, &mut r) {
        r.error = Some(format!("{e:#}"));
    }
    r
}

fn measure_into(p: &Plan, r: &mut RunResult) -> Result<()> {
    std::fs::create_dir_all(&p.dir).with_context(|| format!("creating {}", p.dir.display()))?;
    let mut watch = match p.mode {
        Mode::ComputeFloor => None,
        _ => Some(Watch::new(&p.run, p.n)?),
    };
    let t0 = Instant::now();
    let mut children = Vec::new();
    if let Err(e) = start(p, &mut children) {
        for (_, c) in &mut children {
            let _ = c.kill();
            let _ = c.wait();
            p.interrupt.untrack(c.id());
        }
        return Err(e);
    }
    let own: Vec<(u32, String)> = children.iter().map(|(role, c)| (c.id(), role.clone())).collect();
    let lead = own[0].0;
    // One thread reaps the children in order and reports each exit, so the sampler below never
    // polls for them.
    let (tx, rx) = mpsc::channel::<(usize, ExitStatus)>();
    let interrupt = p.interrupt.clone();
    let reaper = std::thread::spawn(move || {
        for (i, (_, mut c)) in children.into_iter().enumerate() {
            if let Ok(st) = c.wait() {
                interrupt.untrack(c.id());
                let _ = tx.send((i, st));
            }
        }
    });
    let limit = t0 + Duration::from_secs(p.a.timeout_s);
    // Sampling costs about 40 µs of the driver's CPU per process: keep it near 2 % of a core.
    let interval = Duration::from_millis((2 * p.n as u64).clamp(10, 100));
    let mut lead_status: Option<ExitStatus> = None;
    let mut pids = own.clone();
    let mut n_samples = 0u64;
    let mut roles = Roles::new();
    // A child that exited before the first tick was seen: the rest of the run still gets its
    // exit (it may be the lead's, which ends the run).
    let mut exited_early = None;
    if let Some(w) = watch.as_mut() {
        let (ticked, exit) = w.await_first_tick(limit, &rx);
        exited_early = exit;
        if ticked {
            r.startup_s = Some(t0.elapsed().as_secs_f64());
            // At once, so that even a run shorter than one sampling interval has its memory
            // figures.
            pids = run_pids(p.mode, lead, &own, &mut roles);
            w.sample(t0.elapsed(), &pids, true);
            n_samples += 1;
        }
    }
    let mut exited = 0;
    match exited_early {
        Some((0, st)) => lead_status = Some(st),
        Some(_) => exited += 1,
        None => {}
    }
    while lead_status.is_none() {
        match rx.recv_timeout(interval) {
            Ok((0, st)) => lead_status = Some(st),
            Ok(_) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
            Err(mpsc::RecvTimeoutError::Timeout) => {
                if Instant::now() > limit {
                    kill_all(&pids, Signal::SIGTERM);
                    std::thread::sleep(Duration::from_secs(3));
                    kill_all(&run_pids(p.mode, lead, &own, &mut roles), Signal::SIGKILL);
                    kill_all(&pids, Signal::SIGKILL);
                    let _ = reaper.join();
                    bail!(
                        "{} N={} did not finish within {} s; killed",
                        p.mode.name(),
                        p.n,
                        p.a.timeout_s
                    );
                }
                if let Some(w) = watch.as_mut() {
                    pids = run_pids(p.mode, lead, &own, &mut roles);
                    w.sample(t0.elapsed(), &pids, n_samples.is_multiple_of(SHM_EVERY));
                    n_samples += 1;
                }
            }
        }
    }
    // The lead is gone: give the rest a moment to follow, then make sure they did.
    let rest = own.len().saturating_sub(1);
    let grace = Instant::now() + Duration::from_secs(10);
    while exited < rest {
        match rx.recv_timeout(grace.saturating_duration_since(Instant::now())) {
            Ok(_) => exited += 1,
            Err(_) => {
                kill_all(&own[1..], Signal::SIGKILL);
                break;
            }
        }
    }
    let _ = reaper.join();
    let status = lead_status.ok_or_else(|| anyhow!("the {} process vanished", own[0].1))?;
    if !status.success() {
        bail!(
            "{} exited with {status}: {}",
            own[0].1,
            log_tail(&p.dir.join("stderr.log"), 4)
        );
    }
    r.halves = read_timing(&p.dir.join("timing.csv"))?;
    if p.mode.is_swarm() {
        let j: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(p.dir.join("launcher.json")).context("reading launcher.json")?,
        )?;
        r.startup_launcher_s = j.get("startup_s").and_then(serde_json::Value::as_f64);
    } else if let Ok(text) = std::fs::read_to_string(p.dir.join("timing.json")) {
        r.counters = serde_json::from_str(&text).ok();
    }
    if let Some(w) = watch {
        summarize_watch(&w, r);
        write_proc_report(&p.dir.join("procs.json"), &w)?;
    } else if let Some(c) = &r.counters {
        let steps = c.get("steps").and_then(serde_json::Value::as_u64).unwrap_or(0);
        if let Some(cpu) = c.get("cpu_ns").and_then(serde_json::Value::as_u64)
            && steps > 0
        {
            r.cpu_ns_per_step = Some(cpu as f64 / steps as f64);
            r.world_cpu_ns_per_step = r.cpu_ns_per_step;
            r.cpu_ns_per_agent_step = Some(cpu as f64 / (steps as f64 * p.n as f64));
        }
        r.rss_agent_kb = c.get("rss_peak_kb").and_then(serde_json::Value::as_u64);
        r.rss_world_kb = r.rss_agent_kb;
        r.rss_total_kb = r.rss_agent_kb;
    }
    Ok(())
}

fn summarize_watch(w: &Watch, r: &mut RunResult) {
    if let (Some((t1, s1)), Some((t2, s2))) = (w.first_at, w.last_at)
        && s2 > s1
        && t2 > t1
    {
        r.wall_steps_per_s = Some((s2 - s1) as f64 / (t2 - t1).as_secs_f64());
    }
    let mut agent_cpu = 0u64;
    let mut agent_steps = 0u64;
    let mut agent_sw = 0u64;
    let mut all_cpu = 0.0;
    let mut world_cpu = None;
    for t in w.procs.values() {
        let hwm = t.latest.map_or(0, |c| c.hwm_kb);
        let anon = t.latest.map_or(0, |c| c.anon_kb);
        r.rss_total_kb = Some(r.rss_total_kb.unwrap_or(0) + hwm);
        if is_agent(&t.role) {
            r.rss_agent_kb = Some(r.rss_agent_kb.unwrap_or(0).max(hwm));
            r.rss_anon_agent_kb = Some(r.rss_anon_agent_kb.unwrap_or(0).max(anon));
        }
        if is_world(&t.role) {
            r.rss_world_kb = Some(hwm);
        }
        if let (Some((s1, c1)), Some((s2, c2))) = (t.first, t.last)
            && s2 > s1
        {
            let per_step = c2.cpu_ns.saturating_sub(c1.cpu_ns) as f64 / (s2 - s1) as f64;
            all_cpu += per_step;
            if is_agent(&t.role) {
                agent_cpu += c2.cpu_ns.saturating_sub(c1.cpu_ns);
                agent_sw += c2.ctxsw.saturating_sub(c1.ctxsw);
                agent_steps += s2 - s1;
            }
            if is_world(&t.role) {
                world_cpu = Some(per_step);
            }
        }
    }
    if agent_steps > 0 {
        r.cpu_ns_per_agent_step = Some(agent_cpu as f64 / agent_steps as f64);
        r.ctxsw_per_agent_step = Some(agent_sw as f64 / agent_steps as f64);
        r.cpu_ns_per_step = Some(all_cpu);
        r.world_cpu_ns_per_step = world_cpu;
    }
    if w.shm.2 > 0 {
        r.shm = Some(w.shm);
    }
}

fn write_proc_report(path: &Path, w: &Watch) -> Result<()> {
    let procs: Vec<serde_json::Value> = w
        .procs
        .iter()
        .map(|(pid, t)| {
            let c = |x: Option<(u64, ProcCounters)>| {
                x.map(|(s, c)| serde_json::json!({"step": s, "cpu_ns": c.cpu_ns, "ctxsw": c.ctxsw}))
            };
            serde_json::json!({
                "pid": pid,
                "role": t.role,
                "first": c(t.first),
                "last": c(t.last),
                "hwm_kb": t.latest.map(|c| c.hwm_kb),
                "rss_anon_kb": t.latest.map(|c| c.anon_kb),
            })
        })
        .collect();
    let j = serde_json::json!({
        "samples": w.samples,
        "first": w.first_at.map(|(t, s)| serde_json::json!({"t_s": t.as_secs_f64(), "step": s})),
        "last": w.last_at.map(|(t, s)| serde_json::json!({"t_s": t.as_secs_f64(), "step": s})),
        "shm": {"bytes": w.shm.0, "allocated": w.shm.1, "objects": w.shm.2},
        "procs": procs,
    });
    std::fs::write(path, serde_json::to_string_pretty(&j)? + "\n")
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// Nearest-rank percentile of sorted values (`p` in 0..=1).
pub fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let rank = (p * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

/// Median of values (NaN for none); the mean of the middle two for an even count.
pub fn median(values: &[f64]) -> f64 {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        0.5 * (v[m - 1] + v[m])
    }
}

/// One row of `scale.csv`: the statistics of one (N, mode) over its repeats.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    /// N.
    pub agents: usize,
    /// The mode.
    pub mode: Mode,
    /// Runs that succeeded / runs made.
    pub runs_ok: usize,
    /// Runs made.
    pub runs: usize,
    /// Median over repeats of K / (sum of steady step times).
    pub steps_per_s: f64,
    /// Slowest repeat's steps/s.
    pub steps_per_s_min: f64,
    /// Fastest repeat's steps/s.
    pub steps_per_s_max: f64,
    /// Median over repeats of the steps dated by the observer per wall second.
    pub wall_steps_per_s: f64,
    /// Median steady step time over every repeat, µs.
    pub latency_median_us: f64,
    /// 99th percentile of the steady step times over every repeat, µs.
    pub latency_p99_us: f64,
    /// Median MEASURE half (tick to the last `Info`) over every steady step of every repeat, µs.
    pub measure_median_us: f64,
    /// Median FUSE half (tick to the last `State`), µs.
    pub fuse_median_us: f64,
    /// Median of the rest of a step, the world's own share (its work while the participants
    /// wait, and its flow control), µs.
    pub world_median_us: f64,
    /// Largest agent process's peak RSS (`VmHWM`), kB (compute floor: the one process).
    pub rss_peak_kb: f64,
    /// Largest agent process's private resident memory (`RssAnon`), kB.
    pub rss_anon_kb: f64,
    /// World process's peak RSS, kB.
    pub rss_world_kb: f64,
    /// Sum of every process's peak RSS, kB (shared pages counted once per process).
    pub rss_total_kb: f64,
    /// CPU time per agent per step, µs (compute floor: process CPU / (N K)).
    pub cpu_us_per_agent_step: f64,
    /// CPU time of every process of the run per step, µs.
    pub cpu_us_per_step: f64,
    /// CPU time of the world per step, µs.
    pub world_cpu_us_per_step: f64,
    /// Context switches per agent per step.
    pub ctxsw_per_agent_step: f64,
    /// Shared memory under the run's prefix, apparent bytes.
    pub shm_bytes: f64,
    /// Shared memory under the run's prefix, allocated bytes.
    pub shm_alloc_bytes: f64,
    /// Shared-memory objects under the run's prefix.
    pub shm_objects: f64,
    /// Messages per step ([`traffic`]).
    pub traffic: Traffic,
    /// Spawn to first tick, s (median).
    pub startup_s: f64,
    /// The launcher's own start-up figure (`launcher.json`), s (median).
    pub startup_launcher_s: f64,
}

fn med_of(rs: &[&RunResult], f: impl Fn(&RunResult) -> Option<f64>) -> f64 {
    let v: Vec<f64> = rs.iter().filter_map(|r| f(r)).collect();
    median(&v)
}

fn max_of(rs: &[&RunResult], f: impl Fn(&RunResult) -> Option<f64>) -> f64 {
    rs.iter().filter_map(|r| f(r)).fold(f64::NAN, f64::max)
}

/// The statistics of every (N, mode), sorted by N then mode.
fn rows(results: &[RunResult]) -> Vec<Row> {
    let mut groups: BTreeMap<(usize, Mode), Vec<&RunResult>> = BTreeMap::new();
    for r in results {
        if let Some(m) = r.mode {
            groups.entry((r.n, m)).or_default().push(r);
        }
    }
    groups
        .into_iter()
        .map(|((n, mode), all)| {
            let ok: Vec<&RunResult> = all.iter().copied().filter(|r| r.error.is_none()).collect();
            let mut pooled: Vec<f64> = ok.iter().flat_map(|r| r.step_us()).collect();
            pooled.sort_by(f64::total_cmp);
            let pooled_half = |f: fn(&StepTiming) -> u64| {
                let v: Vec<f64> = ok
                    .iter()
                    .flat_map(|r| r.halves.iter().map(|h| f(h) as f64 / 1e3))
                    .collect();
                median(&v)
            };
            Row {
                agents: n,
                mode,
                runs_ok: ok.len(),
                runs: all.len(),
                steps_per_s: med_of(&ok, RunResult::steps_per_s),
                steps_per_s_min: ok.iter().filter_map(|r| r.steps_per_s()).fold(f64::NAN, f64::min),
                steps_per_s_max: max_of(&ok, RunResult::steps_per_s),
                wall_steps_per_s: med_of(&ok, |r| r.wall_steps_per_s),
                latency_median_us: percentile(&pooled, 0.5),
                latency_p99_us: percentile(&pooled, 0.99),
                measure_median_us: pooled_half(|h| h.measure_ns),
                fuse_median_us: pooled_half(|h| h.fuse_ns),
                world_median_us: pooled_half(StepTiming::world_ns),
                rss_peak_kb: max_of(&ok, |r| r.rss_agent_kb.map(|v| v as f64)),
                rss_anon_kb: max_of(&ok, |r| r.rss_anon_agent_kb.map(|v| v as f64)),
                rss_world_kb: max_of(&ok, |r| r.rss_world_kb.map(|v| v as f64)),
                rss_total_kb: max_of(&ok, |r| r.rss_total_kb.map(|v| v as f64)),
                cpu_us_per_agent_step: med_of(&ok, |r| r.cpu_ns_per_agent_step.map(|v| v / 1e3)),
                cpu_us_per_step: med_of(&ok, |r| r.cpu_ns_per_step.map(|v| v / 1e3)),
                world_cpu_us_per_step: med_of(&ok, |r| r.world_cpu_ns_per_step.map(|v| v / 1e3)),
                ctxsw_per_agent_step: med_of(&ok, |r| r.ctxsw_per_agent_step),
                shm_bytes: max_of(&ok, |r| r.shm.map(|s| s.0 as f64)),
                shm_alloc_bytes: max_of(&ok, |r| r.shm.map(|s| s.1 as f64)),
                shm_objects: max_of(&ok, |r| r.shm.map(|s| s.2 as f64)),
                traffic: traffic(mode, n as u64),
                startup_s: med_of(&ok, |r| r.startup_s),
                startup_launcher_s: med_of(&ok, |r| r.startup_launcher_s),
            }
        })
        .collect()
}

/// Columns of `scale.csv`.
pub const CSV_HEADER: &[&str] = &[
    "agents",
    "mode",
    "runs_ok",
    "runs",
    "steps_per_s",
    "steps_per_s_min",
    "steps_per_s_max",
    "wall_steps_per_s",
    "us_per_step",
    "latency_median_us",
    "latency_p99_us",
    "rss_peak_kb",
    "rss_anon_kb",
    "rss_world_kb",
    "rss_total_kb",
    "cpu_us_per_agent_step",
    "cpu_us_per_step",
    "world_cpu_us_per_step",
    "ctxsw_per_agent_step",
    "shm_bytes",
    "shm_alloc_bytes",
    "shm_objects",
    "msgs_per_step",
    "bytes_per_step",
    "deliveries_per_step",
    "delivered_bytes_per_step",
    "notifications_per_step",
    "wakeups_per_step",
    "startup_s",
    "startup_launcher_s",
    "measure_median_us",
    "fuse_median_us",
    "world_median_us",
];

/// A number for the CSV: empty when not measured (NaN), else up to 3 decimals.
fn num(v: f64) -> String {
    if !v.is_finite() {
        String::new()
    } else if v == v.trunc() && v.abs() < 1e15 {
        format!("{v:.0}")
    } else {
        format!("{v:.3}")
    }
}

/// Writes `scale.csv`.
///
/// # Errors
/// File errors.
fn write_csv(path: &Path, rows: &[Row]) -> Result<()> {
    let mut w = csv::Writer::from_path(path).with_context(|| format!("creating {}", path.display()))?;
    w.write_record(CSV_HEADER)?;
    for r in rows {
        let t = &r.traffic;
        let rec = [
            r.agents.to_string(),
            r.mode.name().to_owned(),
            r.runs_ok.to_string(),
            r.runs.to_string(),
            num(r.steps_per_s),
            num(r.steps_per_s_min),
            num(r.steps_per_s_max),
            num(r.wall_steps_per_s),
            num(1e6 / r.steps_per_s),
            num(r.latency_median_us),
            num(r.latency_p99_us),
            num(r.rss_peak_kb),
            num(r.rss_anon_kb),
            num(r.rss_world_kb),
            num(r.rss_total_kb),
            num(r.cpu_us_per_agent_step),
            num(r.cpu_us_per_step),
            num(r.world_cpu_us_per_step),
            num(r.ctxsw_per_agent_step),
            num(r.shm_bytes),
            num(r.shm_alloc_bytes),
            num(r.shm_objects),
            t.msgs.to_string(),
            t.bytes.to_string(),
            t.deliveries.to_string(),
            t.delivered_bytes.to_string(),
            t.notifications.to_string(),
            t.wakeups.to_string(),
            num(r.startup_s),
            num(r.startup_launcher_s),
            num(r.measure_median_us),
            num(r.fuse_median_us),
            num(r.world_median_us),
        ];
        w.write_record(&rec)?;
    }
    w.flush()?;
    Ok(())
}

/// Reads the plotted columns of a `scale.csv` back (for `--replot`); other fields are NaN.
fn read_csv(path: &Path) -> Result<Vec<Row>> {
    let mut rd = csv::Reader::from_path(path).with_context(|| format!("reading {}", path.display()))?;
    let header = rd.headers()?.clone();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| h == name)
            .ok_or_else(|| anyhow!("{}: no column {name}", path.display()))
    };
    let (ia, im, is, imed, ip99) = (
        col("agents")?,
        col("mode")?,
        col("steps_per_s")?,
        col("latency_median_us")?,
        col("latency_p99_us")?,
    );
    let mut rows = Vec::new();
    for rec in rd.records() {
        let rec = rec?;
        let f = |i: usize| rec.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(f64::NAN);
        let mode = <Mode as clap::ValueEnum>::from_str(rec.get(im).unwrap_or(""), false)
            .map_err(|e| anyhow!("{}: {e}", path.display()))?;
        let agents: usize = rec
            .get(ia)
            .unwrap_or("")
            .parse()
            .with_context(|| format!("{}: agents", path.display()))?;
        rows.push(Row {
            agents,
            mode,
            runs_ok: 0,
            runs: 0,
            steps_per_s: f(is),
            steps_per_s_min: f64::NAN,
            steps_per_s_max: f64::NAN,
            wall_steps_per_s: f64::NAN,
            latency_median_us: f(imed),
            latency_p99_us: f(ip99),
            measure_median_us: f64::NAN,
            fuse_median_us: f64::NAN,
            world_median_us: f64::NAN,
            rss_peak_kb: f64::NAN,
            rss_anon_kb: f64::NAN,
            rss_world_kb: f64::NAN,
            rss_total_kb: f64::NAN,
            cpu_us_per_agent_step: f64::NAN,
            cpu_us_per_step: f64::NAN,
            world_cpu_us_per_step: f64::NAN,
            ctxsw_per_agent_step: f64::NAN,
            shm_bytes: f64::NAN,
            shm_alloc_bytes: f64::NAN,
            shm_objects: f64::NAN,
            traffic: traffic(mode, agents as u64),
            startup_s: f64::NAN,
            startup_launcher_s: f64::NAN,
        });
    }
    Ok(rows)
}

fn find(rows: &[Row], n: usize, mode: Mode) -> Option<&Row> {
    rows.iter().find(|r| r.agents == n && r.mode == mode)
}

/// A cell: the value with `digits` decimals, or an em dash.
fn cell(v: f64, digits: usize) -> String {
    if v.is_finite() {
        format!("{v:.digits$}")
    } else {
        "—".to_owned()
    }
}

/// The targets of issue 5, checked against the rows that exist.
fn targets(rows: &[Row]) -> Vec<(String, String, String)> {
    let mut out = Vec::new();
    let sw = |n| find(rows, n, Mode::Swarm);
    let verdict = |ok: bool| if ok { "met" } else { "missed" }.to_owned();
    for (n, want) in [(32usize, 1000.0), (64, 400.0)] {
        if let Some(r) = sw(n) {
            out.push((
                format!("lockstep N={n} >= {want:.0} steps/s"),
                format!("{:.0} steps/s", r.steps_per_s),
                verdict(r.steps_per_s >= want),
            ));
        }
    }
    for r in rows.iter().filter(|r| r.mode == Mode::Swarm && r.agents >= 8) {
        if let Some(f) = find(rows, r.agents, Mode::IpcFloor) {
            let ratio = f.steps_per_s / r.steps_per_s;
            out.push((
                format!("N={}: swarm within 1.5x of the IPC floor", r.agents),
                format!("{ratio:.2}x"),
                verdict(ratio <= 1.5),
            ));
        }
    }
    if let Some(r) = sw(64) {
        out.push((
            "N=64: peak RSS per agent <= 16 MB".to_owned(),
            format!("{:.1} MB", r.rss_peak_kb / 1024.0),
            verdict(r.rss_peak_kb <= 16.0 * 1024.0),
        ));
        out.push((
            "N=64: stepping within 3 s of launch".to_owned(),
            format!("{:.2} s", r.startup_s),
            verdict(r.startup_s <= 3.0),
        ));
    }
    out
}

/// The reference figures for the bare barrier on "this kind of machine", ticks/s, and
/// the swarm's throughput targets at the same N.
const BARRIER_REFERENCE: [(usize, f64, f64, f64); 2] = [(32, 2500.0, 3300.0, 1000.0), (64, 1000.0, 1900.0, 400.0)];

/// `scale.md`'s comparison of this host with the machine of the reference figures: the
/// bare barrier (`ipc_barrier`) measured here against the reference range, and the swarm's
/// throughput as a share of the barrier's beside the share the target asks for on the
/// reference machine (target / reference: from its fastest to its slowest end).
fn host_table(s: &mut String, rows: &[Row]) {
    let lines: Vec<String> = BARRIER_REFERENCE
        .iter()
        .filter_map(|&(n, lo, hi, target)| {
            let b = find(rows, n, Mode::IpcBarrier)?;
            let sw = find(rows, n, Mode::Swarm).map_or(f64::NAN, |r| r.steps_per_s);
            let fl = find(rows, n, Mode::IpcFloor).map_or(f64::NAN, |r| r.steps_per_s);
            Some(format!(
                "| {n} | {} | {lo:.0}–{hi:.0} | {} | {} | {} | {:.2}–{:.2} |",
                cell(b.steps_per_s, 0),
                cell(fl / b.steps_per_s, 2),
                cell(sw / b.steps_per_s, 2),
                cell(sw, 0),
                target / hi,
                target / lo,
            ))
        })
        .collect();
    if lines.is_empty() {
        return;
    }
    let _ = writeln!(s, "\n## The host against the issue's reference\n");
    let _ = writeln!(
        s,
        "The bare barrier (`ipc_barrier`: one tick that wakes the swarm, one answer per agent) is what the issue's reference figures measured on its machine. Its steps/s here say how fast this host is at the moment; the shares are steps/s divided by the barrier's. The last column is the share the throughput target asks for on the reference machine: a swarm whose share reaches its upper end meets the target on any host as fast as the reference's slowest.\n"
    );
    let _ = writeln!(
        s,
        "| N | ipc_barrier steps/s | reference steps/s | ipc_floor share | swarm share | swarm steps/s | share the target needs |\n|---:|---:|---:|---:|---:|---:|---:|"
    );
    for l in lines {
        let _ = writeln!(s, "{l}");
    }
}

/// `scale.md`'s account of where a step goes: each half and the world's own share, per mode,
/// and what the swarm spends beyond the IPC floor in each.
fn halves_table(s: &mut String, rows: &[Row], ns: &[usize]) {
    let _ = writeln!(s, "\n## Where a step goes\n");
    let _ = writeln!(
        s,
        "Medians over every steady step (`timing.csv`): the MEASURE half runs from the MEASURE tick to the last `Info`, the FUSE half from the FUSE tick to the last `State`; the rest is the world's own share: its work while everybody waits (observations not sent ahead, relays, telemetry, integration) and its flow control (waiting for the estimator and the recorder). With one barrier per step most `Info`s are in before the MEASURE tick, so the MEASURE half is short, and the FUSE half also holds the agents' measurements and the world's sends ahead (a robot's integration and observation as its `State` comes). The three medians need not add up to the median step.\n"
    );
    let _ = writeln!(
        s,
        "| N | part | swarm µs | ipc_floor µs | compute_floor µs | swarm − ipc_floor µs |\n|---:|---|---:|---:|---:|---:|"
    );
    type Part = (&'static str, fn(&Row) -> f64);
    let parts: [Part; 3] = [
        ("MEASURE half", |r| r.measure_median_us),
        ("FUSE half", |r| r.fuse_median_us),
        ("world alone", |r| r.world_median_us),
    ];
    for &n in ns {
        let get = |m: Mode, f: fn(&Row) -> f64| find(rows, n, m).map_or(f64::NAN, f);
        for (name, f) in parts {
            let (sw, ip) = (get(Mode::Swarm, f), get(Mode::IpcFloor, f));
            let _ = writeln!(
                s,
                "| {n} | {name} | {} | {} | {} | {} |",
                cell(sw, 1),
                cell(ip, 1),
                cell(get(Mode::ComputeFloor, f), 1),
                cell(sw - ip, 1)
            );
        }
    }
}

/// `scale.md`: time per step and the ratios to the floors, the targets, the full table;
/// `interrupted` is (runs complete, runs planned) when the driver was interrupted.
fn markdown(
    rows: &[Row],
    a: &ScaleArgs,
    failures: &[String],
    interrupted: Option<(usize, usize)>,
    machine: &str,
) -> String {
    let mut s = String::new();
    let ns: Vec<usize> = {
        let mut v: Vec<usize> = rows.iter().map(|r| r.agents).collect();
        v.dedup();
        v
    };
    let _ = writeln!(s, "# standoff scale\n");
    let _ = writeln!(
        s,
        "{} steady steps per run (step 0 excluded), {} repeat(s), medians over repeats; {machine}.\n",
        a.steps, a.repeats
    );
    if rows.iter().any(|r| r.mode.is_swarm()) {
        let _ = writeln!(
            s,
            "{}\n",
            if a.keep_telemetry {
                "The swarm runs' `telemetry.csv`, `track.csv` and `run.mcap` are kept in their run directories (`--keep-telemetry`)."
            } else {
                "The swarm runs' `telemetry.csv`, `track.csv` and `run.mcap` were written and then removed once each run was measured; `--keep-telemetry` keeps them."
            }
        );
    }
    let _ = writeln!(s, "## Time per step and the floors\n");
    // The on-request floors get a column each when they were run.
    let extra_modes: Vec<Mode> = [
        Mode::IpcBarrier,
        Mode::IpcOneWake,
        Mode::IpcBroadcast,
        Mode::IpcTwoBarriers,
        Mode::SwarmTwoBarriers,
    ]
    .into_iter()
    .filter(|&m| rows.iter().any(|r| r.mode == m))
    .collect();
    let _ = writeln!(
        s,
        "| N | swarm µs/step | ipc_floor µs/step | compute_floor µs/step | swarm / ipc_floor | swarm / compute_floor | swarm steps/s | swarm p99 µs |{}",
        extra_modes
            .iter()
            .map(|m| format!(" {} µs/step |", m.name()))
            .collect::<String>()
    );
    let _ = writeln!(
        s,
        "|---:|---:|---:|---:|---:|---:|---:|---:|{}",
        "---:|".repeat(extra_modes.len())
    );
    let tps = |r: Option<&Row>| r.map_or(f64::NAN, |r| 1e6 / r.steps_per_s);
    for &n in &ns {
        let (sw, ip, cp) = (
            find(rows, n, Mode::Swarm),
            find(rows, n, Mode::IpcFloor),
            find(rows, n, Mode::ComputeFloor),
        );
        let (t_sw, t_ip, t_cp) = (tps(sw), tps(ip), tps(cp));
        let extra: String = extra_modes
            .iter()
            .map(|&m| format!(" {} |", cell(tps(find(rows, n, m)), 1)))
            .collect();
        let _ = writeln!(
            s,
            "| {n} | {} | {} | {} | {} | {} | {} | {} |{extra}",
            cell(t_sw, 1),
            cell(t_ip, 1),
            cell(t_cp, 1),
            cell(t_sw / t_ip, 2),
            cell(t_sw / t_cp, 2),
            cell(sw.map_or(f64::NAN, |r| r.steps_per_s), 0),
            cell(sw.map_or(f64::NAN, |r| r.latency_p99_us), 0),
        );
    }
    halves_table(&mut s, rows, &ns);
    let t = targets(rows);
    if !t.is_empty() {
        let _ = writeln!(s, "\n## Targets\n\n| target | measured | |\n|---|---:|---|");
        for (what, got, verdict) in t {
            let _ = writeln!(s, "| {what} | {got} | {verdict} |");
        }
    }
    host_table(&mut s, rows);
    let _ = writeln!(s, "\n## Every mode\n");
    let _ = writeln!(
        s,
        "| N | mode | runs | steps/s | repeats' range | wall steps/s | median µs | p99 µs | CPU µs/agent-step | CPU µs/step (all) | world CPU µs/step | ctx sw/agent-step | agent RSS MB | agent anon MB | shm KB | msgs/step | bytes/step | deliveries/step | wake-ups/step | start-up s |"
    );
    let _ = writeln!(
        s,
        "|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
    );
    for r in rows {
        let _ = writeln!(
            s,
            "| {} | {} | {}/{} | {} | {}–{} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            r.agents,
            r.mode.name(),
            r.runs_ok,
            r.runs,
            cell(r.steps_per_s, 0),
            cell(r.steps_per_s_min, 0),
            cell(r.steps_per_s_max, 0),
            cell(r.wall_steps_per_s, 0),
            cell(r.latency_median_us, 1),
            cell(r.latency_p99_us, 1),
            cell(r.cpu_us_per_agent_step, 1),
            cell(r.cpu_us_per_step, 1),
            cell(r.world_cpu_us_per_step, 1),
            cell(r.ctxsw_per_agent_step, 2),
            cell(r.rss_peak_kb / 1024.0, 1),
            cell(r.rss_anon_kb / 1024.0, 2),
            cell(r.shm_bytes / 1024.0, 0),
            r.traffic.msgs,
            r.traffic.bytes,
            r.traffic.deliveries,
            r.traffic.wakeups,
            cell(r.startup_s, 2),
        );
    }
    if let Some((done, total)) = interrupted {
        let _ = writeln!(
            s,
            "\n## Interrupted\n\nThe driver was interrupted after {done} of {total} runs; the tables hold those."
        );
    }
    if !failures.is_empty() {
        let _ = writeln!(s, "\n## Failed runs\n");
        for f in failures {
            let _ = writeln!(s, "- {f}");
        }
    }
    let _ = writeln!(
        s,
        "\nColumns and method: `docs/performance.md`. Plots: `scale_steps.png`, `scale_latency.png` (and `.svg`)."
    );
    s
}

/// One log-log chart: `series` as lines with markers, `hlines` as dashed horizontal lines.
/// `crate::plot::line_chart` draws linear axes only; steps/s and latency span three to five
/// decades over N = 1..64, so these two charts are drawn here on log axes (same font, same
/// palette).
fn log_chart<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    y_label: &str,
    series: &[Series],
    hlines: &[(String, f64)],
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let pts = series
        .iter()
        .flat_map(|s| s.points.iter())
        .filter(|(x, y)| *x > 0.0 && *y > 0.0 && y.is_finite());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, 0.0f64, f64::INFINITY, 0.0f64);
    for &(x, y) in pts {
        (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
    }
    for (_, y) in hlines {
        (y0, y1) = (y0.min(*y), y1.max(*y));
    }
    if !(x0.is_finite() && y0.is_finite()) {
        bail!("{title}: nothing to draw");
    }
    let (x0, x1) = (x0 / 1.15, x1 * 1.15);
    let (y0, y1) = (y0 / 1.5, y1 * 1.5);
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(root)
        .caption(title, ("sans-serif", 24))
        .margin(20)
        .x_label_area_size(50)
        .y_label_area_size(80)
        .build_cartesian_2d((x0..x1).log_scale(), (y0..y1).log_scale())?;
    chart
        .configure_mesh()
        .x_desc("agents N (log scale)")
        .y_desc(y_label)
        .light_line_style(RGBColor(240, 240, 240))
        .x_label_formatter(&|v| format!("{v:.0}"))
        .y_label_formatter(&|v| {
            if *v >= 10.0 {
                format!("{v:.0}")
            } else {
                format!("{v:.1}")
            }
        })
        .label_style(("sans-serif", 15))
        .draw()?;
    for sr in series {
        let color = crate::plot::series_color(sr.color);
        let style = color.stroke_width(2);
        let p: Vec<(f64, f64)> = sr
            .points
            .iter()
            .copied()
            .filter(|(x, y)| *x > 0.0 && *y > 0.0 && y.is_finite())
            .collect();
        let drawn = if sr.dashed {
            chart.draw_series(DashedLineSeries::new(p.clone(), 10, 6, style))?
        } else {
            chart.draw_series(LineSeries::new(p.clone(), style))?
        };
        drawn
            .label(sr.label.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
        chart.draw_series(p.iter().map(|&q| Circle::new(q, 4, color.filled())))?;
    }
    for (i, (label, y)) in hlines.iter().enumerate() {
        let grey = [0u8, 110][i % 2];
        let style = RGBColor(grey, grey, grey).stroke_width(1);
        chart
            .draw_series(DashedLineSeries::new(vec![(x0, *y), (x1, *y)], 8, 6, style))?
            .label(label.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 15))
        .draw()?;
    Ok(())
}

/// One line of a [`log_chart`].
struct Series {
    label: String,
    /// Index into the project palette (`crate::plot::series_color`).
    color: usize,
    dashed: bool,
    points: Vec<(f64, f64)>,
}

/// Draws [`log_chart`] to `stem.png` and `stem.svg`; returns both paths.
fn log_chart_files(
    stem: &Path,
    title: &str,
    y_label: &str,
    series: &[Series],
    hlines: &[(String, f64)],
) -> Result<Vec<PathBuf>> {
    crate::plot::register_font();
    let png = stem.with_extension("png");
    let svg = stem.with_extension("svg");
    let size = (1200, 700);
    {
        let root = BitMapBackend::new(&png, size).into_drawing_area();
        log_chart(&root, title, y_label, series, hlines)?;
        root.present().with_context(|| format!("writing {}", png.display()))?;
    }
    {
        let root = SVGBackend::new(&svg, size).into_drawing_area();
        log_chart(&root, title, y_label, series, hlines)?;
        root.present().with_context(|| format!("writing {}", svg.display()))?;
    }
    Ok(vec![png, svg])
}

/// Draws steps/s and latency against N (log-log); a mode has one colour in both charts.
fn plot(out: &Path, rows: &[Row]) -> Result<Vec<PathBuf>> {
    let modes = [
        Mode::Swarm,
        Mode::IpcFloor,
        Mode::IpcBroadcast,
        Mode::ComputeFloor,
        Mode::IpcTwoBarriers,
        Mode::SwarmTwoBarriers,
        Mode::IpcBarrier,
        Mode::IpcOneWake,
    ];
    let line = |m: Mode, label: String, dashed: bool, f: &dyn Fn(&Row) -> f64| -> Option<Series> {
        let points: Vec<(f64, f64)> = rows
            .iter()
            .filter(|r| r.mode == m)
            .map(|r| (r.agents as f64, f(r)))
            .collect();
        let color = modes.iter().position(|&x| x == m).unwrap_or(0);
        (!points.is_empty()).then_some(Series {
            label,
            color,
            dashed,
            points,
        })
    };
    let mut files = Vec::new();
    let steps: Vec<Series> = modes
        .iter()
        .filter_map(|&m| line(m, m.name().to_owned(), false, &|r| r.steps_per_s))
        .collect();
    let mut hl = Vec::new();
    if rows.iter().any(|r| r.agents >= 32) {
        hl.push(("target N=32: 1000 steps/s".to_owned(), 1000.0));
        hl.push(("target N=64: 400 steps/s".to_owned(), 400.0));
    }
    files.extend(log_chart_files(
        &out.join("scale_steps"),
        "Lockstep steps per second against the number of agents",
        "steps / s (log scale)",
        &steps,
        &hl,
    )?);
    let mut lat = Vec::new();
    for &m in &modes {
        lat.extend(line(m, format!("{} median", m.name()), false, &|r| r.latency_median_us));
        lat.extend(line(m, format!("{} p99", m.name()), true, &|r| r.latency_p99_us));
    }
    files.extend(log_chart_files(
        &out.join("scale_latency"),
        "Step latency against the number of agents (solid: median, dashed: 99th percentile)",
        "µs per step (log scale)",
        &lat,
        &[],
    )?);
    Ok(files)
}

fn machine() -> String {
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    let load = std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|l| l.split_whitespace().next().map(str::to_owned))
        .unwrap_or_else(|| "?".into());
    let kernel =
        std::fs::read_to_string("/proc/sys/kernel/osrelease").map_or_else(|_| "?".into(), |s| s.trim().to_owned());
    format!("{cores} cores, Linux {kernel}, load average {load} at the start")
}

/// Runs the scaling experiment; returns the exit code of `standoff scale`.
///
/// # Errors
/// An unusable scenario is reported and returns [`code::INVALID`]; file, plotting and spawning
/// errors of the driver itself are errors.
pub fn scale(a: &ScaleArgs) -> Result<i32> {
    if a.replot {
        let out = a.out.clone().unwrap_or_else(|| PathBuf::from("runs").join("scale"));
        let rows = read_csv(&out.join("scale.csv"))?;
        for f in plot(&out, &rows)? {
            println!("{}", f.display());
        }
        return Ok(code::OK);
    }
    let mut ns = a.agents.clone();
    ns.sort_unstable();
    ns.dedup();
    if ns.is_empty() || ns.iter().any(|&n| n == 0 || n > msg::MAX_AGENTS) {
        eprintln!(
            "standoff: --agents {:?}: every N must be 1..={}",
            a.agents,
            msg::MAX_AGENTS
        );
        return Ok(code::INVALID);
    }
    if a.steps == 0 || a.repeats == 0 || a.modes.is_empty() {
        eprintln!("standoff: --steps, --repeats and --modes must be positive");
        return Ok(code::INVALID);
    }
    let mut modes = a.modes.clone();
    modes.sort_unstable();
    modes.dedup();
    let s = match crate::floor::floor_scenario(a.scenario.as_deref(), a.seed, 1, a.steps) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("standoff: {e:#}");
            return Ok(code::INVALID);
        }
    };
    let ts = s.ts;
    // Before any thread starts, so that every thread leaves SIGINT and SIGTERM to it.
    let interrupt = Interrupt::install()?;
    let out = a.out.clone().unwrap_or_else(|| PathBuf::from("runs").join("scale"));
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let exe = std::env::current_exe().context("locating the standoff executable")?;
    let machine = machine();
    let tag = crate::run::fresh_run_id();
    let mut results = Vec::new();
    let total = a.repeats * ns.len() * modes.len();
    // Repeats outermost, so that slow drifts of a shared machine spread over every N and mode.
    'runs: for repeat in 0..a.repeats {
        for &n in &ns {
            for &mode in &modes {
                let run = RunId::new(&format!("{tag}{}{n}r{repeat}", mode.tag()))?;
                let dir = out.join(format!("{}-{n}-{repeat}", mode.name()));
                let plan = Plan {
                    exe: &exe,
                    a,
                    mode,
                    n,
                    repeat,
                    dir,
                    run,
                    ts,
                    interrupt: &interrupt,
                };
                let r = measure(&plan);
                if interrupt.requested() {
                    // The run in progress was cut short: not a measurement.
                    eprintln!(
                        "standoff scale: interrupted during {} N={n} repeat {repeat}; {} of {total} runs complete",
                        mode.name(),
                        results.len()
                    );
                    break 'runs;
                }
                if mode.is_swarm() && !a.keep_telemetry {
                    drop_telemetry(&plan.dir);
                }
                settle(&plan.dir);
                if !a.quiet {
                    let what = match (&r.error, r.steps_per_s()) {
                        (Some(e), _) => format!("FAILED: {e}"),
                        (None, Some(v)) => format!(
                            "{v:.0} steps/s, median {:.1} µs",
                            median(&r.step_us().collect::<Vec<_>>())
                        ),
                        (None, None) => "no steps".into(),
                    };
                    eprintln!(
                        "standoff scale [{}/{total}] {} N={n} repeat {repeat}: {what}",
                        results.len() + 1,
                        mode.name()
                    );
                }
                results.push(r);
            }
        }
    }
    let failures: Vec<String> = results
        .iter()
        .filter_map(|r| {
            r.error
                .as_ref()
                .map(|e| format!("{} N={} repeat {}: {e}", r.mode.map_or("?", Mode::name), r.n, r.repeat))
        })
        .collect();
    let interrupted = interrupt.requested().then_some((results.len(), total));
    let rows = rows(&results);
    write_csv(&out.join("scale.csv"), &rows)?;
    std::fs::write(
        out.join("scale.md"),
        markdown(&rows, a, &failures, interrupted, &machine),
    )
    .with_context(|| format!("writing {}", out.join("scale.md").display()))?;
    // No complete run (interrupted early, or every run failed): the table says so, no figure.
    let files = if rows.is_empty() {
        Vec::new()
    } else {
        plot(&out, &rows)?
    };
    if !a.quiet {
        eprintln!(
            "standoff scale: wrote {}, {} and {} figures",
            out.join("scale.csv").display(),
            out.join("scale.md").display(),
            files.len()
        );
    }
    Ok(if interrupted.is_some() {
        code::INTERRUPTED
    } else if failures.is_empty() {
        code::OK
    } else {
        code::ROLE_FAILED
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn traffic_counts_follow_the_design() {
        // Counted by hand for 4 agents: 4 Obs + 2 Ticks + 2 relays + 8 uplink + telemetry + track;
        // deliveries 4 + 2 x 7 + 8 + 2 x 5 + 1 + 2; notifications 1 FUSE tick + 4 single
        // wake-ups + 8 answers + 1 track.
        let t = traffic(Mode::Swarm, 4);
        assert_eq!(t.msgs, 18);
        assert_eq!(t.deliveries, 39);
        assert_eq!(t.notifications, 14);
        assert_eq!(t.wakeups, 5 + 4 + 8 + 1);
        let b = traffic(Mode::IpcBroadcast, 4);
        assert_eq!(b.msgs, 14);
        assert_eq!(
            b.bytes,
            4 * (size_of::<Obs>() + size_of::<Info>() + size_of::<State>()) as u64 + 2 * size_of::<Tick>() as u64
        );
        // All-to-all broadcast: deliveries grow with N^2 (8x the agents, > 32x the deliveries);
        // the relay (swarm and its floor) grows with N.
        assert!(traffic(Mode::IpcBroadcast, 64).deliveries > 32 * traffic(Mode::IpcBroadcast, 8).deliveries);
        assert!(traffic(Mode::Swarm, 64).deliveries < 8 * traffic(Mode::Swarm, 8).deliveries);
        // The relay floor carries exactly the swarm's messages.
        assert_eq!(traffic(Mode::IpcFloor, 64), traffic(Mode::Swarm, 64));
        // Two barriers: the same samples, N single wake-ups fewer, one fan-out more.
        let (two, one) = (traffic(Mode::IpcTwoBarriers, 64), traffic(Mode::IpcFloor, 64));
        assert_eq!(
            (two.msgs, two.bytes, two.deliveries),
            (one.msgs, one.bytes, one.deliveries)
        );
        assert_eq!(two.notifications, one.notifications - 63);
        assert_eq!(two.wakeups, one.wakeups + 1);
        assert_eq!(traffic(Mode::ComputeFloor, 64), Traffic::default());
        // The bare barrier: one tick to every agent, one answer from each.
        let bb = traffic(Mode::IpcBarrier, 4);
        assert_eq!((bb.msgs, bb.deliveries, bb.notifications, bb.wakeups), (5, 8, 5, 8));
        assert_eq!(bb.bytes, (size_of::<Tick>() + 4 * size_of::<State>()) as u64);
        // One wake-up per agent: the swarm's samples without the N observations, the N uplink
        // `Info`s and the MEASURE tick; no single wake-ups, no `Info` notifications.
        let (ow, sw) = (traffic(Mode::IpcOneWake, 4), traffic(Mode::Swarm, 4));
        assert_eq!(ow.msgs, sw.msgs - 4 - 4 - 1);
        assert_eq!(ow.deliveries, sw.deliveries - 4 - 4 - 7);
        assert_eq!((ow.notifications, ow.wakeups), (6, 10));
        assert_eq!(
            sw.bytes - ow.bytes,
            (4 * size_of::<Obs>() + 4 * size_of::<Info>() + size_of::<Tick>()) as u64
        );
    }

    #[test]
    fn the_host_table_compares_the_barrier_with_the_reference() {
        let run = |n, mode, ns: u64| RunResult {
            mode: Some(mode),
            n,
            halves: vec![
                StepTiming {
                    wall_ns: ns,
                    measure_ns: 0,
                    fuse_ns: ns,
                };
                10
            ],
            ..RunResult::default()
        };
        // N = 32: barrier 2 000 steps/s, floor 1 000, swarm 800; N = 64 has no barrier run.
        let rs = rows(&[
            run(32, Mode::Swarm, 1_250_000),
            run(32, Mode::IpcFloor, 1_000_000),
            run(32, Mode::IpcBarrier, 500_000),
            run(64, Mode::Swarm, 2_500_000),
        ]);
        let md = markdown(&rs, &test_args(), &[], None, "test");
        assert!(md.contains("## The host against the issue's reference"), "{md}");
        assert!(
            md.contains("| 32 | 2000 | 2500–3300 | 0.50 | 0.40 | 800 | 0.30–0.40 |"),
            "{md}"
        );
        assert!(
            !md.lines().any(|l| l.starts_with("| 64 | ") && l.contains("1000–1900")),
            "{md}"
        );
        // Without a barrier run there is no such section.
        let md = markdown(&rs[..1], &test_args(), &[], None, "test");
        assert!(!md.contains("issue's reference"), "{md}");
    }

    #[test]
    fn every_floor_mode_runs_the_pattern_named_after_it() {
        for &m in <Mode as clap::ValueEnum>::value_variants() {
            match m.floor_pattern() {
                // The floor world writes this name into its timing.json.
                Some(p) => {
                    assert_eq!(p.mode_name(), m.name());
                    // The floor processes parse back what the driver passes.
                    assert_eq!(<Pattern as clap::ValueEnum>::from_str(&p.arg(), false), Ok(p));
                }
                None => assert!(m.is_swarm() || m == Mode::ComputeFloor, "{m:?}"),
            }
        }
    }

    #[test]
    fn percentiles_are_nearest_rank() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(percentile(&v, 0.5), 50.0);
        assert_eq!(percentile(&v, 0.99), 99.0);
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), 2.5);
        assert!(median(&[]).is_nan());
    }

    #[test]
    fn rows_group_and_skip_failures() {
        let ok = |n, mode, ns: u64| RunResult {
            mode: Some(mode),
            n,
            halves: vec![
                StepTiming {
                    wall_ns: ns,
                    measure_ns: ns / 2,
                    fuse_ns: ns / 4,
                };
                10
            ],
            ..RunResult::default()
        };
        let mut bad = ok(4, Mode::Swarm, 1);
        bad.error = Some("boom".into());
        let rs = rows(&[
            ok(4, Mode::Swarm, 1000),
            bad,
            ok(4, Mode::IpcFloor, 500),
            ok(1, Mode::Swarm, 100),
        ]);
        assert_eq!(rs.len(), 3);
        assert_eq!((rs[0].agents, rs[0].mode), (1, Mode::Swarm));
        let sw4 = find(&rs, 4, Mode::Swarm).unwrap();
        assert_eq!((sw4.runs_ok, sw4.runs), (1, 2));
        assert!((sw4.steps_per_s - 1e6).abs() < 1e-6);
        assert!((sw4.latency_median_us - 1.0).abs() < 1e-9);
        let md = markdown(&rs, &test_args(), &[], None, "test");
        assert!(md.contains("| 4 | 1.0 | 0.5 |"), "{md}");
    }

    fn test_args() -> ScaleArgs {
        ScaleArgs {
            scenario: None,
            agents: vec![1, 4],
            steps: 10,
            repeats: 1,
            modes: vec![Mode::Swarm],
            out: None,
            seed: None,
            timeout_s: 10,
            quiet: true,
            replot: false,
            keep_telemetry: false,
        }
    }
}
