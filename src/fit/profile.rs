//! Profile likelihood of each free parameter: fix it on a grid across its box, refit the
//! others, and read the 95 % likelihood-ratio interval off the profile of the cost
//! (Raue et al., "Structural and practical identifiability analysis of partially
//! observed dynamical models by exploiting the profile likelihood", Bioinformatics 25,
//! 2009; as Data2Dynamics and pyPESTO compute it, pointwise).
//!
//! For a visit the cost is its likelihood ([`super::likelihood`], `docs/likelihood.md`):
//! ½‖r‖² = −ln L + const with every residual divided by its noise SD (the waveform SDs
//! as settled at the optimum, the stated ones as given), so the 95 % region of one
//! parameter is Δcost ≤ ½·χ²₁(0.95) = 1.92, the same likelihood the local intervals
//! ([`super::uncertainty`]) read to second order. A cost that is no likelihood (the
//! thesis' costs) is read with one noise level σ̂² = 2ĉ/(m − n) at the estimate (ĉ its
//! cost, m residuals, n free parameters): Δcost ≤ ½·χ²₁(0.95)·σ̂².
//!
//! Each side of the estimate is walked outward from it, every refit starting from its
//! neighbour's solution, on a grid refined near the estimate: eight even steps out to
//! three local 95 % half-widths (1.96·se from the Jacobian), then
//! five steps growing quadratically to the bound; where the local half-width is unknown
//! or that far reaches the bound, thirteen quadratic steps θ̂ + (bound − θ̂)·(i/13)². A
//! crossing of the threshold is interpolated linearly in √(cost − reference), which is
//! exact where the profile is a parabola. A parameter is
//! * `identifiable` when the profile rises above the threshold on both sides,
//! * `practically_non_identifiable` when it stays below the threshold up to a bound on a
//!   side (that side of the interval is the bound), and
//! * `structurally_non_identifiable` when the profile is flat: it rises by less than
//!   1/1000 of the threshold at every point where the other parameters are free to
//!   compensate (none of them on a bound of its box).

use super::cost::CostFunction;
use super::determination::{Determination, determination};
use super::estimate::fit_from;
use super::problem::{FitSpec, JacobianMethod};
use super::trf::TrfOptions;
use super::uncertainty::{at_bound, local_uncertainty};
use crate::model::ParamName;
use crate::progress::Progress;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use statrs::distribution::{ChiSquared, ContinuousCDF};

/// Grid points on each side of the estimate.
pub const POINTS_PER_SIDE: usize = 13;

/// Of them, the even steps out to three local half-widths.
const INNER_POINTS: usize = 8;

/// The values one side of the profile visits, from the estimate outward: see the module
/// documentation. `half_width` is the local 95 % half-width, when known.
fn side_grid(estimate: f64, bound: f64, half_width: Option<f64>) -> Vec<f64> {
    let span = bound - estimate;
    let quadratic = |from: f64, count: usize| -> Vec<f64> {
        (1..=count)
            .map(|i| from + (bound - from) * (i as f64 / count as f64).powi(2))
            .collect()
    };
    match half_width {
        Some(w) if w > 0.0 && 3.0 * w < span.abs() => {
            let reach = 3.0 * w * span.signum();
            let mut grid: Vec<f64> = (1..=INNER_POINTS)
                .map(|i| estimate + reach * i as f64 / INNER_POINTS as f64)
                .collect();
            grid.extend(quadratic(estimate + reach, POINTS_PER_SIDE - INNER_POINTS));
            grid
        }
        _ => quadratic(estimate, POINTS_PER_SIDE),
    }
}

/// A profile rising less than this fraction of the threshold is flat.
pub const FLAT_FRACTION: f64 = 1e-3;

/// What the profile says about a parameter.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Identifiability {
    /// The profile crosses the threshold on both sides.
    Identifiable,
    /// The 95 % interval reaches a bound on at least one side.
    PracticallyNonIdentifiable,
    /// The profile is flat across the box.
    StructurallyNonIdentifiable,
}

/// One point of a profile.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ProfilePoint {
    /// The fixed value of the profiled parameter.
    pub value: f64,
    /// The cost of the refit of the others (infinite when it failed; null in JSON).
    pub cost: Option<f64>,
    /// Whether the refit stopped on a tolerance.
    pub converged: bool,
    /// The refitted other free parameters, in the order of `others`.
    pub others: Vec<f64>,
    /// Whether one of them ended on a bound of its box (where it can no longer
    /// compensate, so the profile may rise because of the box, not the data).
    pub others_at_bound: bool,
}

