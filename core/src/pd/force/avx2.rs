//! The AVX2 + FMA inner loop, four bonds a vector: the arithmetic of force/stretch.rs
//! and the order of force/scalar.rs, so its bits are the portable kernel's. Near the
//! reference length `1/r` comes from the series and one Newton step, on the
//! multiply-add pipes; the divider runs only for a vector that holds a bond outside
//! that range, and its results are blended into those lanes alone. Without AVX-512
//! there are no masked loads and stores worth having (`vmaskmovpd` is microcoded on
//! Zen): the loop takes whole vectors, keeps the lanes it must not change with a blend,
//! and hands the block's last `n mod 4` bonds to the scalar kernel.

use super::scalar::{apply_later, bond};
use super::single;
use super::{Kernel, Lane, BEHIND, SCATTER, SCATTER_ROW};
use crate::pd::force::stretch::{NEAR, P1, P2, P3, P4};
use std::arch::x86_64::*;

/// The AVX2 kernel.
pub(super) struct Avx2;

impl Kernel for Avx2 {
    unsafe fn variant<
        const D: usize,
        const MODE: u8,
        const SCALED: bool,
        const LPS: bool,
        const PER_BOND: bool,
    >(
        lane: &Lane<D>,
        words: &mut [u64],
    ) -> u64 {
        // SAFETY: the caller's (Kernel::run).
        unsafe { run::<D, MODE, SCALED, LPS, PER_BOND>(lane, words) }
    }

    unsafe fn single<const D: usize, const MODE: u8, const SCALED: bool>(
        lane: &Lane<D>,
        words: &mut [u64],
    ) -> u64 {
        // SAFETY: the caller's (Kernel::run).
        unsafe { run_single::<D, MODE, SCALED>(lane, words) }
    }
}

/// `(e, y, r, s)` of four bonds at entries `i..i + 4` (later ends at `j`): see
/// force/stretch.rs. `alive`: the lanes whose result is used (the divider runs only
/// when one of them is outside the near range).
///
/// # Safety
/// AVX2 and FMA; `u[d] + i .. + 4` and `u[d] + j .. + 4` are valid.
#[inline]
#[target_feature(enable = "avx2,fma")]
pub(crate) unsafe fn bond_geometry<const D: usize>(
    vxi: &[__m256d; D],
    inv: __m256d,
    inv2: __m256d,
    u: [*const f64; D],
    i: usize,
    j: isize,
    alive: __m256d,
) -> ([__m256d; D], __m256d, __m256d, __m256d) {
    let mut e = [_mm256_setzero_pd(); D];
    for d in 0..D {
        // SAFETY: the caller's.
        let (a, b) = unsafe {
            (
                _mm256_loadu_pd(u[d].offset(j)),
                _mm256_loadu_pd(u[d].add(i)),
            )
        };
        e[d] = _mm256_add_pd(vxi[d], _mm256_sub_pd(a, b));
    }
    let mut r2 = _mm256_mul_pd(e[0], e[0]);
    for ed in &e[1..] {
        r2 = _mm256_fmadd_pd(*ed, *ed, r2);
    }
    let one = _mm256_set1_pd(1.0);
    let t = _mm256_fmsub_pd(r2, inv2, one);
    let near = _mm256_cmp_pd::<_CMP_LT_OQ>(
        _mm256_andnot_pd(_mm256_set1_pd(-0.0), t),
        _mm256_set1_pd(NEAR),
    );
    let mut p = _mm256_fmadd_pd(_mm256_set1_pd(P4), t, _mm256_set1_pd(P3));
    p = _mm256_fmadd_pd(p, t, _mm256_set1_pd(P2));
    p = _mm256_fmadd_pd(p, t, _mm256_set1_pd(P1));
    p = _mm256_fmadd_pd(p, t, one);
    let y0 = _mm256_mul_pd(inv, p);
    let h = _mm256_mul_pd(_mm256_set1_pd(0.5), r2);
    let mut y = _mm256_mul_pd(
        y0,
        _mm256_fnmadd_pd(h, _mm256_mul_pd(y0, y0), _mm256_set1_pd(1.5)),
    );
    let mut r = _mm256_mul_pd(r2, y);
    let far = _mm256_andnot_pd(near, alive);
    if _mm256_movemask_pd(far) != 0 {
        let rs = _mm256_sqrt_pd(r2);
        let ys = _mm256_div_pd(one, rs);
        r = _mm256_blendv_pd(r, rs, far);
        y = _mm256_blendv_pd(y, ys, far);
    }
    let s = _mm256_fmsub_pd(r, inv, one);
    (e, y, r, s)
}

