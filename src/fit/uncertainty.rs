//! How sure an estimate is, under the visit's likelihood ([`super::likelihood`],
//! `docs/likelihood.md`): local standard errors and 95 % intervals from the curvature
//! of the negative log-likelihood at its optimum, the conditioning of the scaled
//! sensitivity matrix, the locally identifiable subset, whether an estimate sits on its
//! box, and the label of how well the data determine each parameter
//! ([`super::determination`]).
//!
//! With every residual divided by its noise SD (the cost [`CostFunction::Likelihood`]),
//! the observed information is JᵀJ and the covariance of the estimate is
//! Cov(θ̂) = (JᵀJ)⁻¹ (Seber & Wild, *Nonlinear Regression*, ch. 2; Bates & Watts ch. 2),
//! computed through the SVD of the scaled Jacobian J_s = J·diag(|θ̂|) (columns ∂r/∂ln θ)
//! as V·diag(1/sᵢ²)·Vᵀ, dropping singular values below [`RANK_TOLERANCE`]·s_max (a
//! pseudo-inverse). A cost that is no likelihood (the thesis' costs) is read the
//! textbook way, with one noise level σ̂² = 2·cost/(m − n) for every residual:
//! σ̂²·(JᵀJ)⁻¹.
//!
//! **Intervals stay inside the box.** Each parameter's interval is computed on the
//! logit of its box, φ = ln((θ − lo)/(hi − θ)), where the delta method gives
//! se_φ = se_θ / (dθ/dφ) with dθ/dφ = (θ − lo)(hi − θ)/(hi − lo), as φ̂ ± z₀.₉₇₅·se_φ,
//! and mapped back. Far inside the box this is the familiar θ̂ ± 1.96·se; towards a
//! bound the interval grows on the open side and cannot cross the bound. An estimate on
//! a bound (within [`AT_BOUND_FRACTION`]) is read from a point that fraction inside.
//!
//! **Assumptions** (written in the API documentation too): the model is correct at the
//! estimate, the residuals are independent with the likelihood's SDs, and the negative
//! log-likelihood is close to quadratic in φ over the interval. Real waveform residuals
//! are correlated in time, so on measured beats the intervals are local and optimistic:
//! the profile likelihood is the check. Their coverage on independently simulated data
//! with independent noise is measured by the test suite, not assumed.
//!
//! Identifiability: a parameter whose column of J_s is (nearly) a combination of the
//! others cannot be told apart from them by these data. Column-pivoted QR
//! (Businger–Golub: at each step the column with the largest remaining norm) orders the
//! columns from most to least independent; the first *rank* of them form the locally
//! identifiable subset, where the rank counts singular values above the tolerance. The
//! rest are listed as not locally identifiable, get no standard error and are not
//! determined.

use super::cost::{CostFunction, residual_jacobian};
use super::determination::{Determination, box_share, determination, with_curvature};
use super::likelihood;
use super::problem::{Bound, FitSpec};
use crate::model::{ParamName, SolveError, simulate};
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

/// Singular values of the scaled Jacobian below this fraction of the largest are taken
/// as zero. The exact Jacobian agrees with refined differences to about 1e-6 relative at
/// the integrator's tolerances (rtol 1e-7), so smaller singular values cannot be told
/// from that error.
pub const RANK_TOLERANCE: f64 = 1e-6;

/// A parameter within this fraction of its box's width from a bound is reported at that
/// bound.
pub const AT_BOUND_FRACTION: f64 = 0.005;

/// The two-sided 95 % quantile of the standard normal distribution.
pub const Z_95: f64 = 1.959_963_984_540_054;

/// Which bound an estimate sits on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BoundSide {
    /// The lower bound.
    Lower,
    /// The upper bound.
    Upper,
}

/// Whether `value` is within [`AT_BOUND_FRACTION`] of the range from a bound of `b`.
pub fn at_bound(b: &Bound, value: f64) -> Option<BoundSide> {
    let margin = AT_BOUND_FRACTION * (b.upper - b.lower);
    if value <= b.lower + margin {
        Some(BoundSide::Lower)
    } else if value >= b.upper - margin {
        Some(BoundSide::Upper)
    } else {
        None
    }
}

