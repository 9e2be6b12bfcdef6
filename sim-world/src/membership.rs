//! Who takes part in the lockstep, and what the world must do when that changes.
//!
//! [`Membership`] holds each agent's [`Status`] and process id, and the estimator's and the
//! recorder's. It decides; the shell executes. Every change comes in as a call (a hello, a
//! silent agent found dead or past its deadline, a planned fault) and goes out as
//! [`Action`]s: events to publish, lines to log, and the few operations only a shell can do
//! (signal a process, wait for a death or a hello, ask the launcher for a restart). A planned
//! fault is a short dialogue ([`FaultRun`]): one operation at a time, each answered with its
//! outcome, so the tests below script the processes and start none.
//!
//! Invariants:
//! - An agent takes part ([`Status::Alive`], in the tick's alive mask) only after a hello: at
//!   start-up, after a `continue` or `restart` fault (the world waits for it, so the rejoin
//!   happens at a step boundary and a run stays byte-identical), or when an agent excluded for
//!   a missed deadline says hello again (readmission at the next step's start).
//! - A dead agent ([`Status::Lost`]) comes back only through a planned `restart`; a stopped one
//!   only through `continue`.
//! - Only roles whose hello announces this world's [`StepKind`] are heard: a null-step floor
//!   never mixes with a swarm. A mismatched hello is reported once per process, then ignored.
//!
//! What it does not do: no IO, no clock, no signals; it does not collect answers (the shell's
//! masks do) and does not know what a step computes.

use std::collections::{BTreeSet, VecDeque};

use standoff_protocol::msg::{self, Hello, StepKind, event_kind, role};
use standoff_protocol::scenario::{FaultAction, NodeRef};

use crate::fault_plan::Planned;

/// Where an agent stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    /// Not announced yet.
    Pending,
    /// Takes part.
    Alive,
    /// Stopped by a planned fault (excluded until continued).
    Stopped,
    /// Alive but missed a deadline (excluded until it says hello again).
    Unresponsive,
    /// Dead.
    Lost,
}

/// A signal the world sends to a process.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sig {
    /// SIGKILL.
    Kill,
    /// SIGSTOP.
    Stop,
    /// SIGCONT.
    Continue,
}

/// A world event (`msg::WorldEvent` without the step and time the shell adds).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Event {
    /// One of `msg::event_kind`.
    pub kind: u32,
    /// Agent id, or `msg::ESTIMATOR_ID`.
    pub node: u32,
    /// Index of the planned fault, `u32::MAX` for none.
    pub fault: u32,
    /// Kind-specific detail (a pid, a failure reason).
    pub detail: u32,
}

/// What the shell must do. The operations marked "answer" are awaited: the shell passes
/// their outcome to the next [`FaultRun::next`]; the others it just does.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Action {
    /// Publish the event (to the recorder and the launcher).
    Event(Event),
    /// Write the line to stderr (prefixed with the role).
    Log(String),
    /// Send `signal` to `pid`. Answer: whether it was delivered.
    Signal {
        /// The process.
        pid: u32,
        /// The signal.
        signal: Sig,
    },
    /// Wait (bounded) until the iceoryx2 node of `pid` is reported dead and clean it up.
    /// Answer: anything (the fault goes on either way: the process got SIGKILL).
    AwaitDeath {
        /// The process.
        pid: u32,
    },
    /// Clean the run's dead iceoryx2 nodes (with iceoryx2's own calls).
    CleanupDeadNodes,
    /// Wait (bounded) for a hello of `agent`, from a process other than `not_pid` if given,
    /// passing every hello read meanwhile to [`Membership::hello`]. Answer: whether it came.
    AwaitHello {
        /// The agent.
        agent: u32,
        /// The process it must not come from (the one that died).
        not_pid: Option<u32>,
    },
    /// Ask the launcher to restart `agent`. Answer: whether a launcher received the request.
    RequestRestart {
        /// The agent.
        agent: u32,
    },
    /// Forget how far the estimator got (it was stopped or continued: its progress is stale).
    ForgetEstimatorProgress,
}

