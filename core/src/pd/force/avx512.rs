//! The AVX-512 inner loop, eight bonds a vector: the arithmetic of force/stretch.rs
//! and the order of force/scalar.rs, so its bits are the portable kernel's. Near the
//! reference length `1/r` comes from the series and one Newton step, on the FMA
//! pipes; the divider runs only for a vector that holds a bond outside that range, and
//! its results are blended into those lanes alone. Masked loads and stores keep the
//! lanes a bond must not change, and take the block's last `n mod 8` bonds.

use super::{Kernel, Lane, BEHIND, SCATTER, SCATTER_ROW};
use crate::pd::force::stretch::{NEAR, P1, P2, P3, P4};
use std::arch::x86_64::*;

/// The AVX-512 kernel.
pub(super) struct Avx512;

impl Kernel for Avx512 {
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
        unsafe { bond_loop::<D, MODE, SCALED, LPS, PER_BOND>(lane, words) }
    }

    /// The AVX2 form: a CPU with AVX-512 has AVX2 and FMA, and the single-precision
    /// loop's eight lanes fill a 256-bit register.
    unsafe fn single<const D: usize, const MODE: u8, const SCALED: bool>(
        lane: &Lane<D>,
        words: &mut [u64],
    ) -> u64 {
        // SAFETY: the caller's (Kernel::run); AVX-512 F implies AVX2 and FMA here.
        unsafe { super::avx2::run_single::<D, MODE, SCALED>(lane, words) }
    }
}

/// The geometry of eight bonds of one offset: `e = ξ + u_j − u_i` (lanes in `m`),
/// `y = 1/|e|`, `r = |e|` and the stretch `s = r/|ξ| − 1`, as force/stretch.rs defines
/// them (`alive`: the lanes whose results are used; the divider runs only when one of
/// them is outside the near range). The bond loop and the LPS dilatation pass (pd::lps)
/// both take it from here.
///
/// # Safety
/// AVX-512 F/DQ/BW/VL and FMA; `u[d] + i` and `u[d] + j` are valid for the lanes
/// in `m`.
#[allow(clippy::too_many_arguments)]
#[inline]
#[target_feature(enable = "avx512f,avx512dq,avx512bw,avx512vl,fma")]
pub(crate) unsafe fn bond_geometry<const D: usize>(
    vxi: &[__m512d; D],
    inv: __m512d,
    inv2: __m512d,
    u: [*const f64; D],
    i: usize,
    j: isize,
    m: __mmask8,
    alive: __mmask8,
) -> ([__m512d; D], __m512d, __m512d, __m512d) {
    let mut e: [__m512d; D] = [_mm512_setzero_pd(); D];
    for d in 0..D {
        // SAFETY: the caller's.
        let a = unsafe { _mm512_maskz_loadu_pd(m, u[d].offset(j)) };
        // SAFETY: the caller's (lanes past `n` masked off, `i` inside the block).
        let b = unsafe { _mm512_maskz_loadu_pd(m, u[d].add(i)) };
        e[d] = _mm512_add_pd(vxi[d], _mm512_sub_pd(a, b));
    }
    let mut r2 = _mm512_mul_pd(e[0], e[0]);
    for ed in &e[1..] {
        r2 = _mm512_fmadd_pd(*ed, *ed, r2);
    }
    let one = _mm512_set1_pd(1.0);
    let t = _mm512_fmsub_pd(r2, inv2, one);
    let near = _mm512_cmp_pd_mask::<_CMP_LT_OQ>(_mm512_abs_pd(t), _mm512_set1_pd(NEAR));
    let mut p = _mm512_fmadd_pd(_mm512_set1_pd(P4), t, _mm512_set1_pd(P3));
    p = _mm512_fmadd_pd(p, t, _mm512_set1_pd(P2));
    p = _mm512_fmadd_pd(p, t, _mm512_set1_pd(P1));
    p = _mm512_fmadd_pd(p, t, one);
    let y0 = _mm512_mul_pd(inv, p);
    let h = _mm512_mul_pd(_mm512_set1_pd(0.5), r2);
    let mut y = _mm512_mul_pd(
        y0,
        _mm512_fnmadd_pd(h, _mm512_mul_pd(y0, y0), _mm512_set1_pd(1.5)),
    );
    let mut r = _mm512_mul_pd(r2, y);
    let far = alive & !near;
    if far != 0 {
        let rs = _mm512_sqrt_pd(r2);
        r = _mm512_mask_mov_pd(r, far, rs);
        y = _mm512_mask_mov_pd(y, far, _mm512_div_pd(one, rs));
    }
    let s = _mm512_fmsub_pd(r, inv, one);
    (e, y, r, s)
}

