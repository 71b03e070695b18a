//! Shapes that make bodies, holes, node sets, FEM regions and no-fail regions, and
//! the pre-cracks that cut bonds.
//!
//! Coordinates are slices of length D (m) so one shape type serves 1D, 2D and 3D; a
//! shape given with the wrong number of coordinates is rejected by [`Shape::check`].

mod crack;
mod shape;
pub mod stl;

pub use crack::PreCrack;
pub use shape::Shape;
