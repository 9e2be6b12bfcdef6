//! The real shells with the null step, in one process: the world's shell, three agents and the
//! estimator, each on its own thread with its own iceoryx2 node (as separate processes would
//! have), run a short scenario to its end: every role exits `Exit::Ok` and every hello announces
//! the null step. (What the null messages carry through the inbox is `agents::step`'s unit
//! test; the processes of `standoff run --null-step` are `tests/tests/scale_smoke.rs`'s.)

use std::time::Duration;

use standoff_agents::shell::{run_agent, run_estimator};
use standoff_protocol::exit::Exit;
use standoff_protocol::msg::{self, StepKind};
use standoff_protocol::scenario::{embedded, load};
use standoff_protocol::service::{self, Qos, RunId};
use standoff_protocol::topic;
use standoff_world::shell::Expect;

#[test]
fn a_null_swarm_runs_through_the_real_shells() {
    let run = RunId::new(&format!("t{}nullswarm", std::process::id())).unwrap();
    let mut s = load(embedded("paper").unwrap()).unwrap().with_agent_count(3);
    s.duration = 20.0 * s.ts;
    let qos = Qos::for_swarm(s.agents.len());
    let node = service::create_node(&run, "observer").unwrap();
    let hellos = topic::HELLO.subscriber(&node, &run, &qos).unwrap();
    let wait = Duration::from_secs(30);
    let world = {
        let (run, s) = (run.clone(), s.clone());
        let expect = Expect {
            estimator: true,
            step: StepKind::Null,
            ..Expect::default()
        };
        std::thread::spawn(move || standoff_world::shell::run(&run, &s, expect).unwrap())
    };
    let agents: Vec<_> = (0..3)
        .map(|i| {
            let run = run.clone();
            std::thread::spawn(move || run_agent(&run, i, wait, StepKind::Null).unwrap())
        })
        .collect();
    let estimator = {
        let run = run.clone();
        std::thread::spawn(move || run_estimator(&run, wait, StepKind::Null).unwrap())
    };
    // Read while the roles run: the samples of a publisher that is gone are gone with it.
    let mut heard = 0u64;
    let mut read = || {
        while let Ok(Some(h)) = hellos.receive() {
            assert_eq!(
                StepKind::of_hello(&h),
                StepKind::Null,
                "hello of role {} sender {}",
                h.role,
                h.sender
            );
            heard |= 1u64 << if h.role == msg::role::ESTIMATOR { 63 } else { h.sender };
        }
    };
    while !world.is_finished() {
        read();
        std::thread::sleep(Duration::from_millis(5));
    }
    read();
    assert_eq!(world.join().unwrap(), Exit::Ok, "the world ran the scenario to its end");
    for a in agents {
        assert_eq!(a.join().unwrap(), Exit::Ok);
    }
    assert_eq!(estimator.join().unwrap(), Exit::Ok);
    assert_eq!(heard, 0b111 | 1 << 63, "every role said hello");
    drop(hellos);
    drop(node);
    assert!(
        service::remove_run_leftovers(&run).unwrap(),
        "a node of the run is left"
    );
    assert_eq!(service::shm_entries(&run), Vec::<String>::new());
}
