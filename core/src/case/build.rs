//! From a checked case to a model, its loading and its observers.

use super::{CaseSpec, LoadEntry, ObserverEntry, Selection};
use crate::bc::{Constraint, Loading, NodalLoad};
use crate::coupling::{BoundaryFace, FemLayout, Model, ModelSpec, NodeKind};
use crate::error::InputError;
use crate::geometry::Shape;
use crate::lattice::arrangement::{Arrangement, DEFAULT_PERTURBATION, MAX_PERTURBATION};
use crate::material::{Fracture, Material, Setting};
use std::collections::BTreeMap;

/// What a run needs, built from a case.
pub struct Setup<const D: usize> {
    /// The model.
    pub model: Model<D>,
    /// Boundary conditions and loads.
    pub loading: Loading<D>,
    /// Named node sets (slots).
    pub sets: BTreeMap<String, Vec<usize>>,
    /// Initial velocity per (slot, value).
    pub initial_velocity: Vec<(usize, [f64; D])>,
    /// Observers, resolved to slots.
    pub observers: Vec<Observer>,
    /// Total applied load per axis at full ramp (N), for the summary.
    pub total_load: [f64; D],
}

/// An observer resolved against the model.
#[derive(Clone, Debug, PartialEq)]
pub enum Observer {
    /// Reaction on the slots.
    Reaction {
        /// Name.
        name: String,
        /// Slots.
        slots: Vec<usize>,
    },
    /// Displacement of one slot.
    Probe {
        /// Name.
        name: String,
        /// Slot.
        slot: usize,
    },
}

/// The setting a case asks for.
pub fn setting(case: &CaseSpec) -> Result<Setting, InputError> {
    let m = &case.model;
    let need = |v: Option<f64>, key: &str, what: &str| {
        v.ok_or_else(|| {
            InputError::new(
                format!("model.{key}"),
                format!("the {} setting needs `{key}`", m.setting),
                what.to_string(),
            )
        })
    };
    Ok(match m.setting.as_str() {
        "1d" => Setting::Bar {
            area: need(m.area, "area", "the bar's cross-section in m^2")?,
        },
        "plane-stress" => Setting::PlaneStress {
            thickness: need(m.thickness, "thickness", "the plate thickness in m")?,
        },
        "plane-strain" => Setting::PlaneStrain {
            thickness: need(m.thickness, "thickness", "the slice thickness in m")?,
        },
        "3d" => Setting::Solid,
        other => {
            return Err(InputError::new(
                "model.setting",
                format!("unknown setting `{other}`"),
                "use one of \"1d\", \"plane-stress\", \"plane-strain\", \"3d\"",
            ))
        }
    })
}

/// The body of a lattice case, or why there is none.
fn lattice_body(case: &CaseSpec) -> Result<&Shape, InputError> {
    if case.geometry.mesh.is_some() {
        return Err(InputError::new(
            "geometry.mesh",
            "a mesh case has no lattice model",
            "mesh cases are built by case::mesh (pdfem run does so)",
        ));
    }
    let body = case.geometry.body.as_ref().ok_or_else(|| {
        InputError::new(
            "geometry.body",
            "missing: the case gives neither a body nor a mesh",
            "give geometry.body = { type = \"box\", ... } (a lattice case) or geometry.mesh = \"part.msh\"",
        )
    })?;
    if case.pd.is_some() {
        return Err(InputError::new(
            "pd",
            "[pd] chooses a mesh's PD region; this case has no mesh",
            "on a lattice every node is PD but those [fem] makes FEM: leave [pd] out, or give geometry.mesh",
        ));
    }
    if case.lattice().spacing == 0.0 {
        return Err(InputError::new(
            "lattice.spacing",
            "missing: a lattice case needs the spacing Δ",
            "add [lattice] with spacing = ... (m)",
        ));
    }
    Ok(body)
}

/// The shape of a lattice case's node set, or why a physical group cannot be one.
pub fn set_shape<'a>(case: &'a CaseSpec, name: &str) -> Result<Option<&'a Shape>, InputError> {
    match case.sets.get(name) {
        None => Ok(None),
        Some(Selection::Shape(s)) => Ok(Some(s)),
        Some(Selection::Physical(g)) => Err(InputError::new(
            format!("sets.{name}"),
            format!("selects the physical group \"{g}\", and this case has no mesh"),
            "physical groups name parts of a mesh (geometry.mesh); on a lattice give a shape",
        )),
    }
}

