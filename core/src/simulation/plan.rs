//! What a run will do, decided once for `pdfem check` and `pdfem run` alike: the
//! solver's keys and values, the time step and step count, and the memory and time the
//! run will take. `check` passes exactly the cases that `run` starts.

use crate::case::solver::SolverSettings;
use crate::case::CaseSpec;
use crate::coupling::Model;
use crate::error::InputError;

/// The solver families a case can name.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SolverKind {
    /// Explicit dynamics (velocity Verlet).
    Explicit,
    /// Linear statics, direct or Krylov.
    Static,
    /// Adaptive dynamic relaxation to a static equilibrium.
    Adr,
    /// Quasi-static fracture: load steps with re-equilibration, or per-iteration loading.
    QuasiStatic,
}

impl SolverKind {
    /// The `solver.type` of a case.
    pub fn of(case: &CaseSpec) -> Result<Self, InputError> {
        Ok(match case.solver.kind.as_str() {
            "explicit" => SolverKind::Explicit,
            "static" => SolverKind::Static,
            "adr" => SolverKind::Adr,
            "quasi-static" => SolverKind::QuasiStatic,
            other => {
                return Err(InputError::new(
                    "solver.type",
                    format!("unknown solver `{other}`"),
                    "use \"explicit\", \"static\" (direct or Krylov linear statics), \"adr\" (adaptive dynamic relaxation) or \"quasi-static\" (fracture under slowly growing displacements)",
                ))
            }
        })
    }

    /// The name a case gives it.
    pub fn name(self) -> &'static str {
        match self {
            SolverKind::Explicit => "explicit",
            SolverKind::Static => "static",
            SolverKind::Adr => "adr",
            SolverKind::QuasiStatic => "quasi-static",
        }
    }
}

/// The `[solver]` keys each solver reads; any other given key is an error, so that a
/// key meant for another solver is never silently ignored.
fn allowed_keys(kind: SolverKind, mode: Option<&str>) -> &'static [&'static str] {
    match (kind, mode) {
        (SolverKind::Explicit, _) => &[
            "steps",
            "end_time",
            "dt",
            "safety",
            "damping",
            "allow_unstable_time_step",
        ],
        (SolverKind::Static, _) => &["method", "tolerance"],
        (SolverKind::Adr, _) => &[
            "stopping",
            "damping_estimate",
            "tolerance",
            "residual_tolerance",
            "max_iterations",
            "linear",
        ],
        (SolverKind::QuasiStatic, Some("per-iteration")) => &["mode", "iterations"],
        (SolverKind::QuasiStatic, Some("implicit")) => &[
            "mode",
            "load_steps",
            "max_relaxations",
            "method",
            "tolerance",
            "break_rule",
            "cascade_tolerance",
            "cascade_patch",
            "cascade_certificate",
            "cascade_recycle",
        ],
        (SolverKind::QuasiStatic, _) => &[
            "mode",
            "load_steps",
            "max_relaxations",
            "stopping",
            "damping_estimate",
            "tolerance",
            "residual_tolerance",
            "max_iterations",
            "linear",
        ],
    }
}

