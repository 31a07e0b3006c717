//! `/v1/participants/{id}/measurements` and `/v1/measurements/{id}`: one visit's upload,
//! validated, stored with its fit jobs in one transaction.

use super::extract::{Body, Id, QueryParams};
use super::{ApiError, AppState, FieldError, Page, Paged, with_etag};
use crate::ingest::PressureKind;
use crate::store::{self, measurements::NewMeasurement};
use crate::upload::{VisitUpload, parts};
use axum::extract::State;
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::{Json, Router};
use serde::Serialize;

pub fn router() -> Router<AppState> {
    Router::new()
        .route("/v1/participants/{id}/measurements", get(list).post(create))
        .route("/v1/measurements/{id}", get(show))
}

/// A measurement as returned.
#[derive(Serialize)]
struct MeasurementView {
    id: i64,
    participant_id: i64,
    measured_on: Option<String>,
    day_label: Option<String>,
    pressure_kind: PressureKind,
    /// The upload as accepted.
    input: serde_json::Value,
    /// Heart period used, s.
    period: f64,
    /// Body surface area used, m².
    bsa: f64,
    /// The preprocessing report, for raw recordings.
    #[serde(skip_serializing_if = "Option::is_none")]
    preprocessing: Option<crate::ingest::prepare::PreprocessReport>,
    /// What the transfer to central pressure did, when the upload asked for it.
    #[serde(skip_serializing_if = "Option::is_none")]
    transfer: Option<crate::ingest::transfer::TransferReport>,
    jobs: Vec<JobLink>,
    created_at: String,
    updated_at: String,
}

#[derive(Serialize)]
struct JobLink {
    id: i64,
    href: String,
}

impl JobLink {
    /// The links of jobs `ids`, in their order.
    fn all(ids: Vec<i64>) -> Vec<JobLink> {
        ids.into_iter()
            .map(|id| JobLink {
                id,
                href: format!("/v1/jobs/{id}"),
            })
            .collect()
    }
}

fn view(
    row: store::measurements::MeasurementRow,
    jobs: Vec<i64>,
) -> Result<MeasurementView, ApiError> {
    let prepared = row.prepared()?;
    let input = row.upload()?;
    Ok(MeasurementView {
        id: row.id,
        participant_id: row.participant_id,
        measured_on: row.measured_on,
        day_label: row.day_label,
        pressure_kind: row.pressure_kind,
        input,
        period: prepared.measurement.period,
        bsa: prepared.measurement.bsa(),
        preprocessing: prepared.preprocessing,
        transfer: prepared.transfer,
        jobs: JobLink::all(jobs),
        created_at: row.created_at,
        updated_at: row.updated_at,
    })
}

/// The upload as JSON, or as `multipart/form-data` with a `metadata` part (the JSON
/// fields without the signals, plus `pressure_kind`) and the recordings: one CSV file
/// part per signal, `pressure` and `flow` (columns `time_s` and the signal), or a WFDB
/// record, its header as `wfdb_header` and each signal file as a `wfdb_dat` part whose
/// file name is the one the header gives, or FHIR R4 observations as a `fhir` part.
async fn upload(
    state: &AppState,
    req: axum::extract::Request,
    participant_id: i64,
) -> Result<VisitUpload, ApiError> {
    use axum::extract::FromRequest;
    let multipart = req
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.starts_with("multipart/form-data"));
    if !multipart {
        let Body(input) = Body::<VisitUpload>::from_request(req, state).await?;
        return Ok(input);
    }
    let form = axum::extract::Multipart::from_request(req, state)
        .await
        .map_err(|e| ApiError::BadRequest(format!("unreadable multipart body: {e}")))?;
    let form = read_form(state, form).await?;
    // A FHIR part's subject must be this participant.
    let external_id = match form.fhir {
        Some(_) => {
            store::participants::get(&state.pool, participant_id)
                .await?
                .ok_or(ApiError::NotFound("participant"))?
                .external_id
        }
        None => String::new(),
    };
    // Parsing the recordings is CPU work: off the async threads, like preprocessing.
    off_runtime(move || {
        form.upload(&external_id)
            .map_err(|p| ApiError::from(vec![p]))
    })
    .await
}

/// The parts of an upload's multipart form, each sent at most once (`wfdb_dat` once per
/// file name).
#[derive(Default)]
struct UploadForm {
    metadata: Option<String>,
    pressure: Option<String>,
    flow: Option<String>,
    wfdb_header: Option<String>,
    wfdb_files: Vec<(String, Vec<u8>)>,
    fhir: Option<String>,
}

