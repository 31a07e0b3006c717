//! One visit as hemotwin takes it, and the one path from it to what a fit uses.
//!
//! [`VisitUpload`] is the upload of `POST /v1/participants/{id}/measurements` (JSON, or
//! built from multipart CSV parts by [`parts`]), of `hemotwin fit --input` and of the
//! command line's recording flags: a visit's cuff pressures and stroke volume with their
//! sources, optional stated errors, and its pressure and flow either as one ready cycle
//! or as raw recordings to preprocess ([`crate::ingest::prepare`]).
//! [`VisitUpload::prepare`] is the only place that checks it, fills the measurement
//! errors its sources imply and turns it into a [`PreparedVisit`]; it reports every
//! problem at once, each naming the JSON field to fix. The API answers them as its 422,
//! the command line prints them. `docs/architecture.md` draws the path.

pub mod parts;

use crate::fit::likelihood::MvpAssumption;
use crate::fit::setup::{Limit, limits};
use crate::fit::{CuffErrors, Measurement};
use crate::ingest::prepare::{Calibration, CycleMode, Prepared, PreprocessError, PreprocessReport};
use crate::ingest::transfer::{Transfer, TransferReport};
use crate::ingest::{PressureKind, Signal, cycles::DetectionSettings};
use crate::model::Circulation;
use serde::{Deserialize, Serialize};

/// Samples per waveform given to the fit (the thesis' 100 per cycle).
pub const FIT_SAMPLES: usize = 100;

/// Where the cuff pressures come from.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum BpSource {
    /// The awake mean of ambulatory monitoring.
    AbpmAwake,
    /// Office readings.
    Office,
}

impl BpSource {
    /// Default measurement errors (SBP, DBP), mmHg: the awake ABPM mean averages some
    /// twenty readings (3 and 2 mmHg); an office value is one or a few readings, whose
    /// device error alone may be 5 ± 8 mmHg under the validation standards (6 and 4).
    pub fn default_sd(self) -> (f64, f64) {
        match self {
            BpSource::AbpmAwake => (3.0, 2.0),
            BpSource::Office => (6.0, 4.0),
        }
    }
}

/// Where the stroke volume comes from.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq, Eq)]
pub enum SvSource {
    /// 4D flow MRI.
    #[serde(rename = "4d")]
    FourD,
    /// LVOT Doppler echocardiography.
    #[serde(rename = "lvot")]
    Lvot,
}

impl SvSource {
    /// Default relative measurement error of the stroke volume: 5 % by 4D flow MRI, 10 %
    /// by LVOT Doppler (the outflow-tract diameter enters squared).
    pub fn default_relative_sd(self) -> f64 {
        match self {
            SvSource::FourD => 0.05,
            SvSource::Lvot => 0.10,
        }
    }
}

/// The pressure signal: one cycle from the systolic upstroke, or a raw recording.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PressureInput {
    /// Where it was measured.
    pub kind: PressureKind,
    /// Values, mmHg (calibrated to the cuff when preprocessed).
    pub samples: Vec<f64>,
    /// Sampling rate, Hz (uniform samples from t = 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sampling_rate_hz: Option<f64>,
    /// Explicit sample times, s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub times_s: Option<Vec<f64>>,
}

impl PressureInput {
    /// The pressure as a [`Signal`].
    pub fn signal(&self) -> Signal {
        Signal {
            samples: self.samples.clone(),
            sampling_rate_hz: self.sampling_rate_hz,
            times_s: self.times_s.clone(),
        }
    }
}

/// How raw recordings are turned into one cycle.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq, Eq)]
#[serde(deny_unknown_fields)]
pub struct Preprocessing {
    /// Average the clean beats (carotid) or take the first clean one (finger).
    pub mode: CycleMode,
}

