//! Distributed runs: one case split across processes (MPI ranks) in slabs of the
//! lattice, with the same bits as one process.
//!
//! The unit of the split is the bond sweep's slab (crate::pd::force): whole groups of
//! lattice rows along the last axis, at least one bond reach thick. Rank `r` owns a
//! contiguous run of slabs; every step it
//!
//! 1. moves its own nodes (the kicks and the drift of velocity Verlet),
//! 2. exchanges displacements with its two neighbours: it receives the end of the
//!    previous rank's last slab (the groups whose bonds reach into its own first slab)
//!    and one reach of the next rank's first slab,
//! 3. sweeps its own slabs' bonds and, again, those end groups of the previous slab,
//!    and its own rows' elements.
//!
//! Step 3 is why the result does not depend on the rank count: a node's force is the
//! sum of its bond forces in the order the one-process sweep adds them, and that order
//! takes the previous slab's contributions before or after the node's own slab's (the
//! sweep's even/odd phases). Receiving those contributions as one partial sum would
//! round differently; sweeping them again costs one reach of bonds per rank and step.
//! A bond on a rank boundary is evaluated by both ranks from the same displacements,
//! so both break it in the same step without a message.
//!
//! Global quantities do not depend on the split: the sums over every node (the work
//! meters' powers, the kinetic, bond and fracture energies) are summed per lattice row
//! and the row totals added exactly ([`ExactSum`]), on one process or many; the
//! prescribed and loaded components' values are assembled by an exact sum (each entry
//! comes from one rank, the others add zeros). History rows, `final.csv`, snapshots and
//! checkpoints are measured or written per rank (crate::simulation::measure); the
//! single solves that gather do so on rank 0 (docs/distributed.md gives the costs).
//!
//! A 3D lattice can also be split in pencils ([`Decomposition::pencils_of_kinds`]):
//! blocks of slabs along the last axis, each plane's rows cut along the second axis.
//!
//! The messages themselves go through a [`Transport`], which the `pdfem` binary built
//! with its `mpi` cargo feature installs at start when launched by `mpirun`
//! (`pdfem::mpi`). Without one, [`world`] is `None`, every operation in [`ops`] is
//! local, and every run is one process.

use crate::coupling::Model;
use crate::error::InputError;
use crate::pd::force::SweepWindow;
use std::ops::Range;
use std::sync::OnceLock;

mod exact_sum;
pub use exact_sum::ExactSum;

/// The sweep's units that a split follows (crate::pd::force).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Layout {
    /// Slots per slab.
    pub slab: usize,
    /// Slots per group of rows.
    pub group_len: usize,
    /// Slots per lattice row.
    pub row_len: usize,
    /// The longest forward reach of a bond (slots).
    pub reach: usize,
}

/// How the lattice's slots are split among the ranks.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Decomposition {
    /// Number of ranks.
    pub ranks: usize,
    /// Slots per slab (the sweep's unit).
    pub slab: usize,
    /// Slots in the lattice.
    pub slots: usize,
    /// Slots per group of rows (the sweep walks whole groups).
    pub group_len: usize,
    /// Slots per lattice row.
    pub row_len: usize,
    /// Slots a node's forward bonds or elements reach.
    pub reach: usize,
    /// Rank `r` owns slabs `bounds[r]..bounds[r + 1]`; in a pencil split, block `b`
    /// of the ranks (ranks `b × pieces ..`) shares slabs `bounds[b]..bounds[b + 1]`.
    pub bounds: Vec<usize>,
    /// The second cut of a pencil split (3D); `None`: slabs.
    pub pencils: Option<PencilCuts>,
}

/// The second cut of a pencil split: every plane's rows (the lattice's second axis)
/// cut into pieces, so that a rank owns, in each plane of its block of slabs, a run of
/// whole rows. Rank `r` is piece `r % pieces` of block `r / pieces`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PencilCuts {
    /// Rows per plane (the lattice's extent along its second axis).
    pub per_plane: usize,
    /// Piece `p` holds rows `bounds[p]..bounds[p + 1]` of every plane.
    pub bounds: Vec<usize>,
    /// Rows a bond reaches along the second axis: the halo's depth there.
    pub reach: usize,
}

impl PencilCuts {
    /// Pieces per plane.
    pub fn pieces(&self) -> usize {
        self.bounds.len() - 1
    }

    /// The rows of each plane that piece `p` owns.
    pub fn rows(&self, p: usize) -> Range<usize> {
        self.bounds[p]..self.bounds[p + 1]
    }

    /// The rows of each plane that piece `p` reads: its own and one reach on either
    /// side.
    pub fn read(&self, p: usize) -> Range<usize> {
        let r = self.rows(p);
        r.start.saturating_sub(self.reach)..(r.end + self.reach).min(self.per_plane)
    }

    /// The piece that owns row `y` of a plane.
    pub fn piece_of(&self, y: usize) -> usize {
        self.bounds.partition_point(|&b| b <= y) - 1
    }
}

/// One neighbour of a rank in a pencil split's halo exchange: the slots this rank sends
/// it and those it receives from it, as ascending disjoint ranges.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Peer {
    /// The neighbour's rank.
    pub rank: usize,
    /// This rank's own slots that the neighbour reads.
    pub send: Vec<Range<usize>>,
    /// The neighbour's slots that this rank reads.
    pub recv: Vec<Range<usize>>,
}

impl Decomposition {
    /// The split of `model` across `ranks`, balancing the present nodes per rank.
    /// Refused (naming the fix) when a rank would get no slab.
    /// With `pieces > 1`, a pencil split ([`Self::pencils_of_kinds`]).
    pub fn new<const D: usize>(
        model: &Model<D>,
        ranks: usize,
        pieces: usize,
    ) -> Result<Self, InputError> {
        let plan = &model.bonds.plan;
        let row_len = model.grid.row_len();
        let layout = Layout {
            slab: plan.slab_len(),
            group_len: plan.group_len(row_len),
            row_len,
            reach: plan.reach(&model.bonds.stencil),
        };
        match pieces {
            0 | 1 => Self::of_kinds::<D>(&model.grid, &model.kind, layout, ranks),
            _ => {
                let y_reach = y_reach(&model.bonds.stencil);
                Self::pencils_of_kinds(&model.grid, &model.kind, layout, ranks, pieces, y_reach)
            }
        }
    }

