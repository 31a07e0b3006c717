//! Normalised double-Hill activation of the left ventricle.
//!
//! docs/model.md, "The ventricle's activation"; thesis paper 1, appendix A (after
//! Stergiopoulos et al. 1996):
//!
//! ```text
//! e(t) = α · h1/(1 + h1) · 1/(1 + h2),  h1 = (t/(k1·t_peak))^1.32,  h2 = (t/(k2·t_peak))^21.9
//! α = 1.672, k1 = 0.7073, k2 = 1.1858
//! E(t) = (E_max − E_min) · e(t mod T) + E_min
//! ```

use super::power::FixedPower;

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

const _: () = assert!(N1 == 33.0 / 25.0, "RISE is x^(33/25)");
/// x ↦ x^N1, for h1 = (t/(k1·t_peak))^N1 below the table.
static RISE: std::sync::LazyLock<FixedPower> = std::sync::LazyLock::new(|| FixedPower::new(33, 25));

/// The activation curve of one ventricle. e depends on τ = t/t_peak alone, so it is read
/// from one process-wide table of e(τ) (built on first use) where that covers τ, and from
/// the formula (one `ln`, two `exp`) outside it.
#[derive(Clone, Copy, Debug)]
pub struct Activation {
    /// The table, fetched once here rather than through [`TABLE`]'s initialisation
    /// check at every evaluation.
    table: &'static ActivationTable,
    /// x ↦ x^N1, fetched once like the table.
    rise: &'static FixedPower,
    inv_t_peak: f64,
    inv_a1: f64,
    ln_a1: f64,
    ln_a2: f64,
    e_min: f64,
    e_span: f64,
}

impl Activation {
    /// Activation peaking at `t_peak` s, between `e_min` and `e_max` mmHg/mL.
    pub fn new(t_peak: f64, e_min: f64, e_max: f64) -> Self {
        Activation {
            table: &TABLE,
            rise: &RISE,
            inv_t_peak: 1.0 / t_peak,
            inv_a1: 1.0 / (K1 * t_peak),
            ln_a1: (K1 * t_peak).ln(),
            ln_a2: (K2 * t_peak).ln(),
            e_min,
            e_span: e_max - e_min,
        }
    }

    /// Normalised activation e(t) ∈ [0, 1] at `t` s after the cycle start (0 ≤ t < T).
    #[inline(always)]
    pub fn normalised(&self, t: f64) -> f64 {
        match self.table.piece(t * self.inv_t_peak) {
            Some((c, s)) => polynomial(c, s),
            None => self.formula(t).0,
        }
    }

    /// e(t) and its time derivative de/dt (1/s). Since e depends on t/t_peak only,
    /// ∂e/∂t_peak = −(t/t_peak)·de/dt. Inside the table the rate is the derivative of
    /// the interpolant itself, so it is the exact derivative of the e the model uses.
    #[inline(always)]
    pub fn with_rate(&self, t: f64) -> (f64, f64) {
        match self.table.piece(t * self.inv_t_peak) {
            Some((c, s)) => {
                let (e, de_ds) = polynomial_with_slope(c, s);
                (e, de_ds * self.table.ds_dtau * self.inv_t_peak)
            }
            None => self.formula(t),
        }
    }

