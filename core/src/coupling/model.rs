//! Shared-node PD–FEM coupling (Galvanetto et al. 2016): PD points and FEM nodes on
//! one lattice, no overlap, no blending. Each node's internal force is computed by its
//! own method from the displacements of all its neighbours: bonds for PD points (FEM
//! nodes inside the horizon act as full-volume virtual PD points), elements for FEM
//! nodes.

use super::adaptive::Adaptivity;
use super::spec::{FractureEnergyRatios, TimeStepReport};
use crate::fem::FemSystem;
use crate::lattice::Grid;
pub use crate::lattice::NodeKind;
use crate::material::state_based::Formulation;
use crate::material::{Kernel, Material, Setting};
use crate::pd::{BondSystem, Dilatation};

/// A coupled PD–FEM model on a `D`-dimensional lattice.
#[derive(Clone, Debug)]
pub struct Model<const D: usize> {
    /// The lattice.
    pub grid: Grid<D>,
    /// Kinematic setting.
    pub setting: Setting,
    /// Material.
    pub material: Material,
    /// Kernel.
    pub kernel: Kernel,
    /// Horizon δ (m).
    pub horizon: f64,
    /// Per slot: what it holds.
    pub kind: Vec<NodeKind>,
    /// Node volume V (m³), the same for every node.
    pub volume: f64,
    /// Micromodulus constant actually used (N/m⁶, calibration included).
    pub c0: f64,
    /// Calibration factors on the table's c0 (1 and 1 when not calibrating): for the
    /// offsets along a lattice axis, and for all others ([`lattice_calibration`]).
    pub calibration: [f64; 2],
    /// Critical stretch s0 (–).
    pub critical_stretch: f64,
    /// The bonds of the PD points.
    pub bonds: BondSystem<D>,
    /// The FEM elements.
    pub fem: FemSystem<D>,
    /// Per slot: in a no-fail region.
    pub no_fail: Vec<bool>,
    /// Bond-based or state-based (LPS) PD points.
    pub formulation: Formulation,
    /// The dilatation part of an LPS model (`None` for bond-based PD).
    pub lps: Option<Dilatation<D>>,
    /// The switching state of an adaptive model (`None`: a fixed layout).
    pub adaptive: Option<Adaptivity<D>>,
    /// The graded (coarse and transition) elements (`None`: one-cell elements only).
    pub graded: Option<crate::fem::GradedMesh<D>>,
    /// On a rank of a run split across processes: the whole model's stable time step
    /// (s), which the rank's part alone does not give (crate::simulation sets it from
    /// a reduction); `None`: computed from the model.
    pub stable_step: Option<TimeStepReport>,
    /// Per pre-crack: the bonds it cut in this model's slots. A part's count covers
    /// the slots it holds only, so a run split across ranks refuses a crack that cut
    /// none on every rank (the whole model refuses it while building).
    pub pre_crack_cuts: Vec<usize>,
    /// Where the PD points sit in their cells (crate::lattice::Arrangement).
    pub arrangement: crate::lattice::Arrangement,
}

impl<const D: usize> Model<D> {
    /// Reference position (m) of slot `i`'s node: its cell centre, plus its offset in a
    /// perturbed arrangement. Outputs and exact solutions use this; node sets and
    /// regions select by cell centre ([`Grid::position`]), so that a set keeps its
    /// points whatever the seed.
    pub fn position(&self, i: usize) -> [f64; D] {
        let (c, p) = (self.grid.position(i), self.bonds.shift_of(i));
        std::array::from_fn(|d| c[d] + p[d])
    }

    /// Number of slots (halo included): the length of every per-slot array.
    pub fn slots(&self) -> usize {
        self.kind.len()
    }

    /// Mass of every node (kg): ρV, lumped, PD point or FEM node alike.
    pub fn node_mass(&self) -> f64 {
        self.material.density * self.volume
    }

    /// Per slot: the node's lumped mass in multiples of [`Self::node_mass`]: `None`
    /// where every node has that mass, on graded FEM the share of the covered cells a
    /// coarse corner carries (fem::GradedMesh::mass_factors; 0 where covered).
    pub fn mass_factors(&self) -> Option<&[f64]> {
        self.graded.as_ref().map(|g| g.mass_factors())
    }