    /// The split of a lattice whose slots hold `kind`, swept in `layout`'s slabs: what
    /// [`Self::new`] computes, known before the bonds are built (a rank builds only the
    /// part the split gives it, crate::coupling::Model::build_part).
    pub fn of_kinds<const D: usize>(
        grid: &crate::lattice::Grid<D>,
        kind: &[crate::coupling::NodeKind],
        layout: Layout,
        ranks: usize,
    ) -> Result<Self, InputError> {
        let Layout {
            slab,
            group_len,
            row_len,
            reach,
        } = layout;
        let slots = kind.len();
        let slabs = slots.div_ceil(slab);
        // An element's corners reach one cell along every axis.
        let element_reach: usize = grid.strides.iter().sum();
        let reach = reach.max(element_reach);
        if D == 1 && ranks > 1 {
            return Err(InputError::new(
                "mpirun -np",
                format!("a 1D lattice is one row, which the slab split cannot cut ({ranks} ranks asked)"),
                "run 1D cases on one process (they take seconds)",
            ));
        }
        if ranks > slabs {
            let rows = slab / row_len;
            return Err(InputError::new(
                "mpirun -np",
                format!(
                    "{ranks} ranks for a lattice of {slabs} slabs ({rows} rows of {row_len} slots each, at least one bond reach thick along the last axis)"
                ),
                format!("use at most {slabs} ranks, or a finer lattice"),
            ));
        }
        let weight: Vec<usize> = (0..slabs)
            .map(|s| {
                let r = s * slab..((s + 1) * slab).min(slots);
                kind[r]
                    .iter()
                    .filter(|k| **k != crate::coupling::NodeKind::Absent)
                    .count()
                    .max(1)
            })
            .collect();
        let bounds = balanced_bounds(&weight, ranks);
        Ok(Self {
            ranks,
            slab,
            slots,
            group_len,
            row_len,
            reach,
            bounds,
            pencils: None,
        })
    }

    /// A pencil split of a 3D lattice (docs/distributed.md): `ranks / pieces` blocks
    /// of slabs along the last axis, as [`Self::of_kinds`] splits them, and every
    /// block's planes cut into `pieces` runs of rows along the second axis, balanced
    /// by row count. `y_reach` is the rows a bond reaches along that axis. Refused
    /// (naming the fix) where the lattice is not 3D, `pieces` does not divide `ranks`,
    /// or a piece would get no row.
    pub fn pencils_of_kinds<const D: usize>(
        grid: &crate::lattice::Grid<D>,
        kind: &[crate::coupling::NodeKind],
        layout: Layout,
        ranks: usize,
        pieces: usize,
        y_reach: usize,
    ) -> Result<Self, InputError> {
        let key = "--pencils";
        if D != 3 {
            return Err(InputError::new(
                key,
                format!("a pencil split cuts the last two axes of a 3D lattice; this one is {D}D"),
                "leave out --pencils: a 2D lattice is split in slabs",
            ));
        }
        if pieces == 0 || !ranks.is_multiple_of(pieces) {
            return Err(InputError::new(
                key,
                format!("{pieces} pieces per plane do not divide {ranks} ranks"),
                format!("give a divisor of {ranks}, e.g. {}", square_divisor(ranks)),
            ));
        }
        let per_plane = grid.dims[1];
        // Balanced by node count, as the blocks are: a plane's first and last rows are
        // the lattice's padding.
        let mut weight = vec![0usize; per_plane];
        for (row, slots) in kind.chunks(grid.row_len()).enumerate() {
            weight[row % per_plane] += slots
                .iter()
                .filter(|k| **k != crate::coupling::NodeKind::Absent)
                .count();
        }
        let rows = weight.iter().filter(|&&w| w > 0).count();
        if pieces > rows {
            return Err(InputError::new(
                key,
                format!("{pieces} pieces per plane for a body {rows} rows across"),
                format!("use at most {rows} pieces, or a finer lattice"),
            ));
        }
        let blocks = ranks / pieces;
        let slabs = kind.len().div_ceil(layout.slab);
        if blocks > slabs {
            return Err(InputError::new(
                "mpirun -np",
                format!(
                    "{ranks} ranks in pencils of {pieces} per plane need {blocks} blocks of slabs along the last axis, and the lattice has {slabs} slabs"
                ),
                format!(
                    "use at most {} ranks, more pieces per plane (--pencils), or a finer lattice",
                    slabs * pieces
                ),
            ));
        }
        let mut dec = Self::of_kinds::<D>(grid, kind, layout, blocks)?;
        let weight: Vec<usize> = weight.iter().map(|&w| w.max(1)).collect();
        dec.ranks = ranks;
        dec.pencils = Some(PencilCuts {
            per_plane,
            bounds: balanced_bounds(&weight, pieces),
            reach: y_reach,
        });
        Ok(dec)
    }

    /// Ranks per block of slabs: 1 in a slab split.
    fn pieces(&self) -> usize {
        self.pencils.as_ref().map_or(1, |p| p.pieces())
    }

    /// The block of slabs rank `r` belongs to (`r` itself in a slab split).
    pub fn block(&self, r: usize) -> usize {
        r / self.pieces()
    }

    /// Whether this is a pencil split.
    pub fn is_pencils(&self) -> bool {
        self.pencils.is_some()
    }

    /// The slots rank `r` owns, as ascending disjoint ranges: [`Self::owned`] in a slab
    /// split; in a pencil split, one run of rows per plane of its block.
    pub fn owned_runs(&self, r: usize) -> Vec<Range<usize>> {
        match &self.pencils {
            None => vec![self.owned(r)],
            Some(p) => self.rows_in(self.owned(r), p.rows(r % p.pieces())),
        }
    }