/// The 95 % interval of a parameter of box `b` estimated at `value` with standard error
/// `se`, computed on the logit of the box (see the module documentation).
pub fn logit_interval(b: &Bound, value: f64, se: f64) -> [f64; 2] {
    let width = b.upper - b.lower;
    let inside = AT_BOUND_FRACTION * width;
    let v = value.clamp(b.lower + inside, b.upper - inside);
    let slope = (v - b.lower) * (b.upper - v) / width;
    let phi = ((v - b.lower) / (b.upper - v)).ln();
    let half = Z_95 * se / slope;
    let back = |phi: f64| b.lower + width / (1.0 + (-phi).exp());
    [back(phi - half), back(phi + half)]
}

/// What the data say about one free parameter.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(from = "StoredParameter")]
pub struct ParameterUncertainty {
    /// The parameter.
    pub name: ParamName,
    /// The estimate.
    pub estimate: f64,
    /// Lower and upper bound of the fit's box.
    pub bounds: [f64; 2],
    /// The bound the estimate sits on (within 0.5 % of the range), if any: then the value
    /// is the edge of the box, not a measurement.
    pub at_bound: Option<BoundSide>,
    /// Whether the parameter is in the locally identifiable subset (column-pivoted QR
    /// of the scaled Jacobian: the local rank).
    pub locally_identifiable: bool,
    /// Local standard error (delta method), in the parameter's unit; `None` when not
    /// locally identifiable.
    pub se: Option<f64>,
    /// se/|estimate|.
    pub relative_se: Option<f64>,
    /// 95 % interval, always inside the box: for a visit the likelihood-ratio interval
    /// (where the profile of the likelihood rises 1.92 above the optimum,
    /// [`super::interval`]), else `local_ci95`. `None` when there is neither.
    pub ci95: Option<[f64; 2]>,
    /// Whether each end of `ci95` is the bound: the likelihood stays within 1.92 of the
    /// optimum up to the box.
    pub ci95_at_bound: [bool; 2],
    /// How `ci95` was found.
    pub interval: IntervalMethod,
    /// The local 95 % interval: the likelihood read to second order at the optimum, on
    /// the logit of the box (so inside it); `None` when not locally identifiable.
    pub local_ci95: Option<[f64; 2]>,
    /// The share of the box `ci95` covers (log scale for boxes spanning a decade).
    pub box_share: Option<f64>,
    /// How well the data determine the parameter.
    pub determination: Determination,
}

/// The scale local intervals are computed on before they are mapped back.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum IntervalScale {
    /// The parameter itself (reports stored before the logit existed).
    #[default]
    Linear,
    /// The logit of the box, ln((θ − lo)/(hi − θ)): the interval stays inside the box.
    LogitOfBox,
}

/// How a parameter's 95 % interval was found.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum IntervalMethod {
    /// Local: the curvature of the likelihood at the optimum, on the logit of the box.
    #[default]
    Local,
    /// Likelihood ratio: each end where the profile rises ½·χ²₁(0.95) above the optimum.
    LikelihoodRatio,
}

impl ParameterUncertainty {
    /// Take `ci` (with which ends are bounds) as the interval, found on the likelihood,
    /// and read the share of the box and the label from it.
    pub fn set_interval(&mut self, ci: [f64; 2], at_bound: [bool; 2]) {
        let b = self.bound();
        self.ci95 = Some(ci);
        self.ci95_at_bound = at_bound;
        self.interval = IntervalMethod::LikelihoodRatio;
        self.box_share = Some(box_share(&b, ci));
        self.determination = with_curvature(
            determination(
                &b,
                self.at_bound,
                self.locally_identifiable,
                Some(ci),
                at_bound,
            ),
            ci,
            self.local_ci95,
        );
    }

    /// The parameter's box as a [`Bound`].
    pub fn bound(&self) -> Bound {
        Bound {
            name: self.name,
            lower: self.bounds[0],
            upper: self.bounds[1],
        }
    }
}

