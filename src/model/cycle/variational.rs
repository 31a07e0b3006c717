//! Directions of differentiation: the variational equation δx' = ∂f/∂x·δx + ∂f/∂θ·δθ
//! integrated with the state's own Runge–Kutta stages (forward-mode differentiation of
//! the discrete solution), the derivatives of the pressures and flows along a direction,
//! and the derivative of the aortic-valve opening time.

use super::dopri::{A, B, C, Step, dense_coeffs};
use super::{CycleRecord, Direction, HemoTangent, Linearisation, State, System, Valves};
use crate::model::lanes::{F64x4, Lane, WIDTH, avx2_dispatch, gather, weighted_sum};
use crate::model::params::{Circulation, P_TH, ParamName};

/// How a cycle carries its directions over each step.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub(super) enum Carry {
    /// No directions.
    Nothing,
    /// Newton directions: no parameter part and no continuous extension kept, only
    /// δx(T) (for a Newton step).
    Newton,
    /// Every part: δx, the quadratures' derivatives and, when the record keeps them,
    /// the continuous extensions.
    Full,
}

impl System {
    /// Derivatives of the pressures and flows at `lin` along (δx, δθ, δt): δt moves the
    /// time at which the activation is read (for the derivative of a sample time).
    ///
    /// ```text
    /// δP_sa = (δV_sa − P_sa·δC_ao)/C_ao          δP_sv = (δV_sv − P_sv·δC_sv)/C_sv
    /// δE    = e·δE_max + (1 − e)·δE_min + (E_max − E_min)·(de/dt·δt − (t/t_peak)·de/dt·δt_peak)
    /// δP_lv = E·δV_lv + V_lv·δE
    /// δQ_sys = (δP_sa − δP_sv − Q_sys·δR_sys)/R_sys
    /// δQ_lvao = (δP_lv − δP_sa − Q_lvao·δZ_ao)/Z_ao  (valve open)
    /// δQ_svlv = (δP_sv − δP_lv − Q_svlv·δR_mv)/R_mv  (valve open)
    /// ```
    pub fn tangent(
        &self,
        lin: &Linearisation,
        dx: &State,
        dtheta: &[f64; 10],
        dt: f64,
    ) -> HemoTangent {
        self.tangent_of(lin, dx, dtheta, dt)
    }

    /// [`Self::tangent`] for one direction (`f64`) or several side by side.
    #[inline(always)]
    pub(crate) fn tangent_of<L: Lane>(
        &self,
        lin: &Linearisation,
        dx: &[L; 3],
        dtheta: &[L; 10],
        dt: L,
    ) -> HemoTangent<L> {
        let h = &lin.hemo;
        let s = L::splat;
        let d = |name: ParamName| dtheta[name.index()];
        let p_sa = (dx[0] - s(h.p_sa) * d(ParamName::CAo)) * s(self.inv_c_ao);
        let p_sv = match self.circulation {
            Circulation::Closed => (dx[1] - s(h.p_sv) * d(ParamName::CSv)) * s(self.inv_c_sv),
            Circulation::Open => s(0.0),
        };
        let de = s(lin.de_dt) * (dt - s(lin.t_rel) * d(ParamName::TPeak));
        let d_elastance = s(lin.e) * d(ParamName::EMax)
            + s(1.0 - lin.e) * d(ParamName::EMin)
            + s(self.activation.span()) * de;
        let p_lv = s(lin.elastance) * dx[2] + s(lin.x[2]) * d_elastance;
        let q_ao = if lin.valves.aortic {
            (p_lv - p_sa - s(h.q_ao) * d(ParamName::ZAo)) * s(self.inv_z_ao)
        } else {
            s(0.0)
        };
        let q_mv = if lin.valves.mitral {
            (p_sv - p_lv - s(h.q_mv) * d(ParamName::RMv)) * s(self.inv_r_mv)
        } else {
            s(0.0)
        };
        HemoTangent {
            p_sa,
            p_sv,
            p_lv,
            q_ao,
            q_mv,
            q_sys: (p_sa - p_sv - s(h.q_sys) * d(ParamName::RSys)) * s(self.inv_r_sys),
        }
    }