/// The four-lane pd flags of the later ends at `p`: all ones where the slot is a PD point.
///
/// # Safety
/// AVX2; four bytes at `p`.
#[inline]
#[target_feature(enable = "avx2,fma")]
pub(crate) unsafe fn pd_lanes(p: *const u8) -> __m256d {
    // SAFETY: the caller's.
    let b = unsafe { (p as *const i32).read_unaligned() };
    let wide = _mm256_cvtepu8_epi64(_mm_cvtsi32_si128(b));
    let fem = _mm256_cmpeq_epi64(wide, _mm256_setzero_si256());
    _mm256_castsi256_pd(_mm256_xor_si256(fem, _mm256_set1_epi64x(-1)))
}

/// # Safety
/// As [`Kernel::run`], with AVX2 and FMA.
#[target_feature(enable = "avx2,fma")]
unsafe fn run<
    const D: usize,
    const MODE: u8,
    const SCALED: bool,
    const LPS: bool,
    const PER_BOND: bool,
>(
    l: &Lane<D>,
    words: &mut [u64],
) -> u64 {
    let n = words.len();
    let n4 = n / 4 * 4;
    let (u, s_crit, delta) = (l.u, l.s, l.delta);
    let vxi: [__m256d; D] = std::array::from_fn(|d| _mm256_set1_pd(l.xi[d]));
    let vcoef = _mm256_set1_pd(l.coef);
    let (vinv, vinv2) = (_mm256_set1_pd(l.inv_len), _mm256_set1_pd(l.inv2));
    let vbit = _mm256_set1_epi64x((1u64 << l.bit) as i64);
    let (gp, qp, vfc) = match (LPS, l.lps) {
        (true, Some((g, q, fc))) => (g, q, _mm256_set1_pd(fc)),
        _ => (std::ptr::null(), std::ptr::null(), _mm256_setzero_pd()),
    };
    let scale = l.scale.unwrap_or(std::ptr::null());
    let bond_inv = l.bond_inv.unwrap_or(std::ptr::null());
    let wp = words.as_mut_ptr();
    let mut broken = 0u64;
    let mut i = 0;
    // SAFETY: every load and store: entries `i .. i + 4 ≤ n4 ≤ n` and their later
    // ends, inside the ranges the caller guarantees.
    unsafe {
        while i < n4 {
            let j = i as isize + delta;
            let wv = _mm256_loadu_si256(wp.add(i) as *const __m256i);
            let mut alive =
                _mm256_castsi256_pd(_mm256_cmpeq_epi64(_mm256_and_si256(wv, vbit), vbit));
            let pj = pd_lanes(l.pd.offset(j));
            if MODE == BEHIND {
                alive = _mm256_andnot_pd(pj, alive);
            }
            if _mm256_movemask_pd(alive) == 0 {
                if let (SCATTER_ROW, Some((_, c))) = (MODE, l.later) {
                    _mm256_storeu_pd(c.add(i), _mm256_setzero_pd());
                }
                i += 4;
                continue;
            }
            let (inv, inv2) = if PER_BOND {
                let v = _mm256_loadu_pd(bond_inv.add(i));
                (v, _mm256_mul_pd(v, v))
            } else {
                (vinv, vinv2)
            };
            let (e, y, _, s) = bond_geometry(&vxi, inv, inv2, u, i, j, alive);
            let breaks = if LPS {
                _mm256_setzero_pd()
            } else {
                let crit = _mm256_max_pd(
                    _mm256_loadu_pd(s_crit.add(i)),
                    _mm256_loadu_pd(s_crit.offset(j)),
                );
                _mm256_and_pd(_mm256_cmp_pd::<_CMP_GT_OQ>(s, crit), alive)
            };
            let bm = _mm256_movemask_pd(breaks);
            if bm != 0 {
                let cleared =
                    _mm256_andnot_si256(_mm256_and_si256(_mm256_castpd_si256(breaks), vbit), wv);
                _mm256_storeu_si256(wp.add(i) as *mut __m256i, cleared);
                broken += bm.count_ones() as u64;
            }
            let keep = _mm256_andnot_pd(breaks, alive);
            let cs = _mm256_mul_pd(vcoef, s);
            let mut c = if LPS {
                let gs = _mm256_add_pd(_mm256_loadu_pd(gp.add(i)), _mm256_loadu_pd(gp.offset(j)));
                let qs = _mm256_add_pd(_mm256_loadu_pd(qp.add(i)), _mm256_loadu_pd(qp.offset(j)));
                _mm256_mul_pd(_mm256_fmadd_pd(cs, gs, _mm256_mul_pd(vfc, qs)), y)
            } else {
                _mm256_mul_pd(cs, y)
            };
            if SCALED {
                c = _mm256_mul_pd(c, _mm256_loadu_pd(scale.add(i)));
            }
            // The lanes that carry no force add `0 · 0`: a force is never −0 during the
            // sweep (its planes start at +0 and a sum of numbers that are not all −0 is
            // not −0), so they keep their bits. A blend here would be compiled into
            // `vmaskmovpd`, which is microcoded on Zen; zeroing `e` as well keeps a NaN
            // of a bond that carries no force out of the sums, as in the portable kernel.
            c = _mm256_and_pd(c, keep);
            let em: [__m256d; D] = std::array::from_fn(|d| _mm256_and_pd(e[d], keep));
            for d in 0..D {
                let p = l.f[d].add(i);
                _mm256_storeu_pd(p, _mm256_fmadd_pd(c, em[d], _mm256_loadu_pd(p)));
            }
            match (MODE, l.later) {
                (SCATTER_ROW, Some((eb, cb))) => {
                    for d in 0..D {
                        _mm256_storeu_pd(eb[d].add(i), e[d]);
                    }
                    _mm256_storeu_pd(cb.add(i), c);
                }
                // (`movemask` reads sign bits: test the all-ones lanes, not `c`.)
                (SCATTER, _) if _mm256_movemask_pd(_mm256_and_pd(keep, pj)) != 0 => {
                    let cj = _mm256_and_pd(c, pj);
                    for d in 0..D {
                        let p = l.f[d].offset(j);
                        _mm256_storeu_pd(p, _mm256_fnmadd_pd(cj, em[d], _mm256_loadu_pd(p)));
                    }
                }
                _ => {}
            }
            i += 4;
        }
        for t in n4..n {
            broken += bond::<D, MODE, SCALED, LPS, PER_BOND>(l, wp, t);
        }
        if let (SCATTER_ROW, Some(later)) = (MODE, l.later) {
            apply_later_vec(l, later, n);
        }
    }
    broken
}

