//! Cycle detection on measured recordings (`../shared/data/real`, read by path). The
//! tests skip when the folder is absent, except under CI, where its absence fails.

use hemotwin::ingest::cycles::{DetectionSettings, DropReason, Recording, find_cycles};
use std::path::PathBuf;

fn data_dir() -> Option<PathBuf> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/real");
    if dir.is_dir() {
        Some(dir)
    } else if std::env::var_os("CI").is_some() {
        panic!("{} is missing under CI", dir.display());
    } else {
        eprintln!("skipping: {} is absent", dir.display());
        None
    }
}

/// Columns of a CSV with a header; empty cells are NaN.
fn columns(path: &PathBuf, wanted: &[&str]) -> Vec<Vec<f64>> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let idx: Vec<usize> = wanted
        .iter()
        .map(|w| {
            header
                .iter()
                .position(|h| h == w)
                .unwrap_or_else(|| panic!("no column {w} in {}", path.display()))
        })
        .collect();
    let mut out = vec![Vec::new(); wanted.len()];
    for line in lines.filter(|l| !l.is_empty()) {
        let cells: Vec<&str> = line.split(',').collect();
        for (k, &i) in idx.iter().enumerate() {
            out[k].push(
                cells
                    .get(i)
                    .and_then(|c| c.trim().parse().ok())
                    .unwrap_or(f64::NAN),
            );
        }
    }
    out
}

fn recording(path: PathBuf, signal: &str) -> Recording {
    let mut c = columns(&path, &["time_s", signal]);
    let values = c.pop().unwrap();
    Recording {
        t: c.pop().unwrap(),
        values,
    }
}

/// Every reference onset (beyond `skip_before` s, where a listed onset may be the record
/// edge) has exactly one detected onset within `tol` s, and every detected onset inside
/// the referenced span belongs to one reference onset.
fn assert_one_to_one(name: &str, detected: &[f64], reference: &[f64], tol: f64, skip_before: f64) {
    let reference: Vec<f64> = reference
        .iter()
        .copied()
        .filter(|t| *t >= skip_before)
        .collect();
    assert!(!reference.is_empty());
    let mut worst = 0.0f64;
    for r in &reference {
        let near: Vec<f64> = detected
            .iter()
            .copied()
            .filter(|d| (d - r).abs() <= tol)
            .collect();
        assert_eq!(
            near.len(),
            1,
            "{name}: reference onset {r:.3} s has {} detected onsets within {tol} s: {near:?}",
            near.len()
        );
        worst = worst.max((near[0] - r).abs());
    }
    let (first, last) = (reference[0] - tol, reference[reference.len() - 1] + tol);
    for d in detected.iter().filter(|d| **d >= first && **d <= last) {
        assert!(
            reference.iter().any(|r| (d - r).abs() <= tol),
            "{name}: detected onset {d:.3} s matches no reference onset"
        );
    }
    eprintln!(
        "{name}: {} onsets, worst |Δt| = {:.1} ms",
        reference.len(),
        worst * 1e3
    );
}

#[test]
fn onsets_match_the_hand_annotated_feet_within_20_ms() {
    let Some(dir) = data_dir() else { return };
    let d = dir.join("finger_bp_autonomic_aging");
    let rec = recording(d.join("aac0027_first10s_bp_1000Hz.csv"), "bp_mmHg");
    let manual = columns(&d.join("aac0027_manual_fiducials.csv"), &["onset_time_s"]).remove(0);
    let cycles = find_cycles(&rec, &DetectionSettings::default()).unwrap();
    assert_one_to_one("autonomic aging 0027", &cycles.onsets, &manual, 0.020, 0.0);
    assert!(
        (cycles.period - 0.8).abs() < 0.1,
        "period {}",
        cycles.period
    );
}

#[test]
fn onsets_match_the_listed_onsets_of_finger_cuff_recordings() {
    let Some(dir) = data_dir() else { return };
    for subject in ["subject5", "subject8"] {
        let d = dir.join("finger_bp_cnap");
        let rec = recording(
            d.join(format!("{subject}_rest_first20s_1000Hz.csv")),
            "finger_bp_mmHg",
        );
        let listed = columns(
            &d.join(format!("{subject}_rest_0-20s_beat_onsets.csv")),
            &["onset_time_s"],
        )
        .remove(0);
        let cycles = find_cycles(&rec, &DetectionSettings::default()).unwrap();
        // The first listed onset of subject 5 is the record edge (t = 0).
        assert_one_to_one(subject, &cycles.onsets, &listed, 0.060, 0.1);
    }
}

