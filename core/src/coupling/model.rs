//! Shared-node PD–FEM coupling (Galvanetto et al. 2016): PD points and FEM nodes on
//! one lattice, no overlap, no blending. Each node's internal force is computed by its
//! own method from the displacements of all its neighbours: bonds for PD points (FEM
//! nodes inside the horizon act as full-volume virtual PD points), elements for FEM
//! nodes.

use super::adaptive::{AdaptiveSpec, Adaptivity};
use crate::distributed::{Decomposition, Part};
use crate::error::InputError;
use crate::fem::FemSystem;
use crate::geometry::{PreCrack, Shape};
pub use crate::lattice::NodeKind;
use crate::lattice::{stencil::halo_width, Grid, Stencil};
use crate::material::state_based::{lps_poisson_range, Formulation};
use crate::material::{lps_critical_stretch, lps_moduli, micromodulus, Kernel, Material, Setting};
use crate::pd::{BondSystem, BondSystemSpec, Dilatation};

/// Largest horizon, in lattice spacings, a model may have.
pub const MAX_HORIZON_SPACINGS: f64 = 20.0;

/// A face of the body's bounding box, for the FEM layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BoundaryFace {
    /// Axis (0 = x, 1 = y, 2 = z).
    pub axis: usize,
    /// `false` for the lower face, `true` for the upper one.
    pub upper: bool,
}

impl BoundaryFace {
    /// All 2D faces of a `dim`-dimensional box.
    pub fn all(dim: usize) -> Vec<BoundaryFace> {
        (0..dim)
            .flat_map(|axis| [false, true].map(|upper| BoundaryFace { axis, upper }))
            .collect()
    }

    /// Parses `x-`, `x+`, `y-`, `y+`, `z-`, `z+`.
    pub fn parse(s: &str) -> Option<Self> {
        let mut c = s.chars();
        let axis = match c.next()? {
            'x' => 0,
            'y' => 1,
            'z' => 2,
            _ => return None,
        };
        let upper = match c.next()? {
            '-' => false,
            '+' => true,
            _ => return None,
        };
        c.next().is_none().then_some(BoundaryFace { axis, upper })
    }
}

/// Where the FEM nodes are.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FemLayout {
    /// Thickness of the FEM layer (m) along [`Self::faces`]: nodes whose centres lie
    /// closer than this to one of those bounding-box faces are FEM nodes. 0: no layer.
    pub layer: f64,
    /// Which bounding-box faces carry the layer.
    pub faces: Vec<BoundaryFace>,
    /// Further FEM regions.
    pub regions: Vec<Shape>,
}

/// Everything a model is built from.
#[derive(Clone, Debug)]
pub struct ModelSpec {
    /// The body.
    pub body: Shape,
    /// Lattice spacing Δ (m).
    pub spacing: f64,
    /// Horizon δ (m).
    pub horizon: f64,
    /// Material.
    pub material: Material,
    /// Micromodulus kernel.
    pub kernel: Kernel,
    /// Kinematic setting (also fixes the dimension).
    pub setting: Setting,
    /// FEM layout.
    pub fem: FemLayout,
    /// Pre-cracks.
    pub cracks: Vec<PreCrack>,
    /// Regions whose bonds never fail (a bond with an end inside cannot break).
    pub no_fail: Vec<Shape>,
    /// Scale c0 so that the lattice sum of the strain energy density under uniform
    /// expansion equals the classical value at a point with a complete horizon.
    pub calibrate: bool,
    /// Apply the energy-method surface correction of Madenci & Oterkus (2014) to the
    /// bonds (for pure-PD models, whose boundary points miss part of their horizon).
    pub surface_correction: bool,
    /// Bond-based or state-based (LPS) PD points.
    pub formulation: Formulation,
    /// Adaptive coupling: start FEM outside [`AdaptiveSpec::initial_pd`] and switch to
    /// PD where a crack is coming (`None`: the layout stays as built).
    pub adaptive: Option<AdaptiveSpec>,
    /// Graded FEM away from the PD zone (`None`: every element is one cell).
    pub coarsen: Option<Coarsening>,
}

/// Graded FEM: how coarse the elements away from the PD zone may get.
#[derive(Clone, Debug, PartialEq)]
pub struct Coarsening {
    /// Coarsest element level: 2^level cells a side.
    pub max_level: u8,
    /// Regions that stay fine (the node sets that carry loads, supports, observers).
    pub keep_fine: Vec<Shape>,
}