/// The profile of one parameter.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ParameterProfile {
    /// The parameter.
    pub name: ParamName,
    /// Its estimate.
    pub estimate: f64,
    /// Its box.
    pub bounds: [f64; 2],
    /// The other free parameters, refitted at each point.
    pub others: Vec<ParamName>,
    /// The points in increasing value, the estimate included.
    pub points: Vec<ProfilePoint>,
    /// 95 % likelihood-ratio interval; a side is the bound when the profile does not
    /// cross the threshold before it.
    pub ci95: [f64; 2],
    /// Whether each side of `ci95` is a bound rather than a crossing.
    pub ci95_at_bound: [bool; 2],
    /// The verdict.
    pub identifiability: Identifiability,
    /// How well the data determine the parameter, by the rule of
    /// [`super::determination`] read on `ci95`: not determined when the profile is flat
    /// or its interval reaches both bounds.
    #[serde(default = "not_determined")]
    pub determination: Determination,
}

/// The determination a stored profile without one is read with: not determined.
fn not_determined() -> Determination {
    Determination::NotDetermined
}

/// The profiles of every free parameter of one fit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Profiles {
    /// Cost at the estimate ĉ.
    pub cost: f64,
    /// The lowest cost seen, estimate and profiles: the reference of the threshold. Lower
    /// than `cost` when a profile found a better point than the estimate.
    pub reference_cost: f64,
    /// The noise variance the cost is read with: 1 for a likelihood (its residuals are
    /// divided by their SDs), σ̂² = 2ĉ/(m − n) otherwise.
    pub sigma2: f64,
    /// χ²₁(0.95) = 3.841.
    pub chi2_quantile: f64,
    /// The threshold on the cost: reference + ½·χ²₁(0.95)·σ̂².
    pub threshold: f64,
    /// Per free parameter.
    pub parameters: Vec<ParameterProfile>,
}

/// Why profiles could not be computed.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ProfileError {
    /// The estimate cannot be evaluated.
    #[error("the model at the estimate cannot be simulated")]
    Estimate,
    /// No degrees of freedom.
    #[error("{residuals} residuals for {free} free parameters leave no noise estimate")]
    NoDegreesOfFreedom {
        /// Residuals, m.
        residuals: usize,
        /// Free parameters, n.
        free: usize,
    },
    /// The caller stopped the computation.
    #[error("the profile computation was cancelled")]
    Cancelled,
}

/// Points a profile computation fits: [`POINTS_PER_SIDE`] on each side of every free
/// parameter.
pub fn planned_points(free: usize) -> usize {
    2 * POINTS_PER_SIDE * free
}

/// Profiles of every free parameter of `spec` around the estimate `x` (in `spec.free`
/// order), one tick of `progress` per refit; once it is cancelled the computation stops
/// with [`ProfileError::Cancelled`].
pub fn profiles(
    spec: &FitSpec,
    samples: usize,
    x: &[f64],
    trf: &TrfOptions,
    progress: &Progress,
) -> Result<Profiles, ProfileError> {
    let n = spec.free.len();
    let residuals = residuals_at(spec, samples, x)?;
    let m = residuals.len();
    if m <= n {
        return Err(ProfileError::NoDegreesOfFreedom {
            residuals: m,
            free: n,
        });
    }
    let cost = 0.5 * residuals.norm_squared();
    let sigma2 = match spec.cost {
        CostFunction::Likelihood(_) => 1.0,
        _ => 2.0 * cost / (m - n) as f64,
    };
    let chi2_quantile = ChiSquared::new(1.0)
        .expect("one degree of freedom")
        .inverse_cdf(0.95);
    let half_widths = local_half_widths(spec, samples, x);
    let sides = walk_sides(spec, samples, x, &half_widths, trf, progress);
    if progress.cancelled() {
        return Err(ProfileError::Cancelled);
    }
    let reference_cost = sides
        .iter()
        .flatten()
        .filter_map(|p| p.cost)
        .fold(cost, f64::min);
    let delta = 0.5 * chi2_quantile * sigma2;
    let threshold = reference_cost + delta;
    let parameters = (0..n)
        .map(|j| {
            let walked = (&sides[2 * j][..], &sides[2 * j + 1][..]);
            parameter_profile(spec, x, j, cost, walked, (reference_cost, delta))
        })
        .collect();
    Ok(Profiles {
        cost,
        reference_cost,
        sigma2,
        chi2_quantile,
        threshold,
        parameters,
    })
}

