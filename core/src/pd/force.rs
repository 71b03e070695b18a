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

use super::BondSystem;
use crate::lattice::{row_slices, Grid, Layout, Offset, PencilRows, Stencil};
use crate::numeric::simd::{isa_forms, Isa};
use rayon::prelude::*;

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

/// How the force loop splits the stencil and the lattice; derived from the lattice and
/// the node kinds, which never change during a run.
#[derive(Clone, Debug)]
pub(crate) struct SweepPlan {
    /// Forward offsets along the row: evaluated once, applied to both ends.
    pub(crate) along: Vec<usize>,
    /// Forward offsets into later rows: evaluated once, applied to both ends.
    pub(crate) ahead: Vec<usize>,
    /// Backward offsets: evaluated only where the earlier end is not a PD point (an
    /// FEM node evaluates no bonds, so nobody else applies them).
    pub(crate) behind: Vec<usize>,
    /// Per offset: the opposite offset.
    pub(crate) opposite: Vec<usize>,
    /// Per slot: 1 for a PD point, else 0; 8 bytes of zeros at the end for vector loads.
    pub(crate) pd: Vec<u8>,
    /// Per row: the runs of PD points in it that have a bond to an earlier non-PD node
    /// (next to an FEM region), the only ones the backward pass visits.
    pub(crate) behind_runs: Vec<Vec<(usize, usize)>>,
    /// Per group of rows: the span from its first PD point to one past its last, which
    /// the sweep cuts into blocks. Taken from the whole lattice's PD points even in a
    /// rank's part: a block's bounds set the order in which a node adds its bonds, so a
    /// part that held only some rows of a group must still cut it where one process
    /// does (a pencil split, crate::distributed).
    pub(crate) spans: Vec<Option<(usize, usize)>>,
    /// Rows per group, the unit the sweep walks in.
    group: usize,
    /// Slots per slab: whole groups, at least the longest reach into later rows.
    pub(crate) slab: usize,
}

impl SweepPlan {
    /// The plan for `stencil` on `grid`, with `present` and `is_pd` per slot (a rank's
    /// part: its held slots only) and `sweep_pd` the whole lattice's PD points, which
    /// fix the blocks.
    pub(crate) fn new<const D: usize>(
        grid: &Grid<D>,
        stencil: &Stencil<D>,
        present: &[bool],
        is_pd: &[bool],
        sweep_pd: &[bool],
    ) -> Self {
        let offsets = &stencil.offsets;
        assert!(
            offsets.len() <= 1 << 16,
            "a stencil of more than 65,536 offsets"
        );
        let row_len = grid.row_len();
        let along_row = |o: &Offset<D>| o.cell[1..].iter().all(|&c| c == 0);
        let opposite = offsets
            .iter()
            .map(|o| {
                offsets
                    .iter()
                    .position(|p| (0..D).all(|d| p.cell[d] == -o.cell[d]))
                    .expect("a stencil holds the opposite of each offset")
            })
            .collect();
        let pick = |f: &dyn Fn(&Offset<D>) -> bool| -> Vec<usize> {
            (0..offsets.len()).filter(|&k| f(&offsets[k])).collect()
        };
        let along = pick(&|o| along_row(o) && o.delta > 0);
        let ahead = pick(&|o| !along_row(o) && o.delta > 0);
        let behind = pick(&|o| o.delta < 0);
        // Zeros, written at the PD points only (a rank's part holds few of them).
        let mut pd = vec![0u8; is_pd.len() + 8];
        for (p, _) in pd.iter_mut().zip(is_pd).filter(|(_, &b)| b) {
            *p = 1;
        }
        let rows = grid.slots() / row_len;
        let any_other = present.iter().zip(is_pd).any(|(&p, &q)| p && !q);
        let needs_behind = |i: usize| {
            is_pd[i]
                && behind.iter().any(|&k| {
                    let j = (i as isize + offsets[k].delta) as usize;
                    present[j] && !is_pd[j]
                })
        };
        let behind_runs = (0..rows)
            .map(|r| {
                let mut v: Vec<(usize, usize)> = Vec::new();
                if any_other {
                    for i in r * row_len..(r + 1) * row_len {
                        if needs_behind(i) {
                            match v.last_mut() {
                                Some(last) if last.1 == i => last.1 = i + 1,
                                _ => v.push((i, i + 1)),
                            }
                        }
                    }
                }
                v
            })
            .collect();
        let layout = layout_of(grid, stencil);
        let group = layout.group_len / row_len;
        let slab = layout.slab;
        let spans = sweep_pd
            .chunks(layout.group_len)
            .enumerate()
            .map(|(g, c)| {
                let first = c.iter().position(|&b| b)?;
                let last = c.iter().rposition(|&b| b)?;
                let base = g * layout.group_len;
                Some((base + first, base + last + 1))
            })
            .collect();
        Self {
            along,
            ahead,
            behind,
            opposite,
            pd,
            behind_runs,
            spans,
            group,
            slab,
        }
    }
}

