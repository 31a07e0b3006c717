//! The closed loop's sampler coordinates about the profile path of C_sv
//! (`docs/posterior.md`, "The closed loop: sampled along its profile path").
//!
//! The data leave the venous compliance C_sv open over most of its box, and along it
//! the other parameters' conditional posterior moves and turns: at a visit's optimum
//! C_sv's conditional SD in its coordinate is a twentieth of its marginal one (it is
//! tied to R_sys and V_tot through the mean venous pressure), and V_tot's conditional
//! SD shrinks fourfold from C_sv = 5 to 60 mL/mmHg. No fixed mass matrix fits both
//! ends. So the other coordinates are sampled as deviations from their conditional
//! optimum at each C_sv, whitened by their conditional covariance there:
//!
//! z_o = m(z_c) + L(z_c)·ξ,
//!
//! with z_c C_sv's coordinate, m(z_c) the others' coordinates at the refit with C_sv
//! fixed (the profile of C_sv, [`crate::fit::profile::fixed_point`]), L(z_c) the upper
//! triangular square root of the inverse Gauss–Newton precision JᵀJ of the others
//! there, and ξ ~ about N(0, I) whatever C_sv. m and L are computed on a grid of z_c and
//! interpolated by natural cubic splines (constant beyond the grid, where θ is at the
//! box's end), so the map is a smooth bijection for any values they take; ln |∂z/∂u| = Σᵢ ln Lᵢᵢ(z_c).

use super::prior::Coordinate;
use crate::fit::problem::{FitProblem, FitSpec, JacobianMethod};
use crate::fit::profile::fixed_point;
use crate::fit::trf::{FiniteDifference, LeastSquaresProblem, TrfOptions};
use nalgebra::{DMatrix, DVector};

/// The grid of z_c: from −[`GRID_REACH`] to +[`GRID_REACH`] in steps of
/// [`GRID_STEP`]. At |z| = 9, θ lies within 10⁻⁴ of the box's end, so the conditional
/// optimum no longer moves and the path is held constant beyond (a linear continuation
/// sent the others away from it, and trajectories that reached there diverged).
const GRID_REACH: f64 = 9.0;
/// See [`GRID_REACH`].
const GRID_STEP: f64 = 0.5;

/// A natural cubic spline through values at z₀ + k·h, held constant beyond.
#[derive(Clone, Debug, PartialEq)]
struct Spline {
    z0: f64,
    h: f64,
    values: Vec<f64>,
    /// Second derivatives at the nodes (zero at both ends).
    curvature: Vec<f64>,
}

impl Spline {
    fn new(z0: f64, h: f64, values: Vec<f64>) -> Spline {
        let n = values.len();
        let mut curvature = vec![0.0; n];
        if n > 2 {
            // Tridiagonal system M[k−1] + 4 M[k] + M[k+1] = 6 Δ²y[k]/h², Thomas algorithm.
            let rhs: Vec<f64> = (1..n - 1)
                .map(|k| 6.0 * (values[k + 1] - 2.0 * values[k] + values[k - 1]) / (h * h))
                .collect();
            let m = rhs.len();
            let (mut c, mut d) = (vec![0.0; m], vec![0.0; m]);
            for k in 0..m {
                let denominator = 4.0 - if k > 0 { c[k - 1] } else { 0.0 };
                c[k] = 1.0 / denominator;
                d[k] = (rhs[k] - if k > 0 { d[k - 1] } else { 0.0 }) / denominator;
            }
            for k in (0..m).rev() {
                let next = if k + 1 < m { curvature[k + 2] } else { 0.0 };
                curvature[k + 1] = d[k] - c[k] * next;
            }
        }
        Spline {
            z0,
            h,
            values,
            curvature,
        }
    }

    /// The value and the derivative at z.
    fn at(&self, z: f64) -> (f64, f64) {
        let n = self.values.len();
        if n == 1 {
            return (self.values[0], 0.0);
        }
        let (y, m, h) = (&self.values, &self.curvature, self.h);
        let t = (z - self.z0) / h;
        if t <= 0.0 {
            return (y[0], 0.0);
        }
        if t >= (n - 1) as f64 {
            return (y[n - 1], 0.0);
        }
        let k = (t.floor() as usize).min(n - 2);
        let (a, b) = (k as f64 + 1.0 - t, t - k as f64);
        let value = a * y[k]
            + b * y[k + 1]
            + ((a * a * a - a) * m[k] + (b * b * b - b) * m[k + 1]) * h * h / 6.0;
        let derivative = (y[k + 1] - y[k]) / h
            + ((1.0 - 3.0 * a * a) * m[k] + (3.0 * b * b - 1.0) * m[k + 1]) * h / 6.0;
        (value, derivative)
    }
}

