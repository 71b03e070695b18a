//! A mesh case (`geometry.mesh`) built into its model and loading: the mesh read and
//! checked, sets selected by physical group or by shape, prescribed components,
//! tractions on boundary facets, and the keys a mesh case cannot use yet refused by name.

use super::{CaseSpec, ObserverEntry, Selection};
use crate::coupling::mesh_model::{MeshModel, MeshPd};
use crate::error::InputError;
use crate::material::{Material, Setting};
use crate::mesh::Mesh;
use std::collections::BTreeMap;

/// A mesh case, ready to solve.
#[derive(Clone, Debug)]
pub struct MeshSetup<const D: usize> {
    /// The model.
    pub model: MeshModel<D>,
    /// The mesh file, as resolved.
    pub file: std::path::PathBuf,
    /// Named node sets (node indices, ascending), `all` included.
    pub sets: BTreeMap<String, Vec<usize>>,
    /// Per node and axis (`i·D + d`): the prescribed displacement (m), if any.
    pub prescribed: Vec<Option<f64>>,
    /// Nodal forces (N).
    pub loads: Vec<[f64; D]>,
    /// Reaction observers: name and the set's nodes.
    pub reactions: Vec<(String, Vec<usize>)>,
    /// Probe observers: name and the node nearest the point.
    pub probes: Vec<(String, usize)>,
    /// The bonds' critical stretch (–), where bonds can break: `material.critical_stretch`,
    /// or the continuum's s0 of `energy_release_rate` for the kernel, setting and
    /// horizon (docs/model.md §2).
    pub critical_stretch: Option<f64>,
    /// The prescribed components as an explicit run applies them in time (`slots` are
    /// node indices).
    pub constraints: Vec<crate::bc::Constraint>,
    /// Per `[[load]]`: its nodal forces at full amplitude (N) and its time ramp; `loads`
    /// is their sum.
    pub load_parts: LoadParts<D>,
}

/// Per `[[load]]`: its nodal forces at full amplitude (N) and its time ramp.
pub type LoadParts<const D: usize> = Vec<(Vec<[f64; D]>, crate::bc::Ramp)>;

/// A key a mesh case may not set yet, with why.
fn refuse(key: &str, why: &str) -> InputError {
    InputError::new(
        key,
        format!("{why} on a mesh (geometry.mesh) yet"),
        "mesh cases run static solves, implicit quasi-static fracture and explicit dynamics today; leave the key out, or use a lattice case (geometry.body)",
    )
}

