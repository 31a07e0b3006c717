//! The `hemotwin` command line: simulate, synthesise, fit, profile and benchmark.

use clap::{Parser, Subcommand, ValueEnum};
use hemotwin::fit::estimate::{EstimationOptions, StartScheme};
use hemotwin::fit::{Measurement, Noise, fit_visit, synthetic_measurement};
use hemotwin::model::{
    Alignment, Circulation, ParamName, Params, Sampling, SimulationOptions, SteadyState, simulate,
};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "hemotwin",
    version,
    about = "Personalised cardiovascular models for hypertension care"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, ValueEnum)]
enum Model {
    Closed,
    Open,
}

/// What a visit's fit maximises.
#[derive(Clone, Copy, ValueEnum)]
enum ObjectiveArg {
    /// The visit's likelihood (docs/likelihood.md); the estimate is its optimum.
    Likelihood,
    /// Paper 2's cost, the mean of the kept fits, as the thesis did.
    Paper2,
}

impl From<ObjectiveArg> for hemotwin::fit::Objective {
    fn from(o: ObjectiveArg) -> Self {
        match o {
            ObjectiveArg::Likelihood => hemotwin::fit::Objective::Likelihood,
            ObjectiveArg::Paper2 => hemotwin::fit::Objective::Paper2,
        }
    }
}

impl From<Model> for Circulation {
    fn from(m: Model) -> Self {
        match m {
            Model::Closed => Circulation::Closed,
            Model::Open => Circulation::Open,
        }
    }
}

