//! `fit`, `profile`, `posterior` and `preprocess`: one visit on the command line, read as
//! the API reads it ([`hemotwin::upload`]).

use super::Model;
use super::{read_text, to_json, write_file};
use anyhow::Context;
use hemotwin::fit::estimate::{EstimationOptions, StartScheme};
use hemotwin::fit::{Measurement, fit_visit};
use hemotwin::ingest::Signal;
use hemotwin::model::Circulation;
use std::path::{Path, PathBuf};

/// What a visit's fit maximises.
#[derive(Clone, Copy, clap::ValueEnum)]
pub enum ObjectiveArg {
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

/// The arguments of `hemotwin fit`.
#[derive(clap::Args)]
pub struct FitArgs {
    /// Which model: the closed or the open loop.
    #[arg(long, value_enum)]
    pub model: Model,
    /// The visit as the API takes it (`docs/example-visit.json`; the upload of
    /// `POST /v1/participants/{id}/measurements`).
    #[arg(
        long,
        required_unless_present_any = ["pressure", "wfdb", "fhir"],
        conflicts_with_all = ["pressure", "wfdb"]
    )]
    pub input: Option<PathBuf>,
    /// Or FHIR R4 observations (a Bundle, or one Observation with components), read as
    /// the API reads its `fhir` part, with the visit's other fields in `--metadata`.
    #[arg(long, requires = "metadata", conflicts_with_all = ["input", "pressure", "wfdb"])]
    pub fhir: Option<PathBuf>,
    /// The metadata of `--fhir`: the API's `metadata` part (the upload's fields but
    /// those the observations give, plus `pressure_kind`).
    #[arg(long, requires = "fhir")]
    pub metadata: Option<PathBuf>,
    /// Or raw recordings with their cuff values, uploaded as the API's multipart form.
    #[command(flatten)]
    pub raw: OptionalRawInput,
    /// Height, cm, where the upload states none.
    #[arg(long, default_value_t = DEFAULT_HEIGHT_CM)]
    pub height_cm: f64,
    /// Weight, kg (with raw recordings).
    #[arg(long, default_value_t = 75.0)]
    pub weight_kg: f64,
    /// Kind of the pressure recording (with raw recordings).
    #[arg(long, value_enum, default_value = "carotid")]
    pub pressure_kind: PressureKindArg,
    /// Turn the finger pressure cycle into an aortic one by the radial or the brachial
    /// generalised transfer function (with raw recordings; an upload JSON says it as
    /// its `transfer`).
    #[arg(long, value_enum, conflicts_with = "input")]
    pub transfer: Option<TransferArg>,
    /// Seed of the start generator.
    #[arg(long, default_value_t = 112233)]
    pub seed: u64,
    /// Starts of the first (uniform) stage.
    #[arg(long, default_value_t = 30)]
    pub first: usize,
    /// Starts of the second stage (±10 % around the best first start).
    #[arg(long, default_value_t = 20)]
    pub second: usize,
    /// What the estimate maximises: the likelihood, or paper 2's cost (to reproduce
    /// the thesis; the uncertainty is the likelihood's either way).
    #[arg(long, value_enum, default_value = "likelihood")]
    pub objective: ObjectiveArg,
}

/// A fitted visit, for the commands that analyse a fit (`profile`, `posterior`).
#[derive(clap::Args)]
pub struct FittedInput {
    /// Which model: the closed or the open loop.
    #[arg(long, value_enum)]
    pub model: Model,
    /// The visit's upload JSON, as for `fit` (height 175 cm where it states none).
    #[arg(long)]
    pub input: PathBuf,
    /// Seed of the fit's start generator.
    #[arg(long, default_value_t = 112233)]
    pub seed: u64,
}

/// The arguments of `hemotwin profile`.
#[derive(clap::Args)]
pub struct ProfileArgs {
    #[command(flatten)]
    pub visit: FittedInput,
    /// Also draw the profiles into this SVG file.
    #[arg(long)]
    pub svg: Option<PathBuf>,
}

/// The arguments of `hemotwin posterior`.
#[derive(clap::Args)]
pub struct PosteriorArgs {
    #[command(flatten)]
    pub visit: FittedInput,
    /// Seed of the sampler: the same seed gives the same draws.
    #[arg(long, default_value_t = 0)]
    pub sampler_seed: u64,
    /// Chains, run in parallel.
    #[arg(long, default_value_t = 4)]
    pub chains: usize,
    /// Warm-up iterations per chain.
    #[arg(long)]
    pub warmup: Option<usize>,
    /// Draws per chain after warm-up, at most: the chains stop as soon as they make a
    /// reliable run (looked at after 100 draws per chain, then every 50).
    #[arg(long)]
    pub draws: Option<usize>,
    /// Make every draw of `--draws`, without stopping once the run is reliable.
    #[arg(long)]
    pub all_draws: bool,
    /// A normal prior, `NAME=MEAN,SD` (e.g. `c_sv=20,5`), truncated to the box;
    /// repeatable. The others are uniform on their box.
    #[arg(long = "prior", value_name = "NAME=MEAN,SD")]
    pub priors: Vec<String>,
}

