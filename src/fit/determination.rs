//! One label for how well a visit's data determine a parameter, read by every route,
//! picture and statistic (`docs/likelihood.md`, "How well the data determine a
//! parameter").
//!
//! The box of a parameter is what is assumed before the data; its 95 % interval under
//! the visit's likelihood is what remains after them. The label compares the two, in
//! the coordinates the box is naturally read in ([`box_coordinate`]: logarithmic where
//! the box spans a decade or more, linear otherwise), and takes the estimate's place in
//! the box into account:
//!
//! * `not_determined`: the estimate sits on a bound (the value is the box's edge), or
//!   the parameter is outside the locally identifiable subset, or its interval covers
//!   at least [`NOT_DETERMINED_SHARE`] of the box: the value shown is an assumption;
//! * `determined`: the interval covers at most [`DETERMINED_SHARE`] of the box, its
//!   ends are within a factor [`DETERMINED_RATIO`] of each other, and neither end is a
//!   bound (where the likelihood stays within 1.92 of its optimum up to the box, that
//!   side is the box's assumption, not the data's);
//! * `weakly_determined`: in between, or where the likelihood is far from quadratic over
//!   the interval (its likelihood-ratio and local intervals differ in width by more than
//!   [`QUADRATIC_RATIO`]): a curved valley, whose extent one interval does not capture.
//!
//! A profile likelihood, where one was computed, gives a second interval; the label of
//! a parameter is then the more cautious of the two ([`Determination::min`]).

use super::problem::Bound;
use super::uncertainty::BoundSide;
use serde::{Deserialize, Serialize};

/// How well the data determine a parameter, most cautious first.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Determination {
    /// The value is an assumption: on a bound, locally unidentifiable, or an interval
    /// over half the box or more.
    NotDetermined,
    /// The data narrow the box, but not to a value within a factor two.
    WeaklyDetermined,
    /// The data fix the value to a small part of the box.
    Determined,
}

impl Determination {
    /// The more cautious of two labels.
    pub fn min(self, other: Determination) -> Determination {
        std::cmp::min(self, other)
    }
}

/// An interval covering this share of the box (in [`box_coordinate`]s) or more leaves
/// the parameter not determined.
pub const NOT_DETERMINED_SHARE: f64 = 0.5;

/// An interval covering at most this share of the box may be determined.
pub const DETERMINED_SHARE: f64 = 0.25;

/// …and its ends must lie within this factor of each other.
pub const DETERMINED_RATIO: f64 = 2.0;

/// A determined parameter's likelihood-ratio and local intervals are within this factor
/// in width (the likelihood is close to quadratic over the interval).
pub const QUADRATIC_RATIO: f64 = 1.3;

/// `label` for an interval `ci` whose local, quadratic counterpart is `local`: a
/// `determined` label falls to `weakly_determined` where the two differ in width by
/// more than [`QUADRATIC_RATIO`].
pub fn with_curvature(
    label: Determination,
    ci: [f64; 2],
    local: Option<[f64; 2]>,
) -> Determination {
    let quadratic = local.is_some_and(|l| {
        let ratio = (ci[1] - ci[0]) / (l[1] - l[0]);
        ratio <= QUADRATIC_RATIO && ratio * QUADRATIC_RATIO >= 1.0
    });
    if label == Determination::Determined && !quadratic {
        Determination::WeaklyDetermined
    } else {
        label
    }
}

/// Boxes whose upper bound is at least this multiple of the lower are read on a log
/// scale.
pub const LOG_SCALE_SPAN: f64 = 10.0;

/// Whether the box `b` is read on a log scale.
pub fn log_scale(b: &Bound) -> bool {
    b.lower > 0.0 && b.upper >= LOG_SCALE_SPAN * b.lower
}

/// The coordinate a value of the box `b` is read in: ln v on a log-scale box, v
/// otherwise.
pub fn box_coordinate(b: &Bound, v: f64) -> f64 {
    if log_scale(b) { v.ln() } else { v }
}

