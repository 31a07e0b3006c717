//! Moving a whole store between databases (SQLite → PostgreSQL when a deployment
//! outgrows one machine, or back): `hemotwin export` writes every row as JSON lines,
//! `hemotwin import` loads them into a new, empty, migrated store in one transaction.
//!
//! The file: a header line `{"hemotwin_export": 1, "schema": V}` (V: the last
//! migration, which both stores number alike), then one line per row,
//! `{"table": "...", "row": {column: value, ...}}`, in an order in which every row's
//! references come before it (fit jobs before their fits before the profile and twin
//! jobs that refer to those fits). Values are JSON numbers, strings or null; stored
//! JSON documents (uploads, reports) stay strings, byte for byte. API keys move too (as
//! their hashes), so clients keep their tokens, and so do idempotency records, so a
//! retry after the move is still answered by its first result. Webhooks move with their
//! signing secrets and their outbox, so receivers keep verifying and pending
//! deliveries are still made: an export file is as secret as the store.
//!
//! [`TABLES`] names every column of every table; an export first checks that the
//! database has no column it does not name, so a later migration cannot be left out
//! of it silently.

use super::Dialect;
use anyhow::{Context, bail};
use futures_util::TryStreamExt;
use serde_json::{Map, Value, json};
use sqlx::any::AnyRow;
use sqlx::{AnyPool, AssertSqlSafe, Row};
use std::io::{BufRead, Write};

/// The export format's version.
pub const FORMAT: i64 = 1;

/// The schema an export holds: the last migration that changed the tables' columns in
/// both dialects' folders (0016, webhooks and their outbox; SQLite's 0012 changes only
/// how new ids are allotted and 0013 adds a trigger, so an export's rows are the same
/// across them).
pub const SCHEMA: i64 = 16;

/// How a column's values are stored.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// 64-bit integer.
    Int,
    /// A double-precision number.
    Real,
    /// A string.
    Text,
}

/// A table as exported: its columns, and which of its rows go in this pass.
#[derive(Clone, Copy, Debug)]
pub struct Table {
    /// Table name.
    pub name: &'static str,
    /// Every column with its kind.
    pub columns: &'static [(&'static str, Kind)],
    /// The rows of this pass (`jobs` goes in two: before and after `fits`).
    pub filter: &'static str,
    /// Row order.
    pub order: &'static str,
}

use Kind::{Int, Real, Text};

const JOB_COLUMNS: &[(&str, Kind)] = &[
    ("id", Int),
    ("measurement_id", Int),
    ("model", Text),
    ("state", Text),
    ("fits_done", Int),
    ("fits_planned", Int),
    ("attempts", Int),
    ("locked_by", Text),
    ("error", Text),
    ("created_at", Text),
    ("started_at", Text),
    ("finished_at", Text),
    ("updated_at", Text),
    ("kind", Text),
    ("fit_id", Int),
    ("lease_until", Text),
    ("request", Text),
];

