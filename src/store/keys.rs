//! API keys: stored as SHA-256 hashes, with a role.

use rand::RngExt;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use sqlx::SqlitePool;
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

/// Create a key with `role`; returns the token, which is not stored and cannot be
/// shown again.
pub async fn create(pool: &SqlitePool, role: Role, label: Option<&str>) -> sqlx::Result<String> {
    let bytes: [u8; 24] = rand::rng().random();
    let token = format!("ht_{}", hex::encode(bytes));
    sqlx::query("INSERT INTO api_keys (hash, role, label) VALUES (?, ?, ?)")
        .bind(hash(&token))
        .bind(role.as_str())
        .bind(label)
        .execute(pool)
        .await?;
    Ok(token)
}

/// The role of `token`, if it is a known key.
pub async fn role_of(pool: &SqlitePool, token: &str) -> sqlx::Result<Option<Role>> {
    let role: Option<String> = sqlx::query_scalar("SELECT role FROM api_keys WHERE hash = ?")
        .bind(hash(token))
        .fetch_optional(pool)
        .await?;
    Ok(role.and_then(|r| r.parse().ok()))
}

/// Number of keys.
pub async fn count(pool: &SqlitePool) -> sqlx::Result<i64> {
    sqlx::query_scalar("SELECT COUNT(*) FROM api_keys")
        .fetch_one(pool)
        .await
}
