//! A role's start-up, written once for every role (agent, estimator, recorder): fetch the run's
//! scenario from the world, then announce itself with a [`Hello`] until the world takes it in.
//!
//! Invariants: every wait is on the role's own [`Inbox`] (no spinning, no sleep-polling), and
//! ends at the caller's limit or on SIGINT/SIGTERM; the scenario is read from the world's
//! history (a role started late still gets it); a hello says which step the sender runs
//! ([`StepKind`]), so the world can refuse to mix a floor with a swarm.
//!
//! When to say it is [`HelloCadence`]: at once when a role starts asking to be taken in, then
//! every [`HELLO_EVERY`] while it asks, however often ticks wake it meanwhile.
//!
//! Deliberately not here: whether a role asks (each role's loop knows when it is not yet
//! taken in) and what to connect before it (the recorder connects its subscribers first).

use std::time::{Duration, Instant};

use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::*;

use crate::msg::{self, Hello, StepKind};
use crate::scenario::{BlobError, Scenario};
use crate::service::{Inbox, Ipc, Qos, RunId, ServiceError, Wake, Waker, names};
use crate::topic;

/// Errors of a role's start-up.
#[derive(Debug, thiserror::Error)]
pub enum StartupError {
    /// iceoryx2 refused a service or port.
    #[error(transparent)]
    Service(#[from] ServiceError),
    /// The world's scenario blob is unreadable.
    #[error("the scenario the world published: {0}")]
    Scenario(#[from] BlobError),
}

/// The run's scenario and the node that published it.
#[derive(Debug)]
pub struct Fetched {
    /// The scenario.
    pub scenario: Scenario,
    /// The world's iceoryx2 node id: the one node whose ticks, observations and relays a role
    /// takes (`sample.header().node_id()`); anybody else's are not the world's.
    pub world: u128,
}

/// Reads the run's scenario from the world (which publishes it with history 1), waiting on
/// `inbox` up to `wait`. `None` when no world published one in time, or SIGINT/SIGTERM came.
/// A scenario is taken only from the run's live node named `world` (the role node one process
/// keeps, `service::create_role_node`); one from any other node is refused and logged.
///
/// # Errors
/// [`StartupError`] when the scenario service cannot be opened or the world's blob is unreadable.
pub fn fetch_scenario(
    node: &Node<Ipc>,
    run: &RunId,
    inbox: &Inbox,
    wait: Duration,
) -> Result<Option<Fetched>, StartupError> {
    // The swarm's size is in the scenario: open with the largest QoS, which the world's
    // service (created with the same function) grants.
    let boot = Qos::for_swarm(msg::MAX_AGENTS);
    let sub = topic::SCENARIO.subscriber_with_history(node, run, &boot, 1)?;
    let t0 = Instant::now();
    loop {
        if let Ok(Some(s)) = sub.receive() {
            let from = s.header().node_id().value();
            let nodes = crate::service::alive_nodes(run)?;
            match nodes.iter().find(|o| o.id == from) {
                Some(o) if o.name == "world" => {
                    return Ok(Some(Fetched {
                        scenario: Scenario::from_blob(s.payload())?,
                        world: from,
                    }));
                }
                o => crate::elog!(
                    "run {run}: ignoring a scenario from {}: not the world's",
                    o.map_or_else(|| "a node that is gone".to_owned(), ToString::to_string)
                ),
            }
        }
        if t0.elapsed() > wait {
            return Ok(None);
        }
        // The world wakes nobody when it publishes the scenario: 100 ms slices bound the delay.
        if inbox.wait(Duration::from_millis(100)) == Wake::Terminate {
            return Ok(None);
        }
    }
}

/// How often a role that is not taken in says hello again (a hello can be lost, and a world
/// that starts later needs one).
pub const HELLO_EVERY: Duration = Duration::from_millis(100);

/// When a role that asks to be taken in says hello: at once when it starts asking, then every
/// [`HELLO_EVERY`] until it is taken in, by the wall clock and not by silence. A lockstep world
/// ticks on without an excluded agent and wakes it every step, so a hello said only after a
/// silent wait never went out, and an agent that asked to rejoin stayed out to the end of the
/// run. Pure: the shell passes the clock in.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct HelloCadence {
    /// When the last hello of the current request went out; `None` when not asking.
    last: Option<Instant>,
}

impl HelloCadence {
    /// Not asking yet: the first [`HelloCadence::due`] that asks says hello at once.
    pub fn new() -> Self {
        Self::default()
    }

