//! A mesh case's run (`geometry.mesh`, `solver.type = "static"`): build, one sparse
//! solve, then the outputs a lattice run writes, drawn on the mesh: final.csv per node
//! (with the smoothed stress), history.csv (one row), summary.json (with its `mesh`
//! block), `vtu/step_000001.vtu` with the true cells, and the pictures.

use super::summary::{MeshSummary, ModelSummary, ObserverSummary, SolverDetails, Summary};
use super::{write, NodeFields, RunError, RunOptions, RunResult};
use crate::case::mesh::{mesh_setup, MeshSetup};
use crate::case::CaseSpec;
use crate::coupling::mesh_model::von_mises;
use crate::io::Table;
use std::collections::BTreeMap;
use std::time::Instant;

const AXES: [&str; 3] = ["x", "y", "z"];

/// What a mesh case's solve will cost, and which solve `method` means for it.
struct Cost {
    method: crate::solver::statics::Method,
    memory_bytes: f64,
    run_s: f64,
    basis: String,
}

fn cost<const D: usize>(su: &MeshSetup<D>, method: crate::solver::statics::Method) -> Cost {
    use crate::solver::statics::{mesh_direct_limit, Method};
    let unknowns = su
        .prescribed
        .iter()
        .enumerate()
        .filter(|(k, p)| su.model.used[k / D] && p.is_none())
        .count();
    let direct = match method {
        Method::Direct => true,
        Method::Krylov => false,
        Method::Auto => unknowns <= mesh_direct_limit(D),
    };
    // The process (16 MiB), the model: its elements, and the mesh's nodes and
    // connectivity (about 40 bytes a node entry of a cell and 30 a node, tags and sets
    // included).
    let mesh = &su.model.mesh;
    let model_bytes = 16.0 * 1048576.0
        + su.model.elements.heap_bytes() as f64
        + 40.0 * mesh.connectivity.len() as f64
        + 30.0 * mesh.nodes.len() as f64;
    // The moment correction of the PD points: about 150 CG iterations over the bonds,
    // 2e-8 s a bond each (70 over the coupled hole strip's 81,048 bonds took 0.1 s, 139
    // over the coupled plate's 39,159 most of its 0.26 s).
    let correction_s = su
        .model
        .bonds
        .as_ref()
        .map_or(0.0, |b| 150.0 * b.len() as f64 * 2e-8);
    // Reading the mesh and writing the outputs (pictures, VTU): 0.04 s for the shipped
    // FEM strip.
    const FIXED_S: f64 = 0.04;
    if direct {
        let n = unknowns.max(1) as f64;
        // Peak memory and time of the LU, fitted to measured solves: in 2D the lattice's
        // fit, for the rows' node blocks against its 44.5 (the coupled hole strip: 13
        // blocks, 21,351 unknowns, 173 MiB and 0.22 s); in 3D the tetrahedral cube of
        // scripts/mesh_static_bench.sh, 20,717 / 59,201 / 110,325 unknowns: 0.61 / 3.2 /
        // 9.0 GiB and 1.1 / 11.9 / 78 s (the fill grows as n^1.6).
        let (bytes, seconds) = if D == 2 {
            let blocks = su.model.coupled_blocks() as f64 / su.model.used_nodes().max(1) as f64;
            let (b, t) = super::plan::direct_cost(n, 2);
            let sparsity = (blocks / 44.5).min(1.0);
            (b * sparsity, t * sparsity)
        } else {
            (77.0 * n.powf(1.6), 1.1e-11 * n.powf(2.55))
        };
        Cost {
            method: Method::Direct,
            memory_bytes: bytes + model_bytes,
            run_s: FIXED_S + seconds + correction_s,
            basis: format!("one sparse LU of {unknowns} unknowns (fill fitted to measured solves)"),
        }
    } else {
        // The matrix and its ILU(0) factor (value and column, 16 bytes a non-zero each),
        // the assembly's blocks once more, and BiCGSTAB's eight vectors. About 5 ns a
        // non-zero an iteration (four passes: two products, two triangular solves) and
        // 300 iterations: 124–398 were measured on the shipped meshes and 255 on a
        // 10⁶-tetrahedron cube (docs/performance.md).
        let nonzeros = su.model.coupled_blocks() as f64 * (D * D) as f64;
        const ITERATIONS: f64 = 300.0;
        Cost {
            method: Method::Krylov,
            memory_bytes: nonzeros * 48.0 + unknowns as f64 * 64.0 + model_bytes,
            run_s: FIXED_S + nonzeros * ITERATIONS * 5e-9 + correction_s,
            basis: format!(
                "BiCGSTAB + ILU(0) on {unknowns} unknowns, about {nonzeros:.2e} non-zeros, {ITERATIONS} iterations assumed"
            ),
        }
    }
}

