//! Statistics over a cohort's stored fits (one model and pressure kind at a time):
//! variability of the estimates (paper 2) and how the model's parameter changes between
//! visits agree with the conventional estimates' changes (paper 3).

use super::stats::{Correlation, Quartiles, pearson, quartiles};
use super::tracking::Visit;
use crate::fit::determination::Determination;
use crate::fit::uncertainty::ParameterUncertainty;
use crate::model::ParamName;
use crate::store::participants::Sex;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// One participant's fitted visits, in visit order.
#[derive(Clone, Debug, PartialEq)]
pub struct ParticipantVisits {
    /// Id of the participant.
    pub participant_id: i64,
    /// Sex, as recorded.
    pub sex: Sex,
    /// Year of birth.
    pub birth_year: i64,
    /// Visits in order.
    pub visits: Vec<Visit>,
    /// What was measured at each visit besides the waveforms, in the same order.
    pub measured: Vec<VisitCovariates>,
}

/// Covariates measured at a visit.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct VisitCovariates {
    /// Body mass index, kg/m².
    pub bmi: f64,
    /// Measured stroke volume, mL.
    pub sv: f64,
    /// VO2max, mL/kg/min, if measured.
    pub vo2max: Option<f64>,
    /// Year of the visit, if dated.
    pub year: Option<i64>,
}

/// Which estimates a cohort statistic uses.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EstimateSelection {
    /// Only what can be read as a measurement: fits that converged, and of those the
    /// parameters the data determine at least weakly
    /// ([`crate::fit::determination`]; not at a bound, locally identifiable, an
    /// interval under half the box).
    #[default]
    Trusted,
    /// Every stored estimate (as the thesis' cohort analyses did).
    All,
}

/// What a cohort's estimates are worth: counted over the fits before any selection.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CohortQuality {
    /// Fits of the cohort (one per visit).
    pub fits: usize,
    /// Fits that did not converge to one reproducible minimum.
    pub unconverged_fits: Vec<i64>,
    /// Per estimated parameter.
    pub parameters: Vec<ParameterQuality>,
}

/// How many of a parameter's estimates are not measurements.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ParameterQuality {
    /// Which parameter.
    pub name: ParamName,
    /// Fits that estimated it.
    pub estimates: usize,
    /// Of those, estimates the data do not determine (the value is an assumption).
    pub not_determined: usize,
    /// Of those, estimates the data determine only weakly.
    pub weakly_determined: usize,
    /// Of the not determined, estimates on a bound of the fit's box.
    pub at_bound: usize,
    /// Estimates a `trusted` selection leaves out (from unconverged fits, or not
    /// determined).
    pub untrusted: usize,
}

/// Whether `name`'s estimate in `fit` can be read as a measurement.
pub fn trusted(fit: &super::tracking::TrackedFit, name: ParamName) -> bool {
    fit.converged
        && fit
            .uncertainty
            .get(&name)
            .is_some_and(|u| u.determination != Determination::NotDetermined)
}

/// Counts of unconverged fits and of undetermined estimates in `cohort`.
pub fn quality(cohort: &[ParticipantVisits]) -> CohortQuality {
    let visits: Vec<&Visit> = cohort.iter().flat_map(|p| &p.visits).collect();
    CohortQuality {
        fits: visits.len(),
        unconverged_fits: visits
            .iter()
            .filter(|v| !v.fit.converged)
            .map(|v| v.fit_id)
            .collect(),
        parameters: parameters(cohort)
            .into_iter()
            .map(|name| {
                let with: Vec<&&Visit> = visits
                    .iter()
                    .filter(|v| v.fit.params.contains_key(&name))
                    .collect();
                let count = |bad: &dyn Fn(&ParameterUncertainty) -> bool| {
                    with.iter()
                        .filter(|v| v.fit.uncertainty.get(&name).is_some_and(bad))
                        .count()
                };
                ParameterQuality {
                    name,
                    estimates: with.len(),
                    not_determined: count(&|u| u.determination == Determination::NotDetermined),
                    weakly_determined: count(&|u| {
                        u.determination == Determination::WeaklyDetermined
                    }),
                    at_bound: count(&|u| u.at_bound.is_some()),
                    untrusted: with.iter().filter(|v| !trusted(&v.fit, name)).count(),
                }
            })
            .collect(),
    }
}

