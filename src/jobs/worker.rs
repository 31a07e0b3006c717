//! The job worker: claim a queued job → run it on the rayon pool → store its result
//! with the job's success in one transaction. A `fit` job runs paper 2's estimation of
//! one measurement with one model and stores the fit report; a `profile` job profiles
//! every free parameter of a stored fit ([`crate::fit::profile`]) and stores the
//! profiles; a `sensitivity` or `ssrm` job runs the study stored with it
//! ([`crate::analysis::sensitivity`], [`crate::analysis::ssrm`]) and stores its report.
//!
//! Progress (fits, or a sensitivity study's simulations, done of planned) is written as
//! they complete. A job cancelled
//! through the API is noticed at the next progress update and its remaining fits are
//! skipped. On shutdown a running job is stopped the same way and given back to the
//! queue; after a crash, jobs left `running` are re-queued at start on SQLite
//! ([`super::queue::requeue_running`]) and by any worker once their lease has ended
//! ([`super::queue::requeue_expired`]), and the UNIQUE job id of a fit keeps a re-run
//! from storing a second result.

use super::queue::{self, Job, JobKind, JobOutput};
use crate::analysis::report::FitReport;
use crate::analysis::sensitivity::{SensitivitySetup, model_sensitivity};
use crate::analysis::ssrm::{SsrmSetup, ssrm};
use crate::analysis::tracking::TrackedFit;
use crate::fit::estimate::EstimationOptions;
use crate::fit::fit_visit;
use crate::fit::profile::profiles;
use crate::fit::visit::fitted_likelihood;
use crate::metrics::Metrics;
use crate::progress::Progress;
use crate::store;
use crate::upload::PreparedVisit;
use sqlx::AnyPool;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use tokio::sync::{Notify, mpsc, oneshot, watch};

/// The worker's shared handles.
#[derive(Clone)]
pub struct Worker {
    /// The store's connection pool.
    pub pool: AnyPool,
    /// Pool the fits run on.
    pub threads: Arc<rayon::ThreadPool>,
    /// Wakes the worker when a job is queued.
    pub wake: Arc<Notify>,
    /// Metrics of the process.
    pub metrics: Arc<Metrics>,
    /// Name written into `locked_by`.
    pub name: String,
    /// Estimation settings.
    pub options: EstimationOptions,
    /// Attempts a job gets; a job claimed this often without finishing (the process
    /// stopped while running it) fails instead of being tried again.
    pub max_attempts: i64,
    /// Wall-clock limit of one job; a job still running then fails with the reason.
    pub time_limit: Duration,
    /// How long a claim holds a job; renewed every third of it while the job runs.
    pub lease: Duration,
}

/// Write a job's end to the store, retrying with backoff (0.1 s doubling, six tries)
/// when the database fails, so that a passing lock or I/O error does not leave the job
/// `running` until the next restart.
async fn with_retries<T, F, Fut>(what: &str, job: i64, mut write: F) -> anyhow::Result<T>
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = sqlx::Result<T>>,
{
    let mut delay = Duration::from_millis(100);
    for attempt in 1.. {
        match write().await {
            Ok(v) => return Ok(v),
            Err(e) if attempt < 6 => {
                tracing::warn!(job, attempt, error = %e, "cannot {what}; retrying");
                tokio::time::sleep(delay).await;
                delay *= 2;
            }
            Err(e) => return Err(anyhow::Error::new(e).context(format!("cannot {what} job {job}"))),
        }
    }
    unreachable!("the loop returns")
}

enum Outcome {
    Done,
    Empty,
}

impl Worker {
    /// Run until `shutdown` turns true.
    pub async fn run(self, mut shutdown: watch::Receiver<bool>) {
        loop {
            if *shutdown.borrow() {
                break;
            }
            match self.try_execute(&shutdown).await {
                Ok(Outcome::Done) => continue,
                Ok(Outcome::Empty) => {}
                Err(e) => tracing::error!(error = %format!("{e:#}"), "job worker error"),
            }
            tokio::select! {
                _ = self.wake.notified() => {}
                _ = tokio::time::sleep(Duration::from_millis(500)) => {}
                _ = shutdown.changed() => {}
            }
        }
    }

    /// Run queued jobs one after the other until none is left, on the caller's task, and
    /// return how many ran. Where [`Worker::run`] waits for wake-ups and timers, this
    /// ends exactly when the queue is empty: for tests and one-shot batch runs.
    pub async fn drain(&self) -> anyhow::Result<usize> {
        // The sender stays alive: a closed channel would read as a shutdown.
        let (_running, shutdown) = watch::channel(false);
        let mut ran = 0;
        while let Outcome::Done = self.try_execute(&shutdown).await? {
            ran += 1;
        }
        Ok(ran)
    }

