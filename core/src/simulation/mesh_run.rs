//! A mesh case's run (`geometry.mesh`): build, then one sparse solve
//! (`solver.type = "static"`) or fracture in implicit load steps (`"quasi-static"`,
//! `mode = "implicit"`: solver::implicit_mesh), then the outputs a lattice run writes,
//! drawn on the mesh: final.csv per node (with the smoothed stress, and damage),
//! history.csv, summary.json (with its `mesh` block), `vtu/step_000001.vtu` with the
//! true cells, and the pictures. It is not a run-loop family: those act on the
//! lattice's `Model` (docs/architecture.md).

use super::summary::{MeshSummary, ModelSummary, ObserverSummary, SolverDetails, Summary};
use super::{write, NodeFields, RunError, RunOptions, RunResult};
use crate::case::mesh::{mesh_setup, MeshSetup};
use crate::case::solver::QuasiStaticSettings;
use crate::case::CaseSpec;
use crate::coupling::mesh_model::{von_mises, MeshModel};
use crate::io::Table;
use crate::lattice::NodeKind;
use crate::material::Setting;
use crate::solver::implicit_mesh::MeshImplicitSteps;
use crate::solver::mesh_relax::MeshAdrSteps;
use std::collections::BTreeMap;
use std::time::Instant;

const AXES: [&str; 3] = ["x", "y", "z"];

/// What a mesh case's run will cost, and which solve `method` means for it.
struct Cost {
    method: crate::solver::statics::Method,
    memory_bytes: f64,
    run_s: f64,
    basis: String,
}

/// The solves a fracture run is assumed to make beyond its load steps: a crack that
/// runs re-solves at one load about once per cell it crosses (the 0.5 mm hole plate
/// mesh: 90 solves, 16 of them factorisations, in 39 s; the estimate, one full solve's
/// time for each, gives 42 s).
const ASSUMED_RESOLVES: f64 = 100.0;

/// What a mesh case's run, as `plan` says, will cost.
fn cost<const D: usize>(su: &MeshSetup<D>, plan: &Plan) -> Cost {
    match plan {
        Plan::Static(method, _) => {
            let (c, solve_s) = solve_cost(su, *method);
            Cost {
                run_s: c.run_s + solve_s,
                ..c
            }
        }
        Plan::Explicit { steps, .. } => explicit_cost(su, *steps),
        Plan::Adr(a) => {
            // ADR takes of the order of the stiffness's condition number's square root
            // in iterations, up to its cap: 30 iterations a node across the model's
            // width is what the coupled plate of example 1 takes (docs/validation.md).
            let across = (su.model.used_nodes() as f64).powf(1.0 / D as f64);
            let iterations = (30.0 * across).min(a.max_iterations as f64).max(1.0) as u64;
            let c = explicit_cost(su, iterations);
            // An iteration's linear forces build each bond's stiffness block: about four
            // explicit steps' work (1.7 ms an iteration on that plate, 2 threads).
            const PER_STEP: f64 = 4.0;
            Cost {
                run_s: 0.05 + PER_STEP * (c.run_s - 0.05),
                basis: format!(
                    "about {iterations} relaxation iterations assumed, each about {PER_STEP} explicit steps: {}",
                    c.basis
                ),
                ..c
            }
        }
        Plan::Steps(q) if q.mode == crate::case::solver::QuasiStaticMode::Stepped => {
            // Each ADR iteration is one explicit step's sweep (the nonlinear forces);
            // iterations a relaxation as for a linear ADR solve, a relaxation a load step
            // and as many again as a running crack re-relaxes.
            let across = (su.model.used_nodes() as f64).powf(1.0 / D as f64);
            let per = (30.0 * across).min(q.adr.max_iterations as f64).max(1.0);
            let relaxations = q.steps as f64 + ASSUMED_RESOLVES;
            let c = explicit_cost(su, (per * relaxations) as u64);
            Cost {
                basis: format!(
                    "about {per:.0} iterations a relaxation and {relaxations:.0} relaxations assumed: {}",
                    c.basis
                ),
                ..c
            }
        }
        Plan::Steps(q) => {
            let (c, solve_s) = solve_cost(su, q.implicit.method);
            Cost {
                run_s: c.run_s + solve_s * (1.0 + ASSUMED_RESOLVES),
                basis: format!(
                    "{}, solved 1 + {ASSUMED_RESOLVES} times (the load steps reuse a solution until a bond breaks; a running crack re-solves about once a cell)",
                    c.basis
                ),
                ..c
            }
        }
    }
}

/// What an explicit run of `steps` steps costs: the bond sweep and the element sweep
/// (each element's forces gathered at each of its corners), with the model and eight
/// vectors in memory.
fn explicit_cost<const D: usize>(su: &MeshSetup<D>, steps: u64) -> Cost {
    let m = &su.model;
    let bonds = m.bonds.as_ref().map_or(0, |b| b.len()) as f64;
    let entries = m.mesh.connectivity.len() as f64;
    let per_step = BOND_S * bonds + ENTRY_S * entries * (2 * D) as f64;
    let bytes = 16.0 * 1048576.0
        + m.elements.heap_bytes() as f64
        + 40.0 * entries
        + 30.0 * m.nodes() as f64
        + bonds * (8.0 * (D as f64 + 4.0) + 1.0)
        + 8.0 * 8.0 * (D * m.nodes()) as f64;
    Cost {
        method: crate::solver::statics::Method::Auto,
        memory_bytes: bytes,
        run_s: 0.05 + steps as f64 * per_step,
        basis: format!(
            "{steps} steps over {bonds:.0} bonds and {} elements, {BOND_S:.0e} s a bond and {ENTRY_S:.0e} s an element entry a step",
            m.elements.len()
        ),
    }
}

