//! The estimator's loop: the agents' filter without a body, around any [`EstimatorStep`];
//! publishes the swarm's track: the team track, with latency 1 one step after its step.

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::update_connections::UpdateConnections;
use standoff_protocol::exit::Exit;
use standoff_protocol::msg::{self, Tick, Track, tick_kind};
use standoff_protocol::scenario::Scenario;
use standoff_protocol::service::{Ipc, Qos, RunId, Waker, names};
use standoff_protocol::topic;

use super::ShellError;
use super::common::Common;
use crate::inbox::Reject;
use crate::step::{EstimatorStep, FuseInput};

/// Runs the estimator with the step `S` until the world stops.
pub(super) fn run<S: EstimatorStep>(mut c: Common, s: &Scenario, run: &RunId) -> Result<Exit, ShellError> {
    let mut step = S::build(s)?;
    let qos = Qos::for_swarm(s.agents.len());
    let track_pub = topic::TRACK.publisher(&c.node, run, &qos)?;
    let boot = Qos::for_swarm(msg::MAX_AGENTS);
    let wake_flow = Waker::new(&c.node, run, names::EV_FLOW, boot.slots, &boot)?;
    let mut greeted = false;
    loop {
        let hello = (!greeted).then_some(None);
        let batch = match c.next_batch(hello, &mut || false) {
            Ok(b) => b,
            Err(exit) => return Ok(exit),
        };
        if !greeted {
            // The first tick comes after every role's hello, so every subscriber of the tracks
            // (world, recorder) exists: connect to them before the first track goes out. A
            // recorder that was starved while it started may not have connected its side yet,
            // and iceoryx2 drops the samples sent before a connection exists (the first tracks
            // were missing from track.csv on a loaded machine).
            let _ = track_pub.update_connections();
        }
        greeted = true;
        for t in &batch {
            let k = t.step;
            match (t.kind, s.comms.latency) {
                (tick_kind::STOP, _) => return Ok(Exit::Ok),
                (tick_kind::MEASURE, 0) => predict(&mut c, &mut step, k, k),
                (tick_kind::FUSE, 0) => {
                    let missed = c.take_contributions(k, t.contributor_mask, None, step.wants_raw());
                    publish(&mut c, &mut step, t, k, missed, &track_pub, &wake_flow);
                }
                // Latency 1: STEP k brings the team's information of k - 1 in the peers' states
                // (none at k = 0); after the last step a FUSE tick brings the last step's.
                (tick_kind::STEP, _) | (tick_kind::FUSE, 1..) => {
                    let prev = match t.kind {
                        tick_kind::FUSE => k,
                        _ => match k.checked_sub(1) {
                            Some(prev) => prev,
                            None => continue,
                        },
                    };
                    let (with_raw, with_tracks) = (step.wants_raw(), step.wants_peer_tracks(prev));
                    let missed = c.take_step(prev, t.contributor_mask, None, with_raw, with_tracks, |p| {
                        step.observe_peer(p)
                    });
                    let rej = &mut c.rej;
                    if let Err(e) = step.predict(prev, |sender| rej.reject(sender, "state track", Reject::NotPsd)) {
                        c.note(format_args!("estimator: step {prev}: {e}"));
                    }
                    publish(&mut c, &mut step, t, prev, missed, &track_pub, &wake_flow);
                }
                _ => {}
            }
        }
        c.recycle(batch);
    }
}

/// Reads the peers' states of steps before `before` and predicts the track to `to`, merging
/// their tracks when degraded.
fn predict<S: EstimatorStep>(c: &mut Common, step: &mut S, before: u64, to: u64) {
    let with_tracks = step.wants_peer_tracks(to);
    c.drain_states(before, with_tracks, |p| step.observe_peer(p));
    let rej = &mut c.rej;
    if let Err(e) = step.predict(to, |sender| rej.reject(sender, "state track", Reject::NotPsd)) {
        c.note(format_args!("estimator: step {to}: {e}"));
    }
}

/// Fuses the contributions of step `k` gathered for the tick `t` (`missed`: one listed is not
/// here) and publishes the track of `k`.
fn publish<S: EstimatorStep>(
    c: &mut Common,
    step: &mut S,
    t: &Tick,
    k: u64,
    missed: bool,
    track_pub: &Publisher<Ipc, Track, ()>,
    wake_flow: &Waker,
) {
    let input = FuseInput {
        step: k,
        ..c.fuse_input(t, missed)
    };
    match step.track(&input) {
        Ok(track) => {
            let _ = track_pub.send_copy(track);
            // The world keeps the estimator within a few steps: tell it on the flow channel (it
            // listens there only while it waits for us). The recorder reads the tracks when
            // the world wakes it.
            wake_flow.wake();
        }
        Err(e) => c.note(format_args!("estimator: step {k}: {e}")),
    }
}
