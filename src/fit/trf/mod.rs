//! Bounded nonlinear least squares by the Trust Region Reflective method.
//!
//! Minimises ½‖f(x)‖² subject to lb ≤ x ≤ ub (Branch, Coleman & Li, "A subspace,
//! interior, and conjugate gradient method for large-scale bound-constrained minimization
//! problems", SIAM J. Sci. Comput. 21, 1999), behaving as SciPy's
//! `least_squares(method='trf', tr_solver='exact')`, which the thesis used (paper 1,
//! appendix B; paper 2, section 2.4). The behaviour reproduced is written down in
//! docs/trf.md; in short:
//!
//! * Coleman–Li scaling v(x, g) turns the bounds into a scaled trust region; the
//!   first-order optimality is ‖g ⊙ v‖∞.
//! * Each iteration solves min ½‖J_h s‖² + ½ sᵀ diag(g ⊙ dv ⊙ scale) s + g_hᵀ s, ‖s‖ ≤ Δ,
//!   by one SVD of the augmented Jacobian and Moré's iteration for the
//!   Levenberg–Marquardt parameter.
//! * A step that leaves the box is replaced by the best of three candidates: the step cut
//!   back to θ of its distance to the bound, the step reflected off that bound, and the
//!   scaled Cauchy step.
//! * ftol / xtol / gtol termination, `max_nfev` counting residual calls of the algorithm
//!   (finite-difference calls are not counted), 2-point finite differences.

mod bounds;
mod finite_difference;
mod steps;
mod subproblem;

pub use finite_difference::{
    FiniteDifference, StepRule, finite_difference_step, two_point_jacobian,
};

use bounds::*;
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};
use steps::*;
use subproblem::*;

/// A residual function f: ℝⁿ → ℝᵐ, optionally with its Jacobian.
pub trait LeastSquaresProblem {
    /// Residuals at `x`; `None` when the model cannot be evaluated there (treated like a
    /// non-finite residual: the trust region shrinks).
    fn residuals(&self, x: &DVector<f64>) -> Option<DVector<f64>>;

    /// Jacobian ∂f/∂x at `x` with f = `f`. The default is SciPy's 2-point finite
    /// differences with the given step rule; a problem with exact derivatives overrides it.
    fn jacobian(
        &self,
        x: &DVector<f64>,
        f: &DVector<f64>,
        bounds: (&DVector<f64>, &DVector<f64>),
        step: FiniteDifference,
    ) -> Option<DMatrix<f64>> {
        two_point_jacobian(|x| self.residuals(x), x, f, bounds, step)
    }
}

/// Variable scaling.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum XScale {
    /// Fixed characteristic scales, one per variable (SciPy's default: all 1).
    Fixed(Vec<f64>),
    /// Inverse column norms of the Jacobian, never decreasing over the iterations.
    Jac,
}

/// Settings of one solve. Defaults are SciPy's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrfOptions {
    /// Stop when the actual cost reduction is below ftol·cost (with ratio > 0.25).
    pub ftol: f64,
    /// Stop when ‖step‖ < xtol·(xtol + ‖x‖).
    pub xtol: f64,
    /// Stop when ‖g ⊙ v‖∞ < gtol.
    pub gtol: f64,
    /// Residual evaluations allowed (finite-difference ones not counted); `None` = 100·n.
    pub max_nfev: Option<usize>,
    /// Variable scaling; `None` = 1 for every variable.
    pub x_scale: Option<XScale>,
    /// Finite-difference settings for problems without an exact Jacobian.
    pub finite_difference: FiniteDifference,
}

impl Default for TrfOptions {
    fn default() -> Self {
        TrfOptions {
            ftol: 1e-8,
            xtol: 1e-8,
            gtol: 1e-8,
            max_nfev: None,
            x_scale: None,
            finite_difference: FiniteDifference::default(),
        }
    }
}

