//! Linear elastic elements on an unstructured mesh ([`crate::mesh`]): 3-node
//! triangles and 4-node tetrahedra (constant strain, one point), 4-node quadrilaterals
//! and 8-node hexahedra (isoparametric, 2^D Gauss points), each with its own stiffness
//! from its own node coordinates.
//!
//! Node order is Gmsh's: a quadrilateral's corners go round at natural coordinates
//! (−1,−1), (1,−1), (1,1), (−1,1); a hexahedron's bottom face (ζ = −1) so, then its top.
//! An element may come in either orientation (a mirrored mesh); its Jacobian must keep
//! one sign at every Gauss point, or the element is folded and the mesh is refused.

use super::element::{elasticity, shear_pairs, voigt};
use crate::material::Setting;
use crate::mesh::{ElementType, Mesh};
use rayon::prelude::*;

/// Most dofs of an element: 8 corners × 3 axes.
const MAX_DOFS: usize = 24;

/// Per node its elements and the node's corner index in each, in compressed rows:
/// node `i`'s are `entries[start[i]..start[i + 1]]` ([`MeshElements::incidence`]).
pub type Incidence = (Vec<usize>, Vec<(u32, u8)>);

/// The FEM elements of a mesh region, each with its stiffness.
#[derive(Clone, Debug)]
pub struct MeshElements<const D: usize> {
    /// Each element's type.
    pub kinds: Vec<ElementType>,
    /// The mesh element each one is (index into [`Mesh`]'s elements).
    pub source: Vec<usize>,
    /// Element `e`'s nodes are `nodes[offsets[e]..offsets[e + 1]]` (mesh node indices).
    pub offsets: Vec<usize>,
    /// Node indices, in the element's own order.
    pub nodes: Vec<u32>,
    /// Element `e`'s stiffness (N/m) is `stiffness[k_offsets[e]..]`, `n × n` row-major
    /// with `n = nodes · D`, dofs node-major (`a·D + d`).
    pub stiffness: Vec<f64>,
    k_offsets: Vec<usize>,
    /// Each element's strain–displacement matrix at its centroid (1/m), `nv × n`.
    b_centre: Vec<f64>,
    b_offsets: Vec<usize>,
    /// Each element's volume (m³; area × thickness in 2D).
    pub volume: Vec<f64>,
    /// The elasticity matrix (Pa), Voigt order of [`super::LatticeElement`].
    pub elasticity: Vec<f64>,
}

/// A mesh element that cannot be an FEM element.
#[derive(Clone, Debug, PartialEq)]
pub struct BadElement {
    /// Index of the mesh element.
    pub element: usize,
    /// What is wrong.
    pub problem: String,
}

/// Natural coordinates of Gmsh's quadrilateral and hexahedron corners.
const QUAD: [[f64; 2]; 4] = [[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]];
const HEX: [[f64; 3]; 8] = [
    [-1.0, -1.0, -1.0],
    [1.0, -1.0, -1.0],
    [1.0, 1.0, -1.0],
    [-1.0, 1.0, -1.0],
    [-1.0, -1.0, 1.0],
    [1.0, -1.0, 1.0],
    [1.0, 1.0, 1.0],
    [-1.0, 1.0, 1.0],
];

/// Derivatives of the shape functions with respect to the natural coordinates at `xi`,
/// one `[∂N/∂ξ_d]` per node.
fn natural_gradients<const D: usize>(kind: ElementType, xi: [f64; D]) -> Vec<[f64; D]> {
    match kind {
        ElementType::Tri3 | ElementType::Tet4 => {
            // N_0 = 1 − Σ ξ, N_a = ξ_{a−1}
            let mut g = vec![[0.0; D]; D + 1];
            for d in 0..D {
                g[0][d] = -1.0;
                g[d + 1][d] = 1.0;
            }
            g
        }
        ElementType::Quad4 | ElementType::Hex8 => {
            let corners: Vec<[f64; D]> = if D == 2 {
                QUAD.iter().map(|c| std::array::from_fn(|d| c[d])).collect()
            } else {
                HEX.iter().map(|c| std::array::from_fn(|d| c[d])).collect()
            };
            corners
                .iter()
                .map(|c| {
                    std::array::from_fn(|d| {
                        let mut v = 0.5 * c[d];
                        for e in 0..D {
                            if e != d {
                                v *= 0.5 * (1.0 + c[e] * xi[e]);
                            }
                        }
                        v
                    })
                })
                .collect()
        }
        ElementType::Point | ElementType::Line2 => Vec::new(),
    }
}