/// # Safety
/// As [`Kernel::run`], with AVX-512 F/DQ/BW/VL and FMA.
#[target_feature(enable = "avx512f,avx512dq,avx512bw,avx512vl,fma,popcnt")]
unsafe fn bond_loop<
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
    let (u, s_crit, pd, f, delta) = (l.u, l.s, l.pd, l.f, l.delta);
    let scale = l.scale.unwrap_or(std::ptr::null());
    let bond_inv = l.bond_inv.unwrap_or(std::ptr::null());
    let (gp, qp, vfc) = match (LPS, l.lps) {
        (true, Some((g, q, fc))) => (g, q, _mm512_set1_pd(fc)),
        _ => (std::ptr::null(), std::ptr::null(), _mm512_setzero_pd()),
    };
    let vxi: [__m512d; D] = std::array::from_fn(|d| _mm512_set1_pd(l.xi[d]));
    let vcoef = _mm512_set1_pd(l.coef);
    let (vinv, vinv2) = (_mm512_set1_pd(l.inv_len), _mm512_set1_pd(l.inv2));
    let vbit = _mm512_set1_epi64((1u64 << l.bit) as i64);
    let mut broken = 0u64;
    let mut i = 0;
    // SAFETY: every load and store: lanes past `n` are masked off; the rest are
    // entries of the block and their later ends, inside the caller's ranges (`pd` holds
    // the later ends' range plus 8).
    unsafe {
        while i < n {
            let m: __mmask8 = if n - i >= 8 {
                0xff
            } else {
                ((1u32 << (n - i)) - 1) as __mmask8
            };
            let j = i as isize + delta;
            let wp = words.as_mut_ptr().add(i) as *mut i64;
            let wv = _mm512_maskz_loadu_epi64(m, wp);
            let mut alive = _mm512_mask_test_epi64_mask(m, wv, vbit);
            let pj: __mmask8 = {
                let b = _mm_loadl_epi64(pd.offset(j) as *const __m128i);
                (_mm_test_epi8_mask(b, b) as u8) & m
            };
            if MODE == BEHIND {
                alive &= !pj;
            }
            if alive == 0 {
                if let (SCATTER_ROW, Some((_, c))) = (MODE, l.later) {
                    _mm512_mask_storeu_pd(c.add(i), m, _mm512_setzero_pd());
                }
                i += 8;
                continue;
            }
            let (inv, inv2) = if PER_BOND {
                let v = _mm512_maskz_loadu_pd(m, bond_inv.add(i));
                (v, _mm512_mul_pd(v, v))
            } else {
                (vinv, vinv2)
            };
            let (e, y, _, s) = bond_geometry(&vxi, inv, inv2, u, i, j, m, alive);
            // An LPS model's dilatation pass has broken, with this same arithmetic,
            // every bond this stretch would break (pd::lps): nothing to test here.
            let breaks = if LPS {
                0
            } else {
                let crit = _mm512_max_pd(
                    _mm512_maskz_loadu_pd(m, s_crit.add(i)),
                    _mm512_maskz_loadu_pd(m, s_crit.offset(j)),
                );
                _mm512_mask_cmp_pd_mask::<_CMP_GT_OQ>(alive, s, crit)
            };
            if breaks != 0 {
                let wv = _mm512_mask_andnot_epi64(wv, breaks, vbit, wv);
                _mm512_mask_storeu_epi64(wp, m, wv);
                broken += breaks.count_ones() as u64;
            }
            let keep = alive & !breaks;
            let cs = _mm512_mul_pd(vcoef, s);
            let mut c = if LPS {
                let gs = _mm512_add_pd(
                    _mm512_maskz_loadu_pd(keep, gp.add(i)),
                    _mm512_maskz_loadu_pd(keep, gp.offset(j)),
                );
                let qs = _mm512_add_pd(
                    _mm512_maskz_loadu_pd(keep, qp.add(i)),
                    _mm512_maskz_loadu_pd(keep, qp.offset(j)),
                );
                _mm512_maskz_mul_pd(keep, _mm512_fmadd_pd(cs, gs, _mm512_mul_pd(vfc, qs)), y)
            } else {
                _mm512_maskz_mul_pd(keep, cs, y)
            };
            if SCALED {
                c = _mm512_mul_pd(c, _mm512_maskz_loadu_pd(keep, scale.add(i)));
            }
            for d in 0..D {
                let p = f[d].add(i);
                let acc = _mm512_fmadd_pd(c, e[d], _mm512_maskz_loadu_pd(keep, p));
                _mm512_mask_storeu_pd(p, keep, acc);
            }
            match (MODE, l.later) {
                (SCATTER_ROW, Some((eb, cb))) => {
                    for d in 0..D {
                        _mm512_mask_storeu_pd(eb[d].add(i), m, e[d]);
                    }
                    _mm512_mask_storeu_pd(cb.add(i), m, c);
                }
                (SCATTER, _) => {
                    let sm = keep & pj;
                    for d in 0..D {
                        let p = f[d].offset(j);
                        let acc = _mm512_fnmadd_pd(c, e[d], _mm512_maskz_loadu_pd(sm, p));
                        _mm512_mask_storeu_pd(p, sm, acc);
                    }
                }
                _ => {}
            }
            i += 8;
        }
        if let (SCATTER_ROW, Some((eb, cb))) = (MODE, l.later) {
            // Each entry's later end is another slot: any order gives the same sums.
            let mut i = 0;
            while i < n {
                let m: __mmask8 = if n - i >= 8 {
                    0xff
                } else {
                    ((1u32 << (n - i)) - 1) as __mmask8
                };
                let j = i as isize + delta;
                let c = _mm512_maskz_loadu_pd(m, cb.add(i));
                let pj = {
                    let b = _mm_loadl_epi64(pd.offset(j) as *const __m128i);
                    (_mm_test_epi8_mask(b, b) as u8) & m
                };
                let on = _mm512_mask_cmp_pd_mask::<_CMP_NEQ_UQ>(pj, c, _mm512_setzero_pd());
                if on != 0 {
                    for d in 0..D {
                        let e = _mm512_maskz_loadu_pd(on, eb[d].add(i));
                        let p = f[d].offset(j);
                        let acc = _mm512_fnmadd_pd(c, e, _mm512_maskz_loadu_pd(on, p));
                        _mm512_mask_storeu_pd(p, on, acc);
                    }
                }
                i += 8;
            }
        }
    }
    broken
}
