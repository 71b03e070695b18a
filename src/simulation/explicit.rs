//! Explicit dynamics: velocity Verlet steps with observers, snapshots and checkpoints.

use super::checkpoint::{get_rows, get_state, get_tracker, put_rows, put_state, put_tracker};
use super::crack_watch::CrackWatch;
use super::outputs::{final_table, history_columns, observer_values, pictures, Snapshots, AXES};
use super::{model_summary, plan, write, Checkpointing, RunError, RunOptions};
use crate::case::build::{setup, Observer, Setup};
use crate::case::Case;
use crate::coupling::Model;
use crate::io::json::{num, Json, JsonExt};
use crate::io::Table;
use crate::observe::{elastic_energy, external_power, kinetic_energy, WorkMeter};
use crate::solver::{Explicit, State};
use std::time::Instant;

/// Everything an explicit run carries from step to step besides the model's bonds.
pub(super) struct ExplicitRun<const D: usize> {
    s: State<D>,
    work: WorkMeter,
    history: Table,
    watch: CrackWatch,
    snaps: Snapshots,
}

pub(super) fn encode_checkpoint<const D: usize>(
    hash: u64,
    model: &Model<D>,
    r: &ExplicitRun<D>,
) -> Vec<u8> {
    use crate::io::checkpoint::Encoder;
    let mut e = Encoder::new(hash);
    e.u64(D as u64);
    e.u64(r.s.step);
    e.f64(r.s.time);
    put_state(&mut e, model, &r.s, true);
    e.f64(r.work.work);
    e.f64(r.work.last_power);
    put_rows(&mut e, &r.history);
    put_tracker(&mut e, &r.watch);
    e.u64(r.snaps.list.len() as u64);
    for (t, name) in &r.snaps.list {
        e.f64(*t);
        e.str(name);
    }
    e.finish()
}

pub(super) fn decode_checkpoint<const D: usize>(
    bytes: &[u8],
    hash: u64,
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
    get_state(&mut d, model, &mut r.s, true)?;
    r.work.work = d.f64()?;
    r.work.last_power = d.f64()?;
    get_rows(&mut d, &mut r.history)?;
    get_tracker(&mut d, &mut r.watch)?;
    let n = d.u64()?;
    r.snaps.list = (0..n)
        .map(|_| Ok((d.f64()?, d.str()?)))
        .collect::<Result<_, CheckpointError>>()?;
    Ok(())
}

