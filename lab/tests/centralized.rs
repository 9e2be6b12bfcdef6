//! With full communication every agent's team track equals the centralised fusion of all
//! measurements, with either latency. The agents run their pure step functions in the
//! in-process harness (no IPC, their messages through the wire types as in the swarm), fed by
//! the world's truth; the reference is written directly against the core's filter functions.
#![allow(non_snake_case)]

use standoff_core::estimation::{self, Contribution, CrlbPoint, CvModel, Gaussian};
use standoff_core::nalgebra::Vector2;
use standoff_core::sensor::{Measurement, SensorModel, SensorNoise};
use standoff_lab::harness::Harness;
use standoff_protocol::scenario::{Scenario, embedded, load};

const STEPS: u64 = 200;
const TOL: f64 = 1e-9;

/// The centralised filter: one node that receives every raw measurement at once.
struct Central {
    cv: CvModel,
    noise: SensorNoise,
    init_sigma_v: f64,
}

impl Central {
    fn new(s: &Scenario) -> Self {
        Self {
            cv: CvModel::new(s.ts, s.estimator.q).unwrap(),
            noise: SensorNoise::from_degrees(s.sensor.sigma_range, s.sensor.sigma_bearing_deg),
            init_sigma_v: s.estimator.init_sigma_v,
        }
    }

    fn predict(&self, g: &Gaussian) -> Gaussian {
        estimation::predict(g, &self.cv).unwrap()
    }

    /// `prior` (of the step) updated with `raw`, or without a prior the fused fix of `raw`.
    fn update(&self, prior: Option<Gaussian>, raw: &[(Vector2<f64>, Measurement)]) -> Gaussian {
        match prior {
            None => {
                let (p, P) = estimation::first_fix(SensorModel::RangeBearing, &self.noise, raw).unwrap();
                estimation::init_from_fix(p, &P, self.init_sigma_v).unwrap()
            }
            Some(prior) => {
                let cs: Vec<Contribution> = raw
                    .iter()
                    .map(|(robot, m)| {
                        estimation::contribution_two_step(
                            &self.noise,
                            *robot,
                            m,
                            prior.position(),
                            CrlbPoint::Predicted,
                        )
                        .unwrap()
                    })
                    .collect();
                estimation::information_update(&prior, &Contribution::sum(&cs)).unwrap()
            }
        }
    }
}

/// The larger of the relative differences of mean and covariance (each scaled by the
/// reference's largest entry, at least 1).
fn rel(g: &Gaussian, c: &Gaussian) -> f64 {
    let dm = (g.mean() - c.mean()).amax() / c.mean().amax().max(1.0);
    let dc = (g.cov() - c.cov()).amax() / c.cov().amax().max(1.0);
    dm.max(dc)
}

fn observations(h: &Harness) -> Vec<(Vector2<f64>, Measurement)> {
    h.observations().map(|(p, z)| (p.position(), z)).collect()
}

/// Latency 0: the team track of k (the decision's posterior) is the centralised filter's of k.
#[test]
fn every_agent_holds_the_centralised_estimate() {
    let s = load(embedded("paper-original").unwrap()).unwrap().with_agent_count(4);
    assert_eq!(s.comms.latency, 0);
    let mut h = Harness::new(&s).unwrap();
    let ref_ = Central::new(&s);
    let mut central: Option<Gaussian> = None;
    let mut worst: f64 = 0.0;
    for k in 0..STEPS {
        h.measure(k);
        // The centralised reference: one filter, every raw measurement, core functions only.
        let prior = central.map(|g| ref_.predict(&g));
        let c = ref_.update(prior, &observations(&h));
        central = Some(c);
        h.fuse(k);
        for i in 0..h.len() {
            let d = h.decision(i).unwrap();
            let g = d.answer.posterior.as_ref().unwrap();
            let d_post = rel(g, &c);
            assert!(d_post < TOL, "agent {i} step {k}: relative difference {d_post:e}");
            assert_eq!(d.answer.team.map(|(s, g)| (s, rel(&g, &c) < TOL)), Some((k, true)));
            worst = worst.max(d_post);
        }
        let (e_step, e) = h.estimator_track().unwrap();
        assert_eq!(*e_step, k);
        let d_est = rel(e, &c);
        assert!(d_est < TOL, "estimator step {k}: relative difference {d_est:e}");
        worst = worst.max(d_est);
        h.advance();
    }
    eprintln!("latency 0: largest relative difference agent/estimator vs centralised over {STEPS} steps: {worst:e}");
}

/// Latency 1: at step k every agent's team track (and the estimator's) is the centralised
/// filter's of k - 1, and its guidance track is the centralised prior of k updated with its
/// own measurement of k only (with no prior, at k = 0, its own fix).
#[test]
fn with_latency_1_every_team_track_is_the_centralised_estimate_of_the_step_before() {
    let s = load(embedded("paper").unwrap()).unwrap().with_agent_count(4);
    assert_eq!(s.comms.latency, 1);
    let mut h = Harness::new(&s).unwrap();
    let ref_ = Central::new(&s);
    // The centralised filter's posterior of k - 1.
    let mut central: Option<Gaussian> = None;
    let (mut worst_team, mut worst_est, mut worst_guide): (f64, f64, f64) = (0.0, 0.0, 0.0);
    for k in 0..STEPS {
        h.step(k);
        let raw = observations(&h);
        for i in 0..h.len() {
            let team = h.decision(i).unwrap().answer.team;
            match (central, team) {
                (None, None) => {}
                (Some(c), Some((team_step, g))) => {
                    assert_eq!(team_step + 1, k, "agent {i}: the team track of step {k}");
                    let d = rel(&g, &c);
                    assert!(d < TOL, "agent {i} step {k}: team track relative difference {d:e}");
                    worst_team = worst_team.max(d);
                }
                (c, t) => panic!("agent {i} step {k}: team track {t:?}, centralised {c:?}"),
            }
        }
        match (central, h.estimator_track()) {
            (None, None) => {}
            (Some(c), Some((e_step, e))) => {
                assert_eq!(e_step + 1, k, "the estimator's track of step {k}");
                let d = rel(e, &c);
                assert!(d < TOL, "estimator step {k}: relative difference {d:e}");
                worst_est = worst_est.max(d);
            }
            (c, e) => panic!("estimator step {k}: track {e:?}, centralised {c:?}"),
        }
        let prior = central.map(|g| ref_.predict(&g));
        for (i, own) in raw.iter().enumerate() {
            let want = ref_.update(prior, std::slice::from_ref(own));
            let g = h.decision(i).unwrap().answer.posterior.unwrap();
            let d = rel(&g, &want);
            assert!(d < TOL, "agent {i} step {k}: guidance track relative difference {d:e}");
            worst_guide = worst_guide.max(d);
        }
        central = Some(ref_.update(prior, &raw));
        h.advance();
    }
    eprintln!(
        "latency 1: largest relative difference vs centralised over {STEPS} steps: \
         team {worst_team:e}, estimator {worst_est:e}, guidance {worst_guide:e}"
    );
}
