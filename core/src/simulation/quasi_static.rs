//! Quasi-static fracture: load steps with re-equilibration, or the paper's
//! per-iteration loading.

use super::checkpoint::{
    get_fields, get_rows, get_state, get_tracker, put_rows, put_tracker, read_pieces, Kinematics,
    Manifest,
};
use super::crack_watch::CrackWatch;
use super::measure::{End, Measure};
use super::outputs::{history_columns, load_displacement_series, observer_summary};
use super::run_loop::{Inputs, Run, Step, Stepper};
use super::summary::{SolverDetails, Summary};
use super::RunError;
use crate::bc::Loading;
use crate::case::build::Observer;
use crate::case::solver::{QuasiStaticMode, SolverSettings, CASCADE_PATCH};
use crate::coupling::Model;
use crate::io::checkpoint::{CheckpointError, Decoder, Encoder};
use crate::io::Table;
use crate::solver::adr::Adr;
use crate::solver::implicit::ImplicitSteps;
use crate::solver::statics::Method;
use crate::solver::{State, StepError};
use std::collections::BTreeMap;
use std::ops::Range;

/// Breaks every intact bond whose linearised stretch under `u` has reached its critical
/// stretch, all of them at once (the implicit stepper's rule `"all"` at the load
/// reached), and returns how many: the breaking of linearised ADR load steps, whose
/// relaxation breaks nothing itself.
fn break_past_critical<const D: usize>(model: &mut Model<D>, u: &[Vec<f64>; D]) -> u64 {
    let is_pd = model.is_pd();
    // A bond's factor is s_c / s(u): at most 1 where the stretch has reached s_c.
    let (_, bonds) = model.bonds.critical_factors_below(u, 1.0, None);
    let mut broken = 0;
    for (i, k, _) in bonds {
        if model.bonds.state.intact(i, k) {
            model.bonds.break_bond(i, k, &is_pd);
            broken += 1;
        }
    }
    broken
}

/// A quasi-static run by ADR on the nonlinear bond forces: load steps with
/// re-equilibration until no bond breaks, or the paper's per-iteration loading; or
/// implicit load steps, one linear solve per break event.
pub(super) struct QuasiStaticSteps<const D: usize> {
    s: State<D>,
    eq: Equilibrium<D>,
    loading: Loading<D>,
    steps: u64,
    mode: QuasiStaticMode,
    /// Every how many iterations the FEM→PD switching runs; `None`: not adaptive.
    adaptive: Option<u64>,
    /// Re-equilibrations at one load before the run goes on (`solver.max_relaxations`).
    cap: u64,
    done: u64,
    /// ADR iterations, or linear solves, of the whole run.
    total_iterations: u64,
    /// Load steps that reached the re-equilibration cap.
    capped: u64,
    all_converged: bool,
}

impl<const D: usize> QuasiStaticSteps<D> {
    fn per_iteration(&self) -> bool {
        self.mode == QuasiStaticMode::PerIteration
    }

    fn implicit(&self) -> bool {
        self.mode == QuasiStaticMode::Implicit
    }

    /// The load factor at step `k`: the step itself per iteration, else its share.
    fn factor(&self, k: u64) -> f64 {
        if self.per_iteration() {
            k as f64
        } else {
            k as f64 / self.steps as f64
        }
    }
}

/// What a history row reads besides the model and the state.
struct RowInputs<'r> {
    m: &'r Measure<'r>,
    observers: &'r [Observer],
    initial_bonds: u64,
    root: bool,
    adaptive: bool,
}

/// The run's parts that a step and a history row borrow apart: the model, what a row
/// reads, and the history and the crack tracker a row writes.
fn parts<'r, const D: usize>(
    run: &'r mut Run<'_, D>,
    adaptive: bool,
) -> (
    &'r mut Model<D>,
    RowInputs<'r>,
    &'r mut Table,
    &'r mut CrackWatch,
) {
    let Run {
        model,
        m,
        observers,
        initial_bonds,
        root,
        history,
        watch,
        ..
    } = run;
    let rows = RowInputs {
        m: &*m,
        observers,
        initial_bonds: *initial_bonds,
        root: *root,
        adaptive,
    };
    (model, rows, history, watch)
}

