//! The uniform lattice every node lives on, and the bond stencil it implies.
//!
//! Convention (kept everywhere in pdfem): **cell-centred**. The body's bounding box is
//! cut into cubes of side Δ; a node sits at the centre of each cube whose centre lies
//! inside the body and carries the whole cube's volume (Δ, Δ²h or Δ³). FEM elements join
//! neighbouring centres, so an FEM boundary lies Δ/2 inside the geometric one.
//!
//! The grid is padded by a halo of absent nodes one stencil radius wide, so a node's
//! neighbour at stencil offset `k` is always the slot `i + delta[k]`: no bounds checks,
//! no neighbour lists. Absent slots (the halo, holes) are masked out by the bond bits.

pub mod arrangement;
mod grid;
mod layout;
pub mod stencil;

pub use arrangement::Arrangement;
pub use grid::Grid;
pub use layout::{row_slices, runs_of, ElementCells, Layout, NodeKind, PencilRows, SweepWindow};
pub use stencil::{Offset, Stencil};
