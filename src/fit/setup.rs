//! The thesis' estimation set-ups: which parameters are free, their bounds and the fixed
//! values (paper 1 Table B.6; paper 2 Table 6 and section 2.4).

use super::cost::{CostFunction, Scales, Target};
use super::likelihood::{MvpAssumption, NoiseLevels, initial_waveform_sd};
use super::problem::{Bound, FitSpec};
use crate::model::{Circulation, ParamName, Params};
use serde::{Deserialize, Serialize};

/// Body surface area, m², by Mosteller's formula √(height_cm·weight_kg/3600)
/// (docs/model.md, "Estimation").
pub fn body_surface_area(height_cm: f64, weight_kg: f64) -> f64 {
    (height_cm * weight_kg / 3600.0).sqrt()
}

/// Paper 1 Table B.6: (lower, upper, sampling value) per parameter. The period is fixed.
///
/// Table B.6 puts the lower bounds of R_mv and Z_ao at 0, where the model divides by
/// zero; hemotwin uses 1e-4 mmHg·s/mL. Below that the valve is ideal for any practical
/// purpose, and the ventricle–valve time constant (R·C or R/E) drops under 10 µs, which
/// no explicit integrator resolves in a useful time.
pub fn paper1_table(name: ParamName) -> (f64, f64, f64) {
    match name {
        ParamName::CAo => (0.5, 10.0, 1.0),
        ParamName::CSv => (0.5, 30.0, 10.0),
        ParamName::EMax => (0.9, 5.0, 2.0),
        ParamName::EMin => (0.0, 1.0, 0.06),
        ParamName::RMv => (1e-4, 0.1, 0.003),
        ParamName::RSys => (0.5, 3.0, 1.0),
        ParamName::Period => (0.85, 0.85, 0.85),
        ParamName::TPeak => (0.05, 0.75, 0.32),
        ParamName::VTot => (50.0, 2000.0, 250.0),
        ParamName::ZAo => (1e-4, 1.0, 0.1),
    }
}

/// Paper 1's bounds for the given free parameters.
pub fn paper1_bounds(free: &[ParamName]) -> Vec<Bound> {
    free.iter()
        .map(|&name| {
            let (lower, upper, _) = paper1_table(name);
            Bound { name, lower, upper }
        })
        .collect()
}

/// Paper 1's sampling (reference) values as a parameter set, T = 0.85 s.
pub fn paper1_reference() -> Params {
    let mut p = Params::PAPER1_TRUE;
    for name in ParamName::ALL {
        p.set(name, paper1_table(name).2);
    }
    p
}

/// Parameters paper 2 estimates: E_max, R_sys, C_ao, t_peak, Z_ao, and in the closed
/// loop C_sv and V_tot.
pub fn paper2_free(circulation: Circulation) -> Vec<ParamName> {
    let mut free = vec![
        ParamName::EMax,
        ParamName::RSys,
        ParamName::CAo,
        ParamName::TPeak,
        ParamName::ZAo,
    ];
    if circulation == Circulation::Closed {
        free.extend([ParamName::CSv, ParamName::VTot]);
    }
    free
}

/// Paper 2 Table 6 bounds for body surface area `bsa` (m²) and period `period` (s).
pub fn paper2_bound(name: ParamName, bsa: f64, period: f64) -> Bound {
    let (lower, upper) = match name {
        ParamName::CAo => (0.148, 3.0),
        ParamName::CSv => (1.48, 90.0),
        ParamName::EMax => (0.5, 10.48 / bsa),
        ParamName::RSys => (0.917 / bsa, 2.963),
        ParamName::TPeak => (0.15f64.min(0.9 * period), 0.442f64.min(period)),
        ParamName::VTot => (150.0, 1503.0),
        ParamName::ZAo => (0.001, 0.2),
        // Not estimated in paper 2; a wide physiological box for users who free them.
        ParamName::EMin => (0.01, 0.2),
        ParamName::RMv => (0.001, 0.1),
        ParamName::Period => (0.3, 2.0),
    };
    Bound { name, lower, upper }
}

/// E_min by phenotype (paper 2, section 2.4): 0.055 mmHg/mL below SBP 140 mmHg, else 0.06.
pub fn paper2_e_min(sbp: f64) -> f64 {
    if sbp < 140.0 { 0.055 } else { 0.06 }
}

/// Mitral valve resistance fixed in paper 2, mmHg·s/mL.
pub const PAPER2_R_MV: f64 = 0.02;

