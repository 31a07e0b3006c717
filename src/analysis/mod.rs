//! What users read from fits and the model: fit quality, conventional estimates, change
//! tracking across visits, and global sensitivity.
//!
//! * `sobol`: the Saltelli estimator of Sobol indices and its bootstrap, model-independent.
//! * `sensitivity`: the model study that runs the estimator on simulations.

pub mod cohort;
pub mod cohort_views;
pub mod plots;
pub mod report;
pub mod sensitivity;
pub mod sobol;
pub mod ssrm;
pub mod stats;
pub mod tracking;
pub mod whatif;
