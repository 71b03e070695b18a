//! The Q1 lattice element (bar, quad, hex): its stiffness from 2^D Gauss points.

use crate::material::Setting;

/// The tensor-product (Q1) element on one lattice cell of side Δ, with 2^D Gauss
/// points, isotropic elasticity for the model's setting, thickness (2D) or area (1D)
/// folded into the stiffness.
///
/// Local node `a` sits at the cell corner whose axis-`d` offset is bit `d` of `a`.
/// Degrees of freedom are ordered node-major: dof `a·D + d`.
#[derive(Clone, Debug)]
pub struct LatticeElement<const D: usize> {
    /// Corner offsets in lattice steps, one per local node.
    pub corners: Vec<[i32; D]>,
    /// Stiffness matrix (N/m), `n × n` row-major, `n = 2^D · D`.
    pub stiffness: Vec<f64>,
    /// Strain–displacement matrix at the element centre (1/m), `nv × n` row-major:
    /// strains in Voigt order (normal strains, then engineering shears γ_pq, p < q).
    pub b_centre: Vec<f64>,
    /// Elasticity matrix (Pa), `nv × nv`, for stresses from [`Self::b_centre`] strains.
    pub elasticity: Vec<f64>,
}

/// Number of Voigt strain components in `d` dimensions.
pub const fn voigt(d: usize) -> usize {
    d + d * (d - 1) / 2
}

/// The shear pairs (p, q), p < q, in Voigt order.
pub fn shear_pairs(d: usize) -> Vec<(usize, usize)> {
    let mut v = Vec::new();
    for p in 0..d {
        for q in p + 1..d {
            v.push((p, q));
        }
    }
    v
}

/// Elasticity matrix of the setting (Pa), Voigt order of [`LatticeElement`].
pub fn elasticity(setting: Setting, e: f64, nu: f64) -> Vec<f64> {
    let d = setting.dim();
    let nv = voigt(d);
    let mut c = vec![0.0; nv * nv];
    let mu = e / (2.0 * (1.0 + nu));
    let lambda = match setting {
        Setting::Bar { .. } => 0.0,
        Setting::PlaneStress { .. } => e * nu / (1.0 - nu * nu),
        Setting::PlaneStrain { .. } | Setting::Solid => e * nu / ((1.0 + nu) * (1.0 - 2.0 * nu)),
    };
    if let Setting::Bar { .. } = setting {
        c[0] = e;
        return c;
    }
    for p in 0..d {
        for q in 0..d {
            c[p * nv + q] = lambda + if p == q { 2.0 * mu } else { 0.0 };
        }
    }
    for s in d..nv {
        c[s * nv + s] = mu;
    }
    c
}

impl<const D: usize> LatticeElement<D> {
    /// The element for spacing `dx` (m), setting, Young's modulus `e` (Pa) and Poisson
    /// ratio `nu`.
    pub fn new(setting: Setting, e: f64, nu: f64, dx: f64) -> Self {
        assert_eq!(setting.dim(), D, "setting and lattice dimension differ");
        let nn = 1usize << D;
        let n = nn * D;
        let nv = voigt(D);
        let corners: Vec<[i32; D]> = (0..nn)
            .map(|a| std::array::from_fn(|d| ((a >> d) & 1) as i32))
            .collect();
        let c = elasticity(setting, e, nu);
        let factor = match setting {
            Setting::Bar { area } => area,
            Setting::PlaneStress { thickness } | Setting::PlaneStrain { thickness } => thickness,
            Setting::Solid => 1.0,
        };
        let g = 1.0 / 3f64.sqrt();
        let det_j = (0.5 * dx).powi(D as i32);
        let mut k = vec![0.0; n * n];
        for gp in 0..nn {
            let xg: [f64; D] = std::array::from_fn(|d| if (gp >> d) & 1 == 1 { g } else { -g });
            let b = Self::strain_matrix(&corners, xg, dx);
            // K += Bᵀ C B detJ (weights are 1 for the 2-point rule)
            let mut cb = vec![0.0; nv * n];
            for s in 0..nv {
                for j in 0..n {
                    cb[s * n + j] = (0..nv).map(|t| c[s * nv + t] * b[t * n + j]).sum();
                }
            }
            for i in 0..n {
                for j in 0..n {
                    let v: f64 = (0..nv).map(|s| b[s * n + i] * cb[s * n + j]).sum();
                    k[i * n + j] += v * det_j * factor;
                }
            }
        }
        let b_centre = Self::strain_matrix(&corners, [0.0; D], dx);
        Self {
            corners,
            stiffness: k,
            b_centre,
            elasticity: c,
        }
    }