/// Checks everything about the solver and the loading that needs no model: unknown or
/// foreign keys, ranges, finite values, velocity conditions where only displacements
/// make sense.
pub fn validate(case: &CaseSpec) -> Result<(SolverKind, SolverSettings), InputError> {
    if case.name.trim().is_empty() {
        return Err(InputError::new(
            "name",
            "is empty: the run's messages, pictures and summary are labelled by it",
            "give the case a name, e.g. name = \"plate\"",
        ));
    }
    if let Some(r) = &case.reference {
        if r.traction == 0.0 {
            return Err(InputError::new(
                "reference.traction",
                "is 0 Pa: the exact field is then zero everywhere, and no error relative to it means anything",
                "give the traction the case applies (Pa), or leave [reference] out",
            ));
        }
    }
    let kind = SolverKind::of(case)?;
    let s = &case.solver;
    let given: [(&str, bool); 22] = [
        ("steps", s.steps.is_some()),
        ("end_time", s.end_time.is_some()),
        ("dt", s.dt.is_some()),
        ("safety", s.safety.is_some()),
        ("damping", s.damping.is_some()),
        (
            "allow_unstable_time_step",
            s.allow_unstable_time_step.is_some(),
        ),
        ("method", s.method.is_some()),
        ("tolerance", s.tolerance.is_some()),
        ("stopping", s.stopping.is_some()),
        ("damping_estimate", s.damping_estimate.is_some()),
        ("residual_tolerance", s.residual_tolerance.is_some()),
        ("max_iterations", s.max_iterations.is_some()),
        ("linear", s.linear.is_some()),
        ("mode", s.mode.is_some()),
        ("load_steps", s.load_steps.is_some()),
        ("max_relaxations", s.max_relaxations.is_some()),
        ("iterations", s.iterations.is_some()),
        ("break_rule", s.break_rule.is_some()),
        ("cascade_tolerance", s.cascade_tolerance.is_some()),
        ("cascade_patch", s.cascade_patch.is_some()),
        ("cascade_certificate", s.cascade_certificate.is_some()),
        ("cascade_recycle", s.cascade_recycle.is_some()),
    ];
    let mode = s.mode.as_deref();
    let allowed = allowed_keys(kind, mode);
    for (key, present) in given {
        if present && !allowed.contains(&key) {
            let what = match (kind, mode) {
                (SolverKind::QuasiStatic, Some(m)) => format!("a {m} quasi-static run"),
                _ => format!("the {} solver", kind.name()),
            };
            return Err(InputError::new(
                format!("solver.{key}"),
                format!("`{key}` does not apply to {what}, which would ignore it"),
                format!("remove it; {what} reads: {}", allowed.join(", ")),
            ));
        }
    }
    // The named choices and the defaults, resolved once (case::solver).
    let settings = SolverSettings::resolve(s)?;
    if case.adaptive.is_some() {
        let can = match kind {
            SolverKind::Explicit => true,
            SolverKind::QuasiStatic => mode != Some("implicit"),
            _ => false,
        };
        if !can {
            let what = match (kind, mode) {
                (SolverKind::QuasiStatic, Some(m)) => format!("a {m} quasi-static run"),
                _ => format!("the {} solver", kind.name()),
            };
            let (key, hint) = if kind == SolverKind::QuasiStatic {
                (
                    "solver.mode",
                    "use mode = \"stepped\" or \"per-iteration\" (ADR load steps switch nodes between relaxations), or remove [adaptive]",
                )
            } else {
                (
                    "solver.type",
                    "use type = \"explicit\" or \"quasi-static\", or remove [adaptive]: a linear static solve breaks no bond, so nothing would switch",
                )
            };
            return Err(InputError::new(
                key,
                format!("{what} cannot switch FEM nodes to PD yet"),
                hint,
            ));
        }
    }
    check_ranges(s)?;
    check_loading(case, kind)?;
    Ok((kind, settings))
}

/// The most corrections `solver.cascade_recycle` may keep: past a few dozen each start
/// costs more inner products than the iterations it saves.
const MAX_RECYCLE: u64 = 64;

