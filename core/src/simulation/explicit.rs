//! Explicit dynamics: velocity Verlet steps with observers, snapshots and checkpoints.

use super::checkpoint::{
    get_fields, get_rows, get_state, get_tracker, put_rows, put_tracker, read_pieces, Kinematics,
    Manifest,
};
use super::measure::End;
use super::outputs::{history_columns, reaction_peaks};
use super::ranks;
use super::run_loop::{Inputs, Run, Step, Stepper};
use super::summary::{EnergyBalance, SolverDetails, Summary};
use super::RunError;
use crate::case::solver::SolverSettings;
use crate::coupling::Model;
use crate::io::checkpoint::{CheckpointError, Decoder, Encoder};
use crate::observe::{EnergyLedger, WorkMeter};
use crate::pd::BondState;
use crate::solver::StepError;
use crate::solver::{Explicit, State};
use std::ops::Range;

/// An explicit run: what it carries from step to step besides the model's bonds.
pub(super) struct ExplicitSteps<const D: usize> {
    s: State<D>,
    energy: EnergyLedger,
    solver: Explicit<D>,
    /// The bonds at the start, of the own slots (whose rows a rank measures): the
    /// reference of the fracture energy.
    initial_state: BondState,
    dt: f64,
    steps: u64,
    /// The stable limit of the time step (s), for the failure report.
    limit: f64,
    /// Every how many steps the FEM→PD switching runs; `None`: not adaptive.
    adaptive: Option<u64>,
    total_load: Vec<f64>,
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
        position: model.position(slot).to_vec(),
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

impl<const D: usize> Stepper<D> for ExplicitSteps<D> {
    fn new(run: &mut Run<'_, D>, inputs: Inputs<D>) -> Result<Self, RunError> {
        let (dt, steps) = (inputs.dt, inputs.steps);
        let (case, part) = (run.case, run.part);
        let model = &mut run.model;
        let limit = model.stable_time_step().limit();
        let (pd, fem) = model.counts();
        run.say(format!(
            "pdfem: {} — {D}D {}, {} PD points, {} FEM nodes, {} bonds, {} elements; dt = {dt:.3e} s (stable limit {limit:.3e} s), {steps} steps",
            case.name,
            run.model.setting.name(),
            pd,
            fem,
            run.initial_bonds,
            run.m.element_count
        ));
        let model = &mut run.model;
        let mut s = State::<D>::at_rest(model.slots());
        // A rank moves its own nodes only: the rest of its planes stay unwritten.
        let whole = 0..model.slots();
        let own = part.map_or(std::slice::from_ref(&whole), |p| p.owned_runs());
        for (i, v) in inputs
            .initial_velocity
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
            None => inputs.loading,
            Some(_) => inputs.loading.kept(|i| ranks::in_runs(own, i)),
        };
        let mut solver = Explicit::new(model, dt, loading);
        if let SolverSettings::Explicit(e) = inputs.settings {
            solver.damping = e.damping;
        }
        solver.part = part.cloned();
        let initial_state = model.bonds.state.copy_of(own);
        if let Some(p) = part {
            run.say(ranks::split_line(p, run.model.slots(), D));
        }
        solver.initialise(&mut run.model, &mut s);
        let model = &run.model;
        let ([p_ext, p_int, p_damp], _) = ranks::powers(&solver, model, &s, part, [false; 2]);
        let energy = EnergyLedger {
            external: WorkMeter::start(p_ext),
            internal: WorkMeter::start(p_int),
            damping: WorkMeter::start(p_damp),
            initial_kinetic: run.m.kinetic(model, &s),
            initial_prescribed_kinetic: run.m.prescribed_kinetic(&solver, model, &s),
            scale: 0.0,
        };
        Ok(Self {
            s,
            energy,
            solver,
            initial_state,
            dt,
            steps,
            limit,
            adaptive: model.adaptive.as_ref().map(|a| a.every),
            total_load: inputs.total_load.to_vec(),
        })
    }

    fn columns(&self, run: &Run<'_, D>) -> Vec<String> {
        let mut columns = history_columns(&run.observers, D);
        let energy_at = columns.len().min(7);
        for (k, c) in ENERGY_COLUMNS.iter().enumerate() {
            columns.insert(energy_at + k, c.to_string());
        }
        columns.extend(run.tail_columns(self.adaptive.is_some()));
        columns
    }

    fn steps(&self) -> u64 {
        self.steps
    }

    fn done(&self) -> u64 {
        self.s.step
    }

