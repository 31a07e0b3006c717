//! The `analyses` table: the report of a sensitivity or SSRM job
//! (`crate::analysis::sensitivity`, `crate::analysis::ssrm`), one row per job. Written by
//! the queue when the job succeeds, inside its transaction; read by the API.

use sqlx::{AnyConnection, AnyPool};

/// Store the report `result` (JSON) of job `job_id`; a re-run of the job after a crash
/// keeps the first.
pub async fn insert(tx: &mut AnyConnection, job_id: i64, result: &str) -> sqlx::Result<()> {
    sqlx::query(
        "INSERT INTO analyses (job_id, result) VALUES ($1, $2)
         ON CONFLICT (job_id) DO NOTHING",
    )
    .bind(job_id)
    .bind(result)
    .execute(&mut *tx)
    .await?;
    Ok(())
}

/// The report of analysis job `job_id` once it succeeded, as `T`: the report type of
/// the job's kind, or `serde_json::Value` to pass it on as it is.
pub async fn report<T: serde::de::DeserializeOwned>(
    pool: &AnyPool,
    job_id: i64,
) -> sqlx::Result<Option<T>> {
    let text: Option<String> = sqlx::query_scalar("SELECT result FROM analyses WHERE job_id = $1")
        .bind(job_id)
        .fetch_optional(pool)
        .await?;
    text.map(|text| super::decode("analyses.result", &text))
        .transpose()
}