/// The solver's numbers: positive, finite, at least one, in range.
fn check_ranges(s: &crate::case::SolverSection) -> Result<(), InputError> {
    let positive = |key: &str, v: Option<f64>, hint: &str| match v {
        Some(x) if !(x > 0.0 && x.is_finite()) => Err(InputError::new(
            format!("solver.{key}"),
            format!("must be a positive finite number, got {x}"),
            hint.to_string(),
        )),
        _ => Ok(()),
    };
    let at_least_one = |key: &str, v: Option<u64>| match v {
        Some(0) => Err(InputError::new(
            format!("solver.{key}"),
            "must be at least 1",
            "",
        )),
        _ => Ok(()),
    };
    positive("end_time", s.end_time, "the simulated time in s, e.g. 1e-4")?;
    positive("dt", s.dt, "leave it out to use 0.8 x the stable step")?;
    positive(
        "tolerance",
        s.tolerance,
        "a relative residual (static, implicit, ADR's default rule) or an increment in m (ADR's stopping = \"increment\")",
    )?;
    positive("residual_tolerance", s.residual_tolerance, "e.g. 1e-8")?;
    positive(
        "cascade_tolerance",
        s.cascade_tolerance,
        "the default is 1e-5; give the same as `tolerance` to solve every re-solve fully",
    )?;
    if let Some(r) = s.cascade_patch {
        if !(r >= 0.0 && r.is_finite()) {
            return Err(InputError::new(
                "solver.cascade_patch",
                format!("must be a finite number of horizons ≥ 0, got {r}"),
                "the default is 3.5; 0 turns the local relaxations off",
            ));
        }
    }
    if let Some(k) = s.cascade_recycle {
        if k > MAX_RECYCLE {
            return Err(InputError::new(
                "solver.cascade_recycle",
                format!("must be at most {MAX_RECYCLE} kept corrections, got {k}"),
                "the default is 8; each kept correction costs two vectors of the unknowns",
            ));
        }
    }
    at_least_one("steps", s.steps)?;
    at_least_one("max_iterations", s.max_iterations)?;
    at_least_one("load_steps", s.load_steps)?;
    at_least_one("max_relaxations", s.max_relaxations)?;
    at_least_one("iterations", s.iterations)?;
    if let Some(a) = s.safety {
        if !(a > 0.0 && a <= 1.0) {
            return Err(InputError::new(
                "solver.safety",
                format!("must lie in (0, 1], got {a}"),
                "0.8 is the usual choice",
            ));
        }
    }
    if let Some(c) = s.damping {
        if !(c >= 0.0 && c.is_finite()) {
            return Err(InputError::new(
                "solver.damping",
                format!("must be >= 0 (1/s), got {c}: negative damping feeds energy in"),
                "0 for undamped runs; a light value such as 1e3 tames slowly growing modes",
            ));
        }
    }
    Ok(())
}

/// The loading's values, and velocities only where there is time.
fn check_loading(case: &CaseSpec, kind: SolverKind) -> Result<(), InputError> {
    for (n, bc) in case.bcs.iter().enumerate() {
        if !bc.value.is_finite() {
            return Err(InputError::new(
                format!("bc[{n}].value"),
                format!("must be a finite number, got {}", bc.value),
                "in m (displacement) or m/s (velocity)",
            ));
        }
        if bc.kind == crate::bc::Prescribed::Velocity && kind != SolverKind::Explicit {
            return Err(InputError::new(
                format!("bc[{n}].kind"),
                format!(
                    "a prescribed velocity has no meaning in a {} solve, which has no time",
                    kind.name()
                ),
                "use kind = \"displacement\" with the final value",
            ));
        }
        ramp_ok(&bc.ramp, &format!("bc[{n}].ramp"))?;
    }
    for (n, l) in case.loads.iter().enumerate() {
        for (name, v) in [
            ("traction", &l.traction),
            ("body_force", &l.body_force),
            ("force", &l.force),
        ] {
            if let Some(v) = v {
                if v.iter().any(|x| !x.is_finite()) {
                    return Err(InputError::new(
                        format!("load[{n}].{name}"),
                        "every component must be a finite number",
                        "",
                    ));
                }
            }
        }
        ramp_ok(&l.ramp, &format!("load[{n}].ramp"))?;
    }
    for (n, iv) in case.initial_velocity.iter().enumerate() {
        if iv.value.iter().any(|x| !x.is_finite()) {
            return Err(InputError::new(
                format!("initial_velocity[{n}].value"),
                "every component must be a finite number (m/s)",
                "",
            ));
        }
        if kind != SolverKind::Explicit {
            return Err(InputError::new(
                format!("initial_velocity[{n}]"),
                format!("a {} solve has no time, so no velocity", kind.name()),
                "remove it, or use solver.type = \"explicit\"",
            ));
        }
    }
    Ok(())
}

fn ramp_ok(r: &crate::bc::Ramp, key: &str) -> Result<(), InputError> {
    use crate::bc::Ramp;
    match *r {
        Ramp::Linear { duration } | Ramp::Smooth { duration }
            if !(duration > 0.0 && duration.is_finite()) =>
        {
            Err(InputError::new(
                format!("{key}.duration"),
                format!("must be a positive finite time (s), got {duration}"),
                "",
            ))
        }
        _ => Ok(()),
    }
}

