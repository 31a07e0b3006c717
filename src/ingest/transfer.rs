//! Peripheral to central pressure: the generalised transfer function of Karamanoglu et
//! al. (1993, Eur Heart J 14:160–167), applied to one calibrated cycle in the frequency
//! domain (docs/formats.md, "Central pressure from a peripheral waveform").
//!
//! The thesis found finger pressure to give higher and less consistent compliance than
//! carotid pressure, and concludes that carotid pressure should be used "or there should
//! be some transfer function applied to the FP" (chapter 5). The model's pressure is
//! aortic, so a peripheral waveform is first turned into an estimate of the aortic one.
//!
//! Karamanoglu et al. measured aortic and upper-limb (brachial and radial) pressure
//! together in 14 adults and published the mean transfer function, peripheral over
//! aortic, as modulus and phase at 0–9 Hz (their Fig. 2). The numbers below are the
//! digitisation of that figure by P. H. Charlton (`per_cen_TF.m` in
//! github.com/peterhcharlton/transfer_functions, commit 995fa73, MIT licence), at whole
//! hertz. The aortic waveform's harmonic k (frequency k/T for a cycle of period T) is
//! the peripheral one divided by H(k/T), H linearly interpolated between the tabulated
//! frequencies; harmonics above 9 Hz, where the function is not known, are dropped.
//! The result is then re-calibrated, as is conventional, so that its mean and minimum
//! are the peripheral cycle's (the cuff's mean and diastolic pressure): pressure falls
//! little from the aorta to the arm in diastole and in the mean; systolic pressure is
//! amplified.

use serde::{Deserialize, Serialize};

/// Which peripheral waveform is turned into an aortic one.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Transfer {
    /// A radial artery waveform (tonometry or a radial line), or a finger waveform taken
    /// as one: Karamanoglu's radial function.
    RadialToAortic,
    /// A waveform at brachial level, as finger-cuff devices export it after their own
    /// finger-to-brachial reconstruction: Karamanoglu's brachial function.
    BrachialToAortic,
}

/// The frequencies of the tables, Hz.
const FREQUENCIES_HZ: [f64; 10] = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0];

/// |H| and phase (rad) of the radial-over-aortic function at [`FREQUENCIES_HZ`].
const RADIAL: ([f64; 10], [f64; 10]) = (
    [
        1.0, 1.107, 1.471, 2.029, 3.100, 2.371, 1.814, 1.964, 1.686, 1.471,
    ],
    [
        0.0, -0.354, -0.663, -1.215, -2.431, -3.624, -4.376, -5.039, -6.033, -6.586,
    ],
);

/// |H| and phase (rad) of the brachial-over-aortic function at [`FREQUENCIES_HZ`].
const BRACHIAL: ([f64; 10], [f64; 10]) = (
    [
        1.0, 1.075, 1.188, 1.788, 2.5, 2.275, 2.181, 2.65, 2.35, 1.994,
    ],
    [
        0.0, -0.092, -0.277, -0.591, -1.385, -1.754, -2.271, -2.566, -3.009, -3.563,
    ],
);

/// Highest frequency the function is known at, Hz.
pub const MAX_FREQUENCY_HZ: f64 = 9.0;

impl Transfer {
    /// The published peripheral-over-aortic function at `f` Hz: (|H|, phase in rad),
    /// linearly interpolated; `None` above [`MAX_FREQUENCY_HZ`].
    pub fn peripheral_over_aortic(self, f: f64) -> Option<(f64, f64)> {
        if !(0.0..=MAX_FREQUENCY_HZ).contains(&f) {
            return None;
        }
        let (modulus, phase) = match self {
            Transfer::RadialToAortic => RADIAL,
            Transfer::BrachialToAortic => BRACHIAL,
        };
        let i = (f.floor() as usize).min(FREQUENCIES_HZ.len() - 2);
        let w = f - FREQUENCIES_HZ[i];
        let at = |v: &[f64; 10]| v[i] + w * (v[i + 1] - v[i]);
        Some((at(&modulus), at(&phase)))
    }

    /// Its name in uploads and reports.
    pub fn as_str(self) -> &'static str {
        match self {
            Transfer::RadialToAortic => "radial_to_aortic",
            Transfer::BrachialToAortic => "brachial_to_aortic",
        }
    }
}

/// What the transfer did to a visit's pressure, kept with the measurement.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TransferReport {
    /// The function applied.
    pub transfer: Transfer,
    /// Systolic and diastolic pressure of the peripheral cycle, mmHg.
    pub peripheral_sbp: f64,
    /// Diastolic pressure of the peripheral cycle, mmHg (also the central one's).
    pub peripheral_dbp: f64,
    /// Mean of the peripheral cycle, mmHg (also the central one's).
    pub mean_pressure: f64,
    /// Systolic pressure of the central cycle the fits use, mmHg.
    pub central_sbp: f64,
    /// Harmonics kept (those at or below 9 Hz).
    pub harmonics: usize,
}