/// What a hello was.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Heard {
    /// Agent `id` of the scenario.
    Agent(u32),
    /// The estimator.
    Estimator,
    /// The recorder.
    Recorder,
    /// A role running the other step kind: ignored. `first` for the first hello of that
    /// process (the one worth a log line).
    Mismatch {
        /// The step kind it announced.
        theirs: StepKind,
        /// Whether this process was not reported before.
        first: bool,
    },
    /// An unknown role or an agent id outside the scenario: ignored.
    Ignored,
}

/// How many processes of each role said hello with one step kind.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct RoleCounts {
    /// Agent processes.
    pub agents: u32,
    /// Estimator processes.
    pub estimators: u32,
    /// Recorder processes.
    pub recorders: u32,
}

/// The processes that said hello, by the step kind they announced (a restarted agent is a
/// process of its own).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct HelloCounts {
    /// With the full step.
    pub full: RoleCounts,
    /// With the null step.
    pub null: RoleCounts,
}

#[derive(Debug, Clone, Copy)]
struct Member {
    status: Status,
    pid: Option<u32>,
    /// Realtime: steps in a row this live agent took part in without answering.
    unanswered: u64,
}

/// Every role's place in the run (see the module doc).
#[derive(Debug, Clone)]
pub struct Membership {
    step: StepKind,
    agents: Vec<Member>,
    estimator_pid: Option<u32>,
    recorder_pid: Option<u32>,
    /// The estimator is expected to keep up (not killed, stopped or silent past its deadline).
    estimator_live: bool,
    /// The recorder is expected, and alive.
    recorder_live: bool,
    /// The expected recorder died: the run stops (nothing after this would be recorded).
    recorder_lost: bool,
    /// Agents that said hello since the last admission.
    heard: u64,
    /// (step kind is null, role, sender, pid) of every hello, for [`Membership::hello_counts`].
    processes: BTreeSet<(bool, u32, u32, u32)>,
    /// (role, sender, pid) of every mismatched hello reported.
    mismatched: BTreeSet<(u32, u32, u32)>,
}

impl Membership {
    /// `n` agents not announced yet; the world runs `step`, and waits for the estimator and the
    /// recorder if `estimator` and `recorder`.
    pub fn new(n: usize, step: StepKind, estimator: bool, recorder: bool) -> Self {
        Self {
            step,
            agents: vec![
                Member {
                    status: Status::Pending,
                    pid: None,
                    unanswered: 0,
                };
                n
            ],
            estimator_pid: None,
            recorder_pid: None,
            estimator_live: estimator,
            recorder_live: recorder,
            recorder_lost: false,
            heard: 0,
            processes: BTreeSet::new(),
            mismatched: BTreeSet::new(),
        }
    }

    /// The number of agents of the scenario.
    pub fn len(&self) -> usize {
        self.agents.len()
    }

    /// Whether the scenario has no agents.
    pub fn is_empty(&self) -> bool {
        self.agents.is_empty()
    }

    /// Agent `i`'s status (`Lost` for an id outside the scenario).
    pub fn status(&self, i: usize) -> Status {
        self.agents.get(i).map_or(Status::Lost, |a| a.status)
    }

    /// Agent `i`'s process, once it said hello.
    pub fn agent_pid(&self, i: usize) -> Option<u32> {
        self.agents.get(i).and_then(|a| a.pid)
    }

    /// Agent `i`'s process if the agent takes part (its wake-up listener is worth a key).
    pub fn alive_pid(&self, i: usize) -> Option<u32> {
        self.agents
            .get(i)
            .filter(|a| a.status == Status::Alive)
            .and_then(|a| a.pid)
    }

    /// The agents that take part, one bit each.
    pub fn alive_mask(&self) -> u64 {
        self.agents
            .iter()
            .enumerate()
            .filter(|(_, a)| a.status == Status::Alive)
            .fold(0, |m, (i, _)| m | (1u64 << i))
    }

    /// The estimator's process, once it said hello.
    pub fn estimator_pid(&self) -> Option<u32> {
        self.estimator_pid
    }

    /// The recorder's process, once it said hello.
    pub fn recorder_pid(&self) -> Option<u32> {
        self.recorder_pid
    }