impl RowInputs<'_> {
    /// One row; on several ranks rank 0's, from every rank's measures (collective).
    fn record<const D: usize>(
        &self,
        (model, s): (&Model<D>, &State<D>),
        (step, factor, iters): (u64, f64, u64),
        (history, watch): (&mut Table, &mut CrackWatch),
    ) {
        let m = self.m;
        let broken = m.broken(model, self.initial_bonds);
        let damage = model.damage();
        let max_damage = m.max_damage(model, &damage);
        let observed = m.observer_values(self.observers, model, s);
        let tips = match watch.is_spread() {
            false => watch.update(&damage, step, factor, broken),
            true => watch.update_spread(model, &damage, (step, factor, broken)),
        };
        if !self.root {
            return;
        }
        let mut row = vec![step as f64, factor, iters as f64, broken as f64, max_damage];
        row.extend(observed);
        row.extend(tips);
        if self.adaptive {
            row.push(model.pd_share());
        }
        history.rows.push(row);
    }
}

impl<const D: usize> Stepper<D> for QuasiStaticSteps<D> {
    fn new(run: &mut Run<'_, D>, inputs: Inputs<D>) -> Result<Self, RunError> {
        let Inputs {
            loading,
            steps,
            settings,
            ..
        } = inputs;
        let SolverSettings::QuasiStatic(q) = settings else {
            unreachable!("simulation::run_dim runs quasi-static cases only here")
        };
        let (case, part) = (run.case, run.part);
        let model = &run.model;
        let (pd, fem) = model.counts();
        run.say(format!("pdfem: {} — {D}D {}, {pd} PD points, {fem} FEM nodes, {} bonds, {} elements; quasi-static ({}), {steps} steps", case.name, model.setting.name(), run.initial_bonds, run.m.element_count, q.mode.name()));
        let model = &run.model;
        let eq = if q.mode == QuasiStaticMode::Implicit {
            let im = &q.implicit;
            // On graded FEM only the direct solver applies (the case check refuses
            // Krylov there).
            let method = match im.method {
                Method::Direct => Method::Direct,
                _ if model.graded.is_some() => Method::Direct,
                _ => Method::Krylov,
            };
            let tolerances = (im.tolerance, im.cascade_tolerance);
            let mut steps = ImplicitSteps::new(
                model,
                &loading,
                method,
                tolerances,
                im.break_rule,
                q.max_relaxations,
            )
            .map_err(super::static_failure)?;
            // An LPS point's force reads its neighbours' dilatations, two horizons out,
            // which the local relaxation (solver::patch) does not hold; its cascades
            // re-solve the whole model.
            if model.lps.is_some() && im.cascade_patch.is_some_and(|r| r > 0.0) {
                return Err(RunError::Input(crate::InputError::new(
                    "solver.cascade_patch",
                    "the local relaxations are for bond-based models",
                    "leave it out (or 0) with model.formulation = \"lps\": its cascades re-solve the whole model",
                )));
            }
            let patch = match model.lps {
                Some(_) => 0.0,
                None => im.cascade_patch.unwrap_or(CASCADE_PATCH),
            };
            // Cells, from horizons.
            steps.patch_radius = (patch * model.horizon / model.grid.spacing).ceil() as usize;
            steps.certify = im.cascade_certificate;
            steps.recycle(im.cascade_recycle);
            run.say(format!(
                "implicit load steps: {:?} solves of {} unknowns",
                steps.solver().method(),
                steps.solver().unknowns()
            ));
            Equilibrium::Implicit(Box::new(steps))
        } else {
            let mut adr = Adr::new(model, &loading, q.adr);
            adr.part = part.cloned();
            if let Some(p) = part {
                run.say(super::ranks::split_line(p, model.slots(), D));
            }
            Equilibrium::Adr(Box::new(adr))
        };
        Ok(Self {
            s: State::<D>::at_rest(model.slots()),
            eq,
            loading,
            steps,
            mode: q.mode,
            adaptive: model.adaptive.as_ref().map(|a| a.every),
            cap: q.max_relaxations,
            done: 0,
            total_iterations: 0,
            capped: 0,
            all_converged: true,
        })
    }

