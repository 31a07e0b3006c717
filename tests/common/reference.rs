//! Reading the reference fixtures of `tests/fixtures/` (numbers a trusted library
//! computed, with the script that made them beside each).

use serde_json::Value;

/// The numbers of a JSON array.
pub fn numbers(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}
