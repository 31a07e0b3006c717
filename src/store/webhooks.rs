//! Webhooks and their outbox (`webhooks`, `webhook_events`, `webhook_deliveries`,
//! `webhook_attempts`; docs/operations.md, "Webhooks"). The API makes, lists and deletes
//! webhooks; the queue calls [`record`] inside the transaction that ends a job, so a
//! delivery exists exactly when the job's end is committed; the delivery task claims
//! due deliveries ([`claim`]) and records each attempt ([`finish`]).

use super::Dialect;
use crate::jobs::{Job, JobKind};
use crate::webhooks::Event;
use serde::Serialize;
use sqlx::{AnyConnection, AnyPool, FromRow};

crate::text_column!(Event);

/// A webhook as stored, without its secret.
#[derive(Clone, Debug, PartialEq, Serialize, FromRow)]
pub struct Webhook {
    /// The row's id.
    pub id: i64,
    /// The key that made it.
    pub key_id: i64,
    /// Where deliveries are posted.
    pub url: String,
    /// Only events of participants in this cohort (none: every event the webhook's
    /// events name).
    pub cohort: Option<String>,
    /// The maker's note.
    pub description: Option<String>,
    /// Creation time.
    pub created_at: String,
    /// The events it receives.
    #[sqlx(skip)]
    pub events: Vec<Event>,
}

const WEBHOOK_COLUMNS: &str = "id, key_id, url, cohort, description, created_at";

/// What a new webhook is.
#[derive(Clone, Debug)]
pub struct NewWebhook<'a> {
    /// The key making it.
    pub key_id: i64,
    /// The receiver (checked by `crate::webhooks::address`).
    pub url: &'a str,
    /// The events it takes (distinct).
    pub events: &'a [Event],
    /// Its cohort filter.
    pub cohort: Option<&'a str>,
    /// A note.
    pub description: Option<&'a str>,
    /// The signing secret (`crate::webhooks::new_secret`).
    pub secret: &'a str,
}

/// Store a new webhook with its events in one transaction.
pub async fn create(pool: &AnyPool, new: &NewWebhook<'_>) -> sqlx::Result<Webhook> {
    let mut tx = pool.begin().await?;
    let sql = format!(
        "INSERT INTO webhooks (key_id, url, secret, cohort, description)
         VALUES ($1, $2, $3, $4, $5) RETURNING {WEBHOOK_COLUMNS}"
    );
    let mut webhook: Webhook = sqlx::query_as(sqlx::AssertSqlSafe(sql))
        .bind(new.key_id)
        .bind(new.url)
        .bind(new.secret)
        .bind(new.cohort)
        .bind(new.description)
        .fetch_one(&mut *tx)
        .await?;
    for event in new.events {
        sqlx::query("INSERT INTO webhook_events (webhook_id, event) VALUES ($1, $2)")
            .bind(webhook.id)
            .bind(*event)
            .execute(&mut *tx)
            .await?;
    }
    tx.commit().await?;
    webhook.events = new.events.to_vec();
    Ok(webhook)
}

/// The webhooks (whose cohort is one of `cohorts`, when given), by id.
pub async fn list(pool: &AnyPool, cohorts: Option<&[String]>) -> sqlx::Result<Vec<Webhook>> {
    let sql = format!("SELECT {WEBHOOK_COLUMNS} FROM webhooks ORDER BY id");
    let mut webhooks: Vec<Webhook> = sqlx::query_as(sqlx::AssertSqlSafe(sql))
        .fetch_all(pool)
        .await?;
    if let Some(cohorts) = cohorts {
        webhooks.retain(|w| w.cohort.as_ref().is_some_and(|c| cohorts.contains(c)));
    }
    let events: Vec<(i64, Event)> =
        sqlx::query_as("SELECT webhook_id, event FROM webhook_events ORDER BY webhook_id")
            .fetch_all(pool)
            .await?;
    for webhook in &mut webhooks {
        let mut mine: Vec<Event> = events
            .iter()
            .filter(|(id, _)| *id == webhook.id)
            .map(|(_, e)| *e)
            .collect();
        mine.sort_by_key(|e| Event::ALL.iter().position(|a| a == e));
        webhook.events = mine;
    }
    Ok(webhooks)
}