    /// The slots rank `r` reads in a step, as ascending disjoint ranges: [`Self::used`]
    /// in a slab split; in a pencil split, the rows of [`Self::used`]'s span that lie
    /// within one bond reach of its own rows along the second axis.
    pub fn used_runs(&self, r: usize) -> Vec<Range<usize>> {
        match &self.pencils {
            None => vec![self.used(r)],
            Some(p) => self.rows_in(self.used(r), p.read(r % p.pieces())),
        }
    }

    /// The slots of `span` in rows whose place in their plane lies in `ys`, merged
    /// into runs (a plane's consecutive rows are consecutive slots).
    fn rows_in(&self, span: Range<usize>, ys: Range<usize>) -> Vec<Range<usize>> {
        let per_plane = self.pencils.as_ref().map_or(1, |p| p.per_plane);
        let mut out: Vec<Range<usize>> = Vec::new();
        if span.is_empty() {
            return out;
        }
        for row in span.start / self.row_len..span.end.div_ceil(self.row_len) {
            if !ys.contains(&(row % per_plane)) {
                continue;
            }
            let r = (row * self.row_len).max(span.start)..((row + 1) * self.row_len).min(span.end);
            match out.last_mut() {
                Some(last) if last.end == r.start => last.end = r.end,
                _ => out.push(r),
            }
        }
        out
    }

    /// Rank `r`'s neighbours in a pencil split's halo exchange, in rank order: what it
    /// sends each and receives from each. Empty in a slab split, whose exchange is
    /// with the previous and next rank ([`Self::halo_before`], [`Self::halo_after`]).
    pub fn peers(&self, r: usize) -> Vec<Peer> {
        if self.pencils.is_none() {
            return Vec::new();
        }
        let own = self.owned_runs(r);
        let mut peers: Vec<Peer> = Vec::new();
        for q in (0..self.ranks).filter(|&q| q != r) {
            let recv = self.foreign(r, q);
            let send = intersect(&self.used_runs(q), &own);
            if !recv.is_empty() || !send.is_empty() {
                peers.push(Peer {
                    rank: q,
                    send,
                    recv,
                });
            }
        }
        peers
    }

    /// The slots rank `r` reads that rank `q` owns.
    fn foreign(&self, r: usize, q: usize) -> Vec<Range<usize>> {
        intersect(&self.used_runs(r), &self.owned_runs(q))
    }

    /// The slots rank `r` reads or writes in a step: its own, and the halos it
    /// receives from its neighbours.
    pub fn used(&self, r: usize) -> Range<usize> {
        self.halo_before(r).start..self.halo_after(r).end
    }

    /// The slots whose bonds and elements rank `r` builds: [`Self::used`] widened by
    /// `margin` slots on either side (what a node's derived data reads beyond itself:
    /// the elements that make a PD corner unbreakable, the family that sets a surface
    /// factor), within the lattice.
    pub fn held(&self, r: usize, margin: usize) -> Range<usize> {
        let u = self.used(r);
        u.start.saturating_sub(margin)..(u.end + margin).min(self.slots)
    }

    /// [`Self::held`] as runs: in a pencil split, the rows of that span whose place in
    /// their plane lies within `margin_rows` of the rows the rank reads ([`Self::used_runs`]
    /// widened along the second axis as [`Self::held`] widens it along the last).
    pub fn held_runs(&self, r: usize, margin: usize, margin_rows: usize) -> Vec<Range<usize>> {
        match &self.pencils {
            None => vec![self.held(r, margin)],
            Some(p) => {
                let read = p.read(r % p.pieces());
                let ys = read.start.saturating_sub(margin_rows)
                    ..(read.end + margin_rows).min(p.per_plane);
                self.rows_in(self.held(r, margin), ys)
            }
        }
    }

    /// The lattice rows rank `r` owns, as ascending disjoint ranges of row indices
    /// (one in a slab split, one a plane in a pencil split).
    pub fn own_rows(&self, r: usize) -> Vec<Range<usize>> {
        let mut out: Vec<Range<usize>> = Vec::new();
        for o in self.owned_runs(r) {
            let rows = o.start / self.row_len..o.end.div_ceil(self.row_len);
            match out.last_mut() {
                Some(last) if last.end == rows.start => last.end = rows.end,
                _ => out.push(rows),
            }
        }
        out
    }

    /// The rank that owns slot `i` (`i` below the slot count).
    pub fn owner(&self, i: usize) -> usize {
        let slab = i / self.slab;
        let blocks = self.bounds.len() - 1;
        let block = (self.bounds.partition_point(|&b| b <= slab) - 1).min(blocks - 1);
        match &self.pencils {
            None => block,
            Some(p) => block * p.pieces() + p.piece_of((i / self.row_len) % p.per_plane),
        }
    }

    /// The slots rank `r` owns. In a pencil split: the span of its block's slabs,
    /// which it shares with the block's other pieces ([`Self::owned_runs`] gives its
    /// own).
    pub fn owned(&self, r: usize) -> Range<usize> {
        let b = self.block(r);
        (self.bounds[b] * self.slab).min(self.slots)
            ..(self.bounds[b + 1] * self.slab).min(self.slots)
    }

    /// The slots rank `r` receives from rank `r − 1` every step: the end groups of the
    /// previous slab, far enough back for its bonds into `r`'s first slab and for the
    /// elements and backward bonds of `r`'s first rows. Empty for rank 0.
    pub fn halo_before(&self, r: usize) -> Range<usize> {
        let start = self.owned(r).start;
        let b = self.block(r);
        if b == 0 {
            return start..start;
        }
        let prev = (self.bounds[b] - 1) * self.slab;
        let back =
            start.saturating_sub(self.reach + self.group_len) / self.group_len * self.group_len;
        back.max(prev)..start
    }

