//! Perturbed point arrangements (pdfem::pd::irregular): no ghost forces under a
//! uniform strain, momentum, the coupled plate's exactness, seeds.
#![allow(clippy::needless_range_loop)]

use crate::common::example_with as example;
use pdfem::case::build::setup;
use pdfem::coupling::NodeKind;
use pdfem::solver::statics::{solve, Method, RigidFit};

/// The linearised PD force on every PD point under u = ε X at the points' true
/// positions: zero where the family is complete, to round-off, after the correction.
#[test]
fn uniform_strain_leaves_no_ghost_force_on_a_perturbed_coupled_plate() {
    let case = example(
        "examples/plate_tension.toml",
        &["lattice.arrangement=\"perturbed\"", "lattice.spacing=0.02"],
    );
    let su = setup::<2>(&case).unwrap();
    let m = &su.model;
    let eps = [[1e-3, 4e-4], [4e-4, -7e-4]];
    let slots = m.slots();
    let mut u = [vec![0.0; slots], vec![0.0; slots]];
    for i in m.nodes() {
        let x = m.position(i);
        for a in 0..2 {
            u[a][i] = eps[a][0] * x[0] + eps[a][1] * x[1];
        }
    }
    let mut f = [vec![0.0; slots], vec![0.0; slots]];
    m.bonds.add_linear_forces(&u, &mut f);
    let (mut worst, mut scale) = (0.0f64, 0.0f64);
    let report = m.bonds.irregular.as_ref().unwrap().correction.unwrap();
    println!(
        "{report:?}; ghost force ratio {:.2e}",
        m.bonds.ghost_force(eps)
    );
    for i in m.nodes().filter(|&i| m.kind[i] == NodeKind::Pd) {
        worst = worst.max(f[0][i].hypot(f[1][i]));
        scale = scale.max(m.bonds.linear_diagonal(i)[0] * 1e-3 * m.grid.spacing);
    }
    println!("largest PD force {worst:.3e} N against a bond-stiffness scale {scale:.3e} N");
    assert!(worst < 1e-10 * scale, "{worst:e} vs {scale:e}");
}

/// The paper's example 1 with a perturbed PD zone, coupled, solved directly: the
/// exact uniaxial field at the true positions, as on the regular lattice.
#[test]
fn perturbed_coupled_plate_in_tension_is_exact() {
    let case = example(
        "examples/plate_tension.toml",
        &["lattice.arrangement=\"perturbed\"", "lattice.spacing=0.02"],
    );
    let su = setup::<2>(&case).unwrap();
    let sol = solve(&su.model, &su.loading, Method::Direct, 1e-12).unwrap();
    let (p, e, nu) = (200e6, 200e9, 1.0 / 3.0);
    let exact = |x: [f64; 2]| [p * x[0] / e, -nu * p * x[1] / e];
    // The solve leaves zero mean rigid motion; the exact field at perturbed points has
    // some (its nodes are not point-symmetric), removed the same way.
    let fit = RigidFit::of(&su.model, |i| exact(su.model.position(i)));
    let (mut err, mut size) = (0.0f64, 0.0f64);
    let mut worst = (0, 0.0);
    for i in su.model.nodes() {
        let x = su.model.position(i);
        let r = fit.at(&x);
        let [ux, uy] = exact(x);
        let (ux, uy) = (ux - r[0], uy - r[1]);
        let d = (sol.u[0][i] - ux).hypot(sol.u[1][i] - uy);
        if d > worst.1 {
            worst = (i, d);
        }
        err = err.max(d);
        size = size.max(ux.hypot(uy));
    }
    let w = worst.0;
    println!(
        "perturbed coupled plate: max |u - u_exact| / max |u_exact| = {:.2e}; worst at {:?} ({:?}), residual {:.2e}",
        err / size,
        su.model.position(w),
        su.model.kind[w],
        sol.relative_residual
    );
    assert!(err < 1e-8 * size);
}

/// Example 1's direct solve on `su` against the exact uniaxial field (200 MPa, E = 200
/// GPa, ν = ⅓) at the true positions: the largest |u − u_exact| over the largest
/// |u_exact|, the rigid motion the solve leaves taken out of the exact field.
fn direct_solve_error(su: &pdfem::case::build::Setup<2>) -> f64 {
    direct_solve_error_nu(su, 1.0 / 3.0)
}

