//! Multi-start estimation: many bounded TRF fits from seeded starting points, a rule for
//! which fits to keep, and as the estimate their average (the thesis) or the best of
//! them (a likelihood's optimum; [`EstimatePoint`]) (docs/model.md, "Estimation").
//!
//! * Paper 2 (the default for measurements; paper 2, section 2.4): 30 starts uniform in
//!   the bounds → the start whose fit had the lowest cost → 20 starts uniform within
//!   ±10 % of that start (clipped to the bounds) → keep those of the 20 whose cost is at
//!   most their mean → the estimate is the mean of the kept fits. Between the stages a
//!   [`Refine`] step may change the specification the second stage runs on (the visit's
//!   likelihood settles its noise SDs there).
//! * Paper 1 (paper 1, section 2.4, eq. 13): starts θ_ref·(1 + δ), δ ~ N(0, 0.3²),
//!   clipped into the bounds → keep fits with cost < 1.25 × the best → mean.
//!
//! Starts are drawn from a `ChaCha8Rng` seeded by the caller before any fit runs, so a
//! seed reproduces the estimate whatever the number of threads; the fits of one stage
//! run in parallel on the rayon pool.

use super::problem::{FitProblem, FitSpec, JacobianMethod, SpecError};
use super::trf::{FiniteDifference, StepRule, Termination, TrfOptions, XScale, least_squares};
use super::visit::Objective;
use crate::model::{ParamName, Params};
use crate::progress::Progress;
use nalgebra::DVector;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// How starting points are drawn and fits kept.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "scheme")]
pub enum StartScheme {
    /// Paper 2's two-stage uniform heuristic.
    Paper2 {
        /// Starts of the first, uniform stage (30).
        first: usize,
        /// Starts of the second stage around the best first start (20).
        second: usize,
        /// Half-width of the second stage's box, relative (0.1).
        spread: f64,
    },
    /// Paper 1's normal perturbations of reference values.
    Paper1 {
        /// Number of starts.
        starts: usize,
        /// Standard deviation of the relative perturbation δ (0.3).
        sd: f64,
        /// Reference values θ_ref (paper 1 Table B.6 "sampling value").
        reference: Params,
        /// Keep fits with cost < `keep_ratio` × the best cost (1.25).
        keep_ratio: f64,
    },
}

impl StartScheme {
    /// Number of fits the scheme runs.
    pub fn fits(&self) -> usize {
        match self {
            StartScheme::Paper2 { first, second, .. } => first + second,
            StartScheme::Paper1 { starts, .. } => *starts,
        }
    }

    /// Paper 2's published heuristic: 30 + 20 starts, ±10 %.
    pub const PAPER2: StartScheme = StartScheme::Paper2 {
        first: 30,
        second: 20,
        spread: 0.1,
    };

    /// Paper 1's scheme with `starts` starts around `reference`.
    pub fn paper1(starts: usize, reference: Params) -> StartScheme {
        StartScheme::Paper1 {
            starts,
            sd: 0.3,
            reference,
            keep_ratio: 1.25,
        }
    }
}

/// Settings of one estimation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EstimationOptions {
    /// Start scheme.
    pub scheme: StartScheme,
    /// Seed of the start generator.
    pub seed: u64,
    /// Settings of each TRF fit.
    pub trf: TrfOptions,
    /// Exact or finite-difference Jacobians.
    pub jacobian: JacobianMethod,
    /// What a visit's fit maximises ([`super::visit::fit_visit`]).
    #[serde(default)]
    pub objective: Objective,
}

impl Default for EstimationOptions {
    fn default() -> Self {
        EstimationOptions {
            scheme: StartScheme::PAPER2,
            seed: 112233,
            trf: default_fit_options(),
            jacobian: JacobianMethod::Exact,
            objective: Objective::default(),
        }
    }
}

