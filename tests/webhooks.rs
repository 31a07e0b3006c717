//! Webhooks with the real binary: a receiver that fails the first two attempts gets the
//! event on the third, signed as Standard Webhooks says (checked by the specification's
//! reference implementation, the `standardwebhooks` crate); the cohort filter and the
//! event list choose who is told; a manual retry resends the same event; `kill -9` of
//! the service after the job's commit, while the delivery is in flight, delivers the
//! event after the restart, acknowledged once; receivers at private addresses are
//! refused without the operator's flag.

mod common;

use axum::extract::State;
use axum::http::{HeaderMap, StatusCode};
use common::ServeProcess;
use serde_json::{Value, json};
use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// A request the receiver got, and what it answered.
#[derive(Clone, Debug)]
struct Received {
    headers: HeaderMap,
    body: Vec<u8>,
    answered: u16,
}

/// How the receiver answers its n-th request (0 first): a status, after a pause.
type Script = Arc<dyn Fn(usize) -> (StatusCode, Duration) + Send + Sync>;

#[derive(Clone)]
struct Receiver {
    got: Arc<Mutex<Vec<Received>>>,
    script: Script,
}

/// Start a receiver on 127.0.0.1 answering as `script` says; its URL and log.
async fn receiver(script: Script) -> (String, Arc<Mutex<Vec<Received>>>) {
    let got = Arc::new(Mutex::new(Vec::new()));
    let state = Receiver {
        got: got.clone(),
        script,
    };
    async fn take(
        State(r): State<Receiver>,
        headers: HeaderMap,
        body: axum::body::Bytes,
    ) -> StatusCode {
        let n = r.got.lock().unwrap().len();
        let (status, pause) = (r.script)(n);
        // Logged before the pause: a request that is never answered is still seen.
        r.got.lock().unwrap().push(Received {
            headers,
            body: body.to_vec(),
            answered: status.as_u16(),
        });
        tokio::time::sleep(pause).await;
        status
    }
    let app = axum::Router::new()
        .route("/hook", axum::routing::post(take))
        .with_state(state);
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let url = format!("http://{}/hook", listener.local_addr().unwrap());
    tokio::spawn(async move { axum::serve(listener, app).await.unwrap() });
    (url, got)
}

/// `hemotwin serve` on `database_url` with one fit thread and `flags`; its admin key
/// when this start made it.
fn serve(database_url: &str, flags: &[&str]) -> (ServeProcess, Option<String>) {
    let mut server =
        common::serve_process(database_url, &[&["--worker-threads", "1"], flags].concat());
    let key = server.key.take();
    (server, key)
}

struct Api {
    client: reqwest::Client,
    base: String,
    key: String,
}

impl Api {
    async fn send(&self, method: &str, path: &str, body: Option<&Value>) -> (StatusCode, Value) {
        let method = reqwest::Method::from_bytes(method.as_bytes()).unwrap();
        let mut request = self
            .client
            .request(method.clone(), format!("{}{path}", self.base))
            .bearer_auth(&self.key);
        if let Some(body) = body {
            request = request.json(body);
        }
        let response = request.send().await.unwrap();
        common::read_checked(method.as_str(), path, response).await
    }

    async fn post(&self, path: &str, body: &Value) -> (StatusCode, Value) {
        self.send("POST", path, Some(body)).await
    }

    async fn get(&self, path: &str) -> Value {
        let (status, body) = self.send("GET", path, None).await;
        assert_eq!(status, StatusCode::OK, "{path}: {body}");
        body
    }

    /// A participant in `cohort` with one open-loop visit uploaded: its fit job's id.
    async fn visit_of(&self, external_id: &str, cohort: &str) -> i64 {
        let (status, p) = self
            .post(
                "/v1/participants",
                &json!({"external_id": external_id, "sex": "male", "birth_year": 1960,
                        "height_cm": 180, "cohort": cohort}),
            )
            .await;
        assert_eq!(status, StatusCode::CREATED, "{p}");
        let path = format!("/v1/participants/{}/measurements", p["id"]);
        let (status, m) = self
            .post(&path, &common::open_loop_visit("2026-03-01"))
            .await;
        assert_eq!(status, StatusCode::CREATED, "{m}");
        common::job_ids(&m)[0]
    }

