//! Membership without processes: each test scripts the world's operations and their
//! outcomes (signals delivered or not, hellos arriving while the world waits).
use super::*;
use standoff_protocol::msg::hello_flags;

const EST: u32 = msg::ESTIMATOR_ID;

fn hello(r: u32, sender: u32, pid: u32, step: StepKind) -> Hello {
    Hello {
        role: r,
        sender,
        pid,
        flags: step.hello_flags(),
        last_step: u64::MAX,
    }
}

/// Four agents (pids 100..104), an estimator (pid 200) and a recorder (pid 300), started.
fn started() -> Membership {
    let mut m = Membership::new(4, StepKind::Full, true, true);
    for i in 0..4 {
        assert_eq!(
            m.hello(&hello(role::AGENT, i, 100 + i, StepKind::Full)),
            Heard::Agent(i)
        );
    }
    assert!(!m.ready(), "heard, not yet admitted");
    m.admit_at_start();
    assert_eq!(m.missing(), ["estimator", "recorder"]);
    m.hello(&hello(role::ESTIMATOR, EST, 200, StepKind::Full));
    m.hello(&hello(role::RECORDER, msg::RECORDER_ID, 300, StepKind::Full));
    assert!(m.ready());
    assert_eq!(m.alive_mask(), 0b1111);
    m
}

fn planned(index: u32, step: u64, action: FaultAction, node: NodeRef) -> Planned {
    Planned {
        index,
        step,
        action,
        node,
    }
}

/// Runs fault `f` to its end; `io` answers each awaited operation (and may deliver hellos,
/// as the shell does while it waits). Returns every action in order.
fn execute(m: &mut Membership, f: Planned, mut io: impl FnMut(&mut Membership, &Action) -> bool) -> Vec<Action> {
    let mut run = m.fault(f);
    let mut out = Vec::new();
    let mut answer = false;
    while let Some(a) = run.next(m, answer) {
        answer = io(m, &a);
        out.push(a);
        assert!(out.len() < 20, "a fault ends");
    }
    out
}

fn ev(kind: u32, node: u32, fault: u32, detail: u32) -> Action {
    Action::Event(event(kind, node, fault, detail))
}

#[test]
fn startup_names_who_is_missing() {
    let mut m = Membership::new(3, StepKind::Full, true, false);
    m.hello(&hello(role::AGENT, 1, 11, StepKind::Full));
    m.admit_at_start();
    assert_eq!(m.missing(), ["agent:0", "agent:2", "estimator"]);
    assert_eq!(m.alive_mask(), 0b010);
    // An agent id outside the scenario and an unknown role change nothing.
    assert_eq!(m.hello(&hello(role::AGENT, 3, 12, StepKind::Full)), Heard::Ignored);
    assert_eq!(m.hello(&hello(99, 0, 13, StepKind::Full)), Heard::Ignored);
    m.admit_at_start();
    assert_eq!(m.alive_mask(), 0b010);
}

#[test]
fn a_hello_of_the_other_step_kind_is_ignored_and_reported_once() {
    let mut m = Membership::new(2, StepKind::Full, true, false);
    let floor = hello(role::AGENT, 0, 50, StepKind::Null);
    assert_eq!(floor.flags, hello_flags::NULL_STEP);
    assert_eq!(
        m.hello(&floor),
        Heard::Mismatch {
            theirs: StepKind::Null,
            first: true
        }
    );
    assert_eq!(
        m.hello(&floor),
        Heard::Mismatch {
            theirs: StepKind::Null,
            first: false
        }
    );
    m.hello(&hello(role::ESTIMATOR, EST, 51, StepKind::Null));
    m.admit_at_start();
    assert_eq!(m.alive_mask(), 0);
    assert_eq!(m.agent_pid(0), None);
    assert_eq!(m.estimator_pid(), None);
    m.hello(&hello(role::AGENT, 0, 60, StepKind::Full));
    m.hello(&hello(role::AGENT, 0, 60, StepKind::Full));
    let c = m.hello_counts();
    assert_eq!(
        (c.full.agents, c.null.agents, c.null.estimators, c.full.estimators),
        (1, 1, 1, 0)
    );
    // A null world admits only the floor.
    let mut n = Membership::new(1, StepKind::Null, false, false);
    assert!(matches!(
        n.hello(&hello(role::AGENT, 0, 1, StepKind::Full)),
        Heard::Mismatch { .. }
    ));
    assert_eq!(n.hello(&hello(role::AGENT, 0, 2, StepKind::Null)), Heard::Agent(0));
}

