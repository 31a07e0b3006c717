//! The job queue and the worker that drains it.
//!
//! - [`queue`]: the `jobs` table, owned here and nowhere else: [`enqueue_visit`] stores
//!   an upload with its fit jobs in one transaction (the queue bound counted inside it),
//!   [`queue::enqueue_on_fit`] queues the profiles or the posterior of a stored fit, [`queue::cancel`]
//!   cancels; the worker's claim, lease renewal, progress and ending are there too.
//! - `worker`: claim a queued job → run it on the rayon pool → store what it produced
//!   with the job's success in one transaction.

pub mod queue;
mod worker;

pub use queue::{Job, JobKind, JobOutput, JobState, enqueue_visit};
pub use worker::Worker;
