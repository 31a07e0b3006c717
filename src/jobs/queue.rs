//! The job queue, the `jobs` table: rows queued with their measurement, for a stored
//! fit, or with an analysis request; claimed atomically, leased while they run, finished
//! only by their claimant.

use crate::model::Circulation;
use crate::store::idempotency::{self, Claim};
use crate::store::measurements::{self, MeasurementRow, NewMeasurement};
use crate::store::{Dialect, begin_write};
use serde::{Deserialize, Serialize};
use sqlx::{AnyPool, FromRow};

/// Where a job is in its life (the `state` column; its CHECK lists the same names).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum JobState {
    /// Waiting for a worker.
    Queued,
    /// Claimed by a worker that holds its lease.
    Running,
    /// Finished with its result stored.
    Succeeded,
    /// Finished without a result; `error` says why.
    Failed,
    /// Cancelled through the API.
    Cancelled,
}

impl JobState {
    /// Every state, in the order of a job's life.
    pub const ALL: [JobState; 5] = [
        JobState::Queued,
        JobState::Running,
        JobState::Succeeded,
        JobState::Failed,
        JobState::Cancelled,
    ];

    /// The name stored and shown.
    pub fn as_str(self) -> &'static str {
        match self {
            JobState::Queued => "queued",
            JobState::Running => "running",
            JobState::Succeeded => "succeeded",
            JobState::Failed => "failed",
            JobState::Cancelled => "cancelled",
        }
    }

    /// Whether the job will not change any more.
    pub fn is_finished(self) -> bool {
        matches!(
            self,
            JobState::Succeeded | JobState::Failed | JobState::Cancelled
        )
    }
}

/// What a job computes (the `kind` column).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum JobKind {
    /// Paper 2's estimation of one measurement with one model.
    Fit,
    /// The profile likelihoods of a stored fit.
    Profile,
    /// The posterior of a stored fit (`crate::posterior`).
    Posterior,
    /// A Sobol sensitivity study (`analysis::sensitivity`), of a model or of a stored
    /// fit's twin.
    Sensitivity,
    /// A stepwise subset reduction study (`analysis::ssrm`).
    Ssrm,
}

impl JobKind {
    /// Every kind.
    pub const ALL: [JobKind; 5] = [
        JobKind::Fit,
        JobKind::Profile,
        JobKind::Posterior,
        JobKind::Sensitivity,
        JobKind::Ssrm,
    ];

    /// The name stored and shown.
    pub fn as_str(self) -> &'static str {
        match self {
            JobKind::Fit => "fit",
            JobKind::Profile => "profile",
            JobKind::Posterior => "posterior",
            JobKind::Sensitivity => "sensitivity",
            JobKind::Ssrm => "ssrm",
        }
    }

    /// Whether the job is an analysis (its result goes to `analyses`).
    pub fn is_analysis(self) -> bool {
        matches!(self, JobKind::Sensitivity | JobKind::Ssrm)
    }

    /// Whether its progress counts fits (a sensitivity study counts simulations, a
    /// posterior sampler iterations).
    pub fn counts_fits(self) -> bool {
        !matches!(self, JobKind::Sensitivity | JobKind::Posterior)
    }
}

/// A name that is not one of a column's values.
#[derive(Debug, thiserror::Error)]
#[error("unknown {column} {name:?}")]
pub struct UnknownName {
    column: &'static str,
    name: String,
}

impl std::str::FromStr for JobState {
    type Err = UnknownName;

    fn from_str(name: &str) -> Result<Self, Self::Err> {
        JobState::ALL
            .into_iter()
            .find(|s| s.as_str() == name)
            .ok_or_else(|| UnknownName {
                column: "job state",
                name: name.to_string(),
            })
    }
}

impl std::str::FromStr for JobKind {
    type Err = UnknownName;

    fn from_str(name: &str) -> Result<Self, Self::Err> {
        JobKind::ALL
            .into_iter()
            .find(|k| k.as_str() == name)
            .ok_or_else(|| UnknownName {
                column: "job kind",
                name: name.to_string(),
            })
    }
}

