//! The AVX-512 inner loop. Instead of `sqrt` and a division it takes
//! `y ≈ 1/√r²` from `vrsqrt14pd` and two Newton steps (relative error below one ulp),
//! then `r = r² y`, `s = r/|ξ| − 1` and the force factor `coef · s · y`. The divider
//! is the bottleneck of the portable loop; this one has none. Every thread runs the
//! same instructions, so results stay independent of the thread count; they differ
//! from the portable loop's in the last bits.
//!
//! Beside it, the block and offset drivers that call it.

use super::*;
use std::arch::x86_64::*;

/// One offset's constants and the block's pointers: entry `i` of the block's
/// earlier ends at `p + i`, of their later ends at `p + delta + i`.
pub(super) struct Lane<const D: usize> {
    pub xi: [f64; D],
    pub coef: f64,
    pub inv_len: f64,
    pub bit: u32,
    pub delta: isize,
    pub u: [*const f64; D],
    pub s: *const f64,
    pub pd: *const u8,
    pub scale: Option<*const f64>,
    /// LPS: the pair factors and dilatations at the block's first slot, and the
    /// offset's dilatation force coefficient.
    pub lps: Option<(*const f64, *const f64, f64)>,
    pub f: [*mut f64; D],
    /// Where the later ends' forces go instead of `f + delta` (a row offset).
    pub tmp: Option<[*mut f64; D]>,
}

/// The geometry of eight bonds of one offset: `e = ξ + u_j − u_i` (lanes in `m`),
/// `y ≈ 1/|e|` from `vrsqrt14pd` and two Newton steps (lanes in `alive`, 0
/// elsewhere), `r = |e|` and the stretch `s = r/|ξ| − 1`. The bond loop and the LPS
/// dilatation pass (pd::lps) both take it from here, so that they compute every
/// stretch to the same bits and break the same bonds.
///
/// # Safety
/// AVX-512 F/DQ/BW/VL and FMA; `u[d] + i` and `u[d] + j` are valid for the lanes
/// in `m`.
#[allow(clippy::too_many_arguments)]
#[inline]
#[target_feature(enable = "avx512f,avx512dq,avx512bw,avx512vl,fma")]
pub(crate) unsafe fn bond_geometry<const D: usize>(
    vxi: &[__m512d; D],
    vinv: __m512d,
    u: [*const f64; D],
    i: usize,
    j: isize,
    m: __mmask8,
    alive: __mmask8,
) -> ([__m512d; D], __m512d, __m512d, __m512d) {
    let mut e: [__m512d; D] = [_mm512_setzero_pd(); D];
    let mut r2 = _mm512_setzero_pd();
    for d in 0..D {
        // SAFETY: the caller's.
        let a = unsafe { _mm512_maskz_loadu_pd(m, u[d].offset(j)) };
        // SAFETY: the caller's (lanes past `n` masked off, `i` inside the block).
        let b = unsafe { _mm512_maskz_loadu_pd(m, u[d].add(i)) };
        e[d] = _mm512_add_pd(vxi[d], _mm512_sub_pd(a, b));
        r2 = _mm512_fmadd_pd(e[d], e[d], r2);
    }
    let mut y = _mm512_maskz_rsqrt14_pd(alive, r2);
    let hr2 = _mm512_mul_pd(_mm512_set1_pd(0.5), r2);
    for _ in 0..2 {
        // y ← y (3/2 − ½ r² y²)
        let t = _mm512_fnmadd_pd(hr2, _mm512_mul_pd(y, y), _mm512_set1_pd(1.5));
        y = _mm512_mul_pd(y, t);
    }
    let r = _mm512_mul_pd(r2, y);
    let s = _mm512_fmsub_pd(r, vinv, _mm512_set1_pd(1.0));
    (e, y, r, s)
}

/// # Safety
/// AVX-512 F/DQ/BW/VL; the pointers of `l` are valid for `words.len()` entries.
#[target_feature(enable = "avx512f,avx512dq,avx512bw,avx512vl,fma,popcnt")]
pub(super) unsafe fn bond_loop<
    const D: usize,
    const MODE: u8,
    const SCALED: bool,
    const LPS: bool,
