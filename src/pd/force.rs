//! The bond-force loop: where every PD bond force is computed.
//!
//! For PD point `i` and each stencil offset `k` with an intact bond to `j = i + δ_k`:
//!
//! ```text
//! e = ξ_k + (u_j − u_i),   s = |e|/|ξ_k| − 1,   F_i += coef_k · s · e/|e|
//! ```
//!
//! with `coef_k = c0 g(|ξ_k|) β_k V_i V_j` (N), so `F` is a nodal force (N). A bond
//! whose stretch exceeds the larger critical stretch of its two ends breaks in the
//! step it is found, and carries no force from then on. Both ends of a PD–PD bond
//! compute the same stretch to the bit (IEEE arithmetic is symmetric under negation),
//! so they break it in the same step without talking to each other.
//!
//! Layout and loop order are chosen for speed (docs/performance.md): it is a gather
//! loop (each node sums its own bonds, so threads never write the same memory and the
//! sum order is fixed: bitwise the same result for any thread count), parallel over
//! lattice rows, and inside a row the offsets are the outer loop and consecutive nodes
//! the inner one, so the inner loop streams contiguous memory and vectorises. It is
//! compiled for AVX-512 and AVX2 as well as the baseline and picked at run time; no
//! FMA contraction happens in any of them, so all three give identical bits.

use super::BondSystem;
use rayon::prelude::*;

/// Nodes per block of the inner loop: the block's forces and bond words stay in L1.
const BLOCK: usize = 256;

/// Splits `planes` (each `slots` long) into rows of `row_len`: `out[r][p]`.
pub(crate) fn row_slices<'a, T>(
    planes: &mut [&'a mut [T]],
    row_len: usize,
) -> Vec<Vec<&'a mut [T]>> {
    let rows = planes.first().map_or(0, |p| p.len().div_ceil(row_len));
    let mut out: Vec<Vec<&'a mut [T]>> = (0..rows)
        .map(|_| Vec::with_capacity(planes.len()))
        .collect();
    for plane in planes.iter_mut() {
        let plane: &'a mut [T] = std::mem::take(plane);
        for (r, chunk) in plane.chunks_mut(row_len).enumerate() {
            out[r].push(chunk);
        }
    }
    out
}

impl<const D: usize> BondSystem<D> {
    /// Writes the bond forces on every PD point to `f` (N), for displacements `u` (m),
    /// breaking the bonds that exceed their critical stretch; every other entry of `f`
    /// is set to zero (each row is cleared by the thread that sweeps it, which saves a
    /// pass over memory). Returns the number of (node, offset) bonds broken.
    pub fn set_forces(&mut self, u: &[Vec<f64>; D], f: &mut [Vec<f64>; D]) -> u64 {
        let row_len = self.row_len;
        let slots = self.state.slots;
        let planes = self.state.planes;
        // Sweep groups of whole rows, at least one block long: in 3D a padded row is
        // only ~60 slots, too short a loop to amortise each offset's set-up. Within a
        // group the sweep covers its first to its last PD point; halo and FEM slots in
        // between have no bond bits, so they add exact zeros.
        let group = BLOCK.div_ceil(row_len).max(1);
        let group_len = group * row_len;
        let mut fp: Vec<&mut [f64]> = f.iter_mut().map(|v| v.as_mut_slice()).collect();
        let f_rows = row_slices(&mut fp, group_len);
        let mut wp: Vec<&mut [u64]> = self.state.words.chunks_mut(slots).collect();
        let w_rows = row_slices(&mut wp, group_len);
        let ctx = Ctx {
            sys_coef: &self.coef,
            inv_len: &self.inv_len,
            offsets: &self.stencil.offsets,
            s_crit: &self.s_crit,
            u,
            planes,
            scale: self.bond_scale.as_deref(),
            slots,
        };
        let runs = &self.runs;
        f_rows
            .into_par_iter()
            .zip(w_rows.into_par_iter())
            .enumerate()
            .map(|(g, (mut fr, mut wr))| {
                for plane in fr.iter_mut() {
                    plane.fill(0.0);
                }
                let base = g * group_len;
                let rows = &runs[g * group..((g + 1) * group).min(runs.len())];
                let (Some(a), Some(b)) = (
                    rows.iter().flatten().map(|r| r.0).min(),
                    rows.iter().flatten().map(|r| r.1).max(),
                ) else {
                    return 0;
                };
                let mut broken = 0;
                let mut lo = a;
                while lo < b {
                    let hi = (lo + BLOCK).min(b);
                    broken += sweep(&ctx, lo, hi, base, &mut fr, &mut wr);
                    lo = hi;
                }
                broken
            })
            .sum()
    }

