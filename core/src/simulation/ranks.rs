//! What the run driver does differently on several ranks (crate::distributed): the
//! checks at start, the per-step reductions, and the gathers on rank 0 before
//! anything is observed or written. On one process every function here is the plain
//! computation.

use super::RunError;
use crate::case::CaseSpec;
use crate::coupling::Model;
use crate::distributed::{ops, Part};
use crate::error::InputError;
use crate::observe::{
    damping_power, damping_power_of, external_power, external_power_sum, free_speed_sums,
    internal_power, internal_power_sums,
};
use crate::solver::{Explicit, State};

/// This process's part when the run spans several ranks, after checking that the
/// case can run distributed; the model then sweeps only its part. `None` on one
/// process.
pub(super) fn part_for<const D: usize>(
    case: &CaseSpec,
    model: &mut Model<D>,
    pencils: usize,
) -> Result<Option<Part>, RunError> {
    let Some((rank, ranks)) = crate::distributed::world() else {
        return Ok(None);
    };
    if ranks == 1 {
        return Ok(None);
    }
    let (adaptive, graded, lps) = (
        case.adaptive.is_some(),
        model.graded.is_some(),
        model.lps.is_some(),
    );
    if let Some(e) = crate::distributed::unsupported(adaptive, graded, lps, ranks) {
        return Err(e.into());
    }
    let refuse = |key: &str, what: &str, fix: &str| -> Result<Option<Part>, RunError> {
        Err(InputError::new(
            key,
            format!("{what} is not available on {ranks} ranks yet"),
            fix,
        )
        .into())
    };
    // A body that fills less than a third of its lattice relaxes over its node list,
    // whose sums run in list order: on several ranks they would be summed in another
    // order, and the relaxation would stop elsewhere.
    if relaxes(case) && crate::solver::adr::is_sparse(model) {
        return refuse(
            "geometry.body",
            "ADR on a body that fills less than a third of its bounding lattice (it relaxes over its node list)",
            "run it on one process, or use solver.type = \"explicit\" or \"static\" (Krylov) on several ranks",
        );
    }
    Ok(Some(model.split(rank, ranks, pencils.max(1))?))
}

/// What a pencil split (`--pencils`) runs for now: 3D explicit dynamics (the ADR and
/// Krylov drivers' chunk trees follow contiguous slot ranges).
fn check_pencils(case: &CaseSpec, ranks: usize) -> Result<(), RunError> {
    let dim = case.dim();
    let refuse = |key: &str, what: String, fix: &str| Err(InputError::new(key, what, fix).into());
    if dim != 3 {
        return refuse(
            "--pencils",
            format!("a pencil split cuts 3D lattices, and this case is {dim}D"),
            "leave out --pencils: a 2D lattice splits in slabs",
        );
    }
    if case.solver.kind != "explicit" {
        return refuse(
            "--pencils",
            format!(
                "solver `{}` does not run in pencils yet on {ranks} ranks",
                case.solver.kind
            ),
            "leave out --pencils (slabs), or use solver.type = \"explicit\"",
        );
    }
    Ok(())
}

/// Whether the case relaxes by ADR: a single relaxation, or ADR load steps.
fn relaxes(case: &CaseSpec) -> bool {
    case.solver.kind == "adr"
        || (case.solver.kind == "quasi-static" && case.solver.mode.as_deref() != Some("implicit"))
}

/// Whether the ranks other than 0 build only their part of `case`'s model: in an
/// explicit, ADR or quasi-static (ADR load steps) run that can run distributed. Rank 0
/// builds the whole model, because it gathers the fields for the history rows and the
/// outputs; Krylov statics read the whole model on every rank (the multigrid's coarse
/// levels run whole).
pub(super) fn builds_parts(case: &CaseSpec) -> bool {
    let plain = case.adaptive.is_none()
        && !case.fem.coarsen
        && case.model.formulation != crate::material::Formulation::Lps;
    plain && (case.solver.kind == "explicit" || relaxes(case))
}

