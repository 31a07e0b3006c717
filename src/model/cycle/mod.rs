//! One heart cycle of the ventricle–arterial(–venous) system.
//!
//! The right-hand side is the "Equations" of docs/model.md, written on the stressed
//! volumes x = [V_sa, V_sv, V_lv] (mL):
//!
//! ```text
//! dV_sa/dt = Q_lvao − Q_sys     dV_sv/dt = Q_sys − Q_svlv     dV_lv/dt = Q_svlv − Q_lvao
//! P_sa = V_sa/C_ao   P_sv = V_sv/C_sv (open loop: 6 mmHg)   P_lv = E(t)·V_lv + P_th
//! Q_lvao = (P_lv − P_sa)/Z_ao while the aortic valve is open, else 0
//! Q_svlv = (P_sv − P_lv)/R_mv while the mitral valve is open, else 0
//! Q_sys  = (P_sa − P_sv)/R_sys
//! ```
//!
//! Between valve events the system is linear in x, dx/dt = A(t)·x + b(t), so the cycle is
//! integrated piecewise: an adaptive Dormand–Prince 5(4) method with the valve state held
//! fixed inside each step, and each valve event (a sign change of P_lv − P_sa or
//! P_sv − P_lv) located on the method's continuous extension and made a step boundary.
//! The right-hand side is continuous across a valve event (the flow through a valve
//! starts and ends at zero), so derivatives of the solution need no jump terms at the
//! events: along a [`Direction`] (δx(0), δθ) the derivative δx(t) obeys the variational
//! equation δx' = ∂f/∂x·δx + ∂f/∂θ·δθ, integrated with the same Runge–Kutta stages as
//! the state (forward-mode differentiation of the discrete solution). Directions of the
//! start state drive the Newton iteration on the cycle map in [`super::simulate`];
//! parameter directions give exact Jacobians for the fits.
//!
//! One file per method: [`rhs`] the right-hand side and the hemodynamics, [`dopri`] the
//! Dormand–Prince 5(4) tableau, its step and continuous extension, [`events`] the
//! location of valve events, [`variational`] the directions (state and parameter
//! derivatives, carried four side by side in [`super::lanes`]); this file the types and
//! the cycle driver that combines them. The driver and the direction kernels are also
//! compiled for AVX2 and chosen at run time; without fused multiply–adds or
//! reassociation, both builds give the same bits.

mod dopri;
mod events;
mod rhs;
mod variational;

pub use dopri::Segment;

use super::SolveError;
use super::elastance::Activation;
use super::lanes::{F64x4, WIDTH, avx2_dispatch};
use super::params::Circulation;
use dopri::{error_norm_squared, step_factor};
use variational::Carry;

/// Stressed volumes [V_sa, V_sv, V_lv], mL. The open loop keeps V_sv at 0 (unused).
pub type State = [f64; 3];

/// A direction of differentiation and the derivative of the solution along it.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Direction {
    /// δx at the current time (δx(0) when the cycle starts), mL.
    pub dx: State,
    /// δθ, indexed like [`crate::model::ParamName::ALL`]; the period entry must be 0.
    pub dtheta: [f64; 10],
    /// Derivatives of the cycle integrals so far.
    pub dq: Quadratures,
}

/// Derivatives of the pressures and flows along a direction (or, with `L` a lane type,
/// along several directions side by side).
#[derive(Clone, Copy, Debug)]
pub struct HemoTangent<L = f64> {
    /// δP_sa, mmHg.
    pub p_sa: L,
    /// δP_sv, mmHg.
    pub p_sv: L,
    /// δP_lv, mmHg.
    pub p_lv: L,
    /// δQ_lvao, mL/s.
    pub q_ao: L,
    /// δQ_svlv, mL/s.
    pub q_mv: L,
    /// δQ_sys, mL/s.
    pub q_sys: L,
}

/// A point of the solution with everything its derivatives need.
#[derive(Clone, Copy, Debug)]
pub struct Linearisation {
    /// t/t_peak, which the activation's t_peak derivative −(t/t_peak)·de/dt needs (once
    /// per point rather than once per direction).
    t_rel: f64,
    e: f64,
    de_dt: f64,
    elastance: f64,
    x: State,
    valves: Valves,
    /// Pressures and flows at the point.
    pub hemo: Hemodynamics,
}

