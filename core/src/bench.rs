//! `pdfem bench`: the bond loop on a square or cubic lattice, counted the way LAMMPS
//! counts it (points × bonds per point × steps / wall time).

use crate::bc::{Constraint, Loading, Prescribed, Ramp};
use crate::coupling::{FemLayout, Model, ModelSpec};
use crate::geometry::Shape;
use crate::material::{Fracture, Kernel, Material, Setting};
use crate::solver::{Explicit, State};
use std::time::Instant;

/// What to benchmark.
#[derive(Clone, Debug)]
pub struct BenchSpec {
    /// 2 or 3.
    pub dim: usize,
    /// About this many points.
    pub points: usize,
    /// Explicit steps timed.
    pub steps: u64,
    /// Timed repetitions (after one untimed warm-up); the best is reported.
    pub repeat: usize,
    /// Kernel.
    pub kernel: Kernel,
    /// Final stretch of the block in units of the critical stretch s0 (–).
    pub stretch: f64,
    /// Thickness of an FEM layer on every face, in lattice spacings (0: pure PD).
    pub fem_layer: f64,
    /// Bond-based or LPS (the latter at ν = 0.3).
    pub formulation: crate::material::Formulation,
    /// Under mpirun: pieces per plane of a pencil split (3D; 1: slabs).
    pub pencils: usize,
    /// Where the points sit (a perturbed arrangement runs on one process).
    pub arrangement: crate::lattice::Arrangement,
    /// Run the bond sweeps in this form or a narrower one the CPU has
    /// ([`crate::numeric::simd::Isa::at_most`]); `None`: the widest the CPU has.
    pub isa: Option<crate::numeric::simd::Isa>,
    /// The bond loop's arithmetic (f32: bond-based on the regular lattice).
    pub precision: crate::pd::force::Precision,
}

/// A benchmark result.
#[derive(Clone, Debug)]
pub struct BenchResult {
    /// Points (nodes).
    pub points: usize,
    /// Mean intact bonds per point at the start.
    pub bonds_per_point: f64,
    /// Steps.
    pub steps: u64,
    /// Threads.
    pub threads: usize,
    /// Wall time of the timed steps (s).
    pub wall_s: f64,
    /// Bond evaluations per second of the best repetition.
    pub bond_evals_per_s: f64,
    /// Bond evaluations per second, median of the repetitions.
    pub median_bond_evals_per_s: f64,
    /// Bonds broken during the run.
    pub broken: u64,
    /// Peak resident set size (MiB), from /proc.
    pub peak_rss_mib: f64,
    /// FEM nodes among the points.
    pub fem_nodes: usize,
    /// Ranks the lattice was split across (1: one process).
    pub ranks: usize,
    /// A pencil split's grid: (blocks along the last axis, pieces per plane); `None`:
    /// slabs or one process.
    pub pencils: Option<(usize, usize)>,
    /// Bytes of displacements rank 0 receives from its neighbours per step.
    pub halo_bytes_per_step: usize,
    /// Rank 0's time in the halo exchange (s) in the best repetition, waiting for the
    /// neighbours included.
    pub exchange_s: f64,
    /// The largest peak resident set size over the ranks (MiB).
    pub max_rank_rss_mib: f64,
    /// Every rank's peak resident set size (MiB), in rank order.
    pub rank_rss_mib: Vec<f64>,
    /// Every rank's share of the nodes (–), in rank order: what its memory should
    /// follow.
    pub rank_node_share: Vec<f64>,
    /// Every rank's halo (the slots it reads but does not own) over the lattice's slots
    /// (–), in rank order: the memory a rank holds beyond its share.
    pub rank_halo_share: Vec<f64>,
    /// CRC-32 of the final displacements, every plane in slot order (the lattice's
    /// bytes as one process holds them): equal on any rank and thread count.
    pub u_crc32: u32,
    /// The compiled form of the bond sweep that ran (crate::numeric::simd).
    pub kernel: crate::numeric::simd::Isa,
}

/// Peak resident set size of this process (MiB), 0 where /proc is missing.
pub fn peak_rss_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        })
        .map_or(0.0, |kb| kb / 1024.0)
}

