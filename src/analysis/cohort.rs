//! Statistics over a cohort's stored fits (one model and pressure kind at a time):
//! variability of the estimates (paper 2) and how the model's parameter changes between
//! visits agree with the conventional estimates' changes (paper 3).

use super::stats::{Correlation, Quartiles, pearson, quartiles};
use super::tracking::Visit;
use crate::model::ParamName;
use serde::Serialize;
use std::collections::BTreeMap;

/// One participant's fitted visits, in visit order.
#[derive(Clone, Debug, PartialEq)]
pub struct ParticipantVisits {
    /// Participant.
    pub participant_id: i64,
    /// Visits in order.
    pub visits: Vec<Visit>,
}

/// The variability of one parameter across a cohort, each part as IQR/median.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ParameterVariability {
    /// Parameter.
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
    /// Participant.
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
            })
        })
        .collect()
}