/// The body: the shape (its STL surfaces read) less the holes.
fn body_of(case: &CaseSpec, base: &Shape, dim: usize) -> Result<Shape, InputError> {
    // STL surfaces are read here, where the body is built, so that every other use of
    // a shape (sets, regions) stays free of files.
    let resolve = |f: &str| case.resolve(f);
    let mut base = base.clone();
    base.read_surfaces(&resolve)
        .map_err(|e| InputError::new("geometry.body.file", e, ""))?;
    let mut holes = case.geometry.holes.clone();
    for (n, h) in holes.iter_mut().enumerate() {
        h.read_surfaces(&resolve)
            .map_err(|e| InputError::new(format!("geometry.holes[{n}].file"), e, ""))?;
    }
    Ok(if holes.is_empty() {
        base
    } else {
        for (n, h) in holes.iter().enumerate() {
            h.check(dim)
                .map_err(|e| InputError::new(format!("geometry.holes[{n}]"), e, ""))?;
        }
        Shape::Difference {
            base: Box::new(base),
            minus: holes,
        }
    })
}

/// Refuses a region whose bounding box does not meet the body's: it would select
/// nothing, and the run would go on as if it had not been given.
fn meets_body(r: &Shape, body: &Shape, dim: usize, key: &str) -> Result<(), InputError> {
    let (Some((lo, hi)), Some((blo, bhi))) = (r.bounds(dim), body.bounds(dim)) else {
        return Ok(());
    };
    if (0..dim).all(|d| lo[d] <= bhi[d] && hi[d] >= blo[d]) {
        return Ok(());
    }
    Err(InputError::new(
        key,
        format!(
            "lies wholly outside the body: its box {lo:?}–{hi:?} m does not meet the body's {blo:?}–{bhi:?} m, so it selects nothing"
        ),
        "move it into the body (coordinates in m), or leave it out",
    ))
}

/// The model spec of a case.
pub fn model_spec(case: &CaseSpec) -> Result<ModelSpec, InputError> {
    let setting = setting(case)?;
    let dim = setting.dim();
    let base = lattice_body(case)?;
    let dx = case.lattice().spacing;
    let horizon = match (case.lattice().horizon, case.lattice().horizon_m) {
        (Some(_), Some(_)) => {
            return Err(InputError::new(
                "lattice.horizon",
                "give `horizon` (in spacings) or `horizon_m`, not both",
                "",
            ))
        }
        (Some(h), None) => h * dx,
        (None, Some(h)) => h,
        (None, None) => 3.0 * dx,
    };
    let mat = &case.material;
    let fracture = fracture_of(mat)?;
    let material = Material {
        youngs_modulus: mat.youngs_modulus,
        poisson_ratio: mat.poisson_ratio.or(setting.poisson_ratio()).unwrap_or(0.0),
        density: mat.density,
        fracture,
    };
    let body = body_of(case, base, dim)?;
    let faces = match &case.fem.faces {
        None => BoundaryFace::all(dim),
        Some(list) => list
            .iter()
            .map(|f| {
                BoundaryFace::parse(f)
                    .filter(|b| b.axis < dim)
                    .ok_or_else(|| {
                        InputError::new(
                            "fem.faces",
                            format!("unknown face `{f}`"),
                            "faces are \"x-\", \"x+\", \"y-\", \"y+\", \"z-\", \"z+\"",
                        )
                    })
            })
            .collect::<Result<_, _>>()?,
    };
    if case.fem.layer < 0.0 {
        return Err(InputError::new(
            "fem.layer",
            "must be >= 0 (in spacings)",
            "3 gives every PD point a complete horizon for horizon = 3",
        ));
    }
    // A PD point next to a thinner layer has bonds that would reach past the layer's
    // outer row, out of the body: the surface effect the layer is there to remove comes
    // back, and the coupling's two views of the links no longer agree. A grip on the
    // layer then reports a reaction far from the force in the body (+43 % with a 3Δ
    // layer at δ = 5Δ, docs/model.md §3).
    // (A horizon above the model's limit is refused, naming it, when the model is built.)
    let sane = horizon <= crate::coupling::MAX_HORIZON_SPACINGS * dx;
    let reach = if sane {
        crate::lattice::stencil::axis_reach(horizon, dx, case.model.kernel)
    } else {
        0
    };
    if case.fem.layer > 0.0 && case.fem.layer < reach as f64 {
        return Err(InputError::new(
            "fem.layer",
            format!(
                "a layer of {} spacings is thinner than the bonds' reach ({reach} spacings at lattice.horizon = {} with the {} kernel): the PD points next to it would miss the bonds beyond its outer row",
                case.fem.layer,
                horizon / dx,
                case.model.kernel.name()
            ),
            format!("set fem.layer = {reach} or more (the bonds' reach), or 0 for pure PD"),
        ));
    }
    for (n, r) in case.fem.regions.iter().enumerate() {
        r.check(dim)
            .map_err(|e| InputError::new(format!("fem.regions[{n}]"), e, ""))?;
        meets_body(r, &body, dim, &format!("fem.regions[{n}]"))?;
    }
    for (n, r) in case.no_fail.iter().enumerate() {
        r.check(dim)
            .map_err(|e| InputError::new(format!("no_fail[{n}]"), e, ""))?;
        meets_body(r, &body, dim, &format!("no_fail[{n}]"))?;
    }
    let adaptive = adaptive_spec(case, dim, horizon)?;
    for (n, r) in adaptive
        .iter()
        .flat_map(|a| a.initial_pd.iter().enumerate())
    {
        meets_body(r, &body, dim, &format!("adaptive.initial_pd[{n}]"))?;
    }
    let coarsen = coarsening(case)?;
    let arrangement = arrangement(case, horizon)?;
    Ok(ModelSpec {
        adaptive,
        coarsen,
        arrangement,
        body,
        spacing: dx,
        horizon,
        material,
        kernel: case.model.kernel,
        setting,
        fem: FemLayout {
            layer: case.fem.layer * dx,
            faces,
            regions: case.fem.regions.clone(),
        },
        cracks: case.cracks.clone(),
        no_fail: case.no_fail.clone(),
        calibrate: case.model.calibrate,
        surface_correction: case.model.surface_correction,
        formulation: case.model.formulation,
    })
}

