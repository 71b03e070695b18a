//! Elastic constants, the two micromodulus kernels, and the critical stretch.
//!
//! Every constant here is docs/model.md's tables §1 and §2 (the paper's misprint in the
//! plane-strain c0 corrected). `tests/kernels.rs` re-derives each one by quadrature
//! of the continuum integrals, so a wrong entry cannot hide.

mod kernel;
mod setting;
pub mod state_based;

pub use kernel::Kernel;
pub use setting::Setting;
pub use state_based::{lps_critical_stretch, lps_moduli, Formulation, LpsModuli};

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
    /// Critical energy release rate G0 (J/m²), with s0 chosen so that the lattice's own
    /// fracture energy (averaged over crack orientations) is G0 rather than the
    /// continuum integral's (`material.s0_calibration = "lattice"`); the model sets it
    /// once the stencil is known ([`crate::coupling::Model::fracture_energy_ratios`]).
    LatticeEnergyReleaseRate(f64),
}

impl Material {
    /// The critical stretch for this kernel, setting and horizon δ (m); `f64::INFINITY`
    /// when bonds never break.
    pub fn critical_stretch(&self, kernel: Kernel, setting: Setting, horizon: f64) -> f64 {
        match self.fracture {
            Fracture::None => f64::INFINITY,
            Fracture::CriticalStretch(s0) => s0,
            Fracture::EnergyReleaseRate(g0) | Fracture::LatticeEnergyReleaseRate(g0) => {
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

/// The continuum's fracture energy per unit s0² (J/m²): `G0/s0²` of the table in
/// docs/model.md §2, `E δ / k` with the table's factor k. The lattice's own value is
/// [`crate::pd::BondSystem::crack_energy_coefficient`].
pub fn fracture_energy_coefficient(kernel: Kernel, setting: Setting, e: f64, delta: f64) -> f64 {
    let s0 = critical_stretch(kernel, setting, e, delta, 1.0);
    1.0 / (s0 * s0)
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

/// The Rayleigh surface-wave speed (m/s) of an elastic material with Young's modulus
/// `e` (Pa), Poisson ratio `nu` and density `rho` (kg/m³) in `setting`: the root ξ = c_R/c_s in (0, 1) of
/// `(2 − ξ²)² = 4 √(1 − ξ² c_s²/c_p²) √(1 − ξ²)`, with the in-plane wave speeds of the
/// setting (plane stress: `c_p² = E/(ρ(1 − ν²))`; plane strain and 3D:
/// `c_p² = E(1 − ν)/(ρ(1 + ν)(1 − 2ν))`; `c_s² = E/(2ρ(1 + ν))`). A bar has no
/// surface wave: its bar speed `√(E/ρ)` is returned.
pub fn rayleigh_speed(setting: Setting, e: f64, nu: f64, rho: f64) -> f64 {
    if let Setting::Bar { .. } = setting {
        return (e / rho).sqrt();
    }
    let cs2 = e / (2.0 * rho * (1.0 + nu));
    let cp2 = match setting {
        Setting::PlaneStress { .. } => e / (rho * (1.0 - nu * nu)),
        _ => e * (1.0 - nu) / (rho * (1.0 + nu) * (1.0 - 2.0 * nu)),
    };
    let k = cs2 / cp2;
    // Past the trivial root at 0 the Rayleigh function is negative (≈ −2ξ²(1 − k)),
    // and it is 1 at ξ = 1: bisect for its one root between.
    let g = |x: f64| {
        let x2 = x * x;
        (2.0 - x2).powi(2) - 4.0 * (1.0 - k * x2).sqrt() * (1.0 - x2).sqrt()
    };
    let (mut lo, mut hi) = (0.5, 1.0 - 1e-15);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if g(mid) < 0.0 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi) * cs2.sqrt()
}

#[cfg(test)]
mod rayleigh_tests {
    use super::*;

    /// Against Viktorov's approximation c_R/c_s ≈ (0.862 + 1.14ν)/(1 + ν) (better than
    /// 0.5 % for 0 ≤ ν ≤ 0.5) with the effective ν of each setting: plane stress behaves
    /// as plane strain with ν' = ν/(1 + ν).
    #[test]
    fn rayleigh_speed_matches_viktorov() {
        let (e, rho): (f64, f64) = (72e9, 2440.0);
        for (setting, nu) in [
            (Setting::PlaneStress { thickness: 1.0 }, 1.0f64 / 3.0),
            (Setting::PlaneStrain { thickness: 1.0 }, 0.25),
            (Setting::Solid, 0.25),
        ] {
            let cs = (e / (2.0 * rho * (1.0 + nu))).sqrt();
            let nu_eff = match setting {
                Setting::PlaneStress { .. } => nu / (1.0 + nu),
                _ => nu,
            };
            let approx = cs * (0.862 + 1.14 * nu_eff) / (1.0 + nu_eff);
            let got = rayleigh_speed(setting, e, nu, rho);
            assert!(
                (got / approx - 1.0).abs() < 5e-3,
                "{setting:?}: {got} vs {approx}"
            );
        }
    }
}
