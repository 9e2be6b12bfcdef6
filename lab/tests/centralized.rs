//! With full communication every agent's estimate equals the centralised fusion of all
//! measurements. The agents run their pure step functions in the in-process harness (no IPC,
//! their messages through the wire types as in the swarm), fed by the world's truth; the
//! reference is written directly against the core's filter functions.
#![allow(non_snake_case)]

use standoff_core::estimation::{self, Contribution, CrlbPoint, CvModel, Gaussian};
use standoff_core::nalgebra::Vector2;
use standoff_core::sensor::{Measurement, SensorModel, SensorNoise};
use standoff_lab::harness::Harness;
use standoff_protocol::scenario::{embedded, load};

#[test]
fn every_agent_holds_the_centralised_estimate() {
    let s = load(embedded("paper").unwrap()).unwrap().with_agent_count(4);
    let mut h = Harness::new(&s).unwrap();
    let cv = CvModel::new(s.ts, s.estimator.q).unwrap();
    let noise = SensorNoise::from_degrees(s.sensor.sigma_range, s.sensor.sigma_bearing_deg);
    let mut central: Option<Gaussian> = None;
    let mut worst: f64 = 0.0;
    for k in 0..200u64 {
        h.measure(k);
        let raw: Vec<(Vector2<f64>, Measurement)> = h.observations().map(|(p, z)| (p.position(), z)).collect();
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
        h.fuse(k);
        let c = central.unwrap();
        for i in 0..h.len() {
            let g = h.decision(i).and_then(|d| d.answer.posterior.as_ref()).unwrap();
            let scale = c.cov().amax().max(1.0);
            let dm = (g.mean() - c.mean()).amax() / c.mean().amax().max(1.0);
            let dc = (g.cov() - c.cov()).amax() / scale;
            worst = worst.max(dm).max(dc);
            assert!(
                dm < 1e-9 && dc < 1e-9,
                "agent {i} step {k}: mean rel {dm:e}, cov rel {dc:e}"
            );
        }
        h.advance();
    }
    eprintln!("largest relative difference agent vs centralised over 200 steps: {worst:e}");
}
