//! Keys, roles, rate limits, the documented routes and rules, ETags, metrics.

use crate::prelude::*;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn requests_without_a_valid_key_or_with_too_weak_a_role_are_refused() {
    let app = TestApp::spawn().await;
    let read = app.key(Role::Read).await;
    let url = format!("{}/v1/participants", app.base);
    let body =
        json!({"external_id": "P-auth", "sex": "other", "birth_year": 1980, "height_cm": 170});
    let r = app.client.get(&url).send().await.unwrap();
    assert_eq!(r.status(), StatusCode::UNAUTHORIZED);
    assert_eq!(r.headers()["content-type"], "application/problem+json");
    let r = app
        .client
        .get(&url)
        .bearer_auth("ht_wrong")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::UNAUTHORIZED);
    let r = app
        .client
        .post(&url)
        .bearer_auth(&read)
        .json(&body)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::FORBIDDEN);
    let r = app
        .client
        .get(&url)
        .bearer_auth(&read)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::OK);
    let (_, list) = app.get("/v1/participants").await;
    assert_eq!(
        list["items"].as_array().unwrap().len(),
        0,
        "the refused POST stored nothing"
    );
    // Health and metrics need no key.
    for path in ["/healthz", "/readyz", "/metrics", "/openapi.yaml"] {
        let r = app
            .client
            .get(format!("{}{path}", app.base))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), StatusCode::OK, "{path}");
    }
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn single_resources_carry_etags_and_lists_filter_by_update_time() {
    let app = TestApp::spawn().await;
    let id = app.participant("P-etag").await;
    let url = format!("{}/v1/participants/{id}", app.base);
    let r = app
        .client
        .get(&url)
        .bearer_auth(&app.admin)
        .send()
        .await
        .unwrap();
    let etag = r.headers()["etag"].to_str().unwrap().to_string();
    let r = app
        .client
        .get(&url)
        .bearer_auth(&app.admin)
        .header("if-none-match", &etag)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::NOT_MODIFIED);
    let (status, p) = app
        .post(
            "/v1/participants",
            &json!({"external_id": "P-etag", "sex": "male", "birth_year": 1966, "height_cm": 178}),
        )
        .await;
    assert_eq!(status, StatusCode::CONFLICT, "{p}");
    let (_, all) = app
        .get("/v1/participants?updated_since=2999-01-01T00:00:00Z")
        .await;
    assert_eq!(all["items"].as_array().unwrap().len(), 0);
    let (_, all) = app
        .get("/v1/participants?updated_since=2000-01-01T00:00:00Z")
        .await;
    assert_eq!(all["items"].as_array().unwrap().len(), 1);
    let (status, _) = app.get("/v1/participants?updated_since=yesterday").await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
    let (status, _) = app.get("/v1/participants/999").await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_route_is_documented_and_every_documented_route_is_served() {
    let mut documented = contract::operations();
    let mut routed: Vec<(String, String)> = hemotwin::api::ROUTES
        .iter()
        .map(|(m, p)| (m.to_string(), p.to_string()))
        .collect();
    documented.sort();
    routed.sort();
    assert_eq!(documented, routed, "openapi.yaml and the router differ");
    let app = TestApp::spawn().await;
    for (method, path) in &routed {
        let url = format!("{}{}", app.base, path.replace("{id}", "424242"));
        let m = reqwest::Method::from_bytes(method.to_uppercase().as_bytes()).unwrap();
        let r = app
            .client
            .request(m, &url)
            .bearer_auth(&app.admin)
            .header("content-type", "application/json")
            .body("{}")
            .send()
            .await
            .unwrap();
        let problem = r
            .headers()
            .get("content-type")
            .is_some_and(|c| c == "application/problem+json");
        assert_ne!(
            r.status(),
            StatusCode::METHOD_NOT_ALLOWED,
            "{method} {path} is not routed"
        );
        assert!(
            r.status() != StatusCode::NOT_FOUND || problem,
            "{method} {path} is not routed (bare 404)"
        );
    }
    // A method the document does not list is not served.
    let r = app
        .client
        .put(format!("{}/v1/participants", app.base))
        .bearer_auth(&app.admin)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::METHOD_NOT_ALLOWED);
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn keys_are_created_listed_used_and_revoked_at_once() {
    let app = TestApp::spawn().await;
    let (status, created) = app
        .post("/v1/keys", &json!({"role": "read", "label": "dashboard"}))
        .await;
    assert_eq!(status, StatusCode::CREATED, "{created}");
    let token = created["token"].as_str().unwrap().to_string();
    let id = created["id"].as_i64().unwrap();
    assert_eq!(created["role"], "read");
    assert!(created["last_used_at"].is_null());
    let get = |key: String| {
        let (client, base) = (app.client.clone(), app.base.clone());
        async move {
            client
                .get(format!("{base}/v1/participants"))
                .bearer_auth(key)
                .send()
                .await
                .unwrap()
                .status()
        }
    };
    assert_eq!(get(token.clone()).await, StatusCode::OK);
    let (_, list) = app.get("/v1/keys").await;
    let listed = list["items"]
        .as_array()
        .unwrap()
        .iter()
        .find(|k| k["id"] == id)
        .unwrap()
        .clone();
    assert_eq!(listed["label"], "dashboard");
    assert!(listed["last_used_at"].is_string(), "{listed}");
    assert!(listed.get("token").is_none() && listed.get("hash").is_none());
    let r = app
        .client
        .delete(format!("{}/v1/keys/{id}", app.base))
        .bearer_auth(&app.admin)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::OK);
    let revoked: Value = r.json().await.unwrap();
    assert!(revoked["revoked_at"].is_string(), "{revoked}");
    assert_eq!(
        get(token).await,
        StatusCode::UNAUTHORIZED,
        "revoked at once"
    );
    // The only admin key cannot be revoked: nobody could manage keys after it.
    let (_, list) = app.get("/v1/keys").await;
    let admin_id = list["items"]
        .as_array()
        .unwrap()
        .iter()
        .find(|k| k["role"] == "admin")
        .unwrap()["id"]
        .as_i64()
        .unwrap();
    let r = app
        .client
        .delete(format!("{}/v1/keys/{admin_id}", app.base))
        .bearer_auth(&app.admin)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::CONFLICT);
    let (status, bad) = app.post("/v1/keys", &json!({"role": "root"})).await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{bad}");
    app.stop().await;
}

