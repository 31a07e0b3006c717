//! What-if on a twin and cohort statistics, through the API and `hemotwin cohort`.

use crate::prelude::*;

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
    let mut central_jobs = Vec::new();
    let mut participants = Vec::new();
    for k in 0..3u64 {
        let (_, p) = app
            .post(
                "/v1/participants",
                &json!({"external_id": format!("PT-{k}"), "sex": "male", "birth_year": 1970,
                        "height_cm": 175, "cohort": "pairs"}),
            )
            .await;
        participants.push(p["id"].as_i64().unwrap());
        let url = format!("/v1/participants/{}/measurements", p["id"]);
        let params = Params {
            r_sys: truth().r_sys * (1.0 + 0.05 * k as f64),
            ..truth()
        };
        let finger = noisy_visit(&params, "2026-05-01", Noise { sd: 0.01, seed: k });
        let (_, m) = app.post(&url, &finger).await;
        finger_jobs.push(job_ids(&m));
        // The same finger waveform again, turned into central pressure.
        let mut central = finger.clone();
        central["transfer"] = json!("brachial_to_aortic");
        central["models"] = json!(["open"]);
        let (_, m) = app.post(&url, &central).await;
        central_jobs.push(job_ids(&m));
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
    let mut open_central = Vec::new();
    for ((f, c), g) in finger_jobs.iter().zip(&carotid_jobs).zip(&central_jobs) {
        let g = app.wait_for_jobs(g).await;
        open_central.push(r_sys(&g[0]).await);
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
    // The thesis' comparison repeated with the transfer: central against carotid.
    let (status, corrected) = app
        .get("/v1/cohorts/pairs/paired?parameter=r_sys&compare=pressure_kinds&model=open&finger=central")
        .await;
    assert_eq!(status, StatusCode::OK, "{corrected}");
    assert_eq!(corrected["pairs"], 3);
    let direct = paired_t(&carotid, &open_central).unwrap();
    assert!(
        (corrected["test"]["mean_difference"].as_f64().unwrap() - direct.mean_difference).abs()
            < 1e-12,
        "{corrected}"
    );
    assert!(
        corrected["b_minus_a"]
            .as_str()
            .unwrap()
            .starts_with("central")
    );
    assert_ne!(open_central, open, "the transfer changed the estimates");
    // The thesis' proposed comparison: the isolated Windkessel against the model, on the
    // open loop's finger visits.
    let windkessel_r_sys = |job: &Value| {
        let app = &app;
        let fit = job["fit"].as_str().unwrap().to_string();
        async move {
            app.get(&fit).await.1["windkessel"]["estimate"]["r_sys"]
                .as_f64()
                .unwrap()
        }
    };
    let mut isolated = Vec::new();
    for f in &finger_jobs {
        let jobs = app.wait_for_jobs(f).await;
        let open_job = jobs.iter().find(|j| j["model"] == "open").unwrap();
        isolated.push(windkessel_r_sys(open_job).await);
    }
    let (status, beside) = app
        .get("/v1/cohorts/pairs/paired?parameter=r_sys&compare=windkessel&model=open&pressure_kind=finger")
        .await;
    assert_eq!(status, StatusCode::OK, "{beside}");
    assert_eq!(beside["pairs"], 3, "{beside}");
    let direct = paired_t(&open, &isolated).unwrap();
    assert!(
        (beside["test"]["mean_difference"].as_f64().unwrap() - direct.mean_difference).abs()
            < 1e-12,
        "{beside}"
    );
    let (status, problem) = app
        .get("/v1/cohorts/pairs/paired?parameter=e_max&compare=windkessel&model=open")
        .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{problem}");
    assert_eq!(problem["errors"][0]["field"], "parameter");
    // The closed loop has no carotid fits: no pairs.
    let (status, problem) = app
        .get("/v1/cohorts/pairs/paired?parameter=r_sys&compare=pressure_kinds&model=closed")
        .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(problem["errors"][0]["field"], "compare");

    // The recorded and the central finger fits never mix: a participant's series are
    // separate, and a cohort statistic takes one waveform.
    let history = format!(
        "/v1/participants/{}/history?model=open&pressure_kind=finger",
        participants[0]
    );
    let (_, h) = app.get(&history).await;
    let series = h["series"].as_array().unwrap();
    assert_eq!(series.len(), 2, "{h}");
    let transfers: Vec<&Value> = series.iter().map(|s| &s["transfer"]).collect();
    assert_eq!(transfers, [&Value::Null, &json!("brachial_to_aortic")]);
    assert!(
        series
            .iter()
            .all(|s| s["visits"].as_array().unwrap().len() == 1)
    );
    let (_, central_only) = app.get(&format!("{history}&finger=central")).await;
    assert_eq!(central_only["series"].as_array().unwrap().len(), 1);
    assert_eq!(central_only["series"][0]["transfer"], "brachial_to_aortic");
    let (_, changes) = app
        .get(&format!(
            "/v1/participants/{}/changes?model=open&pressure_kind=finger",
            participants[0]
        ))
        .await;
    for s in changes["series"].as_array().unwrap() {
        assert_eq!(
            s["consecutive"],
            json!([]),
            "no change across waveforms: {changes}"
        );
    }
    for (finger, label) in [
        ("", "recorded"),
        ("&finger=recorded", "recorded"),
        ("&finger=central", "central"),
    ] {
        let path = format!(
            "/v1/cohorts/pairs/variability?model=open&pressure_kind=finger&estimates=all{finger}"
        );
        let (status, v) = app.get(&path).await;
        assert_eq!(status, StatusCode::OK, "{v}");
        assert_eq!(v["finger"], label, "{v}");
        assert_eq!(v["visits"], 3, "one waveform's visits only: {v}");
    }
    let (_, carotid_view) = app
        .get("/v1/cohorts/pairs/variability?model=open&pressure_kind=carotid&estimates=all")
        .await;
    assert_eq!(carotid_view["finger"], Value::Null);
    app.stop().await;
}
