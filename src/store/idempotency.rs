//! Idempotency keys: what a creating request made, recorded in the transaction that
//! made it, so that a retry (after a lost response or a crash) gets the same resource.

use sqlx::{Any, AnyPool, Transaction};

/// One request's idempotency key: who sent it, the key, and a hash of the request.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Claim {
    /// The API key that sent the request.
    pub api_key_id: i64,
    /// The `Idempotency-Key` header.
    pub key: String,
    /// SHA-256 of method, path and body.
    pub request_hash: String,
}

/// What an earlier request with the same key made: (its request hash, the resource).
pub async fn lookup(pool: &AnyPool, claim: &Claim) -> sqlx::Result<Option<(String, String)>> {
    sqlx::query_as(
        "SELECT request_hash, resource FROM idempotency_keys
         WHERE api_key_id = $1 AND idempotency_key = $2",
    )
    .bind(claim.api_key_id)
    .bind(&claim.key)
    .fetch_optional(pool)
    .await
}

/// Record that `claim`'s request made `resource`, inside the creating transaction. A
/// concurrent request with the same key makes this fail with a UNIQUE violation, which
/// rolls the second creation back.
pub async fn record(
    tx: &mut Transaction<'static, Any>,
    claim: &Claim,
    resource: &str,
) -> sqlx::Result<()> {
    sqlx::query(
        "INSERT INTO idempotency_keys (api_key_id, idempotency_key, request_hash, resource)
         VALUES ($1, $2, $3, $4)",
    )
    .bind(claim.api_key_id)
    .bind(&claim.key)
    .bind(&claim.request_hash)
    .bind(resource)
    .execute(&mut **tx)
    .await?;
    Ok(())
}
