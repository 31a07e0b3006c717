//! Turning uploaded signals into the single uniform cycle the fits use.
//!
//! This slice handles ready single cycles: a pressure and a flow cycle, each starting at
//! the systolic upstroke, given as samples at a sampling rate or at explicit times. Both
//! are resampled by periodic linear interpolation onto one uniform grid over the heart
//! period; the flow cycle is stretched to the pressure's period (thesis chapter 7,
//! "Pressure and flow waveform alignment").

pub mod csv;
pub mod cycles;
pub mod prepare;
pub mod transfer;
pub mod wfdb;

use serde::{Deserialize, Serialize};

/// One uploaded signal over one cycle.
/// The kind of pressure waveform a visit carries: where it was measured.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PressureKind {
    /// Carotid tonometry (averaged over beats when preprocessed).
    Carotid,
    /// Finger cuff (the first clean beat when preprocessed).
    Finger,
    /// Invasive aortic pressure.
    Aortic,
}

impl PressureKind {
    /// The lowercase name used in JSON and in the database.
    pub fn as_str(self) -> &'static str {
        match self {
            PressureKind::Carotid => "carotid",
            PressureKind::Finger => "finger",
            PressureKind::Aortic => "aortic",
        }
    }
}

impl std::str::FromStr for PressureKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "carotid" => Ok(PressureKind::Carotid),
            "finger" => Ok(PressureKind::Finger),
            "aortic" => Ok(PressureKind::Aortic),
            other => Err(format!(
                "unknown pressure kind `{other}`: expected carotid, finger or aortic"
            )),
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Signal {
    /// Values (pressure in mmHg, flow in mL/s).
    pub samples: Vec<f64>,
    /// Sampling rate, Hz (uniform samples from t = 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sampling_rate_hz: Option<f64>,
    /// Explicit sample times, s, strictly increasing from the cycle start.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub times_s: Option<Vec<f64>>,
}

/// A problem with one signal, with the JSON path of the offending part.
#[derive(Clone, Debug, PartialEq)]
pub struct SignalIssue {
    /// Path relative to the signal, e.g. `samples[3]` or `times_s`.
    pub field: String,
    /// What is wrong.
    pub message: String,
}

/// Fewest samples a cycle may have.
pub const MIN_SAMPLES_PER_CYCLE: usize = 20;

/// Most samples one uploaded signal may have: two minutes at 1 kHz.
pub const MAX_SAMPLES_PER_SIGNAL: usize = 120_000;

/// Highest sampling rate accepted, Hz (stated, or implied by explicit times).
pub const MAX_SAMPLING_RATE_HZ: f64 = 5_000.0;

/// Longest recording accepted, s.
pub const MAX_RECORDING_S: f64 = 600.0;

/// A problem with the signal's `field`, in words.
fn issue(field: String, message: String) -> SignalIssue {
    SignalIssue { field, message }
}

impl Signal {
    /// Check the signal; every problem found is listed.
    pub fn issues(&self) -> Vec<SignalIssue> {
        let mut out = Vec::new();
        self.sample_issues(&mut out);
        match (&self.sampling_rate_hz, &self.times_s) {
            (Some(_), Some(_)) => out.push(issue(
                "sampling_rate_hz".into(),
                "give either sampling_rate_hz or times_s, not both".into(),
            )),
            (None, None) => out.push(issue(
                "sampling_rate_hz".into(),
                "give sampling_rate_hz or times_s".into(),
            )),
            (Some(fs), None) => self.rate_issues(*fs, &mut out),
            (None, Some(times)) => self.time_issues(times, &mut out),
        }
        out
    }

    /// The problems of the samples themselves: too few, too many, or not finite.
    fn sample_issues(&self, out: &mut Vec<SignalIssue>) {
        if self.samples.len() < MIN_SAMPLES_PER_CYCLE {
            out.push(issue(
                "samples".into(),
                format!(
                    "{} samples; at least {MIN_SAMPLES_PER_CYCLE} per cycle are needed",
                    self.samples.len()
                ),
            ));
        }
        if self.samples.len() > MAX_SAMPLES_PER_SIGNAL {
            out.push(issue(
                "samples".into(),
                format!(
                    "{} samples; at most {MAX_SAMPLES_PER_SIGNAL} per signal are accepted",
                    self.samples.len()
                ),
            ));
        }
        if let Some(i) = self.samples.iter().position(|v| !v.is_finite()) {
            out.push(issue(
                format!("samples[{i}]"),
                "must be a finite number".into(),
            ));
        }
    }

    /// The problems of a stated sampling rate `fs` (Hz): not positive, too high, or
    /// making the recording too long.
    fn rate_issues(&self, fs: f64, out: &mut Vec<SignalIssue>) {
        if !(fs.is_finite() && fs > 0.0) {
            out.push(issue(
                "sampling_rate_hz".into(),
                format!("must be a positive number, got {fs}"),
            ));
        } else if fs > MAX_SAMPLING_RATE_HZ {
            out.push(issue(
                "sampling_rate_hz".into(),
                format!("{fs} Hz; at most {MAX_SAMPLING_RATE_HZ} Hz is accepted"),
            ));
        } else if self.samples.len() as f64 / fs > MAX_RECORDING_S {
            out.push(issue(
                "samples".into(),
                format!(
                    "{:.0} s of recording; at most {MAX_RECORDING_S} s is accepted",
                    self.samples.len() as f64 / fs
                ),
            ));
        }
    }

