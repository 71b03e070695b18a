//! Graded FEM on the lattice (docs/model.md §9): away from the PD zone, elements of
//! 2Δ, 4Δ, 8Δ… whose corners are lattice nodes, so that a structure's unknowns are set
//! by its PD zone and its grips, not by its size.
//!
//! The elements are the leaves of a quadtree (octree in 3D) over the lattice's node
//! indices: a leaf of level L spans 2^L cells and starts at a multiple of 2^L. A leaf
//! is kept coarse only where every node it covers lies in the body, its Chebyshev
//! distance from the PD points (and the nodes about to switch) is at least
//! `band + 2·2^L` cells, and its distance from the nodes kept fine for other reasons
//! (node sets, refined zones) at least `2·2^L`; that rule keeps neighbouring leaves
//! within a factor 2 of each other. The lattice nodes a coarse leaf covers, other than
//! its corners, are not unknowns: their displacement is the leaf's bilinear field.
//! Where a finer leaf has a corner on a coarser leaf's edge or face (a hanging node),
//! that corner is the coarser leaf's interpolation of its own corners, applied inside
//! the element: the mesh is conforming, so the patch test stays exact.
//!
//! The fine leaves whose corners are all unknowns go through the lattice sweep of
//! [`super::FemSystem`]; this module holds the rest (coarse leaves and fine leaves with
//! a hanging corner), swept serially in a fixed order, so the forces do not depend on
//! the thread count.

use super::LatticeElement;
use crate::lattice::Grid;
use crate::material::Setting;
use rayon::prelude::*;
use std::sync::Mutex;

/// Most dofs of an element: 2³ corners × 3 axes.
const MAX_DOFS: usize = 24;

/// Elements per parallel task of the force sweep.
const ELEMENTS_PER_TASK: usize = 512;

/// A corner of a graded element: the lattice nodes (slots) its displacement is
/// interpolated from, with their weights (one node of weight 1 for an ordinary corner).
pub type Corner = Vec<(usize, f64)>;

/// One element of the graded mesh.
#[derive(Clone, Debug, PartialEq)]
pub struct GradedElement {
    /// Level L: the element spans 2^L lattice cells along each axis.
    pub level: u8,
    /// Lowest-corner slot.
    pub base: usize,
    /// Its 2^D corners, in [`LatticeElement`] order.
    pub corners: Vec<Corner>,
}

/// The graded part of a model's FEM.
#[derive(Clone, Debug)]
pub struct GradedMesh<const D: usize> {
    /// Coarsest level allowed.
    pub max_level: u8,
    /// Cells around the must-be-fine nodes that stay fine.
    pub band: usize,
    /// Per slot: a lattice node of the body (present or covered by a coarse leaf).
    pub in_body: Vec<bool>,
    /// Per slot: covered by a coarse leaf without being one of its unknowns.
    pub covered: Vec<bool>,
    /// Lattice spacing Δ (m).
    spacing: f64,
    /// Per slot: the coarsest level of the leaves the node is a corner of (VTU).
    pub level: Vec<u8>,
    /// The elements not in the lattice sweep.
    elements: Vec<GradedElement>,
    /// The same elements' corner terms in one array, for the sweeps.
    flat: FlatCorners,
    /// Per-element corner forces of the last sweep, reused between calls.
    scratch: Scratch,
    /// Per level: the element stiffness (N/m), as [`LatticeElement::stiffness`].
    stiffness: Vec<LatticeElement<D>>,
    /// Per slot: Σ_j |K_ij| bound of the graded elements' rows (N/m).
    pub row_sum: Vec<[f64; D]>,
    /// Leaves per level (for the summary).
    pub leaves_per_level: Vec<usize>,
    /// Per slot: must stay fine whatever the PD zone (node sets, refined zones).
    pub keep: Vec<bool>,
    /// The must-be-fine slots this mesh was built from (checkpoints rebuild it).
    pub built_from: Vec<usize>,
    /// Per slot: level + 1 of the coarse leaf whose lowest corner it is (0: none).
    leaf_at: Vec<u8>,
    /// Per slot: the node's lumped mass in lattice-node masses ρV (1 for a node no
    /// coarse leaf leans on, more for a coarse leaf's corner, 0 where covered).
    mass: Vec<f64>,
    /// Per slot: 1 / [`Self::mass`] (0 where that is 0).
    inv_mass: Vec<f64>,
    /// The slots of the body's nodes that are unknowns (not covered), ascending;
    /// shared, so that a force evaluation can hold it while it borrows the model.
    unknowns: std::sync::Arc<[usize]>,
}

