//! The prior of a visit's free parameters and the unconstrained coordinates the sampler
//! moves in (`docs/posterior.md`, "Prior and coordinates").
//!
//! Each free parameter θ has its box [a, b] (paper 2's bounds, thesis chapter 7,
//! section 2.3). The sampler moves in z ∈ ℝ, mapped into the box through the logistic
//! s = 1/(1 + e^(−z)):
//!
//! * on a box read linearly (upper < 10·lower): θ = a + (b − a)·s;
//! * on a box read logarithmically (a decade or more, [`log_scale`]):
//!   ln θ = ln a + (ln b − ln a)·s.
//!
//! The default prior is uniform in the box's own coordinate (θ, or ln θ), so its density
//! in z is s(1 − s), whatever the scale. A stated normal prior N(μ, τ²) on θ is
//! truncated to the box; its density in z is N(θ; μ, τ²)·|dθ/dz|.

use crate::fit::determination::log_scale;
use crate::fit::problem::Bound;
use serde::{Deserialize, Serialize};

/// The prior of one free parameter, before truncation to its box.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind", deny_unknown_fields)]
pub enum Prior {
    /// Uniform in the box's coordinate: θ on a linear box, ln θ on a log-scale box.
    /// (A struct variant, so that an unknown field next to its tag is refused.)
    Uniform {},
    /// Normal in θ, in the parameter's units, truncated to the box.
    Normal {
        /// Mean, in the parameter's unit.
        mean: f64,
        /// Standard deviation, > 0.
        sd: f64,
    },
}

impl Default for Prior {
    fn default() -> Self {
        Prior::Uniform {}
    }
}

/// One free parameter's map from the sampler's z to θ, with its prior.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Coordinate {
    /// The box.
    pub bound: Bound,
    /// Whether the box is read on a log scale.
    pub log: bool,
    /// The prior.
    pub prior: Prior,
}

/// ln(1 + e^x) without overflow.
fn softplus(x: f64) -> f64 {
    if x > 0.0 {
        x + (-x).exp().ln_1p()
    } else {
        x.exp().ln_1p()
    }
}

/// What one coordinate contributes at z: θ, dθ/dz, and the log prior density in z with
/// its derivative, ln p(z) and d ln p(z)/dz, given d ln p(θ)/dθ of the prior in θ.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AtZ {
    /// The parameter's value.
    pub theta: f64,
    /// dθ/dz.
    pub dtheta_dz: f64,
    /// ln p(z) up to a constant: the prior in θ times |dθ/dz|.
    pub log_prior: f64,
    /// d ln p(z)/dz.
    pub dlog_prior: f64,
}

impl Coordinate {
    /// The coordinate of `bound` with `prior`.
    pub fn new(bound: Bound, prior: Prior) -> Coordinate {
        Coordinate {
            bound,
            log: log_scale(&bound),
            prior,
        }
    }

    /// The box's span in its own coordinate: b − a, or ln b − ln a.
    fn span(&self) -> f64 {
        if self.log {
            (self.bound.upper / self.bound.lower).ln()
        } else {
            self.bound.upper - self.bound.lower
        }
    }

    /// θ at z and the prior's log density in z with its derivative.
    pub fn at(&self, z: f64) -> AtZ {
        let s = 1.0 / (1.0 + (-z).exp());
        let ds = s * (1.0 - s);
        // ln s(1 − s) = −softplus(−z) − softplus(z); its derivative 1 − 2s.
        let log_ds = -softplus(-z) - softplus(z);
        let span = self.span();
        let (theta, dtheta_dz) = if self.log {
            let theta = (self.bound.lower.ln() + span * s).exp();
            (theta, theta * span * ds)
        } else {
            (self.bound.lower + span * s, span * ds)
        };
        let theta = theta.clamp(self.bound.lower, self.bound.upper);
        let (log_prior, dlog_prior) = match self.prior {
            Prior::Uniform {} => (log_ds, 1.0 - 2.0 * s),
            Prior::Normal { mean, sd } => {
                let u = (theta - mean) / sd;
                let dlog_theta = -u / sd * dtheta_dz;
                // |dθ/dz| = span·s(1 − s), times θ on a log scale.
                let (log_jac, dlog_jac) = if self.log {
                    (theta.ln() + log_ds, span * ds + 1.0 - 2.0 * s)
                } else {
                    (log_ds, 1.0 - 2.0 * s)
                };
                (-0.5 * u * u + log_jac, dlog_theta + dlog_jac)
            }
        };
        AtZ {
            theta,
            dtheta_dz,
            log_prior,
            dlog_prior,
        }
    }

    /// z for a θ inside the box (clamped a little inside it).
    pub fn z_of(&self, theta: f64) -> f64 {
        let (a, b) = (self.bound.lower, self.bound.upper);
        let s = if self.log {
            (theta / a).ln() / self.span()
        } else {
            (theta - a) / (b - a)
        };
        let s = s.clamp(1e-9, 1.0 - 1e-9);
        (s / (1.0 - s)).ln()
    }

