//! The answers to cohort questions (`GET /v1/cohorts/{tag}/…`, `hemotwin cohort`): from
//! the cohort's stored fits ([`CohortData`], loaded by [`crate::store::cohorts`]) to the
//! JSON view of one statistic ([`answer`]). Pure: the API and the command line load
//! the same data and call the same function, so they answer alike, errors included.

use super::cohort::{
    CohortQuality, Covariate, EstimateSelection, ParticipantVisits, VisitCovariates,
    change_correlations, change_regression, mixed_model, quality, select, trusted, variability,
};
use super::tracking::{TrackedFit, Visit, VisitPosterior};
use crate::fit::determination::Determination;
use crate::ingest::PressureKind;
use crate::model::{Circulation, ParamName};
use crate::store::fits::CohortFitRow;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;

/// Which fits: `model` (default closed) and `pressure_kind` (needed when the cohort's
/// fits have more than one); which of their estimates: `estimates` (default `trusted`).
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Selection {
    /// Model of the fits.
    pub model: Option<Circulation>,
    /// Pressure kind of the fits.
    pub pressure_kind: Option<PressureKind>,
    /// Of finger fits, the waveform as recorded (default) or the central one a
    /// transfer made of it: never both in one statistic.
    pub finger: Option<FingerWaveform>,
    /// `trusted` or `all`.
    pub estimates: Option<EstimateSelection>,
}

/// The regression statistic: which fits, which parameter, on what, how.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RegressionRequest {
    /// Model of the fits.
    pub model: Option<Circulation>,
    /// Pressure kind of the fits.
    pub pressure_kind: Option<PressureKind>,
    /// Of finger fits, the recorded or the central waveform ([`Selection::finger`]).
    pub finger: Option<FingerWaveform>,
    /// `trusted` or `all`.
    pub estimates: Option<EstimateSelection>,
    /// The parameter whose change is regressed.
    pub parameter: ParamName,
    /// Comma-separated [`Covariate`]s (default `baseline`; for `mixed`, none).
    pub covariates: Option<String>,
    /// `ols` (default): the change from first to last visit; `mixed`: every visit's
    /// estimate with a random intercept per participant.
    pub method: Option<Method>,
}

/// How the regression is fitted.
#[derive(Clone, Copy, Debug, Deserialize, PartialEq)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// Ordinary least squares of the first-to-last change.
    Ols,
    /// A random-intercept mixed model over every visit.
    Mixed,
}

/// The paired statistic: which parameter, and what against what.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PairedRequest {
    /// The parameter compared.
    pub parameter: ParamName,
    /// `models`: closed against open loop on the same visits (one pressure kind);
    /// `pressure_kinds`: finger against carotid on the same participant and day (one
    /// model); `windkessel`: the isolated Windkessel against the model on the same
    /// visits (one model, one pressure kind).
    pub compare: Comparison,
    /// Model of the fits (`pressure_kinds`, `windkessel`).
    pub model: Option<Circulation>,
    /// Pressure kind of the fits (`models`, `windkessel`).
    pub pressure_kind: Option<PressureKind>,
    /// Which finger estimates `pressure_kinds` compares with the carotid ones (as
    /// `model` and `pressure_kind`, ignored by the comparison it does not apply to).
    pub finger: Option<FingerWaveform>,
    /// `trusted` or `all`.
    pub estimates: Option<EstimateSelection>,
}

/// Which finger estimates a comparison of pressure kinds takes.
#[derive(Clone, Copy, Debug, Default, Deserialize, Serialize, PartialEq)]
#[serde(rename_all = "snake_case")]
pub enum FingerWaveform {
    /// Fits of the finger waveform as recorded (uploads without a transfer).
    #[default]
    Recorded,
    /// Fits of the central waveform a transfer made of it (docs/formats.md, "Central
    /// pressure from a peripheral waveform").
    Central,
}

/// What a paired test compares.
#[derive(Clone, Copy, Debug, Deserialize, PartialEq)]
#[serde(rename_all = "snake_case")]
pub enum Comparison {
    /// Closed against open loop.
    Models,
    /// Finger against carotid.
    PressureKinds,
    /// The isolated Windkessel against the model (`docs/model.md`, "The isolated
    /// Windkessel"), the comparison the thesis proposes.
    Windkessel,
}

/// One cohort question.
#[derive(Clone, Debug)]
pub enum CohortRequest {
    /// Single-visit, multiple-visit and population IQR/median of every parameter.
    Variability(Selection),
    /// Correlations of the model's and the conventional estimates' changes.
    Changes(Selection),
    /// Regression to the mean and covariate models.
    Regression(RegressionRequest),
    /// A paired t-test.
    Paired(PairedRequest),
}

