//! The posterior of a visit (`docs/posterior.md`): the visit's likelihood
//! ([`crate::fit::likelihood`]) times a prior on the box ([`prior`]), sampled by NUTS in
//! unconstrained coordinates ([`chains`]), checked by rank-normalised split-R̂ and
//! bulk/tail ESS ([`diagnostics`]), and summarised per parameter: median, 95 %
//! equal-tailed credible interval, contraction and the label of how well the data
//! determine it.

pub mod chains;
pub mod density;
pub mod diagnostics;
pub mod path;
pub mod predictive;
pub mod prior;

use crate::fit::determination::{Determination, box_coordinate, determination, log_scale};
use crate::fit::estimate::quantile;
use crate::fit::problem::FitSpec;
use crate::fit::uncertainty::LocalUncertainty;
use crate::model::ParamName;
use crate::progress::Progress;
use chains::{ChainError, ChainRun, ChainSettings, ChainStart, run_chains};
use density::Unconstrained;
use diagnostics::{Diagnostics, diagnose};
use prior::{Coordinate, Prior};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// A run whose largest R̂ exceeds this has not converged (Vehtari et al. 2021).
pub const R_HAT_LIMIT: f64 = 1.01;

/// A run whose smallest bulk or tail ESS is below this is too short to report.
pub const ESS_MIN: f64 = 400.0;

/// Draws kept in the report's `draws`, at most (thinned evenly across each chain).
pub const KEPT_DRAWS: usize = 1000;

/// How a posterior is sampled.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PosteriorOptions {
    /// Chains, run in parallel.
    pub chains: usize,
    /// Warm-up iterations per chain.
    pub warmup: usize,
    /// Draws per chain after warm-up, at most.
    pub draws: usize,
    /// Stop as soon as the draws make a reliable run (looked at after 100 draws per
    /// chain, then every 50), rather than always making `draws`.
    pub stop_when_reliable: bool,
    /// Seed: the same seed gives the same draws on one machine.
    pub seed: u64,
    /// Largest NUTS tree depth.
    pub max_depth: u64,
    /// A prior per parameter; the others are uniform on their box (log-uniform where
    /// it spans a decade or more).
    pub priors: BTreeMap<ParamName, Prior>,
}

impl Default for PosteriorOptions {
    /// The open loop's: 4 chains of 100 warm-up iterations and at most 400 draws,
    /// stopping once reliable (a smallest ESS of about 1 000 on the example visit at 400
    /// draws, R̂ ≤ 1.005 over three seeds; 150 + 350 gave R̂ up to 1.0098, too near the
    /// limit of 1.01 for the same time).
    fn default() -> Self {
        PosteriorOptions {
            chains: 4,
            warmup: 100,
            draws: 400,
            stop_when_reliable: true,
            seed: 0,
            max_depth: 10,
            priors: BTreeMap::new(),
        }
    }
}

impl PosteriorOptions {
    /// The defaults for `circulation`: the closed loop's chains are a little longer
    /// (300 warm-up iterations, for the path's seven-dimensional mass matrix, and at
    /// most 500 draws).
    pub fn for_model(circulation: crate::model::Circulation) -> PosteriorOptions {
        match circulation {
            crate::model::Circulation::Open => PosteriorOptions::default(),
            crate::model::Circulation::Closed => PosteriorOptions {
                warmup: 300,
                draws: 500,
                ..PosteriorOptions::default()
            },
        }
    }
}

/// What a posterior says about one free parameter.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ParameterPosterior {
    /// The parameter.
    pub name: ParamName,
    /// Its prior (truncated to `bounds`).
    pub prior: Prior,
    /// Its box.
    pub bounds: [f64; 2],
    /// Whether the box (and the uniform prior) is read on a log scale.
    pub log_scale: bool,
    /// Posterior median.
    pub median: f64,
    /// Posterior mean.
    pub mean: f64,
    /// Posterior standard deviation.
    pub sd: f64,
    /// 95 % equal-tailed credible interval (2.5 % and 97.5 % quantiles), inside the box.
    pub ci95: [f64; 2],
    /// 1 − var_post/var_prior, in the box's coordinate (ln θ on a log scale): 0 where
    /// the data teach nothing, near 1 where they fix the value.
    pub contraction: f64,
    /// Convergence of the chains for this parameter; `None` where it cannot be judged
    /// (every draw one value, or chains stuck at different values: R̂ infinite).
    pub diagnostics: Option<Diagnostics>,
    /// How well the data determine it, read from the posterior (see
    /// [`posterior_determination`]).
    pub determination: Determination,
}

