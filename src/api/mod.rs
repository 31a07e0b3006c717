//! The HTTP API (axum): one router per resource, merged; API-key authentication;
//! problem+json errors; ETags on single resources.

mod analyses;
pub mod audit;
mod cohorts;
mod error;
mod extract;
mod fits;
mod idempotency;
mod jobs;
mod keys;
mod measurements;
pub(crate) mod meta;
mod participants;
mod simulate;
pub mod view_cache;
mod webhooks;

pub use error::{ApiError, FieldError};

use crate::store::audit::Subject;
use crate::store::keys::{Role, Scope};
use axum::Router;
use axum::extract::{DefaultBodyLimit, Request, State};
use axum::http::{HeaderMap, HeaderValue, Method, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use sqlx::AnyPool;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use tokio::sync::Notify;

/// Settings the handlers need.
#[derive(Clone, Debug)]
pub struct ApiConfig {
    /// Largest accepted body, bytes.
    pub body_limit: usize,
    /// Most queued jobs before uploads are refused with 503.
    pub queue_limit: i64,
    /// Fits one job runs (for progress).
    pub fits_per_job: i64,
    /// Sustained writes (non-GET requests) per second one key may send.
    pub write_rate: f64,
    /// Writes one key may send at once before the rate applies.
    pub write_burst: f64,
    /// Webhook receivers at private, loopback or link-local addresses are allowed
    /// (`--webhook-allow-private`).
    pub webhook_allow_private: bool,
}

/// A token bucket: `tokens` left at `at`, refilled at the write rate up to the burst.
#[derive(Clone, Copy, Debug)]
pub struct Bucket {
    tokens: f64,
    at: std::time::Instant,
}

impl ApiConfig {
    /// Take one write from key `key`'s bucket, or the whole seconds until one is there.
    fn take_write(
        &self,
        buckets: &std::sync::Mutex<std::collections::HashMap<i64, Bucket>>,
        key: i64,
    ) -> Result<(), u64> {
        let now = std::time::Instant::now();
        let mut buckets = buckets.lock().unwrap_or_else(|e| e.into_inner());
        let bucket = buckets.entry(key).or_insert(Bucket {
            tokens: self.write_burst,
            at: now,
        });
        let refill = now.duration_since(bucket.at).as_secs_f64() * self.write_rate;
        bucket.tokens = (bucket.tokens + refill).min(self.write_burst);
        bucket.at = now;
        if bucket.tokens >= 1.0 {
            bucket.tokens -= 1.0;
            Ok(())
        } else {
            Err(((1.0 - bucket.tokens) / self.write_rate).ceil().max(1.0) as u64)
        }
    }
}

/// Shared state of every handler.
#[derive(Clone)]
pub struct AppState {
    /// The store's connection pool.
    pub pool: AnyPool,
    /// The API's limits and settings.
    pub config: Arc<ApiConfig>,
    /// Wakes the fit worker.
    pub wake: Arc<Notify>,
    /// Metrics of the process (requests, jobs, fits).
    pub metrics: Arc<crate::metrics::Metrics>,
    /// When each key's `last_used_at` was last written, so that it is written at most
    /// once a minute per key rather than on every request.
    pub key_uses: Arc<std::sync::Mutex<std::collections::HashMap<i64, std::time::Instant>>>,
    /// Each key's write bucket.
    pub write_buckets: Arc<std::sync::Mutex<std::collections::HashMap<i64, Bucket>>>,
    /// Rendered tracking views by ETag.
    pub views: Arc<view_cache::ViewCache>,
    /// The audit trail's writer.
    pub audit: Arc<audit::AuditLog>,
}

/// The whole application router.
pub fn router(state: AppState) -> Router {
    // Panics are answered inside the key check, so a panicking request is audited
    // with its 500 like any other answer.
    let v1 = catch_panics(
        Router::new()
            .merge(participants::router())
            .merge(measurements::router())
            .merge(jobs::router())
            .merge(fits::router())
            .merge(simulate::router())
            .merge(keys::router())
            .merge(cohorts::router())
            .merge(analyses::router())
            .merge(audit::router())
            .merge(webhooks::router()),
    )
    .layer(middleware::from_fn_with_state(state.clone(), authenticate));
    let app = Router::new()
        .merge(meta::router())
        .merge(v1)
        .layer(DefaultBodyLimit::max(state.config.body_limit));
    catch_panics(app)
        .layer(middleware::from_fn_with_state(state.clone(), observe))
        .with_state(state)
}

/// Answer a handler that panics with a 500 problem+json (and log it), instead of a
/// reset connection.
pub fn catch_panics<S: Clone + Send + Sync + 'static>(router: Router<S>) -> Router<S> {
    router.layer(tower_http::catch_panic::CatchPanicLayer::custom(
        |panic: Box<dyn std::any::Any + Send>| {
            let message = panic
                .downcast_ref::<String>()
                .map(String::as_str)
                .or_else(|| panic.downcast_ref::<&str>().copied())
                .unwrap_or("(no message)");
            ApiError::Internal(anyhow::anyhow!("a request handler panicked: {message}"))
                .into_response()
        },
    ))
}

