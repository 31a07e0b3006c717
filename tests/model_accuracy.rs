//! The model solver against an independent high-accuracy solution of the same equations,
//! and the closed loop's volume conservation.

use hemotwin::model::{
    Circulation, P_SV_OPEN, P_TH, ParamName, Params, Sampling, SimulationOptions, simulate,
};
use proptest::prelude::*;

/// docs/model.md's equations transcribed directly, with the valves as `max(0, ·)` diodes and
/// the activation in its `powf` form: no events, no dense output, no Newton.
struct Reference {
    p: Params,
    closed: bool,
}

impl Reference {
    fn elastance(&self, t: f64) -> f64 {
        let p = &self.p;
        let h1 = (t / (0.7073 * p.t_peak)).powf(1.32);
        let h2 = (t / (1.1858 * p.t_peak)).powf(21.9);
        (p.e_max - p.e_min) * 1.672 * h1 / (1.0 + h1) / (1.0 + h2) + p.e_min
    }

    /// Pressures (P_sa, P_sv, P_lv) and flows (Q_lvao, Q_svlv, Q_sys).
    fn flows(&self, t: f64, x: [f64; 3]) -> ([f64; 3], [f64; 3]) {
        let p = &self.p;
        let p_sa = x[0] / p.c_ao;
        let p_sv = if self.closed {
            x[1] / p.c_sv.unwrap()
        } else {
            P_SV_OPEN
        };
        let p_lv = self.elastance(t) * x[2] + P_TH;
        let q_ao = ((p_lv - p_sa) / p.z_ao).max(0.0);
        let q_mv = ((p_sv - p_lv) / p.r_mv).max(0.0);
        let q_sys = (p_sa - p_sv) / p.r_sys;
        ([p_sa, p_sv, p_lv], [q_ao, q_mv, q_sys])
    }

    fn rhs(&self, t: f64, x: [f64; 3]) -> [f64; 3] {
        let (_, [q_ao, q_mv, q_sys]) = self.flows(t, x);
        let dv_sv = if self.closed { q_sys - q_mv } else { 0.0 };
        [q_ao - q_sys, dv_sv, q_mv - q_ao]
    }

    /// Classical RK4 with `steps` steps per cycle; cycles repeated from the thesis initial
    /// state until the state repeats to 1e-11. Returns the states at k·T/`points`.
    fn periodic_samples(&self, steps: usize, points: usize) -> Vec<[f64; 3]> {
        let p = &self.p;
        let h = p.period / steps as f64;
        let v_sa = p.c_ao * 100.0;
        let mut x = if self.closed {
            [v_sa, p.v_tot.unwrap() - v_sa - 100.0, 100.0]
        } else {
            [v_sa, 0.0, 100.0]
        };
        for _cycle in 0..5000 {
            let x_start = x;
            let mut samples = Vec::with_capacity(points);
            for i in 0..steps {
                if i % (steps / points) == 0 {
                    samples.push(x);
                }
                let t = i as f64 * h;
                let add =
                    |a: [f64; 3], b: [f64; 3], s: f64| std::array::from_fn(|k| a[k] + s * b[k]);
                let k1 = self.rhs(t, x);
                let k2 = self.rhs(t + h / 2.0, add(x, k1, h / 2.0));
                let k3 = self.rhs(t + h / 2.0, add(x, k2, h / 2.0));
                let k4 = self.rhs(t + h, add(x, k3, h));
                x = std::array::from_fn(|k| {
                    x[k] + h / 6.0 * (k1[k] + 2.0 * k2[k] + 2.0 * k3[k] + k4[k])
                });
            }
            let change = (0..3)
                .map(|k| (x[k] - x_start[k]).abs() / x_start[k].abs().max(1.0))
                .fold(0.0, f64::max);
            if change < 1e-11 {
                return samples;
            }
        }
        panic!("reference solution did not become periodic");
    }
}

/// Parameter sets spread over the paper-2 bounds (docs/model.md, "Estimation", BSA 1.9 m²).
fn spread() -> Vec<Params> {
    let base = Params {
        r_mv: 0.02,
        e_min: 0.055,
        ..Params::PAPER1_TRUE
    };
    let set = |c_ao, e_max, r_sys, t_peak, z_ao, c_sv, v_tot, period| Params {
        c_ao,
        e_max,
        r_sys,
        t_peak,
        z_ao,
        c_sv: Some(c_sv),
        v_tot: Some(v_tot),
        period,
        ..base
    };
    vec![
        Params::PAPER1_TRUE,
        set(1.13, 1.5, 1.11, 0.3, 0.033, 11.0, 300.0, 0.85),
        set(0.3, 3.0, 2.0, 0.25, 0.08, 5.0, 400.0, 0.7),
        set(2.5, 0.8, 0.6, 0.4, 0.01, 40.0, 900.0, 1.1),
        set(0.6, 5.0, 1.5, 0.2, 0.15, 20.0, 600.0, 0.6),
        set(1.8, 2.2, 2.8, 0.35, 0.004, 70.0, 1200.0, 1.0),
        set(0.2, 1.2, 0.55, 0.16, 0.05, 3.0, 200.0, 0.9),
    ]
}

