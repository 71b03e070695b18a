//! Bond-based peridynamics on the lattice stencil: bond state, the bond-force loop,
//! damage and bond energy.
//!
//! Where a bond force is computed: [`force`]. How bonds are stored: [`bonds`].

pub mod bonds;
pub mod force;

pub use bonds::{BondState, BondSystem, BondSystemSpec};