/// How the sampler ran, and whether its draws can be used.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SamplerReport {
    /// Which sampler.
    pub method: String,
    /// Chains, run in parallel.
    pub chains: usize,
    /// Warm-up iterations per chain (discarded).
    pub warmup: usize,
    /// Draws per chain made.
    pub draws: usize,
    /// Whether the chains stopped before the draws asked for, as soon as they made a
    /// reliable run.
    #[serde(default)]
    pub stopped_early: bool,
    /// Seed of the random streams: the same seed gives the same draws.
    pub seed: u64,
    /// Divergent transitions after warm-up, all chains.
    pub divergences: usize,
    /// Adapted step size of each chain, in the unconstrained coordinates.
    pub step_size: Vec<f64>,
    /// Mean tree depth over all draws.
    pub mean_tree_depth: f64,
    /// Largest tree depth allowed.
    pub max_tree_depth: u64,
    /// Draws whose trajectory reached it.
    pub max_depth_hits: usize,
    /// Density and gradient evaluations (one differentiated simulation each).
    pub gradients: u64,
    /// Largest R̂ over the parameters that can be judged (1 when none can).
    pub max_r_hat: f64,
    /// Smallest bulk ESS (of those judged; 0 when none is).
    pub min_ess_bulk: f64,
    /// Smallest tail ESS.
    pub min_ess_tail: f64,
    /// No divergence, every R̂ ≤ [`R_HAT_LIMIT`], every ESS ≥ [`ESS_MIN`]: the draws
    /// may be used for the label and for changes.
    pub reliable: bool,
    /// Why `reliable` is false, in words.
    pub problems: Vec<String>,
}

/// Thinned posterior draws, for a platform to propagate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PosteriorDraws {
    /// The seed that made them.
    pub seed: u64,
    /// Every `thin`-th draw of each chain is kept.
    pub thin: usize,
    /// The parameters, in the order of each draw's values.
    pub names: Vec<ParamName>,
    /// The chain of each kept draw.
    pub chain: Vec<usize>,
    /// The kept draws.
    pub values: Vec<Vec<f64>>,
}

/// The posterior of a visit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Posterior {
    /// Per free parameter.
    pub parameters: Vec<ParameterPosterior>,
    /// How the sampler ran.
    pub sampler: SamplerReport,
    /// The draws, thinned to at most [`KEPT_DRAWS`].
    pub draws: PosteriorDraws,
    /// The waveforms simulated at the draws, against the measured ones (absent from
    /// posteriors stored before the bands were computed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub predictive: Option<predictive::PredictiveBands>,
}

impl Posterior {
    /// The posterior of one parameter.
    pub fn parameter(&self, name: ParamName) -> Option<&ParameterPosterior> {
        self.parameters.iter().find(|p| p.name == name)
    }
}

