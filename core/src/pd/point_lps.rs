//! The linear peridynamic solid (LPS) on a point set that is no lattice (a mesh's
//! nodes): each PD point's dilatation, and the force it puts on the bonds
//! (docs/model.md §8 and §10).
//!
//! As on the lattice ([`super::lps`]), bond `b` of point i to j gives
//!
//! ```text
//! F_i += V_i V_j [ 2b ω'_b (1/m_i + 1/m_j) e  +  D B ω_b |ξ| (θ_i/m_i + θ_j/m_j) ] M
//! ```
//!
//! with m the weighted volume `Σ ω_b |ξ|² V_j`, θ the dilatation `(D/m) Σ ω_b |ξ| e V_j`
//! and M the deformed bond direction. On a point set the influence weights are corrected
//! per bond, and the two terms each get their own: `ω_b = Ω_b g(|ξ|)` in m, θ and the
//! dilatation force, `ω'_b = Ω'_b g(|ξ|)` in the pair force, both shared by the bond's
//! two ends (so the forces stay a state-based model's, equal and opposite). The pair
//! term is a bond-based force: [`PointBonds`] carries it, with `coef = 2b g |ξ| (1/m_i +
//! 1/m_j) V_i V_j` ([`PointDilatation::set_pair`]) and its ω the pair correction's Ω', so
//! it is stretched, broken and assembled as a bond-based bond. This module adds the
//! dilatation term.
//!
//! The corrections ([`super::irregular::MomentSet`]: its `LpsDilatation` and `LpsPair` sets) make every
//! point whose family lies inside the body have `m = m₀` (the continuum's) and a second
//! moment `(m₀/D) I` with no first moment, and a pair family with no third moment and the
//! continuum's expansion stiffness. In a uniform strain ε such a point then has
//! `θ = tr ε`, its dilatation force is the first moment and its pair force the third:
//! no ghost force. An FEM node in a PD point's family is a virtual PD point with
//! `m = m₀` and θ the trace of its FEM strain (the mean of its elements' centroid
//! strains), which a uniform strain also gives exactly; so the coupled patch test holds.

use super::point_bonds::PointBonds;
use crate::fem::unstructured::{Incidence, MeshElements};
use crate::material::LpsModuli;
use rayon::prelude::*;

/// The dilatation part of an LPS model on a point set.
#[derive(Clone, Debug)]
pub struct PointDilatation<const D: usize> {
    /// Per node: 1/m (m⁻⁵ in 3D, with the thickness in 2D): a PD point's own sum over
    /// its bonds as built (pre-cracks cut), an FEM node's a complete continuum horizon's; 0 elsewhere.
    pub inv_m: Vec<f64>,
    /// The weighted volume of a complete continuum horizon, m₀ (m⁵; thickness folded in
    /// in 2D).
    pub m0: f64,
    /// Per bond: `D ω_b |ξ| V_j` (m⁴), so that `θ_i = (1/m_i) Σ_b theta_coef_b e_b`.
    pub theta_coef: Vec<f64>,
    /// Per bond: `D B ω_b |ξ| V_i V_j` (N m⁵), the dilatation force per unit `q = θ/m`.
    pub force_coef: Vec<f64>,
    /// The dilatation modulus B (Pa).
    pub modulus: f64,
    /// What the dilatation's moment correction did, if it ran.
    pub correction: Option<super::irregular::MomentReport>,
    /// Per node: for an FEM node in some PD point's family, the coefficients (1/m⁶ in
    /// 3D) of its `q = θ/m₀` in the displacements of its elements' corners; empty for
    /// the others.
    fem_rows: Vec<Vec<(u32, [f64; D])>>,
}

