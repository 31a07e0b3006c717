//! FHIR R4: a fit as an `Observation`, valid against the FHIR R4 JSON schema
//! (tests/fixtures/fhir/make_schema.sh says where it comes from), and saying what
//! `GET /v1/fits/{id}` says.

use crate::prelude::*;
use std::io::Read;

/// The validator of the FHIR R4 JSON schema's definition `name` (e.g. `Observation`).
fn fhir_validator(name: &str) -> jsonschema::Validator {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/fhir/fhir.schema.json.gz"
    );
    let mut text = String::new();
    flate2::read::GzDecoder::new(std::fs::File::open(path).unwrap())
        .read_to_string(&mut text)
        .unwrap();
    let schema: Value = serde_json::from_str(&text).unwrap();
    assert_eq!(schema["id"], "http://hl7.org/fhir/json-schema/4.0");
    let root = json!({
        "$schema": "http://json-schema.org/draft-06/schema#",
        "$ref": format!("#/definitions/{name}"),
        "definitions": schema["definitions"],
    });
    jsonschema::draft6::new(&root).unwrap()
}

fn errors(validator: &jsonschema::Validator, instance: &Value) -> Vec<String> {
    validator
        .iter_errors(instance)
        .take(5)
        .map(|e| format!("{} at {}: {e}", e.schema_path(), e.instance_path()))
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_fit_is_a_valid_fhir_observation_that_says_what_the_fit_says() {
    let app = TestApp::spawn().await;
    let id = app.participant("P-fhir").await;
    let (status, m) = app
        .post(
            &format!("/v1/participants/{id}/measurements"),
            &open_loop_visit("2026-02-02"),
        )
        .await;
    assert_eq!(status, StatusCode::CREATED, "{m}");
    let job = app.wait_for_jobs(&job_ids(&m)).await.remove(0);
    let fit_path = job["fit"].as_str().unwrap().to_string();
    let (_, fit) = app.get(&fit_path).await;

    let response = app
        .client
        .get(format!("{}{fit_path}/fhir", app.base))
        .bearer_auth(&app.admin)
        .send()
        .await
        .unwrap();
    assert_eq!(response.headers()["content-type"], "application/fhir+json");
    let (status, observation) = read_checked("GET", &format!("{fit_path}/fhir"), response).await;
    assert_eq!(status, StatusCode::OK, "{observation}");

    let validator = fhir_validator("Observation");
    let found = errors(&validator, &observation);
    assert!(found.is_empty(), "{found:#?}\n{observation:#}");
    // The validator is not blind: a status FHIR does not have, a component without its
    // code, and a string value are refused.
    for (pointer, wrong) in [
        ("/status", json!("done")),
        ("/component/0/code", json!(null)),
        ("/component/0/valueQuantity/value", json!("1.2")),
    ] {
        let mut broken = observation.clone();
        *broken.pointer_mut(pointer).unwrap() = wrong;
        if broken.pointer(pointer) == Some(&Value::Null) {
            broken["component"][0]
                .as_object_mut()
                .unwrap()
                .remove("code");
        }
        assert!(!errors(&validator, &broken).is_empty(), "{pointer}");
    }

    // It says what the fit says.
    assert_eq!(observation["resourceType"], "Observation");
    assert_eq!(observation["subject"]["identifier"]["value"], "P-fhir");
    assert_eq!(observation["effectiveDateTime"], "2026-02-02");
    assert_eq!(observation["method"]["coding"][0]["code"], "open");
    assert_eq!(
        observation["derivedFrom"][0]["identifier"]["value"],
        m["id"].as_i64().unwrap().to_string()
    );
    let all = observation["component"].as_array().unwrap();
    let in_system = |system: &str| -> Vec<&Value> {
        all.iter()
            .filter(|c| c["code"]["coding"][0]["system"] == system)
            .collect()
    };
    let components = in_system("urn:hemotwin:fhir:parameter");
    assert_eq!(components.len(), Circulation::Open.parameters().len());
    // Then the isolated Windkessel's three, as the fit reports them.
    let windkessel = &fit["windkessel"];
    assert_eq!(windkessel["convergence"]["converged"], true, "{windkessel}");
    let beside = in_system("urn:hemotwin:fhir:windkessel-parameter");
    assert_eq!(beside.len(), 3);
    assert_eq!(all.len(), components.len() + 3);
    let windkessel_free = windkessel["uncertainty"]["parameters"].as_array().unwrap();
    for component in beside {
        let name = component["code"]["coding"][0]["code"].as_str().unwrap();
        assert_eq!(
            component["valueQuantity"]["value"],
            windkessel["estimate"][name]
        );
        let p = windkessel_free.iter().find(|p| p["name"] == name).unwrap();
        let label = &component["interpretation"][0]["coding"][0]["code"];
        assert_eq!(label, &p["determination"], "{name}");
        let range = &component["extension"][0]["valueRange"];
        assert_eq!(range["low"]["value"], p["ci95"][0], "{name}");
        assert_eq!(range["high"]["value"], p["ci95"][1], "{name}");
    }
    let free = fit["uncertainty"]["parameters"].as_array().unwrap();
    for component in &components {
        let name = component["code"]["coding"][0]["code"].as_str().unwrap();
        let value = &component["valueQuantity"];
        assert_eq!(value["value"], fit["estimate"][name], "{name}");
        assert_eq!(value["system"], "http://unitsofmeasure.org");
        let label = &component["interpretation"][0]["coding"][0]["code"];
        match free.iter().find(|p| p["name"] == name) {
            Some(p) => {
                assert_eq!(label, &p["determination"], "{name}");
                let range = &component["extension"][0]["valueRange"];
                assert_eq!(range["low"]["value"], p["ci95"][0], "{name}");
                assert_eq!(range["high"]["value"], p["ci95"][1], "{name}");
            }
            None => {
                assert_eq!(label, "fixed", "{name}");
                assert!(component.get("extension").is_none(), "{name}");
            }
        }
    }
    let r_sys = components
        .iter()
        .find(|c| c["code"]["coding"][0]["code"] == "r_sys")
        .unwrap();
    assert_eq!(r_sys["valueQuantity"]["code"], "mm[Hg].s/mL");
    let (status, _) = app.get("/v1/fits/424242/fhir").await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_fhir_bundle_uploads_the_same_visit_as_its_json() {
    let app = TestApp::spawn().await;
    let id = app.participant("P-fhir-in").await;
    let visit = open_loop_visit("2026-03-03");
    let bundle = fhir_bundle_of(&visit, "P-fhir-in");
    let found = errors(&fhir_validator("Bundle"), &bundle);
    assert!(
        found.is_empty(),
        "the test's own Bundle is valid FHIR R4: {found:#?}"
    );
    let metadata = json!({
        "pressure_kind": visit["pressure"]["kind"], "bp_source": visit["bp_source"],
        "sv_source": visit["sv_source"], "models": ["open"],
    });
    let url = format!("{}/v1/participants/{id}/measurements", app.base);
    let send = |bundle: &Value, metadata: &Value| {
        let form = reqwest::multipart::Form::new()
            .text("metadata", metadata.to_string())
            .part(
                "fhir",
                reqwest::multipart::Part::text(bundle.to_string()).file_name("visit.json"),
            );
        app.client
            .post(&url)
            .bearer_auth(&app.admin)
            .multipart(form)
            .send()
    };
    let path = format!("/v1/participants/{id}/measurements");
    let (status, from_fhir) =
        read_checked("POST", &path, send(&bundle, &metadata).await.unwrap()).await;
    assert_eq!(status, StatusCode::CREATED, "{from_fhir}");
    let (status, from_json) = app.post(&path, &visit).await;
    assert_eq!(status, StatusCode::CREATED, "{from_json}");
    // The same visit: the stored values, date and cycle agree (to the units' rounding).
    let close = |a: &Value, b: &Value, what: &str| {
        let (x, y) = (a.as_f64().unwrap(), b.as_f64().unwrap());
        assert!(
            (x - y).abs() <= 1e-9 * y.abs().max(1.0),
            "{what}: {x} vs {y}"
        );
    };
    for field in ["measured_on", "pressure_kind"] {
        assert_eq!(from_fhir[field], from_json[field], "{field}");
    }
    for field in ["period", "bsa"] {
        close(&from_fhir[field], &from_json[field], field);
    }
    let (a, b) = (&from_fhir["input"], &from_json["input"]);
    for field in ["sbp", "dbp", "sv", "weight_kg"] {
        close(&a[field], &b[field], field);
    }
    for signal in ["pressure", "flow"] {
        let (x, y) = (
            a[signal]["samples"].as_array().unwrap(),
            b[signal]["samples"].as_array().unwrap(),
        );
        assert_eq!(x.len(), y.len(), "{signal}");
        for (x, y) in x.iter().zip(y) {
            close(x, y, signal);
        }
        close(
            &a[signal]["sampling_rate_hz"],
            &b[signal]["sampling_rate_hz"],
            signal,
        );
    }
    let fits: Vec<Value> = app
        .wait_for_jobs(&[job_ids(&from_fhir), job_ids(&from_json)].concat())
        .await;
    let (_, a) = app.get(fits[0]["fit"].as_str().unwrap()).await;
    let (_, b) = app.get(fits[1]["fit"].as_str().unwrap()).await;
    for name in ["r_sys", "c_ao", "z_ao", "e_max"] {
        let (x, y) = (
            a["estimate"][name].as_f64().unwrap(),
            b["estimate"][name].as_f64().unwrap(),
        );
        assert!((x - y).abs() <= 1e-6 * y.abs(), "{name}: {x} vs {y}");
    }

    // What is wrong is named; nothing is stored.
    let (_, before) = app.get(&path).await;
    let mut wrong_unit = bundle.clone();
    wrong_unit["entry"][3]["resource"]["valueSampledData"]["origin"]["code"] = json!("cm[H2O]");
    let mut other_subject = bundle.clone();
    other_subject["entry"][1]["resource"]["subject"]["identifier"]["value"] = json!("P-other");
    let mut no_flow = bundle.clone();
    no_flow["entry"].as_array_mut().unwrap().pop();
    let mut with_sbp = metadata.clone();
    with_sbp["sbp"] = json!(120.0);
    for (bundle, metadata, field) in [
        (
            &wrong_unit,
            &metadata,
            "fhir.entry[3].resource.valueSampledData.origin.code",
        ),
        (&other_subject, &metadata, "fhir.entry[1].resource.subject"),
        (&no_flow, &metadata, "fhir"),
        (&bundle, &with_sbp, "metadata.sbp"),
    ] {
        let (status, problem) =
            read_checked("POST", &path, send(bundle, metadata).await.unwrap()).await;
        assert_eq!(
            status,
            StatusCode::UNPROCESSABLE_ENTITY,
            "{field}: {problem}"
        );
        assert_eq!(problem["errors"][0]["field"], field, "{problem}");
    }
    let (_, after) = app.get(&path).await;
    assert_eq!(after["items"], before["items"]);
    app.stop().await;
}
