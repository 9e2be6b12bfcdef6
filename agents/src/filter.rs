//! The decentralized target filter every agent and the estimator run (pure: no IO, no clock).
//!
//! One step k has two halves, matching the world's two ticks:
//! 1. [`TrackFilter::begin_step`]: merge peer tracks if this node is degraded (covariance
//!    intersection, conservative under unknown correlation), then predict to k. An agent then
//!    turns its own measurement into a [`Contribution`] linearised at that prediction
//!    ([`TrackFilter::contribution`]) and broadcasts it.
//! 2. [`TrackFilter::fuse`]: add the accepted contributions of step k (sorted by sender id, so
//!    the floating-point sum is the same on every node) to the prediction in information form.
//!
//! With latency 1 the halves of step k - 1 and k meet in one wake-up: [`TrackFilter::fuse`] of
//! k - 1 (everyone's information of k - 1), then [`TrackFilter::begin_step`] of k, the own
//! contribution of k, and [`TrackFilter::local`] for the guidance track (the prediction plus
//! the own information, leaving the filter as it is).
//!
//! With full communication every node fuses the same contributions into the same prediction, so
//! every agent holds the centralised estimate. A node that misses contributions is *degraded*
//! for [`DEGRADED_STEPS`] steps and pulls itself back towards its peers' tracks by covariance
//! intersection; it never adds a peer's *track* in information form, so no measurement is
//! counted twice. See `docs/fusion.md`.
//!
//! Once the node has a track, a step allocates nothing: the filter works on fixed-size
//! nalgebra types and on the caller's slices, and its errors carry no strings. Only the first
//! fix ([`estimation::first_fix`], called while there is no prediction) allocates, once per
//! initialisation. [`TrackFilter::begin_step`] is linear in the peer tracks it is given and
//! [`TrackFilter::fuse`] in the contributions (`agents/tests/no_alloc.rs` checks both claims
//! about allocation).
#![allow(non_snake_case)]

use standoff_core::estimation::{self, Contribution, CrlbPoint, CvModel, EstimationError, Gaussian};
use standoff_core::nalgebra::{Matrix2, Vector2};
use standoff_core::sensor::{Measurement, SensorModel, SensorNoise};

/// Steps a node stays degraded after it missed information (or rejoined).
pub const DEGRADED_STEPS: u64 = 10;

/// The longest gap, steps, a track is predicted across; an older track is dropped and the
/// node starts again as one without a track (a peer's track, the prior, the first fix). Such a
/// track carries nothing (the CV model's position variance grows with the gap cubed: with
/// q = 1 its standard deviation is 577 km after 10,000 s), and the prediction goes one
/// period at a time, so without the bound a step of 2^64 from a forged tick would never end.
pub const MAX_PREDICT_GAP: u64 = 10_000;

/// How measurements become information.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fusion {
    /// The paper's two steps (eqs 23-24) with the CRLB at the given point.
    TwoStep(CrlbPoint),
    /// Linearised raw measurement (EKF).
    Ekf,
}

/// Configuration of the filter, the same on every node of a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FilterConfig {
    /// Sensor model of the robots.
    pub model: SensorModel,
    /// Sensor noise.
    pub noise: SensorNoise,
    /// Measurement-to-information form.
    pub fusion: Fusion,
    /// The filter's CV model (eq 5).
    pub cv: CvModel,
    /// Initial velocity standard deviation, m/s.
    pub init_sigma_v: f64,
    /// Prior for sensors that cannot fix the target from one step (bearing, range only).
    pub prior: Option<Gaussian>,
    /// Merge peer tracks when degraded.
    pub track_exchange: bool,
}

/// A peer's track as received in its state message for step k-1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PeerTrack {
    /// Sender id.
    pub sender: u32,
    /// Step of the posterior.
    pub step: u64,
    /// The posterior.
    pub track: Gaussian,
    /// The peer says its own track is degraded.
    pub degraded: bool,
}

