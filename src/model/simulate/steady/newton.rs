//! The tight Newton iteration on the cycle map: each cycle integrated with its start
//! directions (or, when it is expected to converge, every direction a differentiated
//! cycle carries), the Newton step from the best iterate so far, a plain cycle when a
//! step does not help, and the finish on a converged or linearised cycle.

use super::monodromy::{Report, newton_step, start_direction_cycle};
use super::{NewtonFinish, residual, state_from};
use crate::model::SolveError;
use crate::model::cycle::{CycleEnd, CycleRecord, Direction, State, System, Tolerances};
use crate::model::params::{Circulation, Params};
use crate::model::simulate::{Convergence, SteadyMethod};

/// Below this periodicity residual the next Newton cycle is expected to converge
/// (Newton's residuals fall as ~0.01–0.04·r²), so with derivatives wanted it is
/// integrated with every direction: the cycle that confirms the periodic state is then
/// also the differentiated one, instead of a further cycle after it.
const SPECULATE_BELOW: f64 = 1e-4;

/// The largest ratio r_next / r² of successive Newton residuals expected (Newton's error
/// is about 0.01–0.15·r², `docs/performance.md`, "Tolerances"): with a linearised finish
/// allowed below ρ, a cycle is differentiated when the last residual r has
/// `NEWTON_CONTRACTION`·r² ≤ ρ.
const NEWTON_CONTRACTION: f64 = 0.1;

/// The periodic start state (or the start of the last cycle, when the iteration ended
/// on a linearised step), its cycle, how it was found, the directions of the cycle when
/// it was differentiated, and the linearised Newton step Δu.
pub(super) type NewtonEnd = (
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
///
/// [`SimulationOptions::linearise_below`]: crate::model::simulate::SimulationOptions::linearise_below
pub(super) fn newton(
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
        let expect_converged = expects_convergence(last_residual, linearise_below);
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
        if approaching.is_none() {
            let step = linearised_step(&finish, &x, &end, all.as_deref(), (r, last_tight));
            last_tight = r;
            if r <= tol || step.is_some() {
                if report == Report::Never {
                    // A first cycle integrated for its end only converged after all
                    // (never seen: `docs/performance.md`, "Steady state"): the same
                    // cycle, whole.
                    end = system.integrate_cycle(x, tolerances, &mut [], record)?;
                }
                let convergence = Convergence {
                    method: SteadyMethod::Newton,
                    cycles: cycle,
                    residual: r,
                    steps: end.steps,
                    linearised: step.is_some(),
                };
                record.keep_directions = all.is_some();
                return Ok((x, end, convergence, all, step));
            }
        }
        let (end, dirs) = with_start_directions(system, x, (end, dirs), tolerances, record)?;
        last_residual = r;
        best_ever = best_ever.min(r);
        x = best.next_start(circulation, p, (x, end, dirs), r);
    }
    Err(SolveError::NotPeriodic {
        residual: best_ever,
        cycles: max_cycles,
    })
}

/// Whether the cycle after one of periodicity residual `last_residual` is expected to
/// converge: below [`SPECULATE_BELOW`], or with a linearised finish allowed below
/// `linearise_below` = ρ, when [`NEWTON_CONTRACTION`]·r² ≤ ρ.
#[inline]
fn expects_convergence(last_residual: f64, linearise_below: f64) -> bool {
    last_residual < SPECULATE_BELOW
        || NEWTON_CONTRACTION * last_residual * last_residual <= linearise_below
}

/// The Newton step Δu (mL, on V_sa and V_lv) a differentiated tight cycle from `x` ends
/// the iteration on, applied to first order: when it carries `all` the directions, its
/// residual `r` is above `finish.tol` but at most `finish.linearise_below`, and below
/// `last_tight`, the residual of the tight cycle before (the iteration contracts).
#[inline]
fn linearised_step(
    finish: &NewtonFinish,
    x: &State,
    end: &CycleEnd,
    all: Option<&[Direction]>,
    (r, last_tight): (f64, f64),
) -> Option<[f64; 2]> {
    all.filter(|_| r > finish.tol && r <= finish.linearise_below && r < last_tight)
        .and_then(|all| newton_step(x, end, &[all[0], all[1]]))
        .map(|u| [u[0] - x[0], u[1] - x[2]])
}

/// A cycle from `x` that did not end the iteration, with its start directions' δx(T)
/// for the Newton step: as integrated when it carried them; when it was run without
/// directions (expected to converge, with no derivatives wanted), the same cycle again
/// with them (not counted as a cycle of its own; rare).
#[inline]
fn with_start_directions(
    system: &System,
    x: State,
    (end, dirs): (CycleEnd, Option<[Direction; 2]>),
    tolerances: Tolerances,
    record: &mut CycleRecord,
) -> Result<(CycleEnd, [Direction; 2]), SolveError> {
    match dirs {
        Some(dirs) => Ok((end, dirs)),
        None => start_direction_cycle(system, x, tolerances, Report::Never, record),
    }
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

#[cfg(test)]
mod tests {
    use super::super::super::{SimulationOptions, simulate};
    use crate::model::{Circulation, Params};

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
                let finish = super::super::NewtonFinish {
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