/// Every table, in an order in which references come first.
pub const TABLES: &[Table] = &[
    Table {
        name: "api_keys",
        columns: &[
            ("id", Int),
            ("hash", Text),
            ("role", Text),
            ("label", Text),
            ("created_at", Text),
            ("revoked_at", Text),
            ("last_used_at", Text),
        ],
        filter: "",
        order: "id",
    },
    Table {
        name: "api_key_cohorts",
        columns: &[("key_id", Int), ("cohort", Text)],
        filter: "",
        order: "key_id, cohort",
    },
    Table {
        name: "idempotency_keys",
        columns: &[
            ("api_key_id", Int),
            ("idempotency_key", Text),
            ("request_hash", Text),
            ("resource", Text),
            ("created_at", Text),
        ],
        filter: "",
        order: "api_key_id, idempotency_key",
    },
    Table {
        name: "participants",
        columns: &[
            ("id", Int),
            ("external_id", Text),
            ("sex", Text),
            ("birth_year", Int),
            ("height_cm", Real),
            ("cohort", Text),
            ("created_at", Text),
            ("updated_at", Text),
            ("version", Int),
        ],
        filter: "",
        order: "id",
    },
    Table {
        name: "measurements",
        columns: &[
            ("id", Int),
            ("participant_id", Int),
            ("measured_on", Text),
            ("day_label", Text),
            ("pressure_kind", Text),
            ("input", Text),
            ("prepared", Text),
            ("created_at", Text),
            ("updated_at", Text),
        ],
        filter: "",
        order: "id",
    },
    Table {
        name: "jobs",
        columns: JOB_COLUMNS,
        filter: "WHERE fit_id IS NULL",
        order: "id",
    },
    Table {
        name: "fits",
        columns: &[
            ("id", Int),
            ("job_id", Int),
            ("measurement_id", Int),
            ("model", Text),
            ("result", Text),
            ("created_at", Text),
            ("tracking", Text),
        ],
        filter: "",
        order: "id",
    },
    Table {
        name: "jobs",
        columns: JOB_COLUMNS,
        filter: "WHERE fit_id IS NOT NULL",
        order: "id",
    },
    Table {
        name: "profiles",
        columns: &[
            ("id", Int),
            ("job_id", Int),
            ("fit_id", Int),
            ("result", Text),
            ("created_at", Text),
        ],
        filter: "",
        order: "id",
    },
    Table {
        name: "posteriors",
        columns: &[
            ("id", Int),
            ("job_id", Int),
            ("fit_id", Int),
            ("result", Text),
            ("created_at", Text),
        ],
        filter: "",
        order: "id",
    },
    Table {
        name: "analyses",
        columns: &[("job_id", Int), ("result", Text), ("created_at", Text)],
        filter: "",
        order: "job_id",
    },
    Table {
        name: "audit_events",
        columns: &[
            ("id", Int),
            ("at", Text),
            ("key_id", Int),
            ("method", Text),
            ("route", Text),
            ("resource_id", Int),
            ("participant_id", Int),
            ("cohort", Text),
            ("status", Int),
            ("request_id", Text),
        ],
        filter: "",
        order: "id",
    },
    Table {
        name: "webhooks",
        columns: &[
            ("id", Int),
            ("key_id", Int),
            ("url", Text),
            ("secret", Text),
            ("cohort", Text),
            ("description", Text),
            ("created_at", Text),
        ],
        filter: "",
        order: "id",
    },
    Table {
        name: "webhook_events",
        columns: &[("webhook_id", Int), ("event", Text)],
        filter: "",
        order: "webhook_id, event",
    },
    Table {
        name: "webhook_deliveries",
        columns: &[
            ("id", Int),
            ("webhook_id", Int),
            ("event_id", Text),
            ("event", Text),
            ("payload", Text),
            ("state", Text),
            ("attempts", Int),
            ("next_attempt_at", Text),
            ("window_start", Text),
            ("locked_by", Text),
            ("lease_until", Text),
            ("created_at", Text),
            ("finished_at", Text),
        ],
        filter: "",
        order: "id",
    },
    Table {
        name: "webhook_attempts",
        columns: &[
            ("delivery_id", Int),
            ("attempt", Int),
            ("at", Text),
            ("status", Int),
            ("error", Text),
            ("response", Text),
            ("duration_ms", Int),
        ],
        filter: "",
        order: "delivery_id, attempt",
    },
];

/// The tables whose `id` is generated (a PostgreSQL identity to move past the
/// imported ids).
const GENERATED_IDS: &[&str] = &[
    "api_keys",
    "participants",
    "measurements",
    "jobs",
    "fits",
    "profiles",
    "posteriors",
    "audit_events",
    "webhooks",
    "webhook_deliveries",
];

/// The columns `table` has in the database at `pool`.
pub async fn columns_in_database(pool: &AnyPool, table: &str) -> sqlx::Result<Vec<String>> {
    let sql = match Dialect::of(pool) {
        Dialect::Sqlite => "SELECT name FROM pragma_table_info($1) ORDER BY cid",
        Dialect::Postgres => {
            "SELECT CAST(column_name AS TEXT) FROM information_schema.columns
             WHERE table_schema = current_schema() AND table_name = $1 ORDER BY ordinal_position"
        }
    };
    sqlx::query_scalar(sql).bind(table).fetch_all(pool).await
}

