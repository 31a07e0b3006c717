//! Valve events: a valve whose pressure difference changes sign during a step ends the
//! step at the crossing, found by the Anderson–Björck variant of regula falsi on the
//! step's continuous extension.

use super::dopri::Step;
use super::{State, System, Valves};

impl System {
    /// Which valves' pressure differences have the wrong sign at the end of `step`.
    pub(super) fn crossed(&self, step: &Step, valves: Valves) -> Valves {
        let h = self.hemodynamics_with(step.k7.act.elastance, &step.x1, valves);
        let g_ao = h.p_lv - h.p_sa;
        let g_mv = h.p_sv - h.p_lv;
        Valves {
            aortic: if valves.aortic {
                g_ao < 0.0
            } else {
                g_ao > 0.0
            },
            mitral: if valves.mitral {
                g_mv < 0.0
            } else {
                g_mv > 0.0
            },
        }
    }

    /// Fraction θ ∈ [0, 1] of the step at which the earliest flagged valve event happens,
    /// found by the Anderson–Björck method on the continuous extension; and which valve(s)
    /// switch.
    pub(super) fn locate_event(
        &self,
        step: &Step,
        t0: f64,
        x0: &State,
        valves: Valves,
        flagged: Valves,
    ) -> (f64, Valves) {
        let seg = step.segment(t0, x0, valves);
        let g = |theta: f64, aortic: bool| -> f64 {
            let t = t0 + theta * step.h;
            let h = self.hemodynamics(t, &seg.state_at(t), valves);
            if aortic {
                h.p_lv - h.p_sa
            } else {
                h.p_sv - h.p_lv
            }
        };
        let mut best = (
            f64::INFINITY,
            Valves {
                aortic: false,
                mitral: false,
            },
        );
        for aortic in [true, false] {
            let is_flagged = if aortic {
                flagged.aortic
            } else {
                flagged.mitral
            };
            if !is_flagged {
                continue;
            }
            let theta = regula_falsi(|th| g(th, aortic), 0.0, 1.0);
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

/// Root of `g` on [a, b] where g(a) and g(b) differ in sign (regula falsi with
/// Anderson and Björck's scaling of the retained end, which on these valve events takes
/// ~7 evaluations where Illinois' halving took ~9); returns the end of the bracket on
/// the far side of the root.
fn regula_falsi(g: impl Fn(f64) -> f64, mut a: f64, mut b: f64) -> f64 {
    let mut ga = g(a);
    let mut gb = g(b);
    if ga == 0.0 || ga.signum() == gb.signum() {
        // Already on the switching surface at the step start.
        return a;
    }
    let mut side = 0;
    for _ in 0..100 {
        let c = (a * gb - b * ga) / (gb - ga);
        let gc = g(c);
        if gc == 0.0 || (b - a).abs() < 1e-12 {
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