/// Seconds a bond an explicit step on a mesh, 2 threads: 5.6–6.7 ns on the 0.5 mm hole
/// plate mesh (docs/performance.md, "Explicit steps on a mesh against the lattice").
const BOND_S: f64 = 6e-9;
/// Seconds an element's node entry (times 2D) an explicit step.
const ENTRY_S: f64 = 2e-9;

/// What one solve costs: the run's cost without the solve (its `run_s`), and the
/// solve's time (s).
fn solve_cost<const D: usize>(
    su: &MeshSetup<D>,
    method: crate::solver::statics::Method,
) -> (Cost, f64) {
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
    // With the LPS two corrections, the dilatation's about twice the pair's iterations
    // (271 and 120 on the coupled plate).
    let corrections = if su.model.lps.is_some() { 3.0 } else { 1.0 };
    let correction_s = su
        .model
        .bonds
        .as_ref()
        .map_or(0.0, |b| corrections * 150.0 * b.len() as f64 * 2e-8);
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
            // Bond-based rows stay below the lattice's blocks; the LPS's reach 2δ and
            // hold several times as many, and the fit scales with them.
            let sparsity = if su.model.lps.is_some() {
                blocks / 44.5
            } else {
                (blocks / 44.5).min(1.0)
            };
            (b * sparsity, t * sparsity)
        } else {
            (77.0 * n.powf(1.6), 1.1e-11 * n.powf(2.55))
        };
        (
            Cost {
                method: Method::Direct,
                memory_bytes: bytes + model_bytes,
                run_s: FIXED_S + correction_s,
                basis: format!(
                    "one sparse LU of {unknowns} unknowns (fill fitted to measured solves)"
                ),
            },
            seconds,
        )
    } else {
        // The matrix and its ILU(0) factor (value and column, 16 bytes a non-zero each),
        // the assembly's blocks once more, and BiCGSTAB's eight vectors. About 5 ns a
        // non-zero an iteration (four passes: two products, two triangular solves) and
        // 300 iterations: 124–398 were measured on the shipped meshes and 255 on a
        // 10⁶-tetrahedron cube (docs/performance.md).
        let nonzeros = su.model.coupled_blocks() as f64 * (D * D) as f64;
        const ITERATIONS: f64 = 300.0;
        (
            Cost {
                method: Method::Krylov,
                memory_bytes: nonzeros * 48.0 + unknowns as f64 * 64.0 + model_bytes,
                run_s: FIXED_S + correction_s,
                basis: format!(
                    "BiCGSTAB + ILU(0) on {unknowns} unknowns, about {nonzeros:.2e} non-zeros, {ITERATIONS} iterations assumed"
                ),
            },
            nonzeros * ITERATIONS * 5e-9,
        )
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
    let (su, plan): (MeshSetup<D>, Plan) = setup(case)?;
    let c = cost(&su, &plan);
    fits(&c)?;
    let (solver, steps, time_step_s) = match &plan {
        Plan::Static(..) => ("static", 1, None),
        Plan::Steps(q) => ("quasi-static", q.steps, None),
        Plan::Explicit { dt, steps, .. } => ("explicit", *steps, Some(*dt)),
        Plan::Adr(_) => ("adr", 0, None),
    };
    Ok(super::CheckReport {
        model: model_summary(case, &su),
        solver: solver.into(),
        time_step_s,
        steps,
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
fn setup<const D: usize>(case: &CaseSpec) -> Result<(MeshSetup<D>, Plan), crate::InputError> {
    use crate::case::solver::{QuasiStaticMode, SolverSettings};
    let (_, settings) = super::plan::validate(case)?;
    // The keys a mesh does not read are refused before the mesh is read and its
    // moments corrected (seconds on a large part).
    if let SolverSettings::QuasiStatic(q) = &settings {
        if q.mode == QuasiStaticMode::PerIteration {
            return Err(crate::InputError::new(
                "solver.mode",
                "`per-iteration` loading does not run on a mesh",
                "use mode = \"implicit\" (each equilibrium one linear solve, from bond break to bond break) or \"stepped\" (ADR load steps)",
            ));
        }
        let s = &case.solver;
        // Name the key the case gave, so the error points at its own line.
        let given = [
            ("solver.cascade_patch", s.cascade_patch.is_some()),
            ("solver.cascade_tolerance", s.cascade_tolerance.is_some()),
            (
                "solver.cascade_certificate",
                s.cascade_certificate.is_some(),
            ),
            ("solver.cascade_recycle", s.cascade_recycle.is_some()),
        ];
        if let Some(&(key, _)) = given.iter().find(|(_, set)| *set) {
            return Err(crate::InputError::new(
                key,
                "a mesh's re-solves are whole-model solves to solver.tolerance (the exact path): the lattice's cascade patches, their tolerance, certificate and recycled starts do not apply",
                "leave cascade_patch, cascade_tolerance, cascade_certificate and cascade_recycle out of a mesh case",
            ));
        }
    }
    let su = mesh_setup(case)?;
    let plan = match settings {
        SolverSettings::Static(s) => Plan::Static(s.method, s.tolerance),
        SolverSettings::QuasiStatic(q) => {
            if su.model.bonds.is_none() {
                return Err(crate::InputError::new(
                    "pd.regions",
                    "a quasi-static fracture run needs bonds, and this mesh case has no PD points",
                    "give the region where the crack may run as PD: [pd] regions = [{ physical = \"NAME\" }] and horizon",
                ));
            }
            Plan::Steps(q)
        }
        SolverSettings::Explicit(e) => {
            // The step count and time step are checked here, as a lattice case's are.
            let (dt, steps) = super::plan::time_steps_for(case, su.model.stable_time_step())?;
            Plan::Explicit {
                damping: e.damping,
                dt,
                steps,
            }
        }
        SolverSettings::Adr(a) => {
            if !a.linear {
                return Err(crate::InputError::new(
                    "solver.linear",
                    "an ADR solve on a mesh relaxes the linear model (the static solvers' K u = f); its nonlinear bond forces do not run yet",
                    "leave solver.linear out (true)",
                ));
            }
            if (0..su.model.nodes())
                .all(|i| !su.model.used[i] || (0..D).all(|d| su.prescribed[i * D + d].is_none()))
            {
                return Err(crate::InputError::new(
                    "bc",
                    "an ADR solve of a body that nothing holds drifts with its rigid motion",
                    "prescribe displacements ([[bc]]) that hold every rigid motion, e.g. symmetry planes, or use solver.type = \"static\", which pins a free body",
                ));
            }
            Plan::Adr(a)
        }
    };
    Ok((su, plan))
}

/// What a mesh run does.
enum Plan {
    /// One solve: method and Krylov tolerance.
    Static(crate::solver::statics::Method, f64),
    /// Fracture in implicit load steps.
    Steps(QuasiStaticSettings),
    /// Explicit dynamics: mass-proportional damping (1/s), time step (s), steps.
    Explicit { damping: f64, dt: f64, steps: u64 },
    /// Linear statics by adaptive dynamic relaxation.
    Adr(crate::solver::adr::AdrSettings),
}

pub(super) fn model_summary<const D: usize>(case: &CaseSpec, su: &MeshSetup<D>) -> ModelSummary {
    // The explicit step's limits, as a lattice case reports them for any solver.
    let step = su.model.stable_time_step();
    let m = &su.model;
    let mesh = &m.mesh;
    let bonds = m.bonds.as_ref();
    ModelSummary {
        case: case.name.clone(),
        dimension: D,
        setting: m.setting.name().to_string(),
        formulation: match (bonds.is_some(), m.lps.is_some()) {
            (true, true) => "lps",
            (true, false) => "bond-based",
            _ => "fem",
        }
        .into(),
        kernel: bonds.map_or(String::new(), |b| b.kernel.name().to_string()),
        precision: "f64".into(),
        nodes: m.used_nodes(),
        pd_points: m.pd_points(),
        fem_nodes: m.used_nodes() - m.pd_points(),
        bonds: bonds.map_or(0, |b| b.len() as u64),
        elements: m.elements.len(),
        micromodulus_c0: m.c0,
        calibration_factors: Vec::new(),
        critical_stretch: su.critical_stretch,
        lattice_fracture_energy_ratio: None,
        stable_time_step_s: Some(step.limit()).filter(|t| t.is_finite()),
        stable_time_step_pd_s: Some(step.pd).filter(|t| t.is_finite()),
        stable_time_step_fem_s: Some(step.fem).filter(|t| t.is_finite()),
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
            moment_correction: bonds.and_then(|b| b.correction).map(moment_summary),
            dilatation_correction: m
                .lps
                .as_ref()
                .and_then(|l| l.correction)
                .map(moment_summary),
            crack_paths: bonds.map(|b| {
                // End directions over four horizons of crack.
                crate::observe::crack_paths::crack_paths(
                    &m.positions,
                    &b.damage(),
                    |i, out| {
                        out.extend(
                            b.neighbour[b.start[i]..b.start[i + 1]]
                                .iter()
                                .map(|&j| j as usize),
                        )
                    },
                    4.0 * b.horizon,
                )
            }),
        }),
    }
}

fn moment_summary(r: crate::pd::irregular::MomentReport) -> super::summary::MomentSummary {
    super::summary::MomentSummary {
        constrained_points: r.constrained,
        iterations: r.iterations,
        initial_residual: r.initial_residual,
        residual: r.residual,
        weight_range: [r.weight_range.0, r.weight_range.1],
    }
}

/// Runs a mesh case into `opts.out` (already locked and cleared by the caller): one
/// static solve, or fracture in implicit load steps.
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
            "a mesh case keeps no checkpoint",
            "leave out --checkpoint-every",
        )
        .into());
    }
    let (su, plan): (MeshSetup<D>, Plan) = setup(case)?;
    fits(&cost(&su, &plan))?;
    match plan {
        Plan::Static(method, tolerance) => run_static(case, opts, su, (method, tolerance), t0),
        Plan::Steps(q) => run_steps(case, opts, su, q, t0),
        Plan::Explicit { damping, .. } => super::mesh_explicit::run(case, opts, su, damping, t0),
        Plan::Adr(a) => run_adr(case, opts, su, a, t0),
    }
}

