//! `Idempotency-Key` on the creating POSTs (participants, measurements): a retry with
//! the same key and the same request gets the resource the first request created
//! (201, `Idempotent-Replayed: true`) and stores nothing new; the same key with another
//! request is refused. Keys are per API key; the record is written in the creating
//! transaction, so a crash cannot separate the two.

use super::{ApiError, FieldError};
use crate::store::idempotency::{self, Claim};
use axum::http::HeaderMap;
use sha2::{Digest, Sha256};
use sqlx::AnyPool;

/// The API key a request was authenticated with (set by the authentication layer).
#[derive(Clone, Copy, Debug)]
pub struct KeyId(pub i64);

/// The header.
pub const HEADER: &str = "idempotency-key";

/// The request's claim, if it sent the header: 1 to 255 visible ASCII characters.
pub fn claim(
    headers: &HeaderMap,
    key: Option<KeyId>,
    path: &str,
    body: &impl serde::Serialize,
) -> Result<Option<Claim>, ApiError> {
    let Some(value) = headers.get(HEADER) else {
        return Ok(None);
    };
    let text = value
        .to_str()
        .ok()
        .filter(|t| !t.is_empty() && t.len() <= 255 && t.bytes().all(|b| b.is_ascii_graphic()))
        .ok_or_else(|| {
            ApiError::Validation(vec![FieldError::new(
                "Idempotency-Key",
                "must be 1 to 255 visible ASCII characters",
            )])
        })?;
    let key = key.ok_or_else(|| ApiError::Internal(anyhow::anyhow!("no key id on the request")))?;
    let mut hash = Sha256::new();
    hash.update(b"POST ");
    hash.update(path.as_bytes());
    hash.update(b"\n");
    hash.update(serde_json::to_vec(body).map_err(anyhow::Error::from)?);
    Ok(Some(Claim {
        api_key_id: key.0,
        key: text.to_string(),
        request_hash: hex::encode(hash.finalize()),
    }))
}

/// The resource an earlier request with this claim created, if any; an error when the
/// key was used for a different request.
pub async fn earlier(pool: &AnyPool, claim: &Claim) -> Result<Option<String>, ApiError> {
    match idempotency::lookup(pool, claim).await? {
        None => Ok(None),
        Some((hash, resource)) if hash == claim.request_hash => Ok(Some(resource)),
        Some(_) => Err(ApiError::Validation(vec![FieldError::new(
            "Idempotency-Key",
            "this key was used for a different request; use a new key for a new request",
        )])),
    }
}

/// After a creating transaction failed with `e`: the resource a concurrent request with
/// the same claim created first, when `e` is the UNIQUE violation of its idempotency
/// record (same key and request at the same moment); otherwise `e` as the API answers it.
pub async fn created_concurrently(
    pool: &AnyPool,
    claim: Option<&Claim>,
    e: sqlx::Error,
) -> Result<String, ApiError> {
    match claim {
        Some(claim) if crate::store::is_unique_violation(&e) => earlier(pool, claim)
            .await?
            .ok_or(ApiError::Internal(e.into())),
        _ => Err(e.into()),
    }
}

/// Mark the answer to a retried request.
pub fn mark_replayed(response: &mut axum::response::Response) {
    response.headers_mut().insert(
        "idempotent-replayed",
        axum::http::HeaderValue::from_static("true"),
    );
}

/// The id at the end of a stored resource path such as `/v1/measurements/7`.
pub fn resource_id(resource: &str) -> Result<i64, ApiError> {
    resource
        .rsplit('/')
        .next()
        .and_then(|id| id.parse().ok())
        .ok_or_else(|| ApiError::Internal(anyhow::anyhow!("bad stored resource {resource}")))
}
