//! The service over HTTP: the real server on an ephemeral port with a temporary
//! database, as the platform, pipelines and dashboards call it.

mod common;

use common::*;
use hemotwin::fit::Noise;
use hemotwin::model::{Circulation, Params};
use hemotwin::store::keys::Role;
use reqwest::StatusCode;
use serde_json::{Value, json};
use std::time::{Duration, Instant};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn three_visits_show_the_resistance_fall_and_compliance_rise_as_resolvable_changes() {
    let app = TestApp::spawn().await;
    let id = app.participant("P-track").await;
    let base = truth();
    let visits = [
        (base, "2026-01-05"),
        (
            Params {
                r_sys: base.r_sys * 0.95,
                c_ao: base.c_ao * 1.075,
                ..base
            },
            "2026-02-02",
        ),
        (
            Params {
                r_sys: base.r_sys * 0.90,
                c_ao: base.c_ao * 1.15,
                ..base
            },
            "2026-03-02",
        ),
        // The first visit again, measured with 0.1 % noise: no change is real.
        (base, "2026-04-06"),
    ];
    // Upload out of date order: the history must still be in visit order.
    let mut jobs = Vec::new();
    for k in [1usize, 0, 2, 3] {
        let body = if k == 3 {
            noisy_visit(&visits[k].0, visits[k].1, Noise { sd: 0.001, seed: 4 })
        } else {
            visit(&visits[k].0, visits[k].1)
        };
        let (status, m) = app
            .post(&format!("/v1/participants/{id}/measurements"), &body)
            .await;
        assert_eq!(status, StatusCode::CREATED, "{m}");
        jobs.extend(job_ids(&m));
    }
    for job in app.wait_for_jobs(&jobs).await {
        assert_eq!(job["state"], "succeeded", "{job}");
        assert_eq!(
            job["progress"]["fits_done"],
            job["progress"]["fits_planned"]
        );
    }
    let (status, history) = app.get(&format!("/v1/participants/{id}/history")).await;
    assert_eq!(status, StatusCode::OK, "{history}");
    let series = history["series"].as_array().unwrap();
    assert_eq!(series.len(), 2, "one series per model");
    for s in series {
        let dates: Vec<&str> = s["visits"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v["measured_on"].as_str().unwrap())
            .collect();
        assert_eq!(
            dates,
            ["2026-01-05", "2026-02-02", "2026-03-02", "2026-04-06"]
        );
    }
    let (status, changes) = app.get(&format!("/v1/participants/{id}/changes")).await;
    assert_eq!(status, StatusCode::OK);
    for s in changes["series"].as_array().unwrap() {
        let last = &s["from_baseline"][1]["parameters"];
        for (name, truth_pct) in [("r_sys", -10.0), ("c_ao", 15.0)] {
            let c = &last[name];
            let pct = c["change_pct"].as_f64().unwrap();
            assert!(
                (pct - truth_pct).abs() <= 3.0,
                "{} {name}: change {pct:.2} % vs {truth_pct} %",
                s["model"]
            );
            assert_eq!(c["resolvable"], true, "{} {name}: {c}", s["model"]);
            assert!(c["z"].as_f64().unwrap().abs() > 1.96, "{c}");
            assert!(c["conventional_change_pct"].is_number());
        }
        // The repeat of the first visit: the differences are noise, and say so.
        let repeat = &s["from_baseline"][2]["parameters"];
        for name in ["r_sys", "c_ao"] {
            let c = &repeat[name];
            eprintln!("{} {name}, repeat of the first visit: {c}", s["model"]);
            assert_eq!(c["resolvable"], false, "{} {name}: {c}", s["model"]);
            assert!(c["change_pct"].as_f64().unwrap().abs() < 3.0, "{c}");
            assert!(!c["reasons"].as_array().unwrap().is_empty(), "{c}");
        }
        assert_eq!(s["consecutive"].as_array().unwrap().len(), 3);
    }
    // The pictures parse as SVG and hold the expected series.
    let fit = series[0]["visits"][2]["fit_id"].as_i64().unwrap();
    let plot = app.svg(&format!("/v1/fits/{fit}/plot.svg")).await;
    for label in [
        "measured pressure (mmHg)",
        "fitted pressure (mmHg)",
        "measured flow (mL/s)",
        "fitted flow (mL/s)",
    ] {
        assert!(
            plot.texts.iter().any(|t| t == label),
            "no {label} in {:?}",
            plot.texts
        );
    }
    assert!(plot.paths >= 2, "{} lines", plot.paths);
    assert!(plot.circles >= 200, "{} measured points", plot.circles);
    // The parameters the data do not determine are named under the title.
    let (_, report) = app.get(&format!("/v1/fits/{fit}")).await;
    let undetermined: Vec<&str> = report["uncertainty"]["parameters"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|p| p["determination"] == "not_determined")
        .map(|p| p["name"].as_str().unwrap())
        .collect();
    let note = plot
        .texts
        .iter()
        .find(|t| t.starts_with("not determined by the data"));
    assert_eq!(
        note.is_some(),
        !undetermined.is_empty(),
        "{note:?} vs {undetermined:?}"
    );
    for name in &undetermined {
        assert!(note.unwrap().contains(name), "{note:?}");
    }
    let trend = app.svg(&format!("/v1/participants/{id}/trend.svg")).await;
    for label in [
        "r_sys estimate",
        "c_ao estimate",
        "r_sys conventional",
        "c_ao conventional",
        "2026-03-02",
    ] {
        assert!(
            trend.texts.iter().any(|t| t == label),
            "no {label} in {:?}",
            trend.texts
        );
    }
    std::fs::write(
        std::env::temp_dir().join("hemotwin-trend.svg"),
        &trend.source,
    )
    .unwrap();
    std::fs::write(std::env::temp_dir().join("hemotwin-fit.svg"), &plot.source).unwrap();
    app.stop().await;
}

struct Svg {
    source: String,
    texts: Vec<String>,
    paths: usize,
    circles: usize,
}