    fn begin(&mut self, run: &mut Run<'_, D>) -> Result<(), RunError> {
        let _ = self.record(run, 0);
        if run.case.output.vtu_every > 0 {
            run.snaps.write_ranked(&run.model, &mut self.s, run.part)?;
        }
        Ok(())
    }

    fn step(&mut self, run: &mut Run<'_, D>, _k: u64) -> Result<Step, RunError> {
        let (model, part) = (&mut run.model, run.part);
        let (_, finite) = self.solver.step_flagged(model, &mut self.s);
        let asked = crate::signal::requested();
        let ([p_ext, p_int, p_damp], any) =
            ranks::powers(&self.solver, model, &self.s, part, [asked, !finite]);
        let stop_asked = Some(any[0]);
        if any[1] {
            // A non-finite velocity on some rank: the first such node over the ranks.
            let found = run.m.first_non_finite(model, &self.s);
            let failure = match (run.root, found) {
                (true, Some(i)) => self.solver.non_finite_at(model, self.s.step, i),
                _ => follower_stop(&self.s),
            };
            return Ok(Step {
                failure: Some(failure),
                stop_asked,
            });
        }
        let dt = self.dt;
        self.energy.external.advance(p_ext, dt);
        self.energy.internal.advance(p_int, dt);
        self.energy.damping.advance(p_damp, dt);
        if let Some(every) = self.adaptive {
            // After this step's work: the new layout's forces at the same
            // displacements start the next step's trapezoid (the switch does no work).
            let s = &mut self.s;
            let due = s.step.is_multiple_of(every);
            if model.adapt(&mut s.u, &mut s.v, &mut s.f_int, due).is_some() {
                model.reference_bonds(&mut self.initial_state);
                let ([p_ext, p_int, _], _) =
                    ranks::powers(&self.solver, model, s, part, [false; 2]);
                self.energy.internal.last_power = p_int;
                self.energy.external.last_power = p_ext;
            }
        }
        Ok(Step {
            failure: None,
            stop_asked,
        })
    }

    /// The energy balance is checked on every row, and a broken balance ends the run
    /// like a non-finite displacement does. On several ranks the row is rank 0's, from
    /// every rank's measures; all stop together when it breaks.
    fn record(&mut self, run: &mut Run<'_, D>, _k: u64) -> Option<StepError> {
        let (model, m, s) = (&run.model, &run.m, &self.s);
        let damage = model.damage();
        let dmg = m.max_damage(model, &damage);
        let ke = m.kinetic(model, s);
        let ke_prescribed = m.prescribed_kinetic(&self.solver, model, s);
        let owned = m.owned_energy(model, &s.u);
        let broken = m.broken(model, run.initial_bonds);
        let fracture = m.broken_energy(model, &self.initial_state);
        let observed = m.observer_values(&run.observers, model, s);
        let tips = match run.watch.is_spread() {
            false => run.watch.update(&damage, s.step, s.time, broken),
            true => run
                .watch
                .update_spread(model, &damage, (s.step, s.time, broken)),
        };
        let (mut failed, mut error) = (false, 0.0);
        let e = &mut self.energy;
        if run.root {
            error = e.relative_error(ke, ke_prescribed);
            let mut row = vec![
                s.step as f64,
                s.time,
                ke,
                owned,
                e.external_work(ke_prescribed),
                broken as f64,
                dmg,
                e.damping.work,
                fracture,
                e.internal.work,
                error,
            ];
            row.extend(observed);
            row.extend(tips);
            if self.adaptive.is_some() {
                row.push(model.pd_share());
            }
            run.history.rows.push(row);
            failed = !(error <= ENERGY_TOLERANCE);
        }
        if !ranks::from_root(run.part, failed) {
            return None;
        }
        let slot = m.fastest(model, s);
        if !run.root {
            return Some(follower_stop(s));
        }
        let external = e.external_work(ke_prescribed);
        let (dt, limit) = (self.dt, self.limit);
        Some(energy_failure(
            model,
            (s, slot),
            e,
            ke,
            external,
            error,
            dt,
            limit,
        ))
    }

    fn snapshot_every(&self, run: &Run<'_, D>) -> u64 {
        run.case.output.vtu_every
    }

    fn snapshot_when_interrupted(&self) -> bool {
        false
    }

    fn state(&mut self) -> &mut State<D> {
        &mut self.s
    }

