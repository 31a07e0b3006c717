//! API keys: stored as SHA-256 hashes, with a role and, for a key scoped to cohorts,
//! the cohorts it reaches (`api_key_cohorts`); revocable, with the time of their last
//! use. What a scope allows is described in docs/operations.md, "Keys scoped to cohorts".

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

/// Which participants a key reaches.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Scope {
    /// Every participant: a key created without cohorts.
    All,
    /// Only participants whose cohort is one of `cohorts` (sorted, distinct), and what
    /// belongs to them; the SQL filters name the cohorts by `key_id`.
    Cohorts {
        /// The key, whose rows in `api_key_cohorts` are `cohorts`.
        key_id: i64,
        /// The cohort tags.
        cohorts: Vec<String>,
    },
}

impl Scope {
    /// Whether a participant in `cohort` (none: untagged) is within the scope; an
    /// untagged participant is within no cohort's scope.
    pub fn allows(&self, cohort: Option<&str>) -> bool {
        match self {
            Scope::All => true,
            Scope::Cohorts { cohorts, .. } => {
                cohort.is_some_and(|c| cohorts.iter().any(|s| s == c))
            }
        }
    }

    /// The key whose cohorts limit a query (`None`: no limit), the argument of the
    /// store's scoped lists.
    pub fn limiting_key(&self) -> Option<i64> {
        match self {
            Scope::All => None,
            Scope::Cohorts { key_id, .. } => Some(*key_id),
        }
    }

    /// The cohorts, for a scoped key.
    pub fn cohorts(&self) -> Option<&[String]> {
        match self {
            Scope::All => None,
            Scope::Cohorts { cohorts, .. } => Some(cohorts),
        }
    }
}

/// Most cohorts one key may be scoped to.
pub const MAX_COHORTS: usize = 100;

/// The cohorts of a new key of `role`, checked: each 1 to 100 characters (as a
/// participant's cohort), at most [`MAX_COHORTS`], duplicates merged; an admin key
/// cannot be scoped, as it manages keys (it could make itself an unscoped one) and
/// reads the whole audit trail.
pub fn checked_cohorts(role: Role, cohorts: &[String]) -> Result<Vec<String>, String> {
    if cohorts.is_empty() {
        return Ok(Vec::new());
    }
    if role == Role::Admin {
        return Err("an admin key cannot be scoped to cohorts: it manages every key".into());
    }
    let length = |c: &String| c.chars().count();
    if let Some(bad) = cohorts.iter().find(|c| !(1..=100).contains(&length(c))) {
        return Err(format!(
            "cohort tags are 1 to 100 characters, got one of {}",
            length(bad)
        ));
    }
    let mut tags = cohorts.to_vec();
    tags.sort();
    tags.dedup();
    if tags.len() > MAX_COHORTS {
        return Err(format!(
            "a key may be scoped to at most {MAX_COHORTS} cohorts, got {}",
            tags.len()
        ));
    }
    Ok(tags)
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
    /// The cohorts it is scoped to, sorted; empty for an unscoped key.
    #[sqlx(skip)]
    pub cohorts: Vec<String>,
}

/// What an authenticated request may reach: its key, role and scope.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Credential {
    /// The key's id.
    pub key_id: i64,
    /// What it may do.
    pub role: Role,
    /// Which participants it reaches.
    pub scope: Scope,
}

/// The columns of [`Key`].
macro_rules! key_columns {
    () => {
        "id, role, label, created_at, last_used_at, revoked_at"
    };
}

/// Create an unscoped key with `role`; returns the token, which is not stored and
/// cannot be shown again.
pub async fn create(pool: &AnyPool, role: Role, label: Option<&str>) -> sqlx::Result<String> {
    Ok(create_key(pool, role, label, &[]).await?.1)
}

/// Create a key with `role` scoped to `cohorts` (checked by [`checked_cohorts`]; none:
/// unscoped), key and cohorts in one transaction; returns the stored key and its token.
pub async fn create_key(
    pool: &AnyPool,
    role: Role,
    label: Option<&str>,
    cohorts: &[String],
) -> sqlx::Result<(Key, String)> {
    let mut tx = pool.begin().await?;
    let (mut key, token) = insert_key(&mut tx, role, label).await?;
    for cohort in cohorts {
        sqlx::query("INSERT INTO api_key_cohorts (key_id, cohort) VALUES ($1, $2)")
            .bind(key.id)
            .bind(cohort)
            .execute(&mut *tx)
            .await?;
    }
    tx.commit().await?;
    key.cohorts = cohorts.to_vec();
    Ok((key, token))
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

/// The credential of `token`, if it is a known key that was not revoked (one query:
/// the key joined to its cohorts).
pub async fn credential(pool: &AnyPool, token: &str) -> sqlx::Result<Option<Credential>> {
    let rows: Vec<(i64, Role, Option<String>)> = sqlx::query_as(
        "SELECT k.id, k.role, c.cohort FROM api_keys k
         LEFT JOIN api_key_cohorts c ON c.key_id = k.id
         WHERE k.hash = $1 AND k.revoked_at IS NULL ORDER BY c.cohort",
    )
    .bind(hash(token))
    .fetch_all(pool)
    .await?;
    let Some(&(key_id, role, _)) = rows.first() else {
        return Ok(None);
    };
    let cohorts: Vec<String> = rows.into_iter().filter_map(|(_, _, c)| c).collect();
    let scope = if cohorts.is_empty() {
        Scope::All
    } else {
        Scope::Cohorts { key_id, cohorts }
    };
    Ok(Some(Credential {
        key_id,
        role,
        scope,
    }))
}

/// Fill in each key's cohorts.
async fn with_cohorts(pool: &AnyPool, mut keys: Vec<Key>) -> sqlx::Result<Vec<Key>> {
    let rows: Vec<(i64, String)> =
        sqlx::query_as("SELECT key_id, cohort FROM api_key_cohorts ORDER BY key_id, cohort")
            .fetch_all(pool)
            .await?;
    for key in &mut keys {
        key.cohorts = rows
            .iter()
            .filter(|(id, _)| *id == key.id)
            .map(|(_, c)| c.clone())
            .collect();
    }
    Ok(keys)
}

/// Record that key `id` was used now.
pub async fn touch(pool: &AnyPool, id: i64) -> sqlx::Result<()> {
    sqlx::query(Dialect::of(pool).sql("UPDATE api_keys SET last_used_at = {now} WHERE id = $1"))
        .bind(id)
        .execute(pool)
        .await?;
    Ok(())
}

/// Every key with its cohorts, oldest first.
pub async fn list(pool: &AnyPool) -> sqlx::Result<Vec<Key>> {
    let keys = sqlx::query_as(concat!(
        "SELECT ",
        key_columns!(),
        " FROM api_keys ORDER BY id"
    ))
    .fetch_all(pool)
    .await?;
    with_cohorts(pool, keys).await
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
    let mut keys = with_cohorts(pool, vec![key]).await?;
    Ok(keys.remove(0))
}