/// The filter state of one node.
#[derive(Debug, Clone)]
pub struct TrackFilter {
    cfg: FilterConfig,
    posterior: Option<(u64, Gaussian)>,
    prior: Option<Gaussian>,
    /// The step [`TrackFilter::begin_step`] last predicted to.
    prior_at: Option<u64>,
    degraded_until: u64,
}

/// What [`TrackFilter::begin_step`] did, for telemetry and logs.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BeginReport {
    /// A peer track was merged; the CI weight of the node's own track.
    pub merged_omega: Option<f64>,
    /// The node (re)initialised from a peer's track.
    pub adopted_from: Option<u32>,
}

impl TrackFilter {
    /// A node with no track yet, degraded until it has one.
    pub fn new(cfg: FilterConfig) -> Self {
        Self {
            cfg,
            posterior: None,
            prior: None,
            prior_at: None,
            degraded_until: 0,
        }
    }

    /// The configuration.
    pub fn config(&self) -> &FilterConfig {
        &self.cfg
    }

    /// The latest posterior and its step.
    pub fn posterior(&self) -> Option<&(u64, Gaussian)> {
        self.posterior.as_ref()
    }

    /// The prediction for the current step (after [`TrackFilter::begin_step`]).
    pub fn prior(&self) -> Option<&Gaussian> {
        self.prior.as_ref()
    }

    /// The step of the prediction (the last [`TrackFilter::begin_step`] that succeeded).
    pub fn prior_step(&self) -> Option<u64> {
        self.prior_at
    }

    /// Whether this node missed information recently.
    pub fn degraded(&self, step: u64) -> bool {
        self.posterior.is_none() || step < self.degraded_until
    }

    /// Marks the node degraded from `step` on (it missed a contribution or just rejoined).
    pub fn mark_degraded(&mut self, step: u64) {
        self.degraded_until = self.degraded_until.max(step.saturating_add(DEGRADED_STEPS));
    }

    /// Whether [`TrackFilter::begin_step`] for `step` will look at peer tracks (the track
    /// exchange is on and this node is, or is about to be marked, degraded); callers need to
    /// collect and check peer tracks only then.
    pub fn wants_peer_tracks(&self, step: u64) -> bool {
        let gap = self.posterior.is_some_and(|(s, _)| s.saturating_add(1) < step);
        self.cfg.track_exchange && (gap || self.degraded(step))
    }

    /// Whether [`TrackFilter::fuse`] will read the raw measurements: only a node without a
    /// prediction for the step does (its first fix, [`estimation::first_fix`]); callers may
    /// pass an empty list otherwise, and save building it every step.
    pub fn wants_raw(&self) -> bool {
        self.prior.is_none()
    }

