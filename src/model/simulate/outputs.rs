//! The sampled cycle and its clinical indices: samples (point values, or window means
//! by three-point Gauss–Legendre on the pieces between valve events), EDV and ESV at the
//! aortic valve's opening and closing, and P_sys and Q_max by Brent's method on
//! the continuous solution.

use super::{Alignment, Convergence, Indices, Sampling, Simulation, SimulationOptions};
use crate::model::SolveError;
use crate::model::cycle::{CycleEnd, CycleRecord, Linearisation, State, System};

/// Where each sample averages the continuous cycle: the nodes of sample k are
/// `start[k]..start[k + 1]`, at cycle times `tc` with weights summing to one.
pub(super) struct SampleNodes {
    pub(super) tc: Vec<f64>,
    pub(super) weight: Vec<f64>,
    pub(super) start: Vec<usize>,
    /// Per node, when the cycle is differentiated: where the sampling found it, for the
    /// derivatives at the same node.
    pub(super) points: Vec<NodePoint>,
}

/// A node's segment of the cycle and the solution there, linearised.
#[derive(Clone, Copy, Debug)]
pub(super) struct NodePoint {
    pub(super) segment: usize,
    pub(super) lin: Linearisation,
}

impl SampleNodes {
    /// Three-point Gauss–Legendre nodes on each piece of every sample's window, the window
    /// cut at the valve events inside it (so every piece is smooth); one node of weight
    /// one per sample when `width` is 0.
    pub(super) fn new(
        times: &[f64],
        t_offset: f64,
        period: f64,
        width: f64,
        record: &CycleRecord,
    ) -> Self {
        let wrap = |t: f64| wrap_time(t, period);
        let mut nodes = SampleNodes {
            tc: Vec::with_capacity(3 * times.len()),
            weight: Vec::with_capacity(3 * times.len()),
            start: Vec::with_capacity(times.len() + 1),
            points: Vec::new(),
        };
        // Three-point Gauss–Legendre on [0, 1]: exact for quintics.
        let g = 0.5 * 0.6f64.sqrt();
        let rule = [
            (0.5 - g, 5.0 / 18.0),
            (0.5, 8.0 / 18.0),
            (0.5 + g, 5.0 / 18.0),
        ];
        let mut cuts = Vec::new();
        for &t in times {
            nodes.start.push(nodes.tc.len());
            let centre = t + t_offset;
            if width <= 0.0 {
                nodes.tc.push(wrap(centre));
                nodes.weight.push(1.0);
                continue;
            }
            let (a, b) = (centre - 0.5 * width, centre + 0.5 * width);
            cuts.clear();
            cuts.push(a);
            for e in &record.events {
                for shift in [-period, 0.0, period] {
                    let te = e.t + shift;
                    if te > a && te < b {
                        cuts.push(te);
                    }
                }
            }
            cuts.push(b);
            cuts.sort_by(f64::total_cmp);
            for piece in cuts.windows(2) {
                let len = piece[1] - piece[0];
                for (node, w) in rule {
                    nodes.tc.push(wrap(piece[0] + node * len));
                    nodes.weight.push(w * len / width);
                }
            }
        }
        nodes.start.push(nodes.tc.len());
        nodes
    }
}