/// `lattice.arrangement`, `perturbation` and `seed`, with what a perturbed
/// arrangement cannot be combined with named.
fn arrangement(case: &CaseSpec, horizon: f64) -> Result<Arrangement, InputError> {
    let l = case.lattice();
    let name = l.arrangement.as_deref().unwrap_or("regular");
    match name {
        "regular" => {
            for (key, given) in [
                ("lattice.perturbation", l.perturbation.is_some()),
                ("lattice.seed", l.seed.is_some()),
            ] {
                if given {
                    return Err(InputError::new(
                        key,
                        "applies to a perturbed arrangement only",
                        "set lattice.arrangement = \"perturbed\", or leave it out",
                    ));
                }
            }
            Ok(Arrangement::Regular)
        }
        "perturbed" => {
            let amplitude = l.perturbation.unwrap_or(DEFAULT_PERTURBATION);
            if !(amplitude > 0.0 && amplitude <= MAX_PERTURBATION) {
                return Err(InputError::new(
                    "lattice.perturbation",
                    format!("must lie in (0, {MAX_PERTURBATION}] (a fraction of the spacing), got {amplitude}"),
                    format!("{DEFAULT_PERTURBATION} (the default) moves each point up to a quarter spacing"),
                ));
            }
            let seed = l.seed.unwrap_or(1);
            let refuse = |key: &str, what: &str| {
                Err(InputError::new(
                    key,
                    format!("{what} is not available with lattice.arrangement = \"perturbed\" yet"),
                    format!("leave {key} out, or use lattice.arrangement = \"regular\""),
                ))
            };
            let m = &case.model;
            if m.formulation == crate::material::state_based::Formulation::Lps
                && m.surface_correction
            {
                return refuse(
                    "model.surface_correction",
                    "the LPS surface correction (bond-based PD has one on perturbed points)",
                );
            }
            if m.calibrate {
                return refuse("model.calibrate", "the lattice calibration (the moment correction makes every complete family's stiffness the continuum's)");
            }
            if m.symmetric_sums {
                return refuse("model.symmetric_sums", "the paired gather");
            }
            if case.adaptive.is_some() {
                return refuse("adaptive", "adaptive switching");
            }
            // The PD points next to the FEM layer are element corners and stay at their
            // centres; the next row in reaches up to `amplitude` spacings farther than on
            // the regular lattice: the layer must hold all it reaches, or that point
            // keeps a ghost force.
            let dx = case.lattice().spacing;
            let cutoff = crate::lattice::stencil::bond_cutoff(horizon, dx, case.model.kernel);
            let need = (cutoff / dx + amplitude - 2.0 - 1e-9).ceil().max(1.0);
            if case.fem.layer > 0.0 && case.fem.layer < need {
                return Err(InputError::new(
                    "fem.layer",
                    format!(
                        "a layer of {} spacings is thinner than what a perturbed point next to it reaches ({need} spacings)",
                        case.fem.layer
                    ),
                    format!("set fem.layer = {need} or more, or 0 for pure PD"),
                ));
            }
            Ok(Arrangement::Perturbed {
                amplitude,
                seed: seed as u64,
            })
        }
        other => Err(InputError::new(
            "lattice.arrangement",
            format!("unknown arrangement `{other}`"),
            "use \"regular\" (cell centres, the default) or \"perturbed\"",
        )),
    }
}