/// Running integrals over the cycle: [∫Q_lvao dt (mL), ∫P_ao dt (mmHg·s),
/// ∫P_sv dt (mmHg·s), ∫P_lv dV_lv (mmHg·mL)].
pub type Quadratures = [f64; 4];

/// Which valves are open.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Valves {
    /// Aortic valve (LV → arteries).
    pub aortic: bool,
    /// Mitral valve (veins → LV).
    pub mitral: bool,
}

/// A valve event: the time (s into the cycle), which valve, whether it opened, and the
/// state at that instant.
#[derive(Clone, Copy, Debug)]
pub struct ValveEvent {
    /// Time since the cycle start, s.
    pub t: f64,
    /// `true` for the aortic valve, `false` for the mitral valve.
    pub aortic: bool,
    /// `true` when the valve opened, `false` when it closed.
    pub opened: bool,
    /// State at the event.
    pub x: State,
}

/// Error control of the integrator: a step is accepted when the weighted RMS of the
/// local error estimate, with weights `atol + rtol·|x|`, is at most 1.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Tolerances {
    /// Relative tolerance.
    pub rtol: f64,
    /// Absolute tolerance, mL.
    pub atol: f64,
}

impl Default for Tolerances {
    /// rtol = 1e-7, atol = 1e-7 mL: waveforms agree with a fine-step reference to
    /// ~1e-6 of PP (tests/model_accuracy.rs); the adaptive step sequence leaves about
    /// 1e-9 relative noise in a fit's cost.
    fn default() -> Self {
        Tolerances {
            rtol: 1e-7,
            atol: 1e-7,
        }
    }
}

/// What one cycle produced beyond its end state: the continuous solution and the events.
#[derive(Clone, Debug, Default)]
pub struct CycleRecord {
    /// Accepted steps in time order, covering [0, T].
    pub segments: Vec<Segment>,
    /// Valve events in time order.
    pub events: Vec<ValveEvent>,
    /// Whether to keep the continuous extension of every direction.
    pub keep_directions: bool,
    /// Number of directions kept per segment.
    pub directions: usize,
    /// Continuous extensions of the directions, [`WIDTH`] side by side: per segment
    /// ⌈directions/WIDTH⌉ chunks, row-major.
    direction_coeffs: Vec<[[F64x4; 3]; 5]>,
    /// Per direction, the derivative of the first aortic-valve opening time, s.
    pub opening_dt: Vec<f64>,
}

impl CycleRecord {
    fn clear(&mut self) {
        self.segments.clear();
        self.events.clear();
        self.direction_coeffs.clear();
        self.opening_dt.clear();
    }

    /// The continuous extensions of the directions over segment `index`, [`WIDTH`] side
    /// by side in the order they were carried (lanes past the last direction are 0);
    /// evaluated with the segment's [`Segment::point`].
    pub(crate) fn direction_chunks(&self, index: usize) -> &[[[F64x4; 3]; 5]] {
        let n = self.directions.div_ceil(WIDTH);
        &self.direction_coeffs[index * n..(index + 1) * n]
    }

    /// Index of the segment that covers `t`.
    pub fn segment_index(&self, t: f64) -> usize {
        self.segments
            .partition_point(|s| s.t0 <= t)
            .saturating_sub(1)
    }

    /// [`Self::segment_index`] for times read in increasing order: `near` (the last
    /// index found) or the one after it when either covers `t`, else the binary search.
    /// The same index either way.
    pub fn segment_index_near(&self, near: usize, t: f64) -> usize {
        let covers = |i: usize| {
            self.segments.get(i).is_some_and(|s| s.t0 <= t)
                && self.segments.get(i + 1).is_none_or(|next| next.t0 > t)
        };
        if covers(near) {
            near
        } else if covers(near + 1) {
            near + 1
        } else {
            self.segment_index(t)
        }
    }

    /// The segment that covers `t`.
    pub fn segment_at(&self, t: f64) -> &Segment {
        &self.segments[self.segment_index(t)]
    }
}