/// The others' conditional optimum and whitening factor along C_sv's coordinate.
#[derive(Clone, Debug, PartialEq)]
pub struct ProfilePath {
    /// Index of the path's parameter (C_sv) among the free parameters.
    pub along: usize,
    /// The other free parameters' indices, in order.
    others: Vec<usize>,
    /// m(z_c), one spline per other.
    mean: Vec<Spline>,
    /// L(z_c)'s upper triangle row by row, the diagonal as ln Lᵢᵢ.
    factor: Vec<Spline>,
}

/// The path at one grid node: the others' z and L.
struct Node {
    others_z: Vec<f64>,
    factor: Vec<f64>,
}

impl ProfilePath {
    /// The path of free parameter `along` of `spec` from the optimum `centre` (θ), or
    /// `None` where the refits or their curvature cannot be had at the optimum.
    pub fn new(
        spec: &FitSpec,
        samples: usize,
        coordinates: &[Coordinate],
        centre: &[f64],
        along: usize,
    ) -> Option<ProfilePath> {
        let others: Vec<usize> = (0..centre.len()).filter(|&k| k != along).collect();
        let steps = (GRID_REACH / GRID_STEP).round() as i64;
        let grid: Vec<f64> = (-steps..=steps).map(|k| k as f64 * GRID_STEP).collect();
        let z_hat = coordinates[along].z_of(centre[along]);
        let first = grid
            .iter()
            .enumerate()
            .min_by(|a, b| (a.1 - z_hat).abs().total_cmp(&(b.1 - z_hat).abs()))?
            .0;
        let trf = TrfOptions::default();
        let start: Vec<f64> = others.iter().map(|&k| centre[k]).collect();
        let mut nodes: Vec<Option<Node>> = (0..grid.len()).map(|_| None).collect();
        // Walk outward from the node nearest the optimum, each refit started from its
        // inner neighbour's; a node whose refit fails keeps its neighbour's values.
        for walk in [
            (first..grid.len()).collect::<Vec<_>>(),
            (0..=first).rev().collect(),
        ] {
            let mut from = start.clone();
            let mut previous: Option<usize> = None;
            for k in walk {
                if nodes[k].is_none() {
                    let value = coordinates[along].at(grid[k]).theta;
                    let point = fixed_point(spec, samples, centre, along, value, &from, &trf);
                    let node = point.cost.and_then(|_| {
                        node_at(spec, samples, coordinates, along, value, &point.others)
                    });
                    if node.is_some() {
                        from = point.others;
                    }
                    nodes[k] = node;
                }
                if nodes[k].is_none() {
                    let copy = previous.and_then(|p| nodes[p].as_ref()).map(|n| Node {
                        others_z: n.others_z.clone(),
                        factor: n.factor.clone(),
                    });
                    nodes[k] = copy;
                }
                previous = Some(k);
            }
        }
        let nodes: Vec<Node> = nodes.into_iter().collect::<Option<_>>()?;
        let spline = |f: &dyn Fn(&Node) -> f64| {
            Spline::new(grid[0], GRID_STEP, nodes.iter().map(f).collect())
        };
        let mean = (0..others.len())
            .map(|i| spline(&|n: &Node| n.others_z[i]))
            .collect();
        let factor = (0..nodes[0].factor.len())
            .map(|e| spline(&|n: &Node| n.factor[e]))
            .collect();
        Some(ProfilePath {
            along,
            others,
            mean,
            factor,
        })
    }

    /// m, dm/dz_c, L and dL/dz_c at z_c.
    fn at(&self, zc: f64) -> (Vec<f64>, Vec<f64>, DMatrix<f64>, DMatrix<f64>) {
        let n = self.others.len();
        let (m, dm): (Vec<f64>, Vec<f64>) = self.mean.iter().map(|s| s.at(zc)).unzip();
        let (mut l, mut dl) = (DMatrix::zeros(n, n), DMatrix::zeros(n, n));
        let mut e = 0;
        for i in 0..n {
            for j in i..n {
                let (v, dv) = self.factor[e].at(zc);
                if i == j {
                    l[(i, i)] = v.exp();
                    dl[(i, i)] = v.exp() * dv;
                } else {
                    l[(i, j)] = v;
                    dl[(i, j)] = dv;
                }
                e += 1;
            }
        }
        (m, dm, l, dl)
    }

    /// z (every parameter's own coordinate) at the sampler's u, with ln|∂z/∂u|.
    pub fn z_of_u(&self, u: &[f64]) -> (Vec<f64>, f64) {
        let zc = u[self.along];
        let (m, _, l, _) = self.at(zc);
        let xi = DVector::from_iterator(self.others.len(), self.others.iter().map(|&k| u[k]));
        let zo = DVector::from_vec(m) + &l * xi;
        let mut z = u.to_vec();
        for (i, &k) in self.others.iter().enumerate() {
            z[k] = zo[i];
        }
        (z, l.diagonal().iter().map(|d| d.ln()).sum())
    }

