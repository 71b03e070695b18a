//! The FEM elements of a model and the element sweep: each FEM node gathers its
//! elements' forces through one assembled stencil.

use super::LatticeElement;
use crate::lattice::{row_slices, runs_of, ElementCells, Grid};
use crate::material::Setting;
use crate::numeric::simd::{isa_forms, Isa};
use rayon::prelude::*;

/// The FEM part of a model: which lattice cells are elements, and the runs of FEM
/// nodes that the element sweep visits.
///
/// An element exists on every cell whose 2^D corners are all present nodes and at
/// least one of them is an FEM node (docs/model.md §3); it contributes force to its FEM
/// nodes only.
#[derive(Clone, Debug)]
pub struct FemSystem<const D: usize> {
    /// The element every cell shares.
    pub element: LatticeElement<D>,
    /// Per slot: an element exists whose lowest corner is this slot.
    pub has_element: Vec<bool>,
    /// Slot offset of each local corner from the element's lowest corner.
    pub corner_delta: Vec<isize>,
    /// Per lattice row: half-open slot ranges of consecutive FEM nodes.
    pub runs: Vec<Vec<(usize, usize)>>,
    /// Slots per row.
    pub row_len: usize,
    /// Number of elements.
    pub count: usize,
    /// The assembled stiffness of a node whose 2^D elements all exist: `(δ, K_δ)` for
    /// each neighbour offset in the 3^D block around it (N/m), so that its force is
    /// `−Σ_δ K_δ u_{i+δ}`. One stencil for the whole lattice, like the bonds'.
    pub stencil: Vec<(isize, [[f64; D]; D])>,
    /// Per lattice row: runs of FEM nodes with all their elements, swept with
    /// [`Self::stencil`] in vectorised passes.
    pub full_runs: Vec<Vec<(usize, usize)>>,
    /// Per lattice row: the other FEM nodes (an element missing: a hole, the body's
    /// edge), each with the index of its stencil in [`Self::partial_stencils`].
    pub partial: Vec<Vec<(usize, usize)>>,
    /// The assembled stencils of the element layouts that partial nodes have, one per
    /// layout that occurs (at most 2^(2^D) − 1).
    pub partial_stencils: Vec<Vec<(isize, [[f64; D]; D])>>,
    /// In a distributed run, the rows whose forces this process computes (ascending
    /// disjoint ranges of row indices: one in a slab split, one a plane in a pencil
    /// split); `None`: every row.
    pub row_window: Option<Vec<std::ops::Range<usize>>>,
}

