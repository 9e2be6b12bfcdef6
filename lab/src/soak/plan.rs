//! Which runs a soak makes and which faults each gets: a pure function of the soak's seed, so
//! the same seed gives the same plan ([`plan_soak`]), and what the plan predicts for a run
//! (its outcome and every agent's fate, [`RunPlan::expected`]), against which the run is
//! judged.
//!
//! Each run: 1 to [`MAX_AGENTS`] agents of the embedded `paper` scenario, latency 0 or 1,
//! mostly lockstep ([`REALTIME_SHARE`] realtime), a short duration, and a few planned faults
//! drawn as *episodes* on distinct nodes: a kill (an agent's mostly followed by its restart),
//! a stop (mostly followed by its continue, at any later step: long stops included), or a
//! drop of a share of an agent's messages for a while. An agent gets at most one kill or stop
//! episode per run (drops anywhere), and with two agents or more one agent, the anchor, gets
//! none, so a run empties its swarm only when it has a single agent and kills it (the soak
//! plans that on purpose now and then, to see the `no_agents` end). A share of the runs
//! ([`RECORDER_KILL_SHARE`]) also kills the recorder, once, at a random step: the world stops
//! the run there (`recorder_lost`, exit 9) and the faults planned after it never run.
//!
//! What it does not plan: other faults of the recorder (only `kill` is allowed for it: a
//! stopped recorder would hold the run), faults of the world or the launcher (either ends the
//! run by design), and signals from outside the run.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use standoff_protocol::scenario::{Fault, FaultAction, NodeRef};

/// Largest swarm a soak run has.
pub const MAX_AGENTS: usize = 16;
/// Share of runs in realtime mode (the rest run lockstep).
pub const REALTIME_SHARE: f64 = 0.08;
/// Simulated duration of a lockstep run, s (inclusive range; `ts` is 1 s).
pub const LOCKSTEP_DURATION: (u32, u32) = (20, 80);
/// Simulated duration of a realtime run, s (also its wall time at `realtime_factor` 1).
pub const REALTIME_DURATION: (u32, u32) = (6, 12);
/// Most planned faults in one run.
pub const MAX_FAULTS_PER_RUN: usize = 6;
/// Share of runs whose recorder is killed (one of the run's faults, at a random step).
pub const RECORDER_KILL_SHARE: f64 = 0.07;

/// How a run ends, as `summary.json`'s `outcome` and `standoff run`'s exit code say.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// Every step ran: `finished`, exit 0.
    Finished,
    /// Every agent was out at step `at`: `no_agents`, exit 6.
    NoAgents {
        /// The step the world stopped at.
        at: u64,
    },
    /// The recorder was killed at step `at`: `recorder_lost`, exit 9. The world stops there
    /// (after every fault of that step) even when no agent is left.
    RecorderLost {
        /// The step the world stopped at.
        at: u64,
    },
}

impl Outcome {
    /// The name `summary.json` gives it.
    pub fn name(self) -> &'static str {
        match self {
            Outcome::Finished => "finished",
            Outcome::NoAgents { .. } => "no_agents",
            Outcome::RecorderLost { .. } => standoff_launch::salvage::OUTCOME,
        }
    }

    /// The exit code of `standoff run` with this outcome.
    pub fn exit(self) -> standoff_protocol::exit::Exit {
        match self {
            Outcome::Finished => standoff_protocol::exit::Exit::Ok,
            Outcome::NoAgents { .. } => standoff_protocol::exit::Exit::NoAgents,
            Outcome::RecorderLost { .. } => standoff_protocol::exit::Exit::RecorderLost,
        }
    }

    /// The step the world stops at before the scenario's end, if it does.
    pub fn stop(self) -> Option<u64> {
        match self {
            Outcome::Finished => None,
            Outcome::NoAgents { at } | Outcome::RecorderLost { at } => Some(at),
        }
    }
}