/// A parameter's uncertainty as stored, by this version or an earlier one (which named
/// the local rank `identifiable` and had no label): the label is then derived from the
/// stored interval by the same rule.
#[derive(Deserialize)]
struct StoredParameter {
    name: ParamName,
    estimate: f64,
    bounds: [f64; 2],
    at_bound: Option<BoundSide>,
    #[serde(alias = "identifiable")]
    locally_identifiable: bool,
    se: Option<f64>,
    relative_se: Option<f64>,
    ci95: Option<[f64; 2]>,
    #[serde(default)]
    ci95_at_bound: [bool; 2],
    #[serde(default)]
    interval: IntervalMethod,
    #[serde(default)]
    local_ci95: Option<[f64; 2]>,
    #[serde(default)]
    box_share: Option<f64>,
    #[serde(default)]
    determination: Option<Determination>,
}

impl From<StoredParameter> for ParameterUncertainty {
    fn from(s: StoredParameter) -> Self {
        let b = Bound {
            name: s.name,
            lower: s.bounds[0],
            upper: s.bounds[1],
        };
        ParameterUncertainty {
            box_share: s.box_share.or(s.ci95.map(|ci| box_share(&b, ci))),
            determination: s.determination.unwrap_or_else(|| {
                determination(
                    &b,
                    s.at_bound,
                    s.locally_identifiable,
                    s.ci95,
                    s.ci95_at_bound,
                )
            }),
            name: s.name,
            estimate: s.estimate,
            bounds: s.bounds,
            at_bound: s.at_bound,
            locally_identifiable: s.locally_identifiable,
            se: s.se,
            relative_se: s.relative_se,
            ci95: s.ci95,
            ci95_at_bound: s.ci95_at_bound,
            interval: s.interval,
            local_ci95: s.local_ci95,
        }
    }
}

/// The local uncertainty of an estimate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LocalUncertainty {
    /// Residuals m.
    pub residuals: usize,
    /// Free parameters n.
    pub free: usize,
    /// The noise standard deviation of each residual group, in the data's units (the
    /// cost's scaled units for a cost that is no likelihood); empty when there are no
    /// more residuals than free parameters (no standard errors either).
    pub noise: Vec<GroupNoise>,
    /// z₀.₉₇₅ = 1.96, the quantile of the intervals (on the logit scale).
    #[serde(default = "z_95")]
    pub quantile: f64,
    /// The scale the local intervals are computed on.
    #[serde(default)]
    pub interval_scale: IntervalScale,
    /// Singular values of the scaled Jacobian J·diag(|θ̂|), largest first.
    pub singular_values: Vec<f64>,
    /// s_max/s_min; `None` (infinite) when the scaled Jacobian is rank-deficient.
    pub condition_number: Option<f64>,
    /// Singular values above [`RANK_TOLERANCE`]·s_max.
    pub rank: usize,
    /// Whether rank < n: some parameters cannot be told apart by these data.
    pub rank_deficient: bool,
    /// Free parameters in the order of column-pivoted QR, most independent first.
    pub pivot_order: Vec<ParamName>,
    /// The locally identifiable subset (the first `rank` of `pivot_order`).
    #[serde(alias = "identifiable")]
    pub locally_identifiable: Vec<ParamName>,
    /// The rest.
    #[serde(alias = "not_identifiable")]
    pub not_locally_identifiable: Vec<ParamName>,
    /// Correlation matrix of the estimates, rows and columns in the order of `parameters`;
    /// `None` entries for parameters that are not locally identifiable.
    pub correlation: Vec<Vec<Option<f64>>>,
    /// Per free parameter.
    pub parameters: Vec<ParameterUncertainty>,
}

fn z_95() -> f64 {
    Z_95
}

impl LocalUncertainty {
    /// `base` with the free parameters at the point the uncertainty is centred on (the
    /// likelihood's optimum).
    pub fn centre(&self, base: &crate::model::Params) -> crate::model::Params {
        let mut p = *base;
        for u in &self.parameters {
            p.set(u.name, u.estimate);
        }
        p
    }

