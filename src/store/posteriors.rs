//! The `posteriors` table: the posterior of a stored fit, one per posterior job
//! (`crate::posterior`, `docs/posterior.md`). Written by the queue when a posterior job
//! succeeds, inside its transaction (a trigger raises the participant's version, as for
//! fits); read by the API.

use crate::posterior::Posterior;
use sqlx::{AnyConnection, AnyPool};

/// Store the posterior `result` (JSON) that job `job_id` computed for fit `fit_id`;
/// a re-run of the job after a crash keeps the first.
pub async fn insert(
    tx: &mut AnyConnection,
    job_id: i64,
    fit_id: i64,
    result: &str,
) -> sqlx::Result<()> {
    sqlx::query(
        "INSERT INTO posteriors (job_id, fit_id, result) VALUES ($1, $2, $3)
         ON CONFLICT (job_id) DO NOTHING",
    )
    .bind(job_id)
    .bind(fit_id)
    .bind(result)
    .execute(tx)
    .await?;
    Ok(())
}

/// A stored posterior (`posteriors.result`).
fn posterior(text: &str) -> sqlx::Result<Posterior> {
    super::decode("posteriors.result", text)
}

/// (fit id, result JSON) rows decoded.
fn decoded(rows: Vec<(i64, String)>) -> sqlx::Result<Vec<(i64, Posterior)>> {
    rows.into_iter()
        .map(|(fit_id, text)| Ok((fit_id, posterior(&text)?)))
        .collect()
}

/// The newest posterior of each fit of participant `participant_id`, by fit id.
pub async fn latest_of_participant(
    pool: &AnyPool,
    participant_id: i64,
) -> sqlx::Result<Vec<(i64, Posterior)>> {
    let rows = sqlx::query_as(
        "SELECT p.fit_id, p.result FROM posteriors p
         JOIN fits f ON f.id = p.fit_id
         JOIN measurements m ON m.id = f.measurement_id
         WHERE m.participant_id = $1
           AND p.id = (SELECT MAX(q.id) FROM posteriors q WHERE q.fit_id = p.fit_id)",
    )
    .bind(participant_id)
    .fetch_all(pool)
    .await?;
    decoded(rows)
}

/// The newest posterior of a fit.
pub async fn latest(
    pool: &AnyPool,
    fit_id: i64,
) -> sqlx::Result<Option<super::FitResult<Posterior>>> {
    super::latest_fit_result(pool, "posteriors", "posteriors.result", fit_id).await
}

/// The newest posterior of each fit of the participants of `cohort`, by fit id.
pub async fn latest_of_cohort(pool: &AnyPool, cohort: &str) -> sqlx::Result<Vec<(i64, Posterior)>> {
    let rows = sqlx::query_as(
        "SELECT p.fit_id, p.result FROM posteriors p
         JOIN fits f ON f.id = p.fit_id
         JOIN measurements m ON m.id = f.measurement_id
         JOIN participants r ON r.id = m.participant_id
         WHERE r.cohort = $1
           AND p.id = (SELECT MAX(q.id) FROM posteriors q WHERE q.fit_id = p.fit_id)",
    )
    .bind(cohort)
    .fetch_all(pool)
    .await?;
    decoded(rows)
}
