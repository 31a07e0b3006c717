//! Exact sensitivities of the sampled periodic cycle: the derivatives along the start
//! and parameter directions combined through the periodicity condition.

use super::outputs::{Extremes, SampleNodes};
use super::{Alignment, Sensitivities, Simulation, SimulationOptions};
use crate::model::cycle::{CycleRecord, Direction, Linearisation, System};
use crate::model::lanes::{F64x4, Lane, WIDTH, avx2_dispatch, gather};
use crate::model::params::{P_TH, ParamName};

/// What the differentiated cycle left for its derivatives: the record with the
/// directions' continuous extensions, the directions at the cycle's end, and where the
/// samples and extremes were read.
pub(super) struct DifferentiatedCycle<'a> {
    pub(super) record: &'a CycleRecord,
    pub(super) dirs: &'a [Direction],
    pub(super) extremes: &'a Extremes,
    pub(super) nodes: &'a SampleNodes,
}

/// Columns of a point's derivatives: P_ao, Q_ao, P_sv, V_lv, P_sa, P_lv.
const COLUMNS: usize = 6;

/// The derivatives at one point, [`WIDTH`] directions side by side: per chunk of
/// directions, one lane value per column.
type PointChunks = [[F64x4; COLUMNS]];

/// Column `q` of direction `d` at a point.
#[inline(always)]
fn at(point: &PointChunks, d: usize, q: usize) -> f64 {
    point[d / WIDTH][q].0[d % WIDTH]
}

/// The derivatives of the samples and of the extremes along every direction, grouped
/// by point: the n samples, then P_sys's and Q_max's times and the valve opening.
struct PointRows {
    /// Chunks of directions per point.
    chunks: usize,
    /// Samples per waveform.
    n: usize,
    rows: Vec<[F64x4; COLUMNS]>,
}

impl PointRows {
    /// The derivatives at sample `k`.
    fn sample(&self, k: usize) -> &PointChunks {
        &self.rows[k * self.chunks..(k + 1) * self.chunks]
    }

    /// The derivatives at the time of P_sys, of Q_max and at the valve opening.
    fn extremes(&self) -> [&PointChunks; 3] {
        std::array::from_fn(|i| self.sample(self.n + i))
    }
}

/// Combine the directions of the sensitivity cycle into total derivatives, and with a
/// linearised Newton step Δu (see [`super::SimulationOptions::linearise_below`]) move
/// the simulation by it.
///
/// The periodic unknowns u* = (V_sa, V_lv) satisfy F(u*, θ) = P·x(T; u*, θ) − u* = 0, so
/// du*/dθ = −(P·∂x(T)/∂u − I)⁻¹·P·∂x(T)/∂θ; every derivative along a parameter
/// direction then gets du*/dθ times the derivatives along the two u directions. The
/// parameters the cycle scales with ([`System::scales_with_volume`]) have no direction:
/// their derivatives are read off the (moved) simulation ([`volume_column`]).
pub(super) fn differentiate(
    system: &System,
    cycle: &DifferentiatedCycle,
    sim: &mut Simulation,
    step: Option<[f64; 2]>,
    opts: &SimulationOptions,
) {
    let opening: Vec<f64> = (0..cycle.dirs.len())
        .map(|d| match opts.alignment {
            Alignment::ValveOpening => cycle.record.opening_dt.get(d).copied().unwrap_or(0.0),
            Alignment::CycleStart => 0.0,
        })
        .collect();
    let rows = point_rows(system, cycle, &opening, sim.t.len());
    if let Some(du) = step {
        let starts = system.start_directions();
        move_by(sim, du, system.period(), &cycle.dirs[..2], &rows, &opening);
        for (x, (a, b)) in sim
            .initial_state
            .iter_mut()
            .zip(starts[0].dx.iter().zip(&starts[1].dx))
        {
            *x += du[0] * a + du[1] * b;
        }
    }
    let mut propagated =
        direction_columns(system.period(), cycle.dirs, &rows, &opening).into_iter();
    let mut s = Sensitivities::with_capacity(opts.sensitivities.len());
    for &name in &opts.sensitivities {
        let column = if system.scales_with_volume(name) {
            volume_column(system, sim)
        } else {
            propagated
                .next()
                .expect("one direction per parameter that does not scale")
        };
        s.push(name, column);
    }
    sim.sensitivities = Some(s);
}