/// The integration points and weights of an element type.
fn gauss<const D: usize>(kind: ElementType) -> Vec<([f64; D], f64)> {
    match kind {
        ElementType::Tri3 => vec![([1.0 / 3.0; D], 0.5)],
        ElementType::Tet4 => vec![([0.25; D], 1.0 / 6.0)],
        _ => {
            let g = 1.0 / 3f64.sqrt();
            (0..1usize << D)
                .map(|p| {
                    (
                        std::array::from_fn(|d| if (p >> d) & 1 == 1 { g } else { -g }),
                        1.0,
                    )
                })
                .collect()
        }
    }
}

fn centroid<const D: usize>(kind: ElementType) -> [f64; D] {
    match kind {
        ElementType::Tri3 => [1.0 / 3.0; D],
        ElementType::Tet4 => [0.25; D],
        _ => [0.0; D],
    }
}

/// The inverse and determinant of a D × D matrix (D ≤ 3).
fn invert<const D: usize>(j: [[f64; D]; D]) -> ([[f64; D]; D], f64) {
    let mut inv = [[0.0; D]; D];
    let det;
    if D == 2 {
        det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
        inv[0][0] = j[1][1] / det;
        inv[0][1] = -j[0][1] / det;
        inv[1][0] = -j[1][0] / det;
        inv[1][1] = j[0][0] / det;
    } else {
        let m = |r: usize, c: usize| j[r % 3][c % 3];
        det = (0..3)
            .map(|c| j[0][c] * (m(1, c + 1) * m(2, c + 2) - m(1, c + 2) * m(2, c + 1)))
            .sum();
        for r in 0..3 {
            for c in 0..3 {
                // inverse = adjugate / det: inv[r][c] = cofactor(c, r) / det
                inv[r][c] =
                    (m(c + 1, r + 1) * m(c + 2, r + 2) - m(c + 1, r + 2) * m(c + 2, r + 1)) / det;
            }
        }
    }
    (inv, det)
}

/// B (1/m, `nv × n`) and det J at natural coordinates `xi` of an element with corners `x`.
fn strain_matrix<const D: usize>(
    kind: ElementType,
    x: &[[f64; D]],
    xi: [f64; D],
) -> (Vec<f64>, f64) {
    let gn = natural_gradients::<D>(kind, xi);
    let nn = gn.len();
    let n = nn * D;
    // J_pq = ∂x_q/∂ξ_p
    let mut j = [[0.0; D]; D];
    for (a, g) in gn.iter().enumerate() {
        for p in 0..D {
            for q in 0..D {
                j[p][q] += g[p] * x[a][q];
            }
        }
    }
    let (inv, det) = invert(j);
    let nv = voigt(D);
    let mut b = vec![0.0; nv * n];
    for (a, g) in gn.iter().enumerate() {
        // ∂N/∂x_q = Σ_p (J⁻¹)_qp ∂N/∂ξ_p
        let grad: [f64; D] = std::array::from_fn(|q| (0..D).map(|p| inv[q][p] * g[p]).sum());
        for d in 0..D {
            b[d * n + a * D + d] = grad[d];
        }
        for (s, (p, q)) in shear_pairs(D).into_iter().enumerate() {
            b[(D + s) * n + a * D + p] = grad[q];
            b[(D + s) * n + a * D + q] = grad[p];
        }
    }
    (b, det)
}

/// The volume (m³, with `factor` the thickness in 2D) of a cell with corners `x`, by
/// the element's own quadrature; negative or zero for a folded or flat one.
pub fn cell_volume<const D: usize>(kind: ElementType, x: &[[f64; D]], factor: f64) -> f64 {
    gauss::<D>(kind)
        .into_iter()
        .map(|(xi, w)| strain_matrix(kind, x, xi).1.abs() * w * factor)
        .sum()
}