    /// ∂f/∂x·δx for elastance E and the given valves: the variational equation of a
    /// direction without parameter part (the Newton directions).
    #[inline]
    pub(super) fn state_tangent(&self, elastance: f64, valves: Valves, dx: &State) -> State {
        let p_sa = dx[0] * self.inv_c_ao;
        let p_sv = match self.circulation {
            Circulation::Closed => dx[1] * self.inv_c_sv,
            Circulation::Open => 0.0,
        };
        let p_lv = elastance * dx[2];
        let q_ao = if valves.aortic {
            (p_lv - p_sa) * self.inv_z_ao
        } else {
            0.0
        };
        let q_mv = if valves.mitral {
            (p_sv - p_lv) * self.inv_r_mv
        } else {
            0.0
        };
        let q_sys = (p_sa - p_sv) * self.inv_r_sys;
        let dv_sv = match self.circulation {
            Circulation::Closed => q_sys - q_mv,
            Circulation::Open => 0.0,
        };
        [q_ao - q_sys, dv_sv, q_mv - q_ao]
    }

    /// Derivative of the right-hand side and of the quadrature integrands along a
    /// direction, or several side by side (the variational equation).
    #[inline(always)]
    fn tangent_rhs<L: Lane>(
        &self,
        lin: &Linearisation,
        dx: &[L; 3],
        dtheta: &[L; 10],
    ) -> ([L; 3], [L; 4]) {
        let t = self.tangent_of(lin, dx, dtheta, L::splat(0.0));
        let h = &lin.hemo;
        let dv_lv = h.q_mv - h.q_ao;
        let d_dv_lv = t.q_mv - t.q_ao;
        let d_dv_sv = match self.circulation {
            Circulation::Closed => t.q_sys - t.q_mv,
            Circulation::Open => L::splat(0.0),
        };
        let d_p_ao = if lin.valves.aortic { t.p_lv } else { t.p_sa };
        (
            [t.q_ao - t.q_sys, d_dv_sv, d_dv_lv],
            [
                t.q_ao,
                d_p_ao,
                t.p_sv,
                t.p_lv * L::splat(dv_lv) + L::splat(h.p_lv) * d_dv_lv,
            ],
        )
    }

    /// The directions of the two periodicity unknowns u = (V_sa(0), V_lv(0)); V_sv(0)
    /// follows as V_tot − V_sa − V_lv in the closed loop.
    pub fn start_directions(&self) -> [Direction; 2] {
        let dv_sv = match self.circulation {
            Circulation::Closed => -1.0,
            Circulation::Open => 0.0,
        };
        [
            Direction {
                dx: [1.0, dv_sv, 0.0],
                ..Direction::default()
            },
            Direction {
                dx: [0.0, dv_sv, 1.0],
                ..Direction::default()
            },
        ]
    }

    /// The direction of parameter `name` at fixed unknowns u (V_tot moves V_sv(0)).
    pub fn parameter_direction(&self, name: ParamName) -> Direction {
        let mut d = Direction::default();
        d.dtheta[name.index()] = 1.0;
        if name == ParamName::VTot {
            d.dx[1] = 1.0;
        }
        d
    }

    /// Whether the derivatives of the periodic cycle along parameter `name` follow from
    /// the cycle itself, with no direction to integrate: V_tot in the closed loop.
    ///
    /// On the volumes measured from the intrathoracic pressure,
    /// x' = x − P_th·(C_ao, C_sv, 0), the closed loop is linear and homogeneous:
    ///
    /// ```text
    /// P_sa − P_th = x'_sa/C_ao    P_sv − P_th = x'_sv/C_sv    P_lv − P_th = E(t)·x'_lv
    /// ```
    ///
    /// every flow is a difference of two of these over a resistance, and each valve
    /// opens on the sign of one such difference. So with x'(t) every λ·x'(t), λ > 0, is a
    /// solution too, with the same valve events; the periodic cycle of the total
    /// V' = Σx' = V_tot − P_th·(C_ao + C_sv) is V'/V'₀ times that of V'₀, and
    /// ∂x/∂V_tot = x'/V' at every time (the other parameters held).
    pub fn scales_with_volume(&self, name: ParamName) -> bool {
        name == ParamName::VTot && self.circulation == Circulation::Closed
    }

    /// x' = x − P_th·(C_ao, C_sv, 0) of [`Self::scales_with_volume`], mL.
    pub(crate) fn shifted_state(&self, x: &State) -> State {
        [
            x[0] - P_TH / self.inv_c_ao,
            x[1] - P_TH / self.inv_c_sv,
            x[2],
        ]
    }