    /// Whether the world keeps the estimator within its window.
    pub fn estimator_live(&self) -> bool {
        self.estimator_live
    }

    /// Whether the world keeps the recorder within its window.
    pub fn recorder_live(&self) -> bool {
        self.recorder_live
    }

    /// Whether the expected recorder died: the world stops the run at once
    /// (`Exit::RecorderLost`), since every step after it would go unrecorded.
    pub fn recorder_lost(&self) -> bool {
        self.recorder_lost
    }

    /// The recorder's process, while the world keeps it within its window: the process to
    /// check for death ([`RecorderWatch`] says when).
    pub fn recorder_to_probe(&self) -> Option<u32> {
        self.recorder_pid.filter(|&pid| self.recorder_live && pid != 0)
    }

    /// Takes a hello: notes the sender's process, and for an agent that it asks to take part
    /// (at start-up, or readmission at the next step: [`Membership::admit_rejoiners`]). A hello
    /// announcing another step kind is counted but changes nothing.
    pub fn hello(&mut self, h: &Hello) -> Heard {
        let theirs = StepKind::of_hello(h);
        if matches!(h.role, role::AGENT | role::ESTIMATOR | role::RECORDER) {
            self.processes
                .insert((theirs == StepKind::Null, h.role, h.sender, h.pid));
        }
        if theirs != self.step {
            let first = self.mismatched.insert((h.role, h.sender, h.pid));
            return Heard::Mismatch { theirs, first };
        }
        match h.role {
            role::AGENT => match self.agents.get_mut(h.sender as usize) {
                Some(a) => {
                    a.pid = Some(h.pid);
                    self.heard |= 1 << h.sender;
                    Heard::Agent(h.sender)
                }
                None => Heard::Ignored,
            },
            role::ESTIMATOR => {
                self.estimator_pid = Some(h.pid);
                Heard::Estimator
            }
            role::RECORDER => {
                self.recorder_pid = Some(h.pid);
                Heard::Recorder
            }
            _ => Heard::Ignored,
        }
    }

    /// Start-up: every agent heard so far takes part.
    pub fn admit_at_start(&mut self) {
        for (i, a) in self.agents.iter_mut().enumerate() {
            if self.heard & (1 << i) != 0 {
                a.status = Status::Alive;
            }
        }
        self.heard = 0;
    }

    /// Whether every agent takes part and the expected estimator and recorder said hello.
    pub fn ready(&self) -> bool {
        self.missing().is_empty()
    }

    /// The roles start-up still waits for (`agent:i`, `estimator`, `recorder`).
    pub fn missing(&self) -> Vec<String> {
        self.agents
            .iter()
            .enumerate()
            .filter(|(_, a)| a.status != Status::Alive)
            .map(|(i, _)| format!("agent:{i}"))
            .chain((self.estimator_live && self.estimator_pid.is_none()).then(|| "estimator".to_owned()))
            .chain((self.recorder_live && self.recorder_pid.is_none()).then(|| "recorder".to_owned()))
            .collect()
    }

    /// At a step's start: agents excluded for a missed deadline that said hello since take
    /// part again.
    pub fn admit_rejoiners(&mut self) -> Vec<Action> {
        let mut out = Vec::new();
        for (i, a) in self.agents.iter_mut().enumerate() {
            if self.heard & (1 << i) != 0 && a.status == Status::Unresponsive {
                a.status = Status::Alive;
                out.push(Action::Event(event(event_kind::AGENT_JOINED, i as u32, u32::MAX, 0)));
            }
        }
        self.heard = 0;
        out
    }

    /// Realtime: the end of step k, whose answers were `answered`. Lockstep waits for an
    /// answer up to the deadline; realtime goes on at the wall clock's pace, so a silent agent
    /// is instead counted: the live agents that have not answered for `limit` steps in a row
    /// (the deadline in steps) are returned, to be checked for death or excluded
    /// ([`Membership::silent`] with the deadline passed), and their count starts again.
    pub fn realtime_overdue(&mut self, answered: u64, limit: u64) -> Vec<usize> {
        let mut out = Vec::new();
        for (i, a) in self.agents.iter_mut().enumerate() {
            if a.status != Status::Alive || answered & (1 << i) != 0 {
                a.unanswered = 0;
                continue;
            }
            a.unanswered += 1;
            if a.unanswered >= limit.max(1) {
                a.unanswered = 0;
                out.push(i);
            }
        }
        out
    }

