//! hemotwin: personalised cardiovascular models for hypertension care.
//!
//! Data flow: a visit's upload (one pressure and one flow cycle plus cuff pressures,
//! stroke volume and body size) → [`ingest`] prepares one uniform cycle → [`fit`] builds
//! residuals from [`model`] simulations and runs bounded trust-region-reflective least
//! squares from many starts → [`analysis`] turns the estimate into a report and tracks
//! changes across visits. The service wraps this: [`api`] (axum) stores uploads through
//! [`store`] (SQLite embedded, or PostgreSQL shared by many processes) and queues fits
//! that [`jobs`] runs on a rayon pool, in-process or in `hemotwin worker` processes;
//! a job's end is announced to subscribed receivers by [`webhooks`].
//!
//! `model`, `fit`, `ingest` and `analysis` are pure and synchronous: no I/O, no async
//! runtime; a script can call them directly.

pub mod analysis;
pub mod api;
pub mod bench;
pub mod fhir;
pub mod fit;
pub mod ingest;
pub mod jobs;
pub mod metrics;
pub mod model;
pub mod posterior;
pub mod progress;
pub mod server;
pub mod store;
pub mod upload;
pub mod webhooks;