/// Fail if a table of the database has a column [`TABLES`] does not name (or lacks
/// one it names).
async fn check_schema(pool: &AnyPool) -> anyhow::Result<()> {
    for table in TABLES {
        let mut found = columns_in_database(pool, table.name).await?;
        let mut known: Vec<String> = table.columns.iter().map(|(c, _)| c.to_string()).collect();
        found.sort();
        known.sort();
        if found != known {
            bail!(
                "table {} has columns {found:?}, the export knows {known:?}: \
                 this hemotwin cannot move this database",
                table.name
            );
        }
    }
    Ok(())
}

/// One row as a JSON object.
fn row_json(row: &AnyRow, columns: &[(&str, Kind)]) -> sqlx::Result<Value> {
    let mut object = Map::new();
    for (i, (name, kind)) in columns.iter().enumerate() {
        let value = match kind {
            Int => json!(row.try_get::<Option<i64>, _>(i)?),
            Real => json!(row.try_get::<Option<f64>, _>(i)?),
            Text => json!(row.try_get::<Option<String>, _>(i)?),
        };
        object.insert(name.to_string(), value);
    }
    Ok(Value::Object(object))
}

/// What an export or an import moved: rows per table, in [`TABLES`] order.
pub type Counts = Vec<(&'static str, u64)>;

/// Write every row of the store at `pool` to `out` as JSON lines, from one consistent
/// snapshot (a read transaction; repeatable read on PostgreSQL).
pub async fn export(pool: &AnyPool, out: &mut impl Write) -> anyhow::Result<Counts> {
    check_schema(pool).await?;
    let mut tx = pool.begin().await?;
    if Dialect::of(pool) == Dialect::Postgres {
        sqlx::query("SET TRANSACTION ISOLATION LEVEL REPEATABLE READ READ ONLY")
            .execute(&mut *tx)
            .await?;
    }
    writeln!(
        out,
        "{}",
        json!({"hemotwin_export": FORMAT, "schema": SCHEMA})
    )?;
    let mut counts = Counts::new();
    for table in TABLES {
        let names: Vec<&str> = table.columns.iter().map(|(c, _)| *c).collect();
        let sql = format!(
            "SELECT {} FROM {} {} ORDER BY {}",
            names.join(", "),
            table.name,
            table.filter,
            table.order
        );
        let mut rows = sqlx::query(AssertSqlSafe(sql)).fetch(&mut *tx);
        let mut n = 0;
        while let Some(row) = rows.try_next().await? {
            let line = json!({"table": table.name, "row": row_json(&row, table.columns)?});
            writeln!(out, "{line}")?;
            n += 1;
        }
        counts.push((table.name, n));
    }
    drop(tx);
    out.flush()?;
    Ok(counts)
}

/// Bind a JSON value as a column of `kind` (null as that kind's NULL, so PostgreSQL
/// knows its type).
fn bind_value<'q>(
    query: sqlx::query::Query<'q, sqlx::Any, sqlx::any::AnyArguments>,
    kind: Kind,
    value: &Value,
) -> Result<sqlx::query::Query<'q, sqlx::Any, sqlx::any::AnyArguments>, &'static str> {
    Ok(match (kind, value) {
        (Int, Value::Null) => query.bind(None::<i64>),
        (Int, v) => query.bind(v.as_i64().ok_or("expected an integer")?),
        (Real, Value::Null) => query.bind(None::<f64>),
        (Real, v) => query.bind(v.as_f64().ok_or("expected a number")?),
        (Text, Value::Null) => query.bind(None::<String>),
        (Text, v) => query.bind(v.as_str().ok_or("expected a string")?.to_string()),
    })
}

/// Load an export into the store at `pool`, which must hold no rows (a new database,
/// migrated): every row or, on any error (named with its line), none. Participants'
/// versions are set back to the exported ones at the end (loading their visits and fits
/// raised them), so that the views' ETags move with the data.
pub async fn import(pool: &AnyPool, input: impl BufRead) -> anyhow::Result<Counts> {
    check_schema(pool).await?;
    let mut tx = pool.begin().await?;
    ensure_empty(&mut tx).await?;
    let mut lines = input.lines();
    check_header(&lines.next().context("empty input")??)?;
    let mut counts: Counts = Vec::new();
    let mut versions = Vec::new();
    for (i, line) in lines.enumerate() {
        let line = line?;
        if line.trim().is_empty() {
            continue;
        }
        let (table, id, version) = insert_line(&mut tx, i + 2, &line).await?;
        if table == "participants" {
            versions.push((id, version));
        }
        match counts.iter_mut().find(|(t, _)| *t == table) {
            Some((_, n)) => *n += 1,
            None => counts.push((table, 1)),
        }
    }
    for (id, version) in versions {
        sqlx::query("UPDATE participants SET version = $1 WHERE id = $2")
            .bind(version)
            .bind(id)
            .execute(&mut *tx)
            .await?;
    }
    if Dialect::of(pool) == Dialect::Postgres {
        advance_sequences(&mut tx).await?;
    }
    tx.commit().await?;
    Ok(counts)
}