    /// The local regression slope of free parameter `k` on free parameter `j` (indices
    /// into `parameters`): Cov(θ_k, θ_j)/Var(θ_j), how far θ_k moves with θ_j along the
    /// likelihood's valley; `None` without standard errors.
    pub fn regression_slope(&self, k: usize, j: usize) -> Option<f64> {
        let rho = self.correlation.get(k)?.get(j).copied().flatten()?;
        Some(rho * self.parameters[k].se? / self.parameters[j].se?)
    }

    /// The uncertainty of parameter `name`, if it was free.
    pub fn parameter(&self, name: ParamName) -> Option<&ParameterUncertainty> {
        self.parameters.iter().find(|p| p.name == name)
    }
}

/// The noise level of one group of residuals.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GroupNoise {
    /// `pressure`, `flow`, `sbp`, `dbp`, `sv`, `mvp`, or `residuals` for a cost that is
    /// no likelihood.
    pub group: String,
    /// Residuals in the group.
    pub residuals: usize,
    /// Noise standard deviation, in the data's units (mmHg, mL/s, mL; the cost's scaled
    /// units for `residuals`).
    pub sd: f64,
    /// Whether `sd` was stated with the data (a measurement error, or the MVP
    /// assumption) rather than estimated from the residuals.
    pub stated: bool,
}

/// Why the uncertainty could not be computed.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum UncertaintyError {
    /// The model at the estimate could not be simulated with sensitivities.
    #[error("the model at the estimate cannot be differentiated: {0}")]
    Simulation(#[from] SolveError),
    /// Exact derivatives are unavailable (a free period).
    #[error("no exact Jacobian for these free parameters")]
    NoJacobian,
}

/// The local uncertainty of `spec` at the free-parameter vector `x` (in `spec.free`
/// order), with `samples` waveform samples (0 for index-only costs).
pub fn local_uncertainty(
    spec: &FitSpec,
    samples: usize,
    x: &[f64],
) -> Result<LocalUncertainty, UncertaintyError> {
    if spec.free.iter().any(|b| b.name == ParamName::Period) {
        return Err(UncertaintyError::NoJacobian);
    }
    let mut options = spec.simulation_options(if samples == 0 { 200 } else { samples });
    options.sensitivities = spec.free.iter().map(|b| b.name).collect();
    let sim = simulate(spec.circulation, &spec.params_at(x), &options)?;
    let r = super::cost::residuals(&spec.cost, &spec.scales, &spec.target, &sim);
    let jac =
        residual_jacobian(&spec.cost, &spec.scales, &sim).ok_or(UncertaintyError::NoJacobian)?;
    let noise = match spec.cost {
        CostFunction::Likelihood(levels) => Some(
            likelihood::groups(&levels, spec.circulation)
                .into_iter()
                .map(|(group, sd, stated)| GroupNoise {
                    group: group.to_string(),
                    residuals: if stated { 1 } else { samples },
                    sd,
                    stated,
                })
                .collect(),
        ),
        _ => None,
    };
    Ok(from_jacobian(
        &spec.free,
        x,
        &DVector::from_vec(r),
        &jac,
        noise,
    ))
}

