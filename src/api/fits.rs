//! `/v1/fits/{id}` (also as a FHIR R4 `Observation`), its profile likelihoods and
//! posterior, and the participant's `history` and `changes`.

use super::FieldError;
use super::extract::{Body, Id, QueryParams};
use super::{ApiError, AppState, with_etag};
use crate::analysis::report::FitReport;
use crate::analysis::tracking::{Series, Visit, VisitPosterior, changes};
use crate::analysis::whatif::{ParamChange, TwinTrust, WhatIf, what_if};
use crate::fit::determination::Determination;
use crate::ingest::PressureKind;
use crate::model::{Circulation, ParamName};
use crate::store;
use axum::Router;
use axum::extract::State;
use axum::http::{HeaderMap, header};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

pub fn router() -> Router<AppState> {
    Router::new()
        .route("/v1/fits/{id}", get(show))
        .route("/v1/participants/{id}/history", get(history))
        .route("/v1/participants/{id}/changes", get(participant_changes))
        .route("/v1/fits/{id}/plot.svg", get(fit_plot))
        .route("/v1/fits/{id}/fhir", get(fhir_observation))
        .route(
            "/v1/fits/{id}/profiles",
            get(show_profiles).post(queue_profiles),
        )
        .route("/v1/fits/{id}/profiles.svg", get(profiles_plot))
        .route(
            "/v1/fits/{id}/posterior",
            get(show_posterior).post(queue_posterior),
        )
        .route("/v1/fits/{id}/posterior.svg", get(posterior_plot))
        .route("/v1/participants/{id}/trend.svg", get(trend_plot))
        .route("/v1/fits/{id}/simulate", axum::routing::post(simulate_twin))
        .route("/v1/fits/{id}/simulate.svg", get(simulate_twin_plot))
}

/// `POST /v1/fits/{id}/simulate`: parameter changes and the samples per waveform.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct WhatIfInput {
    /// Parameter → a value (number) or a relative change (string such as `-10%`). Keyed
    /// by text so that an error in a value names its parameter.
    changes: BTreeMap<String, ParamChange>,
    #[serde(
        default = "default_points",
        deserialize_with = "super::extract::whole_number"
    )]
    points: usize,
}

fn default_points() -> usize {
    100
}

/// The fit's twin with `changes`, simulated off the async threads.
async fn twin(
    state: &AppState,
    id: i64,
    changes: BTreeMap<ParamName, ParamChange>,
    points: usize,
    prefix: &str,
) -> Result<WhatIf, ApiError> {
    if !(2..=super::simulate::MAX_POINTS).contains(&points) {
        return Err(ApiError::Validation(vec![FieldError::new(
            "points",
            format!(
                "must be between 2 and {}, got {points}",
                super::simulate::MAX_POINTS
            ),
        )]));
    }
    let row = store::fits::get(&state.pool, id)
        .await?
        .ok_or(ApiError::NotFound("fit"))?;
    let report = row.report()?;
    let model = row.model;
    let prefix = prefix.to_string();
    let trust = TwinTrust::of(report.convergence.converged, &report.uncertainty);
    let mut w =
        tokio::task::spawn_blocking(move || what_if(model, &report.estimate, &changes, points))
            .await
            .map_err(|e| ApiError::Internal(e.into()))?
            .map_err(|e| {
                let field = if e.field == "changes" {
                    e.field
                } else {
                    format!("{prefix}{}", e.field)
                };
                ApiError::Validation(vec![FieldError::new(field, e.reason)])
            })?;
    w.fit = Some(trust);
    Ok(w)
}

/// What-if: the fitted twin and the twin with some parameters changed, with every
/// clinical index of both.
async fn simulate_twin(
    State(state): State<AppState>,
    Id(id): Id,
    Body(input): Body<WhatIfInput>,
) -> Result<Response, ApiError> {
    let mut changes = BTreeMap::new();
    for (key, change) in input.changes {
        let name: ParamName = key.parse().map_err(|e: String| {
            ApiError::Validation(vec![FieldError::new(format!("changes.{key}"), e)])
        })?;
        changes.insert(name, change);
    }
    let w = twin(&state, id, changes, input.points, "changes.").await?;
    Ok(axum::Json(w).into_response())
}