impl<const D: usize> PointDilatation<D> {
    /// The dilatation part of `bonds` (as built) with the dilatation's own correction
    /// factors `omega` (per bond; `LpsDilatation`, [`super::irregular::MomentSet`]) among nodes of volumes
    /// `volume` (m³), of which `is_pd` are PD points; the FEM nodes' strain
    /// from `elements` through `incidence` (per node its elements and corners:
    /// [`MeshElements::incidence`]). `moduli` are the LPS constants, `thickness` the
    /// factor the volumes hold (2D: the plate's; 1 in 3D).
    pub fn new(
        (bonds, omega): (&PointBonds<D>, &[f64]),
        (volume, is_pd): (&[f64], &[bool]),
        (elements, incidence): (&MeshElements<D>, &Incidence),
        moduli: LpsModuli,
        thickness: f64,
    ) -> Self {
        let n = volume.len();
        let d = D as f64;
        let m0 =
            crate::material::state_based::continuum_weighted_volume(bonds.kernel, D, bonds.horizon)
                * thickness;
        let owner = owners(bonds);
        let weight: Vec<f64> = (0..bonds.len())
            .map(|b| omega[b] * bonds.kernel.shape(bonds.length[b], bonds.horizon))
            .collect();
        let theta_coef: Vec<f64> = (0..bonds.len())
            .map(|b| d * weight[b] * bonds.length[b] * volume[bonds.neighbour[b] as usize])
            .collect();
        let force_coef: Vec<f64> = (0..bonds.len())
            .map(|b| moduli.dilatation * theta_coef[b] * volume[owner[b]])
            .collect();
        let mut inv_m = vec![0.0; n];
        let mut near = vec![false; n];
        for i in (0..n).filter(|&i| is_pd[i]) {
            let mut m = 0.0;
            for b in bonds.start[i]..bonds.start[i + 1] {
                let j = bonds.neighbour[b] as usize;
                if bonds.intact[b] {
                    m += theta_coef[b] * bonds.length[b] / d;
                }
                near[j] |= !is_pd[j];
            }
            inv_m[i] = if m > 0.0 { 1.0 / m } else { 0.0 };
        }
        let (start, entries) = incidence;
        let fem_rows: Vec<Vec<(u32, [f64; D])>> = (0..n)
            .into_par_iter()
            .map(|j| {
                if !near[j] {
                    return Vec::new();
                }
                let els = &entries[start[j]..start[j + 1]];
                let scale = 1.0 / (m0 * els.len().max(1) as f64);
                let mut row: Vec<(u32, [f64; D])> = Vec::new();
                for &(e, _) in els {
                    let tr = elements.centre_trace(e as usize);
                    for (&p, c) in elements.element(e as usize).iter().zip(tr) {
                        let v: [f64; D] = std::array::from_fn(|q| scale * c[q]);
                        match row.iter_mut().find(|(k, _)| *k == p) {
                            Some((_, w)) => (0..D).for_each(|q| w[q] += v[q]),
                            None => row.push((p, v)),
                        }
                    }
                }
                row
            })
            .collect();
        for j in (0..n).filter(|&j| near[j]) {
            inv_m[j] = 1.0 / m0;
        }
        Self {
            inv_m,
            m0,
            theta_coef,
            force_coef,
            modulus: moduli.dilatation,
            correction: None,
            fem_rows,
        }
    }

    /// Gives `bonds` the LPS pair term as their bond-based coefficient:
    /// `coef_b = 2b g(|ξ|) |ξ| (1/m_i + 1/m_j) V_i V_j` (N), `b` = `moduli.pair` (Pa).
    pub fn set_pair(&self, bonds: &mut PointBonds<D>, volume: &[f64], moduli: LpsModuli) {
        let owner = owners(bonds);
        for b in 0..bonds.len() {
            let (i, j) = (owner[b], bonds.neighbour[b] as usize);
            let l = bonds.length[b];
            bonds.coef[b] = 2.0
                * moduli.pair
                * bonds.kernel.shape(l, bonds.horizon)
                * l
                * (self.inv_m[i] + self.inv_m[j])
                * volume[i]
                * volume[j];
        }
    }

