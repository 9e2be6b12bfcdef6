//! From the validated scenario to the agents' own parameter types ([`AgentParams`],
//! [`FilterConfig`]), assembled from the scenario -> core mapping of `standoff_bridge::scenario`.
//!
//! Only the agents' own enums (loiter pattern, fusion form) are mapped here; every core type
//! comes from the bridge, so the world and the agents cannot disagree about the sensor.

use standoff_bridge::scenario;
use standoff_core::estimation::EstimationError;
use standoff_protocol::scenario::{FusionForm, PatternKind, Scenario};

use crate::agent::{AgentParams, Pattern};
use crate::filter::{FilterConfig, Fusion};

/// The filter configuration of a scenario.
///
/// # Errors
/// [`EstimationError`] when the CV model or the prior cannot be built (the scenario's
/// validation makes this unreachable for validated input).
pub fn filter_config(s: &Scenario) -> Result<FilterConfig, EstimationError> {
    let fusion = match s.estimator.fusion {
        FusionForm::TwoStep => Fusion::TwoStep(scenario::crlb_point(s.estimator.crlb_at)),
        FusionForm::Ekf => Fusion::Ekf,
    };
    Ok(FilterConfig {
        model: scenario::sensor_model(s.sensor.model),
        noise: scenario::sensor_noise(s),
        fusion,
        cv: scenario::cv_model(s)?,
        init_sigma_v: s.estimator.init_sigma_v,
        prior: scenario::prior(s)?,
        track_exchange: s.estimator.track_exchange,
    })
}

/// Agent `id`'s parameters. `None` if the scenario has no such agent.
pub fn agent_params(s: &Scenario, id: u32) -> Option<AgentParams> {
    let a = s.agents.get(id as usize)?;
    Some(AgentParams {
        id,
        limits: scenario::limits(a),
        v0: a.v0,
        guidance: scenario::guidance(s),
        phase: scenario::phase(s),
        n_sigma: s.estimator.n_sigma,
        r_off: s.guidance.standoff,
        pattern: match s.guidance.pattern {
            PatternKind::Paper => Pattern::Paper,
            PatternKind::Guaranteed => Pattern::Guaranteed,
        },
        wind: scenario::wind(s),
        ts: s.ts,
    })
}