pub(super) fn sample(
    system: &System,
    record: &CycleRecord,
    x0: State,
    end: &CycleEnd,
    convergence: Convergence,
    opts: &SimulationOptions,
) -> Result<(Simulation, Extremes, SampleNodes), SolveError> {
    let period = system.period();
    let opening = record.events.iter().find(|e| e.aortic && e.opened);
    let closing = record.events.iter().find(|e| e.aortic && !e.opened);
    let (edv, esv) = match (opening, closing) {
        (Some(o), Some(c)) => (o.x[2], c.x[2]),
        _ => return Err(SolveError::NoEjection),
    };
    let t_offset = match opts.alignment {
        Alignment::CycleStart => 0.0,
        Alignment::ValveOpening => opening.map(|o| o.t).unwrap_or(0.0),
    };
    let times = sample_times(&opts.sampling, period)?;
    let n = times.len();
    let mut sim = Simulation {
        circulation: system.circulation(),
        t: times,
        t_offset,
        p_ao: Vec::with_capacity(n),
        q_ao: Vec::with_capacity(n),
        p_lv: Vec::with_capacity(n),
        v_lv: Vec::with_capacity(n),
        p_sa: Vec::with_capacity(n),
        p_sv: Vec::with_capacity(n),
        indices: cycle_indices(end, period, (edv, esv)),
        convergence,
        initial_state: x0,
        sensitivities: None,
    };
    let width = opts.sample_window * period / n as f64;
    let mut nodes = SampleNodes::new(&sim.t, t_offset, period, width, record);
    let differentiated = !opts.sensitivities.is_empty();
    if differentiated {
        nodes.points.reserve_exact(nodes.tc.len());
    }
    let mut near = 0;
    for k in 0..n {
        let mean = sample_means(system, record, &mut nodes, k, differentiated, &mut near);
        for (series, v) in [
            &mut sim.p_ao,
            &mut sim.q_ao,
            &mut sim.p_lv,
            &mut sim.v_lv,
            &mut sim.p_sa,
            &mut sim.p_sv,
        ]
        .into_iter()
        .zip(mean)
        {
            series.push(v);
        }
    }
    let (opening, closing) = (opening.expect("checked"), closing.expect("checked"));
    let extremes = ejection_extremes(system, record, (opening.t, closing.t), &sim, width <= 0.0);
    let ix = &mut sim.indices;
    ix.p_sys = extremes.p_sys;
    ix.p_dia = system
        .hemodynamics(opening.t, &opening.x, record.segment_at(opening.t).valves)
        .p_sa;
    ix.pp = ix.p_sys - ix.p_dia;
    ix.q_max = extremes.q_max;
    ix.sv_volume = edv - esv;
    Ok((sim, extremes, nodes))
}

/// The indices that the cycle's integrals and its valve events give (SV, CO, MAP, MVP,
/// stroke work; EDV and ESV); the ones read off the waveform are left 0 for the
/// sampling to fill.
fn cycle_indices(end: &CycleEnd, period: f64, (edv, esv): (f64, f64)) -> Indices {
    Indices {
        p_sys: 0.0,
        p_dia: 0.0,
        pp: 0.0,
        map: end.quadratures[1] / period,
        sv: end.quadratures[0],
        sv_volume: 0.0,
        q_max: 0.0,
        co: end.quadratures[0] / period,
        mvp: end.quadratures[2] / period,
        stroke_work: -end.quadratures[3],
        edv,
        esv,
    }
}

/// The sample times of `sampling` over one period, s (from the cycle origin).
fn sample_times(sampling: &Sampling, period: f64) -> Result<Vec<f64>, SolveError> {
    match sampling {
        Sampling::Uniform(n) => {
            if *n < 2 {
                return Err(SolveError::InvalidSampling {
                    reason: format!("at least 2 samples are needed, got {n}"),
                });
            }
            Ok((0..*n).map(|k| k as f64 * period / *n as f64).collect())
        }
        Sampling::Times(ts) => {
            if let Some(bad) = ts
                .iter()
                .find(|t| !(t.is_finite() && **t >= 0.0 && **t < period))
            {
                return Err(SolveError::InvalidSampling {
                    reason: format!("sample time {bad} s is outside [0, {period}) s"),
                });
            }
            Ok(ts.clone())
        }
    }
}