/// A solver error of a mesh run as the run reports it.
/// A failed mesh solve: stopped by a signal as the lattice's ([`super::static_failure`]:
/// exit 130, "stopped by a signal during …"), otherwise a singular system, which on a
/// mesh means the constraints leave a rigid motion free.
fn solve_error(e: crate::solver::statics::StaticError) -> RunError {
    if e.0.starts_with(crate::solver::statics::INTERRUPTED) {
        return super::static_failure(e);
    }
    RunError::Input(crate::InputError::new(
        "solver",
        e.0,
        "a mesh model needs displacement constraints ([[bc]]) that hold every rigid motion, e.g. symmetry planes",
    ))
}

fn run_static<const D: usize>(
    case: &CaseSpec,
    opts: &RunOptions,
    su: MeshSetup<D>,
    (method, tolerance): (crate::solver::statics::Method, f64),
    t0: Instant,
) -> Result<RunResult, RunError> {
    announce(case, opts, &su, "static solve")?;
    let sol = crate::solver::statics::solve_mesh(
        &su.model,
        &su.prescribed,
        &su.loads,
        (method, tolerance),
    )
    .map_err(solve_error)?;
    let method = if sol.iterations.is_some() {
        "krylov"
    } else {
        "direct"
    };
    let details = SolverDetails {
        method: Some(method.into()),
        iterations: sol.iterations,
        unknowns: Some(sol.unknowns),
        nonzeros: Some(sol.nonzeros),
        relative_residual: Some(sol.relative_residual),
        solve_wall_s: Some(sol.solve_s),
        rigid_motion_removed: Some(sol.rigid_motion_removed),
        ..Default::default()
    };
    let said = format!(
        "pdfem: solved {} unknowns in {:.2} s (residual {:.1e}); outputs in {}",
        sol.unknowns,
        sol.solve_s,
        sol.relative_residual,
        opts.out.display()
    );
    finish_solve(
        case,
        opts,
        &su,
        &sol,
        ("static", details, true, 1),
        t0,
        said,
    )
}

