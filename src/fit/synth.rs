//! Synthetic data: model output with multiplicative Gaussian noise, seeded
//! (thesis paper 1, eq. 3: y_k^m = y(t_k, θ_true)·(1 + ξ_k), ξ_k ~ N(0, σ²)).

use super::cost::{Target, target_from};
use super::setup::{CuffErrors, Measurement};
use crate::model::{
    Alignment, Circulation, FIT_SAMPLE_WINDOW, Params, Sampling, SimulationOptions, SolveError,
    simulate,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// Noise of synthetic data.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Noise {
    /// Standard deviation σ of the relative error (0 for noiseless data; thesis 0.05).
    pub sd: f64,
    /// Seed of the noise generator.
    pub seed: u64,
}

impl Noise {
    /// No noise.
    pub const NONE: Noise = Noise { sd: 0.0, seed: 0 };
}

fn noisy(values: &mut [f64], normal: &Normal<f64>, rng: &mut ChaCha8Rng) {
    for v in values {
        *v *= 1.0 + normal.sample(rng);
    }
}

/// Data the model with `params` would produce: waveforms at `samples` uniform points
/// from aortic-valve opening and the clinical indices, each value multiplied by its own
/// 1 + ξ (waveform samples first, then P_sys, P_dia, SV, Q_max, P_sv sys/dia).
pub fn synthetic_target(
    circulation: Circulation,
    params: &Params,
    samples: usize,
    noise: Noise,
) -> Result<Target, SolveError> {
    // Sampled as fits sample the model (sample means over FIT_SAMPLE_WINDOW), so that
    // noiseless data are exactly reproducible.
    let opts = SimulationOptions {
        sampling: Sampling::Uniform(samples),
        alignment: Alignment::ValveOpening,
        sample_window: FIT_SAMPLE_WINDOW,
        ..Default::default()
    };
    let sim = simulate(circulation, params, &opts)?;
    let mut target = target_from(&sim);
    if noise.sd > 0.0 {
        let normal = Normal::new(0.0, noise.sd).expect("finite noise level");
        let mut rng = ChaCha8Rng::seed_from_u64(noise.seed);
        for w in [&mut target.p_ao, &mut target.q_ao, &mut target.p_sv]
            .into_iter()
            .flatten()
        {
            noisy(w, &normal, &mut rng);
        }
        for v in [
            &mut target.p_sys,
            &mut target.sv,
            &mut target.p_dia,
            &mut target.q_max,
            &mut target.p_sv_sys,
            &mut target.p_sv_dia,
        ]
        .into_iter()
        .flatten()
        {
            *v *= 1.0 + normal.sample(&mut rng);
        }
    }
    Ok(target)
}

/// A synthetic visit for paper 2's measurement cost: the model's pressure and flow, its
/// P_sys and P_dia as the cuff pressures and its stroke volume, with noise as in
/// [`synthetic_target`], and that noise's standard deviation as the cuff errors.
pub fn synthetic_measurement(
    circulation: Circulation,
    params: &Params,
    samples: usize,
    noise: Noise,
    height_cm: f64,
    weight_kg: f64,
) -> Result<Measurement, SolveError> {
    let target = synthetic_target(circulation, params, samples, noise)?;
    let field = |v: Option<f64>| v.expect("filled by target_from");
    let (sbp, dbp, sv) = (field(target.p_sys), field(target.p_dia), field(target.sv));
    Ok(Measurement {
        period: params.period,
        pressure: target.p_ao.expect("filled by target_from"),
        flow: target.q_ao.expect("filled by target_from"),
        sbp,
        dbp,
        sv,
        height_cm,
        weight_kg,
        // The noise this function added, stated as the cuff values' errors (the
        // defaults for noiseless data, whose errors are not zero but unknown).
        cuff_sd: (noise.sd > 0.0).then_some(CuffErrors {
            sbp: noise.sd * sbp,
            dbp: noise.sd * dbp,
            sv: noise.sd * sv,
        }),
        mvp: None,
    })
}
