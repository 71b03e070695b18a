//! The bond stencil: the lattice offsets within a horizon, their partial volumes and
//! kernel shapes.

use super::Grid;
use crate::material::Kernel;

/// One lattice offset of the bond stencil: the bond from a node to the node `cell`
/// lattice steps away. Everything a bond needs that does not change in time lives here,
/// once per offset rather than once per bond.
#[derive(Clone, Debug, PartialEq)]
pub struct Offset<const D: usize> {
    /// Offset in lattice steps.
    pub cell: [i32; D],
    /// Slot offset: the neighbour of slot `i` is slot `i + delta`.
    pub delta: isize,
    /// Reference bond vector ξ (m).
    pub xi: [f64; D],
    /// Reference bond length |ξ| (m).
    pub length: f64,
    /// Partial-volume factor β (docs/model.md §1): the share of the neighbour's cell inside
    /// the horizon.
    pub volume_factor: f64,
    /// Kernel shape g(|ξ|), clamped at zero.
    pub shape: f64,
}

/// The bond stencil: every lattice offset within δ + Δ/2 whose bond carries force
/// (β > 0 and g > 0). Offsets are stored so that offset `k` and its opposite are
/// mirror images: `opposite(k) = len − 1 − k`.
#[derive(Clone, Debug, PartialEq)]
pub struct Stencil<const D: usize> {
    /// The offsets, sorted by slot delta.
    pub offsets: Vec<Offset<D>>,
    /// Horizon δ (m).
    pub horizon: f64,
}

/// Partial-volume factor of the standard rule (docs/model.md §1): 1 up to δ − Δ/2, then a
/// linear fall to 0 at δ + Δ/2.
pub fn volume_factor(length: f64, horizon: f64, spacing: f64) -> f64 {
    if length <= horizon - 0.5 * spacing {
        1.0
    } else if length < horizon + 0.5 * spacing {
        (horizon + 0.5 * spacing - length) / spacing
    } else {
        0.0
    }
}

/// The length (m) at and beyond which a bond of `kernel` carries no force: where the
/// partial volume or the kernel reaches zero, whichever comes first.
pub fn bond_cutoff(horizon: f64, spacing: f64, kernel: Kernel) -> f64 {
    match kernel {
        Kernel::Constant => horizon + 0.5 * spacing,
        Kernel::LongRange => horizon,
    }
}

/// The farthest a bond of `kernel` reaches along one lattice axis, in lattice steps
/// ([`Stencil::reach`] without building the stencil): the largest r whose axis offset
/// r·Δ carries force (β > 0 and g > 0). An offset with an axis component r is at least
/// r·Δ long, and β and g only fall with length, so no other offset reaches farther.
pub fn axis_reach(horizon: f64, spacing: f64, kernel: Kernel) -> usize {
    // The farthest offset the stencil's loop looks at: the halo is one step wider.
    let most = halo_width(horizon, spacing) - 1;
    (1..=most)
        .rev()
        .find(|&r| {
            let length = r as f64 * spacing;
            volume_factor(length, horizon, spacing) > 0.0 && kernel.shape(length, horizon) > 0.0
        })
        .unwrap_or(0)
}

/// Halo width (slots) that a horizon needs: every offset of the stencil must stay
/// inside the padded grid.
pub fn halo_width(horizon: f64, spacing: f64) -> usize {
    ((horizon / spacing) + 0.5).floor() as usize + 1
}

impl<const D: usize> Stencil<D> {
    /// The farthest a bond reaches along any one axis, in lattice steps.
    pub fn reach(&self) -> usize {
        self.offsets
            .iter()
            .flat_map(|o| o.cell.iter().map(|c| c.unsigned_abs() as usize))
            .max()
            .unwrap_or(0)
    }

    /// The stencil of `horizon` on `grid` for `kernel`.
    pub fn new(grid: &Grid<D>, horizon: f64, kernel: Kernel) -> Self {
        Self::with_margin(grid, horizon, kernel, 0.0)
    }