/// The what-if drawn: `?r_sys=-10%&c_ao=1.5` (each parameter once; values as in the
/// JSON route).
async fn simulate_twin_plot(
    State(state): State<AppState>,
    Id(id): Id,
    uri: axum::http::Uri,
) -> Result<Response, ApiError> {
    let mut changes = BTreeMap::new();
    let axum::extract::Query(pairs) =
        axum::extract::Query::<Vec<(String, String)>>::try_from_uri(&uri)
            .map_err(|e| ApiError::Validation(vec![FieldError::new("query", e.body_text())]))?;
    for (key, value) in pairs {
        let invalid = |m: String| ApiError::Validation(vec![FieldError::new(key.clone(), m)]);
        let name: ParamName = key.parse().map_err(invalid)?;
        let change: ParamChange = value.parse().map_err(invalid)?;
        if changes.insert(name, change).is_some() {
            return Err(invalid("given twice".into()));
        }
    }
    let w = twin(&state, id, changes, 200, "").await?;
    svg(move || crate::analysis::plots::what_if_plot(&w)).await
}

/// Draw off the async threads and answer with the SVG.
pub(super) async fn svg(
    draw: impl FnOnce() -> Result<String, crate::analysis::plots::PlotError> + Send + 'static,
) -> Result<Response, ApiError> {
    let body = tokio::task::spawn_blocking(draw)
        .await
        .map_err(|e| ApiError::Internal(e.into()))?
        .map_err(|e| ApiError::Internal(e.into()))?;
    Ok(([(header::CONTENT_TYPE, "image/svg+xml")], body).into_response())
}

async fn fit_plot(State(state): State<AppState>, Id(id): Id) -> Result<Response, ApiError> {
    let row = store::fits::get(&state.pool, id)
        .await?
        .ok_or(ApiError::NotFound("fit"))?;
    let report = row.report()?;
    svg(move || crate::analysis::plots::fit_plot(&report)).await
}

/// The trend of one series: `model` (default closed), `pressure_kind` (default the
/// first one with fits) and, of finger series, `finger` (default the first).
async fn trend_plot(
    State(state): State<AppState>,
    headers: HeaderMap,
    uri: axum::http::Uri,
    Id(id): Id,
    QueryParams(q): QueryParams<SeriesQuery>,
) -> Result<Response, ApiError> {
    tracking_view(&state, &headers, &uri, "trend", id, async |state| {
        let q = SeriesQuery {
            model: q.model.or(Some(Circulation::Closed)),
            pressure_kind: q.pressure_kind,
            finger: q.finger,
        };
        let series = series(state, id, &q, true).await?;
        let Some(first) = series.into_iter().next() else {
            return Err(ApiError::NotFound(
                "fitted visit of this participant, model and pressure kind",
            ));
        };
        let body = tokio::task::spawn_blocking(move || crate::analysis::plots::trend_plot(&first))
            .await
            .map_err(|e| ApiError::Internal(e.into()))?
            .map_err(|e| ApiError::Internal(e.into()))?;
        Ok((body.into_bytes(), "image/svg+xml"))
    })
    .await
}

/// Queue the profile likelihoods of every free parameter of a fit (one job); a job
/// already queued or running for the fit is returned instead of a second one.
async fn queue_profiles(State(state): State<AppState>, Id(id): Id) -> Result<Response, ApiError> {
    let row = store::fits::get(&state.pool, id)
        .await?
        .ok_or(ApiError::NotFound("fit"))?;
    let report = row.report()?;
    let points = crate::fit::profile::planned_points(report.uncertainty.free) as i64;
    let job = crate::jobs::queue::FitJob {
        kind: crate::jobs::JobKind::Profile,
        fit_id: id,
        measurement_id: row.measurement_id,
        model: row.model,
        planned: points,
        request: None,
    };
    accepted_job(&state, &job).await
}

/// Queue `job` on the fit and answer 202 with it (or with the job of its kind already
/// queued or running for the fit).
async fn accepted_job(
    state: &AppState,
    job: &crate::jobs::queue::FitJob<'_>,
) -> Result<Response, ApiError> {
    let (job, created) =
        crate::jobs::queue::enqueue_on_fit(&state.pool, job, state.config.queue_limit)
            .await?
            .ok_or(ApiError::QueueFull)?;
    if created {
        state.wake.notify_one();
    }
    let location = format!("/v1/jobs/{}", job.id);
    let view = super::jobs::view(state, job).await?;
    Ok((
        axum::http::StatusCode::ACCEPTED,
        [(header::LOCATION, location)],
        axum::Json(view),
    )
        .into_response())
}

