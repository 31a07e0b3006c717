//! The audit trail's request side: the key check begins a [`Pending`] entry for every
//! authenticated `/v1` request and finishes it with the answer's status, without
//! waiting for the database — entries go to a background writer that batches them into
//! `audit_events` ([`AuditLog::spawn`]) — and `GET /v1/audit` (admin) reads them
//! (docs/operations.md, "Audit trail").

use super::extract::QueryParams;
use super::{ApiError, AppState, Paged};
use crate::store::audit::{self, Event, Filter, NewEvent, Subject};
use axum::extract::State;
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::{Json, Router};
use serde::Deserialize;
use sqlx::AnyPool;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;
use tokio::sync::{Notify, mpsc, watch};
use tokio::task::JoinHandle;

pub fn router() -> Router<AppState> {
    Router::new().route("/v1/audit", get(list))
}

/// Entries written per transaction at most.
const BATCH: usize = 512;

/// The handle requests record through; the writer task owns the receiving end.
pub struct AuditLog {
    sender: mpsc::UnboundedSender<NewEvent>,
    /// Entries recorded by this process.
    sent: AtomicU64,
    /// Entries the writer has committed.
    written: Arc<AtomicU64>,
    /// Signalled after each commit.
    committed: Arc<Notify>,
}

impl AuditLog {
    /// The log and its writer: the writer commits what requests record, in batches, and
    /// deletes entries older than `retention_days` at start and hourly; once `close`
    /// turns true it commits what is left and ends. A failed commit is retried every
    /// second (logged), so an entry is lost only if the process dies first.
    pub fn spawn(
        pool: AnyPool,
        retention_days: u32,
        mut close: watch::Receiver<bool>,
    ) -> (Arc<AuditLog>, JoinHandle<()>) {
        let (sender, mut receiver) = mpsc::unbounded_channel();
        let written = Arc::new(AtomicU64::new(0));
        let committed = Arc::new(Notify::new());
        let log = Arc::new(AuditLog {
            sender,
            sent: AtomicU64::new(0),
            written: written.clone(),
            committed: committed.clone(),
        });
        let writer = tokio::spawn(async move {
            let mut prune = tokio::time::interval(Duration::from_secs(3600));
            let mut batch = Vec::with_capacity(BATCH);
            loop {
                tokio::select! {
                    n = receiver.recv_many(&mut batch, BATCH) => {
                        if n == 0 {
                            return;
                        }
                    }
                    _ = prune.tick() => {
                        match audit::prune(&pool, retention_days).await {
                            Ok(0) => {}
                            Ok(n) => tracing::info!(entries = n, retention_days, "audit entries pruned"),
                            Err(e) => tracing::warn!(error = %e, "cannot prune the audit trail"),
                        }
                        continue;
                    }
                    () = closed(&mut close) => {
                        while let Ok(e) = receiver.try_recv() {
                            batch.push(e);
                        }
                        let last_chance = tokio::time::Instant::now() + FINAL_COMMIT;
                        commit(&pool, &mut batch, &written, &committed, Some(last_chance)).await;
                        return;
                    }
                }
                commit(&pool, &mut batch, &written, &committed, None).await;
            }
        });
        (log, writer)
    }

    /// Record one request (never waits for the database).
    pub fn record(&self, event: NewEvent) {
        self.sent.fetch_add(1, Ordering::SeqCst);
        if self.sender.send(event).is_err() {
            tracing::error!("the audit writer has stopped; an audit entry is lost");
        }
    }

    /// Wait (at most 5 s) until everything this process recorded so far is committed,
    /// so that a reader sees the requests made before its own.
    async fn caught_up(&self) {
        let target = self.sent.load(Ordering::SeqCst);
        let deadline = tokio::time::Instant::now() + Duration::from_secs(5);
        loop {
            let notified = self.committed.notified();
            if self.written.load(Ordering::SeqCst) >= target {
                return;
            }
            if tokio::time::timeout_at(deadline, notified).await.is_err() {
                return;
            }
        }
    }
}

/// Resolves once `close` turns true (or its sender is gone).
async fn closed(close: &mut watch::Receiver<bool>) {
    let _ = close.wait_for(|c| *c).await;
}

/// How long the writer keeps retrying its last batch at shutdown before it gives up
/// (and logs how many entries are lost), so a database outage cannot hold the process.
const FINAL_COMMIT: Duration = Duration::from_secs(10);

/// Commit `batch` and empty it, retrying every second while the database refuses it:
/// without end while the service runs, until `deadline` at shutdown.
async fn commit(
    pool: &AnyPool,
    batch: &mut Vec<NewEvent>,
    written: &AtomicU64,
    done: &Notify,
    deadline: Option<tokio::time::Instant>,
) {
    if batch.is_empty() {
        return;
    }
    while let Err(e) = audit::append(pool, batch).await {
        if deadline.is_some_and(|d| tokio::time::Instant::now() >= d) {
            tracing::error!(error = %e, entries = batch.len(), "audit entries lost at shutdown");
            batch.clear();
            return;
        }
        tracing::warn!(error = %e, entries = batch.len(), "cannot write audit entries; retrying");
        tokio::time::sleep(Duration::from_secs(1)).await;
    }
    written.fetch_add(batch.len() as u64, Ordering::SeqCst);
    batch.clear();
    done.notify_waiters();
}

