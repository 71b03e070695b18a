//! How the engine walks the lattice's slots: what each slot holds, the runs of rows the
//! sweeps visit, and the units (groups of rows, slabs) and windows that the bond sweep
//! and a distributed split share. The layer every sweep (bonds, elements, a future GPU
//! kernel) and the split stand on; it knows no bond and no element.

/// What a lattice slot holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum NodeKind {
    /// No node (halo, hole, outside the body).
    Absent = 0,
    /// A peridynamic point.
    Pd = 1,
    /// A finite-element node.
    Fem = 2,
}

/// The units the bond sweep walks the slots in, which a distributed split follows
/// (whole slabs, whole groups of rows).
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

/// The part of the lattice one process sweeps in a distributed run (crate::distributed):
/// its own slabs `first_slab..end_slab`, and from the slab before them only the groups
/// from slot `from_slot` on, whose bonds reach into the first own slab. Sweeping those
/// again here, rather than receiving their forces, keeps every node's sum in the order
/// of the one-process sweep, so the forces are the same bits on any rank count.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SweepWindow {
    /// The first slab this process owns.
    pub first_slab: usize,
    /// One past the last slab it owns.
    pub end_slab: usize,
    /// The first slot of the previous slab to sweep again (a group boundary).
    pub from_slot: usize,
    /// In a pencil split, the rows of each plane the part reads and owns; `None`: whole
    /// slabs, as one process.
    pub rows: Option<PencilRows>,
}

/// A pencil's rows in every plane (a row's place in its plane is `row % per_plane`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PencilRows {
    /// Rows per plane.
    pub per_plane: usize,
    /// The rows it reads, whose forces the sweep clears: its own and one reach around.
    pub read: (usize, usize),
    /// The rows it owns. Elsewhere the sweep runs only the bonds that reach them.
    pub own: (usize, usize),
}

/// Per lattice row of `row_len` slots: the half-open slot ranges where `mask` holds
/// (the runs of PD points or of FEM nodes that the sweeps visit).
pub fn runs_of(mask: &[bool], row_len: usize) -> Vec<Vec<(usize, usize)>> {
    (0..mask.len() / row_len)
        .map(|r| {
            let mut v = Vec::new();
            let (mut i, end) = (r * row_len, (r + 1) * row_len);
            while i < end {
                if mask[i] {
                    let a = i;
                    while i < end && mask[i] {
                        i += 1;
                    }
                    v.push((a, i));
                } else {
                    i += 1;
                }
            }
            v
        })
        .collect()
}

/// Splits `planes` (each `slots` long) into rows of `row_len`: `out[r][p]`.
pub fn row_slices<'a, T>(planes: &mut [&'a mut [T]], row_len: usize) -> Vec<Vec<&'a mut [T]>> {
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

/// The cells of the lattice that hold a finite element, as a sweep over nodes sees
/// them: `has_element[b]` for the element whose lowest corner is slot `b`, and the
/// slot offsets of an element's corners from that slot. The FEM layer owns the
/// elements (crate::fem); this view is what the PD layer needs of them (the LPS
/// dilatation of an FEM node is the trace of its elements' strain).
#[derive(Clone, Copy, Debug)]
pub struct ElementCells<'a> {
    /// Per slot: whether an element has its lowest corner there.
    pub has_element: &'a [bool],
    /// The slot offsets of an element's `2^D` corners from its lowest one.
    pub corner_delta: &'a [isize],
}