crate::text_column!(JobState);
crate::text_column!(JobKind);

/// A stored job.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, FromRow)]
pub struct Job {
    /// The row's id (the resource's id in its URL).
    pub id: i64,
    /// The measurement it fits (or whose fit it profiles or studies); none for an
    /// analysis of a model.
    pub measurement_id: Option<i64>,
    /// The model fitted, profiled or studied.
    pub model: Circulation,
    /// Fit the measurement, profile the parameters of `fit_id`, or run an analysis.
    pub kind: JobKind,
    /// The fit a `profile` job profiles, or whose twin a sensitivity study varies.
    pub fit_id: Option<i64>,
    /// An analysis' resolved set-up, JSON.
    pub request: Option<String>,
    /// Where the job is.
    pub state: JobState,
    /// Fits finished.
    pub fits_done: i64,
    /// Fits planned.
    pub fits_planned: i64,
    /// Times it was started.
    pub attempts: i64,
    /// Why it failed.
    pub error: Option<String>,
    /// Creation time.
    pub created_at: String,
    /// Start of the latest attempt.
    pub started_at: Option<String>,
    /// Until when the running job's worker holds it.
    pub lease_until: Option<String>,
    /// End time.
    pub finished_at: Option<String>,
    /// Last change.
    pub updated_at: String,
}

impl Job {
    /// The job's stored request as `T` (a posterior's sampler settings, an analysis'
    /// set-up); `None` when it was queued without one.
    pub fn request<T: serde::de::DeserializeOwned>(&self) -> sqlx::Result<Option<T>> {
        self.request
            .as_deref()
            .map(|text| crate::store::decode("jobs.request", text))
            .transpose()
    }
}

/// The columns of [`Job`].
macro_rules! columns {
    () => {
        "id, measurement_id, model, kind, fit_id, request, state, fits_done, fits_planned, \
         attempts, error, created_at, started_at, lease_until, finished_at, updated_at"
    };
}

/// The channel on which PostgreSQL announces queued jobs to idle workers
/// (`NOTIFY`, delivered at the enqueueing transaction's commit).
pub const JOBS_CHANNEL: &str = "hemotwin_jobs";

/// Announce queued jobs inside the transaction that queues them (PostgreSQL only;
/// a SQLite store has one process, woken in memory).
async fn announce(tx: &mut sqlx::AnyConnection) -> sqlx::Result<()> {
    if Dialect::of_connection(tx) == Dialect::Postgres {
        sqlx::query("SELECT pg_notify($1, '')")
            .bind(JOBS_CHANNEL)
            .execute(&mut *tx)
            .await?;
    }
    Ok(())
}

/// Store a measurement and queue one fit job per model in one transaction (with an
/// idempotency `claim`, recorded in it too), unless the queue would then hold more than
/// `queue_limit` jobs (`None`, nothing stored). The transaction holds the store's write
/// lock from its start ([`begin_write`]), so concurrent uploads are counted one after
/// the other and the bound holds exactly. Returns the measurement and its job ids.
pub async fn enqueue_visit(
    pool: &AnyPool,
    m: &NewMeasurement<'_>,
    models: &[Circulation],
    fits_planned: i64,
    queue_limit: i64,
    claim: Option<&Claim>,
) -> sqlx::Result<Option<(MeasurementRow, Vec<i64>)>> {
    let mut tx = begin_write(pool).await?;
    if queued(&mut *tx).await? + models.len() as i64 > queue_limit {
        return Ok(None);
    }
    let row = measurements::insert(&mut tx, m).await?;
    let mut jobs = Vec::new();
    for model in models {
        let id: i64 = sqlx::query_scalar(
            "INSERT INTO jobs (measurement_id, model, kind, fits_planned) VALUES ($1, $2, $3, $4)
             RETURNING id",
        )
        .bind(row.id)
        .bind(model)
        .bind(JobKind::Fit)
        .bind(fits_planned)
        .fetch_one(&mut *tx)
        .await?;
        jobs.push(id);
    }
    if let Some(claim) = claim {
        idempotency::record(&mut tx, claim, &format!("/v1/measurements/{}", row.id)).await?;
    }
    announce(&mut tx).await?;
    tx.commit().await?;
    Ok(Some((row, jobs)))
}

