//! The coupled model: which node is a PD point and which an FEM node, and the
//! model's mass, internal force and stiffness (docs/model.md §3).

pub mod adaptive;
mod build;
pub mod mesh_model;
mod model;
mod spec;
mod split;

pub use crate::pd::calibration::{
    expansion_calibration, lattice_calibration, lattice_expansion_energy,
};
pub use adaptive::{AdaptiveSpec, Adaptivity, SwitchReport};
pub(crate) use build::check_positive;
pub use model::{Model, NodeKind};
pub use spec::{
    BoundaryFace, Coarsening, FemLayout, FractureEnergyRatios, ModelSpec, TimeStepReport,
    MAX_HORIZON_SPACINGS,
};