    /// The process to check for death while agent `i` is silent: only an agent that takes
    /// part is worth a check.
    pub fn to_probe(&self, i: usize) -> Option<u32> {
        self.alive_pid(i).filter(|&pid| pid != 0)
    }

    /// Agent `i` was silent at step `k`: `dead` if its process was found dead (it is lost),
    /// else excluded if its deadline passed (until it says hello again), else nothing yet.
    pub fn silent(&mut self, i: usize, k: u64, dead: bool, deadline_passed: bool) -> Vec<Action> {
        let Some(a) = self.agents.get_mut(i).filter(|a| a.status == Status::Alive) else {
            return Vec::new();
        };
        let pid = a.pid.unwrap_or(0);
        if dead {
            a.status = Status::Lost;
            vec![
                Action::CleanupDeadNodes,
                Action::Log(format!("agent:{i} (pid {pid}) died at step {k}; its robot is lost")),
                Action::Event(event(event_kind::AGENT_LOST, i as u32, u32::MAX, pid)),
            ]
        } else if deadline_passed {
            a.status = Status::Unresponsive;
            vec![
                Action::Log(format!(
                    "agent:{i} (pid {pid}) missed its deadline at step {k}; excluded until it says hello"
                )),
                Action::Event(event(event_kind::AGENT_UNRESPONSIVE, i as u32, u32::MAX, pid)),
            ]
        } else {
            Vec::new()
        }
    }

    /// The estimator's process was found dead: it is not waited for any more.
    pub fn estimator_died(&mut self) -> Vec<Action> {
        self.estimator_live = false;
        let pid = self.estimator_pid.unwrap_or(0);
        vec![
            Action::CleanupDeadNodes,
            Action::Event(event(event_kind::ESTIMATOR_LOST, msg::ESTIMATOR_ID, u32::MAX, pid)),
        ]
    }

    /// The estimator stayed silent past its deadline: the world goes on without waiting for it.
    pub fn estimator_silent(&mut self) -> Vec<Action> {
        self.estimator_live = false;
        vec![Action::Log(
            "the estimator is silent; going on without waiting for it".to_owned(),
        )]
    }

    /// The recorder's process was found dead at step `k`: the run stops ([`Membership::recorder_lost`]);
    /// going on would simulate the rest of the run for nobody. Only the first report counts.
    pub fn recorder_died(&mut self, k: u64) -> Vec<Action> {
        if !self.recorder_live {
            return Vec::new();
        }
        self.recorder_live = false;
        self.recorder_lost = true;
        let pid = self.recorder_pid.unwrap_or(0);
        vec![
            Action::CleanupDeadNodes,
            recorder_lost_log(&format!("pid {pid}"), k),
            Action::Event(event(event_kind::RECORDER_LOST, msg::RECORDER_ID, u32::MAX, pid)),
        ]
    }

    /// Starts executing the planned fault `f` (see [`FaultRun`]).
    pub fn fault(&self, f: Planned) -> FaultRun {
        FaultRun {
            f,
            stage: Stage::Start,
            pid: None,
            queue: VecDeque::new(),
            awaiting: true,
        }
    }

    /// How many processes said hello with each step kind.
    pub fn hello_counts(&self) -> HelloCounts {
        let mut c = HelloCounts::default();
        for &(null, r, _, _) in &self.processes {
            let k = if null { &mut c.null } else { &mut c.full };
            match r {
                role::AGENT => k.agents += 1,
                role::ESTIMATOR => k.estimators += 1,
                _ => k.recorders += 1,
            }
        }
        c
    }

    fn set_status(&mut self, a: u32, s: Status) {
        if let Some(m) = self.agents.get_mut(a as usize) {
            m.status = s;
        }
    }
}

