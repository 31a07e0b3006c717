//! Global sensitivity of model outputs to the parameters: Sobol main and total indices
//! (paper 1, section 2.4, eqs. 4a–4b), and for waveforms their variance-weighted time
//! averages TAS_M and TAS_T (eqs. 5a–5b).
//!
//! With the parameters θ independent and uniform on given ranges, the main index of θ_i
//! for an output y is S_M,i = Var(E(y|θ_i)) / Var(y) and the total index
//! S_T,i = E(Var(y|θ_~i)) / Var(y). They are estimated by Saltelli's Monte-Carlo scheme:
//! two N × d matrices A and B of points (the first and last d coordinates of a
//! 2d-dimensional Sobol sequence, Joe–Kuo direction numbers, its first point — the
//! origin — skipped), and for each i the matrix AB_i, A with its column i from B: N(d+2)
//! model runs. With f the output at each point and V the variance of f over A and B,
//!
//! * S_M,i = (1/N) Σ_j (f(B)_j − f̄) (f(AB_i)_j − f(A)_j) / V   (Saltelli et al. 2010, eq. b),
//! * S_T,i = (1/2N) Σ_j (f(A)_j − f(AB_i)_j)² / V               (Jansen 1999),
//!
//! with f̄ the mean of f over every point of the design (A, B and each AB_i), as SALib's
//! `sobol.analyze` centres its outputs. Without it the main estimator's sampling error
//! grows with the output's mean: for P_sys ≈ 120 ± 10 mmHg the intervals were 14–18
//! times SALib's. The centre is taken once, from all base rows, and kept for the
//! bootstrap draws (as SALib does), so adding a constant to f changes no index.
//!
//! For a waveform y(t_k) sampled at K points the indices are computed per point and
//! averaged with the point's variance as weight:
//! TAS_i = Σ_k S_i(y(t_k))·Var(y(t_k)) / Σ_k Var(y(t_k)), so that the flat parts of the
//! cycle, where nothing varies, do not dilute the ranking. As S_i·V is the estimator's
//! numerator, TAS_i is the sum of the points' numerators over the sum of their
//! variances.
//!
//! Confidence intervals come from a bootstrap over the N base rows (each draw resamples
//! rows of A, B and every AB_i together): the 2.5 and 97.5 percentiles of the indices
//! over the draws.
//!
//! A study streams: it simulates a batch of base rows at a time and adds their outputs
//! to [`SaltelliSums`], the sums the estimators need for the estimates and for every
//! bootstrap draw, so its memory does not grow with N beyond each draw's row counts.

use crate::fit::uncertainty::ParameterUncertainty;
use crate::model::{Circulation, ParamName, Params, Sampling, SimulationOptions, simulate};
use crate::progress::Progress;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use sobol::Sobol;
use sobol::params::JoeKuoD6;
use std::collections::BTreeMap;

/// Saltelli's matrices: `a` and `b` are N points each in the unit cube [0, 1)^d.
#[derive(Clone, Debug, PartialEq)]
pub struct SaltelliDesign {
    /// Dimension d.
    pub dims: usize,
    /// Matrix A, N rows of d coordinates.
    pub a: Vec<Vec<f64>>,
    /// Matrix B.
    pub b: Vec<Vec<f64>>,
}

impl SaltelliDesign {
    /// `n` base rows from the Sobol sequence in 2·`dims` dimensions.
    pub fn new(n: usize, dims: usize) -> SaltelliDesign {
        let params = JoeKuoD6::standard();
        let (a, b) = Sobol::<f64>::new(2 * dims, &params)
            .skip(1)
            .take(n)
            .map(|p| (p[..dims].to_vec(), p[dims..].to_vec()))
            .unzip();
        SaltelliDesign { dims, a, b }
    }

    /// Base rows N.
    pub fn rows(&self) -> usize {
        self.a.len()
    }

    /// Coordinate `i` of point `block` of base row `row`: block 0 is the row of A, 1 of
    /// B, 2 + m of AB_m (A's row with its coordinate m from B).
    pub fn coordinate(&self, row: usize, block: usize, i: usize) -> f64 {
        if block == 1 || block == i + 2 {
            self.b[row][i]
        } else {
            self.a[row][i]
        }
    }

    /// Point `block` of base row `row` (see [`SaltelliDesign::coordinate`]).
    pub fn point(&self, row: usize, block: usize) -> Vec<f64> {
        (0..self.dims)
            .map(|i| self.coordinate(row, block, i))
            .collect()
    }

