//! The `[solver]` section resolved once into typed settings, each with one default
//! (docs/case-format.md lists them): the run reads these, never the raw keys again.
//!
//! A key means what its solver makes of it, so the defaults are per family: `tolerance`
//! is a relative residual for a linear solve (1e-12), for implicit load steps (1e-8) and
//! for an ADR relaxation (1e-8, against the loads and reactions), and the largest
//! displacement increment (m) that ends an ADR relaxation under the paper's rule
//! (`stopping = "increment"`, 1e-10).

use super::SolverSection;
use crate::error::InputError;
use crate::solver::adr::{AdrSettings, DampingEstimate, Stopping};
use crate::solver::implicit::BreakRule;
pub use crate::solver::implicit::CASCADE_RECYCLE;
use crate::solver::statics::Method;

/// Relative residual of a linear static solve (Krylov): the field then lies within
/// 1e-10 of the direct solve on the coupled hole plate (tests/faults.rs); at 1e-10 it
/// was 3.5e-9 off (the error is about 35 times the residual there), for three more
/// iterations.
pub const STATIC_TOLERANCE: f64 = 1e-12;
/// The largest displacement increment (m) that ends an ADR relaxation under the paper's
/// rule (`stopping = "increment"`).
pub const ADR_TOLERANCE: f64 = 1e-10;
/// The out-of-balance force, as a fraction of the loads and reactions, that ends an ADR
/// relaxation under the default rule (`stopping = "relative"`). See
/// [`Stopping::Relative`] and docs/validation.md ("The paper's example 1").
pub const ADR_RELATIVE_TOLERANCE: f64 = 1e-8;
/// Iteration cap of a single ADR relaxation (`solver.type = "adr"`).
pub const ADR_MAX_ITERATIONS: u64 = 1_000_000;
/// Iteration cap of one load step's relaxation in quasi-static ADR load steps: a load
/// step starts from the last one's equilibrium, so it needs far fewer.
pub const LOAD_STEP_MAX_ITERATIONS: u64 = 100_000;
/// Re-equilibrations at one load of ADR load steps before the run goes on.
pub const STEPPED_MAX_RELAXATIONS: u64 = 50;
/// Re-solves at one load of implicit load steps before the run goes on.
pub const IMPLICIT_MAX_RELAXATIONS: u64 = 1000;
/// Relative residual of the solves of implicit load steps: on the hole plate the same
/// bonds break as at 1e-12 and the peak moves by 1e-6 relative, in half the
/// iterations (docs/notes/2026-12-performance.md).
pub const IMPLICIT_TOLERANCE: f64 = 1e-8;
/// Relative residual of the re-solves inside a cascade (and of the patches'
/// certificate): with certified patches and recycled starts, the 200 mm centre-cracked
/// plate of docs/validation.md and the hole plate at 0.5 mm break the very bonds of
/// full re-solves at 1e-6 (the same cracked points, the peak to 1e-7). At 1e-5 the
/// 200 mm plate's unstable run after the peak strayed 3Δ from them near its edges, in
/// 0.75 of the CPU time.
pub const CASCADE_TOLERANCE: f64 = 1e-6;
/// Half-width of a cascade's local relaxation patches (horizons): 3.5 horizons is 11
/// cells at δ = 3Δ.
pub const CASCADE_PATCH: f64 = 3.5;

/// A case's solver and its settings.
#[derive(Clone, Debug, PartialEq)]
pub enum SolverSettings {
    /// `"explicit"`: velocity Verlet.
    Explicit(ExplicitSettings),
    /// `"static"`: one linear solve.
    Static(StaticSettings),
    /// `"adr"`: one relaxation to equilibrium.
    Adr(AdrSettings),
    /// `"quasi-static"`: fracture under slowly growing displacements.
    QuasiStatic(QuasiStaticSettings),
}

/// `solver.type = "explicit"` (the time step and step count need the model:
/// simulation::plan).
#[derive(Clone, Debug, PartialEq)]
pub struct ExplicitSettings {
    /// Mass-proportional damping (1/s); default 0.
    pub damping: f64,
}

/// `solver.type = "static"`.
#[derive(Clone, Debug, PartialEq)]
pub struct StaticSettings {
    /// The linear solver; default `Auto`.
    pub method: Method,
    /// Krylov's relative residual target; default [`STATIC_TOLERANCE`].
    pub tolerance: f64,
}

/// `solver.type = "quasi-static"`.
#[derive(Clone, Debug, PartialEq)]
pub struct QuasiStaticSettings {
    /// How each load's equilibrium is reached.
    pub mode: QuasiStaticMode,
    /// Load steps (stepped, implicit) or iterations (per-iteration).
    pub steps: u64,
    /// Re-equilibrations (stepped; default [`STEPPED_MAX_RELAXATIONS`]) or re-solves
    /// (implicit; default [`IMPLICIT_MAX_RELAXATIONS`]) at one load before the run
    /// goes on.
    pub max_relaxations: u64,
    /// The relaxation of ADR load steps and per-iteration loading: increment tolerance
    /// [`ADR_TOLERANCE`], cap [`LOAD_STEP_MAX_ITERATIONS`], nonlinear bond forces.
    pub adr: AdrSettings,
    /// Implicit load steps' solves.
    pub implicit: ImplicitSettings,
}