/// The derivatives of every sample (its window's nodes, moving with the sample origin)
/// and at the extremes: P_sys and Q_max at their fixed times (by the envelope theorem),
/// P_dia = P_sa and EDV = V_lv at the moving valve opening.
fn point_rows(
    system: &System,
    cycle: &DifferentiatedCycle,
    opening: &[f64],
    n: usize,
) -> PointRows {
    let (dirs, nodes, extremes) = (cycle.dirs, cycle.nodes, cycle.extremes);
    let points = Points::new(system, cycle.record, dirs, opening);
    let chunks = dirs.len().div_ceil(WIDTH);
    let mut rows = vec![[F64x4::splat(0.0); COLUMNS]; (n + 3) * chunks];
    for k in 0..n {
        for node in nodes.start[k]..nodes.start[k + 1] {
            let point = &nodes.points[node];
            let (tc, weight) = (nodes.tc[node], nodes.weight[node]);
            let out = &mut rows[k * chunks..(k + 1) * chunks];
            points.add_linearised(point.segment, tc, &point.lin, true, weight, out);
        }
    }
    let [sys, qmax, dia] = [n, n + 1, n + 2].map(|i| i * chunks..(i + 1) * chunks);
    points.add(extremes.t_p_sys, false, 1.0, &mut rows[sys]);
    points.add(extremes.t_q_max, false, 1.0, &mut rows[qmax]);
    points.add(extremes.t_opening, true, 1.0, &mut rows[dia]);
    PointRows { chunks, n, rows }
}

/// The derivatives of every output along one parameter: a column of [`Sensitivities`].
struct Column {
    p_ao: Vec<f64>,
    q_ao: Vec<f64>,
    p_sv: Vec<f64>,
    v_lv: Vec<f64>,
    sv: f64,
    p_sys: f64,
    p_dia: f64,
    q_max: f64,
    map: f64,
    mvp: f64,
    t_offset: f64,
    start: [f64; 2],
}

impl Sensitivities {
    fn with_capacity(count: usize) -> Sensitivities {
        Sensitivities {
            params: Vec::with_capacity(count),
            p_ao: Vec::with_capacity(count),
            q_ao: Vec::with_capacity(count),
            p_sv: Vec::with_capacity(count),
            v_lv: Vec::with_capacity(count),
            sv: Vec::with_capacity(count),
            p_sys: Vec::with_capacity(count),
            p_dia: Vec::with_capacity(count),
            q_max: Vec::with_capacity(count),
            map: Vec::with_capacity(count),
            mvp: Vec::with_capacity(count),
            t_offset: Vec::with_capacity(count),
            start: Vec::with_capacity(count),
        }
    }

    fn push(&mut self, name: ParamName, c: Column) {
        self.params.push(name);
        self.p_ao.push(c.p_ao);
        self.q_ao.push(c.q_ao);
        self.p_sv.push(c.p_sv);
        self.v_lv.push(c.v_lv);
        self.sv.push(c.sv);
        self.p_sys.push(c.p_sys);
        self.p_dia.push(c.p_dia);
        self.q_max.push(c.q_max);
        self.map.push(c.map);
        self.mvp.push(c.mvp);
        self.t_offset.push(c.t_offset);
        self.start.push(c.start);
    }
}

