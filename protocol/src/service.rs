//! Service names, quality of service, the run's node and events: the iceoryx2 runtime every
//! role shares. Its publish-subscribe services are opened through their typed
//! [`crate::topic`]s; the event services (wake-ups) and the dead-node checks are here.
//!
//! Invariants:
//! - every name lives under a per-run iceoryx2 prefix ([`RunId::config`]), so two runs (or two
//!   parallel tests) on one machine never see each other;
//! - every process opens every service through [`crate::topic`] or [`open_event`], with the QoS computed by
//!   [`Qos::for_swarm`] from the number of agents alone, so the first creator and every opener
//!   agree (iceoryx2 treats an opener's explicit limits as minimum requirements);
//! - limits carry headroom for restarted agents whose dead predecessors are not yet cleaned up,
//!   and for the `iox2` command-line tools (a subscriber and a node each).
//!
//! Deliberately not here: waiting strategies (the role shells own their loops).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, LazyLock};
use std::time::Duration;

use iceoryx2::config::Config;
use iceoryx2::identifiers::UniqueNodeId;
use iceoryx2::node::NodeView;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::{ListenerKey, Notifier};
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2_bb_posix::signal::SignalHandler;

use crate::msg::MAX_AGENTS;

/// The iceoryx2 service flavour every role uses (inter-process, single-threaded ports).
pub type Ipc = ipc::Service;

/// Event id a listener receives when iceoryx2 cleans up a dead notifier (a dead process).
pub const EV_NOTIFIER_DEAD: usize = 127;

/// Event id an agent notifies with: `1 + agent id` (so the world learns *who* finished
/// sending; id 0 is the anonymous default).
pub fn agent_event_id(agent: u32) -> usize {
    1 + agent as usize
}

/// Errors of opening the run's services.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// The run id is not usable as an iceoryx2 prefix.
    #[error("run id {0:?} is invalid: use 1 to 40 characters of [A-Za-z0-9_-]")]
    BadRunId(String),
    /// A service could not be created or opened.
    #[error("service {service:?} of run {run:?}: {reason}")]
    Open {
        /// Run id.
        run: String,
        /// Service name under the run prefix.
        service: String,
        /// What iceoryx2 said.
        reason: String,
    },
    /// A port could not be created.
    #[error("port on service {service:?}: {reason}")]
    Port {
        /// Service name.
        service: String,
        /// What iceoryx2 said.
        reason: String,
    },
    /// The node could not be created.
    #[error("iceoryx2 node {name:?}: {reason}")]
    Node {
        /// Node name.
        name: String,
        /// What iceoryx2 said.
        reason: String,
    },
    /// A signal handler could not be installed.
    #[error("handler of signal {signal}: {reason}")]
    Signal {
        /// Signal number.
        signal: i32,
        /// What the system said.
        reason: String,
    },
    /// Another live process already is this role of this run.
    #[error("run {run}: {name} is already running (pid {pid}); one process per role and id")]
    Taken {
        /// Run id.
        run: String,
        /// The role's node name.
        name: String,
        /// The process that has it.
        pid: u32,
    },
}

impl ServiceError {
    /// The exit a role ends with on this error: a role or id already taken is a bad command
    /// line ([`Exit::Invalid`]), the rest iceoryx2's ([`Exit::Ipc`]).
    pub fn exit(&self) -> crate::exit::Exit {
        match self {
            ServiceError::Taken { .. } | ServiceError::BadRunId(_) => crate::exit::Exit::Invalid,
            _ => crate::exit::Exit::Ipc,
        }
    }
}

/// A run id: names one swarm; becomes the iceoryx2 prefix `so_<id>_`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunId(String);

impl RunId {
    /// Validates a run id.
    ///
    /// # Errors
    /// [`ServiceError::BadRunId`] unless it is 1 to 40 characters of `[A-Za-z0-9_-]`.
    pub fn new(id: &str) -> Result<Self, ServiceError> {
        let ok =
            !id.is_empty() && id.len() <= 40 && id.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
        if ok {
            Ok(Self(id.to_owned()))
        } else {
            Err(ServiceError::BadRunId(id.to_owned()))
        }
    }

    /// The id as given.
    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// The iceoryx2 prefix of this run's resources.
    pub fn prefix(&self) -> String {
        format!("so_{}_", self.0)
    }

