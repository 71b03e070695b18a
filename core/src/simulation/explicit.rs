//! Explicit dynamics: velocity Verlet steps with observers, snapshots and checkpoints.

use super::checkpoint::{
    commit_pieces, drop_pieces, get_fields, get_rows, get_state, get_tracker, put_fields, put_rows,
    put_state, put_tracker, read_pieces, write_pieces, Manifest,
};
use super::crack_watch::CrackWatch;
use super::measure::Measure;
use super::outputs::{history_columns, reaction_peaks, write_summary, Snapshots};
use super::ranks;
use super::summary::{EnergyBalance, SolverDetails, Summary};
use super::RunResult;
use super::{setup_checked, Checked};
use super::{write, Checkpointing, RunError, RunOptions};
use crate::case::build::Setup;
use crate::case::CaseSpec;
use crate::coupling::Model;
use crate::io::Table;
use crate::observe::{EnergyLedger, WorkMeter};
use crate::solver::StepError;
use crate::solver::{Explicit, State};
use std::time::Instant;

/// Everything an explicit run carries from step to step besides the model's bonds.
pub(super) struct ExplicitRun<const D: usize> {
    s: State<D>,
    energy: EnergyLedger,
    history: Table,
    watch: CrackWatch,
    snaps: Snapshots,
}

/// The energy columns of an explicit run's history, after the first seven.
pub(super) const ENERGY_COLUMNS: [&str; 4] =
    ["damping_J", "fracture_J", "internal_work_J", "energy_error"];

/// Largest relative energy balance error a healthy run shows. Velocity Verlet at the
/// default 0.8 of the stable step keeps it below 1e-2 on every shipped example and
/// test case (docs/reliability.md lists the measured figures); a time step above the
/// limit or a blow-up breaks it by orders of magnitude within a few rows.
pub const ENERGY_TOLERANCE: f64 = 0.05;

/// The failure report of a broken energy balance: the step, the fastest node, the
/// ledger's figures and the likely cause.
#[allow(clippy::too_many_arguments)]
fn energy_failure<const D: usize>(
    model: &Model<D>,
    (s, slot): (&State<D>, usize),
    e: &EnergyLedger,
    ke: f64,
    external: f64,
    error: f64,
    dt: f64,
    limit: f64,
) -> StepError {
    let cause = if dt > limit {
        format!("the time step {dt:.3e} s is above the stable limit {limit:.3e} s")
    } else {
        "an unstable mode (a free node or a coupling mode: add light damping), or loads far beyond the material's strength".to_string()
    };
    StepError {
        step: s.step,
        slot,
        position: model.grid.position(slot).to_vec(),
        message: format!(
            "energy balance broken by {:.1} % (tolerance {:.0} %): initial kinetic {:.4e} J + external work {external:.4e} J against kinetic {ke:.4e} J + internal work {:.4e} J + damping {:.4e} J (the fastest node is here); likely cause: {cause}",
            100.0 * error,
            100.0 * ENERGY_TOLERANCE,
            e.initial_kinetic,
            e.internal.work,
            e.damping.work
        ),
    }
}

/// The checkpoint file; on several ranks `pieces` lists the ranks' fields.
pub(super) fn encode_checkpoint<const D: usize>(
    hash: u64,
    model: &Model<D>,
    r: &ExplicitRun<D>,
    pieces: Option<&Manifest>,
) -> Vec<u8> {
    use crate::io::checkpoint::Encoder;
    let mut e = Encoder::new(hash);
    e.u64(D as u64);
    e.u64(r.s.step);
    e.f64(r.s.time);
    put_state(&mut e, model, &r.s, true, pieces);
    for m in [&r.energy.external, &r.energy.internal, &r.energy.damping] {
        e.f64(m.work);
        e.f64(m.last_power);
    }
    e.f64(r.energy.scale);
    e.f64(r.energy.initial_kinetic);
    e.f64(r.energy.initial_prescribed_kinetic);
    put_rows(&mut e, &r.history);
    put_tracker(&mut e, &r.watch);
    e.u64(r.snaps.list.len() as u64);
    for (t, name) in &r.snaps.list {
        e.f64(*t);
        e.str(name);
    }
    e.finish()
}