/// Every `/v1` request needs a key that was not revoked: `/v1/keys` and `/v1/audit`
/// need `admin`, `/v1/webhooks` `write`, other GET and HEAD requests `read`, everything
/// else `write`; writes are
/// rate-limited per key (a token bucket of `write_burst` refilled at `write_rate` per
/// second; 429 with Retry-After past it). A key scoped to cohorts gets 404 for a
/// participant outside them and for what belongs to one (a measurement, fit, job or
/// analysis of a fit), and for a cohort statistic of another cohort, as if it did not
/// exist; handlers see its [`crate::store::keys::Credential`] for the lists and creates they limit. Every
/// request whose key is known — answered, refused 403, 404 or 429 — is recorded in the
/// audit trail.
async fn authenticate(
    State(state): State<AppState>,
    mut req: Request,
    next: Next,
) -> Result<Response, ApiError> {
    let token = req
        .headers()
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.strip_prefix("Bearer "))
        .map(str::trim)
        .ok_or(ApiError::Unauthorized)?;
    let credential = crate::store::keys::credential(&state.pool, token)
        .await?
        .ok_or(ApiError::Unauthorized)?;
    let key = credential.key_id;
    let stale = {
        let mut uses = state.key_uses.lock().unwrap_or_else(|e| e.into_inner());
        let now = std::time::Instant::now();
        let stale = uses
            .get(&key)
            .is_none_or(|t| now.duration_since(*t).as_secs() >= 60);
        if stale {
            uses.insert(key, now);
        }
        stale
    };
    if stale {
        crate::store::keys::touch(&state.pool, key).await?;
    }
    let method = req.method().clone();
    let path = req.uri().path().to_string();
    let route = req
        .extensions()
        .get::<axum::extract::MatchedPath>()
        .map(|m| m.as_str().to_string());
    let request_id = req
        .extensions()
        .get::<RequestId>()
        .map(|r| r.0.clone())
        .unwrap_or_default();
    // The participant a measurement, fit or job concerns is looked up now, before the
    // handler runs (and before anything can delete it): the scope is judged by it, and
    // the audit entry, begun now, names it and is recorded with the answer's status, or
    // with 499 if the client goes away first.
    let (subject, cohort) = match &route {
        Some(route) => audit::subject_of(route, &path),
        None => (Subject::None, None),
    };
    let lookup = crate::store::audit::participant_of(&state.pool, &subject).await;
    let participant_id = lookup.as_ref().ok().copied().flatten();
    let mut entry = route.as_ref().map(|route| {
        audit::Pending::new(
            state.audit.clone(),
            crate::store::audit::NewEvent {
                key_id: key,
                method: method.to_string(),
                route: route.to_string(),
                resource_id: subject.resource_id(),
                participant_id,
                cohort: cohort.clone(),
                status: 0,
                request_id: request_id.clone(),
            },
        )
    });
    let allowed = match (
        authorise(&state, &method, &path, key, credential.role),
        lookup,
    ) {
        (Err(refused), _) => Err(refused),
        // Without its participant a scoped key's request cannot be judged: refused.
        (Ok(()), Err(e)) if credential.scope != Scope::All => Err(ApiError::from(e)),
        (Ok(()), lookup) => {
            if let Err(e) = lookup {
                tracing::warn!(error = %e, "cannot look up the participant of an audit entry");
            }
            let route = route.as_deref().unwrap_or_default();
            within_scope(
                &state,
                &credential.scope,
                route,
                participant_id,
                cohort.as_deref(),
            )
            .await
        }
    };
    let response = match allowed {
        Ok(()) => {
            req.extensions_mut().insert(idempotency::KeyId(key));
            req.extensions_mut().insert(credential);
            next.run(req).await
        }
        Err(refused) => refused.into_response(),
    };
    if let (Some(pending), Some(route)) = (entry.as_mut(), &route) {
        let made = response
            .headers()
            .get(header::LOCATION)
            .and_then(|l| l.to_str().ok())
            .and_then(|l| audit::created(route, l));
        if let Some(subject) = made {
            let participant = participant_or_log(&state, &subject).await;
            pending.concerns(subject.resource_id(), participant);
        }
    }
    if let Some(pending) = entry {
        pending.finish(response.status().as_u16());
    }
    Ok(response)
}