impl TestApp {
    async fn svg(&self, path: &str) -> Svg {
        let r = self
            .client
            .get(format!("{}{path}", self.base))
            .bearer_auth(&self.admin)
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), StatusCode::OK, "{path}");
        assert_eq!(r.headers()["content-type"], "image/svg+xml");
        let source = r.text().await.unwrap();
        let doc = roxmltree::Document::parse(&source)
            .unwrap_or_else(|e| panic!("{path} is not SVG: {e}"));
        assert_eq!(doc.root_element().tag_name().name(), "svg");
        let texts = doc
            .descendants()
            .filter(|n| n.tag_name().name() == "text")
            .map(|n| n.text().unwrap_or("").trim().to_string())
            .collect();
        let paths = doc
            .descendants()
            .filter(|n| n.tag_name().name() == "polyline" || n.tag_name().name() == "path")
            .count();
        let circles = doc
            .descendants()
            .filter(|n| n.tag_name().name() == "circle")
            .count();
        Svg {
            source,
            texts,
            paths,
            circles,
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_validation_rule_answers_422_naming_the_field_and_stores_nothing() {
    let app = TestApp::spawn_with(256 * 1024, 1000).await;
    let id = app.participant("P-valid").await;
    let good = visit(&truth(), "2026-01-05");
    let with = |path: &[&str], value: Value| {
        let mut v = good.clone();
        let mut cur = &mut v;
        for p in &path[..path.len() - 1] {
            cur = &mut cur[*p];
        }
        cur[path[path.len() - 1]] = value;
        v
    };
    let cases: Vec<(&str, Value, &str)> = vec![
        ("sbp not above dbp", with(&["sbp"], json!(70.0)), "sbp"),
        (
            "non-positive stroke volume",
            with(&["sv"], json!(0.0)),
            "sv",
        ),
        (
            "weight out of range",
            with(&["weight_kg"], json!(900.0)),
            "weight_kg",
        ),
        (
            "height out of range",
            with(&["height_cm"], json!(20.0)),
            "height_cm",
        ),
        (
            "too few samples",
            with(&["pressure", "samples"], json!(vec![80.0; 10])),
            "pressure.samples",
        ),
        (
            "non-increasing times",
            with(
                &["flow"],
                json!({"samples": vec![1.0; 25], "times_s": (0..25).map(|i| if i == 9 { 0.0 } else { i as f64 * 0.03 }).collect::<Vec<_>>()}),
            ),
            "flow.times_s[9]",
        ),
        (
            "mismatched lengths",
            with(
                &["flow"],
                json!({"samples": vec![1.0; 25], "times_s": (0..24).map(|i| i as f64 * 0.03).collect::<Vec<_>>()}),
            ),
            "flow.times_s",
        ),
        (
            "wrong type",
            with(&["weight_kg"], json!("heavy")),
            "weight_kg",
        ),
        (
            "unknown field",
            with(&["pressure", "colour"], json!("red")),
            "pressure.colour",
        ),
        (
            "no date or label",
            {
                let mut v = good.clone();
                v.as_object_mut().unwrap().remove("measured_on");
                v
            },
            "measured_on",
        ),
    ];
    for (what, body, field) in cases {
        let (status, problem) = app
            .post(&format!("/v1/participants/{id}/measurements"), &body)
            .await;
        assert_eq!(
            status,
            StatusCode::UNPROCESSABLE_ENTITY,
            "{what}: {problem}"
        );
        let fields: Vec<&str> = problem["errors"]
            .as_array()
            .unwrap()
            .iter()
            .map(|e| e["field"].as_str().unwrap())
            .collect();
        assert!(
            fields.contains(&field),
            "{what}: fields {fields:?}, expected {field}"
        );
        assert_eq!(app.stored(id).await, (0, 0), "{what}: something was stored");
    }
    // A literal out-of-range number in the JSON text.
    let text = serde_json::to_string(&good).unwrap().replacen(
        "\"weight_kg\":80.0",
        "\"weight_kg\":1e999",
        1,
    );
    let r = app
        .client
        .post(format!("{}/v1/participants/{id}/measurements", app.base))
        .bearer_auth(&app.admin)
        .header("content-type", "application/json")
        .body(text)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(r.headers()["content-type"], "application/problem+json");
    let problem: Value = r.json().await.unwrap();
    assert_eq!(problem["errors"][0]["field"], "weight_kg", "{problem}");
    // Over the body limit.
    let huge = with(&["pressure", "samples"], json!(vec![80.0; 60_000]));
    let (status, _) = app
        .post(&format!("/v1/participants/{id}/measurements"), &huge)
        .await;
    assert_eq!(status, StatusCode::PAYLOAD_TOO_LARGE);
    // Not JSON at all.
    let r = app
        .client
        .post(format!("{}/v1/participants/{id}/measurements", app.base))
        .bearer_auth(&app.admin)
        .header("content-type", "application/json")
        .body("{not json")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::BAD_REQUEST);
    assert_eq!(app.stored(id).await, (0, 0));
    // And the valid upload is accepted.
    let (status, _) = app
        .post(
            &format!("/v1/participants/{id}/measurements"),
            &with(&["models"], json!(["open"])),
        )
        .await;
    assert_eq!(status, StatusCode::CREATED);
    assert_eq!(app.stored(id).await, (1, 1));
    app.stop().await;
}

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