    fn columns(&self, run: &Run<'_, D>) -> Vec<String> {
        let iterations = if self.implicit() {
            "solves"
        } else {
            "adr_iterations"
        };
        let mut columns: Vec<String> = ["step", "load_factor", iterations, "broken_bonds"]
            .into_iter()
            .chain(["max_damage"])
            .map(str::to_string)
            .collect();
        columns.extend(history_columns(&run.observers, D).into_iter().skip(7));
        columns.extend(run.tail_columns(self.adaptive.is_some()));
        columns
    }

    fn steps(&self) -> u64 {
        self.steps
    }

    fn done(&self) -> u64 {
        self.done
    }

    fn begin(&mut self, run: &mut Run<'_, D>) -> Result<(), RunError> {
        if let (true, Equilibrium::Adr(adr)) = (self.per_iteration(), &mut self.eq) {
            adr.set_load(&self.loading, 0.0, &mut self.s);
            adr.begin(&mut run.model, &mut self.s);
        }
        Ok(())
    }

    fn step(&mut self, run: &mut Run<'_, D>, k: u64) -> Result<Step, RunError> {
        let factor = self.factor(k);
        let last = if k > 1 { self.factor(k - 1) } else { 0.0 };
        let quiet = run.quiet;
        let (model, rows, history, watch) = parts(run, self.adaptive.is_some());
        let per_iteration = self.per_iteration();
        let s = &mut self.s;
        match &mut self.eq {
            Equilibrium::Adr(adr) if per_iteration => {
                adr.set_load(&self.loading, factor, s);
                adr.iterate(model, s);
                self.total_iterations += 1;
                if let Some(every) = self.adaptive {
                    if model
                        .adapt(&mut s.u, &mut s.v, &mut s.f_int, k.is_multiple_of(every))
                        .is_some()
                    {
                        adr.after_switch(model, s);
                    }
                }
            }
            Equilibrium::Adr(adr) => {
                // Relax from the last equilibrium scaled to the new load, the new one
                // while nothing breaks (the loading is proportional), not from the last
                // state with only its grips moved: that start's transient overshoots
                // the static stretch and broke bonds early (the LPS hole plate's crack
                // ran at its first break, 35.9 kN against 38.6 kN), and took ten times
                // the iterations. The scaling is per slot, the same on every rank.
                if last > 0.0 && factor != last {
                    let r = factor / last;
                    for d in 0..D {
                        s.u[d].iter_mut().for_each(|x| *x *= r);
                        s.v[d].fill(0.0);
                    }
                }
                let mut rounds = 0;
                loop {
                    let mut rep = adr.relax(model, &self.loading, factor, s, 0, |_, _, _| {});
                    if adr.settings.linear {
                        rep.broken = break_past_critical(model, &s.u);
                    }
                    self.total_iterations += rep.iterations;
                    self.all_converged &= rep.converged;
                    rounds += 1;
                    // Switched nodes change the equilibrium: relax again at this load,
                    // as after a break. The stretch rule runs after every relaxation.
                    let switched = self.adaptive.is_some()
                        && model
                            .adapt(&mut s.u, &mut s.v, &mut s.f_int, true)
                            .is_some();
                    if switched {
                        adr.after_switch(model, s);
                    }
                    if rep.broken == 0 && !switched {
                        break;
                    }
                    if rounds >= self.cap {
                        self.capped += 1;
                        if !quiet {
                            let cap = self.cap;
                            crate::progress::line(format_args!("load step {k}: bonds still breaking after {cap} re-equilibrations; going on (raise solver.max_relaxations)"));
                        }
                        break;
                    }
                }
            }
            Equilibrium::Implicit(imp) => {
                // Every new break load is a point of the load-displacement curve: the
                // peak lies among them, found exactly rather than between steps.
                let solves = self.total_iterations;
                let rep = imp
                    .advance(model, factor, s, |md, st, lam| {
                        rows.record((md, st), (k, lam, solves), (&mut *history, &mut *watch))
                    })
                    .map_err(|e| RunError::Input(crate::InputError::new("solver", e.0, "")))?;
                self.total_iterations += rep.solves;
                if rep.capped {
                    self.capped += 1;
                    if !quiet {
                        let cap = self.cap;
                        crate::progress::line(format_args!("load step {k}: bonds still past their critical stretch after {cap} re-solves at one load; going on (raise solver.max_relaxations)"));
                    }
                }
            }
        }
        self.done = k;
        Ok(Step {
            failure: None,
            stop_asked: None,
        })
    }