#[derive(Subcommand)]
enum Command {
    /// Run the HTTP service (creates and migrates the database on start).
    Serve(hemotwin::server::ServeConfig),
    /// Run queued jobs without serving HTTP, until SIGTERM or Ctrl-C (a job running then
    /// goes back to the queue): API replicas (`serve --no-worker`) and worker processes
    /// scale separately on one PostgreSQL store.
    Worker(hemotwin::server::WorkerCommand),
    /// Manage API keys.
    Apikey {
        #[command(subcommand)]
        action: ApikeyAction,
    },
    /// Simulate one periodic cycle and print the waveforms and indices as JSON; with
    /// `--from-fit`, a what-if on a fitted twin.
    Simulate {
        /// Model (taken from the fit with `--from-fit`).
        #[arg(long, value_enum, required_unless_present = "from_fit")]
        model: Option<Model>,
        /// Parameter set as JSON (field names as in docs/model.md, e.g. `c_ao`).
        #[arg(
            long,
            required_unless_present = "from_fit",
            conflicts_with = "from_fit"
        )]
        params: Option<PathBuf>,
        /// A fit (the JSON of `hemotwin fit` or of `GET /v1/fits/{id}`): simulate its
        /// twin as fitted and with the `--change`s, and print both with the change of
        /// every clinical index.
        #[arg(long, conflicts_with_all = ["cycles", "from_valve_opening"])]
        from_fit: Option<PathBuf>,
        /// With `--from-fit`: `name=value` or `name=-10%` (repeatable).
        #[arg(long = "change", requires = "from_fit", value_parser = parse_change)]
        changes: Vec<(ParamName, hemotwin::analysis::whatif::ParamChange)>,
        /// With `--from-fit`: also draw both twins into this SVG file.
        #[arg(long, requires = "from_fit")]
        svg: Option<PathBuf>,
        /// Uniform samples over the cycle.
        #[arg(long, default_value_t = 100)]
        points: usize,
        /// Integrate this many cycles from the thesis' initial state instead of solving
        /// for the periodic steady state.
        #[arg(long)]
        cycles: Option<usize>,
        /// Start the samples at aortic-valve opening instead of the cycle start.
        #[arg(long)]
        from_valve_opening: bool,
    },
    /// Write a synthetic visit (model output with multiplicative noise) as the API's
    /// upload JSON, with its cuff errors stated (the fit resamples it to 100 points).
    Synth {
        /// Model.
        #[arg(long, value_enum)]
        model: Model,
        /// Parameter set as JSON.
        #[arg(long)]
        params: PathBuf,
        /// Samples per waveform.
        #[arg(long, default_value_t = 100)]
        points: usize,
        /// Standard deviation of the relative noise (0.05 = 5 %).
        #[arg(long, default_value_t = 0.0)]
        noise: f64,
        /// Seed of the noise.
        #[arg(long, default_value_t = 87654321)]
        seed: u64,
        /// Height of the synthetic participant, cm.
        #[arg(long, default_value_t = 175.0)]
        height_cm: f64,
        /// Weight of the synthetic participant, kg.
        #[arg(long, default_value_t = 75.0)]
        weight_kg: f64,
        /// Output file (standard output if absent).
        #[arg(long)]
        output: Option<PathBuf>,
    },
    /// Fit a measurement by paper 2's multi-start heuristic applied to its likelihood and
    /// print the result as JSON.
    Fit {
        /// Model.
        #[arg(long, value_enum)]
        model: Model,
        /// The visit as the API takes it (`docs/example-visit.json`; the upload of
        /// `POST /v1/participants/{id}/measurements`).
        #[arg(
            long,
            required_unless_present = "pressure",
            conflicts_with = "pressure"
        )]
        input: Option<PathBuf>,
        /// Or raw recordings with their cuff values, uploaded as the API's multipart form.
        #[command(flatten)]
        raw: OptionalRawInput,
        /// Height, cm, where the upload states none.
        #[arg(long, default_value_t = DEFAULT_HEIGHT_CM)]
        height_cm: f64,
        /// Weight, kg (with raw recordings).
        #[arg(long, default_value_t = 75.0)]
        weight_kg: f64,
        /// Kind of the pressure recording (with raw recordings).
        #[arg(long, value_enum, default_value = "carotid")]
        pressure_kind: PressureKindArg,
        /// Seed of the start generator.
        #[arg(long, default_value_t = 112233)]
        seed: u64,
        /// Starts of the first (uniform) stage.
        #[arg(long, default_value_t = 30)]
        first: usize,
        /// Starts of the second stage (±10 % around the best first start).
        #[arg(long, default_value_t = 20)]
        second: usize,
        /// What the estimate maximises: the likelihood, or paper 2's cost (to reproduce
        /// the thesis; the uncertainty is the likelihood's either way).
        #[arg(long, value_enum, default_value = "likelihood")]
        objective: ObjectiveArg,
    },
    /// Fit a measurement, then profile the likelihood of every free parameter and print
    /// the estimate, its convergence and the profiles as JSON.
    Profile {
        /// Model.
        #[arg(long, value_enum)]
        model: Model,
        /// The visit's upload JSON, as for `fit` (height 175 cm where it states none).
        #[arg(long)]
        input: PathBuf,
        /// Seed of the start generator.
        #[arg(long, default_value_t = 112233)]
        seed: u64,
        /// Also draw the profiles into this SVG file.
        #[arg(long)]
        svg: Option<PathBuf>,
    },
    /// Fit a measurement, then sample the posterior of its free parameters (NUTS on the
    /// fit's likelihood, uniform or stated priors on the box) and print the estimate,
    /// its convergence and the posterior as JSON.
    Posterior {
        /// Model.
        #[arg(long, value_enum)]
        model: Model,
        /// The visit's upload JSON, as for `fit` (height 175 cm where it states none).
        #[arg(long)]
        input: PathBuf,
        /// Seed of the fit's start generator.
        #[arg(long, default_value_t = 112233)]
        seed: u64,
        /// Seed of the sampler: the same seed gives the same draws.
        #[arg(long, default_value_t = 0)]
        sampler_seed: u64,
        /// Chains.
        #[arg(long, default_value_t = 4)]
        chains: usize,
        /// Warm-up iterations per chain.
        #[arg(long)]
        warmup: Option<usize>,
        /// Draws per chain after warm-up.
        #[arg(long)]
        draws: Option<usize>,
        /// A normal prior, `NAME=MEAN,SD` (e.g. `c_sv=20,5`), truncated to the box;
        /// repeatable. The others are uniform on their box.
        #[arg(long = "prior", value_name = "NAME=MEAN,SD")]
        priors: Vec<String>,
    },
    /// Turn raw pressure and flow recordings (CSV) into the calibrated cycle a fit uses,
    /// and print it with the preprocessing report as JSON.
    Preprocess {
        #[command(flatten)]
        raw: RawInput,
    },
    /// Sobol main and total indices of the model outputs (waveforms as variance-weighted
    /// time averages, paper 1 Table 4) with bootstrap 95 % intervals, as JSON.
    Sensitivity {
        /// Model (taken from the fit with `--from-fit`).
        #[arg(long, value_enum, required_unless_present = "from_fit")]
        model: Option<Model>,
        /// Nominal parameter set as JSON (default: paper 1's Table 1 values).
        #[arg(long, conflicts_with = "from_fit")]
        params: Option<PathBuf>,
        /// A fit (JSON of `hemotwin fit` or `GET /v1/fits/{id}`): study its twin, the
        /// free parameters over their 95 % intervals (±spread where there is none).
        #[arg(long)]
        from_fit: Option<PathBuf>,
        /// With `--from-fit`: ±spread for every free parameter instead of the intervals.
        #[arg(long, requires = "from_fit")]
        relative: bool,
        /// Relative half-width of each parameter's uniform range (0.1 = ±10 %).
        #[arg(long, default_value_t = 0.1)]
        spread: f64,
        /// A range for one parameter, `name=lower:upper` (repeatable; replaces its
        /// relative range).
        #[arg(long = "range", value_parser = parse_range)]
        ranges: Vec<(ParamName, f64, f64)>,
        /// Leave a parameter out of the study (repeatable; it stays nominal).
        #[arg(long = "fix")]
        fixed: Vec<ParamName>,
        /// Base samples N (N·(d + 2) simulations).
        #[arg(long, default_value_t = 2500)]
        samples: usize,
        /// Bootstrap draws for the intervals.
        #[arg(long, default_value_t = 100)]
        bootstrap: usize,
        /// Seed of the bootstrap.
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
    /// Paper 1's stepwise subset reduction: the n most sensitive parameters estimated
    /// from synthetic data, n = 9 … 1, and their errors after the 125 % cost filter.
    Ssrm {
        /// Scenario I … X of paper 1.
        #[arg(long, value_parser = |s: &str| s.parse::<hemotwin::analysis::ssrm::Scenario>())]
        scenario: hemotwin::analysis::ssrm::Scenario,
        /// Fits per subset N_s.
        #[arg(long, default_value_t = 50)]
        starts: usize,
        /// Seed of the starts.
        #[arg(long, default_value_t = 112233)]
        seed: u64,
        /// Print JSON (MAPE, MPE and APE SD per parameter and subset) instead of the
        /// MAPE table.
        #[arg(long)]
        json: bool,
        /// Also draw the MAPE as grouped bars into this SVG file.
        #[arg(long)]
        svg: Option<PathBuf>,
    },
    /// Cohort statistics over the stored fits of one cohort tag, as JSON: what
    /// `GET /v1/cohorts/{tag}/{statistic}` answers, computed by the same code from the
    /// database file (no server needed).
    Cohort {
        /// Cohort tag.
        tag: String,
        /// Which statistic.
        #[arg(value_enum)]
        statistic: CohortStatistic,
        /// Database URL: `sqlite://FILE` or `postgres://USER@HOST/DB`.
        #[arg(
            long,
            env = "HEMOTWIN_DATABASE_URL",
            default_value = "sqlite://hemotwin.db"
        )]
        database_url: String,
        /// Model of the fits (default closed).
        #[arg(long, value_enum)]
        model: Option<Model>,
        /// Pressure kind of the fits (needed when the cohort has several).
        #[arg(long)]
        pressure_kind: Option<String>,
        /// Parameter (regression, paired).
        #[arg(long)]
        parameter: Option<ParamName>,
        /// Comma-separated covariates (regression): baseline, age, sex, bmi, sv,
        /// vo2max and their changes.
        #[arg(long)]
        covariates: Option<String>,
        /// `ols` (the change from first to last visit) or `mixed` (random intercept
        /// over all visits) (regression).
        #[arg(long)]
        method: Option<String>,
        /// `models` or `pressure_kinds` (paired).
        #[arg(long)]
        compare: Option<String>,
        /// `trusted` (default: converged fits, estimates off their bounds and
        /// identifiable) or `all`.
        #[arg(long)]
        estimates: Option<String>,
    },
    /// Write every row of a store to JSON lines (stdout or `--output`), from one
    /// snapshot: the way from SQLite to PostgreSQL (`import` loads it) and back.
    Export {
        /// Database URL: `sqlite://FILE` or `postgres://USER@HOST/DB`.
        #[arg(
            long,
            env = "HEMOTWIN_DATABASE_URL",
            default_value = "sqlite://hemotwin.db"
        )]
        database_url: String,
        /// File to write (default: standard output).
        #[arg(long)]
        output: Option<PathBuf>,
    },
    /// Load an export into a new, empty store (created and migrated first): every row,
    /// or none if any line is refused.
    Import {
        /// Database URL of the new store.
        #[arg(long, env = "HEMOTWIN_DATABASE_URL")]
        database_url: String,
        /// File to read (default: standard input).
        #[arg(long)]
        input: Option<PathBuf>,
    },
    /// Time the numerical core and print medians.
    Bench {
        /// Fewer repetitions (a smoke run, not for quoting).
        #[arg(long)]
        quick: bool,
        /// Time the job queue's claim instead, on this new, empty store (10 000 jobs
        /// queued; deleted afterwards).
        #[arg(long, value_name = "DATABASE_URL")]
        queue: Option<String>,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
}