    /// `q = θ/m` (m⁻⁵ in 3D) of every PD point and of the FEM nodes they see, under the
    /// displacements `u` (m): with `linear` the small-displacement extension
    /// `n·(u_j − u_i)`, else `|ξ + u_j − u_i| − |ξ|`. Intact bonds only; with `s0`, the
    /// bonds stretched to s0 or past are left out too and listed per point (both ends of
    /// a PD–PD bond see the same stretch to the bit, so both leave it out).
    pub fn dilatations(
        &self,
        bonds: &PointBonds<D>,
        u: &[Vec<f64>; D],
        linear: bool,
        s0: Option<f64>,
    ) -> (Vec<f64>, Vec<(usize, Vec<usize>)>) {
        let n = self.inv_m.len();
        let per_node: Vec<(f64, Vec<usize>)> = (0..n)
            .into_par_iter()
            .map(|i| {
                if bonds.start[i] == bonds.start[i + 1] {
                    let q = self.fem_rows[i]
                        .iter()
                        .map(|(p, c)| (0..D).map(|d| c[d] * u[d][*p as usize]).sum::<f64>())
                        .sum();
                    return (q, Vec::new());
                }
                let mut sum = 0.0;
                let mut past = Vec::new();
                for b in bonds.start[i]..bonds.start[i + 1] {
                    if !bonds.intact[b] {
                        continue;
                    }
                    let (e, stretch) = extension(bonds, b, i, u, linear);
                    if s0.is_some_and(|s0| stretch >= s0) && !bonds.unbreakable[b] {
                        past.push(b);
                        continue;
                    }
                    sum += self.theta_coef[b] * e;
                }
                (sum * self.inv_m[i] * self.inv_m[i], past)
            })
            .collect();
        let mut q = Vec::with_capacity(n);
        let mut past = Vec::new();
        for (i, (qi, p)) in per_node.into_iter().enumerate() {
            q.push(qi);
            if !p.is_empty() {
                past.push((i, p));
            }
        }
        (q, past)
    }

    /// Point `i`'s dilatation force (N) for the dilatations `q`
    /// ([`Self::dilatations`]): along the deformed bonds, or with `linear` the
    /// reference ones. Intact bonds only.
    pub fn force(
        &self,
        bonds: &PointBonds<D>,
        i: usize,
        u: &[Vec<f64>; D],
        q: &[f64],
        linear: bool,
    ) -> [f64; D] {
        let mut f = [0.0; D];
        for b in bonds.start[i]..bonds.start[i + 1] {
            if !bonds.intact[b] {
                continue;
            }
            let j = bonds.neighbour[b] as usize;
            let dir: [f64; D] = if linear {
                std::array::from_fn(|d| bonds.xi[b][d] / bonds.length[b])
            } else {
                let y: [f64; D] = std::array::from_fn(|d| bonds.xi[b][d] + u[d][j] - u[d][i]);
                let ly = y.iter().map(|v| v * v).sum::<f64>().sqrt();
                std::array::from_fn(|d| y[d] / ly)
            };
            let k = self.force_coef[b] * (q[i] + q[j]);
            for d in 0..D {
                f[d] += k * dir[d];
            }
        }
        f
    }

    /// The blocks of PD point `i`'s row of the linearised dilatation force: `(p, K_ip)`
    /// with `F_i = −Σ_p K_ip u_p` (N/m), unsorted, one entry per contribution. Broken
    /// bonds give zero blocks in the places they had, so that the assembled matrix keeps
    /// its pattern as bonds break.
    pub fn block_row(&self, bonds: &PointBonds<D>, i: usize) -> Vec<(u32, [[f64; D]; D])> {
        let mut row = Vec::new();
        let mut own_dir = [0.0; D];
        let mut dq = Vec::new();
        for b in bonds.start[i]..bonds.start[i + 1] {
            let live = if bonds.intact[b] { 1.0 } else { 0.0 };
            let fcn: [f64; D] = std::array::from_fn(|d| {
                live * self.force_coef[b] * bonds.xi[b][d] / bonds.length[b]
            });
            for d in 0..D {
                own_dir[d] += fcn[d];
            }
            dq.clear();
            self.dq(bonds, bonds.neighbour[b] as usize, &mut dq);
            row.extend(dq.iter().map(|&(p, v)| (p, outer_neg(fcn, v))));
        }
        dq.clear();
        self.dq(bonds, i, &mut dq);
        row.extend(dq.iter().map(|&(p, v)| (p, outer_neg(own_dir, v))));
        row
    }

