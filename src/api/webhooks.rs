//! `/v1/webhooks`: receivers of job events (docs/operations.md, "Webhooks"), for write
//! and admin keys. Made with a URL, the events and an optional cohort filter (the
//! signing secret is shown once); listed, shown and deleted; their deliveries listed
//! with every attempt, and retried by hand.
//!
//! A key scoped to cohorts makes only webhooks filtered to one of its cohorts, and
//! sees only those: a webhook of another filter is 404 to it, as if it did not exist.

use super::extract::{Body, Id, QueryParams};
use super::{ApiError, AppState, FieldError, Page, Paged};
use crate::store::keys::Credential;
use crate::store::webhooks::{self as store, Delivery, NewWebhook, RetryError, Webhook};
use crate::webhooks::{Event, address};
use axum::extract::{Path, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Extension, Json, Router};
use serde::{Deserialize, Serialize};

pub fn router() -> Router<AppState> {
    Router::new()
        .route("/v1/webhooks", get(list).post(create))
        .route("/v1/webhooks/{id}", get(show).delete(remove))
        .route("/v1/webhooks/{id}/deliveries", get(deliveries))
        .route(
            "/v1/webhooks/{id}/deliveries/{delivery_id}/retry",
            post(retry),
        )
}

/// A webhook as the API shows it (never its secret).
#[derive(Serialize)]
struct WebhookView {
    id: i64,
    url: String,
    events: Vec<Event>,
    cohort: Option<String>,
    description: Option<String>,
    created_at: String,
    /// The key that made it.
    key_id: i64,
    deliveries: String,
}

