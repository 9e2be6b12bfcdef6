//! The swarm's pure step functions without any process or IPC: N agents, the estimator and
//! the world's truth in one loop (`standoff_lab::harness`, as the compute floor of
//! `standoff scale` runs them), with the scenario's `[comms] latency`. Prints each agent's
//! position error (of its guidance track) and the phase-gap error every 50 s.
//!
//! `cargo run --release -p standoff-lab --example in_process_swarm -- 4` (the `paper`
//! scenario, latency 1); `... -- 4 paper-original` for the paper's instant fusion (latency 0).

use standoff_core::phase;
use standoff_lab::harness::Harness;
use standoff_protocol::scenario::{embedded, load};

fn main() {
    let n: usize = std::env::args().nth(1).and_then(|a| a.parse().ok()).unwrap_or(4);
    let name = std::env::args().nth(2).unwrap_or_else(|| "paper".into());
    let Some(text) = embedded(&name) else {
        return eprintln!("no embedded scenario {name}");
    };
    let s = match load(text) {
        Ok(s) => s.with_agent_count(n),
        Err(e) => return eprintln!("{e:?}"),
    };
    println!("{name}: {n} agents, latency {}", s.comms.latency);
    let mut h = match Harness::new(&s) {
        Ok(h) => h,
        Err(e) => return eprintln!("{e:#}"),
    };
    for k in 0..=s.steps() {
        h.step(k);
        if k % 50 == 0 {
            let t = h.world().target();
            let decisions: Vec<_> = (0..h.len()).filter_map(|i| h.decision(i)).collect();
            let errors: Vec<String> = decisions
                .iter()
                .filter_map(|d| d.answer.posterior.as_ref())
                .map(|g| format!("{:6.1}", (g.position()[0] - t[0]).hypot(g.position()[1] - t[1])))
                .collect();
            let phases: Vec<f64> = decisions
                .iter()
                .map(|d| d.answer.phase)
                .filter(|p| p.is_finite())
                .collect();
            let gap = phase::spacing_error(&phases).to_degrees();
            println!(
                "t = {:5.0} s  errors [m] {}  gap error {gap:5.1} deg",
                h.world().time(),
                errors.join(" ")
            );
        }
        h.advance();
    }
}
