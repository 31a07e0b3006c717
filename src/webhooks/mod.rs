//! Webhooks: a receiver learns that a job ended without polling (docs/operations.md,
//! "Webhooks").
//!
//! - [`Event`]: what a receiver subscribes to, named `kind.outcome` (`fit.succeeded`).
//! - The outbox is `crate::store::webhooks`: the queue writes one delivery per matching
//!   webhook in the transaction that ends the job, so an event is never lost to a crash
//!   between the job's commit and its delivery.
//! - [`deliver`]: the background task that sends the deliveries, signed as Standard
//!   Webhooks 1.0 says ([`sign`]), with exponential backoff and jitter until the retry
//!   window ends.
//! - [`address`]: which URLs may receive (http or https; no private, loopback or
//!   link-local address unless the operator allows them).

pub mod address;
pub mod deliver;

use crate::jobs::JobKind;
use base64::Engine;
use base64::engine::general_purpose::STANDARD;
use hmac::{Hmac, KeyInit, Mac};
use serde::{Deserialize, Serialize};
use sha2::Sha256;

/// What a webhook may subscribe to: a job of a kind that ended one way.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Event {
    /// A fit job stored its fit.
    #[serde(rename = "fit.succeeded")]
    FitSucceeded,
    /// A fit job failed.
    #[serde(rename = "fit.failed")]
    FitFailed,
    /// A profile job stored its profiles.
    #[serde(rename = "profile.succeeded")]
    ProfileSucceeded,
    /// A profile job failed.
    #[serde(rename = "profile.failed")]
    ProfileFailed,
    /// A posterior job stored its posterior.
    #[serde(rename = "posterior.succeeded")]
    PosteriorSucceeded,
    /// A posterior job failed.
    #[serde(rename = "posterior.failed")]
    PosteriorFailed,
    /// A sensitivity or SSRM study stored its report.
    #[serde(rename = "analysis.succeeded")]
    AnalysisSucceeded,
    /// A sensitivity or SSRM study failed.
    #[serde(rename = "analysis.failed")]
    AnalysisFailed,
}

impl Event {
    /// Every event, in the order the API lists them.
    pub const ALL: [Event; 8] = [
        Event::FitSucceeded,
        Event::FitFailed,
        Event::ProfileSucceeded,
        Event::ProfileFailed,
        Event::PosteriorSucceeded,
        Event::PosteriorFailed,
        Event::AnalysisSucceeded,
        Event::AnalysisFailed,
    ];

    /// The name stored, sent as the payload's `type` and subscribed to.
    pub fn as_str(self) -> &'static str {
        match self {
            Event::FitSucceeded => "fit.succeeded",
            Event::FitFailed => "fit.failed",
            Event::ProfileSucceeded => "profile.succeeded",
            Event::ProfileFailed => "profile.failed",
            Event::PosteriorSucceeded => "posterior.succeeded",
            Event::PosteriorFailed => "posterior.failed",
            Event::AnalysisSucceeded => "analysis.succeeded",
            Event::AnalysisFailed => "analysis.failed",
        }
    }

    /// The event of a job of `kind` that `succeeded` (or failed).
    pub fn of_job(kind: JobKind, succeeded: bool) -> Event {
        match (kind, succeeded) {
            (JobKind::Fit, true) => Event::FitSucceeded,
            (JobKind::Fit, false) => Event::FitFailed,
            (JobKind::Profile, true) => Event::ProfileSucceeded,
            (JobKind::Profile, false) => Event::ProfileFailed,
            (JobKind::Posterior, true) => Event::PosteriorSucceeded,
            (JobKind::Posterior, false) => Event::PosteriorFailed,
            (JobKind::Sensitivity | JobKind::Ssrm, true) => Event::AnalysisSucceeded,
            (JobKind::Sensitivity | JobKind::Ssrm, false) => Event::AnalysisFailed,
        }
    }
}

impl std::str::FromStr for Event {
    type Err = String;

    fn from_str(name: &str) -> Result<Self, Self::Err> {
        Event::ALL
            .into_iter()
            .find(|e| e.as_str() == name)
            .ok_or_else(|| {
                let names: Vec<&str> = Event::ALL.iter().map(|e| e.as_str()).collect();
                format!(
                    "unknown event `{name}`: expected one of {}",
                    names.join(", ")
                )
            })
    }
}

/// The prefix of a signing secret, as Standard Webhooks writes it.
pub const SECRET_PREFIX: &str = "whsec_";

/// A new signing secret: `whsec_` and 32 random bytes in base64.
pub fn new_secret() -> String {
    let bytes: [u8; 32] = rand::random();
    format!("{SECRET_PREFIX}{}", STANDARD.encode(bytes))
}

/// The `webhook-signature` header of a delivery (Standard Webhooks 1.0, "Signature
/// scheme"): `v1,` and the base64 HMAC-SHA256, keyed by the secret's decoded bytes, of
/// `{id}.{timestamp}.{body}`; `timestamp` is the attempt's Unix time in seconds.
pub fn sign(secret: &str, id: &str, timestamp: i64, body: &[u8]) -> String {
    let key = STANDARD
        .decode(secret.strip_prefix(SECRET_PREFIX).unwrap_or(secret))
        .unwrap_or_else(|_| secret.as_bytes().to_vec());
    let mut mac =
        <Hmac<Sha256> as KeyInit>::new_from_slice(&key).expect("HMAC accepts a key of any length");
    mac.update(format!("{id}.{timestamp}.").as_bytes());
    mac.update(body);
    format!("v1,{}", STANDARD.encode(mac.finalize().into_bytes()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn event_names_round_trip_and_unknown_names_are_refused() {
        for event in Event::ALL {
            assert_eq!(event.as_str().parse::<Event>(), Ok(event));
            let json = serde_json::to_string(&event).unwrap();
            assert_eq!(json, format!("\"{}\"", event.as_str()));
        }
        assert!(
            "fit.done"
                .parse::<Event>()
                .unwrap_err()
                .contains("fit.succeeded")
        );
    }

    /// The example of the Standard Webhooks specification's reference libraries: secret
    /// `whsec_MfKQ9r8GKYqrTwjUPD8ILPZIo2LaLaSw`, id `msg_p5jXN8AQM9LWM0D4loKWxJek`,
    /// timestamp 1614265330, body `{"test": 2432232314}`.
    #[test]
    fn the_signature_is_that_of_the_specification_example() {
        let signature = sign(
            "whsec_MfKQ9r8GKYqrTwjUPD8ILPZIo2LaLaSw",
            "msg_p5jXN8AQM9LWM0D4loKWxJek",
            1614265330,
            br#"{"test": 2432232314}"#,
        );
        assert_eq!(signature, "v1,g0hM9SsE+OTPJTGt/tmIKtSyZlE3uFJELVlNIOLJ1OE=");
    }

    #[test]
    fn a_new_secret_is_32_random_bytes() {
        let (a, b) = (new_secret(), new_secret());
        assert_ne!(a, b);
        let bytes = STANDARD
            .decode(a.strip_prefix(SECRET_PREFIX).unwrap())
            .unwrap();
        assert_eq!(bytes.len(), 32);
    }
}