>(
    l: &Lane<D>,
    words: &mut [u64],
) -> u64 {
    let n = words.len();
    let (u, s_crit, pd, f, delta) = (l.u, l.s, l.pd, l.f, l.delta);
    let fj: [*mut f64; D] = match (MODE, l.tmp) {
        (SCATTER_ROW, Some(t)) => t,
        _ => f,
    };
    let scale = if SCALED {
        l.scale.unwrap_or(std::ptr::null())
    } else {
        std::ptr::null()
    };
    let (gp, qp, vfc) = match (LPS, l.lps) {
        (true, Some((g, q, fc))) => (g, q, _mm512_set1_pd(fc)),
        _ => (std::ptr::null(), std::ptr::null(), _mm512_setzero_pd()),
    };
    let vxi: [__m512d; D] = std::array::from_fn(|d| _mm512_set1_pd(l.xi[d]));
    let vcoef = _mm512_set1_pd(l.coef);
    let vinv = _mm512_set1_pd(l.inv_len);
    let vbit = _mm512_set1_epi64((1u64 << l.bit) as i64);
    let mut broken = 0u64;
    let mut i = 0;
    while i < n {
        let m: __mmask8 = if n - i >= 8 {
            0xff
        } else {
            ((1u32 << (n - i)) - 1) as __mmask8
        };
        let j = i as isize + delta;
        // SAFETY: `i < n = words.len()`.
        let wp = unsafe { words.as_mut_ptr().add(i) } as *mut i64;
        // SAFETY: lanes past `n` are masked off.
        let wv = unsafe { _mm512_maskz_loadu_epi64(m, wp) };
        let mut alive = _mm512_mask_test_epi64_mask(m, wv, vbit);
        let pj: __mmask8 = {
            // SAFETY: `pd` holds the later ends' range plus 8 (checked by the caller): 8 bytes at `i + j`.
            let b = unsafe { _mm_loadl_epi64(pd.offset(j) as *const __m128i) };
            (_mm_test_epi8_mask(b, b) as u8) & m
        };
        if MODE == BEHIND {
            alive &= !pj;
        }
        if alive == 0 {
            i += 8;
            continue;
        }
        // SAFETY: as for the loads below.
        let (e, y, _, s) = unsafe { bond_geometry(&vxi, vinv, u, i, j, m, alive) };
        // An LPS model's dilatation pass has broken, with these same instructions,
        // every bond this stretch would break (pd::lps): nothing to test here.
        let breaks = if LPS {
            0
        } else {
            // SAFETY: lanes past `n` are masked off; `i + j` lies in the range the caller checked.
            let crit = unsafe {
                _mm512_max_pd(
                    _mm512_maskz_loadu_pd(m, s_crit.add(i)),
                    _mm512_maskz_loadu_pd(m, s_crit.offset(j)),
                )
            };
            _mm512_mask_cmp_pd_mask::<_CMP_GT_OQ>(alive, s, crit)
        };
        if breaks != 0 {
            let wv = _mm512_mask_andnot_epi64(wv, breaks, vbit, wv);
            // SAFETY: the same `m`-masked lanes of `wp` as the load above.
            unsafe { _mm512_mask_storeu_epi64(wp, m, wv) };
            broken += breaks.count_ones() as u64;
        }
        let keep = alive & !breaks;
        let mut c = if LPS {
            // (coef s (g_i + g_j) + fc (q_i + q_j)) / r
            // SAFETY: `keep` lanes only, at `i` and at `i + j`, both inside the checked ranges.
            let (gs, qs) = unsafe {
                (
                    _mm512_add_pd(
                        _mm512_maskz_loadu_pd(keep, gp.add(i)),
                        _mm512_maskz_loadu_pd(keep, gp.offset(j)),
                    ),
                    _mm512_add_pd(
                        _mm512_maskz_loadu_pd(keep, qp.add(i)),
                        _mm512_maskz_loadu_pd(keep, qp.offset(j)),
                    ),
                )
            };
            let num = _mm512_fmadd_pd(_mm512_mul_pd(vcoef, s), gs, _mm512_mul_pd(vfc, qs));
            _mm512_maskz_mul_pd(keep, num, y)
        } else {
            _mm512_maskz_mul_pd(keep, _mm512_mul_pd(vcoef, s), y)
        };
        if SCALED {
            // SAFETY: `keep` lanes of the block's own scale factors.
            c = _mm512_mul_pd(c, unsafe { _mm512_maskz_loadu_pd(keep, scale.add(i)) });
        }
        for d in 0..D {
            // SAFETY: `keep` lanes of the block's own forces, inside the task's planes.
            unsafe {
                let p = f[d].add(i);
                let acc = _mm512_fmadd_pd(c, e[d], _mm512_maskz_loadu_pd(keep, p));
                _mm512_mask_storeu_pd(p, keep, acc);
            }
            if MODE == SCATTER || MODE == SCATTER_ROW {
                let sm = keep & pj;
                // SAFETY: the later ends' `sm` lanes: `j0 − base + n ≤ flen` (asserted by the caller), or the row buffer of `BLOCK` entries.
                unsafe {
                    let p = fj[d].wrapping_offset(j);
                    let acc = _mm512_fnmadd_pd(c, e[d], _mm512_maskz_loadu_pd(sm, p));
                    _mm512_mask_storeu_pd(p, sm, acc);
                }
            }
        }
        i += 8;
    }
    broken
}

