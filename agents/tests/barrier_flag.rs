//! The `READS_PEER_TRACKS` flag an agent puts in its state of step k tells the world whether
//! the agent's measurement of step k + 1 will read its peers' tracks of step k (and so must
//! wait for the state relay), or may start as soon as its observation arrives. The flag is
//! checked against what the next measurement actually does: an unflagged agent never merges
//! or adopts a peer track, a flagged one merges a healthy peer's track when it has one.

use standoff_agents::agent::Agent;
use standoff_agents::config::{agent_params, filter_config};
use standoff_agents::filter::{DEGRADED_STEPS, TrackFilter};
use standoff_protocol::msg::state_flags;
use standoff_protocol::scenario::{embedded, load};
use standoff_world::world::World;

#[test]
fn the_flag_says_whether_the_next_measurement_reads_peer_tracks() {
    let s = load(embedded("paper").unwrap()).unwrap().with_agent_count(3);
    let n = s.agents.len();
    let fcfg = filter_config(&s).unwrap();
    assert!(fcfg.track_exchange, "the paper scenario exchanges tracks");
    let mut agents: Vec<Agent> = (0..n as u32)
        .map(|i| Agent::new(agent_params(&s, i).unwrap(), TrackFilter::new(fcfg)))
        .collect();
    let mut world = World::new(&s);
    let mask = (1u64 << n) - 1;
    // Agent 1 misses a contribution at step 40 and is degraded for a while after.
    let miss = 40u64;
    let mut flagged: Vec<Option<bool>> = vec![None; n];
    let (mut merges, mut unflagged_steps, mut flagged_early) = (0u64, 0u64, 0u64);
    for k in 0..80u64 {
        let z = world.observe();
        let poses = world.robots().to_vec();
        let mut parts = Vec::new();
        let mut raw = Vec::new();
        for (i, a) in agents.iter_mut().enumerate() {
            let (report, c) = a.measure(k, poses[i], &z[i]).unwrap();
            let touched = report.merged_omega.is_some() || report.adopted_from.is_some();
            match flagged[i] {
                Some(false) => {
                    unflagged_steps += 1;
                    assert!(!touched, "agent {i} step {k}: merged a peer track it did not flag");
                }
                // After the start-up (every peer degraded), a flagged agent has healthy peers
                // to merge with.
                Some(true) if k > 20 => {
                    assert!(touched, "agent {i} step {k}: flagged but merged nothing");
                    merges += 1;
                }
                Some(true) => flagged_early += 1,
                None => {}
            }
            parts.push((i, c.unwrap()));
            raw.push((poses[i].position(), z[i]));
        }
        let mut states = Vec::new();
        for (i, a) in agents.iter_mut().enumerate() {
            let missed = i == 1 && k == miss;
            // The one that misses lost agent 2's contribution.
            let heard = if missed { 2 } else { n };
            let mine: Vec<_> = parts[..heard].iter().map(|(_, c)| *c).collect();
            let raw_i = &raw[..heard];
            let d = a.decide(k, mask, &mine, raw_i, missed);
            let wire = d.to_wire(k, i as u32, 0);
            assert_eq!(
                wire.flags & state_flags::READS_PEER_TRACKS != 0,
                d.answer.reads_peer_tracks,
                "the wire carries the flag"
            );
            flagged[i] = Some(d.answer.reads_peer_tracks);
            states.push(d.as_peer_state(i as u32, k));
            world.set_command(i, d.answer.u1, d.answer.u2);
        }
        for a in agents.iter_mut() {
            for st in &states {
                a.observe_peer(*st);
            }
        }
        world.advance();
    }
    // Both cases happened as the filter's rule says. A node is degraded for DEGRADED_STEPS
    // steps from its first fix (step 0) or its miss (step 40), and flags the steps whose next
    // one is still degraded: steps 0..=8 for every agent at the start, 40..=48 for agent 1,
    // which then merges at 41..=49. Every other one of the 79 x 3 agent-steps after the
    // first was unflagged.
    let d = DEGRADED_STEPS - 1;
    assert_eq!(merges, d, "agent 1's merges after its miss");
    assert_eq!(flagged_early, 3 * d, "the fresh agents' flagged steps");
    assert_eq!(unflagged_steps, 79 * 3 - merges - flagged_early);
}