impl<const D: usize> FemSystem<D> {
    /// The cells that hold an element, as a sweep over nodes reads them.
    pub fn cells(&self) -> ElementCells<'_> {
        ElementCells {
            has_element: &self.has_element,
            corner_delta: &self.corner_delta,
        }
    }

    /// Elements and FEM-node runs for the node kinds given by `present` and `is_fem`.
    pub fn new(
        grid: &Grid<D>,
        setting: Setting,
        e: f64,
        nu: f64,
        present: &[bool],
        is_fem: &[bool],
    ) -> Self {
        let element = LatticeElement::<D>::new(setting, e, nu, grid.spacing);
        let corner_delta: Vec<isize> = element.corners.iter().map(|c| grid.delta(*c)).collect();
        let slots = grid.slots();
        let mut has_element = vec![false; slots];
        let mut count = 0;
        for (base, has) in has_element.iter_mut().enumerate() {
            if !present[base] {
                continue;
            }
            let nodes = corner_delta.iter().map(|&d| base as isize + d);
            let mut all = true;
            let mut any_fem = false;
            for j in nodes {
                if j < 0 || j as usize >= slots || !present[j as usize] {
                    all = false;
                    break;
                }
                any_fem |= is_fem[j as usize];
            }
            if all && any_fem {
                *has = true;
                count += 1;
            }
        }
        let row_len = grid.row_len();
        let runs = runs_of(is_fem, row_len);
        // The stencil of a node whose elements are those of `mask` (bit a: the element
        // whose corner a the node is): element `base = i − δ_a` adds its block (a, b)
        // at offset δ_b − δ_a.
        let nd = element.dofs();
        let assemble = |mask: usize| {
            let mut st: Vec<(isize, [[f64; D]; D])> = Vec::new();
            for (a, &da) in corner_delta.iter().enumerate() {
                if (mask >> a) & 1 == 0 {
                    continue;
                }
                for (b, &db) in corner_delta.iter().enumerate() {
                    let off = db - da;
                    let pos = match st.iter().position(|e| e.0 == off) {
                        Some(p) => p,
                        None => {
                            st.push((off, [[0.0; D]; D]));
                            st.len() - 1
                        }
                    };
                    for p in 0..D {
                        for q in 0..D {
                            st[pos].1[p][q] += element.stiffness[(a * D + p) * nd + b * D + q];
                        }
                    }
                }
            }
            st.sort_by_key(|e| e.0);
            st
        };
        let all = (1usize << corner_delta.len()) - 1;
        let stencil = assemble(all);
        let mask_of = |i: usize| {
            corner_delta
                .iter()
                .enumerate()
                .filter(|(_, &da)| {
                    let base = i as isize - da;
                    base >= 0 && has_element[base as usize]
                })
                .fold(0usize, |m, (a, _)| m | (1 << a))
        };
        let mut layouts: Vec<usize> = Vec::new();
        let mut full_runs = Vec::with_capacity(runs.len());
        let mut partial = Vec::with_capacity(runs.len());
        for row in &runs {
            let (mut fr, mut pr) = (Vec::new(), Vec::new());
            for &(a, b) in row {
                let mut i = a;
                while i < b {
                    if mask_of(i) == all {
                        let start = i;
                        while i < b && mask_of(i) == all {
                            i += 1;
                        }
                        fr.push((start, i));
                    } else {
                        let m = mask_of(i);
                        let k = layouts.iter().position(|&x| x == m).unwrap_or_else(|| {
                            layouts.push(m);
                            layouts.len() - 1
                        });
                        pr.push((i, k));
                        i += 1;
                    }
                }
            }
            full_runs.push(fr);
            partial.push(pr);
        }
        let partial_stencils = layouts.iter().map(|&m| assemble(m)).collect();
        Self {
            element,
            has_element,
            corner_delta,
            runs,
            row_len,
            count,
            stencil,
            full_runs,
            partial,
            partial_stencils,
            row_window: None,
        }
    }

    /// Adds the element forces `−K u` (N) at every FEM node to `f`.
    pub fn add_forces(&self, u: &[Vec<f64>; D], f: &mut [Vec<f64>; D]) {
        if self.count == 0 {
            return;
        }
        let mut fp: Vec<&mut [f64]> = f.iter_mut().map(|v| v.as_mut_slice()).collect();
        let f_rows = row_slices(&mut fp, self.row_len);
        let in_window = |r: usize| match &self.row_window {
            None => true,
            Some(w) => {
                let k = w.partition_point(|x| x.end <= r);
                k < w.len() && w[k].contains(&r)
            }
        };
        f_rows
            .into_par_iter()
            .enumerate()
            .filter(|(r, _)| in_window(*r) && !self.runs[*r].is_empty())
            .for_each(|(r, mut fr)| {
                let base_row = r * self.row_len;
                // Nodes with every element: the assembled stencil, one vectorised pass
                // per (offset, component pair) over the run.
                stencil_runs(&self.stencil, &self.full_runs[r], base_row, u, &mut fr);
                for &(i, k) in &self.partial[r] {
                    for (off, blk) in &self.partial_stencils[k] {
                        let j = (i as isize + off) as usize;
                        for (p, fp) in fr.iter_mut().enumerate().take(D) {
                            let mut acc = 0.0;
                            for q in 0..D {
                                acc += blk[p][q] * u[q][j];
                            }
                            fp[i - base_row] -= acc;
                        }
                    }
                }
            });
    }

    /// Element force `−Σ_e (K_e u_e)_i` (N) on FEM node `i`.
    #[inline]
    pub fn node_force(&self, i: usize, u: &[Vec<f64>; D]) -> [f64; D] {
        self.pulls(i, |_| true, |e, j| u[e][j])
    }

    /// The part of FEM node `i`'s element force (N) that comes from the corners `j`
    /// with `from(j)`: `−Σ_e Σ_{b: from(j_b)} K_ab (u_b − u_a)`. An element's force on a
    /// corner is `−Σ_b K_ab u_b = −Σ_b K_ab (u_b − u_a)` (a rigid translation makes no
    /// force), so this splits it into the pulls of the other corners one by one.
    pub fn force_from(
        &self,
        i: usize,
        u: &[Vec<f64>; D],
        from: impl Fn(usize) -> bool,
    ) -> [f64; D] {
        self.pulls(i, |j| j != i && from(j), |e, j| u[e][j] - u[e][i])
    }

    /// `−Σ_e Σ_b K_ab v(b)` over the elements of node `i` (its corner `a` in each) and
    /// the corners `j_b` with `take(j_b)`, where `v(e, j)` is component `e` at slot `j`.
    #[inline]
    fn pulls(
        &self,
        i: usize,
        take: impl Fn(usize) -> bool,
        v: impl Fn(usize, usize) -> f64,
    ) -> [f64; D] {
        let k = &self.element.stiffness;
        let n = self.element.dofs();
        let mut out = [0.0; D];
        for (a, &da) in self.corner_delta.iter().enumerate() {
            let base = i as isize - da;
            if base < 0 || !self.has_element[base as usize] {
                continue;
            }
            for (b, &db) in self.corner_delta.iter().enumerate() {
                let j = (base + db) as usize;
                if !take(j) {
                    continue;
                }
                for (d, o) in out.iter_mut().enumerate() {
                    let row = &k[(a * D + d) * n + b * D..(a * D + d) * n + b * D + D];
                    let mut acc = 0.0;
                    for (e, kv) in row.iter().enumerate() {
                        acc += kv * v(e, j);
                    }
                    *o -= acc;
                }
            }
        }
        out
    }

    /// Per FEM node and axis: Σ_j |K_ij| (N/m), the row sums of the element stiffness.
    pub fn row_abs_sum(&self, i: usize) -> [f64; D] {
        let k = &self.element.stiffness;
        let n = self.element.dofs();
        let mut out = [0.0; D];
        for (a, &da) in self.corner_delta.iter().enumerate() {
            let base = i as isize - da;
            if base < 0 || !self.has_element[base as usize] {
                continue;
            }
            for (d, o) in out.iter_mut().enumerate() {
                *o += k[(a * D + d) * n..(a * D + d + 1) * n]
                    .iter()
                    .map(|v| v.abs())
                    .sum::<f64>();
            }
        }
        out
    }

    /// Consistent nodal forces (N) of a uniform traction `t` (Pa) on every boundary face
    /// of the element mesh whose corners all lie in `set`: each face shares
    /// `t · area` equally among its 2^(D−1) corners, which is exact for a uniform
    /// traction on linear elements. `face_area` is the face's area (m²): Δh in 2D,
    /// Δ² in 3D, A in 1D.
    pub fn traction_forces(
        &self,
        grid: &Grid<D>,
        in_set: &[bool],
        t: [f64; D],
        face_area: f64,
    ) -> Vec<(usize, [f64; D])> {
        self.traction_forces_by(grid, in_set, t, face_area, |b| self.has_element[b])
    }

    /// [`Self::traction_forces`] of the mesh whose elements are those `base` for which
    /// `has_element(base)`: a rank's part holds only its own elements, and takes the
    /// whole mesh's from the node kinds ([`element_at`]) so that its loads are the
    /// whole model's, entry for entry.
    pub fn traction_forces_by(
        &self,
        grid: &Grid<D>,
        in_set: &[bool],
        t: [f64; D],
        face_area: f64,
        has_element: impl Fn(usize) -> bool,
    ) -> Vec<(usize, [f64; D])> {
        let mut out: std::collections::BTreeMap<usize, [f64; D]> = Default::default();
        let nn = self.corner_delta.len();
        let share = 1.0 / (nn / 2) as f64;
        let slots = self.has_element.len();
        for base in (0..slots).filter(|&b| has_element(b)) {
            for axis in 0..D {
                for side in 0..2 {
                    let neighbour = base as isize
                        + if side == 0 {
                            -(grid.strides[axis] as isize)
                        } else {
                            grid.strides[axis] as isize
                        };
                    if neighbour >= 0
                        && (neighbour as usize) < slots
                        && has_element(neighbour as usize)
                    {
                        continue;
                    }
                    let face: Vec<usize> = (0..nn)
                        .filter(|a| (a >> axis) & 1 == side)
                        .map(|a| (base as isize + self.corner_delta[a]) as usize)
                        .collect();
                    if face.iter().all(|&j| in_set[j]) {
                        for j in face {
                            let e = out.entry(j).or_insert([0.0; D]);
                            for d in 0..D {
                                e[d] += t[d] * face_area * share;
                            }
                        }
                    }
                }
            }
        }
        out.into_iter().collect()
    }

    /// Strain at the centre of the element whose lowest corner is `base` (Voigt order).
    pub fn element_strain(&self, base: usize, u: &[Vec<f64>; D]) -> Vec<f64> {
        let n = self.element.dofs();
        let nv = self.element.b_centre.len() / n;
        (0..nv)
            .map(|s| {
                let mut v = 0.0;
                for (b, &db) in self.corner_delta.iter().enumerate() {
                    let j = (base as isize + db) as usize;
                    for d in 0..D {
                        v += self.element.b_centre[s * n + b * D + d] * u[d][j];
                    }
                }
                v
            })
            .collect()
    }
}

