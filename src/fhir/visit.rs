//! A visit's recordings and values from FHIR R4 `Observation`s (docs/formats.md, "FHIR
//! in"): a `Bundle` of them, or one `Observation` whose components carry them.
//!
//! | what | code (system) | value |
//! |---|---|---|
//! | pressure waveform | `pressure-waveform` ([`super::OBSERVATION_CODES`]) | `valueSampledData`, `mm[Hg]` or `kPa` |
//! | flow waveform | `flow-waveform` ([`super::OBSERVATION_CODES`]) | `valueSampledData`, `mL/s`, `mL/min` or `L/min` |
//! | systolic pressure | 8480-6 (LOINC) | `valueQuantity`, `mm[Hg]` or `kPa` |
//! | diastolic pressure | 8462-4 (LOINC) | `valueQuantity`, `mm[Hg]` or `kPa` |
//! | stroke volume | [`STROKE_VOLUME_LOINC`] (LOINC) or `stroke-volume` ([`super::OBSERVATION_CODES`]) | `valueQuantity`, `mL` or `L` |
//! | body weight | 29463-7 (LOINC) | `valueQuantity`, `kg`, `g` or `[lb_av]` |
//!
//! Each may be an `Observation` or a `component` of one. The visit's date is the
//! observations' `effectiveDateTime` (they must agree), and their `subject` must name the
//! participant the upload is for (by identifier value or `Patient/{id}` reference, the
//! participant's `external_id`).

use super::OBSERVATION_CODES;
use crate::ingest::Signal;
use crate::upload::FieldProblem;
use serde_json::Value;

/// LOINC.
const LOINC: &str = "http://loinc.org";

/// LOINC codes whose component is the left ventricle's stroke volume (not its index):
/// 20324-0 (by US 2D aortic root, calculated) and 76561-0 (by US 2D, Teichholz).
/// Another method's stroke volume (an LVOT Doppler or 4D flow measurement) takes
/// hemotwin's `stroke-volume` code.
pub const STROKE_VOLUME_LOINC: [&str; 2] = ["20324-0", "76561-0"];

/// What the FHIR part gives a visit.
#[derive(Clone, Debug, PartialEq)]
pub struct FhirVisit {
    /// The pressure waveform, mmHg.
    pub pressure: Signal,
    /// The flow waveform, mL/s.
    pub flow: Signal,
    /// Systolic cuff pressure, mmHg.
    pub sbp: f64,
    /// Diastolic cuff pressure, mmHg.
    pub dbp: f64,
    /// Stroke volume, mL.
    pub sv: f64,
    /// The visit's date (`YYYY-MM-DD`), where the observations give one.
    pub measured_on: Option<String>,
    /// Body weight, kg, where an observation gives it.
    pub weight_kg: Option<f64>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Slot {
    Pressure,
    Flow,
    Sbp,
    Dbp,
    Sv,
    Weight,
}

impl Slot {
    fn of(system: &str, code: &str) -> Option<Slot> {
        match (system, code) {
            (OBSERVATION_CODES, "pressure-waveform") => Some(Slot::Pressure),
            (OBSERVATION_CODES, "flow-waveform") => Some(Slot::Flow),
            (OBSERVATION_CODES, "stroke-volume") => Some(Slot::Sv),
            (LOINC, "8480-6") => Some(Slot::Sbp),
            (LOINC, "8462-4") => Some(Slot::Dbp),
            (LOINC, "29463-7") => Some(Slot::Weight),
            (LOINC, c) if STROKE_VOLUME_LOINC.contains(&c) => Some(Slot::Sv),
            _ => None,
        }
    }

    fn what(self) -> &'static str {
        match self {
            Slot::Pressure => "the pressure waveform (code pressure-waveform)",
            Slot::Flow => "the flow waveform (code flow-waveform)",
            Slot::Sbp => "the systolic pressure (LOINC 8480-6)",
            Slot::Dbp => "the diastolic pressure (LOINC 8462-4)",
            Slot::Sv => "the stroke volume (LOINC 20324-0 or 76561-0, or code stroke-volume)",
            Slot::Weight => "the body weight (LOINC 29463-7)",
        }
    }

