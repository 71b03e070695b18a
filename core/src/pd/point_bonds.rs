//! Bonds of a point set that is no lattice (a mesh's nodes): per point a neighbour list
//! in compressed rows, found through a cell list, each bond with its own vector, length
//! and weight, and the moment correction of [`super::irregular`] on these lists.
//!
//! The force is the lattice's (docs/model.md §1): point `i` feels
//! `Σ_j c0 g(|ξ|) ω_ij V_i V_j s_ij n_ij` (N), `s` the bond's stretch, `n` its direction,
//! `V` the points' volumes (for a mesh, the vertex-lumped share of each element's
//! volume). A bond exists where `|ξ| ≤ δ` and one end at least is a PD point; it gives
//! force to its PD ends only (the shared-node coupling, §3): an FEM node in a PD point's
//! family is a virtual PD point of its own volume. Partial volumes are optional
//! (`pd.partial_volumes`): the long-range kernel vanishes at δ and the correction sets
//! the expansion stiffness, so an unstructured mesh needs none; a structured mesh takes
//! them to be the lattice's model.

use super::irregular::{
    lps_moment_target, moment_target, solve_weights, Coarse, Constraints, MomentReport, MomentSet,
};
use crate::material::Kernel;
use rayon::prelude::*;

/// Largest relative moment error a point set's correction accepts (as the lattice's).
const MOMENT_TOLERANCE: f64 = 1e-13;

/// The bonds of a point set.
#[derive(Clone, Debug)]
pub struct PointBonds<const D: usize> {
    /// Horizon δ (m).
    pub horizon: f64,
    /// Micromodulus kernel.
    pub kernel: Kernel,
    /// Per point: its bonds are `start[i]..start[i + 1]` (none for FEM nodes).
    pub start: Vec<usize>,
    /// Per bond: the other end.
    pub neighbour: Vec<u32>,
    /// Per bond: the reference vector ξ = x_j − x_i (m).
    pub xi: Vec<[f64; D]>,
    /// Per bond: |ξ| (m).
    pub length: Vec<f64>,
    /// Per bond: `c0 g(|ξ|) V_i V_j` (N, the force of a unit stretch), before ω.
    pub coef: Vec<f64>,
    /// Per bond: the correction's factor ω (1 without it).
    pub omega: Vec<f64>,
    /// What the correction did, if it ran.
    pub correction: Option<MomentReport>,
    /// Per bond: still carrying force (a broken bond keeps its place in the lists, so
    /// that the assembled matrix keeps its pattern).
    pub intact: Vec<bool>,
    /// Per bond: never breaks (an end in a `no_fail` region).
    pub unbreakable: Vec<bool>,
}