/// A handler that panics answers 500 problem+json through the API's own layer, and the
/// server goes on serving.
/// The first admin key goes to a new file of mode 0600 before it is stored, or is not
/// created at all: it is never left where a log collector would find it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_first_admin_key_is_written_to_a_private_new_file_or_not_created() {
    use hemotwin::server::{FirstAdminKey, start};
    let client = reqwest::Client::new();
    let config = scratch_config();
    let path = scratch_dir().join("admin.key");
    let first = FirstAdminKey::File(path.clone());
    let running = start(&config, &first, std::future::pending())
        .await
        .unwrap();
    assert_eq!(
        running.first_admin_key, None,
        "the key is in the file, not returned"
    );
    let key = std::fs::read_to_string(&path).unwrap();
    let key = key.trim_end();
    assert!(key.starts_with("ht_"), "{key}");
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(&path).unwrap().permissions().mode();
        assert_eq!(mode & 0o777, 0o600);
    }
    let keys = client
        .get(format!("http://{}/v1/keys", running.addr))
        .bearer_auth(key)
        .send()
        .await
        .unwrap();
    assert_eq!(
        keys.status(),
        StatusCode::OK,
        "the key in the file is an admin key"
    );
    running.shutdown().await.unwrap();
    // A restart on the same store leaves the file as it is and creates no key.
    let running = start(&config, &first, std::future::pending())
        .await
        .unwrap();
    running.shutdown().await.unwrap();
    assert_eq!(std::fs::read_to_string(&path).unwrap().trim_end(), key);
    let pool = hemotwin::store::connect(&config.worker.database_url)
        .await
        .unwrap();
    assert_eq!(hemotwin::store::keys::list(&pool).await.unwrap().len(), 1);

    // A new store whose key file exists already: refused, and no key stored.
    let fresh = scratch_config();
    let error = start(&fresh, &first, std::future::pending())
        .await
        .err()
        .expect("an existing key file is refused");
    assert!(
        format!("{error:#}").contains("cannot write the admin key"),
        "{error:#}"
    );
    let pool = hemotwin::store::connect(&fresh.worker.database_url)
        .await
        .unwrap();
    assert!(!hemotwin::store::keys::any_exist(&pool).await.unwrap());

    // Standard output not a terminal and no file: no key is created.
    let fresh = scratch_config();
    let none = FirstAdminKey::for_serve(&fresh, false);
    assert_eq!(none, FirstAdminKey::NotCreated);
    let running = start(&fresh, &none, std::future::pending()).await.unwrap();
    assert_eq!(running.first_admin_key, None);
    running.shutdown().await.unwrap();
    let pool = hemotwin::store::connect(&fresh.worker.database_url)
        .await
        .unwrap();
    assert!(!hemotwin::store::keys::any_exist(&pool).await.unwrap());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_panicking_handler_gets_a_500_problem_not_a_reset_connection() {
    let app = hemotwin::api::catch_panics(axum::Router::new().route(
        "/boom",
        axum::routing::get(|| async {
            if std::hint::black_box(true) {
                panic!("boom");
            }
            "unreachable"
        }),
    ));
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    tokio::spawn(async move { axum::serve(listener, app).await });
    let client = reqwest::Client::new();
    for _ in 0..2 {
        let r = client
            .get(format!("http://{addr}/boom"))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), StatusCode::INTERNAL_SERVER_ERROR);
        assert_eq!(
            r.headers()["content-type"],
            "application/problem+json",
            "{:?}",
            r.headers()
        );
        let problem: Value = r.json().await.unwrap();
        assert_eq!(problem["status"], 500, "{problem}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn writes_past_a_keys_rate_get_429_with_retry_after_and_other_keys_go_on() {
    let mut config = scratch_config();
    config.write_rate = 0.5; // a burst of one, then one write every two seconds
    config.no_worker = true;
    let app = TestApp::spawn_from(config, None).await;
    let other = app.key(Role::Write).await;
    let post = |key: String, external_id: &str| {
        let (client, base) = (app.client.clone(), app.base.clone());
        let body = json!({"external_id": external_id, "sex": "female", "birth_year": 1970, "height_cm": 170});
        async move {
            client
                .post(format!("{base}/v1/participants"))
                .bearer_auth(key)
                .json(&body)
                .send()
                .await
                .unwrap()
        }
    };
    assert_eq!(
        post(app.admin.clone(), "P-1").await.status(),
        StatusCode::CREATED
    );
    let r = post(app.admin.clone(), "P-2").await;
    assert_eq!(r.status(), StatusCode::TOO_MANY_REQUESTS);
    let after: u64 = r.headers()["retry-after"]
        .to_str()
        .unwrap()
        .parse()
        .unwrap();
    assert!((1..=2).contains(&after), "Retry-After {after}");
    let problem: Value = r.json().await.unwrap();
    assert!(
        problem["detail"]
            .as_str()
            .unwrap()
            .contains("nothing was stored")
    );
    // Reads are not limited, and another key has its own bucket.
    let (status, list) = app.get("/v1/participants").await;
    assert_eq!(status, StatusCode::OK);
    assert_eq!(
        list["items"].as_array().unwrap().len(),
        1,
        "the refused write stored nothing"
    );
    assert_eq!(post(other, "P-3").await.status(), StatusCode::CREATED);
    app.stop().await;
}

