//! With full communication every agent's estimate equals the centralised fusion of all
//! measurements. The agents run their pure step functions in-process (no IPC), fed by the
//! world's truth; the reference is written directly against the core's filter functions.
#![allow(non_snake_case)]

use standoff_agents::agent::Agent;
use standoff_agents::config::{agent_params, filter_config};
use standoff_agents::filter::TrackFilter;
use standoff_core::estimation::{self, Contribution, CrlbPoint, CvModel, Gaussian};
use standoff_core::nalgebra::Vector2;
use standoff_core::sensor::{Measurement, SensorModel};
use standoff_protocol::scenario::{embedded, load};
use standoff_world::world::World;

#[test]
fn every_agent_holds_the_centralised_estimate() {
    let s = load(embedded("paper").unwrap()).unwrap().with_agent_count(4);
    let n = s.agents.len();
    let fcfg = filter_config(&s).unwrap();
    let mut agents: Vec<Agent> = (0..n as u32)
        .map(|i| Agent::new(agent_params(&s, i).unwrap(), TrackFilter::new(fcfg)))
        .collect();
    let mut world = World::new(&s);
    let cv = CvModel::new(s.ts, s.estimator.q).unwrap();
    let noise = fcfg.noise;
    let mut central: Option<Gaussian> = None;
    let mask = (1u64 << n) - 1;
    let mut worst: f64 = 0.0;
    for k in 0..200u64 {
        let z = world.observe();
        let poses: Vec<_> = world.robots().to_vec();
        let mut parts = Vec::new();
        let mut raw: Vec<(Vector2<f64>, Measurement)> = Vec::new();
        for (i, a) in agents.iter_mut().enumerate() {
            let (_, c) = a.measure(k, poses[i], &z[i]).unwrap();
            parts.push(c.unwrap());
            raw.push((poses[i].position(), z[i]));
        }
        // The centralised reference: one filter, every raw measurement, core functions only.
        let prior = central.map(|g| estimation::predict(&g, &cv).unwrap());
        central = Some(match prior {
            None => {
                let (p, P) = estimation::first_fix(SensorModel::RangeBearing, &noise, &raw).unwrap();
                estimation::init_from_fix(p, &P, s.estimator.init_sigma_v).unwrap()
            }
            Some(prior) => {
                let cs: Vec<Contribution> = raw
                    .iter()
                    .map(|(robot, m)| {
                        estimation::contribution_two_step(&noise, *robot, m, prior.position(), CrlbPoint::Predicted)
                            .unwrap()
                    })
                    .collect();
                estimation::information_update(&prior, &Contribution::sum(&cs)).unwrap()
            }
        });
        let c = central.unwrap();
        let mut states = Vec::new();
        for (i, a) in agents.iter_mut().enumerate() {
            let d = a.decide(k, mask, &parts, &raw, false);
            states.push(d.as_peer_state(i as u32, k));
            let g = d.answer.posterior.unwrap();
            let scale = c.cov().amax().max(1.0);
            let dm = (g.mean() - c.mean()).amax() / c.mean().amax().max(1.0);
            let dc = (g.cov() - c.cov()).amax() / scale;
            worst = worst.max(dm).max(dc);
            assert!(
                dm < 1e-9 && dc < 1e-9,
                "agent {i} step {k}: mean rel {dm:e}, cov rel {dc:e}"
            );
            world.set_command(i, d.answer.u1, d.answer.u2);
        }
        // Peers' states arrive as in the swarm (tracks of fresh, "degraded" agents included, so
        // the covariance intersection of identical tracks is exercised too).
        for a in agents.iter_mut() {
            for st in &states {
                a.observe_peer(*st);
            }
        }
        world.advance();
    }
    eprintln!("largest relative difference agent vs centralised over 200 steps: {worst:e}");
}