/// `cohort` with only the estimates `selection` keeps: for `Trusted`, visits whose fit
/// did not converge are left out (with their covariates), and of the others each
/// parameter the data do not determine is left out of that visit's estimates;
/// participants left without visits go.
pub fn select(
    cohort: Vec<ParticipantVisits>,
    selection: EstimateSelection,
) -> Vec<ParticipantVisits> {
    if selection == EstimateSelection::All {
        return cohort;
    }
    cohort
        .into_iter()
        .filter_map(|mut p| {
            let (visits, measured): (Vec<Visit>, Vec<VisitCovariates>) =
                std::mem::take(&mut p.visits)
                    .into_iter()
                    .zip(std::mem::take(&mut p.measured))
                    .filter(|(v, _)| v.fit.converged)
                    .map(|(mut v, m)| {
                        let fit = v.fit.clone();
                        v.fit.params.retain(|&name, _| trusted(&fit, name));
                        v.fit
                            .optimiser_agreement
                            .retain(|&name, _| trusted(&fit, name));
                        (v, m)
                    })
                    .unzip();
            if visits.is_empty() {
                return None;
            }
            p.visits = visits;
            p.measured = measured;
            Some(p)
        })
        .collect()
}

/// The variability of one parameter across a cohort, each part as IQR/median.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ParameterVariability {
    /// Which parameter.
    pub name: ParamName,
    /// Quartiles over the fits of each fit's single-visit IQR/median (the spread of its
    /// kept multi-start fits: the optimiser's agreement with itself).
    pub single_visit: Option<Quartiles>,
    /// Per participant with two or more visits: IQR/median of the estimates over their
    /// visits (with its quartiles); the summary is over the participants.
    pub multiple_visit: Option<Quartiles>,
    /// Each participant's multiple-visit spread.
    pub per_participant: Vec<ParticipantSpread>,
    /// Quartiles and IQR/median over the participants of each one's median estimate.
    pub population: Option<Quartiles>,
}

/// One participant's spread of a parameter over visits.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ParticipantSpread {
    /// Id of the participant.
    pub participant_id: i64,
    /// Their visits' estimates summarised.
    pub spread: Quartiles,
}

/// Every estimated parameter's variability across `cohort` (paper 2's single-visit,
/// multiple-visit and population IQR/median).
pub fn variability(cohort: &[ParticipantVisits]) -> Vec<ParameterVariability> {
    parameters(cohort)
        .into_iter()
        .map(|name| {
            let single: Vec<f64> = cohort
                .iter()
                .flat_map(|p| &p.visits)
                .filter_map(|v| v.fit.optimiser_agreement.get(&name))
                .map(|s| s.iqr_over_median)
                .filter(|x| x.is_finite())
                .collect();
            let estimates = |p: &ParticipantVisits| -> Vec<f64> {
                p.visits
                    .iter()
                    .filter_map(|v| v.fit.params.get(&name).copied())
                    .collect()
            };
            let per_participant: Vec<ParticipantSpread> = cohort
                .iter()
                .filter_map(|p| {
                    let e = estimates(p);
                    (e.len() >= 2).then(|| ParticipantSpread {
                        participant_id: p.participant_id,
                        spread: quartiles(&e).expect("two values"),
                    })
                })
                .collect();
            let spreads: Vec<f64> = per_participant
                .iter()
                .map(|p| p.spread.iqr_over_median)
                .collect();
            let medians: Vec<f64> = cohort
                .iter()
                .filter_map(|p| quartiles(&estimates(p)).ok().map(|q| q.median))
                .collect();
            ParameterVariability {
                name,
                single_visit: quartiles(&single).ok(),
                multiple_visit: quartiles(&spreads).ok(),
                per_participant,
                population: quartiles(&medians).ok(),
            }
        })
        .collect()
}

/// The parameters estimated anywhere in the cohort, in name order.
fn parameters(cohort: &[ParticipantVisits]) -> Vec<ParamName> {
    let mut names: Vec<ParamName> = cohort
        .iter()
        .flat_map(|p| &p.visits)
        .flat_map(|v| v.fit.params.keys().copied())
        .collect();
    names.sort();
    names.dedup();
    names
}

