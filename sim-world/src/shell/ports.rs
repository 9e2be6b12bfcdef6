//! The world's iceoryx2 ports, opened once at start (the same for the full and the null step:
//! a floor measures the swarm's services, sizes and limits by construction).

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use standoff_protocol::msg::{
    self, Hello, Info, Obs, Progress, State, SupervisorRequest, TelemetryRow, Tick, Track, WorldEvent,
};
use standoff_protocol::scenario::Scenario;
use standoff_protocol::service::{Inbox, Ipc, Qos, RunId, Waker, names, open_pubsub, open_pubsub_slice, spec};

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
        let scen_svc = open_pubsub_slice::<u8>(node, run, names::SCENARIO, spec::scenario(&boot), &boot)?;
        let blob = scenario.to_blob();
        let scen_pub = scen_svc
            .publisher_builder()
            .initial_max_slice_len(blob.len())
            .create()
            .map_err(port("scenario publisher"))?;
        let inbox = Inbox::new(node, run, names::EV_WORLD, boot.slots, &boot)?;
        let wake_swarm = Waker::new(node, run, names::EV_SWARM, boot.slots, &boot)?;
        let tick_svc = open_pubsub::<Tick>(node, run, names::TICK, spec::tick(&qos), &qos)?;
        let mut obs = Vec::with_capacity(n);
        for i in 0..n as u32 {
            let svc = open_pubsub::<Obs>(node, run, &names::obs(i), spec::obs(&qos), &qos)?;
            obs.push(svc.publisher_builder().create().map_err(port("obs publisher"))?);
        }
        let info_svc = open_pubsub::<Info>(node, run, names::INFO, spec::info(&qos), &qos)?;
        let state_svc = open_pubsub::<State>(node, run, names::STATE, spec::state(&qos), &qos)?;
        let info_relay_svc = open_pubsub_slice::<Info>(node, run, names::INFO_RELAY, spec::relay(&qos), &qos)?;
        let state_relay_svc = open_pubsub_slice::<State>(node, run, names::STATE_RELAY, spec::relay(&qos), &qos)?;
        let hello_svc = open_pubsub::<Hello>(node, run, names::HELLO, spec::hello(&qos), &qos)?;
        let tele_svc = open_pubsub_slice::<TelemetryRow>(node, run, names::TELEMETRY, spec::telemetry(&qos), &qos)?;
        let ev_svc = open_pubsub::<WorldEvent>(node, run, names::EVENTS, spec::events(&qos), &qos)?;
        let sup_svc = open_pubsub::<SupervisorRequest>(node, run, names::SUPERVISOR, spec::supervisor(&qos), &qos)?;
        let prog_svc = open_pubsub::<Progress>(node, run, names::PROGRESS, spec::progress(&qos), &qos)?;
        let track_svc = open_pubsub::<Track>(node, run, names::TRACK, spec::track(&qos), &qos)?;
        let p = Ports {
            scenario: scen_pub,
            tick: tick_svc.publisher_builder().create().map_err(port("tick publisher"))?,
            obs,
            info: info_svc
                .subscriber_builder()
                .create()
                .map_err(port("info subscriber"))?,
            state: state_svc
                .subscriber_builder()
                .create()
                .map_err(port("state subscriber"))?,
            info_relay: info_relay_svc
                .publisher_builder()
                .initial_max_slice_len(qos.relay_capacity())
                .create()
                .map_err(port("info relay publisher"))?,
            state_relay: state_relay_svc
                .publisher_builder()
                .initial_max_slice_len(qos.relay_capacity())
                .create()
                .map_err(port("state relay publisher"))?,
            hello: hello_svc
                .subscriber_builder()
                .create()
                .map_err(port("hello subscriber"))?,
            telemetry: tele_svc
                .publisher_builder()
                .initial_max_slice_len(n)
                .create()
                .map_err(port("telemetry publisher"))?,
            events: ev_svc.publisher_builder().create().map_err(port("events publisher"))?,
            supervisor: sup_svc
                .publisher_builder()
                .create()
                .map_err(port("supervisor publisher"))?,
            progress: prog_svc
                .subscriber_builder()
                .create()
                .map_err(port("progress subscriber"))?,
            track: track_svc
                .subscriber_builder()
                .create()
                .map_err(port("track subscriber"))?,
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
