//! Exact parameter derivatives of the periodic cycle against central finite differences.

use hemotwin::model::{
    Alignment, Circulation, ParamName, Params, Sampling, SimulationOptions, Tolerances, simulate,
};

fn options(alignment: Alignment, sensitivities: Vec<ParamName>) -> SimulationOptions {
    SimulationOptions {
        sampling: Sampling::Uniform(60),
        alignment,
        steady_state: hemotwin::model::SteadyState::Periodic {
            tol: 1e-13,
            max_cycles: 60,
        },
        tolerances: Tolerances {
            rtol: 1e-12,
            atol: 1e-12,
        },
        sensitivities,
        ..Default::default()
    }
}

/// Every parameter of the loop that the periodic cycle can be differentiated by (all
/// but the period).
fn differentiable(circulation: Circulation) -> Vec<ParamName> {
    circulation
        .parameters()
        .iter()
        .copied()
        .filter(|&n| n != ParamName::Period)
        .collect()
}

fn assert_close(what: &str, analytic: &[f64], numeric: &[f64]) {
    let scale = numeric.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1e-8);
    for (k, (a, n)) in analytic.iter().zip(numeric).enumerate() {
        assert!(
            (a - n).abs() <= 2e-4 * scale + 1e-8,
            "{what}[{k}]: exact {a:.8e} vs finite difference {n:.8e} (scale {scale:.3e})"
        );
    }
}