#[test]
fn exclusion_after_the_deadline_and_readmission() {
    let mut m = started();
    assert_eq!(m.to_probe(2), Some(102));
    // Silent but not yet past its deadline, and alive: nothing happens.
    assert!(m.silent(2, 7, false, false).is_empty());
    let a = m.silent(2, 7, false, true);
    assert_eq!(a[1], ev(event_kind::AGENT_UNRESPONSIVE, 2, u32::MAX, 102));
    assert_eq!(m.status(2), Status::Unresponsive);
    assert_eq!(m.alive_mask(), 0b1011);
    // Excluded: no longer probed, a second deadline changes nothing.
    assert_eq!(m.to_probe(2), None);
    assert!(m.silent(2, 8, true, true).is_empty());
    // No hello, no readmission.
    assert!(m.admit_rejoiners().is_empty());
    m.hello(&hello(role::AGENT, 2, 102, StepKind::Full));
    assert_eq!(m.admit_rejoiners(), [ev(event_kind::AGENT_JOINED, 2, u32::MAX, 0)]);
    assert_eq!(m.alive_mask(), 0b1111);
    // A hello of an agent that takes part is no rejoin.
    m.hello(&hello(role::AGENT, 1, 101, StepKind::Full));
    assert!(m.admit_rejoiners().is_empty());
}

#[test]
fn a_death_during_a_step_loses_the_robot_for_good() {
    let mut m = started();
    let a = m.silent(1, 42, true, false);
    assert_eq!(a[0], Action::CleanupDeadNodes);
    assert_eq!(a[2], ev(event_kind::AGENT_LOST, 1, u32::MAX, 101));
    assert_eq!(m.status(1), Status::Lost);
    assert_eq!(m.alive_mask(), 0b1101);
    // A dead agent's hello (a process started by hand) does not readmit it.
    m.hello(&hello(role::AGENT, 1, 111, StepKind::Full));
    assert!(m.admit_rejoiners().is_empty());
    assert_eq!(m.status(1), Status::Lost);
}

#[test]
fn stop_excludes_and_continue_rejoins_after_the_hello() {
    let mut m = started();
    let a = execute(&mut m, planned(0, 10, FaultAction::Stop, NodeRef::Agent(3)), |_, _| {
        true
    });
    assert_eq!(
        a,
        [
            Action::Signal {
                pid: 103,
                signal: Sig::Stop
            },
            ev(event_kind::FAULT_EXECUTED, 3, 0, 0)
        ]
    );
    assert_eq!(m.status(3), Status::Stopped);
    assert_eq!(m.alive_mask(), 0b0111);
    // A stopped agent is not probed for death nor excluded.
    assert_eq!(m.to_probe(3), None);
    let a = execute(
        &mut m,
        planned(1, 20, FaultAction::Continue, NodeRef::Agent(3)),
        |m, a| {
            if let Action::AwaitHello { agent, .. } = a {
                assert_eq!(
                    m.hello(&hello(role::AGENT, *agent, 103, StepKind::Full)),
                    Heard::Agent(3)
                );
            }
            true
        },
    );
    assert_eq!(
        a,
        [
            Action::Signal {
                pid: 103,
                signal: Sig::Continue
            },
            ev(event_kind::FAULT_EXECUTED, 3, 1, 0),
            Action::AwaitHello {
                agent: 3,
                not_pid: None
            },
            ev(event_kind::AGENT_JOINED, 3, 1, 0),
        ]
    );
    assert_eq!(m.alive_mask(), 0b1111);
}

