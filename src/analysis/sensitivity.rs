//! Global sensitivity of the model's outputs to its parameters (paper 1, section 2.4):
//! a study varies parameters, each uniform on a range around a model's nominal set or a
//! fitted twin's estimate, simulates the points of a Saltelli design, and reports the
//! Sobol main and total indices of the clinical indices (eqs. 4a–4b) and of the
//! waveforms P_ao, V_lv and Q_lvao through TAS_M and TAS_T (eqs. 5a–5b), as
//! [`super::sobol`] estimates them with their bootstrap intervals.
//!
//! A study streams: it simulates a batch of base rows at a time and adds their outputs
//! to [`SaltelliSums`], the sums the estimators need for the estimates and for every
//! bootstrap draw, so its memory does not grow with N beyond each draw's row counts.

use super::sobol::BATCH_ROWS;
use super::sobol::{OutputGroup, OutputKind, OutputSensitivity, SaltelliDesign, SaltelliSums};
use crate::fit::uncertainty::ParameterUncertainty;
use crate::model::{Circulation, ParamName, Params, Sampling, SimulationOptions, simulate};
use crate::progress::Progress;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// How a model sensitivity study is set up.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SensitivitySetup {
    /// Which model: the closed or the open loop.
    pub model: Circulation,
    /// Nominal parameters.
    pub nominal: Params,
    /// Parameters varied, each uniform on its range; the others stay nominal.
    pub ranges: Vec<ParameterRange>,
    /// Base rows N (N·(d + 2) simulations).
    pub samples: usize,
    /// Samples per waveform over the cycle.
    pub points: usize,
    /// Bootstrap draws for the intervals.
    pub bootstrap: usize,
    /// Seed of the bootstrap.
    pub seed: u64,
}

/// One varied parameter and its range.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ParameterRange {
    /// Which parameter.
    pub name: ParamName,
    /// Lower end.
    pub lower: f64,
    /// Upper end.
    pub upper: f64,
    /// Where the range comes from.
    #[serde(default)]
    pub basis: RangeBasis,
}

/// Where a parameter's range comes from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RangeBasis {
    /// ± a fraction of the nominal value.
    #[default]
    Relative,
    /// Given explicitly.
    Given,
    /// A fit's 95 % interval, clipped to its box.
    Interval,
}

impl SensitivitySetup {
    /// Paper 1's study: every parameter but the period uniform on ±`spread` (0.1) of
    /// its nominal value, 100 samples per waveform, 100 bootstrap draws.
    pub fn relative(model: Circulation, nominal: Params, spread: f64, samples: usize) -> Self {
        let ranges = model
            .parameters()
            .iter()
            .filter(|&&n| n != ParamName::Period)
            .map(|&name| {
                let v = nominal.get(name);
                ParameterRange {
                    name,
                    lower: v * (1.0 - spread),
                    upper: v * (1.0 + spread),
                    basis: RangeBasis::Relative,
                }
            })
            .collect();
        SensitivitySetup {
            model,
            nominal,
            ranges,
            samples,
            points: 100,
            bootstrap: 100,
            seed: 1,
        }
    }
}

/// A study around a fitted twin: its free parameters vary, each over its 95 % interval
/// clipped to the fit's box (`use_intervals`), or over ±`spread` of its estimate where it
/// has no interval, sits at a bound, or intervals are not wanted; the parameters the fit
/// held fixed stay at their values. With intervals, the indices say how much of the
/// output's spread each parameter's remaining uncertainty after this visit causes: a
/// parameter the data pin down contributes little, one they leave open contributes much.
pub fn twin_setup(
    model: Circulation,
    estimate: Params,
    free: &[ParameterUncertainty],
    spread: f64,
    samples: usize,
    use_intervals: bool,
) -> SensitivitySetup {
    let ranges = free
        .iter()
        .filter(|u| u.name != ParamName::Period)
        .map(|u| {
            let v = estimate.get(u.name);
            let interval = u
                .ci95
                .filter(|_| use_intervals && u.at_bound.is_none())
                .map(|[lo, hi]| (lo.max(u.bounds[0]), hi.min(u.bounds[1])))
                .filter(|(lo, hi)| lo < hi && *lo > 0.0);
            let (lower, upper, basis) = match interval {
                Some((lo, hi)) => (lo, hi, RangeBasis::Interval),
                None => (v * (1.0 - spread), v * (1.0 + spread), RangeBasis::Relative),
            };
            ParameterRange {
                name: u.name,
                lower,
                upper,
                basis,
            }
        })
        .collect();
    SensitivitySetup {
        ranges,
        ..SensitivitySetup::relative(model, estimate, spread, samples)
    }
}