/// Default coarsest level of graded FEM: elements of 64 cells, where a 1 m plate at
/// Δ = 1 mm is 16 elements across.
const DEFAULT_COARSEN_LEVELS: u8 = 6;

/// The checked graded-FEM keys of `[fem]`: the levels, and the node sets that must stay
/// fine (every set a support, a load, an initial velocity or an observer uses).
fn coarsening(case: &CaseSpec) -> Result<Option<crate::coupling::Coarsening>, InputError> {
    let f = &case.fem;
    if !f.coarsen {
        if f.coarsen_levels.is_some() {
            return Err(InputError::new(
                "fem.coarsen_levels",
                "sets the coarsest level of graded FEM, which this case does not ask for",
                "add fem.coarsen = true, or remove coarsen_levels",
            ));
        }
        return Ok(None);
    }
    let levels = f.coarsen_levels.unwrap_or(DEFAULT_COARSEN_LEVELS);
    if !(1..=12).contains(&levels) {
        return Err(InputError::new(
            "fem.coarsen_levels",
            format!("must lie in 1..=12, got {levels}"),
            "6 (the default) allows elements of 64 spacings",
        ));
    }
    let kind = case.solver.kind.as_str();
    let mode = case.solver.mode.as_deref();
    let linear_solves = kind == "static" || (kind == "quasi-static" && mode == Some("implicit"));
    if linear_solves && case.solver.method.as_deref() == Some("krylov") {
        return Err(InputError::new(
            "solver.method",
            "the Krylov solver's multigrid works on the uniform lattice, not on graded FEM (fem.coarsen)",
            "use method = \"direct\" or \"auto\" (direct with graded FEM), or remove fem.coarsen",
        ));
    }
    if case.model.formulation == crate::material::Formulation::Lps {
        return Err(InputError::new(
            "fem.coarsen",
            "graded FEM is built for bond-based PD zones only, for now",
            "use model.formulation = \"bond-based\", or remove fem.coarsen",
        ));
    }
    let mut used: Vec<&str> = Vec::new();
    used.extend(case.bcs.iter().map(|b| b.set.as_str()));
    used.extend(case.loads.iter().map(|l| l.set.as_str()));
    used.extend(case.initial_velocity.iter().map(|v| v.set.as_str()));
    for o in &case.observers {
        if let crate::case::ObserverEntry::Reaction { set, .. } = o {
            used.push(set.as_str());
        }
    }
    let mut keep_fine = Vec::new();
    for name in used {
        keep_fine.extend(set_shape(case, name)?.cloned());
    }
    Ok(Some(crate::coupling::Coarsening {
        max_level: levels,
        keep_fine,
    }))
}

