//! How sure an estimate is, from the data: local standard errors and intervals from
//! the Jacobian at the estimate, the conditioning of the scaled sensitivity matrix, the
//! parameters the data identify locally, and whether an estimate sits on its box.
//!
//! The multi-start spread of paper 2 (section 2.4) says whether the optimiser finds the
//! same point from different starts; it says nothing about how well the data determine
//! that point. This module does the latter, in the classical way of nonlinear least
//! squares (Seber & Wild, *Nonlinear Regression*, ch. 2; Bates & Watts ch. 2):
//!
//! * the noise variance of each residual: estimated from the residuals of its group (the
//!   pressure samples, the flow samples) as σ̂_g² = ‖r_g‖²/(m_g·(m_e − n)/m_e), with m_e
//!   estimated rows and n free parameters, or *stated* where a group has too few rows to
//!   estimate it: the cuff SBP and DBP and the stroke volume, whose measurement errors
//!   ([`CuffErrors`]) become (√w·sd/K)² in the cost's scaled units;
//! * covariance by the sandwich Cov(θ̂) = A·JᵀΣJ·A with A = (JᵀJ)⁻¹ and Σ the diagonal of
//!   those variances (with one common σ̂² it is the textbook σ̂²·(JᵀJ)⁻¹), computed through
//!   the SVD of the scaled Jacobian J_s = J·diag(|θ̂|) (columns ∂r/∂ln θ) with
//!   A_s = V·diag(1/sᵢ²)·Vᵀ, dropping singular values below [`RANK_TOLERANCE`]·s_max
//!   (a pseudo-inverse);
//! * 95 % intervals θ̂ ± t₀.₉₇₅,ₘₑ₋ₙ·se.
//!
//! The cuff values matter: paper 2's cost pulls the model to SBP, DBP and SV with the
//! weight √w = 7.5·N/40 each, so an error of a few mmHg in the cuff pressure moves R_sys
//! and C_ao far more than the waveforms' noise does. Treating those three residuals as if
//! they had the waveforms' noise level makes the intervals several times too narrow.
//!
//! **Assumptions** (written in the API documentation too): the model is correct at the
//! estimate, the residuals are independent with the variances above, the stated cuff
//! errors are right, and the cost is close to quadratic over the interval. Real waveform
//! residuals are correlated in time, so the intervals are local and approximate: a
//! profile likelihood is the check where they matter. Their coverage on synthetic data
//! with independent noise is measured by the test suite, not assumed.
//!
//! Identifiability: a parameter whose column of J_s is (nearly) a combination of the
//! others cannot be told apart from them by these data. Column-pivoted QR
//! (Businger–Golub: at each step the column with the largest remaining norm) orders the
//! columns from most to least independent; the first *rank* of them form the locally
//! identifiable subset, where the rank counts singular values above the tolerance. The
//! rest are listed as not locally identifiable and get no standard error.

use super::cost::{CostFunction, residual_jacobian};
use super::problem::{Bound, FitSpec};
use super::setup::CuffErrors;
use crate::model::{ParamName, SolveError, simulate};
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};
use statrs::distribution::{ContinuousCDF, StudentsT};

/// Singular values of the scaled Jacobian below this fraction of the largest are taken
/// as zero. The exact Jacobian agrees with refined differences to about 1e-6 relative at
/// the integrator's tolerances (rtol 1e-7), so smaller singular values cannot be told
/// from that error.
pub const RANK_TOLERANCE: f64 = 1e-6;

/// A parameter within this fraction of its box's width from a bound is reported at that
/// bound.
pub const AT_BOUND_FRACTION: f64 = 0.005;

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

/// What the data say about one free parameter.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ParameterUncertainty {
    /// The parameter.
    pub name: ParamName,
    /// The estimate.
    pub estimate: f64,
    /// Lower and upper bound of the fit's box.
    pub bounds: [f64; 2],
    /// The bound the estimate sits on (within 0.5 % of the range), if any: then the value
    /// is the edge of the box, not a measurement, and the interval is not meaningful.
    pub at_bound: Option<BoundSide>,
    /// Whether the parameter is in the locally identifiable subset.
    pub identifiable: bool,
    /// Local standard error, in the parameter's unit; `None` when not identifiable.
    pub se: Option<f64>,
    /// se/|estimate|.
    pub relative_se: Option<f64>,
    /// 95 % interval [estimate − t·se, estimate + t·se]; `None` when not identifiable.
    pub ci95: Option<[f64; 2]>,
}