    /// First half of step k: merge peer tracks when degraded, then predict to k.
    ///
    /// A posterior older than k-1 (the node was stopped or excluded while the world went on)
    /// marks the node degraded, and it takes the best non-degraded peer track of k-1 as it is,
    /// as a fresh node does, instead of its own stale one; only without such a track (a lone
    /// node, or every peer degraded) is its own predicted across the gap.
    ///
    /// # Errors
    /// [`EstimationError`] from the prediction or the intersection (the node then has no prior
    /// for this step and contributes nothing).
    pub fn begin_step(&mut self, step: u64, peers: &[PeerTrack]) -> Result<BeginReport, EstimationError> {
        let mut report = BeginReport::default();
        self.prior = None;
        self.prior_at = None;
        if let Some((s, _)) = self.posterior
            && s.saturating_add(1) < step
        {
            self.mark_degraded(step);
        }
        if self
            .posterior
            .is_some_and(|(s, _)| step.saturating_sub(s) > MAX_PREDICT_GAP)
        {
            self.posterior = None;
        }
        let want_peers = self.cfg.track_exchange && self.degraded(step);
        // Peer tracks of step-1 only: the same epoch as our own posterior.
        let mut best: Option<&PeerTrack> = None;
        if want_peers {
            for p in peers
                .iter()
                .filter(|p| !p.degraded && p.step.checked_add(1) == Some(step))
            {
                let better = match best {
                    None => true,
                    Some(b) => p.track.cov().trace() < b.track.cov().trace(),
                };
                if better {
                    best = Some(p);
                }
            }
        }
        let mut base = match (self.posterior, best) {
            // A fresh node, or one whose own track is older than the peer's (it was stopped or
            // excluded while the world went on): the peer's team track already holds every
            // contribution this node made before it fell behind, so it is taken as it is. A
            // stale track predicted across the gap would be worth nothing against it.
            (None, Some(p)) => {
                report.adopted_from = Some(p.sender);
                Some((p.step, p.track))
            }
            (Some((s, _)), Some(p)) if s < p.step => {
                report.adopted_from = Some(p.sender);
                Some((p.step, p.track))
            }
            (Some((s, own)), Some(p)) if s == p.step => {
                let (merged, omega) = estimation::covariance_intersection(&own, &p.track)?;
                report.merged_omega = Some(omega);
                Some((s, merged))
            }
            (own, _) => own,
        };
        if let Some((s, g)) = base.as_mut() {
            // Predict across any gap one period at a time (the CV model is per period).
            while *s < step {
                *g = estimation::predict(g, &self.cfg.cv)?;
                *s += 1;
            }
        }
        self.prior = base.map(|(_, g)| g);
        if self.prior.is_none() {
            self.prior = self.cfg.prior;
        }
        self.prior_at = Some(step);
        Ok(report)
    }

    /// The information of this node's own measurement at step k, linearised at the prediction.
    /// With no prediction yet (first step), the two-step form evaluates the CRLB at the robot's
    /// own inverted fix: the only point available.
    ///
    /// # Errors
    /// [`EstimationError`] when the measurement cannot be turned into information (empty,
    /// coincident with the robot, non-finite).
    pub fn contribution(&self, robot: Vector2<f64>, z: &Measurement) -> Result<Contribution, EstimationError> {
        let at = self.prior.map(|g| g.position());
        match (self.cfg.fusion, at) {
            (Fusion::TwoStep(point), Some(x)) if z.range.is_some() && z.bearing.is_some() => {
                estimation::contribution_two_step(&self.cfg.noise, robot, z, x, point)
            }
            // No prediction yet (first step, any fusion form): the robot's own inverted fix is the
            // only linearisation point; `fuse` re-linearises at the fused fix (first_fix).
            (_, None) if z.range.is_some() && z.bearing.is_some() => {
                let fix = standoff_core::sensor::invert(robot, z).map_err(EstimationError::from)?;
                estimation::contribution_two_step(&self.cfg.noise, robot, z, fix, CrlbPoint::OwnInverse)
            }
            // A bearing-only step of a range-bearing sensor (negative range dropped) or the
            // EKF form: linearise the raw measurement.
            (_, Some(x)) => estimation::contribution_ekf(self.cfg.model, &self.cfg.noise, robot, z, x),
            (_, None) => Err(EstimationError::Unobservable {
                what: "a single measurement without a prior",
            }),
        }
    }

    /// Second half of step k: fuse the accepted contributions (already sorted by sender id).
    /// With no prediction, the node initialises from the fused fix (eqs 25-26), which needs the
    /// contributions to fix the position.
    ///
    /// # Errors
    /// [`EstimationError`] when the update fails; the node then keeps its prediction as the
    /// posterior (no information is invented) and is marked degraded.
    ///
    /// `raw` holds the same contributors' raw measurements (robot position, measurement), in
    /// the same order, when [`TrackFilter::wants_raw`]; otherwise it is not read. A node
    /// without a prediction uses them to re-linearise every first
    /// measurement at the fused fix ([`estimation::first_fix`]): a fix whose CRLBs were
    /// evaluated at each robot's own noisy inversion is grossly over-confident (erratum 11).
    pub fn fuse(
        &mut self,
        step: u64,
        parts: &[Contribution],
        raw: &[(Vector2<f64>, Measurement)],
        missed: bool,
    ) -> Result<Gaussian, EstimationError> {
        if missed {
            self.mark_degraded(step);
        }
        let post = self.update(parts, raw);
        let post = match post {
            Ok(g) => g,
            Err(e) => {
                self.mark_degraded(step);
                match self.prior {
                    Some(prior) => prior,
                    None => return Err(e),
                }
            }
        };
        if self.posterior.is_none() {
            // A fresh node is degraded for a while so that it re-synchronises with its peers.
            self.mark_degraded(step);
        }
        self.posterior = Some((step, post));
        Ok(post)
    }

