//! The cost functions of docs/model.md as residual vectors r, so that cost = ½‖r‖²
//! (SciPy's convention; the thesis' sums of squares are ‖r‖²).
//!
//! Model waveforms are sampled at N uniform points over one period starting at
//! aortic-valve opening ([`Alignment::ValveOpening`](crate::model::Alignment)), as the
//! measured waveforms start at the systolic upstroke.

use super::likelihood::NoiseLevels;
use crate::model::{Circulation, Simulation};
use serde::{Deserialize, Serialize};

/// Normalising constants K of the residuals (thesis paper 1 Table B.7, paper 2 Table 7).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Scales {
    /// K_p, aortic pressure waveform, mmHg.
    pub k_p: f64,
    /// K_q, aortic flow waveform, mL/s.
    pub k_q: f64,
    /// K_pp, pulse pressure, mmHg.
    pub k_pp: f64,
    /// K_psys, systolic pressure, mmHg.
    pub k_psys: f64,
    /// K_pdia, diastolic pressure, mmHg.
    pub k_pdia: f64,
    /// K_psvsys, systolic venous pressure, mmHg.
    pub k_psv_sys: f64,
    /// K_psvdia, diastolic venous pressure, mmHg.
    pub k_psv_dia: f64,
    /// K_psv, venous pressure waveform, mmHg.
    pub k_psv: f64,
    /// K_SV, stroke volume, mL.
    pub k_sv: f64,
    /// K_qmax, peak flow, mL/s.
    pub k_qmax: f64,
    /// K_MVP, mean venous pressure, mmHg (paper 2).
    pub k_mvp: f64,
}

impl Default for Scales {
    /// Paper 1 Table B.7 with paper 2's K_MVP = 5 (the tables agree on the shared ones).
    fn default() -> Self {
        Scales {
            k_p: 100.0,
            k_q: 500.0,
            k_pp: 40.0,
            k_psys: 120.0,
            k_pdia: 80.0,
            k_psv_sys: 20.0,
            k_psv_dia: 20.0,
            k_psv: 20.0,
            k_sv: 100.0,
            k_qmax: 500.0,
            k_mvp: 5.0,
        }
    }
}

/// Which cost function to minimise (docs/model.md, "Costs").
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum CostFunction {
    /// 1. Clinical indices (paper 1 eq. 9): P_sys, P_dia, PP, SV (flow integral), Q_max.
    ClinicalIndices,
    /// 2. Waveforms (paper 1 eq. 10): every sample of P_ao/K_p and Q_ao/K_q.
    Waveforms,
    /// 3. Clinical indices plus systolic and diastolic venous pressure (eq. 11).
    ClinicalIndicesVenous,
    /// 4. Waveforms plus the venous pressure waveform/K_psv (eq. 12).
    WaveformsVenous,
    /// 5. Measurement cost (paper 2 eq. 5): waveforms plus
    ///    √w·(P_sys − SBP)/K_psys, √w·(P_dia − DBP)/K_pdia, √w·(SV − SV_m)/K_SV and, in the
    ///    closed loop, (√w·`mvp_weight`)·(MVP − `mvp_target`)/K_MVP, with
    ///    √w = `index_weight`·N/40. SV is the LV volume swing (paper 2).
    Measurement {
        /// c in w = c²·N²/40² (paper 2: 7.5).
        index_weight: f64,
        /// Factor of the MVP residual relative to √w (paper 2: 1/3, i.e. 1/9 on squares).
        mvp_weight: f64,
        /// Mean venous pressure the closed loop is pulled towards, mmHg (paper 2: 6).
        mvp_target: f64,
    },
    /// The visit's likelihood ([`super::likelihood`], `docs/likelihood.md`): the
    /// waveform samples, SBP, DBP and SV (the LV volume swing) and, in the closed loop,
    /// the MVP pseudo-measurement, each as (model − data)/SD, so that ½‖r‖² is the
    /// negative log-likelihood up to a constant.
    Likelihood(NoiseLevels),
}

impl CostFunction {
    /// Paper 2's measurement cost with its published weights.
    pub const PAPER2: CostFunction = CostFunction::Measurement {
        index_weight: 7.5,
        mvp_weight: 1.0 / 3.0,
        mvp_target: 6.0,
    };

