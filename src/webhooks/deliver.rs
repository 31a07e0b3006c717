//! The delivery task: claim due deliveries from the outbox, post each signed to its
//! receiver, and record the attempt; a delivery that was not answered 2xx is tried
//! again after an exponentially growing, jittered delay until its retry window (24 h
//! by default) is over, then marked failed (docs/operations.md, "Webhooks").

use super::address::{GuardedResolver, is_public};
use crate::store::webhooks::{self as outbox, Attempt, Due, Outcome};
use reqwest::Url;
use sqlx::AnyPool;
use std::net::IpAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::watch;

/// How deliveries are made. Every field is a flag of `hemotwin serve`.
#[derive(Clone, Debug)]
pub struct DeliveryConfig {
    /// Receivers at private, loopback or link-local addresses are allowed.
    pub allow_private: bool,
    /// Longest wait for a receiver's whole answer.
    pub timeout: Duration,
    /// The delay before the first retry, s; each later one is five times longer, at
    /// most [`LONGEST_DELAY_S`], each scaled by a random factor in [0.75, 1.25).
    pub retry_base_s: f64,
    /// How long after its event (or its last manual retry) a delivery is tried, s.
    pub window_s: f64,
}

/// The longest delay between two attempts, s (4 h).
pub const LONGEST_DELAY_S: f64 = 4.0 * 3600.0;

/// The most of a receiver's answer read, bytes; the attempt stops reading there.
pub const RESPONSE_CAP: usize = 64 * 1024;

/// The most of a receiver's answer stored with the attempt, bytes.
const RESPONSE_KEPT: usize = 1024;

/// Deliveries claimed at once.
const BATCH: i64 = 16;

/// The pause between looks at the outbox when nothing was due.
const POLL: Duration = Duration::from_millis(250);

/// Redirects followed, each to the same scheme, host and port.
const REDIRECTS: usize = 3;

impl DeliveryConfig {
    /// The delay after failed attempt `attempt` (1 for the first), s, with its jitter
    /// factor `jitter` in [0, 1).
    pub fn delay_after(&self, attempt: i64, jitter: f64) -> f64 {
        let exponent = (attempt - 1).clamp(0, 30) as i32;
        let delay = (self.retry_base_s * 5f64.powi(exponent)).min(LONGEST_DELAY_S);
        delay * (0.75 + 0.5 * jitter)
    }
}

/// The task that delivers; cheap to clone.
#[derive(Clone)]
pub struct Deliverer {
    pool: AnyPool,
    client: reqwest::Client,
    config: Arc<DeliveryConfig>,
    /// Who holds a claimed delivery (`locked_by`).
    name: String,
    /// The process's metrics, which count the attempts.
    metrics: Arc<crate::metrics::Metrics>,
}

impl Deliverer {
    /// A deliverer on `pool`, named `name` in the deliveries it claims, counting its
    /// attempts in `metrics`.
    pub fn new(
        pool: AnyPool,
        config: DeliveryConfig,
        name: String,
        metrics: Arc<crate::metrics::Metrics>,
    ) -> anyhow::Result<Self> {
        let policy = reqwest::redirect::Policy::custom(|attempt| {
            let first = attempt.previous().first().cloned();
            let same_origin = first.as_ref().is_some_and(|first| {
                first.scheme() == attempt.url().scheme()
                    && first.host_str() == attempt.url().host_str()
                    && first.port_or_known_default() == attempt.url().port_or_known_default()
            });
            if attempt.previous().len() > REDIRECTS || !same_origin {
                attempt.stop()
            } else {
                attempt.follow()
            }
        });
        let client = reqwest::Client::builder()
            .timeout(config.timeout)
            .connect_timeout(config.timeout)
            .redirect(policy)
            .dns_resolver(GuardedResolver::shared(config.allow_private))
            .user_agent(concat!("hemotwin/", env!("CARGO_PKG_VERSION"), " webhooks"))
            .build()?;
        Ok(Deliverer {
            pool,
            client,
            config: Arc::new(config),
            name,
            metrics,
        })
    }

    /// A claimed delivery's lease: longer than any attempt can take.
    fn lease_s(&self) -> f64 {
        self.config.timeout.as_secs_f64() + 5.0
    }

    /// Deliver until `shutdown` turns true; attempts under way then are finished first.
    pub async fn run(self, mut shutdown: watch::Receiver<bool>) {
        loop {
            if *shutdown.borrow() {
                return;
            }
            match self.deliver_due().await {
                Ok(0) => {}
                Ok(_) => continue,
                Err(e) => tracing::warn!(error = %e, "cannot claim webhook deliveries"),
            }
            tokio::select! {
                _ = tokio::time::sleep(POLL) => {}
                _ = shutdown.changed() => {}
            }
        }
    }

    /// Claim what is due and attempt it, concurrently; returns how many were attempted.
    pub async fn deliver_due(&self) -> sqlx::Result<usize> {
        let due = outbox::claim(&self.pool, &self.name, self.lease_s(), BATCH).await?;
        let count = due.len();
        let mut attempts = tokio::task::JoinSet::new();
        for delivery in due {
            let me = self.clone();
            attempts.spawn(async move { me.attempt(delivery).await });
        }
        while let Some(done) = attempts.join_next().await {
            if let Err(e) = done {
                tracing::error!(error = %e, "a webhook attempt panicked");
            }
        }
        Ok(count)
    }