/// The stable time step of a model (s), and where it comes from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TimeStepReport {
    /// PD limit, Silling & Askari (2005): min over PD points of `√(2m / Σ_k coef_k/|ξ_k|)`.
    pub pd: f64,
    /// FEM limit: `2/ω_max` with ω_max² bounded by the row sums of |K| over the lumped
    /// mass (Gershgorin), min over FEM nodes.
    pub fem: f64,
}

impl TimeStepReport {
    /// The smaller of the two limits.
    pub fn limit(&self) -> f64 {
        self.pd.min(self.fem)
    }
}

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
}

impl<const D: usize> Model<D> {
    /// Builds the model, or says which input is wrong.
    pub fn build(spec: &ModelSpec) -> Result<Self, InputError> {
        Self::build_with(spec, None).map(|(m, _)| m)
    }

    /// Rank `rank`'s part of the model of a run split across `ranks` processes
    /// (crate::distributed): the node kinds of the whole lattice (a byte a slot, which
    /// the split is computed from), and the bonds, critical stretches, surface factors
    /// and elements of the slots the rank reads in a step and those their derived data
    /// reads ([`Decomposition::held`]) only. Every other per-slot array is allocated
    /// but never written, so the memory it takes is the part's. The part sweeps the
    /// same bits there as the whole model; what it cannot know alone, the stable time
    /// step, the caller reduces over the ranks. Adaptive coupling, graded FEM and LPS
    /// are refused, as on several ranks anyway.
    pub fn build_part(
        spec: &ModelSpec,
        rank: usize,
        ranks: usize,
    ) -> Result<(Self, Part), InputError> {
        let (model, part) = Self::build_with(spec, Some((rank, ranks, 1)))?;
        Ok((model, part.expect("a split build returns its part")))
    }

    /// Rank `rank`'s part of the model in a pencil split across `ranks` processes,
    /// every plane's rows cut into `pieces` (crate::distributed::PencilCuts): as
    /// [`Self::build_part`], the part holding its own rows of its block's slabs and
    /// the rows one bond reach around them (and the margins their derived data reads,
    /// along both cut axes).
    pub fn build_pencil_part(
        spec: &ModelSpec,
        rank: usize,
        ranks: usize,
        pieces: usize,
    ) -> Result<(Self, Part), InputError> {
        let (model, part) = Self::build_with(spec, Some((rank, ranks, pieces.max(1))))?;
        Ok((model, part.expect("a split build returns its part")))
    }

