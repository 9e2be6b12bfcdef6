//! From the validated scenario to the pure parameters of filter and agent: the one place where
//! the protocol's enums meet the core's.

use standoff_core::estimation::{self, CrlbPoint, CvModel, EstimationError, Gaussian};
use standoff_core::field::{FeedForward, GuidanceParams};
use standoff_core::kinematics::Limits;
use standoff_core::nalgebra::{Matrix4, Vector2, Vector4};
use standoff_core::phase::PhaseParams;
use standoff_core::sensor::{NegativeRange, SensorModel, SensorNoise};
use standoff_protocol::scenario::{
    CrlbAt, FeedForwardKind, FusionForm, NegativeRangePolicy, PatternKind, Scenario, SensorKind,
};

use crate::agent::{AgentParams, Pattern};
use crate::filter::{FilterConfig, Fusion};

/// The core's sensor model for a scenario's.
pub fn sensor_model(k: SensorKind) -> SensorModel {
    match k {
        SensorKind::RangeBearing => SensorModel::RangeBearing,
        SensorKind::Bearing => SensorModel::Bearing,
        SensorKind::Range => SensorModel::Range,
    }
}

/// The core's negative-range policy for a scenario's.
pub fn negative_range(p: NegativeRangePolicy) -> NegativeRange {
    match p {
        NegativeRangePolicy::Keep => NegativeRange::Keep,
        NegativeRangePolicy::Clamp => NegativeRange::Clamp,
        NegativeRangePolicy::DropRange => NegativeRange::DropRange,
    }
}

/// Sensor noise in the core's units (radians).
pub fn sensor_noise(s: &Scenario) -> SensorNoise {
    SensorNoise::from_degrees(s.sensor.sigma_range, s.sensor.sigma_bearing_deg)
}

/// The filter configuration of a scenario.
///
/// # Errors
/// [`EstimationError`] when the CV model or the prior cannot be built (the scenario's
/// validation makes this unreachable for validated input).
pub fn filter_config(s: &Scenario) -> Result<FilterConfig, EstimationError> {
    let model = sensor_model(s.sensor.model);
    let fusion = match s.estimator.fusion {
        FusionForm::TwoStep => Fusion::TwoStep(match s.estimator.crlb_at {
            CrlbAt::Predicted => CrlbPoint::Predicted,
            CrlbAt::OwnInverse => CrlbPoint::OwnInverse,
            CrlbAt::Converted => CrlbPoint::Converted,
        }),
        FusionForm::Ekf => Fusion::Ekf,
    };
    // Sensors that cannot fix the target in one step start from the scenario's cue.
    let prior = if model == SensorModel::RangeBearing {
        None
    } else {
        let ps = s.estimator.prior_sigma.powi(2);
        let vs = s.estimator.init_sigma_v.powi(2);
        let p = s.estimator.prior_position;
        Some(Gaussian::new(
            Vector4::new(p[0], p[1], 0.0, 0.0),
            Matrix4::from_diagonal(&Vector4::new(ps, ps, vs, vs)),
        )?)
    };
    Ok(FilterConfig {
        model,
        noise: sensor_noise(s),
        fusion,
        cv: CvModel::new(s.ts, s.estimator.q)?,
        init_sigma_v: s.estimator.init_sigma_v,
        prior,
        track_exchange: s.estimator.track_exchange,
    })
}

/// Agent `id`'s parameters. `None` if the scenario has no such agent.
pub fn agent_params(s: &Scenario, id: u32) -> Option<AgentParams> {
    let a = s.agents.get(id as usize)?;
    Some(AgentParams {
        id,
        limits: Limits {
            v_min: a.v_min,
            v_max: a.v_max,
            omega_max: a.omega_max,
        },
        v0: a.v0,
        guidance: GuidanceParams {
            r_d: 1.0,
            lambda: s.guidance.lambda,
            feedforward: match s.guidance.feedforward {
                FeedForwardKind::Analytic => FeedForward::Analytic,
                FeedForwardKind::Numeric => FeedForward::Numeric,
                FeedForwardKind::None => FeedForward::None,
            },
        },
        phase: PhaseParams {
            k: s.guidance.k,
            r_d: 1.0,
        },
        n_sigma: s.estimator.n_sigma,
        r_off: s.guidance.standoff,
        pattern: match s.guidance.pattern {
            PatternKind::Paper => Pattern::Paper,
            PatternKind::Guaranteed => Pattern::Guaranteed,
        },
        wind: Vector2::new(s.wind.velocity[0], s.wind.velocity[1]),
        ts: s.ts,
    })
}

/// Re-exported so shells need not name the estimation module for the default.
pub const DEFAULT_INIT_SIGMA_V: f64 = estimation::DEFAULT_INIT_SIGMA_V;
