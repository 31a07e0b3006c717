//! Sobol indices: the estimators against the Ishigami function's closed-form indices,
//! and the model study against paper 1's Table 4.

#[path = "common/reference.rs"]
mod reference;
use reference::numbers;

use hemotwin::analysis::sensitivity::{SensitivitySetup, model_sensitivity};
use hemotwin::analysis::sobol::{
    OutputGroup, OutputKind, OutputSensitivity, SaltelliDesign, SaltelliSums, analyse,
};
use hemotwin::model::{Circulation, ParamName, Params};
use std::f64::consts::PI;

/// Ishigami: f = sin x1 + a sin² x2 + b x3⁴ sin x1 on [−π, π]³, with closed-form
/// partial variances V1 = ½(1 + bπ⁴/5)², V2 = a²/8, V13 = 8b²π⁸/225, V = V1 + V2 + V13.
#[test]
fn saltelli_and_jansen_estimators_recover_the_ishigami_indices() {
    let (a, b) = (7.0, 0.1);
    let v1 = 0.5 * (1.0 + b * PI.powi(4) / 5.0).powi(2);
    let v2 = a * a / 8.0;
    let v13 = 8.0 * b * b * PI.powi(8) / 225.0;
    let v = v1 + v2 + v13;
    let main = [v1 / v, v2 / v, 0.0];
    let total = [(v1 + v13) / v, v2 / v, v13 / v];
    let design = SaltelliDesign::new(1 << 13, 3);
    let values: Vec<Vec<f64>> = design
        .points()
        .iter()
        .map(|u| {
            let x: Vec<f64> = u.iter().map(|&u| -PI + 2.0 * PI * u).collect();
            vec![x[0].sin() + a * x[1].sin().powi(2) + b * x[2].powi(4) * x[0].sin()]
        })
        .collect();
    let names = [ParamName::CAo, ParamName::RSys, ParamName::EMax];
    let groups = [OutputGroup {
        name: "f".into(),
        kind: OutputKind::Index,
        columns: 0..1,
    }];
    let result = analyse(&design, &names, &groups, &values, 200, 3);
    for p in &result[0].parameters {
        let i = names.iter().position(|&n| n == p.name).unwrap();
        assert!(
            (p.main.value - main[i]).abs() < 0.01,
            "S_M{}: {} vs {}",
            i + 1,
            p.main.value,
            main[i]
        );
        assert!(
            (p.total.value - total[i]).abs() < 0.01,
            "S_T{}: {} vs {}",
            i + 1,
            p.total.value,
            total[i]
        );
        // The bootstrap intervals hold the estimate and the truth.
        for (e, truth) in [(p.main, main[i]), (p.total, total[i])] {
            assert!(e.ci95[0] <= e.value && e.value <= e.ci95[1], "{e:?}");
            assert!(
                e.ci95[0] - 0.01 <= truth && truth <= e.ci95[1] + 0.01,
                "{e:?} vs {truth}"
            );
        }
    }
    assert_eq!(
        result[0].ranking,
        vec![ParamName::CAo, ParamName::RSys, ParamName::EMax]
    );
}

/// A linear function: S_M = S_T = a_i² Var(x_i) / Σ a_j² Var(x_j) exactly, and the
/// time-weighted average of two outputs weighs each by its variance.
#[test]
fn variance_weighting_of_waveform_indices_follows_eq_5() {
    let design = SaltelliDesign::new(1 << 12, 2);
    // Output 0 = x1 (variance 1/12), output 1 = 3·x2 (variance 9/12).
    let values: Vec<Vec<f64>> = design
        .points()
        .iter()
        .map(|u| vec![u[0], 3.0 * u[1]])
        .collect();
    let names = [ParamName::CAo, ParamName::RSys];
    let groups = [OutputGroup {
        name: "w".into(),
        kind: OutputKind::Waveform,
        columns: 0..2,
    }];
    let result = analyse(&design, &names, &groups, &values, 0, 0);
    let by = |n: ParamName| result[0].parameters.iter().find(|p| p.name == n).unwrap();
    // TAS = (1·(1/12) + 0·(9/12)) / (10/12) = 0.1 for x1, 0.9 for x2.
    assert!((by(ParamName::CAo).total.value - 0.1).abs() < 0.005);
    assert!((by(ParamName::RSys).total.value - 0.9).abs() < 0.005);
    assert!((by(ParamName::RSys).main.value - 0.9).abs() < 0.005);
}