/// The start of a one-solve mesh run: its banner with `what` (unless quiet), and the
/// case's text as case.toml.
fn announce<const D: usize>(
    case: &CaseSpec,
    opts: &RunOptions,
    su: &MeshSetup<D>,
    what: &str,
) -> Result<(), RunError> {
    if !opts.quiet {
        eprintln!("{}, {what}", banner(case, su));
    }
    if !opts.case_text.is_empty() {
        write(&opts.out.join("case.toml"), opts.case_text.as_bytes())?;
    }
    Ok(())
}

/// Linear statics on a mesh by adaptive dynamic relaxation (solver::adr over
/// solver::mesh_relax): the lattice's relaxation, its rules and defaults, on the mesh's
/// forces.
fn run_adr<const D: usize>(
    case: &CaseSpec,
    opts: &RunOptions,
    mut su: MeshSetup<D>,
    settings: crate::solver::adr::AdrSettings,
    t0: Instant,
) -> Result<RunResult, RunError> {
    announce(case, opts, &su, "ADR")?;
    let n = su.model.nodes();
    let loading = adr_loading(&su);
    let rows = crate::solver::mesh_relax::row_sums(&su.model);
    let mut relaxed =
        crate::solver::mesh_relax::MeshRelax::new(&mut su.model, &rows, f64::INFINITY);
    let settings = crate::solver::adr::AdrSettings {
        stop_on_signal: true,
        ..settings
    };
    let mut adr = crate::solver::adr::Adr::new(&relaxed, &loading, settings);
    let mut state = crate::solver::State::<D>::at_rest(n);
    let every = case.output.history_every.unwrap_or(100).max(1);
    let mut last = Instant::now();
    let quiet = opts.quiet;
    let rep = adr.relax(
        &mut relaxed,
        &loading,
        1.0,
        &mut state,
        every,
        |it, inc, res| {
            if !quiet && last.elapsed().as_secs_f64() > 2.0 {
                last = Instant::now();
                crate::progress::line(format_args!(
                    "ADR iteration {it}: max increment {inc:.3e} m, relative residual {res:.3e}"
                ));
            }
        },
    );
    if !rep.converged && crate::signal::requested() {
        return Err(RunError::Stopped(format!(
            "during ADR iteration {}",
            rep.iterations
        )));
    }
    let unknowns = (0..n * D)
        .filter(|&k| su.model.used[k / D] && su.prescribed[k].is_none())
        .count();
    let sol = crate::solver::statics::MeshSolution {
        u: state.u,
        unknowns,
        nonzeros: 0,
        iterations: Some(rep.iterations),
        relative_residual: rep.balance,
        solve_s: rep.wall_s,
        rigid_motion_removed: false,
    };
    let details = SolverDetails {
        iterations: Some(rep.iterations),
        unknowns: Some(unknowns),
        last_increment_m: Some(rep.last_increment),
        relative_residual: Some(rep.balance),
        solve_wall_s: Some(rep.wall_s),
        rigid_motion_removed: Some(false),
        ..Default::default()
    };
    let said = format!(
        "pdfem: ADR {} iterations, converged {} ({} rule), relative residual {:.2e}, {:.2} s; outputs in {}",
        rep.iterations,
        rep.converged,
        adr.settings.stopping.name(),
        rep.balance,
        rep.wall_s,
        opts.out.display()
    );
    let result = finish_solve(
        case,
        opts,
        &su,
        &sol,
        ("adr", details, rep.converged, rep.iterations),
        t0,
        said,
    )?;
    if !rep.converged {
        let why = super::statics::unconverged(adr.settings.stopping, &rep);
        return Err(RunError::NotConverged(opts.out.clone(), why));
    }
    Ok(result)
}

/// The loads and prescribed displacements of a mesh case as ADR applies them (scaled
/// by the load factor of a relaxation).
fn adr_loading<const D: usize>(su: &MeshSetup<D>) -> crate::bc::Loading<D> {
    crate::bc::Loading::<D> {
        constraints: su.constraints.clone(),
        loads: vec![crate::bc::NodalLoad {
            forces: (0..su.model.nodes())
                .filter(|&i| su.loads[i].iter().any(|&f| f != 0.0))
                .map(|i| (i, su.loads[i]))
                .collect(),
            ramp: crate::bc::Ramp::Constant,
        }],
    }
}

