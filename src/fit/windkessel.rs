//! Fitting the isolated three-element Windkessel ([`crate::model::Windkessel`]) to a
//! visit: the measured flow in, the measured pressure out (`docs/model.md`, "The
//! isolated Windkessel"; thesis chapter 9, future work), beside the combined model.
//!
//! **Its likelihood** (`docs/likelihood.md`, "The isolated Windkessel") is the visit's
//! noise model for the two waveforms: pressure samples p_k = P_k + ε_k with SD s_p and
//! flow samples q_k = Q_k + η_k with SD s_q, both independent, both the SDs settled by
//! the combined fit. The flow drives the model, so its noise reaches the pressure:
//! with the flow linear between samples the model is a circulant linear map,
//! P = P_out + A(θ)·Q, whose eigenvalues are the discrete transfer function H_m at the
//! harmonics m (module [`crate::model::Windkessel`]), and p − P_out − A·q = ε − A·η
//! has covariance s_p²·I + s_q²·A·Aᵀ. Maximising the likelihood over the unknown true
//! flow as well (the functional errors-in-variables model, as Deming regression) leaves
//!
//! ```text
//!     −ln L(θ) = ½ Σ_m |p̂_m − N·P_out·[m = 0] − H_m(θ)·q̂_m|² / (N·(s_p² + s_q²·|H_m(θ)|²))
//! ```
//!
//! over the harmonics of the measured waveforms' discrete Fourier transforms p̂, q̂ (each
//! pair m, N − m once, counted twice): the residuals are weighted per harmonic by how
//! much flow noise the model passes to the pressure there. Taking the measured flow as
//! exact instead (s_q = 0) makes R_sys look determined to ±0.2 % and its interval miss
//! the truth of independently simulated visits in most draws: the mean flow, which
//! fixes R_sys + Z_ao, is itself uncertain by s_q/√N. The outflow pressure is fixed at
//! the combined model's venous pressure [`crate::model::P_SV_OPEN`], so that R_sys means
//! the same in both; the cuff's SBP and DBP are no separate terms (the waveform was
//! calibrated to them).
//!
//! **Its trust report** is the combined model's: R_sys, C_ao and Z_ao free in paper 2's
//! boxes, nine deterministic starts (the corners of the box's inner half and its
//! centre) by the same trust-region-reflective solver, local standard errors and the
//! locally identifiable subset from the Jacobian ([`super::uncertainty::from_jacobian`]),
//! each 95 % interval where the profile likelihood rises ½·χ²₁(0.95) = 1.92 above the
//! optimum (each profile point a refit of the other two), and the label of
//! [`super::determination`].

use super::determination::{box_coordinate, log_scale};
use super::interval::{END_TOLERANCE, HALF_CHI2_95, inside_logit, inverse_logit};
use super::problem::Bound;
use super::setup::{Measurement, paper2_bound};
use super::trf::{LeastSquaresProblem, Termination, TrfOptions, XScale, least_squares};
use super::uncertainty::{AT_BOUND_FRACTION, GroupNoise, LocalUncertainty, from_jacobian};
use super::visit::{COST_AGREEMENT, COST_FLOOR};
use crate::model::{P_SV_OPEN, ParamName, Windkessel, harmonic_phasors};
use nalgebra::{Complex, DMatrix, DVector};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::f64::consts::{PI, SQRT_2};

/// The free parameters of the isolated Windkessel, in the order of the optimisation
/// vector.
pub const FREE: [ParamName; 3] = [ParamName::RSys, ParamName::CAo, ParamName::ZAo];

/// Bisection steps spent on one interval end at most.
const MAX_END_STEPS: usize = 60;

/// One start of the isolated fit and where it ended.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WindkesselStart {
    /// The start (R_sys, C_ao, Z_ao).
    pub start: [f64; 3],
    /// Where the solver stopped.
    pub x: [f64; 3],
    /// −ln L + const at `x`.
    pub cost: f64,
    /// Why the solver stopped.
    pub termination: Termination,
}

/// Whether the starts found one minimum.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WindkesselConvergence {
    /// The best fit stopped on a tolerance and at least half of the starts reached its
    /// cost (within 1e-6 relative).
    pub converged: bool,
    /// Starts run.
    pub starts: usize,
    /// Starts that reached the best cost.
    pub agreeing: usize,
    /// Why `converged` is false, in words.
    pub reasons: Vec<String>,
}