/// The aortic cycle of the peripheral `cycle` (mmHg, `n` uniform samples over one
/// period of `period` s from the upstroke), before re-calibration: each harmonic k ≤
/// 9 Hz divided by H(k/period), the rest dropped; with the number of harmonics kept.
pub fn filtered(transfer: Transfer, cycle: &[f64], period: f64) -> (Vec<f64>, usize) {
    let n = cycle.len();
    let angle = |k: usize, j: usize| 2.0 * std::f64::consts::PI * (k * j % n) as f64 / n as f64;
    let mean = cycle.iter().sum::<f64>() / n as f64;
    let mut out = vec![mean; n];
    let mut kept = 0;
    for k in 1..n.div_ceil(2) {
        let Some((modulus, phase)) = transfer.peripheral_over_aortic(k as f64 / period) else {
            break;
        };
        kept = k;
        // P_k = Σ p_j e^{−iθ}; the aortic harmonic is P_k / H, H = |H| e^{iφ}.
        let (re, im) = cycle
            .iter()
            .enumerate()
            .fold((0.0, 0.0), |(re, im), (j, p)| {
                let a = angle(k, j);
                (re + p * a.cos(), im - p * a.sin())
            });
        let scale = 2.0 / (n as f64 * modulus);
        let (c, s) = ((-phase).cos(), (-phase).sin());
        let (re, im) = (scale * (re * c - im * s), scale * (re * s + im * c));
        for (j, y) in out.iter_mut().enumerate() {
            let a = angle(k, j);
            *y += re * a.cos() - im * a.sin();
        }
    }
    (out, kept)
}

/// The aortic cycle of the peripheral `cycle` (see [`filtered`]), re-calibrated so that
/// its mean and minimum are those of `cycle`; with what was done.
pub fn to_aortic(transfer: Transfer, cycle: &[f64], period: f64) -> (Vec<f64>, TransferReport) {
    let (central, harmonics) = filtered(transfer, cycle, period);
    let n = cycle.len() as f64;
    let mean = cycle.iter().sum::<f64>() / n;
    let low = cycle.iter().copied().fold(f64::INFINITY, f64::min);
    let high = cycle.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let central_mean = central.iter().sum::<f64>() / n;
    let central_low = central.iter().copied().fold(f64::INFINITY, f64::min);
    // p' = low + (p − central_low)·gain keeps the minimum; the gain sets the mean.
    let gain = (mean - low) / (central_mean - central_low);
    let central: Vec<f64> = central
        .iter()
        .map(|p| low + (p - central_low) * gain)
        .collect();
    let central_sbp = central.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    (
        central,
        TransferReport {
            transfer,
            peripheral_sbp: high,
            peripheral_dbp: low,
            mean_pressure: mean,
            central_sbp,
            harmonics,
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Amplitude and phase (rad) of harmonic `k` of `v`, by a plain DFT.
    fn harmonic(v: &[f64], k: usize) -> (f64, f64) {
        let n = v.len() as f64;
        let (re, im) = v.iter().enumerate().fold((0.0, 0.0), |(re, im), (j, x)| {
            let a = 2.0 * std::f64::consts::PI * (k * j) as f64 / n;
            (re + x * a.cos(), im - x * a.sin())
        });
        (2.0 * (re * re + im * im).sqrt() / n, im.atan2(re))
    }

    /// A cosine of each published frequency comes out divided by the published modulus
    /// and advanced by the published phase (Karamanoglu et al. 1993, Fig. 2, as
    /// digitised): the filter is the published curve at every harmonic.
    #[test]
    fn each_harmonic_is_divided_by_the_published_function() {
        for transfer in [Transfer::RadialToAortic, Transfer::BrachialToAortic] {
            let (modulus, phase) = match transfer {
                Transfer::RadialToAortic => RADIAL,
                Transfer::BrachialToAortic => BRACHIAL,
            };
            for k in 1..=9 {
                // A 1 s cycle: harmonic k is k Hz.
                let n = 200;
                let wave: Vec<f64> = (0..n)
                    .map(|j| {
                        80.0 + 10.0
                            * (2.0 * std::f64::consts::PI * (k * j) as f64 / n as f64 + 0.3).cos()
                    })
                    .collect();
                let (out, kept) = filtered(transfer, &wave, 1.0);
                assert_eq!(kept, 9);
                let (amplitude, angle) = harmonic(&out, k);
                assert!(
                    (amplitude - 10.0 / modulus[k]).abs() < 1e-9,
                    "{transfer:?} {k} Hz"
                );
                let shift = (angle - 0.3 + phase[k]).rem_euclid(2.0 * std::f64::consts::PI);
                assert!(
                    shift.min(2.0 * std::f64::consts::PI - shift) < 1e-9,
                    "{transfer:?} {k} Hz"
                );
                let mean = out.iter().sum::<f64>() / n as f64;
                assert!((mean - 80.0).abs() < 1e-9);
            }
        }
    }

    /// Between the tabulated frequencies the function is the straight line between
    /// them; above 9 Hz it is not known and the harmonic is dropped.
    #[test]
    fn between_the_published_frequencies_the_function_is_interpolated() {
        let (m, p) = Transfer::RadialToAortic
            .peripheral_over_aortic(3.25)
            .unwrap();
        assert!((m - (2.029 + 0.25 * (3.100 - 2.029))).abs() < 1e-12);
        assert!((p - (-1.215 + 0.25 * (-2.431 + 1.215))).abs() < 1e-12);
        assert!(
            Transfer::BrachialToAortic
                .peripheral_over_aortic(9.01)
                .is_none()
        );
        // A 0.8 s cycle: harmonic 12 is 15 Hz, dropped.
        let n = 100;
        let wave: Vec<f64> = (0..n)
            .map(|j| 90.0 + 5.0 * (2.0 * std::f64::consts::PI * (12 * j) as f64 / n as f64).sin())
            .collect();
        let (out, kept) = filtered(Transfer::RadialToAortic, &wave, 0.8);
        assert_eq!(kept, 7, "harmonics up to 8.75 Hz");
        assert!(out.iter().all(|p| (p - 90.0).abs() < 1e-9));
    }
}
