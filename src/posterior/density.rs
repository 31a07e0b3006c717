//! The log posterior density of a visit in the sampler's unconstrained coordinates
//! (`docs/posterior.md`): ln p(u | y) = ln L(θ(u)) + ln p(θ(u)) + ln |∂θ/∂u| + const,
//! with the visit's likelihood ([`crate::fit::likelihood`], `docs/likelihood.md`) and
//! each parameter's prior ([`Coordinate`]).
//!
//! The likelihood is the fit's: ln L = −½‖r(θ)‖² with every residual divided by its
//! noise SD, the waveform SDs held at the values they settled to at the optimum. Its
//! gradient is −Jᵀr from the exact residual Jacobian (the variational equations of the
//! periodic cycle), so one density evaluation is one differentiated simulation,
//! warm-started from the last one.
//!
//! The closed loop is sampled along the profile path of C_sv ([`ProfilePath`]): the
//! data leave C_sv open over most of its box while the other parameters' conditional
//! posterior moves and turns with it, which no fixed mass matrix follows.

use super::path::ProfilePath;
use super::prior::{Coordinate, Prior};
use crate::fit::problem::{FitProblem, FitSpec, JacobianMethod};
use crate::fit::trf::{FiniteDifference, LeastSquaresProblem};
use crate::model::{Circulation, ParamName};
use nalgebra::DVector;

/// The map from the sampler's unconstrained u to θ, with its log Jacobian.
#[derive(Clone, Debug, PartialEq)]
pub struct Unconstrained {
    coordinates: Vec<Coordinate>,
    path: Option<ProfilePath>,
}

impl Unconstrained {
    /// The map for `spec`'s free parameters with `priors`, about the optimum `centre`
    /// (θ): each parameter's own coordinate z ([`Coordinate`]), and in the closed loop
    /// with C_sv and another parameter free, the profile path of C_sv.
    pub fn new(spec: &FitSpec, samples: usize, priors: &[Prior], centre: &[f64]) -> Unconstrained {
        let coordinates: Vec<Coordinate> = spec
            .free
            .iter()
            .zip(priors)
            .map(|(b, p)| Coordinate::new(*b, *p))
            .collect();
        let along = spec.free.iter().position(|b| b.name == ParamName::CSv);
        let path = match along {
            Some(c) if spec.circulation == Circulation::Closed && spec.free.len() > 1 => {
                ProfilePath::new(spec, samples, &coordinates, centre, c)
            }
            _ => None,
        };
        Unconstrained { coordinates, path }
    }

    /// The coordinates, in the order of the free parameters.
    pub fn coordinates(&self) -> &[Coordinate] {
        &self.coordinates
    }

    /// The parameter whose profile path the others are sampled about (C_sv's index),
    /// if any: the others' sampler coordinates are then whitened deviations from it.
    pub fn path_parameter(&self) -> Option<usize> {
        self.path.as_ref().map(|p| p.along)
    }

    /// z (every parameter's own coordinate) at u, with ln|∂z/∂u|.
    fn z_of_u(&self, u: &[f64]) -> (Vec<f64>, f64) {
        match &self.path {
            Some(path) => path.z_of_u(u),
            None => (u.to_vec(), 0.0),
        }
    }

    /// θ at u.
    pub fn theta(&self, u: &[f64]) -> Vec<f64> {
        let (z, _) = self.z_of_u(u);
        self.coordinates
            .iter()
            .zip(&z)
            .map(|(c, z)| c.at(*z).theta)
            .collect()
    }

    /// u at θ.
    pub fn u(&self, theta: &[f64]) -> Vec<f64> {
        let z: Vec<f64> = self
            .coordinates
            .iter()
            .zip(theta)
            .map(|(c, t)| c.z_of(*t))
            .collect();
        match &self.path {
            Some(path) => path.u_of_z(&z),
            None => z,
        }
    }
}

/// The log posterior of one fitting problem.
pub struct LogPosterior<'a> {
    problem: FitProblem<'a>,
    map: Unconstrained,
    bounds: (DVector<f64>, DVector<f64>),
}

impl<'a> LogPosterior<'a> {
    /// The posterior of the likelihood `spec` (checked, `samples` waveform samples)
    /// through `map`.
    pub fn new(spec: &'a FitSpec, samples: usize, map: Unconstrained) -> LogPosterior<'a> {
        LogPosterior {
            problem: FitProblem::new(spec, samples, JacobianMethod::Exact),
            map,
            bounds: spec.bounds(),
        }
    }

    /// The map from u to θ.
    pub fn map(&self) -> &Unconstrained {
        &self.map
    }

    /// ln p(z | y) + const in the coordinates' own z, with its gradient.
    fn log_density_z(&self, z: &[f64], gradient: &mut [f64]) -> Option<f64> {
        let at: Vec<_> = self
            .map
            .coordinates
            .iter()
            .zip(z)
            .map(|(c, z)| c.at(*z))
            .collect();
        let theta = DVector::from_iterator(at.len(), at.iter().map(|a| a.theta));
        let r = self.problem.residuals(&theta)?;
        let jacobian = self.problem.jacobian(
            &theta,
            &r,
            (&self.bounds.0, &self.bounds.1),
            FiniteDifference::default(),
        )?;
        let dlog_likelihood = -(jacobian.transpose() * &r);
        let mut log_density = -0.5 * r.norm_squared();
        for (j, a) in at.iter().enumerate() {
            log_density += a.log_prior;
            gradient[j] = dlog_likelihood[j] * a.dtheta_dz + a.dlog_prior;
        }
        Some(log_density)
    }

    /// ln p(u | y) + const, writing its gradient into `gradient`; `None` where the
    /// model cannot be simulated or differentiated at θ(u).
    pub fn log_density(&self, u: &[f64], gradient: &mut [f64]) -> Option<f64> {
        let (z, log_jacobian) = self.map.z_of_u(u);
        let log_density = self.log_density_z(&z, gradient)? + log_jacobian;
        if let Some(path) = &self.map.path {
            path.gradient_in_u(u, gradient);
        }
        (log_density.is_finite() && gradient.iter().all(|g| g.is_finite())).then_some(log_density)
    }
}
