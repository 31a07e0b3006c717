//! Exact sensitivities of the sampled periodic cycle: the derivatives along the start
//! and parameter directions combined through the periodicity condition.

use super::outputs::{Extremes, SampleNodes};
use super::{Alignment, Sensitivities, Simulation, SimulationOptions};
use crate::model::cycle::{CycleRecord, Direction, Linearisation, System};
use crate::model::lanes::{F64x4, Lane, WIDTH, avx2_dispatch, gather};

/// Combine the directions of the sensitivity cycle into total derivatives.
///
/// The periodic unknowns u* = (V_sa, V_lv) satisfy F(u*, θ) = P·x(T; u*, θ) − u* = 0, so
/// du*/dθ = −(P·∂x(T)/∂u − I)⁻¹·P·∂x(T)/∂θ; every derivative along a parameter
/// direction then gets du*/dθ times the derivatives along the two u directions.
pub(super) fn differentiate(
    system: &System,
    record: &CycleRecord,
    dirs: &[Direction],
    sim: &Simulation,
    extremes: &Extremes,
    nodes: &SampleNodes,
    opts: &SimulationOptions,
) -> Sensitivities {
    let period = system.period();
    let coefficients = periodic_coefficients(dirs);
    let opening: Vec<f64> = (0..dirs.len())
        .map(|d| match opts.alignment {
            Alignment::ValveOpening => record.opening_dt.get(d).copied().unwrap_or(0.0),
            Alignment::CycleStart => 0.0,
        })
        .collect();
    let points = Points::new(system, record, dirs, &opening);
    let nd = dirs.len();
    let n = sim.t.len();
    let mut raw = vec![[0.0; 5]; (n + 3) * nd];
    for k in 0..n {
        for node in nodes.start[k]..nodes.start[k + 1] {
            let at = &nodes.points[node];
            let (tc, weight) = (nodes.tc[node], nodes.weight[node]);
            let out = &mut raw[k * nd..(k + 1) * nd];
            points.add_linearised(at.segment, tc, &at.lin, true, weight, out);
        }
    }
    // The extremes, after the samples: P_sys, Q_max (fixed times, by the envelope
    // theorem), and P_dia = P_sa at the moving valve opening.
    let (sys, qmax, dia) = (n * nd, (n + 1) * nd, (n + 2) * nd);
    points.add(extremes.t_p_sys, false, 1.0, &mut raw[sys..sys + nd]);
    points.add(extremes.t_q_max, false, 1.0, &mut raw[qmax..qmax + nd]);
    points.add(extremes.t_opening, true, 1.0, &mut raw[dia..dia + nd]);
    // A parameter direction's total derivative: its own plus c times the two start
    // directions' (the first two rows of each group of `nd`).
    let total = |row: &[[f64; 5]], d: usize, c: &[f64; 2], q: usize| {
        row[d][q] + c[0] * row[0][q] + c[1] * row[1][q]
    };
    let total_dq = |d: usize, c: &[f64; 2], q: usize| {
        dirs[d].dq[q] + c[0] * dirs[0].dq[q] + c[1] * dirs[1].dq[q]
    };
    let rows = coefficients.len();
    let mut s = Sensitivities {
        params: opts.sensitivities.clone(),
        p_ao: Vec::with_capacity(rows),
        q_ao: Vec::with_capacity(rows),
        p_sv: Vec::with_capacity(rows),
        v_lv: Vec::with_capacity(rows),
        sv: Vec::with_capacity(rows),
        p_sys: Vec::with_capacity(rows),
        p_dia: Vec::with_capacity(rows),
        q_max: Vec::with_capacity(rows),
        map: Vec::with_capacity(rows),
        mvp: Vec::with_capacity(rows),
        t_offset: Vec::with_capacity(rows),
        start: Vec::new(),
    };
    for (j, c) in coefficients.iter().enumerate() {
        let d = j + 2;
        let series = |q: usize| -> Vec<f64> {
            raw[..n * nd]
                .chunks_exact(nd)
                .map(|row| total(row, d, c, q))
                .collect()
        };
        s.p_ao.push(series(0));
        s.q_ao.push(series(1));
        s.p_sv.push(series(2));
        s.v_lv.push(series(3));
        s.sv.push(total_dq(d, c, 0));
        s.p_sys.push(total(&raw[sys..], d, c, 0));
        s.q_max.push(total(&raw[qmax..], d, c, 1));
        s.p_dia.push(total(&raw[dia..], d, c, 4));
        s.map.push(total_dq(d, c, 1) / period);
        s.mvp.push(total_dq(d, c, 2) / period);
        s.t_offset
            .push(opening[d] + c[0] * opening[0] + c[1] * opening[1]);
    }
    s.start = coefficients;
    s
}

