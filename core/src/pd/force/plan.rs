//! The sweep plan: how the bond loop splits the stencil (along the row, into later
//! rows, backward to non-PD nodes) and the lattice (groups of rows, slabs), fixed by
//! the lattice and the node kinds for a whole run.

use super::*;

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
    pub(super) group: usize,
    /// Slots per slab: whole groups, at least the longest reach into later rows.
    pub(crate) slab: usize,
}

impl SweepPlan {
    /// The stencil as opposite pairs `(k, −k)`, each once, in the order the paired
    /// gathers add them (forward along the row, then into later rows).
    pub(crate) fn pairs(&self) -> Vec<(usize, usize)> {
        self.along
            .iter()
            .chain(&self.ahead)
            .map(|&k| (k, self.opposite[k]))
            .collect()
    }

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