    fn build_with(
        spec: &ModelSpec,
        split: Option<(usize, usize, usize)>,
    ) -> Result<(Self, Option<Part>), InputError> {
        check_spec::<D>(spec)?;
        let m = &spec.material;
        let lps = spec.formulation == Formulation::Lps;
        let (lo, hi) = spec.body.bounds(D).ok_or_else(|| {
            InputError::new(
                "geometry.body",
                "the body is unbounded",
                "start the body from a box, ball or polygon",
            )
        })?;
        let lo: [f64; D] = std::array::from_fn(|d| lo[d]);
        let hi: [f64; D] = std::array::from_fn(|d| hi[d]);
        let dx = spec.spacing;
        check_lattice_fits(spec, &lo, &hi)?;
        let grid = Grid::over_box(lo, hi, dx, halo_width(spec.horizon, dx));
        let slots = grid.slots();
        let tol = 1e-9 * dx;
        let (mut kind, no_fail) = classify(spec, &grid, (&lo, &hi), tol);
        if kind.iter().all(|k| *k == NodeKind::Absent) {
            return Err(InputError::new(
                "geometry.body",
                "the body holds no lattice node",
                "make the body larger than the spacing, or the spacing smaller",
            ));
        }
        check_cracks::<D>(spec)?;
        let adaptivity = spec
            .adaptive
            .as_ref()
            .map(|a| initial_adaptive_layout(a, &grid, &mut kind, &no_fail, &spec.cracks, tol));
        let graded = spec
            .coarsen
            .as_ref()
            .map(|c| graded_mesh(spec, c, &grid, &mut kind, tol));
        let stencil = Stencil::new(&grid, spec.horizon, spec.kernel);
        // A rank of a split run builds the slots it holds only.
        let split = match split {
            None => None,
            Some(at) => Some(split_part(spec, (&grid, &stencil), &kind, lps, at)?),
        };
        let held = split.as_ref().map(|(_, h)| h.clone());
        let [present, is_pd, is_fem] = held_flags(&kind, held.as_deref(), slots);
        // A pencil holds only some rows of the sweep's groups, which the sweep cuts
        // into blocks by the whole lattice's PD points (crate::pd::force).
        let sweep_pd = split.as_ref().filter(|(p, _)| p.dec.is_pencils()).map(|_| {
            kind.iter()
                .map(|k| *k == NodeKind::Pd)
                .collect::<Vec<bool>>()
        });
        let volume = spec.setting.cell_volume(dx);
        let (c_table, s0, calibration) = constants(spec, &stencil, volume);
        let c0 = c_table;
        let bonds = BondSystem::new(BondSystemSpec {
            grid: &grid,
            stencil,
            present: &present,
            is_pd: &is_pd,
            no_fail: &no_fail,
            c0,
            volume,
            critical_stretch: s0,
            cracks: &[],
            held: held.clone(),
            sweep_pd: sweep_pd.as_deref(),
        });
        let fem = FemSystem::new(
            &grid,
            spec.setting,
            m.youngs_modulus,
            m.poisson_ratio,
            &present,
            &is_fem,
        );
        let mut bonds = bonds;
        let s0 = scale_bonds(&mut bonds, spec, calibration, (volume, s0));
        let mut model = Self {
            grid,
            setting: spec.setting,
            material: *m,
            kernel: spec.kernel,
            horizon: spec.horizon,
            kind,
            volume,
            c0,
            calibration,
            critical_stretch: s0,
            bonds,
            fem,
            no_fail,
            formulation: spec.formulation,
            lps: None,
            adaptive: adaptivity,
            graded,
            stable_step: None,
            pre_crack_cuts: Vec::new(),
        };
        // Bonds at an FEM region never fail: an FEM node, and a PD point that is a
        // corner of an FEM element, keep every bond. A PD corner feels no element force
        // (elements act on their FEM nodes only), so a corner that lost its bonds would
        // move freely while its elements drag their FEM nodes after it: a one-way
        // coupling that pumps energy without bound. Cracks therefore stop one horizon
        // short of an FEM region, which they could not cross anyway (docs/model.md §3).
        model.set_critical_stretches();
        // The energy method's per-point, per-axis factors, from the families before the
        // pre-cracks are cut: crack faces are not surfaces to correct.
        let lps_surface = (lps && spec.surface_correction).then(|| {
            let b = lps_moduli(spec.setting, m.youngs_modulus, m.poisson_ratio);
            let modulus = reference_modulus(spec.setting, m.youngs_modulus, m.poisson_ratio);
            crate::pd::lps::surface_factors(&model.bonds, b, modulus, volume)
        });
        if spec.surface_correction && !lps {
            let modulus = reference_modulus(spec.setting, m.youngs_modulus, m.poisson_ratio);
            model.bonds.apply_surface_correction(model.volume, modulus);
        }
        model.apply_cracks(&spec.cracks, held.is_none())?;
        if model.adaptive.is_some() {
            let pd = model.counts().0;
            model.note_intact();
            let unknowns = model.counts();
            if let Some(ad) = model.adaptive.as_mut() {
                ad.cracks = spec.cracks.clone();
                ad.initial_pd = pd;
                ad.unknowns_initial = unknowns.0 + unknowns.1;
            }
        }
        if lps {
            let b = lps_moduli(spec.setting, m.youngs_modulus, m.poisson_ratio);
            let dil = Dilatation::new(
                &model.bonds,
                model.fem.element.centre_trace(),
                &is_fem,
                b.dilatation,
                volume,
            );
            // The pair term's 1/m_i + 1/m_j, on the micromodulus's 2/m₀: a point that
            // misses part of its horizon (free surfaces, pre-cracks) has m_i < m₀.
            model.bonds.pair_factor = Some(dil.inv_m.iter().map(|im| 0.5 * dil.m0 * im).collect());
            if let Some(g) = &lps_surface {
                model.bonds.bond_scale = Some(model.bonds.surface_bond_factors(g));
            }
            model.lps = Some(dil);
        }
        let part = split.map(|(p, _)| {
            model.restrict_to(&p);
            p
        });
        Ok((model, part))
    }