/// The request rules openapi.yaml states are the ones the server enforces (the contract
/// check fuzzes them; these are the cases it found).
#[tokio::test]
async fn requests_are_judged_by_the_rules_openapi_states() {
    let app = TestApp::spawn_configured(8 * 1024 * 1024, 1000, true).await;
    // JSON Schema calls 1968.0 an integer.
    let (status, p) = app
        .post(
            "/v1/participants",
            &json!({"external_id": "R-1", "sex": "male", "birth_year": 1968.0, "height_cm": 180}),
        )
        .await;
    assert_eq!(status, StatusCode::CREATED, "{p}");
    assert_eq!(p["birth_year"], 1968);
    let (status, _) = app
        .post(
            "/v1/participants",
            &json!({"external_id": "R-2", "sex": "male", "birth_year": 1968.5, "height_cm": 180}),
        )
        .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
    // A patch may leave a field out but not send it as null (only cohort clears).
    let patch = |body: Value| {
        app.client
            .patch(format!("{}/v1/participants/{}", app.base, p["id"]))
            .bearer_auth(&app.admin)
            .json(&body)
            .send()
    };
    let r = patch(json!({"height_cm": null})).await.unwrap();
    assert_eq!(r.status(), StatusCode::UNPROCESSABLE_ENTITY);
    let r = patch(json!({"cohort": null, "birth_year": 1970.0}))
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::OK);
    // Cursors and times as documented.
    for query in [
        "after=-1",
        "updated_since=2026-13-01T00:00:00Z",
        "updated_since=2026-01-01T00:00:00ZZ",
        "updated_since=",
    ] {
        let (status, body) = app.get(&format!("/v1/participants?{query}")).await;
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{query}: {body}");
    }
    let (status, _) = app
        .get("/v1/participants?updated_since=2026-01-01T00:00:00.5Z")
        .await;
    assert_eq!(status, StatusCode::OK);
    let (status, _) = app.get("/v1/jobs?measurement_id=0").await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
    // Enumerated parameters are named when their value is not one of the names.
    for (path, field) in [
        ("/v1/jobs?state=done".to_string(), "state"),
        (
            format!("/v1/participants/{}/history?pressure_kind=radial", p["id"]),
            "pressure_kind",
        ),
        (
            format!("/v1/participants/{}/changes?model=two", p["id"]),
            "model",
        ),
    ] {
        let (status, body) = app.get(&path).await;
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{path}");
        assert_eq!(body["errors"][0]["field"], field, "{body}");
    }
    // Simulation: the documented box, also for values the open loop ignores; null is
    // not a value.
    let mut params = serde_json::to_value(Params::PAPER1_TRUE).unwrap();
    let (status, _) = app
        .post(
            "/v1/simulate",
            &json!({"model": "open", "params": params, "points": 50.0}),
        )
        .await;
    assert_eq!(status, StatusCode::OK);
    params["v_tot"] = json!(5000.0);
    let (status, body) = app
        .post("/v1/simulate", &json!({"model": "open", "params": params}))
        .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(body["errors"][0]["field"], "params.v_tot");
    params["v_tot"] = Value::Null;
    let (status, _) = app
        .post("/v1/simulate", &json!({"model": "open", "params": params}))
        .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
    // A measurement date must exist.
    let id = p["id"].as_i64().unwrap();
    let (status, body) = app
        .post(
            &format!("/v1/participants/{id}/measurements"),
            &open_loop_visit("2026-02-30"),
        )
        .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(body["errors"][0]["field"], "measured_on");
    app.stop().await;
}