    /// The slots rank `r` receives from rank `r + 1`: one reach of its first slab.
    /// Empty for the last rank.
    pub fn halo_after(&self, r: usize) -> Range<usize> {
        let end = self.owned(r).end;
        let b = self.block(r);
        if b + 2 == self.bounds.len() {
            return end..end;
        }
        let next = (self.bounds[b + 2] * self.slab).min(self.slots);
        end..(end + self.reach).min(next)
    }

    /// What rank `r` sweeps of the bonds.
    pub fn window(&self, r: usize) -> SweepWindow {
        let b = self.block(r);
        SweepWindow {
            first_slab: self.bounds[b],
            end_slab: self.bounds[b + 1],
            from_slot: self.halo_before(r).start,
            rows: self.pencils.as_ref().map(|p| {
                let (read, own) = (p.read(r % p.pieces()), p.rows(r % p.pieces()));
                crate::pd::force::PencilRows {
                    per_plane: p.per_plane,
                    read: (read.start, read.end),
                    own: (own.start, own.end),
                }
            }),
        }
    }

    /// The lattice rows rank `r` owns.
    pub fn rows(&self, r: usize) -> (usize, usize) {
        let o = self.owned(r);
        (o.start / self.row_len, o.end.div_ceil(self.row_len))
    }

    /// The slabs rank `r` owns (in a pencil split, its block's).
    pub fn slabs(&self, r: usize) -> Range<usize> {
        let b = self.block(r);
        self.bounds[b]..self.bounds[b + 1]
    }

    /// Bytes of displacements rank `r` receives per step (`D` components).
    pub fn halo_bytes(&self, r: usize, dim: usize) -> usize {
        self.halo_slots(r) * dim * 8
    }

    /// Slots rank `r` reads but does not own.
    pub fn halo_slots(&self, r: usize) -> usize {
        match &self.pencils {
            None => self.halo_before(r).len() + self.halo_after(r).len(),
            Some(_) => {
                let len = |v: Vec<Range<usize>>| v.iter().map(|x| x.len()).sum::<usize>();
                len(self.used_runs(r)) - len(self.owned_runs(r))
            }
        }
    }
}

/// What a split run cannot hold yet, refused at start naming the key and the way out:
/// FEM→PD switching (`adaptive`), graded FEM (`graded`), the LPS formulation (`lps`).
/// The one guard of the part build (crate::coupling::Model::build_part) and of the run
/// driver's check, so the two say the same.
pub fn unsupported(adaptive: bool, graded: bool, lps: bool, ranks: usize) -> Option<InputError> {
    let refuse = |key: &str, what: &str, fix: &str| {
        Some(InputError::new(
            key,
            format!("{what} is not available on {ranks} ranks yet"),
            fix,
        ))
    };
    if adaptive {
        return refuse(
            "adaptive",
            "FEM→PD switching",
            "run adaptive cases on one process (without mpirun)",
        );
    }
    if lps {
        return refuse(
            "model.formulation",
            "the LPS (state-based) formulation",
            "run LPS cases on one process, or use formulation = \"bond\"",
        );
    }
    if graded {
        return refuse(
            "fem.coarsen",
            "graded FEM",
            "leave out coarsen, or run on one process",
        );
    }
    None
}

/// Cuts `weight.len()` units into `parts` contiguous runs of about equal weight:
/// part `r` starts at the first unit where the prefix holds r/parts of the total,
/// keeping at least one unit for every part on either side (`parts` at most the
/// units). Returns the `parts + 1` bounds.
fn balanced_bounds(weight: &[usize], parts: usize) -> Vec<usize> {
    let units = weight.len();
    let total: usize = weight.iter().sum();
    let mut bounds = vec![0];
    let mut prefix = 0;
    let mut s = 0;
    for r in 1..parts {
        let lo = bounds[r - 1] + 1;
        let hi = units - (parts - r);
        while s < lo || (s < hi && prefix * parts < r * total) {
            prefix += weight[s];
            s += 1;
        }
        bounds.push(s);
    }
    bounds.push(units);
    bounds
}

/// The slots in both `a` and `b`, each ascending disjoint ranges.
fn intersect(a: &[Range<usize>], b: &[Range<usize>]) -> Vec<Range<usize>> {
    let (mut i, mut j, mut out) = (0, 0, Vec::new());
    while i < a.len() && j < b.len() {
        let lo = a[i].start.max(b[j].start);
        let hi = a[i].end.min(b[j].end);
        if lo < hi {
            out.push(lo..hi);
        }
        if a[i].end < b[j].end {
            i += 1;
        } else {
            j += 1;
        }
    }
    out
}

/// The rows (second axis) a bond of `stencil` reaches: a pencil's halo depth.
pub fn y_reach<const D: usize>(stencil: &crate::lattice::Stencil<D>) -> usize {
    stencil
        .offsets
        .iter()
        .map(|o| o.cell.get(1).map_or(0, |c| c.unsigned_abs() as usize))
        .max()
        .unwrap_or(0)
}

/// The divisor of `n` nearest its square root from below: the pieces per plane of the
/// squarest pencil grid.
pub fn square_divisor(n: usize) -> usize {
    (1..=n)
        .filter(|&d| n.is_multiple_of(d) && d * d <= n)
        .max()
        .unwrap_or(1)
}

/// The lattice rows (of `row_len` slots) whose terms this process sums: every row on
/// one process, its own on several ranks (a slab and a pencil own whole rows).
pub fn own_rows(part: Option<&Part>, slots: usize, row_len: usize) -> Vec<Range<usize>> {
    let rows_of = |o: &Range<usize>| o.start / row_len..o.end.div_ceil(row_len);
    match part {
        None => vec![rows_of(&(0..slots))],
        Some(p) => p.owned_runs().iter().map(rows_of).collect(),
    }
}

