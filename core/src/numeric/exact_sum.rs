//! Sums of doubles that no order, thread count or split changes: each term is added
//! exactly into a fixed-point accumulator wide enough for every finite double, and
//! only the total is rounded. Two accumulators add exactly too, so the ranks of a
//! split run can each sum their own terms and the totals be joined in any order (one
//! reduction of [`ExactSum::WORDS`] doubles), however the split cuts the lattice.
//!
//! The layout follows Neal's "small superaccumulator" (Fast exact summation using
//! small and large superaccumulators, 2015): 32-bit digits held in 64-bit signed
//! limbs, so that a term adds to three limbs without carrying and carries are
//! propagated only every 2³⁰ terms. The `xsum` crate implements the same accumulator
//! but keeps its digits private, and joining accumulators across ranks needs them.

/// Bits per digit.
const DIGIT: u32 = 32;
/// Limbs: a finite double's bits run from 2⁻¹⁰⁷⁴ to 2¹⁰²⁴ (2,098 bits, 66 digits);
/// two more hold the carries of up to 2⁶⁴ terms of the largest magnitude.
const LIMBS: usize = 68;
/// Terms between carry propagations: each adds less than 2³² to a limb, and a limb
/// may hold 2⁶³.
const BETWEEN_CARRIES: u32 = 1 << 30;

/// An exact sum of doubles, rounded once when read ([`Self::value`]).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ExactSum {
    /// Digit `k` weighs 2^(32k − 1074).
    limbs: [i64; LIMBS],
    /// Terms added since the digits were last brought into `0..2³²`.
    pending: u32,
    /// A NaN term, a +∞ term, a −∞ term.
    special: [bool; 3],
}

impl Default for ExactSum {
    fn default() -> Self {
        Self::new()
    }
}

impl ExactSum {
    /// Doubles that [`Self::to_words`] writes: the digits and the three special flags.
    pub const WORDS: usize = LIMBS + 3;

    /// Zero.
    pub fn new() -> Self {
        Self {
            limbs: [0; LIMBS],
            pending: 0,
            special: [false; 3],
        }
    }

    /// The exact sum of `terms`, rounded once.
    pub fn sum(terms: impl IntoIterator<Item = f64>) -> f64 {
        let mut s = Self::new();
        for t in terms {
            s.add(t);
        }
        s.value()
    }

    /// Adds `x` exactly.
    #[inline]
    pub fn add(&mut self, x: f64) {
        if !x.is_finite() {
            let k = if x.is_nan() {
                0
            } else if x > 0.0 {
                1
            } else {
                2
            };
            self.special[k] = true;
            return;
        }
        let bits = x.to_bits();
        let biased = ((bits >> 52) & 0x7ff) as u32;
        let fraction = bits & ((1 << 52) - 1);
        if biased == 0 && fraction == 0 {
            return;
        }
        // x = m · 2^(at − 1074), m an integer below 2^53.
        let (m, at) = match biased {
            0 => (fraction, 0),
            b => (fraction | 1 << 52, b - 1),
        };
        let k = (at / DIGIT) as usize;
        let v = (m as u128) << (at % DIGIT);
        let digits = [
            (v & 0xffff_ffff) as i64,
            ((v >> 32) & 0xffff_ffff) as i64,
            (v >> 64) as i64,
        ];
        let sign = if bits >> 63 == 1 { -1 } else { 1 };
        for (j, d) in digits.into_iter().enumerate() {
            self.limbs[k + j] += sign * d;
        }
        self.pending += 1;
        if self.pending >= BETWEEN_CARRIES {
            self.carry();
        }
    }

    /// Adds `other` exactly.
    pub fn merge(&mut self, other: &Self) {
        let mut o = other.clone();
        o.carry();
        self.carry();
        for (a, b) in self.limbs.iter_mut().zip(o.limbs) {
            *a += b;
        }
        for (a, b) in self.special.iter_mut().zip(o.special) {
            *a |= b;
        }
        self.carry();
    }

    /// Brings every digit but the top one into `0..2³²`, the top one keeping the sign:
    /// a canonical form, the same for every order the terms came in.
    fn carry(&mut self) {
        carry(&mut self.limbs);
        self.pending = 0;
    }

    /// The sum rounded to the nearest double (ties to even); NaN where a term was NaN
    /// or both infinities came, ±∞ where one did or the sum overflows. Results below
    /// 2⁻¹⁰²² (subnormal) may round twice; they are still the same bits for every
    /// order.
    pub fn value(&self) -> f64 {
        match self.special {
            [true, _, _] | [_, true, true] => return f64::NAN,
            [_, true, false] => return f64::INFINITY,
            [_, false, true] => return f64::NEG_INFINITY,
            _ => {}
        }
        let mut l = self.limbs;
        carry(&mut l);
        let negative = l[LIMBS - 1] < 0;
        if negative {
            for x in l.iter_mut() {
                *x = -*x;
            }
            carry(&mut l);
        }
        let Some(top) = (0..LIMBS).rev().find(|&k| l[k] != 0) else {
            return 0.0;
        };
        // The top three digits hold at least 65 significant bits; what lies below
        // only decides a tie, so one sticky bit stands for it (u128 → f64 rounds to
        // nearest, ties to even).
        let low = top.saturating_sub(2);
        let mut head: u128 = 0;
        for &d in l[low..=top].iter().rev() {
            head = (head << DIGIT) | d as u128;
        }
        if l[..low].iter().any(|&d| d != 0) {
            head |= 1;
        }
        let magnitude = scale(head as f64, (DIGIT as usize * low) as i32 - 1074);
        if negative {
            -magnitude
        } else {
            magnitude
        }
    }

