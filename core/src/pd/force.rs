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
//! nodes the inner one, so the inner loop streams contiguous memory and vectorises.
//! Three kernels run it: the portable one (`scalar.rs`), AVX2 with FMA (`avx2.rs`) and
//! AVX-512 (`avx512.rs`); the model carries which one runs (crate::numeric::simd). All
//! three take a bond's length, its inverse and its stretch from the same arithmetic
//! (`stretch.rs`) and sum the forces in the same order (`scalar.rs`), so they give the
//! same bits: a run's answer does not depend on the CPU it ran on.
//!
//! Here: the bond loop of a run (`set_forces*`), its blocks and the driver of the
//! kernels. Beside it, in `force/`: the kernels, the sweep plan (`plan.rs`), the paired
//! gather for exactly symmetric sums (`paired.rs`) and the linearised forces of the
//! static solvers (`linear.rs`).

use super::BondSystem;
use crate::lattice::{row_slices, Grid, Layout, Offset, PencilRows, Stencil};
use crate::numeric::simd::{isa_forms, Isa};
use rayon::prelude::*;

#[cfg(target_arch = "x86_64")]
pub(crate) mod avx2;
#[cfg(target_arch = "x86_64")]
pub(crate) mod avx512;
mod linear;
mod paired;
mod plan;
mod scalar;
pub(crate) mod single;
pub(crate) mod stretch;

pub(crate) use plan::{layout_of, SweepPlan};
pub use single::Precision;

/// Nodes per block of the inner loop: the block's forces and bond words stay in L1.
const BLOCK: usize = 256;

/// Smallest slab (slots): enough work per parallel task to amortise its scheduling.
const MIN_SLAB: usize = 4096;

/// What the inner loop does with one offset: evaluate at the earlier end of each bond
/// and apply to both ends, the later end written as the loop goes (offsets of at least
/// `LANES` slots).
const SCATTER: u8 = 1;
/// The same, for an offset along the row (or any shorter than `LANES`): the later ends
/// are written after the loop, because a vector of them overlaps the vector of earlier
/// ends that the loop reads.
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
        if self.precision == Precision::F32 {
            debug_assert!(lps.is_none() && self.irregular.is_none());
            // The f32 loop sums into f32 planes of its own (force/single.rs), cleared
            // at every node by the sweep; the caller's planes get them in f64.
            let mut single = std::mem::take(&mut self.single);
            single.fill(&self.s_crit);
            let mut fs = std::mem::replace(&mut single.f, std::array::from_fn(|_| Vec::new()));
            let broken = self.sweep_planes(u, &mut fs, None, true, Some(&single));
            // The slots the sweep writes: its window's slabs and the one before (whose
            // task reaches into the first); elsewhere both planes stay untouched.
            let slots = self.state.slots;
            let slab = self.plan.slab;
            let swept = self.window.map_or(0..slots, |w| {
                (w.first_slab.saturating_sub(1) * slab).min(slots)
                    ..((w.end_slab + 1) * slab).min(slots)
            });
            for d in 0..D {
                f[d][swept.clone()]
                    .par_iter_mut()
                    .zip(&fs[d][swept.clone()])
                    .with_min_len(MIN_SLAB)
                    .for_each(|(a, &b)| {
                        if clear {
                            *a = b as f64;
                        } else {
                            *a += b as f64;
                        }
                    });
            }
            single.f = fs;
            self.single = single;
            return broken;
        }
        self.sweep_planes(u, f, lps, clear, None)
    }

    /// The sweep into planes of `T` (f64, or f32 for the single-precision loop, whose
    /// copies `single` holds).
    fn sweep_planes<T: Plane>(
        &mut self,
        u: &[Vec<f64>; D],
        f: &mut [Vec<T>; D],
        lps: Option<(&[f64], &[f64])>,
        clear: bool,
        single: Option<&Single<D>>,
    ) -> u64 {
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
            single,
        };
        let runs = &self.runs;
        let window = self.window;
        let mut broken = 0;
        let mut ahead_breaks = Vec::new();
        // Phase 0 sweeps the even slabs, phase 1 the odd ones; a task owns its slab and
        // the next one, which is all its bonds reach.
        for phase in 0..2 {
            let off = (phase * slab).min(slots);
            let mut fp: Vec<&mut [T]> = f.iter_mut().map(|v| &mut v[off..]).collect();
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
                                    plane.fill(T::ZERO);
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
                                            row.fill(T::ZERO);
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
                    let mut buf = LaterBuf::<D>::new();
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
                                n += sweep(&ctx, blk, &mut fr, &mut wr, &mut rec, &mut buf);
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
    /// `model.precision = "f32"`: the f32 copies the single-precision loop reads.
    single: Option<&'a Single<D>>,
}