/// One visit's data as the fit uses it: one cycle of pressure and flow, uniformly
/// sampled over the heart period and starting at the systolic upstroke, plus cuff
/// pressures, stroke volume and body size.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Measurement {
    /// Heart period T, s.
    pub period: f64,
    /// Calibrated pressure, mmHg, N samples over one period.
    pub pressure: Vec<f64>,
    /// Aortic (LVOT) flow, mL/s, N samples over one period.
    pub flow: Vec<f64>,
    /// Brachial systolic pressure, mmHg.
    pub sbp: f64,
    /// Brachial diastolic pressure, mmHg.
    pub dbp: f64,
    /// Stroke volume, mL.
    pub sv: f64,
    /// Height, cm.
    pub height_cm: f64,
    /// Body weight, kg.
    pub weight_kg: f64,
    /// Standard deviations of `sbp`, `dbp` and `sv` as measured; [`CuffErrors::DEFAULT`]
    /// when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cuff_sd: Option<CuffErrors>,
    /// The closed loop's mean venous pressure pseudo-measurement;
    /// [`MvpAssumption::DEFAULT`] when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mvp: Option<MvpAssumption>,
}

/// Standard deviations of the measurement errors of the cuff pressures and the stroke
/// volume the fit is pulled towards. The paper-2 cost weighs these three values
/// heavily (√w = 7.5·N/40 on each), so their errors, not the waveforms' noise, often
/// dominate the uncertainty of R_sys and C_ao; [`crate::fit::uncertainty`] propagates
/// them.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CuffErrors {
    /// Of the systolic pressure, mmHg.
    pub sbp: f64,
    /// Of the diastolic pressure, mmHg.
    pub dbp: f64,
    /// Of the stroke volume, mL.
    pub sv: f64,
}

impl CuffErrors {
    /// Office cuff pressures (6 and 4 mmHg: single readings, whose device error alone may
    /// be 5 ± 8 mmHg under the validation standards) and 7 mL of stroke volume (about
    /// 10 % of a typical SV by LVOT Doppler): the cautious choice when the source is not
    /// known.
    pub const DEFAULT: CuffErrors = CuffErrors {
        sbp: 6.0,
        dbp: 4.0,
        sv: 7.0,
    };
}

/// A measurement that cannot be fitted, naming the field.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("measurement field `{field}`: {reason}")]
pub struct MeasurementError {
    /// The field.
    pub field: &'static str,
    /// What is wrong.
    pub reason: String,
}

/// The range a measured value must lie in to be fitted, with its unit: the one
/// statement of what hemotwin accepts, read by [`Measurement::validate`] and by the
/// upload's checks ([`crate::upload`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Limit {
    /// Smallest value accepted (excluded when `lower_open`).
    pub lower: f64,
    /// Largest value accepted.
    pub upper: f64,
    /// Whether `lower` itself is refused (a standard deviation must be positive).
    pub lower_open: bool,
    /// Unit of the value.
    pub unit: &'static str,
}

impl Limit {
    const fn closed(lower: f64, upper: f64, unit: &'static str) -> Limit {
        Limit {
            lower,
            upper,
            lower_open: false,
            unit,
        }
    }

    const fn positive(upper: f64, unit: &'static str) -> Limit {
        Limit {
            lower: 0.0,
            upper,
            lower_open: true,
            unit,
        }
    }

    /// Whether `v` is a finite number inside the range.
    pub fn contains(&self, v: f64) -> bool {
        v.is_finite()
            && v <= self.upper
            && (v > self.lower || (!self.lower_open && v == self.lower))
    }

    /// The range in words, e.g. `40–300 mmHg` or `(0, 50] mmHg`.
    pub fn describe(&self) -> String {
        if self.lower_open {
            format!("({}, {}] {}", self.lower, self.upper, self.unit)
        } else {
            format!("{}–{} {}", self.lower, self.upper, self.unit)
        }
    }
}

/// What a visit's values must lie in.
pub mod limits {
    use super::Limit;
    /// Heart period: one heart cycle.
    pub const PERIOD: Limit = Limit::closed(0.25, 3.0, "s");
    /// Brachial systolic pressure.
    pub const SBP: Limit = Limit::closed(40.0, 300.0, "mmHg");
    /// Brachial diastolic pressure.
    pub const DBP: Limit = Limit::closed(20.0, 200.0, "mmHg");
    /// Stroke volume.
    pub const SV: Limit = Limit::closed(1.0, 300.0, "mL");
    /// Height of the participant.
    pub const HEIGHT: Limit = Limit::closed(50.0, 250.0, "cm");
    /// Body weight.
    pub const WEIGHT: Limit = Limit::closed(2.0, 400.0, "kg");
    /// The closed loop's assumed mean venous pressure.
    pub const MVP: Limit = Limit::closed(0.0, 30.0, "mmHg");
    /// Measurement error (SD) of the systolic pressure.
    pub const SBP_SD: Limit = Limit::positive(50.0, "mmHg");
    /// Of the diastolic pressure.
    pub const DBP_SD: Limit = Limit::positive(50.0, "mmHg");
    /// Of the stroke volume.
    pub const SV_SD: Limit = Limit::positive(100.0, "mL");
    /// Of the mean venous pressure assumption.
    pub const MVP_SD: Limit = Limit::positive(20.0, "mmHg");
}

