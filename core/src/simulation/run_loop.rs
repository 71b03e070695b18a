//! The one run loop of every solver family (explicit dynamics, quasi-static load
//! steps, a static or ADR solve): setup, the part of a split run, the measures, the
//! banner, then `loop {step, history row, snapshots, checkpoint, signals, progress}`,
//! and the end: tables, pictures and summary, and the error a stopped run returns.
//!
//! What differs between the families is a [`Stepper`]: how a step advances the state,
//! what a history row holds, what a checkpoint adds to the common sections, and what
//! the summary reports. A static or ADR solve is one step that keeps no checkpoint.
//! Adding a solver family is one file that implements it and one line in the dispatch
//! of `simulation::run_dim` (docs/architecture.md).

use super::checkpoint::{commit_pieces, drop_pieces, write_pieces, Manifest};
use super::crack_watch::CrackWatch;
use super::measure::{End, Measure};
use super::outputs::{write_summary, Snapshots};
use super::ranks::{self, Ending};
use super::summary::Summary;
use super::{setup_checked, write, Checked, Checkpointing, RunError, RunOptions, RunResult};
use crate::case::build::{Observer, Setup};
use crate::case::solver::SolverSettings;
use crate::case::CaseSpec;
use crate::coupling::Model;
use crate::distributed::Part;
use crate::io::checkpoint::{CheckpointError, Decoder, Encoder};
use crate::io::Table;
use crate::solver::{State, StepError};
use std::ops::Range;
use std::time::Instant;

/// What the loop holds for the whole run and lends a [`Stepper`] at every call.
pub(super) struct Run<'a, const D: usize> {
    pub case: &'a CaseSpec,
    pub opts: &'a RunOptions,
    pub model: Model<D>,
    /// This rank's part where the run is measured and written over the ranks, each
    /// holding its part; `None` on one process, and where rank 0 gathers the whole
    /// state ([`Stepper::measured_part`]).
    pub part: Option<&'a Part>,
    /// This rank's part of a run over several ranks, measured over them or not; `None`
    /// on one process.
    pub solve_part: Option<&'a Part>,
    /// The measuring side: on several ranks each rank measures its own nodes.
    pub m: Measure<'a>,
    pub observers: Vec<Observer>,
    /// Bonds intact at the start (after the pre-cracks): the reference for "broken".
    pub initial_bonds: u64,
    pub history: Table,
    /// On several ranks the tracker is rank 0's, fed by every rank's cracked points.
    pub watch: CrackWatch,
    pub snaps: Snapshots,
    /// Rank 0, which writes the outputs (the only process on one).
    pub root: bool,
    /// No messages: asked for, or a rank other than 0.
    pub quiet: bool,
    /// The case's hash, which every checkpoint carries.
    pub hash: u64,
}

impl<const D: usize> Run<'_, D> {
    /// The history columns every stepping family ends its rows with: the crack
    /// tracker's, then the PD share of an adaptive model.
    pub fn tail_columns(&self, adaptive: bool) -> impl Iterator<Item = String> {
        let share = adaptive.then(|| "pd_share".to_string());
        self.watch.columns().into_iter().chain(share)
    }

    /// Prints `msg` on stderr unless quiet.
    pub fn say(&self, msg: String) {
        if !self.quiet {
            crate::progress::line(format_args!("{msg}"));
        }
    }
}

/// The loading and timing a family takes from the checked case.
pub(super) struct Inputs<const D: usize> {
    pub loading: crate::bc::Loading<D>,
    pub initial_velocity: Vec<(usize, [f64; D])>,
    pub total_load: [f64; D],
    /// Time step (s) of an explicit run; 0 otherwise.
    pub dt: f64,
    /// Steps of an explicit run, load steps or iterations of a quasi-static one.
    pub steps: u64,
    /// The solver's settings, every default filled in.
    pub settings: SolverSettings,
}

/// What one step reports to the loop.
pub(super) struct Step {
    /// The run cannot go on (a non-finite value): it stops here and reports this.
    pub failure: Option<StepError>,
    /// Whether a stop was asked for (a signal on some rank), where the step already
    /// learnt it from all ranks in a collective of its own; `None`: the loop asks.
    pub stop_asked: Option<bool>,
}

