//! The run loop: setup → solve → observe → write. One entry point, [`run`], dispatches
//! on the case's dimension once, at the top; everything below is generic over `D`.

use crate::case::build::{setup, Observer, Setup};
use crate::case::Case;
use crate::coupling::{Model, NodeKind};
use crate::io::json::Json;
use crate::io::{write_atomic, Table};
use crate::observe::{elastic_energy, external_power, kinetic_energy, reaction, WorkMeter};
use crate::solver::{Explicit, State};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// How to run.
#[derive(Clone, Debug, Default)]
pub struct RunOptions {
    /// Output folder (created if missing).
    pub out: PathBuf,
    /// No progress output.
    pub quiet: bool,
    /// When to write checkpoints (explicit runs).
    pub checkpoint: Option<Checkpointing>,
    /// The case text (after overrides): saved as `DIR/case.toml` and hashed into
    /// checkpoints. Empty: not saved, and checkpoints carry the hash of "".
    pub case_text: String,
    /// Continue from `DIR/checkpoint.bin`.
    pub resume: bool,
    /// Stop as if interrupted after this many steps (tests of the interruption path).
    pub stop_after: Option<u64>,
}

/// When an explicit run writes its checkpoint.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Checkpointing {
    /// Every this many steps.
    Steps(u64),
    /// Every this many seconds of wall time.
    Seconds(f64),
}

/// Why a run stopped early.
#[derive(Debug)]
pub enum RunError {
    /// Bad input, found before any work was done.
    Input(crate::InputError),
    /// The run went unstable; outputs up to the last good step were written.
    Unstable(crate::solver::StepError),
    /// An output could not be written.
    Io(PathBuf, std::io::Error),
    /// Stopped by a signal (or `stop_after`) after writing a checkpoint to the folder.
    Interrupted(PathBuf, u64),
    /// A checkpoint could not be used.
    Checkpoint(String),
}

impl std::fmt::Display for RunError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RunError::Input(e) => write!(f, "{e}"),
            RunError::Unstable(e) => write!(f, "run stopped: {e}"),
            RunError::Io(p, e) => write!(f, "cannot write {}: {e}", p.display()),
            RunError::Interrupted(p, step) => write!(
                f,
                "interrupted at step {step}; checkpoint and outputs so far written to {}\n  resume with: pdfem resume {}",
                p.display(),
                p.display()
            ),
            RunError::Checkpoint(m) => write!(f, "cannot resume: {m}"),
        }
    }
}

impl std::error::Error for RunError {}

impl From<crate::InputError> for RunError {
    fn from(e: crate::InputError) -> Self {
        RunError::Input(e)
    }
}

/// Runs a case and writes its outputs; returns the summary.
pub fn run(case: &Case, opts: &RunOptions) -> Result<Json, RunError> {
    match case.dim() {
        1 => run_dim::<1>(case, opts),
        2 => run_dim::<2>(case, opts),
        3 => run_dim::<3>(case, opts),
        _ => Err(crate::InputError::new(
            "model.setting",
            format!("unknown setting `{}`", case.model.setting),
            "use one of \"1d\", \"plane-stress\", \"plane-strain\", \"3d\"",
        )
        .into()),
    }
}

/// What `pdfem check` prints: the model's size and cost, without running it.
pub fn check(case: &Case) -> Result<Json, crate::InputError> {
    match case.dim() {
        1 => check_dim::<1>(case),
        2 => check_dim::<2>(case),
        3 => check_dim::<3>(case),
        _ => Err(crate::InputError::new(
            "model.setting",
            format!("unknown setting `{}`", case.model.setting),
            "use one of \"1d\", \"plane-stress\", \"plane-strain\", \"3d\"",
        )),
    }
}

/// Bond evaluations per second assumed for run-time estimates: the 2D two-thread median
/// of docs/performance.md (7e8) rounded down, since small models and 3D run slower.
const ESTIMATE_BOND_EVALS_PER_S: f64 = 5.0e8;

fn plan<const D: usize>(case: &Case, model: &Model<D>) -> Result<(f64, u64), crate::InputError> {
    let limit = model.stable_time_step().limit();
    let s = &case.solver;
    match s.kind.as_str() {
        "explicit" => {}
        "static" | "adr" | "quasi-static" => return Ok((0.0, 0)),
        other => {
            return Err(crate::InputError::new(
                "solver.type",
                format!("unknown solver `{other}`"),
                "use \"explicit\", \"static\" (direct or Krylov linear statics), \"adr\" (adaptive dynamic relaxation) or \"quasi-static\" (fracture under slowly growing displacements)",
            ))
        }
    }
    if !(s.safety > 0.0 && s.safety <= 1.0) {
        return Err(crate::InputError::new(
            "solver.safety",
            "must lie in (0, 1]",
            "0.8 is the usual choice",
        ));
    }
    let dt = s.dt.unwrap_or(s.safety * limit);
    if !(dt > 0.0) {
        return Err(crate::InputError::new(
            "solver.dt",
            "must be > 0 (s)",
            "leave it out to use 0.8 x the stable step",
        ));
    }
    let steps = match (s.steps, s.end_time) {
        (Some(n), None) => n,
        (None, Some(t)) => (t / dt).ceil() as u64,
        (Some(_), Some(_)) => {
            return Err(crate::InputError::new(
                "solver.steps",
                "give `steps` or `end_time`, not both",
                "",
            ))
        }
        (None, None) => {
            return Err(crate::InputError::new(
                "solver.steps",
                "an explicit run needs `steps` or `end_time`",
                "e.g. steps = 2000",
            ))
        }
    };
    Ok((dt, steps))
}

