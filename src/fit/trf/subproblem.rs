//! The trust-region subproblem of one TRF iteration (`docs/trf.md`): Moré's iteration for
//! the Levenberg–Marquardt parameter on one SVD, and the one-dimensional quadratics the
//! step selection minimises.

use super::*;

/// One iteration's trust-region subproblem in SciPy's "hat" space: d = √v ⊙ scale,
/// J_h = J·diag(d), g_h = d ⊙ g, diag_h = g ⊙ dv ⊙ scale, and the SVD of the augmented
/// [J_h; diag(√diag_h)] with Uᵀ[f; 0].
pub(super) struct Subproblem {
    pub(super) m: usize,
    pub(super) d: DVector<f64>,
    pub(super) diag_h: DVector<f64>,
    pub(super) g_h: DVector<f64>,
    pub(super) j_h: DMatrix<f64>,
    pub(super) uf: DVector<f64>,
    pub(super) s: DVector<f64>,
    pub(super) vm: DMatrix<f64>,
}

impl Subproblem {
    pub(super) fn new(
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

/// Moré's method on a single SVD: the step p with (JᵀJ + αI)p = −Jᵀf and ‖p‖ ≈ Δ, or the
/// Gauss–Newton step when it fits. Returns (p, α).
pub(super) fn solve_lsq_trust_region(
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
pub(super) fn evaluate_quadratic(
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
pub(super) fn build_quadratic_1d(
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
pub(super) fn minimize_quadratic_1d(a: f64, b: f64, lo: f64, hi: f64, c: f64) -> (f64, f64) {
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
