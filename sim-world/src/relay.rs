//! What the world relays of one kind of peer message in one half-step (the simulated radio).
//!
//! The world reads every agent's uplink and republishes what it received as one slice. It takes
//! only each agent's own messages (`crate::owners`: forgeries never get here) and does not judge
//! their content (the receivers validate), but it must not let a faulty agent crowd a genuine
//! answer out of a bounded slice: the first message of each scenario agent for the current step
//! has a reserved place ("primary"), everything else (late or duplicated) shares a fixed number
//! of extra places and is dropped and counted beyond them.
//!
//! Invariant: the relayed slice is sorted by (step, sender), stably, so its content never depends
//! on how the messages of different senders interleaved on the way in.

/// Collects the messages of one kind for the next relay.
#[derive(Debug, Clone)]
pub struct RelayBuffer<T> {
    n_agents: usize,
    primary: Vec<T>,
    primary_seen: u64,
    extra: Vec<T>,
    extra_capacity: usize,
    out: Vec<T>,
    dropped: u64,
}

/// What [`RelayBuffer::push`] did with a message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kept {
    /// The first message of a scenario agent for the current step.
    Primary,
    /// Anything else, while extra places are left.
    Extra,
    /// Dropped: no extra place left.
    Dropped,
}

impl<T: Copy> RelayBuffer<T> {
    /// A buffer for a swarm of `n_agents` (at most 64) with `extra_capacity` places for
    /// everything that is not a first answer; it never allocates after this.
    pub fn new(n_agents: usize, extra_capacity: usize) -> Self {
        Self {
            n_agents,
            primary: Vec::with_capacity(n_agents),
            primary_seen: 0,
            extra: Vec::with_capacity(extra_capacity),
            extra_capacity,
            out: Vec::with_capacity(n_agents + extra_capacity),
            dropped: 0,
        }
    }

    /// Most messages one relay can carry.
    pub fn capacity(&self) -> usize {
        self.n_agents + self.extra_capacity
    }

    /// Takes `m`, which says it is from `sender` for `step`, while the world collects step
    /// `current`.
    pub fn push(&mut self, m: T, step: u64, sender: u32, current: u64) -> Kept {
        let agent = sender as usize;
        if step == current && agent < self.n_agents && self.primary_seen & (1 << agent) == 0 {
            self.primary_seen |= 1 << agent;
            self.primary.push(m);
            Kept::Primary
        } else if self.extra.len() < self.extra_capacity {
            self.extra.push(m);
            Kept::Extra
        } else {
            self.dropped += 1;
            Kept::Dropped
        }
    }

    /// Messages dropped so far (over the whole run).
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// The next relay, sorted by `key` (stable: of two messages with the same key the earlier
    /// arrival comes first), and empties the buffer for the next half-step. The slice stays
    /// valid until the next call. Allocation-free: the primary messages have distinct keys, so
    /// an unstable sort orders them; the few extra ones are sorted stably (small sorts use the
    /// stack); a merge that prefers the primary on ties (it arrived first) does the rest.
    pub fn take<K: Ord>(&mut self, key: impl Fn(&T) -> K) -> &[T] {
        self.primary.sort_unstable_by_key(&key);
        self.extra.sort_by_key(&key);
        self.out.clear();
        let (mut i, mut j) = (0, 0);
        while i < self.primary.len() && j < self.extra.len() {
            if key(&self.extra[j]) < key(&self.primary[i]) {
                self.out.push(self.extra[j]);
                j += 1;
            } else {
                self.out.push(self.primary[i]);
                i += 1;
            }
        }
        self.out.extend_from_slice(&self.primary[i..]);
        self.out.extend_from_slice(&self.extra[j..]);
        self.primary.clear();
        self.extra.clear();
        self.primary_seen = 0;
        &self.out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// (step, sender, payload)
    type M = (u64, u32, u32);

    fn push(b: &mut RelayBuffer<M>, m: M, current: u64) -> Kept {
        b.push(m, m.0, m.1, current)
    }

    #[test]
    fn a_flood_cannot_crowd_out_a_genuine_answer() {
        use crate::owners::{Owners, Verdict};
        // What the world does with each uplink message: its owner check, then the relay.
        let mut owners = Owners::new(3);
        for a in 0..3 {
            owners.bind(a, 1 + a as u128);
        }
        let mut b = RelayBuffer::<M>::new(3, 2);
        let mut take = |b: &mut RelayBuffer<M>, m: M, node: u128| {
            (owners.check(m.1, node) == Verdict::Owner).then(|| push(b, m, 10))
        };
        // A rogue (node 99) floods first, with unknown senders and a forged copy of agent 1's
        // answer before agent 1's; a faulty agent 0 repeats a stale answer of its own.
        for i in 0..50 {
            assert_eq!(take(&mut b, (9, 40 + i, 0), 99), None);
            assert_eq!(take(&mut b, (10, 1, 99), 99), None, "the forgery is rejected");
            assert_ne!(take(&mut b, (9, 0, 7), 1), Some(Kept::Primary));
        }
        // Every genuine answer of step 10 has its reserved place, agent 1's included.
        for (agent, node) in [(0, 1), (1, 2), (2, 3)] {
            assert_eq!(take(&mut b, (10, agent, 1), node), Some(Kept::Primary), "agent {agent}");
        }
        let out = b.take(|m| (m.0, m.1)).to_vec();
        assert_eq!(out.len(), b.capacity());
        for agent in 0..3 {
            assert!(
                out.contains(&(10, agent, 1)),
                "agent {agent}'s genuine answer is relayed"
            );
        }
        assert!(
            !out.iter().any(|m| m.2 == 99 || m.1 >= 40),
            "nothing of the rogue is relayed"
        );
        assert!(out.windows(2).all(|w| (w[0].0, w[0].1) <= (w[1].0, w[1].1)), "sorted");
        // Agent 0's 50 stale repeats: two extra places, 48 dropped; the rogue's 100 rejected.
        assert_eq!(b.dropped(), 48);
    }

    #[test]
    fn the_relay_equals_a_stable_sort_of_what_it_kept() {
        // A deterministic jumble of genuine answers, duplicates, stale and unknown senders.
        let mut x = 12345u64;
        for round in 0..200 {
            let mut b = RelayBuffer::<M>::new(8, 12);
            let mut kept = Vec::new();
            for seq in 0..30u32 {
                x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                let step = 9 + (x >> 60) % 3;
                let sender = ((x >> 40) % 10) as u32;
                let m = (step, sender, seq);
                if push(&mut b, m, 10) != Kept::Dropped {
                    kept.push(m);
                }
            }
            kept.sort_by_key(|m| (m.0, m.1));
            assert_eq!(b.take(|m| (m.0, m.1)).to_vec(), kept, "round {round}");
        }
    }

    #[test]
    fn the_relay_does_not_depend_on_the_interleaving() {
        let msgs: Vec<M> = vec![(5, 2, 7), (5, 0, 8), (4, 1, 9), (5, 1, 10), (6, 9, 11)];
        let mut a = RelayBuffer::<M>::new(3, 4);
        let mut b = RelayBuffer::<M>::new(3, 4);
        for m in &msgs {
            push(&mut a, *m, 5);
        }
        for m in msgs.iter().rev() {
            push(&mut b, *m, 5);
        }
        let key = |m: &M| (m.0, m.1);
        assert_eq!(a.take(key).to_vec(), b.take(key).to_vec());
        // Emptied for the next half-step.
        assert!(a.take(key).is_empty());
        assert_eq!(push(&mut a, (6, 0, 1), 6), Kept::Primary);
    }
}
