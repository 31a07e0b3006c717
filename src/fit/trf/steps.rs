//! Choosing the step of one TRF iteration (`docs/trf.md`): a step that leaves the box
//! is replaced by the best of the cut-back, reflected and Cauchy steps; the radius
//! update and the termination tests.

use super::*;

/// The reflective step selection of docs/trf.md (SciPy's `select_step`): the trust-region
/// step p when x + p stays in the box; otherwise the best by the quadratic model of
/// three candidates: p cut at the first bound it hits and stepped back by θ, its
/// reflection off that bound ([`reflected_step`]), and the scaled Cauchy step
/// ([`cauchy_step`]). Returns (step, step in hat space, predicted reduction).
pub(super) fn select_step(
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
pub(super) fn reflected_step(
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
pub(super) fn cauchy_step(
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

/// Roots t⁻ ≤ t⁺ of ‖x + t·s‖ = Δ.
pub(super) fn intersect_trust_region(x: &DVector<f64>, s: &DVector<f64>, delta: f64) -> (f64, f64) {
    let a = s.norm_squared();
    let b = x.dot(s);
    let c = x.norm_squared() - delta * delta;
    let d = (b * b - a * c).max(0.0).sqrt();
    let q = -(b + d.copysign(b));
    let t1 = q / a;
    let t2 = c / q;
    if t1 < t2 { (t1, t2) } else { (t2, t1) }
}

pub(super) fn update_tr_radius(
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

pub(super) fn check_termination(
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