/// One visit as uploaded (the API's `MeasurementInput`).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct VisitUpload {
    /// Day of the visit, `YYYY-MM-DD`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub measured_on: Option<String>,
    /// Or a label such as `baseline` or `week 6`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub day_label: Option<String>,
    /// Body weight, kg.
    pub weight_kg: f64,
    /// Height, cm (the participant's when absent).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub height_cm: Option<f64>,
    /// Brachial systolic pressure, mmHg.
    pub sbp: f64,
    /// Brachial diastolic pressure, mmHg.
    pub dbp: f64,
    /// Where `sbp` and `dbp` come from.
    pub bp_source: BpSource,
    /// Stroke volume, mL.
    pub sv: f64,
    /// Where `sv` comes from.
    pub sv_source: SvSource,
    /// Measurement error (standard deviation) of `sbp`, mmHg; by `bp_source` if absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sbp_sd: Option<f64>,
    /// Of `dbp`, mmHg.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dbp_sd: Option<f64>,
    /// Of `sv`, mL; by `sv_source` if absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sv_sd: Option<f64>,
    /// The closed loop's assumed mean venous pressure, mmHg (6 if absent).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mvp: Option<f64>,
    /// Its standard deviation, mmHg (2 if absent).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mvp_sd: Option<f64>,
    /// Resting heart rate, beats per minute (stored, not fitted).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub heart_rate: Option<f64>,
    /// Maximal oxygen uptake, mL/kg/min (stored, not fitted).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vo2max: Option<f64>,
    /// Measured end-systolic volume, mL (for the conventional E_max).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub esv: Option<f64>,
    /// The pressure signal.
    pub pressure: PressureInput,
    /// The flow signal, mL/s.
    pub flow: Signal,
    /// Models to fit (both when absent).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub models: Option<Vec<Circulation>>,
    /// Present when `pressure` and `flow` are raw multi-cycle recordings.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub preprocessing: Option<Preprocessing>,
    /// Turn a peripheral (finger) pressure cycle into an aortic one before the fits
    /// ([`crate::ingest::transfer`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub transfer: Option<Transfer>,
}

/// One thing wrong with an upload: the JSON path of the field and what to fix.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FieldProblem {
    /// JSON path, e.g. `sbp` or `pressure.samples[3]`.
    pub field: String,
    /// What is wrong and how to fix it.
    pub message: String,
}

impl FieldProblem {
    /// A problem with `field`.
    pub fn new(field: impl Into<String>, message: impl Into<String>) -> FieldProblem {
        FieldProblem {
            field: field.into(),
            message: message.into(),
        }
    }
}

/// The problems of an upload as one line, `field: message; field: message`.
pub fn problems_text(problems: &[FieldProblem]) -> String {
    problems
        .iter()
        .map(|p| format!("{}: {}", p.field, p.message))
        .collect::<Vec<_>>()
        .join("; ")
}

/// What a job needs from a stored visit: the cycle and cuff data the fit uses, and the
/// measured end-systolic volume (for the conventional E_max).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PreparedVisit {
    /// The fit's input.
    pub measurement: Measurement,
    /// End-systolic volume, mL, if measured.
    pub esv: Option<f64>,
    /// What preprocessing did, when raw recordings were uploaded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub preprocessing: Option<PreprocessReport>,
    /// What the transfer to central pressure did, when the upload asked for it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub transfer: Option<TransferReport>,
}

/// Upload-only values: stored with the visit, not fitted.
mod upload_limits {
    use super::Limit;
    pub const HEART_RATE: Limit = Limit {
        lower: 20.0,
        upper: 250.0,
        lower_open: false,
        unit: "bpm",
    };
    pub const VO2MAX: Limit = Limit {
        lower: 5.0,
        upper: 100.0,
        lower_open: false,
        unit: "mL/kg/min",
    };
    pub const ESV: Limit = Limit {
        lower: 1.0,
        upper: 500.0,
        lower_open: false,
        unit: "mL",
    };
}

