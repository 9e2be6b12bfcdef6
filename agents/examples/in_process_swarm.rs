//! The agents' pure step functions without any process or IPC: N agents and the world's truth
//! in one loop, as the compute floor of `standoff scale` runs them. Prints each agent's
//! position error and the phase-gap error every 50 s.
//!
//! `cargo run --release -p standoff-agents --example in_process_swarm -- 4`

use standoff_agents::agent::Agent;
use standoff_agents::config::{agent_params, filter_config};
use standoff_agents::filter::TrackFilter;
use standoff_core::phase;
use standoff_protocol::scenario::{embedded, load};
use standoff_world::world::World;

fn main() {
    let n: usize = std::env::args().nth(1).and_then(|a| a.parse().ok()).unwrap_or(4);
    let Some(text) = embedded("paper") else { return };
    let s = match load(text) {
        Ok(s) => s.with_agent_count(n),
        Err(e) => return eprintln!("{e:?}"),
    };
    let Ok(fcfg) = filter_config(&s) else { return };
    let mut agents: Vec<Agent> = (0..n as u32)
        .filter_map(|i| agent_params(&s, i))
        .map(|p| Agent::new(p, TrackFilter::new(fcfg)))
        .collect();
    let mut world = World::new(&s);
    let mask = (1u64 << n) - 1;
    for k in 0..=s.steps() {
        let z = world.observe();
        let poses = world.robots().to_vec();
        let mut parts = Vec::new();
        let mut raw = Vec::new();
        for (i, a) in agents.iter_mut().enumerate() {
            if let Ok((_, Some(c))) = a.measure(k, poses[i], &z[i]) {
                parts.push(c);
                raw.push((poses[i].position(), z[i]));
            }
        }
        let mut states = Vec::new();
        let mut line = Vec::new();
        for (i, a) in agents.iter_mut().enumerate() {
            let d = a.decide(k, mask, &parts, &raw, false);
            if let Some(g) = d.answer.posterior {
                let t = world.target();
                line.push(format!(
                    "{:6.1}",
                    (g.position()[0] - t[0]).hypot(g.position()[1] - t[1])
                ));
            }
            world.set_command(i, d.answer.u1, d.answer.u2);
            states.push(d.as_peer_state(i as u32, k));
        }
        for a in agents.iter_mut() {
            states.iter().for_each(|st| a.observe_peer(*st));
        }
        if k % 50 == 0 {
            let phases: Vec<f64> = states.iter().map(|s| s.phase).filter(|p| p.is_finite()).collect();
            let gap = phase::spacing_error(&phases).to_degrees();
            println!(
                "t = {:5.0} s  errors [m] {}  gap error {gap:5.1} deg",
                world.time(),
                line.join(" ")
            );
        }
        world.advance();
    }
}
