//! Periodic steady state, sampled waveforms and clinical indices.
//!
//! The thesis integrated ten cycles from a fixed initial state and reported the tenth
//! (paper 1, section 2.2). Ten cycles are not a steady state when R_sys·C_ao is several
//! seconds, so hemotwin solves the periodicity condition x(T) = x(0) directly: Newton's
//! method on the cycle map Φ: x(0) ↦ x(T), with ∂Φ/∂x from the variational equation
//! integrated alongside (see [`super::cycle`]). The closed loop conserves
//! V_sa + V_sv + V_lv = V_tot, so the unknowns are u = (V_sa, V_lv) with
//! V_sv = V_tot − V_sa − V_lv; the open loop has the same two unknowns. From the thesis'
//! initial state (with the veins given a fifth of V_tot where it leaves them less,
//! `steady::cold_start`), two Newton cycles at loose tolerances come first (`steady::presolve`),
//! then usually two at the working tolerances; a warm start from a nearby solution (as
//! in finite-difference Jacobians) usually takes two tight ones. With derivatives, a fit
//! may end the iteration on the differentiated cycle's Newton step applied to first
//! order (`SimulationOptions::linearise_below`). When a Newton step fails to
//! reduce the periodicity residual, the iteration falls back to one plain cycle
//! (u ← Φ(u)), which always makes progress towards the attracting cycle.
//! `SteadyState::Cycles(n)` reproduces the thesis exactly: n cycles, report the last.
//!
//! The pieces: [`steady`] finds the periodic start state (Newton on the cycle map),
//! [`outputs`] samples the cycle and computes the clinical indices, [`derivatives`]
//! combines the differentiated cycle into the exact sensitivities fits use.

mod derivatives;
mod outputs;
mod steady;

pub use steady::initial_state;

use derivatives::{DifferentiatedCycle, differentiate};
use outputs::sample;
use steady::{ReportedCycle, periodic, residual};

use super::SolveError;
use super::cycle::{CycleRecord, State, System, Tolerances};
use super::params::ParamName;
use super::params::{Circulation, Params};
use serde::{Deserialize, Serialize};

/// How the reported cycle is obtained.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SteadyState {
    /// Solve x(T) = x(0) by Newton's method until the periodicity residual is at most
    /// `tol`, within `max_cycles` integrated cycles.
    Periodic {
        /// Largest accepted relative change of the state over the reported cycle.
        tol: f64,
        /// Most cycles integrated before giving up.
        max_cycles: usize,
    },
    /// Integrate this many cycles from the initial state and report the last (thesis).
    Cycles(usize),
}

impl Default for SteadyState {
    fn default() -> Self {
        SteadyState::Periodic {
            tol: 1e-9,
            max_cycles: 60,
        }
    }
}

/// Where the sampled cycle starts.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Alignment {
    /// At the start of the elastance cycle (t = 0, end diastole of the activation).
    #[default]
    CycleStart,
    /// At aortic-valve opening, as measured waveforms aligned to the systolic upstroke
    /// (docs/model.md, "What is compared with data").
    ValveOpening,
}

/// Where the waveforms are sampled, as times since the alignment origin.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Sampling {
    /// N uniform points t_k = k·T/N, k = 0…N−1.
    Uniform(usize),
    /// Given times, each in [0, T).
    Times(Vec<f64>),
}

impl Default for Sampling {
    fn default() -> Self {
        Sampling::Uniform(100)
    }
}