/// The arguments of `hemotwin preprocess`.
#[derive(clap::Args)]
pub struct PreprocessArgs {
    #[command(flatten)]
    pub raw: OptionalRawInput,
}

/// Raw recordings (CSV files or a WFDB record) and the cuff values that calibrate
/// them; for `fit`, `--input` may be given instead.
#[derive(clap::Args, Clone, Debug)]
pub struct OptionalRawInput {
    /// Pressure recording CSV.
    #[arg(long, requires = "flow")]
    pressure: Option<PathBuf>,
    /// Flow recording CSV.
    #[arg(long, requires = "pressure")]
    flow: Option<PathBuf>,
    /// WFDB record: its path without `.hea` (the signal files beside it), instead of
    /// the CSVs.
    #[arg(long, value_name = "PATH/RECORD", conflicts_with_all = ["pressure", "flow"],
          requires_all = ["pressure_signal", "flow_signal"])]
    wfdb: Option<PathBuf>,
    /// The pressure signal's description in the WFDB header (e.g. `ABP`).
    #[arg(long, requires = "wfdb")]
    pressure_signal: Option<String>,
    /// The flow signal's description in the WFDB header.
    #[arg(long, requires = "wfdb")]
    flow_signal: Option<String>,
    #[command(flatten)]
    cuff: Cuff,
}