/// Keys that only a lattice case, or a later mesh case, can use.
fn refuse_lattice_keys(case: &CaseSpec) -> Result<(), InputError> {
    if case.geometry.body.is_some() {
        return Err(InputError::new(
            "geometry.body",
            "give geometry.body or geometry.mesh, not both",
            "a mesh is the body: its cells are the model",
        ));
    }
    if !case.geometry.holes.is_empty() {
        return Err(InputError::new(
            "geometry.holes",
            "holes are cut from a lattice body; a mesh has its holes already",
            "draw the hole in the geometry that is meshed (the .geo file) and remesh",
        ));
    }
    if case.lattice_section.is_some() {
        return Err(InputError::new(
            "lattice",
            "a mesh case has no lattice: the mesh's nodes are the model's",
            "leave [lattice] out of a mesh case",
        ));
    }
    let f = &case.fem;
    if f.layer != 0.0
        || f.faces.is_some()
        || !f.regions.is_empty()
        || f.coarsen
        || f.coarsen_levels.is_some()
    {
        return Err(refuse(
            "fem",
            "the whole mesh is FEM: PD regions, layers and coarsening do not exist",
        ));
    }
    if case.adaptive.is_some() {
        return Err(refuse("adaptive", "adaptive switching does not run"));
    }
    if !case.cracks.is_empty() && case.pd.is_none() {
        return Err(InputError::new(
            "crack",
            "a pre-crack cuts bonds, and this mesh case has no PD points: its whole mesh is FEM",
            "give the region the crack lies in as PD: [pd] regions = [{ physical = \"NAME\" }] and horizon",
        ));
    }
    for (n, c) in case.cracks.iter().enumerate() {
        let key = format!("crack[{n}]");
        c.check().map_err(|e| InputError::new(&key, e, ""))?;
    }
    if !case.no_fail.is_empty() && case.pd.is_none() {
        return Err(InputError::new(
            "no_fail",
            "keeps bonds from breaking, and this mesh case has no PD points: its whole mesh is FEM",
            "leave no_fail out, or give a [pd] region",
        ));
    }
    if !case.initial_velocity.is_empty() {
        return Err(refuse("initial_velocity", "initial velocities are not set"));
    }
    let m = &case.material;
    if (m.energy_release_rate.is_some() || m.critical_stretch.is_some()) && case.pd.is_none() {
        return Err(InputError::new(
            if m.critical_stretch.is_some() {
                "material.critical_stretch"
            } else {
                "material.energy_release_rate"
            },
            "bonds break, and this mesh case has no PD points: its whole mesh is FEM",
            "give the region where the crack may run as PD: [pd] regions = [{ physical = \"NAME\" }] and horizon",
        ));
    }
    if case.model.precision != crate::pd::force::Precision::F64 {
        return Err(InputError::new(
            "model.precision",
            "\"f32\" runs the lattice's bond loop only; a mesh's bonds are neighbour lists in f64",
            "leave model.precision out (f64), or give the part as a lattice body",
        ));
    }
    if m.s0_calibration.is_some() {
        return Err(refuse(
            "material.s0_calibration",
            "the lattice calibration counts a lattice's bonds; it does not run",
        ));
    }
    let md = &case.model;
    if md.calibrate || md.surface_correction || md.symmetric_sums {
        return Err(refuse(
            "model.calibrate",
            "PD corrections have no bonds to act on",
        ));
    }
    if !matches!(
        case.solver.kind.as_str(),
        "static" | "adr" | "quasi-static" | "explicit"
    ) {
        return Err(InputError::new(
            "solver.type",
            format!("`{}` does not run on a mesh yet", case.solver.kind),
            "mesh cases run solver.type = \"static\" (a direct or iterative sparse solve), \"adr\" (linear statics by relaxation), \"quasi-static\" with mode = \"implicit\" (fracture in implicit load steps) or \"explicit\" today",
        ));
    }
    Ok(())
}

/// The material of a mesh case in `setting`. Left out, ν is the setting's bond-based
/// value with a bond-based PD region (which can represent no other) and 0.3 otherwise.
fn material(case: &CaseSpec, setting: Setting) -> Result<Material, InputError> {
    let m = &case.material;
    let positive = crate::coupling::check_positive;
    positive(
        "material.youngs_modulus",
        m.youngs_modulus,
        "Young's modulus in Pa, e.g. 200e9 for steel",
    )?;
    positive("material.density", m.density, "the mass density in kg/m^3")?;
    let bond_based =
        case.pd.is_some() && case.model.formulation == crate::material::Formulation::BondBased;
    let nu = m
        .poisson_ratio
        .unwrap_or(match (bond_based, setting.poisson_ratio()) {
            (true, Some(nu)) => nu,
            _ => 0.3,
        });
    if !(nu > -1.0 && nu < 0.5) {
        return Err(InputError::new(
            "material.poisson_ratio",
            format!("{nu} is outside (-1, 0.5), where an isotropic solid is stable"),
            "give the material's Poisson ratio, e.g. 0.3 for steel",
        ));
    }
    let fracture = super::build::fracture_of(m)?;
    for (key, v) in [
        ("material.energy_release_rate", m.energy_release_rate),
        ("material.critical_stretch", m.critical_stretch),
    ] {
        if let Some(v) = v {
            positive(
                key,
                v,
                "a positive number: G0 in J/m², or s0 (–), e.g. 0.01",
            )?;
        }
    }
    Ok(Material {
        youngs_modulus: m.youngs_modulus,
        poisson_ratio: nu,
        density: m.density,
        fracture,
    })
}