    fn record(&mut self, run: &mut Run<'_, D>, k: u64) -> Option<StepError> {
        let factor = self.factor(k);
        let (model, rows, history, watch) = parts(run, self.adaptive.is_some());
        rows.record(
            (model, &self.s),
            (k, factor, self.total_iterations),
            (history, watch),
        );
        None
    }

    fn snapshot_when_interrupted(&self) -> bool {
        true
    }

    fn state(&mut self) -> &mut State<D> {
        &mut self.s
    }

    fn save(&self, run: &Run<'_, D>, e: &mut Encoder, pieces: Option<&Manifest>) {
        e.u64(D as u64);
        e.u64(self.done);
        e.u64(self.total_iterations);
        e.u64(self.capped);
        e.u64(self.all_converged as u64);
        Kinematics {
            model: &run.model,
            s: &self.s,
            f_ext: false,
        }
        .put_state(e, pieces);
        if pieces.is_none() {
            self.eq.save(e, 0..run.model.slots());
        }
        put_rows(e, &run.history);
        put_tracker(e, &run.watch);
    }

    fn save_piece(&self, run: &Run<'_, D>, e: &mut Encoder, own: Range<usize>) {
        Kinematics {
            model: &run.model,
            s: &self.s,
            f_ext: false,
        }
        .put_fields(e, own.clone());
        self.eq.save(e, own);
    }

    fn restore(&mut self, run: &mut Run<'_, D>, d: &mut Decoder) -> Result<(), CheckpointError> {
        if d.u64()? != D as u64 {
            return Err(CheckpointError(
                "the checkpoint is for another dimension".into(),
            ));
        }
        self.done = d.u64()?;
        self.total_iterations = d.u64()?;
        self.capped = d.u64()?;
        self.all_converged = d.u64()? == 1;
        let (model, s, eq) = (&mut run.model, &mut self.s, &mut self.eq);
        let whole = 0..model.slots();
        match get_state(d, model, s, false)? {
            None => eq.restore(d, whole.clone(), std::slice::from_ref(&whole))?,
            Some(m) => {
                let keep = model.bonds.held_runs.clone();
                read_pieces(&run.opts.out, run.hash, &m, &keep, |d, range| {
                    get_fields(d, model, s, false, range.clone())?;
                    match eq {
                        Equilibrium::Adr(a) => a.restore(d, range, &keep),
                        // Implicit load steps run on one process: no pieces.
                        Equilibrium::Implicit(_) => Err(CheckpointError(
                            "implicit load steps have no checkpoint pieces".into(),
                        )),
                    }
                })?;
                model.note_intact();
            }
        }
        if let Equilibrium::Adr(adr) = eq {
            adr.refresh_free(model);
        }
        get_rows(d, &mut run.history)?;
        get_tracker(d, &mut run.watch)
    }