/// What the request to `path` (matched to `route`) concerns: the subject its id names
/// (a participant, measurement, fit, or job — an analysis is a job — whose participant
/// [`audit::participant_of`] finds) and the cohort of a cohort route.
pub fn subject_of(route: &str, path: &str) -> (Subject, Option<String>) {
    let mut id = None;
    let mut cohort = None;
    for (template, actual) in route.split('/').zip(path.split('/')) {
        match template {
            "{id}" => id = actual.parse::<i64>().ok(),
            "{tag}" => cohort = Some(actual.to_string()),
            _ => {}
        }
    }
    let subject = match (route.split('/').nth(2), id) {
        (Some("participants"), Some(id)) => Subject::Participant(id),
        (Some("measurements"), Some(id)) => Subject::Measurement(id),
        (Some("fits"), Some(id)) => Subject::Fit(id),
        (Some("jobs" | "analyses"), Some(id)) => Subject::Job(id),
        (_, Some(id)) => Subject::Other(id),
        _ => Subject::None,
    };
    (subject, cohort)
}

/// The subject a create made, from its answer's `Location`: a participant, or an
/// analysis (a job, whose participant is that of the fit it studies, if any).
pub fn created(route: &str, location: &str) -> Option<Subject> {
    let id = location.rsplit('/').next()?.parse().ok()?;
    match route {
        "/v1/participants" => Some(Subject::Participant(id)),
        "/v1/analyses/sensitivity" | "/v1/analyses/ssrm" => Some(Subject::Job(id)),
        _ => None,
    }
}

/// A request's audit entry while the request runs: [`Pending::finish`] records it with
/// the answer's status; a request dropped before (the client went away) is recorded on
/// drop with status 499, so a write that committed is never left without its entry.
pub struct Pending {
    log: Arc<AuditLog>,
    event: Option<NewEvent>,
}

impl Pending {
    /// The entry of `event` (its status set when it is finished).
    pub fn new(log: Arc<AuditLog>, event: NewEvent) -> Pending {
        Pending {
            log,
            event: Some(event),
        }
    }

    /// Record the entry with `status`.
    pub fn finish(mut self, status: u16) {
        if let Some(mut event) = self.event.take() {
            event.status = status;
            self.log.record(event);
        }
    }

    /// Replace the subject's ids (a create's answer names what it made).
    pub fn concerns(&mut self, resource_id: Option<i64>, participant_id: Option<i64>) {
        if let Some(event) = self.event.as_mut() {
            event.resource_id = resource_id;
            event.participant_id = participant_id;
        }
    }
}

impl Drop for Pending {
    fn drop(&mut self) {
        if let Some(mut event) = self.event.take() {
            event.status = CLIENT_CLOSED;
            self.log.record(event);
        }
    }
}

/// The status of a request the client abandoned before its answer (nginx's 499).
const CLIENT_CLOSED: u16 = 499;

/// `GET /v1/audit`'s query.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct AuditQuery {
    participant_id: Option<i64>,
    key_id: Option<i64>,
    since: Option<String>,
    until: Option<String>,
    after: Option<i64>,
    limit: Option<i64>,
}

async fn list(
    State(state): State<AppState>,
    QueryParams(q): QueryParams<AuditQuery>,
) -> Result<Response, ApiError> {
    let page = super::Page {
        after: q.after,
        limit: q.limit,
        updated_since: None,
    };
    let filter = Filter {
        participant_id: super::query_id("participant_id", q.participant_id)?,
        key_id: super::query_id("key_id", q.key_id)?,
        since: super::utc_time("since", q.since.as_deref())?.map(str::to_string),
        until: super::utc_time("until", q.until.as_deref())?.map(str::to_string),
        after: page.after()?,
        limit: page.limit()?,
    };
    state.audit.caught_up().await;
    let events: Vec<Event> = audit::list(&state.pool, &filter).await?;
    Ok(Json(Paged::new(events, filter.limit, |e| e.id)).into_response())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn entries_name_the_subject_their_route_gives() {
        let subject = |route, path| subject_of(route, path);
        assert_eq!(
            subject("/v1/fits/{id}/posterior", "/v1/fits/12/posterior"),
            (Subject::Fit(12), None)
        );
        assert_eq!(
            subject("/v1/cohorts/{tag}/changes", "/v1/cohorts/site-a/changes"),
            (Subject::None, Some("site-a".into()))
        );
        assert_eq!(subject("/v1/keys/{id}", "/v1/keys/4").0, Subject::Other(4));
        assert_eq!(
            subject("/v1/analyses/{id}", "/v1/analyses/9").0,
            Subject::Job(9)
        );
        // An id that is not a number names nothing.
        assert_eq!(
            subject("/v1/measurements/{id}", "/v1/measurements/x").0,
            Subject::None
        );
        assert_eq!(
            created("/v1/participants", "/v1/participants/7"),
            Some(Subject::Participant(7))
        );
        assert_eq!(
            created("/v1/analyses/ssrm", "/v1/analyses/31"),
            Some(Subject::Job(31))
        );
        assert_eq!(
            created("/v1/participants/{id}/measurements", "/v1/measurements/3"),
            None
        );
    }
}
