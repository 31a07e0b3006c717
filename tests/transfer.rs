//! `hemotwin export` / `hemotwin import`: a SQLite store (the embedded default) moved
//! into a new store (PostgreSQL when HEMOTWIN_TEST_POSTGRES is set, else another
//! SQLite file) and exported again gives the same file byte for byte; the moved store
//! answers as the old one did, keys and idempotency records included, and new rows get
//! new ids. A refused line leaves the new store empty; a non-empty store is refused.

mod common;

use common::{TestApp, job_ids, noisy_visit, open_loop_visit, scratch_config, truth};
use hemotwin::fit::Noise;
use reqwest::StatusCode;
use serde_json::{Value, json};
use std::path::Path;
use std::process::Command;

fn hemotwin(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_hemotwin"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn export(url: &str, file: &Path) -> String {
    let (ok, _, err) = hemotwin(&[
        "export",
        "--database-url",
        url,
        "--output",
        file.to_str().unwrap(),
    ]);
    assert!(ok, "export failed: {err}");
    std::fs::read_to_string(file).unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_store_moved_by_export_and_import_answers_as_before() {
    // The source: a SQLite store with fits, a profile, an analysis, keys and an
    // idempotency record.
    let dir = common::scratch_dir();
    let mut config = scratch_config();
    config.no_worker = true;
    config.worker.database_url = format!("sqlite://{}", dir.join("source.db").display());
    let source_url = config.worker.database_url.clone();
    let app = TestApp::spawn_from(config, None).await;
    let reader = app.key(hemotwin::store::keys::Role::Read).await;
    let (status, site) = app
        .post(
            "/v1/keys",
            &json!({"role": "read", "cohorts": ["elsewhere"]}),
        )
        .await;
    assert_eq!(status, StatusCode::CREATED, "{site}");
    let site = site["token"].as_str().unwrap().to_string();
    let id = app.participant("P-move").await;
    let upload = |body: Value, key: &'static str| {
        app.client
            .post(format!("{}/v1/participants/{id}/measurements", app.base))
            .bearer_auth(&app.admin)
            .header("Idempotency-Key", key)
            .json(&body)
            .send()
    };
    let first = upload(open_loop_visit("2026-01-05"), "visit-1")
        .await
        .unwrap();
    assert_eq!(first.status(), StatusCode::CREATED);
    let first: Value = first.json().await.unwrap();
    let mut second = noisy_visit(&truth(), "2026-02-05", Noise { sd: 0.01, seed: 3 });
    second["models"] = json!(["open"]);
    let second: Value = upload(second, "visit-2")
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let jobs = [job_ids(&first), job_ids(&second)].concat();
    let done = app.wait_for_jobs(&jobs).await;
    let fit = done[0]["fit"].as_str().unwrap().to_string();
    let (status, profile) = app.post(&format!("{fit}/profiles"), &json!({})).await;
    assert_eq!(status, StatusCode::ACCEPTED, "{profile}");
    let (status, posterior) = app
        .post(
            &format!("{fit}/posterior"),
            &json!({"chains": 2, "warmup": 20, "draws": 20}),
        )
        .await;
    assert_eq!(status, StatusCode::ACCEPTED, "{posterior}");
    let (status, analysis) = app
        .post(
            "/v1/analyses/sensitivity",
            &json!({"fit_id": fit.rsplit('/').next().unwrap().parse::<i64>().unwrap(),
                    "samples": 16, "bootstrap": 10}),
        )
        .await;
    assert_eq!(status, StatusCode::ACCEPTED, "{analysis}");
    app.wait_for_jobs(&[
        profile["id"].as_i64().unwrap(),
        posterior["id"].as_i64().unwrap(),
        analysis["id"].as_i64().unwrap(),
    ])
    .await;
    let views = [
        format!("/v1/participants/{id}/history"),
        format!("/v1/participants/{id}/changes"),
        format!("{fit}/profiles"),
        format!("{fit}/posterior"),
        format!("/v1/analyses/{}", analysis["id"]),
        "/v1/jobs?limit=100".to_string(),
        format!("/v1/participants/{id}/measurements"),
    ];
    let mut before = Vec::new();
    for view in &views {
        let (status, body) = app.get(view).await;
        assert_eq!(status, StatusCode::OK, "{view}: {body}");
        before.push(body);
    }
    let admin = app.admin.clone();
    app.stop().await;

    // Move it.
    let exported = export(&source_url, &dir.join("source.jsonl"));
    let lines: Vec<&str> = exported.lines().collect();
    assert_eq!(lines[0], r#"{"hemotwin_export":1,"schema":16}"#);
    for table in [
        "participants",
        "measurements",
        "jobs",
        "fits",
        "profiles",
        "posteriors",
        "analyses",
        "api_keys",
        "api_key_cohorts",
        "idempotency_keys",
        "audit_events",
    ] {
        assert!(
            lines
                .iter()
                .any(|l| l.starts_with(r#"{"row":"#)
                    && l.ends_with(&format!(r#""table":"{table}"}}"#))),
            "no {table} row in the export"
        );
    }
    let target_url = common::scratch_database(&common::scratch_dir());
    let file = dir.join("source.jsonl");
    let (ok, out, err) = hemotwin(&[
        "import",
        "--database-url",
        &target_url,
        "--input",
        file.to_str().unwrap(),
    ]);
    assert!(ok, "import failed: {err}");
    assert!(
        out.contains("1 participants, 2 measurements, 5 jobs, 2 fits, 1 profiles, 1 posteriors"),
        "{out}"
    );
    assert_eq!(
        export(&target_url, &dir.join("target.jsonl")),
        exported,
        "the moved store exports to the same file"
    );

    // The moved store answers as before, to the same keys.
    let mut config = scratch_config();
    config.no_worker = true;
    config.worker.database_url = target_url.clone();
    let app = TestApp::spawn_from(config, Some(admin)).await;
    for (view, old) in views.iter().zip(&before) {
        let (status, body) = app.get(view).await;
        assert_eq!(status, StatusCode::OK, "{view}: {body}");
        assert_eq!(&body, old, "{view}");
    }
    let r = app
        .client
        .get(format!("{}/v1/participants/{id}", app.base))
        .bearer_auth(&reader)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::OK, "the read key moved too");
    let r = app
        .client
        .get(format!("{}/v1/participants/{id}", app.base))
        .bearer_auth(&site)
        .send()
        .await
        .unwrap();
    assert_eq!(
        r.status(),
        StatusCode::NOT_FOUND,
        "the site key moved with its scope"
    );
    let replay = app
        .client
        .post(format!("{}/v1/participants/{id}/measurements", app.base))
        .bearer_auth(&app.admin)
        .header("Idempotency-Key", "visit-1")
        .json(&open_loop_visit("2026-01-05"))
        .send()
        .await
        .unwrap();
    assert_eq!(replay.status(), StatusCode::CREATED);
    assert!(replay.headers().contains_key("idempotent-replayed"));
    let replayed: Value = replay.json().await.unwrap();
    assert_eq!(
        replayed["id"], first["id"],
        "a retry after the move gets its first result"
    );
    // New rows get ids after the moved ones (PostgreSQL's identities moved on).
    let newcomer = app.participant("P-new").await;
    assert!(newcomer > id, "{newcomer} after {id}");
    let (status, m) = app
        .post(
            &format!("/v1/participants/{newcomer}/measurements"),
            &open_loop_visit("2026-03-01"),
        )
        .await;
    assert_eq!(status, StatusCode::CREATED, "{m}");
    assert!(m["id"].as_i64() > second["id"].as_i64(), "{m}");
    assert!(job_ids(&m)[0] > *jobs.iter().max().unwrap());
    app.stop().await;

    // Importing again into the now non-empty store is refused, and changes nothing.
    let (ok, _, err) = hemotwin(&[
        "import",
        "--database-url",
        &target_url,
        "--input",
        file.to_str().unwrap(),
    ]);
    assert!(!ok);
    assert!(err.contains("not empty"), "{err}");

    // A bad line anywhere leaves a new store as empty as it was.
    let mut broken: Vec<String> = lines.iter().map(|l| l.to_string()).collect();
    // The last row with a job id (an analysis), far down the file.
    let last = broken
        .iter()
        .rposition(|l| l.contains(r#""job_id":"#))
        .unwrap();
    broken[last] = broken[last].replace(r#""job_id":"#, r#""job_id":"seven","x":"#);
    let broken_file = dir.join("broken.jsonl");
    std::fs::write(&broken_file, broken.join("\n")).unwrap();
    let empty_url = common::scratch_database(&common::scratch_dir());
    let (ok, _, err) = hemotwin(&[
        "import",
        "--database-url",
        &empty_url,
        "--input",
        broken_file.to_str().unwrap(),
    ]);
    assert!(!ok);
    assert!(err.contains(&format!("line {}", last + 1)), "{err}");
    let pool = hemotwin::store::connect(&empty_url).await.unwrap();
    for table in ["participants", "measurements", "jobs", "fits", "api_keys"] {
        let n: i64 =
            sqlx::query_scalar(sqlx::AssertSqlSafe(format!("SELECT COUNT(*) FROM {table}")))
                .fetch_one(&pool)
                .await
                .unwrap();
        assert_eq!(n, 0, "{table} after a refused import");
    }
}

/// The export names every column of every table, in both dialects: a migration that
/// adds one without teaching the export fails here (and the export refuses to run).
#[tokio::test]
async fn the_export_knows_every_column_of_the_schema() {
    let url = common::scratch_database(&common::scratch_dir());
    let pool = hemotwin::store::connect(&url).await.unwrap();
    let tables: Vec<String> = match hemotwin::store::Dialect::of(&pool) {
        hemotwin::store::Dialect::Sqlite => sqlx::query_scalar(
            "SELECT name FROM sqlite_master WHERE type = 'table'
             AND name NOT LIKE 'sqlite_%' AND name NOT LIKE '_sqlx%'",
        ),
        hemotwin::store::Dialect::Postgres => sqlx::query_scalar(
            "SELECT CAST(table_name AS TEXT) FROM information_schema.tables
             WHERE table_schema = current_schema() AND table_name NOT LIKE '_sqlx%'",
        ),
    }
    .fetch_all(&pool)
    .await
    .unwrap();
    let exported: std::collections::BTreeSet<&str> = hemotwin::store::transfer::TABLES
        .iter()
        .map(|t| t.name)
        .collect();
    let present: std::collections::BTreeSet<&str> = tables.iter().map(String::as_str).collect();
    assert_eq!(exported, present, "tables");
    for table in hemotwin::store::transfer::TABLES {
        let mut found = hemotwin::store::transfer::columns_in_database(&pool, table.name)
            .await
            .unwrap();
        let mut known: Vec<String> = table.columns.iter().map(|(c, _)| c.to_string()).collect();
        found.sort();
        known.sort();
        assert_eq!(found, known, "{}", table.name);
    }
}
