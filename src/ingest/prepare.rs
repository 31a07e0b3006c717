//! From raw recordings to the calibrated single cycle the fit uses (thesis chapter 7,
//! "Data preprocessing"; "Pressure and flow waveform alignment").
//!
//! 1. Cycles of the pressure and of the flow recording ([`super::cycles`]); the heart
//!    period is the median length of the kept pressure beats.
//! 2. The pressure cycle: in [`CycleMode::Average`] (carotid tonometry) the kept beats,
//!    each resampled over its own length, cleared of the linear drift between its
//!    onset and the next, and scaled to [0, 1], are averaged sample by sample; in [`CycleMode::FirstClean`] (finger cuff) the first kept beat that overlaps
//!    the first kept flow cycle in time is used, or the first kept beat.
//! 3. The flow cycle: the first kept flow beat (the whole recording when it holds a
//!    single cycle), from the local minimum just before its rise (diastolic flow
//!    oscillates, so the lowest point can lie well before the ejection), stretched to the heart period. Both cycles start at
//!    their upstroke, so they are aligned; both are resampled on one uniform grid.
//! 4. Calibration: pressure scaled linearly so that its maximum and minimum are the
//!    brachial SBP and DBP (ABPM awake preferred, office otherwise; neither: the
//!    recorded values are kept, as for an invasive line); flow scaled so that its
//!    integral over the cycle is the stroke volume (4D preferred, LVOT otherwise;
//!    neither: the recorded flow is kept). Every fallback is written to the report.

use super::cycles::{
    Beat, CycleError, Cycles, DetectionSettings, Recording, detect_onsets, find_cycles,
};
use serde::{Deserialize, Serialize};

/// How the pressure cycle is formed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CycleMode {
    /// Average of the accepted cycles (carotid tonometry).
    Average,
    /// The first clean cycle synchronised with the flow (finger cuff).
    FirstClean,
}

/// Cuff pressures and stroke volumes as measured; any may be missing.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// Awake ambulatory (SBP, DBP), mmHg.
    pub abpm_awake: Option<(f64, f64)>,
    /// Office (SBP, DBP), mmHg.
    pub office: Option<(f64, f64)>,
    /// Stroke volume by 4D flow MRI, mL.
    pub sv_4d: Option<f64>,
    /// Stroke volume by LVOT Doppler, mL.
    pub sv_lvot: Option<f64>,
}

/// What preprocessing did, kept with the measurement.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PreprocessReport {
    /// Cycle mode used.
    pub mode: CycleMode,
    /// Pressure beats found (between consecutive onsets).
    pub pressure_beats_found: usize,
    /// Pressure beats used (averaged, or the one chosen).
    pub pressure_beats_used: usize,
    /// Pressure beats dropped, with their reasons.
    pub pressure_beats: Vec<Beat>,
    /// Flow beats found; 0 when the recording is one cycle without a detectable onset.
    pub flow_beats_found: usize,
    /// Flow beats dropped, with their reasons.
    pub flow_beats: Vec<Beat>,
    /// Heart period, s.
    pub period: f64,
    /// Start of the pressure cycle used (the first one when averaging), s.
    pub pressure_onset: f64,
    /// Start of the flow cycle used, s.
    pub flow_onset: f64,
    /// Length of the flow cycle before stretching to the period, s.
    pub flow_cycle_length: f64,
    /// SBP and DBP the pressure was calibrated to, mmHg.
    pub pressure_target: Option<(f64, f64)>,
    /// Pressure calibration p' = gain·p + offset.
    pub pressure_gain: f64,
    /// Offset of the pressure calibration, mmHg.
    pub pressure_offset: f64,
    /// Stroke volume the flow was scaled to, mL.
    pub sv_target: Option<f64>,
    /// Flow calibration factor.
    pub flow_gain: f64,
    /// Fallbacks taken, in words.
    pub fallbacks: Vec<String>,
}

/// The prepared cycle and its report.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Prepared {
    /// Heart period, s.
    pub period: f64,
    /// Calibrated pressure, mmHg, `samples` points from the upstroke.
    pub pressure: Vec<f64>,
    /// Calibrated flow, mL/s, on the same grid.
    pub flow: Vec<f64>,
    /// SBP and DBP of the calibrated pressure, mmHg.
    pub sbp: f64,
    /// Diastolic pressure, mmHg.
    pub dbp: f64,
    /// Stroke volume (flow integral), mL.
    pub sv: f64,
    /// What was done.
    pub report: PreprocessReport,
}

/// Why recordings cannot be prepared.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum PreprocessError {
    /// The pressure recording.
    #[error("pressure recording: {0}")]
    Pressure(CycleError),
    /// The flow recording.
    #[error("flow recording: {0}")]
    Flow(String),
    /// Calibration inputs are inconsistent.
    #[error("calibration: {0}")]
    Calibration(String),
}

