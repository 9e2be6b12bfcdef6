//! The simulated truth: target, wind, robots and sensors (pure; randomness from seeded ChaCha
//! streams derived from the scenario seed, one per purpose, so a seed gives identical bytes).
//!
//! Streams: the target's process noise is stream 1; robot i's sensor noise is stream 100 + i.
//! Every stream is drawn every step whatever happens to the processes (a killed agent's sensor
//! still draws), so faults never shift the noise another robot sees.
#![allow(non_snake_case)]

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use standoff_core::kinematics::{self, Pose};
use standoff_core::nalgebra::{Vector2, Vector4};
use standoff_core::sensor::{self, Measurement, NegativeRange, SensorModel, SensorNoise};
use standoff_protocol::scenario::{NegativeRangePolicy, Scenario, SensorKind};

/// Stream id of the target's process noise.
pub const STREAM_TARGET: u64 = 1;
/// Stream id of robot 0's sensor; robot i uses `STREAM_SENSOR + i`.
pub const STREAM_SENSOR: u64 = 100;

fn stream(seed: u64, id: u64) -> ChaCha8Rng {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    r.set_stream(id);
    r
}

fn normal2<R: Rng>(r: &mut R) -> [f64; 2] {
    [StandardNormal.sample(r), StandardNormal.sample(r)]
}

// The scenario-to-core mapping of the sensor; the agents crate has its own (the world may not
// depend on the agents, and the orphan rule keeps `From` impls out of both).
fn sensor_model(k: SensorKind) -> SensorModel {
    match k {
        SensorKind::RangeBearing => SensorModel::RangeBearing,
        SensorKind::Bearing => SensorModel::Bearing,
        SensorKind::Range => SensorModel::Range,
    }
}

fn negative_range(p: NegativeRangePolicy) -> NegativeRange {
    match p {
        NegativeRangePolicy::Keep => NegativeRange::Keep,
        NegativeRangePolicy::Clamp => NegativeRange::Clamp,
        NegativeRangePolicy::DropRange => NegativeRange::DropRange,
    }
}

fn sensor_noise(s: &Scenario) -> SensorNoise {
    SensorNoise::from_degrees(s.sensor.sigma_range, s.sensor.sigma_bearing_deg)
}

/// The truth of one run.
#[derive(Debug, Clone)]
pub struct World {
    ts: f64,
    substeps: u32,
    wind: Vector2<f64>,
    q_truth: f64,
    turn_rate: f64,
    model: SensorModel,
    noise: SensorNoise,
    negative: NegativeRange,
    step: u64,
    /// `[x, y, vx, vy]`.
    target: Vector4<f64>,
    robots: Vec<Pose>,
    commands: Vec<(f64, f64)>,
    rng_target: ChaCha8Rng,
    rng_sensor: Vec<ChaCha8Rng>,
}

impl World {
    /// The world at t = 0 of a validated scenario. Robots start at their `v0` and heading.
    pub fn new(s: &Scenario) -> Self {
        let robots: Vec<Pose> = s
            .agents
            .iter()
            .map(|a| Pose {
                x: a.position[0],
                y: a.position[1],
                psi: standoff_core::angle::wrap_2pi(a.heading_deg.to_radians()),
            })
            .collect();
        let commands = s.agents.iter().map(|a| (a.v0, 0.0)).collect();
        Self {
            ts: s.ts,
            substeps: s.substeps,
            wind: Vector2::new(s.wind.velocity[0], s.wind.velocity[1]),
            q_truth: s.target.q,
            turn_rate: s.target.turn_rate_deg.to_radians(),
            model: sensor_model(s.sensor.model),
            noise: sensor_noise(s),
            negative: negative_range(s.sensor.negative_range),
            step: 0,
            target: Vector4::new(
                s.target.position[0],
                s.target.position[1],
                s.target.velocity[0],
                s.target.velocity[1],
            ),
            rng_target: stream(s.seed, STREAM_TARGET),
            rng_sensor: (0..s.agents.len() as u64)
                .map(|i| stream(s.seed, STREAM_SENSOR + i))
                .collect(),
            robots,
            commands,
        }
    }

    /// Current step k.
    pub fn step(&self) -> u64 {
        self.step
    }

    /// Current simulated time `k * ts`.
    pub fn time(&self) -> f64 {
        self.step as f64 * self.ts
    }

    /// True target `[x, y, vx, vy]`.
    pub fn target(&self) -> Vector4<f64> {
        self.target
    }

    /// True robot poses.
    pub fn robots(&self) -> &[Pose] {
        &self.robots
    }

    /// Commands currently held.
    pub fn commands(&self) -> &[(f64, f64)] {
        &self.commands
    }