impl SensitivitySetup {
    /// Simulations the study runs, N·(d + 2).
    pub fn simulations(&self) -> usize {
        self.samples * (self.ranges.len() + 2)
    }

    /// Check that the study can run: at least one parameter varied, each a parameter of
    /// the model (not the period) once, on a finite positive range lower < upper, and
    /// at least 16 base rows.
    pub fn check(&self) -> Result<(), SensitivityError> {
        if self.ranges.is_empty() {
            return Err(SensitivityError::NothingVaried);
        }
        for (k, r) in self.ranges.iter().enumerate() {
            if !self.model.uses(r.name) || r.name == ParamName::Period {
                return Err(SensitivityError::NotInStudy(r.name));
            }
            if !(r.lower.is_finite() && r.upper.is_finite() && 0.0 < r.lower && r.lower < r.upper) {
                return Err(SensitivityError::Range(
                    r.name,
                    format!("needs 0 < lower < upper, got {} – {}", r.lower, r.upper),
                ));
            }
            if self.ranges[..k].iter().any(|o| o.name == r.name) {
                return Err(SensitivityError::Range(r.name, "given twice".into()));
            }
        }
        if self.samples < 16 {
            return Err(SensitivityError::TooFewSamples(self.samples));
        }
        Ok(())
    }
}

/// What a study is centred on.
#[derive(Clone, Copy, Debug)]
pub enum StudyCentre<'a> {
    /// A model at a nominal parameter set: every parameter but the period varies.
    Model(Circulation, Params),
    /// A fitted twin: its estimate, and the fit's free parameters with their intervals.
    Twin(Circulation, Params, &'a [ParameterUncertainty]),
}

/// How a user shapes a study (the flags of `hemotwin sensitivity`, the body of
/// `POST /v1/analyses/sensitivity`); the defaults are paper 1's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StudyChoices {
    /// Relative half-width of the ranges not given otherwise (0.1 = ±10 %).
    pub spread: f64,
    /// Around a twin: ±spread for every free parameter instead of its interval.
    pub relative: bool,
    /// Explicit ranges (lower, upper), replacing the relative or interval ones.
    pub ranges: BTreeMap<ParamName, (f64, f64)>,
    /// Parameters left out (they stay at the centre's value).
    pub fixed: Vec<ParamName>,
    /// Base samples N.
    pub samples: usize,
    /// Bootstrap draws.
    pub bootstrap: usize,
    /// Seed of the bootstrap.
    pub seed: u64,
}

impl Default for StudyChoices {
    fn default() -> Self {
        StudyChoices {
            spread: 0.1,
            relative: false,
            ranges: BTreeMap::new(),
            fixed: Vec::new(),
            samples: 2500,
            bootstrap: 100,
            seed: 1,
        }
    }
}

