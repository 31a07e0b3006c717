//! What a user can trust in an estimate: fits that converge on measured and synthetic
//! data (the pig recording is read from `../shared/data/real` by path, as in
//! `ingest_real.rs`), bound hits, rank deficiency, and the sensitivity to the
//! pressure–flow alignment. The intervals' coverage is measured in `coverage.rs`.

use hemotwin::fit::determination::Determination;
use hemotwin::fit::estimate::EstimationOptions;
use hemotwin::fit::uncertainty::{BoundSide, from_jacobian, local_uncertainty};
use hemotwin::fit::visit::VisitFit;
use hemotwin::fit::{Measurement, Noise, fit_visit, synthetic_measurement};
use hemotwin::model::{Circulation, ParamName, Params, simulate};
use nalgebra::DVector;
use std::path::PathBuf;

fn shared(path: &str) -> Option<PathBuf> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../shared")
        .join(path);
    if p.exists() {
        Some(p)
    } else {
        assert!(
            std::env::var_os("CI").is_none(),
            "{} is missing under CI",
            p.display()
        );
        eprintln!("skipping: {} is absent", p.display());
        None
    }
}

/// The pig's aortic beat (see `hemotwin::bench::pig_visit`), or a skip outside CI.
fn pig() -> Option<Measurement> {
    shared("data/real/pig_invivo_aortic_pq/aortic_pressure_flow_all.csv")?;
    Some(hemotwin::bench::pig_visit().expect("the pig recording prepares"))
}

fn truth() -> Params {
    Params {
        r_mv: 0.02,
        e_min: 0.055,
        ..Params::PAPER1_TRUE
    }
}

/// The convergence criteria of a trustworthy visit fit, with a message naming the case.
fn assert_converged(case: &str, fit: &VisitFit) {
    let c = &fit.convergence;
    eprintln!(
        "{case}: {}/{} fits on a tolerance, kept {} (cost spread {:.1e}), estimate cost excess {:.1e}",
        c.fits_converged, c.fits, c.kept, c.kept_cost_spread, c.estimate_cost_excess
    );
    assert!(
        c.fits_converged as f64 >= 0.95 * c.fits as f64,
        "{case}: {c:?}"
    );
    assert!(c.kept_cost_spread <= 1e-6, "{case}: {c:?}");
    assert!(c.estimate_cost_excess <= 1e-6, "{case}: {c:?}");
    assert!(c.converged && c.reasons.is_empty(), "{case}: {c:?}");
}

fn bound_of(fit: &VisitFit, name: ParamName) -> Option<BoundSide> {
    fit.uncertainty
        .parameters
        .iter()
        .find(|p| p.name == name)
        .unwrap()
        .at_bound
}

#[test]
fn fits_converge_on_the_pig_recording_and_the_example_visit() {
    let mut cases = vec![("example visit", hemotwin::bench::example_visit())];
    if let Some(m) = pig() {
        cases.push(("pig", m));
    }
    for (name, m) in cases {
        for circulation in [Circulation::Open, Circulation::Closed] {
            let fit = fit_visit(
                &m,
                circulation,
                &EstimationOptions::default(),
                &hemotwin::progress::Progress::none(),
            )
            .unwrap();
            assert_converged(&format!("{name}, {circulation}"), &fit);
            // The isolated Windkessel beside it converges on the same beat.
            let wk = fit.windkessel.as_ref().expect("an isolated Windkessel");
            assert!(wk.convergence.converged, "{name}: {:?}", wk.convergence);
            for u in &wk.uncertainty.parameters {
                eprintln!(
                    "{name}, {circulation}: isolated Windkessel {} {:.4} {:?} {:?}; combined {:.4}",
                    u.name,
                    u.estimate,
                    u.ci95,
                    u.determination,
                    fit.estimate.params.get(u.name)
                );
            }
            if circulation == Circulation::Closed {
                // Neither visit determines the venous side: C_sv and V_tot rest on the
                // MVP assumption and must say so. C_sv is not determined; V_tot at most
                // weakly (on the example visit, with its ABPM cuff's 3/2 mmHg, its
                // interval spans just under half the box).
                let c_sv = fit.uncertainty.parameter(ParamName::CSv).unwrap();
                assert_eq!(
                    c_sv.determination,
                    Determination::NotDetermined,
                    "{name}: {c_sv:?}"
                );
                let v_tot = fit.uncertainty.parameter(ParamName::VTot).unwrap();
                assert_ne!(
                    v_tot.determination,
                    Determination::Determined,
                    "{name}: {v_tot:?}"
                );
            }
            // The arterial parameters off their bounds and E_max are determined, at least
            // weakly.
            for u in &fit.uncertainty.parameters {
                if matches!(u.name, ParamName::RSys | ParamName::CAo | ParamName::EMax)
                    && u.at_bound.is_none()
                {
                    assert_ne!(
                        u.determination,
                        Determination::NotDetermined,
                        "{name}: {u:?}"
                    );
                }
            }
        }
    }
}

/// A synthetic visit with 2 % noise from `params`, and its fit.
fn fit_synthetic(params: &Params, circulation: Circulation) -> VisitFit {
    let noise = Noise { sd: 0.02, seed: 5 };
    let m = synthetic_measurement(circulation, params, 100, noise, 178.0, 80.0).unwrap();
    fit_visit(
        &m,
        circulation,
        &EstimationOptions::default(),
        &hemotwin::progress::Progress::none(),
    )
    .unwrap()
}