/// Values of a beat [a, a + len) resampled at `n` points.
fn resample(rec: &Recording, a: f64, len: f64, n: usize) -> Vec<f64> {
    (0..n)
        .map(|k| rec.at(a + len * k as f64 / n as f64))
        .collect()
}

/// A beat's samples with the straight line from its start to the next beat's start
/// (`end_value`) taken out: baseline drift removed, the cycle closes.
fn detrended(v: &[f64], end_value: f64) -> Vec<f64> {
    let n = v.len() as f64;
    let step = (end_value - v[0]) / n;
    v.iter()
        .enumerate()
        .map(|(k, x)| x - step * k as f64)
        .collect()
}

/// The smallest and largest of `v`, in its units.
fn range(v: &[f64]) -> (f64, f64) {
    v.iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), x| {
            (lo.min(*x), hi.max(*x))
        })
}

/// Flow cycles: detected like pressure upstrokes; a recording of one cycle is that cycle.
fn flow_cycle(
    flow: &Recording,
    s: &DetectionSettings,
) -> Result<(f64, f64, usize, Vec<Beat>), PreprocessError> {
    flow.validate()
        .map_err(|e| PreprocessError::Flow(e.to_string()))?;
    if flow.values.iter().any(|v| !v.is_finite()) {
        return Err(PreprocessError::Flow(
            "contains missing or non-finite samples".into(),
        ));
    }
    let (lo, hi) = range(&flow.values);
    if hi <= 0.0 {
        return Err(PreprocessError::Flow("no forward (positive) flow".into()));
    }
    if hi - lo <= 1e-9 * hi.abs().max(1.0) {
        return Err(PreprocessError::Flow("the signal is flat".into()));
    }
    if let Ok(c) = find_cycles(flow, s) {
        let first = c
            .kept()
            .next()
            .expect("find_cycles keeps at least two")
            .clone();
        return Ok((first.onset, first.end - first.onset, c.beats.len(), c.beats));
    }
    // Too few beats to judge: the first onset to the next, or to the end of the record.
    let onsets = detect_onsets(flow, s).unwrap_or_default();
    let end = flow.t[flow.t.len() - 1] + flow.dt();
    match onsets.as_slice() {
        [a, b, ..] => Ok((*a, b - a, 1, Vec::new())),
        [a] if end - a > 0.25 => Ok((*a, end - a, 1, Vec::new())),
        _ => Ok((flow.t[0], end - flow.t[0], 0, Vec::new())),
    }
}

/// Prepare one cycle of `samples` points from a pressure and a flow recording.
pub fn prepare(
    pressure: &Recording,
    flow: &Recording,
    calibration: &Calibration,
    mode: CycleMode,
    samples: usize,
    settings: &DetectionSettings,
) -> Result<Prepared, PreprocessError> {
    let mut fallbacks = Vec::new();
    let cycles: Cycles = find_cycles(pressure, settings).map_err(PreprocessError::Pressure)?;
    let period = cycles.period;
    let (flow_onset, flow_len, flow_found, flow_beats) = flow_cycle(flow, &settings.for_flow())?;
    if flow_found == 0 {
        fallbacks.push("flow: no upstroke found; the whole recording is taken as one cycle".into());
    }
    let kept: Vec<&Beat> = cycles.kept().collect();
    let (shape, used, onset) = match mode {
        CycleMode::Average => (
            averaged_shape(pressure, &kept, samples),
            kept.len(),
            kept[0].onset,
        ),
        CycleMode::FirstClean => {
            let beat = beat_with_flow(&kept, flow_onset, period, &mut fallbacks);
            (
                resample(pressure, beat.onset, beat.end - beat.onset, samples),
                1,
                beat.onset,
            )
        }
    };
    let target = pressure_target(calibration, &mut fallbacks);
    let (gain, offset) = pressure_calibration(target, range(&shape), mode, &mut fallbacks)?;
    let pressure_cycle: Vec<f64> = shape.iter().map(|v| gain * v + offset).collect();
    // Flow stretched from its own cycle length to the heart period.
    let raw_flow = resample(flow, flow_onset, flow_len, samples);
    let integral = raw_flow.iter().sum::<f64>() * period / samples as f64;
    let sv_target = stroke_volume_target(calibration, &mut fallbacks);
    let flow_gain = flow_calibration(sv_target, integral)?;
    let flow_cycle: Vec<f64> = raw_flow.iter().map(|q| q * flow_gain).collect();
    let sv = flow_cycle.iter().sum::<f64>() * period / samples as f64;
    let (dbp, sbp) = range(&pressure_cycle);
    Ok(Prepared {
        period,
        pressure: pressure_cycle,
        flow: flow_cycle,
        sbp,
        dbp,
        sv,
        report: PreprocessReport {
            mode,
            pressure_beats_found: cycles.beats.len(),
            pressure_beats_used: used,
            pressure_beats: cycles.beats,
            flow_beats_found: flow_found,
            flow_beats,
            period,
            pressure_onset: onset,
            flow_onset,
            flow_cycle_length: flow_len,
            pressure_target: target,
            pressure_gain: gain,
            pressure_offset: offset,
            sv_target,
            flow_gain,
            fallbacks,
        },
    })
}

