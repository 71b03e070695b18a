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
//! Layout and loop order are chosen for speed (docs/notes/2026-12-performance.md). Each PD–PD bond
//! across rows is evaluated once, at its earlier end in lattice order, and its force is
//! applied to both ends (Newton's third law halves the arithmetic). Bonds along a row
//! are evaluated from both ends instead: a vector of consecutive nodes would otherwise
//! write the vector it reads. Threads never write the same memory and the sum order
//! is fixed by the lattice alone, so the result is bitwise the same for any thread
//! count: the lattice is cut into slabs of rows at least one horizon thick, the even
//! slabs are swept in parallel, then the odd ones; a slab's bonds reach no further
//! than the next slab. Inside a slab the offsets are the outer loop and consecutive
//! nodes the inner one, so the inner loop streams contiguous memory and vectorises. It
//! is compiled for AVX-512 and AVX2 as well as the baseline; the model carries which
//! one runs (crate::numeric::simd).
//!
//! Here: the bond loop of a run (`set_forces*`), its blocks and the portable kernel.
//! Beside it, in `force/`: the sweep plan (`plan.rs`), the paired gather for exactly
//! symmetric sums (`paired.rs`), the linearised forces of the static solvers
//! (`linear.rs`) and the hand-written AVX-512 kernel (`avx512.rs`).

use super::BondSystem;
use crate::lattice::{row_slices, Grid, Layout, Offset, PencilRows, Stencil};
use crate::numeric::simd::{isa_forms, Isa};
use rayon::prelude::*;

#[cfg(target_arch = "x86_64")]
pub(crate) mod avx512;
mod linear;
mod paired;
mod plan;

#[cfg(target_arch = "x86_64")]
use avx512::sweep_avx512;
pub(crate) use plan::{layout_of, SweepPlan};

/// Nodes per block of the inner loop: the block's forces and bond words stay in L1.
const BLOCK: usize = 256;

/// Smallest slab (slots): enough work per parallel task to amortise its scheduling.
const MIN_SLAB: usize = 4096;

/// What the inner loop does with one offset: evaluate at the earlier end of each bond
/// and apply to both ends, the later end written as the loop goes.
const SCATTER: u8 = 1;
/// The same, for an offset along the row: the later ends are written after the loop,
/// because a vector of them overlaps the vector of earlier ends that the loop reads.
const SCATTER_ROW: u8 = 3;
/// Evaluate only the bonds whose other end is not a PD point.
const BEHIND: u8 = 2;

impl<const D: usize> BondSystem<D> {
    /// Writes the bond forces on every PD point to `f` (N), for displacements `u` (m),
    /// breaking the bonds that exceed their critical stretch; every other entry of `f`
    /// is set to zero (each slab is cleared by the thread that sweeps it first, which
    /// saves a pass over memory). Returns the number of (node, offset) bonds broken.
    ///
    /// With [`BondSystem::symmetric_sums`] set it takes the paired gather instead
    /// ([`BondSystem::set_forces_paired`]): slower, and exactly point-symmetric.
    pub fn set_forces(&mut self, u: &[Vec<f64>; D], f: &mut [Vec<f64>; D]) -> u64 {
        self.set_forces_with(u, f, None, true)
    }

    /// [`Self::set_forces`] into planes that the caller has zeroed at every node (PD
    /// point or FEM node): the sweep skips clearing the rest, the empty slots of a
    /// graded model that would otherwise cost more than its few nodes. The forces at
    /// the nodes are the same bits; empty slots keep what they held.
    pub fn set_forces_zeroed(&mut self, u: &[Vec<f64>; D], f: &mut [Vec<f64>; D]) -> u64 {
        self.set_forces_with(u, f, None, false)
    }

    /// [`Self::set_forces`] for an LPS model (pd::lps): each bond's force gains the
    /// dilatation term `force_coef_k (q_i + q_j)` (N) along the deformed bond, with `q`
    /// the points' dilatations over their weighted volumes, and its pair term the
    /// factor `g_i + g_j` of [`BondSystem::pair_factor`]. The same loop, the same
    /// slabs and order: the extra term costs four loads and two multiply-adds a bond.
    pub fn set_forces_lps(
        &mut self,
        u: &[Vec<f64>; D],
        f: &mut [Vec<f64>; D],
        q: &[f64],
        force_coef: &[f64],
    ) -> u64 {
        self.set_forces_with(u, f, Some((q, force_coef)), true)
    }

