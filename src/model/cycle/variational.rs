//! Directions of differentiation: the variational equation δx' = ∂f/∂x·δx + ∂f/∂θ·δθ
//! integrated with the state's own Runge–Kutta stages (forward-mode differentiation of
//! the discrete solution), the derivatives of the pressures and flows along a direction,
//! and the derivative of the aortic-valve opening time.

use super::dopri::{A, B, C, Step, dense_coeffs};
use super::{
    CycleRecord, Direction, HemoTangent, Linearisation, Quadratures, State, System, Valves,
};
use crate::model::params::{Circulation, ParamName};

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
        let h = &lin.hemo;
        let d = |name: ParamName| dtheta[name.index()];
        let p_sa = (dx[0] - h.p_sa * d(ParamName::CAo)) * self.inv_c_ao;
        let p_sv = match self.circulation {
            Circulation::Closed => (dx[1] - h.p_sv * d(ParamName::CSv)) * self.inv_c_sv,
            Circulation::Open => 0.0,
        };
        let de = lin.de_dt * (dt - lin.t_rel * d(ParamName::TPeak));
        let d_elastance = lin.e * d(ParamName::EMax)
            + (1.0 - lin.e) * d(ParamName::EMin)
            + self.activation.span() * de;
        let p_lv = lin.elastance * dx[2] + lin.x[2] * d_elastance;
        let q_ao = if lin.valves.aortic {
            (p_lv - p_sa - h.q_ao * d(ParamName::ZAo)) * self.inv_z_ao
        } else {
            0.0
        };
        let q_mv = if lin.valves.mitral {
            (p_sv - p_lv - h.q_mv * d(ParamName::RMv)) * self.inv_r_mv
        } else {
            0.0
        };
        HemoTangent {
            p_sa,
            p_sv,
            p_lv,
            q_ao,
            q_mv,
            q_sys: (p_sa - p_sv - h.q_sys * d(ParamName::RSys)) * self.inv_r_sys,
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
    /// direction (the variational equation).
    pub(super) fn tangent_rhs(
        &self,
        lin: &Linearisation,
        dx: &State,
        dtheta: &[f64; 10],
    ) -> (State, Quadratures) {
        let t = self.tangent(lin, dx, dtheta, 0.0);
        let h = &lin.hemo;
        let dv_lv = h.q_mv - h.q_ao;
        let d_dv_lv = t.q_mv - t.q_ao;
        let d_dv_sv = match self.circulation {
            Circulation::Closed => t.q_sys - t.q_mv,
            Circulation::Open => 0.0,
        };
        let d_p_ao = if lin.valves.aortic { t.p_lv } else { t.p_sa };
        (
            [t.q_ao - t.q_sys, d_dv_sv, d_dv_lv],
            [t.q_ao, d_p_ao, t.p_sv, t.p_lv * dv_lv + h.p_lv * d_dv_lv],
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

    /// Carry every direction over an accepted step with the step's own stages.
    pub(super) fn propagate_directions(
        &self,
        directions: &mut [Direction],
        t: f64,
        x0: &State,
        step: &Step,
        valves: Valves,
        record: &mut CycleRecord,
    ) {
        let h = step.h;
        if !record.keep_directions && directions.iter().all(|d| d.dtheta == [0.0; 10]) {
            // Newton directions: only δx(T) is needed, and ∂f/∂x depends on E alone.
            for dir in directions.iter_mut() {
                let mut k = [[0.0; 3]; 7];
                for s in 0..7 {
                    let dxs: State = std::array::from_fn(|i| {
                        dir.dx[i] + h * (0..s).map(|j| A[s][j] * k[j][i]).sum::<f64>()
                    });
                    k[s] = self.state_tangent(step.acts[s].elastance, valves, &dxs);
                }
                dir.dx = std::array::from_fn(|i| {
                    dir.dx[i] + h * (0..6).map(|j| B[j] * k[j][i]).sum::<f64>()
                });
            }
            return;
        }
        let lins: [Linearisation; 7] = std::array::from_fn(|s| {
            let xs: State = std::array::from_fn(|i| {
                x0[i] + h * (0..s).map(|j| A[s][j] * step.k[j][i]).sum::<f64>()
            });
            self.linearise_with(t + C[s] * h, step.acts[s], &xs, valves)
        });
        for dir in directions.iter_mut() {
            let mut k = [[0.0; 3]; 7];
            let mut kq = [[0.0; 4]; 7];
            // The seventh stage is the step's end point, so its dxs is δx(t + h).
            let mut dx1 = dir.dx;
            for s in 0..7 {
                let dxs: State = std::array::from_fn(|i| {
                    dir.dx[i] + h * (0..s).map(|j| A[s][j] * k[j][i]).sum::<f64>()
                });
                (k[s], kq[s]) = self.tangent_rhs(&lins[s], &dxs, &dir.dtheta);
                dx1 = dxs;
            }
            if record.keep_directions {
                record
                    .direction_coeffs
                    .push(dense_coeffs(&dir.dx, &dx1, &k, h));
            }
            dir.dx = dx1;
            for (q, i) in dir.dq.iter_mut().zip(0..4) {
                *q += h * (0..7).map(|j| B[j] * kq[j][i]).sum::<f64>();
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