/// The checked `[adaptive]` section, with its defaults.
fn adaptive_spec(
    case: &CaseSpec,
    dim: usize,
    horizon: f64,
) -> Result<Option<crate::coupling::AdaptiveSpec>, InputError> {
    use crate::coupling::adaptive::{DEFAULT_KAPPA, DEFAULT_MARGIN_HORIZONS};
    let Some(a) = &case.adaptive else {
        return Ok(None);
    };
    if let Some(i) = a.indicator.as_deref() {
        if i != "stretch" {
            return Err(InputError::new(
                "adaptive.indicator",
                format!("unknown indicator `{i}`"),
                "use \"stretch\" (the largest would-be bond stretch against kappa x s0)",
            ));
        }
    }
    let kappa = a.kappa.unwrap_or(DEFAULT_KAPPA);
    if !(kappa > 0.0 && kappa < 1.0) {
        return Err(InputError::new(
            "adaptive.kappa",
            format!("must lie strictly between 0 and 1, got {kappa}"),
            "0.5 switches a node when its bonds carry half the critical stretch; at 1 or more the bonds would break before their node turns PD",
        ));
    }
    let margin = a.margin.unwrap_or(DEFAULT_MARGIN_HORIZONS);
    if !(margin >= 1.0 && margin.is_finite()) {
        return Err(InputError::new(
            "adaptive.margin",
            format!("must be at least 1 horizon, got {margin}"),
            "2 (the default) keeps the PD zone two horizons ahead of any damage; below one horizon a damaged point could have bonds to FEM nodes, which never fail",
        ));
    }
    if a.every == Some(0) {
        return Err(InputError::new(
            "adaptive.every",
            "must be at least 1",
            "the default, 10, evaluates the stretch rule every 10 steps",
        ));
    }
    if case.model.formulation == crate::material::Formulation::Lps {
        return Err(InputError::new(
            "model.formulation",
            "adaptive coupling switches bond-based PD points only, for now",
            "use formulation = \"bond-based\" with [adaptive], or remove [adaptive]",
        ));
    }
    if case.model.surface_correction {
        return Err(InputError::new(
            "model.surface_correction",
            "the surface correction's per-bond factors are fixed at the start, and an adaptive model's PD surface moves",
            "remove it: an adaptive model's PD zone is bordered by FEM, which has no surface effect",
        ));
    }
    for (n, r) in a.initial_pd.iter().enumerate() {
        r.check(dim)
            .map_err(|e| InputError::new(format!("adaptive.initial_pd[{n}]"), e, ""))?;
    }
    Ok(Some(crate::coupling::AdaptiveSpec {
        kappa,
        margin: margin * horizon,
        every: a.every.unwrap_or(10),
        initial_pd: a.initial_pd.clone(),
    }))
}

pub(crate) fn axis_of(s: &str, dim: usize, key: &str) -> Result<Vec<usize>, InputError> {
    let all: Vec<usize> = (0..dim).collect();
    let v = match s {
        "x" => vec![0],
        "y" => vec![1],
        "z" => vec![2],
        "all" => all,
        _ => vec![usize::MAX],
    };
    if v.iter().any(|&a| a >= dim) {
        return Err(InputError::new(
            key,
            format!("axis `{s}` does not exist in {dim}D"),
            "use \"x\", \"y\", \"z\" (up to the dimension) or \"all\"",
        ));
    }
    Ok(v)
}

fn vector<const D: usize>(v: &[f64], key: &str) -> Result<[f64; D], InputError> {
    if v.len() != D {
        return Err(InputError::new(
            key,
            format!("needs {D} components, got {}", v.len()),
            format!("write a list of {D} numbers"),
        ));
    }
    Ok(std::array::from_fn(|d| v[d]))
}

/// Builds everything a run needs from a case.
pub fn setup<const D: usize>(case: &CaseSpec) -> Result<Setup<D>, InputError> {
    setup_part(case, None)
}

/// [`setup`] on one rank of a run split across processes: with
/// The bond loop's options of `[model]`: paired sums and precision.
fn bond_loop_options<const D: usize>(
    case: &CaseSpec,
    bonds: &mut crate::pd::BondSystem<D>,
) -> Result<(), InputError> {
    bonds.symmetric_sums = case.model.symmetric_sums;
    bonds.set_precision(case.model.precision).map_err(|what| {
        InputError::new(
            "model.precision",
            format!("\"f32\" does not run {what}"),
            "leave model.precision out (f64)",
        )
    })
}