impl<const D: usize> GradedMesh<D> {
    /// The mesh over `in_body` that keeps `band` cells (plus twice each leaf's size)
    /// of fine cells around every `fine` node, and twice each leaf's size around every
    /// `keep` node.
    #[allow(clippy::too_many_arguments)]
    pub fn build(
        grid: &Grid<D>,
        setting: Setting,
        e: f64,
        nu: f64,
        in_body: Vec<bool>,
        fine: &[bool],
        keep: Vec<bool>,
        max_level: u8,
        band: usize,
    ) -> Self {
        let slots = grid.slots();
        // Built with half a band more than the rule checks: the PD zone can then grow
        // that far before the next rebuild.
        let dist = combined_distance(grid, fine, &keep, band + band / 2);
        let stiffness: Vec<LatticeElement<D>> = (0..=max_level)
            .map(|l| LatticeElement::<D>::new(setting, e, nu, grid.spacing * (1u64 << l) as f64))
            .collect();
        let mut leaves: Vec<([usize; D], u8)> = Vec::new();
        let top = 1usize << max_level;
        let blocks: [usize; D] = std::array::from_fn(|d| grid.cells[d].div_ceil(top).max(1));
        let nblocks: usize = blocks.iter().product();
        for n in 0..nblocks {
            let mut rest = n;
            let b: [usize; D] = std::array::from_fn(|d| {
                let v = rest % blocks[d];
                rest /= blocks[d];
                v * top
            });
            split(
                grid,
                &in_body,
                &dist,
                band + band / 2,
                b,
                max_level,
                &mut leaves,
            );
        }
        leaves.sort_by_key(|(b, l)| (std::cmp::Reverse(*l), grid.slot_of_cell(*b)));
        let mut covered = vec![false; slots];
        let mut interpolation: Vec<Corner> = vec![Vec::new(); slots];
        let mut level = vec![0u8; slots];
        let mut leaves_per_level = vec![0usize; max_level as usize + 1];
        let corners0 = &stiffness[0].corners;
        // Coarsest first: a node on the edge of two leaves takes the larger one's
        // interpolation, whose corners are the fewest steps from real nodes.
        for &(b, l) in &leaves {
            leaves_per_level[l as usize] += 1;
            let s = 1usize << l;
            for c in corners0 {
                let slot = grid.slot_of_cell(std::array::from_fn(|d| b[d] + c[d] as usize * s));
                level[slot] = level[slot].max(l);
            }
            if l == 0 {
                continue;
            }
            let corner_slots: Vec<usize> = corners0
                .iter()
                .map(|c| grid.slot_of_cell(std::array::from_fn(|d| b[d] + c[d] as usize * s)))
                .collect();
            for_box(s + 1, |o: [usize; D]| {
                if (0..D).all(|d| o[d] == 0 || o[d] == s) {
                    return;
                }
                let slot = grid.slot_of_cell(std::array::from_fn(|d| b[d] + o[d]));
                if covered[slot] {
                    return;
                }
                covered[slot] = true;
                let t: [f64; D] = std::array::from_fn(|d| o[d] as f64 / s as f64);
                interpolation[slot] = corners0
                    .iter()
                    .zip(&corner_slots)
                    .filter_map(|(c, &cs)| {
                        let w: f64 = (0..D)
                            .map(|d| if c[d] == 1 { t[d] } else { 1.0 - t[d] })
                            .product();
                        (w > 0.0).then_some((cs, w))
                    })
                    .collect();
            });
        }
        // Expand chained interpolations (a coarse corner on a coarser leaf's edge).
        let expand = |slot: usize| -> Corner {
            let mut out: Corner = Vec::new();
            let mut stack = vec![(slot, 1.0)];
            while let Some((s, w)) = stack.pop() {
                if covered[s] {
                    stack.extend(interpolation[s].iter().map(|&(m, v)| (m, v * w)));
                } else if let Some(e) = out.iter_mut().find(|e| e.0 == s) {
                    e.1 += w;
                } else {
                    out.push((s, w));
                }
            }
            out.sort_by_key(|e| e.0);
            out
        };
        // Lumped masses: each lattice node of the body keeps its own cell's mass where
        // it is an unknown and hands it to the unknowns it is interpolated from where
        // it is covered, by the same weights (the row sums of PᵀMP, M the lattice's
        // lumped mass and P the interpolation). The weights of a node sum to 1 and
        // reproduce linear fields, so the body's mass and its first moments are kept.
        let mut mass: Vec<f64> = (0..slots)
            .map(|i| if in_body[i] && !covered[i] { 1.0 } else { 0.0 })
            .collect();
        for c in (0..slots).filter(|&c| covered[c] && in_body[c]) {
            for (m, w) in expand(c) {
                mass[m] += w;
            }
        }
        let inv_mass = mass
            .iter()
            .map(|&m| if m > 0.0 { 1.0 / m } else { 0.0 })
            .collect();
        let unknowns: std::sync::Arc<[usize]> = (0..slots).filter(|&i| mass[i] > 0.0).collect();
        let mut elements = Vec::new();
        for &(b, l) in &leaves {
            let s = 1usize << l;
            let slots_c: Vec<usize> = corners0
                .iter()
                .map(|c| grid.slot_of_cell(std::array::from_fn(|d| b[d] + c[d] as usize * s)))
                .collect();
            if l == 0 && slots_c.iter().all(|&c| !covered[c]) {
                continue;
            }
            elements.push(GradedElement {
                level: l,
                base: grid.slot_of_cell(b),
                corners: slots_c.iter().map(|&c| expand(c)).collect(),
            });
        }
        elements.sort_by_key(|e| (e.base, e.level));
        let mut leaf_at = vec![0u8; slots];
        for e in elements.iter().filter(|e| e.level > 0) {
            leaf_at[e.base] = e.level + 1;
        }
        let mut mesh = Self {
            leaf_at,
            max_level,
            band,
            in_body,
            covered,
            spacing: grid.spacing,
            level,
            flat: FlatCorners::new(&elements),
            elements,
            scratch: Scratch::default(),
            stiffness,
            row_sum: vec![[0.0; D]; slots],
            leaves_per_level,
            keep,
            built_from: (0..fine.len()).filter(|&i| fine[i]).collect(),
            mass,
            inv_mass,
            unknowns,
        };
        mesh.row_sum = mesh.row_sums(slots);
        mesh
    }

