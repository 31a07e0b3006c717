//! What the service tests share: a real server on an ephemeral port with a scratch
//! database, a client with its admin key, and synthetic visits.
//!
//! Jobs run deterministically: [`TestApp::spawn`] starts the service without its
//! background worker, and [`TestApp::wait_for_jobs`] runs the queue to its end on the
//! test's own task ([`hemotwin::server::Running::drain`]) before reading the jobs. Only
//! the tests of the worker itself (leases, time limits, crashes) start one.

// Each test crate that includes this module uses part of it.
#![allow(dead_code)]

pub mod contract;

use hemotwin::fit::{Noise, synthetic_measurement};
use hemotwin::model::{Circulation, Params};
use hemotwin::server::{FirstAdminKey, Running, ServeConfig, WebhookConfig, WorkerConfig, start};
use hemotwin::store::keys::Role;
use reqwest::StatusCode;
use serde_json::{Value, json};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

pub static APPS: AtomicUsize = AtomicUsize::new(0);

/// A free local TCP port (for a process the test starts).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Where a `hemotwin serve` on `port` started by a test writes the admin key of its first
/// start: its `--admin-key-file`, so that the key never passes through the output.
fn admin_key_path(port: u16) -> std::path::PathBuf {
    std::env::temp_dir().join(format!("hemotwin-test-{}-{port}.key", std::process::id()))
}

/// The `--admin-key-file` arguments of a `hemotwin serve` on `port`, its file removed
/// first so that each start finds it new.
pub fn admin_key_args(port: u16) -> [std::ffi::OsString; 2] {
    let path = admin_key_path(port);
    let _ = std::fs::remove_file(&path);
    ["--admin-key-file".into(), path.into()]
}

/// Read a started `hemotwin serve`'s standard output (piped) up to its "listening on"
/// line and return the admin key if this start created one (in the file of
/// [`admin_key_args`] for `port`); the rest of the output is drained on a thread, so the
/// server never blocks on a full pipe.
pub fn await_listening(child: &mut std::process::Child, port: u16) -> Option<String> {
    use std::io::BufRead;
    let stdout = child.stdout.take().expect("stdout piped");
    let mut lines = std::io::BufReader::new(stdout).lines();
    for line in lines.by_ref() {
        let line = line.unwrap();
        assert!(!line.contains("ht_"), "a key in the output: {line}");
        if line.contains("listening on") {
            break;
        }
    }
    std::thread::spawn(move || for _ in lines {});
    let key = std::fs::read_to_string(admin_key_path(port)).ok()?;
    Some(key.trim_end().to_string())
}

/// A `hemotwin serve` a test started: its process (killed when this is dropped, so a
/// failing test leaves no server behind), its base URL and the admin key its first start
/// wrote.
pub struct ServeProcess {
    pub child: std::process::Child,
    pub base: String,
    pub key: Option<String>,
}

impl Drop for ServeProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Start the release binary's `hemotwin serve` on `database_url` with `flags` on a free
/// port, and wait for its "listening" line.
pub fn serve_process(database_url: &str, flags: &[&str]) -> ServeProcess {
    let port = free_port();
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_hemotwin"))
        .args(["serve", "--addr", &format!("127.0.0.1:{port}")])
        .args(["--database-url", database_url])
        .args(flags)
        .args(admin_key_args(port))
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let key = await_listening(&mut child, port);
    ServeProcess {
        child,
        base: format!("http://127.0.0.1:{port}"),
        key,
    }
}

/// Child processes that are killed when this goes out of scope, so that a failing test
/// leaves no server or worker running behind it.
pub struct KillOnDrop(pub Vec<std::process::Child>);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        for child in &mut self.0 {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// The OpenMetrics text a process at `base` (`http://host:port`) serves at `/metrics`.
pub async fn metrics_text(client: &reqwest::Client, base: &str) -> String {
    let answer = client.get(format!("{base}/metrics")).send().await.unwrap();
    answer.text().await.unwrap()
}

/// The status and JSON body (null if none) of an answer to `method path`, checked
/// against openapi.yaml ([`contract::check`]).
pub async fn read_checked(method: &str, path: &str, r: reqwest::Response) -> (StatusCode, Value) {
    let status = r.status();
    let content_type = r
        .headers()
        .get("content-type")
        .and_then(|v| v.to_str().ok())
        .map(str::to_string);
    let body = r.bytes().await.unwrap();
    contract::check(
        method,
        path,
        status.as_u16(),
        content_type.as_deref(),
        &body,
    );
    (status, serde_json::from_slice(&body).unwrap_or(Value::Null))
}

/// A running service and a client with its admin key.
pub struct TestApp {
    pub base: String,
    pub admin: String,
    pub database_url: String,
    pub client: reqwest::Client,
    pub running: Option<Running>,
    /// Whether the service runs its background worker (else jobs run in
    /// [`TestApp::wait_for_jobs`]).
    pub worker: bool,
}

/// The environment variable that moves the store-backed tests to PostgreSQL: the URL of
/// a server's admin database (`bash scripts/postgres.sh` starts one and prints it).
pub const POSTGRES_ENV: &str = "HEMOTWIN_TEST_POSTGRES";

/// A new empty scratch directory.
pub fn scratch_dir() -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!(
        "hemotwin-test-{}-{}",
        std::process::id(),
        APPS.fetch_add(1, Ordering::Relaxed)
    ));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The URL of a new empty database for one test: a SQLite file in `dir`, or, when
