//! The micromodulus calibrations of a bond stencil: the factors on c0 that make the
//! lattice sums of a uniform expansion, of a quadratic field's force (the fourth moment)
//! and of the LPS pair term equal the continuum's. They sum over a stencil, so they sit
//! here, above the lattice, not in material/ (which the lattice itself stands on).

use crate::lattice::{Offset, Stencil};
use crate::material::Setting;

pub(crate) fn is_axis_offset(cell: &[i32]) -> bool {
    cell.iter().filter(|&&c| c != 0).count() == 1
}

/// The opt-in calibration: factors `[f_axis, f_other]` on the micromodulus of the
/// offsets along a lattice axis and of all the others, chosen so that the lattice's
/// fourth moment `M_abcd = Σ_k c g β V |ξ| n_a n_b n_c n_d` equals the continuum one,
/// `m (δ_ab δ_cd + δ_ac δ_bd + δ_ad δ_bc)` with `m = ∫ c g |ξ| dV / (D² + 2D)`.
///
/// A square or cubic lattice's fourth moment has cubic symmetry: two independent
/// values, `M_xxxx` and `M_xxyy`. Axis offsets contribute to `M_xxxx` only, so two
/// factors match both. The moment is what the linearised bond force of a quadratic
/// displacement field and the strain energy of a uniform expansion (its trace) are
/// made of, so after calibration both equal the continuum values: the Navier–Cauchy
/// force and the classical energy density (tests/coupling.rs). In 1D the two factors
/// coincide with the energy calibration.
pub fn lattice_calibration<const D: usize>(
    stencil: &Stencil<D>,
    c0: f64,
    volume: f64,
    setting: Setting,
    e: f64,
) -> [f64; 2] {
    // ∫ g |ξ| dV from the classical energy density: W = ¼ c0 ∫ g |ξ| dV s².
    let trace = 4.0 * setting.expansion_energy_density(e, 1.0) / c0;
    isotropic_fourth_moment(
        stencil,
        |o| o.shape * o.volume_factor * volume * o.length,
        trace,
    )
}

/// Factors `[f_axis, f_other]` on the axis offsets and all the others that make the
/// fourth moment `Σ w_k n_a n_b n_c n_d` of weights `w` isotropic with trace `trace`
/// (`Σ_ab M_aabb`): `M_xxxx = 3m`, `M_xxyy = m`, `m = trace/(D² + 2D)`. A square or
/// cubic lattice has those two independent values; axis offsets add to `M_xxxx` only.
fn isotropic_fourth_moment<const D: usize>(
    stencil: &Stencil<D>,
    w: impl Fn(&Offset<D>) -> f64,
    trace: f64,
) -> [f64; 2] {
    let (mut ax, mut ox, mut oxy) = (0.0, 0.0, 0.0);
    for o in &stencil.offsets {
        let w = w(o);
        let nx = o.xi[0] / o.length;
        if is_axis_offset(&o.cell) {
            ax += w * nx.powi(4);
        } else {
            ox += w * nx.powi(4);
            if D > 1 {
                let ny = o.xi[1] / o.length;
                oxy += w * nx * nx * ny * ny;
            }
        }
    }
    let m = trace / (D * D + 2 * D) as f64;
    if D == 1 || oxy == 0.0 {
        return [3.0 * m / ax, 1.0];
    }
    let f_other = m / oxy;
    [(3.0 * m - f_other * ox) / ax, f_other]
}

/// The weighted volume `m₀ = Σ_k ω_k |ξ_k|² β_k V` of a complete horizon (LPS).
pub fn weighted_volume<const D: usize>(stencil: &Stencil<D>, volume: f64) -> f64 {
    stencil
        .offsets
        .iter()
        .map(|o| o.shape * o.volume_factor * volume * o.length * o.length)
        .sum()
}

/// The LPS form of [`lattice_calibration`]: factors `[f_axis, f_other]` on the pair
/// term that make its fourth moment `Σ f ω |ξ|² β V n_a n_b n_c n_d` the isotropic
/// `m₀ (δ_ab δ_cd + δ_ac δ_bd + δ_ad δ_bc)/(D(D + 2))`, with the lattice's own m₀.
/// The dilatation needs none: a square or cubic lattice's second moment is isotropic,
/// so θ of a linear field is its trace exactly. After this the uniform-strain energy
/// and the force of a quadratic field are the continuum's (tests/lps.rs).
pub fn lps_calibration<const D: usize>(stencil: &Stencil<D>, volume: f64) -> [f64; 2] {
    let w = |o: &Offset<D>| o.shape * o.volume_factor * volume * o.length * o.length;
    // the trace of the isotropic target m₀ (δδ + δδ + δδ)/(D(D + 2)) is m₀ itself
    isotropic_fourth_moment(stencil, w, weighted_volume(stencil, volume))
}

/// Factor that makes the lattice-sum strain energy density of a complete horizon under
/// uniform expansion equal to the classical value.
pub fn expansion_calibration<const D: usize>(
    stencil: &Stencil<D>,
    c0: f64,
    volume: f64,
    setting: Setting,
    e: f64,
) -> f64 {
    let s = 1.0;
    let w_lattice: f64 = stencil
        .offsets
        .iter()
        .map(|o| 0.25 * c0 * o.shape * o.volume_factor * volume * s * s * o.length)
        .sum();
    setting.expansion_energy_density(e, s) / w_lattice
}

/// Lattice-sum strain energy density (J/m³) at a point with a complete horizon under a
/// uniform expansion of strain `s`, for the table's c0: what the calibration corrects.
pub fn lattice_expansion_energy<const D: usize>(
    stencil: &Stencil<D>,
    c0: f64,
    volume: f64,
    s: f64,
) -> f64 {
    stencil
        .offsets
        .iter()
        .map(|o| 0.25 * c0 * o.shape * o.volume_factor * volume * s * s * o.length)
        .sum()
}
