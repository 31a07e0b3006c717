//! Coverage of the 95 % intervals, measured on visits that hemotwin's own simulator did
//! not make: `tests/fixtures/independent_visits.json` holds cycles simulated by an
//! independent SciPy implementation of the model (`make_independent_visits.py`: RK45 at
//! rtol 1e-10, point samples from aortic-valve opening). Each draw adds seeded noise as
//! a clinic's data carry it — pressure samples σ = 1 mmHg, flow samples σ = 2 % of peak
//! flow, cuff SBP/DBP σ = 3/2 mmHg and SV σ = 5 %, the last three stated with the upload
//! — and is fitted exactly as the service fits a visit (`docs/likelihood.md`).
//!
//! The claim checked: every free parameter's 95 % interval covers the truth in 90–99 % of
//! draws, or the parameter is labelled `not_determined` in at least 90 % of them.

use hemotwin::fit::determination::Determination;
use hemotwin::fit::estimate::EstimationOptions;
use hemotwin::fit::{CuffErrors, Measurement, fit_visit};
use hemotwin::model::{Circulation, ParamName, Params};
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use rayon::prelude::*;
use serde::Deserialize;

#[derive(Deserialize)]
struct Fixture {
    cases: Vec<Case>,
}

#[derive(Deserialize)]
struct Case {
    name: String,
    model: Circulation,
    params: Params,
    p_ao: Vec<f64>,
    q_ao: Vec<f64>,
    indices: Indices,
}

#[derive(Deserialize)]
struct Indices {
    p_sys: f64,
    p_dia: f64,
    sv: f64,
}

fn case(name: &str) -> Case {
    let text = include_str!("fixtures/independent_visits.json");
    let fixture: Fixture = serde_json::from_str(text).expect("the fixture parses");
    fixture
        .cases
        .into_iter()
        .find(|c| c.name == name)
        .expect("the case is in the fixture")
}

/// One noisy visit of `case`, seeded.
fn draw(case: &Case, seed: u64) -> Measurement {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut normal = |sd: f64| Normal::new(0.0, sd).unwrap().sample(&mut rng);
    let peak = case.q_ao.iter().copied().fold(0.0, f64::max);
    let pressure = case.p_ao.iter().map(|v| v + normal(1.0)).collect();
    let flow = case.q_ao.iter().map(|v| v + normal(0.02 * peak)).collect();
    let sv = case.indices.sv * (1.0 + normal(0.05));
    Measurement {
        period: case.params.period,
        pressure,
        flow,
        sbp: case.indices.p_sys + normal(3.0),
        dbp: case.indices.p_dia + normal(2.0),
        sv,
        height_cm: 175.0,
        weight_kg: 75.0,
        cuff_sd: Some(CuffErrors {
            sbp: 3.0,
            dbp: 2.0,
            sv: 0.05 * sv,
        }),
        mvp: None,
    }
}

/// Per free parameter: draws, intervals covering the truth (the reported likelihood-ratio
/// `ci95` and the local one), labels, and the largest ratio of the two intervals' widths
/// over the draws where the parameter is determined.
#[derive(Default)]
struct Tally {
    draws: usize,
    covered: usize,
    covered_local: usize,
    labels: [usize; 3],
    width_ratio: f64,
}

/// One parameter of one draw.
struct Outcome {
    name: ParamName,
    covered: bool,
    covered_local: bool,
    label: Determination,
    width_ratio: f64,
}

fn label_index(d: Determination) -> usize {
    match d {
        Determination::NotDetermined => 0,
        Determination::WeaklyDetermined => 1,
        Determination::Determined => 2,
    }
}

/// Fit `draws` noisy visits of `name` and tally every free parameter.
fn coverage(name: &str, draws: u64) -> Vec<(ParamName, Tally)> {
    let case = case(name);
    let results: Vec<Vec<Outcome>> = (0..draws)
        .into_par_iter()
        .map(|seed| {
            let m = draw(&case, 7_000 + seed);
            let fit = fit_visit(
                &m,
                case.model,
                &EstimationOptions::default(),
                &hemotwin::progress::Progress::none(),
            )
            .unwrap();
            fit.uncertainty
                .parameters
                .iter()
                .map(|u| {
                    let truth = case.params.get(u.name);
                    let [lo, hi] = u.ci95.unwrap_or(u.bounds);
                    let [llo, lhi] = u.local_ci95.unwrap_or(u.bounds);
                    let ratio = (hi - lo) / (lhi - llo);
                    Outcome {
                        name: u.name,
                        covered: (lo..=hi).contains(&truth),
                        covered_local: (llo..=lhi).contains(&truth),
                        label: u.determination,
                        width_ratio: ratio.max(1.0 / ratio),
                    }
                })
                .collect()
        })
        .collect();
    let mut tallies: Vec<(ParamName, Tally)> = results[0]
        .iter()
        .map(|o| (o.name, Tally::default()))
        .collect();
    for draw in &results {
        for (o, (n, t)) in draw.iter().zip(&mut tallies) {
            assert_eq!(o.name, *n);
            t.draws += 1;
            t.covered += o.covered as usize;
            t.covered_local += o.covered_local as usize;
            t.labels[label_index(o.label)] += 1;
            if o.label == Determination::Determined {
                t.width_ratio = t.width_ratio.max(o.width_ratio);
            }
        }
    }
    eprintln!(
        "{name}: parameter, coverage of ci95 (local_ci95), labels not/weakly/determined, widest ci95/local ratio where determined"
    );
    for (n, t) in &tallies {
        eprintln!(
            "  {n:7} {:5.1} % ({:5.1} %)   {:3} / {:3} / {:3}   {:.3}",
            100.0 * t.covered as f64 / t.draws as f64,
            100.0 * t.covered_local as f64 / t.draws as f64,
            t.labels[0],
            t.labels[1],
            t.labels[2],
            t.width_ratio
        );
    }
    tallies
}

