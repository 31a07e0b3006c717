//! The posterior of a visit (`docs/posterior.md`).

pub mod diagnostics;
