//! Model parameters, their names and units, and validation.
//!
//! Units follow the thesis throughout: volumes in mL, pressures in mmHg, time in s
//! (docs/model.md, "Parameters"; thesis paper 1, Table 1).

use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// Which circulation the model closes: with a venous compartment, or with a fixed
/// filling pressure (Stergiopoulos et al. 1996).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Circulation {
    /// LV + three-element Windkessel arteries + two-element venous compartment.
    Closed,
    /// LV + three-element Windkessel arteries, venous pressure fixed at [`P_SV_OPEN`].
    Open,
}

impl Circulation {
    /// The parameters the model of this circulation uses.
    pub fn parameters(self) -> &'static [ParamName] {
        match self {
            Circulation::Closed => &ParamName::ALL,
            Circulation::Open => &ParamName::OPEN_LOOP,
        }
    }

    /// Whether this circulation uses `name`.
    pub fn uses(self, name: ParamName) -> bool {
        self.parameters().contains(&name)
    }

    /// The lowercase name used on the command line and in JSON.
    pub fn as_str(self) -> &'static str {
        match self {
            Circulation::Closed => "closed",
            Circulation::Open => "open",
        }
    }
}

impl FromStr for Circulation {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "closed" => Ok(Circulation::Closed),
            "open" => Ok(Circulation::Open),
            other => Err(format!(
                "unknown model `{other}`: expected `closed` or `open`"
            )),
        }
    }
}

impl fmt::Display for Circulation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Intrathoracic pressure P_th acting on the ventricle, mmHg (thesis paper 1, appendix A).
pub const P_TH: f64 = -4.0;
/// Venous (filling) pressure of the open-loop model, mmHg (docs/model.md, "Parameters").
pub const P_SV_OPEN: f64 = 6.0;

/// One parameter of the model, named as in the API (snake_case of docs/model.md's table).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u8)]
pub enum ParamName {
    /// C_ao, systemic arterial compliance, mL/mmHg.
    CAo,
    /// C_sv, systemic venous compliance, mL/mmHg (closed loop only).
    CSv,
    /// E_max, maximal LV elastance, mmHg/mL.
    EMax,
    /// E_min, minimal LV elastance, mmHg/mL.
    EMin,
    /// R_mv, mitral valve resistance, mmHg·s/mL.
    RMv,
    /// R_sys, total peripheral resistance, mmHg·s/mL.
    RSys,
    /// T, heart period, s.
    Period,
    /// t_peak, time of peak elastance after the cycle start, s.
    TPeak,
    /// V_tot, total stressed blood volume, mL (closed loop only).
    VTot,
    /// Z_ao, characteristic aortic impedance lumped with the aortic valve, mmHg·s/mL.
    ZAo,
}

impl ParamName {
    /// Every parameter, in the order of docs/model.md's table.
    pub const ALL: [ParamName; 10] = [
        ParamName::CAo,
        ParamName::CSv,
        ParamName::EMax,
        ParamName::EMin,
        ParamName::RMv,
        ParamName::RSys,
        ParamName::Period,
        ParamName::TPeak,
        ParamName::VTot,
        ParamName::ZAo,
    ];

    /// The parameters of the open-loop model (no C_sv, no V_tot).
    pub const OPEN_LOOP: [ParamName; 8] = [
        ParamName::CAo,
        ParamName::EMax,
        ParamName::EMin,
        ParamName::RMv,
        ParamName::RSys,
        ParamName::Period,
        ParamName::TPeak,
        ParamName::ZAo,
    ];

    /// Position in [`ParamName::ALL`].
    pub fn index(self) -> usize {
        self as usize
    }

