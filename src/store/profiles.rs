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

/// A fit's stored profiles.
#[derive(Clone, Debug)]
pub struct StoredProfiles {
    /// The job that computed them.
    pub job_id: i64,
    /// The profiles.
    pub profiles: crate::fit::profile::Profiles,
    /// When they were stored, UTC.
    pub created_at: String,
}

/// The newest profiles of a fit.
pub async fn latest(pool: &AnyPool, fit_id: i64) -> sqlx::Result<Option<StoredProfiles>> {
    let row: Option<(i64, String, String)> = sqlx::query_as(
        "SELECT job_id, result, created_at FROM profiles WHERE fit_id = $1
         ORDER BY id DESC LIMIT 1",
    )
    .bind(fit_id)
    .fetch_optional(pool)
    .await?;
    row.map(|(job_id, result, created_at)| {
        Ok(StoredProfiles {
            job_id,
            profiles: super::decode("profiles.result", &result)?,
            created_at,
        })
    })
    .transpose()
}