/// The outputs of one solve of a mesh model (`sol`), as the static solver and ADR
/// write them: the history, the state files, the summary (`solver`, its details and
/// whether it converged), then the line `said`.
fn finish_solve<const D: usize>(
    case: &CaseSpec,
    opts: &RunOptions,
    su: &MeshSetup<D>,
    sol: &crate::solver::statics::MeshSolution<D>,
    (solver, details, converged, steps): (&str, SolverDetails, bool, u64),
    t0: Instant,
    said: String,
) -> Result<RunResult, RunError> {
    let model = &su.model;
    let u = &sol.u;
    let (history, observers) = history(su, u);
    write(&opts.out.join("history.csv"), history.to_csv().as_bytes())?;
    let (nodes, pictures) = write_state(case, opts, model, u, false)?;
    let used: Vec<usize> = (0..model.nodes()).filter(|&i| model.used[i]).collect();
    let exact = super::outputs::exact_field_for::<D>(case, model.setting, &model.material)?;
    let reference = reference_errors(model, &used, sol, exact);
    let summary = Summary {
        model: model_summary(case, su),
        solver: solver.into(),
        steps,
        time_step_s: None,
        wall_s: t0.elapsed().as_secs_f64(),
        broken_bonds: 0,
        bonds_opened: None,
        max_damage: 0.0,
        completed: true,
        interrupted: false,
        converged: Some(converged),
        observers: (!observers.is_empty()).then_some(observers),
        energy_balance: None,
        crack: None,
        reference,
        adaptive: None,
        graded: None,
        pictures,
        details,
    };
    write_summary(opts, &summary)?;
    if !opts.quiet {
        eprintln!("{said}");
    }
    Ok(run_result(opts, summary, history, nodes))
}

/// The first line a mesh run prints: the case, its mesh and model sizes.
pub(super) fn banner<const D: usize>(case: &CaseSpec, su: &MeshSetup<D>) -> String {
    format!(
        "pdfem: {} — mesh {} ({} elements, {} nodes, {} PD points)",
        case.name,
        su.file.display(),
        su.model.elements.len(),
        su.model.used_nodes(),
        su.model.pd_points(),
    )
}

/// What a mesh run returns: its summary and history, and its node fields unless only
/// the files were asked for.
pub(super) fn run_result(
    opts: &RunOptions,
    summary: Summary,
    history: Table,
    nodes: NodeFields,
) -> RunResult {
    RunResult {
        summary,
        history,
        nodes: if opts.files_only {
            NodeFields::default()
        } else {
            nodes
        },
    }
}

pub(super) fn write_summary(opts: &RunOptions, summary: &Summary) -> Result<(), RunError> {
    let json = serde_json::to_string_pretty(summary)
        .map_err(|e| RunError::Io(opts.out.clone(), std::io::Error::other(e)))?;
    write(&opts.out.join("summary.json"), json.as_bytes())
}

/// final.csv, the VTU of the mesh's cells and the pictures of the state `u`; with
/// `fracture`, each node's damage and largest bond stretch among them.
pub(super) fn write_state<const D: usize>(
    case: &CaseSpec,
    opts: &RunOptions,
    model: &MeshModel<D>,
    u: &[Vec<f64>; D],
    fracture: bool,
) -> Result<(NodeFields, Vec<String>), RunError> {
    // final.csv: the columns of a lattice run's, then the node's tag in the mesh file
    // and its smoothed stress.
    let stress = model.nodal_stress(u);
    let nu = model.material.poisson_ratio;
    let mises: Vec<f64> = stress
        .iter()
        .map(|s| von_mises(s, model.setting, nu))
        .collect();
    let (damage, stretch) = match (&model.bonds, fracture) {
        (Some(b), true) => (b.damage(), max_stretch(model, u)),
        _ => (vec![0.0; model.nodes()], vec![0.0; model.nodes()]),
    };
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
        max_stretch: used.iter().map(|&i| stretch[i]).collect(),
        damage: used.iter().map(|&i| damage[i]).collect(),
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
    let dmg = fracture.then_some(&damage[..]);
    crate::io::vtu::write_mesh_vtu(&mut buf, model, u, &stress, &cell_stress, dmg)
        .map_err(|e| RunError::Io(vtu_dir.clone(), e))?;
    write(&vtu_dir.join("step_000001.vtu"), &buf)?;
    write(
        &opts.out.join("series.pvd"),
        crate::io::vtu::pvd(&[(1.0, "vtu/step_000001.vtu".into())]).as_bytes(),
    )?;
    let pictures = crate::io::pictures::mesh_fields(&opts.out, &case.name, model, u, &mises, dmg)
        .map_err(|e| RunError::Io(opts.out.clone(), e))?;
    Ok((nodes, pictures))
}

/// Per node, the largest stretch (–) of its intact bonds under `u` (0 without bonds).
fn max_stretch<const D: usize>(model: &MeshModel<D>, u: &[Vec<f64>; D]) -> Vec<f64> {
    let Some(b) = &model.bonds else {
        return vec![0.0; model.nodes()];
    };
    (0..model.nodes())
        .map(|i| {
            (b.start[i]..b.start[i + 1])
                .filter(|&k| b.intact[k])
                .map(|k| b.stretch(k, i, u))
                .fold(0.0f64, f64::max)
        })
        .collect()
}

