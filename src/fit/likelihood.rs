//! The likelihood of one visit: the one stated model of the data that every estimate,
//! interval, profile and label of a visit comes from (`docs/likelihood.md`).
//!
//! Each datum is the model's value plus independent Gaussian noise,
//! y_k = f_k(θ) + ε_k, ε_k ~ N(0, s_k²), with one noise standard deviation per group:
//!
//! * the pressure samples (s_p) and the flow samples (s_q): *estimated* from the
//!   residuals of their group at the estimate;
//! * the cuff SBP and DBP and the stroke volume: *stated* with the data (their
//!   measurement errors, [`CuffErrors`]);
//! * in the closed loop, the mean venous pressure as a *pseudo-measurement*
//!   MVP(θ) ~ N(mvp, mvp_sd²) ([`MvpAssumption`]): paper 2 pulls MVP to 6 mmHg as a
//!   near-exact constraint (thesis chapter 7, eq. 5); here it is the assumption it is,
//!   with an uncertainty.
//!
//! So −ln L(θ) = ½ Σ_k ((f_k(θ) − y_k)/s_k)² + const, the cost ½‖r‖² of
//! [`CostFunction::Likelihood`]: its minimum is the maximum-likelihood estimate, its
//! curvature the observed information, and a rise of ½·χ²₁(0.95) the profile interval.
//!
//! The waveform SDs are found with the estimate: a first guess from the data alone
//! ([`initial_waveform_sd`]), then the fixed point of "fit with these SDs → SDs from the
//! residuals" ([`refine_noise`]), each refit starting at the previous optimum.

use super::cost::{CostFunction, residuals};
use super::estimate::{StartFit, fit_from};
use super::problem::{FitSpec, JacobianMethod};
use super::setup::CuffErrors;
use super::trf::TrfOptions;
use crate::model::{Circulation, simulate};
use serde::{Deserialize, Serialize};

/// The mean venous pressure the closed loop is assumed to have, with its uncertainty.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MvpAssumption {
    /// Assumed mean of P_sv over the cycle, mmHg.
    pub mean: f64,
    /// Its standard deviation, mmHg.
    pub sd: f64,
}

impl MvpAssumption {
    /// 6 ± 2 mmHg. Paper 2 takes 6 mmHg as "a value within the range of a normal central
    /// venous pressure" (thesis chapter 7, section 2.4); the normal CVP of a supine adult
    /// is commonly given as about 2–8 mmHg (Magder, *Central venous pressure: a useful
    /// but not so simple measurement*, Crit Care Med 2006;34:2224–2227), and the model's
    /// P_sv is the averaged pressure of all veins, not one measured vein. An SD of 2 mmHg
    /// puts that normal range at about ±1.5 SD and keeps values of 2–10 mmHg plausible.
    pub const DEFAULT: MvpAssumption = MvpAssumption { mean: 6.0, sd: 2.0 };
}

/// The noise standard deviation of every residual group of a visit, in the data's
/// units. These define [`CostFunction::Likelihood`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NoiseLevels {
    /// Of the pressure samples, mmHg (estimated).
    pub pressure: f64,
    /// Of the flow samples, mL/s (estimated).
    pub flow: f64,
    /// Of the cuff SBP, mmHg (stated).
    pub sbp: f64,
    /// Of the cuff DBP, mmHg (stated).
    pub dbp: f64,
    /// Of the stroke volume, mL (stated).
    pub sv: f64,
    /// The mean venous pressure pseudo-measurement (closed loop only; stated).
    pub mvp: MvpAssumption,
}

impl NoiseLevels {
    /// The stated part from `cuff` and `mvp`, with the waveform SDs given.
    pub fn new(pressure: f64, flow: f64, cuff: CuffErrors, mvp: MvpAssumption) -> NoiseLevels {
        NoiseLevels {
            pressure,
            flow,
            sbp: cuff.sbp,
            dbp: cuff.dbp,
            sv: cuff.sv,
            mvp,
        }
    }

    /// The largest relative difference of the waveform SDs from `other`'s.
    fn waveform_change(&self, other: &NoiseLevels) -> f64 {
        ((self.pressure - other.pressure) / other.pressure)
            .abs()
            .max(((self.flow - other.flow) / other.flow).abs())
    }
}

/// A waveform SD is never taken below this fraction of the waveform's range: a
/// noiseless (synthetic) visit would otherwise weigh its waveforms without limit, and
/// no recording resolves its signal more finely than that.
pub const WAVEFORM_SD_FLOOR: f64 = 1e-3;

/// The waveform SDs are iterated until they change by less than this (relative). Estimated
/// from some 100 residuals each, they are themselves uncertain by about 1/√200 ≈ 7 %;
/// settled to 1 %, they move the intervals by under 1 %.
pub const NOISE_TOLERANCE: f64 = 1e-2;

