//! From a validated scenario to the core's parameter types: the one place where the
//! scenario's enums and units meet the core's.
//!
//! Invariants: every function is a pure, total mapping of a scenario that passed
//! `standoff_protocol::scenario` validation (the fallible ones fail only on input that
//! validation refuses); units are converted here (degrees to radians) and nowhere else.
//!
//! Deliberately not here: the roles' own parameter types (`AgentParams`, `FilterConfig` in
//! `agents/src/config.rs`) and their enums (loiter pattern, fusion form), which the roles
//! assemble from these pieces.

use standoff_core::estimation::{CrlbPoint, CvModel, EstimationError, Gaussian};
use standoff_core::field::{FeedForward, GuidanceParams};
use standoff_core::kinematics::Limits;
use standoff_core::nalgebra::{Matrix4, Vector2, Vector4};
use standoff_core::phase::PhaseParams;
use standoff_core::sensor::{NegativeRange, SensorModel, SensorNoise};
use standoff_protocol::scenario::{AgentSpec, CrlbAt, FeedForwardKind, NegativeRangePolicy, Scenario, SensorKind};

/// The core's sensor model for a scenario's.
pub fn sensor_model(k: SensorKind) -> SensorModel {
    match k {
        SensorKind::RangeBearing => SensorModel::RangeBearing,
        SensorKind::Bearing => SensorModel::Bearing,
        SensorKind::Range => SensorModel::Range,
    }
}

/// The core's negative-range policy (erratum 10) for a scenario's.
pub fn negative_range(p: NegativeRangePolicy) -> NegativeRange {
    match p {
        NegativeRangePolicy::Keep => NegativeRange::Keep,
        NegativeRangePolicy::Clamp => NegativeRange::Clamp,
        NegativeRangePolicy::DropRange => NegativeRange::DropRange,
    }
}

/// The sensor noise in the core's units (the scenario gives the bearing in degrees).
pub fn sensor_noise(s: &Scenario) -> SensorNoise {
    SensorNoise::from_degrees(s.sensor.sigma_range, s.sensor.sigma_bearing_deg)
}

/// Where eq (24)'s Jacobian is evaluated (erratum 11).
pub fn crlb_point(c: CrlbAt) -> CrlbPoint {
    match c {
        CrlbAt::Predicted => CrlbPoint::Predicted,
        CrlbAt::OwnInverse => CrlbPoint::OwnInverse,
        CrlbAt::Converted => CrlbPoint::Converted,
    }
}

/// The filter's constant-velocity model (eq 5) with the scenario's period and intensity.
///
/// # Errors
/// [`EstimationError::InvalidParameter`] for a period or intensity validation refuses.
pub fn cv_model(s: &Scenario) -> Result<CvModel, EstimationError> {
    CvModel::new(s.ts, s.estimator.q)
}

/// The prior a filter starts from when its sensor cannot fix the target in one step (bearing
/// or range only): the scenario's cue with its position and velocity spreads. `None` for a
/// range-bearing sensor, which initialises from its first fused fix.
///
/// # Errors
/// [`EstimationError`] when the spreads do not make a covariance (validation refuses them).
pub fn prior(s: &Scenario) -> Result<Option<Gaussian>, EstimationError> {
    if sensor_model(s.sensor.model) == SensorModel::RangeBearing {
        return Ok(None);
    }
    let ps = s.estimator.prior_sigma.powi(2);
    let vs = s.estimator.init_sigma_v.powi(2);
    let p = s.estimator.prior_position;
    Gaussian::new(
        Vector4::new(p[0], p[1], 0.0, 0.0),
        Matrix4::from_diagonal(&Vector4::new(ps, ps, vs, vs)),
    )
    .map(Some)
}

/// A robot's speed and turn limits (eq 2).
pub fn limits(a: &AgentSpec) -> Limits {
    Limits {
        v_min: a.v_min,
        v_max: a.v_max,
        omega_max: a.omega_max,
    }
}