    /// `∂q_p/∂u` as (node, row vector) pairs (linear extensions).
    fn dq(&self, bonds: &PointBonds<D>, p: usize, out: &mut Vec<(u32, [f64; D])>) {
        if bonds.start[p] == bonds.start[p + 1] {
            out.extend_from_slice(&self.fem_rows[p]);
            return;
        }
        let mut own = [0.0; D];
        for l in bonds.start[p]..bonds.start[p + 1] {
            let live = if bonds.intact[l] { 1.0 } else { 0.0 };
            let c = live * self.inv_m[p] * self.inv_m[p] * self.theta_coef[l] / bonds.length[l];
            let v: [f64; D] = std::array::from_fn(|d| c * bonds.xi[l][d]);
            out.push((bonds.neighbour[l], v));
            for d in 0..D {
                own[d] -= v[d];
            }
        }
        out.push((p as u32, own));
    }

    /// A bound (N/m) on the row sums `Σ_p |K_ip|` of PD point `i`'s linearised
    /// dilatation force, per axis (Gershgorin): for the stable time step.
    pub fn row_bound(&self, bonds: &PointBonds<D>, i: usize) -> f64 {
        let dq_norm = |p: usize| -> f64 {
            if bonds.start[p] == bonds.start[p + 1] {
                return self.fem_rows[p]
                    .iter()
                    .map(|(_, v)| v.iter().map(|x| x.abs()).sum::<f64>())
                    .sum();
            }
            let s: f64 = (bonds.start[p]..bonds.start[p + 1])
                .map(|l| self.theta_coef[l].abs())
                .sum();
            2.0 * (D as f64).sqrt() * self.inv_m[p] * self.inv_m[p] * s
        };
        let own = dq_norm(i);
        (bonds.start[i]..bonds.start[i + 1])
            .map(|b| self.force_coef[b].abs() * (own + dq_norm(bonds.neighbour[b] as usize)))
            .sum()
    }
}

/// Per bond: the point it is a bond of.
fn owners<const D: usize>(bonds: &PointBonds<D>) -> Vec<usize> {
    (0..bonds.start.len() - 1)
        .flat_map(|i| std::iter::repeat_n(i, bonds.start[i + 1] - bonds.start[i]))
        .collect()
}

/// Bond `b`'s extension (m) at its end `i` under `u` and its stretch (–): with
/// `linear`, `n·η` and `ξ·η/|ξ|²`; else `|ξ + η| − |ξ|` and the stretch computed as
/// [`PointBonds::force`] does, `|ξ + η|/|ξ| − 1`, so that both break the same bonds. The
/// same bits from either end (the reverse bond's ξ and η are the exact negations).
fn extension<const D: usize>(
    bonds: &PointBonds<D>,
    b: usize,
    i: usize,
    u: &[Vec<f64>; D],
    linear: bool,
) -> (f64, f64) {
    let j = bonds.neighbour[b] as usize;
    let l = bonds.length[b];
    if linear {
        let p = (0..D)
            .map(|d| bonds.xi[b][d] * (u[d][j] - u[d][i]))
            .sum::<f64>();
        return (p / l, p / (l * l));
    }
    let y: [f64; D] = std::array::from_fn(|d| bonds.xi[b][d] + u[d][j] - u[d][i]);
    let ly = y.iter().map(|v| v * v).sum::<f64>().sqrt();
    (ly - l, ly / l - 1.0)
}

/// `−a ⊗ v`.
fn outer_neg<const D: usize>(a: [f64; D], v: [f64; D]) -> [[f64; D]; D] {
    std::array::from_fn(|p| std::array::from_fn(|q| -a[p] * v[q]))
}
