//! What a node keeps of its peers' latest states: the phase every agent steers by each step,
//! and the track a degraded node merges. The agent and the estimator keep the same book.
//!
//! Recording a peer writes 16 bytes (step and phase) and a bit; its track slot is touched only
//! when a track comes or goes, so a healthy node's step moves little memory: at N = 64 the
//! agents' step is bound by memory traffic, not arithmetic (`docs/performance.md`). Peers
//! actually heard from are a bit mask, so every walk visits those only, in id order.

use standoff_protocol::msg::MAX_AGENTS;

use crate::filter::PeerTrack;
use crate::inbox::{PeerState, PeerTrackWire};

// The masks are `u64` bit masks over agent ids.
const _: () = assert!(MAX_AGENTS <= 64);

/// The set bits of `mask`, lowest first: agent ids in increasing order.
pub(crate) fn ids(mut mask: u64) -> impl Iterator<Item = usize> {
    std::iter::from_fn(move || {
        (mask != 0).then(|| {
            let j = mask.trailing_zeros() as usize;
            mask &= mask - 1;
            j
        })
    })
}

#[derive(Debug, Clone, Copy)]
struct Slot {
    step: u64,
    phase: f64,
    /// Where the peer said it will be at `step + 1` (NaN when it did not say).
    next: [f64; 2],
}

/// A peer as the latency-1 phase law sees it ([`PeerBook::at_step`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PeerAt {
    /// Its position at the step (m), whose phase the receiver reads on its own ellipse.
    Position([f64; 2]),
    /// Only its latest phase (its state of the previous step did not come).
    Phase(f64),
}

/// The latest state of every peer, by sender id.
#[derive(Debug, Clone)]
pub struct PeerBook {
    slots: Vec<Option<Slot>>,
    /// The track that came with `slots[j]`, if it had one (and only then is bit `j` of
    /// `tracked` set).
    tracks: Vec<Option<PeerTrackWire>>,
    tracked: u64,
    /// Bit `j` set when peer `j` said its track is degraded.
    degraded: u64,
    /// Bit `j` set when `slots[j]` holds a state.
    known: u64,
}

impl Default for PeerBook {
    fn default() -> Self {
        Self::new()
    }
}

impl PeerBook {
    /// An empty book for up to [`MAX_AGENTS`] peers (allocated once).
    pub fn new() -> Self {
        Self {
            slots: vec![None; MAX_AGENTS],
            tracks: vec![None; MAX_AGENTS],
            tracked: 0,
            degraded: 0,
            known: 0,
        }
    }

    /// Records `s` unless the book holds a state of the same peer at least as new.
    pub fn observe(&mut self, s: PeerState) {
        let j = s.sender as usize;
        let Some(slot) = self.slots.get_mut(j) else {
            return;
        };
        if slot.is_some_and(|old| old.step >= s.step) {
            return;
        }
        *slot = Some(Slot {
            step: s.step,
            phase: s.phase,
            next: s.next.unwrap_or([f64::NAN; 2]),
        });
        let bit = 1u64 << j;
        if s.track.is_some() || self.tracked & bit != 0 {
            self.tracks[j] = s.track;
            self.tracked = (self.tracked & !bit) | if s.track.is_some() { bit } else { 0 };
        }
        self.degraded = (self.degraded & !bit) | if s.degraded { bit } else { 0 };
        self.known |= bit;
    }