#[test]
fn a_continued_agent_that_stays_silent_is_unresponsive_until_its_hello() {
    let mut m = started();
    execute(&mut m, planned(0, 10, FaultAction::Stop, NodeRef::Agent(0)), |_, _| {
        true
    });
    let a = execute(
        &mut m,
        planned(1, 20, FaultAction::Continue, NodeRef::Agent(0)),
        |_, a| !matches!(a, Action::AwaitHello { .. }),
    );
    assert_eq!(a.len(), 3, "{a:?}");
    assert_eq!(m.status(0), Status::Unresponsive);
    m.hello(&hello(role::AGENT, 0, 100, StepKind::Full));
    assert_eq!(m.admit_rejoiners().len(), 1);
    assert_eq!(m.status(0), Status::Alive);
}

#[test]
fn kill_and_restart_in_one_step() {
    let mut m = started();
    let kill = execute(&mut m, planned(4, 30, FaultAction::Kill, NodeRef::Agent(2)), |_, _| {
        true
    });
    assert_eq!(
        kill,
        [
            Action::Signal {
                pid: 102,
                signal: Sig::Kill
            },
            Action::AwaitDeath { pid: 102 },
            ev(event_kind::FAULT_EXECUTED, 2, 4, 102),
            ev(event_kind::AGENT_LOST, 2, 4, 102),
        ]
    );
    assert_eq!(m.status(2), Status::Lost);
    let restart = execute(
        &mut m,
        planned(5, 30, FaultAction::Restart, NodeRef::Agent(2)),
        |m, a| {
            if let Action::AwaitHello { agent, not_pid } = a {
                assert_eq!(*not_pid, Some(102), "the new process, not the dead one");
                m.hello(&hello(role::AGENT, *agent, 177, StepKind::Full));
            }
            true
        },
    );
    assert_eq!(
        restart,
        [
            Action::RequestRestart { agent: 2 },
            ev(event_kind::FAULT_EXECUTED, 2, 5, 0),
            Action::AwaitHello {
                agent: 2,
                not_pid: Some(102)
            },
            ev(event_kind::AGENT_JOINED, 2, 5, 177),
        ]
    );
    assert_eq!(m.alive_mask(), 0b1111);
    assert_eq!(m.alive_pid(2), Some(177));
}

#[test]
fn a_restart_needs_a_dead_agent_a_launcher_and_a_hello() {
    let mut m = started();
    let f = planned(0, 5, FaultAction::Restart, NodeRef::Agent(1));
    let a = execute(&mut m, f, |_, _| true);
    assert!(matches!(a[0], Action::Log(_)));
    assert_eq!(a[1], ev(event_kind::FAULT_FAILED, 1, 0, 1));
    m.silent(1, 5, true, false);
    let a = execute(&mut m, f, |_, _| false);
    assert_eq!(a.last(), Some(&ev(event_kind::FAULT_FAILED, 1, 0, 2)));
    let a = execute(&mut m, f, |_, a| matches!(a, Action::RequestRestart { .. }));
    assert_eq!(a.last(), Some(&ev(event_kind::FAULT_FAILED, 1, 0, 3)));
    assert_eq!(m.status(1), Status::Lost);
}

