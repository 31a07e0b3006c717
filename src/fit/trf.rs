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

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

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

/// How the finite-difference step h_i is chosen from `diff_step` and x_i.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum StepRule {
    /// h = diff_step·sign(x)·|x| (SciPy ≥ 1.8), falling back to √ε·sign(x)·max(1, |x|)
    /// where that rounds to no change.
    #[default]
    Relative,
    /// h = diff_step·sign(x)·max(1, |x|) (SciPy ≤ 1.7, the thesis' versions): an absolute
    /// step of `diff_step` for |x| < 1.
    RelativeMaxOne,
}

/// 2-point (forward) finite differences.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FiniteDifference {
    /// Relative step; `None` for √ε (SciPy's default for 2-point).
    pub diff_step: Option<f64>,
    /// Step rule.
    pub rule: StepRule,
}

impl Default for FiniteDifference {
    fn default() -> Self {
        FiniteDifference {
            diff_step: None,
            rule: StepRule::Relative,
        }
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

/// One iteration's trust-region subproblem in SciPy's "hat" space: d = √v ⊙ scale,
/// J_h = J·diag(d), g_h = d ⊙ g, diag_h = g ⊙ dv ⊙ scale, and the SVD of the augmented
/// [J_h; diag(√diag_h)] with Uᵀ[f; 0].
struct Subproblem {
    m: usize,
    d: DVector<f64>,
    diag_h: DVector<f64>,
    g_h: DVector<f64>,
    j_h: DMatrix<f64>,
    uf: DVector<f64>,
    s: DVector<f64>,
    vm: DMatrix<f64>,
}

impl Subproblem {
    fn new(
        at: &Iterate,
        v: &DVector<f64>,
        dv: &DVector<f64>,
        scale: &DVector<f64>,
    ) -> Result<Subproblem, TrfError> {
        let (m, n) = at.jac.shape();
        let d = DVector::from_fn(n, |i, _| v[i].sqrt() * scale[i]);
        let diag_h = DVector::from_fn(n, |i, _| at.g[i] * dv[i] * scale[i]);
        let g_h = d.component_mul(&at.g);
        let j_h = DMatrix::from_fn(m, n, |r, c| at.jac[(r, c)] * d[c]);
        let mut j_aug = DMatrix::zeros(m + n, n);
        j_aug.view_mut((0, 0), (m, n)).copy_from(&j_h);
        for i in 0..n {
            j_aug[(m + i, i)] = diag_h[i].sqrt();
        }
        let mut f_aug = DVector::zeros(m + n);
        f_aug.rows_mut(0, m).copy_from(&at.f);
        let svd = j_aug.svd(true, true);
        let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
            return Err(TrfError::JacobianFailed);
        };
        Ok(Subproblem {
            m,
            d,
            diag_h,
            g_h,
            j_h,
            uf: u.tr_mul(&f_aug),
            s: svd.singular_values,
            vm: v_t.transpose(),
        })
    }
}

/// SciPy's 2-point forward-difference Jacobian, with steps flipped or shrunk to stay in
/// the box (`approx_derivative(method='2-point', rel_step=…, bounds=…)`). Where SciPy
/// would stop on a residual that cannot be evaluated, this tries the step of the other
/// sign once (when it stays in the box) before giving up.
pub fn two_point_jacobian(
    residuals: impl Fn(&DVector<f64>) -> Option<DVector<f64>>,
    x0: &DVector<f64>,
    f0: &DVector<f64>,
    bounds: (&DVector<f64>, &DVector<f64>),
    fd: FiniteDifference,
) -> Option<DMatrix<f64>> {
    let (lb, ub) = bounds;
    let n = x0.len();
    let m = f0.len();
    let mut jac = DMatrix::zeros(m, n);
    let mut x = x0.clone();
    for i in 0..n {
        let h = finite_difference_step(x0[i], lb[i], ub[i], fd);
        x[i] = x0[i] + h;
        let mut f = residuals(&x);
        if f.is_none() && x0[i] - h >= lb[i] && x0[i] - h <= ub[i] {
            x[i] = x0[i] - h;
            f = residuals(&x);
        }
        let dx = x[i] - x0[i];
        let f = f.filter(|f| f.len() == m)?;
        x[i] = x0[i];
        for r in 0..m {
            jac[(r, i)] = (f[r] - f0[r]) / dx;
        }
    }
    jac.iter().all(|v| v.is_finite()).then_some(jac)
}

/// The step h for one variable: the step rule, then SciPy's 1-sided adjustment to bounds.
pub fn finite_difference_step(x0: f64, lb: f64, ub: f64, fd: FiniteDifference) -> f64 {
    let sign = if x0 >= 0.0 { 1.0 } else { -1.0 };
    let eps_step = EPS.sqrt();
    let h = match (fd.diff_step, fd.rule) {
        (None, _) => eps_step * sign * x0.abs().max(1.0),
        (Some(rel), StepRule::Relative) => {
            let h = rel * sign * x0.abs();
            if (x0 + h) - x0 == 0.0 {
                eps_step * sign * x0.abs().max(1.0)
            } else {
                h
            }
        }
        (Some(rel), StepRule::RelativeMaxOne) => rel * sign * x0.abs().max(1.0),
    };
    let lower = x0 - lb;
    let upper = ub - x0;
    let x = x0 + h;
    let violated = x < lb || x > ub;
    let fitting = h.abs() <= lower.max(upper);
    if violated && fitting {
        -h
    } else if !fitting {
        if upper >= lower { upper } else { -lower }
    } else {
        h
    }
}

/// Coleman–Li scaling vector v and its derivative dv (docs/trf.md).
fn cl_scaling(
    x: &DVector<f64>,
    g: &DVector<f64>,
    lb: &DVector<f64>,
    ub: &DVector<f64>,
) -> (DVector<f64>, DVector<f64>) {
    let n = x.len();
    let mut v = DVector::from_element(n, 1.0);
    let mut dv = DVector::zeros(n);
    for i in 0..n {
        if g[i] < 0.0 && ub[i].is_finite() {
            v[i] = ub[i] - x[i];
            dv[i] = -1.0;
        }
        if g[i] > 0.0 && lb[i].is_finite() {
            v[i] = x[i] - lb[i];
            dv[i] = 1.0;
        }
    }
    (v, dv)
}

/// Scales from Jacobian column norms, never below the previous ones.
fn jac_scale(
    jac: &DMatrix<f64>,
    previous_inv: Option<&DVector<f64>>,
) -> (DVector<f64>, DVector<f64>) {
    let n = jac.ncols();
    let scale_inv = DVector::from_fn(n, |i, _| {
        let norm = jac.column(i).norm();
        match previous_inv {
            None if norm == 0.0 => 1.0,
            None => norm,
            Some(old) => norm.max(old[i]),
        }
    });
    (scale_inv.map(|v| 1.0 / v), scale_inv)
}

/// Moré's method on a single SVD: the step p with (JᵀJ + αI)p = −Jᵀf and ‖p‖ ≈ Δ, or the
/// Gauss–Newton step when it fits. Returns (p, α).
fn solve_lsq_trust_region(
    m: usize,
    uf: &DVector<f64>,
    s: &DVector<f64>,
    v: &DMatrix<f64>,
    delta: f64,
    initial_alpha: f64,
) -> (DVector<f64>, f64) {
    let n = s.len();
    let suf = s.component_mul(uf);
    let s_max = s.iter().copied().fold(0.0, f64::max);
    let s_min = s.iter().copied().fold(f64::INFINITY, f64::min);
    let full_rank = m >= n && s_min > EPS * m as f64 * s_max;
    let phi_and_derivative = |alpha: f64| {
        let mut p_norm2 = 0.0;
        let mut sum = 0.0;
        for i in 0..n {
            let denom = s[i] * s[i] + alpha;
            p_norm2 += (suf[i] / denom).powi(2);
            sum += suf[i] * suf[i] / (denom * denom * denom);
        }
        let p_norm = p_norm2.sqrt();
        (p_norm - delta, -sum / p_norm)
    };
    if full_rank {
        let p = -(v * DVector::from_fn(n, |i, _| uf[i] / s[i]));
        if p.norm() <= delta {
            return (p, 0.0);
        }
    }
    let mut alpha_upper = suf.norm() / delta;
    let mut alpha_lower = if full_rank {
        let (phi, phi_prime) = phi_and_derivative(0.0);
        -phi / phi_prime
    } else {
        0.0
    };
    let mut alpha = if !full_rank && initial_alpha == 0.0 {
        (0.001 * alpha_upper).max((alpha_lower * alpha_upper).sqrt())
    } else {
        initial_alpha
    };
    for _ in 0..10 {
        if alpha < alpha_lower || alpha > alpha_upper {
            alpha = (0.001 * alpha_upper).max((alpha_lower * alpha_upper).sqrt());
        }
        let (phi, phi_prime) = phi_and_derivative(alpha);
        if phi < 0.0 {
            alpha_upper = alpha;
        }
        let ratio = phi / phi_prime;
        alpha_lower = alpha_lower.max(alpha - ratio);
        alpha -= (phi + delta) * ratio / delta;
        if phi.abs() < 0.01 * delta {
            break;
        }
    }
    let mut p = -(v * DVector::from_fn(n, |i, _| suf[i] / (s[i] * s[i] + alpha)));
    let norm = p.norm();
    p *= delta / norm;
    (p, alpha)
}

/// ½ sᵀ(J_hᵀJ_h + diag)s + gᵀs.
fn evaluate_quadratic(
    j: &DMatrix<f64>,
    g: &DVector<f64>,
    s: &DVector<f64>,
    diag: &DVector<f64>,
) -> f64 {
    let js = j * s;
    let q = js.norm_squared() + (0..s.len()).map(|i| s[i] * diag[i] * s[i]).sum::<f64>();
    0.5 * q + g.dot(s)
}

/// Coefficients (a, b, c) of t ↦ q(s0 + t·s) = a t² + b t + c.
fn build_quadratic_1d(
    j: &DMatrix<f64>,
    g: &DVector<f64>,
    s: &DVector<f64>,
    diag: &DVector<f64>,
    s0: Option<&DVector<f64>>,
) -> (f64, f64, f64) {
    let v = j * s;
    let a = 0.5 * (v.norm_squared() + (0..s.len()).map(|i| s[i] * diag[i] * s[i]).sum::<f64>());
    let mut b = g.dot(s);
    let mut c = 0.0;
    if let Some(s0) = s0 {
        let u = j * s0;
        b += u.dot(&v) + (0..s.len()).map(|i| s0[i] * diag[i] * s[i]).sum::<f64>();
        c = 0.5 * u.norm_squared()
            + g.dot(s0)
            + 0.5 * (0..s.len()).map(|i| s0[i] * diag[i] * s0[i]).sum::<f64>();
    }
    (a, b, c)
}

/// Minimiser and minimum of a t² + b t + c on [lo, hi].
fn minimize_quadratic_1d(a: f64, b: f64, lo: f64, hi: f64, c: f64) -> (f64, f64) {
    let mut candidates = vec![lo, hi];
    if a != 0.0 {
        let extremum = -0.5 * b / a;
        if lo < extremum && extremum < hi {
            candidates.push(extremum);
        }
    }
    let mut best = (candidates[0], f64::INFINITY);
    for t in candidates {
        let y = a * t * t + b * t + c;
        if y < best.1 {
            best = (t, y);
        }
    }
    best
}

/// Smallest t ≥ 0 with x + t·s on a bound, and which variables hit it (−1 lower, +1 upper).
fn step_size_to_bound(
    x: &DVector<f64>,
    s: &DVector<f64>,
    lb: &DVector<f64>,
    ub: &DVector<f64>,
) -> (f64, Vec<i8>) {
    let n = x.len();
    let steps: Vec<f64> = (0..n)
        .map(|i| {
            if s[i] == 0.0 {
                f64::INFINITY
            } else {
                ((lb[i] - x[i]) / s[i]).max((ub[i] - x[i]) / s[i])
            }
        })
        .collect();
    let min_step = steps.iter().copied().fold(f64::INFINITY, f64::min);
    let hits = (0..n)
        .map(|i| {
            if steps[i] == min_step && s[i] != 0.0 {
                s[i].signum() as i8
            } else {
                0
            }
        })
        .collect();
    (min_step, hits)
}

/// Roots t⁻ ≤ t⁺ of ‖x + t·s‖ = Δ.
fn intersect_trust_region(x: &DVector<f64>, s: &DVector<f64>, delta: f64) -> (f64, f64) {
    let a = s.norm_squared();
    let b = x.dot(s);
    let c = x.norm_squared() - delta * delta;
    let d = (b * b - a * c).max(0.0).sqrt();
    let q = -(b + d.copysign(b));
    let t1 = q / a;
    let t2 = c / q;
    if t1 < t2 { (t1, t2) } else { (t2, t1) }
}

/// A candidate step: the step, the step in hat space, and the quadratic model's value
/// there (negative: a predicted reduction).
type Candidate = (DVector<f64>, DVector<f64>, f64);

/// The reflective step selection of docs/trf.md (SciPy's `select_step`): the trust-region
/// step p when x + p stays in the box; otherwise the best by the quadratic model of
/// three candidates: p cut at the first bound it hits and stepped back by θ, its
/// reflection off that bound ([`reflected_step`]), and the scaled Cauchy step
/// ([`cauchy_step`]). Returns (step, step in hat space, predicted reduction).
fn select_step(
    x: &DVector<f64>,
    sub: &Subproblem,
    mut p: DVector<f64>,
    mut p_h: DVector<f64>,
    delta: f64,
    (lb, ub): (&DVector<f64>, &DVector<f64>),
    theta: f64,
) -> Candidate {
    let x_p = x + &p;
    if (0..x.len()).all(|i| x_p[i] >= lb[i] && x_p[i] <= ub[i]) {
        let value = evaluate_quadratic(&sub.j_h, &sub.g_h, &p_h, &sub.diag_h);
        return (p, p_h, -value);
    }
    let (p_stride, hits) = step_size_to_bound(x, &p, lb, ub);
    // The reflected direction: p_h with the components that hit a bound negated.
    let mut r_h = p_h.clone();
    for (i, hit) in hits.iter().enumerate() {
        if *hit != 0 {
            r_h[i] = -r_h[i];
        }
    }
    // The trust-region step restricted to hit the bound, and its reflection there.
    p *= p_stride;
    p_h *= p_stride;
    let reflected = reflected_step(x, sub, (&p, &p_h), r_h, p_stride, delta, (lb, ub), theta);
    // Step back from the bound to stay strictly interior.
    p *= theta;
    p_h *= theta;
    let p_value = evaluate_quadratic(&sub.j_h, &sub.g_h, &p_h, &sub.diag_h);
    let (r, r_h, r_value) = reflected;
    let (ag, ag_h, ag_value) = cauchy_step(x, sub, delta, (lb, ub), theta);
    if p_value < r_value && p_value < ag_value {
        (p, p_h, -p_value)
    } else if r_value < p_value && r_value < ag_value {
        (r, r_h, -r_value)
    } else {
        (ag, ag_h, -ag_value)
    }
}

/// The step (p, p_h), already cut at the first bound it hits (p_stride of the
/// trust-region step), continued along the reflected direction r_h: minimised by the
/// quadratic model between (1 − θ)·p_stride and θ times the distance to the next bound
/// (or the trust-region boundary), in units of r_h. Infinite value when that interval
/// is empty.
#[allow(clippy::too_many_arguments)]
fn reflected_step(
    x: &DVector<f64>,
    sub: &Subproblem,
    (p, p_h): (&DVector<f64>, &DVector<f64>),
    r_h: DVector<f64>,
    p_stride: f64,
    delta: f64,
    (lb, ub): (&DVector<f64>, &DVector<f64>),
    theta: f64,
) -> Candidate {
    let r = sub.d.component_mul(&r_h);
    let x_on_bound = x + p;
    let (_, to_tr) = intersect_trust_region(p_h, &r_h, delta);
    let (to_bound, _) = step_size_to_bound(&x_on_bound, &r, lb, ub);
    let r_stride = to_bound.min(to_tr);
    let (r_stride_l, r_stride_u) = if r_stride > 0.0 {
        let lower = (1.0 - theta) * p_stride / r_stride;
        let upper = if r_stride == to_bound {
            theta * to_bound
        } else {
            to_tr
        };
        (lower, upper)
    } else {
        (0.0, -1.0)
    };
    if r_stride_l > r_stride_u {
        return (r, r_h, f64::INFINITY);
    }
    let (a, b, c) = build_quadratic_1d(&sub.j_h, &sub.g_h, &r_h, &sub.diag_h, Some(p_h));
    let (stride, value) = minimize_quadratic_1d(a, b, r_stride_l, r_stride_u, c);
    let r_h = &r_h * stride + p_h;
    (sub.d.component_mul(&r_h), r_h, value)
}

/// The scaled Cauchy step: along −g_h, minimised by the quadratic model up to the
/// trust-region boundary or θ times the distance to the nearest bound.
fn cauchy_step(
    x: &DVector<f64>,
    sub: &Subproblem,
    delta: f64,
    (lb, ub): (&DVector<f64>, &DVector<f64>),
    theta: f64,
) -> Candidate {
    let ag_h = -&sub.g_h;
    let ag = sub.d.component_mul(&ag_h);
    let to_tr = delta / ag_h.norm();
    let (to_bound, _) = step_size_to_bound(x, &ag, lb, ub);
    let ag_stride = if to_bound < to_tr {
        theta * to_bound
    } else {
        to_tr
    };
    let (a, b, _) = build_quadratic_1d(&sub.j_h, &sub.g_h, &ag_h, &sub.diag_h, None);
    let (ag_stride, ag_value) = minimize_quadratic_1d(a, b, 0.0, ag_stride, 0.0);
    (ag * ag_stride, ag_h * ag_stride, ag_value)
}

fn update_tr_radius(
    delta: f64,
    actual_reduction: f64,
    predicted_reduction: f64,
    step_norm: f64,
    bound_hit: bool,
) -> (f64, f64) {
    let ratio = if predicted_reduction > 0.0 {
        actual_reduction / predicted_reduction
    } else {
        0.0
    };
    let delta = if ratio < 0.25 {
        0.25 * step_norm
    } else if ratio > 0.75 && bound_hit {
        2.0 * delta
    } else {
        delta
    };
    (delta, ratio)
}

fn check_termination(
    df: f64,
    f: f64,
    dx_norm: f64,
    x_norm: f64,
    ratio: f64,
    ftol: f64,
    xtol: f64,
) -> Option<Termination> {
    let ftol_ok = df < ftol * f && ratio > 0.25;
    let xtol_ok = dx_norm < xtol * (xtol + x_norm);
    match (ftol_ok, xtol_ok) {
        (true, true) => Some(Termination::FtolXtol),
        (true, false) => Some(Termination::Ftol),
        (false, true) => Some(Termination::Xtol),
        (false, false) => None,
    }
}

/// Variables within `rtol`·max(1, |bound|) of a bound.
fn active_constraints(
    x: &DVector<f64>,
    lb: &DVector<f64>,
    ub: &DVector<f64>,
    rtol: f64,
) -> Vec<i8> {
    (0..x.len())
        .map(|i| {
            let lower = x[i] - lb[i];
            let upper = ub[i] - x[i];
            if lb[i].is_finite() && lower <= upper.min(rtol * lb[i].abs().max(1.0)) {
                -1
            } else if ub[i].is_finite() && upper <= lower.min(rtol * ub[i].abs().max(1.0)) {
                1
            } else {
                0
            }
        })
        .collect()
}

/// Move `x` strictly inside the box: at least `rstep`·max(1, |bound|) from each bound, or
/// one ulp when `rstep` is 0; the midpoint where the box is narrower than that.
fn make_strictly_feasible(
    x: &DVector<f64>,
    lb: &DVector<f64>,
    ub: &DVector<f64>,
    rstep: f64,
) -> DVector<f64> {
    let mut out = x.clone();
    let active = if rstep == 0.0 {
        (0..x.len())
            .map(|i| {
                if x[i] <= lb[i] {
                    -1
                } else if x[i] >= ub[i] {
                    1
                } else {
                    0
                }
            })
            .collect()
    } else {
        active_constraints(x, lb, ub, rstep)
    };
    for i in 0..x.len() {
        match active[i] {
            -1 if rstep == 0.0 => out[i] = lb[i].next_up(),
            1 if rstep == 0.0 => out[i] = ub[i].next_down(),
            -1 => out[i] = lb[i] + rstep * lb[i].abs().max(1.0),
            1 => out[i] = ub[i] - rstep * ub[i].abs().max(1.0),
            _ => {}
        }
        if out[i] < lb[i] || out[i] > ub[i] {
            out[i] = 0.5 * (lb[i] + ub[i]);
        }
    }
    out
}
