//! Storage: connection, migrations and one file per table family, on SQLite (the
//! embedded default) or PostgreSQL (one store shared by many API and worker processes).
//!
//! The functions run on sqlx's `Any` driver, so one function serves both databases. Most
//! statements are the same SQL in both dialects (`$1` placeholders, `RETURNING`,
//! `ON CONFLICT`); where SQLite and PostgreSQL differ, [`Dialect`] supplies the
//! fragment: the current time, JSON field extraction, string aggregation, the claim's
//! row lock. Timestamps are stored as UTC RFC 3339 text with milliseconds in both, taken
//! from the database's clock, so that replicas on several machines agree on lease ends.
//! Each function is a small async query; multi-row changes take a transaction so that a
//! failure leaves nothing half-stored.

pub mod analyses;
pub mod audit;
pub mod cohorts;
pub mod fits;
pub mod idempotency;
pub mod keys;
pub mod measurements;
pub mod participants;
pub mod posteriors;
pub mod profiles;
pub mod transfer;
pub mod webhooks;

use crate::ingest::PressureKind;
use crate::model::Circulation;
use anyhow::Context;
use sqlx::any::{AnyConnectOptions, AnyPoolOptions};
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode};
use sqlx::{AnyConnection, AnyPool, AssertSqlSafe, Connection, Executor, Transaction};
use std::str::FromStr;
use std::time::Duration;

/// The SQL dialect a pool speaks.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Dialect {
    /// SQLite 3 (bundled with sqlx): one file, one writer at a time.
    Sqlite,
    /// PostgreSQL ≥ 13.
    Postgres,
}

/// The advisory lock PostgreSQL write transactions take in [`begin_write`] ("hemo").
const WRITE_LOCK: i64 = 0x6865_6d6f;

impl Dialect {
    /// The dialect of a database URL: `postgres://` or `postgresql://` is PostgreSQL,
    /// anything else is handed to SQLite.
    pub fn of_url(url: &str) -> Dialect {
        if url.starts_with("postgres://") || url.starts_with("postgresql://") {
            Dialect::Postgres
        } else {
            Dialect::Sqlite
        }
    }

    /// The dialect of a pool.
    pub fn of(pool: &AnyPool) -> Dialect {
        Dialect::of_url(pool.connect_options().database_url.as_str())
    }

    /// The dialect of one connection (inside a transaction).
    pub fn of_connection(conn: &AnyConnection) -> Dialect {
        if conn.backend_name() == "PostgreSQL" {
            Dialect::Postgres
        } else {
            Dialect::Sqlite
        }
    }

    /// The current time as stored: UTC RFC 3339 with milliseconds
    /// (`2026-12-14T21:51:48.123Z`), so that text order is time order.
    pub fn now(self) -> &'static str {
        match self {
            Dialect::Sqlite => "strftime('%Y-%m-%dT%H:%M:%fZ', 'now')",
            // Defined by the first PostgreSQL migration: `to_char` of `clock_timestamp()`.
            Dialect::Postgres => "hemotwin_now()",
        }
    }

    /// The time `seconds` (an SQL expression: a parameter or a literal, negative for
    /// the past) from now, as stored.
    pub fn now_plus(self, seconds: &str) -> String {
        match self {
            Dialect::Sqlite => {
                format!("strftime('%Y-%m-%dT%H:%M:%fZ', 'now', ({seconds}) || ' seconds')")
            }
            // Defined by the first PostgreSQL migration.
            Dialect::Postgres => format!("hemotwin_now_plus({seconds})"),
        }
    }

    /// The seconds from the stored time in `column` to now, as a double.
    pub fn seconds_since(self, column: &str) -> String {
        match self {
            Dialect::Sqlite => format!("((julianday('now') - julianday({column})) * 86400.0)"),
            Dialect::Postgres => format!(
                "CAST(EXTRACT(EPOCH FROM (clock_timestamp() - CAST({column} AS timestamptz))) \
                 AS DOUBLE PRECISION)"
            ),
        }
    }

    /// `template` with each `{now}` replaced by [`Dialect::now`].
    pub fn sql(self, template: &str) -> AssertSqlSafe<String> {
        AssertSqlSafe(template.replace("{now}", self.now()))
    }

    /// The SQL of the string at `path` (dot-separated) in the JSON text `column`, NULL
    /// where there is none.
    pub fn json_text(self, column: &str, path: &str) -> String {
        match self {
            Dialect::Sqlite => format!("json_extract({column}, '$.{path}')"),
            Dialect::Postgres => format!(
                "CAST({column} AS jsonb) #>> '{{{}}}'",
                path.replace('.', ",")
            ),
        }
    }

    /// The number at `path` (dot-separated keys) of the JSON text in `column`, as a
    /// double (NULL when absent).
    pub fn json_number(self, column: &str, path: &str) -> String {
        match self {
            Dialect::Sqlite => format!("CAST(json_extract({column}, '$.{path}') AS REAL)"),
            Dialect::Postgres => format!(
                "CAST(CAST({column} AS jsonb) #>> '{{{}}}' AS DOUBLE PRECISION)",
                path.replace('.', ",")
            ),
        }
    }
}