    /// Every point, the rows of A, of B, then of AB_0 … AB_{d−1}: the layout
    /// [`analyse`] takes. For small designs; a study makes its points row by row.
    pub fn points(&self) -> Vec<Vec<f64>> {
        (0..self.dims + 2)
            .flat_map(|block| (0..self.rows()).map(move |row| self.point(row, block)))
            .collect()
    }
}

/// Outputs: groups of consecutive scalar outputs, a waveform's samples or one index.
#[derive(Clone, Debug, PartialEq)]
pub struct OutputGroup {
    /// The output's name.
    pub name: String,
    /// Whether the output is a waveform or an index.
    pub kind: OutputKind,
    /// Range of the scalar outputs it covers.
    pub columns: std::ops::Range<usize>,
}

/// Saltelli's sums over the base rows of a design, taken as the rows' outputs arrive,
/// for the estimates and every bootstrap draw at once: a study never holds more than a
/// batch of outputs.
///
/// A bootstrap draw picks N base rows with replacement (seeded, `seed + k` for draw k);
/// draw k's sums weigh each row by the number of times it was picked, the estimates'
/// sums weigh each row once. A row whose outputs never arrive (a failed simulation)
/// weighs nothing: a draw is then a resample of the kept rows, of Binomial(N, kept/N)
/// size, N_kept on average.
///
/// Per output column c, with outputs shifted by K_c (the first row's f(A)) so that the
/// sums of squares do not cancel, and D_i = f(AB_i) − f(A), the sums over rows are of
/// f(A) + f(B) and of each D_i; per group, summed over its columns, of
/// (f(A) − K)² + (f(B) − K)², (f(B) − K)·D_i and D_i². These give every group's
/// variance and estimators exactly, the centring at f̄ included (f̄ is known only at the
/// end: the main estimator's sum is corrected by (f̄ − K_c)·Σ D_i per column).
pub struct SaltelliSums {
    dims: usize,
    columns: usize,
    groups: Vec<OutputGroup>,
    rows: usize,
    /// Bootstrap draws.
    bootstrap: usize,
    /// `picks[k * rows + j]`: how often draw k picked row j.
    picks: Vec<u32>,
    /// K_c, from the first row added.
    shift: Vec<f64>,
    /// Σ over every point of the rows added of f − K_c, per column.
    point_sums: Vec<f64>,
    /// Points added per column.
    points: usize,
    /// The sums, [`SaltelliSums::terms`] per draw, the estimates' first.
    sums: Vec<f64>,
}

impl SaltelliSums {
    /// Sums for a design of `rows` base rows and `dims` dimensions whose outputs are
    /// laid out in `groups`, with `bootstrap` draws seeded from `seed`.
    pub fn new(
        rows: usize,
        dims: usize,
        groups: &[OutputGroup],
        bootstrap: usize,
        seed: u64,
    ) -> SaltelliSums {
        let columns = groups.iter().map(|g| g.columns.end).max().unwrap_or(0);
        let mut picks = vec![0u32; bootstrap * rows];
        if rows > 0 {
            picks.par_chunks_mut(rows).enumerate().for_each(|(k, p)| {
                let mut rng = ChaCha8Rng::seed_from_u64(seed.wrapping_add(k as u64));
                for _ in 0..rows {
                    p[rng.random_range(0..rows)] += 1;
                }
            });
        }
        let mut sums = SaltelliSums {
            dims,
            columns,
            groups: groups.to_vec(),
            rows,
            bootstrap,
            picks,
            shift: Vec::new(),
            point_sums: vec![0.0; columns],
            points: 0,
            sums: Vec::new(),
        };
        sums.sums = vec![0.0; sums.terms() * (bootstrap + 1)];
        sums
    }

    /// Scalar outputs per point.
    pub fn columns(&self) -> usize {
        self.columns
    }

    /// Sums per draw: the weight, per column f(A) + f(B) and the d D_i, per group the
    /// squares, and the d main and d total products.
    fn terms(&self) -> usize {
        1 + self.columns * (1 + self.dims) + self.groups.len() * (1 + 2 * self.dims)
    }