/// LAMMPS's in.pmb_block at `spec`'s size: the model, the block's side (m) and the
/// spacing (m).
fn bench_model<const D: usize>(spec: &BenchSpec) -> (ModelSpec, f64, f64) {
    let n = (spec.points as f64).powf(1.0 / D as f64).round().max(4.0) as usize;
    // LAMMPS's in.pmb_block: soda-lime glass, Δ = 0.5 mm, point volume Δ³.
    let dx = 5e-4;
    let setting = if D == 2 {
        Setting::PlaneStress { thickness: dx }
    } else {
        Setting::Solid
    };
    let e = 72e9;
    let g0 = 8.0;
    let material = Material {
        youngs_modulus: e,
        poisson_ratio: match spec.formulation {
            crate::material::Formulation::Lps => 0.3,
            _ => setting.poisson_ratio().unwrap_or(0.0),
        },
        density: 2440.0,
        fracture: Fracture::EnergyReleaseRate(g0),
    };
    let side = n as f64 * dx;
    let spec_m = ModelSpec {
        arrangement: spec.arrangement,
        body: Shape::cuboid(&vec![0.0; D], &vec![side; D]),
        spacing: dx,
        horizon: 3.0 * dx,
        material,
        kernel: spec.kernel,
        setting,
        fem: FemLayout {
            layer: spec.fem_layer * dx,
            faces: crate::coupling::BoundaryFace::all(D),
            regions: vec![],
        },
        cracks: vec![],
        no_fail: vec![],
        calibrate: false,
        surface_correction: false,
        formulation: spec.formulation,
        adaptive: None,
        coarsen: None,
    };
    (spec_m, side, dx)
}

/// The bench model, or under mpirun this rank's part of it.
fn build<const D: usize>(
    spec: &BenchSpec,
    spec_m: &ModelSpec,
) -> Result<(Model<D>, Option<crate::distributed::Part>), crate::InputError> {
    // Under mpirun: each rank builds, sweeps and moves its slabs (or pencils) only
    // (crate::distributed); the counts and the stable step are reduced over the ranks.
    Ok(match crate::distributed::world().filter(|w| w.1 > 1) {
        None => (Model::<D>::build(spec_m)?, None),
        Some((rank, ranks)) => {
            let (mut m, p) = match spec.pencils {
                0 | 1 => Model::<D>::build_part(spec_m, rank, ranks)?,
                n => Model::<D>::build_pencil_part(spec_m, rank, ranks, n)?,
            };
            let mut ts = [f64::INFINITY; 2];
            for own in p.owned_runs() {
                let t = m.stable_time_step_in(own.clone());
                ts = [ts[0].min(t.pd), ts[1].min(t.fem)];
            }
            let mut v = [-ts[0], -ts[1]];
            crate::distributed::ops::all_max(&mut v);
            m.stable_step = Some(crate::coupling::TimeStepReport {
                pd: -v[0],
                fem: -v[1],
            });
            (m, Some(p))
        }
    })
}

/// Sets the bond sweep's form and arithmetic from `--isa` and `--precision`; returns
/// the form that runs (the single-precision loop's widest is AVX2's, pd::force::single).
fn sweep_form<const D: usize>(
    bonds: &mut crate::pd::BondSystem<D>,
    spec: &BenchSpec,
) -> Result<crate::numeric::simd::Isa, crate::InputError> {
    use crate::numeric::simd::Isa;
    if let Some(cap) = spec.isa {
        bonds.limit_isa(cap);
    }
    bonds.set_precision(spec.precision).map_err(|what| {
        crate::InputError::new(
            "--precision",
            format!("f32 does not run {what}"),
            "use --formulation bond-based --arrangement regular with f32",
        )
    })?;
    Ok(match (spec.precision, bonds.isa()) {
        (crate::pd::force::Precision::F32, Isa::Avx512) => Isa::Avx2,
        (_, isa) => isa,
    })
}