isa_forms! {
    /// `f −= Σ_δ K_δ u_{·+δ}` over `runs` (slots; `f` holds the row from `base`), one
    /// pass per (offset, component pair). Compiled for AVX2 where the CPU has it (the
    /// baseline's two lanes made it cost as much per node as the bond sweep); no FMA
    /// contraction either way, so both give the same bits.
    fn stencil_runs<const D: usize>(
        stencil: &[(isize, [[f64; D]; D])],
        runs: &[(usize, usize)],
        base: usize,
        u: &[Vec<f64>; D],
        f: &mut [&mut [f64]],
    );
    isa: Isa::detected();
    {
        // Eight nodes at a time, the whole stencil summed in registers before one store:
        // a pass per stencil term through memory cost as much as the bond sweep.
        const W: usize = 8;
        for &(a, b) in runs {
            let mut i = a;
            while i < b {
                let w = W.min(b - i);
                for (p, fp) in f.iter_mut().enumerate().take(D) {
                    let mut acc = [0.0f64; W];
                    for (off, blk) in stencil {
                        let j = (i as isize + off) as usize;
                        for (q, uq) in u.iter().enumerate() {
                            let k = blk[p][q];
                            if w == W {
                                let src: &[f64; W] = uq[j..j + W].try_into().expect("eight");
                                for l in 0..W {
                                    acc[l] += k * src[l];
                                }
                            } else {
                                for l in 0..w {
                                    acc[l] += k * uq[j + l];
                                }
                            }
                        }
                    }
                    let out = &mut fp[i - base..i - base + w];
                    for (o, x) in out.iter_mut().zip(&acc) {
                        *o -= x;
                    }
                }
                i += w;
            }
        }
    }
}

/// Whether an element has its lowest corner at slot `base` of a lattice with node kinds
/// `kind` and corner offsets `corner_delta` (slots): every corner present, one at least
/// an FEM node, as [`FemSystem::new`] decides from the whole lattice.
pub fn element_at(kind: &[crate::lattice::NodeKind], corner_delta: &[isize], base: usize) -> bool {
    use crate::lattice::NodeKind;
    let mut any_fem = false;
    for &d in corner_delta {
        let j = base as isize + d;
        if j < 0 || j as usize >= kind.len() || kind[j as usize] == NodeKind::Absent {
            return false;
        }
        any_fem |= kind[j as usize] == NodeKind::Fem;
    }
    any_fem
}
