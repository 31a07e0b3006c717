//! `/v1/participants/{id}/measurements` and `/v1/measurements/{id}`: one visit's upload,
//! validated, stored with its fit jobs in one transaction.

use super::extract::{Body, Id, QueryParams};
use super::{ApiError, AppState, FieldError, Page, Paged, with_etag};
use crate::fit::{CuffErrors, Measurement};
use crate::ingest::prepare::{Calibration, CycleMode, PreprocessError};
use crate::ingest::{PreparedVisit, PressureKind, Signal, cycles::DetectionSettings};
use crate::model::Circulation;
use crate::store::{self, measurements::NewMeasurement};
use axum::extract::State;
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::{Json, Router};
use serde::{Deserialize, Serialize};

pub fn router() -> Router<AppState> {
    Router::new()
        .route("/v1/participants/{id}/measurements", get(list).post(create))
        .route("/v1/measurements/{id}", get(show))
}

/// Samples per waveform given to the fit (the thesis' 100 per cycle).
pub const FIT_SAMPLES: usize = 100;

#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
enum BpSource {
    AbpmAwake,
    Office,
}

impl BpSource {
    /// Default measurement errors (SBP, DBP), mmHg: the awake ABPM mean averages some
    /// twenty readings (3 and 2 mmHg); an office value is one or a few readings, whose
    /// device error alone may be 5 ± 8 mmHg under the validation standards (6 and 4).
    fn default_sd(self) -> (f64, f64) {
        match self {
            BpSource::AbpmAwake => (3.0, 2.0),
            BpSource::Office => (6.0, 4.0),
        }
    }
}

#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq, Eq)]
enum SvSource {
    #[serde(rename = "4d")]
    FourD,
    #[serde(rename = "lvot")]
    Lvot,
}

impl SvSource {
    /// Default relative measurement error of the stroke volume: 5 % by 4D flow MRI, 10 %
    /// by LVOT Doppler (the outflow-tract diameter enters squared).
    fn default_relative_sd(self) -> f64 {
        match self {
            SvSource::FourD => 0.05,
            SvSource::Lvot => 0.10,
        }
    }
}

/// One pressure cycle from the systolic upstroke.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct PressureInput {
    kind: PressureKind,
    samples: Vec<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    sampling_rate_hz: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    times_s: Option<Vec<f64>>,
}

/// One visit as uploaded.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct MeasurementInput {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    measured_on: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    day_label: Option<String>,
    weight_kg: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    height_cm: Option<f64>,
    sbp: f64,
    dbp: f64,
    bp_source: BpSource,
    sv: f64,
    sv_source: SvSource,
    /// Measurement error (standard deviation) of `sbp`, mmHg; by `bp_source` if absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    sbp_sd: Option<f64>,
    /// Of `dbp`, mmHg.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    dbp_sd: Option<f64>,
    /// Of `sv`, mL; by `sv_source` if absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    sv_sd: Option<f64>,
    /// The closed loop's assumed mean venous pressure, mmHg (6 if absent).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    mvp: Option<f64>,
    /// Its standard deviation, mmHg (2 if absent).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    mvp_sd: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    heart_rate: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    vo2max: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    esv: Option<f64>,
    pressure: PressureInput,
    flow: Signal,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    models: Option<Vec<crate::model::Circulation>>,
    /// Present when `pressure` and `flow` are raw multi-cycle recordings.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    preprocessing: Option<PreprocessingInput>,
}

/// How raw recordings are turned into one cycle.
#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct PreprocessingInput {
    mode: CycleMode,
}

