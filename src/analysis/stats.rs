//! Statistics over stored fits (thesis chapters 7–8): variability as IQR/median,
//! Pearson correlation of parameter changes, paired t-tests between groups of
//! estimates, ordinary least squares for regression to the mean and covariate models,
//! and a linear mixed model with a random intercept per participant (REML).
//!
//! Each is checked against SciPy and statsmodels on a committed fixture
//! (`tests/fixtures/make_stats_fixtures.py`); the conventions follow those libraries:
//! quartiles by linear interpolation (NumPy's default), two-sided p-values, the Pearson
//! interval by Fisher's z, z-scores with the sample standard deviation, and the mixed
//! model's p-values from the normal distribution (as statsmodels gives them).

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};
use statrs::distribution::{ContinuousCDF, FisherSnedecor, Normal, StudentsT};

/// Why a statistic cannot be computed.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum StatsError {
    /// Fewer observations than the statistic needs.
    #[error("{needed} observations are needed, got {got}")]
    TooFew {
        /// How many are needed.
        needed: usize,
        /// How many were given.
        got: usize,
    },
    /// Inputs of different lengths.
    #[error("the inputs have different lengths ({0} and {1})")]
    Lengths(usize, usize),
    /// No variation, or collinear covariates.
    #[error("{0}")]
    Degenerate(String),
}

fn at_least(needed: usize, got: usize) -> Result<(), StatsError> {
    if got < needed {
        Err(StatsError::TooFew { needed, got })
    } else {
        Ok(())
    }
}

fn same_length(a: usize, b: usize) -> Result<(), StatsError> {
    if a != b {
        Err(StatsError::Lengths(a, b))
    } else {
        Ok(())
    }
}

/// Two-sided p-value of a t statistic with `df` degrees of freedom.
fn t_p(t: f64, df: f64) -> f64 {
    let dist = StudentsT::new(0.0, 1.0, df).expect("df > 0");
    2.0 * dist.sf(t.abs())
}

/// The 97.5 % quantile of Student's t with `df` degrees of freedom.
fn t_975(df: f64) -> f64 {
    StudentsT::new(0.0, 1.0, df)
        .expect("df > 0")
        .inverse_cdf(0.975)
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

/// Sample variance (n − 1 in the denominator).
fn sample_variance(v: &[f64]) -> f64 {
    let m = mean(v);
    v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() as f64 - 1.0)
}

/// Quartiles and the relative spread IQR/median.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Quartiles {
    /// Number of values.
    pub n: usize,
    /// First quartile.
    pub q25: f64,
    /// The median.
    pub median: f64,
    /// Third quartile.
    pub q75: f64,
    /// (q75 − q25)/median.
    pub iqr_over_median: f64,
}

/// Quartiles by linear interpolation between order statistics (NumPy's default).
pub fn quartiles(values: &[f64]) -> Result<Quartiles, StatsError> {
    at_least(1, values.len())?;
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let at = |q: f64| {
        let x = q * (v.len() - 1) as f64;
        let (lo, hi) = (x.floor() as usize, x.ceil() as usize);
        v[lo] + (v[hi] - v[lo]) * (x - lo as f64)
    };
    let (q25, median, q75) = (at(0.25), at(0.5), at(0.75));
    Ok(Quartiles {
        n: v.len(),
        q25,
        median,
        q75,
        iqr_over_median: (q75 - q25) / median,
    })
}

/// Values as z-scores with the sample standard deviation.
pub fn z_scored(values: &[f64]) -> Result<Vec<f64>, StatsError> {
    at_least(2, values.len())?;
    let (m, sd) = (mean(values), sample_variance(values).sqrt());
    if sd <= 0.0 {
        return Err(StatsError::Degenerate("all values are equal".into()));
    }
    Ok(values.iter().map(|x| (x - m) / sd).collect())
}

/// A Pearson correlation.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Correlation {
    /// Number of pairs.
    pub n: usize,
    /// Pearson's r.
    pub r: f64,
    /// Two-sided p-value of r = 0 (t with n − 2 degrees of freedom).
    pub p: f64,
    /// 95 % interval by Fisher's z: tanh(atanh r ± 1.96/√(n − 3)).
    pub ci95: [f64; 2],
}