/// The later ends of an offset shorter than a vector, four entries a vector, from the
/// buffers the loop filled for all `n` entries (as [`apply_later`]).
///
/// # Safety
/// As [`Kernel::run`], with AVX2 and FMA; `later` holds `n` entries.
#[target_feature(enable = "avx2,fma")]
unsafe fn apply_later_vec<const D: usize>(
    l: &Lane<D>,
    (eb, cb): ([*mut f64; D], *mut f64),
    n: usize,
) {
    let n4 = n / 4 * 4;
    // SAFETY: entries `i .. i + 4 ≤ n4` and their later ends: the caller's ranges.
    unsafe {
        // Each entry's later end is another slot: any order gives the same sums.
        let mut i = 0;
        while i < n4 {
            let c = _mm256_loadu_pd(cb.add(i));
            let j = i as isize + l.delta;
            let on = _mm256_and_pd(
                pd_lanes(l.pd.offset(j)),
                _mm256_cmp_pd::<_CMP_NEQ_UQ>(c, _mm256_setzero_pd()),
            );
            if _mm256_movemask_pd(on) != 0 {
                let c = _mm256_and_pd(c, on);
                for d in 0..D {
                    let e = _mm256_and_pd(_mm256_loadu_pd(eb[d].add(i)), on);
                    let p = l.f[d].offset(j);
                    // fma(−0, 0, F) = F: the lanes that are off keep their bits.
                    _mm256_storeu_pd(p, _mm256_fnmadd_pd(c, e, _mm256_loadu_pd(p)));
                }
            }
            i += 4;
        }
        apply_later(l, (eb, cb), n4, n);
    }
}

/// The eight-lane pd flags of the later ends at `p`: all ones where the slot is a PD
/// point.
///
/// # Safety
/// AVX2; eight bytes at `p`.
#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn pd_lanes8(p: *const u8) -> __m256 {
    // SAFETY: the caller's.
    let b = unsafe { _mm_loadl_epi64(p as *const __m128i) };
    let fem = _mm256_cmpeq_epi32(_mm256_cvtepu8_epi32(b), _mm256_setzero_si256());
    _mm256_castsi256_ps(_mm256_xor_si256(fem, _mm256_set1_epi32(-1)))
}

/// Eight 32-bit lane masks as two four-lane 64-bit masks.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn widen_mask(m: __m256) -> (__m256i, __m256i) {
    let m = _mm256_castps_si256(m);
    (
        _mm256_cvtepi32_epi64(_mm256_castsi256_si128(m)),
        _mm256_cvtepi32_epi64(_mm256_extracti128_si256::<1>(m)),
    )
}