/// The model's counts and constants; `bonds` is the number of intact (node, offset)
/// bonds at the start, pre-cracks cut.
fn model_summary<const D: usize>(case: &Case, model: &Model<D>, bonds: u64) -> Json {
    let (pd, fem) = model.counts();
    let ts = model.stable_time_step();
    Json::obj()
        .with("case", case.name.as_str())
        .with("dimension", D)
        .with("setting", model.setting.name())
        .with("kernel", model.kernel.name())
        .with("nodes", pd + fem)
        .with("pd_points", pd)
        .with("fem_nodes", fem)
        .with("bonds", bonds)
        .with("elements", model.fem.count)
        .with("micromodulus_c0", model.c0)
        .with(
            "calibration_factors",
            Json::Arr(model.calibration.iter().map(|&f| Json::Num(f)).collect()),
        )
        .with("critical_stretch", model.critical_stretch)
        .with("stable_time_step_pd_s", ts.pd)
        .with("stable_time_step_fem_s", ts.fem)
}

/// Bytes the explicit solver holds per slot: u, v, f (and f_ext with loads), bond
/// words, critical stretch, kind and no-fail flags.
fn memory_bytes<const D: usize>(model: &Model<D>, loads: bool) -> usize {
    let slots = model.slots();
    let vectors = if loads { 4 } else { 3 };
    slots * (vectors * D * 8 + 8 + 2) + model.bonds.state.bytes()
}

fn check_dim<const D: usize>(case: &Case) -> Result<Json, crate::InputError> {
    let su: Setup<D> = setup(case)?;
    let (dt, steps) = plan(case, &su.model)?;
    let evals = su.model.bonds.state.count_intact() as f64 * steps as f64;
    let mut j = model_summary(case, &su.model, su.model.bonds.state.count_intact())
        .with("time_step_s", dt)
        .with("steps", steps)
        .with(
            "memory_mib",
            memory_bytes(&su.model, su.loading.has_loads()) as f64 / 1048576.0,
        )
        .with("estimated_run_s", evals / ESTIMATE_BOND_EVALS_PER_S);
    let names: Vec<Json> = su
        .sets
        .iter()
        .map(|(k, v)| Json::Str(format!("{k} ({} nodes)", v.len())))
        .collect();
    j.set("node_sets", Json::Arr(names));
    Ok(j)
}

fn write(path: &Path, bytes: &[u8]) -> Result<(), RunError> {
    write_atomic(path, bytes).map_err(|e| RunError::Io(path.to_path_buf(), e))
}

const AXES: [&str; 3] = ["x", "y", "z"];

