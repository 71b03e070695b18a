//! A model restricted to one rank's part of a distributed split: distribution is a layer
//! over the model. crate::distributed knows the lattice, the node kinds and the sweep's
//! layout; this file is where the model meets it.

use super::Model;
use crate::distributed::{y_reach, Decomposition, Part};
use crate::error::InputError;
use crate::lattice::Layout;

impl<const D: usize> Model<D> {
    /// The split of this model across `ranks`, balancing the present nodes per rank;
    /// with `pieces > 1` a pencil split ([`Decomposition::pencils_of_kinds`]). Refused
    /// (naming the fix) when a rank would get no slab.
    pub fn decomposition(&self, ranks: usize, pieces: usize) -> Result<Decomposition, InputError> {
        let plan = &self.bonds.plan;
        let row_len = self.grid.row_len();
        let layout = Layout {
            slab: plan.slab_len(),
            group_len: plan.group_len(row_len),
            row_len,
            reach: plan.reach(&self.bonds.stencil),
        };
        match pieces {
            0 | 1 => Decomposition::of_kinds::<D>(&self.grid, &self.kind, layout, ranks),
            _ => {
                let y_reach = y_reach(&self.bonds.stencil);
                Decomposition::pencils_of_kinds(
                    &self.grid, &self.kind, layout, ranks, pieces, y_reach,
                )
            }
        }
    }

    /// Rank `rank`'s part of this model split across `ranks` (`pieces` per plane in
    /// pencils); the model then sweeps only that part's bonds and elements.
    pub fn split(&mut self, rank: usize, ranks: usize, pieces: usize) -> Result<Part, InputError> {
        let part = Part::new(self.decomposition(ranks, pieces)?, rank);
        self.restrict_to(&part);
        Ok(part)
    }

    /// Makes this model sweep only `part`'s bonds and elements.
    pub fn restrict_to(&mut self, part: &Part) {
        self.bonds.window = Some(part.dec.window(part.rank));
        self.fem.row_window = Some(part.dec.own_rows(part.rank));
    }
}
