//! `hemotwin bench`: timings of the numerical core, reported as medians.
//!
//! Every figure is the median wall time of repeated runs in this process; ratios in the
//! report come from the same run. Synthetic data come from the paper-1 "true" values
//! with paper 2's fixed R_mv and E_min, so the runs are reproducible. Two measured
//! visits are timed end to end as the service fits them (heuristic, local uncertainty,
//! alignment refits): `docs/example-visit.json` and, where the shared data folder is
//! next to the repository, one beat of the pig's aortic pressure and flow.

use crate::fit::estimate::{EstimationOptions, default_fit_options, estimate, fit_from};
use crate::fit::problem::JacobianMethod;
use crate::fit::profile::profiles;
use crate::fit::setup::Measurement;
use crate::fit::{Noise, VisitFit, fit_visit, synthetic_measurement};
use crate::model::{Circulation, Params, Sampling, SimulationOptions, simulate};
use crate::posterior::{FittedVisit, PosteriorOptions, visit_posterior};
use crate::progress::Progress;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::time::Instant;

/// One measured quantity.
#[derive(Clone, Debug, Serialize)]
pub struct Timing {
    /// What was timed.
    pub name: String,
    /// Median wall time, seconds.
    pub median_s: f64,
    /// How many times the case ran.
    pub runs: usize,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

fn time_runs(name: String, runs: usize, mut f: impl FnMut(usize)) -> Timing {
    let times = (0..runs)
        .map(|i| {
            let t0 = Instant::now();
            f(i);
            t0.elapsed().as_secs_f64()
        })
        .collect();
    Timing {
        name,
        median_s: median(times),
        runs,
    }
}

/// The benchmark's parameter set: paper 1's true values with paper 2's fixed R_mv and
/// E_min (shared with the criterion benches under `benches/`).
pub fn truth() -> Params {
    Params {
        r_mv: 0.02,
        e_min: 0.055,
        ..Params::PAPER1_TRUE
    }
}

/// A synthetic visit of `circulation` from [`truth`] with 2 % noise, 175 cm, 75 kg.
pub fn measurement(circulation: Circulation, samples: usize) -> Measurement {
    synthetic_measurement(
        circulation,
        &truth(),
        samples,
        Noise { sd: 0.02, seed: 1 },
        175.0,
        75.0,
    )
    .expect("the benchmark parameters simulate")
}

/// `docs/example-visit.json` as the service prepares it ([`crate::upload`]) for the
/// quick start's participant of 165 cm.
pub fn example_visit() -> Measurement {
    crate::upload::parts::from_json(include_str!("../docs/example-visit.json"))
        .expect("the example visit is an upload")
        .prepare(165.0)
        .expect("the example visit prepares")
        .measurement
}

/// The pig's aortic pressure and flow recording (`../shared/data/real`, next to the
/// repository) uploaded as raw recordings: its first clean beat calibrated to office
/// 133.6/96.7 mmHg and 30 mL by LVOT, for a 150 cm, 70 kg participant; `None` where the
/// folder is absent.
pub fn pig_visit() -> Option<Measurement> {
    use crate::upload::{BpSource, CuffReadings, SvSource, VisitUpload};
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../shared/data/real/pig_invivo_aortic_pq/aortic_pressure_flow_all.csv"
    );
    let text = std::fs::read_to_string(path).ok()?;
    let signal = |column| crate::upload::parts::csv_signal("recording", &text, Some(column));
    let cuff = CuffReadings {
        sbp: 133.6,
        dbp: 96.7,
        bp_source: BpSource::Office,
        sv: 30.0,
        sv_source: SvSource::Lvot,
    };
    let upload = VisitUpload::of_recordings(
        "pig",
        70.0,
        cuff,
        (
            crate::ingest::PressureKind::Aortic,
            signal("aortic_pressure_mmHg").ok()?,
        ),
        signal("aortic_flow_mL_per_s").ok()?,
        crate::ingest::prepare::CycleMode::FirstClean,
    );
    Some(upload.prepare(150.0).ok()?.measurement)
}

/// `n` starts drawn uniformly in `spec`'s box, seeded.
pub fn uniform_starts(spec: &crate::fit::FitSpec, n: usize, seed: u64) -> Vec<Vec<f64>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            spec.free
                .iter()
                .map(|b| rng.random_range(b.lower..b.upper))
                .collect()
        })
        .collect()
}