/// The study `choices` make around `centre`, checked ([`SensitivitySetup::check`]).
pub fn study_setup(
    centre: StudyCentre<'_>,
    choices: &StudyChoices,
) -> Result<SensitivitySetup, SensitivityError> {
    let spread = choices.spread;
    if !(spread > 0.0 && spread < 1.0) {
        return Err(SensitivityError::Spread(spread));
    }
    let mut setup = match centre {
        StudyCentre::Model(model, nominal) => {
            SensitivitySetup::relative(model, nominal, spread, choices.samples)
        }
        StudyCentre::Twin(model, estimate, free) => twin_setup(
            model,
            estimate,
            free,
            spread,
            choices.samples,
            !choices.relative,
        ),
    };
    if let Some(&name) = choices
        .fixed
        .iter()
        .find(|&&n| !setup.ranges.iter().any(|r| r.name == n))
    {
        return Err(SensitivityError::NotInStudy(name));
    }
    setup.ranges.retain(|r| !choices.fixed.contains(&r.name));
    for (&name, &(lower, upper)) in &choices.ranges {
        let range = setup
            .ranges
            .iter_mut()
            .find(|r| r.name == name)
            .ok_or(SensitivityError::NotInStudy(name))?;
        (range.lower, range.upper, range.basis) = (lower, upper, RangeBasis::Given);
    }
    setup.bootstrap = choices.bootstrap;
    setup.seed = choices.seed;
    setup.check()?;
    Ok(setup)
}

/// The result of a model sensitivity study.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SensitivityReport {
    /// The set-up.
    pub setup: SensitivitySetup,
    /// Simulations run, N·(d + 2).
    pub simulations: usize,
    /// Base rows dropped because a simulation of the row failed (no steady state).
    pub rows_dropped: usize,
    /// Waveforms P_ao, V_lv, Q_lvao (TAS) and the indices P_sys, P_dia, PP, MAP, SV,
    /// Q_max, EDV, ESV.
    pub outputs: Vec<OutputSensitivity>,
}

/// Why a study could not be run.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SensitivityError {
    /// A range is empty, reversed or not finite, or a parameter is repeated.
    #[error("range of {0}: {1}")]
    Range(ParamName, String),
    /// Too few base rows.
    #[error("at least 16 base samples are needed, got {0}")]
    TooFewSamples(usize),
    /// A parameter named in the request is not one the study varies.
    #[error(
        "{0} is not a parameter of this study (fixed, not in the model, or not free in the fit)"
    )]
    NotInStudy(ParamName),
    /// The relative half-width is not in (0, 1).
    #[error("spread must be above 0 and below 1, got {0}")]
    Spread(f64),
    /// Nothing left to vary.
    #[error("no parameter is left to vary")]
    NothingVaried,
    /// The progress callback asked to stop.
    #[error("the study was stopped")]
    Stopped,
    /// Too many rows failed.
    #[error("{failed} of {rows} base samples had a failed simulation")]
    Failures {
        /// Rows with a failure.
        failed: usize,
        /// Rows in all.
        rows: usize,
    },
}

/// The index outputs, in the order of [`SensitivityReport::outputs`] after the waveforms.
const INDEX_OUTPUTS: [&str; 8] = ["p_sys", "p_dia", "pp", "map", "sv", "q_max", "edv", "esv"];

/// Run a model sensitivity study: N·(d + 2) simulations on the rayon pool, then the
/// indices. Rows with a failed simulation are dropped (reported); over 1 % fails it.
/// `progress` is told the simulations started about a hundred times over the study
/// (from the worker threads); once it is cancelled the remaining simulations are
/// skipped and the study ends with [`SensitivityError::Stopped`].
pub fn model_sensitivity(
    setup: &SensitivitySetup,
    progress: &Progress,
) -> Result<SensitivityReport, SensitivityError> {
    setup.check()?;
    let runner = StudyRunner::new(setup);
    let n = runner.design.rows();
    let d = setup.ranges.len();
    let mut sums = SaltelliSums::new(
        n,
        d,
        &study_groups(setup.points),
        setup.bootstrap,
        setup.seed,
    );
    let every = (setup.simulations() / 100).max(1);
    // The outputs of one batch of base rows, row by row, each row's points A, B, AB_0 …
    // in turn: a study holds these and the sums, never all its outputs.
    let per_row = runner.per_row();
    let mut batch = vec![0.0; BATCH_ROWS.min(n) * per_row];
    let mut dropped = 0;
    for start in (0..n).step_by(BATCH_ROWS) {
        let rows = (start + BATCH_ROWS).min(n) - start;
        let batch = &mut batch[..rows * per_row];
        let succeeded = runner.simulate_batch(start, batch, progress, every);
        if progress.cancelled() {
            return Err(SensitivityError::Stopped);
        }
        let kept = keep_complete_rows(batch, &succeeded, start, runner.blocks);
        dropped += rows - kept.len();
        sums.add(&kept, &batch[..kept.len() * per_row]);
    }
    if dropped * 100 > n {
        return Err(SensitivityError::Failures {
            failed: dropped,
            rows: n,
        });
    }
    let names: Vec<ParamName> = setup.ranges.iter().map(|r| r.name).collect();
    Ok(SensitivityReport {
        setup: setup.clone(),
        simulations: setup.simulations(),
        rows_dropped: dropped,
        outputs: sums.finish(&names),
    })
}

