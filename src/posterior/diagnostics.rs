//! Convergence diagnostics for the MCMC draws of one scalar parameter
//! (docs/posterior.md): rank-normalised split-R̂, bulk ESS and tail ESS, as defined by
//! Vehtari, Gelman, Simpson, Carpenter and Bürkner (2021), "Rank-normalization,
//! folding, and localization: an improved R̂ for assessing convergence of MCMC",
//! *Bayesian Analysis* 16(2), 667–718.
//!
//! The input is each chain's post-warm-up draws. Every statistic works on the *split*
//! chains: each chain of n draws becomes two of ⌊n/2⌋, its first and its last ⌊n/2⌋
//! draws (the middle draw of an odd-length chain is left out), so that a trend within a
//! chain shows up as disagreement between its halves. All S = 2·m·⌊n/2⌋ split draws of
//! the m chains are then pooled and rank-normalised: with r the average rank of a draw
//! (ties share the mean of their ranks), z = Φ⁻¹((r − 3/8)/(S + 1/4)).
//!
//! * **R̂** is the larger of the classic split-R̂ of the rank-normalised draws (the
//!   bulk) and of the rank-normalised folded draws |x − median| (the tails, i.e. the
//!   scale). It is 1 for chains that agree; Vehtari et al. recommend using a posterior
//!   only when R̂ < 1.01.
//! * **Bulk ESS** is the effective sample size of the rank-normalised split draws.
//! * **Tail ESS** is the smaller of the effective sample sizes of the indicators
//!   I(x ≤ q₀.₀₅) and I(x ≤ q₀.₉₅) over the split draws, with the quantiles of all draws
//!   (linear interpolation, NumPy's and R's type 7).
//!
//! The effective sample size follows the paper's multi-chain estimator: the
//! autocovariance of each split chain at lag t (direct sums over the draws, divided by
//! the chain length) is averaged over chains and combined with the between-chain
//! variance into ρ̂_t = 1 − (W − mean autocovariance_t)/var⁺; pairs ρ̂_{2k} + ρ̂_{2k+1}
//! are summed while positive (Geyer's initial positive sequence, the last even term
//! kept when positive), made monotone (Geyer's initial monotone sequence), and
//! τ̂ = −1 + 2·Σρ̂ gives ESS = S/τ̂. τ̂ is bounded below by 1/log₁₀ S, so an antithetic
//! chain (negative autocorrelation) reports at most S·log₁₀ S. The conventions match
//! ArviZ's `rhat(method="rank")` and `ess(method="bulk" | "tail")`; the test
//! `tests/mcmc_diagnostics.rs` checks them against ArviZ on the committed fixture
//! `tests/fixtures/mcmc_arviz.json`.
//!
//! Sums over lags stop where Geyer's sequence does, so the cost is O(S·τ̂) besides the
//! sorts and 2·S inverse normal CDFs; 4 chains of 1000 draws take about a millisecond.

use serde::{Deserialize, Serialize};
use statrs::distribution::{ContinuousCDF, Normal};

/// Convergence diagnostics of one scalar parameter's draws over several chains.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Diagnostics {
    /// Rank-normalised split-R̂, dimensionless: the larger of the bulk and the folded
    /// (tail) split-R̂ of the rank-normalised draws. Near 1 when the chains agree; above
    /// 1.01 flags chains that have not mixed. +∞ when every split chain stays at one
    /// value but they do not all share it (stuck chains); serde_json writes +∞ as null.
    pub r_hat: f64,
    /// Bulk effective sample size, in draws: how many independent draws the
    /// rank-normalised split draws are worth for estimating the centre of the
    /// posterior. At most S·log₁₀ S for S split draws.
    pub ess_bulk: f64,
    /// Tail effective sample size, in draws: the smaller effective sample size of the
    /// indicators of the 5 % and 95 % quantiles, i.e. how well the central 90 %
    /// interval's ends are estimated.
    pub ess_tail: f64,
}

