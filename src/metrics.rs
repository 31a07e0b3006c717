//! Prometheus metrics of one process, rendered by the `prometheus-client` crate (the
//! Prometheus project's Rust client) in the OpenMetrics text format at `/metrics`.
//!
//! - `hemotwin_http_request_duration_seconds{method, route, status}`: request latency
//!   histogram per route template (`/v1/participants/{id}`, `unmatched` for no route)
//!   and status class (`2xx` …).
//! - `hemotwin_job_queue_wait_seconds{kind, model}`: from upload to the start of a
//!   job's run; `hemotwin_job_run_seconds{kind, model, outcome}`: the run itself.
//! - `hemotwin_jobs_total{outcome}`, `hemotwin_fits_total` (`rate()` gives fits per
//!   second), `hemotwin_job_lease_renewals_total`, `hemotwin_job_lease_expiries_total`,
//!   and the gauge `hemotwin_queue_depth` (read from the database at each scrape).
//! - `hemotwin_webhook_attempts_total{outcome}` (`delivered`, `retrying`, `failed`: the
//!   last attempt of a delivery whose 24 h window is over),
//!   `hemotwin_webhook_attempt_duration_seconds`, and the gauge
//!   `hemotwin_webhook_deliveries_pending` (read from the database at each scrape).

use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::{Histogram, exponential_buckets};
use prometheus_client::registry::Registry;

/// Labels of a request.
#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct RequestLabels {
    /// HTTP method.
    pub method: String,
    /// Route template, or `unmatched`.
    pub route: String,
    /// Status class, e.g. `2xx`.
    pub status: String,
}

/// Labels of a job's queue wait.
#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct JobLabels {
    /// `fit` or `profile`.
    pub kind: String,
    /// `open` or `closed`.
    pub model: String,
}

/// Labels of a job's run.
#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct JobRunLabels {
    /// `fit` or `profile`.
    pub kind: String,
    /// `open` or `closed`.
    pub model: String,
    /// `succeeded`, `failed` or `stopped` (cancelled or handed back at shutdown).
    pub outcome: String,
}

/// Labels of a finished job or a webhook attempt.
#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct OutcomeLabels {
    /// A job: `succeeded` or `failed`; an attempt: `delivered`, `retrying` or `failed`.
    pub outcome: String,
}

/// Every metric of the process, registered once.
pub struct Metrics {
    registry: Registry,
    /// Request latency, s.
    pub requests: Family<RequestLabels, Histogram>,
    /// Time from upload to the start of a job's run, s.
    pub queue_wait: Family<JobLabels, Histogram>,
    /// Run time of a job, s.
    pub job_run: Family<JobRunLabels, Histogram>,
    /// Finished jobs.
    pub jobs: Family<OutcomeLabels, Counter>,
    /// Single multi-start fits completed.
    pub fits: Counter,
    /// Leases on running jobs renewed by this process's worker.
    pub lease_renewals: Counter,
    /// Running jobs sent back to the queue because their lease expired.
    pub lease_expiries: Counter,
    /// Jobs waiting to run (set at each scrape).
    pub queue_depth: Gauge,
    /// Webhook delivery attempts by this process, by outcome.
    pub webhook_attempts: Family<OutcomeLabels, Counter>,
    /// Time of one webhook attempt, from connecting to the end of the answer, s.
    pub webhook_attempt_duration: Histogram,
    /// Webhook deliveries not yet delivered or failed (set at each scrape).
    pub webhook_pending: Gauge,
}

/// Request latency buckets: 0.25 ms to ~8 s, doubling.
fn latency_histogram() -> Histogram {
    Histogram::new(exponential_buckets(0.000_25, 2.0, 16))
}

/// Job time buckets: 10 ms to ~1.4 h, doubling.
fn job_histogram() -> Histogram {
    Histogram::new(exponential_buckets(0.01, 2.0, 20))
}

impl Default for Metrics {
    fn default() -> Self {
        let mut registry = Registry::default();
        let requests = Family::<RequestLabels, Histogram>::new_with_constructor(
            latency_histogram as fn() -> Histogram,
        );
        let queue_wait = Family::<JobLabels, Histogram>::new_with_constructor(
            job_histogram as fn() -> Histogram,
        );
        let job_run = Family::<JobRunLabels, Histogram>::new_with_constructor(
            job_histogram as fn() -> Histogram,
        );
        let jobs = Family::<OutcomeLabels, Counter>::default();
        let (fits, lease_renewals, lease_expiries) =
            (Counter::default(), Counter::default(), Counter::default());
        let queue_depth = Gauge::default();
        let webhook_attempts = Family::<OutcomeLabels, Counter>::default();
        let webhook_attempt_duration = latency_histogram();
        let webhook_pending = Gauge::default();
        registry.register(
            "hemotwin_http_request_duration_seconds",
            "Request latency by route template and status class",
            requests.clone(),
        );
        registry.register(
            "hemotwin_job_queue_wait_seconds",
            "Time from upload to the start of a job's run",
            queue_wait.clone(),
        );
        registry.register(
            "hemotwin_job_run_seconds",
            "Run time of a job by outcome",
            job_run.clone(),
        );
        registry.register("hemotwin_jobs", "Finished jobs by outcome", jobs.clone());
        registry.register(
            "hemotwin_fits",
            "Single multi-start fits completed (rate() gives fits per second)",
            fits.clone(),
        );
        registry.register(
            "hemotwin_job_lease_renewals",
            "Leases on running jobs renewed by this process's worker",
            lease_renewals.clone(),
        );
        registry.register(
            "hemotwin_job_lease_expiries",
            "Running jobs this process's worker sent back to the queue because their lease expired",
            lease_expiries.clone(),
        );
        registry.register(
            "hemotwin_queue_depth",
            "Jobs waiting to run",
            queue_depth.clone(),
        );
        registry.register(
            "hemotwin_webhook_attempts",
            "Webhook delivery attempts by outcome (failed: the last of a delivery whose window is over)",
            webhook_attempts.clone(),
        );
        registry.register(
            "hemotwin_webhook_attempt_duration_seconds",
            "Time of one webhook delivery attempt",
            webhook_attempt_duration.clone(),
        );
        registry.register(
            "hemotwin_webhook_deliveries_pending",
            "Webhook deliveries neither delivered nor failed",
            webhook_pending.clone(),
        );
        Metrics {
            registry,
            requests,
            queue_wait,
            job_run,
            jobs,
            fits,
            lease_renewals,
            lease_expiries,
            queue_depth,
            webhook_attempts,
            webhook_attempt_duration,
            webhook_pending,
        }
    }
}