/// How the model's changes of one parameter agree with the conventional estimate's.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ChangeCorrelation {
    /// Parameter (C_ao, R_sys, or E_max where ESV was measured).
    pub name: ParamName,
    /// Over every pair of consecutive visits of every participant.
    pub pooled: Option<Correlation>,
    /// Per visit pair: visit k to k + 1 (k from 1), where at least four participants
    /// have it.
    pub by_visit_pair: Vec<PairCorrelation>,
    /// The pooled changes themselves, %: (model, conventional).
    pub changes_pct: Vec<[f64; 2]>,
    /// The model's changes between consecutive visits judged as `/changes` judges them
    /// ([`crate::analysis::tracking::change`]).
    pub change_probability: ChangeTally,
}

/// The changes of one parameter over every consecutive visit pair of a cohort, as
/// `/changes` judges each (P(increase) from the two posteriors where both are reliable,
/// else the transformed normal).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct ChangeTally {
    /// Pairs judged.
    pub pairs: usize,
    /// Resolvable increases: P(increase) > 0.975.
    pub increases: usize,
    /// Resolvable decreases: P(increase) < 0.025.
    pub decreases: usize,
    /// Determined in both visits, but 0.025 ≤ P(increase) ≤ 0.975.
    pub within_uncertainty: usize,
    /// Not resolvable for another reason (a fit not converged, the parameter not
    /// determined).
    pub not_determined_or_converged: usize,
    /// Pairs read from two posteriors.
    pub from_posteriors: usize,
    /// Mean P(increase) over the pairs that have one.
    pub mean_probability_increase: Option<f64>,
}

/// The correlation of one visit pair.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PairCorrelation {
    /// From visit `from` to visit `from + 1`, counted from 1.
    pub from: usize,
    /// The correlation.
    pub correlation: Correlation,
}

/// Pearson correlation of the relative changes (%) between consecutive visits of the
/// model estimate and of the conventional estimate (C = SV/PP, R = MAP/CO,
/// E_max = SBP/ESV), pooled and per visit pair (paper 3, Table 4).
pub fn change_correlations(cohort: &[ParticipantVisits]) -> Vec<ChangeCorrelation> {
    let pct = |a: f64, b: f64| 100.0 * (b - a) / a;
    [ParamName::CAo, ParamName::RSys, ParamName::EMax]
        .into_iter()
        .filter_map(|name| {
            let mut by_pair: BTreeMap<usize, Vec<[f64; 2]>> = BTreeMap::new();
            for p in cohort {
                for (k, w) in p.visits.windows(2).enumerate() {
                    let (a, b) = (&w[0].fit, &w[1].fit);
                    if let (Some(ma), Some(mb), Some(ca), Some(cb)) = (
                        a.params.get(&name),
                        b.params.get(&name),
                        a.conventional.get(&name),
                        b.conventional.get(&name),
                    ) {
                        by_pair
                            .entry(k + 1)
                            .or_default()
                            .push([pct(*ma, *mb), pct(*ca, *cb)]);
                    }
                }
            }
            let pooled: Vec<[f64; 2]> = by_pair.values().flatten().copied().collect();
            if pooled.is_empty() {
                return None;
            }
            let change_probability = change_tally(cohort, name);
            let correlate = |pairs: &[[f64; 2]]| {
                let (x, y): (Vec<f64>, Vec<f64>) = pairs.iter().map(|p| (p[0], p[1])).unzip();
                pearson(&x, &y).ok()
            };
            Some(ChangeCorrelation {
                name,
                pooled: correlate(&pooled),
                by_visit_pair: by_pair
                    .iter()
                    .filter_map(|(&from, pairs)| {
                        correlate(pairs).map(|correlation| PairCorrelation { from, correlation })
                    })
                    .collect(),
                changes_pct: pooled,
                change_probability,
            })
        })
        .collect()
}

/// [`ChangeTally`] of `name` over the consecutive visits of every participant.
fn change_tally(cohort: &[ParticipantVisits], name: ParamName) -> ChangeTally {
    use crate::analysis::tracking::{ChangeMethod, NotResolvable, change, repeatability};
    let mut tally = ChangeTally::default();
    let mut probabilities = Vec::new();
    for p in cohort {
        let rep = repeatability(&p.visits);
        for w in p.visits.windows(2) {
            let c = change(&w[0], &w[1], &rep);
            let Some(pc) = c.parameters.get(&name) else {
                continue;
            };
            tally.pairs += 1;
            tally.from_posteriors += usize::from(pc.change_method == Some(ChangeMethod::Posterior));
            probabilities.extend(pc.probability_increase);
            match (pc.resolvable, pc.probability_increase) {
                (true, Some(p)) if p > 0.975 => tally.increases += 1,
                (true, _) => tally.decreases += 1,
                (false, _) if pc.reasons == [NotResolvable::WithinUncertainty] => {
                    tally.within_uncertainty += 1
                }
                (false, _) => tally.not_determined_or_converged += 1,
            }
        }
    }
    tally.mean_probability_increase = (!probabilities.is_empty())
        .then(|| probabilities.iter().sum::<f64>() / probabilities.len() as f64);
    tally
}

