//! The fault plan: which of the scenario's `[[faults]]` are due at step k.
//!
//! A fault planned at simulated time `at` is due at step `round(at / ts)`; the world executes
//! it at the start of that step, before the step's observations go out, so a fault never
//! depends on how the processes were scheduled. Faults due at the same step keep their
//! scenario order (a `kill` listed before a `restart` of the same agent kills it first), and
//! each keeps its index in the scenario, which the world's events carry.
//!
//! Pure: it reads the scenario once and answers questions about steps; executing a fault
//! (signals, waits, the launcher) is [`crate::membership`]'s decision and the shell's work.

use standoff_protocol::scenario::{FaultAction, NodeRef, Scenario};

/// One planned fault, at its step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Planned {
    /// The fault's index in the scenario's `faults` (carried by its events).
    pub index: u32,
    /// The step it is due at.
    pub step: u64,
    /// What happens.
    pub action: FaultAction,
    /// To whom.
    pub node: NodeRef,
}

/// Every planned fault of a run, in (step, scenario order).
#[derive(Debug, Clone, Default)]
pub struct FaultPlan {
    faults: Vec<Planned>,
}

impl FaultPlan {
    /// The plan of `scenario`: each fault at the step nearest its time.
    pub fn new(scenario: &Scenario) -> Self {
        let mut faults: Vec<Planned> = scenario
            .faults
            .iter()
            .enumerate()
            .map(|(i, f)| Planned {
                index: i as u32,
                step: step_of(f.at, scenario.ts),
                action: f.action,
                node: f.node,
            })
            .collect();
        // Stable: the scenario order decides among faults of one step.
        faults.sort_by_key(|f| f.step);
        Self { faults }
    }

    /// The faults due at step `k`, in scenario order.
    pub fn due(&self, k: u64) -> &[Planned] {
        let start = self.faults.partition_point(|f| f.step < k);
        let end = self.faults.partition_point(|f| f.step <= k);
        &self.faults[start..end]
    }

    /// Whether any fault is due at step `k` (the world keeps the barrier before such a step,
    /// since the fault may change who takes part).
    pub fn any_due(&self, k: u64) -> bool {
        !self.due(k).is_empty()
    }
}

/// The step of simulated time `at` with period `ts`: the nearest one (a fault at 120.4 s with
/// `ts = 1` happens at step 120).
pub fn step_of(at: f64, ts: f64) -> u64 {
    (at / ts).round() as u64
}

#[cfg(test)]
mod tests {
    use super::*;
    use standoff_protocol::scenario::{Fault, embedded, load};

    fn fault(at: f64, action: FaultAction, node: NodeRef) -> Fault {
        Fault {
            at,
            action,
            node,
            share: 0.0,
            duration: 0.0,
        }
    }

    fn scenario(faults: Vec<Fault>) -> Scenario {
        let mut s = load(embedded("paper").unwrap()).unwrap().with_agent_count(4);
        s.ts = 0.5;
        s.faults = faults;
        s
    }

    #[test]
    fn a_fault_is_due_at_the_nearest_step_and_only_there() {
        let p = FaultPlan::new(&scenario(vec![fault(10.2, FaultAction::Stop, NodeRef::Agent(1))]));
        assert_eq!(p.due(20).len(), 1);
        assert_eq!(p.due(20)[0].index, 0);
        for k in [0, 19, 21, 1000] {
            assert!(p.due(k).is_empty() && !p.any_due(k), "step {k}");
        }
        assert!(p.any_due(20));
    }

    #[test]
    fn kill_and_restart_in_one_step_keep_the_scenario_order() {
        let p = FaultPlan::new(&scenario(vec![
            fault(30.0, FaultAction::Continue, NodeRef::Agent(2)),
            fault(5.0, FaultAction::Kill, NodeRef::Agent(0)),
            fault(5.0, FaultAction::Restart, NodeRef::Agent(0)),
            fault(1.0, FaultAction::Drop, NodeRef::Estimator),
        ]));
        let due: Vec<(u32, FaultAction)> = p.due(10).iter().map(|f| (f.index, f.action)).collect();
        assert_eq!(due, [(1, FaultAction::Kill), (2, FaultAction::Restart)]);
        assert_eq!(p.due(2)[0].node, NodeRef::Estimator);
        assert_eq!(p.due(60)[0].action, FaultAction::Continue);
    }

    #[test]
    fn no_faults_no_plan() {
        let p = FaultPlan::new(&scenario(Vec::new()));
        assert!((0..100).all(|k| !p.any_due(k)));
    }
}