/// A calendar date `YYYY-MM-DD` (RFC 3339 full-date: the day exists in its month).
fn is_date(s: &str) -> bool {
    let b = s.as_bytes();
    let digits = |r: std::ops::Range<usize>| -> Option<u32> {
        b[r.clone()]
            .iter()
            .all(u8::is_ascii_digit)
            .then(|| s[r].parse().ok())
            .flatten()
    };
    if b.len() != 10 || b[4] != b'-' || b[7] != b'-' {
        return false;
    }
    let (Some(year), Some(month), Some(day)) = (digits(0..4), digits(5..7), digits(8..10)) else {
        return false;
    };
    let leap = year % 4 == 0 && (year % 100 != 0 || year % 400 == 0);
    let days = match month {
        1 | 3 | 5 | 7 | 8 | 10 | 12 => 31,
        4 | 6 | 9 | 11 => 30,
        2 if leap => 29,
        2 => 28,
        _ => return false,
    };
    (1..=days).contains(&day)
}

/// Validate an upload; every problem is reported at once.
fn prepare(input: &MeasurementInput, participant_height: f64) -> Result<PreparedVisit, ApiError> {
    let mut errors = Vec::new();
    let mut range = |field: &str, v: f64, lo: f64, hi: f64, unit: &str| {
        if !(v.is_finite() && (lo..=hi).contains(&v)) {
            errors.push(FieldError::new(
                field,
                format!("{v} {unit} is outside {lo}–{hi} {unit}"),
            ));
        }
    };
    range("weight_kg", input.weight_kg, 2.0, 400.0, "kg");
    if let Some(h) = input.height_cm {
        range("height_cm", h, 50.0, 250.0, "cm");
    }
    range("sbp", input.sbp, 40.0, 300.0, "mmHg");
    range("dbp", input.dbp, 20.0, 200.0, "mmHg");
    if let Some(hr) = input.heart_rate {
        range("heart_rate", hr, 20.0, 250.0, "bpm");
    }
    if let Some(v) = input.vo2max {
        range("vo2max", v, 5.0, 100.0, "mL/kg/min");
    }
    if let Some(v) = input.esv {
        range("esv", v, 1.0, 500.0, "mL");
    }
    if let Some(v) = input.mvp {
        range("mvp", v, 0.0, 30.0, "mmHg");
    }
    // Standard deviations divide the likelihood's residuals: they must be positive.
    let sd_errors: Vec<FieldError> = [
        ("sbp_sd", input.sbp_sd, 50.0, "mmHg"),
        ("dbp_sd", input.dbp_sd, 50.0, "mmHg"),
        ("sv_sd", input.sv_sd, 100.0, "mL"),
        ("mvp_sd", input.mvp_sd, 20.0, "mmHg"),
    ]
    .into_iter()
    .filter_map(|(field, v, hi, unit)| {
        let v = v?;
        (!(v.is_finite() && v > 0.0 && v <= hi)).then(|| {
            FieldError::new(
                field,
                format!("{v} {unit} is outside (0, {hi}] {unit}: a standard deviation is positive"),
            )
        })
    })
    .collect();
    if !(input.sv.is_finite() && input.sv > 0.0) {
        errors.push(FieldError::new(
            "sv",
            format!("stroke volume must be positive, got {}", input.sv),
        ));
    } else {
        range("sv", input.sv, 1.0, 300.0, "mL");
    }
    if input.sbp.is_finite() && input.dbp.is_finite() && input.sbp <= input.dbp {
        errors.push(FieldError::new(
            "sbp",
            format!(
                "systolic pressure {} must exceed diastolic {}",
                input.sbp, input.dbp
            ),
        ));
    }
    errors.extend(sd_errors);
    if input.measured_on.is_none() && input.day_label.is_none() {
        errors.push(FieldError::new(
            "measured_on",
            "give measured_on (YYYY-MM-DD) or day_label",
        ));
    }
    if let Some(d) = &input.measured_on
        && !is_date(d)
    {
        errors.push(FieldError::new(
            "measured_on",
            format!("`{d}` is not a date of the form YYYY-MM-DD"),
        ));
    }
    if input
        .day_label
        .as_ref()
        .is_some_and(|l| l.is_empty() || l.len() > 100)
    {
        errors.push(FieldError::new("day_label", "must be 1 to 100 characters"));
    }
    if input.models.as_ref().is_some_and(|m| m.is_empty()) {
        errors.push(FieldError::new(
            "models",
            "name at least one model, or leave it out for both",
        ));
    }
    let pressure = Signal {
        samples: input.pressure.samples.clone(),
        sampling_rate_hz: input.pressure.sampling_rate_hz,
        times_s: input.pressure.times_s.clone(),
    };
    for (prefix, signal) in [("pressure", &pressure), ("flow", &input.flow)] {
        for issue in signal.issues() {
            errors.push(FieldError::new(
                format!("{prefix}.{}", issue.field),
                issue.message,
            ));
        }
    }
    if errors.is_empty() && input.preprocessing.is_none() {
        let period = pressure.duration();
        if !(0.25..=3.0).contains(&period) {
            errors.push(FieldError::new(
                "pressure",
                format!("the cycle lasts {period:.3} s; one heart cycle of 0.25–3 s is expected"),
            ));
        }
    }
    if !errors.is_empty() {
        return Err(ApiError::Validation(errors));
    }
    let height_cm = input.height_cm.unwrap_or(participant_height);
    let (mut measurement, preprocessing) = match input.preprocessing {
        None => (
            Measurement {
                period: pressure.duration(),
                pressure: pressure.resample(FIT_SAMPLES),
                flow: input.flow.resample(FIT_SAMPLES),
                sbp: input.sbp,
                dbp: input.dbp,
                sv: input.sv,
                height_cm,
                weight_kg: input.weight_kg,
                cuff_sd: None,
                mvp: None,
            },
            None,
        ),
        Some(p) => {
            let bp = Some((input.sbp, input.dbp));
            let calibration = Calibration {
                abpm_awake: bp.filter(|_| input.bp_source == BpSource::AbpmAwake),
                office: bp.filter(|_| input.bp_source == BpSource::Office),
                sv_4d: Some(input.sv).filter(|_| input.sv_source == SvSource::FourD),
                sv_lvot: Some(input.sv).filter(|_| input.sv_source == SvSource::Lvot),
            };
            let prepared = crate::ingest::prepare::prepare(
                &pressure.recording(),
                &input.flow.recording(),
                &calibration,
                p.mode,
                FIT_SAMPLES,
                &DetectionSettings::default(),
            )
            .map_err(|e| {
                let field = match e {
                    PreprocessError::Pressure(_) => "pressure",
                    PreprocessError::Flow(_) => "flow",
                    PreprocessError::Calibration(_) => "sbp",
                };
                ApiError::Validation(vec![FieldError::new(field, e.to_string())])
            })?;
            (
                prepared.measurement(height_cm, input.weight_kg),
                Some(prepared.report),
            )
        }
    };
    let (sbp_sd, dbp_sd) = input.bp_source.default_sd();
    measurement.cuff_sd = Some(CuffErrors {
        sbp: input.sbp_sd.unwrap_or(sbp_sd),
        dbp: input.dbp_sd.unwrap_or(dbp_sd),
        sv: input
            .sv_sd
            .unwrap_or(input.sv_source.default_relative_sd() * measurement.sv),
    });
    if input.mvp.is_some() || input.mvp_sd.is_some() {
        let default = crate::fit::likelihood::MvpAssumption::DEFAULT;
        measurement.mvp = Some(crate::fit::likelihood::MvpAssumption {
            mean: input.mvp.unwrap_or(default.mean),
            sd: input.mvp_sd.unwrap_or(default.sd),
        });
    }
    measurement
        .validate()
        .map_err(|e| ApiError::Validation(vec![FieldError::new(e.field, e.reason)]))?;
    Ok(PreparedVisit {
        measurement,
        esv: input.esv,
        preprocessing,
    })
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
    jobs: Vec<JobLink>,
    created_at: String,
    updated_at: String,
}

