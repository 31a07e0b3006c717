//! The posterior predictive waveforms of a visit (`docs/posterior.md`, "Posterior
//! predictive bands"): the model's pressure and flow simulated at posterior draws, as
//! pointwise 2.5, 25, 50, 75 and 97.5 % quantiles beside the measured samples, so a
//! reader sees what the posterior leaves unexplained. They show the spread of the
//! model's waveform (the parameters' uncertainty), not of new noisy measurements.

use crate::fit::estimate::quantile;
use crate::fit::problem::FitSpec;
use crate::model::simulate;
use serde::{Deserialize, Serialize};

/// Draws simulated for the bands, at most (evenly spaced among the kept draws).
pub const PREDICTIVE_DRAWS: usize = 200;

/// One waveform's bands, per sample.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Band {
    /// The measured samples.
    pub measured: Vec<f64>,
    /// Pointwise quantiles of the simulated samples: 2.5, 25, 50, 75 and 97.5 %.
    pub quantiles: [Vec<f64>; 5],
}

/// The predictive bands of pressure and flow.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PredictiveBands {
    /// Sample times since the aortic valve opens, s.
    pub t: Vec<f64>,
    /// Aortic pressure, mmHg.
    pub pressure: Band,
    /// Aortic flow, mL/s.
    pub flow: Band,
    /// Draws simulated.
    pub draws: usize,
}

/// The levels of [`Band::quantiles`].
pub const LEVELS: [f64; 5] = [0.025, 0.25, 0.5, 0.75, 0.975];

/// The bands of `spec`'s waveforms (`samples` of them) at up to [`PREDICTIVE_DRAWS`] of
/// `draws` (θ in the order of `spec.free`); `None` when the fit has no waveforms or no
/// draw simulates.
pub fn predictive_bands(
    spec: &FitSpec,
    samples: usize,
    draws: &[Vec<f64>],
) -> Option<PredictiveBands> {
    use rayon::prelude::*;
    let (measured_p, measured_q) = (spec.target.p_ao.clone()?, spec.target.q_ao.clone()?);
    let step = draws.len().div_ceil(PREDICTIVE_DRAWS).max(1);
    let options = spec.simulation_options(samples);
    let simulated: Vec<_> = draws
        .par_iter()
        .step_by(step)
        .filter_map(|theta| simulate(spec.circulation, &spec.params_at(theta), &options).ok())
        .filter(|sim| sim.p_ao.len() == measured_p.len() && sim.q_ao.len() == measured_q.len())
        .collect();
    let t = simulated.first()?.t.clone();
    let (p, q): (Vec<Vec<f64>>, Vec<Vec<f64>>) = simulated
        .into_iter()
        .map(|sim| (sim.p_ao, sim.q_ao))
        .unzip();
    let band = |runs: &[Vec<f64>], measured: Vec<f64>| {
        let columns: Vec<Vec<f64>> = (0..measured.len())
            .map(|k| {
                let mut column: Vec<f64> = runs.iter().map(|r| r[k]).collect();
                column.sort_by(f64::total_cmp);
                column
            })
            .collect();
        Band {
            measured,
            quantiles: LEVELS.map(|level| columns.iter().map(|c| quantile(c, level)).collect()),
        }
    };
    Some(PredictiveBands {
        t,
        draws: p.len(),
        pressure: band(&p, measured_p),
        flow: band(&q, measured_q),
    })
}
