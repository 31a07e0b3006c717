//! What users read from fits and the model: fit quality, conventional estimates, change
//! tracking across visits, and global sensitivity.

pub mod cohort;
pub mod cohort_views;
pub mod plots;
pub mod report;
pub mod sensitivity;
pub mod ssrm;
pub mod stats;
pub mod tracking;
pub mod whatif;