fn bench_dim<const D: usize>(spec: &BenchSpec) -> Result<BenchResult, crate::InputError> {
    let (spec_m, side, dx) = bench_model::<D>(spec);
    let (mut model, part) = build::<D>(spec, &spec_m)?;
    let kernel = sweep_form(&mut model.bonds, spec)?;
    let whole = 0..model.slots();
    let own = part
        .as_ref()
        .map_or(std::slice::from_ref(&whole), |p| p.owned_runs());
    let own_slots = || own.iter().flat_map(|r| r.clone());
    let intact_in = |m: &Model<D>| -> u64 {
        let st = &m.bonds.state;
        own_slots().map(|i| st.node_intact(i) as u64).sum()
    };
    let mut counts = [
        own_slots()
            .filter(|&i| model.kind[i] != crate::lattice::NodeKind::Absent)
            .count() as f64,
        own_slots()
            .filter(|&i| model.kind[i] == crate::lattice::NodeKind::Fem)
            .count() as f64,
        intact_in(&model) as f64,
    ];
    // Exact: integers below 2^53.
    let model_nodes_own = counts[0] as usize;
    crate::distributed::ops::all_sum(&mut counts);
    let [points, fem_nodes, bonds] = counts.map(|c| c as usize);
    let bonds = bonds as u64;
    let dt = 0.8 * model.stable_time_step().limit();
    let mut s = State::<D>::at_rest(model.slots());
    // A uniform stretching along the last axis (LAMMPS's load=stretch): strain grows
    // at `rate` until bonds near s0 start to fail within the timed steps. The end
    // layers (one horizon thick) are grips that keep their velocity, so that release
    // waves from free ends do not unload the block before it breaks.
    let s0 = model.critical_stretch;
    let rate = spec.stretch * s0 / (dt * spec.steps as f64);
    let (mut low, mut high) = (Vec::new(), Vec::new());
    // Each rank sets up its own nodes only: the others' pages stay unwritten.
    for i in own_slots()
        .filter(|&i| model.kind[i] != crate::lattice::NodeKind::Absent)
        .collect::<Vec<_>>()
    {
        let z = model.grid.position(i)[D - 1];
        s.v[D - 1][i] = rate * (z - 0.5 * side);
        if z < 3.0 * dx {
            low.push(i);
        } else if z > side - 3.0 * dx {
            high.push(i);
        }
    }
    let grip = |slots: Vec<usize>, sign: f64| Constraint {
        slots,
        axis: D - 1,
        kind: Prescribed::Velocity,
        value: sign * rate * 0.5 * side,
        ramp: Ramp::Constant,
    };
    for &i in &low {
        s.v[D - 1][i] = -rate * 0.5 * side;
    }
    for &i in &high {
        s.v[D - 1][i] = rate * 0.5 * side;
    }
    let loading = Loading {
        constraints: vec![grip(low, -1.0), grip(high, 1.0)],
        loads: vec![],
    };
    let mut solver = Explicit::new(&model, dt, loading);
    solver.part = part.clone();
    let mut u_crc32 = 0;
    let mut walls = Vec::new();
    let mut exchange = Vec::new();
    let mut broken = 0;
    // `repeat = 0`: one timed run on the model itself, no copy, for memory figures.
    // Otherwise one untimed warm-up (page faults, frequency ramp), then the timed
    // repetitions, each from a copy of the same initial state.
    let start = (spec.repeat > 0).then(|| (model.clone(), s.clone()));
    let mut only = Some((model, s));
    for rep in 0..=spec.repeat {
        let (mut m, mut st) = match &start {
            Some(st) => st.clone(),
            None => only.take().expect("one run"),
        };
        solver.initialise(&mut m, &mut st);
        // Every rank starts and ends the clock together.
        crate::distributed::ops::agree(true);
        crate::distributed::ops::take_exchange_seconds();
        let t = Instant::now();
        let mut b = 0;
        for _ in 0..spec.steps {
            b += match &part {
                None => solver.step(&mut m, &mut st).expect("bench step"),
                Some(_) => solver.step_flagged(&mut m, &mut st).0,
            };
        }
        crate::distributed::ops::agree(true);
        if rep > 0 || spec.repeat == 0 {
            walls.push(t.elapsed().as_secs_f64());
            exchange.push(crate::distributed::ops::take_exchange_seconds());
            broken = b;
            u_crc32 = displacement_crc(part.as_ref(), &st.u, own);
            if part.is_some() {
                // A rank's count includes the boundary bonds it sweeps again: count
                // the bits of the own slots instead, summed over the ranks.
                let mut left = [intact_in(&m) as f64];
                crate::distributed::ops::all_sum(&mut left);
                broken = bonds - left[0] as u64;
            }
        }
    }
    let best = (0..walls.len())
        .min_by(|&a, &b| walls[a].total_cmp(&walls[b]))
        .unwrap_or(0);
    let exchange_s = exchange.get(best).copied().unwrap_or(0.0);
    walls.sort_by(f64::total_cmp);
    let wall = walls[0];
    let ranks = part.as_ref().map_or(1, |p| p.dec.ranks);
    let own_nodes = model_nodes_own as f64;
    let per_rank =
        crate::distributed::ops::gather_vec(&[peak_rss_mib(), own_nodes], &vec![2; ranks]);
    let rank_rss_mib: Vec<f64> = per_rank.iter().step_by(2).copied().collect();
    let rank_node_share = per_rank
        .iter()
        .skip(1)
        .step_by(2)
        .map(|n| n / points as f64)
        .collect();
    let rank_halo_share = (0..ranks)
        .map(|r| match &part {
            None => 0.0,
            Some(p) => p.dec.halo_slots(r) as f64 / p.dec.slots as f64,
        })
        .collect();
    let rss = [rank_rss_mib.iter().copied().fold(0.0, f64::max)];
    let median = walls[walls.len() / 2];
    let evals = bonds as f64 * spec.steps as f64;
    Ok(BenchResult {
        points,
        bonds_per_point: bonds as f64 / points as f64,
        steps: spec.steps,
        threads: rayon::current_num_threads(),
        wall_s: wall,
        bond_evals_per_s: evals / wall,
        median_bond_evals_per_s: evals / median,
        broken,
        peak_rss_mib: peak_rss_mib(),
        fem_nodes,
        ranks: part.as_ref().map_or(1, |p| p.dec.ranks),
        pencils: part.as_ref().and_then(|p| {
            let pieces = p.dec.pencils.as_ref()?.pieces();
            Some((p.dec.ranks / pieces, pieces))
        }),
        halo_bytes_per_step: part.as_ref().map_or(0, |p| p.dec.halo_bytes(0, D)),
        exchange_s,
        max_rank_rss_mib: rss[0],
        rank_rss_mib,
        rank_node_share,
        rank_halo_share,
        u_crc32,
        kernel,
    })
}