#[derive(clap::Args, Clone, Debug)]
pub struct Cuff {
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

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum TransferArg {
    RadialToAortic,
    BrachialToAortic,
}

impl From<TransferArg> for hemotwin::ingest::transfer::Transfer {
    fn from(t: TransferArg) -> Self {
        match t {
            TransferArg::RadialToAortic => Self::RadialToAortic,
            TransferArg::BrachialToAortic => Self::BrachialToAortic,
        }
    }
}

/// Height assumed where an upload states none, cm.
const DEFAULT_HEIGHT_CM: f64 = 175.0;

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum PressureKindArg {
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

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum ModeArg {
    Average,
    FirstClean,
}

impl From<ModeArg> for hemotwin::ingest::prepare::CycleMode {
    fn from(mode: ModeArg) -> Self {
        match mode {
            ModeArg::Average => hemotwin::ingest::prepare::CycleMode::Average,
            ModeArg::FirstClean => hemotwin::ingest::prepare::CycleMode::FirstClean,
        }
    }
}

/// The recordings of `raw` (CSV files, read with gaps allowed, or a WFDB record)
/// preprocessed with its cuff values.
fn preprocess_recordings(
    raw: &OptionalRawInput,
) -> anyhow::Result<hemotwin::ingest::prepare::Prepared> {
    use hemotwin::ingest::{csv::read_recording, cycles::DetectionSettings, prepare};
    let read = |path: &Path, column: Option<&str>| -> anyhow::Result<_> {
        let (recording, _) = read_recording(&read_text(path)?, column)
            .with_context(|| path.display().to_string())?;
        Ok(recording)
    };
    let cuff = &raw.cuff;
    let (p, q) = match (&raw.pressure, &raw.flow, &raw.wfdb) {
        (Some(p), Some(q), _) => (
            read(p, cuff.pressure_column.as_deref())?,
            read(q, cuff.flow_column.as_deref())?,
        ),
        _ => match raw_signals(raw)? {
            Some((p, q)) => (p.recording(), q.recording()),
            None => anyhow::bail!("give --pressure and --flow, or --wfdb"),
        },
    };
    let calibration = prepare::Calibration {
        abpm_awake: cuff.sbp.zip(cuff.dbp),
        office: cuff.office_sbp.zip(cuff.office_dbp),
        sv_4d: cuff.sv,
        sv_lvot: cuff.sv_lvot,
    };
    Ok(prepare::prepare(
        &p,
        &q,
        &calibration,
        cuff.mode.into(),
        100,
        &DetectionSettings::default(),
    )?)
}

/// The visit upload at `path`, prepared as the API prepares it (a participant of
/// `height_cm` where it states no height).
fn read_upload(path: &Path, height_cm: f64) -> anyhow::Result<Measurement> {
    let upload = hemotwin::upload::parts::from_json(&read_text(path)?).map_err(|p| {
        anyhow::anyhow!(
            "{}: {}",
            path.display(),
            hemotwin::upload::problems_text(&[p])
        )
    })?;
    prepare_upload(&upload, height_cm, &path.display().to_string())
}

/// The visit of the FHIR file `fhir` and the metadata file `metadata`, read as the API
/// reads its `fhir` and `metadata` parts (for no participant: the observations' subject
/// is not checked), prepared for a participant of `height_cm`.
fn read_fhir_upload(fhir: &Path, metadata: &Path, height_cm: f64) -> anyhow::Result<Measurement> {
    let recordings = hemotwin::upload::parts::Recordings::Fhir {
        text: &read_text(fhir)?,
        participant: None,
    };
    let upload = hemotwin::upload::parts::from_parts(Some(&read_text(metadata)?), recordings)
        .map_err(|p| {
            anyhow::anyhow!(
                "{}: {}",
                fhir.display(),
                hemotwin::upload::problems_text(&[p])
            )
        })?;
    prepare_upload(&upload, height_cm, &fhir.display().to_string())
}

/// `upload` prepared, its problems in one line after `source`.
fn prepare_upload(
    upload: &hemotwin::upload::VisitUpload,
    height_cm: f64,
    source: &str,
) -> anyhow::Result<Measurement> {
    upload
        .prepare(height_cm)
        .map(|v| v.measurement)
        .map_err(|p| anyhow::anyhow!("{source}: {}", hemotwin::upload::problems_text(&p)))
}

/// The pressure and flow signals of the recordings `raw` names (CSV files or a WFDB
/// record), read as the API reads its multipart parts; `None` without recordings.
fn raw_signals(raw: &OptionalRawInput) -> anyhow::Result<Option<(Signal, Signal)>> {
    let csv = |path: &Path, column: Option<&str>| -> anyhow::Result<Signal> {
        hemotwin::upload::parts::csv_signal("recording", &read_text(path)?, column)
            .map_err(|p| anyhow::anyhow!("{}: {}", path.display(), p.message))
    };
    match (&raw.pressure, &raw.flow, &raw.wfdb) {
        (Some(p), Some(q), _) => Ok(Some((
            csv(p, raw.cuff.pressure_column.as_deref())?,
            csv(q, raw.cuff.flow_column.as_deref())?,
        ))),
        (_, _, Some(record)) => {
            let (pressure, flow) = raw
                .pressure_signal
                .as_deref()
                .zip(raw.flow_signal.as_deref())
                .context("give --pressure-signal and --flow-signal with --wfdb")?;
            let record_path = record.display().to_string();
            let wfdb = read_wfdb(record)?;
            let read = |name: &str, quantity| {
                wfdb.signal("record", name, quantity)
                    .map_err(|p| anyhow::anyhow!("{record_path}: {}", p.message))
            };
            use hemotwin::ingest::wfdb::Quantity;
            Ok(Some((
                read(pressure, Quantity::Pressure)?,
                read(flow, Quantity::Flow)?,
            )))
        }
        _ => Ok(None),
    }
}

/// The WFDB record at `record` (`record.hea` and the signal files it names, in the
/// same directory).
fn read_wfdb(record: &Path) -> anyhow::Result<hemotwin::upload::parts::WfdbRecord> {
    let header_path = record.with_extension("hea");
    let header = read_text(&header_path)?;
    let names = hemotwin::ingest::wfdb::signal_files(&header)
        .with_context(|| header_path.display().to_string())?;
    let dir = record.parent().unwrap_or(Path::new("."));
    let files = names
        .into_iter()
        .map(|name| {
            let path = dir.join(&name);
            let bytes =
                std::fs::read(&path).with_context(|| format!("cannot read {}", path.display()))?;
            Ok((name, bytes))
        })
        .collect::<anyhow::Result<_>>()?;
    Ok(hemotwin::upload::parts::WfdbRecord { header, files })
}

/// The upload the API's multipart form would carry for the recorded `pressure` and
/// `flow` signals and the cuff values of `cuff`.
fn raw_upload(
    (pressure, flow): (Signal, Signal),
    cuff: &Cuff,
    (kind, transfer): (PressureKindArg, Option<TransferArg>),
    weight_kg: f64,
) -> anyhow::Result<hemotwin::upload::VisitUpload> {
    use hemotwin::upload::{BpSource, CuffReadings, SvSource, VisitUpload};
    let ((sbp, dbp), bp_source) =
        match (cuff.sbp.zip(cuff.dbp), cuff.office_sbp.zip(cuff.office_dbp)) {
            (Some(bp), _) => (bp, BpSource::AbpmAwake),
            (None, Some(bp)) => (bp, BpSource::Office),
            (None, None) => {
                anyhow::bail!("give --sbp and --dbp (awake ABPM) or --office-sbp and --office-dbp")
            }
        };
    let (sv, sv_source) = match (cuff.sv, cuff.sv_lvot) {
        (Some(sv), _) => (sv, SvSource::FourD),
        (None, Some(sv)) => (sv, SvSource::Lvot),
        (None, None) => anyhow::bail!("give --sv (4D flow) or --sv-lvot (LVOT Doppler)"),
    };
    let mut upload = VisitUpload::of_recordings(
        "command line",
        weight_kg,
        CuffReadings {
            sbp,
            dbp,
            bp_source,
            sv,
            sv_source,
        },
        (kind.into(), pressure),
        flow,
        cuff.mode.into(),
    );
    upload.transfer = transfer.map(Into::into);
    Ok(upload)
}

/// The visit upload of `visit` fitted with its model by the default heuristic seeded
/// with its seed, for the commands that analyse a fit (`profile`, `posterior`).
fn fit_input(
    visit: &FittedInput,
) -> anyhow::Result<(
    Measurement,
    Circulation,
    EstimationOptions,
    hemotwin::fit::VisitFit,
)> {
    let m = read_upload(&visit.input, DEFAULT_HEIGHT_CM)?;
    let circulation: Circulation = visit.model.into();
    let opts = EstimationOptions {
        seed: visit.seed,
        ..Default::default()
    };
    let fit = fit_visit(
        &m,
        circulation,
        &opts,
        &hemotwin::progress::Progress::none(),
    )?;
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

/// `hemotwin fit`.
pub fn fit(args: FitArgs) -> anyhow::Result<String> {
    let FitArgs {
        model,
        input,
        fhir,
        metadata,
        raw,
        height_cm,
        weight_kg,
        pressure_kind,
        transfer,
        seed,
        first,
        second,
        objective,
    } = args;
    let m = match (input, raw_signals(&raw)?) {
        (Some(path), _) => read_upload(&path, height_cm)?,
        (None, _) if fhir.is_some() => {
            let (fhir, metadata) = fhir.zip(metadata).context("give --metadata with --fhir")?;
            read_fhir_upload(&fhir, &metadata, height_cm)?
        }
        (None, Some(signals)) => prepare_upload(
            &raw_upload(signals, &raw.cuff, (pressure_kind, transfer), weight_kg)?,
            height_cm,
            "the recordings",
        )?,
        (None, None) => anyhow::bail!("give --input, --pressure and --flow, or --wfdb"),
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
    )?;
    to_json(&fit)
}

/// `hemotwin profile`.
pub fn profile(args: ProfileArgs) -> anyhow::Result<String> {
    let ProfileArgs { visit, svg } = args;
    let (m, circulation, opts, fit) = fit_input(&visit)?;
    let centre = fit.uncertainty.centre(&fit.estimate.params);
    let (spec, x) = hemotwin::fit::visit::fitted_likelihood(
        &m,
        circulation,
        Some(fit.likelihood.noise),
        &centre,
        &opts,
    )?;
    let profiles = hemotwin::fit::profile::profiles(
        &spec,
        m.pressure.len(),
        &x,
        &opts.trf,
        &hemotwin::progress::Progress::none(),
    )?;
    if let Some(path) = svg {
        let picture = hemotwin::analysis::plots::profiles_plot(&profiles)?;
        write_file(&path, picture)?;
    }
    to_json(&serde_json::json!({
        "estimate": fit.estimate.params,
        "convergence": fit.convergence,
        "profiles": profiles,
    }))
}

/// `hemotwin posterior`.
pub fn posterior(args: PosteriorArgs) -> anyhow::Result<String> {
    let PosteriorArgs {
        visit: input,
        sampler_seed,
        chains,
        warmup,
        draws,
        all_draws,
        priors,
    } = args;
    let defaults = hemotwin::posterior::PosteriorOptions::for_model(input.model.into());
    let options = hemotwin::posterior::PosteriorOptions {
        chains,
        warmup: warmup.unwrap_or(defaults.warmup),
        draws: draws.unwrap_or(defaults.draws),
        stop_when_reliable: !all_draws,
        seed: sampler_seed,
        priors: priors
            .iter()
            .map(|p| parse_prior(p))
            .collect::<Result<_, _>>()
            .map_err(anyhow::Error::msg)?,
        ..defaults
    };
    let (m, circulation, opts, fit) = fit_input(&input)?;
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
    )?;
    to_json(&serde_json::json!({
        "estimate": fit.estimate.params,
        "convergence": fit.convergence,
        "posterior": posterior,
    }))
}

/// `hemotwin preprocess`.
pub fn preprocess(args: PreprocessArgs) -> anyhow::Result<String> {
    to_json(&preprocess_recordings(&args.raw)?)
}
