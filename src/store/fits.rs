//! Fits, one per succeeded fit job, with the report and its tracking view; and the
//! profiles computed for them.

use super::Dialect;
use crate::ingest::PressureKind;
use crate::model::Circulation;
use sqlx::{AnyConnection, AnyPool, AssertSqlSafe, FromRow};

/// A stored fit.
#[derive(Clone, Debug, PartialEq, FromRow)]
pub struct FitRow {
    /// The row's id (the resource's id in its URL).
    pub id: i64,
    /// The job that made it.
    pub job_id: i64,
    /// The measurement fitted.
    pub measurement_id: i64,
    /// The model fitted.
    pub model: Circulation,
    /// The report, JSON.
    pub result: String,
    /// Creation time.
    pub created_at: String,
}

impl FitRow {
    /// The fit's report.
    pub fn report(&self) -> sqlx::Result<crate::analysis::report::FitReport> {
        report(&self.result)
    }
}

/// A stored report (`fits.result`).
fn report(text: &str) -> sqlx::Result<crate::analysis::report::FitReport> {
    super::decode("fits.result", text)
}

/// A stored tracking view (`fits.tracking`).
fn tracked(text: &str) -> sqlx::Result<crate::analysis::tracking::TrackedFit> {
    super::decode("fits.tracking", text)
}

/// One fit.
pub async fn get(pool: &AnyPool, id: i64) -> sqlx::Result<Option<FitRow>> {
    sqlx::query_as(
        "SELECT id, job_id, measurement_id, model, result, created_at FROM fits WHERE id = $1",
    )
    .bind(id)
    .fetch_optional(pool)
    .await
}

/// Store the fit of `job_id` with its tracking view, inside the transaction that marks the
/// job succeeded (a second call for the same job stores nothing: one fit per job).
pub async fn insert(
    tx: &mut AnyConnection,
    job_id: i64,
    measurement_id: i64,
    model: Circulation,
    result: &str,
    tracking: &str,
) -> sqlx::Result<()> {
    sqlx::query(
        "INSERT INTO fits (job_id, measurement_id, model, result, tracking) VALUES ($1, $2, $3, $4, $5)
         ON CONFLICT (job_id) DO NOTHING",
    )
    .bind(job_id)
    .bind(measurement_id)
    .bind(model)
    .bind(result)
    .bind(tracking)
    .execute(tx)
    .await?;
    Ok(())
}

/// A fit with the visit it belongs to, for tracking.
#[derive(Clone, Debug, PartialEq, FromRow)]
pub struct VisitFitRow {
    /// Fit id.
    pub fit_id: i64,
    /// Measurement id.
    pub measurement_id: i64,
    /// Visit date.
    pub measured_on: Option<String>,
    /// Day label.
    pub day_label: Option<String>,
    /// Pressure kind.
    pub pressure_kind: PressureKind,
    /// Which model: the closed or the open loop.
    pub model: Circulation,
    /// The transfer to central pressure the upload asked for (`radial_to_aortic`,
    /// `brachial_to_aortic`), if any: such a fit is of another waveform than the
    /// recorded one.
    pub transfer: Option<String>,
    /// The fit's tracking view, JSON (`analysis::tracking::TrackedFit`).
    pub tracking: String,
}

impl VisitFitRow {
    /// The fit's tracking view.
    pub fn tracked(&self) -> sqlx::Result<crate::analysis::tracking::TrackedFit> {
        tracked(&self.tracking)
    }
}

/// Every fit of a participant with its tracking view, ordered by visit date (undated
/// last), then measurement id.
pub async fn of_participant(pool: &AnyPool, participant_id: i64) -> sqlx::Result<Vec<VisitFitRow>> {
    let sql = format!(
        "SELECT f.id AS fit_id, m.id AS measurement_id, m.measured_on, m.day_label,
                m.pressure_kind, f.model, {} AS transfer, f.tracking
         FROM fits f JOIN measurements m ON m.id = f.measurement_id
         WHERE m.participant_id = $1 AND f.tracking IS NOT NULL
         ORDER BY m.measured_on IS NULL, m.measured_on, m.id, f.model",
        Dialect::of(pool).json_text("m.input", "transfer")
    );
    sqlx::query_as(sqlx::AssertSqlSafe(sql))
        .bind(participant_id)
        .fetch_all(pool)
        .await
}

