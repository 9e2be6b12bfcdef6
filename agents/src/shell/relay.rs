//! Reading the world's relays: every relayed message in stable (step, sender) order, checked
//! by the inbox, and the contributions of one FUSE step gathered in sender order.
//!
//! Invariants: the hot path copies nothing when one sorted slice arrived and nothing waited
//! ([`drain_relay`]); a message for a later step is kept for its step only up to [`AHEAD`]
//! steps beyond the newest tick, so a forged far-future message cannot pile up; rejections are
//! counted by reason and logged a few times only, so a rogue peer cannot flood stderr.
//!
//! Deliberately not here: the checks themselves (`crate::inbox`), the loss model
//! (`crate::link`, applied by the caller), waiting.

use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use standoff_core::estimation::Contribution;
use standoff_core::nalgebra::Vector2;
use standoff_core::sensor::Measurement;
use standoff_protocol::msg::Info;
use standoff_protocol::service::Ipc;

use crate::inbox::{self, Accepted, Reject, RejectCounts};
use crate::link::{Channel, LinkModel};

/// How many steps beyond the newest tick a relayed message may be kept for later (the world
/// keeps the estimator within 3 steps); a message further ahead cannot be genuine.
pub(super) const AHEAD: u64 = 8;

/// Rejection counters and their rate-limited log.
pub(super) struct Rejections {
    /// The role's name in its log lines.
    label: String,
    pub(super) counts: RejectCounts,
    logged: u32,
}

impl Rejections {
    /// No rejection yet, for the role named `label` in its logs.
    pub(super) fn new(label: String) -> Self {
        Self {
            label,
            counts: RejectCounts::default(),
            logged: 0,
        }
    }

    /// Counts one rejection of `what` from `who`, and logs the first few.
    pub(super) fn reject(&mut self, who: u32, what: &str, r: Reject) {
        self.counts.add(r);
        // Log the first few of each process, then stay quiet: a rogue peer must not flood stderr.
        if self.logged < 20 {
            self.logged += 1;
            standoff_protocol::elog!("{}: rejected {what} from sender {who}: {}", self.label, r.name());
        }
    }
}

/// Reads a relay and hands every message to `one` in stable (step, sender) order.
///
/// `with_earlier` first puts what waited from earlier calls into `scratch` (they arrived first).
/// The usual case then costs no copy: nothing waited, and one relay slice, already sorted by
/// the world, arrived since the last call: its messages are handled in place, in shared
/// memory. Otherwise every message is copied after the earlier ones and the list is sorted
/// stably first.
pub(super) fn drain_relay<T: Copy + std::fmt::Debug + ZeroCopySend, K: Ord>(
    sub: &Subscriber<Ipc, [T], ()>,
    world: u128,
    scratch: &mut Vec<T>,
    key: impl Fn(&T) -> K,
    mut one: impl FnMut(&T),
    with_earlier: impl FnOnce(&mut Vec<T>),
) -> u64 {
    debug_assert!(scratch.is_empty());
    // Only the world relays: a slice any other node wrote on the service is dropped unread.
    let mut foreign = 0;
    let mut next = || loop {
        match sub.receive() {
            Ok(Some(b)) if b.header().node_id().value() != world => foreign += 1,
            Ok(b) => return b,
            Err(_) => return None,
        }
    };
    let first = next();
    let second = first.as_ref().and_then(|_| next());
    with_earlier(scratch);
    let fast =
        second.is_none() && scratch.is_empty() && first.as_ref().is_none_or(|b| b.payload().is_sorted_by_key(&key));
    if fast {
        if let Some(b) = &first {
            b.payload().iter().for_each(&mut one);
        }
        drop(first);
        return foreign;
    }
    for b in first.iter().chain(second.iter()) {
        scratch.extend_from_slice(b.payload());
    }
    drop((first, second));
    while let Some(b) = next() {
        scratch.extend_from_slice(b.payload());
    }
    if !scratch.is_sorted_by_key(&key) {
        scratch.sort_by_key(&key);
    }
    scratch.iter().for_each(&mut one);
    scratch.clear();
    foreign
}

/// One FUSE step's look at the relayed `Info`s.
pub(super) struct TakeInfo<'a> {
    pub(super) k: u64,
    pub(super) contributors: u64,
    pub(super) own: Option<(u32, Option<Accepted>)>,
    /// The own contribution, until its place in sender order comes.
    pub(super) own_waiting: Option<(u32, Accepted)>,
    pub(super) horizon: u64,
    pub(super) n: u32,
    pub(super) id: u32,
    /// The loss model to apply, or `None` when the caller applied it to the packet the
    /// information came in (latency 1: the `State` that carries it).
    pub(super) link: Option<&'a LinkModel>,
    pub(super) seen: u64,
    pub(super) contributions: &'a mut Vec<Contribution>,
    /// Filled only when the filter will read it ([`crate::step::Step::wants_raw`]).
    pub(super) raw: Option<&'a mut Vec<(Vector2<f64>, Measurement)>>,
    pub(super) pending: &'a mut Vec<Info>,
    pub(super) rej: &'a mut Rejections,
}

impl TakeInfo<'_> {
    /// Appends an accepted contribution. They come in sender order (the relay is sorted by
    /// (step, sender), duplicates are refused), so only the own one needs placing.
    fn push(&mut self, sender: u32, a: Accepted) {
        if let Some((me, own)) = self.own_waiting
            && me < sender
        {
            self.own_waiting = None;
            self.push(me, own);
        }
        self.contributions.push(a.contribution);
        if let Some(raw) = self.raw.as_deref_mut() {
            raw.push((a.origin, a.z));
        }
    }

    /// Appends the own contribution if no peer's came after it.
    pub(super) fn finish(&mut self) {
        if let Some((me, own)) = self.own_waiting.take() {
            self.push(me, own);
        }
    }

    /// Takes one relayed `Info` in (step, sender) order.
    pub(super) fn one(&mut self, m: &Info) {
        let k = self.k;
        if self.own.is_some_and(|(me, _)| m.sender == me && m.step == k) {
            return; // our own broadcast
        }
        if m.step > k {
            if m.step <= self.horizon {
                self.pending.push(*m);
            } else {
                self.rej.reject(m.sender, "info", Reject::Future);
            }
            return;
        }
        if m.step == k && m.sender < self.n && self.contributors & (1 << m.sender) == 0 {
            return; // the world did not list it (late): not fused by anyone
        }
        if m.sender < self.n
            && self
                .link
                .is_some_and(|l| l.lost(m.sender, self.id, m.step, Channel::Info))
        {
            return;
        }
        match inbox::accept_info(m, k, self.n, &mut self.seen) {
            Ok(Some(a)) => self.push(m.sender, a),
            Ok(None) => {}
            Err(r) => self.rej.reject(m.sender, "info", r),
        }
    }
}