/// Reads and builds the mesh case `case` in `D` dimensions.
pub fn mesh_setup<const D: usize>(case: &CaseSpec) -> Result<MeshSetup<D>, InputError> {
    let name = case.geometry.mesh.as_deref().unwrap_or_default();
    refuse_lattice_keys(case)?;
    let setting = super::build::setting(case)?;
    if let Setting::PlaneStress { thickness } | Setting::PlaneStrain { thickness } = setting {
        if !(thickness > 0.0 && thickness.is_finite()) {
            return Err(InputError::new(
                "model.thickness",
                format!("must be a positive number, got {thickness}"),
                "the plate thickness in m",
            ));
        }
    }
    if D == 1 {
        return Err(InputError::new(
            "model.setting",
            "a mesh case is 2D or 3D",
            "use a lattice case for a bar",
        ));
    }
    let material = material(case, setting)?;
    let file = case.resolve(name);
    let mesh = crate::mesh::msh::read_file(&file).map_err(|e| {
        InputError::new(
            "geometry.mesh",
            format!("{}: {}", file.display(), e.problem),
            format!("at {}; {}", e.place, e.hint),
        )
    })?;
    let pd = pd_region::<D>(case, &mesh, setting, &material)?;
    let model = MeshModel::<D>::build(mesh, (setting, material), name, pd)?;
    let sets = node_sets(case, &model)?;
    let get = |set: &str, key: &str| -> Result<&Vec<usize>, InputError> {
        sets.get(set).ok_or_else(|| {
            InputError::new(
                key,
                format!("unknown node set `{set}`"),
                format!(
                    "define it under [sets]; defined: {}",
                    sets.keys().cloned().collect::<Vec<_>>().join(", ")
                ),
            )
        })
    };
    let mut prescribed = vec![None; model.nodes() * D];
    let mut constraints = Vec::new();
    for (k, bc) in case.bcs.iter().enumerate() {
        let key = format!("bc[{k}]");
        if bc.kind != crate::bc::Prescribed::Displacement && case.solver.kind != "explicit" {
            return Err(InputError::new(
                format!("{key}.kind"),
                format!("a {} run prescribes displacements", case.solver.kind),
                "use kind = \"displacement\" (velocities are for explicit runs)",
            ));
        }
        let axes = super::build::axis_of(&bc.axis, D, &format!("{key}.axis"))?;
        let nodes = get(&bc.set, &format!("{key}.set"))?;
        for &i in nodes {
            for &d in &axes {
                prescribed[i * D + d] = Some(bc.value);
            }
        }
        for &d in &axes {
            constraints.push(crate::bc::Constraint {
                slots: nodes.clone(),
                axis: d,
                kind: bc.kind,
                value: bc.value,
                ramp: bc.ramp,
            });
        }
    }
    let load_parts = loads(case, &model, &sets)?;
    let mut loads = vec![[0.0; D]; model.nodes()];
    for (part, _) in &load_parts {
        for (l, p) in loads.iter_mut().zip(part) {
            for d in 0..D {
                l[d] += p[d];
            }
        }
    }
    let mut reactions = Vec::new();
    let mut probes = Vec::new();
    for (k, o) in case.observers.iter().enumerate() {
        match o {
            ObserverEntry::Reaction { name, set } => {
                reactions.push((
                    name.clone(),
                    get(set, &format!("observer[{k}].set"))?.clone(),
                ));
            }
            ObserverEntry::Probe { name, point } => {
                if point.len() != D {
                    return Err(InputError::new(
                        format!("observer[{k}].point"),
                        format!("needs {D} coordinates"),
                        "",
                    ));
                }
                let dist = |i: usize| {
                    (0..D)
                        .map(|d| (model.positions[i][d] - point[d]).powi(2))
                        .sum::<f64>()
                };
                let nearest = (0..model.nodes())
                    .filter(|&i| model.used[i])
                    .min_by(|&a, &b| dist(a).total_cmp(&dist(b)))
                    .unwrap_or(0);
                probes.push((name.clone(), nearest));
            }
        }
    }
    let critical_stretch = model
        .bonds
        .as_ref()
        .map(|b| match (&model.lps, model.material.fracture) {
            (Some(_), crate::material::Fracture::EnergyReleaseRate(g0)) => {
                crate::material::lps_critical_stretch(
                    b.kernel,
                    setting,
                    model.material.youngs_modulus,
                    model.material.poisson_ratio,
                    b.horizon,
                    g0,
                )
            }
            _ => model
                .material
                .critical_stretch(b.kernel, setting, b.horizon),
        })
        .filter(|s| s.is_finite());
    Ok(MeshSetup {
        model,
        file,
        sets,
        prescribed,
        loads,
        reactions,
        probes,
        critical_stretch,
        constraints,
        load_parts,
    })
}

