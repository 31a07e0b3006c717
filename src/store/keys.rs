//! API keys: stored as SHA-256 hashes, with a role; revocable, with the time of their
//! last use.

use super::{Dialect, begin_write};
use rand::RngExt;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use sqlx::{AnyPool, FromRow};
use std::str::FromStr;

/// What a key may do. Each role includes the ones before it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// Read every resource (dashboards).
    Read,
    /// Also create, change and delete (pipelines, the platform).
    Write,
    /// Also manage keys.
    Admin,
}

impl Role {
    /// Name as stored.
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Read => "read",
            Role::Write => "write",
            Role::Admin => "admin",
        }
    }
}

crate::text_column!(Role);

impl std::fmt::Display for Role {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Role {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "read" => Ok(Role::Read),
            "write" => Ok(Role::Write),
            "admin" => Ok(Role::Admin),
            other => Err(format!(
                "unknown role `{other}`: expected read, write or admin"
            )),
        }
    }
}

fn hash(token: &str) -> String {
    hex::encode(Sha256::digest(token.as_bytes()))
}

/// A stored key, without its secret.
#[derive(Clone, Debug, PartialEq, FromRow)]
pub struct Key {
    /// The row's id (the resource's id in its URL).
    pub id: i64,
    /// What it may do.
    pub role: Role,
    /// Who uses it.
    pub label: Option<String>,
    /// Creation time.
    pub created_at: String,
    /// Last authenticated request, to the minute; `None` if never used.
    pub last_used_at: Option<String>,
    /// When it was revoked; a revoked key is refused.
    pub revoked_at: Option<String>,
}

/// The columns of [`Key`].
macro_rules! key_columns {
    () => {
        "id, role, label, created_at, last_used_at, revoked_at"
    };
}

/// Create a key with `role`; returns the token, which is not stored and cannot be
/// shown again.
pub async fn create(pool: &AnyPool, role: Role, label: Option<&str>) -> sqlx::Result<String> {
    Ok(create_key(pool, role, label).await?.1)
}

/// [`create`], returning the stored key too.
pub async fn create_key(
    pool: &AnyPool,
    role: Role,
    label: Option<&str>,
) -> sqlx::Result<(Key, String)> {
    let mut conn = pool.acquire().await?;
    insert_key(&mut conn, role, label).await
}

/// Insert a new key on `conn`; returns it with its token.
async fn insert_key(
    conn: &mut sqlx::AnyConnection,
    role: Role,
    label: Option<&str>,
) -> sqlx::Result<(Key, String)> {
    let bytes: [u8; 24] = rand::rng().random();
    let token = format!("ht_{}", hex::encode(bytes));
    let key: Key = sqlx::query_as(concat!(
        "INSERT INTO api_keys (hash, role, label) VALUES ($1, $2, $3) RETURNING ",
        key_columns!()
    ))
    .bind(hash(&token))
    .bind(role)
    .bind(label)
    .fetch_one(conn)
    .await?;
    Ok((key, token))
}

/// Create the first admin key if the store has no key at all; returns its token. The
/// check and the insert share a write transaction, so that of several API replicas
/// starting at once on a new shared store exactly one creates it; `deliver` gets the
/// token before the commit, so a key it could not deliver is never stored.
pub async fn create_first_admin<E: From<sqlx::Error>>(
    pool: &AnyPool,
    label: &str,
    deliver: impl FnOnce(&str) -> Result<(), E>,
) -> Result<Option<String>, E> {
    let mut tx = begin_write(pool).await?;
    let keys: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM api_keys")
        .fetch_one(&mut *tx)
        .await?;
    if keys > 0 {
        return Ok(None);
    }
    let (_, token) = insert_key(&mut tx, Role::Admin, Some(label)).await?;
    deliver(&token)?;
    tx.commit().await?;
    Ok(Some(token))
}

/// Whether any key, revoked or not, exists.
pub async fn any_exist(pool: &AnyPool) -> sqlx::Result<bool> {
    let keys: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM api_keys")
        .fetch_one(pool)
        .await?;
    Ok(keys > 0)
}

/// The id and role of `token`, if it is a known key that was not revoked.
pub async fn role_of(pool: &AnyPool, token: &str) -> sqlx::Result<Option<(i64, Role)>> {
    sqlx::query_as("SELECT id, role FROM api_keys WHERE hash = $1 AND revoked_at IS NULL")
        .bind(hash(token))
        .fetch_optional(pool)
        .await
}

/// Record that key `id` was used now.
pub async fn touch(pool: &AnyPool, id: i64) -> sqlx::Result<()> {
    sqlx::query(Dialect::of(pool).sql("UPDATE api_keys SET last_used_at = {now} WHERE id = $1"))
        .bind(id)
        .execute(pool)
        .await?;
    Ok(())
}

/// Every key, oldest first.
pub async fn list(pool: &AnyPool) -> sqlx::Result<Vec<Key>> {
    sqlx::query_as(concat!(
        "SELECT ",
        key_columns!(),
        " FROM api_keys ORDER BY id"
    ))
    .fetch_all(pool)
    .await
}

/// Why a key could not be revoked.
#[derive(Debug, thiserror::Error)]
pub enum RevokeError {
    /// No such key.
    #[error("no key {0}")]
    NotFound(i64),
    /// It is the last admin key that works: without it nobody could manage keys.
    #[error("key {0} is the last admin key that is not revoked; create another admin key first")]
    LastAdmin(i64),
    /// The database failed.
    #[error(transparent)]
    Database(#[from] sqlx::Error),
}

/// Revoke key `id` (at once: the next request with it gets 401); revoking a revoked
/// key changes nothing. Returns the key as it now is.
pub async fn revoke(pool: &AnyPool, id: i64) -> Result<Key, RevokeError> {
    let mut tx = begin_write(pool).await?;
    let key: Key = sqlx::query_as(concat!(
        "SELECT ",
        key_columns!(),
        " FROM api_keys WHERE id = $1"
    ))
    .bind(id)
    .fetch_optional(&mut *tx)
    .await?
    .ok_or(RevokeError::NotFound(id))?;
    if key.revoked_at.is_none() && key.role == Role::Admin {
        let admins: i64 = sqlx::query_scalar(
            "SELECT COUNT(*) FROM api_keys WHERE role = $1 AND revoked_at IS NULL",
        )
        .bind(Role::Admin)
        .fetch_one(&mut *tx)
        .await?;
        if admins <= 1 {
            return Err(RevokeError::LastAdmin(id));
        }
    }
    let key: Key = sqlx::query_as(Dialect::of(pool).sql(concat!(
        "UPDATE api_keys SET revoked_at = COALESCE(revoked_at, {now}) WHERE id = $1 RETURNING ",
        key_columns!()
    )))
    .bind(id)
    .fetch_one(&mut *tx)
    .await?;
    tx.commit().await?;
    Ok(key)
}