    /// Add the base rows `rows` (each row at most once over all calls), whose outputs
    /// `values` are laid out row by row, each row's points A, B, AB_0 … AB_{d−1} one
    /// after the other, each point's [`SaltelliSums::columns`] outputs.
    pub fn add(&mut self, rows: &[usize], values: &[f64]) {
        let (c, blocks) = (self.columns, self.dims + 2);
        let per_row = blocks * c;
        assert_eq!(values.len(), rows.len() * per_row, "one value per point");
        if rows.is_empty() {
            return;
        }
        if self.shift.is_empty() {
            self.shift = values[..c].to_vec();
        }
        for row in values.chunks(per_row) {
            for point in row.chunks(c) {
                for ((s, &f), &k) in self.point_sums.iter_mut().zip(point).zip(&self.shift) {
                    *s += f - k;
                }
            }
        }
        self.points += rows.len() * blocks;
        let t = self.terms();
        let mut terms = vec![0.0; rows.len() * t];
        terms
            .par_chunks_mut(t)
            .zip(values.par_chunks(per_row))
            .for_each(|(out, v)| self.row_terms(v, out));
        // The draws' weights of these rows, one column per draw, the estimates' first.
        let r = rows.len();
        let mut weights = vec![1.0; r * (self.bootstrap + 1)];
        for (k, w) in weights[r..].chunks_mut(r).enumerate() {
            let picks = &self.picks[k * self.rows..(k + 1) * self.rows];
            for (w, &j) in w.iter_mut().zip(rows) {
                *w = f64::from(picks[j]);
            }
        }
        // sums (terms × draws) += terms (terms × rows) · weights (rows × draws), the
        // draws split among the threads.
        let terms = nalgebra::DMatrixView::from_slice(&terms, t, r);
        let draws = (self.bootstrap + 1).div_ceil(rayon::current_num_threads().max(1));
        self.sums
            .par_chunks_mut(t * draws)
            .zip(weights.par_chunks(r * draws))
            .for_each(|(sums, weights)| {
                let k = weights.len() / r;
                let mut sums = nalgebra::DMatrixViewMut::from_slice(sums, t, k);
                let weights = nalgebra::DMatrixView::from_slice(weights, r, k);
                sums.gemm(1.0, &terms, &weights, 1.0);
            });
    }

    /// One row's terms (see [`SaltelliSums::terms`]) from its outputs `v`.
    fn row_terms(&self, v: &[f64], out: &mut [f64]) {
        let (c, d, g) = (self.columns, self.dims, self.groups.len());
        let (fa, fb) = (&v[..c], &v[c..2 * c]);
        out[0] = 1.0;
        let (ab, rest) = out[1..].split_at_mut(c);
        let (diff, rest) = rest.split_at_mut(d * c);
        let (squares, rest) = rest.split_at_mut(g);
        let (main, total) = rest.split_at_mut(d * g);
        for (col, s) in ab.iter_mut().enumerate() {
            *s = (fa[col] - self.shift[col]) + (fb[col] - self.shift[col]);
        }
        for (i, diff) in diff.chunks_mut(c).enumerate() {
            let fab = &v[(2 + i) * c..(3 + i) * c];
            for ((x, &fab), &fa) in diff.iter_mut().zip(fab).zip(fa) {
                *x = fab - fa;
            }
        }
        let diff = &*diff;
        for (gi, group) in self.groups.iter().enumerate() {
            let cols = group.columns.clone();
            squares[gi] = cols
                .clone()
                .map(|col| {
                    let (a, b) = (fa[col] - self.shift[col], fb[col] - self.shift[col]);
                    a * a + b * b
                })
                .sum();
            for i in 0..d {
                let diff = &diff[i * c..(i + 1) * c];
                let (mut m, mut t) = (0.0, 0.0);
                for col in cols.clone() {
                    m += (fb[col] - self.shift[col]) * diff[col];
                    t += diff[col] * diff[col];
                }
                main[i * g + gi] = m;
                total[i * g + gi] = t;
            }
        }
    }

    /// Main and total indices of every group for draw `k` (0: the estimates).
    fn summaries(&self, k: usize) -> Vec<Summary> {
        let (c, d, g) = (self.columns, self.dims, self.groups.len());
        let s = &self.sums[k * self.terms()..(k + 1) * self.terms()];
        let w = s[0];
        let (ab, rest) = s[1..].split_at(c);
        let (diff, rest) = rest.split_at(d * c);
        let (squares, rest) = rest.split_at(g);
        let (main, total) = rest.split_at(d * g);
        // f̄ − K_c: the centre, from every point of the estimates' rows.
        let centre: Vec<f64> = self
            .point_sums
            .iter()
            .map(|s| s / self.points.max(1) as f64)
            .collect();
        self.groups
            .iter()
            .enumerate()
            .map(|(gi, group)| {
                let cols = group.columns.clone();
                // Σ_c Var(f_c) over A and B of this draw, about its own mean.
                let variance = squares[gi] / (2.0 * w)
                    - cols
                        .clone()
                        .map(|col| (ab[col] / (2.0 * w)).powi(2))
                        .sum::<f64>();
                let (main, total) = (0..d)
                    .map(|i| {
                        let diff = &diff[i * c..(i + 1) * c];
                        let correction: f64 = cols.clone().map(|col| centre[col] * diff[col]).sum();
                        let m = (main[i * g + gi] - correction) / w;
                        let t = total[i * g + gi] / (2.0 * w);
                        if w > 0.0 && variance > 0.0 {
                            (m / variance, t / variance)
                        } else {
                            (0.0, 0.0)
                        }
                    })
                    .unzip();
                Summary { main, total }
            })
            .collect()
    }