/// The faces of a cell (edges of a 2D cell, triangles or quadrilaterals of a 3D one), as
/// node lists: a face that belongs to one cell only is on the body's boundary.
pub fn cell_faces(kind: ElementType, n: &[u32]) -> Vec<Vec<u32>> {
    let pick = |ix: &[usize]| ix.iter().map(|&k| n[k]).collect::<Vec<u32>>();
    match kind {
        ElementType::Tri3 => vec![pick(&[0, 1]), pick(&[1, 2]), pick(&[2, 0])],
        ElementType::Quad4 => vec![pick(&[0, 1]), pick(&[1, 2]), pick(&[2, 3]), pick(&[3, 0])],
        ElementType::Tet4 => vec![
            pick(&[0, 1, 2]),
            pick(&[0, 1, 3]),
            pick(&[0, 2, 3]),
            pick(&[1, 2, 3]),
        ],
        ElementType::Hex8 => vec![
            pick(&[0, 1, 2, 3]),
            pick(&[4, 5, 6, 7]),
            pick(&[0, 1, 5, 4]),
            pick(&[1, 2, 6, 5]),
            pick(&[2, 3, 7, 6]),
            pick(&[3, 0, 4, 7]),
        ],
        _ => Vec::new(),
    }
}

impl<const D: usize> MeshElements<D> {
    /// The elements `cells` of `mesh` (of dimension D) for the setting, Young's modulus
    /// `e` (Pa) and Poisson ratio `nu`; `positions` are the nodes' coordinates (m).
    pub fn build(
        mesh: &Mesh,
        positions: &[[f64; D]],
        cells: &[usize],
        setting: Setting,
        e: f64,
        nu: f64,
    ) -> Result<Self, BadElement> {
        let factor = match setting {
            Setting::PlaneStress { thickness } | Setting::PlaneStrain { thickness } => thickness,
            Setting::Bar { area } => area,
            Setting::Solid => 1.0,
        };
        let c = elasticity(setting, e, nu);
        let nv = voigt(D);
        let one = |m: usize| -> Result<(Vec<f64>, Vec<f64>, f64), BadElement> {
            let kind = mesh.kinds[m];
            if kind.dim() != D {
                return Err(BadElement {
                    element: m,
                    problem: format!("a {} in a {D}D model", kind.name()),
                });
            }
            let x: Vec<[f64; D]> = mesh
                .element(m)
                .iter()
                .map(|&i| positions[i as usize])
                .collect();
            let n = x.len() * D;
            let mut k = vec![0.0; n * n];
            let mut volume = 0.0;
            let mut sign = 0.0;
            for (xi, w) in gauss::<D>(kind) {
                let (b, det) = strain_matrix(kind, &x, xi);
                let size = x
                    .iter()
                    .flatten()
                    .fold(0.0f64, |a, v| a.max(v.abs()))
                    .max(1e-300);
                if !(det.abs() > 1e-12 * size.powi(D as i32)) || det * sign < 0.0 {
                    return Err(BadElement {
                        element: m,
                        problem: format!("the {} is degenerate or folded (its Jacobian is {det:.3e} at a Gauss point)", kind.name()),
                    });
                }
                sign = det.signum();
                let dv = det.abs() * w * factor;
                volume += dv;
                let mut cb = vec![0.0; nv * n];
                for s in 0..nv {
                    for jj in 0..n {
                        cb[s * n + jj] = (0..nv).map(|t| c[s * nv + t] * b[t * n + jj]).sum();
                    }
                }
                for i in 0..n {
                    for jj in 0..n {
                        let v: f64 = (0..nv).map(|s| b[s * n + i] * cb[s * n + jj]).sum();
                        k[i * n + jj] += v * dv;
                    }
                }
            }
            let (bc, _) = strain_matrix(kind, &x, centroid::<D>(kind));
            Ok((k, bc, volume))
        };
        let built: Vec<(Vec<f64>, Vec<f64>, f64)> = cells
            .par_iter()
            .map(|&m| one(m))
            .collect::<Result<_, _>>()?;
        let mut out = Self {
            kinds: Vec::with_capacity(cells.len()),
            source: cells.to_vec(),
            offsets: vec![0],
            nodes: Vec::new(),
            stiffness: Vec::new(),
            k_offsets: vec![0],
            b_centre: Vec::new(),
            b_offsets: vec![0],
            volume: Vec::with_capacity(cells.len()),
            elasticity: c,
        };
        for (&m, (k, b, v)) in cells.iter().zip(built) {
            out.kinds.push(mesh.kinds[m]);
            out.nodes.extend_from_slice(mesh.element(m));
            out.offsets.push(out.nodes.len());
            out.stiffness.extend(k);
            out.k_offsets.push(out.stiffness.len());
            out.b_centre.extend(b);
            out.b_offsets.push(out.b_centre.len());
            out.volume.push(v);
        }
        Ok(out)
    }