    /// Cuts the pre-cracks, refusing any that would cut a bond to an FEM node or pass
    /// through an FEM element: FEM elements never fail, so such a crack is a model error.
    /// `whole`: the model holds every slot, so a crack that cuts none of its bonds cuts
    /// none at all (a rank's part may simply not reach it).
    fn apply_cracks(&mut self, cracks: &[PreCrack], whole: bool) -> Result<(), InputError> {
        for (n, c) in cracks.iter().enumerate() {
            let mut cut = self.bonds.cut_listed(&self.grid, std::slice::from_ref(c));
            self.pre_crack_cuts.push(cut.len());
            if cut.is_empty() && whole {
                return Err(InputError::new(
                    format!("crack[{n}]"),
                    "the pre-crack cuts no bond: it lies outside the body or between no two nodes",
                    "check its coordinates against the body (m)",
                ));
            }
            // In lattice order, so that the node named is the first one, as before.
            cut.sort_unstable();
            for (i, k) in cut {
                let j = (i as isize + self.bonds.stencil.offsets[k].delta) as usize;
                if self.kind[j] == NodeKind::Fem {
                    return Err(self.crack_through_fem(n, j));
                }
            }
            for p in c.sample_points(0.25 * self.grid.spacing) {
                if let Some(j) = self.fem_node_near(&p) {
                    return Err(self.crack_through_fem(n, j));
                }
            }
        }
        Ok(())
    }

    fn crack_through_fem(&self, n: usize, j: usize) -> InputError {
        let x = self.grid.position(j);
        InputError::new(
            format!("crack[{n}]"),
            format!("the pre-crack passes through the FEM region (FEM node at {x:?} m); FEM elements never fail"),
            "shorten the crack, or make that region PD (thinner FEM layer, other faces, or remove the FEM region)",
        )
    }

