//! The periodic steady state: Newton's method on the cycle map u ↦ P·x(T; u) for the
//! two unknowns u = (V_sa(0), V_lv(0)), its Jacobian from the two start directions
//! integrated with the cycle, and a plain cycle when a Newton step does not help. Where
//! the iteration may end on a linearised step (fits), the cycles run only for their
//! Newton step are integrated at looser tolerances ([`APPROACH_TOLERANCES`]).
//!
//! By phase: [`start`] holds where the iteration starts (the cold start, a moved warm
//! start, the loose presolve), [`newton`] the tight Newton iteration, [`monodromy`] its
//! variational step (a cycle with the start directions and the Newton step from it).
//! This file runs the phases and hands back the reported cycle, differentiated when
//! sensitivities are wanted, with the finish the iteration aims for.

mod monodromy;
mod newton;
mod start;

pub use start::initial_state;

use super::{Convergence, SimulationOptions, SteadyMethod};
use crate::model::SolveError;
use crate::model::cycle::{CycleEnd, CycleRecord, Direction, State, System, Tolerances};
use crate::model::params::{Circulation, ParamName, Params};
use monodromy::Report;
use newton::newton;
use start::{PRESOLVE_LANDING, cold_start, presolve, rescale_warm_start};

/// The reported cycle: its start state, its end, how it was reached, and the Newton step
/// Δu still to be applied to first order when the iteration ended on one
/// ([`SimulationOptions::linearise_below`]).
pub(super) struct ReportedCycle {
    /// State [V_sa, V_sv, V_lv] at the cycle start, mL.
    pub(super) x0: State,
    /// The cycle's end as integrated from `x0`.
    pub(super) end: CycleEnd,
    /// How the cycle was reached.
    pub(super) convergence: Convergence,
    /// The linearised Newton step Δu on (V_sa, V_lv), mL, when there is one.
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

/// Periodicity residual of a cycle from `x0` to `x1`: the largest relative change
/// max_i |x1_i − x0_i| / max(|x0_i|, 1 mL) over the volumes the loop uses.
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