/// `POST /v1/fits/{id}/posterior`: the sampler's settings; each omitted one takes the
/// model's default (`docs/posterior.md`).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PosteriorInput {
    #[serde(default, deserialize_with = "super::extract::optional_whole_number")]
    chains: Option<usize>,
    #[serde(default, deserialize_with = "super::extract::optional_whole_number")]
    warmup: Option<usize>,
    #[serde(default, deserialize_with = "super::extract::optional_whole_number")]
    draws: Option<usize>,
    #[serde(default, deserialize_with = "super::extract::not_null")]
    stop_when_reliable: Option<bool>,
    #[serde(default, deserialize_with = "super::extract::optional_whole_number")]
    seed: Option<u64>,
    #[serde(default)]
    priors: BTreeMap<ParamName, crate::posterior::prior::Prior>,
}

/// Queue the posterior of a fit (one job) with the settings given; a posterior job
/// already queued or running for the fit is returned instead of a second one.
async fn queue_posterior(
    State(state): State<AppState>,
    Id(id): Id,
    Body(input): Body<PosteriorInput>,
) -> Result<Response, ApiError> {
    let row = store::fits::get(&state.pool, id)
        .await?
        .ok_or(ApiError::NotFound("fit"))?;
    let report = row.report()?;
    let defaults = crate::posterior::PosteriorOptions::for_model(row.model);
    let options = crate::posterior::PosteriorOptions {
        chains: input.chains.unwrap_or(defaults.chains),
        warmup: input.warmup.unwrap_or(defaults.warmup),
        draws: input.draws.unwrap_or(defaults.draws),
        stop_when_reliable: input
            .stop_when_reliable
            .unwrap_or(defaults.stop_when_reliable),
        seed: input.seed.unwrap_or(defaults.seed),
        priors: input.priors,
        ..defaults
    };
    let free: Vec<crate::fit::Bound> = report
        .uncertainty
        .parameters
        .iter()
        .map(|p| p.bound())
        .collect();
    options.check(&free).map_err(|e| {
        use crate::posterior::PosteriorError;
        let (field, reason) = match e {
            PosteriorError::Options { field, reason } => (field.to_string(), reason),
            PosteriorError::Prior { name, reason } => (format!("priors.{name}"), reason),
            other => (String::new(), other.to_string()),
        };
        ApiError::Validation(vec![FieldError::new(field, reason)])
    })?;
    let request = serde_json::to_string(&options).map_err(anyhow::Error::from)?;
    let job = crate::jobs::queue::FitJob {
        kind: crate::jobs::JobKind::Posterior,
        fit_id: id,
        measurement_id: row.measurement_id,
        model: row.model,
        planned: options.iterations() as i64,
        request: Some(&request),
    };
    accepted_job(&state, &job).await
}

/// A result stored for a fit (its posterior, its profiles) with the job that made it.
#[derive(Serialize)]
struct FitResultView<T> {
    fit_id: i64,
    job_id: i64,
    created_at: String,
    #[serde(flatten)]
    result: T,
}

/// The newest result of fit `id` as `latest` finds it; 404 naming the fit when it does
/// not exist, and saying how to queue one (`missing`) when it has none.
async fn latest_result<T>(
    state: &AppState,
    id: i64,
    latest: impl std::future::Future<Output = sqlx::Result<Option<store::FitResult<T>>>>,
    missing: &'static str,
) -> Result<FitResultView<T>, ApiError> {
    store::fits::get(&state.pool, id)
        .await?
        .ok_or(ApiError::NotFound("fit"))?;
    let stored = latest.await?.ok_or(ApiError::NotFound(missing))?;
    Ok(FitResultView {
        fit_id: id,
        job_id: stored.job_id,
        created_at: stored.created_at,
        result: stored.value,
    })
}

async fn latest_posterior(
    state: &AppState,
    id: i64,
) -> Result<FitResultView<crate::posterior::Posterior>, ApiError> {
    let latest = store::posteriors::latest(&state.pool, id);
    let missing = "posterior of this fit (POST /v1/fits/{id}/posterior queues one)";
    latest_result(state, id, latest, missing).await
}

async fn show_posterior(
    State(state): State<AppState>,
    headers: HeaderMap,
    Id(id): Id,
) -> Result<Response, ApiError> {
    let view = latest_posterior(&state, id).await?;
    Ok(with_etag(&headers, &view))
}

async fn posterior_plot(State(state): State<AppState>, Id(id): Id) -> Result<Response, ApiError> {
    let view = latest_posterior(&state, id).await?;
    svg(move || crate::analysis::plots::posterior_plot(&view.result)).await
}

async fn latest_profiles(
    state: &AppState,
    id: i64,
) -> Result<FitResultView<crate::fit::profile::Profiles>, ApiError> {
    let latest = store::profiles::latest(&state.pool, id);
    let missing = "profile of this fit (POST /v1/fits/{id}/profiles queues one)";
    latest_result(state, id, latest, missing).await
}

