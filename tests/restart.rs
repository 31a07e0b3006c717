//! Durability: `kill -9` while jobs are queued and running loses nothing and duplicates
//! nothing once the server starts again on the same database.

mod common;

use common::ServeProcess;
use hemotwin::fit::{Noise, synthetic_measurement};
use hemotwin::model::{Circulation, Params};
use serde_json::{Value, json};
use std::process::Command;
use std::time::{Duration, Instant};

/// `hemotwin serve` on `database_url` with one fit thread and short leases: on
/// PostgreSQL a killed worker's job waits for its lease to end (no process may take a
/// shared store's running jobs at start).
fn serve(database_url: &str) -> ServeProcess {
    common::serve_process(database_url, &["--worker-threads", "1", "--job-lease", "3"])
}

async fn get_json(client: &reqwest::Client, url: &str, key: &str) -> Value {
    client
        .get(url)
        .bearer_auth(key)
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap()
}

async fn post_json(client: &reqwest::Client, url: &str, key: &str, body: &Value) -> Value {
    client
        .post(url)
        .bearer_auth(key)
        .json(body)
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap()
}

fn visit(r_sys: f64, day: &str) -> Value {
    let p = Params {
        r_mv: 0.02,
        e_min: 0.055,
        r_sys,
        ..Params::PAPER1_TRUE
    };
    let m = synthetic_measurement(
        Circulation::Closed,
        &p,
        100,
        Noise { sd: 0.02, seed: 4 },
        170.0,
        70.0,
    )
    .unwrap();
    let fs = m.pressure.len() as f64 / m.period;
    json!({
        "day_label": day, "weight_kg": 70.0, "sbp": m.sbp, "dbp": m.dbp, "bp_source": "office",
        "sv": m.sv, "sv_source": "lvot",
        "pressure": {"kind": "carotid", "samples": m.pressure, "sampling_rate_hz": fs},
        "flow": {"samples": m.flow, "sampling_rate_hz": fs},
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn kill_9_with_jobs_queued_and_running_loses_and_duplicates_nothing() {
    let dir = common::scratch_dir();
    let url = common::scratch_database(&dir);
    let client = reqwest::Client::new();

    let mut first = serve(&url);
    let key = first.key.clone().expect("first start writes an admin key");
    let p: Value = post_json(
        &client,
        &format!("{}/v1/participants", first.base),
        &key,
        &json!({"external_id": "P-kill", "sex": "female", "birth_year": 1975, "height_cm": 170}),
    )
    .await;
    let pid = p["id"].as_i64().unwrap();
    let mut jobs = Vec::new();
    let mut first_measurement = None;
    for k in 0..4 {
        let m: Value = client
            .post(format!("{}/v1/participants/{pid}/measurements", first.base))
            .bearer_auth(&key)
            .header("Idempotency-Key", format!("upload-{k}"))
            .json(&visit(1.0 + 0.05 * k as f64, &format!("day {k}")))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        first_measurement.get_or_insert(m["id"].as_i64().unwrap());
        jobs.extend(
            m["jobs"]
                .as_array()
                .unwrap()
                .iter()
                .map(|j| j["id"].as_i64().unwrap()),
        );
    }
    let interrupted = kill_while_running(&mut first, &url, 1).await;
    assert!(!interrupted.is_empty());

    let mut second = serve(&url);
    assert!(second.key.is_none(), "the admin key is created only once");
    // A pipeline that lost its response in the crash retries its first upload.
    let retry = client
        .post(format!(
            "{}/v1/participants/{pid}/measurements",
            second.base
        ))
        .bearer_auth(&key)
        .header("Idempotency-Key", "upload-0")
        .json(&visit(1.0, "day 0"))
        .send()
        .await
        .unwrap();
    assert_eq!(retry.status(), reqwest::StatusCode::CREATED);
    assert!(retry.headers().contains_key("idempotent-replayed"));
    let retried: Value = retry.json().await.unwrap();
    assert_eq!(
        retried["id"].as_i64(),
        first_measurement,
        "the same measurement"
    );
    let deadline = Instant::now() + Duration::from_secs(300);
    let finished = loop {
        let all: Value =
            get_json(&client, &format!("{}/v1/jobs?limit=500", second.base), &key).await;
        let items = all["items"].as_array().unwrap().clone();
        if items.iter().all(|j| j["state"] == "succeeded") {
            break items;
        }
        assert!(
            items.iter().all(|j| j["state"] != "failed"),
            "a job failed after the restart: {items:?}"
        );
        assert!(
            Instant::now() < deadline,
            "jobs did not finish after the restart"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    let ids: Vec<i64> = finished.iter().map(|j| j["id"].as_i64().unwrap()).collect();
    assert_eq!(ids, jobs, "every accepted job is there, once");
    for id in &interrupted {
        let job = finished.iter().find(|j| j["id"] == *id).unwrap();
        assert!(
            job["attempts"].as_i64().unwrap() >= 2,
            "interrupted job {id} ran again: {job}"
        );
    }
    let mut fits = std::collections::BTreeSet::new();
    for j in &finished {
        let fit = j["fit"]
            .as_str()
            .expect("a succeeded job links its fit")
            .to_string();
        assert!(fits.insert(fit), "two jobs share a fit");
    }
    let history: Value = get_json(
        &client,
        &format!("{}/v1/participants/{pid}/history", second.base),
        &key,
    )
    .await;
    for s in history["series"].as_array().unwrap() {
        assert_eq!(
            s["visits"].as_array().unwrap().len(),
            4,
            "one fit per visit and model"
        );
    }

    // SIGTERM with a job running: the server exits cleanly and the job goes back to
    // the queue instead of staying `running`.
    let m: Value = post_json(
        &client,
        &format!("{}/v1/participants/{pid}/measurements", second.base),
        &key,
        &visit(1.3, "day 9"),
    )
    .await;
    assert_eq!(m["jobs"].as_array().unwrap().len(), 2);
    let status = Command::new("kill")
        .args(["-TERM", &second.child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let exit = second.child.wait().unwrap();
    assert!(
        exit.success(),
        "graceful shutdown exits with success, got {exit}"
    );
    let pool = hemotwin::store::connect(&url).await.unwrap();
    let running: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM jobs WHERE state = 'running'")
        .fetch_one(&pool)
        .await
        .unwrap();
    assert_eq!(
        running, 0,
        "no job is left marked running after a graceful shutdown"
    );
    pool.close().await;
    let _ = std::fs::remove_dir_all(&dir);
}

/// `kill -9` the server at a moment the store shows a job running in its `attempt`-th
/// run or later (frozen with SIGSTOP first, so the kill certainly interrupts it);
/// returns the running jobs. (On PostgreSQL a job killed before stays `running` until
/// its lease ends: the attempt count tells this server's run from the last one's.)
async fn kill_while_running(server: &mut ServeProcess, url: &str, attempt: i64) -> Vec<i64> {
    let signal = |sig: &str| {
        let status = Command::new("kill")
            .args([sig, &server.child.id().to_string()])
            .status()
            .unwrap();
        assert!(status.success(), "kill {sig}");
    };
    let pool = hemotwin::store::connect(url).await.unwrap();
    let deadline = Instant::now() + Duration::from_secs(60);
    let running = loop {
        signal("-STOP");
        let running: Vec<i64> =
            sqlx::query_scalar("SELECT id FROM jobs WHERE state = 'running' AND attempts >= $1")
                .bind(attempt)
                .fetch_all(&pool)
                .await
                .unwrap();
        if !running.is_empty() {
            break running;
        }
        signal("-CONT");
        assert!(Instant::now() < deadline, "no job started");
        tokio::time::sleep(Duration::from_millis(10)).await;
    };
    server.child.kill().unwrap();
    server.child.wait().unwrap();
    pool.close().await;
    running
}

/// A job during which the process dies every time is not retried forever: after its
/// three attempts (the default) it fails with the reason, and the queue goes on.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_job_that_kills_the_process_each_time_fails_after_its_attempts() {
    let dir = common::scratch_dir();
    let url = common::scratch_database(&dir);
    let client = reqwest::Client::new();
    let mut server = serve(&url);
    let key = server.key.clone().unwrap();
    let p: Value = post_json(
        &client,
        &format!("{}/v1/participants", server.base),
        &key,
        &json!({"external_id": "P-abort", "sex": "male", "birth_year": 1960, "height_cm": 180}),
    )
    .await;
    let mut body = visit(1.1, "day 1");
    body["models"] = json!(["closed"]);
    let m: Value = post_json(
        &client,
        &format!("{}/v1/participants/{}/measurements", server.base, p["id"]),
        &key,
        &body,
    )
    .await;
    let job = m["jobs"][0]["id"].as_i64().unwrap();
    for attempt in 1..=3 {
        let running = kill_while_running(&mut server, &url, attempt).await;
        assert_eq!(running, vec![job], "attempt {attempt}");
        server = serve(&url);
    }
    // The fourth start finds it claimed three times and fails it instead of a fourth run.
    let deadline = Instant::now() + Duration::from_secs(60);
    let failed = loop {
        let j = get_json(&client, &format!("{}/v1/jobs/{job}", server.base), &key).await;
        if j["state"] != "queued" && j["state"] != "running" {
            break j;
        }
        assert!(Instant::now() < deadline, "still not failed: {j}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    assert_eq!(failed["state"], "failed", "{failed}");
    assert_eq!(failed["attempts"], 3, "{failed}");
    assert!(
        failed["error"]
            .as_str()
            .unwrap()
            .starts_with("gave up after 3 attempts"),
        "{failed}"
    );
    // Another visit is fitted as usual.
    body["day_label"] = json!("day 2");
    let m: Value = post_json(
        &client,
        &format!("{}/v1/participants/{}/measurements", server.base, p["id"]),
        &key,
        &body,
    )
    .await;
    let next = m["jobs"][0]["id"].as_i64().unwrap();
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        let j = get_json(&client, &format!("{}/v1/jobs/{next}", server.base), &key).await;
        if j["state"] == "succeeded" {
            break;
        }
        assert!(j["state"] != "failed" && Instant::now() < deadline, "{j}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    server.child.kill().unwrap();
    server.child.wait().unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}

/// The API and the jobs in separate processes on one store: `serve --no-worker` takes
/// the upload, `hemotwin worker` fits it and shows what it did on its own `/metrics`;
/// SIGTERM ends the worker cleanly.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_separate_worker_process_runs_the_jobs_an_api_replica_queues() {
    let dir = common::scratch_dir();
    let url = common::scratch_database(&dir);
    let api = common::serve_process(&url, &["--no-worker"]);
    let key = api.key.clone().expect("a new store writes its admin key");
    let base = api.base.clone();
    let metrics_port = common::free_port();
    let mut worker = common::KillOnDrop(vec![
        Command::new(env!("CARGO_BIN_EXE_hemotwin"))
            .args(["worker", "--worker-threads", "1", "--database-url", &url])
            .args(["--metrics-addr", &format!("127.0.0.1:{metrics_port}")])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap(),
    ]);
    let client = reqwest::Client::new();
    let p = post_json(
        &client,
        &format!("{base}/v1/participants"),
        &key,
        &json!({"external_id": "P-apart", "sex": "male", "birth_year": 1970, "height_cm": 180}),
    )
    .await;
    let mut body = visit(1.0, "day 1");
    body["models"] = json!(["open"]);
    let m = post_json(
        &client,
        &format!("{base}/v1/participants/{}/measurements", p["id"]),
        &key,
        &body,
    )
    .await;
    let job = m["jobs"][0]["id"].as_i64().unwrap();
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        let j = get_json(&client, &format!("{base}/v1/jobs/{job}"), &key).await;
        if j["state"] == "succeeded" {
            break;
        }
        assert!(j["state"] != "failed" && Instant::now() < deadline, "{j}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    // The worker counts a job just after committing it: poll until it has.
    let worker_metrics = loop {
        let now = common::metrics_text(&client, &format!("http://127.0.0.1:{metrics_port}")).await;
        if now.contains("hemotwin_jobs_total{outcome=\"succeeded\"} 1") {
            break now;
        }
        assert!(Instant::now() < deadline, "{now}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    assert!(
        worker_metrics.contains("hemotwin_queue_depth 0"),
        "{worker_metrics}"
    );
    let api_metrics = common::metrics_text(&client, &base).await;
    assert!(
        !api_metrics.contains("hemotwin_jobs_total{outcome=\"succeeded\"} 1"),
        "the API replica ran no job"
    );
    let status = Command::new("kill")
        .args(["-TERM", &worker.0[0].id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let exit = worker.0[0].wait().unwrap();
    assert!(
        exit.success(),
        "the worker exits cleanly on SIGTERM: {exit}"
    );
}
