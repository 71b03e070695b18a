//! The single-precision bond loop of explicit dynamics (`model.precision = "f32"`):
//! its arithmetic, defined once for the portable and the AVX2 forms, and the portable
//! kernel.
//!
//! A bond's displacement difference `Δu = u_j − u_i` is taken in f64 from the f64
//! state and rounded to f32; the bond's stretch and force are computed in f32 and
//! summed into f32 force planes, which the sweep hands to the caller as f64; time is
//! integrated in f64. On a vector unit a bond then costs about half: eight lanes a
//! 256-bit register, and half the bytes of force traffic.
//!
//! **Why the stretch keeps f32's relative precision.** The f64 loop forms `e = ξ + Δu`
//! and `s = |e|/|ξ| − 1`: in f32 the rounding of `|e|` alone (2⁻²⁴ of the bond length)
//! would be an absolute stretch error of 6e-8, 6e-5 of a glass's critical stretch. So
//! the f32 loop never forms `|e|/|ξ|` near 1. It takes
//!
//! ```text
//! q = (|e|² − |ξ|²)/|ξ|² = ((2ξ + Δu)·Δu) / |ξ|²          (exact in real numbers)
//! v = (1 + q)^(−1/2) − 1 = q p(q),  p = (−1/2 + 3/8 q) + q² ((−5/16 + 35/128 q) − 63/256 q²)
//! s = √(1 + q) − 1 = (1 + q)(1 + v) − 1 = q + v + q v
//! y = 1/|e| = (1/|ξ|)(1 + v)
//! ```
//!
//! for `|q| < 1/32` (stretches within about ±1.5 %, every intact bond of a brittle
//! solid). Every term is a product or a sum of like-signed or half-cancelling terms
//! (`v ≈ −q/2`), so `s` has a relative error of a few ulps of f32 (about 2e-7), not an
//! absolute one; the series' remainder, `(231/1024) q⁶`, is below a quarter ulp of `v`
//! at `|q| = 1/32`. Elsewhere (a bond stretched or squeezed further) `r = √|e|²`,
//! `y = 1/r`, `s = r/|ξ| − 1`, correctly rounded: absolute precision is enough there.
//!
//! **Why `Δu` comes from f64.** Rounding the displacements themselves to f32 would put
//! `2⁻²⁴ |u|` on each end: for a body whose points move by `|u|` the stretch of a bond
//! of length `|ξ|` would be off by up to `2⁻²³ |u|/|ξ|`, which grows with the body, and
//! which on the quickstart moved the grip's reaction history by 1.9e-5 of its peak.
//! The difference taken in f64 and rounded once is relative to `Δu`: 4.9e-6 there.
//!
//! **The sums.** A point's force is the sum of its bonds' in f32, in the f64 loop's
//! order. Its rounding error, a few ulps of the largest partial sum, is of the order
//! of the bond forces' own errors summed, so f64 sums would not make the result more
//! accurate by more than a small factor, and they would cost half the speed-up (the
//! force traffic is most of a bond's loads and stores). Breaking compares the f32
//! stretch with the critical stretch rounded to f32: a bond within about 1e-7 relative
//! of its critical stretch may break a step earlier or later than in f64.
//!
//! The portable kernel and the AVX2 one take these operations in this order, fused
//! where written `fma`, so they give the same bits (a CPU with AVX-512 runs the AVX2
//! form).

use super::{Lane, BEHIND, SCATTER, SCATTER_ROW};

/// The arithmetic a bond loop takes: the f64 loop of force/stretch.rs, or this module's.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Precision {
    /// Every bond in f64 (the default, and the only choice outside explicit dynamics).
    #[default]
    #[serde(rename = "f64")]
    F64,
    /// Bond stretch and force in f32, their sums and the time integration in f64.
    #[serde(rename = "f32")]
    F32,
}

impl Precision {
    /// The name a case file and `pdfem bench` use.
    pub fn name(self) -> &'static str {
        match self {
            Precision::F64 => "f64",
            Precision::F32 => "f32",
        }
    }
}

/// `|q|` below which the series gives `v` (see the module doc).
pub(crate) const NEAR: f32 = 1.0 / 32.0;
/// The series' coefficients: `v = q (Q1 + q (Q2 + q (Q3 + q (Q4 + q Q5))))`.
pub(crate) const Q1: f32 = -0.5;
pub(crate) const Q2: f32 = 0.375;
pub(crate) const Q3: f32 = -0.3125;
pub(crate) const Q4: f32 = 0.2734375;
pub(crate) const Q5: f32 = -0.24609375;