/// Raw recordings and the cuff values that calibrate them.
#[derive(clap::Args, Clone, Debug)]
struct RawInput {
    /// Pressure recording CSV (`time_s` and the pressure column).
    #[arg(long)]
    pressure: PathBuf,
    /// Flow recording CSV (`time_s` and the flow column, mL/s).
    #[arg(long)]
    flow: PathBuf,
    #[command(flatten)]
    cuff: Cuff,
}

/// [`RawInput`] for `fit`, where `--input` may be given instead.
#[derive(clap::Args, Clone, Debug)]
struct OptionalRawInput {
    /// Pressure recording CSV.
    #[arg(long, requires = "flow")]
    pressure: Option<PathBuf>,
    /// Flow recording CSV.
    #[arg(long, requires = "pressure")]
    flow: Option<PathBuf>,
    #[command(flatten)]
    cuff: Cuff,
}

#[derive(clap::Args, Clone, Debug)]
struct Cuff {
    /// Pressure column (default: the only non-time column).
    #[arg(long)]
    pressure_column: Option<String>,
    /// Flow column (default: the only non-time column).
    #[arg(long)]
    flow_column: Option<String>,
    /// Awake ABPM systolic pressure, mmHg (preferred).
    #[arg(long, requires = "dbp")]
    sbp: Option<f64>,
    /// Awake ABPM diastolic pressure, mmHg.
    #[arg(long, requires = "sbp")]
    dbp: Option<f64>,
    /// Office systolic pressure, mmHg (used without ABPM).
    #[arg(long, requires = "office_dbp")]
    office_sbp: Option<f64>,
    /// Office diastolic pressure, mmHg.
    #[arg(long, requires = "office_sbp")]
    office_dbp: Option<f64>,
    /// Stroke volume by 4D flow, mL (preferred).
    #[arg(long)]
    sv: Option<f64>,
    /// Stroke volume by LVOT Doppler, mL.
    #[arg(long)]
    sv_lvot: Option<f64>,
    /// `average` the clean cycles (carotid) or take the `first-clean` one (finger).
    #[arg(long, value_enum, default_value_t = ModeArg::Average)]
    mode: ModeArg,
}

/// Height assumed where an upload states none, cm.
const DEFAULT_HEIGHT_CM: f64 = 175.0;