fn history_columns(observers: &[Observer], dim: usize) -> Vec<String> {
    let mut c: Vec<String> = [
        "step",
        "time_s",
        "kinetic_J",
        "elastic_J",
        "external_work_J",
        "broken_bonds",
        "max_damage",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    for o in observers {
        match o {
            Observer::Reaction { name, .. } => {
                c.extend((0..dim).map(|d| format!("{name}_f{}_N", AXES[d])));
                c.extend((0..dim).map(|d| format!("{name}_u{}_m", AXES[d])));
            }
            Observer::Probe { name, .. } => {
                c.extend((0..dim).map(|d| format!("{name}_u{}_m", AXES[d])))
            }
        }
    }
    c
}

/// The history columns of the observers at state `s`: per reaction observer the
/// reaction (N) and the set's mean displacement (m) per axis, per probe its displacement.
fn observer_values<const D: usize>(observers: &[Observer], s: &State<D>) -> Vec<f64> {
    let mut row = Vec::new();
    for o in observers {
        match o {
            Observer::Reaction { slots, .. } => {
                row.extend(reaction(s, slots));
                row.extend(
                    (0..D).map(|d| {
                        slots.iter().map(|&i| s.u[d][i]).sum::<f64>() / slots.len() as f64
                    }),
                );
            }
            Observer::Probe { slot, .. } => row.extend((0..D).map(|d| s.u[d][*slot])),
        }
    }
    row
}

/// Writes the run's pictures and returns their names for the summary.
fn pictures<const D: usize>(
    opts: &RunOptions,
    case: &Case,
    model: &Model<D>,
    u: &[Vec<f64>; D],
    observers: &[Observer],
    history: &Table,
) -> Result<Json, RunError> {
    let io = |e| RunError::Io(opts.out.clone(), e);
    let mut names =
        crate::io::pictures::fields(&opts.out, &case.name, model, u, None).map_err(io)?;
    let series = load_displacement_series(observers, history);
    if !series.is_empty() {
        crate::io::pictures::load_displacement(&opts.out, &case.name, series).map_err(io)?;
        names.push("load_displacement.png".into());
    }
    Ok(Json::Arr(names.into_iter().map(Json::Str).collect()))
}

/// Per reaction observer: (|reaction| along the axis of its largest peak, mean
/// displacement of its set along that axis) over the history.
fn load_displacement_series(
    observers: &[Observer],
    history: &Table,
) -> Vec<(String, Vec<(f64, f64)>)> {
    let mut out = Vec::new();
    for o in observers {
        let Observer::Reaction { name, .. } = o else {
            continue;
        };
        let mut best: Option<(f64, Vec<(f64, f64)>)> = None;
        for a in AXES {
            let (Some(f), Some(u)) = (
                history.column(&format!("{name}_f{a}_N")),
                history.column(&format!("{name}_u{a}_m")),
            ) else {
                continue;
            };
            let peak = f.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            if best.as_ref().is_none_or(|b| peak > b.0) {
                best = Some((
                    peak,
                    u.iter().zip(&f).map(|(u, f)| (u.abs(), f.abs())).collect(),
                ));
            }
        }
        if let Some((_, pts)) = best {
            out.push((name.clone(), pts));
        }
    }
    out
}

/// Crack tracking for 2D runs with segment pre-cracks (observe::crack).
struct CrackWatch {
    tracker: Option<crate::observe::crack::CrackTracker>,
    nodes: Vec<usize>,
    xy: Vec<[f64; 2]>,
    centre: [f64; 2],
}

impl CrackWatch {
    fn new<const D: usize>(case: &Case, model: &Model<D>) -> Self {
        let nodes: Vec<usize> = model.nodes().collect();
        let segs: Vec<([f64; 2], [f64; 2])> =
            case.cracks.iter().filter_map(|c| c.segment()).collect();
        if D != 2 || segs.is_empty() {
            return Self {
                tracker: None,
                nodes,
                xy: Vec::new(),
                centre: [0.0; 2],
            };
        }
        let xy: Vec<[f64; 2]> = nodes
            .iter()
            .map(|&i| {
                let p = model.grid.position(i);
                [p[0], p[1]]
            })
            .collect();
        let damage = model.damage();
        let d0: Vec<f64> = nodes.iter().map(|&i| damage[i]).collect();
        let (lo, hi) = xy
            .iter()
            .fold(([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]), |(l, h), p| {
                (
                    [l[0].min(p[0]), l[1].min(p[1])],
                    [h[0].max(p[0]), h[1].max(p[1])],
                )
            });
        let centre = [0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1])];
        let tracker = crate::observe::crack::CrackTracker::new(&segs, &xy, &d0, model.grid.spacing);
        Self {
            tracker: Some(tracker),
            nodes,
            xy,
            centre,
        }
    }

    fn columns(&self) -> Vec<String> {
        let n = self.tracker.as_ref().map_or(0, |t| t.tips.len());
        (0..n)
            .flat_map(|k| [format!("tip{k}_x_m"), format!("tip{k}_y_m")])
            .collect()
    }

    fn update<const D: usize>(
        &mut self,
        model: &Model<D>,
        step: u64,
        t: f64,
        broken: u64,
    ) -> Vec<f64> {
        let Some(tr) = self.tracker.as_mut() else {
            return Vec::new();
        };
        let damage = model.damage();
        let d: Vec<f64> = self.nodes.iter().map(|&i| damage[i]).collect();
        tr.update(step, t, &self.xy, &d, broken);
        tr.tips
            .iter()
            .flat_map(|tip| tip.path.last().map_or([f64::NAN, f64::NAN], |p| p.2))
            .collect()
    }

    /// `crack.*` keys: initiation, tips with their angles, and how far the cracked set
    /// is from point symmetry about the body's centre.
    fn summary<const D: usize>(&self, model: &Model<D>) -> Option<Json> {
        let tr = self.tracker.as_ref()?;
        let damage = model.damage();
        let d: Vec<f64> = self.nodes.iter().map(|&i| damage[i]).collect();
        let mut j = Json::obj();
        let opt = |v: Option<(u64, f64)>| {
            (
                v.map_or(Json::Null, |x| Json::Num(x.0 as f64)),
                v.map_or(Json::Null, |x| Json::Num(x.1)),
            )
        };
        let (s, t) = opt(tr.initiation);
        j.set("initiation_step", s);
        j.set("initiation_time_s", t);
        let (s, t) = opt(tr.first_cracked);
        j.set("first_cracked_step", s);
        j.set("first_cracked_time_s", t);
        let tips: Vec<Json> = tr
            .tips
            .iter()
            .enumerate()
            .map(|(k, tip)| {
                let angle = tr.initiation_angle(k, &self.xy, &d);
                Json::obj()
                    .with(
                        "origin_m",
                        Json::Arr(tip.origin.iter().map(|&v| Json::Num(v)).collect()),
                    )
                    .with("initiation_angle_deg", angle.map_or(Json::Null, Json::Num))
                    .with(
                        "final_position_m",
                        tip.path.last().map_or(Json::Null, |p| {
                            Json::Arr(p.2.iter().map(|&v| Json::Num(v)).collect())
                        }),
                    )
                    .with(
                        "growth_start_step",
                        tip.path
                            .first()
                            .map_or(Json::Null, |p| Json::Num(p.0 as f64)),
                    )
            })
            .collect();
        j.set("tips", Json::Arr(tips));
        // Point symmetry: for every cracked point, the distance from its mirror image
        // through the centre to the nearest cracked point.
        let cracked: Vec<[f64; 2]> = self
            .xy
            .iter()
            .zip(&d)
            .filter(|(_, &v)| v >= tr.threshold)
            .map(|(p, _)| *p)
            .collect();
        let mut worst = 0.0f64;
        for p in &cracked {
            let m = [2.0 * self.centre[0] - p[0], 2.0 * self.centre[1] - p[1]];
            let near = cracked
                .iter()
                .map(|q| ((q[0] - m[0]).powi(2) + (q[1] - m[1]).powi(2)).sqrt())
                .fold(f64::INFINITY, f64::min);
            worst = worst.max(near);
        }
        j.set("cracked_points", cracked.len());
        j.set(
            "symmetry_max_distance_m",
            if cracked.is_empty() {
                Json::Null
            } else {
                Json::Num(worst)
            },
        );
        Some(j)
    }
}

