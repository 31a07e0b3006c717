//! `/v1/analyses`: the thesis' studies as jobs. `POST /v1/analyses/sensitivity` queues a
//! Sobol study of a model or of a stored fit's twin ([`crate::analysis::sensitivity`]),
//! `POST /v1/analyses/ssrm` one of paper 1's stepwise subset reductions
//! ([`crate::analysis::ssrm`]); `GET /v1/analyses/{id}` shows the job and, once it
//! succeeded, the report; `…/plot.svg` draws an SSRM's errors; `DELETE` removes an
//! analysis (cancelling it first if it still runs).
//!
//! A request is resolved completely when it is accepted (a twin's ranges come from its
//! fit then) and stored with the job as the study's set-up, so what runs is exactly what
//! the answer showed, and the report repeats it.

use super::extract::{Body, Id, not_null, optional_whole_number};
use super::simulate::envelope;
use super::{ApiError, AppState, FieldError, with_etag};
use crate::analysis::sensitivity::{
    SensitivityError, SensitivitySetup, StudyCentre, StudyChoices, study_setup,
};
use crate::analysis::ssrm::{Scenario, SsrmSetup};
use crate::jobs::queue::{self, Job, JobKind, JobState, NewAnalysis};
use crate::model::{Circulation, ParamName, Params};
use crate::store;
use crate::store::keys::{Credential, Scope};
use axum::extract::{Request, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

pub fn router() -> Router<AppState> {
    Router::new()
        .route("/v1/analyses/sensitivity", post(queue_sensitivity))
        .route("/v1/analyses/ssrm", post(queue_ssrm))
        .route("/v1/analyses/{id}", get(show).delete(remove))
        .route("/v1/analyses/{id}/plot.svg", get(plot))
}

/// Most base samples of a sensitivity job. With at most 9 parameters varied that is at
/// most 55 000 simulations, streamed through per-draw sums in batches of base rows, so
/// a job's memory grows with the bootstrap draws, not the samples (measured:
/// `docs/performance.md`, "Memory").
pub const MAX_SAMPLES: i64 = 5000;
/// Most bootstrap draws of a sensitivity job.
pub const MAX_BOOTSTRAP: i64 = 1000;
/// Fewest bootstrap draws: every index a user reads comes with an interval.
pub const MIN_BOOTSTRAP: i64 = 10;
/// Most fits per subset of an SSRM job.
pub const MAX_SSRM_STARTS: i64 = 200;

/// The body of `POST /v1/analyses/sensitivity`.
#[derive(Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
struct SensitivityInput {
    /// Model (default closed; with `fit_id` the fit's).
    #[serde(default, deserialize_with = "not_null")]
    model: Option<Circulation>,
    /// Nominal parameters (default paper 1's Table 1); not with `fit_id`.
    #[serde(default, deserialize_with = "not_null")]
    nominal: Option<Params>,
    /// A stored fit whose twin is studied.
    #[serde(default, deserialize_with = "optional_whole_number")]
    fit_id: Option<i64>,
    #[serde(default, deserialize_with = "not_null")]
    relative: Option<bool>,
    #[serde(default, deserialize_with = "not_null")]
    spread: Option<f64>,
    #[serde(default, deserialize_with = "not_null")]
    ranges: Option<BTreeMap<ParamName, [f64; 2]>>,
    #[serde(default, deserialize_with = "not_null")]
    fixed: Option<Vec<ParamName>>,
    #[serde(default, deserialize_with = "optional_whole_number")]
    samples: Option<i64>,
    #[serde(default, deserialize_with = "optional_whole_number")]
    bootstrap: Option<i64>,
    #[serde(default, deserialize_with = "optional_whole_number")]
    seed: Option<i64>,
}

/// The body of `POST /v1/analyses/ssrm`.
#[derive(Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
struct SsrmInput {
    scenario: Scenario,
    #[serde(default, deserialize_with = "optional_whole_number")]
    starts: Option<i64>,
    #[serde(default, deserialize_with = "optional_whole_number")]
    seed: Option<i64>,
    #[serde(default, deserialize_with = "optional_whole_number")]
    noise_seed: Option<i64>,
    #[serde(default, deserialize_with = "not_null")]
    ranking: Option<Vec<ParamName>>,
}

fn invalid(field: impl Into<String>, message: impl Into<String>) -> ApiError {
    ApiError::Validation(vec![FieldError::new(field, message)])
}

/// A whole number in `lo..=hi`, or `default` when absent.
fn within(
    field: &str,
    value: Option<i64>,
    default: i64,
    lo: i64,
    hi: i64,
) -> Result<i64, ApiError> {
    let v = value.unwrap_or(default);
    if (lo..=hi).contains(&v) {
        Ok(v)
    } else {
        Err(invalid(
            field,
            format!("must be between {lo} and {hi}, got {v}"),
        ))
    }
}

/// Largest seed accepted: JSON numbers are exact up to 2^53.
const MAX_SEED: i64 = 1 << 53;

/// The checked set-up of a sensitivity request, with the fit (and its measurement) it
/// centres on.
async fn sensitivity_setup(
    state: &AppState,
    scope: &Scope,
    input: &SensitivityInput,
) -> Result<(SensitivitySetup, Option<(i64, i64)>), ApiError> {
    let ranges = input.ranges.clone().unwrap_or_default();
    let choices = StudyChoices {
        spread: input.spread.unwrap_or(0.1),
        relative: input.relative.unwrap_or(false),
        ranges: ranges.iter().map(|(&n, &[lo, hi])| (n, (lo, hi))).collect(),
        fixed: input.fixed.clone().unwrap_or_default(),
        samples: within("samples", input.samples, 2500, 16, MAX_SAMPLES)? as usize,
        bootstrap: within(
            "bootstrap",
            input.bootstrap,
            100,
            MIN_BOOTSTRAP,
            MAX_BOOTSTRAP,
        )? as usize,
        seed: within("seed", input.seed, 1, 0, MAX_SEED)? as u64,
    };
    let (setup, fit) = match input.fit_id {
        Some(fit_id) => {
            if input.nominal.is_some() {
                return Err(invalid(
                    "nominal",
                    "a study of a fit's twin is centred on its estimate: leave nominal out",
                ));
            }
            let no_fit = || invalid("fit_id", format!("there is no fit {fit_id}"));
            if *scope != Scope::All {
                let fit = store::audit::Subject::Fit(fit_id);
                let participant = store::audit::participant_of(&state.pool, &fit).await?;
                if !super::reaches(&state.pool, scope, participant).await? {
                    return Err(no_fit());
                }
            }
            let row = store::fits::get(&state.pool, fit_id)
                .await?
                .ok_or_else(no_fit)?;
            if input.model.is_some_and(|m| m != row.model) {
                return Err(invalid(
                    "model",
                    format!("fit {fit_id} is of the {} model", row.model),
                ));
            }
            let report = row.report()?;
            let centre =
                StudyCentre::Twin(row.model, report.estimate, &report.uncertainty.parameters);
            let setup = study_setup(centre, &choices).map_err(|e| study_error(&e, &choices))?;
            (setup, Some((fit_id, row.measurement_id)))
        }
        None => {
            if input.relative.is_some() {
                return Err(invalid(
                    "relative",
                    "applies to a fit's twin only (give fit_id)",
                ));
            }
            let model = input.model.unwrap_or(Circulation::Closed);
            let nominal = input.nominal.unwrap_or(Params::PAPER1_TRUE);
            nominal
                .validate(model)
                .map_err(|e| invalid(format!("nominal.{}", e.field), e.reason))?;
            if let Some(mut error) = super::simulate::outside_envelope(&nominal) {
                error.field = error.field.replacen("params.", "nominal.", 1);
                return Err(ApiError::Validation(vec![error]));
            }
            let centre = StudyCentre::Model(model, nominal);
            let setup = study_setup(centre, &choices).map_err(|e| study_error(&e, &choices))?;
            (setup, None)
        }
    };
    for r in &setup.ranges {
        let (lo, hi) = envelope(r.name);
        if r.lower < lo || r.upper > hi {
            return Err(invalid(
                format!("ranges.{}", r.name),
                format!(
                    "{} – {} leaves the box the model is solved in ({lo} – {hi}); give a \
                     range inside it or a smaller spread",
                    r.lower, r.upper
                ),
            ));
        }
    }
    Ok((setup, fit))
}

/// A set-up error as the field of the request it comes from.
fn study_error(e: &SensitivityError, choices: &StudyChoices) -> ApiError {
    let field = match e {
        SensitivityError::Range(name, _) => format!("ranges.{name}"),
        SensitivityError::NotInStudy(name) if choices.ranges.contains_key(name) => {
            format!("ranges.{name}")
        }
        SensitivityError::NotInStudy(_) | SensitivityError::NothingVaried => "fixed".into(),
        SensitivityError::Spread(_) => "spread".into(),
        SensitivityError::TooFewSamples(_) => "samples".into(),
        SensitivityError::Failures { .. } | SensitivityError::Stopped => "body".into(),
    };
    invalid(field, e.to_string())
}

fn ssrm_setup(input: &SsrmInput) -> Result<SsrmSetup, ApiError> {
    let paper1 = SsrmSetup::paper1(input.scenario, 50);
    let setup = SsrmSetup {
        starts: within("starts", input.starts, 50, 1, MAX_SSRM_STARTS)? as usize,
        seed: within("seed", input.seed, paper1.seed as i64, 0, MAX_SEED)? as u64,
        noise_seed: within(
            "noise_seed",
            input.noise_seed,
            paper1.noise_seed as i64,
            0,
            MAX_SEED,
        )? as u64,
        ranking: input.ranking.clone().unwrap_or(paper1.ranking),
        ..paper1
    };
    setup.check().map_err(|e| match e.split_once(": ") {
        Some((field, message)) => invalid(field, message),
        None => invalid("body", e),
    })?;
    Ok(setup)
}

async fn queue_sensitivity(
    State(state): State<AppState>,
    req: Request,
) -> Result<Response, ApiError> {
    accept(
        state,
        req,
        |state, scope, input: SensitivityInput| async move {
            let (setup, fit) = sensitivity_setup(&state, &scope, &input).await?;
            Ok(NewAnalysis {
                kind: JobKind::Sensitivity,
                model: setup.model,
                fit,
                planned: setup.simulations() as i64,
                request: serde_json::to_string(&setup).map_err(anyhow::Error::from)?,
            })
        },
    )
    .await
}

async fn queue_ssrm(State(state): State<AppState>, req: Request) -> Result<Response, ApiError> {
    accept(state, req, |_, _, input: SsrmInput| async move {
        let setup = ssrm_setup(&input)?;
        Ok(NewAnalysis {
            kind: JobKind::Ssrm,
            model: Circulation::Closed,
            fit: None,
            planned: setup.fits() as i64,
            request: serde_json::to_string(&setup).map_err(anyhow::Error::from)?,
        })
    })
    .await
}

/// Read the body, honour an `Idempotency-Key`, resolve the request with `resolve` and
/// queue it: 202 with the analysis and its Location.
async fn accept<T, F, Fut>(state: AppState, req: Request, resolve: F) -> Result<Response, ApiError>
where
    T: serde::de::DeserializeOwned + Serialize + Send + 'static,
    F: FnOnce(AppState, Scope, T) -> Fut,
    Fut: std::future::Future<Output = Result<NewAnalysis, ApiError>>,
{
    use axum::extract::FromRequest;
    let headers = req.headers().clone();
    let key = req.extensions().get::<super::idempotency::KeyId>().copied();
    let scope = req
        .extensions()
        .get::<Credential>()
        .map(|c| c.scope.clone())
        .ok_or_else(|| ApiError::Internal(anyhow::anyhow!("a request without its credential")))?;
    let path = req.uri().path().to_string();
    let Body(input) = Body::<T>::from_request(req, &state).await?;
    let claim = super::idempotency::claim(&headers, key, &path, &input)?;
    if let Some(claim) = &claim
        && let Some(resource) = super::idempotency::earlier(&state.pool, claim).await?
    {
        return replay(&state, &resource).await;
    }
    let analysis = resolve(state.clone(), scope, input).await?;
    let queued = queue::enqueue_analysis(
        &state.pool,
        &analysis,
        state.config.queue_limit,
        claim.as_ref(),
    )
    .await;
    let job = match queued {
        Ok(job) => job.ok_or(ApiError::QueueFull)?,
        Err(e) => {
            let first =
                super::idempotency::created_concurrently(&state.pool, claim.as_ref(), e).await?;
            return replay(&state, &first).await;
        }
    };
    state.wake.notify_one();
    let location = format!("/v1/analyses/{}", job.id);
    Ok((
        StatusCode::ACCEPTED,
        [(header::LOCATION, location)],
        Json(view(&state, job).await?),
    )
        .into_response())
}

/// The answer to a retried request: the analysis the first one queued, as it now is.
async fn replay(state: &AppState, resource: &str) -> Result<Response, ApiError> {
    let id = super::idempotency::resource_id(resource)?;
    let job = analysis_job(state, id)
        .await
        .map_err(|_| ApiError::NotFound("analysis (it was deleted)"))?;
    let mut response = (
        StatusCode::ACCEPTED,
        [(header::LOCATION, resource.to_string())],
        Json(view(state, job).await?),
    )
        .into_response();
    super::idempotency::mark_replayed(&mut response);
    Ok(response)
}

/// An analysis: its job, the set-up it runs, and the report once it succeeded.
#[derive(Serialize)]
struct AnalysisView {
    id: i64,
    kind: JobKind,
    model: Circulation,
    /// The fit whose twin a sensitivity study varies.
    #[serde(skip_serializing_if = "Option::is_none")]
    fit: Option<String>,
    state: JobState,
    /// The job, with its progress.
    job: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    error: Option<String>,
    created_at: String,
    finished_at: Option<String>,
    /// The set-up, as resolved when the analysis was accepted.
    setup: serde_json::Value,
    /// The report, once the job succeeded.
    #[serde(skip_serializing_if = "Option::is_none")]
    report: Option<serde_json::Value>,
}

async fn view(state: &AppState, job: Job) -> Result<AnalysisView, ApiError> {
    let report = match job.state {
        JobState::Succeeded => store::analyses::report(&state.pool, job.id).await?,
        _ => None,
    };
    let setup = job.request()?.unwrap_or(serde_json::Value::Null);
    Ok(AnalysisView {
        id: job.id,
        kind: job.kind,
        model: job.model,
        fit: job.fit_id.map(|id| format!("/v1/fits/{id}")),
        state: job.state,
        job: format!("/v1/jobs/{}", job.id),
        error: job.error,
        created_at: job.created_at,
        finished_at: job.finished_at,
        setup,
        report,
    })
}

/// The job of analysis `id`; 404 when there is none or the job is no analysis.
async fn analysis_job(state: &AppState, id: i64) -> Result<Job, ApiError> {
    queue::get(&state.pool, id)
        .await?
        .filter(|job| job.kind.is_analysis())
        .ok_or(ApiError::NotFound("analysis"))
}

async fn show(
    State(state): State<AppState>,
    headers: HeaderMap,
    Id(id): Id,
) -> Result<Response, ApiError> {
    let job = analysis_job(&state, id).await?;
    Ok(with_etag(&headers, &view(&state, job).await?))
}

/// Remove an analysis and its report; one still queued or running is cancelled first.
async fn remove(State(state): State<AppState>, Id(id): Id) -> Result<Response, ApiError> {
    analysis_job(&state, id).await?;
    queue::cancel(&state.pool, id).await?;
    queue::delete(&state.pool, id).await?;
    Ok(StatusCode::NO_CONTENT.into_response())
}

/// An SSRM's mean absolute percentage errors as grouped bars (one group per subset).
async fn plot(State(state): State<AppState>, Id(id): Id) -> Result<Response, ApiError> {
    let job = analysis_job(&state, id).await?;
    if job.kind != JobKind::Ssrm {
        return Err(ApiError::NotFound(
            "plot of this analysis (only SSRM analyses are drawn)",
        ));
    }
    let report: crate::analysis::ssrm::SsrmReport = store::analyses::report(&state.pool, id)
        .await?
        .ok_or(ApiError::NotFound(
            "report of this analysis yet (it has not succeeded)",
        ))?;
    super::fits::svg(move || crate::analysis::plots::ssrm_plot(&report)).await
}