    /// Main and total indices (TAS for waveform groups) with their bootstrap intervals,
    /// the parameters of each output ordered by decreasing total index.
    pub fn finish(&self, names: &[ParamName]) -> Vec<OutputSensitivity> {
        let point = self.summaries(0);
        let draws: Vec<Vec<Summary>> = (1..=self.bootstrap)
            .into_par_iter()
            .map(|k| self.summaries(k))
            .collect();
        self.groups
            .iter()
            .enumerate()
            .map(|(g, group)| {
                let interval = |pick: &dyn Fn(&Summary) -> f64| -> [f64; 2] {
                    let mut v: Vec<f64> = draws.iter().map(|draw| pick(&draw[g])).collect();
                    percentiles(&mut v)
                };
                let mut parameters: Vec<ParameterIndices> = names
                    .iter()
                    .enumerate()
                    .map(|(i, &name)| ParameterIndices {
                        name,
                        main: Estimate {
                            value: point[g].main[i],
                            ci95: interval(&|s| s.main[i]),
                        },
                        total: Estimate {
                            value: point[g].total[i],
                            ci95: interval(&|s| s.total[i]),
                        },
                    })
                    .collect();
                parameters.sort_by(|a, b| b.total.value.total_cmp(&a.total.value));
                OutputSensitivity {
                    output: group.name.clone(),
                    kind: group.kind,
                    ranking: parameters.iter().map(|p| p.name).collect(),
                    parameters,
                }
            })
            .collect()
    }
}

/// An index with its bootstrap 95 % interval.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Estimate {
    /// The estimate from all base rows.
    pub value: f64,
    /// 2.5 and 97.5 percentiles over the bootstrap draws.
    pub ci95: [f64; 2],
}

/// The indices of one parameter for one output.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ParameterIndices {
    /// Which parameter.
    pub name: ParamName,
    /// Main index S_M (TAS_M for a waveform).
    pub main: Estimate,
    /// Total index S_T (TAS_T for a waveform).
    pub total: Estimate,
}

/// The sensitivity of one output (a clinical index, or a waveform through TAS).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OutputSensitivity {
    /// Output name, e.g. `p_ao` or `p_sys`.
    pub output: String,
    /// `waveform` (indices are the variance-weighted time averages) or `index`.
    pub kind: OutputKind,
    /// Per parameter, ordered by decreasing total index.
    pub parameters: Vec<ParameterIndices>,
    /// The parameters by decreasing total index.
    pub ranking: Vec<ParamName>,
}

/// What kind of output.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OutputKind {
    /// A signal over the cycle, summarised by TAS_M and TAS_T.
    Waveform,
    /// A scalar index of the cycle.
    Index,
}

/// Base rows whose outputs a study holds at once.
const BATCH_ROWS: usize = 256;

/// Main and total indices (TAS for waveform groups) with bootstrap intervals, from the
/// model outputs `values[point][column]` at the points of `design`, laid out as
/// [`SaltelliDesign::points`].
pub fn analyse(
    design: &SaltelliDesign,
    names: &[ParamName],
    groups: &[OutputGroup],
    values: &[Vec<f64>],
    bootstrap: usize,
    seed: u64,
) -> Vec<OutputSensitivity> {
    let (n, d) = (design.rows(), design.dims);
    assert_eq!(values.len(), n * (d + 2), "one value per design point");
    let mut sums = SaltelliSums::new(n, d, groups, bootstrap, seed);
    let c = sums.columns();
    let mut batch = Vec::with_capacity(BATCH_ROWS.min(n) * (d + 2) * c);
    for start in (0..n).step_by(BATCH_ROWS) {
        let rows: Vec<usize> = (start..(start + BATCH_ROWS).min(n)).collect();
        batch.clear();
        for &j in &rows {
            for block in 0..d + 2 {
                batch.extend_from_slice(&values[block * n + j][..c]);
            }
        }
        sums.add(&rows, &batch);
    }
    sums.finish(names)
}

