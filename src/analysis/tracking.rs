//! Longitudinal tracking: a participant's parameters visit by visit, and the changes
//! between visits, each judged against the uncertainty of the two estimates.
//!
//! A change Δ = θ_b − θ_a of one parameter is *resolvable* only when
//!
//! * both fits converged (the optimiser found one reproducible minimum),
//! * the data determine the parameter, at least weakly, in both fits
//!   ([`crate::fit::determination`]: not on a bound, locally identifiable, an interval
//!   under half the box), and
//! * the change is beyond its uncertainty: P(increase) > 0.975 or < 0.025.
//!
//! The change is read in the box's own coordinate c (ln θ where the box spans a decade or
//! more, θ otherwise; [`crate::fit::determination::box_coordinate`]), where each
//! estimate is taken as normal with its local standard error (the *transformed-normal*
//! approximation, `docs/posterior.md`): Δc = c(θ_b) − c(θ_a) ~ N(Δĉ, sd²) with
//! sd² = se_a² + se_b² + 2·s_rep² in that coordinate, P(increase) = Φ(Δĉ/sd), and the
//! change's 95 % interval is Δĉ ± 1.96·sd, reported as a relative change. Here se_a,
//! se_b are the local standard errors of the two estimates
//! ([`crate::fit::uncertainty`]) and s_rep is the repeatability of the parameter: the
//! pooled within-day standard deviation over the participant's repeated visits of one day
//! (same `measured_on`, or same `day_label` where there is no date), when there are any.
//! The two estimates are taken as independent measurements, each with its own error and
//! the day-to-day repeatability. Where both fits have a reliable posterior
//! ([`VisitPosterior`]), the change is read from the two posteriors' draws instead, and
//! the posteriors' labels decide whether the parameter is determined (`docs/posterior.md`,
//! "Changes between visits"). The spread of the kept multi-start fits says only how
//! well the optimiser agrees with itself and plays no part in the rule.

use super::report::FitReport;
use crate::fit::determination::Determination;
use crate::fit::estimate::Spread;
use crate::fit::uncertainty::{ParameterUncertainty, Z_95};
use crate::ingest::PressureKind;
use crate::model::{Circulation, ParamName};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// What tracking needs of one fit: computed from its report once, when the fit is
/// stored (the `fits.tracking` column), so the tracking views never re-read whole reports.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrackedFit {
    /// Whether the fit converged to one reproducible minimum.
    pub converged: bool,
    /// Estimated parameters (the free ones).
    pub params: BTreeMap<ParamName, f64>,
    /// BSA-indexed estimates.
    pub params_bsa_indexed: BTreeMap<ParamName, f64>,
    /// Per free parameter: standard error, 95 % interval, bound hit, identifiability.
    pub uncertainty: BTreeMap<ParamName, ParameterUncertainty>,
    /// Per free parameter, the spread of the kept multi-start fits (optimiser agreement,
    /// not uncertainty).
    pub optimiser_agreement: BTreeMap<ParamName, Spread>,
    /// Conventional estimates (C_ao, R_sys, and E_max when ESV was measured).
    pub conventional: BTreeMap<ParamName, f64>,
    /// The isolated Windkessel's estimates of R_sys, C_ao and Z_ao with their intervals
    /// and labels, where the fit has one (fits stored before it existed do not).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub windkessel: BTreeMap<ParamName, WindkesselEstimate>,
}

/// One isolated-Windkessel estimate as tracking reads it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct WindkesselEstimate {
    /// The estimate, in the parameter's unit.
    pub estimate: f64,
    /// Its 95 % interval.
    pub ci95: Option<[f64; 2]>,
    /// How well the data determine it.
    pub determination: Determination,
}

impl TrackedFit {
    /// The tracking view of a fit's report.
    pub fn new(report: &FitReport) -> TrackedFit {
        let uncertainty: BTreeMap<ParamName, ParameterUncertainty> = report
            .uncertainty
            .parameters
            .iter()
            .map(|p| (p.name, p.clone()))
            .collect();
        TrackedFit {
            converged: report.convergence.converged,
            params: uncertainty
                .keys()
                .map(|&n| (n, report.estimate.get(n)))
                .collect(),
            params_bsa_indexed: report
                .estimate_bsa_indexed
                .iter()
                .filter(|(n, _)| uncertainty.contains_key(n))
                .map(|(n, v)| (*n, *v))
                .collect(),
            uncertainty,
            optimiser_agreement: report
                .optimiser_agreement
                .iter()
                .map(|s| (s.name, *s))
                .collect(),
            conventional: [ParamName::CAo, ParamName::RSys, ParamName::EMax]
                .into_iter()
                .filter_map(|n| report.conventional.get(n).map(|v| (n, v)))
                .collect(),
            windkessel: report
                .windkessel
                .iter()
                .flat_map(|w| &w.fit.uncertainty.parameters)
                .map(|u| {
                    let estimate = WindkesselEstimate {
                        estimate: u.estimate,
                        ci95: u.ci95,
                        determination: u.determination,
                    };
                    (u.name, estimate)
                })
                .collect(),
        }
    }
}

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
    /// The fit's estimates, uncertainty and convergence.
    #[serde(flatten)]
    pub fit: TrackedFit,
    /// The fit's newest posterior, where one was sampled and is reliable: changes read
    /// it instead of the transformed-normal approximation.
    #[serde(skip)]
    pub posterior: Option<VisitPosterior>,
}