/// `model.precision = "f32"` runs the bond loop of explicit dynamics of bond-based PD
/// on the regular lattice (pd::force::single): refuse everything else, naming it.
fn check_precision(case: &CaseSpec) -> Result<(), InputError> {
    if case.model.precision == crate::pd::force::Precision::F64 {
        return Ok(());
    }
    let refuse = |what: &str, fix: &str| {
        Err(InputError::new(
            "model.precision",
            format!("\"f32\" {what}"),
            format!("{fix}, or leave model.precision out (f64)"),
        ))
    };
    if case.solver.kind != "explicit" {
        return refuse(
            &format!("runs explicit dynamics only, and solver.type is \"{}\": a relaxation or a linear solve converges to f64's tolerances, which f32 forces cannot meet", case.solver.kind),
            "use solver.type = \"explicit\"",
        );
    }
    let m = &case.model;
    if m.formulation == crate::material::Formulation::Lps {
        return refuse(
            "runs bond-based PD only",
            "use model.formulation = \"bond-based\"",
        );
    }
    if m.symmetric_sums {
        return refuse(
            "does not run the paired gather",
            "leave model.symmetric_sums out",
        );
    }
    if case.lattice().arrangement.as_deref().unwrap_or("regular") != "regular" {
        return refuse(
            "runs on the regular lattice only",
            "use lattice.arrangement = \"regular\"",
        );
    }
    if case.adaptive.is_some() {
        return refuse("does not run adaptive switching", "remove [adaptive]");
    }
    Ok(())
}

/// `Some((rank, ranks, pieces))` the model is that rank's part
/// (crate::coupling::Model::build_part; with `pieces > 1`, of a pencil split,
/// Model::build_pencil_part); the node sets, loads and observers are the whole
/// case's, the same on every rank.
pub fn setup_part<const D: usize>(
    case: &CaseSpec,
    split: Option<(usize, usize, usize)>,
) -> Result<Setup<D>, InputError> {
    check_precision(case)?;
    let spec = model_spec(case)?;
    let mut model = match split {
        None => Model::<D>::build(&spec)?,
        Some((rank, ranks, 0 | 1)) => Model::<D>::build_part(&spec, rank, ranks)?.0,
        Some((rank, ranks, pieces)) => Model::<D>::build_pencil_part(&spec, rank, ranks, pieces)?.0,
    };
    bond_loop_options(case, &mut model.bonds)?;
    let tol = 1e-9 * model.grid.spacing;
    let mut sets: BTreeMap<String, Vec<usize>> = BTreeMap::new();
    // A part lists `all` only where a key names it: 8 bytes a node of the whole
    // lattice is a share of a part's memory that no split divides.
    let whole = split.is_none();
    if whole {
        sets.insert("all".into(), model.nodes().collect());
    }
    for name in case.sets.keys() {
        let Some(shape) = set_shape(case, name)? else {
            continue;
        };
        shape
            .check(D)
            .map_err(|e| InputError::new(format!("sets.{name}"), e, ""))?;
        let slots: Vec<usize> = model
            .nodes()
            .filter(|&i| shape.contains(&model.grid.position(i), tol))
            .collect();
        if slots.is_empty() {
            return Err(InputError::new(
                format!("sets.{name}"),
                "the node set selects no node",
                "node centres lie at Δ/2, 3Δ/2, ... from the body's edge (cell-centred lattice); widen the shape to include them",
            ));
        }
        sets.insert(name.clone(), slots);
    }
    let get_set = |name: &str, key: &str| -> Result<Vec<usize>, InputError> {
        if name == "all" && !whole {
            return Ok(model.nodes().collect());
        }
        sets.get(name).cloned().ok_or_else(|| {
            InputError::new(
                key,
                format!("no node set named `{name}`"),
                format!("define it under [sets], or use one of: {}", {
                    let mut names: Vec<&str> = sets.keys().map(|k| k.as_str()).collect();
                    if !whole {
                        names.push("all");
                        names.sort_unstable();
                    }
                    names.join(", ")
                }),
            )
        })
    };
    let mut loading = Loading::<D>::default();
    // Which bc prescribes each (slot, axis), as its index + 1: two that prescribe the
    // same component differently leave the answer to the order of the list, so that is
    // an error. Per-slot planes of zeros, written at the prescribed nodes only: a tree
    // of the entries took about 27 bytes each of heap that stayed resident after setup,
    // on every rank of a split run (15 MiB a rank for the grips of a 3.1 M-node bar).
    let mut owner: [Vec<u32>; D] = std::array::from_fn(|_| vec![0; model.slots()]);
    for (n, bc) in case.bcs.iter().enumerate() {
        let key = format!("bc[{n}]");
        let slots = get_set(&bc.set, &format!("{key}.set"))?;
        for axis in axis_of(&bc.axis, D, &format!("{key}.axis"))? {
            for &i in &slots {
                if let Some(m) = owner[axis][i].checked_sub(1).map(|m| m as usize) {
                    let other = &case.bcs[m];
                    if (other.kind, other.value, other.ramp) != (bc.kind, bc.value, bc.ramp) {
                        let x = model.grid.position(i);
                        return Err(InputError::new(
                            &key,
                            format!(
                                "prescribes {} of the node at {:?} m (set `{}`), which bc[{m}] (set `{}`) already prescribes with another value, kind or ramp",
                                ["x", "y", "z"][axis], x, bc.set, other.set
                            ),
                            "make the node sets disjoint, or give both the same value",
                        ));
                    }
                }
                owner[axis][i] = n as u32 + 1;
            }
            loading.constraints.push(Constraint {
                slots: slots.clone(),
                axis,
                kind: bc.kind,
                value: bc.value,
                ramp: bc.ramp,
            });
        }
    }
    let dx = model.grid.spacing;
    let face_area = match model.setting {
        Setting::Bar { area } => area,
        Setting::PlaneStress { thickness } | Setting::PlaneStrain { thickness } => thickness * dx,
        Setting::Solid => dx * dx,
    };
    let mut total_load = [0.0; D];
    for (n, l) in case.loads.iter().enumerate() {
        let key = format!("load[{n}]");
        let slots = get_set(&l.set, &format!("{key}.set"))?;
        let forces = nodal_forces(&model, (l, &key), &slots, whole, face_area)?;
        for (_, f) in &forces {
            for d in 0..D {
                total_load[d] += f[d];
            }
        }
        loading.loads.push(NodalLoad {
            forces,
            ramp: l.ramp,
        });
    }
    let mut initial_velocity = Vec::new();
    for (n, iv) in case.initial_velocity.iter().enumerate() {
        let key = format!("initial_velocity[{n}]");
        let slots = get_set(&iv.set, &format!("{key}.set"))?;
        let val: [f64; D] = vector(&iv.value, &format!("{key}.value"))?;
        initial_velocity.extend(slots.into_iter().map(|i| (i, val)));
    }
    let mut observers = Vec::new();
    for (n, o) in case.observers.iter().enumerate() {
        let key = format!("observer[{n}]");
        observers.push(match o {
            ObserverEntry::Reaction { name, set } => Observer::Reaction {
                name: name.clone(),
                slots: get_set(set, &format!("{key}.set"))?,
            },
            ObserverEntry::Probe { name, point } => {
                let p: [f64; D] = vector(point, &format!("{key}.point"))?;
                let slot = model
                    .nodes()
                    .min_by(|&a, &b| {
                        let da: f64 = (0..D)
                            .map(|d| (model.grid.position(a)[d] - p[d]).powi(2))
                            .sum();
                        let db: f64 = (0..D)
                            .map(|d| (model.grid.position(b)[d] - p[d]).powi(2))
                            .sum();
                        da.total_cmp(&db)
                    })
                    .expect("a model has nodes");
                Observer::Probe {
                    name: name.clone(),
                    slot,
                }
            }
        });
    }
    Ok(Setup {
        model,
        loading,
        sets,
        initial_velocity,
        observers,
        total_load,
    })
}

