//! The agents' per-step hot path allocates nothing in the steady state: once every agent holds
//! a track, `Agent::observe_peer`, `Agent::measure` and `Agent::decide` (and so the filter's
//! `begin_step`, `contribution` and `fuse`) make no call to the allocator.
//!
//! The counting allocator is `tests/support/counting_alloc.rs`. The swarm runs in process, with the data flow of
//! `examples/in_process_swarm.rs`: every agent measures, every agent fuses every contribution
//! in id order, every agent hears every other agent's state.

use standoff_agents::agent::Agent;
use standoff_agents::config::{agent_params, filter_config};
use standoff_agents::filter::TrackFilter;
use standoff_agents::inbox::PeerState;
use standoff_core::estimation::Contribution;
use standoff_core::nalgebra::Vector2;
use standoff_core::sensor::Measurement;
use standoff_protocol::scenario::{FusionForm, PatternKind, Scenario, embedded, load};
use standoff_world::world::World;

#[path = "../../tests/support/counting_alloc.rs"]
mod counting_alloc;
use counting_alloc::allocations;

/// Steps without counting before the window: past the first fix (step 0) and the
/// `DEGRADED_STEPS` that follow it.
const WARM_UP: u64 = 60;
/// Steps counted.
const WINDOW: u64 = 50;
/// The agent that misses a contribution in the window, at `MISS_STEP`, so that it is degraded
/// and merges its peers' tracks (covariance intersection) for the following steps.
const MISSER: usize = 3;
const MISS_STEP: u64 = WARM_UP + 10;

/// What one run saw in the counted window.
struct Window {
    /// Allocations per agent, observe_peer + measure + decide.
    allocs: Vec<usize>,
    /// Steps in the window at which `MISSER` merged a peer track.
    merges: u32,
    /// Agent-steps in the window counted.
    agent_steps: u64,
}

/// Runs the swarm of `s` for `WARM_UP + WINDOW` steps, counting the window.
fn run(s: &Scenario) -> Window {
    let n = s.agents.len();
    assert!(n > MISSER, "the scenario needs more than {MISSER} agents");
    let fcfg = filter_config(s).unwrap();
    let mut agents: Vec<Agent> = (0..n as u32)
        .map(|i| Agent::new(agent_params(s, i).unwrap(), TrackFilter::new(fcfg)))
        .collect();
    let mut world = World::new(s);
    let mask = (1u64 << n) - 1;
    // The harness's own buffers, reused (not that it matters: only the agents' calls count).
    let mut z: Vec<Measurement> = Vec::new();
    let mut parts: Vec<Contribution> = Vec::new();
    let mut raw: Vec<(Vector2<f64>, Measurement)> = Vec::new();
    let mut states: Vec<PeerState> = Vec::new();
    let mut w = Window {
        allocs: vec![0; n],
        merges: 0,
        agent_steps: 0,
    };
    for k in 0..WARM_UP + WINDOW {
        let counted = k >= WARM_UP;
        world.observe_into(&mut z);
        parts.clear();
        raw.clear();
        for (i, a) in agents.iter_mut().enumerate() {
            let pose = world.robots()[i];
            let (r, c) = allocations(|| a.measure(k, pose, &z[i]));
            let (report, contribution) = r.unwrap_or_else(|e| panic!("agent {i} step {k}: {e}"));
            if counted {
                w.allocs[i] += c;
                w.merges += u32::from(i == MISSER && report.merged_omega.is_some());
            }
            if let Some(con) = contribution {
                parts.push(con);
                raw.push((pose.position(), z[i]));
            }
        }
        assert_eq!(parts.len(), n, "step {k}: every agent contributes");
        states.clear();
        for (i, a) in agents.iter_mut().enumerate() {
            let missed = k == MISS_STEP && i == MISSER;
            let (d, c) = allocations(|| a.decide(k, mask, &parts, &raw, missed));
            if counted {
                w.allocs[i] += c;
                w.agent_steps += 1;
                // The fallback command explains itself in a String; the window must not hit it.
                assert_eq!(d.guidance_error, None, "agent {i} step {k}");
                assert!(
                    d.answer.posterior.is_some() && d.answer.phase.is_finite(),
                    "agent {i} step {k}"
                );
            }
            world.set_command(i, d.answer.u1, d.answer.u2);
            states.push(d.as_peer_state(i as u32, k));
        }
        for (i, a) in agents.iter_mut().enumerate() {
            let ((), c) = allocations(|| states.iter().for_each(|st| a.observe_peer(*st)));
            if counted {
                w.allocs[i] += c;
            }
        }
        world.advance();
    }
    w
}