/// [`POSTGRES_ENV`] is set, a new database on that PostgreSQL server (named after this
/// process and the directory, so parallel tests never share one).
pub fn scratch_database(dir: &std::path::Path) -> String {
    let admin = match std::env::var(POSTGRES_ENV) {
        Ok(url) if !url.is_empty() => url,
        _ => return format!("sqlite://{}", dir.join("test.db").display()),
    };
    let name = dir
        .file_name()
        .unwrap()
        .to_string_lossy()
        .replace(|c: char| !c.is_ascii_alphanumeric(), "_");
    let (server, _) = admin.rsplit_once('/').expect("a URL ending in /database");
    let url = format!("{server}/{name}");
    // Its own runtime on its own thread: callers may be sync or inside a runtime.
    std::thread::scope(|scope| {
        scope
            .spawn(|| {
                tokio::runtime::Builder::new_current_thread()
                    .enable_all()
                    .build()
                    .unwrap()
                    .block_on(async {
                        use sqlx::{Connection, Executor};
                        let mut conn = sqlx::PgConnection::connect(&admin).await.unwrap();
                        conn.execute(sqlx::AssertSqlSafe(format!(
                            "DROP DATABASE IF EXISTS {name}"
                        )))
                        .await
                        .unwrap();
                        conn.execute(sqlx::AssertSqlSafe(format!("CREATE DATABASE {name}")))
                            .await
                            .unwrap();
                        conn.close().await.unwrap();
                    })
            })
            .join()
            .unwrap()
    });
    url
}

/// Whether the tests run on PostgreSQL ([`POSTGRES_ENV`]).
pub fn on_postgres() -> bool {
    std::env::var(POSTGRES_ENV).is_ok_and(|url| !url.is_empty())
}

/// The service's defaults on a new scratch database.
pub fn scratch_config() -> ServeConfig {
    let dir = scratch_dir();
    ServeConfig {
        addr: "127.0.0.1:0".parse().unwrap(),
        queue_limit: 1000,
        body_limit: 8 * 1024 * 1024,
        no_worker: false,
        write_rate: 1000.0,
        admin_key_file: None,
        audit_retention_days: 2190,
        // The tests' receivers listen on 127.0.0.1.
        webhooks: WebhookConfig {
            webhook_allow_private: true,
            ..WebhookConfig::default()
        },
        worker: WorkerConfig {
            database_url: scratch_database(&dir),
            worker_threads: Some(2),
            log_format: "text".into(),
            max_attempts: 3,
            job_time_limit: 600.0,
            job_lease: 60.0,
        },
    }
}

impl TestApp {
    /// [`TestApp::spawn`] with another body limit and queue bound.
    pub async fn spawn_with(body_limit: usize, queue_limit: i64) -> TestApp {
        TestApp::spawn_configured(body_limit, queue_limit, true).await
    }

    /// A service on a scratch database; `no_worker` leaves queued jobs queued.
    pub async fn spawn_configured(body_limit: usize, queue_limit: i64, no_worker: bool) -> TestApp {
        let mut config = scratch_config();
        config.body_limit = body_limit;
        config.queue_limit = queue_limit;
        config.no_worker = no_worker;
        TestApp::spawn_from(config, None).await
    }

    /// A service with `config`; `admin` is the admin key of an existing database.
    pub async fn spawn_from(config: ServeConfig, admin: Option<String>) -> TestApp {
        let running = start(&config, &FirstAdminKey::Returned, std::future::pending())
            .await
            .unwrap();
        TestApp {
            base: format!("http://{}", running.addr),
            admin: admin
                .or_else(|| running.first_admin_key.clone())
                .expect("a new database gets an admin key"),
            database_url: config.worker.database_url.clone(),
            client: reqwest::Client::new(),
            running: Some(running),
            worker: !config.no_worker,
        }
    }