    /// Whether the residuals compare waveforms sample by sample.
    pub fn uses_waveforms(&self) -> bool {
        !matches!(
            self,
            CostFunction::ClinicalIndices | CostFunction::ClinicalIndicesVenous
        )
    }
}

/// Measured quantities the model is fitted to. Waveforms hold N uniform samples over one
/// period starting at the systolic upstroke; a cost names the fields it needs.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Target {
    /// Aortic (or calibrated peripheral) pressure waveform, mmHg.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p_ao: Option<Vec<f64>>,
    /// Aortic flow waveform, mL/s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub q_ao: Option<Vec<f64>>,
    /// Venous pressure waveform, mmHg.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p_sv: Option<Vec<f64>>,
    /// Systolic pressure, mmHg.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p_sys: Option<f64>,
    /// Diastolic pressure, mmHg.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p_dia: Option<f64>,
    /// Stroke volume, mL.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sv: Option<f64>,
    /// Peak aortic flow, mL/s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub q_max: Option<f64>,
    /// Systolic (maximal) venous pressure, mmHg.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p_sv_sys: Option<f64>,
    /// Diastolic (minimal) venous pressure, mmHg.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p_sv_dia: Option<f64>,
}

/// A target that lacks what its cost function needs.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum TargetError {
    /// A required field is absent.
    #[error("the cost function needs `{0}`")]
    Missing(&'static str),
    /// Waveforms of different lengths or too short.
    #[error("waveform `{field}` has {len} samples; {expected}")]
    Length {
        /// The waveform.
        field: &'static str,
        /// Its length.
        len: usize,
        /// What was expected.
        expected: String,
    },
    /// A value is NaN or infinite.
    #[error("`{0}` contains a non-finite value")]
    NonFinite(&'static str),
}

/// Fewest samples per waveform a fit accepts.
pub const MIN_SAMPLES: usize = 20;

impl Target {
    /// Check that the target has what `cost` needs; returns the number of waveform
    /// samples N (0 for index-only costs).
    pub fn check(&self, cost: &CostFunction) -> Result<usize, TargetError> {
        let need_wave = |field: &'static str, w: &Option<Vec<f64>>| -> Result<usize, TargetError> {
            let w = w.as_ref().ok_or(TargetError::Missing(field))?;
            if w.len() < MIN_SAMPLES {
                return Err(TargetError::Length {
                    field,
                    len: w.len(),
                    expected: format!("at least {MIN_SAMPLES} are needed"),
                });
            }
            if w.iter().any(|v| !v.is_finite()) {
                return Err(TargetError::NonFinite(field));
            }
            Ok(w.len())
        };
        let need = |field: &'static str, v: Option<f64>| -> Result<f64, TargetError> {
            let v = v.ok_or(TargetError::Missing(field))?;
            if v.is_finite() {
                Ok(v)
            } else {
                Err(TargetError::NonFinite(field))
            }
        };
        let mut n = 0;
        if cost.uses_waveforms() {
            n = need_wave("p_ao", &self.p_ao)?;
            let nq = need_wave("q_ao", &self.q_ao)?;
            if nq != n {
                return Err(TargetError::Length {
                    field: "q_ao",
                    len: nq,
                    expected: format!("p_ao has {n}"),
                });
            }
        }
        match cost {
            CostFunction::ClinicalIndices | CostFunction::ClinicalIndicesVenous => {
                need("p_sys", self.p_sys)?;
                need("p_dia", self.p_dia)?;
                need("sv", self.sv)?;
                need("q_max", self.q_max)?;
                if *cost == CostFunction::ClinicalIndicesVenous {
                    need("p_sv_sys", self.p_sv_sys)?;
                    need("p_sv_dia", self.p_sv_dia)?;
                }
            }
            CostFunction::Waveforms => {}
            CostFunction::WaveformsVenous => {
                let nv = need_wave("p_sv", &self.p_sv)?;
                if nv != n {
                    return Err(TargetError::Length {
                        field: "p_sv",
                        len: nv,
                        expected: format!("p_ao has {n}"),
                    });
                }
            }
            CostFunction::Measurement { .. } | CostFunction::Likelihood(_) => {
                need("p_sys", self.p_sys)?;
                need("p_dia", self.p_dia)?;
                need("sv", self.sv)?;
            }
        }
        Ok(n)
    }
}

