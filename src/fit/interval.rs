//! The 95 % intervals a visit reports: where the profile of its likelihood rises
//! ½·χ²₁(0.95) = 1.92 above the optimum (`docs/likelihood.md`, "Intervals").
//!
//! The local (logit-Wald) interval of [`super::uncertainty`] reads the likelihood to
//! second order at the optimum. Where the likelihood is not quadratic over the interval
//! it can be far off: on the closed loop's C_sv–V_tot ridge (V_tot − V_sa − V_lv ≈
//! MVP·C_sv, with MVP known only to ±2 mmHg) a small C_sv makes V_tot look determined
//! to ±10 % while the ridge runs on to the box; such intervals covered the truth of
//! independently simulated visits well below 95 % of the time (`docs/likelihood.md`,
//! "Intervals"). So each end of every
//! parameter's interval is found on the likelihood itself: starting at the local end,
//! secant steps on √(cost − ĉ) in the logit of the box, each a refit of the other free
//! parameters with this one fixed (as a profile point,
//! [`super::profile`]), until √(cost − ĉ) is within [`END_TOLERANCE`] of √1.92; an end
//! that does not rise that far before the box is the bound. The profile job's
//! pointwise curves read the same likelihood and so the same interval.

use super::problem::{Bound, FitSpec};
use super::profile::{ProfilePoint, fixed_point};
use super::trf::TrfOptions;
use super::uncertainty::{AT_BOUND_FRACTION, LocalUncertainty, Z_95};
use rayon::prelude::*;

/// ½·χ²₁(0.95): the rise of the cost ½‖r‖² = −ln L + const at the ends of a 95 %
/// likelihood-ratio interval.
pub const HALF_CHI2_95: f64 = 0.5 * Z_95 * Z_95;

/// An end is accepted when √(cost − ĉ) is within this fraction of √1.92 (so the rise
/// within about ±10 % of 1.92).
pub const END_TOLERANCE: f64 = 0.05;

/// Refits spent on one end at most.
pub const MAX_END_REFITS: usize = 12;

/// The logit of `v` in the box `b`: ln((v − lower)/(upper − v)).
pub(super) fn logit(b: &Bound, v: f64) -> f64 {
    ((v - b.lower) / (b.upper - v)).ln()
}

/// The value in the box `b` whose logit is `u`.
pub(super) fn inverse_logit(b: &Bound, u: f64) -> f64 {
    b.lower + (b.upper - b.lower) / (1.0 + (-u).exp())
}

/// The logit of a value moved inside the box by [`AT_BOUND_FRACTION`] at most.
pub(super) fn inside_logit(b: &Bound, v: f64) -> f64 {
    let margin = AT_BOUND_FRACTION * (b.upper - b.lower);
    logit(b, v.clamp(b.lower + margin, b.upper - margin))
}

/// One end of a likelihood-ratio interval.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IntervalEnd {
    /// The end, in the parameter's unit.
    pub value: f64,
    /// Whether it is the bound (the profile stayed below the threshold to the box).
    pub at_bound: bool,
    /// Refits spent.
    pub refits: usize,
}

/// The ends of parameter `j`'s interval on the side `upper` (or lower), for the
/// likelihood `spec` with its optimum `x` of cost `cost`; `guess` is the local interval's
/// end there, `slopes` the local regression of the other parameters on this one (their
/// expected move per unit of it, in `spec.free` order without `j`).
#[allow(clippy::too_many_arguments)]
fn interval_end(
    spec: &FitSpec,
    samples: usize,
    x: &[f64],
    cost: f64,
    j: usize,
    upper: bool,
    guess: Option<f64>,
    slopes: &[f64],
    trf: &TrfOptions,
) -> IntervalEnd {
    let b = spec.free[j];
    let sign = if upper { 1.0 } else { -1.0 };
    let target = HALF_CHI2_95.sqrt();
    let centre = inside_logit(&b, x[j]);
    let bound_u = edge_logit(&b, upper);
    let mut u = first_logit(&b, centre, guess, sign);
    let mut bracket = Bracket {
        inner: (centre, -target),
        outer: None,
        kept_outer: 0,
    };
    let mut refits = 0;
    let mut last: Option<ProfilePoint> = None;
    while refits < MAX_END_REFITS {
        let at_edge = (u - bound_u) * sign >= 0.0;
        if at_edge {
            u = bound_u;
        }
        let value = inverse_logit(&b, u);
        let start = last
            .as_ref()
            .filter(|p| p.cost.is_some() && !p.others.is_empty())
            .map_or_else(
                || predicted_others(spec, x, j, slopes, value),
                |p| p.others.clone(),
            );
        let point = fixed_point(spec, samples, x, j, value, &start, trf);
        refits += 1;
        let f = point
            .cost
            .map_or(f64::INFINITY, |c| (c - cost).max(0.0).sqrt() - target);
        if f.abs() <= END_TOLERANCE * target {
            return IntervalEnd {
                value,
                at_bound: at_edge,
                refits,
            };
        }
        if point.cost.is_some() {
            last = Some(point);
        }
        if f < 0.0 && at_edge {
            return bound_end(&b, upper, refits);
        }
        bracket.record(u, f);
        u = bracket.next(centre, sign, target);
    }
    // Out of refits: the outer end of the bracket, which errs on the wide side.
    match bracket.outer {
        Some((uo, _)) => IntervalEnd {
            value: inverse_logit(&b, uo),
            at_bound: false,
            refits,
        },
        None => bound_end(&b, upper, refits),
    }
}

