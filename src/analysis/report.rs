//! The stored result of one visit's fit: estimate (raw and BSA-indexed), how sure it is
//! (convergence, local intervals, identifiability, bound hits, alignment sensitivity),
//! the optimiser's agreement over the kept starts, fit quality (paper 2, Table 4) and
//! conventional estimates (paper 2, eq. 8) and the isolated Windkessel beside the model.

use crate::fit::estimate::{Spread, StartFit};
use crate::fit::uncertainty::LocalUncertainty;
use crate::fit::visit::{AlignmentSensitivity, FitConvergence, LikelihoodReport, Objective};
use crate::fit::windkessel::WindkesselFit;
use crate::fit::{Measurement, VisitFit};
use crate::model::{Circulation, ParamName, Params};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

fn paper2() -> Objective {
    Objective::Paper2
}

/// Estimates without a model.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Conventional {
    /// C_ao ≈ SV/PP with PP = SBP − DBP, mL/mmHg.
    pub c_ao: f64,
    /// R_sys ≈ MAP/CO with MAP the mean of the calibrated pressure cycle and CO = SV/T,
    /// mmHg·s/mL.
    pub r_sys: f64,
    /// E_max ≈ SBP/ESV, mmHg/mL, when the ESV was measured.
    pub e_max: Option<f64>,
}

impl Conventional {
    /// The conventional estimates of a measurement (ESV in mL if known).
    pub fn of(m: &Measurement, esv: Option<f64>) -> Conventional {
        let map = m.pressure.iter().sum::<f64>() / m.pressure.len() as f64;
        Conventional {
            c_ao: m.sv / (m.sbp - m.dbp),
            r_sys: map / (m.sv / m.period),
            e_max: esv.map(|v| m.sbp / v),
        }
    }

    /// The value for a parameter, if there is a conventional estimate of it.
    pub fn get(&self, name: ParamName) -> Option<f64> {
        match name {
            ParamName::CAo => Some(self.c_ao),
            ParamName::RSys => Some(self.r_sys),
            ParamName::EMax => self.e_max,
            _ => None,
        }
    }
}

/// Lower quartile, median and upper quartile.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Quartiles {
    /// 25th percentile.
    pub q25: f64,
    /// The median.
    pub median: f64,
    /// 75th percentile.
    pub q75: f64,
}

impl Quartiles {
    fn of(mut values: Vec<f64>) -> Quartiles {
        values.sort_by(f64::total_cmp);
        let q = |p| crate::fit::estimate::quantile(&values, p);
        Quartiles {
            q25: q(0.25),
            median: q(0.5),
            q75: q(0.75),
        }
    }
}

/// How well the fitted model reproduces the measurement (paper 2, Table 4).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FitQuality {
    /// (model P_sys − SBP)/SBP, %.
    pub p_sys_error_pct: f64,
    /// (model P_dia − DBP)/DBP, %.
    pub p_dia_error_pct: f64,
    /// (model SV − measured SV)/measured SV, %.
    pub sv_error_pct: f64,
    /// (model MVP − assumed MVP)/assumed MVP, % (closed loop only; the assumption is
    /// 6 mmHg unless the upload states another).
    pub mvp_error_pct: Option<f64>,
    /// Quartiles over the samples of |model − measured| pressure, mmHg.
    pub pressure_abs_error: Quartiles,
    /// Quartiles over the samples of |model − measured| flow, mL/s.
    pub flow_abs_error: Quartiles,
}

/// Measured and fitted waveforms over the cycle from the systolic upstroke.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Waveforms {
    /// Sample times, s.
    pub t: Vec<f64>,
    /// Measured pressure, mmHg.
    pub pressure_measured: Vec<f64>,
    /// Model pressure, mmHg.
    pub pressure_fitted: Vec<f64>,
    /// Measured flow, mL/s.
    pub flow_measured: Vec<f64>,
    /// Model flow, mL/s.
    pub flow_fitted: Vec<f64>,
}