/// Paper 1 Table 4, TAS_T(P_ao) of the nine parameters of the closed loop, ±10 % around
/// the Table 1 values, 2500 base samples.
const TABLE_4_P_AO: [(ParamName, f64); 9] = [
    (ParamName::VTot, 6.8e-1),
    (ParamName::EMax, 1.1e-1),
    (ParamName::CAo, 8.3e-2),
    (ParamName::RSys, 6.5e-2),
    (ParamName::TPeak, 3.6e-2),
    (ParamName::CSv, 2.4e-2),
    (ParamName::EMin, 1.3e-2),
    (ParamName::ZAo, 3.0e-4),
    (ParamName::RMv, 2.0e-4),
];

#[test]
fn the_aortic_pressure_ranking_reproduces_paper_1_table_4() {
    let setup = SensitivitySetup {
        bootstrap: 50,
        ..SensitivitySetup::relative(Circulation::Closed, Params::PAPER1_TRUE, 0.1, 2500)
    };
    let report = model_sensitivity(&setup, &hemotwin::progress::Progress::none()).unwrap();
    assert_eq!(report.simulations, 2500 * 11);
    assert_eq!(report.rows_dropped, 0);
    let p_ao = report.outputs.iter().find(|o| o.output == "p_ao").unwrap();
    let top5: Vec<ParamName> = TABLE_4_P_AO[..5].iter().map(|(n, _)| *n).collect();
    assert_eq!(p_ao.ranking[..5], top5[..], "{:?}", p_ao.ranking);
    for (name, table) in &TABLE_4_P_AO[..5] {
        let ours = p_ao
            .parameters
            .iter()
            .find(|p| p.name == *name)
            .unwrap()
            .total
            .value;
        assert!(
            ours / table < 1.5 && table / ours < 1.5,
            "TAS_T(P_ao) of {name}: {ours:.3e}, Table 4 {table:.1e}"
        );
    }
    let c_sv = p_ao
        .parameters
        .iter()
        .find(|p| p.name == ParamName::CSv)
        .unwrap();
    println!("TAS_T(P_ao): {:#?}", p_ao.parameters);
    assert!(c_sv.total.value > 0.0 && c_sv.total.ci95[0] <= c_sv.total.value);
}

/// Progress counts simulations up to N·(d + 2), about a hundred reports; a callback that
/// says stop ends the study early with `Stopped`, having run only part of it.
#[test]
fn a_study_reports_its_progress_and_stops_when_asked() {
    use hemotwin::analysis::sensitivity::{SensitivityError, model_sensitivity};
    use hemotwin::progress::Progress;
    use std::sync::Mutex;
    let mut setup = SensitivitySetup::relative(Circulation::Open, Params::PAPER1_TRUE, 0.1, 64);
    setup.bootstrap = 10;
    let total = setup.simulations();
    assert_eq!(total, 64 * 9);
    let seen = Mutex::new(Vec::new());
    let record = |n: usize| {
        seen.lock().unwrap().push(n);
        true
    };
    model_sensitivity(&setup, &Progress::new(&record)).unwrap();
    let seen = seen.into_inner().unwrap();
    // Reported every total/100 simulations: the last report is within one step of the end.
    let last = *seen.iter().max().unwrap();
    assert!(
        last <= total && last > total - total / 100,
        "{last} of {total}"
    );
    assert!(
        seen.len() >= 50,
        "about a hundred updates, got {}",
        seen.len()
    );

    let calls = Mutex::new(0usize);
    let stop_early = |n: usize| {
        *calls.lock().unwrap() += 1;
        n < total / 10
    };
    let stopped = model_sensitivity(&setup, &Progress::new(&stop_early));
    assert_eq!(stopped.unwrap_err(), SensitivityError::Stopped);
    // The simulations already started when stop was asked finish; the rest are skipped.
    assert!(*calls.lock().unwrap() < 40, "{}", calls.lock().unwrap());
}