    /// Adds the *linearised* bond forces `−K u` (N) about the reference configuration,
    /// for the intact bonds, breaking none: `F_i += Σ_k (coef_k/|ξ_k|) (n_k·(u_j−u_i)) n_k`.
    /// This is the operator that the static solvers factor or iterate on.
    pub fn add_linear_forces(&self, u: &[Vec<f64>; D], f: &mut [Vec<f64>; D]) {
        let row_len = self.row_len;
        let mut fp: Vec<&mut [f64]> = f.iter_mut().map(|v| v.as_mut_slice()).collect();
        let f_rows = row_slices(&mut fp, row_len);
        let runs = &self.runs;
        let st = &self.state;
        f_rows
            .into_par_iter()
            .enumerate()
            .filter(|(r, _)| !runs[*r].is_empty())
            .for_each(|(r, mut fr)| {
                let base = r * row_len;
                for &(a, b) in &runs[r] {
                    for (k, o) in self.stencil.offsets.iter().enumerate() {
                        let scale = self
                            .bond_scale
                            .as_ref()
                            .map(|s| &s[k * st.slots..(k + 1) * st.slots]);
                        let stiff = self.coef[k] * self.inv_len[k];
                        let n: [f64; D] = std::array::from_fn(|d| o.xi[d] * self.inv_len[k]);
                        let (plane, bit) = (k / 64, k % 64);
                        let words = &st.words[plane * st.slots + a..plane * st.slots + b];
                        for (i, w) in (a..b).zip(words) {
                            if (w >> bit) & 1 == 0 {
                                continue;
                            }
                            let j = (i as isize + o.delta) as usize;
                            let mut proj = 0.0;
                            for d in 0..D {
                                proj += n[d] * (u[d][j] - u[d][i]);
                            }
                            let g = scale.map_or(1.0, |s| s[i]);
                            for d in 0..D {
                                fr[d][i - base] += g * stiff * proj * n[d];
                            }
                        }
                    }
                }
            });
    }
}

struct Ctx<'a, const D: usize> {
    sys_coef: &'a [f64],
    inv_len: &'a [f64],
    offsets: &'a [crate::lattice::Offset<D>],
    s_crit: &'a [f64],
    u: &'a [Vec<f64>; D],
    planes: usize,
    scale: Option<&'a [f64]>,
    slots: usize,
}

fn sweep<const D: usize>(
    ctx: &Ctx<'_, D>,
    lo: usize,
    hi: usize,
    base: usize,
    f: &mut [&mut [f64]],
    w: &mut [&mut [u64]],
) -> u64 {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU supports the features the function was compiled for.
            return unsafe { sweep_avx512(ctx, lo, hi, base, f, w) };
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: as above.
            return unsafe { sweep_avx2(ctx, lo, hi, base, f, w) };
        }
    }
    sweep_body(ctx, lo, hi, base, f, w)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512dq,avx512vl,avx2")]
unsafe fn sweep_avx512<const D: usize>(
    ctx: &Ctx<'_, D>,
    lo: usize,
    hi: usize,
    base: usize,
    f: &mut [&mut [f64]],
    w: &mut [&mut [u64]],
) -> u64 {
    let n = hi - lo;
    let (l0, l1) = (lo - base, hi - base);
    let mut broken = 0u64;
    let mut fb: [&mut [f64]; D] = {
        let mut it = f.iter_mut();
        std::array::from_fn(|_| &mut it.next().expect("one force plane per axis")[l0..l1])
    };
    for plane in 0..ctx.planes {
        let words = &mut w[plane][l0..l1];
        let k0 = plane * 64;
        let k1 = (k0 + 64).min(ctx.offsets.len());
        for k in k0..k1 {
            let o = &ctx.offsets[k];
            let j0 = (lo as isize + o.delta) as usize;
            let scale = ctx
                .scale
                .map(|sc| &sc[k * ctx.slots + lo..k * ctx.slots + hi]);
            // SAFETY: every slice below is `n` long (j0 + n stays inside the padded
            // grid: the halo is wider than the stencil); the CPU has AVX-512F.
            broken += unsafe {
                avx512::bond_loop::<D>(
                    &o.xi,
                    ctx.sys_coef[k],
                    ctx.inv_len[k],
                    (k - k0) as u32,
                    std::array::from_fn(|d| &ctx.u[d][lo..hi]),
                    std::array::from_fn(|d| &ctx.u[d][j0..j0 + n]),
                    &ctx.s_crit[lo..hi],
                    &ctx.s_crit[j0..j0 + n],
                    scale,
                    words,
                    &mut fb,
                )
            };
        }
    }
    broken
}

