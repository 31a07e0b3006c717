//! Heart cycles in a multi-cycle recording: beat onsets at the end-diastolic foot, the heart period, and rejection of distorted beats with a stated reason
//! (thesis chapter 7, "Data preprocessing").
//!
//! Onset (foot of the systolic upstroke), per beat:
//! 1. smooth the pressure with a centred moving average of `smoothing_s` and take
//!    dP/dt by central differences;
//! 2. upstrokes are local maxima of dP/dt above `slope_fraction` × the 99th percentile
//!    of dP/dt, at least `refractory_s` apart (the larger one wins);
//! 3. an upstroke whose rise (the peak within 150 ms after its steepest point, above
//!    its foot) is below `min_rise_fraction` of the median rise is a notch spike or
//!    catheter ringing, not a beat;
//! 4. the foot is the minimum of the smoothed pressure in the `search_back_s` before the
//!    steepest point (not before the previous upstroke), refined to the lowest raw
//!    sample within half a smoothing window of it: end diastole. This is the
//!    convention of hand-annotated onsets; the intersecting-tangent point and the
//!    maximum of d²P/dt² lie later on finger-cuff records, where the pressure creeps up
//!    for a while before the steep upstroke (measured: `docs/performance.md`, "Beat
//!    onsets").
//!
//! A beat runs from its onset to the next one. Beats are dropped when they contain a gap
//! (NaN), when their length is more than `period_tolerance` away from the median
//! (ectopic beats, pauses), when their pulse pressure is below `min_pulse_fraction` of
//! the median (no clear upstroke), when the top of the pulse is flat for more than
//! `clip_s` (clipping), or when the shape, normalised in time and scale, correlates
//! below `min_correlation` with the median beat.

use serde::{Deserialize, Serialize};

/// A sampled signal: strictly increasing times (s) and values; NaN marks a gap.
#[derive(Clone, Debug, PartialEq)]
pub struct Recording {
    /// Sample times, s.
    pub t: Vec<f64>,
    /// Values (NaN where missing).
    pub values: Vec<f64>,
}

/// Detector settings; the defaults work from 125 Hz to 1000 Hz.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DetectionSettings {
    /// Moving-average window before differentiation, s.
    pub smoothing_s: f64,
    /// Shortest time between two upstrokes, s (240 bpm).
    pub refractory_s: f64,
    /// Upstroke threshold relative to the 99th percentile of dP/dt.
    pub slope_fraction: f64,
    /// How far before the steepest point the diastolic minimum is sought, s.
    pub search_back_s: f64,
    /// Smallest upstroke rise relative to the median rise.
    pub min_rise_fraction: f64,
    /// `false`: the foot is the lowest point before the upstroke (pressure). `true`: the
    /// nearest local minimum below the steepest point (flow, whose diastole oscillates).
    pub nearest_minimum: bool,
    /// Largest relative deviation of a beat's length from the median.
    pub period_tolerance: f64,
    /// Smallest pulse pressure relative to the median beat's.
    pub min_pulse_fraction: f64,
    /// Longest flat top (samples within 0.1 % of the pulse pressure of the maximum), s.
    pub clip_s: f64,
    /// Smallest correlation of a normalised beat with the median beat.
    pub min_correlation: f64,
}

impl DetectionSettings {
    /// Settings for flow recordings: the foot where the ejection starts to rise.
    pub fn for_flow(self) -> Self {
        DetectionSettings {
            nearest_minimum: true,
            // The recovery from the backflow at valve closure is steep too, but small
            // against the ejection.
            min_rise_fraction: 0.6,
            ..self
        }
    }
}

impl Default for DetectionSettings {
    fn default() -> Self {
        DetectionSettings {
            smoothing_s: 0.02,
            refractory_s: 0.25,
            slope_fraction: 0.35,
            search_back_s: 0.25,
            min_rise_fraction: 0.3,
            nearest_minimum: false,
            period_tolerance: 0.2,
            min_pulse_fraction: 0.4,
            clip_s: 0.04,
            min_correlation: 0.9,
        }
    }
}

/// Why a beat was not used.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "reason")]
pub enum DropReason {
    /// Samples are missing inside the beat.
    Gap,
    /// Its length differs from the median by more than the tolerance.
    PeriodOutlier {
        /// Beat length over the median.
        ratio: f64,
    },
    /// Its pulse pressure is small against the median (no clear upstroke).
    WeakUpstroke {
        /// Pulse pressure over the median.
        ratio: f64,
    },
    /// The top of the pulse is flat (the signal saturates).
    Clipped {
        /// Duration of the flat top, s.
        flat_s: f64,
    },
    /// The normalised shape differs from the median beat.
    Shape {
        /// Correlation with the median beat.
        correlation: f64,
    },
}