    /// V' = V_tot − P_th·(C_ao + C_sv) of [`Self::scales_with_volume`], mL (NaN in the
    /// open loop).
    pub(crate) fn shifted_volume(&self) -> f64 {
        self.shifted_volume
    }

    /// How a cycle carries `directions`, decided once per cycle ([`Carry`]).
    pub(super) fn carry(directions: &[Direction], record: &CycleRecord) -> Carry {
        if directions.is_empty() {
            Carry::Nothing
        } else if !record.keep_directions && directions.iter().all(|d| d.dtheta == [0.0; 10]) {
            Carry::Newton
        } else {
            Carry::Full
        }
    }

    /// Carry every direction over an accepted step from `t` with the step's own stages,
    /// as `carry` ([`Self::carry`]) says.
    #[inline(always)]
    pub(super) fn propagate_directions(
        &self,
        (directions, carry): (&mut [Direction], Carry),
        t: f64,
        step: &Step,
        valves: Valves,
        record: &mut CycleRecord,
    ) {
        match carry {
            Carry::Nothing => {}
            Carry::Newton => self.propagate_newton_directions(directions, step, valves),
            Carry::Full => {
                let lins = self.stage_linearisations(t, step, valves);
                for chunk in directions.chunks_mut(WIDTH) {
                    self.propagate_chunk(chunk, &lins, step.h, record);
                }
            }
        }
    }

    /// [`Self::propagate_directions`] for Newton directions: only δx(T) is needed, and
    /// ∂f/∂x depends on E alone; six stages, since the seventh has weight 0 in δx(t + h).
    /// Each stage's sum written out with its fixed length (as in the state's own step),
    /// so that no closure is left for the inliner to decide on.
    fn propagate_newton_directions(
        &self,
        directions: &mut [Direction],
        step: &Step,
        valves: Valves,
    ) {
        let h = step.h;
        for dir in directions.iter_mut() {
            let dx = dir.dx;
            let mut k = [self.state_tangent(step.acts[0].elastance, valves, &dx); 6];
            macro_rules! stage {
                ($s:literal) => {{
                    let mut dxs = dx;
                    for (i, v) in dxs.iter_mut().enumerate() {
                        *v = dx[i] + h * weighted_sum(&A[$s][..$s], |j| k[j][i]);
                    }
                    k[$s] = self.state_tangent(step.acts[$s].elastance, valves, &dxs);
                }};
            }
            stage!(1);
            stage!(2);
            stage!(3);
            stage!(4);
            stage!(5);
            for (i, v) in dir.dx.iter_mut().enumerate() {
                *v = dx[i] + h * weighted_sum(&B[..6], |j| k[j][i]);
            }
        }
    }

    /// The solution at each stage of `step` (from `t`), linearised.
    #[inline(always)]
    fn stage_linearisations(&self, t: f64, step: &Step, valves: Valves) -> [Linearisation; 7] {
        let h = step.h;
        let lin = |s: usize| self.linearise_with(t + C[s] * h, step.acts[s], &step.xs[s], valves);
        [lin(0), lin(1), lin(2), lin(3), lin(4), lin(5), lin(6)]
    }

    avx2_dispatch! {
        /// Carry up to [`WIDTH`] directions over a step whose stages are linearised at
        /// `lins`: δx_s = δx + h·Σ_j a_sj·δk_j, δk_s = ∂f/∂x(s)·δx_s + ∂f/∂θ(s)·δθ, the
        /// four side by side (unused lanes carry zeros), in one AVX2 register each where
        /// the processor has them.
        fn propagate_chunk, propagate_chunk_avx2 => propagate_chunk_with(
            &self,
            chunk: &mut [Direction],
            lins: &[Linearisation; 7],
            h: f64,
            record: &mut CycleRecord,
        );
    }