/// Claim the oldest queued job for `worker`, holding it for `lease_s` seconds. On
/// PostgreSQL the candidate row is locked with `FOR UPDATE SKIP LOCKED`, so that
/// workers claiming at once take different jobs without waiting for each other; SQLite
/// has one writer, and the single statement is atomic there.
pub async fn claim(pool: &AnyPool, worker: &str, lease_s: f64) -> sqlx::Result<Option<Job>> {
    let dialect = Dialect::of(pool);
    let lease_end = dialect.now_plus("$2");
    let lock = match dialect {
        Dialect::Sqlite => "",
        Dialect::Postgres => " FOR UPDATE SKIP LOCKED",
    };
    let sql = format!(
        "UPDATE jobs SET state = $3, locked_by = $1, attempts = attempts + 1,
             fits_done = 0, lease_until = {lease_end}, started_at = {{now}}, updated_at = {{now}}
         WHERE id = (SELECT id FROM jobs WHERE state = $4 ORDER BY id LIMIT 1{lock})
         RETURNING {}",
        columns!()
    );
    sqlx::query_as(dialect.sql(&sql))
        .bind(worker)
        .bind(lease_s)
        .bind(JobState::Running)
        .bind(JobState::Queued)
        .fetch_optional(pool)
        .await
}

/// Extend `worker`'s lease on running job `id` to `lease_s` seconds from now; false when
/// the job is no longer this worker's.
pub async fn renew(pool: &AnyPool, id: i64, worker: &str, lease_s: f64) -> sqlx::Result<bool> {
    let lease_end = Dialect::of(pool).now_plus("$1");
    let done = sqlx::query(sqlx::AssertSqlSafe(format!(
        "UPDATE jobs SET lease_until = {lease_end}
         WHERE id = $2 AND locked_by = $3 AND state = $4"
    )))
    .bind(lease_s)
    .bind(id)
    .bind(worker)
    .bind(JobState::Running)
    .execute(pool)
    .await?;
    Ok(done.rows_affected() > 0)
}

/// Put running jobs whose lease has expired back in the queue (their worker died or
/// hung; the attempt stays counted); returns how many. Any process may run this: the
/// lease, not the process that took it, says whether a job is still being worked on.
pub async fn requeue_expired(pool: &AnyPool) -> sqlx::Result<u64> {
    let done = sqlx::query(Dialect::of(pool).sql(
        "UPDATE jobs SET state = $1, locked_by = NULL, fits_done = 0, lease_until = NULL,
             updated_at = {now}
         WHERE state = $2 AND lease_until IS NOT NULL AND lease_until < {now}",
    ))
    .bind(JobState::Queued)
    .bind(JobState::Running)
    .execute(pool)
    .await?;
    Ok(done.rows_affected())
}

/// Fail the queued jobs that were already claimed `max_attempts` times without
/// finishing (each claim counts; a job handed back at a graceful shutdown gets its
/// attempt back); returns how many.
pub async fn fail_exhausted(pool: &AnyPool, max_attempts: i64) -> sqlx::Result<u64> {
    let mut tx = pool.begin().await?;
    let sql = format!(
        "UPDATE jobs SET state = $2, error = 'gave up after ' || attempts ||
             ' attempts: the process stopped while running this job each time',
             finished_at = {{now}}, updated_at = {{now}}
         WHERE state = $3 AND attempts >= $1
         RETURNING {}",
        columns!()
    );
    let failed: Vec<Job> = sqlx::query_as(Dialect::of(pool).sql(&sql))
        .bind(max_attempts)
        .bind(JobState::Failed)
        .bind(JobState::Queued)
        .fetch_all(&mut *tx)
        .await?;
    for job in &failed {
        crate::store::webhooks::record(&mut tx, job, false).await?;
    }
    tx.commit().await?;
    Ok(failed.len() as u64)
}

