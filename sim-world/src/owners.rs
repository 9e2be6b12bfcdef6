//! Who may speak for each agent: the world accepts a `State` or an `Info` for agent i only
//! from the iceoryx2 node that announced itself as agent i (its hello, from the node
//! `service::create_role_node` keeps for one process: `agent-<i>`). Every sample's header names
//! its node, so a forged message (another process writing under agent i's name, or a sender
//! the scenario does not have) is told from a genuine one before it can steer a robot or reach
//! a filter, whichever arrived first.
//!
//! Invariants: an agent has at most one owner, the node of its newest verified hello (a
//! restarted agent's new process takes over from its dead predecessor); a message without an
//! owner is never accepted; the record of impostors is bounded (the first [`MAX_IMPOSTORS`]
//! distinct (node, claimed agent) pairs are named, everything is counted).
//! Deliberately not here: how a node's name is read (the shell asks iceoryx2).

/// Distinct impostors named in logs and events; beyond them, rejections are only counted.
pub const MAX_IMPOSTORS: usize = 32;

/// The owner of each agent's messages, and the impostors seen.
#[derive(Debug, Clone)]
pub struct Owners {
    owner: Vec<Option<u128>>,
    impostors: Vec<Impostor>,
    rejected: u64,
}

/// A node that sent messages under an agent's name that is not its owner.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Impostor {
    /// Its iceoryx2 node id.
    pub node: u128,
    /// The agent id its messages claim.
    pub claimed: u32,
    /// Messages of it rejected so far.
    pub count: u64,
}

/// What [`Owners::check`] decided of one message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// From the claimed agent's owner: accept it.
    Owner,
    /// From anybody else: reject it. `first` when this (node, claimed agent) pair was never
    /// seen before (name it once).
    Impostor {
        /// First message of this pair.
        first: bool,
    },
}

impl Owners {
    /// Nobody owns any of `n_agents` yet.
    pub fn new(n_agents: usize) -> Self {
        Self {
            owner: vec![None; n_agents],
            impostors: Vec::new(),
            rejected: 0,
        }
    }

    /// Agent `agent` is now spoken for by `node` (a verified hello). Returns whether the owner
    /// changed. An agent the scenario does not have gets no owner.
    pub fn bind(&mut self, agent: u32, node: u128) -> bool {
        match self.owner.get_mut(agent as usize) {
            Some(o) if *o != Some(node) => {
                *o = Some(node);
                true
            }
            _ => false,
        }
    }

    /// The owner of `agent`'s messages, if any.
    pub fn owner(&self, agent: u32) -> Option<u128> {
        self.owner.get(agent as usize).copied().flatten()
    }

    /// Whether a message that claims to be `agent`'s, sent by `node`, is accepted.
    pub fn check(&mut self, agent: u32, node: u128) -> Verdict {
        if self.owner(agent) == Some(node) {
            return Verdict::Owner;
        }
        self.rejected += 1;
        if let Some(i) = self.impostors.iter_mut().find(|i| i.node == node && i.claimed == agent) {
            i.count += 1;
            return Verdict::Impostor { first: false };
        }
        let first = self.impostors.len() < MAX_IMPOSTORS;
        if first {
            self.impostors.push(Impostor {
                node,
                claimed: agent,
                count: 1,
            });
        }
        Verdict::Impostor { first }
    }

    /// Messages rejected so far (over the whole run).
    pub fn rejected(&self) -> u64 {
        self.rejected
    }

    /// The impostors named so far, in the order they were first seen.
    pub fn impostors(&self) -> &[Impostor] {
        &self.impostors
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_the_owner_is_accepted_whoever_comes_first() {
        let mut o = Owners::new(2);
        // Before any hello nobody speaks for agent 1, not even its future owner.
        assert_eq!(o.check(1, 7), Verdict::Impostor { first: true });
        assert!(o.bind(1, 7));
        assert!(!o.bind(1, 7), "the same owner again changes nothing");
        // An impostor's message first, then the owner's: the owner's is the one accepted.
        assert_eq!(o.check(1, 99), Verdict::Impostor { first: true });
        assert_eq!(o.check(1, 7), Verdict::Owner);
        assert_eq!(o.check(1, 99), Verdict::Impostor { first: false });
        // The owner of agent 1 cannot speak for agent 0, nor for an agent that does not exist.
        assert_eq!(o.check(0, 7), Verdict::Impostor { first: true });
        assert_eq!(o.check(5, 7), Verdict::Impostor { first: true });
        assert!(!o.bind(5, 7));
        assert_eq!(o.rejected(), 5);
        let named: Vec<_> = o.impostors().iter().map(|i| (i.node, i.claimed, i.count)).collect();
        assert_eq!(named, [(7, 1, 1), (99, 1, 2), (7, 0, 1), (7, 5, 1)]);
    }

    #[test]
    fn a_restarted_agent_takes_over_and_its_predecessor_is_refused() {
        let mut o = Owners::new(1);
        o.bind(0, 1);
        assert!(o.bind(0, 2), "the new process's hello moves the ownership");
        assert_eq!(o.check(0, 2), Verdict::Owner);
        assert_eq!(o.check(0, 1), Verdict::Impostor { first: true });
    }

    #[test]
    fn a_flood_of_impostors_is_counted_in_bounded_memory() {
        let mut o = Owners::new(1);
        o.bind(0, 0);
        let firsts = (1..=10_000u128)
            .filter(|&n| o.check(0, n) == Verdict::Impostor { first: true })
            .count();
        assert_eq!(firsts, MAX_IMPOSTORS);
        assert_eq!(o.impostors().len(), MAX_IMPOSTORS);
        assert_eq!(o.rejected(), 10_000);
        assert_eq!(o.check(0, 0), Verdict::Owner);
    }
}
