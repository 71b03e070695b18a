//! Bond-based peridynamics on the lattice stencil: bond state, the bond-force loop,
//! damage and bond energy.
//!
//! Where a bond force is computed: [`force`]. How bonds are stored: [`bonds`]. The
//! state-based (LPS) dilatation and its forces: [`lps`]. Bonds between points off their
//! cell centres and their moment correction: [`irregular`]. The calibrations of c0 over
//! a stencil: [`calibration`]. Bonds of a point set that is no lattice (a mesh's
//! nodes), in neighbour lists: [`point_bonds`], and their LPS dilatation:
//! [`point_lps`].

pub mod bonds;
pub mod calibration;
pub mod force;
pub mod irregular;
pub mod lps;
pub mod point_bonds;
pub mod point_lps;

pub use bonds::{BondState, BondSystem, BondSystemSpec};
pub use lps::Dilatation;