/// The time step (s) and step count of an explicit run.
pub fn time_steps<const D: usize>(
    case: &CaseSpec,
    model: &Model<D>,
) -> Result<(f64, u64), InputError> {
    time_steps_for(case, model.stable_time_step())
}

/// The time step (s) and step count of an explicit run of a model whose stable limits
/// are `report`.
pub fn time_steps_for(
    case: &CaseSpec,
    report: crate::coupling::TimeStepReport,
) -> Result<(f64, u64), InputError> {
    let limit = report.limit();
    let s = &case.solver;
    let safety = s.safety.unwrap_or(0.8);
    let dt = s.dt.unwrap_or(safety * limit);
    if dt > limit && !s.allow_unstable_time_step.unwrap_or(false) {
        return Err(InputError::new(
            "solver.dt",
            format!(
                "the time step {dt:.4e} s exceeds the stable limit {limit:.4e} s of this model (PD {:.4e} s, FEM {:.4e} s): velocity Verlet would blow up",
                report.pd,
                report.fem,
            ),
            format!(
                "leave `dt` out (0.8 x the limit is {:.4e} s), or set allow_unstable_time_step = true to run it anyway (the energy check will still stop a blow-up)",
                0.8 * limit
            ),
        ));
    }
    // A count past any run that can finish (28 hours at a microsecond a step, the
    // smallest model's cost), checked before the float is cast: `as u64` would saturate.
    const MAX_STEPS: f64 = 1e11;
    let too_many = |key: &str, n: f64| {
        InputError::new(
            key,
            format!("{n:.3e} steps are more than a run can take (at most {MAX_STEPS:.0e})"),
            "check the units of `end_time` (s) and `dt` (s), or run a shorter interval",
        )
    };
    let steps = match (s.steps, s.end_time) {
        (Some(n), None) if n as f64 > MAX_STEPS => return Err(too_many("solver.steps", n as f64)),
        (Some(n), None) => n,
        (None, Some(t)) if (t / dt).ceil() > MAX_STEPS => {
            return Err(too_many("solver.end_time", (t / dt).ceil()))
        }
        (None, Some(t)) => (t / dt).ceil() as u64,
        (Some(_), Some(_)) => {
            return Err(InputError::new(
                "solver.steps",
                "give `steps` or `end_time`, not both",
                "",
            ))
        }
        (None, None) => {
            return Err(InputError::new(
                "solver.steps",
                "an explicit run needs `steps` or `end_time`",
                "e.g. steps = 2000",
            ))
        }
    };
    Ok((dt, steps))
}

/// What a run will cost, estimated from the model before the solver allocates.
#[derive(Clone, Debug, PartialEq)]
pub struct Estimate {
    /// Peak memory of the run (bytes).
    pub memory_bytes: f64,
    /// Wall time (s): the 2-core reference VM's rates scaled by this machine's cores;
    /// within 2× of the measured run on every shipped example there
    /// (docs/reliability.md).
    pub run_s: f64,
    /// How the estimate was made, for the user.
    pub basis: String,
}

/// The run-time model's rates, measured on the 2-core AMD EPYC reference VM with two
/// threads (`scripts/check_estimates.sh`, docs/reliability.md): bonds an explicit step
/// sweeps per second (the quickstart: long-range kernel, 2D), bonds an ADR iteration
/// sweeps per second (the stepped hole plate), and one FEM element's share of a step
/// or iteration (s: the adaptive hole plate's quads, the adaptive 3D block's hexes).
const EXPLICIT_BONDS_PER_S: f64 = 1.35e9;
const ADR_BONDS_PER_S: f64 = 9.5e8;
const ELEMENT_S_2D: f64 = 1.4e-8;
const ELEMENT_S_3D: f64 = 3.8e-8;

/// Memory of the model itself per slot (bytes): kind, no-fail and FEM flags, the
/// critical stretch, the element flags and the bond bits, plus the process's fixed cost.
fn model_bytes<const D: usize>(model: &Model<D>) -> f64 {
    model.slots() as f64 * 24.0 + model.bonds.state.bytes() as f64 + 16.0 * 1048576.0
}