    /// The prediction for the current step updated with `parts` (sorted by sender id); with no
    /// prediction, the fused fix of their raw measurements `raw` (eqs 25-26). Changes nothing.
    fn update(&self, parts: &[Contribution], raw: &[(Vector2<f64>, Measurement)]) -> Result<Gaussian, EstimationError> {
        let total = Contribution::sum(parts);
        match self.prior {
            Some(prior) if parts.is_empty() => Ok(prior),
            Some(prior) => estimation::information_update(&prior, &total),
            None => estimation::first_fix(self.cfg.model, &self.cfg.noise, raw)
                .or_else(|_| estimation::fuse_fix(&total))
                .and_then(|(p, P)| estimation::init_from_fix(p, &P, self.cfg.init_sigma_v)),
        }
    }

    /// The guidance track of latency 1: the prediction for the current step with this node's
    /// own information of the step added (its peers' arrives a period later), or without a
    /// prediction its own fix. The filter's state is not changed: the team track fuses
    /// everyone's information of the step when it arrives ([`TrackFilter::fuse`]).
    ///
    /// # Errors
    /// [`EstimationError`] when there is neither a prediction nor an own fix.
    pub fn local(
        &self,
        own: Option<(&Contribution, (Vector2<f64>, Measurement))>,
    ) -> Result<Gaussian, EstimationError> {
        match own {
            Some((c, raw)) => self.update(std::slice::from_ref(c), &[raw]),
            None => self.update(&[], &[]),
        }
    }