    /// Number of elements.
    pub fn len(&self) -> usize {
        self.kinds.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.kinds.is_empty()
    }

    /// Element `e`'s node indices.
    pub fn element(&self, e: usize) -> &[u32] {
        &self.nodes[self.offsets[e]..self.offsets[e + 1]]
    }

    /// Element `e`'s stiffness (N/m), `n × n` row-major.
    pub fn element_stiffness(&self, e: usize) -> &[f64] {
        &self.stiffness[self.k_offsets[e]..self.k_offsets[e + 1]]
    }

    fn gather(&self, e: usize, u: &[Vec<f64>; D]) -> ([f64; MAX_DOFS], usize) {
        let mut ue = [0.0; MAX_DOFS];
        let nodes = self.element(e);
        for (a, &i) in nodes.iter().enumerate() {
            for d in 0..D {
                ue[a * D + d] = u[d][i as usize];
            }
        }
        (ue, nodes.len() * D)
    }

    /// Element `e`'s strain at its centroid, Voigt order (engineering shears).
    pub fn strain(&self, e: usize, u: &[Vec<f64>; D]) -> Vec<f64> {
        let (ue, n) = self.gather(e, u);
        let b = &self.b_centre[self.b_offsets[e]..self.b_offsets[e + 1]];
        (0..voigt(D))
            .map(|s| (0..n).map(|j| b[s * n + j] * ue[j]).sum())
            .collect()
    }

    /// The coefficients (1/m) of each corner's displacement in the trace of element
    /// `e`'s centroid strain, `Σ_d ε_dd` (in-plane in 2D), per corner and axis.
    pub fn centre_trace(&self, e: usize) -> Vec<[f64; D]> {
        let b = &self.b_centre[self.b_offsets[e]..self.b_offsets[e + 1]];
        let corners = self.element(e).len();
        let n = corners * D;
        (0..corners)
            .map(|a| std::array::from_fn(|q| (0..D).map(|s| b[s * n + a * D + q]).sum()))
            .collect()
    }

    /// Element `e`'s stress at its centroid (Pa), Voigt order.
    pub fn stress(&self, e: usize, u: &[Vec<f64>; D]) -> Vec<f64> {
        let eps = self.strain(e, u);
        let nv = eps.len();
        (0..nv)
            .map(|s| (0..nv).map(|t| self.elasticity[s * nv + t] * eps[t]).sum())
            .collect()
    }

    /// Strain energy (J).
    pub fn energy(&self, u: &[Vec<f64>; D]) -> f64 {
        (0..self.len())
            .map(|e| {
                let (ue, n) = self.gather(e, u);
                let k = self.element_stiffness(e);
                let mut x = 0.0;
                for i in 0..n {
                    for j in 0..n {
                        x += ue[i] * k[i * n + j] * ue[j];
                    }
                }
                0.5 * x
            })
            .sum()
    }

    /// The memory these elements hold (bytes): their stiffnesses, centroid B matrices,
    /// elasticities and indices.
    pub fn heap_bytes(&self) -> usize {
        8 * (self.stiffness.len() + self.b_centre.len() + self.volume.len() + self.elasticity.len())
            + 8 * (self.source.len()
                + self.offsets.len()
                + self.k_offsets.len()
                + self.b_offsets.len())
            + 4 * self.nodes.len()
            + self.kinds.len()
    }

    /// Per node, the elements it is a corner of, with its local index: CSR over nodes.
    pub fn incidence(&self, nodes: usize) -> (Vec<usize>, Vec<(u32, u8)>) {
        let mut start = vec![0usize; nodes + 1];
        for &i in &self.nodes {
            start[i as usize + 1] += 1;
        }
        for k in 0..nodes {
            start[k + 1] += start[k];
        }
        let mut next = start.clone();
        let mut entries = vec![(0u32, 0u8); self.nodes.len()];
        for e in 0..self.len() {
            for (a, &i) in self.element(e).iter().enumerate() {
                entries[next[i as usize]] = (e as u32, a as u8);
                next[i as usize] += 1;
            }
        }
        (start, entries)
    }

