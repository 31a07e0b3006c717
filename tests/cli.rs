//! The command line as a pipeline uses it: synth → fit, simulate, and one-line errors.

mod common;

use std::process::Command;

fn hemotwin(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_hemotwin"))
        .args(args)
        .output()
        .expect("runs")
}

fn temp(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("hemotwin-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

const PARAMS: &str = r#"{"c_ao":1.13,"c_sv":11.0,"e_max":1.5,"e_min":0.055,"r_mv":0.02,
 "r_sys":1.11,"period":0.85,"t_peak":0.3,"v_tot":300,"z_ao":0.033}"#;

/// `hemotwin synth` of an open-loop visit from [`PARAMS`] with relative `noise`, written
/// to a file named after `name`.
fn synth_open(name: &str, noise: &str) -> std::path::PathBuf {
    let params = temp(&format!("{name}-params.json"));
    std::fs::write(&params, PARAMS).unwrap();
    let measurement = temp(&format!("{name}-measurement.json"));
    let out = hemotwin(&[
        "synth",
        "--model",
        "open",
        "--params",
        params.to_str().unwrap(),
        "--noise",
        noise,
        "--output",
        measurement.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    measurement
}

#[test]
fn synth_then_fit_recovers_the_open_loop_resistance() {
    let measurement = synth_open("synth", "0");
    let out = hemotwin(&[
        "fit",
        "--model",
        "open",
        "--input",
        measurement.to_str().unwrap(),
        "--first",
        "8",
        "--second",
        "6",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let fit: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let r_sys = fit["estimate"]["params"]["r_sys"].as_f64().unwrap();
    assert!((r_sys - 1.11).abs() / 1.11 < 0.02, "r_sys {r_sys}");
    assert_eq!(fit["estimate"]["fits"].as_array().unwrap().len(), 14);
    assert!(fit["bsa_indexed"]["r_sys"].as_f64().unwrap() > 0.0);
    // The likelihood's estimate is its optimum, where the uncertainty is centred.
    assert_eq!(fit["objective"], "likelihood");
    assert_eq!(fit["estimate"]["point"], "best");
    let centre = |f: &serde_json::Value| f["uncertainty"]["parameters"][1]["estimate"].clone();
    assert_eq!(fit["uncertainty"]["parameters"][1]["name"], "r_sys");
    assert_eq!(centre(&fit), fit["estimate"]["params"]["r_sys"]);
    // Paper 2's objective reports the kept fits' mean; the uncertainty stays the
    // likelihood's, centred on its own optimum.
    let out = hemotwin(&[
        "fit",
        "--model",
        "open",
        "--input",
        measurement.to_str().unwrap(),
        "--first",
        "8",
        "--second",
        "6",
        "--objective",
        "paper2",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let paper2: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(paper2["objective"], "paper2");
    assert_eq!(paper2["estimate"]["point"], "mean");
    let likelihood_r = centre(&fit).as_f64().unwrap();
    let r = centre(&paper2).as_f64().unwrap();
    assert!(
        (r - likelihood_r).abs() < 1e-6 * likelihood_r,
        "{r} vs {likelihood_r}"
    );
    assert_ne!(
        paper2["estimate"]["params"]["r_sys"],
        fit["estimate"]["params"]["r_sys"]
    );
}

#[test]
fn simulate_prints_waveforms_and_indices() {
    let params = temp("sim.json");
    std::fs::write(&params, PARAMS).unwrap();
    let out = hemotwin(&[
        "simulate",
        "--model",
        "closed",
        "--params",
        params.to_str().unwrap(),
        "--points",
        "50",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let sim: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(sim["p_ao"].as_array().unwrap().len(), 50);
    let ix = &sim["indices"];
    assert!(ix["p_sys"].as_f64().unwrap() > ix["p_dia"].as_f64().unwrap());
    assert!(sim["convergence"]["residual"].as_f64().unwrap() <= 1e-9);
}

#[test]
fn errors_exit_non_zero_with_one_line_naming_the_problem() {
    let params = temp("bad.json");
    std::fs::write(&params, PARAMS.replace("\"z_ao\":0.033", "\"z_ao\":-1")).unwrap();
    let out = hemotwin(&[
        "simulate",
        "--model",
        "closed",
        "--params",
        params.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(err.contains("z_ao"), "{err}");
    let out = hemotwin(&["fit", "--model", "closed", "--input", "/nonexistent/m.json"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/m.json"));
}

#[test]
fn preprocess_turns_the_pig_csv_recording_into_a_reported_cycle() {
    let data = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/real/pig_invivo_aortic_pq/aortic_pressure_flow_all.csv");
    if !data.exists() {
        assert!(
            std::env::var_os("CI").is_none(),
            "{} is missing under CI",
            data.display()
        );
        return;
    }
    let path = data.to_str().unwrap();
    let out = hemotwin(&[
        "preprocess",
        "--pressure",
        path,
        "--pressure-column",
        "aortic_pressure_mmHg",
        "--flow",
        path,
        "--flow-column",
        "aortic_flow_mL_per_s",
        "--mode",
        "first-clean",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let p: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(p["pressure"].as_array().unwrap().len(), 100);
    assert!((p["period"].as_f64().unwrap() - 0.85).abs() < 0.05);
    let fallbacks = p["report"]["fallbacks"].as_array().unwrap();
    assert_eq!(
        fallbacks.len(),
        2,
        "no cuff values, no stroke volume: {fallbacks:?}"
    );
    let out = hemotwin(&[
        "preprocess",
        "--pressure",
        path,
        "--pressure-column",
        "nope",
        "--flow",
        path,
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("row 1"));
}

/// `fit --wfdb` reads the record as the API's multipart upload does and fits it as the
/// same samples fit from CSV files; a record without its signal file says so.
#[test]
fn fit_reads_a_wfdb_record_as_it_reads_the_same_samples_as_csv() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/wfdb");
    let reference: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("wfdb_reference.json")).unwrap())
            .unwrap();
    let write_csv = |name: &str, column: &str, key: &str, scale: f64| {
        let values = reference["records"]["pig16"][key].as_array().unwrap();
        let mut text = format!("time_s,{column}\n");
        for (k, v) in values.iter().enumerate() {
            text.push_str(&format!(
                "{},{}\n",
                k as f64 / 200.0,
                v.as_f64().unwrap() * scale
            ));
        }
        let path = temp(name);
        std::fs::write(&path, text).unwrap();
        path.to_str().unwrap().to_string()
    };
    let pressure = write_csv("wfdb-p.csv", "p_mmHg", "pressure_mmHg", 1.0);
    let flow = write_csv("wfdb-q.csv", "q_mL_per_s", "flow_L_per_min", 1000.0 / 60.0);
    let cuff = [
        "--model",
        "open",
        "--pressure-kind",
        "aortic",
        "--office-sbp",
        "133.6",
        "--office-dbp",
        "96.7",
        "--sv-lvot",
        "30",
        "--first",
        "6",
        "--second",
        "2",
    ];
    let record = dir.join("pig16");
    let record = record.to_str().unwrap();
    let wfdb_args = [
        "--wfdb",
        record,
        "--pressure-signal",
        "ABP",
        "--flow-signal",
        "Flow",
    ];
    let fit = |inputs: &[&str]| {
        let out = hemotwin(&[&["fit"], inputs, &cuff[..]].concat());
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice::<serde_json::Value>(&out.stdout).unwrap()
    };
    let from_wfdb = fit(&wfdb_args);
    let from_csv = fit(&["--pressure", &pressure, "--flow", &flow]);
    for name in ["r_sys", "c_ao", "e_max", "z_ao", "t_peak"] {
        let (a, b) = (
            from_wfdb["estimate"]["params"][name].as_f64().unwrap(),
            from_csv["estimate"]["params"][name].as_f64().unwrap(),
        );
        // The CSV carries the reference's 9 decimals: the same optimum to 1e-5.
        assert!((a - b).abs() <= 1e-5 * a.abs(), "{name}: {a} vs {b}");
    }
    // `preprocess` reads the record too: the cycle of the same recordings.
    let preprocess = |inputs: &[&str]| {
        let out = hemotwin(&[&["preprocess"], inputs, &cuff[4..10]].concat());
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice::<serde_json::Value>(&out.stdout).unwrap()
    };
    let (a, b) = (
        preprocess(&wfdb_args),
        preprocess(&["--pressure", &pressure, "--flow", &flow]),
    );
    assert_eq!(a["pressure"].as_array().unwrap().len(), 100);
    let period = |v: &serde_json::Value| v["period"].as_f64().unwrap();
    assert!(
        (period(&a) - period(&b)).abs() < 1e-8,
        "{} vs {}",
        period(&a),
        period(&b)
    );
    // The header without its signal file beside it.
    let lonely = temp("lonely.hea");
    std::fs::copy(dir.join("pig16.hea"), &lonely).unwrap();
    let lonely = lonely.with_extension("");
    let out = hemotwin(
        &[
            &["fit", "--wfdb", lonely.to_str().unwrap()],
            &wfdb_args[2..],
            &cuff[..],
        ]
        .concat(),
    );
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("pig16.dat"), "{err}");
}

#[test]
fn profile_prints_the_profiles_and_draws_them() {
    let measurement = synth_open("profile", "0.01");
    let picture = temp("profiles.svg");
    let out = hemotwin(&[
        "profile",
        "--model",
        "open",
        "--input",
        measurement.to_str().unwrap(),
        "--svg",
        picture.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let result: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(
        result["convergence"]["converged"], true,
        "{}",
        result["convergence"]
    );
    let parameters = result["profiles"]["parameters"].as_array().unwrap();
    assert_eq!(parameters.len(), 5);
    assert!(parameters.iter().all(|p| p["identifiability"].is_string()));
    let svg = std::fs::read_to_string(&picture).unwrap();
    assert!(roxmltree::Document::parse(&svg).is_ok());
    assert!(svg.contains("r_sys (mmHg·s/mL)"));
}

#[test]
fn apikey_create_list_and_revoke_on_the_command_line() {
    let url = common::scratch_database(&common::scratch_dir());
    let run = |args: &[&str]| {
        let mut all = vec!["apikey"];
        all.extend_from_slice(args);
        all.extend_from_slice(&["--database-url", &url]);
        let out = hemotwin(&all);
        (
            out.status.success(),
            String::from_utf8_lossy(&out.stdout).to_string(),
            String::from_utf8_lossy(&out.stderr).to_string(),
        )
    };
    let (ok, token, err) = run(&["create", "--role", "admin", "--label", "ops"]);
    assert!(ok && token.trim().starts_with("ht_"), "{err}");
    let (ok, _, err) = run(&["create", "--role", "read", "--label", "board"]);
    assert!(ok, "{err}");
    let scoped = [
        "create", "--role", "write", "--cohort", "site-b", "--cohort", "site-a",
    ];
    let (ok, _, err) = run(&scoped);
    assert!(ok, "{err}");
    let (ok, _, err) = run(&["create", "--role", "admin", "--cohort", "site-a"]);
    assert!(!ok && err.contains("admin key cannot be scoped"), "{err}");
    let (ok, list, _) = run(&["list"]);
    assert!(ok);
    let lines: Vec<&str> = list.lines().collect();
    assert_eq!(lines.len(), 3, "{list}");
    assert!(
        lines[1].starts_with("2\tread\tboard") && lines[1].ends_with("\tevery participant\tactive"),
        "{list}"
    );
    assert!(
        lines[2].starts_with("3\twrite\t-")
            && lines[2].ends_with("\tcohorts site-a,site-b\tactive"),
        "{list}"
    );
    assert!(!list.contains("ht_"), "no secret in the list: {list}");
    let (ok, out, err) = run(&["revoke", "2"]);
    assert!(ok && out.contains("revoked"), "{err}");
    let (_, list, _) = run(&["list"]);
    assert!(
        list.lines().nth(1).unwrap().contains("revoked 20"),
        "{list}"
    );
    // The last admin key stays.
    let (ok, _, err) = run(&["revoke", "1"]);
    assert!(!ok && err.contains("last admin key"), "{err}");
}

#[test]
fn simulate_from_a_fit_answers_a_what_if_and_draws_it() {
    let measurement = synth_open("whatif", "0");
    let out = hemotwin(&[
        "fit",
        "--model",
        "open",
        "--input",
        measurement.to_str().unwrap(),
        "--first",
        "8",
        "--second",
        "6",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let fit = temp("whatif-fit.json");
    std::fs::write(&fit, &out.stdout).unwrap();
    let svg = temp("whatif.svg");
    let out = hemotwin(&[
        "simulate",
        "--from-fit",
        fit.to_str().unwrap(),
        "--change",
        "r_sys=-10%",
        "--change",
        "e_max=2.0",
        "--svg",
        svg.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let w: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let before = w["fitted"]["params"]["r_sys"].as_f64().unwrap();
    let after = w["modified"]["params"]["r_sys"].as_f64().unwrap();
    assert!((after - 0.9 * before).abs() < 1e-12, "{before} → {after}");
    assert_eq!(w["modified"]["params"]["e_max"], 2.0);
    assert!(w["fit"]["converged"].is_boolean(), "{}", w["fit"]);
    // A stronger ventricle against a lower resistance ejects more.
    assert!(w["indices"]["sv"]["change_pct"].as_f64().unwrap() > 0.0);
    assert!(std::fs::read_to_string(&svg).unwrap().contains("<svg"));
    // A closed-loop parameter on an open-loop twin is refused by name.
    let out = hemotwin(&[
        "simulate",
        "--from-fit",
        fit.to_str().unwrap(),
        "--change",
        "v_tot=500",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("v_tot"));
}

#[test]
fn ssrm_prints_the_mape_table_and_draws_the_bars() {
    let svg = temp("ssrm.svg");
    let out = hemotwin(&[
        "ssrm",
        "--scenario",
        "ii",
        "--starts",
        "3",
        "--svg",
        svg.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let table = String::from_utf8(out.stdout).unwrap();
    let rows: Vec<&str> = table.lines().collect();
    assert_eq!(rows.len(), 10, "{table}");
    assert!(rows[0].contains("v_tot") && rows[9].trim_start().starts_with('1'));
    assert_eq!(rows[9].matches("fixed").count(), 8);
    let picture = std::fs::read_to_string(&svg).unwrap();
    roxmltree::Document::parse(&picture).unwrap();
    assert!(picture.contains("9 free") && picture.contains("r_mv"));
    let out = hemotwin(&["ssrm", "--scenario", "XI"]);
    assert!(!out.status.success());
}

#[test]
fn posterior_prints_reproducible_draws_and_refuses_a_malformed_prior() {
    let measurement = synth_open("posterior", "0.02");
    let run = |extra: &[&str]| {
        let mut args = vec![
            "posterior",
            "--model",
            "open",
            "--input",
            measurement.to_str().unwrap(),
            "--sampler-seed",
            "3",
        ];
        args.extend_from_slice(extra);
        hemotwin(&args)
    };
    let out = run(&["--prior", "z_ao=0.05,0.02"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let posterior = &report["posterior"];
    assert_eq!(posterior["sampler"]["chains"], 4);
    assert_eq!(posterior["draws"]["seed"], 3);
    let z_ao = posterior["parameters"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == "z_ao")
        .unwrap();
    assert_eq!(z_ao["prior"]["kind"], "normal");
    let ci = z_ao["ci95"].as_array().unwrap();
    assert!(ci[0].as_f64().unwrap() < ci[1].as_f64().unwrap());
    // The same seed prints the same draws.
    let again = run(&["--prior", "z_ao=0.05,0.02"]);
    let repeat: serde_json::Value = serde_json::from_slice(&again.stdout).unwrap();
    assert_eq!(repeat["posterior"]["draws"], posterior["draws"]);
    let bad = run(&["--prior", "z_ao=0.05"]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("NAME=MEAN,SD"));
    let unknown = run(&["--prior", "c_sv=20,5"]);
    assert!(!unknown.status.success());
    assert!(String::from_utf8_lossy(&unknown.stderr).contains("not a free parameter"));
}

/// The README's example upload, fitted by `hemotwin fit --input` and by the service
/// (`POST /v1/participants/{id}/measurements`), gives the same estimate, intervals and
/// noise levels: one upload format, one preparation, the same defaults.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_example_visit_fits_the_same_on_the_command_line_and_through_the_api() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/example-visit.json");
    let out = hemotwin(&[
        "fit",
        "--model",
        "open",
        "--input",
        path.to_str().unwrap(),
        "--height-cm",
        "165",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let cli: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();

    let app = common::TestApp::spawn().await;
    let (status, participant) = app
        .post(
            "/v1/participants",
            &serde_json::json!({"external_id": "P-example", "sex": "female", "birth_year": 1961, "height_cm": 165}),
        )
        .await;
    assert_eq!(status, reqwest::StatusCode::CREATED, "{participant}");
    let mut upload: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    upload["models"] = serde_json::json!(["open"]);
    let (status, m) = app
        .post(
            &format!("/v1/participants/{}/measurements", participant["id"]),
            &upload,
        )
        .await;
    assert_eq!(status, reqwest::StatusCode::CREATED, "{m}");
    let job = &app.wait_for_jobs(&common::job_ids(&m)).await[0];
    assert_eq!(job["state"], "succeeded", "{job}");
    let api = app.get(job["fit"].as_str().unwrap()).await.1;

    for (name, value) in cli["estimate"]["params"].as_object().unwrap() {
        common::assert_json_close(&api["estimate"][name], value, name);
    }
    let (a, c) = (&api["uncertainty"], &cli["uncertainty"]);
    common::assert_json_close(&a["noise"], &c["noise"], "noise");
    let stated: Vec<f64> = c["noise"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|g| g["stated"] == true)
        .map(|g| g["sd"].as_f64().unwrap())
        .collect();
    // The example's cuff is awake ABPM (3 and 2 mmHg) and its SV 4D flow (5 %).
    assert_eq!(&stated[..2], &[3.0, 2.0]);
    assert_eq!(a["parameters"].as_array().unwrap().len(), 5);
    for (p, q) in a["parameters"]
        .as_array()
        .unwrap()
        .iter()
        .zip(c["parameters"].as_array().unwrap())
    {
        assert_eq!(p["name"], q["name"]);
        common::assert_json_close(&p["ci95"], &q["ci95"], p["name"].as_str().unwrap());
        assert_eq!(p["determination"], q["determination"], "{}", p["name"]);
    }
    app.stop().await;
}

/// `hemotwin fit --fhir … --metadata …` reads the visit as the API reads its `fhir` and
/// `metadata` parts: the same estimate as the visit's JSON upload; a wrong unit is named.
#[test]
fn fit_reads_fhir_observations_as_the_api_does() {
    let visit = common::open_loop_visit("2026-03-03");
    let json_path = temp("fhir-visit.json");
    std::fs::write(&json_path, visit.to_string()).unwrap();
    let bundle = common::fhir_bundle_of(&visit, "P-cli");
    let bundle_path = temp("fhir-bundle.json");
    std::fs::write(&bundle_path, bundle.to_string()).unwrap();
    let metadata_path = temp("fhir-metadata.json");
    let metadata = serde_json::json!({
        "pressure_kind": visit["pressure"]["kind"], "bp_source": visit["bp_source"],
        "sv_source": visit["sv_source"],
    });
    std::fs::write(&metadata_path, metadata.to_string()).unwrap();
    let fit = |args: &[&str]| {
        let out = hemotwin(&[&["fit", "--model", "open"], args].concat());
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice::<serde_json::Value>(&out.stdout).unwrap()
    };
    let from_json = fit(&["--input", json_path.to_str().unwrap()]);
    let from_fhir = fit(&[
        "--fhir",
        bundle_path.to_str().unwrap(),
        "--metadata",
        metadata_path.to_str().unwrap(),
    ]);
    for name in ["r_sys", "c_ao", "z_ao", "e_max"] {
        let x = from_fhir["estimate"]["params"][name].as_f64().unwrap();
        let y = from_json["estimate"]["params"][name].as_f64().unwrap();
        assert!((x - y).abs() <= 1e-6 * y.abs(), "{name}: {x} vs {y}");
    }
    let mut wrong = bundle.clone();
    wrong["entry"][1]["resource"]["valueQuantity"]["code"] = serde_json::json!("mL/s");
    std::fs::write(&bundle_path, wrong.to_string()).unwrap();
    let out = hemotwin(&[
        "fit",
        "--model",
        "open",
        "--fhir",
        bundle_path.to_str().unwrap(),
        "--metadata",
        metadata_path.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("fhir.entry[1].resource.valueQuantity.code"),
        "{stderr}"
    );
}