/// Pearson's correlation of `x` and `y` with its p-value and 95 % interval.
pub fn pearson(x: &[f64], y: &[f64]) -> Result<Correlation, StatsError> {
    same_length(x.len(), y.len())?;
    at_least(4, x.len())?;
    let (mx, my) = (mean(x), mean(y));
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (a, b) in x.iter().zip(y) {
        sxy += (a - mx) * (b - my);
        sxx += (a - mx).powi(2);
        syy += (b - my).powi(2);
    }
    if sxx <= 0.0 || syy <= 0.0 {
        return Err(StatsError::Degenerate("one variable does not vary".into()));
    }
    let r = (sxy / (sxx * syy).sqrt()).clamp(-1.0, 1.0);
    let n = x.len() as f64;
    let p = if r.abs() == 1.0 {
        0.0
    } else {
        t_p(r * ((n - 2.0) / (1.0 - r * r)).sqrt(), n - 2.0)
    };
    let z = r.atanh();
    let half = Normal::standard().inverse_cdf(0.975) / (n - 3.0).sqrt();
    Ok(Correlation {
        n: x.len(),
        r,
        p,
        ci95: [(z - half).tanh(), (z + half).tanh()],
    })
}

/// A paired t-test of `b − a`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PairedT {
    /// Number of pairs.
    pub n: usize,
    /// Mean of b − a.
    pub mean_difference: f64,
    /// 95 % interval of the mean difference.
    pub ci95: [f64; 2],
    /// t statistic.
    pub t: f64,
    /// Degrees of freedom n − 1.
    pub df: usize,
    /// Two-sided p-value.
    pub p: f64,
}

/// Paired t-test of the differences `b − a` (e.g. finger against carotid estimates of
/// the same visits).
pub fn paired_t(a: &[f64], b: &[f64]) -> Result<PairedT, StatsError> {
    same_length(a.len(), b.len())?;
    at_least(2, a.len())?;
    let d: Vec<f64> = a.iter().zip(b).map(|(a, b)| b - a).collect();
    let n = d.len() as f64;
    let (m, se) = (mean(&d), (sample_variance(&d) / n).sqrt());
    if se <= 0.0 {
        return Err(StatsError::Degenerate("the differences do not vary".into()));
    }
    let half = t_975(n - 1.0) * se;
    Ok(PairedT {
        n: d.len(),
        mean_difference: m,
        ci95: [m - half, m + half],
        t: m / se,
        df: d.len() - 1,
        p: t_p(m / se, n - 1.0),
    })
}

/// One coefficient of a regression.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Coefficient {
    /// Covariate (`const` for the intercept).
    pub name: String,
    /// The estimate.
    pub estimate: f64,
    /// Standard error.
    pub se: f64,
    /// Estimate / se.
    pub t: f64,
    /// Two-sided p-value.
    pub p: f64,
}

/// An ordinary least-squares fit with an intercept.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Ols {
    /// Number of observations.
    pub n: usize,
    /// Intercept first, then the covariates in order.
    pub coefficients: Vec<Coefficient>,
    /// Coefficient of determination R².
    pub r2: f64,
    /// Adjusted R², 1 − (1 − R²)(n − 1)/(n − k).
    pub r2_adjusted: f64,
    /// F statistic of all slopes being zero.
    pub f: f64,
    /// Its p-value, F(k − 1, n − k).
    pub f_p: f64,
    /// Residual degrees of freedom n − k.
    pub df_residual: usize,
}

/// The design matrix [1, x_1, …] of `columns`, each one covariate over the observations.
fn design(n: usize, columns: &[Vec<f64>]) -> Result<DMatrix<f64>, StatsError> {
    for c in columns {
        same_length(n, c.len())?;
    }
    Ok(DMatrix::from_fn(n, columns.len() + 1, |i, j| {
        if j == 0 { 1.0 } else { columns[j - 1][i] }
    }))
}

/// (XᵀX)⁻¹ by the QR factorisation of X, refusing collinear columns.
fn gram_inverse(x: &DMatrix<f64>) -> Result<DMatrix<f64>, StatsError> {
    let r = x.clone().qr().r();
    let scale = r.diagonal().amax();
    if r.diagonal().iter().any(|d| d.abs() <= 1e-10 * scale) {
        return Err(StatsError::Degenerate(
            "the covariates are collinear (or one is constant)".into(),
        ));
    }
    let r_inv = r
        .try_inverse()
        .ok_or_else(|| StatsError::Degenerate("singular design".into()))?;
    Ok(&r_inv * r_inv.transpose())
}

