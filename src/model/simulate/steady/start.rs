//! The start of the periodic solve: the thesis' initial state, the cold start moved off
//! empty veins, a warm start moved onto this parameter set, and the loose presolve that
//! brings a cold start near the periodic state before the tight Newton iteration.

use super::monodromy::{Report, newton_step, start_direction_cycle};
use super::{residual, state_from};
use crate::model::cycle::{CycleRecord, State, System, Tolerances};
use crate::model::params::{Circulation, Params};

/// Thesis initial state (paper 1, eq. A.4): P_sa = 100 mmHg, V_lv = 100 mL, the rest of
/// V_tot in the veins.
pub fn initial_state(circulation: Circulation, p: &Params) -> State {
    let v_sa = p.c_ao * 100.0;
    let v_lv = 100.0;
    match circulation {
        Circulation::Closed => [v_sa, p.v_tot.unwrap_or(f64::NAN) - v_sa - v_lv, v_lv],
        Circulation::Open => [v_sa, 0.0, v_lv],
    }
}

/// Least share of V_tot in the veins at a cold start of the closed loop's Newton
/// iteration.
const VENOUS_SHARE: f64 = 0.2;

/// Where the Newton iteration starts without a warm start: the thesis' initial state,
/// unless in the closed loop it leaves less than [`VENOUS_SHARE`] of V_tot in the veins
/// (P_sa = 100 mmHg and V_lv = 100 mL can hold more than V_tot when C_ao is large or
/// V_tot small). Then V_sa and V_lv are scaled down together to leave that share.
///
/// From a start with the veins (nearly) empty the mitral valve barely opens, the cycle
/// map is nearly singular in V_lv, Newton steps fail and the plain-cycle fallback creeps
/// on at the rate R_sys·C_ao allows; the periodic state reached is the same either way
/// (the unit test below; measured: `docs/performance.md`, "Steady state").
pub(super) fn cold_start(circulation: Circulation, p: &Params) -> State {
    let x = initial_state(circulation, p);
    if let (Circulation::Closed, Some(v_tot)) = (circulation, p.v_tot) {
        let floor = VENOUS_SHARE * v_tot;
        if x[1] < floor {
            let s = (v_tot - floor) / (x[0] + x[2]);
            return [x[0] * s, floor, x[2] * s];
        }
    }
    x
}

/// A warm start `w` moved onto this parameter set: its (V_sa, V_lv), with the closed
/// loop's V_sv from this V_tot.
pub(super) fn rescale_warm_start(circulation: Circulation, p: &Params, w: State) -> State {
    state_from(circulation, p, [w[0], w[2]])
}

/// Least periodicity residual of the first tight cycle after a [`presolve`]: the loose
/// cycles' Newton steps land within their integration error (rtol 1e-4) of the periodic
/// state, so that cycle converges to no tolerance below this (measured:
/// `docs/performance.md`, "Steady state").
pub(super) const PRESOLVE_LANDING: f64 = 1e-6;

/// Tolerances of the presolve cycles.
const PRESOLVE_TOLERANCES: Tolerances = Tolerances {
    rtol: 1e-4,
    atol: 1e-4,
};

/// `cycles` Newton steps on the cycle map integrated at [`PRESOLVE_TOLERANCES`] from
/// `start`, the last unchecked: a start for the tight iteration near its periodic state.
///
/// Newton converges quadratically here, so the cycles far from the solution need no
/// tight integration: the loose map's fixed point lies within the loose integration
/// error (~1e-4) of the tight one's, from where one tight Newton step lands within
/// ~1e-10 and the next tight cycle confirms it (measured: `docs/performance.md`,
/// "Steady state"). A cold start then takes two loose and two tight cycles instead of
/// four tight ones; a start the loose cycle finds periodic to its resolution is kept as
/// it is (after a cold start, rare). A loose cycle that fails, or a singular step,
/// returns the state reached so far; the tight iteration (with its plain-cycle
/// fallback) takes over from there either way.
pub(super) fn presolve(
    system: &System,
    p: &Params,
    start: State,
    cycles: usize,
    record: &mut CycleRecord,
) -> State {
    let loose = PRESOLVE_TOLERANCES;
    let circulation = system.circulation();
    let mut x = start;
    for _ in 0..cycles {
        let Ok((end, dirs)) = start_direction_cycle(system, x, loose, Report::Never, record) else {
            return x;
        };
        // Periodic already, as far as the loose map can tell (a warm start from the
        // same parameters; `docs/performance.md`, "Steady state"): the tight
        // iteration confirms it in one cycle.
        if residual(circulation, &x, &end.x) < loose.rtol {
            return x;
        }
        match newton_step(&x, &end, &dirs) {
            Some(u) => x = state_from(circulation, p, u),
            None => return x,
        }
    }
    x
}