#[target_feature(enable = "avx512f,avx512dq,avx512bw,avx512vl,avx2,fma,popcnt")]
pub(super) unsafe fn sweep_avx512<const D: usize>(
    ctx: &Ctx<'_, D>,
    b: Block,
    f: &mut [&mut [f64]],
    w: &mut [&mut [u64]],
    rec: &mut Breaks,
) -> u64 {
    let fp: [*mut f64; D] = std::array::from_fn(|d| f[d].as_mut_ptr());
    let flen = f.iter().map(|p| p.len()).min().unwrap_or(0);
    let mut broken = 0;
    let plan = ctx.plan;
    // SAFETY (all three loops): see `offset_avx512`.
    if b.behind {
        // Backward bonds add to their own end only.
        if let Some(b) = b.trim(None) {
            for &k in &plan.behind {
                // SAFETY: this function's target features are the callee's; a trimmed block keeps the bounds `offset_avx512` checks.
                broken += unsafe { offset_avx512::<D, BEHIND>(ctx, k, b, fp, flen, w, rec) };
            }
        }
        return broken;
    }
    for &k in &plan.along {
        if let Some(b) = b.trim(Some(ctx.offsets[k].delta)) {
            // SAFETY: as for the backward bonds above.
            broken += unsafe { offset_avx512::<D, SCATTER_ROW>(ctx, k, b, fp, flen, w, rec) };
        }
    }
    for &k in &plan.ahead {
        if let Some(b) = b.trim(Some(ctx.offsets[k].delta)) {
            // SAFETY: as for the backward bonds above.
            broken += unsafe { offset_avx512::<D, SCATTER>(ctx, k, b, fp, flen, w, rec) };
        }
    }
    broken
}