    /// The candidate stencil of a perturbed arrangement whose points move up to
    /// `max_offset` (m) from their cell centres: every offset whose cell-centre length
    /// is within `2 · max_offset` of a bond that carries force, since two points that
    /// far apart can be that much closer. Which candidates are bonds is decided per
    /// point pair by the true distance (crate::pd::BondSystem); an offset's
    /// `volume_factor` and `shape` are its cell centres' and may be zero here. With
    /// `max_offset = 0` this is [`Self::new`].
    pub fn with_margin(grid: &Grid<D>, horizon: f64, kernel: Kernel, max_offset: f64) -> Self {
        let dx = grid.spacing;
        let margin = 2.0 * max_offset;
        let reach = ((horizon + margin) / dx + 0.5).floor() as i32;
        assert!(
            (reach as usize) < grid.pad || reach == 0,
            "grid halo too thin for the horizon"
        );
        let mut offsets = Vec::new();
        let side = (2 * reach + 1) as usize;
        let count = side.pow(D as u32);
        for n in 0..count {
            let mut rest = n;
            let cell: [i32; D] = std::array::from_fn(|_| {
                let c = (rest % side) as i32 - reach;
                rest /= side;
                c
            });
            if cell.iter().all(|&c| c == 0) {
                continue;
            }
            let xi: [f64; D] = std::array::from_fn(|d| cell[d] as f64 * dx);
            let length = xi.iter().map(|x| x * x).sum::<f64>().sqrt();
            let volume_factor = volume_factor(length, horizon, dx);
            let shape = kernel.shape(length, horizon);
            let carries = volume_factor > 0.0 && shape > 0.0;
            if !carries && (margin == 0.0 || length >= bond_cutoff(horizon, dx, kernel) + margin) {
                continue;
            }
            offsets.push(Offset {
                cell,
                delta: grid.delta(cell),
                xi,
                length,
                volume_factor,
                shape,
            });
        }
        offsets.sort_by_key(|o| o.delta);
        Self { offsets, horizon }
    }

    /// Number of offsets (bonds of a node with a complete horizon).
    pub fn len(&self) -> usize {
        self.offsets.len()
    }

    /// Whether the stencil is empty (a horizon below the spacing).
    pub fn is_empty(&self) -> bool {
        self.offsets.is_empty()
    }

    /// Index of the offset opposite to `k` (the same bond seen from the other end).
    pub fn opposite(&self, k: usize) -> usize {
        self.offsets.len() - 1 - k
    }

    /// 64-bit words of bond state per node.
    pub fn words(&self) -> usize {
        self.offsets.len().div_ceil(64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axis_reach_is_the_built_stencils_reach() {
        for m in [1.0, 2.0, 2.5, 3.0, 3.015, 4.0, 5.0, 6.2] {
            for kernel in [Kernel::Constant, Kernel::LongRange] {
                let pad = halo_width(m, 1.0);
                let g2 = Grid::<2>::new([0.0; 2], [16, 16], 1.0, pad);
                let g3 = Grid::<3>::new([0.0; 3], [16, 16, 16], 1.0, pad);
                let r = axis_reach(m, 1.0, kernel);
                assert_eq!(
                    Stencil::new(&g2, m, kernel).reach(),
                    r,
                    "2D, m = {m}, {kernel:?}"
                );
                assert_eq!(
                    Stencil::new(&g3, m, kernel).reach(),
                    r,
                    "3D, m = {m}, {kernel:?}"
                );
            }
        }
        // δ = 3Δ: the constant kernel keeps the axis offset 3Δ, the long-range kernel
        // vanishes there.
        assert_eq!(axis_reach(3.0, 1.0, Kernel::Constant), 3);
        assert_eq!(axis_reach(3.0, 1.0, Kernel::LongRange), 2);
    }

    #[test]
    fn stencil_sizes_for_three_spacings() {
        // δ = 3Δ; constant kernel keeps the partial-volume offsets out to 3.5Δ,
        // the long-range kernel drops those beyond δ where it vanishes.
        let g2 = Grid::<2>::new([0.0; 2], [10, 10], 1.0, halo_width(3.0, 1.0));
        assert_eq!(Stencil::new(&g2, 3.0, Kernel::Constant).len(), 36);
        assert_eq!(Stencil::new(&g2, 3.0, Kernel::LongRange).len(), 24);
        let g1 = Grid::<1>::new([0.0], [10], 1.0, halo_width(3.0, 1.0));
        assert_eq!(Stencil::new(&g1, 3.0, Kernel::Constant).len(), 6);
        let g3 = Grid::<3>::new([0.0; 3], [8, 8, 8], 1.0, halo_width(3.0, 1.0));
        let s3 = Stencil::new(&g3, 3.0, Kernel::Constant);
        assert!(s3.words() <= 3);
        for k in 0..s3.len() {
            let o = &s3.offsets[s3.opposite(k)];
            assert!((0..3).all(|d| o.cell[d] == -s3.offsets[k].cell[d]));
        }
    }
}
