//! Cohort statistics over the stored fits of the participants with one `cohort` tag:
//! `GET /v1/cohorts/{tag}/variability` and `GET /v1/cohorts/{tag}/changes`, each for
//! one model and pressure kind.

use super::extract::QueryParams;
use super::{ApiError, AppState, FieldError};
use crate::analysis::cohort::{ParticipantVisits, change_correlations, variability};
use crate::analysis::tracking::{TrackedFit, Visit};
use crate::ingest::PressureKind;
use crate::model::Circulation;
use crate::store;
use axum::extract::{Path, State};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::{Json, Router};
use serde::{Deserialize, Serialize};

pub fn router() -> Router<AppState> {
    Router::new()
        .route("/v1/cohorts/{tag}/variability", get(show_variability))
        .route("/v1/cohorts/{tag}/changes", get(show_changes))
}

/// Which fits: `model` (default closed) and `pressure_kind` (needed when the cohort's
/// fits have more than one).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CohortQuery {
    model: Option<Circulation>,
    pressure_kind: Option<PressureKind>,
}

/// The cohort's participants with their fitted visits of one model and pressure kind.
async fn cohort(
    state: &AppState,
    tag: &str,
    q: &CohortQuery,
) -> Result<(Circulation, PressureKind, Vec<ParticipantVisits>), ApiError> {
    let model = q.model.unwrap_or(Circulation::Closed);
    let rows = store::fits::of_cohort(&state.pool, tag, model).await?;
    if rows.is_empty() {
        return Err(ApiError::NotFound("fit in this cohort with this model"));
    }
    let mut kinds: Vec<PressureKind> = rows.iter().map(|r| r.pressure_kind).collect();
    kinds.sort_by_key(|k| k.as_str());
    kinds.dedup();
    let kind = match (q.pressure_kind, kinds.as_slice()) {
        (Some(k), _) => k,
        (None, [only]) => *only,
        (None, _) => {
            let names: Vec<&str> = kinds.iter().map(|k| k.as_str()).collect();
            return Err(ApiError::Validation(vec![FieldError::new(
                "pressure_kind",
                format!("the cohort has fits of {}: name one", names.join(" and ")),
            )]));
        }
    };
    let mut out: Vec<ParticipantVisits> = Vec::new();
    for row in rows.into_iter().filter(|r| r.pressure_kind == kind) {
        let fit: TrackedFit = serde_json::from_str(&row.tracking).map_err(anyhow::Error::from)?;
        let visit = Visit {
            measurement_id: row.measurement_id,
            fit_id: row.fit_id,
            measured_on: row.measured_on,
            day_label: row.day_label,
            fit,
        };
        match out.last_mut() {
            Some(p) if p.participant_id == row.participant_id => p.visits.push(visit),
            _ => out.push(ParticipantVisits {
                participant_id: row.participant_id,
                visits: vec![visit],
            }),
        }
    }
    if out.is_empty() {
        return Err(ApiError::NotFound(
            "fit in this cohort with this pressure kind",
        ));
    }
    Ok((model, kind, out))
}

#[derive(Serialize)]
struct CohortView<T> {
    cohort: String,
    model: Circulation,
    pressure_kind: PressureKind,
    participants: usize,
    visits: usize,
    parameters: T,
}

fn view<T: Serialize>(
    tag: String,
    model: Circulation,
    pressure_kind: PressureKind,
    cohort: &[ParticipantVisits],
    parameters: T,
) -> Response {
    Json(CohortView {
        cohort: tag,
        model,
        pressure_kind,
        participants: cohort.len(),
        visits: cohort.iter().map(|p| p.visits.len()).sum(),
        parameters,
    })
    .into_response()
}

/// Single-visit, multiple-visit and population IQR/median of every parameter.
async fn show_variability(
    State(state): State<AppState>,
    Path(tag): Path<String>,
    QueryParams(q): QueryParams<CohortQuery>,
) -> Result<Response, ApiError> {
    let (model, kind, participants) = cohort(&state, &tag, &q).await?;
    let result = variability(&participants);
    Ok(view(tag, model, kind, &participants, result))
}

/// Pearson correlation of the model's and the conventional estimates' changes between
/// consecutive visits, pooled and per visit pair.
async fn show_changes(
    State(state): State<AppState>,
    Path(tag): Path<String>,
    QueryParams(q): QueryParams<CohortQuery>,
) -> Result<Response, ApiError> {
    let (model, kind, participants) = cohort(&state, &tag, &q).await?;
    let result = change_correlations(&participants);
    Ok(view(tag, model, kind, &participants, result))
}