/// Tolerances (ftol, xtol, gtol) of the refits that only settle the SDs or locate an
/// interval's end: they need the cost (~100 at an optimum) to a few hundredths, a
/// twentieth of the tolerance on an end's rise of 1.92, and 1e-6 of it is 1e-4. The
/// estimate's own fits keep the tight tolerances.
pub const COARSE_TOLERANCE: f64 = 1e-6;

/// `trf` with its tolerances loosened to [`COARSE_TOLERANCE`].
pub fn coarse(trf: &TrfOptions) -> TrfOptions {
    TrfOptions {
        ftol: trf.ftol.max(COARSE_TOLERANCE),
        xtol: trf.xtol.max(COARSE_TOLERANCE),
        gtol: trf.gtol.max(COARSE_TOLERANCE),
        ..trf.clone()
    }
}

/// At most this many refits while the waveform SDs settle.
pub const MAX_NOISE_ITERATIONS: usize = 12;

fn range(samples: &[f64]) -> f64 {
    let (lo, hi) = samples
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
            (lo.min(v), hi.max(v))
        });
    hi - lo
}

/// The smallest SD a waveform's noise is given: [`WAVEFORM_SD_FLOOR`] of its range.
pub fn waveform_sd_floor(samples: &[f64]) -> f64 {
    (WAVEFORM_SD_FLOOR * range(samples)).max(f64::MIN_POSITIVE)
}

/// A first guess of a waveform's noise SD from the data alone: the second-difference
/// estimator of Gasser, Sroka & Jennen-Steinmetz (Biometrika 1986), σ̃² = mean of
/// (y_{i−1} − 2y_i + y_{i+1})²/6 over the interior samples, which removes a smooth signal
/// to second order, and at least [`INITIAL_SD_FRACTION`] of the waveform's range. It only
/// starts the fit; the estimate's own residuals decide.
pub fn initial_waveform_sd(samples: &[f64]) -> f64 {
    let n = samples.len();
    let ss: f64 = samples
        .windows(3)
        .map(|w| (w[0] - 2.0 * w[1] + w[2]).powi(2) / 6.0)
        .sum();
    let sd = (ss / (n.saturating_sub(2)).max(1) as f64).sqrt();
    sd.max(INITIAL_SD_FRACTION * range(samples))
        .max(waveform_sd_floor(samples))
}

/// The first guess of a waveform SD is at least this fraction of its range. On measured
/// beats the residuals are mostly the model's shape error, not the sensor's noise that
/// the second-difference estimator sees, and a first stage weighted as if the waveforms
/// were far more precise than they fit spends more evaluations (measured:
/// `docs/performance.md`, "Fit settings").
pub const INITIAL_SD_FRACTION: f64 = 0.02;

/// The waveform SDs at `x`, from the residuals of the pressure and the flow samples:
/// s_g² = SS_g / (m_g·(m − n)/m), m = 2N waveform rows, n free parameters (each group
/// gives up its share of the degrees of freedom), floored at [`waveform_sd_floor`].
/// `None` when the model at `x` cannot be simulated or `spec` is no likelihood.
pub fn noise_at(spec: &FitSpec, samples: usize, x: &[f64]) -> Option<NoiseLevels> {
    let CostFunction::Likelihood(levels) = spec.cost else {
        return None;
    };
    let sim = simulate(
        spec.circulation,
        &spec.params_at(x),
        &spec.simulation_options(samples),
    )
    .ok()?;
    let r = residuals(&spec.cost, &spec.scales, &spec.target, &sim);
    let (p, q) = (spec.target.p_ao.as_ref()?, spec.target.q_ao.as_ref()?);
    let n = samples;
    // The cost's waveform rows are (model − data)/s: back to the data's units.
    let ss_p: f64 = r[..n].iter().map(|v| (v * levels.pressure).powi(2)).sum();
    let ss_q: f64 = r[n..2 * n].iter().map(|v| (v * levels.flow).powi(2)).sum();
    let rows = 2 * n;
    let dof_share = rows.saturating_sub(spec.free.len()) as f64 / rows as f64;
    let sd = |ss: f64| (ss / (n as f64 * dof_share)).sqrt();
    Some(NoiseLevels {
        pressure: sd(ss_p).max(waveform_sd_floor(p)),
        flow: sd(ss_q).max(waveform_sd_floor(q)),
        ..levels
    })
}