/// The units the sweep of `stencil` on `grid` walks in (groups of rows, slabs), known
/// from the lattice alone: a distributed run splits the slots by them before any bond
/// exists.
pub(crate) fn layout_of<const D: usize>(grid: &Grid<D>, stencil: &Stencil<D>) -> Layout {
    let row_len = grid.row_len();
    let along_row = |o: &Offset<D>| o.cell[1..].iter().all(|&c| c == 0);
    let forward = |ahead: bool| {
        stencil
            .offsets
            .iter()
            .filter(move |o| o.delta > 0 && along_row(o) != ahead)
            .map(|o| o.delta as usize)
    };
    let group_len = BLOCK.div_ceil(row_len).max(1) * row_len;
    let ahead = forward(true).max().unwrap_or(0);
    Layout {
        slab: ahead.max(MIN_SLAB).div_ceil(group_len) * group_len,
        group_len,
        row_len,
        reach: forward(true).chain(forward(false)).max().unwrap_or(0),
    }
}

impl SweepPlan {
    /// Slots per slab: the unit a distributed run splits the lattice in.
    pub fn slab_len(&self) -> usize {
        self.slab
    }

    /// Slots per group of rows: the unit the sweep walks in.
    pub fn group_len(&self, row_len: usize) -> usize {
        self.group * row_len
    }

    /// The longest forward reach of a bond (slots).
    pub fn reach<const D: usize>(&self, stencil: &Stencil<D>) -> usize {
        self.ahead
            .iter()
            .chain(&self.along)
            .map(|&k| stencil.offsets[k].delta as usize)
            .max()
            .unwrap_or(0)
    }
}

/// What the paired gather ([`BondSystem::set_forces_paired`]) reads, for one row at a
/// time.
struct PairedRows<'a, const D: usize> {
    runs: &'a [Vec<(usize, usize)>],
    pairs: &'a [(usize, usize)],
    offsets: &'a [crate::lattice::Offset<D>],
    coef: &'a [f64],
    inv_len: &'a [f64],
    s_crit: &'a [f64],
    u: &'a [Vec<f64>; D],
    row_len: usize,
    /// Zero the row's forces first (false: the caller has).
    clear: bool,
}

