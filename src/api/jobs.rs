//! `/v1/jobs`: state and progress of fit and profile jobs; cancellation.

use super::extract::{Id, QueryParams};
use super::{ApiError, AppState, FieldError, Page, Paged, with_etag};
use crate::jobs::{Job, JobKind, JobState, queue};
use crate::model::Circulation;
use crate::store;
use axum::extract::State;
use axum::http::HeaderMap;
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::{Json, Router};
use serde::{Deserialize, Serialize};

pub fn router() -> Router<AppState> {
    Router::new()
        .route("/v1/jobs", get(list))
        .route("/v1/jobs/{id}", get(show).delete(cancel))
}

#[derive(Serialize)]
struct Progress {
    fits_done: i64,
    fits_planned: i64,
}

#[derive(Serialize)]
pub(super) struct JobView {
    id: i64,
    measurement_id: i64,
    model: Circulation,
    kind: JobKind,
    /// The fit a profile job profiles.
    #[serde(skip_serializing_if = "Option::is_none")]
    profiles_fit: Option<String>,
    state: JobState,
    progress: Progress,
    attempts: i64,
    #[serde(skip_serializing_if = "Option::is_none")]
    error: Option<String>,
    /// The result, once the job succeeded: the fit, or the fit's profiles.
    #[serde(skip_serializing_if = "Option::is_none")]
    fit: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    profiles: Option<String>,
    created_at: String,
    started_at: Option<String>,
    /// Until when the worker running it holds it (renewed while it runs).
    #[serde(skip_serializing_if = "Option::is_none")]
    lease_until: Option<String>,
    finished_at: Option<String>,
    updated_at: String,
}

pub(super) async fn view(state: &AppState, job: Job) -> Result<JobView, ApiError> {
    let (fit, profiles) = match job.fit_id {
        Some(fit_id) => (
            None,
            (job.state == JobState::Succeeded).then(|| format!("/v1/fits/{fit_id}/profiles")),
        ),
        None => (
            store::fits::of_job(&state.pool, job.id)
                .await?
                .map(|id| format!("/v1/fits/{id}")),
            None,
        ),
    };
    let running = job.state == JobState::Running;
    Ok(JobView {
        id: job.id,
        measurement_id: job.measurement_id,
        model: job.model,
        kind: job.kind,
        profiles_fit: job.fit_id.map(|id| format!("/v1/fits/{id}")),
        state: job.state,
        progress: Progress {
            fits_done: job.fits_done,
            fits_planned: job.fits_planned,
        },
        attempts: job.attempts,
        error: job.error,
        fit,
        profiles,
        created_at: job.created_at,
        started_at: job.started_at,
        lease_until: job.lease_until.filter(|_| running),
        finished_at: job.finished_at,
        updated_at: job.updated_at,
    })
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ListQuery {
    after: Option<i64>,
    limit: Option<i64>,
    updated_since: Option<String>,
    state: Option<JobState>,
    measurement_id: Option<i64>,
}

async fn list(
    State(state): State<AppState>,
    QueryParams(q): QueryParams<ListQuery>,
) -> Result<Response, ApiError> {
    if let Some(id) = q.measurement_id.filter(|&id| id < 1) {
        return Err(ApiError::Validation(vec![FieldError::new(
            "measurement_id",
            format!("must be an id (1 or more), got {id}"),
        )]));
    }
    let page = Page {
        after: q.after,
        limit: q.limit,
        updated_since: q.updated_since,
    };
    let limit = page.limit()?;
    let jobs = queue::list(
        &state.pool,
        page.after()?,
        limit,
        q.state,
        q.measurement_id,
        page.updated_since()?,
    )
    .await?;
    let mut items = Vec::with_capacity(jobs.len());
    for job in jobs {
        items.push(view(&state, job).await?);
    }
    Ok(Json(Paged::new(items, limit, |j| j.id)).into_response())
}

async fn show(
    State(state): State<AppState>,
    headers: HeaderMap,
    Id(id): Id,
) -> Result<Response, ApiError> {
    let job = queue::get(&state.pool, id)
        .await?
        .ok_or(ApiError::NotFound("job"))?;
    Ok(with_etag(&headers, &view(&state, job).await?))
}

/// Cancel a queued or running job; a finished job is returned unchanged.
async fn cancel(State(state): State<AppState>, Id(id): Id) -> Result<Response, ApiError> {
    let job = queue::cancel(&state.pool, id)
        .await?
        .ok_or(ApiError::NotFound("job"))?;
    Ok(Json(view(&state, job).await?).into_response())
}
