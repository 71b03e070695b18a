/// A uniform, cell-centred, padded lattice in `D` dimensions.
///
/// Slots are numbered in lattice order with axis 0 fastest: slot
/// `Σ_d m_d · strides[d]` for the padded multi-index `m`. A "row" is the set of slots
/// that share every index but the first; rows are the unit of parallel work.
#[derive(Clone, Debug, PartialEq)]
pub struct Grid<const D: usize> {
    /// Lattice spacing Δ (m).
    pub spacing: f64,
    /// Lower corner of the bounding box that the lattice covers (m).
    pub origin: [f64; D],
    /// Nodes per axis inside the bounding box.
    pub cells: [usize; D],
    /// Halo width in slots on each side of each axis.
    pub pad: usize,
    /// Padded extent per axis: `cells + 2 pad`.
    pub dims: [usize; D],
    /// Slot stride per axis.
    pub strides: [usize; D],
}

impl<const D: usize> Grid<D> {
    /// A lattice of spacing `spacing` over the box `[lo, hi]`, with a halo of `pad` slots.
    /// The node count per axis is the box side over Δ, rounded to the nearest integer
    /// (at least 1), so a box that is a whole number of spacings is covered exactly.
    pub fn over_box(lo: [f64; D], hi: [f64; D], spacing: f64, pad: usize) -> Self {
        let cells = std::array::from_fn(|d| (((hi[d] - lo[d]) / spacing).round() as usize).max(1));
        Self::new(lo, cells, spacing, pad)
    }

    /// A lattice with `cells[d]` nodes along axis `d`, the first node centre at
    /// `origin + Δ/2`.
    pub fn new(origin: [f64; D], cells: [usize; D], spacing: f64, pad: usize) -> Self {
        let dims: [usize; D] = std::array::from_fn(|d| cells[d] + 2 * pad);
        let mut strides = [1usize; D];
        for d in 1..D {
            strides[d] = strides[d - 1] * dims[d - 1];
        }
        Self {
            spacing,
            origin,
            cells,
            pad,
            dims,
            strides,
        }
    }

    /// Number of slots, halo included.
    pub fn slots(&self) -> usize {
        self.dims.iter().product()
    }

    /// Number of nodes inside the bounding box (halo excluded).
    pub fn box_nodes(&self) -> usize {
        self.cells.iter().product()
    }

    /// Slots per row (the padded extent of axis 0).
    pub fn row_len(&self) -> usize {
        self.dims[0]
    }

    /// Padded multi-index of a slot.
    pub fn multi_index(&self, slot: usize) -> [usize; D] {
        let mut rest = slot;
        let mut m = [0usize; D];
        for d in (0..D).rev() {
            m[d] = rest / self.strides[d];
            rest %= self.strides[d];
        }
        m
    }

    /// Slot of a padded multi-index.
    pub fn slot(&self, m: [usize; D]) -> usize {
        (0..D).map(|d| m[d] * self.strides[d]).sum()
    }

    /// Slot of the node with unpadded index `c` (0-based inside the box).
    pub fn slot_of_cell(&self, c: [usize; D]) -> usize {
        self.slot(std::array::from_fn(|d| c[d] + self.pad))
    }

    /// Reference position of a slot's node (m).
    pub fn position(&self, slot: usize) -> [f64; D] {
        let m = self.multi_index(slot);
        std::array::from_fn(|d| {
            self.origin[d] + ((m[d] as f64 - self.pad as f64) + 0.5) * self.spacing
        })
    }

    /// Whether a slot lies in the halo (never a node).
    pub fn in_halo(&self, slot: usize) -> bool {
        let m = self.multi_index(slot);
        (0..D).any(|d| m[d] < self.pad || m[d] >= self.pad + self.cells[d])
    }

    /// Linear slot offset of a lattice offset.
    pub fn delta(&self, offset: [i32; D]) -> isize {
        (0..D)
            .map(|d| offset[d] as isize * self.strides[d] as isize)
            .sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slot_and_position_round_trip() {
        let g = Grid::<2>::new([0.0, -1.0], [4, 3], 0.5, 2);
        assert_eq!(g.dims, [8, 7]);
        let s = g.slot_of_cell([1, 2]);
        assert_eq!(g.multi_index(s), [3, 4]);
        let p = g.position(s);
        assert!((p[0] - 0.75).abs() < 1e-15 && (p[1] - 0.25).abs() < 1e-15);
        assert!(!g.in_halo(s));
        assert!(g.in_halo(0));
    }

    #[test]
    fn box_side_that_is_whole_spacings_is_covered_exactly() {
        let g = Grid::<3>::over_box([0.0; 3], [1.0, 0.5, 0.25], 0.05, 1);
        assert_eq!(g.cells, [20, 10, 5]);
    }
}