/// Refuses prescribed and initial velocities at or above the material's bar-wave speed
/// √(E/ρ): small-strain PD and FEM mean nothing there (a bond would stretch by more than
/// its length per wave transit), so such a value is a typing error.
pub fn check_velocities<const D: usize>(case: &CaseSpec, su: &Setup<D>) -> Result<(), InputError> {
    let m = &su.model.material;
    let c = (m.youngs_modulus / m.density).sqrt();
    let too_fast = |v: f64| !(v.abs() < c);
    for (n, bc) in case.bcs.iter().enumerate() {
        if bc.kind == crate::bc::Prescribed::Velocity && too_fast(bc.value) {
            return Err(InputError::new(
                format!("bc[{n}].value"),
                format!(
                    "a prescribed velocity of {} m/s is not below the bar-wave speed sqrt(E/rho) = {c:.4e} m/s",
                    bc.value
                ),
                "quasi-static loading uses well under 1 % of the wave speed; check the units (m/s)",
            ));
        }
    }
    for (n, iv) in case.initial_velocity.iter().enumerate() {
        let norm = iv.value.iter().map(|v| v * v).sum::<f64>().sqrt();
        if too_fast(norm) {
            return Err(InputError::new(
                format!("initial_velocity[{n}].value"),
                format!("a speed of {norm} m/s is not below the bar-wave speed sqrt(E/rho) = {c:.4e} m/s"),
                "check the units (m/s)",
            ));
        }
    }
    Ok(())
}

