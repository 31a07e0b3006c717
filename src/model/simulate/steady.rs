//! The periodic steady state: Newton's method on the cycle map u ↦ P·x(T; u) for the
//! two unknowns u = (V_sa(0), V_lv(0)), its Jacobian from the two start directions
//! integrated with the cycle, and a plain cycle when a Newton step does not help. Where
//! the iteration may end on a linearised step (fits), the cycles run only for their
//! Newton step are integrated at looser tolerances ([`APPROACH_TOLERANCES`]).

use super::{Convergence, SimulationOptions, SteadyMethod};
use crate::model::SolveError;
use crate::model::cycle::{CycleEnd, CycleRecord, Direction, State, System, Tolerances};
use crate::model::params::{Circulation, ParamName, Params};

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
/// on at the rate R_sys·C_ao allows: over 2 000 closed-loop parameter sets drawn around
/// the paper-1 values (each parameter within a factor 0.3–3), 72 took 7 to 20 tight
/// cycles from the thesis' state, all of them with V_sv(0) < 0 there; from this start
/// none does, and the tight cycles of all 2 000 fall from 5 201 to 4 324. At most
/// parameter sets (the paper-1 values among them: 29 % in the veins) the thesis' state
/// is kept. The periodic state reached is the same either way (the unit test below).
fn cold_start(circulation: Circulation, p: &Params) -> State {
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

/// The reported cycle: its start state, its end, how it was reached, and the Newton step
/// Δu still to be applied to first order when the iteration ended on one
/// ([`SimulationOptions::linearise_below`]).
pub(super) struct ReportedCycle {
    pub(super) x0: State,
    pub(super) end: CycleEnd,
    pub(super) convergence: Convergence,
    pub(super) step: Option<[f64; 2]>,
}

/// The periodic cycle, and with sensitivities requested, the cycle differentiated along
/// the start directions and every requested parameter whose derivatives do not follow
/// from the cycle itself ([`System::scales_with_volume`]).
pub(super) fn periodic(
    system: &System,
    p: &Params,
    tol: f64,
    max_cycles: usize,
    opts: &SimulationOptions,
    directions: &mut Vec<Direction>,
    record: &mut CycleRecord,
) -> Result<ReportedCycle, SolveError> {
    let circulation = system.circulation();
    check_sensitivities(circulation, &opts.sensitivities)?;
    let start = match opts.warm_start {
        Some(w) => rescale_warm_start(circulation, p, w),
        None => cold_start(circulation, p),
    };
    let differentiate = !opts.sensitivities.is_empty();
    let all_directions = || {
        let mut d = system.start_directions().to_vec();
        d.extend(
            opts.sensitivities
                .iter()
                .filter(|&&n| !system.scales_with_volume(n))
                .map(|&n| system.parameter_direction(n)),
        );
        d
    };
    if differentiate && opts.start_is_periodic {
        // The differentiated cycle doubles as the check that the start is periodic.
        *directions = all_directions();
        if let Some(reported) = confirm_periodic(system, start, tol, opts, directions, record)? {
            return Ok(reported);
        }
    }
    // A cold start is far from the periodic state (residual ~1): two loose Newton
    // cycles bring it within ~1e-4. A warm start is left to the tight iteration: from a
    // fit's finite-difference neighbour (~1e-8 away) or its own periodic state a loose
    // cycle would only add work, and the distance is not known before a cycle is run.
    let presolved = opts.warm_start.is_none();
    let start = if presolved {
        presolve(system, p, start, 2, record)
    } else {
        start
    };
    let speculate: Option<&dyn Fn() -> Vec<Direction>> = if differentiate {
        Some(&all_directions)
    } else {
        None
    };
    let finish = NewtonFinish::of(tol, max_cycles, opts, presolved);
    let (x0, mut end, convergence, differentiated, step) =
        newton(system, p, start, finish, opts.tolerances, record, speculate)?;
    if differentiate {
        match differentiated {
            Some(d) => *directions = d,
            None => {
                *directions = all_directions();
                record.keep_directions = true;
                end = system.integrate_cycle(x0, opts.tolerances, directions, record)?;
            }
        }
    }
    Ok(ReportedCycle {
        x0,
        end,
        convergence,
        step,
    })
}

/// The cycle from a start said to be periodic, differentiated along `directions`, when
/// its periodicity residual confirms it (else `None`, and the record keeps no
/// directions).
fn confirm_periodic(
    system: &System,
    start: State,
    tol: f64,
    opts: &SimulationOptions,
    directions: &mut [Direction],
    record: &mut CycleRecord,
) -> Result<Option<ReportedCycle>, SolveError> {
    record.keep_directions = true;
    let end = system.integrate_cycle(start, opts.tolerances, directions, record)?;
    let r = residual(system.circulation(), &start, &end.x);
    if r > tol {
        record.keep_directions = false;
        return Ok(None);
    }
    let convergence = Convergence {
        method: SteadyMethod::Newton,
        cycles: 1,
        residual: r,
        steps: end.steps,
        linearised: false,
    };
    Ok(Some(ReportedCycle {
        x0: start,
        end,
        convergence,
        step: None,
    }))
}

/// The parameters a periodic cycle can be differentiated by: every one the loop uses but
/// the period (which moves the cycle's end).
fn check_sensitivities(circulation: Circulation, names: &[ParamName]) -> Result<(), SolveError> {
    match names
        .iter()
        .find(|n| **n == ParamName::Period || !circulation.uses(**n))
    {
        Some(bad) => Err(SolveError::Unsupported(format!(
            "no exact derivative with respect to `{bad}` for the {circulation} loop"
        ))),
        None => Ok(()),
    }
}

/// Below this periodicity residual the next Newton cycle is expected to converge
/// (Newton's residuals fall as ~0.01–0.04·r²), so with derivatives wanted it is
/// integrated with every direction: the cycle that confirms the periodic state is then
/// also the differentiated one, instead of a further cycle after it.
const SPECULATE_BELOW: f64 = 1e-4;

/// The largest ratio r_next / r² of successive Newton residuals expected (measured
/// 0.01–0.15 over the cycles of fits from uniform starts): with a linearised finish
/// allowed below ρ, a cycle is differentiated when the last residual r has
/// `NEWTON_CONTRACTION`·r² ≤ ρ.
const NEWTON_CONTRACTION: f64 = 0.1;

/// When the Newton iteration stops.
#[derive(Clone, Copy, Debug)]
struct NewtonFinish {
    /// Periodicity residual of a converged cycle.
    tol: f64,
    /// Most cycles.
    max_cycles: usize,
    /// A differentiated cycle with residual at most this (and below the cycle before)
    /// ends the iteration on its Newton step, applied to first order; 0 never.
    linearise_below: f64,
    /// Tolerances of the cycles not expected to converge ([`APPROACH_TOLERANCES`]), when
    /// the iteration may end on a linearised step; `None`: every cycle at the tight ones.
    approach: Option<Tolerances>,
    /// Whether the first cycle may converge; when it may not (after a presolve, with
    /// `tol` below [`PRESOLVE_LANDING`]), it is integrated for its end only.
    first_may_converge: bool,
}

impl NewtonFinish {
    /// The finish of a periodic solve to residual `tol` in at most `max_cycles` cycles:
    /// with sensitivities, the linearised finish `opts` allows, and with it approach
    /// cycles (never tighter than `opts`' own tolerances); `presolved` when the start
    /// comes from [`presolve`].
    fn of(tol: f64, max_cycles: usize, opts: &SimulationOptions, presolved: bool) -> Self {
        let linearise_below = if opts.sensitivities.is_empty() {
            0.0
        } else {
            opts.linearise_below
        };
        NewtonFinish {
            tol,
            max_cycles,
            linearise_below,
            approach: (linearise_below > 0.0).then_some(Tolerances {
                rtol: opts.tolerances.rtol.max(APPROACH_TOLERANCES.rtol),
                atol: opts.tolerances.atol.max(APPROACH_TOLERANCES.atol),
            }),
            first_may_converge: !presolved || tol >= PRESOLVE_LANDING,
        }
    }

    /// Whether the `cycle`th cycle (from 1) may be the reported one: after a presolve
    /// the first tight cycle lands a Newton step but never converges at tolerances below
    /// [`PRESOLVE_LANDING`], so it needs no continuous extension.
    fn report(&self, cycle: usize) -> Report {
        if cycle == 1 && !self.first_may_converge {
            Report::Never
        } else {
            Report::May
        }
    }
}

/// Tolerances of an approach cycle: a Newton cycle not expected to converge, run only
/// for its Newton step, when the iteration may end on a linearised step (fits).
///
/// Such a cycle's end state is not reported; its Newton step need only land the next
/// start well within the linearised finish's ρ = [`super::FIT_LINEARISE_BELOW`], where
/// the differentiated cycle (at the tight tolerances) ends the iteration: 1e-6 is the
/// loosest tolerance whose landings stay within ρ (`docs/performance.md`, "Tolerances").
const APPROACH_TOLERANCES: Tolerances = Tolerances {
    rtol: 1e-6,
    atol: 1e-6,
};

/// A warm start `w` moved onto this parameter set: its (V_sa, V_lv), with the closed
/// loop's V_sv from this V_tot.
fn rescale_warm_start(circulation: Circulation, p: &Params, w: State) -> State {
    state_from(circulation, p, [w[0], w[2]])
}

pub(super) fn residual(circulation: Circulation, x0: &State, x1: &State) -> f64 {
    let used: &[usize] = match circulation {
        Circulation::Closed => &[0, 1, 2],
        Circulation::Open => &[0, 2],
    };
    used.iter()
        .map(|&i| (x1[i] - x0[i]).abs() / x0[i].abs().max(1.0))
        .fold(0.0, f64::max)
}

/// Full state from the two unknowns u = (V_sa, V_lv).
fn state_from(circulation: Circulation, p: &Params, u: [f64; 2]) -> State {
    match circulation {
        Circulation::Closed => [u[0], p.v_tot.unwrap_or(f64::NAN) - u[0] - u[1], u[1]],
        Circulation::Open => [u[0], 0.0, u[1]],
    }
}

/// Newton step for F(u) = P·Φ(x(u)) − u, whose Jacobian is P·∂x(T)/∂u − I, with P
/// picking V_sa and V_lv.
fn newton_step(x0: &State, end: &CycleEnd, m: &[Direction; 2]) -> Option<[f64; 2]> {
    let rows = [0usize, 2];
    let mut j = [[0.0f64; 2]; 2];
    for (a, &r) in rows.iter().enumerate() {
        for (b, jab) in j[a].iter_mut().enumerate() {
            *jab = m[b].dx[r] - if a == b { 1.0 } else { 0.0 };
        }
    }
    let f = [end.x[0] - x0[0], end.x[2] - x0[2]];
    let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
    if det == 0.0 || !det.is_finite() {
        return None;
    }
    let du0 = -(j[1][1] * f[0] - j[0][1] * f[1]) / det;
    let du1 = -(-j[1][0] * f[0] + j[0][0] * f[1]) / det;
    Some([x0[0] + du0, x0[2] + du1])
}

/// The periodic start state (or the start of the last cycle, when the iteration ended
/// on a linearised step), its cycle, how it was found, the directions of the cycle when
/// it was differentiated, and the linearised Newton step Δu.
type NewtonEnd = (
    State,
    CycleEnd,
    Convergence,
    Option<Vec<Direction>>,
    Option<[f64; 2]>,
);

/// Newton's iteration on the cycle map from `start`, to a periodicity residual ≤ `tol`.
/// With `speculate` (the directions a differentiated cycle carries, the two start
/// directions first), a cycle expected to converge ([`SPECULATE_BELOW`]) carries them
/// all, and when it converges they are returned with the cycle (its record keeps their
/// continuous extensions); without `speculate`, such a cycle carries no directions.
///
/// With `finish.linearise_below` = ρ > 0, a cycle is expected to converge already when
/// [`NEWTON_CONTRACTION`]·r² ≤ ρ for the last residual r, and a differentiated cycle
/// with tol < r ≤ ρ (and r below the tight cycle before, if any, so the iteration is
/// contracting) ends it: the caller applies the Newton step of that cycle to its outputs
/// to first order instead of integrating another cycle (how far that leaves them from
/// the converged cycle: [`SimulationOptions::linearise_below`]). With
/// `finish.approach`, the cycles not expected to converge are integrated at those
/// tolerances and only their Newton step is used: whatever their residual, they never
/// end the iteration.
fn newton(
    system: &System,
    p: &Params,
    start: State,
    finish: NewtonFinish,
    tolerances: Tolerances,
    record: &mut CycleRecord,
    speculate: Option<&dyn Fn() -> Vec<Direction>>,
) -> Result<NewtonEnd, SolveError> {
    let NewtonFinish {
        tol,
        max_cycles,
        linearise_below,
        approach,
        ..
    } = finish;
    let circulation = system.circulation();
    let mut x = start;
    let mut best = BestIterate {
        cycle: None,
        residual: f64::INFINITY,
    };
    let mut best_ever = f64::INFINITY;
    let mut last_residual = f64::INFINITY;
    let mut last_tight = f64::INFINITY;
    for cycle in 1..=max_cycles {
        let expect_converged = last_residual < SPECULATE_BELOW
            || NEWTON_CONTRACTION * last_residual * last_residual <= linearise_below;
        let approaching = approach.filter(|_| !expect_converged);
        let report = finish.report(cycle);
        let (mut end, dirs, all) = match approaching {
            Some(loose) => {
                let (end, dirs) = start_direction_cycle(system, x, loose, Report::Never, record)?;
                (end, Some(dirs), None)
            }
            None => {
                let expect = (expect_converged, report);
                newton_cycle(system, x, tolerances, record, speculate, expect)?
            }
        };
        let r = residual(circulation, &x, &end.x);
        let linearised_step = all
            .as_ref()
            .filter(|_| r > tol && r <= linearise_below && r < last_tight)
            .and_then(|all| newton_step(&x, &end, &[all[0], all[1]]))
            .map(|u| [u[0] - x[0], u[1] - x[2]]);
        if approaching.is_none() {
            last_tight = r;
        }
        if approaching.is_none() && (r <= tol || linearised_step.is_some()) {
            if report == Report::Never {
                // A first cycle integrated for its end only converged after all (none
                // of 4 000 random parameter sets' did): the same cycle, whole.
                end = system.integrate_cycle(x, tolerances, &mut [], record)?;
            }
            let convergence = Convergence {
                method: SteadyMethod::Newton,
                cycles: cycle,
                residual: r,
                steps: end.steps,
                linearised: linearised_step.is_some(),
            };
            record.keep_directions = all.is_some();
            return Ok((x, end, convergence, all, linearised_step));
        }
        // A cycle run without directions that did not converge after all: the same
        // cycle again with them, for the Newton step (not counted as a cycle of its
        // own; rare).
        let (end, dirs) = match dirs {
            Some(dirs) => (end, dirs),
            None => start_direction_cycle(system, x, tolerances, Report::Never, record)?,
        };
        last_residual = r;
        best_ever = best_ever.min(r);
        x = best.next_start(circulation, p, (x, end, dirs), r);
    }
    Err(SolveError::NotPeriodic {
        residual: best_ever,
        cycles: max_cycles,
    })
}

/// The Newton iteration's reference iterate: the start, cycle end and start directions
/// of the best cycle so far, and its residual.
struct BestIterate {
    cycle: Option<(State, CycleEnd, [Direction; 2])>,
    residual: f64,
}

impl BestIterate {
    /// Where the cycle after `cycle` (its start, end and start directions; residual `r`)
    /// starts: Newton from it when it improved on the best so far; when it did not (or
    /// its Newton step is singular), the best iterate's end state, one plain cycle on.
    /// A failed step also makes that fallback the new reference, so that a further
    /// failure keeps cycling.
    fn next_start(
        &mut self,
        circulation: Circulation,
        p: &Params,
        cycle: (State, CycleEnd, [Direction; 2]),
        r: f64,
    ) -> State {
        let improved = r < self.residual;
        if improved {
            self.residual = r;
            self.cycle = Some(cycle);
        }
        let (bx, bend, m) = self.cycle.as_ref().expect("set on the first cycle");
        let next = if improved {
            newton_step(bx, bend, m).map(|u| state_from(circulation, p, u))
        } else {
            None
        };
        if !improved {
            self.residual = f64::INFINITY;
        }
        next.unwrap_or(bend.x)
    }
}

/// A Newton cycle's end, its start directions (when carried) and all its directions
/// (when it was the speculated differentiated cycle).
type NewtonCycle = (CycleEnd, Option<[Direction; 2]>, Option<Vec<Direction>>);

/// One cycle of the Newton iteration from `x`, its start directions' δx(T) for a Newton
/// step, and with `speculate` the directions of the differentiated cycle. A cycle
/// `expect_converged` carries every direction of `speculate` (the start directions
/// among them, and the record keeps their continuous extensions), or none when no
/// derivatives are wanted (they would serve only a further Newton step); any other
/// cycle carries the two start directions, integrated for its end only when it is
/// `Report::Never` reported.
fn newton_cycle(
    system: &System,
    x: State,
    tolerances: Tolerances,
    record: &mut CycleRecord,
    speculate: Option<&dyn Fn() -> Vec<Direction>>,
    (expect_converged, report): (bool, Report),
) -> Result<NewtonCycle, SolveError> {
    let mut all = speculate
        .filter(|_| expect_converged)
        .map(|directions| directions());
    let (end, dirs) = match all.as_mut() {
        Some(all) => {
            record.keep_directions = true;
            let end = system.integrate_cycle(x, tolerances, all, record)?;
            record.keep_directions = false;
            (end, Some([all[0], all[1]]))
        }
        None if expect_converged => (
            system.integrate_cycle(x, tolerances, &mut [], record)?,
            None,
        ),
        None => {
            let (end, dirs) = start_direction_cycle(system, x, tolerances, report, record)?;
            (end, Some(dirs))
        }
    };
    Ok((end, dirs, all))
}

/// Whether a cycle may become the reported one (and so needs its continuous extension
/// and quadratures), or serves a Newton step only.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Report {
    May,
    Never,
}