/// The ParaView time series of a run: `DIR/vtu/step_NNNNNNNNN.vtu` and `DIR/series.pvd`.
struct Snapshots {
    dir: PathBuf,
    list: Vec<(f64, String)>,
}

impl Snapshots {
    fn new(out: &Path) -> Result<Self, RunError> {
        let dir = out.join("vtu");
        std::fs::create_dir_all(&dir).map_err(|e| RunError::Io(dir.clone(), e))?;
        Ok(Self {
            dir,
            list: Vec::new(),
        })
    }

    /// Writes one snapshot and rewrites the index, so both stay readable if the run
    /// is killed.
    fn write<const D: usize>(&mut self, model: &Model<D>, s: &State<D>) -> Result<(), RunError> {
        let name = format!("step_{:09}.vtu", s.step);
        if self
            .list
            .last()
            .is_some_and(|l| l.1 == format!("vtu/{name}"))
        {
            return Ok(());
        }
        write(
            &self.dir.join(&name),
            crate::io::vtu::vtu(model, &s.u, &s.v).as_bytes(),
        )?;
        self.list.push((s.time, format!("vtu/{name}")));
        let pvd = self
            .dir
            .parent()
            .unwrap_or(Path::new("."))
            .join("series.pvd");
        write(&pvd, crate::io::vtu::pvd(&self.list).as_bytes())
    }
}

/// `final.csv`: one row per node.
pub fn final_table<const D: usize>(model: &Model<D>, s: &State<D>) -> String {
    let damage = model.damage();
    let stretch = model.bonds.max_stretch(&s.u);
    let mut out = String::from("id");
    for a in AXES.iter().take(D) {
        out.push_str(&format!(",{a}_m"));
    }
    out.push_str(",kind");
    for a in AXES.iter().take(D) {
        out.push_str(&format!(",u{a}_m"));
    }
    out.push_str(",max_stretch,damage\n");
    for (id, i) in model.nodes().enumerate() {
        let x = model.grid.position(i);
        out.push_str(&id.to_string());
        for xd in x.iter() {
            out.push_str(&format!(",{xd:e}"));
        }
        out.push_str(if model.kind[i] == NodeKind::Fem {
            ",fem"
        } else {
            ",pd"
        });
        for d in 0..D {
            out.push_str(&format!(",{:e}", s.u[d][i]));
        }
        out.push_str(&format!(",{:e},{:e}\n", stretch[i], damage[i]));
    }
    out
}

fn run_dim<const D: usize>(case: &Case, opts: &RunOptions) -> Result<Json, RunError> {
    if !matches!(case.solver.kind.as_str(), "explicit" | "quasi-static")
        && (opts.checkpoint.is_some() || opts.resume)
    {
        return Err(crate::InputError::new(
            "solver.type",
            format!("checkpoints are written by explicit and quasi-static runs only, not `{}` (a single solve of seconds)", case.solver.kind),
            "leave out --checkpoint-every",
        )
        .into());
    }
    match case.solver.kind.as_str() {
        "static" | "adr" => run_static::<D>(case, opts),
        "quasi-static" => run_quasi_static::<D>(case, opts),
        _ => run_explicit::<D>(case, opts),
    }
}

/// The analytical displacement field of the case's reference, if any.
#[allow(clippy::type_complexity)]
pub fn exact_field<const D: usize>(
    case: &Case,
    model: &Model<D>,
) -> Result<Option<Box<dyn Fn(&[f64; D]) -> [f64; D]>>, crate::InputError> {
    let Some(r) = &case.reference else {
        return Ok(None);
    };
    if r.kind != "uniaxial-tension" {
        return Err(crate::InputError::new(
            "reference.type",
            format!("unknown reference `{}`", r.kind),
            "use \"uniaxial-tension\"",
        ));
    }
    let axis = match r.axis.as_str() {
        "x" => 0,
        "y" => 1,
        "z" => 2,
        _ => usize::MAX,
    };
    if axis >= D {
        return Err(crate::InputError::new(
            "reference.axis",
            format!("axis `{}` does not exist in {D}D", r.axis),
            "use \"x\", \"y\" or \"z\"",
        ));
    }
    let o = r.origin.clone().unwrap_or(vec![0.0; D]);
    if o.len() != D {
        return Err(crate::InputError::new(
            "reference.origin",
            format!("needs {D} coordinates"),
            "",
        ));
    }
    let (p, e, nu) = (
        r.traction,
        model.material.youngs_modulus,
        model.material.poisson_ratio,
    );
    Ok(Some(Box::new(move |x: &[f64; D]| {
        std::array::from_fn(|d| {
            if d == axis {
                p * (x[d] - o[d]) / e
            } else {
                -nu * p * (x[d] - o[d]) / e
            }
        })
    })))
}