/// [`direct_solve_error`] for Poisson ratio `nu`.
fn direct_solve_error_nu(su: &pdfem::case::build::Setup<2>, nu: f64) -> f64 {
    let sol = solve(&su.model, &su.loading, Method::Direct, 1e-12).unwrap();
    let (p, e) = (200e6, 200e9);
    let exact = |x: [f64; 2]| [p * x[0] / e, -nu * p * x[1] / e];
    let fit = RigidFit::of(&su.model, |i| exact(su.model.position(i)));
    let (mut err, mut size) = (0.0f64, 0.0f64);
    for i in su.model.nodes() {
        let x = su.model.position(i);
        let r = fit.at(&x);
        let [ux, uy] = exact(x);
        let (ux, uy) = (ux - r[0], uy - r[1]);
        err = err.max((sol.u[0][i] - ux).hypot(sol.u[1][i] - uy));
        size = size.max(ux.hypot(uy));
    }
    err / size
}

/// The same plate with PD in a 0.4 m square only and graded FEM around it (elements of
/// 2 and 4 spacings): the perturbed points keep the patch test exact. Graded elements
/// reproduce a linear field exactly, the perturbed families reach fine FEM nodes only
/// (the fine band is widened by the points' offsets), and the corrected bonds carry no
/// force in a uniform strain.
#[test]
fn perturbed_points_beside_graded_fem_keep_the_patch_test_exact() {
    let case = example(
        "examples/plate_tension.toml",
        &[
            "lattice.arrangement=\"perturbed\"",
            "fem={coarsen=true, coarsen_levels=3, regions=[\
             {type=\"box\", min=[-0.5, 0.2], max=[0.5, 0.5]},\
             {type=\"box\", min=[-0.5, -0.5], max=[0.5, -0.2]},\
             {type=\"box\", min=[-0.5, -0.2], max=[-0.2, 0.2]},\
             {type=\"box\", min=[0.2, -0.2], max=[0.5, 0.2]}]}",
        ],
    );
    let su = setup::<2>(&case).unwrap();
    let g = su.model.graded.as_ref().expect("graded FEM");
    assert!(g.leaves_per_level[2] > 0, "{:?}", g.leaves_per_level);
    let (pd, fem) = su.model.counts();
    // Coarse elements cover over a third of the lattice nodes.
    assert!(3 * (pd + fem) < 2 * su.model.lattice_nodes());
    let err = direct_solve_error(&su);
    println!(
        "perturbed PD in graded FEM: {pd} PD points, {fem} FEM nodes; max |u - u_exact| / max |u_exact| = {err:.2e}"
    );
    assert!(err < 1e-8);
}

/// Pure PD on perturbed points: the bond forces of a random displacement field sum to
/// zero (each bond's two ends hold the same weight and length to the bit, so Newton's
/// third law holds to round-off).
#[test]
fn perturbed_bonds_conserve_momentum() {
    // With the surface correction too: its factor is symmetric in the bond's two ends.
    for surface in [false, true] {
        perturbed_bonds_conserve_momentum_with(surface);
    }
}

fn perturbed_bonds_conserve_momentum_with(surface: bool) {
    let sc = format!("model.surface_correction={surface}");
    perturbed_forces_conserve_momentum("examples/plate_tension_pd.toml", &[&sc]);
}

/// The internal forces of `path` (pure PD, perturbed, seed 11, Δ = 0.02 m, and `sets`)
/// under random displacements of a thousandth of a spacing (no bond near s0) sum to
/// zero.
fn perturbed_forces_conserve_momentum(path: &str, sets: &[&str]) {
    let mut all = vec![
        "lattice.arrangement=\"perturbed\"",
        "lattice.seed=11",
        "lattice.spacing=0.02",
    ];
    all.extend_from_slice(sets);
    let case = example(path, &all);
    let mut su = setup::<2>(&case).unwrap();
    let m = &mut su.model;
    let slots = m.slots();
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let mut next = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    };
    let mut u = [vec![0.0; slots], vec![0.0; slots]];
    let nodes: Vec<usize> = m.nodes().collect();
    for &i in &nodes {
        for d in 0..2 {
            u[d][i] = 2.5e-5 * next() * 1e-3;
        }
    }
    let mut f = [vec![0.0; slots], vec![0.0; slots]];
    assert_eq!(m.internal_force_on(&u, &mut f, None), 0);
    let (mut sum, mut largest) = ([0.0f64; 2], 0.0f64);
    for &i in &nodes {
        for d in 0..2 {
            sum[d] += f[d][i];
        }
        largest = largest.max(f[0][i].hypot(f[1][i]));
    }
    let net = sum[0].hypot(sum[1]);
    println!(
        "{path} {sets:?}: net force {net:.3e} N, largest {largest:.3e} N: {:.2e}",
        net / largest
    );
    assert!(net <= 1e-12 * largest, "{net:e} against {largest:e}");
}

