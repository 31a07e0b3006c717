//! `POST /v1/simulate`: one synchronous forward simulation, bounded in size.

use super::extract::{Body, whole_number};
use super::{ApiError, AppState, FieldError};
use crate::model::{
    Alignment, Circulation, ParamName, Params, Sampling, SimulationOptions, SolveError, simulate,
};
use axum::extract::State;
use axum::routing::post;
use axum::{Json, Router};
use serde::Deserialize;

pub fn router() -> Router<AppState> {
    Router::new().route("/v1/simulate", post(run))
}

/// Most samples a synchronous simulation returns.
pub const MAX_POINTS: usize = 10_000;

/// The parameter box `POST /v1/simulate` accepts, (lower, upper), mL, mmHg, s: paper 2's
/// Table 6 box (docs/model.md, "Estimation") for an adult, widened to round numbers, with R_mv
/// and Z_ao from 1e-3 (below it the valves are stiffer than a synchronous request should
/// integrate) and R_sys down to 0.3 for what-if questions; openapi.yaml states the same
/// ranges. Inside it a few corners have no periodic steady state or no ejection (a weak
/// ventricle against a high resistance, a period too short to relax): those get 422 with
/// the physical reason (about 2 % of uniform draws, tested).
pub fn envelope(name: ParamName) -> (f64, f64) {
    match name {
        ParamName::CAo => (0.1, 3.0),
        ParamName::CSv => (1.0, 90.0),
        ParamName::EMax => (0.5, 10.0),
        ParamName::EMin => (0.01, 0.2),
        ParamName::RMv => (1e-3, 0.1),
        ParamName::RSys => (0.3, 3.0),
        ParamName::Period => (0.3, 2.0),
        ParamName::TPeak => (0.1, 0.5),
        ParamName::VTot => (150.0, 1500.0),
        ParamName::ZAo => (1e-3, 0.2),
    }
}

/// The first parameter of `params` outside [`envelope`], as a field error (c_sv and
/// v_tot also when given to the open loop, which ignores them).
pub(super) fn outside_envelope(params: &Params) -> Option<FieldError> {
    ParamName::ALL.iter().find_map(|&name| {
        let value = params.get(name);
        let (lower, upper) = envelope(name);
        (value.is_finite() && !(lower..=upper).contains(&value)).then(|| {
            FieldError::new(
                format!("params.{}", name.as_str()),
                format!("must be between {lower} and {upper}, got {value}"),
            )
        })
    })
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SimulateInput {
    model: Circulation,
    params: Params,
    #[serde(default = "default_points", deserialize_with = "whole_number")]
    points: usize,
    #[serde(default)]
    from_valve_opening: bool,
}

fn default_points() -> usize {
    100
}

async fn run(
    State(_): State<AppState>,
    Body(input): Body<SimulateInput>,
) -> Result<Json<crate::model::Simulation>, ApiError> {
    if !(2..=MAX_POINTS).contains(&input.points) {
        return Err(ApiError::Validation(vec![FieldError::new(
            "points",
            format!("must be between 2 and {MAX_POINTS}, got {}", input.points),
        )]));
    }
    if let Some(error) = outside_envelope(&input.params) {
        return Err(ApiError::Validation(vec![error]));
    }
    let opts = SimulationOptions {
        sampling: Sampling::Uniform(input.points),
        alignment: if input.from_valve_opening {
            Alignment::ValveOpening
        } else {
            Alignment::CycleStart
        },
        ..Default::default()
    };
    // About a tenth of a millisecond: cheap enough to run on the request thread pool.
    let sim = tokio::task::spawn_blocking(move || simulate(input.model, &input.params, &opts))
        .await
        .map_err(|e| ApiError::Internal(e.into()))?;
    match sim {
        Ok(sim) => Ok(Json(sim)),
        Err(SolveError::InvalidParams(e)) => Err(ApiError::Validation(vec![FieldError::new(
            format!("params.{}", e.field),
            e.reason,
        )])),
        Err(e) => Err(ApiError::Validation(vec![FieldError::new(
            "params",
            e.to_string(),
        )])),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A request inside the documented box is refused only for a physical reason, and
    /// rarely: random sets over the whole box (a third of the values at a corner).
    #[test]
    fn almost_every_set_in_the_envelope_solves() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let (mut tried, mut failed) = (0, Vec::new());
        for draw in 0..600 {
            let model = if draw % 2 == 0 {
                Circulation::Closed
            } else {
                Circulation::Open
            };
            let mut params = Params::PAPER1_TRUE;
            for &name in model.parameters() {
                let (lower, upper) = envelope(name);
                let value = match rng.random_range(0..6) {
                    0 => lower,
                    1 => upper,
                    _ => rng.random_range(lower..=upper),
                };
                params.set(name, value);
            }
            if params.e_min >= params.e_max || params.t_peak >= params.period {
                continue;
            }
            assert!(outside_envelope(&params).is_none());
            tried += 1;
            match simulate(model, &params, &SimulationOptions::default()) {
                Ok(_) => {}
                Err(
                    e @ (SolveError::NotPeriodic { .. }
                    | SolveError::NoEjection
                    | SolveError::ValveChatter { .. }),
                ) => failed.push(e),
                Err(e) => panic!("{model:?} {params:?}: {e}"),
            }
        }
        assert!(tried > 400, "{tried} sets tried");
        let fraction = failed.len() as f64 / tried as f64;
        assert!(fraction < 0.03, "{} of {tried} sets failed", failed.len());
    }

    #[test]
    fn a_value_outside_the_envelope_names_its_field() {
        let params = Params::PAPER1_TRUE.with(ParamName::RSys, 9.0);
        let error = outside_envelope(&params).unwrap();
        assert_eq!(error.field, "params.r_sys");
        assert!(outside_envelope(&Params::PAPER1_TRUE).is_none());
    }
}
