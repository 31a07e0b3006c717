//! The Dormand–Prince 5(4) pair (Dormand & Prince 1980; Hairer, Nørsett & Wanner,
//! Table 5.2): one trial step with its embedded error estimate, the weighted RMS error
//! norm and step-size factor, and the 4th-order continuous extension of an accepted
//! step (Hairer's `contd5`).

use super::rhs::{Act, Stage};
use super::{Quadratures, State, System, Tolerances, Valves};
use crate::model::lanes::{Lane, weighted_sum};
use crate::model::power::FixedPower;

// Dormand–Prince 5(4) tableau (Dormand & Prince 1980; Hairer, Nørsett & Wanner, Table 5.2).
pub(super) const C: [f64; 7] = [0.0, 0.2, 0.3, 0.8, 8.0 / 9.0, 1.0, 1.0];
pub(super) const A: [[f64; 6]; 7] = [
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
pub(super) const B: [f64; 7] = [
    35.0 / 384.0,
    0.0,
    500.0 / 1113.0,
    125.0 / 192.0,
    -2187.0 / 6784.0,
    11.0 / 84.0,
    0.0,
];
/// Difference between the 5th- and the embedded 4th-order weights.
pub(super) const E: [f64; 7] = [
    71.0 / 57600.0,
    0.0,
    -71.0 / 16695.0,
    71.0 / 1920.0,
    -17253.0 / 339200.0,
    22.0 / 525.0,
    -1.0 / 40.0,
];
/// Continuous-extension weights of Dormand–Prince (Hairer's `dopri5`, d1…d7).
pub(super) const D: [f64; 7] = [
    -12715105075.0 / 11282082432.0,
    0.0,
    87487479700.0 / 32700410799.0,
    -10690763975.0 / 1880347072.0,
    701980252875.0 / 199316789632.0,
    -1453857185.0 / 822651844.0,
    69997945.0 / 29380423.0,
];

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
        self.point(t).eval(&self.coeffs)
    }

    /// Time `t` (t0 ≤ t ≤ t0 + h) as the weights of this segment's continuous extension.
    pub fn point(&self, t: f64) -> DensePoint {
        DensePoint::new(self.t0, self.h, t)
    }
}

/// A time inside a step, as the weights of its continuous extension: θ = (t − t0)/h and
/// 1 − θ, computed once for every quantity interpolated there.
#[derive(Clone, Copy, Debug)]
pub struct DensePoint {
    th: f64,
    th1: f64,
}

impl DensePoint {
    pub(super) fn new(t0: f64, h: f64, t: f64) -> Self {
        let th = ((t - t0) / h).clamp(0.0, 1.0);
        DensePoint { th, th1: 1.0 - th }
    }

    /// c0 + θ·(c1 + (1 − θ)·(c2 + θ·(c3 + (1 − θ)·c4))), for the state or for
    /// directions side by side.
    #[inline(always)]
    pub(crate) fn eval<L: Lane>(&self, c: &[[L; 3]; 5]) -> [L; 3] {
        let (th, th1) = (L::splat(self.th), L::splat(self.th1));
        let mut x = c[0];
        for (i, v) in x.iter_mut().enumerate() {
            *v = c[0][i] + th * (c[1][i] + th1 * (c[2][i] + th * (c[3][i] + th1 * c[4][i])));
        }
        x
    }
}

/// Hairer's `contd5` coefficients of one step from x0 to x1 with stage derivatives k
/// (for the state, or for directions side by side).
#[inline(always)]
pub(super) fn dense_coeffs<L: Lane>(
    x0: &[L; 3],
    x1: &[L; 3],
    k: &[[L; 3]; 7],
    h: f64,
) -> [[L; 3]; 5] {
    let h = L::splat(h);
    let mut coeffs = [[L::splat(0.0); 3]; 5];
    for i in 0..3 {
        let ydiff = x1[i] - x0[i];
        let bspl = h * k[0][i] - ydiff;
        coeffs[0][i] = x0[i];
        coeffs[1][i] = ydiff;
        coeffs[2][i] = bspl;
        coeffs[3][i] = ydiff - h * k[6][i] - bspl;
        coeffs[4][i] = h * weighted_sum(&D, |j| k[j][i]);
    }
    coeffs
}

