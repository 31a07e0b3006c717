//! Periodic steady state, sampled waveforms and clinical indices.
//!
//! The thesis integrated ten cycles from a fixed initial state and reported the tenth
//! (paper 1, section 2.2). Ten cycles are not a steady state when R_sys·C_ao is several
//! seconds, so hemotwin solves the periodicity condition x(T) = x(0) directly: Newton's
//! method on the cycle map Φ: x(0) ↦ x(T), with ∂Φ/∂x from the variational equation
//! integrated alongside (see [`super::cycle`]). The closed loop conserves
//! V_sa + V_sv + V_lv = V_tot, so the unknowns are u = (V_sa, V_lv) with
//! V_sv = V_tot − V_sa − V_lv; the open loop has the same two unknowns. Starting from the
//! thesis' initial state, Newton takes three to five cycles; a warm start from a nearby
//! solution (as in finite-difference Jacobians) usually two. When a Newton step fails to
//! reduce the periodicity residual, the iteration falls back to one plain cycle
//! (u ← Φ(u)), which always makes progress towards the attracting cycle.
//! `SteadyState::Cycles(n)` reproduces the thesis exactly: n cycles, report the last.

use super::SolveError;
use super::cycle::{CycleEnd, CycleRecord, Direction, State, System, Tolerances};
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
    /// (MODEL.md, "Outputs and clinical indices").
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
}

/// The sample window fits use: a quarter of the sample spacing.
///
/// P_ao = max(P_sa, P_lv) and the diode flow Q_lvao ≥ 0 have a corner in time at
/// aortic-valve closure. A point sample that the closure crosses as the parameters move
/// is therefore a kinked function of the parameters, and so is any cost that compares
/// it with data: least-squares fits on measured beats stalled on that kink (xtol with
/// first-order optimality ~0.1, or max_nfev zig-zagging across it). The mean over a
/// window is a C¹ function of the parameters (the corner is integrated), so the cost is
/// smooth. A quarter of the spacing changes a sample by at most (w²/24)·|f''|, some
/// 0.06 mmHg at the sharpest corner (the upstroke), far inside any measurement's error.
pub const FIT_SAMPLE_WINDOW: f64 = 0.25;

/// Where each sample averages the continuous cycle: the nodes of sample k are
/// `start[k]..start[k + 1]`, at cycle times `tc` with weights summing to one.
struct SampleNodes {
    tc: Vec<f64>,
    weight: Vec<f64>,
    start: Vec<usize>,
}

impl SampleNodes {
    /// Two-point Gauss–Legendre nodes on each piece of every sample's window, the window
    /// cut at the valve events inside it (so every piece is smooth); one node of weight
    /// one per sample when `width` is 0.
    fn new(times: &[f64], t_offset: f64, period: f64, width: f64, record: &CycleRecord) -> Self {
        let wrap = |t: f64| t.rem_euclid(period);
        let mut nodes = SampleNodes {
            tc: Vec::with_capacity(2 * times.len()),
            weight: Vec::with_capacity(2 * times.len()),
            start: Vec::with_capacity(times.len() + 1),
        };
        let g = 0.5 / 3f64.sqrt();
        let mut cuts = Vec::new();
        for &t in times {
            nodes.start.push(nodes.tc.len());
            let centre = t + t_offset;
            if width <= 0.0 {
                nodes.tc.push(wrap(centre));
                nodes.weight.push(1.0);
                continue;
            }
            let (a, b) = (centre - 0.5 * width, centre + 0.5 * width);
            cuts.clear();
            cuts.push(a);
            for e in &record.events {
                for shift in [-period, 0.0, period] {
                    let te = e.t + shift;
                    if te > a && te < b {
                        cuts.push(te);
                    }
                }
            }
            cuts.push(b);
            cuts.sort_by(f64::total_cmp);
            for piece in cuts.windows(2) {
                let len = piece[1] - piece[0];
                for node in [0.5 - g, 0.5 + g] {
                    nodes.tc.push(wrap(piece[0] + node * len));
                    nodes.weight.push(0.5 * len / width);
                }
            }
        }
        nodes.start.push(nodes.tc.len());
        nodes
    }

