//! The linear peridynamic solid (LPS): the elastic constants of its force state, the
//! Poisson ratios it accepts, and its critical stretch (docs/model.md §8).
//!
//! With influence function ω (the stencil's kernel shape), weighted volume
//! `m = Σ ω |ξ|² V` and dilatation `θ = (D/m) Σ ω |ξ| e V` (e the bond's extension, D
//! the dimension), the strain energy density of a point is
//!
//! ```text
//! W = (B/2) θ² + (b/m) Σ ω e² V,    t = (D B θ/m) ω |ξ| + (2b/m) ω e
//! ```
//!
//! This is Silling et al. (2007) and, in 2D, Le, Silling & Bobaru (2014), rewritten
//! with the deviatoric extension expanded: `b = 15μ/2, B = K − 5μ/3` in 3D and
//! `b = 4μ, B = κ − 2μ` in 2D (κ the in-plane bulk modulus of the setting). The `b`
//! term is a bond-based pair force, so the force loop evaluates it as one; `B` is what
//! bond-based PD lacks, and it vanishes exactly at bond-based PD's own Poisson ratio.

use super::{Kernel, Setting};
use crate::quadrature::integrate;

/// Which peridynamic model the PD points follow.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Formulation {
    /// Bond-based PD: pair forces only, Poisson ratio fixed by the setting.
    #[default]
    #[serde(rename = "bond-based")]
    BondBased,
    /// The ordinary state-based linear peridynamic solid: any Poisson ratio.
    #[serde(rename = "lps")]
    Lps,
}

impl Formulation {
    /// Name as written in case files.
    pub fn name(self) -> &'static str {
        match self {
            Formulation::BondBased => "bond-based",
            Formulation::Lps => "lps",
        }
    }
}

/// The two constants of the LPS force state (Pa).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LpsModuli {
    /// `B`, on the dilatation squared: `K − 5μ/3` (3D) or `κ − 2μ` (2D); negative
    /// below bond-based PD's Poisson ratio.
    pub dilatation: f64,
    /// `b`, on the pair term: `15μ/2` (3D) or `4μ` (2D).
    pub pair: f64,
}

/// The LPS constants for Young's modulus `e` (Pa) and Poisson ratio `nu` in `setting`.
/// A bar has no LPS form (its 1D bond-based model is already exact for any ν).
pub fn lps_moduli(setting: Setting, e: f64, nu: f64) -> LpsModuli {
    let mu = e / (2.0 * (1.0 + nu));
    match setting {
        Setting::Solid => {
            let k = e / (3.0 * (1.0 - 2.0 * nu));
            LpsModuli {
                dilatation: k - 5.0 * mu / 3.0,
                pair: 7.5 * mu,
            }
        }
        Setting::PlaneStress { .. } | Setting::PlaneStrain { .. } => {
            let kappa = in_plane_bulk(setting, e, nu);
            LpsModuli {
                dilatation: kappa - 2.0 * mu,
                pair: 4.0 * mu,
            }
        }
        Setting::Bar { .. } => LpsModuli {
            dilatation: 0.0,
            pair: 0.0,
        },
    }
}

/// In-plane bulk modulus κ (Pa) of a 2D setting: `E/(2(1−ν))` in plane stress,
/// `E/(2(1+ν)(1−2ν))` in plane strain; the 3D bulk modulus otherwise.
pub fn in_plane_bulk(setting: Setting, e: f64, nu: f64) -> f64 {
    match setting {
        Setting::PlaneStress { .. } => e / (2.0 * (1.0 - nu)),
        Setting::PlaneStrain { .. } => e / (2.0 * (1.0 + nu) * (1.0 - 2.0 * nu)),
        _ => e / (3.0 * (1.0 - 2.0 * nu)),
    }
}

/// The open interval of Poisson ratios the LPS accepts in `setting`: both moduli
/// positive, `(−1, ½)` in 3D and plane strain, `(−1, 1)` in plane stress.
pub fn lps_poisson_range(setting: Setting) -> (f64, f64) {
    match setting {
        Setting::PlaneStress { .. } => (-1.0, 1.0),
        _ => (-1.0, 0.5),
    }
}

/// The weighted volume of a complete continuum horizon per unit `c`, `∫ ω |ξ|² dV`
/// (m⁵ in 3D, m⁴ per unit thickness in 2D).
pub fn continuum_weighted_volume(kernel: Kernel, dim: usize, delta: f64) -> f64 {
    use std::f64::consts::PI;
    let w = |r: f64| kernel.shape(r, delta);
    match dim {
        3 => 4.0 * PI * integrate(32, 0.0, delta, |r| w(r) * r.powi(4)),
        _ => 2.0 * PI * integrate(32, 0.0, delta, |r| w(r) * r.powi(3)),
    }
}

