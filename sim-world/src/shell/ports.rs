//! The world's iceoryx2 ports, opened once at start (the same for the full and the null step:
//! a floor measures the swarm's services, sizes and limits by construction).

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use standoff_protocol::msg::{
    self, Hello, Info, Obs, Progress, State, SupervisorRequest, TelemetryRow, Tick, Track, WorldEvent,
};
use standoff_protocol::scenario::Scenario;
use standoff_protocol::service::{Inbox, Ipc, Qos, RunId, Waker, names};
use standoff_protocol::topic;

use super::WorldError;

pub(super) fn port<E: std::fmt::Debug>(what: &'static str) -> impl Fn(E) -> WorldError {
    move |e| WorldError::Port {
        what,
        reason: format!("{e:?}"),
    }
}

pub(super) struct Ports {
    pub scenario: Publisher<Ipc, [u8], ()>,
    pub tick: Publisher<Ipc, Tick, ()>,
    pub obs: Vec<Publisher<Ipc, Obs, ()>>,
    pub info: Subscriber<Ipc, Info, ()>,
    pub state: Subscriber<Ipc, State, ()>,
    pub info_relay: Publisher<Ipc, [Info], ()>,
    pub state_relay: Publisher<Ipc, [State], ()>,
    pub hello: Subscriber<Ipc, Hello, ()>,
    pub telemetry: Publisher<Ipc, [TelemetryRow], ()>,
    pub events: Publisher<Ipc, WorldEvent, ()>,
    pub supervisor: Publisher<Ipc, SupervisorRequest, ()>,
    pub progress: Subscriber<Ipc, Progress, ()>,
    pub track: Subscriber<Ipc, Track, ()>,
    pub wake_swarm: Waker,
    pub wake_recorder: Waker,
    pub wake_launcher: Waker,
    pub inbox: Inbox,
    /// Recorder progress and estimator tracks wake this one, which the world waits on only in
    /// flow control: they never interrupt a barrier.
    pub flow: Inbox,
}

impl Ports {
    /// Opens every port of the world of `scenario` under `run`, publishes the scenario and
    /// wakes whoever already waits for it.
    pub fn open(node: &Node<Ipc>, run: &RunId, scenario: &Scenario) -> Result<Self, WorldError> {
        let n = scenario.agents.len();
        let boot = Qos::for_swarm(msg::MAX_AGENTS);
        let qos = Qos::for_swarm(n);
        // The scenario goes out first (history 1) so that roles started by hand need only the run id.
        let blob = scenario.to_blob();
        let scenario_pub = topic::SCENARIO.publisher(node, run, &boot, blob.len())?;
        let inbox = Inbox::new(node, run, names::EV_WORLD, boot.slots, &boot)?;
        let wake_swarm = Waker::new(node, run, names::EV_SWARM, boot.slots, &boot)?;
        let tick = topic::TICK.publisher(node, run, &qos)?;
        let obs = (0..n as u32)
            .map(|i| topic::obs(i).publisher(node, run, &qos))
            .collect::<Result<Vec<_>, _>>()?;
        let p = Ports {
            scenario: scenario_pub,
            tick,
            obs,
            info: topic::INFO.subscriber(node, run, &qos)?,
            state: topic::STATE.subscriber(node, run, &qos)?,
            info_relay: topic::INFO_RELAY.publisher(node, run, &qos, qos.relay_capacity())?,
            state_relay: topic::STATE_RELAY.publisher(node, run, &qos, qos.relay_capacity())?,
            hello: topic::HELLO.subscriber(node, run, &qos)?,
            telemetry: topic::TELEMETRY.publisher(node, run, &qos, n)?,
            events: topic::EVENTS.publisher(node, run, &qos)?,
            supervisor: topic::SUPERVISOR.publisher(node, run, &qos)?,
            progress: topic::PROGRESS.subscriber(node, run, &qos)?,
            track: topic::TRACK.subscriber(node, run, &qos)?,
            wake_swarm,
            wake_recorder: Waker::new(node, run, names::EV_RECORDER, boot.slots, &boot)?,
            wake_launcher: Waker::new(node, run, names::EV_LAUNCHER, boot.slots, &boot)?,
            inbox,
            flow: Inbox::new(node, run, names::EV_FLOW, boot.slots, &boot)?,
        };
        p.scenario
            .loan_slice_uninit(blob.len())
            .map_err(port("scenario loan"))?
            .write_from_slice(&blob)
            .send()
            .map_err(port("scenario send"))?;
        p.wake_swarm.wake();
        Ok(p)
    }
}
