//! The model of a user's mesh (`geometry.mesh`): its cells as FEM elements, its nodes
//! as the unknowns. Today every cell is an FEM element; the PD region on mesh nodes,
//! joined by shared nodes as on the lattice, is the next step (docs/notes).

use crate::error::InputError;
use crate::fem::unstructured::MeshElements;
use crate::material::{Material, Setting};
use crate::mesh::Mesh;

/// A mesh and its elements.
#[derive(Clone, Debug)]
pub struct MeshModel<const D: usize> {
    /// The mesh as read (its physical groups select sets).
    pub mesh: Mesh,
    /// Node positions (m).
    pub positions: Vec<[f64; D]>,
    /// The FEM elements: the mesh's cells.
    pub elements: MeshElements<D>,
    /// Per node: a corner of some element (the others, such as a group's lone points,
    /// carry no unknowns).
    pub used: Vec<bool>,
    /// The plane setting or 3D.
    pub setting: Setting,
    /// Elastic constants.
    pub material: Material,
    /// Per node, its elements and local corner index (for the force gather).
    pub incidence: (Vec<usize>, Vec<(u32, u8)>),
}

impl<const D: usize> MeshModel<D> {
    /// The model of `mesh` in `setting` with `material`; `file` names the mesh in errors.
    pub fn build(
        mesh: Mesh,
        setting: Setting,
        material: Material,
        file: &str,
    ) -> Result<Self, InputError> {
        let dim = mesh.dim();
        if dim != D {
            let kinds: Vec<String> = mesh
                .counts_by_type()
                .iter()
                .map(|(k, n)| format!("{n} {k}"))
                .collect();
            return Err(InputError::new(
                "geometry.mesh",
                format!("{file} is a {dim}D mesh ({}), and this case's model.setting is {D}D", kinds.join(", ")),
                match D {
                    2 => "a plane model takes triangles and quadrilaterals in the x-y plane: mesh surfaces (gmsh -2), or set model.setting = \"3d\"",
                    _ => "a 3D model takes tetrahedra and hexahedra: mesh volumes (gmsh -3), or use a plane setting",
                },
            ));
        }
        let size = mesh
            .nodes
            .iter()
            .flatten()
            .fold(0.0f64, |a, v| a.max(v.abs()));
        if D == 2 {
            if let Some(i) = mesh
                .nodes
                .iter()
                .position(|p| p[2].abs() > 1e-9 * size.max(1e-300))
            {
                return Err(InputError::new(
                    "geometry.mesh",
                    format!(
                        "node {} of {file} lies off the x-y plane (z = {:e} m)",
                        mesh.node_tags[i], mesh.nodes[i][2]
                    ),
                    "a plane model's mesh lies in the plane z = 0: draw the part there",
                ));
            }
        }
        let positions: Vec<[f64; D]> = mesh
            .nodes
            .iter()
            .map(|p| std::array::from_fn(|d| p[d]))
            .collect();
        let cells = mesh.cells();
        let elements = MeshElements::build(
            &mesh,
            &positions,
            &cells,
            setting,
            material.youngs_modulus,
            material.poisson_ratio,
        )
        .map_err(|b| {
            InputError::new(
                "geometry.mesh",
                format!("element {} of {file}: {}", mesh.element_tags[b.element], b.problem),
                "remesh (Gmsh's optimiser: Mesh.Optimize = 1, or gmsh -optimize) or fix the element's node order",
            )
        })?;
        let mut used = vec![false; positions.len()];
        for &i in &elements.nodes {
            used[i as usize] = true;
        }
        let incidence = elements.incidence(positions.len());
        Ok(Self {
            mesh,
            positions,
            elements,
            used,
            setting,
            material,
            incidence,
        })
    }

    /// Number of nodes (those of the file, used or not).
    pub fn nodes(&self) -> usize {
        self.positions.len()
    }

    /// Nodes that carry unknowns.
    pub fn used_nodes(&self) -> usize {
        self.used.iter().filter(|&&u| u).count()
    }

    /// The forces `−K u` (N) per node.
    pub fn internal_forces(&self, u: &[Vec<f64>; D]) -> Vec<[f64; D]> {
        self.elements.forces(u, &self.incidence)
    }

    /// Per node, the volume-weighted mean of its elements' centroid stresses (Pa, Voigt
    /// order): the smooth field for final.csv and the pictures.
    pub fn nodal_stress(&self, u: &[Vec<f64>; D]) -> Vec<Vec<f64>> {
        let (start, entries) = &self.incidence;
        let stress: Vec<Vec<f64>> = (0..self.elements.len())
            .map(|e| self.elements.stress(e, u))
            .collect();
        let nv = crate::fem::element::voigt(D);
        (0..self.nodes())
            .map(|i| {
                let mut s = vec![0.0; nv];
                let mut w = 0.0;
                for &(e, _) in &entries[start[i]..start[i + 1]] {
                    let v = self.elements.volume[e as usize];
                    w += v;
                    for (a, b) in s.iter_mut().zip(&stress[e as usize]) {
                        *a += v * b;
                    }
                }
                if w > 0.0 {
                    s.iter_mut().for_each(|a| *a /= w);
                }
                s
            })
            .collect()
    }
}

/// The von Mises stress (Pa) of a Voigt stress in the setting (plane stress: σ_zz = 0;
/// plane strain: σ_zz = ν(σ_xx + σ_yy)).
pub fn von_mises(s: &[f64], setting: Setting, nu: f64) -> f64 {
    let (sx, sy, sz, txy, tyz, tzx) = match s.len() {
        3 => {
            let sz = match setting {
                Setting::PlaneStrain { .. } => nu * (s[0] + s[1]),
                _ => 0.0,
            };
            (s[0], s[1], sz, s[2], 0.0, 0.0)
        }
        6 => (s[0], s[1], s[2], s[3], s[4], s[5]),
        _ => (s[0], 0.0, 0.0, 0.0, 0.0, 0.0),
    };
    (0.5 * ((sx - sy).powi(2) + (sy - sz).powi(2) + (sz - sx).powi(2))
        + 3.0 * (txy * txy + tyz * tyz + tzx * tzx))
        .sqrt()
}
