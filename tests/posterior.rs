//! The posterior of a visit: its density's gradient, the sampler's draws against the
//! local analysis, the prior's effect, reproducibility and the refusals.

use hemotwin::fit::estimate::EstimationOptions;
use hemotwin::fit::problem::FitSpec;
use hemotwin::fit::visit::{VisitFit, fitted_likelihood};
use hemotwin::fit::{Measurement, Noise, fit_visit, synthetic_measurement};
use hemotwin::model::{Circulation, ParamName, Params};
use hemotwin::posterior::density::{LogPosterior, Unconstrained};
use hemotwin::posterior::prior::Prior;
use hemotwin::posterior::{
    FittedVisit, PosteriorError, PosteriorOptions, sample_posterior, visit_posterior,
};

fn truth(circulation: Circulation) -> Params {
    let p = Params {
        r_mv: 0.02,
        e_min: 0.055,
        ..Params::PAPER1_TRUE
    };
    match circulation {
        Circulation::Open => Params {
            v_tot: None,
            c_sv: None,
            ..p
        },
        Circulation::Closed => p,
    }
}

/// The posterior of `spec` (100 samples) about its optimum `x`, its chains' starts
/// scaled by `fit`'s local analysis, never cancelled.
fn sample(
    spec: &FitSpec,
    x: &[f64],
    fit: &VisitFit,
    options: &PosteriorOptions,
) -> hemotwin::posterior::Posterior {
    let progress = hemotwin::progress::Progress::none();
    sample_posterior(spec, 100, x, Some(&fit.uncertainty), options, &progress).unwrap()
}

/// A fitted visit of `circulation` with noise SD `sd` (relative), its likelihood and optimum.
fn fitted(circulation: Circulation, sd: f64) -> (Measurement, VisitFit, FitSpec, Vec<f64>) {
    let m = synthetic_measurement(
        circulation,
        &truth(circulation),
        100,
        Noise { sd, seed: 9 },
        178.0,
        80.0,
    )
    .unwrap();
    let opts = EstimationOptions::default();
    let fit = fit_visit(
        &m,
        circulation,
        &opts,
        &hemotwin::progress::Progress::none(),
    )
    .unwrap();
    let centre = fit.uncertainty.centre(&fit.estimate.params);
    let (spec, x) =
        fitted_likelihood(&m, circulation, Some(fit.likelihood.noise), &centre, &opts).unwrap();
    (m, fit, spec, x)
}

#[test]
fn the_density_gradient_matches_central_differences_of_the_density() {
    for circulation in [Circulation::Open, Circulation::Closed] {
        let (_, _, spec, x) = fitted(circulation, 0.02);
        let mut priors = vec![Prior::Uniform {}; spec.free.len()];
        // One stated prior, on a linear box (E_max) and on a log box (C_ao).
        priors[0] = Prior::Normal { mean: 1.4, sd: 0.3 };
        priors[2] = Prior::Normal { mean: 1.0, sd: 0.4 };
        let map = Unconstrained::new(&spec, 100, &priors, &x);
        assert_eq!(
            map.path_parameter().is_some(),
            circulation == Circulation::Closed,
            "the closed loop is sampled about the profile path of C_sv"
        );
        let density = LogPosterior::new(&spec, 100, map.clone());
        // A point away from the optimum, so that every gradient component is sizeable.
        let u: Vec<f64> = map
            .u(&x)
            .iter()
            .enumerate()
            .map(|(j, v)| v + 0.05 * (j as f64 - 2.0))
            .collect();
        let n = u.len();
        let mut g = vec![0.0; n];
        density.log_density(&u, &mut g).unwrap();
        let mut scratch = vec![0.0; n];
        for j in 0..n {
            let h = 1e-5;
            let mut up = u.clone();
            up[j] += h;
            let mut down = u.clone();
            down[j] -= h;
            let fd = (density.log_density(&up, &mut scratch).unwrap()
                - density.log_density(&down, &mut scratch).unwrap())
                / (2.0 * h);
            assert!(
                (g[j] - fd).abs() <= 1e-4 * fd.abs().max(1.0),
                "{circulation}, {}: exact {} vs central {fd}",
                spec.free[j].name,
                g[j]
            );
        }
        // The map is a bijection: θ → u → θ (to 1e-8: an estimate on a bound is moved
        // 1e-9 of the box inside it).
        let back = map.theta(&map.u(&x));
        for (a, b) in back.iter().zip(&x) {
            assert!((a - b).abs() <= 1e-8 * b.abs(), "{a} vs {b}");
        }
    }
}

