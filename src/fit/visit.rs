//! Fitting one visit's measurement end to end with paper 2's set-up, and what a user
//! reads from it: the estimate raw and BSA-indexed, the fitted cycle and its cost, the
//! likelihood it maximises and how sure it is.
//!
//! By default the fit maximises the visit's likelihood ([`super::likelihood`],
//! `docs/likelihood.md`) with paper 2's many-start heuristic: the first stage's 30
//! uniform starts run with waveform SDs guessed from the data; at its best fit the SDs
//! are settled from the residuals (each refit starting at the last optimum); the second
//! stage's 20 starts run on that likelihood, and the estimate is the best kept fit, the
//! optimum itself, where the SDs are checked once more. [`Objective::Paper2`] instead
//! reports the mean of the kept fits of paper 2's cost, as the thesis did; its
//! uncertainty is still the likelihood's, centred on the likelihood's own optimum
//! (reached from paper 2's estimate).

use super::cost::residuals;
use super::estimate::{
    Estimate, EstimateError, EstimatePoint, EstimationOptions, StartFit, estimate, estimate_staged,
    fit_from, spreads,
};
use super::interval::with_likelihood_intervals;
use super::likelihood::{NoiseLevels, Refined, refine_noise};
use super::problem::FitSpec;
use super::setup::{Measurement, MeasurementError};
use super::uncertainty::{LocalUncertainty, UncertaintyError, local_uncertainty};
use super::windkessel::{WaveformNoise, WindkesselFit, fit_windkessel};
use crate::model::{Circulation, ParamName, Simulation, simulate};
use crate::progress::Progress;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// What a visit's fit maximises.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Objective {
    /// The visit's likelihood; the estimate is its optimum.
    #[default]
    Likelihood,
    /// Paper 2's cost (MVP as a heavily weighted term); the estimate is the mean of the
    /// kept fits, as in the thesis.
    Paper2,
}

/// The likelihood a visit's uncertainty comes from, as settled at its optimum.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LikelihoodReport {
    /// The noise SD of every residual group.
    pub noise: NoiseLevels,
    /// Refits run while the waveform SDs settled.
    pub noise_iterations: usize,
    /// Whether they settled (changed by less than 0.1 % at the end).
    pub noise_settled: bool,
    /// −ln L + const = ½‖r‖² of the likelihood at its optimum.
    pub cost: f64,
}

/// The result of fitting one measurement.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct VisitFit {
    /// Model fitted.
    pub circulation: Circulation,
    /// What the estimate maximises.
    pub objective: Objective,
    /// The likelihood behind `uncertainty`.
    pub likelihood: LikelihoodReport,
    /// Body surface area used for the bounds and the indexing, m².
    pub bsa: f64,
    /// Estimated parameters divided by BSA (all but t_peak and the period).
    pub bsa_indexed: BTreeMap<ParamName, f64>,
    /// Cost ½‖r‖² of the objective at the estimate.
    pub cost: f64,
    /// The model cycle at the estimate, sampled like the measurement.
    pub fitted: Simulation,
    /// The multi-start estimate with every fit.
    pub estimate: Estimate,
    /// Whether the optimiser converged to one reproducible minimum.
    pub convergence: FitConvergence,
    /// Local standard errors, intervals and identifiability at the estimate.
    pub uncertainty: LocalUncertainty,
    /// How the estimate moves when the flow is shifted against the pressure.
    pub alignment: AlignmentSensitivity,
    /// The isolated Windkessel fitted to the same pressure and flow with the settled
    /// waveform SDs ([`super::windkessel`]); `None` where it could not be fitted.
    pub windkessel: Option<WindkesselFit>,
}

/// Kept fits whose costs differ by more than this (relative) did not reach one minimum.
pub const COST_AGREEMENT: f64 = 1e-6;

/// Costs are compared relative to at least this: ½‖r‖² = 1e-8 over some 200 scaled
/// residuals is an RMS misfit of 1e-5 of the scales (1e-3 mmHg of pressure), a perfect
/// fit for every purpose, where relative differences are integrator noise.
pub const COST_FLOOR: f64 = 1e-8;