/// The logit of the value just inside the box's upper (or lower) edge, 1e-9 of the box
/// width in: where the search stops.
fn edge_logit(b: &Bound, upper: bool) -> f64 {
    if upper {
        logit(b, b.upper - 1e-9 * (b.upper - b.lower))
    } else {
        logit(b, b.lower + 1e-9 * (b.upper - b.lower))
    }
}

/// The logit the search starts at: the local interval's end `guess` moved inside the
/// box, or two logit units out from `centre` without one; half a unit out when the
/// guess is not on the side `sign`.
fn first_logit(b: &Bound, centre: f64, guess: Option<f64>, sign: f64) -> f64 {
    let u = guess.map_or(centre + 2.0 * sign, |g| inside_logit(b, g));
    if (u - centre) * sign <= 0.0 {
        centre + 0.5 * sign
    } else {
        u
    }
}

/// Where the other free parameters start with parameter `j` at `value`: the local
/// regression `slopes` from the optimum `x`, kept inside their boxes.
fn predicted_others(spec: &FitSpec, x: &[f64], j: usize, slopes: &[f64], value: f64) -> Vec<f64> {
    (0..x.len())
        .filter(|&k| k != j)
        .zip(slopes)
        .map(|(k, s)| {
            let ob = &spec.free[k];
            let margin = AT_BOUND_FRACTION * (ob.upper - ob.lower);
            (x[k] + s * (value - x[j])).clamp(ob.lower + margin, ob.upper - margin)
        })
        .collect()
}

/// The end at the box's upper (or lower) bound, after `refits` refits.
fn bound_end(b: &Bound, upper: bool, refits: usize) -> IntervalEnd {
    IntervalEnd {
        value: if upper { b.upper } else { b.lower },
        at_bound: true,
        refits,
    }
}

/// The points around the end seen so far, as (logit, √rise − √1.92): the inside one
/// (below the threshold) and the outside one (above), when there is one.
struct Bracket {
    /// The last point inside, the centre to begin with.
    inner: (f64, f64),
    /// The last point outside.
    outer: Option<(f64, f64)>,
    /// How many times in a row the outside point was kept.
    kept_outer: usize,
}

impl Bracket {
    /// Take in the point at logit `u` with value `f`: inside when `f` < 0, the outer
    /// point's value halved when it is kept twice (Illinois).
    fn record(&mut self, u: f64, f: f64) {
        if f < 0.0 {
            self.inner = (u, f);
            if let Some(o) = self.outer.as_mut() {
                self.kept_outer += 1;
                if self.kept_outer >= 2 && o.1.is_finite() {
                    o.1 *= 0.5;
                }
            }
        } else {
            self.outer = Some((u, f));
            self.kept_outer = 0;
        }
    }

    /// The next logit to try, on the side `sign` of `centre`.
    fn next(&self, centre: f64, sign: f64, target: f64) -> f64 {
        let inner = self.inner;
        match self.outer {
            // Bracketed: regula falsi on √rise (exact for a parabola), bisection where
            // the outer point could not be simulated.
            Some((uo, fo)) if fo.is_finite() => inner.0 - inner.1 * (uo - inner.0) / (fo - inner.1),
            Some((uo, _)) => 0.5 * (inner.0 + uo),
            // Not yet: extrapolate from the centre through the last inner point, at
            // most doubling the distance.
            None => {
                let reach = (inner.0 - centre).abs();
                let s = inner.1 + target;
                let ratio = if s > 0.0 { target / s - 1.0 } else { 1.0 };
                inner.0 + sign * (reach * ratio).clamp(0.1 * reach, reach)
            }
        }
    }
}

/// `local` (the local uncertainty of the likelihood `spec` at its optimum `x`) with
/// every parameter's `ci95` found on the likelihood (module documentation), its
/// `box_share` and label read from it, and the local interval kept as `local_ci95`.
pub fn with_likelihood_intervals(
    spec: &FitSpec,
    samples: usize,
    x: &[f64],
    cost: f64,
    mut local: LocalUncertainty,
    trf: &TrfOptions,
) -> LocalUncertainty {
    let n = x.len();
    let coarse = super::likelihood::coarse(trf);
    let sides: Vec<(usize, bool)> = (0..n).flat_map(|j| [(j, false), (j, true)]).collect();
    let ends: Vec<IntervalEnd> = sides
        .par_iter()
        .map(|&(j, upper)| {
            let p = &local.parameters[j];
            let guess = p.local_ci95.map(|ci| ci[upper as usize]);
            let slopes: Vec<f64> = (0..n)
                .filter(|&k| k != j)
                .map(|k| local.regression_slope(k, j).unwrap_or(0.0))
                .collect();
            interval_end(spec, samples, x, cost, j, upper, guess, &slopes, &coarse)
        })
        .collect();
    for (j, p) in local.parameters.iter_mut().enumerate() {
        let (lo, hi) = (ends[2 * j], ends[2 * j + 1]);
        p.set_interval([lo.value, hi.value], [lo.at_bound, hi.at_bound]);
    }
    local
}
