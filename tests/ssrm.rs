//! The stepwise subset reduction method reproduces paper 1's findings (section 3.3):
//! noiseless waveforms recover every subset, clinical indices only the four most
//! sensitive parameters, 5 % noise leaves the four most sensitive within ~10 %, and
//! parameters fixed at wrong values bias the rest.

use hemotwin::analysis::ssrm::{Scenario, SsrmReport, SsrmSetup, ssrm};
use hemotwin::model::ParamName;

fn run(scenario: Scenario) -> SsrmReport {
    ssrm(
        &SsrmSetup::paper1(scenario, 8),
        &hemotwin::progress::Progress::none(),
    )
    .unwrap()
}

fn worst(report: &SsrmReport, n: usize) -> f64 {
    let subset = report.subsets.iter().find(|s| s.free.len() == n).unwrap();
    subset.parameters.iter().map(|p| p.mape).fold(0.0, f64::max)
}

fn mape(report: &SsrmReport, n: usize, name: ParamName) -> f64 {
    let subset = report.subsets.iter().find(|s| s.free.len() == n).unwrap();
    subset
        .parameters
        .iter()
        .find(|p| p.name == name)
        .unwrap()
        .mape
}

#[test]
fn noiseless_waveforms_recover_every_subset() {
    let r = run(Scenario::II);
    assert_eq!(r.subsets.len(), 9);
    assert_eq!(r.subsets[0].free.len(), 9);
    assert_eq!(r.subsets[8].free, vec![ParamName::VTot]);
    for s in &r.subsets {
        assert!(s.kept >= 1 && s.kept <= s.fits);
        assert!(worst(&r, s.free.len()) < 1e-3, "{:?}", s);
    }
}

#[test]
fn clinical_indices_recover_only_the_four_most_sensitive() {
    let r = run(Scenario::I);
    for n in 1..=4 {
        assert!(worst(&r, n) < 1e-3, "subset of {n}: {}", worst(&r, n));
    }
    assert!(
        worst(&r, 9) > 10.0,
        "all nine from five indices: {}",
        worst(&r, 9)
    );
}

#[test]
fn with_noise_the_four_most_sensitive_stay_near_ten_percent_and_wrong_fixed_values_bias() {
    let noisy = run(Scenario::IV);
    assert!(worst(&noisy, 4) < 10.0, "{}", worst(&noisy, 4));
    assert!(mape(&noisy, 9, ParamName::EMin) > 50.0);
    let biased = run(Scenario::X);
    // The same data; only the values of the parameters left out differ (+30 %).
    assert_eq!(
        mape(&biased, 9, ParamName::VTot),
        mape(&noisy, 9, ParamName::VTot)
    );
    assert!(
        mape(&biased, 4, ParamName::EMax) > 5.0 * mape(&noisy, 4, ParamName::EMax),
        "E_max with the rest at +30 %: {} against {}",
        mape(&biased, 4, ParamName::EMax),
        mape(&noisy, 4, ParamName::EMax)
    );
}

#[test]
fn scenarios_fixing_a_parameter_never_estimate_it_and_ix_draws_noise_per_fit() {
    let r = run(Scenario::VII);
    assert_eq!(r.subsets.len(), 8);
    assert!(
        r.subsets
            .iter()
            .all(|s| !s.free.contains(&ParamName::TPeak))
    );
    let ix = run(Scenario::IX);
    assert!(ix.scenario.noise_per_fit);
    assert!(ix.subsets.iter().all(|s| s.fits == 8));
    // Different noise per fit: the kept estimates of V_tot alone differ.
    let v = ix.subsets.last().unwrap();
    assert!(v.parameters[0].ape_sd > 0.0, "{v:?}");
    assert!("viii".parse::<Scenario>() == Ok(Scenario::VIII) && "XI".parse::<Scenario>().is_err());
}
