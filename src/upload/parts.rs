//! A [`VisitUpload`] from CSV recordings: the multipart form of the API (a `metadata`
//! part with the JSON fields but the signals, plus `pressure_kind`, and one CSV part per
//! signal) and the command line's `--pressure`/`--flow` files.

use super::{FieldProblem, VisitUpload};
use crate::ingest::Signal;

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

/// The upload from the texts of the multipart parts `metadata`, `pressure` and `flow`.
pub fn from_parts(
    metadata: Option<&str>,
    pressure: Option<&str>,
    flow: Option<&str>,
) -> Result<VisitUpload, FieldProblem> {
    let missing = |part: &str| FieldProblem::new(part, "this part is required");
    let metadata = metadata.ok_or_else(|| missing("metadata"))?;
    let mut object: serde_json::Map<String, serde_json::Value> = serde_json::from_str(metadata)
        .map_err(|e| FieldProblem::new("metadata", format!("not a JSON object: {e}")))?;
    for signal in ["pressure", "flow"] {
        if object.contains_key(signal) {
            return Err(FieldProblem::new(
                format!("metadata.{signal}"),
                "send the signals as CSV parts, not in the metadata",
            ));
        }
    }
    let kind = object
        .remove("pressure_kind")
        .ok_or_else(|| FieldProblem::new("metadata.pressure_kind", "required with CSV uploads"))?;
    let signal = |part: &str, text: Option<&str>| -> Result<serde_json::Value, FieldProblem> {
        let signal = csv_signal(part, text.ok_or_else(|| missing(part))?, None)?;
        serde_json::to_value(signal).map_err(|e| FieldProblem::new(part, e.to_string()))
    };
    let mut p = signal("pressure", pressure)?;
    p["kind"] = kind;
    object.insert("pressure".into(), p);
    object.insert("flow".into(), signal("flow", flow)?);
    from_json_value(serde_json::Value::Object(object), "metadata.")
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