/// The local uncertainty of an estimate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LocalUncertainty {
    /// Residuals m.
    pub residuals: usize,
    /// Free parameters n.
    pub free: usize,
    /// The noise standard deviation of each residual group, in the cost's scaled units;
    /// empty when the estimated rows are no more than the free parameters (no degrees of
    /// freedom, so no standard errors either).
    pub noise: Vec<GroupNoise>,
    /// Student-t quantile t₀.₉₇₅,ₘₑ₋ₙ used for the intervals.
    pub t_quantile: Option<f64>,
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
    pub identifiable: Vec<ParamName>,
    /// The rest.
    pub not_identifiable: Vec<ParamName>,
    /// Correlation matrix of the estimates, rows and columns in the order of `parameters`;
    /// `None` entries for parameters that are not identifiable.
    pub correlation: Vec<Vec<Option<f64>>>,
    /// Per free parameter.
    pub parameters: Vec<ParameterUncertainty>,
}

/// How the noise variance of one residual is known.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RowNoise {
    /// Estimated from the residuals of the named group.
    Estimated(&'static str),
    /// Stated: the named residual's noise variance, in the cost's scaled units².
    Stated(&'static str, f64),
}

impl RowNoise {
    fn group(&self) -> &'static str {
        match self {
            RowNoise::Estimated(g) | RowNoise::Stated(g, _) => g,
        }
    }
}

/// The noise level of one group of residuals.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GroupNoise {
    /// `pressure`, `flow`, `sbp`, `dbp`, `sv` or `residuals`.
    pub group: String,
    /// Residuals in the group.
    pub residuals: usize,
    /// Noise standard deviation, in the cost's scaled units.
    pub sd: f64,
    /// Whether `sd` was stated (a measurement error given with the data) rather than
    /// estimated from the residuals.
    pub stated: bool,
}

/// How the noise of the residuals is modelled.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum NoiseModel {
    /// One noise level for every residual, estimated from them all: the textbook
    /// σ̂²·(JᵀJ)⁻¹, and the model under which the cost is a likelihood (the profiles').
    Common,
    /// For paper 2's measurement cost, the pressure and flow samples estimated per group
    /// and SBP, DBP and SV stated from their measurement errors (the MVP penalty of the
    /// closed loop is given the pressure samples' level); other costs as `Common`.
    Cuff(CuffErrors),
}