/// The critical stretch of a fracture run on a mesh, refused where it is missing or
/// where nothing loads the body.
fn fracture_criterion<const D: usize>(su: &MeshSetup<D>) -> Result<f64, RunError> {
    let s0 = su.critical_stretch.ok_or_else(|| {
        crate::InputError::new(
            "material.critical_stretch",
            "a quasi-static run breaks bonds, and this case gives no fracture criterion",
            "give material.critical_stretch (s0, –) or material.energy_release_rate (G0, J/m²)",
        )
    })?;
    let loaded = su.prescribed.iter().flatten().any(|&v| v != 0.0)
        || su.loads.iter().flatten().any(|&v| v != 0.0);
    if !loaded {
        return Err(crate::InputError::new(
            "bc",
            "nothing loads the body: every prescribed displacement and load is zero, so no bond ever breaks",
            "prescribe the grip's displacement at the end of the run ([[bc]] value, m); the load steps reach it in equal parts",
        )
        .into());
    }
    Ok(s0)
}

/// The load steps of a fracture run on a mesh.
enum Stepper<const D: usize> {
    /// Implicit: from break load to break load, each a whole-model solve.
    Implicit(MeshImplicitSteps<D>),
    /// ADR load steps, relaxed again while bonds break.
    Adr(MeshAdrSteps<D>),
}

impl<const D: usize> Stepper<D> {
    /// The stepper `q.mode` names for the model of `su`, bonds breaking at `s0` (–).
    fn new(su: &mut MeshSetup<D>, q: &QuasiStaticSettings, s0: f64) -> Self {
        if q.mode == crate::case::solver::QuasiStaticMode::Stepped {
            let loading = adr_loading(su);
            let settings = crate::solver::adr::AdrSettings {
                stop_on_signal: true,
                ..q.adr
            };
            return Stepper::Adr(MeshAdrSteps::new(
                &mut su.model,
                loading,
                settings,
                s0,
                q.max_relaxations,
            ));
        }
        let imp = &q.implicit;
        Stepper::Implicit(MeshImplicitSteps::new(
            &su.model,
            &su.prescribed,
            (imp.method, imp.tolerance),
            imp.break_rule,
            q.max_relaxations,
            s0,
        ))
    }

    /// The load factor reached (–).
    fn factor(&self) -> f64 {
        match self {
            Stepper::Implicit(st) => st.factor,
            Stepper::Adr(st) => st.factor,
        }
    }
    /// Solves (implicit) or relaxations (ADR) so far: history.csv's `solves`.
    fn solves(&self) -> u64 {
        match self {
            Stepper::Implicit(st) => st.solves,
            Stepper::Adr(st) => st.relaxations,
        }
    }
    /// Wall time in the solves or relaxations (s).
    fn solve_s(&self) -> f64 {
        match self {
            Stepper::Implicit(st) => st.solve_s,
            Stepper::Adr(st) => st.solve_s,
        }
    }
}

/// summary.json's solver details of a fracture run.
fn steps_details<const D: usize>(stepper: &Stepper<D>, capped: u64) -> SolverDetails {
    let stepper = match stepper {
        Stepper::Implicit(st) => st,
        Stepper::Adr(st) => {
            return SolverDetails {
                mode: Some("stepped".into()),
                adr_iterations: Some(st.iterations),
                solve_wall_s: Some(st.solve_s),
                steps_at_relaxation_cap: Some(capped),
                ..Default::default()
            }
        }
    };
    SolverDetails {
        mode: Some("implicit".into()),
        method: Some(
            if stepper.resolver.is_some() {
                "direct"
            } else {
                "krylov"
            }
            .into(),
        ),
        factorisations: stepper.resolver.as_ref().map(|r| r.factorisations),
        unknowns: Some(stepper.unknowns),
        solves: Some(stepper.solves),
        solve_wall_s: Some(stepper.solve_s),
        steps_at_relaxation_cap: Some(capped),
        ..Default::default()
    }
}

