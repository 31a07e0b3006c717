//! Sampling a visit's posterior with the No-U-Turn Sampler (Hoffman & Gelman 2014, as
//! Stan runs it: multinomial trajectories, step size by dual averaging, a mass matrix
//! adapted in warm-up), from the `nuts-rs` crate (pymc-devs, the sampler behind
//! nutpie); `docs/posterior.md`, "Sampler".
//!
//! Each chain runs on its own rayon task with its own warm-started simulation, seeded
//! from the run's seed and the chain's index, so one seed gives the same draws on one
//! machine whatever the number of threads. The chains may pause together to ask whether
//! their draws already make a reliable run, and stop there.

use super::density::{LogPosterior, Unconstrained};
use crate::fit::problem::FitSpec;
use crate::progress::Progress;
use nuts_rs::{
    Chain, CpuLogpFunc, CpuMath, CpuMathError, HasDims, LogpError, LowRankNutsSettings, Settings,
};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use std::collections::HashMap;

/// The model cannot be simulated at a proposed point; NUTS treats the trajectory as
/// divergent and goes on.
#[derive(Debug, thiserror::Error)]
#[error("the model cannot be simulated or differentiated at this point")]
pub struct NotSimulated;

impl LogpError for NotSimulated {
    fn is_recoverable(&self) -> bool {
        true
    }
}

/// [`LogPosterior`] in the form `nuts-rs` samples.
struct Density<'a>(LogPosterior<'a>);

impl HasDims for Density<'_> {
    fn dim_sizes(&self) -> HashMap<String, u64> {
        HashMap::from([(
            "unconstrained_parameter".to_string(),
            self.0.map().coordinates().len() as u64,
        )])
    }
}

impl CpuLogpFunc for Density<'_> {
    type LogpError = NotSimulated;
    type FlowParameters = ();
    type ExpandedVector = Vec<f64>;

    fn dim(&self) -> usize {
        self.0.map().coordinates().len()
    }

    fn logp(&mut self, z: &[f64], gradient: &mut [f64]) -> Result<f64, NotSimulated> {
        self.0.log_density(z, gradient).ok_or(NotSimulated)
    }

    fn expand_vector<R: rand::Rng + ?Sized>(
        &mut self,
        _rng: &mut R,
        z: &[f64],
    ) -> Result<Vec<f64>, CpuMathError> {
        Ok(z.to_vec())
    }
}

/// How one run of chains is set up.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ChainSettings {
    /// Chains, run in parallel.
    pub chains: usize,
    /// Warm-up iterations per chain (step size and mass matrix adaptation; discarded).
    pub warmup: usize,
    /// Draws per chain after warm-up.
    pub draws: usize,
    /// Seed of the whole run.
    pub seed: u64,
    /// Largest tree depth: at most 2^depth − 1 leapfrog steps per draw.
    pub max_depth: u64,
    /// The mean acceptance probability the step size is adapted to.
    pub target_accept: f64,
}

/// One chain's draws and what the sampler reported along the way.
#[derive(Clone, Debug, PartialEq)]
pub struct ChainRun {
    /// The draws after warm-up, θ in the order of the free parameters.
    pub draws: Vec<Vec<f64>>,
    /// Divergent transitions after warm-up.
    pub divergences: usize,
    /// The adapted step size (in z).
    pub step_size: f64,
    /// Mean tree depth of the draws.
    pub mean_tree_depth: f64,
    /// Draws whose trajectory reached the largest tree depth.
    pub max_depth_hits: usize,
    /// Density evaluations, warm-up included.
    pub gradients: u64,
}

/// Why a run stopped.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ChainError {
    /// Cancelled through its [`Progress`].
    #[error("cancelled")]
    Cancelled,
    /// The sampler failed (e.g. no simulable starting point).
    #[error("the sampler failed: {0}")]
    Sampler(String),
}

/// Tree depth of a trajectory of `steps` leapfrog steps: steps = 2^depth − 1.
fn tree_depth(steps: u64) -> u64 {
    u64::from(64 - steps.leading_zeros())
}