/// The run's memory and time, from the model and the solver's measured costs
/// (docs/notes/2026-12-performance.md, "Estimates").
pub fn estimate<const D: usize>(
    case: &CaseSpec,
    model: &Model<D>,
    kind: SolverKind,
    steps: u64,
    loads: bool,
) -> Estimate {
    let slots = model.slots() as f64;
    let (pd, fem) = model.counts();
    let nodes = (pd + fem) as f64;
    let unknowns = nodes * D as f64;
    let bonds = model.bonds.state.count_intact() as f64;
    let base = model_bytes(model);
    let vectors = |n: f64| n * D as f64 * 8.0 * slots;
    let longest = model.grid.cells.iter().copied().max().unwrap_or(1) as f64;
    // An LPS step costs 1.84–1.92 bond-based ones (docs/notes/2026-12-performance.md), a Krylov
    // iteration about 2 (two more passes in the operator); its assembled rows reach 2δ,
    // ((4m + 1)/(2m + 1))^D times the blocks at m = δ/Δ (the paper's plate: 3.1× the
    // nonzeros, 4.3× the LU time).
    let (step_cost, krylov_factor, fill) = if model.lps.is_some() {
        let m = model.horizon / model.grid.spacing;
        (1.9, 2.0, ((4.0 * m + 1.0) / (2.0 * m + 1.0)).powi(D as i32))
    } else {
        (1.0, 1.0, 1.0)
    };
    // Per bond, against the long-range kernel in 2D: the constant kernel's loop is 1.5×
    // as fast (the glass example), paired sums 3.6× as slow (dlsp), 3D 1.8× as slow
    // (the notched bar); the rates scale with the cores (the reference has two).
    let kernel = match case.model.kernel {
        crate::material::Kernel::Constant => 1.5,
        _ => 1.0,
    };
    let paired = if case.model.symmetric_sums { 3.6 } else { 1.0 };
    let dim_factor = if D == 3 { 1.8 } else { 1.0 };
    let cores = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(64) as f64;
    let per_bond = step_cost * paired * dim_factor / (kernel * cores / 2.0);
    let element_s = if D == 3 { ELEMENT_S_3D } else { ELEMENT_S_2D } * 2.0 / cores;
    let elements = model.element_count() as f64;
    // An adaptive model opens bonds as FEM nodes turn PD: on average over a run, about a
    // fifth of those a wholly PD model would have (the adaptive hole plate's run ends
    // with 0.23 of them, the 3D block's with 0.43).
    let swept = if model.adaptive.is_some() && pd > 0 {
        let all_pd = nodes * bonds / pd as f64;
        bonds + 0.2 * (all_pd - bonds).max(0.0)
    } else {
        bonds
    };
    // Node blocks in an assembled row, on average: one per bond end for a PD point,
    // nine for an FEM node.
    let blocks = (2.0 * bonds + 9.0 * fem as f64 + nodes) / nodes.max(1.0);
    let explicit_step = swept * per_bond / EXPLICIT_BONDS_PER_S + elements * element_s;
    let adr_iteration = swept * per_bond / ADR_BONDS_PER_S + elements * element_s;
    match kind {
        SolverKind::Explicit => Estimate {
            memory_bytes: base + vectors(if loads { 4.0 } else { 3.0 }),
            run_s: steps as f64 * explicit_step,
            basis: format!(
                "{steps} steps of {swept:.0} bonds and {elements:.0} elements, {:.2e} s each",
                explicit_step
            ),
        },
        SolverKind::QuasiStatic if case.solver.mode.as_deref() == Some("implicit") => {
            // Whole-model solves: the cascades' patches leave a few per arrest and
            // restart, irregularly: 5 at 100 cells along the longest side (the hole
            // plate), 27 at 400 (the 200 mm plate), 16–205 over the hole plate from 160
            // to 500 cells (docs/notes/2026-12-performance.md). 0.15 a cell is their middle. Each
            // warm-started solve costs about a quarter of a solve from rest, patches
            // included (the hole plate: 0.31 s against 0.23 s estimated, AMD EPYC VM; on
            // the Intel VM the 200 mm plate took 20 s and the hole plate at 500 cells
            // 382 s, which this model puts at 15 s and 27 s: the solves there grow
            // faster than 0.15 a cell).
            // With the certificate (the default) most patch rounds are followed by a
            // whole-model solve from the patch's field: 64 solves on the hole plate,
            // 143 on the inclined crack of scripts/mts_kink.py (both 100 cells), 370 on
            // the 200 mm plate (400 cells), each cheaper for its warm start (0.84 s,
            // 2.0 s, 77 s, AMD EPYC VM): 0.9 a cell.
            let per_cell = match case.solver.cascade_certificate {
                Some(false) => 0.15,
                _ => 0.9,
            };
            let solves = 1.0 + per_cell * longest;
            let (m, t) = krylov_cost(unknowns);
            // Recycled starts (solver.cascade_recycle, default 8) keep two vectors per
            // correction; with them and the default cascade tolerance (1e-6) the 200 mm
            // plate took 541 s of CPU on the Zen 1 VM, against 695 s without them at
            // the 1e-5 the counts above were measured at (0.78).
            let recycled = case
                .solver
                .cascade_recycle
                .map_or(crate::solver::implicit::CASCADE_RECYCLE as f64, |k| {
                    k as f64
                });
            let recycling = if recycled > 0.0 { 0.78 } else { 1.0 };
            Estimate {
                memory_bytes: base + vectors(6.0 + 2.0 * recycled) + m,
                run_s: solves * t * krylov_factor / 4.0 * recycling,
                basis: format!(
                    "about {solves:.0} warm-started Krylov solves of {unknowns:.0} unknowns"
                ),
            }
        }
        SolverKind::Adr | SolverKind::QuasiStatic => {
            // ADR needs about 18 iterations per lattice cell along the longest side to
            // converge from rest (5,288 at 300 cells); load steps fewer each, from the
            // last step's state: 3.4 a cell a step in 2D (the stepped and adaptive hole
            // plates: 42,705 and 53,442 iterations over 125 steps at 100 cells), 12.5
            // in 3D (the adaptive block: 11,250 over 13 steps at 60 cells).
            // Those counts are of the paper's rule (1e-10 m); the default relative rule
            // (1e-8 of the loads and reactions) takes more: 706 against 517 iterations
            // on the coupled plate, 71,495 against 42,705 over the stepped hole plate.
            let steps = case.solver.load_steps.unwrap_or(1) as f64;
            let relative = case.solver.stopping.as_deref() != Some("increment");
            let iterations = match (kind, case.solver.mode.as_deref()) {
                (SolverKind::Adr, _) => 18.0 * longest * if relative { 1.37 } else { 1.0 },
                (_, Some("per-iteration")) => case.solver.iterations.unwrap_or(0) as f64,
                _ if D == 3 => (25.0 + 12.5 * steps) * longest * if relative { 1.67 } else { 1.0 },
                _ => (6.7 + 3.4 * steps) * longest * if relative { 1.67 } else { 1.0 },
            };
            Estimate {
                memory_bytes: base + vectors(8.0),
                run_s: iterations * adr_iteration,
                basis: format!(
                    "about {iterations:.0} ADR iterations of {swept:.0} bonds and {elements:.0} elements, {adr_iteration:.2e} s each"
                ),
            }
        }
        SolverKind::Static => {
            let direct = match case.solver.method.as_deref() {
                Some("direct") => true,
                Some("krylov") => false,
                _ => unknowns <= crate::solver::statics::AUTO_DIRECT_LIMIT as f64,
            };
            if direct {
                let (m, t) = direct_cost(unknowns, D);
                // The fit is the coupled plate's, whose rows hold 44.5 node blocks on
                // average (a PD point's row one per bond end, an FEM node's nine); a
                // model mostly of FEM fills in proportion less (the graded plate: 15.4
                // blocks, 0.69 s against 1.96 s for as many unknowns of the fit).
                let sparsity = (blocks / 44.5).min(1.0);
                Estimate {
                    memory_bytes: base + vectors(3.0) + m * fill * sparsity,
                    run_s: t * fill.powf(1.3) * sparsity,
                    basis: format!(
                        "sparse LU of {unknowns:.0} unknowns (fill fitted to measured solves)"
                    ),
                }
            } else {
                let (m, t) = krylov_cost(unknowns);
                // The fit's rows hold about 45 blocks; the operator's cost goes with
                // them (the 3D block's 96: 0.54 s for 48,000 unknowns).
                Estimate {
                    memory_bytes: base + vectors(3.0) + m,
                    run_s: t * krylov_factor * (blocks / 44.5).max(1.0),
                    basis: format!(
                        "multigrid BiCGSTAB on {unknowns:.0} unknowns (fitted to measured solves)"
                    ),
                }
            }
        }
    }
}