/// The nodal forces (N) of one `[[load]]` entry `l` (named `key`) on its node set
/// `slots`; `whole`: the model is the whole case's, not a rank's part; `face_area`:
/// the area (m²) of an element face per unit of its length.
fn nodal_forces<const D: usize>(
    model: &Model<D>,
    (l, key): (&LoadEntry, &str),
    slots: &[usize],
    whole: bool,
    face_area: f64,
) -> Result<Vec<(usize, [f64; D])>, InputError> {
    let mut forces: Vec<(usize, [f64; D])> = Vec::new();
    let (v, dx) = (model.volume, model.grid.spacing);
    let given = [
        l.traction.is_some(),
        l.body_force.is_some(),
        l.force.is_some(),
    ]
    .iter()
    .filter(|b| **b)
    .count();
    if given != 1 {
        return Err(InputError::new(
            key,
            "give exactly one of `traction`, `body_force`, `force`",
            "",
        ));
    }
    if let Some(t) = &l.traction {
        let t: [f64; D] = vector(t, &format!("{key}.traction"))?;
        let mut in_set = vec![false; model.slots()];
        for &i in slots {
            in_set[i] = true;
        }
        // A rank's part holds only its own elements: it takes the faces from the
        // whole mesh (the node kinds), so that every rank lists the whole model's
        // loads, which the runs' per-node reductions line up entry by entry.
        let fem = &model.fem;
        forces.extend(match whole {
            true => fem.traction_forces(&model.grid, &in_set, t, face_area),
            false => fem.traction_forces_by(&model.grid, &in_set, t, face_area, |b| {
                crate::fem::system::element_at(&model.kind, &fem.corner_delta, b)
            }),
        });
        // PD points carry a traction as the body force t/Δ on the set's nodes.
        for &i in slots.iter().filter(|&&i| model.kind[i] == NodeKind::Pd) {
            forces.push((i, std::array::from_fn(|d| t[d] / dx * v)));
        }
        if forces.is_empty() {
            return Err(InputError::new(
                format!("{key}.set"),
                "the traction reaches no FEM boundary face and no PD point",
                "select the nodes of a boundary edge",
            ));
        }
    }
    if let Some(b) = &l.body_force {
        let b: [f64; D] = vector(b, &format!("{key}.body_force"))?;
        forces.extend(
            slots
                .iter()
                .map(|&i| (i, std::array::from_fn(|d| b[d] * v))),
        );
    }
    if let Some(f) = &l.force {
        let f: [f64; D] = vector(f, &format!("{key}.force"))?;
        let share = 1.0 / slots.len() as f64;
        forces.extend(
            slots
                .iter()
                .map(|&i| (i, std::array::from_fn(|d| f[d] * share))),
        );
    }
    Ok(forces)
}

/// The fracture criterion `[material]` gives: G0 (with its calibration) or s0, not both.
pub(super) fn fracture_of(mat: &super::MaterialSection) -> Result<Fracture, InputError> {
    let fracture = match (mat.energy_release_rate, mat.critical_stretch) {
        (Some(_), Some(_)) => {
            return Err(InputError::new(
                "material.critical_stretch",
                "give `energy_release_rate` or `critical_stretch`, not both",
                "s0 follows from G0; keep the one you measured",
            ))
        }
        (Some(g), None) => match mat.s0_calibration.as_deref() {
            None | Some("continuum") => Fracture::EnergyReleaseRate(g),
            Some("lattice") => Fracture::LatticeEnergyReleaseRate(g),
            Some(other) => {
                return Err(InputError::new(
                    "material.s0_calibration",
                    format!("unknown calibration `{other}`"),
                    "use \"continuum\" (s0 from the continuum integral) or \"lattice\" (from the lattice's own bond sum)",
                ))
            }
        },
        (None, Some(s)) => Fracture::CriticalStretch(s),
        (None, None) => Fracture::None,
    };
    if mat.s0_calibration.is_some() && mat.energy_release_rate.is_none() {
        return Err(InputError::new(
            "material.s0_calibration",
            "calibrates the s0 that follows from energy_release_rate, which this case does not give",
            "give material.energy_release_rate, or leave s0_calibration out",
        ));
    }
    Ok(fracture)
}