    /// e and de/dt from the formula: below the table (where h2 does not count)
    /// h1 = (t/(k1·t_peak))^n1 from [`FixedPower`]'s tables; above it, with the
    /// logarithms of k1·t_peak and k2·t_peak precomputed,
    /// h_i = exp(n_i·(ln t − ln(k_i·t_peak))).
    fn formula(&self, t: f64) -> (f64, f64) {
        if t <= 0.0 {
            return (0.0, 0.0);
        }
        if t * self.inv_t_peak < TAU_LO {
            let h1 = self.rise.pow(t * self.inv_a1);
            let inv1 = 1.0 / (1.0 + h1);
            // Below the table h2 = (τ/k2)^21.9 < 5e-22, so 1/(1 + h2) rounds to exactly
            // 1 and N2·h2/(1 + h2) vanishes beside N1/(1 + h1) ≥ 0.66: the same bits
            // without the second `exp`.
            let e = ALPHA * h1 * inv1;
            return (e, e * (N1 * inv1) / t);
        }
        let ln_t = t.ln();
        let h1 = (N1 * (ln_t - self.ln_a1)).exp();
        let inv1 = 1.0 / (1.0 + h1);
        let h2 = (N2 * (ln_t - self.ln_a2)).exp();
        let inv2 = 1.0 / (1.0 + h2);
        let e = ALPHA * h1 * inv1 * inv2;
        (e, e * (N1 * inv1 - N2 * h2 * inv2) / t)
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

/// e(τ), τ = t/t_peak, by the formula: the reference the table is built from.
fn normalised_of_tau(tau: f64) -> f64 {
    let h1 = (tau / K1).powf(N1);
    let h2 = (tau / K2).powf(N2);
    ALPHA * h1 / (1.0 + h1) / (1.0 + h2)
}

/// Polynomial degree of each table piece.
const DEGREE: usize = 9; // estrin9 is written for this degree
/// Pieces per unit of τ.
const PIECES_PER_TAU: f64 = 64.0;
/// The table covers τ ∈ [TAU_LO, TAU_HI). Below, h1 = (τ/k1)^1.32 has an unbounded
/// second derivative at 0, which polynomials follow only on ever shorter pieces; above,
/// e < 5e-12 and falling as τ^−21.9. Both ends are short, rarely visited stretches of
/// the cycle (the first 4 % and the late diastole).
const TAU_LO: f64 = 1.0 / 8.0;
const TAU_HI: f64 = 4.0;
/// Number of pieces: (TAU_HI − TAU_LO)·PIECES_PER_TAU.
const PIECES: usize = 248;
const _: () = assert!((TAU_HI - TAU_LO) * PIECES_PER_TAU == PIECES as f64);

/// e(τ) on [TAU_LO, TAU_HI) as piecewise polynomials of degree [`DEGREE`]: on each piece
/// [a, a + δ] (δ = 1/64), the interpolant of the formula at the DEGREE + 1 Chebyshev
/// points, written in the local variable s = 2(τ − a)/δ − 1 ∈ [−1, 1].
///
/// Error: the interpolant of degree n is within 2·(δ/4)^(n+1)·max|e^(n+1)|/(n+1)!
/// of the function. Measured against the formula in double precision over the whole
/// table (degree 7, 9, 11 at 32, 64, 128 pieces per unit, 200 points per piece): degree
/// 9 at 64 reaches the formula's own rounding, |Δe| ≤ 3e-15 near τ = 1.2 where the
/// τ^21.9 term turns; degree 7 at 64 leaves 1e-13. The tests check |Δe| ≤ 1e-14 and
/// E to 1e-13 relative. One evaluation is 9 multiply–adds instead of one `ln`, two
/// `exp` and divisions; the table is 248 pieces, 20 kB.
pub struct ActivationTable {
    /// Monomial coefficients in s, lowest first, one row per piece.
    pieces: Box<[[f64; DEGREE + 1]; PIECES]>,
    /// ds/dτ = 2/δ.
    ds_dtau: f64,
}

impl std::fmt::Debug for ActivationTable {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "ActivationTable({PIECES} pieces of degree {DEGREE})")
    }
}

/// The process-wide table, built on first use (2 480 evaluations of the formula).
pub static TABLE: std::sync::LazyLock<ActivationTable> =
    std::sync::LazyLock::new(ActivationTable::build);

impl ActivationTable {
    fn build() -> Self {
        let n = DEGREE + 1;
        let width = 1.0 / PIECES_PER_TAU;
        let nodes: Vec<f64> = (0..n)
            .map(|k| (std::f64::consts::PI * (k as f64 + 0.5) / n as f64).cos())
            .collect();
        // Monomial coefficients of the Chebyshev polynomials T_0 … T_DEGREE.
        let mut cheb = vec![[0.0f64; DEGREE + 1]; n];
        cheb[0][0] = 1.0;
        cheb[1][1] = 1.0;
        for j in 2..n {
            for i in 0..n {
                let shifted = if i > 0 { 2.0 * cheb[j - 1][i - 1] } else { 0.0 };
                cheb[j][i] = shifted - cheb[j - 2][i];
            }
        }
        let pieces: Vec<[f64; DEGREE + 1]> = (0..PIECES)
            .map(|p| {
                let mid = TAU_LO + (p as f64 + 0.5) * width;
                let f: Vec<f64> = nodes
                    .iter()
                    .map(|s| normalised_of_tau(mid + 0.5 * width * s))
                    .collect();
                let mut monomial = [0.0; DEGREE + 1];
                for (j, t_j) in cheb.iter().enumerate() {
                    let c: f64 = (0..n)
                        .map(|k| {
                            f[k] * (std::f64::consts::PI * j as f64 * (k as f64 + 0.5) / n as f64)
                                .cos()
                        })
                        .sum::<f64>()
                        * if j == 0 { 1.0 } else { 2.0 }
                        / n as f64;
                    for (m, t) in monomial.iter_mut().zip(t_j) {
                        *m += c * t;
                    }
                }
                monomial
            })
            .collect();
        ActivationTable {
            pieces: pieces.try_into().expect("PIECES pieces"),
            ds_dtau: 2.0 * PIECES_PER_TAU,
        }
    }