    fn of(&self, k: usize) -> impl Iterator<Item = (f64, f64)> + '_ {
        (self.start[k]..self.start[k + 1]).map(|i| (self.tc[i], self.weight[i]))
    }
}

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
}

/// Clinical indices of the reported cycle (MODEL.md, "Outputs and clinical indices").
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

/// Simulate one periodic cycle of `circulation` with parameters `p`.
pub fn simulate(
    circulation: Circulation,
    p: &Params,
    opts: &SimulationOptions,
) -> Result<Simulation, SolveError> {
    let system = System::new(circulation, p)?;
    let mut record = CycleRecord::default();
    let mut directions = Vec::new();
    let (x0, end, convergence) = match opts.steady_state {
        SteadyState::Cycles(n) => {
            if !opts.sensitivities.is_empty() {
                return Err(SolveError::Unsupported(
                    "sensitivities need the periodic steady state, not a fixed cycle count".into(),
                ));
            }
            let n = n.max(1);
            let mut x = initial_state(circulation, p);
            let mut last = None;
            for _ in 0..n {
                let end = system.integrate_cycle(x, opts.tolerances, &mut [], &mut record)?;
                last = Some((x, end));
                x = end.x;
            }
            let (x0, end) = last.expect("at least one cycle");
            let convergence = Convergence {
                method: SteadyMethod::Cycles,
                cycles: n,
                residual: residual(circulation, &x0, &end.x),
                steps: end.steps,
            };
            (x0, end, convergence)
        }
        SteadyState::Periodic { tol, max_cycles } => periodic(
            &system,
            p,
            tol,
            max_cycles,
            opts,
            &mut directions,
            &mut record,
        )?,
    };
    let (mut sim, extremes, nodes) = sample(&system, &record, x0, &end, convergence, opts)?;
    if !directions.is_empty() {
        sim.sensitivities = Some(differentiate(
            &system,
            &record,
            &directions,
            &sim,
            &extremes,
            &nodes,
            opts,
        ));
    }
    Ok(sim)
}