    /// The iceoryx2 configuration of this run: the built-in defaults (no config file is read, so
    /// a stray `config/iceoryx2.toml` cannot change a run) with the run's prefix.
    ///
    /// # Errors
    /// [`ServiceError::BadRunId`] if the prefix is not a valid file name.
    pub fn config(&self) -> Result<Config, ServiceError> {
        let mut c = Config::default();
        c.global.prefix =
            FileName::new(self.prefix().as_bytes()).map_err(|_| ServiceError::BadRunId(self.0.clone()))?;
        // iceoryx2 would scan every node of the run for dead ones on every service open: O(N)
        // per open, O(N^2) for a swarm's start-up. Dead nodes are cleaned where they are noticed
        // (`cleanup_dead_nodes`, the world's fault handling, the launcher) and on node creation.
        c.global.service.cleanup_dead_nodes_on_open = false;
        Ok(c)
    }
}

impl std::fmt::Display for RunId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// Creates this process's iceoryx2 node for a run.
///
/// # Errors
/// [`ServiceError::Node`] when iceoryx2 refuses.
pub fn create_node(run: &RunId, name: &str) -> Result<Node<Ipc>, ServiceError> {
    let err = |reason: String| ServiceError::Node {
        name: name.to_owned(),
        reason,
    };
    let config = run.config()?;
    let node_name = NodeName::new(name).map_err(|e| err(format!("{e:?}")))?;
    NodeBuilder::new()
        .name(&node_name)
        .config(&config)
        .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
        .create::<Ipc>()
        .map_err(|e| err(format!("{e:?}")))
}

/// The node of role `name` (`world`, `agent-<i>`, `estimator`, `recorder`, `launcher`) of
/// `run`, refused when a live process already has it: two worlds, two agents with one id or two
/// launchers under one run id would cross their messages. A node left by a dead process does
/// not count (a restarted agent takes its place). Two processes started at the same instant can
/// both pass the check before either node exists; the window is the node's creation.
///
/// # Errors
/// [`ServiceError::Taken`], or as [`create_node`].
pub fn create_role_node(run: &RunId, name: &str) -> Result<Node<Ipc>, ServiceError> {
    if let Some(owner) = alive_nodes(run)?.into_iter().find(|o| o.name == name) {
        return Err(ServiceError::Taken {
            run: run.to_string(),
            name: name.to_owned(),
            pid: owner.pid,
        });
    }
    create_node(run, name)
}

/// The iceoryx2 node name of agent `i` (the name [`create_role_node`] keeps for one process).
pub fn agent_node_name(i: u32) -> String {
    format!("agent-{i}")
}

/// The node name the process that announces itself as `role` (`sender`) must have: its role
/// node's ([`create_role_node`]). `None` for a role that does not say hello.
pub fn role_node_name(role: u32, sender: u32) -> Option<String> {
    match role {
        crate::msg::role::AGENT => Some(agent_node_name(sender)),
        crate::msg::role::ESTIMATOR => Some("estimator".to_owned()),
        crate::msg::role::RECORDER => Some("recorder".to_owned()),
        _ => None,
    }
}

/// A live node of a run: who sent a sample (`sample.header().node_id()`), by name and process.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeOwner {
    /// The node's id ([`UniqueNodeId::value`]), as every sample's header carries it.
    pub id: u128,
    /// Its name ([`create_role_node`]'s role name, or anything a foreign process chose).
    pub name: String,
    /// Its process.
    pub pid: u32,
}

impl std::fmt::Display for NodeOwner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "pid {} (node {:?})", self.pid, self.name)
    }
}

/// The process that created node `id`, whether or not the node is still listed: iceoryx2's
/// node ids carry their creator's pid.
pub fn pid_of_node(id: &UniqueNodeId) -> Option<u32> {
    id.pid::<Ipc>().ok().map(|p| p.value() as u32)
}

/// Every live node of the run, with its name and process.
///
/// # Errors
/// [`ServiceError::Node`] when the node list cannot be read.
pub fn alive_nodes(run: &RunId) -> Result<Vec<NodeOwner>, ServiceError> {
    let config = run.config()?;
    let mut nodes = Vec::new();
    Node::<Ipc>::list(&config, |s| {
        if let NodeState::Alive(v) = &s
            && let Some(d) = v.details().as_ref()
        {
            nodes.push(NodeOwner {
                id: v.id().value(),
                name: d.name().as_str().to_owned(),
                pid: d.process_id().value() as u32,
            });
        }
        CallbackProgression::Continue
    })
    .map_err(|e| ServiceError::Node {
        name: "<list>".into(),
        reason: format!("{e:?}"),
    })?;
    Ok(nodes)
}