/// Residual vector of `cost` for a simulation sampled like the target's waveforms.
/// The target must have passed [`Target::check`].
pub fn residuals(
    cost: &CostFunction,
    scales: &Scales,
    target: &Target,
    sim: &Simulation,
) -> Vec<f64> {
    let mut r = Vec::new();
    let ix = &sim.indices;
    let value = |v: Option<f64>| v.expect("checked target");
    let waves = |r: &mut Vec<f64>| {
        let p = target.p_ao.as_ref().expect("checked target");
        let q = target.q_ao.as_ref().expect("checked target");
        r.extend(sim.p_ao.iter().zip(p).map(|(m, d)| (m - d) / scales.k_p));
        r.extend(sim.q_ao.iter().zip(q).map(|(m, d)| (m - d) / scales.k_q));
    };
    let max = |v: &[f64]| v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let min = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
    match cost {
        CostFunction::ClinicalIndices | CostFunction::ClinicalIndicesVenous => {
            let (p_sys, p_dia) = (value(target.p_sys), value(target.p_dia));
            r.push((ix.p_sys - p_sys) / scales.k_psys);
            r.push((ix.p_dia - p_dia) / scales.k_pdia);
            r.push((ix.pp - (p_sys - p_dia)) / scales.k_pp);
            r.push((ix.sv - value(target.sv)) / scales.k_sv);
            r.push((ix.q_max - value(target.q_max)) / scales.k_qmax);
            if *cost == CostFunction::ClinicalIndicesVenous {
                r.push((max(&sim.p_sv) - value(target.p_sv_sys)) / scales.k_psv_sys);
                r.push((min(&sim.p_sv) - value(target.p_sv_dia)) / scales.k_psv_dia);
            }
        }
        CostFunction::Waveforms => waves(&mut r),
        CostFunction::WaveformsVenous => {
            waves(&mut r);
            let pv = target.p_sv.as_ref().expect("checked target");
            r.extend(sim.p_sv.iter().zip(pv).map(|(m, d)| (m - d) / scales.k_psv));
        }
        CostFunction::Measurement {
            index_weight,
            mvp_weight,
            mvp_target,
        } => {
            waves(&mut r);
            let sqrt_w = index_weight * sim.t.len() as f64 / 40.0;
            r.push(sqrt_w * (ix.p_sys - value(target.p_sys)) / scales.k_psys);
            r.push(sqrt_w * (ix.p_dia - value(target.p_dia)) / scales.k_pdia);
            r.push(sqrt_w * (ix.sv_volume - value(target.sv)) / scales.k_sv);
            if sim.circulation == Circulation::Closed {
                r.push(sqrt_w * mvp_weight * (ix.mvp - mvp_target) / scales.k_mvp);
            }
        }
        CostFunction::Likelihood(s) => {
            let p = target.p_ao.as_ref().expect("checked target");
            let q = target.q_ao.as_ref().expect("checked target");
            r.extend(sim.p_ao.iter().zip(p).map(|(m, d)| (m - d) / s.pressure));
            r.extend(sim.q_ao.iter().zip(q).map(|(m, d)| (m - d) / s.flow));
            r.push((ix.p_sys - value(target.p_sys)) / s.sbp);
            r.push((ix.p_dia - value(target.p_dia)) / s.dbp);
            r.push((ix.sv_volume - value(target.sv)) / s.sv);
            if sim.circulation == Circulation::Closed {
                r.push((ix.mvp - s.mvp.mean) / s.mvp.sd);
            }
        }
    }
    r
}