fn paper(n: usize) -> Scenario {
    load(embedded("paper").unwrap()).unwrap().with_agent_count(n)
}

fn assert_allocation_free(what: &str, w: &Window) {
    assert_eq!(w.agent_steps, WINDOW * w.allocs.len() as u64);
    assert!(
        w.allocs.iter().all(|&c| c == 0),
        "{what}: allocations per agent over {WINDOW} steps: {:?}",
        w.allocs
    );
    // The degraded path (peer tracks merged by covariance intersection) ran in the window.
    assert!(w.merges > 0, "{what}: agent {MISSER} never merged a peer track");
    eprintln!(
        "{what}: 0 allocations in {} agent-steps ({} with a track merge)",
        w.agent_steps, w.merges
    );
}

#[test]
fn steady_state_steps_of_eight_agents_do_not_allocate() {
    assert_allocation_free("paper, 8 agents, two-step", &run(&paper(8)));
}

#[test]
fn steady_state_steps_do_not_allocate_with_ekf_fusion() {
    let mut s = paper(8);
    s.estimator.fusion = FusionForm::Ekf;
    assert_allocation_free("paper, 8 agents, EKF", &run(&s));
}

#[test]
fn steady_state_steps_do_not_allocate_in_wind() {
    let s = load(embedded("four-robots-wind").unwrap()).unwrap().with_agent_count(6);
    assert_allocation_free("four-robots-wind, 6 agents", &run(&s));
}

/// The guaranteed pattern (erratum 12) bisects on the offset, evaluating the clearance many
/// times per step: its sample buffer lives on the stack.
#[test]
fn steady_state_steps_do_not_allocate_with_the_guaranteed_pattern() {
    let mut s = paper(8);
    s.guidance.pattern = PatternKind::Guaranteed;
    assert_allocation_free("paper, 8 agents, guaranteed pattern", &run(&s));
}

/// The null step of the IPC floor allocates nothing either: whatever the floor measures is the
/// shells' and iceoryx2's.
#[test]
fn null_steps_do_not_allocate() {
    use standoff_agents::step::{AgentStep, EstimatorStep, FuseInput, NullStep};
    use standoff_protocol::msg::{ESTIMATOR_ID, Obs};
    let s = paper(8);
    let mut agent = <NullStep as AgentStep>::build(&s, 3).unwrap();
    let mut estimator = <NullStep as EstimatorStep>::build(&s).unwrap();
    let parts = vec![Contribution::zero(); 8];
    let o = Obs {
        step: 0,
        agent: 3,
        flags: 3,
        pose: [0.0; 3],
        range: 300.0,
        bearing: 0.0,
    };
    let ((), c) = allocations(|| {
        for k in 0..WINDOW {
            let mine = agent.measure_obs(&Obs { step: k, ..o }).unwrap();
            let f = FuseInput {
                step: k,
                alive_mask: 0xff,
                parts: &parts,
                raw: &[],
                missed: false,
                rejected: 0,
            };
            let st = agent.answer(&f);
            let tr = estimator.track(&f).unwrap();
            assert!(mine.is_some() && st.step == k && tr.sender == ESTIMATOR_ID);
        }
    });
    assert_eq!(c, 0, "allocations of the null step over {WINDOW} steps");
}
