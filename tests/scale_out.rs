//! Scale-out on PostgreSQL with the real binary: 2 API replicas (`serve --no-worker`)
//! and 3 worker processes (`hemotwin worker`) on one database, 200 uploads spread over
//! both replicas, and `kill -9` of a worker that is running a job every ~1.5 s (it is
//! started again at once). Every accepted measurement is stored once, every job ends
//! `succeeded` once, and there is one fit per job.
//!
//! Needs a PostgreSQL server: `HEMOTWIN_TEST_POSTGRES=$(bash scripts/postgres.sh)
//! cargo test --release -- --include-ignored` (`.ci/run` does this).

mod common;

use serde_json::{Value, json};
use std::collections::BTreeSet;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const UPLOADS: usize = 200;
const WORKERS: usize = 3;

/// Start an API replica (`serve --no-worker`) on a free port; see [`listening`].
fn spawn_replica(url: &str) -> (Child, u16) {
    let port = common::free_port();
    let child = Command::new(env!("CARGO_BIN_EXE_hemotwin"))
        .args(["serve", "--no-worker", "--write-rate", "10000", "--addr"])
        .arg(format!("127.0.0.1:{port}"))
        .args(["--database-url", url])
        .args(common::admin_key_args(port))
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    (child, port)
}

/// Wait for a replica's "listening" line: (its base URL, the admin key if this start
/// created it).
fn listening(child: &mut Child, port: u16) -> (String, Option<String>) {
    let key = common::await_listening(child, port);
    (format!("http://127.0.0.1:{port}"), key)
}

/// An API replica: (process, base URL, the admin key if this start created it).
fn replica(url: &str) -> (Child, String, Option<String>) {
    let (mut child, port) = spawn_replica(url);
    let (base, key) = listening(&mut child, port);
    (child, base, key)
}

/// A worker process with one fit thread and 2 s leases.
fn worker(url: &str) -> Child {
    Command::new(env!("CARGO_BIN_EXE_hemotwin"))
        .args(["worker", "--worker-threads", "1", "--job-lease", "2"])
        .args(["--database-url", url])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap()
}

fn signal(sig: &str, pid: u32) {
    let status = Command::new("kill")
        .args([sig, &pid.to_string()])
        .status()
        .unwrap();
    assert!(status.success(), "kill {sig} {pid}");
}

/// POST `body` to `url` with `key`; the answer's JSON, which must be a 201's.
async fn created(client: &reqwest::Client, url: String, key: &str, body: Value) -> Value {
    let r = client
        .post(&url)
        .bearer_auth(key)
        .json(&body)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), reqwest::StatusCode::CREATED, "{url}");
    r.json().await.unwrap()
}

