//! Acceptance of the estimation: parameter recovery from synthetic data.

use hemotwin::fit::estimate::{
    EstimationOptions, StartScheme, default_fit_options, estimate, fit_from, thesis_fit_options,
};
use hemotwin::fit::problem::JacobianMethod;
use hemotwin::fit::setup::{paper1_bounds, paper1_reference, paper2_free};
use hemotwin::fit::{
    CostFunction, FitSpec, Noise, Scales, synthetic_measurement, synthetic_target,
};
use hemotwin::model::{Circulation, ParamName, Params};

const NINE: [ParamName; 9] = [
    ParamName::CAo,
    ParamName::CSv,
    ParamName::EMax,
    ParamName::EMin,
    ParamName::RMv,
    ParamName::RSys,
    ParamName::TPeak,
    ParamName::VTot,
    ParamName::ZAo,
];

/// Paper 1's set-up: Table B.6 bounds, the parameters not estimated at their true values.
fn waveform_spec(circulation: Circulation, free: &[ParamName], noise: Noise) -> FitSpec {
    let truth = Params::PAPER1_TRUE;
    FitSpec {
        circulation,
        free: paper1_bounds(free),
        base: truth,
        cost: CostFunction::Waveforms,
        scales: Scales::default(),
        target: synthetic_target(circulation, &truth, 100, noise).unwrap(),
    }
}

fn percent_error(estimate: f64, truth: f64) -> f64 {
    100.0 * (estimate - truth).abs() / truth
}

#[test]
fn fit_recovers_all_nine_closed_loop_parameters_from_noiseless_waveforms() {
    let spec = waveform_spec(Circulation::Closed, &NINE, Noise::NONE);
    // The thesis' procedure (finite differences, tolerances 2.3e-16) and hemotwin's
    // default (exact Jacobian, tolerances 1e-10) both recover the truth.
    for (trf, jacobian) in [
        (thesis_fit_options(), JacobianMethod::FiniteDifference),
        (default_fit_options(), JacobianMethod::Exact),
    ] {
        let opts = EstimationOptions {
            scheme: StartScheme::paper1(6, paper1_reference()),
            seed: 112233,
            trf,
            jacobian,
            ..Default::default()
        };
        let est = estimate(&spec, &opts, &hemotwin::progress::Progress::none()).unwrap();
        for name in NINE {
            let err = percent_error(est.params.get(name), Params::PAPER1_TRUE.get(name));
            assert!(
                err < 1e-3,
                "{jacobian:?} {name}: error {err:.2e} % (estimate {})",
                est.params.get(name)
            );
        }
    }
}

#[test]
fn fit_recovers_the_five_open_loop_parameters_from_noiseless_waveforms() {
    let free = paper2_free(Circulation::Open);
    let spec = waveform_spec(Circulation::Open, &free, Noise::NONE);
    let opts = EstimationOptions {
        scheme: StartScheme::paper1(6, paper1_reference()),
        seed: 112233,
        trf: thesis_fit_options(),
        jacobian: JacobianMethod::FiniteDifference,
        ..Default::default()
    };
    let est = estimate(&spec, &opts, &hemotwin::progress::Progress::none()).unwrap();
    for name in free {
        let err = percent_error(est.params.get(name), Params::PAPER1_TRUE.get(name));
        assert!(err < 1e-3, "{name}: error {err:.2e} %");
    }
}

#[test]
fn the_four_most_sensitive_parameters_survive_five_percent_noise() {
    // Paper 1 case IX, SSRM subset of four (the five least sensitive parameters fixed at
    // their true values): one fit per noise draw from the Table B.6 sampling values.
    let draws = 8;
    let sensitive = [
        ParamName::VTot,
        ParamName::EMax,
        ParamName::CAo,
        ParamName::RSys,
    ];
    let mut mape = [0.0; 4];
    for seed in 0..draws {
        let spec = waveform_spec(
            Circulation::Closed,
            &sensitive,
            Noise {
                sd: 0.05,
                seed: 87654321 + seed,
            },
        );
        let start = spec.vector_of(&paper1_reference());
        let (fit, _) = fit_from(
            &spec,
            100,
            &start,
            &default_fit_options(),
            JacobianMethod::Exact,
            1,
        );
        assert!(fit.error.is_none(), "draw {seed}: {:?}", fit.error);
        let est = spec.params_at(&fit.x);
        for (k, name) in sensitive.iter().enumerate() {
            mape[k] += percent_error(est.get(*name), Params::PAPER1_TRUE.get(*name)) / draws as f64;
        }
    }
    for (name, m) in sensitive.iter().zip(mape) {
        eprintln!("{name}: MAPE {m:.2} %");
        assert!(m < 10.0, "{name}: mean absolute percentage error {m:.2} %");
    }
}

#[test]
fn paper2_measurement_cost_round_trip_recovers_resistance_compliance_and_elastance() {
    let truth = Params {
        r_mv: 0.02,
        e_min: 0.055,
        ..Params::PAPER1_TRUE
    };
    for circulation in [Circulation::Closed, Circulation::Open] {
        let m = synthetic_measurement(circulation, &truth, 100, Noise::NONE, 175.0, 75.0).unwrap();
        let spec = m.paper2_spec(circulation).unwrap();
        let est = estimate(
            &spec,
            &EstimationOptions::default(),
            &hemotwin::progress::Progress::none(),
        )
        .unwrap();
        assert_eq!(est.fits.len(), 50);
        assert!(!est.kept.is_empty() && est.kept.iter().all(|&i| i >= 30));
        for (name, limit) in [
            (ParamName::RSys, 2.0),
            (ParamName::CAo, 2.0),
            (ParamName::EMax, 5.0),
        ] {
            let err = percent_error(est.params.get(name), truth.get(name));
            assert!(
                err < limit,
                "{circulation} {name}: error {err:.2} % ≥ {limit} %"
            );
        }
    }
}

#[test]
fn estimation_is_reproducible_for_a_seed_and_differs_across_seeds() {
    let truth = Params {
        r_mv: 0.02,
        e_min: 0.055,
        ..Params::PAPER1_TRUE
    };
    let m = synthetic_measurement(
        Circulation::Open,
        &truth,
        50,
        Noise { sd: 0.05, seed: 7 },
        170.0,
        70.0,
    )
    .unwrap();
    let spec = m.paper2_spec(Circulation::Open).unwrap();
    let opts = |seed| EstimationOptions {
        scheme: StartScheme::Paper2 {
            first: 6,
            second: 4,
            spread: 0.1,
        },
        seed,
        ..Default::default()
    };
    let a = estimate(&spec, &opts(1), &hemotwin::progress::Progress::none()).unwrap();
    let b = estimate(&spec, &opts(1), &hemotwin::progress::Progress::none()).unwrap();
    let c = estimate(&spec, &opts(2), &hemotwin::progress::Progress::none()).unwrap();
    assert_eq!(a, b);
    assert_ne!(a.fits[0].start, c.fits[0].start);
}
