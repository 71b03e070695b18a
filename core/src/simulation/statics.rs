//! Linear statics (direct or Krylov) and adaptive dynamic relaxation: one solve, run as
//! the one step of the run loop (simulation::run_loop), which keeps no checkpoint.

use super::measure::End;
use super::outputs::{exact_field, history_columns, observer_values, reaction_peaks};
use super::ranks;
use super::run_loop::{Inputs, Run, Step, Stepper};
use super::summary::{ReferenceErrors, SolverDetails, Summary};
use super::RunError;
use crate::bc::Loading;
use crate::case::solver::{SolverSettings, StaticSettings};
use crate::case::CaseSpec;
use crate::distributed::Part;
use crate::io::checkpoint::{CheckpointError, Decoder, Encoder};
use crate::solver::adr::{Adr, AdrSettings, Stopping};
use crate::solver::statics::{remove_rigid_motion, StaticSolver};
use crate::solver::State;
use std::ops::Range;
use std::time::Instant;

/// A static or ADR solve: the loading, the state and, once solved, what it reports.
pub(super) struct SolveSteps<const D: usize> {
    loading: Loading<D>,
    settings: SolverSettings,
    state: State<D>,
    /// Set by the solve.
    summary: Option<Summary>,
    reference: Option<ReferenceErrors>,
    /// Where ADR stopped at its cap: the message.
    not_converged: Option<String>,
}

impl<const D: usize> Stepper<D> for SolveSteps<D> {
    /// Where every rank holds only its part (a relaxation of a held body), the rows and
    /// the outputs are measured over the ranks; otherwise rank 0 gathers the state.
    fn measured_part<'p>(case: &CaseSpec, part: Option<&'p Part>) -> Option<&'p Part> {
        part.filter(|_| ranks::root_builds_part(case))
    }

    fn watches_cracks() -> bool {
        false
    }

    fn checkpoints(&self) -> bool {
        false
    }

    fn new(run: &mut Run<'_, D>, inputs: Inputs<D>) -> Result<Self, RunError> {
        let (case, model) = (run.case, &run.model);
        let (pd, fem) = model.counts();
        run.say(format!(
            "pdfem: {} — {D}D {}, {pd} PD points, {fem} FEM nodes, {} bonds, {} elements; solver {}",
            case.name,
            model.setting.name(),
            run.initial_bonds,
            run.m.element_count,
            case.solver.kind
        ));
        Ok(Self {
            loading: inputs.loading,
            settings: inputs.settings,
            state: State::<D>::at_rest(model.slots()),
            summary: None,
            reference: None,
            not_converged: None,
        })
    }

    /// One row per reported ADR iteration, the last at equilibrium; a static solve has
    /// only that one. Observer columns hold values at equilibrium (NaN before it).
    fn columns(&self, run: &Run<'_, D>) -> Vec<String> {
        let mut columns: Vec<String> = vec![
            "iteration".into(),
            "max_increment_m".into(),
            "relative_residual".into(),
        ];
        columns.extend(history_columns(&run.observers, D).into_iter().skip(7));
        columns
    }

    fn steps(&self) -> u64 {
        1
    }

    fn done(&self) -> u64 {
        u64::from(self.summary.is_some())
    }

    fn begin(&mut self, _run: &mut Run<'_, D>) -> Result<(), RunError> {
        Ok(())
    }

    fn step(&mut self, run: &mut Run<'_, D>, _k: u64) -> Result<Step, RunError> {
        let (summary, not_converged) = match self.settings.clone() {
            SolverSettings::Static(st) => self.linear(run, &st)?,
            SolverSettings::Adr(adr) => self.relax(run, adr)?,
            _ => unreachable!("simulation::run_dim runs static and ADR cases only here"),
        };
        // Measured over the ranks where each holds its part; where rank 0 gathered the
        // state, the others hold no field to measure.
        if run.root || run.part.is_some() {
            let rigid_free = summary.details.rigid_motion_removed == Some(true);
            self.reference =
                run.m
                    .reference_errors(run.case, &run.model, &self.state.u, rigid_free)?;
        }
        self.summary = Some(summary);
        self.not_converged = not_converged;
        Ok(Step {
            failure: None,
            // A solve stops itself on a signal (RunError::Stopped).
            stop_asked: Some(false),
        })
    }

    /// The solve wrote its rows.
    fn record(&mut self, _run: &mut Run<'_, D>, _k: u64) -> Option<crate::solver::StepError> {
        None
    }

    fn snapshot_when_interrupted(&self) -> bool {
        true
    }

    fn state(&mut self) -> &mut State<D> {
        &mut self.state
    }

    /// Never called: a solve keeps no checkpoint ([`Self::checkpoints`]), and
    /// simulation::run_dim refuses --checkpoint-every and resume for it.
    fn save(
        &self,
        _run: &Run<'_, D>,
        _e: &mut Encoder,
        _pieces: Option<&super::checkpoint::Manifest>,
    ) {
    }

    /// Never called, as [`Self::save`].
    fn save_piece(&self, _run: &Run<'_, D>, _e: &mut Encoder, _own: Range<usize>) {}

    fn restore(&mut self, _run: &mut Run<'_, D>, _d: &mut Decoder) -> Result<(), CheckpointError> {
        Err(CheckpointError(
            "a static or ADR solve keeps no checkpoint: run the case again with `pdfem run`".into(),
        ))
    }

    fn resumed(&mut self, _run: &mut Run<'_, D>) -> String {
        String::new()
    }

    fn progress(&self, _run: &Run<'_, D>) -> String {
        String::new()
    }

    fn not_converged(&self) -> Option<String> {
        self.not_converged.clone()
    }

    fn summary(
        &mut self,
        run: &mut Run<'_, D>,
        end: &mut End,
        (wall, _, _): (f64, bool, bool),
    ) -> Result<Summary, RunError> {
        let (case, opts, model) = (run.case, run.opts, &run.model);
        let mut summary = self
            .summary
            .take()
            .expect("the run loop takes the one step before the summary");
        summary.reference = self.reference.take();
        summary.observers = Some(reaction_peaks(&run.observers, &run.history, D, false));
        let exact = exact_field::<D>(case, model)?;
        let io = |e| RunError::Io(opts.out.clone(), e);
        summary.pictures = match end.is_split() {
            false => crate::io::pictures::fields(
                &opts.out,
                &case.name,
                model,
                &self.state.u,
                exact.as_deref(),
            )
            .map_err(io)?,
            true => {
                let at = |i: usize| end.picture_at::<D>(i);
                crate::io::pictures::fields_at(&opts.out, &case.name, model, &at, exact.as_deref())
                    .map_err(io)?
            }
        };
        let total: [f64; D] = std::array::from_fn(|d| {
            self.loading
                .loads
                .iter()
                .flat_map(|l| l.forces.iter().map(move |f| f.1[d]))
                .filter(|f| *f > 0.0)
                .sum()
        });
        summary.details.applied_load_positive_n = Some(total.to_vec());
        summary.wall_s = wall;
        Ok(summary)
    }
}