#[test]
fn fits_converge_and_flag_the_bound_when_the_truth_lies_outside_the_box() {
    // C_ao above its upper bound (3 mL/mmHg), R_sys below its lower bound (0.917/BSA).
    let c_ao = Params {
        c_ao: 4.0,
        ..truth()
    };
    let r_sys = Params {
        r_sys: 0.4,
        ..truth()
    };
    for (params, circulation, name, side) in [
        (c_ao, Circulation::Open, ParamName::CAo, BoundSide::Upper),
        (c_ao, Circulation::Closed, ParamName::CAo, BoundSide::Upper),
        (r_sys, Circulation::Open, ParamName::RSys, BoundSide::Lower),
        (
            r_sys,
            Circulation::Closed,
            ParamName::RSys,
            BoundSide::Lower,
        ),
    ] {
        let fit = fit_synthetic(&params, circulation);
        assert_converged(&format!("{name} outside, {circulation}"), &fit);
        assert_eq!(bound_of(&fit, name), Some(side), "{name}, {circulation}");
        // The cost is smooth in the parameters down to the integrator's rounding, so the
        // kept fits of a synthetic visit that end on the same bound agree to a few 1e-9
        // of the cost (observed ≤ 7e-9). A step-size control with kinks (a bit-pattern
        // power, tried and reverted) put kinks into the cost at the integration
        // tolerance and spread these fits over 5e-7, which the 1e-6 convergence
        // criterion above lets through.
        let spread = fit.convergence.kept_cost_spread;
        assert!(
            spread <= 1e-7,
            "{name} outside, {circulation}: kept-cost spread {spread:e}"
        );
    }
}

/// Fits cut short by the evaluation budget: the report must say the estimate is not a
/// converged optimum, and why.
#[test]
fn a_fit_that_did_not_converge_says_so() {
    let m = synthetic_measurement(
        Circulation::Open,
        &truth(),
        100,
        Noise { sd: 0.02, seed: 5 },
        178.0,
        80.0,
    )
    .unwrap();
    let mut opts = EstimationOptions::default();
    opts.trf.max_nfev = Some(4);
    let fit = fit_visit(
        &m,
        Circulation::Open,
        &opts,
        &hemotwin::progress::Progress::none(),
    )
    .unwrap();
    let c = &fit.convergence;
    assert!(!c.converged, "{c:?}");
    assert_eq!(c.kept_converged, 0, "{c:?}");
    assert!(c.reasons[0].contains("evaluation budget"), "{c:?}");
}

#[test]
fn a_cost_of_only_the_cuff_pressures_and_stroke_volume_is_rank_deficient() {
    let p = Params {
        v_tot: None,
        c_sv: None,
        ..truth()
    };
    let m = synthetic_measurement(Circulation::Open, &p, 100, Noise::NONE, 178.0, 80.0).unwrap();
    let spec = m.paper2_spec(Circulation::Open).unwrap();
    let x = spec.vector_of(&p);
    let mut options = spec.simulation_options(100);
    options.sensitivities = spec.free.iter().map(|b| b.name).collect();
    let sim = simulate(Circulation::Open, &spec.params_at(&x), &options).unwrap();
    let jac = hemotwin::fit::cost::residual_jacobian(&spec.cost, &spec.scales, &sim).unwrap();
    // The paper-2 residuals end with SBP, DBP and SV (no MVP in the open loop).
    let rows = jac.nrows();
    let cuff = jac.rows(rows - 3, 3).into_owned();
    let u = from_jacobian(&spec.free, &x, &DVector::zeros(3), &cuff, None);
    assert_eq!(spec.free.len(), 5);
    assert!(u.rank_deficient, "{u:?}");
    assert!(u.rank <= 3);
    assert_eq!(u.not_locally_identifiable.len(), 5 - u.rank);
    assert!(u.condition_number.is_none());
    assert!(
        u.parameters.iter().all(|q| q.se.is_none()),
        "no variance without residual degrees of freedom"
    );
    // The full cost identifies all five.
    let likelihood = m
        .likelihood_spec(Circulation::Open, m.initial_noise())
        .unwrap();
    let full = local_uncertainty(&likelihood, 100, &x).unwrap();
    assert!(!full.rank_deficient, "{full:?}");
    assert_eq!(full.locally_identifiable.len(), 5);
}

#[test]
fn the_alignment_check_shows_which_estimates_hinge_on_the_flow_timing() {
    let Some(m) = pig() else {
        return;
    };
    let fit = fit_visit(
        &m,
        Circulation::Open,
        &EstimationOptions::default(),
        &hemotwin::progress::Progress::none(),
    )
    .unwrap();
    let a = &fit.alignment;
    assert!(a.shift_s >= 0.005 && a.shift_samples >= 1, "{a:?}");
    assert!(a.converged, "{a:?}");
    let moved = |name| {
        let c = a.parameters.iter().find(|c| c.name == name).unwrap();
        c.flow_earlier_pct.abs().max(c.flow_later_pct.abs())
    };
    for name in [
        ParamName::ZAo,
        ParamName::RSys,
        ParamName::CAo,
        ParamName::TPeak,
    ] {
        eprintln!(
            "pig, shift {:.1} ms: {name} moves {:.2} %",
            1e3 * a.shift_s,
            moved(name)
        );
    }
    assert!(
        moved(ParamName::ZAo) > 3.0 * moved(ParamName::RSys),
        "{a:?}"
    );
    assert!(moved(ParamName::RSys) < 2.0, "{a:?}");
}
