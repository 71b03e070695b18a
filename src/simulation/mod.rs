//! The run driver behind `pdfem run` and `pdfem check`: setup → solve → observe → write.
//! One entry point, [`run`], dispatches on the case's dimension once, at the top;
//! everything below is generic over `D`. One file per solver family:
//! [`explicit`](self) dynamics, linear statics and ADR, quasi-static fracture; the
//! outputs, crack watch and checkpoint sections they share live beside them.

mod checkpoint;
mod crack_watch;
mod explicit;
mod outputs;
mod quasi_static;
mod statics;

pub use outputs::{exact_field, final_table, reference_errors};

use crate::case::build::{setup, Setup};
use crate::case::Case;
use crate::coupling::Model;
use crate::io::json::{num, Json, JsonExt};
use crate::io::write_atomic;
use std::path::{Path, PathBuf};

/// How to run.
#[derive(Clone, Debug, Default)]
pub struct RunOptions {
    /// Output folder (created if missing).
    pub out: PathBuf,
    /// No progress output.
    pub quiet: bool,
    /// When to write checkpoints (explicit runs).
    pub checkpoint: Option<Checkpointing>,
    /// The case text (after overrides): saved as `DIR/case.toml` and hashed into
    /// checkpoints. Empty: not saved, and checkpoints carry the hash of "".
    pub case_text: String,
    /// Continue from `DIR/checkpoint.bin`.
    pub resume: bool,
    /// Stop as if interrupted after this many steps (tests of the interruption path).
    pub stop_after: Option<u64>,
}

/// When an explicit run writes its checkpoint.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Checkpointing {
    /// Every this many steps.
    Steps(u64),
    /// Every this many seconds of wall time.
    Seconds(f64),
}

/// Why a run stopped early.
#[derive(Debug)]
pub enum RunError {
    /// Bad input, found before any work was done.
    Input(crate::InputError),
    /// The run went unstable; outputs up to the last good step were written.
    Unstable(crate::solver::StepError),
    /// An output could not be written.
    Io(PathBuf, std::io::Error),
    /// Stopped by a signal (or `stop_after`) after writing a checkpoint to the folder.
    Interrupted(PathBuf, u64),
    /// A checkpoint could not be used.
    Checkpoint(String),
}

impl std::fmt::Display for RunError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RunError::Input(e) => write!(f, "{e}"),
            RunError::Unstable(e) => write!(f, "run stopped: {e}"),
            RunError::Io(p, e) => write!(f, "cannot write {}: {e}", p.display()),
            RunError::Interrupted(p, step) => write!(
                f,
                "interrupted at step {step}; checkpoint and outputs so far written to {}\n  resume with: pdfem resume {}",
                p.display(),
                p.display()
            ),
            RunError::Checkpoint(m) => write!(f, "cannot resume: {m}"),
        }
    }
}

impl std::error::Error for RunError {}

impl From<crate::InputError> for RunError {
    fn from(e: crate::InputError) -> Self {
        RunError::Input(e)
    }
}

/// Runs a case and writes its outputs; returns the summary.
pub fn run(case: &Case, opts: &RunOptions) -> Result<Json, RunError> {
    match case.dim() {
        1 => run_dim::<1>(case, opts),
        2 => run_dim::<2>(case, opts),
        3 => run_dim::<3>(case, opts),
        _ => Err(crate::InputError::new(
            "model.setting",
            format!("unknown setting `{}`", case.model.setting),
            "use one of \"1d\", \"plane-stress\", \"plane-strain\", \"3d\"",
        )
        .into()),
    }
}

/// What `pdfem check` prints: the model's size and cost, without running it.
pub fn check(case: &Case) -> Result<Json, crate::InputError> {
    match case.dim() {
        1 => check_dim::<1>(case),
        2 => check_dim::<2>(case),
        3 => check_dim::<3>(case),
        _ => Err(crate::InputError::new(
            "model.setting",
            format!("unknown setting `{}`", case.model.setting),
            "use one of \"1d\", \"plane-stress\", \"plane-strain\", \"3d\"",
        )),
    }
}

/// Bond evaluations per second assumed for run-time estimates: the 2D two-thread median
/// of docs/performance.md (7e8) rounded down, since small models and 3D run slower.
const ESTIMATE_BOND_EVALS_PER_S: f64 = 5.0e8;