/// The share of the box `b` that the interval `ci` covers, in [`box_coordinate`]s.
pub fn box_share(b: &Bound, ci: [f64; 2]) -> f64 {
    let width = |lo: f64, hi: f64| box_coordinate(b, hi) - box_coordinate(b, lo);
    let lo = ci[0].clamp(b.lower, b.upper);
    let hi = ci[1].clamp(b.lower, b.upper);
    (width(lo, hi) / width(b.lower, b.upper)).clamp(0.0, 1.0)
}

/// The label of a parameter of box `b` whose estimate sits on `at_bound` (if any),
/// which is (or not) `locally_identifiable`, with the 95 % interval `ci` (`None`: no
/// interval, the whole box is open) whose ends are bounds where `ends_at_bound` says so.
pub fn determination(
    b: &Bound,
    at_bound: Option<BoundSide>,
    locally_identifiable: bool,
    ci: Option<[f64; 2]>,
    ends_at_bound: [bool; 2],
) -> Determination {
    let Some(ci) = ci.filter(|_| at_bound.is_none() && locally_identifiable) else {
        return Determination::NotDetermined;
    };
    let share = box_share(b, ci);
    let narrow = ci[0] > 0.0 && ci[1] <= DETERMINED_RATIO * ci[0];
    if share >= NOT_DETERMINED_SHARE {
        Determination::NotDetermined
    } else if share <= DETERMINED_SHARE && narrow && ends_at_bound == [false; 2] {
        Determination::Determined
    } else {
        Determination::WeaklyDetermined
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::ParamName;

    fn b(lower: f64, upper: f64) -> Bound {
        Bound {
            name: ParamName::CSv,
            lower,
            upper,
        }
    }

    #[test]
    fn shares_are_read_on_the_scale_of_the_box() {
        // 1.48–90 spans 61×: logarithmic. [9, 27] is a factor 3 of a factor 60.8.
        let wide = b(1.48, 90.0);
        approx::assert_relative_eq!(
            box_share(&wide, [9.0, 27.0]),
            3f64.ln() / (90.0f64 / 1.48).ln(),
            max_relative = 1e-12
        );
        // 0.15–0.442 spans 2.9×: linear.
        let narrow = b(0.15, 0.442);
        approx::assert_relative_eq!(
            box_share(&narrow, [0.25, 0.323]),
            0.073 / 0.292,
            max_relative = 1e-12
        );
        // Clamped to the box.
        assert_eq!(box_share(&narrow, [0.0, 1.0]), 1.0);
    }

    #[test]
    fn the_label_follows_the_documented_rule() {
        let wide = b(1.48, 90.0);
        use Determination::*;
        let open = [false; 2];
        assert_eq!(
            determination(&wide, None, true, Some([10.0, 12.0]), open),
            Determined
        );
        // Narrow, but the likelihood stays flat up to the upper bound.
        assert_eq!(
            determination(&wide, None, true, Some([80.0, 90.0]), [false, true]),
            WeaklyDetermined
        );
        // Within the share but a factor three wide.
        assert_eq!(
            determination(&wide, None, true, Some([9.0, 27.0]), open),
            WeaklyDetermined
        );
        assert_eq!(
            determination(&wide, None, true, Some([2.0, 80.0]), open),
            NotDetermined
        );
        assert_eq!(
            determination(
                &wide,
                Some(BoundSide::Upper),
                true,
                Some([80.0, 90.0]),
                open
            ),
            NotDetermined
        );
        assert_eq!(
            determination(&wide, None, false, Some([10.0, 12.0]), open),
            NotDetermined
        );
        assert_eq!(determination(&wide, None, true, None, open), NotDetermined);
        assert_eq!(
            with_curvature(Determined, [10.0, 12.0], Some([10.1, 11.9])),
            Determined
        );
        assert_eq!(
            with_curvature(Determined, [10.0, 12.0], Some([10.8, 11.2])),
            WeaklyDetermined
        );
        assert_eq!(
            with_curvature(NotDetermined, [10.0, 12.0], Some([10.8, 11.2])),
            NotDetermined
        );
        assert_eq!(Determined.min(WeaklyDetermined), WeaklyDetermined);
        assert_eq!(NotDetermined.min(Determined), NotDetermined);
    }
}