/// Refuse to import into a store that holds any row.
async fn ensure_empty(tx: &mut sqlx::AnyConnection) -> anyhow::Result<()> {
    for table in TABLES {
        let rows: i64 = sqlx::query_scalar(AssertSqlSafe(format!(
            "SELECT COUNT(*) FROM {}",
            table.name
        )))
        .fetch_one(&mut *tx)
        .await?;
        if rows > 0 {
            bail!(
                "the target database is not empty ({} holds {rows} rows): import into a new one",
                table.name
            );
        }
    }
    Ok(())
}

/// Check line 1: an export of the format and schema this hemotwin reads.
fn check_header(line: &str) -> anyhow::Result<()> {
    let header: Value =
        serde_json::from_str(line).context("line 1: not a hemotwin export header")?;
    if header["hemotwin_export"] != json!(FORMAT) || header["schema"] != json!(SCHEMA) {
        bail!(
            "line 1: export format {} of schema {}; this hemotwin reads format {FORMAT} of schema {SCHEMA}",
            header["hemotwin_export"],
            header["schema"]
        );
    }
    Ok(())
}

/// Insert the row on line `number` of an export into its table; returns the table's name
/// and the row's `id` and `version` (where it has them). Errors name the line, and the
/// column where a value has the wrong kind.
async fn insert_line(
    tx: &mut sqlx::AnyConnection,
    number: usize,
    line: &str,
) -> anyhow::Result<(&'static str, Option<i64>, Option<i64>)> {
    let entry: Value =
        serde_json::from_str(line).with_context(|| format!("line {number}: not JSON"))?;
    let table = TABLES
        .iter()
        .find(|t| entry["table"].as_str() == Some(t.name))
        .with_context(|| format!("line {number}: unknown table {:?}", entry["table"]))?;
    let name = table.name;
    let row = entry["row"]
        .as_object()
        .with_context(|| format!("line {number}: no row object"))?;
    if let Some(extra) = row
        .keys()
        .find(|k| !table.columns.iter().any(|(c, _)| c == k))
    {
        bail!("line {number}: {name} has no column {extra}");
    }
    let names: Vec<&str> = table.columns.iter().map(|(c, _)| *c).collect();
    let placeholders: Vec<String> = (1..=names.len()).map(|k| format!("${k}")).collect();
    let sql = format!(
        "INSERT INTO {name} ({}) VALUES ({})",
        names.join(", "),
        placeholders.join(", ")
    );
    let mut query = sqlx::query(AssertSqlSafe(sql));
    for (column, kind) in table.columns {
        let value = row.get(*column).unwrap_or(&Value::Null);
        query = bind_value(query, *kind, value)
            .map_err(|e| anyhow::anyhow!("line {number}: {name}.{column}: {e}"))?;
    }
    query
        .execute(&mut *tx)
        .await
        .with_context(|| format!("line {number}: cannot insert into {name}"))?;
    let integer = |column: &str| row.get(column).and_then(Value::as_i64);
    Ok((name, integer("id"), integer("version")))
}

/// On PostgreSQL, move each generated-id sequence past the imported ids, so that new
/// rows never reuse one.
async fn advance_sequences(tx: &mut sqlx::AnyConnection) -> anyhow::Result<()> {
    for table in GENERATED_IDS {
        sqlx::query(AssertSqlSafe(format!(
            "SELECT setval(pg_get_serial_sequence('{table}', 'id'),
                           (SELECT COALESCE(MAX(id), 0) + 1 FROM {table}), false)"
        )))
        .execute(&mut *tx)
        .await?;
    }
    Ok(())
}