/// Main and total indices of every parameter for one output group.
struct Summary {
    main: Vec<f64>,
    total: Vec<f64>,
}

/// The 2.5 and 97.5 percentiles (linear interpolation), NaN without draws.
fn percentiles(v: &mut [f64]) -> [f64; 2] {
    if v.is_empty() {
        return [f64::NAN; 2];
    }
    v.sort_by(f64::total_cmp);
    let at = |q: f64| {
        let x = q * (v.len() - 1) as f64;
        let (lo, hi) = (x.floor() as usize, x.ceil() as usize);
        v[lo] + (v[hi] - v[lo]) * (x - lo as f64)
    };
    [at(0.025), at(0.975)]
}

/// How a model sensitivity study is set up.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SensitivitySetup {
    /// Which model: the closed or the open loop.
    pub model: Circulation,
    /// Nominal parameters.
    pub nominal: Params,
    /// Parameters varied, each uniform on its range; the others stay nominal.
    pub ranges: Vec<ParameterRange>,
    /// Base rows N (N·(d + 2) simulations).
    pub samples: usize,
    /// Samples per waveform over the cycle.
    pub points: usize,
    /// Bootstrap draws for the intervals.
    pub bootstrap: usize,
    /// Seed of the bootstrap.
    pub seed: u64,
}

/// One varied parameter and its range.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ParameterRange {
    /// Which parameter.
    pub name: ParamName,
    /// Lower end.
    pub lower: f64,
    /// Upper end.
    pub upper: f64,
    /// Where the range comes from.
    #[serde(default)]
    pub basis: RangeBasis,
}

/// Where a parameter's range comes from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RangeBasis {
    /// ± a fraction of the nominal value.
    #[default]
    Relative,
    /// Given explicitly.
    Given,
    /// A fit's 95 % interval, clipped to its box.
    Interval,
}

impl SensitivitySetup {
    /// Paper 1's study: every parameter but the period uniform on ±`spread` (0.1) of
    /// its nominal value, 100 samples per waveform, 100 bootstrap draws.
    pub fn relative(model: Circulation, nominal: Params, spread: f64, samples: usize) -> Self {
        let ranges = model
            .parameters()
            .iter()
            .filter(|&&n| n != ParamName::Period)
            .map(|&name| {
                let v = nominal.get(name);
                ParameterRange {
                    name,
                    lower: v * (1.0 - spread),
                    upper: v * (1.0 + spread),
                    basis: RangeBasis::Relative,
                }
            })
            .collect();
        SensitivitySetup {
            model,
            nominal,
            ranges,
            samples,
            points: 100,
            bootstrap: 100,
            seed: 1,
        }
    }
}

/// A study around a fitted twin: its free parameters vary, each over its 95 % interval
/// clipped to the fit's box (`use_intervals`), or over ±`spread` of its estimate where it
/// has no interval, sits at a bound, or intervals are not wanted; the parameters the fit
/// held fixed stay at their values. With intervals, the indices say how much of the
/// output's spread each parameter's remaining uncertainty after this visit causes: a
/// parameter the data pin down contributes little, one they leave open contributes much.
pub fn twin_setup(
    model: Circulation,
    estimate: Params,
    free: &[ParameterUncertainty],
    spread: f64,
    samples: usize,
    use_intervals: bool,
) -> SensitivitySetup {
    let ranges = free
        .iter()
        .filter(|u| u.name != ParamName::Period)
        .map(|u| {
            let v = estimate.get(u.name);
            let interval = u
                .ci95
                .filter(|_| use_intervals && u.at_bound.is_none())
                .map(|[lo, hi]| (lo.max(u.bounds[0]), hi.min(u.bounds[1])))
                .filter(|(lo, hi)| lo < hi && *lo > 0.0);
            let (lower, upper, basis) = match interval {
                Some((lo, hi)) => (lo, hi, RangeBasis::Interval),
                None => (v * (1.0 - spread), v * (1.0 + spread), RangeBasis::Relative),
            };
            ParameterRange {
                name: u.name,
                lower,
                upper,
                basis,
            }
        })
        .collect();
    SensitivitySetup {
        ranges,
        ..SensitivitySetup::relative(model, estimate, spread, samples)
    }
}

impl SensitivitySetup {
    /// Simulations the study runs, N·(d + 2).
    pub fn simulations(&self) -> usize {
        self.samples * (self.ranges.len() + 2)
    }

