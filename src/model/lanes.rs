//! Four directions side by side. [`F64x4`] holds one value of four directions and
//! computes element-wise, so one pass of the variational equations carries four
//! directions at once, and where the processor has AVX2 (detected at run time) the four
//! share one vector register.
//!
//! The lane arithmetic is the scalar arithmetic, operation for operation and in the same
//! order (no fused multiply–adds, no reassociation), so every lane is bit-identical to
//! its direction carried on its own: the processor changes the speed, never the result.
//! [`avx2_dispatch`] gives a method its AVX2 instance.

use std::ops::{Add, Mul, Sub};

/// A value of one direction (`f64`) or of [`WIDTH`] directions ([`F64x4`]).
pub(crate) trait Lane:
    Copy + Add<Output = Self> + Sub<Output = Self> + Mul<Output = Self>
{
    /// The same value in every lane.
    fn splat(v: f64) -> Self;
}

impl Lane for f64 {
    #[inline(always)]
    fn splat(v: f64) -> f64 {
        v
    }
}

/// Directions carried together.
pub(crate) const WIDTH: usize = 4;

/// One value of [`WIDTH`] directions.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct F64x4(pub(crate) [f64; WIDTH]);

impl Lane for F64x4 {
    #[inline(always)]
    fn splat(v: f64) -> Self {
        F64x4([v; WIDTH])
    }
}

macro_rules! elementwise {
    ($trait:ident, $method:ident, $op:tt) => {
        impl $trait for F64x4 {
            type Output = F64x4;
            #[inline(always)]
            fn $method(self, o: F64x4) -> F64x4 {
                let (a, b) = (self.0, o.0);
                F64x4([a[0] $op b[0], a[1] $op b[1], a[2] $op b[2], a[3] $op b[3]])
            }
        }
    };
}
elementwise!(Add, add, +);
elementwise!(Sub, sub, -);
elementwise!(Mul, mul, *);

/// Σ_j w_j·v(j), summed in order from −0.0 as `Iterator::sum` sums `f64`. A plain loop:
/// an iterator's `fold` is not always inlined into the AVX2 instances, and a call out
/// of them (with its register spills) costs more than the sum.
#[inline(always)]
pub(crate) fn weighted_sum<L: Lane>(w: &[f64], v: impl Fn(usize) -> L) -> L {
    let mut acc = L::splat(-0.0);
    let mut j = 0;
    while j < w.len() {
        acc = acc + L::splat(w[j]) * v(j);
        j += 1;
    }
    acc
}

/// Lane l holds `f(&items[l])`, lanes past the end 0. Built in registers: lanes
/// written one by one into memory and read back as a vector would stall the load.
#[inline(always)]
pub(crate) fn gather<T>(items: &[T], f: impl Fn(&T) -> f64) -> F64x4 {
    let get = |l: usize| if l < items.len() { f(&items[l]) } else { 0.0 };
    F64x4([get(0), get(1), get(2), get(3)])
}

/// A method with a second instance compiled for AVX2, chosen at run time:
///
/// ```text
/// avx2_dispatch! { fn name, name_avx2 => name_with(&self, a: A, …) -> R; }
/// ```
///
/// defines `name`, which calls `name_avx2` (`name_with` compiled with AVX2) where the
/// processor has AVX2 and `name_with` itself elsewhere. `name_with` is the body, marked
/// `#[inline(always)]` so that each instance compiles it in its own way; with no fused
/// multiply–adds or reassociation in it, both give the same bits.
macro_rules! avx2_dispatch {
    (
        $(#[$attr:meta])*
        $vis:vis fn $name:ident, $avx2:ident => $body:ident $(::<$generic:literal>)?
        (&self $(, $arg:ident: $ty:ty)* $(,)?)
        $(-> $ret:ty)?;
    ) => {
        $(#[$attr])*
        $vis fn $name(&self $(, $arg: $ty)*) $(-> $ret)? {
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the processor has AVX2, checked just above.
                return unsafe { self.$avx2($($arg),*) };
            }
            self.$body $(::<$generic>)? ($($arg),*)
        }

        #[doc = concat!("[`Self::", stringify!($body), "`] compiled for AVX2.")]
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2")]
        fn $avx2(&self $(, $arg: $ty)*) $(-> $ret)? {
            self.$body $(::<$generic>)? ($($arg),*)
        }
    };
}
pub(crate) use avx2_dispatch;

#[cfg(test)]
mod tests {
    use super::{F64x4, Lane, weighted_sum};

    /// Each lane of a weighted sum is the scalar `Iterator::sum` of the same terms, to
    /// the bit, the empty sum's −0.0 included.
    #[test]
    fn lanes_sum_like_the_scalar_iterator() {
        let w = [0.2, -56.0 / 15.0, 32.0 / 9.0, 1e-300];
        let v = [
            [1.5, -2.0, 3e-17, 0.0],
            [7.0, 1e10, -0.1, -0.0],
            [0.3, 0.7, 1.1, 2.0],
        ];
        for n in 0..=3 {
            let lanes = weighted_sum(&w[..n], |j| F64x4(v[j]));
            for (l, lane) in lanes.0.iter().enumerate() {
                let scalar: f64 = (0..n).map(|j| w[j] * v[j][l]).sum();
                assert_eq!(lane.to_bits(), scalar.to_bits(), "n = {n}, lane {l}");
            }
        }
        assert_eq!(
            F64x4::splat(2.0) * F64x4([1.0, 2.0, 3.0, 4.0]),
            F64x4([2.0, 4.0, 6.0, 8.0])
        );
    }
}