    fn row_sums(&self, slots: usize) -> Vec<[f64; D]> {
        let mut out = vec![[0.0; D]; slots];
        for e in &self.elements {
            let el = &self.stiffness[e.level as usize];
            let n = el.dofs();
            for (a, ca) in e.corners.iter().enumerate() {
                for p in 0..D {
                    let row: f64 = (0..n)
                        .map(|j| el.stiffness[(a * D + p) * n + j].abs())
                        .sum();
                    for &(s, w) in ca {
                        out[s][p] += w * row;
                    }
                }
            }
        }
        out
    }

    /// Per slot: the lumped mass in lattice-node masses ρV (see the field).
    pub fn mass_factors(&self) -> &[f64] {
        &self.mass
    }

    /// Per slot: the inverse of [`Self::mass_factors`], 0 where there is no mass.
    pub fn inverse_mass_factors(&self) -> &[f64] {
        &self.inv_mass
    }

    /// The slots of the body's nodes that are unknowns (every node not covered by a
    /// coarse element), ascending.
    pub fn unknowns(&self) -> &[usize] {
        &self.unknowns
    }

    /// [`Self::unknowns`], shared.
    pub fn unknowns_shared(&self) -> std::sync::Arc<[usize]> {
        self.unknowns.clone()
    }

    /// The elements not in the lattice sweep: coarse leaves, and fine leaves with a
    /// hanging corner.
    pub fn elements(&self) -> &[GradedElement] {
        &self.elements
    }