/// A covariate of a cohort regression.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Covariate {
    /// The parameter's estimate at the first visit (regression to the mean).
    Baseline,
    /// Age at the first visit, years (dated visits only).
    Age,
    /// 1 for male, 0 for female (participants recorded as `other` are left out).
    Sex,
    /// BMI at the first visit (the mixed model: at each visit).
    Bmi,
    /// Measured stroke volume at the first visit (the mixed model: at each visit).
    Sv,
    /// VO2max at the first visit (the mixed model: at each visit).
    Vo2max,
    /// Last minus first visit's BMI.
    BmiChange,
    /// Last minus first visit's stroke volume.
    SvChange,
    /// Last minus first visit's VO2max.
    Vo2maxChange,
}

impl std::str::FromStr for Covariate {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        serde_json::from_value(serde_json::Value::String(s.trim().to_string())).map_err(|_| {
            format!(
                "unknown covariate `{s}`: expected baseline, age, sex, bmi, sv, vo2max, \
                 bmi_change, sv_change or vo2max_change"
            )
        })
    }
}

impl Covariate {
    /// Its name in results.
    pub fn as_str(self) -> &'static str {
        match self {
            Covariate::Baseline => "baseline",
            Covariate::Age => "age",
            Covariate::Sex => "sex",
            Covariate::Bmi => "bmi",
            Covariate::Sv => "sv",
            Covariate::Vo2max => "vo2max",
            Covariate::BmiChange => "bmi_change",
            Covariate::SvChange => "sv_change",
            Covariate::Vo2maxChange => "vo2max_change",
        }
    }
}

/// A participant left out of a regression, and why.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LeftOut {
    /// Id of the participant.
    pub participant_id: i64,
    /// Why, in words.
    pub reason: String,
}

/// A regression over a cohort.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CohortRegression {
    /// The parameter.
    pub parameter: ParamName,
    /// What the dependent variable is.
    pub dependent: &'static str,
    /// Participants whose data entered.
    pub participants: Vec<i64>,
    /// Participants left out, with the reason.
    pub left_out: Vec<LeftOut>,
    /// The fit (OLS or mixed model).
    pub fit: serde_json::Value,
}

/// The value of a static or baseline covariate of `p`, or why it is missing.
fn participant_value(
    p: &ParticipantVisits,
    parameter: ParamName,
    c: Covariate,
) -> Result<f64, String> {
    let first = &p.measured[0];
    let last = p.measured.last().expect("one visit");
    let missing = |what: &str| Err(format!("no {what}"));
    let change = |a: Option<f64>, b: Option<f64>, what: &str| match (a, b) {
        (Some(a), Some(b)) => Ok(b - a),
        _ => missing(what),
    };
    match c {
        Covariate::Baseline => p.visits[0]
            .fit
            .params
            .get(&parameter)
            .copied()
            .ok_or_else(|| format!("{parameter} not estimated")),
        Covariate::Age => first
            .year
            .map(|y| (y - p.birth_year) as f64)
            .ok_or_else(|| "no date on the first visit".into()),
        Covariate::Sex => match p.sex {
            Sex::Male => Ok(1.0),
            Sex::Female => Ok(0.0),
            Sex::Other => Err("sex recorded as other".into()),
        },
        Covariate::Bmi => Ok(first.bmi),
        Covariate::Sv => Ok(first.sv),
        Covariate::Vo2max => first
            .vo2max
            .ok_or_else(|| "no VO2max at the first visit".into()),
        Covariate::BmiChange => Ok(last.bmi - first.bmi),
        Covariate::SvChange => Ok(last.sv - first.sv),
        Covariate::Vo2maxChange => change(first.vo2max, last.vo2max, "VO2max at both ends"),
    }
}