impl UploadForm {
    /// The upload these parts make for the participant of external id `participant`,
    /// from CSV parts, a WFDB record or a FHIR part (one of them).
    fn upload(self, participant: &str) -> Result<VisitUpload, crate::upload::FieldProblem> {
        use crate::upload::FieldProblem;
        let csv = self.pressure.is_some() || self.flow.is_some();
        let wfdb = self.wfdb_header.is_some() || !self.wfdb_files.is_empty();
        let fhir = self.fhir.is_some();
        if [csv, wfdb, fhir].iter().filter(|given| **given).count() > 1 {
            return Err(FieldProblem::new(
                if fhir { "fhir" } else { "wfdb_header" },
                "send one of: the CSV parts `pressure` and `flow`, a WFDB record, a FHIR part",
            ));
        }
        let metadata = self.metadata.as_deref();
        if let Some(text) = self.fhir.as_deref() {
            let recordings = parts::Recordings::Fhir {
                text,
                participant: Some(participant),
            };
            return parts::from_parts(metadata, recordings);
        }
        if !wfdb {
            let (pressure, flow) = (self.pressure.as_deref(), self.flow.as_deref());
            return parts::from_parts(metadata, parts::Recordings::Csv { pressure, flow });
        }
        let header = self.wfdb_header.ok_or_else(|| {
            FieldProblem::new("wfdb_header", "a WFDB record needs its header part")
        })?;
        let record = parts::WfdbRecord {
            header,
            files: self.wfdb_files,
        };
        parts::from_parts(metadata, parts::Recordings::Wfdb(&record))
    }
}

/// Every part of `form`, refusing unknown and repeated ones.
async fn read_form(
    state: &AppState,
    mut form: axum::extract::Multipart,
) -> Result<UploadForm, ApiError> {
    let unreadable = |e: axum::extract::multipart::MultipartError| {
        if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
            ApiError::PayloadTooLarge(state.config.body_limit)
        } else {
            ApiError::BadRequest(format!("unreadable multipart body: {e}"))
        }
    };
    // A part's content fails to read past the body limit.
    let too_large = |_| ApiError::PayloadTooLarge(state.config.body_limit);
    let twice = |name: &str| {
        ApiError::Validation(vec![FieldError::new(
            name,
            "this part was sent twice; send each part once",
        )])
    };
    let mut parts = UploadForm::default();
    while let Some(field) = form.next_field().await.map_err(unreadable)? {
        let name = field.name().unwrap_or("").to_string();
        if name == "wfdb_dat" {
            let file = field.file_name().unwrap_or("").to_string();
            if file.is_empty() {
                return Err(ApiError::Validation(vec![FieldError::new(
                    name,
                    "needs the file name the WFDB header gives (Content-Disposition filename)",
                )]));
            }
            let bytes = field.bytes().await.map_err(too_large)?;
            if parts.wfdb_files.iter().any(|(n, _)| *n == file) {
                return Err(twice(&format!("wfdb_dat ({file})")));
            }
            parts.wfdb_files.push((file, bytes.to_vec()));
            continue;
        }
        let text = field.text().await.map_err(too_large)?;
        let slot = match name.as_str() {
            "metadata" => &mut parts.metadata,
            "pressure" => &mut parts.pressure,
            "flow" => &mut parts.flow,
            "wfdb_header" => &mut parts.wfdb_header,
            "fhir" => &mut parts.fhir,
            other => {
                return Err(ApiError::Validation(vec![FieldError::new(
                    other,
                    "unknown part; send `metadata` with `pressure` and `flow` (CSV), with `wfdb_header` and `wfdb_dat` (WFDB) or with `fhir` (FHIR R4 observations)",
                )]));
            }
        };
        if slot.replace(text).is_some() {
            return Err(twice(&name));
        }
    }
    Ok(parts)
}

async fn create(
    State(state): State<AppState>,
    Id(participant_id): Id,
    req: axum::extract::Request,
) -> Result<Response, ApiError> {
    let headers = req.headers().clone();
    let key = req.extensions().get::<super::idempotency::KeyId>().copied();
    let path = req.uri().path().to_string();
    let input = upload(&state, req, participant_id).await?;
    // Hashing a recording for its idempotency claim is megabytes of work too.
    let (input, claim) = off_runtime(move || {
        let claim = super::idempotency::claim(&headers, key, &path, &input)?;
        Ok((input, claim))
    })
    .await?;
    if let Some(claim) = &claim
        && let Some(resource) = super::idempotency::earlier(&state.pool, claim).await?
    {
        return existing(&state, &resource).await;
    }
    let participant = store::participants::get(&state.pool, participant_id)
        .await?
        .ok_or(ApiError::NotFound("participant"))?;
    let height = participant.height_cm;
    let (input, input_json, prepared_json) = off_runtime(move || {
        let prepared = input.prepare(height).map_err(ApiError::from)?;
        let input_json = serde_json::to_string(&input).map_err(anyhow::Error::from)?;
        let prepared_json = serde_json::to_string(&prepared).map_err(anyhow::Error::from)?;
        Ok((input, input_json, prepared_json))
    })
    .await?;
    let models = input.models();
    let new = NewMeasurement {
        participant_id,
        measured_on: input.measured_on.as_deref(),
        day_label: input.day_label.as_deref(),
        pressure_kind: input.pressure.kind,
        input: input_json,
        prepared: prepared_json,
    };
    let inserted = crate::jobs::enqueue_visit(
        &state.pool,
        &new,
        &models,
        state.config.fits_per_job,
        state.config.queue_limit,
        claim.as_ref(),
    )
    .await;
    let (row, jobs) = match inserted {
        Ok(inserted) => inserted.ok_or(ApiError::QueueFull)?,
        Err(e) => {
            let first =
                super::idempotency::created_concurrently(&state.pool, claim.as_ref(), e).await?;
            return existing(&state, &first).await;
        }
    };
    state.wake.notify_one();
    let location = format!("/v1/measurements/{}", row.id);
    Ok((
        StatusCode::CREATED,
        [(header::LOCATION, location)],
        Json(view(row, jobs)?),
    )
        .into_response())
}