/// Refuses a solve whose estimated memory exceeds what the machine has; else the
/// method it will use.
fn fits(c: &Cost) -> Result<crate::solver::statics::Method, crate::InputError> {
    let Some(avail) = crate::memory::available_memory() else {
        return Ok(c.method);
    };
    if c.memory_bytes <= 0.9 * avail {
        return Ok(c.method);
    }
    let gib = |b: f64| b / 1073741824.0;
    let fix = if c.method == crate::solver::statics::Method::Direct {
        "use solver.method = \"krylov\" (BiCGSTAB + ILU(0) needs far less), or a coarser mesh"
    } else {
        "use a coarser mesh"
    };
    Err(crate::InputError::new(
        "solver.method",
        format!(
            "the solve needs about {:.1} GiB ({}), but this machine has {:.1} GiB available",
            gib(c.memory_bytes),
            c.basis,
            gib(avail)
        ),
        fix,
    ))
}

/// What `pdfem check` reports of a mesh case.
pub(super) fn check<const D: usize>(
    case: &CaseSpec,
) -> Result<super::CheckReport, crate::InputError> {
    let (su, (method, _)): (MeshSetup<D>, _) = setup(case)?;
    let c = cost(&su, method);
    fits(&c)?;
    Ok(super::CheckReport {
        model: model_summary(case, &su),
        solver: "static".into(),
        time_step_s: None,
        steps: 1,
        memory_mib: c.memory_bytes / 1048576.0,
        estimated_run_s: c.run_s,
        estimate_basis: c.basis,
        available_memory_mib: crate::memory::available_memory().map(|a| a / 1048576.0),
        node_sets: su
            .sets
            .iter()
            .map(|(k, v)| format!("{k} ({} nodes)", v.len()))
            .collect(),
    })
}

/// The solver's keys checked as a lattice run's are (a key another solver reads is an
/// error), then the mesh case built.
fn setup<const D: usize>(
    case: &CaseSpec,
) -> Result<(MeshSetup<D>, (crate::solver::statics::Method, f64)), crate::InputError> {
    let (_, settings) = super::plan::validate(case)?;
    let method = match settings {
        crate::case::solver::SolverSettings::Static(s) => (s.method, s.tolerance),
        _ => (crate::solver::statics::Method::Direct, 0.0),
    };
    Ok((mesh_setup(case)?, method))
}

fn model_summary<const D: usize>(case: &CaseSpec, su: &MeshSetup<D>) -> ModelSummary {
    let m = &su.model;
    let mesh = &m.mesh;
    let bonds = m.bonds.as_ref();
    ModelSummary {
        case: case.name.clone(),
        dimension: D,
        setting: m.setting.name().to_string(),
        formulation: if bonds.is_some() { "bond-based" } else { "fem" }.into(),
        kernel: bonds.map_or(String::new(), |b| b.kernel.name().to_string()),
        nodes: m.used_nodes(),
        pd_points: m.pd_points(),
        fem_nodes: m.used_nodes() - m.pd_points(),
        bonds: bonds.map_or(0, |b| b.len() as u64),
        elements: m.elements.len(),
        micromodulus_c0: m.c0,
        calibration_factors: Vec::new(),
        critical_stretch: None,
        lattice_fracture_energy_ratio: None,
        stable_time_step_s: None,
        stable_time_step_pd_s: None,
        stable_time_step_fem_s: None,
        lattice: None,
        mesh: Some(MeshSummary {
            file: su.file.display().to_string(),
            elements: m.elements.len(),
            nodes: m.used_nodes(),
            element_types: m.elements.kinds.iter().fold(BTreeMap::new(), |mut acc, k| {
                *acc.entry(k.name().to_string()).or_insert(0) += 1;
                acc
            }),
            physical_groups: mesh
                .physical
                .iter()
                .map(|g| (g.name.clone(), g.dim))
                .collect(),
            moment_correction: bonds.and_then(|b| b.correction).map(|r| {
                super::summary::MomentSummary {
                    constrained_points: r.constrained,
                    iterations: r.iterations,
                    initial_residual: r.initial_residual,
                    residual: r.residual,
                    weight_range: [r.weight_range.0, r.weight_range.1],
                }
            }),
        }),
    }
}