impl System {
    /// One Dormand–Prince step; with `rates`, the stages also keep de/dt for the
    /// directions' linearisation; with `QUADRATURES`, the step's quadratures too (else
    /// they are 0).
    #[inline(always)]
    pub(super) fn try_step<const QUADRATURES: bool>(
        &self,
        t: f64,
        x: &State,
        k1: &Stage,
        h: f64,
        valves: Valves,
        rates: bool,
    ) -> Step {
        // The activation depends on time alone, so the stages' values are computed
        // first, independently of one another (their ln/exp chains overlap instead of
        // waiting on each stage's state); stages 6 and 7 both sit at t + h.
        let mut acts = [k1.act; 7];
        if rates {
            acts[0] = self.act::<true>(t);
        }
        for s in 1..6 {
            acts[s] = if rates {
                self.act::<true>(t + C[s] * h)
            } else {
                self.act::<false>(t + C[s] * h)
            };
        }
        acts[6] = acts[5];
        let mut k: [State; 7] = [[0.0; 3]; 7];
        let mut dq: [Quadratures; 7] = [[0.0; 4]; 7];
        let mut xs: [State; 7] = [*x; 7];
        k[0] = k1.dx;
        dq[0] = k1.dq;
        // Stage s at x + h·Σ_{j<s} a_sj·k_j, written out per stage so that every sum has
        // a fixed length and inlines into the AVX2 driver whatever else changes
        // (`docs/performance.md`, "Inlining").
        macro_rules! stage {
            ($s:literal) => {{
                for i in 0..3 {
                    xs[$s][i] = x[i] + h * weighted_sum(&A[$s][..$s], |j| k[j][i]);
                }
                let st = self.stage_with(acts[$s], &xs[$s], valves);
                k[$s] = st.dx;
                if QUADRATURES {
                    dq[$s] = st.dq;
                }
                st
            }};
        }
        stage!(1);
        stage!(2);
        stage!(3);
        stage!(4);
        stage!(5);
        let k7 = stage!(6);
        let mut err = [0.0; 3];
        for (i, v) in err.iter_mut().enumerate() {
            *v = h * weighted_sum(&E, |j| k[j][i]);
        }
        let mut dq_sum = [0.0; 4];
        if QUADRATURES {
            for (i, v) in dq_sum.iter_mut().enumerate() {
                *v = h * weighted_sum(&B, |j| dq[j][i]);
            }
        }
        Step {
            h,
            xs,
            err,
            k,
            acts,
            dq: dq_sum,
            k7,
        }
    }
}

/// One trial step.
pub(super) struct Step {
    pub(super) h: f64,
    /// The stage states x + h·Σ_j a_sj·k_j: the first x itself, the seventh the step's
    /// end ([`Self::x1`]).
    pub(super) xs: [State; 7],
    pub(super) err: State,
    pub(super) k: [State; 7],
    pub(super) acts: [Act; 7],
    pub(super) dq: Quadratures,
    pub(super) k7: Stage,
}

impl Step {
    /// The state at the step's end (its seventh stage, first same as last).
    #[inline(always)]
    pub(super) fn x1(&self) -> &State {
        &self.xs[6]
    }

    pub(super) fn segment(&self, t0: f64, x0: &State, valves: Valves) -> Segment {
        Segment {
            t0,
            h: self.h,
            valves,
            coeffs: dense_coeffs(x0, self.x1(), &self.k, self.h),
        }
    }
}

/// The step-size factor 0.9·err^(−1/5) of a 5th-order step, kept within [lo, hi], from
/// the square of the error norm `err2` = err² ([`error_norm_squared`]) as
/// 0.9·(err²)^(−1/10): no square root waits between a step's error estimate and the
/// next step's size. The power comes from [`FixedPower`]'s tables, within a few ulps of
/// `exp(−ln(err²)/10)` and cheaper (`docs/performance.md`, "Why it is fast").
///
/// The factor must be a smooth function of `err`: the step sizes, and through them the
/// discrete solution and a fit's cost, follow the parameters through it, so a faster
/// bit-pattern approximation of the power, with kinks at powers of two, was kept out
/// (`docs/performance.md`, "Kept out on purpose"). The table power has steps of a few
/// ulps only, as `exp` and `ln` have.
pub(super) fn step_factor(err2: f64, lo: f64, hi: f64) -> f64 {
    (0.9 * STEP_POWER.pow(err2)).clamp(lo, hi)
}

/// x^(−1/10), for [`step_factor`].
static STEP_POWER: std::sync::LazyLock<FixedPower> =
    std::sync::LazyLock::new(|| FixedPower::new(-1, 10));

/// The square of the weighted RMS error norm of a step from x0 to x1 with error
/// estimate `err`: (1/3)·Σ_i (err_i / (atol + rtol·max(|x0_i|, |x1_i|)))². The step is
/// accepted where it is at most 1, as the norm is.
pub(super) fn error_norm_squared(err: &State, x0: &State, x1: &State, tol: Tolerances) -> f64 {
    let sum: f64 = (0..3)
        .map(|i| {
            let scale = tol.atol + tol.rtol * x0[i].abs().max(x1[i].abs());
            (err[i] / scale).powi(2)
        })
        .sum();
    sum / 3.0
}