/// One detected beat.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Beat {
    /// Onset (foot of the upstroke), s.
    pub onset: f64,
    /// Next onset, s.
    pub end: f64,
    /// Why it was dropped; `None` when kept.
    pub dropped: Option<DropReason>,
}

/// The beats of a recording and its heart period.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Cycles {
    /// Every onset found, s.
    pub onsets: Vec<f64>,
    /// Beats between consecutive onsets.
    pub beats: Vec<Beat>,
    /// Median length of the kept beats, s.
    pub period: f64,
}

impl Cycles {
    /// The beats kept.
    pub fn kept(&self) -> impl Iterator<Item = &Beat> {
        self.beats.iter().filter(|b| b.dropped.is_none())
    }
}

/// Why a recording yields no cycles.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum CycleError {
    /// Times and values differ in length, or times do not increase.
    #[error("invalid recording: {0}")]
    Invalid(String),
    /// The signal has no pulsatility.
    #[error("the signal is flat: no upstrokes")]
    Flat,
    /// Fewer than two beats could be found or kept.
    #[error("fewer than two usable cycles: {0}")]
    TooFewCycles(String),
}

/// The median of `values` (sorted in place).
fn median(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    let n = values.len();
    if n % 2 == 1 {
        values[n / 2]
    } else {
        0.5 * (values[n / 2 - 1] + values[n / 2])
    }
}

/// Linear interpolation of (t, v) at `x` (t increasing, no NaN at the two neighbours).
fn interpolate(t: &[f64], v: &[f64], x: f64) -> f64 {
    let j = t.partition_point(|&s| s <= x).clamp(1, t.len() - 1);
    let (t0, t1) = (t[j - 1], t[j]);
    v[j - 1] + (v[j] - v[j - 1]) * (x - t0) / (t1 - t0)
}

impl Recording {
    /// Check lengths, increasing times and that something is finite.
    pub fn validate(&self) -> Result<(), CycleError> {
        if self.t.len() != self.values.len() {
            return Err(CycleError::Invalid(format!(
                "{} times for {} values",
                self.t.len(),
                self.values.len()
            )));
        }
        if self.t.len() < 3 {
            return Err(CycleError::Invalid("fewer than three samples".into()));
        }
        if let Some(i) =
            (1..self.t.len()).find(|&i| self.t[i].is_nan() || self.t[i] <= self.t[i - 1])
        {
            return Err(CycleError::Invalid(format!("time {i} does not increase")));
        }
        Ok(())
    }

    /// Median sampling interval, s.
    pub fn dt(&self) -> f64 {
        let mut d: Vec<f64> = self.t.windows(2).map(|w| w[1] - w[0]).collect();
        median(&mut d)
    }

    /// Value at time `x` by linear interpolation (NaN inside gaps).
    pub fn at(&self, x: f64) -> f64 {
        interpolate(&self.t, &self.values, x)
    }
}

/// Centred moving average over `w` samples, skipping NaN.
fn smooth(v: &[f64], w: usize) -> Vec<f64> {
    let h = w / 2;
    (0..v.len())
        .map(|i| {
            let lo = i.saturating_sub(h);
            let hi = (i + h + 1).min(v.len());
            let (s, n) = v[lo..hi]
                .iter()
                .filter(|x| x.is_finite())
                .fold((0.0, 0), |(s, n), x| (s + x, n + 1));
            if v[i].is_finite() && n > 0 {
                s / n as f64
            } else {
                f64::NAN
            }
        })
        .collect()
}

/// Onsets of the beats of `rec`, s, in time order.
pub fn detect_onsets(rec: &Recording, s: &DetectionSettings) -> Result<Vec<f64>, CycleError> {
    rec.validate()?;
    let dt = rec.dt();
    let w = ((s.smoothing_s / dt).round() as usize).max(1) | 1;
    let p = smooth(&rec.values, w);
    let slope = central_slope(rec, &p);
    let threshold = s.slope_fraction * slope_top(&slope)?;
    let peaks = upstroke_peaks(rec, &slope, threshold, s.refractory_s);
    let candidates: Vec<(f64, f64)> = (0..peaks.len())
        .filter_map(|k| upstroke_foot(rec, &p, &peaks, k, w, s))
        .collect();
    Ok(without_small_rises(candidates, s.min_rise_fraction))
}