/// CRC-32 of `u`'s planes, each in slot order, as if one process hashed them whole:
/// each rank hashes each run of its own slots `own`, and the pieces are joined in slot
/// order (rank order in a slab split; interleaved by plane in a pencil split).
fn displacement_crc<const D: usize>(
    part: Option<&crate::distributed::Part>,
    u: &[Vec<f64>; D],
    own: &[std::ops::Range<usize>],
) -> u32 {
    let piece = |d: usize, r: &std::ops::Range<usize>| {
        let mut h = crc32fast::Hasher::new();
        for x in &u[d][r.clone()] {
            h.update(&x.to_le_bytes());
        }
        h.finalize()
    };
    let mine: Vec<f64> = (0..D)
        .flat_map(|d| own.iter().map(move |r| (d, r)))
        .map(|(d, r)| piece(d, r) as f64)
        .collect();
    let runs: Vec<Vec<std::ops::Range<usize>>> = match part {
        None => vec![own.to_vec()],
        Some(p) => (0..p.dec.ranks).map(|r| p.dec.owned_runs(r)).collect(),
    };
    let counts: Vec<usize> = runs.iter().map(|v| D * v.len()).collect();
    let all = crate::distributed::ops::gather_vec(&mine, &counts);
    // (first slot, crc, length) of every run of every rank, per plane.
    let mut pieces: Vec<Vec<(usize, u32, usize)>> = vec![Vec::new(); D];
    let mut at = 0;
    for v in &runs {
        for list in pieces.iter_mut() {
            for r in v {
                list.push((r.start, all[at] as u32, r.len()));
                at += 1;
            }
        }
    }
    let mut whole = crc32fast::Hasher::new();
    for mut list in pieces {
        list.sort_unstable_by_key(|p| p.0);
        for (_, crc, len) in list {
            whole.combine(&crc32fast::Hasher::new_with_initial_len(
                crc,
                8 * len as u64,
            ));
        }
    }
    whole.finalize()
}

/// Runs the explicit benchmark.
///
/// Refused (naming the fix) where the lattice does not fit the machine or, under
/// `mpirun`, cannot be split across the ranks.
pub fn explicit(spec: &BenchSpec) -> Result<BenchResult, crate::InputError> {
    crate::memory::keep_large_arrays_lazy();
    match spec.dim {
        2 => bench_dim::<2>(spec),
        3 => bench_dim::<3>(spec),
        _ => bench_dim::<1>(spec),
    }
}