impl CohortRequest {
    /// The models whose fits the answer reads.
    pub fn models(&self) -> Vec<Circulation> {
        let model = |m: Option<Circulation>| vec![m.unwrap_or(Circulation::Closed)];
        match self {
            CohortRequest::Variability(s) | CohortRequest::Changes(s) => model(s.model),
            CohortRequest::Regression(r) => model(r.model),
            CohortRequest::Paired(p) => match p.compare {
                Comparison::Models => vec![Circulation::Open, Circulation::Closed],
                Comparison::PressureKinds | Comparison::Windkessel => model(p.model),
            },
        }
    }

    /// Whether the answer reads the visits' posteriors (the change probabilities do).
    pub fn needs_posteriors(&self) -> bool {
        matches!(self, CohortRequest::Changes(_))
    }
}

/// What a cohort answer is computed from.
#[derive(Clone, Debug, Default)]
pub struct CohortData {
    /// The cohort's fits by model, by participant, then in visit order.
    pub fits: HashMap<Circulation, Vec<CohortFitRow>>,
    /// (fit id, posterior): the newest posterior of each of the cohort's fits.
    pub posteriors: Vec<(i64, crate::posterior::Posterior)>,
}

/// What a cohort with no fit of the asked model is (`no such …`): also the answer to a
/// key scoped to other cohorts.
pub const NO_FITS: &str = "fit in this cohort with this model";

/// Why a cohort question has no answer.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum CohortProblem {
    /// Nothing to answer from (the API's 404).
    #[error("no such {0}")]
    NotFound(&'static str),
    /// A field of the question cannot be answered as asked (the API's 422).
    #[error("{field}: {message}")]
    Field {
        /// The field.
        field: &'static str,
        /// What is wrong.
        message: String,
    },
    /// A stored row that does not decode.
    #[error("stored data unreadable: {0}")]
    Unreadable(String),
}

fn field(field: &'static str, message: impl Into<String>) -> CohortProblem {
    CohortProblem::Field {
        field,
        message: message.into(),
    }
}

/// A cohort's answer, as the API and the command line print it.
#[derive(Serialize)]
#[serde(untagged)]
pub enum CohortAnswer {
    /// The variability of every parameter.
    Variability(CohortView<Vec<super::cohort::ParameterVariability>>),
    /// Change correlations.
    Changes(CohortView<Vec<super::cohort::ChangeCorrelation>>),
    /// A regression.
    Regression(CohortView<super::cohort::CohortRegression>),
    /// A paired test.
    Paired(PairedView),
}

/// The answer of `request` on cohort `tag` from `data`.
pub fn answer(
    tag: &str,
    request: &CohortRequest,
    data: CohortData,
) -> Result<CohortAnswer, CohortProblem> {
    match request {
        CohortRequest::Variability(s) => {
            let cohort = cohort(&data, s)?;
            let result = variability(&cohort.participants);
            Ok(CohortAnswer::Variability(view(tag, cohort, result)))
        }
        CohortRequest::Changes(s) => {
            let mut cohort = cohort(&data, s)?;
            // The change probabilities read the visits' reliable posteriors, as /changes
            // does.
            let mut posteriors = HashMap::new();
            for (fit_id, posterior) in &data.posteriors {
                if let Some(p) = VisitPosterior::of(posterior) {
                    posteriors.insert(*fit_id, p);
                }
            }
            for visit in cohort.participants.iter_mut().flat_map(|p| &mut p.visits) {
                visit.posterior = posteriors.remove(&visit.fit_id);
            }
            let result = change_correlations(&cohort.participants);
            Ok(CohortAnswer::Changes(view(tag, cohort, result)))
        }
        CohortRequest::Regression(r) => regression(tag, r, &data).map(CohortAnswer::Regression),
        CohortRequest::Paired(p) => paired(tag, p, &data).map(CohortAnswer::Paired),
    }
}

/// A cohort's fits of one model and pressure kind: what they are worth, and the
/// participants with the estimates selected.
struct Cohort {
    model: Circulation,
    pressure_kind: PressureKind,
    /// For finger fits, which waveform.
    finger: Option<FingerWaveform>,
    estimates: EstimateSelection,
    quality: CohortQuality,
    participants: Vec<ParticipantVisits>,
}

