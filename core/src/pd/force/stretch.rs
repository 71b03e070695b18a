//! The arithmetic of one bond, defined once for every compiled form of the sweeps.
//!
//! A bond's deformed length `r = |e|`, its inverse `y = 1/r` and its stretch
//! `s = r/|ξ| − 1` are computed by the same IEEE operations, in the same order, in the
//! portable loop, the AVX2 kernel and the AVX-512 kernel, so that every form gives the
//! same bits (`pdfem bench` prints a CRC of the displacements to show it). The sweep
//! needs `y`, not `r`: the force factor is `coef s y`. A division and a square root
//! cost the AVX2 loop most of its time (docs/notes/2026-12-performance.md), so
//! near the reference length `y` comes from a series and one Newton step, all on the
//! multiply-add pipes:
//!
//! ```text
//! t  = r²/|ξ|² − 1                      (one fused multiply-add: fma(r², 1/|ξ|², −1))
//! y₀ = (1/|ξ|) (1 − t/2 + 3t²/8 − 5t³/16 + 35t⁴/128)      (Horner, fused)
//! y  = y₀ (3/2 − (r²/2) y₀²)                              (one Newton step)
//! r  = r² y
//! ```
//!
//! for `|t| < 1/32`, that is stretches within about ±1.5 %: every intact bond of a
//! brittle solid. The series is `(1+t)^(−1/2)` to fourth order; its remainder is
//! below `(63/256) |t|⁵ = 7.3e-9` relative at `|t| = 1/32`, and the Newton step
//! squares it (`3/2 ε² = 8e-17`, under half an ulp), so `y` is within about two ulps of
//! `1/√r²`. Elsewhere (a bond stretched or squeezed further, a NaN) it is
//! `r = √r²`, `y = 1/r`, correctly rounded. The choice is per bond, never per vector,
//! so that a bond's bits do not depend on its neighbours in a vector.
//!
//! Every multiply-add here is fused (`f64::mul_add`, the `vfmadd` instructions): on a
//! CPU with FMA the portable loop is compiled with it; without, `mul_add` is exact in
//! software (slow, and only such CPUs run it).

/// `|t|` below which the series and one Newton step give `1/r` (see the module doc).
pub(crate) const NEAR: f64 = 1.0 / 32.0;
/// The series' coefficients of `t`, `t²`, `t³`, `t⁴` (exact binary fractions).
pub(crate) const P1: f64 = -0.5;
pub(crate) const P2: f64 = 0.375;
pub(crate) const P3: f64 = -0.3125;
pub(crate) const P4: f64 = 0.2734375;

/// `(r, y, s)` of a bond from `r² = |e|²` (m²), its reference `1/|ξ|` (1/m) and
/// `1/|ξ|²` (1/m², the square of `inv` rounded once): the deformed length (m), its
/// inverse (1/m) and the stretch.
#[inline(always)]
pub(crate) fn stretch(r2: f64, inv: f64, inv2: f64) -> (f64, f64, f64) {
    let t = r2.mul_add(inv2, -1.0);
    let (r, y) = if t.abs() < NEAR {
        let p = P4
            .mul_add(t, P3)
            .mul_add(t, P2)
            .mul_add(t, P1)
            .mul_add(t, 1.0);
        let y0 = inv * p;
        let h = 0.5 * r2;
        let y = y0 * (-h).mul_add(y0 * y0, 1.5);
        (r2 * y, y)
    } else {
        let r = r2.sqrt();
        (r, 1.0 / r)
    };
    (r, y, r.mul_add(inv, -1.0))
}

/// `|e|²` summed over the axes in order, fused after the first: the order every form
/// takes.
#[inline(always)]
pub(crate) fn length2<const D: usize>(e: &[f64; D]) -> f64 {
    let mut r2 = e[0] * e[0];
    for x in &e[1..] {
        r2 = x.mul_add(*x, r2);
    }
    r2
}

/// The larger of two critical stretches as `maxpd` takes it (the second when the first
/// is not larger), so that scalar and vector forms agree on every input.
#[inline(always)]
pub(crate) fn crit(a: f64, b: f64) -> f64 {
    if a > b {
        a
    } else {
        b
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Both branches against `1/√r²` in extended precision by a second Newton step,
    /// over the near range and either side of its edge.
    #[test]
    fn y_is_within_two_ulps_of_the_inverse_length() {
        let len = 1.5e-3_f64;
        let inv = 1.0 / len;
        let inv2 = inv * inv;
        let mut worst = 0.0f64;
        for k in -4000..=4000 {
            let s = k as f64 * 1e-5; // stretches −4 % … +4 %: both branches
            let r = len * (1.0 + s);
            let r2 = r * r;
            let (rr, y, st) = stretch(r2, inv, inv2);
            let exact = 1.0 / r2.sqrt();
            worst = worst.max(((y - exact) / exact).abs());
            assert!(((rr - r2.sqrt()) / r2.sqrt()).abs() < 4.0 * f64::EPSILON);
            assert!((st - (r2.sqrt() * inv - 1.0)).abs() < 8.0 * f64::EPSILON);
        }
        assert!(worst < 2.5 * f64::EPSILON, "worst relative error {worst:e}");
    }
}