async fn show_profiles(
    State(state): State<AppState>,
    headers: HeaderMap,
    Id(id): Id,
) -> Result<Response, ApiError> {
    let view = latest_profiles(&state, id).await?;
    Ok(with_etag(&headers, &view))
}

async fn profiles_plot(State(state): State<AppState>, Id(id): Id) -> Result<Response, ApiError> {
    let view = latest_profiles(&state, id).await?;
    svg(move || crate::analysis::plots::profiles_plot(&view.result)).await
}

#[derive(Serialize)]
struct FitView {
    id: i64,
    job_id: i64,
    measurement_id: i64,
    #[serde(flatten)]
    report: FitReport,
    created_at: String,
    /// The newest posterior of the fit, where one was sampled.
    #[serde(skip_serializing_if = "Option::is_none")]
    posterior: Option<PosteriorLabels>,
}

/// What a fit's newest posterior says of how well the data determine each parameter:
/// where it is reliable, these labels are the ones changes and the trend read
/// (`docs/posterior.md`).
#[derive(Serialize)]
struct PosteriorLabels {
    url: String,
    job_id: i64,
    reliable: bool,
    determination: BTreeMap<ParamName, Determination>,
}

/// How well a posterior says the data determine each parameter.
fn posterior_determination(
    posterior: &crate::posterior::Posterior,
) -> BTreeMap<ParamName, Determination> {
    posterior
        .parameters
        .iter()
        .map(|q| (q.name, q.determination))
        .collect()
}

async fn show(
    State(state): State<AppState>,
    headers: HeaderMap,
    Id(id): Id,
) -> Result<Response, ApiError> {
    let row = store::fits::get(&state.pool, id)
        .await?
        .ok_or(ApiError::NotFound("fit"))?;
    let report = row.report()?;
    let posterior = store::posteriors::latest(&state.pool, id)
        .await?
        .map(|stored| PosteriorLabels {
            url: format!("/v1/fits/{id}/posterior"),
            job_id: stored.job_id,
            reliable: stored.value.sampler.reliable,
            determination: posterior_determination(&stored.value),
        });
    Ok(with_etag(
        &headers,
        &FitView {
            id: row.id,
            job_id: row.job_id,
            measurement_id: row.measurement_id,
            report,
            created_at: row.created_at,
            posterior,
        },
    ))
}

/// `GET /v1/fits/{id}/fhir`: the fit as a FHIR R4 `Observation` ([`crate::fhir`]), with
/// the labels of its newest posterior where that is reliable.
async fn fhir_observation(
    State(state): State<AppState>,
    headers: HeaderMap,
    Id(id): Id,
) -> Result<Response, ApiError> {
    let row = store::fits::get(&state.pool, id)
        .await?
        .ok_or(ApiError::NotFound("fit"))?;
    let report = row.report()?;
    let measurement = store::measurements::get(&state.pool, row.measurement_id)
        .await?
        .ok_or(ApiError::NotFound("fit"))?;
    let participant = store::participants::get(&state.pool, measurement.participant_id)
        .await?
        .ok_or(ApiError::NotFound("fit"))?;
    let labels = store::posteriors::latest(&state.pool, id)
        .await?
        .filter(|stored| stored.value.sampler.reliable)
        .map(|stored| posterior_determination(&stored.value));
    let observation = crate::fhir::fit_observation(&crate::fhir::FitRecord {
        fit_id: row.id,
        measurement_id: row.measurement_id,
        external_id: &participant.external_id,
        measured_on: measurement.measured_on.as_deref(),
        created_at: &row.created_at,
        report: &report,
        posterior_labels: labels.as_ref(),
    });
    let mut response = with_etag(&headers, &observation);
    if response.status().is_success() {
        response.headers_mut().insert(
            header::CONTENT_TYPE,
            header::HeaderValue::from_static("application/fhir+json"),
        );
    }
    Ok(response)
}

/// Optional filters of the tracking views.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SeriesQuery {
    model: Option<Circulation>,
    pressure_kind: Option<PressureKind>,
    /// Of finger series, the recorded or the central waveform (default: both series).
    finger: Option<crate::analysis::cohort_views::FingerWaveform>,
}