/// The PD points of a mesh case (`[pd]`), checked.
fn pd_region<const D: usize>(
    case: &CaseSpec,
    mesh: &Mesh,
    setting: Setting,
    material: &Material,
) -> Result<Option<MeshPd>, InputError> {
    let Some(pd) = &case.pd else {
        return Ok(None);
    };
    if pd.regions.is_empty() {
        return Err(InputError::new(
            "pd.regions",
            "[pd] names no region",
            "give pd.regions = [{ physical = \"NAME\" }], or leave [pd] out for an FEM model",
        ));
    }
    let lps = case.model.formulation == crate::material::Formulation::Lps;
    if lps && pd.partial_volumes {
        return Err(InputError::new(
            "pd.partial_volumes",
            "partial volumes on a mesh are for bond-based PD: the LPS's dilatation and pair terms take whole volumes",
            "leave pd.partial_volumes out with model.formulation = \"lps\" (the moment correction sets both terms' moments)",
        ));
    }
    if lps {
        let (lo, hi) = crate::material::state_based::lps_poisson_range(setting);
        let nu = material.poisson_ratio;
        if !(nu > lo && nu < hi) {
            return Err(InputError::new(
                "material.poisson_ratio",
                format!(
                    "the LPS in {} takes {lo} < nu < {hi}, not {nu}",
                    setting.name()
                ),
                "give the material's Poisson ratio, e.g. 0.3 for steel, 0.2 for concrete",
            ));
        }
    } else if let Some(nu) = setting.poisson_ratio() {
        if (material.poisson_ratio - nu).abs() > 1e-12 {
            return Err(InputError::new(
                "material.poisson_ratio",
                format!(
                    "bond-based PD represents only ν = {nu:.4} in this setting, not {}",
                    material.poisson_ratio
                ),
                format!("set poisson_ratio = {nu} (or leave it out), or model.formulation = \"lps\" for any Poisson ratio"),
            ));
        }
    }
    let mut is_pd = vec![false; mesh.nodes.len()];
    let size = mesh
        .nodes
        .iter()
        .flatten()
        .fold(0.0f64, |a, v| a.max(v.abs()));
    for (k, sel) in pd.regions.iter().enumerate() {
        let key = format!("pd.regions[{k}]");
        let nodes: Vec<usize> = match sel {
            Selection::Physical(g) => {
                let group = mesh.group(g).ok_or_else(|| {
                    InputError::new(
                        &key,
                        format!("the mesh has no physical group \"{g}\""),
                        format!("its groups: {}", mesh.group_names().join(", ")),
                    )
                })?;
                mesh.group_nodes(group)
            }
            Selection::Shape(shape) => {
                shape.check(D).map_err(|e| InputError::new(&key, e, ""))?;
                (0..mesh.nodes.len())
                    .filter(|&i| shape.contains(&mesh.nodes[i][..D], 1e-9 * size))
                    .collect()
            }
        };
        if nodes.is_empty() {
            return Err(InputError::new(
                &key,
                "the region selects no node",
                "check the group or widen the shape",
            ));
        }
        for i in nodes {
            is_pd[i] = true;
        }
    }
    // The horizon against the PD points' spacing: a family needs a few points across.
    let mut spacing = 0.0f64;
    for c in mesh.cells() {
        let el = mesh.element(c);
        if el.iter().all(|&i| is_pd[i as usize]) {
            for (a, &i) in el.iter().enumerate() {
                for &j in &el[a + 1..] {
                    let l: f64 = (0..D)
                        .map(|d| (mesh.nodes[i as usize][d] - mesh.nodes[j as usize][d]).powi(2))
                        .sum::<f64>()
                        .sqrt();
                    spacing = spacing.max(l);
                }
            }
        }
    }
    if !(pd.horizon > 0.0 && pd.horizon.is_finite()) {
        return Err(InputError::new(
            "pd.horizon",
            format!("must be a positive length, got {}", pd.horizon),
            "the horizon δ in m, about three times the PD region's element size",
        ));
    }
    for (n, c) in case.cracks.iter().enumerate() {
        if c.dim() != D {
            return Err(InputError::new(
                format!("crack[{n}]"),
                format!("a {}D pre-crack in a {D}D mesh case", c.dim()),
                match D {
                    2 => "give a plane case's crack as { type = \"segment\", a = [x, y], b = [x, y] } (m)",
                    _ => "give a 3D case's crack as { type = \"polygon\", vertices = [[x, y, z], ...] } (m)",
                },
            ));
        }
    }
    if pd.horizon < spacing {
        return Err(InputError::new(
            "pd.horizon",
            format!("{:e} m is less than the PD region's longest element edge, {spacing:e} m: a family would hold hardly any points", pd.horizon),
            "take δ of about three element sizes, or refine the PD region",
        ));
    }
    Ok(Some(MeshPd {
        is_pd,
        horizon: pd.horizon,
        kernel: case.model.kernel,
        lps: lps.then(|| {
            crate::material::lps_moduli(setting, material.youngs_modulus, material.poisson_ratio)
        }),
        cracks: case.cracks.clone(),
        no_fail: no_fail_nodes::<D>(case, mesh, size)?,
        partial_volumes: pd.partial_volumes,
        moment_correction: pd.moment_correction.unwrap_or(true),
    }))
}