/// One cycle from `x` carrying the two start directions: the cycle's end and δx(T)
/// along each, for a Newton step; a cycle that is `Report::Never` reported is
/// integrated for its end only ([`System::integrate_cycle_end`]).
fn start_direction_cycle(
    system: &System,
    x: State,
    tolerances: Tolerances,
    report: Report,
    record: &mut CycleRecord,
) -> Result<(CycleEnd, [Direction; 2]), SolveError> {
    let mut dirs = system.start_directions();
    let end = match report {
        Report::May => system.integrate_cycle(x, tolerances, &mut dirs, record)?,
        Report::Never => system.integrate_cycle_end(x, tolerances, &mut dirs, record)?,
    };
    Ok((end, dirs))
}

/// Least periodicity residual of the first tight cycle after a [`presolve`]: the loose
/// cycles' Newton steps land within their integration error (rtol 1e-4) of the periodic
/// state, so that cycle converges to no tolerance below this. Over 2 000 random
/// closed-loop and 2 000 open-loop parameter sets (each parameter but the period and
/// t_peak within a factor 0.3–3 of paper 1's), its residual was above 1e-6 in every
/// one and at most 1e-5 in 76 and 103 of them.
const PRESOLVE_LANDING: f64 = 1e-6;

/// Tolerances of the presolve cycles.
const PRESOLVE_TOLERANCES: Tolerances = Tolerances {
    rtol: 1e-4,
    atol: 1e-4,
};