/// The core's heading feed-forward for a scenario's.
pub fn feedforward(f: FeedForwardKind) -> FeedForward {
    match f {
        FeedForwardKind::Analytic => FeedForward::Analytic,
        FeedForwardKind::Numeric => FeedForward::Numeric,
        FeedForwardKind::None => FeedForward::None,
    }
}

/// The guidance gains (eqs 4, 10). `r_d = 1`: the ellipse transform M carries the scale
/// (erratum 4).
pub fn guidance(s: &Scenario) -> GuidanceParams {
    GuidanceParams {
        r_d: 1.0,
        lambda: s.guidance.lambda,
        feedforward: feedforward(s.guidance.feedforward),
    }
}

/// The phase-control gains (eq 18), on the same unit ellipse as [`guidance`].
pub fn phase(s: &Scenario) -> PhaseParams {
    PhaseParams {
        k: s.guidance.k,
        r_d: 1.0,
    }
}

/// The known wind, m/s.
pub fn wind(s: &Scenario) -> Vector2<f64> {
    Vector2::new(s.wind.velocity[0], s.wind.velocity[1])
}

#[cfg(test)]
mod tests {
    use super::*;
    use standoff_protocol::scenario::{embedded, load};

    fn paper() -> Scenario {
        load(embedded("paper").expect("embedded paper scenario")).expect("valid")
    }

    #[test]
    fn the_paper_maps_to_the_core_units() {
        let s = paper();
        assert_eq!(sensor_model(s.sensor.model), SensorModel::RangeBearing);
        let n = sensor_noise(&s);
        assert_eq!(n.sigma_range, 200.0);
        assert_eq!(n.sigma_bearing, 5.0_f64.to_radians());
        assert_eq!(prior(&s), Ok(None), "a range-bearing sensor fixes the target itself");
        assert_eq!(guidance(&s).r_d, 1.0);
        assert_eq!(phase(&s).k, s.guidance.k);
        assert_eq!(limits(&s.agents[0]).v_max, s.agents[0].v_max);
        assert!(cv_model(&s).is_ok());
    }

    #[test]
    fn a_bearing_sensor_starts_from_the_cue() {
        let mut s = paper();
        s.sensor.model = SensorKind::Bearing;
        s.estimator.prior_position = [100.0, -50.0];
        let g = prior(&s).expect("a covariance").expect("a prior");
        assert_eq!((g.mean()[0], g.mean()[1], g.mean()[2]), (100.0, -50.0, 0.0));
        assert_eq!(g.cov()[(0, 0)], s.estimator.prior_sigma.powi(2));
        assert_eq!(g.cov()[(3, 3)], s.estimator.init_sigma_v.powi(2));
    }

    #[test]
    fn every_enum_maps_one_to_one() {
        use std::collections::BTreeSet;
        let models: BTreeSet<_> = [SensorKind::RangeBearing, SensorKind::Bearing, SensorKind::Range]
            .map(|k| format!("{:?}", sensor_model(k)))
            .into();
        assert_eq!(models.len(), 3);
        let policies: BTreeSet<_> = [
            NegativeRangePolicy::Keep,
            NegativeRangePolicy::Clamp,
            NegativeRangePolicy::DropRange,
        ]
        .map(|p| format!("{:?}", negative_range(p)))
        .into();
        assert_eq!(policies.len(), 3);
        let points: BTreeSet<_> = [CrlbAt::Predicted, CrlbAt::OwnInverse, CrlbAt::Converted]
            .map(|c| format!("{:?}", crlb_point(c)))
            .into();
        assert_eq!(points.len(), 3);
        let ffs: BTreeSet<_> = [
            FeedForwardKind::Analytic,
            FeedForwardKind::Numeric,
            FeedForwardKind::None,
        ]
        .map(|f| format!("{:?}", feedforward(f)))
        .into();
        assert_eq!(ffs.len(), 3);
    }
}