/// Record progress of a running job.
pub async fn progress(pool: &AnyPool, id: i64, worker: &str, fits_done: i64) -> sqlx::Result<()> {
    sqlx::query(Dialect::of(pool).sql(
        "UPDATE jobs SET fits_done = $1, updated_at = {now}
         WHERE id = $2 AND locked_by = $3 AND state = $4",
    ))
    .bind(fits_done)
    .bind(id)
    .bind(worker)
    .bind(JobState::Running)
    .execute(pool)
    .await?;
    Ok(())
}

/// A job on a stored fit: its profiles, or its posterior.
#[derive(Clone, Debug, PartialEq)]
pub struct FitJob<'a> {
    /// `Profile` or `Posterior`.
    pub kind: JobKind,
    /// The fit.
    pub fit_id: i64,
    /// Its measurement.
    pub measurement_id: i64,
    /// The model it was fitted with.
    pub model: Circulation,
    /// Work planned: refits of a profile, sampler iterations of a posterior.
    pub planned: i64,
    /// The job's resolved settings, JSON (a posterior's sampler settings).
    pub request: Option<&'a str>,
}

/// Queue `job` unless one of its kind is already queued or running for its fit: returns
/// that job then, with `false`. `None` when the queue holds `queue_limit` jobs; the count
/// and the insert share one transaction.
pub async fn enqueue_on_fit(
    pool: &AnyPool,
    job: &FitJob<'_>,
    queue_limit: i64,
) -> sqlx::Result<Option<(Job, bool)>> {
    let mut tx = begin_write(pool).await?;
    let existing: Option<Job> = sqlx::query_as(concat!(
        "SELECT ",
        columns!(),
        " FROM jobs WHERE kind = $1 AND fit_id = $2 AND state IN ($3, $4)
         ORDER BY id LIMIT 1"
    ))
    .bind(job.kind)
    .bind(job.fit_id)
    .bind(JobState::Queued)
    .bind(JobState::Running)
    .fetch_optional(&mut *tx)
    .await?;
    if let Some(existing) = existing {
        return Ok(Some((existing, false)));
    }
    if queued(&mut *tx).await? >= queue_limit {
        return Ok(None);
    }
    let created: Job = sqlx::query_as(concat!(
        "INSERT INTO jobs (measurement_id, model, kind, fit_id, fits_planned, request)
         VALUES ($1, $2, $3, $4, $5, $6) RETURNING ",
        columns!()
    ))
    .bind(job.measurement_id)
    .bind(job.model)
    .bind(job.kind)
    .bind(job.fit_id)
    .bind(job.planned)
    .bind(job.request)
    .fetch_one(&mut *tx)
    .await?;
    announce(&mut tx).await?;
    tx.commit().await?;
    Ok(Some((created, true)))
}

/// An analysis to queue.
#[derive(Clone, Debug, PartialEq)]
pub struct NewAnalysis {
    /// `Sensitivity` or `Ssrm`.
    pub kind: JobKind,
    /// Model studied.
    pub model: Circulation,
    /// The stored fit whose twin is studied, with its measurement.
    pub fit: Option<(i64, i64)>,
    /// The resolved set-up, JSON.
    pub request: String,
    /// Units of progress planned (simulations or fits).
    pub planned: i64,
}

/// Queue an analysis job, unless the queue holds `queue_limit` jobs (`None`), with an
/// idempotency `claim` recorded in the same transaction.
pub async fn enqueue_analysis(
    pool: &AnyPool,
    analysis: &NewAnalysis,
    queue_limit: i64,
    claim: Option<&Claim>,
) -> sqlx::Result<Option<Job>> {
    let mut tx = begin_write(pool).await?;
    if queued(&mut *tx).await? >= queue_limit {
        return Ok(None);
    }
    let job: Job = sqlx::query_as(concat!(
        "INSERT INTO jobs (measurement_id, model, kind, fit_id, request, fits_planned)
         VALUES ($1, $2, $3, $4, $5, $6) RETURNING ",
        columns!()
    ))
    .bind(analysis.fit.map(|(_, measurement)| measurement))
    .bind(analysis.model)
    .bind(analysis.kind)
    .bind(analysis.fit.map(|(fit, _)| fit))
    .bind(&analysis.request)
    .bind(analysis.planned)
    .fetch_one(&mut *tx)
    .await?;
    if let Some(claim) = claim {
        idempotency::record(&mut tx, claim, &format!("/v1/analyses/{}", job.id)).await?;
    }
    announce(&mut tx).await?;
    tx.commit().await?;
    Ok(Some(job))
}

