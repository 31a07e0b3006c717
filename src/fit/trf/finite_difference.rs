//! 2-point finite-difference Jacobians as SciPy's `approx_derivative` takes them, for
//! problems without an exact Jacobian (`docs/trf.md`).

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

const EPS: f64 = f64::EPSILON;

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