/// Runs a mesh case into `opts.out` (already locked and cleared by the caller).
pub(super) fn run<const D: usize>(
    case: &CaseSpec,
    opts: &RunOptions,
) -> Result<RunResult, RunError> {
    let t0 = Instant::now();
    if crate::distributed::world().is_some_and(|w| w.1 > 1) {
        return Err(crate::InputError::new(
            "mpirun -np",
            "a mesh case runs on one process",
            "run it without mpirun",
        )
        .into());
    }
    if opts.checkpoint.is_some() || opts.resume {
        return Err(crate::InputError::new(
            "solver.type",
            "a static solve of a mesh keeps no checkpoint",
            "leave out --checkpoint-every",
        )
        .into());
    }
    let (su, (method, tolerance)): (MeshSetup<D>, _) = setup(case)?;
    let method = fits(&cost(&su, method))?;
    if !opts.quiet {
        eprintln!(
            "pdfem: {} — mesh {} ({} elements, {} nodes), static solve",
            case.name,
            su.file.display(),
            su.model.elements.len(),
            su.model.used_nodes()
        );
    }
    if !opts.case_text.is_empty() {
        write(&opts.out.join("case.toml"), opts.case_text.as_bytes())?;
    }
    let sol = crate::solver::statics::solve_mesh(&su.model, &su.prescribed, &su.loads, (method, tolerance)).map_err(|e| {
        if e.0.starts_with(crate::solver::statics::INTERRUPTED) {
            RunError::Stopped(e.0.clone())
        } else {
            RunError::Input(crate::InputError::new(
                "solver",
                e.0.clone(),
                "a mesh model needs displacement constraints ([[bc]]) that hold every rigid motion, e.g. symmetry planes",
            ))
        }
    })?;
    let model = &su.model;
    let u = &sol.u;
    let (history, observers) = history(&su, u);
    write(&opts.out.join("history.csv"), history.to_csv().as_bytes())?;
    // final.csv: the columns of a lattice run's, then the node's tag in the mesh file
    // and its smoothed stress.
    let stress = model.nodal_stress(u);
    let nu = model.material.poisson_ratio;
    let mises: Vec<f64> = stress
        .iter()
        .map(|s| von_mises(s, model.setting, nu))
        .collect();
    let used: Vec<usize> = (0..model.nodes()).filter(|&i| model.used[i]).collect();
    let nodes = NodeFields {
        dim: D,
        position: used.iter().flat_map(|&i| model.positions[i]).collect(),
        kind: used
            .iter()
            .map(|&i| match model.kind[i] {
                crate::lattice::NodeKind::Pd => NodeFields::PD,
                _ => NodeFields::FEM,
            })
            .collect(),
        displacement: used
            .iter()
            .flat_map(|&i| (0..D).map(move |d| u[d][i]))
            .collect(),
        max_stretch: vec![0.0; used.len()],
        damage: vec![0.0; used.len()],
    };
    write(
        &opts.out.join("final.csv"),
        final_csv::<D>(&nodes, model, &used, &stress, &mises).as_bytes(),
    )?;
    // The snapshot with the true cells.
    let cell_stress: Vec<Vec<f64>> = (0..model.elements.len())
        .map(|e| model.elements.stress(e, u))
        .collect();
    let vtu_dir = opts.out.join("vtu");
    std::fs::create_dir_all(&vtu_dir).map_err(|e| RunError::Io(vtu_dir.clone(), e))?;
    let mut buf = Vec::new();
    crate::io::vtu::write_mesh_vtu(&mut buf, model, u, &stress, &cell_stress)
        .map_err(|e| RunError::Io(vtu_dir.clone(), e))?;
    write(&vtu_dir.join("step_000001.vtu"), &buf)?;
    write(
        &opts.out.join("series.pvd"),
        crate::io::vtu::pvd(&[(1.0, "vtu/step_000001.vtu".into())]).as_bytes(),
    )?;
    let pictures = crate::io::pictures::mesh_fields(&opts.out, &case.name, model, u, &mises)
        .map_err(|e| RunError::Io(opts.out.clone(), e))?;
    let exact = super::outputs::exact_field_for::<D>(case, model.setting, &model.material)?;
    let reference = reference_errors(model, &used, &sol, exact);
    let summary = Summary {
        model: model_summary(case, &su),
        solver: "static".into(),
        steps: 1,
        time_step_s: None,
        wall_s: t0.elapsed().as_secs_f64(),
        broken_bonds: 0,
        bonds_opened: None,
        max_damage: 0.0,
        completed: true,
        interrupted: false,
        converged: Some(true),
        observers: (!observers.is_empty()).then_some(observers),
        energy_balance: None,
        crack: None,
        reference,
        adaptive: None,
        graded: None,
        pictures,
        details: SolverDetails {
            method: Some(
                if sol.iterations.is_some() {
                    "krylov"
                } else {
                    "direct"
                }
                .into(),
            ),
            iterations: sol.iterations,
            unknowns: Some(sol.unknowns),
            nonzeros: Some(sol.nonzeros),
            relative_residual: Some(sol.relative_residual),
            solve_wall_s: Some(sol.solve_s),
            rigid_motion_removed: Some(sol.rigid_motion_removed),
            ..Default::default()
        },
    };
    let json = serde_json::to_string_pretty(&summary)
        .map_err(|e| RunError::Io(opts.out.clone(), std::io::Error::other(e)))?;
    write(&opts.out.join("summary.json"), json.as_bytes())?;
    if !opts.quiet {
        eprintln!(
            "pdfem: solved {} unknowns in {:.2} s (residual {:.1e}); outputs in {}",
            sol.unknowns,
            sol.solve_s,
            sol.relative_residual,
            opts.out.display()
        );
    }
    Ok(RunResult {
        summary,
        history,
        nodes: if opts.files_only {
            NodeFields::default()
        } else {
            nodes
        },
    })
}