    /// Appends the canonical digits and flags as [`Self::WORDS`] doubles, each an
    /// integer below 2³² in magnitude: the doubles of several ranks then add exactly in
    /// any order (a sum over the ranks), and [`Self::from_words`] reads the total.
    pub fn to_words(&self, out: &mut Vec<f64>) {
        let mut l = self.limbs;
        carry(&mut l);
        out.extend(l.iter().map(|&d| d as f64));
        out.extend(self.special.iter().map(|&s| s as u8 as f64));
    }

    /// The accumulator that [`Self::to_words`] wrote, or the sum of several ranks'
    /// (`words` added element by element).
    pub fn from_words(words: &[f64]) -> Self {
        let mut s = Self::new();
        for (l, &w) in s.limbs.iter_mut().zip(&words[..LIMBS]) {
            *l = w as i64;
        }
        for (f, &w) in s.special.iter_mut().zip(&words[LIMBS..LIMBS + 3]) {
            *f = w != 0.0;
        }
        s.carry();
        s
    }
}

fn carry(l: &mut [i64; LIMBS]) {
    for k in 0..LIMBS - 1 {
        let c = l[k] >> DIGIT;
        l[k] -= c << DIGIT;
        l[k + 1] += c;
    }
}

/// `x · 2ⁿ`, exact while the result is a normal double.
fn scale(mut x: f64, mut n: i32) -> f64 {
    let pow2 = |e: i32| f64::from_bits(((e + 1023) as u64) << 52);
    while n > 1000 {
        x *= pow2(1000);
        n -= 1000;
    }
    while n < -1000 {
        x *= pow2(-1000);
        n += 1000;
    }
    x * pow2(n)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A deterministic stream of doubles (xorshift).
    fn stream(seed: u64) -> impl FnMut() -> u64 {
        let mut x = seed;
        move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        }
    }

    #[test]
    fn cancellation_that_a_plain_sum_loses_is_exact() {
        assert_eq!(ExactSum::sum([1e16, 1.0, -1e16]), 1.0);
        assert_eq!(ExactSum::sum([1e300, 1e-300, -1e300]), 1e-300);
        assert_eq!(ExactSum::sum([f64::MAX, -f64::MAX, 5e-324]), 5e-324);
        assert_eq!(ExactSum::sum([0.5, -0.25, -0.25]), 0.0);
        assert_eq!(ExactSum::sum([-3.5, 1.25]), -2.25);
        assert_eq!(ExactSum::sum([]), 0.0);
        assert!(ExactSum::sum([1.0, f64::NAN]).is_nan());
        assert!(ExactSum::sum([f64::INFINITY, f64::NEG_INFINITY]).is_nan());
        assert_eq!(ExactSum::sum([f64::MAX, f64::MAX]), f64::INFINITY);
        assert_eq!(ExactSum::sum([-1.0, f64::NEG_INFINITY]), f64::NEG_INFINITY);
    }

    /// Terms on a grid of 2⁻⁶⁰ below 2⁴⁰ sum exactly in i128; the accumulator must
    /// give that sum rounded once (i128 → f64 rounds to nearest, ties to even).
    #[test]
    fn rounds_the_exact_sum_once() {
        let mut next = stream(0x9e37_79b9_7f4a_7c15);
        for trial in 0..200 {
            let n = 1 + trial * 7;
            let mut exact: i128 = 0;
            let mut acc = ExactSum::new();
            for _ in 0..n {
                let r = next();
                let shift = (r % 100) as u32;
                let m = ((next() >> 11) >> (shift % 53)) as i128;
                let ticks = (m << (shift / 2)) * if r & 1 == 0 { 1 } else { -1 };
                exact += ticks;
                acc.add(ticks as f64 * (2f64).powi(-60));
            }
            assert_eq!(
                acc.value(),
                exact as f64 * (2f64).powi(-60),
                "trial {trial}"
            );
        }
    }

    #[test]
    fn order_and_split_do_not_change_the_bits() {
        let mut next = stream(12345);
        let terms: Vec<f64> = (0..5000)
            .map(|_| {
                let r = next();
                let e = (r % 80) as i32 - 40;
                (next() as f64 / u64::MAX as f64 - 0.5) * (2f64).powi(e)
            })
            .collect();
        let whole = ExactSum::sum(terms.iter().copied());
        let reversed = ExactSum::sum(terms.iter().rev().copied());
        assert_eq!(whole.to_bits(), reversed.to_bits());
        for parts in [2, 3, 7] {
            // Parts summed alone, then joined through their words as ranks would be.
            let mut words = vec![0.0; ExactSum::WORDS];
            for p in 0..parts {
                let mut s = ExactSum::new();
                for t in terms.iter().skip(p).step_by(parts) {
                    s.add(*t);
                }
                let mut w = Vec::new();
                s.to_words(&mut w);
                for (a, b) in words.iter_mut().zip(w) {
                    *a += b;
                }
            }
            assert_eq!(
                ExactSum::from_words(&words).value().to_bits(),
                whole.to_bits()
            );
            let mut merged = ExactSum::new();
            for chunk in terms.chunks(terms.len() / parts + 1) {
                let mut s = ExactSum::new();
                chunk.iter().for_each(|&t| s.add(t));
                merged.merge(&s);
            }
            assert_eq!(merged.value().to_bits(), whole.to_bits());
        }
    }
}