/// The total derivatives along every parameter direction (directions 2, 3, …): its
/// own plus c times the two start directions' (directions 0 and 1), c = du*/dθ.
///
/// The samples are combined a chunk of directions at a time, each lane computing the
/// same `own + c₀·start₀ + c₁·start₁` as a single direction would (the same bits).
fn direction_columns(
    period: f64,
    dirs: &[Direction],
    rows: &PointRows,
    opening: &[f64],
) -> Vec<Column> {
    let coefficients = periodic_coefficients(dirs);
    let coefficient_lanes: Vec<[F64x4; 2]> = (0..rows.chunks)
        .map(|chunk| {
            std::array::from_fn(|i| {
                F64x4(std::array::from_fn(|l| {
                    let d = chunk * WIDTH + l;
                    if d >= 2 && d < dirs.len() {
                        coefficients[d - 2][i]
                    } else {
                        0.0
                    }
                }))
            })
        })
        .collect();
    let mut columns: Vec<Column> = coefficients
        .iter()
        .enumerate()
        .map(|(j, c)| {
            let d = j + 2;
            let total = |point: &PointChunks, q: usize| {
                at(point, d, q) + c[0] * at(point, 0, q) + c[1] * at(point, 1, q)
            };
            let total_dq = |q: usize| dirs[d].dq[q] + c[0] * dirs[0].dq[q] + c[1] * dirs[1].dq[q];
            let [sys, qmax, dia] = rows.extremes();
            Column {
                p_ao: Vec::new(),
                q_ao: Vec::new(),
                p_sv: Vec::new(),
                v_lv: Vec::new(),
                sv: total_dq(0),
                p_sys: total(sys, 0),
                q_max: total(qmax, 1),
                p_dia: total(dia, 4),
                map: total_dq(1) / period,
                mvp: total_dq(2) / period,
                t_offset: opening[d] + c[0] * opening[0] + c[1] * opening[1],
                start: *c,
            }
        })
        .collect();
    // Per column q and chunk of directions, the totals over the samples side by side,
    // then each lane's series.
    let mut lanes: Vec<F64x4> = Vec::with_capacity(rows.n);
    for q in 0..4 {
        for (chunk, c) in coefficient_lanes.iter().enumerate() {
            lanes.clear();
            lanes.extend((0..rows.n).map(|k| {
                let point = rows.sample(k);
                let starts = point[0][q].0;
                point[chunk][q] + c[0] * F64x4::splat(starts[0]) + c[1] * F64x4::splat(starts[1])
            }));
            for l in 0..WIDTH {
                let d = chunk * WIDTH + l;
                if d < 2 || d >= dirs.len() {
                    continue;
                }
                let series: Vec<f64> = lanes.iter().map(|v| v.0[l]).collect();
                let column = &mut columns[d - 2];
                match q {
                    0 => column.p_ao = series,
                    1 => column.q_ao = series,
                    2 => column.p_sv = series,
                    _ => column.v_lv = series,
                }
            }
        }
    }
    columns
}

/// The derivatives along V_tot in the closed loop, from the periodic cycle `sim` itself
/// ([`System::scales_with_volume`]): the cycle is V' times a cycle of unit volume on the
/// pressures measured from P_th, so with V' = V_tot − P_th·(C_ao + C_sv)
///
/// ```text
/// ∂P/∂V_tot = (P − P_th)/V'     for P_ao, P_sv, P_sys, P_dia, MAP and MVP
/// ∂y/∂V_tot = y/V'              for Q_ao, Q_max, V_lv and SV
/// ∂t_offset/∂V_tot = 0          (the valve events keep their times)
/// ∂u*/∂V_tot = (V_sa(0) − P_th·C_ao, V_lv(0))/V'
/// ```
///
/// The samples are window means with weights summing to one, so they scale as the
/// waveform does. These are the derivatives of the exact periodic cycle; the directions'
/// are those of the integrated one, and the two differ by about the integration and
/// periodicity tolerances (tests/model_sensitivities.rs compares them).
fn volume_column(system: &System, sim: &Simulation) -> Column {
    let scale = 1.0 / system.shifted_volume();
    let pressure = |p: f64| (p - P_TH) * scale;
    let linear = |y: f64| y * scale;
    let ix = &sim.indices;
    let x0 = system.shifted_state(&sim.initial_state);
    Column {
        p_ao: sim.p_ao.iter().map(|&p| pressure(p)).collect(),
        q_ao: sim.q_ao.iter().map(|&q| linear(q)).collect(),
        p_sv: sim.p_sv.iter().map(|&p| pressure(p)).collect(),
        v_lv: sim.v_lv.iter().map(|&v| linear(v)).collect(),
        sv: linear(ix.sv),
        p_sys: pressure(ix.p_sys),
        p_dia: pressure(ix.p_dia),
        q_max: linear(ix.q_max),
        map: pressure(ix.map),
        mvp: pressure(ix.mvp),
        t_offset: 0.0,
        start: [x0[0] * scale, x0[2] * scale],
    }
}