    #[inline(always)]
    fn propagate_chunk_with(
        &self,
        chunk: &mut [Direction],
        lins: &[Linearisation; 7],
        h: f64,
        record: &mut CycleRecord,
    ) {
        let zero = F64x4::splat(0.0);
        let (mut dx, mut dtheta, mut dq) = ([zero; 3], [zero; 10], [zero; 4]);
        for (i, v) in dx.iter_mut().enumerate() {
            *v = gather(chunk, |d| d.dx[i]);
        }
        for (i, v) in dtheta.iter_mut().enumerate() {
            *v = gather(chunk, |d| d.dtheta[i]);
        }
        for (i, v) in dq.iter_mut().enumerate() {
            *v = gather(chunk, |d| d.dq[i]);
        }
        let hl = F64x4::splat(h);
        // Σ_j b_j·δkq_j summed as the stages come, in the same order as a sum after them
        // (a loop written out at each stage, so that it inlines into the AVX2 instance:
        // `docs/performance.md`, "Inlining").
        let mut kq_sum = [F64x4::splat(-0.0); 4];
        macro_rules! add_quadratures {
            ($s:expr, $kq:expr) => {
                for (sum, v) in kq_sum.iter_mut().zip($kq) {
                    *sum = *sum + F64x4::splat(B[$s]) * v;
                }
            };
        }
        // The first stage is at δx itself (δx + h·(−0.0)); filling the stage array with
        // it rather than zeros keeps a `memset` call out of the AVX2 instance.
        let first = dx.map(|v| v + hl * F64x4::splat(-0.0));
        let (k0, kq0) = self.tangent_rhs(&lins[0], &first, &dtheta);
        add_quadratures!(0, kq0);
        let mut k = [k0; 7];
        // The seventh stage is the step's end point, so its δx_s is δx(t + h).
        let mut dx1 = dx;
        // Explicit loops rather than `array::from_fn`, whose closures are not always
        // inlined into the AVX2 instance (a call out of it costs more than the step).
        for s in 1..7 {
            let mut dxs = dx;
            for (i, v) in dxs.iter_mut().enumerate() {
                *v = dx[i] + hl * weighted_sum(&A[s][..s], |j| k[j][i]);
            }
            let kq;
            (k[s], kq) = self.tangent_rhs(&lins[s], &dxs, &dtheta);
            add_quadratures!(s, kq);
            dx1 = dxs;
        }
        if record.keep_directions {
            record.direction_coeffs.push(dense_coeffs(&dx, &dx1, &k, h));
        }
        for (q, sum) in dq.iter_mut().zip(kq_sum) {
            *q = *q + hl * sum;
        }
        for (l, dir) in chunk.iter_mut().enumerate() {
            for (v, lane) in dir.dx.iter_mut().zip(&dx1) {
                *v = lane.0[l];
            }
            for (v, lane) in dir.dq.iter_mut().zip(&dq) {
                *v = lane.0[l];
            }
        }
    }

    /// At the first aortic-valve opening, the derivative of its time along each direction:
    /// the opening is P_lv − P_sa = 0, so δt = −(δP_lv − δP_sa)/(d(P_lv − P_sa)/dt).
    pub(super) fn record_opening_derivatives(
        &self,
        directions: &[Direction],
        t: f64,
        x: &State,
        valves: Valves,
        record: &mut CycleRecord,
    ) {
        let lin = self.linearise(t, x, valves);
        let rate = self.stage(t, x, valves).dx;
        let g = self.tangent(&lin, &rate, &[0.0; 10], 1.0);
        let g_dot = g.p_lv - g.p_sa;
        record.opening_dt = directions
            .iter()
            .map(|d| {
                let dg = self.tangent(&lin, &d.dx, &d.dtheta, 0.0);
                -(dg.p_lv - dg.p_sa) / g_dot
            })
            .collect();
    }
}

#[cfg(all(test, target_arch = "x86_64"))]
mod tests {
    use super::super::{CycleRecord, Direction, System, Tolerances};
    use crate::model::{Circulation, ParamName, Params, initial_state};

    fn direction_bits(dirs: &[Direction]) -> Vec<u64> {
        dirs.iter()
            .flat_map(|d| d.dx.iter().chain(&d.dq))
            .map(|v| v.to_bits())
            .collect()
    }

    fn record_bits(record: &CycleRecord) -> Vec<u64> {
        let segments = record.segments.iter().flat_map(|s| {
            let mid = s.state_at(s.t0 + 0.5 * s.h);
            [s.t0, s.h].into_iter().chain(mid)
        });
        let events = record.events.iter().map(|e| e.t);
        let coeffs = record
            .direction_coeffs
            .iter()
            .flat_map(|c| c.iter().flatten().flat_map(|lane| lane.0));
        segments
            .chain(events)
            .chain(coeffs)
            .chain(record.opening_dt.iter().copied())
            .map(f64::to_bits)
            .collect()
    }

    /// Every direction a loop can be differentiated along, the start directions first.
    fn all_directions(system: &System, circulation: Circulation) -> Vec<Direction> {
        let mut dirs = system.start_directions().to_vec();
        dirs.extend(
            ParamName::ALL
                .iter()
                .filter(|&&n| n != ParamName::Period && circulation.uses(n))
                .map(|&n| system.parameter_direction(n)),
        );
        dirs
    }