/// The AVX-512 inner loop. Instead of `sqrt` and a division it takes
/// `y ≈ 1/√r²` from `vrsqrt14pd` and two Newton steps (relative error below one ulp),
/// then `r = r² y`, `s = r/|ξ| − 1` and the force factor `coef · s · y`. The divider
/// is the bottleneck of the portable loop; this one has none. Both ends of a bond
/// still compute the same stretch to the bit (`r²` is the same for `e` and `−e`),
/// and every thread runs the same instructions, so results stay independent of the
/// thread count; they differ from the portable loop's in the last bits.
#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::*;

    #[target_feature(enable = "avx512f,avx512dq")]
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn bond_loop<const D: usize>(
        xi: &[f64; D],
        coef: f64,
        inv_len: f64,
        bit: u32,
        ui: [&[f64]; D],
        uj: [&[f64]; D],
        si: &[f64],
        sj: &[f64],
        scale: Option<&[f64]>,
        words: &mut [u64],
        f: &mut [&mut [f64]; D],
    ) -> u64 {
        let n = words.len();
        let vxi: [__m512d; D] = std::array::from_fn(|d| _mm512_set1_pd(xi[d]));
        let vcoef = _mm512_set1_pd(coef);
        let vinv = _mm512_set1_pd(inv_len);
        let one = _mm512_set1_pd(1.0);
        let half = _mm512_set1_pd(0.5);
        let three_halves = _mm512_set1_pd(1.5);
        let vbit = _mm512_set1_epi64((1u64 << bit) as i64);
        let mut broken = 0u64;
        let mut i = 0;
        while i < n {
            let m: __mmask8 = if n - i >= 8 {
                0xff
            } else {
                ((1u32 << (n - i)) - 1) as __mmask8
            };
            let mut e: [__m512d; D] = [_mm512_setzero_pd(); D];
            let mut r2 = _mm512_setzero_pd();
            for d in 0..D {
                let a = _mm512_maskz_loadu_pd(m, uj[d].as_ptr().add(i));
                let b = _mm512_maskz_loadu_pd(m, ui[d].as_ptr().add(i));
                e[d] = _mm512_add_pd(vxi[d], _mm512_sub_pd(a, b));
                r2 = _mm512_add_pd(r2, _mm512_mul_pd(e[d], e[d]));
            }
            let mut y = _mm512_rsqrt14_pd(r2);
            for _ in 0..2 {
                // y ← y (3/2 − ½ r² y²)
                let t = _mm512_mul_pd(_mm512_mul_pd(half, r2), _mm512_mul_pd(y, y));
                y = _mm512_mul_pd(y, _mm512_sub_pd(three_halves, t));
            }
            let r = _mm512_mul_pd(r2, y);
            let s = _mm512_sub_pd(_mm512_mul_pd(r, vinv), one);
            let wv = _mm512_maskz_loadu_epi64(m, words.as_ptr().add(i) as *const i64);
            let alive = _mm512_mask_test_epi64_mask(m, wv, vbit);
            let crit = _mm512_max_pd(
                _mm512_maskz_loadu_pd(m, si.as_ptr().add(i)),
                _mm512_maskz_loadu_pd(m, sj.as_ptr().add(i)),
            );
            let breaks = _mm512_mask_cmp_pd_mask::<_CMP_GT_OQ>(alive, s, crit);
            let wv = _mm512_mask_andnot_epi64(wv, breaks, vbit, wv);
            _mm512_mask_storeu_epi64(words.as_mut_ptr().add(i) as *mut i64, m, wv);
            broken += breaks.count_ones() as u64;
            let keep = alive & !breaks;
            let mut c = _mm512_maskz_mul_pd(keep, _mm512_mul_pd(vcoef, s), y);
            if let Some(sc) = scale {
                c = _mm512_mul_pd(c, _mm512_maskz_loadu_pd(m, sc.as_ptr().add(i)));
            }
            for d in 0..D {
                let p = f[d].as_mut_ptr().add(i);
                let acc = _mm512_add_pd(_mm512_maskz_loadu_pd(m, p), _mm512_mul_pd(c, e[d]));
                _mm512_mask_storeu_pd(p, m, acc);
            }
            i += 8;
        }
        broken
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn sweep_avx2<const D: usize>(
    ctx: &Ctx<'_, D>,
    lo: usize,
    hi: usize,
    base: usize,
    f: &mut [&mut [f64]],
    w: &mut [&mut [u64]],
) -> u64 {
    sweep_body(ctx, lo, hi, base, f, w)
}

/// One block `[lo, hi)` of consecutive PD points in one row.
#[inline(always)]
fn sweep_body<const D: usize>(
    ctx: &Ctx<'_, D>,
    lo: usize,
    hi: usize,
    base: usize,
    f: &mut [&mut [f64]],
    w: &mut [&mut [u64]],
) -> u64 {
    let n = hi - lo;
    let (l0, l1) = (lo - base, hi - base);
    let si = &ctx.s_crit[lo..hi];
    let mut broken = 0u64;
    let mut fb: [&mut [f64]; D] = {
        let mut it = f.iter_mut();
        std::array::from_fn(|_| &mut it.next().expect("one force plane per axis")[l0..l1])
    };
    let ui: [&[f64]; D] = std::array::from_fn(|d| &ctx.u[d][lo..hi]);
    for plane in 0..ctx.planes {
        let words = &mut w[plane][l0..l1];
        let k0 = plane * 64;
        let k1 = (k0 + 64).min(ctx.offsets.len());
        for k in k0..k1 {
            let o = &ctx.offsets[k];
            let bit = (k - k0) as u32;
            let coef = ctx.sys_coef[k];
            let inv_len = ctx.inv_len[k];
            let j0 = (lo as isize + o.delta) as usize;
            let uj: [&[f64]; D] = std::array::from_fn(|d| &ctx.u[d][j0..j0 + n]);
            let sj = &ctx.s_crit[j0..j0 + n];
            broken += match ctx.scale {
                None => bond_loop::<D, _>(
                    &o.xi, coef, inv_len, bit, &ui, &uj, si, sj, words, &mut fb, Uniform,
                ),
                Some(sc) => {
                    let row = &sc[k * ctx.slots + lo..k * ctx.slots + hi];
                    bond_loop::<D, _>(
                        &o.xi,
                        coef,
                        inv_len,
                        bit,
                        &ui,
                        &uj,
                        si,
                        sj,
                        words,
                        &mut fb,
                        PerBond(row),
                    )
                }
            };
        }
    }
    broken
}

/// Per-bond factor on the micromodulus, resolved at compile time so the uniform case
/// costs nothing.
trait BondScale: Copy {
    fn at(&self, i: usize) -> f64;
}

#[derive(Clone, Copy)]
struct Uniform;

impl BondScale for Uniform {
    #[inline(always)]
    fn at(&self, _: usize) -> f64 {
        1.0
    }
}

#[derive(Clone, Copy)]
struct PerBond<'a>(&'a [f64]);