    async fn wait_job(&self, id: i64) -> Value {
        let started = Instant::now();
        loop {
            let job = self.get(&format!("/v1/jobs/{id}")).await;
            if ["succeeded", "failed"].contains(&job["state"].as_str().unwrap()) {
                return job;
            }
            assert!(started.elapsed() < Duration::from_secs(120), "{job}");
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }
}

/// Wait until `got` holds `count` requests (at most a minute).
async fn wait_for(got: &Arc<Mutex<Vec<Received>>>, count: usize) -> Vec<Received> {
    let started = Instant::now();
    loop {
        let seen = got.lock().unwrap().clone();
        if seen.len() >= count {
            return seen;
        }
        assert!(
            started.elapsed() < Duration::from_secs(60),
            "{} of {count} requests arrived",
            seen.len()
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

fn header(r: &Received, name: &str) -> String {
    r.headers[name].to_str().unwrap().to_string()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_receiver_that_fails_twice_gets_the_signed_event_on_the_third_attempt() {
    let dir = common::scratch_dir();
    let url = common::scratch_database(&dir);
    let fails_twice: Script = Arc::new(|n| {
        let status = if n < 2 {
            StatusCode::INTERNAL_SERVER_ERROR
        } else {
            StatusCode::OK
        };
        (status, Duration::ZERO)
    });
    let (hook, got) = receiver(fails_twice).await;
    let (failures_hook, failures_got) =
        receiver(Arc::new(|_| (StatusCode::OK, Duration::ZERO))).await;
    let flags = ["--webhook-allow-private", "--webhook-retry-base", "0.2"];
    let (server, key) = serve(&url, &flags);
    let api = Api {
        client: reqwest::Client::new(),
        base: server.base.clone(),
        key: key.expect("first start writes an admin key"),
    };

    let (status, webhook) = api
        .post(
            "/v1/webhooks",
            &json!({"url": hook, "events": ["fit.succeeded", "fit.failed", "fit.succeeded"],
                    "cohort": "site-a", "description": "the platform"}),
        )
        .await;
    assert_eq!(status, StatusCode::CREATED, "{webhook}");
    assert_eq!(webhook["events"], json!(["fit.succeeded", "fit.failed"]));
    let secret = webhook["secret"].as_str().unwrap().to_string();
    let id = webhook["id"].as_i64().unwrap();
    // The secret is shown once.
    let shown = api.get(&format!("/v1/webhooks/{id}")).await;
    assert!(shown.get("secret").is_none(), "{shown}");
    // A second receiver takes only failures: it hears nothing of these fits.
    let (status, _) = api
        .post(
            "/v1/webhooks",
            &json!({"url": failures_hook, "events": ["fit.failed"]}),
        )
        .await;
    assert_eq!(status, StatusCode::CREATED);

    let job_a = api.visit_of("P-hook-a", "site-a").await;
    let job_b = api.visit_of("P-hook-b", "site-b").await;
    let done = api.wait_job(job_a).await;
    assert_eq!(done["state"], "succeeded", "{done}");
    assert_eq!(api.wait_job(job_b).await["state"], "succeeded");
    let fit = done["fit"].as_str().unwrap().to_string();

    let seen = wait_for(&got, 3).await;
    let answered: Vec<u16> = seen.iter().map(|r| r.answered).collect();
    assert_eq!(answered, [500, 500, 200]);
    let verifier = standardwebhooks::Webhook::new(&secret).unwrap();
    let event_id = header(&seen[0], "webhook-id");
    for r in &seen {
        assert_eq!(
            header(r, "webhook-id"),
            event_id,
            "the same id on every attempt"
        );
        assert_eq!(header(r, "content-type"), "application/json");
        verifier
            .verify(&r.body, &r.headers)
            .expect("the reference implementation accepts the signature");
        let mut tampered = r.body.clone();
        tampered[0] = b' ';
        assert!(verifier.verify(&tampered, &r.headers).is_err());
    }
    let event: Value = serde_json::from_slice(&seen[2].body).unwrap();
    assert_eq!(event["type"], "fit.succeeded", "{event}");
    assert_eq!(event["data"]["job_id"], job_a, "{event}");
    assert_eq!(event["data"]["url"], fit.as_str(), "{event}");
    assert_eq!(event["data"]["job_url"], format!("/v1/jobs/{job_a}"));
    let read = api.get(&fit).await;
    assert_eq!(
        read["id"].as_i64(),
        fit.rsplit('/').next().unwrap().parse().ok()
    );

    // The record: one delivery, delivered, with every attempt and answer.
    let deliveries = api.get(&format!("/v1/webhooks/{id}/deliveries")).await;
    let items = deliveries["items"].as_array().unwrap();
    assert_eq!(
        items.len(),
        1,
        "site-b's fit is not this webhook's: {deliveries}"
    );
    let delivery = &items[0];
    assert_eq!(delivery["state"], "delivered", "{delivery}");
    assert_eq!(delivery["attempts"], 3);
    assert_eq!(delivery["event_id"], event_id.as_str());
    let statuses: Vec<&Value> = delivery["attempt_log"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| &a["status"])
        .collect();
    assert_eq!(statuses, [&json!(500), &json!(500), &json!(200)]);
    assert_eq!(delivery["attempt_log"][0]["error"], "answered 500");
    let pending = api
        .get(&format!("/v1/webhooks/{id}/deliveries?state=pending"))
        .await;
    assert_eq!(pending["items"], json!([]));

    // A retry by hand sends the same event again.
    let (status, retried) = api
        .post(delivery["retry"].as_str().unwrap(), &json!({}))
        .await;
    assert_eq!(status, StatusCode::ACCEPTED, "{retried}");
    let seen = wait_for(&got, 4).await;
    assert_eq!(header(&seen[3], "webhook-id"), event_id);
    // The metrics count the four attempts once the last is recorded.
    let mut metrics = String::new();
    for _ in 0..50 {
        metrics = common::metrics_text(&api.client, &server.base).await;
        if metrics.contains("hemotwin_webhook_attempts_total{outcome=\"delivered\"} 2") {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    for line in [
        "hemotwin_webhook_attempts_total{outcome=\"delivered\"} 2",
        "hemotwin_webhook_attempts_total{outcome=\"retrying\"} 2",
        "hemotwin_webhook_attempt_duration_seconds_count 4",
        "hemotwin_webhook_deliveries_pending 0",
    ] {
        assert!(
            metrics.lines().any(|l| l == line),
            "no `{line}` in\n{metrics}"
        );
    }
    let (status, _) = api
        .post(
            &format!("/v1/webhooks/{id}/deliveries/424242/retry"),
            &json!({}),
        )
        .await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    assert!(failures_got.lock().unwrap().is_empty());

    // Deleted, it hears no more.
    let (status, _) = api
        .send("DELETE", &format!("/v1/webhooks/{id}"), None)
        .await;
    assert_eq!(status, StatusCode::NO_CONTENT);
    let job = api.visit_of("P-hook-c", "site-a").await;
    api.wait_job(job).await;
    tokio::time::sleep(Duration::from_millis(800)).await;
    assert_eq!(got.lock().unwrap().len(), 4);
    drop(server);
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn kill_9_while_the_event_is_in_flight_delivers_it_after_restart_once() {
    let dir = common::scratch_dir();
    let url = common::scratch_database(&dir);
    // The first request is never answered in time; later ones at once.
    let hangs_first: Script = Arc::new(|n| {
        let pause = if n == 0 {
            Duration::from_secs(60)
        } else {
            Duration::ZERO
        };
        (StatusCode::OK, pause)
    });
    let (hook, got) = receiver(hangs_first).await;
    let flags = ["--webhook-allow-private", "--webhook-timeout", "3"];
    let (mut first, key) = serve(&url, &flags);
    let key = key.expect("first start writes an admin key");
    let api = Api {
        client: reqwest::Client::new(),
        base: first.base.clone(),
        key: key.clone(),
    };
    let (status, webhook) = api
        .post(
            "/v1/webhooks",
            &json!({"url": hook, "events": ["fit.succeeded"]}),
        )
        .await;
    assert_eq!(status, StatusCode::CREATED, "{webhook}");
    let job = api.visit_of("P-kill-hook", "site-a").await;
    // The job committed with its delivery; the attempt is in flight: kill -9 now.
    let seen = wait_for(&got, 1).await;
    assert_eq!(api.wait_job(job).await["state"], "succeeded");
    let status = Command::new("kill")
        .args(["-9", &first.child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let _ = first.child.wait();

    let (second, _) = serve(&url, &flags);
    let api = Api {
        base: second.base.clone(),
        ..api
    };
    let all = wait_for(&got, 2).await;
    let event_id = header(&seen[0], "webhook-id");
    assert!(all.iter().all(|r| header(r, "webhook-id") == event_id));
    // Nothing more comes: acknowledged once.
    tokio::time::sleep(Duration::from_secs(2)).await;
    let all = got.lock().unwrap().clone();
    assert_eq!(all.len(), 2, "{all:?}");
    let deliveries = api
        .get(&format!("/v1/webhooks/{}/deliveries", webhook["id"]))
        .await;
    let items = deliveries["items"].as_array().unwrap();
    assert_eq!(items.len(), 1, "{deliveries}");
    assert_eq!(items[0]["state"], "delivered", "{deliveries}");
    assert_eq!(
        items[0]["attempts"], 2,
        "the killed attempt counts: {deliveries}"
    );
    drop(second);
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn receivers_in_private_networks_need_the_operator_flag() {
    let dir = common::scratch_dir();
    let url = common::scratch_database(&dir);
    let (server, key) = serve(&url, &[]);
    let api = Api {
        client: reqwest::Client::new(),
        base: server.base.clone(),
        key: key.expect("first start writes an admin key"),
    };
    for (target, why) in [
        ("http://127.0.0.1:9/hook", "--webhook-allow-private"),
        ("http://localhost:9/hook", "--webhook-allow-private"),
        ("http://10.0.0.7/hook", "--webhook-allow-private"),
        (
            "http://169.254.169.254/latest/meta-data",
            "--webhook-allow-private",
        ),
        ("http://[::1]/hook", "--webhook-allow-private"),
        ("ftp://example.org/hook", "http or https"),
        ("https://user:secret@example.org/hook", "user or password"),
    ] {
        let (status, problem) = api
            .post(
                "/v1/webhooks",
                &json!({"url": target, "events": ["fit.succeeded"]}),
            )
            .await;
        assert_eq!(
            status,
            StatusCode::UNPROCESSABLE_ENTITY,
            "{target}: {problem}"
        );
        assert_eq!(problem["errors"][0]["field"], "url", "{problem}");
        let message = problem["errors"][0]["message"].as_str().unwrap();
        assert!(message.contains(why), "{target}: {message}");
    }
    let (status, problem) = api
        .post(
            "/v1/webhooks",
            &json!({"url": "http://127.0.0.1:9/", "events": ["fit.finished"]}),
        )
        .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{problem}");
    let (_, list) = api.send("GET", "/v1/webhooks", None).await;
    assert_eq!(list["items"], json!([]), "nothing stored");
    drop(server);
    let _ = std::fs::remove_dir_all(&dir);
}
