//! Explicit dynamics on a mesh model (`geometry.mesh`, `solver.type = "explicit"`):
//! velocity Verlet with lumped masses, the FEM elements' linear forces and the PD
//! points' bond forces with the bonds' nonlinear stretch, bonds breaking where they
//! pass their critical stretch, prescribed displacements and velocities with their
//! ramps, loads with theirs. The time step is the lattice's rule on the mesh (Silling
//! and Askari for PD points, Gershgorin for FEM nodes, each node its own). It writes
//! what a lattice run does: history.csv every `output.history_every` steps, then
//! final.csv, the VTU of the mesh's cells, the pictures and summary.json.

use super::mesh_run::{
    banner, model_summary, observer_columns, observer_values, reaction_summaries, run_result,
    tip_values, write_state, write_summary, Observed,
};
use super::summary::{SolverDetails, Summary};
use super::{write, RunError, RunOptions, RunResult};
use crate::case::mesh::MeshSetup;
use crate::case::CaseSpec;
use crate::io::Table;
use crate::solver::StepError;
use rayon::prelude::*;
use std::time::Instant;

/// Runs the explicit mesh case `su` with mass-proportional damping `damping` (1/s).
pub(super) fn run<const D: usize>(
    case: &CaseSpec,
    opts: &RunOptions,
    mut su: MeshSetup<D>,
    damping: f64,
    t0: Instant,
) -> Result<RunResult, RunError> {
    let report = su.model.stable_time_step();
    let (dt, steps) = super::plan::time_steps_for(case, report)?;
    let s0 = su.critical_stretch;
    let every = case
        .output
        .history_every
        .unwrap_or((steps / 200).max(1))
        .max(1);
    if !opts.quiet {
        eprintln!(
            "{}, explicit, {steps} steps of {dt:.3e} s (stable limit: PD {:.3e} s, FEM {:.3e} s)",
            banner(case, &su),
            report.pd,
            report.fem,
        );
    }
    if !opts.case_text.is_empty() {
        write(&opts.out.join("case.toml"), opts.case_text.as_bytes())?;
    }
    let n = su.model.nodes();
    let mass = su.model.masses();
    let held = held_components(&su.constraints, n * D, D);
    let intact = |su: &MeshSetup<D>| su.model.bonds.as_ref().map_or(0, |b| b.count_intact());
    let initial = intact(&su);
    let mut u: [Vec<f64>; D] = std::array::from_fn(|_| vec![0.0; n]);
    let mut v: [Vec<f64>; D] = std::array::from_fn(|_| vec![0.0; n]);
    let mut a: [Vec<f64>; D] = std::array::from_fn(|_| vec![0.0; n]);
    let mut columns: Vec<String> = [
        "step",
        "time_s",
        "kinetic_energy_J",
        "broken_bonds",
        "max_damage",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    columns.extend(observer_columns::<D>(&su));
    let mut watch = super::mesh_run::crack_watch(case, &su.model);
    columns.extend(watch.columns());
    let mut history = Table::new(columns);
    let row = |su: &MeshSetup<D>, u: &[Vec<f64>; D], v: &[Vec<f64>; D], step: u64| {
        let ke: f64 = (0..n)
            .map(|i| 0.5 * mass[i] * (0..D).map(|d| v[d][i] * v[d][i]).sum::<f64>())
            .sum();
        let (broken, damage) = su.model.bonds.as_ref().map_or((0, 0.0), |b| {
            (
                initial - b.count_intact(),
                b.damage().into_iter().fold(0.0, f64::max),
            )
        });
        let mut r = vec![step as f64, step as f64 * dt, ke, broken as f64, damage];
        let observed = Observed {
            reactions: &su.reactions,
            probes: &su.probes,
        };
        r.extend(observer_values(&su.model, u, observed));
        r
    };
    let mut first = row(&su, &u, &v, 0);
    first.extend(tip_values(&mut watch, &su.model, (0, 0.0), initial));
    history.rows.push(first);
    let mut progress = crate::progress::Progress::new(steps, opts.quiet);
    let mut failure = None;
    let mut scratch = crate::fem::unstructured::ElementScratch::default();
    let mut done = 0;
    for step in 1..=steps {
        if crate::signal::requested() {
            return Err(RunError::Stopped(format!(
                "at step {step} of {steps} (a mesh run keeps no checkpoint)"
            )));
        }
        let t = step as f64 * dt;
        let mut state = Verlet {
            u: &mut u,
            v: &mut v,
            a: &mut a,
        };
        state.drift(&held, &su.constraints, (dt, t));
        let (f, _) = su
            .model
            .explicit_forces(&u, s0.unwrap_or(f64::INFINITY), &mut scratch);
        let mut state = Verlet {
            u: &mut u,
            v: &mut v,
            a: &mut a,
        };
        state.kick(&f, (&held, &mass), &su.load_parts, (dt, t, damping));
        if let Some(i) = first_non_finite(&u, &v) {
            failure = Some(StepError {
                step,
                slot: i,
                position: su.model.positions[i].to_vec(),
                message: format!(
                    "non-finite displacement or velocity at mesh node {}: the time step {dt:.3e} s is too large for this mesh (stable limit {:.3e} s), or a load grows without bound",
                    su.model.mesh.node_tags[i],
                    report.limit()
                ),
            });
            break;
        }
        done = step;
        if step % every == 0 || step == steps {
            let mut r = row(&su, &u, &v, step);
            r.extend(tip_values(&mut watch, &su.model, (step, t), initial));
            history.rows.push(r);
        }
        let broken = initial - intact(&su);
        progress.update(step, || format!("t = {t:.3e} s, {broken} bonds broken"));
    }
    progress.finish();
    write(&opts.out.join("history.csv"), history.to_csv().as_bytes())?;
    if let Some(failure) = failure {
        // What was written stays: the history to the last good row.
        return Err(RunError::Unstable(failure));
    }
    let model = &su.model;
    let (nodes, mut pictures) = write_state(case, opts, model, &u, model.bonds.is_some())?;
    let (observers, series) = reaction_summaries(&history, &su.reactions, D);
    if !series.is_empty() {
        crate::io::pictures::load_displacement(&opts.out, &case.name, series)
            .map_err(|e| RunError::Io(opts.out.clone(), e))?;
        pictures.push("load_displacement.png".into());
    }
    let broken = initial - intact(&su);
    let crack = su
        .model
        .bonds
        .as_ref()
        .and_then(|b| watch.summary_points(&history, &b.damage()));
    let summary = explicit_summary(
        case,
        &su,
        (dt, done),
        (broken, pictures, observers, crack),
        t0,
    );
    write_summary(opts, &summary)?;
    if !opts.quiet {
        eprintln!(
            "pdfem: {done} steps ({:.3e} s simulated), {broken} bonds broken; outputs in {}",
            done as f64 * dt,
            opts.out.display()
        );
    }
    Ok(run_result(opts, summary, history, nodes))
}

/// summary.json of an explicit mesh run that made `done` steps of `dt` (s).
fn explicit_summary<const D: usize>(
    case: &CaseSpec,
    su: &MeshSetup<D>,
    (dt, done): (f64, u64),
    (broken, pictures, observers, crack): (
        u64,
        Vec<String>,
        std::collections::BTreeMap<String, super::summary::ObserverSummary>,
        Option<super::summary::CrackSummary>,
    ),
    t0: Instant,
) -> Summary {
    let model = &su.model;
    Summary {
        model: model_summary(case, su),
        solver: "explicit".into(),
        steps: done,
        time_step_s: Some(dt),
        wall_s: t0.elapsed().as_secs_f64(),
        broken_bonds: broken,
        bonds_opened: None,
        max_damage: model
            .bonds
            .as_ref()
            .map_or(0.0, |b| b.damage().into_iter().fold(0.0, f64::max)),
        completed: true,
        interrupted: false,
        converged: None,
        observers: (!observers.is_empty()).then_some(observers),
        energy_balance: None,
        crack,
        reference: None,
        adaptive: None,
        graded: None,
        pictures,
        details: SolverDetails {
            end_time_s: Some(done as f64 * dt),
            ..Default::default()
        },
    }
}

/// The state velocity Verlet advances: displacements (m), velocities (m/s) and
/// accelerations (m/s²), per axis, per node.
struct Verlet<'a, const D: usize> {
    u: &'a mut [Vec<f64>; D],
    v: &'a mut [Vec<f64>; D],
    a: &'a mut [Vec<f64>; D],
}