/// The f32 critical stretches that the single-precision loop reads (force/single.rs),
/// refilled at every sweep, and the f32 planes it sums its forces into.
#[derive(Clone, Debug)]
pub struct Single<const D: usize> {
    s: Vec<f32>,
    /// The loop's force planes (N).
    f: [Vec<f32>; D],
}

impl<const D: usize> Default for Single<D> {
    fn default() -> Self {
        Single {
            s: Vec::new(),
            f: std::array::from_fn(|_| Vec::new()),
        }
    }
}

impl<const D: usize> Single<D> {
    /// Rounds `s_crit` to f32 (an infinite critical stretch stays infinite) and sizes
    /// the force planes.
    fn fill(&mut self, s_crit: &[f64]) {
        let round = |dst: &mut Vec<f32>, src: &[f64]| {
            dst.resize(src.len(), 0.0);
            dst.par_iter_mut()
                .zip(src)
                .with_min_len(MIN_SLAB)
                .for_each(|(a, b)| *a = *b as f32);
        };
        for d in 0..D {
            self.f[d].resize(s_crit.len(), 0.0);
        }
        round(&mut self.s, s_crit);
    }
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

/// The widest kernel's lanes. An offset at least this long updates its later ends as
/// the loop goes (each is reached as a later end before it is reached as an earlier
/// end, in every kernel); a shorter one after the loop. A trimmed block starts a whole
/// number of lanes after the block's start, so that it runs the same vectors as the
/// whole block.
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

/// One block's bonds in the form the model's [`Isa`] names: every form runs the same
/// passes over the same offsets and the same arithmetic (force/stretch.rs), so all
/// give the same bits.
fn sweep<const D: usize, T: Plane>(
    ctx: &Ctx<'_, D>,
    b: Block,
    f: &mut [&mut [T]],
    w: &mut [&mut [u64]],
    rec: &mut Breaks,
    buf: &mut LaterBuf<D>,
) -> u64 {
    match ctx.isa {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: an Isa value never names a set the CPU lacks (Isa::at_most).
        Isa::Avx512 => unsafe { sweep_with::<D, avx512::Avx512, T>(ctx, b, f, w, rec, buf) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above.
        Isa::Avx2 => unsafe { sweep_with::<D, avx2::Avx2, T>(ctx, b, f, w, rec, buf) },
        // SAFETY: the portable kernel needs no instruction set beyond the target's.
        _ => unsafe { sweep_with::<D, scalar::Portable, T>(ctx, b, f, w, rec, buf) },
    }
}

/// A compiled form of the loop over one offset's bonds in a block.
pub(super) trait Kernel {
    /// Runs the bonds of `lane` whose words are `words` (one per block entry), in the
    /// way `MODE` names, and returns how many broke: [`Kernel::variant`] compiled for
    /// what the lane carries, so that the common uniform case tests none of it per bond.
    ///
    /// # Safety
    /// The CPU has the kernel's instruction set. Every pointer of `lane` is valid for
    /// `words.len()` entries at the block's earlier ends and at `delta` past them (`pd`
    /// for 8 more); `later`'s buffers for `words.len()` entries.
    unsafe fn run<const D: usize, const MODE: u8>(lane: &Lane<D>, words: &mut [u64]) -> u64 {
        // SAFETY: the caller's.
        unsafe {
            if lane.single.is_some() {
                return match lane.scale.is_some() {
                    true => Self::single::<D, MODE, true>(lane, words),
                    false => Self::single::<D, MODE, false>(lane, words),
                };
            }
            match (
                lane.scale.is_some(),
                lane.lps.is_some(),
                lane.bond_inv.is_some(),
            ) {
                (_, false, true) => Self::variant::<D, MODE, true, false, true>(lane, words),
                (_, true, true) => Self::variant::<D, MODE, true, true, true>(lane, words),
                (false, false, _) => Self::variant::<D, MODE, false, false, false>(lane, words),
                (true, false, _) => Self::variant::<D, MODE, true, false, false>(lane, words),
                (false, true, _) => Self::variant::<D, MODE, false, true, false>(lane, words),
                (true, true, _) => Self::variant::<D, MODE, true, true, false>(lane, words),
            }
        }
    }

    /// The loop with per-bond factors (`SCALED`), the LPS terms (`LPS`) and per-bond
    /// lengths (`PER_BOND`, perturbed points, which have factors too) or without.
    ///
    /// # Safety
    /// As [`Kernel::run`].
    unsafe fn variant<
        const D: usize,
        const MODE: u8,
        const SCALED: bool,
        const LPS: bool,
        const PER_BOND: bool,
    >(
        lane: &Lane<D>,
        words: &mut [u64],
    ) -> u64;

    /// The single-precision loop (force/single.rs), with per-bond factors (`SCALED`)
    /// or without.
    ///
    /// # Safety
    /// As [`Kernel::run`], with `lane.single` set.
    unsafe fn single<const D: usize, const MODE: u8, const SCALED: bool>(
        lane: &Lane<D>,
        words: &mut [u64],
    ) -> u64;
}

/// One offset's constants and the block's pointers: entry `i` of the block's earlier
/// ends at `p + i`, of their later ends at `p + delta + i`.
pub(super) struct Lane<const D: usize> {
    pub xi: [f64; D],
    pub coef: f64,
    pub inv_len: f64,
    /// `inv_len²`, rounded once.
    pub inv2: f64,
    pub bit: u32,
    pub delta: isize,
    pub u: [*const f64; D],
    pub s: *const f64,
    pub pd: *const u8,
    pub scale: Option<*const f64>,
    /// Points off their cell centres: each bond's own `1/|ξ|` (pd::irregular).
    pub bond_inv: Option<*const f64>,
    /// LPS: the pair factors and dilatations at the block's first slot, and the
    /// offset's dilatation force coefficient.
    pub lps: Option<(*const f64, *const f64, f64)>,
    pub f: [*mut f64; D],
    /// Offsets shorter than a vector (`delta < LANES`): the bonds' `e` and force
    /// factors `c` per block entry, applied to the later ends after the loop
    /// ([`scalar::apply_later`]); `None`: applied as the loop goes.
    pub later: Option<([*mut f64; D], *mut f64)>,
    /// `model.precision = "f32"`: the offset's constants and the block's planes in f32.
    pub single: Option<single::Lane32<D>>,
}

/// The buffers of the offsets whose later ends are applied after the loop, one per
/// task and reused by all its blocks: every kernel writes each entry's `c` (0 for a
/// bond that carries no force) before the pass after the loop reads it, and reads `e`
/// only where `c ≠ 0`, so an entry is never read before its offset wrote it. Zeroed
/// once, when made (a zeroing per block was about 1 % of the sweep).
struct LaterBuf<const D: usize> {
    e: [[f64; BLOCK]; D],
    c: [f64; BLOCK],
    /// The same for the single-precision loop.
    e32: [[f32; BLOCK]; D],
    c32: [f32; BLOCK],
}

impl<const D: usize> LaterBuf<D> {
    fn new() -> Self {
        LaterBuf {
            e: [[0.0; BLOCK]; D],
            c: [0.0; BLOCK],
            e32: [[0.0; BLOCK]; D],
            c32: [0.0; BLOCK],
        }
    }
}

/// The number type of the force planes a sweep sums into: f64, or f32 for the
/// single-precision loop (force/single.rs).
pub(crate) trait Plane: Copy + Send + Sync + 'static {
    /// Zero.
    const ZERO: Self;
    /// The planes as the lane's f64 pointers and its f32 ones, the other kind null.
    fn split<const D: usize>(p: [*mut Self; D]) -> ([*mut f64; D], [*mut f32; D]);
}

impl Plane for f64 {
    const ZERO: Self = 0.0;
    fn split<const D: usize>(p: [*mut f64; D]) -> ([*mut f64; D], [*mut f32; D]) {
        (p, [std::ptr::null_mut(); D])
    }
}

impl Plane for f32 {
    const ZERO: Self = 0.0;
    fn split<const D: usize>(p: [*mut f32; D]) -> ([*mut f64; D], [*mut f32; D]) {
        ([std::ptr::null_mut(); D], p)
    }
}

/// The three passes of one block (backward, along the row, ahead) in kernel `K`.
///
/// # Safety
/// The CPU has `K`'s instruction set.
#[inline(always)]
unsafe fn sweep_with<const D: usize, K: Kernel, T: Plane>(
    ctx: &Ctx<'_, D>,
    b: Block,
    f: &mut [&mut [T]],
    w: &mut [&mut [u64]],
    rec: &mut Breaks,
    buf: &mut LaterBuf<D>,
) -> u64 {
    let fp: [*mut T; D] = std::array::from_fn(|d| f[d].as_mut_ptr());
    let flen = f.iter().map(|p| p.len()).min().unwrap_or(0);
    let mut broken = 0;
    let plan = ctx.plan;
    if b.behind {
        // Backward bonds add to their own end only.
        if let Some(b) = b.trim(None) {
            for &k in &plan.behind {
                // SAFETY: the caller's for `K`; a trimmed block keeps the bounds
                // `offset_with` checks.
                broken +=
                    unsafe { offset_with::<D, BEHIND, K, T>(ctx, k, b, fp, flen, w, rec, buf) };
            }
        }
        return broken;
    }
    for &k in &plan.along {
        if let Some(b) = b.trim(Some(ctx.offsets[k].delta)) {
            // SAFETY: as for the backward bonds above.
            broken +=
                unsafe { offset_with::<D, SCATTER_ROW, K, T>(ctx, k, b, fp, flen, w, rec, buf) };
        }
    }
    for &k in &plan.ahead {
        let delta = ctx.offsets[k].delta;
        if let Some(b) = b.trim(Some(delta)) {
            // An offset shorter than a vector (a lattice a few points wide) applies its
            // later ends after the loop, as a row offset does.
            // SAFETY: as for the backward bonds above.
            broken += unsafe {
                if delta < LANES as isize {
                    offset_with::<D, SCATTER_ROW, K, T>(ctx, k, b, fp, flen, w, rec, buf)
                } else {
                    offset_with::<D, SCATTER, K, T>(ctx, k, b, fp, flen, w, rec, buf)
                }
            };
        }
    }
    broken
}

/// One offset `k` over block `b` in kernel `K`.
///
/// # Safety
/// The CPU has `K`'s instruction set. `fp[d]` points at `flen` forces starting at slot
/// `b.base`; the block and, for a scatter, its neighbours `b.lo + δ_k .. b.hi + δ_k`
/// lie inside them (a slab is at least as thick as the longest reach, and a task owns
/// two slabs). The neighbours of every block slot lie inside the padded grid.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
unsafe fn offset_with<const D: usize, const MODE: u8, K: Kernel, T: Plane>(
    ctx: &Ctx<'_, D>,
    k: usize,
    b: Block,
    fp: [*mut T; D],
    flen: usize,
    w: &mut [&mut [u64]],
    rec: &mut Breaks,
    buf: &mut LaterBuf<D>,
) -> u64 {
    let n = b.hi - b.lo;
    let o = &ctx.offsets[k];
    let j0 = (b.lo as isize + o.delta) as usize;
    let li = b.lo - b.base;
    if MODE != BEHIND {
        assert!(j0 - b.base + n <= flen, "a slab reaches past its neighbour");
    }
    // Both ends through one base pointer per array and the offset `delta`: fewer live
    // pointers, fewer spills in the loop. The later ends' ranges are bounds-checked
    // here, once, since the loop reaches them only by that offset.
    let _ = (
        &ctx.u[0][j0..j0 + n],
        &ctx.s_crit[j0..j0 + n],
        &ctx.plan.pd[j0..j0 + n + 8],
    );
    let at = k * ctx.slots + b.lo..k * ctx.slots + b.hi;
    let lps = ctx.lps.map(|(g, q, fc)| {
        let _ = (&g[j0..j0 + n], &q[j0..j0 + n]);
        (g[b.lo..b.hi].as_ptr(), q[b.lo..b.hi].as_ptr(), fc[k])
    });
    let inv_len = ctx.inv_len[k];
    debug_assert!(MODE != SCATTER || o.delta >= LANES as isize);
    let later = (MODE == SCATTER_ROW).then(|| {
        (
            std::array::from_fn(|d| buf.e[d].as_mut_ptr()),
            buf.c.as_mut_ptr(),
        )
    });
    let (f64p, f32p) = T::split(fp);
    let lane = Lane {
        xi: o.xi,
        coef: ctx.sys_coef[k],
        inv_len,
        inv2: inv_len * inv_len,
        bit: (k % 64) as u32,
        delta: o.delta,
        u: std::array::from_fn(|d| ctx.u[d][b.lo..b.hi].as_ptr()),
        s: ctx.s_crit[b.lo..b.hi].as_ptr(),
        pd: ctx.plan.pd[b.lo..b.hi].as_ptr(),
        scale: ctx.scale.map(|sc| sc[at.clone()].as_ptr()),
        bond_inv: ctx.bond_inv_len.map(|inv| inv[at.clone()].as_ptr()),
        lps,
        // `li + n ≤ flen`: the block lies inside the task's planes (the planes of the
        // other number type are null, and stay unread).
        f: std::array::from_fn(|d| f64p[d].wrapping_add(li)),
        later,
        single: ctx.single.map(|sg| {
            let _ = &sg.s[j0..j0 + n];
            let inv = inv_len as f32;
            single::Lane32 {
                xi: std::array::from_fn(|d| o.xi[d] as f32),
                coef: ctx.sys_coef[k] as f32,
                inv,
                inv2: inv * inv,
                s: sg.s[b.lo..b.hi].as_ptr(),
                f: std::array::from_fn(|d| f32p[d].wrapping_add(li)),
                later: (MODE == SCATTER_ROW).then(|| {
                    (
                        std::array::from_fn(|d| buf.e32[d].as_mut_ptr()),
                        buf.c32.as_mut_ptr(),
                    )
                }),
            }
        }),
    };
    let words = &mut w[k / 64][li..li + n];
    // SAFETY: every pointer above covers `n` entries (`pd` n + 8), the later ends'
    // checked above; the caller's for `K`.
    let broken = unsafe { K::run::<D, MODE>(&lane, words) };
    if MODE != BEHIND && broken > 0 {
        record_breaks(ctx, k, b, w, rec);
    }
    broken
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
