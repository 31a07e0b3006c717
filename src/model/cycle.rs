//! One heart cycle of the ventricle–arterial(–venous) system.
//!
//! The right-hand side is MODEL.md's "Closed loop" / "Open loop", written on the stressed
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

use super::SolveError;
use super::elastance::Activation;
use super::params::{Circulation, P_SV_OPEN, P_TH, ParamName, Params};

/// Stressed volumes [V_sa, V_sv, V_lv], mL. The open loop keeps V_sv at 0 (unused).
pub type State = [f64; 3];

/// A direction of differentiation and the derivative of the solution along it.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Direction {
    /// δx at the current time (δx(0) when the cycle starts), mL.
    pub dx: State,
    /// δθ, indexed like [`ParamName::ALL`]; the period entry must be 0.
    pub dtheta: [f64; 10],
    /// Derivatives of the cycle integrals so far.
    pub dq: Quadratures,
}

/// Derivatives of the pressures and flows along a direction.
#[derive(Clone, Copy, Debug)]
pub struct HemoTangent {
    /// δP_sa, mmHg.
    pub p_sa: f64,
    /// δP_sv, mmHg.
    pub p_sv: f64,
    /// δP_lv, mmHg.
    pub p_lv: f64,
    /// δQ_lvao, mL/s.
    pub q_ao: f64,
    /// δQ_svlv, mL/s.
    pub q_mv: f64,
    /// δQ_sys, mL/s.
    pub q_sys: f64,
}

