//! Uploads: validation, raw recordings, multipart CSV, limits, lists and retries.

use crate::prelude::*;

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

/// A WFDB record (`tests/fixtures/wfdb`, 5 s of the pig recording) uploads as the same
/// samples do as CSV parts: the same preprocessing report and period. A record short of
/// a part or a field, or mixed with CSV parts, is refused naming it; nothing is stored.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_wfdb_record_uploads_as_its_samples_do_as_csv_and_bad_records_are_refused() {
    use reqwest::multipart::{Form, Part};
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/wfdb");
    let header = std::fs::read_to_string(dir.join("pig16.hea")).unwrap();
    let dat = std::fs::read(dir.join("pig16.dat")).unwrap();
    let reference: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("wfdb_reference.json")).unwrap())
            .unwrap();
    let values = |key: &str, scale: f64| -> Vec<f64> {
        reference["records"]["pig16"][key]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap() * scale)
            .collect()
    };
    let csv = |column: &str, v: &[f64]| -> String {
        let rows: String = (0..v.len())
            .map(|k| format!("{},{}\n", k as f64 / 200.0, v[k]))
            .collect();
        format!("time_s,{column}\n{rows}")
    };
    let p_csv = csv("aortic_pressure_mmHg", &values("pressure_mmHg", 1.0));
    let q_csv = csv(
        "aortic_flow_mL_per_s",
        &values("flow_L_per_min", 1000.0 / 60.0),
    );

    // No worker: the uploads are compared as stored, not fitted.
    let app = TestApp::spawn_configured(8 * 1024 * 1024, 1000, true).await;
    let id = app.participant("P-wfdb").await;
    let url = format!("{}/v1/participants/{id}/measurements", app.base);
    let metadata = json!({
        "day_label": "baseline", "weight_kg": 70.0, "height_cm": 150.0,
        "sbp": 133.6, "dbp": 96.7, "bp_source": "office", "sv": 30.0, "sv_source": "lvot",
        "pressure_kind": "aortic", "preprocessing": {"mode": "average"}, "models": ["open"],
    });
    let mut wfdb_metadata = metadata.clone();
    wfdb_metadata["pressure_signal"] = json!("ABP");
    wfdb_metadata["flow_signal"] = json!("Flow");
    let send = |form: Form| {
        app.client
            .post(&url)
            .bearer_auth(&app.admin)
            .multipart(form)
            .send()
    };
    let wfdb_form = |metadata: &Value| {
        Form::new()
            .text("metadata", metadata.to_string())
            .part(
                "wfdb_header",
                Part::text(header.clone()).file_name("pig16.hea"),
            )
            .part("wfdb_dat", Part::bytes(dat.clone()).file_name("pig16.dat"))
    };
    let r = send(wfdb_form(&wfdb_metadata)).await.unwrap();
    let status = r.status();
    let from_wfdb: Value = r.json().await.unwrap();
    assert_eq!(status, StatusCode::CREATED, "{from_wfdb}");
    let form = Form::new()
        .text("metadata", metadata.to_string())
        .part("pressure", Part::text(p_csv.clone()).file_name("p.csv"))
        .part("flow", Part::text(q_csv).file_name("q.csv"));
    let r = send(form).await.unwrap();
    let status = r.status();
    let from_csv: Value = r.json().await.unwrap();
    assert_eq!(status, StatusCode::CREATED, "{from_csv}");
    assert!(
        from_wfdb["preprocessing"]["pressure_beats_found"]
            .as_i64()
            .unwrap()
            >= 4,
        "{from_wfdb}"
    );
    // The CSV carries the reference's 9 decimals and explicit times: equal to 1e-8.
    assert!(
        nearly_equal(
            &from_wfdb["preprocessing"],
            &from_csv["preprocessing"],
            1e-8
        ),
        "{}\n{}",
        from_wfdb["preprocessing"],
        from_csv["preprocessing"]
    );
    let period = |m: &Value| m["period"].as_f64().unwrap();
    assert!((period(&from_wfdb) - period(&from_csv)).abs() < 1e-8);
    assert_eq!(app.stored(id).await, (2, 2));

    // Refusals name the part or field; nothing more is stored.
    let problem = |r: reqwest::Response| async move {
        assert_eq!(r.status(), StatusCode::UNPROCESSABLE_ENTITY);
        let p: Value = r.json().await.unwrap();
        (
            p["errors"][0]["field"].as_str().unwrap().to_string(),
            p["errors"][0]["message"].as_str().unwrap().to_string(),
        )
    };
    let no_dat = Form::new()
        .text("metadata", wfdb_metadata.to_string())
        .part(
            "wfdb_header",
            Part::text(header.clone()).file_name("pig16.hea"),
        );
    let (field, message) = problem(send(no_dat).await.unwrap()).await;
    assert_eq!(field, "wfdb_dat");
    assert!(
        message.contains("`pig16.dat`") && message.contains("missing"),
        "{message}"
    );
    let (field, message) = problem(send(wfdb_form(&metadata)).await.unwrap()).await;
    assert_eq!(field, "metadata.pressure_signal", "{message}");
    let mut wrong = wfdb_metadata.clone();
    wrong["flow_signal"] = json!("ECG");
    let (field, message) = problem(send(wfdb_form(&wrong)).await.unwrap()).await;
    assert_eq!(field, "metadata.flow_signal");
    assert!(message.contains("no signal `ECG`"), "{message}");
    // A corrupt signal file names the file part; a header that cannot be read, its own.
    let short = Form::new()
        .text("metadata", wfdb_metadata.to_string())
        .part(
            "wfdb_header",
            Part::text(header.clone()).file_name("pig16.hea"),
        )
        .part(
            "wfdb_dat",
            Part::bytes(dat[..3].to_vec()).file_name("pig16.dat"),
        );
    let (field, message) = problem(send(short).await.unwrap()).await;
    assert_eq!(field, "wfdb_dat", "{message}");
    let garbled = Form::new()
        .text("metadata", wfdb_metadata.to_string())
        .part(
            "wfdb_header",
            Part::text("not a header").file_name("pig16.hea"),
        )
        .part("wfdb_dat", Part::bytes(dat.clone()).file_name("pig16.dat"));
    let (field, message) = problem(send(garbled).await.unwrap()).await;
    assert_eq!(field, "wfdb_header", "{message}");
    let mixed = wfdb_form(&wfdb_metadata).part("pressure", Part::text(p_csv).file_name("p.csv"));
    let (_, message) = problem(send(mixed).await.unwrap()).await;
    assert!(message.contains("send one of"), "{message}");
    assert_eq!(app.stored(id).await, (2, 2));
    app.stop().await;
}

