//! MCMC convergence diagnostics against ArviZ (fixture made by
//! tests/fixtures/make_mcmc_fixtures.py), and their behaviour on inputs ArviZ leaves
//! as NaN or rejects.

use hemotwin::posterior::diagnostics::{Diagnostics, diagnose};
use serde_json::Value;

fn fixture() -> Value {
    serde_json::from_str(include_str!("fixtures/mcmc_arviz.json")).unwrap()
}

fn chains(case: &Value) -> Vec<Vec<f64>> {
    case["chains"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            c.as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect()
        })
        .collect()
}

fn close(ours: f64, theirs: f64, rel: f64, what: &str) {
    assert!(
        (ours - theirs).abs() <= rel * theirs.abs().max(1e-300),
        "{what}: {ours} vs {theirs}"
    );
}

#[test]
fn every_case_matches_arviz() {
    let f = fixture();
    let cases = f["cases"].as_object().unwrap();
    assert_eq!(cases.len(), 6);
    // Measured: within 1e-14 relative (ArviZ's FFT autocovariance against our direct
    // sums, SciPy's ndtri against statrs' inverse normal CDF).
    for (name, case) in cases {
        let d = diagnose(&chains(case)).unwrap_or_else(|| panic!("{name}: not diagnosed"));
        for (what, ours) in [
            ("r_hat", d.r_hat),
            ("ess_bulk", d.ess_bulk),
            ("ess_tail", d.ess_tail),
        ] {
            close(
                ours,
                case[what].as_f64().unwrap(),
                1e-12,
                &format!("{name} {what}"),
            );
        }
    }
}

#[test]
fn a_shifted_chain_is_flagged_and_mixed_chains_are_not() {
    let f = fixture();
    let shifted = diagnose(&chains(&f["cases"]["shifted"])).unwrap();
    assert!(shifted.r_hat > 1.01, "{shifted:?}");
    let mixed = diagnose(&chains(&f["cases"]["ar1_mixed"])).unwrap();
    assert!(mixed.r_hat < 1.01, "{mixed:?}");
    // ρ = 0.5 has τ = (1 + ρ)/(1 − ρ) = 3: about 4000/3 effective draws.
    assert!(
        mixed.ess_bulk > 1000.0 && mixed.ess_bulk < 1700.0,
        "{mixed:?}"
    );
    let sticky = diagnose(&chains(&f["cases"]["ar1_sticky"])).unwrap();
    assert!(sticky.ess_bulk < 200.0, "{sticky:?}");
}

#[test]
fn bad_shapes_are_not_diagnosed() {
    let good = vec![1.0, 2.0, 3.0, 4.0];
    assert_eq!(diagnose(&[]), None);
    assert_eq!(diagnose(std::slice::from_ref(&good)), None, "one chain");
    assert_eq!(
        diagnose(&[good.clone(), vec![1.0, 2.0, 3.0]]),
        None,
        "unequal lengths"
    );
    assert_eq!(
        diagnose(&[vec![1.0, 2.0, 3.0], vec![3.0, 1.0, 2.0]]),
        None,
        "three draws"
    );
    assert_eq!(diagnose(&[vec![], vec![]]), None, "no draws");
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        assert_eq!(
            diagnose(&[good.clone(), vec![1.0, bad, 3.0, 4.0]]),
            None,
            "{bad}"
        );
    }
    assert!(diagnose(&[good.clone(), vec![4.0, 2.0, 3.0, 1.0]]).is_some());
}

#[test]
fn a_constant_parameter_is_not_diagnosed() {
    // ArviZ gives R̂ = NaN here; identical draws cannot tell a fixed parameter from a
    // sampler that never moved.
    assert_eq!(diagnose(&vec![vec![0.7; 100]; 4]), None);
    // The middle draw of an odd-length chain is left out of the split chains, so a
    // change there alone is still a constant parameter.
    assert_eq!(
        diagnose(&[vec![2.0, 2.0, 5.0, 2.0, 2.0], vec![2.0; 5]]),
        None
    );
}

#[test]
fn stuck_chains_that_disagree_give_an_infinite_r_hat() {
    // ArviZ 0.23.4 gives the same: R̂ = inf, both ESS 3.409090909090909.
    let d = diagnose(&[vec![1.0; 50], vec![2.0; 50], vec![1.0; 50]]).unwrap();
    assert_eq!(d.r_hat, f64::INFINITY);
    close(d.ess_bulk, 3.409090909090909, 1e-12, "ess_bulk");
    close(d.ess_tail, 3.409090909090909, 1e-12, "ess_tail");
}

#[test]
fn two_values_taken_equally_often_use_the_bulk_r_hat() {
    // |x − median| is the same for every draw, so the folded R̂ carries nothing; the
    // split chains' means agree, so R̂ = √((n − 1)/n) with n = 2. ArviZ 0.23.4 gives
    // the same R̂ and both ESS 7.224719895935548.
    let d = diagnose(&[vec![0.0, 1.0, 0.0, 1.0], vec![1.0, 0.0, 1.0, 0.0]]).unwrap();
    close(d.r_hat, 0.5f64.sqrt(), 1e-12, "r_hat");
    close(d.ess_bulk, 7.224719895935548, 1e-12, "ess_bulk");
    close(d.ess_tail, 7.224719895935548, 1e-12, "ess_tail");
}

#[test]
fn ess_depends_on_ranks_only() {
    let f = fixture();
    let x = chains(&f["cases"]["student_t2"]);
    let e: Vec<Vec<f64>> = x
        .iter()
        .map(|c| c.iter().map(|v| v.atan()).collect())
        .collect();
    let (a, b) = (diagnose(&x).unwrap(), diagnose(&e).unwrap());
    assert_eq!(a.ess_bulk, b.ess_bulk);
    assert_eq!(a.ess_tail, b.ess_tail);
    // Reordering the chains changes nothing but rounding.
    let mut r = x.clone();
    r.reverse();
    let c = diagnose(&r).unwrap();
    close(c.r_hat, a.r_hat, 1e-12, "r_hat");
    close(c.ess_bulk, a.ess_bulk, 1e-12, "ess_bulk");
    close(c.ess_tail, a.ess_tail, 1e-12, "ess_tail");
}

#[test]
fn diagnostics_serialise_with_snake_case_fields() {
    let d = Diagnostics {
        r_hat: 1.002,
        ess_bulk: 1234.5,
        ess_tail: 987.0,
    };
    let v = serde_json::to_value(d).unwrap();
    assert_eq!(v["r_hat"], 1.002);
    assert_eq!(v["ess_bulk"], 1234.5);
    assert_eq!(v["ess_tail"], 987.0);
    assert_eq!(serde_json::from_value::<Diagnostics>(v).unwrap(), d);
}