/// TRF settings for model fits: tolerances 1e-10; variables scaled by the Jacobian's
/// column norms (SciPy's `x_scale='jac'`); 2-point differences, where used, with
/// relative step 1e-3 as in the thesis (with SciPy ≥ 1.8's rule h = 1e-3·|x|).
///
/// The thesis ran SciPy's default x_scale = 1, a spherical trust region over parameters
/// from Z_ao ~ 0.03 to V_tot ~ 1000 mL; on measured beats that left the closed-loop
/// fits crawling along the C_sv–V_tot valley until the evaluation budget ran out
/// (measured: `docs/performance.md`, "Fit settings").
///
/// The evaluation budget is 1500, about twice SciPy's 100·n for the seven closed-loop
/// parameters: a uniform start with a small C_sv must cross the whole flat C_sv–V_tot
/// valley (measured: `docs/performance.md`, "Fit settings").
pub fn default_fit_options() -> TrfOptions {
    TrfOptions {
        ftol: 1e-10,
        xtol: 1e-10,
        gtol: 1e-10,
        max_nfev: Some(1500),
        x_scale: Some(XScale::Jac),
        finite_difference: FiniteDifference {
            diff_step: Some(1e-3),
            rule: StepRule::Relative,
        },
    }
}

/// The thesis' TRF settings (paper 1 appendix B): xtol = ftol = gtol = 2.3e-16,
/// diff_step = 1e-3 with SciPy ≤ 1.7's step rule.
pub fn thesis_fit_options() -> TrfOptions {
    TrfOptions {
        ftol: 2.3e-16,
        xtol: 2.3e-16,
        gtol: 2.3e-16,
        max_nfev: None,
        x_scale: None,
        finite_difference: FiniteDifference {
            diff_step: Some(1e-3),
            rule: StepRule::RelativeMaxOne,
        },
    }
}

/// One fit from one start.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StartFit {
    /// 1 or 2 for paper 2's stages; 1 for paper 1.
    pub stage: u8,
    /// Starting point, in the order of the free parameters.
    pub start: Vec<f64>,
    /// Fitted point (the start when the fit failed).
    pub x: Vec<f64>,
    /// ½‖r‖² at `x` (infinite when the fit failed; null in JSON).
    #[serde(
        serialize_with = "finite_or_null",
        deserialize_with = "null_as_infinity"
    )]
    pub cost: f64,
    /// First-order optimality at `x` (NaN when the fit failed; null in JSON).
    #[serde(serialize_with = "finite_or_null", deserialize_with = "null_as_nan")]
    pub optimality: f64,
    /// Residual evaluations by the solver.
    pub nfev: usize,
    /// Jacobian evaluations.
    pub njev: usize,
    /// Why the solver stopped; `None` when it could not run.
    pub termination: Option<Termination>,
    /// Why the fit failed, if it did.
    pub error: Option<String>,
}

/// JSON has no infinities or NaN: a non-finite value is written as null …
fn finite_or_null<S: serde::Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
    if v.is_finite() {
        s.serialize_f64(*v)
    } else {
        s.serialize_none()
    }
}

/// … and read back as infinity (a cost) …
fn null_as_infinity<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::INFINITY))
}

/// … or as NaN (an optimality).
fn null_as_nan<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// Spread of one parameter over the kept fits.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Spread {
    /// The parameter.
    pub name: ParamName,
    /// Mean of the kept fits (the estimate).
    pub mean: f64,
    /// The median.
    pub median: f64,
    /// 25th percentile.
    pub q25: f64,
    /// 75th percentile.
    pub q75: f64,
    /// (q75 − q25)/median, the single-day IQR of paper 2.
    pub iqr_over_median: f64,
}

/// Outcome of a multi-start estimation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Estimate {
    /// The estimate: the fixed values with the free ones replaced by the kept mean or
    /// the best kept fit (`point`).
    pub params: Params,
    /// Which point `params` is.
    #[serde(default)]
    pub point: EstimatePoint,
    /// Free parameters, in vector order.
    pub free: Vec<ParamName>,
    /// Every start and its fit.
    pub fits: Vec<StartFit>,
    /// Indices into `fits` of the kept ones.
    pub kept: Vec<usize>,
    /// Per free parameter, the spread over the kept fits.
    pub spread: Vec<Spread>,
    /// Simulations run, finite-difference ones included.
    pub simulations: usize,
}

impl Estimate {
    /// The kept fit of lowest cost.
    pub fn best_kept(&self) -> Option<usize> {
        self.kept
            .iter()
            .copied()
            .filter(|&i| self.fits[i].cost.is_finite())
            .min_by(|&a, &b| self.fits[a].cost.total_cmp(&self.fits[b].cost))
    }
}