/// The cases of `fixtures/sobol_salib.json` (made by `fixtures/make_sobol_fixtures.py`
/// with SALib 1.6.0): hemotwin's design, the outputs on it, and SALib's indices.
fn salib_cases() -> Vec<serde_json::Value> {
    let json: serde_json::Value =
        serde_json::from_str(include_str!("fixtures/sobol_salib.json")).unwrap();
    json["cases"].as_array().unwrap().clone()
}

const FIXTURE_NAMES: [ParamName; 5] = [
    ParamName::CAo,
    ParamName::RSys,
    ParamName::EMax,
    ParamName::TPeak,
    ParamName::CSv,
];

/// The design of a fixture case, checked to be the one SALib evaluated, and hemotwin's
/// indices of its outputs (shifted by `offset`) with `bootstrap` draws, in parameter order.
fn fixture_indices(
    case: &serde_json::Value,
    offset: f64,
    bootstrap: usize,
) -> Vec<hemotwin::analysis::sobol::ParameterIndices> {
    let (d, n) = (
        case["dims"].as_u64().unwrap() as usize,
        case["rows"].as_u64().unwrap() as usize,
    );
    let design = SaltelliDesign::new(n, d);
    let matrix = |key: &str| -> Vec<Vec<f64>> {
        case[key].as_array().unwrap().iter().map(numbers).collect()
    };
    assert_eq!(design.a, matrix("a"), "{}: A is SALib's", case["name"]);
    assert_eq!(design.b, matrix("b"), "{}: B is SALib's", case["name"]);
    let values: Vec<Vec<f64>> = numbers(&case["y"])
        .iter()
        .map(|&y| vec![y + offset])
        .collect();
    let groups = [OutputGroup {
        name: "f".into(),
        kind: OutputKind::Index,
        columns: 0..1,
    }];
    let names = &FIXTURE_NAMES[..d];
    let result = analyse(&design, names, &groups, &values, bootstrap, 5);
    names
        .iter()
        .map(|n| {
            result[0]
                .parameters
                .iter()
                .find(|p| p.name == *n)
                .unwrap()
                .clone()
        })
        .collect()
}

/// On the same design and outputs, the main and total indices are SALib's S1 and ST (the
/// same estimators, the main one on outputs centred at their mean), and the bootstrap
/// intervals' half-widths are within a factor 1.5 of SALib's S1_conf and ST_conf (1.96
/// standard deviations of its resampled indices; ours are percentile intervals of other
/// draws).
#[test]
fn main_and_total_indices_and_their_intervals_agree_with_salib() {
    for case in salib_cases() {
        let ours = fixture_indices(&case, 0.0, 1000);
        let (s1, s1_conf, st, st_conf) = (
            numbers(&case["S1"]),
            numbers(&case["S1_conf"]),
            numbers(&case["ST"]),
            numbers(&case["ST_conf"]),
        );
        println!("{}:", case["name"]);
        println!(
            "   i  S_M ours     SALib S1   half-width ours  S1_conf  ratio | S_T ours     SALib ST   half-width ours  ST_conf  ratio"
        );
        for (i, p) in ours.iter().enumerate() {
            let half = |e: &hemotwin::analysis::sobol::Estimate| 0.5 * (e.ci95[1] - e.ci95[0]);
            let (hm, ht) = (half(&p.main), half(&p.total));
            println!(
                "   {i}  {:<11.6} {:<10.6} {hm:<16.5} {:<8.5} {:<5.3} | {:<11.6} {:<10.6} {ht:<16.5} {:<8.5} {:.3}",
                p.main.value,
                s1[i],
                s1_conf[i],
                hm / s1_conf[i],
                p.total.value,
                st[i],
                st_conf[i],
                ht / st_conf[i]
            );
            assert!(
                (p.main.value - s1[i]).abs() < 1e-9,
                "{} S1[{i}]: {} vs SALib {}",
                case["name"],
                p.main.value,
                s1[i]
            );
            assert!(
                (p.total.value - st[i]).abs() < 1e-9,
                "{} ST[{i}]: {} vs SALib {}",
                case["name"],
                p.total.value,
                st[i]
            );
            for (what, ours, salib) in [("S1", hm, s1_conf[i]), ("ST", ht, st_conf[i])] {
                assert!(
                    ours / salib < 1.5 && salib / ours < 1.5,
                    "{} {what}_conf[{i}]: half-width {ours} vs SALib {salib}",
                    case["name"]
                );
            }
        }
    }
}

