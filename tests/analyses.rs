//! The thesis' studies as service jobs: `POST /v1/analyses/sensitivity` and
//! `/v1/analyses/ssrm` queue a study that answers, once run, exactly what the library
//! computes for the set-up the service resolved; bad requests are refused with the field
//! at fault and nothing queued; analyses can be replayed, cancelled and deleted; and the
//! migration that made room for them keeps an existing database's jobs and cascades.

mod common;

use common::{TestApp, assert_json_close, job_ids, open_loop_visit};
use hemotwin::analysis::sensitivity::{SensitivitySetup, model_sensitivity};
use hemotwin::analysis::ssrm::{SsrmSetup, ssrm};
use reqwest::StatusCode;
use serde_json::{Value, json};

async fn jobs_of_kind(app: &TestApp, kind: &str) -> usize {
    let (status, page) = app.get(&format!("/v1/jobs?kind={kind}&limit=500")).await;
    assert_eq!(status, StatusCode::OK, "{page}");
    page["items"].as_array().unwrap().len()
}

#[tokio::test]
async fn a_sensitivity_job_reports_what_the_library_computes_for_its_resolved_setup() {
    let app = TestApp::spawn().await;
    let (status, queued) = app
        .post(
            "/v1/analyses/sensitivity",
            &json!({"model": "open", "samples": 64, "bootstrap": 20, "fixed": ["r_mv"]}),
        )
        .await;
    assert_eq!(status, StatusCode::ACCEPTED, "{queued}");
    let id = queued["id"].as_i64().unwrap();
    assert_eq!(queued["kind"], "sensitivity");
    assert_eq!(queued["state"], "queued");
    assert_eq!(queued["job"], format!("/v1/jobs/{id}").as_str());
    assert!(queued.get("report").is_none());
    // The open loop's parameters but the period and the fixed R_mv, ±10 % of paper 1's.
    let ranges = queued["setup"]["ranges"].as_array().unwrap();
    let names: Vec<&str> = ranges.iter().map(|r| r["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["c_ao", "e_max", "e_min", "r_sys", "t_peak", "z_ao"]);
    assert!((ranges[0]["lower"].as_f64().unwrap() - 1.13 * 0.9).abs() < 1e-12);

    let job = &app.wait_for_jobs(&[id]).await[0];
    assert_eq!(job["state"], "succeeded", "{job}");
    assert_eq!(job["analysis"], format!("/v1/analyses/{id}").as_str());
    assert_eq!(job["progress"]["simulations_planned"], 64 * 8);
    assert_eq!(job["progress"]["simulations_done"], 64 * 8);
    assert!(job.get("measurement_id").is_none());

    let (status, done) = app.get(&format!("/v1/analyses/{id}")).await;
    assert_eq!(status, StatusCode::OK, "{done}");
    assert_eq!(done["state"], "succeeded");
    let setup: SensitivitySetup = serde_json::from_value(done["setup"].clone()).unwrap();
    let direct = serde_json::to_value(
        model_sensitivity(&setup, &hemotwin::progress::Progress::none()).unwrap(),
    )
    .unwrap();
    assert_json_close(&done["report"], &direct, "report");
    // The picture is SSRM's only.
    let (status, _) = app.get(&format!("/v1/analyses/{id}/plot.svg")).await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    app.stop().await;
}

#[tokio::test]
async fn a_twin_study_varies_the_fits_free_parameters_and_goes_with_its_participant() {
    let app = TestApp::spawn().await;
    let participant = app.participant("twin-1").await;
    let (status, m) = app
        .post(
            &format!("/v1/participants/{participant}/measurements"),
            &open_loop_visit("2026-03-01"),
        )
        .await;
    assert_eq!(status, StatusCode::CREATED, "{m}");
    let fit_job = &app.wait_for_jobs(&job_ids(&m)).await[0];
    let fit_url = fit_job["fit"].as_str().unwrap();
    let fit_id: i64 = fit_url.rsplit('/').next().unwrap().parse().unwrap();
    let (_, fit) = app.get(fit_url).await;

    let (status, wrong) = app
        .post(
            "/v1/analyses/sensitivity",
            &json!({"fit_id": fit_id, "model": "closed"}),
        )
        .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{wrong}");
    assert_eq!(wrong["errors"][0]["field"], "model");

    let (status, queued) = app
        .post(
            "/v1/analyses/sensitivity",
            &json!({"fit_id": fit_id, "samples": 32, "bootstrap": 10}),
        )
        .await;
    assert_eq!(status, StatusCode::ACCEPTED, "{queued}");
    let id = queued["id"].as_i64().unwrap();
    assert_eq!(queued["fit"], fit_url);
    assert_eq!(queued["model"], "open");
    // Each free parameter of the fit varies, over its interval where it has one.
    let free: Vec<&Value> = fit["uncertainty"]["parameters"]
        .as_array()
        .unwrap()
        .iter()
        .collect();
    let ranges = queued["setup"]["ranges"].as_array().unwrap();
    assert_eq!(ranges.len(), free.len());
    for (r, u) in ranges.iter().zip(&free) {
        assert_eq!(r["name"], u["name"]);
        if r["basis"] == "interval" {
            let ci = u["ci95"].as_array().unwrap();
            assert!(r["lower"].as_f64().unwrap() >= ci[0].as_f64().unwrap() - 1e-12);
            assert!(r["upper"].as_f64().unwrap() <= ci[1].as_f64().unwrap() + 1e-12);
        }
    }
    assert!(
        ranges.iter().any(|r| r["basis"] == "interval"),
        "{ranges:?}"
    );
    let job = &app.wait_for_jobs(&[id]).await[0];
    assert_eq!(job["state"], "succeeded", "{job}");
    assert_eq!(job["measurement_id"], m["id"]);

    // Deleting the participant deletes the fit and the study of its twin.
    assert_eq!(
        app.delete(&format!("/v1/participants/{participant}")).await,
        StatusCode::NO_CONTENT
    );
    let (status, _) = app.get(&format!("/v1/analyses/{id}")).await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    app.stop().await;
}

#[tokio::test]
async fn an_ssrm_job_reports_what_the_library_computes_and_draws_it() {
    let app = TestApp::spawn().await;
    let (status, queued) = app
        .post("/v1/analyses/ssrm", &json!({"scenario": "I", "starts": 2}))
        .await;
    assert_eq!(status, StatusCode::ACCEPTED, "{queued}");
    let id = queued["id"].as_i64().unwrap();
    assert_eq!(queued["setup"]["scenario"], "I");
    assert_eq!(queued["setup"]["ranking"].as_array().unwrap().len(), 9);
    let job = &app.wait_for_jobs(&[id]).await[0];
    assert_eq!(job["state"], "succeeded", "{job}");
    assert_eq!(job["progress"]["fits_planned"], 18);
    let (_, done) = app.get(&format!("/v1/analyses/{id}")).await;
    let setup: SsrmSetup = serde_json::from_value(done["setup"].clone()).unwrap();
    let direct =
        serde_json::to_value(ssrm(&setup, &hemotwin::progress::Progress::none()).unwrap()).unwrap();
    assert_json_close(&done["report"], &direct, "report");
    assert_eq!(done["report"]["subsets"].as_array().unwrap().len(), 9);

    let r = app
        .client
        .get(format!("{}/v1/analyses/{id}/plot.svg", app.base))
        .bearer_auth(&app.admin)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::OK);
    assert_eq!(r.headers()["content-type"], "image/svg+xml");
    let source = r.text().await.unwrap();
    let doc = roxmltree::Document::parse(&source).unwrap();
    assert!(
        doc.descendants()
            .any(|n| n.tag_name().name() == "text" && n.text().is_some_and(|t| t.contains("v_tot"))),
        "the bars are labelled by parameter"
    );
    app.stop().await;
}

#[tokio::test]
async fn bad_analysis_requests_name_their_field_and_queue_nothing() {
    let app = TestApp::spawn().await;
    let cases = [
        ("/v1/analyses/sensitivity", json!({"samples": 8}), "samples"),
        // 10 000 × (9 + 2) simulations are more than a job runs.
        (
            "/v1/analyses/sensitivity",
            json!({"samples": 10000}),
            "samples",
        ),
        (
            "/v1/analyses/sensitivity",
            json!({"bootstrap": 1}),
            "bootstrap",
        ),
        ("/v1/analyses/sensitivity", json!({"spread": 1.5}), "spread"),
        (
            "/v1/analyses/sensitivity",
            json!({"ranges": {"r_sys": [2.0, 1.0]}}),
            "ranges.r_sys",
        ),
        (
            "/v1/analyses/sensitivity",
            json!({"ranges": {"r_sys": [0.1, 1.0]}}),
            "ranges.r_sys",
        ),
        (
            "/v1/analyses/sensitivity",
            json!({"ranges": {"period": [0.8, 0.9]}}),
            "ranges.period",
        ),
        (
            "/v1/analyses/sensitivity",
            json!({"model": "open", "fixed": ["v_tot"]}),
            "fixed",
        ),
        ("/v1/analyses/sensitivity", json!({"fit_id": 999}), "fit_id"),
        (
            "/v1/analyses/sensitivity",
            json!({"relative": true}),
            "relative",
        ),
        (
            "/v1/analyses/sensitivity",
            json!({"nominal": {"c_ao": 1.0, "e_max": 0.01, "e_min": 0.03, "r_mv": 0.006,
                   "r_sys": 1.1, "period": 0.85, "t_peak": 0.3, "z_ao": 0.03}, "model": "open"}),
            "nominal.e_min",
        ),
        ("/v1/analyses/ssrm", json!({"scenario": "XI"}), "scenario"),
        (
            "/v1/analyses/ssrm",
            json!({"scenario": "IV", "starts": 0}),
            "starts",
        ),
        (
            "/v1/analyses/ssrm",
            json!({"scenario": "IV", "ranking": ["v_tot", "v_tot"]}),
            "ranking",
        ),
        (
            "/v1/analyses/ssrm",
            json!({"scenario": "IV", "ranking": ["period"]}),
            "ranking",
        ),
    ];
    for (path, body, field) in cases {
        let (status, problem) = app.post(path, &body).await;
        assert_eq!(
            status,
            StatusCode::UNPROCESSABLE_ENTITY,
            "{body}: {problem}"
        );
        let fields: Vec<&str> = problem["errors"]
            .as_array()
            .unwrap()
            .iter()
            .map(|e| e["field"].as_str().unwrap())
            .collect();
        assert!(fields.contains(&field), "{body}: {problem}");
    }
    assert_eq!(jobs_of_kind(&app, "sensitivity").await, 0);
    assert_eq!(jobs_of_kind(&app, "ssrm").await, 0);
    app.stop().await;
}

#[tokio::test]
async fn analyses_are_replayed_by_key_cancelled_and_deleted() {
    let app = TestApp::spawn().await;
    let send = |key: &'static str| {
        app.client
            .post(format!("{}/v1/analyses/ssrm", app.base))
            .bearer_auth(&app.admin)
            .header("Idempotency-Key", key)
            .json(&json!({"scenario": "II", "starts": 3}))
            .send()
    };
    let first = send("ssrm-1").await.unwrap();
    assert_eq!(first.status(), StatusCode::ACCEPTED);
    let location = first.headers()["location"].to_str().unwrap().to_string();
    let again = send("ssrm-1").await.unwrap();
    assert_eq!(again.status(), StatusCode::ACCEPTED);
    assert_eq!(again.headers()["idempotent-replayed"], "true");
    assert_eq!(again.headers()["location"].to_str().unwrap(), location);
    assert_eq!(jobs_of_kind(&app, "ssrm").await, 1);

    // Deleting a queued analysis cancels it and removes it.
    let r = app
        .client
        .delete(format!("{}{location}", app.base))
        .bearer_auth(&app.admin)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::NO_CONTENT);
    let (status, _) = app.get(&location).await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    assert_eq!(jobs_of_kind(&app, "ssrm").await, 0);
    assert_eq!(app.running.as_ref().unwrap().drain().await.unwrap(), 0);
    // A job that is no analysis is not one here.
    let participant = app.participant("not-an-analysis").await;
    let (_, m) = app
        .post(
            &format!("/v1/participants/{participant}/measurements"),
            &open_loop_visit("2026-03-02"),
        )
        .await;
    let fit_job = job_ids(&m)[0];
    let (status, _) = app.get(&format!("/v1/analyses/{fit_job}")).await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    app.stop().await;
}