    /// Whether the processor has AVX2 (else the AVX2 instances cannot be compared).
    fn avx2() -> bool {
        let present = std::arch::is_x86_feature_detected!("avx2");
        if !present {
            eprintln!("no AVX2 on this processor: only the baseline build runs here");
        }
        present
    }

    /// Where the processor has AVX2, its instance of the cycle driver gives the baseline
    /// build's bits: the end state, every direction and quadrature derivative, every
    /// recorded step, event and continuous extension, for both loops (the baseline
    /// instance is the `#[inline(always)]` body called from here, compiled without
    /// AVX2).
    #[test]
    fn the_avx2_cycle_driver_gives_the_baseline_bits() {
        if !avx2() {
            return;
        }
        let p = Params::PAPER1_TRUE;
        let tol = Tolerances::default();
        for circulation in [Circulation::Closed, Circulation::Open] {
            let system = System::new(circulation, &p).unwrap();
            let x0 = initial_state(circulation, &p);
            let mut runs = Vec::new();
            for avx2 in [false, true] {
                let mut dirs = all_directions(&system, circulation);
                let mut record = CycleRecord {
                    keep_directions: true,
                    ..CycleRecord::default()
                };
                let end = if avx2 {
                    // SAFETY: AVX2 was checked above.
                    unsafe { system.integrate_cycle_avx2(x0, tol, &mut dirs, &mut record) }
                } else {
                    system.integrate_cycle_with::<true>(x0, tol, &mut dirs, &mut record)
                }
                .unwrap();
                let mut bits: Vec<u64> = end
                    .x
                    .iter()
                    .chain(&end.quadratures)
                    .map(|v| v.to_bits())
                    .collect();
                bits.extend(direction_bits(&dirs));
                bits.extend(record_bits(&record));
                runs.push(bits);
            }
            assert!(
                runs[0].len() > 1000,
                "{circulation}: {} values",
                runs[0].len()
            );
            assert_eq!(runs[0], runs[1], "{circulation}: the cycle driver");
        }
    }

    /// Where the processor has AVX2, its instance of the direction kernel gives the
    /// baseline build's bits on one step, for a full and a partial chunk of directions
    /// with every part non-zero, in both loops.
    #[test]
    fn the_avx2_direction_kernel_gives_the_baseline_bits() {
        if !avx2() {
            return;
        }
        let p = Params::PAPER1_TRUE;
        for circulation in [Circulation::Closed, Circulation::Open] {
            let system = System::new(circulation, &p).unwrap();
            let x0 = initial_state(circulation, &p);
            let valves = system.valves_for(0.0, &x0);
            let k1 = system.stage(0.0, &x0, valves);
            let step = system.try_step::<true>(0.0, &x0, &k1, 1e-3, valves, true);
            let lins = system.stage_linearisations(0.0, &step, valves);
            for n in [4, 3] {
                let chunk: Vec<Direction> = (0..n)
                    .map(|d| {
                        let v = |i: usize| 0.1 + (d * 17 + i) as f64 * 0.37;
                        Direction {
                            dx: [v(0), v(1), v(2)],
                            dtheta: std::array::from_fn(|i| if i == 9 { 0.0 } else { v(i + 3) }),
                            dq: [v(13), v(14), v(15), v(16)],
                        }
                    })
                    .collect();
                let mut runs = Vec::new();
                for avx2 in [false, true] {
                    let mut dirs = chunk.clone();
                    let mut record = CycleRecord {
                        keep_directions: true,
                        ..CycleRecord::default()
                    };
                    if avx2 {
                        // SAFETY: AVX2 was checked above.
                        unsafe {
                            system.propagate_chunk_avx2(&mut dirs, &lins, step.h, &mut record)
                        };
                    } else {
                        system.propagate_chunk_with(&mut dirs, &lins, step.h, &mut record);
                    }
                    let mut bits = direction_bits(&dirs);
                    bits.extend(record_bits(&record));
                    runs.push(bits);
                }
                assert_ne!(
                    direction_bits(&chunk),
                    runs[0],
                    "the step moved the directions"
                );
                assert_eq!(
                    runs[0], runs[1],
                    "{circulation}: the direction kernel, {n} directions"
                );
            }
        }
    }
}
