//! What the world shell steps: the truth of a run ([`World`]) or nothing at all ([`NullWorld`]).
//!
//! The shell is generic over [`Physics`] and monomorphised, so the IPC floor of `standoff
//! scale` (the null step) runs the very protocol of the swarm: the same services, messages,
//! sizes, wake-ups, deadlines and flow control, with the math taken out. The choice is made
//! once, at start, from `Expect::step`; nothing in the hot loop asks which one runs.
//!
//! [`NullWorld`] observes nothing (every observation and pose is zero, the messages keep
//! their size), integrates nothing (it only counts steps) and reports zeros as truth, so the
//! telemetry rows are zeros too. It draws no random numbers.

use standoff_core::kinematics::Pose;
use standoff_core::sensor::Measurement;
use standoff_protocol::msg::StepKind;
use standoff_protocol::scenario::Scenario;

use crate::world::World;

/// The truth the world shell steps (see the module doc). The call order per step is the
/// shell's: [`Physics::observe_into`] once, [`Physics::observe_ahead`] and
/// [`Physics::set_command`] as the answers come, [`Physics::advance`] once.
pub trait Physics {
    /// The step kind this physics is: the world admits only roles that run the same.
    const STEP: StepKind;

    /// The physics at t = 0 of a validated scenario.
    fn new(s: &Scenario) -> Self;

    /// Current step k.
    fn step(&self) -> u64;

    /// Current simulated time, s.
    fn time(&self) -> f64;

    /// Every robot's measurement at the current step into `out` (cleared first), in robot
    /// order ([`World::observe_into`]).
    fn observe_into(&mut self, out: &mut Vec<Measurement>);

    /// Robot `i`'s pose and measurement at the next step, once its command is in
    /// ([`World::observe_ahead`]).
    fn observe_ahead(&mut self, i: usize) -> Option<(Pose, Measurement)>;

    /// Holds robot `i`'s command over the next period ([`World::set_command`]).
    fn set_command(&mut self, i: usize, u1: f64, u2: f64);

    /// One period on ([`World::advance`]).
    fn advance(&mut self);

    /// Robot `i`'s true pose now.
    fn pose(&self, i: usize) -> Pose;

    /// Robot `i`'s held command `(u1, u2)`.
    fn command(&self, i: usize) -> (f64, f64);

    /// The true target `[x, y, vx, vy]`.
    fn target(&self) -> [f64; 4];
}

const ZERO_POSE: Pose = Pose {
    x: 0.0,
    y: 0.0,
    psi: 0.0,
};

impl Physics for World {
    const STEP: StepKind = StepKind::Full;

    fn new(s: &Scenario) -> Self {
        World::new(s)
    }

    fn step(&self) -> u64 {
        World::step(self)
    }

    fn time(&self) -> f64 {
        World::time(self)
    }

    fn observe_into(&mut self, out: &mut Vec<Measurement>) {
        World::observe_into(self, out);
    }

    fn observe_ahead(&mut self, i: usize) -> Option<(Pose, Measurement)> {
        World::observe_ahead(self, i)
    }

    fn set_command(&mut self, i: usize, u1: f64, u2: f64) {
        World::set_command(self, i, u1, u2);
    }

    fn advance(&mut self) {
        World::advance(self);
    }

    fn pose(&self, i: usize) -> Pose {
        self.robots().get(i).copied().unwrap_or(ZERO_POSE)
    }

    fn command(&self, i: usize) -> (f64, f64) {
        self.commands().get(i).copied().unwrap_or((0.0, 0.0))
    }

    fn target(&self) -> [f64; 4] {
        let t = World::target(self);
        [t[0], t[1], t[2], t[3]]
    }
}

/// The null step's world: a step counter and zeros (see the module doc).
#[derive(Debug, Clone)]
pub struct NullWorld {
    ts: f64,
    n: usize,
    step: u64,
}

impl NullWorld {
    /// The zero measurement: both components present, so an observation carries the flags and
    /// fields of a range-bearing one.
    pub const ZERO: Measurement = Measurement {
        range: Some(0.0),
        bearing: Some(0.0),
    };
}

impl Physics for NullWorld {
    const STEP: StepKind = StepKind::Null;

    fn new(s: &Scenario) -> Self {
        Self {
            ts: s.ts,
            n: s.agents.len(),
            step: 0,
        }
    }

    fn step(&self) -> u64 {
        self.step
    }

    fn time(&self) -> f64 {
        self.step as f64 * self.ts
    }

    fn observe_into(&mut self, out: &mut Vec<Measurement>) {
        out.clear();
        out.resize(self.n, Self::ZERO);
    }

    fn observe_ahead(&mut self, i: usize) -> Option<(Pose, Measurement)> {
        (i < self.n).then_some((ZERO_POSE, Self::ZERO))
    }

    fn set_command(&mut self, _i: usize, _u1: f64, _u2: f64) {}

    fn advance(&mut self) {
        self.step += 1;
    }

    fn pose(&self, _i: usize) -> Pose {
        ZERO_POSE
    }

    fn command(&self, _i: usize) -> (f64, f64) {
        (0.0, 0.0)
    }

    fn target(&self) -> [f64; 4] {
        [0.0; 4]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use standoff_protocol::scenario::{embedded, load};

    /// Drives a physics through `steps` steps the way the shell does, with every robot
    /// observed ahead; returns what it saw.
    fn drive<P: Physics>(s: &Scenario, steps: u64) -> Vec<(u64, Vec<Measurement>, Vec<Pose>)> {
        let mut p = P::new(s);
        let mut z = Vec::new();
        let mut seen = Vec::new();
        for _ in 0..steps {
            p.observe_into(&mut z);
            for i in 0..s.agents.len() {
                p.set_command(i, 20.0, 0.1);
                assert!(p.observe_ahead(i).is_some());
            }
            seen.push((p.step(), z.clone(), (0..s.agents.len()).map(|i| p.pose(i)).collect()));
            p.advance();
        }
        seen
    }

    #[test]
    fn the_null_world_counts_steps_and_sees_zeros() {
        let s = load(embedded("paper").unwrap()).unwrap().with_agent_count(3);
        let seen = drive::<NullWorld>(&s, 5);
        for (k, (step, z, poses)) in seen.iter().enumerate() {
            assert_eq!(*step, k as u64);
            assert_eq!(z, &vec![NullWorld::ZERO; 3]);
            assert!(poses.iter().all(|p| *p == ZERO_POSE));
        }
        let mut n = NullWorld::new(&s);
        n.advance();
        assert_eq!(n.time(), s.ts);
        assert_eq!(n.target(), [0.0; 4]);
        assert_eq!(n.observe_ahead(3), None);
        assert_eq!(NullWorld::STEP, StepKind::Null);
    }

    #[test]
    fn the_real_world_through_the_trait_is_the_world() {
        let s = load(embedded("paper").unwrap()).unwrap().with_agent_count(3);
        let through = drive::<World>(&s, 5);
        let mut w = World::new(&s);
        for (step, z, poses) in through {
            let mut direct = Vec::new();
            w.observe_into(&mut direct);
            assert_eq!((step, &z, &poses[..]), (w.step(), &direct, w.robots()));
            for i in 0..3 {
                w.set_command(i, 20.0, 0.1);
                w.observe_ahead(i);
            }
            w.advance();
        }
        assert_eq!(World::STEP, StepKind::Full);
    }
}