#[test]
fn exact_sensitivities_match_central_differences() {
    let sets = [
        Params::PAPER1_TRUE,
        Params {
            c_ao: 0.6,
            c_sv: Some(25.0),
            e_max: 3.0,
            e_min: 0.055,
            r_mv: 0.02,
            r_sys: 1.8,
            period: 0.75,
            t_peak: 0.25,
            v_tot: Some(700.0),
            z_ao: 0.07,
        },
    ];
    for circulation in [Circulation::Closed, Circulation::Open] {
        let names = differentiable(circulation);
        for (case, p) in sets.iter().enumerate() {
            for alignment in [Alignment::CycleStart, Alignment::ValveOpening] {
                let sim = simulate(circulation, p, &options(alignment, names.clone())).unwrap();
                let s = sim.sensitivities.as_ref().unwrap();
                for (j, &name) in names.iter().enumerate() {
                    let h = 1e-5 * p.get(name);
                    let plus = simulate(
                        circulation,
                        &p.with(name, p.get(name) + h),
                        &options(alignment, vec![]),
                    )
                    .unwrap();
                    let minus = simulate(
                        circulation,
                        &p.with(name, p.get(name) - h),
                        &options(alignment, vec![]),
                    )
                    .unwrap();
                    let diff = |a: &[f64], b: &[f64]| -> Vec<f64> {
                        a.iter().zip(b).map(|(x, y)| (x - y) / (2.0 * h)).collect()
                    };
                    let label =
                        |q: &str| format!("{circulation} case {case} {alignment:?} d{q}/d{name}");
                    assert_close(&label("p_ao"), &s.p_ao[j], &diff(&plus.p_ao, &minus.p_ao));
                    assert_close(&label("q_ao"), &s.q_ao[j], &diff(&plus.q_ao, &minus.q_ao));
                    assert_close(&label("p_sv"), &s.p_sv[j], &diff(&plus.p_sv, &minus.p_sv));
                    assert_close(&label("v_lv"), &s.v_lv[j], &diff(&plus.v_lv, &minus.v_lv));
                    let scalar = |a: f64, b: f64| vec![(a - b) / (2.0 * h)];
                    assert_close(
                        &label("sv"),
                        &[s.sv[j]],
                        &scalar(plus.indices.sv, minus.indices.sv),
                    );
                    assert_close(
                        &label("map"),
                        &[s.map[j]],
                        &scalar(plus.indices.map, minus.indices.map),
                    );
                    if circulation == Circulation::Closed {
                        assert_close(
                            &label("mvp"),
                            &[s.mvp[j]],
                            &scalar(plus.indices.mvp, minus.indices.mvp),
                        );
                    } else {
                        assert_eq!(s.mvp[j], 0.0, "the open loop's venous pressure is fixed");
                    }
                    if alignment == Alignment::ValveOpening {
                        assert_close(
                            &label("t_offset"),
                            &[s.t_offset[j]],
                            &scalar(plus.t_offset, minus.t_offset),
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn derivatives_are_refused_for_the_period_and_fixed_cycle_counts() {
    let p = Params::PAPER1_TRUE;
    assert!(
        simulate(
            Circulation::Closed,
            &p,
            &options(Alignment::CycleStart, vec![ParamName::Period])
        )
        .is_err()
    );
    let cycles = SimulationOptions {
        steady_state: hemotwin::model::SteadyState::Cycles(10),
        sensitivities: vec![ParamName::RSys],
        ..Default::default()
    };
    assert!(simulate(Circulation::Closed, &p, &cycles).is_err());
}

/// The closed loop's V_tot derivatives, which are read off the periodic cycle (it scales
/// with V_tot − P_th·(C_ao + C_sv) on the pressures measured from P_th) rather than
/// integrated, against central differences of every output. The cycle is affine in V_tot,
/// so the differences are exact up to the integration error: the bound, 1e-8 of each
/// output's scale, is 20 000 times tighter than for the integrated directions, and
/// leaving out P_th (an error of ~4 % in the pressures) fails it.
#[test]
fn the_volume_derivatives_read_off_the_cycle_match_central_differences() {
    let sets = [
        Params::PAPER1_TRUE,
        Params {
            c_ao: 0.6,
            c_sv: Some(25.0),
            v_tot: Some(700.0),
            ..Params::PAPER1_TRUE
        },
    ];
    let close = |what: &str, analytic: f64, numeric: f64, scale: f64| {
        assert!(
            (analytic - numeric).abs() <= 1e-8 * scale,
            "{what}: read off {analytic:.10e} vs finite difference {numeric:.10e}"
        );
    };
    for (case, p) in sets.iter().enumerate() {
        for alignment in [Alignment::CycleStart, Alignment::ValveOpening] {
            let opts = |names: Vec<ParamName>| options(alignment, names);
            let sim = simulate(Circulation::Closed, p, &opts(vec![ParamName::VTot])).unwrap();
            let s = sim.sensitivities.as_ref().unwrap();
            assert_eq!(s.params, vec![ParamName::VTot]);
            let v_tot = p.v_tot.unwrap();
            let h = 1e-3 * v_tot;
            let at = |v: f64| {
                simulate(
                    Circulation::Closed,
                    &p.with(ParamName::VTot, v),
                    &opts(vec![]),
                )
                .unwrap()
            };
            let (up, down) = (at(v_tot + h), at(v_tot - h));
            let d = |a: f64, b: f64| (a - b) / (2.0 * h);
            let label = |q: &str| format!("case {case} {alignment:?} d{q}/dV_tot");
            for (name, analytic, plus, minus) in [
                ("p_ao", &s.p_ao[0], &up.p_ao, &down.p_ao),
                ("q_ao", &s.q_ao[0], &up.q_ao, &down.q_ao),
                ("p_sv", &s.p_sv[0], &up.p_sv, &down.p_sv),
                ("v_lv", &s.v_lv[0], &up.v_lv, &down.v_lv),
            ] {
                let numeric: Vec<f64> = plus.iter().zip(minus).map(|(a, b)| d(*a, *b)).collect();
                let scale = numeric.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                for (k, (a, n)) in analytic.iter().zip(&numeric).enumerate() {
                    close(&label(&format!("{name}[{k}]")), *a, *n, scale);
                }
            }
            let (iu, id) = (&up.indices, &down.indices);
            for (name, analytic, numeric) in [
                ("sv", s.sv[0], d(iu.sv, id.sv)),
                ("p_sys", s.p_sys[0], d(iu.p_sys, id.p_sys)),
                ("p_dia", s.p_dia[0], d(iu.p_dia, id.p_dia)),
                ("q_max", s.q_max[0], d(iu.q_max, id.q_max)),
                ("map", s.map[0], d(iu.map, id.map)),
                ("mvp", s.mvp[0], d(iu.mvp, id.mvp)),
                (
                    "V_sa(0)",
                    s.start[0][0],
                    d(up.initial_state[0], down.initial_state[0]),
                ),
                (
                    "V_lv(0)",
                    s.start[0][1],
                    d(up.initial_state[2], down.initial_state[2]),
                ),
            ] {
                close(&label(name), analytic, numeric, numeric.abs());
            }
            assert_eq!(s.t_offset[0], 0.0);
            close(&label("t_offset"), 0.0, d(up.t_offset, down.t_offset), 1e-5);
        }
    }
}

/// d(V_sa(0), V_lv(0))/dθ of the periodic start state against central differences of the
/// periodic states themselves (what a fit's warm start at a trial point is moved by).
#[test]
fn the_periodic_start_state_moves_as_its_derivative_says() {
    let p = Params {
        r_mv: 0.02,
        e_min: 0.055,
        ..Params::PAPER1_TRUE
    };
    for circulation in [Circulation::Closed, Circulation::Open] {
        let names = differentiable(circulation);
        let sim = simulate(
            circulation,
            &p,
            &options(Alignment::ValveOpening, names.clone()),
        )
        .unwrap();
        let start = &sim.sensitivities.as_ref().unwrap().start;
        assert_eq!(start.len(), names.len());
        for (j, &name) in names.iter().enumerate() {
            let h = 1e-5 * p.get(name);
            let at = |v: f64| {
                simulate(
                    circulation,
                    &p.with(name, v),
                    &options(Alignment::ValveOpening, vec![]),
                )
                .unwrap()
                .initial_state
            };
            let (up, down) = (at(p.get(name) + h), at(p.get(name) - h));
            let numeric = [(up[0] - down[0]) / (2.0 * h), (up[2] - down[2]) / (2.0 * h)];
            assert_close(
                &format!("{circulation} d(V_sa, V_lv)/d{name}"),
                &start[j],
                &numeric,
            );
        }
    }
}

/// A differentiated Newton cycle that ends the iteration on its linearised step (as
/// fits allow) reports the cycle the converged iteration reports: every waveform, index,
/// the sample origin and the start state agree to far below the integrated cycle's own
/// periodicity residual, and the derivatives to the order of that residual.
#[test]
fn a_linearised_newton_finish_reports_the_converged_cycle() {
    for circulation in [Circulation::Closed, Circulation::Open] {
        let names = differentiable(circulation);
        let exact = SimulationOptions {
            sample_window: hemotwin::model::FIT_SAMPLE_WINDOW,
            ..options(Alignment::ValveOpening, names.clone())
        };
        let p = Params::PAPER1_TRUE;
        let converged = simulate(circulation, &p, &exact).unwrap();
        assert!(!converged.convergence.linearised);
        // A start 0.1 % off the periodic state: one Newton cycle at the approach
        // tolerances leaves ~1e-7…1e-6, where the differentiated cycle's Newton step is
        // applied to first order.
        let x = converged.initial_state;
        let off = [x[0] * 1.001, x[1], x[2] * 0.999];
        let linearised_opts = SimulationOptions {
            warm_start: Some(off),
            linearise_below: hemotwin::model::FIT_LINEARISE_BELOW,
            ..exact.clone()
        };
        let sim = simulate(circulation, &p, &linearised_opts).unwrap();
        let c = sim.convergence;
        assert!(
            c.linearised && c.residual > 1e-9 && c.residual <= 1e-5 && c.cycles == 2,
            "{circulation}: the finish was not linearised as meant: {c:?}"
        );
        let r = c.residual;
        // Without the step every value would be off by 0.05–1.6·r of its scale; with it
        // by ≲ 2e-5·r, but for the one sample whose window holds the cycle's start: its
        // two-point Gauss nodes are cut at the mitral closure, and the cut moving with
        // the step changes the quadrature (of E ∝ t^1.32 there) by ~2e-2·r, a term the
        // exact derivatives do not carry either.
        let close = |what: &str, a: &[f64], b: &[f64]| {
            let scale = b.iter().fold(1.0f64, |m, v| m.max(v.abs()));
            let errors: Vec<f64> = a
                .iter()
                .zip(b)
                .map(|(a, b)| (a - b).abs() / scale)
                .collect();
            let loose = errors.iter().filter(|e| **e > 1e-3 * r + 1e-11).count();
            let worst = errors.iter().fold(0.0f64, |m, e| m.max(*e));
            assert!(
                loose <= 1 && worst <= 3e-2 * r + 1e-11,
                "{circulation} {what}: linearised {a:?} vs converged {b:?}: worst error \
                 {worst:.2e} of the scale, {loose} above 1e-3·r (r = {r:.1e})"
            );
        };
        close("P_ao", &sim.p_ao, &converged.p_ao);
        close("Q_ao", &sim.q_ao, &converged.q_ao);
        close("P_lv", &sim.p_lv, &converged.p_lv);
        close("V_lv", &sim.v_lv, &converged.v_lv);
        close("P_sa", &sim.p_sa, &converged.p_sa);
        close("P_sv", &sim.p_sv, &converged.p_sv);
        for (k, (a, b)) in sim
            .initial_state
            .iter()
            .zip(converged.initial_state)
            .enumerate()
        {
            assert!(
                (a - b).abs() <= 1e-3 * r * b.abs().max(1.0),
                "{circulation} start state {k}: linearised {a:.12e} vs converged {b:.12e}"
            );
        }
        let dt = (sim.t_offset - converged.t_offset).abs() / p.period;
        assert!(
            dt <= 1e-3 * r,
            "{circulation} t_offset moved by {dt:e} of T"
        );
        let indices = |s: &hemotwin::model::Simulation| {
            let i = s.indices;
            [
                i.p_sys,
                i.p_dia,
                i.pp,
                i.map,
                i.sv,
                i.sv_volume,
                i.q_max,
                i.co,
                i.mvp,
                i.stroke_work,
                i.edv,
                i.esv,
            ]
        };
        for (k, (a, b)) in indices(&sim).iter().zip(indices(&converged)).enumerate() {
            let scale = b.abs().max(1.0);
            assert!(
                (a - b).abs() <= 1e-3 * r * scale,
                "{circulation} index {k}: linearised {a:.12e} vs converged {b:.12e}"
            );
        }
        let (ds, dc) = (
            sim.sensitivities.as_ref().unwrap(),
            converged.sensitivities.as_ref().unwrap(),
        );
        for ((name, linearised), converged) in names.iter().zip(&ds.p_ao).zip(&dc.p_ao) {
            let scale = converged.iter().fold(1e-8f64, |m, v| m.max(v.abs()));
            for (a, b) in linearised.iter().zip(converged) {
                assert!(
                    (a - b).abs() <= 100.0 * r * scale,
                    "{circulation} dP_ao/d{name}: {a:e} vs {b:e}"
                );
            }
        }
    }
}