/// Why the solver stopped (SciPy's `status`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Termination {
    /// 0: the evaluation budget `max_nfev` was used up.
    MaxNfev,
    /// 1: first-order optimality below gtol.
    Gtol,
    /// 2: relative cost reduction below ftol.
    Ftol,
    /// 3: relative step below xtol.
    Xtol,
    /// 4: both ftol and xtol.
    FtolXtol,
}

impl Termination {
    /// SciPy's numeric status.
    pub fn status(self) -> i32 {
        match self {
            Termination::MaxNfev => 0,
            Termination::Gtol => 1,
            Termination::Ftol => 2,
            Termination::Xtol => 3,
            Termination::FtolXtol => 4,
        }
    }

    /// Whether the solver converged (any reason but the evaluation budget).
    pub fn converged(self) -> bool {
        self != Termination::MaxNfev
    }
}

/// Outcome of one solve.
#[derive(Clone, Debug, PartialEq)]
pub struct TrfResult {
    /// The solution x.
    pub x: DVector<f64>,
    /// ½‖f(x)‖².
    pub cost: f64,
    /// Residuals at x.
    pub residuals: DVector<f64>,
    /// Jacobian at x.
    pub jacobian: DMatrix<f64>,
    /// Gradient Jᵀf at x.
    pub grad: DVector<f64>,
    /// First-order optimality ‖g ⊙ v‖∞ at x.
    pub optimality: f64,
    /// Per variable: −1 on the lower bound, +1 on the upper, 0 free (within xtol).
    pub active_mask: Vec<i8>,
    /// Residual evaluations by the algorithm.
    pub nfev: usize,
    /// Jacobian evaluations.
    pub njev: usize,
    /// Why it stopped.
    pub termination: Termination,
}

/// A solve that could not start or continue.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum TrfError {
    /// Inconsistent dimensions or bounds.
    #[error("invalid problem: {0}")]
    InvalidInput(String),
    /// The residuals at the start are not finite.
    #[error("residuals are not finite at the initial point")]
    InitialResidualsNotFinite,
    /// The Jacobian could not be computed.
    #[error("the Jacobian could not be evaluated at an accepted point")]
    JacobianFailed,
}

const EPS: f64 = f64::EPSILON;

/// Minimise ½‖f(x)‖² subject to `lb ≤ x ≤ ub` from `x0`.
pub fn least_squares(
    problem: &impl LeastSquaresProblem,
    x0: &DVector<f64>,
    bounds: (&DVector<f64>, &DVector<f64>),
    opts: &TrfOptions,
) -> Result<TrfResult, TrfError> {
    let (lb, ub) = bounds;
    let scale_fixed = check_input(x0, bounds, opts)?;
    let n = x0.len();
    let max_nfev = opts.max_nfev.unwrap_or(100 * n);
    let fd = opts.finite_difference;

    let x = make_strictly_feasible(x0, lb, ub, 1e-10);
    let f = match problem.residuals(&x) {
        Some(f) if f.iter().all(|v| v.is_finite()) => f,
        _ => return Err(TrfError::InitialResidualsNotFinite),
    };
    let mut at = Iterate::new(problem, x, f, bounds, fd)?;
    let mut nfev = 1;
    let mut njev = 1;
    let (mut scale, mut scale_inv) = match &scale_fixed {
        Some(s) => (s.clone(), s.map(|v| 1.0 / v)),
        None => jac_scale(&at.jac, None),
    };
    let mut radius = Radius {
        delta: initial_radius(&at, lb, ub, &scale_inv),
        alpha: 0.0,
    };
    let mut termination = None;
    let mut g_norm;
    loop {
        let (mut v, dv) = cl_scaling(&at.x, &at.g, lb, ub);
        g_norm = (0..n).map(|i| (at.g[i] * v[i]).abs()).fold(0.0, f64::max);
        if g_norm < opts.gtol {
            termination = Some(Termination::Gtol);
        }
        if termination.is_some() || nfev == max_nfev {
            break;
        }
        for i in 0..n {
            if dv[i] != 0.0 {
                v[i] *= scale_inv[i];
            }
        }
        let sub = Subproblem::new(&at, &v, &dv, &scale)?;
        let theta = (1.0 - g_norm).max(0.995);
        let trial = try_steps(
            problem,
            &at,
            &sub,
            bounds,
            theta,
            &mut radius,
            &mut nfev,
            max_nfev,
            opts,
        );
        termination = trial.termination;
        let actual_reduction = trial.reduction;
        let accepted = trial.accepted;
        if actual_reduction > 0.0 {
            let (x_new, f_new) = accepted.expect("a finite trial point");
            at = Iterate::new(problem, x_new, f_new, bounds, fd)?;
            njev += 1;
            if scale_fixed.is_none() {
                (scale, scale_inv) = jac_scale(&at.jac, Some(&scale_inv));
            }
        }
    }

    let counts = (nfev, njev);
    let termination = termination.unwrap_or(Termination::MaxNfev);
    Ok(finish(at, g_norm, counts, termination, bounds, opts.xtol))
}