/// Ids of the fit jobs of a measurement, oldest first.
pub async fn fit_job_ids(pool: &AnyPool, measurement_id: i64) -> sqlx::Result<Vec<i64>> {
    sqlx::query_scalar("SELECT id FROM jobs WHERE measurement_id = $1 AND kind = $2 ORDER BY id")
        .bind(measurement_id)
        .bind(JobKind::Fit)
        .fetch_all(pool)
        .await
}

/// Ids of the fit jobs of each of `measurement_ids`, oldest first (a measurement without
/// fit jobs is absent from the map); one query for a page of measurements.
pub async fn fit_job_ids_of(
    pool: &AnyPool,
    measurement_ids: &[i64],
) -> sqlx::Result<std::collections::HashMap<i64, Vec<i64>>> {
    let mut by_measurement = std::collections::HashMap::<i64, Vec<i64>>::new();
    if measurement_ids.is_empty() {
        return Ok(by_measurement);
    }
    let placeholders: Vec<String> = (2..measurement_ids.len() + 2)
        .map(|i| format!("${i}"))
        .collect();
    let sql = format!(
        "SELECT measurement_id, id FROM jobs WHERE kind = $1 AND measurement_id IN ({})
         ORDER BY measurement_id, id",
        placeholders.join(", ")
    );
    let mut query = sqlx::query_as::<_, (i64, i64)>(sqlx::AssertSqlSafe(sql)).bind(JobKind::Fit);
    for id in measurement_ids {
        query = query.bind(*id);
    }
    for (measurement_id, job_id) in query.fetch_all(pool).await? {
        by_measurement
            .entry(measurement_id)
            .or_default()
            .push(job_id);
    }
    Ok(by_measurement)
}

/// What a job produced, encoded for storage.
#[derive(Clone, Debug, PartialEq)]
pub enum JobOutput {
    /// A fit job's report and its tracking view, JSON.
    Fit {
        /// `analysis::report::FitReport`.
        report: String,
        /// `analysis::tracking::TrackedFit`.
        tracking: String,
    },
    /// A profile job's profiles, JSON.
    Profiles(String),
    /// A posterior job's posterior, JSON.
    Posterior(String),
    /// An analysis job's report, JSON.
    Analysis(String),
}

/// Finish a job with what it produced, and record its webhook deliveries, atomically;
/// false when the job is no longer this worker's (cancelled, or re-queued after its lease expired, meanwhile).
pub async fn succeed(
    pool: &AnyPool,
    job: &Job,
    worker: &str,
    output: &JobOutput,
) -> sqlx::Result<bool> {
    let mut tx = pool.begin().await?;
    let done = sqlx::query(Dialect::of(pool).sql(
        "UPDATE jobs SET state = $3, fits_done = fits_planned, finished_at = {now},
             updated_at = {now}, locked_by = NULL
         WHERE id = $1 AND locked_by = $2 AND state = $4",
    ))
    .bind(job.id)
    .bind(worker)
    .bind(JobState::Succeeded)
    .bind(JobState::Running)
    .execute(&mut *tx)
    .await?;
    if done.rows_affected() == 0 {
        return Ok(false);
    }
    match (output, job.fit_id, job.measurement_id) {
        (JobOutput::Profiles(profiles), Some(fit_id), _) => {
            crate::store::profiles::insert(&mut tx, job.id, fit_id, profiles).await?;
        }
        (JobOutput::Posterior(posterior), Some(fit_id), _) => {
            crate::store::posteriors::insert(&mut tx, job.id, fit_id, posterior).await?;
        }
        (JobOutput::Fit { report, tracking }, _, Some(measurement_id)) => {
            crate::store::fits::insert(
                &mut tx,
                job.id,
                measurement_id,
                job.model,
                report,
                tracking,
            )
            .await?;
        }
        (JobOutput::Analysis(result), _, _) => {
            crate::store::analyses::insert(&mut tx, job.id, result).await?;
        }
        (JobOutput::Profiles(_) | JobOutput::Posterior(_), None, _)
        | (JobOutput::Fit { .. }, _, None) => {
            return Err(sqlx::Error::Protocol(format!(
                "job {} produced a result it has no row to attach to",
                job.id
            )));
        }
    }
    crate::store::webhooks::record(&mut tx, job, true).await?;
    tx.commit().await?;
    Ok(true)
}

