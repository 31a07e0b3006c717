//! The exact residual Jacobian of the fits against central finite differences.

use hemotwin::fit::problem::{FitProblem, JacobianMethod};
use hemotwin::fit::trf::{FiniteDifference, LeastSquaresProblem};
use hemotwin::fit::{CostFunction, FitSpec, Measurement, Noise, synthetic_measurement};
use hemotwin::model::{Circulation, Params, Tolerances};
use nalgebra::DVector;
use proptest::prelude::*;

fn measurement(circulation: Circulation) -> Measurement {
    let truth = Params {
        r_mv: 0.02,
        e_min: 0.055,
        ..Params::PAPER1_TRUE
    };
    synthetic_measurement(
        circulation,
        &truth,
        40,
        Noise { sd: 0.03, seed: 3 },
        180.0,
        80.0,
    )
    .unwrap()
}

fn check(spec: &FitSpec, unit: &[f64]) -> Result<(), TestCaseError> {
    let samples = spec.check().unwrap();
    // A point strictly inside the box, 10–90 % of the way along each bound.
    let x: Vec<f64> = spec
        .free
        .iter()
        .zip(unit)
        .map(|(b, u)| b.lower + (0.1 + 0.8 * u) * (b.upper - b.lower))
        .collect();
    let x = DVector::from_vec(x);
    // Tight integrator tolerances keep discretisation noise out of the difference quotients.
    let problem =
        FitProblem::new(spec, samples, JacobianMethod::Exact).with_tolerances(Tolerances {
            rtol: 1e-11,
            atol: 1e-11,
        });
    let Some(f) = problem.residuals(&x) else {
        // Corners where the ventricle does not eject are not differentiable points.
        return Ok(());
    };
    let (lb, ub) = spec.bounds();
    let exact = problem
        .jacobian(&x, &f, (&lb, &ub), FiniteDifference::default())
        .expect("an exact Jacobian where the residuals exist");
    for (j, b) in spec.free.iter().enumerate() {
        let h = 1e-5 * x[j].abs();
        let mut xp = x.clone();
        let mut xm = x.clone();
        xp[j] += h;
        xm[j] -= h;
        // Each from a cold start, as `f` was: a warm-started periodic state differs from
        // a cold one by the steady state's tolerance (~1e-9 of the residuals), which a
        // one-sided difference over h = 1e-5 would read as a kink.
        let cold = |x: &DVector<f64>| {
            FitProblem::new(spec, samples, JacobianMethod::Exact)
                .with_tolerances(Tolerances {
                    rtol: 1e-11,
                    atol: 1e-11,
                })
                .residuals(x)
        };
        let (Some(fp), Some(fm)) = (cold(&xp), cold(&xm)) else {
            return Ok(());
        };
        let numeric = (&fp - &fm) / (2.0 * h);
        let forward = (&fp - &f) / h;
        let backward = (&f - &fm) / h;
        let column = exact.column(j);
        let scale = numeric.amax().max(1e-6);
        // Rows where the residual has a kink at x (a sample exactly at a valve event,
        // where Q_ao = max(0, ·) bends, or an extreme switching samples) show as
        // disagreeing one-sided differences; everywhere else exact and numeric agree.
        let smooth = |r: usize| (forward[r] - backward[r]).abs() <= 1e-3 * scale;
        let (worst_row, worst) = (0..numeric.len())
            .filter(|&r| smooth(r))
            .map(|r| (r, (column[r] - numeric[r]).abs()))
            .fold((0, 0.0), |a, b| if b.1 > a.1 { b } else { a });
        let kinks = (0..numeric.len()).filter(|&r| !smooth(r)).count();
        prop_assert!(kinks <= 2, "{kinks} rows are not smooth in column {j}");
        prop_assert!(
            worst <= 1e-3 * scale,
            "{:?} column {} ({}): worst |exact − numeric| = {worst:.3e} in row {worst_row} of {}, exact {} numeric {}, scale {scale:.3e}",
            spec.cost,
            j,
            b.name,
            numeric.len(),
            column[worst_row],
            numeric[worst_row]
        );
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 24,
        rng_seed: proptest::test_runner::RngSeed::Fixed(20261213),
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    #[test]
    fn exact_jacobian_of_the_closed_loop_measurement_cost_matches_finite_differences(
        unit in proptest::collection::vec(0.0f64..1.0, 7)
    ) {
        let spec = measurement(Circulation::Closed).paper2_spec(Circulation::Closed).unwrap();
        check(&spec, &unit)?;
    }

    #[test]
    fn exact_jacobian_of_every_open_loop_cost_matches_finite_differences(
        unit in proptest::collection::vec(0.0f64..1.0, 5),
        which in 0usize..3,
    ) {
        let m = measurement(Circulation::Open);
        let mut spec = m.paper2_spec(Circulation::Open).unwrap();
        let sim_target = hemotwin::fit::synthetic_target(
            Circulation::Open,
            &spec.params_at(&spec.vector_of(&spec.base)),
            40,
            Noise { sd: 0.02, seed: 9 },
        ).unwrap();
        spec.target = sim_target;
        spec.cost = [CostFunction::Waveforms, CostFunction::ClinicalIndices, CostFunction::PAPER2][which];
        check(&spec, &unit)?;
    }
}