/// The diagnostics of one scalar parameter from each chain's post-warm-up draws.
///
/// `None` when the draws cannot be diagnosed: fewer than 2 chains, chains of different
/// lengths, fewer than 4 draws per chain, a non-finite draw, or a *constant* parameter —
/// every draw that the split chains keep (all but the middle draw of each odd-length
/// chain) has the same value. R̂ is 0/0 for a constant parameter (ArviZ returns NaN);
/// since identical draws in every chain cannot tell a fixed parameter from a sampler
/// that never moved, they are reported as not diagnosable rather than as converged.
pub fn diagnose(chains: &[Vec<f64>]) -> Option<Diagnostics> {
    let m = chains.len();
    let n = chains.first()?.len();
    if m < 2 || n < 4 || chains.iter().any(|c| c.len() != n) {
        return None;
    }
    if chains.iter().flatten().any(|x| !x.is_finite()) {
        return None;
    }
    let split = Split::new(chains);
    if all_equal(&split.x) {
        return None;
    }

    // R̂ of the bulk and of the folded draws; a folded set without variation (for
    // example two values taken equally often) carries no information and is skipped,
    // which is also what ArviZ's max() does with the NaN it computes for it.
    let bulk = split.with(rank_normalised(&split.x));
    let median = median(&split.x);
    let folded: Vec<f64> = split.x.iter().map(|x| (x - median).abs()).collect();
    let mut r_hat = split_r_hat(&bulk);
    if !all_equal(&folded) {
        r_hat = r_hat.max(split_r_hat(&split.with(rank_normalised(&folded))));
    }

    let ess_bulk = ess(&bulk);
    let mut sorted: Vec<f64> = chains.iter().flatten().copied().collect();
    sorted.sort_by(f64::total_cmp);
    let ess_tail = [0.05, 0.95]
        .iter()
        .map(|&p| {
            let q = quantile_type7(&sorted, p);
            ess(&split.with(
                split
                    .x
                    .iter()
                    .map(|&x| if x <= q { 1.0 } else { 0.0 })
                    .collect(),
            ))
        })
        .fold(f64::INFINITY, f64::min);

    Some(Diagnostics {
        r_hat,
        ess_bulk,
        ess_tail,
    })
}

/// Split chains: `chains` rows of `len` draws each, row-major in `x`.
struct Split {
    chains: usize,
    len: usize,
    x: Vec<f64>,
}

impl Split {
    /// The first and the last ⌊n/2⌋ draws of each chain, as separate chains.
    fn new(chains: &[Vec<f64>]) -> Split {
        let n = chains[0].len();
        let half = n / 2;
        let mut x = Vec::with_capacity(2 * half * chains.len());
        for c in chains {
            x.extend_from_slice(&c[..half]);
        }
        for c in chains {
            x.extend_from_slice(&c[n - half..]);
        }
        Split {
            chains: 2 * chains.len(),
            len: half,
            x,
        }
    }

    /// Other values in the same layout.
    fn with(&self, x: Vec<f64>) -> Split {
        debug_assert_eq!(x.len(), self.x.len());
        Split {
            chains: self.chains,
            len: self.len,
            x,
        }
    }

    fn rows(&self) -> impl Iterator<Item = &[f64]> {
        self.x.chunks_exact(self.len)
    }
}

fn all_equal(x: &[f64]) -> bool {
    x.iter().all(|&v| v == x[0])
}

fn mean(x: &[f64]) -> f64 {
    x.iter().sum::<f64>() / x.len() as f64
}

/// Sample variance (divisor n − 1).
fn variance(x: &[f64]) -> f64 {
    let m = mean(x);
    x.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / (x.len() as f64 - 1.0)
}

/// The median (the mean of the two middle values for an even count).
fn median(x: &[f64]) -> f64 {
    let mut s = x.to_vec();
    s.sort_by(f64::total_cmp);
    let k = s.len() / 2;
    match s.len() % 2 {
        1 => s[k],
        _ => (s[k - 1] + s[k]) / 2.0,
    }
}

/// The p-quantile of sorted values by linear interpolation (type 7), computed as
/// SciPy's `mquantiles(alphap=1, betap=1)` does: position h = S·p + 1 − p (1-based),
/// clipped to [1, S − 1].
fn quantile_type7(sorted: &[f64], p: f64) -> f64 {
    let s = sorted.len();
    let aleph = s as f64 * p + (1.0 - p);
    let k = aleph.clamp(1.0, (s - 1) as f64).floor();
    let gamma = (aleph - k).clamp(0.0, 1.0);
    let k = k as usize;
    (1.0 - gamma) * sorted[k - 1] + gamma * sorted[k]
}