/// Restores what [`encode_checkpoint`] wrote, the pieces (in `dir`) included.
pub(super) fn decode_checkpoint<const D: usize>(
    bytes: &[u8],
    (hash, dir): (u64, &std::path::Path),
    model: &mut Model<D>,
    r: &mut ExplicitRun<D>,
) -> Result<(), crate::io::checkpoint::CheckpointError> {
    use crate::io::checkpoint::{CheckpointError, Decoder};
    let mut d = Decoder::open(bytes, hash)?;
    if d.u64()? != D as u64 {
        return Err(CheckpointError(
            "the checkpoint is for another dimension".into(),
        ));
    }
    r.s.step = d.u64()?;
    r.s.time = d.f64()?;
    if let Some(m) = get_state(&mut d, model, &mut r.s, true)? {
        let keep = model.bonds.held_runs.clone();
        read_pieces(dir, hash, &m, &keep, |d, range| {
            get_fields(d, model, &mut r.s, true, range)
        })?;
        model.note_intact();
    }
    for m in [
        &mut r.energy.external,
        &mut r.energy.internal,
        &mut r.energy.damping,
    ] {
        m.work = d.f64()?;
        m.last_power = d.f64()?;
    }
    r.energy.scale = d.f64()?;
    r.energy.initial_kinetic = d.f64()?;
    r.energy.initial_prescribed_kinetic = d.f64()?;
    get_rows(&mut d, &mut r.history)?;
    get_tracker(&mut d, &mut r.watch)?;
    let n = d.u64()?;
    r.snaps.list = (0..n)
        .map(|_| Ok((d.f64()?, d.str()?)))
        .collect::<Result<_, CheckpointError>>()?;
    Ok(())
}

/// What a rank other than 0 reports when the run stops for a reason rank 0 found and
/// printed.
fn follower_stop<const D: usize>(s: &crate::solver::State<D>) -> StepError {
    StepError {
        step: s.step,
        slot: 0,
        position: Vec::new(),
        message: "stopped with rank 0, which names the cause".into(),
    }
}

