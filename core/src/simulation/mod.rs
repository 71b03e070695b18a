//! The run driver behind `pdfem run` and `pdfem check`: setup → solve → observe → write.
//! One entry point, [`run`], dispatches on the case's dimension once, at the top;
//! everything below is generic over `D`. One file per solver family:
//! [`explicit`](self) dynamics, linear statics and ADR, quasi-static fracture; the
//! outputs, crack watch and checkpoint sections they share live beside them.

mod checkpoint;
mod crack_watch;
mod explicit;
mod measure;
mod mesh_explicit;
mod mesh_run;
mod outputs;
pub mod plan;
mod quasi_static;
mod ranks;
mod run_loop;
mod statics;
pub mod summary;

pub use outputs::{exact_field, final_table, reference_errors, NodeFields};
pub use summary::{
    CheckReport, CrackSummary, EnergyBalance, ModelSummary, ObserverSummary, ReferenceErrors,
    SolverDetails, Summary, TipSummary,
};

use crate::case::build::Setup;
use crate::case::solver::SolverSettings;
use crate::case::CaseSpec;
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
    /// Clear pdfem's own outputs of an earlier run in `out` first; without it, a folder
    /// holding another run is refused (old snapshots would mix with the new ones).
    pub overwrite: bool,
    /// Worker threads for this run (a pool of its own); `None`: the global pool (all
    /// cores unless the caller set it). The results are the same bits for any count.
    pub threads: Option<usize>,
    /// Write `final.csv` straight from the state and return no node fields
    /// ([`RunResult::nodes`] empty), as on several ranks: the command line's choice,
    /// which spares a copy of every node's fields (65 bytes a node in 3D) at the end.
    pub files_only: bool,
    /// Under mpirun, 3D explicit runs: split in pencils, every plane's rows cut into
    /// this many pieces and the last axis into ranks / pieces blocks (a divisor of the
    /// rank count). 0 or 1: slabs. It changes how the ranks share the lattice, never
    /// the result (`pdfem run --pencils`).
    pub pencils: usize,
}

/// The files and folders a run writes into its output folder.
pub const OUTPUT_FILES: &[&str] = &[
    "summary.json",
    "history.csv",
    "final.csv",
    "case.toml",
    "checkpoint.bin",
    "checkpoint",
    "series.pvd",
    "damage.png",
    "displacement.png",
    "stress.png",
    "error.png",
    "load_displacement.png",
    "tip_speed.png",
    "vtu",
    CASE_DIR_FILE,
];

/// The file a run leaves beside `case.toml` with the absolute folder of the case file it
/// ran, so that a resume reads the case's relative file paths (an STL body) from where
/// the first run did.
pub const CASE_DIR_FILE: &str = ".pdfem-case-dir";