    /// The sampler's u at z.
    pub fn u_of_z(&self, z: &[f64]) -> Vec<f64> {
        let (m, _, l, _) = self.at(z[self.along]);
        let d = DVector::from_iterator(
            self.others.len(),
            self.others.iter().zip(&m).map(|(&k, m)| z[k] - m),
        );
        let xi = l.solve_upper_triangular(&d).unwrap_or(d);
        let mut u = z.to_vec();
        for (i, &k) in self.others.iter().enumerate() {
            u[k] = xi[i];
        }
        u
    }

    /// The gradient in u from the gradient `g` in z at u (in place).
    pub fn gradient_in_u(&self, u: &[f64], g: &mut [f64]) {
        let zc = u[self.along];
        let (_, dm, l, dl) = self.at(zc);
        let n = self.others.len();
        let xi = DVector::from_iterator(n, self.others.iter().map(|&k| u[k]));
        let go = DVector::from_iterator(n, self.others.iter().map(|&k| g[k]));
        let dzo = DVector::from_vec(dm) + &dl * &xi;
        let dlog_det: f64 = (0..n).map(|i| dl[(i, i)] / l[(i, i)]).sum();
        g[self.along] += go.dot(&dzo) + dlog_det;
        let gxi = l.transpose() * go;
        for (i, &k) in self.others.iter().enumerate() {
            g[k] = gxi[i];
        }
    }
}

/// The node of the path at C_sv = `value` with the others refitted to `others` (θ):
/// their coordinates and the factor L of their conditional covariance in z, from the
/// Gauss–Newton precision (JᵀJ with J's columns in z).
fn node_at(
    spec: &FitSpec,
    samples: usize,
    coordinates: &[Coordinate],
    along: usize,
    value: f64,
    others: &[f64],
) -> Option<Node> {
    let n = others.len();
    let mut theta = Vec::with_capacity(n + 1);
    theta.extend_from_slice(&others[..along]);
    theta.push(value);
    theta.extend_from_slice(&others[along..]);
    let problem = FitProblem::new(spec, samples, JacobianMethod::Exact);
    let bounds = spec.bounds();
    let x = DVector::from_column_slice(&theta);
    let r = problem.residuals(&x)?;
    let jacobian = problem.jacobian(&x, &r, (&bounds.0, &bounds.1), FiniteDifference::default())?;
    let index: Vec<usize> = (0..=n).filter(|&k| k != along).collect();
    let columns: Vec<DVector<f64>> = index
        .iter()
        .map(|&k| {
            let c = &coordinates[k];
            jacobian.column(k) * c.at(c.z_of(theta[k])).dtheta_dz
        })
        .collect();
    let jz = DMatrix::from_columns(&columns);
    let precision = jz.transpose() * jz;
    let cholesky = precision.cholesky()?;
    // Precision = R Rᵀ (R lower); the covariance is R⁻ᵀ R⁻¹, so L = R⁻ᵀ (upper).
    let r_inverse = cholesky
        .l()
        .solve_lower_triangular(&DMatrix::identity(n, n))?;
    let l = r_inverse.transpose();
    let mut factor = Vec::with_capacity(n * (n + 1) / 2);
    for i in 0..n {
        for j in i..n {
            let v = l[(i, j)];
            factor.push(if i == j { v.ln() } else { v });
        }
    }
    factor.iter().all(|v| v.is_finite()).then(|| Node {
        others_z: index
            .iter()
            .map(|&k| coordinates[k].z_of(theta[k]))
            .collect(),
        factor,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A natural cubic spline reproduces a straight line exactly inside its grid and
    /// holds its end values beyond, and follows a smooth curve to the accuracy its grid
    /// allows, with a derivative that matches central differences inside the grid.
    #[test]
    fn the_spline_interpolates_and_differentiates() {
        let line = Spline::new(
            -1.0,
            0.5,
            (0..9)
                .map(|k| 2.0 + 0.3 * (-1.0 + 0.5 * k as f64))
                .collect(),
        );
        for z in [-0.99, 0.1, 2.9, 2.99] {
            let (v, d) = line.at(z);
            assert!(
                (v - (2.0 + 0.3 * z)).abs() < 1e-12 && (d - 0.3).abs() < 1e-12,
                "{z}: {v} {d}"
            );
        }
        assert_eq!(line.at(-5.0), (2.0 - 0.3, 0.0));
        assert_eq!(line.at(7.0), (2.0 + 0.9, 0.0));
        let sine = Spline::new(0.0, 0.1, (0..41).map(|k| (0.1 * k as f64).sin()).collect());
        for z in [0.55, 1.234, 3.01] {
            assert!((sine.at(z).0 - f64::sin(z)).abs() < 1e-4, "{z}");
        }
        for z in [0.0001, 0.05, 1.234, 3.95] {
            let h = 1e-6;
            let fd = (sine.at(z + h).0 - sine.at(z - h).0) / (2.0 * h);
            assert!(
                (sine.at(z).1 - fd).abs() < 1e-6,
                "{z}: {} vs {fd}",
                sine.at(z).1
            );
        }
    }
}
