//! The model of a user's mesh (`geometry.mesh`): its nodes are the unknowns, each a PD
//! point or an FEM node, joined by shared nodes as on the lattice (docs/model.md §3):
//! a cell with an FEM corner is an FEM element and gives force to its FEM corners; a
//! PD point's bonds reach every node within δ (FEM nodes as virtual PD points) and give
//! force to it alone. A PD point's volume is its vertex-lumped share of the cells.

use crate::error::InputError;
use crate::fem::unstructured::MeshElements;
use crate::geometry::PreCrack;
use crate::lattice::NodeKind;
use crate::material::{Kernel, LpsModuli, Material, Setting};
use crate::mesh::{ElementType, Mesh};
use crate::pd::irregular::MomentSet;
use crate::pd::point_bonds::PointBonds;
use crate::pd::point_lps::PointDilatation;

/// The PD part of a mesh model.
#[derive(Clone, Debug)]
pub struct MeshPd {
    /// Per node: a PD point.
    pub is_pd: Vec<bool>,
    /// Horizon δ (m).
    pub horizon: f64,
    /// Micromodulus kernel (the LPS's influence function).
    pub kernel: Kernel,
    /// The LPS constants, for `model.formulation = "lps"`; None for bond-based PD.
    pub lps: Option<LpsModuli>,
    /// Pre-cracks (`[[crack]]`): the bonds that cross them start broken.
    pub cracks: Vec<PreCrack>,
    /// Per node: inside a `no_fail` region (its bonds never break); empty for none.
    pub no_fail: Vec<bool>,
    /// Partial volumes by the lattice's rule (`pd.partial_volumes`).
    pub partial_volumes: bool,
    /// Correct the moments of whole families (`pd.moment_correction`).
    pub moment_correction: bool,
}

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
    /// Per node: PD point, FEM node, or in no cell (absent).
    pub kind: Vec<NodeKind>,
    /// Per node: its vertex-lumped volume (m³).
    pub volume: Vec<f64>,
    /// The PD points' bonds, if the model has any (with the LPS, their pair term).
    pub bonds: Option<PointBonds<D>>,
    /// The LPS dilatation of the PD points, for `model.formulation = "lps"`.
    pub lps: Option<PointDilatation<D>>,
    /// The PD points whose family lies whole inside the body (the corrected ones).
    pub complete: Vec<usize>,
    /// Micromodulus constant c0 (N/m⁶, thickness folded in); 0 without PD.
    pub c0: f64,
}