    /// Post `due` once and record how it went.
    async fn attempt(&self, due: Due) {
        let at = match outbox::now(&self.pool).await {
            Ok(at) => at,
            Err(e) => {
                tracing::warn!(error = %e, "cannot read the store's time");
                return;
            }
        };
        let started = Instant::now();
        let sent = self.send(&due).await;
        let took = started.elapsed();
        let duration_ms = took.as_millis() as i64;
        let (status, error, response) = match sent {
            Ok((status, body)) if (200..300).contains(&status) => (Some(status), None, body),
            Ok((status, body)) => {
                let why = if (300..400).contains(&status) {
                    format!("answered {status}: a redirect to another origin is not followed")
                } else {
                    format!("answered {status}")
                };
                (Some(status), Some(why), body)
            }
            Err(why) => (None, Some(why), None),
        };
        let delay = self.config.delay_after(due.attempts, rand::random::<f64>());
        let outcome = match (&error, due.window_age_s + delay > self.config.window_s) {
            (None, _) => Outcome::Delivered,
            (Some(_), false) => Outcome::RetryIn(delay),
            (Some(_), true) => Outcome::Failed,
        };
        let attempt = Attempt {
            attempt: due.attempts,
            at,
            status: status.map(i64::from),
            error: error.clone(),
            response,
            duration_ms,
        };
        match outbox::finish(&self.pool, due.id, &self.name, &attempt, outcome).await {
            Ok(true) => {
                let counted = match outcome {
                    Outcome::Delivered => "delivered",
                    Outcome::RetryIn(_) => "retrying",
                    Outcome::Failed => "failed",
                };
                self.metrics.webhook_attempt(counted, took.as_secs_f64());
                tracing::info!(
                    delivery = due.id,
                    webhook = due.webhook_id,
                    attempt = due.attempts,
                    status,
                    error = error.as_deref().unwrap_or(""),
                    ?outcome,
                    "webhook attempt"
                )
            }
            Ok(false) => {}
            Err(e) => {
                tracing::warn!(error = %e, delivery = due.id, "cannot record a webhook attempt")
            }
        }
    }

    /// Post the delivery, signed; its status and the start of its body, or why no
    /// answer came.
    async fn send(&self, due: &Due) -> Result<(u16, Option<String>), String> {
        let url = Url::parse(&due.url).map_err(|e| format!("not a URL: {e}"))?;
        // Names are checked by the resolver; an address written in the URL here.
        let host = url.host_str().unwrap_or_default();
        if let Ok(ip) = host.trim_matches(['[', ']']).parse::<IpAddr>()
            && !self.config.allow_private
            && !is_public(ip)
        {
            return Err(format!(
                "{ip} is a private, loopback, link-local or reserved address"
            ));
        }
        let timestamp = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs() as i64);
        let signature = super::sign(
            &due.secret,
            &due.event_id,
            timestamp,
            due.payload.as_bytes(),
        );
        let mut response = self
            .client
            .post(url)
            .header(reqwest::header::CONTENT_TYPE, "application/json")
            .header("webhook-id", &due.event_id)
            .header("webhook-timestamp", timestamp.to_string())
            .header("webhook-signature", signature)
            .body(due.payload.clone())
            .send()
            .await
            .map_err(|e| self.describe(&e))?;
        let status = response.status().as_u16();
        let mut body = Vec::new();
        loop {
            match response.chunk().await {
                Ok(Some(chunk)) => {
                    body.extend_from_slice(&chunk[..chunk.len().min(RESPONSE_CAP - body.len())]);
                    if body.len() >= RESPONSE_CAP {
                        break;
                    }
                }
                Ok(None) => break,
                // The status came; a body cut short does not change it.
                Err(_) => break,
            }
        }
        body.truncate(RESPONSE_KEPT);
        let text = (!body.is_empty()).then(|| String::from_utf8_lossy(&body).into_owned());
        Ok((status, text))
    }

    /// A failed attempt's reason, with the causes reqwest wraps.
    fn describe(&self, error: &reqwest::Error) -> String {
        if error.is_timeout() {
            return format!("no answer within {} s", self.config.timeout.as_secs_f64());
        }
        let mut text = error.to_string();
        let mut cause = std::error::Error::source(error);
        while let Some(inner) = cause {
            text.push_str(": ");
            text.push_str(&inner.to_string());
            cause = inner.source();
        }
        text
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn delays_grow_five_fold_with_jitter_and_stop_growing_at_four_hours() {
        let config = DeliveryConfig {
            allow_private: false,
            timeout: Duration::from_secs(10),
            retry_base_s: 5.0,
            window_s: 86400.0,
        };
        assert_eq!(config.delay_after(1, 0.5), 5.0);
        assert_eq!(config.delay_after(2, 0.5), 25.0);
        assert_eq!(config.delay_after(3, 0.5), 125.0);
        assert_eq!(config.delay_after(1, 0.0), 3.75);
        assert!((config.delay_after(1, 0.999_999) - 6.25).abs() < 1e-5);
        assert_eq!(config.delay_after(9, 0.5), LONGEST_DELAY_S);
        assert_eq!(config.delay_after(1000, 0.5), LONGEST_DELAY_S);
        // Within the default window: eleven attempts.
        let mut t = 0.0;
        let mut attempts = 1;
        while t + config.delay_after(attempts, 0.5) <= config.window_s {
            t += config.delay_after(attempts, 0.5);
            attempts += 1;
        }
        assert_eq!(attempts, 11, "{t}");
    }
}