/// An offset's constants and the block's f32 planes for the single-precision loop.
pub(crate) struct Lane32<const D: usize> {
    /// The offset's reference vector ξ (m), rounded to f32.
    pub xi: [f32; D],
    /// The offset's force per unit stretch (N), rounded to f32.
    pub coef: f32,
    /// `1/|ξ|` (1/m), rounded to f32.
    pub inv: f32,
    /// `inv²` in f32.
    pub inv2: f32,
    /// The critical stretches at the block's earlier ends.
    pub s: *const f32,
    /// The force planes at the block's earlier ends (N).
    pub f: [*mut f32; D],
    /// As [`Lane::later`], in f32.
    pub later: Option<([*mut f32; D], *mut f32)>,
}

/// `(e, y, s)` of a bond from its displacement difference `du` (m): the deformed bond
/// vector (m), its inverse length (1/m) and its stretch, as the module doc states.
#[inline(always)]
pub(crate) fn geometry<const D: usize>(
    xi: &[f32; D],
    du: &[f32; D],
    inv: f32,
    inv2: f32,
) -> ([f32; D], f32, f32) {
    let e: [f32; D] = std::array::from_fn(|d| xi[d] + du[d]);
    // `2ξ` is exact in f32: `2ξ + Δu` is rounded once, and does not wait for `e`.
    let mut a = (2.0 * xi[0] + du[0]) * du[0];
    for d in 1..D {
        a = (2.0 * xi[d] + du[d]).mul_add(du[d], a);
    }
    let q = a * inv2;
    if q.abs() < NEAR {
        // Estrin's scheme: one multiply-add fewer on the dependent chain than Horner's.
        let q2 = q * q;
        let lo = Q2.mul_add(q, Q1);
        let hi = Q5.mul_add(q2, Q4.mul_add(q, Q3));
        let p = hi.mul_add(q2, lo);
        let v = q * p;
        let s = q.mul_add(v, q + v);
        (e, inv.mul_add(v, inv), s)
    } else {
        let mut r2 = e[0] * e[0];
        for x in &e[1..] {
            r2 = x.mul_add(*x, r2);
        }
        let r = r2.sqrt();
        (e, 1.0 / r, r.mul_add(inv, -1.0))
    }
}

/// The larger critical stretch as `maxps` takes it (the second unless the first is
/// larger).
#[inline(always)]
pub(crate) fn crit32(a: f32, b: f32) -> f32 {
    if a > b {
        a
    } else {
        b
    }
}

/// The portable single-precision kernel: [`bond`] for every entry.
///
/// # Safety
/// As [`super::Kernel::run`], with `lane.single` set.
pub(super) unsafe fn run<const D: usize, const MODE: u8, const SCALED: bool>(
    l: &Lane<D>,
    words: &mut [u64],
) -> u64 {
    let n = words.len();
    let wp = words.as_mut_ptr();
    let mut broken = 0;
    for i in 0..n {
        // SAFETY: `i < n`; the caller's for the rest.
        broken += unsafe { bond::<D, MODE, SCALED>(l, wp, i) };
    }
    if let (SCATTER_ROW, Some(s32)) = (MODE, l.single.as_ref()) {
        // SAFETY: the caller's.
        unsafe { apply_later(l, s32, 0, n) };
    }
    broken
}

/// The later ends of entries `[a, b)` of an offset shorter than a vector, as
/// [`super::scalar::apply_later`] in f32.
///
/// # Safety
/// As [`super::Kernel::run`]; `s32.later` holds entries `[a, b)`.
#[inline(always)]
pub(super) unsafe fn apply_later<const D: usize>(l: &Lane<D>, s32: &Lane32<D>, a: usize, b: usize) {
    let Some((eb, cb)) = s32.later else {
        return;
    };
    for i in a..b {
        let j = i as isize + l.delta;
        // SAFETY: the caller's ranges.
        unsafe {
            let c = *cb.add(i);
            if c != 0.0 && *l.pd.offset(j) != 0 {
                for d in 0..D {
                    let p = s32.f[d].offset(j);
                    *p = (-c).mul_add(*eb[d].add(i), *p);
                }
            }
        }
    }
}