/// The rebuild of `jobs` (migration 10) on a database made by the migrations before it:
/// every job, fit and profile stays, and deleting a participant still removes them all.
#[tokio::test]
async fn the_jobs_rebuild_keeps_an_existing_databases_rows_and_cascades() {
    use sqlx::sqlite::{SqliteConnectOptions, SqlitePoolOptions};
    use std::str::FromStr;
    // SQLite's own history: PostgreSQL starts at the schema of migration 10.
    let url = format!(
        "sqlite://{}",
        common::scratch_dir().join("old.db").display()
    );
    let options = SqliteConnectOptions::from_str(&url)
        .unwrap()
        .create_if_missing(true)
        .foreign_keys(true);
    let pool = SqlitePoolOptions::new()
        .max_connections(2)
        .connect_with(options)
        .await
        .unwrap();
    let all = sqlx::migrate!("./migrations/sqlite");
    let mut before = sqlx::migrate!("./migrations/sqlite");
    before.migrations = all
        .migrations
        .iter()
        .filter(|m| m.version < 10)
        .cloned()
        .collect::<Vec<_>>()
        .into();
    before.run(&pool).await.unwrap();
    for sql in [
        "INSERT INTO participants (id, external_id, sex, birth_year, height_cm)
         VALUES (1, 'p', 'male', 1960, 180)",
        "INSERT INTO measurements (id, participant_id, pressure_kind, input, prepared)
         VALUES (1, 1, 'finger', '{}', '{}')",
        "INSERT INTO jobs (id, measurement_id, model, state, fits_planned)
         VALUES (1, 1, 'closed', 'succeeded', 50)",
        "INSERT INTO fits (id, job_id, measurement_id, model, result, tracking)
         VALUES (1, 1, 1, 'closed', '{}', '{}')",
        "INSERT INTO jobs (id, measurement_id, model, kind, fit_id, state, fits_planned)
         VALUES (2, 1, 'closed', 'profile', 1, 'succeeded', 40)",
        "INSERT INTO profiles (job_id, fit_id, result) VALUES (2, 1, '{}')",
    ] {
        sqlx::query(sql).execute(&pool).await.unwrap();
    }
    all.run(&pool).await.unwrap();
    let counts = || {
        let pool = pool.clone();
        async move {
            sqlx::query_as::<_, (i64, i64, i64)>(
                "SELECT (SELECT COUNT(*) FROM jobs), (SELECT COUNT(*) FROM fits),
                        (SELECT COUNT(*) FROM profiles)",
            )
            .fetch_one(&pool)
            .await
            .unwrap()
        }
    };
    assert_eq!(counts().await, (2, 1, 1));
    let violations: Vec<(String, i64)> = sqlx::query_as("PRAGMA foreign_key_check")
        .fetch_all(&pool)
        .await
        .unwrap()
        .into_iter()
        .map(|row: (String, i64, String, i64)| (row.0, row.1))
        .collect();
    assert!(violations.is_empty(), "{violations:?}");
    // An analysis needs its request; a fit job its measurement.
    assert!(
        sqlx::query("INSERT INTO jobs (model, kind, fits_planned) VALUES ('closed', 'ssrm', 1)")
            .execute(&pool)
            .await
            .is_err()
    );
    assert!(
        sqlx::query("INSERT INTO jobs (model, kind, fits_planned) VALUES ('closed', 'fit', 1)")
            .execute(&pool)
            .await
            .is_err()
    );
    sqlx::query("DELETE FROM participants WHERE id = 1")
        .execute(&pool)
        .await
        .unwrap();
    assert_eq!(counts().await, (0, 0, 0));
}