/// The averaged pressure shape of the `kept` beats at `samples` points: each beat
/// resampled over its own length, its drift to the next onset taken out, scaled to
/// [0, 1], and the beats averaged sample by sample (dimensionless).
fn averaged_shape(pressure: &Recording, kept: &[&Beat], samples: usize) -> Vec<f64> {
    let mut sum = vec![0.0; samples];
    for b in kept {
        let v = detrended(
            &resample(pressure, b.onset, b.end - b.onset, samples),
            pressure.at(b.end),
        );
        let (lo, hi) = range(&v);
        for (s, x) in sum.iter_mut().zip(&v) {
            *s += (x - lo) / (hi - lo);
        }
    }
    let n = kept.len() as f64;
    sum.into_iter().map(|s| s / n).collect::<Vec<f64>>()
}

/// The clean pressure beat that starts nearest the flow cycle's onset `flow_onset` (s),
/// within half the heart period `period` (s); the first clean beat, with a fallback
/// noted, when none does.
fn beat_with_flow<'a>(
    kept: &[&'a Beat],
    flow_onset: f64,
    period: f64,
    fallbacks: &mut Vec<String>,
) -> &'a Beat {
    let nearest = kept
        .iter()
        .min_by(|a, b| {
            (a.onset - flow_onset)
                .abs()
                .total_cmp(&(b.onset - flow_onset).abs())
        })
        .copied()
        .filter(|b| (b.onset - flow_onset).abs() <= 0.5 * period);
    nearest.unwrap_or_else(|| {
        fallbacks.push(
            "pressure: no clean beat starts with the flow cycle; the first clean beat is used"
                .into(),
        );
        kept[0]
    })
}

/// The (SBP, DBP) the pressure is calibrated to, mmHg: awake ABPM, else office (noted as
/// a fallback), else none.
fn pressure_target(calibration: &Calibration, fallbacks: &mut Vec<String>) -> Option<(f64, f64)> {
    match (calibration.abpm_awake, calibration.office) {
        (Some(bp), _) => Some(bp),
        (None, Some(bp)) => {
            fallbacks.push("pressure: no awake ABPM; calibrated to office pressure".into());
            Some(bp)
        }
        (None, None) => None,
    }
}

/// The pressure calibration (gain, offset in mmHg) that maps the shape's range
/// (`lo`, `hi`) onto the `target` (SBP, DBP); without a target the recorded values are
/// kept (noted as a fallback), which an averaged, normalised cycle cannot be.
fn pressure_calibration(
    target: Option<(f64, f64)>,
    (lo, hi): (f64, f64),
    mode: CycleMode,
    fallbacks: &mut Vec<String>,
) -> Result<(f64, f64), PreprocessError> {
    match target {
        Some((sbp, dbp)) => {
            if !(sbp.is_finite() && dbp.is_finite() && sbp > dbp) {
                return Err(PreprocessError::Calibration(format!(
                    "SBP {sbp} must exceed DBP {dbp}"
                )));
            }
            let gain = (sbp - dbp) / (hi - lo);
            Ok((gain, dbp - gain * lo))
        }
        None => {
            if mode == CycleMode::Average {
                return Err(PreprocessError::Calibration(
                    "an averaged (normalised) cycle needs SBP and DBP to be calibrated".into(),
                ));
            }
            fallbacks.push("pressure: no cuff pressure; the recorded values are used".into());
            Ok((1.0, 0.0))
        }
    }
}

/// The stroke volume the flow is scaled to, mL: 4D flow, else LVOT, else none, each
/// fallback noted.
fn stroke_volume_target(calibration: &Calibration, fallbacks: &mut Vec<String>) -> Option<f64> {
    match (calibration.sv_4d, calibration.sv_lvot) {
        (Some(sv), _) => Some(sv),
        (None, Some(sv)) => {
            fallbacks.push("flow: no 4D stroke volume; scaled to the LVOT stroke volume".into());
            Some(sv)
        }
        (None, None) => {
            fallbacks.push("flow: no stroke volume; the recorded flow is used".into());
            None
        }
    }
}

/// The flow calibration factor that makes the flow cycle's `integral` (mL) the stroke
/// volume `sv_target` (mL); 1 without a target.
fn flow_calibration(sv_target: Option<f64>, integral: f64) -> Result<f64, PreprocessError> {
    match sv_target {
        Some(sv) => {
            if !(sv.is_finite() && sv > 0.0) {
                return Err(PreprocessError::Calibration(format!(
                    "stroke volume {sv} must be positive"
                )));
            }
            if integral <= 0.0 {
                return Err(PreprocessError::Flow(
                    "the flow cycle has no net forward volume".into(),
                ));
            }
            Ok(sv / integral)
        }
        None => Ok(1.0),
    }
}
