//! Keys scoped to cohorts: a site's key sees, lists and changes only its own
//! participants and what belongs to them; everything else answers 404 as if it did not
//! exist. The sweep takes its routes from openapi.yaml, so a new route is swept too.

use crate::prelude::*;

/// A new key of `role` scoped to `cohorts`, made by `POST /v1/keys`: its token and id.
async fn scoped_key(app: &TestApp, role: &str, cohorts: &[&str]) -> (String, i64) {
    let (status, key) = app
        .post(
            "/v1/keys",
            &json!({"role": role, "label": "site", "cohorts": cohorts}),
        )
        .await;
    assert_eq!(status, StatusCode::CREATED, "{key}");
    let mut sorted: Vec<&str> = cohorts.to_vec();
    sorted.sort();
    sorted.dedup();
    assert_eq!(key["cohorts"], json!(sorted), "{key}");
    (
        key["token"].as_str().unwrap().to_string(),
        key["id"].as_i64().unwrap(),
    )
}

/// `method path` with `body` and `key` (none: no Authorization), the answer checked
/// against openapi.yaml.
async fn call(
    app: &TestApp,
    key: Option<&str>,
    method: &str,
    path: &str,
    body: &Value,
) -> (StatusCode, Value) {
    let m = reqwest::Method::from_bytes(method.to_uppercase().as_bytes()).unwrap();
    let mut request = app
        .client
        .request(m, format!("{}{path}", app.base))
        .json(body);
    if let Some(key) = key {
        request = request.bearer_auth(key);
    }
    read_checked(&method.to_uppercase(), path, request.send().await.unwrap()).await
}

/// A participant in `cohort` (none: untagged), made with the admin key.
async fn participant_in(app: &TestApp, external_id: &str, cohort: Option<&str>) -> i64 {
    let (status, p) = app
        .post(
            "/v1/participants",
            &json!({"external_id": external_id, "sex": "female", "birth_year": 1971,
                    "height_cm": 166, "cohort": cohort}),
        )
        .await;
    assert_eq!(status, StatusCode::CREATED, "{p}");
    p["id"].as_i64().unwrap()
}

/// An open-loop visit of participant `id`, fitted: its measurement, fit job and fit ids.
async fn fitted_visit(app: &TestApp, id: i64) -> (i64, i64, i64) {
    let (status, m) = app
        .post(
            &format!("/v1/participants/{id}/measurements"),
            &open_loop_visit("2026-02-02"),
        )
        .await;
    assert_eq!(status, StatusCode::CREATED, "{m}");
    let job = app.wait_for_jobs(&job_ids(&m)).await.remove(0);
    assert_eq!(job["state"], "succeeded", "{job}");
    let fit = job["fit"].as_str().unwrap().rsplit('/').next().unwrap();
    (
        m["id"].as_i64().unwrap(),
        job["id"].as_i64().unwrap(),
        fit.parse().unwrap(),
    )
}

