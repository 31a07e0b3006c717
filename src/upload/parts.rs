//! A [`VisitUpload`] from recordings: the multipart form of the API (a `metadata` part
//! with the JSON fields but the signals, plus `pressure_kind`, and either one CSV part
//! per signal, a WFDB record or a FHIR part) and the command line's `--pressure`/`--flow`
//! files, `--wfdb` record or `--fhir` file.

use super::{FieldProblem, VisitUpload};
use crate::ingest::Signal;
use crate::ingest::wfdb::{Quantity, WfdbError, read_signal};
use serde_json::{Map, Value};

/// A WFDB record as uploaded: its header (`.hea`) text and its signal files (`.dat`)
/// by the names the header gives them.
#[derive(Clone, Debug, Default)]
pub struct WfdbRecord {
    /// The header's text.
    pub header: String,
    /// Each signal file's name and bytes.
    pub files: Vec<(String, Vec<u8>)>,
}

impl WfdbRecord {
    /// The signal described `name` in this record, in hemotwin's units for `quantity`,
    /// sampled at the header's frequency. A problem names what is wrong: `named_by` (the
    /// field that gave `name`) for a signal the header lacks or whose units are not a
    /// `quantity`, `wfdb_header` for a header that cannot be read or describes what is
    /// not supported, `wfdb_dat` for a missing or corrupt signal file.
    pub fn signal(
        &self,
        named_by: &str,
        name: &str,
        quantity: Quantity,
    ) -> Result<Signal, FieldProblem> {
        let file = |wanted: &str| {
            self.files
                .iter()
                .find(|(n, _)| n == wanted)
                .map(|(_, bytes)| bytes.as_slice())
        };
        let signal = read_signal(&self.header, file, name, quantity).map_err(|e| {
            let field = match e {
                WfdbError::NoSuchSignal { .. } | WfdbError::Units { .. } => named_by,
                WfdbError::Header(_) | WfdbError::MultiSegment | WfdbError::Unsupported(_) => {
                    "wfdb_header"
                }
                WfdbError::MissingFile(_) | WfdbError::Corrupt { .. } | WfdbError::Gap(_) => {
                    "wfdb_dat"
                }
            };
            FieldProblem::new(field, e.to_string())
        })?;
        Ok(Signal {
            samples: signal.values,
            sampling_rate_hz: Some(signal.sampling_rate_hz),
            times_s: None,
        })
    }
}

/// Where the signals of a multipart upload come from.
#[derive(Clone, Copy, Debug)]
pub enum Recordings<'a> {
    /// The CSV parts `pressure` and `flow`.
    Csv {
        /// The `pressure` part's text.
        pressure: Option<&'a str>,
        /// The `flow` part's text.
        flow: Option<&'a str>,
    },
    /// A WFDB record (parts `wfdb_header` and `wfdb_dat`), its signals named by the
    /// metadata's `pressure_signal` and `flow_signal`.
    Wfdb(&'a WfdbRecord),
    /// FHIR R4 observations (part `fhir`, [`crate::fhir::visit`]): the waveforms and the
    /// cuff pressures and stroke volume, and the date and weight where they give them.
    Fhir {
        /// The part's text: a `Bundle` of `Observation`s or one `Observation`.
        text: &'a str,
        /// The external id the observations' subject must name (none on the command
        /// line, which uploads for no participant).
        participant: Option<&'a str>,
    },
}

/// The signal of the CSV `text` (a `time_s` column and the signal's column: `column`,
/// or the only other one); `part` names it in problems.
pub fn csv_signal(part: &str, text: &str, column: Option<&str>) -> Result<Signal, FieldProblem> {
    let (rec, _) = crate::ingest::csv::read_recording(text, column)
        .map_err(|e| FieldProblem::new(part, e.to_string()))?;
    if let Some(i) = rec.values.iter().position(|v| !v.is_finite()) {
        return Err(FieldProblem::new(
            part,
            format!(
                "row {}: empty or non-finite value; uploads cannot have gaps",
                i + 2
            ),
        ));
    }
    Ok(Signal {
        samples: rec.values,
        sampling_rate_hz: None,
        times_s: Some(rec.t),
    })
}