/// Webhook `id`, if it exists.
pub async fn get(pool: &AnyPool, id: i64) -> sqlx::Result<Option<Webhook>> {
    let sql = format!("SELECT {WEBHOOK_COLUMNS} FROM webhooks WHERE id = $1");
    let Some(mut webhook): Option<Webhook> = sqlx::query_as(sqlx::AssertSqlSafe(sql))
        .bind(id)
        .fetch_optional(pool)
        .await?
    else {
        return Ok(None);
    };
    let mut events: Vec<Event> =
        sqlx::query_scalar("SELECT event FROM webhook_events WHERE webhook_id = $1")
            .bind(id)
            .fetch_all(pool)
            .await?;
    events.sort_by_key(|e| Event::ALL.iter().position(|a| a == e));
    webhook.events = events;
    Ok(Some(webhook))
}

/// Delete webhook `id` with its pending and past deliveries; false if absent.
pub async fn delete(pool: &AnyPool, id: i64) -> sqlx::Result<bool> {
    let done = sqlx::query("DELETE FROM webhooks WHERE id = $1")
        .bind(id)
        .execute(pool)
        .await?;
    Ok(done.rows_affected() > 0)
}

/// What a job's end tells a receiver: the event and the resources to read. No health
/// data: ids and paths only.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EventData {
    /// The job that ended.
    pub job_id: i64,
    /// Its kind.
    pub kind: JobKind,
    /// `/v1/jobs/{job_id}`.
    pub job_url: String,
    /// The participant it concerns (none for a study around nominal parameters).
    pub participant_id: Option<i64>,
    /// The measurement it fits or whose fit it concerns.
    pub measurement_id: Option<i64>,
    /// The fit it made or concerns.
    pub fit_id: Option<i64>,
    /// What to read now: the fit, its profiles or posterior, the analysis; for a failed
    /// job, the job (its `error` says why).
    pub url: String,
}

/// A delivery's body (Standard Webhooks' payload shape: `type`, `timestamp`, `data`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Payload {
    /// The event's name.
    pub r#type: Event,
    /// When the job ended (RFC 3339 UTC).
    pub timestamp: String,
    /// What ended and where to read it.
    pub data: EventData,
}

/// The `webhook-id` of the event of job `job_id`'s end: the same on every attempt and
/// for every receiver (a job ends once).
pub fn event_id(job_id: i64, event: Event) -> String {
    format!("job-{job_id}.{}", event.as_str())
}

/// Write one delivery per webhook that takes the event of `job`'s end (it `succeeded`
/// or failed) and whose cohort filter matches the job's participant, on `tx`: the
/// transaction that ends the job. Returns how many were written.
pub async fn record(tx: &mut AnyConnection, job: &Job, succeeded: bool) -> sqlx::Result<u64> {
    let event = Event::of_job(job.kind, succeeded);
    let wanted: Option<i64> =
        sqlx::query_scalar("SELECT webhook_id FROM webhook_events WHERE event = $1 LIMIT 1")
            .bind(event)
            .fetch_optional(&mut *tx)
            .await?;
    if wanted.is_none() {
        return Ok(0);
    }
    let (finished_at, participant_id, cohort, made_fit): (
        Option<String>,
        Option<i64>,
        Option<String>,
        Option<i64>,
    ) = sqlx::query_as(
        "SELECT j.finished_at, m.participant_id, p.cohort,
                (SELECT f.id FROM fits f WHERE f.job_id = j.id)
         FROM jobs j LEFT JOIN measurements m ON m.id = j.measurement_id
              LEFT JOIN participants p ON p.id = m.participant_id
         WHERE j.id = $1",
    )
    .bind(job.id)
    .fetch_one(&mut *tx)
    .await?;
    let fit_id = job.fit_id.or(made_fit);
    let job_url = format!("/v1/jobs/{}", job.id);
    let url = match (succeeded, job.kind, fit_id) {
        (false, ..) => job_url.clone(),
        (true, JobKind::Fit, Some(fit)) => format!("/v1/fits/{fit}"),
        (true, JobKind::Profile, Some(fit)) => format!("/v1/fits/{fit}/profiles"),
        (true, JobKind::Posterior, Some(fit)) => format!("/v1/fits/{fit}/posterior"),
        (true, JobKind::Sensitivity | JobKind::Ssrm, _) => format!("/v1/analyses/{}", job.id),
        (true, _, None) => job_url.clone(),
    };
    let payload = Payload {
        r#type: event,
        timestamp: finished_at.unwrap_or_else(|| job.updated_at.clone()),
        data: EventData {
            job_id: job.id,
            kind: job.kind,
            job_url,
            participant_id,
            measurement_id: job.measurement_id,
            fit_id,
            url,
        },
    };
    let body = serde_json::to_string(&payload).map_err(|e| sqlx::Error::Encode(e.into()))?;
    // A webhook with a cohort filter takes only its cohort's participants; one without
    // takes every event it names.
    let done = sqlx::query(
        "INSERT INTO webhook_deliveries (webhook_id, event_id, event, payload)
         SELECT w.id, $1, $2, $3 FROM webhooks w
         WHERE EXISTS (SELECT 1 FROM webhook_events e WHERE e.webhook_id = w.id AND e.event = $2)
           AND (w.cohort IS NULL OR w.cohort = $4)
         ON CONFLICT (webhook_id, event_id) DO NOTHING",
    )
    .bind(event_id(job.id, event))
    .bind(event)
    .bind(body)
    .bind(cohort)
    .execute(&mut *tx)
    .await?;
    Ok(done.rows_affected())
}