/// Combine the directions of the sensitivity cycle into total derivatives.
///
/// The periodic unknowns u* = (V_sa, V_lv) satisfy F(u*, θ) = P·x(T; u*, θ) − u* = 0, so
/// du*/dθ = −(P·∂x(T)/∂u − I)⁻¹·P·∂x(T)/∂θ; every derivative along a parameter
/// direction then gets du*/dθ times the derivatives along the two u directions.
fn differentiate(
    system: &System,
    record: &CycleRecord,
    dirs: &[Direction],
    sim: &Simulation,
    extremes: &Extremes,
    nodes: &SampleNodes,
    opts: &SimulationOptions,
) -> Sensitivities {
    let period = system.period();
    let (u0, u1) = (&dirs[0].dx, &dirs[1].dx);
    let j = [[u0[0] - 1.0, u1[0]], [u0[2], u1[2] - 1.0]];
    let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
    let coefficients: Vec<[f64; 2]> = dirs[2..]
        .iter()
        .map(|d| {
            let rhs = [-d.dx[0], -d.dx[2]];
            [
                (j[1][1] * rhs[0] - j[0][1] * rhs[1]) / det,
                (-j[1][0] * rhs[0] + j[0][0] * rhs[1]) / det,
            ]
        })
        .collect();
    let aligned = opts.alignment == Alignment::ValveOpening;
    let opening = |d: usize| {
        if aligned {
            record.opening_dt.get(d).copied().unwrap_or(0.0)
        } else {
            0.0
        }
    };
    // Per point, per direction: (P_ao, Q_ao, P_sv, V_lv, P_sa) derivatives at cycle time
    // `tc`, the point moving with the valve opening when `shifted`, times `weight`, added
    // to `out[0..nd]`.
    let nd = dirs.len();
    let point = |tc: f64, shifted: bool, weight: f64, out: &mut [[f64; 5]]| {
        let i = record.segment_index(tc);
        let seg = &record.segments[i];
        let x = seg.state_at(tc);
        let lin = system.linearise(tc, &x, seg.valves);
        let rate = system.rate(tc, &x, seg.valves);
        for (d, dir) in dirs.iter().enumerate() {
            let dt = if shifted { opening(d) } else { 0.0 };
            let dx_dir = record.direction_at(i, d, tc);
            let dx: State = std::array::from_fn(|c| dx_dir[c] + rate[c] * dt);
            let ht = system.tangent(&lin, &dx, &dir.dtheta, dt);
            let p_ao = if seg.valves.aortic { ht.p_lv } else { ht.p_sa };
            let q_ao = if lin.hemo.q_ao > 0.0 { ht.q_ao } else { 0.0 };
            for (o, v) in out[d].iter_mut().zip([p_ao, q_ao, ht.p_sv, dx[2], ht.p_sa]) {
                *o += weight * v;
            }
        }
    };
    let n = sim.t.len();
    let mut raw = vec![[0.0; 5]; (n + 3) * nd];
    for k in 0..n {
        for (tc, weight) in nodes.of(k) {
            point(tc, true, weight, &mut raw[k * nd..(k + 1) * nd]);
        }
    }
    // The extremes, after the samples: P_sys, Q_max (fixed times, by the envelope
    // theorem), and P_dia = P_sa at the moving valve opening.
    point(extremes.t_p_sys, false, 1.0, &mut raw[n * nd..(n + 1) * nd]);
    point(
        extremes.t_q_max,
        false,
        1.0,
        &mut raw[(n + 1) * nd..(n + 2) * nd],
    );
    point(
        extremes.t_opening,
        true,
        1.0,
        &mut raw[(n + 2) * nd..(n + 3) * nd],
    );
    let total = |d: usize, c: &[f64; 2], value: &dyn Fn(usize) -> f64| {
        value(d) + c[0] * value(0) + c[1] * value(1)
    };
    let mut s = Sensitivities {
        params: opts.sensitivities.clone(),
        p_ao: Vec::new(),
        q_ao: Vec::new(),
        p_sv: Vec::new(),
        v_lv: Vec::new(),
        sv: Vec::new(),
        p_sys: Vec::new(),
        p_dia: Vec::new(),
        q_max: Vec::new(),
        map: Vec::new(),
        mvp: Vec::new(),
        t_offset: Vec::new(),
    };
    for (j, c) in coefficients.iter().enumerate() {
        let d = j + 2;
        let series = |q: usize| -> Vec<f64> {
            (0..n)
                .map(|k| total(d, c, &|e| raw[k * nd + e][q]))
                .collect()
        };
        s.p_ao.push(series(0));
        s.q_ao.push(series(1));
        s.p_sv.push(series(2));
        s.v_lv.push(series(3));
        s.sv.push(total(d, c, &|e| dirs[e].dq[0]));
        s.p_sys.push(total(d, c, &|e| raw[n * nd + e][0]));
        s.q_max.push(total(d, c, &|e| raw[(n + 1) * nd + e][1]));
        s.p_dia.push(total(d, c, &|e| raw[(n + 2) * nd + e][4]));
        s.map.push(total(d, c, &|e| dirs[e].dq[1]) / period);
        s.mvp.push(total(d, c, &|e| dirs[e].dq[2]) / period);
        s.t_offset.push(total(d, c, &opening));
    }
    s
}

