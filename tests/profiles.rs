//! Profile likelihoods: a parameter the data determine, and an exactly flat direction.

use hemotwin::fit::determination::Determination;
use hemotwin::fit::estimate::{EstimationOptions, default_fit_options, fit_from};
use hemotwin::fit::problem::{FitSpec, JacobianMethod};
use hemotwin::fit::profile::{Identifiability, profiles};
use hemotwin::fit::setup::paper2_bound;
use hemotwin::fit::uncertainty::local_uncertainty;
use hemotwin::fit::visit::fitted_likelihood;
use hemotwin::fit::{CostFunction, Noise, fit_visit, synthetic_measurement};
use hemotwin::model::{Circulation, ParamName, Params};

fn truth() -> Params {
    Params {
        r_mv: 0.02,
        e_min: 0.055,
        v_tot: None,
        c_sv: None,
        ..Params::PAPER1_TRUE
    }
}

#[test]
fn a_noisy_open_loop_visit_has_identifiable_profiles_that_agree_with_the_local_intervals() {
    let m = synthetic_measurement(
        Circulation::Open,
        &truth(),
        100,
        Noise { sd: 0.02, seed: 9 },
        178.0,
        80.0,
    )
    .unwrap();
    let opts = EstimationOptions::default();
    let fit = fit_visit(
        &m,
        Circulation::Open,
        &opts,
        &hemotwin::progress::Progress::none(),
    )
    .unwrap();
    let (spec, x) = fitted_likelihood(
        &m,
        Circulation::Open,
        Some(fit.likelihood.noise),
        &fit.estimate.params,
        &opts,
    )
    .unwrap();
    let p = profiles(
        &spec,
        100,
        &x,
        &default_fit_options(),
        &hemotwin::progress::Progress::none(),
    )
    .unwrap();
    assert!((p.chi2_quantile - 3.841_458_820_694_124).abs() < 1e-9);
    assert_eq!(p.parameters.len(), 5);
    // One likelihood: its curvature gives the local intervals, its rise the profiles.
    assert_eq!(p.sigma2, 1.0);
    let local = local_uncertainty(&spec, 100, &x).unwrap();
    assert_eq!(local.singular_values, fit.uncertainty.singular_values);
    for (a, b) in local.parameters.iter().zip(&fit.uncertainty.parameters) {
        assert_eq!(a.local_ci95, b.local_ci95, "{}", a.name);
    }
    for name in [ParamName::RSys, ParamName::CAo, ParamName::EMax] {
        let q = p.parameters.iter().find(|q| q.name == name).unwrap();
        assert_eq!(
            q.identifiability,
            Identifiability::Identifiable,
            "{name}: {q:?}"
        );
        assert!(
            q.ci95[0] < q.estimate && q.estimate < q.ci95[1],
            "{name}: {:?}",
            q.ci95
        );
        assert!(q.points.len() >= 25);
        assert!(q.points.windows(2).all(|w| w[0].value < w[1].value));
        // The profile has its minimum at the estimate.
        let lowest = q
            .points
            .iter()
            .filter_map(|p| p.cost)
            .fold(f64::INFINITY, f64::min);
        assert!(
            lowest >= p.cost * (1.0 - 1e-6),
            "{name}: {lowest} < {}",
            p.cost
        );
        let wald = local.parameter(name).unwrap().local_ci95.unwrap();
        // The fit's own likelihood-ratio interval and the profile's agree to the
        // profile grid's resolution.
        let reported = fit.uncertainty.parameter(name).unwrap().ci95.unwrap();
        for (a, b) in reported.iter().zip(&q.ci95) {
            assert!(
                (a - b).abs() < 0.05 * (q.ci95[1] - q.ci95[0]),
                "{name}: {reported:?} vs {:?}",
                q.ci95
            );
        }
        let (lr, w) = (q.ci95[1] - q.ci95[0], wald[1] - wald[0]);
        eprintln!(
            "{name}: profile interval {:?} (width {lr:.4}), local {wald:?} (width {w:.4})",
            q.ci95
        );
        // These data are nearly linear over the interval: the two agree within 10 %.
        assert!((lr / w - 1.0).abs() < 0.10, "{name}: {lr} vs {w}");
        let local_label = local.parameter(name).unwrap().determination;
        assert_eq!(q.determination, local_label, "{name}");
        assert_eq!(q.determination, Determination::Determined, "{name}");
    }
}

/// The pressures of the open loop do not change when every volume and compliance is
/// multiplied by λ and every resistance and elastance divided by it (flows scale by
/// λ). A cost of pressures alone (the flow scale K_q set huge) with all six of them free
/// therefore has an exactly flat direction.
#[test]
fn an_exactly_flat_direction_is_structurally_non_identifiable() {
    let p = truth();
    let m = synthetic_measurement(
        Circulation::Open,
        &p,
        60,
        Noise { sd: 0.01, seed: 2 },
        178.0,
        80.0,
    )
    .unwrap();
    let base = m.paper2_spec(Circulation::Open).unwrap();
    let names = [
        ParamName::CAo,
        ParamName::EMax,
        ParamName::EMin,
        ParamName::RSys,
        ParamName::ZAo,
        ParamName::RMv,
    ];
    let mut scales = base.scales;
    scales.k_q = 1e12;
    let mut free: Vec<_> = names
        .iter()
        .map(|&n| paper2_bound(n, m.bsa(), m.period))
        .collect();
    // A box wide enough for λ ∈ [0.8, 1.25] along the flat direction.
    for b in &mut free {
        let v = p.get(b.name);
        b.lower = b.lower.min(0.7 * v);
        b.upper = b.upper.max(1.4 * v);
    }
    let spec = FitSpec {
        free,
        base: Params {
            t_peak: p.t_peak,
            ..base.base
        },
        cost: CostFunction::Waveforms,
        scales,
        ..base
    };
    let start = spec.vector_of(&p);
    let (fit, _) = fit_from(
        &spec,
        60,
        &start,
        &default_fit_options(),
        JacobianMethod::Exact,
        1,
    );
    let profile = profiles(
        &spec,
        60,
        &fit.x,
        &default_fit_options(),
        &hemotwin::progress::Progress::none(),
    )
    .unwrap();
    let c_ao = &profile.parameters[0];
    assert_eq!(c_ao.name, ParamName::CAo);
    assert_eq!(
        c_ao.identifiability,
        Identifiability::StructurallyNonIdentifiable,
        "{c_ao:?}"
    );
    // Along the profile the others follow the scaling: R_sys·C_ao stays put.
    let r = c_ao
        .others
        .iter()
        .position(|n| *n == ParamName::RSys)
        .unwrap();
    let tau: Vec<f64> = c_ao
        .points
        .iter()
        .filter(|q| q.converged && !q.others_at_bound)
        .map(|q| q.value * q.others[r])
        .collect();
    let (lo, hi) = tau
        .iter()
        .fold((f64::INFINITY, 0.0f64), |(a, b), v| (a.min(*v), b.max(*v)));
    assert!((hi - lo) / lo < 1e-3, "R_sys·C_ao from {lo} to {hi}");
}
