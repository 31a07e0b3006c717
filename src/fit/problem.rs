//! One fitting problem: which parameters are free, their bounds, the fixed values of
//! the rest, the cost function and its target; and the residual function the
//! trust-region solver minimises.

use super::cost::{CostFunction, Scales, Target, TargetError, residual_jacobian, residuals};
use super::trf::{FiniteDifference, LeastSquaresProblem, two_point_jacobian};
use crate::model::{
    Alignment, Circulation, FIT_LINEARISE_BELOW, FIT_SAMPLE_WINDOW, ParamError, ParamName, Params,
    Sampling, Simulation, SimulationOptions, State, simulate,
};
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};
use std::cell::Cell;

/// Lower and upper bound of one free parameter.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Bound {
    /// The parameter.
    pub name: ParamName,
    /// Lower bound.
    pub lower: f64,
    /// Upper bound.
    pub upper: f64,
}

/// Everything that defines a fit except its starting point.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FitSpec {
    /// Which model: the closed or the open loop.
    pub circulation: Circulation,
    /// Free parameters with their bounds, in the order of the optimisation vector.
    pub free: Vec<Bound>,
    /// Values of every parameter; the free ones are overwritten by the optimiser.
    pub base: Params,
    /// Cost function.
    pub cost: CostFunction,
    /// Normalising constants.
    pub scales: Scales,
    /// The data the cost compares the model with.
    pub target: Target,
}

/// A fit specification that cannot be run.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum SpecError {
    /// The target lacks what the cost needs.
    #[error(transparent)]
    Target(#[from] TargetError),
    /// No free parameter, a duplicate, or one the circulation does not use.
    #[error("free parameter `{name}`: {reason}")]
    Free {
        /// The parameter.
        name: ParamName,
        /// What is wrong.
        reason: String,
    },
    /// The fixed values do not form a valid model.
    #[error(transparent)]
    Base(#[from] ParamError),
    /// Nothing to fit.
    #[error("no free parameters")]
    NothingFree,
}

impl FitSpec {
    /// Validate the specification; returns the number of waveform samples.
    pub fn check(&self) -> Result<usize, SpecError> {
        if self.free.is_empty() {
            return Err(SpecError::NothingFree);
        }
        for (i, b) in self.free.iter().enumerate() {
            let reason = if !self.circulation.uses(b.name) {
                Some(format!(
                    "the {} loop has no such parameter",
                    self.circulation
                ))
            } else if self.free[..i].iter().any(|o| o.name == b.name) {
                Some("listed twice".to_string())
            } else if !(b.lower.is_finite() && b.upper.is_finite() && b.lower < b.upper) {
                Some(format!(
                    "bounds [{}, {}] must be finite and increasing",
                    b.lower, b.upper
                ))
            } else {
                None
            };
            if let Some(reason) = reason {
                return Err(SpecError::Free {
                    name: b.name,
                    reason,
                });
            }
        }
        // Free values are the optimiser's; validate the fixed ones with mid-box values.
        let mid: Vec<f64> = self
            .free
            .iter()
            .map(|b| 0.5 * (b.lower + b.upper))
            .collect();
        self.params_at(&mid).validate(self.circulation)?;
        Ok(self.target.check(&self.cost)?)
    }

    /// Lower and upper bounds as vectors.
    pub fn bounds(&self) -> (DVector<f64>, DVector<f64>) {
        (
            DVector::from_iterator(self.free.len(), self.free.iter().map(|b| b.lower)),
            DVector::from_iterator(self.free.len(), self.free.iter().map(|b| b.upper)),
        )
    }

    /// The full parameter set for optimisation vector `x`.
    pub fn params_at(&self, x: &[f64]) -> Params {
        let mut p = self.base;
        for (b, v) in self.free.iter().zip(x) {
            p.set(b.name, *v);
        }
        p
    }

    /// The optimisation vector of a parameter set.
    pub fn vector_of(&self, p: &Params) -> Vec<f64> {
        self.free.iter().map(|b| p.get(b.name)).collect()
    }

    /// Simulation settings that sample like the target: N uniform samples from
    /// aortic-valve opening, each the mean over a quarter of the sample spacing
    /// ([`FIT_SAMPLE_WINDOW`]) so that the cost is smooth in the parameters; a
    /// differentiated simulation may end on a linearised Newton step
    /// ([`FIT_LINEARISE_BELOW`]).
    pub fn simulation_options(&self, samples: usize) -> SimulationOptions {
        SimulationOptions {
            sampling: Sampling::Uniform(samples.max(2)),
            alignment: Alignment::ValveOpening,
            sample_window: FIT_SAMPLE_WINDOW,
            linearise_below: FIT_LINEARISE_BELOW,
            ..Default::default()
        }
    }
}

/// How the fit obtains the Jacobian of its residuals.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum JacobianMethod {
    /// Exact derivatives from the variational equations of the periodic cycle (one
    /// simulation with sensitivities instead of one per free parameter). A free period
    /// falls back to finite differences.
    #[default]
    Exact,
    /// SciPy's 2-point finite differences, as the thesis used.
    FiniteDifference,
}