/// Service names, relative to the run prefix.
pub mod names {
    /// Validated scenario (bincode bytes), history 1 for late joiners.
    pub const SCENARIO: &str = "standoff/scenario";
    /// The world's clock.
    pub const TICK: &str = "standoff/tick";
    /// Agents' measurement information, agent to world (the simulated radio's uplink).
    pub const INFO: &str = "standoff/info";
    /// Agents' commands, phases and tracks, agent to world (uplink).
    pub const STATE: &str = "standoff/state";
    /// Every `Info` the world received for a step, as one slice, world to every peer (the
    /// simulated radio's broadcast).
    pub const INFO_RELAY: &str = "standoff/relay/info";
    /// Every `State` the world received for a step, as one slice, world to every peer.
    pub const STATE_RELAY: &str = "standoff/relay/state";
    /// Role announcements.
    pub const HELLO: &str = "standoff/hello";
    /// Telemetry rows assembled by the world.
    pub const TELEMETRY: &str = "standoff/telemetry";
    /// World events (faults, losses, joins).
    pub const EVENTS: &str = "standoff/events";
    /// Estimator track.
    pub const TRACK: &str = "standoff/track";
    /// Recorder flow-control progress.
    pub const PROGRESS: &str = "standoff/progress";
    /// World-to-launcher requests.
    pub const SUPERVISOR: &str = "standoff/supervisor";
    /// Wake-up of the world.
    pub const EV_WORLD: &str = "standoff/wake/world";
    /// Wake-up of agents and estimator.
    pub const EV_SWARM: &str = "standoff/wake/swarm";
    /// Wake-up of the recorder.
    pub const EV_RECORDER: &str = "standoff/wake/recorder";
    /// Flow-control news for the world (recorder progress, estimator track): a listener the
    /// world waits on only while it waits for one of them, so that this news never wakes it in
    /// the middle of a lockstep barrier.
    pub const EV_FLOW: &str = "standoff/wake/flow";
    /// Wake-up of the launcher.
    pub const EV_LAUNCHER: &str = "standoff/wake/launcher";

    /// Private observation channel of agent `i`.
    pub fn obs(i: u32) -> String {
        format!("standoff/obs/{i}")
    }
}

/// Limits of every service, computed from the number of agents only.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    /// Number of agents in the scenario.
    pub n_agents: usize,
    /// Ports a many-to-many service allows: agents plus world, estimator, recorder, launcher,
    /// restarted agents whose predecessors are not cleaned yet, and two `iox2` tools.
    pub slots: usize,
    /// Processes that may open one service.
    pub nodes: usize,
    /// Recorder window: telemetry rows the recorder may lag behind before the world waits.
    pub recorder_window: usize,
}

/// Tick buffer of an agent's or the estimator's subscriber: they keep up within a few steps,
/// and one that was stopped sees only the last few ticks when it resumes.
pub const TICKS_PER_ROLE: usize = 8;

/// Whether a follower whose newest reported step is `last` is less than `window` steps behind
/// step `k` (`window` 0: caught up, `last >= k`). The world's flow control keeps the estimator
/// within 3 steps and the recorder within [`Qos::recorder_window`] by it, and so does the IPC
/// floor's copy of that flow control.
pub fn within_window(last: Option<u64>, k: u64, window: u64) -> bool {
    match window {
        0 => last.is_some_and(|s| s >= k),
        w => last.map_or(k, |s| k.saturating_sub(s)) < w,
    }
}

/// Headroom of every limit: 4 roles, 4 restarts in flight, 2 tools, 2 spare.
pub const HEADROOM: usize = 12;

impl Qos {
    /// The limits for a swarm of `n_agents` (clamped to 1..=64).
    pub fn for_swarm(n_agents: usize) -> Self {
        let n = n_agents.clamp(1, MAX_AGENTS);
        Self {
            n_agents: n,
            slots: n + HEADROOM,
            nodes: n + HEADROOM,
            recorder_window: 64,
        }
    }

    /// Most messages of one kind the world relays per step: one per port slot, so every agent
    /// and a few stray publishers (restarted agents, tools, a misbehaving process) fit; the
    /// world drops and counts the rest.
    pub fn relay_capacity(&self) -> usize {
        self.slots
    }