/// What the start of a run on several ranks says of the split: the slab, each rank's
/// share of the lattice's slots and of its halos (its memory follows them,
/// docs/distributed.md "Memory per rank"), and rank 0's halo bytes a step.
pub(super) fn split_line(p: &Part, slots: usize, dim: usize) -> String {
    let per_rank = |f: &dyn Fn(usize) -> usize| {
        (0..p.dec.ranks)
            .map(|r| format!("{:.3}", f(r) as f64 / slots as f64))
            .collect::<Vec<_>>()
            .join("/")
    };
    let layout = match &p.dec.pencils {
        None => format!("slabs of {} slots", p.dec.slab),
        Some(c) => format!(
            "pencils {}x{} (blocks of slabs of {} slots, each plane's rows cut in {})",
            p.dec.ranks / c.pieces(),
            c.pieces(),
            p.dec.slab,
            c.pieces()
        ),
    };
    format!(
        "pdfem: {} ranks, {layout}; per rank, owned share {} and halo share {} of the slots; rank 0 receives {} halo bytes a step",
        p.dec.ranks,
        per_rank(&|r| p.dec.owned_runs(r).iter().map(|o| o.len()).sum()),
        per_rank(&|r| p.dec.halo_slots(r)),
        p.dec.halo_bytes(0, dim)
    )
}

/// Whether rank 0 builds only its part too: in explicit runs, ADR load steps and a
/// single ADR relaxation, whose history rows and outputs are measured over the ranks
/// (simulation::measure). A relaxation of a free body (no prescribed component) is
/// the exception: its rigid motion is removed at the end by a least-squares fit summed
/// over every node in slot order, which rank 0 runs on the gathered field, so rank 0
/// holds the whole model there.
pub(super) fn root_builds_part(case: &CaseSpec) -> bool {
    let kind = case.solver.kind.as_str();
    builds_parts(case)
        && (matches!(kind, "explicit" | "quasi-static") || (kind == "adr" && !case.bcs.is_empty()))
}

/// `Some((rank, ranks))` where this process builds only its part of the model
/// ([`builds_parts`]; on rank 0 where [`root_builds_part`]).
pub(super) fn part_build(case: &CaseSpec, pencils: usize) -> Option<(usize, usize, usize)> {
    let (rank, ranks) = crate::distributed::world()?;
    let mine = rank > 0 || root_builds_part(case);
    let pieces = pencils.max(1);
    (ranks > 1 && builds_parts(case) && mine).then_some((rank, ranks, pieces))
}

/// The first error over the ranks (in rank order), on every rank: a rank that builds
/// only its part finds some errors that no other rank sees (a pre-crack through an FEM
/// region it holds, say), and rank 0 prints it. `None` when no rank has one.
/// Collective.
pub(super) fn first_error(ranks: usize, mine: Option<&InputError>) -> Option<InputError> {
    let text = mine.map_or(String::new(), |e| {
        [e.key.as_str(), &e.problem, &e.hint].join("\u{0}")
    });
    let lens = ops::gather_vec(&[text.len() as f64], &vec![1; ranks]);
    let counts: Vec<usize> = lens.iter().map(|&l| l as usize).collect();
    let bytes: Vec<f64> = text.bytes().map(f64::from).collect();
    let all = ops::gather_vec(&bytes, &counts);
    let r = counts.iter().position(|&n| n > 0)?;
    let at: usize = counts[..r].iter().sum();
    let raw: Vec<u8> = all[at..at + counts[r]].iter().map(|&b| b as u8).collect();
    let text = String::from_utf8_lossy(&raw).into_owned();
    let mut f = text.split('\u{0}');
    let (key, problem, hint) = (f.next(), f.next(), f.next());
    Some(InputError::new(
        key.unwrap_or("case"),
        problem.unwrap_or_default(),
        hint.unwrap_or_default(),
    ))
}

/// `done` on every rank once all ranks have tried (a checkpoint that one rank cannot
/// read stops every rank with its message, instead of leaving the others waiting in the
/// next exchange). Collective on several ranks.
pub(super) fn agreed(done: Result<(), RunError>) -> Result<(), RunError> {
    let Some((_, ranks)) = crate::distributed::world().filter(|w| w.1 > 1) else {
        return done;
    };
    let mine = done
        .as_ref()
        .err()
        .map(|e| InputError::new("checkpoint", e.to_string(), ""));
    match first_error(ranks, mine.as_ref()) {
        None => Ok(()),
        Some(e) => done.and(Err(RunError::Checkpoint(e.problem))),
    }
}