impl<const D: usize> MeshModel<D> {
    /// The model of `mesh` in `setting` with `material`; `file` names the mesh in errors.
    pub fn build(
        mesh: Mesh,
        (setting, material): (Setting, Material),
        file: &str,
        pd: Option<MeshPd>,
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
        let n = positions.len();
        let is_pd = pd
            .as_ref()
            .map_or_else(|| vec![false; n], |p| p.is_pd.clone());
        let mut used = vec![false; n];
        for &c in &cells {
            for &i in mesh.element(c) {
                used[i as usize] = true;
            }
        }
        let kind: Vec<NodeKind> = (0..n)
            .map(|i| match (used[i], is_pd[i]) {
                (false, _) => NodeKind::Absent,
                (true, true) => NodeKind::Pd,
                (true, false) => NodeKind::Fem,
            })
            .collect();
        // An element wherever a cell has an FEM corner.
        let element_cells: Vec<usize> = cells
            .iter()
            .copied()
            .filter(|&c| {
                mesh.element(c)
                    .iter()
                    .any(|&i| kind[i as usize] == NodeKind::Fem)
            })
            .collect();
        let elements = MeshElements::build(
            &mesh,
            &positions,
            &element_cells,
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
        let factor = match setting {
            Setting::PlaneStress { thickness } | Setting::PlaneStrain { thickness } => thickness,
            Setting::Bar { area } => area,
            Setting::Solid => 1.0,
        };
        let mut volume = vec![0.0; n];
        for &c in &cells {
            let nodes = mesh.element(c);
            let x: Vec<[f64; D]> = nodes.iter().map(|&i| positions[i as usize]).collect();
            let v = crate::fem::unstructured::cell_volume(mesh.kinds[c], &x, factor);
            for &i in nodes {
                volume[i as usize] += v / nodes.len() as f64;
            }
        }
        let incidence = elements.incidence(n);
        let mut model = Self {
            mesh,
            positions,
            elements,
            used,
            setting,
            material,
            incidence,
            kind,
            volume,
            bonds: None,
            lps: None,
            complete: Vec::new(),
            c0: 0.0,
        };
        if let Some(pd) = pd {
            model.add_bonds(&pd, factor)?;
        }
        Ok(model)
    }

    /// The PD points' bonds and their moment correction.
    fn add_bonds(&mut self, pd: &MeshPd, thickness: f64) -> Result<(), InputError> {
        let c0 = crate::material::micromodulus(
            pd.kernel,
            self.setting,
            self.material.youngs_modulus,
            pd.horizon,
        );
        let present: Vec<bool> = self.kind.iter().map(|k| *k != NodeKind::Absent).collect();
        let is_pd: Vec<bool> = self.kind.iter().map(|k| *k == NodeKind::Pd).collect();
        let mut bonds = PointBonds::build(
            &self.positions,
            &self.volume,
            (&is_pd, &present),
            pd.horizon,
            pd.kernel,
            c0,
            pd.partial_volumes.then_some(thickness),
        );
        // A family is whole where no boundary face comes within δ: no boundary node
        // within δ plus half the longest boundary edge.
        let mut faces: std::collections::HashMap<Vec<u32>, u32> = std::collections::HashMap::new();
        for &c in &self.mesh.cells() {
            for mut f in
                crate::fem::unstructured::cell_faces(self.mesh.kinds[c], self.mesh.element(c))
            {
                f.sort_unstable();
                *faces.entry(f).or_insert(0) += 1;
            }
        }
        let mut boundary = vec![false; self.nodes()];
        let mut edge = 0.0f64;
        for (f, _) in faces.iter().filter(|(_, &k)| k == 1) {
            for (a, &i) in f.iter().enumerate() {
                boundary[i as usize] = true;
                for &j in &f[a + 1..] {
                    let l: f64 = (0..D)
                        .map(|d| {
                            (self.positions[i as usize][d] - self.positions[j as usize][d]).powi(2)
                        })
                        .sum::<f64>()
                        .sqrt();
                    edge = edge.max(l);
                }
            }
        }
        let bnodes: Vec<usize> = (0..self.nodes()).filter(|&i| boundary[i]).collect();
        let reach = pd.horizon + 0.5 * edge;
        let complete: Vec<usize> = (0..self.nodes())
            .filter(|&i| is_pd[i])
            .filter(|&i| {
                bnodes.iter().all(|&j| {
                    (0..D)
                        .map(|d| (self.positions[i][d] - self.positions[j][d]).powi(2))
                        .sum::<f64>()
                        > reach * reach
                })
            })
            .collect();
        // The LPS's two terms are corrected each with its own weights (one set each,
        // five moments a point in 2D, where one set for both would need seven and
        // converges ten times slower): the pair term's in the bonds' ω, the
        // dilatation's in the dilatation.
        let mut dilatation_omega = None;
        if D >= 2 && pd.moment_correction && !complete.is_empty() {
            let place = (&self.positions[..], thickness);
            let horizon_error = |e: String| {
                InputError::new(
                    "pd.horizon",
                    e,
                    "take a horizon of at least three mean node spacings of the PD region",
                )
            };
            if pd.lps.is_some() {
                // The dilatation's weights first, taken out of the bonds, which then start
                // the pair term's correction from ω = 1 as built.
                bonds
                    .correct_moments(MomentSet::LpsDilatation, &complete, &self.volume, place)
                    .map_err(horizon_error)?;
                let ones = vec![1.0; bonds.len()];
                let omega = std::mem::replace(&mut bonds.omega, ones);
                dilatation_omega = Some((omega, bonds.correction.take()));
            }
            let set = match pd.lps {
                Some(_) => MomentSet::LpsPair,
                None => MomentSet::BondBased,
            };
            bonds
                .correct_moments(set, &complete, &self.volume, place)
                .map_err(horizon_error)?;
        }
        if !pd.no_fail.is_empty() {
            bonds.keep_bonds_of(&pd.no_fail);
        }
        // Cut after the corrections, as the lattice does: crack faces are not surfaces
        // to correct; and before the LPS's weighted volumes, which count the bonds left.
        self.cut_cracks(&mut bonds, &pd.cracks, pd.horizon)?;
        if let Some(moduli) = pd.lps {
            let (omega, report) =
                dilatation_omega.unwrap_or_else(|| (vec![1.0; bonds.len()], None));
            let mut dil = PointDilatation::new(
                (&bonds, &omega),
                (&self.volume, &is_pd),
                (&self.elements, &self.incidence),
                moduli,
                thickness,
            );
            dil.correction = report;
            dil.set_pair(&mut bonds, &self.volume, moduli);
            self.lps = Some(dil);
        }
        self.bonds = Some(bonds);
        self.complete = complete;
        self.c0 = if pd.lps.is_some() { 0.0 } else { c0 };
        Ok(())
    }

    /// Breaks the bonds that cross the pre-cracks `cracks`. A crack that cuts a PD point's
    /// bond to an FEM node, or runs through a cell of FEM nodes only, is refused (FEM
    /// elements never fail), as is one that cuts no bond. `horizon` (m) sets the spacing
    /// of the points along a crack that are checked against the FEM cells.
    fn cut_cracks(
        &self,
        bonds: &mut PointBonds<D>,
        cracks: &[PreCrack],
        horizon: f64,
    ) -> Result<(), InputError> {
        let fem_cells: Vec<usize> = self
            .mesh
            .cells()
            .into_iter()
            .filter(|&c| {
                self.mesh
                    .element(c)
                    .iter()
                    .all(|&i| self.kind[i as usize] == NodeKind::Fem)
            })
            .collect();
        // Each cell's bounding box, so that a point along a crack is tested against the
        // few cells around it rather than all of them.
        let boxes: Vec<([f64; D], [f64; D])> = fem_cells
            .iter()
            .map(|&c| {
                let mut lo = [f64::INFINITY; D];
                let mut hi = [f64::NEG_INFINITY; D];
                for &i in self.mesh.element(c) {
                    for d in 0..D {
                        lo[d] = lo[d].min(self.positions[i as usize][d]);
                        hi[d] = hi[d].max(self.positions[i as usize][d]);
                    }
                }
                (lo, hi)
            })
            .collect();
        for (n, crack) in cracks.iter().enumerate() {
            let key = format!("crack[{n}]");
            let through_fem = |at: String| {
                InputError::new(
                    &key,
                    format!("the pre-crack passes through the FEM region ({at}); FEM elements never fail"),
                    "shorten the crack, or make that part of the mesh PD ([pd] regions)",
                )
            };
            for p in crack.sample_points(horizon / 12.0) {
                let p: [f64; D] = std::array::from_fn(|d| p[d]);
                let inside = |&(k, &c): &(usize, &usize)| {
                    let (lo, hi) = &boxes[k];
                    (0..D).all(|d| p[d] >= lo[d] - 1e-12 && p[d] <= hi[d] + 1e-12)
                        && self.cell_holds(c, &p)
                };
                if let Some((_, &c)) = fem_cells.iter().enumerate().find(inside) {
                    return Err(through_fem(format!(
                        "element {} at {p:?} m",
                        self.mesh.element_tags[c]
                    )));
                }
            }
            let mut cut = 0usize;
            for i in (0..self.nodes()).filter(|&i| self.kind[i] == NodeKind::Pd) {
                for b in bonds.start[i]..bonds.start[i + 1] {
                    let j = bonds.neighbour[b] as usize;
                    if !crack.cuts(&self.positions[i], &self.positions[j]) {
                        continue;
                    }
                    if self.kind[j] == NodeKind::Fem {
                        return Err(through_fem(format!(
                            "it cuts the bond from node {} to FEM node {} at {:?} m",
                            self.mesh.node_tags[i], self.mesh.node_tags[j], self.positions[j]
                        )));
                    }
                    bonds.intact[b] = false;
                    cut += 1;
                }
            }
            if cut == 0 {
                return Err(InputError::new(
                    &key,
                    "the pre-crack cuts no bond: it lies outside the PD region or between no two nodes",
                    "check its coordinates against the mesh (m)",
                ));
            }
        }
        Ok(())
    }

    /// Whether mesh cell `c` holds the point `p` (m): simplices by their barycentric
    /// coordinates, a quadrilateral as two triangles, a hexahedron as six tetrahedra.
    fn cell_holds(&self, c: usize, p: &[f64; D]) -> bool {
        let nodes = self.mesh.element(c);
        let x = |k: usize| self.positions[nodes[k] as usize];
        let simplices: &[&[usize]] = match self.mesh.kinds[c] {
            ElementType::Tri3 => &[&[0, 1, 2]],
            ElementType::Quad4 => &[&[0, 1, 2], &[0, 2, 3]],
            ElementType::Tet4 => &[&[0, 1, 2, 3]],
            ElementType::Hex8 => &[
                &[0, 1, 2, 6],
                &[0, 2, 3, 6],
                &[0, 3, 7, 6],
                &[0, 7, 4, 6],
                &[0, 4, 5, 6],
                &[0, 5, 1, 6],
            ],
            _ => &[],
        };
        simplices.iter().any(|s| {
            let v: Vec<[f64; D]> = s.iter().map(|&k| x(k)).collect();
            simplex_holds(&v, p)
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
        use rayon::prelude::*;
        let mut f = self.elements.forces(u, &self.incidence);
        if let Some(b) = &self.bonds {
            let kind = &self.kind;
            // Each point sums its own bonds (a relaxation calls this every iteration).
            f.par_iter_mut()
                .enumerate()
                .filter(|(i, _)| kind[*i] == NodeKind::Pd)
                .for_each(|(i, f)| {
                    let mut fi = [0.0; D];
                    for k in b.start[i]..b.start[i + 1] {
                        let j = b.neighbour[k] as usize;
                        let kb = b.stiffness(k);
                        for p in 0..D {
                            fi[p] += (0..D).map(|q| kb[p][q] * (u[q][j] - u[q][i])).sum::<f64>();
                        }
                    }
                    *f = fi;
                });
            if let Some(lps) = &self.lps {
                let (q, _) = lps.dilatations(b, u, true, None);
                f.par_iter_mut()
                    .enumerate()
                    .filter(|(i, _)| kind[*i] == NodeKind::Pd)
                    .for_each(|(i, f)| {
                        let fd = lps.force(b, i, u, &q, true);
                        for d in 0..D {
                            f[d] += fd[d];
                        }
                    });
            }
        }
        f
    }

    /// The forces (N) per node of an explicit run: the FEM elements' linear forces at
    /// FEM nodes, the PD points' bond forces with the bonds' nonlinear stretch
    /// ([`PointBonds::force`]); bonds stretched to `s0` or past give none and are
    /// broken after the sweep, in point order (the same bits on any thread count).
    /// Returns the forces and the bonds broken.
    pub fn explicit_forces(
        &mut self,
        u: &[Vec<f64>; D],
        s0: f64,
        scratch: &mut crate::fem::unstructured::ElementScratch,
    ) -> (Vec<[f64; D]>, u64) {
        use rayon::prelude::*;
        let mut f = self.elements.forces_with(u, &self.incidence, scratch);
        let Some(b) = &mut self.bonds else {
            return (f, 0);
        };
        let kind = &self.kind;
        let mut broken = 0;
        // The LPS's dilatations first: they leave out, and this breaks, the bonds past
        // s0, so that the bond sweep below finds nothing more to break.
        let q = match &self.lps {
            Some(lps) => {
                let (q, past) = lps.dilatations(b, u, false, Some(s0));
                broken += break_listed(b, past);
                Some(q)
            }
            None => None,
        };
        let bonds = &*b;
        let lps = self.lps.as_ref();
        let past: Vec<(usize, Vec<usize>)> = f
            .par_iter_mut()
            .enumerate()
            .filter(|(i, _)| kind[*i] == NodeKind::Pd)
            .filter_map(|(i, fi)| {
                let mut past = Vec::new();
                *fi = bonds.force(i, u, s0, &mut past);
                if let (Some(lps), Some(q)) = (lps, &q) {
                    let fd = lps.force(bonds, i, u, q, false);
                    for d in 0..D {
                        fi[d] += fd[d];
                    }
                }
                (!past.is_empty()).then_some((i, past))
            })
            .collect();
        broken += break_listed(b, past);
        (f, broken)
    }

    /// Lumped masses (kg) per node: the density times the vertex-lumped volume, which
    /// for an FEM node is its elements' lumped mass (every cell at an FEM node is an
    /// element) and for a PD point its share of the cells around it.
    pub fn masses(&self) -> Vec<f64> {
        self.volume
            .iter()
            .map(|v| self.material.density * v)
            .collect()
    }

    /// The stable time step of velocity Verlet, as the lattice's: PD points by Silling
    /// and Askari's `√(2m / Σ ω coef/|ξ|)` (with the LPS, plus a Gershgorin bound of the
    /// dilatation term's row), FEM nodes by `2/ω_max` with ω_max² bounded by the row sums
    /// of |K| over the lumped mass (Gershgorin).
    pub fn stable_time_step(&self) -> crate::coupling::TimeStepReport {
        let m = self.masses();
        let (start, entries) = &self.incidence;
        let el = &self.elements;
        let mut pd = f64::INFINITY;
        let mut fem = f64::INFINITY;
        for i in 0..self.nodes() {
            match (self.kind[i], &self.bonds) {
                (NodeKind::Pd, Some(b)) => {
                    let s =
                        b.stiffness_sum(i) + self.lps.as_ref().map_or(0.0, |l| l.row_bound(b, i));
                    if s > 0.0 {
                        pd = pd.min((2.0 * m[i] / s).sqrt());
                    }
                }
                (NodeKind::Fem, _) => {
                    let mut row = [0.0f64; D];
                    for &(e, a) in &entries[start[i]..start[i + 1]] {
                        let k = el.element_stiffness(e as usize);
                        let nn = el.element(e as usize).len() * D;
                        for (p, r) in row.iter_mut().enumerate() {
                            *r += k[(a as usize * D + p) * nn..][..nn]
                                .iter()
                                .map(|v| v.abs())
                                .sum::<f64>();
                        }
                    }
                    let r = row.into_iter().fold(0.0, f64::max);
                    if r > 0.0 {
                        fem = fem.min(2.0 / (r / m[i]).sqrt());
                    }
                }
                _ => {}
            }
        }
        crate::coupling::TimeStepReport { pd, fem }
    }

    /// Node blocks of the assembled matrix: per used node, itself and the distinct nodes
    /// its row couples to (its bonds' ends for a PD point, with the LPS also theirs and
    /// the corners of their elements; its elements' corners for an FEM node). The matrix
    /// has about D² times as many non-zeros.
    pub fn coupled_blocks(&self) -> u64 {
        let (start, entries) = &self.incidence;
        let mut seen = vec![usize::MAX; self.nodes()];
        let mut total = 0u64;
        for i in (0..self.nodes()).filter(|&i| self.used[i]) {
            if let (Some(b), NodeKind::Pd) = (&self.bonds, self.kind[i]) {
                if self.lps.is_none() {
                    total += 1 + (b.start[i + 1] - b.start[i]) as u64;
                    continue;
                }
                let mut mark = |j: usize, total: &mut u64| {
                    if seen[j] != i {
                        seen[j] = i;
                        *total += 1;
                    }
                };
                mark(i, &mut total);
                for &j in &b.neighbour[b.start[i]..b.start[i + 1]] {
                    let j = j as usize;
                    mark(j, &mut total);
                    if self.kind[j] == NodeKind::Pd {
                        for &k in &b.neighbour[b.start[j]..b.start[j + 1]] {
                            mark(k as usize, &mut total);
                        }
                    } else {
                        for &(e, _) in &entries[start[j]..start[j + 1]] {
                            for &k in self.elements.element(e as usize) {
                                mark(k as usize, &mut total);
                            }
                        }
                    }
                }
                continue;
            }
            for &(e, _) in &entries[start[i]..start[i + 1]] {
                for &j in self.elements.element(e as usize) {
                    if seen[j as usize] != i {
                        seen[j as usize] = i;
                        total += 1;
                    }
                }
            }
        }
        total
    }

    /// PD points.
    pub fn pd_points(&self) -> usize {
        self.kind.iter().filter(|k| **k == NodeKind::Pd).count()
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
                } else {
                    // A PD point inside the PD region has no element: no element stress.
                    s.fill(f64::NAN);
                }
                s
            })
            .collect()
    }
}