#[test]
fn a_rejoin_while_degraded() {
    // Two of four agents are out (one excluded, one dead) when a third is restarted: each
    // comes back by its own path, and the swarm is whole again at the next step's start.
    let mut m = started();
    m.silent(0, 3, false, true);
    m.silent(1, 3, true, false);
    assert_eq!(m.alive_mask(), 0b1100);
    // The excluded agent's hello arrives while the world waits for the restarted one.
    execute(
        &mut m,
        planned(0, 4, FaultAction::Restart, NodeRef::Agent(1)),
        |m, a| {
            if let Action::AwaitHello { .. } = a {
                m.hello(&hello(role::AGENT, 0, 100, StepKind::Full));
                m.hello(&hello(role::AGENT, 1, 121, StepKind::Full));
            }
            true
        },
    );
    assert_eq!(m.alive_mask(), 0b1110);
    assert_eq!(m.admit_rejoiners(), [ev(event_kind::AGENT_JOINED, 0, u32::MAX, 0)]);
    assert_eq!(m.alive_mask(), 0b1111);
}

#[test]
fn a_failed_signal_fails_the_fault_and_changes_nothing() {
    let mut m = started();
    let a = execute(&mut m, planned(2, 9, FaultAction::Kill, NodeRef::Agent(0)), |_, _| {
        false
    });
    assert_eq!(a.last(), Some(&ev(event_kind::FAULT_FAILED, 0, 2, 0)));
    assert_eq!(m.status(0), Status::Alive);
    // No process known: not even signalled.
    let mut fresh = Membership::new(2, StepKind::Full, false, false);
    let a = execute(
        &mut fresh,
        planned(0, 1, FaultAction::Stop, NodeRef::Agent(1)),
        |_, _| true,
    );
    assert_eq!(a, [ev(event_kind::FAULT_FAILED, 1, 0, 0)]);
    let a = execute(
        &mut fresh,
        planned(0, 1, FaultAction::Kill, NodeRef::Agent(7)),
        |_, _| true,
    );
    assert_eq!(a, [ev(event_kind::FAULT_FAILED, 7, 0, 0)]);
}

#[test]
fn estimator_faults() {
    let mut m = started();
    let stop = execute(&mut m, planned(0, 1, FaultAction::Stop, NodeRef::Estimator), |_, _| {
        true
    });
    assert_eq!(stop[1], Action::ForgetEstimatorProgress);
    assert_eq!(stop[2], ev(event_kind::FAULT_EXECUTED, EST, 0, 0));
    assert!(!m.estimator_live());
    execute(
        &mut m,
        planned(1, 2, FaultAction::Continue, NodeRef::Estimator),
        |_, _| true,
    );
    assert!(m.estimator_live());
    let kill = execute(&mut m, planned(2, 3, FaultAction::Kill, NodeRef::Estimator), |_, _| {
        true
    });
    assert_eq!(kill.last(), Some(&ev(event_kind::ESTIMATOR_LOST, EST, 2, 200)));
    assert!(!m.estimator_live());
    let restart = execute(
        &mut m,
        planned(3, 4, FaultAction::Restart, NodeRef::Estimator),
        |_, _| true,
    );
    assert_eq!(restart, [ev(event_kind::FAULT_FAILED, EST, 3, 0)]);
    let drop = execute(&mut m, planned(4, 4, FaultAction::Drop, NodeRef::Estimator), |_, _| {
        true
    });
    assert_eq!(drop, [ev(event_kind::FAULT_EXECUTED, EST, 4, 0)]);
    // Nothing changed for the agents.
    assert_eq!(m.alive_mask(), 0b1111);
}

#[test]
fn flow_partners_that_die_or_fall_silent_are_not_waited_for() {
    let mut m = started();
    assert!(m.estimator_live() && m.recorder_live());
    assert_eq!(
        m.estimator_died()[1],
        ev(event_kind::ESTIMATOR_LOST, EST, u32::MAX, 200)
    );
    assert!(!m.estimator_live());
    assert!(!m.recorder_lost());
    m.recorder_died(5);
    assert!(!m.recorder_live());
    let mut m = started();
    m.estimator_silent();
    assert!(!m.estimator_live());
}