/// The isolated Windkessel fitted to one visit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WindkesselFit {
    /// The estimate of R_sys, C_ao and Z_ao (mmHg·s/mL, mL/mmHg, mmHg·s/mL).
    pub estimate: BTreeMap<ParamName, f64>,
    /// The estimate divided by the body surface area.
    pub estimate_bsa_indexed: BTreeMap<ParamName, f64>,
    /// The outflow pressure P_out, mmHg: fixed, the combined model's venous pressure.
    pub p_out: f64,
    /// The waveforms' noise SDs the likelihood uses (the combined fit's).
    pub noise: WaveformNoise,
    /// −ln L + const at the estimate.
    pub cost: f64,
    /// Whether the starts found one minimum.
    pub convergence: WindkesselConvergence,
    /// Standard errors, 95 % likelihood-ratio intervals inside the box, the local rank
    /// and each parameter's label, as the combined fit reports them.
    pub uncertainty: LocalUncertainty,
    /// Every start and its fit.
    pub starts: Vec<WindkesselStart>,
    /// The fitted pressure at the measurement's sample times, mmHg.
    pub pressure_fitted: Vec<f64>,
}

/// Why the isolated Windkessel could not be fitted.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum WindkesselError {
    /// The measurement is unusable.
    #[error("{0}")]
    Measurement(String),
    /// No start could be fitted.
    #[error("no start of the isolated Windkessel could be fitted: {0}")]
    Solver(String),
}

/// The measured waveforms' harmonics m = 0…⌊N/2⌋: p̂_m and q̂_m, Σ_k x_k·e^{−2πimk/N}.
struct Spectra {
    pressure: Vec<Complex<f64>>,
    flow: Vec<Complex<f64>>,
    /// e^{2πim/N} of each harmonic.
    phasors: Vec<Complex<f64>>,
    samples: usize,
}

impl Spectra {
    fn of(pressure: &[f64], flow: &[f64]) -> Spectra {
        let n = pressure.len();
        let dft = |x: &[f64]| -> Vec<Complex<f64>> {
            (0..=n / 2)
                .map(|m| {
                    x.iter()
                        .enumerate()
                        .map(|(k, &v)| {
                            let angle = -2.0 * PI * ((m * k) % n) as f64 / n as f64;
                            Complex::from_polar(v, angle)
                        })
                        .sum()
                })
                .collect()
        };
        Spectra {
            pressure: dft(pressure),
            flow: dft(flow),
            phasors: harmonic_phasors(n),
            samples: n,
        }
    }
}

/// The isolated Windkessel's whitened residuals (module documentation), one real
/// number per degree of freedom of the spectrum: harmonic 0 (and N/2 for even N) real,
/// the others' real and imaginary parts times √2. The parameters `fixed` are held and
/// the rest (`free`, indices into [`FREE`]) are the optimisation vector.
struct Problem<'a> {
    spectra: &'a Spectra,
    period: f64,
    noise: WaveformNoise,
    free: Vec<usize>,
    fixed: [f64; 3],
}

impl Problem<'_> {
    fn windkessel(&self, x: &DVector<f64>) -> Windkessel {
        let mut v = self.fixed;
        for (i, &j) in self.free.iter().enumerate() {
            v[j] = x[i];
        }
        Windkessel {
            r_sys: v[0],
            c_ao: v[1],
            z_ao: v[2],
            p_out: P_SV_OPEN,
        }
    }

    fn whitened(&self, wk: &Windkessel) -> DVector<f64> {
        let n = self.spectra.samples;
        let (sp2, sq2) = (self.noise.pressure.powi(2), self.noise.flow.powi(2));
        let mut r = Vec::with_capacity(n);
        let transfer = wk.transfer(&self.spectra.phasors, n, self.period);
        for (m, &h) in transfer.iter().enumerate() {
            let mut residual = self.spectra.pressure[m] - h * self.spectra.flow[m];
            if m == 0 {
                residual -= n as f64 * wk.p_out;
            }
            let scale = (n as f64 * (sp2 + sq2 * h.norm_sqr())).sqrt();
            if m == 0 || 2 * m == n {
                r.push(residual.re / scale);
            } else {
                r.push(SQRT_2 * residual.re / scale);
                r.push(SQRT_2 * residual.im / scale);
            }
        }
        DVector::from_vec(r)
    }

    /// Central-difference Jacobian at `x` (relative step 1e-6).
    fn central_jacobian(&self, x: &DVector<f64>) -> DMatrix<f64> {
        let columns: Vec<DVector<f64>> = (0..x.len())
            .map(|i| {
                let step = 1e-6 * x[i].abs().max(1e-12);
                let (mut up, mut down) = (x.clone(), x.clone());
                up[i] += step;
                down[i] -= step;
                (self.whitened(&self.windkessel(&up)) - self.whitened(&self.windkessel(&down)))
                    / (2.0 * step)
            })
            .collect();
        DMatrix::from_columns(&columns)
    }
}