    /// The sweep; `clear`: zero the planes first (false: the caller zeroed them at
    /// every node).
    fn set_forces_with(
        &mut self,
        u: &[Vec<f64>; D],
        f: &mut [Vec<f64>; D],
        lps: Option<(&[f64], &[f64])>,
        clear: bool,
    ) -> u64 {
        if self.symmetric_sums {
            return self.paired(u, f, lps, clear);
        }
        let slots = self.state.slots;
        // Points off their cell centres: the loop sweeps u + p (pd::irregular).
        let shifted = self.shifted(u);
        let u = shifted.as_ref().unwrap_or(u);
        let plan = &self.plan;
        let (slab, group) = (plan.slab, plan.group);
        let group_len = group * self.row_len;
        let ctx = Ctx {
            isa: self.isa,
            sys_coef: &self.coef,
            inv_len: &self.inv_len,
            offsets: &self.stencil.offsets,
            s_crit: &self.s_crit,
            u,
            plan,
            scale: self.bond_scale.as_deref(),
            bond_inv_len: self.irregular.as_ref().map(|ir| &ir.inv_len[..]),
            lps: lps.map(|(q, fc)| {
                let g = self
                    .pair_factor
                    .as_deref()
                    .expect("an LPS model has pair factors");
                (g, q, fc)
            }),
            slots,
        };
        let runs = &self.runs;
        let window = self.window;
        let mut broken = 0;
        let mut ahead_breaks = Vec::new();
        // Phase 0 sweeps the even slabs, phase 1 the odd ones; a task owns its slab and
        // the next one, which is all its bonds reach.
        for phase in 0..2 {
            let off = (phase * slab).min(slots);
            let mut fp: Vec<&mut [f64]> = f.iter_mut().map(|v| &mut v[off..]).collect();
            let f_pairs = row_slices(&mut fp, 2 * slab);
            let mut wp: Vec<&mut [u64]> = self
                .state
                .words
                .chunks_mut(slots)
                .map(|p| &mut p[off..])
                .collect();
            let w_pairs = row_slices(&mut wp, 2 * slab);
            let out: Vec<(u64, Breaks)> = f_pairs
                .into_par_iter()
                .zip(w_pairs.into_par_iter())
                .enumerate()
                .map(|(c, (mut fr, mut wr))| {
                    let index = 2 * c + phase;
                    let (mut from, mut previous) = (0, false);
                    if let Some(w) = window {
                        if index + 1 < w.first_slab || index >= w.end_slab {
                            return (0, Vec::new());
                        }
                        if index + 1 == w.first_slab {
                            from = w.from_slot;
                            previous = true;
                        }
                    }
                    if phase == 0 && clear {
                        match window.and_then(|w| w.rows) {
                            None => {
                                for plane in fr.iter_mut() {
                                    plane.fill(0.0);
                                }
                            }
                            // A pencil clears its rows only: the other pencils' rows of
                            // its slabs are pages it never writes.
                            Some(PencilRows {
                                per_plane,
                                read: (first, end),
                                ..
                            }) => {
                                let row0 = (off + c * 2 * slab) / self.row_len;
                                for plane in fr.iter_mut() {
                                    for (r, row) in plane.chunks_mut(self.row_len).enumerate() {
                                        if (first..end).contains(&((row0 + r) % per_plane)) {
                                            row.fill(0.0);
                                        }
                                    }
                                }
                            }
                        }
                    }
                    let base = off + c * 2 * slab;
                    let end = (base + slab).min(slots);
                    // In the previous slab's groups and in a pencil's, a block is cut down,
                    // offset by offset, to the slots whose bonds reach the part's own.
                    let own = window.and_then(|w| {
                        (previous || w.rows.is_some()).then_some(Own {
                            from: w.first_slab * slab,
                            to: (w.end_slab * slab).min(slots),
                            rows: w.rows.map(|r| (self.row_len, r.per_plane, r.own)),
                        })
                    });
                    let (mut n, mut rec) = (0, Vec::new());
                    for g in (base.max(from) / group_len)..end.div_ceil(group_len) {
                        let rows = g * group..((g + 1) * group).min(runs.len());
                        // Rows the part does not hold have no bonds: nothing to sweep.
                        if runs[rows.clone()].iter().all(|r| r.is_empty()) {
                            continue;
                        }
                        let Some((a, b)) = plan.spans[g] else {
                            continue;
                        };
                        // The group's span, then the backward pass's runs, in blocks.
                        // Backward bonds add to their own end only: none of the
                        // previous slab's are needed again.
                        let behind = if !previous {
                            &plan.behind_runs[rows]
                        } else {
                            &plan.behind_runs[0..0]
                        };
                        let spans = std::iter::once(((a, b), false))
                            .chain(behind.iter().flatten().map(|&r| (r, true)));
                        for ((start, end), behind) in spans {
                            let mut lo = start;
                            while lo < end {
                                let hi = (lo + BLOCK).min(end);
                                let blk = Block {
                                    lo,
                                    hi,
                                    base,
                                    behind,
                                    own,
                                    here: own.and_then(|o| o.hull(lo, hi)),
                                };
                                n += sweep(&ctx, blk, &mut fr, &mut wr, &mut rec);
                                lo = hi;
                            }
                        }
                    }
                    (n, rec)
                })
                .collect();
            for (n, rec) in out {
                broken += n;
                ahead_breaks.extend(rec);
            }
        }
        if let (Some(sh), Some(ir)) = (shifted, self.irregular.as_mut()) {
            ir.shifted = sh;
        }
        // A bond broken at its earlier end: clear it at the later end too.
        for code in ahead_breaks {
            let (i, k) = ((code >> 16) as usize, (code & 0xffff) as usize);
            let j = (i as isize + self.stencil.offsets[k].delta) as usize;
            let kb = self.plan.opposite[k];
            if self.state.intact(j, kb) {
                self.state.set(j, kb, false);
                broken += 1;
            }
        }
        broken
    }