/// What changes need of a visit's posterior: per parameter its thinned draws and the
/// label the posterior gives it.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct VisitPosterior {
    /// Per sampled parameter.
    pub parameters: BTreeMap<ParamName, MarginalDraws>,
}

/// One parameter's posterior draws.
#[derive(Clone, Debug, PartialEq)]
pub struct MarginalDraws {
    /// θ of the kept draws, in the parameter's unit.
    pub draws: Vec<f64>,
    /// How well the posterior determines it.
    pub determination: Determination,
}

impl VisitPosterior {
    /// The draws of `posterior`, or `None` where the run is not reliable (divergences,
    /// R̂ or ESS out of bounds: `docs/posterior.md`), which changes must not use.
    pub fn of(posterior: &crate::posterior::Posterior) -> Option<VisitPosterior> {
        posterior.sampler.reliable.then(|| VisitPosterior {
            parameters: posterior
                .parameters
                .iter()
                .enumerate()
                .filter_map(|(j, p)| {
                    let column = posterior.draws.names.iter().position(|n| *n == p.name)?;
                    debug_assert_eq!(column, j);
                    Some((
                        p.name,
                        MarginalDraws {
                            draws: posterior.draws.values.iter().map(|d| d[column]).collect(),
                            determination: p.determination,
                        },
                    ))
                })
                .collect(),
        })
    }
}

impl Visit {
    /// The day this visit belongs to for repeatability: its date, else its label.
    fn day(&self) -> Option<&str> {
        self.measured_on.as_deref().or(self.day_label.as_deref())
    }
}

/// The visits of one participant for one model and pressure kind, in order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Series {
    /// Which model: the closed or the open loop.
    pub model: Circulation,
    /// Pressure waveform kind.
    pub pressure_kind: PressureKind,
    /// The transfer to central pressure of the series' finger uploads (none: the
    /// waveform as recorded). Visits with and without one are separate series: their
    /// fits are of different waveforms, so a change between them is no change of the
    /// person.
    pub transfer: Option<String>,
    /// Visits in order.
    pub visits: Vec<Visit>,
}

/// Why a change is not resolvable.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NotResolvable {
    /// One of the fits did not converge to a reproducible minimum.
    NotConverged,
    /// The data do not determine the parameter in one of the fits (on a bound, not
    /// locally identifiable, or an interval over half the box).
    NotDetermined,
    /// 0.025 ≤ P(increase) ≤ 0.975: |Δc| ≤ 1.96·sd(Δc).
    WithinUncertainty,
}

/// How a change's probability and interval were computed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ChangeMethod {
    /// Each estimate normal in the box's coordinate with its local standard error.
    TransformedNormal,
    /// The two visits' posterior draws (both reliable), in the box's coordinate.
    Posterior,
}

/// The change of one parameter between two visits.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ParameterChange {
    /// Δ = later − earlier estimate, in the parameter's unit.
    pub delta: f64,
    /// Relative change of the estimate, %.
    pub change_pct: f64,
    /// Relative change of the BSA-indexed estimate, % (equal unless the BSA changed).
    pub change_bsa_indexed_pct: Option<f64>,
    /// Standard error of Δ, √(se_a² + se_b² + 2·s_rep²); `None` without standard errors.
    pub se: Option<f64>,
    /// z = Δc/sd(Δc), the change over its SD in the box's coordinate (ln θ on a log
    /// box): P(increase) = Φ(z).
    pub z: Option<f64>,
    /// Probability that the parameter increased from the earlier to the later visit.
    pub probability_increase: Option<f64>,
    /// Median of the relative change, %.
    pub change_median_pct: Option<f64>,
    /// 95 % interval of the relative change, %.
    pub change_ci95_pct: Option<[f64; 2]>,
    /// How `probability_increase` and `change_ci95_pct` were computed.
    pub change_method: Option<ChangeMethod>,
    /// The smallest change that repeat visits resolve, 1.96·√2·s_rep, in the parameter's
    /// unit, where the participant has repeated visits.
    pub minimal_detectable_change: Option<f64>,
    /// The repeatability term s_rep used in `se` (pooled within-day standard deviation of
    /// the participant's repeated visits), when there are repeated visits.
    pub repeatability_sd: Option<f64>,
    /// Whether the change is resolvable (see the module documentation).
    pub resolvable: bool,
    /// Why not, when it is not.
    pub reasons: Vec<NotResolvable>,
    /// Relative change of the conventional estimate, %, where there is one.
    pub conventional_change_pct: Option<f64>,
    /// Relative change of the isolated Windkessel's estimate, %, where both visits have
    /// one and neither is `not_determined`.
    pub windkessel_change_pct: Option<f64>,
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
    /// Which model: the closed or the open loop.
    pub model: Circulation,
    /// Pressure waveform kind.
    pub pressure_kind: PressureKind,
    /// The series' transfer to central pressure ([`Series::transfer`]).
    pub transfer: Option<String>,
    /// Per parameter, the pooled within-day standard deviation of repeated visits and the
    /// degrees of freedom it rests on (parameters without repeated visits are absent).
    pub repeatability: BTreeMap<ParamName, Repeatability>,
    /// Visit k−1 → k.
    pub consecutive: Vec<Change>,
    /// Visit 1 → k.
    pub from_baseline: Vec<Change>,
}