/// Adding a constant to the output changes neither the main indices nor the width of
/// their intervals: the main estimator works on centred outputs (an uncentred f(B) would
/// widen the intervals in proportion to the output's mean).
#[test]
fn a_constant_added_to_the_output_changes_no_index_nor_interval() {
    for case in salib_cases() {
        let base = fixture_indices(&case, 0.0, 200);
        let shifted = fixture_indices(&case, 1000.0, 200);
        for (i, (p, q)) in base.iter().zip(&shifted).enumerate() {
            for (e, f) in [(p.main, q.main), (p.total, q.total)] {
                assert!(
                    (e.value - f.value).abs() < 1e-9,
                    "{} [{i}]: {e:?} vs {f:?} after +1000",
                    case["name"]
                );
                let (w, v) = (e.ci95[1] - e.ci95[0], f.ci95[1] - f.ci95[0]);
                assert!(
                    v <= 1.02 * w + 1e-12 && w <= 1.02 * v + 1e-12,
                    "{} [{i}]: interval {:?} became {:?} after +1000",
                    case["name"],
                    e.ci95,
                    f.ci95
                );
            }
        }
    }
}

/// A design of 300 rows in 3 dimensions with three outputs per point: the Ishigami
/// function plus 120 (an index) and a two-sample "waveform"; the groups, and the outputs
/// laid out as `SaltelliDesign::points`.
fn three_outputs() -> (SaltelliDesign, [OutputGroup; 2], Vec<Vec<f64>>) {
    let design = SaltelliDesign::new(300, 3);
    let values = design
        .points()
        .iter()
        .map(|u| {
            let x: Vec<f64> = u.iter().map(|&u| -PI + 2.0 * PI * u).collect();
            let f = x[0].sin() + 7.0 * x[1].sin().powi(2) + 0.1 * x[2].powi(4) * x[0].sin();
            vec![120.0 + f, 3.0 * x[0] + x[1] * x[2], (x[2] - x[0]).cos()]
        })
        .collect();
    let groups = [
        OutputGroup {
            name: "f".into(),
            kind: OutputKind::Index,
            columns: 0..1,
        },
        OutputGroup {
            name: "w".into(),
            kind: OutputKind::Waveform,
            columns: 1..3,
        },
    ];
    (design, groups, values)
}

const THREE: [ParamName; 3] = [ParamName::CAo, ParamName::RSys, ParamName::EMax];

/// The outputs of base rows `rows`, laid out as `SaltelliSums::add` takes them.
fn rows_of(values: &[Vec<f64>], n: usize, d: usize, rows: &[usize]) -> Vec<f64> {
    rows.iter()
        .flat_map(|&j| (0..d + 2).flat_map(move |block| values[block * n + j].clone()))
        .collect()
}

