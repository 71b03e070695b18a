//! Linear statics (direct or Krylov) and adaptive dynamic relaxation: one solve.

use super::measure::Measure;
use super::outputs::{
    exact_field, history_columns, observer_values, reaction_peaks, write_summary, write_tables,
    Snapshots,
};
use super::ranks::{follower_end, Ending};
use super::summary::{SolverDetails, Summary};
use super::RunResult;
use super::{setup_checked, Checked};
use super::{RunError, RunOptions};
use crate::case::build::Setup;
use crate::case::CaseSpec;
use crate::io::Table;
use crate::solver::State;
use std::time::Instant;

pub(super) fn run_static<const D: usize>(
    case: &CaseSpec,
    opts: &RunOptions,
) -> Result<RunResult, RunError> {
    use crate::solver::adr::{Adr, AdrSettings};
    use crate::solver::statics::{remove_rigid_motion, Method, StaticSolver};
    let t0 = Instant::now();
    let Checked {
        setup:
            Setup {
                mut model,
                loading,
                observers,
                ..
            },
        ..
    } = setup_checked::<D>(case)?;
    std::fs::create_dir_all(&opts.out).map_err(|e| RunError::Io(opts.out.clone(), e))?;
    let quiet = opts.quiet || crate::distributed::world().is_some_and(|w| w.0 > 0);
    let say = |msg: String| {
        if !quiet {
            eprintln!("{msg}");
        }
    };
    // On several ranks: Krylov statics solve for each rank's own unknowns; ADR relaxes
    // each rank's own slabs.
    let part = super::ranks::part_for(case, &mut model)?;
    // Where every rank holds only its part (a relaxation of a held body), the row and
    // the outputs are measured over the ranks; otherwise rank 0 gathers the state.
    let split = part
        .as_ref()
        .filter(|_| super::ranks::root_builds_part(case));
    let m = Measure::new(&model, split, &observers);
    let bonds0 = m.intact(&model);
    let (pd, fem) = model.counts();
    say(format!("pdfem: {} — {D}D {}, {pd} PD points, {fem} FEM nodes, {bonds0} bonds, {} elements; solver {}", case.name, model.setting.name(), m.element_count, case.solver.kind));
    let mut state = State::<D>::at_rest(model.slots());
    let mut summary;
    let mut not_converged = None;
    // One row per reported ADR iteration, the last at equilibrium; a static solve has
    // only that one. Observer columns hold values at equilibrium (NaN before it).
    let mut columns: Vec<String> = vec![
        "iteration".into(),
        "max_increment_m".into(),
        "relative_residual".into(),
    ];
    columns.extend(history_columns(&observers, D).into_iter().skip(7));
    let n_obs = columns.len() - 3;
    let mut history = Table::new(columns);
    if case.solver.kind == "static" {
        let method = match case.solver.method.as_deref().unwrap_or("auto") {
            "direct" => Method::Direct,
            "krylov" => Method::Krylov,
            "auto" => Method::Auto,
            m => {
                return Err(crate::InputError::new(
                    "solver.method",
                    format!("unknown method `{m}`"),
                    "use \"direct\", \"krylov\" or \"auto\"",
                )
                .into())
            }
        };
        // 1e-12: the field then lies within 1e-10 of the direct solve on the coupled hole
        // plate (tests/faults.rs); at 1e-10 it was 3.5e-9 off (the error is about 35
        // times the residual there), for three more iterations.
        let tol = case.solver.tolerance.unwrap_or(1e-12);
        let sol = StaticSolver::new_on(&model, &loading, method, tol, part.as_ref())
            .and_then(|mut s| s.solve(&model))
            .map_err(|e| {
                if e.0.starts_with(crate::solver::statics::INTERRUPTED) {
                    RunError::Stopped(
                        e.0.trim_start_matches(crate::solver::statics::INTERRUPTED)
                            .trim()
                            .to_string(),
                    )
                } else {
                    RunError::Input(crate::InputError::new("solver", e.0, ""))
                }
            })?;
        state.u = sol.u;
        model.linear_force(&state.u, &mut state.f_int);
        super::ranks::gather(part.as_ref(), &mut model, &mut state);
        if let Some(p) = &part {
            if !p.is_root() {
                let whose = (case, &model, bonds0);
                return follower_end(whose, history, &opts.out, Ending::Done);
            }
            if sol.rigid_modes_removed {
                remove_rigid_motion(&model, &mut state.u);
            }
        }
        let mut row = vec![sol.iterations as f64, f64::NAN, sol.relative_residual];
        row.extend(observer_values(&observers, &model, &state));
        history.rows.push(row);
        say(format!(
            "{:?} solve: {} unknowns, {} iterations, relative residual {:.2e}, {:.3} s",
            sol.method, sol.unknowns, sol.iterations, sol.relative_residual, sol.wall_s
        ));
        summary = Summary {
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
            ..Summary::new(case, &model, bonds0)
        };
    } else {
        let settings = AdrSettings {
            increment_tolerance: case.solver.tolerance.unwrap_or(1e-10),
            residual_tolerance: case.solver.residual_tolerance,
            max_iterations: case.solver.max_iterations.unwrap_or(1_000_000),
            linear: case.solver.linear.unwrap_or(true),
            stop_on_signal: true,
        };
        let mut adr = Adr::new(&model, &loading, settings);
        adr.part = part.clone();
        let every = case.output.history_every.unwrap_or(100).max(1);
        let mut last = Instant::now();
        let rep = adr.relax(&mut model, &loading, 1.0, &mut state, every, |it, inc, res| {
            let mut row = vec![it as f64, inc, res];
            row.extend(std::iter::repeat_n(f64::NAN, n_obs));
            history.rows.push(row);
            if !quiet && last.elapsed().as_secs_f64() > 2.0 {
                last = Instant::now();
                eprintln!("ADR iteration {it}: max increment {inc:.3e} m, relative residual {res:.3e}");
            }
        });
        if adr.settings.linear {
            // ADR's last forces lag one increment behind its last displacement.
            model.linear_force(&state.u, &mut state.f_int);
        }
        if split.is_none() {
            super::ranks::gather(part.as_ref(), &mut model, &mut state);
        }
        let follower = part.as_ref().is_some_and(|p| !p.is_root());
        let stopped =
            !rep.converged && !crate::distributed::ops::agree(!crate::signal::requested());
        if follower && split.is_none() {
            let ending = match rep.converged {
                true => Ending::Done,
                false if stopped => Ending::Stopped,
                false => Ending::NotConverged,
            };
            let whose = (case, &model, bonds0);
            return follower_end(whose, history, &opts.out, ending);
        }
        let mut row = vec![
            rep.iterations as f64,
            rep.last_increment,
            rep.relative_residual,
        ];
        row.extend(m.observer_values(&observers, &model, &state));
        history.rows.push(row);
        if stopped {
            return Err(RunError::Stopped(match follower {
                true => String::new(),
                false => format!("during ADR iteration {}", rep.iterations),
            }));
        }
        not_converged = (!rep.converged).then(|| {
            format!(
                "ADR stopped at its cap of {} iterations with a largest increment of {:.3e} m (tolerance {:.1e} m); raise solver.max_iterations, or use solver.type = \"static\"",
                rep.iterations, rep.last_increment, adr.settings.increment_tolerance
            )
        });
        let free_body = loading.constraints.is_empty();
        // A free body's rank 0 holds the whole gathered field (ranks::root_builds_part).
        debug_assert!(!free_body || split.is_none());
        if free_body {
            remove_rigid_motion(&model, &mut state.u);
        }
        say(format!("ADR: {} iterations, converged {}, last increment {:.2e} m, relative residual {:.2e}, {:.2} s", rep.iterations, rep.converged, rep.last_increment, rep.relative_residual, rep.wall_s));
        summary = Summary {
            steps: rep.iterations,
            converged: Some(rep.converged),
            details: SolverDetails {
                iterations: Some(rep.iterations),
                last_increment_m: Some(rep.last_increment),
                relative_residual: Some(rep.relative_residual),
                solve_wall_s: Some(rep.wall_s),
                rigid_motion_removed: Some(free_body),
                ..Default::default()
            },
            ..Summary::new(case, &model, bonds0)
        };
    }
    // Measured over the ranks where each holds its part; the followers stop here.
    let reference = m.reference_errors(case, &model, &state.u)?;
    let end = match split {
        None => None,
        Some(p) => {
            Snapshots::new(&opts.out)?.write_ranked(&model, &mut state, Some(p))?;
            let watch = super::crack_watch::CrackWatch::spread(case, &model, p);
            let end = m.end((&model, &state, bonds0), (&watch, &history), &opts.out)?;
            if !p.is_root() {
                let ending = match not_converged {
                    Some(_) => Ending::NotConverged,
                    None => Ending::Done,
                };
                return follower_end((case, &model, bonds0), history, &opts.out, ending);
            }
            Some(end)
        }
    };
    summary.reference = reference;
    summary.observers = Some(reaction_peaks(&observers, &history, D));
    let exact = exact_field::<D>(case, &model)?;
    let io = |e| RunError::Io(opts.out.clone(), e);
    summary.pictures = match &end {
        None => {
            crate::io::pictures::fields(&opts.out, &case.name, &model, &state.u, exact.as_deref())
                .map_err(io)?
        }
        Some(end) => {
            let at = |i: usize| end.picture_at::<D>(i);
            crate::io::pictures::fields_at(&opts.out, &case.name, &model, &at, exact.as_deref())
                .map_err(io)?
        }
    };
    let total: [f64; D] = std::array::from_fn(|d| {
        loading
            .loads
            .iter()
            .flat_map(|l| l.forces.iter().map(move |f| f.1[d]))
            .filter(|f| *f > 0.0)
            .sum()
    });
    summary.details.applied_load_positive_n = Some(total.to_vec());
    let wall = t0.elapsed().as_secs_f64();
    summary.wall_s = wall;
    let nodes = match &end {
        None => {
            let nodes = write_tables(opts, &model, &state, &history)?;
            Snapshots::new(&opts.out)?.write(&model, &state)?;
            nodes
        }
        Some(end) => {
            end.count_into(&mut summary, &m);
            end.write_tables(opts, (&model, &state), &history)?
        }
    };
    write_summary(opts, &summary, wall)?;
    match not_converged {
        Some(m) => Err(RunError::NotConverged(opts.out.clone(), m)),
        None => Ok(RunResult {
            summary,
            history,
            nodes,
        }),
    }
}