/// How a quasi-static run reaches each load's equilibrium (`solver.mode`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum QuasiStaticMode {
    /// `"stepped"` (default): ADR load steps, re-equilibrated until no bond breaks.
    Stepped,
    /// `"implicit"`: each equilibrium one linear solve, from bond break to bond break.
    Implicit,
    /// `"per-iteration"`: the paper's loading, grown every relaxation iteration.
    PerIteration,
}

impl QuasiStaticMode {
    /// The name a case gives it.
    pub fn name(self) -> &'static str {
        match self {
            QuasiStaticMode::Stepped => "stepped",
            QuasiStaticMode::Implicit => "implicit",
            QuasiStaticMode::PerIteration => "per-iteration",
        }
    }
}

/// The solves of implicit load steps.
#[derive(Clone, Debug, PartialEq)]
pub struct ImplicitSettings {
    /// `Auto` (default) is Krylov, or direct on graded FEM: a direct solve refactors
    /// after every break, while Krylov restarts from the last solution (hole plate:
    /// 40.6 s direct, 10.1 s Krylov).
    pub method: Method,
    /// Relative residual of every solve that is kept; default [`IMPLICIT_TOLERANCE`].
    pub tolerance: f64,
    /// Relative residual of the re-solves inside a cascade; default
    /// [`CASCADE_TOLERANCE`].
    pub cascade_tolerance: f64,
    /// Half-width of the local relaxation patches (horizons); `None`: the default,
    /// [`CASCADE_PATCH`] for bond-based models and 0 for LPS.
    pub cascade_patch: Option<f64>,
    /// Which bonds break at a load where several are past; default `All`.
    pub break_rule: BreakRule,
    /// Whether a cascade's patch round decides only once the whole model's residual is
    /// within `cascade_tolerance` (default true: the path of whole-model re-solves).
    pub cascade_certificate: bool,
    /// How many of the latest Krylov solves' corrections start the next one
    /// (StaticSolver::recycle); default [`CASCADE_RECYCLE`], 0: none.
    pub cascade_recycle: usize,
}

impl SolverSettings {
    /// Resolves `[solver]` of a case whose `type` is `kind` (one of `"explicit"`,
    /// `"static"`, `"adr"`, `"quasi-static"`): the named choices (method, mode, break
    /// rule) are parsed and every default filled in. Ranges are checked by the caller
    /// (simulation::plan), which refuses a case before it runs.
    pub fn resolve(s: &SolverSection) -> Result<Self, InputError> {
        let method = match s.method.as_deref() {
            None | Some("auto") => Method::Auto,
            Some("direct") => Method::Direct,
            Some("krylov") => Method::Krylov,
            Some(m) => {
                return Err(InputError::new(
                    "solver.method",
                    format!("unknown method `{m}`"),
                    "use \"direct\", \"krylov\" or \"auto\"",
                ))
            }
        };
        Ok(match s.kind.as_str() {
            "explicit" => SolverSettings::Explicit(ExplicitSettings {
                damping: s.damping.unwrap_or(0.0),
            }),
            "static" => SolverSettings::Static(StaticSettings {
                method,
                tolerance: s.tolerance.unwrap_or(STATIC_TOLERANCE),
            }),
            "adr" => SolverSettings::Adr(AdrSettings {
                stopping: stopping(s)?,
                estimate: estimate(s)?,
                residual_tolerance: s.residual_tolerance,
                max_iterations: s.max_iterations.unwrap_or(ADR_MAX_ITERATIONS),
                linear: s.linear.unwrap_or(true),
                // One relaxation keeps no checkpoint: it ends, unconverged, on a signal.
                stop_on_signal: true,
            }),
            _ => SolverSettings::QuasiStatic(quasi_static(s, method)?),
        })
    }

    /// The quasi-static settings, if that is the solver.
    pub fn quasi_static(&self) -> Option<&QuasiStaticSettings> {
        match self {
            SolverSettings::QuasiStatic(q) => Some(q),
            _ => None,
        }
    }
}