/// The result at the final iterate (SciPy's `OptimizeResult`), with the constraints
/// active within `xtol` and the (nfev, njev) counts.
fn finish(
    at: Iterate,
    g_norm: f64,
    (nfev, njev): (usize, usize),
    termination: Termination,
    (lb, ub): (&DVector<f64>, &DVector<f64>),
    xtol: f64,
) -> TrfResult {
    TrfResult {
        active_mask: active_constraints(&at.x, lb, ub, xtol),
        cost: at.cost,
        residuals: at.f,
        grad: at.g,
        jacobian: at.jac,
        optimality: g_norm,
        nfev,
        njev,
        termination,
        x: at.x,
    }
}

/// The trust radius Δ and the Levenberg–Marquardt parameter α carried between steps.
struct Radius {
    delta: f64,
    alpha: f64,
}

/// What the trial steps of one iteration ended with.
struct Trial {
    /// Cost reduction of the last trial (≤ 0: none reduced the cost).
    reduction: f64,
    /// The last finite trial point and its residuals.
    accepted: Option<(DVector<f64>, DVector<f64>)>,
    termination: Option<Termination>,
}

/// SciPy's inner loop of `trf_bounds`: solve the subproblem for the current radius,
/// choose the reflective step, evaluate it; shrink the radius after a step that does not
/// reduce the cost (or cannot be evaluated), until one does, a tolerance ends the fit,
/// or the evaluation budget is spent.
#[allow(clippy::too_many_arguments)]
fn try_steps(
    problem: &impl LeastSquaresProblem,
    at: &Iterate,
    sub: &Subproblem,
    (lb, ub): (&DVector<f64>, &DVector<f64>),
    theta: f64,
    radius: &mut Radius,
    nfev: &mut usize,
    max_nfev: usize,
    opts: &TrfOptions,
) -> Trial {
    let mut trial = Trial {
        reduction: -1.0,
        accepted: None,
        termination: None,
    };
    while trial.reduction <= 0.0 && *nfev < max_nfev {
        let (p_h, alpha) =
            solve_lsq_trust_region(sub.m, &sub.uf, &sub.s, &sub.vm, radius.delta, radius.alpha);
        radius.alpha = alpha;
        let p = sub.d.component_mul(&p_h);
        let (step, step_h, predicted_reduction) =
            select_step(&at.x, sub, p, p_h, radius.delta, (lb, ub), theta);
        let x_new = make_strictly_feasible(&(&at.x + &step), lb, ub, 0.0);
        let f_new = problem.residuals(&x_new);
        *nfev += 1;
        let step_h_norm = step_h.norm();
        let Some(f_new) = f_new.filter(|f| f.len() == sub.m && f.iter().all(|v| v.is_finite()))
        else {
            radius.delta = 0.25 * step_h_norm;
            continue;
        };
        let cost_new = 0.5 * f_new.norm_squared();
        trial.reduction = at.cost - cost_new;
        let (delta_new, ratio) = update_tr_radius(
            radius.delta,
            trial.reduction,
            predicted_reduction,
            step_h_norm,
            step_h_norm > 0.95 * radius.delta,
        );
        trial.termination = check_termination(
            trial.reduction,
            at.cost,
            step.norm(),
            at.x.norm(),
            ratio,
            opts.ftol,
            opts.xtol,
        );
        trial.accepted = Some((x_new, f_new));
        if trial.termination.is_some() {
            break;
        }
        radius.alpha *= radius.delta / delta_new;
        radius.delta = delta_new;
    }
    trial
}