/// The most worker threads a run takes: 4 per core. Past the cores threads only take
/// turns, and a pool of 100,000 takes longer to start than a run (and ignores signals
/// meanwhile).
pub fn max_threads() -> usize {
    4 * std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// The lock file a run (or a resume) holds in its output folder for as long as it
/// writes there, so that a second run into the same folder is refused at once instead of
/// mixing its files with the first's.
pub const LOCK_FILE: &str = ".pdfem.lock";

/// Creates `out` if missing and takes its lock ([`LOCK_FILE`], an exclusive `flock`),
/// or says which run holds it. The lock goes with the returned file: when the run ends,
/// or when its process dies.
fn lock_output(out: &Path) -> Result<std::fs::File, RunError> {
    std::fs::create_dir_all(out).map_err(|e| RunError::Io(out.to_path_buf(), e))?;
    let path = out.join(LOCK_FILE);
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .map_err(|e| RunError::Io(path.clone(), e))?;
    match file.try_lock() {
        Ok(()) => Ok(file),
        Err(std::fs::TryLockError::WouldBlock) => Err(crate::InputError::new(
            "--out",
            format!(
                "another pdfem run is writing into {} (it holds {})",
                out.display(),
                path.display()
            ),
            "wait for it to end, or choose another folder",
        )
        .into()),
        Err(std::fs::TryLockError::Error(e)) => Err(RunError::Io(path, e)),
    }
}

/// Makes `out` ready for a new run: refuses a folder holding an earlier run unless
/// `overwrite`, which removes that run's files (and only pdfem's own: other files stay).
fn prepare_output(out: &Path, overwrite: bool) -> Result<(), RunError> {
    let earlier: Vec<&str> = OUTPUT_FILES
        .iter()
        .copied()
        .filter(|f| {
            let p = out.join(f);
            if *f == "vtu" {
                p.is_dir()
            } else {
                p.is_file()
            }
        })
        .collect();
    if earlier.is_empty() {
        return Ok(());
    }
    if !overwrite {
        return Err(crate::InputError::new(
            "--out",
            format!(
                "{} holds the outputs of an earlier run ({})",
                out.display(),
                earlier.join(", ")
            ),
            "pass --overwrite to clear them first, choose another folder, or `pdfem resume` it",
        )
        .into());
    }
    for f in earlier {
        let p = out.join(f);
        let gone = if f == "vtu" {
            // Only the snapshots pdfem names; the folder goes if that empties it.
            std::fs::read_dir(&p)
                .map_err(|e| RunError::Io(p.clone(), e))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|q| {
                    q.file_name().and_then(|n| n.to_str()).is_some_and(|n| {
                        n.starts_with("step_") && (n.ends_with(".vtu") || n.ends_with(".pvtu"))
                    })
                })
                .try_for_each(std::fs::remove_file)
                .and_then(|_| match std::fs::remove_dir(&p) {
                    Err(e) if e.kind() != std::io::ErrorKind::DirectoryNotEmpty => Err(e),
                    _ => Ok(()),
                })
        } else {
            std::fs::remove_file(&p)
        };
        gone.map_err(|e| RunError::Io(p, e))?;
    }
    Ok(())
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
    /// A relaxation hit its iteration cap before its stopping rule; the outputs were
    /// written, with `"converged": false` in summary.json.
    NotConverged(PathBuf, String),
    /// Stopped by a signal during a solve that keeps no checkpoint (static, ADR);
    /// nothing was written.
    Stopped(String),
    /// Stopped by a signal during a run that keeps no checkpoint but wrote what it had
    /// into the folder (a mesh case's load steps): where, and what it kept.
    StoppedKept(PathBuf, String),
}

/// Exit code of a relaxation that did not converge (its outputs are written).
pub const NOT_CONVERGED_EXIT_CODE: u8 = 4;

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
            RunError::NotConverged(p, m) => write!(
                f,
                "not converged: {m}; outputs (summary.json says \"converged\": false) in {}",
                p.display()
            ),
            RunError::Stopped(m) => write!(f, "stopped by a signal {m}; no outputs written"),
            RunError::StoppedKept(p, m) => {
                write!(f, "stopped by a signal {m}; outputs so far in {}", p.display())
            }
        }
    }
}

impl std::error::Error for RunError {}

impl From<crate::InputError> for RunError {
    fn from(e: crate::InputError) -> Self {
        RunError::Input(e)
    }
}

/// What a finished run returns besides its files: the summary (summary.json), the
/// history (history.csv) and the final node fields (final.csv), the same numbers.
#[derive(Clone, Debug)]
pub struct RunResult {
    /// What summary.json holds.
    pub summary: Summary,
    /// What history.csv holds: one row per step or equilibrium state.
    pub history: crate::io::Table,
    /// What final.csv holds.
    pub nodes: NodeFields,
}

/// Runs a case and writes its outputs into `opts.out`; returns what they hold.
pub fn run(case: &CaseSpec, opts: &RunOptions) -> Result<RunResult, RunError> {
    crate::memory::keep_large_arrays_lazy();
    match opts.threads {
        // On a worker of the pool, so that the solvers' many small parallel loops start
        // without waking a thread and blocking this one each time (a Krylov solve of
        // 20,000 unknowns ran a third of its time in the kernel's futex calls).
        None => rayon::scope(|_| run_here(case, opts)),
        Some(0) => Err(crate::InputError::new(
            "threads",
            "0 worker threads cannot run anything",
            "give at least 1, or leave it out to use all cores",
        )
        .into()),
        Some(n) if n > max_threads() => Err(crate::InputError::new(
            "threads",
            format!(
                "{n} worker threads are more than {} (4 per core of this machine)",
                max_threads()
            ),
            "more threads than cores only slow a run down; leave it out to use all cores",
        )
        .into()),
        Some(n) => rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .map_err(|e| RunError::Io(opts.out.clone(), std::io::Error::other(e.to_string())))?
            .install(|| run_here(case, opts)),
    }
}