    /// Every robot's noisy measurement of the target at the current step (eq 6). Drawn for
    /// every robot every step (see the module doc).
    ///
    /// Allocates the returned `Vec`; a step loop reuses one buffer with [`World::observe_into`].
    pub fn observe(&mut self) -> Vec<Measurement> {
        let mut out = Vec::with_capacity(self.robots.len());
        self.observe_into(&mut out);
        out
    }

    /// [`World::observe`] into a caller's buffer: `out` is cleared and refilled with one
    /// measurement per robot, in robot order. Allocation-free once `out` has held as many
    /// measurements as there are robots, so the step loop (this, [`World::set_command`],
    /// [`World::advance`]) allocates nothing in the steady state.
    pub fn observe_into(&mut self, out: &mut Vec<Measurement>) {
        let t = Vector2::new(self.target[0], self.target[1]);
        out.clear();
        out.extend(self.robots.iter().zip(self.rng_sensor.iter_mut()).map(|(p, r)| {
            let d = normal2(r);
            sensor::simulate(self.model, &self.noise, self.negative, p.position(), t, d)
        }));
    }

    /// Holds a command for robot `i` over the next period (robots whose agent is silent keep
    /// their last command, as an autopilot would).
    pub fn set_command(&mut self, i: usize, u1: f64, u2: f64) {
        if let Some(c) = self.commands.get_mut(i)
            && u1.is_finite()
            && u2.is_finite()
        {
            *c = (u1, u2);
        }
    }

    /// Advances one period: robots by RK4 with the held commands (eq 1), the target by its
    /// exact constant-turn motion plus discrete white acceleration (eq 5's noise model).
    pub fn advance(&mut self) {
        for (p, (u1, u2)) in self.robots.iter_mut().zip(&self.commands) {
            *p = kinematics::integrate(p, *u1, *u2, self.wind, self.ts, self.substeps);
        }
        let (x, y, vx, vy) = (self.target[0], self.target[1], self.target[2], self.target[3]);
        let w = self.turn_rate;
        let dt = self.ts;
        let (nx, ny, nvx, nvy) = if w.abs() < 1e-12 {
            (x + vx * dt, y + vy * dt, vx, vy)
        } else {
            let (s, c) = (w * dt).sin_cos();
            (
                x + (vx * s - vy * (1.0 - c)) / w,
                y + (vy * s + vx * (1.0 - c)) / w,
                vx * c - vy * s,
                vx * s + vy * c,
            )
        };
        // Always draw, so the stream does not depend on q (a q = 0 run and a q > 0 run with the
        // same seed see the same sensor noise).
        let a = normal2(&mut self.rng_target);
        let sq = self.q_truth.sqrt();
        self.target = Vector4::new(
            nx + 0.5 * dt * dt * sq * a[0],
            ny + 0.5 * dt * dt * sq * a[1],
            nvx + dt * sq * a[0],
            nvy + dt * sq * a[1],
        );
        self.step += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use standoff_protocol::scenario::{embedded, load};

    #[test]
    fn same_seed_same_world_other_seed_other_noise() {
        let s = load(embedded("paper").unwrap()).unwrap();
        let mut a = World::new(&s);
        let mut b = World::new(&s);
        for _ in 0..20 {
            assert_eq!(a.observe(), b.observe());
            a.advance();
            b.advance();
        }
        let mut s2 = s.clone();
        s2.seed = 2;
        let mut c = World::new(&s2);
        assert_ne!(World::new(&s).observe(), c.observe());
    }

    #[test]
    fn observe_into_draws_what_observe_draws() {
        let s = load(embedded("paper").unwrap()).unwrap().with_agent_count(5);
        let mut a = World::new(&s);
        let mut b = World::new(&s);
        // A buffer holding stale entries of another length is cleared first.
        let mut buf = vec![Measurement::EMPTY; 9];
        for _ in 0..20 {
            b.observe_into(&mut buf);
            assert_eq!(a.observe(), buf);
            a.advance();
            b.advance();
        }
    }

    #[test]
    fn target_moves_at_constant_velocity_without_noise() {
        let s = load(embedded("paper").unwrap()).unwrap();
        let mut w = World::new(&s);
        for _ in 0..100 {
            w.advance();
        }
        assert!((w.target()[0] - 1000.0).abs() < 1e-9 && w.target()[1].abs() < 1e-12);
        assert!((w.time() - 100.0).abs() < 1e-12);
    }

    #[test]
    fn turning_target_keeps_its_speed() {
        let mut s = load(embedded("paper").unwrap()).unwrap();
        s.target.turn_rate_deg = 2.0;
        let mut w = World::new(&s);
        for _ in 0..180 {
            w.advance();
        }
        // 180 s at 2 deg/s is a full circle: back at the start, same velocity.
        assert!(
            w.target()[0].abs() < 1e-6 && w.target()[1].abs() < 1e-6,
            "{:?}",
            w.target()
        );
        assert!((w.target()[2] - 10.0).abs() < 1e-9);
    }
}