    /// Check that the study can run: at least one parameter varied, each a parameter of
    /// the model (not the period) once, on a finite positive range lower < upper, and
    /// at least 16 base rows.
    pub fn check(&self) -> Result<(), SensitivityError> {
        if self.ranges.is_empty() {
            return Err(SensitivityError::NothingVaried);
        }
        for (k, r) in self.ranges.iter().enumerate() {
            if !self.model.uses(r.name) || r.name == ParamName::Period {
                return Err(SensitivityError::NotInStudy(r.name));
            }
            if !(r.lower.is_finite() && r.upper.is_finite() && 0.0 < r.lower && r.lower < r.upper) {
                return Err(SensitivityError::Range(
                    r.name,
                    format!("needs 0 < lower < upper, got {} – {}", r.lower, r.upper),
                ));
            }
            if self.ranges[..k].iter().any(|o| o.name == r.name) {
                return Err(SensitivityError::Range(r.name, "given twice".into()));
            }
        }
        if self.samples < 16 {
            return Err(SensitivityError::TooFewSamples(self.samples));
        }
        Ok(())
    }
}

/// What a study is centred on.
#[derive(Clone, Copy, Debug)]
pub enum StudyCentre<'a> {
    /// A model at a nominal parameter set: every parameter but the period varies.
    Model(Circulation, Params),
    /// A fitted twin: its estimate, and the fit's free parameters with their intervals.
    Twin(Circulation, Params, &'a [ParameterUncertainty]),
}

/// How a user shapes a study (the flags of `hemotwin sensitivity`, the body of
/// `POST /v1/analyses/sensitivity`); the defaults are paper 1's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StudyChoices {
    /// Relative half-width of the ranges not given otherwise (0.1 = ±10 %).
    pub spread: f64,
    /// Around a twin: ±spread for every free parameter instead of its interval.
    pub relative: bool,
    /// Explicit ranges (lower, upper), replacing the relative or interval ones.
    pub ranges: BTreeMap<ParamName, (f64, f64)>,
    /// Parameters left out (they stay at the centre's value).
    pub fixed: Vec<ParamName>,
    /// Base samples N.
    pub samples: usize,
    /// Bootstrap draws.
    pub bootstrap: usize,
    /// Seed of the bootstrap.
    pub seed: u64,
}

impl Default for StudyChoices {
    fn default() -> Self {
        StudyChoices {
            spread: 0.1,
            relative: false,
            ranges: BTreeMap::new(),
            fixed: Vec::new(),
            samples: 2500,
            bootstrap: 100,
            seed: 1,
        }
    }
}

/// The study `choices` make around `centre`, checked ([`SensitivitySetup::check`]).
pub fn study_setup(
    centre: StudyCentre<'_>,
    choices: &StudyChoices,
) -> Result<SensitivitySetup, SensitivityError> {
    let spread = choices.spread;
    if !(spread > 0.0 && spread < 1.0) {
        return Err(SensitivityError::Spread(spread));
    }
    let mut setup = match centre {
        StudyCentre::Model(model, nominal) => {
            SensitivitySetup::relative(model, nominal, spread, choices.samples)
        }
        StudyCentre::Twin(model, estimate, free) => twin_setup(
            model,
            estimate,
            free,
            spread,
            choices.samples,
            !choices.relative,
        ),
    };
    if let Some(&name) = choices
        .fixed
        .iter()
        .find(|&&n| !setup.ranges.iter().any(|r| r.name == n))
    {
        return Err(SensitivityError::NotInStudy(name));
    }
    setup.ranges.retain(|r| !choices.fixed.contains(&r.name));
    for (&name, &(lower, upper)) in &choices.ranges {
        let range = setup
            .ranges
            .iter_mut()
            .find(|r| r.name == name)
            .ok_or(SensitivityError::NotInStudy(name))?;
        (range.lower, range.upper, range.basis) = (lower, upper, RangeBasis::Given);
    }
    setup.bootstrap = choices.bootstrap;
    setup.seed = choices.seed;
    setup.check()?;
    Ok(setup)
}

/// The result of a model sensitivity study.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SensitivityReport {
    /// The set-up.
    pub setup: SensitivitySetup,
    /// Simulations run, N·(d + 2).
    pub simulations: usize,
    /// Base rows dropped because a simulation of the row failed (no steady state).
    pub rows_dropped: usize,
    /// Waveforms P_ao, V_lv, Q_lvao (TAS) and the indices P_sys, P_dia, PP, MAP, SV,
    /// Q_max, EDV, ESV.
    pub outputs: Vec<OutputSensitivity>,
}