/// Whether the multi-start fits ended on a tolerance and agree.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FitConvergence {
    /// Every kept fit stopped on ftol, xtol or gtol, and the kept fits' costs agree
    /// within [`COST_AGREEMENT`]: the optimiser found the same minimum from different
    /// starts. When false, `reasons` says why and the estimate is not a converged
    /// optimum.
    pub converged: bool,
    /// Fits run.
    pub fits: usize,
    /// Fits that stopped on a tolerance (not on the evaluation budget or an error).
    pub fits_converged: usize,
    /// Fits kept for the estimate.
    pub kept: usize,
    /// Kept fits that stopped on a tolerance.
    pub kept_converged: usize,
    /// Lowest cost of any fit.
    pub best_cost: f64,
    /// (max − min)/min of the kept fits' costs (min at least [`COST_FLOOR`]).
    pub kept_cost_spread: f64,
    /// (cost at the estimate − best cost)/best cost (at least [`COST_FLOOR`]); the
    /// estimate is the mean of the kept fits, so it can lie above the best one.
    pub estimate_cost_excess: f64,
    /// Why `converged` is false, in words.
    pub reasons: Vec<String>,
}

impl FitConvergence {
    /// The convergence of `estimate`, whose averaged point has cost `cost`.
    pub fn of(estimate: &Estimate, cost: f64) -> FitConvergence {
        let stopped = |f: &StartFit| f.termination.is_some_and(|t| t.converged());
        let kept: Vec<&StartFit> = estimate.kept.iter().map(|&i| &estimate.fits[i]).collect();
        // The kept fits' stage ran on the specification they were kept by (an earlier
        // stage may have had other noise SDs, so other costs).
        let stage = kept.first().map_or(0, |f| f.stage);
        let best_cost = estimate
            .fits
            .iter()
            .filter(|f| f.stage == stage)
            .map(|f| f.cost)
            .fold(f64::INFINITY, f64::min);
        let (lo, hi) = kept.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), f| {
            (lo.min(f.cost), hi.max(f.cost))
        });
        let kept_cost_spread = (hi - lo) / lo.max(COST_FLOOR);
        let kept_converged = kept.iter().filter(|f| stopped(f)).count();
        let mut reasons = Vec::new();
        if kept_converged < kept.len() {
            reasons.push(format!(
                "{} of {} kept fits stopped on the evaluation budget",
                kept.len() - kept_converged,
                kept.len()
            ));
        }
        if kept_cost_spread > COST_AGREEMENT {
            reasons.push(format!(
                "the kept fits' costs differ by {kept_cost_spread:.1e} (relative), more than {COST_AGREEMENT:.0e}"
            ));
        }
        FitConvergence {
            converged: reasons.is_empty(),
            fits: estimate.fits.len(),
            fits_converged: estimate.fits.iter().filter(|f| stopped(f)).count(),
            kept: kept.len(),
            kept_converged,
            best_cost,
            kept_cost_spread,
            estimate_cost_excess: (cost - best_cost) / best_cost.max(COST_FLOOR),
            reasons,
        }
    }
}

/// The smallest flow shift the alignment check applies, s.
pub const MIN_ALIGNMENT_SHIFT: f64 = 0.005;

/// Refits with the flow shifted earlier and later against the pressure.
///
/// Pressure and flow usually come from different devices and are aligned at their
/// upstrokes (thesis chapter 7, "Pressure and flow waveform alignment"); an error of a
/// few milliseconds there is common. The refits start from the estimate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AlignmentSensitivity {
    /// Shift applied, s: a whole number of samples, at least [`MIN_ALIGNMENT_SHIFT`].
    pub shift_s: f64,
    /// The same shift in samples.
    pub shift_samples: usize,
    /// Per free parameter, the change of the refitted estimate.
    pub parameters: Vec<AlignmentChange>,
    /// Whether both refits stopped on a tolerance.
    pub converged: bool,
}

/// How one parameter moves with the alignment.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct AlignmentChange {
    /// The parameter.
    pub name: crate::model::ParamName,
    /// Change, %, with the flow shifted earlier by `shift_s`.
    pub flow_earlier_pct: f64,
    /// Change, %, with the flow shifted later by `shift_s`.
    pub flow_later_pct: f64,
}

/// The flow cycle rotated by `k` samples (positive: later).
fn shifted_flow(flow: &[f64], k: isize) -> Vec<f64> {
    let n = flow.len() as isize;
    (0..n)
        .map(|i| flow[(i - k).rem_euclid(n) as usize])
        .collect()
}