    /// The corner displacements of element `e`, dof-major as the stiffness wants
    /// (the first `2^D · D` entries).
    fn gather(&self, e: usize, u: &[Vec<f64>; D]) -> [f64; MAX_DOFS] {
        let mut ue = [0.0; MAX_DOFS];
        for a in 0..1 << D {
            let terms = self.flat.corner::<D>(e, a);
            for (d, ud) in u.iter().enumerate() {
                ue[a * D + d] = terms.iter().map(|&(s, w)| w * ud[s]).sum::<f64>();
            }
        }
        ue
    }

    /// Adds the graded elements' forces `−K u` (N) to `f` at the FEM nodes
    /// (`is_fem`), each corner's share spread over the nodes it is interpolated from.
    ///
    /// The element forces are computed in parallel, then added in element order by one
    /// thread: the sums at a node are the same whatever the thread count.
    pub fn add_forces(
        &self,
        u: &[Vec<f64>; D],
        f: &mut [Vec<f64>; D],
        is_fem: impl Fn(usize) -> bool,
    ) {
        let n = (1 << D) * D;
        let mut buf = self.scratch.0.lock().unwrap_or_else(|e| e.into_inner());
        buf.resize(self.elements.len() * n, 0.0);
        buf.par_chunks_mut(n * ELEMENTS_PER_TASK)
            .enumerate()
            .for_each(|(t, chunk)| {
                for (k, out) in chunk.chunks_mut(n).enumerate() {
                    let e = t * ELEMENTS_PER_TASK + k;
                    let el = &self.stiffness[self.elements[e].level as usize];
                    let ue = self.gather(e, u);
                    for (r, o) in out.iter_mut().enumerate() {
                        let row = &el.stiffness[r * n..(r + 1) * n];
                        *o = -row.iter().zip(&ue[..n]).map(|(k, x)| k * x).sum::<f64>();
                    }
                }
            });
        for (e, fe) in buf.chunks(n).enumerate() {
            for a in 0..1 << D {
                let terms = self.flat.corner::<D>(e, a);
                for (p, fp) in f.iter_mut().enumerate() {
                    let fa = fe[a * D + p];
                    for &(s, w) in terms {
                        if is_fem(s) {
                            fp[s] += w * fa;
                        }
                    }
                }
            }
        }
    }

    /// Per slot: the element corners it is a term of, for assembling the stiffness
    /// row by row (the direct static solver). Built on demand: a force sweep never
    /// needs it.
    pub fn incidence(&self, slots: usize) -> Incidence {
        let mut count = vec![0usize; slots + 1];
        for &(s, _) in &self.flat.terms {
            count[s + 1] += 1;
        }
        for k in 0..slots {
            count[k + 1] += count[k];
        }
        let mut next = count.clone();
        let mut entries = vec![(0u32, 0u8, 0.0); self.flat.terms.len()];
        for e in 0..self.elements.len() {
            for a in 0..1 << D {
                for &(s, w) in self.flat.corner::<D>(e, a) {
                    entries[next[s]] = (e as u32, a as u8, w);
                    next[s] += 1;
                }
            }
        }
        Incidence {
            start: count,
            entries,
        }
    }