#[test]
fn an_open_loop_posterior_agrees_with_the_local_intervals_and_repeats_with_its_seed() {
    let (m, fit, spec, x) = fitted(Circulation::Open, 0.02);
    let options = PosteriorOptions {
        seed: 5,
        ..PosteriorOptions::default()
    };
    let p = sample(&spec, &x, &fit, &options);
    assert!(p.sampler.reliable, "{:?}", p.sampler);
    assert_eq!(p.sampler.divergences, 0);
    assert!(p.sampler.max_r_hat <= 1.01 && p.sampler.min_ess_bulk >= 400.0);
    for q in &p.parameters {
        let u = fit.uncertainty.parameter(q.name).unwrap();
        let local = u.local_ci95.unwrap();
        let ratio = (q.ci95[1] - q.ci95[0]) / (local[1] - local[0]);
        assert!(
            (1.0 / 1.3..=1.3).contains(&ratio),
            "{}: credible {:?} vs local {local:?}",
            q.name,
            q.ci95
        );
        assert!(q.bounds[0] < q.ci95[0] && q.ci95[1] < q.bounds[1]);
        assert!(q.ci95[0] < q.median && q.median < q.ci95[1]);
        assert!(q.contraction > 0.99, "{}: {}", q.name, q.contraction);
        assert_eq!(q.determination, u.determination, "{}", q.name);
    }
    // The chains stopped at a look once reliable: 100 draws each, then steps of 50,
    // at most 400; all of them kept while 4 chains make at most 1 000.
    let made = p.sampler.draws;
    assert!(
        (100..=400).contains(&made) && made.is_multiple_of(50),
        "{made}"
    );
    assert_eq!(p.sampler.stopped_early, made < 400);
    let thin = (4 * made).div_ceil(1000);
    assert_eq!(p.draws.thin, thin);
    assert_eq!(p.draws.values.len(), 4 * made.div_ceil(thin));
    assert_eq!(p.draws.names.len(), 5);
    // Same seed, same draws; another seed, other draws.
    let centre = fit.uncertainty.centre(&fit.estimate.params);
    let visit = FittedVisit {
        measurement: &m,
        circulation: Circulation::Open,
        noise: Some(fit.likelihood.noise),
        centre: &centre,
        local: Some(&fit.uncertainty),
    };
    let again = visit_posterior(
        &visit,
        &EstimationOptions::default(),
        &options,
        &hemotwin::progress::Progress::none(),
    )
    .unwrap();
    assert_eq!(again, p);
    // One thread or two: the same draws.
    let one_thread = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap()
        .install(|| sample(&spec, &x, &fit, &options));
    assert_eq!(one_thread.draws, p.draws);
    let other = PosteriorOptions {
        seed: 6,
        ..options.clone()
    };
    let q = sample(&spec, &x, &fit, &other);
    assert_ne!(q.draws.values, p.draws.values);
}

