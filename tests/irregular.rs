//! Perturbed point arrangements (pdfem::pd::irregular): no ghost forces under a
//! uniform strain, momentum, the coupled plate's exactness, seeds.
#![allow(clippy::needless_range_loop)]

use pdfem::case::build::setup;
use pdfem::case::CaseSpec;
use pdfem::coupling::NodeKind;
use pdfem::solver::statics::{solve, Method, RigidFit};

fn example(path: &str, sets: &[&str]) -> CaseSpec {
    let text = std::fs::read_to_string(path).unwrap();
    pdfem::case::apply_overrides(
        &text,
        path,
        &sets.iter().map(|s| s.to_string()).collect::<Vec<_>>(),
    )
    .unwrap()
}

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