    /// `u + p` for points off their cell centres (p: their offsets), in the system's
    /// scratch planes, which the caller hands back; `None` on the regular lattice.
    fn shifted(&mut self, u: &[Vec<f64>; D]) -> Option<[Vec<f64>; D]> {
        let slots = self.state.slots;
        let ir = self.irregular.as_mut()?;
        let mut sh = std::mem::replace(&mut ir.shifted, std::array::from_fn(|_| Vec::new()));
        for d in 0..D {
            sh[d].resize(slots, 0.0);
            sh[d]
                .par_iter_mut()
                .zip(&u[d])
                .zip(&ir.shift[d])
                .with_min_len(MIN_SLAB)
                .for_each(|((s, u), p)| *s = u + p);
        }
        Some(sh)
    }

    /// The slots whose forces this system computes: its own slabs' in a distributed
    /// run ([`SweepWindow`]), every slot otherwise.
    pub fn own_slots(&self) -> std::ops::Range<usize> {
        let slots = self.state.slots;
        self.window.map_or(0..slots, |w| {
            (w.first_slab * self.plan.slab).min(slots)..(w.end_slab * self.plan.slab).min(slots)
        })
    }
}

struct Ctx<'a, const D: usize> {
    sys_coef: &'a [f64],
    inv_len: &'a [f64],
    offsets: &'a [Offset<D>],
    s_crit: &'a [f64],
    u: &'a [Vec<f64>; D],
    plan: &'a SweepPlan,
    scale: Option<&'a [f64]>,
    /// Points off their cell centres: per-bond `1/|ξ|`, offset-major (pd::irregular).
    bond_inv_len: Option<&'a [f64]>,
    /// LPS: per-slot pair factors, per-slot dilatations q, per-offset force coefficients.
    lps: Option<(&'a [f64], &'a [f64], &'a [f64])>,
    slots: usize,
    isa: Isa,
}

/// A block `[lo, hi)` of slots within one group of rows; `base` is the first slot of
/// the force and word chunks the block's task owns; `behind` marks a block of the
/// backward pass (PD points next to an earlier non-PD node), which runs only the
/// backward offsets.
#[derive(Clone, Copy)]
struct Block {
    lo: usize,
    hi: usize,
    base: usize,
    behind: bool,
    /// In a distributed run, where the block holds slots the part does not own: which
    /// slots it owns. `None`: every slot's bonds are needed.
    own: Option<Own>,
    /// With `own`: the first and one past the last of the block's own slots.
    here: Option<(usize, usize)>,
}

/// The slots a distributed part owns: those in `[from, to)` and, in a pencil split, in
/// its own rows of each plane (`(slots per row, rows per plane, (first, end))`).
#[derive(Clone, Copy)]
struct Own {
    from: usize,
    to: usize,
    rows: Option<(usize, usize, (usize, usize))>,
}

