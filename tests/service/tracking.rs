//! History, changes and the trend: what a dashboard polls, and when it changes.

use crate::prelude::*;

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
    for v in series[0]["visits"].as_array().unwrap() {
        let wk = v["windkessel"].as_object().unwrap();
        assert_eq!(wk.len(), 3, "{v}");
        assert_eq!(wk["r_sys"]["determination"], "determined", "{v}");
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
            // The isolated Windkessel beside the model sees the same change.
            let wk = c["windkessel_change_pct"].as_f64().unwrap();
            assert!(
                (wk - truth_pct).abs() <= 3.0,
                "{} {name}: isolated Windkessel change {wk:.2} % vs {truth_pct} %",
                s["model"]
            );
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
    // The isolated Windkessel's pressure beside the model's, its estimates in the legend.
    assert!(
        plot.texts
            .iter()
            .any(|t| t.starts_with("isolated Windkessel pressure: r_sys")),
        "no isolated Windkessel in {:?}",
        plot.texts
    );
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
