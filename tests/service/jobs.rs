//! The queue: bounds, cancelling, failures, time limits, leases; profile and posterior jobs.

use crate::prelude::*;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_queue_answers_503_with_retry_after_and_stores_nothing() {
    let app = TestApp::spawn_with(8 * 1024 * 1024, 1).await;
    let id = app.participant("P-queue").await;
    let r = app
        .client
        .post(format!("{}/v1/participants/{id}/measurements", app.base))
        .bearer_auth(&app.admin)
        .json(&visit(&truth(), "2026-01-05"))
        .send()
        .await
        .unwrap();
    assert_eq!(
        r.status(),
        StatusCode::SERVICE_UNAVAILABLE,
        "two jobs exceed a queue of one"
    );
    assert!(r.headers().contains_key("retry-after"));
    assert_eq!(app.stored(id).await, (0, 0));
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_queued_job_can_be_cancelled_and_is_never_run() {
    let app = TestApp::spawn().await;
    let id = app.participant("P-cancel").await;
    let mut jobs = Vec::new();
    for day in ["2026-01-01", "2026-01-02", "2026-01-03"] {
        let (status, m) = app
            .post(
                &format!("/v1/participants/{id}/measurements"),
                &visit(&truth(), day),
            )
            .await;
        assert_eq!(status, StatusCode::CREATED);
        jobs.extend(job_ids(&m));
    }
    // The worker runs one job at a time: the last of six is still queued.
    let last = *jobs.last().unwrap();
    let r = app
        .client
        .delete(format!("{}/v1/jobs/{last}", app.base))
        .bearer_auth(&app.admin)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::OK);
    let job: Value = r.json().await.unwrap();
    assert_eq!(job["state"], "cancelled", "{job}");
    let done = app.wait_for_jobs(&jobs).await;
    assert!(
        done[..5].iter().all(|j| j["state"] == "succeeded"),
        "{done:?}"
    );
    assert_eq!(done[5]["state"], "cancelled");
    assert!(done[5].get("fit").is_none(), "a cancelled job has no fit");
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_job_that_cannot_run_fails_with_a_reason_and_the_worker_goes_on() {
    let app = TestApp::spawn().await;
    let id = app.participant("P-broken").await;
    // A stored visit the fit cannot use (as if written by a broken release).
    let pool = hemotwin::store::connect(&app.database_url).await.unwrap();
    let broken: i64 = sqlx::query_scalar(
        "INSERT INTO measurements (participant_id, day_label, pressure_kind, input, prepared)
         VALUES ($1, 'broken', 'finger', '{}', '{\"nonsense\": true}') RETURNING id",
    )
    .bind(id)
    .fetch_one(&pool)
    .await
    .unwrap();
    let bad_job: i64 = sqlx::query_scalar("INSERT INTO jobs (measurement_id, model, fits_planned) VALUES ($1, 'open', 50) RETURNING id")
        .bind(broken)
        .fetch_one(&pool)
        .await
        .unwrap();
    let (status, m) = app
        .post(
            &format!("/v1/participants/{id}/measurements"),
            &visit(&truth(), "2026-01-05"),
        )
        .await;
    assert_eq!(status, StatusCode::CREATED);
    let mut jobs = vec![bad_job];
    jobs.extend(job_ids(&m));
    let done = app.wait_for_jobs(&jobs).await;
    assert_eq!(done[0]["state"], "failed");
    assert!(
        done[0]["error"].as_str().unwrap().contains("unreadable"),
        "{}",
        done[0]
    );
    assert!(
        done[1..].iter().all(|j| j["state"] == "succeeded"),
        "{done:?}"
    );
    app.stop().await;
}

/// A new participant `external_id` with one noisy open-loop visit, fitted: the
/// participant's id and the fit's URL.
async fn open_loop_fit(app: &TestApp, external_id: &str) -> (i64, String) {
    let id = app.participant(external_id).await;
    let mut body = noisy_visit(&truth(), "2026-01-05", Noise { sd: 0.01, seed: 8 });
    body["models"] = json!(["open"]);
    let (status, m) = app
        .post(&format!("/v1/participants/{id}/measurements"), &body)
        .await;
    assert_eq!(status, StatusCode::CREATED, "{m}");
    let job = &app.wait_for_jobs(&job_ids(&m)).await[0];
    assert_eq!(job["kind"], "fit", "{job}");
    (id, job["fit"].as_str().unwrap().to_string())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn profiles_are_queued_for_a_fit_stored_and_drawn() {
    let app = TestApp::spawn().await;
    let (_, fit_url) = open_loop_fit(&app, "P-profile").await;
    let (status, missing) = app.get(&format!("{fit_url}/profiles")).await;
    assert_eq!(status, StatusCode::NOT_FOUND, "{missing}");
    assert!(
        missing["detail"].as_str().unwrap().contains("POST"),
        "{missing}"
    );
    let (status, queued) = app.post(&format!("{fit_url}/profiles"), &json!({})).await;
    assert_eq!(status, StatusCode::ACCEPTED, "{queued}");
    assert_eq!(queued["kind"], "profile");
    assert_eq!(queued["profiles_fit"], fit_url.as_str());
    assert_eq!(queued["progress"]["fits_planned"], 2 * 13 * 5);
    let done = &app.wait_for_jobs(&[queued["id"].as_i64().unwrap()]).await[0];
    assert_eq!(done["state"], "succeeded", "{done}");
    assert_eq!(
        done["progress"]["fits_done"],
        done["progress"]["fits_planned"]
    );
    assert_eq!(done["profiles"], format!("{fit_url}/profiles").as_str());
    let (status, profiles) = app.get(&format!("{fit_url}/profiles")).await;
    assert_eq!(status, StatusCode::OK, "{profiles}");
    let parameters = profiles["parameters"].as_array().unwrap();
    assert_eq!(parameters.len(), 5);
    for p in parameters {
        assert_eq!(p["points"].as_array().unwrap().len(), 27, "{}", p["name"]);
        let ci = p["ci95"].as_array().unwrap();
        let estimate = p["estimate"].as_f64().unwrap();
        assert!(ci[0].as_f64().unwrap() <= estimate && estimate <= ci[1].as_f64().unwrap());
    }
    let r_sys = parameters.iter().find(|p| p["name"] == "r_sys").unwrap();
    assert_eq!(r_sys["identifiability"], "identifiable", "{r_sys}");
    let picture = app.svg(&format!("{fit_url}/profiles.svg")).await;
    assert!(
        picture
            .texts
            .iter()
            .any(|t| t.starts_with("r_sys (mmHg·s/mL): identifiable, determined, 95 %")),
        "{:?}",
        picture.texts
    );
    let (status, _) = app.post("/v1/fits/999/profiles", &json!({})).await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_posterior_is_queued_for_a_fit_stored_drawn_and_refused_when_asked_wrongly() {
    let app = TestApp::spawn().await;
    let (id, fit_url) = open_loop_fit(&app, "P-posterior").await;
    let (status, missing) = app.get(&format!("{fit_url}/posterior")).await;
    assert_eq!(status, StatusCode::NOT_FOUND, "{missing}");
    assert!(missing["detail"].as_str().unwrap().contains("POST"));
    // Settings the sampler cannot use are refused, naming the field.
    for (bad, field) in [
        (json!({"chains": 1}), "chains"),
        (json!({"draws": 100000}), "draws"),
        (
            json!({"priors": {"c_sv": {"kind": "normal", "mean": 20, "sd": 5}}}),
            "priors.c_sv",
        ),
        (
            json!({"priors": {"r_sys": {"kind": "normal", "mean": 1, "sd": 0}}}),
            "priors.r_sys",
        ),
        (json!({"thin": 3}), "thin"),
        (json!({"stop_when_reliable": null}), "stop_when_reliable"),
        (json!({"stop_when_reliable": "yes"}), "stop_when_reliable"),
    ] {
        let (status, problem) = app.post(&format!("{fit_url}/posterior"), &bad).await;
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{bad}: {problem}");
        assert!(problem.to_string().contains(field), "{bad}: {problem}");
    }
    let settings =
        json!({"seed": 4, "priors": {"z_ao": {"kind": "normal", "mean": 0.05, "sd": 0.02}}});
    let changes_tag = || async {
        let url = format!("{}/v1/participants/{id}/changes", app.base);
        let r = app
            .client
            .get(url)
            .bearer_auth(&app.admin)
            .send()
            .await
            .unwrap();
        r.headers()["etag"].to_str().unwrap().to_string()
    };
    let tag_before = changes_tag().await;
    let (status, queued) = app.post(&format!("{fit_url}/posterior"), &settings).await;
    assert_eq!(status, StatusCode::ACCEPTED, "{queued}");
    assert_eq!(queued["kind"], "posterior");
    assert_eq!(queued["posterior_fit"], fit_url.as_str());
    assert_eq!(queued["progress"]["iterations_planned"], 4 * (100 + 400));
    let done = &app.wait_for_jobs(&[queued["id"].as_i64().unwrap()]).await[0];
    assert_eq!(done["state"], "succeeded", "{done}");
    assert_eq!(done["posterior"], format!("{fit_url}/posterior").as_str());
    // The changes read the posterior: a stored one moves their ETag on.
    assert_ne!(changes_tag().await, tag_before);
    let (status, posterior) = app.get(&format!("{fit_url}/posterior")).await;
    assert_eq!(status, StatusCode::OK, "{posterior}");
    assert_eq!(posterior["draws"]["seed"], 4);
    assert_eq!(posterior["sampler"]["chains"], 4);
    // At most the 400 draws per chain planned; fewer where the run was reliable early.
    let made = posterior["sampler"]["draws"].as_u64().unwrap();
    assert!(made <= 400, "{made}");
    assert_eq!(posterior["sampler"]["stopped_early"], made < 400);
    let parameters = posterior["parameters"].as_array().unwrap();
    assert_eq!(parameters.len(), 5);
    let (status, fit) = app.get(&fit_url).await;
    assert_eq!(status, StatusCode::OK);
    for p in parameters {
        let ci = p["ci95"].as_array().unwrap();
        let bounds = p["bounds"].as_array().unwrap();
        assert!(bounds[0].as_f64() < ci[0].as_f64() && ci[1].as_f64() < bounds[1].as_f64());
        let estimate = fit["estimate"][p["name"].as_str().unwrap()]
            .as_f64()
            .unwrap();
        assert!(
            ci[0].as_f64().unwrap() < estimate && estimate < ci[1].as_f64().unwrap(),
            "{}: {estimate} outside {ci:?}",
            p["name"]
        );
    }
    // The fit names its newest posterior and the labels it gives.
    assert_eq!(
        fit["posterior"]["job_id"], queued["id"],
        "{}",
        fit["posterior"]
    );
    assert_eq!(
        fit["posterior"]["url"],
        format!("{fit_url}/posterior").as_str()
    );
    for p in parameters {
        assert_eq!(
            fit["posterior"]["determination"][p["name"].as_str().unwrap()],
            p["determination"]
        );
    }
    let z_ao = parameters.iter().find(|p| p["name"] == "z_ao").unwrap();
    assert_eq!(z_ao["prior"]["kind"], "normal");
    let picture = app.svg(&format!("{fit_url}/posterior.svg")).await;
    assert!(
        picture
            .texts
            .iter()
            .any(|t| t.starts_with("r_sys (mmHg·s/mL): ")),
        "{:?}",
        picture.texts
    );
    // The posterior predictive panels and the corner plot's diagonal, one per parameter.
    for caption in ["pressure (mmHg): measured", "flow (mL/s): measured"] {
        assert!(
            picture.texts.iter().any(|t| t.starts_with(caption)),
            "{caption}"
        );
    }
    for p in parameters {
        let name = p["name"].as_str().unwrap();
        assert!(
            picture.texts.iter().any(|t| t == name),
            "corner plot of {name}"
        );
    }
    // The bands: five ordered quantiles at every measured sample.
    let bands = &posterior["predictive"];
    let samples = bands["t"].as_array().unwrap().len();
    for waveform in ["pressure", "flow"] {
        assert_eq!(
            bands[waveform]["measured"].as_array().unwrap().len(),
            samples
        );
        let q: Vec<Vec<f64>> = bands[waveform]["quantiles"]
            .as_array()
            .unwrap()
            .iter()
            .map(|level| {
                level
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|v| v.as_f64().unwrap())
                    .collect()
            })
            .collect();
        assert_eq!(q.len(), 5);
        assert!(q.iter().all(|level| level.len() == samples));
        for (k, _) in q[0].iter().enumerate() {
            assert!(
                (0..4).all(|l| q[l][k] <= q[l + 1][k]),
                "{waveform} sample {k}: quantiles out of order"
            );
        }
    }
    // The same seed again gives the same draws.
    let (status, again) = app.post(&format!("{fit_url}/posterior"), &settings).await;
    assert_eq!(status, StatusCode::ACCEPTED, "{again}");
    app.wait_for_jobs(&[again["id"].as_i64().unwrap()]).await;
    let (_, repeat) = app.get(&format!("{fit_url}/posterior")).await;
    assert_eq!(repeat["job_id"], again["id"]);
    assert_eq!(repeat["draws"], posterior["draws"]);
    // Asked not to stop early, the chains make every draw asked for.
    let (status, full) = app
        .post(
            &format!("{fit_url}/posterior"),
            &json!({"draws": 120, "stop_when_reliable": false}),
        )
        .await;
    assert_eq!(status, StatusCode::ACCEPTED, "{full}");
    app.wait_for_jobs(&[full["id"].as_i64().unwrap()]).await;
    let (_, full) = app.get(&format!("{fit_url}/posterior")).await;
    assert_eq!(full["sampler"]["draws"], 120);
    assert_eq!(full["sampler"]["stopped_early"], false);
    let (status, _) = app.post("/v1/fits/999/posterior", &json!({})).await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    // Deleting the participant deletes the posterior with the fit.
    assert_eq!(
        app.delete(&format!("/v1/participants/{id}")).await,
        StatusCode::NO_CONTENT
    );
    let (status, _) = app.get(&format!("{fit_url}/posterior")).await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_job_over_its_time_limit_fails_with_the_reason() {
    let mut config = scratch_config();
    config.worker.job_time_limit = 0.001;
    let app = TestApp::spawn_from(config, None).await;
    let id = app.participant("P-slow").await;
    let body = open_loop_visit("2026-01-05");
    let (status, m) = app
        .post(&format!("/v1/participants/{id}/measurements"), &body)
        .await;
    assert_eq!(status, StatusCode::CREATED, "{m}");
    let job = &app.wait_for_jobs(&job_ids(&m)).await[0];
    assert_eq!(job["state"], "failed", "{job}");
    assert!(
        job["error"]
            .as_str()
            .unwrap()
            .contains("time limit of 0.001 s"),
        "{job}"
    );
    app.stop().await;
}

/// A job whose worker stopped renewing its lease goes back to the queue and finishes
/// without a restart; a job whose lease is still valid is left to its worker.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_job_with_an_expired_lease_is_queued_again_without_a_restart() {
    let config = scratch_config();
    let app = TestApp::spawn_from(config.clone(), None).await;
    let id = app.participant("P-lease").await;
    let url = format!("/v1/participants/{id}/measurements");
    let (_, m) = app.post(&url, &open_loop_visit("2026-01-05")).await;
    assert_eq!(
        app.wait_for_jobs(&job_ids(&m)).await[0]["state"],
        "succeeded"
    );
    // Jobs another worker claimed after this one started: first one whose lease ran
    // out a minute ago, then one holding a valid lease.
    let (_, stale) = app.post(&url, &open_loop_visit("2026-02-02")).await;
    let pool = hemotwin::store::connect(&config.worker.database_url)
        .await
        .unwrap();
    let dialect = hemotwin::store::Dialect::of(&pool);
    sqlx::query(sqlx::AssertSqlSafe(format!(
        "UPDATE jobs SET state = 'running', attempts = 1, locked_by = 'hung-worker',
             lease_until = {} WHERE id = $1",
        dialect.now_plus("-60")
    )))
    .bind(job_ids(&stale)[0])
    .execute(&pool)
    .await
    .unwrap();
    let job = &app.wait_for_jobs(&job_ids(&stale)).await[0];
    assert_eq!(job["state"], "succeeded", "{job}");
    assert_eq!(job["attempts"], 2, "the expired attempt counts: {job}");
    let metrics = metrics_text(&app.client, &app.base).await;
    assert!(
        metrics.contains("hemotwin_job_lease_expiries_total 1"),
        "{metrics}"
    );
    let (_, held) = app.post(&url, &open_loop_visit("2026-03-02")).await;
    let held_id = job_ids(&held)[0];
    sqlx::query(sqlx::AssertSqlSafe(format!(
        "UPDATE jobs SET state = 'running', attempts = 1, locked_by = 'busy-worker',
             lease_until = {} WHERE id = $1",
        dialect.now_plus("600")
    )))
    .bind(held_id)
    .execute(&pool)
    .await
    .unwrap();
    tokio::time::sleep(Duration::from_millis(1200)).await;
    let (_, job) = app.get(&format!("/v1/jobs/{held_id}")).await;
    assert_eq!(job["state"], "running", "left to its worker: {job}");
    assert!(job["lease_until"].is_string(), "{job}");
    pool.close().await;
    app.stop().await;
}