pub(super) fn run_explicit<const D: usize>(
    case: &Case,
    opts: &RunOptions,
) -> Result<Json, RunError> {
    let t0 = Instant::now();
    let su: Setup<D> = setup(case)?;
    let Setup {
        mut model,
        loading,
        initial_velocity,
        observers,
        total_load,
        ..
    } = su;
    let (dt, steps) = plan(case, &model)?;
    std::fs::create_dir_all(&opts.out).map_err(|e| RunError::Io(opts.out.clone(), e))?;
    let limit = model.stable_time_step().limit();
    let say = |msg: String| {
        if !opts.quiet {
            eprintln!("{msg}");
        }
    };
    if dt > limit {
        say(format!("warning: time step {dt:.3e} s exceeds the stable limit {limit:.3e} s; the run may go unstable"));
    }
    let (pd, fem) = model.counts();
    say(format!(
        "pdfem: {} — {D}D {}, {} PD points, {} FEM nodes, {} bonds, {} elements; dt = {dt:.3e} s (stable limit {limit:.3e} s), {steps} steps",
        case.name,
        model.setting.name(),
        pd,
        fem,
        model.bonds.state.count_intact(),
        model.fem.count
    ));
    let mut s = State::<D>::at_rest(model.slots());
    for (i, v) in &initial_velocity {
        for d in 0..D {
            s.v[d][*i] = v[d];
        }
    }
    let mut solver = Explicit::new(&model, dt, loading);
    solver.damping = case.solver.damping;
    // Bonds present after the pre-cracks are the reference for "broken during the run".
    let initial_bonds = model.bonds.state.count_intact();
    solver.initialise(&mut model, &mut s);
    let every = case
        .output
        .history_every
        .unwrap_or((steps / 200).max(1))
        .max(1);
    let watch = CrackWatch::new(case, &model);
    let mut columns = history_columns(&observers, D);
    columns.extend(watch.columns());
    let mut r = ExplicitRun {
        work: WorkMeter::start(external_power(&solver, &model, &s)),
        s,
        history: Table::new(columns),
        watch,
        snaps: Snapshots::new(&opts.out)?,
    };
    let record = |model: &Model<D>, r: &mut ExplicitRun<D>| {
        let s = &r.s;
        let dmg = model.damage().into_iter().fold(0.0, f64::max);
        let mut row = vec![
            s.step as f64,
            s.time,
            kinetic_energy(model, s),
            elastic_energy(model, s),
            r.work.work,
            model.broken_bonds(initial_bonds) as f64,
            dmg,
        ];
        row.extend(observer_values(&observers, s));
        row.extend(
            r.watch
                .update(model, s.step, s.time, model.broken_bonds(initial_bonds)),
        );
        r.history.rows.push(row);
    };
    let hash = crate::io::checkpoint::hash(opts.case_text.as_bytes());
    let ck_path = opts.out.join("checkpoint.bin");
    let vtu_every = case.output.vtu_every;
    if opts.resume {
        let bytes = std::fs::read(&ck_path)
            .map_err(|e| RunError::Checkpoint(format!("cannot read {}: {e}", ck_path.display())))?;
        decode_checkpoint(&bytes, hash, &mut model, &mut r)
            .map_err(|e| RunError::Checkpoint(e.0))?;
        say(format!("resuming at step {} of {steps}", r.s.step));
    } else {
        if !opts.case_text.is_empty() {
            write(&opts.out.join("case.toml"), opts.case_text.as_bytes())?;
        }
        record(&model, &mut r);
        if vtu_every > 0 {
            r.snaps.write(&model, &r.s)?;
        }
    }
    let mut progress = crate::progress::Progress::new(steps, opts.quiet);
    let mut failure = None;
    let mut interrupted = false;
    let mut last_ck = Instant::now();
    let start_step = r.s.step;
    while r.s.step < steps {
        if let Err(e) = solver.step(&mut model, &mut r.s) {
            failure = Some(e);
            break;
        }
        r.work.advance(external_power(&solver, &model, &r.s), dt);
        if r.s.step.is_multiple_of(every) || r.s.step == steps {
            record(&model, &mut r);
        }
        if vtu_every > 0 && r.s.step.is_multiple_of(vtu_every) {
            r.snaps.write(&model, &r.s)?;
        }
        let due = match opts.checkpoint {
            Some(Checkpointing::Steps(n)) => n > 0 && r.s.step.is_multiple_of(n),
            Some(Checkpointing::Seconds(t)) => last_ck.elapsed().as_secs_f64() >= t,
            None => false,
        };
        let stop = crate::signal::requested()
            || opts.stop_after.is_some_and(|n| r.s.step - start_step >= n);
        if due || (stop && r.s.step < steps) {
            write(&ck_path, &encode_checkpoint(hash, &model, &r))?;
            last_ck = Instant::now();
        }
        if stop && r.s.step < steps {
            interrupted = true;
            break;
        }
        progress.update(r.s.step, || {
            format!(
                "t = {:.4e} s, broken bonds {}",
                r.s.time,
                model.broken_bonds(initial_bonds)
            )
        });
    }
    progress.finish();
    let wall = t0.elapsed().as_secs_f64();
    let ExplicitRun {
        s,
        history,
        watch,
        mut snaps,
        ..
    } = r;
    write(&opts.out.join("history.csv"), history.to_csv().as_bytes())?;
    write(
        &opts.out.join("final.csv"),
        final_table(&model, &s).as_bytes(),
    )?;
    if !interrupted {
        snaps.write(&model, &s)?;
    }
    let mut summary = model_summary(case, &model, initial_bonds)
        .with("steps", s.step)
        .with("time_step_s", dt)
        .with("end_time_s", s.time)
        .with("wall_s", wall)
        .with("broken_bonds", model.broken_bonds(initial_bonds))
        .with("max_damage", model.damage().into_iter().fold(0.0, f64::max))
        .with(
            "total_load_N",
            Json::Array(total_load.iter().map(|&f| num(f)).collect()),
        );
    let mut obs = Json::obj();
    for o in &observers {
        if let Observer::Reaction { name, .. } = o {
            let mut peak = 0.0f64;
            let cols: Vec<usize> = (0..D)
                .map(|d| {
                    history
                        .columns
                        .iter()
                        .position(|c| *c == format!("{name}_f{}_N", AXES[d]))
                        .unwrap()
                })
                .collect();
            for r in &history.rows {
                let mag = cols.iter().map(|&k| r[k] * r[k]).sum::<f64>().sqrt();
                peak = peak.max(mag);
            }
            obs.set(name, Json::obj().with("peak_N", peak));
        }
    }
    summary.set("observers", obs);
    if let Some(c) = watch.summary(&model) {
        summary.set("crack", c);
    }
    summary.set("completed", failure.is_none() && !interrupted);
    summary.set("interrupted", interrupted);
    summary.set(
        "pictures",
        pictures(opts, case, &model, &s.u, &observers, &history)?,
    );
    write(
        &opts.out.join("summary.json"),
        summary.to_string_pretty().as_bytes(),
    )?;
    say(format!(
        "done in {wall:.2} s; outputs in {}",
        opts.out.display()
    ));
    if interrupted {
        return Err(RunError::Interrupted(opts.out.clone(), s.step));
    }
    match failure {
        Some(e) => Err(RunError::Unstable(e)),
        None => Ok(summary),
    }
}