/// Largest point-wise relative errors per axis and the norm error against the case's
/// analytical reference, if it has one.
pub fn reference_errors<const D: usize>(
    case: &Case,
    model: &Model<D>,
    u: &[Vec<f64>; D],
) -> Result<Option<Json>, crate::InputError> {
    let Some(exact) = exact_field::<D>(case, model)? else {
        return Ok(None);
    };
    let mut max_rel = [0.0f64; D];
    let mut at = vec![Json::Null; D];
    let (mut max_diff, mut max_exact) = (0.0f64, 0.0f64);
    let scale = model
        .nodes()
        .map(|i| {
            exact(&model.grid.position(i))
                .iter()
                .fold(0.0f64, |a, v| a.max(v.abs()))
        })
        .fold(0.0, f64::max);
    for i in model.nodes() {
        let x = model.grid.position(i);
        let ue = exact(&x);
        let mut d2 = 0.0;
        let mut e2 = 0.0;
        for d in 0..D {
            if ue[d].abs() > 1e-12 * scale {
                let rel = ((u[d][i] - ue[d]) / ue[d]).abs();
                if rel > max_rel[d] {
                    max_rel[d] = rel;
                    at[d] = Json::Arr(x.iter().map(|&c| Json::Num(c)).collect());
                }
            }
            d2 += (u[d][i] - ue[d]).powi(2);
            e2 += ue[d] * ue[d];
        }
        max_diff = max_diff.max(d2.sqrt());
        max_exact = max_exact.max(e2.sqrt());
    }
    let mut j = Json::obj().with("type", "uniaxial-tension");
    for d in 0..D {
        j.set(&format!("max_rel_error_{}", AXES[d]), max_rel[d]);
        j.set(&format!("max_rel_error_{}_at_m", AXES[d]), at[d].clone());
    }
    j.set("max_norm_error", max_diff / max_exact);
    Ok(Some(j))
}

fn run_static<const D: usize>(case: &Case, opts: &RunOptions) -> Result<Json, RunError> {
    use crate::solver::adr::{Adr, AdrSettings};
    use crate::solver::statics::{remove_rigid_motion, solve, Method};
    let t0 = Instant::now();
    let Setup {
        mut model, loading, ..
    } = setup::<D>(case)?;
    std::fs::create_dir_all(&opts.out).map_err(|e| RunError::Io(opts.out.clone(), e))?;
    let say = |msg: String| {
        if !opts.quiet {
            eprintln!("{msg}");
        }
    };
    let bonds0 = model.bonds.state.count_intact();
    let (pd, fem) = model.counts();
    say(format!("pdfem: {} — {D}D {}, {pd} PD points, {fem} FEM nodes, {bonds0} bonds, {} elements; solver {}", case.name, model.setting.name(), model.fem.count, case.solver.kind));
    let mut state = State::<D>::at_rest(model.slots());
    let mut summary;
    let mut history = Table::new(vec![
        "iteration".into(),
        "max_increment_m".into(),
        "relative_residual".into(),
    ]);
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
        let tol = case.solver.tolerance.unwrap_or(1e-10);
        let sol = solve(&model, &loading, method, tol)
            .map_err(|e| RunError::Input(crate::InputError::new("solver", e.0, "")))?;
        state.u = sol.u;
        say(format!(
            "{:?} solve: {} unknowns, {} iterations, relative residual {:.2e}, {:.3} s",
            sol.method, sol.unknowns, sol.iterations, sol.relative_residual, sol.wall_s
        ));
        summary = model_summary(case, &model, bonds0)
            .with("steps", 1u64)
            .with(
                "converged",
                sol.relative_residual < 1e-6_f64.max(tol * 10.0),
            )
            .with("method", format!("{:?}", sol.method).to_lowercase())
            .with("unknowns", sol.unknowns)
            .with("nonzeros", sol.nonzeros)
            .with("iterations", sol.iterations)
            .with("relative_residual", sol.relative_residual)
            .with("solve_wall_s", sol.wall_s)
            .with("rigid_motion_removed", sol.rigid_modes_removed);
    } else {
        let settings = AdrSettings {
            increment_tolerance: case.solver.tolerance.unwrap_or(1e-10),
            residual_tolerance: case.solver.residual_tolerance,
            max_iterations: case.solver.max_iterations.unwrap_or(1_000_000),
            linear: case.solver.linear.unwrap_or(true),
        };
        let mut adr = Adr::new(&model, &loading, settings);
        let every = case.output.history_every.unwrap_or(100).max(1);
        let mut last = Instant::now();
        let rep = adr.relax(&mut model, &loading, 1.0, &mut state, every, |it, inc, res| {
            history.rows.push(vec![it as f64, inc, res]);
            if !opts.quiet && last.elapsed().as_secs_f64() > 2.0 {
                last = Instant::now();
                eprintln!("ADR iteration {it}: max increment {inc:.3e} m, relative residual {res:.3e}");
            }
        });
        history.rows.push(vec![
            rep.iterations as f64,
            rep.last_increment,
            rep.relative_residual,
        ]);
        let free_body = loading.constraints.is_empty();
        if free_body {
            remove_rigid_motion(&model, &mut state.u);
        }
        say(format!("ADR: {} iterations, converged {}, last increment {:.2e} m, relative residual {:.2e}, {:.2} s", rep.iterations, rep.converged, rep.last_increment, rep.relative_residual, rep.wall_s));
        summary = model_summary(case, &model, bonds0)
            .with("steps", rep.iterations)
            .with("converged", rep.converged)
            .with("iterations", rep.iterations)
            .with("last_increment_m", rep.last_increment)
            .with("relative_residual", rep.relative_residual)
            .with("solve_wall_s", rep.wall_s)
            .with("rigid_motion_removed", free_body);
    }
    if let Some(r) = reference_errors(case, &model, &state.u)? {
        summary.set("reference", r);
    }
    let exact = exact_field::<D>(case, &model)?;
    let pictures =
        crate::io::pictures::fields(&opts.out, &case.name, &model, &state.u, exact.as_deref())
            .map_err(|e| RunError::Io(opts.out.clone(), e))?;
    summary.set(
        "pictures",
        Json::Arr(pictures.into_iter().map(Json::Str).collect()),
    );
    let total: [f64; D] = std::array::from_fn(|d| {
        loading
            .loads
            .iter()
            .flat_map(|l| l.forces.iter().map(move |f| f.1[d]))
            .filter(|f| *f > 0.0)
            .sum()
    });
    summary.set(
        "applied_load_positive_N",
        Json::Arr(total.iter().map(|&f| Json::Num(f)).collect()),
    );
    summary.set("time_step_s", Json::Null);
    summary.set("broken_bonds", bonds0 - model.bonds.state.count_intact());
    summary.set("max_damage", model.damage().into_iter().fold(0.0, f64::max));
    summary.set("wall_s", t0.elapsed().as_secs_f64());
    write(&opts.out.join("history.csv"), history.to_csv().as_bytes())?;
    write(
        &opts.out.join("final.csv"),
        final_table(&model, &state).as_bytes(),
    )?;
    Snapshots::new(&opts.out)?.write(&model, &state)?;
    write(
        &opts.out.join("summary.json"),
        summary.to_string_pretty().as_bytes(),
    )?;
    say(format!(
        "done in {:.2} s; outputs in {}",
        t0.elapsed().as_secs_f64(),
        opts.out.display()
    ));
    Ok(summary)
}

