//! Cohort statistics over the stored fits of the participants with one `cohort` tag:
//! `GET /v1/cohorts/{tag}/variability`, `…/changes`, `…/regression` and `…/paired`.
//! The data come from [`store::cohorts`], the answers from
//! [`crate::analysis::cohort_views`], as for `hemotwin cohort`.

use super::extract::QueryParams;
use super::{ApiError, AppState, FieldError};
use crate::analysis::cohort_views::{
    CohortProblem, CohortRequest, PairedRequest, RegressionRequest, Selection,
};
use crate::store;
use axum::extract::{Path, State};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::{Json, Router};

pub fn router() -> Router<AppState> {
    Router::new()
        .route("/v1/cohorts/{tag}/variability", get(show_variability))
        .route("/v1/cohorts/{tag}/changes", get(show_changes))
        .route("/v1/cohorts/{tag}/regression", get(show_regression))
        .route("/v1/cohorts/{tag}/paired", get(show_paired))
}

impl From<CohortProblem> for ApiError {
    fn from(problem: CohortProblem) -> Self {
        match problem {
            CohortProblem::NotFound(what) => ApiError::NotFound(what),
            CohortProblem::Field { field, message } => {
                ApiError::Validation(vec![FieldError::new(field, message)])
            }
            CohortProblem::Unreadable(e) => ApiError::Internal(anyhow::anyhow!(e)),
        }
    }
}

/// The answer to `request` on cohort `tag`.
async fn answer(state: &AppState, tag: &str, request: CohortRequest) -> Result<Response, ApiError> {
    let data = store::cohorts::load(&state.pool, tag, &request).await?;
    let answer = crate::analysis::cohort_views::answer(tag, &request, data)?;
    Ok(Json(answer).into_response())
}

/// Single-visit, multiple-visit and population IQR/median of every parameter.
async fn show_variability(
    State(state): State<AppState>,
    Path(tag): Path<String>,
    QueryParams(q): QueryParams<Selection>,
) -> Result<Response, ApiError> {
    answer(&state, &tag, CohortRequest::Variability(q)).await
}

/// Pearson correlation of the model's and the conventional estimates' changes between
/// consecutive visits, pooled and per visit pair, and how many of the changes are
/// resolvable increases or decreases.
async fn show_changes(
    State(state): State<AppState>,
    Path(tag): Path<String>,
    QueryParams(q): QueryParams<Selection>,
) -> Result<Response, ApiError> {
    answer(&state, &tag, CohortRequest::Changes(q)).await
}

/// Regression to the mean and covariate models (paper 3).
async fn show_regression(
    State(state): State<AppState>,
    Path(tag): Path<String>,
    QueryParams(q): QueryParams<RegressionRequest>,
) -> Result<Response, ApiError> {
    answer(&state, &tag, CohortRequest::Regression(q)).await
}

/// A paired t-test of one parameter's estimates.
async fn show_paired(
    State(state): State<AppState>,
    Path(tag): Path<String>,
    QueryParams(q): QueryParams<PairedRequest>,
) -> Result<Response, ApiError> {
    answer(&state, &tag, CohortRequest::Paired(q)).await
}