/// A point of the solution with everything its derivatives need.
#[derive(Clone, Copy, Debug)]
pub struct Linearisation {
    t: f64,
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

/// One accepted step's continuous extension (Hairer's `contd5` form of Dormand–Prince).
#[derive(Clone, Copy, Debug)]
pub struct Segment {
    /// Step start, s into the cycle.
    pub t0: f64,
    /// Step length, s.
    pub h: f64,
    /// Valve state held during the step.
    pub valves: Valves,
    coeffs: [State; 5],
}

impl Segment {
    /// State at time `t` (t0 ≤ t ≤ t0 + h), 4th-order accurate.
    pub fn state_at(&self, t: f64) -> State {
        evaluate_dense(&self.coeffs, self.t0, self.h, t)
    }
}

fn evaluate_dense(c: &[State; 5], t0: f64, h: f64, t: f64) -> State {
    let th = ((t - t0) / h).clamp(0.0, 1.0);
    let th1 = 1.0 - th;
    std::array::from_fn(|i| {
        c[0][i] + th * (c[1][i] + th1 * (c[2][i] + th * (c[3][i] + th1 * c[4][i])))
    })
}

/// Hairer's `contd5` coefficients of one step from x0 to x1 with stage derivatives k.
fn dense_coeffs(x0: &State, x1: &State, k: &[State; 7], h: f64) -> [State; 5] {
    let mut coeffs = [[0.0; 3]; 5];
    for i in 0..3 {
        let ydiff = x1[i] - x0[i];
        let bspl = h * k[0][i] - ydiff;
        coeffs[0][i] = x0[i];
        coeffs[1][i] = ydiff;
        coeffs[2][i] = bspl;
        coeffs[3][i] = ydiff - h * k[6][i] - bspl;
        coeffs[4][i] = h * (0..7).map(|j| D[j] * k[j][i]).sum::<f64>();
    }
    coeffs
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
    /// Continuous extensions of the directions, `segments.len() × directions`, row-major.
    direction_coeffs: Vec<[State; 5]>,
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

    /// δx of direction `d` at time `t` in segment `index`.
    pub fn direction_at(&self, index: usize, d: usize, t: f64) -> State {
        let seg = &self.segments[index];
        evaluate_dense(
            &self.direction_coeffs[index * self.directions + d],
            seg.t0,
            seg.h,
            t,
        )
    }

    /// Index of the segment that covers `t`.
    pub fn segment_index(&self, t: f64) -> usize {
        self.segments
            .partition_point(|s| s.t0 <= t)
            .saturating_sub(1)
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
}

// Dormand–Prince 5(4) tableau (Dormand & Prince 1980; Hairer, Nørsett & Wanner, Table 5.2).
const C: [f64; 7] = [0.0, 0.2, 0.3, 0.8, 8.0 / 9.0, 1.0, 1.0];
const A: [[f64; 6]; 7] = [
    [0.0; 6],
    [0.2, 0.0, 0.0, 0.0, 0.0, 0.0],
    [3.0 / 40.0, 9.0 / 40.0, 0.0, 0.0, 0.0, 0.0],
    [44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0, 0.0, 0.0, 0.0],
    [
        19372.0 / 6561.0,
        -25360.0 / 2187.0,
        64448.0 / 6561.0,
        -212.0 / 729.0,
        0.0,
        0.0,
    ],
    [
        9017.0 / 3168.0,
        -355.0 / 33.0,
        46732.0 / 5247.0,
        49.0 / 176.0,
        -5103.0 / 18656.0,
        0.0,
    ],
    [
        35.0 / 384.0,
        0.0,
        500.0 / 1113.0,
        125.0 / 192.0,
        -2187.0 / 6784.0,
        11.0 / 84.0,
    ],
];
/// 5th-order weights (equal to the last row of A: first same as last).
const B: [f64; 7] = [
    35.0 / 384.0,
    0.0,
    500.0 / 1113.0,
    125.0 / 192.0,
    -2187.0 / 6784.0,
    11.0 / 84.0,
    0.0,
];
/// Difference between the 5th- and the embedded 4th-order weights.
const E: [f64; 7] = [
    71.0 / 57600.0,
    0.0,
    -71.0 / 16695.0,
    71.0 / 1920.0,
    -17253.0 / 339200.0,
    22.0 / 525.0,
    -1.0 / 40.0,
];
/// Continuous-extension weights of Dormand–Prince (Hairer's `dopri5`, d1…d7).
const D: [f64; 7] = [
    -12715105075.0 / 11282082432.0,
    0.0,
    87487479700.0 / 32700410799.0,
    -10690763975.0 / 1880347072.0,
    701980252875.0 / 199316789632.0,
    -1453857185.0 / 822651844.0,
    69997945.0 / 29380423.0,
];

/// Largest number of accepted plus rejected steps in one cycle before giving up.
const MAX_STEPS_PER_CYCLE: usize = 200_000;
/// Largest number of valve events in one cycle (a physiological cycle has four).
const MAX_EVENTS_PER_CYCLE: usize = 64;

/// Activation at one time: e, de/dt (only when asked for; else 0) and E.
#[derive(Clone, Copy, Debug, Default)]
struct Act {
    e: f64,
    de_dt: f64,
    elastance: f64,
}

/// Stage evaluation: derivative, quadrature integrands and the activation used.
struct Stage {
    dx: State,
    dq: Quadratures,
    act: Act,
}

impl System {
    /// Build the right-hand side, validating the parameters first.
    pub fn new(circulation: Circulation, p: &Params) -> Result<Self, SolveError> {
        p.validate(circulation)?;
        let inv_c_sv = match circulation {
            Circulation::Closed => 1.0 / p.c_sv.unwrap_or(f64::NAN),
            Circulation::Open => 0.0,
        };
        Ok(System {
            circulation,
            activation: Activation::new(p.t_peak, p.e_min, p.e_max),
            period: p.period,
            inv_c_ao: 1.0 / p.c_ao,
            inv_c_sv,
            inv_r_sys: 1.0 / p.r_sys,
            inv_r_mv: 1.0 / p.r_mv,
            inv_z_ao: 1.0 / p.z_ao,
            e_min: p.e_min,
            t_peak: p.t_peak,
        })
    }

    /// The circulation this system models.
    pub fn circulation(&self) -> Circulation {
        self.circulation
    }

    /// Heart period T, s.
    pub fn period(&self) -> f64 {
        self.period
    }

    #[inline]
    fn p_sv(&self, x: &State) -> f64 {
        match self.circulation {
            Circulation::Closed => x[1] * self.inv_c_sv,
            Circulation::Open => P_SV_OPEN,
        }
    }

    /// Pressures and flows at time `t` (s into the cycle) for state `x` and valve state.
    pub fn hemodynamics(&self, t: f64, x: &State, valves: Valves) -> Hemodynamics {
        self.hemodynamics_with(self.activation.elastance(t), x, valves)
    }

    #[inline]
    fn hemodynamics_with(&self, elastance: f64, x: &State, valves: Valves) -> Hemodynamics {
        let p_sa = x[0] * self.inv_c_ao;
        let p_sv = self.p_sv(x);
        let p_lv = elastance * x[2] + P_TH;
        let q_ao = if valves.aortic {
            (p_lv - p_sa) * self.inv_z_ao
        } else {
            0.0
        };
        let q_mv = if valves.mitral {
            (p_sv - p_lv) * self.inv_r_mv
        } else {
            0.0
        };
        Hemodynamics {
            p_sa,
            p_sv,
            p_lv,
            q_ao,
            q_mv,
            q_sys: (p_sa - p_sv) * self.inv_r_sys,
        }
    }

    /// The valve state that the pressures of `x` at time `t` imply (diodes).
    pub fn valves_for(&self, t: f64, x: &State) -> Valves {
        let h = self.hemodynamics(
            t,
            x,
            Valves {
                aortic: false,
                mitral: false,
            },
        );
        Valves {
            aortic: h.p_lv > h.p_sa,
            mitral: h.p_sv > h.p_lv,
        }
    }

    #[inline]
    fn act<const RATE: bool>(&self, t: f64) -> Act {
        let (e, de_dt) = if RATE {
            self.activation.with_rate(t)
        } else {
            (self.activation.normalised(t), 0.0)
        };
        Act {
            e,
            de_dt,
            elastance: self.activation.span() * e + self.e_min,
        }
    }

    #[inline]
    fn stage(&self, t: f64, x: &State, valves: Valves) -> Stage {
        self.stage_with(self.act::<false>(t), x, valves)
    }

    #[inline]
    fn stage_with(&self, act: Act, x: &State, valves: Valves) -> Stage {
        let h = self.hemodynamics_with(act.elastance, x, valves);
        let dv_sv = match self.circulation {
            Circulation::Closed => h.q_sys - h.q_mv,
            Circulation::Open => 0.0,
        };
        let dv_lv = h.q_mv - h.q_ao;
        Stage {
            dx: [h.q_ao - h.q_sys, dv_sv, dv_lv],
            dq: [h.q_ao, h.p_ao(), h.p_sv, h.p_lv * dv_lv],
            act,
        }
    }

    /// dx/dt at (t, x) with the given valves.
    pub fn rate(&self, t: f64, x: &State, valves: Valves) -> State {
        self.stage(t, x, valves).dx
    }

    /// The solution point (t, x) with the given valves, ready for differentiation.
    pub fn linearise(&self, t: f64, x: &State, valves: Valves) -> Linearisation {
        self.linearise_with(t, self.act::<true>(t), x, valves)
    }

    fn linearise_with(&self, t: f64, act: Act, x: &State, valves: Valves) -> Linearisation {
        Linearisation {
            t,
            e: act.e,
            de_dt: act.de_dt,
            elastance: act.elastance,
            x: *x,
            valves,
            hemo: self.hemodynamics_with(act.elastance, x, valves),
        }
    }

    /// Derivatives of the pressures and flows at `lin` along (δx, δθ, δt): δt moves the
    /// time at which the activation is read (for the derivative of a sample time).
    ///
    /// ```text
    /// δP_sa = (δV_sa − P_sa·δC_ao)/C_ao          δP_sv = (δV_sv − P_sv·δC_sv)/C_sv
    /// δE    = e·δE_max + (1 − e)·δE_min + (E_max − E_min)·(de/dt·δt − (t/t_peak)·de/dt·δt_peak)
    /// δP_lv = E·δV_lv + V_lv·δE
    /// δQ_sys = (δP_sa − δP_sv − Q_sys·δR_sys)/R_sys
    /// δQ_lvao = (δP_lv − δP_sa − Q_lvao·δZ_ao)/Z_ao  (valve open)
    /// δQ_svlv = (δP_sv − δP_lv − Q_svlv·δR_mv)/R_mv  (valve open)
    /// ```
    pub fn tangent(
        &self,
        lin: &Linearisation,
        dx: &State,
        dtheta: &[f64; 10],
        dt: f64,
    ) -> HemoTangent {
        let h = &lin.hemo;
        let d = |name: ParamName| dtheta[name.index()];
        let p_sa = (dx[0] - h.p_sa * d(ParamName::CAo)) * self.inv_c_ao;
        let p_sv = match self.circulation {
            Circulation::Closed => (dx[1] - h.p_sv * d(ParamName::CSv)) * self.inv_c_sv,
            Circulation::Open => 0.0,
        };
        let de = lin.de_dt * (dt - lin.t / self.t_peak * d(ParamName::TPeak));
        let d_elastance = lin.e * d(ParamName::EMax)
            + (1.0 - lin.e) * d(ParamName::EMin)
            + self.activation.span() * de;
        let p_lv = lin.elastance * dx[2] + lin.x[2] * d_elastance;
        let q_ao = if lin.valves.aortic {
            (p_lv - p_sa - h.q_ao * d(ParamName::ZAo)) * self.inv_z_ao
        } else {
            0.0
        };
        let q_mv = if lin.valves.mitral {
            (p_sv - p_lv - h.q_mv * d(ParamName::RMv)) * self.inv_r_mv
        } else {
            0.0
        };
        HemoTangent {
            p_sa,
            p_sv,
            p_lv,
            q_ao,
            q_mv,
            q_sys: (p_sa - p_sv - h.q_sys * d(ParamName::RSys)) * self.inv_r_sys,
        }
    }

    /// ∂f/∂x·δx for elastance E and the given valves: the variational equation of a
    /// direction without parameter part (the Newton directions).
    #[inline]
    fn state_tangent(&self, elastance: f64, valves: Valves, dx: &State) -> State {
        let p_sa = dx[0] * self.inv_c_ao;
        let p_sv = match self.circulation {
            Circulation::Closed => dx[1] * self.inv_c_sv,
            Circulation::Open => 0.0,
        };
        let p_lv = elastance * dx[2];
        let q_ao = if valves.aortic {
            (p_lv - p_sa) * self.inv_z_ao
        } else {
            0.0
        };
        let q_mv = if valves.mitral {
            (p_sv - p_lv) * self.inv_r_mv
        } else {
            0.0
        };
        let q_sys = (p_sa - p_sv) * self.inv_r_sys;
        let dv_sv = match self.circulation {
            Circulation::Closed => q_sys - q_mv,
            Circulation::Open => 0.0,
        };
        [q_ao - q_sys, dv_sv, q_mv - q_ao]
    }

    /// Derivative of the right-hand side and of the quadrature integrands along a
    /// direction (the variational equation).
    fn tangent_rhs(
        &self,
        lin: &Linearisation,
        dx: &State,
        dtheta: &[f64; 10],
    ) -> (State, Quadratures) {
        let t = self.tangent(lin, dx, dtheta, 0.0);
        let h = &lin.hemo;
        let dv_lv = h.q_mv - h.q_ao;
        let d_dv_lv = t.q_mv - t.q_ao;
        let d_dv_sv = match self.circulation {
            Circulation::Closed => t.q_sys - t.q_mv,
            Circulation::Open => 0.0,
        };
        let d_p_ao = if lin.valves.aortic { t.p_lv } else { t.p_sa };
        (
            [t.q_ao - t.q_sys, d_dv_sv, d_dv_lv],
            [t.q_ao, d_p_ao, t.p_sv, t.p_lv * dv_lv + h.p_lv * d_dv_lv],
        )
    }

    /// The directions of the two periodicity unknowns u = (V_sa(0), V_lv(0)); V_sv(0)
    /// follows as V_tot − V_sa − V_lv in the closed loop.
    pub fn start_directions(&self) -> [Direction; 2] {
        let dv_sv = match self.circulation {
            Circulation::Closed => -1.0,
            Circulation::Open => 0.0,
        };
        [
            Direction {
                dx: [1.0, dv_sv, 0.0],
                ..Direction::default()
            },
            Direction {
                dx: [0.0, dv_sv, 1.0],
                ..Direction::default()
            },
        ]
    }

    /// The direction of parameter `name` at fixed unknowns u (V_tot moves V_sv(0)).
    pub fn parameter_direction(&self, name: ParamName) -> Direction {
        let mut d = Direction::default();
        d.dtheta[name.index()] = 1.0;
        if name == ParamName::VTot {
            d.dx[1] = 1.0;
        }
        d
    }

    /// Integrate one cycle t ∈ [0, T] from `x0`, carrying each of `directions` from its
    /// δx(0) to δx(T). The continuous solution and the valve events go into `record`
    /// (with the directions' continuous extensions when `record.keep_directions`).
    pub fn integrate_cycle(
        &self,
        x0: State,
        tol: Tolerances,
        directions: &mut [Direction],
        record: &mut CycleRecord,
    ) -> Result<CycleEnd, SolveError> {
        record.clear();
        let period = self.period;
        let h_max = period / 10.0;
        let h_min = period * 1e-14;
        let mut t = 0.0;
        let mut x = x0;
        record.directions = directions.len();
        let mut q: Quadratures = [0.0; 4];
        let mut valves = self.valves_for(0.0, &x);
        let mut k1 = self.stage(t, &x, valves);
        let mut h = period * 1e-3;
        let mut attempts = 0usize;

        while t < period {
            attempts += 1;
            if attempts > MAX_STEPS_PER_CYCLE {
                return Err(SolveError::TooManySteps { t });
            }
            let last = t + h >= period * (1.0 - 1e-12);
            if last {
                h = period - t;
            }
            let mut step = self.try_step(t, &x, &k1, h, valves, record.keep_directions);
            let err = error_norm(&step.err, &x, &step.x1, tol);
            if !err.is_finite() {
                return Err(SolveError::NonFinite { t });
            }
            if err > 1.0 {
                let factor = (0.9 * err.powf(-0.2)).clamp(0.2, 1.0);
                h *= factor;
                if h < h_min {
                    return Err(SolveError::StepSizeTooSmall { t });
                }
                continue;
            }
            // A valve whose pressure difference changed sign during the step closes the
            // step at the crossing.
            let mut toggle = self.crossed(&step, valves);
            if toggle.aortic || toggle.mitral {
                let (theta, which) = self.locate_event(&step, t, &x, valves, toggle);
                toggle = which;
                if theta * step.h > h_min {
                    step =
                        self.try_step(t, &x, &k1, theta * step.h, valves, record.keep_directions);
                } else {
                    step.h = 0.0;
                }
            }
            if step.h > 0.0 {
                if !directions.is_empty() {
                    self.propagate_directions(directions, t, &x, &step, valves, record);
                }
                record.segments.push(step.segment(t, &x, valves));
                for (qi, dq) in q.iter_mut().zip(step.dq) {
                    *qi += dq;
                }
                t += step.h;
                x = step.x1;
            }
            if toggle.aortic || toggle.mitral {
                if record.events.len() >= MAX_EVENTS_PER_CYCLE {
                    return Err(SolveError::ValveChatter { t });
                }
                if toggle.aortic {
                    let first_opening =
                        !valves.aortic && !record.events.iter().any(|e| e.aortic && e.opened);
                    if first_opening && !directions.is_empty() {
                        self.record_opening_derivatives(directions, t, &x, valves, record);
                    }
                    valves.aortic = !valves.aortic;
                    record.events.push(ValveEvent {
                        t,
                        aortic: true,
                        opened: valves.aortic,
                        x,
                    });
                }
                if toggle.mitral {
                    valves.mitral = !valves.mitral;
                    record.events.push(ValveEvent {
                        t,
                        aortic: false,
                        opened: valves.mitral,
                        x,
                    });
                }
                k1 = self.stage(t, &x, valves);
            } else {
                k1 = step.k7;
            }
            if last && !(toggle.aortic || toggle.mitral) {
                break;
            }
            let factor = if err == 0.0 {
                5.0
            } else {
                (0.9 * err.powf(-0.2)).clamp(0.2, 5.0)
            };
            h = (step.h.max(h) * factor).min(h_max);
        }
        Ok(CycleEnd {
            x,
            quadratures: q,
            steps: record.segments.len(),
        })
    }

    /// One Dormand–Prince step; with `rates`, the stages also keep de/dt for the
    /// directions' linearisation.
    fn try_step(&self, t: f64, x: &State, k1: &Stage, h: f64, valves: Valves, rates: bool) -> Step {
        let mut k: [State; 7] = [[0.0; 3]; 7];
        let mut dq: [Quadratures; 7] = [[0.0; 4]; 7];
        let mut acts = [Act::default(); 7];
        k[0] = k1.dx;
        dq[0] = k1.dq;
        acts[0] = if rates { self.act::<true>(t) } else { k1.act };
        let mut last = None;
        for s in 1..7 {
            let xs: State =
                std::array::from_fn(|i| x[i] + h * (0..s).map(|j| A[s][j] * k[j][i]).sum::<f64>());
            // Stages 6 and 7 both sit at t + h: one elastance evaluation serves both.
            let st = if s == 6 {
                self.stage_with(acts[5], &xs, valves)
            } else {
                let act = if rates {
                    self.act::<true>(t + C[s] * h)
                } else {
                    self.act::<false>(t + C[s] * h)
                };
                self.stage_with(act, &xs, valves)
            };
            k[s] = st.dx;
            dq[s] = st.dq;
            acts[s] = st.act;
            if s == 6 {
                last = Some((xs, st));
            }
        }
        let (x1, k7) = last.expect("seven stages");
        let err = std::array::from_fn(|i| h * (0..7).map(|j| E[j] * k[j][i]).sum::<f64>());
        let dq_sum = std::array::from_fn(|i| h * (0..7).map(|j| B[j] * dq[j][i]).sum::<f64>());
        Step {
            h,
            x1,
            err,
            k,
            acts,
            dq: dq_sum,
            k7,
        }
    }

    /// Which valves' pressure differences have the wrong sign at the end of `step`.
    fn crossed(&self, step: &Step, valves: Valves) -> Valves {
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
    /// found by the Illinois method on the continuous extension; and which valve(s) switch.
    fn locate_event(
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
            let theta = illinois(|th| g(th, aortic), 0.0, 1.0);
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

    /// Carry every direction over an accepted step with the step's own stages.
    fn propagate_directions(
        &self,
        directions: &mut [Direction],
        t: f64,
        x0: &State,
        step: &Step,
        valves: Valves,
        record: &mut CycleRecord,
    ) {
        let h = step.h;
        if !record.keep_directions && directions.iter().all(|d| d.dtheta == [0.0; 10]) {
            // Newton directions: only δx(T) is needed, and ∂f/∂x depends on E alone.
            for dir in directions.iter_mut() {
                let mut k = [[0.0; 3]; 7];
                for s in 0..7 {
                    let dxs: State = std::array::from_fn(|i| {
                        dir.dx[i] + h * (0..s).map(|j| A[s][j] * k[j][i]).sum::<f64>()
                    });
                    k[s] = self.state_tangent(step.acts[s].elastance, valves, &dxs);
                }
                dir.dx = std::array::from_fn(|i| {
                    dir.dx[i] + h * (0..6).map(|j| B[j] * k[j][i]).sum::<f64>()
                });
            }
            return;
        }
        let lins: [Linearisation; 7] = std::array::from_fn(|s| {
            let xs: State = std::array::from_fn(|i| {
                x0[i] + h * (0..s).map(|j| A[s][j] * step.k[j][i]).sum::<f64>()
            });
            self.linearise_with(t + C[s] * h, step.acts[s], &xs, valves)
        });
        for dir in directions.iter_mut() {
            let mut k = [[0.0; 3]; 7];
            let mut kq = [[0.0; 4]; 7];
            for s in 0..7 {
                let dxs: State = std::array::from_fn(|i| {
                    dir.dx[i] + h * (0..s).map(|j| A[s][j] * k[j][i]).sum::<f64>()
                });
                (k[s], kq[s]) = self.tangent_rhs(&lins[s], &dxs, &dir.dtheta);
            }
            // The seventh stage is the step's end point, so dxs at s = 6 is δx(t + h).
            let dx1: State = std::array::from_fn(|i| {
                dir.dx[i] + h * (0..6).map(|j| A[6][j] * k[j][i]).sum::<f64>()
            });
            if record.keep_directions {
                record
                    .direction_coeffs
                    .push(dense_coeffs(&dir.dx, &dx1, &k, h));
            }
            dir.dx = dx1;
            for (q, i) in dir.dq.iter_mut().zip(0..4) {
                *q += h * (0..7).map(|j| B[j] * kq[j][i]).sum::<f64>();
            }
        }
    }

    /// At the first aortic-valve opening, the derivative of its time along each direction:
    /// the opening is P_lv − P_sa = 0, so δt = −(δP_lv − δP_sa)/(d(P_lv − P_sa)/dt).
    fn record_opening_derivatives(
        &self,
        directions: &[Direction],
        t: f64,
        x: &State,
        valves: Valves,
        record: &mut CycleRecord,
    ) {
        let lin = self.linearise(t, x, valves);
        let rate = self.stage(t, x, valves).dx;
        let g = self.tangent(&lin, &rate, &[0.0; 10], 1.0);
        let g_dot = g.p_lv - g.p_sa;
        record.opening_dt = directions
            .iter()
            .map(|d| {
                let dg = self.tangent(&lin, &d.dx, &d.dtheta, 0.0);
                -(dg.p_lv - dg.p_sa) / g_dot
            })
            .collect();
    }
}

/// One trial step.
struct Step {
    h: f64,
    x1: State,
    err: State,
    k: [State; 7],
    acts: [Act; 7],
    dq: Quadratures,
    k7: Stage,
}

impl Step {
    fn segment(&self, t0: f64, x0: &State, valves: Valves) -> Segment {
        Segment {
            t0,
            h: self.h,
            valves,
            coeffs: dense_coeffs(x0, &self.x1, &self.k, self.h),
        }
    }
}

fn error_norm(err: &State, x0: &State, x1: &State, tol: Tolerances) -> f64 {
    let sum: f64 = (0..3)
        .map(|i| {
            let scale = tol.atol + tol.rtol * x0[i].abs().max(x1[i].abs());
            (err[i] / scale).powi(2)
        })
        .sum();
    (sum / 3.0).sqrt()
}

/// Root of `g` on [a, b] where g(a) and g(b) differ in sign (Illinois variant of
/// regula falsi); returns the end of the bracket on the far side of the root.
fn illinois(g: impl Fn(f64) -> f64, mut a: f64, mut b: f64) -> f64 {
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
        if gc.signum() == gb.signum() {
            b = c;
            gb = gc;
            if side == 1 {
                ga *= 0.5;
            }
            side = 1;
        } else {
            a = c;
            ga = gc;
            if side == -1 {
                gb *= 0.5;
            }
            side = -1;
        }
    }
    b
}
