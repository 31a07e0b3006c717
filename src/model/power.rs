//! x^p for a fixed rational exponent p = a/b, to a few ulps, from two small tables and
//! a short series instead of `ln` and `exp`.
//!
//! With x = m·2^e (1 ≤ m < 2), x^p = 2^(p·e) · m^p. The first factor is read from a
//! table over the exponent e (built once as 2^(s/b)·2^w with p·e = w + s/b, 0 ≤ s < b,
//! which is exact but for the rounding of 2^(s/b)). For the second, [1, 2) is cut into
//! [`PIECES`] pieces of centre c; on each, m^p = c^p·(1 + u)^p with u = (m − c)/c and
//! |u| ≤ 1/(2·PIECES), and (1 + u)^p is its binomial series Σ C(p, k)·u^k cut after
//! [`DEGREE`]: the first term left out is below |C(p, 6)|·(1/512)^6 < 1e-17 for the
//! exponents used here (|p| < 2), so the result is within a few roundings of x^p
//! everywhere. Where the pieces meet the two sides differ by those roundings only, so
//! x^p stays as smooth as `exp(p·ln x)` is in floating point (a coarse bit-pattern power
//! is not: its kinks at powers of two show in the step sizes, see
//! [`super::cycle`]'s step-size factor). Outside the normal positive range, or where
//! x^p would leave it, `powf` answers.

/// Pieces of the mantissa range [1, 2); a power of two (the index is the top mantissa
/// bits).
const PIECES: usize = 256;
/// log2 of [`PIECES`].
const PIECE_BITS: u32 = 8;
/// Degree of the binomial series on a piece.
const DEGREE: usize = 5;
/// Biased exponents of the normal numbers: 1 ..= 2046.
const EXPONENTS: usize = 2048;

/// x ↦ x^(a/b) for one fixed exponent (see the module documentation).
pub struct FixedPower {
    /// The exponent p = a/b.
    p: f64,
    /// 2^(p·e) by biased exponent e + 1023; 0 where it is not a normal number.
    scale: Box<[f64; EXPONENTS]>,
    /// Per piece, 1/c and c^p.
    pieces: Box<[[f64; 2]; PIECES]>,
    /// C(p, k), k = 0 … DEGREE.
    series: [f64; DEGREE + 1],
}

impl std::fmt::Debug for FixedPower {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "FixedPower(x^{})", self.p)
    }
}

impl FixedPower {
    /// The power x^(a/b); `b` > 0.
    pub fn new(a: i32, b: i32) -> Self {
        assert!(b > 0, "the denominator must be positive");
        let p = f64::from(a) / f64::from(b);
        let mut scale = Box::new([0.0; EXPONENTS]);
        for (biased, s) in scale.iter_mut().enumerate().take(EXPONENTS - 1).skip(1) {
            let e = biased as i32 - 1023;
            // p·e = a·q + a·r/b = whole + s/b with 0 ≤ s < b: the table's one rounding
            // is of 2^(s/b), whose argument is below 1.
            let (q, r) = (e.div_euclid(b), e.rem_euclid(b));
            let whole = a * q + (a * r).div_euclid(b);
            let fraction = (f64::from((a * r).rem_euclid(b)) / f64::from(b)).exp2();
            if (-1022..=1022).contains(&whole) {
                let value = fraction * f64::from_bits(((whole + 1023) as u64) << 52);
                *s = if value.is_normal() { value } else { 0.0 };
            }
        }
        let mut pieces = Box::new([[0.0; 2]; PIECES]);
        for (i, piece) in pieces.iter_mut().enumerate() {
            let c = 1.0 + (i as f64 + 0.5) / PIECES as f64;
            *piece = [1.0 / c, c.powf(p)];
        }
        let mut series = [1.0; DEGREE + 1];
        for k in 1..=DEGREE {
            series[k] = series[k - 1] * (p - (k - 1) as f64) / k as f64;
        }
        FixedPower {
            p,
            scale,
            pieces,
            series,
        }
    }

    /// x^p.
    #[inline]
    pub fn pow(&self, x: f64) -> f64 {
        let bits = x.to_bits();
        // Sign bit set (negative x) gives an index past the table.
        let biased = (bits >> 52) as usize;
        let scale = match self.scale.get(biased) {
            Some(&s) if s != 0.0 => s,
            _ => return x.powf(self.p),
        };
        let mantissa = bits & ((1 << 52) - 1);
        let m = f64::from_bits(mantissa | (1023 << 52));
        let piece = (mantissa >> (52 - PIECE_BITS)) as usize;
        let [inv_c, c_p] = self.pieces[piece];
        // m/c − 1 rounds to within an ulp of 1 in u, which moves (1 + u)^p by |p| ulp.
        let u = m * inv_c - 1.0;
        let s = &self.series;
        let series = s[0] + u * (s[1] + u * (s[2] + u * (s[3] + u * (s[4] + u * s[5]))));
        scale * (c_p * series)
    }
}

#[cfg(test)]
mod tests {
    use super::FixedPower;

    /// Relative distance of `got` from `want` in units of `want`'s ulp.
    fn ulps(got: f64, want: f64) -> f64 {
        ((got - want) / want).abs() / f64::EPSILON
    }

    /// Within 4 ulp of `powf` (itself within 1) over 40 orders of magnitude and at
    /// every piece boundary, for the exponents the model uses and two more. `powf` is
    /// handed p rounded to a double, which moves its x^p by up to |ln x|·|p|/2 ulp from
    /// the rational power: that much more is allowed (at x = 1e±20, 15 ulp for p = 1.32).
    #[test]
    fn the_power_is_within_a_few_ulps_of_powf() {
        for (a, b) in [(-1, 5), (33, 25), (1, 3), (-7, 4)] {
            let power = FixedPower::new(a, b);
            let p = f64::from(a) / f64::from(b);
            let check = |x: f64| {
                let allowed = 4.0 + x.ln().abs() * p.abs() / 2.0;
                let (got, want) = (power.pow(x), x.powf(p));
                assert!(
                    ulps(got, want) <= allowed,
                    "{x:e}^({a}/{b}): {got:e} vs {want:e}, {} ulp",
                    ulps(got, want)
                );
            };
            let mut x = 1e-20;
            while x < 1e20 {
                check(x);
                x *= 1.000_37;
            }
            for e in -30..30 {
                for i in 0..=256 {
                    let edge = 2f64.powi(e) * (1.0 + i as f64 / 256.0);
                    for x in [edge, edge.next_up(), edge.next_down()] {
                        check(x);
                    }
                }
            }
        }
    }

    /// Zero, subnormal, negative, infinite and NaN arguments, and results out of the
    /// normal range, are `powf`'s.
    #[test]
    fn arguments_outside_the_normal_range_are_left_to_powf() {
        let power = FixedPower::new(33, 25);
        for x in [
            0.0,
            -0.0,
            1e-310,
            -2.0,
            f64::INFINITY,
            f64::NEG_INFINITY,
            1e-300,
            1e300,
            f64::MIN_POSITIVE,
            f64::MAX,
        ] {
            let (got, want) = (power.pow(x), x.powf(1.32));
            assert!(
                got.to_bits() == want.to_bits() || (got.is_nan() && want.is_nan()),
                "{x}: {got} vs {want}"
            );
        }
        assert!(power.pow(f64::NAN).is_nan());
    }
}
