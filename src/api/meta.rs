//! Unauthenticated endpoints: health, readiness, Prometheus metrics and the API
//! description.

use super::AppState;
use axum::Router;
use axum::extract::State;
use axum::http::{StatusCode, header};
use axum::response::IntoResponse;
use axum::routing::get;
use std::fmt::Write;
use std::sync::atomic::Ordering;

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

/// Ready when the database answers.
async fn readyz(State(state): State<AppState>) -> impl IntoResponse {
    match sqlx::query_scalar::<_, i64>("SELECT 1")
        .fetch_one(&state.pool)
        .await
    {
        Ok(_) => (StatusCode::OK, "ready\n"),
        Err(_) => (StatusCode::SERVICE_UNAVAILABLE, "database unavailable\n"),
    }
}

async fn openapi() -> impl IntoResponse {
    ([(header::CONTENT_TYPE, "application/yaml")], OPENAPI)
}

async fn metrics(State(state): State<AppState>) -> impl IntoResponse {
    let mut out = String::new();
    let r = &state.request_metrics;
    let _ = writeln!(
        out,
        "# HELP hemotwin_http_responses_total HTTP responses by status class."
    );
    let _ = writeln!(out, "# TYPE hemotwin_http_responses_total counter");
    for (i, c) in r.by_class.iter().enumerate() {
        let _ = writeln!(
            out,
            "hemotwin_http_responses_total{{class=\"{}xx\"}} {}",
            i + 1,
            c.load(Ordering::Relaxed)
        );
    }
    let queued = crate::store::jobs::queued(&state.pool).await.unwrap_or(-1);
    let _ = writeln!(out, "# HELP hemotwin_queue_depth Jobs waiting to run.");
    let _ = writeln!(out, "# TYPE hemotwin_queue_depth gauge");
    let _ = writeln!(out, "hemotwin_queue_depth {queued}");
    let w = &state.worker_metrics;
    let _ = writeln!(out, "# HELP hemotwin_jobs_total Finished jobs by outcome.");
    let _ = writeln!(out, "# TYPE hemotwin_jobs_total counter");
    let _ = writeln!(
        out,
        "hemotwin_jobs_total{{outcome=\"succeeded\"}} {}",
        w.jobs_succeeded.load(Ordering::Relaxed)
    );
    let _ = writeln!(
        out,
        "hemotwin_jobs_total{{outcome=\"failed\"}} {}",
        w.jobs_failed.load(Ordering::Relaxed)
    );
    let _ = writeln!(
        out,
        "# HELP hemotwin_job_duration_seconds_sum Total run time of succeeded jobs."
    );
    let _ = writeln!(out, "# TYPE hemotwin_job_duration_seconds_sum counter");
    let _ = writeln!(
        out,
        "hemotwin_job_duration_seconds_sum {}",
        w.job_millis.load(Ordering::Relaxed) as f64 / 1000.0
    );
    let _ = writeln!(
        out,
        "# HELP hemotwin_fits_total Single multi-start fits completed (rate() gives fits per second)."
    );
    let _ = writeln!(out, "# TYPE hemotwin_fits_total counter");
    let _ = writeln!(
        out,
        "hemotwin_fits_total {}",
        w.fits_completed.load(Ordering::Relaxed)
    );
    ([(header::CONTENT_TYPE, "text/plain; version=0.0.4")], out)
}