/// The residuals of `spec` at the estimate `x` (each divided by its noise SD for a
/// likelihood).
fn residuals_at(
    spec: &FitSpec,
    samples: usize,
    x: &[f64],
) -> Result<nalgebra::DVector<f64>, ProfileError> {
    let problem = super::problem::FitProblem::new(spec, samples, JacobianMethod::Exact);
    use super::trf::LeastSquaresProblem;
    problem
        .residuals(&nalgebra::DVector::from_column_slice(x))
        .ok_or(ProfileError::Estimate)
}

/// The local 95 % half-width 1.96·se of each free parameter at `x`, in its units, where
/// known: they place the inner grid; without them the grid is quadratic.
fn local_half_widths(spec: &FitSpec, samples: usize, x: &[f64]) -> Vec<Option<f64>> {
    match local_uncertainty(spec, samples, x) {
        Ok(u) => u
            .parameters
            .iter()
            .map(|p| p.se.map(|se| 1.96 * se).filter(|w| w.is_finite()))
            .collect(),
        Err(_) => vec![None; spec.free.len()],
    }
}

/// The walked points of every free parameter's two sides, lower then upper for each
/// parameter in turn: the walks are independent, so they run on the rayon pool.
fn walk_sides(
    spec: &FitSpec,
    samples: usize,
    x: &[f64],
    half_widths: &[Option<f64>],
    trf: &TrfOptions,
    progress: &Progress,
) -> Vec<Vec<ProfilePoint>> {
    let n = spec.free.len();
    let walks: Vec<(usize, bool)> = (0..n).flat_map(|j| [(j, false), (j, true)]).collect();
    walks
        .par_iter()
        .map(|&(j, upper)| {
            walk(spec, samples, x, j, upper, half_widths[j], trf, &|| {
                progress.tick()
            })
        })
        .collect()
}

/// The profile of free parameter `j` from its walked (`lower`, `upper`) sides around
/// the estimate `x` of cost `cost`: its points, its 95 % interval where the profile
/// rises `delta` above `reference_cost`, and the verdicts read off them.
fn parameter_profile(
    spec: &FitSpec,
    x: &[f64],
    j: usize,
    cost: f64,
    (lower, upper): (&[ProfilePoint], &[ProfilePoint]),
    (reference_cost, delta): (f64, f64),
) -> ParameterProfile {
    let n = spec.free.len();
    let b = &spec.free[j];
    let others: Vec<usize> = (0..n).filter(|&k| k != j).collect();
    let centre = ProfilePoint {
        value: x[j],
        cost: Some(cost),
        converged: true,
        others: others.iter().map(|&k| x[k]).collect(),
        others_at_bound: false,
    };
    let lo = crossing(x[j], cost, lower, reference_cost, delta);
    let hi = crossing(x[j], cost, upper, reference_cost, delta);
    let rise = lower
        .iter()
        .chain(upper)
        .filter(|p| !p.others_at_bound)
        .filter_map(|p| p.cost)
        .fold(0.0f64, |r, c| r.max(c - reference_cost));
    let identifiability = if rise < FLAT_FRACTION * delta {
        Identifiability::StructurallyNonIdentifiable
    } else if lo.is_none() || hi.is_none() {
        Identifiability::PracticallyNonIdentifiable
    } else {
        Identifiability::Identifiable
    };
    let mut points: Vec<ProfilePoint> = lower.iter().rev().cloned().collect();
    points.push(centre);
    points.extend(upper.iter().cloned());
    let ci95 = [lo.unwrap_or(b.lower), hi.unwrap_or(b.upper)];
    let determination = match identifiability {
        Identifiability::StructurallyNonIdentifiable => Determination::NotDetermined,
        _ if lo.is_none() && hi.is_none() => Determination::NotDetermined,
        _ => determination(
            b,
            at_bound(b, x[j]),
            true,
            Some(ci95),
            [lo.is_none(), hi.is_none()],
        ),
    };
    ParameterProfile {
        name: b.name,
        estimate: x[j],
        bounds: [b.lower, b.upper],
        others: others.iter().map(|&k| spec.free[k].name).collect(),
        points,
        ci95,
        ci95_at_bound: [lo.is_none(), hi.is_none()],
        identifiability,
        determination,
    }
}