/// The upload from the multipart parts: the `metadata` text and the recordings.
pub fn from_parts(
    metadata: Option<&str>,
    recordings: Recordings,
) -> Result<VisitUpload, FieldProblem> {
    let missing = |part: &str| FieldProblem::new(part, "this part is required");
    let metadata = metadata.ok_or_else(|| missing("metadata"))?;
    let mut object: Map<String, Value> = serde_json::from_str(metadata)
        .map_err(|e| FieldProblem::new("metadata", format!("not a JSON object: {e}")))?;
    for signal in ["pressure", "flow"] {
        if object.contains_key(signal) {
            return Err(FieldProblem::new(
                format!("metadata.{signal}"),
                "send the signals as CSV parts, a WFDB record or a FHIR part, not in the metadata",
            ));
        }
    }
    let kind = object
        .remove("pressure_kind")
        .ok_or_else(|| FieldProblem::new("metadata.pressure_kind", "required with recordings"))?;
    let as_value = |part: &str, signal: Signal| {
        serde_json::to_value(signal).map_err(|e| FieldProblem::new(part, e.to_string()))
    };
    let (mut p, q) = match recordings {
        Recordings::Csv { pressure, flow } => {
            let signal = |part: &str, text: Option<&str>| {
                as_value(
                    part,
                    csv_signal(part, text.ok_or_else(|| missing(part))?, None)?,
                )
            };
            (signal("pressure", pressure)?, signal("flow", flow)?)
        }
        Recordings::Wfdb(record) => {
            let mut signal = |field: &str, quantity: Quantity| {
                let name = signal_name(&mut object, field)?;
                let named_by = format!("metadata.{field}");
                as_value(&named_by, record.signal(&named_by, &name, quantity)?)
            };
            let p = signal("pressure_signal", Quantity::Pressure)?;
            (p, signal("flow_signal", Quantity::Flow)?)
        }
        Recordings::Fhir { text, participant } => {
            let visit = crate::fhir::visit::read_visit(text, participant)?;
            let given = [
                ("sbp", Some(visit.sbp)),
                ("dbp", Some(visit.dbp)),
                ("sv", Some(visit.sv)),
                ("weight_kg", visit.weight_kg),
            ];
            for (field, value) in given {
                let Some(value) = value else { continue };
                if object.contains_key(field) {
                    return Err(FieldProblem::new(
                        format!("metadata.{field}"),
                        "the FHIR part gives it: give it once",
                    ));
                }
                object.insert(field.into(), Value::from(value));
            }
            if let Some(day) = visit.measured_on {
                if object.contains_key("measured_on") {
                    return Err(FieldProblem::new(
                        "metadata.measured_on",
                        "the FHIR part gives the date (effectiveDateTime): give it once",
                    ));
                }
                object.insert("measured_on".into(), Value::from(day));
            }
            (
                as_value("fhir", visit.pressure)?,
                as_value("fhir", visit.flow)?,
            )
        }
    };
    p["kind"] = kind;
    object.insert("pressure".into(), p);
    object.insert("flow".into(), q);
    from_json_value(Value::Object(object), "metadata.")
}

/// The metadata's `field` (the description of a WFDB signal), taken out of `object`.
fn signal_name(object: &mut Map<String, Value>, field: &str) -> Result<String, FieldProblem> {
    match object.remove(field) {
        Some(Value::String(name)) => Ok(name),
        Some(_) => Err(FieldProblem::new(
            format!("metadata.{field}"),
            "must be the signal's description in the WFDB header (a string)",
        )),
        None => Err(FieldProblem::new(
            format!("metadata.{field}"),
            "required with a WFDB record: the signal's description in its header",
        )),
    }
}

/// The upload from its JSON text, a problem naming the field that does not parse.
pub fn from_json(text: &str) -> Result<VisitUpload, FieldProblem> {
    let value: serde_json::Value =
        serde_json::from_str(text).map_err(|e| FieldProblem::new("", format!("not JSON: {e}")))?;
    from_json_value(value, "").map_err(|p| FieldProblem {
        field: if p.field == "." {
            "upload".into()
        } else {
            p.field
        },
        ..p
    })
}

fn from_json_value(value: serde_json::Value, prefix: &str) -> Result<VisitUpload, FieldProblem> {
    serde_path_to_error::deserialize(value).map_err(|e| {
        let path = e.path().to_string();
        FieldProblem::new(format!("{prefix}{path}"), e.into_inner().to_string())
    })
}