    pub async fn spawn() -> TestApp {
        TestApp::spawn_with(8 * 1024 * 1024, 1000).await
    }

    pub async fn key(&self, role: Role) -> String {
        let pool = hemotwin::store::connect(&self.database_url).await.unwrap();
        hemotwin::store::keys::create(&pool, role, Some("test"))
            .await
            .unwrap()
    }

    /// GET `path` with the admin key: the status and the JSON body (null if none),
    /// checked against openapi.yaml ([`contract::check`]).
    pub async fn get(&self, path: &str) -> (StatusCode, Value) {
        let r = self
            .client
            .get(format!("{}{path}", self.base))
            .bearer_auth(&self.admin)
            .send()
            .await
            .unwrap();
        read_checked("GET", path, r).await
    }

    /// DELETE `path` with the admin key; the status.
    pub async fn delete(&self, path: &str) -> StatusCode {
        let r = self
            .client
            .delete(format!("{}{path}", self.base))
            .bearer_auth(&self.admin)
            .send()
            .await
            .unwrap();
        read_checked("DELETE", path, r).await.0
    }

    pub async fn post(&self, path: &str, body: &Value) -> (StatusCode, Value) {
        let r = self
            .client
            .post(format!("{}{path}", self.base))
            .bearer_auth(&self.admin)
            .json(body)
            .send()
            .await
            .unwrap();
        read_checked("POST", path, r).await
    }

    pub async fn participant(&self, external_id: &str) -> i64 {
        let (status, p) = self
            .post(
                "/v1/participants",
                &json!({"external_id": external_id, "sex": "male", "birth_year": 1966, "height_cm": 178}),
            )
            .await;
        assert_eq!(status, StatusCode::CREATED, "{p}");
        p["id"].as_i64().unwrap()
    }

    /// Counts of the participant's measurements and of all jobs.
    pub async fn stored(&self, participant: i64) -> (usize, usize) {
        let (_, m) = self
            .get(&format!("/v1/participants/{participant}/measurements"))
            .await;
        let (_, j) = self.get("/v1/jobs?limit=500").await;
        (
            m["items"].as_array().unwrap().len(),
            j["items"].as_array().unwrap().len(),
        )
    }