/// Open and migrate the database at `url`: a SQLite file (created if missing, in WAL
/// mode with foreign keys enforced) or a PostgreSQL database (which must exist).
pub async fn connect(url: &str) -> anyhow::Result<AnyPool> {
    sqlx::any::install_default_drivers();
    let dialect = Dialect::of_url(url);
    if dialect == Dialect::Sqlite {
        create_sqlite(url).await?;
    }
    let options = AnyConnectOptions::from_str(url)
        .with_context(|| format!("invalid database URL {}", redacted(url)))?;
    let pool = AnyPoolOptions::new()
        .max_connections(8)
        .acquire_timeout(Duration::from_secs(30))
        .after_connect(move |conn, _| {
            Box::pin(async move {
                if dialect == Dialect::Sqlite {
                    conn.execute("PRAGMA synchronous = NORMAL; PRAGMA busy_timeout = 10000")
                        .await?;
                }
                Ok(())
            })
        })
        .connect_with(options)
        .await
        .with_context(|| format!("cannot open database {}", redacted(url)))?;
    let migrated = match dialect {
        Dialect::Sqlite => sqlx::migrate!("./migrations/sqlite").run(&pool).await,
        Dialect::Postgres => sqlx::migrate!("./migrations/postgres").run(&pool).await,
    };
    migrated.context("cannot migrate the database")?;
    Ok(pool)
}

/// Create a missing SQLite file and put it in WAL mode (a setting kept by the file),
/// which the `Any` driver's URL options cannot ask for.
async fn create_sqlite(url: &str) -> anyhow::Result<()> {
    let options = SqliteConnectOptions::from_str(url)
        .with_context(|| format!("invalid database URL {url}"))?
        .create_if_missing(true)
        .journal_mode(SqliteJournalMode::Wal)
        .busy_timeout(Duration::from_secs(10));
    let conn = sqlx::SqliteConnection::connect_with(&options)
        .await
        .with_context(|| format!("cannot open database {url}"))?;
    conn.close().await?;
    Ok(())
}

/// `url` without its password, for messages and logs.
pub fn redacted(url: &str) -> String {
    match (url.find("://"), url.rfind('@')) {
        (Some(scheme), Some(at)) if at > scheme => {
            let credentials = &url[scheme + 3..at];
            match credentials.split_once(':') {
                Some((user, _)) => format!("{}{user}:***{}", &url[..scheme + 3], &url[at..]),
                None => url.to_string(),
            }
        }
        _ => url.to_string(),
    }
}

/// A transaction that writes with the store's write lock held from its start, so that
/// a count checked inside it (the queue bound, the last admin key) still holds at its
/// commit: SQLite's `BEGIN IMMEDIATE`, or a transaction-scoped advisory lock on
/// PostgreSQL (which queues such transactions one after the other and blocks nothing
/// else).
pub async fn begin_write(pool: &AnyPool) -> sqlx::Result<Transaction<'static, sqlx::Any>> {
    match Dialect::of(pool) {
        Dialect::Sqlite => pool.begin_with("BEGIN IMMEDIATE").await,
        Dialect::Postgres => {
            let mut tx = pool.begin().await?;
            sqlx::query("SELECT pg_advisory_xact_lock($1)")
                .bind(WRITE_LOCK)
                .execute(&mut *tx)
                .await?;
            Ok(tx)
        }
    }
}

