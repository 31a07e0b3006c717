//! Preprocessing of synthetic multi-cycle recordings made from model output with known
//! parameters: period, rejection, calibration and the fit of the prepared cycle.

use hemotwin::fit::estimate::EstimationOptions;
use hemotwin::fit::fit_visit;
use hemotwin::ingest::cycles::{DetectionSettings, Recording};
use hemotwin::ingest::prepare::{Calibration, CycleMode, PreprocessError, prepare};
use hemotwin::model::{Circulation, Params, Sampling, Simulation, SimulationOptions, simulate};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

fn truth() -> Params {
    Params {
        r_mv: 0.02,
        e_min: 0.055,
        ..Params::PAPER1_TRUE
    }
}

/// The model's periodic cycle, finely sampled from the start of the activation.
fn cycle() -> Simulation {
    let opts = SimulationOptions {
        sampling: Sampling::Uniform(4000),
        ..Default::default()
    };
    simulate(Circulation::Closed, &truth(), &opts).unwrap()
}

/// Periodic interpolation of one sampled cycle at phase φ ∈ [0, 1).
fn at_phase(v: &[f64], phase: f64) -> f64 {
    let n = v.len();
    let x = phase.rem_euclid(1.0) * n as f64;
    let i = x.floor() as usize % n;
    let f = x - x.floor();
    v[i] * (1.0 - f) + v[(i + 1) % n] * f
}

struct Synth {
    /// Relative length change of each cycle.
    stretch: Vec<f64>,
    /// Sampling rate, Hz.
    fs: f64,
    /// Where the recording starts in the first cycle, as a phase.
    start_phase: f64,
    gain: f64,
    offset: f64,
    drift_per_s: f64,
    noise_sd: f64,
    /// Index of a cycle with a motion artefact.
    corrupt: Option<usize>,
}

fn record(wave: &[f64], period: f64, s: &Synth) -> (Recording, Vec<(f64, f64)>) {
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let noise = Normal::new(0.0, s.noise_sd.max(1e-300)).unwrap();
    let mut bounds = Vec::new();
    let mut start = -s.start_phase * period * (1.0 + s.stretch[0]);
    for u in &s.stretch {
        let len = period * (1.0 + u);
        bounds.push((start, start + len));
        start += len;
    }
    let end = start;
    let (mut t, mut values) = (Vec::new(), Vec::new());
    let mut k = 0usize;
    loop {
        let time = k as f64 / s.fs;
        if time >= end {
            break;
        }
        let c = bounds
            .iter()
            .position(|(a, b)| time >= *a && time < *b)
            .unwrap();
        let (a, b) = bounds[c];
        let phase = (time - a) / (b - a);
        let mut v = s.gain * at_phase(wave, phase) + s.offset + s.drift_per_s * time;
        if s.noise_sd > 0.0 {
            v += noise.sample(&mut rng);
        }
        if s.corrupt == Some(c) {
            // A 60 ms bump of 40 mmHg in mid-diastole.
            let centre = a + 0.6 * (b - a);
            v += 40.0 * s.gain * (-((time - centre) / 0.03).powi(2)).exp();
        }
        t.push(time);
        values.push(v);
        k += 1;
    }
    (Recording { t, values }, bounds)
}

fn pressure_synth() -> Synth {
    Synth {
        stretch: vec![
            0.0, 0.05, -0.05, 0.03, -0.03, 0.0, 0.0, 0.05, -0.05, 0.02, -0.02, 0.0, 0.04, -0.04,
            0.0,
        ],
        fs: 500.0,
        start_phase: 0.3,
        gain: 0.6,
        offset: 15.0,
        drift_per_s: 0.4,
        noise_sd: 0.2,
        corrupt: Some(6),
    }
}

fn flow_synth(start_phase: f64, fs: f64) -> Synth {
    Synth {
        stretch: vec![0.0, 0.0, 0.0],
        fs,
        start_phase,
        gain: 0.8,
        offset: 0.0,
        drift_per_s: 0.0,
        noise_sd: 0.0,
        corrupt: None,
    }
}

fn calibration(sim: &Simulation) -> Calibration {
    Calibration {
        abpm_awake: Some((sim.indices.p_sys, sim.indices.p_dia)),
        office: None,
        sv_4d: Some(sim.indices.sv),
        sv_lvot: None,
    }
}

fn estimate(p: &hemotwin::ingest::prepare::Prepared) -> Params {
    let m = hemotwin::upload::from_prepared(p, 175.0, 75.0);
    fit_visit(
        &m,
        Circulation::Open,
        &EstimationOptions::default(),
        &hemotwin::progress::Progress::none(),
    )
    .unwrap()
    .estimate
    .params
}