/// Whether a request by a key of `scope` to `route` may reach the resource it names
/// (whose participant is `participant_id`) or the statistic of `cohort`: a 404 like that
/// of a missing resource if not. A resource that concerns no participant (a study around nominal
/// parameters, a simulation) is reachable by every key; one that does not exist is left
/// to the handler's own 404.
async fn within_scope(
    state: &AppState,
    scope: &Scope,
    route: &str,
    participant_id: Option<i64>,
    cohort: Option<&str>,
) -> Result<(), ApiError> {
    if *scope == Scope::All {
        return Ok(());
    }
    if cohort.is_some() && !scope.allows(cohort) {
        return Err(ApiError::NotFound(crate::analysis::cohort_views::NO_FITS));
    }
    if reaches(&state.pool, scope, participant_id).await? {
        Ok(())
    } else {
        Err(ApiError::NotFound(match route.split('/').nth(2) {
            Some("participants") => "participant",
            Some("measurements") => "measurement",
            Some("fits") => "fit",
            Some("analyses") => "analysis",
            _ => "job",
        }))
    }
}

/// Whether a key of `scope` reaches `participant`: always without a participant (or
/// when there is no such participant, left to the caller's own 404), else when the
/// participant's cohort is within the scope.
pub(crate) async fn reaches(
    pool: &AnyPool,
    scope: &Scope,
    participant: Option<i64>,
) -> sqlx::Result<bool> {
    let Some(participant) = participant.filter(|_| *scope != Scope::All) else {
        return Ok(true);
    };
    let tag = crate::store::participants::cohort_of(pool, participant).await?;
    Ok(tag.is_none_or(|tag| scope.allows(tag.as_deref())))
}

/// The participant `subject` concerns; a failed lookup is logged and names none (the
/// entry is still written).
async fn participant_or_log(state: &AppState, subject: &Subject) -> Option<i64> {
    crate::store::audit::participant_of(&state.pool, subject)
        .await
        .unwrap_or_else(|e| {
            tracing::warn!(error = %e, "cannot look up the participant of an audit entry");
            None
        })
}

/// Whether a key of `role` may make this request now (see [`authenticate`]).
fn authorise(
    state: &AppState,
    method: &Method,
    path: &str,
    key: i64,
    role: Role,
) -> Result<(), ApiError> {
    let admin_route = ["/v1/keys", "/v1/audit"]
        .iter()
        .any(|r| path == *r || path.starts_with(&format!("{r}/")));
    // Webhooks name where the service posts, so reading them needs a write key too.
    let write_route = path == "/v1/webhooks" || path.starts_with("/v1/webhooks/");
    let needed = if admin_route {
        Role::Admin
    } else if write_route {
        Role::Write
    } else if matches!(*method, Method::GET | Method::HEAD) {
        Role::Read
    } else {
        Role::Write
    };
    if role < needed {
        return Err(ApiError::Forbidden);
    }
    if !matches!(*method, Method::GET | Method::HEAD) {
        state
            .config
            .take_write(&state.write_buckets, key)
            .map_err(ApiError::TooManyRequests)?;
    }
    Ok(())
}