/// Move every output of `sim` by the Newton step Δu to first order: each value gets
/// Δu₀ and Δu₁ times its derivatives along the two start directions `starts`.
///
/// ```text
/// samples   P_ao, Q_ao, P_lv, V_lv, P_sa, P_sv     (the window means, moving origin)
/// P_sys, Q_max at their times; P_dia = P_sa, EDV = V_lv at the moving opening
/// SV, MAP·T, MVP·T, −stroke work                   (the cycle integrals)
/// ESV = EDV − SV_volume with dSV_volume = dSV      (the same quantity of the cycle)
/// ```
fn move_by(
    sim: &mut Simulation,
    du: [f64; 2],
    period: f64,
    starts: &[Direction],
    rows: &PointRows,
    opening: &[f64],
) {
    let along = |point: &PointChunks, q: usize| du[0] * at(point, 0, q) + du[1] * at(point, 1, q);
    let along_dq = |q: usize| du[0] * starts[0].dq[q] + du[1] * starts[1].dq[q];
    for k in 0..rows.n {
        let point = rows.sample(k);
        for (series, q) in [
            (&mut sim.p_ao, 0),
            (&mut sim.q_ao, 1),
            (&mut sim.p_sv, 2),
            (&mut sim.v_lv, 3),
            (&mut sim.p_sa, 4),
            (&mut sim.p_lv, 5),
        ] {
            series[k] += along(point, q);
        }
    }
    let [sys, qmax, dia] = rows.extremes();
    let ix = &mut sim.indices;
    let d_sv = along_dq(0);
    let d_edv = along(dia, 3);
    ix.p_sys += along(sys, 0);
    ix.q_max += along(qmax, 1);
    ix.p_dia += along(dia, 4);
    ix.pp = ix.p_sys - ix.p_dia;
    ix.sv += d_sv;
    ix.co = ix.sv / period;
    ix.map += along_dq(1) / period;
    ix.mvp += along_dq(2) / period;
    ix.stroke_work -= along_dq(3);
    ix.edv += d_edv;
    ix.esv += d_edv - d_sv;
    ix.sv_volume = ix.edv - ix.esv;
    sim.t_offset += du[0] * opening[0] + du[1] * opening[1];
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
            dtheta,
            opening,
        }
    }

    /// Per direction: the (P_ao, Q_ao, P_sv, V_lv, P_sa, P_lv) derivatives at cycle time `tc`,
    /// the point moving with the sample origin when `shifted`, times `weight`, added to
    /// `out[direction]`.
    fn add(&self, tc: f64, shifted: bool, weight: f64, out: &mut PointChunks) {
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
            out: &mut PointChunks,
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
        out: &mut PointChunks,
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
            let values = [p_ao, q_ao, ht.p_sv, dx[2], ht.p_sa, ht.p_lv];
            for (o, v) in out[c].iter_mut().zip(values) {
                *o = *o + F64x4::splat(weight) * v;
            }
        }
    }
}

#[cfg(all(test, target_arch = "x86_64"))]
mod tests {
    use super::Points;
    use crate::model::cycle::{CycleRecord, System, Tolerances};
    use crate::model::lanes::{F64x4, Lane, WIDTH};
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
                let mut baseline =
                    vec![[F64x4::splat(0.0); super::COLUMNS]; dirs.len().div_ceil(WIDTH)];
                let mut avx2 = baseline.clone();
                points.add_linearised_with(segment, tc, &lin, shifted, 0.3, &mut baseline);
                // SAFETY: AVX2 was checked above.
                unsafe { points.add_linearised_avx2(segment, tc, &lin, shifted, 0.3, &mut avx2) };
                let bits = |v: &[[F64x4; super::COLUMNS]]| -> Vec<u64> {
                    v.iter()
                        .flatten()
                        .flat_map(|x| x.0)
                        .map(|x| x.to_bits())
                        .collect()
                };
                assert!(
                    baseline
                        .iter()
                        .flatten()
                        .any(|v| v.0.iter().any(|x| *x != 0.0))
                );
                assert_eq!(bits(&baseline), bits(&avx2), "t = {tc}, shifted {shifted}");
            }
        }
    }
}