/// Everything that controls one simulation besides the parameters.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SimulationOptions {
    /// Sample times.
    pub sampling: Sampling,
    /// Origin of the sample times.
    pub alignment: Alignment,
    /// Steady-state method.
    pub steady_state: SteadyState,
    /// Integrator tolerances.
    pub tolerances: Tolerances,
    /// A periodic state of a nearby parameter set to start Newton from (only for
    /// `SteadyState::Periodic`); the closed loop rescales it to this V_tot.
    pub warm_start: Option<State>,
    /// Parameters to differentiate the sampled cycle by (exact derivatives of the
    /// periodic steady state; not for the period, not with `SteadyState::Cycles`).
    pub sensitivities: Vec<ParamName>,
    /// The warm start is the periodic state of exactly these parameters (from an
    /// earlier simulation): with sensitivities, the differentiated cycle then also
    /// serves as the periodicity check, saving a cycle. Checked, not trusted.
    pub start_is_periodic: bool,
    /// Each sample is the mean of the continuous cycle over a window of this fraction of
    /// the mean sample spacing T/N, centred on the sample time; 0 (the default) samples
    /// the cycle at the points themselves. See [`FIT_SAMPLE_WINDOW`].
    pub sample_window: f64,
    /// With sensitivities: a differentiated Newton cycle whose periodicity residual r is
    /// above the steady state's `tol` but at most this ends the iteration without a
    /// further cycle. Its Newton step Δu is applied to first order instead: every
    /// output moves by Δu times its derivatives along the two start directions, which
    /// the differentiated cycle carries anyway. Against the converged cycle the values
    /// are then off by ≲ 2e-5·r of their scale, but for the sample whose window holds
    /// the cycle start (~2e-2·r: its quadrature nodes are cut at the mitral closure,
    /// and that cut moves with Δu, a term the exact derivatives do not carry either),
    /// and the derivatives by O(r), being those of the integrated cycle
    /// (tests/model_sensitivities.rs). With it, the Newton cycles not expected to
    /// converge are integrated at looser tolerances, for their Newton step only (see
    /// [`FIT_LINEARISE_BELOW`]). 0 (the default) never; fits use [`FIT_LINEARISE_BELOW`].
    pub linearise_below: f64,
}

/// The linearised finish fits allow ([`SimulationOptions::linearise_below`]).
///
/// The periodicity condition is solved to 1e-9 by default. A fit's trial point starts
/// from the last point's periodic state moved to first order, typically 1e-4…1e-2 away;
/// one Newton cycle takes that to 1e-9…1e-5, where a further cycle would mostly confirm
/// what its Newton step predicts. Below 1e-5 the values are off by at most ~2e-7 of
/// their scale (one sample) and ≲ 2e-10 elsewhere, and the Jacobian by ≲ 1e-5 relative;
/// in fits it saves tight cycles without moving the estimates beyond their spread
/// between starts (measured: `docs/performance.md`, "Linearised finish").
///
/// With a linearised finish allowed, the Newton cycles before the differentiated one
/// run at looser tolerances (`steady::APPROACH_TOLERANCES`, 1e-6): their steps land
/// well within ρ, so the differentiated cycle nearly always ends the iteration on its
/// linearised step (`docs/performance.md`, "Tolerances").
pub const FIT_LINEARISE_BELOW: f64 = 1e-5;

/// The sample window fits use: the whole sample spacing (each model sample is the mean
/// of the cycle over the bin around its time).
///
/// P_ao = max(P_sa, P_lv) and the diode flow Q_lvao ≥ 0 have corners in time at the
/// valve events. A point sample that an event crosses as the parameters move is a
/// kinked function of the parameters, and so is any cost that compares it with data; the
/// mean over a window is C¹ (the corner is integrated), but its curvature still changes
/// as the event crosses the window's ends. Over the whole spacing those changes fall
/// far outside t_peak's interval, so the likelihood stays quadratic over it, at the
/// price of a small bias (coverage and bias measured: `docs/likelihood.md`, "Coverage,
/// measured").
pub const FIT_SAMPLE_WINDOW: f64 = 1.0;