    /// Whether to say hello now, at `now`, for a role that `asking` (is not taken in). A role
    /// taken in forgets its request, so that the next one is said at once.
    pub fn due(&mut self, asking: bool, now: Instant) -> bool {
        if !asking {
            self.last = None;
            return false;
        }
        let due = self
            .last
            .is_none_or(|t| now.saturating_duration_since(t) >= HELLO_EVERY);
        if due {
            self.last = Some(now);
        }
        due
    }

    /// How long a role that asks may wait before its next hello is due (zero if it is due;
    /// [`HELLO_EVERY`] when not asking).
    pub fn wait(&self, now: Instant) -> Duration {
        self.last.map_or(HELLO_EVERY, |t| {
            HELLO_EVERY.saturating_sub(now.saturating_duration_since(t))
        })
    }
}

/// A role's announcement to the world: its hello publisher, the world's wake-up, and what it
/// says about itself.
pub struct Greeter {
    hello: Publisher<Ipc, Hello, ()>,
    world: Waker,
    role: u32,
    sender: u32,
    flags: u32,
}

impl Greeter {
    /// Opens the hello service (with the run's `qos`) and the world's wake-up for role `role`
    /// ([`msg::role`]) with sender id `sender`, running `step`.
    ///
    /// # Errors
    /// [`StartupError`] when a service or port cannot be opened.
    pub fn open(
        node: &Node<Ipc>,
        run: &RunId,
        qos: &Qos,
        role: u32,
        sender: u32,
        step: StepKind,
    ) -> Result<Self, StartupError> {
        let hello = topic::HELLO.publisher(node, run, qos)?;
        // Event services are opened with the largest QoS by every role (`Qos::for_swarm`).
        let boot = Qos::for_swarm(msg::MAX_AGENTS);
        let world = Waker::new(node, run, names::EV_WORLD, boot.slots, &boot)?;
        Ok(Self {
            hello,
            world,
            role,
            sender,
            flags: step.hello_flags(),
        })
    }

    /// The hello this greeter sends; `last_step` is the newest step the sender processed
    /// (`None`: none, as a fresh process).
    pub fn hello(&self, last_step: Option<u64>) -> Hello {
        Hello {
            role: self.role,
            sender: self.sender,
            pid: std::process::id(),
            flags: self.flags,
            last_step: last_step.unwrap_or(u64::MAX),
        }
    }

    /// Says hello and wakes the world. A failed send is not fatal: the role says hello again
    /// until it is taken in.
    pub fn say(&self, last_step: Option<u64>) {
        let _ = self.hello.send_copy(self.hello(last_step));
        self.world.wake();
    }