/// When the world checks whether the recorder it waits for is still alive. The recorder
/// answers nothing per step (it reports progress per batch, and is woken only every few
/// steps), so unlike an agent its death shows no silence; listing the run's nodes costs far
/// more than a step, so the check is made at most once per `every` of wall time, at a step's
/// start. A recorder's death then stops the run within a step or `every`, whichever is longer,
/// in lockstep and realtime mode alike (flow control also finds it when the recorder falls a
/// window behind). Pure: the shell passes the time since the run began.
#[derive(Debug, Clone, Copy)]
pub struct RecorderWatch {
    every: std::time::Duration,
    last: Option<std::time::Duration>,
}

impl RecorderWatch {
    /// How often a live recorder is checked: a fifth of a second, a few node listings per
    /// second, against the hundreds of steps per second a lockstep run makes.
    pub const EVERY: std::time::Duration = std::time::Duration::from_millis(200);

    /// A watch that checks at most once per `every`, the first time at once.
    pub fn new(every: std::time::Duration) -> Self {
        Self { every, last: None }
    }

    /// Whether to check now, `now` after the run began (and if so, counts it as done).
    pub fn due(&mut self, now: std::time::Duration) -> bool {
        let due = self.last.is_none_or(|l| now.saturating_sub(l) >= self.every);
        if due {
            self.last = Some(now);
        }
        due
    }
}

/// The world's one line about the recorder's death (`who` names its process).
fn recorder_lost_log(who: &str, k: u64) -> Action {
    Action::Log(format!(
        "the recorder ({who}) died at step {k}; stopping the run (nothing after it would be recorded)"
    ))
}