/// One visit's stored fit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FitReport {
    /// Which model: the closed or the open loop.
    pub model: Circulation,
    /// What the estimate maximises (fits stored before the likelihood existed: paper 2's
    /// cost).
    #[serde(default = "paper2")]
    pub objective: Objective,
    /// The likelihood behind `uncertainty` and the profiles: its noise SDs as settled at
    /// its optimum. Absent from fits stored before it existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub likelihood: Option<LikelihoodReport>,
    /// Estimated parameters.
    pub estimate: Params,
    /// Estimated parameters divided by BSA (all but the timings).
    pub estimate_bsa_indexed: BTreeMap<ParamName, f64>,
    /// Body surface area, m².
    pub bsa: f64,
    /// Whether the optimiser converged to one reproducible minimum.
    pub convergence: FitConvergence,
    /// Under the likelihood, at its optimum: local standard errors, 95 % intervals inside
    /// the box, bound hits, conditioning, the locally identifiable subset and how well
    /// the data determine each parameter.
    pub uncertainty: LocalUncertainty,
    /// How the estimate moves when the flow is shifted against the pressure.
    pub alignment: AlignmentSensitivity,
    /// Per free parameter, the spread of the kept fits (paper 2's single-day IQR): how
    /// well the optimiser agrees with itself from different starts. Not an uncertainty
    /// of the estimate; that is `uncertainty`.
    pub optimiser_agreement: Vec<Spread>,
    /// Cost ½‖r‖² at the estimate.
    pub cost: f64,
    /// Indices into `ensemble` of the kept fits.
    pub kept: Vec<usize>,
    /// Every start and its fit.
    pub ensemble: Vec<StartFit>,
    /// Fit quality.
    pub quality: FitQuality,
    /// Conventional estimates of the same visit.
    pub conventional: Conventional,
    /// Clinical indices of the fitted model.
    pub indices: crate::model::Indices,
    /// Measured and fitted waveforms.
    pub waveforms: Waveforms,
    /// The isolated three-element Windkessel fitted to the same pressure and flow, beside
    /// the combined model (`docs/model.md`, "The isolated Windkessel"). Absent from fits
    /// stored before it existed, and where it could not be fitted.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub windkessel: Option<WindkesselReport>,
}

/// The isolated Windkessel's fit of a visit, its pressure error and how its estimates
/// compare with the combined model's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WindkesselReport {
    /// The fit: estimate, trust report, starts and fitted pressure.
    #[serde(flatten)]
    pub fit: WindkesselFit,
    /// Quartiles of |fitted − measured| pressure, mmHg.
    pub pressure_abs_error: Quartiles,
    /// Per parameter, the isolated Windkessel's estimate over the combined model's.
    pub ratio_to_model: BTreeMap<ParamName, f64>,
}

impl WindkesselReport {
    /// The isolated Windkessel's `fit` of `m`, compared with the combined estimate
    /// `model`.
    pub fn of(m: &Measurement, model: &Params, fit: WindkesselFit) -> WindkesselReport {
        WindkesselReport {
            pressure_abs_error: Quartiles::of(
                fit.pressure_fitted
                    .iter()
                    .zip(&m.pressure)
                    .map(|(a, b)| (a - b).abs())
                    .collect(),
            ),
            ratio_to_model: fit
                .estimate
                .iter()
                .map(|(&name, &v)| (name, v / model.get(name)))
                .collect(),
            fit,
        }
    }
}

impl FitReport {
    /// The point the uncertainty is centred on: the likelihood's optimum (the estimate
    /// itself unless the objective was paper 2's cost).
    pub fn uncertainty_centre(&self) -> Params {
        self.uncertainty.centre(&self.estimate)
    }

    /// Assemble the report of a fit of `m`.
    pub fn new(m: &Measurement, fit: VisitFit, esv: Option<f64>) -> FitReport {
        let sim = &fit.fitted;
        let ix = sim.indices;
        let pct = |model: f64, measured: f64| 100.0 * (model - measured) / measured;
        let abs = |a: &[f64], b: &[f64]| {
            a.iter()
                .zip(b)
                .map(|(x, y)| (x - y).abs())
                .collect::<Vec<_>>()
        };
        let mvp = m
            .mvp
            .unwrap_or(crate::fit::likelihood::MvpAssumption::DEFAULT)
            .mean;
        let windkessel = fit
            .windkessel
            .map(|w| WindkesselReport::of(m, &fit.estimate.params, w));
        FitReport {
            model: fit.circulation,
            objective: fit.objective,
            likelihood: Some(fit.likelihood),
            estimate: fit.estimate.params,
            estimate_bsa_indexed: fit.bsa_indexed,
            bsa: fit.bsa,
            convergence: fit.convergence,
            uncertainty: fit.uncertainty,
            alignment: fit.alignment,
            optimiser_agreement: fit.estimate.spread,
            cost: fit.cost,
            kept: fit.estimate.kept,
            ensemble: fit.estimate.fits,
            quality: FitQuality {
                p_sys_error_pct: pct(ix.p_sys, m.sbp),
                p_dia_error_pct: pct(ix.p_dia, m.dbp),
                sv_error_pct: pct(ix.sv_volume, m.sv),
                mvp_error_pct: (fit.circulation == Circulation::Closed).then(|| pct(ix.mvp, mvp)),
                pressure_abs_error: Quartiles::of(abs(&sim.p_ao, &m.pressure)),
                flow_abs_error: Quartiles::of(abs(&sim.q_ao, &m.flow)),
            },
            conventional: Conventional::of(m, esv),
            windkessel,
            indices: ix,
            waveforms: Waveforms {
                t: sim.t.clone(),
                pressure_measured: m.pressure.clone(),
                pressure_fitted: sim.p_ao.clone(),
                flow_measured: m.flow.clone(),
                flow_fitted: sim.q_ao.clone(),
            },
        }
    }
}