impl Measurement {
    /// Check values and lengths against [`limits`]; the reasons name the field to fix.
    pub fn validate(&self) -> Result<(), MeasurementError> {
        let err = |field, reason: String| Err(MeasurementError { field, reason });
        let cuff = self.cuff_sd.unwrap_or(CuffErrors::DEFAULT);
        let mvp = self.mvp.unwrap_or(MvpAssumption::DEFAULT);
        for (field, v, limit) in [
            ("period", self.period, limits::PERIOD),
            ("sbp", self.sbp, limits::SBP),
            ("dbp", self.dbp, limits::DBP),
            ("sv", self.sv, limits::SV),
            ("height_cm", self.height_cm, limits::HEIGHT),
            ("weight_kg", self.weight_kg, limits::WEIGHT),
            ("cuff_sd.sbp", cuff.sbp, limits::SBP_SD),
            ("cuff_sd.dbp", cuff.dbp, limits::DBP_SD),
            ("cuff_sd.sv", cuff.sv, limits::SV_SD),
            ("mvp.sd", mvp.sd, limits::MVP_SD),
            ("mvp.mean", mvp.mean, limits::MVP),
        ] {
            if !limit.contains(v) {
                return err(field, format!("{v} is outside {}", limit.describe()));
            }
        }
        if self.sbp <= self.dbp {
            return err("sbp", format!("{} must exceed dbp {}", self.sbp, self.dbp));
        }
        for (field, w) in [("pressure", &self.pressure), ("flow", &self.flow)] {
            if w.len() < super::cost::MIN_SAMPLES {
                return err(
                    field,
                    format!(
                        "{} samples; at least {} are needed",
                        w.len(),
                        super::cost::MIN_SAMPLES
                    ),
                );
            }
            if let Some(i) = w.iter().position(|v| !v.is_finite()) {
                return err(field, format!("sample {i} is not a finite number"));
            }
        }
        if self.flow.len() != self.pressure.len() {
            return err(
                "flow",
                format!(
                    "{} samples but pressure has {}",
                    self.flow.len(),
                    self.pressure.len()
                ),
            );
        }
        Ok(())
    }

    /// Body surface area, m².
    pub fn bsa(&self) -> f64 {
        body_surface_area(self.height_cm, self.weight_kg)
    }

    /// The measurement as the target of paper 2's cost.
    pub fn target(&self) -> Target {
        Target {
            p_ao: Some(self.pressure.clone()),
            q_ao: Some(self.flow.clone()),
            p_sys: Some(self.sbp),
            p_dia: Some(self.dbp),
            sv: Some(self.sv),
            ..Target::default()
        }
    }

    /// The noise model before the fit: the waveform SDs guessed from the data alone
    /// ([`initial_waveform_sd`]), the stated cuff and SV errors and the MVP assumption.
    pub fn initial_noise(&self) -> NoiseLevels {
        NoiseLevels::new(
            initial_waveform_sd(&self.pressure),
            initial_waveform_sd(&self.flow),
            self.cuff_sd.unwrap_or(CuffErrors::DEFAULT),
            self.mvp.unwrap_or(MvpAssumption::DEFAULT),
        )
    }

    /// Paper 2's set-up (free parameters, box, fixed values) with the visit's likelihood
    /// at the noise levels `noise` as the cost (`docs/likelihood.md`).
    pub fn likelihood_spec(
        &self,
        circulation: Circulation,
        noise: NoiseLevels,
    ) -> Result<FitSpec, MeasurementError> {
        let mut spec = self.paper2_spec(circulation)?;
        spec.cost = CostFunction::Likelihood(noise);
        Ok(spec)
    }

    /// Paper 2's fit of this measurement: free parameters, Table 6 bounds, T from the
    /// waveform, R_mv = 0.02, E_min by SBP, and the measurement cost.
    pub fn paper2_spec(&self, circulation: Circulation) -> Result<FitSpec, MeasurementError> {
        self.validate()?;
        let bsa = self.bsa();
        let free = paper2_free(circulation)
            .into_iter()
            .map(|name| paper2_bound(name, bsa, self.period))
            .collect::<Vec<_>>();
        let mut base = Params::PAPER1_TRUE;
        base.period = self.period;
        base.r_mv = PAPER2_R_MV;
        base.e_min = paper2_e_min(self.sbp);
        for b in &free {
            base.set(b.name, 0.5 * (b.lower + b.upper));
        }
        if circulation == Circulation::Open {
            base.c_sv = None;
            base.v_tot = None;
        }
        Ok(FitSpec {
            circulation,
            free,
            base,
            cost: CostFunction::PAPER2,
            scales: Scales::default(),
            target: self.target(),
        })
    }
}