/// A static benchmark result: the paper's example 1 (coupled) at `side × side` nodes.
#[derive(Clone, Debug)]
pub struct StaticBench {
    /// Nodes per side.
    pub side: usize,
    /// Unknowns.
    pub unknowns: usize,
    /// Iterations (ADR or Krylov; 0 for direct).
    pub iterations: u64,
    /// Wall time of the solve (s), model building excluded.
    pub wall_s: f64,
    /// Relative residual reached.
    pub relative_residual: f64,
    /// Largest point-wise relative error of u_x against p x/E.
    pub max_rel_error_x: f64,
    /// Peak RSS (MiB).
    pub peak_rss_mib: f64,
}

/// Solves example 1 (coupled plate in tension) with `mode` = `direct`, `krylov` or
/// `adr` on a `side × side` lattice; Krylov and ADR run to relative residual `tol`.
pub fn statics(mode: &str, side: usize, tol: f64) -> Result<StaticBench, String> {
    crate::memory::keep_large_arrays_lazy();
    use crate::case::{apply_overrides, CaseSpec};
    use crate::solver::adr::{Adr, AdrSettings, DampingEstimate, Stopping};
    use crate::solver::statics::{remove_rigid_motion, solve, Method};
    // The plate needs a PD core inside its FEM layer (two spacings a side).
    if side < 10 {
        return Err(format!(
            "--side: {side} nodes a side is too few for the plate; give at least 10"
        ));
    }
    if !(tol.is_finite() && tol > 0.0 && tol < 1.0) {
        return Err(format!(
            "--tol: must be a relative residual between 0 and 1, got {tol}"
        ));
    }
    let text = include_str!("../../examples/plate_tension.toml");
    let dx = 1.0 / side as f64;
    let sets = vec![
        format!("lattice.spacing={dx:e}"),
        format!(
            "sets.left={{type=\"box\", min=[-0.5,-0.5], max=[{:e},0.5]}}",
            -0.5 + dx
        ),
        format!(
            "sets.right={{type=\"box\", min=[{:e},-0.5], max=[0.5,0.5]}}",
            0.5 - dx
        ),
    ];
    let case: CaseSpec =
        apply_overrides(text, "plate_tension.toml", &sets).map_err(|e| e.to_string())?;
    let su = crate::case::build::setup::<2>(&case).map_err(|e| e.to_string())?;
    let mut model = su.model;
    let (u, iterations, wall, res, unknowns) = match mode {
        "direct" | "krylov" => {
            let m = if mode == "direct" {
                Method::Direct
            } else {
                Method::Krylov
            };
            let sol = solve(&model, &su.loading, m, tol).map_err(|e| e.0)?;
            (
                sol.u,
                sol.iterations as u64,
                sol.wall_s,
                sol.relative_residual,
                sol.unknowns,
            )
        }
        "adr" => {
            let settings = AdrSettings {
                stopping: Stopping::Relative(tol),
                estimate: DampingEstimate::Velocity,
                residual_tolerance: None,
                max_iterations: 2_000_000,
                linear: true,
                stop_on_signal: false,
            };
            let mut adr = Adr::new(&model, &su.loading, settings);
            let mut s = State::<2>::at_rest(model.slots());
            let rep = adr.relax(&mut model, &su.loading, 1.0, &mut s, 0, |_, _, _| {});
            remove_rigid_motion(&model, &mut s.u);
            let n = model.nodes().count() * 2;
            (s.u, rep.iterations, rep.wall_s, rep.relative_residual, n)
        }
        m => {
            return Err(format!(
                "unknown mode `{m}`: use explicit, direct, krylov or adr"
            ))
        }
    };
    let e = model.material.youngs_modulus;
    let max_rel_error_x = model
        .nodes()
        .map(|i| {
            let ex = 200e6 * model.grid.position(i)[0] / e;
            ((u[0][i] - ex) / ex).abs()
        })
        .fold(0.0, f64::max);
    Ok(StaticBench {
        side,
        unknowns,
        iterations,
        wall_s: wall,
        relative_residual: res,
        max_rel_error_x,
        peak_rss_mib: peak_rss_mib(),
    })
}