    /// Mass of the node at slot `i` (kg).
    pub fn node_mass_at(&self, i: usize) -> f64 {
        self.node_mass() * self.mass_factors().map_or(1.0, |m| m[i])
    }

    /// Slots that hold a node, in lattice order.
    pub fn nodes(&self) -> impl Iterator<Item = usize> + '_ {
        self.kind
            .iter()
            .enumerate()
            .filter(|(_, k)| **k != NodeKind::Absent)
            .map(|(i, _)| i)
    }

    /// Elements: the one-cell ones and, with graded FEM, the coarse and transition ones.
    pub fn element_count(&self) -> usize {
        self.fem.count + self.graded.as_ref().map_or(0, |g| g.elements().len())
    }

    /// Counts of (PD points, FEM nodes).
    pub fn counts(&self) -> (usize, usize) {
        let pd = self.kind.iter().filter(|k| **k == NodeKind::Pd).count();
        let fem = self.kind.iter().filter(|k| **k == NodeKind::Fem).count();
        (pd, fem)
    }

    /// Per slot: a node is present.
    pub fn present(&self) -> Vec<bool> {
        self.kind.iter().map(|k| *k != NodeKind::Absent).collect()
    }

    /// Per slot: a PD point.
    pub fn is_pd(&self) -> Vec<bool> {
        self.kind.iter().map(|k| *k == NodeKind::Pd).collect()
    }

    /// Internal nodal forces (N) for displacements `u` (m), written to `f` (every slot
    /// overwritten); breaks the bonds past their critical stretch and returns how many.
    pub fn internal_force(&mut self, u: &[Vec<f64>; D], f: &mut [Vec<f64>; D]) -> u64 {
        self.internal_force_on(u, f, None)
    }

    /// [`Self::internal_force`] for a caller that knows the model's nodes (`nodes`:
    /// every slot that holds one, e.g. ADR's list on a graded model): `f` is zeroed
    /// there only instead of at every slot, which on a graded model's lattice costs
    /// more than the nodes' forces. The forces at the nodes are the same bits; empty
    /// slots keep what they held. `None`: every slot, as `internal_force`.
    pub fn internal_force_on(
        &mut self,
        u: &[Vec<f64>; D],
        f: &mut [Vec<f64>; D],
        nodes: Option<&[usize]>,
    ) -> u64 {
        let broken = match (&mut self.lps, nodes) {
            (None, None) => self.bonds.set_forces(u, f),
            (None, Some(nodes)) => {
                zero_at(f, nodes);
                self.bonds.set_forces_zeroed(u, f)
            }
            (Some(dil), _) => {
                let broken = dil.dilatations_breaking(&mut self.bonds, self.fem.cells(), u);
                let broken = broken
                    + self
                        .bonds
                        .set_forces_lps(u, f, dil.last(), dil.bond_loop_coef());
                dil.add_irregular_forces(&self.bonds, f);
                broken
            }
        };
        self.fem.add_forces(u, f);
        self.add_graded_forces(u, f);
        if let Some(ad) = self.adaptive.as_mut() {
            ad.pending_breaks += broken;
        }
        broken
    }

    fn add_graded_forces(&self, u: &[Vec<f64>; D], f: &mut [Vec<f64>; D]) {
        if let Some(g) = &self.graded {
            g.add_forces(u, f, |s| self.kind[s] == NodeKind::Fem);
        }
    }

    /// Strain energy of the graded elements (J) under `u` (0 without coarsening).
    pub fn graded_energy(&self, u: &[Vec<f64>; D]) -> f64 {
        self.graded.as_ref().map_or(0.0, |g| g.energy(u, |_| 1.0))
    }

    /// The force (N) on PD point `i` from its bond `k` under `u`, whether or not the
    /// neighbour feels the opposite: the bond-based force, and for an LPS model its
    /// dilatation term too, from the dilatations `q` of `u`
    /// ([`crate::pd::Dilatation::dilatations`], nonlinear). The LPS force on a point is
    /// the sum of these over its bonds.
    pub fn bond_force(&self, u: &[Vec<f64>; D], q: Option<&[f64]>, i: usize, k: usize) -> [f64; D] {
        let mut f = self.bonds.bond_force(u, i, k);
        if let (Some(dil), Some(q)) = (&self.lps, q) {
            if self.bonds.state.intact(i, k) {
                let o = &self.bonds.stencil.offsets[k];
                let j = (i as isize + o.delta) as usize;
                let xi = self.bonds.xi_at(i, k);
                let y: [f64; D] = std::array::from_fn(|d| xi[d] + (u[d][j] - u[d][i]));
                let r = y.iter().map(|v| v * v).sum::<f64>().sqrt();
                let g = crate::pd::lps::force_weight(&self.bonds, i, k);
                let t = g * dil.force_coef[k] * (q[i] + q[j]) / r;
                for d in 0..D {
                    f[d] += t * y[d];
                }
            }
        }
        f
    }

    /// The strain energy of the PD points' bonds (J) under `u`: the bond energies, and
    /// for an LPS model its dilatation energy too.
    pub fn pd_energy(&self, u: &[Vec<f64>; D]) -> f64 {
        let dil = self
            .lps
            .as_ref()
            .map_or(0.0, |d| d.energy(&self.bonds, self.fem.cells(), u));
        self.bonds.energy(u) + dil
    }

    /// Linearised internal forces `−K u` (N) about the reference configuration, no
    /// bond breaking. Exactly linear in `u`: the operator of the static solvers.
    pub fn linear_force(&self, u: &[Vec<f64>; D], f: &mut [Vec<f64>; D]) {
        self.linear_force_on(u, f, None)
    }

    /// [`Self::linear_force`] with `f` zeroed at `nodes` only (every node of the model;
    /// `None`: every slot), as [`Self::internal_force_on`].
    pub fn linear_force_on(
        &self,
        u: &[Vec<f64>; D],
        f: &mut [Vec<f64>; D],
        nodes: Option<&[usize]>,
    ) {
        match nodes {
            Some(nodes) => zero_at(f, nodes),
            None => {
                // The sweeps below write the slots this process owns (all of them on
                // one process): the rest of a rank's planes stay unwritten.
                let own = self.bonds.own_slots();
                for fd in f.iter_mut() {
                    fd[own.clone()].iter_mut().for_each(|x| *x = 0.0);
                }
            }
        }
        self.bonds.add_linear_forces(u, f);
        if let Some(dil) = &self.lps {
            let q = dil.dilatations(&self.bonds, self.fem.cells(), u, true);
            dil.add_linear_forces(&self.bonds, &q, f);
        }
        self.fem.add_forces(u, f);
        self.add_graded_forces(u, f);
    }

    /// Per slot and axis: an upper bound of Σ_j |K_ij| (N/m), the row sums of the coupled
    /// stiffness (PD rows from the intact bonds, FEM rows from the elements). ADR's
    /// fictitious masses and the FEM stable step are built on it.
    pub fn row_abs_sum(&self, i: usize) -> [f64; D] {
        match self.kind[i] {
            NodeKind::Absent => [0.0; D],
            NodeKind::Fem => {
                let mut r = self.fem.row_abs_sum(i);
                if let Some(g) = &self.graded {
                    for d in 0..D {
                        r[d] += g.row_sum[i][d];
                    }
                }
                r
            }
            NodeKind::Pd => {
                let mut out = [0.0; D];
                for k in 0..self.bonds.stencil.len() {
                    if !self.bonds.state.intact(i, k) {
                        continue;
                    }
                    let (xi, inv) = (self.bonds.xi_at(i, k), self.bonds.inv_len_at(i, k));
                    let stiff = self.bonds.coef_at(i, k) * inv;
                    let n: [f64; D] = std::array::from_fn(|d| (xi[d] * inv).abs());
                    let n1: f64 = n.iter().sum();
                    for d in 0..D {
                        // diagonal block and the neighbour's block, each |k n_d n_e|
                        out[d] += 2.0 * stiff * n[d] * n1;
                    }
                }
                if let Some(dil) = &self.lps {
                    let r = dil.row_bound(&self.bonds, i);
                    for o in &mut out {
                        *o += r;
                    }
                }
                out
            }
        }
    }

    /// The stable explicit time step (docs/model.md §4).
    pub fn stable_time_step(&self) -> TimeStepReport {
        if let Some(ts) = self.stable_step {
            return ts;
        }
        self.stable_time_step_in(0..self.slots())
    }

    /// [`Self::stable_time_step`] over the nodes in `slots` only (a rank's own nodes,
    /// whose bonds and elements its part holds whole).
    pub fn stable_time_step_in(&self, slots: std::ops::Range<usize>) -> TimeStepReport {
        let m0 = self.node_mass();
        let mut pd = f64::INFINITY;
        let mut fem = f64::INFINITY;
        for i in self
            .nodes()
            .skip_while(|i| *i < slots.start)
            .take_while(|i| *i < slots.end)
        {
            let m = self.node_mass_at(i);
            match self.kind[i] {
                NodeKind::Pd => {
                    let s = self.bonds.stiffness_sum(i)
                        + self
                            .lps
                            .as_ref()
                            .map_or(0.0, |d| d.row_bound(&self.bonds, i));
                    if s > 0.0 {
                        pd = pd.min((2.0 * m / s).sqrt());
                    }
                }
                NodeKind::Fem => {
                    let r = self.row_abs_sum(i).into_iter().fold(0.0, f64::max);
                    if r > 0.0 {
                        fem = fem.min(2.0 / (r / m).sqrt());
                    }
                }
                NodeKind::Absent => {}
            }
        }
        // FEM nodes that may turn PD bring a PD point's limit with them: an interior
        // point's whole stencil, the stiffest a PD point gets.
        if self.can_switch() {
            let s: f64 = (0..self.bonds.stencil.len())
                .map(|k| self.bonds.coef[k] * self.bonds.inv_len[k])
                .sum();
            if s > 0.0 {
                pd = pd.min((2.0 * m0 / s).sqrt());
            }
        }
        TimeStepReport { pd, fem }
    }

    /// Damage φ per slot.
    pub fn damage(&self) -> Vec<f64> {
        // The kinds read in place: two per-slot masks built for each call were 2 bytes a
        // slot of the whole lattice written on every rank at every history row.
        let kind = &self.kind;
        self.bonds
            .damage(|j| kind[j] != NodeKind::Absent, |i| kind[i] == NodeKind::Pd)
    }

    /// The lattice's fracture energy against the continuum's, for the same s0: the
    /// energy of the bonds a straight crack cuts, summed over the real stencil with
    /// partial volumes and calibration ([`BondSystem::crack_energy_coefficient`]),
    /// over `G0/s0²` of docs/model.md §2. For cracks along a lattice axis, along the
    /// (face) diagonal, and averaged over orientations. 1 would be exact.
    pub fn fracture_energy_ratios(&self) -> FractureEnergyRatios {
        if let Some(dil) = &self.lps {
            return self.lps_fracture_energy_ratios(dil);
        }
        let continuum = crate::material::fracture_energy_coefficient(
            self.kernel,
            self.setting,
            self.material.youngs_modulus,
            self.horizon,
        );
        let mut axis = [0.0; D];
        axis[D - 1] = 1.0;
        let mut diagonal = [0.0; D];
        let r = std::f64::consts::FRAC_1_SQRT_2;
        if D == 1 {
            diagonal[0] = 1.0;
        } else {
            diagonal[0] = r;
            diagonal[1] = r;
        }
        FractureEnergyRatios {
            axis: self.bonds.crack_energy_coefficient(axis, self.volume) / continuum,
            diagonal: self.bonds.crack_energy_coefficient(diagonal, self.volume) / continuum,
            mean: self.bonds.crack_energy_coefficient_mean(self.volume) / continuum,
        }
    }

    /// [`Self::fracture_energy_ratios`] of an LPS model. The lattice is cut between two
    /// planes of points normal to the integer vector `a` (a lattice axis, or the first
    /// two axes' diagonal), `Δ/|a|` apart; a point `p + ½` planes from the crack has the
    /// crossing bonds `k` with `cell_k·a ≥ p + 1`, and with those at stretch 1 and all
    /// others at rest its energy density is `(B D²/2)(m_c/m₀)² + Σ_cross ¼ coef_k |ξ_k|/V`
    /// (the pair term with any calibration). Both faces' planes together give
    /// `G/s0² = 2 Σ_p W_p Δ/|a|`, the discrete form of
    /// [`crate::material::state_based::lps_fracture_energy_coefficient`]. The `mean`
    /// of an LPS model is the mean of the axis and diagonal values.
    fn lps_fracture_energy_ratios(&self, dil: &Dilatation<D>) -> FractureEnergyRatios {
        let m = &self.material;
        let continuum = crate::material::state_based::lps_fracture_energy_coefficient(
            self.kernel,
            self.setting,
            m.youngs_modulus,
            m.poisson_ratio,
            self.horizon,
        );
        let d = D as f64;
        let st = &self.bonds.stencil;
        let ratio = |a: [i32; D]| -> f64 {
            let norm = a.iter().map(|&x| (x * x) as f64).sum::<f64>().sqrt();
            let level: Vec<i32> = st
                .offsets
                .iter()
                .map(|o| (0..D).map(|e| o.cell[e] * a[e]).sum())
                .collect();
            let top = level.iter().copied().max().unwrap_or(0);
            let mut g = 0.0;
            let b = &self.bonds;
            for p in 0..top {
                // Perturbed points: each complete family's own bonds and weights (its
                // crossing set by the slots' planes), averaged over the families.
                if let Some(ir) = &b.irregular {
                    let mut sum = 0.0;
                    for &i in &ir.complete {
                        let (mut mc, mut pair) = (0.0, 0.0);
                        for k in (0..st.len()).filter(|&k| level[k] > p && b.state.intact(i, k)) {
                            let len = b.length_at(i, k);
                            mc +=
                                dil.theta_coef[k] * crate::pd::lps::force_weight(b, i, k) * len / d;
                            pair += 0.25 * b.coef_at(i, k) * len / self.volume;
                        }
                        let q = mc / dil.m0;
                        sum += 0.5 * dil.modulus * d * d * q * q + pair;
                    }
                    g += sum / ir.complete.len().max(1) as f64;
                    continue;
                }
                let (mut mc, mut pair) = (0.0, 0.0);
                for (k, o) in st.offsets.iter().enumerate() {
                    if level[k] > p {
                        mc += dil.theta_coef[k] * o.length / d;
                        pair += 0.25 * self.bonds.coef[k] * o.length / self.volume;
                    }
                }
                let q = mc / dil.m0;
                g += 0.5 * dil.modulus * d * d * q * q + pair;
            }
            2.0 * g * self.grid.spacing / norm / continuum
        };
        let mut axis = [0; D];
        axis[D - 1] = 1;
        let mut diagonal = [0; D];
        diagonal[0] = 1;
        if D > 1 {
            diagonal[1] = 1;
        }
        let (ax, dg) = (ratio(axis), ratio(diagonal));
        FractureEnergyRatios {
            axis: ax,
            diagonal: dg,
            mean: 0.5 * (ax + dg),
        }
    }

    /// Broken (node, offset) bonds: the bonds a PD point had to present neighbours at
    /// build time, and those an adaptive model's switches opened since, less those
    /// intact now.
    pub fn broken_bonds(&self, initial_intact: u64) -> u64 {
        let opened = self.adaptive.as_ref().map_or(0, |a| a.opened);
        (initial_intact + opened).saturating_sub(self.bonds.state.count_intact())
    }
}

/// Zeroes every axis of `f` at the slots `nodes`.
fn zero_at<const D: usize>(f: &mut [Vec<f64>; D], nodes: &[usize]) {
    for fd in f.iter_mut() {
        for &i in nodes {
            fd[i] = 0.0;
        }
    }
}