/// history.csv's one row: the reactions (the force the supports apply, −Σ f_int) and
/// mean displacements of the reaction sets, and the probes; with the reactions' peaks.
fn history<const D: usize>(
    su: &MeshSetup<D>,
    u: &[Vec<f64>; D],
) -> (Table, BTreeMap<String, ObserverSummary>) {
    let forces = su.model.internal_forces(u);
    let mut columns = vec!["step".to_string()];
    let mut row = vec![1.0];
    let mut observers = BTreeMap::new();
    for (name, nodes) in &su.reactions {
        let f: [f64; D] =
            std::array::from_fn(|d| -nodes.iter().map(|&i| forces[i][d]).sum::<f64>());
        for d in 0..D {
            columns.push(format!("{name}_f{}_N", AXES[d]));
            row.push(f[d]);
        }
        for d in 0..D {
            columns.push(format!("{name}_u{}_m", AXES[d]));
            row.push(nodes.iter().map(|&i| u[d][i]).sum::<f64>() / nodes.len() as f64);
        }
        let peak = f.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        observers.insert(
            name.clone(),
            ObserverSummary {
                peak_n: peak,
                peak_step: Some(1),
                ..Default::default()
            },
        );
    }
    for (name, i) in &su.probes {
        for d in 0..D {
            columns.push(format!("{name}_u{}_m", AXES[d]));
            row.push(u[d][*i]);
        }
    }
    let mut history = Table::new(columns);
    history.rows.push(row);
    (history, observers)
}

/// Errors against the case's exact field over the `used` nodes; a free body's against
/// the field without its rigid motion, as the solution has none.
fn reference_errors<const D: usize>(
    model: &crate::coupling::mesh_model::MeshModel<D>,
    used: &[usize],
    sol: &crate::solver::statics::MeshSolution<D>,
    exact: Option<super::outputs::BoxedField<D>>,
) -> Option<super::ReferenceErrors> {
    let u = &sol.u;
    exact.map(|exact| {
        let position = |k: usize| model.positions[used[k]];
        let uu: [Vec<f64>; D] = std::array::from_fn(|d| used.iter().map(|&i| u[d][i]).collect());
        // A free body's solution has no rigid motion: neither has the field it is
        // compared with.
        let fit = sol.rigid_motion_removed.then(|| {
            crate::solver::statics::RigidFit::over(
                used,
                |i| model.positions[i],
                |i| exact(&model.positions[i]),
            )
        });
        let free = |x: &[f64; D]| {
            let mut e = exact(x);
            if let Some(f) = &fit {
                let r = f.at(x);
                for d in 0..D {
                    e[d] -= r[d];
                }
            }
            e
        };
        let exact: super::outputs::ExactField<'_, D> = &free;
        let scale = super::outputs::reference_scale(&position, &exact, 0..used.len());
        super::outputs::ReferenceScan::of(&position, &uu, (exact, scale), 0..used.len())
            .errors(&position)
    })
}

fn final_csv<const D: usize>(
    nodes: &NodeFields,
    model: &crate::coupling::mesh_model::MeshModel<D>,
    used: &[usize],
    stress: &[Vec<f64>],
    mises: &[f64],
) -> String {
    let csv = nodes.to_csv();
    let voigt: Vec<String> = (0..D)
        .map(|d| format!("s{}{}", AXES[d], AXES[d]))
        .chain(
            crate::fem::element::shear_pairs(D)
                .into_iter()
                .map(|(p, q)| format!("s{}{}", AXES[p], AXES[q])),
        )
        .collect();
    let mut out = String::with_capacity(csv.len() * 2);
    for (k, line) in csv.lines().enumerate() {
        out.push_str(line);
        if k == 0 {
            out.push_str(",node_tag");
            for v in &voigt {
                out.push_str(&format!(",{v}_Pa"));
            }
            out.push_str(",von_mises_Pa");
        } else {
            let i = used[k - 1];
            out.push_str(&format!(",{}", model.mesh.node_tags[i]));
            for s in &stress[i] {
                out.push_str(&format!(",{s:e}"));
            }
            out.push_str(&format!(",{:e}", mises[i]));
        }
        out.push('\n');
    }
    out
}