    /// The latest phases of the peers in `mask`, in id order (non-finite ones left out).
    pub fn phases(&self, mask: u64) -> impl Iterator<Item = f64> + '_ {
        ids(self.known & mask)
            .filter_map(|j| self.slots[j].map(|s| s.phase))
            .filter(|a| a.is_finite())
    }

    /// The peers in `mask` as the phase law sees them at `step`, in id order: where each said it
    /// would be at `step` (from its state of `step - 1`), or else its latest phase.
    pub fn at_step(&self, mask: u64, step: u64) -> impl Iterator<Item = PeerAt> + '_ {
        ids(self.known & mask).filter_map(move |j| {
            let s = self.slots[j]?;
            if s.step + 1 == step && s.next[0].is_finite() {
                Some(PeerAt::Position(s.next))
            } else {
                s.phase.is_finite().then_some(PeerAt::Phase(s.phase))
            }
        })
    }

    /// Appends every peer track that is a valid covariance to `out`, in id order. A track that
    /// is not is dropped from the book (the state keeps its phase) and reported once to
    /// `refused` with its sender.
    pub fn tracks_into(&mut self, out: &mut Vec<PeerTrack>, mut refused: impl FnMut(u32)) {
        for j in ids(self.known & self.tracked) {
            let (Some(_), Some(t)) = (self.slots[j], self.tracks[j]) else {
                continue;
            };
            match t.gaussian() {
                Ok(track) => out.push(PeerTrack {
                    sender: j as u32,
                    step: t.step,
                    track,
                    degraded: self.degraded & (1 << j) != 0,
                }),
                Err(_) => {
                    self.tracks[j] = None;
                    self.tracked &= !(1 << j);
                    refused(j as u32);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(sender: u32, step: u64, phase: f64, track: Option<PeerTrackWire>) -> PeerState {
        PeerState {
            sender,
            step,
            phase,
            next: None,
            track,
            degraded: false,
        }
    }

    #[test]
    fn keeps_the_newest_state_and_its_track() {
        let good = PeerTrackWire {
            step: 5,
            mean: [0.0; 4],
            cov: [
                [1.0, 0.0, 0.0, 0.0],
                [0.0, 1.0, 0.0, 0.0],
                [0.0, 0.0, 1.0, 0.0],
                [0.0, 0.0, 0.0, 1.0],
            ],
        };
        let mut b = PeerBook::new();
        b.observe(state(3, 5, 1.0, Some(good)));
        b.observe(state(3, 4, 2.0, None)); // older: ignored
        b.observe(state(1, 5, 0.5, None));
        assert_eq!(b.phases(u64::MAX).collect::<Vec<_>>(), vec![0.5, 1.0]);
        assert_eq!(b.phases(1 << 3).collect::<Vec<_>>(), vec![1.0]);
        let mut out = Vec::new();
        b.tracks_into(&mut out, |_| panic!("a valid track refused"));
        assert_eq!(out.iter().map(|t| (t.sender, t.step)).collect::<Vec<_>>(), vec![(3, 5)]);
        // A newer state without a track clears the old one.
        b.observe(state(3, 6, 1.5, None));
        out.clear();
        b.tracks_into(&mut out, |_| panic!("no track to refuse"));
        assert!(out.is_empty());
    }

    /// With latency 1 the phase law reads where a peer said it would be at the step, and falls
    /// back on its latest phase when that state is not the step's predecessor.
    #[test]
    fn peers_at_a_step_are_their_announced_positions() {
        let mut b = PeerBook::new();
        b.observe(PeerState {
            next: Some([10.0, 20.0]),
            ..state(1, 6, 0.5, None)
        });
        b.observe(PeerState {
            next: Some([30.0, 40.0]),
            ..state(2, 4, 1.5, None)
        });
        b.observe(state(3, 6, 2.5, None));
        let at: Vec<PeerAt> = b.at_step(u64::MAX, 7).collect();
        assert_eq!(
            at,
            vec![PeerAt::Position([10.0, 20.0]), PeerAt::Phase(1.5), PeerAt::Phase(2.5)]
        );
        assert_eq!(
            b.at_step(1 << 2, 5).collect::<Vec<_>>(),
            vec![PeerAt::Position([30.0, 40.0])]
        );
    }

    #[test]
    fn refuses_an_invalid_track_once() {
        let bad = PeerTrackWire {
            step: 1,
            mean: [0.0; 4],
            cov: [
                [-1.0, 0.0, 0.0, 0.0],
                [0.0, 1.0, 0.0, 0.0],
                [0.0, 0.0, 1.0, 0.0],
                [0.0, 0.0, 0.0, 1.0],
            ],
        };
        let mut b = PeerBook::new();
        b.observe(state(2, 1, 0.3, Some(bad)));
        let (mut out, mut refused) = (Vec::new(), Vec::new());
        b.tracks_into(&mut out, |s| refused.push(s));
        b.tracks_into(&mut out, |s| refused.push(s));
        assert!(out.is_empty());
        assert_eq!(refused, vec![2]);
        // The phase stays.
        assert_eq!(b.phases(u64::MAX).collect::<Vec<_>>(), vec![0.3]);
    }
}
