//! Measurements (one visit each).

use crate::ingest::PressureKind;
use sqlx::{FromRow, SqliteConnection, SqlitePool};

/// A stored measurement.
#[derive(Clone, Debug, PartialEq, FromRow)]
pub struct MeasurementRow {
    /// Id.
    pub id: i64,
    /// Participant.
    pub participant_id: i64,
    /// Date of the visit (YYYY-MM-DD), if given.
    pub measured_on: Option<String>,
    /// Day label, if given.
    pub day_label: Option<String>,
    /// Where the pressure waveform was measured.
    pub pressure_kind: PressureKind,
    /// The accepted request, JSON.
    pub input: String,
    /// The prepared cycle the fits use, JSON.
    pub prepared: String,
    /// Creation time.
    pub created_at: String,
    /// Last change.
    pub updated_at: String,
}

/// A new measurement with the models to fit.
pub struct NewMeasurement<'a> {
    /// Participant.
    pub participant_id: i64,
    /// Visit date.
    pub measured_on: Option<&'a str>,
    /// Day label.
    pub day_label: Option<&'a str>,
    /// Pressure waveform kind.
    pub pressure_kind: PressureKind,
    /// Accepted request, JSON.
    pub input: String,
    /// Prepared cycle, JSON.
    pub prepared: String,
}

/// Store a measurement inside `tx` (the transaction that queues its jobs:
/// [`crate::jobs::enqueue_visit`]).
pub async fn insert(
    tx: &mut SqliteConnection,
    m: &NewMeasurement<'_>,
) -> sqlx::Result<MeasurementRow> {
    sqlx::query_as(
        "INSERT INTO measurements (participant_id, measured_on, day_label, pressure_kind, input, prepared)
         VALUES (?, ?, ?, ?, ?, ?) RETURNING *",
    )
    .bind(m.participant_id)
    .bind(m.measured_on)
    .bind(m.day_label)
    .bind(m.pressure_kind)
    .bind(&m.input)
    .bind(&m.prepared)
    .fetch_one(tx)
    .await
}

/// One measurement.
pub async fn get(pool: &SqlitePool, id: i64) -> sqlx::Result<Option<MeasurementRow>> {
    sqlx::query_as("SELECT * FROM measurements WHERE id = ?")
        .bind(id)
        .fetch_optional(pool)
        .await
}

/// A measurement as lists show it: without the stored upload, the fields read in SQL.
#[derive(Clone, Debug, PartialEq, FromRow)]
pub struct MeasurementSummary {
    /// Id.
    pub id: i64,
    /// Participant.
    pub participant_id: i64,
    /// Visit date.
    pub measured_on: Option<String>,
    /// Day label.
    pub day_label: Option<String>,
    /// Pressure kind.
    pub pressure_kind: PressureKind,
    /// Heart period used, s.
    pub period: f64,
    /// Height used, cm.
    pub height_cm: f64,
    /// Weight used, kg.
    pub weight_kg: f64,
    /// Ids of its fit jobs, comma-separated.
    pub job_ids: Option<String>,
    /// Creation time.
    pub created_at: String,
    /// Last change.
    pub updated_at: String,
}

/// A page of a participant's measurements in id order, as summaries: one query, no
/// stored upload read or parsed.
pub async fn summaries_for_participant(
    pool: &SqlitePool,
    participant_id: i64,
    after: i64,
    limit: i64,
    updated_since: Option<&str>,
) -> sqlx::Result<Vec<MeasurementSummary>> {
    sqlx::query_as(
        "SELECT m.id, m.participant_id, m.measured_on, m.day_label, m.pressure_kind,
                json_extract(m.prepared, '$.measurement.period') AS period,
                json_extract(m.prepared, '$.measurement.height_cm') AS height_cm,
                json_extract(m.prepared, '$.measurement.weight_kg') AS weight_kg,
                (SELECT group_concat(j.id) FROM jobs j
                  WHERE j.measurement_id = m.id AND j.kind = 'fit') AS job_ids,
                m.created_at, m.updated_at
         FROM measurements m WHERE m.participant_id = ? AND m.id > ?
         AND (? IS NULL OR m.updated_at >= ?) ORDER BY m.id LIMIT ?",
    )
    .bind(participant_id)
    .bind(after)
    .bind(updated_since)
    .bind(updated_since)
    .bind(limit)
    .fetch_all(pool)
    .await
}

/// Ids of the fit jobs of a measurement.
pub async fn job_ids(pool: &SqlitePool, measurement_id: i64) -> sqlx::Result<Vec<i64>> {
    sqlx::query_scalar("SELECT id FROM jobs WHERE measurement_id = ? AND kind = 'fit' ORDER BY id")
        .bind(measurement_id)
        .fetch_all(pool)
        .await
}