/// A visit's cuff pressures and stroke volume, with their sources.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CuffReadings {
    /// Brachial systolic pressure, mmHg.
    pub sbp: f64,
    /// Brachial diastolic pressure, mmHg.
    pub dbp: f64,
    /// Where they come from.
    pub bp_source: BpSource,
    /// Stroke volume, mL.
    pub sv: f64,
    /// Where it comes from.
    pub sv_source: SvSource,
}

impl VisitUpload {
    /// The upload of raw recordings, as the multipart form carries them: `pressure` (of
    /// `kind`) and `flow`, cut into one cycle by `mode` and calibrated to `cuff`, for a
    /// participant of `weight_kg`, labelled `day_label`; errors by source, the
    /// participant's height.
    pub fn of_recordings(
        day_label: &str,
        weight_kg: f64,
        cuff: CuffReadings,
        (kind, pressure): (PressureKind, Signal),
        flow: Signal,
        mode: CycleMode,
    ) -> VisitUpload {
        VisitUpload {
            measured_on: None,
            day_label: Some(day_label.to_string()),
            weight_kg,
            height_cm: None,
            sbp: cuff.sbp,
            dbp: cuff.dbp,
            bp_source: cuff.bp_source,
            sv: cuff.sv,
            sv_source: cuff.sv_source,
            sbp_sd: None,
            dbp_sd: None,
            sv_sd: None,
            mvp: None,
            mvp_sd: None,
            heart_rate: None,
            vo2max: None,
            esv: None,
            pressure: PressureInput {
                kind,
                samples: pressure.samples,
                sampling_rate_hz: pressure.sampling_rate_hz,
                times_s: pressure.times_s,
            },
            flow,
            models: None,
            preprocessing: Some(Preprocessing { mode }),
            transfer: None,
        }
    }

    /// The upload of a ready cycle `m` (a synthetic visit, say) of pressure `kind`,
    /// labelled `day_label`, whose errors are stated as `m` has them
    /// ([`CuffErrors::DEFAULT`] when it has none): it prepares back to `m`'s values.
    pub fn of_cycle(m: &Measurement, kind: PressureKind, day_label: &str) -> VisitUpload {
        let rate = m.pressure.len() as f64 / m.period;
        let cuff = m.cuff_sd.unwrap_or(CuffErrors::DEFAULT);
        VisitUpload {
            measured_on: None,
            day_label: Some(day_label.to_string()),
            weight_kg: m.weight_kg,
            height_cm: Some(m.height_cm),
            sbp: m.sbp,
            dbp: m.dbp,
            bp_source: BpSource::AbpmAwake,
            sv: m.sv,
            sv_source: SvSource::FourD,
            sbp_sd: Some(cuff.sbp),
            dbp_sd: Some(cuff.dbp),
            sv_sd: Some(cuff.sv),
            mvp: m.mvp.map(|a| a.mean),
            mvp_sd: m.mvp.map(|a| a.sd),
            heart_rate: None,
            vo2max: None,
            esv: None,
            pressure: PressureInput {
                kind,
                samples: m.pressure.clone(),
                sampling_rate_hz: Some(rate),
                times_s: None,
            },
            flow: Signal {
                samples: m.flow.clone(),
                sampling_rate_hz: Some(m.flow.len() as f64 / m.period),
                times_s: None,
            },
            models: None,
            preprocessing: None,
            transfer: None,
        }
    }

    /// The models to fit: each once, open before closed, all of them when none is named.
    pub fn models(&self) -> Vec<Circulation> {
        [Circulation::Open, Circulation::Closed]
            .into_iter()
            .filter(|c| self.models.as_ref().is_none_or(|m| m.contains(c)))
            .collect()
    }