/// OLS of `y` on an intercept and `columns` (named `names`, without the intercept).
pub fn ols(y: &[f64], columns: &[Vec<f64>], names: &[&str]) -> Result<Ols, StatsError> {
    same_length(columns.len(), names.len())?;
    let n = y.len();
    let k = columns.len() + 1;
    at_least(k + 1, n)?;
    let x = design(n, columns)?;
    let y = DVector::from_column_slice(y);
    let a = gram_inverse(&x)?;
    let beta = &a * x.transpose() * &y;
    let residuals = &y - &x * &beta;
    let rss = residuals.norm_squared();
    let ym = y.mean();
    let tss = y.iter().map(|v| (v - ym).powi(2)).sum::<f64>();
    let df = (n - k) as f64;
    let sigma2 = rss / df;
    let coefficients = (0..k)
        .map(|j| {
            let se = (sigma2 * a[(j, j)]).sqrt();
            Coefficient {
                name: if j == 0 {
                    "const".into()
                } else {
                    names[j - 1].into()
                },
                estimate: beta[j],
                se,
                t: beta[j] / se,
                p: t_p(beta[j] / se, df),
            }
        })
        .collect();
    let r2 = 1.0 - rss / tss;
    let f = ((tss - rss) / (k - 1) as f64) / sigma2;
    let f_p = if k > 1 {
        FisherSnedecor::new((k - 1) as f64, df)
            .expect("positive degrees of freedom")
            .sf(f)
    } else {
        f64::NAN
    };
    Ok(Ols {
        n,
        coefficients,
        r2,
        r2_adjusted: 1.0 - (1.0 - r2) * (n as f64 - 1.0) / df,
        f,
        f_p,
        df_residual: n - k,
    })
}

/// A linear mixed model with a random intercept per group, fitted by REML.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MixedModel {
    /// Number of observations.
    pub n: usize,
    /// Groups (participants).
    pub groups: usize,
    /// Fixed effects, intercept first; p-values from the normal distribution.
    pub coefficients: Vec<Coefficient>,
    /// Variance of the random intercepts σ_u².
    pub group_variance: f64,
    /// Residual variance σ².
    pub residual_variance: f64,
}

/// What REML needs at one variance ratio λ = σ_u²/σ².
struct RemlAt {
    /// −2·(profiled REML log-likelihood) up to a constant.
    objective: f64,
    beta: DVector<f64>,
    /// (Xᵀ V_λ⁻¹ X)⁻¹.
    a: DMatrix<f64>,
    sigma2: f64,
}

/// y = Xβ + u_group + e with u ~ N(0, σ_u²), e ~ N(0, σ²), by restricted maximum
/// likelihood. With λ = σ_u²/σ², V_λ = I + λZZᵀ is block-diagonal: per group of size m,
/// V_g⁻¹ = I − λ/(1 + λm)·11ᵀ and |V_g| = 1 + λm. σ² is profiled out,
/// σ̂² = rᵀV_λ⁻¹r/(n − p), and −2ℓ_R(λ) = (n − p) log σ̂² + log|V_λ| + log|XᵀV_λ⁻¹X| is
/// minimised over log λ by golden-section search (and at λ = 0).
pub fn random_intercept_reml(
    y: &[f64],
    columns: &[Vec<f64>],
    names: &[&str],
    groups: &[i64],
) -> Result<MixedModel, StatsError> {
    same_length(columns.len(), names.len())?;
    same_length(y.len(), groups.len())?;
    let n = y.len();
    let p = columns.len() + 1;
    at_least(p + 2, n)?;
    let x = design(n, columns)?;
    gram_inverse(&x)?;
    let members = group_members(groups);
    at_least(2, members.len())?;
    let yv = DVector::from_column_slice(y);
    let at = |lambda: f64| reml_at(&x, &yv, &members, lambda);
    let objective = |t: f64| at(t.exp()).map_or(f64::INFINITY, |r| r.objective);
    // Golden section over log λ ∈ [−20, 10]: the profiled objective is smooth and, for a
    // random intercept, unimodal in practice; λ = 0 (no group variance) is checked too.
    let interior = golden_section_minimum(&objective, -20.0, 10.0);
    let lambda = if objective(interior) <= at(0.0).map_or(f64::INFINITY, |r| r.objective) {
        interior.exp()
    } else {
        0.0
    };
    let best = at(lambda).ok_or_else(|| StatsError::Degenerate("REML failed".into()))?;
    Ok(MixedModel {
        n,
        groups: members.len(),
        coefficients: normal_coefficients(&best, names),
        group_variance: lambda * best.sigma2,
        residual_variance: best.sigma2,
    })
}

