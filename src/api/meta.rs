//! Unauthenticated endpoints: health, readiness, Prometheus metrics and the API
//! description.

use super::AppState;
use axum::Router;
use axum::extract::State;
use axum::http::{StatusCode, header};
use axum::response::IntoResponse;
use axum::routing::get;

pub fn router() -> Router<AppState> {
    Router::new()
        .route("/healthz", get(healthz))
        .route("/readyz", get(readyz))
        .route("/metrics", get(metrics))
        .route("/openapi.yaml", get(openapi))
}

/// The API description, compiled into the binary.
pub const OPENAPI: &str = include_str!("../../openapi.yaml");

async fn healthz() -> &'static str {
    "ok\n"
}

/// How long `/readyz` waits for the database before it answers 503.
const READY_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(2);

/// Ready when the database answers within [`READY_TIMEOUT`] (a PostgreSQL server that
/// is down or unreachable would otherwise hold the probe for the pool's acquire
/// timeout).
async fn readyz(State(state): State<AppState>) -> impl IntoResponse {
    let probe = sqlx::query_scalar::<_, i64>("SELECT 1").fetch_one(&state.pool);
    match tokio::time::timeout(READY_TIMEOUT, probe).await {
        Ok(Ok(_)) => (StatusCode::OK, "ready\n"),
        Ok(Err(_)) | Err(_) => (StatusCode::SERVICE_UNAVAILABLE, "database unavailable\n"),
    }
}

async fn openapi() -> impl IntoResponse {
    ([(header::CONTENT_TYPE, "application/yaml")], OPENAPI)
}

/// The process's metrics ([`crate::metrics`]) with the queue depth read now.
async fn metrics(State(state): State<AppState>) -> impl IntoResponse {
    render_metrics(&state.pool, &state.metrics).await
}

/// `/metrics`' answer: `metrics` in OpenMetrics text, with the queue depth and the
/// pending webhook deliveries read from `pool` now (left at their last values if the
/// database does not answer). Served by API
/// replicas and by `hemotwin worker --metrics-addr`.
pub async fn render_metrics(
    pool: &sqlx::AnyPool,
    metrics: &crate::metrics::Metrics,
) -> impl IntoResponse + use<> {
    if let Ok(queued) = crate::jobs::queue::queued(pool).await {
        metrics.queue_depth.set(queued);
    }
    if let Ok(pending) = crate::store::webhooks::pending(pool).await {
        metrics.webhook_pending.set(pending);
    }
    (
        [(
            header::CONTENT_TYPE,
            "application/openmetrics-text; version=1.0.0; charset=utf-8",
        )],
        metrics.render(),
    )
}
