//! The lumped-parameter model: a left ventricle with time-varying elastance ejecting into
//! three-element Windkessel arteries, closed through a venous compartment or open onto a
//! fixed filling pressure (docs/model.md; thesis chapters 6–7, appendix A of paper 1).
//!
//! Pure and synchronous: [`simulate`] takes a [`Params`] set and returns one periodic
//! cycle as sampled waveforms plus clinical [`Indices`]. [`Windkessel`] is the arteries
//! alone, driven by a measured flow, for comparison with the combined model.

mod cycle;
mod elastance;
mod lanes;
mod params;
mod power;
mod simulate;
mod windkessel;

pub use cycle::{State, Tolerances};
pub use elastance::Activation;
pub use params::{Circulation, P_SV_OPEN, P_TH, ParamError, ParamName, Params};
pub use simulate::{
    Alignment, Convergence, FIT_LINEARISE_BELOW, FIT_SAMPLE_WINDOW, Indices, Sampling, Simulation,
    SimulationOptions, SteadyMethod, SteadyState, initial_state, simulate,
};
pub use windkessel::{Windkessel, harmonic_phasors};

/// Why a simulation could not be completed.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum SolveError {
    /// The parameter set is not a valid model.
    #[error(transparent)]
    InvalidParams(#[from] ParamError),
    /// The periodic steady state was not reached.
    #[error("no periodic steady state after {cycles} cycles (residual {residual:.3e})")]
    NotPeriodic {
        /// Best periodicity residual reached.
        residual: f64,
        /// Cycles integrated.
        cycles: usize,
    },
    /// The aortic valve never opened (or never closed) in the reported cycle.
    #[error("the ventricle does not eject: the aortic valve never opens and closes in the cycle")]
    NoEjection,
    /// The integrator needed a step below 1e-14·T.
    #[error("integrator step size underflow at t = {t} s")]
    StepSizeTooSmall {
        /// Time in the cycle, s.
        t: f64,
    },
    /// The integrator exceeded its step budget for one cycle.
    #[error("too many integrator steps in one cycle (at t = {t} s)")]
    TooManySteps {
        /// Time in the cycle, s.
        t: f64,
    },
    /// A valve switched more often than a physiological cycle allows.
    #[error("valve chatter at t = {t} s")]
    ValveChatter {
        /// Time in the cycle, s.
        t: f64,
    },
    /// The solution became NaN or infinite.
    #[error("non-finite state at t = {t} s")]
    NonFinite {
        /// Time in the cycle, s.
        t: f64,
    },
    /// A combination of options hemotwin does not provide.
    #[error("unsupported: {0}")]
    Unsupported(String),
    /// The requested sample times are unusable.
    #[error("invalid sampling: {reason}")]
    InvalidSampling {
        /// What is wrong.
        reason: String,
    },
}