/// The observations of each group, as indices into `groups`, the groups in increasing
/// order of their ids.
fn group_members(groups: &[i64]) -> Vec<Vec<usize>> {
    let mut ids: Vec<i64> = groups.to_vec();
    ids.sort_unstable();
    ids.dedup();
    ids.iter()
        .map(|g| (0..groups.len()).filter(|&i| groups[i] == *g).collect())
        .collect()
}

/// V_λ⁻¹·M for a matrix `m` with one row per observation, group by group: each group's
/// rows less λ/(1 + λm) times their column sums.
fn v_inv_times(members: &[Vec<usize>], lambda: f64, m: &DMatrix<f64>) -> DMatrix<f64> {
    let mut out = m.clone();
    for rows in members {
        let c = lambda / (1.0 + lambda * rows.len() as f64);
        for col in 0..m.ncols() {
            let sum: f64 = rows.iter().map(|&i| m[(i, col)]).sum();
            for &i in rows {
                out[(i, col)] -= c * sum;
            }
        }
    }
    out
}

/// The profiled REML objective and the GLS estimate at the variance ratio `lambda`
/// (λ = σ_u²/σ²) for the design `x` and the observations `y`; `None` where XᵀV_λ⁻¹X is
/// not positive definite.
fn reml_at(
    x: &DMatrix<f64>,
    y: &DVector<f64>,
    members: &[Vec<usize>],
    lambda: f64,
) -> Option<RemlAt> {
    let (n, p) = (x.nrows(), x.ncols());
    let vx = v_inv_times(members, lambda, x);
    let xtvx = x.transpose() * &vx;
    let log_det_xtvx = xtvx.clone().cholesky()?.l().diagonal().map(f64::ln).sum() * 2.0;
    let a = xtvx.try_inverse()?;
    let beta = &a * (vx.transpose() * y);
    let r = DMatrix::from_column_slice(n, 1, (y - x * &beta).as_slice());
    let quad = (r.transpose() * v_inv_times(members, lambda, &r))[(0, 0)];
    let sigma2 = quad / (n - p) as f64;
    let log_det_v: f64 = members
        .iter()
        .map(|rows| (1.0 + lambda * rows.len() as f64).ln())
        .sum();
    Some(RemlAt {
        objective: (n - p) as f64 * sigma2.ln() + log_det_v + log_det_xtvx,
        beta,
        a,
        sigma2,
    })
}

/// The middle of the bracket, narrowed below 1e-10 by golden-section search, in which
/// `f` is least between `lo` and `hi`.
fn golden_section_minimum(f: &dyn Fn(f64) -> f64, lo: f64, hi: f64) -> f64 {
    let (mut lo, mut hi) = (lo, hi);
    let g = (5f64.sqrt() - 1.0) / 2.0;
    let (mut c, mut d) = (hi - g * (hi - lo), lo + g * (hi - lo));
    let (mut fc, mut fd) = (f(c), f(d));
    while hi - lo > 1e-10 {
        if fc < fd {
            (hi, d, fd) = (d, c, fc);
            c = hi - g * (hi - lo);
            fc = f(c);
        } else {
            (lo, c, fc) = (c, d, fd);
            d = lo + g * (hi - lo);
            fd = f(d);
        }
    }
    0.5 * (lo + hi)
}

/// The fixed effects of the REML fit `best`, the intercept (`const`) first and then
/// `names`, with standard errors from σ̂²·(XᵀV_λ⁻¹X)⁻¹ and two-sided p-values from the
/// normal distribution.
fn normal_coefficients(best: &RemlAt, names: &[&str]) -> Vec<Coefficient> {
    let normal = Normal::standard();
    (0..best.beta.len())
        .map(|j| {
            let se = (best.sigma2 * best.a[(j, j)]).sqrt();
            let z = best.beta[j] / se;
            Coefficient {
                name: if j == 0 {
                    "const".into()
                } else {
                    names[j - 1].into()
                },
                estimate: best.beta[j],
                se,
                t: z,
                p: 2.0 * normal.sf(z.abs()),
            }
        })
        .collect()
}
