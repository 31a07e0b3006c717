//! Fitting the model to measurements: residual vectors ([`cost`]), the visit's
//! likelihood ([`likelihood`]), the bounded trust-region-reflective solver ([`trf`]), the
//! thesis' set-ups ([`setup`]), one fitting problem ([`problem`]), multi-start
//! estimation ([`estimate`](mod@estimate)), how sure an estimate is ([`uncertainty`],
//! [`profile`], [`determination`]), one visit end to end ([`visit`]), the isolated
//! Windkessel beside it ([`windkessel`]) and synthetic data ([`synth`]).

pub mod cost;
pub mod determination;
pub mod estimate;
pub mod interval;
pub mod likelihood;
pub mod problem;
pub mod profile;
pub mod setup;
pub mod synth;
pub mod trf;
pub mod uncertainty;
pub mod visit;
pub mod windkessel;

pub use cost::{CostFunction, Scales, Target};
pub use estimate::{Estimate, EstimationOptions, StartScheme, estimate, fit_from};
pub use problem::{Bound, FitSpec};
pub use setup::{CuffErrors, Measurement};
pub use synth::{Noise, synthetic_measurement, synthetic_target};
pub use visit::{Objective, VisitFit, fit_visit};