/// A fit whose waveform SDs have settled: the likelihood it maximises and its optimum.
#[derive(Clone, Debug, PartialEq)]
pub struct Refined {
    /// The likelihood with the settled SDs.
    pub spec: FitSpec,
    /// Its optimum, refitted from the fit given.
    pub fit: StartFit,
    /// Refits run.
    pub iterations: usize,
    /// Whether the SDs changed by less than [`NOISE_TOLERANCE`] at the end.
    pub settled: bool,
}

/// Iterate "SDs from the residuals at the optimum → refit with them" from `fit` (an
/// optimum of the likelihood `spec`) until the waveform SDs settle; each refit starts
/// at the previous optimum and stops at [`COARSE_TOLERANCE`]. A failed refit keeps the
/// last good optimum.
pub fn refine_noise(
    spec: &FitSpec,
    samples: usize,
    fit: StartFit,
    trf: &TrfOptions,
    jacobian: JacobianMethod,
) -> Refined {
    let mut refined = Refined {
        spec: spec.clone(),
        fit,
        iterations: 0,
        settled: false,
    };
    // ln s of the iterates x₀, x₁ = G(x₀), x₂ = G(x₁) of the map G: "SDs → fit → SDs
    // from its residuals", which converges linearly (`docs/performance.md`, "Fit
    // settings"); Aitken's Δ² extrapolates every third (Steffensen's method).
    let mut history: Vec<[f64; 2]> = Vec::with_capacity(3);
    let trf = &coarse(trf);
    while refined.iterations < MAX_NOISE_ITERATIONS {
        let CostFunction::Likelihood(current) = refined.spec.cost else {
            break;
        };
        let Some(next) = noise_at(&refined.spec, samples, &refined.fit.x) else {
            break;
        };
        if next.waveform_change(&current) < NOISE_TOLERANCE {
            refined.settled = true;
            break;
        }
        if history.is_empty() {
            history.push(log_sds(&current));
        }
        history.push(log_sds(&next));
        let proposal = if history.len() == 3 {
            let x = aitken(&history);
            history.clear();
            history.push(x);
            NoiseLevels {
                pressure: x[0].exp(),
                flow: x[1].exp(),
                ..next
            }
        } else {
            next
        };
        let mut candidate = refined.spec.clone();
        candidate.cost = CostFunction::Likelihood(proposal);
        let (refit, _) = fit_from(&candidate, samples, &refined.fit.x, trf, jacobian, 0);
        refined.iterations += 1;
        if !refit.cost.is_finite() {
            break;
        }
        refined.spec = candidate;
        refined.fit = StartFit {
            stage: refined.fit.stage,
            start: refined.fit.start.clone(),
            ..refit
        };
    }
    refined
}

fn log_sds(levels: &NoiseLevels) -> [f64; 2] {
    [levels.pressure.ln(), levels.flow.ln()]
}

/// Aitken's Δ² limit of x₀, x₁, x₂ per component, where the steps shrink by a steady
/// ratio below 0.95; else x₂.
fn aitken(x: &[[f64; 2]]) -> [f64; 2] {
    std::array::from_fn(|i| {
        let (d1, d2) = (x[1][i] - x[0][i], x[2][i] - x[1][i]);
        let ratio = d2 / d1;
        if d1 != 0.0 && ratio > 0.0 && ratio < 0.95 {
            x[2][i] + d2 * ratio / (1.0 - ratio)
        } else {
            x[2][i]
        }
    })
}

/// The residual groups of a likelihood for `circulation`, with their SDs: what a report
/// shows of the noise model.
pub fn groups(levels: &NoiseLevels, circulation: Circulation) -> Vec<(&'static str, f64, bool)> {
    let mut g = vec![
        ("pressure", levels.pressure, false),
        ("flow", levels.flow, false),
        ("sbp", levels.sbp, true),
        ("dbp", levels.dbp, true),
        ("sv", levels.sv, true),
    ];
    if circulation == Circulation::Closed {
        g.push(("mvp", levels.mvp.sd, true));
    }
    g
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A straight line has no second differences: white noise added to it is recovered.
    #[test]
    fn the_second_difference_estimator_sees_through_a_smooth_signal() {
        use rand::SeedableRng;
        use rand_distr::{Distribution, Normal};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let normal = Normal::new(0.0, 0.5).unwrap();
        let y: Vec<f64> = (0..4000)
            .map(|i| 80.0 + 0.001 * i as f64 + normal.sample(&mut rng))
            .collect();
        let sd = initial_waveform_sd(&y);
        assert!((sd - 0.5).abs() < 0.02, "{sd}");
        // Noiseless data start at 2 % of their range.
        let flat: Vec<f64> = (0..100).map(|i| i as f64).collect();
        approx::assert_relative_eq!(initial_waveform_sd(&flat), 1.98, max_relative = 1e-12);
    }
}
