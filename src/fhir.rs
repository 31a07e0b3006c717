//! HL7 FHIR R4 (docs/formats.md, "FHIR"): a visit's recordings and values read from
//! `Observation`s ([`visit`]), and a stored fit written as an `Observation` (here).
//!
//! One `Observation` per fit: `code` says it is hemotwin's model estimate, `method` the
//! model, `subject` the participant by its external id, `effectiveDateTime` the visit's
//! date, `derivedFrom` the measurement, and one `component` per parameter of the model:
//! its value as a UCUM `Quantity`, its 95 % interval (an extension holding a `Range`)
//! and how well the data determine it (`interpretation`, a code of hemotwin's); then, where
//! it converged, one per parameter of the isolated Windkessel fitted beside the model.
//! hemotwin's own codes live in the code systems below; their URIs are names, not
//! addresses.

pub mod visit;

use crate::analysis::report::FitReport;
use crate::fit::determination::Determination;
use crate::model::{Circulation, ParamName};
use serde_json::{Value, json};
use std::collections::BTreeMap;

/// The code system of hemotwin's observation codes.
pub const OBSERVATION_CODES: &str = "urn:hemotwin:fhir:observation";
/// The code system of the model parameters (the API's names: `r_sys`, `c_ao`, …).
pub const PARAMETER_CODES: &str = "urn:hemotwin:fhir:parameter";
/// The code system of the isolated three-element Windkessel's parameters (`r_sys`,
/// `c_ao`, `z_ao`), fitted to the same waveforms beside the model.
pub const WINDKESSEL_PARAMETER_CODES: &str = "urn:hemotwin:fhir:windkessel-parameter";
/// The code system of the models (`closed`, `open`).
pub const MODEL_CODES: &str = "urn:hemotwin:fhir:model";
/// The code system of how well a parameter is determined.
pub const DETERMINATION_CODES: &str = "urn:hemotwin:fhir:determination";
/// The extension of a component holding its 95 % interval (`valueRange`).
pub const INTERVAL_EXTENSION: &str = "urn:hemotwin:fhir:StructureDefinition/interval-95";
/// Identifier systems of hemotwin's resources and participants.
pub const FIT_IDS: &str = "urn:hemotwin:fit";
/// The measurement identifier system.
pub const MEASUREMENT_IDS: &str = "urn:hemotwin:measurement";
/// The participant identifier system (their `external_id`).
pub const PARTICIPANT_IDS: &str = "urn:hemotwin:participant";
/// UCUM, the unit system of every quantity.
pub const UCUM: &str = "http://unitsofmeasure.org";

/// The UCUM code of a parameter's unit.
pub fn ucum(name: ParamName) -> &'static str {
    match name {
        ParamName::CAo | ParamName::CSv => "mL/mm[Hg]",
        ParamName::EMax | ParamName::EMin => "mm[Hg]/mL",
        ParamName::RMv | ParamName::RSys | ParamName::ZAo => "mm[Hg].s/mL",
        ParamName::Period | ParamName::TPeak => "s",
        ParamName::VTot => "mL",
    }
}

/// What a parameter is, in words (the component's `display`).
pub fn display(name: ParamName) -> &'static str {
    match name {
        ParamName::CAo => "Arterial (aortic) compliance",
        ParamName::CSv => "Venous compliance",
        ParamName::EMax => "Left-ventricular end-systolic elastance (contractility)",
        ParamName::EMin => "Left-ventricular end-diastolic elastance",
        ParamName::RMv => "Mitral valve resistance",
        ParamName::RSys => "Systemic (peripheral) vascular resistance",
        ParamName::Period => "Heart period",
        ParamName::TPeak => "Time to peak elastance",
        ParamName::VTot => "Stressed blood volume",
        ParamName::ZAo => "Aortic characteristic impedance",
    }
}

fn quantity(name: ParamName, value: f64) -> Value {
    json!({"value": value, "unit": name.unit(), "system": UCUM, "code": ucum(name)})
}

fn determination_code(d: Option<Determination>) -> (&'static str, &'static str) {
    match d {
        Some(Determination::Determined) => ("determined", "Determined by the data"),
        Some(Determination::WeaklyDetermined) => (
            "weakly_determined",
            "Narrowed by the data, not to a factor of two",
        ),
        Some(Determination::NotDetermined) => (
            "not_determined",
            "Not determined by the data: the value is an assumption",
        ),
        None => ("fixed", "Held fixed in the fit, not estimated"),
    }
}