impl<const D: usize> SolveSteps<D> {
    /// The direct or Krylov solve of the linear system: the summary (no message, as
    /// it cannot stop short of its tolerance without an error).
    fn linear(
        &mut self,
        run: &mut Run<'_, D>,
        st: &StaticSettings,
    ) -> Result<(Summary, Option<String>), RunError> {
        let (method, tol) = (st.method, st.tolerance);
        let (model, state) = (&mut run.model, &mut self.state);
        let sol = StaticSolver::new_on(model, &self.loading, method, tol, run.solve_part)
            .and_then(|mut s| s.solve(model))
            .map_err(super::static_failure)?;
        state.u = sol.u;
        model.linear_force(&state.u, &mut state.f_int);
        ranks::gather(run.solve_part, model, state);
        // Rank 0 holds the whole gathered field; the others only end with it.
        if run.root && run.solve_part.is_some() && sol.rigid_modes_removed {
            remove_rigid_motion(model, &mut state.u);
        }
        let mut row = vec![sol.iterations as f64, f64::NAN, sol.relative_residual];
        row.extend(observer_values(&run.observers, model, state));
        run.history.rows.push(row);
        run.say(format!(
            "{:?} solve: {} unknowns, {} iterations, relative residual {:.2e}, {:.3} s",
            sol.method, sol.unknowns, sol.iterations, sol.relative_residual, sol.wall_s
        ));
        let summary = Summary {
            steps: 1,
            converged: Some(sol.relative_residual < 1e-6_f64.max(tol * 10.0)),
            details: SolverDetails {
                method: Some(format!("{:?}", sol.method).to_lowercase()),
                unknowns: Some(sol.unknowns),
                nonzeros: Some(sol.nonzeros),
                iterations: Some(sol.iterations as u64),
                relative_residual: Some(sol.relative_residual),
                solve_wall_s: Some(sol.wall_s),
                rigid_motion_removed: Some(sol.rigid_modes_removed),
                ..Default::default()
            },
            ..Summary::new(run.case, &run.model, run.initial_bonds)
        };
        Ok((summary, None))
    }

