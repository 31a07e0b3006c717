//! The stepwise subset reduction method (SSRM, paper 1 sections 2.7–2.8): estimate the
//! n most sensitive parameters of the closed loop from synthetic data with the others
//! fixed, for n = 9 … 1, from N_s starts each, and report how far the estimates fall
//! from the truth.
//!
//! Each subset's N_s fits start from the reference values perturbed as paper 1's eq. 13
//! (θ_sampled = θ_ref·(1 + δ), δ ~ N(0, 0.3²), within Table B.6's bounds); of them, the
//! fits whose cost is below 125 % of the subset's lowest are kept, and per parameter
//! MAPE_i = mean |θ̂ − θ_true|/θ_true·100 % (eq. 14), the MPE (the same without the
//! modulus) and the standard deviation of the absolute percentage errors (eq. 15) are
//! computed over them. The ten scenarios I–X of paper 1 are available by name.

use crate::fit::estimate::{EstimateError, EstimationOptions, StartScheme, estimate, fit_from};
use crate::fit::setup::{paper1_bounds, paper1_reference};
use crate::fit::{CostFunction, FitSpec, Noise, Scales, Target, synthetic_target};
use crate::model::{Circulation, ParamName, Params};
use crate::progress::Progress;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Paper 1's ranking by TAS_T(P_ao) (Table 5), most sensitive first.
pub const PAPER1_RANKING: [ParamName; 9] = [
    ParamName::VTot,
    ParamName::EMax,
    ParamName::CAo,
    ParamName::RSys,
    ParamName::TPeak,
    ParamName::CSv,
    ParamName::EMin,
    ParamName::ZAo,
    ParamName::RMv,
];

/// Paper 1's scenarios.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Scenario {
    /// Clinical indices (eq. 9), no noise.
    I,
    /// Waveforms (eq. 10), no noise.
    II,
    /// Clinical indices with noise.
    III,
    /// Waveforms with noise.
    IV,
    /// Clinical indices with systolic and diastolic venous pressure (eq. 11), noise.
    V,
    /// Waveforms with the venous pressure waveform (eq. 12), noise.
    VI,
    /// Waveforms with noise, t_peak always fixed at its true value.
    VII,
    /// Waveforms with noise, C_sv always fixed at its true value.
    VIII,
    /// Waveforms, a new noise draw for each of the N_s fits, each from the reference.
    IX,
    /// Waveforms with noise, the parameters left out fixed 30 % above their truth.
    X,
}

impl std::str::FromStr for Scenario {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        use Scenario::*;
        Ok(match s.to_ascii_uppercase().as_str() {
            "I" => I,
            "II" => II,
            "III" => III,
            "IV" => IV,
            "V" => V,
            "VI" => VI,
            "VII" => VII,
            "VIII" => VIII,
            "IX" => IX,
            "X" => X,
            other => return Err(format!("unknown scenario `{other}`: expected I … X")),
        })
    }
}

/// What a scenario fixes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScenarioSpec {
    /// Cost function.
    pub cost: CostFunction,
    /// Relative noise on the data (0.05 = 5 %), 0 for none.
    pub noise: f64,
    /// Parameters never estimated.
    pub always_fixed: Vec<ParamName>,
    /// Parameters left out sit at truth × (1 + this).
    pub fixed_offset: f64,
    /// A new noise draw per fit, each fit from the reference values (scenario IX).
    pub noise_per_fit: bool,
}

impl Scenario {
    /// The scenario's set-up.
    pub fn spec(self) -> ScenarioSpec {
        use Scenario::*;
        let cost = match self {
            I | III => CostFunction::ClinicalIndices,
            V => CostFunction::ClinicalIndicesVenous,
            VI => CostFunction::WaveformsVenous,
            _ => CostFunction::Waveforms,
        };
        ScenarioSpec {
            cost,
            noise: if matches!(self, I | II) { 0.0 } else { 0.05 },
            always_fixed: match self {
                VII => vec![ParamName::TPeak],
                VIII => vec![ParamName::CSv],
                _ => vec![],
            },
            fixed_offset: if self == X { 0.3 } else { 0.0 },
            noise_per_fit: self == IX,
        }
    }
}

/// An SSRM study.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SsrmSetup {
    /// Which of paper 1's scenarios.
    pub scenario: Scenario,
    /// Fits per subset N_s (paper 1: 50).
    pub starts: usize,
    /// Seed of the starts.
    pub seed: u64,
    /// Seed of the noise (the first draw; scenario IX uses seed + j for fit j).
    pub noise_seed: u64,
    /// Parameters by decreasing sensitivity.
    pub ranking: Vec<ParamName>,
}