pub(super) fn plan<const D: usize>(
    case: &Case,
    model: &Model<D>,
) -> Result<(f64, u64), crate::InputError> {
    let limit = model.stable_time_step().limit();
    let s = &case.solver;
    match s.kind.as_str() {
        "explicit" => {}
        "static" | "adr" | "quasi-static" => return Ok((0.0, 0)),
        other => {
            return Err(crate::InputError::new(
                "solver.type",
                format!("unknown solver `{other}`"),
                "use \"explicit\", \"static\" (direct or Krylov linear statics), \"adr\" (adaptive dynamic relaxation) or \"quasi-static\" (fracture under slowly growing displacements)",
            ))
        }
    }
    if !(s.safety > 0.0 && s.safety <= 1.0) {
        return Err(crate::InputError::new(
            "solver.safety",
            "must lie in (0, 1]",
            "0.8 is the usual choice",
        ));
    }
    let dt = s.dt.unwrap_or(s.safety * limit);
    if !(dt > 0.0) {
        return Err(crate::InputError::new(
            "solver.dt",
            "must be > 0 (s)",
            "leave it out to use 0.8 x the stable step",
        ));
    }
    let steps = match (s.steps, s.end_time) {
        (Some(n), None) => n,
        (None, Some(t)) => (t / dt).ceil() as u64,
        (Some(_), Some(_)) => {
            return Err(crate::InputError::new(
                "solver.steps",
                "give `steps` or `end_time`, not both",
                "",
            ))
        }
        (None, None) => {
            return Err(crate::InputError::new(
                "solver.steps",
                "an explicit run needs `steps` or `end_time`",
                "e.g. steps = 2000",
            ))
        }
    };
    Ok((dt, steps))
}

/// The model's counts and constants; `bonds` is the number of intact (node, offset)
/// bonds at the start, pre-cracks cut.
pub(super) fn model_summary<const D: usize>(case: &Case, model: &Model<D>, bonds: u64) -> Json {
    let (pd, fem) = model.counts();
    let ts = model.stable_time_step();
    Json::obj()
        .with("case", case.name.as_str())
        .with("dimension", D)
        .with("setting", model.setting.name())
        .with("kernel", model.kernel.name())
        .with("nodes", pd + fem)
        .with("pd_points", pd)
        .with("fem_nodes", fem)
        .with("bonds", bonds)
        .with("elements", model.fem.count)
        .with("micromodulus_c0", model.c0)
        .with(
            "calibration_factors",
            Json::Array(model.calibration.iter().map(|&f| num(f)).collect()),
        )
        .with("critical_stretch", model.critical_stretch)
        .with("stable_time_step_pd_s", ts.pd)
        .with("stable_time_step_fem_s", ts.fem)
}

/// Bytes the explicit solver holds per slot: u, v, f (and f_ext with loads), bond
/// words, critical stretch, kind and no-fail flags.
fn memory_bytes<const D: usize>(model: &Model<D>, loads: bool) -> usize {
    let slots = model.slots();
    let vectors = if loads { 4 } else { 3 };
    slots * (vectors * D * 8 + 8 + 2) + model.bonds.state.bytes()
}

fn check_dim<const D: usize>(case: &Case) -> Result<Json, crate::InputError> {
    let su: Setup<D> = setup(case)?;
    let (dt, steps) = plan(case, &su.model)?;
    let evals = su.model.bonds.state.count_intact() as f64 * steps as f64;
    let mut j = model_summary(case, &su.model, su.model.bonds.state.count_intact())
        .with("time_step_s", dt)
        .with("steps", steps)
        .with(
            "memory_mib",
            memory_bytes(&su.model, su.loading.has_loads()) as f64 / 1048576.0,
        )
        .with("estimated_run_s", evals / ESTIMATE_BOND_EVALS_PER_S);
    let names: Vec<Json> = su
        .sets
        .iter()
        .map(|(k, v)| Json::String(format!("{k} ({} nodes)", v.len())))
        .collect();
    j.set("node_sets", Json::Array(names));
    Ok(j)
}

pub(super) fn write(path: &Path, bytes: &[u8]) -> Result<(), RunError> {
    write_atomic(path, bytes).map_err(|e| RunError::Io(path.to_path_buf(), e))
}

fn run_dim<const D: usize>(case: &Case, opts: &RunOptions) -> Result<Json, RunError> {
    if !matches!(case.solver.kind.as_str(), "explicit" | "quasi-static")
        && (opts.checkpoint.is_some() || opts.resume)
    {
        return Err(crate::InputError::new(
            "solver.type",
            format!("checkpoints are written by explicit and quasi-static runs only, not `{}` (a single solve of seconds)", case.solver.kind),
            "leave out --checkpoint-every",
        )
        .into());
    }
    match case.solver.kind.as_str() {
        "static" | "adr" => statics::run_static::<D>(case, opts),
        "quasi-static" => quasi_static::run_quasi_static::<D>(case, opts),
        _ => explicit::run_explicit::<D>(case, opts),
    }
}