/// Memory (bytes) and time (s) of the direct solve of `n` unknowns: the assembled
/// matrix and its LU factors. Fitted to `pdfem bench --mode direct --side 50…200`
/// (5,000–80,000 unknowns, 2D, 2 threads: 44–1,986 MiB, 0.16–10.4 s on the Intel VM),
/// within 10 % of those figures above 20,000 unknowns; the AMD EPYC VM solves in half
/// the time (the paper's plate, 20,000 unknowns: 0.43 s). 3D fill grows faster (n^(4/3) against n log n
/// for nested dissection); the 3D exponents here are that argument's, not a fit.
pub fn direct_cost(n: f64, dim: usize) -> (f64, f64) {
    let n = n.max(1.0);
    match dim {
        1 => (400.0 * n, 1e-6 * n),
        2 => (410.0 * n.powf(1.37), 0.78e-8 * n.powf(1.8)),
        _ => (410.0 * n.powf(1.5), 0.78e-8 * n.powf(2.1)),
    }
}

/// Memory (bytes) and time (s) of a multigrid-preconditioned Krylov solve of `n`
/// unknowns, from `pdfem bench --mode krylov`.
pub fn krylov_cost(n: f64) -> (f64, f64) {
    (KRYLOV_BYTES * n, KRYLOV_S * n)
}