/// Pure PD (the paper's example 1 with no FEM layer) on perturbed points with the
/// energy method's surface correction: the points near the edges get the stiffness of a
/// whole family back, the interior keeps the moment correction's exactness (no ghost
/// force after both corrections), and the solve's error against the exact field falls
/// well below the uncorrected model's, where the surface effect dominates.
#[test]
fn the_surface_correction_on_perturbed_points_removes_most_of_the_surface_effect() {
    let run = |surface: bool| {
        let case = example(
            "examples/plate_tension_pd.toml",
            &[
                "lattice.arrangement=\"perturbed\"",
                &format!("model.surface_correction={surface}"),
            ],
        );
        let su = setup::<2>(&case).unwrap();
        let ghost = su.model.bonds.ghost_force([[1e-3, 4e-4], [4e-4, -7e-4]]);
        let err = direct_solve_error(&su);
        println!(
            "pure PD, perturbed, surface correction {surface}: norm error {err:.2e}, ghost force ratio {ghost:.1e}"
        );
        (err, ghost)
    };
    let (plain, _) = run(false);
    let (corrected, ghost) = run(true);
    assert!(
        ghost < 1e-11,
        "ghost force ratio {ghost:e} after both corrections"
    );
    assert!(
        corrected < 0.5 * plain,
        "surface-corrected error {corrected:.3e} against {plain:.3e} without"
    );
}

/// The same seed gives the same points and weights, bit for bit, on one thread and on
/// two; another seed gives other points.
#[test]
fn perturbed_points_are_the_seeds_on_any_thread_count() {
    let build = |threads: usize, seed: u32| {
        let case = example(
            "examples/plate_tension.toml",
            &[
                "lattice.arrangement=\"perturbed\"",
                &format!("lattice.seed={seed}"),
                "lattice.spacing=0.02",
            ],
        );
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let su = setup::<2>(&case).unwrap();
            let b = &su.model.bonds;
            let pos: Vec<[u64; 2]> = su
                .model
                .nodes()
                .map(|i| su.model.position(i).map(f64::to_bits))
                .collect();
            let w: Vec<u64> = b
                .bond_scale
                .as_ref()
                .unwrap()
                .iter()
                .map(|v| v.to_bits())
                .collect();
            (pos, w)
        })
    };
    let (p1, w1) = build(1, 5);
    let (p2, w2) = build(2, 5);
    assert!(p1 == p2, "points differ between 1 and 2 threads");
    assert!(w1 == w2, "bond weights differ between 1 and 2 threads");
    let (p3, _) = build(2, 6);
    assert!(p1 != p3, "another seed, the same points");
}

/// What a perturbed arrangement cannot be combined with is refused, naming the key.
#[test]
fn perturbed_arrangement_refuses_what_it_does_not_support() {
    let cases: &[(&str, &[&str], &str)] = &[
        (
            "examples/plate_tension.toml",
            &["lattice.arrangement=\"jittered\""],
            "lattice.arrangement",
        ),
        (
            "examples/plate_tension.toml",
            &[
                "lattice.arrangement=\"perturbed\"",
                "lattice.perturbation=0.6",
            ],
            "lattice.perturbation",
        ),
        (
            "examples/plate_tension.toml",
            &[
                "lattice.arrangement=\"perturbed\"",
                "lattice.perturbation=0",
            ],
            "lattice.perturbation",
        ),
        (
            "examples/plate_tension.toml",
            &["lattice.seed=3"],
            "lattice.seed",
        ),
        (
            "examples/plate_tension_lps.toml",
            &[
                "lattice.arrangement=\"perturbed\"",
                "model.surface_correction=true",
            ],
            "model.surface_correction",
        ),
        (
            "examples/hole_plate_adaptive.toml",
            &["lattice.arrangement=\"perturbed\""],
            "adaptive",
        ),
    ];
    for (path, sets, key) in cases {
        let case = example(path, sets);
        let err = match setup::<2>(&case) {
            Ok(_) => panic!("{path} {sets:?} was accepted"),
            Err(e) => e.to_string(),
        };
        assert!(
            err.contains(key),
            "{path} {sets:?}: `{err}` does not name {key}"
        );
    }
}