    /// Steps between the world's wake-ups of the recorder (it reads whole batches; the world
    /// also wakes it whenever it has to wait for it, for events and for STOP).
    pub fn recorder_wake_every(&self) -> usize {
        self.recorder_window / 4
    }

    /// Per-connection buffer of the tick stream: two ticks per step over the recorder's window
    /// (it records every tick), with room to spare. Agents and the estimator subscribe with
    /// [`TICKS_PER_ROLE`].
    pub fn tick_buffer(&self) -> usize {
        2 * self.recorder_window + 16
    }

    /// Per-connection buffer of the telemetry stream (twice the recorder window).
    pub fn telemetry_buffer(&self) -> usize {
        2 * self.recorder_window
    }
}

pub(crate) fn service_name(name: &str) -> Result<ServiceName, ServiceError> {
    ServiceName::new(name).map_err(|e| ServiceError::Port {
        service: name.to_owned(),
        reason: format!("{e:?}"),
    })
}

/// Opens (or creates) an event service used for wake-ups. Listeners are woken with
/// [`EV_NOTIFIER_DEAD`] when iceoryx2 cleans up a dead notifier.
///
/// # Errors
/// [`ServiceError::Open`] when the service cannot be opened or created within ~2 s.
pub fn open_event(
    node: &Node<Ipc>,
    run: &RunId,
    name: &str,
    listeners: usize,
    qos: &Qos,
) -> Result<EventFactory<Ipc>, ServiceError> {
    let sname = service_name(name)?;
    open_with_retry(run, name, || {
        node.service_builder(&sname)
            .event()
            .max_notifiers(qos.slots)
            .max_listeners(listeners)
            .max_nodes(qos.nodes)
            .event_id_max_value(EV_NOTIFIER_DEAD)
            .notifier_dead_event(EventId::new(EV_NOTIFIER_DEAD))
            .open_or_create()
    })
}

/// Runs `open` until it succeeds, 40 times 50 ms at most: iceoryx2 reports transient states
/// while another process creates or cleans the same service (a concurrent dead-node cleanup,
/// iceoryx2 #1578).
///
/// # Errors
/// [`ServiceError::Open`] with the last reason, when no attempt succeeded.
pub(crate) fn open_with_retry<F, E: std::fmt::Debug>(
    run: &RunId,
    name: &str,
    mut open: impl FnMut() -> Result<F, E>,
) -> Result<F, ServiceError> {
    let mut last = String::new();
    for _ in 0..40 {
        match open() {
            Ok(f) => return Ok(f),
            Err(e) => {
                last = format!("{e:?}");
                std::thread::sleep(Duration::from_millis(50));
            }
        }
    }
    Err(ServiceError::Open {
        run: run.to_string(),
        service: name.to_owned(),
        reason: last,
    })
}

/// A wake-up channel: a notifier on someone else's event service.
pub struct Waker {
    notifier: Notifier<Ipc>,
}

impl Waker {
    /// Creates a notifier on the event service `name`.
    ///
    /// # Errors
    /// [`ServiceError`] when the service or port cannot be opened.
    pub fn new(node: &Node<Ipc>, run: &RunId, name: &str, listeners: usize, qos: &Qos) -> Result<Self, ServiceError> {
        let f = open_event(node, run, name, listeners, qos)?;
        let notifier = f.notifier_builder().create().map_err(|e| ServiceError::Port {
            service: name.to_owned(),
            reason: format!("{e:?}"),
        })?;
        Ok(Self { notifier })
    }

    /// Wakes every listener. A failure is not fatal for the sender (the receivers also wake on
    /// their deadlines), so it is reported, not propagated.
    pub fn wake(&self) -> bool {
        self.notifier.notify().is_ok()
    }

    /// The keys of the listeners named [`agent_listener_name`]`(i)`, by agent id `i < n`
    /// (`None` where no such listener is connected), for [`Waker::wake_one`].
    pub fn agent_keys(&self, n: usize) -> Vec<Option<ListenerKey>> {
        let mut keys = vec![None; n];
        self.notifier.for_each_listener(|m, d| {
            if let Some(i) = agent_of_listener(d.listener_name.as_str())
                && i < n
            {
                keys[i] = Some(m.listener_key());
            }
            CallbackProgression::Continue
        });
        keys
    }

