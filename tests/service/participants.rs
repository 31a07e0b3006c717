//! Participants: partial updates, deletion with their data, ids never reused.

use crate::prelude::*;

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
