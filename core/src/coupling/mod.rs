//! The coupled model: which node is a PD point and which an FEM node, and the
//! model's mass, internal force and stiffness (docs/model.md §3).

pub mod adaptive;
mod model;
mod split;

pub use adaptive::{AdaptiveSpec, Adaptivity, SwitchReport};
pub use model::{
    expansion_calibration, lattice_calibration, lattice_expansion_energy, BoundaryFace, Coarsening,
    FemLayout, FractureEnergyRatios, Model, ModelSpec, NodeKind, TimeStepReport,
    MAX_HORIZON_SPACINGS,
};