/// Why an estimation produced nothing.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum EstimateError {
    /// The specification is unusable.
    #[error(transparent)]
    Spec(#[from] SpecError),
    /// No start led to a fit.
    #[error("every fit failed; first error: {0}")]
    AllFailed(String),
    /// A scheme with no starts.
    #[error("the start scheme has no starts")]
    NoStarts,
    /// The caller stopped the estimation.
    #[error("the estimation was cancelled")]
    Cancelled,
}

/// Fit `spec` from one starting point (in the order of `spec.free`).
pub fn fit_from(
    spec: &FitSpec,
    samples: usize,
    start: &[f64],
    trf: &TrfOptions,
    jacobian: JacobianMethod,
    stage: u8,
) -> (StartFit, usize) {
    let problem = FitProblem::new(spec, samples, jacobian);
    let (lb, ub) = spec.bounds();
    let x0 = DVector::from_column_slice(start);
    let fit = match least_squares(&problem, &x0, (&lb, &ub), trf) {
        Ok(res) => StartFit {
            stage,
            start: start.to_vec(),
            x: res.x.as_slice().to_vec(),
            cost: res.cost,
            optimality: res.optimality,
            nfev: res.nfev,
            njev: res.njev,
            termination: Some(res.termination),
            error: None,
        },
        Err(e) => StartFit {
            stage,
            start: start.to_vec(),
            x: start.to_vec(),
            cost: f64::INFINITY,
            optimality: f64::NAN,
            nfev: 0,
            njev: 0,
            termination: None,
            error: Some(e.to_string()),
        },
    };
    (fit, problem.evaluations())
}

/// Which point of a multi-start estimation is reported.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EstimatePoint {
    /// The mean of the kept fits (paper 2, section 2.4): reproduces the thesis.
    #[default]
    Mean,
    /// The kept fit of lowest cost: the optimum itself, where the cost is a likelihood.
    Best,
}

/// A step between the stages of paper 2's heuristic: from the first stage's best fit,
/// the specification the second stage (and the kept fits) use. The visit's likelihood
/// settles its waveform SDs here ([`super::likelihood::refine_noise`]).
pub type Refine<'a> = &'a (dyn Fn(&FitSpec, &StartFit) -> FitSpec + Sync);

/// Run the multi-start estimation of `spec`, one tick of `progress` per fit (from the
/// worker threads); once it is cancelled the remaining fits are skipped and the
/// estimation ends with [`EstimateError::Cancelled`].
pub fn estimate(
    spec: &FitSpec,
    opts: &EstimationOptions,
    progress: &Progress,
) -> Result<Estimate, EstimateError> {
    estimate_staged(spec, opts, progress, EstimatePoint::Mean, None).map(|(e, _)| e)
}

/// The fits of one stage, run in parallel, counting into a shared progress.
struct Runner<'a> {
    samples: usize,
    opts: &'a EstimationOptions,
    progress: &'a Progress<'a>,
}

impl Runner<'_> {
    /// Fit `spec` from each of `starts` (fits of `stage`); the simulations they ran.
    fn run(
        &self,
        spec: &FitSpec,
        starts: &[Vec<f64>],
        stage: u8,
    ) -> Result<(Vec<StartFit>, usize), EstimateError> {
        let out: Vec<Option<(StartFit, usize)>> = starts
            .par_iter()
            .map(|s| {
                if self.progress.cancelled() {
                    return None;
                }
                let fit = fit_from(
                    spec,
                    self.samples,
                    s,
                    &self.opts.trf,
                    self.opts.jacobian,
                    stage,
                );
                self.progress.tick();
                Some(fit)
            })
            .collect();
        if self.progress.cancelled() {
            return Err(EstimateError::Cancelled);
        }
        let simulations = out.iter().flatten().map(|(_, n)| n).sum();
        Ok((
            out.into_iter().flatten().map(|(f, _)| f).collect(),
            simulations,
        ))
    }
}

/// The fits of every stage, the indices of those kept, the simulations they ran, and
/// the specification the kept fits minimised.
type Staged = (Vec<StartFit>, Vec<usize>, usize, FitSpec);