/// The vector loops' lanes: a trimmed block starts a whole number of lanes after the
/// block's start, so that every slot falls in the same lane group, and takes the same
/// instructions in the same order, as in the whole block.
const LANES: usize = 8;

impl Own {
    /// The first own slot in `[s, e)` and one past the last, if there is one.
    #[inline]
    fn hull(&self, s: usize, e: usize) -> Option<(usize, usize)> {
        let (s, e) = (s.max(self.from), e.min(self.to));
        if s >= e {
            return None;
        }
        let Some((row_len, per_plane, (first, end))) = self.rows else {
            return Some((s, e));
        };
        let own = |r: &usize| (first..end).contains(&(r % per_plane));
        let rows = s / row_len..=(e - 1) / row_len;
        let a = rows.clone().find(own)?;
        let b = rows.rev().find(own)?;
        Some((s.max(a * row_len), e.min((b + 1) * row_len)))
    }
}

impl Block {
    /// The part of this block an offset has to sweep: the slots that are the part's own
    /// or, when the offset adds to its later end too (`ahead` = `Some(δ)`, δ > 0 slots),
    /// whose later end is. Every own slot's bonds are kept and stay in the order they
    /// have in the whole block, so the part's forces and breaks are the same bits;
    /// `None` when the offset reaches none of them.
    #[inline(always)]
    fn trim(&self, ahead: Option<isize>) -> Option<Block> {
        let Some(own) = self.own else {
            return Some(*self);
        };
        let here = self.here;
        if here == Some((self.lo, self.hi)) {
            return Some(*self);
        }
        let there = ahead.and_then(|d| {
            let d = d as usize;
            own.hull(self.lo + d, self.hi + d)
                .map(|(a, b)| (a - d, b - d))
        });
        let (a, b) = match (here, there) {
            (Some((a, b)), Some((c, e))) => (a.min(c), b.max(e)),
            (Some(h), None) | (None, Some(h)) => h,
            (None, None) => return None,
        };
        Some(Block {
            lo: self.lo + (a - self.lo) / LANES * LANES,
            hi: b,
            ..*self
        })
    }
}

/// Breaks found at the earlier end of a bond: `slot << 16 | offset`, 8 bytes each, since
/// a fragmenting body can break millions in one step.
type Breaks = Vec<u64>;

isa_forms! {
    /// One block's bonds in the form the model's [`Isa`] names.
    fn sweep<const D: usize>(
        ctx: &Ctx<'_, D>,
        b: Block,
        f: &mut [&mut [f64]],
        w: &mut [&mut [u64]],
        rec: &mut Breaks,
    ) -> u64;
    isa: ctx.isa, avx512: sweep_avx512;
    // The portable sweep of one block: the same three passes as the AVX-512 one.
    {
        let plan = ctx.plan;
        let mut broken = 0;
        // One buffer for the later ends' forces, reused by every offset: each overwrites the
        // entries it reads (zeroing 6 KiB per offset cost a sixth of the sweep).
        let mut ce = [[0.0f64; BLOCK]; D];
        if b.behind {
            // Backward bonds add to their own end only.
            if let Some(b) = b.trim(None) {
                for &k in &plan.behind {
                    broken += offset_portable::<D, BEHIND>(ctx, k, b, f, w, &mut ce, rec);
                }
            }
            return broken;
        }
        for &k in &plan.along {
            if let Some(b) = b.trim(Some(ctx.offsets[k].delta)) {
                broken += offset_portable::<D, SCATTER_ROW>(ctx, k, b, f, w, &mut ce, rec);
            }
        }
        for &k in &plan.ahead {
            if let Some(b) = b.trim(Some(ctx.offsets[k].delta)) {
                broken += offset_portable::<D, SCATTER>(ctx, k, b, f, w, &mut ce, rec);
            }
        }
        broken
    }
}