/// [`local_uncertainty`] from residuals `r` and Jacobian `jac` at `x`. With `noise` the
/// residuals are a likelihood's (each divided by its SD, the groups given); without it
/// every residual has one noise level, estimated as σ̂² = ‖r‖²/(m − n), and with no more
/// residuals than free parameters there is none: the rank and the locally identifiable
/// subset are still reported, the standard errors are not.
pub fn from_jacobian(
    free: &[Bound],
    x: &[f64],
    r: &DVector<f64>,
    jac: &DMatrix<f64>,
    noise: Option<Vec<GroupNoise>>,
) -> LocalUncertainty {
    let (m, n) = (jac.nrows(), jac.ncols());
    let (noise, variance) = match noise {
        Some(groups) => (groups, Some(1.0)),
        None if m > n => {
            let sigma2 = r.norm_squared() / (m - n) as f64;
            let group = GroupNoise {
                group: "residuals".into(),
                residuals: m,
                sd: sigma2.sqrt(),
                stated: false,
            };
            (vec![group], Some(sigma2))
        }
        None => (Vec::new(), None),
    };
    let scale: Vec<f64> = x.iter().map(|v| v.abs().max(f64::MIN_POSITIVE)).collect();
    let scaled = DMatrix::from_fn(m, n, |i, j| jac[(i, j)] * scale[j]);
    let svd = scaled.clone().svd(false, true);
    let mut order: Vec<usize> = (0..svd.singular_values.len()).collect();
    order.sort_by(|&a, &b| svd.singular_values[b].total_cmp(&svd.singular_values[a]));
    let singular_values: Vec<f64> = order.iter().map(|&i| svd.singular_values[i]).collect();
    let s_max = singular_values.first().copied().unwrap_or(0.0);
    let cutoff = RANK_TOLERANCE * s_max;
    let rank = singular_values.iter().filter(|&&s| s > cutoff).count();
    let v_t = svd.v_t.expect("V was requested");
    // Cov_s = σ²·V·diag(1/s²)·Vᵀ over the kept singular values.
    let mut cov_scaled = DMatrix::<f64>::zeros(n, n);
    for &i in order.iter().take(rank) {
        let v = v_t.row(i).transpose();
        cov_scaled += (&v * v.transpose()) / svd.singular_values[i].powi(2);
    }
    cov_scaled *= variance.unwrap_or(0.0);
    let pivots = pivoted_columns(&scaled);
    let identifiable_idx: Vec<usize> = pivots.iter().take(rank).copied().collect();
    let is_identifiable = |j: usize| identifiable_idx.contains(&j);
    let var = |j: usize| cov_scaled[(j, j)] * scale[j] * scale[j];
    let parameters = free
        .iter()
        .enumerate()
        .map(|(j, b)| {
            let se = (is_identifiable(j) && variance.is_some()).then(|| var(j).max(0.0).sqrt());
            parameter(b, x[j], is_identifiable(j), se)
        })
        .collect();
    let correlation = (0..n)
        .map(|a| {
            (0..n)
                .map(|b| {
                    (variance.is_some() && is_identifiable(a) && is_identifiable(b)).then(|| {
                        cov_scaled[(a, b)] / (cov_scaled[(a, a)] * cov_scaled[(b, b)]).sqrt()
                    })
                })
                .collect()
        })
        .collect();
    let s_min = singular_values.last().copied().unwrap_or(0.0);
    LocalUncertainty {
        residuals: m,
        free: n,
        noise,
        quantile: Z_95,
        interval_scale: IntervalScale::LogitOfBox,
        condition_number: (rank == n && s_min > 0.0).then(|| s_max / s_min),
        singular_values,
        rank,
        rank_deficient: rank < n,
        pivot_order: pivots.iter().map(|&j| free[j].name).collect(),
        locally_identifiable: identifiable_idx.iter().map(|&j| free[j].name).collect(),
        not_locally_identifiable: pivots.iter().skip(rank).map(|&j| free[j].name).collect(),
        correlation,
        parameters,
    }
}

/// One parameter's report from its box, estimate, local rank and standard error.
fn parameter(
    b: &Bound,
    estimate: f64,
    locally_identifiable: bool,
    se: Option<f64>,
) -> ParameterUncertainty {
    let at_bound = at_bound(b, estimate);
    let ci95 = se.map(|s| logit_interval(b, estimate, s));
    ParameterUncertainty {
        name: b.name,
        estimate,
        bounds: [b.lower, b.upper],
        at_bound,
        locally_identifiable,
        se,
        relative_se: se.map(|s| s / estimate.abs()),
        box_share: ci95.map(|ci| box_share(b, ci)),
        determination: determination(b, at_bound, locally_identifiable, ci95, [false; 2]),
        ci95,
        ci95_at_bound: [false; 2],
        interval: IntervalMethod::Local,
        local_ci95: ci95,
    }
}