    /// The factor from `ucum` to hemotwin's unit of this slot, if it is one of its units.
    fn factor(self, ucum: &str) -> Option<f64> {
        match (self, ucum) {
            (Slot::Pressure | Slot::Sbp | Slot::Dbp, "mm[Hg]") => Some(1.0),
            (Slot::Pressure | Slot::Sbp | Slot::Dbp, "kPa") => Some(7.500_615_758_456_563),
            (Slot::Flow, "mL/s") => Some(1.0),
            (Slot::Flow, "mL/min") => Some(1.0 / 60.0),
            (Slot::Flow, "L/min") => Some(1000.0 / 60.0),
            (Slot::Sv, "mL") => Some(1.0),
            (Slot::Sv, "L") => Some(1000.0),
            (Slot::Weight, "kg") => Some(1.0),
            (Slot::Weight, "g") => Some(0.001),
            (Slot::Weight, "[lb_av]") => Some(0.453_592_37),
            _ => None,
        }
    }

    fn units(self) -> &'static str {
        match self {
            Slot::Pressure | Slot::Sbp | Slot::Dbp => "mm[Hg] or kPa",
            Slot::Flow => "mL/s, mL/min or L/min",
            Slot::Sv => "mL or L",
            Slot::Weight => "kg, g or [lb_av]",
        }
    }
}

/// A value found, with where.
enum Found {
    Signal(Signal),
    Number(f64),
}

/// The visit `text` gives (a FHIR R4 `Bundle` of `Observation`s, or one `Observation`),
/// for the participant of external id `participant` when given. Problems name the
/// element by its JSON path under `fhir` (`fhir.entry[2].resource.valueQuantity.code`).
pub fn read_visit(text: &str, participant: Option<&str>) -> Result<FhirVisit, FieldProblem> {
    let root: Value = serde_json::from_str(text)
        .map_err(|e| FieldProblem::new("fhir", format!("not JSON: {e}")))?;
    let observations: Vec<(String, &Value)> = match root["resourceType"].as_str() {
        Some("Bundle") => root["entry"]
            .as_array()
            .map(|entries| {
                entries
                    .iter()
                    .enumerate()
                    .filter(|(_, e)| e["resource"]["resourceType"] == "Observation")
                    .map(|(i, e)| (format!("fhir.entry[{i}].resource"), &e["resource"]))
                    .collect()
            })
            .unwrap_or_default(),
        Some("Observation") => vec![("fhir".to_string(), &root)],
        _ => {
            return Err(FieldProblem::new(
                "fhir.resourceType",
                "expected a Bundle of Observations or one Observation",
            ));
        }
    };
    let mut found: Vec<(Slot, String, Found)> = Vec::new();
    let mut date: Option<(String, String)> = None;
    for (path, observation) in &observations {
        check_status(path, observation)?;
        check_subject(path, observation, participant)?;
        if let Some(effective) = observation["effectiveDateTime"].as_str() {
            let day = effective.get(..10).unwrap_or(effective).to_string();
            match &date {
                Some((first, at)) if *first != day => {
                    return Err(FieldProblem::new(
                        format!("{path}.effectiveDateTime"),
                        format!("{day} is not the visit's date {first} (of {at})"),
                    ));
                }
                Some(_) => {}
                None => date = Some((day, format!("{path}.effectiveDateTime"))),
            }
        }
        let mut items = vec![(path.clone(), *observation)];
        if let Some(components) = observation["component"].as_array() {
            for (j, component) in components.iter().enumerate() {
                items.push((format!("{path}.component[{j}]"), component));
            }
        }
        for (at, item) in items {
            let Some(slot) = slot_of(item) else { continue };
            if let Some((_, first, _)) = found.iter().find(|(s, _, _)| *s == slot) {
                return Err(FieldProblem::new(
                    format!("{at}.code"),
                    format!("{} is given twice (also at {first})", slot.what()),
                ));
            }
            let value = match slot {
                Slot::Pressure | Slot::Flow => Found::Signal(sampled(&at, item, slot)?),
                _ => Found::Number(quantity(&format!("{at}.valueQuantity"), item, slot)?),
            };
            found.push((slot, at, value));
        }
    }
    let mut take = |slot: Slot| {
        found
            .iter()
            .position(|(s, _, _)| *s == slot)
            .map(|i| found.remove(i).2)
    };
    let missing = |slot: Slot| {
        FieldProblem::new(
            "fhir",
            format!("no Observation or component gives {}", slot.what()),
        )
    };
    let signal = |f: Option<Found>, slot: Slot| match f {
        Some(Found::Signal(s)) => Ok(s),
        _ => Err(missing(slot)),
    };
    let number = |f: Option<Found>| match f {
        Some(Found::Number(x)) => Some(x),
        _ => None,
    };
    let pressure = signal(take(Slot::Pressure), Slot::Pressure)?;
    let flow = signal(take(Slot::Flow), Slot::Flow)?;
    let sbp = number(take(Slot::Sbp)).ok_or_else(|| missing(Slot::Sbp))?;
    let dbp = number(take(Slot::Dbp)).ok_or_else(|| missing(Slot::Dbp))?;
    let sv = number(take(Slot::Sv)).ok_or_else(|| missing(Slot::Sv))?;
    let weight_kg = number(take(Slot::Weight));
    Ok(FhirVisit {
        pressure,
        flow,
        sbp,
        dbp,
        sv,
        measured_on: date.map(|(day, _)| day),
        weight_kg,
    })
}