/// dP/dt of the smoothed signal `p` by central differences, in its units per second;
/// NaN at the two ends.
fn central_slope(rec: &Recording, p: &[f64]) -> Vec<f64> {
    let n = rec.t.len();
    let mut slope = vec![f64::NAN; n];
    for i in 1..n - 1 {
        slope[i] = (p[i + 1] - p[i - 1]) / (rec.t[i + 1] - rec.t[i - 1]);
    }
    slope
}

/// The 99th percentile of the finite slopes, which the upstroke threshold is relative
/// to; a signal without a positive one is flat.
fn slope_top(slope: &[f64]) -> Result<f64, CycleError> {
    let mut finite: Vec<f64> = slope.iter().copied().filter(|v| v.is_finite()).collect();
    if finite.is_empty() {
        return Err(CycleError::Flat);
    }
    finite.sort_by(f64::total_cmp);
    let top = finite[((finite.len() - 1) as f64 * 0.99) as usize];
    if top.is_nan() || top <= 0.0 {
        return Err(CycleError::Flat);
    }
    Ok(top)
}

/// Candidate upstrokes, as sample indices: local maxima of `slope` at or above
/// `threshold`; of two within `refractory_s` (s) of each other, the steeper is kept.
fn upstroke_peaks(rec: &Recording, slope: &[f64], threshold: f64, refractory_s: f64) -> Vec<usize> {
    let n = rec.t.len();
    let mut peaks: Vec<usize> = Vec::new();
    for i in 1..n - 1 {
        let v = slope[i];
        if !(v >= threshold && v >= slope[i - 1] && v > slope[i + 1]) {
            continue;
        }
        match peaks.last() {
            Some(&j) if rec.t[i] - rec.t[j] < refractory_s => {
                if v > slope[j] {
                    *peaks.last_mut().expect("non-empty") = i;
                }
            }
            _ => peaks.push(i),
        }
    }
    peaks
}

/// The foot (s) and rise (in the signal's units) of the `k`th candidate upstroke in
/// `peaks`, on the smoothed signal `p` (window `w` samples); `None` when it is no
/// complete upstroke of a new beat.
fn upstroke_foot(
    rec: &Recording,
    p: &[f64],
    peaks: &[usize],
    k: usize,
    w: usize,
    s: &DetectionSettings,
) -> Option<(f64, f64)> {
    let i = peaks[k];
    let earliest = rec.t[i] - s.search_back_s;
    let earliest = match k {
        0 => earliest,
        _ => earliest.max(rec.t[peaks[k - 1]]),
    };
    let (j_min, j_first) = diastolic_minimum(rec, p, i, earliest);
    let j_min = j_min?;
    if k > 0 && j_min == j_first && rec.t[peaks[k - 1]] >= earliest {
        // No diastolic minimum since the previous upstroke: the pressure was still
        // falling from it (a dicrotic-notch spike), not a new beat.
        return None;
    }
    if j_min == 0 && rec.t[i] - rec.t[0] < s.search_back_s {
        // The foot would be the record edge: not a complete upstroke.
        return None;
    }
    let peak = upstroke_top(rec, p, i);
    // With the nearest-minimum rule, walk down the rising edge from the steepest
    // point to where it stops falling (flow: an earlier diastolic oscillation can
    // be lower than the flow just before ejection).
    let mut j_base = j_min;
    if s.nearest_minimum {
        j_base = i;
        while j_base > j_min && p[j_base - 1].is_finite() && p[j_base - 1] < p[j_base] {
            j_base -= 1;
        }
    }
    let j_foot = lowest_raw_sample(rec, j_base, i, w);
    Some((sub_sample_foot(rec, j_foot), peak - p[j_min]))
}

/// The diastolic minimum of the smoothed signal `p` before the steepest point `i`, back
/// to time `earliest` (s), as a sample index (`None` when every sample there is
/// missing), and the earliest sample searched.
fn diastolic_minimum(
    rec: &Recording,
    p: &[f64],
    i: usize,
    earliest: f64,
) -> (Option<usize>, usize) {
    let mut j_min = None;
    let mut j = i;
    let mut j_first = i;
    while j > 0 && rec.t[j] >= earliest {
        if p[j].is_finite() && j_min.is_none_or(|m: usize| p[j] < p[m]) {
            j_min = Some(j);
        }
        j_first = j;
        j -= 1;
    }
    (j_min, j_first)
}