/// Quasi-static fracture by ADR on the nonlinear bond forces: load steps with
/// re-equilibration until no bond breaks, or the paper's per-iteration loading.
fn run_quasi_static<const D: usize>(case: &Case, opts: &RunOptions) -> Result<Json, RunError> {
    use crate::solver::adr::{Adr, AdrSettings};
    let t0 = Instant::now();
    let Setup {
        mut model,
        loading,
        observers,
        ..
    } = setup::<D>(case)?;
    std::fs::create_dir_all(&opts.out).map_err(|e| RunError::Io(opts.out.clone(), e))?;
    let sv = &case.solver;
    let mode = sv.mode.as_deref().unwrap_or("stepped");
    let (steps, per_iteration) = match mode {
        "stepped" => (
            sv.load_steps.ok_or_else(|| {
                crate::InputError::new(
                    "solver.load_steps",
                    "a stepped quasi-static run needs `load_steps`",
                    "e.g. load_steps = 100",
                )
            })?,
            false,
        ),
        "per-iteration" => (
            sv.iterations.ok_or_else(|| {
                crate::InputError::new(
                    "solver.iterations",
                    "a per-iteration quasi-static run needs `iterations`",
                    "e.g. iterations = 1500",
                )
            })?,
            true,
        ),
        m => {
            return Err(crate::InputError::new(
                "solver.mode",
                format!("unknown mode `{m}`"),
                "use \"stepped\" or \"per-iteration\"",
            )
            .into())
        }
    };
    if loading
        .constraints
        .iter()
        .any(|c| c.kind != crate::bc::Prescribed::Displacement)
    {
        return Err(crate::InputError::new(
            "bc",
            "a quasi-static run takes prescribed displacements only",
            "use kind = \"displacement\"",
        )
        .into());
    }
    let say = |msg: String| {
        if !opts.quiet {
            eprintln!("{msg}");
        }
    };
    let bonds0 = model.bonds.state.count_intact();
    let (pd, fem) = model.counts();
    say(format!("pdfem: {} — {D}D {}, {pd} PD points, {fem} FEM nodes, {bonds0} bonds, {} elements; quasi-static ({mode}), {steps} steps", case.name, model.setting.name(), model.fem.count));
    let settings = AdrSettings {
        increment_tolerance: sv.tolerance.unwrap_or(1e-10),
        residual_tolerance: sv.residual_tolerance,
        max_iterations: sv.max_iterations.unwrap_or(100_000),
        linear: false,
    };
    let mut adr = Adr::new(&model, &loading, settings);
    let mut s = State::<D>::at_rest(model.slots());
    let mut watch = CrackWatch::new(case, &model);
    let mut columns: Vec<String> = [
        "step",
        "load_factor",
        "adr_iterations",
        "broken_bonds",
        "max_damage",
    ]
    .iter()
    .map(|c| c.to_string())
    .collect();
    columns.extend(history_columns(&observers, D).into_iter().skip(7));
    columns.extend(watch.columns());
    let mut history = Table::new(columns);
    let every = case
        .output
        .history_every
        .unwrap_or((steps / 200).max(1))
        .max(1);
    let mut total_iterations = 0u64;
    let mut capped = 0u64;
    let mut all_converged = true;
    let mut progress = crate::progress::Progress::new(steps, opts.quiet);
    let record = |model: &Model<D>,
                  s: &State<D>,
                  step: u64,
                  factor: f64,
                  iters: u64,
                  history: &mut Table,
                  watch: &mut CrackWatch| {
        let broken = bonds0 - model.bonds.state.count_intact();
        let mut row = vec![
            step as f64,
            factor,
            iters as f64,
            broken as f64,
            model.damage().into_iter().fold(0.0, f64::max),
        ];
        row.extend(observer_values(&observers, s));
        row.extend(watch.update(model, step, factor, broken));
        history.rows.push(row);
    };
    // Checkpoints (and interruption) at the end of a load step or iteration.
    let hash = crate::io::checkpoint::hash(opts.case_text.as_bytes());
    let ck_path = opts.out.join("checkpoint.bin");
    let save = |model: &Model<D>,
                adr: &Adr<D>,
                s: &State<D>,
                done: u64,
                totals: (u64, u64, bool),
                history: &Table,
                watch: &CrackWatch| {
        let mut e = crate::io::checkpoint::Encoder::new(hash);
        e.u64(D as u64);
        e.u64(done);
        e.u64(totals.0);
        e.u64(totals.1);
        e.u64(totals.2 as u64);
        put_state(&mut e, model, s, false);
        adr.save(&mut e);
        put_rows(&mut e, history);
        put_tracker(&mut e, watch);
        e.bytes
    };
    let mut done = 0u64;
    if opts.resume {
        let bytes = std::fs::read(&ck_path)
            .map_err(|e| RunError::Checkpoint(format!("cannot read {}: {e}", ck_path.display())))?;
        let restore =
            |d: &mut crate::io::checkpoint::Decoder,
             model: &mut Model<D>,
             adr: &mut Adr<D>,
             s: &mut State<D>|
             -> Result<(u64, u64, u64, bool), crate::io::checkpoint::CheckpointError> {
                use crate::io::checkpoint::CheckpointError;
                if d.u64()? != D as u64 {
                    return Err(CheckpointError(
                        "the checkpoint is for another dimension".into(),
                    ));
                }
                let (done, iters, capped, conv) = (d.u64()?, d.u64()?, d.u64()?, d.u64()? == 1);
                get_state(d, model, s, false)?;
                adr.restore(d)?;
                Ok((done, iters, capped, conv))
            };
        let mut d = crate::io::checkpoint::Decoder::open(&bytes, hash)
            .map_err(|e| RunError::Checkpoint(e.0))?;
        let (dn, it, cp, cv) =
            restore(&mut d, &mut model, &mut adr, &mut s).map_err(|e| RunError::Checkpoint(e.0))?;
        get_rows(&mut d, &mut history).map_err(|e| RunError::Checkpoint(e.0))?;
        get_tracker(&mut d, &mut watch).map_err(|e| RunError::Checkpoint(e.0))?;
        (done, total_iterations, capped, all_converged) = (dn, it, cp, cv);
        say(format!("resuming after step {done} of {steps}"));
    } else {
        if !opts.case_text.is_empty() {
            write(&opts.out.join("case.toml"), opts.case_text.as_bytes())?;
        }
        if per_iteration {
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
        if per_iteration {
            adr.set_load(&loading, factor, &mut s);
            adr.iterate(&mut model, &mut s);
            total_iterations += 1;
        } else {
            let mut rounds = 0;
            loop {
                let rep = adr.relax(&mut model, &loading, factor, &mut s, 0, |_, _, _| {});
                total_iterations += rep.iterations;
                all_converged &= rep.converged;
                rounds += 1;
                if rep.broken == 0 {
                    break;
                }
                if rounds >= cap {
                    capped += 1;
                    say(format!("load step {k}: bonds still breaking after {cap} re-equilibrations; going on (raise solver.max_relaxations)"));
                    break;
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
        let stop = (crate::signal::requested() || opts.stop_after.is_some_and(|n| k - start >= n))
            && k < steps;
        if due || stop {
            write(
                &ck_path,
                &save(
                    &model,
                    &adr,
                    &s,
                    done,
                    (total_iterations, capped, all_converged),
                    &history,
                    &watch,
                ),
            )?;
            last_ck = Instant::now();
        }
        if stop {
            interrupted = true;
            break;
        }
        progress.update(k, || {
            format!(
                "{total_iterations} ADR iterations, broken bonds {}",
                bonds0 - model.bonds.state.count_intact()
            )
        });
    }
    progress.finish();
    let wall = t0.elapsed().as_secs_f64();
    write(&opts.out.join("history.csv"), history.to_csv().as_bytes())?;
    write(
        &opts.out.join("final.csv"),
        final_table(&model, &s).as_bytes(),
    )?;
    Snapshots::new(&opts.out)?.write(&model, &s)?;
    let mut summary = model_summary(case, &model, bonds0)
        .with("steps", steps)
        .with("mode", mode)
        .with("adr_iterations", total_iterations)
        .with("converged", all_converged)
        .with("steps_at_relaxation_cap", capped)
        .with("time_step_s", Json::Null)
        .with("wall_s", wall)
        .with("broken_bonds", bonds0 - model.bonds.state.count_intact())
        .with("max_damage", model.damage().into_iter().fold(0.0, f64::max));
    let mut obs = Json::obj();
    for (name, pts) in load_displacement_series(&observers, &history) {
        let peak = pts.iter().fold(0.0f64, |m, p| m.max(p.1));
        let at = pts
            .iter()
            .find(|p| p.1 == peak)
            .map_or(Json::Null, |p| Json::Num(p.0));
        obs.set(
            &name,
            Json::obj()
                .with("peak_N", peak)
                .with("peak_displacement_m", at),
        );
    }
    summary.set("observers", obs);
    if let Some(c) = watch.summary(&model) {
        summary.set("crack", c);
    }
    summary.set(
        "pictures",
        pictures(opts, case, &model, &s.u, &observers, &history)?,
    );
    summary.set("completed", !interrupted);
    summary.set("interrupted", interrupted);
    write(
        &opts.out.join("summary.json"),
        summary.to_string_pretty().as_bytes(),
    )?;
    say(format!(
        "done in {wall:.2} s; outputs in {}",
        opts.out.display()
    ));
    if interrupted {
        return Err(RunError::Interrupted(opts.out.clone(), done));
    }
    Ok(summary)
}

/// Everything an explicit run carries from step to step besides the model's bonds.
struct ExplicitRun<const D: usize> {
    s: State<D>,
    work: WorkMeter,
    history: Table,
    watch: CrackWatch,
    snaps: Snapshots,
}

/// The kinematic state (u, v, f_int and, for explicit runs, f_ext) and the bond words.
fn put_state<const D: usize>(
    e: &mut crate::io::checkpoint::Encoder,
    model: &Model<D>,
    s: &State<D>,
    f_ext: bool,
) {
    for d in 0..D {
        e.f64s(&s.u[d]);
        e.f64s(&s.v[d]);
        e.f64s(&s.f_int[d]);
        if f_ext {
            e.f64s(&s.f_ext[d]);
        }
    }
    e.u64s(&model.bonds.state.words);
}

/// Reads what [`put_state`] wrote, checking it fits the case's lattice and bonds.
fn get_state<const D: usize>(
    d: &mut crate::io::checkpoint::Decoder,
    model: &mut Model<D>,
    s: &mut State<D>,
    f_ext: bool,
) -> Result<(), crate::io::checkpoint::CheckpointError> {
    use crate::io::checkpoint::CheckpointError;
    let slots = model.slots();
    for k in 0..D {
        s.u[k] = d.f64s()?;
        s.v[k] = d.f64s()?;
        s.f_int[k] = d.f64s()?;
        if f_ext {
            s.f_ext[k] = d.f64s()?;
        }
        if s.u[k].len() != slots || s.v[k].len() != slots || s.f_int[k].len() != slots {
            return Err(CheckpointError(
                "the checkpoint's lattice differs from the case's".into(),
            ));
        }
    }
    let words = d.u64s()?;
    if words.len() != model.bonds.state.words.len() {
        return Err(CheckpointError(
            "the checkpoint's bonds differ from the case's".into(),
        ));
    }
    model.bonds.state.words = words;
    Ok(())
}

fn put_rows(e: &mut crate::io::checkpoint::Encoder, t: &Table) {
    e.u64(t.rows.len() as u64);
    for row in &t.rows {
        e.f64s(row);
    }
}

fn get_rows(
    d: &mut crate::io::checkpoint::Decoder,
    t: &mut Table,
) -> Result<(), crate::io::checkpoint::CheckpointError> {
    let rows = d.u64()?;
    t.rows = (0..rows).map(|_| d.f64s()).collect::<Result<_, _>>()?;
    Ok(())
}

fn put_tracker(e: &mut crate::io::checkpoint::Encoder, w: &CrackWatch) {
    use crate::io::checkpoint::Encoder;
    let opt = |e: &mut Encoder, v: Option<(u64, f64)>| match v {
        None => e.u64(0),
        Some((a, b)) => {
            e.u64(1);
            e.u64(a);
            e.f64(b);
        }
    };
    match &w.tracker {
        None => e.u64(0),
        Some(t) => {
            e.u64(1);
            e.bools(&t.initial);
            opt(e, t.initiation);
            opt(e, t.first_cracked);
            e.u64(t.tips.len() as u64);
            for tip in &t.tips {
                e.u64(tip.path.len() as u64);
                for p in &tip.path {
                    e.u64(p.0);
                    e.f64(p.1);
                    e.f64(p.2[0]);
                    e.f64(p.2[1]);
                }
            }
        }
    }
}

fn get_tracker(
    d: &mut crate::io::checkpoint::Decoder,
    w: &mut CrackWatch,
) -> Result<(), crate::io::checkpoint::CheckpointError> {
    use crate::io::checkpoint::{CheckpointError, Decoder};
    let opt = |d: &mut Decoder| -> Result<Option<(u64, f64)>, CheckpointError> {
        Ok(if d.u64()? == 1 {
            Some((d.u64()?, d.f64()?))
        } else {
            None
        })
    };
    if d.u64()? == 1 {
        let t = w
            .tracker
            .as_mut()
            .ok_or_else(|| CheckpointError("crack tracking differs from the case's".into()))?;
        t.initial = d.bools()?;
        t.initiation = opt(d)?;
        t.first_cracked = opt(d)?;
        let n = d.u64()? as usize;
        if n != t.tips.len() {
            return Err(CheckpointError("crack tips differ from the case's".into()));
        }
        for tip in t.tips.iter_mut() {
            let m = d.u64()?;
            tip.path = (0..m)
                .map(|_| Ok((d.u64()?, d.f64()?, [d.f64()?, d.f64()?])))
                .collect::<Result<_, CheckpointError>>()?;
        }
    }
    Ok(())
}

fn encode_checkpoint<const D: usize>(hash: u64, model: &Model<D>, r: &ExplicitRun<D>) -> Vec<u8> {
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
    e.bytes
}

fn decode_checkpoint<const D: usize>(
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

fn run_explicit<const D: usize>(case: &Case, opts: &RunOptions) -> Result<Json, RunError> {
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
            Json::Arr(total_load.iter().map(|&f| Json::Num(f)).collect()),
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