/// Removes the `.NAME.tmp` files an atomic write leaves when its process is killed
/// mid-write (`crate::io::write_atomic_with`), in `out` and its `vtu` folder. Only a run
/// holding the folder's lock calls it, so no other writer's temporaries are taken.
/// A static solver's failure as the run's error: a stop signal during the solve or its
/// setup stops the run (exit 128 + the signal); anything else is the solver's input.
pub(super) fn static_failure(e: crate::solver::statics::StaticError) -> RunError {
    match e.0.strip_prefix(crate::solver::statics::INTERRUPTED) {
        Some(during) => RunError::Stopped(during.trim().to_string()),
        None => RunError::Input(crate::InputError::new("solver", e.0, "")),
    }
}

fn drop_temporaries(out: &Path) {
    for dir in [out.to_path_buf(), out.join("vtu")] {
        for entry in std::fs::read_dir(&dir).into_iter().flatten().flatten() {
            let name = entry.file_name();
            let name = name.to_string_lossy();
            if name.starts_with('.') && name.ends_with(".tmp") && entry.path().is_file() {
                let _ = std::fs::remove_file(entry.path());
            }
        }
    }
}

fn run_here(case: &CaseSpec, opts: &RunOptions) -> Result<RunResult, RunError> {
    ranks::check_solver(case, opts.pencils)?;
    // On several ranks only rank 0 touches the output folder; all agree before going on.
    let root = crate::distributed::world().is_none_or(|(r, _)| r == 0);
    // Held until this function returns: the kernel lets it go if the process dies.
    let mut _lock = None;
    let prepared = if root {
        lock_output(&opts.out).and_then(|lock| {
            _lock = Some(lock);
            drop_temporaries(&opts.out);
            match opts.resume {
                true => Ok(()),
                false => prepare_output(&opts.out, opts.overwrite),
            }
        })
    } else {
        Ok(())
    };
    if !crate::distributed::ops::agree(prepared.is_ok()) {
        prepared?;
        return Err(crate::InputError::new(
            "--out",
            "rank 0 refused the output folder",
            "see rank 0's message",
        )
        .into());
    }
    let result = match case.dim() {
        1 => run_dim::<1>(case, opts),
        2 => run_dim::<2>(case, opts),
        3 => run_dim::<3>(case, opts),
        _ => Err(crate::InputError::new(
            "model.setting",
            format!("unknown setting `{}`", case.model.setting),
            "use one of \"1d\", \"plane-stress\", \"plane-strain\", \"3d\"",
        )
        .into()),
    };
    // A signal reaches one rank; the others stopped because it did (they agreed to).
    // Every rank takes its number, so that the whole job exits with 128 + it. All ranks
    // of an interrupted run get here with the same error, so the reduction matches.
    if matches!(result, Err(RunError::Interrupted(..))) && crate::distributed::world().is_some() {
        let mut sig = [crate::signal::stop_signal() as f64];
        crate::distributed::ops::all_max(&mut sig);
        crate::signal::set_stop_signal(sig[0] as i32);
    }
    result
}