/// Why no posterior.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum PosteriorError {
    /// A stated prior cannot be used.
    #[error("prior of `{name}`: {reason}")]
    Prior {
        /// The parameter.
        name: ParamName,
        /// What is wrong.
        reason: String,
    },
    /// Settings that cannot sample.
    #[error("{field}: {reason}")]
    Options {
        /// The setting.
        field: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// The chains stopped.
    #[error(transparent)]
    Chains(#[from] ChainError),
    /// The visit's likelihood could not be rebuilt.
    #[error(transparent)]
    Visit(#[from] crate::fit::visit::VisitError),
}

/// The most chains, warm-up iterations and draws per chain one run may ask for.
pub const MAX_CHAINS: usize = 8;
/// See [`MAX_CHAINS`].
pub const MAX_ITERATIONS: usize = 5000;

impl PosteriorOptions {
    /// Check the options against the free parameters `free` of the fit.
    pub fn check(&self, free: &[crate::fit::Bound]) -> Result<(), PosteriorError> {
        let range = |field: &'static str, value: usize, lo: usize, hi: usize| {
            if (lo..=hi).contains(&value) {
                Ok(())
            } else {
                Err(PosteriorError::Options {
                    field,
                    reason: format!("must be {lo} to {hi}"),
                })
            }
        };
        range("chains", self.chains, 2, MAX_CHAINS)?;
        range("warmup", self.warmup, 10, MAX_ITERATIONS)?;
        range("draws", self.draws, 4, MAX_ITERATIONS)?;
        range("max_depth", self.max_depth as usize, 1, 15)?;
        for (name, prior) in &self.priors {
            let Some(b) = free.iter().find(|b| b.name == *name) else {
                return Err(PosteriorError::Prior {
                    name: *name,
                    reason: "not a free parameter of this fit".into(),
                });
            };
            if let Prior::Normal { mean, sd } = prior {
                if !(mean.is_finite() && sd.is_finite() && *sd > 0.0) {
                    return Err(PosteriorError::Prior {
                        name: *name,
                        reason: "a normal prior needs a finite mean and an SD > 0".into(),
                    });
                }
                // More than 10 SDs outside the box the truncated prior has no mass
                // that a double can hold.
                if *mean < b.lower - 10.0 * sd || *mean > b.upper + 10.0 * sd {
                    return Err(PosteriorError::Prior {
                        name: *name,
                        reason: format!(
                            "N({mean}, {sd}²) has no mass in the box [{}, {}]",
                            b.lower, b.upper
                        ),
                    });
                }
            }
        }
        Ok(())
    }

    /// Check the options against the free parameters of `spec`; the prior of each.
    pub fn priors_for(&self, spec: &FitSpec) -> Result<Vec<Prior>, PosteriorError> {
        self.check(&spec.free)?;
        Ok(spec
            .free
            .iter()
            .map(|b| self.priors.get(&b.name).copied().unwrap_or_default())
            .collect())
    }

    /// Sampler iterations of a run at most, all chains, warm-up included.
    pub fn iterations(&self) -> usize {
        self.chains * (self.warmup + self.draws)
    }
}

/// The label a posterior gives a parameter of coordinate `c`: the rule of
/// [`determination`] applied to the credible interval (a side counts as the bound where
/// its quantile lies within 1 % of the box from it, i.e. the posterior piles up
/// against the box), and no better than the contraction allows: below 0.8 (about
/// what a 95 % interval over half of a uniform box leaves) not determined, below 0.95
/// (a quarter of the box) at most weakly determined.
pub fn posterior_determination(c: &Coordinate, ci95: [f64; 2], contraction: f64) -> Determination {
    let b = &c.bound;
    let span = box_coordinate(b, b.upper) - box_coordinate(b, b.lower);
    let near =
        |v: f64, bound: f64| (box_coordinate(b, v) - box_coordinate(b, bound)).abs() < 0.01 * span;
    let by_interval = determination(
        b,
        None,
        true,
        Some(ci95),
        [near(ci95[0], b.lower), near(ci95[1], b.upper)],
    );
    let by_contraction = if contraction < 0.8 {
        Determination::NotDetermined
    } else if contraction < 0.95 {
        Determination::WeaklyDetermined
    } else {
        Determination::Determined
    };
    by_interval.min(by_contraction)
}

/// Where each chain starts, in u: the centre moved by N(0, spread²) with spread twice
/// the local standard error in z (overdispersed), at most 1, 0.5 where the local
/// analysis has none, and 1 for the coordinates whitened about a profile path (all
/// but `path`'s parameter, when there is one).
fn start_spread(
    coordinates: &[Coordinate],
    centre: &[f64],
    local: Option<&LocalUncertainty>,
    path: Option<usize>,
) -> Vec<f64> {
    coordinates
        .iter()
        .zip(centre)
        .enumerate()
        .map(|(j, (c, theta))| {
            if path.is_some_and(|p| p != j) {
                // Whitened by the conditional covariance: N(0, 1) is its own scale.
                return 1.0;
            }
            let se = local
                .and_then(|l| l.parameter(c.bound.name))
                .and_then(|p| p.se)
                .filter(|s| s.is_finite() && *s > 0.0);
            let slope = c.at(c.z_of(*theta)).dtheta_dz;
            match se {
                Some(se) if slope > 0.0 => (2.0 * se / slope).min(1.0),
                _ => 0.5,
            }
        })
        .collect()
}

/// The mean acceptance probability NUTS adapts its step size to: Stan's 0.8 for the
/// open loop; 0.9 for the closed loop, whose path coordinates still bend a little
/// between grid nodes (at 0.8 about one trajectory in 4 000 diverged).
fn target_accept(circulation: crate::model::Circulation) -> f64 {
    match circulation {
        crate::model::Circulation::Open => 0.8,
        crate::model::Circulation::Closed => 0.9,
    }
}

/// Sample the posterior of the likelihood `spec` (`samples` waveform samples) from
/// `centre` (θ at its optimum), with the local analysis `local` to scale the starts;
/// `progress` is told the iterations done, and its cancellation stops the run.
pub fn sample_posterior(
    spec: &FitSpec,
    samples: usize,
    centre: &[f64],
    local: Option<&LocalUncertainty>,
    options: &PosteriorOptions,
    progress: &Progress,
) -> Result<Posterior, PosteriorError> {
    let priors = options.priors_for(spec)?;
    let coordinates: Vec<Coordinate> = spec
        .free
        .iter()
        .zip(&priors)
        .map(|(b, p)| Coordinate::new(*b, *p))
        .collect();
    let map = Unconstrained::new(spec, samples, &priors, centre);
    let spread = start_spread(&coordinates, centre, local, map.path_parameter());
    let settings = ChainSettings {
        chains: options.chains,
        warmup: options.warmup,
        draws: options.draws,
        seed: options.seed,
        max_depth: options.max_depth,
        target_accept: target_accept(spec.circulation),
    };
    let from = ChainStart {
        spec,
        samples,
        map: &map,
        start: centre,
        spread: &spread,
    };
    let reliable = |runs: &[ChainRun]| summarise(&coordinates, runs, options).sampler.reliable;
    let enough: Option<chains::Enough> = options.stop_when_reliable.then_some(&reliable);
    let runs = run_chains(&from, settings, progress, enough)?;
    let mut posterior = summarise(&coordinates, &runs, options);
    posterior.predictive = predictive::predictive_bands(spec, samples, &posterior.draws.values);
    Ok(posterior)
}

/// A fitted visit, as much of it as its posterior needs.
#[derive(Clone, Copy, Debug)]
pub struct FittedVisit<'a> {
    /// The measurement.
    pub measurement: &'a crate::fit::Measurement,
    /// The model it was fitted with.
    pub circulation: crate::model::Circulation,
    /// Its likelihood's noise SDs as settled (`None`: settled again from `centre`).
    pub noise: Option<crate::fit::likelihood::NoiseLevels>,
    /// The optimum its uncertainty reports.
    pub centre: &'a crate::model::Params,
    /// That uncertainty.
    pub local: Option<&'a LocalUncertainty>,
}

