//! The simulated truth: target, wind, robots and sensors (pure; randomness from seeded ChaCha
//! streams derived from the scenario seed, one per purpose, so a seed gives identical bytes).
//!
//! Streams: the target's process noise is stream 1; robot i's sensor noise is stream 100 + i.
//! Every stream is drawn every step whatever happens to the processes (a killed agent's sensor
//! still draws), so faults never shift the noise another robot sees.
//!
//! A robot's next observation depends only on its own command, the target and its own stream,
//! so [`World::observe_ahead`] can integrate one robot and draw its next measurement as soon
//! as its command is in, before the other robots answer; [`World::advance`] and
//! [`World::observe_into`] then use what was drawn ahead. The results are bit-identical to
//! advancing everything at once (tested): each stream is still drawn once per step, in step
//! order, and the same arithmetic integrates each robot.
#![allow(non_snake_case)]

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
// The scenario's sensor means to the world what it means to the agents: one mapping.
use standoff_bridge::scenario::{negative_range, sensor_model, sensor_noise};
use standoff_core::kinematics::{self, Limits, Pose};
use standoff_core::nalgebra::{Vector2, Vector4};
use standoff_core::sensor::{self, Measurement, NegativeRange, SensorModel, SensorNoise};
use standoff_protocol::scenario::Scenario;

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
    /// Each robot's vehicle limits (eq 2): a command beyond them is saturated.
    limits: Vec<Limits>,
    rng_target: ChaCha8Rng,
    rng_sensor: Vec<ChaCha8Rng>,
    /// The target at step + 1, once something looked ahead ([`World::observe_ahead`]).
    next_target: Option<Vector4<f64>>,
    /// Per robot: its pose and measurement at step + 1, drawn ahead.
    ahead: Vec<Option<(Pose, Measurement)>>,
    /// Per robot: its measurement at the current step, drawn ahead during the previous one.
    drawn: Vec<Option<Measurement>>,
    /// This step's measurements were drawn ([`World::observe_into`]): robots may be observed
    /// ahead.
    observed: bool,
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
        let limits = s.agents.iter().map(standoff_bridge::scenario::limits).collect();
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
            next_target: None,
            ahead: vec![None; robots.len()],
            drawn: vec![None; robots.len()],
            observed: false,
            robots,
            commands,
            limits,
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
    ///
    /// A robot observed ahead during the previous step gets the measurement drawn then (its
    /// stream is not drawn again). Call it once per step: a second call draws the remaining
    /// streams again.
    pub fn observe_into(&mut self, out: &mut Vec<Measurement>) {
        let t = Vector2::new(self.target[0], self.target[1]);
        out.clear();
        let (model, noise, negative) = (self.model, &self.noise, self.negative);
        out.extend(
            self.robots
                .iter()
                .zip(self.rng_sensor.iter_mut())
                .zip(self.drawn.iter_mut())
                .map(|((p, r), drawn)| {
                    drawn.take().unwrap_or_else(|| {
                        let d = normal2(r);
                        sensor::simulate(model, noise, negative, p.position(), t, d)
                    })
                }),
        );
        self.observed = true;
    }

    /// Robot `i`'s pose and measurement at the next step, computed now from its held command
    /// (the next observation depends on nothing else that can still change). Integrates robot
    /// `i` and draws its next measurement once; later calls in the same step return the same
    /// values, and [`World::advance`] and the next [`World::observe_into`] use them. Its command
    /// is fixed from here to the end of the step ([`World::set_command`] ignores it). `None`
    /// when there is no robot `i`, or before this step's [`World::observe_into`] (robot `i`'s
    /// stream must be drawn in step order).
    pub fn observe_ahead(&mut self, i: usize) -> Option<(Pose, Measurement)> {
        if let Some(Some(a)) = self.ahead.get(i) {
            return Some(*a);
        }
        if !self.observed {
            return None;
        }
        let pose = self.robots.get(i)?;
        let (u1, u2) = self.commands[i];
        let next = kinematics::integrate(pose, u1, u2, self.wind, self.ts, self.substeps);
        let target = self.next_target();
        let d = normal2(&mut self.rng_sensor[i]);
        let z = sensor::simulate(
            self.model,
            &self.noise,
            self.negative,
            next.position(),
            Vector2::new(target[0], target[1]),
            d,
        );
        self.ahead[i] = Some((next, z));
        Some((next, z))
    }

    /// Holds a command for robot `i` over the next period (robots whose agent is silent keep
    /// their last command, as an autopilot would), saturated at the vehicle's limits as the
    /// vehicle would (eq 2; an agent's commands are within them already, so this changes only
    /// a broken or forged one). A non-finite command is ignored. Ignored too for a robot
    /// observed ahead this step ([`World::observe_ahead`]): it was integrated with the command
    /// it held then.
    pub fn set_command(&mut self, i: usize, u1: f64, u2: f64) {
        if self.ahead.get(i).is_some_and(Option::is_some) {
            return;
        }
        if let (Some(c), Some(l)) = (self.commands.get_mut(i), self.limits.get(i))
            && u1.is_finite()
            && u2.is_finite()
        {
            *c = l.clamp(u1, u2);
        }
    }

    /// The target at the next step (its motion plus process noise), drawn once per step.
    fn next_target(&mut self) -> Vector4<f64> {
        if let Some(t) = self.next_target {
            return t;
        }
        let t = self.propagate_target();
        self.next_target = Some(t);
        t
    }

    /// Advances one period: robots by RK4 with the held commands (eq 1), the target by its
    /// exact constant-turn motion plus discrete white acceleration (eq 5's noise model).
    /// Robots observed ahead ([`World::observe_ahead`]) move to the pose computed then.
    pub fn advance(&mut self) {
        for (((p, (u1, u2)), ahead), drawn) in self
            .robots
            .iter_mut()
            .zip(&self.commands)
            .zip(self.ahead.iter_mut())
            .zip(self.drawn.iter_mut())
        {
            match ahead.take() {
                Some((next, z)) => {
                    *p = next;
                    *drawn = Some(z);
                }
                None => *p = kinematics::integrate(p, *u1, *u2, self.wind, self.ts, self.substeps),
            }
        }
        self.observed = false;
        self.target = match self.next_target.take() {
            Some(t) => t,
            None => self.propagate_target(),
        };
        self.step += 1;
    }

    /// The target's next state: exact constant-turn motion plus discrete white acceleration.
    /// Draws the target stream once.
    fn propagate_target(&mut self) -> Vector4<f64> {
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
        Vector4::new(
            nx + 0.5 * dt * dt * sq * a[0],
            ny + 0.5 * dt * dt * sq * a[1],
            nvx + dt * sq * a[0],
            nvy + dt * sq * a[1],
        )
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

    /// Observing some robots ahead, in any order, with commands that change every step, gives
    /// bit for bit the poses, target and measurements of advancing everything at once.
    #[test]
    fn observing_ahead_changes_nothing_bit_for_bit() {
        let mut s = load(embedded("paper").unwrap()).unwrap().with_agent_count(6);
        s.target.q = 0.5;
        s.target.turn_rate_deg = 1.0;
        let mut a = World::new(&s);
        let mut b = World::new(&s);
        let (mut za, mut zb) = (Vec::new(), Vec::new());
        for k in 0..40u64 {
            a.observe_into(&mut za);
            b.observe_into(&mut zb);
            assert_eq!(za, zb, "step {k}");
            for i in 0..6 {
                let u = (
                    18.0 + (k as f64 + i as f64).sin(),
                    0.05 * ((k * 7 + i) % 5) as f64 - 0.1,
                );
                a.set_command(i as usize, u.0, u.1);
                b.set_command(i as usize, u.0, u.1);
            }
            // A different subset each step, visited in a rotating order, some twice.
            for j in 0..6u64 {
                let i = ((j + k) % 6) as usize;
                if (k >> (j % 3)) & 1 == 1 || (k + j) % 4 == 0 {
                    let first = b.observe_ahead(i).unwrap();
                    // Fixed once observed: a later command does not move it, a second look
                    // returns the same draw.
                    b.set_command(i, 99.0, 0.2);
                    assert_eq!(b.observe_ahead(i), Some(first));
                }
            }
            assert_eq!(a.commands(), b.commands(), "step {k}");
            a.advance();
            b.advance();
            assert_eq!(a.robots(), b.robots(), "step {k}");
            assert_eq!(a.target(), b.target(), "step {k}");
        }
        assert_eq!(b.observe_ahead(6), None);
        // Before the step's own draw, looking ahead would draw the streams out of order.
        assert_eq!(b.observe_ahead(0), None);
        b.observe_into(&mut zb);
        assert!(b.observe_ahead(0).is_some());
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