#[derive(Clone, Copy, Debug, ValueEnum)]
enum PressureKindArg {
    Carotid,
    Finger,
    Aortic,
}

impl From<PressureKindArg> for hemotwin::ingest::PressureKind {
    fn from(k: PressureKindArg) -> Self {
        match k {
            PressureKindArg::Carotid => hemotwin::ingest::PressureKind::Carotid,
            PressureKindArg::Finger => hemotwin::ingest::PressureKind::Finger,
            PressureKindArg::Aortic => hemotwin::ingest::PressureKind::Aortic,
        }
    }
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum ModeArg {
    Average,
    FirstClean,
}

fn preprocess_files(
    pressure: &Path,
    flow: &Path,
    cuff: &Cuff,
) -> Result<hemotwin::ingest::prepare::Prepared, String> {
    use hemotwin::ingest::{csv::read_recording, cycles::DetectionSettings, prepare};
    let read = |path: &Path, column: Option<&str>| -> Result<_, String> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
        read_recording(&text, column)
            .map(|(r, _)| r)
            .map_err(|e| format!("{}: {e}", path.display()))
    };
    let p = read(pressure, cuff.pressure_column.as_deref())?;
    let q = read(flow, cuff.flow_column.as_deref())?;
    let calibration = prepare::Calibration {
        abpm_awake: cuff.sbp.zip(cuff.dbp),
        office: cuff.office_sbp.zip(cuff.office_dbp),
        sv_4d: cuff.sv,
        sv_lvot: cuff.sv_lvot,
    };
    let mode = match cuff.mode {
        ModeArg::Average => prepare::CycleMode::Average,
        ModeArg::FirstClean => prepare::CycleMode::FirstClean,
    };
    prepare::prepare(
        &p,
        &q,
        &calibration,
        mode,
        100,
        &DetectionSettings::default(),
    )
    .map_err(|e| e.to_string())
}

#[derive(Subcommand)]
enum ApikeyAction {
    /// Create a key and print it once (only its hash is stored).
    Create {
        /// `read` (dashboards), `write` (pipelines, the platform) or `admin`.
        #[arg(long)]
        role: hemotwin::store::keys::Role,
        /// A note on who uses the key.
        #[arg(long)]
        label: Option<String>,
        /// Database URL: `sqlite://FILE` or `postgres://USER@HOST/DB`.
        #[arg(
            long,
            env = "HEMOTWIN_DATABASE_URL",
            default_value = "sqlite://hemotwin.db"
        )]
        database_url: String,
    },
    /// List every key (id, role, label, created, last used, revoked), one per line.
    List {
        /// Database URL: `sqlite://FILE` or `postgres://USER@HOST/DB`.
        #[arg(
            long,
            env = "HEMOTWIN_DATABASE_URL",
            default_value = "sqlite://hemotwin.db"
        )]
        database_url: String,
    },
    /// Revoke a key at once (the last admin key that works cannot be revoked).
    Revoke {
        /// The key's id, as `list` shows it.
        id: i64,
        /// Database URL: `sqlite://FILE` or `postgres://USER@HOST/DB`.
        #[arg(
            long,
            env = "HEMOTWIN_DATABASE_URL",
            default_value = "sqlite://hemotwin.db"
        )]
        database_url: String,
    },
}

fn runtime() -> Result<tokio::runtime::Runtime, String> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(|e| format!("cannot start the async runtime: {e}"))
}

fn serve(config: hemotwin::server::ServeConfig) -> Result<String, String> {
    hemotwin::server::init_logging(&config.worker.log_format);
    runtime()?.block_on(async {
        let running = hemotwin::server::start(&config, hemotwin::server::termination_signal())
            .await
            .map_err(|e| format!("{e:#}"))?;
        if let Some(key) = &running.bootstrap_key {
            println!("hemotwin: first start: created an admin API key, shown this once:\n{key}");
        }
        println!("hemotwin: listening on http://{}", running.addr);
        running.wait().await.map_err(|e| format!("{e:#}"))?;
        Ok(String::new())
    })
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
fn read_fit(path: &Path) -> Result<(Circulation, Params), String> {
    let v: serde_json::Value = read_json(path)?;
    let bad = |what: &str| format!("{}: {what}", path.display());
    let model = v
        .get("model")
        .or_else(|| v.get("circulation"))
        .and_then(|m| m.as_str())
        .ok_or_else(|| bad("no `model` or `circulation`"))?
        .parse()?;
    let estimate = v.get("estimate").ok_or_else(|| bad("no `estimate`"))?;
    let params = estimate.get("params").unwrap_or(estimate);
    let params = serde_json::from_value(params.clone()).map_err(|e| bad(&e.to_string()))?;
    Ok((model, params))
}

/// The convergence and the undetermined parameters of a fit's JSON (either form
/// [`read_fit`] reads), if it carries them.
fn read_fit_trust(path: &Path) -> Result<Option<hemotwin::analysis::whatif::TwinTrust>, String> {
    let v: serde_json::Value = read_json(path)?;
    let Some(converged) = v["convergence"]["converged"].as_bool() else {
        return Ok(None);
    };
    let uncertainty: hemotwin::fit::uncertainty::LocalUncertainty =
        serde_json::from_value(v["uncertainty"].clone())
            .map_err(|e| format!("{}: unreadable uncertainty: {e}", path.display()))?;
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

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))
}