/// Per quantity `q < nq` (at most 4), the sum over the slots of `rows` of `f(q, i)`:
/// each lattice row summed in slot order, the row totals added exactly
/// ([`ExactSum`]). No thread count and no split into slabs or pencils changes the
/// bits, since the rows are units that no split cuts and exact sums have no order.
/// Not yet joined across ranks ([`reduce_exact`]).
pub fn row_exact_sums(
    rows: &[Range<usize>],
    row_len: usize,
    nq: usize,
    f: impl Fn(usize, usize) -> f64 + Sync + Send,
) -> Vec<ExactSum> {
    row_totals_exact(rows, nq, |row, t| {
        for i in row * row_len..(row + 1) * row_len {
            for (q, tq) in t.iter_mut().enumerate().take(nq) {
                *tq += f(q, i);
            }
        }
    })
}

/// [`row_exact_sums`] with each row's totals from `total(row, &mut t)` (`t` zeroed,
/// its first `nq` entries the row's totals).
pub fn row_totals_exact(
    rows: &[Range<usize>],
    nq: usize,
    total: impl Fn(usize, &mut [f64; 4]) + Sync + Send,
) -> Vec<ExactSum> {
    use rayon::prelude::*;
    assert!(nq <= 4, "at most 4 quantities");
    rows.par_iter()
        .flat_map_iter(|r| r.clone())
        .fold(
            || vec![ExactSum::new(); nq],
            |mut acc, row| {
                let mut t = [0.0; 4];
                total(row, &mut t);
                for (a, &v) in acc.iter_mut().zip(&t) {
                    a.add(v);
                }
                acc
            },
        )
        .reduce(
            || vec![ExactSum::new(); nq],
            |mut a, b| {
                for (x, y) in a.iter_mut().zip(&b) {
                    x.merge(y);
                }
                a
            },
        )
}

/// Joins every rank's `sums` into the whole run's, on every rank, and sums `extra`
/// over the ranks in the same message (values that add exactly: each from one rank,
/// or integers). One collective; nothing on one process.
pub fn reduce_exact(part: Option<&Part>, sums: &mut [ExactSum], extra: &mut [f64]) {
    if part.is_none() {
        return;
    }
    let mut words = Vec::with_capacity(sums.len() * ExactSum::WORDS + extra.len());
    for s in sums.iter() {
        s.to_words(&mut words);
    }
    words.extend_from_slice(extra);
    ops::all_sum(&mut words);
    for (s, w) in sums.iter_mut().zip(words.chunks(ExactSum::WORDS)) {
        *s = ExactSum::from_words(w);
    }
    let at = sums.len() * ExactSum::WORDS;
    extra.copy_from_slice(&words[at..]);
}

/// `Σ_i f(q, i)` over every slot, for each quantity `q < nq`, with the summation tree of
/// [`crate::solver::linalg::sum_by`]: chunks of 4,096 slots, each summed in slot
/// order, then the chunk sums in order. On several ranks each chunk is summed by the
/// rank its first slot belongs to; a chunk that runs into the next rank's slots gets
/// their terms from that rank (one message of at most 4,095 × `nq` values), so the
/// result is the one-process sum to the bit. ADR's damping estimate is sensitive
/// enough to its rounding that a different tree changes where it stops (the coupled
/// plate in tension took 405 instead of 517 iterations and ended 4× less accurate), so
/// this keeps the tree the solver was validated with.
pub fn chunk_sums(
    part: Option<&Part>,
    slots: usize,
    nq: usize,
    f: impl Fn(usize, usize) -> f64 + Sync + Send,
) -> Vec<f64> {
    match part {
        None => range_chunk_sums(None, slots, |_| 0..slots, nq, f),
        Some(p) => range_chunk_sums(Some(p), slots, |r| p.dec.owned(r), nq, f),
    }
}

/// [`chunk_sums`] over any index space `0..n` split in contiguous ranges, rank `r`
/// holding the terms of `owned(r)` (the free unknowns of a distributed static solve,
/// say). A chunk may cross into the next rank but no further: every rank that has a
/// next one must own the rest of the chunk its range starts in
/// ([`chunk_tree_fits`]).
pub fn range_chunk_sums(
    part: Option<&Part>,
    n: usize,
    owned: impl Fn(usize) -> Range<usize>,
    nq: usize,
    f: impl Fn(usize, usize) -> f64 + Sync + Send,
) -> Vec<f64> {
    use crate::solver::linalg::{sum_by, CHUNK};
    use rayon::prelude::*;
    let Some(p) = part else {
        return (0..nq).map(|q| sum_by(n, |i| f(q, i))).collect();
    };
    let own = owned(p.rank);
    // The terms of the previous rank's last chunk that lie here.
    let head = own.start..(own.start.div_ceil(CHUNK) * CHUNK).min(own.end);
    let first = own.start.div_ceil(CHUNK);
    let end = own.end.div_ceil(CHUNK);
    let tail_len = (end * CHUNK).min(n).saturating_sub(own.end);
    let sent: Vec<f64> = (0..nq)
        .flat_map(|q| head.clone().map(move |i| (q, i)))
        .map(|(q, i)| f(q, i))
        .collect();
    let tail = ops::pass_down(p, &sent, nq * tail_len);
    let local: Vec<f64> = (0..nq)
        .flat_map(|q| (first..end).map(move |c| (q, c)))
        .collect::<Vec<_>>()
        .into_par_iter()
        .map(|(q, c)| {
            let (lo, hi) = (c * CHUNK, ((c + 1) * CHUNK).min(n));
            let mine = (lo..hi.min(own.end)).map(|i| f(q, i));
            let theirs = if hi > own.end {
                &tail[q * tail_len..(q + 1) * tail_len]
            } else {
                &tail[0..0]
            };
            mine.chain(theirs.iter().copied()).sum()
        })
        .collect();
    let chunks = |r: usize| {
        let o = owned(r);
        o.end.div_ceil(CHUNK) - o.start.div_ceil(CHUNK)
    };
    let counts: Vec<usize> = (0..p.dec.ranks).map(|r| nq * chunks(r)).collect();
    let all = ops::gather_vec(&local, &counts);
    let mut ordered: Vec<Vec<f64>> = vec![Vec::new(); nq];
    let mut at = 0;
    for r in 0..p.dec.ranks {
        let n = chunks(r);
        for list in ordered.iter_mut() {
            list.extend_from_slice(&all[at..at + n]);
            at += n;
        }
    }
    ordered.iter().map(|l| l.iter().sum()).collect()
}