    /// Wakes the one listener `key` names (an agent's, from [`Waker::agent_keys`]). A failure
    /// (the listener is gone) is reported, not propagated, as for [`Waker::wake`].
    pub fn wake_one(&self, key: &ListenerKey) -> bool {
        self.notifier.notify_single_listener(key).is_ok()
    }

    /// Wakes every listener with agent `agent`'s event id ([`agent_event_id`]). An agent calls
    /// this only after its `send()` returned, so a listener that sees the id knows the sample
    /// is in *every* subscriber's queue, not just its own (send writes the queues one by one).
    pub fn wake_as(&self, agent: u32) -> bool {
        self.notifier
            .notify_with_custom_event_id(EventId::new(agent_event_id(agent)))
            .is_ok()
    }
}

/// The port name of agent `i`'s listener when it must be woken alone ([`Inbox::named`],
/// [`Waker::agent_keys`]).
pub fn agent_listener_name(i: u32) -> String {
    format!("agent-{i}")
}

fn agent_of_listener(name: &str) -> Option<usize> {
    name.strip_prefix("agent-")?.parse().ok()
}

/// A process's own wake-up inbox: a listener on its event service.
pub struct Inbox {
    listener: Listener<Ipc>,
}

/// Whether a wait of this process already answered [`Wake::Terminate`] for a signal that did
/// not interrupt it ([`Inbox::wait`]).
static TERMINATE_TOLD: AtomicBool = AtomicBool::new(false);

/// Why [`Inbox::wait`] returned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wake {
    /// At least one notification arrived.
    Notified,
    /// A notifier of a dead process was cleaned up.
    PeerDied,
    /// The timeout passed with no notification.
    Timeout,
    /// SIGINT/SIGTERM reached this process.
    Terminate,
}

impl Inbox {
    /// Creates a listener on the event service `name`.
    ///
    /// # Errors
    /// [`ServiceError`] when the service or port cannot be opened.
    pub fn new(node: &Node<Ipc>, run: &RunId, name: &str, listeners: usize, qos: &Qos) -> Result<Self, ServiceError> {
        Self::create(node, run, name, None, listeners, qos)
    }

    /// Like [`Inbox::new`], with the listener named `port` so that a notifier can wake it
    /// alone ([`Waker::agent_keys`]).
    ///
    /// # Errors
    /// [`ServiceError`] when the service or port cannot be opened, or `port` is not a valid
    /// port name.
    pub fn named(
        node: &Node<Ipc>,
        run: &RunId,
        name: &str,
        port: &str,
        listeners: usize,
        qos: &Qos,
    ) -> Result<Self, ServiceError> {
        Self::create(node, run, name, Some(port), listeners, qos)
    }

    fn create(
        node: &Node<Ipc>,
        run: &RunId,
        name: &str,
        port: Option<&str>,
        listeners: usize,
        qos: &Qos,
    ) -> Result<Self, ServiceError> {
        let f = open_event(node, run, name, listeners, qos)?;
        let err = |reason: String| ServiceError::Port {
            service: name.to_owned(),
            reason,
        };
        let mut builder = f.listener_builder();
        if let Some(port) = port {
            let pname = PortName::new(port).map_err(|e| err(format!("port name {port:?}: {e:?}")))?;
            builder = builder.name(&pname);
        }
        let listener = builder.create().map_err(|e| err(format!("{e:?}")))?;
        Ok(Self { listener })
    }

    /// Blocks (no spinning) until a notification arrives or `timeout` passes, then consumes
    /// every pending notification (events coalesce, so callers must drain their subscribers).
    /// A wait that SIGINT/SIGTERM interrupts answers [`Wake::Terminate`] ([`termination_requested`]);
    /// so does, once in the process, the first wait to end after a signal that came outside
    /// any wait. Not every later wait: a loop that goes on waiting after it (a launcher reaping
    /// its roles, a world waiting for the recorder's last confirmation) must not be cut short,
    /// while a second signal still interrupts it.
    pub fn wait(&self, timeout: Duration) -> Wake {
        let mut ignored = 0;
        self.wait_ids(timeout, &mut ignored)
    }

