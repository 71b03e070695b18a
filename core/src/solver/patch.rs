//! Local relaxation around the bonds that just broke: the cheap solves of a running
//! crack.
//!
//! While a crack runs at a fixed load, each round breaks the bonds at its tips and the
//! next round needs the new equilibrium, but only to see which bonds near the tips are
//! now past their critical stretch. The change that a few broken bonds make is
//! concentrated around them, so the quasi-static stepper (solver::implicit) first
//! relaxes a patch of PD points around each tip, with everything outside held, and
//! breaks what that shows; only when a patch finds nothing more does it go back to a
//! solve of the whole model, which then corrects the far field and confirms (or goes
//! on). A patch is a box of lattice cells, `radius` cells beyond the broken bonds'
//! ends on every side; overlapping boxes are merged, so each patch is one system.

use crate::lattice::Grid;

/// Boxes of padded multi-indices `[lo, hi)` around the ends of `bonds` (slot, offset
/// delta), `radius` cells beyond them, clipped to the lattice and merged until none
/// overlap. Returned as slot spans (each inside one row), in lattice order.
pub fn spans_around<const D: usize>(
    grid: &Grid<D>,
    ends: impl Iterator<Item = usize>,
    radius: usize,
) -> Vec<(usize, usize)> {
    let mut boxes: Vec<([usize; D], [usize; D])> = Vec::new();
    for slot in ends {
        let m = grid.multi_index(slot);
        let lo: [usize; D] = std::array::from_fn(|d| m[d].saturating_sub(radius));
        let hi: [usize; D] = std::array::from_fn(|d| (m[d] + radius + 1).min(grid.dims[d]));
        boxes.push((lo, hi));
    }
    // Merge until disjoint: a crack tip's ends give one box, two tips far apart two.
    loop {
        let mut merged = false;
        let mut out: Vec<([usize; D], [usize; D])> = Vec::with_capacity(boxes.len());
        for b in boxes {
            match out
                .iter_mut()
                .find(|o| (0..D).all(|d| b.0[d] < o.1[d] && o.0[d] < b.1[d]))
            {
                Some(o) => {
                    for d in 0..D {
                        o.0[d] = o.0[d].min(b.0[d]);
                        o.1[d] = o.1[d].max(b.1[d]);
                    }
                    merged = true;
                }
                None => out.push(b),
            }
        }
        boxes = out;
        if !merged {
            break;
        }
    }
    let mut spans = Vec::new();
    for (lo, hi) in &boxes {
        // Every row of the box: an odometer over axes 1..D.
        let mut m = *lo;
        loop {
            let start = grid.slot(m);
            spans.push((start, start + hi[0] - lo[0]));
            let mut d = 1;
            while d < D {
                m[d] += 1;
                if m[d] < hi[d] {
                    break;
                }
                m[d] = lo[d];
                d += 1;
            }
            if d >= D {
                break;
            }
        }
    }
    spans.sort_unstable();
    spans
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn boxes_merge_and_cover_the_radius() {
        let g = Grid::<2>::new([0.0, 0.0], [20, 10], 1.0, 2);
        // Two ends 3 cells apart merge into one box; a third far away stays apart.
        let a = g.slot([5, 6]);
        let b = g.slot([8, 6]);
        let c = g.slot([20, 6]);
        let spans = spans_around(&g, [a, b, c].into_iter(), 2);
        // Box 1: x 3..11, y 4..9 (5 rows of 8); box 2: x 18..23, y 4..9 (5 rows of 5).
        let cells: usize = spans.iter().map(|s| s.1 - s.0).sum();
        assert_eq!(cells, 5 * 8 + 5 * 5);
        assert!(
            spans.windows(2).all(|w| w[0].1 <= w[1].0),
            "disjoint and ordered"
        );
        // Every cell within the radius of an end is covered.
        for &e in &[a, b, c] {
            let m = g.multi_index(e);
            for dy in 0..5 {
                for dx in 0..5 {
                    let s = g.slot([m[0] + dx - 2, m[1] + dy - 2]);
                    assert!(spans.iter().any(|&(lo, hi)| lo <= s && s < hi));
                }
            }
        }
    }
}
