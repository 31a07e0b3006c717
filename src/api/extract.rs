//! Request extractors that answer in the service's own error format.

use super::AppState;
use super::error::{ApiError, FieldError};
use axum::body::Bytes;
use axum::extract::{FromRequest, Request};
use serde::Deserialize;
use serde::de::DeserializeOwned;

/// A JSON body: syntax errors are 400; a wrong shape, type or unknown field is 422
/// naming the field's path; an oversized body is 413.
pub struct Body<T>(pub T);

impl<T: DeserializeOwned + Send + 'static> FromRequest<AppState> for Body<T> {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &AppState) -> Result<Self, Self::Rejection> {
        let is_json = req
            .headers()
            .get(axum::http::header::CONTENT_TYPE)
            .and_then(|v| v.to_str().ok())
            .is_some_and(|v| v.starts_with("application/json"));
        if !is_json {
            return Err(ApiError::BadRequest(
                "send the body as `Content-Type: application/json`".into(),
            ));
        }
        let bytes = Bytes::from_request(req, state)
            .await
            .map_err(|_| ApiError::PayloadTooLarge(state.config.body_limit))?;
        if bytes.len() < OFF_RUNTIME_BYTES {
            return parse(&bytes).map(Body);
        }
        let parsed = tokio::task::spawn_blocking(move || parse(&bytes))
            .await
            .map_err(|e| ApiError::Internal(e.into()))?;
        parsed.map(Body)
    }
}

/// Bodies from this size on (a raw recording is megabytes) are parsed on tokio's
/// blocking pool, so the async threads keep answering health checks and polls meanwhile;
/// smaller ones are parsed in place, where a thread hop would cost more than the parse.
const OFF_RUNTIME_BYTES: usize = 64 * 1024;

/// Parse a JSON body into the service's error format (see [`Body`]).
fn parse<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, ApiError> {
    let de = &mut serde_json::Deserializer::from_slice(bytes);
    serde_path_to_error::deserialize(de).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner();
        let out_of_range = inner.to_string().starts_with("number out of range");
        if (inner.is_syntax() || inner.is_eof()) && !out_of_range {
            ApiError::BadRequest(format!("the body is not valid JSON: {inner}"))
        } else {
            let message = strip_position(&inner.to_string());
            let mut field = if path == "." { String::new() } else { path };
            if let Some(name) = unknown_field(&message)
                && !field.ends_with(name)
            {
                field = if field.is_empty() {
                    name.to_string()
                } else {
                    format!("{field}.{name}")
                };
            }
            if out_of_range {
                return ApiError::Validation(vec![FieldError::new(
                    field,
                    "must be a finite number",
                )]);
            }
            ApiError::Validation(vec![FieldError::new(field, message)])
        }
    })
}

/// serde_json appends " at line L column C"; the path says where already.
fn strip_position(message: &str) -> String {
    match message.rfind(" at line ") {
        Some(i) => message[..i].to_string(),
        None => message.to_string(),
    }
}

/// The name in serde's "unknown field `name`, expected …".
fn unknown_field(message: &str) -> Option<&str> {
    let rest = message.strip_prefix("unknown field `")?;
    rest.split('`').next()
}

/// Query parameters: unknown or malformed parameters are 422 naming them.
pub struct QueryParams<T>(pub T);

impl<T: DeserializeOwned, S: Send + Sync> axum::extract::FromRequestParts<S> for QueryParams<T> {
    type Rejection = ApiError;

    async fn from_request_parts(
        parts: &mut axum::http::request::Parts,
        _: &S,
    ) -> Result<Self, Self::Rejection> {
        axum::extract::Query::<T>::try_from_uri(&parts.uri)
            .map(|q| QueryParams(q.0))
            .map_err(|e| {
                let message = e.body_text();
                let message = message.trim_start_matches("Failed to deserialize query string: ");
                // "name: what is wrong" names its parameter; "unknown field `name`, …" too.
                let (field, message) = match message.split_once(": ") {
                    Some((name, rest)) if is_parameter_name(name) => (name, rest),
                    _ => (unknown_field(message).unwrap_or("query"), message),
                };
                ApiError::Validation(vec![FieldError::new(field, message.to_string())])
            })
    }
}

/// A query parameter's name as serde reports it: lowercase letters and `_`.
fn is_parameter_name(s: &str) -> bool {
    !s.is_empty() && s.bytes().all(|c| c.is_ascii_lowercase() || c == b'_')
}

/// A numeric id in the path; anything else is a 404.
pub struct Id(pub i64);

impl<S: Send + Sync> axum::extract::FromRequestParts<S> for Id {
    type Rejection = ApiError;

    async fn from_request_parts(
        parts: &mut axum::http::request::Parts,
        state: &S,
    ) -> Result<Self, Self::Rejection> {
        let axum::extract::Path(raw) =
            axum::extract::Path::<String>::from_request_parts(parts, state)
                .await
                .map_err(|_| ApiError::NotFound("resource"))?;
        raw.parse()
            .map(Id)
            .map_err(|_| ApiError::NotFound("resource"))
    }
}

/// An integer field that also takes a JSON number with no fractional part (`2007.0`):
/// JSON Schema, and so openapi.yaml, calls that an integer too.
pub fn whole_number<'de, D, T>(d: D) -> Result<T, D::Error>
where
    D: serde::Deserializer<'de>,
    T: TryFrom<i64>,
{
    use serde::de::Error;
    let n = serde_json::Number::deserialize(d)?;
    let value = match (n.as_i64(), n.as_f64()) {
        (Some(i), _) => i,
        (None, Some(f)) if f.fract() == 0.0 && f.abs() < 9.0e15 => f as i64,
        _ => return Err(D::Error::custom(format!("expected an integer, got {n}"))),
    };
    T::try_from(value).map_err(|_| D::Error::custom(format!("{value} is out of range")))
}

/// An optional field that may be left out but not sent as `null`.
pub fn not_null<'de, D, T>(d: D) -> Result<Option<T>, D::Error>
where
    D: serde::Deserializer<'de>,
    T: serde::Deserialize<'de>,
{
    T::deserialize(d).map(Some)
}

/// [`whole_number`] for an optional field that may be left out but not sent as `null`.
pub fn optional_whole_number<'de, D, T>(d: D) -> Result<Option<T>, D::Error>
where
    D: serde::Deserializer<'de>,
    T: TryFrom<i64>,
{
    whole_number(d).map(Some)
}