/// The cohort's participants with their fitted visits of one model and pressure kind,
/// after the selection of estimates (the quality is counted before it).
fn cohort(data: &CohortData, s: &Selection) -> Result<Cohort, CohortProblem> {
    let model = s.model.unwrap_or(Circulation::Closed);
    let finger = s.finger.unwrap_or_default();
    let (pressure_kind, all) = participants(data, model, s.pressure_kind, finger)?;
    let estimates = s.estimates.unwrap_or_default();
    let quality = quality(&all);
    let participants = select(all, estimates);
    if participants.is_empty() {
        return Err(field(
            "estimates",
            format!(
                "none of the cohort's {} fit(s) converged; estimates=all shows them anyway",
                quality.fits
            ),
        ));
    }
    Ok(Cohort {
        model,
        pressure_kind,
        finger: (pressure_kind == PressureKind::Finger).then_some(finger),
        estimates,
        quality,
        participants,
    })
}

/// The decoded tracking view of a stored fit.
fn tracked(row: &CohortFitRow) -> Result<TrackedFit, CohortProblem> {
    row.tracked()
        .map_err(|e| CohortProblem::Unreadable(e.to_string()))
}

/// Every fitted visit of the cohort with `model` and one pressure kind (`kind`, or the
/// only one there is), by participant; of finger fits, those of the `finger` waveform.
fn participants(
    data: &CohortData,
    model: Circulation,
    kind: Option<PressureKind>,
    finger: FingerWaveform,
) -> Result<(PressureKind, Vec<ParticipantVisits>), CohortProblem> {
    let rows = data.fits.get(&model).map(Vec::as_slice).unwrap_or_default();
    if rows.is_empty() {
        return Err(CohortProblem::NotFound(NO_FITS));
    }
    let mut kinds: Vec<PressureKind> = rows.iter().map(|r| r.pressure_kind).collect();
    kinds.sort_by_key(|k| k.as_str());
    kinds.dedup();
    let kind = match (kind, kinds.as_slice()) {
        (Some(k), _) => k,
        (None, [only]) => *only,
        (None, _) => {
            let names: Vec<&str> = kinds.iter().map(|k| k.as_str()).collect();
            return Err(field(
                "pressure_kind",
                format!("the cohort has fits of {}: name one", names.join(" and ")),
            ));
        }
    };
    let mut out: Vec<ParticipantVisits> = Vec::new();
    let central = finger == FingerWaveform::Central;
    let chosen = |r: &&CohortFitRow| {
        r.pressure_kind == kind && (kind != PressureKind::Finger || r.transfer.is_some() == central)
    };
    if !rows.iter().any(|r| chosen(&r)) && kind == PressureKind::Finger {
        return Err(field(
            "finger",
            format!(
                "the cohort has no finger fits of the {} waveform",
                if central { "central" } else { "recorded" }
            ),
        ));
    }
    for row in rows.iter().filter(chosen) {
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
            measured_on: row.measured_on.clone(),
            day_label: row.day_label.clone(),
            fit: tracked(row)?,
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
        return Err(CohortProblem::NotFound(
            "fit in this cohort with this pressure kind",
        ));
    }
    Ok((kind, out))
}

/// A statistic over a cohort's fits of one model and pressure kind.
#[derive(Serialize)]
pub struct CohortView<T> {
    /// The cohort tag.
    pub cohort: String,
    /// Model of the fits.
    pub model: Circulation,
    /// Pressure kind of the fits.
    pub pressure_kind: PressureKind,
    /// For finger fits: of the waveform as recorded or of the central one a transfer
    /// made of it; null for other kinds.
    pub finger: Option<FingerWaveform>,
    /// The estimates used: `trusted` (converged fits, parameters off their bounds and
    /// identifiable) or `all`.
    pub estimates: EstimateSelection,
    /// Counted over every fit, before the selection.
    pub quality: CohortQuality,
    /// Participants with estimates used.
    pub participants: usize,
    /// Visits with estimates used.
    pub visits: usize,
    /// The statistic.
    pub parameters: T,
}

fn view<T: Serialize>(tag: &str, cohort: Cohort, parameters: T) -> CohortView<T> {
    CohortView {
        cohort: tag.to_string(),
        model: cohort.model,
        pressure_kind: cohort.pressure_kind,
        finger: cohort.finger,
        estimates: cohort.estimates,
        participants: cohort.participants.len(),
        visits: cohort.participants.iter().map(|p| p.visits.len()).sum(),
        quality: cohort.quality,
        parameters,
    }
}

