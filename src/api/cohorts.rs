//! Cohort statistics over the stored fits of the participants with one `cohort` tag:
//! `GET /v1/cohorts/{tag}/variability` and `GET /v1/cohorts/{tag}/changes`, each for
//! one model and pressure kind.

use super::extract::QueryParams;
use super::{ApiError, AppState, FieldError};
use crate::analysis::cohort::{
    CohortQuality, Covariate, EstimateSelection, ParticipantVisits, VisitCovariates,
    change_correlations, change_regression, mixed_model, quality, select, trusted, variability,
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
/// fits have more than one); which of their estimates: `estimates` (default `trusted`).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CohortQuery {
    model: Option<Circulation>,
    pressure_kind: Option<PressureKind>,
    estimates: Option<EstimateSelection>,
}

/// A cohort's fits of one model and pressure kind: what they are worth, and the
/// participants with the estimates selected.
struct Cohort {
    model: Circulation,
    pressure_kind: PressureKind,
    estimates: EstimateSelection,
    quality: CohortQuality,
    participants: Vec<ParticipantVisits>,
}

/// The cohort's participants with their fitted visits of one model and pressure kind,
/// after the selection of estimates (the quality is counted before it).
async fn cohort(state: &AppState, tag: &str, q: &CohortQuery) -> Result<Cohort, ApiError> {
    let (model, pressure_kind, all) = load(state, tag, q).await?;
    let estimates = q.estimates.unwrap_or_default();
    let quality = quality(&all);
    let participants = select(all, estimates);
    if participants.is_empty() {
        return Err(ApiError::Validation(vec![FieldError::new(
            "estimates",
            format!(
                "none of the cohort's {} fit(s) converged; estimates=all shows them anyway",
                quality.fits
            ),
        )]));
    }
    Ok(Cohort {
        model,
        pressure_kind,
        estimates,
        quality,
        participants,
    })
}

/// Every fitted visit of the cohort with one model and pressure kind.
async fn load(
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
            posterior: None,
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
    /// The estimates used: `trusted` (converged fits, parameters off their bounds and
    /// identifiable) or `all`.
    estimates: EstimateSelection,
    /// Counted over every fit, before the selection.
    quality: CohortQuality,
    /// Participants and visits with estimates used.
    participants: usize,
    visits: usize,
    parameters: T,
}

fn view<T: Serialize>(tag: String, cohort: Cohort, parameters: T) -> Response {
    Json(CohortView {
        cohort: tag,
        model: cohort.model,
        pressure_kind: cohort.pressure_kind,
        estimates: cohort.estimates,
        participants: cohort.participants.len(),
        visits: cohort.participants.iter().map(|p| p.visits.len()).sum(),
        quality: cohort.quality,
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
    let cohort = cohort(&state, &tag, &q).await?;
    let result = variability(&cohort.participants);
    Ok(view(tag, cohort, result))
}

/// Pearson correlation of the model's and the conventional estimates' changes between
/// consecutive visits, pooled and per visit pair, and how many of the changes are
/// resolvable increases or decreases.
async fn show_changes(
    State(state): State<AppState>,
    Path(tag): Path<String>,
    QueryParams(q): QueryParams<CohortQuery>,
) -> Result<Response, ApiError> {
    let mut cohort = cohort(&state, &tag, &q).await?;
    // The change probabilities read the visits' reliable posteriors, as /changes does.
    let mut posteriors = std::collections::HashMap::new();
    for (fit_id, result) in store::posteriors::latest_of_cohort(&state.pool, &tag).await? {
        let posterior: crate::posterior::Posterior =
            serde_json::from_str(&result).map_err(anyhow::Error::from)?;
        if let Some(p) = crate::analysis::tracking::VisitPosterior::of(&posterior) {
            posteriors.insert(fit_id, p);
        }
    }
    for visit in cohort.participants.iter_mut().flat_map(|p| &mut p.visits) {
        visit.posterior = posteriors.remove(&visit.fit_id);
    }
    let result = change_correlations(&cohort.participants);
    Ok(view(tag, cohort, result))
}

/// `GET /v1/cohorts/{tag}/regression`: which fits, which parameter, on what, how.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RegressionQuery {
    model: Option<Circulation>,
    pressure_kind: Option<PressureKind>,
    estimates: Option<EstimateSelection>,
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
    let which = CohortQuery {
        model: q.model,
        pressure_kind: q.pressure_kind,
        estimates: q.estimates,
    };
    let cohort = cohort(&state, &tag, &which).await?;
    let participants = &cohort.participants;
    let result = match method {
        Method::Ols => change_regression(participants, q.parameter, &covariates),
        Method::Mixed => mixed_model(participants, q.parameter, &covariates),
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
    Ok(view(tag, cohort, result))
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
    estimates: Option<EstimateSelection>,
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
    /// `trusted`: pairs where both estimates are from converged fits, off their bounds
    /// and identifiable; `all`: every pair.
    estimates: EstimateSelection,
    pairs: usize,
    /// Pairs left out because an estimate was not trusted.
    pairs_left_out: usize,
    test: crate::analysis::stats::PairedT,
}

/// A paired t-test of one parameter's estimates: closed against open loop on the same
/// visits, or finger against carotid waveforms of the same participant and day.
async fn show_paired(
    State(state): State<AppState>,
    Path(tag): Path<String>,
    QueryParams(q): QueryParams<PairedQuery>,
) -> Result<Response, ApiError> {
    let estimates = q.estimates.unwrap_or_default();
    let parameter = q.parameter;
    // The estimate and whether it is trusted.
    let estimate = |row: &store::fits::CohortFitRow| -> Result<Option<(f64, bool)>, ApiError> {
        let fit: TrackedFit = serde_json::from_str(&row.tracking).map_err(anyhow::Error::from)?;
        let trusted = trusted(&fit, parameter);
        Ok(fit.params.get(&parameter).map(|&v| (v, trusted)))
    };
    let mut pairs: Vec<(f64, f64)> = Vec::new();
    let mut left_out = 0;
    let mut pair = |a: Option<(f64, bool)>, b: Option<(f64, bool)>| {
        if let (Some((x, x_ok)), Some((y, y_ok))) = (a, b) {
            if estimates == EstimateSelection::All || (x_ok && y_ok) {
                pairs.push((x, y));
            } else {
                left_out += 1;
            }
        }
    };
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
                pair(estimate(a)?, estimate(b)?);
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
                pair(estimate(a)?, estimate(b)?);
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
        estimates,
        pairs: pairs.len(),
        pairs_left_out: left_out,
        test,
    })
    .into_response())
}