    /// The prior's variance in the box's coordinate (θ, or ln θ on a log scale), by
    /// 4 000-point midpoint quadrature over the box (exact to 1e-7 for the uniform).
    pub fn prior_variance(&self) -> f64 {
        let (a, b) = (self.bound.lower, self.bound.upper);
        let n = 4000;
        let (mut w, mut m1, mut m2) = (0.0, 0.0, 0.0);
        for i in 0..n {
            let s = (i as f64 + 0.5) / n as f64;
            // c: the box coordinate; θ from it.
            let (c, theta) = if self.log {
                let c = a.ln() + self.span() * s;
                (c, c.exp())
            } else {
                let c = a + (b - a) * s;
                (c, c)
            };
            let density = match self.prior {
                Prior::Uniform {} => 1.0,
                // A density in θ read in c = ln θ carries dθ/dc = θ.
                Prior::Normal { mean, sd } => {
                    let u = (theta - mean) / sd;
                    (-0.5 * u * u).exp() * if self.log { theta } else { 1.0 }
                }
            };
            w += density;
            m1 += density * c;
            m2 += density * c * c;
        }
        let mean = m1 / w;
        (m2 / w - mean * mean).max(0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::ParamName;

    fn coordinate(lower: f64, upper: f64, prior: Prior) -> Coordinate {
        Coordinate::new(
            Bound {
                name: ParamName::CSv,
                lower,
                upper,
            },
            prior,
        )
    }

    #[test]
    fn derivatives_match_central_differences() {
        let normal = Prior::Normal {
            mean: 12.0,
            sd: 5.0,
        };
        for c in [
            coordinate(0.5, 2.0, Prior::Uniform {}),
            coordinate(1.48, 90.0, Prior::Uniform {}),
            coordinate(0.5, 2.0, Prior::Normal { mean: 1.1, sd: 0.3 }),
            coordinate(1.48, 90.0, normal),
        ] {
            for z in [-6.0, -1.3, 0.0, 0.7, 4.0] {
                let h = 1e-6;
                let (p, m, at) = (c.at(z + h), c.at(z - h), c.at(z));
                let dtheta = (p.theta - m.theta) / (2.0 * h);
                let dlog = (p.log_prior - m.log_prior) / (2.0 * h);
                approx::assert_relative_eq!(at.dtheta_dz, dtheta, max_relative = 1e-6);
                approx::assert_relative_eq!(
                    at.dlog_prior,
                    dlog,
                    max_relative = 1e-5,
                    epsilon = 1e-8
                );
                approx::assert_relative_eq!(
                    c.z_of(at.theta),
                    z,
                    max_relative = 1e-7,
                    epsilon = 1e-7
                );
            }
        }
    }

    #[test]
    fn the_uniform_prior_is_uniform_in_the_box_coordinate() {
        // p(z) = s(1 − s) is the logistic density: its draws, mapped, fill the box evenly.
        let c = coordinate(1.48, 90.0, Prior::Uniform {});
        let span = (90.0f64 / 1.48).ln();
        approx::assert_relative_eq!(c.prior_variance(), span * span / 12.0, max_relative = 1e-6);
        let lin = coordinate(0.15, 0.442, Prior::Uniform {});
        approx::assert_relative_eq!(
            lin.prior_variance(),
            0.292f64.powi(2) / 12.0,
            max_relative = 1e-6
        );
        // The z density integrates to one: ∫ s(1 − s) dz = 1.
        let total: f64 = (0..40000)
            .map(|i| c.at(-40.0 + (i as f64 + 0.5) * 0.002).log_prior.exp() * 0.002)
            .sum();
        approx::assert_relative_eq!(total, 1.0, max_relative = 1e-6);
    }

    #[test]
    fn a_prior_refuses_unknown_fields() {
        let parse = |text: &str| serde_json::from_str::<Prior>(text);
        assert_eq!(parse(r#"{"kind": "uniform"}"#).unwrap(), Prior::Uniform {});
        assert!(parse(r#"{"kind": "uniform", "x": 1}"#).is_err());
        assert!(parse(r#"{"kind": "normal", "mean": 1, "sd": 2, "x": 1}"#).is_err());
        assert_eq!(
            serde_json::to_string(&Prior::Uniform {}).unwrap(),
            r#"{"kind":"uniform"}"#
        );
    }

    #[test]
    fn a_narrow_normal_prior_has_its_own_variance() {
        let c = coordinate(
            0.5,
            2.0,
            Prior::Normal {
                mean: 1.0,
                sd: 0.05,
            },
        );
        approx::assert_relative_eq!(c.prior_variance(), 0.0025, max_relative = 1e-4);
    }
}