/// Column order of Businger–Golub column-pivoted QR: at each step the column with the
/// largest norm after projecting out the columns already chosen (modified Gram–Schmidt,
/// orthogonalised twice for accuracy at n ≤ 10).
fn pivoted_columns(a: &DMatrix<f64>) -> Vec<usize> {
    let n = a.ncols();
    let mut residual: Vec<DVector<f64>> = (0..n).map(|j| a.column(j).into_owned()).collect();
    let mut basis: Vec<DVector<f64>> = Vec::new();
    let mut order = Vec::with_capacity(n);
    let mut left: Vec<usize> = (0..n).collect();
    while !left.is_empty() {
        let (pos, &j) = left
            .iter()
            .enumerate()
            .max_by(|a, b| residual[*a.1].norm().total_cmp(&residual[*b.1].norm()))
            .expect("columns left");
        left.remove(pos);
        order.push(j);
        let norm = residual[j].norm();
        if norm == 0.0 || basis.len() == a.nrows() {
            order.append(&mut left);
            break;
        }
        let q = &residual[j] / norm;
        for &k in &left {
            for _ in 0..2 {
                let c = q.dot(&residual[k]);
                residual[k] -= &q * c;
            }
        }
        basis.push(q);
    }
    order
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bound(name: ParamName) -> Bound {
        Bound {
            name,
            lower: 0.0,
            upper: 10.0,
        }
    }

    /// A linear model y = a + b·t with one noise level: the covariance must be
    /// σ̂²(XᵀX)⁻¹ exactly.
    #[test]
    fn a_linear_fit_gets_the_textbook_covariance() {
        let t: Vec<f64> = (0..8).map(|i| i as f64).collect();
        let x = DMatrix::from_fn(8, 2, |i, j| if j == 0 { 1.0 } else { t[i] });
        let r = DVector::from_vec(vec![0.1, -0.2, 0.05, 0.3, -0.1, 0.0, -0.15, 0.2]);
        let free = [bound(ParamName::RSys), bound(ParamName::CAo)];
        let u = from_jacobian(&free, &[2.0, 3.0], &r, &x, None);
        let sigma2 = r.norm_squared() / 6.0;
        let cov = (x.transpose() * &x).try_inverse().unwrap() * sigma2;
        for j in 0..2 {
            approx::assert_relative_eq!(
                u.parameters[j].se.unwrap(),
                cov[(j, j)].sqrt(),
                max_relative = 1e-12
            );
        }
        let rho = cov[(0, 1)] / (cov[(0, 0)] * cov[(1, 1)]).sqrt();
        approx::assert_relative_eq!(u.correlation[0][1].unwrap(), rho, max_relative = 1e-12);
        assert_eq!(u.rank, 2);
        assert!(!u.rank_deficient);
        assert_eq!(u.noise.len(), 1);
        approx::assert_relative_eq!(u.noise[0].sd, sigma2.sqrt(), max_relative = 1e-12);
    }

    /// Residuals divided by their SDs (a likelihood): the covariance is (XᵀX)⁻¹ of the
    /// whitened design, which is (XᵀΣ⁻¹X)⁻¹ of the raw one.
    #[test]
    fn a_likelihood_gets_the_inverse_observed_information() {
        let t: Vec<f64> = (0..7).map(|i| i as f64).collect();
        let sd = [0.1, 0.1, 0.1, 1.0, 1.0, 1.0, 0.5];
        let raw = DMatrix::from_fn(7, 2, |i, j| if j == 0 { 1.0 } else { t[i] });
        let whitened = DMatrix::from_fn(7, 2, |i, j| raw[(i, j)] / sd[i]);
        let free = [bound(ParamName::RSys), bound(ParamName::CAo)];
        let groups = vec![GroupNoise {
            group: "y".into(),
            residuals: 7,
            sd: 1.0,
            stated: true,
        }];
        let u = from_jacobian(
            &free,
            &[5.0, 5.0],
            &DVector::zeros(7),
            &whitened,
            Some(groups),
        );
        let w =
            DMatrix::from_diagonal(&DVector::from_iterator(7, sd.iter().map(|s| 1.0 / (s * s))));
        let cov = (raw.transpose() * w * &raw).try_inverse().unwrap();
        for j in 0..2 {
            approx::assert_relative_eq!(
                u.parameters[j].se.unwrap(),
                cov[(j, j)].sqrt(),
                max_relative = 1e-10
            );
        }
        assert_eq!(u.quantile, Z_95);
    }

    /// Far inside the box the logit interval is θ̂ ± 1.96·se to first order; near a
    /// bound it stays inside.
    #[test]
    fn intervals_on_the_logit_of_the_box_stay_inside_it() {
        let b = bound(ParamName::RSys);
        let ci = logit_interval(&b, 5.0, 0.01);
        approx::assert_relative_eq!(ci[0], 5.0 - Z_95 * 0.01, max_relative = 1e-6);
        approx::assert_relative_eq!(ci[1], 5.0 + Z_95 * 0.01, max_relative = 1e-6);
        for (v, se) in [(0.2, 1.0), (9.9, 5.0), (10.0, 0.5), (0.0, 100.0)] {
            let ci = logit_interval(&b, v, se);
            assert!(
                0.0 <= ci[0] && ci[0] < ci[1] && ci[1] <= 10.0,
                "{v} ± {se}: {ci:?}"
            );
        }
        // A huge standard error opens the whole box: not determined.
        let p = parameter(&b, 5.0, true, Some(1e3));
        assert_eq!(p.determination, Determination::NotDetermined);
        assert!(p.box_share.unwrap() > 0.99);
    }

    #[test]
    fn a_duplicated_column_is_not_identifiable() {
        let j = DMatrix::from_fn(6, 3, |i, c| match c {
            0 => 1.0 + i as f64,
            1 => (i as f64).sin(),
            _ => 2.0 * (1.0 + i as f64),
        });
        let free = [
            bound(ParamName::RSys),
            bound(ParamName::CAo),
            bound(ParamName::EMax),
        ];
        // Same scale for the first and third column, so J_s keeps the duplication.
        let u = from_jacobian(
            &free,
            &[1.0, 1.0, 1.0],
            &DVector::from_element(6, 0.1),
            &j,
            None,
        );
        assert_eq!(u.rank, 2);
        assert!(u.rank_deficient);
        assert!(u.condition_number.is_none());
        assert_eq!(u.not_locally_identifiable.len(), 1);
        assert_ne!(u.not_locally_identifiable[0], ParamName::CAo);
        let lost = u.parameter(u.not_locally_identifiable[0]).unwrap();
        assert!(lost.se.is_none() && lost.ci95.is_none() && !lost.locally_identifiable);
        assert_eq!(lost.determination, Determination::NotDetermined);
    }

    #[test]
    fn estimates_near_the_box_edges_are_flagged() {
        let b = bound(ParamName::CSv);
        assert_eq!(at_bound(&b, 0.04), Some(BoundSide::Lower));
        assert_eq!(at_bound(&b, 9.96), Some(BoundSide::Upper));
        assert_eq!(at_bound(&b, 0.06), None);
        assert_eq!(at_bound(&b, 5.0), None);
    }

    /// A report stored before the label existed is read with the label derived from its
    /// stored interval.
    #[test]
    fn an_earlier_stored_parameter_gets_its_label_from_its_interval() {
        let old = r#"{"name":"r_sys","estimate":1.0,"bounds":[0.5,3.0],"at_bound":null,
            "identifiable":true,"se":0.02,"relative_se":0.02,"ci95":[0.96,1.04]}"#;
        let p: ParameterUncertainty = serde_json::from_str(old).unwrap();
        assert!(p.locally_identifiable);
        assert_eq!(p.determination, Determination::Determined);
        approx::assert_relative_eq!(p.box_share.unwrap(), 0.08 / 2.5, max_relative = 1e-12);
    }
}