    /// Like [`Inbox::wait`], and sets bit `i` of `agents` for every agent id `i` whose
    /// [`Waker::wake_as`] notification arrived.
    pub fn wait_ids(&self, timeout: Duration, agents: &mut u64) -> Wake {
        let mut died = false;
        let mut any = false;
        let mut on = |id: usize| {
            any = true;
            if id == EV_NOTIFIER_DEAD {
                died = true;
            } else if (1..=MAX_AGENTS).contains(&id) {
                *agents |= 1u64 << (id - 1);
            }
        };
        match self.listener.timed_wait(|a| on(a.id.as_value()), timeout) {
            Ok(_) => {}
            // Any signal interrupts the wait, and on Linux so does being stopped and continued
            // (SIGSTOP/SIGCONT: a `stop` fault), without any handler. Only SIGINT/SIGTERM
            // ([`termination_requested`]) mean "terminate"; anything else is a spurious wake-up.
            Err(_) if termination_requested() => {
                TERMINATE_TOLD.store(true, Ordering::Relaxed);
                return Wake::Terminate;
            }
            Err(_) => return Wake::Timeout,
        }
        // A signal that came before the wait (or during it, without interrupting it) is told
        // here: one flag read per wait, after it, so at most one timeout late.
        if termination_requested() && !TERMINATE_TOLD.swap(true, Ordering::Relaxed) {
            return Wake::Terminate;
        }
        // No second, non-blocking wait: `timed_wait` already consumed every pending event and
        // emptied the wake-up socket (iceoryx2-cal `drain_events`); what arrives later wakes the
        // next wait.
        if died {
            Wake::PeerDied
        } else if any {
            Wake::Notified
        } else {
            Wake::Timeout
        }
    }
}

/// Set by the signal handler of [`catch_termination`] when SIGINT or SIGTERM arrives.
static TERMINATION: LazyLock<Arc<AtomicBool>> = LazyLock::new(|| Arc::new(AtomicBool::new(false)));
/// Whether [`catch_termination`] installed that handler.
static CAUGHT: AtomicBool = AtomicBool::new(false);

/// True from the moment SIGINT or SIGTERM reached this process. A flag read, no system call:
/// the world asks every step (`Node::wait(ZERO)` would add a `nanosleep` each time).
///
/// In a process that called [`catch_termination`] (every role) the flag is set by our own
/// handler. Elsewhere (tools, tests) this falls back to iceoryx2's record, which says it once:
/// iceoryx2 0.10 keeps only the last signal, clears it when it is read, and also clears it
/// whenever it creates shared memory (`SignalHandler::call_and_fetch` around zeroing it), so
/// a signal that comes while ports are being created is lost to it.
pub fn termination_requested() -> bool {
    if TERMINATION.load(Ordering::Relaxed) {
        return true;
    }
    if CAUGHT.load(Ordering::Relaxed) {
        return false;
    }
    let now = SignalHandler::termination_requested();
    if now {
        TERMINATION.store(true, Ordering::Relaxed);
    }
    now
}

/// From now on SIGINT and SIGTERM set the flag of [`termination_requested`] and no longer end
/// the process. iceoryx2 installs its own handler only on the first look at its record, not
/// when a node is created, so before this a role died of a signal that came early: a launcher
/// terminated during its start-up left its roles running, a floor process missed a SIGTERM
/// that came while it created its ports. Every role that shuts down on a termination request
/// calls this first; tools and tests do not, so that Ctrl-C still ends them.
///
/// # Errors
/// [`ServiceError::Signal`] when the handler cannot be installed.
pub fn catch_termination() -> Result<(), ServiceError> {
    // iceoryx2's handler first (installed on its first look), ours over it: ours then also
    // calls iceoryx2's, so iceoryx2's own waits see the signal as before.
    let _ = SignalHandler::termination_requested();
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&TERMINATION)).map_err(|e| ServiceError::Signal {
            signal: sig,
            reason: e.to_string(),
        })?;
    }
    CAUGHT.store(true, Ordering::Relaxed);
    Ok(())
}

/// Counts the iceoryx2 nodes of a run, as (alive, dead).
///
/// # Errors
/// [`ServiceError::Node`] when the node list cannot be read.
pub fn count_nodes(run: &RunId) -> Result<(usize, usize), ServiceError> {
    let config = run.config()?;
    let mut alive = 0;
    let mut dead = 0;
    Node::<Ipc>::list(&config, |s| {
        match s {
            NodeState::Alive(_) => alive += 1,
            NodeState::Dead(_) => dead += 1,
            _ => {}
        }
        CallbackProgression::Continue
    })
    .map_err(|e| ServiceError::Node {
        name: "<list>".into(),
        reason: format!("{e:?}"),
    })?;
    Ok((alive, dead))
}