/// A delivery claimed for an attempt, with where and how to send it.
#[derive(Clone, Debug, FromRow)]
pub struct Due {
    /// The delivery's id.
    pub id: i64,
    /// Its webhook.
    pub webhook_id: i64,
    /// The `webhook-id` header.
    pub event_id: String,
    /// The body.
    pub payload: String,
    /// Attempts so far, this one included.
    pub attempts: i64,
    /// Seconds since the retry window began (the event, or the last manual retry).
    pub window_age_s: f64,
    /// The receiver.
    pub url: String,
    /// The signing secret.
    pub secret: String,
}

/// Claim up to `limit` due deliveries for `worker` for `lease_s` seconds (an attempt
/// that outlives its lease, because its process died, is claimed again). On
/// PostgreSQL the rows are locked with `FOR UPDATE SKIP LOCKED`, so replicas claiming
/// at once take different deliveries.
pub async fn claim(
    pool: &AnyPool,
    worker: &str,
    lease_s: f64,
    limit: i64,
) -> sqlx::Result<Vec<Due>> {
    let dialect = Dialect::of(pool);
    let lease_end = dialect.now_plus("$2");
    let lock = match dialect {
        Dialect::Sqlite => "",
        Dialect::Postgres => " FOR UPDATE SKIP LOCKED",
    };
    let sql = format!(
        "UPDATE webhook_deliveries SET locked_by = $1, lease_until = {lease_end},
             attempts = attempts + 1
         WHERE id IN (SELECT id FROM webhook_deliveries
                      WHERE state = 'pending' AND next_attempt_at <= {{now}}
                        AND (lease_until IS NULL OR lease_until < {{now}})
                      ORDER BY next_attempt_at, id LIMIT $3{lock})
         RETURNING id"
    );
    let ids: Vec<i64> = sqlx::query_scalar(dialect.sql(&sql))
        .bind(worker)
        .bind(lease_s)
        .bind(limit)
        .fetch_all(pool)
        .await?;
    let mut due = Vec::with_capacity(ids.len());
    let age = dialect.seconds_since("d.window_start");
    for id in ids {
        let sql = format!(
            "SELECT d.id, d.webhook_id, d.event_id, d.payload, d.attempts,
                    {age} AS window_age_s, w.url, w.secret
             FROM webhook_deliveries d JOIN webhooks w ON w.id = d.webhook_id
             WHERE d.id = $1 AND d.locked_by = $2"
        );
        let row: Option<Due> = sqlx::query_as(sqlx::AssertSqlSafe(sql))
            .bind(id)
            .bind(worker)
            .fetch_optional(pool)
            .await?;
        due.extend(row);
    }
    Ok(due)
}