#[test]
fn chains_stop_at_the_first_reliable_look_with_the_draws_of_the_full_run() {
    let (_, fit, spec, x) = fitted(Circulation::Open, 0.02);
    let run = |seed: u64, stop_when_reliable: bool| {
        let options = PosteriorOptions {
            seed,
            stop_when_reliable,
            ..PosteriorOptions::default()
        };
        sample(&spec, &x, &fit, &options)
    };
    // R̂ ≤ 1.01 is what most runs wait for; some of eight seeds reach it early.
    let (seed, early) = (0..8)
        .map(|seed| (seed, run(seed, true)))
        .find(|(_, p)| p.sampler.stopped_early)
        .expect("a run of the eight seeds stops early");
    let made = early.sampler.draws;
    assert!(made < 400 && made.is_multiple_of(50), "{made}");
    assert!(early.sampler.reliable, "{:?}", early.sampler.problems);
    // Without stopping every draw asked for is made; the early run's are its first.
    let full = run(seed, false);
    assert!(!full.sampler.stopped_early && full.sampler.draws == 400);
    let thin = early.draws.thin;
    assert_eq!(full.draws.thin, 2);
    for chain in 0..4 {
        let kept = |p: &hemotwin::posterior::Posterior, per_chain: usize| {
            p.draws.values[chain * per_chain..(chain + 1) * per_chain].to_vec()
        };
        let early_chain = kept(&early, made.div_ceil(thin));
        let full_chain = kept(&full, 200);
        // Kept draws k·thin of the early run and k·2 of the full one are the same draw.
        for (k, draw) in early_chain.iter().enumerate() {
            if (k * thin).is_multiple_of(2) {
                assert_eq!(*draw, full_chain[k * thin / 2], "chain {chain}, draw {k}");
            }
        }
    }
}

#[test]
fn a_stated_prior_pulls_the_posterior_and_a_cancelled_run_stops() {
    let (_, fit, spec, x) = fitted(Circulation::Open, 0.02);
    let z_ao = fit.uncertainty.parameter(ParamName::ZAo).unwrap();
    let [lo, hi] = z_ao.local_ci95.unwrap();
    // A prior ten local widths above the estimate, as narrow as the data: the
    // posterior of a Gaussian likelihood and prior is their precision-weighted mean.
    let half = (hi - lo) / 3.92;
    let mean = x[4] + 10.0 * (hi - lo);
    let options = PosteriorOptions {
        priors: [(ParamName::ZAo, Prior::Normal { mean, sd: half })].into(),
        ..PosteriorOptions::default()
    };
    let p = sample(&spec, &x, &fit, &options);
    let q = p.parameter(ParamName::ZAo).unwrap();
    let expected = 0.5 * (x[4] + mean);
    assert!(
        (q.median - expected).abs() < 0.25 * (mean - x[4]),
        "median {} vs about {expected}",
        q.median
    );
    assert_eq!(q.prior, Prior::Normal { mean, sd: half });
    // The progress callback stops the chains.
    let stop_at_100 = |n: usize| n < 100;
    let stopped = sample_posterior(
        &spec,
        100,
        &x,
        None,
        &options,
        &hemotwin::progress::Progress::new(&stop_at_100),
    );
    assert!(
        matches!(stopped, Err(PosteriorError::Chains(_))),
        "{stopped:?}"
    );
}

#[test]
fn unusable_options_are_refused_with_the_reason() {
    let (_, _, spec, _) = fitted(Circulation::Open, 0.02);
    let refuse = |options: PosteriorOptions| options.priors_for(&spec).unwrap_err().to_string();
    assert!(
        refuse(PosteriorOptions {
            priors: [(ParamName::CSv, Prior::Uniform {})].into(),
            ..Default::default()
        })
        .contains("not a free parameter")
    );
    assert!(
        refuse(PosteriorOptions {
            priors: [(ParamName::EMax, Prior::Normal { mean: 1.0, sd: 0.0 })].into(),
            ..Default::default()
        })
        .contains("SD > 0")
    );
    assert!(
        refuse(PosteriorOptions {
            priors: [(
                ParamName::EMax,
                Prior::Normal {
                    mean: 100.0,
                    sd: 1.0
                }
            )]
            .into(),
            ..Default::default()
        })
        .contains("no mass in the box")
    );
    assert!(
        refuse(PosteriorOptions {
            chains: 1,
            ..Default::default()
        })
        .contains("chains: must be 2 to 8")
    );
}
