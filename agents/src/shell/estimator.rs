//! The estimator's loop: the agents' filter without a body, around any [`EstimatorStep`];
//! publishes the swarm's track.

use iceoryx2::port::update_connections::UpdateConnections;
use standoff_protocol::exit::Exit;
use standoff_protocol::msg::{self, tick_kind};
use standoff_protocol::scenario::Scenario;
use standoff_protocol::service::{Qos, RunId, Waker, names};
use standoff_protocol::topic;

use super::ShellError;
use super::common::Common;
use crate::inbox::Reject;
use crate::step::EstimatorStep;

/// Runs the estimator with the step `S` until the world stops.
pub(super) fn run<S: EstimatorStep>(mut c: Common, s: &Scenario, run: &RunId) -> Result<Exit, ShellError> {
    let mut step = S::build(s)?;
    let qos = Qos::for_swarm(s.agents.len());
    let track_pub = topic::TRACK.publisher(&c.node, run, &qos)?;
    let boot = Qos::for_swarm(msg::MAX_AGENTS);
    let wake_flow = Waker::new(&c.node, run, names::EV_FLOW, boot.slots, &boot)?;
    c.greeter.say(None);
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
            match t.kind {
                tick_kind::STOP => return Ok(Exit::Ok),
                tick_kind::MEASURE => {
                    let with_tracks = step.wants_peer_tracks(k);
                    c.drain_states(k, with_tracks, |p| step.observe_peer(p));
                    let rej = &mut c.rej;
                    if let Err(e) = step.predict(k, |sender| rej.reject(sender, "state track", Reject::NotPsd)) {
                        c.note(format_args!("estimator: step {k}: {e}"));
                    }
                }
                tick_kind::FUSE => {
                    let missed = c.take_contributions(k, t.contributor_mask, None, step.wants_raw());
                    match step.track(&c.fuse_input(t, missed)) {
                        Ok(track) => {
                            let _ = track_pub.send_copy(track);
                            // The world keeps the estimator within a few steps: tell it on the
                            // flow channel (it listens there only while it waits for us). The
                            // recorder reads the tracks when the world wakes it.
                            wake_flow.wake();
                        }
                        Err(e) => c.note(format_args!("estimator: step {k}: {e}")),
                    }
                }
                _ => {}
            }
        }
        c.recycle(batch);
    }
}
