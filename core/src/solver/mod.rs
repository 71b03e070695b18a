//! Time integration and equilibrium: explicit dynamics (velocity Verlet), adaptive
//! dynamic relaxation, direct and Krylov linear statics, quasi-static fracture.

pub mod adr;
pub mod explicit;
pub mod implicit;
pub mod implicit_mesh;
pub mod mesh_relax;
pub mod multigrid;
pub mod patch;
pub mod state;
pub mod statics;

pub use explicit::{Explicit, StepError};
pub use state::State;
