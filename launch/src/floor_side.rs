//! The IPC floor's estimator and recorder: the swarm's two roles beside the agents, with their
//! message pattern and none of their work, so that the floor carries every message the swarm
//! carries (`scale::traffic` gives both modes the same counts).
//!
//! - `floor-estimator` listens where the estimator listens (the swarm's wake-up service, the
//!   tick stream, both relays), reads the state relay at MEASURE and the info relay at FUSE as
//!   a consumer does (counting, as the floor agents do), and answers each FUSE with a `Track`
//!   on the flow channel, which the floor world waits for within the estimator's window.
//! - `floor-recorder` listens where the recorder listens (its own wake-up service, telemetry,
//!   tracks, ticks), runs `SCHED_IDLE` as the recorder does, reads every telemetry slice and
//!   reports its progress on the flow channel; it formats and writes nothing.
//!
//! Deliberately not here: the filter, files, faults. Like the floor, a silent peer past the
//! deadline is an error, not a fault to survive.

use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use iceoryx2::port::update_connections::UpdateConnections;
use standoff_protocol::exit::Exit;
use standoff_protocol::msg::{self, Hello, Info, Progress, State, TelemetryRow, Tick, Track, role, tick_kind};
use standoff_protocol::service::{self, Inbox, Qos, RunId, Wake, Waker, names, open_pubsub, open_pubsub_slice, spec};

use crate::floor::{EXIT_DEADLINE, announce, check_agents, count_relayed, ipc};

/// `standoff floor-estimator` / `floor-recorder` (hidden).
#[derive(Debug, Clone, clap::Args)]
pub struct FloorSideArgs {
    /// Run id, shared with the floor world.
    #[arg(long)]
    pub run: String,
    /// Number of agents of the floor (fixes the services' QoS).
    #[arg(long)]
    pub agents: usize,
    /// How long to wait without a tick before giving up, ms.
    #[arg(long, default_value_t = 60_000)]
    pub wait_ms: u64,
}

/// Runs the floor's estimator until the floor world's STOP. Returns the process exit code.
///
/// # Errors
/// iceoryx2 failures.
pub fn floor_estimator(a: &FloorSideArgs) -> Result<i32> {
    check_agents(a.agents)?;
    let run = RunId::new(&a.run)?;
    let node = service::create_node(&run, "estimator")?;
    let boot = Qos::for_swarm(msg::MAX_AGENTS);
    let qos = Qos::for_swarm(a.agents);
    // The same ports as the estimator (`agents::shell::run_estimator`).
    let inbox = Inbox::new(&node, &run, names::EV_SWARM, boot.slots, &boot)?;
    let tick = open_pubsub::<Tick>(&node, &run, names::TICK, spec::tick(&qos), &qos)?
        .subscriber_builder()
        .buffer_size(service::TICKS_PER_ROLE)
        .create()
        .map_err(ipc("tick subscriber"))?;
    let infos = open_pubsub_slice::<Info>(&node, &run, names::INFO_RELAY, spec::relay(&qos), &qos)?
        .subscriber_builder()
        .create()
        .map_err(ipc("info relay subscriber"))?;
    let states = open_pubsub_slice::<State>(&node, &run, names::STATE_RELAY, spec::relay(&qos), &qos)?
        .subscriber_builder()
        .create()
        .map_err(ipc("state relay subscriber"))?;
    let hello_pub = open_pubsub::<Hello>(&node, &run, names::HELLO, spec::hello(&qos), &qos)?
        .publisher_builder()
        .create()
        .map_err(ipc("hello publisher"))?;
    let track = open_pubsub::<Track>(&node, &run, names::TRACK, spec::track(&qos), &qos)?
        .publisher_builder()
        .create()
        .map_err(ipc("track publisher"))?;
    let wake_world = Waker::new(&node, &run, names::EV_WORLD, boot.slots, &boot)?;
    let wake_flow = Waker::new(&node, &run, names::EV_FLOW, boot.slots, &boot)?;
    announce(&hello_pub, &wake_world, role::ESTIMATOR, msg::ESTIMATOR_ID);
    let idle = Duration::from_millis(a.wait_ms);
    let (mut started, mut last_tick) = (false, Instant::now());
    let mut ticks: Vec<Tick> = Vec::with_capacity(service::TICKS_PER_ROLE);
    loop {
        ticks.clear();
        while let Ok(Some(t)) = tick.receive() {
            ticks.push(*t);
        }
        if ticks.is_empty() {
            match inbox.wait(if started { idle } else { Duration::from_millis(100) }) {
                Wake::Terminate => return Ok(Exit::Interrupted.code()),
                Wake::Timeout | Wake::PeerDied if !started => {
                    announce(&hello_pub, &wake_world, role::ESTIMATOR, msg::ESTIMATOR_ID);
                }
                _ => {}
            }
            if last_tick.elapsed() > idle {
                eprintln!("floor estimator: no tick for {} ms; exiting", idle.as_millis());
                return Ok(EXIT_DEADLINE);
            }
            continue;
        }
        (started, last_tick) = (true, Instant::now());
        for t in &ticks {
            let k = t.step;
            match t.kind {
                tick_kind::STOP => return Ok(Exit::Ok.code()),
                tick_kind::MEASURE => {
                    count_relayed(&states, |m| m.step + 1 == k && m.phase.is_finite());
                }
                tick_kind::FUSE => {
                    let listed = |m: &Info| m.sender < 64 && t.contributor_mask & (1 << m.sender) != 0;
                    let fused = count_relayed(&infos, |m| m.step == k && listed(m));
                    let _ = track.send_copy(Track {
                        step: k,
                        sender: msg::ESTIMATOR_ID,
                        fused,
                        mean: [0.0; 4],
                        cov: [[0.0; 4]; 4],
                    });
                    wake_flow.wake();
                }
                _ => {}
            }
        }
    }
}