impl BondScale for PerBond<'_> {
    #[inline(always)]
    fn at(&self, i: usize) -> f64 {
        self.0[i]
    }
}

/// The innermost loop: one offset, `n` consecutive nodes. Branch-free so that it
/// vectorises across nodes.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn bond_loop<const D: usize, S: BondScale>(
    xi: &[f64; D],
    coef: f64,
    inv_len: f64,
    bit: u32,
    ui: &[&[f64]; D],
    uj: &[&[f64]; D],
    si: &[f64],
    sj: &[f64],
    words: &mut [u64],
    f: &mut [&mut [f64]; D],
    scale: S,
) -> u64 {
    let n = words.len();
    let si = &si[..n];
    let sj = &sj[..n];
    let ui: [&[f64]; D] = std::array::from_fn(|d| &ui[d][..n]);
    let uj: [&[f64]; D] = std::array::from_fn(|d| &uj[d][..n]);
    let mut broken = 0u64;
    for d in 0..D {
        assert!(f[d].len() >= n);
    }
    for i in 0..n {
        let mut e = [0.0f64; D];
        let mut r2 = 0.0;
        for d in 0..D {
            e[d] = xi[d] + (uj[d][i] - ui[d][i]);
            r2 += e[d] * e[d];
        }
        let r = r2.sqrt();
        let s = r * inv_len - 1.0;
        let word = words[i];
        let alive = (word >> bit) & 1 == 1;
        let crit = if si[i] > sj[i] { si[i] } else { sj[i] };
        let breaks = alive & (s > crit);
        words[i] = word & !((breaks as u64) << bit);
        broken += breaks as u64;
        let c = if alive & !breaks {
            coef * scale.at(i) * s / r
        } else {
            0.0
        };
        for d in 0..D {
            f[d][i] += c * e[d];
        }
    }
    broken
}
