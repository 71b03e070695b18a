/// The kinematic setting of a model: which continuum the lattice stands for.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Setting {
    /// 1D bar of cross-section `area` (m²).
    Bar {
        /// Cross-section A (m²).
        area: f64,
    },
    /// 2D plane stress, plate thickness `thickness` (m).
    PlaneStress {
        /// Plate thickness h (m).
        thickness: f64,
    },
    /// 2D plane strain, slice thickness `thickness` (m).
    PlaneStrain {
        /// Slice thickness h (m).
        thickness: f64,
    },
    /// 3D solid.
    Solid,
}

impl Setting {
    /// Spatial dimension of the lattice.
    pub fn dim(self) -> usize {
        match self {
            Setting::Bar { .. } => 1,
            Setting::PlaneStress { .. } | Setting::PlaneStrain { .. } => 2,
            Setting::Solid => 3,
        }
    }

    /// Volume of one lattice cell of spacing `dx` (m³).
    pub fn cell_volume(self, dx: f64) -> f64 {
        match self {
            Setting::Bar { area } => area * dx,
            Setting::PlaneStress { thickness } | Setting::PlaneStrain { thickness } => {
                thickness * dx * dx
            }
            Setting::Solid => dx * dx * dx,
        }
    }

    /// The Poisson ratio bond-based PD represents in this setting (1D: none, reported as 0).
    pub fn poisson_ratio(self) -> Option<f64> {
        match self {
            Setting::Bar { .. } => None,
            Setting::PlaneStress { .. } => Some(1.0 / 3.0),
            Setting::PlaneStrain { .. } | Setting::Solid => Some(0.25),
        }
    }

    /// Classical strain energy density (J/m³) under a uniform expansion of strain `s`
    /// in every direction of the setting, for Young's modulus `e` (Pa) and the
    /// setting's own Poisson ratio.
    pub fn expansion_energy_density(self, e: f64, s: f64) -> f64 {
        match self {
            Setting::Bar { .. } => 0.5 * e * s * s,
            // σ = E s/(1−ν) on both axes, W = ½ σ:ε
            Setting::PlaneStress { .. } => e * s * s / (1.0 - 1.0 / 3.0),
            // σ = 2(λ+μ)s on both axes, W = 2(λ+μ)s², λ = μ = 0.4E at ν = 1/4
            Setting::PlaneStrain { .. } => 2.0 * (0.8 * e) * s * s,
            // W = (9/2)K s², K = E/(3(1−2ν)) = E/1.5
            Setting::Solid => 4.5 * (e / 1.5) * s * s,
        }
    }

    /// Name as written in case files.
    pub fn name(self) -> &'static str {
        match self {
            Setting::Bar { .. } => "1d",
            Setting::PlaneStress { .. } => "plane-stress",
            Setting::PlaneStrain { .. } => "plane-strain",
            Setting::Solid => "3d",
        }
    }
}