impl LeastSquaresProblem for Problem<'_> {
    fn residuals(&self, x: &DVector<f64>) -> Option<DVector<f64>> {
        x.iter()
            .all(|v| *v > 0.0)
            .then(|| self.whitened(&self.windkessel(x)))
            .filter(|r| r.iter().all(|v| v.is_finite()))
    }
}

/// The noise SDs of the visit's waveforms, as the combined fit settled them.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct WaveformNoise {
    /// Of the pressure samples, mmHg.
    pub pressure: f64,
    /// Of the flow samples, mL/s.
    pub flow: f64,
}

fn options() -> TrfOptions {
    TrfOptions {
        x_scale: Some(XScale::Jac),
        ..TrfOptions::default()
    }
}

fn vector_bounds(bounds: &[Bound]) -> (DVector<f64>, DVector<f64>) {
    (
        DVector::from_iterator(bounds.len(), bounds.iter().map(|b| b.lower)),
        DVector::from_iterator(bounds.len(), bounds.iter().map(|b| b.upper)),
    )
}

/// The value at `share` of the box `b` in the box's own coordinate (log where it spans
/// a decade).
fn in_box(b: &Bound, share: f64) -> f64 {
    let (lo, hi) = (box_coordinate(b, b.lower), box_coordinate(b, b.upper));
    let v = lo + share * (hi - lo);
    if log_scale(b) { v.exp() } else { v }
}

/// The nine starts: the corners of the inner half of the box and its centre.
fn starts(bounds: &[Bound]) -> Vec<[f64; 3]> {
    let mut starts = vec![[0.5; 3]];
    for corner in 0..8 {
        starts.push([0, 1, 2].map(|j| if corner >> j & 1 == 1 { 0.75 } else { 0.25 }));
    }
    starts
        .into_iter()
        .map(|s| [0, 1, 2].map(|j| in_box(&bounds[j], s[j])))
        .collect()
}