#[cfg(test)]
mod tests {
    use super::super::super::{SimulationOptions, SteadyState, simulate};
    use crate::model::{Circulation, Params};

    /// Where the thesis' initial state leaves the veins with negative volume (C_ao·100
    /// mmHg + 100 mL > V_tot), the cold start keeps the Newton iteration short (it took
    /// 15 tight cycles from the thesis' state at these parameters) and it lands on the
    /// cycle plain cycling from the thesis' state settles on.
    #[test]
    fn a_start_with_empty_veins_is_moved_and_reaches_the_same_cycle() {
        let p = Params {
            c_ao: 2.4476,
            c_sv: Some(11.297),
            e_max: 0.8243,
            e_min: 0.09138,
            r_mv: 0.05427,
            r_sys: 2.6213,
            period: 0.8376,
            t_peak: 0.2460,
            v_tot: Some(247.13),
            z_ao: 0.05762,
        };
        let thesis = crate::model::initial_state(Circulation::Closed, &p);
        assert!(thesis[1] < 0.0, "{thesis:?}");
        let start = super::cold_start(Circulation::Closed, &p);
        assert!((start[1] - 0.2 * 247.13).abs() < 1e-9, "{start:?}");
        assert!((start.iter().sum::<f64>() - 247.13).abs() < 1e-9);
        let newton = simulate(Circulation::Closed, &p, &SimulationOptions::default()).unwrap();
        assert!(newton.convergence.cycles <= 3, "{:?}", newton.convergence);
        // R_sys·C_ao = 6.4 s against T = 0.84 s: 600 plain cycles decay the transient
        // by e^-78.
        let plain = SimulationOptions {
            steady_state: SteadyState::Cycles(600),
            ..Default::default()
        };
        let cycled = simulate(Circulation::Closed, &p, &plain).unwrap();
        for (a, b) in newton.initial_state.iter().zip(cycled.initial_state) {
            assert!((a - b).abs() <= 1e-7 * b.abs().max(1.0), "{a} vs {b}");
        }
    }

    /// After the loose presolve, two tight cycles reach the periodic state that plain
    /// cycling settles on, for both loops; a warm start from that state takes one.
    #[test]
    fn the_presolved_newton_iteration_lands_on_the_attracting_cycle() {
        let p = Params {
            r_mv: 0.02,
            e_min: 0.055,
            ..Params::PAPER1_TRUE
        };
        for circulation in [Circulation::Closed, Circulation::Open] {
            let newton = simulate(circulation, &p, &SimulationOptions::default()).unwrap();
            assert_eq!(newton.convergence.cycles, 2, "{circulation}");
            assert!(newton.convergence.residual <= 1e-9);
            // R_sys·C_ao ≈ 1.3 s against T = 0.85 s: 200 plain cycles are far past any
            // transient.
            let plain = SimulationOptions {
                steady_state: SteadyState::Cycles(200),
                ..Default::default()
            };
            let cycled = simulate(circulation, &p, &plain).unwrap();
            for (a, b) in newton.initial_state.iter().zip(cycled.initial_state) {
                assert!(
                    (a - b).abs() <= 1e-7 * b.abs().max(1.0),
                    "{circulation}: {a} vs {b}"
                );
            }
            let warm = SimulationOptions {
                warm_start: Some(newton.initial_state),
                ..Default::default()
            };
            assert_eq!(
                simulate(circulation, &p, &warm).unwrap().convergence.cycles,
                1
            );
        }
    }
}