/// Regression to the mean and covariate models (paper 3): OLS of the z-scored change of
/// a parameter on covariates, or a random-intercept mixed model over all visits.
fn regression(
    tag: &str,
    r: &RegressionRequest,
    data: &CohortData,
) -> Result<CohortView<super::cohort::CohortRegression>, CohortProblem> {
    let method = r.method.unwrap_or(Method::Ols);
    let covariates: Vec<Covariate> = match r.covariates.as_deref() {
        None if method == Method::Ols => vec![Covariate::Baseline],
        None | Some("") => vec![],
        Some(list) => list
            .split(',')
            .map(str::parse)
            .collect::<Result<_, String>>()
            .map_err(|e| field("covariates", e))?,
    };
    let which = Selection {
        model: r.model,
        pressure_kind: r.pressure_kind,
        finger: r.finger,
        estimates: r.estimates,
    };
    let cohort = cohort(data, &which)?;
    let participants = &cohort.participants;
    let result = match method {
        Method::Ols => change_regression(participants, r.parameter, &covariates),
        Method::Mixed => mixed_model(participants, r.parameter, &covariates),
    }
    .map_err(|e| {
        // A constant or collinear covariate is the covariates' fault; too few
        // participants with the parameter, the parameter's.
        let name = match e {
            super::stats::StatsError::Degenerate(_) => "covariates",
            _ => "parameter",
        };
        field(name, format!("cannot fit the regression: {e}"))
    })?;
    Ok(view(tag, cohort, result))
}

/// A paired t-test of one parameter's estimates.
#[derive(Serialize)]
pub struct PairedView {
    /// The cohort tag.
    pub cohort: String,
    /// The parameter compared.
    pub parameter: ParamName,
    /// What b and a are.
    pub b_minus_a: &'static str,
    /// `trusted`: pairs where both estimates are from converged fits, off their bounds
    /// and identifiable; `all`: every pair.
    pub estimates: EstimateSelection,
    /// Pairs compared.
    pub pairs: usize,
    /// Pairs left out because an estimate was not trusted.
    pub pairs_left_out: usize,
    /// The test.
    pub test: super::stats::PairedT,
}

/// A paired t-test of one parameter's estimates: closed against open loop on the same
/// visits, finger against carotid waveforms of the same participant and day, or the
/// isolated Windkessel against the model on the same visits.
fn paired(tag: &str, q: &PairedRequest, data: &CohortData) -> Result<PairedView, CohortProblem> {
    let estimates = q.estimates.unwrap_or_default();
    let parameter = q.parameter;
    let rows = |model| data.fits.get(&model).map(Vec::as_slice).unwrap_or_default();
    // The estimate and whether it is trusted.
    let estimate = |row: &CohortFitRow| -> Result<Option<(f64, bool)>, CohortProblem> {
        let fit = tracked(row)?;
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
            let closed = rows(Circulation::Closed);
            for a in rows(Circulation::Open)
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
            let rows = rows(q.model.unwrap_or(Circulation::Closed));
            let central = q.finger.unwrap_or_default() == FingerWaveform::Central;
            let day = |r: &CohortFitRow| r.measured_on.clone().or(r.day_label.clone());
            for a in rows
                .iter()
                .filter(|r| r.pressure_kind == PressureKind::Carotid)
            {
                let Some(b) = rows.iter().find(|b| {
                    b.pressure_kind == PressureKind::Finger
                        && b.transfer.is_some() == central
                        && b.participant_id == a.participant_id
                        && day(b).is_some()
                        && day(b) == day(a)
                }) else {
                    continue;
                };
                pair(estimate(a)?, estimate(b)?);
            }
            if central {
                "central waveform from the finger − carotid waveform, same participant and day"
            } else {
                "finger − carotid waveform, same participant and day"
            }
        }
        Comparison::Windkessel => {
            if !crate::fit::windkessel::FREE.contains(&parameter) {
                return Err(field(
                    "parameter",
                    format!("compare=windkessel compares r_sys, c_ao or z_ao, not {parameter}"),
                ));
            }
            // Recorded and transferred finger fits never mix: `finger` says which.
            let central = q.finger.unwrap_or_default() == FingerWaveform::Central;
            for row in rows(q.model.unwrap_or(Circulation::Closed))
                .iter()
                .filter(|r| q.pressure_kind.is_none_or(|k| k == r.pressure_kind))
                .filter(|r| {
                    r.pressure_kind != PressureKind::Finger || r.transfer.is_some() == central
                })
            {
                let fit = tracked(row)?;
                let windkessel = fit.windkessel.get(&parameter).map(|w| {
                    let trusted = w.determination != Determination::NotDetermined;
                    (w.estimate, trusted)
                });
                pair(estimate(row)?, windkessel);
            }
            "isolated Windkessel − model, same visits"
        }
    };
    let (a, b): (Vec<f64>, Vec<f64>) = pairs.iter().copied().unzip();
    let test = super::stats::paired_t(&a, &b).map_err(|e| {
        field(
            "compare",
            format!("{} pair(s) of {}: {e}", pairs.len(), q.parameter),
        )
    })?;
    Ok(PairedView {
        cohort: tag.to_string(),
        parameter: q.parameter,
        b_minus_a,
        estimates,
        pairs: pairs.len(),
        pairs_left_out: left_out,
        test,
    })
}