/// End of one cycle.
#[derive(Clone, Copy, Debug)]
pub struct CycleEnd {
    /// State at t = T.
    pub x: State,
    /// Integrals over the cycle.
    pub quadratures: Quadratures,
    /// Accepted steps.
    pub steps: usize,
}

/// Pressures and flows at one instant.
#[derive(Clone, Copy, Debug)]
pub struct Hemodynamics {
    /// Arterial pressure P_sa, mmHg.
    pub p_sa: f64,
    /// Venous pressure P_sv, mmHg.
    pub p_sv: f64,
    /// LV pressure P_lv, mmHg.
    pub p_lv: f64,
    /// Aortic valve flow Q_lvao, mL/s.
    pub q_ao: f64,
    /// Mitral valve flow Q_svlv, mL/s.
    pub q_mv: f64,
    /// Peripheral flow Q_sys, mL/s.
    pub q_sys: f64,
}

impl Hemodynamics {
    /// Measured "aortic" pressure P_ao = max(P_sa, P_lv), mmHg.
    pub fn p_ao(&self) -> f64 {
        self.p_sa.max(self.p_lv)
    }
}

/// The model's right-hand side for one validated parameter set.
#[derive(Clone, Debug)]
pub struct System {
    circulation: Circulation,
    activation: Activation,
    period: f64,
    inv_c_ao: f64,
    inv_c_sv: f64,
    inv_r_sys: f64,
    inv_r_mv: f64,
    inv_z_ao: f64,
    e_min: f64,
    t_peak: f64,
    /// Closed loop: V_tot − P_th·(C_ao + C_sv), mL (NaN in the open loop); see
    /// [`System::scales_with_volume`].
    shifted_volume: f64,
}

/// Largest number of accepted plus rejected steps in one cycle before giving up.
const MAX_STEPS_PER_CYCLE: usize = 200_000;
/// Largest number of valve events in one cycle (a physiological cycle has four).
const MAX_EVENTS_PER_CYCLE: usize = 64;

impl System {
    avx2_dispatch! {
        /// Integrate one cycle t ∈ [0, T] from `x0`, carrying each of `directions` from its
        /// δx(0) to δx(T). The continuous solution and the valve events go into `record`
        /// (with the directions' continuous extensions when `record.keep_directions`).
        ///
        /// Each pass tries a step of the current size ([`System::try_step`]); a step whose
        /// error norm exceeds 1 is retried shorter; an accepted step that a valve event
        /// falls inside is cut at the event ([`System::locate_event`]) and retried to it;
        /// then the step is taken ([`Self::take_step`]), the valves switch
        /// ([`Self::switch_valves`]), and the next size follows from the error norm.
        pub fn integrate_cycle, integrate_cycle_avx2 => integrate_cycle_with::<true>(
            &self,
            x0: State,
            tol: Tolerances,
            directions: &mut [Direction],
            record: &mut CycleRecord,
        ) -> Result<CycleEnd, SolveError>;
    }

    avx2_dispatch! {
        /// [`Self::integrate_cycle`] for the cycle's end and the directions' δx(T) only,
        /// as a Newton step needs them from a cycle that is never reported: no
        /// continuous extension (`record.segments` stays empty), no quadratures (the
        /// end's are 0). The steps, and so the end, are those of the whole cycle to the
        /// bit, for less work than the whole cycle.
        pub fn integrate_cycle_end, integrate_cycle_end_avx2 => integrate_cycle_with::<false>(
            &self,
            x0: State,
            tol: Tolerances,
            directions: &mut [Direction],
            record: &mut CycleRecord,
        ) -> Result<CycleEnd, SolveError>;
    }