/// Per mesh node: inside one of the `no_fail` shapes (empty without any).
fn no_fail_nodes<const D: usize>(
    case: &CaseSpec,
    mesh: &Mesh,
    size: f64,
) -> Result<Vec<bool>, InputError> {
    if case.no_fail.is_empty() {
        return Ok(Vec::new());
    }
    let mut inside = vec![false; mesh.nodes.len()];
    for (n, shape) in case.no_fail.iter().enumerate() {
        let key = format!("no_fail[{n}]");
        shape.check(D).map_err(|e| InputError::new(&key, e, ""))?;
        let mut any = false;
        for (i, p) in mesh.nodes.iter().enumerate() {
            if shape.contains(&p[..D], 1e-9 * size) {
                inside[i] = true;
                any = true;
            }
        }
        if !any {
            return Err(InputError::new(
                &key,
                "the region holds no node of the mesh",
                "check its coordinates against the mesh (m)",
            ));
        }
    }
    Ok(inside)
}

fn node_sets<const D: usize>(
    case: &CaseSpec,
    model: &MeshModel<D>,
) -> Result<BTreeMap<String, Vec<usize>>, InputError> {
    let mesh: &Mesh = &model.mesh;
    let mut sets = BTreeMap::new();
    sets.insert(
        "all".to_string(),
        (0..model.nodes())
            .filter(|&i| model.used[i])
            .collect::<Vec<_>>(),
    );
    let size = model
        .positions
        .iter()
        .flatten()
        .fold(0.0f64, |a, v| a.max(v.abs()));
    for (name, sel) in &case.sets {
        let nodes: Vec<usize> = match sel {
            Selection::Physical(g) => {
                let group = mesh.group(g).ok_or_else(|| {
                    InputError::new(
                        format!("sets.{name}"),
                        format!("the mesh has no physical group \"{g}\""),
                        format!("its groups: {}", mesh.group_names().join(", ")),
                    )
                })?;
                mesh.group_nodes(group)
            }
            Selection::Shape(shape) => {
                shape
                    .check(D)
                    .map_err(|e| InputError::new(format!("sets.{name}"), e, ""))?;
                (0..model.nodes())
                    .filter(|&i| model.used[i] && shape.contains(&model.positions[i], 1e-9 * size))
                    .collect()
            }
        };
        if nodes.is_empty() {
            return Err(InputError::new(
                format!("sets.{name}"),
                "the node set selects no node",
                "a physical group with no elements saved, or a shape that misses the mesh's nodes: check the group or widen the shape",
            ));
        }
        sets.insert(name.clone(), nodes);
    }
    Ok(sets)
}