    /// Claim and run one job, if any is queued.
    async fn try_execute(&self, shutdown: &watch::Receiver<bool>) -> anyhow::Result<Outcome> {
        let expired = queue::requeue_expired(&self.pool).await?;
        if expired > 0 {
            tracing::warn!(jobs = expired, "jobs whose lease expired are queued again");
            self.metrics.lease_expiries.inc_by(expired);
        }
        let gave_up = queue::fail_exhausted(&self.pool, self.max_attempts).await?;
        if gave_up > 0 {
            tracing::warn!(
                jobs = gave_up,
                max_attempts = self.max_attempts,
                "jobs failed after using up their attempts"
            );
            self.metrics.jobs_ended("failed", gave_up);
        }
        let Some(job) = queue::claim(&self.pool, &self.name, self.lease.as_secs_f64()).await?
        else {
            return Ok(Outcome::Empty);
        };
        let started = Instant::now();
        tracing::info!(job = job.id, model = %job.model, attempt = job.attempts, "job started");
        if let Ok(waited) = queue::queue_wait(&self.pool, job.id).await {
            self.metrics
                .job_started(job.kind.as_str(), job.model.as_str(), waited);
        }
        let outcome = self.execute(&job, shutdown.clone()).await;
        let seconds = started.elapsed().as_secs_f64();
        let millis = (seconds * 1000.0) as u64;
        match outcome {
            Ok(JobEnd::Succeeded(output)) => {
                let stored = with_retries("store the result of", job.id, || {
                    queue::succeed(&self.pool, &job, &self.name, &output)
                })
                .await?;
                if stored {
                    self.metrics.job_finished(
                        job.kind.as_str(),
                        job.model.as_str(),
                        "succeeded",
                        seconds,
                    );
                    tracing::info!(job = job.id, millis, "job succeeded");
                }
            }
            Ok(JobEnd::Stopped) => {
                self.metrics.job_finished(
                    job.kind.as_str(),
                    job.model.as_str(),
                    "stopped",
                    seconds,
                );
                if *shutdown.borrow() {
                    with_retries("hand back", job.id, || {
                        queue::release(&self.pool, job.id, &self.name)
                    })
                    .await?;
                    tracing::info!(job = job.id, "job handed back to the queue at shutdown");
                } else {
                    tracing::info!(job = job.id, "job cancelled");
                }
            }
            Err(reason) => {
                with_retries("fail", job.id, || {
                    queue::fail(&self.pool, job.id, &self.name, &reason)
                })
                .await?;
                self.metrics
                    .job_finished(job.kind.as_str(), job.model.as_str(), "failed", seconds);
                tracing::warn!(job = job.id, millis, %reason, "job failed");
            }
        }
        Ok(Outcome::Done)
    }

    async fn execute(&self, job: &Job, shutdown: watch::Receiver<bool>) -> Result<JobEnd, String> {
        let work = match job.kind {
            JobKind::Fit | JobKind::Profile | JobKind::Posterior => self.visit_work(job).await?,
            JobKind::Sensitivity | JobKind::Ssrm => analysis_work(job)?,
        };
        self.run_on_pool(job, shutdown, work).await
    }

    /// A fit of the job's measurement, or the profiles or the posterior of its fit.
    async fn visit_work(&self, job: &Job) -> Result<Work, String> {
        let measurement_id = job.measurement_id.ok_or("the job names no measurement")?;
        let row = store::measurements::get(&self.pool, measurement_id)
            .await
            .map_err(|e| format!("cannot load the measurement: {e}"))?
            .ok_or("the measurement no longer exists")?;
        let visit: PreparedVisit = row.prepared().map_err(|e| e.to_string())?;
        let circulation = job.model;
        let options = self.options.clone();
        if job.kind == JobKind::Fit {
            return Ok(Box::new(move |progress| {
                let report = fit_visit(&visit.measurement, circulation, &options, progress)
                    .map(|fit| FitReport::new(&visit.measurement, fit, visit.esv))
                    .map_err(|e| e.to_string())?;
                Ok(JobOutput::Fit {
                    tracking: encode(&TrackedFit::new(&report))?,
                    report: encode(&report)?,
                })
            }));
        }
        let fit_id = job.fit_id.ok_or("the profile job names no fit")?;
        let fit = store::fits::get(&self.pool, fit_id)
            .await
            .map_err(|e| format!("cannot load fit {fit_id}: {e}"))?
            .ok_or("the fit to profile no longer exists")?;
        let report = fit.report().map_err(|e| e.to_string())?;
        if job.kind == JobKind::Posterior {
            let settings: crate::posterior::PosteriorOptions = job
                .request()
                .map_err(|e| e.to_string())?
                .unwrap_or_default();
            return Ok(Box::new(move |progress| {
                let centre = report.uncertainty_centre();
                let fitted = crate::posterior::FittedVisit {
                    measurement: &visit.measurement,
                    circulation,
                    noise: report.likelihood.as_ref().map(|l| l.noise),
                    centre: &centre,
                    local: Some(&report.uncertainty),
                };
                crate::posterior::visit_posterior(&fitted, &options, &settings, progress)
                    .map_err(|e| e.to_string())
                    .and_then(|p| encode(&p))
                    .map(JobOutput::Posterior)
            }));
        }
        Ok(Box::new(move |progress| {
            let centre = report.uncertainty_centre();
            let (spec, x) = fitted_likelihood(
                &visit.measurement,
                circulation,
                report.likelihood.as_ref().map(|l| l.noise),
                &centre,
                &options,
            )
            .map_err(|e| e.to_string())?;
            let samples = visit.measurement.pressure.len();
            profiles(&spec, samples, &x, &options.trf, progress)
                .map_err(|e| e.to_string())
                .and_then(|p| encode(&p))
                .map(JobOutput::Profiles)
        }))
    }

