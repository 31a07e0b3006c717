//! The isolated three-element Windkessel: the arteries alone, driven by a measured aortic
//! flow, without the ventricle (`docs/model.md`, "The isolated Windkessel"; thesis,
//! chapter 9, future work: compare the combined model's arterial parameters with an
//! isolated Windkessel fitted to the same pressure and flow).
//!
//! With the flow Q(t) given, the pressure is
//!
//! ```text
//!     P(t) = P_c(t) + Z_ao·Q(t),     C_ao·dP_c/dt = Q(t) − (P_c − P_out)/R_sys,
//! ```
//!
//! the combined model's arteries exactly (there P_ao = P_sa + Z_ao·Q_lvao, since the
//! valve's flow is (P_lv − P_sa)/Z_ao while it is open and zero otherwise), with the
//! venous pressure P_out fixed. The flow is known at N uniform samples over one period T
//! and taken as linear between them (wrapping from the last sample to the first), so
//! the periodic solution is exact for that flow: with x = P_c − P_out, τ = R·C and
//! h = T/N,
//!
//! ```text
//!     x_{k+1} = a·x_k + (q_k·g₀ + (q_{k+1} − q_k)·g₁)/C,   a = e^{−h/τ},
//!     g₀ = τ·(1 − a),   g₁ = τ − τ·g₀/h,
//!     x_0 = (the x_N reached from x_0 = 0) / (1 − e^{−T/τ}),
//! ```
//!
//!
//! The map from the flow samples to the pressure samples is linear, time-invariant and
//! periodic, so circulant: the flow's harmonic q_k = e^{iωk}, ω = 2πm/N, gives the
//! pressure H_m·e^{iωk} over P_out, with the discrete transfer function
//!
//! ```text
//!     H_m = (g₀ − g₁ + g₁·e^{iω}) / (C·(e^{iω} − a)) + Z,     H_0 = R + Z.
//! ```

use nalgebra::Complex;

/// The three elements and the outflow pressure of an isolated Windkessel.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Windkessel {
    /// Peripheral resistance R_sys, mmHg·s/mL.
    pub r_sys: f64,
    /// Arterial compliance C_ao, mL/mmHg.
    pub c_ao: f64,
    /// Characteristic impedance Z_ao, mmHg·s/mL.
    pub z_ao: f64,
    /// Outflow (venous) pressure P_out, mmHg.
    pub p_out: f64,
}

impl Windkessel {
    /// The periodic pressure, mmHg, at the times k·T/N of the N flow samples `flow`
    /// (mL/s) over the period `period` (s) (module documentation). The parameters must
    /// be positive and there must be at least two samples.
    pub fn pressure(&self, flow: &[f64], period: f64) -> Vec<f64> {
        let n = flow.len();
        assert!(n >= 2, "the flow needs at least two samples");
        let tau = self.r_sys * self.c_ao;
        let h = period / n as f64;
        let one_minus_a = -(-h / tau).exp_m1();
        let a = 1.0 - one_minus_a;
        let g0 = tau * one_minus_a;
        let g1 = tau - tau * g0 / h;
        // X = C·x, one step on.
        let step = |k: usize, x: f64| {
            let q = flow[k];
            a * x + q * g0 + (flow[(k + 1) % n] - q) * g1
        };
        let from_zero = (0..n).fold(0.0, |x, k| step(k, x));
        let mut x = from_zero / -(-period / tau).exp_m1();
        let mut pressure = Vec::with_capacity(n);
        for (k, &q) in flow.iter().enumerate() {
            pressure.push(self.p_out + x / self.c_ao + self.z_ao * q);
            x = step(k, x);
        }
        pressure
    }

    /// The discrete transfer function from flow to pressure, mmHg·s/mL, of a cycle of
    /// `samples` samples over `period` s, at each unit phasor e^{iω} of `phasors`
    /// (ω = 2πm/N for harmonic m; module documentation).
    pub fn transfer(
        &self,
        phasors: &[Complex<f64>],
        samples: usize,
        period: f64,
    ) -> Vec<Complex<f64>> {
        let tau = self.r_sys * self.c_ao;
        let h = period / samples as f64;
        let one_minus_a = -(-h / tau).exp_m1();
        let g0 = tau * one_minus_a;
        let g1 = tau - tau * g0 / h;
        phasors
            .iter()
            .map(|&e| {
                // e − a = (e − 1) + (1 − a), kept apart so that ω = 0 gives exactly 1 − a.
                let denominator = (e - 1.0 + one_minus_a) * self.c_ao;
                (g0 - g1 + e * g1) / denominator + self.z_ao
            })
            .collect()
    }
}

