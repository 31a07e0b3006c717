//! Cohort statistics over the stored fits of the participants with one `cohort` tag:
//! `GET /v1/cohorts/{tag}/variability` and `GET /v1/cohorts/{tag}/changes`, each for
//! one model and pressure kind.

use super::extract::QueryParams;
use super::{ApiError, AppState, FieldError};
use crate::analysis::cohort::{
    Covariate, ParticipantVisits, VisitCovariates, change_correlations, change_regression,
    mixed_model, variability,
};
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
        .route("/v1/cohorts/{tag}/regression", get(show_regression))
        .route("/v1/cohorts/{tag}/paired", get(show_paired))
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
        let measured = VisitCovariates {
            bmi: row.weight_kg / (row.height_cm / 100.0).powi(2),
            sv: row.sv,
            vo2max: row.vo2max,
            year: row
                .measured_on
                .as_ref()
                .and_then(|d| d.get(..4)?.parse().ok()),
        };
        let visit = Visit {
            measurement_id: row.measurement_id,
            fit_id: row.fit_id,
            measured_on: row.measured_on,
            day_label: row.day_label,
            fit,
        };
        match out.last_mut() {
            Some(p) if p.participant_id == row.participant_id => {
                p.visits.push(visit);
                p.measured.push(measured);
            }
            _ => out.push(ParticipantVisits {
                participant_id: row.participant_id,
                sex: row.sex,
                birth_year: row.birth_year,
                visits: vec![visit],
                measured: vec![measured],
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

/// `GET /v1/cohorts/{tag}/regression`: which fits, which parameter, on what, how.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RegressionQuery {
    model: Option<Circulation>,
    pressure_kind: Option<PressureKind>,
    parameter: crate::model::ParamName,
    /// Comma-separated [`Covariate`]s (default `baseline`; for `mixed`, none).
    covariates: Option<String>,
    /// `ols` (default): the change from first to last visit; `mixed`: every visit's
    /// estimate with a random intercept per participant.
    method: Option<Method>,
}

#[derive(Clone, Copy, Debug, Deserialize, PartialEq)]
#[serde(rename_all = "lowercase")]
enum Method {
    Ols,
    Mixed,
}

/// Regression to the mean and covariate models (paper 3): OLS of the z-scored change
/// of a parameter on covariates, or a random-intercept mixed model over all visits.
async fn show_regression(
    State(state): State<AppState>,
    Path(tag): Path<String>,
    QueryParams(q): QueryParams<RegressionQuery>,
) -> Result<Response, ApiError> {
    let method = q.method.unwrap_or(Method::Ols);
    let covariates: Vec<Covariate> = match q.covariates.as_deref() {
        None if method == Method::Ols => vec![Covariate::Baseline],
        None | Some("") => vec![],
        Some(list) => list
            .split(',')
            .map(str::parse)
            .collect::<Result<_, String>>()
            .map_err(|e| ApiError::Validation(vec![FieldError::new("covariates", e)]))?,
    };
    let select = CohortQuery {
        model: q.model,
        pressure_kind: q.pressure_kind,
    };
    let (model, kind, participants) = cohort(&state, &tag, &select).await?;
    let result = match method {
        Method::Ols => change_regression(&participants, q.parameter, &covariates),
        Method::Mixed => mixed_model(&participants, q.parameter, &covariates),
    }
    .map_err(|e| {
        // A constant or collinear covariate is the covariates' fault; too few
        // participants with the parameter, the parameter's.
        let field = match e {
            crate::analysis::stats::StatsError::Degenerate(_) => "covariates",
            _ => "parameter",
        };
        ApiError::Validation(vec![FieldError::new(
            field,
            format!("cannot fit the regression: {e}"),
        )])
    })?;
    Ok(view(tag, model, kind, &participants, result))
}

/// `GET /v1/cohorts/{tag}/paired`: which parameter, and what against what.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PairedQuery {
    parameter: crate::model::ParamName,
    /// `models`: closed against open loop on the same visits (one pressure kind);
    /// `pressure_kinds`: finger against carotid on the same participant and day (one
    /// model).
    compare: Comparison,
    model: Option<Circulation>,
    pressure_kind: Option<PressureKind>,
}

#[derive(Clone, Copy, Debug, Deserialize, PartialEq)]
#[serde(rename_all = "snake_case")]
enum Comparison {
    Models,
    PressureKinds,
}

#[derive(Serialize)]
struct PairedView {
    cohort: String,
    parameter: crate::model::ParamName,
    /// What b and a are.
    b_minus_a: &'static str,
    pairs: usize,
    test: crate::analysis::stats::PairedT,
}

/// A paired t-test of one parameter's estimates: closed against open loop on the same
/// visits, or finger against carotid waveforms of the same participant and day.
async fn show_paired(
    State(state): State<AppState>,
    Path(tag): Path<String>,
    QueryParams(q): QueryParams<PairedQuery>,
) -> Result<Response, ApiError> {
    let estimate = |row: &store::fits::CohortFitRow| -> Result<Option<f64>, ApiError> {
        let fit: TrackedFit = serde_json::from_str(&row.tracking).map_err(anyhow::Error::from)?;
        Ok(fit.params.get(&q.parameter).copied())
    };
    let mut pairs: Vec<(f64, f64)> = Vec::new();
    let b_minus_a = match q.compare {
        Comparison::Models => {
            let open = store::fits::of_cohort(&state.pool, &tag, Circulation::Open).await?;
            let closed = store::fits::of_cohort(&state.pool, &tag, Circulation::Closed).await?;
            for a in open
                .iter()
                .filter(|r| q.pressure_kind.is_none_or(|k| k == r.pressure_kind))
            {
                let Some(b) = closed.iter().find(|b| b.measurement_id == a.measurement_id) else {
                    continue;
                };
                if let (Some(x), Some(y)) = (estimate(a)?, estimate(b)?) {
                    pairs.push((x, y));
                }
            }
            "closed loop − open loop, same visits"
        }
        Comparison::PressureKinds => {
            let model = q.model.unwrap_or(Circulation::Closed);
            let rows = store::fits::of_cohort(&state.pool, &tag, model).await?;
            let day = |r: &store::fits::CohortFitRow| r.measured_on.clone().or(r.day_label.clone());
            for a in rows
                .iter()
                .filter(|r| r.pressure_kind == PressureKind::Carotid)
            {
                let Some(b) = rows.iter().find(|b| {
                    b.pressure_kind == PressureKind::Finger
                        && b.participant_id == a.participant_id
                        && day(b).is_some()
                        && day(b) == day(a)
                }) else {
                    continue;
                };
                if let (Some(x), Some(y)) = (estimate(a)?, estimate(b)?) {
                    pairs.push((x, y));
                }
            }
            "finger − carotid waveform, same participant and day"
        }
    };
    let (a, b): (Vec<f64>, Vec<f64>) = pairs.iter().copied().unzip();
    let test = crate::analysis::stats::paired_t(&a, &b).map_err(|e| {
        ApiError::Validation(vec![FieldError::new(
            "compare",
            format!("{} pair(s) of {}: {e}", pairs.len(), q.parameter),
        )])
    })?;
    Ok(Json(PairedView {
        cohort: tag,
        parameter: q.parameter,
        b_minus_a,
        pairs: pairs.len(),
        test,
    })
    .into_response())
}