/// Sample `k`: the weighted mean over its nodes of P_ao, Q_lvao (≥ 0), P_lv, V_lv, P_sa
/// and P_sv; with `linearise`, each node's [`NodePoint`] is kept for the derivatives.
/// `near` is the segment of the node before, where the search for the next starts.
fn sample_means(
    system: &System,
    record: &CycleRecord,
    nodes: &mut SampleNodes,
    k: usize,
    linearise: bool,
    near: &mut usize,
) -> [f64; 6] {
    let mut mean = [0.0; 6];
    for node in nodes.start[k]..nodes.start[k + 1] {
        let (tc, weight) = (nodes.tc[node], nodes.weight[node]);
        // Nodes come in time order but for the wrap at the period.
        let segment = record.segment_index_near(*near, tc);
        *near = segment;
        let seg = &record.segments[segment];
        let x = seg.state_at(tc);
        // The linearisation's pressures and flows are the same numbers (the same
        // activation value), with de/dt besides.
        let h = if linearise {
            let lin = system.linearise(tc, &x, seg.valves);
            nodes.points.push(NodePoint { segment, lin });
            lin.hemo
        } else {
            system.hemodynamics(tc, &x, seg.valves)
        };
        for (m, v) in mean
            .iter_mut()
            .zip([h.p_ao(), h.q_ao.max(0.0), h.p_lv, x[2], h.p_sa, h.p_sv])
        {
            *m += weight * v;
        }
    }
    mean
}

/// Where the continuous cycle has its systolic pressure and peak flow.
///
/// The indices are taken from the continuous solution rather than from the samples:
/// the largest of N samples switches from one sample to the next as parameters move,
/// which puts kinks into any cost that compares P_sys or Q_max, and a least-squares fit
/// stalls on such a kink. The maximum of the continuous P_ao (or Q_lvao) is a smooth
/// function of the parameters wherever it is a single interior maximum, as it is in the
/// ejection of this model (P_lv rises and falls once).
#[derive(Clone, Copy, Debug)]
pub(super) struct Extremes {
    /// Cycle time of the aortic-valve opening, s.
    pub(super) t_opening: f64,
    /// Cycle time of the maximum of P_ao, s.
    pub(super) t_p_sys: f64,
    /// Maximum of P_ao, mmHg.
    pub(super) p_sys: f64,
    /// Cycle time of the maximum of Q_lvao, s.
    pub(super) t_q_max: f64,
    /// Maximum of Q_lvao, mL/s.
    pub(super) q_max: f64,
}

/// The maxima of P_ao and Q_lvao over the ejection from `t_open` to `t_close` (cycle
/// times): the best sample inside the ejection is refined by Brent's method
/// between its neighbouring samples (or the ejection's ends) on the continuous extension.
/// With `point_samples`, `sim`'s samples are point values, and serve as the grid's.
pub(super) fn ejection_extremes(
    system: &System,
    record: &CycleRecord,
    (t_open, t_close): (f64, f64),
    sim: &Simulation,
    point_samples: bool,
) -> Extremes {
    let period = system.period();
    let wrap = |t: f64| wrap_time(t, period);
    let duration = if t_close > t_open {
        t_close - t_open
    } else {
        t_close + period - t_open
    };
    let at = |s: f64| {
        let tc = wrap(t_open + s);
        let seg = record.segment_at(tc);
        system.hemodynamics(tc, &seg.state_at(tc), seg.valves)
    };
    // Sample times as offsets into the ejection, with P_ao and Q_lvao there: the samples
    // themselves when they are point values (inside the ejection Q_lvao ≥ 0, so the
    // sample's clipping at 0 changes nothing), else the continuous cycle's values.
    let mut points: Vec<[f64; 3]> = Vec::with_capacity(sim.t.len() + 2);
    for (k, &t) in sim.t.iter().enumerate() {
        let s = wrap(t + sim.t_offset - t_open);
        if s > 0.0 && s < duration {
            let (p, q) = if point_samples {
                (sim.p_ao[k], sim.q_ao[k])
            } else {
                let h = at(s);
                (h.p_ao(), h.q_ao)
            };
            points.push([s, p, q]);
        }
    }
    points.sort_by(|a, b| a[0].total_cmp(&b[0]));
    // With the ejection's two ends.
    let [first, last] = [0.0, duration].map(|s| {
        let h = at(s);
        [s, h.p_ao(), h.q_ao]
    });
    let n = points.len() + 2;
    let (mut grid, mut p_grid, mut q_grid) = (
        Vec::with_capacity(n),
        Vec::with_capacity(n),
        Vec::with_capacity(n),
    );
    for [s, p, q] in std::iter::once(first).chain(points).chain([last]) {
        grid.push(s);
        p_grid.push(p);
        q_grid.push(q);
    }
    let p = refine_max(&|s| at(s).p_ao(), &grid, &p_grid);
    let q = refine_max(&|s| at(s).q_ao, &grid, &q_grid);
    Extremes {
        t_opening: t_open,
        t_p_sys: wrap(t_open + p.0),
        p_sys: p.1,
        t_q_max: wrap(t_open + q.0),
        q_max: q.1,
    }
}