    /// Check the upload, preprocess raw recordings and fill the measurement errors by
    /// source; a participant of `default_height_cm` when the upload states no height.
    /// Every problem found is returned at once.
    pub fn prepare(&self, default_height_cm: f64) -> Result<PreparedVisit, Vec<FieldProblem>> {
        let pressure = self.pressure.signal();
        let problems = self.problems(&pressure);
        if !problems.is_empty() {
            return Err(problems);
        }
        let height_cm = self.height_cm.unwrap_or(default_height_cm);
        let (mut measurement, preprocessing) = match self.preprocessing {
            None => (self.single_cycle(&pressure, height_cm), None),
            Some(p) => {
                let prepared = self.preprocess(&pressure, p.mode)?;
                (
                    from_prepared(&prepared, height_cm, self.weight_kg),
                    Some(prepared.report),
                )
            }
        };
        let transfer = self.transfer.map(|t| to_central(t, &mut measurement));
        self.state_errors(&mut measurement);
        measurement
            .validate()
            .map_err(|e| vec![FieldProblem::new(e.field, e.reason)])?;
        Ok(PreparedVisit {
            measurement,
            esv: self.esv,
            preprocessing,
            transfer,
        })
    }

    /// The measurement of an upload that is one cycle already: both signals resampled to
    /// the fit's grid over the pressure's duration.
    fn single_cycle(&self, pressure: &Signal, height_cm: f64) -> Measurement {
        cycle_measurement(
            pressure.duration(),
            pressure.resample(FIT_SAMPLES),
            self.flow.resample(FIT_SAMPLES),
            (self.sbp, self.dbp, self.sv),
            height_cm,
            self.weight_kg,
        )
    }

    /// Raw recordings turned into one calibrated cycle (`crate::ingest::prepare`); a failure
    /// names the signal, or `sbp` when the cuff values cannot calibrate it.
    fn preprocess(
        &self,
        pressure: &Signal,
        mode: CycleMode,
    ) -> Result<crate::ingest::prepare::Prepared, Vec<FieldProblem>> {
        crate::ingest::prepare::prepare(
            &pressure.recording(),
            &self.flow.recording(),
            &self.calibration(),
            mode,
            FIT_SAMPLES,
            &DetectionSettings::default(),
        )
        .map_err(|e| {
            let field = match e {
                PreprocessError::Pressure(_) => "pressure",
                PreprocessError::Flow(_) => "flow",
                PreprocessError::Calibration(_) => "sbp",
            };
            vec![FieldProblem::new(field, e.to_string())]
        })
    }

    /// The stated measurement errors, or their defaults by source, and the MVP
    /// pseudo-measurement where the upload states one (`docs/uncertainty.md`).
    fn state_errors(&self, measurement: &mut Measurement) {
        let (sbp_sd, dbp_sd) = self.bp_source.default_sd();
        measurement.cuff_sd = Some(CuffErrors {
            sbp: self.sbp_sd.unwrap_or(sbp_sd),
            dbp: self.dbp_sd.unwrap_or(dbp_sd),
            sv: self
                .sv_sd
                .unwrap_or(self.sv_source.default_relative_sd() * measurement.sv),
        });
        if self.mvp.is_some() || self.mvp_sd.is_some() {
            let default = MvpAssumption::DEFAULT;
            measurement.mvp = Some(MvpAssumption {
                mean: self.mvp.unwrap_or(default.mean),
                sd: self.mvp_sd.unwrap_or(default.sd),
            });
        }
    }

    /// The cuff values as preprocessing calibrates to them.
    fn calibration(&self) -> Calibration {
        let bp = Some((self.sbp, self.dbp));
        Calibration {
            abpm_awake: bp.filter(|_| self.bp_source == BpSource::AbpmAwake),
            office: bp.filter(|_| self.bp_source == BpSource::Office),
            sv_4d: Some(self.sv).filter(|_| self.sv_source == SvSource::FourD),
            sv_lvot: Some(self.sv).filter(|_| self.sv_source == SvSource::Lvot),
        }
    }