    /// An FEM node within Δ/2 (max-norm) of `p`, if an element there joins FEM nodes only.
    fn fem_node_near(&self, p: &[f64]) -> Option<usize> {
        let dx = self.grid.spacing;
        let c: [f64; D] = std::array::from_fn(|d| (p[d] - self.grid.origin[d]) / dx - 0.5);
        let base: [isize; D] =
            std::array::from_fn(|d| c[d].floor() as isize + self.grid.pad as isize);
        if (0..D).any(|d| base[d] < 0 || base[d] as usize + 1 >= self.grid.dims[d]) {
            return None;
        }
        let b = self.grid.slot(std::array::from_fn(|d| base[d] as usize));
        if !self.fem.has_element[b] {
            return None;
        }
        let all_fem = self
            .fem
            .corner_delta
            .iter()
            .all(|&dd| self.kind[(b as isize + dd) as usize] == NodeKind::Fem);
        all_fem.then_some(b)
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
                broken + self.bonds.set_forces_lps(u, f, dil.last(), &dil.force_coef)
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
                let y: [f64; D] = std::array::from_fn(|d| o.xi[d] + (u[d][j] - u[d][i]));
                let r = y.iter().map(|v| v * v).sum::<f64>().sqrt();
                let g = self
                    .bonds
                    .bond_scale
                    .as_ref()
                    .map_or(1.0, |s| s[k * self.slots() + i]);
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
                for (k, o) in self.bonds.stencil.offsets.iter().enumerate() {
                    if !self.bonds.state.intact(i, k) {
                        continue;
                    }
                    let stiff = self.bonds.coef_at(i, k) * self.bonds.inv_len[k];
                    let n: [f64; D] =
                        std::array::from_fn(|d| (o.xi[d] * self.bonds.inv_len[k]).abs());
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
            for p in 0..top {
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

/// [`Model::fracture_energy_ratios`]: the lattice's fracture energy over G0 at the
/// same s0 (–).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FractureEnergyRatios {
    /// A crack along a lattice axis (normal along the last axis).
    pub axis: f64,
    /// A crack along the diagonal of the first two axes.
    pub diagonal: f64,
    /// Averaged over crack orientations.
    pub mean: f64,
}

/// `C_dddd` (Pa): the stress along an axis per unit uniaxial strain along it.
fn reference_modulus(setting: Setting, e: f64, nu: f64) -> f64 {
    match setting {
        Setting::Bar { .. } => e,
        Setting::PlaneStress { .. } => e / (1.0 - nu * nu),
        Setting::PlaneStrain { .. } | Setting::Solid => {
            e * (1.0 - nu) / ((1.0 + nu) * (1.0 - 2.0 * nu))
        }
    }
}

fn check_positive(key: &str, v: f64, hint: &str) -> Result<(), InputError> {
    if v > 0.0 && v.is_finite() {
        Ok(())
    } else {
        Err(InputError::new(
            key,
            format!("must be a positive number, got {v}"),
            hint,
        ))
    }
}

fn is_axis_offset(cell: &[i32]) -> bool {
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
    w: impl Fn(&crate::lattice::Offset<D>) -> f64,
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
    let w =
        |o: &crate::lattice::Offset<D>| o.shape * o.volume_factor * volume * o.length * o.length;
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

/// The starting layout of an adaptive model: nodes that `[fem]` left PD become
/// switchable FEM nodes, except inside the initial PD regions and within the margin of
/// a pre-crack (whose bonds must exist from the start). Nodes in a no-fail region
/// become FEM nodes for good: their bonds could never break, so PD there would cost
/// without changing anything a crack can do.
fn initial_adaptive_layout<const D: usize>(
    spec: &AdaptiveSpec,
    grid: &Grid<D>,
    kind: &mut [NodeKind],
    no_fail: &[bool],
    cracks: &[PreCrack],
    tol: f64,
) -> Adaptivity<D> {
    let mut switchable = vec![false; kind.len()];
    for (i, k) in kind.iter_mut().enumerate() {
        if *k == NodeKind::Pd {
            let x = grid.position(i);
            if !spec.initial_pd.iter().any(|r| r.contains(&x, tol)) {
                *k = NodeKind::Fem;
                switchable[i] = !no_fail[i];
            }
        }
    }
    let mut ad = Adaptivity::new(spec, grid.spacing, switchable);
    let dx = grid.spacing;
    for c in cracks {
        for p in c.sample_points(0.25 * dx) {
            let m: Option<[usize; D]> = (0..D)
                .map(|d| {
                    let v = ((p[d] - grid.origin[d]) / dx - 0.5).round() as i64 + grid.pad as i64;
                    (v >= 0 && (v as usize) < grid.dims[d]).then_some(v as usize)
                })
                .collect::<Option<Vec<_>>>()
                .map(|v| std::array::from_fn(|d| v[d]));
            let Some(m) = m else { continue };
            for j in ad.around(grid, grid.slot(m)) {
                if ad.switchable[j] {
                    ad.switchable[j] = false;
                    kind[j] = NodeKind::Pd;
                }
            }
        }
    }
    ad
}

/// Zeroes every axis of `f` at the slots `nodes`.
fn zero_at<const D: usize>(f: &mut [Vec<f64>; D], nodes: &[usize]) {
    for fd in f.iter_mut() {
        for &i in nodes {
            fd[i] = 0.0;
        }
    }
}

/// The model's own inputs, before anything is allocated: the material, the lattice,
/// the formulation's Poisson ratio, the fracture parameter, the setting and the body.
fn check_spec<const D: usize>(spec: &ModelSpec) -> Result<(), InputError> {
    let dim = spec.setting.dim();
    if dim != D {
        return Err(InputError::new(
            "setting",
            format!("setting is {dim}D, lattice is {D}D"),
            "internal dispatch error",
        ));
    }
    let m = &spec.material;
    check_positive(
        "material.youngs_modulus",
        m.youngs_modulus,
        "Young's modulus in Pa, e.g. 200e9 for steel",
    )?;
    check_positive(
        "material.density",
        m.density,
        "mass density in kg/m^3, e.g. 7850 for steel",
    )?;
    check_positive("lattice.spacing", spec.spacing, "the lattice spacing in m")?;
    if !(spec.horizon >= spec.spacing) {
        return Err(InputError::new(
            "lattice.horizon",
            format!(
                "horizon {} m is smaller than the spacing {} m",
                spec.horizon, spec.spacing
            ),
            "use a horizon of about 3 spacings (horizon = 3 in units of the spacing)",
        ));
    }
    if spec.horizon > MAX_HORIZON_SPACINGS * spec.spacing {
        return Err(InputError::new(
            "lattice.horizon",
            format!("a horizon of {:.3e} spacings is too large (at most {MAX_HORIZON_SPACINGS}: the stencil grows as its square or cube)", spec.horizon / spec.spacing),
            "δ = 3Δ is the usual choice; refine the spacing instead of widening the horizon",
        ));
    }
    let lps = spec.formulation == Formulation::Lps;
    if lps {
        if let Setting::Bar { .. } = spec.setting {
            return Err(InputError::new(
                "model.formulation",
                "the state-based (LPS) formulation needs a 2D or 3D setting",
                "use formulation = \"bond-based\" in 1D: a bond-based bar is exact for any Poisson ratio",
            ));
        }
        let (lo, hi) = lps_poisson_range(spec.setting);
        if !(m.poisson_ratio > lo && m.poisson_ratio < hi) {
            return Err(InputError::new(
                "material.poisson_ratio",
                format!(
                    "the LPS in {} takes {lo} < nu < {hi}, not {}",
                    spec.setting.name(),
                    m.poisson_ratio
                ),
                "give the material's Poisson ratio, e.g. 0.3 for steel, 0.2 for concrete",
            ));
        }
        if let crate::material::Fracture::LatticeEnergyReleaseRate(_) = m.fracture {
            return Err(InputError::new(
                "material.s0_calibration",
                "the lattice s0 is derived for bond-based models only",
                "leave it out with formulation = \"lps\" (its s0 comes from the LPS continuum integral, docs/model.md §8)",
            ));
        }
    } else if let Some(nu) = spec.setting.poisson_ratio() {
        if (m.poisson_ratio - nu).abs() > 1e-6 {
            return Err(InputError::new(
                "material.poisson_ratio",
                format!("bond-based PD in {} represents only nu = {:.6}, not {}", spec.setting.name(), nu, m.poisson_ratio),
                format!("set poisson_ratio = {nu:.6} (plane stress: 1/3; plane strain and 3D: 1/4), or model.formulation = \"lps\" for any Poisson ratio"),
            ));
        }
    }
    match m.fracture {
        crate::material::Fracture::EnergyReleaseRate(g)
        | crate::material::Fracture::LatticeEnergyReleaseRate(g)
            if !(g > 0.0) =>
        {
            return Err(InputError::new(
                "material.energy_release_rate",
                "must be > 0 (J/m^2)",
                "e.g. 350 for PMMA",
            ));
        }
        crate::material::Fracture::CriticalStretch(s) if !(s > 0.0) => {
            return Err(InputError::new(
                "material.critical_stretch",
                "must be > 0",
                "e.g. 0.02",
            ));
        }
        _ => {}
    }
    match spec.setting {
        Setting::Bar { area } => {
            check_positive("model.area", area, "the bar's cross-section in m^2")?
        }
        Setting::PlaneStress { thickness } | Setting::PlaneStrain { thickness } => {
            check_positive("model.thickness", thickness, "the plate thickness in m")?
        }
        Setting::Solid => {}
    }
    spec.body
        .check(D)
        .map_err(|e| InputError::new("geometry.body", e, "see docs/case-format.md, [geometry]"))?;
    Ok(())
}

/// Refuses before allocating: the lattice's own arrays (24 bytes a slot of flags,
/// critical stretch and element data, one bit a stencil offset) must fit in the memory
/// the machine has; the solver's share is checked later, from the model.
fn check_lattice_fits<const D: usize>(
    spec: &ModelSpec,
    lo: &[f64; D],
    hi: &[f64; D],
) -> Result<(), InputError> {
    let dx = spec.spacing;
    let pad = halo_width(spec.horizon, dx) as f64;
    let slots_f: f64 = (0..D).map(|d| (hi[d] - lo[d]) / dx + 2.0 * pad).product();
    let offsets_f = (2.0 * pad + 1.0).powi(D as i32);
    let need = slots_f * (24.0 + offsets_f / 8.0);
    let avail = crate::memory::available_memory().unwrap_or(f64::INFINITY);
    if !(need <= 0.9 * avail) || slots_f > 1e15 {
        return Err(InputError::new(
            "lattice.spacing",
            format!(
                "{slots_f:.3e} lattice slots need about {:.1} GiB for the lattice alone, and this machine has {:.1} GiB available",
                need / 1073741824.0,
                avail / 1073741824.0
            ),
            "use a larger spacing (memory falls as spacing^-dimension), or a smaller body",
        ));
    }
    Ok(())
}

/// Each slot's kind (PD, FEM or outside the body) and whether its bonds never fail.
fn classify<const D: usize>(
    spec: &ModelSpec,
    grid: &Grid<D>,
    (lo, hi): (&[f64; D], &[f64; D]),
    tol: f64,
) -> (Vec<NodeKind>, Vec<bool>) {
    let slots = grid.slots();
    let mut kind = vec![NodeKind::Absent; slots];
    let mut no_fail = vec![false; slots];
    for (i, k) in kind.iter_mut().enumerate() {
        if grid.in_halo(i) {
            continue;
        }
        let x = grid.position(i);
        if !spec.body.contains(&x, tol) {
            continue;
        }
        let in_layer = spec.fem.layer > 0.0
            && spec.fem.faces.iter().any(|f| {
                let dist = if f.upper {
                    hi[f.axis] - x[f.axis]
                } else {
                    x[f.axis] - lo[f.axis]
                };
                dist < spec.fem.layer - tol
            });
        let in_region = spec.fem.regions.iter().any(|r| r.contains(&x, tol));
        *k = if in_layer || in_region {
            NodeKind::Fem
        } else {
            NodeKind::Pd
        };
        // Written where true only: a page of `false` is never touched (a rank of a
        // split run holds only its part of every per-slot array).
        if spec.no_fail.iter().any(|r| r.contains(&x, tol)) {
            no_fail[i] = true;
        }
    }
    (kind, no_fail)
}

/// Every pre-crack is well formed and of the model's dimension.
fn check_cracks<const D: usize>(spec: &ModelSpec) -> Result<(), InputError> {
    for (n, c) in spec.cracks.iter().enumerate() {
        c.check().map_err(|e| {
            InputError::new(
                format!("crack[{n}]"),
                e,
                "see docs/case-format.md, [[crack]]",
            )
        })?;
        if c.dim() != D {
            return Err(InputError::new(
                format!("crack[{n}]"),
                format!("a {}D crack in a {D}D model", c.dim()),
                "2D models take segments (a, b); 3D models planar polygons; 1D models points",
            ));
        }
    }
    Ok(())
}

/// The graded FEM mesh away from the PD zone; the slots its coarse elements cover
/// leave the model (their kind becomes `Absent`).
fn graded_mesh<const D: usize>(
    spec: &ModelSpec,
    c: &Coarsening,
    grid: &Grid<D>,
    kind: &mut [NodeKind],
    tol: f64,
) -> crate::fem::GradedMesh<D> {
    let (dx, slots, m) = (spec.spacing, grid.slots(), &spec.material);
    let reach = halo_width(spec.horizon, dx);
    let margin = spec.adaptive.as_ref().map_or(0.0, |a| a.margin);
    // Fine around every PD point: its horizon, the margin that may switch,
    // and two cells more.
    let band = (margin / dx).ceil() as usize + reach + 2;
    let in_body: Vec<bool> = kind.iter().map(|k| *k != NodeKind::Absent).collect();
    let keep: Vec<bool> = (0..slots)
        .map(|i| {
            in_body[i] && {
                let x = grid.position(i);
                c.keep_fine.iter().any(|r| r.contains(&x, tol))
            }
        })
        .collect();
    let fine: Vec<bool> = kind.iter().map(|k| *k == NodeKind::Pd).collect();
    let mesh = crate::fem::GradedMesh::build(
        grid,
        spec.setting,
        m.youngs_modulus,
        m.poisson_ratio,
        in_body,
        &fine,
        keep,
        c.max_level,
        band,
    );
    for (k, &cov) in kind.iter_mut().zip(&mesh.covered) {
        if cov {
            *k = NodeKind::Absent;
        }
    }
    mesh
}

/// The part of rank `rank` of `ranks` (in `pieces` pencils a plane, or slabs) and the
/// slot runs it holds: its own slots and the margins its sweeps read.
fn split_part<const D: usize>(
    spec: &ModelSpec,
    (grid, stencil): (&Grid<D>, &Stencil<D>),
    kind: &[NodeKind],
    lps: bool,
    (rank, ranks, pieces): (usize, usize, usize),
) -> Result<(Part, Vec<std::ops::Range<usize>>), InputError> {
    let (adaptive, graded) = (spec.adaptive.is_some(), spec.coarsen.is_some());
    if let Some(e) = crate::distributed::unsupported(adaptive, graded, lps, ranks) {
        return Err(e);
    }
    let layout = crate::pd::force::layout_of(grid, stencil);
    let dec = if pieces > 1 {
        let y_reach = crate::distributed::y_reach(stencil);
        Decomposition::pencils_of_kinds(grid, kind, layout, ranks, pieces, y_reach)?
    } else {
        Decomposition::of_kinds(grid, kind, layout, ranks)?
    };
    // A PD corner's critical stretch reads the elements one cell on; a
    // bond's surface factor reads its partner's (one reach on), whose
    // family reaches one further. A pencil widens its rows alike.
    let fem = kind.contains(&NodeKind::Fem);
    let y_reach = dec.pencils.as_ref().map_or(0, |p| p.reach);
    let (margin, margin_rows) = match (spec.surface_correction, fem) {
        (true, _) => (2 * dec.reach, 2 * y_reach),
        (false, true) => (dec.reach, 1),
        (false, false) => (0, 0),
    };
    let held = dec.held_runs(rank, margin, margin_rows);
    Ok((Part::new(dec, rank), held))
}

/// The micromodulus table, the critical stretch and the calibration factors (axis
/// and diagonal bonds) of `spec`'s material on `stencil`.
fn constants<const D: usize>(
    spec: &ModelSpec,
    stencil: &Stencil<D>,
    volume: f64,
) -> (f64, f64, [f64; 2]) {
    let (m, lps) = (&spec.material, spec.formulation == Formulation::Lps);
    let c_table = micromodulus(spec.kernel, spec.setting, m.youngs_modulus, spec.horizon);
    let s0 = match (lps, m.fracture) {
        (true, crate::material::Fracture::EnergyReleaseRate(g0)) => lps_critical_stretch(
            spec.kernel,
            spec.setting,
            m.youngs_modulus,
            m.poisson_ratio,
            spec.horizon,
            g0,
        ),
        _ => m.critical_stretch(spec.kernel, spec.setting, spec.horizon),
    };
    let calibration = if lps {
        if spec.calibrate {
            lps_calibration(stencil, volume)
        } else {
            [1.0, 1.0]
        }
    } else if spec.calibrate {
        lattice_calibration(stencil, c_table, volume, spec.setting, m.youngs_modulus)
    } else {
        [1.0, 1.0]
    };
    (c_table, s0, calibration)
}

/// Per slot: present, PD, FEM. Zeros, written in the held slots only (`None`: all).
fn held_flags(
    kind: &[NodeKind],
    held: Option<&[std::ops::Range<usize>]>,
    slots: usize,
) -> [Vec<bool>; 3] {
    let (mut present, mut is_pd, mut is_fem) =
        (vec![false; slots], vec![false; slots], vec![false; slots]);
    let all = 0..slots;
    for i in held
        .unwrap_or(std::slice::from_ref(&all))
        .iter()
        .cloned()
        .flatten()
    {
        present[i] = kind[i] != NodeKind::Absent;
        is_pd[i] = kind[i] == NodeKind::Pd;
        is_fem[i] = kind[i] == NodeKind::Fem;
    }
    [present, is_pd, is_fem]
}

/// Sets the bond coefficients of `spec`'s formulation (the LPS pair term as a bond:
/// micromodulus 4bω|ξ|/m₀) with the calibration factors, and returns the critical
/// stretch: `s0`, or with `s0_calibration` the lattice's own, from G0 = s0² × (the
/// orientation average of the energy per unit area of the bonds a crack cuts at
/// stretch 1), which it writes into the held bonds.
fn scale_bonds<const D: usize>(
    bonds: &mut BondSystem<D>,
    spec: &ModelSpec,
    calibration: [f64; 2],
    (volume, s0): (f64, f64),
) -> f64 {
    let (m, lps) = (&spec.material, spec.formulation == Formulation::Lps);
    if lps {
        // The LPS pair term as a bond-based bond: micromodulus 4bω|ξ|/m₀ (pd::lps).
        let b = lps_moduli(spec.setting, m.youngs_modulus, m.poisson_ratio).pair;
        let m0 = weighted_volume(&bonds.stencil, volume);
        for (c, o) in bonds.coef.iter_mut().zip(&bonds.stencil.offsets) {
            *c = 4.0 * b * o.shape * o.volume_factor * volume * volume * o.length / m0;
        }
    }
    for (k, o) in bonds.stencil.offsets.iter().enumerate() {
        bonds.coef[k] *= if is_axis_offset(&o.cell) {
            calibration[0]
        } else {
            calibration[1]
        };
    }
    match m.fracture {
        crate::material::Fracture::LatticeEnergyReleaseRate(g0) => {
            let s0 = (g0 / bonds.crack_energy_coefficient_mean(volume)).sqrt();
            for h in bonds.held_runs.clone() {
                for s in bonds.s_crit[h].iter_mut().filter(|s| s.is_finite()) {
                    *s = s0;
                }
            }
            s0
        }
        _ => s0,
    }
}
