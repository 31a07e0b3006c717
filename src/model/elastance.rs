//! Normalised double-Hill activation of the left ventricle.
//!
//! MODEL.md, "Elastance activation e(t)"; thesis paper 1, appendix A (after
//! Stergiopoulos et al. 1996):
//!
//! ```text
//! e(t) = α · h1/(1 + h1) · 1/(1 + h2),  h1 = (t/(k1·t_peak))^1.32,  h2 = (t/(k2·t_peak))^21.9
//! α = 1.672, k1 = 0.7073, k2 = 1.1858
//! E(t) = (E_max − E_min) · e(t mod T) + E_min
//! ```

/// Normalisation α that puts e(t_peak) = 1.
pub const ALPHA: f64 = 1.672;
/// Contraction time constant as a fraction of t_peak.
pub const K1: f64 = 0.7073;
/// Relaxation time constant as a fraction of t_peak.
pub const K2: f64 = 1.1858;
/// Contraction steepness n1.
pub const N1: f64 = 1.32;
/// Relaxation steepness n2.
pub const N2: f64 = 21.9;

/// The activation curve of one ventricle, with its logarithms precomputed so that
/// each evaluation costs one `ln` and two `exp`.
#[derive(Clone, Copy, Debug)]
pub struct Activation {
    ln_a1: f64,
    ln_a2: f64,
    e_min: f64,
    e_span: f64,
}

impl Activation {
    /// Activation peaking at `t_peak` s, between `e_min` and `e_max` mmHg/mL.
    pub fn new(t_peak: f64, e_min: f64, e_max: f64) -> Self {
        Activation {
            ln_a1: (K1 * t_peak).ln(),
            ln_a2: (K2 * t_peak).ln(),
            e_min,
            e_span: e_max - e_min,
        }
    }

    /// Normalised activation e(t) ∈ [0, 1] at `t` s after the cycle start (0 ≤ t < T).
    #[inline]
    pub fn normalised(&self, t: f64) -> f64 {
        if t <= 0.0 {
            return 0.0;
        }
        let ln_t = t.ln();
        let h1 = (N1 * (ln_t - self.ln_a1)).exp();
        let h2 = (N2 * (ln_t - self.ln_a2)).exp();
        ALPHA * h1 / (1.0 + h1) / (1.0 + h2)
    }

    /// e(t) and its time derivative de/dt (1/s). Since e depends on t/t_peak only,
    /// ∂e/∂t_peak = −(t/t_peak)·de/dt.
    #[inline]
    pub fn with_rate(&self, t: f64) -> (f64, f64) {
        if t <= 0.0 {
            return (0.0, 0.0);
        }
        let ln_t = t.ln();
        let h1 = (N1 * (ln_t - self.ln_a1)).exp();
        let h2 = (N2 * (ln_t - self.ln_a2)).exp();
        let e = ALPHA * h1 / (1.0 + h1) / (1.0 + h2);
        (e, e * (N1 / (1.0 + h1) - N2 * h2 / (1.0 + h2)) / t)
    }

    /// E_max − E_min, mmHg/mL.
    pub fn span(&self) -> f64 {
        self.e_span
    }

    /// Elastance E(t) = (E_max − E_min)·e(t) + E_min, mmHg/mL.
    #[inline]
    pub fn elastance(&self, t: f64) -> f64 {
        self.e_span * self.normalised(t) + self.e_min
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Direct transcription of the formula with `powf`, as an independent check.
    fn reference(t: f64, t_peak: f64) -> f64 {
        let h1 = (t / (K1 * t_peak)).powf(N1);
        let h2 = (t / (K2 * t_peak)).powf(N2);
        ALPHA * h1 / (1.0 + h1) / (1.0 + h2)
    }

    #[test]
    fn activation_peaks_at_one_at_t_peak() {
        for t_peak in [0.15, 0.3, 0.442] {
            let a = Activation::new(t_peak, 0.0, 1.0);
            let n = 200_000;
            let (t_max, e_max) = (1..n)
                .map(|i| {
                    let t = 2.0 * t_peak * i as f64 / n as f64;
                    (t, a.normalised(t))
                })
                .fold((0.0, 0.0), |acc, x| if x.1 > acc.1 { x } else { acc });
            assert!(
                (e_max - 1.0).abs() < 1e-3,
                "peak {e_max} for t_peak {t_peak}"
            );
            assert!(
                (t_max - t_peak).abs() < 2e-3 * t_peak,
                "peak at {t_max} for {t_peak}"
            );
        }
    }

    #[test]
    fn rate_matches_a_central_difference() {
        let a = Activation::new(0.3, 0.0, 1.0);
        for i in 1..80 {
            let t = 0.8 * i as f64 / 80.0;
            let h = 1e-6;
            let fd = (a.normalised(t + h) - a.normalised(t - h)) / (2.0 * h);
            let (e, rate) = a.with_rate(t);
            approx::assert_relative_eq!(e, a.normalised(t), max_relative = 1e-15);
            approx::assert_abs_diff_eq!(rate, fd, epsilon = 1e-6 * fd.abs().max(1.0));
        }
    }

    #[test]
    fn log_form_matches_the_power_form() {
        let a = Activation::new(0.3, 0.03, 1.5);
        for i in 1..100 {
            let t = 0.85 * i as f64 / 100.0;
            let want = 1.47 * reference(t, 0.3) + 0.03;
            approx::assert_relative_eq!(a.elastance(t), want, max_relative = 1e-13);
        }
        assert_eq!(a.elastance(0.0), 0.03);
    }
}