    /// The API name, e.g. `"c_ao"`.
    pub fn as_str(self) -> &'static str {
        match self {
            ParamName::CAo => "c_ao",
            ParamName::CSv => "c_sv",
            ParamName::EMax => "e_max",
            ParamName::EMin => "e_min",
            ParamName::RMv => "r_mv",
            ParamName::RSys => "r_sys",
            ParamName::Period => "period",
            ParamName::TPeak => "t_peak",
            ParamName::VTot => "v_tot",
            ParamName::ZAo => "z_ao",
        }
    }

    /// Unit of the parameter.
    pub fn unit(self) -> &'static str {
        match self {
            ParamName::CAo | ParamName::CSv => "mL/mmHg",
            ParamName::EMax | ParamName::EMin => "mmHg/mL",
            ParamName::RMv | ParamName::RSys | ParamName::ZAo => "mmHg·s/mL",
            ParamName::Period | ParamName::TPeak => "s",
            ParamName::VTot => "mL",
        }
    }

    /// Whether the BSA-indexed value is reported (every parameter but the timings;
    /// docs/model.md, "Estimation").
    pub fn is_bsa_indexed(self) -> bool {
        !matches!(self, ParamName::TPeak | ParamName::Period)
    }
}

impl fmt::Display for ParamName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for ParamName {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        ParamName::ALL
            .into_iter()
            .find(|p| p.as_str() == s)
            .ok_or_else(|| format!("unknown parameter `{s}`"))
    }
}

/// A full parameter set. `c_sv` and `v_tot` belong to the closed loop only and may be
/// left out for the open loop.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// Systemic arterial compliance C_ao, mL/mmHg.
    pub c_ao: f64,
    /// Systemic venous compliance C_sv, mL/mmHg (closed loop only).
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        deserialize_with = "given"
    )]
    pub c_sv: Option<f64>,
    /// Maximal LV elastance E_max, mmHg/mL.
    pub e_max: f64,
    /// Minimal LV elastance E_min, mmHg/mL.
    pub e_min: f64,
    /// Mitral valve resistance R_mv, mmHg·s/mL.
    pub r_mv: f64,
    /// Total peripheral resistance R_sys, mmHg·s/mL.
    pub r_sys: f64,
    /// Heart period T, s.
    pub period: f64,
    /// Time of peak elastance t_peak, s after the cycle start.
    pub t_peak: f64,
    /// Total stressed blood volume V_tot, mL (closed loop only).
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        deserialize_with = "given"
    )]
    pub v_tot: Option<f64>,
    /// Characteristic aortic impedance Z_ao, mmHg·s/mL.
    pub z_ao: f64,
}

/// A closed-loop-only value: left out for the open loop, never `null`.
fn given<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<f64>, D::Error> {
    f64::deserialize(d).map(Some)
}

impl Params {
    /// The "true" values of thesis paper 1, Table 1, used to make synthetic data.
    pub const PAPER1_TRUE: Params = Params {
        c_ao: 1.13,
        c_sv: Some(11.0),
        e_max: 1.5,
        e_min: 0.03,
        r_mv: 0.006,
        r_sys: 1.11,
        period: 0.85,
        t_peak: 0.3,
        v_tot: Some(300.0),
        z_ao: 0.033,
    };

    /// The value of one parameter (NaN for an absent closed-loop-only one).
    pub fn get(&self, name: ParamName) -> f64 {
        match name {
            ParamName::CAo => self.c_ao,
            ParamName::CSv => self.c_sv.unwrap_or(f64::NAN),
            ParamName::EMax => self.e_max,
            ParamName::EMin => self.e_min,
            ParamName::RMv => self.r_mv,
            ParamName::RSys => self.r_sys,
            ParamName::Period => self.period,
            ParamName::TPeak => self.t_peak,
            ParamName::VTot => self.v_tot.unwrap_or(f64::NAN),
            ParamName::ZAo => self.z_ao,
        }
    }

    /// Set one parameter.
    pub fn set(&mut self, name: ParamName, value: f64) {
        match name {
            ParamName::CAo => self.c_ao = value,
            ParamName::CSv => self.c_sv = Some(value),
            ParamName::EMax => self.e_max = value,
            ParamName::EMin => self.e_min = value,
            ParamName::RMv => self.r_mv = value,
            ParamName::RSys => self.r_sys = value,
            ParamName::Period => self.period = value,
            ParamName::TPeak => self.t_peak = value,
            ParamName::VTot => self.v_tot = Some(value),
            ParamName::ZAo => self.z_ao = value,
        }
    }