#[derive(Serialize)]
struct JobLink {
    id: i64,
    href: String,
}

fn view(
    row: store::measurements::MeasurementRow,
    jobs: Vec<i64>,
) -> Result<MeasurementView, ApiError> {
    let prepared: PreparedVisit =
        serde_json::from_str(&row.prepared).map_err(anyhow::Error::from)?;
    Ok(MeasurementView {
        id: row.id,
        participant_id: row.participant_id,
        measured_on: row.measured_on,
        day_label: row.day_label,
        pressure_kind: row.pressure_kind,
        input: serde_json::from_str(&row.input).map_err(anyhow::Error::from)?,
        period: prepared.measurement.period,
        bsa: prepared.measurement.bsa(),
        preprocessing: prepared.preprocessing,
        jobs: jobs
            .into_iter()
            .map(|id| JobLink {
                id,
                href: format!("/v1/jobs/{id}"),
            })
            .collect(),
        created_at: row.created_at,
        updated_at: row.updated_at,
    })
}

/// The upload as JSON, or as `multipart/form-data` with a `metadata` part (the JSON
/// fields without the signals, plus `pressure_kind`) and one CSV file part per signal,
/// `pressure` and `flow` (columns `time_s` and the signal).
async fn upload(
    state: &AppState,
    req: axum::extract::Request,
) -> Result<MeasurementInput, ApiError> {
    use axum::extract::FromRequest;
    let multipart = req
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.starts_with("multipart/form-data"));
    if !multipart {
        let Body(input) = Body::<MeasurementInput>::from_request(req, state).await?;
        return Ok(input);
    }
    let mut form = axum::extract::Multipart::from_request(req, state)
        .await
        .map_err(|e| ApiError::BadRequest(format!("unreadable multipart body: {e}")))?;
    let (mut metadata, mut pressure, mut flow) = (None, None, None);
    while let Some(field) = form.next_field().await.map_err(|e| {
        if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
            ApiError::PayloadTooLarge(state.config.body_limit)
        } else {
            ApiError::BadRequest(format!("unreadable multipart body: {e}"))
        }
    })? {
        let name = field.name().unwrap_or("").to_string();
        let text = field
            .text()
            .await
            .map_err(|_| ApiError::PayloadTooLarge(state.config.body_limit))?;
        let slot = match name.as_str() {
            "metadata" => &mut metadata,
            "pressure" => &mut pressure,
            "flow" => &mut flow,
            other => {
                return Err(ApiError::Validation(vec![FieldError::new(
                    other,
                    "unknown part; send `metadata`, `pressure` and `flow`",
                )]));
            }
        };
        if slot.replace(text).is_some() {
            return Err(ApiError::Validation(vec![FieldError::new(
                name,
                "this part was sent twice; send each part once",
            )]));
        }
    }
    // Parsing the CSV parts is CPU work: off the async threads, like preprocessing.
    off_runtime(move || multipart_input(metadata, pressure, flow)).await
}