/// The checks of SciPy's `least_squares` before it starts: x0 inside strictly ordered
/// bounds, a valid `x_scale`. Returns the fixed scale (`None` for `x_scale='jac'`).
fn check_input(
    x0: &DVector<f64>,
    (lb, ub): (&DVector<f64>, &DVector<f64>),
    opts: &TrfOptions,
) -> Result<Option<DVector<f64>>, TrfError> {
    let n = x0.len();
    if n == 0 || lb.len() != n || ub.len() != n {
        return Err(TrfError::InvalidInput(format!(
            "x0 has {n} entries, bounds {} and {}",
            lb.len(),
            ub.len()
        )));
    }
    if let Some(i) = (0..n).find(|&i| lb[i].partial_cmp(&ub[i]) != Some(std::cmp::Ordering::Less)) {
        return Err(TrfError::InvalidInput(format!(
            "lower bound {} must be strictly below upper bound {} (variable {i})",
            lb[i], ub[i]
        )));
    }
    if let Some(i) = (0..n).find(|&i| x0[i].is_nan() || x0[i] < lb[i] || x0[i] > ub[i]) {
        return Err(TrfError::InvalidInput(format!(
            "x0[{i}] = {} is outside [{}, {}]",
            x0[i], lb[i], ub[i]
        )));
    }
    match &opts.x_scale {
        None => Ok(Some(DVector::from_element(n, 1.0))),
        Some(XScale::Jac) => Ok(None),
        Some(XScale::Fixed(s)) => {
            if s.len() != n || s.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
                return Err(TrfError::InvalidInput(
                    "x_scale must hold one positive finite value per variable".into(),
                ));
            }
            Ok(Some(DVector::from_vec(s.clone())))
        }
    }
}

/// An accepted point with what the next iteration needs: residuals f, Jacobian J,
/// gradient g = Jᵀf and cost ½‖f‖².
struct Iterate {
    x: DVector<f64>,
    f: DVector<f64>,
    jac: DMatrix<f64>,
    g: DVector<f64>,
    cost: f64,
}

impl Iterate {
    fn new(
        problem: &impl LeastSquaresProblem,
        x: DVector<f64>,
        f: DVector<f64>,
        bounds: (&DVector<f64>, &DVector<f64>),
        fd: FiniteDifference,
    ) -> Result<Iterate, TrfError> {
        let jac = problem
            .jacobian(&x, &f, bounds, fd)
            .ok_or(TrfError::JacobianFailed)?;
        let g = jac.tr_mul(&f);
        let cost = 0.5 * f.norm_squared();
        Ok(Iterate { x, f, jac, g, cost })
    }
}

/// SciPy's first trust radius Δ = ‖x ⊙ scale⁻¹ / √v‖ (1 when that is 0), with v the
/// Coleman–Li scaling at the start.
fn initial_radius(
    at: &Iterate,
    lb: &DVector<f64>,
    ub: &DVector<f64>,
    scale_inv: &DVector<f64>,
) -> f64 {
    let n = at.x.len();
    let (mut v, dv) = cl_scaling(&at.x, &at.g, lb, ub);
    for i in 0..n {
        if dv[i] != 0.0 {
            v[i] *= scale_inv[i];
        }
    }
    let delta = (0..n)
        .map(|i| (at.x[i] * scale_inv[i] / v[i].sqrt()).powi(2))
        .sum::<f64>()
        .sqrt();
    if delta == 0.0 { 1.0 } else { delta }
}

/// A candidate step: the step, the step in hat space, and the quadratic model's value
/// there (negative: a predicted reduction).
type Candidate = (DVector<f64>, DVector<f64>, f64);
