//! Elastic constants, the two micromodulus kernels, and the critical stretch.
//!
//! Every constant here is docs/model.md's tables §1 and §2 (the paper's misprint in the
//! plane-strain c0 corrected). `tests/kernels.rs` re-derives each one by quadrature
//! of the continuum integrals, so a wrong entry cannot hide.

mod kernel;
mod setting;

pub use kernel::Kernel;
pub use setting::Setting;

use serde::{Deserialize, Serialize};

/// Isotropic linear elastic material with brittle bond failure.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Material {
    /// Young's modulus E (Pa).
    pub youngs_modulus: f64,
    /// Poisson's ratio ν (–); bond-based PD fixes it per setting ([`Setting::poisson_ratio`]).
    pub poisson_ratio: f64,
    /// Mass density ρ (kg/m³).
    pub density: f64,
    /// What makes a bond fail.
    pub fracture: Fracture,
}

/// The fracture parameter: either the critical energy release rate or the critical
/// stretch itself.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Fracture {
    /// Bonds never break.
    None,
    /// Critical energy release rate G0 (J/m²); s0 follows from docs/model.md §2.
    EnergyReleaseRate(f64),
    /// Critical stretch s0 (–).
    CriticalStretch(f64),
}

impl Material {
    /// The critical stretch for this kernel, setting and horizon δ (m); `f64::INFINITY`
    /// when bonds never break.
    pub fn critical_stretch(&self, kernel: Kernel, setting: Setting, horizon: f64) -> f64 {
        match self.fracture {
            Fracture::None => f64::INFINITY,
            Fracture::CriticalStretch(s0) => s0,
            Fracture::EnergyReleaseRate(g0) => {
                critical_stretch(kernel, setting, self.youngs_modulus, horizon, g0)
            }
        }
    }
}

/// Micromodulus constant c0 (N/m⁶ in 3D; N/m⁶ per unit h in 2D, per unit A in 1D:
/// the table's `h` and `A` are applied here) for Young's modulus `e` (Pa) and horizon
/// `delta` (m). docs/model.md §1, Table 1 corrected.
pub fn micromodulus(kernel: Kernel, setting: Setting, e: f64, delta: f64) -> f64 {
    use std::f64::consts::PI;
    let d = delta;
    match (kernel, setting) {
        (Kernel::Constant, Setting::Bar { area }) => 2.0 * e / (area * d * d),
        (Kernel::Constant, Setting::PlaneStress { thickness: h }) => 9.0 * e / (PI * h * d.powi(3)),
        (Kernel::Constant, Setting::PlaneStrain { thickness: h }) => {
            48.0 * e / (5.0 * PI * h * d.powi(3))
        }
        (Kernel::Constant, Setting::Solid) => 12.0 * e / (PI * d.powi(4)),
        (Kernel::LongRange, Setting::Bar { area }) => 3.0 * e / (area * d * d),
        (Kernel::LongRange, Setting::PlaneStress { thickness: h }) => {
            63.0 * e / (4.0 * PI * h * d.powi(3))
        }
        (Kernel::LongRange, Setting::PlaneStrain { thickness: h }) => {
            84.0 * e / (5.0 * PI * h * d.powi(3))
        }
        (Kernel::LongRange, Setting::Solid) => 24.0 * e / (PI * d.powi(4)),
    }
}

/// Critical stretch s0 (–) from the critical energy release rate `g0` (J/m²),
/// Young's modulus `e` (Pa) and horizon `delta` (m). docs/model.md §2.
pub fn critical_stretch(kernel: Kernel, setting: Setting, e: f64, delta: f64, g0: f64) -> f64 {
    use std::f64::consts::PI;
    let q = g0 / (e * delta);
    let factor = match (kernel, setting) {
        (Kernel::Constant, Setting::Bar { .. }) => 3.0,
        (Kernel::Constant, Setting::PlaneStress { .. }) => 4.0 * PI / 9.0,
        (Kernel::Constant, Setting::PlaneStrain { .. }) => 5.0 * PI / 12.0,
        (Kernel::Constant, Setting::Solid) => 5.0 / 6.0,
        (Kernel::LongRange, Setting::Bar { .. }) => 7.0 / 2.0,
        (Kernel::LongRange, Setting::PlaneStress { .. }) => 32.0 * PI / 63.0,
        (Kernel::LongRange, Setting::PlaneStrain { .. }) => 10.0 * PI / 21.0,
        (Kernel::LongRange, Setting::Solid) => 45.0 / 48.0,
    };
    (factor * q).sqrt()
}