impl SsrmSetup {
    /// Paper 1's study of `scenario` with `starts` fits per subset.
    pub fn paper1(scenario: Scenario, starts: usize) -> SsrmSetup {
        SsrmSetup {
            scenario,
            starts,
            seed: 112233,
            noise_seed: 20231,
            ranking: PAPER1_RANKING.to_vec(),
        }
    }

    /// The parameters ranked, without those the scenario always fixes.
    fn ranked(&self) -> Vec<ParamName> {
        let fixed = self.scenario.spec().always_fixed;
        self.ranking
            .iter()
            .copied()
            .filter(|n| !fixed.contains(n))
            .collect()
    }

    /// Fits the study runs: N_s for each subset.
    pub fn fits(&self) -> usize {
        self.starts * self.ranked().len()
    }

    /// Check that the study can run: at least one start, and a ranking of distinct
    /// closed-loop parameters other than the period that leaves one to estimate.
    pub fn check(&self) -> Result<(), String> {
        if self.starts == 0 {
            return Err("starts: at least 1 fit per subset is needed".into());
        }
        for (k, name) in self.ranking.iter().enumerate() {
            if *name == ParamName::Period || !Circulation::Closed.uses(*name) {
                return Err(format!("ranking: {name} is not estimated by the SSRM"));
            }
            if self.ranking[..k].contains(name) {
                return Err(format!("ranking: {name} is given twice"));
            }
        }
        if self.ranked().is_empty() {
            return Err("ranking: no parameter is left to estimate".into());
        }
        Ok(())
    }
}

/// The error of one parameter over a subset's kept fits, %.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ParameterError {
    /// Which parameter.
    pub name: ParamName,
    /// Mean absolute percentage error (eq. 14).
    pub mape: f64,
    /// Mean percentage error (the bias).
    pub mpe: f64,
    /// Standard deviation of the absolute percentage errors (eq. 15).
    pub ape_sd: f64,
}

/// One subset's result.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SubsetResult {
    /// Estimated parameters, most sensitive first.
    pub free: Vec<ParamName>,
    /// Fits run.
    pub fits: usize,
    /// Fits kept by the 125 % cost filter.
    pub kept: usize,
    /// Per estimated parameter.
    pub parameters: Vec<ParameterError>,
}

/// An SSRM study's result.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SsrmReport {
    /// The study.
    pub setup: SsrmSetup,
    /// Its scenario's set-up.
    pub scenario: ScenarioSpec,
    /// The subsets, largest first.
    pub subsets: Vec<SubsetResult>,
}

/// Run the SSRM of `setup` on the closed loop with paper 1's true parameters, one tick
/// of `progress` per fit; once it is cancelled the remaining fits are skipped and the
/// study ends with [`EstimateError::Cancelled`].
pub fn ssrm(setup: &SsrmSetup, progress: &Progress) -> Result<SsrmReport, EstimateError> {
    let spec = setup.scenario.spec();
    let ranked = setup.ranked();
    let opts = EstimationOptions {
        scheme: StartScheme::paper1(setup.starts, paper1_reference()),
        seed: setup.seed,
        ..Default::default()
    };
    let shared_target = scenario_target(&spec, setup.noise_seed);
    let subsets = (1..=ranked.len())
        .rev()
        .map(|n| {
            let free = ranked[..n].to_vec();
            let fits = subset_fits(setup, &spec, &opts, &free, &shared_target, progress)?;
            Ok(subset_result(free, &fits))
        })
        .collect::<Result<Vec<_>, EstimateError>>()?;
    Ok(SsrmReport {
        setup: setup.clone(),
        scenario: spec,
        subsets,
    })
}

/// The closed loop's waveforms at paper 1's true parameters, 100 samples over the cycle,
/// with the scenario's relative noise drawn from `seed`.
fn scenario_target(spec: &ScenarioSpec, seed: u64) -> Target {
    let noise = Noise {
        sd: spec.noise,
        seed,
    };
    synthetic_target(Circulation::Closed, &Params::PAPER1_TRUE, 100, noise)
        .expect("the true parameters simulate")
}