impl Metrics {
    /// Count one request.
    ///
    /// Methods outside HTTP's usual ones count as `other`, so that no client can grow
    /// the label set.
    pub fn request(&self, method: &str, route: &str, status: u16, seconds: f64) {
        let method = match method {
            "GET" | "HEAD" | "POST" | "PUT" | "PATCH" | "DELETE" | "OPTIONS" => method,
            _ => "other",
        };
        let labels = RequestLabels {
            method: method.to_string(),
            route: route.to_string(),
            status: format!("{}xx", (status / 100).clamp(1, 5)),
        };
        self.requests.get_or_create(&labels).observe(seconds);
    }

    /// Count a job that finished with `outcome` after running `seconds`.
    pub fn job_finished(&self, kind: &str, model: &str, outcome: &str, seconds: f64) {
        let labels = JobRunLabels {
            kind: kind.to_string(),
            model: model.to_string(),
            outcome: outcome.to_string(),
        };
        self.job_run.get_or_create(&labels).observe(seconds);
        if outcome != "stopped" {
            self.jobs_ended(outcome, 1);
        }
    }

    /// Count `n` jobs that ended with `outcome` (`succeeded` or `failed`).
    pub fn jobs_ended(&self, outcome: &str, n: u64) {
        let labels = OutcomeLabels {
            outcome: outcome.to_string(),
        };
        self.jobs.get_or_create(&labels).inc_by(n);
    }

    /// Count the start of a job that waited `seconds` in the queue.
    pub fn job_started(&self, kind: &str, model: &str, seconds: f64) {
        let labels = JobLabels {
            kind: kind.to_string(),
            model: model.to_string(),
        };
        self.queue_wait.get_or_create(&labels).observe(seconds);
    }

    /// Count one webhook attempt that took `seconds` and ended in `outcome`.
    pub fn webhook_attempt(&self, outcome: &str, seconds: f64) {
        let labels = OutcomeLabels {
            outcome: outcome.to_string(),
        };
        self.webhook_attempts.get_or_create(&labels).inc();
        self.webhook_attempt_duration.observe(seconds);
    }

    /// The OpenMetrics text of every metric.
    pub fn render(&self) -> String {
        let mut out = String::new();
        prometheus_client::encoding::text::encode(&mut out, &self.registry)
            .expect("writing to a String cannot fail");
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn renders_histograms_per_route_and_counters_in_openmetrics_text() {
        let m = Metrics::default();
        m.request("GET", "/v1/jobs/{id}", 200, 0.003);
        m.request("GET", "/v1/jobs/{id}", 404, 0.001);
        m.request("BREW", "unmatched", 405, 0.001);
        m.job_started("fit", "closed", 0.5);
        m.job_finished("fit", "closed", "succeeded", 0.2);
        m.job_finished("fit", "open", "stopped", 0.1);
        m.fits.inc_by(50);
        m.queue_depth.set(7);
        m.webhook_attempt("retrying", 0.03);
        m.webhook_attempt("delivered", 0.002);
        m.webhook_attempt("delivered", 0.001);
        m.webhook_pending.set(2);
        let text = m.render();
        for line in [
            "hemotwin_http_request_duration_seconds_count{method=\"GET\",route=\"/v1/jobs/{id}\",status=\"2xx\"} 1",
            "hemotwin_http_request_duration_seconds_bucket{le=\"0.004\",method=\"GET\",route=\"/v1/jobs/{id}\",status=\"2xx\"} 1",
            "hemotwin_http_request_duration_seconds_bucket{le=\"0.002\",method=\"GET\",route=\"/v1/jobs/{id}\",status=\"2xx\"} 0",
            "hemotwin_job_queue_wait_seconds_count{kind=\"fit\",model=\"closed\"} 1",
            "hemotwin_jobs_total{outcome=\"succeeded\"} 1",
            "hemotwin_http_request_duration_seconds_count{method=\"other\",route=\"unmatched\",status=\"4xx\"} 1",
            "hemotwin_fits_total 50",
            "hemotwin_queue_depth 7",
            "hemotwin_webhook_attempts_total{outcome=\"delivered\"} 2",
            "hemotwin_webhook_attempts_total{outcome=\"retrying\"} 1",
            "hemotwin_webhook_attempt_duration_seconds_count 3",
            "hemotwin_webhook_deliveries_pending 2",
            "# EOF",
        ] {
            assert!(
                text.lines().any(|l| l == line),
                "missing `{line}` in\n{text}"
            );
        }
        assert!(!text.contains("outcome=\"stopped\"} 1\nhemotwin_jobs_total"));
        assert!(!text.contains("hemotwin_jobs_total{outcome=\"stopped\"}"));
    }
}