/// Day-to-day repeatability of one parameter.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Repeatability {
    /// Pooled within-day standard deviation, in the parameter's unit.
    pub sd: f64,
    /// Σ (visits of the day − 1) over the days with repeated visits.
    pub degrees_of_freedom: usize,
}

fn pct(a: f64, b: f64) -> f64 {
    100.0 * (b - a) / a
}

/// Pooled within-day standard deviation per parameter over the days with two or more
/// visits: s² = Σ_days Σ_visits (θ − θ̄_day)² / Σ_days (n_day − 1).
pub fn repeatability(visits: &[Visit]) -> BTreeMap<ParamName, Repeatability> {
    let mut days: BTreeMap<&str, Vec<&Visit>> = BTreeMap::new();
    for v in visits {
        if let Some(d) = v.day() {
            days.entry(d).or_default().push(v);
        }
    }
    let names: Vec<ParamName> = visits
        .iter()
        .flat_map(|v| v.fit.params.keys().copied())
        .collect::<std::collections::BTreeSet<_>>()
        .into_iter()
        .collect();
    names
        .into_iter()
        .filter_map(|name| {
            let (mut ss, mut dof) = (0.0, 0usize);
            for group in days.values() {
                let values: Vec<f64> = group
                    .iter()
                    .filter_map(|v| v.fit.params.get(&name).copied())
                    .collect();
                if values.len() < 2 {
                    continue;
                }
                let mean = values.iter().sum::<f64>() / values.len() as f64;
                ss += values.iter().map(|v| (v - mean).powi(2)).sum::<f64>();
                dof += values.len() - 1;
            }
            (dof > 0).then(|| {
                (
                    name,
                    Repeatability {
                        sd: (ss / dof as f64).sqrt(),
                        degrees_of_freedom: dof,
                    },
                )
            })
        })
        .collect()
}

/// A change read in the box's coordinate (see the module documentation).
#[derive(Clone, Copy, Debug, PartialEq)]
struct TransformedChange {
    z: f64,
    probability_increase: f64,
    median_pct: f64,
    ci95_pct: [f64; 2],
    method: ChangeMethod,
}

/// Pairs of draws a posterior change is read from: each of the earlier visit's draws
/// with this many of the later visit's, at evenly spread offsets (at least n_b/11 draws
/// apart from its own index).
const PAIRINGS: usize = 10;

/// The change of a parameter of box `bound` from the posterior draws `a` to `b` (each
/// visit's draws independent of the other's, so any pairing of them is a draw of the
/// change), with the repeatability `rep` in the parameter's unit and the earlier
/// estimate `va` for relative changes. In the box's coordinate c: the differences
/// d = c(θ_b) − c(θ_a) over [`PAIRINGS`]·n_a pairs, each convolved with the day-to-day
/// term N(0, 2·s_rep²); P(increase) = mean Φ(d/(√2·s_rep)) (the share of d > 0 without
/// repeat visits), and the median and 95 % interval are quantiles of d + √2·s_rep·e with
/// e stratified standard normal quantiles in a scrambled order (deterministic).
fn posterior_change(
    bound: &crate::fit::Bound,
    a: &MarginalDraws,
    b: &MarginalDraws,
    rep: Option<f64>,
    va: f64,
    vb: f64,
) -> Option<TransformedChange> {
    use crate::fit::determination::{box_coordinate, log_scale};
    use statrs::distribution::{ContinuousCDF, Normal};
    let (na, nb) = (a.draws.len(), b.draws.len());
    if na == 0 || nb == 0 {
        return None;
    }
    let log = log_scale(bound);
    let c = |v: &f64| box_coordinate(bound, *v);
    let (ca, cb): (Vec<f64>, Vec<f64>) = (
        a.draws.iter().map(c).collect(),
        b.draws.iter().map(c).collect(),
    );
    let sr = rep.unwrap_or(0.0) / if log { 0.5 * (va + vb) } else { 1.0 };
    let sigma = 2f64.sqrt() * sr;
    let d = paired_differences(&ca, &cb);
    let n = d.len();
    let probability_increase = probability_of_increase(&d, sigma);
    let v = blurred_differences(&d, sigma);
    let q = |p: f64| crate::fit::estimate::quantile(&v, p);
    let pct = |x: f64| {
        if log {
            100.0 * x.exp_m1()
        } else {
            100.0 * x / va
        }
    };
    let tiny = 0.5 / n as f64;
    Some(TransformedChange {
        z: Normal::standard().inverse_cdf(probability_increase.clamp(tiny, 1.0 - tiny)),
        probability_increase,
        median_pct: pct(q(0.5)),
        ci95_pct: [pct(q(0.025)), pct(q(0.975))],
        method: ChangeMethod::Posterior,
    })
}