/// Derivatives of a sampled periodic cycle with respect to parameters, including how the
/// periodic state and the aortic-valve opening move with them. Rows follow `params`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Sensitivities {
    /// The parameters, one row each below.
    pub params: Vec<ParamName>,
    /// dP_ao(t_k)/dθ, mmHg per unit of θ.
    pub p_ao: Vec<Vec<f64>>,
    /// dQ_ao(t_k)/dθ.
    pub q_ao: Vec<Vec<f64>>,
    /// dP_sv(t_k)/dθ.
    pub p_sv: Vec<Vec<f64>>,
    /// dV_lv(t_k)/dθ.
    pub v_lv: Vec<Vec<f64>>,
    /// d(SV as the flow integral)/dθ, which is also d(EDV − ESV)/dθ: the two stroke
    /// volumes are the same quantity of the continuous cycle.
    pub sv: Vec<f64>,
    /// dP_sys/dθ: ∂P_ao/∂θ at the time of the maximum (where ∂P_ao/∂t = 0, so the
    /// maximum moving in time adds nothing).
    pub p_sys: Vec<f64>,
    /// dP_dia/dθ, including the move of the valve opening.
    pub p_dia: Vec<f64>,
    /// dQ_max/dθ, as for P_sys.
    pub q_max: Vec<f64>,
    /// dMAP/dθ.
    pub map: Vec<f64>,
    /// dMVP/dθ.
    pub mvp: Vec<f64>,
    /// d(t_offset)/dθ (0 unless aligned to valve opening).
    pub t_offset: Vec<f64>,
    /// d(V_sa(0), V_lv(0))/dθ of the periodic start state, mL per unit of θ: with it a
    /// nearby parameter set's periodic state is predicted to first order.
    #[serde(default)]
    pub start: Vec<[f64; 2]>,
}

/// The method that produced the reported cycle.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SteadyMethod {
    /// Newton's method on the cycle map.
    Newton,
    /// A fixed number of cycles from the initial state.
    Cycles,
}

/// How the reported cycle was reached.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Convergence {
    /// Method used.
    pub method: SteadyMethod,
    /// Cycles integrated in all.
    pub cycles: usize,
    /// Largest relative change of a state over the reported cycle,
    /// max_i |x_i(T) − x_i(0)| / max(|x_i(0)|, 1 mL).
    pub residual: f64,
    /// Accepted integrator steps in the reported cycle.
    pub steps: usize,
    /// The reported cycle is the last integrated one (whose periodicity residual is
    /// `residual`) moved by its Newton step to first order: every output, the start
    /// state and the indices along the two start directions
    /// ([`SimulationOptions::linearise_below`]).
    #[serde(default)]
    pub linearised: bool,
}

/// Clinical indices of the reported cycle (docs/model.md, "What is compared with data").
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Indices {
    /// Systolic pressure, the maximum of the continuous P_ao over the ejection, mmHg.
    pub p_sys: f64,
    /// Diastolic pressure, P_ao at aortic-valve opening (end diastole, the minimum of the
    /// cycle: P_sa falls while the valve is closed and P_ao = P_lv rises once it opens),
    /// mmHg.
    pub p_dia: f64,
    /// Pulse pressure P_sys − P_dia, mmHg.
    pub pp: f64,
    /// Mean arterial pressure, (1/T)∫P_ao dt over the cycle, mmHg.
    pub map: f64,
    /// Stroke volume as the integral of Q_lvao over the cycle (paper 1), mL.
    pub sv: f64,
    /// Stroke volume as the LV volume swing max V_lv − min V_lv = EDV − ESV (paper 2),
    /// mL.
    pub sv_volume: f64,
    /// Peak aortic flow, the maximum of the continuous Q_lvao over the ejection, mL/s.
    pub q_max: f64,
    /// Cardiac output SV/T, mL/s.
    pub co: f64,
    /// Mean venous pressure (1/T)∫P_sv dt, mmHg (6 in the open loop).
    pub mvp: f64,
    /// Stroke work, the area of the pressure–volume loop −∮P_lv dV_lv, mmHg·mL.
    pub stroke_work: f64,
    /// End-diastolic volume, V_lv at aortic-valve opening, mL.
    pub edv: f64,
    /// End-systolic volume, V_lv at aortic-valve closure, mL.
    pub esv: f64,
}

