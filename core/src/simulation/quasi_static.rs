//! Quasi-static fracture: load steps with re-equilibration, or the paper's
//! per-iteration loading.

use super::checkpoint::{
    commit_pieces, drop_pieces, get_fields, get_rows, get_state, get_tracker, put_fields, put_rows,
    put_state, put_tracker, read_pieces, write_pieces, Manifest,
};
use super::crack_watch::CrackWatch;
use super::measure::Measure;
use super::outputs::{history_columns, load_displacement_series, write_summary, Snapshots};
use super::summary::{ObserverSummary, SolverDetails, Summary};
use super::RunResult;
use super::{setup_checked, Checked};
use super::{write, Checkpointing, RunError, RunOptions};
use crate::case::build::Setup;
use crate::case::CaseSpec;
use crate::coupling::Model;
use crate::io::Table;
use crate::solver::State;
use std::collections::BTreeMap;
use std::time::Instant;

/// Default `solver.cascade_patch` (horizons).
const DEFAULT_PATCH: f64 = 3.5;

/// Quasi-static fracture by ADR on the nonlinear bond forces: load steps with
/// re-equilibration until no bond breaks, or the paper's per-iteration loading.
pub(super) fn run_quasi_static<const D: usize>(
    case: &CaseSpec,
    opts: &RunOptions,
) -> Result<RunResult, RunError> {
    use crate::solver::adr::{Adr, AdrSettings};
    use crate::solver::implicit::{BreakRule, ImplicitSteps};
    use crate::solver::statics::Method;
    let t0 = Instant::now();
    let Checked {
        setup:
            Setup {
                mut model,
                loading,
                observers,
                ..
            },
        steps,
        per_iteration,
        ..
    } = setup_checked::<D>(case)?;
    std::fs::create_dir_all(&opts.out).map_err(|e| RunError::Io(opts.out.clone(), e))?;
    // On several ranks (ADR load steps only): each holds and relaxes its own slabs, and
    // the rows and outputs are measured over the ranks (simulation::measure).
    let part = super::ranks::part_for(case, &mut model)?;
    let part = part.as_ref();
    let m = Measure::new(&model, part, &observers);
    let root = part.is_none_or(|p| p.is_root());
    let quiet = opts.quiet || !root;
    let sv = &case.solver;
    let implicit = sv.mode.as_deref() == Some("implicit");
    let mode = if per_iteration {
        "per-iteration"
    } else if implicit {
        "implicit"
    } else {
        "stepped"
    };
    let say = |msg: String| {
        if !quiet {
            eprintln!("{msg}");
        }
    };
    let bonds0 = m.intact(&model);
    let (pd, fem) = model.counts();
    say(format!("pdfem: {} — {D}D {}, {pd} PD points, {fem} FEM nodes, {bonds0} bonds, {} elements; quasi-static ({mode}), {steps} steps", case.name, model.setting.name(), m.element_count));
    let settings = AdrSettings {
        increment_tolerance: sv.tolerance.unwrap_or(1e-10),
        residual_tolerance: sv.residual_tolerance,
        max_iterations: sv.max_iterations.unwrap_or(100_000),
        linear: false,
        stop_on_signal: false,
    };
    let mut eq = if implicit {
        // Auto is Krylov here: a direct solve refactors after every break, while Krylov
        // restarts from the last solution (hole plate: 40.6 s direct, 10.1 s Krylov).
        // On graded FEM only the direct solver applies (the case check refuses Krylov).
        let method = match sv.method.as_deref() {
            Some("direct") => Method::Direct,
            _ if model.graded.is_some() => Method::Direct,
            _ => Method::Krylov,
        };
        let rule = match sv.break_rule.as_deref() {
            Some("worst") => BreakRule::Worst,
            _ => BreakRule::All,
        };
        let mut steps = ImplicitSteps::new(
            &model,
            &loading,
            method,
            // 1e-8: on the hole plate the same bonds break as at 1e-12 and the peak moves
            // by 1e-6 relative, in half the iterations (docs/performance.md).
            (
                sv.tolerance.unwrap_or(1e-8),
                // 1e-5: with whole-model re-solves only, the 200 mm centre-cracked plate
                // of docs/validation.md reaches the same peak at 1e-5 as at 1e-8
                // (901.2 N) in 370 against 361 solves, at 40 % of the time.
                sv.cascade_tolerance.unwrap_or(1e-5),
            ),
            rule,
            sv.max_relaxations.unwrap_or(1000),
        )
        .map_err(|e| RunError::Input(crate::InputError::new("solver", e.0, "")))?;
        // Cells, from horizons: 3.5 horizons is 11 cells at δ = 3Δ.
        // An LPS point's force reads its neighbours' dilatations, two horizons out, which
        // the local relaxation (solver::patch) does not hold; its cascades re-solve the
        // whole model.
        if model.lps.is_some() && sv.cascade_patch.is_some_and(|r| r > 0.0) {
            return Err(RunError::Input(crate::InputError::new(
                "solver.cascade_patch",
                "the local relaxations are for bond-based models",
                "leave it out (or 0) with model.formulation = \"lps\": its cascades re-solve the whole model",
            )));
        }
        let patch = if model.lps.is_some() {
            0.0
        } else {
            sv.cascade_patch.unwrap_or(DEFAULT_PATCH)
        };
        steps.patch_radius = (patch * model.horizon / model.grid.spacing).ceil() as usize;
        say(format!(
            "implicit load steps: {:?} solves of {} unknowns",
            steps.solver().method(),
            steps.solver().unknowns()
        ));
        Equilibrium::Implicit(Box::new(steps))
    } else {
        let mut adr = Adr::new(&model, &loading, settings);
        adr.part = part.cloned();
        if let Some(p) = part {
            say(super::ranks::split_line(p, model.slots(), D));
        }
        Equilibrium::Adr(Box::new(adr))
    };
    let mut s = State::<D>::at_rest(model.slots());
    // On several ranks the tracker is rank 0's, fed by every rank's cracked points.
    let mut watch = match part {
        None => CrackWatch::new(case, &model),
        Some(p) => CrackWatch::spread(case, &model, p),
    };
    let adaptive_every = model.adaptive.as_ref().map(|a| a.every);
    let mut columns: Vec<String> = [
        "step",
        "load_factor",
        if implicit { "solves" } else { "adr_iterations" },
        "broken_bonds",
        "max_damage",
    ]
    .iter()
    .map(|c| c.to_string())
    .collect();
    columns.extend(history_columns(&observers, D).into_iter().skip(7));
    columns.extend(watch.columns());
    if adaptive_every.is_some() {
        columns.push("pd_share".into());
    }
    let mut history = Table::new(columns);
    let every = case
        .output
        .history_every
        .unwrap_or((steps / 200).max(1))
        .max(1);
    let mut total_iterations = 0u64;
    let mut capped = 0u64;
    let mut all_converged = true;
    let mut progress = crate::progress::Progress::new(steps, quiet);
    // One row; on several ranks rank 0's, from every rank's measures (collective).
    let record = |model: &Model<D>,
                  s: &State<D>,
                  step: u64,
                  factor: f64,
                  iters: u64,
                  history: &mut Table,
                  watch: &mut CrackWatch| {
        let broken = m.broken(model, bonds0);
        let damage = model.damage();
        let max_damage = m.max_damage(model, &damage);
        let observed = m.observer_values(&observers, model, s);
        let tips = match watch.is_spread() {
            false => watch.update(&damage, step, factor, broken),
            true => watch.update_spread(model, &damage, (step, factor, broken)),
        };
        if !root {
            return;
        }
        let mut row = vec![step as f64, factor, iters as f64, broken as f64, max_damage];
        row.extend(observed);
        row.extend(tips);
        if adaptive_every.is_some() {
            row.push(model.pd_share());
        }
        history.rows.push(row);
    };
    // Checkpoints (and interruption) at the end of a load step or iteration.
    let hash = crate::io::checkpoint::hash(opts.case_text.as_bytes());
    let ck_path = opts.out.join("checkpoint.bin");
    // On several ranks the fields and the relaxation state are in the ranks' pieces
    // (`pieces`), the rest in rank 0's file.
    let save = |model: &Model<D>,
                eq: &Equilibrium<D>,
                s: &State<D>,
                (done, totals): (u64, (u64, u64, bool)),
                (history, watch): (&Table, &CrackWatch),
                pieces: Option<&Manifest>| {
        let mut e = crate::io::checkpoint::Encoder::new(hash);
        e.u64(D as u64);
        e.u64(done);
        e.u64(totals.0);
        e.u64(totals.1);
        e.u64(totals.2 as u64);
        put_state(&mut e, model, s, false, pieces);
        if pieces.is_none() {
            eq.save(&mut e, 0..model.slots());
        }
        put_rows(&mut e, history);
        put_tracker(&mut e, watch);
        e.finish()
    };
    let mut done = 0u64;
    if opts.resume {
        let restore =
            |d: &mut crate::io::checkpoint::Decoder,
             model: &mut Model<D>,
             eq: &mut Equilibrium<D>,
             s: &mut State<D>|
             -> Result<(u64, u64, u64, bool), crate::io::checkpoint::CheckpointError> {
                use crate::io::checkpoint::CheckpointError;
                if d.u64()? != D as u64 {
                    return Err(CheckpointError(
                        "the checkpoint is for another dimension".into(),
                    ));
                }
                let (done, iters, capped, conv) = (d.u64()?, d.u64()?, d.u64()?, d.u64()? == 1);
                match get_state(d, model, s, false)? {
                    None => eq.restore(
                        d,
                        0..model.slots(),
                        std::slice::from_ref(&(0..model.slots())),
                    )?,
                    Some(m) => {
                        let keep = model.bonds.held_runs.clone();
                        read_pieces(&opts.out, hash, &m, &keep, |d, range| {
                            get_fields(d, model, s, false, range.clone())?;
                            match eq {
                                Equilibrium::Adr(a) => a.restore(d, range, &keep),
                                // Implicit load steps run on one process: no pieces.
                                Equilibrium::Implicit(_) => {
                                    Err(crate::io::checkpoint::CheckpointError(
                                        "implicit load steps have no checkpoint pieces".into(),
                                    ))
                                }
                            }
                        })?;
                        model.note_intact();
                    }
                }
                if let Equilibrium::Adr(adr) = eq {
                    adr.refresh_free(model);
                }
                Ok((done, iters, capped, conv))
            };
        let mut restored = (0, 0, 0, true);
        let decoded = std::fs::read(&ck_path)
            .map_err(|e| format!("cannot read {}: {e}", ck_path.display()))
            .and_then(|bytes| {
                let mut d = crate::io::checkpoint::Decoder::open(&bytes, hash).map_err(|e| e.0)?;
                restored = restore(&mut d, &mut model, &mut eq, &mut s).map_err(|e| e.0)?;
                get_rows(&mut d, &mut history).map_err(|e| e.0)?;
                get_tracker(&mut d, &mut watch).map_err(|e| e.0)
            })
            .map_err(RunError::Checkpoint);
        // A checkpoint that one rank cannot read stops every rank.
        super::ranks::agreed(decoded)?;
        (done, total_iterations, capped, all_converged) = restored;
        say(format!("resuming after step {done} of {steps}"));
    } else {
        if !opts.case_text.is_empty() && root {
            write(&opts.out.join("case.toml"), opts.case_text.as_bytes())?;
        }
        if let (true, Equilibrium::Adr(adr)) = (per_iteration, &mut eq) {
            adr.set_load(&loading, 0.0, &mut s);
            adr.begin(&mut model, &mut s);
        }
    }
    let start = done;
    let mut last_ck = Instant::now();
    let mut interrupted = false;
    let cap = sv.max_relaxations.unwrap_or(50);
    for k in done + 1..=steps {
        let factor = if per_iteration {
            k as f64
        } else {
            k as f64 / steps as f64
        };
        match &mut eq {
            Equilibrium::Adr(adr) if per_iteration => {
                adr.set_load(&loading, factor, &mut s);
                adr.iterate(&mut model, &mut s);
                total_iterations += 1;
                if let Some(every) = adaptive_every {
                    if model
                        .adapt(&mut s.u, &mut s.v, &mut s.f_int, k.is_multiple_of(every))
                        .is_some()
                    {
                        adr.after_switch(&model, &s);
                    }
                }
            }
            Equilibrium::Adr(adr) => {
                let mut rounds = 0;
                loop {
                    let rep = adr.relax(&mut model, &loading, factor, &mut s, 0, |_, _, _| {});
                    total_iterations += rep.iterations;
                    all_converged &= rep.converged;
                    rounds += 1;
                    // Switched nodes change the equilibrium: relax again at this load,
                    // as after a break. The stretch rule runs after every relaxation.
                    let switched = adaptive_every.is_some()
                        && model
                            .adapt(&mut s.u, &mut s.v, &mut s.f_int, true)
                            .is_some();
                    if switched {
                        adr.after_switch(&model, &s);
                    }
                    if rep.broken == 0 && !switched {
                        break;
                    }
                    if rounds >= cap {
                        capped += 1;
                        say(format!("load step {k}: bonds still breaking after {cap} re-equilibrations; going on (raise solver.max_relaxations)"));
                        break;
                    }
                }
            }
            Equilibrium::Implicit(imp) => {
                // Every new break load is a point of the load-displacement curve: the
                // peak lies among them, found exactly rather than between steps.
                let solves = total_iterations;
                let rep = imp
                    .advance(&mut model, factor, &mut s, |m, st, lam| {
                        record(m, st, k, lam, solves, &mut history, &mut watch)
                    })
                    .map_err(|e| RunError::Input(crate::InputError::new("solver", e.0, "")))?;
                total_iterations += rep.solves;
                if rep.capped {
                    capped += 1;
                    say(format!("load step {k}: bonds still past their critical stretch after {} re-solves at one load; going on (raise solver.max_relaxations)", sv.max_relaxations.unwrap_or(1000)));
                }
            }
        }
        if k.is_multiple_of(every) || k == steps {
            record(
                &model,
                &s,
                k,
                factor,
                total_iterations,
                &mut history,
                &mut watch,
            );
        }
        done = k;
        let due = match opts.checkpoint {
            Some(Checkpointing::Steps(n)) => n > 0 && k.is_multiple_of(n),
            Some(Checkpointing::Seconds(t)) => last_ck.elapsed().as_secs_f64() >= t,
            None => false,
        };
        // A signal on any rank stops all after this step; rank 0's clock decides.
        let asked = !crate::distributed::ops::agree(!crate::signal::requested());
        let stop = (asked || opts.stop_after.is_some_and(|n| k - start >= n)) && k < steps;
        let due = super::ranks::from_root(part, due);
        let progress_of = (done, (total_iterations, capped, all_converged));
        match (due || stop, part) {
            (false, _) => {}
            (true, None) => {
                let bytes = save(&model, &eq, &s, progress_of, (&history, &watch), None);
                write(&ck_path, &bytes)?;
                drop_pieces(&opts.out);
            }
            (true, Some(p)) => {
                // Each rank its own slots; rank 0 the rest and the manifest.
                let m = write_pieces(&opts.out, hash, p, done, |e, own| {
                    put_fields(e, &model, &s, false, own.clone());
                    eq.save(e, own);
                })?;
                let written = match root {
                    true => write(
                        &ck_path,
                        &save(&model, &eq, &s, progress_of, (&history, &watch), Some(&m)),
                    ),
                    false => Ok(()),
                };
                commit_pieces(&opts.out, p, &m, written)?;
            }
        }
        if due || stop {
            last_ck = Instant::now();
        }
        if stop {
            interrupted = true;
            break;
        }
        progress.update(k, || {
            // A part counts its own bonds only: on several ranks, the last row's count.
            let broken = match part {
                None => model.broken_bonds(bonds0),
                Some(_) => history.rows.last().map_or(0, |row| row[3] as u64),
            };
            format!(
                "{total_iterations} {}, broken bonds {broken}",
                if implicit { "solves" } else { "ADR iterations" },
            )
        });
    }
    progress.finish();
    Snapshots::new(&opts.out)?.write_ranked(&model, &mut s, part)?;
    let wall = t0.elapsed().as_secs_f64();
    // What the end of the run measures over the ranks, before rank 0 writes alone.
    let mut end = m.end((&model, &s, bonds0), (&watch, &history), &opts.out)?;
    if !root {
        let ending = match (interrupted, all_converged) {
            (true, _) => super::ranks::Ending::Interrupted(done),
            (false, false) => super::ranks::Ending::NotConverged,
            (false, true) => super::ranks::Ending::Done,
        };
        let whose = (case, &model, bonds0);
        return super::ranks::follower_end(whose, history, &opts.out, ending);
    }
    let nodes = end.write_tables(opts, (&model, &s), &history)?;
    let mut obs = BTreeMap::new();
    for (name, pts) in load_displacement_series(&observers, &history) {
        let peak = pts.iter().fold(0.0f64, |m, p| m.max(p.1.abs()));
        let at = pts.iter().find(|p| p.1.abs() == peak).map(|p| p.0.abs());
        obs.insert(
            name,
            ObserverSummary {
                peak_n: peak,
                peak_displacement_m: at,
            },
        );
    }
    let mut summary = Summary {
        steps,
        wall_s: wall,
        converged: Some(all_converged),
        completed: !interrupted,
        interrupted,
        observers: Some(obs),
        crack: end.crack(&watch, &model, &history),
        pictures: end.pictures((opts, case), (&model, &s.u), &observers, &history)?,
        details: SolverDetails {
            mode: Some(mode.to_string()),
            adr_iterations: (!implicit).then_some(total_iterations),
            solves: implicit.then_some(total_iterations),
            local_relaxations: match &eq {
                Equilibrium::Implicit(imp) => Some(imp.relaxations),
                _ => None,
            },
            steps_at_relaxation_cap: Some(capped),
            ..Default::default()
        },
        ..Summary::new(case, &model, bonds0)
    };
    end.count_into(&mut summary, &m);
    write_summary(opts, &summary, wall)?;
    if interrupted {
        return Err(RunError::Interrupted(opts.out.clone(), done));
    }
    if !all_converged {
        return Err(RunError::NotConverged(
            opts.out.clone(),
            format!(
                "at least one load step's relaxation hit its cap of {} iterations; raise solver.max_iterations",
                sv.max_iterations.unwrap_or(100_000)
            ),
        ));
    }
    Ok(RunResult {
        summary,
        history,
        nodes,
    })
}

/// How a quasi-static run reaches each load step's equilibrium.
enum Equilibrium<const D: usize> {
    /// Adaptive dynamic relaxation of the nonlinear bond forces.
    Adr(Box<crate::solver::adr::Adr<D>>),
    /// One linear solve per break event (solver::implicit).
    Implicit(Box<crate::solver::implicit::ImplicitSteps<D>>),
}

impl<const D: usize> Equilibrium<D> {
    /// The state of the slots `range` (implicit steps run on one process: all).
    fn save(&self, e: &mut crate::io::checkpoint::Encoder, range: std::ops::Range<usize>) {
        match self {
            Equilibrium::Adr(a) => a.save(e, range),
            Equilibrium::Implicit(i) => i.save(e),
        }
    }

    fn restore(
        &mut self,
        d: &mut crate::io::checkpoint::Decoder,
        range: std::ops::Range<usize>,
        keep: &[std::ops::Range<usize>],
    ) -> Result<(), crate::io::checkpoint::CheckpointError> {
        match self {
            Equilibrium::Adr(a) => a.restore(d, range, keep),
            Equilibrium::Implicit(i) => i.restore(d),
        }
    }
}