/// Realtime: an agent silent for the deadline's worth of steps is due for the deadline's
/// verdict (excluded, with its event), then rejoins by its hello; one answer resets the count.
#[test]
fn a_silent_agent_in_realtime_is_excluded_after_the_deadline() {
    let mut m = started();
    let all = 0b1111;
    assert!(m.realtime_overdue(all, 3).is_empty());
    // Agent 1 stops answering; agent 2 misses one step only.
    assert!(m.realtime_overdue(all & !0b0110, 3).is_empty());
    assert!(m.realtime_overdue(all & !0b0010, 3).is_empty());
    assert_eq!(m.realtime_overdue(all & !0b0010, 3), [1]);
    let actions = m.silent(1, 12, false, true);
    assert!(
        actions
            .iter()
            .any(|a| matches!(a, Action::Event(e) if e.kind == event_kind::AGENT_UNRESPONSIVE && e.node == 1))
    );
    assert_eq!(m.status(1), Status::Unresponsive);
    // An excluded agent is not counted; once it says hello it is admitted and counts again.
    assert!(m.realtime_overdue(all & !0b0010, 3).is_empty());
    m.hello(&Hello {
        last_step: 12,
        ..hello(role::AGENT, 1, 101, StepKind::Full)
    });
    assert!(
        m.admit_rejoiners()
            .iter()
            .any(|a| matches!(a, Action::Event(e) if e.kind == event_kind::AGENT_JOINED))
    );
    assert_eq!(m.status(1), Status::Alive);
    assert!(m.realtime_overdue(all, 3).is_empty());
}

const REC: u32 = msg::RECORDER_ID;

/// The recorder's death stops the run (issue 21, item 4: the world used to run every step
/// unrecorded): found dead, it is lost once, with its event, and no longer probed.
#[test]
fn a_dead_recorder_stops_the_run() {
    let mut m = started();
    assert_eq!(m.recorder_to_probe(), Some(300));
    let a = m.recorder_died(42);
    assert!(m.recorder_lost() && !m.recorder_live());
    assert_eq!(a[0], Action::CleanupDeadNodes);
    assert!(matches!(&a[1], Action::Log(l) if l.contains("pid 300") && l.contains("step 42")));
    assert_eq!(a[2], ev(event_kind::RECORDER_LOST, REC, u32::MAX, 300));
    assert_eq!(m.recorder_to_probe(), None);
    assert!(m.recorder_died(43).is_empty(), "reported once");
    // The agents are untouched: the world stops because nothing would be recorded.
    assert_eq!(m.alive_mask(), 0b1111);
    // A world that does not wait for a recorder neither probes nor stops for one.
    let mut m = Membership::new(1, StepKind::Full, false, false);
    m.hello(&hello(role::RECORDER, REC, 300, StepKind::Full));
    assert_eq!(m.recorder_to_probe(), None);
    assert!(m.recorder_died(1).is_empty() && !m.recorder_lost());
}

/// A planned kill of the recorder: SIGKILL, wait for the death, then the run stops.
#[test]
fn a_planned_kill_of_the_recorder_stops_the_run() {
    let mut m = started();
    let a = execute(&mut m, planned(3, 7, FaultAction::Kill, NodeRef::Recorder), |_, _| true);
    assert_eq!(
        a,
        [
            Action::Signal {
                pid: 300,
                signal: Sig::Kill
            },
            Action::AwaitDeath { pid: 300 },
            Action::Log(
                "the recorder (pid 300, killed as planned) died at step 7; stopping the run (nothing after it would be recorded)"
                    .into()
            ),
            ev(event_kind::FAULT_EXECUTED, REC, 3, 300),
            ev(event_kind::RECORDER_LOST, REC, 3, 300),
        ]
    );
    assert!(m.recorder_lost() && !m.recorder_live());
    // A signal that cannot be delivered fails the fault, and the run goes on recorded.
    let mut m = started();
    let a = execute(&mut m, planned(0, 7, FaultAction::Kill, NodeRef::Recorder), |_, _| {
        false
    });
    assert_eq!(a.last(), Some(&ev(event_kind::FAULT_FAILED, REC, 0, 0)));
    assert!(!m.recorder_lost() && m.recorder_live());
    // Other faults of the recorder (validation refuses them) do nothing but fail.
    let a = execute(&mut m, planned(1, 8, FaultAction::Stop, NodeRef::Recorder), |_, _| true);
    assert_eq!(a, [ev(event_kind::FAULT_FAILED, REC, 1, 0)]);
    assert!(m.recorder_live());
}