/// The fit of the parameters `free` to `target` in scenario `spec`: the parameters left
/// out sit at truth × (1 + the scenario's offset), the period at its true value.
fn subset_spec(spec: &ScenarioSpec, free: &[ParamName], target: Target) -> FitSpec {
    let truth = Params::PAPER1_TRUE;
    let mut base = truth;
    for name in Circulation::Closed.parameters() {
        if *name != ParamName::Period && !free.contains(name) {
            base.set(*name, truth.get(*name) * (1.0 + spec.fixed_offset));
        }
    }
    FitSpec {
        circulation: Circulation::Closed,
        free: paper1_bounds(free),
        base,
        cost: spec.cost,
        scales: Scales::default(),
        target,
    }
}

/// (x, cost) of every fit of the subset `free`: with a new noise draw per fit, one fit
/// from the reference values per start, each to its own target (one tick of `progress`
/// each); otherwise the multi-start estimate on `shared_target`.
fn subset_fits(
    setup: &SsrmSetup,
    spec: &ScenarioSpec,
    opts: &EstimationOptions,
    free: &[ParamName],
    shared_target: &Target,
    progress: &Progress,
) -> Result<Vec<(Vec<f64>, f64)>, EstimateError> {
    if !spec.noise_per_fit {
        let est = estimate(
            &subset_spec(spec, free, shared_target.clone()),
            opts,
            progress,
        )?;
        return Ok(est.fits.into_iter().map(|f| (f.x, f.cost)).collect());
    }
    let start: Vec<f64> = free.iter().map(|&p| paper1_reference().get(p)).collect();
    let fits: Vec<(Vec<f64>, f64)> = (0..setup.starts)
        .into_par_iter()
        .filter_map(|j| {
            if progress.cancelled() {
                return None;
            }
            let s = subset_spec(
                spec,
                free,
                scenario_target(spec, setup.noise_seed + j as u64),
            );
            let (fit, _) = fit_from(&s, 100, &start, &opts.trf, opts.jacobian, 1);
            progress.tick();
            Some((fit.x, fit.cost))
        })
        .collect();
    if progress.cancelled() {
        return Err(EstimateError::Cancelled);
    }
    Ok(fits)
}

/// A subset's result from its `fits` (x, cost): the fits whose cost is within 125 % of
/// the lowest are kept, and each parameter of `free` is judged over them.
fn subset_result(free: Vec<ParamName>, fits: &[(Vec<f64>, f64)]) -> SubsetResult {
    let best = fits.iter().map(|f| f.1).fold(f64::INFINITY, f64::min);
    let kept: Vec<&Vec<f64>> = fits
        .iter()
        .filter(|f| f.1.is_finite() && f.1 <= 1.25 * best)
        .map(|f| &f.0)
        .collect();
    let parameters = free
        .iter()
        .enumerate()
        .map(|(i, &name)| parameter_error(name, i, &kept))
        .collect();
    SubsetResult {
        free,
        fits: fits.len(),
        kept: kept.len(),
        parameters,
    }
}

/// The MAPE, MPE and standard deviation of the absolute percentage errors (%, eqs. 14–15)
/// of parameter `name`, coordinate `i` of the `kept` estimates, against its true value.
fn parameter_error(name: ParamName, i: usize, kept: &[&Vec<f64>]) -> ParameterError {
    let t = Params::PAPER1_TRUE.get(name);
    let pe: Vec<f64> = kept.iter().map(|x| 100.0 * (x[i] - t) / t).collect();
    let k = pe.len() as f64;
    let mape = pe.iter().map(|e| e.abs()).sum::<f64>() / k;
    ParameterError {
        name,
        mape,
        mpe: pe.iter().sum::<f64>() / k,
        ape_sd: (pe.iter().map(|e| (e.abs() - mape).powi(2)).sum::<f64>() / k).sqrt(),
    }
}

/// The report as a table: one row per subset, the MAPE of each parameter (%).
pub fn table(report: &SsrmReport) -> String {
    let names = &report.setup.ranking;
    let mut out = format!("{:>3} {:>5}", "n", "kept");
    for n in names {
        out.push_str(&format!(" {:>9}", n.as_str()));
    }
    out.push('\n');
    for s in &report.subsets {
        out.push_str(&format!("{:>3} {:>5}", s.free.len(), s.kept));
        for n in names {
            match s.parameters.iter().find(|p| p.name == *n) {
                Some(p) => out.push_str(&format!(" {:>9.3e}", p.mape)),
                None => out.push_str(&format!(" {:>9}", "fixed")),
            }
        }
        out.push('\n');
    }
    out
}