impl From<Webhook> for WebhookView {
    fn from(w: Webhook) -> Self {
        WebhookView {
            deliveries: format!("/v1/webhooks/{}/deliveries", w.id),
            id: w.id,
            url: w.url,
            events: w.events,
            cohort: w.cohort,
            description: w.description,
            created_at: w.created_at,
            key_id: w.key_id,
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct NewWebhookBody {
    url: String,
    events: Vec<Event>,
    #[serde(default)]
    cohort: Option<String>,
    #[serde(default)]
    description: Option<String>,
}

#[derive(Serialize)]
struct CreatedWebhook {
    #[serde(flatten)]
    webhook: WebhookView,
    /// The signing secret, shown in this response only.
    secret: String,
}

async fn create(
    State(state): State<AppState>,
    Extension(credential): Extension<Credential>,
    Body(new): Body<NewWebhookBody>,
) -> Result<Response, ApiError> {
    let mut errors = Vec::new();
    let url = match address::parse(&new.url) {
        Ok(url) => match address::check(&url, state.config.webhook_allow_private).await {
            Ok(_) => Some(url),
            Err(e) => {
                errors.push(FieldError::new("url", e));
                None
            }
        },
        Err(e) => {
            errors.push(FieldError::new("url", e));
            None
        }
    };
    let mut events = new.events.clone();
    events.sort_by_key(|e| Event::ALL.iter().position(|a| a == e));
    events.dedup();
    if events.is_empty() {
        errors.push(FieldError::new("events", "name at least one event"));
    }
    match (&new.cohort, credential.scope.cohorts()) {
        (Some(c), _) if c.is_empty() || c.chars().count() > 100 => {
            errors.push(FieldError::new("cohort", "1 to 100 characters"));
        }
        (Some(c), Some(mine)) if !mine.contains(c) => errors.push(FieldError::new(
            "cohort",
            format!("this key reaches only the cohorts {}", mine.join(", ")),
        )),
        (None, Some(mine)) => errors.push(FieldError::new(
            "cohort",
            format!(
                "a key scoped to cohorts makes webhooks of one of them: give one of {}",
                mine.join(", ")
            ),
        )),
        _ => {}
    }
    if new
        .description
        .as_ref()
        .is_some_and(|d| d.chars().count() > 200)
    {
        errors.push(FieldError::new("description", "at most 200 characters"));
    }
    let Some(url) = url.filter(|_| errors.is_empty()) else {
        return Err(ApiError::Validation(errors));
    };
    let secret = crate::webhooks::new_secret();
    let webhook = store::create(
        &state.pool,
        &NewWebhook {
            key_id: credential.key_id,
            url: url.as_str(),
            events: &events,
            cohort: new.cohort.as_deref(),
            description: new.description.as_deref(),
            secret: &secret,
        },
    )
    .await?;
    let location = format!("/v1/webhooks/{}", webhook.id);
    Ok((
        StatusCode::CREATED,
        [(header::LOCATION, location)],
        Json(CreatedWebhook {
            webhook: webhook.into(),
            secret,
        }),
    )
        .into_response())
}

async fn list(
    State(state): State<AppState>,
    Extension(credential): Extension<Credential>,
) -> Result<Response, ApiError> {
    let webhooks = store::list(&state.pool, credential.scope.cohorts()).await?;
    let items: Vec<WebhookView> = webhooks.into_iter().map(WebhookView::from).collect();
    Ok(Json(serde_json::json!({ "items": items })).into_response())
}

/// Webhook `id` if the key reaches it (see the module's rule), else 404.
async fn reachable(
    state: &AppState,
    credential: &Credential,
    id: i64,
) -> Result<Webhook, ApiError> {
    store::get(&state.pool, id)
        .await?
        .filter(|w| match credential.scope.cohorts() {
            None => true,
            Some(mine) => w.cohort.as_ref().is_some_and(|c| mine.contains(c)),
        })
        .ok_or(ApiError::NotFound("webhook"))
}

async fn show(
    State(state): State<AppState>,
    Extension(credential): Extension<Credential>,
    Id(id): Id,
) -> Result<Response, ApiError> {
    let webhook = reachable(&state, &credential, id).await?;
    Ok(Json(WebhookView::from(webhook)).into_response())
}

async fn remove(
    State(state): State<AppState>,
    Extension(credential): Extension<Credential>,
    Id(id): Id,
) -> Result<Response, ApiError> {
    reachable(&state, &credential, id).await?;
    if store::delete(&state.pool, id).await? {
        Ok(StatusCode::NO_CONTENT.into_response())
    } else {
        Err(ApiError::NotFound("webhook"))
    }
}

/// A delivery with the event it carries.
#[derive(Serialize)]
struct DeliveryView {
    #[serde(flatten)]
    delivery: Delivery,
    /// The body sent.
    payload: serde_json::Value,
    /// Each attempt, first to last.
    attempt_log: Vec<store::Attempt>,
    retry: String,
}

impl From<Delivery> for DeliveryView {
    fn from(mut d: Delivery) -> Self {
        DeliveryView {
            payload: serde_json::from_str(&d.payload).unwrap_or(serde_json::Value::Null),
            attempt_log: std::mem::take(&mut d.attempt_log),
            retry: format!("/v1/webhooks/{}/deliveries/{}/retry", d.webhook_id, d.id),
            delivery: d,
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct DeliveriesQuery {
    after: Option<i64>,
    limit: Option<i64>,
    state: Option<DeliveryState>,
}

#[derive(Clone, Copy, Debug, Deserialize)]
#[serde(rename_all = "lowercase")]
enum DeliveryState {
    Pending,
    Delivered,
    Failed,
}

async fn deliveries(
    State(state): State<AppState>,
    Extension(credential): Extension<Credential>,
    Id(id): Id,
    QueryParams(q): QueryParams<DeliveriesQuery>,
) -> Result<Response, ApiError> {
    let page = Page {
        after: q.after,
        limit: q.limit,
        updated_since: None,
    };
    let (after, limit) = (page.after()?, page.limit()?);
    reachable(&state, &credential, id).await?;
    let wanted = q.state.map(|s| match s {
        DeliveryState::Pending => "pending",
        DeliveryState::Delivered => "delivered",
        DeliveryState::Failed => "failed",
    });
    let found = store::deliveries(&state.pool, id, wanted, after, limit).await?;
    let items: Vec<DeliveryView> = found.into_iter().map(DeliveryView::from).collect();
    Ok(Json(Paged::new(items, limit, |d| d.delivery.id)).into_response())
}

async fn retry(
    State(state): State<AppState>,
    Extension(credential): Extension<Credential>,
    Path((id, delivery_id)): Path<(String, String)>,
) -> Result<Response, ApiError> {
    let (Ok(id), Ok(delivery_id)) = (id.parse::<i64>(), delivery_id.parse::<i64>()) else {
        return Err(ApiError::NotFound("delivery"));
    };
    reachable(&state, &credential, id).await?;
    match store::retry(&state.pool, id, delivery_id).await {
        Ok(delivery) => {
            Ok((StatusCode::ACCEPTED, Json(DeliveryView::from(delivery))).into_response())
        }
        Err(RetryError::NotFound) => Err(ApiError::NotFound("delivery")),
        Err(e @ RetryError::InFlight(_)) => Err(ApiError::Conflict(e.to_string())),
        Err(RetryError::Database(e)) => Err(e.into()),
    }
}