impl<const D: usize> PointBonds<D> {
    /// The bonds of the PD points (`is_pd`) among the `present` points at `positions`
    /// (m) with volumes `volume` (m³), for horizon `horizon` (m), `kernel` and
    /// micromodulus `c0` (N/m⁶, thickness folded in as on the lattice).
    ///
    /// `partial`: with partial volumes, the thickness (m) or area (m², 1D) that turns a
    /// volume into a cell of side `h = (V/t)^(1/D)`; a bond then carries the lattice's
    /// factor ([`crate::lattice::stencil::volume_factor`]) with the mean of its ends'
    /// sides, so that it stays symmetric, and reaches to where that factor or the kernel
    /// vanishes. `None`: every bond within δ counts whole.
    pub fn build(
        positions: &[[f64; D]],
        volume: &[f64],
        (is_pd, present): (&[bool], &[bool]),
        horizon: f64,
        kernel: Kernel,
        c0: f64,
        partial: Option<f64>,
    ) -> Self {
        let side: Vec<f64> = match partial {
            Some(t) => volume
                .iter()
                .map(|v| (v / t).powf(1.0 / D as f64))
                .collect(),
            None => Vec::new(),
        };
        let widest = side.iter().fold(0.0f64, |a, &h| a.max(h));
        let cutoff = match partial {
            Some(_) => crate::lattice::stencil::bond_cutoff(horizon, widest, kernel),
            None => horizon,
        };
        let factor = |i: usize, j: usize, len: f64| -> f64 {
            match partial {
                Some(_) => {
                    crate::lattice::stencil::volume_factor(len, horizon, 0.5 * (side[i] + side[j]))
                }
                None => 1.0,
            }
        };
        let n = positions.len();
        // A cell list of side the bonds' reach (δ, or more with partial volumes): a
        // point's neighbours are in its own cell and the 3^D around it.
        let mut lo = [f64::INFINITY; D];
        let mut hi = [f64::NEG_INFINITY; D];
        for (p, _) in positions.iter().zip(present).filter(|(_, &ok)| ok) {
            for d in 0..D {
                lo[d] = lo[d].min(p[d]);
                hi[d] = hi[d].max(p[d]);
            }
        }
        let dims: [usize; D] =
            std::array::from_fn(|d| (((hi[d] - lo[d]) / cutoff).floor() as usize + 1).max(1));
        let cell_of = |p: &[f64; D]| -> [usize; D] {
            std::array::from_fn(|d| (((p[d] - lo[d]) / cutoff) as usize).min(dims[d] - 1))
        };
        let flat = |c: [usize; D]| -> usize {
            let mut g = 0;
            for d in (0..D).rev() {
                g = g * dims[d] + c[d];
            }
            g
        };
        let cells: usize = dims.iter().product();
        let mut count = vec![0usize; cells + 1];
        for i in (0..n).filter(|&i| present[i]) {
            count[flat(cell_of(&positions[i])) + 1] += 1;
        }
        for c in 0..cells {
            count[c + 1] += count[c];
        }
        let mut members = vec![0u32; count[cells]];
        let mut next = count.clone();
        for i in (0..n).filter(|&i| present[i]) {
            let c = flat(cell_of(&positions[i]));
            members[next[c]] = i as u32;
            next[c] += 1;
        }
        let reach = cutoff * (1.0 + 1e-12);
        let lists: Vec<Vec<u32>> = (0..n)
            .into_par_iter()
            .map(|i| {
                if !is_pd[i] || !present[i] {
                    return Vec::new();
                }
                let home = cell_of(&positions[i]);
                let mut out = Vec::new();
                for m in 0..3usize.pow(D as u32) {
                    let mut c = [0usize; D];
                    let mut inside = true;
                    let mut rest = m;
                    for d in 0..D {
                        let o = (rest % 3) as isize - 1;
                        rest /= 3;
                        let v = home[d] as isize + o;
                        inside &= v >= 0 && (v as usize) < dims[d];
                        c[d] = v.max(0) as usize;
                    }
                    if !inside {
                        continue;
                    }
                    let g = flat(c);
                    for &j in &members[count[g]..count[g + 1]] {
                        let j = j as usize;
                        let r2: f64 = (0..D)
                            .map(|d| (positions[j][d] - positions[i][d]).powi(2))
                            .sum();
                        let len = r2.sqrt();
                        // With partial volumes, only the bonds that carry force (the
                        // lattice's stencil holds no others).
                        let carries = partial.is_none()
                            || (factor(i, j, len) > 0.0 && kernel.shape(len, horizon) > 0.0);
                        if j != i && len <= reach && carries {
                            out.push(j as u32);
                        }
                    }
                }
                out.sort_unstable();
                out
            })
            .collect();
        let mut start = Vec::with_capacity(n + 1);
        start.push(0);
        let mut neighbour = Vec::new();
        for l in &lists {
            neighbour.extend_from_slice(l);
            start.push(neighbour.len());
        }
        let owner: Vec<usize> = (0..n)
            .flat_map(|i| std::iter::repeat_n(i, start[i + 1] - start[i]))
            .collect();
        let xi: Vec<[f64; D]> = neighbour
            .iter()
            .zip(&owner)
            .map(|(&j, &i)| std::array::from_fn(|d| positions[j as usize][d] - positions[i][d]))
            .collect();
        let length: Vec<f64> = xi
            .iter()
            .map(|x| x.iter().map(|v| v * v).sum::<f64>().sqrt())
            .collect();
        let coef: Vec<f64> = (0..neighbour.len())
            .map(|b| {
                let (i, j) = (owner[b], neighbour[b] as usize);
                c0 * kernel.shape(length[b], horizon)
                    * factor(i, j, length[b])
                    * volume[i]
                    * volume[j]
            })
            .collect();
        let n_bonds = neighbour.len();
        Self {
            horizon,
            kernel,
            start,
            omega: vec![1.0; neighbour.len()],
            neighbour,
            xi,
            length,
            coef,
            correction: None,
            intact: vec![true; n_bonds],
            unbreakable: vec![false; n_bonds],
        }
    }