    /// Appends slot `i`'s blocks of the graded elements' stiffness (N/m) to `row`, one
    /// `(column slot, D × D block)` per corner term (the caller merges repeats): the
    /// rows of `−∂f/∂u` for the forces [`Self::add_forces`] adds, so the assembled
    /// matrix and the matrix-free sweep are one operator.
    pub fn add_block_row(&self, inc: &Incidence, i: usize, row: &mut Vec<(usize, [[f64; D]; D])>) {
        for &(e, a, wi) in &inc.entries[inc.start[i]..inc.start[i + 1]] {
            let e = e as usize;
            let a = a as usize;
            let el = &self.stiffness[self.elements[e].level as usize];
            let n = el.dofs();
            for b in 0..1 << D {
                for &(j, wj) in self.flat.corner::<D>(e, b) {
                    let w = wi * wj;
                    row.push((
                        j,
                        std::array::from_fn(|p| {
                            std::array::from_fn(|q| w * el.stiffness[(a * D + p) * n + b * D + q])
                        }),
                    ));
                }
            }
        }
    }

    /// Strain energy of the graded elements (J), each weighted by `share(element)`.
    pub fn energy(&self, u: &[Vec<f64>; D], share: impl Fn(&GradedElement) -> f64) -> f64 {
        self.elements
            .iter()
            .enumerate()
            .map(|(k, e)| {
                let el = &self.stiffness[e.level as usize];
                let n = el.dofs();
                let ue = self.gather(k, u);
                let mut x = 0.0;
                for i in 0..n {
                    for j in 0..n {
                        x += ue[i] * el.stiffness[i * n + j] * ue[j];
                    }
                }
                0.5 * x * share(e)
            })
            .sum()
    }

    /// Writes each coarse leaf's bilinear field into the covered slots of `u`, so that a
    /// slot that a refinement makes an unknown starts on the field it was part of (a
    /// slot on the edge of two leaves gets the same value from either: the mesh is
    /// conforming).
    pub fn fill_covered(&self, grid: &Grid<D>, u: &mut [Vec<f64>; D]) {
        let corners0 = &self.stiffness[0].corners;
        for e in self.elements.iter().filter(|e| e.level > 0) {
            let s = 1usize << e.level;
            let b = grid.multi_index(e.base);
            let uc: Vec<[f64; D]> = e
                .corners
                .iter()
                .map(|c| std::array::from_fn(|d| c.iter().map(|&(m, w)| w * u[d][m]).sum()))
                .collect();
            for_box(s + 1, |o: [usize; D]| {
                let slot = grid.slot(std::array::from_fn(|d| b[d] + o[d]));
                if !self.covered[slot] {
                    return;
                }
                let t: [f64; D] = std::array::from_fn(|d| o[d] as f64 / s as f64);
                for (d, ud) in u.iter_mut().enumerate() {
                    ud[slot] = corners0
                        .iter()
                        .zip(&uc)
                        .map(|(c, x)| {
                            let w: f64 = (0..D)
                                .map(|q| if c[q] == 1 { t[q] } else { 1.0 - t[q] })
                                .product();
                            w * x[d]
                        })
                        .sum();
                }
            });
        }
    }

    /// Whether a coarse leaf lies closer than the grading rule allows to one of the
    /// new must-be-fine nodes `fine` (`band + 2·2^L` cells) or `keep` (`2·2^L`): the
    /// mesh must be rebuilt before they are used. Looks only at the leaves around
    /// them, a few hundred candidate positions a node.
    pub fn violated_near(&self, grid: &Grid<D>, fine: &[usize], keep: &[usize]) -> bool {
        let near = |p: usize, band: usize| -> bool {
            let m = grid.multi_index(p);
            (1..=self.max_level).any(|l| {
                let s = 1usize << l;
                let r = band + 2 * s;
                // Leaf bases b (multiples of s, padded index) with the box [b, b + s]
                // closer than r to m along every axis.
                let lo: [usize; D] = std::array::from_fn(|d| {
                    let a = m[d].saturating_sub(r + s - 1).max(grid.pad);
                    (a - grid.pad).div_ceil(s) * s + grid.pad
                });
                let n: [usize; D] = std::array::from_fn(|d| {
                    let hi = (m[d] + r).min(grid.dims[d] - 1);
                    if hi < lo[d] {
                        0
                    } else {
                        (hi - lo[d]) / s + 1
                    }
                });
                let total: usize = n.iter().product();
                (0..total).any(|k| {
                    let mut rest = k;
                    let b: [usize; D] = std::array::from_fn(|d| {
                        let v = rest % n[d];
                        rest /= n[d];
                        lo[d] + v * s
                    });
                    self.leaf_at[grid.slot(b)] == l + 1
                })
            })
        };
        fine.iter().any(|&p| near(p, self.band)) || keep.iter().any(|&p| near(p, 0))
    }