/// `/metrics` carries request latency per route template and status class, queue wait
/// and run time per job kind and model, and the fit count, in OpenMetrics text.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn metrics_hold_latency_per_route_and_job_times_per_model() {
    let app = TestApp::spawn().await;
    let id = app.participant("P-metrics").await;
    let (_, m) = app
        .post(
            &format!("/v1/participants/{id}/measurements"),
            &open_loop_visit("2026-01-05"),
        )
        .await;
    app.wait_for_jobs(&job_ids(&m)).await;
    let (status, _) = app.get("/v1/participants/999999").await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    let r = app
        .client
        .get(format!("{}/metrics", app.base))
        .send()
        .await
        .unwrap();
    assert!(
        r.headers()[reqwest::header::CONTENT_TYPE]
            .to_str()
            .unwrap()
            .starts_with("application/openmetrics-text")
    );
    let text = r.text().await.unwrap();
    let value = |prefix: &str| -> f64 {
        text.lines()
            .find_map(|l| l.strip_prefix(prefix))
            .unwrap_or_else(|| panic!("no `{prefix}` in\n{text}"))
            .trim()
            .parse()
            .unwrap()
    };
    let route = |path: &str, status: &str| {
        format!(
            "hemotwin_http_request_duration_seconds_count{{method=\"{}\",route=\"{path}\",status=\"{status}\"}}",
            if path.ends_with("measurements") {
                "POST"
            } else {
                "GET"
            }
        )
    };
    assert_eq!(
        value(&route("/v1/participants/{id}/measurements", "2xx")),
        1.0
    );
    assert_eq!(value(&route("/v1/participants/{id}", "4xx")), 1.0);
    assert!(value(&route("/v1/jobs/{id}", "2xx")) >= 1.0);
    assert_eq!(
        value("hemotwin_job_queue_wait_seconds_count{kind=\"fit\",model=\"open\"}"),
        1.0
    );
    assert_eq!(
        value("hemotwin_job_run_seconds_count{kind=\"fit\",model=\"open\",outcome=\"succeeded\"}"),
        1.0
    );
    assert!(
        value("hemotwin_job_run_seconds_sum{kind=\"fit\",model=\"open\",outcome=\"succeeded\"}")
            > 0.0
    );
    assert_eq!(value("hemotwin_jobs_total{outcome=\"succeeded\"}"), 1.0);
    assert_eq!(value("hemotwin_fits_total"), 50.0);
    assert_eq!(value("hemotwin_queue_depth"), 0.0);
    app.stop().await;
}