/// What a run's plan predicts.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Expected {
    /// How it ends.
    pub outcome: Outcome,
    /// Every agent's fate in `summary.json` (`docs/cli.md`, *Fates*), by id, at the end (at
    /// the stop of a run that loses its recorder: its files may hold an earlier stage, see
    /// [`Expected::stages`]).
    pub fates: Vec<&'static str>,
    /// How many planned faults the world executes (those up to the last step it runs; a
    /// recorder's kill included).
    pub executed: usize,
    /// Every agent's fates on its way to its fate at the end, from `ok` (its planned faults
    /// that run, in order: a kill `lost`, a restart `restarted`, a stop `stopped`, a continue
    /// `continued` then, with its hello, `rejoined`). A killed recorder's files stop at one of
    /// them: what it had not written out yet is lost with it.
    pub stages: Vec<Vec<&'static str>>,
}

/// One soak run.
#[derive(Debug, Clone, PartialEq)]
pub struct RunPlan {
    /// Its place in the soak, from 0.
    pub index: usize,
    /// The scenario seed (`--seed`).
    pub seed: u64,
    /// Swarm size (`--agents`).
    pub agents: usize,
    /// `[comms] latency` (`--latency`).
    pub latency: u32,
    /// Realtime mode (`--realtime`) instead of lockstep.
    pub realtime: bool,
    /// Simulated duration, s (`--duration`).
    pub duration: u32,
    /// The planned faults (`--fault`), by time.
    pub faults: Vec<Fault>,
}

/// A fault as a `--fault` spec, the inverse of `scenario::parse_fault_spec`.
pub fn fault_spec(f: &Fault) -> String {
    let action = match f.action {
        FaultAction::Kill => "kill",
        FaultAction::Restart => "restart",
        FaultAction::Stop => "stop",
        FaultAction::Continue => "continue",
        FaultAction::Drop => "drop",
    };
    let head = format!("{}:{action}:{}", f.at, f.node);
    if f.action == FaultAction::Drop {
        format!("{head}:{}:{}", f.share, f.duration)
    } else {
        head
    }
}

/// Every fault action, in the order the soak's tables list them.
pub const ACTIONS: [FaultAction; 5] = [
    FaultAction::Kill,
    FaultAction::Stop,
    FaultAction::Continue,
    FaultAction::Restart,
    FaultAction::Drop,
];

impl RunPlan {
    /// The `standoff run` arguments of the run's scenario (the embedded `paper` with these
    /// overrides), run id and output aside.
    pub fn args(&self) -> Vec<String> {
        let mut v = vec![
            "--agents".to_owned(),
            self.agents.to_string(),
            "--latency".into(),
            self.latency.to_string(),
            "--duration".into(),
            self.duration.to_string(),
            "--seed".into(),
            self.seed.to_string(),
        ];
        if self.realtime {
            v.push("--realtime".into());
        }
        for f in &self.faults {
            v.push("--fault".into());
            v.push(fault_spec(f));
        }
        v
    }

    /// How many planned faults have `action` (the recorder's kill aside: [`Self::recorder_kill`]).
    pub fn count(&self, action: FaultAction) -> usize {
        self.faults
            .iter()
            .filter(|f| f.action == action && f.node != NodeRef::Recorder)
            .count()
    }

    /// The planned kill of the recorder, if the run has one.
    pub fn recorder_kill(&self) -> Option<&Fault> {
        self.faults.iter().find(|f| f.node == NodeRef::Recorder)
    }

    /// The planned stops that the world executes and no executed continue follows (their
    /// agents stay stopped to the end, which the launcher's shutdown waits out).
    pub fn unresolved_stops(&self) -> usize {
        let end = self.expected().outcome.stop().unwrap_or(u64::MAX);
        let runs = |f: &&Fault| step_of(f) <= end;
        self.faults
            .iter()
            .filter(runs)
            .filter(|f| f.action == FaultAction::Stop)
            .filter(|s| {
                !self
                    .faults
                    .iter()
                    .filter(runs)
                    .any(|c| c.action == FaultAction::Continue && c.node == s.node && c.at > s.at)
            })
            .count()
    }