    /// The jobs `ids` once finished. Without a background worker the queue is run to
    /// its end here first, so they are finished when read; with one, this polls.
    pub async fn wait_for_jobs(&self, ids: &[i64]) -> Vec<Value> {
        if !self.worker {
            self.running.as_ref().unwrap().drain().await.unwrap();
        }
        let deadline = Instant::now() + Duration::from_secs(300);
        loop {
            let mut jobs = Vec::new();
            for id in ids {
                jobs.push(self.get(&format!("/v1/jobs/{id}")).await.1);
            }
            if jobs.iter().all(|j| {
                matches!(
                    j["state"].as_str(),
                    Some("succeeded" | "failed" | "cancelled")
                )
            }) {
                return jobs;
            }
            assert!(
                self.worker && Instant::now() < deadline,
                "jobs did not finish: {jobs:?}"
            );
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }

    pub async fn stop(mut self) {
        if let Some(r) = self.running.take() {
            r.shutdown().await.unwrap();
        }
    }
}

pub fn truth() -> Params {
    Params {
        r_mv: 0.02,
        e_min: 0.055,
        ..Params::PAPER1_TRUE
    }
}

/// A visit made by the closed-loop model from `params`, as a platform would upload it.
pub fn visit(params: &Params, measured_on: &str) -> Value {
    noisy_visit(params, measured_on, Noise::NONE)
}

/// [`visit`] fitted with the open loop only (one quick job).
pub fn open_loop_visit(measured_on: &str) -> Value {
    let mut body = visit(&truth(), measured_on);
    body["models"] = json!(["open"]);
    body
}

/// [`visit`] with noise on the waveforms and cuff values.
pub fn noisy_visit(params: &Params, measured_on: &str, noise: Noise) -> Value {
    let m = synthetic_measurement(Circulation::Closed, params, 100, noise, 178.0, 80.0).unwrap();
    let fs = m.pressure.len() as f64 / m.period;
    let mut body = json!({
        "measured_on": measured_on,
        "weight_kg": 80.0,
        "sbp": m.sbp, "dbp": m.dbp, "bp_source": "abpm_awake",
        "sv": m.sv, "sv_source": "4d",
        "pressure": {"kind": "finger", "samples": m.pressure, "sampling_rate_hz": fs},
        "flow": {"samples": m.flow, "sampling_rate_hz": fs},
    });
    // Synthetic cuff values are exact up to the noise added: say so (noiseless ones keep
    // the defaults of their source; an error of zero is refused).
    if noise.sd > 0.0 {
        body["sbp_sd"] = json!(noise.sd * m.sbp);
        body["dbp_sd"] = json!(noise.sd * m.dbp);
        body["sv_sd"] = json!(noise.sd * m.sv);
    }
    body
}

/// `visit` (a JSON upload such as [`visit`]'s) as a FHIR R4 `Bundle`: a blood-pressure panel,
/// the stroke volume, the weight and the two waveforms, for participant `subject`;
/// pressure in kPa and flow in L/min, so that the units are converted.
pub fn fhir_bundle_of(visit: &Value, subject: &str) -> Value {
    let kpa = 7.500_615_758_456_563;
    let period_ms = 1000.0 / visit["pressure"]["sampling_rate_hz"].as_f64().unwrap();
    let data = |samples: &Value, scale: f64| {
        samples
            .as_array()
            .unwrap()
            .iter()
            .map(|v| format!("{}", v.as_f64().unwrap() / scale))
            .collect::<Vec<_>>()
            .join(" ")
    };
    let ucum = |value: f64, code: &str| json!({"value": value, "unit": code, "system": "http://unitsofmeasure.org", "code": code});
    let loinc = |code: &str| json!({"coding": [{"system": "http://loinc.org", "code": code}]});
    let ours =
        |code: &str| json!({"coding": [{"system": "urn:hemotwin:fhir:observation", "code": code}]});
    let observation = |code: Value, value: (&str, Value)| {
        let mut o = json!({
            "resourceType": "Observation", "status": "final", "code": code,
            "subject": {"identifier": {"system": "urn:hemotwin:participant", "value": subject}},
            "effectiveDateTime": visit["measured_on"],
        });
        o[value.0] = value.1;
        json!({"resource": o})
    };
    let sampled = |samples: &Value, scale: f64, unit: &str| {
        json!({"origin": ucum(0.0, unit), "period": period_ms, "dimensions": 1,
               "data": data(samples, scale)})
    };
    let mut panel = observation(loinc("85354-9"), ("status", json!("final")));
    panel["resource"]["component"] = json!([
        {"code": loinc("8480-6"), "valueQuantity": ucum(visit["sbp"].as_f64().unwrap(), "mm[Hg]")},
        {"code": loinc("8462-4"), "valueQuantity": ucum(visit["dbp"].as_f64().unwrap(), "mm[Hg]")},
    ]);
    json!({
        "resourceType": "Bundle", "type": "collection",
        "entry": [
            panel,
            observation(ours("stroke-volume"), ("valueQuantity", ucum(visit["sv"].as_f64().unwrap(), "mL"))),
            observation(loinc("29463-7"), ("valueQuantity", ucum(visit["weight_kg"].as_f64().unwrap(), "kg"))),
            observation(ours("pressure-waveform"),
                        ("valueSampledData", sampled(&visit["pressure"]["samples"], kpa, "kPa"))),
            observation(ours("flow-waveform"),
                        ("valueSampledData", sampled(&visit["flow"]["samples"], 1000.0 / 60.0, "L/min"))),
        ]
    })
}

pub fn job_ids(measurement: &Value) -> Vec<i64> {
    measurement["jobs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|j| j["id"].as_i64().unwrap())
        .collect()
}

/// Equal JSON up to the last digits of numbers (a report read back from its JSON can
/// differ from the one in memory by an ulp).
pub fn assert_json_close(a: &Value, b: &Value, path: &str) {
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => {
            let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
            assert!(
                (x - y).abs() <= 1e-12 * x.abs().max(y.abs()),
                "{path}: {x} vs {y}"
            );
        }
        (Value::Array(x), Value::Array(y)) => {
            assert_eq!(x.len(), y.len(), "{path}");
            for (i, (x, y)) in x.iter().zip(y).enumerate() {
                assert_json_close(x, y, &format!("{path}[{i}]"));
            }
        }
        (Value::Object(x), Value::Object(y)) => {
            assert_eq!(
                x.keys().collect::<Vec<_>>(),
                y.keys().collect::<Vec<_>>(),
                "{path}"
            );
            for (k, v) in x {
                assert_json_close(v, &y[k], &format!("{path}.{k}"));
            }
        }
        _ => assert_eq!(a, b, "{path}"),
    }
}
