//! The service's one error type, rendered as `application/problem+json` (RFC 9457).

use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Serialize;

/// One invalid field of a request.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FieldError {
    /// JSON path of the field, e.g. `pressure.samples[3]`.
    pub field: String,
    /// What is wrong and how to fix it.
    pub message: String,
}

impl FieldError {
    /// A field error.
    pub fn new(field: impl Into<String>, message: impl Into<String>) -> Self {
        FieldError {
            field: field.into(),
            message: message.into(),
        }
    }
}

impl From<Vec<crate::upload::FieldProblem>> for ApiError {
    /// An upload's problems, as the 422 that lists them.
    fn from(problems: Vec<crate::upload::FieldProblem>) -> Self {
        ApiError::Validation(
            problems
                .into_iter()
                .map(|p| FieldError::new(p.field, p.message))
                .collect(),
        )
    }
}

/// Everything a handler can fail with.
#[derive(Debug)]
pub enum ApiError {
    /// The body is not JSON, or not of the expected shape.
    BadRequest(String),
    /// Fields with invalid values (422).
    Validation(Vec<FieldError>),
    /// No such resource.
    NotFound(&'static str),
    /// No or unknown API key.
    Unauthorized,
    /// The key's role does not allow this.
    Forbidden,
    /// A unique value is taken.
    Conflict(String),
    /// The body exceeds the configured limit.
    PayloadTooLarge(usize),
    /// The job queue is full.
    QueueFull,
    /// The key sent writes faster than its rate limit; retry after this many seconds.
    TooManyRequests(u64),
    /// Anything else; logged, never shown.
    Internal(anyhow::Error),
}

impl From<sqlx::Error> for ApiError {
    fn from(e: sqlx::Error) -> Self {
        ApiError::Internal(e.into())
    }
}

impl From<anyhow::Error> for ApiError {
    fn from(e: anyhow::Error) -> Self {
        ApiError::Internal(e)
    }
}

#[derive(Serialize)]
struct Problem<'a> {
    r#type: &'a str,
    title: &'a str,
    status: u16,
    detail: String,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    errors: Vec<FieldError>,
}

impl ApiError {
    /// The status, title, detail and field errors of this error's problem document;
    /// an internal error is logged here and its detail kept out of the response.
    fn problem(self) -> (StatusCode, &'static str, String, Vec<FieldError>) {
        match self {
            ApiError::BadRequest(d) => (StatusCode::BAD_REQUEST, "Malformed request", d, vec![]),
            ApiError::Validation(errors) => (
                StatusCode::UNPROCESSABLE_ENTITY,
                "Invalid request",
                format!("{} field(s) are invalid; nothing was stored", errors.len()),
                errors,
            ),
            ApiError::NotFound(what) => (
                StatusCode::NOT_FOUND,
                "Not found",
                format!("no such {what}"),
                vec![],
            ),
            ApiError::Unauthorized => (
                StatusCode::UNAUTHORIZED,
                "Unauthorized",
                "send a valid API key as `Authorization: Bearer <key>`".into(),
                vec![],
            ),
            ApiError::Forbidden => (
                StatusCode::FORBIDDEN,
                "Forbidden",
                "this API key's role does not allow this request".into(),
                vec![],
            ),
            ApiError::Conflict(d) => (StatusCode::CONFLICT, "Conflict", d, vec![]),
            ApiError::PayloadTooLarge(limit) => (
                StatusCode::PAYLOAD_TOO_LARGE,
                "Payload too large",
                format!("the body exceeds the limit of {limit} bytes"),
                vec![],
            ),
            ApiError::QueueFull => (
                StatusCode::SERVICE_UNAVAILABLE,
                "Queue full",
                "the fit queue is full; nothing was stored; retry later".into(),
                vec![],
            ),
            ApiError::TooManyRequests(after) => (
                StatusCode::TOO_MANY_REQUESTS,
                "Too many requests",
                format!(
                    "this API key sent writes faster than its limit; nothing was stored; retry after {after} s"
                ),
                vec![],
            ),
            ApiError::Internal(e) => {
                tracing::error!(error = %format!("{e:#}"), "internal error");
                (
                    StatusCode::INTERNAL_SERVER_ERROR,
                    "Internal error",
                    "the server failed; the error was logged".into(),
                    vec![],
                )
            }
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let retry_after = match &self {
            ApiError::TooManyRequests(after) => Some(*after),
            _ => None,
        };
        let (status, title, detail, errors) = self.problem();
        let body = Problem {
            r#type: "about:blank",
            title,
            status: status.as_u16(),
            detail,
            errors,
        };
        let mut response =
            (status, serde_json::to_string(&body).unwrap_or_default()).into_response();
        let headers = response.headers_mut();
        headers.insert(
            header::CONTENT_TYPE,
            HeaderValue::from_static("application/problem+json"),
        );
        if status == StatusCode::SERVICE_UNAVAILABLE {
            headers.insert(header::RETRY_AFTER, HeaderValue::from_static("30"));
        }
        if let Some(after) = retry_after {
            headers.insert(header::RETRY_AFTER, HeaderValue::from(after));
        }
        if status == StatusCode::UNAUTHORIZED {
            headers.insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
        }
        response
    }
}
