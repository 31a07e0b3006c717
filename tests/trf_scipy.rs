//! The trust-region-reflective solver against golden values from SciPy 1.17.1
//! (`tests/fixtures/make_trf_fixtures.py` made `trf_scipy.json`).

#[path = "common/reference.rs"]
mod reference;
use reference::numbers;

use hemotwin::fit::trf::{
    FiniteDifference, LeastSquaresProblem, StepRule, Termination, TrfOptions, XScale,
    least_squares, two_point_jacobian,
};
use nalgebra::{DMatrix, DVector};
use serde_json::Value;

struct Problem {
    name: String,
    analytic: bool,
    t: Vec<f64>,
    y: Vec<f64>,
}

impl Problem {
    fn analytic_jacobian(&self, x: &DVector<f64>) -> DMatrix<f64> {
        match self.name.as_str() {
            "rosenbrock" => DMatrix::from_row_slice(2, 2, &[-20.0 * x[0], 10.0, -1.0, 0.0]),
            "exponential" => DMatrix::from_fn(self.t.len(), 3, |r, c| {
                let e = (-x[1] * self.t[r]).exp();
                match c {
                    0 => e,
                    1 => -x[0] * self.t[r] * e,
                    _ => 1.0,
                }
            }),
            other => panic!("no analytic Jacobian for {other}"),
        }
    }
}

impl LeastSquaresProblem for Problem {
    fn residuals(&self, x: &DVector<f64>) -> Option<DVector<f64>> {
        Some(match self.name.as_str() {
            "rosenbrock" => DVector::from_vec(vec![10.0 * (x[1] - x[0] * x[0]), 1.0 - x[0]]),
            "exponential" => DVector::from_iterator(
                self.t.len(),
                self.t
                    .iter()
                    .zip(&self.y)
                    .map(|(t, y)| x[0] * (-x[1] * t).exp() + x[2] - y),
            ),
            "boxed" => DVector::from_vec(vec![
                x[0] - 3.0,
                2.0 * (x[1] + 1.0),
                x[0] * x[1] - 0.5,
                x[2] * x[2] - 0.2,
            ]),
            other => panic!("unknown problem {other}"),
        })
    }

    fn jacobian(
        &self,
        x: &DVector<f64>,
        f: &DVector<f64>,
        bounds: (&DVector<f64>, &DVector<f64>),
        step: FiniteDifference,
    ) -> Option<DMatrix<f64>> {
        if self.analytic {
            Some(self.analytic_jacobian(x))
        } else {
            two_point_jacobian(|x| self.residuals(x), x, f, bounds, step)
        }
    }
}

fn bounds(v: &Value, sign: f64) -> DVector<f64> {
    DVector::from_iterator(
        v.as_array().unwrap().len(),
        v.as_array()
            .unwrap()
            .iter()
            .map(|b| b.as_f64().unwrap_or(sign * f64::INFINITY)),
    )
}

