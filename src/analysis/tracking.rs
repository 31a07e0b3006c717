//! Longitudinal tracking: a participant's parameters visit by visit, and the changes
//! between visits, each judged against the spread of the two visits' ensembles.

use super::report::FitReport;
use crate::fit::estimate::Spread;
use crate::model::{Circulation, ParamName};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// One visit's fit as tracking sees it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Visit {
    /// Measurement id.
    pub measurement_id: i64,
    /// Fit id.
    pub fit_id: i64,
    /// Visit date, if given.
    pub measured_on: Option<String>,
    /// Day label, if given.
    pub day_label: Option<String>,
    /// Estimated parameters (the free ones).
    pub params: BTreeMap<ParamName, f64>,
    /// BSA-indexed estimates.
    pub params_bsa_indexed: BTreeMap<ParamName, f64>,
    /// Kept-ensemble spread per free parameter.
    pub spread: BTreeMap<ParamName, Spread>,
    /// Conventional estimates (C_ao, R_sys, and E_max when ESV was measured).
    pub conventional: BTreeMap<ParamName, f64>,
}

impl Visit {
    /// The tracking view of a stored report.
    pub fn new(
        measurement_id: i64,
        fit_id: i64,
        measured_on: Option<String>,
        day_label: Option<String>,
        report: &FitReport,
    ) -> Visit {
        let spread: BTreeMap<ParamName, Spread> =
            report.spread.iter().map(|s| (s.name, *s)).collect();
        Visit {
            measurement_id,
            fit_id,
            measured_on,
            day_label,
            params: spread
                .keys()
                .map(|&n| (n, report.estimate.get(n)))
                .collect(),
            params_bsa_indexed: report
                .estimate_bsa_indexed
                .iter()
                .filter(|(n, _)| spread.contains_key(n))
                .map(|(n, v)| (*n, *v))
                .collect(),
            spread,
            conventional: [ParamName::CAo, ParamName::RSys, ParamName::EMax]
                .into_iter()
                .filter_map(|n| report.conventional.get(n).map(|v| (n, v)))
                .collect(),
        }
    }
}

/// The visits of one participant for one model and pressure kind, in order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Series {
    /// Model.
    pub model: Circulation,
    /// Pressure waveform kind.
    pub pressure_kind: String,
    /// Visits in order.
    pub visits: Vec<Visit>,
}

/// The change of one parameter between two visits.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ParameterChange {
    /// Relative change of the estimate, %.
    pub change_pct: f64,
    /// Relative change of the BSA-indexed estimate, % (equal unless the BSA changed).
    pub change_bsa_indexed_pct: Option<f64>,
    /// Whether the change exceeds the spread of the two ensembles: their interquartile
    /// ranges [q25, q75] do not overlap.
    pub resolvable: bool,
    /// Relative change of the conventional estimate, %, where there is one.
    pub conventional_change_pct: Option<f64>,
}

/// All parameter changes between two visits.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Change {
    /// Earlier visit's measurement id.
    pub from_measurement_id: i64,
    /// Later visit's measurement id.
    pub to_measurement_id: i64,
    /// Per parameter.
    pub parameters: BTreeMap<ParamName, ParameterChange>,
}

/// Changes of a series: consecutive visits and each visit against the first.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SeriesChanges {
    /// Model.
    pub model: Circulation,
    /// Pressure waveform kind.
    pub pressure_kind: String,
    /// Visit k−1 → k.
    pub consecutive: Vec<Change>,
    /// Visit 1 → k.
    pub from_baseline: Vec<Change>,
}

fn pct(a: f64, b: f64) -> f64 {
    100.0 * (b - a) / a
}

/// The change from visit `a` to visit `b`.
pub fn change(a: &Visit, b: &Visit) -> Change {
    let parameters = a
        .params
        .iter()
        .filter_map(|(name, va)| {
            let vb = *b.params.get(name)?;
            let (sa, sb) = (a.spread.get(name)?, b.spread.get(name)?);
            let overlap = sa.q25 <= sb.q75 && sb.q25 <= sa.q75;
            let indexed = match (
                a.params_bsa_indexed.get(name),
                b.params_bsa_indexed.get(name),
            ) {
                (Some(x), Some(y)) => Some(pct(*x, *y)),
                _ => None,
            };
            let conventional = match (a.conventional.get(name), b.conventional.get(name)) {
                (Some(x), Some(y)) => Some(pct(*x, *y)),
                _ => None,
            };
            Some((
                *name,
                ParameterChange {
                    change_pct: pct(*va, vb),
                    change_bsa_indexed_pct: indexed,
                    resolvable: !overlap,
                    conventional_change_pct: conventional,
                },
            ))
        })
        .collect();
    Change {
        from_measurement_id: a.measurement_id,
        to_measurement_id: b.measurement_id,
        parameters,
    }
}

/// Consecutive and baseline changes of a series.
pub fn changes(series: &Series) -> SeriesChanges {
    let v = &series.visits;
    SeriesChanges {
        model: series.model,
        pressure_kind: series.pressure_kind.clone(),
        consecutive: v.windows(2).map(|w| change(&w[0], &w[1])).collect(),
        from_baseline: v.iter().skip(1).map(|b| change(&v[0], b)).collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn visit(id: i64, r_sys: f64, q: (f64, f64)) -> Visit {
        let spread = Spread {
            name: ParamName::RSys,
            mean: r_sys,
            median: r_sys,
            q25: q.0,
            q75: q.1,
            iqr_over_median: (q.1 - q.0) / r_sys,
        };
        Visit {
            measurement_id: id,
            fit_id: id,
            measured_on: None,
            day_label: None,
            params: [(ParamName::RSys, r_sys)].into(),
            params_bsa_indexed: [(ParamName::RSys, r_sys / 2.0)].into(),
            spread: [(ParamName::RSys, spread)].into(),
            conventional: [(ParamName::RSys, 2.0 * r_sys)].into(),
        }
    }

    #[test]
    fn a_change_is_resolvable_only_when_the_ensembles_do_not_overlap() {
        let a = visit(1, 1.0, (0.98, 1.02));
        let b = visit(2, 0.9, (0.88, 0.92));
        let c = visit(3, 0.99, (0.97, 1.01));
        let ab = change(&a, &b).parameters[&ParamName::RSys];
        approx::assert_relative_eq!(ab.change_pct, -10.0, max_relative = 1e-12);
        assert!(ab.resolvable);
        approx::assert_relative_eq!(
            ab.conventional_change_pct.unwrap(),
            -10.0,
            max_relative = 1e-12
        );
        assert!(!change(&a, &c).parameters[&ParamName::RSys].resolvable);
        let s = changes(&Series {
            model: Circulation::Closed,
            pressure_kind: "finger".into(),
            visits: vec![a, b, c],
        });
        assert_eq!(s.consecutive.len(), 2);
        assert_eq!(s.from_baseline.len(), 2);
        assert_eq!(s.from_baseline[1].to_measurement_id, 3);
    }
}