/// Regression of the z-scored relative change of `parameter` from each participant's
/// first to last visit on `covariates` (ordinary least squares with an intercept): with
/// `baseline` alone, the regression to the mean of paper 3.
pub fn change_regression(
    cohort: &[ParticipantVisits],
    parameter: ParamName,
    covariates: &[Covariate],
) -> Result<CohortRegression, super::stats::StatsError> {
    let mut used = Vec::new();
    let mut left_out = Vec::new();
    let (mut y, mut columns) = (Vec::new(), vec![Vec::new(); covariates.len()]);
    for p in cohort {
        let estimates: Vec<f64> = p
            .visits
            .iter()
            .filter_map(|v| v.fit.params.get(&parameter).copied())
            .collect();
        if estimates.len() < 2 {
            left_out.push(LeftOut {
                participant_id: p.participant_id,
                reason: "fewer than two visits".into(),
            });
            continue;
        }
        let values: Result<Vec<f64>, String> = covariates
            .iter()
            .map(|&c| participant_value(p, parameter, c))
            .collect();
        match values {
            Ok(values) => {
                let (a, b) = (estimates[0], *estimates.last().expect("two"));
                y.push(100.0 * (b - a) / a);
                for (column, v) in columns.iter_mut().zip(values) {
                    column.push(v);
                }
                used.push(p.participant_id);
            }
            Err(reason) => left_out.push(LeftOut {
                participant_id: p.participant_id,
                reason,
            }),
        }
    }
    let names: Vec<&str> = covariates.iter().map(|c| c.as_str()).collect();
    let fit = super::stats::ols(&super::stats::z_scored(&y)?, &columns, &names)?;
    Ok(CohortRegression {
        parameter,
        dependent: "relative change from the first to the last visit, %, z-scored",
        participants: used,
        left_out,
        fit: serde_json::to_value(fit).expect("serialisable"),
    })
}

/// A linear mixed model of the z-scored estimate of `parameter` at every visit on the
/// visit number (0 at each participant's first) and `covariates` (BMI, SV and VO2max
/// at the visit; age and sex of the participant), with a random intercept per
/// participant, by REML.
pub fn mixed_model(
    cohort: &[ParticipantVisits],
    parameter: ParamName,
    covariates: &[Covariate],
) -> Result<CohortRegression, super::stats::StatsError> {
    if let Some(c) = covariates.iter().find(|c| {
        !matches!(
            c,
            Covariate::Bmi | Covariate::Sv | Covariate::Vo2max | Covariate::Age | Covariate::Sex
        )
    }) {
        return Err(super::stats::StatsError::Degenerate(format!(
            "{} is not a covariate of the mixed model (bmi, sv, vo2max, age, sex are)",
            c.as_str()
        )));
    }
    let mut used = Vec::new();
    let mut left_out = Vec::new();
    let (mut y, mut groups) = (Vec::new(), Vec::new());
    let mut columns = vec![Vec::new(); covariates.len() + 1];
    for p in cohort {
        let mut rows = Vec::new();
        let mut reason = None;
        for (k, (v, m)) in p.visits.iter().zip(&p.measured).enumerate() {
            let Some(&value) = v.fit.params.get(&parameter) else {
                continue;
            };
            let mut row = vec![k as f64];
            for &c in covariates {
                let x = match c {
                    Covariate::Bmi => Ok(m.bmi),
                    Covariate::Sv => Ok(m.sv),
                    Covariate::Vo2max => m.vo2max.ok_or_else(|| "a visit without VO2max".into()),
                    // Age or sex (the others were refused above).
                    _ => participant_value(p, parameter, c),
                };
                match x {
                    Ok(x) => row.push(x),
                    Err(r) => reason = Some(r),
                }
            }
            rows.push((value, row));
        }
        if let Some(reason) = reason {
            left_out.push(LeftOut {
                participant_id: p.participant_id,
                reason,
            });
            continue;
        }
        for (value, row) in rows {
            y.push(value);
            groups.push(p.participant_id);
            for (column, x) in columns.iter_mut().zip(row) {
                column.push(x);
            }
        }
        used.push(p.participant_id);
    }
    let mut names = vec!["visit"];
    names.extend(covariates.iter().map(|c| c.as_str()));
    let fit = super::stats::random_intercept_reml(
        &super::stats::z_scored(&y)?,
        &columns,
        &names,
        &groups,
    )?;
    Ok(CohortRegression {
        parameter,
        dependent: "estimate at each visit, z-scored over all visits",
        participants: used,
        left_out,
        fit: serde_json::to_value(fit).expect("serialisable"),
    })
}
