//! What a user can trust in an estimate: fits that converge on measured and synthetic
//! data (the pig recording is read from `../shared/data/real` by path, as in
//! `ingest_real.rs`), bound hits, intervals whose coverage is measured over seeded noise
//! draws, rank deficiency, and the sensitivity to the pressure–flow alignment.

use hemotwin::fit::estimate::{EstimationOptions, default_fit_options, fit_from};
use hemotwin::fit::problem::JacobianMethod;
use hemotwin::fit::uncertainty::{
    BoundSide, NoiseModel, RowNoise, from_jacobian, local_uncertainty,
};
use hemotwin::fit::visit::VisitFit;
use hemotwin::fit::{CuffErrors, Measurement, Noise, fit_visit, synthetic_measurement};
use hemotwin::model::{Circulation, ParamName, Params, simulate};
use nalgebra::DVector;
use rayon::prelude::*;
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
            let fit = fit_visit(&m, circulation, &EstimationOptions::default()).unwrap();
            assert_converged(&format!("{name}, {circulation}"), &fit);
            if circulation == Circulation::Closed {
                // Both visits drive C_sv to its upper bound: it must say so.
                assert_eq!(
                    bound_of(&fit, ParamName::CSv),
                    Some(BoundSide::Upper),
                    "{name}"
                );
            }
        }
    }
}

/// A synthetic visit with 2 % noise from `params`, and its fit.
fn fit_synthetic(params: &Params, circulation: Circulation) -> VisitFit {
    let noise = Noise { sd: 0.02, seed: 5 };
    let m = synthetic_measurement(circulation, params, 100, noise, 178.0, 80.0).unwrap();
    fit_visit(&m, circulation, &EstimationOptions::default()).unwrap()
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
    let fit = fit_visit(&m, Circulation::Open, &opts).unwrap();
    let c = &fit.convergence;
    assert!(!c.converged, "{c:?}");
    assert_eq!(c.kept_converged, 0, "{c:?}");
    assert!(c.reasons[0].contains("evaluation budget"), "{c:?}");
}

/// Coverage of the 95 % intervals, measured: an open-loop visit with Gaussian noise of 2 %
/// of each residual's scale (pressure samples 2 mmHg, flow samples 10 mL/s; SBP, DBP and
/// SV 2 % of K/√w, stated as their cuff errors), independent residuals as the intervals
/// assume; 240 seeded draws, each fitted from the truth.
#[test]
fn the_95_percent_intervals_cover_the_truth_in_90_to_99_percent_of_noise_draws() {
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};
    let p = Params {
        v_tot: None,
        c_sv: None,
        ..truth()
    };
    let exact =
        synthetic_measurement(Circulation::Open, &p, 100, Noise::NONE, 178.0, 80.0).unwrap();
    let spec0 = exact.paper2_spec(Circulation::Open).unwrap();
    let k = spec0.scales;
    let sqrt_w = 7.5 * 100.0 / 40.0;
    let sigma = 0.02;
    let names = [ParamName::RSys, ParamName::CAo, ParamName::EMax];
    let draws = 240u64;
    let covered: Vec<[bool; 3]> = (0..draws)
        .into_par_iter()
        .map(|seed| {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1000 + seed);
            let normal = Normal::new(0.0, sigma).unwrap();
            let mut noise = |scale: f64| scale * normal.sample(&mut rng);
            let m = Measurement {
                pressure: exact.pressure.iter().map(|v| v + noise(k.k_p)).collect(),
                flow: exact.flow.iter().map(|v| v + noise(k.k_q)).collect(),
                sbp: exact.sbp + noise(k.k_psys / sqrt_w),
                dbp: exact.dbp + noise(k.k_pdia / sqrt_w),
                sv: exact.sv + noise(k.k_sv / sqrt_w),
                cuff_sd: Some(CuffErrors {
                    sbp: sigma * k.k_psys / sqrt_w,
                    dbp: sigma * k.k_pdia / sqrt_w,
                    sv: sigma * k.k_sv / sqrt_w,
                }),
                ..exact.clone()
            };
            let spec = m.paper2_spec(Circulation::Open).unwrap();
            let start = spec.vector_of(&p);
            let (fit, _) = fit_from(
                &spec,
                100,
                &start,
                &default_fit_options(),
                JacobianMethod::Exact,
                1,
            );
            assert!(fit.termination.is_some_and(|t| t.converged()), "{fit:?}");
            let u = local_uncertainty(&spec, 100, &fit.x, &NoiseModel::Cuff(m.cuff_sd.unwrap()))
                .unwrap();
            names.map(|name| {
                let q = u.parameters.iter().find(|q| q.name == name).unwrap();
                let ci = q.ci95.expect("identifiable");
                (ci[0]..=ci[1]).contains(&p.get(name))
            })
        })
        .collect();
    for (k, name) in names.iter().enumerate() {
        let rate = covered.iter().filter(|c| c[k]).count() as f64 / draws as f64;
        eprintln!(
            "coverage of the 95 % interval of {name}: {:.1} %",
            100.0 * rate
        );
        assert!((0.90..=0.99).contains(&rate), "{name}: coverage {rate}");
    }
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
    let rows = [RowNoise::Estimated("cuff"); 3];
    let u = from_jacobian(&spec.free, &x, &DVector::zeros(3), &cuff, &rows);
    assert_eq!(spec.free.len(), 5);
    assert!(u.rank_deficient, "{u:?}");
    assert!(u.rank <= 3);
    assert_eq!(u.not_identifiable.len(), 5 - u.rank);
    assert!(u.condition_number.is_none());
    assert!(
        u.parameters.iter().all(|q| q.se.is_none()),
        "no variance without residual degrees of freedom"
    );
    // The full cost identifies all five.
    let full = local_uncertainty(&spec, 100, &x, &NoiseModel::Cuff(CuffErrors::DEFAULT)).unwrap();
    assert!(!full.rank_deficient, "{full:?}");
    assert_eq!(full.identifiable.len(), 5);
}

#[test]
fn the_alignment_check_shows_which_estimates_hinge_on_the_flow_timing() {
    let Some(m) = pig() else {
        return;
    };
    let fit = fit_visit(&m, Circulation::Open, &EstimationOptions::default()).unwrap();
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
