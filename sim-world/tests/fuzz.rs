//! Fuzzing of what the world takes from other processes: hellos (membership), every uplink
//! message through the relay's bounded buffer, and the commands of `State`s (the physics).
//!
//! Properties: no panic; a hello can only make a scenario agent take part, and only with the
//! world's step kind; the relay never holds more than its capacity and always lets the first
//! answer of each agent through; whatever commands arrive, the truth stays finite and every
//! robot within its vehicle's limits. Case counts: `tests/support/fuzz.rs`;
//! `docs/reliability.md`, "Fuzzing".

use proptest::prelude::*;
use standoff_protocol::msg::{Hello, StepKind, hello_flags, role};
use standoff_protocol::scenario::{embedded, load};
use standoff_world::membership::{Heard, Membership, Status};
use standoff_world::relay::{Kept, RelayBuffer};
use standoff_world::world::World;

#[path = "../../tests/support/fuzz.rs"]
mod fuzz;
use fuzz::{config, wild_f64, wild_u32, wild_u64};

fn any_hello() -> impl Strategy<Value = Hello> {
    (
        prop_oneof![1..5u32, any::<u32>()],
        wild_u32(),
        any::<u32>(),
        prop_oneof![Just(0u32), Just(hello_flags::NULL_STEP), any::<u32>()],
        wild_u64(),
    )
        .prop_map(|(role, sender, pid, flags, last_step)| Hello {
            role,
            sender,
            pid,
            flags,
            last_step,
        })
}

proptest! {
    #![proptest_config(config(16384))]

    /// Any hellos, admissions and silences, in any order, for a swarm of any size up to 64.
    #[test]
    fn membership_any_hellos(
        n in 0..=64usize,
        null in any::<bool>(),
        hellos in prop::collection::vec((any_hello(), 0..4u8, any::<u64>(), wild_u64()), 0..40),
    ) {
        let kind = StepKind::null_if(null);
        let mut m = Membership::new(n, kind, true, true);
        for (h, then, answered, k) in hellos {
            let heard = m.hello(&h);
            let theirs = StepKind::of_hello(&h);
            match heard {
                Heard::Agent(i) => {
                    prop_assert!(h.role == role::AGENT && (i as usize) < n && i == h.sender && theirs == kind);
                }
                Heard::Estimator => prop_assert!(h.role == role::ESTIMATOR && theirs == kind),
                Heard::Recorder => prop_assert!(h.role == role::RECORDER && theirs == kind),
                Heard::Mismatch { theirs: t, .. } => prop_assert!(t != kind),
                Heard::Ignored => {}
            }
            match then {
                0 => m.admit_at_start(),
                1 => {
                    let _ = m.admit_rejoiners();
                }
                2 => {
                    let _ = m.realtime_overdue(answered, k);
                }
                _ => {
                    let i = (k % 70) as usize;
                    let _ = m.silent(i, k, answered & 1 == 1, answered & 2 == 2);
                    let _ = m.to_probe(i);
                }
            }
            if n < 64 {
                prop_assert_eq!(m.alive_mask() >> n, 0, "an agent outside the scenario takes part");
            }
            for i in 0..n {
                if m.status(i) == Status::Alive {
                    prop_assert!(m.agent_pid(i).is_some(), "agent {} takes part without a hello", i);
                }
            }
            prop_assert_eq!(m.status(n + 5), Status::Lost);
        }
    }

    /// Any (step, sender) stream into the relay: bounded, and every scenario agent's first
    /// message for the current step is kept whatever came before it.
    #[test]
    fn relay_any_stream(
        n in 0..=64usize,
        extra in 0..16usize,
        msgs in prop::collection::vec((prop_oneof![wild_u64(), 0..4u64], wild_u32()), 0..200),
        current in 0..4u64,
    ) {
        let mut b = RelayBuffer::<(u64, u32)>::new(n, extra);
        let mut first = 0u64;
        let mut kept = 0usize;
        for &(step, sender) in &msgs {
            let k = b.push((step, sender), step, sender, current);
            let genuine_first = step == current && (sender as usize) < n && first & (1 << sender) == 0;
            if genuine_first {
                first |= 1 << sender;
                prop_assert_eq!(k, Kept::Primary);
            }
            if k != Kept::Dropped {
                kept += 1;
            }
        }
        let out = b.take(|m| *m);
        prop_assert_eq!(out.len(), kept);
        prop_assert!(out.len() <= n + extra);
        prop_assert!(out.is_sorted());
    }
}

proptest! {
    #![proptest_config(config(2048))]

    /// Any commands for any robot index, step after step: the truth stays finite and every
    /// robot flies within its limits (a forged or broken `State` cannot throw a robot to
    /// infinity; the vehicle saturates its commands, eq 2).
    #[test]
    fn world_any_commands(cmds in prop::collection::vec((0..6usize, wild_f64(), wild_f64()), 1..40)) {
        let s = load(embedded("paper").unwrap()).unwrap().with_agent_count(3);
        let mut w = World::new(&s);
        for (i, u1, u2) in cmds {
            let _ = w.observe();
            w.set_command(i, u1, u2);
            for (c, a) in w.commands().iter().zip(&s.agents) {
                prop_assert!(c.0 >= a.v_min && c.0 <= a.v_max && c.1.abs() <= a.omega_max, "{:?}", c);
            }
            w.advance();
            for p in w.robots() {
                prop_assert!(p.x.is_finite() && p.y.is_finite() && p.psi.is_finite(), "{:?}", p);
            }
            prop_assert!(w.target().iter().all(|v| v.is_finite()));
        }
    }
}

/// Regression (found by `world_any_commands`): the world held any finite command, so a `State`
/// with `u2 = 1e300` made the robot's heading infinite and its pose NaN for the rest of the
/// run (and `u1 = 1e300` threw it out of the simulation). The vehicle now saturates each
/// command at its limits. Without the clamp the pose below is NaN.
#[test]
fn a_command_beyond_the_vehicles_limits_is_saturated() {
    let s = load(embedded("paper").unwrap()).unwrap();
    let mut w = World::new(&s);
    let _ = w.observe();
    w.set_command(0, 1e300, 1e300);
    let a = &s.agents[0];
    assert_eq!(w.commands()[0], (a.v_max, a.omega_max));
    w.advance();
    let p = w.robots()[0];
    assert!(p.x.is_finite() && p.y.is_finite() && p.psi.is_finite(), "{p:?}");
    // A command within the limits is held as it is (bit for bit: runs stay the same).
    let _ = w.observe();
    w.set_command(1, 17.25, -0.125);
    assert_eq!(w.commands()[1], (17.25, -0.125));
}
