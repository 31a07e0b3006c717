//! Simulation-based calibration of the posterior (Talts, Betancourt, Simpson, Vehtari &
//! Gelman 2018, "Validating Bayesian inference algorithms with simulation-based
//! calibration"): draw θ from the prior, draw data from the likelihood at θ, sample the
//! posterior of those data; if the sampler is right, the rank of θ among the posterior
//! draws is uniform. Here for the open and the closed loop with the noise SDs known, so
//! that the data come from exactly the stated likelihood (`docs/posterior.md`,
//! `docs/likelihood.md`); in the closed loop the MVP pseudo-measurement is drawn too,
//! MVP(θ) plus its stated noise, as the likelihood says it is.

use hemotwin::fit::cost::target_from;
use hemotwin::fit::determination::box_coordinate;
use hemotwin::fit::estimate::{default_fit_options, fit_from};
use hemotwin::fit::likelihood::{MvpAssumption, NoiseLevels};
use hemotwin::fit::problem::JacobianMethod;
use hemotwin::fit::{CostFunction, CuffErrors, Noise, synthetic_measurement};
use hemotwin::model::ParamName;
use hemotwin::model::{Circulation, Params, simulate};
use hemotwin::posterior::prior::Prior;
use hemotwin::posterior::{PosteriorOptions, sample_posterior};
use rand::{RngExt, SeedableRng};
use rand_distr::{Distribution, Normal};
use statrs::distribution::{ChiSquared, ContinuousCDF};
use std::collections::BTreeMap;

/// Datasets drawn from the prior.
const DATASETS: u64 = 100;
/// Posterior draws each true value is ranked among (thinned to be nearly independent).
const RANKED: usize = 99;
/// Rank histogram bins.
const BINS: usize = 10;

#[test]
#[ignore = "100 posteriors take minutes; CI runs it with --include-ignored"]
fn open_loop_ranks_of_prior_draws_among_posterior_draws_are_uniform() {
    ranks_are_uniform(Circulation::Open);
}

#[test]
#[ignore = "100 closed-loop posteriors take minutes; CI runs it with --include-ignored"]
fn closed_loop_ranks_of_prior_draws_among_posterior_draws_are_uniform() {
    ranks_are_uniform(Circulation::Closed);
}