/// `Σ` of per-row totals, for rows of `row_len` slots: `totals(rows)` gives the totals
/// of the rows in `rows`, each summed on its own, and they are added exactly
/// ([`ExactSum`]). On several ranks each rank gives its own rows' and one reduction
/// joins them: the one-process sum to the bit, in slabs or pencils. Collective.
pub fn row_sum(
    part: Option<&Part>,
    slots: usize,
    row_len: usize,
    totals: impl Fn(Range<usize>) -> Vec<f64>,
) -> f64 {
    let mut acc = [ExactSum::new()];
    for rows in own_rows(part, slots, row_len) {
        for t in totals(rows) {
            acc[0].add(t);
        }
    }
    reduce_exact(part, &mut acc, &mut []);
    acc[0].value()
}

/// Whether contiguous ranges `owned` (in rank order) suit [`range_chunk_sums`]: no
/// 4,096-term chunk spans more than two ranks. The bond sweep's slabs hold at least
/// that many slots, so a slot split always fits; a split of the free unknowns can
/// fail only where a rank owns almost none.
pub fn chunk_tree_fits(owned: &[Range<usize>]) -> bool {
    use crate::solver::linalg::CHUNK;
    owned
        .iter()
        .take(owned.len().saturating_sub(1))
        .all(|o| o.end >= o.start.div_ceil(CHUNK) * CHUNK)
}

/// This process's part in a distributed run: the split and its rank.
#[derive(Clone, Debug)]
pub struct Part {
    /// The split.
    pub dec: Decomposition,
    /// This process's rank.
    pub rank: usize,
    /// Its own slots as runs ([`Decomposition::owned_runs`]), kept: the kicks read
    /// them every step.
    own: Vec<Range<usize>>,
    /// Its halo exchange in a pencil split ([`Decomposition::peers`]), kept for the
    /// same reason; empty in a slab split.
    peers: Vec<Peer>,
}

impl Part {
    /// Rank `rank`'s part of the split `dec`.
    pub fn new(dec: Decomposition, rank: usize) -> Self {
        Self {
            own: dec.owned_runs(rank),
            peers: dec.peers(rank),
            dec,
            rank,
        }
    }

    /// Rank `rank`'s part of `model` split across `ranks`; the model then sweeps only
    /// that part's bonds and elements.
    pub fn split<const D: usize>(
        model: &mut Model<D>,
        rank: usize,
        ranks: usize,
        pieces: usize,
    ) -> Result<Self, InputError> {
        let part = Self::new(Decomposition::new(model, ranks, pieces)?, rank);
        part.apply(model);
        Ok(part)
    }

    /// Makes `model` sweep only this part's bonds and elements.
    pub fn apply<const D: usize>(&self, model: &mut Model<D>) {
        model.bonds.window = Some(self.dec.window(self.rank));
        model.fem.row_window = Some(self.dec.own_rows(self.rank));
    }

    /// Whether this is rank 0, the one that writes the outputs.
    pub fn is_root(&self) -> bool {
        self.rank == 0
    }

    /// The slots this rank owns (in a pencil split, its block's span:
    /// [`Self::owned_runs`] gives its own).
    pub fn owned(&self) -> Range<usize> {
        self.dec.owned(self.rank)
    }

    /// The slots this rank owns, as ascending disjoint ranges.
    pub fn owned_runs(&self) -> &[Range<usize>] {
        &self.own
    }

    /// Its neighbours in a pencil split's halo exchange (empty in a slab split).
    pub fn peers(&self) -> &[Peer] {
        &self.peers
    }
}

/// The message layer of a distributed run: the collective operations of [`ops`] on
/// more than one process. Implemented on MPI by `pdfem::mpi` (cargo feature `mpi` of the
/// `pdfem` package); every wait has a deadline there, so that a rank that died or hangs
/// stops the job with a message instead of leaving the others waiting.
///
/// Implementations are called from one thread at a time, never from inside a parallel
/// loop. Each method's contract is that of the function of the same name in [`ops`].
pub trait Transport: Send + Sync {
    /// `(rank, ranks)` of this process.
    fn world(&self) -> (usize, usize);
    /// Whether every rank reports `ok`.
    fn agree(&self, ok: bool) -> bool;
    /// Element-wise sum over the ranks, in place.
    fn all_sum(&self, buf: &mut [f64]);
    /// Element-wise maximum over the ranks, in place.
    fn all_max(&self, buf: &mut [f64]);
    /// Every rank's `local`, concatenated in rank order, on every rank.
    fn gather_vec(&self, local: &[f64], counts: &[usize]) -> Vec<f64>;
    /// Every rank's `local`, concatenated in rank order, on rank 0 only.
    fn gather_root(&self, local: &[f64], counts: &[usize]) -> Vec<f64>;
    /// The halo exchange of `planes` (per-slot arrays).
    fn exchange(&self, part: &Part, planes: &mut [&mut [f64]]);
    /// The halo exchange of a vector split by rows.
    fn share_rows(
        &self,
        part: &Part,
        v: &mut [f64],
        own: &[Range<usize>],
        readable: &[Range<usize>],
    );
    /// Gathers every rank's owned part of `planes` on rank 0.
    fn gather_f64(&self, part: &Part, planes: &mut [&mut [f64]]);
    /// Gathers every rank's owned part of `planes` on rank 0.
    fn gather_u64(&self, part: &Part, planes: &mut [&mut [u64]]);
    /// Sends `up` to the previous rank; returns the `n` values the next rank sent.
    fn pass_down(&self, part: &Part, up: &[f64], n: usize) -> Vec<f64>;
    /// Seconds spent in halo exchanges since the last call (s).
    fn take_exchange_seconds(&self) -> f64;
}

