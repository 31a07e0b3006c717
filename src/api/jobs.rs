//! `/v1/jobs`: state and progress of fit, profile, posterior and analysis jobs;
//! cancellation.

use super::extract::{Id, QueryParams};
use super::{ApiError, AppState, Page, Paged, with_etag};
use crate::jobs::{Job, JobKind, JobState, queue};
use crate::model::Circulation;
use crate::store;
use crate::store::keys::Credential;
use axum::Extension;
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

/// Fits done of planned; for a sensitivity study simulations, for a posterior the
/// sampler's iterations (all chains, warm-up included; planned at most, as the chains
/// stop once their run is reliable).
#[derive(Serialize)]
#[serde(untagged)]
enum Progress {
    Iterations {
        iterations_done: i64,
        iterations_planned: i64,
    },
    Fits {
        fits_done: i64,
        fits_planned: i64,
    },
    Simulations {
        simulations_done: i64,
        simulations_planned: i64,
    },
}

#[derive(Serialize)]
pub(super) struct JobView {
    id: i64,
    #[serde(skip_serializing_if = "Option::is_none")]
    measurement_id: Option<i64>,
    model: Circulation,
    kind: JobKind,
    /// The fit a profile job profiles.
    #[serde(skip_serializing_if = "Option::is_none")]
    profiles_fit: Option<String>,
    /// The fit a posterior job samples.
    #[serde(skip_serializing_if = "Option::is_none")]
    posterior_fit: Option<String>,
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
    #[serde(skip_serializing_if = "Option::is_none")]
    posterior: Option<String>,
    /// An analysis job's state and, once it succeeded, its report.
    #[serde(skip_serializing_if = "Option::is_none")]
    analysis: Option<String>,
    created_at: String,
    started_at: Option<String>,
    /// Until when the worker running it holds it (renewed while it runs).
    #[serde(skip_serializing_if = "Option::is_none")]
    lease_until: Option<String>,
    finished_at: Option<String>,
    updated_at: String,
}

pub(super) async fn view(state: &AppState, job: Job) -> Result<JobView, ApiError> {
    let succeeded = job.state == JobState::Succeeded;
    let on_fit = |kind: JobKind, what: &str| {
        job.fit_id
            .filter(|_| job.kind == kind && succeeded)
            .map(|id| format!("/v1/fits/{id}/{what}"))
    };
    let (profiles, posterior) = (
        on_fit(JobKind::Profile, "profiles"),
        on_fit(JobKind::Posterior, "posterior"),
    );
    let (fit, analysis) = match job.kind {
        JobKind::Fit => (
            store::fits::of_job(&state.pool, job.id)
                .await?
                .map(|id| format!("/v1/fits/{id}")),
            None,
        ),
        JobKind::Profile | JobKind::Posterior => (None, None),
        JobKind::Sensitivity | JobKind::Ssrm => (None, Some(format!("/v1/analyses/{}", job.id))),
    };
    let running = job.state == JobState::Running;
    let progress = if job.kind == JobKind::Posterior {
        Progress::Iterations {
            iterations_done: job.fits_done,
            iterations_planned: job.fits_planned,
        }
    } else if job.kind.counts_fits() {
        Progress::Fits {
            fits_done: job.fits_done,
            fits_planned: job.fits_planned,
        }
    } else {
        Progress::Simulations {
            simulations_done: job.fits_done,
            simulations_planned: job.fits_planned,
        }
    };
    Ok(JobView {
        id: job.id,
        measurement_id: job.measurement_id,
        model: job.model,
        kind: job.kind,
        profiles_fit: job
            .fit_id
            .filter(|_| job.kind == JobKind::Profile)
            .map(|id| format!("/v1/fits/{id}")),
        posterior_fit: job
            .fit_id
            .filter(|_| job.kind == JobKind::Posterior)
            .map(|id| format!("/v1/fits/{id}")),
        state: job.state,
        progress,
        attempts: job.attempts,
        error: job.error,
        fit,
        profiles,
        posterior,
        analysis,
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
    kind: Option<JobKind>,
    measurement_id: Option<i64>,
}

async fn list(
    State(state): State<AppState>,
    Extension(credential): Extension<Credential>,
    QueryParams(q): QueryParams<ListQuery>,
) -> Result<Response, ApiError> {
    let page = Page {
        after: q.after,
        limit: q.limit,
        updated_since: q.updated_since,
    };
    let limit = page.limit()?;
    let filter = queue::JobFilter {
        state: q.state,
        kind: q.kind,
        measurement_id: super::query_id("measurement_id", q.measurement_id)?,
        updated_since: page.updated_since()?,
        within_key_cohorts: credential.scope.limiting_key(),
    };
    let jobs = queue::list(&state.pool, page.after()?, limit, &filter).await?;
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