/// The recorder is checked at once, then at most once per period, whatever the step rate.
#[test]
fn the_recorder_watch_checks_at_most_once_per_period() {
    use std::time::Duration;
    let ms = Duration::from_millis;
    let mut w = RecorderWatch::new(ms(200));
    assert!(w.due(ms(0)));
    assert!(!w.due(ms(1)) && !w.due(ms(199)));
    assert!(w.due(ms(200)));
    assert!(!w.due(ms(300)));
    // A long step (realtime, a wait for a hung agent): the next step checks.
    assert!(w.due(ms(5000)));
}

/// A `continue` of an agent that takes part (nothing stopped it) signals it and is done: no
/// hello is awaited, since a participating agent says none, and the wait used to end by
/// excluding a working agent as unresponsive (a stall of `startup_ms` and a spurious
/// exclusion). (Fails without the fix: the fault awaits a hello and the agent ends
/// `Unresponsive`.)
#[test]
fn continuing_an_agent_that_takes_part_waits_for_nothing() {
    let mut m = started();
    let a = execute(
        &mut m,
        planned(0, 7, FaultAction::Continue, NodeRef::Agent(2)),
        |_, a| !matches!(a, Action::AwaitHello { .. }),
    );
    assert_eq!(
        a,
        [
            Action::Signal {
                pid: 102,
                signal: Sig::Continue
            },
            ev(event_kind::FAULT_EXECUTED, 2, 0, 0),
        ]
    );
    assert_eq!(m.status(2), Status::Alive);
    assert_eq!(m.alive_mask(), 0b1111);
}

/// Every path back for an agent that asks: stopped from outside and excluded at the deadline,
/// it is back at the first step start after its hello; excluded, then continued by a planned
/// fault, it is back at once with the fault's hello; the hellos it keeps saying until it sees
/// itself in a tick change nothing once it takes part.
#[test]
fn an_agent_that_asks_to_rejoin_is_back_at_the_next_step() {
    let mut m = started();
    m.silent(1, 50, false, true);
    assert_eq!(m.status(1), Status::Unresponsive);
    // Its hello comes while the world runs a step: read at the next step's start.
    m.hello(&hello(role::AGENT, 1, 101, StepKind::Full));
    assert_eq!(m.admit_rejoiners(), [ev(event_kind::AGENT_JOINED, 1, u32::MAX, 0)]);
    assert_eq!(m.alive_mask(), 0b1111);
    // Its request repeated (every 100 ms until it sees its first tick): nothing more.
    m.hello(&hello(role::AGENT, 1, 101, StepKind::Full));
    assert!(m.admit_rejoiners().is_empty());
    assert_eq!(m.status(1), Status::Alive);
    // Excluded again, and this time a planned continue reaches it first.
    m.silent(1, 900, false, true);
    let a = execute(
        &mut m,
        planned(3, 950, FaultAction::Continue, NodeRef::Agent(1)),
        |m, a| {
            if let Action::AwaitHello { agent, .. } = a {
                m.hello(&hello(role::AGENT, *agent, 101, StepKind::Full));
            }
            true
        },
    );
    assert_eq!(a.last(), Some(&ev(event_kind::AGENT_JOINED, 1, 3, 0)));
    assert_eq!(m.status(1), Status::Alive);
    // The hello the fault consumed does not join it a second time.
    assert!(m.admit_rejoiners().is_empty());
}