/// The statistics of `hemotwin cohort`.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum CohortStatistic {
    /// Single-visit, multiple-visit and population IQR/median per parameter.
    Variability,
    /// Correlation of the model's and the conventional estimates' changes.
    Changes,
    /// OLS of a parameter's z-scored change, or a random-intercept mixed model.
    Regression,
    /// Paired t-test: closed against open loop, or finger against carotid.
    Paired,
}

impl CohortStatistic {
    fn path(self) -> &'static str {
        match self {
            CohortStatistic::Variability => "variability",
            CohortStatistic::Changes => "changes",
            CohortStatistic::Regression => "regression",
            CohortStatistic::Paired => "paired",
        }
    }
}

/// `s` percent-encoded for a URI path segment or query value (RFC 3986 unreserved
/// characters stay).
fn percent_encode(s: &str) -> String {
    s.bytes()
        .map(|b| match b {
            b'A'..=b'Z' | b'a'..=b'z' | b'0'..=b'9' | b'-' | b'.' | b'_' | b'~' => {
                (b as char).to_string()
            }
            _ => format!("%{b:02X}"),
        })
        .collect()
}

/// The file of a `sqlite://` URL (none for `:memory:` or other schemes).
fn sqlite_file(url: &str) -> Option<PathBuf> {
    let rest = url
        .strip_prefix("sqlite://")
        .or(url.strip_prefix("sqlite:"))?;
    let path = rest.split('?').next()?;
    (!path.is_empty() && path != ":memory:").then(|| PathBuf::from(path))
}

/// A problem+json answer as one line: its detail and each invalid field.
fn problem_text(problem: &serde_json::Value) -> String {
    let mut text = problem["detail"]
        .as_str()
        .or(problem["title"].as_str())
        .unwrap_or("the request failed")
        .to_string();
    for error in problem["errors"].as_array().into_iter().flatten() {
        text.push_str(&format!(
            "; {}: {}",
            error["field"].as_str().unwrap_or("?"),
            error["message"].as_str().unwrap_or("?")
        ));
    }
    text
}

/// The visit upload at `path`, prepared as the API prepares it (a participant of
/// `height_cm` where it states no height).
fn read_upload(path: &Path, height_cm: f64) -> Result<Measurement, String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    let upload = hemotwin::upload::parts::from_json(&text).map_err(|p| {
        format!(
            "{}: {}",
            path.display(),
            hemotwin::upload::problems_text(&[p])
        )
    })?;
    prepare_upload(&upload, height_cm, &path.display().to_string())
}

/// `upload` prepared, its problems in one line after `source`.
fn prepare_upload(
    upload: &hemotwin::upload::VisitUpload,
    height_cm: f64,
    source: &str,
) -> Result<Measurement, String> {
    upload
        .prepare(height_cm)
        .map(|v| v.measurement)
        .map_err(|p| format!("{source}: {}", hemotwin::upload::problems_text(&p)))
}

/// The upload the API's multipart form would carry for the recordings `pressure` and
/// `flow` and the cuff values of `cuff`.
fn raw_upload(
    pressure: &Path,
    flow: &Path,
    cuff: &Cuff,
    kind: PressureKindArg,
    weight_kg: f64,
) -> Result<hemotwin::upload::VisitUpload, String> {
    use hemotwin::upload::{BpSource, Preprocessing, PressureInput, SvSource, VisitUpload};
    let read = |path: &Path, column: Option<&str>| -> Result<hemotwin::ingest::Signal, String> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
        hemotwin::upload::parts::csv_signal("recording", &text, column)
            .map_err(|p| format!("{}: {}", path.display(), p.message))
    };
    let ((sbp, dbp), bp_source) =
        match (cuff.sbp.zip(cuff.dbp), cuff.office_sbp.zip(cuff.office_dbp)) {
            (Some(bp), _) => (bp, BpSource::AbpmAwake),
            (None, Some(bp)) => (bp, BpSource::Office),
            (None, None) => {
                return Err(
                    "give --sbp and --dbp (awake ABPM) or --office-sbp and --office-dbp".into(),
                );
            }
        };
    let (sv, sv_source) = match (cuff.sv, cuff.sv_lvot) {
        (Some(sv), _) => (sv, SvSource::FourD),
        (None, Some(sv)) => (sv, SvSource::Lvot),
        (None, None) => return Err("give --sv (4D flow) or --sv-lvot (LVOT Doppler)".into()),
    };
    let p = read(pressure, cuff.pressure_column.as_deref())?;
    Ok(VisitUpload {
        measured_on: None,
        day_label: Some("command line".into()),
        weight_kg,
        height_cm: None,
        sbp,
        dbp,
        bp_source,
        sv,
        sv_source,
        sbp_sd: None,
        dbp_sd: None,
        sv_sd: None,
        mvp: None,
        mvp_sd: None,
        heart_rate: None,
        vo2max: None,
        esv: None,
        pressure: PressureInput {
            kind: kind.into(),
            samples: p.samples,
            sampling_rate_hz: None,
            times_s: p.times_s,
        },
        flow: read(flow, cuff.flow_column.as_deref())?,
        models: None,
        preprocessing: Some(Preprocessing {
            mode: match cuff.mode {
                ModeArg::Average => hemotwin::ingest::prepare::CycleMode::Average,
                ModeArg::FirstClean => hemotwin::ingest::prepare::CycleMode::FirstClean,
            },
        }),
    })
}