/// Bond `i` of the block in single precision: breaks it (returns 1) or adds its force;
/// writes its `e` and `c` to `later` where the offset has it (`c = 0` for a bond that
/// carries no force).
///
/// # Safety
/// As [`super::Kernel::run`], for entry `i`, with `lane.single` set.
#[inline(always)]
pub(super) unsafe fn bond<const D: usize, const MODE: u8, const SCALED: bool>(
    l: &Lane<D>,
    words: *mut u64,
    i: usize,
) -> u64 {
    let j = i as isize + l.delta;
    let Some(s32) = l.single.as_ref() else {
        return 0;
    };
    // SAFETY: every access: the caller's ranges, at `i` and at `i + delta`.
    unsafe {
        let w = *words.add(i);
        let pj = *l.pd.offset(j) != 0;
        let mut alive = (w >> l.bit) & 1 == 1;
        if MODE == BEHIND {
            alive &= !pj;
        }
        if !alive {
            if let (SCATTER_ROW, Some((_, c))) = (MODE, s32.later) {
                *c.add(i) = 0.0;
            }
            return 0;
        }
        let du: [f32; D] = std::array::from_fn(|d| (*l.u[d].offset(j) - *l.u[d].add(i)) as f32);
        let (e, y, s) = geometry(&s32.xi, &du, s32.inv, s32.inv2);
        if s > crit32(*s32.s.add(i), *s32.s.offset(j)) {
            *words.add(i) = w & !(1u64 << l.bit);
            if let (SCATTER_ROW, Some((_, c))) = (MODE, s32.later) {
                *c.add(i) = 0.0;
            }
            return 1;
        }
        let mut c = (s32.coef * s) * y;
        if SCALED {
            if let Some(sc) = l.scale {
                c *= *sc.add(i) as f32;
            }
        }
        for (d, &ed) in e.iter().enumerate() {
            let p = s32.f[d].add(i);
            *p = c.mul_add(ed, *p);
        }
        match (MODE, s32.later) {
            (SCATTER_ROW, Some((eb, cb))) => {
                for (d, &ed) in e.iter().enumerate() {
                    *eb[d].add(i) = ed;
                }
                *cb.add(i) = c;
            }
            (SCATTER, _) if pj => {
                for (d, &ed) in e.iter().enumerate() {
                    let p = s32.f[d].offset(j);
                    *p = (-c).mul_add(ed, *p);
                }
            }
            _ => {}
        }
        0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The stretch against the f64 one over both branches: relative error a few ulps
    /// of f32 in the near range, absolute beyond it; `y` within a few ulps of `1/|e|`.
    #[test]
    fn stretch_keeps_f32_relative_precision() {
        let len = 1.5e-3_f64;
        let xi = [len as f32 * 0.6, len as f32 * 0.8];
        let xi64 = [xi[0] as f64, xi[1] as f64];
        let l64 = (xi64[0] * xi64[0] + xi64[1] * xi64[1]).sqrt();
        let inv = (1.0 / l64) as f32;
        let mut worst_near = 0.0f64;
        for k in -4000..=4000 {
            let s_true = k as f64 * 1e-5;
            if k == 0 {
                continue;
            }
            // A stretch along the bond plus a little shear.
            let du64 = [xi64[0] * s_true - 1e-2 * s_true * xi64[1], xi64[1] * s_true];
            let du = [du64[0] as f32, du64[1] as f32];
            let (e, y, s) = geometry(&xi, &du, inv, inv * inv);
            let e64 = [xi64[0] + du[0] as f64, xi64[1] + du[1] as f64];
            let r = (e64[0] * e64[0] + e64[1] * e64[1]).sqrt();
            let exact = r / l64 - 1.0;
            let rel = ((s as f64 - exact) / exact).abs();
            let q = r * r / (l64 * l64) - 1.0;
            if q.abs() < NEAR as f64 * 0.99 {
                worst_near = worst_near.max(rel);
            } else {
                assert!((s as f64 - exact).abs() < 4.0 * f32::EPSILON as f64);
            }
            assert!(((y as f64) * r - 1.0).abs() < 6.0 * f32::EPSILON as f64);
            assert!((e[0] as f64 - e64[0]).abs() <= f32::EPSILON as f64 * len);
        }
        assert!(
            worst_near < 8.0 * f32::EPSILON as f64,
            "worst relative stretch error {worst_near:e}"
        );
    }
}