/// Fracture on a mesh in load steps (`solver.type = "quasi-static"`): implicit
/// (`mode = "implicit"`, solver::implicit_mesh from break to break, a history row at
/// each load step and at each new break load) or ADR (`mode = "stepped"`,
/// solver::mesh_relax, a row at each load step); then the outputs of the last state.
fn run_steps<const D: usize>(
    case: &CaseSpec,
    opts: &RunOptions,
    mut su: MeshSetup<D>,
    q: QuasiStaticSettings,
    t0: Instant,
) -> Result<RunResult, RunError> {
    let s0 = fracture_criterion(&su)?;
    let stepped = q.mode == crate::case::solver::QuasiStaticMode::Stepped;
    if !opts.quiet {
        let how = if stepped { "ADR" } else { "implicit" };
        eprintln!("{}, {how} load steps, s0 = {s0:.5}", banner(case, &su));
    }
    if !opts.case_text.is_empty() {
        write(&opts.out.join("case.toml"), opts.case_text.as_bytes())?;
    }
    let mut stepper = Stepper::new(&mut su, &q, s0);
    let intact = |m: &MeshModel<D>| m.bonds.as_ref().map_or(0, |b| b.count_intact());
    let initial = intact(&su.model);
    let mut columns: Vec<String> = [
        "step",
        "load_factor",
        "solves",
        "broken_bonds",
        "max_damage",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    columns.extend(observer_columns::<D>(&su));
    let mut watch = crack_watch(case, &su.model);
    columns.extend(watch.columns());
    let mut history = Table::new(columns);
    let mut u: [Vec<f64>; D] = std::array::from_fn(|_| vec![0.0; su.model.nodes()]);
    let mut progress = crate::progress::Progress::new(q.steps, opts.quiet);
    let mut capped = 0u64;
    let stopped = |step: u64, history: &Table, model: &MeshModel<D>, u: &[Vec<f64>; D]| {
        stopped_at(case, opts, (step, q.steps), history, (model, u))
    };
    for step in 1..=q.steps {
        if crate::signal::requested() {
            return Err(stopped(step, &history, &su.model, &u));
        }
        let done = u.clone();
        let target = step as f64 / q.steps as f64;
        let mut rows = Vec::new();
        let (prescribed, loads) = (&su.prescribed, &su.loads);
        let hit_cap = match &mut stepper {
            Stepper::Implicit(st) => {
                let observed = Observed {
                    reactions: &su.reactions,
                    probes: &su.probes,
                };
                st.advance(
                    &mut su.model,
                    (prescribed, loads),
                    target,
                    &mut u,
                    |m, u, lam, solves| {
                        let head = [step as f64, lam, solves as f64];
                        let mut r = row(m, u, head, initial, observed);
                        r.extend(tip_values(&mut watch, m, (step, lam), initial));
                        rows.push(r);
                    },
                )
                .map_err(|e| match solve_error(e) {
                    RunError::Stopped(_) => stopped(step, &history, &su.model, &done),
                    e => e,
                })?
                .capped
            }
            Stepper::Adr(st) => st.advance(&mut su.model, target, &mut u),
        };
        if crate::signal::requested() {
            // The step's relaxation stopped part way: keep the last finished step's.
            return Err(stopped(step, &history, &su.model, &done));
        }
        capped += hit_cap as u64;
        history.rows.extend(rows);
        let head = [step as f64, stepper.factor(), stepper.solves() as f64];
        let mut r = row(
            &su.model,
            &u,
            head,
            initial,
            Observed {
                reactions: &su.reactions,
                probes: &su.probes,
            },
        );
        r.extend(tip_values(
            &mut watch,
            &su.model,
            (step, stepper.factor()),
            initial,
        ));
        history.rows.push(r);
        let broken = initial - intact(&su.model);
        progress.update(step, || {
            format!(
                "load {:.3}, {broken} bonds broken, {} solves",
                stepper.factor(),
                stepper.solves()
            )
        });
    }
    progress.finish();
    write(&opts.out.join("history.csv"), history.to_csv().as_bytes())?;
    let model = &su.model;
    let (nodes, mut pictures) = write_state(case, opts, model, &u, true)?;
    let (observers, series) = reaction_summaries(&history, &su.reactions, D);
    if !series.is_empty() {
        crate::io::pictures::load_displacement(&opts.out, &case.name, series)
            .map_err(|e| RunError::Io(opts.out.clone(), e))?;
        pictures.push("load_displacement.png".into());
    }
    let broken = initial - intact(model);
    let max_damage = model
        .bonds
        .as_ref()
        .map_or(0.0, |b| b.damage().into_iter().fold(0.0, f64::max));
    let summary = Summary {
        model: model_summary(case, &su),
        solver: "quasi-static".into(),
        steps: q.steps,
        time_step_s: None,
        wall_s: t0.elapsed().as_secs_f64(),
        broken_bonds: broken,
        bonds_opened: None,
        max_damage,
        completed: true,
        interrupted: false,
        converged: Some(capped == 0 && !matches!(&stepper, Stepper::Adr(st) if !st.all_converged)),
        observers: (!observers.is_empty()).then_some(observers),
        energy_balance: None,
        crack: model
            .bonds
            .as_ref()
            .and_then(|b| watch.summary_points(&history, &b.damage())),
        reference: None,
        adaptive: None,
        graded: None,
        pictures,
        details: steps_details(&stepper, capped),
    };
    write_summary(opts, &summary)?;
    if !opts.quiet {
        eprintln!(
            "pdfem: {} load steps, {} {} ({:.1} s), {broken} bonds broken; outputs in {}",
            q.steps,
            stepper.solves(),
            if stepped { "relaxations" } else { "solves" },
            stepper.solve_s(),
            opts.out.display()
        );
    }
    Ok(run_result(opts, summary, history, nodes))
}

/// What a run of load steps stopped by a signal at `step` (of `steps`) keeps: the
/// history so far and the state `u` of the last load step it finished (the bonds of
/// `model` as broken by then).
fn stopped_at<const D: usize>(
    case: &CaseSpec,
    opts: &RunOptions,
    (step, steps): (u64, u64),
    history: &Table,
    (model, u): (&MeshModel<D>, &[Vec<f64>; D]),
) -> RunError {
    let kept = write(&opts.out.join("history.csv"), history.to_csv().as_bytes())
        .and_then(|_| write_state(case, opts, model, u, true).map(|_| ()));
    match kept {
        Ok(()) => RunError::StoppedKept(
            opts.out.clone(),
            format!(
                "at load step {step} of {steps}: history.csv and the state after load step {} (the bonds as broken by then); a mesh run keeps no checkpoint",
                step - 1
            ),
        ),
        Err(e) => e,
    }
}

/// Load–displacement curves: per observer, (displacement m, force N) points.
type Series = Vec<(String, Vec<(f64, f64)>)>;

/// Per reaction observer of a fracture run: its peak and onset, and its
/// load–displacement curve along the axis of its largest reaction.
pub(super) fn reaction_summaries(
    history: &Table,
    reactions: &[(String, Vec<usize>)],
    dim: usize,
) -> (BTreeMap<String, ObserverSummary>, Series) {
    let mut observers = BTreeMap::new();
    let mut series = Vec::new();
    for (name, _) in reactions {
        let cols: Vec<Vec<f64>> = AXES[..dim]
            .iter()
            .filter_map(|a| history.column(&format!("{name}_f{a}_N")))
            .collect();
        let magnitude: Vec<f64> = (0..history.rows.len())
            .map(|r| cols.iter().map(|c| c[r] * c[r]).sum::<f64>().sqrt())
            .collect();
        // The load–displacement curve along the axis of the largest reaction.
        let axis = (0..dim)
            .max_by(|&a, &b| {
                let peak = |d: usize| cols[d].iter().fold(0.0f64, |m, v| m.max(v.abs()));
                peak(a).total_cmp(&peak(b))
            })
            .unwrap_or(0);
        let disp = history
            .column(&format!("{name}_u{}_m", AXES[axis]))
            .unwrap_or_default();
        observers.insert(
            name.clone(),
            super::outputs::observer_summary(history, &magnitude, true, Some(&disp)),
        );
        series.push((
            name.clone(),
            disp.iter()
                .zip(&cols[axis])
                .map(|(&x, &f)| (x, f))
                .collect(),
        ));
    }
    (observers, series)
}

/// The history columns of the reaction and probe observers.
pub(super) fn observer_columns<const D: usize>(su: &MeshSetup<D>) -> Vec<String> {
    let mut columns = Vec::new();
    for (name, _) in &su.reactions {
        columns.extend((0..D).map(|d| format!("{name}_f{}_N", AXES[d])));
        columns.extend((0..D).map(|d| format!("{name}_u{}_m", AXES[d])));
    }
    for (name, _) in &su.probes {
        columns.extend((0..D).map(|d| format!("{name}_u{}_m", AXES[d])));
    }
    columns
}

/// A load step's history row: `head` (step, load factor, solves), the bonds broken
/// since the start, the largest damage, then the observers' values as
/// [`observer_columns`] names them.
fn row<const D: usize>(
    m: &MeshModel<D>,
    u: &[Vec<f64>; D],
    head: [f64; 3],
    initial: u64,
    observed: Observed<'_>,
) -> Vec<f64> {
    let (broken, damage) = m.bonds.as_ref().map_or((0, 0.0), |b| {
        (
            initial - b.count_intact(),
            b.damage().into_iter().fold(0.0, f64::max),
        )
    });
    let mut row = head.to_vec();
    row.push(broken as f64);
    row.push(damage);
    row.extend(observer_values(m, u, observed));
    row
}

/// The pre-crack tip tracker of a 2D mesh case with segment pre-cracks
/// (simulation::crack_watch) over every node; none otherwise. Its fit radius counts in
/// the PD points' mean spacing, `√(V̄/h)`.
pub(super) fn crack_watch<const D: usize>(
    case: &CaseSpec,
    m: &MeshModel<D>,
) -> super::crack_watch::CrackWatch {
    let (Some(b), 2) = (&m.bonds, D) else {
        return super::crack_watch::CrackWatch::none();
    };
    let pd: Vec<usize> = (0..m.nodes())
        .filter(|&i| m.kind[i] == NodeKind::Pd)
        .collect();
    let thickness = match m.setting {
        Setting::PlaneStress { thickness } | Setting::PlaneStrain { thickness } => thickness,
        _ => 1.0,
    };
    let mean = pd.iter().map(|&i| m.volume[i]).sum::<f64>() / pd.len().max(1) as f64;
    let xy: Vec<[f64; 2]> = m.positions.iter().map(|p| [p[0], p[1]]).collect();
    let rayleigh = crate::material::rayleigh_speed(
        m.setting,
        m.material.youngs_modulus,
        m.material.poisson_ratio,
        m.material.density,
    );
    super::crack_watch::CrackWatch::on_points(
        case,
        (xy, &b.damage()),
        (mean / thickness).sqrt(),
        (b.horizon, rayleigh),
    )
}

/// The tip columns of a history row of `m` after `step` at time or load factor `t`.
pub(super) fn tip_values<const D: usize>(
    watch: &mut super::crack_watch::CrackWatch,
    m: &MeshModel<D>,
    (step, t): (u64, f64),
    initial: u64,
) -> Vec<f64> {
    match (&m.bonds, watch.columns().is_empty()) {
        (Some(b), false) => watch.update(&b.damage(), step, t, initial - b.count_intact()),
        _ => Vec::new(),
    }
}

/// The observed node sets of a mesh case: reaction sets and probe nodes.
#[derive(Clone, Copy)]
pub(super) struct Observed<'a> {
    pub reactions: &'a [(String, Vec<usize>)],
    pub probes: &'a [(String, usize)],
}