    /// Number of (point, neighbour) bonds.
    pub fn len(&self) -> usize {
        self.neighbour.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.neighbour.is_empty()
    }

    /// Bond `b`'s linearised stiffness `ω coef / |ξ| n⊗n` (N/m), zero once broken:
    /// point `i`'s force is `Σ_b K_b (u_j − u_i)`.
    pub fn stiffness(&self, b: usize) -> [[f64; D]; D] {
        if !self.intact[b] {
            return [[0.0; D]; D];
        }
        self.intact_stiffness(b)
    }

    /// Bond `b`'s stiffness as if intact (N/m): what [`Self::stiffness`] gives before
    /// it breaks.
    pub fn intact_stiffness(&self, b: usize) -> [[f64; D]; D] {
        let l = self.length[b];
        let k = self.omega[b] * self.coef[b] / l;
        std::array::from_fn(|p| {
            std::array::from_fn(|q| k * self.xi[b][p] * self.xi[b][q] / (l * l))
        })
    }

    /// Bond `b`'s linearised stretch `ξ·(u_j − u_i) / |ξ|²` (–) under the displacements
    /// `u` (m, per axis, per point). The same bits from either end: the reverse bond's ξ
    /// is the exact negation.
    pub fn stretch(&self, b: usize, i: usize, u: &[Vec<f64>; D]) -> f64 {
        let j = self.neighbour[b] as usize;
        let l = self.length[b];
        (0..D)
            .map(|d| self.xi[b][d] * (u[d][j] - u[d][i]))
            .sum::<f64>()
            / (l * l)
    }

    /// Breaks bond `b` of point `i`, and the same bond stored at its other end if that
    /// end is a PD point too.
    pub fn break_bond(&mut self, i: usize, b: usize) {
        self.intact[b] = false;
        let j = self.neighbour[b] as usize;
        if let Some(r) = self.find(j, i) {
            self.intact[r] = false;
        }
    }

    /// Point `i`'s bond force (N) under the displacements `u` (m), with the bonds'
    /// nonlinear stretch `|ξ + η| / |ξ| − 1` along the deformed direction (the explicit
    /// runs'; [`Self::stiffness`] is its linearisation). Intact bonds whose stretch is at
    /// least `s0` (and that are not [`Self::unbreakable`]) give no force and are pushed
    /// on `past` for the caller to break: the
    /// same bond at its other end has the same stretch to the bit (its ξ and η are the
    /// exact negations), so it is left out there too.
    pub fn force(&self, i: usize, u: &[Vec<f64>; D], s0: f64, past: &mut Vec<usize>) -> [f64; D] {
        let mut f = [0.0; D];
        for b in self.start[i]..self.start[i + 1] {
            if !self.intact[b] {
                continue;
            }
            let j = self.neighbour[b] as usize;
            let y: [f64; D] = std::array::from_fn(|d| self.xi[b][d] + u[d][j] - u[d][i]);
            let ly = y.iter().map(|v| v * v).sum::<f64>().sqrt();
            let s = ly / self.length[b] - 1.0;
            if s >= s0 && !self.unbreakable[b] {
                past.push(b);
                continue;
            }
            let k = self.omega[b] * self.coef[b] * s / ly;
            for d in 0..D {
                f[d] += k * y[d];
            }
        }
        f
    }

    /// Point `i`'s Silling–Askari stiffness sum `Σ ω coef / |ξ|` (N/m) over its bonds,
    /// intact or not (the stable time step's).
    pub fn stiffness_sum(&self, i: usize) -> f64 {
        (self.start[i]..self.start[i + 1])
            .map(|b| self.omega[b] * self.coef[b] / self.length[b])
            .sum()
    }

    /// Intact (point, neighbour) bonds.
    pub fn count_intact(&self) -> u64 {
        self.intact.iter().filter(|&&k| k).count() as u64
    }

