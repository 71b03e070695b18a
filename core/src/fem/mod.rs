//! Linear elastic finite elements on the lattice: 2-node bars (1D), 4-node bilinear
//! quads (2D) and 8-node trilinear hexahedra (3D), all one tensor-product element
//! ([`element::LatticeElement`]) whose nodes are a lattice cell's 2^D corners.
//!
//! The lattice is uniform, so every element has the same stiffness matrix: it is
//! computed once, and the FEM force sweep is a gather over each FEM node's 2^D cells.

pub mod element;
pub mod graded;
pub mod system;
pub mod unstructured;

pub use element::LatticeElement;
pub use graded::GradedMesh;
pub use system::FemSystem;
pub use unstructured::MeshElements;