impl<const D: usize> Verlet<'_, D> {
    /// The drift to time `t`: the free components by the half-step velocity, the held
    /// ones (`held[i·D + d]`: the constraint's index) to their prescribed motion.
    fn drift(
        &mut self,
        held: &[Option<usize>],
        constraints: &[crate::bc::Constraint],
        (dt, t): (f64, f64),
    ) {
        for d in 0..D {
            let (ud, vd, ad) = (&mut self.u[d], &mut self.v[d], &self.a[d]);
            for (i, (ui, vi)) in ud.iter_mut().zip(vd.iter_mut()).enumerate() {
                match held[i * D + d] {
                    None => {
                        *vi += 0.5 * dt * ad[i];
                        *ui += dt * *vi;
                    }
                    Some(k) => {
                        let (x, xv, _) = constraints[k].at(t);
                        *ui = x;
                        *vi = xv;
                    }
                }
            }
        }
    }

    /// The kick at time `t`: a = (f_int + f_ext) / m, with the mass-proportional
    /// `damping` (1/s) taken half-implicitly, so that a damped run stays stable at the
    /// same step. Held components and massless nodes keep their prescribed motion.
    fn kick(
        &mut self,
        f: &[[f64; D]],
        (held, mass): (&[Option<usize>], &[f64]),
        loads: &crate::case::mesh::LoadParts<D>,
        (dt, t, damping): (f64, f64, f64),
    ) {
        let ramps: Vec<f64> = loads.iter().map(|(_, r)| r.value(t)).collect();
        let c = 0.5 * dt * damping;
        for d in 0..D {
            let (vd, ad) = (&mut self.v[d], &mut self.a[d]);
            vd.par_iter_mut()
                .zip(ad.par_iter_mut())
                .enumerate()
                .for_each(|(i, (vi, ai))| {
                    if held[i * D + d].is_some() || mass[i] == 0.0 {
                        return;
                    }
                    let ext: f64 = loads
                        .iter()
                        .zip(&ramps)
                        .map(|((l, _), r)| r * l[i][d])
                        .sum();
                    let force = (f[i][d] + ext) / mass[i];
                    *vi = (*vi + 0.5 * dt * force) / (1.0 + c);
                    *ai = force - damping * *vi;
                });
        }
    }
}

/// Per component (i·D + d of `len`): the constraint that prescribes it (the last one
/// given), if any.
fn held_components(
    constraints: &[crate::bc::Constraint],
    len: usize,
    dim: usize,
) -> Vec<Option<usize>> {
    let mut held = vec![None; len];
    for (c, con) in constraints.iter().enumerate() {
        for &i in &con.slots {
            held[i * dim + con.axis] = Some(c);
        }
    }
    held
}

/// The first node with a non-finite displacement or velocity.
fn first_non_finite<const D: usize>(u: &[Vec<f64>; D], v: &[Vec<f64>; D]) -> Option<usize> {
    (0..u[0].len()).find(|&i| (0..D).any(|d| !(u[d][i].is_finite() && v[d][i].is_finite())))
}