impl Runner<'_> {
    /// Paper 2's two stages: `first` uniform starts in the box, then `second` uniform
    /// starts within the relative `spread` of the best first-stage fit's start, on the
    /// specification `refine` makes of that fit; kept are the second-stage fits at most
    /// their mean cost.
    fn paper2(
        &self,
        spec: &FitSpec,
        rng: &mut ChaCha8Rng,
        (first, second, spread): (usize, usize, f64),
        refine: Option<Refine>,
    ) -> Result<Staged, EstimateError> {
        if first == 0 || second == 0 {
            return Err(EstimateError::NoStarts);
        }
        let bounds = box_of(spec);
        let starts: Vec<Vec<f64>> = (0..first).map(|_| uniform(rng, &bounds)).collect();
        let (mut fits, mut simulations) = self.run(spec, &starts, 1)?;
        let best = &fits[best_index(&fits)?];
        let refined = refine.map_or_else(|| spec.clone(), |f| f(spec, best));
        let boxed: Vec<(f64, f64)> = best
            .start
            .iter()
            .zip(&bounds)
            .map(|(c, (lo, hi))| ((c * (1.0 - spread)).max(*lo), (c * (1.0 + spread)).min(*hi)))
            .collect();
        let starts: Vec<Vec<f64>> = (0..second).map(|_| uniform(rng, &boxed)).collect();
        let (second_fits, n) = self.run(&refined, &starts, 2)?;
        simulations += n;
        let offset = fits.len();
        fits.extend(second_fits);
        let kept = kept_below_mean_cost(&fits, offset)?;
        Ok((fits, kept, simulations, refined))
    }

    /// Paper 1's one stage: `starts` starts scattered around `reference` by a relative
    /// normal of SD `sd`; kept are the fits of cost below `keep_ratio` times the best,
    /// refitted from where they ended on the specification `refine` makes of the best.
    fn paper1(
        &self,
        spec: &FitSpec,
        rng: &mut ChaCha8Rng,
        (starts, sd, reference, keep_ratio): (usize, f64, &Params, f64),
        refine: Option<Refine>,
    ) -> Result<Staged, EstimateError> {
        if starts == 0 {
            return Err(EstimateError::NoStarts);
        }
        let bounds = box_of(spec);
        let normal = Normal::new(0.0, sd).expect("finite standard deviation");
        let centre = spec.vector_of(reference);
        let starts: Vec<Vec<f64>> = (0..starts)
            .map(|_| {
                centre
                    .iter()
                    .zip(&bounds)
                    .map(|(c, (lo, hi))| (c * (1.0 + normal.sample(rng))).clamp(*lo, *hi))
                    .collect()
            })
            .collect();
        let (mut fits, mut simulations) = self.run(spec, &starts, 1)?;
        let best = fits[best_index(&fits)?].cost;
        let kept: Vec<usize> = (0..fits.len())
            .filter(|&i| fits[i].cost < keep_ratio * best || fits[i].cost == best)
            .collect();
        let refined = match refine {
            Some(f) => {
                let refined = f(spec, &fits[best_index(&fits)?]);
                let from: Vec<Vec<f64>> = kept.iter().map(|&i| fits[i].x.clone()).collect();
                let (refits, n) = self.run(&refined, &from, 1)?;
                simulations += n;
                for (&i, refit) in kept.iter().zip(refits) {
                    fits[i] = StartFit {
                        start: fits[i].start.clone(),
                        ..refit
                    };
                }
                refined
            }
            None => spec.clone(),
        };
        Ok((fits, kept, simulations, refined))
    }
}

/// The box of each free parameter of `spec`, (lower, upper) in its unit.
fn box_of(spec: &FitSpec) -> Vec<(f64, f64)> {
    spec.free.iter().map(|b| (b.lower, b.upper)).collect()
}

/// The multi-start estimation of `spec` reporting `point`, with `refine` (if any)
/// applied to the first stage's best fit: paper 2's second stage then runs on the
/// refined specification, and paper 1's kept fits are refitted on it from where they
/// ended. Returns the estimate and the specification its kept fits minimised.
pub fn estimate_staged(
    spec: &FitSpec,
    opts: &EstimationOptions,
    progress: &Progress,
    point: EstimatePoint,
    refine: Option<Refine>,
) -> Result<(Estimate, FitSpec), EstimateError> {
    let samples = spec.check()?;
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    let runner = Runner {
        samples,
        opts,
        progress,
    };
    let (fits, kept, simulations, last) = match &opts.scheme {
        StartScheme::Paper2 {
            first,
            second,
            spread,
        } => runner.paper2(spec, &mut rng, (*first, *second, *spread), refine)?,
        StartScheme::Paper1 {
            starts,
            sd,
            reference,
            keep_ratio,
        } => runner.paper1(
            spec,
            &mut rng,
            (*starts, *sd, reference, *keep_ratio),
            refine,
        )?,
    };
    let spread = spreads(spec, &fits, &kept);
    let x: Vec<f64> = match point {
        EstimatePoint::Mean => spread.iter().map(|s| s.mean).collect(),
        EstimatePoint::Best => Vec::new(),
    };
    let mut estimate = Estimate {
        params: spec.params_at(&x),
        point,
        free: spec.free.iter().map(|b| b.name).collect(),
        fits,
        kept,
        spread,
        simulations,
    };
    if point == EstimatePoint::Best {
        let best = estimate
            .best_kept()
            .ok_or_else(|| all_failed(&estimate.fits))?;
        estimate.params = spec.params_at(&estimate.fits[best].x);
    }
    Ok((estimate, last))
}