/// Upload visit `k` to `base` with its own Idempotency-Key, retrying until a 201.
async fn upload(client: &reqwest::Client, base: &str, key: &str, pid: i64, k: usize) -> Value {
    let mut body = common::open_loop_visit(&format!("2026-{:02}-{:02}", 1 + k / 28, 1 + k % 28));
    body["day_label"] = json!(format!("visit {k}"));
    for _ in 0..20 {
        let sent = client
            .post(format!("{base}/v1/participants/{pid}/measurements"))
            .bearer_auth(key)
            .header("Idempotency-Key", format!("scale-{k}"))
            .json(&body)
            .send()
            .await;
        if let Ok(r) = sent
            && r.status() == reqwest::StatusCode::CREATED
        {
            return r.json().await.unwrap();
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    panic!("upload {k} never accepted");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs PostgreSQL: set HEMOTWIN_TEST_POSTGRES (scripts/postgres.sh)"]
async fn replicas_and_workers_killed_at_random_lose_and_duplicate_nothing() {
    assert!(
        common::on_postgres(),
        "set HEMOTWIN_TEST_POSTGRES to a PostgreSQL admin URL (bash scripts/postgres.sh)"
    );
    let url = common::scratch_database(&common::scratch_dir());
    let (first, first_base, key) = replica(&url);
    let key = key.expect("the first replica creates the admin key");
    let (second, second_base, second_key) = replica(&url);
    assert!(
        second_key.is_none(),
        "one admin key, made by the first start"
    );
    let _api = common::KillOnDrop(vec![first, second]);
    let mut workers = common::KillOnDrop((0..WORKERS).map(|_| worker(&url)).collect());
    let client = reqwest::Client::new();
    let p = created(
        &client,
        format!("{first_base}/v1/participants"),
        &key,
        json!({"external_id": "P-scale", "sex": "female", "birth_year": 1970,
               "height_cm": 170, "cohort": "scale-site"}),
    )
    .await;
    let pid = p["id"].as_i64().unwrap();
    // The uploads come from a site's key, scoped to the participant's cohort and made
    // on the other replica.
    let site = created(
        &client,
        format!("{second_base}/v1/keys"),
        &key,
        json!({"role": "write", "cohorts": ["scale-site"]}),
    )
    .await;
    let admin = key;
    let key = site["token"].as_str().unwrap().to_string();

    // Each worker listens for queued jobs (its last statement stays the LISTEN).
    let pool = hemotwin::store::connect(&url).await.unwrap();
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let listening: i64 = sqlx::query_scalar(
            "SELECT COUNT(*) FROM pg_stat_activity
             WHERE datname = current_database() AND query LIKE 'LISTEN %hemotwin_jobs%'",
        )
        .fetch_one(&pool)
        .await
        .unwrap();
        if listening == WORKERS as i64 {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "{listening} of {WORKERS} workers listen"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }

    // Uploads from 8 clients at once, alternating replicas.
    let bases = [first_base.clone(), second_base.clone()];
    let mut uploads = tokio::task::JoinSet::new();
    let next = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
    for _ in 0..8 {
        let (client, bases, key, next) = (client.clone(), bases.clone(), key.clone(), next.clone());
        uploads.spawn(async move {
            let mut got = Vec::new();
            loop {
                let k = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                if k >= UPLOADS {
                    return got;
                }
                got.push((k, upload(&client, &bases[k % 2], &key, pid, k).await));
            }
        });
    }

    // Meanwhile: kill -9 a worker that holds a running job, every ~1.5 s, and start a
    // new one in its place, until every job has ended.
    let mut kills = 0;
    let mut interrupted = BTreeSet::new();
    let deadline = Instant::now() + Duration::from_secs(600);
    let mut last_kill = Instant::now();
    loop {
        let (accepted, open): (i64, i64) = sqlx::query_as(
            "SELECT COUNT(*), COUNT(*) FILTER (WHERE state IN ('queued', 'running')) FROM jobs",
        )
        .fetch_one(&pool)
        .await
        .unwrap();
        if accepted == UPLOADS as i64 && open == 0 {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "{open} of {accepted} jobs still open"
        );
        if last_kill.elapsed() > Duration::from_millis(1500) {
            let running: Vec<(i64, String)> =
                sqlx::query_as("SELECT id, locked_by FROM jobs WHERE state = 'running'")
                    .fetch_all(&pool)
                    .await
                    .unwrap();
            for (job, locked_by) in running {
                let pid: u32 = locked_by.rsplit('-').next().unwrap().parse().unwrap();
                // A job killed three times fails by design (`--max-attempts`): each
                // job is interrupted once at most here.
                let Some(i) = workers.0.iter().position(|w| w.id() == pid) else {
                    continue;
                };
                if interrupted.contains(&job) {
                    continue;
                }
                // Frozen first, so that the job is certainly interrupted if the store
                // still shows it running: its worker cannot finish it any more. A
                // commit the worker had already sent when it froze still lands, so the
                // store is read only after the server has had time to apply it
                // (without this pause a job that finished at that instant was counted
                // as interrupted, and its single attempt failed the test).
                signal("-STOP", pid);
                tokio::time::sleep(Duration::from_millis(250)).await;
                let still: i64 = sqlx::query_scalar(
                    "SELECT COUNT(*) FROM jobs WHERE id = $1 AND state = 'running'
                     AND locked_by = $2",
                )
                .bind(job)
                .bind(&locked_by)
                .fetch_one(&pool)
                .await
                .unwrap();
                let mut victim = workers.0.swap_remove(i);
                victim.kill().unwrap();
                victim.wait().unwrap();
                workers.0.push(worker(&url));
                if still == 1 {
                    interrupted.insert(job);
                }
                kills += 1;
                last_kill = Instant::now();
                break;
            }
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let mut accepted = Vec::new();
    while let Some(done) = uploads.join_next().await {
        accepted.extend(done.unwrap());
    }
    assert_eq!(accepted.len(), UPLOADS);
    eprintln!(
        "{kills} workers killed, {} of them in a job",
        interrupted.len()
    );
    assert!(
        kills >= 3,
        "only {kills} workers were killed while running a job"
    );

    // Every accepted measurement once: one row per upload, its id the one answered.
    let measurements: Vec<(i64, String)> =
        sqlx::query_as("SELECT id, day_label FROM measurements ORDER BY id")
            .fetch_all(&pool)
            .await
            .unwrap();
    assert_eq!(measurements.len(), UPLOADS);
    for (k, m) in &accepted {
        let id = m["id"].as_i64().unwrap();
        assert!(
            measurements.contains(&(id, format!("visit {k}"))),
            "upload {k} answered measurement {id}, which is not stored as it"
        );
    }
    // Every job finished once, with one fit.
    let jobs: Vec<(i64, String, i64, i64)> = sqlx::query_as(
        "SELECT j.id, j.state, j.attempts, (SELECT COUNT(*) FROM fits f WHERE f.job_id = j.id)
         FROM jobs j ORDER BY j.id",
    )
    .fetch_all(&pool)
    .await
    .unwrap();
    assert_eq!(jobs.len(), UPLOADS, "one job per upload (open loop only)");
    for (id, state, attempts, fits) in &jobs {
        assert_eq!(state, "succeeded", "job {id} after {attempts} attempts");
        assert_eq!(*fits, 1, "job {id} has {fits} fits");
        if interrupted.contains(id) {
            assert!(*attempts >= 2, "interrupted job {id} ran again");
        }
    }
    let fits: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM fits")
        .fetch_one(&pool)
        .await
        .unwrap();
    assert_eq!(fits, UPLOADS as i64, "one fit per job, none left over");
    // The site's key lists every job of its participant on either replica; a
    // participant of another cohort does not exist for it.
    let other = created(
        &client,
        format!("{first_base}/v1/participants"),
        &admin,
        json!({"external_id": "P-elsewhere", "sex": "male", "birth_year": 1960,
               "height_cm": 180, "cohort": "other-site"}),
    )
    .await;
    for base in &bases {
        let listed: Value = client
            .get(format!("{base}/v1/jobs?limit=500"))
            .bearer_auth(&key)
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        assert_eq!(listed["items"].as_array().unwrap().len(), UPLOADS, "{base}");
        let hidden = client
            .get(format!("{base}/v1/participants/{}", other["id"]))
            .bearer_auth(&key)
            .send()
            .await
            .unwrap();
        assert_eq!(hidden.status(), reqwest::StatusCode::NOT_FOUND, "{base}");
    }
    pool.close().await;
}

/// `/readyz` answers 503 once the database is gone (dropped, its connections ended),
/// within its 2 s bound, while `/healthz` still answers: a load balancer takes the
/// replica out instead of sending it requests that would fail.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs PostgreSQL: set HEMOTWIN_TEST_POSTGRES (scripts/postgres.sh)"]
async fn readyz_reports_a_database_that_went_away() {
    assert!(common::on_postgres(), "set HEMOTWIN_TEST_POSTGRES");
    let app = common::TestApp::spawn().await;
    let ready = |app: &common::TestApp| {
        let request = app.client.get(format!("{}/readyz", app.base)).send();
        async move { request.await.unwrap().status() }
    };
    assert_eq!(ready(&app).await, reqwest::StatusCode::OK);
    let admin = std::env::var(common::POSTGRES_ENV).unwrap();
    let name = app.database_url.rsplit('/').next().unwrap().to_string();
    {
        use sqlx::{Connection, Executor};
        let mut conn = sqlx::PgConnection::connect(&admin).await.unwrap();
        conn.execute(sqlx::AssertSqlSafe(format!(
            "DROP DATABASE {name} WITH (FORCE)"
        )))
        .await
        .unwrap();
        conn.close().await.unwrap();
    }
    let started = Instant::now();
    assert_eq!(ready(&app).await, reqwest::StatusCode::SERVICE_UNAVAILABLE);
    assert!(
        started.elapsed() < Duration::from_secs(5),
        "{:?}",
        started.elapsed()
    );
    let health = app
        .client
        .get(format!("{}/healthz", app.base))
        .send()
        .await
        .unwrap();
    assert_eq!(health.status(), reqwest::StatusCode::OK);
}

/// Replicas started at once on a new store migrate it once and create one admin key
/// between them (the first-start check and insert share a write transaction).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs PostgreSQL: set HEMOTWIN_TEST_POSTGRES (scripts/postgres.sh)"]
async fn replicas_starting_together_create_one_admin_key() {
    assert!(common::on_postgres(), "set HEMOTWIN_TEST_POSTGRES");
    let url = common::scratch_database(&common::scratch_dir());
    let (children, ports): (Vec<Child>, Vec<u16>) = (0..4).map(|_| spawn_replica(&url)).unzip();
    let mut started = common::KillOnDrop(children);
    let keys: Vec<String> = started
        .0
        .iter_mut()
        .zip(ports)
        .filter_map(|(child, port)| listening(child, port).1)
        .collect();
    assert_eq!(keys.len(), 1, "one replica writes the admin key: {keys:?}");
    let pool = hemotwin::store::connect(&url).await.unwrap();
    let stored: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM api_keys")
        .fetch_one(&pool)
        .await
        .unwrap();
    assert_eq!(stored, 1);
    let migrations: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM _sqlx_migrations")
        .fetch_one(&pool)
        .await
        .unwrap();
    let files = std::fs::read_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/migrations/postgres"))
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .path()
                .extension()
                .is_some_and(|x| x == "sql")
        })
        .count();
    assert!(files >= 3, "the PostgreSQL folder holds its migrations");
    assert_eq!(
        migrations, files as i64,
        "each of the PostgreSQL folder's migrations applied once"
    );
}
