//! The sampled cycle and its clinical indices: samples (point values, or window means
//! by two-point Gauss–Legendre on the pieces between valve events), EDV and ESV at the
//! aortic valve's opening and closing, and P_sys and Q_max by golden-section search on
//! the continuous solution.

use super::{Alignment, Convergence, Indices, Sampling, Simulation, SimulationOptions};
use crate::model::SolveError;
use crate::model::cycle::{CycleEnd, CycleRecord, State, System};

/// Where each sample averages the continuous cycle: the nodes of sample k are
/// `start[k]..start[k + 1]`, at cycle times `tc` with weights summing to one.
pub(super) struct SampleNodes {
    pub(super) tc: Vec<f64>,
    pub(super) weight: Vec<f64>,
    pub(super) start: Vec<usize>,
}

impl SampleNodes {
    /// Two-point Gauss–Legendre nodes on each piece of every sample's window, the window
    /// cut at the valve events inside it (so every piece is smooth); one node of weight
    /// one per sample when `width` is 0.
    pub(super) fn new(
        times: &[f64],
        t_offset: f64,
        period: f64,
        width: f64,
        record: &CycleRecord,
    ) -> Self {
        let wrap = |t: f64| t.rem_euclid(period);
        let mut nodes = SampleNodes {
            tc: Vec::with_capacity(2 * times.len()),
            weight: Vec::with_capacity(2 * times.len()),
            start: Vec::with_capacity(times.len() + 1),
        };
        let g = 0.5 / 3f64.sqrt();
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
                for node in [0.5 - g, 0.5 + g] {
                    nodes.tc.push(wrap(piece[0] + node * len));
                    nodes.weight.push(0.5 * len / width);
                }
            }
        }
        nodes.start.push(nodes.tc.len());
        nodes
    }

    pub(super) fn of(&self, k: usize) -> impl Iterator<Item = (f64, f64)> + '_ {
        (self.start[k]..self.start[k + 1]).map(|i| (self.tc[i], self.weight[i]))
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
        indices: Indices {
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
        },
        convergence,
        initial_state: x0,
        sensitivities: None,
    };
    let width = opts.sample_window * period / n as f64;
    let nodes = SampleNodes::new(&sim.t, t_offset, period, width, record);
    for k in 0..n {
        let mean = sample_means(system, record, &nodes, k);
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
    let extremes = ejection_extremes(system, record, opening.t, closing.t, &sim);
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
/// and P_sv.
fn sample_means(system: &System, record: &CycleRecord, nodes: &SampleNodes, k: usize) -> [f64; 6] {
    let mut mean = [0.0; 6];
    for (tc, weight) in nodes.of(k) {
        let seg = record.segment_at(tc);
        let x = seg.state_at(tc);
        let h = system.hemodynamics(tc, &x, seg.valves);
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
/// times): the best sample inside the ejection is refined by golden-section search
/// between its neighbouring samples (or the ejection's ends) on the continuous extension.
pub(super) fn ejection_extremes(
    system: &System,
    record: &CycleRecord,
    t_open: f64,
    t_close: f64,
    sim: &Simulation,
) -> Extremes {
    let period = system.period();
    let wrap = |t: f64| if t >= period { t - period } else { t };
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
    // Sample times as offsets into the ejection, with its two ends.
    let mut grid: Vec<f64> = sim
        .t
        .iter()
        .map(|&t| {
            let s = t + sim.t_offset - t_open;
            s.rem_euclid(period)
        })
        .filter(|&s| s > 0.0 && s < duration)
        .collect();
    grid.sort_by(f64::total_cmp);
    grid.insert(0, 0.0);
    grid.push(duration);
    // One pass over the grid serves both maxima.
    let (p_grid, q_grid): (Vec<f64>, Vec<f64>) = grid
        .iter()
        .map(|&s| {
            let h = at(s);
            (h.p_ao(), h.q_ao)
        })
        .unzip();
    let p = golden_max(&|s| at(s).p_ao(), &grid, &p_grid);
    let q = golden_max(&|s| at(s).q_ao, &grid, &q_grid);
    Extremes {
        t_opening: t_open,
        t_p_sys: wrap(t_open + p.0),
        p_sys: p.1,
        t_q_max: wrap(t_open + q.0),
        q_max: q.1,
    }
}

/// Maximiser and maximum of a unimodal `f` on [grid₀, grid_last], given its `values`
/// on the grid: the best grid point, then golden-section search between its neighbours
/// down to 1e-7 of the bracket (about 10 ns for a bracket of one sample spacing; an
/// error δt in the time moves the value only by ½f''δt², some 1e-13 mmHg).
pub(super) fn golden_max(f: &dyn Fn(f64) -> f64, grid: &[f64], values: &[f64]) -> (f64, f64) {
    let best = (0..grid.len())
        .max_by(|&a, &b| values[a].total_cmp(&values[b]))
        .expect("a grid with its two ends");
    let (mut a, mut b) = (
        grid[best.saturating_sub(1)],
        grid[(best + 1).min(grid.len() - 1)],
    );
    let tol = 1e-7 * (b - a).max(f64::MIN_POSITIVE);
    const INV_PHI: f64 = 0.618_033_988_749_894_9;
    let mut c = b - INV_PHI * (b - a);
    let mut d = a + INV_PHI * (b - a);
    let (mut fc, mut fd) = (f(c), f(d));
    while b - a > tol {
        if fc >= fd {
            b = d;
            d = c;
            fd = fc;
            c = b - INV_PHI * (b - a);
            fc = f(c);
        } else {
            a = c;
            c = d;
            fc = fd;
            d = a + INV_PHI * (b - a);
            fd = f(d);
        }
    }
    let (s, v) = if fc >= fd { (c, fc) } else { (d, fd) };
    if v >= values[best] {
        (s, v)
    } else {
        (grid[best], values[best])
    }
}
