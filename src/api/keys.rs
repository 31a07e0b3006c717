//! `/v1/keys`: API keys for the admin role: list, create (the token is shown once;
//! optionally scoped to cohorts) and revoke (refused at once from the next request on).

use super::extract::{Body, Id};
use super::{ApiError, AppState};
use crate::store::keys::{self, Key, RevokeError, Role};
use axum::extract::State;
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{delete, get};
use axum::{Json, Router};
use serde::{Deserialize, Serialize};

pub fn router() -> Router<AppState> {
    Router::new()
        .route("/v1/keys", get(list).post(create))
        .route("/v1/keys/{id}", delete(revoke))
}

/// A key as the API shows it: what it may do and its lifecycle, never its hash.
#[derive(Serialize)]
struct KeyView {
    id: i64,
    role: Role,
    label: Option<String>,
    created_at: String,
    last_used_at: Option<String>,
    revoked_at: Option<String>,
    /// The cohorts a scoped key reaches; `None` (null) for a key that reaches every
    /// participant.
    cohorts: Option<Vec<String>>,
}

impl From<Key> for KeyView {
    fn from(key: Key) -> Self {
        KeyView {
            id: key.id,
            role: key.role,
            label: key.label,
            created_at: key.created_at,
            last_used_at: key.last_used_at,
            revoked_at: key.revoked_at,
            cohorts: (!key.cohorts.is_empty()).then_some(key.cohorts),
        }
    }
}

#[derive(Serialize)]
struct KeyList {
    items: Vec<KeyView>,
}

async fn list(State(state): State<AppState>) -> Result<Response, ApiError> {
    let items = keys::list(&state.pool).await?;
    let items = items.into_iter().map(KeyView::from).collect();
    Ok(Json(KeyList { items }).into_response())
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct NewKey {
    role: Role,
    #[serde(default)]
    label: Option<String>,
    /// Scope the key to these cohorts (absent or null: every participant).
    #[serde(default)]
    cohorts: Option<Vec<String>>,
}

#[derive(Serialize)]
struct CreatedKey {
    #[serde(flatten)]
    key: KeyView,
    /// The secret, shown in this response only; only its SHA-256 hash is stored.
    token: String,
}

async fn create(
    State(state): State<AppState>,
    Body(new): Body<NewKey>,
) -> Result<Response, ApiError> {
    if new.label.as_ref().is_some_and(|l| l.len() > 200) {
        return Err(ApiError::Validation(vec![super::FieldError::new(
            "label",
            "at most 200 characters",
        )]));
    }
    let cohorts = match &new.cohorts {
        Some(c) if c.is_empty() => Err("give at least one cohort, or leave cohorts out".into()),
        Some(c) => keys::checked_cohorts(new.role, c),
        None => Ok(Vec::new()),
    }
    .map_err(|e| ApiError::Validation(vec![super::FieldError::new("cohorts", e)]))?;
    let (key, token) =
        keys::create_key(&state.pool, new.role, new.label.as_deref(), &cohorts).await?;
    let location = format!("/v1/keys/{}", key.id);
    Ok((
        StatusCode::CREATED,
        [(header::LOCATION, location)],
        Json(CreatedKey {
            key: key.into(),
            token,
        }),
    )
        .into_response())
}

async fn revoke(State(state): State<AppState>, Id(id): Id) -> Result<Response, ApiError> {
    match keys::revoke(&state.pool, id).await {
        Ok(key) => Ok(Json(KeyView::from(key)).into_response()),
        Err(RevokeError::NotFound(_)) => Err(ApiError::NotFound("key")),
        Err(e @ RevokeError::LastAdmin(_)) => Err(ApiError::Conflict(e.to_string())),
        Err(RevokeError::Database(e)) => Err(e.into()),
    }
}