/// Jacobian of [`residuals`] with respect to the parameters of `sim.sensitivities`
/// (one column each, rows as in [`residuals`]); `None` without sensitivities.
///
/// P_sys, P_dia, Q_max and the stroke volume are properties of the continuous cycle
/// (see [`Indices`](crate::model::Indices)) and differentiate smoothly; the venous
/// systolic and diastolic pressures of costs 3 are extremes of the samples and
/// differentiate through the sample where the extreme is, as the residual does.
pub fn residual_jacobian(
    cost: &CostFunction,
    scales: &Scales,
    sim: &Simulation,
) -> Option<nalgebra::DMatrix<f64>> {
    let s = sim.sensitivities.as_ref()?;
    let argmax = |v: &[f64]| (0..v.len()).fold(0, |b, i| if v[i] > v[b] { i } else { b });
    let argmin = |v: &[f64]| (0..v.len()).fold(0, |b, i| if v[i] < v[b] { i } else { b });
    let (k_svmax, k_svmin) = (argmax(&sim.p_sv), argmin(&sim.p_sv));
    // Column-major: each parameter's column appended in turn, its length fixed by the
    // cost (the same for every column).
    let mut c = Vec::new();
    let mut rows = 0;
    for j in 0..s.params.len() {
        let waves = |c: &mut Vec<f64>| {
            c.extend(s.p_ao[j].iter().map(|d| d / scales.k_p));
            c.extend(s.q_ao[j].iter().map(|d| d / scales.k_q));
        };
        let (d_sys, d_dia) = (s.p_sys[j], s.p_dia[j]);
        match cost {
            CostFunction::ClinicalIndices | CostFunction::ClinicalIndicesVenous => {
                c.push(d_sys / scales.k_psys);
                c.push(d_dia / scales.k_pdia);
                c.push((d_sys - d_dia) / scales.k_pp);
                c.push(s.sv[j] / scales.k_sv);
                c.push(s.q_max[j] / scales.k_qmax);
                if *cost == CostFunction::ClinicalIndicesVenous {
                    c.push(s.p_sv[j][k_svmax] / scales.k_psv_sys);
                    c.push(s.p_sv[j][k_svmin] / scales.k_psv_dia);
                }
            }
            CostFunction::Waveforms => waves(&mut c),
            CostFunction::WaveformsVenous => {
                waves(&mut c);
                c.extend(s.p_sv[j].iter().map(|d| d / scales.k_psv));
            }
            CostFunction::Measurement {
                index_weight,
                mvp_weight,
                ..
            } => {
                waves(&mut c);
                let sqrt_w = index_weight * sim.t.len() as f64 / 40.0;
                c.push(sqrt_w * d_sys / scales.k_psys);
                c.push(sqrt_w * d_dia / scales.k_pdia);
                c.push(sqrt_w * s.sv[j] / scales.k_sv);
                if sim.circulation == Circulation::Closed {
                    c.push(sqrt_w * mvp_weight * s.mvp[j] / scales.k_mvp);
                }
            }
            CostFunction::Likelihood(sd) => {
                c.extend(s.p_ao[j].iter().map(|d| d / sd.pressure));
                c.extend(s.q_ao[j].iter().map(|d| d / sd.flow));
                c.push(d_sys / sd.sbp);
                c.push(d_dia / sd.dbp);
                c.push(s.sv[j] / sd.sv);
                if sim.circulation == Circulation::Closed {
                    c.push(s.mvp[j] / sd.mvp.sd);
                }
            }
        }
        if j == 0 {
            rows = c.len();
            c.reserve(rows * (s.params.len() - 1));
        }
    }
    Some(nalgebra::DMatrix::from_vec(rows, s.params.len(), c))
}

/// The target a simulation would produce as noiseless data (all fields filled).
pub fn target_from(sim: &Simulation) -> Target {
    let max = |v: &[f64]| v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let min = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
    Target {
        p_ao: Some(sim.p_ao.clone()),
        q_ao: Some(sim.q_ao.clone()),
        p_sv: Some(sim.p_sv.clone()),
        p_sys: Some(sim.indices.p_sys),
        p_dia: Some(sim.indices.p_dia),
        sv: Some(sim.indices.sv),
        q_max: Some(sim.indices.q_max),
        p_sv_sys: Some(max(&sim.p_sv)),
        p_sv_dia: Some(min(&sim.p_sv)),
    }
}