    /// The position covariance of the current posterior.
    pub fn position_cov(&self) -> Option<Matrix2<f64>> {
        self.posterior.map(|(_, g)| g.position_cov())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config;
    use standoff_core::estimation::Gaussian;
    use standoff_core::nalgebra::{Matrix4, Vector4};
    use standoff_protocol::scenario::{embedded, load};
    use standoff_world::world::World;

    /// One centralized step k of `f` with every robot's measurement `raw`.
    fn step(f: &mut TrackFilter, k: u64, raw: &[(Vector2<f64>, Measurement)]) {
        f.begin_step(k, &[]).expect("predicts");
        let parts: Vec<_> = raw.iter().filter_map(|(p, z)| f.contribution(*p, z).ok()).collect();
        let raw = if f.wants_raw() { raw } else { &[] };
        f.fuse(k, &parts, raw, false).expect("fuses");
    }

    /// Two nodes run the centralized filter on the same world; node 1 is stopped at step
    /// `stop` while node 0 goes on to `back - 1`. Returns both.
    fn stopped_and_back(stop: u64, back: u64) -> (TrackFilter, TrackFilter) {
        let s = load(embedded("paper").expect("paper")).expect("valid");
        let cfg = config::filter_config(&s).expect("filter");
        let mut world = World::new(&s);
        let (mut a, mut b) = (TrackFilter::new(cfg), TrackFilter::new(cfg));
        for k in 0..back {
            let z = world.observe();
            let raw: Vec<_> = world.robots().iter().zip(&z).map(|(p, z)| (p.position(), *z)).collect();
            step(&mut a, k, &raw);
            if k < stop {
                step(&mut b, k, &raw);
            }
            world.advance();
        }
        (a, b)
    }

    /// A node back from a long stop takes its healthy peer's current track as it is (the peer
    /// holds every contribution the node made before it stopped), not its own track predicted
    /// across 480 missed steps: its prediction for the step is the peer's, bit for bit.
    /// (Before the fix the peer's track was ignored because it was not of the own track's
    /// step, and the prior was the stale track dead-reckoned: position sigma of kilometres.)
    #[test]
    fn a_node_back_from_a_stop_takes_the_peers_current_track() {
        let (stop, back) = (20, 500);
        let (mut peer, mut node) = stopped_and_back(stop, back);
        let (s, track) = *peer.posterior().expect("the peer has a track");
        assert_eq!(s, back - 1);
        assert_eq!(node.posterior().map(|p| p.0), Some(stop - 1));
        assert!(
            node.wants_peer_tracks(back),
            "a node with a gap reads its peers' tracks"
        );
        let offer = PeerTrack {
            sender: 0,
            step: s,
            track,
            degraded: false,
        };
        let report = node.begin_step(back, &[offer]).expect("begins");
        assert_eq!(report.adopted_from, Some(0));
        peer.begin_step(back, &[]).expect("predicts");
        assert_eq!(node.prior(), peer.prior(), "the peer's track, predicted one period");
        assert!(
            node.degraded(back),
            "and it stays degraded a while, to merge with its peers"
        );
    }

    /// Without a healthy peer's track (a lone node, or every peer degraded) the node has only
    /// its own: it is predicted across the gap.
    #[test]
    fn without_a_peer_track_the_own_is_predicted_across_the_gap() {
        let (stop, back) = (20, 60);
        let (peer, mut node) = stopped_and_back(stop, back);
        let (s, track) = *peer.posterior().expect("a track");
        let degraded = PeerTrack {
            sender: 0,
            step: s,
            track,
            degraded: true,
        };
        let mut own = node.posterior().expect("own").1;
        for _ in (stop - 1)..back {
            own = estimation::predict(&own, &node.config().cv).expect("predicts");
        }
        let report = node.begin_step(back, &[degraded]).expect("begins");
        assert_eq!(report, BeginReport::default());
        assert_eq!(node.prior(), Some(&own));
    }

    fn filter_with_track_at(step: u64) -> TrackFilter {
        let s = load(embedded("paper").unwrap()).unwrap();
        let mut f = TrackFilter::new(crate::config::filter_config(&s).unwrap());
        let g = Gaussian::new(Vector4::zeros(), Matrix4::identity() * 100.0).unwrap();
        f.posterior = Some((step, g));
        f
    }

    /// Regression (found by `agents/tests/fuzz.rs`, `agent_step_any_inputs`): a step far
    /// beyond the track (a forged tick or observation of step 2^64 - 1) was predicted to one
    /// period at a time, so the agent and the estimator never came back from it. Now a track
    /// older than `MAX_PREDICT_GAP` steps is dropped. Without the bound the first assertion
    /// fails (the track predicted across the gap is the prior) and the `u64::MAX` step hangs.
    #[test]
    fn a_step_beyond_the_longest_gap_drops_the_track_instead_of_predicting_to_it() {
        let mut f = filter_with_track_at(5);
        f.begin_step(5 + MAX_PREDICT_GAP + 1, &[]).unwrap();
        assert_eq!((f.posterior(), f.prior()), (None, f.config().prior.as_ref()));
        let mut f = filter_with_track_at(5);
        f.begin_step(u64::MAX, &[]).unwrap();
        assert!(f.posterior().is_none() && f.degraded(u64::MAX - 1));
        // Within the bound the track is predicted across the gap, as before.
        let mut f = filter_with_track_at(5);
        f.begin_step(5 + MAX_PREDICT_GAP, &[]).unwrap();
        assert!(f.posterior().is_some() && f.prior().is_some());
        // A track of the last step there is: no step arithmetic wraps (with overflow checks,
        // `cargo test` without `--release`, each of these panicked).
        let mut f = filter_with_track_at(u64::MAX);
        assert!(!f.wants_peer_tracks(u64::MAX));
        f.mark_degraded(u64::MAX);
        f.begin_step(u64::MAX, &[]).unwrap();
    }
}