/// The unit phasors e^{2πim/N} of the harmonics m = 0…⌊N/2⌋ of an N-sample cycle.
pub fn harmonic_phasors(samples: usize) -> Vec<Complex<f64>> {
    (0..=samples / 2)
        .map(|m| Complex::from_polar(1.0, 2.0 * std::f64::consts::PI * m as f64 / samples as f64))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    const WK: Windkessel = Windkessel {
        r_sys: 1.11,
        c_ao: 1.13,
        z_ao: 0.033,
        p_out: 6.0,
    };

    /// For Q = Q₀ + Q₁·sin ωt the periodic pressure is known in closed form:
    /// P = P_out + R·Q₀ + Z·Q + Q₁·|H|·sin(ωt + arg H), H = R/(1 + iωRC).
    #[test]
    fn a_sinusoidal_flow_gives_the_analytic_pressure() {
        let (period, n) = (0.85, 4000);
        let omega = 2.0 * PI / period;
        let (q0, q1) = (80.0, 120.0);
        let t: Vec<f64> = (0..n).map(|k| k as f64 * period / n as f64).collect();
        let flow: Vec<f64> = t.iter().map(|t| q0 + q1 * (omega * t).sin()).collect();
        let p = WK.pressure(&flow, period);
        let wrc = omega * WK.r_sys * WK.c_ao;
        let gain = WK.r_sys / (1.0 + wrc * wrc).sqrt();
        let phase = -wrc.atan();
        for (k, &t) in t.iter().enumerate() {
            let exact = WK.p_out
                + WK.r_sys * q0
                + WK.z_ao * flow[k]
                + q1 * gain * (omega * t + phase).sin();
            assert!((p[k] - exact).abs() < 1e-4, "t = {t}: {} vs {exact}", p[k]);
        }
    }

    #[test]
    fn the_mean_pressure_is_the_outflow_pressure_plus_the_resistances_times_the_mean_flow() {
        let (period, n) = (0.8, 160);
        let flow: Vec<f64> = (0..n)
            .map(|k| {
                if k < 50 {
                    300.0 * (PI * k as f64 / 50.0).sin()
                } else {
                    0.0
                }
            })
            .collect();
        let p = WK.pressure(&flow, period);
        // Over a period the compliance's flow averages to zero: mean x = R·mean Q for a
        // flow linear between samples, whose mean is the samples' mean.
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        let expected = WK.p_out + (WK.r_sys + WK.z_ao) * mean(&flow);
        // x's sample mean differs from its time mean by O(h²).
        assert!(
            (mean(&p) - expected).abs() < 0.05,
            "{} vs {expected}",
            mean(&p)
        );
    }

    /// The transfer function is the time-domain solution's: the flow's harmonic m,
    /// driven through the recursion, comes out as H_m times it.
    #[test]
    fn the_transfer_function_is_the_recursion_s_response_to_each_harmonic() {
        let (period, n) = (0.85, 64);
        let transfer = WK.transfer(&harmonic_phasors(n), n, period);
        for m in [0, 1, 5, 31, 32] {
            let omega = 2.0 * PI * m as f64 / n as f64;
            let cos: Vec<f64> = (0..n).map(|k| (omega * k as f64).cos()).collect();
            let sin: Vec<f64> = (0..n).map(|k| (omega * k as f64).sin()).collect();
            let (pc, ps) = (WK.pressure(&cos, period), WK.pressure(&sin, period));
            let h = transfer[m];
            for k in 0..n {
                // Re(H·e^{iωk}) and Im(H·e^{iωk}) are the responses to cos and sin.
                let z = h * Complex::from_polar(1.0, omega * k as f64);
                assert!((pc[k] - WK.p_out - z.re).abs() < 1e-9, "m {m}, k {k}");
                assert!((ps[k] - WK.p_out - z.im).abs() < 1e-9, "m {m}, k {k}");
            }
        }
        let h0 = transfer[0];
        assert!((h0.re - WK.r_sys - WK.z_ao).abs() < 1e-12 && h0.im == 0.0);
    }
}