/// Why a study could not be run.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SensitivityError {
    /// A range is empty, reversed or not finite, or a parameter is repeated.
    #[error("range of {0}: {1}")]
    Range(ParamName, String),
    /// Too few base rows.
    #[error("at least 16 base samples are needed, got {0}")]
    TooFewSamples(usize),
    /// A parameter named in the request is not one the study varies.
    #[error(
        "{0} is not a parameter of this study (fixed, not in the model, or not free in the fit)"
    )]
    NotInStudy(ParamName),
    /// The relative half-width is not in (0, 1).
    #[error("spread must be above 0 and below 1, got {0}")]
    Spread(f64),
    /// Nothing left to vary.
    #[error("no parameter is left to vary")]
    NothingVaried,
    /// The progress callback asked to stop.
    #[error("the study was stopped")]
    Stopped,
    /// Too many rows failed.
    #[error("{failed} of {rows} base samples had a failed simulation")]
    Failures {
        /// Rows with a failure.
        failed: usize,
        /// Rows in all.
        rows: usize,
    },
}

/// The index outputs, in the order of [`SensitivityReport::outputs`] after the waveforms.
const INDEX_OUTPUTS: [&str; 8] = ["p_sys", "p_dia", "pp", "map", "sv", "q_max", "edv", "esv"];

/// Run a model sensitivity study: N·(d + 2) simulations on the rayon pool, then the
/// indices. Rows with a failed simulation are dropped (reported); over 1 % fails it.
/// `progress` is told the simulations started about a hundred times over the study
/// (from the worker threads); once it is cancelled the remaining simulations are
/// skipped and the study ends with [`SensitivityError::Stopped`].
pub fn model_sensitivity(
    setup: &SensitivitySetup,
    progress: &Progress,
) -> Result<SensitivityReport, SensitivityError> {
    setup.check()?;
    let d = setup.ranges.len();
    let design = SaltelliDesign::new(setup.samples, d);
    let opts = SimulationOptions {
        sampling: Sampling::Uniform(setup.points),
        ..Default::default()
    };
    let k = setup.points;
    let width = 3 * k + INDEX_OUTPUTS.len();
    let groups = study_groups(k);
    let n = design.rows();
    let blocks = d + 2;
    let mut sums = SaltelliSums::new(n, d, &groups, setup.bootstrap, setup.seed);
    let every = (setup.simulations() / 100).max(1);
    // The outputs of one batch of base rows, row by row, each row's points A, B, AB_0 …
    // in turn: a study holds these and the sums, never all its outputs.
    let per_row = blocks * width;
    let mut batch = vec![0.0; BATCH_ROWS.min(n) * per_row];
    let mut dropped = 0;
    for start in (0..n).step_by(BATCH_ROWS) {
        let rows = (start + BATCH_ROWS).min(n) - start;
        let batch = &mut batch[..rows * per_row];
        let succeeded: Vec<bool> = batch
            .par_chunks_mut(width)
            .enumerate()
            .map(|(slot, out)| {
                if !progress.tick_every(every) {
                    return false;
                }
                let (row, block) = (start + slot / blocks, slot % blocks);
                let mut p = setup.nominal;
                for (i, r) in setup.ranges.iter().enumerate() {
                    let x = design.coordinate(row, block, i);
                    p.set(r.name, r.lower + x * (r.upper - r.lower));
                }
                let Ok(sim) = simulate(setup.model, &p, &opts) else {
                    return false;
                };
                let ix = &sim.indices;
                out[..k].copy_from_slice(&sim.p_ao);
                out[k..2 * k].copy_from_slice(&sim.v_lv);
                out[2 * k..3 * k].copy_from_slice(&sim.q_ao);
                out[3 * k..].copy_from_slice(&[
                    ix.p_sys, ix.p_dia, ix.pp, ix.map, ix.sv, ix.q_max, ix.edv, ix.esv,
                ]);
                true
            })
            .collect();
        if progress.cancelled() {
            return Err(SensitivityError::Stopped);
        }
        // The rows whose simulations all succeeded, moved to the front.
        let mut kept = Vec::with_capacity(rows);
        for r in 0..rows {
            if succeeded[r * blocks..(r + 1) * blocks].iter().all(|&ok| ok) {
                batch.copy_within(r * per_row..(r + 1) * per_row, kept.len() * per_row);
                kept.push(start + r);
            } else {
                dropped += 1;
            }
        }
        sums.add(&kept, &batch[..kept.len() * per_row]);
    }
    if dropped * 100 > n {
        return Err(SensitivityError::Failures {
            failed: dropped,
            rows: n,
        });
    }
    let names: Vec<ParamName> = setup.ranges.iter().map(|r| r.name).collect();
    Ok(SensitivityReport {
        setup: setup.clone(),
        simulations: setup.simulations(),
        rows_dropped: dropped,
        outputs: sums.finish(&names),
    })
}

