//! Cohort statistics against SciPy and statsmodels (fixture made by
//! tests/fixtures/make_stats_fixtures.py).

#[path = "common/reference.rs"]
mod reference;
use reference::numbers;

use hemotwin::analysis::stats::{
    ols, paired_t, pearson, quartiles, random_intercept_reml, z_scored,
};
use serde_json::Value;

fn fixture() -> Value {
    serde_json::from_str(include_str!("fixtures/stats_reference.json")).unwrap()
}

fn close(ours: f64, theirs: f64, rel: f64, what: &str) {
    assert!(
        (ours - theirs).abs() <= rel * theirs.abs().max(1e-300),
        "{what}: {ours} vs {theirs}"
    );
}

#[test]
fn pearson_matches_scipy() {
    let f = &fixture()["pearson"];
    let c = pearson(&numbers(&f["x"]), &numbers(&f["y"])).unwrap();
    close(c.r, f["r"].as_f64().unwrap(), 1e-12, "r");
    close(c.p, f["p"].as_f64().unwrap(), 1e-9, "p");
    let ci = numbers(&f["ci95"]);
    close(c.ci95[0], ci[0], 1e-9, "ci low");
    close(c.ci95[1], ci[1], 1e-9, "ci high");
}

#[test]
fn paired_t_matches_scipy() {
    let f = &fixture()["paired_t"];
    let t = paired_t(&numbers(&f["a"]), &numbers(&f["b"])).unwrap();
    close(
        t.mean_difference,
        f["mean_difference"].as_f64().unwrap(),
        1e-12,
        "mean",
    );
    close(t.t, f["t"].as_f64().unwrap(), 1e-10, "t");
    assert_eq!(t.df as i64, f["df"].as_i64().unwrap());
    close(t.p, f["p"].as_f64().unwrap(), 1e-9, "p");
    let ci = numbers(&f["ci95"]);
    close(t.ci95[0], ci[0], 1e-9, "ci low");
    close(t.ci95[1], ci[1], 1e-9, "ci high");
}

#[test]
fn ols_of_a_z_scored_outcome_matches_statsmodels() {
    let f = &fixture()["ols"];
    let columns: Vec<Vec<f64>> = f["x"].as_array().unwrap().iter().map(numbers).collect();
    let z = z_scored(&numbers(&f["y"])).unwrap();
    let fit = ols(&z, &columns, &["age", "bmi", "sex"]).unwrap();
    let names: Vec<&str> = f["names"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    for (j, c) in fit.coefficients.iter().enumerate() {
        assert_eq!(c.name, names[j]);
        close(
            c.estimate,
            numbers(&f["coefficients"])[j],
            1e-9,
            "coefficient",
        );
        close(c.se, numbers(&f["se"])[j], 1e-9, "se");
        close(c.t, numbers(&f["t"])[j], 1e-9, "t");
        close(c.p, numbers(&f["p"])[j], 1e-7, "p");
    }
    close(fit.r2, f["r2"].as_f64().unwrap(), 1e-10, "r2");
    close(
        fit.r2_adjusted,
        f["r2_adjusted"].as_f64().unwrap(),
        1e-10,
        "adjusted r2",
    );
    close(fit.f, f["f"].as_f64().unwrap(), 1e-9, "F");
    close(fit.f_p, f["f_p"].as_f64().unwrap(), 1e-7, "F p");
    assert_eq!(fit.df_residual as f64, f["df_residual"].as_f64().unwrap());
}

#[test]
fn quartiles_match_numpy() {
    let f = &fixture()["quartiles"];
    let q = quartiles(&numbers(&f["values"])).unwrap();
    close(q.q25, f["q25"].as_f64().unwrap(), 1e-12, "q25");
    close(q.median, f["median"].as_f64().unwrap(), 1e-12, "median");
    close(q.q75, f["q75"].as_f64().unwrap(), 1e-12, "q75");
    close(
        q.iqr_over_median,
        f["iqr_over_median"].as_f64().unwrap(),
        1e-12,
        "IQR/median",
    );
}

#[test]
fn random_intercept_reml_matches_statsmodels() {
    let f = &fixture()["mixed"];
    let columns: Vec<Vec<f64>> = f["x"].as_array().unwrap().iter().map(numbers).collect();
    let groups: Vec<i64> = f["groups"]
        .as_array()
        .unwrap()
        .iter()
        .map(|g| g.as_i64().unwrap())
        .collect();
    let m = random_intercept_reml(&numbers(&f["y"]), &columns, &["week"], &groups).unwrap();
    assert_eq!(m.groups, 8);
    for (j, c) in m.coefficients.iter().enumerate() {
        close(
            c.estimate,
            numbers(&f["coefficients"])[j],
            1e-6,
            "fixed effect",
        );
        close(c.se, numbers(&f["se"])[j], 1e-5, "se");
        close(c.p, numbers(&f["p"])[j], 1e-3, "p");
    }
    close(
        m.group_variance,
        f["group_variance"].as_f64().unwrap(),
        1e-5,
        "group variance",
    );
    close(
        m.residual_variance,
        f["residual_variance"].as_f64().unwrap(),
        1e-5,
        "residual variance",
    );
}

#[test]
fn degenerate_inputs_are_refused_not_answered() {
    assert!(pearson(&[1.0, 2.0, 3.0, 4.0], &[5.0; 4]).is_err());
    assert!(pearson(&[1.0, 2.0], &[1.0, 2.0]).is_err());
    assert!(paired_t(&[1.0, 2.0], &[1.0]).is_err());
    let x = vec![1.0, 2.0, 3.0, 4.0, 5.0];
    assert!(
        ols(
            &[1.0, 2.0, 2.5, 4.0, 5.5],
            &[x.clone(), x.iter().map(|v| 2.0 * v).collect()],
            &["a", "b"]
        )
        .is_err()
    );
}