#[test]
fn a_synthetic_multi_cycle_recording_gives_the_period_drops_the_artefact_and_fits_the_truth() {
    let sim = cycle();
    let period = truth().period;
    let (pressure, bounds) = record(&sim.p_ao, period, &pressure_synth());
    let (flow, _) = record(&sim.q_ao, period, &flow_synth(0.25, 250.0));
    let prepared = prepare(
        &pressure,
        &flow,
        &calibration(&sim),
        CycleMode::Average,
        100,
        &DetectionSettings::default(),
    )
    .unwrap();
    let report = &prepared.report;
    assert!(
        (prepared.period - period).abs() / period < 0.01,
        "period {} vs {period}",
        prepared.period
    );
    let (a, b) = bounds[6];
    let artefact = a + 0.6 * (b - a);
    for beat in report.pressure_beats.iter().filter(|b| b.dropped.is_none()) {
        assert!(
            !(beat.onset..beat.end).contains(&artefact),
            "the artefact beat was kept: {beat:?}"
        );
    }
    assert!(
        report.pressure_beats.iter().any(|b| b.dropped.is_some()),
        "{report:?}"
    );
    assert!(report.pressure_beats_used >= 10);
    approx::assert_relative_eq!(prepared.sbp, sim.indices.p_sys, max_relative = 1e-12);
    approx::assert_relative_eq!(prepared.sv, sim.indices.sv, max_relative = 1e-12);
    assert!(report.fallbacks.is_empty(), "{:?}", report.fallbacks);
    // The open loop fits the closed loop's waveforms well enough for R_sys and C_ao; the
    // truth's are those of the closed-loop data.
    let closed = fit_visit(
        &hemotwin::upload::from_prepared(&prepared, 175.0, 75.0),
        Circulation::Closed,
        &EstimationOptions::default(),
        &hemotwin::progress::Progress::none(),
    )
    .unwrap()
    .estimate
    .params;
    for (name, est, want) in [
        ("r_sys", closed.r_sys, truth().r_sys),
        ("c_ao", closed.c_ao, truth().c_ao),
    ] {
        let err = 100.0 * (est - want).abs() / want;
        assert!(err < 3.0, "{name}: {est} vs {want} ({err:.2} %)");
    }
}

#[test]
fn misaligned_flow_at_another_rate_gives_the_same_estimate_as_aligned_flow() {
    let sim = cycle();
    let period = truth().period;
    let mut clean = pressure_synth();
    clean.corrupt = None;
    let (pressure, _) = record(&sim.p_ao, period, &clean);
    let start = |fs| record(&sim.q_ao, period, &flow_synth(0.0, fs)).0;
    let shifted = |fs| record(&sim.q_ao, period, &flow_synth(0.25, fs)).0;
    let settings = DetectionSettings::default();
    let aligned = prepare(
        &pressure,
        &start(500.0),
        &calibration(&sim),
        CycleMode::Average,
        100,
        &settings,
    )
    .unwrap();
    let misaligned = prepare(
        &pressure,
        &shifted(200.0),
        &calibration(&sim),
        CycleMode::Average,
        100,
        &settings,
    )
    .unwrap();
    let (a, b) = (estimate(&aligned), estimate(&misaligned));
    for (name, x, y) in [
        ("r_sys", a.r_sys, b.r_sys),
        ("c_ao", a.c_ao, b.c_ao),
        ("e_max", a.e_max, b.e_max),
    ] {
        assert!(
            (x - y).abs() / x < 0.01,
            "{name}: aligned {x} vs misaligned {y}"
        );
    }
}

#[test]
fn bad_recordings_are_refused_with_the_reason() {
    let sim = cycle();
    let period = truth().period;
    let (flow, _) = record(&sim.q_ao, period, &flow_synth(0.0, 250.0));
    let (pressure, _) = record(&sim.p_ao, period, &pressure_synth());
    let settings = DetectionSettings::default();
    let cal = calibration(&sim);
    let run =
        |p: &Recording, q: &Recording| prepare(p, q, &cal, CycleMode::Average, 100, &settings);
    let flat = Recording {
        t: pressure.t.clone(),
        values: vec![90.0; pressure.t.len()],
    };
    assert!(matches!(
        run(&flat, &flow),
        Err(PreprocessError::Pressure(_))
    ));
    let nan = Recording {
        t: pressure.t.clone(),
        values: vec![f64::NAN; pressure.t.len()],
    };
    assert!(matches!(
        run(&nan, &flow),
        Err(PreprocessError::Pressure(_))
    ));
    let short = Recording {
        t: pressure.t[..600].to_vec(),
        values: pressure.values[..600].to_vec(),
    };
    let err = run(&short, &flow).unwrap_err();
    assert!(err.to_string().contains("fewer than two"), "{err}");
    let backwards = Recording {
        t: flow.t.clone(),
        values: flow.values.iter().map(|q| -q - 1.0).collect(),
    };
    let err = run(&pressure, &backwards).unwrap_err();
    assert!(err.to_string().contains("no forward"), "{err}");
}

#[test]
fn fallbacks_are_recorded_when_preferred_calibrations_are_missing() {
    let sim = cycle();
    let period = truth().period;
    let (pressure, _) = record(&sim.p_ao, period, &pressure_synth());
    let (flow, _) = record(&sim.q_ao, period, &flow_synth(0.0, 250.0));
    let cal = Calibration {
        abpm_awake: None,
        office: Some((sim.indices.p_sys, sim.indices.p_dia)),
        sv_4d: None,
        sv_lvot: Some(sim.indices.sv),
    };
    let p = prepare(
        &pressure,
        &flow,
        &cal,
        CycleMode::FirstClean,
        100,
        &DetectionSettings::default(),
    )
    .unwrap();
    // The two recordings were not made together, so no pressure beat starts with the
    // flow cycle: that fallback is reported too.
    let f = &p.report.fallbacks;
    assert_eq!(f.len(), 3, "{f:?}");
    assert!(
        f[0].contains("no clean beat starts with the flow cycle"),
        "{f:?}"
    );
    assert!(f[1].contains("office"), "{f:?}");
    assert!(f[2].contains("LVOT"), "{f:?}");
    assert_eq!(p.report.pressure_beats_used, 1);
}
