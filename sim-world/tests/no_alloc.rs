//! The world's step loop allocates nothing in the steady state: `World::observe_into` (into a
//! reused buffer), `World::set_command`, `World::observe_ahead` and `World::advance` make no
//! call to the allocator.
//!
//! The counting allocator (per thread) is `tests/support/counting_alloc.rs`.

use standoff_core::sensor::Measurement;
use standoff_protocol::scenario::{Scenario, embedded, load};
use standoff_world::world::World;

#[path = "../../tests/support/counting_alloc.rs"]
mod counting_alloc;
use counting_alloc::allocations;

/// Steps the loop warm-up, then counts `window` steps of observe_into + set_command (+
/// observe_ahead for every other robot, as the one-barrier world does) + advance. The commands
/// vary with the step so that the robots turn and change speed.
fn allocations_in_window(s: &Scenario, window: u64) -> usize {
    let mut world = World::new(s);
    let n = s.agents.len();
    let mut z: Vec<Measurement> = Vec::new();
    let mut total = 0;
    for k in 0..10 + window {
        let ((), c) = allocations(|| {
            world.observe_into(&mut z);
            for i in 0..n {
                let turn = 0.01 * ((k as f64 * 0.1 + i as f64).sin());
                world.set_command(i, 18.0 + (i % 3) as f64, turn);
                if (i as u64 + k).is_multiple_of(2) {
                    let _ = world.observe_ahead(i);
                }
            }
            world.advance();
        });
        assert_eq!(z.len(), n);
        if k >= 10 {
            total += c;
        }
    }
    total
}

#[test]
fn steady_state_world_steps_do_not_allocate() {
    let paper = load(embedded("paper").unwrap()).unwrap();
    for (what, s) in [
        ("paper", paper.clone()),
        ("paper, 8 agents", paper.with_agent_count(8)),
        ("turning-target", load(embedded("turning-target").unwrap()).unwrap()),
    ] {
        assert_eq!(allocations_in_window(&s, 200), 0, "{what}");
        eprintln!("{what}: 0 allocations in 200 world steps");
    }
}

#[test]
fn observe_allocates_its_result_and_observe_into_does_not() {
    let s = load(embedded("paper").unwrap()).unwrap().with_agent_count(8);
    let mut world = World::new(&s);
    let (z, c) = allocations(|| world.observe());
    assert_eq!((z.len(), c), (8, 1), "observe: one Vec of exactly the robots' count");
    let mut buf = Vec::new();
    let ((), c) = allocations(|| world.observe_into(&mut buf));
    assert_eq!(c, 1, "first observe_into grows the empty buffer once");
    let ((), c) = allocations(|| world.observe_into(&mut buf));
    assert_eq!(c, 0);
}