/// A solver family run by [`run`]: the state it carries from step to step and what it
/// adds to the loop's rows, checkpoints and summary.
pub(super) trait Stepper<const D: usize>: Sized {
    /// The part the run is measured and written by, of this rank's `part`: all of it
    /// for the stepping families; a solve where rank 0 gathers the state measures as
    /// one process does.
    fn measured_part<'p>(_case: &CaseSpec, part: Option<&'p Part>) -> Option<&'p Part> {
        part
    }
    /// Whether a run measured as one process tracks the crack tips.
    fn watches_cracks() -> bool {
        true
    }
    /// Whether the family can write a checkpoint and resume from it.
    fn checkpoints(&self) -> bool {
        true
    }
    /// Sets the family up on the run's model (its part already applied) and prints its
    /// banner; the run's history table is still empty and gets [`Self::columns`].
    fn new(run: &mut Run<'_, D>, inputs: Inputs<D>) -> Result<Self, RunError>;
    /// The history table's columns.
    fn columns(&self, run: &Run<'_, D>) -> Vec<String>;
    /// Steps (or load steps) of the whole run.
    fn steps(&self) -> u64;
    /// Steps done: 0 on a fresh run, the checkpoint's on a resumed one.
    fn done(&self) -> u64;
    /// A fresh run, before the first step: an initial row or snapshot, a first load.
    fn begin(&mut self, run: &mut Run<'_, D>) -> Result<(), RunError>;
    /// Advances from step `k - 1` to step `k`.
    fn step(&mut self, run: &mut Run<'_, D>, k: u64) -> Result<Step, RunError>;
    /// One history row at step `k` (collective); `Some` stops the run with that error.
    fn record(&mut self, run: &mut Run<'_, D>, k: u64) -> Option<StepError>;
    /// Every how many steps a ParaView snapshot is written (0: at the end only).
    fn snapshot_every(&self, _run: &Run<'_, D>) -> u64 {
        0
    }
    /// Whether an interrupted run still writes the final snapshot.
    fn snapshot_when_interrupted(&self) -> bool;
    /// The kinematic state.
    fn state(&mut self) -> &mut State<D>;
    /// Writes the checkpoint's body into `e`: the family's own sections and the
    /// common ones (state, rows, tracker); `pieces` lists the ranks' fields.
    fn save(&self, run: &Run<'_, D>, e: &mut Encoder, pieces: Option<&Manifest>);
    /// Writes the fields of the own slots `own` into a rank's checkpoint piece.
    fn save_piece(&self, run: &Run<'_, D>, e: &mut Encoder, own: Range<usize>);
    /// Restores what [`Self::save`] wrote.
    fn restore(&mut self, run: &mut Run<'_, D>, d: &mut Decoder) -> Result<(), CheckpointError>;
    /// The line printed on resuming.
    fn resumed(&mut self, run: &mut Run<'_, D>) -> String;
    /// The progress line's text.
    fn progress(&self, run: &Run<'_, D>) -> String;
    /// A run that finished but whose solver did not converge: the message.
    fn not_converged(&self) -> Option<String> {
        None
    }
    /// The summary of a run that reached its end or stopped, on rank 0; `flags` are
    /// the wall time (s), whether it was interrupted and whether it failed.
    fn summary(
        &mut self,
        run: &mut Run<'_, D>,
        end: &mut End,
        flags: (f64, bool, bool),
    ) -> Result<Summary, RunError>;
}

/// Runs a case with the stepping family `S` and writes its outputs into `opts.out`.
pub(super) fn run<const D: usize, S: Stepper<D>>(
    case: &CaseSpec,
    opts: &RunOptions,
) -> Result<RunResult, RunError> {
    let t0 = Instant::now();
    let Checked {
        setup:
            Setup {
                mut model,
                loading,
                initial_velocity,
                observers,
                total_load,
                ..
            },
        settings,
        dt,
        steps,
        ..
    } = setup_checked::<D>(case, opts.pencils)?;
    std::fs::create_dir_all(&opts.out).map_err(|e| RunError::Io(opts.out.clone(), e))?;
    // On several ranks: each holds, moves and measures its own slabs; rank 0 writes.
    let part = ranks::part_for(case, &mut model, opts.pencils)?;
    let solve_part = part.as_ref();
    let root = solve_part.is_none_or(|p| p.is_root());
    let part = S::measured_part(case, solve_part);
    let m = Measure::new(&model, part, &observers);
    let initial_bonds = m.intact(&model);
    let mut run = Run {
        case,
        opts,
        model,
        part,
        solve_part,
        m,
        observers,
        initial_bonds,
        history: Table::new(Vec::new()),
        // Set once the family is set up: a first force evaluation may break bonds.
        watch: CrackWatch::none(),
        snaps: Snapshots::new(&opts.out)?,
        root,
        quiet: opts.quiet || !root,
        hash: crate::io::checkpoint::case_hash(&opts.case_text),
    };
    let inputs = Inputs {
        loading,
        initial_velocity,
        total_load,
        settings,
        dt,
        steps,
    };
    let mut stepper = S::new(&mut run, inputs)?;
    run.watch = match part {
        None if S::watches_cracks() => CrackWatch::new(case, &run.model),
        None => CrackWatch::none(),
        Some(p) => CrackWatch::spread(case, &run.model, p),
    };
    run.history = Table::new(stepper.columns(&run));
    let ck_path = opts.out.join("checkpoint.bin");
    if opts.resume {
        let decoded = crate::io::read_regular(&ck_path)
            .map_err(|e| format!("cannot read {}: {e}", ck_path.display()))
            .and_then(|bytes| {
                let mut d = Decoder::open(&bytes, run.hash).map_err(|e| e.0)?;
                stepper.restore(&mut run, &mut d).map_err(|e| e.0)
            })
            .map_err(RunError::Checkpoint);
        // A checkpoint that one rank cannot read stops every rank.
        ranks::agreed(decoded)?;
        let line = stepper.resumed(&mut run);
        run.say(line);
    } else {
        if !opts.case_text.is_empty() && root {
            write(&opts.out.join("case.toml"), opts.case_text.as_bytes())?;
            // The folder relative file paths in the case (an STL body) are read from,
            // for a resume, which reads DIR/case.toml.
            if let Some(dir) = case_dir(run.case) {
                write(&opts.out.join(super::CASE_DIR_FILE), dir.as_bytes())?;
            }
        }
        stepper.begin(&mut run)?;
    }
    let ending = step_loop(&mut run, &mut stepper, &ck_path)?;
    finish(run, stepper, t0, ending)
}

/// The steps from the current one to the end, or to a stop: returns the failure that
/// ended the run early, whether it was interrupted (a checkpoint written), and the last
/// step done.
fn step_loop<const D: usize, S: Stepper<D>>(
    run: &mut Run<'_, D>,
    stepper: &mut S,
    ck_path: &std::path::Path,
) -> Result<(Option<StepError>, bool, u64), RunError> {
    let steps = stepper.steps();
    let every = run
        .case
        .output
        .history_every
        .unwrap_or((steps / 200).max(1))
        .max(1);
    let snapshot_every = stepper.snapshot_every(run);
    let opts = run.opts;
    // A one-step solve reports its own progress.
    let mut progress = crate::progress::Progress::new(steps, run.quiet || steps <= 1);
    let start = stepper.done();
    let mut last_ck = Instant::now();
    let (mut failure, mut interrupted, mut done) = (None, false, start);
    for k in start + 1..=steps {
        let step = stepper.step(run, k)?;
        if step.failure.is_some() {
            failure = step.failure;
            break;
        }
        if k.is_multiple_of(every) || k == steps {
            if let Some(e) = stepper.record(run, k) {
                failure = Some(e);
                break;
            }
        }
        if snapshot_every > 0 && k.is_multiple_of(snapshot_every) {
            run.snaps
                .write_ranked(&run.model, stepper.state(), run.part)?;
        }
        done = k;
        let due = match opts.checkpoint {
            Some(Checkpointing::Steps(n)) => n > 0 && k.is_multiple_of(n),
            Some(Checkpointing::Seconds(t)) => last_ck.elapsed().as_secs_f64() >= t,
            None => false,
        };
        // A signal on any rank stops every rank at this step; the time-based schedule
        // is rank 0's, so that all ranks take part in the same gathers.
        let asked = step
            .stop_asked
            .unwrap_or_else(|| !crate::distributed::ops::agree(!crate::signal::requested()));
        let stop = (asked || opts.stop_after.is_some_and(|n| k - start >= n)) && k < steps;
        let due = ranks::from_root(run.part, due);
        if (due || stop) && stepper.checkpoints() {
            write_checkpoint(run, stepper, ck_path, k)?;
            last_ck = Instant::now();
        }
        if stop {
            interrupted = true;
            break;
        }
        progress.update(k, || stepper.progress(run));
    }
    progress.finish();
    Ok((failure, interrupted, done))
}

/// The checkpoint after step `k`: inline on one process; on several ranks each rank's
/// own slots in its piece and rank 0 the rest and the manifest.
fn write_checkpoint<const D: usize, S: Stepper<D>>(
    run: &Run<'_, D>,
    stepper: &S,
    ck_path: &std::path::Path,
    k: u64,
) -> Result<(), RunError> {
    let encode = |pieces: Option<&Manifest>| {
        let mut e = Encoder::new(run.hash);
        stepper.save(run, &mut e, pieces);
        e.finish()
    };
    let out = &run.opts.out;
    match run.part {
        None => {
            write(ck_path, &encode(None))?;
            drop_pieces(out);
        }
        Some(p) => {
            let m = write_pieces(out, run.hash, p, k, |e, own| {
                stepper.save_piece(run, e, own)
            })?;
            let written = match run.root {
                true => write(ck_path, &encode(Some(&m))),
                false => Ok(()),
            };
            commit_pieces(out, p, &m, written)?;
        }
    }
    Ok(())
}

/// The end of a run: the last snapshot, the end measures (collective), then on rank 0
/// the tables, pictures and summary; the other ranks return rank 0's outcome.
fn finish<const D: usize, S: Stepper<D>>(
    mut run: Run<'_, D>,
    mut stepper: S,
    t0: Instant,
    (failure, interrupted, step): (Option<StepError>, bool, u64),
) -> Result<RunResult, RunError> {
    // Where rank 0 gathered the state, it alone writes the snapshot.
    let writes = run.root || run.part.is_some();
    if writes && (!interrupted || stepper.snapshot_when_interrupted()) {
        run.snaps
            .write_ranked(&run.model, stepper.state(), run.part)?;
    }
    let wall = t0.elapsed().as_secs_f64();
    let opts = run.opts;
    // What the end of the run measures over the ranks, before rank 0 writes alone.
    let mut end = run.m.end(
        (&run.model, stepper.state(), run.initial_bonds),
        (&run.watch, &run.history),
        &opts.out,
    )?;
    let not_converged = stepper.not_converged();
    if !run.root {
        let ending = match (interrupted, failure, not_converged) {
            (true, _, _) => Ending::Interrupted(step),
            (false, Some(e), _) => Ending::Unstable(e),
            (false, None, Some(_)) => Ending::NotConverged,
            (false, None, None) => Ending::Done,
        };
        let whose = (run.case, &run.model, run.initial_bonds);
        return ranks::follower_end(whose, run.history, &opts.out, ending);
    }
    let nodes = end.write_tables(opts, (&run.model, stepper.state()), &run.history)?;
    let flags = (wall, interrupted, failure.is_some());
    let mut summary = stepper.summary(&mut run, &mut end, flags)?;
    end.count_into(&mut summary, &run.m);
    write_summary(opts, &summary, wall)?;
    if interrupted {
        return Err(RunError::Interrupted(opts.out.clone(), step));
    }
    if let Some(e) = failure {
        return Err(RunError::Unstable(e));
    }
    if let Some(m) = not_converged {
        return Err(RunError::NotConverged(opts.out.clone(), m));
    }
    Ok(RunResult {
        summary,
        history: run.history,
        nodes,
    })
}

/// The absolute folder of the case file, where it has one.
fn case_dir(case: &CaseSpec) -> Option<String> {
    let dir = case.base_dir.as_ref()?;
    let dir = if dir.as_os_str().is_empty() {
        std::path::Path::new(".")
    } else {
        dir.as_path()
    };
    Some(std::fs::canonicalize(dir).ok()?.to_str()?.to_string())
}
