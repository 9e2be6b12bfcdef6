//! The lossy-link model of a planned `drop` fault.
//!
//! A `drop` fault on agent j loses a share of j's outgoing peer messages (information and state)
//! for a while. The loss is decided by the *receiver*, per (sender, receiver, step, channel), from
//! a ChaCha stream keyed by the scenario seed, so that
//! - every receiver loses an independent share, as on a real radio link;
//! - the decision is the same however the OS schedules the processes (determinism);
//! - the world's lockstep barrier still sees every message, so nobody waits for a message that
//!   will never come: the loss happens after delivery, in the receiver's shell.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use standoff_protocol::scenario::{FaultAction, NodeRef, Scenario};

/// Which kind of peer message a loss decision is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Channel {
    /// Measurement information.
    Info = 1,
    /// Command, phase and track.
    State = 2,
}

/// The drop windows of a scenario, precomputed per sender.
#[derive(Debug, Clone, Default)]
pub struct LinkModel {
    seed: u64,
    /// (sender, from step, to step exclusive, share)
    windows: Vec<(u32, u64, u64, f64)>,
}

impl LinkModel {
    /// Collects the scenario's `drop` faults.
    pub fn new(s: &Scenario) -> Self {
        let windows = s
            .faults
            .iter()
            .filter(|f| f.action == FaultAction::Drop)
            .filter_map(|f| match f.node {
                NodeRef::Agent(a) => {
                    let from = (f.at / s.ts).round() as u64;
                    let to = ((f.at + f.duration) / s.ts).round() as u64;
                    Some((a, from, to, f.share))
                }
                NodeRef::Estimator | NodeRef::Recorder => None,
            })
            .collect();
        Self { seed: s.seed, windows }
    }

    /// Whether the message of `sender` for `step` on `channel` is lost on its way to `receiver`.
    pub fn lost(&self, sender: u32, receiver: u32, step: u64, channel: Channel) -> bool {
        let share = self
            .windows
            .iter()
            .filter(|(a, from, to, _)| *a == sender && step >= *from && step < *to)
            .map(|w| w.3)
            .fold(0.0_f64, f64::max);
        if share <= 0.0 {
            return false;
        }
        // One short stream per decision: seeded by every coordinate, so decisions are
        // independent of how many were asked before (receivers ask in different orders).
        let mut key = [0u8; 32];
        key[0..8].copy_from_slice(&self.seed.to_le_bytes());
        key[8..12].copy_from_slice(&sender.to_le_bytes());
        key[12..16].copy_from_slice(&receiver.to_le_bytes());
        key[16..24].copy_from_slice(&step.to_le_bytes());
        key[24] = channel as u8;
        key[25] = 0x4c; // 'L': the link stream, distinct from every other stream of the run
        let mut rng = ChaCha8Rng::from_seed(key);
        rng.random::<f64>() < share
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use standoff_protocol::scenario::{embedded, load, parse_fault_spec};

    #[test]
    fn loses_about_the_share_and_only_inside_the_window() {
        let mut s = load(embedded("paper").unwrap()).unwrap();
        s.faults.push(parse_fault_spec("10:drop:agent:1:0.2:100").unwrap());
        let m = LinkModel::new(&s);
        assert!(!m.lost(1, 0, 5, Channel::Info));
        assert!(!m.lost(0, 1, 50, Channel::Info));
        let n = (10..110)
            .flat_map(|k| (2..40).map(move |r| (k, r)))
            .filter(|(k, r)| m.lost(1, *r, *k, Channel::Info))
            .count();
        let share = n as f64 / (100.0 * 38.0);
        assert!((share - 0.2).abs() < 0.03, "{share}");
        // Same question, same answer.
        assert_eq!(m.lost(1, 3, 42, Channel::State), m.lost(1, 3, 42, Channel::State));
    }
}