pub(super) fn run_explicit<const D: usize>(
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
        dt,
        steps,
        ..
    } = setup_checked::<D>(case)?;
    std::fs::create_dir_all(&opts.out).map_err(|e| RunError::Io(opts.out.clone(), e))?;
    // On several ranks: each sweeps and moves its own slabs; rank 0 observes and writes.
    let part = ranks::part_for(case, &mut model)?;
    let part = part.as_ref();
    let root = part.is_none_or(|p| p.is_root());
    let quiet = opts.quiet || !root;
    let limit = model.stable_time_step().limit();
    let say = |msg: String| {
        if !quiet {
            eprintln!("{msg}");
        }
    };
    // On several ranks every rank holds only its part: what a row measures comes from
    // the ranks' own nodes (simulation::measure).
    let m = Measure::new(&model, part, &observers);
    // Bonds present after the pre-cracks are the reference for "broken during the run".
    let initial_bonds = m.intact(&model);
    let (pd, fem) = model.counts();
    say(format!(
        "pdfem: {} — {D}D {}, {} PD points, {} FEM nodes, {} bonds, {} elements; dt = {dt:.3e} s (stable limit {limit:.3e} s), {steps} steps",
        case.name,
        model.setting.name(),
        pd,
        fem,
        initial_bonds,
        m.element_count
    ));
    let mut s = State::<D>::at_rest(model.slots());
    // A rank moves its own nodes only: the rest of its planes stay unwritten.
    let whole = 0..model.slots();
    let own = part.map_or(std::slice::from_ref(&whole), |p| p.owned_runs());
    for (i, v) in initial_velocity
        .iter()
        .filter(|(i, _)| ranks::in_runs(own, *i))
    {
        for d in 0..D {
            s.v[d][*i] = v[d];
        }
    }
    // A rank keeps the prescribed and loaded entries of its own nodes only: what it
    // sums of them is joined exactly across the ranks (ranks::powers, Measure), and
    // the halo's displacements come from their owners.
    let loading = match part {
        None => loading,
        Some(_) => loading.kept(|i| ranks::in_runs(own, i)),
    };
    let mut solver = Explicit::new(&model, dt, loading);
    solver.damping = case.solver.damping.unwrap_or(0.0);
    solver.part = part.cloned();
    if let Some(p) = part {
        say(ranks::split_line(p, model.slots(), D));
    }
    // The bonds at the start, of the own slots (whose rows a rank measures).
    let mut initial_state = model.bonds.state.copy_of(own);
    solver.initialise(&mut model, &mut s);
    let every = case
        .output
        .history_every
        .unwrap_or((steps / 200).max(1))
        .max(1);
    // On several ranks the tracker is rank 0's, fed by every rank's cracked points.
    let watch = match part {
        None => CrackWatch::new(case, &model),
        Some(p) => CrackWatch::spread(case, &model, p),
    };
    let mut columns = history_columns(&observers, D);
    let energy_at = columns.len().min(7);
    for (k, c) in ENERGY_COLUMNS.iter().enumerate() {
        columns.insert(energy_at + k, c.to_string());
    }
    columns.extend(watch.columns());
    let adaptive = model.adaptive.as_ref().map(|a| a.every);
    if adaptive.is_some() {
        columns.push("pd_share".into());
    }
    let ([p_ext, p_int, p_damp], _) = ranks::powers(&solver, &model, &s, part, [false; 2]);
    let mut r = ExplicitRun {
        energy: EnergyLedger {
            external: WorkMeter::start(p_ext),
            internal: WorkMeter::start(p_int),
            damping: WorkMeter::start(p_damp),
            initial_kinetic: m.kinetic(&model, &s),
            initial_prescribed_kinetic: m.prescribed_kinetic(&solver, &model, &s),
            scale: 0.0,
        },
        s,
        history: Table::new(columns),
        watch,
        snaps: Snapshots::new(&opts.out)?,
    };
    // One history row; the energy balance is checked on every row, and a broken
    // balance ends the run like a non-finite displacement does. On several ranks the
    // row is rank 0's, from every rank's measures; all stop together when it breaks.
    let observe_row = |model: &mut Model<D>,
                       r: &mut ExplicitRun<D>,
                       reference: &crate::pd::BondState|
     -> Option<StepError> {
        let model = &*model;
        let s = &r.s;
        let damage = model.damage();
        let dmg = m.max_damage(model, &damage);
        let ke = m.kinetic(model, s);
        let ke_prescribed = m.prescribed_kinetic(&solver, model, s);
        let owned = m.owned_energy(model, &s.u);
        let broken = m.broken(model, initial_bonds);
        let fracture = m.broken_energy(model, reference);
        let observed = m.observer_values(&observers, model, s);
        let tips = match r.watch.is_spread() {
            false => r.watch.update(&damage, s.step, s.time, broken),
            true => r
                .watch
                .update_spread(model, &damage, (s.step, s.time, broken)),
        };
        let (mut failed, mut error) = (false, 0.0);
        if root {
            error = r.energy.relative_error(ke, ke_prescribed);
            let mut row = vec![
                s.step as f64,
                s.time,
                ke,
                owned,
                r.energy.external_work(ke_prescribed),
                broken as f64,
                dmg,
                r.energy.damping.work,
                fracture,
                r.energy.internal.work,
                error,
            ];
            row.extend(observed);
            row.extend(tips);
            if adaptive.is_some() {
                row.push(model.pd_share());
            }
            r.history.rows.push(row);
            failed = !(error <= ENERGY_TOLERANCE);
        }
        if !ranks::from_root(part, failed) {
            return None;
        }
        let slot = m.fastest(model, s);
        if !root {
            return Some(follower_stop(s));
        }
        Some(energy_failure(
            model,
            (s, slot),
            &r.energy,
            ke,
            r.energy.external_work(ke_prescribed),
            error,
            dt,
            limit,
        ))
    };
    let hash = crate::io::checkpoint::hash(opts.case_text.as_bytes());
    let ck_path = opts.out.join("checkpoint.bin");
    let vtu_every = case.output.vtu_every;
    if opts.resume {
        let decoded = std::fs::read(&ck_path)
            .map_err(|e| RunError::Checkpoint(format!("cannot read {}: {e}", ck_path.display())))
            .and_then(|bytes| {
                decode_checkpoint(&bytes, (hash, &opts.out), &mut model, &mut r)
                    .map_err(|e| RunError::Checkpoint(e.0))
            });
        ranks::agreed(decoded)?;
        model.reference_bonds(&mut initial_state);
        say(format!("resuming at step {} of {steps}", r.s.step));
    } else {
        if !opts.case_text.is_empty() && root {
            write(&opts.out.join("case.toml"), opts.case_text.as_bytes())?;
        }
        let _ = observe_row(&mut model, &mut r, &initial_state);
        if vtu_every > 0 {
            r.snaps.write_ranked(&model, &mut r.s, part)?;
        }
    }
    let mut progress = crate::progress::Progress::new(steps, quiet);
    let mut failure = None;
    let mut interrupted = false;
    let mut last_ck = Instant::now();
    let start_step = r.s.step;
    while r.s.step < steps {
        let (_, finite) = solver.step_flagged(&mut model, &mut r.s);
        let asked = crate::signal::requested();
        let ([p_ext, p_int, p_damp], any) =
            ranks::powers(&solver, &model, &r.s, part, [asked, !finite]);
        if any[1] {
            // A non-finite velocity on some rank: the first such node over the ranks.
            let found = m.first_non_finite(&model, &r.s);
            failure = Some(match (root, found) {
                (true, Some(i)) => solver.non_finite_at(&model, r.s.step, i),
                _ => follower_stop(&r.s),
            });
            break;
        }
        r.energy.external.advance(p_ext, dt);
        r.energy.internal.advance(p_int, dt);
        r.energy.damping.advance(p_damp, dt);
        if let Some(every) = adaptive {
            // After this step's work: the new layout's forces at the same
            // displacements start the next step's trapezoid (the switch does no work).
            let s = &mut r.s;
            if model
                .adapt(
                    &mut s.u,
                    &mut s.v,
                    &mut s.f_int,
                    s.step.is_multiple_of(every),
                )
                .is_some()
            {
                model.reference_bonds(&mut initial_state);
                let ([p_ext, p_int, _], _) = ranks::powers(&solver, &model, s, part, [false; 2]);
                r.energy.internal.last_power = p_int;
                r.energy.external.last_power = p_ext;
            }
        }
        if r.s.step.is_multiple_of(every) || r.s.step == steps {
            if let Some(e) = observe_row(&mut model, &mut r, &initial_state) {
                failure = Some(e);
                break;
            }
        }
        if vtu_every > 0 && r.s.step.is_multiple_of(vtu_every) {
            r.snaps.write_ranked(&model, &mut r.s, part)?;
        }
        let due = match opts.checkpoint {
            Some(Checkpointing::Steps(n)) => n > 0 && r.s.step.is_multiple_of(n),
            Some(Checkpointing::Seconds(t)) => last_ck.elapsed().as_secs_f64() >= t,
            None => false,
        };
        // A signal on any rank stops every rank at this step; the time-based schedule
        // is rank 0's, so that all ranks take part in the same gathers.
        let stop = any[0] || opts.stop_after.is_some_and(|n| r.s.step - start_step >= n);
        let due = ranks::from_root(part, due);
        if due || (stop && r.s.step < steps) {
            match part {
                None => {
                    write(&ck_path, &encode_checkpoint(hash, &model, &r, None))?;
                    drop_pieces(&opts.out);
                }
                Some(p) => {
                    // Each rank its own slots; rank 0 the rest and the manifest.
                    let m = write_pieces(&opts.out, hash, p, r.s.step, |e, own| {
                        put_fields(e, &model, &r.s, true, own)
                    })?;
                    let written = match root {
                        true => write(&ck_path, &encode_checkpoint(hash, &model, &r, Some(&m))),
                        false => Ok(()),
                    };
                    commit_pieces(&opts.out, p, &m, written)?;
                }
            }
            last_ck = Instant::now();
        }
        if stop && r.s.step < steps {
            interrupted = true;
            break;
        }
        progress.update(r.s.step, || {
            // A part counts its own bonds only: on several ranks, the last row's count.
            let broken = match part {
                None => model.broken_bonds(initial_bonds),
                Some(_) => r.history.rows.last().map_or(0, |row| row[5] as u64),
            };
            format!("t = {:.4e} s, broken bonds {broken}", r.s.time)
        });
    }
    progress.finish();
    if !interrupted {
        r.snaps.write_ranked(&model, &mut r.s, part)?;
    }
    let wall = t0.elapsed().as_secs_f64();
    let ExplicitRun {
        mut s,
        history,
        watch,
        ..
    } = r;
    // What the end of the run measures over the ranks, before rank 0 writes alone.
    let mut end = m.end((&model, &s, initial_bonds), (&watch, &history), &opts.out)?;
    if !root {
        let ending = match (interrupted, failure) {
            (true, _) => ranks::Ending::Interrupted(s.step),
            (false, Some(e)) => ranks::Ending::Unstable(e),
            (false, None) => ranks::Ending::Done,
        };
        let whose = (case, &model, initial_bonds);
        return ranks::follower_end(whose, history, &opts.out, ending);
    }
    let nodes = end.write_tables(opts, (&model, &s), &history)?;
    if part.is_some() {
        // A split run's pictures draw the values gathered for them (Measure::end), not
        // the state: rank 0 lets its part of the state go first, so that the pictures'
        // canvases do not add to its peak (1.5 MiB above the other ranks' at 393,216
        // nodes on 4 ranks). Only the clock is kept.
        let (step, time) = (s.step, s.time);
        s = State::at_rest(0);
        (s.step, s.time) = (step, time);
    }
    let worst = history
        .column("energy_error")
        .unwrap_or_default()
        .into_iter()
        .fold(0.0f64, f64::max);
    let mut summary = Summary {
        steps: s.step,
        time_step_s: Some(dt),
        wall_s: wall,
        completed: failure.is_none() && !interrupted,
        interrupted,
        observers: Some(reaction_peaks(&observers, &history, D)),
        energy_balance: Some(EnergyBalance {
            max_relative_error: worst,
            tolerance: ENERGY_TOLERANCE,
        }),
        crack: end.crack(&watch, &model, &history),
        pictures: end.pictures((opts, case), (&model, &s.u), &observers, &history)?,
        details: SolverDetails {
            end_time_s: Some(s.time),
            total_load_n: Some(total_load.to_vec()),
            ..Default::default()
        },
        ..Summary::new(case, &model, initial_bonds)
    };
    end.count_into(&mut summary, &m);
    write_summary(opts, &summary, wall)?;
    if interrupted {
        return Err(RunError::Interrupted(opts.out.clone(), s.step));
    }
    match failure {
        Some(e) => Err(RunError::Unstable(e)),
        None => Ok(RunResult {
            summary,
            history,
            nodes,
        }),
    }
}