/// The periodic cycle, and with sensitivities requested, the cycle differentiated along
/// the start directions and every requested parameter.
fn periodic(
    system: &System,
    p: &Params,
    tol: f64,
    max_cycles: usize,
    opts: &SimulationOptions,
    directions: &mut Vec<Direction>,
    record: &mut CycleRecord,
) -> Result<(State, CycleEnd, Convergence), SolveError> {
    let circulation = system.circulation();
    if let Some(bad) = opts
        .sensitivities
        .iter()
        .find(|n| **n == ParamName::Period || !circulation.uses(**n))
    {
        return Err(SolveError::Unsupported(format!(
            "no exact derivative with respect to `{bad}` for the {circulation} loop"
        )));
    }
    let start = match opts.warm_start {
        Some(w) => rescale_warm_start(circulation, p, w),
        None => initial_state(circulation, p),
    };
    let differentiate = !opts.sensitivities.is_empty();
    let all_directions = || {
        let mut d = system.start_directions().to_vec();
        d.extend(
            opts.sensitivities
                .iter()
                .map(|&n| system.parameter_direction(n)),
        );
        d
    };
    if differentiate && opts.start_is_periodic {
        // The differentiated cycle doubles as the check that the start is periodic.
        *directions = all_directions();
        record.keep_directions = true;
        let end = system.integrate_cycle(start, opts.tolerances, directions, record)?;
        let r = residual(circulation, &start, &end.x);
        if r <= tol {
            let convergence = Convergence {
                method: SteadyMethod::Newton,
                cycles: 1,
                residual: r,
                steps: end.steps,
            };
            return Ok((start, end, convergence));
        }
        record.keep_directions = false;
    }
    let (x0, mut end, convergence) =
        newton(system, p, start, tol, max_cycles, opts.tolerances, record)?;
    if differentiate {
        *directions = all_directions();
        record.keep_directions = true;
        end = system.integrate_cycle(x0, opts.tolerances, directions, record)?;
    }
    Ok((x0, end, convergence))
}

fn rescale_warm_start(circulation: Circulation, p: &Params, w: State) -> State {
    match circulation {
        Circulation::Closed => [w[0], p.v_tot.unwrap_or(f64::NAN) - w[0] - w[2], w[2]],
        Circulation::Open => [w[0], 0.0, w[2]],
    }
}