/// What every simulation of a study shares: its set-up, its Saltelli design and the
/// simulation options, and the layout of a point's outputs.
struct StudyRunner<'a> {
    setup: &'a SensitivitySetup,
    design: SaltelliDesign,
    opts: SimulationOptions,
    /// Points per base row: A, B and AB_0 … AB_{d−1}, d + 2.
    blocks: usize,
    /// Outputs per point: the three waveforms of `setup.points` samples each, then the
    /// [`INDEX_OUTPUTS`].
    width: usize,
}

impl<'a> StudyRunner<'a> {
    /// The runner of `setup`: its design of `setup.samples` base rows, and waveforms
    /// sampled at `setup.points` uniform times over the cycle.
    fn new(setup: &'a SensitivitySetup) -> StudyRunner<'a> {
        let d = setup.ranges.len();
        StudyRunner {
            setup,
            design: SaltelliDesign::new(setup.samples, d),
            opts: SimulationOptions {
                sampling: Sampling::Uniform(setup.points),
                ..Default::default()
            },
            blocks: d + 2,
            width: 3 * setup.points + INDEX_OUTPUTS.len(),
        }
    }

    /// Outputs per base row, all its points' one after the other.
    fn per_row(&self) -> usize {
        self.blocks * self.width
    }

    /// Simulate every point of the base rows from `start` that `batch` has room for,
    /// writing their outputs row by row into `batch`, and tell `progress` of every
    /// `every`-th simulation started; per point, whether its simulation succeeded
    /// (false once `progress` is cancelled, the simulation skipped).
    fn simulate_batch(
        &self,
        start: usize,
        batch: &mut [f64],
        progress: &Progress,
        every: usize,
    ) -> Vec<bool> {
        batch
            .par_chunks_mut(self.width)
            .enumerate()
            .map(|(slot, out)| {
                if !progress.tick_every(every) {
                    return false;
                }
                let (row, block) = (start + slot / self.blocks, slot % self.blocks);
                self.simulate_point(row, block, out)
            })
            .collect()
    }

    /// Simulate point `block` of base row `row` of the design (see
    /// [`SaltelliDesign::coordinate`]) and write its outputs to `out`: P_ao (mmHg), V_lv
    /// (mL) and Q_lvao (mL/s) at the sample times, then the [`INDEX_OUTPUTS`]; false if
    /// the simulation failed.
    fn simulate_point(&self, row: usize, block: usize, out: &mut [f64]) -> bool {
        let setup = self.setup;
        let k = setup.points;
        let mut p = setup.nominal;
        for (i, r) in setup.ranges.iter().enumerate() {
            let x = self.design.coordinate(row, block, i);
            p.set(r.name, r.lower + x * (r.upper - r.lower));
        }
        let Ok(sim) = simulate(setup.model, &p, &self.opts) else {
            return false;
        };
        let ix = &sim.indices;
        out[..k].copy_from_slice(&sim.p_ao);
        out[k..2 * k].copy_from_slice(&sim.v_lv);
        out[2 * k..3 * k].copy_from_slice(&sim.q_ao);
        out[3 * k..].copy_from_slice(&[
            ix.p_sys, ix.p_dia, ix.pp, ix.map, ix.sv, ix.q_max, ix.edv, ix.esv,
        ]);
        true
    }
}

/// Move the rows of `batch` (base rows from `start`, `blocks` points each) whose
/// simulations all `succeeded` to its front, in order, and return which base rows they
/// are.
fn keep_complete_rows(
    batch: &mut [f64],
    succeeded: &[bool],
    start: usize,
    blocks: usize,
) -> Vec<usize> {
    let rows = succeeded.len() / blocks;
    let per_row = batch.len() / rows;
    let mut kept = Vec::with_capacity(rows);
    for r in 0..rows {
        if succeeded[r * blocks..(r + 1) * blocks].iter().all(|&ok| ok) {
            batch.copy_within(r * per_row..(r + 1) * per_row, kept.len() * per_row);
            kept.push(start + r);
        }
    }
    kept
}

/// The study's outputs: the waveforms P_ao, V_lv and Q_lvao of `k` samples each, then
/// the indices.
fn study_groups(k: usize) -> Vec<OutputGroup> {
    let mut groups = vec![
        OutputGroup {
            name: "p_ao".into(),
            kind: OutputKind::Waveform,
            columns: 0..k,
        },
        OutputGroup {
            name: "v_lv".into(),
            kind: OutputKind::Waveform,
            columns: k..2 * k,
        },
        OutputGroup {
            name: "q_lvao".into(),
            kind: OutputKind::Waveform,
            columns: 2 * k..3 * k,
        },
    ];
    groups.extend(
        INDEX_OUTPUTS
            .iter()
            .enumerate()
            .map(|(i, name)| OutputGroup {
                name: (*name).into(),
                kind: OutputKind::Index,
                columns: 3 * k + i..3 * k + i + 1,
            }),
    );
    groups
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fit::uncertainty::{BoundSide, ParameterUncertainty};

    #[test]
    fn a_twin_varies_its_free_parameters_over_their_intervals_or_relatively() {
        let u = |name, ci95: Option<[f64; 2]>, at_bound| ParameterUncertainty {
            name,
            estimate: 1.0,
            bounds: [0.5, 3.0],
            at_bound,
            locally_identifiable: ci95.is_some(),
            se: None,
            relative_se: None,
            ci95,
            ci95_at_bound: [false; 2],
            interval: crate::fit::uncertainty::IntervalMethod::Local,
            local_ci95: ci95,
            box_share: None,
            determination: crate::fit::determination::Determination::Determined,
        };
        let free = [
            u(ParamName::RSys, Some([1.0, 1.2]), None),
            u(ParamName::CAo, Some([0.2, 1.5]), None),
            u(ParamName::EMax, None, None),
            u(ParamName::TPeak, Some([0.25, 0.35]), Some(BoundSide::Upper)),
        ];
        let setup = twin_setup(Circulation::Open, Params::PAPER1_TRUE, &free, 0.1, 64, true);
        let r: Vec<_> = setup
            .ranges
            .iter()
            .map(|r| (r.name, r.lower, r.upper, r.basis))
            .collect();
        assert_eq!(r[0], (ParamName::RSys, 1.0, 1.2, RangeBasis::Interval));
        // Clipped to the box.
        assert_eq!(r[1], (ParamName::CAo, 0.5, 1.5, RangeBasis::Interval));
        // No interval, or at a bound: ±10 % of the estimate.
        assert_eq!(r[2].3, RangeBasis::Relative);
        assert!((r[2].1 - 1.35).abs() < 1e-12 && (r[2].2 - 1.65).abs() < 1e-12);
        assert_eq!(r[3].3, RangeBasis::Relative);
        // Only the free parameters vary.
        assert_eq!(setup.ranges.len(), 4);
    }
}
