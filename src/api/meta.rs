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

/// One metric in the Prometheus text format: HELP, TYPE and its samples
/// (label set, value).
fn metric(out: &mut String, name: &str, kind: &str, help: &str, samples: &[(String, f64)]) {
    let _ = writeln!(out, "# HELP {name} {help}");
    let _ = writeln!(out, "# TYPE {name} {kind}");
    for (labels, value) in samples {
        let _ = writeln!(out, "{name}{labels} {value}");
    }
}

async fn metrics(State(state): State<AppState>) -> impl IntoResponse {
    let load = |c: &std::sync::atomic::AtomicU64| c.load(Ordering::Relaxed) as f64;
    let r = &state.request_metrics;
    let w = &state.worker_metrics;
    let queued = crate::store::jobs::queued(&state.pool).await.unwrap_or(-1);
    let mut out = String::new();
    let by_class: Vec<(String, f64)> = r
        .by_class
        .iter()
        .enumerate()
        .map(|(i, c)| (format!("{{class=\"{}xx\"}}", i + 1), load(c)))
        .collect();
    metric(
        &mut out,
        "hemotwin_http_responses_total",
        "counter",
        "HTTP responses by status class.",
        &by_class,
    );
    metric(
        &mut out,
        "hemotwin_queue_depth",
        "gauge",
        "Jobs waiting to run.",
        &[(String::new(), queued as f64)],
    );
    metric(
        &mut out,
        "hemotwin_jobs_total",
        "counter",
        "Finished jobs by outcome.",
        &[
            ("{outcome=\"succeeded\"}".into(), load(&w.jobs_succeeded)),
            ("{outcome=\"failed\"}".into(), load(&w.jobs_failed)),
        ],
    );
    metric(
        &mut out,
        "hemotwin_job_duration_seconds_sum",
        "counter",
        "Total run time of succeeded jobs.",
        &[(String::new(), load(&w.job_millis) / 1000.0)],
    );
    metric(
        &mut out,
        "hemotwin_fits_total",
        "counter",
        "Single multi-start fits completed (rate() gives fits per second).",
        &[(String::new(), load(&w.fits_completed))],
    );
    metric(
        &mut out,
        "hemotwin_job_lease_renewals_total",
        "counter",
        "Leases on running jobs renewed by this process's worker.",
        &[(String::new(), load(&w.lease_renewals))],
    );
    metric(
        &mut out,
        "hemotwin_job_lease_expiries_total",
        "counter",
        "Running jobs this process's worker sent back to the queue because their lease expired.",
        &[(String::new(), load(&w.lease_expiries))],
    );
    ([(header::CONTENT_TYPE, "text/plain; version=0.0.4")], out)
}