#[test]
fn waveforms_match_a_fine_step_reference_within_the_stated_accuracy() {
    for circulation in [Circulation::Closed, Circulation::Open] {
        for (case, p) in spread().into_iter().enumerate() {
            let points = 100;
            let sim = simulate(circulation, &p, &SimulationOptions::default())
                .unwrap_or_else(|e| panic!("{circulation} case {case}: {e}"));
            let reference = Reference {
                p,
                closed: circulation == Circulation::Closed,
            };
            let states = reference.periodic_samples(40_000, points);
            let pp = sim.indices.pp;
            let q_max = sim.indices.q_max;
            let (mut dp, mut dq) = (0.0f64, 0.0f64);
            for (k, x) in states.iter().enumerate() {
                let t = k as f64 * p.period / points as f64;
                let ([p_sa, _, p_lv], [q_ao, _, _]) = reference.flows(t, *x);
                dp = dp.max((sim.p_ao[k] - p_sa.max(p_lv)).abs());
                dq = dq.max((sim.q_ao[k] - q_ao).abs());
            }
            eprintln!(
                "{circulation} case {case}: dP/PP = {:.1e}, dQ/Qmax = {:.1e}",
                dp / pp,
                dq / q_max
            );
            assert!(
                dp <= 0.002 * pp,
                "{circulation} case {case}: max |ΔP_ao| = {dp:.2e} mmHg > 0.2 % of PP {pp:.1}"
            );
            assert!(
                dq <= 0.005 * q_max,
                "{circulation} case {case}: max |ΔQ_ao| = {dq:.2e} mL/s > 0.5 % of Q_max {q_max:.1}"
            );
        }
    }
}

#[test]
fn thesis_cycle_count_reproduces_the_steady_state_when_the_arteries_relax_fast() {
    // R_sys·C_ao = 1.25 s: ten cycles are close to periodic, and the Newton solution agrees.
    let p = Params::PAPER1_TRUE;
    let steady = simulate(Circulation::Closed, &p, &SimulationOptions::default()).unwrap();
    let ten = simulate(
        Circulation::Closed,
        &p,
        &SimulationOptions {
            steady_state: hemotwin::model::SteadyState::Cycles(10),
            ..Default::default()
        },
    )
    .unwrap();
    assert!(steady.convergence.residual <= 1e-9);
    assert!(ten.convergence.residual > steady.convergence.residual);
    approx::assert_relative_eq!(ten.indices.p_sys, steady.indices.p_sys, max_relative = 1e-6);
    approx::assert_relative_eq!(ten.indices.sv, steady.indices.sv, max_relative = 1e-6);
}

#[test]
fn both_stroke_volume_definitions_agree_at_steady_state() {
    let sim = simulate(
        Circulation::Closed,
        &Params::PAPER1_TRUE,
        &SimulationOptions {
            sampling: Sampling::Uniform(2000),
            ..Default::default()
        },
    )
    .unwrap();
    let ix = sim.indices;
    approx::assert_relative_eq!(ix.sv, ix.edv - ix.esv, max_relative = 1e-7);
    approx::assert_relative_eq!(ix.sv, ix.sv_volume, max_relative = 1e-4);
    approx::assert_relative_eq!(ix.co, ix.sv / 0.85, max_relative = 1e-12);
}

fn in_bounds() -> impl Strategy<Value = Params> {
    (
        0.148f64..3.0,
        1.48f64..90.0,
        0.5f64..5.5,
        0.48f64..2.963,
        0.15f64..0.442,
        150.0f64..1503.0,
        0.001f64..0.2,
        0.6f64..1.2,
    )
        .prop_map(
            |(c_ao, c_sv, e_max, r_sys, t_peak, v_tot, z_ao, period)| Params {
                c_ao,
                c_sv: Some(c_sv),
                e_max,
                e_min: 0.055,
                r_mv: 0.02,
                r_sys,
                period,
                t_peak: t_peak.min(0.9 * period),
                v_tot: Some(v_tot),
                z_ao,
            },
        )
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 48,
        rng_seed: proptest::test_runner::RngSeed::Fixed(20261213),
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    #[test]
    fn closed_loop_conserves_total_stressed_volume(p in in_bounds()) {
        let sim = match simulate(Circulation::Closed, &p, &SimulationOptions::default()) {
            Ok(sim) => sim,
            // Some corners of the box do not eject at all; that is reported, not hidden.
            Err(hemotwin::model::SolveError::NoEjection) => return Ok(()),
            Err(e) => panic!("{e} for {p:?}"),
        };
        let v_tot = p.get(ParamName::VTot);
        for k in 0..sim.t.len() {
            let total = sim.p_sa[k] * p.c_ao + sim.p_sv[k] * p.get(ParamName::CSv) + sim.v_lv[k];
            prop_assert!(((total - v_tot) / v_tot).abs() < 1e-9, "sample {k}: {total} vs {v_tot}");
        }
    }
}