/// One attempt as recorded.
#[derive(Clone, Debug, PartialEq, Serialize, FromRow)]
pub struct Attempt {
    /// 1 for the first.
    pub attempt: i64,
    /// When it began.
    pub at: String,
    /// The receiver's HTTP status; none when no answer came.
    pub status: Option<i64>,
    /// What went wrong (a refused address, a timeout, a status that is not 2xx).
    pub error: Option<String>,
    /// The start of the answer's body (at most 1 KiB, as text).
    pub response: Option<String>,
    /// How long it took, ms.
    pub duration_ms: i64,
}

/// What becomes of a delivery after an attempt.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Outcome {
    /// The receiver answered 2xx.
    Delivered,
    /// Try again in this many seconds.
    RetryIn(f64),
    /// The retry window is over.
    Failed,
}

/// Deliveries neither delivered nor failed.
pub async fn pending(pool: &AnyPool) -> sqlx::Result<i64> {
    sqlx::query_scalar("SELECT COUNT(*) FROM webhook_deliveries WHERE state = 'pending'")
        .fetch_one(pool)
        .await
}

/// Record `attempt` of delivery `id` and what becomes of the delivery, if `worker`
/// still holds it; false otherwise (deleted, or re-claimed after its lease ended).
pub async fn finish(
    pool: &AnyPool,
    id: i64,
    worker: &str,
    attempt: &Attempt,
    outcome: Outcome,
) -> sqlx::Result<bool> {
    let dialect = Dialect::of(pool);
    let mut tx = pool.begin().await?;
    let (state, delay) = match outcome {
        Outcome::Delivered => ("delivered", 0.0),
        Outcome::RetryIn(s) => ("pending", s),
        Outcome::Failed => ("failed", 0.0),
    };
    let next = dialect.now_plus("$4");
    let sql = format!(
        "UPDATE webhook_deliveries SET state = $3, next_attempt_at = {next},
             locked_by = NULL, lease_until = NULL,
             finished_at = CASE WHEN $3 = 'pending' THEN NULL ELSE {{now}} END
         WHERE id = $1 AND locked_by = $2"
    );
    let done = sqlx::query(dialect.sql(&sql))
        .bind(id)
        .bind(worker)
        .bind(state)
        .bind(delay)
        .execute(&mut *tx)
        .await?;
    if done.rows_affected() == 0 {
        return Ok(false);
    }
    sqlx::query(
        "INSERT INTO webhook_attempts (delivery_id, attempt, at, status, error, response, duration_ms)
         VALUES ($1, $2, $3, $4, $5, $6, $7)
         ON CONFLICT (delivery_id, attempt) DO NOTHING",
    )
    .bind(id)
    .bind(attempt.attempt)
    .bind(&attempt.at)
    .bind(attempt.status)
    .bind(&attempt.error)
    .bind(&attempt.response)
    .bind(attempt.duration_ms)
    .execute(&mut *tx)
    .await?;
    tx.commit().await?;
    Ok(true)
}

/// The store's time now, as stored (an attempt's `at`).
pub async fn now(pool: &AnyPool) -> sqlx::Result<String> {
    sqlx::query_scalar(Dialect::of(pool).sql("SELECT {now}"))
        .fetch_one(pool)
        .await
}

/// Free every delivery's claim: at the start of the one process of a SQLite store, no
/// attempt can still be running. Returns how many were held.
pub async fn release_all(pool: &AnyPool) -> sqlx::Result<u64> {
    let done = sqlx::query(
        "UPDATE webhook_deliveries SET locked_by = NULL, lease_until = NULL
         WHERE locked_by IS NOT NULL",
    )
    .execute(pool)
    .await?;
    Ok(done.rows_affected())
}