/// Maximiser and maximum of a unimodal `f` on [grid₀, grid_last], given its `values`
/// on the grid: the best grid point, then Brent's method (parabolic interpolation
/// through the three best points, a golden-section step whenever the parabola is not
/// trusted; Brent 1973, ch. 5) between its neighbours down to 1e-7 of the bracket
/// (about 10 ns for a bracket of one sample spacing; an error δt in the time moves the
/// value only by ½f''δt², some 1e-13 mmHg). On a smooth peak it takes a fraction of the
/// evaluations golden-section search alone needs, each one waiting on the last
/// (`docs/performance.md`, "Searches").
pub(super) fn refine_max(f: &dyn Fn(f64) -> f64, grid: &[f64], values: &[f64]) -> (f64, f64) {
    let best = (0..grid.len())
        .max_by(|&a, &b| values[a].total_cmp(&values[b]))
        .expect("a grid with its two ends");
    let (a, b) = (
        grid[best.saturating_sub(1)],
        grid[(best + 1).min(grid.len() - 1)],
    );
    let tol = 1e-7 * (b - a).max(f64::MIN_POSITIVE);
    let (s, v) = brent_max(f, (a, b), (grid[best], values[best]), tol);
    if v >= values[best] {
        (s, v)
    } else {
        (grid[best], values[best])
    }
}

/// Brent's minimisation of −f on [a, b] from the point `start` = (x, f(x)) inside it,
/// to an absolute tolerance `tol` in x: the maximiser found and f there.
fn brent_max(
    f: &dyn Fn(f64) -> f64,
    (mut a, mut b): (f64, f64),
    start: (f64, f64),
    tol: f64,
) -> (f64, f64) {
    const GOLDEN: f64 = 0.381_966_011_250_105_1; // (3 − √5)/2
    // x: best so far, w: second best, v: the previous w; g = −f at each.
    let (mut x, mut w, mut v) = (start.0, start.0, start.0);
    let (mut gx, mut gw, mut gv) = (-start.1, -start.1, -start.1);
    let (mut d, mut e) = (0.0f64, 0.0f64);
    for _ in 0..100 {
        let mid = 0.5 * (a + b);
        if (x - mid).abs() <= 2.0 * tol - 0.5 * (b - a) {
            break;
        }
        let golden = |x: f64| if x >= mid { a - x } else { b - x };
        let mut parabolic = false;
        if e.abs() > tol {
            // The vertex of the parabola through (x, gx), (w, gw), (v, gv), as x + p/q.
            let r = (x - w) * (gx - gv);
            let mut q = (x - v) * (gx - gw);
            let mut p = (x - v) * q - (x - w) * r;
            q = 2.0 * (q - r);
            if q > 0.0 {
                p = -p;
            }
            q = q.abs();
            let previous = e;
            e = d;
            // Trusted only inside the bracket and shorter than half the step before last.
            if p.abs() < (0.5 * q * previous).abs() && p > q * (a - x) && p < q * (b - x) {
                d = p / q;
                let u = x + d;
                if u - a < 2.0 * tol || b - u < 2.0 * tol {
                    d = tol.copysign(mid - x);
                }
                parabolic = true;
            }
        }
        if !parabolic {
            e = golden(x);
            d = GOLDEN * e;
        }
        let u = if d.abs() >= tol {
            x + d
        } else {
            x + tol.copysign(d)
        };
        let gu = -f(u);
        if gu <= gx {
            if u >= x {
                a = x;
            } else {
                b = x;
            }
            (v, gv, w, gw, x, gx) = (w, gw, x, gx, u, gu);
        } else {
            if u < x {
                a = u;
            } else {
                b = u;
            }
            if gu <= gw || w == x {
                (v, gv, w, gw) = (w, gw, u, gu);
            } else if gu <= gv || v == x || v == w {
                (v, gv) = (u, gu);
            }
        }
    }
    (x, -gx)
}