fn assert_honest(name: &str, tallies: &[(ParamName, Tally)]) {
    for (n, t) in tallies {
        let rate = t.covered as f64 / t.draws as f64;
        let undetermined = t.labels[0] as f64 / t.draws as f64;
        assert!(
            (0.90..=0.99).contains(&rate) || undetermined >= 0.90,
            "{name}, {n}: coverage {rate:.3}, not determined in {undetermined:.3} of draws"
        );
        // The label calls a parameter determined only where the local and the
        // likelihood-ratio intervals agree within a factor 1.3 in width: the arterial
        // parameters must be, in nearly every draw.
        let determined = t.labels[2] as f64 / t.draws as f64;
        if !matches!(n, ParamName::CSv | ParamName::VTot) {
            assert!(
                determined >= 0.9,
                "{name}, {n}: determined in {determined:.3} of draws"
            );
        }
        assert!(
            t.width_ratio <= 1.3,
            "{name}, {n}: widths differ by {}",
            t.width_ratio
        );
    }
}

#[test]
fn open_loop_intervals_cover_the_truth_of_independently_simulated_visits() {
    let t = coverage("open_reference", 200);
    assert_honest("open_reference", &t);
}

#[test]
fn open_loop_intervals_cover_the_truth_of_a_stiff_hypertensive_circulation() {
    let t = coverage("open_stiff", 200);
    assert_honest("open_stiff", &t);
}

#[test]
fn closed_loop_intervals_cover_the_truth_of_independently_simulated_visits() {
    let t = coverage("closed_reference", 200);
    assert_honest("closed_reference", &t);
}

/// Per parameter, the draws and then how many of them had each flag set (`L` = `K` + 1),
/// from each draw's flags, parameters in the same order in every draw.
fn tally_flags<const K: usize, const L: usize>(
    results: &[Vec<(ParamName, [bool; K])>],
) -> Vec<(ParamName, [usize; L])> {
    assert_eq!(L, K + 1);
    let mut tallies: Vec<(ParamName, [usize; L])> =
        results[0].iter().map(|o| (o.0, [0; L])).collect();
    for draw in results {
        for ((name, flags), (n, t)) in draw.iter().zip(&mut tallies) {
            assert_eq!(name, n);
            t[0] += 1;
            for (count, &flag) in t[1..].iter_mut().zip(flags) {
                *count += flag as usize;
            }
        }
    }
    tallies
}

/// Credible-interval coverage of `draws` noisy visits of `name`: per free parameter,
/// (draws, covered, not determined by the posterior, unreliable runs).
fn credible_coverage(name: &str, draws: u64) -> Vec<(ParamName, [usize; 4])> {
    use hemotwin::posterior::{FittedVisit, PosteriorOptions, visit_posterior};
    let case = case(name);
    let fit_options = EstimationOptions::default();
    let results: Vec<Vec<(ParamName, [bool; 3])>> = (0..draws)
        .map(|seed| {
            let m = draw(&case, 7_000 + seed);
            let fit = fit_visit(
                &m,
                case.model,
                &fit_options,
                &hemotwin::progress::Progress::none(),
            )
            .unwrap();
            let centre = fit.uncertainty.centre(&fit.estimate.params);
            let visit = FittedVisit {
                measurement: &m,
                circulation: case.model,
                noise: Some(fit.likelihood.noise),
                centre: &centre,
                local: Some(&fit.uncertainty),
            };
            let posterior = visit_posterior(
                &visit,
                &fit_options,
                &PosteriorOptions {
                    seed,
                    ..PosteriorOptions::for_model(case.model)
                },
                &hemotwin::progress::Progress::none(),
            )
            .unwrap();
            if !posterior.sampler.reliable {
                eprintln!(
                    "{name}, seed {seed}: {}",
                    posterior.sampler.problems.join("; ")
                );
            }
            posterior
                .parameters
                .iter()
                .map(|q| {
                    let truth = case.params.get(q.name);
                    let flags = [
                        (q.ci95[0]..=q.ci95[1]).contains(&truth),
                        q.determination == Determination::NotDetermined,
                        !posterior.sampler.reliable,
                    ];
                    (q.name, flags)
                })
                .collect()
        })
        .collect();
    let tallies: Vec<(ParamName, [usize; 4])> = tally_flags(&results);
    eprintln!(
        "{name}: parameter, coverage of the 95 % credible interval, not determined, unreliable runs"
    );
    for (n, t) in &tallies {
        eprintln!(
            "  {n:7} {:5.1} %   {:3}   {:3}",
            100.0 * t[1] as f64 / t[0] as f64,
            t[2],
            t[3]
        );
    }
    tallies
}