/// Runs the floor's recorder until the floor world's STOP (and one more read of what came
/// before it). Returns the process exit code.
///
/// # Errors
/// iceoryx2 failures, or the floor world silent past `--wait-ms`.
pub fn floor_recorder(a: &FloorSideArgs) -> Result<i32> {
    check_agents(a.agents)?;
    let run = RunId::new(&a.run)?;
    let node = service::create_node(&run, "recorder")?;
    let boot = Qos::for_swarm(msg::MAX_AGENTS);
    let qos = Qos::for_swarm(a.agents);
    // The same ports as the recorder (`recorder::run`), but events (the floor has none).
    let inbox = Inbox::new(&node, &run, names::EV_RECORDER, boot.slots, &boot)?;
    let tele = open_pubsub_slice::<TelemetryRow>(&node, &run, names::TELEMETRY, spec::telemetry(&qos), &qos)?
        .subscriber_builder()
        .buffer_size(qos.telemetry_buffer())
        .create()
        .map_err(ipc("telemetry subscriber"))?;
    let track = open_pubsub::<Track>(&node, &run, names::TRACK, spec::track(&qos), &qos)?
        .subscriber_builder()
        .buffer_size(qos.telemetry_buffer())
        .create()
        .map_err(ipc("track subscriber"))?;
    let tick = open_pubsub::<Tick>(&node, &run, names::TICK, spec::tick(&qos), &qos)?
        .subscriber_builder()
        .buffer_size(qos.tick_buffer())
        .create()
        .map_err(ipc("tick subscriber"))?;
    let progress = open_pubsub::<Progress>(&node, &run, names::PROGRESS, spec::progress(&qos), &qos)?
        .publisher_builder()
        .create()
        .map_err(ipc("progress publisher"))?;
    let hello_pub = open_pubsub::<Hello>(&node, &run, names::HELLO, spec::hello(&qos), &qos)?
        .publisher_builder()
        .create()
        .map_err(ipc("hello publisher"))?;
    let wake_world = Waker::new(&node, &run, names::EV_WORLD, boot.slots, &boot)?;
    let wake_flow = Waker::new(&node, &run, names::EV_FLOW, boot.slots, &boot)?;
    // As the recorder: our side connected before the hello, `SCHED_IDLE` from the first tick.
    let _ = tele.update_connections();
    let _ = track.update_connections();
    let _ = tick.update_connections();
    announce(&hello_pub, &wake_world, role::RECORDER, msg::RECORDER_ID);
    let idle = Duration::from_millis(a.wait_ms);
    let (mut started, mut last_heard) = (false, Instant::now());
    let mut stopping = false;
    loop {
        let wake = if stopping {
            Wake::Notified
        } else {
            inbox.wait(Duration::from_millis(if started { 500 } else { 100 }))
        };
        if wake == Wake::Terminate {
            return Ok(Exit::Interrupted.code());
        }
        let mut any = false;
        let mut done_step = None;
        while let Ok(Some(sample)) = tele.receive() {
            any = true;
            let batch: &[TelemetryRow] = sample.payload();
            done_step = batch.first().map(|r| r.step).or(done_step);
        }
        if let Some(step) = done_step {
            crate::recorder::report_progress(&progress, &wake_flow, step);
        }
        while let Ok(Some(_)) = track.receive() {
            any = true;
        }
        if stopping {
            wake_flow.wake();
            return Ok(Exit::Ok.code());
        }
        while let Ok(Some(t)) = tick.receive() {
            if !started {
                crate::sched::apply(crate::sched::Policy::Idle, "floor recorder");
            }
            (any, started) = (true, true);
            if t.kind == tick_kind::STOP {
                // What came before STOP is queued: one more round reads it.
                stopping = true;
                break;
            }
        }
        if any {
            last_heard = Instant::now();
        } else if !started {
            announce(&hello_pub, &wake_world, role::RECORDER, msg::RECORDER_ID);
        } else if last_heard.elapsed() > idle {
            bail!(
                "floor recorder: nothing from the floor world for {} ms",
                idle.as_millis()
            );
        }
    }
}