fn loads<const D: usize>(
    case: &CaseSpec,
    model: &MeshModel<D>,
    sets: &BTreeMap<String, Vec<usize>>,
) -> Result<LoadParts<D>, InputError> {
    let mesh = &model.mesh;
    let mut parts = Vec::new();
    let thickness = match model.setting {
        Setting::PlaneStress { thickness } | Setting::PlaneStrain { thickness } => thickness,
        _ => 1.0,
    };
    let vector = |v: &Vec<f64>, key: String| -> Result<[f64; D], InputError> {
        if v.len() != D {
            return Err(InputError::new(
                key,
                format!("needs {D} components, got {}", v.len()),
                "",
            ));
        }
        Ok(std::array::from_fn(|d| v[d]))
    };
    let volume = model.elements.lumped_masses(model.nodes(), 1.0);
    for (k, l) in case.loads.iter().enumerate() {
        let key = format!("load[{k}]");
        let mut loads = vec![[0.0; D]; model.nodes()];
        let nodes = sets.get(&l.set).ok_or_else(|| {
            InputError::new(
                format!("{key}.set"),
                format!("unknown node set `{}`", l.set),
                "define it under [sets]",
            )
        })?;
        let given = [
            l.traction.is_some(),
            l.force.is_some(),
            l.body_force.is_some(),
        ];
        if given.iter().filter(|&&g| g).count() != 1 {
            return Err(InputError::new(
                &key,
                "give one of traction, force or body_force",
                "",
            ));
        }
        if let Some(t) = &l.traction {
            let t = vector(t, format!("{key}.traction"))?;
            let facets = match case.sets.get(&l.set) {
                Some(Selection::Physical(g)) => mesh
                    .group(g)
                    .filter(|g| g.dim + 1 == D)
                    .map(|g| mesh.group_elements(g)),
                _ => None,
            };
            let Some(facets) = facets else {
                return Err(InputError::new(
                    format!("{key}.set"),
                    format!("a traction on a mesh acts on boundary facets, and `{}` is not a physical group of {}", l.set, if D == 2 { "curves" } else { "surfaces" }),
                    format!("give the loaded edge a Physical {} in the .geo file and select it with {{ physical = \"NAME\" }}", if D == 2 { "Curve" } else { "Surface" }),
                ));
            };
            crate::fem::unstructured::add_facet_traction(
                mesh,
                &model.positions,
                &facets,
                t,
                thickness,
                &mut loads,
            );
        } else if let Some(f) = &l.force {
            let f = vector(f, format!("{key}.force"))?;
            for &i in nodes {
                for d in 0..D {
                    loads[i][d] += f[d] / nodes.len() as f64;
                }
            }
        } else if let Some(b) = &l.body_force {
            let b = vector(b, format!("{key}.body_force"))?;
            for &i in nodes {
                for d in 0..D {
                    loads[i][d] += b[d] * volume[i];
                }
            }
        }
        parts.push((loads, l.ramp));
    }
    Ok(parts)
}
