//! Building a coupled model from its ModelSpec: the checks of the input, the node
//! kinds, the bonds and elements, pre-cracks, calibration, and the part of one rank.

use super::adaptive::{AdaptiveSpec, Adaptivity};
use super::spec::{Coarsening, ModelSpec, MAX_HORIZON_SPACINGS};
use super::Model;
use crate::distributed::{Decomposition, Part};
use crate::error::InputError;
use crate::fem::FemSystem;
use crate::geometry::PreCrack;
use crate::lattice::{stencil::halo_width, Grid, NodeKind, Stencil};
use crate::material::state_based::{lps_poisson_range, Formulation};
use crate::material::{lps_critical_stretch, lps_moduli, micromodulus, Setting};
use crate::pd::calibration::{
    is_axis_offset, lattice_calibration, lps_calibration, weighted_volume,
};
use crate::pd::irregular::MomentSet;
use crate::pd::{BondSystem, BondSystemSpec, Dilatation};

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
        let max_offset = spec.arrangement.max_offset(dx);
        check_one_process(spec, split.is_some())?;
        // A perturbed arrangement's candidate bonds reach twice its offset farther.
        let grid = Grid::over_box(lo, hi, dx, halo_width(spec.horizon + 2.0 * max_offset, dx));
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
        let stencil = Stencil::with_margin(&grid, spec.horizon, spec.kernel, max_offset);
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
        if spec.arrangement.is_irregular() {
            perturb(
                &mut bonds,
                spec,
                (&grid, &fem),
                (&kind, &present),
                (c0, volume),
            )?;
        }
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
            arrangement: spec.arrangement,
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
        // (Perturbed points take theirs before their moment correction: `perturb`.)
        if spec.surface_correction && !lps && !spec.arrangement.is_irregular() {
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

    /// Whether the nodes nearest the points of crack `c` are FEM nodes.
    fn crack_among_fem_nodes(&self, c: &PreCrack) -> bool {
        let g = &self.grid;
        let dx = g.spacing;
        c.sample_points(0.25 * dx).iter().any(|p| {
            let m: Option<Vec<usize>> = (0..D)
                .map(|d| {
                    let v = ((p[d] - g.origin[d]) / dx - 0.5).round() as i64 + g.pad as i64;
                    (v >= 0 && (v as usize) < g.dims[d]).then_some(v as usize)
                })
                .collect();
            m.is_some_and(|m| self.kind[g.slot(std::array::from_fn(|d| m[d]))] == NodeKind::Fem)
        })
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
                if self.crack_among_fem_nodes(c) {
                    return Err(InputError::new(
                        format!("crack[{n}]"),
                        "the pre-crack lies in the FEM region (fem.regions or fem.layer), where there are no bonds to cut",
                        "a pre-crack must run through PD points: move it, or shrink the FEM region away from it",
                    ));
                }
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

pub(crate) fn check_positive(key: &str, v: f64, hint: &str) -> Result<(), InputError> {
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
    // A perturbed point's bonds reach its neighbours' offsets farther.
    let reach = halo_width(spec.horizon + 2.0 * spec.arrangement.max_offset(dx), dx);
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

/// A perturbed arrangement runs on one process only: its moment correction is one
/// solve over the whole body.
fn check_one_process(spec: &ModelSpec, split: bool) -> Result<(), InputError> {
    if spec.arrangement.is_irregular() && split {
        return Err(InputError::new(
            "lattice.arrangement",
            "a perturbed arrangement runs on one process only (its moment correction is one solve over the whole body)",
            "run on one rank, or use lattice.arrangement = \"regular\"",
        ));
    }
    Ok(())
}

/// Moves the PD points of a perturbed arrangement off their cell centres and corrects
/// their bonds' moments (pd::irregular); FEM nodes stay where their elements need them.
fn perturb<const D: usize>(
    bonds: &mut BondSystem<D>,
    spec: &ModelSpec,
    (grid, fem): (&Grid<D>, &FemSystem<D>),
    (kind, present): (&[NodeKind], &[bool]),
    (c0, volume): (f64, f64),
) -> Result<(), InputError> {
    let slots = grid.slots();
    // A PD point that is an element's corner stays at its centre too: the element
    // interpolates between cell centres, and a corner moved off one would feel an
    // affine field as a bent one (its FEM nodes would get a force in a uniform strain).
    let mut corner = vec![false; slots];
    for b in (0..slots).filter(|&b| fem.has_element[b]) {
        for &dd in &fem.corner_delta {
            corner[(b as isize + dd) as usize] = true;
        }
    }
    let mut shift: [Vec<f64>; D] = std::array::from_fn(|_| vec![0.0; slots]);
    for (i, k) in kind.iter().enumerate() {
        if *k != NodeKind::Pd || corner[i] {
            continue;
        }
        let m = grid.multi_index(i);
        let cell: [usize; D] = std::array::from_fn(|d| m[d] - grid.pad);
        let p = spec.arrangement.offset(cell, grid.cells, grid.spacing);
        for d in 0..D {
            shift[d][i] = p[d];
        }
    }
    let lps = spec.formulation == Formulation::Lps;
    bonds.make_irregular(
        spec.kernel,
        (c0, volume, grid.spacing),
        shift,
        (present, lps),
    );
    if spec.surface_correction {
        bonds.correct_surface(spec.kernel);
    }
    // The LPS dilatation's weights first, from the uncorrected ones; then the pair's.
    let sets: &[MomentSet] = if lps {
        &[MomentSet::LpsDilatation, MomentSet::LpsPair]
    } else {
        &[MomentSet::BondBased]
    };
    for &set in sets {
        bonds.correct_moments(spec.kernel, grid, set).map_err(|e| {
            InputError::new(
                "lattice.perturbation",
                e,
                "use a smaller lattice.perturbation (0.25 is the default), or a larger lattice.horizon",
            )
        })?;
    }
    Ok(())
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
        match bonds.irregular.as_ref().and_then(|ir| ir.weighted_volume) {
            // Perturbed points: each bond's own `g β |ξ|` is its weight (pd::irregular).
            Some(m0) => bonds.coef.fill(4.0 * b * volume * volume / m0),
            None => {
                let m0 = weighted_volume(&bonds.stencil, volume);
                for (c, o) in bonds.coef.iter_mut().zip(&bonds.stencil.offsets) {
                    *c = 4.0 * b * o.shape * o.volume_factor * volume * volume * o.length / m0;
                }
            }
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