    fn save(&self, run: &Run<'_, D>, e: &mut Encoder, pieces: Option<&Manifest>) {
        e.u64(D as u64);
        e.u64(self.s.step);
        e.f64(self.s.time);
        Kinematics {
            model: &run.model,
            s: &self.s,
            f_ext: true,
        }
        .put_state(e, pieces);
        let energy = &self.energy;
        for m in [&energy.external, &energy.internal, &energy.damping] {
            e.f64(m.work);
            e.f64(m.last_power);
        }
        e.f64(energy.scale);
        e.f64(energy.initial_kinetic);
        e.f64(energy.initial_prescribed_kinetic);
        put_rows(e, &run.history);
        put_tracker(e, &run.watch);
        e.u64(run.snaps.list.len() as u64);
        for (t, name) in &run.snaps.list {
            e.f64(*t);
            e.str(name);
        }
    }

    fn save_piece(&self, run: &Run<'_, D>, e: &mut Encoder, own: Range<usize>) {
        Kinematics {
            model: &run.model,
            s: &self.s,
            f_ext: true,
        }
        .put_fields(e, own);
    }

    fn restore(&mut self, run: &mut Run<'_, D>, d: &mut Decoder) -> Result<(), CheckpointError> {
        if d.u64()? != D as u64 {
            return Err(CheckpointError(
                "the checkpoint is for another dimension".into(),
            ));
        }
        let (model, s) = (&mut run.model, &mut self.s);
        s.step = d.u64()?;
        s.time = d.f64()?;
        if let Some(m) = get_state(d, model, s, true)? {
            let keep = model.bonds.held_runs.clone();
            read_pieces(&run.opts.out, run.hash, &m, &keep, |d, range| {
                get_fields(d, model, s, true, range)
            })?;
            model.note_intact();
        }
        let energy = &mut self.energy;
        for m in [
            &mut energy.external,
            &mut energy.internal,
            &mut energy.damping,
        ] {
            m.work = d.f64()?;
            m.last_power = d.f64()?;
        }
        energy.scale = d.f64()?;
        energy.initial_kinetic = d.f64()?;
        energy.initial_prescribed_kinetic = d.f64()?;
        get_rows(d, &mut run.history)?;
        get_tracker(d, &mut run.watch)?;
        let n = d.u64()?;
        run.snaps.list = (0..n)
            .map(|_| Ok((d.f64()?, d.str()?)))
            .collect::<Result<_, CheckpointError>>()?;
        Ok(())
    }

    fn resumed(&mut self, run: &mut Run<'_, D>) -> String {
        run.model.reference_bonds(&mut self.initial_state);
        format!("resuming at step {} of {}", self.s.step, self.steps)
    }

    fn progress(&self, run: &Run<'_, D>) -> String {
        // A part counts its own bonds only: on several ranks, the last row's count.
        let broken = match run.part {
            None => run.model.broken_bonds(run.initial_bonds),
            Some(_) => run.history.rows.last().map_or(0, |row| row[5] as u64),
        };
        format!("t = {:.4e} s, broken bonds {broken}", self.s.time)
    }

    fn summary(
        &mut self,
        run: &mut Run<'_, D>,
        end: &mut End,
        (wall, interrupted, failed): (f64, bool, bool),
    ) -> Result<Summary, RunError> {
        let (step, time) = (self.s.step, self.s.time);
        if run.part.is_some() {
            // A split run's pictures draw the values gathered for them (Measure::end),
            // not the state: rank 0 lets its part of the state go first, so that the
            // pictures' canvases do not add to its peak (1.5 MiB above the other
            // ranks' at 393,216 nodes on 4 ranks). Only the clock is kept.
            self.s = State::at_rest(0);
            (self.s.step, self.s.time) = (step, time);
        }
        let (case, opts, model, history) = (run.case, run.opts, &run.model, &run.history);
        let worst = history
            .column("energy_error")
            .unwrap_or_default()
            .into_iter()
            .fold(0.0f64, f64::max);
        Ok(Summary {
            steps: step,
            time_step_s: Some(self.dt),
            wall_s: wall,
            completed: !failed && !interrupted,
            interrupted,
            observers: Some(reaction_peaks(&run.observers, history, D, true)),
            energy_balance: Some(EnergyBalance {
                max_relative_error: worst,
                tolerance: ENERGY_TOLERANCE,
            }),
            crack: end.crack(&run.watch, model, history),
            pictures: end.pictures((opts, case), (model, &self.s.u), &run.observers, history)?,
            details: SolverDetails {
                end_time_s: Some(time),
                total_load_n: Some(self.total_load.clone()),
                ..Default::default()
            },
            ..Summary::new(case, model, run.initial_bonds)
        })
    }
}

/// What a rank other than 0 reports when the run stops for a reason rank 0 found and
/// printed.
fn follower_stop<const D: usize>(s: &State<D>) -> StepError {
    StepError {
        step: s.step,
        slot: 0,
        position: Vec::new(),
        message: "stopped with rank 0, which names the cause".into(),
    }
}