/// `cycles` Newton steps on the cycle map integrated at [`PRESOLVE_TOLERANCES`] from
/// `start`, the last unchecked: a start for the tight iteration near its periodic state.
///
/// Newton converges quadratically here (measured on paper 1's parameters: residuals
/// 0.95, 4e-2, 2e-5, 3e-12 in successive tight cycles), so the cycles far from the
/// solution need no tight integration: the loose map's fixed point lies within the loose
/// integration error (~1e-4) of the tight one's, from where one tight Newton step lands
/// within ~1e-10 and the next tight cycle confirms it. A cold start then takes two loose
/// and two tight cycles instead of four tight ones (each loose cycle about half the
/// steps); a start the loose cycle finds periodic to its resolution is kept as it is
/// (after a cold start, rare). A loose cycle that
/// fails, or a singular step, returns the state reached so far; the tight iteration
/// (with its plain-cycle fallback) takes over from there either way.
fn presolve(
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
        // same parameters leaves a loose residual of ~3e-5, a 0.1 % neighbour ~5e-4):
        // the tight iteration confirms it in one cycle.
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
    use super::super::{SimulationOptions, SteadyState, simulate};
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

    /// A first cycle integrated for its end only that converges after all is integrated
    /// again whole: the iteration then reports the cycle, its continuous extension and
    /// its quadratures as when the first cycle may converge, to the bit.
    #[test]
    fn a_first_cycle_for_its_end_only_that_converges_is_reported_whole() {
        use crate::model::cycle::{CycleRecord, System, Tolerances};
        let p = Params::PAPER1_TRUE;
        for circulation in [Circulation::Closed, Circulation::Open] {
            let periodic = simulate(circulation, &p, &SimulationOptions::default()).unwrap();
            let system = System::new(circulation, &p).unwrap();
            let run = |first_may_converge| {
                let finish = super::NewtonFinish {
                    tol: 1e-9,
                    max_cycles: 60,
                    linearise_below: 0.0,
                    approach: None,
                    first_may_converge,
                };
                let mut record = CycleRecord::default();
                let start = periodic.initial_state;
                let (x0, end, convergence, _, step) = super::newton(
                    &system,
                    &p,
                    start,
                    finish,
                    Tolerances::default(),
                    &mut record,
                    None,
                )
                .unwrap();
                assert_eq!(convergence.cycles, 1, "{circulation}");
                assert!(step.is_none());
                assert_eq!(x0, start);
                (end, record)
            };
            let (whole, whole_record) = run(true);
            let (end_first, end_first_record) = run(false);
            assert_eq!(whole.x, end_first.x);
            assert_eq!(whole.quadratures, end_first.quadratures);
            assert!(whole.quadratures[0] > 0.0);
            assert_eq!(whole.steps, end_first_record.segments.len());
            let t0s = |r: &CycleRecord| r.segments.iter().map(|s| s.t0).collect::<Vec<_>>();
            assert_eq!(t0s(&whole_record), t0s(&end_first_record));
        }
    }
}