/// The weighted volume of the bonds of a point at distance `z` from a plane that
/// cross it: `∫_{ξ·n > z} ω |ξ|² dV`.
pub fn crossing_weighted_volume(kernel: Kernel, dim: usize, delta: f64, z: f64) -> f64 {
    use std::f64::consts::PI;
    if z >= delta {
        return 0.0;
    }
    let w = |r: f64| kernel.shape(r, delta);
    match dim {
        // the cap of directions with cos φ > z/r covers 2π(1 − z/r) of the sphere
        3 => integrate(32, z, delta, |r| {
            w(r) * r.powi(4) * 2.0 * PI * (1.0 - z / r)
        }),
        // in the plane, 2 acos(z/r) of the circle; r = z + (δ − z)t² takes out the
        // square-root behaviour of acos at r = z
        _ => integrate(48, 0.0, 1.0, |t| {
            let r = z + (delta - z) * t * t;
            let jac = 2.0 * (delta - z) * t;
            w(r) * r.powi(3) * 2.0 * (z / r).min(1.0).acos() * jac
        }),
    }
}

/// The continuum fracture energy of the LPS per unit s0² (J/m²): a straight crack
/// through a body in which every bond that crosses it is at stretch s0 and every
/// other bond at rest. A point at distance z from the crack then has
/// `θ = D s0 m_c(z)/m` (m_c its crossing weighted volume) and, from the energy in the
/// module comment, `W(z) = s0² [ (B D²/2)(m_c/m)² + b m_c/m ]`; both faces together
/// release `G0 = 2 ∫_0^δ W(z) dz`. At bond-based PD's Poisson ratio (B = 0) this is
/// Silling & Askari's bond-based integral for the pair micromodulus `4bω|ξ|/m`.
pub fn lps_fracture_energy_coefficient(
    kernel: Kernel,
    setting: Setting,
    e: f64,
    nu: f64,
    delta: f64,
) -> f64 {
    let dim = setting.dim();
    let m = continuum_weighted_volume(kernel, dim, delta);
    let k = lps_moduli(setting, e, nu);
    let d = dim as f64;
    // m_c/m is smooth in z except at the ends; 64 points reach round-off (tested)
    2.0 * integrate(64, 0.0, delta, |z| {
        let q = crossing_weighted_volume(kernel, dim, delta, z) / m;
        0.5 * k.dilatation * d * d * q * q + k.pair * q
    })
}

/// The LPS critical stretch s0 (–) for critical energy release rate `g0` (J/m²):
/// `√(G0 / lps_fracture_energy_coefficient)`.
pub fn lps_critical_stretch(
    kernel: Kernel,
    setting: Setting,
    e: f64,
    nu: f64,
    delta: f64,
    g0: f64,
) -> f64 {
    (g0 / lps_fracture_energy_coefficient(kernel, setting, e, nu, delta)).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    const PS: Setting = Setting::PlaneStress { thickness: 1.0 };

    #[test]
    fn dilatation_modulus_vanishes_at_the_bond_based_ratio() {
        let e = 3e9;
        assert!(lps_moduli(Setting::Solid, e, 0.25).dilatation.abs() < 1e-6 * e);
        assert!(lps_moduli(PS, e, 1.0 / 3.0).dilatation.abs() < 1e-6 * e);
        let pe = Setting::PlaneStrain { thickness: 1.0 };
        assert!(lps_moduli(pe, e, 0.25).dilatation.abs() < 1e-6 * e);
    }

    #[test]
    fn crossing_volume_integrates_to_its_closed_forms() {
        // ∫_0^δ m_c dz = ∫ ω r^(D+1) ∫_0^r (fraction crossing) dz dr: π∫ω r⁵ dr in 3D,
        // 2∫ω r⁴ dr in 2D (∫_0^1 acos x dx = 1); for ω = 1: πδ⁶/6 and 2δ⁵/5.
        let delta: f64 = 0.003;
        for (dim, exact) in [
            (3, std::f64::consts::PI * delta.powi(6) / 6.0),
            (2, 2.0 * delta.powi(5) / 5.0),
        ] {
            let got = integrate(64, 0.0, delta, |z| {
                crossing_weighted_volume(Kernel::Constant, dim, delta, z)
            });
            assert!((got / exact - 1.0).abs() < 1e-9, "{dim}D: {got} vs {exact}");
        }
        // the 3D crossing volume in closed form at one height, ω = 1
        let z = 0.4 * delta;
        let exact = 2.0
            * std::f64::consts::PI
            * ((delta.powi(5) - z.powi(5)) / 5.0 - z * (delta.powi(4) - z.powi(4)) / 4.0);
        let got = crossing_weighted_volume(Kernel::Constant, 3, delta, z);
        assert!((got / exact - 1.0).abs() < 1e-12);
    }

    #[test]
    fn bond_based_limit_is_the_pair_integral() {
        // B = 0 in 3D at ν = 1/4: G0/s0² = 2b∫m_c/m dz = 2b (πδ⁶/6)/(4πδ⁵/5) = 5bδ/12
        let (e, delta) = (1e9, 0.002);
        let b = lps_moduli(Setting::Solid, e, 0.25).pair;
        let got = lps_fracture_energy_coefficient(Kernel::Constant, Setting::Solid, e, 0.25, delta);
        let exact = 5.0 * b * delta / 12.0;
        assert!((got / exact - 1.0).abs() < 1e-9, "{got} vs {exact}");
    }
}