#[test]
fn trf_reproduces_scipy_least_squares_on_reference_problems() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/trf_scipy.json");
    let fixture: Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let data = &fixture["exponential_data"];
    let cases = fixture["cases"].as_array().unwrap();
    assert!(cases.len() >= 10);
    for case in cases {
        let name = case["name"].as_str().unwrap();
        let jac = case["jac"].as_str().unwrap();
        let problem = Problem {
            name: case["problem"].as_str().unwrap().to_string(),
            analytic: jac == "analytic",
            t: numbers(&data["t"]),
            y: numbers(&data["y"]),
        };
        let mut opts = TrfOptions::default();
        for (key, slot) in [
            ("ftol", &mut opts.ftol),
            ("xtol", &mut opts.xtol),
            ("gtol", &mut opts.gtol),
        ] {
            if let Some(v) = case.get(key) {
                *slot = v.as_f64().unwrap();
            }
        }
        opts.max_nfev = case.get("max_nfev").map(|v| v.as_u64().unwrap() as usize);
        if case.get("x_scale").is_some() {
            opts.x_scale = Some(XScale::Jac);
        }
        opts.finite_difference = FiniteDifference {
            diff_step: case.get("diff_step").map(|v| v.as_f64().unwrap()),
            rule: if jac == "2-point-max1" {
                StepRule::RelativeMaxOne
            } else {
                StepRule::Relative
            },
        };
        let x0 = DVector::from_vec(numbers(&case["x0"]));
        let lb = bounds(&case["lb"], -1.0);
        let ub = bounds(&case["ub"], 1.0);
        let res = least_squares(&problem, &x0, (&lb, &ub), &opts).unwrap();
        let want = &case["expected"];
        let (nfev, njev) = (
            want["nfev"].as_u64().unwrap(),
            want["njev"].as_u64().unwrap(),
        );
        if opts.xtol < 1e-15 {
            // Tolerances at machine precision: the steps after convergence are decided
            // by last-bit rounding (NumPy's exp against Rust's, the data parsed exactly
            // or to 1 ulp), so the counts agree only roughly; x and the cost must still.
            let near = |ours: usize, theirs: u64| {
                (ours as f64 - theirs as f64).abs() <= 0.5 * theirs as f64
            };
            assert!(
                near(res.nfev, nfev),
                "{name}: nfev {} vs SciPy {nfev}",
                res.nfev
            );
            assert!(
                near(res.njev, njev),
                "{name}: njev {} vs SciPy {njev}",
                res.njev
            );
        } else {
            assert_eq!(res.nfev as u64, nfev, "{name}: nfev");
            assert_eq!(res.njev as u64, njev, "{name}: njev");
        }
        assert_eq!(
            res.termination.status() as i64,
            want["status"].as_i64().unwrap(),
            "{name}: status"
        );
        for (i, w) in numbers(&want["x"]).into_iter().enumerate() {
            assert!(
                (res.x[i] - w).abs() <= 1e-9 * w.abs().max(1.0),
                "{name}: x[{i}] = {} vs SciPy {w}",
                res.x[i]
            );
        }
        let cost = want["cost"].as_f64().unwrap();
        assert!(
            (res.cost - cost).abs() <= 1e-9 * cost.max(1e-12),
            "{name}: cost {} vs SciPy {cost}",
            res.cost
        );
        let optimality = want["optimality"].as_f64().unwrap();
        // At machine-precision tolerances the final gradient is rounding too.
        let relative = if opts.xtol < 1e-15 { 0.1 } else { 1e-4 };
        assert!(
            (res.optimality - optimality).abs() <= relative * optimality + 1e-12,
            "{name}: optimality {} vs SciPy {optimality}",
            res.optimality
        );
    }
}

#[test]
fn invalid_bounds_and_infeasible_starts_are_refused() {
    let problem = Problem {
        name: "rosenbrock".into(),
        analytic: true,
        t: vec![],
        y: vec![],
    };
    let x0 = DVector::from_vec(vec![0.0, 0.0]);
    let lb = DVector::from_vec(vec![0.0, 1.0]);
    let ub = DVector::from_vec(vec![1.0, 1.0]);
    assert!(least_squares(&problem, &x0, (&lb, &ub), &TrfOptions::default()).is_err());
    let lb = DVector::from_vec(vec![0.5, -1.0]);
    assert!(least_squares(&problem, &x0, (&lb, &ub), &TrfOptions::default()).is_err());
}

#[test]
fn a_start_on_a_bound_is_moved_strictly_inside() {
    let problem = Problem {
        name: "boxed".into(),
        analytic: false,
        t: vec![],
        y: vec![],
    };
    let x0 = DVector::from_vec(vec![2.0, 0.0, 1.0]);
    let lb = DVector::from_vec(vec![0.0, 0.0, 0.0]);
    let ub = DVector::from_vec(vec![2.0, 1.0, 1.0]);
    let res = least_squares(&problem, &x0, (&lb, &ub), &TrfOptions::default()).unwrap();
    assert!(res.termination.converged());
    assert_ne!(res.termination, Termination::MaxNfev);
    for i in 0..3 {
        assert!(
            res.x[i] > lb[i] && res.x[i] < ub[i],
            "x[{i}] = {} not strictly inside",
            res.x[i]
        );
    }
    assert_eq!(res.active_mask, vec![1, -1, 0]);
}