/// The posterior of `visit`, fitted with `fit_options`.
pub fn visit_posterior(
    visit: &FittedVisit,
    fit_options: &crate::fit::estimate::EstimationOptions,
    options: &PosteriorOptions,
    progress: &Progress,
) -> Result<Posterior, PosteriorError> {
    let (spec, x) = crate::fit::visit::fitted_likelihood(
        visit.measurement,
        visit.circulation,
        visit.noise,
        visit.centre,
        fit_options,
    )?;
    let samples = visit.measurement.pressure.len();
    sample_posterior(&spec, samples, &x, visit.local, options, progress)
}

/// The report of finished chains.
fn summarise(
    coordinates: &[Coordinate],
    runs: &[ChainRun],
    options: &PosteriorOptions,
) -> Posterior {
    let parameters: Vec<ParameterPosterior> = coordinates
        .iter()
        .enumerate()
        .map(|(j, c)| {
            let chains: Vec<Vec<f64>> = runs
                .iter()
                .map(|r| r.draws.iter().map(|d| d[j]).collect())
                .collect();
            parameter_posterior(c, &chains)
        })
        .collect();
    let sampler = sampler_report(&parameters, runs, options);
    let draws = kept_draws(coordinates, runs, options.seed);
    Posterior {
        parameters,
        sampler,
        draws,
        predictive: None,
    }
}

