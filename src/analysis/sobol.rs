//! The Saltelli estimator of Sobol main and total indices, model-independent: the
//! design, the streamed sums, and their bootstrap (paper 1, section 2.4, eqs. 4a–4b, and
//! for waveforms the variance-weighted time averages TAS_M and TAS_T, eqs. 5a–5b).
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
//! grows with the output's mean, so an output far from zero such as P_sys gets intervals
//! many times SALib's (docs/validation.md compares the two). The centre is taken once,
//! from all base rows, and kept for the bootstrap draws (as SALib does), so adding a
//! constant to f changes no index.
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
//! The outputs arrive a batch of base rows at a time: [`SaltelliSums`] keeps the sums
//! the estimators need for the estimates and for every bootstrap draw, so its memory
//! does not grow with N beyond each draw's row counts.

use crate::model::ParamName;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use sobol::Sobol;
use sobol::params::JoeKuoD6;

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
pub(super) const BATCH_ROWS: usize = 256;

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

#[cfg(test)]
mod tests {
    use super::*;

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