/// What the observation of a fit is made from.
pub struct FitRecord<'a> {
    /// The fit's id.
    pub fit_id: i64,
    /// Its measurement's id.
    pub measurement_id: i64,
    /// The participant's external id.
    pub external_id: &'a str,
    /// The visit's date (`YYYY-MM-DD`), if it has one.
    pub measured_on: Option<&'a str>,
    /// When the fit was stored (RFC 3339 UTC).
    pub created_at: &'a str,
    /// The fit's report.
    pub report: &'a FitReport,
    /// The newest reliable posterior's labels, which replace the fit's own where given
    /// (as on `GET /v1/fits/{id}`).
    pub posterior_labels: Option<&'a BTreeMap<ParamName, Determination>>,
}

/// A parameter's component: its code in `system`, the estimate, its 95 % interval
/// where it was estimated, and its label (`None`: held fixed).
fn component(
    system: &str,
    name: ParamName,
    text: &str,
    value: f64,
    ci95: Option<[f64; 2]>,
    label: Option<Determination>,
) -> Value {
    let (code, meaning) = determination_code(label);
    let mut component = json!({
        "code": {
            "coding": [{"system": system, "code": name.as_str(), "display": text}],
            "text": text,
        },
        "valueQuantity": quantity(name, value),
        "interpretation": [{
            "coding": [{"system": DETERMINATION_CODES, "code": code, "display": meaning}],
            "text": meaning,
        }],
    });
    if let Some([low, high]) = ci95 {
        component["extension"] = json!([{
            "url": INTERVAL_EXTENSION,
            "valueRange": {"low": quantity(name, low), "high": quantity(name, high)},
        }]);
    }
    component
}

/// The fit as a FHIR R4 `Observation`.
pub fn fit_observation(record: &FitRecord<'_>) -> Value {
    let report = record.report;
    let model = report.model;
    let mut components: Vec<Value> = model
        .parameters()
        .iter()
        .map(|&name| {
            let free = report.uncertainty.parameter(name);
            let label = free.map(|u| {
                record
                    .posterior_labels
                    .and_then(|labels| labels.get(&name).copied())
                    .unwrap_or(u.determination)
            });
            let value = report.estimate.get(name);
            component(
                PARAMETER_CODES,
                name,
                display(name),
                value,
                free.and_then(|u| u.ci95),
                label,
            )
        })
        .collect();
    // The isolated Windkessel's estimates beside the model's, where its starts agreed.
    if let Some(windkessel) = report
        .windkessel
        .as_ref()
        .filter(|w| w.fit.convergence.converged)
    {
        for (&name, &value) in &windkessel.fit.estimate {
            let u = windkessel.fit.uncertainty.parameter(name);
            let text = format!("{} (isolated three-element Windkessel)", display(name));
            let (ci95, label) = (u.and_then(|u| u.ci95), u.map(|u| u.determination));
            components.push(component(
                WINDKESSEL_PARAMETER_CODES,
                name,
                &text,
                value,
                ci95,
                label,
            ));
        }
    }
    let mut observation = json!({
        "resourceType": "Observation",
        "id": format!("hemotwin-fit-{}", record.fit_id),
        "identifier": [{"system": FIT_IDS, "value": record.fit_id.to_string()}],
        "status": "final",
        "code": {
            "coding": [{"system": OBSERVATION_CODES, "code": "model-estimate",
                        "display": "Personalised cardiovascular model parameters"}],
            "text": "Personalised cardiovascular model parameters",
        },
        "subject": {
            "identifier": {"system": PARTICIPANT_IDS, "value": record.external_id},
        },
        "issued": record.created_at,
        "method": {
            "coding": [{"system": MODEL_CODES, "code": model.as_str(), "display": model_text(model)}],
            "text": model_text(model),
        },
        "derivedFrom": [{
            "identifier": {"system": MEASUREMENT_IDS, "value": record.measurement_id.to_string()},
            "display": format!("hemotwin measurement {}", record.measurement_id),
        }],
        "component": components,
    });
    if let Some(day) = record.measured_on {
        observation["effectiveDateTime"] = json!(day);
    }
    observation
}

fn model_text(model: Circulation) -> &'static str {
    match model {
        Circulation::Closed => {
            "Closed loop: time-varying-elastance left ventricle, three-element Windkessel \
             arteries and a venous compartment"
        }
        Circulation::Open => {
            "Open loop: time-varying-elastance left ventricle and three-element Windkessel \
             arteries"
        }
    }
}