/// Whether the simplex with vertices `v` (D + 1 of them) holds `p`, to a relative
/// round-off margin: its barycentric coordinates, by Cramer's rule.
fn simplex_holds<const D: usize>(v: &[[f64; D]], p: &[f64; D]) -> bool {
    let det = |m: &[[f64; D]]| -> f64 {
        match D {
            2 => m[0][0] * m[1][1] - m[0][1] * m[1][0],
            _ => {
                m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
                    - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
                    + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
            }
        }
    };
    let rows = |q: &[f64; D], skip: usize| -> Vec<[f64; D]> {
        (1..=D)
            .map(|k| {
                let a = if k == skip { q } else { &v[k] };
                std::array::from_fn(|d| a[d] - v[0][d])
            })
            .collect()
    };
    let full = det(&rows(&v[D], usize::MAX));
    if full == 0.0 {
        return false;
    }
    let mut rest = 1.0;
    for k in 1..=D {
        let l = det(&rows(p, k)) / full;
        if l < -1e-12 {
            return false;
        }
        rest -= l;
    }
    rest >= -1e-12
}

/// Breaks the bonds listed per point, in point order; returns how many (point,
/// neighbour) bonds that broke.
fn break_listed<const D: usize>(b: &mut PointBonds<D>, past: Vec<(usize, Vec<usize>)>) -> u64 {
    if past.is_empty() {
        return 0;
    }
    let before = b.count_intact();
    for (i, list) in past {
        for k in list {
            b.break_bond(i, k);
        }
    }
    before - b.count_intact()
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