/// The ids of a list's items.
fn ids(list: &Value) -> Vec<i64> {
    list["items"]
        .as_array()
        .unwrap()
        .iter()
        .map(|i| i["id"].as_i64().unwrap())
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_scoped_key_reaches_only_the_participants_of_its_cohorts() {
    let app = TestApp::spawn().await;
    let a = participant_in(&app, "P-site-a", Some("site-a")).await;
    let b = participant_in(&app, "P-site-b", Some("site-b")).await;
    let untagged = participant_in(&app, "P-untagged", None).await;
    let (_, job_a, _) = fitted_visit(&app, a).await;
    let (measurement_b, _, fit_b) = fitted_visit(&app, b).await;
    let (site_a, _) = scoped_key(&app, "write", &["site-a", "site-a"]).await;
    let key = Some(site_a.as_str());

    // Lists hold only the scope's participants and their jobs.
    let (status, list) = call(&app, key, "get", "/v1/participants", &Value::Null).await;
    assert_eq!(status, StatusCode::OK, "{list}");
    assert_eq!(ids(&list), vec![a]);
    let (_, all) = app.get("/v1/participants").await;
    assert_eq!(ids(&all), vec![a, b, untagged]);
    let (_, jobs) = call(&app, key, "get", "/v1/jobs", &Value::Null).await;
    assert_eq!(ids(&jobs), vec![job_a]);
    let query = format!("/v1/jobs?measurement_id={measurement_b}");
    let (status, jobs) = call(&app, key, "get", &query, &Value::Null).await;
    assert_eq!((status, ids(&jobs)), (StatusCode::OK, vec![]));

    // Outside the scope is the same 404 as a participant that never existed.
    let (status, unknown) = call(&app, key, "get", "/v1/participants/424242", &Value::Null).await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    for other in [b, untagged] {
        let path = format!("/v1/participants/{other}");
        let (status, problem) = call(&app, key, "get", &path, &Value::Null).await;
        assert_eq!(status, StatusCode::NOT_FOUND, "{problem}");
        assert_eq!(problem["detail"], unknown["detail"]);
        assert_eq!(problem["title"], unknown["title"]);
        // Nor can it be changed or deleted.
        let (status, _) = call(&app, key, "patch", &path, &json!({"height_cm": 150})).await;
        assert_eq!(status, StatusCode::NOT_FOUND);
        let (status, _) = call(&app, key, "delete", &path, &Value::Null).await;
        assert_eq!(status, StatusCode::NOT_FOUND);
        let (status, kept) = app.get(&path).await;
        assert_eq!(status, StatusCode::OK);
        assert_eq!(kept["height_cm"], 166.0, "{kept}");
    }
    // A study of another site's fit is refused as one of no fit.
    let study = |fit: i64| json!({"fit_id": fit, "samples": 16, "bootstrap": 10});
    let (status, refused) =
        call(&app, key, "post", "/v1/analyses/sensitivity", &study(fit_b)).await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{refused}");
    let (_, missing) = call(
        &app,
        key,
        "post",
        "/v1/analyses/sensitivity",
        &study(424242),
    )
    .await;
    assert_eq!(
        refused["errors"][0]["message"]
            .as_str()
            .unwrap()
            .replace(&fit_b.to_string(), "N"),
        missing["errors"][0]["message"]
            .as_str()
            .unwrap()
            .replace("424242", "N"),
    );
    // Another cohort's statistics do not exist for it.
    let (status, _) = call(
        &app,
        key,
        "get",
        "/v1/cohorts/site-b/variability",
        &Value::Null,
    )
    .await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    let (status, _) = app.get("/v1/cohorts/site-b/variability?model=open").await;
    assert_ne!(status, StatusCode::NOT_FOUND, "the admin key reads it");

    // It creates participants in its cohorts only, and cannot move one out of them.
    let new = |cohort: Value| {
        json!({"external_id": "P-new", "sex": "male", "birth_year": 1980, "height_cm": 180,
               "cohort": cohort})
    };
    for cohort in [Value::Null, json!("site-b")] {
        let (status, problem) = call(&app, key, "post", "/v1/participants", &new(cohort)).await;
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{problem}");
        assert_eq!(problem["errors"][0]["field"], "cohort", "{problem}");
    }
    let (status, made) = call(&app, key, "post", "/v1/participants", &new(json!("site-a"))).await;
    assert_eq!(status, StatusCode::CREATED, "{made}");
    let path = format!("/v1/participants/{a}");
    for cohort in [Value::Null, json!("site-b")] {
        let (status, problem) = call(&app, key, "patch", &path, &json!({"cohort": cohort})).await;
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{problem}");
    }
    let (status, moved) = call(&app, key, "patch", &path, &json!({"height_cm": 170})).await;
    assert_eq!(
        (status, &moved["cohort"]),
        (StatusCode::OK, &json!("site-a"))
    );
    let (_, list) = call(&app, key, "get", "/v1/participants", &Value::Null).await;
    assert_eq!(ids(&list), vec![a, made["id"].as_i64().unwrap()]);

    // A key of two cohorts reaches both; unscoped keys reach everyone as before.
    let (both, _) = scoped_key(&app, "read", &["site-b", "site-a"]).await;
    let (_, list) = call(&app, Some(&both), "get", "/v1/participants", &Value::Null).await;
    assert_eq!(ids(&list).len(), 3);
    let reader = app.key(Role::Read).await;
    let (_, list) = call(&app, Some(&reader), "get", "/v1/participants", &Value::Null).await;
    assert_eq!(ids(&list).len(), 4);

    // An admin key cannot be scoped; nor can a key have an empty scope.
    for bad in [
        json!({"role": "admin", "cohorts": ["site-a"]}),
        json!({"role": "read", "cohorts": []}),
        json!({"role": "read", "cohorts": [""]}),
    ] {
        let (status, problem) = app.post("/v1/keys", &bad).await;
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{bad}: {problem}");
        assert_eq!(problem["errors"][0]["field"], "cohorts", "{problem}");
    }
    // The refused reads are in the audit trail, naming the participant tried.
    let (_, trail) = app.get(&format!("/v1/audit?participant_id={b}")).await;
    assert!(
        trail["items"]
            .as_array()
            .unwrap()
            .iter()
            .any(|e| e["method"] == "DELETE" && e["status"] == 404),
        "{trail}"
    );
    app.stop().await;
}

/// Every route from openapi.yaml, with no key, a read, write and admin key, a write key
/// scoped to the cohort of the participant (or webhook) the route names and one scoped
/// to another cohort: 401 and 403 where the roles say, 404 for the key outside the scope
/// wherever the route names a participant's resource, a cohort or a webhook, and the
/// same answer for the key inside the scope as for an unscoped key.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_route_answers_each_role_and_scope_as_documented() {
    let app = TestApp::spawn().await;
    let a = participant_in(&app, "P-sweep", Some("site-a")).await;
    // A webhook of the cohort, told of the jobs below (its receiver is not listening:
    // the deliveries stay pending).
    let (status, webhook) = app
        .post(
            "/v1/webhooks",
            &json!({"url": "http://127.0.0.1:9/hook", "events": ["profile.succeeded"],
                    "cohort": "site-a"}),
        )
        .await;
    assert_eq!(status, StatusCode::CREATED, "{webhook}");
    let webhook = webhook["id"].as_i64().unwrap();
    let (measurement, job, fit) = fitted_visit(&app, a).await;
    let mut queued = Vec::new();
    for (path, body) in [
        (format!("/v1/fits/{fit}/profiles"), json!({})),
        (format!("/v1/fits/{fit}/posterior"), json!({"seed": 1})),
        (
            "/v1/analyses/sensitivity".to_string(),
            json!({"fit_id": fit, "samples": 16, "bootstrap": 10}),
        ),
    ] {
        let (status, job) = app.post(&path, &body).await;
        assert_eq!(status, StatusCode::ACCEPTED, "{path}: {job}");
        queued.push(job["id"].as_i64().unwrap());
    }
    let analysis = queued[2];
    for done in app.wait_for_jobs(&queued).await {
        assert_eq!(done["state"], "succeeded", "{done}");
    }
    let (_, deliveries) = app.get(&format!("/v1/webhooks/{webhook}/deliveries")).await;
    let delivery = deliveries["items"][0]["id"]
        .as_i64()
        .expect("the profiles' event");
    let read = app.key(Role::Read).await;
    let write = app.key(Role::Write).await;
    let (inside, _) = scoped_key(&app, "write", &["site-a"]).await;
    let (outside, _) = scoped_key(&app, "write", &["site-b"]).await;
    // The key the key routes name (the admin's DELETE revokes it).
    let (_, spare) = scoped_key(&app, "read", &["site-c"]).await;

    let mut operations = contract::operations();
    // Deletions last, the participant's the very last, so every other route meets the
    // stored resources.
    operations.sort_by_key(|(method, path)| (method == "delete", path == "/v1/participants/{id}"));
    for (method, template) in &operations {
        let resource = template.split('/').nth(2).unwrap_or_default();
        let id = match resource {
            "participants" => a,
            "measurements" => measurement,
            "fits" => fit,
            "jobs" => job,
            "analyses" => analysis,
            "webhooks" => webhook,
            _ => spare,
        };
        let path = template
            .replace("{id}", &id.to_string())
            .replace("{delivery_id}", &delivery.to_string())
            .replace("{tag}", "site-a");
        // The visit is fitted by the open loop; these views default to the closed one.
        let path = if resource == "cohorts" || template.ends_with("/trend.svg") {
            format!("{path}?model=open")
        } else {
            path
        };
        let secured = template.starts_with("/v1/");
        let admin_only = template.starts_with("/v1/keys") || template.starts_with("/v1/audit");
        // Webhooks say where the service posts: read keys do not see them.
        let write_only = template.starts_with("/v1/webhooks");
        let scoped = secured && !admin_only && (template.contains("{id}") || resource == "cohorts");
        let safe = method == "get";
        let body = json!({});
        let mut answers = Vec::new();
        for (who, key) in [
            ("no key", None),
            ("read", Some(&read)),
            ("outside", Some(&outside)),
            ("inside", Some(&inside)),
            ("write", Some(&write)),
            ("admin", Some(&app.admin)),
        ] {
            let (status, _) = call(&app, key.map(String::as_str), method, &path, &body).await;
            answers.push((who, status));
        }
        let status_of = |who: &str| answers.iter().find(|(w, _)| *w == who).unwrap().1;
        let context = format!("{method} {path}: {answers:?}");
        let refused = |s: StatusCode| s == StatusCode::UNAUTHORIZED || s == StatusCode::FORBIDDEN;
        if secured {
            assert_eq!(status_of("no key"), StatusCode::UNAUTHORIZED, "{context}");
        } else {
            assert!(answers.iter().all(|(_, s)| !refused(*s)), "{context}");
            continue;
        }
        if admin_only {
            for who in ["read", "outside", "inside", "write"] {
                assert_eq!(status_of(who), StatusCode::FORBIDDEN, "{who}: {context}");
            }
            assert!(!refused(status_of("admin")), "{context}");
            continue;
        }
        if safe && !write_only {
            assert!(!refused(status_of("read")), "{context}");
        } else {
            assert_eq!(status_of("read"), StatusCode::FORBIDDEN, "{context}");
        }
        for who in ["inside", "write", "admin"] {
            assert!(!refused(status_of(who)), "{who}: {context}");
        }
        if scoped {
            assert_eq!(status_of("outside"), StatusCode::NOT_FOUND, "{context}");
            if safe {
                assert_eq!(status_of("inside"), status_of("write"), "{context}");
            }
            // The resource is there, so the 404 is the scope's. Only SSRM studies are
            // drawn, and they concern no participant: the drawing of the participant's
            // sensitivity study is missing for every key.
            if *template != "/v1/analyses/{id}/plot.svg" {
                assert_ne!(status_of("inside"), StatusCode::NOT_FOUND, "{context}");
            }
        } else if safe {
            assert_eq!(status_of("outside"), status_of("write"), "{context}");
            assert_eq!(status_of("inside"), status_of("write"), "{context}");
        } else {
            assert_eq!(status_of("outside"), status_of("inside"), "{context}");
        }
    }
    app.stop().await;
}
