//! `simulate`, `synth`, `sensitivity` and `ssrm`: the model and the thesis' studies.

use super::Model;
use super::{read_json, to_json, write_file};
use anyhow::Context;
use hemotwin::fit::{Noise, synthetic_measurement};
use hemotwin::model::{
    Alignment, Circulation, ParamName, Params, Sampling, SimulationOptions, SteadyState,
    simulate as simulate_cycle,
};
use std::path::{Path, PathBuf};

/// The arguments of `hemotwin simulate`.
#[derive(clap::Args)]
pub struct SimulateArgs {
    /// Model (taken from the fit with `--from-fit`).
    #[arg(long, value_enum, required_unless_present = "from_fit")]
    pub model: Option<Model>,
    /// Parameter set as JSON (field names as in docs/model.md, e.g. `c_ao`).
    #[arg(
        long,
        required_unless_present = "from_fit",
        conflicts_with = "from_fit"
    )]
    pub params: Option<PathBuf>,
    /// A fit (the JSON of `hemotwin fit` or of `GET /v1/fits/{id}`): simulate its
    /// twin as fitted and with the `--change`s, and print both with the change of
    /// every clinical index.
    #[arg(long, conflicts_with_all = ["cycles", "from_valve_opening"])]
    pub from_fit: Option<PathBuf>,
    /// With `--from-fit`: `name=value` or `name=-10%` (repeatable).
    #[arg(long = "change", requires = "from_fit", value_parser = parse_change)]
    pub changes: Vec<(ParamName, hemotwin::analysis::whatif::ParamChange)>,
    /// With `--from-fit`: also draw both twins into this SVG file.
    #[arg(long, requires = "from_fit")]
    pub svg: Option<PathBuf>,
    /// Uniform samples over the cycle.
    #[arg(long, default_value_t = 100)]
    pub points: usize,
    /// Integrate this many cycles from the thesis' initial state instead of solving
    /// for the periodic steady state.
    #[arg(long)]
    pub cycles: Option<usize>,
    /// Start the samples at aortic-valve opening instead of the cycle start.
    #[arg(long)]
    pub from_valve_opening: bool,
}

/// The arguments of `hemotwin synth`.
#[derive(clap::Args)]
pub struct SynthArgs {
    /// Which model: the closed or the open loop.
    #[arg(long, value_enum)]
    pub model: Model,
    /// Parameter set as JSON.
    #[arg(long)]
    pub params: PathBuf,
    /// Samples per waveform.
    #[arg(long, default_value_t = 100)]
    pub points: usize,
    /// Standard deviation of the relative noise (0.05 = 5 %).
    #[arg(long, default_value_t = 0.0)]
    pub noise: f64,
    /// Seed of the noise.
    #[arg(long, default_value_t = 87654321)]
    pub seed: u64,
    /// Height of the synthetic participant, cm.
    #[arg(long, default_value_t = 175.0)]
    pub height_cm: f64,
    /// Weight of the synthetic participant, kg.
    #[arg(long, default_value_t = 75.0)]
    pub weight_kg: f64,
    /// Output file (standard output if absent).
    #[arg(long)]
    pub output: Option<PathBuf>,
}