/// Whether `a` and `b` are the same JSON but for numbers, which agree within `tol`
/// relative to their size (at least 1).
fn nearly_equal(a: &Value, b: &Value, tol: f64) -> bool {
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => {
            let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
            (x - y).abs() <= tol * x.abs().max(y.abs()).max(1.0)
        }
        (Value::Array(x), Value::Array(y)) => {
            x.len() == y.len() && x.iter().zip(y).all(|(x, y)| nearly_equal(x, y, tol))
        }
        (Value::Object(x), Value::Object(y)) => {
            x.len() == y.len()
                && x.iter()
                    .all(|(k, v)| y.get(k).is_some_and(|w| nearly_equal(v, w, tol)))
        }
        _ => a == b,
    }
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

/// A finger visit asking for the transfer to central pressure: the measurement says what
/// was done; any other kind of pressure is refused naming `transfer`, storing nothing.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_finger_visit_is_turned_into_central_pressure_when_asked() {
    let app = TestApp::spawn_configured(8 * 1024 * 1024, 1000, true).await;
    let id = app.participant("P-central").await;
    let mut body = visit(&truth(), "2026-01-05");
    assert_eq!(body["pressure"]["kind"], "finger");
    body["transfer"] = json!("brachial_to_aortic");
    let (status, m) = app
        .post(&format!("/v1/participants/{id}/measurements"), &body)
        .await;
    assert_eq!(status, StatusCode::CREATED, "{m}");
    let (_, full) = app.get(&format!("/v1/measurements/{}", m["id"])).await;
    let report = &full["transfer"];
    assert_eq!(report["transfer"], "brachial_to_aortic", "{full}");
    assert!(
        report["central_sbp"].as_f64() < report["peripheral_sbp"].as_f64(),
        "{report}"
    );
    assert_eq!(full["input"]["transfer"], "brachial_to_aortic");
    body["pressure"]["kind"] = json!("carotid");
    let (status, problem) = app
        .post(&format!("/v1/participants/{id}/measurements"), &body)
        .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{problem}");
    assert_eq!(problem["errors"][0]["field"], "transfer", "{problem}");
    assert_eq!(
        app.stored(id).await.0,
        1,
        "the refused upload stored nothing"
    );
    app.stop().await;
}