impl<const D: usize> PairedRows<'_, D> {
    /// Row `r`'s forces into `fr` and breaks into `wr` (the row's slices); returns the
    /// (node, offset) bonds broken. `factors(k, i, j)` gives bond k's factor g and LPS
    /// dilatation term at (i, j).
    #[inline(always)]
    fn row(
        &self,
        r: usize,
        fr: &mut [&mut [f64]],
        wr: &mut [&mut [u64]],
        factors: impl Fn(usize, usize, usize) -> (f64, f64),
    ) -> u64 {
        let (u, offsets, coef, inv_len, s_crit) =
            (self.u, self.offsets, self.coef, self.inv_len, self.s_crit);
        if self.clear {
            for plane in fr.iter_mut() {
                plane.fill(0.0);
            }
        }
        let base = r * self.row_len;
        let mut broken = 0;
        for &(a, b) in &self.runs[r] {
            for &(k, kb) in self.pairs {
                let (oa, ob) = (&offsets[k], &offsets[kb]);
                for i in a..b {
                    let li = i - base;
                    let bond = |o: &crate::lattice::Offset<D>, kk: usize, w: u64| {
                        let j = (i as isize + o.delta) as usize;
                        let e: [f64; D] = std::array::from_fn(|d| o.xi[d] + (u[d][j] - u[d][i]));
                        let r2: f64 = e.iter().map(|x| x * x).sum();
                        let rr = r2.sqrt();
                        let s = rr * inv_len[kk] - 1.0;
                        let alive = (w >> (kk % 64)) & 1 == 1;
                        let breaks = alive && s > s_crit[i].max(s_crit[j]);
                        let (g, dil) = factors(kk, i, j);
                        let c = if alive && !breaks {
                            (coef[kk] * g * s + dil) / rr
                        } else {
                            0.0
                        };
                        (e, c, breaks)
                    };
                    let (ea, ca, ba) = bond(oa, k, wr[k / 64][li]);
                    let (eb, cb, bb) = bond(ob, kb, wr[kb / 64][li]);
                    wr[k / 64][li] &= !((ba as u64) << (k % 64));
                    wr[kb / 64][li] &= !((bb as u64) << (kb % 64));
                    broken += ba as u64 + bb as u64;
                    for d in 0..D {
                        fr[d][li] += ca * ea[d] + cb * eb[d];
                    }
                }
            }
        }
        broken
    }
}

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

    /// The same forces as [`BondSystem::set_forces`], summed so that the 180° rotation
    /// of the lattice about its centre maps the result onto itself bit for bit.
    ///
    /// Floating-point addition is commutative but not associative. The scatter loop
    /// adds a node's bonds in lattice order, so a node and its mirror image add the same
    /// bond forces in opposite orders and round differently; in a fracture run that
    /// branches, such last-bit differences grow until the two crack tips of a symmetric
    /// problem take visibly different paths (6 mm in the DLSP at α = 0° and 45°,
    /// docs/validation.md). Here every node gathers its bonds in opposite pairs
    /// `(k, −k)`: it adds the two forces of a pair first (`a + b` at a node is `−(b + a)`
    /// at its mirror, exactly) and then the pair sums in one fixed order of `k`, so the
    /// mirror node's force is the exact negative. Each bond is evaluated from both
    /// ends (half the speed of the scatter loop), and with the surface correction the
    /// per-bond factors are not symmetric to the bit, so neither is the result.
    pub fn set_forces_paired(
        &mut self,
        u: &[Vec<f64>; D],
        f: &mut [Vec<f64>; D],
        lps: Option<(&[f64], &[f64])>,
    ) -> u64 {
        self.paired(u, f, lps, true)
    }

    fn paired(
        &mut self,
        u: &[Vec<f64>; D],
        f: &mut [Vec<f64>; D],
        lps: Option<(&[f64], &[f64])>,
        clear: bool,
    ) -> u64 {
        let row_len = self.row_len;
        let slots = self.state.slots;
        let plan = &self.plan;
        let pairs: Vec<(usize, usize)> = plan
            .along
            .iter()
            .chain(&plan.ahead)
            .map(|&k| (k, plan.opposite[k]))
            .collect();
        let mut fp: Vec<&mut [f64]> = f.iter_mut().map(|v| v.as_mut_slice()).collect();
        let f_rows = row_slices(&mut fp, row_len);
        let mut wp: Vec<&mut [u64]> = self.state.words.chunks_mut(slots).collect();
        let w_rows = row_slices(&mut wp, row_len);
        let (runs, offsets, coef, inv_len, s_crit) = (
            &self.runs,
            &self.stencil.offsets,
            &self.coef,
            &self.inv_len,
            &self.s_crit,
        );
        let scale = self.bond_scale.as_deref();
        let pair = self.pair_factor.as_deref();
        // A distributed run gathers its own rows only (every node sums its own bonds).
        let own = self.window.map_or(0..slots, |w| {
            (w.first_slab * plan.slab).min(slots)..(w.end_slab * plan.slab).min(slots)
        });
        // The bond factor g and the LPS dilatation term of bond kk at (i, j). Without
        // scale, pair factor or LPS they are the constants (1, 0), and the row loop is
        // compiled again for them: `x·1` folds away and the branch-free loop vectorises,
        // with the same arithmetic, so the same bits.
        let factors = |kk: usize, i: usize, j: usize| -> (f64, f64) {
            let g = scale.map_or(1.0, |sc| sc[kk * slots + i]);
            let g = pair.map_or(g, |p| g * (p[i] + p[j]));
            let dil = lps.map_or(0.0, |(q, fc)| {
                scale.map_or(1.0, |sc| sc[kk * slots + i]) * fc[kk] * (q[i] + q[j])
            });
            (g, dil)
        };
        let plain = scale.is_none() && pair.is_none() && lps.is_none();
        let rows = PairedRows {
            runs,
            pairs: &pairs,
            offsets,
            coef,
            inv_len,
            s_crit,
            u,
            row_len,
            clear,
        };
        f_rows
            .into_par_iter()
            .zip(w_rows.into_par_iter())
            .enumerate()
            .filter(|(r, _)| own.contains(&(r * row_len)))
            .map(|(r, (mut fr, mut wr))| {
                if plain {
                    rows.row(r, &mut fr, &mut wr, |_, _, _| (1.0, 0.0))
                } else {
                    rows.row(r, &mut fr, &mut wr, factors)
                }
            })
            .sum()
    }

    /// The slots whose forces this system computes: its own slabs' in a distributed
    /// run ([`SweepWindow`]), every slot otherwise.
    pub fn own_slots(&self) -> std::ops::Range<usize> {
        let slots = self.state.slots;
        self.window.map_or(0..slots, |w| {
            (w.first_slab * self.plan.slab).min(slots)..(w.end_slab * self.plan.slab).min(slots)
        })
    }

    /// Adds the *linearised* bond forces `−K u` (N) about the reference configuration,
    /// for the intact bonds, breaking none: `F_i += Σ_k (coef_k/|ξ_k|) (n_k·(u_j−u_i)) n_k`.
    /// This is the operator that the static solvers factor or iterate on, and the one a
    /// Krylov solve applies ten times an iteration, so it is written for speed: each
    /// task takes whole rows (at least `MIN_SLAB` slots, so that a small model is not
    /// all scheduling), and the inner loop over the consecutive nodes of a run is free
    /// of branches (a broken bond is multiplied by 0), so it vectorises. It is a gather
    /// (each point sums its own bonds in offset order), so the result does not depend on
    /// the thread count.
    pub fn add_linear_forces(&self, u: &[Vec<f64>; D], f: &mut [Vec<f64>; D]) {
        let row_len = self.row_len;
        let rows_per_task = MIN_SLAB.div_ceil(row_len).max(1);
        let task_len = rows_per_task * row_len;
        let mut fp: Vec<&mut [f64]> = f.iter_mut().map(|v| v.as_mut_slice()).collect();
        let tasks = row_slices(&mut fp, task_len);
        // A distributed run computes its own rows only (a gather: the same bits).
        let own = self.window.map_or(0..self.runs.len(), |w| {
            let slab = self.plan.slab;
            (w.first_slab * slab / row_len)..(w.end_slab * slab).div_ceil(row_len)
        });
        tasks.into_par_iter().enumerate().for_each(|(t, mut ft)| {
            let base = t * task_len;
            let rows = t * rows_per_task..((t + 1) * rows_per_task).min(self.runs.len());
            for r in rows.filter(|r| own.contains(r)) {
                for &(a, b) in &self.runs[r] {
                    self.linear_run(a, b, base, u, &mut ft);
                }
            }
        });
    }

    /// [`Self::add_linear_forces`] on the PD points of `spans` only (slot ranges, each
    /// inside one row), added to `f`; the rest of `f` is left as it is. The operator of
    /// a local relaxation around a crack tip (solver::patch).
    pub fn add_linear_forces_in(
        &self,
        spans: &[(usize, usize)],
        u: &[Vec<f64>; D],
        f: &mut [Vec<f64>; D],
    ) {
        let mut fp: Vec<&mut [f64]> = f.iter_mut().map(|v| v.as_mut_slice()).collect();
        for (a, b) in self.runs_in(spans) {
            self.linear_run(a, b, 0, u, &mut fp);
        }
    }

    /// The runs of PD points clipped to `spans` (slot ranges, each inside one row).
    pub fn runs_in<'a>(
        &'a self,
        spans: &'a [(usize, usize)],
    ) -> impl Iterator<Item = (usize, usize)> + 'a {
        spans.iter().flat_map(move |&(a, b)| {
            self.runs[a / self.row_len]
                .iter()
                .map(move |&(ra, rb)| (ra.max(a), rb.min(b)))
                .filter(|(lo, hi)| lo < hi)
        })
    }

    /// The diagonal of the linearised stiffness at PD point `i` (N/m per axis), from
    /// its intact bonds.
    pub fn linear_diagonal(&self, i: usize) -> [f64; D] {
        let mut out = [0.0; D];
        for (k, o) in self.stencil.offsets.iter().enumerate() {
            if !self.state.intact(i, k) {
                continue;
            }
            let s = self.coef_at(i, k) * self.inv_len[k] * self.inv_len[k] * self.inv_len[k];
            for d in 0..D {
                out[d] += s * o.xi[d] * o.xi[d];
            }
        }
        out
    }

    /// The linearised forces of all offsets on the run `[a, b)` of PD points, added to
    /// `f` (whose slices start at slot `base`).
    fn linear_run(&self, a: usize, b: usize, base: usize, u: &[Vec<f64>; D], f: &mut [&mut [f64]]) {
        linear_run_forms(self, a, b, base, u, f)
    }
}

