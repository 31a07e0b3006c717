//! Sobol indices: the estimators against the Ishigami function's closed-form indices,
//! and the model study against paper 1's Table 4.

use hemotwin::analysis::sensitivity::{
    OutputGroup, OutputKind, SaltelliDesign, SensitivitySetup, analyse, model_sensitivity,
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
    let report = model_sensitivity(&setup).unwrap();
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

/// Progress counts simulations up to N·(d + 2); a callback that says stop ends the study
/// early with `Stopped`, having run only part of it.
#[test]
fn a_study_reports_its_progress_and_stops_when_asked() {
    use hemotwin::analysis::sensitivity::{SensitivityError, model_sensitivity_with_progress};
    use std::sync::Mutex;
    let mut setup = SensitivitySetup::relative(Circulation::Open, Params::PAPER1_TRUE, 0.1, 64);
    setup.bootstrap = 10;
    let total = setup.simulations();
    assert_eq!(total, 64 * 9);
    let seen = Mutex::new(Vec::new());
    model_sensitivity_with_progress(&setup, &|n| {
        seen.lock().unwrap().push(n);
        true
    })
    .unwrap();
    let seen = seen.into_inner().unwrap();
    assert_eq!(seen.iter().max(), Some(&total));
    assert!(
        seen.len() >= 50,
        "about a hundred updates, got {}",
        seen.len()
    );

    let calls = Mutex::new(0usize);
    let stopped = model_sensitivity_with_progress(&setup, &|n| {
        *calls.lock().unwrap() += 1;
        n < total / 10
    });
    assert_eq!(stopped.unwrap_err(), SensitivityError::Stopped);
    // The simulations already started when stop was asked finish; the rest are skipped.
    assert!(*calls.lock().unwrap() < 40, "{}", calls.lock().unwrap());
}