/// Records the bonds of offset `k` in block `b` that the loop has just broken at their
/// earlier end: those still intact at their later end. Called only when the
/// loop broke some, so that the vector loop itself makes no calls (every vector
/// register would be spilled around one).
#[cold]
fn record_breaks<const D: usize>(
    ctx: &Ctx<'_, D>,
    k: usize,
    b: Block,
    w: &[&mut [u64]],
    rec: &mut Breaks,
) {
    let delta = ctx.offsets[k].delta;
    let kb = ctx.plan.opposite[k];
    for i in b.lo..b.hi {
        let j = (i as isize + delta) as usize;
        // Both ends PD points: the block also spans FEM and halo slots, which have no
        // bits of their own.
        if ctx.plan.pd[i] != 0
            && ctx.plan.pd[j] != 0
            && (w[k / 64][i - b.base] >> (k % 64)) & 1 == 0
            && (w[kb / 64][j - b.base] >> (kb % 64)) & 1 == 1
        {
            rec.push(((i as u64) << 16) | k as u64);
        }
    }
}

#[inline(always)]
fn offset_portable<const D: usize, const MODE: u8>(
    ctx: &Ctx<'_, D>,
    k: usize,
    b: Block,
    f: &mut [&mut [f64]],
    w: &mut [&mut [u64]],
    ce: &mut [[f64; BLOCK]; D],
    rec: &mut Breaks,
) -> u64 {
    let n = b.hi - b.lo;
    let o = &ctx.offsets[k];
    let j0 = (b.lo as isize + o.delta) as usize;
    let li = b.lo - b.base;
    let words = &mut w[k / 64][li..li + n];
    let ui: [&[f64]; D] = std::array::from_fn(|d| &ctx.u[d][b.lo..b.hi]);
    let uj: [&[f64]; D] = std::array::from_fn(|d| &ctx.u[d][j0..j0 + n]);
    let lane = Portable {
        xi: &o.xi,
        coef: ctx.sys_coef[k],
        inv_len: ctx.inv_len[k],
        bit: (k % 64) as u32,
        ui: &ui,
        uj: &uj,
        si: &ctx.s_crit[b.lo..b.hi],
        sj: &ctx.s_crit[j0..j0 + n],
        pdj: &ctx.plan.pd[j0..j0 + n],
    };
    let lps = ctx.lps.map(|(g, q, fc)| LpsScale {
        gi: &g[b.lo..b.hi],
        gj: &g[j0..j0 + n],
        qi: &q[b.lo..b.hi],
        qj: &q[j0..j0 + n],
        fc: fc[k],
        sc: ctx
            .scale
            .map(|sc| &sc[k * ctx.slots + b.lo..k * ctx.slots + b.hi]),
    });
    let broken = {
        let mut fi: [&mut [f64]; D] = {
            let mut it = f.iter_mut();
            std::array::from_fn(|_| &mut it.next().expect("one force plane per axis")[li..li + n])
        };
        match (ctx.scale, lps) {
            (_, Some(ls)) => bond_loop::<D, _, MODE>(&lane, words, &mut fi, ce, ls),
            (Some(sc), None) if ctx.bond_inv_len.is_some() => {
                let at = k * ctx.slots + b.lo..k * ctx.slots + b.hi;
                let inv = ctx.bond_inv_len.expect("checked in the guard");
                let bonds = IrregularBonds {
                    scale: &sc[at.clone()],
                    inv_len: &inv[at],
                };
                bond_loop::<D, _, MODE>(&lane, words, &mut fi, ce, bonds)
            }
            (None, None) => bond_loop::<D, _, MODE>(&lane, words, &mut fi, ce, Uniform),
            (Some(sc), None) => {
                let row = &sc[k * ctx.slots + b.lo..k * ctx.slots + b.hi];
                bond_loop::<D, _, MODE>(&lane, words, &mut fi, ce, PerBond(row))
            }
        }
    };
    if MODE != BEHIND && broken > 0 {
        record_breaks(ctx, k, b, w, rec);
    }
    if MODE != BEHIND {
        let lj = j0 - b.base;
        for (d, fd) in f.iter_mut().enumerate().take(D) {
            for ((x, &c), &p) in fd[lj..lj + n].iter_mut().zip(&ce[d][..n]).zip(lane.pdj) {
                if p != 0 {
                    *x -= c;
                }
            }
        }
    }
    broken
}

/// One offset's constants and the block's slices (each `n` long).
struct Portable<'a, const D: usize> {
    xi: &'a [f64; D],
    coef: f64,
    inv_len: f64,
    bit: u32,
    ui: &'a [&'a [f64]; D],
    uj: &'a [&'a [f64]; D],
    si: &'a [f64],
    sj: &'a [f64],
    pdj: &'a [u8],
}

