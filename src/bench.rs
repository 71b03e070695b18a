//! `pdfem bench`: the bond loop on a square or cubic lattice, counted the way LAMMPS
//! counts it (points × bonds per point × steps / wall time).

use crate::bc::Loading;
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
    /// Kernel.
    pub kernel: Kernel,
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
    /// Bond evaluations per second.
    pub bond_evals_per_s: f64,
    /// Bonds broken during the run.
    pub broken: u64,
    /// Peak resident set size (MiB), from /proc.
    pub peak_rss_mib: f64,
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

fn bench_dim<const D: usize>(spec: &BenchSpec) -> BenchResult {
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
        poisson_ratio: setting.poisson_ratio().unwrap_or(0.0),
        density: 2440.0,
        fracture: Fracture::EnergyReleaseRate(g0),
    };
    let side = n as f64 * dx;
    let spec_m = ModelSpec {
        body: Shape::cuboid(&vec![0.0; D], &vec![side; D]),
        spacing: dx,
        horizon: 3.0 * dx,
        material,
        kernel: spec.kernel,
        setting,
        fem: FemLayout::default(),
        cracks: vec![],
        no_fail: vec![],
        calibrate: false,
        surface_correction: false,
    };
    let mut model = Model::<D>::build(&spec_m).expect("bench model");
    let points = model.nodes().count();
    let bonds = model.bonds.state.count_intact();
    let dt = 0.8 * model.stable_time_step().limit();
    let mut s = State::<D>::at_rest(model.slots());
    // A uniform stretching along the last axis (LAMMPS's load=stretch): strain grows
    // at `rate` until bonds near s0 start to fail within the timed steps.
    let s0 = model.critical_stretch;
    let rate = 1.2 * s0 / (dt * spec.steps as f64);
    for i in model.nodes().collect::<Vec<_>>() {
        let x = model.grid.position(i);
        s.v[D - 1][i] = rate * (x[D - 1] - 0.5 * side);
    }
    let solver = Explicit::new(&model, dt, Loading::default());
    solver.initialise(&mut model, &mut s);
    let t = Instant::now();
    let mut broken = 0;
    for _ in 0..spec.steps {
        broken += solver.step(&mut model, &mut s).expect("bench step");
    }
    let wall = t.elapsed().as_secs_f64();
    BenchResult {
        points,
        bonds_per_point: bonds as f64 / points as f64,
        steps: spec.steps,
        threads: rayon::current_num_threads(),
        wall_s: wall,
        bond_evals_per_s: bonds as f64 * spec.steps as f64 / wall,
        broken,
        peak_rss_mib: peak_rss_mib(),
    }
}

/// Runs the explicit benchmark.
pub fn explicit(spec: &BenchSpec) -> BenchResult {
    match spec.dim {
        2 => bench_dim::<2>(spec),
        3 => bench_dim::<3>(spec),
        _ => bench_dim::<1>(spec),
    }
}