/// Paper 2's rule: of the fits from `offset` on (the second stage), those whose cost is
/// at most their mean.
fn kept_below_mean_cost(fits: &[StartFit], offset: usize) -> Result<Vec<usize>, EstimateError> {
    let stage: Vec<usize> = (offset..fits.len())
        .filter(|&i| fits[i].cost.is_finite())
        .collect();
    if stage.is_empty() {
        return Err(all_failed(&fits[offset..]));
    }
    let mean_cost = stage.iter().map(|&i| fits[i].cost).sum::<f64>() / stage.len() as f64;
    Ok(stage
        .into_iter()
        .filter(|&i| fits[i].cost <= mean_cost)
        .collect())
}

/// Per free parameter, the spread of the kept fits.
pub(super) fn spreads(spec: &FitSpec, fits: &[StartFit], kept: &[usize]) -> Vec<Spread> {
    spec.free
        .iter()
        .enumerate()
        .map(|(j, b)| {
            let mut values: Vec<f64> = kept.iter().map(|&i| fits[i].x[j]).collect();
            values.sort_by(f64::total_cmp);
            let mean = values.iter().sum::<f64>() / values.len() as f64;
            let median = quantile(&values, 0.5);
            let (q25, q75) = (quantile(&values, 0.25), quantile(&values, 0.75));
            Spread {
                name: b.name,
                mean,
                median,
                q25,
                q75,
                iqr_over_median: (q75 - q25) / median,
            }
        })
        .collect()
}

fn uniform(rng: &mut ChaCha8Rng, bounds: &[(f64, f64)]) -> Vec<f64> {
    bounds
        .iter()
        .map(|(lo, hi)| {
            if hi > lo {
                rng.random_range(*lo..*hi)
            } else {
                *lo
            }
        })
        .collect()
}

fn best_index(fits: &[StartFit]) -> Result<usize, EstimateError> {
    fits.iter()
        .enumerate()
        .filter(|(_, f)| f.cost.is_finite())
        .min_by(|a, b| a.1.cost.total_cmp(&b.1.cost))
        .map(|(i, _)| i)
        .ok_or_else(|| all_failed(fits))
}

fn all_failed(fits: &[StartFit]) -> EstimateError {
    EstimateError::AllFailed(
        fits.iter()
            .find_map(|f| f.error.clone())
            .unwrap_or_else(|| "no fit converged".into()),
    )
}

/// Quantile of sorted values with linear interpolation between order statistics
/// (NumPy's default, Hyndman & Fan type 7).
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    sorted[lo] + (pos - lo as f64) * (sorted[hi] - sorted[lo])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A start whose model cannot be simulated is stored with its error; JSON has no
    /// infinity, so its cost travels as null and comes back infinite.
    #[test]
    fn a_failed_fit_survives_a_json_round_trip() {
        let failed = StartFit {
            stage: 1,
            start: vec![1.0],
            x: vec![1.0],
            cost: f64::INFINITY,
            optimality: f64::NAN,
            nfev: 0,
            njev: 0,
            termination: None,
            error: Some("residuals are not finite at the initial point".into()),
        };
        let json = serde_json::to_string(&failed).unwrap();
        assert!(json.contains("\"cost\":null"), "{json}");
        let back: StartFit = serde_json::from_str(&json).unwrap();
        assert_eq!(back.cost, f64::INFINITY);
        assert!(back.optimality.is_nan());
        assert_eq!(back.error, failed.error);
    }
}