/// Longest a preprocessing or CSV parse may take, s.
pub const PREPROCESS_TIME_LIMIT_S: u64 = 20;

/// Run CPU-bound request work on tokio's blocking pool, so the async threads keep
/// answering (health checks, polling) while it runs, under [`PREPROCESS_TIME_LIMIT_S`].
async fn off_runtime<T: Send + 'static>(
    work: impl FnOnce() -> Result<T, ApiError> + Send + 'static,
) -> Result<T, ApiError> {
    let limit = std::time::Duration::from_secs(PREPROCESS_TIME_LIMIT_S);
    match tokio::time::timeout(limit, tokio::task::spawn_blocking(work)).await {
        Ok(Ok(result)) => result,
        Ok(Err(e)) => Err(ApiError::Internal(e.into())),
        Err(_) => Err(ApiError::Validation(vec![FieldError::new(
            "pressure",
            format!(
                "preprocessing took longer than {PREPROCESS_TIME_LIMIT_S} s; send a shorter recording"
            ),
        )])),
    }
}

/// The answer to a retried upload: 201 with the measurement the first one stored.
async fn existing(state: &AppState, resource: &str) -> Result<Response, ApiError> {
    let id = super::idempotency::resource_id(resource)?;
    let row = store::measurements::get(&state.pool, id)
        .await?
        .ok_or(ApiError::NotFound("measurement (it was deleted)"))?;
    let jobs = crate::jobs::queue::fit_job_ids(&state.pool, id).await?;
    let mut response = (
        StatusCode::CREATED,
        [(header::LOCATION, resource.to_string())],
        Json(view(row, jobs)?),
    )
        .into_response();
    super::idempotency::mark_replayed(&mut response);
    Ok(response)
}

async fn list(
    State(state): State<AppState>,
    Id(participant_id): Id,
    QueryParams(page): QueryParams<Page>,
) -> Result<Response, ApiError> {
    store::participants::get(&state.pool, participant_id)
        .await?
        .ok_or(ApiError::NotFound("participant"))?;
    let limit = page.limit()?;
    let rows = store::measurements::summaries_for_participant(
        &state.pool,
        participant_id,
        page.after()?,
        limit,
        page.updated_since()?,
    )
    .await?;
    let ids: Vec<i64> = rows.iter().map(|row| row.id).collect();
    let mut jobs = crate::jobs::queue::fit_job_ids_of(&state.pool, &ids).await?;
    let items: Vec<MeasurementSummaryView> = rows
        .into_iter()
        .map(|row| {
            let row_jobs = jobs.remove(&row.id).unwrap_or_default();
            summary(row, row_jobs)
        })
        .collect();
    Ok(Json(Paged::new(items, limit, |m| m.id)).into_response())
}

/// A measurement in a list: what identifies and dates it, the period and BSA used and
/// its jobs; the upload and the preprocessing report are on its own route (`href`).
#[derive(Serialize)]
struct MeasurementSummaryView {
    id: i64,
    href: String,
    participant_id: i64,
    measured_on: Option<String>,
    day_label: Option<String>,
    pressure_kind: PressureKind,
    period: f64,
    bsa: f64,
    jobs: Vec<JobLink>,
    created_at: String,
    updated_at: String,
}

fn summary(
    row: store::measurements::MeasurementSummary,
    job_ids: Vec<i64>,
) -> MeasurementSummaryView {
    let jobs = JobLink::all(job_ids);
    MeasurementSummaryView {
        id: row.id,
        href: format!("/v1/measurements/{}", row.id),
        participant_id: row.participant_id,
        measured_on: row.measured_on,
        day_label: row.day_label,
        pressure_kind: row.pressure_kind,
        period: row.period,
        bsa: crate::fit::setup::body_surface_area(row.height_cm, row.weight_kg),
        jobs,
        created_at: row.created_at,
        updated_at: row.updated_at,
    }
}

async fn show(
    State(state): State<AppState>,
    headers: HeaderMap,
    Id(id): Id,
) -> Result<Response, ApiError> {
    let row = store::measurements::get(&state.pool, id)
        .await?
        .ok_or(ApiError::NotFound("measurement"))?;
    let jobs = crate::jobs::queue::fit_job_ids(&state.pool, id).await?;
    Ok(with_etag(&headers, &view(row, jobs)?))
}