/// du*/dθ of every parameter direction (after the two start directions): the solution
/// of (P·∂x(T)/∂u − I)·c = −P·∂x(T)/∂θ.
fn periodic_coefficients(dirs: &[Direction]) -> Vec<[f64; 2]> {
    let (u0, u1) = (&dirs[0].dx, &dirs[1].dx);
    let j = [[u0[0] - 1.0, u1[0]], [u0[2], u1[2] - 1.0]];
    let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
    dirs[2..]
        .iter()
        .map(|d| {
            let rhs = [-d.dx[0], -d.dx[2]];
            [
                (j[1][1] * rhs[0] - j[0][1] * rhs[1]) / det,
                (-j[1][0] * rhs[0] + j[0][0] * rhs[1]) / det,
            ]
        })
        .collect()
}

/// The differentiated cycle, read at single points, its directions [`WIDTH`] side by
/// side (as the record keeps their continuous extensions).
struct Points<'a> {
    system: &'a System,
    record: &'a CycleRecord,
    /// Number of directions.
    directions: usize,
    /// Per chunk of directions, δθ.
    dtheta: Vec<[F64x4; 10]>,
    /// Per chunk of directions, the derivative of the sample origin (the valve opening
    /// when the samples are aligned to it, else 0), s.
    opening: Vec<F64x4>,
}

impl<'a> Points<'a> {
    fn new(
        system: &'a System,
        record: &'a CycleRecord,
        dirs: &[Direction],
        opening: &[f64],
    ) -> Self {
        let dtheta = dirs
            .chunks(WIDTH)
            .map(|chunk| std::array::from_fn(|p| gather(chunk, |d| d.dtheta[p])))
            .collect();
        let opening = opening.chunks(WIDTH).map(|c| gather(c, |t| *t)).collect();
        Points {
            system,
            record,
            directions: dirs.len(),
            dtheta,
            opening,
        }
    }

    /// Per direction: the (P_ao, Q_ao, P_sv, V_lv, P_sa) derivatives at cycle time `tc`,
    /// the point moving with the sample origin when `shifted`, times `weight`, added to
    /// `out[direction]`.
    fn add(&self, tc: f64, shifted: bool, weight: f64, out: &mut [[f64; 5]]) {
        let segment = self.record.segment_index(tc);
        let seg = &self.record.segments[segment];
        let lin = self.system.linearise(tc, &seg.state_at(tc), seg.valves);
        self.add_linearised(segment, tc, &lin, shifted, weight, out);
    }

    avx2_dispatch! {
        /// [`Self::add`] at a point already found: in `segment`, linearised as `lin`.
        fn add_linearised, add_linearised_avx2 => add_linearised_with(
            &self,
            segment: usize,
            tc: f64,
            lin: &Linearisation,
            shifted: bool,
            weight: f64,
            out: &mut [[f64; 5]],
        );
    }