/// The request id [`observe`] gave a request, for the audit trail.
#[derive(Clone)]
struct RequestId(String);

static REQUEST_IDS: AtomicU64 = AtomicU64::new(1);

/// A request id for the logs and the `x-request-id` header, and status counters. Logs
/// carry method, path, status and duration only: no bodies, no keys.
async fn observe(State(state): State<AppState>, mut req: Request, next: Next) -> Response {
    let id = req
        .headers()
        .get("x-request-id")
        .and_then(|v| v.to_str().ok())
        .filter(|v| v.len() <= 64 && v.chars().all(|c| c.is_ascii_alphanumeric() || c == '-'))
        .map(str::to_string)
        .unwrap_or_else(|| format!("r{}", REQUEST_IDS.fetch_add(1, Ordering::Relaxed)));
    let method = req.method().clone();
    let path = req.uri().path().to_string();
    let route = req
        .extensions()
        .get::<axum::extract::MatchedPath>()
        .map_or("unmatched", |m| m.as_str())
        .to_string();
    req.extensions_mut().insert(RequestId(id.clone()));
    let started = std::time::Instant::now();
    let mut response = next.run(req).await;
    let status = response.status().as_u16();
    state.metrics.request(
        method.as_str(),
        &route,
        status,
        started.elapsed().as_secs_f64(),
    );
    tracing::info!(
        request_id = %id, %method, %path, status,
        millis = started.elapsed().as_millis() as u64, "request"
    );
    if let Ok(v) = HeaderValue::from_str(&id) {
        response.headers_mut().insert("x-request-id", v);
    }
    response
}

/// Cursor pagination shared by the lists: items with id > `after`, at most `limit`
/// (default 50, at most 500), changed at or after `updated_since` (RFC 3339).
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Page {
    /// Last id of the previous page.
    pub after: Option<i64>,
    /// Page size.
    pub limit: Option<i64>,
    /// Only items changed at or after this time.
    pub updated_since: Option<String>,
}

impl Page {
    /// Items after this id (0 without a cursor); a negative cursor is refused.
    fn after(&self) -> Result<i64, ApiError> {
        match self.after {
            None => Ok(0),
            Some(a) if a >= 0 => Ok(a),
            Some(a) => Err(ApiError::Validation(vec![FieldError::new(
                "after",
                format!("must be an id (0 or more), got {a}"),
            )])),
        }
    }

    fn limit(&self) -> Result<i64, ApiError> {
        match self.limit {
            None => Ok(50),
            Some(l) if (1..=500).contains(&l) => Ok(l),
            Some(l) => Err(ApiError::Validation(vec![FieldError::new(
                "limit",
                format!("must be between 1 and 500, got {l}"),
            )])),
        }
    }

    fn updated_since(&self) -> Result<Option<&str>, ApiError> {
        utc_time("updated_since", self.updated_since.as_deref())
    }
}

/// A query's time `value` of `field`, which must be in the UTC form of
/// [`looks_like_rfc3339`] (422 otherwise).
pub fn utc_time<'a>(field: &str, value: Option<&'a str>) -> Result<Option<&'a str>, ApiError> {
    match value {
        Some(t) if !looks_like_rfc3339(t) => Err(ApiError::Validation(vec![FieldError::new(
            field,
            format!("expected an RFC 3339 UTC time such as 2026-01-31T12:00:00Z, got `{t}`"),
        )])),
        t => Ok(t),
    }
}