/// Paths and methods of `openapi.yaml` (its `paths:` block, two-space indented paths
/// and four-space indented methods).
fn documented_routes() -> Vec<(String, String)> {
    let text = include_str!("../openapi.yaml");
    let mut out = Vec::new();
    let mut in_paths = false;
    let mut path = String::new();
    for line in text.lines() {
        if line == "paths:" {
            in_paths = true;
            continue;
        }
        if !in_paths {
            continue;
        }
        if let Some(p) = line.strip_prefix("  /") {
            path = format!("/{}", p.trim_end_matches(':'));
        } else if let Some(m) = line.strip_prefix("    ") {
            let m = m.trim_end_matches(':');
            if ["get", "post", "patch", "delete", "put"].contains(&m) {
                out.push((m.to_string(), path.clone()));
            }
        }
    }
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_route_is_documented_and_every_documented_route_is_served() {
    let mut documented = documented_routes();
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

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn participants_are_updated_in_part_and_deleted_with_their_data() {
    let app = TestApp::spawn().await;
    let id = app.participant("P-edit").await;
    let r = app
        .client
        .patch(format!("{}/v1/participants/{id}", app.base))
        .bearer_auth(&app.admin)
        .json(&json!({"cohort": "exercise-2026", "height_cm": 179.5}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::OK);
    let p: Value = r.json().await.unwrap();
    assert_eq!(p["cohort"], "exercise-2026");
    assert_eq!(p["external_id"], "P-edit", "fields left out stay");
    let r = app
        .client
        .patch(format!("{}/v1/participants/{id}", app.base))
        .bearer_auth(&app.admin)
        .json(&json!({"cohort": null}))
        .send()
        .await
        .unwrap();
    let p: Value = r.json().await.unwrap();
    assert!(p["cohort"].is_null(), "null clears: {p}");
    let (status, m) = app
        .post(&format!("/v1/participants/{id}/measurements"), &{
            let mut v = visit(&truth(), "2026-01-05");
            v["models"] = json!(["open"]);
            v
        })
        .await;
    assert_eq!(status, StatusCode::CREATED);
    app.wait_for_jobs(&job_ids(&m)).await;
    assert_eq!(
        app.delete(&format!("/v1/participants/{id}")).await,
        StatusCode::NO_CONTENT
    );
    let (status, _) = app.get(&format!("/v1/measurements/{}", m["id"])).await;
    assert_eq!(
        status,
        StatusCode::NOT_FOUND,
        "the visit went with the participant"
    );
    let (_, jobs) = app.get("/v1/jobs").await;
    assert!(jobs["items"].as_array().unwrap().is_empty(), "and its jobs");
    app.stop().await;
}

/// `cycles` repetitions of the model's cycle (from the activation start), at `fs` Hz.
fn repeated(wave: &[f64], period: f64, cycles: usize, fs: f64) -> Vec<f64> {
    let n = (cycles as f64 * period * fs) as usize;
    (0..n)
        .map(|k| {
            let phase = (k as f64 / fs / period).fract() * wave.len() as f64;
            let i = phase.floor() as usize % wave.len();
            let f = phase - phase.floor();
            wave[i] * (1.0 - f) + wave[(i + 1) % wave.len()] * f
        })
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn raw_multi_cycle_recordings_are_preprocessed_reported_and_fitted() {
    let app = TestApp::spawn().await;
    let id = app.participant("P-raw").await;
    let sim = hemotwin::model::simulate(
        Circulation::Closed,
        &truth(),
        &hemotwin::model::SimulationOptions {
            sampling: hemotwin::model::Sampling::Uniform(2000),
            ..Default::default()
        },
    )
    .unwrap();
    let period = truth().period;
    // An uncalibrated tonometer trace and a Doppler trace at another rate.
    let pressure: Vec<f64> = repeated(&sim.p_ao, period, 8, 250.0)
        .iter()
        .map(|p| 0.5 * p + 20.0)
        .collect();
    let flow = repeated(&sim.q_ao, period, 3, 200.0);
    let body = json!({
        "day_label": "visit 1", "weight_kg": 80.0,
        "sbp": sim.indices.p_sys, "dbp": sim.indices.p_dia, "bp_source": "office",
        "sv": sim.indices.sv, "sv_source": "lvot",
        "pressure": {"kind": "carotid", "samples": pressure, "sampling_rate_hz": 250.0},
        "flow": {"samples": flow, "sampling_rate_hz": 200.0},
        "preprocessing": {"mode": "average"},
        "models": ["open"],
    });
    let (status, m) = app
        .post(&format!("/v1/participants/{id}/measurements"), &body)
        .await;
    assert_eq!(status, StatusCode::CREATED, "{m}");
    let report = &m["preprocessing"];
    assert!(
        (m["period"].as_f64().unwrap() - period).abs() / period < 0.01,
        "{}",
        m["period"]
    );
    assert!(
        report["pressure_beats_used"].as_i64().unwrap() >= 6,
        "{report}"
    );
    let fallbacks: Vec<&str> = report["fallbacks"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f.as_str().unwrap())
        .collect();
    assert!(
        fallbacks.iter().any(|f| f.contains("office"))
            && fallbacks.iter().any(|f| f.contains("LVOT")),
        "{fallbacks:?}"
    );
    let done = app.wait_for_jobs(&job_ids(&m)).await;
    assert_eq!(done[0]["state"], "succeeded", "{}", done[0]);
    // A flat pressure recording is refused with the reason, and nothing is stored.
    let mut flat = body.clone();
    flat["pressure"]["samples"] = json!(vec![90.0; 2000]);
    let (status, problem) = app
        .post(&format!("/v1/participants/{id}/measurements"), &flat)
        .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{problem}");
    assert_eq!(problem["errors"][0]["field"], "pressure");
    assert!(
        problem["errors"][0]["message"]
            .as_str()
            .unwrap()
            .contains("flat"),
        "{problem}"
    );
    // Fewer than two cycles, and a flow that only runs backwards.
    let mut short = body.clone();
    short["pressure"]["samples"] = json!(pressure[..300].to_vec());
    let mut backwards = body.clone();
    backwards["flow"]["samples"] = json!(flow.iter().map(|q| -q - 1.0).collect::<Vec<_>>());
    for (what, bad, field, reason) in [
        ("short", short, "pressure", "fewer than two"),
        ("backwards", backwards, "flow", "no forward"),
    ] {
        let (status, problem) = app
            .post(&format!("/v1/participants/{id}/measurements"), &bad)
            .await;
        assert_eq!(
            status,
            StatusCode::UNPROCESSABLE_ENTITY,
            "{what}: {problem}"
        );
        assert_eq!(problem["errors"][0]["field"], field, "{what}: {problem}");
        assert!(
            problem["errors"][0]["message"]
                .as_str()
                .unwrap()
                .contains(reason),
            "{what}: {problem}"
        );
    }
    assert_eq!(app.stored(id).await, (1, 1));
    app.stop().await;
}

/// The pig recording's pressure and flow as two CSV texts, if the data folder is there.
fn pig_csv() -> Option<(String, String)> {
    let path = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/real/pig_invivo_aortic_pq/aortic_pressure_flow_all.csv");
    if !path.exists() {
        assert!(
            std::env::var_os("CI").is_none(),
            "{} is missing under CI",
            path.display()
        );
        return None;
    }
    let text = std::fs::read_to_string(path).unwrap();
    let (mut p, mut q) = (
        String::from("time_s,aortic_pressure_mmHg\n"),
        String::from("time_s,aortic_flow_mL_per_s\n"),
    );
    for line in text.lines().skip(1) {
        let c: Vec<&str> = line.split(',').collect();
        p.push_str(&format!("{},{}\n", c[0], c[3]));
        q.push_str(&format!("{},{}\n", c[0], c[4]));
    }
    Some((p, q))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn csv_recordings_upload_as_multipart_and_errors_name_the_row() {
    let Some((pressure, flow)) = pig_csv() else {
        return;
    };
    let app = TestApp::spawn().await;
    let id = app.participant("P-pig").await;
    let metadata = json!({
        "day_label": "baseline", "weight_kg": 70.0, "height_cm": 150.0,
        "sbp": 133.6, "dbp": 96.7, "bp_source": "office", "sv": 30.0, "sv_source": "lvot",
        "pressure_kind": "aortic", "preprocessing": {"mode": "first_clean"},
    });
    let form = |pressure: String| {
        reqwest::multipart::Form::new()
            .text("metadata", metadata.to_string())
            .part(
                "pressure",
                reqwest::multipart::Part::text(pressure).file_name("p.csv"),
            )
            .part(
                "flow",
                reqwest::multipart::Part::text(flow.clone()).file_name("q.csv"),
            )
    };
    let url = format!("{}/v1/participants/{id}/measurements", app.base);
    let r = app
        .client
        .post(&url)
        .bearer_auth(&app.admin)
        .multipart(form(pressure.clone()))
        .send()
        .await
        .unwrap();
    let status = r.status();
    let m: Value = r.json().await.unwrap();
    assert_eq!(status, StatusCode::CREATED, "{m}");
    let report = &m["preprocessing"];
    assert_eq!(
        report["pressure_beats_found"].as_i64().unwrap(),
        19,
        "{report}"
    );
    assert!((m["period"].as_f64().unwrap() - 0.85).abs() < 0.05);
    let done = app.wait_for_jobs(&job_ids(&m)).await;
    for job in &done {
        assert_eq!(job["state"], "succeeded", "{job}");
        let fit = app.get(job["fit"].as_str().unwrap()).await.1;
        let q = &fit["quality"];
        assert!(q["p_sys_error_pct"].as_f64().unwrap().abs() < 10.0, "{q}");
        assert!(
            q["pressure_abs_error"]["median"].as_f64().unwrap() < 10.0,
            "{q}"
        );
        // Plausible: R_sys within 15 % of the beat's MAP/CO (the conventional estimate).
        let r_sys = fit["estimate"]["r_sys"].as_f64().unwrap();
        let map_over_co = fit["conventional"]["r_sys"].as_f64().unwrap();
        eprintln!(
            "{}: R_sys {r_sys:.3}, MAP/CO {map_over_co:.3}",
            job["model"]
        );
        assert!(
            (r_sys - map_over_co).abs() / map_over_co < 0.15,
            "{}: R_sys {r_sys} vs MAP/CO {map_over_co}",
            job["model"]
        );
    }
    // A malformed row is refused, naming the part and the row; nothing is stored.
    let broken = pressure.replacen("\n0.5,", "\n0.5,x", 1);
    let r = app
        .client
        .post(&url)
        .bearer_auth(&app.admin)
        .multipart(form(broken))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::UNPROCESSABLE_ENTITY);
    let problem: Value = r.json().await.unwrap();
    assert_eq!(problem["errors"][0]["field"], "pressure", "{problem}");
    assert!(
        problem["errors"][0]["message"]
            .as_str()
            .unwrap()
            .starts_with("row 102:"),
        "{problem}"
    );
    assert_eq!(app.stored(id).await, (1, 2));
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
async fn a_deleted_participants_id_and_url_are_never_given_to_another() {
    let app = TestApp::spawn().await;
    let first = app.participant("P-id-1").await;
    let newest = app.participant("P-id-2").await;
    assert_eq!(
        app.delete(&format!("/v1/participants/{newest}")).await,
        StatusCode::NO_CONTENT
    );
    // The next participant gets a new id, so a client still holding the deleted one's URL
    // reads 404, not someone else (SQLite would otherwise reuse the largest id).
    let next = app.participant("P-id-3").await;
    assert!(next > newest && newest > first, "{first} {newest} {next}");
    let (status, _) = app.get(&format!("/v1/participants/{newest}")).await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn changes_read_the_two_visits_posteriors_once_both_are_sampled() {
    let app = TestApp::spawn().await;
    let id = app.participant("P-posterior-change").await;
    // The second visit's peripheral resistance is a fifth lower.
    let lower = Params {
        r_sys: 0.8 * truth().r_sys,
        ..truth()
    };
    let mut fits = Vec::new();
    for (params, day, seed) in [(truth(), "2026-01-05", 8), (lower, "2026-03-05", 9)] {
        let mut body = noisy_visit(&params, day, Noise { sd: 0.01, seed });
        body["models"] = json!(["open"]);
        let (status, m) = app
            .post(&format!("/v1/participants/{id}/measurements"), &body)
            .await;
        assert_eq!(status, StatusCode::CREATED, "{m}");
        let job = &app.wait_for_jobs(&job_ids(&m)).await[0];
        fits.push(job["fit"].as_str().unwrap().to_string());
    }
    let changes_url = format!("/v1/participants/{id}/changes");
    let r_sys =
        |changes: &Value| changes["series"][0]["consecutive"][0]["parameters"]["r_sys"].clone();
    let (status, before) = app.get(&changes_url).await;
    assert_eq!(status, StatusCode::OK, "{before}");
    assert_eq!(r_sys(&before)["change_method"], "transformed_normal");
    // One posterior is not enough: both visits are read alike.
    let mut jobs = Vec::new();
    for fit in &fits {
        let (status, queued) = app.post(&format!("{fit}/posterior"), &json!({})).await;
        assert_eq!(status, StatusCode::ACCEPTED, "{queued}");
        jobs.push(queued["id"].as_i64().unwrap());
        let done = &app.wait_for_jobs(&[queued["id"].as_i64().unwrap()]).await[0];
        assert_eq!(done["state"], "succeeded", "{done}");
        let (_, now) = app.get(&changes_url).await;
        let expected = if jobs.len() == 1 {
            "transformed_normal"
        } else {
            "posterior"
        };
        assert_eq!(r_sys(&now)["change_method"], expected, "{now}");
    }
    let (_, after) = app.get(&changes_url).await;
    let change = r_sys(&after);
    let p = change["probability_increase"].as_f64().unwrap();
    assert!(p < 0.025, "{change}");
    assert_eq!(change["resolvable"], true, "{change}");
    let median = change["change_median_pct"].as_f64().unwrap();
    let ci = change["change_ci95_pct"].as_array().unwrap();
    assert!(ci[0].as_f64().unwrap() < median && median < ci[1].as_f64().unwrap());
    assert!((median + 20.0).abs() < 5.0, "a fifth lower: {median} %");
    app.stop().await;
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
    ] {
        let (status, problem) = app.post(&format!("{fit_url}/posterior"), &bad).await;
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{bad}: {problem}");
        assert!(problem.to_string().contains(field), "{bad}: {problem}");
    }
    let settings =
        json!({"seed": 4, "priors": {"z_ao": {"kind": "normal", "mean": 0.05, "sd": 0.02}}});
    let (status, queued) = app.post(&format!("{fit_url}/posterior"), &settings).await;
    assert_eq!(status, StatusCode::ACCEPTED, "{queued}");
    assert_eq!(queued["kind"], "posterior");
    assert_eq!(queued["posterior_fit"], fit_url.as_str());
    assert_eq!(queued["progress"]["iterations_planned"], 4 * (100 + 400));
    let done = &app.wait_for_jobs(&[queued["id"].as_i64().unwrap()]).await[0];
    assert_eq!(done["state"], "succeeded", "{done}");
    assert_eq!(done["posterior"], format!("{fit_url}/posterior").as_str());
    let (status, posterior) = app.get(&format!("{fit_url}/posterior")).await;
    assert_eq!(status, StatusCode::OK, "{posterior}");
    assert_eq!(posterior["draws"]["seed"], 4);
    assert_eq!(posterior["sampler"]["chains"], 4);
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

/// A raw recording of `samples` samples per signal at 1 kHz: the closed-loop model's
/// pressure and flow cycle repeated.
fn long_recording(samples: usize) -> Value {
    let cycle = hemotwin::model::simulate(
        Circulation::Closed,
        &truth(),
        &hemotwin::model::SimulationOptions {
            sampling: hemotwin::model::Sampling::Uniform(850),
            ..Default::default()
        },
    )
    .unwrap();
    let tile = |w: &[f64]| -> Vec<f64> { (0..samples).map(|i| w[i % w.len()]).collect() };
    json!({
        "day_label": "long", "weight_kg": 80.0, "sbp": cycle.indices.p_sys,
        "dbp": cycle.indices.p_dia, "bp_source": "office", "sv": cycle.indices.sv,
        "sv_source": "lvot", "preprocessing": {"mode": "average"},
        "pressure": {"kind": "carotid", "samples": tile(&cycle.p_ao), "sampling_rate_hz": 1000.0},
        "flow": {"samples": tile(&cycle.q_ao), "sampling_rate_hz": 1000.0},
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 1)]
async fn oversized_recordings_are_refused_and_preprocessing_leaves_the_server_responsive() {
    // A queue of zero: every valid upload is preprocessed, then refused with 503, so no
    // fit competes for the cores. One async thread, shared by server and client: any CPU
    // work of an upload left on it holds every probe meanwhile.
    let app = TestApp::spawn_with(8 * 1024 * 1024, 0).await;
    let id = app.participant("P-long").await;
    let url = format!("/v1/participants/{id}/measurements");
    let largest = long_recording(hemotwin::ingest::MAX_SAMPLES_PER_SIGNAL);
    for (what, body, field) in [
        (
            "a stated 1 MHz",
            {
                let mut b = largest.clone();
                b["pressure"]["sampling_rate_hz"] = json!(1e6);
                b
            },
            "pressure.sampling_rate_hz",
        ),
        (
            "one sample too many",
            long_recording(hemotwin::ingest::MAX_SAMPLES_PER_SIGNAL + 1),
            "pressure.samples",
        ),
    ] {
        let (status, problem) = app.post(&url, &body).await;
        assert_eq!(
            status,
            StatusCode::UNPROCESSABLE_ENTITY,
            "{what}: {problem}"
        );
        assert_eq!(problem["errors"][0]["field"], field, "{what}: {problem}");
    }
    // A part sent twice is refused, naming it.
    let form = reqwest::multipart::Form::new()
        .text("metadata", "{}")
        .text("metadata", "{}");
    let r = app
        .client
        .post(format!("{}{url}", app.base))
        .bearer_auth(&app.admin)
        .multipart(form)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::UNPROCESSABLE_ENTITY);
    let problem: Value = r.json().await.unwrap();
    assert_eq!(problem["errors"][0]["field"], "metadata", "{problem}");
    // Two of the largest recordings at a time, three rounds, while /healthz is probed.
    // Serialised once here: the client shares the server's runtime, and must not be what
    // holds its threads.
    let body = axum::body::Bytes::from(serde_json::to_vec(&largest).unwrap());
    let uploads: Vec<_> = (0..2)
        .map(|_| {
            let (client, base, key, url, body) = (
                app.client.clone(),
                app.base.clone(),
                app.admin.clone(),
                url.clone(),
                body.clone(),
            );
            tokio::spawn(async move {
                let mut statuses = Vec::new();
                for _ in 0..3 {
                    let r = client
                        .post(format!("{base}{url}"))
                        .bearer_auth(&key)
                        .header("content-type", "application/json")
                        .body(body.clone())
                        .send()
                        .await
                        .unwrap();
                    statuses.push(r.status());
                }
                statuses
            })
        })
        .collect();
    let mut latencies = Vec::new();
    let probing = Instant::now();
    while uploads.iter().any(|u| !u.is_finished()) {
        let t0 = Instant::now();
        let r = app
            .client
            .get(format!("{}/healthz", app.base))
            .send()
            .await
            .unwrap();
        assert!(r.status().is_success());
        latencies.push(t0.elapsed());
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    for u in uploads {
        for status in u.await.unwrap() {
            assert_eq!(
                status,
                StatusCode::SERVICE_UNAVAILABLE,
                "valid, but the queue is full"
            );
        }
    }
    latencies.sort();
    let worst = *latencies.last().unwrap();
    eprintln!(
        "/healthz during 6 uploads of {} samples per signal: {} probes, median {:?}, worst {worst:?}",
        hemotwin::ingest::MAX_SAMPLES_PER_SIGNAL,
        latencies.len(),
        latencies[latencies.len() / 2]
    );
    assert!(latencies.len() >= 3, "the uploads ended before any probe");
    // Judged by the share of the uploads' time that probes spent held (over 10 ms each),
    // not by the worst probe: one scheduler stall on a loaded machine can hold a single
    // probe for tens of ms. On this test's one async thread, parsing and preprocessing
    // the uploads there instead holds 41-64 % of the time (measured with the work moved
    // back); off it, none.
    let period = probing.elapsed();
    let held: Duration = latencies
        .iter()
        .filter(|d| **d > Duration::from_millis(10))
        .sum();
    assert!(
        held < period / 4,
        "/healthz probes were held {held:?} of the uploads' {period:?} (worst {worst:?}): \
         the async threads were busy with the uploads"
    );
    assert_eq!(app.stored(id).await, (0, 0));
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn models_are_a_set_and_the_queue_bound_holds_under_concurrent_uploads() {
    // No worker: queued jobs stay queued, so the bound is exactly observable.
    let app = TestApp::spawn_configured(8 * 1024 * 1024, 5, true).await;
    let id = app.participant("P-queue").await;
    let url = format!("/v1/participants/{id}/measurements");
    let mut body = visit(&truth(), "2026-01-05");
    body["models"] = json!(["open", "closed", "open", "closed", "open"]);
    let (status, m) = app.post(&url, &body).await;
    assert_eq!(status, StatusCode::CREATED, "{m}");
    assert_eq!(job_ids(&m).len(), 2, "one job per distinct model: {m}");
    // Three places left in the queue of five; twenty uploads of one job at once.
    body["models"] = json!(["open"]);
    let body = std::sync::Arc::new(body);
    let uploads: Vec<_> = (0..20)
        .map(|_| {
            let (client, base, key, url, body) = (
                app.client.clone(),
                app.base.clone(),
                app.admin.clone(),
                url.clone(),
                body.clone(),
            );
            tokio::spawn(async move {
                client
                    .post(format!("{base}{url}"))
                    .bearer_auth(&key)
                    .json(&*body)
                    .send()
                    .await
                    .unwrap()
                    .status()
            })
        })
        .collect();
    let mut statuses = Vec::new();
    for u in uploads {
        statuses.push(u.await.unwrap());
    }
    let created = statuses
        .iter()
        .filter(|s| **s == StatusCode::CREATED)
        .count();
    let refused = statuses
        .iter()
        .filter(|s| **s == StatusCode::SERVICE_UNAVAILABLE)
        .count();
    assert_eq!((created, refused), (3, 17), "{statuses:?}");
    assert_eq!(app.stored(id).await, (4, 5));
    app.stop().await;
}

/// Every route with no key, a read key, a write key and the admin key: 401 and 403
/// exactly where the API documentation says.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_route_answers_each_role_as_documented() {
    let app = TestApp::spawn().await;
    let read = app.key(Role::Read).await;
    let write = app.key(Role::Write).await;
    for (method, path) in hemotwin::api::ROUTES {
        let url = format!("{}{}", app.base, path.replace("{id}", "424242"));
        let m = reqwest::Method::from_bytes(method.to_uppercase().as_bytes()).unwrap();
        let secured = path.starts_with("/v1/");
        let admin_only = path.starts_with("/v1/keys");
        for (who, key) in [
            ("no key", None),
            ("read", Some(&read)),
            ("write", Some(&write)),
            ("admin", Some(&app.admin)),
        ] {
            let mut request = app
                .client
                .request(m.clone(), &url)
                .header("content-type", "application/json")
                .body("{}");
            if let Some(k) = key {
                request = request.bearer_auth(k);
            }
            let status = request.send().await.unwrap().status();
            let expected = match who {
                "no key" if secured => Some(StatusCode::UNAUTHORIZED),
                "read" if admin_only || (secured && *method != "get") => {
                    Some(StatusCode::FORBIDDEN)
                }
                "write" if admin_only => Some(StatusCode::FORBIDDEN),
                _ => None,
            };
            match expected {
                Some(e) => assert_eq!(status, e, "{who}: {method} {path}"),
                None => assert!(
                    status != StatusCode::UNAUTHORIZED && status != StatusCode::FORBIDDEN,
                    "{who}: {method} {path} gave {status}"
                ),
            }
        }
    }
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

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn measurement_lists_hold_summaries_and_the_upload_is_on_its_own_route() {
    let app = TestApp::spawn_configured(8 * 1024 * 1024, 1000, true).await;
    let id = app.participant("P-list").await;
    let (status, m) = app
        .post(
            &format!("/v1/participants/{id}/measurements"),
            &visit(&truth(), "2026-01-05"),
        )
        .await;
    assert_eq!(status, StatusCode::CREATED, "{m}");
    let (_, list) = app
        .get(&format!("/v1/participants/{id}/measurements"))
        .await;
    let item = &list["items"][0];
    assert!(
        item.get("input").is_none() && item.get("preprocessing").is_none(),
        "{item}"
    );
    let (_, full) = app.get(item["href"].as_str().unwrap()).await;
    assert!(full["input"]["pressure"]["samples"].is_array(), "{full}");
    for field in [
        "id",
        "period",
        "bsa",
        "jobs",
        "measured_on",
        "pressure_kind",
    ] {
        assert_eq!(item[field], full[field], "{field}");
    }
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
    let metrics = app
        .client
        .get(format!("{}/metrics", app.base))
        .send()
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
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

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_retried_post_with_its_idempotency_key_returns_the_first_result_and_stores_nothing_new() {
    let app = TestApp::spawn_configured(8 * 1024 * 1024, 1000, true).await;
    let post = |path: String, key: &str, body: Value| {
        let (client, base, admin, key) = (
            app.client.clone(),
            app.base.clone(),
            app.admin.clone(),
            key.to_string(),
        );
        async move {
            let r = client
                .post(format!("{base}{path}"))
                .bearer_auth(admin)
                .header("Idempotency-Key", key)
                .json(&body)
                .send()
                .await
                .unwrap();
            let replayed = r.headers().contains_key("idempotent-replayed");
            (r.status(), replayed, r.json::<Value>().await.unwrap())
        }
    };
    let person =
        json!({"external_id": "P-idem", "sex": "male", "birth_year": 1960, "height_cm": 180});
    let (s1, r1, p1) = post("/v1/participants".into(), "create-P-idem", person.clone()).await;
    let (s2, r2, p2) = post("/v1/participants".into(), "create-P-idem", person.clone()).await;
    assert_eq!((s1, r1), (StatusCode::CREATED, false), "{p1}");
    assert_eq!((s2, r2), (StatusCode::CREATED, true), "{p2}");
    assert_eq!(p1["id"], p2["id"]);
    // The same key for another request is refused.
    let mut other = person.clone();
    other["external_id"] = json!("P-other");
    let (s3, _, problem) = post("/v1/participants".into(), "create-P-idem", other).await;
    assert_eq!(s3, StatusCode::UNPROCESSABLE_ENTITY, "{problem}");
    assert_eq!(problem["errors"][0]["field"], "Idempotency-Key");
    let (s4, _, problem) = post("/v1/participants".into(), "", person.clone()).await;
    assert_eq!(s4, StatusCode::UNPROCESSABLE_ENTITY, "{problem}");
    // An upload retried: one measurement, one set of jobs.
    let id = p1["id"].as_i64().unwrap();
    let url = format!("/v1/participants/{id}/measurements");
    let body = visit(&truth(), "2026-01-05");
    let (s5, _, m1) = post(url.clone(), "visit-1", body.clone()).await;
    let (s6, r6, m2) = post(url.clone(), "visit-1", body).await;
    assert_eq!(s5, StatusCode::CREATED, "{m1}");
    assert_eq!((s6, r6), (StatusCode::CREATED, true), "{m2}");
    assert_eq!(m1["id"], m2["id"]);
    assert_eq!(m1["jobs"], m2["jobs"]);
    assert_eq!(app.stored(id).await, (1, 2));
    // A retry of a create whose participant was deleted since: 404, nothing re-created.
    assert_eq!(
        app.delete(&format!("/v1/participants/{id}")).await,
        StatusCode::NO_CONTENT
    );
    let (s7, _, problem) = post("/v1/participants".into(), "create-P-idem", person).await;
    assert_eq!(s7, StatusCode::NOT_FOUND, "{problem}");
    app.stop().await;
}

/// History, changes and trend carry an ETag from the participant's version: a matching
/// If-None-Match gets 304 until a fit is stored, then the view and its tag change.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tracking_views_answer_304_until_the_participants_data_change() {
    let app = TestApp::spawn().await;
    let id = app.participant("P-poll").await;
    let url = format!("/v1/participants/{id}/measurements");
    let (_, m) = app.post(&url, &open_loop_visit("2026-01-05")).await;
    app.wait_for_jobs(&job_ids(&m)).await;
    let get = |path: String, tag: Option<String>| {
        let (client, base, key) = (app.client.clone(), app.base.clone(), app.admin.clone());
        async move {
            let mut r = client.get(format!("{base}{path}")).bearer_auth(key);
            if let Some(t) = tag {
                r = r.header("if-none-match", t);
            }
            let r = r.send().await.unwrap();
            let tag = r
                .headers()
                .get("etag")
                .map(|v| v.to_str().unwrap().to_string());
            (r.status(), tag)
        }
    };
    let mut tags = Vec::new();
    for view in ["history", "changes", "trend.svg?model=open"] {
        let path = format!("/v1/participants/{id}/{view}");
        let (status, tag) = get(path.clone(), None).await;
        assert_eq!(status, StatusCode::OK, "{view}");
        let tag = tag.expect("an ETag");
        let (status, again) = get(path.clone(), Some(tag.clone())).await;
        assert_eq!(status, StatusCode::NOT_MODIFIED, "{view}");
        assert_eq!(again.as_deref(), Some(tag.as_str()));
        tags.push((path, tag));
    }
    assert_ne!(tags[0].1, tags[1].1, "each view has its own tag");
    // A second visit's fit changes every view.
    let (_, m) = app.post(&url, &open_loop_visit("2026-02-02")).await;
    app.wait_for_jobs(&job_ids(&m)).await;
    for (path, old) in tags {
        let (status, tag) = get(path.clone(), Some(old.clone())).await;
        assert_eq!(status, StatusCode::OK, "{path}");
        assert_ne!(tag.unwrap(), old, "{path}");
    }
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

/// The tracking views are built from each fit's stored tracking view, never from the
/// whole report; a rendered view is reused only while the participant's data are
/// unchanged; fits stored before the tracking column get it at the next start.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tracking_views_come_from_stored_tracking_and_follow_every_change() {
    let config = scratch_config();
    let app = TestApp::spawn_from(config.clone(), None).await;
    let pool = hemotwin::store::connect(&app.database_url).await.unwrap();
    let id = app.participant("P-track").await;
    let url = format!("/v1/participants/{id}/measurements");
    let history = format!("/v1/participants/{id}/history");
    let visits = |h: &Value| h["series"][0]["visits"].as_array().map_or(0, Vec::len);
    let (_, m) = app.post(&url, &open_loop_visit("2026-01-05")).await;
    app.wait_for_jobs(&job_ids(&m)).await;
    let (_, first) = app.get(&history).await;
    assert_eq!(visits(&first), 1, "{first}");
    // Reports no longer readable: the views do not need them.
    sqlx::query("UPDATE fits SET result = 'not a report'")
        .execute(&pool)
        .await
        .unwrap();
    let r = app
        .client
        .patch(format!("{}/v1/participants/{id}", app.base))
        .bearer_auth(&app.admin)
        .json(&json!({"cohort": "track"}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::OK);
    let (status, rebuilt) = app.get(&history).await;
    assert_eq!(status, StatusCode::OK, "{rebuilt}");
    assert_eq!(rebuilt["series"], first["series"]);
    for view in ["changes", "trend.svg?model=open"] {
        let r = app
            .client
            .get(format!("{}/v1/participants/{id}/{view}", app.base))
            .bearer_auth(&app.admin)
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), StatusCode::OK, "{view}");
    }
    // A new fit shows at once, though the view before it was rendered and kept.
    let (_, m) = app.post(&url, &open_loop_visit("2026-02-05")).await;
    let jobs = job_ids(&m);
    app.wait_for_jobs(&jobs).await;
    let (_, second) = app.get(&history).await;
    assert_eq!(visits(&second), 2, "{second}");
    // A fit stored without its tracking view (before migration 0008) is left out until
    // the next start computes it from its report.
    sqlx::query("UPDATE fits SET tracking = NULL WHERE job_id = $1")
        .bind(jobs[0])
        .execute(&pool)
        .await
        .unwrap();
    sqlx::query("UPDATE participants SET version = version + 1 WHERE id = $1")
        .bind(id)
        .execute(&pool)
        .await
        .unwrap();
    let (_, without) = app.get(&history).await;
    assert_eq!(visits(&without), 1, "{without}");
    let admin = app.admin.clone();
    app.stop().await;
    let app = TestApp::spawn_from(config, Some(admin)).await;
    sqlx::query("UPDATE participants SET version = version + 1 WHERE id = $1")
        .bind(id)
        .execute(&pool)
        .await
        .unwrap();
    let (_, after_start) = app.get(&history).await;
    assert_json_close(&after_start["series"], &second["series"], "series");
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

/// What-if on a stored fit's twin: the changed parameter, both cycles and the change of
/// each index; a change the model cannot take is refused naming it; the picture draws both.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_fits_twin_answers_what_if_questions() {
    let app = TestApp::spawn().await;
    let id = app.participant("P-twin").await;
    let (_, m) = app
        .post(
            &format!("/v1/participants/{id}/measurements"),
            &open_loop_visit("2026-01-05"),
        )
        .await;
    let jobs = app.wait_for_jobs(&job_ids(&m)).await;
    let fit_url = jobs[0]["fit"].as_str().unwrap().to_string();
    let (_, fit) = app.get(&fit_url).await;
    let (status, w) = app
        .post(
            &format!("{fit_url}/simulate"),
            &json!({"changes": {"r_sys": "-10%", "c_ao": 1.5}, "points": 50}),
        )
        .await;
    assert_eq!(status, StatusCode::OK, "{w}");
    let fitted_r = fit["estimate"]["r_sys"].as_f64().unwrap();
    assert!((w["fitted"]["params"]["r_sys"].as_f64().unwrap() - fitted_r).abs() < 1e-12);
    assert!((w["modified"]["params"]["r_sys"].as_f64().unwrap() - 0.9 * fitted_r).abs() < 1e-12);
    assert_eq!(w["modified"]["params"]["c_ao"], 1.5);
    // The twin carries its fit's doubts.
    assert_eq!(w["fit"]["converged"], fit["convergence"]["converged"]);
    let at_bound: Vec<Value> = fit["uncertainty"]["parameters"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|p| !p["at_bound"].is_null())
        .map(|p| p["name"].clone())
        .collect();
    assert_eq!(w["fit"]["at_bound"], json!(at_bound));
    let not_determined: Vec<Value> = fit["uncertainty"]["parameters"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|p| p["determination"] == "not_determined")
        .map(|p| p["name"].clone())
        .collect();
    assert_eq!(w["fit"]["not_determined"], json!(not_determined));
    assert_eq!(
        w["modified"]["simulation"]["p_ao"]
            .as_array()
            .unwrap()
            .len(),
        50
    );
    let map = &w["indices"]["map"];
    assert!(map["modified"].as_f64() < map["fitted"].as_f64(), "{map}");
    // The fitted twin reproduces the fit's own indices.
    let fitted_p_sys = w["indices"]["p_sys"]["fitted"].as_f64().unwrap();
    let report_p_sys = fit["indices"]["p_sys"].as_f64().unwrap();
    assert!((fitted_p_sys - report_p_sys).abs() < 1e-6 * report_p_sys);
    for (changes, field) in [
        (json!({"c_sv": 5.0}), "changes.c_sv"),
        (json!({"c_ao": "-100%"}), "changes.c_ao"),
        (json!({"r_sys": "lower"}), "changes.r_sys"),
    ] {
        let (status, problem) = app
            .post(&format!("{fit_url}/simulate"), &json!({"changes": changes}))
            .await;
        assert_eq!(
            status,
            StatusCode::UNPROCESSABLE_ENTITY,
            "{changes}: {problem}"
        );
        assert_eq!(problem["errors"][0]["field"], field, "{problem}");
    }
    let svg = app
        .client
        .get(format!(
            "{}{fit_url}/simulate.svg?r_sys=-10%25&c_ao=1.5",
            app.base
        ))
        .bearer_auth(&app.admin)
        .send()
        .await
        .unwrap();
    assert_eq!(svg.status(), StatusCode::OK);
    let text = svg.text().await.unwrap();
    roxmltree::Document::parse(&text).unwrap();
    assert!(
        text.contains("r_sys -10.0 %") && text.contains("modified twin"),
        "{text}"
    );
    let (status, problem) = app.get(&format!("{fit_url}/simulate.svg?x_ao=1")).await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(problem["errors"][0]["field"], "x_ao");
    app.stop().await;
}

/// Cohort statistics over stored fits agree with the same statistics computed from each
/// participant's own history, and a cohort with two pressure kinds asks which.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cohort_variability_and_change_correlations_follow_the_participants_histories() {
    use hemotwin::analysis::stats::{pearson, quartiles};
    let app = TestApp::spawn().await;
    let mut people = Vec::new();
    for k in 0..4 {
        let (status, p) = app
            .post(
                "/v1/participants",
                &json!({"external_id": format!("C-{k}"), "sex": "female", "birth_year": 1960 + k,
                        "height_cm": 160 + 5 * k, "cohort": "trial"}),
            )
            .await;
        assert_eq!(status, StatusCode::CREATED, "{p}");
        let id = p["id"].as_i64().unwrap();
        people.push(id);
        for (v, day) in ["2026-01-05", "2026-02-05", "2026-03-05"]
            .iter()
            .enumerate()
        {
            let params = Params {
                r_sys: truth().r_sys * (1.0 + 0.04 * k as f64 - 0.05 * v as f64 * (k % 2) as f64),
                c_ao: truth().c_ao * (1.0 + 0.03 * v as f64 * (k as f64 - 1.5)),
                ..truth()
            };
            let mut body = noisy_visit(
                &params,
                day,
                Noise {
                    sd: 0.01,
                    seed: (10 * k + v) as u64,
                },
            );
            body["models"] = json!(["open"]);
            let (status, m) = app
                .post(&format!("/v1/participants/{id}/measurements"), &body)
                .await;
            assert_eq!(status, StatusCode::CREATED, "{m}");
        }
    }
    app.running.as_ref().unwrap().drain().await.unwrap();
    let (status, var) = app.get("/v1/cohorts/trial/variability?model=open").await;
    assert_eq!(status, StatusCode::OK, "{var}");
    assert_eq!(
        (var["participants"].as_u64(), var["visits"].as_u64()),
        (Some(4), Some(12))
    );
    // The same from the histories.
    let mut series = Vec::new();
    for id in &people {
        let (_, h) = app
            .get(&format!("/v1/participants/{id}/history?model=open"))
            .await;
        series.push(h["series"][0]["visits"].as_array().unwrap().clone());
    }
    let r_sys = var["parameters"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == "r_sys")
        .unwrap();
    let estimates = |visits: &[Value], name: &str| -> Vec<f64> {
        visits
            .iter()
            .map(|v| v["params"][name].as_f64().unwrap())
            .collect()
    };
    let spreads: Vec<f64> = series
        .iter()
        .map(|v| quartiles(&estimates(v, "r_sys")).unwrap().iqr_over_median)
        .collect();
    let expected = quartiles(&spreads).unwrap();
    assert!((r_sys["multiple_visit"]["median"].as_f64().unwrap() - expected.median).abs() < 1e-12);
    let medians: Vec<f64> = series
        .iter()
        .map(|v| quartiles(&estimates(v, "r_sys")).unwrap().median)
        .collect();
    let population = quartiles(&medians).unwrap();
    assert!(
        (r_sys["population"]["iqr_over_median"].as_f64().unwrap() - population.iqr_over_median)
            .abs()
            < 1e-12
    );
    assert!(r_sys["single_visit"]["median"].as_f64().unwrap() >= 0.0);
    // Changes: model against conventional, pooled over 4 participants x 2 visit pairs.
    let (status, ch) = app.get("/v1/cohorts/trial/changes?model=open").await;
    assert_eq!(status, StatusCode::OK, "{ch}");
    let c_ao = ch["parameters"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == "c_ao")
        .unwrap();
    let (mut model, mut conventional) = (Vec::new(), Vec::new());
    for visits in &series {
        for w in visits.windows(2) {
            let pct = |key: &str| {
                let (a, b) = (
                    w[0][key]["c_ao"].as_f64().unwrap(),
                    w[1][key]["c_ao"].as_f64().unwrap(),
                );
                100.0 * (b - a) / a
            };
            model.push(pct("params"));
            conventional.push(pct("conventional"));
        }
    }
    let expected = pearson(&model, &conventional).unwrap();
    assert_eq!(c_ao["pooled"]["n"], 8);
    assert!(
        (c_ao["pooled"]["r"].as_f64().unwrap() - expected.r).abs() < 1e-12,
        "{c_ao}"
    );
    assert_eq!(c_ao["by_visit_pair"].as_array().unwrap().len(), 2);
    // The tally of resolvable changes is what each participant's /changes says.
    let (mut increases, mut decreases, mut within, mut other) = (0, 0, 0, 0);
    for id in &people {
        let (_, changes) = app
            .get(&format!("/v1/participants/{id}/changes?model=open"))
            .await;
        for pair in changes["series"][0]["consecutive"].as_array().unwrap() {
            let c = &pair["parameters"]["c_ao"];
            let p = c["probability_increase"].as_f64().unwrap();
            match (
                c["resolvable"].as_bool().unwrap(),
                c["reasons"].as_array().unwrap().as_slice(),
            ) {
                (true, _) if p > 0.975 => increases += 1,
                (true, _) => decreases += 1,
                (false, [only]) if only == "within_uncertainty" => within += 1,
                _ => other += 1,
            }
        }
    }
    let tally = &c_ao["change_probability"];
    assert_eq!(tally["pairs"], 8, "{tally}");
    assert_eq!(
        [
            &tally["increases"],
            &tally["decreases"],
            &tally["within_uncertainty"],
            &tally["not_determined_or_converged"]
        ],
        [
            &json!(increases),
            &json!(decreases),
            &json!(within),
            &json!(other)
        ],
        "{tally}"
    );
    assert!(
        increases + decreases > 0,
        "the cohort's C_ao moves by 3-9 % per visit: {tally}"
    );
    assert_eq!(tally["from_posteriors"], 0);
    // Regression to the mean: the z-scored change of R_sys on its baseline, and a
    // random-intercept model over every visit, both as computed from the histories.
    use hemotwin::analysis::stats::{ols, random_intercept_reml, z_scored};
    let changes: Vec<f64> = series
        .iter()
        .map(|v| {
            let e = estimates(v, "r_sys");
            100.0 * (e[2] - e[0]) / e[0]
        })
        .collect();
    let (status, reg) = app
        .get("/v1/cohorts/trial/regression?model=open&parameter=r_sys")
        .await;
    assert_eq!(status, StatusCode::OK, "{reg}");
    let baseline: Vec<f64> = series.iter().map(|v| estimates(v, "r_sys")[0]).collect();
    let direct = ols(&z_scored(&changes).unwrap(), &[baseline], &["baseline"]).unwrap();
    let slope = &reg["parameters"]["fit"]["coefficients"][1];
    assert_eq!(slope["name"], "baseline");
    assert!((slope["estimate"].as_f64().unwrap() - direct.coefficients[1].estimate).abs() < 1e-9);
    assert!((slope["p"].as_f64().unwrap() - direct.coefficients[1].p).abs() < 1e-9);
    assert_eq!(
        reg["parameters"]["participants"].as_array().unwrap().len(),
        4
    );
    let (status, mixed) = app
        .get("/v1/cohorts/trial/regression?model=open&parameter=r_sys&method=mixed")
        .await;
    assert_eq!(status, StatusCode::OK, "{mixed}");
    let all: Vec<f64> = series.iter().flat_map(|v| estimates(v, "r_sys")).collect();
    let visit: Vec<f64> = (0..12).map(|i| (i % 3) as f64).collect();
    let groups: Vec<i64> = people.iter().flat_map(|&p| [p; 3]).collect();
    let direct =
        random_intercept_reml(&z_scored(&all).unwrap(), &[visit], &["visit"], &groups).unwrap();
    let fit = &mixed["parameters"]["fit"];
    assert!((fit["group_variance"].as_f64().unwrap() - direct.group_variance).abs() < 1e-9);
    assert!(
        (fit["coefficients"][1]["estimate"].as_f64().unwrap() - direct.coefficients[1].estimate)
            .abs()
            < 1e-9
    );
    for (query, field) in [
        ("parameter=r_sys&covariates=height", "covariates"),
        ("parameter=x_ao", "parameter"),
        (
            "parameter=r_sys&method=mixed&covariates=baseline",
            "covariates",
        ),
        // Everyone is female: a constant column.
        ("parameter=r_sys&covariates=baseline,sex", "covariates"),
    ] {
        let (status, problem) = app
            .get(&format!("/v1/cohorts/trial/regression?model=open&{query}"))
            .await;
        assert_eq!(
            status,
            StatusCode::UNPROCESSABLE_ENTITY,
            "{query}: {problem}"
        );
        assert_eq!(problem["errors"][0]["field"], field, "{problem}");
    }
    // `hemotwin cohort` answers the same from the database file, errors included.
    let (ok, out) = cohort_cli(&app, &["trial", "variability", "--model", "open"]).await;
    assert!(ok, "{out}");
    assert_eq!(serde_json::from_str::<Value>(&out).unwrap(), var);
    let (ok, out) = cohort_cli(
        &app,
        &[
            "trial",
            "regression",
            "--model",
            "open",
            "--parameter",
            "r_sys",
            "--method",
            "mixed",
        ],
    )
    .await;
    assert!(ok, "{out}");
    assert_eq!(serde_json::from_str::<Value>(&out).unwrap(), mixed);
    let (ok, out) = cohort_cli(&app, &["trial", "regression", "--model", "open"]).await;
    assert!(!ok && out.contains("parameter"), "{out}");
    let (ok, out) = cohort_cli(&app, &["nobody", "changes"]).await;
    assert!(!ok && out.contains("no such fit in this cohort"), "{out}");
    // A second pressure kind: say which.
    let mut carotid = noisy_visit(&truth(), "2026-04-05", Noise::NONE);
    carotid["models"] = json!(["open"]);
    carotid["pressure"]["kind"] = json!("carotid");
    app.post(
        &format!("/v1/participants/{}/measurements", people[0]),
        &carotid,
    )
    .await;
    app.running.as_ref().unwrap().drain().await.unwrap();
    let (status, problem) = app.get("/v1/cohorts/trial/variability?model=open").await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(problem["errors"][0]["field"], "pressure_kind");
    let (status, _) = app
        .get("/v1/cohorts/trial/variability?model=open&pressure_kind=finger")
        .await;
    assert_eq!(status, StatusCode::OK);
    let (status, _) = app.get("/v1/cohorts/nobody/variability").await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    app.stop().await;
}

/// A cohort statistic reads as measurements only estimates that are: by default it leaves
/// out estimates the data do not determine (those at a bound of their box among them)
/// and unconverged fits,
/// counts them in `quality`, and uses every estimate with `estimates=all`. One visit is
/// made with C_ao = 4, above the box's 3, which drives the closed-loop fit onto a bound.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cohort_statistics_leave_out_undetermined_estimates_unless_asked() {
    let app = TestApp::spawn().await;
    let mut people = Vec::new();
    for (k, c_ao) in [(0, [1.0, 1.1]), (1, [1.2, 4.0])] {
        let (_, p) = app
            .post(
                "/v1/participants",
                &json!({"external_id": format!("B-{k}"), "sex": "male", "birth_year": 1955,
                        "height_cm": 175, "cohort": "bounds"}),
            )
            .await;
        let id = p["id"].as_i64().unwrap();
        people.push(id);
        for (v, c) in c_ao.iter().enumerate() {
            let params = Params {
                c_ao: *c,
                ..truth()
            };
            let mut body = visit(&params, &format!("2026-0{}-01", v + 1));
            body["models"] = json!(["closed"]);
            let (status, m) = app
                .post(&format!("/v1/participants/{id}/measurements"), &body)
                .await;
            assert_eq!(status, StatusCode::CREATED, "{m}");
        }
    }
    app.running.as_ref().unwrap().drain().await.unwrap();
    // Per participant and parameter: (estimates, trusted estimates), from the histories.
    let mut counts: std::collections::BTreeMap<String, Vec<(usize, usize)>> = Default::default();
    let mut at_bound = 0;
    for id in &people {
        let (_, h) = app.get(&format!("/v1/participants/{id}/history")).await;
        for visit in h["series"][0]["visits"].as_array().unwrap() {
            let converged = visit["converged"].as_bool().unwrap();
            for (name, u) in visit["uncertainty"].as_object().unwrap() {
                let bound = !u["at_bound"].is_null();
                at_bound += bound as usize;
                let trusted = converged && u["determination"] != "not_determined";
                assert!(!bound || u["determination"] == "not_determined", "{u}");
                let per = counts.entry(name.clone()).or_insert(vec![(0, 0); 2]);
                let k = people.iter().position(|p| p == id).unwrap();
                per[k].0 += 1;
                per[k].1 += trusted as usize;
            }
        }
    }
    assert!(
        at_bound >= 1,
        "the C_ao = 4 visit puts an estimate on a bound"
    );
    let (status, trusted) = app.get("/v1/cohorts/bounds/variability").await;
    assert_eq!(status, StatusCode::OK, "{trusted}");
    assert_eq!(trusted["estimates"], "trusted");
    assert_eq!(trusted["quality"]["fits"], 4);
    let (_, all) = app
        .get("/v1/cohorts/bounds/variability?estimates=all")
        .await;
    assert_eq!(all["estimates"], "all");
    let find = |list: &Value, name: &str| -> Value {
        list.as_array()
            .unwrap()
            .iter()
            .find(|p| p["name"] == name)
            .cloned()
            .unwrap_or(Value::Null)
    };
    for (name, per) in &counts {
        let quality = find(&trusted["quality"]["parameters"], name);
        let untrusted: usize = per.iter().map(|(n, t)| n - t).sum();
        assert_eq!(quality["untrusted"], untrusted, "{name}: {quality}");
        // A participant has a multiple-visit spread with two estimates of the kind used.
        let spread_n = |v: &Value| v["multiple_visit"]["n"].as_u64().unwrap_or(0) as usize;
        let with_two =
            |pick: fn(&(usize, usize)) -> usize| per.iter().filter(|c| pick(c) >= 2).count();
        assert_eq!(
            spread_n(&find(&all["parameters"], name)),
            with_two(|c| c.0),
            "{name}"
        );
        assert_eq!(
            spread_n(&find(&trusted["parameters"], name)),
            with_two(|c| c.1),
            "{name}"
        );
    }
    let (status, problem) = app
        .get("/v1/cohorts/bounds/variability?estimates=some")
        .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(problem["errors"][0]["field"], "estimates");
    app.stop().await;
}

/// Run `hemotwin cohort ARGS` on the app's database: whether it succeeded, and its
/// standard output (or error).
async fn cohort_cli(app: &TestApp, args: &[&str]) -> (bool, String) {
    let mut command = std::process::Command::new(env!("CARGO_BIN_EXE_hemotwin"));
    command
        .arg("cohort")
        .args(args)
        .args(["--database-url", &app.database_url]);
    let out = tokio::task::spawn_blocking(move || command.output().unwrap())
        .await
        .unwrap();
    let text = if out.status.success() {
        out.stdout
    } else {
        out.stderr
    };
    (out.status.success(), String::from_utf8(text).unwrap())
}

/// Paired comparisons over a cohort: closed against open loop on the same visits, and
/// finger against carotid waveforms of the same participant and day.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn paired_tests_compare_models_and_waveform_kinds_on_the_same_visits() {
    use hemotwin::analysis::stats::paired_t;
    let app = TestApp::spawn().await;
    let mut finger_jobs = Vec::new();
    let mut carotid_jobs = Vec::new();
    for k in 0..3u64 {
        let (_, p) = app
            .post(
                "/v1/participants",
                &json!({"external_id": format!("PT-{k}"), "sex": "male", "birth_year": 1970,
                        "height_cm": 175, "cohort": "pairs"}),
            )
            .await;
        let url = format!("/v1/participants/{}/measurements", p["id"]);
        let params = Params {
            r_sys: truth().r_sys * (1.0 + 0.05 * k as f64),
            ..truth()
        };
        let finger = noisy_visit(&params, "2026-05-01", Noise { sd: 0.01, seed: k });
        let (_, m) = app.post(&url, &finger).await;
        finger_jobs.push(job_ids(&m));
        let mut carotid = noisy_visit(
            &params,
            "2026-05-01",
            Noise {
                sd: 0.01,
                seed: 100 + k,
            },
        );
        carotid["pressure"]["kind"] = json!("carotid");
        carotid["models"] = json!(["open"]);
        let (_, m) = app.post(&url, &carotid).await;
        carotid_jobs.push(job_ids(&m));
    }
    let r_sys = |job: &Value| {
        let app = &app;
        let fit = job["fit"].as_str().unwrap().to_string();
        async move { app.get(&fit).await.1["estimate"]["r_sys"].as_f64().unwrap() }
    };
    let (mut open, mut closed, mut carotid) = (Vec::new(), Vec::new(), Vec::new());
    for (f, c) in finger_jobs.iter().zip(&carotid_jobs) {
        let jobs = app.wait_for_jobs(f).await;
        let by_model = |m: &str| jobs.iter().find(|j| j["model"] == m).unwrap().clone();
        open.push(r_sys(&by_model("open")).await);
        closed.push(r_sys(&by_model("closed")).await);
        let c = app.wait_for_jobs(c).await;
        carotid.push(r_sys(&c[0]).await);
    }
    let (status, models) = app
        .get("/v1/cohorts/pairs/paired?parameter=r_sys&compare=models&pressure_kind=finger")
        .await;
    assert_eq!(status, StatusCode::OK, "{models}");
    let direct = paired_t(&open, &closed).unwrap();
    assert_eq!(models["pairs"], 3);
    assert!(
        (models["test"]["t"].as_f64().unwrap() - direct.t).abs() < 1e-9,
        "{models}"
    );
    let (status, kinds) = app
        .get("/v1/cohorts/pairs/paired?parameter=r_sys&compare=pressure_kinds&model=open")
        .await;
    assert_eq!(status, StatusCode::OK, "{kinds}");
    let direct = paired_t(&carotid, &open).unwrap();
    assert!(
        (kinds["test"]["mean_difference"].as_f64().unwrap() - direct.mean_difference).abs() < 1e-12
    );
    assert!((kinds["test"]["p"].as_f64().unwrap() - direct.p).abs() < 1e-9);
    // The closed loop has no carotid fits: no pairs.
    let (status, problem) = app
        .get("/v1/cohorts/pairs/paired?parameter=r_sys&compare=pressure_kinds&model=closed")
        .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(problem["errors"][0]["field"], "compare");
    app.stop().await;
}