/// The top of the upstroke at the steepest point `i`: the highest value of the smoothed
/// signal `p` within 150 ms after it.
fn upstroke_top(rec: &Recording, p: &[f64], i: usize) -> f64 {
    let n = rec.t.len();
    let mut peak = p[i];
    let mut j = i;
    while j < n && rec.t[j] <= rec.t[i] + 0.15 {
        if p[j].is_finite() {
            peak = peak.max(p[j]);
        }
        j += 1;
    }
    peak
}

/// The foot refined on the raw samples within half a smoothing window `w` of the
/// smoothed foot `j_base`, not past the steepest point `i` (smoothing moves the minimum
/// of an asymmetric V towards the slow side): the lowest, among equal values the
/// latest, the last sample before the rise.
fn lowest_raw_sample(rec: &Recording, j_base: usize, i: usize, w: usize) -> usize {
    let lo = j_base.saturating_sub(w / 2);
    let hi = (j_base + w / 2).min(i);
    let mut j_foot = j_base;
    for j in lo..=hi {
        let v = rec.values[j];
        if v.is_finite() && (!rec.values[j_foot].is_finite() || v <= rec.values[j_foot]) {
            j_foot = j;
        }
    }
    j_foot
}

/// The feet of the `candidates` (foot in s, rise) whose rise is at least
/// `min_rise_fraction` of the median rise: a steep but small rise (a notch spike,
/// catheter ringing) is not an upstroke.
fn without_small_rises(candidates: Vec<(f64, f64)>, min_rise_fraction: f64) -> Vec<f64> {
    let mut rises: Vec<f64> = candidates.iter().map(|c| c.1).collect();
    if rises.is_empty() {
        return Vec::new();
    }
    let typical = median(&mut rises);
    candidates
        .into_iter()
        .filter(|c| c.1 >= min_rise_fraction * typical)
        .map(|c| c.0)
        .collect()
}

/// The foot between sample `j` (the lowest) and the next: where the line through the
/// next two samples comes down to the value at `j`, kept within that interval. On a
/// kink (flow starting from zero) this removes most of the sampling-grid error.
fn sub_sample_foot(rec: &Recording, j: usize) -> f64 {
    let v = &rec.values;
    if j + 2 >= v.len() || !(v[j].is_finite() && v[j + 1].is_finite() && v[j + 2].is_finite()) {
        return rec.t[j];
    }
    let slope = (v[j + 2] - v[j + 1]) / (rec.t[j + 2] - rec.t[j + 1]);
    if slope <= 0.0 {
        return rec.t[j];
    }
    (rec.t[j + 1] - (v[j + 1] - v[j]) / slope).clamp(rec.t[j], rec.t[j + 1])
}

/// Resample a beat [a, b) at `m` points, normalised to [0, 1] in value; `None` in a gap.
fn normalised_shape(rec: &Recording, a: f64, b: f64, m: usize) -> Option<Vec<f64>> {
    let v: Vec<f64> = (0..m)
        .map(|k| rec.at(a + (b - a) * k as f64 / m as f64))
        .collect();
    if v.iter().any(|x| !x.is_finite()) {
        return None;
    }
    let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    Some(v.iter().map(|x| (x - lo) / (hi - lo).max(1e-12)).collect())
}

/// Pearson correlation of two equally long sequences.
fn correlation(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len() as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let cov: f64 = a.iter().zip(b).map(|(x, y)| (x - ma) * (y - mb)).sum();
    let va: f64 = a.iter().map(|x| (x - ma).powi(2)).sum();
    let vb: f64 = b.iter().map(|y| (y - mb).powi(2)).sum();
    cov / (va * vb).sqrt().max(1e-300)
}

/// Beats of `rec` between detected onsets, each kept or dropped with a reason, and the
/// heart period.
pub fn find_cycles(rec: &Recording, s: &DetectionSettings) -> Result<Cycles, CycleError> {
    let onsets = detect_onsets(rec, s)?;
    if onsets.len() < 2 {
        return Err(CycleError::TooFewCycles(format!(
            "{} onset(s) found",
            onsets.len()
        )));
    }
    let mut beats = beats_between(rec, &onsets);
    let mut l = kept_lengths(&beats);
    if l.is_empty() {
        return Err(CycleError::TooFewCycles("every beat has a gap".into()));
    }
    let period0 = median(&mut l);
    let mut pp: Vec<f64> = beats
        .iter()
        .filter(|b| b.dropped.is_none())
        .map(|b| pulse(samples_in(rec, b.onset, b.end)))
        .collect();
    let pp0 = median(&mut pp);
    drop_outliers(rec, &mut beats, (period0, pp0), s);
    drop_misshapen(rec, &mut beats, s.min_correlation);
    let mut l = kept_lengths(&beats);
    if l.len() < 2 {
        return Err(CycleError::TooFewCycles(format!(
            "{} beat(s) kept",
            l.len()
        )));
    }
    let period = median(&mut l);
    Ok(Cycles {
        onsets,
        beats,
        period,
    })
}