/// A query's id `value` of `field`, which must be 1 or more (422 otherwise).
pub fn query_id(field: &str, value: Option<i64>) -> Result<Option<i64>, ApiError> {
    match value {
        Some(id) if id < 1 => Err(ApiError::Validation(vec![FieldError::new(
            field,
            format!("must be an id (1 or more), got {id}"),
        )])),
        id => Ok(id),
    }
}

/// `YYYY-MM-DDTHH:MM:SS[.fff…]Z` with each field in its range: the UTC form the store
/// writes, compared as text (openapi.yaml gives the same rule as a pattern).
pub fn looks_like_rfc3339(t: &str) -> bool {
    let Some(body) = t.strip_suffix('Z') else {
        return false;
    };
    let (main, fraction) = body.split_once('.').unwrap_or((body, "0"));
    let b = main.as_bytes();
    let number = |range: std::ops::Range<usize>| -> Option<u32> {
        let digits = &b[range];
        digits
            .iter()
            .all(u8::is_ascii_digit)
            .then(|| digits.iter().fold(0, |n, d| n * 10 + u32::from(d - b'0')))
    };
    let within = |range, lo, hi| number(range).is_some_and(|n| (lo..=hi).contains(&n));
    !fraction.is_empty()
        && fraction.bytes().all(|c| c.is_ascii_digit())
        && b.len() == 19
        && [(4, b'-'), (7, b'-'), (10, b'T'), (13, b':'), (16, b':')]
            .iter()
            .all(|&(i, c)| b[i] == c)
        && number(0..4).is_some()
        && within(5..7, 1, 12)
        && within(8..10, 1, 31)
        && within(11..13, 0, 23)
        && within(14..16, 0, 59)
        && within(17..19, 0, 59)
}

/// A page of items with the cursor of the next page.
#[derive(Serialize)]
pub struct Paged<T> {
    /// Items in id order.
    pub items: Vec<T>,
    /// `after` for the next page, absent on the last page.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub next_after: Option<i64>,
}

impl<T> Paged<T> {
    fn new(items: Vec<T>, limit: i64, id: impl Fn(&T) -> i64) -> Self {
        let next_after = (items.len() as i64 == limit)
            .then(|| items.last().map(&id))
            .flatten();
        Paged { items, next_after }
    }
}

/// A JSON response with a strong ETag; 304 when `If-None-Match` matches.
pub fn with_etag<T: Serialize>(headers: &HeaderMap, value: &T) -> Response {
    let body = match serde_json::to_vec(value) {
        Ok(b) => b,
        Err(e) => return ApiError::Internal(e.into()).into_response(),
    };
    let tag = format!("\"{}\"", &hex::encode(Sha256::digest(&body))[..32]);
    if let Some(not_modified) = not_modified(headers, &tag) {
        return not_modified;
    }
    tagged(&tag, body)
}

/// The ETag of a view of a participant's data at `version` (`view` names the route,
/// `query` its query string): known before the view is built.
pub fn version_tag(view: &str, participant: i64, version: i64, query: &str) -> String {
    let mut hash = Sha256::new();
    hash.update(format!("{view}\n{participant}\n{version}\n{query}").as_bytes());
    format!("\"v{}\"", &hex::encode(hash.finalize())[..32])
}

/// 304 when `If-None-Match` holds `tag` (or `*`).
pub fn not_modified(headers: &HeaderMap, tag: &str) -> Option<Response> {
    let matches = headers
        .get(header::IF_NONE_MATCH)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.split(',').any(|t| t.trim() == tag || t.trim() == "*"));
    let etag = HeaderValue::from_str(tag).expect("hex is a valid header value");
    matches.then(|| (StatusCode::NOT_MODIFIED, [(header::ETAG, etag)]).into_response())
}

/// 200 with a JSON `body` and its ETag.
fn tagged(tag: &str, body: Vec<u8>) -> Response {
    tagged_as(tag, body.into(), "application/json")
}