/// What the chains sample and where they start.
#[derive(Clone, Copy, Debug)]
pub struct ChainStart<'a> {
    /// The likelihood.
    pub spec: &'a FitSpec,
    /// Waveform samples of its data.
    pub samples: usize,
    /// The sampler's coordinates.
    pub map: &'a Unconstrained,
    /// θ every chain starts about.
    pub start: &'a [f64],
    /// SD of each chain's start about it, in u.
    pub spread: &'a [f64],
}

/// Whether the chains' draws so far make a run that may stop.
pub type Enough<'a> = &'a (dyn Fn(&[ChainRun]) -> bool + Sync);

/// Draws per chain before a run first asks whether it is already reliable.
pub const FIRST_LOOK: usize = 100;
/// Draws per chain between two such looks.
pub const LOOK_EVERY: usize = 50;

/// Run `settings.chains` chains on the posterior of `from.spec` through `from.map`,
/// each started at `from.start` moved in u by N(0, spread_j²); `progress` is told the
/// iterations done by all chains every 50, and its cancellation stops them.
///
/// With `enough`, the chains pause together after [`FIRST_LOOK`] draws each and then
/// every [`LOOK_EVERY`], and stop early once `enough` says their draws so far suffice;
/// without it (or until then) each makes `settings.draws`. The look reads only the
/// draws, so a seed gives the same draws whatever the number of threads.
///
/// A `nuts-rs` chain cannot move between threads, so each lives on a scoped thread of
/// its own, told by this one how far to go; no more of them compute at once than the
/// current rayon pool has threads.
pub fn run_chains(
    from: &ChainStart,
    settings: ChainSettings,
    progress: &Progress,
    enough: Option<Enough>,
) -> Result<Vec<ChainRun>, ChainError> {
    use std::sync::mpsc;
    let permits = Permits::new(rayon::current_num_threads());
    std::thread::scope(|scope| {
        let (report, reports) = mpsc::channel::<(usize, Result<ChainRun, ChainError>)>();
        let mut orders = Vec::with_capacity(settings.chains);
        for chain in 0..settings.chains {
            let (order, orders_in) = mpsc::channel::<usize>();
            orders.push(order);
            let (report, permits) = (report.clone(), &permits);
            scope.spawn(move || {
                let mut running: Option<RunningChain> = None;
                // Each order is a number of iterations; the orders' end is the run's.
                while let Ok(iterations) = orders_in.recv() {
                    let step = || {
                        let running = match running.take() {
                            Some(r) => r,
                            None => RunningChain::start(from, settings, chain)?,
                        };
                        let running = running.advance(iterations, settings, progress)?;
                        let run = running.report();
                        Ok((running, run))
                    };
                    // A panic ends this chain with an error the run returns, rather than
                    // leaving the others waiting for its report.
                    let done = permits
                        .with(|| std::panic::catch_unwind(std::panic::AssertUnwindSafe(step)))
                        .unwrap_or_else(|_| {
                            Err(ChainError::Sampler(format!("chain {chain} panicked")))
                        });
                    let failed = done.is_err();
                    let sent = report.send((
                        chain,
                        done.map(|(r, run)| {
                            running = Some(r);
                            run
                        }),
                    ));
                    if failed || sent.is_err() {
                        return;
                    }
                }
            });
        }
        drop(report);
        let mut drawn = 0;
        loop {
            let block = match (enough, drawn) {
                (None, _) => settings.draws,
                (Some(_), 0) => FIRST_LOOK,
                (Some(_), _) => LOOK_EVERY,
            }
            .min(settings.draws - drawn);
            let iterations = block + if drawn == 0 { settings.warmup } else { 0 };
            for order in &orders {
                // A chain that failed has already reported why.
                let _ = order.send(iterations);
            }
            let mut runs: Vec<Option<ChainRun>> = vec![None; settings.chains];
            for _ in 0..settings.chains {
                let (chain, run) = reports
                    .recv()
                    .map_err(|_| ChainError::Sampler("a chain's thread ended".into()))?;
                runs[chain] = Some(run?);
            }
            let runs: Vec<ChainRun> = runs.into_iter().flatten().collect();
            drawn += block;
            if drawn >= settings.draws || enough.is_some_and(|enough| enough(&runs)) {
                return Ok(runs);
            }
        }
    })
}

/// A counting semaphore: at most `n` of the chains' threads compute at once.
struct Permits {
    free: std::sync::Mutex<usize>,
    freed: std::sync::Condvar,
}