static TRANSPORT: OnceLock<Box<dyn Transport>> = OnceLock::new();

/// Installs the message layer, once per process, before any run starts; a second call
/// is refused (returns false) and changes nothing.
pub fn install(transport: Box<dyn Transport>) -> bool {
    TRANSPORT.set(transport).is_ok()
}

fn transport() -> Option<&'static dyn Transport> {
    TRANSPORT.get().map(|t| t.as_ref())
}

static PENCILS: OnceLock<usize> = OnceLock::new();

/// Sets, once at start, the pieces every plane's rows are cut into when a 3D explicit
/// run splits in pencils (`pdfem run --pencils Q`; 1: slabs). A process-wide choice,
/// like [`world`]: it changes how the ranks share the lattice, never the result.
/// `false` when it was set already.
pub fn set_pencils(pieces: usize) -> bool {
    PENCILS.set(pieces.max(1)).is_ok()
}

/// The pieces per plane of this process's runs ([`set_pencils`]; 1: slabs).
pub fn pencils() -> usize {
    PENCILS.get().copied().unwrap_or(1)
}

/// The world this process runs in, when it was started under `mpirun` (by a binary
/// built with the `mpi` feature): `(rank, ranks)`; `None` for a plain process.
pub fn world() -> Option<(usize, usize)> {
    transport().map(|t| t.world())
}

/// The collective operations a distributed run needs, each a no-op on one process.
pub mod ops {
    use super::{transport, Part};
    use std::ops::Range;

