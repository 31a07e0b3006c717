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
//! The closed loop's venous pair is sampled non-centred ([`VenousPair`]): where the
//! data leave C_sv open, V_tot is held only through the mean venous pressure it implies,
//! MVP ≈ (V_tot − W)/C_sv, so V_tot's spread grows with C_sv, a funnel that a fixed
//! step size cannot traverse. Its sampler coordinate is the deviation of V_tot from
//! the ridge of constant MVP, in units of the MVP's SD.

use super::prior::{Coordinate, Prior};
use crate::fit::cost::CostFunction;
use crate::fit::problem::{FitProblem, FitSpec, JacobianMethod};
use crate::fit::trf::{FiniteDifference, LeastSquaresProblem};
use crate::model::{Circulation, ParamName, simulate};
use nalgebra::DVector;

/// The closed loop's (C_sv, V_tot) sampled as (z_c, η): z_v = μ(C) + s(C)·η, where
/// z_c and z_v are the two parameters' coordinates ([`Coordinate`]), μ(C) the z of the
/// V_tot that keeps the MVP at its value at the optimum, V_m(C) = V̂ + MVP̂·(C − Ĉ), and
/// s(C) = C·σ_mvp/(dV_tot/dz_v) the spread in z_v that one SD of the MVP assumption
/// allows at that C. Any smooth μ and s > 0 give a bijection; these make the posterior
/// of η about unit-scaled whatever C.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VenousPair {
    /// Index of C_sv among the free parameters.
    c: usize,
    /// Index of V_tot.
    v: usize,
    /// C_sv at the optimum, mL/mmHg.
    c_hat: f64,
    /// V_tot at the optimum, mL.
    v_hat: f64,
    /// The model's MVP at the optimum, mmHg.
    mvp_hat: f64,
    /// The MVP assumption's SD, mmHg.
    mvp_sd: f64,
}

/// The map from the sampler's unconstrained u to θ, with its log Jacobian.
#[derive(Clone, Debug, PartialEq)]
pub struct Unconstrained {
    coordinates: Vec<Coordinate>,
    venous: Option<VenousPair>,
}

/// Keep a ridge's centre this far inside the coordinate's range (|z| ≤ 6: within
/// 0.25 % of the box's ends).
const CENTRE_LIMIT: f64 = 6.0;

impl Unconstrained {
    /// The map for `spec`'s free parameters with `priors`, centred at `centre` (θ at
    /// the optimum, used by the closed loop's venous pair).
    pub fn new(spec: &FitSpec, samples: usize, priors: &[Prior], centre: &[f64]) -> Unconstrained {
        let coordinates: Vec<Coordinate> = spec
            .free
            .iter()
            .zip(priors)
            .map(|(b, p)| Coordinate::new(*b, *p))
            .collect();
        let index = |name| spec.free.iter().position(|b| b.name == name);
        let venous = match (
            spec.circulation,
            &spec.cost,
            index(ParamName::CSv),
            index(ParamName::VTot),
        ) {
            (Circulation::Closed, CostFunction::Likelihood(noise), Some(c), Some(v)) => simulate(
                spec.circulation,
                &spec.params_at(centre),
                &spec.simulation_options(samples),
            )
            .ok()
            .map(|sim| VenousPair {
                c,
                v,
                c_hat: centre[c],
                v_hat: centre[v],
                mvp_hat: sim.indices.mvp,
                mvp_sd: noise.mvp.sd,
            }),
            _ => None,
        };
        Unconstrained {
            coordinates,
            venous,
        }
    }

    /// The coordinates, in the order of the free parameters.
    pub fn coordinates(&self) -> &[Coordinate] {
        &self.coordinates
    }

    /// The free parameter sampled non-centred (V_tot's index), if any: its sampler
    /// coordinate is in units of the MVP's SD, not z.
    pub fn non_centred(&self) -> Option<usize> {
        self.venous.map(|pair| pair.v)
    }

    /// μ(C) and s(C) of the venous pair at z_c.
    fn ridge(&self, pair: &VenousPair, zc: f64) -> (f64, f64) {
        let (cc, vc) = (&self.coordinates[pair.c], &self.coordinates[pair.v]);
        let c = cc.at(zc).theta;
        let v_m = pair.v_hat + pair.mvp_hat * (c - pair.c_hat);
        let v_m = v_m.clamp(vc.bound.lower, vc.bound.upper);
        let mu = vc.z_of(v_m).clamp(-CENTRE_LIMIT, CENTRE_LIMIT);
        let s = c * pair.mvp_sd / vc.at(mu).dtheta_dz;
        (mu, s)
    }

    /// z (every parameter's own coordinate) at u, with ln|∂z/∂u|.
    fn z_of_u(&self, u: &[f64]) -> (Vec<f64>, f64) {
        let mut z = u.to_vec();
        let mut log_jacobian = 0.0;
        if let Some(pair) = &self.venous {
            let (mu, s) = self.ridge(pair, u[pair.c]);
            z[pair.v] = mu + s * u[pair.v];
            log_jacobian = s.ln();
        }
        (z, log_jacobian)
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
        let mut u: Vec<f64> = self
            .coordinates
            .iter()
            .zip(theta)
            .map(|(c, t)| c.z_of(*t))
            .collect();
        if let Some(pair) = &self.venous {
            let (mu, s) = self.ridge(pair, u[pair.c]);
            u[pair.v] = (u[pair.v] - mu) / s;
        }
        u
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
        if let Some(pair) = &self.map.venous {
            // z_v = μ(z_c) + s(z_c)·η: the chain rule through μ and s, which are cheap
            // closed forms, differentiated centrally.
            let (zc, eta) = (u[pair.c], u[pair.v]);
            let h = 1e-5 * (1.0 + zc.abs());
            let (mu_p, s_p) = self.map.ridge(pair, zc + h);
            let (mu_m, s_m) = self.map.ridge(pair, zc - h);
            let (_, s) = self.map.ridge(pair, zc);
            let (dmu, ds) = ((mu_p - mu_m) / (2.0 * h), (s_p - s_m) / (2.0 * h));
            let gv = gradient[pair.v];
            gradient[pair.c] += gv * (dmu + ds * eta) + ds / s;
            gradient[pair.v] = gv * s;
        }
        (log_density.is_finite() && gradient.iter().all(|g| g.is_finite())).then_some(log_density)
    }
}