/// Rank normalisation: z = Φ⁻¹((r − 3/8)/(S + 1/4)) with r the average rank (1-based)
/// of each value among all S values.
fn rank_normalised(x: &[f64]) -> Vec<f64> {
    let s = x.len();
    let mut order: Vec<usize> = (0..s).collect();
    order.sort_by(|&a, &b| x[a].total_cmp(&x[b]));
    let normal = Normal::standard();
    let mut z = vec![0.0; s];
    let mut i = 0;
    while i < s {
        let mut j = i;
        while j + 1 < s && x[order[j + 1]] == x[order[i]] {
            j += 1;
        }
        // Positions i..=j (0-based) share the mean rank of i + 1 … j + 1.
        let rank = (i + j + 2) as f64 / 2.0;
        let value = normal.inverse_cdf((rank - 0.375) / (s as f64 + 0.25));
        for &k in &order[i..=j] {
            z[k] = value;
        }
        i = j + 1;
    }
    z
}

/// Classic R̂ of split chains: √(((n − 1)/n·W + B/n)/W) with W the mean within-chain
/// variance and B/n the variance of the chain means. +∞ when every chain is constant
/// (W = 0) but the chains differ; the caller rules out values that are all equal.
fn split_r_hat(s: &Split) -> f64 {
    if s.rows().all(all_equal) {
        return f64::INFINITY;
    }
    let n = s.len as f64;
    let means: Vec<f64> = s.rows().map(mean).collect();
    let within = s.rows().map(variance).sum::<f64>() / s.chains as f64;
    let between = n * variance(&means);
    ((between / within + n - 1.0) / n).sqrt()
}

/// Effective sample size of split chains (Vehtari et al. 2021, eqs. 10–11, with
/// Geyer's initial monotone sequence). Values without variation count as S
/// independent draws, as in ArviZ.
fn ess(s: &Split) -> f64 {
    let total = s.x.len() as f64;
    let (lo, hi) =
        s.x.iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
                (lo.min(v), hi.max(v))
            });
    if hi - lo < 1e-15 {
        return total;
    }
    let n = s.len;
    let nf = n as f64;
    let means: Vec<f64> = s.rows().map(mean).collect();
    let centred: Vec<Vec<f64>> = s
        .rows()
        .zip(&means)
        .map(|(row, m)| row.iter().map(|v| v - m).collect())
        .collect();
    // Autocovariance at lag t (divisor n), averaged over the chains.
    let acov = |t: usize| -> f64 {
        centred
            .iter()
            .map(|d| {
                d[..n - t]
                    .iter()
                    .zip(&d[t..])
                    .map(|(a, b)| a * b)
                    .sum::<f64>()
                    / nf
            })
            .sum::<f64>()
            / s.chains as f64
    };
    let mean_var = acov(0) * nf / (nf - 1.0);
    let var_plus = mean_var * (nf - 1.0) / nf + variance(&means);
    let rho_at = |t: usize| 1.0 - (mean_var - acov(t)) / var_plus;

    let mut rho = vec![0.0; n];
    let mut even = 1.0;
    let mut odd = rho_at(1);
    rho[0] = even;
    rho[1] = odd;
    // Geyer's initial positive sequence.
    let mut t = 1;
    while t + 3 < n && even + odd > 0.0 {
        even = rho_at(t + 1);
        odd = rho_at(t + 2);
        if even + odd >= 0.0 {
            rho[t + 1] = even;
            rho[t + 2] = odd;
        }
        t += 2;
    }
    // The pairs kept are rho[0..=last]; a positive even term after them is kept too.
    let last = t as isize - 2;
    let next = (last + 1) as usize;
    if even > 0.0 {
        rho[next] = even;
    }
    // Geyer's initial monotone sequence.
    let mut t = 1;
    while (t as isize) <= last - 2 {
        if rho[t + 1] + rho[t + 2] > rho[t - 1] + rho[t] {
            rho[t + 1] = (rho[t - 1] + rho[t]) / 2.0;
            rho[t + 2] = rho[t + 1];
        }
        t += 2;
    }
    let tau = -1.0 + 2.0 * rho[..next].iter().sum::<f64>() + rho[next];
    total / tau.max(1.0 / total.log10())
}