/// One simulated cycle at its sample times.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Simulation {
    /// Model that produced it.
    pub circulation: Circulation,
    /// Sample times since the alignment origin, s.
    pub t: Vec<f64>,
    /// Time of the alignment origin after the cycle start, s (0 for `CycleStart`).
    pub t_offset: f64,
    /// Aortic pressure P_ao = max(P_sa, P_lv), mmHg.
    pub p_ao: Vec<f64>,
    /// Aortic flow Q_lvao, mL/s.
    pub q_ao: Vec<f64>,
    /// LV pressure, mmHg.
    pub p_lv: Vec<f64>,
    /// LV stressed volume, mL.
    pub v_lv: Vec<f64>,
    /// Arterial pressure, mmHg.
    pub p_sa: Vec<f64>,
    /// Venous pressure, mmHg.
    pub p_sv: Vec<f64>,
    /// Clinical indices.
    pub indices: Indices,
    /// How the cycle was reached.
    pub convergence: Convergence,
    /// The state [V_sa, V_sv, V_lv] at the cycle start (a warm start for neighbours).
    pub initial_state: State,
    /// Parameter derivatives, when requested.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sensitivities: Option<Sensitivities>,
}

/// Simulate one periodic cycle of `circulation` with parameters `p`.
pub fn simulate(
    circulation: Circulation,
    p: &Params,
    opts: &SimulationOptions,
) -> Result<Simulation, SolveError> {
    let system = System::new(circulation, p)?;
    let mut record = RECORD.take();
    let result = simulate_with(&system, p, opts, &mut record);
    RECORD.set(record);
    result
}

thread_local! {
    /// The cycle record of this thread's last simulation, handed to the next: its
    /// buffers (a differentiated cycle keeps ~70 kB of continuous extensions) are then
    /// allocated once per thread instead of grown from empty in every simulation. Taken
    /// out while in use, so a nested call would simply start a new one.
    static RECORD: std::cell::Cell<CycleRecord> = std::cell::Cell::new(CycleRecord::default());
}

/// [`simulate`] with the record its cycles are integrated into.
fn simulate_with(
    system: &System,
    p: &Params,
    opts: &SimulationOptions,
    record: &mut CycleRecord,
) -> Result<Simulation, SolveError> {
    let circulation = system.circulation();
    // Only the buffers carry over from the last simulation.
    record.keep_directions = false;
    let mut directions = Vec::new();
    let reported = match opts.steady_state {
        SteadyState::Cycles(n) => {
            if !opts.sensitivities.is_empty() {
                return Err(SolveError::Unsupported(
                    "sensitivities need the periodic steady state, not a fixed cycle count".into(),
                ));
            }
            let n = n.max(1);
            let mut x = initial_state(circulation, p);
            let mut last = None;
            for cycle in 1..=n {
                // Only the last cycle is reported.
                let end = if cycle < n {
                    system.integrate_cycle_end(x, opts.tolerances, &mut [], record)?
                } else {
                    system.integrate_cycle(x, opts.tolerances, &mut [], record)?
                };
                last = Some((x, end));
                x = end.x;
            }
            let (x0, end) = last.expect("at least one cycle");
            let convergence = Convergence {
                method: SteadyMethod::Cycles,
                cycles: n,
                residual: residual(circulation, &x0, &end.x),
                steps: end.steps,
                linearised: false,
            };
            ReportedCycle {
                x0,
                end,
                convergence,
                step: None,
            }
        }
        SteadyState::Periodic { tol, max_cycles } => {
            periodic(system, p, tol, max_cycles, opts, &mut directions, record)?
        }
    };
    let ReportedCycle {
        x0,
        end,
        convergence,
        step,
    } = reported;
    let (mut sim, extremes, nodes) = sample(system, record, x0, &end, convergence, opts)?;
    if !directions.is_empty() {
        let cycle = DifferentiatedCycle {
            record,
            dirs: &directions,
            extremes: &extremes,
            nodes: &nodes,
        };
        differentiate(system, &cycle, &mut sim, step, opts);
    }
    Ok(sim)
}