    /// Whether every rank reports `ok`.
    pub fn agree(ok: bool) -> bool {
        transport().map_or(ok, |t| t.agree(ok))
    }
    /// Element-wise sum over the ranks, in place. Exact where each entry is nonzero on
    /// at most one rank (the assembly of per-node values).
    pub fn all_sum(buf: &mut [f64]) {
        if let Some(t) = transport() {
            t.all_sum(buf)
        }
    }
    /// Element-wise maximum over the ranks, in place.
    pub fn all_max(buf: &mut [f64]) {
        if let Some(t) = transport() {
            t.all_max(buf)
        }
    }
    /// Every rank's `local`, concatenated in rank order, on every rank; `counts[r]` is
    /// rank r's length (each rank derives them from the split, so they need no message).
    pub fn gather_vec(local: &[f64], counts: &[usize]) -> Vec<f64> {
        match transport() {
            Some(t) => t.gather_vec(local, counts),
            None => local.to_vec(),
        }
    }
    /// Every rank's `local`, concatenated in rank order, on rank 0 (empty elsewhere):
    /// for what only rank 0 reads, such as the fields of a picture.
    pub fn gather_root(local: &[f64], counts: &[usize]) -> Vec<f64> {
        match transport() {
            Some(t) => t.gather_root(local, counts),
            None => local.to_vec(),
        }
    }
    /// The halo exchange: sends this rank's owned slots that its neighbours need and
    /// receives theirs into `planes` (each a per-slot array).
    pub fn exchange(part: &Part, planes: &mut [&mut [f64]]) {
        if let Some(t) = transport() {
            t.exchange(part, planes)
        }
    }
    /// The halo exchange of a vector split by rows: rank `q` computes `own[q]` and
    /// reads `readable[q]`, which reaches no further than its neighbours' rows.
    pub fn share_rows(part: &Part, v: &mut [f64], own: &[Range<usize>], readable: &[Range<usize>]) {
        if let Some(t) = transport() {
            t.share_rows(part, v, own, readable)
        }
    }
    /// Gathers every rank's owned part of `planes` on rank 0.
    pub fn gather_f64(part: &Part, planes: &mut [&mut [f64]]) {
        if let Some(t) = transport() {
            t.gather_f64(part, planes)
        }
    }
    /// Gathers every rank's owned part of `planes` on rank 0.
    pub fn gather_u64(part: &Part, planes: &mut [&mut [u64]]) {
        if let Some(t) = transport() {
            t.gather_u64(part, planes)
        }
    }
    /// What the next rank sent down (`n` values); zeros on one process.
    pub fn pass_down(part: &Part, up: &[f64], n: usize) -> Vec<f64> {
        match transport() {
            Some(t) => t.pass_down(part, up, n),
            None => vec![0.0; n],
        }
    }
    /// Seconds spent in halo exchanges since the last call (s).
    pub fn take_exchange_seconds() -> f64 {
        transport().map_or(0.0, |t| t.take_exchange_seconds())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dec(slabs: usize, ranks: usize) -> Decomposition {
        let slab = 400;
        let mut bounds: Vec<usize> = (0..ranks).map(|r| r * slabs / ranks).collect();
        bounds.push(slabs);
        Decomposition {
            ranks,
            slab,
            slots: slabs * slab - 37,
            group_len: 100,
            row_len: 50,
            reach: 160,
            bounds,
            pencils: None,
        }
    }

    #[test]
    fn owned_ranges_tile_the_lattice_and_halos_come_from_the_neighbours() {
        for ranks in 1..=5 {
            let d = dec(7, ranks);
            let mut next = 0;
            for r in 0..ranks {
                let o = d.owned(r);
                assert_eq!(o.start, next);
                assert!(!o.is_empty());
                next = o.end;
                if r > 0 {
                    let h = d.halo_before(r);
                    let p = d.owned(r - 1);
                    assert!(
                        h.start >= p.start && h.end == p.end,
                        "rank {r}: {h:?} in {p:?}"
                    );
                    // Far enough back for one reach and the group the reach starts in.
                    assert!(h.len() >= d.reach.min(p.len()));
                    assert_eq!(h.start % d.group_len, 0);
                }
                if r + 1 < ranks {
                    let h = d.halo_after(r);
                    assert!(h.start == o.end && h.end <= d.owned(r + 1).end);
                }
            }
            assert_eq!(next, d.slots);
            for i in (0..d.slots).step_by(97) {
                assert!(
                    d.owned(d.owner(i)).contains(&i),
                    "slot {i} on {ranks} ranks"
                );
            }
        }
    }

    #[test]
    fn pencils_tile_the_lattice_read_every_neighbour_and_agree_on_their_messages() {
        use crate::coupling::NodeKind;
        let (cells, pad, reach) = ([26usize, 17, 40], 3usize, 3isize);
        let grid = crate::lattice::Grid::<3>::new([0.0; 3], cells, 1.0, pad);
        let d = grid.dims;
        let index = |i: usize| [i % d[0], (i / d[0]) % d[1], i / (d[0] * d[1])];
        let kind: Vec<NodeKind> = (0..grid.slots())
            .map(
                |i| match (0..3).all(|a| (pad..d[a] - pad).contains(&index(i)[a])) {
                    true => NodeKind::Pd,
                    false => NodeKind::Absent,
                },
            )
            .collect();
        let row_len = d[0];
        let group_len = 256usize.div_ceil(row_len) * row_len;
        let forward = (reach as usize) * (d[0] * d[1] + d[0] + 1);
        let layout = Layout {
            slab: forward.max(4096).div_ceil(group_len) * group_len,
            group_len,
            row_len,
            reach: forward,
        };
        for (ranks, pieces) in [(2, 2), (3, 3), (4, 2), (6, 3), (6, 2), (8, 4)] {
            let dec =
                Decomposition::pencils_of_kinds(&grid, &kind, layout, ranks, pieces, 3).unwrap();
            let mut owner = vec![usize::MAX; grid.slots()];
            for r in 0..ranks {
                for i in dec.owned_runs(r).into_iter().flatten() {
                    assert_eq!(owner[i], usize::MAX, "slot {i} owned twice");
                    owner[i] = r;
                    assert_eq!(dec.owner(i), r);
                }
            }
            assert!(owner.iter().all(|&o| o < ranks), "every slot has an owner");
            // Balanced: the pieces' node counts differ by at most a row per plane.
            let nodes = |r: usize| {
                let runs = dec.owned_runs(r);
                runs.into_iter()
                    .flatten()
                    .filter(|&i| kind[i] == NodeKind::Pd)
                    .count()
            };
            let counts: Vec<usize> = (0..ranks).map(nodes).collect();
            let per_block = |b: usize| &counts[b * pieces..(b + 1) * pieces];
            for b in 0..ranks / pieces {
                let (lo, hi) = (per_block(b).iter().min(), per_block(b).iter().max());
                assert!(
                    hi.unwrap() - lo.unwrap() <= cells[0] * cells[2],
                    "{counts:?}"
                );
            }
            for r in 0..ranks {
                let mut reads = vec![false; grid.slots()];
                for i in dec.used_runs(r).into_iter().flatten() {
                    reads[i] = true;
                }
                // Every node within a bond's reach of an own node is read.
                for i in dec.owned_runs(r).into_iter().flatten() {
                    if kind[i] != NodeKind::Pd {
                        continue;
                    }
                    for dz in -reach..=reach {
                        for dy in -reach..=reach {
                            for dx in -reach..=reach {
                                let j = i as isize
                                    + dx
                                    + dy * d[0] as isize
                                    + dz * (d[0] * d[1]) as isize;
                                let j = j as usize;
                                if kind[j] == NodeKind::Pd {
                                    assert!(reads[j], "{ranks}x{pieces}: rank {r} misses {j}");
                                }
                            }
                        }
                    }
                }
                // What r receives from q is what q sends r, and r owns what it sends.
                for p in dec.peers(r) {
                    let back = dec.peers(p.rank);
                    let theirs = back.iter().find(|b| b.rank == r).unwrap();
                    assert_eq!(p.recv, theirs.send);
                    assert_eq!(p.send, theirs.recv);
                    assert!(p.send.iter().flat_map(|x| x.clone()).all(|i| owner[i] == r));
                }
                let got: usize = dec
                    .peers(r)
                    .iter()
                    .map(|p| p.recv.iter().map(|x| x.len()).sum::<usize>())
                    .sum();
                assert_eq!(got, dec.halo_slots(r), "the halo is what the peers send");
            }
        }
        let refuse = |ranks, pieces| {
            Decomposition::pencils_of_kinds(&grid, &kind, layout, ranks, pieces, 3)
                .unwrap_err()
                .to_string()
        };
        assert!(refuse(6, 4).contains("do not divide"));
        assert!(
            refuse(20, 2).contains("need 10 blocks"),
            "{}",
            refuse(20, 2)
        );
        assert!(refuse(40, 20).contains("at most 17 pieces"));
    }

    #[test]
    fn row_sums_do_not_depend_on_the_split() {
        let row_len = 37;
        let x: Vec<f64> = (0..row_len * 271)
            .map(|i| ((i * 7919) % 1000) as f64 * 1e-3 + 1e-9)
            .collect();
        let rows = x.len() / row_len;
        let sum = |runs: &[Range<usize>]| {
            row_exact_sums(
                runs,
                row_len,
                2,
                |q, i| if q == 0 { x[i] * x[i] } else { -x[i] },
            )
        };
        let whole = sum(std::slice::from_ref(&(0..rows)));
        // Any rows in any pieces, joined exactly: pencils cut each plane's rows.
        for parts in 1..=5 {
            let mut joined = vec![ExactSum::new(); 2];
            for p in 0..parts {
                let runs: Vec<Range<usize>> = (p..rows).step_by(parts).map(|r| r..r + 1).collect();
                for (j, s) in joined.iter_mut().zip(sum(&runs)) {
                    j.merge(&s);
                }
            }
            for (j, w) in joined.iter().zip(&whole) {
                assert_eq!(j.value().to_bits(), w.value().to_bits());
            }
        }
        let plain: f64 = x.iter().map(|v| v * v).sum();
        assert!((whole[0].value() - plain).abs() <= 1e-12 * plain);
    }
}