isa_forms! {
    /// [`BondSystem::linear_run`] in the form the bonds' [`Isa`] names.
    fn linear_run_forms<const D: usize>(
        bs: &BondSystem<D>,
        a: usize,
        b: usize,
        base: usize,
        u: &[Vec<f64>; D],
        f: &mut [&mut [f64]],
    );
    isa: bs.isa, avx512: recompiled("avx512f,avx512vl,avx2");
    // See [`BondSystem::linear_run`]. Multiplication order is the same with and without
    // AVX2 (no contraction into FMA), so both give the same bits.
    {
        let st = &bs.state;
        let len = b - a;
        let mut out: [&mut [f64]; D] = {
            let mut it = f.iter_mut();
            std::array::from_fn(|_| {
                let p = it.next().expect("one force plane per axis");
                &mut p[a - base..b - base]
            })
        };
        let ui: [&[f64]; D] = std::array::from_fn(|d| &u[d][a..b]);
        for (k, o) in bs.stencil.offsets.iter().enumerate() {
            let stiff = bs.coef[k] * bs.inv_len[k];
            let n: [f64; D] = std::array::from_fn(|d| o.xi[d] * bs.inv_len[k]);
            let (plane, bit) = (k / 64, (k % 64) as u32);
            let words = &st.words[plane * st.slots + a..plane * st.slots + b];
            let ja = (a as isize + o.delta) as usize;
            let uj: [&[f64]; D] = std::array::from_fn(|d| &u[d][ja..ja + len]);
            let scale = bs
                .bond_scale
                .as_ref()
                .map(|s| &s[k * st.slots + a..k * st.slots + b]);
            match (scale, &bs.pair_factor) {
                (Some(g), Some(p)) => {
                    let (gi, gj) = (&p[a..b], &p[ja..ja + len]);
                    offset_run(n, stiff, bit, words, &ui, &uj, &mut out, |t| {
                        g[t] * (gi[t] + gj[t])
                    })
                }
                (Some(g), None) => offset_run(n, stiff, bit, words, &ui, &uj, &mut out, |t| g[t]),
                (None, Some(p)) => {
                    let (gi, gj) = (&p[a..b], &p[ja..ja + len]);
                    offset_run(n, stiff, bit, words, &ui, &uj, &mut out, |t| gi[t] + gj[t])
                }
                (None, None) => offset_run(n, stiff, bit, words, &ui, &uj, &mut out, |_| 1.0),
            }
        }
    }
}

