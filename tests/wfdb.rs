//! WFDB records read against the `wfdb` Python package and the measured recording they
//! were made from (`tests/fixtures/make_wfdb_fixtures.py`), and every refusal with its
//! reason.

#[path = "common/reference.rs"]
mod reference;
use reference::numbers;

use hemotwin::ingest::wfdb::{Quantity, WfdbError, read_signal, signal_files};
use std::path::PathBuf;

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/wfdb")
}

fn reference() -> serde_json::Value {
    let text = std::fs::read_to_string(fixtures().join("wfdb_reference.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

/// The header text and signal file bytes of fixture record `name`.
fn record(name: &str) -> (String, Vec<u8>) {
    let dir = fixtures();
    let header = std::fs::read_to_string(dir.join(format!("{name}.hea"))).unwrap();
    let dat = std::fs::read(dir.join(format!("{name}.dat"))).unwrap();
    (header, dat)
}

fn read(
    header: &str,
    dat: &[u8],
    name: &str,
    quantity: Quantity,
) -> Result<hemotwin::ingest::wfdb::WfdbSignal, WfdbError> {
    // The header's one signal file holds `dat` (a header that does not parse names none).
    let file_name = signal_files(header)
        .ok()
        .and_then(|files| files.into_iter().next());
    read_signal(
        header,
        |f| (Some(f) == file_name.as_deref()).then_some(dat),
        name,
        quantity,
    )
}

/// Formats 16, 212 and 80 give the samples the `wfdb` package reads from the same files
/// (to its 9 stored decimals), flow converted from L/min to mL/s.
#[test]
fn formats_16_212_and_80_read_as_the_reference_package_reads_them() {
    let reference = reference();
    for (name, expected) in reference["records"].as_object().unwrap() {
        let (header, dat) = record(name);
        let p = read(&header, &dat, "ABP", Quantity::Pressure).unwrap();
        let q = read(&header, &dat, "Flow", Quantity::Flow).unwrap();
        assert_eq!(p.sampling_rate_hz, 200.0, "{name}");
        assert_eq!(p.stored_units, "mmHg");
        assert_eq!(q.stored_units, "L/min");
        let want_p = numbers(&expected["pressure_mmHg"]);
        let want_q: Vec<f64> = numbers(&expected["flow_L_per_min"])
            .iter()
            .map(|v| v * 1000.0 / 60.0)
            .collect();
        assert_eq!(p.values.len(), 1000, "{name}");
        assert_eq!(q.values.len(), 1000, "{name}");
        for (k, (got, want)) in p.values.iter().zip(&want_p).enumerate() {
            assert!(
                (got - want).abs() < 1e-6,
                "{name} pressure {k}: {got} vs {want}"
            );
        }
        for (k, (got, want)) in q.values.iter().zip(&want_q).enumerate() {
            assert!(
                (got - want).abs() < 1e-6,
                "{name} flow {k}: {got} vs {want}"
            );
        }
    }
}

/// Against the measured recording the records were made from: within half a step of
/// each format's resolution (1/gain).
#[test]
fn decoded_samples_agree_with_the_recording_to_the_formats_resolution() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/real/pig_invivo_aortic_pq/aortic_pressure_flow_all.csv");
    let Ok(text) = std::fs::read_to_string(&dir) else {
        assert!(
            std::env::var_os("CI").is_none(),
            "{} is missing under CI",
            dir.display()
        );
        eprintln!("skipping: {} is absent", dir.display());
        return;
    };
    let rows: Vec<Vec<f64>> = text
        .lines()
        .skip(1)
        .take(1000)
        .map(|l| l.split(',').map(|c| c.parse().unwrap()).collect())
        .collect();
    let reference = reference();
    for (name, expected) in reference["records"].as_object().unwrap() {
        let (header, dat) = record(name);
        let gains = numbers(&expected["adc_gain"]);
        let p = read(&header, &dat, "ABP", Quantity::Pressure).unwrap();
        let q = read(&header, &dat, "Flow", Quantity::Flow).unwrap();
        let (step_p, step_q) = (1.0 / gains[0], 1000.0 / 60.0 / gains[1]);
        for (k, row) in rows.iter().enumerate() {
            assert!(
                (p.values[k] - row[3]).abs() <= 0.5 * step_p + 1e-9,
                "{name} pressure {k}: {} vs {}",
                p.values[k],
                row[3]
            );
            assert!(
                (q.values[k] - row[4]).abs() <= 0.5 * step_q + 1e-9,
                "{name} flow {k}: {} vs {}",
                q.values[k],
                row[4]
            );
        }
    }
}

#[test]
fn what_a_cycle_cannot_come_from_is_refused_with_the_reason() {
    let (header, dat) = record("pig16");
    let message = |r: Result<_, WfdbError>| r.expect_err("refused").to_string();

    let e = message(read(&header, &dat, "ECG", Quantity::Pressure));
    assert!(
        e.contains("no signal `ECG`") && e.contains("ABP, Flow"),
        "{e}"
    );

    let e = message(read(&header, &dat, "ABP", Quantity::Flow));
    assert!(e.contains("units `mmHg` are not a flow"), "{e}");
    let in_mv = header.replace("mmHg", "mV");
    let e = message(read(&in_mv, &dat, "ABP", Quantity::Pressure));
    assert!(e.contains("units `mV` are not a pressure"), "{e}");

    let e = message(read(
        &header,
        &dat[..dat.len() / 2],
        "ABP",
        Quantity::Pressure,
    ));
    assert!(
        e.contains("corrupt") && e.contains("the header says 1000"),
        "{e}"
    );

    let e = message(read_signal(&header, |_| None, "ABP", Quantity::Pressure));
    assert!(e.contains("`pig16.dat`") && e.contains("missing"), "{e}");

    // Format 16 marks a gap with −32768: frame 10 of ABP (the first of two columns).
    let mut gap = dat.clone();
    gap[40..42].copy_from_slice(&i16::MIN.to_le_bytes());
    let e = message(read(&header, &gap, "ABP", Quantity::Pressure));
    assert!(e.contains("sample 10") && e.contains("gap"), "{e}");
    read(&header, &gap, "Flow", Quantity::Flow).expect("the other signal has no gap");

    let multi = "multi/2 2 200 2000\nseg1 1000\nseg2 1000\n";
    let e = message(read_signal(multi, |_| None, "ABP", Quantity::Pressure));
    assert!(e.contains("multi-segment"), "{e}");

    let e = message(read(
        "rec 1 200 10\nrec.dat 16x2 100/mmHg 0 0 0 0 0 ABP\n",
        &[0; 40],
        "ABP",
        Quantity::Pressure,
    ));
    assert!(e.contains("2 samples per frame"), "{e}");

    let e = message(read("no header at all", &dat, "ABP", Quantity::Pressure));
    assert!(e.contains("header cannot be read"), "{e}");
}

/// kPa and the flow units other than L/min convert as their definitions say.
#[test]
fn units_convert_to_mmhg_and_ml_per_s() {
    let (header, dat) = record("pig16");
    let base = read(&header, &dat, "ABP", Quantity::Pressure)
        .unwrap()
        .values;
    let kpa = read(
        &header.replace("mmHg", "kPa"),
        &dat,
        "ABP",
        Quantity::Pressure,
    )
    .unwrap();
    let base_q = read(&header, &dat, "Flow", Quantity::Flow).unwrap().values;
    let ml_s = read(
        &header.replace("L/min", "mL/s"),
        &dat,
        "Flow",
        Quantity::Flow,
    )
    .unwrap();
    let ml_min = read(
        &header.replace("L/min", "mL/min"),
        &dat,
        "Flow",
        Quantity::Flow,
    )
    .unwrap();
    for k in 0..base.len() {
        assert!((kpa.values[k] - base[k] * 760.0 / 101.325).abs() < 1e-9);
        // The same stored numbers read as mL/s are 60/1000 of their L/min reading.
        assert!((ml_s.values[k] - base_q[k] * 60.0 / 1000.0).abs() < 1e-9);
        assert!((ml_min.values[k] - base_q[k] / 1000.0).abs() < 1e-9);
    }
}