impl Permits {
    fn new(n: usize) -> Permits {
        Permits {
            free: std::sync::Mutex::new(n.max(1)),
            freed: std::sync::Condvar::new(),
        }
    }

    /// Run `work` holding one permit.
    fn with<T>(&self, work: impl FnOnce() -> T) -> T {
        let mut free = self.free.lock().unwrap_or_else(|e| e.into_inner());
        while *free == 0 {
            free = self.freed.wait(free).unwrap_or_else(|e| e.into_inner());
        }
        *free -= 1;
        drop(free);
        let out = work();
        *self.free.lock().unwrap_or_else(|e| e.into_inner()) += 1;
        self.freed.notify_one();
        out
    }
}

/// A chain between its start and its last draw.
struct RunningChain<'a> {
    sampler: <LowRankNutsSettings as Settings>::Chain<CpuMath<Density<'a>>>,
    map: &'a Unconstrained,
    run: ChainRun,
    /// Sum of the draws' tree depths.
    depth_sum: u64,
}

impl<'a> RunningChain<'a> {
    /// Chain `chain` of the run, at its jittered start.
    fn start(
        from: &ChainStart<'a>,
        settings: ChainSettings,
        chain: usize,
    ) -> Result<RunningChain<'a>, ChainError> {
        let ChainStart {
            spec,
            samples,
            map,
            start,
            spread,
        } = *from;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(settings.seed);
        rng.set_stream(chain as u64);
        let posterior = LogPosterior::new(spec, samples, map.clone());
        let centre = map.u(start);
        let mut nuts = LowRankNutsSettings {
            num_tune: settings.warmup as u64,
            num_draws: settings.draws as u64,
            maxdepth: settings.max_depth,
            num_chains: settings.chains,
            seed: settings.seed,
            ..Default::default()
        };
        nuts.adapt_options.step_size_settings.target_accept = settings.target_accept;
        let mut sampler = nuts
            .new_chain(chain as u64, CpuMath::new(Density(posterior)), &mut rng)
            .map_err(|e| ChainError::Sampler(e.to_string()))?;
        // Up to 20 jittered starts: a start where the model cannot be simulated is redrawn.
        let mut started = Err(ChainError::Sampler("no start".into()));
        for attempt in 0..20 {
            let z0: Vec<f64> = centre
                .iter()
                .zip(spread)
                .map(|(c, s)| {
                    let e: f64 = StandardNormal.sample(&mut rng);
                    c + if attempt < 19 { s * e } else { 0.0 }
                })
                .collect();
            started = sampler
                .set_position(&z0)
                .map_err(|e| ChainError::Sampler(e.to_string()));
            if started.is_ok() {
                break;
            }
        }
        started?;
        Ok(RunningChain {
            sampler,
            map,
            run: ChainRun {
                draws: Vec::with_capacity(settings.draws),
                divergences: 0,
                step_size: f64::NAN,
                mean_tree_depth: 0.0,
                max_depth_hits: 0,
                gradients: 0,
            },
            depth_sum: 0,
        })
    }

    /// `iterations` more sampler iterations (warm-up ones first, as the sampler counts).
    fn advance(
        mut self,
        iterations: usize,
        settings: ChainSettings,
        progress: &Progress,
    ) -> Result<Self, ChainError> {
        for _ in 0..iterations {
            if progress.cancelled() {
                return Err(ChainError::Cancelled);
            }
            let (z, info) = self
                .sampler
                .draw()
                .map_err(|e| ChainError::Sampler(e.to_string()))?;
            let run = &mut self.run;
            run.gradients += info.num_gradients.max(info.num_steps);
            if !info.tuning {
                let depth = tree_depth(info.num_steps);
                self.depth_sum += depth;
                run.max_depth_hits += usize::from(depth >= settings.max_depth);
                run.divergences += usize::from(info.diverging);
                run.step_size = info.step_size;
                run.draws.push(self.map.theta(&z));
            }
            progress.tick_every(50);
        }
        Ok(self)
    }

    /// The chain's draws and statistics so far.
    fn report(&self) -> ChainRun {
        ChainRun {
            mean_tree_depth: self.depth_sum as f64 / self.run.draws.len().max(1) as f64,
            ..self.run.clone()
        }
    }
}