/// The stopping rule of an ADR relaxation (`"relative"` where the case names none),
/// with `tolerance` read in that rule's meaning.
fn stopping(s: &SolverSection) -> Result<Stopping, InputError> {
    let rule = match s.stopping.as_deref().unwrap_or("relative") {
        "relative" => Stopping::Relative(s.tolerance.unwrap_or(ADR_RELATIVE_TOLERANCE)),
        "increment" => Stopping::Increment(s.tolerance.unwrap_or(ADR_TOLERANCE)),
        r => {
            return Err(InputError::new(
                "solver.stopping",
                format!("unknown rule `{r}`"),
                "use \"relative\" (out-of-balance force against the loads and reactions) or \"increment\" (the paper's largest increment in m)",
            ))
        }
    };
    if matches!(rule, Stopping::Relative(_)) && s.residual_tolerance.is_some() {
        return Err(InputError::new(
            "solver.residual_tolerance",
            "is a second rule for stopping = \"increment\"; the relative rule already stops on the residual",
            "give the relative out-of-balance force as solver.tolerance, or set solver.stopping = \"increment\"",
        ));
    }
    Ok(rule)
}

/// The damping estimate of an ADR relaxation: the case's, or by default the one that
/// goes with the stopping rule (the paper's local estimate with the paper's increment
/// rule, the velocity quotient otherwise).
fn estimate(s: &SolverSection) -> Result<DampingEstimate, InputError> {
    Ok(match s.damping_estimate.as_deref() {
        Some("velocity") => DampingEstimate::Velocity,
        Some("local") => DampingEstimate::Local,
        None if s.stopping.as_deref() == Some("increment") => DampingEstimate::Local,
        None => DampingEstimate::Velocity,
        Some(e) => {
            return Err(InputError::new(
                "solver.damping_estimate",
                format!("unknown estimate `{e}`"),
                "use \"velocity\" (the Rayleigh quotient along the last increment) or \"local\" (the paper's local diagonal stiffness)",
            ))
        }
    })
}

fn quasi_static(s: &SolverSection, method: Method) -> Result<QuasiStaticSettings, InputError> {
    let mode = match s.mode.as_deref().unwrap_or("stepped") {
        "stepped" => QuasiStaticMode::Stepped,
        "implicit" => QuasiStaticMode::Implicit,
        "per-iteration" => QuasiStaticMode::PerIteration,
        m => {
            return Err(InputError::new(
                "solver.mode",
                format!("unknown mode `{m}`"),
                "use \"stepped\", \"implicit\" or \"per-iteration\"",
            ))
        }
    };
    let steps = match mode {
        QuasiStaticMode::PerIteration => s.iterations.ok_or_else(|| {
            InputError::new(
                "solver.iterations",
                "a per-iteration quasi-static run needs `iterations`",
                "e.g. iterations = 1500",
            )
        })?,
        _ => s.load_steps.ok_or_else(|| {
            InputError::new(
                "solver.load_steps",
                "a stepped or implicit quasi-static run needs `load_steps`",
                "e.g. load_steps = 100",
            )
        })?,
    };
    let break_rule = match s.break_rule.as_deref() {
        None | Some("all") => BreakRule::All,
        Some("worst") => BreakRule::Worst,
        Some(r) => {
            return Err(InputError::new(
                "solver.break_rule",
                format!("unknown rule `{r}`"),
                "use \"all\" (every bond past its critical stretch) or \"worst\" (the most overstressed one)",
            ))
        }
    };
    let implicit = mode == QuasiStaticMode::Implicit;
    Ok(QuasiStaticSettings {
        mode,
        steps,
        max_relaxations: s.max_relaxations.unwrap_or(match implicit {
            true => IMPLICIT_MAX_RELAXATIONS,
            false => STEPPED_MAX_RELAXATIONS,
        }),
        adr: AdrSettings {
            // The paper's per-iteration loading keeps the paper's ADR: it grows the load
            // every iteration and never stops on a rule.
            stopping: match mode {
                QuasiStaticMode::Stepped => stopping(s)?,
                _ => Stopping::Increment(ADR_TOLERANCE),
            },
            estimate: match mode {
                QuasiStaticMode::Stepped => estimate(s)?,
                _ => DampingEstimate::Local,
            },
            residual_tolerance: s.residual_tolerance,
            max_iterations: s.max_iterations.unwrap_or(LOAD_STEP_MAX_ITERATIONS),
            // Stepped: the nonlinear bond forces unless asked (`linear = true`: the
            // implicit stepper's small-strain model, relaxed).
            linear: mode == QuasiStaticMode::Stepped && s.linear == Some(true),
            // Load steps stop between steps, at a resumable state.
            stop_on_signal: false,
        },
        implicit: ImplicitSettings {
            method,
            tolerance: s.tolerance.unwrap_or(IMPLICIT_TOLERANCE),
            cascade_tolerance: s.cascade_tolerance.unwrap_or(CASCADE_TOLERANCE),
            cascade_patch: s.cascade_patch,
            break_rule,
            cascade_certificate: s.cascade_certificate.unwrap_or(true),
            cascade_recycle: s.cascade_recycle.map_or(CASCADE_RECYCLE, |k| {
                usize::try_from(k).unwrap_or(usize::MAX)
            }),
        },
    })
}