/// `t` moved into the cycle [0, T), bit for bit `t.rem_euclid(period)`, without its
/// `fmod` for the times within a period of the cycle that sampling produces: on
/// [T, 2T) t − T is exact (Sterbenz' lemma), as `fmod` is; on (−T, 0) `fmod` returns t
/// and `rem_euclid` adds T, as here (at −T, `fmod` gives −0).
#[inline]
fn wrap_time(t: f64, period: f64) -> f64 {
    if (0.0..period).contains(&t) {
        t
    } else if (period..2.0 * period).contains(&t) {
        t - period
    } else if t > -period && t < 0.0 {
        t + period
    } else {
        t.rem_euclid(period)
    }
}

#[cfg(test)]
mod tests {
    use super::{refine_max, wrap_time};
    use std::cell::Cell;

    /// The same bits as `rem_euclid` everywhere: inside, at and around the ends of the
    /// fast ranges, for tiny and far-away times and for several periods.
    #[test]
    fn wrapping_a_time_gives_rem_euclids_bits() {
        for period in [0.85, 0.6, 1.0, 1.3333, 0.1] {
            let mut times = vec![0.0, -0.0, 1e-300, -1e-300, 1e-17, -1e-17, 57.3, -41.9];
            for k in -3..=3 {
                let edge = k as f64 * period;
                times.extend([edge, edge.next_up(), edge.next_down()]);
            }
            times.extend((0..4000).map(|i| -2.5 * period + i as f64 * 1.25e-3 * period));
            for t in times {
                let (got, want) = (wrap_time(t, period), t.rem_euclid(period));
                assert_eq!(got.to_bits(), want.to_bits(), "{t} mod {period}");
            }
        }
    }

    /// Brent's method lands within its tolerance of the maximiser of a smooth peak and of
    /// a corner (where only its golden-section steps work), from a coarse grid, in far
    /// fewer evaluations than golden-section search's 34 for the smooth one.
    #[test]
    fn the_maximum_is_refined_to_its_tolerance() {
        let peak = 0.3141;
        let cases: [(&dyn Fn(f64) -> f64, usize); 2] = [
            (
                &|t: f64| 120.0 - 4e3 * (t - peak).powi(2) + 50.0 * (t - peak).powi(3),
                10,
            ),
            (&|t: f64| 120.0 - 30.0 * (t - peak).abs(), 30),
        ];
        for (f, most) in cases {
            let grid: Vec<f64> = (0..=10).map(|k| 0.1 * k as f64).collect();
            let values: Vec<f64> = grid.iter().map(|&t| f(t)).collect();
            let calls = Cell::new(0);
            let counted = |t: f64| {
                calls.set(calls.get() + 1);
                f(t)
            };
            let (t, v) = refine_max(&counted, &grid, &values);
            // The bracket is two grid spacings, so the tolerance is 2e-8 s.
            assert!((t - peak).abs() <= 3e-8, "argmax {t} vs {peak}");
            assert_eq!(v, f(t));
            assert!(calls.get() <= most, "{} evaluations", calls.get());
        }
    }
}
