//! The variational step of the periodic solve: one cycle integrated with the two start
//! directions, whose δx(T) make the cycle map's Jacobian (the monodromy in u), and the
//! Newton step for the two unknowns u = (V_sa(0), V_lv(0)) from it.

use crate::model::SolveError;
use crate::model::cycle::{CycleEnd, CycleRecord, Direction, State, System, Tolerances};

/// Whether a cycle may become the reported one (and so needs its continuous extension
/// and quadratures), or serves a Newton step only.
#[derive(Clone, Copy, PartialEq, Eq)]
pub(super) enum Report {
    /// It may be reported: integrated whole.
    May,
    /// It serves a Newton step only: integrated for its end.
    Never,
}

/// One cycle from `x` carrying the two start directions: the cycle's end and δx(T)
/// along each, for a Newton step; a cycle that is `Report::Never` reported is
/// integrated for its end only ([`System::integrate_cycle_end`]).
pub(super) fn start_direction_cycle(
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

/// Newton step for F(u) = P·Φ(x(u)) − u, whose Jacobian is P·∂x(T)/∂u − I, with P
/// picking V_sa and V_lv.
pub(super) fn newton_step(x0: &State, end: &CycleEnd, m: &[Direction; 2]) -> Option<[f64; 2]> {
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
