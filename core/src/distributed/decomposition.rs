//! How the lattice's slots are cut among the ranks: slabs along the last axis and, in
//! 3D, pencils; what each rank owns, reads and exchanges.

use crate::error::InputError;
use crate::lattice::{Layout, NodeKind, PencilRows, SweepWindow};
use std::ops::Range;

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
    /// The split of a lattice whose slots hold `kind`, swept in `layout`'s slabs,
    /// balancing the present nodes per rank; refused (naming the fix) when a rank would
    /// get no slab. Known before the bonds are built: a rank builds only the part the
    /// split gives it (crate::coupling::Model::build_part).
    pub fn of_kinds<const D: usize>(
        grid: &crate::lattice::Grid<D>,
        kind: &[NodeKind],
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
                    .filter(|k| **k != NodeKind::Absent)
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
        kind: &[NodeKind],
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
            weight[row % per_plane] += slots.iter().filter(|k| **k != NodeKind::Absent).count();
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
                PencilRows {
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
        use NodeKind;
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
}