/// Refuses a pre-crack that cut no bond on any rank: each part sees only its slots'.
/// Collective.
pub(super) fn check_pre_cracks<const D: usize>(model: &Model<D>) -> Result<(), InputError> {
    let mut cuts: Vec<f64> = model.pre_crack_cuts.iter().map(|&c| c as f64).collect();
    ops::all_max(&mut cuts);
    match cuts.iter().position(|&c| c == 0.0) {
        None => Ok(()),
        Some(n) => Err(InputError::new(
            format!("crack[{n}]"),
            "the pre-crack cuts no bond: it lies outside the body or between no two nodes",
            "check its coordinates against the body (m)",
        )),
    }
}

/// Gives every rank the whole model's stable time step: the minimum over the ranks
/// of their own nodes' steps (a part does not know the stiffest node outside it; the
/// minimum of the parts' is the whole model's, tests/parts.rs). Collective.
pub(super) fn share_stable_step<const D: usize>(
    model: &mut Model<D>,
    (rank, ranks): (usize, usize),
    pencils: usize,
) -> Result<(), InputError> {
    let dec = model.decomposition(ranks, pencils.max(1))?;
    let mut v = [f64::NEG_INFINITY; 2];
    for run in dec.owned_runs(rank) {
        let ts = model.stable_time_step_in(run);
        v = [v[0].max(-ts.pd), v[1].max(-ts.fem)];
    }
    ops::all_max(&mut v);
    model.stable_step = Some(crate::coupling::TimeStepReport {
        pd: -v[0],
        fem: -v[1],
    });
    Ok(())
}

/// The solver families that run on several ranks; the others are refused at start
/// with the way out.
pub(super) fn check_solver(case: &CaseSpec, pencils: usize) -> Result<(), RunError> {
    let Some((_, ranks)) = crate::distributed::world() else {
        return Ok(());
    };
    if ranks > 1 && pencils > 1 {
        check_pencils(case, ranks)?;
    }
    let kind = case.solver.kind.as_str();
    let implicit = case.solver.mode.as_deref() == Some("implicit");
    if ranks > 1 && kind == "quasi-static" && !implicit && case.solver.linear == Some(true) {
        return Err(InputError::new(
            "solver.linear",
            format!("linearised ADR load steps are not available on {ranks} ranks yet: their breaking sweep runs on one process"),
            "leave `linear` out (ADR on the nonlinear bond forces is distributed), or run on one process",
        )
        .into());
    }
    if ranks == 1 || matches!(kind, "explicit" | "adr") || (kind == "quasi-static" && !implicit) {
        return Ok(());
    }
    if kind == "static" {
        // Krylov is distributed, the sparse factorisation is not.
        if case.solver.method.as_deref() == Some("direct") {
            return Err(InputError::new(
                "solver.method",
                format!("static method direct is not available on {ranks} ranks"),
                "use method = \"krylov\" (or \"auto\", which picks it on several ranks)",
            )
            .into());
        }
        return Ok(());
    }
    if implicit {
        return Err(InputError::new(
            "solver.mode",
            format!("implicit load steps are not available on {ranks} ranks yet"),
            "use mode = \"stepped\" or \"per-iteration\" (ADR, distributed), or run on one process",
        )
        .into());
    }
    let fix = "use solver.type = \"static\" (Krylov), \"adr\", \"explicit\" or \"quasi-static\" on several ranks, or run on one process";
    Err(InputError::new(
        "solver.type",
        format!("solver `{kind}` is not available on {ranks} ranks yet"),
        fix,
    )
    .into())
}