/// Fail a job with a reason, and record its webhook deliveries in the same transaction.
pub async fn fail(pool: &AnyPool, id: i64, worker: &str, error: &str) -> sqlx::Result<()> {
    let mut tx = pool.begin().await?;
    let sql = format!(
        "UPDATE jobs SET state = $4, error = $1, finished_at = {{now}}, updated_at = {{now}},
             locked_by = NULL
         WHERE id = $2 AND locked_by = $3 AND state = $5
         RETURNING {}",
        columns!()
    );
    let failed: Option<Job> = sqlx::query_as(Dialect::of(pool).sql(&sql))
        .bind(error)
        .bind(id)
        .bind(worker)
        .bind(JobState::Failed)
        .bind(JobState::Running)
        .fetch_optional(&mut *tx)
        .await?;
    if let Some(job) = failed {
        crate::store::webhooks::record(&mut tx, &job, false).await?;
    }
    tx.commit().await
}

/// Cancel a queued or running job; the job as it now is, or `None` if absent.
pub async fn cancel(pool: &AnyPool, id: i64) -> sqlx::Result<Option<Job>> {
    sqlx::query(Dialect::of(pool).sql(
        "UPDATE jobs SET state = $2, finished_at = {now}, updated_at = {now},
             locked_by = NULL
         WHERE id = $1 AND state IN ($3, $4)",
    ))
    .bind(id)
    .bind(JobState::Cancelled)
    .bind(JobState::Queued)
    .bind(JobState::Running)
    .execute(pool)
    .await?;
    get(pool, id).await
}

/// Delete a finished job (an analysis with its report; fits and profiles cascade too).
pub async fn delete(pool: &AnyPool, id: i64) -> sqlx::Result<bool> {
    let done = sqlx::query("DELETE FROM jobs WHERE id = $1 AND state IN ($2, $3, $4)")
        .bind(id)
        .bind(JobState::Succeeded)
        .bind(JobState::Failed)
        .bind(JobState::Cancelled)
        .execute(pool)
        .await?;
    Ok(done.rows_affected() > 0)
}

/// Put jobs left running by a previous process back in the queue; returns how many.
/// Only for a store that one process owns (SQLite): on a shared store another
/// process's running jobs are its own, and their leases say when they are lost.
pub async fn requeue_running(pool: &AnyPool) -> sqlx::Result<u64> {
    let done = sqlx::query(Dialect::of(pool).sql(
        "UPDATE jobs SET state = $1, locked_by = NULL, fits_done = 0, updated_at = {now}
         WHERE state = $2",
    ))
    .bind(JobState::Queued)
    .bind(JobState::Running)
    .execute(pool)
    .await?;
    Ok(done.rows_affected())
}

/// Give a job back to the queue (graceful shutdown), with its attempt back.
pub async fn release(pool: &AnyPool, id: i64, worker: &str) -> sqlx::Result<()> {
    let mut tx = pool.begin().await?;
    sqlx::query(Dialect::of(pool).sql(
        "UPDATE jobs SET state = $3, locked_by = NULL, fits_done = 0,
             attempts = CASE WHEN attempts > 0 THEN attempts - 1 ELSE 0 END, updated_at = {now}
         WHERE id = $1 AND locked_by = $2 AND state = $4",
    ))
    .bind(id)
    .bind(worker)
    .bind(JobState::Queued)
    .bind(JobState::Running)
    .execute(&mut *tx)
    .await?;
    announce(&mut tx).await?;
    tx.commit().await
}

