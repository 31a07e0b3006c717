//! Measurements (one visit each).

use super::Dialect;
use crate::ingest::PressureKind;
use sqlx::{AnyConnection, AnyPool, AssertSqlSafe, FromRow};

/// A stored measurement.
#[derive(Clone, Debug, PartialEq, FromRow)]
pub struct MeasurementRow {
    /// The row's id (the resource's id in its URL).
    pub id: i64,
    /// Id of the participant.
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

impl MeasurementRow {
    /// The prepared visit the fits use.
    pub fn prepared(&self) -> sqlx::Result<crate::upload::PreparedVisit> {
        super::decode("measurements.prepared", &self.prepared)
    }

    /// The accepted upload, as it was sent.
    pub fn upload(&self) -> sqlx::Result<serde_json::Value> {
        super::decode("measurements.input", &self.input)
    }
}

/// A new measurement with the models to fit.
pub struct NewMeasurement<'a> {
    /// Id of the participant.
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
    tx: &mut AnyConnection,
    m: &NewMeasurement<'_>,
) -> sqlx::Result<MeasurementRow> {
    sqlx::query_as(
        "INSERT INTO measurements (participant_id, measured_on, day_label, pressure_kind, input, prepared)
         VALUES ($1, $2, $3, $4, $5, $6) RETURNING *",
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
pub async fn get(pool: &AnyPool, id: i64) -> sqlx::Result<Option<MeasurementRow>> {
    sqlx::query_as("SELECT * FROM measurements WHERE id = $1")
        .bind(id)
        .fetch_optional(pool)
        .await
}

/// A measurement as lists show it: without the stored upload, the fields read in SQL.
#[derive(Clone, Debug, PartialEq, FromRow)]
pub struct MeasurementSummary {
    /// The row's id (the resource's id in its URL).
    pub id: i64,
    /// Id of the participant.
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
    /// Creation time.
    pub created_at: String,
    /// Last change.
    pub updated_at: String,
}

/// A page of a participant's measurements in id order, as summaries: one query, no
/// stored upload read or parsed.
pub async fn summaries_for_participant(
    pool: &AnyPool,
    participant_id: i64,
    after: i64,
    limit: i64,
    updated_since: Option<&str>,
) -> sqlx::Result<Vec<MeasurementSummary>> {
    let d = Dialect::of(pool);
    let sql = format!(
        "SELECT m.id, m.participant_id, m.measured_on, m.day_label, m.pressure_kind,
                {} AS period, {} AS height_cm, {} AS weight_kg, m.created_at, m.updated_at
         FROM measurements m WHERE m.participant_id = $1 AND m.id > $2
         AND ($3 IS NULL OR m.updated_at >= $3) ORDER BY m.id LIMIT $4",
        d.json_number("m.prepared", "measurement.period"),
        d.json_number("m.prepared", "measurement.height_cm"),
        d.json_number("m.prepared", "measurement.weight_kg"),
    );
    sqlx::query_as(AssertSqlSafe(sql))
        .bind(participant_id)
        .bind(after)
        .bind(updated_since)
        .bind(limit)
        .fetch_all(pool)
        .await
}
