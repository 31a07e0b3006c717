//! Central pressure from a peripheral waveform: the transfer of `src/ingest/transfer.rs`
//! against NumPy's FFT implementation of the same rule (`tests/fixtures/
//! make_transfer_fixtures.py`), and through an upload.

#[path = "common/reference.rs"]
mod reference;
use reference::numbers;

use hemotwin::ingest::transfer::{Transfer, to_aortic};
use hemotwin::upload::VisitUpload;
use serde_json::Value;

fn fixture() -> Value {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/transfer_numpy.json"
    );
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn the_aortic_cycle_is_numpys_to_rounding() {
    let f = fixture();
    let peripheral = numbers(&f["peripheral"]);
    let period = f["period"].as_f64().unwrap();
    for transfer in [Transfer::RadialToAortic, Transfer::BrachialToAortic] {
        let expected = &f[transfer.as_str()];
        let (central, report) = to_aortic(transfer, &peripheral, period);
        assert_eq!(
            report.harmonics as u64,
            expected["harmonics"].as_u64().unwrap()
        );
        for (k, (got, want)) in central
            .iter()
            .zip(numbers(&expected["central"]))
            .enumerate()
        {
            assert!(
                (got - want).abs() < 1e-9,
                "{transfer:?} sample {k}: {got} vs {want}"
            );
        }
        assert!(
            report.central_sbp < report.peripheral_sbp - 5.0,
            "{report:?}"
        );
    }
}

/// An upload of a finger cycle with a transfer: the fits get the aortic cycle and a
/// systolic target lowered by the amplification removed; the report says so. Any other
/// pressure kind is refused, naming the field.
#[test]
fn an_upload_asks_for_the_transfer_and_gets_the_central_cycle() {
    let f = fixture();
    let peripheral = numbers(&f["peripheral"]);
    let period = f["period"].as_f64().unwrap();
    let flow: Vec<f64> = (0..100)
        .map(|k| {
            let t = k as f64 / 100.0;
            if t < 0.35 {
                450.0 * (std::f64::consts::PI * t / 0.35).sin()
            } else {
                0.0
            }
        })
        .collect();
    let upload = |kind: &str| -> VisitUpload {
        serde_json::from_value(serde_json::json!({
            "day_label": "week 1", "weight_kg": 70, "sbp": 134.47515797302026,
            "dbp": 78.73359555809839, "bp_source": "office", "sv": 70, "sv_source": "lvot",
            "pressure": {"kind": kind, "samples": peripheral,
                         "sampling_rate_hz": 100.0 / period},
            "flow": {"samples": flow, "sampling_rate_hz": 100.0 / period},
            "transfer": "brachial_to_aortic"
        }))
        .unwrap()
    };
    let prepared = upload("finger").prepare(170.0).unwrap();
    let report = prepared.transfer.expect("the report of the transfer");
    let expected = numbers(&f["brachial_to_aortic"]["central"]);
    for (got, want) in prepared.measurement.pressure.iter().zip(&expected) {
        assert!((got - want).abs() < 1e-9);
    }
    let central_sbp = expected.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    assert!((report.central_sbp - central_sbp).abs() < 1e-9);
    assert!((prepared.measurement.sbp - central_sbp).abs() < 1e-6);
    assert!((prepared.measurement.dbp - 78.73359555809839).abs() < 1e-12);
    let problems = upload("carotid").prepare(170.0).unwrap_err();
    assert_eq!(problems[0].field, "transfer", "{problems:?}");
}
