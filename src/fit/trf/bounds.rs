//! The box in TRF (`docs/trf.md`): Coleman–Li scaling, Jacobian scaling, distances to
//! the bounds, active constraints and strictly feasible points.

use super::*;

/// Coleman–Li scaling vector v and its derivative dv (docs/trf.md).
pub(super) fn cl_scaling(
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
pub(super) fn jac_scale(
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

/// Smallest t ≥ 0 with x + t·s on a bound, and which variables hit it (−1 lower, +1 upper).
pub(super) fn step_size_to_bound(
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

/// Variables within `rtol`·max(1, |bound|) of a bound.
pub(super) fn active_constraints(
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
pub(super) fn make_strictly_feasible(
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
