//! The AVX2 + FMA inner loop, four bonds a vector: the arithmetic of force/stretch.rs
//! and the order of force/scalar.rs, so its bits are the portable kernel's. Near the
//! reference length `1/r` comes from the series and one Newton step, on the
//! multiply-add pipes; the divider runs only for a vector that holds a bond outside
//! that range, and its results are blended into those lanes alone. Without AVX-512
//! there are no masked loads and stores worth having (`vmaskmovpd` is microcoded on
//! Zen): the loop takes whole vectors, keeps the lanes it must not change with a blend,
//! and hands the block's last `n mod 4` bonds to the scalar kernel.

use super::scalar::{apply_later, bond};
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
        if let (SCATTER_ROW, Some((eb, cb))) = (MODE, l.later) {
            // Each entry's later end is another slot: any order gives the same sums.
            let mut i = 0;
            while i < n4 {
                let c = _mm256_loadu_pd(cb.add(i));
                let j = i as isize + delta;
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
    broken
}
