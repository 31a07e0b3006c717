//! hemotwin: personalised cardiovascular models for hypertension care.
//!
//! Data flow: a measurement (one pressure and one flow cycle plus cuff pressures and
//! stroke volume) → [`fit`] builds residuals from [`model`] simulations and runs bounded
//! trust-region-reflective least squares from many starts → an estimate with its
//! ensemble spread.
//!
//! `model` and `fit` are pure and synchronous: no I/O, no async runtime.

pub mod bench;
pub mod fit;
pub mod model;