/// The visit upload at `input` fitted with `model` by the default heuristic seeded
/// with `seed`, for the commands that analyse a fit (`profile`, `posterior`).
fn fit_input(
    input: &Path,
    model: Model,
    seed: u64,
) -> Result<
    (
        Measurement,
        Circulation,
        EstimationOptions,
        hemotwin::fit::VisitFit,
    ),
    String,
> {
    let m = read_upload(input, DEFAULT_HEIGHT_CM)?;
    let circulation: Circulation = model.into();
    let opts = EstimationOptions {
        seed,
        ..Default::default()
    };
    let fit = fit_visit(
        &m,
        circulation,
        &opts,
        &hemotwin::progress::Progress::none(),
    )
    .map_err(|e| e.to_string())?;
    Ok((m, circulation, opts, fit))
}

/// `NAME=MEAN,SD` as a normal prior of the parameter NAME.
fn parse_prior(
    text: &str,
) -> Result<
    (
        hemotwin::model::ParamName,
        hemotwin::posterior::prior::Prior,
    ),
    String,
> {
    let bad = || format!("--prior {text}: expected NAME=MEAN,SD, e.g. c_sv=20,5");
    let (name, rest) = text.split_once('=').ok_or_else(bad)?;
    let (mean, sd) = rest.split_once(',').ok_or_else(bad)?;
    let name: hemotwin::model::ParamName =
        serde_json::from_value(serde_json::Value::String(name.trim().to_string()))
            .map_err(|_| format!("--prior {text}: no parameter `{name}`"))?;
    let number = |v: &str| v.trim().parse::<f64>().map_err(|_| bad());
    Ok((
        name,
        hemotwin::posterior::prior::Prior::Normal {
            mean: number(mean)?,
            sd: number(sd)?,
        },
    ))
}

fn to_json<T: serde::Serialize>(value: &T) -> Result<String, String> {
    serde_json::to_string_pretty(value).map_err(|e| e.to_string())
}