/// Fits stored before the tracking column existed, (id, report or why it cannot be
/// read), with ids after `after`, at most `limit`.
pub async fn untracked(
    pool: &AnyPool,
    after: i64,
    limit: i64,
) -> sqlx::Result<Vec<(i64, sqlx::Result<crate::analysis::report::FitReport>)>> {
    let rows: Vec<(i64, String)> = sqlx::query_as(
        "SELECT id, result FROM fits WHERE tracking IS NULL AND id > $1 ORDER BY id LIMIT $2",
    )
    .bind(after)
    .bind(limit)
    .fetch_all(pool)
    .await?;
    Ok(rows
        .into_iter()
        .map(|(id, text)| (id, report(&text)))
        .collect())
}

/// Write the tracking view of a fit stored without one.
///
/// The participant's version stays as it is: the views it tags do not change.
pub async fn set_tracking(pool: &AnyPool, id: i64, tracking: &str) -> sqlx::Result<()> {
    sqlx::query("UPDATE fits SET tracking = $1 WHERE id = $2 AND tracking IS NULL")
        .bind(tracking)
        .bind(id)
        .execute(pool)
        .await?;
    Ok(())
}

/// The fit a job produced, if any.
pub async fn of_job(pool: &AnyPool, job_id: i64) -> sqlx::Result<Option<i64>> {
    sqlx::query_scalar("SELECT id FROM fits WHERE job_id = $1")
        .bind(job_id)
        .fetch_optional(pool)
        .await
}

/// A fit of a cohort's participant with its visit, for cohort statistics.
#[derive(Clone, Debug, PartialEq, FromRow)]
pub struct CohortFitRow {
    /// Id of the participant.
    pub participant_id: i64,
    /// Fit id.
    pub fit_id: i64,
    /// Measurement id.
    pub measurement_id: i64,
    /// Visit date.
    pub measured_on: Option<String>,
    /// Day label.
    pub day_label: Option<String>,
    /// Pressure kind.
    pub pressure_kind: PressureKind,
    /// The transfer to central pressure the upload asked for (`radial_to_aortic`,
    /// `brachial_to_aortic`), if any.
    pub transfer: Option<String>,
    /// The fit's tracking view, JSON.
    pub tracking: String,
    /// The participant's sex.
    pub sex: super::participants::Sex,
    /// The participant's year of birth.
    pub birth_year: i64,
    /// Height at the visit, cm.
    pub height_cm: f64,
    /// Weight at the visit, kg.
    pub weight_kg: f64,
    /// Measured stroke volume, mL.
    pub sv: f64,
    /// VO2max at the visit, mL/kg/min, if measured.
    pub vo2max: Option<f64>,
}

impl CohortFitRow {
    /// The fit's tracking view.
    pub fn tracked(&self) -> sqlx::Result<crate::analysis::tracking::TrackedFit> {
        tracked(&self.tracking)
    }
}

/// Every fit with `model` of the participants tagged `cohort`, by participant, then in
/// visit order (by date, undated last, then by upload).
pub async fn of_cohort(
    pool: &AnyPool,
    cohort: &str,
    model: Circulation,
) -> sqlx::Result<Vec<CohortFitRow>> {
    let d = Dialect::of(pool);
    let sql = format!(
        "SELECT p.id AS participant_id, f.id AS fit_id, m.id AS measurement_id, m.measured_on,
                m.day_label, m.pressure_kind, {} AS transfer, f.tracking, p.sex, p.birth_year,
                {} AS height_cm, {} AS weight_kg, {} AS sv, {} AS vo2max
         FROM participants p
         JOIN measurements m ON m.participant_id = p.id
         JOIN fits f ON f.measurement_id = m.id
         WHERE p.cohort = $1 AND f.model = $2 AND f.tracking IS NOT NULL
         ORDER BY p.id, m.measured_on IS NULL, m.measured_on, m.id",
        d.json_text("m.input", "transfer"),
        d.json_number("m.prepared", "measurement.height_cm"),
        d.json_number("m.prepared", "measurement.weight_kg"),
        d.json_number("m.prepared", "measurement.sv"),
        d.json_number("m.input", "vo2max"),
    );
    sqlx::query_as(AssertSqlSafe(sql))
        .bind(cohort)
        .bind(model)
        .fetch_all(pool)
        .await
}
