//! Fitting the model to measurements: residual vectors (cost functions), the bounded
//! trust-region-reflective least-squares solver, and multi-start estimation.

pub mod trf;
