//! Coupling: FEM elements, shared-node PD–FEM coupling, static solvers.

mod common;

use pdfem::case::build::setup;
use pdfem::case::Case;
use pdfem::solver::statics::{solve, Method};

fn example(path: &str, sets: &[&str]) -> Case {
    let text = std::fs::read_to_string(path).unwrap();
    if sets.is_empty() {
        Case::from_toml(&text, path).unwrap()
    } else {
        pdfem::case::apply_overrides(
            &text,
            path,
            &sets.iter().map(|s| s.to_string()).collect::<Vec<_>>(),
        )
        .unwrap()
    }
}

#[test]
fn plate_tension_coupled_direct_is_exact() {
    let case = example("examples/plate_tension.toml", &[]);
    let su = setup::<2>(&case).unwrap();
    let sol = solve(&su.model, &su.loading, Method::Direct, 1e-12).unwrap();
    let (p, e, nu) = (200e6, 200e9, 1.0 / 3.0);
    let (mut ex, mut ey) = (0.0f64, 0.0f64);
    for i in su.model.nodes() {
        let x = su.model.grid.position(i);
        let (ux, uy) = (p * x[0] / e, -nu * p * x[1] / e);
        ex = ex.max(((sol.u[0][i] - ux) / ux).abs());
        ey = ey.max(((sol.u[1][i] - uy) / uy).abs());
    }
    println!("direct: {} unknowns, {} nonzeros, {:.3} s, residual {:.2e}; max rel error x {ex:.2e}, y {ey:.2e}", sol.unknowns, sol.nonzeros, sol.wall_s, sol.relative_residual);
    assert!(ex < 1e-9 && ey < 1e-9);
}