    /// The cycle's integration; with `WHOLE`, its continuous extension and quadratures
    /// too.
    #[inline(always)]
    fn integrate_cycle_with<const WHOLE: bool>(
        &self,
        x0: State,
        tol: Tolerances,
        directions: &mut [Direction],
        record: &mut CycleRecord,
    ) -> Result<CycleEnd, SolveError> {
        record.clear();
        record.directions = directions.len();
        let period = self.period;
        let (h_max, h_min) = (period / 10.0, period * 1e-14);
        let resolution = events::event_resolution(tol);
        let carry = Self::carry(directions, record);
        let mut at = Position {
            t: 0.0,
            x: x0,
            q: [0.0; 4],
            valves: self.valves_for(0.0, &x0),
        };
        let mut k1 = self.stage(0.0, &x0, at.valves);
        let mut h = period * 1e-3;
        let mut steps = 0;
        let end = |at: &Position, steps: usize| CycleEnd {
            x: at.x,
            quadratures: at.q,
            steps,
        };
        for _ in 0..MAX_STEPS_PER_CYCLE {
            if at.t >= period {
                return Ok(end(&at, steps));
            }
            let last = at.t + h >= period * (1.0 - 1e-12);
            if last {
                h = period - at.t;
            }
            let keep = record.keep_directions;
            let mut step = self.try_step::<WHOLE>(at.t, &at.x, &k1, h, at.valves, keep);
            let err2 = error_norm_squared(&step.err, &at.x, step.x1(), tol);
            if !err2.is_finite() {
                return Err(SolveError::NonFinite { t: at.t });
            }
            if err2 > 1.0 {
                h *= step_factor(err2, 0.2, 1.0);
                if h < h_min {
                    return Err(SolveError::StepSizeTooSmall { t: at.t });
                }
                continue;
            }
            let toggle = self.cut_at_event::<WHOLE>(&mut step, &at, &k1, keep, (h_min, resolution));
            let event = toggle.aortic || toggle.mitral;
            if step.h > 0.0 {
                self.take_step::<WHOLE>(&mut at, &step, (directions, carry), record);
                steps += 1;
            }
            k1 = if event {
                self.switch_valves(&mut at, toggle, directions, record)?;
                self.stage(at.t, &at.x, at.valves)
            } else {
                step.k7
            };
            if last && !event {
                return Ok(end(&at, steps));
            }
            let factor = if err2 == 0.0 {
                5.0
            } else {
                step_factor(err2, 0.2, 5.0)
            };
            h = (step.h.max(h) * factor).min(h_max);
        }
        Err(SolveError::TooManySteps { t: at.t })
    }

    /// Cut an accepted `step` from `at` (first stage `k1`) where a valve whose pressure
    /// difference changed sign during it crosses: the step is retried to the crossing (of
    /// length 0 when that is within `h_min` of its start). The valves that switch there;
    /// none, and the step as it was, without a crossing.
    #[inline(always)]
    fn cut_at_event<const WHOLE: bool>(
        &self,
        step: &mut dopri::Step,
        at: &Position,
        k1: &rhs::Stage,
        keep: bool,
        (h_min, resolution): (f64, f64),
    ) -> Valves {
        let crossing = self.crossed(step, at.valves);
        if !(crossing.0.aortic || crossing.0.mitral) {
            return crossing.0;
        }
        let (theta, which) =
            self.locate_event(step, (at.t, &at.x, k1), at.valves, crossing, resolution);
        if theta * step.h > h_min {
            *step = self.try_step::<WHOLE>(at.t, &at.x, k1, theta * step.h, at.valves, keep);
        } else {
            step.h = 0.0;
        }
        which
    }

    /// Advance `at` over an accepted step: carry the directions, record the step's
    /// continuous extension, add its quadratures.
    #[inline(always)]
    fn take_step<const WHOLE: bool>(
        &self,
        at: &mut Position,
        step: &dopri::Step,
        directions: (&mut [Direction], Carry),
        record: &mut CycleRecord,
    ) {
        self.propagate_directions(directions, at.t, step, at.valves, record);
        if WHOLE {
            record.segments.push(step.segment(at.t, &at.x, at.valves));
            for (qi, dq) in at.q.iter_mut().zip(step.dq) {
                *qi += dq;
            }
        }
        at.t += step.h;
        at.x = *step.x1();
    }

