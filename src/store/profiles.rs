//! The `profiles` table: the profile likelihoods of a stored fit, one row per profile
//! job (`crate::fit::profile`). Written by the queue when a profile job succeeds, inside
//! its transaction; read by the API.

use sqlx::{AnyConnection, AnyPool};

/// Store the profiles `result` (JSON) that job `job_id` computed for fit `fit_id`; a
/// re-run of the job after a crash keeps the first.
pub async fn insert(
    tx: &mut AnyConnection,
    job_id: i64,
    fit_id: i64,
    result: &str,
) -> sqlx::Result<()> {
    sqlx::query(
        "INSERT INTO profiles (job_id, fit_id, result) VALUES ($1, $2, $3)
         ON CONFLICT (job_id) DO NOTHING",
    )
    .bind(job_id)
    .bind(fit_id)
    .bind(result)
    .execute(&mut *tx)
    .await?;
    Ok(())
}

/// The newest profiles of a fit.
pub async fn latest(
    pool: &AnyPool,
    fit_id: i64,
) -> sqlx::Result<Option<super::FitResult<crate::fit::profile::Profiles>>> {
    super::latest_fit_result(pool, "profiles", "profiles.result", fit_id).await
}