    /// Run `work` on the rayon pool, writing its progress and stopping it when the job is
    /// cancelled or the worker shuts down.
    async fn run_on_pool(
        &self,
        job: &Job,
        shutdown: watch::Receiver<bool>,
        work: Work,
    ) -> Result<JobEnd, String> {
        let stop = Arc::new(AtomicBool::new(false));
        let (progress_tx, mut progress_rx) = mpsc::unbounded_channel::<usize>();
        let (done_tx, mut done_rx) = oneshot::channel();
        let stop_flag = stop.clone();
        self.threads.spawn(move || {
            let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                let report = |n: usize| {
                    let _ = progress_tx.send(n);
                    !stop_flag.load(Ordering::Relaxed)
                };
                work(&Progress::new(&report))
            }));
            let _ = done_tx.send(result);
        });
        let mut shutdown = shutdown;
        let deadline = tokio::time::sleep(self.time_limit);
        tokio::pin!(deadline);
        let mut timed_out = false;
        let mut renewal = tokio::time::interval(self.lease / 3);
        renewal.tick().await;
        let result = loop {
            tokio::select! {
                result = &mut done_rx => break result,
                _ = renewal.tick() => {
                    match queue::renew(&self.pool, job.id, &self.name, self.lease.as_secs_f64()).await {
                        Ok(true) => {
                            self.metrics.lease_renewals.inc();
                        }
                        // Cancelled, or taken over after an expired lease: stop.
                        Ok(false) => stop.store(true, Ordering::Relaxed),
                        Err(e) => tracing::warn!(job = job.id, error = %e, "cannot renew the lease"),
                    }
                }
                _ = &mut deadline, if !timed_out => {
                    timed_out = true;
                    stop.store(true, Ordering::Relaxed);
                }
                Some(n) = progress_rx.recv() => {
                    if job.kind.counts_fits() {
                        self.metrics.fits.inc();
                    }
                    let _ = queue::progress(&self.pool, job.id, &self.name, n as i64).await;
                    if !queue::still_running(&self.pool, job.id, &self.name).await.unwrap_or(true) {
                        stop.store(true, Ordering::Relaxed);
                    }
                }
                _ = shutdown.changed() => stop.store(true, Ordering::Relaxed),
            }
        };
        // Fits that completed after the last progress message was read still count.
        while progress_rx.try_recv().is_ok() {
            if job.kind.counts_fits() {
                self.metrics.fits.inc();
            }
        }
        if timed_out {
            return Err(format!(
                "the job exceeded its time limit of {} s and was stopped",
                self.time_limit.as_secs_f64()
            ));
        }
        if stop.load(Ordering::Relaxed) {
            return Ok(JobEnd::Stopped);
        }
        match result {
            Err(_) => Err("the fit worker stopped unexpectedly".into()),
            Ok(Err(_panic)) => {
                Err("internal error in the fit (a panic); the job was stopped".into())
            }
            Ok(Ok(Err(e))) => Err(e),
            Ok(Ok(Ok(output))) => Ok(JobEnd::Succeeded(output)),
        }
    }
}

/// An analysis job's study, from the set-up stored with it: everything it needs was
/// resolved when it was accepted (a twin's ranges included), so it reads nothing else.
fn analysis_work(job: &Job) -> Result<Work, String> {
    fn setup<T: serde::de::DeserializeOwned>(job: &Job) -> Result<T, String> {
        job.request()
            .map_err(|e| e.to_string())?
            .ok_or_else(|| "the analysis job has no request".to_string())
    }
    Ok(match job.kind {
        JobKind::Sensitivity => {
            let setup: SensitivitySetup = setup(job)?;
            Box::new(move |progress| {
                model_sensitivity(&setup, progress)
                    .map_err(|e| e.to_string())
                    .and_then(|report| encode(&report))
                    .map(JobOutput::Analysis)
            })
        }
        _ => {
            let setup: SsrmSetup = setup(job)?;
            Box::new(move |progress| {
                ssrm(&setup, progress)
                    .map_err(|e| e.to_string())
                    .and_then(|report| encode(&report))
                    .map(JobOutput::Analysis)
            })
        }
    })
}

/// A job's computation: given a progress callback (false = stop), what it produced or
/// why it failed.
type Work = Box<dyn FnOnce(&Progress) -> Result<JobOutput, String> + Send>;

fn encode(value: &impl serde::Serialize) -> Result<String, String> {
    serde_json::to_string(value).map_err(|e| format!("cannot encode the result: {e}"))
}

enum JobEnd {
    Succeeded(JobOutput),
    Stopped,
}