/// The residual function of a [`FitSpec`]. It keeps the periodic state of its last
/// successful simulation as the warm start of the next one, which makes nearby
/// evaluations (finite-difference columns, the Jacobian at an accepted point) cost
/// about two cycles each.
pub struct FitProblem<'a> {
    spec: &'a FitSpec,
    options: SimulationOptions,
    jacobian: JacobianMethod,
    warm: Cell<Option<State>>,
    /// The point whose periodic state `warm` holds.
    warm_at: std::cell::RefCell<Vec<f64>>,
    /// d(V_sa, V_lv)/dθ of `warm`, when its simulation was differentiated.
    warm_slope: std::cell::RefCell<Vec<[f64; 2]>>,
    /// With exact Jacobians: the last simulation, differentiated, at `warm_at`.
    differentiated: std::cell::RefCell<Option<Simulation>>,
    evaluations: Cell<usize>,
}

impl<'a> FitProblem<'a> {
    /// A problem for a checked specification with `samples` waveform samples.
    pub fn new(spec: &'a FitSpec, samples: usize, jacobian: JacobianMethod) -> Self {
        let exact = jacobian == JacobianMethod::Exact
            && spec.free.iter().all(|b| b.name != ParamName::Period);
        FitProblem {
            spec,
            // Index-only costs still need a sampled cycle for P_sys, P_dia and Q_max.
            options: spec.simulation_options(if samples == 0 { 200 } else { samples }),
            jacobian: if exact {
                JacobianMethod::Exact
            } else {
                JacobianMethod::FiniteDifference
            },
            warm: Cell::new(None),
            warm_at: std::cell::RefCell::new(Vec::new()),
            warm_slope: std::cell::RefCell::new(Vec::new()),
            differentiated: std::cell::RefCell::new(None),
            evaluations: Cell::new(0),
        }
    }

    /// Use these integrator tolerances instead of the defaults (for derivative checks
    /// or extra accuracy).
    pub fn with_tolerances(mut self, tolerances: crate::model::Tolerances) -> Self {
        self.options.tolerances = tolerances;
        self
    }

    /// Simulations run so far, finite-difference ones included.
    pub fn evaluations(&self) -> usize {
        self.evaluations.get()
    }
}

impl FitProblem<'_> {
    /// The warm start for `x`: the last periodic state, moved to first order by the
    /// derivatives of its (V_sa, V_lv) when the last simulation had them (the closed
    /// loop's V_sv follows from V_tot), so that the first cycle at a trial point starts
    /// O(|Δθ|²) rather than O(|Δθ|) from its periodic state.
    fn warm_start_for(&self, x: &DVector<f64>) -> Option<State> {
        let warm = self.warm.get()?;
        let at = self.warm_at.borrow();
        let slope = self.warm_slope.borrow();
        if slope.len() != x.len() || at.len() != x.len() {
            return Some(warm);
        }
        let mut u = [warm[0], warm[2]];
        for (j, d) in slope.iter().enumerate() {
            let step = x[j] - at[j];
            u[0] += d[0] * step;
            u[1] += d[1] * step;
        }
        let moved = [u[0], warm[1], u[1]];
        Some(if u.iter().all(|v| v.is_finite() && *v > 0.0) {
            moved
        } else {
            warm
        })
    }

    /// Simulate at `x`, warm-started from the last successful simulation.
    fn simulate_at(&self, x: &DVector<f64>, sensitivities: bool) -> Option<Simulation> {
        let params = self.spec.params_at(x.as_slice());
        let options = SimulationOptions {
            warm_start: self.warm_start_for(x),
            start_is_periodic: self.warm_at.borrow().as_slice() == x.as_slice(),
            sensitivities: if sensitivities {
                self.spec.free.iter().map(|b| b.name).collect()
            } else {
                Vec::new()
            },
            ..self.options.clone()
        };
        self.evaluations.set(self.evaluations.get() + 1);
        let sim = simulate(self.spec.circulation, &params, &options).ok()?;
        self.warm.set(Some(sim.initial_state));
        *self.warm_at.borrow_mut() = x.as_slice().to_vec();
        *self.warm_slope.borrow_mut() = sim
            .sensitivities
            .as_ref()
            .map(|s| s.start.clone())
            .unwrap_or_default();
        Some(sim)
    }
}

impl LeastSquaresProblem for FitProblem<'_> {
    /// With exact Jacobians the residuals are simulated with their derivatives: the
    /// periodic solver then differentiates the cycle that confirms the periodic state
    /// (no cycle of its own), and the Jacobian at an accepted point, which the optimiser
    /// asks for next, is already there.
    fn residuals(&self, x: &DVector<f64>) -> Option<DVector<f64>> {
        let exact = self.jacobian == JacobianMethod::Exact;
        *self.differentiated.borrow_mut() = None;
        let sim = self.simulate_at(x, exact)?;
        let r = residuals(&self.spec.cost, &self.spec.scales, &self.spec.target, &sim);
        if exact {
            *self.differentiated.borrow_mut() = Some(sim);
        }
        Some(DVector::from_vec(r))
    }

    fn jacobian(
        &self,
        x: &DVector<f64>,
        f: &DVector<f64>,
        bounds: (&DVector<f64>, &DVector<f64>),
        step: FiniteDifference,
    ) -> Option<DMatrix<f64>> {
        if self.jacobian == JacobianMethod::FiniteDifference {
            return two_point_jacobian(|x| self.residuals(x), x, f, bounds, step);
        }
        let cached = self
            .differentiated
            .borrow_mut()
            .take()
            .filter(|_| self.warm_at.borrow().as_slice() == x.as_slice());
        let sim = match cached {
            Some(sim) => sim,
            None => self.simulate_at(x, true)?,
        };
        residual_jacobian(&self.spec.cost, &self.spec.scales, &sim)
            .filter(|j| j.nrows() == f.len() && j.iter().all(|v| v.is_finite()))
    }
}