    /// Everything wrong with the upload (its `pressure` as a signal), in the order of its
    /// fields.
    fn problems(&self, pressure: &Signal) -> Vec<FieldProblem> {
        let mut problems = self.value_problems();
        problems.extend(self.sd_problems());
        if let Some(transfer) = self.transfer
            && self.pressure.kind != PressureKind::Finger
        {
            problems.push(FieldProblem::new(
                "transfer",
                format!(
                    "{} turns a peripheral waveform (pressure.kind finger) into an aortic \
                     one; this pressure is {}",
                    transfer.as_str(),
                    self.pressure.kind.as_str()
                ),
            ));
        }
        problems.extend(self.label_problems());
        for (prefix, signal) in [("pressure", pressure), ("flow", &self.flow)] {
            for issue in signal.issues() {
                problems.push(FieldProblem::new(
                    format!("{prefix}.{}", issue.field),
                    issue.message,
                ));
            }
        }
        if problems.is_empty() && self.preprocessing.is_none() {
            let period = pressure.duration();
            if !limits::PERIOD.contains(period) {
                problems.push(FieldProblem::new(
                    "pressure",
                    format!(
                        "the cycle lasts {period:.3} s; one heart cycle of {} is expected",
                        limits::PERIOD.describe()
                    ),
                ));
            }
        }
        problems
    }

    /// Problems of the visit's scalar values: each inside its range, a positive stroke
    /// volume, systolic above diastolic.
    fn value_problems(&self) -> Vec<FieldProblem> {
        let mut problems = Vec::new();
        let mut range = |field: &str, v: f64, limit: Limit| {
            if !limit.contains(v) {
                problems.push(FieldProblem::new(
                    field,
                    format!("{v} {} is outside {}", limit.unit, limit.describe()),
                ));
            }
        };
        for (field, v, limit) in [
            ("weight_kg", Some(self.weight_kg), limits::WEIGHT),
            ("height_cm", self.height_cm, limits::HEIGHT),
            ("sbp", Some(self.sbp), limits::SBP),
            ("dbp", Some(self.dbp), limits::DBP),
            ("heart_rate", self.heart_rate, upload_limits::HEART_RATE),
            ("vo2max", self.vo2max, upload_limits::VO2MAX),
            ("esv", self.esv, upload_limits::ESV),
            ("mvp", self.mvp, limits::MVP),
        ] {
            if let Some(v) = v {
                range(field, v, limit);
            }
        }
        if !(self.sv.is_finite() && self.sv > 0.0) {
            problems.push(FieldProblem::new(
                "sv",
                format!("stroke volume must be positive, got {}", self.sv),
            ));
        } else {
            range("sv", self.sv, limits::SV);
        }
        if self.sbp.is_finite() && self.dbp.is_finite() && self.sbp <= self.dbp {
            problems.push(FieldProblem::new(
                "sbp",
                format!(
                    "systolic pressure {} must exceed diastolic {}",
                    self.sbp, self.dbp
                ),
            ));
        }
        problems
    }

    /// Problems of the stated standard deviations: they divide the likelihood's
    /// residuals, so each must be positive and inside its range.
    fn sd_problems(&self) -> Vec<FieldProblem> {
        let mut problems = Vec::new();
        for (field, v, limit) in [
            ("sbp_sd", self.sbp_sd, limits::SBP_SD),
            ("dbp_sd", self.dbp_sd, limits::DBP_SD),
            ("sv_sd", self.sv_sd, limits::SV_SD),
            ("mvp_sd", self.mvp_sd, limits::MVP_SD),
        ] {
            if let Some(v) = v
                && !limit.contains(v)
            {
                problems.push(FieldProblem::new(
                    field,
                    format!(
                        "{v} {} is outside {}: a standard deviation is positive",
                        limit.unit,
                        limit.describe()
                    ),
                ));
            }
        }
        problems
    }