fn assert_close(a: &[OutputSensitivity], b: &[OutputSensitivity], tol: f64) {
    for (a, b) in a.iter().zip(b) {
        assert_eq!(a.ranking, b.ranking);
        for (p, q) in a.parameters.iter().zip(&b.parameters) {
            for (e, f) in [(p.main, q.main), (p.total, q.total)] {
                let close = |x: f64, y: f64| (x - y).abs() <= tol;
                assert!(
                    close(e.value, f.value)
                        && close(e.ci95[0], f.ci95[0])
                        && close(e.ci95[1], f.ci95[1]),
                    "{} {}: {e:?} vs {f:?}",
                    a.output,
                    p.name
                );
            }
        }
    }
}

/// The sums do not depend on how the rows arrive: in one batch, in uneven batches, in
/// reverse order, they give the indices and intervals of `analyse`.
#[test]
fn sums_give_the_same_indices_whatever_batches_the_rows_come_in() {
    let (design, groups, values) = three_outputs();
    let (n, d) = (design.rows(), design.dims);
    let reference = analyse(&design, &THREE, &groups, &values, 100, 7);
    let all: Vec<usize> = (0..n).collect();
    let reversed: Vec<usize> = (0..n).rev().collect();
    for batches in [
        vec![all.clone()],
        vec![all[..1].to_vec(), all[1..97].to_vec(), all[97..].to_vec()],
        reversed.chunks(64).map(<[usize]>::to_vec).collect(),
    ] {
        let mut sums = SaltelliSums::new(n, d, &groups, 100, 7);
        for rows in &batches {
            sums.add(rows, &rows_of(&values, n, d, rows));
        }
        assert_close(&sums.finish(&THREE), &reference, 1e-12);
    }
}

/// A base row never added (its simulations failed) weighs nothing: the estimates are
/// those of the design without it, centre included.
#[test]
fn a_row_left_out_weighs_nothing() {
    let (design, groups, values) = three_outputs();
    let (n, d) = (design.rows(), design.dims);
    let kept: Vec<usize> = (0..n).filter(|&j| j != 5 && j != 150).collect();
    let mut sums = SaltelliSums::new(n, d, &groups, 50, 1);
    sums.add(&kept, &rows_of(&values, n, d, &kept));
    let ours = sums.finish(&THREE);
    let smaller = SaltelliDesign {
        dims: d,
        a: kept.iter().map(|&j| design.a[j].clone()).collect(),
        b: kept.iter().map(|&j| design.b[j].clone()).collect(),
    };
    let smaller_values: Vec<Vec<f64>> = (0..d + 2)
        .flat_map(|block| kept.iter().map(move |&j| block * n + j))
        .map(|i| values[i].clone())
        .collect();
    let theirs = analyse(&smaller, &THREE, &groups, &smaller_values, 0, 0);
    for (a, b) in ours.iter().zip(&theirs) {
        for (p, q) in a.parameters.iter().zip(&b.parameters) {
            assert!(
                (p.main.value - q.main.value).abs() < 1e-12,
                "{p:?} vs {q:?}"
            );
            assert!(
                (p.total.value - q.total.value).abs() < 1e-12,
                "{p:?} vs {q:?}"
            );
            assert!(p.main.ci95[0] < p.main.value && p.main.value < p.main.ci95[1]);
        }
    }
}

/// The bootstrap is seeded: the same seed gives the same intervals, another seed others
/// (draw k is seeded with seed + k, so seeds closer than the number of draws share most
/// of their draws).
#[test]
fn the_bootstrap_is_reproducible_from_its_seed() {
    let (design, groups, values) = three_outputs();
    let once = analyse(&design, &THREE, &groups, &values, 50, 3);
    let again = analyse(&design, &THREE, &groups, &values, 50, 3);
    assert_eq!(once, again);
    let other = analyse(&design, &THREE, &groups, &values, 50, 1000);
    assert_ne!(
        once[0].parameters[0].main.ci95,
        other[0].parameters[0].main.ci95
    );
    assert_eq!(
        once[0].parameters[0].main.value,
        other[0].parameters[0].main.value
    );
}