#[test]
fn open_loop_credible_intervals_cover_the_truth_of_independently_simulated_visits() {
    for (n, t) in credible_coverage("open_reference", 100) {
        let rate = t[1] as f64 / t[0] as f64;
        assert!(
            (0.90..=0.99).contains(&rate) || t[2] as f64 >= 0.9 * t[0] as f64,
            "{n}: credible coverage {rate:.2}"
        );
        assert!(t[3] <= 5, "{n}: {} unreliable runs of {}", t[3], t[0]);
    }
}

#[test]
fn closed_loop_credible_intervals_cover_the_truth_of_independently_simulated_visits() {
    for (n, t) in credible_coverage("closed_reference", 100) {
        let rate = t[1] as f64 / t[0] as f64;
        // Where the posterior calls the parameter not determined in most visits (V_tot,
        // C_sv: the prior's box still shapes the interval), the interval may cover more
        // than 95 % of the time, never less than 90 %.
        let mostly_undetermined = t[2] as f64 >= 0.5 * t[0] as f64;
        assert!(
            (0.90..=0.99).contains(&rate) || (mostly_undetermined && rate >= 0.90),
            "{n}: credible coverage {rate:.2}, not determined in {} of {}",
            t[2],
            t[0]
        );
        assert!(t[3] <= 5, "{n}: {} unreliable runs of {}", t[3], t[0]);
    }
}

/// Coverage of the isolated Windkessel's 95 % intervals on `draws` noisy visits of the
/// open-loop case `name`, whose arteries are a three-element Windkessel onto P_sv = 6
/// mmHg: per parameter, (draws, covered, determined). The draws are the combined fit's
/// (pressure σ = 1 mmHg, flow σ = 2 % of peak flow); the likelihood is given those SDs,
/// which the combined fit settles at on these visits.
fn windkessel_coverage(name: &str, draws: u64) -> Vec<(ParamName, [usize; 3])> {
    use hemotwin::fit::windkessel::fit_windkessel;
    let case = case(name);
    let results: Vec<Vec<(ParamName, [bool; 2])>> = (0..draws)
        .into_par_iter()
        .map(|seed| {
            let m = draw(&case, 9_000 + seed);
            let peak = case.q_ao.iter().copied().fold(0.0, f64::max);
            let noise = hemotwin::fit::windkessel::WaveformNoise {
                pressure: 1.0,
                flow: 0.02 * peak,
            };
            let fit = fit_windkessel(&m, noise).unwrap();
            assert!(
                fit.convergence.converged,
                "{name}, seed {seed}: {:?}",
                fit.convergence
            );
            fit.uncertainty
                .parameters
                .iter()
                .map(|u| {
                    let [lo, hi] = u.ci95.unwrap_or(u.bounds);
                    let flags = [
                        (lo..=hi).contains(&case.params.get(u.name)),
                        u.determination == Determination::Determined,
                    ];
                    (u.name, flags)
                })
                .collect()
        })
        .collect();
    let tallies: Vec<(ParamName, [usize; 3])> = tally_flags(&results);
    eprintln!("{name} (isolated Windkessel): parameter, coverage of ci95, determined");
    for (n, t) in &tallies {
        eprintln!(
            "  {n:7} {:5.1} %   {:3}",
            100.0 * t[1] as f64 / t[0] as f64,
            t[2]
        );
    }
    tallies
}

/// The claim of `docs/likelihood.md`, "The isolated Windkessel": with the flow's noise
/// in the likelihood, every interval covers the truth in 90–99 % of draws and the three
/// parameters are determined.
#[test]
fn isolated_windkessel_intervals_cover_the_truth_of_independently_simulated_visits() {
    for name in ["open_reference", "open_stiff"] {
        for (n, t) in windkessel_coverage(name, 200) {
            let rate = t[1] as f64 / t[0] as f64;
            assert!(
                (0.90..=0.99).contains(&rate),
                "{name}, {n}: coverage {rate:.3}"
            );
            let determined = t[2] as f64 / t[0] as f64;
            assert!(
                determined >= 0.9,
                "{name}, {n}: determined in {determined:.3}"
            );
        }
    }
}