/// The study's outputs: the waveforms P_ao, V_lv and Q_lvao of `k` samples each, then
/// the indices.
fn study_groups(k: usize) -> Vec<OutputGroup> {
    let mut groups = vec![
        OutputGroup {
            name: "p_ao".into(),
            kind: OutputKind::Waveform,
            columns: 0..k,
        },
        OutputGroup {
            name: "v_lv".into(),
            kind: OutputKind::Waveform,
            columns: k..2 * k,
        },
        OutputGroup {
            name: "q_lvao".into(),
            kind: OutputKind::Waveform,
            columns: 2 * k..3 * k,
        },
    ];
    groups.extend(
        INDEX_OUTPUTS
            .iter()
            .enumerate()
            .map(|(i, name)| OutputGroup {
                name: (*name).into(),
                kind: OutputKind::Index,
                columns: 3 * k + i..3 * k + i + 1,
            }),
    );
    groups
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fit::uncertainty::{BoundSide, ParameterUncertainty};

    #[test]
    fn a_twin_varies_its_free_parameters_over_their_intervals_or_relatively() {
        let u = |name, ci95: Option<[f64; 2]>, at_bound| ParameterUncertainty {
            name,
            estimate: 1.0,
            bounds: [0.5, 3.0],
            at_bound,
            locally_identifiable: ci95.is_some(),
            se: None,
            relative_se: None,
            ci95,
            ci95_at_bound: [false; 2],
            interval: crate::fit::uncertainty::IntervalMethod::Local,
            local_ci95: ci95,
            box_share: None,
            determination: crate::fit::determination::Determination::Determined,
        };
        let free = [
            u(ParamName::RSys, Some([1.0, 1.2]), None),
            u(ParamName::CAo, Some([0.2, 1.5]), None),
            u(ParamName::EMax, None, None),
            u(ParamName::TPeak, Some([0.25, 0.35]), Some(BoundSide::Upper)),
        ];
        let setup = twin_setup(Circulation::Open, Params::PAPER1_TRUE, &free, 0.1, 64, true);
        let r: Vec<_> = setup
            .ranges
            .iter()
            .map(|r| (r.name, r.lower, r.upper, r.basis))
            .collect();
        assert_eq!(r[0], (ParamName::RSys, 1.0, 1.2, RangeBasis::Interval));
        // Clipped to the box.
        assert_eq!(r[1], (ParamName::CAo, 0.5, 1.5, RangeBasis::Interval));
        // No interval, or at a bound: ±10 % of the estimate.
        assert_eq!(r[2].3, RangeBasis::Relative);
        assert!((r[2].1 - 1.35).abs() < 1e-12 && (r[2].2 - 1.65).abs() < 1e-12);
        assert_eq!(r[3].3, RangeBasis::Relative);
        // Only the free parameters vary.
        assert_eq!(setup.ranges.len(), 4);
    }

    #[test]
    fn sobol_points_fill_the_cube_and_ab_matrices_swap_one_column() {
        let design = SaltelliDesign::new(64, 3);
        assert_eq!(design.rows(), 64);
        // The first 2^k points of a Sobol sequence put one point in each of the 2^k
        // dyadic intervals of every coordinate (after the skipped origin, 63 of 64).
        let mut halves = [0usize; 2];
        for row in &design.a {
            halves[(row[0] * 2.0) as usize] += 1;
        }
        assert!(halves[0].abs_diff(halves[1]) <= 1, "{halves:?}");
        let points = design.points();
        assert_eq!(points.len(), 64 * 5);
        let ab1 = &points[3 * 64 + 5];
        assert_eq!(ab1[0], design.a[5][0]);
        assert_eq!(ab1[1], design.b[5][1]);
        assert_eq!(ab1[2], design.a[5][2]);
        assert_eq!(design.point(5, 3), *ab1);
    }

    #[test]
    fn percentiles_interpolate() {
        let mut v: Vec<f64> = (0..=40).map(f64::from).collect();
        assert_eq!(percentiles(&mut v), [1.0, 39.0]);
    }
}
