//! Valve events: a valve whose pressure difference changes sign during a step ends the
//! step at the crossing, found by the Anderson–Björck variant of regula falsi on the
//! step's continuous extension.

use super::dopri::Step;
use super::rhs::Stage;
use super::{Hemodynamics, State, System, Tolerances, Valves};
use crate::model::params::P_TH;

/// The valves' pressure differences [P_lv − P_sa, P_sv − P_lv], mmHg: each valve opens
/// where its difference turns positive and closes where it turns negative.
pub(super) type Gaps = [f64; 2];

fn gaps(h: &Hemodynamics) -> Gaps {
    [h.p_lv - h.p_sa, h.p_sv - h.p_lv]
}

impl System {
    /// One valve's pressure difference ([`Gaps`]: 0 aortic, 1 mitral) at time `t` for
    /// state `x`: the same numbers as [`gaps`] of [`System::hemodynamics`] there, without
    /// the flows.
    #[inline(always)]
    fn gap(&self, valve: usize, t: f64, x: &State) -> f64 {
        let p_lv = self.activation.elastance(t) * x[2] + P_TH;
        if valve == 0 {
            p_lv - x[0] * self.inv_c_ao
        } else {
            self.p_sv(x) - p_lv
        }
    }

    /// Which valves' pressure differences have the wrong sign at the end of `step`, and
    /// the differences there.
    pub(super) fn crossed(&self, step: &Step, valves: Valves) -> (Valves, Gaps) {
        let g = gaps(&self.hemodynamics_with(step.k7.act.elastance, step.x1(), valves));
        let wrong = |open: bool, g: f64| if open { g < 0.0 } else { g > 0.0 };
        let flagged = Valves {
            aortic: wrong(valves.aortic, g[0]),
            mitral: wrong(valves.mitral, g[1]),
        };
        (flagged, g)
    }

    /// Fraction θ ∈ [0, 1] of the step at which the earliest flagged valve event happens,
    /// found by the Anderson–Björck method on the continuous extension; and which valve(s)
    /// switch. `k1` is the step's first stage (at `x0`), `end` the differences at its end
    /// ([`Self::crossed`]): the bracket's values, so the search spends no evaluation on
    /// them. θ is found to `resolution` ([`event_resolution`]).
    pub(super) fn locate_event(
        &self,
        step: &Step,
        (t0, x0, k1): (f64, &State, &Stage),
        valves: Valves,
        (flagged, end): (Valves, Gaps),
        resolution: f64,
    ) -> (f64, Valves) {
        let seg = step.segment(t0, x0, valves);
        let start = gaps(&self.hemodynamics_with(k1.act.elastance, x0, valves));
        let g = |theta: f64, valve: usize| -> f64 {
            let t = t0 + theta * step.h;
            self.gap(valve, t, &seg.state_at(t))
        };
        let mut best = (
            f64::INFINITY,
            Valves {
                aortic: false,
                mitral: false,
            },
        );
        for (valve, is_flagged) in [flagged.aortic, flagged.mitral].into_iter().enumerate() {
            if !is_flagged {
                continue;
            }
            let aortic = valve == 0;
            let theta = regula_falsi(
                |th| g(th, valve),
                (0.0, start[valve]),
                (1.0, end[valve]),
                resolution,
            );
            if theta < best.0 - 1e-12 {
                best = (
                    theta,
                    Valves {
                        aortic,
                        mitral: !aortic,
                    },
                );
            } else if (theta - best.0).abs() <= 1e-12 {
                best.1.aortic |= aortic;
                best.1.mitral |= !aortic;
            }
        }
        best
    }
}

/// The fraction of a step to which a valve event is located at tolerances `tol`:
/// 1e-5·rtol, and never coarser than 1e-12 at the default rtol = 1e-7 or tighter.
///
/// A crossing placed δθ off moves the state by about δθ·h·|Δf|, the jump of the rate
/// at the switch over the step h, which is 1e-5 of the tolerance or less at this
/// resolution. The loose cycles (rtol 1e-4, 1e-6) thus stop their search after one or
/// two evaluations fewer; their end states, and the Newton steps from them, move
/// within their own integration error only.
pub(super) fn event_resolution(tol: Tolerances) -> f64 {
    (1e-5 * tol.rtol).max(1e-12)
}

/// Root of `g` on [a, b] from its values there, of different signs (regula falsi with
/// Anderson and Björck's scaling of the retained end, which on these valve events takes
/// fewer evaluations than Illinois' halving: `docs/performance.md`, "Searches");
/// returns the end of the bracket on the far side of the root, or the iterate where the
/// search stopped.
///
/// It stops where |g| ≤ resolution·(|g(a)| + |g(b)|), a root to ~`resolution` of the
/// bracket where g is near linear over it (as the bracket-width test below has it); at
/// 1e-12 further iterations would only move through the rounding noise of the pressure
/// differences (~1e-14 mmHg) and cost evaluations (measured: same section).
fn regula_falsi(
    g: impl Fn(f64) -> f64,
    (mut a, mut ga): (f64, f64),
    (mut b, mut gb): (f64, f64),
    resolution: f64,
) -> f64 {
    if ga == 0.0 || ga.signum() == gb.signum() {
        // Already on the switching surface at the step start.
        return a;
    }
    let small = resolution * (ga.abs() + gb.abs());
    let mut side = 0;
    for _ in 0..100 {
        let c = (a * gb - b * ga) / (gb - ga);
        let gc = g(c);
        if gc.abs() <= small || (b - a).abs() < 1e-12 {
            return c;
        }
        // When the same end moves twice running, the other end's value is scaled down
        // so that the next secant reaches past the root: by Anderson and Björck's
        // m = 1 − g(c)/g(end moved), or by Illinois' ½ when m ≤ 0.
        if gc.signum() == gb.signum() {
            if side == 1 {
                let m = 1.0 - gc / gb;
                ga *= if m > 0.0 { m } else { 0.5 };
            }
            b = c;
            gb = gc;
            side = 1;
        } else {
            if side == -1 {
                let m = 1.0 - gc / ga;
                gb *= if m > 0.0 { m } else { 0.5 };
            }
            a = c;
            ga = gc;
            side = -1;
        }
    }
    b
}