    /// The world's wake-up, for the role's other answers.
    pub fn world(&self) -> &Waker {
        &self.world
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A request is said at once, again every `HELLO_EVERY` however often the role wakes in
    /// between, and forgotten once taken in (the next exclusion is said at once again).
    #[test]
    fn a_hello_goes_out_at_once_and_then_by_the_clock() {
        let t0 = Instant::now();
        let ms = |m: u64| t0 + Duration::from_millis(m);
        let mut c = HelloCadence::new();
        assert!(!c.due(false, t0), "taken in: no hello");
        assert!(c.due(true, t0), "the first request at once");
        // Woken every millisecond by ticks (a lockstep world going on without it).
        let said: Vec<u64> = (1..=350).filter(|&m| c.due(true, ms(m))).collect();
        assert_eq!(said, [100, 200, 300]);
        assert_eq!(c.wait(ms(320)), Duration::from_millis(80));
        assert_eq!(c.wait(ms(400)), Duration::ZERO);
        assert!(!c.due(false, ms(360)), "taken in");
        assert_eq!(c.wait(ms(360)), HELLO_EVERY);
        assert!(c.due(true, ms(361)), "excluded again: said at once");
        // A clock that steps back (another thread's Instant) never makes it spin.
        assert!(!c.due(true, ms(300)));
    }
    use crate::scenario::{embedded, load};
    use crate::service::create_node;

    /// A scenario from a node that is not the run's world is refused: a role waits on for the
    /// world's (here: none comes, so it gives up).
    #[test]
    fn a_scenario_from_another_node_than_the_world_is_refused() {
        let run = RunId::new(&format!("t{}forged", std::process::id())).expect("run id");
        let blob = load(embedded("paper").expect("paper")).expect("valid").to_blob();
        let boot = Qos::for_swarm(msg::MAX_AGENTS);
        let rogue = create_node(&run, "rogue").expect("node");
        let publisher = topic::SCENARIO
            .publisher(&rogue, &run, &boot, blob.len())
            .expect("scenario publisher");
        let node = create_node(&run, "agent-0").expect("node");
        let inbox = Inbox::new(&node, &run, names::EV_SWARM, boot.slots, &boot).expect("inbox");
        let sample = publisher.loan_slice_uninit(blob.len()).expect("loan");
        sample.write_from_slice(&blob).send().expect("send");
        let got = fetch_scenario(&node, &run, &inbox, Duration::from_millis(300)).expect("fetch");
        assert!(got.is_none(), "a forged scenario was taken");
        drop((publisher, inbox, node, rogue));
        crate::service::remove_run_leftovers(&run).expect("cleanup");
    }

    /// The scenario published with history reaches a role that starts later (the world's side
    /// connects it, as the world does while it waits for hellos), and its hello says who it is
    /// and what it runs.
    #[test]
    fn a_late_role_fetches_the_scenario_and_says_hello() {
        let run = RunId::new(&format!("t{}startup", std::process::id())).expect("run id");
        let s = load(embedded("paper").expect("paper")).expect("valid");
        let boot = Qos::for_swarm(msg::MAX_AGENTS);
        let (published, done) = (std::sync::mpsc::channel(), std::sync::mpsc::channel::<()>());
        let world = {
            let (run, blob) = (run.clone(), s.to_blob());
            std::thread::spawn(move || {
                let node = create_node(&run, "world").expect("node");
                let publisher = topic::SCENARIO
                    .publisher(&node, &run, &boot, blob.len())
                    .expect("scenario publisher");
                let sample = publisher.loan_slice_uninit(blob.len()).expect("loan");
                sample.write_from_slice(&blob).send().expect("send");
                published.0.send(node.id().value()).expect("main thread");
                while done.1.recv_timeout(Duration::from_millis(10)).is_err() {
                    let _ = iceoryx2::port::update_connections::UpdateConnections::update_connections(&publisher);
                }
            })
        };
        let world_id = published.1.recv().expect("world thread");
        let qos = Qos::for_swarm(s.agents.len());
        let node = create_node(&run, "agent-1").expect("node");
        let hellos = topic::HELLO.subscriber(&node, &run, &qos).expect("hello subscriber");
        let inbox = Inbox::new(&node, &run, names::EV_SWARM, boot.slots, &boot).expect("inbox");
        let got = fetch_scenario(&node, &run, &inbox, Duration::from_secs(10)).expect("fetch");
        done.0.send(()).expect("world thread");
        world.join().expect("world thread");
        let got = got.expect("fetched");
        assert_eq!((got.scenario, got.world), (s, world_id));
        let g = Greeter::open(&node, &run, &qos, msg::role::AGENT, 1, StepKind::Null).expect("greeter");
        g.say(Some(41));
        let h = *hellos.receive().expect("receive").expect("a hello");
        assert_eq!(
            (h.role, h.sender, h.pid, h.last_step),
            (msg::role::AGENT, 1, std::process::id(), 41)
        );
        assert_eq!(StepKind::of_hello(&h), StepKind::Null);
        assert_eq!(g.hello(None).last_step, u64::MAX);
        drop((g, hellos, inbox, node));
        assert!(crate::service::remove_run_leftovers(&run).expect("cleanup"));
        assert_eq!(crate::service::shm_entries(&run), Vec::<String>::new());
    }
}