/// The slot of an observation or component by its `code.coding`.
fn slot_of(item: &Value) -> Option<Slot> {
    item["code"]["coding"]
        .as_array()?
        .iter()
        .find_map(|c| Slot::of(c["system"].as_str().unwrap_or(""), c["code"].as_str()?))
}

/// An observation whose status says it holds no usable result is refused.
fn check_status(path: &str, observation: &Value) -> Result<(), FieldProblem> {
    match observation["status"].as_str() {
        Some("final" | "amended" | "corrected" | "preliminary") => Ok(()),
        Some(other) => Err(FieldProblem::new(
            format!("{path}.status"),
            format!("an observation of status `{other}` holds no result to fit"),
        )),
        None => Err(FieldProblem::new(
            format!("{path}.status"),
            "required (FHIR R4: final, amended, corrected or preliminary)",
        )),
    }
}

/// The observation's `subject`, where it has one, must be the participant.
fn check_subject(
    path: &str,
    observation: &Value,
    participant: Option<&str>,
) -> Result<(), FieldProblem> {
    let subject = &observation["subject"];
    let named = subject["identifier"]["value"].as_str().or_else(|| {
        subject["reference"]
            .as_str()
            .and_then(|r| r.strip_prefix("Patient/"))
    });
    match (named, participant) {
        (Some(named), Some(expected)) if named != expected => Err(FieldProblem::new(
            format!("{path}.subject"),
            format!("names `{named}`, not this participant (external id `{expected}`)"),
        )),
        _ => Ok(()),
    }
}

/// The value of `item`'s `valueQuantity` in hemotwin's unit of `slot`; `at` is its path.
fn quantity(at: &str, item: &Value, slot: Slot) -> Result<f64, FieldProblem> {
    let q = &item["valueQuantity"];
    if q.is_null() {
        return Err(FieldProblem::new(
            at,
            format!("{} needs a valueQuantity", slot.what()),
        ));
    }
    let value = q["value"]
        .as_f64()
        .filter(|v| v.is_finite())
        .ok_or_else(|| FieldProblem::new(format!("{at}.value"), "a finite number is required"))?;
    Ok(value * unit_factor(at, q, slot)?)
}

/// The factor from the UCUM unit of quantity `q` (at `at`) to hemotwin's unit.
fn unit_factor(at: &str, q: &Value, slot: Slot) -> Result<f64, FieldProblem> {
    let code = q["code"].as_str().ok_or_else(|| {
        FieldProblem::new(
            format!("{at}.code"),
            format!("give the UCUM code of the unit ({})", slot.units()),
        )
    })?;
    if let Some(system) = q["system"].as_str()
        && system != super::UCUM
    {
        return Err(FieldProblem::new(
            format!("{at}.system"),
            format!("units are UCUM ({}), not `{system}`", super::UCUM),
        ));
    }
    slot.factor(code).ok_or_else(|| {
        FieldProblem::new(
            format!("{at}.code"),
            format!(
                "`{code}` is not a unit of {}: expected {}",
                slot.what(),
                slot.units()
            ),
        )
    })
}

