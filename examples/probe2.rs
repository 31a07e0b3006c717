use hemotwin::model::*;
fn main() {
    let p = Params::PAPER1_TRUE;
    for (name, opts) in [
        ("newton", SimulationOptions::default()),
        (
            "cycles4",
            SimulationOptions {
                steady_state: SteadyState::Cycles(4),
                ..Default::default()
            },
        ),
        (
            "newton rtol1e-7",
            SimulationOptions {
                tolerances: Tolerances {
                    rtol: 1e-7,
                    atol: 1e-7,
                },
                ..Default::default()
            },
        ),
        (
            "newton tol1e-7",
            SimulationOptions {
                steady_state: SteadyState::Periodic {
                    tol: 1e-7,
                    max_cycles: 60,
                },
                ..Default::default()
            },
        ),
    ] {
        let t0 = std::time::Instant::now();
        let n = 3000;
        let mut c = None;
        for _ in 0..n {
            c = Some(
                simulate(Circulation::Closed, &p, &opts)
                    .unwrap()
                    .convergence,
            );
        }
        println!("{name}: {:?} {:?}", t0.elapsed() / n, c.unwrap());
    }
}