    /// Coarse leaves whose largest normal strain along a stencil direction `dirs`
    /// (unit vectors) at the centre is at least `threshold`: where a crack may come,
    /// to be refined before its nodes can turn PD. Returns their base slots.
    pub fn strain_triggers(
        &self,
        u: &[Vec<f64>; D],
        dirs: &[[f64; D]],
        threshold: f64,
    ) -> Vec<usize> {
        self.elements
            .iter()
            .enumerate()
            .filter(|(_, e)| e.level > 0)
            .filter(|&(k, e)| {
                let el = &self.stiffness[e.level as usize];
                let h = self.spacing * (1u64 << e.level) as f64;
                let ue = self.gather(k, u);
                // ∂u_p/∂x_q at the centre: ±1/h × ½^(D−1) per corner.
                let mut g = [[0.0; D]; D];
                for (a, c) in el.corners.iter().enumerate() {
                    for q in 0..D {
                        let sign = if c[q] == 1 { 1.0 } else { -1.0 };
                        let dn = sign / h * 0.5f64.powi(D as i32 - 1);
                        for (p, gp) in g.iter_mut().enumerate() {
                            gp[q] += dn * ue[a * D + p];
                        }
                    }
                }
                dirs.iter().any(|n| {
                    let mut s = 0.0;
                    for p in 0..D {
                        for q in 0..D {
                            s += n[p] * g[p][q] * n[q];
                        }
                    }
                    s >= threshold
                })
            })
            .map(|(_, e)| e.base)
            .collect()
    }

    /// The slots a coarse leaf with base `base` and `level` covers, corners included.
    pub fn leaf_nodes(grid: &Grid<D>, base: usize, level: u8) -> Vec<usize> {
        let s = 1usize << level;
        let b = grid.multi_index(base);
        let mut out = Vec::new();
        for_box(s + 1, |o: [usize; D]| {
            out.push(grid.slot(std::array::from_fn(|d| b[d] + o[d])))
        });
        out
    }
}

/// Calls `f` for every offset in `[0, n)^D`.
fn for_box<const D: usize>(n: usize, mut f: impl FnMut([usize; D])) {
    let total = n.pow(D as u32);
    for k in 0..total {
        let mut rest = k;
        let o: [usize; D] = std::array::from_fn(|_| {
            let v = rest % n;
            rest /= n;
            v
        });
        f(o);
    }
}

/// Splits the candidate leaf at cell `b` of `level` until its pieces may stay whole.
fn split<const D: usize>(
    grid: &Grid<D>,
    in_body: &[bool],
    dist: &[usize],
    band: usize,
    b: [usize; D],
    level: u8,
    out: &mut Vec<([usize; D], u8)>,
) {
    let s = 1usize << level;
    // Node indices inside the box: 0 ..= cells − 1 per axis.
    if (0..D).any(|d| b[d] >= grid.cells[d]) {
        return;
    }
    let fits = (0..D).all(|d| b[d] + s < grid.cells[d]);
    if level == 0 {
        if fits {
            let mut all = true;
            for_box(2, |o: [usize; D]| {
                all &= in_body[grid.slot_of_cell(std::array::from_fn(|d| b[d] + o[d]))];
            });
            if all {
                out.push((b, 0));
            }
        }
        return;
    }
    if fits {
        let mut ok = true;
        for_box(s + 1, |o: [usize; D]| {
            if ok {
                let slot = grid.slot_of_cell(std::array::from_fn(|d| b[d] + o[d]));
                ok = in_body[slot] && dist[slot] >= band + 2 * s;
            }
        });
        if ok {
            out.push((b, level));
            return;
        }
    }
    let h = s / 2;
    for_box(2, |o: [usize; D]| {
        let c: [usize; D] = std::array::from_fn(|d| b[d] + o[d] * h);
        split(grid, in_body, dist, band, c, level - 1, out);
    });
}