/// Bytes per unknown of a Krylov solve: 396 MiB for 980,000 unknowns, 135 MiB for
/// 320,000 (peak RSS, model included).
const KRYLOV_BYTES: f64 = 420.0;
/// Seconds per unknown of a Krylov solve: 5.64 s for 2,000,000 unknowns (2D, 16
/// iterations at 1e-9, `pdfem bench --mode krylov --side 1000` on the AMD EPYC VM).
const KRYLOV_S: f64 = 3.0e-6;

/// Refuses a run whose estimated memory exceeds what the machine has, naming the
/// cheaper option.
pub fn fits<const D: usize>(
    case: &CaseSpec,
    model: &Model<D>,
    kind: SolverKind,
    e: &Estimate,
) -> Result<(), InputError> {
    let Some(avail) = crate::memory::available_memory() else {
        return Ok(());
    };
    if e.memory_bytes <= 0.9 * avail {
        return Ok(());
    }
    let gib = |b: f64| b / 1073741824.0;
    let (pd, fem) = model.counts();
    let unknowns = ((pd + fem) * D) as f64;
    let cheaper =
        if kind == SolverKind::Static && !matches!(case.solver.method.as_deref(), Some("krylov")) {
            let (m, _) = krylov_cost(unknowns);
            format!(
                "use method = \"krylov\" (about {:.1} GiB), or a coarser lattice.spacing",
                gib(m + model_bytes(model))
            )
        } else {
            "use a coarser lattice.spacing (memory falls as spacing^-dimension), or a smaller body"
                .to_string()
        };
    let key = if kind == SolverKind::Static {
        "solver.method"
    } else {
        "lattice.spacing"
    };
    Err(InputError::new(
        key,
        format!(
            "the run needs about {:.1} GiB ({}), but this machine has {:.1} GiB available",
            gib(e.memory_bytes),
            e.basis,
            gib(avail)
        ),
        cheaper,
    ))
}