    /// A copy with one parameter changed.
    pub fn with(mut self, name: ParamName, value: f64) -> Params {
        self.set(name, value);
        self
    }

    /// Check that the set describes a model that can be solved: every used parameter
    /// present, finite and positive (E_min may be 0), E_min < E_max, t_peak < T.
    pub fn validate(&self, circulation: Circulation) -> Result<(), ParamError> {
        for &name in circulation.parameters() {
            let value = self.get(name);
            if value.is_nan() && matches!(name, ParamName::CSv | ParamName::VTot) {
                return Err(ParamError::new(
                    name,
                    "is required by the closed-loop model",
                ));
            }
            if !value.is_finite() {
                return Err(ParamError::new(
                    name,
                    format!("must be finite, got {value}"),
                ));
            }
            let ok = if name == ParamName::EMin {
                value >= 0.0
            } else {
                value > 0.0
            };
            if !ok {
                let rule = if name == ParamName::EMin {
                    "must be non-negative"
                } else {
                    "must be positive"
                };
                return Err(ParamError::new(name, format!("{rule}, got {value}")));
            }
        }
        if self.e_min >= self.e_max {
            return Err(ParamError::new(
                ParamName::EMin,
                format!("must be below e_max ({}), got {}", self.e_max, self.e_min),
            ));
        }
        if self.t_peak >= self.period {
            return Err(ParamError::new(
                ParamName::TPeak,
                format!(
                    "must be below period ({} s), got {} s",
                    self.period, self.t_peak
                ),
            ));
        }
        Ok(())
    }
}

/// A parameter set that cannot be simulated, naming the offending field.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("parameter `{field}` {reason}")]
pub struct ParamError {
    /// The offending parameter.
    pub field: ParamName,
    /// What is wrong with it.
    pub reason: String,
}

impl ParamError {
    fn new(field: ParamName, reason: impl Into<String>) -> Self {
        ParamError {
            field,
            reason: reason.into(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper1_true_values_are_valid_for_both_circulations() {
        Params::PAPER1_TRUE.validate(Circulation::Closed).unwrap();
        Params::PAPER1_TRUE.validate(Circulation::Open).unwrap();
    }

    #[test]
    fn validation_names_the_offending_field() {
        let p = Params::PAPER1_TRUE;
        let cases = [
            (p.with(ParamName::CAo, -1.0), ParamName::CAo),
            (p.with(ParamName::ZAo, 0.0), ParamName::ZAo),
            (p.with(ParamName::RSys, f64::INFINITY), ParamName::RSys),
            (p.with(ParamName::TPeak, 0.9), ParamName::TPeak),
            (p.with(ParamName::EMin, 2.0), ParamName::EMin),
            (Params { v_tot: None, ..p }, ParamName::VTot),
        ];
        for (params, field) in cases {
            let err = params.validate(Circulation::Closed).unwrap_err();
            assert_eq!(err.field, field, "{err}");
        }
        // The open loop does not need the venous parameters.
        Params {
            v_tot: None,
            c_sv: None,
            ..p
        }
        .validate(Circulation::Open)
        .unwrap();
    }

    #[test]
    fn json_names_are_the_model_md_names_and_unknown_fields_are_refused() {
        let json = serde_json::to_value(Params::PAPER1_TRUE).unwrap();
        for name in ParamName::ALL {
            assert!(
                json.get(name.as_str()).is_some(),
                "{name} missing in {json}"
            );
        }
        let bad = r#"{"c_ao":1,"e_max":1,"e_min":0,"r_mv":1,"r_sys":1,"period":1,"t_peak":0.3,"z_ao":1,"zz":1}"#;
        assert!(serde_json::from_str::<Params>(bad).is_err());
    }
}
