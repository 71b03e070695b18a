//! Time integration and equilibrium: explicit dynamics (velocity Verlet), adaptive
//! dynamic relaxation, direct and Krylov linear statics, quasi-static fracture.

pub mod explicit;
pub mod state;

pub use explicit::{Explicit, StepError};
pub use state::State;