#[test]
fn onsets_match_the_listed_onsets_of_icu_arterial_lines() {
    let Some(dir) = data_dir() else { return };
    let d = dir.join("icu_abp_mimic");
    let rec = recording(d.join("mimicdb041_abp_pap_125Hz.csv"), "abp_mmHg");
    let listed = columns(&d.join("mimicdb041_abp_beat_onsets.csv"), &["onset_time_s"]).remove(0);
    let cycles = find_cycles(&rec, &DetectionSettings::default()).unwrap();
    assert_one_to_one("mimicdb 041", &cycles.onsets, &listed, 0.060, 0.1);

    let rec = recording(d.join("mixedsignals_abp_124.945Hz.csv"), "abp_mmHg");
    let listed = columns(
        &d.join("mixedsignals_abp_beat_onsets.csv"),
        &["onset_time_s"],
    )
    .remove(0);
    let cycles = find_cycles(&rec, &DetectionSettings::default()).unwrap();
    assert_one_to_one("mixedsignals", &cycles.onsets, &listed, 0.060, 1.6);
    // Ectopic beats and pauses (RR 0.49–1.17 s) are dropped as period outliers.
    let outliers = cycles
        .beats
        .iter()
        .filter(|b| matches!(b.dropped, Some(DropReason::PeriodOutlier { .. })))
        .count();
    assert!(outliers >= 2, "{outliers} period outliers dropped");
    assert!(cycles.kept().count() > 300);
    for b in cycles.kept() {
        assert!(((b.end - b.onset) / cycles.period - 1.0).abs() <= 0.2);
    }
}

#[test]
fn onsets_match_the_beat_starts_of_the_pig_aortic_recording() {
    let Some(dir) = data_dir() else { return };
    let d = dir.join("pig_invivo_aortic_pq");
    let rec = recording(
        d.join("aortic_pressure_flow_all.csv"),
        "aortic_pressure_mmHg",
    );
    let listed = columns(&d.join("beats/beats_summary.csv"), &["start_time_s"]).remove(0);
    let cycles = find_cycles(&rec, &DetectionSettings::default()).unwrap();
    assert_one_to_one("pig aortic", &cycles.onsets, &listed, 0.060, 0.1);
    assert!(
        (cycles.period - 0.85).abs() < 0.05,
        "period {}",
        cycles.period
    );
}

/// The radial-to-aortic transfer on an ICU arterial line (about 160/95 mmHg, 104 beats
/// per minute; a peripheral catheter): every beat's central systolic pressure lies
/// below the peripheral one, by an amount within the range the literature reports for
/// the radial artery — Karamanoglu et al. 1993 found radial systolic pressure 20.4 ±
/// 2.6 mmHg above the aortic; McEniery et al. 2008 (ACCT II) found brachial-to-aortic
/// amplification of 8–11 mmHg even beyond 80 years, the radial one being larger still —
/// while mean and diastolic pressure are kept.
#[test]
fn the_transfer_lowers_systolic_pressure_of_an_icu_line_by_the_published_amplification() {
    use hemotwin::ingest::transfer::{Transfer, to_aortic};
    let Some(dir) = data_dir() else { return };
    let rec = recording(
        dir.join("icu_abp_mimic/mixedsignals_abp_124.945Hz.csv"),
        "abp_mmHg",
    );
    let cycles = find_cycles(&rec, &DetectionSettings::default()).unwrap();
    let mut lowered: Vec<f64> = Vec::new();
    for beat in cycles.kept() {
        let length = beat.end - beat.onset;
        let cycle: Vec<f64> = (0..100)
            .map(|k| rec.at(beat.onset + length * k as f64 / 100.0))
            .collect();
        let (central, report) = to_aortic(Transfer::RadialToAortic, &cycle, length);
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        assert!((mean(&central) - mean(&cycle)).abs() < 1e-9);
        let low = central.iter().copied().fold(f64::INFINITY, f64::min);
        assert!((low - report.peripheral_dbp).abs() < 1e-9);
        assert!(report.central_sbp < report.peripheral_sbp, "{report:?}");
        lowered.push(report.peripheral_sbp - report.central_sbp);
    }
    lowered.sort_by(f64::total_cmp);
    let median = lowered[lowered.len() / 2];
    assert!(lowered.len() > 300);
    eprintln!(
        "median lowering {median:.2} mmHg over {} beats",
        lowered.len()
    );
    assert!(
        (8.0..=30.0).contains(&median),
        "central SBP {median:.1} mmHg below the radial (median of {} beats)",
        lowered.len()
    );
}