fn event(kind: u32, node: u32, fault: u32, detail: u32) -> Event {
    Event {
        kind,
        node,
        fault,
        detail,
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Stage {
    Start,
    Signalled,
    Died,
    Requested,
    Heard,
    Done,
}

/// One planned fault being executed: a dialogue of [`Action`]s and their answers.
///
/// ```text
/// let mut run = membership.fault(planned);
/// let mut answer = false;
/// while let Some(action) = run.next(&mut membership, answer) {
///     answer = shell.execute(action);   // the outcome of an awaited operation
/// }
/// ```
/// `answer` is read only after an awaited operation (see [`Action`]); the first call's is
/// ignored. What each fault does:
/// - `kill`: SIGKILL, wait for the death, the agent is lost (or the estimator not waited for).
/// - `stop` / `continue` an agent: SIGSTOP (excluded) / SIGCONT, then, unless it takes part
///   (nothing was stopped), wait for its hello (takes part again) or exclude it as
///   unresponsive.
/// - `stop` / `continue` the estimator: the signal; a stopped one is not waited for, a
///   continued one catches up by itself.
/// - `restart` an agent: only a lost one; ask the launcher, wait for the new process's hello.
/// - `drop`: only an event (the receivers apply the loss themselves, `agents::link`).
#[derive(Debug, Clone)]
pub struct FaultRun {
    f: Planned,
    stage: Stage,
    /// The process the fault acts on, as it was when the fault began.
    pid: Option<u32>,
    queue: VecDeque<Action>,
    /// The last action handed out was an awaited operation (or none was handed out yet).
    awaiting: bool,
}

impl FaultRun {
    /// The next action, after the answer to the previous one; `None` when the fault is done.
    pub fn next(&mut self, m: &mut Membership, answer: bool) -> Option<Action> {
        if self.awaiting && self.queue.is_empty() {
            self.advance(m, answer);
        }
        let a = self.queue.pop_front()?;
        self.awaiting = matches!(
            a,
            Action::Signal { .. }
                | Action::AwaitDeath { .. }
                | Action::AwaitHello { .. }
                | Action::RequestRestart { .. }
        );
        Some(a)
    }

    fn emit(&mut self, kind: u32, node: u32, detail: u32) {
        self.queue
            .push_back(Action::Event(event(kind, node, self.f.index, detail)));
    }

    fn then(&mut self, stage: Stage, a: Action) {
        self.stage = stage;
        self.queue.push_back(a);
    }

    fn fail(&mut self, node: u32, detail: u32) {
        self.emit(event_kind::FAULT_FAILED, node, detail);
        self.stage = Stage::Done;
    }

    fn signal(&mut self, node: u32, pid: Option<u32>, signal: Sig) {
        self.pid = pid;
        match pid {
            Some(pid) => self.then(Stage::Signalled, Action::Signal { pid, signal }),
            None => self.fail(node, 0),
        }
    }

    fn advance(&mut self, m: &mut Membership, ok: bool) {
        use FaultAction as F;
        let k = self.f.step;
        let est = msg::ESTIMATOR_ID;
        let rec = msg::RECORDER_ID;
        let pid = self.pid.unwrap_or(0);
        match (self.stage, self.f.action, self.f.node) {
            (Stage::Done, ..) => {}
            // An agent the scenario does not have (validation rejects it): nothing to act on.
            (Stage::Start, _, NodeRef::Agent(a)) if a as usize >= m.len() && self.f.action != F::Drop => {
                self.fail(a, 0);
            }
            (Stage::Start, F::Kill, NodeRef::Agent(a)) => self.signal(a, m.agent_pid(a as usize), Sig::Kill),
            (Stage::Start, F::Kill, NodeRef::Estimator) => self.signal(est, m.estimator_pid, Sig::Kill),
            // Only a recorder the world waits for: a recorder it does not expect records
            // nothing of the run's end anyway.
            (Stage::Start, F::Kill, NodeRef::Recorder) => self.signal(rec, m.recorder_to_probe(), Sig::Kill),
            // Validation refuses every other fault of the recorder.
            (Stage::Start, _, NodeRef::Recorder) if self.f.action != F::Drop => self.fail(rec, 0),
            (Stage::Start, F::Stop, NodeRef::Agent(a)) => self.signal(a, m.agent_pid(a as usize), Sig::Stop),
            (Stage::Start, F::Continue, NodeRef::Agent(a)) => self.signal(a, m.agent_pid(a as usize), Sig::Continue),
            (Stage::Start, F::Stop | F::Continue, NodeRef::Estimator) => {
                let sig = if self.f.action == F::Stop {
                    Sig::Stop
                } else {
                    Sig::Continue
                };
                self.pid = m.estimator_pid;
                match m.estimator_pid {
                    Some(pid) => self.then(Stage::Signalled, Action::Signal { pid, signal: sig }),
                    // Not signalled: as a failed signal (not waited for any more).
                    None => self.advance_estimator_signal(m, false),
                }
            }
            (Stage::Start, F::Restart, NodeRef::Agent(a)) => {
                if m.status(a as usize) != Status::Lost {
                    self.queue.push_back(Action::Log(format!(
                        "restart of agent:{a} at step {k} ignored: it is not dead"
                    )));
                    self.fail(a, 1);
                } else {
                    self.pid = m.agent_pid(a as usize);
                    self.then(Stage::Requested, Action::RequestRestart { agent: a });
                }
            }
            (Stage::Start, F::Restart, NodeRef::Estimator) => self.fail(est, 0),
            (Stage::Start, F::Drop, node) => {
                let id = match node {
                    NodeRef::Agent(a) => a,
                    NodeRef::Estimator => est,
                    NodeRef::Recorder => rec,
                };
                self.emit(event_kind::FAULT_EXECUTED, id, 0);
                self.stage = Stage::Done;
            }

            (Stage::Signalled, _, NodeRef::Agent(a)) if !ok => self.fail(a, 0),
            (Stage::Signalled, F::Kill, NodeRef::Agent(_) | NodeRef::Estimator | NodeRef::Recorder) if ok => {
                // A stopped process dies on SIGKILL too.
                self.then(Stage::Died, Action::AwaitDeath { pid });
            }
            (Stage::Signalled, F::Kill, NodeRef::Estimator) => self.fail(est, 0),
            (Stage::Signalled, F::Kill, NodeRef::Recorder) => self.fail(rec, 0),
            (Stage::Signalled, F::Stop | F::Continue, NodeRef::Estimator) => self.advance_estimator_signal(m, ok),
            (Stage::Signalled, F::Stop, NodeRef::Agent(a)) => {
                m.set_status(a, Status::Stopped);
                self.emit(event_kind::FAULT_EXECUTED, a, 0);
                self.stage = Stage::Done;
            }
            // An agent that takes part was not stopped: there is no hello to wait for (it would
            // not say one, and the wait would end by excluding a working agent).
            (Stage::Signalled, F::Continue, NodeRef::Agent(a)) if m.status(a as usize) == Status::Alive => {
                self.emit(event_kind::FAULT_EXECUTED, a, 0);
                self.stage = Stage::Done;
            }
            (Stage::Signalled, F::Continue, NodeRef::Agent(a)) => {
                self.emit(event_kind::FAULT_EXECUTED, a, 0);
                // Deterministic rejoin: the world waits for its hello before this step goes out.
                self.then(
                    Stage::Heard,
                    Action::AwaitHello {
                        agent: a,
                        not_pid: None,
                    },
                );
            }

            (Stage::Died, F::Kill, NodeRef::Agent(a)) => {
                m.set_status(a, Status::Lost);
                self.emit(event_kind::FAULT_EXECUTED, a, pid);
                self.emit(event_kind::AGENT_LOST, a, pid);
                self.stage = Stage::Done;
            }
            (Stage::Died, F::Kill, NodeRef::Estimator) => {
                m.estimator_live = false;
                self.emit(event_kind::FAULT_EXECUTED, est, pid);
                self.emit(event_kind::ESTIMATOR_LOST, est, pid);
                self.stage = Stage::Done;
            }
            (Stage::Died, F::Kill, NodeRef::Recorder) => {
                m.recorder_live = false;
                m.recorder_lost = true;
                self.queue
                    .push_back(recorder_lost_log(&format!("pid {pid}, killed as planned"), k));
                self.emit(event_kind::FAULT_EXECUTED, rec, pid);
                self.emit(event_kind::RECORDER_LOST, rec, pid);
                self.stage = Stage::Done;
            }

            (Stage::Requested, F::Restart, NodeRef::Agent(a)) => {
                if ok {
                    self.emit(event_kind::FAULT_EXECUTED, a, 0);
                    self.then(
                        Stage::Heard,
                        Action::AwaitHello {
                            agent: a,
                            not_pid: self.pid,
                        },
                    );
                } else {
                    self.queue.push_back(Action::Log(format!(
                        "restart of agent:{a} needs the launcher (`standoff run`); none is listening"
                    )));
                    self.fail(a, 2);
                }
            }

            (Stage::Heard, F::Continue, NodeRef::Agent(a)) => {
                if ok {
                    m.set_status(a, Status::Alive);
                    self.emit(event_kind::AGENT_JOINED, a, 0);
                } else {
                    m.set_status(a, Status::Unresponsive);
                }
                self.stage = Stage::Done;
            }
            (Stage::Heard, F::Restart, NodeRef::Agent(a)) => {
                if ok {
                    m.set_status(a, Status::Alive);
                    let new = m.agent_pid(a as usize).unwrap_or(0);
                    self.emit(event_kind::AGENT_JOINED, a, new);
                    self.stage = Stage::Done;
                } else {
                    self.queue
                        .push_back(Action::Log(format!("restarted agent:{a} did not announce itself")));
                    self.fail(a, 3);
                }
            }
            // Every other combination has no further stage.
            _ => self.stage = Stage::Done,
        }
    }

    /// The estimator was (or could not be) stopped or continued: a stopped one is not waited
    /// for; a continued one catches up by itself.
    fn advance_estimator_signal(&mut self, m: &mut Membership, ok: bool) {
        m.estimator_live = ok && self.f.action == FaultAction::Continue;
        self.queue.push_back(Action::ForgetEstimatorProgress);
        let kind = if ok {
            event_kind::FAULT_EXECUTED
        } else {
            event_kind::FAULT_FAILED
        };
        self.emit(kind, msg::ESTIMATOR_ID, 0);
        self.stage = Stage::Done;
    }
}

#[cfg(test)]
mod tests;