/// The peak resident memory while `work` runs, bytes: Linux's high-water mark of this
/// process (`VmHWM`), reset first through `/proc/self/clear_refs`. `None` where the
/// kernel offers neither.
pub fn peak_rss_during(work: impl FnOnce()) -> Option<u64> {
    std::fs::write("/proc/self/clear_refs", "5").ok()?;
    work();
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// Peak resident memory of a workload.
#[derive(Clone, Debug, Serialize)]
pub struct Memory {
    /// What ran.
    pub name: String,
    /// Peak resident set size of the whole process while it ran, bytes.
    pub peak_rss_bytes: Option<u64>,
}

/// Peak memory of a 50-start closed-loop visit as the worker fits it, of 10 000
/// closed-loop simulations on the pool keeping their sampled waveforms, and of a Sobol
/// study of 5000 base samples (55 000 simulations, which it streams).
pub fn memory() -> Vec<Memory> {
    let visit = example_visit();
    let fit = peak_rss_during(|| {
        fit_visit(
            &visit,
            Circulation::Closed,
            &EstimationOptions::default(),
            &Progress::none(),
        )
        .expect("fits");
    });
    let simulations = peak_rss_during(|| {
        use rayon::prelude::*;
        let kept: Vec<Vec<f64>> = (0..10_000)
            .into_par_iter()
            .map(|i| {
                let p = truth().with(
                    crate::model::ParamName::RSys,
                    truth().r_sys * (0.9 + 0.2 * i as f64 / 10_000.0),
                );
                simulate(Circulation::Closed, &p, &SimulationOptions::default())
                    .expect("simulates")
                    .p_ao
            })
            .collect();
        std::hint::black_box(kept);
    });
    let study = sobol_study(5000);
    let sobol = peak_rss_during(|| {
        std::hint::black_box(
            crate::analysis::sensitivity::model_sensitivity(&study, &Progress::none())
                .expect("study"),
        );
    });
    vec![
        Memory {
            name: "example visit, closed loop: heuristic + uncertainty + alignment".into(),
            peak_rss_bytes: fit,
        },
        Memory {
            name: "10 000 closed-loop simulations on the pool, waveforms kept".into(),
            peak_rss_bytes: simulations,
        },
        Memory {
            name: "Sobol study, closed loop, 5000 base samples x 9 parameters (55 000 simulations) + 100 bootstrap draws".into(),
            peak_rss_bytes: sobol,
        },
    ]
}

/// The benchmark's Sobol study: paper 1's closed loop, ±10 % around its true values,
/// `samples` base samples, 100 bootstrap draws.
fn sobol_study(samples: usize) -> crate::analysis::sensitivity::SensitivitySetup {
    crate::analysis::sensitivity::SensitivitySetup {
        bootstrap: 100,
        ..crate::analysis::sensitivity::SensitivitySetup::relative(
            Circulation::Closed,
            Params::PAPER1_TRUE,
            0.1,
            samples,
        )
    }
}

/// Run the benchmark; `quick` cuts repetitions for a smoke run.
pub fn run(quick: bool) -> Vec<Timing> {
    let reps = |full: usize| if quick { (full / 10).max(1) } else { full };
    let mut out = Vec::new();
    simulation_timings(&reps, &mut out);
    single_fit_timings(&reps, &mut out);
    heuristic_timings(&reps, &mut out);
    let mut visits = vec![("example visit", example_visit())];
    visits.extend(pig_visit().map(|m| ("pig aortic beat", m)));
    for (name, m) in &visits {
        for circulation in [Circulation::Closed, Circulation::Open] {
            visit_timings(name, m, circulation, &reps, &mut out);
        }
    }
    out.push(sobol_timing(quick));
    out
}

/// Steady-state simulations of both loops by number of output samples, and a warm start
/// from a neighbouring parameter vector.
fn simulation_timings(reps: &dyn Fn(usize) -> usize, out: &mut Vec<Timing>) {
    for circulation in [Circulation::Closed, Circulation::Open] {
        for samples in [50, 100, 200, 400] {
            let opts = SimulationOptions {
                sampling: Sampling::Uniform(samples),
                ..Default::default()
            };
            out.push(time_runs(
                format!("simulate {circulation} steady state, {samples} samples"),
                reps(500),
                |_| {
                    simulate(circulation, &truth(), &opts).expect("simulates");
                },
            ));
        }
    }
    let warm =
        simulate(Circulation::Closed, &truth(), &SimulationOptions::default()).expect("simulates");
    let warm_opts = SimulationOptions {
        warm_start: Some(warm.initial_state),
        ..Default::default()
    };
    let nudged = truth().with(crate::model::ParamName::RSys, truth().r_sys * 1.001);
    out.push(time_runs(
        "simulate closed steady state, warm start from a 0.1 % neighbour".into(),
        reps(500),
        |_| {
            simulate(Circulation::Closed, &nudged, &warm_opts).expect("simulates");
        },
    ));
}

/// Single fits of the paper-2 cost from uniform starts, by number of free parameters,
/// with the exact Jacobian and with finite differences.
fn single_fit_timings(reps: &dyn Fn(usize) -> usize, out: &mut Vec<Timing>) {
    for (circulation, free_count) in [
        (Circulation::Closed, 7),
        (Circulation::Open, 5),
        (Circulation::Open, 3),
    ] {
        for samples in [100, 200] {
            let m = measurement(circulation, samples);
            let mut spec = m.paper2_spec(circulation).expect("valid measurement");
            spec.free.truncate(free_count);
            let starts = uniform_starts(&spec, reps(30), 5);
            let trf = default_fit_options();
            for (jacobian, label) in [
                (JacobianMethod::Exact, "exact Jacobian"),
                (JacobianMethod::FiniteDifference, "finite differences"),
            ] {
                out.push(time_runs(
                    format!(
                        "fit {circulation}, {free_count} free, {samples} samples, one uniform start, {label}"
                    ),
                    starts.len(),
                    |i| {
                        fit_from(&spec, samples, &starts[i], &trf, jacobian, 1);
                    },
                ));
            }
        }
    }
}

/// The whole paper-2 heuristic (30 + 20 starts) on the rayon pool.
fn heuristic_timings(reps: &dyn Fn(usize) -> usize, out: &mut Vec<Timing>) {
    for circulation in [Circulation::Closed, Circulation::Open] {
        let spec = measurement(circulation, 100)
            .paper2_spec(circulation)
            .expect("valid");
        out.push(time_runs(
            format!(
                "paper-2 heuristic {circulation}, 50 starts, 100 samples, {} threads",
                rayon::current_num_threads()
            ),
            reps(10).max(3),
            |i| {
                let opts = EstimationOptions {
                    seed: i as u64,
                    ..Default::default()
                };
                estimate(&spec, &opts, &Progress::none()).expect("estimates");
            },
        ));
    }
}

/// A measured visit end to end as the service's worker fits it, the profile likelihoods
/// of every free parameter around the estimate, and the posterior around it.
fn visit_timings(
    name: &str,
    m: &Measurement,
    circulation: Circulation,
    reps: &dyn Fn(usize) -> usize,
    out: &mut Vec<Timing>,
) {
    let threads = rayon::current_num_threads();
    let options = EstimationOptions::default();
    out.push(time_runs(
        format!(
            "{name}, {circulation} loop: heuristic + uncertainty + alignment, {threads} threads"
        ),
        reps(10).max(3),
        |_| {
            fit_visit(m, circulation, &options, &Progress::none()).expect("fits");
        },
    ));
    let spec = m.paper2_spec(circulation).expect("valid");
    let fit = fit_visit(m, circulation, &options, &Progress::none()).expect("fits");
    let x = spec.vector_of(&fit.estimate.params);
    out.push(time_runs(
        format!(
            "{name}, {circulation} loop: profiles of all {} free parameters, {threads} threads",
            x.len()
        ),
        reps(10).max(3),
        |_| {
            profiles(&spec, m.pressure.len(), &x, &options.trf, &Progress::none())
                .expect("profiles");
        },
    ));
    if circulation == Circulation::Open {
        let noise = crate::fit::windkessel::WaveformNoise {
            pressure: fit.likelihood.noise.pressure,
            flow: fit.likelihood.noise.flow,
        };
        out.push(time_runs(
            format!("{name}: isolated Windkessel beside the fit (9 starts, 6 interval ends)"),
            reps(50).max(5),
            |_| {
                crate::fit::windkessel::fit_windkessel(m, noise).expect("fits");
            },
        ));
    }
    out.push(posterior_timing(name, m, circulation, &fit, reps));
}

/// The posterior of a fitted visit with its default chains; its smallest ESS (of one
/// run) is quoted beside the time.
fn posterior_timing(
    name: &str,
    m: &Measurement,
    circulation: Circulation,
    fit: &VisitFit,
    reps: &dyn Fn(usize) -> usize,
) -> Timing {
    let threads = rayon::current_num_threads();
    let options = EstimationOptions::default();
    let centre = fit.uncertainty.centre(&fit.estimate.params);
    let posterior_options = PosteriorOptions::for_model(circulation);
    let run = |seed: u64| {
        let visit = FittedVisit {
            measurement: m,
            circulation,
            noise: Some(fit.likelihood.noise),
            centre: &centre,
            local: Some(&fit.uncertainty),
        };
        let settings = PosteriorOptions {
            seed,
            ..posterior_options.clone()
        };
        visit_posterior(&visit, &options, &settings, &Progress::none()).expect("samples")
    };
    let first = run(0).sampler;
    let mut timing = time_runs(String::new(), reps(5).max(3), |i| {
        run(i as u64);
    });
    let ess = first.min_ess_bulk.min(first.min_ess_tail);
    let verdict = if first.reliable {
        "reliable"
    } else {
        "unreliable"
    };
    timing.name = format!(
        "{name}, {circulation} loop: posterior, {} chains x ({} + {}) NUTS, smallest ESS {ess:.0} ({:.0}/s), {verdict}, {threads} threads",
        first.chains,
        first.warmup,
        first.draws,
        ess / timing.median_s,
    );
    timing
}

/// The benchmark's Sobol study on the rayon pool (fewer base samples when `quick`).
fn sobol_timing(quick: bool) -> Timing {
    let threads = rayon::current_num_threads();
    let samples = if quick { 250 } else { 2500 };
    let study = sobol_study(samples);
    time_runs(
        format!(
            "Sobol study, closed loop, {samples} base samples x 9 parameters ({} simulations) + 100 bootstrap draws, {threads} threads",
            samples * 11
        ),
        3,
        |_| {
            crate::analysis::sensitivity::model_sensitivity(&study, &Progress::none())
                .expect("study");
        },
    )
}

/// Human-readable report.
pub fn format_report(timings: &[Timing], memory: &[Memory]) -> String {
    let mut s = String::from("median wall time   runs  what\n");
    for t in timings {
        let (value, unit) = if t.median_s < 1e-3 {
            (t.median_s * 1e6, "µs")
        } else if t.median_s < 1.0 {
            (t.median_s * 1e3, "ms")
        } else {
            (t.median_s, "s ")
        };
        s.push_str(&format!("{value:>12.1} {unit} {:>6}  {}\n", t.runs, t.name));
    }
    if !memory.is_empty() {
        s.push_str("\n    peak RSS  what\n");
    }
    for m in memory {
        let rss = match m.peak_rss_bytes {
            Some(b) => format!("{:>9.1} MB", b as f64 / 1e6),
            None => format!("{:>12}", "n/a"),
        };
        s.push_str(&format!("{rss}  {}\n", m.name));
    }
    s
}

/// Claim latency of the job queue on the store at `pool` while it holds `queued` jobs:
/// `claims` claims one after the other, then the same number by `claimers` workers at
/// once (each claim must take a different job, checked). The store must hold no jobs,
/// and keeps the benchmark's (queued through the queue as any analysis is): use a
/// scratch store.
pub async fn queue(
    pool: &sqlx::AnyPool,
    queued: usize,
    claims: usize,
    claimers: usize,
) -> anyhow::Result<Vec<Timing>> {
    use crate::jobs::queue;
    let existing: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM jobs")
        .fetch_one(pool)
        .await?;
    anyhow::ensure!(
        existing == 0,
        "the store holds {existing} jobs: run the queue benchmark on a new database"
    );
    let placeholder = queue::NewAnalysis {
        kind: queue::JobKind::Sensitivity,
        model: Circulation::Open,
        fit: None,
        request: "{}".into(),
        planned: 1,
    };
    for _ in 0..queued + 2 * claims {
        queue::enqueue_analysis(pool, &placeholder, i64::MAX, None)
            .await?
            .ok_or_else(|| anyhow::anyhow!("the queue refused a job"))?;
    }
    let mut sequential = Vec::with_capacity(claims);
    for _ in 0..claims {
        let t0 = Instant::now();
        queue::claim(pool, "bench", 60.0)
            .await?
            .ok_or_else(|| anyhow::anyhow!("queue ran dry"))?;
        sequential.push(t0.elapsed().as_secs_f64());
    }
    let mut tasks = tokio::task::JoinSet::new();
    for c in 0..claimers {
        let pool = pool.clone();
        let share = claims / claimers;
        tasks.spawn(async move {
            let mut out = Vec::with_capacity(share);
            for _ in 0..share {
                let t0 = Instant::now();
                let job = queue::claim(&pool, &format!("bench-{c}"), 60.0).await?;
                out.push((t0.elapsed().as_secs_f64(), job.map(|j| j.id)));
            }
            anyhow::Ok(out)
        });
    }
    let mut concurrent = Vec::new();
    let mut ids = std::collections::BTreeSet::new();
    while let Some(done) = tasks.join_next().await {
        for (seconds, id) in done?? {
            let id = id.ok_or_else(|| anyhow::anyhow!("queue ran dry"))?;
            anyhow::ensure!(ids.insert(id), "job {id} was claimed twice");
            concurrent.push(seconds);
        }
    }
    let runs = concurrent.len();
    Ok(vec![
        Timing {
            name: format!("claim one job, {queued} queued, one worker"),
            median_s: median(sequential),
            runs: claims,
        },
        Timing {
            name: format!("claim one job, {queued} queued, {claimers} workers at once"),
            median_s: median(concurrent),
            runs,
        },
    ])
}