    /// Problems of the visit's date, label and model list.
    fn label_problems(&self) -> Vec<FieldProblem> {
        let mut problems = Vec::new();
        if self.measured_on.is_none() && self.day_label.is_none() {
            problems.push(FieldProblem::new(
                "measured_on",
                "give measured_on (YYYY-MM-DD) or day_label",
            ));
        }
        if let Some(d) = &self.measured_on
            && !is_date(d)
        {
            problems.push(FieldProblem::new(
                "measured_on",
                format!("`{d}` is not a date of the form YYYY-MM-DD"),
            ));
        }
        if self
            .day_label
            .as_ref()
            .is_some_and(|l| l.is_empty() || l.len() > 100)
        {
            problems.push(FieldProblem::new(
                "day_label",
                "must be 1 to 100 characters",
            ));
        }
        if self.models.as_ref().is_some_and(|m| m.is_empty()) {
            problems.push(FieldProblem::new(
                "models",
                "name at least one model, or leave it out for both",
            ));
        }
        problems
    }
}

/// The measurement's peripheral pressure cycle replaced by the aortic one of
/// `transfer`, and its systolic target lowered by the amplification the transfer
/// removed (for a cycle calibrated to the cuff, the central cycle's maximum); the
/// diastolic target stays, as the transfer keeps the cycle's minimum and mean.
fn to_central(transfer: Transfer, measurement: &mut Measurement) -> TransferReport {
    let (central, report) =
        crate::ingest::transfer::to_aortic(transfer, &measurement.pressure, measurement.period);
    measurement.pressure = central;
    measurement.sbp -= report.peripheral_sbp - report.central_sbp;
    report
}

/// A fit's input from one prepared cycle: `pressure` and `flow` on one uniform grid over
/// `period` (s) from the upstroke, the cuff values `(sbp, dbp, sv)` they are calibrated
/// to, and the participant's size; no stated errors yet.
fn cycle_measurement(
    period: f64,
    pressure: Vec<f64>,
    flow: Vec<f64>,
    (sbp, dbp, sv): (f64, f64, f64),
    height_cm: f64,
    weight_kg: f64,
) -> Measurement {
    Measurement {
        period,
        pressure,
        flow,
        sbp,
        dbp,
        sv,
        height_cm,
        weight_kg,
        cuff_sd: None,
        mvp: None,
    }
}

/// A fit's input from a preprocessed recording ([`Prepared`]), for a participant of
/// `height_cm` and `weight_kg`; no stated errors yet.
pub fn from_prepared(prepared: &Prepared, height_cm: f64, weight_kg: f64) -> Measurement {
    cycle_measurement(
        prepared.period,
        prepared.pressure.clone(),
        prepared.flow.clone(),
        (prepared.sbp, prepared.dbp, prepared.sv),
        height_cm,
        weight_kg,
    )
}

/// A calendar date `YYYY-MM-DD` (RFC 3339 full-date: the day exists in its month).
pub fn is_date(s: &str) -> bool {
    let b = s.as_bytes();
    let digits = |r: std::ops::Range<usize>| -> Option<u32> {
        b[r.clone()]
            .iter()
            .all(u8::is_ascii_digit)
            .then(|| s[r].parse().ok())
            .flatten()
    };
    if b.len() != 10 || b[4] != b'-' || b[7] != b'-' {
        return false;
    }
    let (Some(year), Some(month), Some(day)) = (digits(0..4), digits(5..7), digits(8..10)) else {
        return false;
    };
    let leap = year % 4 == 0 && (year % 100 != 0 || year % 400 == 0);
    let days = match month {
        1 | 3 | 5 | 7 | 8 | 10 | 12 => 31,
        4 | 6 | 9 | 11 => 30,
        2 if leap => 29,
        2 => 28,
        _ => return false,
    };
    (1..=days).contains(&day)
}

#[cfg(test)]
mod tests {
    use super::is_date;

    #[test]
    fn measured_on_is_a_calendar_date() {
        for good in ["2026-01-31", "2024-02-29", "2000-02-29", "1999-12-31"] {
            assert!(is_date(good), "{good}");
        }
        for bad in [
            "2026-02-29",
            "1900-02-29",
            "2026-04-31",
            "2026-13-01",
            "2026-00-10",
            "2026-1-01",
            "2026-01-01x",
            "20é6-01-1",
        ] {
            assert!(!is_date(bad), "{bad}");
        }
    }
}