/// The single-precision loop (force/single.rs), eight bonds a vector: the bits of
/// [`single::bond`], which takes the block's last `n mod 8` entries.
///
/// # Safety
/// As [`Kernel::run`], with AVX2 and FMA and `l.single` set.
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn run_single<const D: usize, const MODE: u8, const SCALED: bool>(
    l: &Lane<D>,
    words: &mut [u64],
) -> u64 {
    let Some(sg) = l.single.as_ref() else {
        return 0;
    };
    let n = words.len();
    let n8 = n / 8 * 8;
    let vxi: [__m256; D] = std::array::from_fn(|d| _mm256_set1_ps(sg.xi[d]));
    let vxi2: [__m256; D] = std::array::from_fn(|d| _mm256_set1_ps(2.0 * sg.xi[d]));
    let vcoef = _mm256_set1_ps(sg.coef);
    let (vinv, vinv2) = (_mm256_set1_ps(sg.inv), _mm256_set1_ps(sg.inv2));
    let high = l.bit >= 32;
    let vbit32 = _mm256_set1_epi32((1u32 << (l.bit % 32)) as i32);
    let vbit = _mm256_set1_epi64x((1u64 << l.bit) as i64);
    let scale = l.scale.unwrap_or(std::ptr::null());
    let one = _mm256_set1_ps(1.0);
    let wp = words.as_mut_ptr();
    let mut broken = 0u64;
    let mut i = 0;
    // SAFETY: every load and store: entries `i .. i + 8 ≤ n8 ≤ n` and their later
    // ends, inside the ranges the caller guarantees.
    unsafe {
        while i < n8 {
            let j = i as isize + l.delta;
            let w0 = _mm256_loadu_si256(wp.add(i) as *const __m256i);
            let w1 = _mm256_loadu_si256(wp.add(i + 4) as *const __m256i);
            // The 32-bit half of each word that holds the bit, in entry order: the
            // shuffle takes it per 128-bit lane, the permute puts the lanes in order.
            let (a, b) = (_mm256_castsi256_ps(w0), _mm256_castsi256_ps(w1));
            let halves = if high {
                _mm256_shuffle_ps::<0b11_01_11_01>(a, b)
            } else {
                _mm256_shuffle_ps::<0b10_00_10_00>(a, b)
            };
            let dw = _mm256_permute4x64_epi64::<0b11_01_10_00>(_mm256_castps_si256(halves));
            let mut alive =
                _mm256_castsi256_ps(_mm256_cmpeq_epi32(_mm256_and_si256(dw, vbit32), vbit32));
            let pj = pd_lanes8(l.pd.offset(j));
            if MODE == BEHIND {
                alive = _mm256_andnot_ps(pj, alive);
            }
            if _mm256_movemask_ps(alive) == 0 {
                if let (SCATTER_ROW, Some((_, c))) = (MODE, sg.later) {
                    _mm256_storeu_ps(c.add(i), _mm256_setzero_ps());
                }
                i += 8;
                continue;
            }
            let mut e = [_mm256_setzero_ps(); D];
            let mut du = [_mm256_setzero_ps(); D];
            for d in 0..D {
                let (uj, ui) = (l.u[d].offset(j), l.u[d].add(i));
                let lo = _mm256_sub_pd(_mm256_loadu_pd(uj), _mm256_loadu_pd(ui));
                let hi = _mm256_sub_pd(_mm256_loadu_pd(uj.add(4)), _mm256_loadu_pd(ui.add(4)));
                du[d] = _mm256_set_m128(_mm256_cvtpd_ps(hi), _mm256_cvtpd_ps(lo));
                e[d] = _mm256_add_ps(vxi[d], du[d]);
            }
            let mut acc = _mm256_mul_ps(_mm256_add_ps(vxi2[0], du[0]), du[0]);
            for d in 1..D {
                acc = _mm256_fmadd_ps(_mm256_add_ps(vxi2[d], du[d]), du[d], acc);
            }
            let q = _mm256_mul_ps(acc, vinv2);
            let near = _mm256_cmp_ps::<_CMP_LT_OQ>(
                _mm256_andnot_ps(_mm256_set1_ps(-0.0), q),
                _mm256_set1_ps(single::NEAR),
            );
            let q2 = _mm256_mul_ps(q, q);
            let lo = _mm256_fmadd_ps(_mm256_set1_ps(single::Q2), q, _mm256_set1_ps(single::Q1));
            let hi = _mm256_fmadd_ps(
                _mm256_set1_ps(single::Q5),
                q2,
                _mm256_fmadd_ps(_mm256_set1_ps(single::Q4), q, _mm256_set1_ps(single::Q3)),
            );
            let v = _mm256_mul_ps(q, _mm256_fmadd_ps(hi, q2, lo));
            let mut s = _mm256_fmadd_ps(q, v, _mm256_add_ps(q, v));
            let mut y = _mm256_fmadd_ps(vinv, v, vinv);
            let far = _mm256_andnot_ps(near, alive);
            if _mm256_movemask_ps(far) != 0 {
                let mut r2 = _mm256_mul_ps(e[0], e[0]);
                for ed in &e[1..] {
                    r2 = _mm256_fmadd_ps(*ed, *ed, r2);
                }
                let r = _mm256_sqrt_ps(r2);
                s = _mm256_blendv_ps(s, _mm256_fmsub_ps(r, vinv, one), far);
                y = _mm256_blendv_ps(y, _mm256_div_ps(one, r), far);
            }
            let crit = _mm256_max_ps(
                _mm256_loadu_ps(sg.s.add(i)),
                _mm256_loadu_ps(sg.s.offset(j)),
            );
            let breaks = _mm256_and_ps(_mm256_cmp_ps::<_CMP_GT_OQ>(s, crit), alive);
            let bm = _mm256_movemask_ps(breaks);
            if bm != 0 {
                let (b0, b1) = widen_mask(breaks);
                let c0 = _mm256_andnot_si256(_mm256_and_si256(b0, vbit), w0);
                let c1 = _mm256_andnot_si256(_mm256_and_si256(b1, vbit), w1);
                _mm256_storeu_si256(wp.add(i) as *mut __m256i, c0);
                _mm256_storeu_si256(wp.add(i + 4) as *mut __m256i, c1);
                broken += bm.count_ones() as u64;
            }
            let keep = _mm256_andnot_ps(breaks, alive);
            // As in the f64 kernel: the lanes that carry no force add `0 · 0`.
            let mut c = _mm256_and_ps(_mm256_mul_ps(_mm256_mul_ps(vcoef, s), y), keep);
            if SCALED {
                let lo = _mm256_cvtpd_ps(_mm256_loadu_pd(scale.add(i)));
                let hi = _mm256_cvtpd_ps(_mm256_loadu_pd(scale.add(i + 4)));
                c = _mm256_mul_ps(c, _mm256_set_m128(hi, lo));
            }
            let em: [__m256; D] = std::array::from_fn(|d| _mm256_and_ps(e[d], keep));
            for d in 0..D {
                let p = sg.f[d].add(i);
                _mm256_storeu_ps(p, _mm256_fmadd_ps(c, em[d], _mm256_loadu_ps(p)));
            }
            match (MODE, sg.later) {
                (SCATTER_ROW, Some((eb, cb))) => {
                    for d in 0..D {
                        _mm256_storeu_ps(eb[d].add(i), e[d]);
                    }
                    _mm256_storeu_ps(cb.add(i), c);
                }
                (SCATTER, _) if _mm256_movemask_ps(_mm256_and_ps(keep, pj)) != 0 => {
                    let cj = _mm256_and_ps(c, pj);
                    for d in 0..D {
                        let p = sg.f[d].offset(j);
                        _mm256_storeu_ps(p, _mm256_fnmadd_ps(cj, em[d], _mm256_loadu_ps(p)));
                    }
                }
                _ => {}
            }
            i += 8;
        }
        for t in n8..n {
            broken += single::bond::<D, MODE, SCALED>(l, wp, t);
        }
        if let (SCATTER_ROW, Some((eb, cb))) = (MODE, sg.later) {
            // Each entry's later end is another slot: any order gives the same sums.
            let mut i = 0;
            while i < n8 {
                let c = _mm256_loadu_ps(cb.add(i));
                let j = i as isize + l.delta;
                let on = _mm256_and_ps(
                    pd_lanes8(l.pd.offset(j)),
                    _mm256_cmp_ps::<_CMP_NEQ_UQ>(c, _mm256_setzero_ps()),
                );
                if _mm256_movemask_ps(on) != 0 {
                    let c = _mm256_and_ps(c, on);
                    for d in 0..D {
                        let e = _mm256_and_ps(_mm256_loadu_ps(eb[d].add(i)), on);
                        let p = sg.f[d].offset(j);
                        _mm256_storeu_ps(p, _mm256_fnmadd_ps(c, e, _mm256_loadu_ps(p)));
                    }
                }
                i += 8;
            }
            single::apply_later(l, sg, n8, n);
        }
    }
    broken
}