/// The participant's fitted visits grouped by model and pressure kind, in visit order
/// (by date, undated visits after dated ones, then by upload).
async fn series(
    state: &AppState,
    participant_id: i64,
    q: &SeriesQuery,
    with_posteriors: bool,
) -> Result<Vec<Series>, ApiError> {
    store::participants::get(&state.pool, participant_id)
        .await?
        .ok_or(ApiError::NotFound("participant"))?;
    let rows = store::fits::of_participant(&state.pool, participant_id).await?;
    // The newest posterior of each fit, where it is reliable (changes read it).
    let mut posteriors: std::collections::HashMap<i64, VisitPosterior> =
        std::collections::HashMap::new();
    if with_posteriors {
        for (fit_id, posterior) in
            store::posteriors::latest_of_participant(&state.pool, participant_id).await?
        {
            if let Some(p) = VisitPosterior::of(&posterior) {
                posteriors.insert(fit_id, p);
            }
        }
    }
    let mut out: Vec<Series> = Vec::new();
    for row in rows {
        let model = row.model;
        if q.model.is_some_and(|m| m != model)
            || q.pressure_kind.is_some_and(|k| k != row.pressure_kind)
            || q.finger.is_some_and(|f| {
                row.pressure_kind == PressureKind::Finger
                    && row.transfer.is_some()
                        != (f == crate::analysis::cohort_views::FingerWaveform::Central)
            })
        {
            continue;
        }
        let fit = row.tracked()?;
        let visit = Visit {
            measurement_id: row.measurement_id,
            fit_id: row.fit_id,
            measured_on: row.measured_on,
            day_label: row.day_label,
            fit,
            posterior: posteriors.remove(&row.fit_id),
        };
        match out.iter_mut().find(|s| {
            s.model == model && s.pressure_kind == row.pressure_kind && s.transfer == row.transfer
        }) {
            Some(s) => s.visits.push(visit),
            None => out.push(Series {
                model,
                pressure_kind: row.pressure_kind,
                transfer: row.transfer.clone(),
                visits: vec![visit],
            }),
        }
    }
    Ok(out)
}

#[derive(Serialize)]
struct HistoryView {
    participant_id: i64,
    series: Vec<Series>,
}

/// A tracking view of participant `id` under its version-based ETag: a matching
/// If-None-Match gets 304 and a view rendered before under the same tag comes from the
/// cache, each after one indexed read of the version; otherwise `build` renders it
/// (body, content type) and it is kept.
async fn tracking_view(
    state: &AppState,
    headers: &HeaderMap,
    uri: &axum::http::Uri,
    view: &str,
    id: i64,
    build: impl AsyncFnOnce(&AppState) -> Result<(Vec<u8>, &'static str), ApiError>,
) -> Result<Response, ApiError> {
    let version = store::participants::version(&state.pool, id)
        .await?
        .ok_or(ApiError::NotFound("participant"))?;
    let tag = super::version_tag(view, id, version, uri.query().unwrap_or(""));
    if let Some(not_modified) = super::not_modified(headers, &tag) {
        return Ok(not_modified);
    }
    if let Some((body, content_type)) = state.views.get(&tag) {
        return Ok(super::tagged_as(&tag, body, content_type));
    }
    let (body, content_type) = build(state).await?;
    let body = axum::body::Bytes::from(body);
    state.views.put(&tag, body.clone(), content_type);
    Ok(super::tagged_as(&tag, body, content_type))
}

async fn history(
    State(state): State<AppState>,
    headers: HeaderMap,
    uri: axum::http::Uri,
    Id(id): Id,
    QueryParams(q): QueryParams<SeriesQuery>,
) -> Result<Response, ApiError> {
    tracking_view(&state, &headers, &uri, "history", id, async |state| {
        let view = HistoryView {
            participant_id: id,
            series: series(state, id, &q, false).await?,
        };
        Ok((json(&view)?, "application/json"))
    })
    .await
}

/// A view as JSON.
fn json(view: &impl Serialize) -> Result<Vec<u8>, ApiError> {
    serde_json::to_vec(view).map_err(|e| ApiError::Internal(e.into()))
}

#[derive(Serialize)]
struct ChangesView {
    participant_id: i64,
    series: Vec<crate::analysis::tracking::SeriesChanges>,
}

async fn participant_changes(
    State(state): State<AppState>,
    headers: HeaderMap,
    uri: axum::http::Uri,
    Id(id): Id,
    QueryParams(q): QueryParams<SeriesQuery>,
) -> Result<Response, ApiError> {
    tracking_view(&state, &headers, &uri, "changes", id, async |state| {
        let series = series(state, id, &q, true).await?;
        let view = ChangesView {
            participant_id: id,
            series: series.iter().map(changes).collect(),
        };
        Ok((json(&view)?, "application/json"))
    })
    .await
}