/// One offset `k` over block `b`.
///
/// # Safety
/// The CPU has AVX-512 F/DQ/BW/VL. `fp[d]` points at `flen` forces starting at slot
/// `b.base`; the block and, for a scatter, its neighbours `b.lo + δ_k .. b.hi + δ_k`
/// lie inside them (a slab is at least as thick as the longest reach, and a task owns
/// two slabs). The neighbours of every block slot lie inside the padded grid.
#[target_feature(enable = "avx512f,avx512dq,avx512bw,avx512vl,avx2,fma,popcnt")]
pub(super) unsafe fn offset_avx512<const D: usize, const MODE: u8>(
    ctx: &Ctx<'_, D>,
    k: usize,
    b: Block,
    fp: [*mut f64; D],
    flen: usize,
    w: &mut [&mut [u64]],
    rec: &mut Breaks,
) -> u64 {
    let n = b.hi - b.lo;
    let o = &ctx.offsets[k];
    let j0 = (b.lo as isize + o.delta) as usize;
    let li = b.lo - b.base;
    let words = &mut w[k / 64][li..li + n];
    let scale = ctx
        .scale
        .map(|sc| sc[k * ctx.slots + b.lo..k * ctx.slots + b.hi].as_ptr());
    let fj: [*mut f64; D] = if MODE != BEHIND {
        assert!(j0 - b.base + n <= flen, "a slab reaches past its neighbour");
        // SAFETY: `j0 − base + n ≤ flen`, asserted above: the later ends stay in the planes.
        std::array::from_fn(|d| unsafe { fp[d].add(j0 - b.base) })
    } else {
        [std::ptr::null_mut(); D]
    };
    // Both ends through one base pointer per array and the offset `delta`: fewer live
    // pointers, fewer spills in the loop. The later ends' ranges are bounds-checked
    // here, once, since the loop reaches them only by that offset.
    let _ = (
        &ctx.u[0][j0..j0 + n],
        &ctx.s_crit[j0..j0 + n],
        &ctx.plan.pd[j0..j0 + n + 8],
    );
    let lps = ctx.lps.map(|(g, q, fc)| {
        let _ = (&g[j0..j0 + n], &q[j0..j0 + n]);
        (g[b.lo..b.hi].as_ptr(), q[b.lo..b.hi].as_ptr(), fc[k])
    });
    let lane = Lane {
        xi: o.xi,
        coef: ctx.sys_coef[k],
        inv_len: ctx.inv_len[k],
        bit: (k % 64) as u32,
        delta: o.delta,
        u: std::array::from_fn(|d| ctx.u[d][b.lo..b.hi].as_ptr()),
        s: ctx.s_crit[b.lo..b.hi].as_ptr(),
        pd: ctx.plan.pd[b.lo..b.hi].as_ptr(),
        scale,
        lps,
        // SAFETY: `li + n ≤ flen`: the block lies inside the task's planes.
        f: std::array::from_fn(|d| unsafe { fp[d].add(li) }),
        tmp: None,
    };
    if MODE == SCATTER_ROW {
        let mut ce = [[0.0f64; BLOCK]; D];
        // `tmp[d] + delta + i` is `ce[d][i]`.
        let tmp: [*mut f64; D] =
            std::array::from_fn(|d| ce[d].as_mut_ptr().wrapping_offset(-o.delta));
        let lane = Lane {
            tmp: Some(tmp),
            ..lane
        };
        // SAFETY: every pointer above covers `n` entries (`pdj` n + 8); `ce` was
        // zeroed, so the loop's `ce −= c e` leaves `−c e` there.
        let broken = unsafe { dispatch_scaled::<D, SCATTER_ROW>(&lane, words) };
        for d in 0..D {
            // SAFETY: the later ends `j0 .. j0 + n` lie in the task's chunk (asserted).
            let fjd = unsafe { std::slice::from_raw_parts_mut(fj[d], n) };
            for (x, c) in fjd.iter_mut().zip(&ce[d][..n]) {
                *x += c;
            }
        }
        if broken > 0 {
            record_breaks(ctx, k, b, w, rec);
        }
        return broken;
    }
    // SAFETY: every pointer above covers `n` entries (`pdj` n + 8).
    let broken = unsafe { dispatch_scaled::<D, MODE>(&lane, words) };
    if MODE == SCATTER && broken > 0 {
        record_breaks(ctx, k, b, w, rec);
    }
    broken
}

/// The loop compiled with or without per-bond factors, so that the common uniform
/// case carries no test of them in its body.
///
/// # Safety
/// As [`bond_loop`].
#[target_feature(enable = "avx512f,avx512dq,avx512bw,avx512vl,avx2,fma,popcnt")]
pub(super) unsafe fn dispatch_scaled<const D: usize, const MODE: u8>(
    lane: &Lane<D>,
    words: &mut [u64],
) -> u64 {
    // SAFETY: forwarded.
    unsafe {
        if lane.lps.is_some() && lane.scale.is_some() {
            bond_loop::<D, MODE, true, true>(lane, words)
        } else if lane.lps.is_some() {
            bond_loop::<D, MODE, false, true>(lane, words)
        } else if lane.scale.is_some() {
            bond_loop::<D, MODE, true, false>(lane, words)
        } else {
            bond_loop::<D, MODE, false, false>(lane, words)
        }
    }
}