    /// B at natural coordinates `xg` ∈ [−1, 1]^D.
    fn strain_matrix(corners: &[[i32; D]], xg: [f64; D], dx: f64) -> Vec<f64> {
        let nn = corners.len();
        let n = nn * D;
        let nv = voigt(D);
        let mut b = vec![0.0; nv * n];
        for (a, corner) in corners.iter().enumerate() {
            let sgn: [f64; D] = std::array::from_fn(|d| if corner[d] == 1 { 1.0 } else { -1.0 });
            // dN_a/dx_d = (2/Δ) ∂N_a/∂ξ_d, N_a = Π (1 + sgn_d ξ_d)/2
            let grad: [f64; D] = std::array::from_fn(|d| {
                let mut v = 0.5 * sgn[d];
                for (e, s) in sgn.iter().enumerate() {
                    if e != d {
                        v *= 0.5 * (1.0 + s * xg[e]);
                    }
                }
                v * 2.0 / dx
            });
            for d in 0..D {
                b[d * n + a * D + d] = grad[d];
            }
            for (s, (p, q)) in shear_pairs(D).into_iter().enumerate() {
                b[(D + s) * n + a * D + p] = grad[q];
                b[(D + s) * n + a * D + q] = grad[p];
            }
        }
        b
    }

    /// Number of element degrees of freedom.
    pub fn dofs(&self) -> usize {
        self.corners.len() * D
    }

    /// Per corner and axis, the coefficient (1/m) of that corner's displacement in the
    /// trace of the element's centre strain: what the LPS dilatation of an FEM node is
    /// built from (crate::pd::Dilatation::new).
    pub fn centre_trace(&self) -> Vec<[f64; D]> {
        let n = self.dofs();
        (0..self.corners.len())
            .map(|b| {
                std::array::from_fn(|e| (0..D).map(|s| self.b_centre[s * n + b * D + e]).sum())
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rigid_and_linear_check<const D: usize>(setting: Setting) {
        let el =
            LatticeElement::<D>::new(setting, 200e9, setting.poisson_ratio().unwrap_or(0.0), 0.01);
        let n = el.dofs();
        // Symmetric, to round-off of the largest entry.
        let kmax = el.stiffness.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        for i in 0..n {
            for j in 0..n {
                let (a, b) = (el.stiffness[i * n + j], el.stiffness[j * n + i]);
                assert!((a - b).abs() <= 1e-13 * kmax);
            }
        }
        // Rigid translations give zero force.
        for d in 0..D {
            let u: Vec<f64> = (0..n).map(|i| if i % D == d { 1.0 } else { 0.0 }).collect();
            for i in 0..n {
                let fi: f64 = (0..n).map(|j| el.stiffness[i * n + j] * u[j]).sum();
                assert!(fi.abs() < 1e-13 * kmax, "translation force {fi}");
            }
        }
    }

    #[test]
    fn elements_are_symmetric_and_translation_free() {
        rigid_and_linear_check::<1>(Setting::Bar { area: 1e-4 });
        rigid_and_linear_check::<2>(Setting::PlaneStress { thickness: 0.01 });
        rigid_and_linear_check::<2>(Setting::PlaneStrain { thickness: 0.01 });
        rigid_and_linear_check::<3>(Setting::Solid);
    }
}