/// Walk parameter `j` from the estimate to its lower (or `upper`) bound, refitting the
/// others from the previous point's solution; `tick` after each point, stop when it
/// returns false.
#[allow(clippy::too_many_arguments)]
fn walk(
    spec: &FitSpec,
    samples: usize,
    x: &[f64],
    j: usize,
    upper: bool,
    half_width: Option<f64>,
    trf: &TrfOptions,
    tick: &dyn Fn() -> bool,
) -> Vec<ProfilePoint> {
    let b = &spec.free[j];
    let bound = if upper { b.upper } else { b.lower };
    let mut start: Vec<f64> = (0..x.len()).filter(|&k| k != j).map(|k| x[k]).collect();
    let mut out = Vec::with_capacity(POINTS_PER_SIDE);
    for value in side_grid(x[j], bound, half_width) {
        let point = fixed_point(spec, samples, x, j, value, &start, trf);
        if point.cost.is_some() && !point.others.is_empty() {
            start = point.others.clone();
        }
        out.push(point);
        if !tick() {
            break;
        }
    }
    out
}

/// The profile at one point: parameter `j` of the optimum `x` fixed at `value`, the
/// other free parameters refitted from `start` (in `spec.free` order without `j`).
pub fn fixed_point(
    spec: &FitSpec,
    samples: usize,
    x: &[f64],
    j: usize,
    value: f64,
    start: &[f64],
    trf: &TrfOptions,
) -> ProfilePoint {
    let mut reduced = spec.clone();
    reduced.free.remove(j);
    let mut full = x.to_vec();
    full[j] = value;
    reduced.base = spec.params_at(&full);
    if reduced.free.is_empty() {
        let problem = super::problem::FitProblem::new(&reduced, samples, JacobianMethod::Exact);
        use super::trf::LeastSquaresProblem;
        let cost = problem
            .residuals(&nalgebra::DVector::zeros(0))
            .map(|r| 0.5 * r.norm_squared());
        return ProfilePoint {
            value,
            cost,
            converged: cost.is_some(),
            others: Vec::new(),
            others_at_bound: false,
        };
    }
    let (fit, _) = fit_from(&reduced, samples, start, trf, JacobianMethod::Exact, 0);
    let others_at_bound = reduced
        .free
        .iter()
        .zip(&fit.x)
        .any(|(b, v)| at_bound(b, *v).is_some());
    ProfilePoint {
        value,
        cost: fit.cost.is_finite().then_some(fit.cost),
        converged: fit.termination.is_some_and(|t| t.converged()),
        others: fit.x,
        others_at_bound,
    }
}

/// Where the profile, walked outward from (value, cost) through `side`, first rises
/// more than `delta` above `reference`, interpolating √(cost − reference) linearly
/// between the two points around the crossing.
fn crossing(
    value: f64,
    cost: f64,
    side: &[ProfilePoint],
    reference: f64,
    delta: f64,
) -> Option<f64> {
    let root = |c: f64| (c - reference).max(0.0).sqrt();
    let target = delta.sqrt();
    let mut previous = (value, root(cost));
    for p in side {
        let Some(c) = p.cost else { continue };
        let s = root(c);
        if s > target {
            let (v0, s0) = previous;
            let t = if s > s0 {
                (target - s0) / (s - s0)
            } else {
                1.0
            };
            return Some(v0 + t.clamp(0.0, 1.0) * (p.value - v0));
        }
        previous = (p.value, s);
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_grid_is_even_near_the_estimate_and_reaches_the_bound() {
        let g = side_grid(1.0, 2.0, Some(0.01));
        assert_eq!(g.len(), POINTS_PER_SIDE);
        approx::assert_relative_eq!(g[0], 1.00375, max_relative = 1e-12);
        approx::assert_relative_eq!(g[INNER_POINTS - 1], 1.03, max_relative = 1e-12);
        assert_eq!(*g.last().unwrap(), 2.0);
        assert!(g.windows(2).all(|w| w[0] < w[1]));
        let down = side_grid(1.0, 0.5, None);
        assert_eq!(down.len(), POINTS_PER_SIDE);
        assert!(down.windows(2).all(|w| w[0] > w[1]));
        assert_eq!(*down.last().unwrap(), 0.5);
    }

    /// A parabolic profile c = c₀ + (v − v₀)² crosses c₀ + Δ at v₀ ± √Δ exactly, however
    /// coarse the grid.
    #[test]
    fn a_parabolic_crossing_is_exact_on_a_coarse_grid() {
        let point = |v: f64| ProfilePoint {
            value: v,
            cost: Some(2.0 + (v - 1.0).powi(2)),
            converged: true,
            others: vec![],
            others_at_bound: false,
        };
        let side = [point(1.7), point(3.0)];
        let c = crossing(1.0, 2.0, &side, 2.0, 0.25).unwrap();
        approx::assert_relative_eq!(c, 1.5, max_relative = 1e-12);
        assert!(crossing(1.0, 2.0, &side[..1], 2.0, 1.0).is_none());
    }
}