/// 200 with `body` of `content_type` under the ETag `tag`.
pub fn tagged_as(tag: &str, body: axum::body::Bytes, content_type: &'static str) -> Response {
    let etag = HeaderValue::from_str(tag).expect("hex is a valid header value");
    (
        StatusCode::OK,
        [
            (header::ETAG, etag),
            (header::CONTENT_TYPE, HeaderValue::from_static(content_type)),
        ],
        body,
    )
        .into_response()
}

/// Every route of the router, as (method, path) — kept in step with `openapi.yaml` by a
/// test.
pub const ROUTES: &[(&str, &str)] = &[
    ("get", "/healthz"),
    ("get", "/readyz"),
    ("get", "/metrics"),
    ("get", "/openapi.yaml"),
    ("get", "/v1/participants"),
    ("post", "/v1/participants"),
    ("get", "/v1/audit"),
    ("get", "/v1/participants/{id}"),
    ("patch", "/v1/participants/{id}"),
    ("delete", "/v1/participants/{id}"),
    ("get", "/v1/participants/{id}/measurements"),
    ("post", "/v1/participants/{id}/measurements"),
    ("get", "/v1/participants/{id}/history"),
    ("get", "/v1/participants/{id}/changes"),
    ("get", "/v1/measurements/{id}"),
    ("get", "/v1/jobs"),
    ("get", "/v1/jobs/{id}"),
    ("delete", "/v1/jobs/{id}"),
    ("get", "/v1/fits/{id}"),
    ("get", "/v1/fits/{id}/plot.svg"),
    ("get", "/v1/fits/{id}/fhir"),
    ("get", "/v1/fits/{id}/profiles"),
    ("post", "/v1/fits/{id}/profiles"),
    ("get", "/v1/fits/{id}/profiles.svg"),
    ("get", "/v1/fits/{id}/posterior"),
    ("post", "/v1/fits/{id}/posterior"),
    ("get", "/v1/fits/{id}/posterior.svg"),
    ("post", "/v1/fits/{id}/simulate"),
    ("get", "/v1/cohorts/{tag}/variability"),
    ("get", "/v1/cohorts/{tag}/changes"),
    ("get", "/v1/cohorts/{tag}/regression"),
    ("get", "/v1/cohorts/{tag}/paired"),
    ("post", "/v1/analyses/sensitivity"),
    ("post", "/v1/analyses/ssrm"),
    ("get", "/v1/analyses/{id}"),
    ("delete", "/v1/analyses/{id}"),
    ("get", "/v1/analyses/{id}/plot.svg"),
    ("get", "/v1/fits/{id}/simulate.svg"),
    ("get", "/v1/participants/{id}/trend.svg"),
    ("post", "/v1/simulate"),
    ("get", "/v1/keys"),
    ("post", "/v1/keys"),
    ("delete", "/v1/keys/{id}"),
    ("get", "/v1/webhooks"),
    ("post", "/v1/webhooks"),
    ("get", "/v1/webhooks/{id}"),
    ("delete", "/v1/webhooks/{id}"),
    ("get", "/v1/webhooks/{id}/deliveries"),
    ("post", "/v1/webhooks/{id}/deliveries/{delivery_id}/retry"),
];

#[cfg(test)]
mod tests {
    use super::looks_like_rfc3339;

    #[test]
    fn update_times_follow_the_documented_pattern() {
        for good in [
            "2026-01-31T12:00:00Z",
            "2026-12-14T02:24:36.685Z",
            "1999-02-31T23:59:59.1Z",
        ] {
            assert!(looks_like_rfc3339(good), "{good}");
        }
        for bad in [
            "",
            "2026-01-31",
            "2026-01-31T12:00:00",
            "2026-01-31T12:00:00ZZ",
            "2026-01-31T12:00:00.Z",
            "2026-13-01T12:00:00Z",
            "2026-01-00T12:00:00Z",
            "2026-01-31T24:00:00Z",
            "2026-01-31T12:60:00Z",
            "2026-01-31t12:00:00Z",
            "2026-01-31T12:00:00+00:00",
            "20é6-01-31T12:00:00Z",
        ] {
            assert!(!looks_like_rfc3339(bad), "{bad}");
        }
    }
}