/// The arguments of `hemotwin sensitivity`.
#[derive(clap::Args)]
pub struct SensitivityArgs {
    /// Model (taken from the fit with `--from-fit`).
    #[arg(long, value_enum, required_unless_present = "from_fit")]
    pub model: Option<Model>,
    /// Nominal parameter set as JSON (default: paper 1's Table 1 values).
    #[arg(long, conflicts_with = "from_fit")]
    pub params: Option<PathBuf>,
    /// A fit (JSON of `hemotwin fit` or `GET /v1/fits/{id}`): study its twin, the
    /// free parameters over their 95 % intervals (±spread where there is none).
    #[arg(long)]
    pub from_fit: Option<PathBuf>,
    /// With `--from-fit`: ±spread for every free parameter instead of the intervals.
    #[arg(long, requires = "from_fit")]
    pub relative: bool,
    /// Relative half-width of each parameter's uniform range (0.1 = ±10 %).
    #[arg(long, default_value_t = 0.1)]
    pub spread: f64,
    /// A range for one parameter, `name=lower:upper` (repeatable; replaces its
    /// relative range).
    #[arg(long = "range", value_parser = parse_range)]
    pub ranges: Vec<(ParamName, f64, f64)>,
    /// Leave a parameter out of the study (repeatable; it stays nominal).
    #[arg(long = "fix")]
    pub fixed: Vec<ParamName>,
    /// Base samples N (N·(d + 2) simulations).
    #[arg(long, default_value_t = 2500)]
    pub samples: usize,
    /// Bootstrap draws for the intervals.
    #[arg(long, default_value_t = 100)]
    pub bootstrap: usize,
    /// Seed of the bootstrap.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

/// The arguments of `hemotwin ssrm`.
#[derive(clap::Args)]
pub struct SsrmArgs {
    /// Scenario I … X of paper 1.
    #[arg(long, value_parser = |s: &str| s.parse::<hemotwin::analysis::ssrm::Scenario>())]
    pub scenario: hemotwin::analysis::ssrm::Scenario,
    /// Fits per subset N_s.
    #[arg(long, default_value_t = 50)]
    pub starts: usize,
    /// Seed of the starts.
    #[arg(long, default_value_t = 112233)]
    pub seed: u64,
    /// Print JSON (MAPE, MPE and APE SD per parameter and subset) instead of the
    /// MAPE table.
    #[arg(long)]
    pub json: bool,
    /// Also draw the MAPE as grouped bars into this SVG file.
    #[arg(long)]
    pub svg: Option<PathBuf>,
}

/// `name=value` or `name=-10%`.
fn parse_change(s: &str) -> Result<(ParamName, hemotwin::analysis::whatif::ParamChange), String> {
    let (name, change) = s
        .split_once('=')
        .ok_or_else(|| format!("expected name=value or name=-10%, got `{s}`"))?;
    Ok((name.trim().parse()?, change.parse()?))
}

/// The model and estimate of a fit: the output of `hemotwin fit` (`circulation`,
/// `estimate.params`) or of `GET /v1/fits/{id}` (`model`, `estimate`).
fn read_fit(path: &Path) -> anyhow::Result<(Circulation, Params)> {
    let v: serde_json::Value = read_json(path)?;
    let bad = |what: &str| anyhow::anyhow!("{}: {what}", path.display());
    let model = v
        .get("model")
        .or_else(|| v.get("circulation"))
        .and_then(|m| m.as_str())
        .ok_or_else(|| bad("no `model` or `circulation`"))?
        .parse()
        .map_err(|e: String| bad(&e))?;
    let estimate = v.get("estimate").ok_or_else(|| bad("no `estimate`"))?;
    let params = estimate.get("params").unwrap_or(estimate);
    let params = serde_json::from_value(params.clone()).map_err(|e| bad(&e.to_string()))?;
    Ok((model, params))
}

/// The convergence and the undetermined parameters of a fit's JSON (either form
/// [`read_fit`] reads), if it carries them.
fn read_fit_trust(path: &Path) -> anyhow::Result<Option<hemotwin::analysis::whatif::TwinTrust>> {
    let v: serde_json::Value = read_json(path)?;
    let Some(converged) = v["convergence"]["converged"].as_bool() else {
        return Ok(None);
    };
    let uncertainty: hemotwin::fit::uncertainty::LocalUncertainty =
        serde_json::from_value(v["uncertainty"].clone())
            .with_context(|| format!("{}: unreadable uncertainty", path.display()))?;
    Ok(Some(hemotwin::analysis::whatif::TwinTrust::of(
        converged,
        &uncertainty,
    )))
}

/// `name=lower:upper`.
fn parse_range(s: &str) -> Result<(ParamName, f64, f64), String> {
    let (name, range) = s
        .split_once('=')
        .ok_or_else(|| format!("expected name=lower:upper, got `{s}`"))?;
    let (lower, upper) = range
        .split_once(':')
        .ok_or_else(|| format!("expected lower:upper after `{name}=`, got `{range}`"))?;
    let number = |v: &str| v.trim().parse::<f64>().map_err(|e| format!("`{v}`: {e}"));
    Ok((name.trim().parse()?, number(lower)?, number(upper)?))
}

/// `hemotwin simulate`.
pub fn simulate(args: SimulateArgs) -> anyhow::Result<String> {
    let SimulateArgs {
        model,
        params,
        from_fit,
        changes,
        svg,
        points,
        cycles,
        from_valve_opening,
    } = args;
    if let Some(path) = from_fit {
        let (circulation, fitted) = read_fit(&path)?;
        let changes = changes.into_iter().collect();
        let mut w = hemotwin::analysis::whatif::what_if(circulation, &fitted, &changes, points)?;
        w.fit = read_fit_trust(&path)?;
        if let Some(path) = svg {
            let picture = hemotwin::analysis::plots::what_if_plot(&w)?;
            write_file(&path, picture)?;
        }
        return to_json(&w);
    }
    let (Some(model), Some(params)) = (model, params) else {
        anyhow::bail!("give --model and --params, or --from-fit");
    };
    let params: Params = read_json(&params)?;
    let opts = SimulationOptions {
        sampling: Sampling::Uniform(points),
        alignment: if from_valve_opening {
            Alignment::ValveOpening
        } else {
            Alignment::CycleStart
        },
        steady_state: cycles.map(SteadyState::Cycles).unwrap_or_default(),
        ..Default::default()
    };
    let sim = simulate_cycle(model.into(), &params, &opts)?;
    to_json(&sim)
}

/// `hemotwin synth`.
pub fn synth(args: SynthArgs) -> anyhow::Result<String> {
    let SynthArgs {
        model,
        params,
        points,
        noise,
        seed,
        height_cm,
        weight_kg,
        output,
    } = args;
    let params: Params = read_json(&params)?;
    if !(noise.is_finite() && noise >= 0.0) {
        anyhow::bail!("--noise must be a non-negative number, got {noise}");
    }
    let m = synthetic_measurement(
        model.into(),
        &params,
        points,
        Noise { sd: noise, seed },
        height_cm,
        weight_kg,
    )?;
    let upload = hemotwin::upload::VisitUpload::of_cycle(
        &m,
        hemotwin::ingest::PressureKind::Aortic,
        &format!("synthetic, seed {seed}"),
    );
    let json = to_json(&upload)?;
    match output {
        Some(path) => {
            write_file(&path, json + "\n")?;
            Ok(String::new())
        }
        None => Ok(json),
    }
}

/// `hemotwin sensitivity`.
pub fn sensitivity(args: SensitivityArgs) -> anyhow::Result<String> {
    let SensitivityArgs {
        model,
        params,
        from_fit,
        relative,
        spread,
        ranges,
        fixed,
        samples,
        bootstrap,
        seed,
    } = args;
    use hemotwin::analysis::sensitivity::{
        StudyCentre, StudyChoices, model_sensitivity, study_setup,
    };
    let choices = StudyChoices {
        spread,
        relative,
        ranges: ranges
            .into_iter()
            .map(|(name, lower, upper)| (name, (lower, upper)))
            .collect(),
        fixed,
        samples,
        bootstrap,
        seed,
    };
    let setup = match (from_fit, model) {
        (Some(path), _) => {
            let (circulation, estimate) = read_fit(&path)?;
            let v: serde_json::Value = read_json(&path)?;
            let free: Vec<hemotwin::fit::uncertainty::ParameterUncertainty> =
                serde_json::from_value(v["uncertainty"]["parameters"].clone())
                    .with_context(|| format!("{}: uncertainty", path.display()))?;
            study_setup(StudyCentre::Twin(circulation, estimate, &free), &choices)
        }
        (None, Some(model)) => {
            let nominal = match params {
                Some(path) => read_json(&path)?,
                None => Params::PAPER1_TRUE,
            };
            study_setup(StudyCentre::Model(model.into(), nominal), &choices)
        }
        (None, None) => anyhow::bail!("give --model or --from-fit"),
    }?;
    let report = model_sensitivity(&setup, &hemotwin::progress::Progress::none())?;
    to_json(&report)
}

/// `hemotwin ssrm`.
pub fn ssrm(args: SsrmArgs) -> anyhow::Result<String> {
    let SsrmArgs {
        scenario,
        starts,
        seed,
        json,
        svg,
    } = args;
    use hemotwin::analysis::ssrm::{SsrmSetup, ssrm, table};
    if starts == 0 {
        anyhow::bail!("--starts must be at least 1");
    }
    let setup = SsrmSetup {
        seed,
        ..SsrmSetup::paper1(scenario, starts)
    };
    let report = ssrm(&setup, &hemotwin::progress::Progress::none())?;
    if let Some(path) = svg {
        let picture = hemotwin::analysis::plots::ssrm_plot(&report)?;
        write_file(&path, picture)?;
    }
    if json {
        to_json(&report)
    } else {
        Ok(table(&report))
    }
}