/// Removes the resources of every dead node of a run with iceoryx2's own calls (never by
/// deleting files). Returns how many dead nodes were cleaned.
///
/// # Errors
/// [`ServiceError::Node`] when the node list cannot be read.
pub fn cleanup_dead_nodes(run: &RunId) -> Result<usize, ServiceError> {
    let config = run.config()?;
    let mut cleaned = 0;
    Node::<Ipc>::list(&config, |s| {
        if let NodeState::Dead(view) = s
            && view.try_remove_stale_resources().is_ok()
        {
            cleaned += 1;
        }
        CallbackProgression::Continue
    })
    .map_err(|e| ServiceError::Node {
        name: "<list>".into(),
        reason: format!("{e:?}"),
    })?;
    Ok(cleaned)
}

/// Removes what a finished run leaves in shared memory, with iceoryx2's own calls: the dead
/// nodes' resources, then, once no node of the run is alive, the management segment iceoryx2
/// keeps per prefix (its node counter, a 16-byte `so_<run>_…_node.<version>.global_mgmt`
/// that nothing else removes). Returns whether no node of the run remains: `false` while one
/// is alive (it removes the segment when it is the last to go, or whoever cleans after it),
/// and also for a dead node iceoryx2 cannot clean. That is a process killed while it created a
/// port: its port tag stays in iceoryx2's "being created" state, which iceoryx2 0.10's cleanup
/// skips, so the node's directory under `/tmp/iceoryx2/nodes` stays (a few empty bytes, no
/// shared memory); it uses nothing of the prefix, so the segment goes all the same.
///
/// # Errors
/// [`ServiceError::Node`] when the node list cannot be read or the segment not removed.
pub fn remove_run_leftovers(run: &RunId) -> Result<bool, ServiceError> {
    cleanup_dead_nodes(run)?;
    let (alive, dead) = count_nodes(run)?;
    if alive > 0 {
        return Ok(false);
    }
    let config = run.config()?;
    // SAFETY: iceoryx2 asks that no other process uses the domain (the run's prefix) while the
    // segment goes. None has a live node in it (a dead one's process is gone). A process that
    // creates its first node at this very moment opens or creates the segment anew: its node
    // counter restarts, and node ids stay unique because they include the pid of a live process.
    #[allow(unsafe_code)]
    let removed = unsafe { iceoryx2::testing::remove_global_mgmt_segment::<Ipc>(&config) };
    removed.map_err(|e| ServiceError::Node {
        name: "<global management segment>".into(),
        reason: format!("{e:?}"),
    })?;
    Ok(dead == 0)
}

/// The names of the run's objects in `/dev/shm` (`so_<run>_…`), for a check that nothing of a
/// finished run remains.
pub fn shm_entries(run: &RunId) -> Vec<String> {
    let prefix = run.prefix();
    let mut names: Vec<String> = std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| is_entry_of(&prefix, n))
                .collect()
        })
        .unwrap_or_default();
    names.sort();
    names
}

/// Whether the `/dev/shm` object `name` belongs to the run of `prefix`: the prefix, then
/// iceoryx2's 40-hex-digit hash and `_`, so that run `a` does not claim run `a_b`'s objects.
fn is_entry_of(prefix: &str, name: &str) -> bool {
    name.strip_prefix(prefix).is_some_and(|rest| {
        rest.len() > 41 && rest.as_bytes()[40] == b'_' && rest[..40].bytes().all(|b| b.is_ascii_hexdigit())
    })
}

/// Finds whether the process `pid` has a dead iceoryx2 node in this run (it was killed).
///
/// # Errors
/// [`ServiceError::Node`] when the node list cannot be read.
pub fn pid_has_dead_node(run: &RunId, pid: u32) -> Result<bool, ServiceError> {
    let config = run.config()?;
    let mut dead = false;
    Node::<Ipc>::list(&config, |s| {
        if let NodeState::Dead(view) = &s
            && view
                .details()
                .as_ref()
                .is_some_and(|d| d.process_id().value() as u32 == pid)
        {
            dead = true;
            return CallbackProgression::Stop;
        }
        CallbackProgression::Continue
    })
    .map_err(|e| ServiceError::Node {
        name: "<list>".into(),
        reason: format!("{e:?}"),
    })?;
    Ok(dead)
}

