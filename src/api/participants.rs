//! `/v1/participants`: create, list, get, update, delete.

use super::extract::{Body, Id, QueryParams, not_null, optional_whole_number, whole_number};
use super::{ApiError, AppState, FieldError, Page, Paged, with_etag};
use crate::store;
use crate::store::keys::{Credential, Scope};
use crate::store::participants::{NewParticipant, Participant, Sex};
use axum::Extension;
use axum::extract::State;
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::{Json, Router};
use serde::{Deserialize, Serialize};

pub fn router() -> Router<AppState> {
    Router::new()
        .route("/v1/participants", get(list).post(create))
        .route(
            "/v1/participants/{id}",
            get(show).patch(update).delete(remove),
        )
}

/// A participant as sent by a client.
#[derive(Debug, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
struct ParticipantInput {
    external_id: String,
    sex: String,
    #[serde(deserialize_with = "whole_number")]
    birth_year: i64,
    height_cm: f64,
    #[serde(default)]
    cohort: Option<String>,
}

/// Fields to change; absent ones stay.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ParticipantPatch {
    #[serde(default, deserialize_with = "not_null")]
    external_id: Option<String>,
    #[serde(default, deserialize_with = "not_null")]
    sex: Option<String>,
    #[serde(default, deserialize_with = "optional_whole_number")]
    birth_year: Option<i64>,
    #[serde(default, deserialize_with = "not_null")]
    height_cm: Option<f64>,
    /// Absent: unchanged; `null`: cleared.
    #[serde(default, deserialize_with = "present")]
    cohort: Option<Option<String>>,
}

/// Marks a field that was present (even as `null`) as `Some`.
fn present<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<Option<String>>, D::Error> {
    Option::<String>::deserialize(d).map(Some)
}

/// A participant's fields as sent, before they are checked.
struct Fields {
    external_id: String,
    sex: String,
    birth_year: i64,
    height_cm: f64,
    cohort: Option<String>,
}

/// `p` checked, every problem at once, as the participant to store.
fn validate(p: Fields) -> Result<NewParticipant, ApiError> {
    let mut errors = Vec::new();
    if p.external_id.trim().is_empty() || p.external_id.len() > 100 {
        errors.push(FieldError::new(
            "external_id",
            "must be 1 to 100 characters",
        ));
    }
    let sex = p.sex.parse::<store::participants::Sex>();
    if sex.is_err() {
        errors.push(FieldError::new(
            "sex",
            "must be `female`, `male` or `other`",
        ));
    }
    if !(1900..=2100).contains(&p.birth_year) {
        errors.push(FieldError::new(
            "birth_year",
            format!("{} is not a plausible year of birth", p.birth_year),
        ));
    }
    if !(p.height_cm.is_finite() && (50.0..=250.0).contains(&p.height_cm)) {
        errors.push(FieldError::new(
            "height_cm",
            format!("{} cm is outside 50–250 cm", p.height_cm),
        ));
    }
    if p.cohort.as_ref().is_some_and(|c| c.chars().count() > 100) {
        errors.push(FieldError::new("cohort", "must be at most 100 characters"));
    }
    match sex {
        Ok(sex) if errors.is_empty() => Ok(NewParticipant {
            external_id: p.external_id,
            sex,
            birth_year: p.birth_year,
            height_cm: p.height_cm,
            cohort: p.cohort,
        }),
        _ => Err(ApiError::Validation(errors)),
    }
}

/// A key scoped to cohorts places participants only in them: `cohort` (the new
/// participant's, or a change to one) must be one of the key's.
fn placed_within(scope: &Scope, cohort: Option<&str>) -> Result<(), ApiError> {
    match scope.cohorts() {
        Some(cohorts) if !scope.allows(cohort) => Err(ApiError::Validation(vec![FieldError::new(
            "cohort",
            format!(
                "this key is scoped to the cohorts {}: give one of them",
                cohorts.join(", ")
            ),
        )])),
        _ => Ok(()),
    }
}

/// A store error as the API answers it: a taken external id is a 409.
fn store_error(e: sqlx::Error, external_id: &str) -> ApiError {
    if store::is_unique_violation(&e) {
        ApiError::Conflict(format!(
            "a participant with external_id `{external_id}` exists"
        ))
    } else {
        e.into()
    }
}