fn run(cli: Cli) -> Result<String, String> {
    match cli.command {
        Command::Serve(config) => serve(config),
        Command::Worker(command) => {
            hemotwin::server::init_logging(&command.worker.log_format);
            runtime()?.block_on(async {
                let stop = hemotwin::server::termination_signal();
                hemotwin::server::run_worker(&command, stop)
                    .await
                    .map_err(|e| format!("{e:#}"))?;
                Ok(String::new())
            })
        }
        Command::Apikey { action } => runtime()?.block_on(async {
            let url = match &action {
                ApikeyAction::Create { database_url, .. }
                | ApikeyAction::List { database_url }
                | ApikeyAction::Revoke { database_url, .. } => database_url,
            };
            let pool = hemotwin::store::connect(url)
                .await
                .map_err(|e| format!("{e:#}"))?;
            use hemotwin::store::keys;
            match action {
                ApikeyAction::Create { role, label, .. } => {
                    keys::create(&pool, role, label.as_deref())
                        .await
                        .map_err(|e| e.to_string())
                }
                ApikeyAction::List { .. } => {
                    let list = keys::list(&pool).await.map_err(|e| e.to_string())?;
                    Ok(list
                        .iter()
                        .map(|k| {
                            format!(
                                "{}\t{}\t{}\tcreated {}\tlast used {}\t{}",
                                k.id,
                                k.role,
                                k.label.as_deref().unwrap_or("-"),
                                k.created_at,
                                k.last_used_at.as_deref().unwrap_or("never"),
                                k.revoked_at
                                    .as_deref()
                                    .map_or("active".to_string(), |t| format!("revoked {t}"))
                            )
                        })
                        .collect::<Vec<_>>()
                        .join("\n"))
                }
                ApikeyAction::Revoke { id, .. } => keys::revoke(&pool, id)
                    .await
                    .map(|k| format!("key {} ({}) revoked", k.id, k.role))
                    .map_err(|e| e.to_string()),
            }
        }),
        Command::Simulate {
            model,
            params,
            from_fit,
            changes,
            svg,
            points,
            cycles,
            from_valve_opening,
        } => {
            if let Some(path) = from_fit {
                let (circulation, fitted) = read_fit(&path)?;
                let changes = changes.into_iter().collect();
                let mut w =
                    hemotwin::analysis::whatif::what_if(circulation, &fitted, &changes, points)
                        .map_err(|e| e.to_string())?;
                w.fit = read_fit_trust(&path)?;
                if let Some(path) = svg {
                    let picture =
                        hemotwin::analysis::plots::what_if_plot(&w).map_err(|e| e.to_string())?;
                    std::fs::write(&path, picture)
                        .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
                }
                return to_json(&w);
            }
            let (Some(model), Some(params)) = (model, params) else {
                return Err("give --model and --params, or --from-fit".into());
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
            let sim = simulate(model.into(), &params, &opts).map_err(|e| e.to_string())?;
            to_json(&sim)
        }
        Command::Synth {
            model,
            params,
            points,
            noise,
            seed,
            height_cm,
            weight_kg,
            output,
        } => {
            let params: Params = read_json(&params)?;
            if !(noise.is_finite() && noise >= 0.0) {
                return Err(format!(
                    "--noise must be a non-negative number, got {noise}"
                ));
            }
            let m = synthetic_measurement(
                model.into(),
                &params,
                points,
                Noise { sd: noise, seed },
                height_cm,
                weight_kg,
            )
            .map_err(|e| e.to_string())?;
            let upload = hemotwin::upload::VisitUpload::of_cycle(
                &m,
                hemotwin::ingest::PressureKind::Aortic,
                &format!("synthetic, seed {seed}"),
            );
            let json = to_json(&upload)?;
            match output {
                Some(path) => {
                    std::fs::write(&path, json + "\n")
                        .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
                    Ok(String::new())
                }
                None => Ok(json),
            }
        }
        Command::Preprocess { raw } => {
            to_json(&preprocess_files(&raw.pressure, &raw.flow, &raw.cuff)?)
        }
        Command::Fit {
            model,
            input,
            raw,
            height_cm,
            weight_kg,
            pressure_kind,
            seed,
            first,
            second,
            objective,
        } => {
            let m = match (input, raw.pressure, raw.flow) {
                (Some(path), _, _) => read_upload(&path, height_cm)?,
                (None, Some(p), Some(q)) => prepare_upload(
                    &raw_upload(&p, &q, &raw.cuff, pressure_kind, weight_kg)?,
                    height_cm,
                    "the recordings",
                )?,
                _ => return Err("give --input, or --pressure and --flow".into()),
            };
            let opts = EstimationOptions {
                scheme: StartScheme::Paper2 {
                    first,
                    second,
                    spread: 0.1,
                },
                seed,
                objective: objective.into(),
                ..Default::default()
            };
            let fit = fit_visit(
                &m,
                model.into(),
                &opts,
                &hemotwin::progress::Progress::none(),
            )
            .map_err(|e| e.to_string())?;
            to_json(&fit)
        }
        Command::Profile {
            model,
            input,
            seed,
            svg,
        } => {
            let (m, circulation, opts, fit) = fit_input(&input, model, seed)?;
            let centre = fit.uncertainty.centre(&fit.estimate.params);
            let (spec, x) = hemotwin::fit::visit::fitted_likelihood(
                &m,
                circulation,
                Some(fit.likelihood.noise),
                &centre,
                &opts,
            )
            .map_err(|e| e.to_string())?;
            let profiles = hemotwin::fit::profile::profiles(
                &spec,
                m.pressure.len(),
                &x,
                &opts.trf,
                &hemotwin::progress::Progress::none(),
            )
            .map_err(|e| e.to_string())?;
            if let Some(path) = svg {
                let picture = hemotwin::analysis::plots::profiles_plot(&profiles)
                    .map_err(|e| e.to_string())?;
                std::fs::write(&path, picture)
                    .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
            }
            to_json(&serde_json::json!({
                "estimate": fit.estimate.params,
                "convergence": fit.convergence,
                "profiles": profiles,
            }))
        }
        Command::Posterior {
            model,
            input,
            seed,
            sampler_seed,
            chains,
            warmup,
            draws,
            priors,
        } => {
            let circulation: Circulation = model.into();
            let defaults = hemotwin::posterior::PosteriorOptions::for_model(circulation);
            let options = hemotwin::posterior::PosteriorOptions {
                chains,
                warmup: warmup.unwrap_or(defaults.warmup),
                draws: draws.unwrap_or(defaults.draws),
                seed: sampler_seed,
                priors: priors
                    .iter()
                    .map(|p| parse_prior(p))
                    .collect::<Result<_, _>>()?,
                ..defaults
            };
            let (m, circulation, opts, fit) = fit_input(&input, model, seed)?;
            let centre = fit.uncertainty.centre(&fit.estimate.params);
            let visit = hemotwin::posterior::FittedVisit {
                measurement: &m,
                circulation,
                noise: Some(fit.likelihood.noise),
                centre: &centre,
                local: Some(&fit.uncertainty),
            };
            let posterior = hemotwin::posterior::visit_posterior(
                &visit,
                &opts,
                &options,
                &hemotwin::progress::Progress::none(),
            )
            .map_err(|e| e.to_string())?;
            to_json(&serde_json::json!({
                "estimate": fit.estimate.params,
                "convergence": fit.convergence,
                "posterior": posterior,
            }))
        }
        Command::Sensitivity {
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
        } => {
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
                            .map_err(|e| format!("{}: uncertainty: {e}", path.display()))?;
                    study_setup(StudyCentre::Twin(circulation, estimate, &free), &choices)
                }
                (None, Some(model)) => {
                    let nominal = match params {
                        Some(path) => read_json(&path)?,
                        None => Params::PAPER1_TRUE,
                    };
                    study_setup(StudyCentre::Model(model.into(), nominal), &choices)
                }
                (None, None) => return Err("give --model or --from-fit".into()),
            }
            .map_err(|e| e.to_string())?;
            let report = model_sensitivity(&setup, &hemotwin::progress::Progress::none())
                .map_err(|e| e.to_string())?;
            to_json(&report)
        }
        Command::Ssrm {
            scenario,
            starts,
            seed,
            json,
            svg,
        } => {
            use hemotwin::analysis::ssrm::{SsrmSetup, ssrm, table};
            if starts == 0 {
                return Err("--starts must be at least 1".into());
            }
            let setup = SsrmSetup {
                seed,
                ..SsrmSetup::paper1(scenario, starts)
            };
            let report =
                ssrm(&setup, &hemotwin::progress::Progress::none()).map_err(|e| e.to_string())?;
            if let Some(path) = svg {
                let picture =
                    hemotwin::analysis::plots::ssrm_plot(&report).map_err(|e| e.to_string())?;
                std::fs::write(&path, picture)
                    .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
            }
            if json {
                to_json(&report)
            } else {
                Ok(table(&report))
            }
        }
        Command::Cohort {
            tag,
            statistic,
            database_url,
            model,
            pressure_kind,
            parameter,
            covariates,
            method,
            compare,
            estimates,
        } => {
            let query: Vec<(&str, String)> = [
                ("model", model.map(|m| Circulation::from(m).to_string())),
                ("pressure_kind", pressure_kind),
                ("parameter", parameter.map(|p| p.as_str().to_string())),
                ("covariates", covariates),
                ("method", method),
                ("compare", compare),
                ("estimates", estimates),
            ]
            .into_iter()
            .filter_map(|(name, value)| Some((name, value?)))
            .collect();
            let mut uri = format!("/v1/cohorts/{}/{}", percent_encode(&tag), statistic.path());
            for (i, (name, value)) in query.iter().enumerate() {
                uri.push(if i == 0 { '?' } else { '&' });
                uri.push_str(&format!("{name}={}", percent_encode(value)));
            }
            if let Some(path) = sqlite_file(&database_url)
                && !path.exists()
            {
                return Err(format!("no database at {}", path.display()));
            }
            runtime()?.block_on(async {
                let pool = hemotwin::store::connect(&database_url)
                    .await
                    .map_err(|e| format!("{e:#}"))?;
                let (status, body) = hemotwin::api::answer_cohort_query(pool, &uri)
                    .await
                    .map_err(|e| format!("{e:#}"))?;
                // The API's body as it is: parsing and printing it again could move a
                // float by one unit in the last place.
                let text = String::from_utf8(body).map_err(|e| e.to_string())?;
                if status.is_success() {
                    Ok(text)
                } else {
                    let problem: serde_json::Value =
                        serde_json::from_str(&text).map_err(|e| e.to_string())?;
                    Err(problem_text(&problem))
                }
            })
        }
        Command::Export {
            database_url,
            output,
        } => runtime()?.block_on(async {
            if let Some(path) = sqlite_file(&database_url)
                && !path.exists()
            {
                return Err(format!("no database at {}", path.display()));
            }
            let pool = hemotwin::store::connect(&database_url)
                .await
                .map_err(|e| format!("{e:#}"))?;
            let counts = match &output {
                Some(path) => {
                    let file = std::fs::File::create(path)
                        .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
                    let mut out = std::io::BufWriter::new(file);
                    hemotwin::store::transfer::export(&pool, &mut out).await
                }
                None => {
                    let mut out = std::io::BufWriter::new(std::io::stdout().lock());
                    hemotwin::store::transfer::export(&pool, &mut out).await
                }
            }
            .map_err(|e| format!("{e:#}"))?;
            eprintln!("hemotwin: exported {}", counts_text(&counts));
            Ok(String::new())
        }),
        Command::Import {
            database_url,
            input,
        } => runtime()?.block_on(async {
            let pool = hemotwin::store::connect(&database_url)
                .await
                .map_err(|e| format!("{e:#}"))?;
            let counts = match &input {
                Some(path) => {
                    let file = std::fs::File::open(path)
                        .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
                    hemotwin::store::transfer::import(&pool, std::io::BufReader::new(file)).await
                }
                None => hemotwin::store::transfer::import(&pool, std::io::stdin().lock()).await,
            }
            .map_err(|e| format!("{e:#}"))?;
            Ok(format!("hemotwin: imported {}", counts_text(&counts)))
        }),
        Command::Bench {
            queue: Some(url),
            json,
            ..
        } => runtime()?.block_on(async {
            let pool = hemotwin::store::connect(&url)
                .await
                .map_err(|e| format!("{e:#}"))?;
            let timings = hemotwin::bench::queue(&pool, 10_000, 1000, 4)
                .await
                .map_err(|e| format!("{e:#}"))?;
            if json {
                to_json(&serde_json::json!({"timings": timings}))
            } else {
                Ok(hemotwin::bench::format_report(&timings, &[]))
            }
        }),
        Command::Bench {
            quick,
            json,
            queue: None,
        } => {
            // Memory first, while the process holds little else.
            let memory = hemotwin::bench::memory();
            let timings = hemotwin::bench::run(quick);
            if json {
                to_json(&serde_json::json!({"timings": timings, "memory": memory}))
            } else {
                Ok(hemotwin::bench::format_report(&timings, &memory))
            }
        }
    }
}

/// `3 participants, 6 measurements, …`.
fn counts_text(counts: &hemotwin::store::transfer::Counts) -> String {
    let mut merged: Vec<(&str, u64)> = Vec::new();
    for &(table, n) in counts {
        match merged.iter_mut().find(|(t, _)| *t == table) {
            Some((_, total)) => *total += n,
            None => merged.push((table, n)),
        }
    }
    merged
        .iter()
        .map(|(table, n)| format!("{n} {table}"))
        .collect::<Vec<_>>()
        .join(", ")
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(out) => {
            if !out.is_empty() {
                println!("{}", out.trim_end());
            }
            ExitCode::SUCCESS
        }
        Err(reason) => {
            eprintln!("hemotwin: {}", reason.replace('\n', " "));
            ExitCode::FAILURE
        }
    }
}