/// A perturbed run stopped by SIGINT after its first checkpoint resumes to the bits of
/// the run that was not stopped: the points and weights are rebuilt from the case.
#[cfg(unix)]
#[test]
fn an_interrupted_perturbed_run_resumes_to_the_same_bits() {
    use std::process::Command;
    let dir = |n: &str| {
        let d = std::env::temp_dir().join(format!("pdfem-irregular-{n}"));
        let _ = std::fs::remove_dir_all(&d);
        d
    };
    let run = |out: &std::path::Path, extra: &[&str]| {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_pdfem"));
        cmd.args(["run", "examples/quickstart.toml", "--quiet", "--out"])
            .arg(out)
            .args(extra);
        for s in [
            "lattice.arrangement=\"perturbed\"",
            "lattice.seed=4",
            "solver.end_time=1.5e-3",
        ] {
            cmd.args(["--set", s]);
        }
        cmd
    };
    let whole = dir("whole");
    assert!(run(&whole, &[]).status().unwrap().success());
    let parts = dir("parts");
    let mut child = run(&parts, &["--checkpoint-every", "1000"])
        .spawn()
        .unwrap();
    let t0 = std::time::Instant::now();
    while !parts.join("checkpoint.bin").exists() && t0.elapsed().as_secs() < 60 {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let sent = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(sent.success());
    if !child.wait().unwrap().success() {
        crate::common::resume_ok(&parts, "perturbed run resumed");
    }
    crate::common::same_tables(&whole, &parts);
}

/// The bond sweep on perturbed points (per-bond lengths and weights, FEM nodes, bonds
/// breaking, bonds squeezed past the near range of pd::force::stretch) in every
/// compiled form this CPU runs: the same forces and broken bonds to the bit.
#[test]
fn perturbed_bond_forces_are_the_same_bits_in_every_compiled_form() {
    perturbed_forces_in_every_compiled_form(
        "examples/plate_tension.toml",
        &["lattice.spacing=0.01", "material.critical_stretch=0.01"],
    );
}

/// The same for the LPS (the dilatation pass that breaks the bonds, the bond loop's
/// pair term, the dilatation forces' own pass).
#[test]
fn perturbed_lps_forces_are_the_same_bits_in_every_compiled_form() {
    perturbed_forces_in_every_compiled_form(
        "examples/plate_tension_lps.toml",
        // A 0.5 m plate (25 × 25 points): the dilatation's correction costs 1 s, not 6.
        &[
            "lattice.spacing=0.02",
            "material.critical_stretch=0.01",
            "geometry.body={type=\"box\", min=[-0.25, -0.25], max=[0.25, 0.25]}",
            "sets.left={type=\"box\", min=[-0.25, -0.25], max=[-0.24, 0.25]}",
            "sets.right={type=\"box\", min=[0.24, -0.25], max=[0.25, 0.25]}",
        ],
    );
}

fn perturbed_forces_in_every_compiled_form(path: &str, sets: &[&str]) {
    let sets: Vec<&str> = std::iter::once("lattice.arrangement=\"perturbed\"")
        .chain(sets.iter().copied())
        .collect();
    let su = setup::<2>(&example(path, &sets)).unwrap();
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    for amplitude in [1e-4, 3e-2] {
        let u = crate::common::random_field(&su.model, amplitude, &mut state);
        crate::common::forces_in_every_form(&su.model, &u, &format!("amplitude {amplitude}"));
    }
}

/// The paper's example 1 with the LPS at ν = 0.3 on perturbed points, coupled, solved
/// directly: exact to round-off, as bond-based. The dilatation's corrected weights give
/// every complete family the continuum's weighted volume and an isotropic second
/// moment with no first moment, so a uniform strain has θ = tr ε at every point and no
/// dilatation force; the pair's have no third moment (docs/model.md §1.3).
#[test]
fn perturbed_lps_coupled_plate_in_tension_is_exact() {
    let case = example(
        "examples/plate_tension_lps.toml",
        &["lattice.arrangement=\"perturbed\"", "lattice.spacing=0.02"],
    );
    let su = setup::<2>(&case).unwrap();
    let err = direct_solve_error_nu(&su, 0.3);
    let ir = su.model.bonds.irregular.as_ref().unwrap();
    println!(
        "perturbed LPS coupled plate: error {err:.2e}; pair {:?}; dilatation {:?}",
        ir.correction, ir.dilatation_correction
    );
    assert!(err < 1e-8, "{err:e}");
}

/// Pure PD with the LPS on perturbed points: the internal forces of a random
/// displacement field (pair and dilatation terms) sum to zero.
#[test]
fn perturbed_lps_forces_conserve_momentum() {
    perturbed_forces_conserve_momentum(
        "examples/plate_tension_lps.toml",
        &[
            "fem.layer=0",
            "geometry.body={type=\"box\", min=[-0.25, -0.25], max=[0.25, 0.25]}",
            "sets.left={type=\"box\", min=[-0.25, -0.25], max=[-0.24, 0.25]}",
            "sets.right={type=\"box\", min=[0.24, -0.25], max=[0.25, 0.25]}",
        ],
    );
}