/// One offset over a run: `out[d][t] += g(t) stiff (n·(u_j − u_i)) n_d` for the intact
/// bonds (bit set in `words[t]`), in that order of multiplication. `g` is the bond's
/// calibration factor (1 without one: `1.0 · stiff` is exact, so both forms give the
/// bits of the loop they replace). Generic in `g`, so each form compiles to its own
/// branch-free loop.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn offset_run<const D: usize>(
    n: [f64; D],
    stiff: f64,
    bit: u32,
    words: &[u64],
    ui: &[&[f64]; D],
    uj: &[&[f64]; D],
    out: &mut [&mut [f64]; D],
    g: impl Fn(usize) -> f64,
) {
    for t in 0..words.len() {
        let m = if (words[t] >> bit) & 1 != 0 {
            g(t)
        } else {
            0.0
        };
        let mut proj = 0.0;
        for d in 0..D {
            proj += n[d] * (uj[d][t] - ui[d][t]);
        }
        for d in 0..D {
            out[d][t] += m * stiff * proj * n[d];
        }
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

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512dq,avx512bw,avx512vl,avx2,fma,popcnt")]
unsafe fn sweep_avx512<const D: usize>(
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
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512dq,avx512bw,avx512vl,avx2,fma,popcnt")]
unsafe fn offset_avx512<const D: usize, const MODE: u8>(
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
    let lane = avx512::Lane {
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
        let lane = avx512::Lane {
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
/// As [`avx512::bond_loop`].
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512dq,avx512bw,avx512vl,avx2,fma,popcnt")]
unsafe fn dispatch_scaled<const D: usize, const MODE: u8>(
    lane: &avx512::Lane<D>,
    words: &mut [u64],
) -> u64 {
    // SAFETY: forwarded.
    unsafe {
        if lane.lps.is_some() && lane.scale.is_some() {
            avx512::bond_loop::<D, MODE, true, true>(lane, words)
        } else if lane.lps.is_some() {
            avx512::bond_loop::<D, MODE, false, true>(lane, words)
        } else if lane.scale.is_some() {
            avx512::bond_loop::<D, MODE, true, false>(lane, words)
        } else {
            avx512::bond_loop::<D, MODE, false, false>(lane, words)
        }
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

/// The AVX-512 inner loop. Instead of `sqrt` and a division it takes
/// `y ≈ 1/√r²` from `vrsqrt14pd` and two Newton steps (relative error below one ulp),
/// then `r = r² y`, `s = r/|ξ| − 1` and the force factor `coef · s · y`. The divider
/// is the bottleneck of the portable loop; this one has none. Every thread runs the
/// same instructions, so results stay independent of the thread count; they differ
/// from the portable loop's in the last bits.
#[cfg(target_arch = "x86_64")]
pub(crate) mod avx512 {
    use super::{BEHIND, SCATTER, SCATTER_ROW};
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
        let s = r * l.inv_len - 1.0;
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
