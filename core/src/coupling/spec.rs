//! The coupled model's vocabulary: what a model is built from (ModelSpec, the FEM
//! layout and its faces, graded FEM) and what it reports (the stable step, the
//! fracture energy ratios).

use super::adaptive::AdaptiveSpec;
use crate::geometry::{PreCrack, Shape};
use crate::material::state_based::Formulation;
use crate::material::{Kernel, Material, Setting};

/// Largest horizon, in lattice spacings, a model may have.
pub const MAX_HORIZON_SPACINGS: f64 = 20.0;

/// A face of the body's bounding box, for the FEM layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BoundaryFace {
    /// Axis (0 = x, 1 = y, 2 = z).
    pub axis: usize,
    /// `false` for the lower face, `true` for the upper one.
    pub upper: bool,
}

impl BoundaryFace {
    /// All 2D faces of a `dim`-dimensional box.
    pub fn all(dim: usize) -> Vec<BoundaryFace> {
        (0..dim)
            .flat_map(|axis| [false, true].map(|upper| BoundaryFace { axis, upper }))
            .collect()
    }

    /// Parses `x-`, `x+`, `y-`, `y+`, `z-`, `z+`.
    pub fn parse(s: &str) -> Option<Self> {
        let mut c = s.chars();
        let axis = match c.next()? {
            'x' => 0,
            'y' => 1,
            'z' => 2,
            _ => return None,
        };
        let upper = match c.next()? {
            '-' => false,
            '+' => true,
            _ => return None,
        };
        c.next().is_none().then_some(BoundaryFace { axis, upper })
    }
}

/// Where the FEM nodes are.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FemLayout {
    /// Thickness of the FEM layer (m) along [`Self::faces`]: nodes whose centres lie
    /// closer than this to one of those bounding-box faces are FEM nodes. 0: no layer.
    pub layer: f64,
    /// Which bounding-box faces carry the layer.
    pub faces: Vec<BoundaryFace>,
    /// Further FEM regions.
    pub regions: Vec<Shape>,
}

/// Everything a model is built from.
#[derive(Clone, Debug)]
pub struct ModelSpec {
    /// The body.
    pub body: Shape,
    /// Lattice spacing Δ (m).
    pub spacing: f64,
    /// Horizon δ (m).
    pub horizon: f64,
    /// Material.
    pub material: Material,
    /// Micromodulus kernel.
    pub kernel: Kernel,
    /// Kinematic setting (also fixes the dimension).
    pub setting: Setting,
    /// FEM layout.
    pub fem: FemLayout,
    /// Pre-cracks.
    pub cracks: Vec<PreCrack>,
    /// Regions whose bonds never fail (a bond with an end inside cannot break).
    pub no_fail: Vec<Shape>,
    /// Scale c0 so that the lattice sum of the strain energy density under uniform
    /// expansion equals the classical value at a point with a complete horizon.
    pub calibrate: bool,
    /// Apply the energy-method surface correction of Madenci & Oterkus (2014) to the
    /// bonds (for pure-PD models, whose boundary points miss part of their horizon).
    pub surface_correction: bool,
    /// Bond-based or state-based (LPS) PD points.
    pub formulation: Formulation,
    /// Adaptive coupling: start FEM outside [`AdaptiveSpec::initial_pd`] and switch to
    /// PD where a crack is coming (`None`: the layout stays as built).
    pub adaptive: Option<AdaptiveSpec>,
    /// Graded FEM away from the PD zone (`None`: every element is one cell).
    pub coarsen: Option<Coarsening>,
    /// Where the PD points sit in their cells: at the centres, or perturbed.
    pub arrangement: crate::lattice::Arrangement,
}

/// Graded FEM: how coarse the elements away from the PD zone may get.
#[derive(Clone, Debug, PartialEq)]
pub struct Coarsening {
    /// Coarsest element level: 2^level cells a side.
    pub max_level: u8,
    /// Regions that stay fine (the node sets that carry loads, supports, observers).
    pub keep_fine: Vec<Shape>,
}

/// The stable time step of a model (s), and where it comes from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TimeStepReport {
    /// PD limit, Silling & Askari (2005): min over PD points of `√(2m / Σ_k coef_k/|ξ_k|)`.
    pub pd: f64,
    /// FEM limit: `2/ω_max` with ω_max² bounded by the row sums of |K| over the lumped
    /// mass (Gershgorin), min over FEM nodes.
    pub fem: f64,
}

impl TimeStepReport {
    /// The smaller of the two limits.
    pub fn limit(&self) -> f64 {
        self.pd.min(self.fem)
    }
}

/// [`Model::fracture_energy_ratios`]: the lattice's fracture energy over G0 at the
/// same s0 (–).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FractureEnergyRatios {
    /// A crack along a lattice axis (normal along the last axis).
    pub axis: f64,
    /// A crack along the diagonal of the first two axes.
    pub diagonal: f64,
    /// Averaged over crack orientations.
    pub mean: f64,
}
