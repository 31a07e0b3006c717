//! `POST /v1/simulate`: one synchronous forward simulation, bounded in size.

use super::extract::Body;
use super::{ApiError, AppState, FieldError};
use crate::model::{
    Alignment, Circulation, Params, Sampling, SimulationOptions, SolveError, simulate,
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

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SimulateInput {
    model: Circulation,
    params: Params,
    #[serde(default = "default_points")]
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