    /// The forces `−K u` (N) at every node, gathered node by node over its elements (in
    /// element order), so the sums do not depend on the thread count.
    pub fn forces(
        &self,
        u: &[Vec<f64>; D],
        incidence: &(Vec<usize>, Vec<(u32, u8)>),
    ) -> Vec<[f64; D]> {
        self.forces_with(u, incidence, &mut ElementScratch::default())
    }

    /// [`Self::forces`] with the per-element forces kept in `scratch` between calls (an
    /// explicit run's every step). Each element's `K_e u_e` is formed once, in
    /// parallel over the elements, then each node sums its elements' entries in its
    /// incidence order: the bits of a node-by-node gather (the same dot products and
    /// sums, in the same order; a unit test compares them), with each element's
    /// displacements gathered once instead of once per corner: the 3D stiffened panel's
    /// explicit run took 18 s instead of 62 s.
    pub fn forces_with(
        &self,
        u: &[Vec<f64>; D],
        incidence: &(Vec<usize>, Vec<(u32, u8)>),
        scratch: &mut ElementScratch,
    ) -> Vec<[f64; D]> {
        let fe = &mut scratch.0;
        fe.resize(self.len(), [0.0; MAX_DOFS]);
        fe.par_iter_mut().enumerate().for_each(|(e, out)| {
            let (ue, n) = self.gather(e, u);
            let k = self.element_stiffness(e);
            for (r, o) in out[..n].iter_mut().enumerate() {
                *o = k[r * n..][..n]
                    .iter()
                    .zip(&ue[..n])
                    .map(|(k, x)| k * x)
                    .sum::<f64>();
            }
        });
        let fe = &*fe;
        let (start, entries) = incidence;
        (0..start.len() - 1)
            .into_par_iter()
            .map(|i| {
                let mut f = [0.0; D];
                for &(e, a) in &entries[start[i]..start[i + 1]] {
                    for p in 0..D {
                        f[p] -= fe[e as usize][a as usize * D + p];
                    }
                }
                f
            })
            .collect()
    }

    /// Lumped masses (kg) per node: each element's mass shared equally by its corners
    /// (exact row sums for the simplices, the usual diagonal for the tensor cells).
    pub fn lumped_masses(&self, nodes: usize, density: f64) -> Vec<f64> {
        let mut m = vec![0.0; nodes];
        for e in 0..self.len() {
            let el = self.element(e);
            let share = density * self.volume[e] / el.len() as f64;
            for &i in el {
                m[i as usize] += share;
            }
        }
        m
    }
}

/// Per-element forces kept between the force sweeps of an explicit run
/// ([`MeshElements::forces_with`]).
#[derive(Clone, Debug, Default)]
pub struct ElementScratch(Vec<[f64; MAX_DOFS]>);