/// The noise of each of `spec`'s `residuals` under `model`.
pub fn row_noise(
    spec: &FitSpec,
    samples: usize,
    residuals: usize,
    model: &NoiseModel,
) -> Vec<RowNoise> {
    match (spec.cost, model) {
        (CostFunction::Measurement { index_weight, .. }, NoiseModel::Cuff(cuff)) => {
            let sqrt_w = index_weight * samples as f64 / 40.0;
            let k = &spec.scales;
            let stated = |sd: f64, scale: f64| (sqrt_w * sd / scale).powi(2);
            let mut rows = vec![RowNoise::Estimated("pressure"); samples];
            rows.extend(vec![RowNoise::Estimated("flow"); samples]);
            rows.push(RowNoise::Stated("sbp", stated(cuff.sbp, k.k_psys)));
            rows.push(RowNoise::Stated("dbp", stated(cuff.dbp, k.k_pdia)));
            rows.push(RowNoise::Stated("sv", stated(cuff.sv, k.k_sv)));
            rows.resize(residuals, RowNoise::Estimated("pressure"));
            rows
        }
        _ => vec![RowNoise::Estimated("residuals"); residuals],
    }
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
/// order), with `samples` waveform samples (0 for index-only costs) and the noise
/// model `noise`.
pub fn local_uncertainty(
    spec: &FitSpec,
    samples: usize,
    x: &[f64],
    noise: &NoiseModel,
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
    let rows = row_noise(spec, samples, r.len(), noise);
    Ok(from_jacobian(
        &spec.free,
        x,
        &DVector::from_vec(r),
        &jac,
        &rows,
    ))
}

/// [`local_uncertainty`] from residuals `r`, Jacobian `jac` and the noise model `rows`
/// (one entry per residual) at `x`. With no more estimated rows than free parameters
/// there is no noise estimate: the rank and the identifiable subset are still reported,
/// the standard errors are not.
pub fn from_jacobian(
    free: &[Bound],
    x: &[f64],
    r: &DVector<f64>,
    jac: &DMatrix<f64>,
    rows: &[RowNoise],
) -> LocalUncertainty {
    let (m, n) = (jac.nrows(), jac.ncols());
    assert_eq!(rows.len(), m, "one noise entry per residual");
    let estimated = rows
        .iter()
        .filter(|r| matches!(r, RowNoise::Estimated(_)))
        .count();
    let dof = estimated.saturating_sub(n);
    let mut noise: Vec<GroupNoise> = Vec::new();
    for (i, row) in rows.iter().enumerate() {
        let (value, stated) = match *row {
            RowNoise::Estimated(_) => (r[i] * r[i], false),
            RowNoise::Stated(_, variance) => (variance, true),
        };
        match noise.iter_mut().find(|g| g.group == row.group()) {
            Some(g) => {
                g.residuals += 1;
                g.sd += value;
            }
            None => noise.push(GroupNoise {
                group: row.group().to_string(),
                residuals: 1,
                sd: value,
                stated,
            }),
        }
    }
    // Sums of squares (or of stated variances) to standard deviations.
    for g in &mut noise {
        g.sd = if g.stated {
            (g.sd / g.residuals as f64).sqrt()
        } else {
            (g.sd / (g.residuals as f64 * dof as f64 / estimated as f64)).sqrt()
        };
    }
    if dof == 0 {
        noise.clear();
    }
    let variance: Option<Vec<f64>> = (dof > 0).then(|| {
        rows.iter()
            .map(|row| {
                let g = noise
                    .iter()
                    .find(|g| g.group == row.group())
                    .expect("a group per row");
                g.sd * g.sd
            })
            .collect()
    });
    let t_quantile = variance.as_ref().map(|_| {
        StudentsT::new(0.0, 1.0, dof as f64)
            .expect("positive degrees of freedom")
            .inverse_cdf(0.975)
    });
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
    // A_s = V·diag(1/s²)·Vᵀ over the kept singular values; Cov_s = A_s·J_sᵀΣJ_s·A_s.
    let mut a_scaled = DMatrix::<f64>::zeros(n, n);
    for &i in order.iter().take(rank) {
        let v = v_t.row(i).transpose();
        a_scaled += (&v * v.transpose()) / svd.singular_values[i].powi(2);
    }
    let cov_scaled = match &variance {
        Some(var) => {
            let weighted = DMatrix::from_fn(m, n, |i, j| scaled[(i, j)] * var[i]);
            &a_scaled * (scaled.transpose() * weighted) * &a_scaled
        }
        None => DMatrix::zeros(n, n),
    };
    let pivots = pivoted_columns(&scaled);
    let identifiable_idx: Vec<usize> = pivots.iter().take(rank).copied().collect();
    let is_identifiable = |j: usize| identifiable_idx.contains(&j);
    let var = |j: usize| cov_scaled[(j, j)] * scale[j] * scale[j];
    let parameters = free
        .iter()
        .enumerate()
        .map(|(j, b)| {
            let se = (is_identifiable(j) && variance.is_some()).then(|| var(j).max(0.0).sqrt());
            ParameterUncertainty {
                name: b.name,
                estimate: x[j],
                bounds: [b.lower, b.upper],
                at_bound: at_bound(b, x[j]),
                identifiable: is_identifiable(j),
                se,
                relative_se: se.map(|s| s / x[j].abs()),
                ci95: se
                    .zip(t_quantile)
                    .map(|(s, t)| [x[j] - t * s, x[j] + t * s]),
            }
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
        t_quantile,
        condition_number: (rank == n && s_min > 0.0).then(|| s_max / s_min),
        singular_values,
        rank,
        rank_deficient: rank < n,
        pivot_order: pivots.iter().map(|&j| free[j].name).collect(),
        identifiable: identifiable_idx.iter().map(|&j| free[j].name).collect(),
        not_identifiable: pivots.iter().skip(rank).map(|&j| free[j].name).collect(),
        correlation,
        parameters,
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

    /// A linear model y = a + b·t: the covariance must be σ̂²(XᵀX)⁻¹ exactly.
    #[test]
    fn a_linear_fit_gets_the_textbook_covariance() {
        let t: Vec<f64> = (0..8).map(|i| i as f64).collect();
        let x = DMatrix::from_fn(8, 2, |i, j| if j == 0 { 1.0 } else { t[i] });
        let r = DVector::from_vec(vec![0.1, -0.2, 0.05, 0.3, -0.1, 0.0, -0.15, 0.2]);
        let free = [bound(ParamName::RSys), bound(ParamName::CAo)];
        let u = from_jacobian(&free, &[2.0, 3.0], &r, &x, &[RowNoise::Estimated("y"); 8]);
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
        // t(0.975, 6) = 2.446912 (tables).
        approx::assert_relative_eq!(u.t_quantile.unwrap(), 2.446_911_85, max_relative = 1e-8);
        assert_eq!(u.rank, 2);
        assert!(!u.rank_deficient);
    }

    /// Two groups of different noise and one stated row: the sandwich A·XᵀΣX·A.
    #[test]
    fn groups_and_stated_errors_enter_by_the_sandwich() {
        let t: Vec<f64> = (0..7).map(|i| i as f64).collect();
        let x = DMatrix::from_fn(7, 2, |i, j| if j == 0 { 1.0 } else { t[i] });
        let r = DVector::from_vec(vec![0.1, -0.2, 0.1, 1.0, -2.0, 1.5, 0.0]);
        let rows = [
            RowNoise::Estimated("a"),
            RowNoise::Estimated("a"),
            RowNoise::Estimated("a"),
            RowNoise::Estimated("b"),
            RowNoise::Estimated("b"),
            RowNoise::Estimated("b"),
            RowNoise::Stated("c", 0.25),
        ];
        let free = [bound(ParamName::RSys), bound(ParamName::CAo)];
        let u = from_jacobian(&free, &[1.0, 1.0], &r, &x, &rows);
        // Six estimated rows, two parameters: each group keeps 3·4/6 = 2 degrees of freedom.
        let var_a = (0.01 + 0.04 + 0.01) / 2.0;
        let var_b = (1.0 + 4.0 + 2.25) / 2.0;
        let sigma = DMatrix::from_diagonal(&DVector::from_vec(vec![
            var_a, var_a, var_a, var_b, var_b, var_b, 0.25,
        ]));
        let a = (x.transpose() * &x).try_inverse().unwrap();
        let cov = &a * x.transpose() * sigma * &x * &a;
        for j in 0..2 {
            approx::assert_relative_eq!(
                u.parameters[j].se.unwrap(),
                cov[(j, j)].sqrt(),
                max_relative = 1e-10
            );
        }
        assert_eq!(u.noise.len(), 3);
        approx::assert_relative_eq!(u.noise[1].sd, var_b.sqrt(), max_relative = 1e-12);
        assert!(u.noise[2].stated && (u.noise[2].sd - 0.5).abs() < 1e-12);
        // t(0.975, 4) = 2.776445 (tables).
        approx::assert_relative_eq!(u.t_quantile.unwrap(), 2.776_445_1, max_relative = 1e-7);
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
        let rows = [RowNoise::Estimated("y"); 6];
        let u = from_jacobian(
            &free,
            &[1.0, 1.0, 1.0],
            &DVector::from_element(6, 0.1),
            &j,
            &rows,
        );
        assert_eq!(u.rank, 2);
        assert!(u.rank_deficient);
        assert!(u.condition_number.is_none());
        assert_eq!(u.not_identifiable.len(), 1);
        assert_ne!(u.not_identifiable[0], ParamName::CAo);
        let lost = u
            .parameters
            .iter()
            .find(|p| p.name == u.not_identifiable[0])
            .unwrap();
        assert!(lost.se.is_none() && lost.ci95.is_none() && !lost.identifiable);
    }

    #[test]
    fn estimates_near_the_box_edges_are_flagged() {
        let b = bound(ParamName::CSv);
        assert_eq!(at_bound(&b, 0.04), Some(BoundSide::Lower));
        assert_eq!(at_bound(&b, 9.96), Some(BoundSide::Upper));
        assert_eq!(at_bound(&b, 0.06), None);
        assert_eq!(at_bound(&b, 5.0), None);
    }
}