    /// Open or close the valves `toggle` names at `at`, recording each event (and, at
    /// the first aortic opening, the derivatives of its time along the directions).
    fn switch_valves(
        &self,
        at: &mut Position,
        toggle: Valves,
        directions: &[Direction],
        record: &mut CycleRecord,
    ) -> Result<(), SolveError> {
        if record.events.len() >= MAX_EVENTS_PER_CYCLE {
            return Err(SolveError::ValveChatter { t: at.t });
        }
        if toggle.aortic {
            let first_opening =
                !at.valves.aortic && !record.events.iter().any(|e| e.aortic && e.opened);
            if first_opening && !directions.is_empty() {
                self.record_opening_derivatives(directions, at.t, &at.x, at.valves, record);
            }
            at.valves.aortic = !at.valves.aortic;
            record.events.push(ValveEvent {
                t: at.t,
                aortic: true,
                opened: at.valves.aortic,
                x: at.x,
            });
        }
        if toggle.mitral {
            at.valves.mitral = !at.valves.mitral;
            record.events.push(ValveEvent {
                t: at.t,
                aortic: false,
                opened: at.valves.mitral,
                x: at.x,
            });
        }
        Ok(())
    }
}

/// Where the integration of a cycle stands.
struct Position {
    /// Time since the cycle start, s.
    t: f64,
    /// The state there: the model's stressed volumes, mL.
    x: State,
    /// Quadratures so far.
    q: Quadratures,
    /// Valves open now.
    valves: Valves,
}

#[cfg(test)]
mod tests {
    use super::{CycleRecord, System, Tolerances};
    use crate::model::{Circulation, Params, initial_state};

    /// A cycle integrated for its end only takes the whole cycle's steps: the same end
    /// state, start directions and events to the bit, with no continuous extension and
    /// no quadratures; at loose and at default tolerances, in both loops.
    #[test]
    fn the_end_of_a_cycle_is_the_whole_cycles_end() {
        let p = Params::PAPER1_TRUE;
        for circulation in [Circulation::Closed, Circulation::Open] {
            let system = System::new(circulation, &p).unwrap();
            let x0 = initial_state(circulation, &p);
            for tol in [1e-4, 1e-7] {
                let tol = Tolerances {
                    rtol: tol,
                    atol: tol,
                };
                let (mut whole, mut end_only) = (CycleRecord::default(), CycleRecord::default());
                let (mut dw, mut de) = (system.start_directions(), system.start_directions());
                let w = system
                    .integrate_cycle(x0, tol, &mut dw, &mut whole)
                    .unwrap();
                let e = system
                    .integrate_cycle_end(x0, tol, &mut de, &mut end_only)
                    .unwrap();
                let bits = |x: &[f64]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&w.x), bits(&e.x), "{circulation} {tol:?}");
                assert_eq!(w.steps, e.steps);
                assert_eq!(w.steps, whole.segments.len());
                for (a, b) in dw.iter().zip(&de) {
                    assert_eq!(bits(&a.dx), bits(&b.dx));
                }
                let times =
                    |r: &CycleRecord| r.events.iter().map(|e| e.t.to_bits()).collect::<Vec<_>>();
                assert_eq!(times(&whole), times(&end_only));
                assert_eq!(whole.events.len(), 4);
                assert!(end_only.segments.is_empty());
                assert_eq!(e.quadratures, [0.0; 4]);
                assert!(w.quadratures[0] > 0.0, "the stroke volume");
            }
        }
    }

    /// The search from a nearby index finds the binary search's segment for every
    /// time and every starting index, including the times of the segment starts.
    #[test]
    fn the_search_near_an_index_finds_the_same_segment() {
        let p = Params::PAPER1_TRUE;
        let system = System::new(Circulation::Closed, &p).unwrap();
        let mut record = CycleRecord::default();
        let x0 = initial_state(Circulation::Closed, &p);
        system
            .integrate_cycle(x0, Tolerances::default(), &mut [], &mut record)
            .unwrap();
        let n = record.segments.len();
        assert!(n > 20, "{n} segments");
        let starts = record.segments.iter().map(|s| s.t0);
        let times: Vec<f64> = (0..=500)
            .map(|k| k as f64 * p.period / 500.0)
            .chain(starts)
            .collect();
        for &t in &times {
            let expected = record.segment_index(t);
            for near in [
                0,
                expected.saturating_sub(1),
                expected,
                expected + 1,
                n - 1,
                n,
            ] {
                assert_eq!(record.segment_index_near(near, t), expected, "t = {t}");
            }
        }
    }
}