    /// Per point, the fraction of its bonds broken (0 for a point without bonds).
    pub fn damage(&self) -> Vec<f64> {
        (0..self.start.len() - 1)
            .map(|i| {
                let r = self.start[i]..self.start[i + 1];
                if r.is_empty() {
                    return 0.0;
                }
                let n = r.len() as f64;
                self.intact[r].iter().filter(|&&k| !k).count() as f64 / n
            })
            .collect()
    }

    /// Makes every bond with an end in `inside` (per point) unbreakable, at both ends.
    pub fn keep_bonds_of(&mut self, inside: &[bool]) {
        for i in 0..self.start.len() - 1 {
            for b in self.start[i]..self.start[i + 1] {
                if inside[i] || inside[self.neighbour[b] as usize] {
                    self.unbreakable[b] = true;
                }
            }
        }
    }

    /// The bond of `i` to `j`, if `i` has one.
    fn find(&self, i: usize, j: usize) -> Option<usize> {
        let s = self.start[i];
        self.neighbour[s..self.start[i + 1]]
            .binary_search(&(j as u32))
            .ok()
            .map(|k| s + k)
    }

    /// Makes the points `complete` (their families whole, inside the body) free of ghost
    /// forces in a uniform strain, with the expansion stiffness of the continuum: the
    /// lattice's correction ([`super::irregular`]) on these lists. `volume` as in
    /// [`Self::build`]; `measure` the volume (m³) the weights are counted in, and
    /// `thickness` the factor it holds (2D: the plate's, 1 in 3D). `set` names the
    /// moments and their weight: bond-based PD's, or the LPS pair term's or dilatation's
    /// (weight `g |ξ|`).
    pub fn correct_moments(
        &mut self,
        set: MomentSet,
        complete: &[usize],
        volume: &[f64],
        (positions, thickness): (&[[f64; D]], f64),
    ) -> Result<MomentReport, String> {
        let measure =
            complete.iter().map(|&i| volume[i]).sum::<f64>() / complete.len().max(1) as f64;
        let mut point_at = vec![u32::MAX; self.start.len() - 1];
        for (p, &i) in complete.iter().enumerate() {
            point_at[i] = p as u32;
        }
        let mut start = vec![0usize];
        let (mut pos, mut owner, mut geom) = (Vec::new(), Vec::new(), Vec::new());
        for &i in complete {
            for b in self.start[i]..self.start[i + 1] {
                let j = self.neighbour[b] as usize;
                let l = self.length[b];
                pos.push(b);
                owner.push(i);
                geom.extend((0..D).map(|d| self.xi[b][d] / l));
                geom.push(l / self.horizon);
                let w = self.kernel.shape(l, self.horizon) * volume[j] / measure;
                geom.push(match set {
                    MomentSet::BondBased => w,
                    MomentSet::LpsPair | MomentSet::LpsDilatation => w * l / self.horizon,
                });
            }
            start.push(pos.len());
        }
        let partner: Vec<u32> = pos
            .iter()
            .zip(&owner)
            .map(|(&b, &i)| {
                let j = self.neighbour[b] as usize;
                let q = point_at[j];
                if q == u32::MAX {
                    return u32::MAX;
                }
                let q = q as usize;
                // j's entries are its bonds in list order: the entry of bond j→i.
                self.find(j, i)
                    .map_or(u32::MAX, |bj| (start[q] + (bj - self.start[j])) as u32)
            })
            .collect();
        let owners = owner.clone();
        let system = Constraints::from_parts(set, D, start, (pos, owner), geom, partner);
        // Aggregates: boxes of about 8 (2D) or 6 (3D) mean spacings; for the LPS
        // dilatation's constraints, whose near-null space is every smooth field (see
        // Coarse::with_basis), boxes of 3 spacings in 2D with linear modes (on the
        // coupled plate 271 iterations, against 1,405 at 8 spacings and 2,492 without the
        // linear modes).
        let spacing = (measure / thickness).powf(1.0 / D as f64);
        let linear = set == MomentSet::LpsDilatation;
        let side = spacing
            * match (D, linear) {
                (2, true) => 3.0,
                (2, false) => 8.0,
                _ => 6.0,
            };
        let mut lo = [f64::INFINITY; D];
        let mut hi = [f64::NEG_INFINITY; D];
        for &i in complete {
            for d in 0..D {
                lo[d] = lo[d].min(positions[i][d]);
                hi[d] = hi[d].max(positions[i][d]);
            }
        }
        let dims: Vec<usize> = (0..D)
            .map(|d| ((hi[d] - lo[d]) / side).floor() as usize + 1)
            .collect();
        let agg: Vec<usize> = complete
            .iter()
            .map(|&i| {
                let mut g = 0;
                for d in (0..D).rev() {
                    let c = (((positions[i][d] - lo[d]) / side) as usize).min(dims[d] - 1);
                    g = g * dims[d] + c;
                }
                g
            })
            .collect();
        let coarse = if linear {
            let dims = &dims;
            let basis: Vec<f64> = complete
                .iter()
                .flat_map(|&i| {
                    let p = &positions[i];
                    std::iter::once(1.0).chain((0..D).map(move |d| {
                        let c = (((p[d] - lo[d]) / side).floor() + 0.5).min(dims[d] as f64 - 0.5);
                        (p[d] - lo[d]) / side - c
                    }))
                })
                .collect();
            Coarse::with_basis(&system, (agg, dims.clone()), (D + 1, basis))
        } else {
            Coarse::build(&system, (agg, dims))
        };
        let target = match set {
            MomentSet::BondBased => {
                moment_target(self.kernel, D, self.horizon, measure / thickness)
            }
            _ => lps_moment_target(set, self.kernel, D, self.horizon, measure / thickness),
        };
        let solved = solve_weights(&system, &target, &coarse);
        let mut weight_range = (1.0f64, 1.0f64);
        for e in 0..system.entries() {
            let w = 1.0 + solved.x[e];
            weight_range = (weight_range.0.min(w), weight_range.1.max(w));
            let b = system.bond_of(e);
            self.omega[b] = w;
            if !system.has_partner(e) {
                // The other end, a PD point with an incomplete family, takes it too.
                let i = owners[e];
                if let Some(bj) = self.find(self.neighbour[b] as usize, i) {
                    self.omega[bj] = w;
                }
            }
        }
        let report = MomentReport {
            constrained: complete.len(),
            iterations: solved.iterations,
            residual: solved.residual,
            initial_residual: solved.initial_residual,
            weight_range,
        };
        self.correction = Some(report);
        if weight_range.0 <= 0.0 {
            return Err(format!(
                "the moment correction needs a bond weight of {:.3}, which would make that bond push: the mesh is too irregular for this horizon; refine it or take a larger horizon",
                weight_range.0
            ));
        }
        if solved.residual > 1e3 * MOMENT_TOLERANCE {
            return Err(format!(
                "the moment correction{} stopped at a relative moment error of {:.2e} after {} iterations",
                match set {
                    MomentSet::BondBased => "",
                    MomentSet::LpsPair => " of the LPS pair term",
                    MomentSet::LpsDilatation => " of the LPS dilatation",
                },
                solved.residual, solved.iterations
            ));
        }
        Ok(report)
    }

    /// The largest force (N) a uniform strain `strain` puts on any of the points
    /// `points`, relative to the largest single bond's force there: zero to round-off
    /// after [`Self::correct_moments`] (the tests' ghost-force measure).
    pub fn ghost_force(&self, points: &[usize], strain: [[f64; D]; D]) -> f64 {
        let mut worst = 0.0f64;
        let mut bond = 0.0f64;
        for &i in points {
            let mut f = [0.0; D];
            for b in self.start[i]..self.start[i + 1] {
                let l = self.length[b];
                let n: [f64; D] = std::array::from_fn(|d| self.xi[b][d] / l);
                let s: f64 = (0..D)
                    .map(|p| (0..D).map(|q| n[p] * strain[p][q] * n[q]).sum::<f64>())
                    .sum();
                let w = self.omega[b] * self.coef[b] * s;
                bond = bond.max(w.abs());
                for d in 0..D {
                    f[d] += w * n[d];
                }
            }
            worst = worst.max(f.iter().map(|v| v * v).sum::<f64>().sqrt());
        }
        if bond > 0.0 {
            worst / bond
        } else {
            0.0
        }
    }
}