/// Rank the true value of every free parameter of `circulation` among the posterior
/// draws of [`DATASETS`] datasets drawn from the prior and the likelihood, and check the
/// ranks' histograms for uniformity.
fn ranks_are_uniform(circulation: Circulation) {
    let closed = circulation == Circulation::Closed;
    let truth = Params {
        r_mv: 0.02,
        e_min: 0.055,
        ..Params::PAPER1_TRUE
    };
    let truth = if closed {
        truth
    } else {
        Params {
            v_tot: None,
            c_sv: None,
            ..truth
        }
    };
    // The visit supplies the box (body size, period) and the cost's set-up; its data are
    // replaced by each dataset's.
    let m = synthetic_measurement(
        circulation,
        &truth,
        100,
        Noise { sd: 0.0, seed: 0 },
        178.0,
        80.0,
    )
    .unwrap();
    let noise = NoiseLevels::new(
        1.0,
        6.0,
        CuffErrors {
            sbp: 3.0,
            dbp: 2.0,
            sv: 4.0,
        },
        MvpAssumption::DEFAULT,
    );
    let mut spec = m.likelihood_spec(circulation, noise).unwrap();
    spec.base.e_min = truth.e_min;
    let CostFunction::Likelihood(s) = spec.cost else {
        unreachable!()
    };
    let options = spec.simulation_options(100);
    let n = spec.free.len();
    // The open loop: the default priors, uniform on the box. The closed loop: normal
    // priors, SD 15 % of a resting adult's value, on every parameter: drawn from the whole
    // box, a third of its circulations are far from any person's and their posteriors
    // split between modes (R̂ 3–6 where we tried), which says nothing of the sampler's
    // calibration for the visits it is used on. A stated normal prior is what a user
    // may give (`docs/posterior.md`), so this checks that path too.
    let priors: BTreeMap<ParamName, Prior> = if closed {
        spec.free
            .iter()
            .map(|b| {
                let mean = truth.get(b.name);
                (
                    b.name,
                    Prior::Normal {
                        mean,
                        sd: 0.15 * mean,
                    },
                )
            })
            .collect()
    } else {
        BTreeMap::new()
    };
    let mut ranks: Vec<Vec<usize>> = vec![Vec::new(); n];
    let mut skipped = 0;
    for k in 0..DATASETS {
        let started = std::time::Instant::now();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(50_000 + k);
        // θ from the prior, redrawn where the model has no periodic solution (the
        // posterior gives that region no mass either: the sampler rejects it), i.e. the
        // prior truncated to the simulable part of the box.
        let mut draw_theta = || -> Vec<f64> {
            spec.free
                .iter()
                .map(|b| match priors.get(&b.name) {
                    // A normal prior truncated to the box: redrawn until inside it.
                    Some(Prior::Normal { mean, sd }) => loop {
                        let v = Normal::new(*mean, *sd).unwrap().sample(&mut rng);
                        if (b.lower..=b.upper).contains(&v) {
                            break v;
                        }
                    },
                    // Uniform in the box's own coordinate.
                    _ => {
                        let (lo, hi) = (box_coordinate(b, b.lower), box_coordinate(b, b.upper));
                        let c = lo + (hi - lo) * rng.random::<f64>();
                        if box_coordinate(b, 2.0) == 2.0 {
                            c
                        } else {
                            c.exp()
                        }
                    }
                })
                .collect()
        };
        let simulated = (0..50).find_map(|_| {
            let theta = draw_theta();
            simulate(circulation, &spec.params_at(&theta), &options)
                .ok()
                .map(|sim| (theta, sim))
        });
        let Some((theta, sim)) = simulated else {
            skipped += 1;
            continue;
        };
        // The data: the model's values plus the likelihood's own noise.
        let mut normal = |sd: f64| Normal::new(0.0, sd).unwrap().sample(&mut rng);
        let mut target = target_from(&sim);
        target.p_ao = target
            .p_ao
            .map(|v| v.iter().map(|x| x + normal(s.pressure)).collect());
        target.q_ao = target
            .q_ao
            .map(|v| v.iter().map(|x| x + normal(s.flow)).collect());
        target.p_sys = target.p_sys.map(|x| x + normal(s.sbp));
        target.p_dia = target.p_dia.map(|x| x + normal(s.dbp));
        target.sv = target.sv.map(|x| x + normal(s.sv));
        let mut data = spec.clone();
        data.target = target;
        if let CostFunction::Likelihood(levels) = &mut data.cost
            && closed
        {
            levels.mvp.mean = sim.indices.mvp + normal(levels.mvp.sd);
        }
        // The sampler starts where an optimiser started mid-box (closed loop: at the
        // prior mean) ends, as for a visit.
        let mid: Vec<f64> = data
            .free
            .iter()
            .map(|b| match priors.get(&b.name) {
                Some(Prior::Normal { mean, .. }) => *mean,
                _ => 0.5 * (b.lower + b.upper),
            })
            .collect();
        let (fit, _) = fit_from(
            &data,
            100,
            &mid,
            &default_fit_options(),
            JacobianMethod::Exact,
            0,
        );
        let Ok(posterior) = sample_posterior(
            &data,
            100,
            &fit.x,
            None,
            &PosteriorOptions {
                seed: k,
                priors: priors.clone(),
                ..PosteriorOptions::for_model(circulation)
            },
            &hemotwin::progress::Progress::none(),
        ) else {
            skipped += 1;
            continue;
        };
        eprintln!(
            "{circulation} dataset {k}: {:.1} s, {} gradients, {}",
            started.elapsed().as_secs_f64(),
            posterior.sampler.gradients,
            if posterior.sampler.reliable {
                "reliable".to_string()
            } else {
                posterior.sampler.problems.join("; ")
            }
        );
        let values = &posterior.draws.values;
        let step = values.len() / RANKED;
        for j in 0..n {
            let below = (0..RANKED)
                .filter(|&i| values[i * step][j] < theta[j])
                .count();
            ranks[j].push(below);
        }
    }
    assert!(
        skipped <= 5,
        "{skipped} of {DATASETS} prior draws could not be used"
    );
    let chi2 = ChiSquared::new((BINS - 1) as f64).unwrap();
    for (j, r) in ranks.iter().enumerate() {
        let mut counts = [0usize; BINS];
        for &rank in r {
            counts[rank * BINS / (RANKED + 1)] += 1;
        }
        let expected = r.len() as f64 / BINS as f64;
        let statistic: f64 = counts
            .iter()
            .map(|&c| (c as f64 - expected).powi(2) / expected)
            .sum();
        let p = 1.0 - chi2.cdf(statistic);
        eprintln!(
            "{circulation} {}: rank histogram {counts:?}, chi2 {statistic:.2}, p {p:.3}",
            spec.free[j].name
        );
        assert!(
            p > 0.01,
            "{}: ranks not uniform, p = {p:.4}, {counts:?}",
            spec.free[j].name
        );
    }
}
