//! The right-hand side of docs/model.md's closed and open loops on the stressed volumes, the
//! pressures and flows it is made of, and the activation read at a stage's time.

use super::{Hemodynamics, Linearisation, Quadratures, State, System, Valves};
use crate::model::SolveError;
use crate::model::elastance::Activation;
use crate::model::params::{Circulation, P_SV_OPEN, P_TH, Params};

/// Activation at one time: e, de/dt (only when asked for; else 0) and E.
#[derive(Clone, Copy, Debug, Default)]
pub(super) struct Act {
    pub(super) e: f64,
    pub(super) de_dt: f64,
    pub(super) elastance: f64,
}

/// Stage evaluation: derivative, quadrature integrands and the activation used.
pub(super) struct Stage {
    pub(super) dx: State,
    pub(super) dq: Quadratures,
    pub(super) act: Act,
}

impl System {
    /// Build the right-hand side, validating the parameters first.
    pub fn new(circulation: Circulation, p: &Params) -> Result<Self, SolveError> {
        p.validate(circulation)?;
        let (inv_c_sv, shifted_volume) = match circulation {
            Circulation::Closed => {
                let c_sv = p.c_sv.unwrap_or(f64::NAN);
                let v_tot = p.v_tot.unwrap_or(f64::NAN);
                (1.0 / c_sv, v_tot - P_TH * (p.c_ao + c_sv))
            }
            Circulation::Open => (0.0, f64::NAN),
        };
        Ok(System {
            circulation,
            activation: Activation::new(p.t_peak, p.e_min, p.e_max),
            period: p.period,
            inv_c_ao: 1.0 / p.c_ao,
            inv_c_sv,
            inv_r_sys: 1.0 / p.r_sys,
            inv_r_mv: 1.0 / p.r_mv,
            inv_z_ao: 1.0 / p.z_ao,
            e_min: p.e_min,
            t_peak: p.t_peak,
            shifted_volume,
        })
    }

    /// The circulation this system models.
    pub fn circulation(&self) -> Circulation {
        self.circulation
    }

    /// Heart period T, s.
    pub fn period(&self) -> f64 {
        self.period
    }

    #[inline]
    pub(super) fn p_sv(&self, x: &State) -> f64 {
        match self.circulation {
            Circulation::Closed => x[1] * self.inv_c_sv,
            Circulation::Open => P_SV_OPEN,
        }
    }

    /// Pressures and flows at time `t` (s into the cycle) for state `x` and valve state.
    pub fn hemodynamics(&self, t: f64, x: &State, valves: Valves) -> Hemodynamics {
        self.hemodynamics_with(self.activation.elastance(t), x, valves)
    }

    #[inline]
    pub(super) fn hemodynamics_with(
        &self,
        elastance: f64,
        x: &State,
        valves: Valves,
    ) -> Hemodynamics {
        let p_sa = x[0] * self.inv_c_ao;
        let p_sv = self.p_sv(x);
        let p_lv = elastance * x[2] + P_TH;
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
        Hemodynamics {
            p_sa,
            p_sv,
            p_lv,
            q_ao,
            q_mv,
            q_sys: (p_sa - p_sv) * self.inv_r_sys,
        }
    }

    /// The valve state that the pressures of `x` at time `t` imply (diodes).
    pub fn valves_for(&self, t: f64, x: &State) -> Valves {
        let h = self.hemodynamics(
            t,
            x,
            Valves {
                aortic: false,
                mitral: false,
            },
        );
        Valves {
            aortic: h.p_lv > h.p_sa,
            mitral: h.p_sv > h.p_lv,
        }
    }

    #[inline]
    pub(super) fn act<const RATE: bool>(&self, t: f64) -> Act {
        let (e, de_dt) = if RATE {
            self.activation.with_rate(t)
        } else {
            (self.activation.normalised(t), 0.0)
        };
        Act {
            e,
            de_dt,
            elastance: self.activation.span() * e + self.e_min,
        }
    }

    #[inline]
    pub(super) fn stage(&self, t: f64, x: &State, valves: Valves) -> Stage {
        self.stage_with(self.act::<false>(t), x, valves)
    }

    #[inline]
    pub(super) fn stage_with(&self, act: Act, x: &State, valves: Valves) -> Stage {
        let h = self.hemodynamics_with(act.elastance, x, valves);
        let dx = self.volume_rates(&h);
        Stage {
            dx,
            dq: [h.q_ao, h.p_ao(), h.p_sv, h.p_lv * dx[2]],
            act,
        }
    }

    /// dx/dt from the flows: dV_sa = Q_lvao − Q_sys, dV_sv = Q_sys − Q_svlv (0 in the open
    /// loop), dV_lv = Q_svlv − Q_lvao.
    #[inline]
    fn volume_rates(&self, h: &Hemodynamics) -> State {
        let dv_sv = match self.circulation {
            Circulation::Closed => h.q_sys - h.q_mv,
            Circulation::Open => 0.0,
        };
        [h.q_ao - h.q_sys, dv_sv, h.q_mv - h.q_ao]
    }

    /// dx/dt at a linearised point, from the flows it holds (no second evaluation of the
    /// activation).
    pub fn rate_at(&self, lin: &Linearisation) -> State {
        self.volume_rates(&lin.hemo)
    }

    /// The solution point (t, x) with the given valves, ready for differentiation.
    pub fn linearise(&self, t: f64, x: &State, valves: Valves) -> Linearisation {
        self.linearise_with(t, self.act::<true>(t), x, valves)
    }

    pub(super) fn linearise_with(
        &self,
        t: f64,
        act: Act,
        x: &State,
        valves: Valves,
    ) -> Linearisation {
        Linearisation {
            t_rel: t / self.t_peak,
            e: act.e,
            de_dt: act.de_dt,
            elastance: act.elastance,
            x: *x,
            valves,
            hemo: self.hemodynamics_with(act.elastance, x, valves),
        }
    }
}
