//! Participants: the people whose visits are fitted and tracked.

use super::Dialect;
use serde::{Deserialize, Serialize};
use sqlx::{AnyPool, FromRow};

/// A participant's sex, as recorded.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Sex {
    /// Female.
    Female,
    /// Male.
    Male,
    /// Other, or not said.
    Other,
}

impl Sex {
    /// The lowercase name used in JSON and in the database.
    pub fn as_str(self) -> &'static str {
        match self {
            Sex::Female => "female",
            Sex::Male => "male",
            Sex::Other => "other",
        }
    }
}

impl std::str::FromStr for Sex {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "female" => Ok(Sex::Female),
            "male" => Ok(Sex::Male),
            "other" => Ok(Sex::Other),
            other => Err(format!(
                "unknown sex `{other}`: expected female, male or other"
            )),
        }
    }
}

crate::text_column!(Sex);

/// A stored participant.
#[derive(Clone, Debug, PartialEq, FromRow)]
pub struct Participant {
    /// hemotwin's id.
    pub id: i64,
    /// The caller's own identifier, unique.
    pub external_id: String,
    /// Sex, as recorded.
    pub sex: Sex,
    /// Year of birth.
    pub birth_year: i64,
    /// Height, cm (a visit may override it).
    pub height_cm: f64,
    /// Cohort or study tag.
    pub cohort: Option<String>,
    /// Creation time, UTC.
    pub created_at: String,
    /// Last change, UTC.
    pub updated_at: String,
}

/// Fields of a new participant (validated by the API).
#[derive(Clone, Debug)]
pub struct NewParticipant {
    /// External id.
    pub external_id: String,
    /// Sex, as recorded.
    pub sex: Sex,
    /// Year of birth.
    pub birth_year: i64,
    /// Height, cm.
    pub height_cm: f64,
    /// The cohort tag, if any.
    pub cohort: Option<String>,
}

/// Insert a participant; with an idempotency `claim`, record it in the same transaction.
pub async fn insert(
    pool: &AnyPool,
    p: &NewParticipant,
    claim: Option<&super::idempotency::Claim>,
) -> sqlx::Result<Participant> {
    let mut tx = pool.begin().await?;
    let row: Participant = sqlx::query_as(
        "INSERT INTO participants (external_id, sex, birth_year, height_cm, cohort)
         VALUES ($1, $2, $3, $4, $5) RETURNING *",
    )
    .bind(&p.external_id)
    .bind(p.sex)
    .bind(p.birth_year)
    .bind(p.height_cm)
    .bind(&p.cohort)
    .fetch_one(&mut *tx)
    .await?;
    if let Some(claim) = claim {
        super::idempotency::record(&mut tx, claim, &format!("/v1/participants/{}", row.id)).await?;
    }
    tx.commit().await?;
    Ok(row)
}

/// The version of a participant's data (raised by triggers on every change to it, its
/// measurements and their fits); `None` if there is no such participant.
pub async fn version(pool: &AnyPool, id: i64) -> sqlx::Result<Option<i64>> {
    sqlx::query_scalar("SELECT version FROM participants WHERE id = $1")
        .bind(id)
        .fetch_optional(pool)
        .await
}

/// The cohort of participant `id` (`Some(None)`: untagged); `None` if there is no such
/// participant.
pub async fn cohort_of(pool: &AnyPool, id: i64) -> sqlx::Result<Option<Option<String>>> {
    sqlx::query_scalar("SELECT cohort FROM participants WHERE id = $1")
        .bind(id)
        .fetch_optional(pool)
        .await
}

/// One participant.
pub async fn get(pool: &AnyPool, id: i64) -> sqlx::Result<Option<Participant>> {
    sqlx::query_as("SELECT * FROM participants WHERE id = $1")
        .bind(id)
        .fetch_optional(pool)
        .await
}

/// A page of participants in id order, after id `after`, optionally only those
/// changed at or after `updated_since`, in `cohort`, or in the cohorts of the scoped key
/// `within_key_cohorts`.
pub async fn list(
    pool: &AnyPool,
    after: i64,
    limit: i64,
    updated_since: Option<&str>,
    cohort: Option<&str>,
    within_key_cohorts: Option<i64>,
) -> sqlx::Result<Vec<Participant>> {
    sqlx::query_as(
        "SELECT * FROM participants
         WHERE id > $1 AND ($2 IS NULL OR updated_at >= $3) AND ($4 IS NULL OR cohort = $5)
         AND ($7 IS NULL OR cohort IN (SELECT cohort FROM api_key_cohorts WHERE key_id = $8))
         ORDER BY id LIMIT $6",
    )
    .bind(after)
    .bind(updated_since)
    .bind(updated_since)
    .bind(cohort)
    .bind(cohort)
    .bind(limit)
    .bind(within_key_cohorts)
    .bind(within_key_cohorts)
    .fetch_all(pool)
    .await
}

/// Replace the editable fields of participant `id`.
pub async fn update(
    pool: &AnyPool,
    id: i64,
    p: &NewParticipant,
) -> sqlx::Result<Option<Participant>> {
    sqlx::query_as(Dialect::of(pool).sql(
        "UPDATE participants SET external_id = $1, sex = $2, birth_year = $3, height_cm = $4,
         cohort = $5, updated_at = {now} WHERE id = $6 RETURNING *",
    ))
    .bind(&p.external_id)
    .bind(p.sex)
    .bind(p.birth_year)
    .bind(p.height_cm)
    .bind(&p.cohort)
    .bind(id)
    .fetch_optional(pool)
    .await
}

/// Delete participant `id` with all their visits, jobs and fits; whether it existed.
pub async fn delete(pool: &AnyPool, id: i64) -> sqlx::Result<bool> {
    let done = sqlx::query("DELETE FROM participants WHERE id = $1")
        .bind(id)
        .execute(pool)
        .await?;
    Ok(done.rows_affected() > 0)
}