/// The consistent nodal forces (N) of a uniform traction `t` (Pa) on the boundary
/// facets `facets` of a mesh (lines in 2D, with the thickness `thickness`; triangles and
/// quadrilaterals in 3D), added to `loads`. Each facet's force is ∫ N_a t dA: a line's or
/// a triangle's shared equally by its corners, a quadrilateral's by 2 × 2 Gauss points.
pub fn add_facet_traction<const D: usize>(
    mesh: &Mesh,
    positions: &[[f64; D]],
    facets: &[usize],
    t: [f64; D],
    thickness: f64,
    loads: &mut [[f64; D]],
) {
    for &f in facets {
        let nodes = mesh.element(f);
        let x: Vec<[f64; 3]> = nodes
            .iter()
            .map(|&i| std::array::from_fn(|d| if d < D { positions[i as usize][d] } else { 0.0 }))
            .collect();
        let sub = |a: [f64; 3], b: [f64; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
        let cross = |a: [f64; 3], b: [f64; 3]| {
            [
                a[1] * b[2] - a[2] * b[1],
                a[2] * b[0] - a[0] * b[2],
                a[0] * b[1] - a[1] * b[0],
            ]
        };
        let norm = |a: [f64; 3]| (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
        let shares: Vec<f64> = match mesh.kinds[f] {
            ElementType::Line2 => vec![0.5 * norm(sub(x[1], x[0])) * thickness; 2],
            ElementType::Tri3 => vec![norm(cross(sub(x[1], x[0]), sub(x[2], x[0]))) / 6.0; 3],
            ElementType::Quad4 => {
                let g = 1.0 / 3f64.sqrt();
                let mut w = vec![0.0; 4];
                for p in 0..4 {
                    let xi = [
                        if p & 1 == 1 { g } else { -g },
                        if p & 2 == 2 { g } else { -g },
                    ];
                    let n: Vec<f64> = QUAD
                        .iter()
                        .map(|c| 0.25 * (1.0 + c[0] * xi[0]) * (1.0 + c[1] * xi[1]))
                        .collect();
                    let mut d0 = [0.0; 3];
                    let mut d1 = [0.0; 3];
                    for (a, c) in QUAD.iter().enumerate() {
                        for k in 0..3 {
                            d0[k] += 0.25 * c[0] * (1.0 + c[1] * xi[1]) * x[a][k];
                            d1[k] += 0.25 * c[1] * (1.0 + c[0] * xi[0]) * x[a][k];
                        }
                    }
                    let da = norm(cross(d0, d1));
                    for a in 0..4 {
                        w[a] += n[a] * da;
                    }
                }
                w
            }
            _ => vec![0.0; nodes.len()],
        };
        for (&i, s) in nodes.iter().zip(shares) {
            for d in 0..D {
                loads[i as usize][d] += s * t[d];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::ElementType::*;

    fn single(kind: ElementType, x: Vec<[f64; 3]>) -> Mesh {
        Mesh {
            nodes: x.clone(),
            node_tags: (1..=x.len() as u64).collect(),
            kinds: vec![kind],
            element_tags: vec![1],
            offsets: vec![0, x.len()],
            connectivity: (0..x.len() as u32).collect(),
            entity: vec![(kind.dim() as u8, 1)],
            ..Default::default()
        }
    }

    fn check_rigid_and_uniform<const D: usize>(kind: ElementType, x: Vec<[f64; 3]>, volume: f64) {
        let mesh = single(kind, x);
        let pos: Vec<[f64; D]> = mesh
            .nodes
            .iter()
            .map(|p| std::array::from_fn(|d| p[d]))
            .collect();
        let setting = if D == 2 {
            Setting::PlaneStress { thickness: 0.1 }
        } else {
            Setting::Solid
        };
        let el = MeshElements::<D>::build(&mesh, &pos, &[0], setting, 200e9, 0.3).unwrap();
        assert!(
            (el.volume[0] - volume).abs() < 1e-12 * volume,
            "{} {volume}",
            el.volume[0]
        );
        let inc = el.incidence(pos.len());
        // A rigid rotation has no force; a uniform strain has the strain energy ½ σ:ε V.
        let rot: [Vec<f64>; D] = std::array::from_fn(|d| {
            pos.iter()
                .map(|p| {
                    if d == 0 {
                        -p[1]
                    } else if d == 1 {
                        p[0]
                    } else {
                        0.0
                    }
                })
                .collect()
        });
        let f = el.forces(&rot, &inc);
        assert!(f.iter().flatten().all(|v| v.abs() < 1e-3), "{f:?}");
        let g = 1e-3;
        let stretch: [Vec<f64>; D] = std::array::from_fn(|d| {
            pos.iter()
                .map(|p| if d == 0 { g * p[0] } else { 0.0 })
                .collect()
        });
        let s = el.stress(0, &stretch);
        let c00 = el.elasticity[0];
        assert!((s[0] - c00 * g).abs() < 1e-9 * c00 * g, "{s:?}");
        let w = el.energy(&stretch);
        assert!((w - 0.5 * c00 * g * g * volume).abs() < 1e-9 * w, "{w}");
    }

    #[test]
    fn element_first_forces_are_the_bits_of_a_node_by_node_gather() {
        // Two tetrahedra and a hexahedron sharing nodes, a displacement with no pattern:
        // each node's sum over its elements in incidence order, as the gather that
        // formed `K_e u_e` at each corner did.
        let x = vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [1.0, 1.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 1.0],
            [1.0, 0.0, 1.0],
            [1.0, 1.0, 1.0],
            [0.0, 1.0, 1.0],
            [0.4, 0.5, 1.8],
        ];
        let mesh = Mesh {
            nodes: x.clone(),
            node_tags: (1..=x.len() as u64).collect(),
            kinds: vec![Hex8, Tet4, Tet4],
            element_tags: vec![1, 2, 3],
            offsets: vec![0, 8, 12, 16],
            connectivity: vec![0, 1, 2, 3, 4, 5, 6, 7, 4, 5, 6, 8, 4, 6, 7, 8],
            entity: vec![(3, 1); 3],
            ..Default::default()
        };
        let pos: Vec<[f64; 3]> = x.clone();
        let el =
            MeshElements::<3>::build(&mesh, &pos, &[0, 1, 2], Setting::Solid, 200e9, 0.3).unwrap();
        let inc = el.incidence(pos.len());
        let u: [Vec<f64>; 3] = std::array::from_fn(|d| {
            (0..pos.len())
                .map(|i| ((i * 7 + d * 3) as f64 * 0.37).sin() * 1e-4)
                .collect()
        });
        let fast = el.forces_with(&u, &inc, &mut ElementScratch::default());
        let (start, entries) = &inc;
        for i in 0..pos.len() {
            let mut f = [0.0; 3];
            for &(e, a) in &entries[start[i]..start[i + 1]] {
                let (ue, n) = el.gather(e as usize, &u);
                let k = el.element_stiffness(e as usize);
                for p in 0..3 {
                    let row = &k[(a as usize * 3 + p) * n..][..n];
                    f[p] -= row.iter().zip(&ue[..n]).map(|(k, x)| k * x).sum::<f64>();
                }
            }
            assert_eq!(f, fast[i], "node {i}");
        }
    }

    #[test]
    fn each_element_is_exact_in_uniform_strain_and_free_in_rotation() {
        let t = 0.1;
        check_rigid_and_uniform::<2>(
            Tri3,
            vec![[0.0, 0.0, 0.0], [2.0, 0.2, 0.0], [0.5, 1.5, 0.0]],
            0.5 * (2.0 * 1.5 - 0.2 * 0.5) * t,
        );
        // Clockwise: the mirrored triangle is the same element.
        check_rigid_and_uniform::<2>(
            Tri3,
            vec![[0.0, 0.0, 0.0], [0.5, 1.5, 0.0], [2.0, 0.2, 0.0]],
            0.5 * (2.0 * 1.5 - 0.2 * 0.5) * t,
        );
        check_rigid_and_uniform::<2>(
            Quad4,
            vec![
                [0.0, 0.0, 0.0],
                [2.0, 0.0, 0.0],
                [2.5, 1.0, 0.0],
                [0.0, 1.0, 0.0],
            ],
            2.25 * t,
        );
        check_rigid_and_uniform::<3>(
            Tet4,
            vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [0.0, 0.0, 1.0],
            ],
            1.0 / 6.0,
        );
        let mut hex: Vec<[f64; 3]> = HEX
            .iter()
            .map(|c| [c[0] + 1.0, c[1] + 1.0, c[2] + 1.0])
            .collect();
        hex[6] = [2.3, 2.2, 2.1];
        let v = {
            let mesh = single(Hex8, hex.clone());
            let pos: Vec<[f64; 3]> = mesh.nodes.clone();
            MeshElements::<3>::build(&mesh, &pos, &[0], Setting::Solid, 1.0, 0.3)
                .unwrap()
                .volume[0]
        };
        assert!(v > 8.0 && v < 8.0 + 0.3 * 2.2 * 2.1, "{v}");
        check_rigid_and_uniform::<3>(Hex8, hex, v);
    }

    #[test]
    fn a_folded_element_is_refused() {
        let mesh = single(
            Quad4,
            vec![
                [0.0, 0.0, 0.0],
                [1.0, 1.0, 0.0],
                [1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
            ],
        );
        let pos: Vec<[f64; 2]> = mesh.nodes.iter().map(|p| [p[0], p[1]]).collect();
        let e = MeshElements::<2>::build(
            &mesh,
            &pos,
            &[0],
            Setting::PlaneStress { thickness: 1.0 },
            1.0,
            0.3,
        )
        .unwrap_err();
        assert!(e.problem.contains("folded"), "{}", e.problem);
    }
}