/// The upload as a [`MeasurementInput`] from the texts of the multipart parts.
fn multipart_input(
    metadata: Option<String>,
    pressure: Option<String>,
    flow: Option<String>,
) -> Result<MeasurementInput, ApiError> {
    let missing =
        |part: &str| ApiError::Validation(vec![FieldError::new(part, "this part is required")]);
    let metadata = metadata.ok_or_else(|| missing("metadata"))?;
    let mut object: serde_json::Map<String, serde_json::Value> = serde_json::from_str(&metadata)
        .map_err(|e| {
            ApiError::Validation(vec![FieldError::new(
                "metadata",
                format!("not a JSON object: {e}"),
            )])
        })?;
    for signal in ["pressure", "flow"] {
        if object.contains_key(signal) {
            return Err(ApiError::Validation(vec![FieldError::new(
                format!("metadata.{signal}"),
                "send the signals as CSV parts, not in the metadata",
            )]));
        }
    }
    let kind = object.remove("pressure_kind").ok_or_else(|| {
        ApiError::Validation(vec![FieldError::new(
            "metadata.pressure_kind",
            "required with CSV uploads",
        )])
    })?;
    let signal = |part: &str, text: Option<String>| -> Result<serde_json::Value, ApiError> {
        let text = text.ok_or_else(|| missing(part))?;
        let (rec, _) = crate::ingest::csv::read_recording(&text, None)
            .map_err(|e| ApiError::Validation(vec![FieldError::new(part, e.to_string())]))?;
        if let Some(i) = rec.values.iter().position(|v| !v.is_finite()) {
            return Err(ApiError::Validation(vec![FieldError::new(
                part,
                format!(
                    "row {}: empty or non-finite value; uploads cannot have gaps",
                    i + 2
                ),
            )]));
        }
        Ok(serde_json::json!({"samples": rec.values, "times_s": rec.t}))
    };
    let mut p = signal("pressure", pressure)?;
    p["kind"] = kind;
    object.insert("pressure".into(), p);
    object.insert("flow".into(), signal("flow", flow)?);
    serde_path_to_error::deserialize(serde_json::Value::Object(object)).map_err(|e| {
        let path = e.path().to_string();
        ApiError::Validation(vec![FieldError::new(
            format!("metadata.{path}"),
            e.into_inner().to_string(),
        )])
    })
}

