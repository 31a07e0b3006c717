//! What users read from fits: fit quality, conventional estimates, and change tracking
//! across visits.

pub mod plots;
pub mod report;
pub mod tracking;