/// The sampler's diagnostics over all parameters and chains, and the verdict: a run
/// with an unjudgeable chain, a divergence, R̂ above [`R_HAT_LIMIT`] or an ESS below
/// [`ESS_MIN`] says so and is not reliable.
fn sampler_report(
    parameters: &[ParameterPosterior],
    runs: &[ChainRun],
    options: &PosteriorOptions,
) -> SamplerReport {
    let divergences = runs.iter().map(|r| r.divergences).sum();
    let judged: Vec<&Diagnostics> = parameters
        .iter()
        .filter_map(|p| p.diagnostics.as_ref())
        .collect();
    let max_r_hat = judged.iter().map(|d| d.r_hat).fold(1.0, f64::max);
    let smallest = |ess: fn(&Diagnostics) -> f64| {
        if judged.is_empty() {
            0.0
        } else {
            judged.iter().map(|d| ess(d)).fold(f64::INFINITY, f64::min)
        }
    };
    let min_ess_bulk = smallest(|d| d.ess_bulk);
    let min_ess_tail = smallest(|d| d.ess_tail);
    let mut problems: Vec<String> = parameters
        .iter()
        .filter(|p| p.diagnostics.is_none())
        .map(|p| {
            format!(
                "the chains of {} cannot be judged: constant, or stuck apart",
                p.name
            )
        })
        .collect();
    if divergences > 0 {
        problems.push(format!("{divergences} divergent transitions after warm-up"));
    }
    if max_r_hat > R_HAT_LIMIT {
        problems.push(format!("largest R̂ {max_r_hat:.4} exceeds {R_HAT_LIMIT}"));
    }
    if min_ess_bulk < ESS_MIN || min_ess_tail < ESS_MIN {
        problems.push(format!(
            "smallest ESS (bulk {min_ess_bulk:.0}, tail {min_ess_tail:.0}) is below {ESS_MIN}"
        ));
    }
    let draws_total = runs
        .iter()
        .map(|r| r.draws.len() as f64)
        .sum::<f64>()
        .max(1.0);
    SamplerReport {
        method: "NUTS (nuts-rs), low-rank-plus-diagonal mass matrix".into(),
        chains: runs.len(),
        warmup: options.warmup,
        draws: runs.iter().map(|r| r.draws.len()).max().unwrap_or(0),
        stopped_early: runs.iter().any(|r| r.draws.len() < options.draws),
        seed: options.seed,
        divergences,
        step_size: runs.iter().map(|r| r.step_size).collect(),
        mean_tree_depth: runs
            .iter()
            .map(|r| r.mean_tree_depth * r.draws.len() as f64)
            .sum::<f64>()
            / draws_total,
        max_tree_depth: options.max_depth,
        max_depth_hits: runs.iter().map(|r| r.max_depth_hits).sum(),
        gradients: runs.iter().map(|r| r.gradients).sum(),
        max_r_hat,
        min_ess_bulk,
        min_ess_tail,
        reliable: problems.is_empty(),
        problems,
    }
}

/// The draws a report keeps: every chain thinned evenly to about [`KEPT_DRAWS`] in all,
/// with the chain of each and the run's seed.
fn kept_draws(coordinates: &[Coordinate], runs: &[ChainRun], seed: u64) -> PosteriorDraws {
    let total_draws: usize = runs.iter().map(|r| r.draws.len()).sum();
    let thin = total_draws.div_ceil(KEPT_DRAWS).max(1);
    let (mut chain, mut values) = (Vec::new(), Vec::new());
    for (k, r) in runs.iter().enumerate() {
        for d in r.draws.iter().step_by(thin) {
            chain.push(k);
            values.push(d.clone());
        }
    }
    PosteriorDraws {
        seed,
        thin,
        names: coordinates.iter().map(|c| c.bound.name).collect(),
        chain,
        values,
    }
}

/// The summary of one parameter's chains.
fn parameter_posterior(c: &Coordinate, chains: &[Vec<f64>]) -> ParameterPosterior {
    let mut pooled: Vec<f64> = chains.iter().flatten().copied().collect();
    pooled.sort_by(f64::total_cmp);
    let n = pooled.len() as f64;
    let mean = pooled.iter().sum::<f64>() / n;
    let sd = (pooled.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
    let coordinate: Vec<f64> = pooled
        .iter()
        .map(|v| box_coordinate(&c.bound, *v))
        .collect();
    let cm = coordinate.iter().sum::<f64>() / n;
    let var_post = coordinate.iter().map(|v| (v - cm).powi(2)).sum::<f64>() / (n - 1.0);
    let contraction = 1.0 - var_post / c.prior_variance();
    let ci95 = [quantile(&pooled, 0.025), quantile(&pooled, 0.975)];
    let diagnostics = diagnose(chains).filter(|d| d.r_hat.is_finite());
    ParameterPosterior {
        name: c.bound.name,
        prior: c.prior,
        bounds: [c.bound.lower, c.bound.upper],
        log_scale: log_scale(&c.bound),
        median: quantile(&pooled, 0.5),
        mean,
        sd,
        ci95,
        contraction,
        diagnostics,
        determination: posterior_determination(c, ci95, contraction),
    }
}