/// Per-bond factor on the micromodulus, resolved at compile time so the uniform case
/// costs nothing.
trait BondScale: Copy {
    /// Whether [`Self::extra`] is there at all (resolved at compile time).
    const EXTRA: bool = false;
    fn at(&self, i: usize) -> f64;
    /// A force (N) added to `coef · at(i) · s` before the division by `|ξ + η|`.
    fn extra(&self, _i: usize) -> f64 {
        0.0
    }
    /// Whether each bond has its own length ([`Self::inv_len`]; resolved at compile
    /// time, so the regular lattice's loop is unchanged).
    const PER_BOND_LENGTH: bool = false;
    /// `1/|ξ|` (1/m) of bond `i` of the run, where [`Self::PER_BOND_LENGTH`].
    fn inv_len(&self, _i: usize) -> f64 {
        0.0
    }
}

/// The bonds of one offset between points off their cell centres: a weight and a
/// length per bond (pd::irregular).
#[derive(Clone, Copy)]
struct IrregularBonds<'a> {
    scale: &'a [f64],
    inv_len: &'a [f64],
}

impl BondScale for IrregularBonds<'_> {
    const PER_BOND_LENGTH: bool = true;
    #[inline(always)]
    fn at(&self, i: usize) -> f64 {
        self.scale[i]
    }
    #[inline(always)]
    fn inv_len(&self, i: usize) -> f64 {
        self.inv_len[i]
    }
}

/// The LPS terms of the bonds of one offset over a block (see
/// [`BondSystem::set_forces_lps`]).
#[derive(Clone, Copy)]
struct LpsScale<'a> {
    gi: &'a [f64],
    gj: &'a [f64],
    qi: &'a [f64],
    qj: &'a [f64],
    fc: f64,
    /// The surface correction's per-bond factors, on both terms.
    sc: Option<&'a [f64]>,
}

impl BondScale for LpsScale<'_> {
    const EXTRA: bool = true;
    #[inline(always)]
    fn at(&self, i: usize) -> f64 {
        let g = self.gi[i] + self.gj[i];
        self.sc.map_or(g, |s| g * s[i])
    }
    #[inline(always)]
    fn extra(&self, i: usize) -> f64 {
        let x = self.fc * (self.qi[i] + self.qj[i]);
        self.sc.map_or(x, |s| x * s[i])
    }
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

/// The portable innermost loop: one offset, `n` consecutive nodes; adds the kept
/// bonds' forces to `f` and, for a scatter, leaves them in `ce` for the later ends.
#[inline(always)]
fn bond_loop<const D: usize, S: BondScale, const MODE: u8>(
    l: &Portable<'_, D>,
    words: &mut [u64],
    f: &mut [&mut [f64]; D],
    ce: &mut [[f64; BLOCK]; D],
    scale: S,
) -> u64 {
    let n = words.len();
    let si = &l.si[..n];
    let sj = &l.sj[..n];
    let pdj = &l.pdj[..n];
    let ui: [&[f64]; D] = std::array::from_fn(|d| &l.ui[d][..n]);
    let uj: [&[f64]; D] = std::array::from_fn(|d| &l.uj[d][..n]);
    let mut broken = 0u64;
    for d in 0..D {
        assert!(f[d].len() >= n && ce[d].len() >= n);
    }
    for i in 0..n {
        let mut e = [0.0f64; D];
        let mut r2 = 0.0;
        for d in 0..D {
            e[d] = l.xi[d] + (uj[d][i] - ui[d][i]);
            r2 += e[d] * e[d];
        }
        let r = r2.sqrt();
        let inv_len = if S::PER_BOND_LENGTH {
            scale.inv_len(i)
        } else {
            l.inv_len
        };
        let s = r * inv_len - 1.0;
        let word = words[i];
        let mut alive = (word >> l.bit) & 1 == 1;
        if MODE == BEHIND {
            alive &= pdj[i] == 0;
        }
        let crit = if si[i] > sj[i] { si[i] } else { sj[i] };
        let breaks = alive & (s > crit);
        words[i] = word & !((breaks as u64) << l.bit);
        broken += breaks as u64;
        let c = if alive & !breaks {
            if S::EXTRA {
                (l.coef * scale.at(i) * s + scale.extra(i)) / r
            } else {
                l.coef * scale.at(i) * s / r
            }
        } else {
            0.0
        };
        for d in 0..D {
            let x = c * e[d];
            f[d][i] += x;
            if MODE != BEHIND {
                ce[d][i] = x;
            }
        }
    }
    broken
}