/// Fit the isolated Windkessel to the visit `m` whose waveforms have the noise SDs
/// `noise` (module documentation).
pub fn fit_windkessel(
    m: &Measurement,
    noise: WaveformNoise,
) -> Result<WindkesselFit, WindkesselError> {
    m.validate()
        .map_err(|e| WindkesselError::Measurement(e.to_string()))?;
    if !(noise.pressure > 0.0 && noise.flow >= 0.0 && noise.flow.is_finite()) {
        return Err(WindkesselError::Measurement(format!(
            "the waveform noise SDs must be positive and finite, got pressure {} mmHg, flow {} mL/s",
            noise.pressure, noise.flow
        )));
    }
    let bsa = m.bsa();
    let bounds: Vec<Bound> = FREE
        .iter()
        .map(|&name| paper2_bound(name, bsa, m.period))
        .collect();
    let (lb, ub) = vector_bounds(&bounds);
    let spectra = Spectra::of(&m.pressure, &m.flow);
    let problem = Problem {
        spectra: &spectra,
        period: m.period,
        noise,
        free: vec![0, 1, 2],
        fixed: [0.0; 3],
    };
    let opts = options();
    let mut fits = Vec::new();
    let mut failures = Vec::new();
    for start in starts(&bounds) {
        match least_squares(
            &problem,
            &DVector::from_row_slice(&start),
            (&lb, &ub),
            &opts,
        ) {
            Ok(fit) => fits.push((start, fit)),
            Err(e) => failures.push(e.to_string()),
        }
    }
    let best = fits
        .iter()
        .min_by(|a, b| a.1.cost.total_cmp(&b.1.cost))
        .ok_or_else(|| WindkesselError::Solver(failures.join("; ")))?;
    let x_hat: Vec<f64> = best.1.x.iter().copied().collect();
    let cost = best.1.cost;
    let agree = |c: f64| (c - cost) <= COST_AGREEMENT * cost.max(COST_FLOOR);
    let agreeing = fits.iter().filter(|(_, f)| agree(f.cost)).count();
    let total = fits.len() + failures.len();
    let mut reasons = Vec::new();
    if !best.1.termination.converged() {
        reasons.push("the best fit ran out of evaluations".to_string());
    }
    if 2 * agreeing < total {
        reasons.push(format!(
            "only {agreeing} of {total} starts reached the best cost"
        ));
    }
    if !failures.is_empty() {
        reasons.push(format!("{} start(s) failed", failures.len()));
    }
    let jac = problem.central_jacobian(&best.1.x);
    let groups = vec![
        GroupNoise {
            group: "pressure".into(),
            residuals: m.pressure.len(),
            sd: noise.pressure,
            stated: false,
        },
        GroupNoise {
            group: "flow".into(),
            residuals: m.flow.len(),
            sd: noise.flow,
            stated: false,
        },
    ];
    let mut uncertainty = from_jacobian(&bounds, &x_hat, &best.1.residuals, &jac, Some(groups));
    for j in 0..FREE.len() {
        let local = uncertainty.parameters[j].local_ci95;
        let [lo, hi] = [false, true].map(|upper| {
            interval_end(
                &problem,
                &bounds,
                &x_hat,
                cost,
                j,
                upper,
                local.map(|ci| ci[upper as usize]),
            )
        });
        uncertainty.parameters[j].set_interval([lo.0, hi.0], [lo.1, hi.1]);
    }
    let wk = problem.windkessel(&best.1.x);
    let starts = fits
        .iter()
        .map(|(start, f)| WindkesselStart {
            start: *start,
            x: [f.x[0], f.x[1], f.x[2]],
            cost: f.cost,
            termination: f.termination,
        })
        .collect();
    Ok(WindkesselFit {
        estimate: FREE.iter().zip(&x_hat).map(|(&n, &v)| (n, v)).collect(),
        estimate_bsa_indexed: FREE
            .iter()
            .zip(&x_hat)
            .map(|(&n, &v)| (n, v / bsa))
            .collect(),
        p_out: P_SV_OPEN,
        noise,
        cost,
        convergence: WindkesselConvergence {
            converged: reasons.is_empty(),
            starts: total,
            agreeing,
            reasons,
        },
        uncertainty,
        starts,
        pressure_fitted: wk.pressure(&m.flow, m.period),
    })
}