/// The signal of `item`'s `valueSampledData` in hemotwin's unit of `slot`: each value
/// is origin + factor × datum, one every `period` ms (or R5's `interval` in
/// `intervalUnit`).
fn sampled(at: &str, item: &Value, slot: Slot) -> Result<Signal, FieldProblem> {
    let at = format!("{at}.valueSampledData");
    let data = &item["valueSampledData"];
    if data.is_null() {
        return Err(FieldProblem::new(
            &at,
            format!("{} needs a valueSampledData", slot.what()),
        ));
    }
    let origin = &data["origin"];
    let to_unit = unit_factor(&format!("{at}.origin"), origin, slot)?;
    let origin_value = origin["value"].as_f64().unwrap_or(0.0);
    let factor = data["factor"].as_f64().unwrap_or(1.0);
    let period_ms = match (data["period"].as_f64(), data["interval"].as_f64()) {
        (Some(p), _) => p,
        (None, Some(i)) => match data["intervalUnit"].as_str().unwrap_or("ms") {
            "ms" => i,
            "s" => i * 1000.0,
            other => {
                return Err(FieldProblem::new(
                    format!("{at}.intervalUnit"),
                    format!("`{other}` is not a time unit hemotwin reads: expected ms or s"),
                ));
            }
        },
        (None, None) => {
            return Err(FieldProblem::new(
                format!("{at}.period"),
                "required: the time between samples, ms",
            ));
        }
    };
    if !(period_ms.is_finite() && period_ms > 0.0) {
        return Err(FieldProblem::new(
            format!("{at}.period"),
            "must be above 0 ms",
        ));
    }
    match data["dimensions"].as_u64() {
        Some(1) => {}
        Some(n) => {
            return Err(FieldProblem::new(
                format!("{at}.dimensions"),
                format!("{n} interleaved signals; send one signal per SampledData"),
            ));
        }
        None => return Err(FieldProblem::new(format!("{at}.dimensions"), "required: 1")),
    }
    let text = data["data"].as_str().ok_or_else(|| {
        FieldProblem::new(
            format!("{at}.data"),
            "required: the samples, separated by spaces",
        )
    })?;
    let mut samples = Vec::new();
    for (k, token) in text.split_whitespace().enumerate() {
        let datum: f64 = match token {
            "E" | "L" | "U" => {
                return Err(FieldProblem::new(
                    format!("{at}.data"),
                    format!(
                        "sample {k} is `{token}` (an error or out of the device's range); \
                         uploads cannot have gaps"
                    ),
                ));
            }
            _ => token.parse().map_err(|_| {
                FieldProblem::new(
                    format!("{at}.data"),
                    format!("sample {k} `{token}` is not a number"),
                )
            })?,
        };
        samples.push((origin_value + factor * datum) * to_unit);
    }
    Ok(Signal {
        samples,
        sampling_rate_hz: Some(1000.0 / period_ms),
        times_s: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn bundle(pressure_unit: &str) -> Value {
        json!({
            "resourceType": "Bundle", "type": "collection",
            "entry": [
                {"resource": {"resourceType": "Patient", "id": "x"}},
                {"resource": {
                    "resourceType": "Observation", "status": "final",
                    "code": {"coding": [{"system": OBSERVATION_CODES, "code": "pressure-waveform"}]},
                    "subject": {"reference": "Patient/P-1"},
                    "effectiveDateTime": "2026-03-01T09:30:00Z",
                    "valueSampledData": {
                        "origin": {"value": 10, "system": super::super::UCUM, "code": pressure_unit},
                        "period": 10, "factor": 0.5, "dimensions": 1, "data": "0 2 4"}}},
                {"resource": {
                    "resourceType": "Observation", "status": "final",
                    "code": {"coding": [{"system": "http://loinc.org", "code": "85354-9"}]},
                    "effectiveDateTime": "2026-03-01",
                    "component": [
                        {"code": {"coding": [{"system": "http://loinc.org", "code": "8480-6"}]},
                         "valueQuantity": {"value": 150, "system": super::super::UCUM, "code": "mm[Hg]"}},
                        {"code": {"coding": [{"system": "http://loinc.org", "code": "8462-4"}]},
                         "valueQuantity": {"value": 90, "code": "mm[Hg]"}},
                        {"code": {"coding": [{"system": OBSERVATION_CODES, "code": "flow-waveform"}]},
                         "valueSampledData": {"origin": {"value": 0, "code": "L/min"},
                                              "period": 10, "dimensions": 1, "data": "6 0 -0.6"}},
                        {"code": {"coding": [{"system": OBSERVATION_CODES, "code": "stroke-volume"}]},
                         "valueQuantity": {"value": 0.07, "code": "L"}},
                    ]}},
            ]
        })
    }

    #[test]
    fn values_and_waveforms_are_read_in_hemotwin_units() {
        let visit = read_visit(&bundle("kPa").to_string(), Some("P-1")).unwrap();
        let kpa = 7.500_615_758_456_563;
        assert_eq!(
            visit.pressure.samples,
            vec![10.0 * kpa, 11.0 * kpa, 12.0 * kpa]
        );
        assert_eq!(visit.pressure.sampling_rate_hz, Some(100.0));
        assert_eq!(visit.flow.samples, vec![100.0, 0.0, -10.0]);
        assert_eq!((visit.sbp, visit.dbp), (150.0, 90.0));
        assert!((visit.sv - 70.0).abs() < 1e-12);
        assert_eq!(visit.measured_on.as_deref(), Some("2026-03-01"));
        assert_eq!(visit.weight_kg, None);
    }

    #[test]
    fn problems_name_the_element() {
        let text = bundle("cm[H2O]").to_string();
        let p = read_visit(&text, None).unwrap_err();
        assert_eq!(
            p.field,
            "fhir.entry[1].resource.valueSampledData.origin.code"
        );
        assert!(p.message.contains("mm[Hg] or kPa"), "{}", p.message);

        let p = read_visit(&bundle("mm[Hg]").to_string(), Some("P-2")).unwrap_err();
        assert_eq!(p.field, "fhir.entry[1].resource.subject");

        let mut gap = bundle("mm[Hg]");
        gap["entry"][1]["resource"]["valueSampledData"]["data"] = json!("0 E 4");
        let p = read_visit(&gap.to_string(), None).unwrap_err();
        assert!(p.message.contains("gaps"), "{}", p.message);

        let mut other_day = bundle("mm[Hg]");
        other_day["entry"][2]["resource"]["effectiveDateTime"] = json!("2026-03-02");
        let p = read_visit(&other_day.to_string(), None).unwrap_err();
        assert_eq!(p.field, "fhir.entry[2].resource.effectiveDateTime");

        let mut no_sv = bundle("mm[Hg]");
        no_sv["entry"][2]["resource"]["component"]
            .as_array_mut()
            .unwrap()
            .pop();
        let p = read_visit(&no_sv.to_string(), None).unwrap_err();
        assert!(p.message.contains("stroke volume"), "{}", p.message);

        let mut twice = bundle("mm[Hg]");
        let pressure = twice["entry"][1].clone();
        twice["entry"].as_array_mut().unwrap().push(pressure);
        let p = read_visit(&twice.to_string(), None).unwrap_err();
        assert_eq!(p.field, "fhir.entry[3].resource.code");

        let mut cancelled = bundle("mm[Hg]");
        cancelled["entry"][1]["resource"]["status"] = json!("entered-in-error");
        let p = read_visit(&cancelled.to_string(), None).unwrap_err();
        assert_eq!(p.field, "fhir.entry[1].resource.status");

        let p = read_visit(r#"{"resourceType": "Patient"}"#, None).unwrap_err();
        assert_eq!(p.field, "fhir.resourceType");
    }
}