    /// Adaptive dynamic relaxation to equilibrium, one history row per reported
    /// iteration: the summary, and the message where it stopped at its cap.
    fn relax(
        &mut self,
        run: &mut Run<'_, D>,
        settings: AdrSettings,
    ) -> Result<(Summary, Option<String>), RunError> {
        let n_obs = run.history.columns.len() - 3;
        let (model, state) = (&mut run.model, &mut self.state);
        let mut adr = Adr::new(model, &self.loading, settings);
        adr.part = run.solve_part.cloned();
        let every = run.case.output.history_every.unwrap_or(100).max(1);
        let mut last = Instant::now();
        let quiet = run.quiet;
        let rows = &mut run.history.rows;
        let rep = adr.relax(model, &self.loading, 1.0, state, every, |it, inc, res| {
            let mut row = vec![it as f64, inc, res];
            row.extend(std::iter::repeat_n(f64::NAN, n_obs));
            rows.push(row);
            if !quiet && last.elapsed().as_secs_f64() > 2.0 {
                last = Instant::now();
                crate::progress::line(format_args!(
                    "ADR iteration {it}: max increment {inc:.3e} m, relative residual {res:.3e}"
                ));
            }
        });
        if adr.settings.linear {
            // ADR's last forces lag one increment behind its last displacement.
            model.linear_force(&state.u, &mut state.f_int);
        }
        if run.part.is_none() {
            ranks::gather(run.solve_part, model, state);
        }
        let stopped =
            !rep.converged && !crate::distributed::ops::agree(!crate::signal::requested());
        let mut row = vec![rep.iterations as f64, rep.last_increment, rep.balance];
        row.extend(run.m.observer_values(&run.observers, model, state));
        run.history.rows.push(row);
        if stopped {
            return Err(RunError::Stopped(match run.root {
                false => String::new(),
                true => format!("during ADR iteration {}", rep.iterations),
            }));
        }
        let not_converged = (!rep.converged).then(|| unconverged(adr.settings.stopping, &rep));
        let free_body = self.loading.constraints.is_empty();
        // A free body's rank 0 holds the whole gathered field (ranks::root_builds_part).
        debug_assert!(!free_body || run.part.is_none());
        if free_body && run.root {
            remove_rigid_motion(model, &mut state.u);
        }
        run.say(format!("ADR: {} iterations, converged {} ({} rule), last increment {:.2e} m, relative residual {:.2e}, {:.2} s", rep.iterations, rep.converged, adr.settings.stopping.name(), rep.last_increment, rep.balance, rep.wall_s));
        let summary = Summary {
            steps: rep.iterations,
            converged: Some(rep.converged),
            details: SolverDetails {
                iterations: Some(rep.iterations),
                last_increment_m: Some(rep.last_increment),
                relative_residual: Some(rep.balance),
                solve_wall_s: Some(rep.wall_s),
                rigid_motion_removed: Some(free_body),
                ..Default::default()
            },
            ..Summary::new(run.case, &run.model, run.initial_bonds)
        };
        Ok((summary, not_converged))
    }
}

/// What a relaxation that hit its iteration cap says: where it got to, and the fix.
pub(super) fn unconverged(stopping: Stopping, rep: &crate::solver::adr::AdrReport) -> String {
    let reached = match stopping {
        Stopping::Relative(t) => format!(
            "an out-of-balance force of {:.3e} of the loads and reactions (tolerance {t:.1e})",
            rep.balance
        ),
        Stopping::Increment(t) => format!(
            "a largest increment of {:.3e} m (tolerance {t:.1e} m)",
            rep.last_increment
        ),
    };
    format!(
        "ADR stopped at its cap of {} iterations with {reached}; raise solver.max_iterations, or use solver.type = \"static\"",
        rep.iterations
    )
}