async fn create(
    State(state): State<AppState>,
    Id(participant_id): Id,
    req: axum::extract::Request,
) -> Result<Response, ApiError> {
    let headers = req.headers().clone();
    let key = req.extensions().get::<super::idempotency::KeyId>().copied();
    let path = req.uri().path().to_string();
    let input = upload(&state, req).await?;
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
        let prepared = prepare(&input, height)?;
        let input_json = serde_json::to_string(&input).map_err(anyhow::Error::from)?;
        let prepared_json = serde_json::to_string(&prepared).map_err(anyhow::Error::from)?;
        Ok((input, input_json, prepared_json))
    })
    .await?;
    // A set: each model once, in a fixed order, however often it was named.
    let models: Vec<Circulation> = [Circulation::Open, Circulation::Closed]
        .into_iter()
        .filter(|c| input.models.as_ref().is_none_or(|m| m.contains(c)))
        .collect();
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
    let jobs = store::measurements::job_ids(&state.pool, id).await?;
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
    let items: Vec<MeasurementSummaryView> = rows.into_iter().map(summary).collect();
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

fn summary(row: store::measurements::MeasurementSummary) -> MeasurementSummaryView {
    // group_concat keeps no order: jobs in id order, as on the measurement's route.
    let mut ids: Vec<i64> = row
        .job_ids
        .as_deref()
        .unwrap_or("")
        .split(',')
        .filter_map(|id| id.parse::<i64>().ok())
        .collect();
    ids.sort_unstable();
    let jobs = ids
        .into_iter()
        .map(|id| JobLink {
            id,
            href: format!("/v1/jobs/{id}"),
        })
        .collect();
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
    let jobs = store::measurements::job_ids(&state.pool, id).await?;
    Ok(with_etag(&headers, &view(row, jobs)?))
}

#[cfg(test)]
mod tests {
    use super::is_date;

    #[test]
    fn measured_on_is_a_calendar_date() {
        for good in ["2026-01-31", "2024-02-29", "2000-02-29", "1999-12-31"] {
            assert!(is_date(good), "{good}");
        }
        for bad in [
            "2026-02-29",
            "1900-02-29",
            "2026-04-31",
            "2026-13-01",
            "2026-00-10",
            "2026-1-01",
            "2026-01-01x",
            "20é6-01-1",
        ] {
            assert!(!is_date(bad), "{bad}");
        }
    }
}