/// Per slot: the distance the grading rule compares with `band + 2·2^L`: the
/// Chebyshev distance to the nearest `fine` node, or `band` more than the distance to
/// the nearest `keep` node, whichever is smaller.
fn combined_distance<const D: usize>(
    grid: &Grid<D>,
    fine: &[bool],
    keep: &[bool],
    band: usize,
) -> Vec<usize> {
    let a = chebyshev_distance(grid, fine);
    if !keep.iter().any(|&k| k) {
        return a;
    }
    let b = chebyshev_distance(grid, keep);
    a.into_iter()
        .zip(b)
        .map(|(x, y)| x.min(y.saturating_add(band)))
        .collect()
}

/// Per slot: the Chebyshev distance in cells to the nearest `fine` slot (saturating at
/// a large value where there is none), by two sweeps over the 3^D neighbourhood.
pub fn chebyshev_distance<const D: usize>(grid: &Grid<D>, fine: &[bool]) -> Vec<usize> {
    let slots = grid.slots();
    let big = usize::MAX / 4;
    let mut dist: Vec<usize> = fine.iter().map(|&f| if f { 0 } else { big }).collect();
    let offs: Vec<isize> = (0..3usize.pow(D as u32))
        .filter_map(|k| {
            let mut rest = k;
            let c: [i32; D] = std::array::from_fn(|_| {
                let v = (rest % 3) as i32 - 1;
                rest /= 3;
                v
            });
            let dl = grid.delta(c);
            (dl != 0).then_some(dl)
        })
        .collect();
    let inside = |i: usize| !grid.in_halo(i);
    let back: Vec<isize> = offs.iter().copied().filter(|&o| o < 0).collect();
    let fwd: Vec<isize> = offs.iter().copied().filter(|&o| o > 0).collect();
    for i in 0..slots {
        if !inside(i) {
            continue;
        }
        for &o in &back {
            let j = (i as isize + o) as usize;
            if inside(j) {
                dist[i] = dist[i].min(dist[j] + 1);
            }
        }
    }
    for i in (0..slots).rev() {
        if !inside(i) {
            continue;
        }
        for &o in &fwd {
            let j = (i as isize + o) as usize;
            if inside(j) {
                dist[i] = dist[i].min(dist[j] + 1);
            }
        }
    }
    dist
}

/// The corners of a list of elements as one array of `(slot, weight)` terms: corner
/// `a` of element `e` is `terms[start[e·2^D + a]..start[e·2^D + a + 1]]`, the terms of
/// `elements[e].corners[a]` in their order (so that sums over them round alike).
#[derive(Clone, Debug, Default)]
struct FlatCorners {
    start: Vec<usize>,
    terms: Vec<(usize, f64)>,
}

impl FlatCorners {
    fn new(elements: &[GradedElement]) -> Self {
        let mut start = vec![0];
        let mut terms = Vec::new();
        for c in elements.iter().flat_map(|e| &e.corners) {
            terms.extend_from_slice(c);
            start.push(terms.len());
        }
        Self { start, terms }
    }

    fn corner<const D: usize>(&self, e: usize, a: usize) -> &[(usize, f64)] {
        let k = (e << D) + a;
        &self.terms[self.start[k]..self.start[k + 1]]
    }
}

/// Per slot, the graded element corners the slot is a term of: `(element, corner,
/// weight)`, as [`GradedMesh::incidence`] builds it.
pub struct Incidence {
    start: Vec<usize>,
    entries: Vec<(u32, u8, f64)>,
}

/// A buffer the force sweep reuses; a clone starts empty.
#[derive(Debug, Default)]
struct Scratch(Mutex<Vec<f64>>);

impl Clone for Scratch {
    fn clone(&self) -> Self {
        Self::default()
    }
}