/// The reactions (the force the supports apply, −Σ f_int, N) and mean displacements
/// (m) of the reaction sets, then the probes' displacements.
pub(super) fn observer_values<const D: usize>(
    m: &MeshModel<D>,
    u: &[Vec<f64>; D],
    observed: Observed<'_>,
) -> Vec<f64> {
    let forces = m.internal_forces(u);
    let mut out = Vec::new();
    for (_, nodes) in observed.reactions {
        out.extend((0..D).map(|d| -nodes.iter().map(|&i| forces[i][d]).sum::<f64>()));
        out.extend(
            (0..D).map(|d| nodes.iter().map(|&i| u[d][i]).sum::<f64>() / nodes.len() as f64),
        );
    }
    for (_, i) in observed.probes {
        out.extend((0..D).map(|d| u[d][*i]));
    }
    out
}

/// history.csv's one row of a static solve, with the reactions' peaks.
fn history<const D: usize>(
    su: &MeshSetup<D>,
    u: &[Vec<f64>; D],
) -> (Table, BTreeMap<String, ObserverSummary>) {
    let mut columns = vec!["step".to_string()];
    columns.extend(observer_columns(su));
    let mut row = vec![1.0];
    row.extend(observer_values(
        &su.model,
        u,
        Observed {
            reactions: &su.reactions,
            probes: &su.probes,
        },
    ));
    let mut observers = BTreeMap::new();
    for (k, (name, _)) in su.reactions.iter().enumerate() {
        let f = &row[1 + k * 2 * D..1 + k * 2 * D + D];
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