/// Whether an iceoryx2 node called `name` is alive in this run (e.g. `"world"`: the roles exit
/// when the world is gone).
pub fn node_alive(run: &RunId, name: &str) -> bool {
    let Ok(config) = run.config() else { return false };
    let mut alive = false;
    let _ = Node::<Ipc>::list(&config, |s| {
        if let NodeState::Alive(v) = &s
            && v.details().as_ref().is_some_and(|d| d.name().as_str() == name)
        {
            alive = true;
            return CallbackProgression::Stop;
        }
        CallbackProgression::Continue
    });
    alive
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A run id of its own for each test (the process id keeps parallel test runs apart).
    fn test_run(name: &str) -> RunId {
        RunId::new(&format!("t{}{name}", std::process::id())).unwrap()
    }

    /// The wait returns what is pending at once, blocks until a notification from another
    /// thread (its own node, as another process would have), reports the agents' ids, and
    /// times out when nobody notifies.
    #[test]
    fn the_inbox_takes_pending_waits_for_new_and_times_out() {
        let run = test_run("inbox");
        let qos = Qos::for_swarm(4);
        let node = create_node(&run, "listener").unwrap();
        let inbox = Inbox::new(&node, &run, names::EV_WORLD, qos.slots, &qos).unwrap();
        let waker = Waker::new(&node, &run, names::EV_WORLD, qos.slots, &qos).unwrap();
        let long = Duration::from_secs(20);

        // Pending before the wait: returned without blocking, both ids, then nothing is left.
        assert!(waker.wake_as(1) && waker.wake_as(3));
        let mut ids = 0;
        assert_eq!(inbox.wait_ids(long, &mut ids), Wake::Notified);
        assert_eq!(ids, 0b1010);
        let t = std::time::Instant::now();
        assert_eq!(inbox.wait(Duration::from_millis(30)), Wake::Timeout);
        assert!(t.elapsed() >= Duration::from_millis(30));

        // Notified while blocked, from another node in another thread, several times.
        let (go, ready) = std::sync::mpsc::channel::<()>();
        let other = {
            let run = run.clone();
            std::thread::spawn(move || {
                let node = create_node(&run, "notifier").unwrap();
                let w = Waker::new(&node, &run, names::EV_WORLD, qos.slots, &qos).unwrap();
                for _ in 0..3 {
                    ready.recv().unwrap();
                    std::thread::sleep(Duration::from_millis(20));
                    assert!(w.wake_as(2));
                }
            })
        };
        for _ in 0..3 {
            go.send(()).unwrap();
            let mut ids = 0;
            let t = std::time::Instant::now();
            assert_eq!(inbox.wait_ids(long, &mut ids), Wake::Notified);
            assert_eq!(ids, 0b100);
            assert!(t.elapsed() < long, "woken by the notification, not the timeout");
        }
        other.join().unwrap();
        // The last one out leaves nothing of the run in shared memory.
        drop((inbox, waker, node));
        assert!(remove_run_leftovers(&run).unwrap(), "a node of the run is left");
        assert_eq!(shm_entries(&run), Vec::<String>::new());
    }

    #[test]
    fn shm_entries_belong_to_exactly_one_run() {
        let run = RunId::new("a").unwrap();
        let hash = "0123456789abcdef0123456789abcdef01234567";
        let ours = format!("so_a_{hash}_node.0_10_0.global_mgmt");
        let theirs = format!("so_a_b_{hash}_node.0_10_0.global_mgmt");
        assert!(is_entry_of(&run.prefix(), &ours));
        assert!(!is_entry_of(&run.prefix(), &theirs));
        assert!(!is_entry_of(&run.prefix(), "so_a_node.0_10_0.global_mgmt"));
    }

    #[test]
    fn a_window_counts_steps_behind_and_zero_means_caught_up() {
        // Nothing reported yet: k steps behind.
        assert!(!within_window(None, 0, 0));
        assert!(within_window(None, 2, 3));
        assert!(!within_window(None, 3, 3));
        // Window 3 at step 10: steps 8..=10 (and anything ahead) are within.
        assert!(within_window(Some(8), 10, 3));
        assert!(!within_window(Some(7), 10, 3));
        assert!(within_window(Some(12), 10, 3));
        // Window 0: the follower has step k itself.
        assert!(within_window(Some(10), 10, 0));
        assert!(!within_window(Some(9), 10, 0));
    }
}