async fn create(
    State(state): State<AppState>,
    headers: HeaderMap,
    Extension(credential): Extension<Credential>,
    Body(input): Body<ParticipantInput>,
) -> Result<Response, ApiError> {
    let key = Some(super::idempotency::KeyId(credential.key_id));
    let claim = super::idempotency::claim(&headers, key, "/v1/participants", &input)?;
    if let Some(claim) = &claim
        && let Some(resource) = super::idempotency::earlier(&state.pool, claim).await?
    {
        let id = super::idempotency::resource_id(&resource)?;
        let p = store::participants::get(&state.pool, id)
            .await?
            .filter(|p| credential.scope.allows(p.cohort.as_deref()))
            .ok_or(ApiError::NotFound("participant (it was deleted)"))?;
        return Ok(created(p, true));
    }
    placed_within(&credential.scope, input.cohort.as_deref())?;
    let new = validate(Fields {
        external_id: input.external_id,
        sex: input.sex,
        birth_year: input.birth_year,
        height_cm: input.height_cm,
        cohort: input.cohort,
    })?;
    let p = store::participants::insert(&state.pool, &new, claim.as_ref())
        .await
        .map_err(|e| store_error(e, &new.external_id))?;
    Ok(created(p, false))
}

/// A participant as the API shows them.
#[derive(Serialize)]
struct ParticipantView {
    id: i64,
    external_id: String,
    sex: Sex,
    birth_year: i64,
    height_cm: f64,
    cohort: Option<String>,
    created_at: String,
    updated_at: String,
}

impl From<Participant> for ParticipantView {
    fn from(p: Participant) -> Self {
        ParticipantView {
            id: p.id,
            external_id: p.external_id,
            sex: p.sex,
            birth_year: p.birth_year,
            height_cm: p.height_cm,
            cohort: p.cohort,
            created_at: p.created_at,
            updated_at: p.updated_at,
        }
    }
}

/// 201 with the participant; `replayed` marks the answer to a retried request.
fn created(p: Participant, replayed: bool) -> Response {
    let location = format!("/v1/participants/{}", p.id);
    let body = Json(ParticipantView::from(p));
    let mut response = (StatusCode::CREATED, [(header::LOCATION, location)], body).into_response();
    if replayed {
        super::idempotency::mark_replayed(&mut response);
    }
    response
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ListQuery {
    after: Option<i64>,
    limit: Option<i64>,
    updated_since: Option<String>,
    cohort: Option<String>,
}

async fn list(
    State(state): State<AppState>,
    Extension(credential): Extension<Credential>,
    QueryParams(q): QueryParams<ListQuery>,
) -> Result<Response, ApiError> {
    let page = Page {
        after: q.after,
        limit: q.limit,
        updated_since: q.updated_since,
    };
    let limit = page.limit()?;
    let items = store::participants::list(
        &state.pool,
        page.after()?,
        limit,
        page.updated_since()?,
        q.cohort.as_deref(),
        credential.scope.limiting_key(),
    )
    .await?;
    let items: Vec<ParticipantView> = items.into_iter().map(ParticipantView::from).collect();
    Ok(Json(Paged::new(items, limit, |p| p.id)).into_response())
}

async fn show(
    State(state): State<AppState>,
    headers: HeaderMap,
    Id(id): Id,
) -> Result<Response, ApiError> {
    let p = store::participants::get(&state.pool, id)
        .await?
        .ok_or(ApiError::NotFound("participant"))?;
    Ok(with_etag(&headers, &ParticipantView::from(p)))
}

async fn update(
    State(state): State<AppState>,
    Extension(credential): Extension<Credential>,
    Id(id): Id,
    Body(patch): Body<ParticipantPatch>,
) -> Result<Response, ApiError> {
    let current = store::participants::get(&state.pool, id)
        .await?
        .ok_or(ApiError::NotFound("participant"))?;
    if let Some(cohort) = &patch.cohort {
        placed_within(&credential.scope, cohort.as_deref())?;
    }
    let new = validate(Fields {
        external_id: patch.external_id.unwrap_or(current.external_id),
        sex: patch
            .sex
            .unwrap_or_else(|| current.sex.as_str().to_string()),
        birth_year: patch.birth_year.unwrap_or(current.birth_year),
        height_cm: patch.height_cm.unwrap_or(current.height_cm),
        cohort: patch.cohort.unwrap_or(current.cohort),
    })?;
    let p = store::participants::update(&state.pool, id, &new)
        .await
        .map_err(|e| store_error(e, &new.external_id))?
        .ok_or(ApiError::NotFound("participant"))?;
    Ok(Json(ParticipantView::from(p)).into_response())
}

async fn remove(State(state): State<AppState>, Id(id): Id) -> Result<StatusCode, ApiError> {
    if store::participants::delete(&state.pool, id).await? {
        Ok(StatusCode::NO_CONTENT)
    } else {
        Err(ApiError::NotFound("participant"))
    }
}