/// Number of queued jobs, on the pool or inside a transaction (where enqueueing checks
/// the queue bound).
pub async fn queued<'e>(db: impl sqlx::AnyExecutor<'e>) -> sqlx::Result<i64> {
    sqlx::query_scalar("SELECT COUNT(*) FROM jobs WHERE state = $1")
        .bind(JobState::Queued)
        .fetch_one(db)
        .await
}

/// One job.
pub async fn get(pool: &AnyPool, id: i64) -> sqlx::Result<Option<Job>> {
    sqlx::query_as(concat!("SELECT ", columns!(), " FROM jobs WHERE id = $1"))
        .bind(id)
        .fetch_optional(pool)
        .await
}

/// Whether a job is still the given worker's running job (not cancelled).
pub async fn still_running(pool: &AnyPool, id: i64, worker: &str) -> sqlx::Result<bool> {
    let n: i64 = sqlx::query_scalar(
        "SELECT COUNT(*) FROM jobs WHERE id = $1 AND locked_by = $2 AND state = $3",
    )
    .bind(id)
    .bind(worker)
    .bind(JobState::Running)
    .fetch_one(pool)
    .await?;
    Ok(n > 0)
}

/// Which jobs a list holds: each field that is set narrows it.
#[derive(Clone, Debug, Default)]
pub struct JobFilter<'a> {
    /// Only jobs in this state.
    pub state: Option<JobState>,
    /// Only jobs of this kind.
    pub kind: Option<JobKind>,
    /// Only jobs of this measurement.
    pub measurement_id: Option<i64>,
    /// Only jobs changed at or after this time (RFC 3339 UTC).
    pub updated_since: Option<&'a str>,
    /// Only the jobs of participants in the cohorts of this scoped key, and those of no
    /// participant (studies around nominal parameters).
    pub within_key_cohorts: Option<i64>,
}

/// A page of jobs in id order, after id `after`, narrowed by `filter`.
pub async fn list(
    pool: &AnyPool,
    after: i64,
    limit: i64,
    filter: &JobFilter<'_>,
) -> sqlx::Result<Vec<Job>> {
    sqlx::query_as(concat!(
        "SELECT ",
        columns!(),
        " FROM jobs WHERE id > $1 AND ($2 IS NULL OR state = $2) AND ($3 IS NULL OR kind = $3)
         AND ($4 IS NULL OR measurement_id = $4) AND ($5 IS NULL OR updated_at >= $5)
         AND ($7 IS NULL OR measurement_id IS NULL OR measurement_id IN (
             SELECT m.id FROM measurements m JOIN participants p ON p.id = m.participant_id
             JOIN api_key_cohorts c ON c.cohort = p.cohort WHERE c.key_id = $7))
         ORDER BY id LIMIT $6"
    ))
    .bind(after)
    .bind(filter.state)
    .bind(filter.kind)
    .bind(filter.measurement_id)
    .bind(filter.updated_since)
    .bind(limit)
    .bind(filter.within_key_cohorts)
    .fetch_all(pool)
    .await
}

/// Seconds from a job's upload (creation) to the start of its current run.
pub async fn queue_wait(pool: &AnyPool, id: i64) -> sqlx::Result<f64> {
    let seconds = match Dialect::of(pool) {
        Dialect::Sqlite => "(julianday(started_at) - julianday(created_at)) * 86400.0",
        Dialect::Postgres => {
            "CAST(EXTRACT(EPOCH FROM CAST(started_at AS TIMESTAMPTZ) \
             - CAST(created_at AS TIMESTAMPTZ)) AS DOUBLE PRECISION)"
        }
    };
    sqlx::query_scalar(sqlx::AssertSqlSafe(format!(
        "SELECT {seconds} FROM jobs WHERE id = $1"
    )))
    .bind(id)
    .fetch_one(pool)
    .await
}
