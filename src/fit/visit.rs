//! Fitting one visit's measurement end to end with paper 2's set-up, and what a user
//! reads from it: the estimate raw and BSA-indexed, the fitted cycle and its cost.

use super::cost::residuals;
use super::estimate::{Estimate, EstimateError, EstimationOptions, estimate_with_progress};
use super::setup::{Measurement, MeasurementError};
use crate::model::{Circulation, ParamName, Simulation, simulate};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The result of fitting one measurement.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct VisitFit {
    /// Model fitted.
    pub circulation: Circulation,
    /// Body surface area used for the bounds and the indexing, m².
    pub bsa: f64,
    /// Estimated parameters divided by BSA (all but t_peak and the period).
    pub bsa_indexed: BTreeMap<ParamName, f64>,
    /// Cost ½‖r‖² of the estimate itself (the mean of the kept fits).
    pub cost: f64,
    /// The model cycle at the estimate, sampled like the measurement.
    pub fitted: Simulation,
    /// The multi-start estimate with every fit.
    pub estimate: Estimate,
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
}

/// Fit `measurement` with the `circulation` model by paper 2's set-up.
pub fn fit_visit(
    measurement: &Measurement,
    circulation: Circulation,
    opts: &EstimationOptions,
) -> Result<VisitFit, VisitError> {
    fit_visit_with_progress(measurement, circulation, opts, &|_| true)
}

/// [`fit_visit`] with a progress callback (see
/// [`estimate_with_progress`](super::estimate::estimate_with_progress)).
pub fn fit_visit_with_progress(
    measurement: &Measurement,
    circulation: Circulation,
    opts: &EstimationOptions,
    progress: &(dyn Fn(usize) -> bool + Sync),
) -> Result<VisitFit, VisitError> {
    let spec = measurement.paper2_spec(circulation)?;
    let samples = spec.check().map_err(EstimateError::from)?;
    let estimate = estimate_with_progress(&spec, opts, progress)?;
    let fitted = simulate(
        circulation,
        &estimate.params,
        &spec.simulation_options(samples),
    )?;
    let r = residuals(&spec.cost, &spec.scales, &spec.target, &fitted);
    let bsa = measurement.bsa();
    let bsa_indexed = circulation
        .parameters()
        .iter()
        .filter(|p| p.is_bsa_indexed())
        .map(|&p| (p, estimate.params.get(p) / bsa))
        .collect();
    Ok(VisitFit {
        circulation,
        bsa,
        bsa_indexed,
        cost: 0.5 * r.iter().map(|v| v * v).sum::<f64>(),
        fitted,
        estimate,
    })
}