/// What `pdfem check` prints: the model's size and cost, without running it.
pub fn check(case: &CaseSpec) -> Result<CheckReport, crate::InputError> {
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

/// A case's model and loading with everything `run` will check before it starts: the
/// solver's keys, the time step, the memory and time the run needs.
pub(super) struct Checked<const D: usize> {
    /// The model, loading, sets and observers.
    pub setup: Setup<D>,
    /// The solver family.
    pub kind: plan::SolverKind,
    /// Time step (s) of an explicit run; 0 otherwise.
    pub dt: f64,
    /// Steps of an explicit run, load steps or iterations of a quasi-static one.
    pub steps: u64,
    /// The solver's settings, every default filled in.
    pub settings: SolverSettings,
    /// The run's cost.
    pub estimate: plan::Estimate,
}

/// The one validation path of `check` and `run`: solver keys and values, then the
/// model (refused before allocation if the lattice cannot fit), then the time step
/// and the memory the solver will need.
pub(super) fn setup_checked<const D: usize>(
    case: &CaseSpec,
    pencils: usize,
) -> Result<Checked<D>, crate::InputError> {
    let (kind, settings) = plan::validate(case)?;
    let split = ranks::part_build(case, pencils);
    let mut setup = crate::case::build::setup_part::<D>(case, split);
    if let Some((rank, ranks)) = crate::distributed::world().filter(|w| w.1 > 1) {
        // A rank that builds only its part misses some errors that another rank, or the
        // whole model, finds; the split's own refusal (too many ranks) comes from the
        // build. Each check is followed by one that all ranks take together, so all stop
        // on the first rank's error, which rank 0 prints.
        if let Some(e) = ranks::first_error(ranks, setup.as_ref().err()) {
            return Err(e);
        }
        if let (true, Ok(su)) = (ranks::builds_parts(case), &mut setup) {
            // Where rank 0 holds the whole model, its split is checked here.
            let split = su.model.decomposition(ranks, pencils.max(1)).err();
            if let Some(e) = ranks::first_error(ranks, split.as_ref()) {
                return Err(e);
            }
            ranks::check_pre_cracks(&su.model)?;
            ranks::share_stable_step(&mut su.model, (rank, ranks), pencils)?;
        }
    }
    let checked = checked_from(case, (kind, settings), setup?);
    if let Some((_, ranks)) = crate::distributed::world().filter(|w| w.1 > 1) {
        if let Some(e) = ranks::first_error(ranks, checked.as_ref().err()) {
            return Err(e);
        }
    }
    checked
}

fn checked_from<const D: usize>(
    case: &CaseSpec,
    (kind, settings): (plan::SolverKind, SolverSettings),
    setup: Setup<D>,
) -> Result<Checked<D>, crate::InputError> {
    let (dt, steps) = match (kind, &settings) {
        (plan::SolverKind::Explicit, _) => plan::time_steps(case, &setup.model)?,
        (_, SolverSettings::QuasiStatic(q)) => (0.0, q.steps),
        _ => (0.0, 0),
    };
    crate::case::build::check_velocities(case, &setup)?;
    let estimate = plan::estimate(case, &setup.model, kind, steps, setup.loading.has_loads());
    plan::fits(case, &setup.model, kind, &estimate)?;
    Ok(Checked {
        setup,
        kind,
        settings,
        dt,
        steps,
        estimate,
    })
}

fn check_dim<const D: usize>(case: &CaseSpec) -> Result<CheckReport, crate::InputError> {
    if case.geometry.mesh.is_some() {
        return mesh_run::check::<D>(case);
    }
    // `pdfem check` has no --pencils: it checks the slabs a plain run would cut.
    let mut c: Checked<D> = setup_checked(case, 1)?;
    // Under mpirun: what `run` would refuse on this rank count, refused here too.
    let part = ranks::check_solver(case, 1)
        .and_then(|_| ranks::part_for(case, &mut c.setup.model, 1))
        .map_err(|e| match e {
            RunError::Input(i) => i,
            other => crate::InputError::new("mpirun -np", other.to_string(), ""),
        })?;
    let su = &c.setup;
    // Where every rank holds a part, a part counts its own bonds and elements only: the
    // model's are counted over the ranks (rank 0 prints them). Otherwise rank 0 holds
    // the whole model.
    let split = part.as_ref().filter(|_| ranks::root_builds_part(case));
    let m = measure::Measure::new(&su.model, split, &[]);
    let mut model = ModelSummary::of(case, &su.model, m.intact(&su.model));
    model.elements = m.element_count;
    Ok(CheckReport {
        model,
        solver: c.kind.name().to_string(),
        time_step_s: (c.dt > 0.0).then_some(c.dt),
        steps: c.steps,
        memory_mib: c.estimate.memory_bytes / 1048576.0,
        estimated_run_s: c.estimate.run_s,
        estimate_basis: c.estimate.basis.clone(),
        available_memory_mib: crate::memory::available_memory().map(|a| a / 1048576.0),
        node_sets: {
            // A rank's part lists `all` only where a key names it.
            let all = (!su.sets.contains_key("all")).then(|| ("all", su.model.nodes().count()));
            all.into_iter()
                .chain(su.sets.iter().map(|(k, v)| (k.as_str(), v.len())))
                .map(|(k, n)| format!("{k} ({n} nodes)"))
                .collect()
        },
    })
}

pub(super) fn write(path: &Path, bytes: &[u8]) -> Result<(), RunError> {
    write_atomic(path, bytes).map_err(|e| RunError::Io(path.to_path_buf(), e))
}

fn run_dim<const D: usize>(case: &CaseSpec, opts: &RunOptions) -> Result<RunResult, RunError> {
    if case.geometry.mesh.is_some() {
        return mesh_run::run::<D>(case, opts);
    }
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
        "static" | "adr" => run_loop::run::<D, statics::SolveSteps<D>>(case, opts),
        "quasi-static" => run_loop::run::<D, quasi_static::QuasiStaticSteps<D>>(case, opts),
        _ => run_loop::run::<D, explicit::ExplicitSteps<D>>(case, opts),
    }
}