    /// The outcome, fates and executed faults the plan predicts. The world executes the
    /// faults of a step in list order at its start (`round(at / ts)`, `ts` = 1 s), a restart
    /// or a continue with the agent's hello; then it stops with `recorder_lost` when the
    /// recorder was killed among them (the step's other faults ran all the same), else with
    /// `no_agents` when no agent is in.
    pub fn expected(&self) -> Expected {
        #[derive(Clone, Copy, PartialEq)]
        enum In {
            Yes,
            Killed,
            Stopped,
        }
        let mut state = vec![In::Yes; self.agents];
        let mut fates = vec!["ok"; self.agents];
        let mut stages = vec![vec!["ok"]; self.agents];
        let mut executed = 0;
        let mut recorder_killed = false;
        let mut order: Vec<&Fault> = self.faults.iter().collect();
        order.sort_by(|a, b| a.at.total_cmp(&b.at));
        let mut i = 0;
        let mut outcome = Outcome::Finished;
        while i < order.len() {
            let step = step_of(order[i]);
            while i < order.len() && step_of(order[i]) == step {
                let f = order[i];
                executed += 1;
                match f.node {
                    NodeRef::Agent(a) => {
                        let a = a as usize;
                        let (s, seen): (In, &[&'static str]) = match f.action {
                            FaultAction::Kill => (In::Killed, &["lost"]),
                            FaultAction::Stop => (In::Stopped, &["stopped"]),
                            FaultAction::Restart => (In::Yes, &["restarted"]),
                            FaultAction::Continue => (In::Yes, &["continued", "rejoined"]),
                            FaultAction::Drop => (state[a], &[]),
                        };
                        state[a] = s;
                        stages[a].extend_from_slice(seen);
                        fates[a] = stages[a].last().copied().unwrap_or("ok");
                    }
                    NodeRef::Recorder => recorder_killed |= f.action == FaultAction::Kill,
                    NodeRef::Estimator => {}
                }
                i += 1;
            }
            if recorder_killed {
                outcome = Outcome::RecorderLost { at: step };
                break;
            }
            if state.iter().all(|s| *s != In::Yes) {
                outcome = Outcome::NoAgents { at: step };
                break;
            }
        }
        Expected {
            outcome,
            fates,
            executed,
            stages,
        }
    }
}

/// The step a fault runs at (`ts` = 1 s).
fn step_of(f: &Fault) -> u64 {
    f.at.round() as u64
}

/// The runs of a soak of `faults` planned faults with seed `seed`: runs are drawn until their
/// faults add up to `faults` exactly. The same arguments give the same plan.
pub fn plan_soak(seed: u64, faults: usize) -> Vec<RunPlan> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut runs = Vec::new();
    let mut left = faults;
    while left > 0 {
        let budget = rng.random_range(1..=MAX_FAULTS_PER_RUN).min(left);
        let run = plan_run(&mut rng, runs.len(), budget);
        left -= run.faults.len();
        runs.push(run);
    }
    runs
}