/// A JSON column whose text does not decode as the type hemotwin stores in it (a
/// damaged store, or one written by an incompatible version).
#[derive(Debug, thiserror::Error)]
#[error("stored {column} unreadable: {source}")]
pub struct Unreadable {
    /// `table.column`.
    pub column: &'static str,
    /// What the JSON decoder said.
    #[source]
    pub source: serde_json::Error,
}

/// Decode the JSON text of `column` (`table.column`) as `T`. Every stored JSON type is
/// decoded by one accessor that calls this, next to the query that reads it; a failure
/// is a [`sqlx::Error::Decode`] carrying [`Unreadable`], so it travels as any other
/// storage error.
pub(crate) fn decode<T: serde::de::DeserializeOwned>(
    column: &'static str,
    text: &str,
) -> sqlx::Result<T> {
    serde_json::from_str(text)
        .map_err(|source| sqlx::Error::Decode(Box::new(Unreadable { column, source })))
}

/// The newest result a job stored for a fit: its profiles, or its posterior.
#[derive(Clone, Debug)]
pub struct FitResult<T> {
    /// The job that computed it.
    pub job_id: i64,
    /// The result.
    pub value: T,
    /// When it was stored, UTC.
    pub created_at: String,
}

/// The newest row of `table` (a per-fit result table: `profiles`, `posteriors`) for
/// `fit_id`, its `result` column decoded.
async fn latest_fit_result<T: serde::de::DeserializeOwned>(
    pool: &AnyPool,
    table: &'static str,
    column: &'static str,
    fit_id: i64,
) -> sqlx::Result<Option<FitResult<T>>> {
    let row: Option<(i64, String, String)> = sqlx::query_as(AssertSqlSafe(format!(
        "SELECT job_id, result, created_at FROM {table} WHERE fit_id = $1
         ORDER BY id DESC LIMIT 1"
    )))
    .bind(fit_id)
    .fetch_optional(pool)
    .await?;
    row.map(|(job_id, result, created_at)| {
        Ok(FitResult {
            job_id,
            value: decode(column, &result)?,
            created_at,
        })
    })
    .transpose()
}

/// Whether an error is a violation of a UNIQUE constraint.
pub fn is_unique_violation(err: &sqlx::Error) -> bool {
    matches!(err, sqlx::Error::Database(e) if e.is_unique_violation())
}

/// Stores a Rust enum as the TEXT of its `as_str` and reads it back by `FromStr`; the
/// columns' CHECK constraints list the same names.
#[macro_export]
macro_rules! text_column {
    ($t:ty) => {
        impl sqlx::Type<sqlx::Any> for $t {
            fn type_info() -> sqlx::any::AnyTypeInfo {
                <str as sqlx::Type<sqlx::Any>>::type_info()
            }

            fn compatible(ty: &sqlx::any::AnyTypeInfo) -> bool {
                <str as sqlx::Type<sqlx::Any>>::compatible(ty)
            }
        }

        impl<'q> sqlx::Encode<'q, sqlx::Any> for $t {
            fn encode_by_ref(
                &self,
                buf: &mut <sqlx::Any as sqlx::Database>::ArgumentBuffer,
            ) -> Result<sqlx::encode::IsNull, sqlx::error::BoxDynError> {
                <&str as sqlx::Encode<'q, sqlx::Any>>::encode(self.as_str(), buf)
            }
        }

        impl<'r> sqlx::Decode<'r, sqlx::Any> for $t {
            fn decode(value: sqlx::any::AnyValueRef<'r>) -> Result<Self, sqlx::error::BoxDynError> {
                let text = <&str as sqlx::Decode<'r, sqlx::Any>>::decode(value)?;
                Ok(text.parse::<$t>()?)
            }
        }
    };
}

text_column!(Circulation);
text_column!(PressureKind);