/// The differences cb − ca of the later visit's box coordinates `cb` and the earlier's
/// `ca` over [`PAIRINGS`]·n_a pairs: each earlier draw with later draws at [`PAIRINGS`]
/// evenly spread offsets.
fn paired_differences(ca: &[f64], cb: &[f64]) -> Vec<f64> {
    let (na, nb) = (ca.len(), cb.len());
    (0..PAIRINGS)
        .flat_map(|o| {
            // Never the same index: two posteriors sampled with the same seed made their
            // k-th draws from the same random numbers.
            let shift = (o + 1) * nb / (PAIRINGS + 1) + o;
            (0..na).map(move |k| cb[(k + shift) % nb] - ca[k])
        })
        .collect()
}

/// P(increase) from the differences `d` in the box's coordinate, each convolved with the
/// day-to-day term N(0, `sigma`²): the mean of Φ(d/σ), or without it (σ = 0) the share
/// of d > 0, ties counting half.
fn probability_of_increase(d: &[f64], sigma: f64) -> f64 {
    use statrs::distribution::{ContinuousCDF, Normal};
    let n = d.len();
    let normal = Normal::standard();
    if sigma > 0.0 {
        d.iter().map(|x| normal.cdf(x / sigma)).sum::<f64>() / n as f64
    } else {
        d.iter()
            .map(|&x| {
                if x > 0.0 {
                    1.0
                } else if x == 0.0 {
                    0.5
                } else {
                    0.0
                }
            })
            .sum::<f64>()
            / n as f64
    }
}

/// The differences `d` plus `sigma` times stratified standard normal quantiles in a
/// scrambled order (deterministic), sorted: a sample of the change with the day-to-day
/// term, in the box's coordinate.
fn blurred_differences(d: &[f64], sigma: f64) -> Vec<f64> {
    use statrs::distribution::{ContinuousCDF, Normal};
    let n = d.len();
    let normal = Normal::standard();
    // A stride coprime with n scrambles the stratified quantiles over the pairs.
    let stride = (n * 618 / 1000..n.max(2))
        .find(|s| gcd(*s, n) == 1)
        .unwrap_or(1);
    let mut v: Vec<f64> = d
        .iter()
        .enumerate()
        .map(|(i, x)| {
            let e = if sigma > 0.0 {
                normal.inverse_cdf(((i * stride) % n) as f64 / n as f64 + 0.5 / n as f64)
            } else {
                0.0
            };
            x + sigma * e
        })
        .collect();
    v.sort_by(f64::total_cmp);
    v
}

/// The greatest common divisor of `a` and `b` (Euclid).
fn gcd(a: usize, b: usize) -> usize {
    if b == 0 { a } else { gcd(b, a % b) }
}

/// The transformed-normal change from `va` (uncertainty `ua`) to `vb` (`ub`), with
/// the repeatability `rep` in the parameter's unit; `None` without standard errors.
fn transformed_normal(
    ua: &ParameterUncertainty,
    va: f64,
    ub: &ParameterUncertainty,
    vb: f64,
    rep: Option<f64>,
) -> Option<TransformedChange> {
    let bound = ua.bound();
    let log = crate::fit::determination::log_scale(&bound) && va > 0.0 && vb > 0.0;
    // In ln θ a standard error s of θ is s/θ (the delta method); the repeatability, at
    // the two visits' mean.
    let (dc, sa, sb, sr) = if log {
        let mean = 0.5 * (va + vb);
        (
            (vb / va).ln(),
            ua.se? / va,
            ub.se? / vb,
            rep.unwrap_or(0.0) / mean,
        )
    } else {
        (vb - va, ua.se?, ub.se?, rep.unwrap_or(0.0))
    };
    let sd = (sa * sa + sb * sb + 2.0 * sr * sr).sqrt();
    let z = dc / sd;
    let normal = statrs::distribution::Normal::standard();
    use statrs::distribution::ContinuousCDF;
    let ends = [dc - Z_95 * sd, dc + Z_95 * sd];
    let pct = |c: f64| {
        if log {
            100.0 * c.exp_m1()
        } else {
            100.0 * c / va
        }
    };
    z.is_finite().then(|| TransformedChange {
        z,
        probability_increase: normal.cdf(z),
        median_pct: pct(dc),
        ci95_pct: [pct(ends[0]), pct(ends[1])],
        method: ChangeMethod::TransformedNormal,
    })
}