    /// The problems of explicit sample `times` (s): a length other than the samples',
    /// a time not finite or not increasing, or a rate or span too large.
    fn time_issues(&self, times: &[f64], out: &mut Vec<SignalIssue>) {
        if times.len() != self.samples.len() {
            out.push(issue(
                "times_s".into(),
                format!(
                    "{} times for {} samples; the lengths must match",
                    times.len(),
                    self.samples.len()
                ),
            ));
        }
        if let Some(i) = times.iter().position(|v| !v.is_finite()) {
            out.push(issue(
                format!("times_s[{i}]"),
                "must be a finite number".into(),
            ));
        } else if let Some(i) = (1..times.len()).find(|&i| times[i] <= times[i - 1]) {
            out.push(issue(
                format!("times_s[{i}]"),
                "times must be strictly increasing".into(),
            ));
        } else if times.len() >= 2 {
            let span = times[times.len() - 1] - times[0];
            let rate = (times.len() - 1) as f64 / span;
            if rate > MAX_SAMPLING_RATE_HZ {
                out.push(issue(
                    "times_s".into(),
                    format!(
                        "{rate:.0} samples per second; at most {MAX_SAMPLING_RATE_HZ} Hz is accepted"
                    ),
                ));
            } else if span > MAX_RECORDING_S {
                out.push(issue(
                    "times_s".into(),
                    format!("{span:.0} s of recording; at most {MAX_RECORDING_S} s is accepted"),
                ));
            }
        }
    }

    /// Duration of the cycle, s: N/fs for uniform samples; for explicit times the last
    /// time plus the mean sample spacing.
    pub fn duration(&self) -> f64 {
        match (&self.sampling_rate_hz, &self.times_s) {
            (Some(fs), _) => self.samples.len() as f64 / fs,
            (None, Some(t)) => {
                let n = t.len();
                t[n - 1] - t[0] + (t[n - 1] - t[0]) / (n - 1) as f64
            }
            (None, None) => f64::NAN,
        }
    }

    /// The cycle resampled at `n` uniform points over its own duration, by linear
    /// interpolation on the periodic signal. Call only on a signal without issues.
    pub fn resample(&self, n: usize) -> Vec<f64> {
        let m = self.samples.len();
        let duration = self.duration();
        let times: Vec<f64> = match &self.times_s {
            Some(t) => t.iter().map(|v| v - t[0]).collect(),
            None => (0..m).map(|i| i as f64 * duration / m as f64).collect(),
        };
        (0..n)
            .map(|k| {
                let t = k as f64 * duration / n as f64;
                let j = times.partition_point(|&s| s <= t).saturating_sub(1);
                let (t0, v0) = (times[j], self.samples[j]);
                let (t1, v1) = if j + 1 < m {
                    (times[j + 1], self.samples[j + 1])
                } else {
                    (duration, self.samples[0])
                };
                v0 + (v1 - v0) * (t - t0) / (t1 - t0)
            })
            .collect()
    }
}

impl Signal {
    /// The signal as a recording with explicit times.
    pub fn recording(&self) -> cycles::Recording {
        let t = match (&self.times_s, self.sampling_rate_hz) {
            (Some(t), _) => t.clone(),
            (None, Some(fs)) => (0..self.samples.len()).map(|i| i as f64 / fs).collect(),
            (None, None) => Vec::new(),
        };
        cycles::Recording {
            t,
            values: self.samples.clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resampling_a_sampled_sine_keeps_it_within_interpolation_error() {
        let n = 200;
        let fs = 200.0;
        let signal = Signal {
            samples: (0..n)
                .map(|i| (2.0 * std::f64::consts::PI * i as f64 / n as f64).sin())
                .collect(),
            sampling_rate_hz: Some(fs),
            times_s: None,
        };
        assert!(signal.issues().is_empty());
        approx::assert_relative_eq!(signal.duration(), 1.0);
        let r = signal.resample(64);
        for (k, v) in r.iter().enumerate() {
            let want = (2.0 * std::f64::consts::PI * k as f64 / 64.0).sin();
            assert!((v - want).abs() < 1e-3, "sample {k}: {v} vs {want}");
        }
    }

    #[test]
    fn explicit_times_must_increase_and_match_the_samples() {
        let s = Signal {
            samples: vec![1.0; 25],
            sampling_rate_hz: None,
            times_s: Some(
                (0..25)
                    .map(|i| if i == 7 { 0.0 } else { i as f64 * 0.01 })
                    .collect(),
            ),
        };
        let issues = s.issues();
        assert_eq!(issues[0].field, "times_s[7]", "{issues:?}");
        let s = Signal {
            samples: vec![1.0; 5],
            sampling_rate_hz: Some(100.0),
            times_s: None,
        };
        assert!(s.issues()[0].message.contains("at least 20"));
    }
}