    /// The piece covering τ and the local variable s there, or `None` outside the table.
    #[inline]
    fn piece(&self, tau: f64) -> Option<(&[f64; DEGREE + 1], f64)> {
        if !(TAU_LO..TAU_HI).contains(&tau) {
            return None;
        }
        let x = (tau - TAU_LO) * PIECES_PER_TAU;
        // x ∈ [0, PIECES] here, so the conversion through i32 (one instruction, where a
        // float-to-usize conversion takes a dozen) loses nothing.
        let index = ((x as i32) as usize).min(PIECES - 1);
        Some((&self.pieces[index], 2.0 * (x - index as f64) - 1.0))
    }
}

/// p(s) of degree 9 by Estrin's scheme: pairs, then pairs of pairs, in powers s², s⁴,
/// s⁸, so the chain of dependent operations is 4 levels deep instead of Horner's 9 (the
/// evaluations sit on the integrator's critical path).
#[inline]
fn estrin9(c: &[f64; 10], s: f64) -> f64 {
    let s2 = s * s;
    let s4 = s2 * s2;
    let p01 = c[0] + c[1] * s;
    let p23 = c[2] + c[3] * s;
    let p45 = c[4] + c[5] * s;
    let p67 = c[6] + c[7] * s;
    let p89 = c[8] + c[9] * s;
    (p01 + p23 * s2) + (p45 + p67 * s2) * s4 + p89 * (s4 * s4)
}

/// p(s) of the table's degree.
#[inline]
fn polynomial(c: &[f64; DEGREE + 1], s: f64) -> f64 {
    estrin9(c, s)
}

/// p(s) and p'(s), the slope as the degree-8 polynomial Σ j·c_j·s^(j−1) by Estrin's
/// scheme.
#[inline]
fn polynomial_with_slope(c: &[f64; DEGREE + 1], s: f64) -> (f64, f64) {
    let s2 = s * s;
    let s4 = s2 * s2;
    let d01 = c[1] + 2.0 * c[2] * s;
    let d23 = 3.0 * c[3] + 4.0 * c[4] * s;
    let d45 = 5.0 * c[5] + 6.0 * c[6] * s;
    let d67 = 7.0 * c[7] + 8.0 * c[8] * s;
    let slope = (d01 + d23 * s2) + (d45 + d67 * s2) * s4 + 9.0 * c[9] * (s4 * s4);
    (estrin9(c, s), slope)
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

    /// The table against the formula over its whole range and across both ends: e to
    /// 1e-14 absolute, de/dt to 1e-11 of its largest value.
    #[test]
    fn the_table_follows_the_formula() {
        let t_peak = 0.3;
        let a = Activation::new(t_peak, 0.0, 1.0);
        let rate_scale = (1..10_000)
            .map(|i| a.formula(i as f64 * 1e-4).1.abs())
            .fold(0.0, f64::max);
        let (mut worst_e, mut worst_rate) = (0.0f64, 0.0f64);
        for i in 0..=400_000 {
            let t = 5.0 * t_peak * i as f64 / 400_000.0;
            let (e, rate) = a.with_rate(t);
            assert_eq!(e, a.normalised(t));
            let (e_formula, rate_formula) = a.formula(t);
            worst_e = worst_e.max((e - reference(t, t_peak)).abs());
            worst_rate = worst_rate.max((rate - rate_formula).abs() / rate_scale);
            assert!(e >= 0.0 && (e - e_formula).abs() <= 1e-14, "e({t}) = {e}");
        }
        assert!(worst_e <= 1e-14, "largest |Δe| {worst_e:e}");
        assert!(
            worst_rate <= 1e-11,
            "largest relative Δ(de/dt) {worst_rate:e}"
        );
        eprintln!("table: |Δe| ≤ {worst_e:e}, |Δ(de/dt)| ≤ {worst_rate:e} of max");
    }
}
