//! The cost functions' residual vectors.

use hemotwin::fit::cost::{CostFunction, Scales, Target, residuals, target_from};
use hemotwin::model::{Alignment, Circulation, Params, Sampling, SimulationOptions, simulate};

fn sim(circulation: Circulation, n: usize) -> hemotwin::model::Simulation {
    let opts = SimulationOptions {
        sampling: Sampling::Uniform(n),
        alignment: Alignment::ValveOpening,
        ..Default::default()
    };
    simulate(circulation, &Params::PAPER1_TRUE, &opts).unwrap()
}

#[test]
fn every_cost_vanishes_on_the_models_own_data() {
    let s = sim(Circulation::Closed, 50);
    let target = target_from(&s);
    for cost in [
        CostFunction::ClinicalIndices,
        CostFunction::Waveforms,
        CostFunction::ClinicalIndicesVenous,
        CostFunction::WaveformsVenous,
    ] {
        let r = residuals(&cost, &Scales::default(), &target, &s);
        assert!(r.iter().all(|v| v.abs() < 1e-12), "{cost:?}: {r:?}");
        assert!(target.check(&cost).is_ok());
    }
}

#[test]
fn residual_lengths_follow_the_cost_definitions() {
    let n = 40;
    let s = sim(Circulation::Closed, n);
    let t = target_from(&s);
    let len = |c: CostFunction| residuals(&c, &Scales::default(), &t, &s).len();
    assert_eq!(len(CostFunction::ClinicalIndices), 5);
    assert_eq!(len(CostFunction::ClinicalIndicesVenous), 7);
    assert_eq!(len(CostFunction::Waveforms), 2 * n);
    assert_eq!(len(CostFunction::WaveformsVenous), 3 * n);
    assert_eq!(len(CostFunction::PAPER2), 2 * n + 4);
    let open = sim(Circulation::Open, n);
    let t_open = target_from(&open);
    assert_eq!(
        residuals(&CostFunction::PAPER2, &Scales::default(), &t_open, &open).len(),
        2 * n + 3,
        "no MVP term in the open loop"
    );
}

#[test]
fn measurement_cost_weighs_cuff_terms_by_seven_and_a_half_n_over_forty() {
    let n = 80;
    let s = sim(Circulation::Closed, n);
    let mut t = target_from(&s);
    let k = Scales::default();
    // Offsets of 3 mmHg systolic, 2 mmHg diastolic, 5 mL stroke volume.
    t.p_sys = Some(s.indices.p_sys - 3.0);
    t.p_dia = Some(s.indices.p_dia + 2.0);
    t.sv = Some(s.indices.sv_volume - 5.0);
    let r = residuals(&CostFunction::PAPER2, &k, &t, &s);
    let sqrt_w = 7.5 * n as f64 / 40.0;
    approx::assert_relative_eq!(r[2 * n], sqrt_w * 3.0 / k.k_psys, max_relative = 1e-12);
    approx::assert_relative_eq!(r[2 * n + 1], -sqrt_w * 2.0 / k.k_pdia, max_relative = 1e-12);
    approx::assert_relative_eq!(r[2 * n + 2], sqrt_w * 5.0 / k.k_sv, max_relative = 1e-9);
    // (1/9) on squares: the MVP residual is √w/3·(MVP − 6)/K_MVP.
    approx::assert_relative_eq!(
        r[2 * n + 3],
        sqrt_w / 3.0 * (s.indices.mvp - 6.0) / k.k_mvp,
        max_relative = 1e-12
    );
}

#[test]
fn a_target_missing_what_the_cost_needs_is_refused_by_name() {
    let t = Target {
        p_ao: Some(vec![100.0; 30]),
        ..Target::default()
    };
    let err = t.check(&CostFunction::Waveforms).unwrap_err();
    assert!(err.to_string().contains("q_ao"), "{err}");
    let short = Target {
        p_ao: Some(vec![100.0; 10]),
        q_ao: Some(vec![1.0; 10]),
        ..Target::default()
    };
    assert!(
        short
            .check(&CostFunction::Waveforms)
            .unwrap_err()
            .to_string()
            .contains("at least 20")
    );
}