/// One run with exactly `budget` (>= 1) faults.
fn plan_run(rng: &mut ChaCha8Rng, index: usize, budget: usize) -> RunPlan {
    let agents = rng.random_range(1..=MAX_AGENTS);
    let latency = rng.random_range(0..=1u32);
    let realtime = rng.random_bool(REALTIME_SHARE);
    let (lo, hi) = if realtime { REALTIME_DURATION } else { LOCKSTEP_DURATION };
    let duration = rng.random_range(lo..=hi);
    let seed = rng.random_range(1..=1_000_000u64);
    // Nodes still free for a kill or stop episode: every agent but the anchor, the estimator.
    let mut free: Vec<NodeRef> = (0..agents as u32).map(NodeRef::Agent).collect();
    if agents >= 2 {
        free.remove(rng.random_range(0..agents));
    }
    free.push(NodeRef::Estimator);
    let last = u64::from(duration) - 1;
    let mut faults = Vec::with_capacity(budget);
    let at = |rng: &mut ChaCha8Rng, from: u64, to: u64| rng.random_range(from..=to.max(from)) as f64;
    // The recorder's kill, if this run has one, takes one of its faults; those drawn below
    // that come after it never run (the world stops at its step).
    if rng.random_bool(RECORDER_KILL_SHARE) {
        faults.push(Fault {
            at: at(rng, 1, last),
            action: FaultAction::Kill,
            node: NodeRef::Recorder,
            share: 0.2,
            duration: 100.0,
        });
    }
    while faults.len() < budget {
        let room = budget - faults.len();
        let drop_on = |rng: &mut ChaCha8Rng| Fault {
            at: at(rng, 0, last),
            action: FaultAction::Drop,
            node: NodeRef::Agent(rng.random_range(0..agents as u32)),
            share: f64::from(rng.random_range(2..=18u32)) / 20.0,
            duration: f64::from(rng.random_range(2..=30u32)),
        };
        // A lone agent is killed now and then (the run then ends with no agents), and
        // otherwise only loses messages.
        let lone_kill = agents == 1 && rng.random_bool(0.15);
        let pick_estimator = rng.random_bool(0.2) && free.contains(&NodeRef::Estimator);
        let agent_free: Vec<usize> = (0..free.len())
            .filter(|&j| matches!(free[j], NodeRef::Agent(_)))
            .collect();
        let node = if pick_estimator {
            free.retain(|n| *n != NodeRef::Estimator);
            NodeRef::Estimator
        } else if !agent_free.is_empty() && (agents >= 2 || lone_kill) && !rng.random_bool(0.35) {
            free.remove(agent_free[rng.random_range(0..agent_free.len())])
        } else {
            faults.push(drop_on(rng));
            continue;
        };
        let kill = rng.random_bool(0.5) || lone_kill;
        let t1 = rng.random_range(1..=last.saturating_sub(1).max(1));
        let (first, second, p_second) = if kill {
            let restart = matches!(node, NodeRef::Agent(_)).then_some(FaultAction::Restart);
            (FaultAction::Kill, restart, 0.7)
        } else {
            (FaultAction::Stop, Some(FaultAction::Continue), 0.85)
        };
        faults.push(Fault {
            at: t1 as f64,
            action: first,
            node,
            share: 0.2,
            duration: 100.0,
        });
        if let Some(second) = second
            && room >= 2
            && !lone_kill
            && rng.random_bool(p_second)
        {
            faults.push(Fault {
                at: at(rng, t1 + 1, last),
                action: second,
                node,
                share: 0.2,
                duration: 100.0,
            });
        }
    }
    faults.sort_by(|a, b| a.at.total_cmp(&b.at));
    RunPlan {
        index,
        seed,
        agents,
        latency,
        realtime,
        duration,
        faults,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use standoff_protocol::scenario::parse_fault_spec;

    #[test]
    fn the_same_seed_gives_the_same_plan_and_another_seed_another() {
        assert_eq!(plan_soak(7, 200), plan_soak(7, 200));
        assert_ne!(plan_soak(7, 200), plan_soak(8, 200));
    }

    #[test]
    fn a_plan_has_exactly_the_faults_asked_for_and_every_spec_parses_back() {
        for (seed, n) in [(1, 1), (2, 50), (3, 1000)] {
            let runs = plan_soak(seed, n);
            assert_eq!(runs.iter().map(|r| r.faults.len()).sum::<usize>(), n);
            for r in &runs {
                assert!((1..=MAX_FAULTS_PER_RUN).contains(&r.faults.len()));
                assert!((1..=MAX_AGENTS).contains(&r.agents));
                for f in &r.faults {
                    assert_eq!(parse_fault_spec(&fault_spec(f)).as_ref(), Ok(f), "{}", fault_spec(f));
                    assert!(f.at >= 0.0 && f.at < f64::from(r.duration), "{f:?} in {} s", r.duration);
                    if let NodeRef::Agent(a) = f.node {
                        assert!((a as usize) < r.agents);
                    }
                }
            }
        }
    }

    /// Over a large plan every kind, both latencies, both modes and every size appear; the
    /// estimator is only killed, stopped and continued (what the grammar allows); each node
    /// has at most one kill or stop, a restart follows a kill and a continue a stop of its
    /// node, and only a lone agent's kill empties a swarm.
    #[test]
    fn a_large_plan_covers_the_space_and_keeps_its_rules() {
        let runs = plan_soak(3, 1000);
        for a in ACTIONS {
            assert!(runs.iter().map(|r| r.count(a)).sum::<usize>() > 30, "{a:?}");
        }
        for n in 1..=MAX_AGENTS {
            assert!(runs.iter().any(|r| r.agents == n), "{n} agents");
        }
        assert!(runs.iter().any(|r| r.realtime) && runs.iter().any(|r| !r.realtime));
        assert!(runs.iter().any(|r| r.latency == 0) && runs.iter().any(|r| r.latency == 1));
        let mut empties = 0;
        let kills = runs.iter().filter(|r| r.recorder_kill().is_some()).count();
        assert!(
            (runs.len() * 4 / 100..=runs.len() * 11 / 100).contains(&kills),
            "{kills} recorder kills in {} runs",
            runs.len()
        );
        for r in &runs {
            assert!(
                r.faults.iter().filter(|f| f.node == NodeRef::Recorder).count() <= 1,
                "{r:?}"
            );
            if let Some(k) = r.recorder_kill() {
                assert_eq!(k.action, FaultAction::Kill, "{r:?}");
                assert!(k.at >= 1.0, "{r:?}");
            }
            for f in &r.faults {
                if f.node == NodeRef::Estimator {
                    assert!(matches!(
                        f.action,
                        FaultAction::Kill | FaultAction::Stop | FaultAction::Continue
                    ));
                }
                let first = |a: FaultAction| r.faults.iter().filter(|g| g.node == f.node && g.action == a).count();
                assert!(first(FaultAction::Kill) + first(FaultAction::Stop) <= 1, "{r:?}");
                match f.action {
                    FaultAction::Restart => assert!(
                        r.faults
                            .iter()
                            .any(|g| g.node == f.node && g.action == FaultAction::Kill && g.at < f.at)
                    ),
                    FaultAction::Continue => assert!(
                        r.faults
                            .iter()
                            .any(|g| g.node == f.node && g.action == FaultAction::Stop && g.at < f.at)
                    ),
                    _ => {}
                }
            }
            match r.expected().outcome {
                Outcome::NoAgents { .. } => {
                    assert_eq!(r.agents, 1, "{r:?}");
                    empties += 1;
                }
                Outcome::RecorderLost { at } => assert_eq!(Some(at as f64), r.recorder_kill().map(|f| f.at)),
                Outcome::Finished => assert!(r.recorder_kill().is_none(), "{r:?}"),
            }
        }
        assert!(empties > 0, "the no_agents end is planned too");
        assert!(
            runs.iter()
                .any(|r| r.recorder_kill().is_some_and(|k| r.faults.iter().any(|f| f.at > k.at))),
            "some faults are planned after a recorder's kill"
        );
    }

    fn fault(at: f64, action: FaultAction, node: NodeRef) -> Fault {
        Fault {
            at,
            action,
            node,
            share: 0.2,
            duration: 100.0,
        }
    }

    #[test]
    fn the_plan_predicts_fates_and_the_end() {
        let mut r = RunPlan {
            index: 0,
            seed: 1,
            agents: 4,
            latency: 1,
            realtime: false,
            duration: 40,
            faults: vec![
                fault(5.0, FaultAction::Kill, NodeRef::Agent(0)),
                fault(9.0, FaultAction::Restart, NodeRef::Agent(0)),
                fault(6.0, FaultAction::Stop, NodeRef::Agent(1)),
                fault(7.0, FaultAction::Stop, NodeRef::Agent(2)),
                fault(30.0, FaultAction::Continue, NodeRef::Agent(2)),
                fault(3.0, FaultAction::Kill, NodeRef::Estimator),
                fault(12.0, FaultAction::Kill, NodeRef::Agent(3)),
            ],
        };
        let e = r.expected();
        assert_eq!(e.outcome, Outcome::Finished);
        assert_eq!(e.fates, ["restarted", "stopped", "rejoined", "lost"]);
        assert_eq!(e.executed, 7);
        assert_eq!(r.unresolved_stops(), 1);
        // Without the restart, every agent is out at step 12: the later faults never run.
        r.faults.remove(1);
        let e = r.expected();
        assert_eq!(e.outcome, Outcome::NoAgents { at: 12 });
        assert_eq!((e.outcome.name(), e.outcome.exit().code()), ("no_agents", 6));
        assert_eq!(e.executed, 5);
        assert_eq!(e.fates, ["lost", "stopped", "stopped", "lost"]);
    }

    /// A recorder killed at step 20: the world stops there after every fault of that step
    /// (the estimator's kill listed after it runs too), the later ones never run, and the
    /// fates are those at step 20; the files may stop at an earlier stage of each.
    #[test]
    fn a_recorder_kill_stops_the_run_at_its_step() {
        let mut r = RunPlan {
            index: 0,
            seed: 1,
            agents: 4,
            latency: 0,
            realtime: false,
            duration: 60,
            faults: vec![
                fault(5.0, FaultAction::Kill, NodeRef::Agent(0)),
                fault(9.0, FaultAction::Restart, NodeRef::Agent(0)),
                fault(6.0, FaultAction::Stop, NodeRef::Agent(1)),
                fault(12.0, FaultAction::Continue, NodeRef::Agent(1)),
                fault(20.0, FaultAction::Kill, NodeRef::Recorder),
                fault(20.0, FaultAction::Kill, NodeRef::Estimator),
                fault(20.0, FaultAction::Stop, NodeRef::Agent(2)),
                fault(30.0, FaultAction::Continue, NodeRef::Agent(2)),
                fault(25.0, FaultAction::Kill, NodeRef::Agent(3)),
            ],
        };
        let spec = fault_spec(&r.faults[4]);
        assert_eq!(spec, "20:kill:recorder");
        assert_eq!(parse_fault_spec(&spec).as_ref(), Ok(&r.faults[4]));
        let e = r.expected();
        assert_eq!(e.outcome, Outcome::RecorderLost { at: 20 });
        assert_eq!((e.outcome.name(), e.outcome.exit().code()), ("recorder_lost", 9));
        assert_eq!(e.outcome.stop(), Some(20));
        assert_eq!(e.executed, 7);
        assert_eq!(e.fates, ["restarted", "rejoined", "stopped", "ok"]);
        assert_eq!(
            e.stages,
            [
                &["ok", "lost", "restarted"][..],
                &["ok", "stopped", "continued", "rejoined"],
                &["ok", "stopped"],
                &["ok"]
            ]
        );
        // Agent 2's continue never runs: its stop holds to the end.
        assert_eq!(r.unresolved_stops(), 1);
        assert_eq!(r.count(FaultAction::Kill), 3);
        // Without agents at its step, the run still ends for the recorder.
        r.agents = 1;
        r.faults = vec![
            fault(7.0, FaultAction::Kill, NodeRef::Recorder),
            fault(7.0, FaultAction::Kill, NodeRef::Agent(0)),
            fault(9.0, FaultAction::Drop, NodeRef::Agent(0)),
        ];
        let e = r.expected();
        assert_eq!((e.outcome, e.executed), (Outcome::RecorderLost { at: 7 }, 2));
        assert_eq!(e.fates, ["lost"]);
        // A swarm emptied before the recorder's kill ends with no agents; the kill never runs.
        r.faults[1].at = 3.0;
        let e = r.expected();
        assert_eq!((e.outcome, e.executed), (Outcome::NoAgents { at: 3 }, 1));
    }

    #[test]
    fn run_arguments_name_every_override_and_fault() {
        let r = RunPlan {
            index: 0,
            seed: 9,
            agents: 3,
            latency: 0,
            realtime: true,
            duration: 8,
            faults: vec![Fault {
                at: 2.0,
                action: FaultAction::Drop,
                node: NodeRef::Agent(1),
                share: 0.35,
                duration: 4.0,
            }],
        };
        assert_eq!(
            r.args().join(" "),
            "--agents 3 --latency 0 --duration 8 --seed 9 --realtime --fault 2:drop:agent:1:0.35:4"
        );
    }
}