fn residual(circulation: Circulation, x0: &State, x1: &State) -> f64 {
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

fn newton(
    system: &System,
    p: &Params,
    start: State,
    tol: f64,
    max_cycles: usize,
    tolerances: Tolerances,
    record: &mut CycleRecord,
) -> Result<(State, CycleEnd, Convergence), SolveError> {
    let circulation = system.circulation();
    let mut x = start;
    let mut best: Option<(State, CycleEnd, [Direction; 2])> = None;
    let mut best_residual = f64::INFINITY;
    let mut best_ever = f64::INFINITY;
    for cycle in 1..=max_cycles {
        let mut dirs = system.start_directions();
        let end = system.integrate_cycle(x, tolerances, &mut dirs, record)?;
        let r = residual(circulation, &x, &end.x);
        if r <= tol {
            let convergence = Convergence {
                method: SteadyMethod::Newton,
                cycles: cycle,
                residual: r,
                steps: end.steps,
            };
            return Ok((x, end, convergence));
        }
        let improved = r < best_residual;
        best_ever = best_ever.min(r);
        if improved {
            best_residual = r;
            best = Some((x, end, dirs));
        }
        // Newton from the best iterate so far; a Newton step that did not help is
        // followed by one plain cycle from the best iterate's end state.
        let (bx, bend, m) = best.as_ref().expect("set on the first cycle");
        let next = if improved {
            newton_step(bx, bend, m).map(|u| state_from(circulation, p, u))
        } else {
            None
        };
        x = next.unwrap_or(bend.x);
        if !improved {
            // Make the fallback the new reference so a further failure keeps cycling.
            best_residual = f64::INFINITY;
        }
    }
    Err(SolveError::NotPeriodic {
        residual: best_ever,
        cycles: max_cycles,
    })
}

fn sample(
    system: &System,
    record: &CycleRecord,
    x0: State,
    end: &CycleEnd,
    convergence: Convergence,
    opts: &SimulationOptions,
) -> Result<(Simulation, Extremes, SampleNodes), SolveError> {
    let period = system.period();
    let opening = record.events.iter().find(|e| e.aortic && e.opened);
    let closing = record.events.iter().find(|e| e.aortic && !e.opened);
    let (edv, esv) = match (opening, closing) {
        (Some(o), Some(c)) => (o.x[2], c.x[2]),
        _ => return Err(SolveError::NoEjection),
    };
    let t_offset = match opts.alignment {
        Alignment::CycleStart => 0.0,
        Alignment::ValveOpening => opening.map(|o| o.t).unwrap_or(0.0),
    };
    let times: Vec<f64> = match &opts.sampling {
        Sampling::Uniform(n) => {
            if *n < 2 {
                return Err(SolveError::InvalidSampling {
                    reason: format!("at least 2 samples are needed, got {n}"),
                });
            }
            (0..*n).map(|k| k as f64 * period / *n as f64).collect()
        }
        Sampling::Times(ts) => {
            if let Some(bad) = ts
                .iter()
                .find(|t| !(t.is_finite() && **t >= 0.0 && **t < period))
            {
                return Err(SolveError::InvalidSampling {
                    reason: format!("sample time {bad} s is outside [0, {period}) s"),
                });
            }
            ts.clone()
        }
    };
    let n = times.len();
    let mut sim = Simulation {
        circulation: system.circulation(),
        t: times,
        t_offset,
        p_ao: Vec::with_capacity(n),
        q_ao: Vec::with_capacity(n),
        p_lv: Vec::with_capacity(n),
        v_lv: Vec::with_capacity(n),
        p_sa: Vec::with_capacity(n),
        p_sv: Vec::with_capacity(n),
        indices: Indices {
            p_sys: 0.0,
            p_dia: 0.0,
            pp: 0.0,
            map: end.quadratures[1] / period,
            sv: end.quadratures[0],
            sv_volume: 0.0,
            q_max: 0.0,
            co: end.quadratures[0] / period,
            mvp: end.quadratures[2] / period,
            stroke_work: -end.quadratures[3],
            edv,
            esv,
        },
        convergence,
        initial_state: x0,
        sensitivities: None,
    };
    let width = opts.sample_window * period / n as f64;
    let nodes = SampleNodes::new(&sim.t, t_offset, period, width, record);
    for k in 0..n {
        let mut mean = [0.0; 6];
        for (tc, weight) in nodes.of(k) {
            let seg = record.segment_at(tc);
            let x = seg.state_at(tc);
            let h = system.hemodynamics(tc, &x, seg.valves);
            for (m, v) in
                mean.iter_mut()
                    .zip([h.p_ao(), h.q_ao.max(0.0), h.p_lv, x[2], h.p_sa, h.p_sv])
            {
                *m += weight * v;
            }
        }
        sim.p_ao.push(mean[0]);
        sim.q_ao.push(mean[1]);
        sim.p_lv.push(mean[2]);
        sim.v_lv.push(mean[3]);
        sim.p_sa.push(mean[4]);
        sim.p_sv.push(mean[5]);
    }
    let (opening, closing) = (opening.expect("checked"), closing.expect("checked"));
    let extremes = ejection_extremes(system, record, opening.t, closing.t, &sim);
    let ix = &mut sim.indices;
    ix.p_sys = extremes.p_sys;
    ix.p_dia = system
        .hemodynamics(opening.t, &opening.x, record.segment_at(opening.t).valves)
        .p_sa;
    ix.pp = ix.p_sys - ix.p_dia;
    ix.q_max = extremes.q_max;
    ix.sv_volume = edv - esv;
    Ok((sim, extremes, nodes))
}

/// Where the continuous cycle has its systolic pressure and peak flow.
///
/// The indices are taken from the continuous solution rather than from the samples:
/// the largest of N samples switches from one sample to the next as parameters move,
/// which puts kinks into any cost that compares P_sys or Q_max, and a least-squares fit
/// stalls on such a kink. The maximum of the continuous P_ao (or Q_lvao) is a smooth
/// function of the parameters wherever it is a single interior maximum, as it is in the
/// ejection of this model (P_lv rises and falls once).
#[derive(Clone, Copy, Debug)]
struct Extremes {
    /// Cycle time of the aortic-valve opening, s.
    t_opening: f64,
    /// Cycle time of the maximum of P_ao, s.
    t_p_sys: f64,
    /// Maximum of P_ao, mmHg.
    p_sys: f64,
    /// Cycle time of the maximum of Q_lvao, s.
    t_q_max: f64,
    /// Maximum of Q_lvao, mL/s.
    q_max: f64,
}

/// The maxima of P_ao and Q_lvao over the ejection from `t_open` to `t_close` (cycle
/// times): the best sample inside the ejection is refined by golden-section search
/// between its neighbouring samples (or the ejection's ends) on the continuous extension.
fn ejection_extremes(
    system: &System,
    record: &CycleRecord,
    t_open: f64,
    t_close: f64,
    sim: &Simulation,
) -> Extremes {
    let period = system.period();
    let wrap = |t: f64| if t >= period { t - period } else { t };
    let duration = if t_close > t_open {
        t_close - t_open
    } else {
        t_close + period - t_open
    };
    let at = |s: f64| {
        let tc = wrap(t_open + s);
        let seg = record.segment_at(tc);
        system.hemodynamics(tc, &seg.state_at(tc), seg.valves)
    };
    // Sample times as offsets into the ejection, with its two ends.
    let mut grid: Vec<f64> = sim
        .t
        .iter()
        .map(|&t| {
            let s = t + sim.t_offset - t_open;
            s.rem_euclid(period)
        })
        .filter(|&s| s > 0.0 && s < duration)
        .collect();
    grid.sort_by(f64::total_cmp);
    grid.insert(0, 0.0);
    grid.push(duration);
    let p = golden_max(&|s| at(s).p_ao(), &grid);
    let q = golden_max(&|s| at(s).q_ao, &grid);
    Extremes {
        t_opening: t_open,
        t_p_sys: wrap(t_open + p.0),
        p_sys: p.1,
        t_q_max: wrap(t_open + q.0),
        q_max: q.1,
    }
}

/// Maximiser and maximum of a unimodal `f` on [grid₀, grid_last]: the best grid point,
/// then golden-section search between its neighbours down to 1e-7 of the bracket
/// (about 10 ns for a bracket of one sample spacing; an error δt in the time moves the
/// value only by ½f''δt², some 1e-13 mmHg).
fn golden_max(f: &dyn Fn(f64) -> f64, grid: &[f64]) -> (f64, f64) {
    let values: Vec<f64> = grid.iter().map(|&s| f(s)).collect();
    let best = (0..grid.len())
        .max_by(|&a, &b| values[a].total_cmp(&values[b]))
        .expect("a grid with its two ends");
    let (mut a, mut b) = (
        grid[best.saturating_sub(1)],
        grid[(best + 1).min(grid.len() - 1)],
    );
    let tol = 1e-7 * (b - a).max(f64::MIN_POSITIVE);
    const INV_PHI: f64 = 0.618_033_988_749_894_9;
    let mut c = b - INV_PHI * (b - a);
    let mut d = a + INV_PHI * (b - a);
    let (mut fc, mut fd) = (f(c), f(d));
    while b - a > tol {
        if fc >= fd {
            b = d;
            d = c;
            fd = fc;
            c = b - INV_PHI * (b - a);
            fc = f(c);
        } else {
            a = c;
            c = d;
            fc = fd;
            d = a + INV_PHI * (b - a);
            fd = f(d);
        }
    }
    let (s, v) = if fc >= fd { (c, fc) } else { (d, fd) };
    if v >= values[best] {
        (s, v)
    } else {
        (grid[best], values[best])
    }
}