/// The samples of `rec` with times in [a, b) (s).
fn samples_in(rec: &Recording, a: f64, b: f64) -> &[f64] {
    let i0 = rec.t.partition_point(|&t| t < a);
    let i1 = rec.t.partition_point(|&t| t < b);
    &rec.values[i0..i1.max(i0)]
}

/// The largest and smallest of a beat's samples `v`, in the signal's units.
fn top_and_bottom(v: &[f64]) -> (f64, f64) {
    let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
    (hi, lo)
}

/// The pulse (largest minus smallest) of a beat's samples `v`, in the signal's units.
fn pulse(v: &[f64]) -> f64 {
    let (hi, lo) = top_and_bottom(v);
    hi - lo
}

/// The beats from each onset to the next (s), those with a missing sample dropped.
fn beats_between(rec: &Recording, onsets: &[f64]) -> Vec<Beat> {
    onsets
        .windows(2)
        .map(|w| Beat {
            onset: w[0],
            end: w[1],
            dropped: samples_in(rec, w[0], w[1])
                .iter()
                .any(|v| !v.is_finite())
                .then_some(DropReason::Gap),
        })
        .collect()
}

/// The lengths of the beats not dropped, s.
fn kept_lengths(beats: &[Beat]) -> Vec<f64> {
    beats
        .iter()
        .filter(|b| b.dropped.is_none())
        .map(|b| b.end - b.onset)
        .collect()
}

/// Drop the beats whose length is off the median `period0` (s) by more than the
/// tolerance, whose pulse is weak against the median `pp0`, or whose top is flat for
/// longer than `s.clip_s`, each with its reason.
fn drop_outliers(
    rec: &Recording,
    beats: &mut [Beat],
    (period0, pp0): (f64, f64),
    s: &DetectionSettings,
) {
    let dt = rec.dt();
    for b in beats.iter_mut().filter(|b| b.dropped.is_none()) {
        let ratio = (b.end - b.onset) / period0;
        if (ratio - 1.0).abs() > s.period_tolerance {
            b.dropped = Some(DropReason::PeriodOutlier { ratio });
            continue;
        }
        let v = samples_in(rec, b.onset, b.end);
        let (hi, lo) = top_and_bottom(v);
        let ratio = (hi - lo) / pp0;
        if ratio < s.min_pulse_fraction {
            b.dropped = Some(DropReason::WeakUpstroke { ratio });
            continue;
        }
        let flat = v.iter().filter(|x| hi - **x <= 1e-3 * (hi - lo)).count() as f64 * dt;
        if flat > s.clip_s {
            b.dropped = Some(DropReason::Clipped { flat_s: flat });
        }
    }
}

/// Drop the beats whose shape, normalised in time and scale, correlates below
/// `min_correlation` with the median shape of the beats kept so far (when at least
/// three are).
fn drop_misshapen(rec: &Recording, beats: &mut [Beat], min_correlation: f64) {
    let m = 100;
    let shapes: Vec<Option<Vec<f64>>> = beats
        .iter()
        .map(|b| {
            if b.dropped.is_none() {
                normalised_shape(rec, b.onset, b.end, m)
            } else {
                None
            }
        })
        .collect();
    let kept: Vec<&Vec<f64>> = shapes.iter().flatten().collect();
    if kept.len() < 3 {
        return;
    }
    let template: Vec<f64> = (0..m)
        .map(|k| {
            let mut col: Vec<f64> = kept.iter().map(|s| s[k]).collect();
            median(&mut col)
        })
        .collect();
    for (b, shape) in beats.iter_mut().zip(&shapes) {
        if let Some(shape) = shape {
            let c = correlation(shape, &template);
            if c < min_correlation {
                b.dropped = Some(DropReason::Shape { correlation: c });
            }
        }
    }
}