/// The three powers of the explicit energy ledger (W): external, internal, damping,
/// and whether any rank raised `flags` (0: a stop was asked for, 1: a non-finite
/// velocity). One collective of the exact sums (the rows' powers, the supports' and
/// loads' power, the free speeds) and the flags, a few hundred doubles whatever the
/// size of the grips; the sums are the one-process ones to the bit, in slabs or
/// pencils.
pub(super) fn powers<const D: usize>(
    solver: &Explicit<D>,
    model: &Model<D>,
    s: &State<D>,
    part: Option<&Part>,
    flags: [bool; 2],
) -> ([f64; 3], [bool; 2]) {
    if part.is_none() {
        let power = [
            external_power(solver, model, s),
            internal_power(model, s),
            damping_power(solver, model, s),
        ];
        return (power, flags);
    };
    // A rank's lists of prescribed and loaded nodes are its own nodes' (run_explicit),
    // so every term below is summed by exactly one rank, and exactly.
    let mut sums = vec![
        internal_power_sums(model, s, part),
        external_power_sum(solver, s),
    ];
    if solver.damping != 0.0 {
        sums.push(free_speed_sums(solver, model, s, part));
    }
    let mut extra: Vec<f64> = flags.map(|f| f as u8 as f64).to_vec();
    crate::distributed::reduce_exact(part, &mut sums, &mut extra);
    let any = [extra[0] != 0.0, extra[1] != 0.0];
    let int = -sums[0].value();
    let ext = sums[1].value();
    let damp = match solver.damping != 0.0 {
        true => damping_power_of(solver, model, sums[2].value()),
        false => 0.0,
    };
    ([ext, int, damp], any)
}

/// Whether slot `i` lies in one of `runs` (ascending, disjoint).
pub(super) fn in_runs(runs: &[std::ops::Range<usize>], i: usize) -> bool {
    let k = runs.partition_point(|r| r.end <= i);
    k < runs.len() && runs[k].contains(&i)
}

/// Brings every rank's own nodes (displacements, velocities, internal forces, bond
/// bits) to rank 0, which then holds the whole state as one process would.
pub(super) fn gather<const D: usize>(part: Option<&Part>, model: &mut Model<D>, s: &mut State<D>) {
    let Some(p) = part else { return };
    let mut planes: Vec<&mut [f64]> =
        s.u.iter_mut()
            .chain(s.v.iter_mut())
            .chain(s.f_int.iter_mut())
            .map(|v| v.as_mut_slice())
            .collect();
    ops::gather_f64(p, &mut planes);
    let slots = model.slots();
    let mut words: Vec<&mut [u64]> = model.bonds.state.words.chunks_mut(slots).collect();
    ops::gather_u64(p, &mut words);
}

/// Whether rank 0 says so: every rank gets rank 0's `flag`.
pub(super) fn from_root(part: Option<&Part>, flag: bool) -> bool {
    if part.is_none() {
        return flag;
    }
    let mut v = [if part.is_some_and(|p| p.is_root()) && flag {
        1.0
    } else {
        0.0
    }];
    ops::all_max(&mut v);
    v[0] != 0.0
}

/// How a run ended, as a rank other than 0 reports it.
pub(super) enum Ending {
    Done,
    /// Stopped by a signal at this step, checkpoint written.
    Interrupted(u64),
    NotConverged,
    Unstable(crate::solver::StepError),
}

/// A rank other than 0 at the end of a run: rank 0 writes every output and prints the
/// messages; the others return the same outcome, with no message of their own (main
/// gives every rank rank 0's exit code).
pub(super) fn follower_end<const D: usize>(
    (case, model, bonds0): (&CaseSpec, &Model<D>, u64),
    history: crate::io::Table,
    out: &std::path::Path,
    ending: Ending,
) -> Result<super::RunResult, RunError> {
    match ending {
        Ending::Done => Ok(super::RunResult {
            summary: super::summary::Summary::new(case, model, bonds0),
            history,
            nodes: Default::default(),
        }),
        Ending::Interrupted(step) => Err(RunError::Interrupted(out.to_path_buf(), step)),
        Ending::NotConverged => Err(RunError::NotConverged(out.to_path_buf(), String::new())),
        Ending::Unstable(e) => Err(RunError::Unstable(e)),
    }
}