    fn resumed(&mut self, _run: &mut Run<'_, D>) -> String {
        format!("resuming after step {} of {}", self.done, self.steps)
    }

    fn progress(&self, run: &Run<'_, D>) -> String {
        // A part counts its own bonds only: on several ranks, the last row's count.
        let broken = match run.part {
            None => run.model.broken_bonds(run.initial_bonds),
            Some(_) => run.history.rows.last().map_or(0, |row| row[3] as u64),
        };
        let what = if self.implicit() {
            "solves"
        } else {
            "ADR iterations"
        };
        format!("{} {what}, broken bonds {broken}", self.total_iterations)
    }

    fn not_converged(&self) -> Option<String> {
        (!self.all_converged).then(|| {
            format!(
                "at least one load step's relaxation hit its cap of {} iterations; raise solver.max_iterations",
                match &self.eq {
                    Equilibrium::Adr(a) => a.settings.max_iterations,
                    Equilibrium::Implicit(_) => 0,
                }
            )
        })
    }

    fn summary(
        &mut self,
        run: &mut Run<'_, D>,
        end: &mut End,
        (wall, interrupted, _): (f64, bool, bool),
    ) -> Result<Summary, RunError> {
        let (case, opts, model, history) = (run.case, run.opts, &run.model, &run.history);
        if let Equilibrium::Implicit(imp) = &self.eq {
            // The work of the cascade's solves, which does not depend on the machine.
            let iterations = if imp.iterations > 0 {
                format!(" ({} Krylov iterations in all)", imp.iterations)
            } else {
                String::new()
            };
            crate::progress::line(format_args!(
                "implicit load steps: {} whole-model solves{iterations}, {} local relaxations",
                self.total_iterations, imp.relaxations
            ));
        }
        let mut obs = BTreeMap::new();
        for (name, pts) in load_displacement_series(&run.observers, history) {
            let (u, f): (Vec<f64>, Vec<f64>) = pts.into_iter().unzip();
            obs.insert(name, observer_summary(history, &f, true, Some(&u)));
        }
        Ok(Summary {
            steps: self.steps,
            wall_s: wall,
            converged: Some(self.all_converged),
            completed: !interrupted,
            interrupted,
            observers: Some(obs),
            crack: end.crack(&run.watch, model, history),
            pictures: end.pictures((opts, case), (model, &self.s.u), &run.observers, history)?,
            details: SolverDetails {
                mode: Some(self.mode.name().to_string()),
                adr_iterations: (!self.implicit()).then_some(self.total_iterations),
                solves: self.implicit().then_some(self.total_iterations),
                local_relaxations: match &self.eq {
                    Equilibrium::Implicit(imp) => Some(imp.relaxations),
                    _ => None,
                },
                steps_at_relaxation_cap: Some(self.capped),
                ..Default::default()
            },
            ..Summary::new(case, model, run.initial_bonds)
        })
    }
}

/// How a quasi-static run reaches each load step's equilibrium.
enum Equilibrium<const D: usize> {
    /// Adaptive dynamic relaxation of the nonlinear bond forces.
    Adr(Box<Adr<D>>),
    /// One linear solve per break event (solver::implicit).
    Implicit(Box<ImplicitSteps<D>>),
}

impl<const D: usize> Equilibrium<D> {
    /// The state of the slots `range` (implicit steps run on one process: all).
    fn save(&self, e: &mut Encoder, range: Range<usize>) {
        match self {
            Equilibrium::Adr(a) => a.save(e, range),
            Equilibrium::Implicit(i) => i.save(e),
        }
    }

    fn restore(
        &mut self,
        d: &mut Decoder,
        range: Range<usize>,
        keep: &[Range<usize>],
    ) -> Result<(), CheckpointError> {
        match self {
            Equilibrium::Adr(a) => a.restore(d, range, keep),
            Equilibrium::Implicit(i) => i.restore(d),
        }
    }
}