/// One end of parameter `j`'s 95 % likelihood-ratio interval (the value, and whether it
/// is the bound): the point in the logit of the box, between the estimate and the
/// bound, where the profile's √(cost − ĉ) is √1.92 (within [`END_TOLERANCE`]), found by
/// bisection; `guess` (the local interval's end) narrows the first bracket.
fn interval_end(
    problem: &Problem,
    bounds: &[Bound],
    x_hat: &[f64],
    cost_hat: f64,
    j: usize,
    upper: bool,
    guess: Option<f64>,
) -> (f64, bool) {
    let b = &bounds[j];
    let others: Vec<usize> = (0..FREE.len()).filter(|&k| k != j).collect();
    let other_bounds: Vec<Bound> = others.iter().map(|&k| bounds[k]).collect();
    let (lb, ub) = vector_bounds(&other_bounds);
    let start = DVector::from_iterator(others.len(), others.iter().map(|&k| x_hat[k]));
    let target = HALF_CHI2_95.sqrt();
    // √(profile cost − ĉ) − √1.92 at logit u of parameter j.
    let excess = |u: f64| {
        let mut fixed = [0.0; 3];
        fixed[j] = inverse_logit(b, u);
        let sub = Problem {
            free: others.clone(),
            fixed,
            ..*problem
        };
        let rise = least_squares(&sub, &start, (&lb, &ub), &options())
            .map_or(f64::INFINITY, |f| (f.cost - cost_hat).max(0.0));
        rise.sqrt() - target
    };
    let margin = AT_BOUND_FRACTION * (b.upper - b.lower);
    let edge = if upper {
        b.upper - margin
    } else {
        b.lower + margin
    };
    let (mut near, mut far) = (inside_logit(b, x_hat[j]), inside_logit(b, edge));
    if excess(far) < 0.0 {
        return (if upper { b.upper } else { b.lower }, true);
    }
    if let Some(g) = guess.map(|g| inside_logit(b, g)) {
        let between = if upper {
            g > near && g < far
        } else {
            g < near && g > far
        };
        if between {
            if excess(g) < 0.0 {
                near = g;
            } else {
                far = g;
            }
        }
    }
    for _ in 0..MAX_END_STEPS {
        let mid = 0.5 * (near + far);
        let e = excess(mid);
        if e.abs() <= END_TOLERANCE * target {
            return (inverse_logit(b, mid), false);
        }
        if e < 0.0 {
            near = mid;
        } else {
            far = mid;
        }
    }
    (inverse_logit(b, 0.5 * (near + far)), false)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fit::{Noise, synthetic_measurement};
    use crate::model::{Circulation, Params};

    /// The combined open loop's arteries are this Windkessel with P_out = P_sv, so a fit
    /// to the combined model's noiseless pressure and flow recovers its R_sys, C_ao and
    /// Z_ao (to the error of taking the sampled flow as linear between samples).
    #[test]
    fn the_combined_open_loop_s_arteries_are_recovered() {
        let truth = Params::PAPER1_TRUE;
        let m = synthetic_measurement(Circulation::Open, &truth, 400, Noise::NONE, 175.0, 75.0)
            .unwrap();
        let noise = WaveformNoise {
            pressure: 0.1,
            flow: 0.5,
        };
        let fit = fit_windkessel(&m, noise).unwrap();
        assert!(fit.convergence.converged, "{:?}", fit.convergence);
        for (name, tolerance) in [
            (ParamName::RSys, 0.005),
            (ParamName::CAo, 0.03),
            (ParamName::ZAo, 0.05),
        ] {
            let (got, want) = (fit.estimate[&name], truth.get(name));
            assert!(
                ((got - want) / want).abs() < tolerance,
                "{name}: {got} vs {want}"
            );
        }
    }

    #[test]
    fn every_interval_contains_its_estimate_and_stays_in_the_box() {
        let truth = Params::PAPER1_TRUE;
        let noise = Noise { sd: 0.02, seed: 3 };
        let m = synthetic_measurement(Circulation::Open, &truth, 100, noise, 175.0, 75.0).unwrap();
        let waveform_noise = WaveformNoise {
            pressure: 2.0,
            flow: 8.0,
        };
        let fit = fit_windkessel(&m, waveform_noise).unwrap();
        for p in &fit.uncertainty.parameters {
            let ci = p.ci95.unwrap();
            assert!(ci[0] <= p.estimate && p.estimate <= ci[1], "{p:?}");
            assert!(ci[0] >= p.bounds[0] && ci[1] <= p.bounds[1], "{p:?}");
            assert_eq!(
                p.interval,
                super::super::uncertainty::IntervalMethod::LikelihoodRatio
            );
        }
    }

    /// With no flow noise the whitened spectrum is the time-domain residual divided by
    /// s_p (Parseval): the frequency-domain likelihood is the time-domain model's.
    #[test]
    fn without_flow_noise_the_likelihood_is_the_time_domain_sum_of_squares() {
        let noise = Noise { sd: 0.02, seed: 5 };
        let m = synthetic_measurement(
            Circulation::Open,
            &Params::PAPER1_TRUE,
            100,
            noise,
            175.0,
            75.0,
        )
        .unwrap();
        let spectra = Spectra::of(&m.pressure, &m.flow);
        let problem = Problem {
            spectra: &spectra,
            period: m.period,
            noise: WaveformNoise {
                pressure: 2.0,
                flow: 0.0,
            },
            free: vec![0, 1, 2],
            fixed: [0.0; 3],
        };
        let wk = Windkessel {
            r_sys: 1.0,
            c_ao: 1.3,
            z_ao: 0.05,
            p_out: P_SV_OPEN,
        };
        let r = problem.whitened(&wk);
        let ss: f64 = m
            .pressure
            .iter()
            .zip(wk.pressure(&m.flow, m.period))
            .map(|(p, model)| ((p - model) / 2.0).powi(2))
            .sum();
        assert_eq!(r.len(), m.pressure.len());
        assert!(
            (r.norm_squared() - ss).abs() < 1e-9 * ss,
            "{} vs {ss}",
            r.norm_squared()
        );
    }
}