/// The posterior draws of `name` at visit `v`, where it has a reliable posterior.
fn marginal(v: &Visit, name: ParamName) -> Option<&MarginalDraws> {
    v.posterior.as_ref()?.parameters.get(&name)
}

/// The change from visit `a` to visit `b`, with the repeatability of the series.
pub fn change(a: &Visit, b: &Visit, repeatability: &BTreeMap<ParamName, Repeatability>) -> Change {
    let parameters =
        a.fit
            .params
            .iter()
            .filter_map(|(name, va)| {
                let vb = *b.fit.params.get(name)?;
                let (ua, ub) = (a.fit.uncertainty.get(name)?, b.fit.uncertainty.get(name)?);
                let delta = vb - va;
                let rep = repeatability.get(name).map(|r| r.sd);
                let se = match (ua.se, ub.se) {
                    (Some(sa), Some(sb)) => {
                        Some((sa * sa + sb * sb + 2.0 * rep.unwrap_or(0.0).powi(2)).sqrt())
                    }
                    _ => None,
                };
                let posteriors = marginal(a, *name).zip(marginal(b, *name));
                let transformed = match posteriors {
                    Some((pa, pb)) => posterior_change(&ua.bound(), pa, pb, rep, *va, vb),
                    None => transformed_normal(ua, *va, ub, vb, rep),
                };
                let z = transformed.map(|t| t.z);
                let mut reasons = Vec::new();
                if !(a.fit.converged && b.fit.converged) {
                    reasons.push(NotResolvable::NotConverged);
                }
                // The label of the posterior where both visits have one, else the fit's.
                let undetermined =
                    match posteriors {
                        Some((pa, pb)) => [pa.determination, pb.determination]
                            .contains(&Determination::NotDetermined),
                        None => [ua.determination, ub.determination]
                            .contains(&Determination::NotDetermined),
                    };
                if undetermined || z.is_none() {
                    reasons.push(NotResolvable::NotDetermined);
                }
                let p = transformed.map(|t| t.probability_increase);
                if p.is_some_and(|p| (0.025..=0.975).contains(&p) || p.is_nan()) {
                    reasons.push(NotResolvable::WithinUncertainty);
                }
                let relative = |x: &BTreeMap<ParamName, f64>, y: &BTreeMap<ParamName, f64>| {
                    Some(pct(*x.get(name)?, *y.get(name)?))
                };
                Some((
                    *name,
                    ParameterChange {
                        delta,
                        change_pct: pct(*va, vb),
                        change_bsa_indexed_pct: relative(
                            &a.fit.params_bsa_indexed,
                            &b.fit.params_bsa_indexed,
                        ),
                        se,
                        z,
                        probability_increase: p,
                        change_median_pct: transformed.map(|t| t.median_pct),
                        change_ci95_pct: transformed.map(|t| t.ci95_pct),
                        change_method: transformed.map(|t| t.method),
                        minimal_detectable_change: rep.map(|r| Z_95 * 2f64.sqrt() * r),
                        repeatability_sd: rep,
                        resolvable: reasons.is_empty(),
                        reasons,
                        conventional_change_pct: relative(&a.fit.conventional, &b.fit.conventional),
                        windkessel_change_pct: windkessel_change(&a.fit, &b.fit, *name),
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

/// The relative change, %, of the isolated Windkessel's estimate of `name` from fit `a`
/// to fit `b`, where both have one and the data determine both at least weakly.
fn windkessel_change(a: &TrackedFit, b: &TrackedFit, name: ParamName) -> Option<f64> {
    let (wa, wb) = (a.windkessel.get(&name)?, b.windkessel.get(&name)?);
    let undetermined = [wa.determination, wb.determination].contains(&Determination::NotDetermined);
    (!undetermined).then(|| pct(wa.estimate, wb.estimate))
}

/// Consecutive and baseline changes of a series.
pub fn changes(series: &Series) -> SeriesChanges {
    let v = &series.visits;
    let rep = repeatability(v);
    SeriesChanges {
        model: series.model,
        pressure_kind: series.pressure_kind,
        transfer: series.transfer.clone(),
        consecutive: v.windows(2).map(|w| change(&w[0], &w[1], &rep)).collect(),
        from_baseline: v.iter().skip(1).map(|b| change(&v[0], b, &rep)).collect(),
        repeatability: rep,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fit::uncertainty::BoundSide;

    fn visit(id: i64, day: &str, r_sys: f64, se: Option<f64>) -> Visit {
        let ci95 = se.map(|s| [r_sys - 1.96 * s, r_sys + 1.96 * s]);
        let bound = crate::fit::Bound {
            name: ParamName::RSys,
            lower: 0.45,
            upper: 3.0,
        };
        let u = ParameterUncertainty {
            name: ParamName::RSys,
            estimate: r_sys,
            bounds: [bound.lower, bound.upper],
            at_bound: None,
            locally_identifiable: se.is_some(),
            se,
            relative_se: se.map(|s| s / r_sys),
            box_share: ci95.map(|ci| crate::fit::determination::box_share(&bound, ci)),
            determination: crate::fit::determination::determination(
                &bound,
                None,
                se.is_some(),
                ci95,
                [false; 2],
            ),
            ci95,
            ci95_at_bound: [false; 2],
            interval: crate::fit::uncertainty::IntervalMethod::Local,
            local_ci95: ci95,
        };
        let windkessel = WindkesselEstimate {
            estimate: 1.1 * r_sys,
            ci95,
            determination: u.determination,
        };
        Visit {
            measurement_id: id,
            fit_id: id,
            measured_on: Some(day.into()),
            day_label: None,
            fit: TrackedFit {
                converged: true,
                params: [(ParamName::RSys, r_sys)].into(),
                params_bsa_indexed: [(ParamName::RSys, r_sys / 2.0)].into(),
                uncertainty: [(ParamName::RSys, u)].into(),
                optimiser_agreement: BTreeMap::new(),
                conventional: [(ParamName::RSys, 2.0 * r_sys)].into(),
                windkessel: [(ParamName::RSys, windkessel)].into(),
            },
            posterior: None,
        }
    }

    fn rsys(c: &Change) -> &ParameterChange {
        &c.parameters[&ParamName::RSys]
    }

    #[test]
    fn the_change_probability_and_interval_are_the_transformed_normal_ones() {
        let none = BTreeMap::new();
        // R_sys' box (0.45–3) is read linearly. Expected values by SciPy:
        // norm.cdf(-0.1 / (0.02 * sqrt(2))) and 100 * (-0.1 ± norm.ppf(0.975) * 0.02 * sqrt(2)).
        let a = visit(1, "2026-01-01", 1.0, Some(0.02));
        let b = visit(2, "2026-02-01", 0.9, Some(0.02));
        let ab = change(&a, &b, &none);
        let ab = rsys(&ab);
        approx::assert_relative_eq!(
            ab.probability_increase.unwrap(),
            0.000_203_476_008_722_479_43,
            max_relative = 1e-9
        );
        let ci = ab.change_ci95_pct.unwrap();
        approx::assert_relative_eq!(ci[0], -15.543_615_297_398_713, max_relative = 1e-9);
        approx::assert_relative_eq!(ci[1], -4.456_384_702_601_288, max_relative = 1e-9);
        assert_eq!(ab.change_method, Some(ChangeMethod::TransformedNormal));
        assert!(ab.resolvable);
        // On a box of a decade or more (as C_ao's 0.148–3) the change is read in ln θ:
        // sd = √((0.05/1)² + (0.05/1.2)²); SciPy: norm.cdf(log(1.2) / sd) and
        // 100 * (exp(log(1.2) ± norm.ppf(0.975) * sd) - 1).
        let on_log_box = |mut v: Visit| {
            v.fit.uncertainty.get_mut(&ParamName::RSys).unwrap().bounds = [0.148, 3.0];
            v
        };
        let a = on_log_box(visit(1, "2026-01-01", 1.0, Some(0.05)));
        let b = on_log_box(visit(2, "2026-02-01", 1.2, Some(0.05)));
        let ab = change(&a, &b, &none);
        let ab = rsys(&ab);
        approx::assert_relative_eq!(
            ab.probability_increase.unwrap(),
            0.997_454_872_834_540_8,
            max_relative = 1e-9
        );
        let ci = ab.change_ci95_pct.unwrap();
        approx::assert_relative_eq!(ci[0], 5.628_336_726_667_937, max_relative = 1e-9);
        approx::assert_relative_eq!(ci[1], 36.327_054_332_612_99, max_relative = 1e-9);
        // Resolvable exactly where the probability is beyond 2.5 % either way.
        assert_eq!(ab.resolvable, ab.probability_increase.unwrap() > 0.975);
        // Repeat visits give the minimal detectable change 1.96·√2·s_rep.
        let rep = BTreeMap::from([(
            ParamName::RSys,
            Repeatability {
                sd: 0.1,
                degrees_of_freedom: 3,
            },
        )]);
        let with_rep = change(&a, &b, &rep);
        approx::assert_relative_eq!(
            rsys(&with_rep).minimal_detectable_change.unwrap(),
            Z_95 * 2f64.sqrt() * 0.1,
            max_relative = 1e-12
        );
        assert!(rsys(&with_rep).probability_increase.unwrap() < 0.975);
        assert!(!rsys(&with_rep).resolvable);
    }

    /// `n` draws of N(mean, sd²), the normal's stratified quantiles in the order of
    /// `stride` (coprime with n), as a chain's draws are in no sorted order; two
    /// strides make two unrelated orders.
    fn normal_draws(mean: f64, sd: f64, n: usize, stride: usize) -> Vec<f64> {
        use statrs::distribution::{ContinuousCDF, Normal};
        let normal = Normal::new(mean, sd).unwrap();
        (0..n)
            .map(|i| normal.inverse_cdf(((i * stride) % n) as f64 / n as f64 + 0.5 / n as f64))
            .collect()
    }

    fn with_posterior(mut v: Visit, draws: Vec<f64>, determination: Determination) -> Visit {
        v.posterior = Some(VisitPosterior {
            parameters: [(
                ParamName::RSys,
                MarginalDraws {
                    draws,
                    determination,
                },
            )]
            .into(),
        });
        v
    }

    #[test]
    fn with_two_posteriors_the_change_is_read_from_their_draws() {
        // Normal posteriors on R_sys' linear box, 1.0 ± 0.02 and 0.95 ± 0.02 mmHg·s/mL.
        // SciPy: norm.cdf(-0.05 / (0.02 * sqrt(2))) = 0.0385499, and the interval
        // 100 * (-0.05 ± norm.ppf(0.975) * 0.02 * sqrt(2)) = [-10.544, 0.544] %; with
        // s_rep = 0.02 the SD is 0.04: norm.cdf(-1.25) = 0.1056498, [-12.840, 2.840] %.
        let a = with_posterior(
            visit(1, "2026-01-01", 1.0, Some(0.5)),
            normal_draws(1.0, 0.02, 1000, 617),
            Determination::Determined,
        );
        let b = with_posterior(
            visit(2, "2026-02-01", 0.95, Some(0.5)),
            normal_draws(0.95, 0.02, 1000, 331),
            Determination::Determined,
        );
        let none = BTreeMap::new();
        let ab = change(&a, &b, &none);
        let ab = rsys(&ab);
        assert_eq!(ab.change_method, Some(ChangeMethod::Posterior));
        // The draws, not the fits' (deliberately wide) local SEs, set the numbers.
        let p = ab.probability_increase.unwrap();
        assert!((p - 0.038_549_9).abs() < 0.004, "{p}");
        let ci = ab.change_ci95_pct.unwrap();
        assert!(
            (ci[0] + 10.544).abs() < 0.3 && (ci[1] - 0.544).abs() < 0.3,
            "{ci:?}"
        );
        assert!((ab.change_median_pct.unwrap() + 5.0).abs() < 0.1);
        assert!(!ab.resolvable);
        assert_eq!(ab.reasons, vec![NotResolvable::WithinUncertainty]);
        let rep = BTreeMap::from([(
            ParamName::RSys,
            Repeatability {
                sd: 0.02,
                degrees_of_freedom: 4,
            },
        )]);
        let with_rep = change(&a, &b, &rep);
        let with_rep = rsys(&with_rep);
        let p = with_rep.probability_increase.unwrap();
        assert!((p - 0.105_649_8).abs() < 0.004, "{p}");
        let ci = with_rep.change_ci95_pct.unwrap();
        assert!(
            (ci[0] + 12.840).abs() < 0.3 && (ci[1] - 2.840).abs() < 0.3,
            "{ci:?}"
        );
        // A clear fall is resolvable; unless a posterior leaves R_sys not determined.
        let c = with_posterior(
            visit(3, "2026-03-01", 0.8, Some(0.5)),
            normal_draws(0.8, 0.02, 1000, 331),
            Determination::Determined,
        );
        let ac = change(&a, &c, &none);
        assert!(rsys(&ac).resolvable && rsys(&ac).probability_increase.unwrap() < 0.001);
        let vague = with_posterior(
            c.clone(),
            normal_draws(0.8, 0.02, 1000, 331),
            Determination::NotDetermined,
        );
        let av = change(&a, &vague, &none);
        assert_eq!(rsys(&av).reasons, vec![NotResolvable::NotDetermined]);
        // With one posterior only, both visits are read by the transformed normal.
        let plain = visit(3, "2026-03-01", 0.8, Some(0.5));
        let ap = change(&a, &plain, &none);
        assert_eq!(
            rsys(&ap).change_method,
            Some(ChangeMethod::TransformedNormal)
        );
    }

    #[test]
    fn a_change_is_resolvable_only_beyond_its_uncertainty() {
        let none = BTreeMap::new();
        let a = visit(1, "2026-01-01", 1.0, Some(0.02));
        let b = visit(2, "2026-02-01", 0.9, Some(0.02));
        let c = visit(3, "2026-03-01", 0.95, Some(0.02));
        let ab = change(&a, &b, &none);
        let ab = rsys(&ab);
        approx::assert_relative_eq!(ab.change_pct, -10.0, max_relative = 1e-12);
        approx::assert_relative_eq!(ab.se.unwrap(), 0.02 * 2f64.sqrt(), max_relative = 1e-12);
        approx::assert_relative_eq!(
            ab.z.unwrap(),
            -0.1 / (0.02 * 2f64.sqrt()),
            max_relative = 1e-12
        );
        assert!(ab.resolvable && ab.reasons.is_empty());
        approx::assert_relative_eq!(
            ab.conventional_change_pct.unwrap(),
            -10.0,
            max_relative = 1e-12
        );
        approx::assert_relative_eq!(
            ab.windkessel_change_pct.unwrap(),
            -10.0,
            max_relative = 1e-12
        );
        // An undetermined isolated-Windkessel estimate gives no change.
        let mut vague = b.clone();
        vague
            .fit
            .windkessel
            .get_mut(&ParamName::RSys)
            .unwrap()
            .determination = Determination::NotDetermined;
        assert_eq!(rsys(&change(&a, &vague, &none)).windkessel_change_pct, None);
        // 0.05 < 1.96·0.0283 = 0.0554.
        let ac = change(&a, &c, &none);
        assert_eq!(rsys(&ac).reasons, vec![NotResolvable::WithinUncertainty]);
    }

    #[test]
    fn convergence_and_an_undetermined_parameter_each_block_a_change() {
        let none = BTreeMap::new();
        let a = visit(1, "2026-01-01", 1.0, Some(0.001));
        let mut b = visit(2, "2026-02-01", 0.5, Some(0.001));
        let u = b.fit.uncertainty.get_mut(&ParamName::RSys).unwrap();
        u.at_bound = Some(BoundSide::Lower);
        u.determination = Determination::NotDetermined;
        b.fit.converged = false;
        let ab = change(&a, &b, &none);
        assert!(!rsys(&ab).resolvable);
        assert_eq!(
            rsys(&ab).reasons,
            vec![NotResolvable::NotConverged, NotResolvable::NotDetermined]
        );
        let c = visit(3, "2026-03-01", 0.5, None);
        let ac = change(&a, &c, &none);
        assert_eq!(rsys(&ac).reasons, vec![NotResolvable::NotDetermined]);
        assert!(rsys(&ac).se.is_none());
        // A weakly determined parameter may still change resolvably.
        let mut d = visit(4, "2026-04-01", 2.0, Some(0.001));
        d.fit
            .uncertainty
            .get_mut(&ParamName::RSys)
            .unwrap()
            .determination = Determination::WeaklyDetermined;
        assert!(rsys(&change(&a, &d, &none)).resolvable);
    }

    #[test]
    fn repeated_visits_of_a_day_add_their_spread() {
        let visits = vec![
            visit(1, "2026-01-01", 1.00, Some(0.01)),
            visit(2, "2026-01-01", 1.04, Some(0.01)),
            visit(3, "2026-02-01", 0.95, Some(0.01)),
            visit(4, "2026-03-01", 0.90, Some(0.01)),
            visit(5, "2026-03-01", 0.88, Some(0.01)),
        ];
        let rep = repeatability(&visits);
        // Days 1 and 3: squares 2·0.02² + 2·0.01² over 2 degrees of freedom.
        let r = rep[&ParamName::RSys];
        assert_eq!(r.degrees_of_freedom, 2);
        approx::assert_relative_eq!(
            r.sd,
            ((2.0 * 4e-4 + 2.0 * 1e-4) / 2.0f64).sqrt(),
            max_relative = 1e-12
        );
        let s = changes(&Series {
            model: Circulation::Closed,
            pressure_kind: PressureKind::Finger,
            transfer: None,
            visits,
        });
        let first = rsys(&s.consecutive[0]);
        approx::assert_relative_eq!(
            first.se.unwrap(),
            (2.0 * 1e-4 + 2.0 * r.sd * r.sd).sqrt(),
            max_relative = 1e-12
        );
        assert_eq!(first.repeatability_sd, Some(r.sd));
        assert_eq!(s.consecutive.len(), 4);
        assert_eq!(s.from_baseline.len(), 4);
        assert_eq!(s.from_baseline[3].to_measurement_id, 5);
        // 1.00 → 0.88: |Δ| = 0.12 against 1.96·√(2e-4 + 2·2.5e-4) = 0.052.
        assert!(rsys(&s.from_baseline[3]).resolvable);
    }
}