    #[inline(always)]
    fn add_linearised_with(
        &self,
        segment: usize,
        tc: f64,
        lin: &Linearisation,
        shifted: bool,
        weight: f64,
        out: &mut [[f64; 5]],
    ) {
        let seg = &self.record.segments[segment];
        let point = seg.point(tc);
        let rate = self.system.rate_at(lin);
        let chunks = self.record.direction_chunks(segment);
        let zero = F64x4::splat(0.0);
        // Over a slice, not a mapped iterator: the latter's `next` was not inlined into
        // the AVX2 instance, and a call out of it costs more than a chunk.
        for (c, coeffs) in chunks.iter().enumerate() {
            let dx_dir = point.eval(coeffs);
            let dt = if shifted { self.opening[c] } else { zero };
            let mut dx = dx_dir;
            for (v, r) in dx.iter_mut().zip(rate) {
                *v = *v + F64x4::splat(r) * dt;
            }
            let ht = self.system.tangent_of(lin, &dx, &self.dtheta[c], dt);
            let p_ao = if seg.valves.aortic { ht.p_lv } else { ht.p_sa };
            let q_ao = if lin.hemo.q_ao > 0.0 { ht.q_ao } else { zero };
            let values = [p_ao, q_ao, ht.p_sv, dx[2], ht.p_sa];
            let first = c * WIDTH;
            let last = self.directions.min(first + WIDTH);
            for (l, o) in out[first..last].iter_mut().enumerate() {
                for (o, v) in o.iter_mut().zip(&values) {
                    *o += weight * v.0[l];
                }
            }
        }
    }
}

#[cfg(all(test, target_arch = "x86_64"))]
mod tests {
    use super::Points;
    use crate::model::cycle::{CycleRecord, System, Tolerances};
    use crate::model::{Circulation, ParamName, Params, initial_state};

    /// Where the processor has AVX2, the AVX2 instance of the derivatives at a point
    /// gives the baseline build's bits, moved with the sample origin or not, for 9
    /// directions (two full chunks and one lane of a third).
    #[test]
    fn the_avx2_point_derivatives_give_the_baseline_bits() {
        if !std::arch::is_x86_feature_detected!("avx2") {
            eprintln!("no AVX2 on this processor: only the baseline build runs here");
            return;
        }
        let p = Params::PAPER1_TRUE;
        let circulation = Circulation::Closed;
        let system = System::new(circulation, &p).unwrap();
        let mut dirs = system.start_directions().to_vec();
        dirs.extend(
            ParamName::ALL
                .iter()
                .filter(|&&n| n != ParamName::Period)
                .map(|&n| system.parameter_direction(n)),
        );
        assert_eq!(dirs.len(), 11);
        dirs.truncate(9);
        let mut record = CycleRecord::default();
        record.keep_directions = true;
        let x0 = initial_state(circulation, &p);
        system
            .integrate_cycle(x0, Tolerances::default(), &mut dirs, &mut record)
            .unwrap();
        let opening: Vec<f64> = (0..dirs.len()).map(|d| 1e-3 * (d as f64 - 4.0)).collect();
        let points = Points::new(&system, &record, &dirs, &opening);
        for k in 0..97 {
            let tc = k as f64 * p.period / 97.0;
            let segment = record.segment_index(tc);
            let seg = &record.segments[segment];
            let lin = system.linearise(tc, &seg.state_at(tc), seg.valves);
            for shifted in [false, true] {
                let mut baseline = vec![[0.0; 5]; dirs.len()];
                let mut avx2 = baseline.clone();
                points.add_linearised_with(segment, tc, &lin, shifted, 0.3, &mut baseline);
                // SAFETY: AVX2 was checked above.
                unsafe { points.add_linearised_avx2(segment, tc, &lin, shifted, 0.3, &mut avx2) };
                let bits = |v: &[[f64; 5]]| -> Vec<u64> {
                    v.iter().flatten().map(|x| x.to_bits()).collect()
                };
                assert!(baseline.iter().flatten().any(|v| *v != 0.0));
                assert_eq!(bits(&baseline), bits(&avx2), "t = {tc}, shifted {shifted}");
            }
        }
    }
}
