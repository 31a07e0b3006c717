//! Criterion benches of the numerical core, on the cases `hemotwin bench` times
//! (`hemotwin::bench`), so a change's effect is measured the same way every time:
//! `cargo bench --bench core` (add `-- --save-baseline before` / `--baseline before` to
//! compare two versions).
//!
//! - `steady_state/{closed,open}`: one periodic steady state, 100 samples;
//! - `fit/{closed_7,open_5}`: one paper-2 fit from a uniform start, exact Jacobian;
//! - `heuristic/{closed,open}`: paper 2's 30 + 20 starts on the rayon pool.

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use hemotwin::bench::{measurement, truth, uniform_starts};
use hemotwin::fit::estimate::{EstimationOptions, default_fit_options, estimate, fit_from};
use hemotwin::fit::problem::JacobianMethod;
use hemotwin::model::{Circulation, SimulationOptions, simulate};
use std::hint::black_box;

fn steady_state(c: &mut Criterion) {
    let mut group = c.benchmark_group("steady_state");
    group.sample_size(100);
    let opts = SimulationOptions::default();
    for circulation in [Circulation::Closed, Circulation::Open] {
        group.bench_function(BenchmarkId::from_parameter(circulation), |b| {
            b.iter(|| simulate(circulation, black_box(&truth()), &opts).expect("simulates"))
        });
    }
    group.finish();
}

fn fit(c: &mut Criterion) {
    let mut group = c.benchmark_group("fit");
    group.sample_size(100);
    for (circulation, free) in [(Circulation::Closed, 7), (Circulation::Open, 5)] {
        let m = measurement(circulation, 100);
        let mut spec = m.paper2_spec(circulation).expect("valid measurement");
        spec.free.truncate(free);
        let starts = uniform_starts(&spec, 30, 5);
        let trf = default_fit_options();
        let mut next = 0;
        group.bench_function(format!("{circulation}_{free}"), |b| {
            b.iter(|| {
                next = (next + 1) % starts.len();
                fit_from(&spec, 100, &starts[next], &trf, JacobianMethod::Exact, 1)
            })
        });
    }
    group.finish();
}

fn heuristic(c: &mut Criterion) {
    let mut group = c.benchmark_group("heuristic");
    group.sample_size(10);
    for circulation in [Circulation::Closed, Circulation::Open] {
        let spec = measurement(circulation, 100)
            .paper2_spec(circulation)
            .expect("valid measurement");
        let opts = EstimationOptions::default();
        group.bench_function(BenchmarkId::from_parameter(circulation), |b| {
            b.iter(|| {
                estimate(&spec, &opts, &hemotwin::progress::Progress::none()).expect("estimates")
            })
        });
    }
    group.finish();
}

criterion_group!(benches, steady_state, fit, heuristic);
criterion_main!(benches);