/// A delivery as `GET /v1/webhooks/{id}/deliveries` shows it.
#[derive(Clone, Debug, PartialEq, Serialize, FromRow)]
pub struct Delivery {
    /// The row's id.
    pub id: i64,
    /// Its webhook.
    pub webhook_id: i64,
    /// The `webhook-id` header, the same on every attempt.
    pub event_id: String,
    /// The event.
    pub event: Event,
    /// `pending`, `delivered` or `failed`.
    pub state: String,
    /// Attempts so far.
    pub attempts: i64,
    /// When the next attempt is due (for a pending delivery).
    pub next_attempt_at: Option<String>,
    /// When the event was recorded.
    pub created_at: String,
    /// When it was delivered or given up.
    pub finished_at: Option<String>,
    /// The body sent, JSON.
    #[serde(skip)]
    pub payload: String,
    /// Each attempt, first to last.
    #[sqlx(skip)]
    #[serde(skip)]
    pub attempt_log: Vec<Attempt>,
}

const DELIVERY_COLUMNS: &str = "id, webhook_id, event_id, event, state, attempts,
     CASE WHEN state = 'pending' THEN next_attempt_at END AS next_attempt_at, created_at,
     finished_at, payload";

/// Webhook `webhook_id`'s deliveries after id `after` (in `state`, when given), at
/// most `limit`, by id, each with its attempts.
pub async fn deliveries(
    pool: &AnyPool,
    webhook_id: i64,
    state: Option<&str>,
    after: i64,
    limit: i64,
) -> sqlx::Result<Vec<Delivery>> {
    let sql = format!(
        "SELECT {DELIVERY_COLUMNS} FROM webhook_deliveries
         WHERE webhook_id = $1 AND id > $2 AND ($3 IS NULL OR state = $3)
         ORDER BY id LIMIT $4"
    );
    let mut found: Vec<Delivery> = sqlx::query_as(sqlx::AssertSqlSafe(sql))
        .bind(webhook_id)
        .bind(after)
        .bind(state)
        .bind(limit)
        .fetch_all(pool)
        .await?;
    for delivery in &mut found {
        delivery.attempt_log = attempts(pool, delivery.id).await?;
    }
    Ok(found)
}

async fn attempts(pool: &AnyPool, delivery_id: i64) -> sqlx::Result<Vec<Attempt>> {
    sqlx::query_as(
        "SELECT attempt, at, status, error, response, duration_ms FROM webhook_attempts
         WHERE delivery_id = $1 ORDER BY attempt",
    )
    .bind(delivery_id)
    .fetch_all(pool)
    .await
}

/// Why a delivery cannot be retried now.
#[derive(Debug, thiserror::Error)]
pub enum RetryError {
    /// No such delivery of that webhook.
    #[error("there is no such delivery")]
    NotFound,
    /// An attempt is being made now.
    #[error("delivery {0} is being attempted now; its outcome shows in its attempts")]
    InFlight(i64),
    /// The store failed.
    #[error(transparent)]
    Database(#[from] sqlx::Error),
}

/// Deliver delivery `id` of webhook `webhook_id` again, at once, with a new retry
/// window: a failed or delivered one is pending again (same `event_id`), a pending one
/// is due now. Refused while an attempt is in flight.
pub async fn retry(pool: &AnyPool, webhook_id: i64, id: i64) -> Result<Delivery, RetryError> {
    let done = sqlx::query(Dialect::of(pool).sql(
        "UPDATE webhook_deliveries SET state = 'pending', next_attempt_at = {now},
             window_start = {now}, finished_at = NULL
         WHERE id = $1 AND webhook_id = $2 AND (lease_until IS NULL OR lease_until < {now})",
    ))
    .bind(id)
    .bind(webhook_id)
    .execute(pool)
    .await?;
    let sql = format!(
        "SELECT {DELIVERY_COLUMNS} FROM webhook_deliveries WHERE id = $1 AND webhook_id = $2"
    );
    let found: Option<Delivery> = sqlx::query_as(sqlx::AssertSqlSafe(sql))
        .bind(id)
        .bind(webhook_id)
        .fetch_optional(pool)
        .await?;
    match (found, done.rows_affected()) {
        (None, _) => Err(RetryError::NotFound),
        (Some(_), 0) => Err(RetryError::InFlight(id)),
        (Some(mut delivery), _) => {
            delivery.attempt_log = attempts(pool, id).await?;
            Ok(delivery)
        }
    }
}