/// Why a visit could not be fitted.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum VisitError {
    /// The measurement is invalid.
    #[error(transparent)]
    Measurement(#[from] MeasurementError),
    /// The estimation failed.
    #[error(transparent)]
    Estimate(#[from] EstimateError),
    /// The model at the averaged estimate could not be simulated.
    #[error("the averaged estimate cannot be simulated: {0}")]
    Simulation(#[from] crate::model::SolveError),
    /// The uncertainty at the estimate could not be computed.
    #[error(transparent)]
    Uncertainty(#[from] UncertaintyError),
}

/// Fit `measurement` with the `circulation` model by paper 2's set-up, one tick of
/// `progress` per multi-start fit (see [`estimate`]).
pub fn fit_visit(
    measurement: &Measurement,
    circulation: Circulation,
    opts: &EstimationOptions,
    progress: &Progress,
) -> Result<VisitFit, VisitError> {
    let first_guess = measurement.likelihood_spec(circulation, measurement.initial_noise())?;
    let samples = first_guess.check().map_err(EstimateError::from)?;
    let (estimate, spec, likelihood, settled) = match opts.objective {
        Objective::Likelihood => fit_likelihood(&first_guess, samples, opts, progress)?,
        Objective::Paper2 => {
            let spec = measurement.paper2_spec(circulation)?;
            let estimate = estimate(&spec, opts, progress)?;
            let start = spec.vector_of(&estimate.params);
            let (fit, _) = fit_from(&first_guess, samples, &start, &opts.trf, opts.jacobian, 0);
            let settled = settle(&first_guess, samples, &fit, opts);
            (estimate, spec, settled.spec.clone(), settled)
        }
    };
    let fitted = simulate(
        circulation,
        &estimate.params,
        &spec.simulation_options(samples),
    )?;
    let r = residuals(&spec.cost, &spec.scales, &spec.target, &fitted);
    let cost = 0.5 * r.iter().map(|v| v * v).sum::<f64>();
    let centre = &settled.fit.x;
    let uncertainty = with_likelihood_intervals(
        &likelihood,
        samples,
        centre,
        settled.fit.cost,
        local_uncertainty(&likelihood, samples, centre)?,
        &opts.trf,
    );
    let x = spec.vector_of(&estimate.params);
    let alignment = alignment_sensitivity(measurement, &spec, &x, opts);
    let convergence = FitConvergence::of(&estimate, cost);
    let bsa = measurement.bsa();
    let bsa_indexed = circulation
        .parameters()
        .iter()
        .filter(|p| p.is_bsa_indexed())
        .map(|&p| (p, estimate.params.get(p) / bsa))
        .collect();
    let super::cost::CostFunction::Likelihood(noise) = likelihood.cost else {
        unreachable!("the likelihood's specification")
    };
    let waveform_noise = WaveformNoise {
        pressure: noise.pressure,
        flow: noise.flow,
    };
    let windkessel = fit_windkessel(measurement, waveform_noise)
        .inspect_err(|e| tracing::warn!(error = %e, "isolated Windkessel not fitted"))
        .ok();
    Ok(VisitFit {
        circulation,
        objective: opts.objective,
        likelihood: LikelihoodReport {
            noise,
            noise_iterations: settled.iterations,
            noise_settled: settled.settled,
            cost: settled.fit.cost,
        },
        bsa,
        bsa_indexed,
        cost,
        fitted,
        estimate,
        convergence,
        uncertainty,
        alignment,
        windkessel,
    })
}

/// A visit's estimate, the specification it minimised, the likelihood its uncertainty
/// reads, and that likelihood's settled noise SDs with its optimum.
type Fitted = (Estimate, FitSpec, FitSpec, Refined);

/// The likelihood `spec`'s noise SDs settled from the residuals of `fit`, each refit
/// starting at the last optimum.
fn settle(spec: &FitSpec, samples: usize, fit: &StartFit, opts: &EstimationOptions) -> Refined {
    refine_noise(spec, samples, fit.clone(), &opts.trf, opts.jacobian)
}

/// The fit of [`Objective::Likelihood`] from the likelihood `first_guess` (its waveform
/// SDs guessed from the data): paper 2's two stages with the SDs settled at the first
/// stage's best fit, settled once more at the best kept fit (the kept fits refitted when
/// that moved them), and the estimate that likelihood's optimum, the best kept fit.
fn fit_likelihood(
    first_guess: &FitSpec,
    samples: usize,
    opts: &EstimationOptions,
    progress: &Progress,
) -> Result<Fitted, VisitError> {
    let iterations = std::sync::atomic::AtomicUsize::new(0);
    let refine = |spec: &FitSpec, best: &StartFit| {
        let refined = settle(spec, samples, best, opts);
        iterations.fetch_add(refined.iterations, std::sync::atomic::Ordering::Relaxed);
        refined.spec
    };
    let (mut estimate, spec) = estimate_staged(
        first_guess,
        opts,
        progress,
        EstimatePoint::Best,
        Some(&refine),
    )?;
    let best = estimate.best_kept().expect("a best kept fit");
    let refined = settle(&spec, samples, &estimate.fits[best], opts);
    if refined.iterations > 0 {
        refit_kept(&mut estimate, &refined.spec, samples, opts);
    }
    // The optimum is the best kept fit (the refits may have found a better one
    // than the fit the SDs settled at).
    let best = estimate.best_kept().expect("a best kept fit");
    let settled = Refined {
        iterations: iterations.into_inner() + refined.iterations,
        fit: estimate.fits[best].clone(),
        ..refined
    };
    Ok((
        estimate,
        settled.spec.clone(),
        settled.spec.clone(),
        settled,
    ))
}

/// The likelihood of a fitted visit and its optimum (in the order of the specification's
/// free parameters), for profiles: with the noise SDs the fit settled, at `centre` (the
/// optimum the fit's uncertainty reports). A fit stored without its SDs has them
/// settled again from `centre`.
pub fn fitted_likelihood(
    measurement: &Measurement,
    circulation: Circulation,
    noise: Option<NoiseLevels>,
    centre: &crate::model::Params,
    opts: &EstimationOptions,
) -> Result<(FitSpec, Vec<f64>), VisitError> {
    let spec = measurement.likelihood_spec(
        circulation,
        noise.unwrap_or_else(|| measurement.initial_noise()),
    )?;
    let samples = spec.check().map_err(EstimateError::from)?;
    let x = spec.vector_of(centre);
    if noise.is_some() {
        return Ok((spec, x));
    }
    let (fit, _) = fit_from(&spec, samples, &x, &opts.trf, opts.jacobian, 0);
    let refined = refine_noise(&spec, samples, fit, &opts.trf, opts.jacobian);
    Ok((refined.spec, refined.fit.x))
}

/// Refit the fits of the kept fits' stage on `spec` from where they ended (the noise SDs
/// moved at the optimum), keep again those at most at their mean cost, and take the best
/// of them as the estimate.
fn refit_kept(estimate: &mut Estimate, spec: &FitSpec, samples: usize, opts: &EstimationOptions) {
    use rayon::prelude::*;
    let stage = estimate.fits[estimate.kept[0]].stage;
    let of_stage: Vec<usize> = (0..estimate.fits.len())
        .filter(|&i| estimate.fits[i].stage == stage && estimate.fits[i].cost.is_finite())
        .collect();
    let refits: Vec<(StartFit, usize)> = of_stage
        .par_iter()
        .map(|&i| {
            let old = &estimate.fits[i];
            let (fit, n) = fit_from(spec, samples, &old.x, &opts.trf, opts.jacobian, old.stage);
            (
                StartFit {
                    start: old.start.clone(),
                    ..fit
                },
                n,
            )
        })
        .collect();
    for (&i, (fit, n)) in of_stage.iter().zip(refits) {
        estimate.fits[i] = fit;
        estimate.simulations += n;
    }
    let finite: Vec<usize> = of_stage
        .into_iter()
        .filter(|&i| estimate.fits[i].cost.is_finite())
        .collect();
    if !finite.is_empty() {
        let mean = finite.iter().map(|&i| estimate.fits[i].cost).sum::<f64>() / finite.len() as f64;
        estimate.kept = finite
            .into_iter()
            .filter(|&i| estimate.fits[i].cost <= mean)
            .collect();
    }
    estimate.spread = spreads(spec, &estimate.fits, &estimate.kept);
    if let Some(best) = estimate.best_kept() {
        estimate.params = spec.params_at(&estimate.fits[best].x);
    }
}

/// Refit `spec` (the fit of `measurement`) from `x` with the flow shifted by ± the
/// alignment shift.
fn alignment_sensitivity(
    measurement: &Measurement,
    spec: &FitSpec,
    x: &[f64],
    opts: &EstimationOptions,
) -> AlignmentSensitivity {
    let n = measurement.flow.len();
    let dt = measurement.period / n as f64;
    let k = ((MIN_ALIGNMENT_SHIFT / dt - 1e-9).ceil() as usize).max(1);
    let mut refits = Vec::with_capacity(2);
    for sign in [-1isize, 1] {
        // Only the flow target changes: the box and fixed values stay the visit's.
        let mut shifted = spec.clone();
        shifted.target.q_ao = Some(shifted_flow(&measurement.flow, sign * k as isize));
        let (fit, _) = fit_from(&shifted, n, x, &opts.trf, opts.jacobian, 0);
        refits.push(fit);
    }
    let pct = |v: f64, j: usize| 100.0 * (v - x[j]) / x[j];
    AlignmentSensitivity {
        shift_s: k as f64 * dt,
        shift_samples: k,
        parameters: spec
            .free
            .iter()
            .enumerate()
            .map(|(j, b)| AlignmentChange {
                name: b.name,
                flow_earlier_pct: pct(refits[0].x[j], j),
                flow_later_pct: pct(refits[1].x[j], j),
            })
            .collect(),
        converged: refits
            .iter()
            .all(|f| f.termination.is_some_and(|t| t.converged())),
    }
}
