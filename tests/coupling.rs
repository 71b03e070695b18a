//! Coupling: FEM elements, shared-node PD–FEM coupling, static solvers.
#![allow(clippy::needless_range_loop)]

use crate::common;

use pdfem::case::build::setup;
use pdfem::case::CaseSpec;
use pdfem::solver::statics::{solve, Method};

fn example(path: &str, sets: &[&str]) -> CaseSpec {
    let text = std::fs::read_to_string(path).unwrap();
    if sets.is_empty() {
        CaseSpec::from_toml(&text, path).unwrap()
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

use common::*;
use pdfem::bc::{Constraint, Loading, NodalLoad, Prescribed, Ramp};
use pdfem::coupling::{BoundaryFace, FemLayout, Model, ModelSpec};
use pdfem::fem::LatticeElement;
use pdfem::geometry::Shape;
use pdfem::material::{micromodulus, Fracture, Kernel, Setting};

/// Eigenvalues of a symmetric matrix (row-major n × n) by cyclic Jacobi rotations.
fn symmetric_eigenvalues(mut a: Vec<f64>, n: usize) -> Vec<f64> {
    for _ in 0..100 {
        let off: f64 = (0..n)
            .flat_map(|i| (0..n).filter(move |&j| j != i).map(move |j| (i, j)))
            .map(|(i, j)| a[i * n + j].powi(2))
            .sum();
        if off < 1e-30 * (0..n).map(|i| a[i * n + i].powi(2)).sum::<f64>() {
            break;
        }
        for p in 0..n {
            for q in p + 1..n {
                if a[p * n + q].abs() < 1e-300 {
                    continue;
                }
                let theta = (a[q * n + q] - a[p * n + p]) / (2.0 * a[p * n + q]);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let (c, s) = (1.0 / (t * t + 1.0).sqrt(), t / (t * t + 1.0).sqrt());
                for k in 0..n {
                    let (akp, akq) = (a[k * n + p], a[k * n + q]);
                    a[k * n + p] = c * akp - s * akq;
                    a[k * n + q] = s * akp + c * akq;
                }
                for k in 0..n {
                    let (apk, aqk) = (a[p * n + k], a[q * n + k]);
                    a[p * n + k] = c * apk - s * aqk;
                    a[q * n + k] = s * apk + c * aqk;
                }
            }
        }
    }
    (0..n).map(|i| a[i * n + i]).collect()
}

fn element_checks<const D: usize>(setting: Setting, zero_modes: usize) {
    let dx = 0.01;
    let el = LatticeElement::<D>::new(setting, 200e9, setting.poisson_ratio().unwrap_or(0.0), dx);
    let n = el.dofs();
    let eig = symmetric_eigenvalues(el.stiffness.clone(), n);
    let kmax = eig.iter().fold(0.0f64, |a, &e| a.max(e.abs()));
    let zeros = eig.iter().filter(|e| e.abs() < 1e-10 * kmax).count();
    assert_eq!(zeros, zero_modes, "{setting:?}: eigenvalues {eig:?}");
    assert!(
        eig.iter().all(|&e| e > -1e-10 * kmax),
        "stiffness must be positive semi-definite"
    );
    // Rigid-body modes: translations and infinitesimal rotations carry zero energy.
    let mut modes: Vec<Vec<f64>> = (0..D)
        .map(|d| (0..n).map(|k| if k % D == d { 1.0 } else { 0.0 }).collect())
        .collect();
    for p in 0..D {
        for q in p + 1..D {
            modes.push(
                (0..n)
                    .map(|k| {
                        let (a, d) = (k / D, k % D);
                        let x: Vec<f64> = el.corners[a].iter().map(|&c| c as f64 * dx).collect();
                        if d == p {
                            -x[q]
                        } else if d == q {
                            x[p]
                        } else {
                            0.0
                        }
                    })
                    .collect(),
            );
        }
    }
    for m in &modes {
        let e: f64 = (0..n)
            .map(|i| m[i] * (0..n).map(|j| el.stiffness[i * n + j] * m[j]).sum::<f64>())
            .sum();
        assert!(e.abs() < 1e-12 * kmax, "rigid mode energy {e}");
    }
    // Patch test on one element: a linear field gives the exact constant strain.
    let grad = [
        [1e-3, 2e-4, -3e-4],
        [5e-4, -2e-3, 1e-4],
        [-1e-4, 3e-4, 7e-4],
    ];
    let u: Vec<f64> = (0..n)
        .map(|k| {
            (0..D)
                .map(|b| grad[k % D][b] * el.corners[k / D][b] as f64 * dx)
                .sum()
        })
        .collect();
    let nv = el.b_centre.len() / n;
    for s in 0..nv {
        let eps: f64 = (0..n).map(|j| el.b_centre[s * n + j] * u[j]).sum();
        let exact = if s < D {
            grad[s][s]
        } else {
            let (p, q) = pdfem::fem::element::shear_pairs(D)[s - D];
            grad[p][q] + grad[q][p]
        };
        assert!((eps - exact).abs() < 1e-15, "strain {s}: {eps} vs {exact}");
    }
}

#[test]
fn fem_elements_pass_rigid_body_zero_mode_and_patch_checks() {
    element_checks::<1>(Setting::Bar { area: 1e-4 }, 1);
    element_checks::<2>(Setting::PlaneStress { thickness: 0.01 }, 3);
    element_checks::<2>(Setting::PlaneStrain { thickness: 0.01 }, 3);
    element_checks::<3>(Setting::Solid, 6);
}

fn fem_box<const D: usize>(n: usize, layer: usize, kernel: Kernel, calibrate: bool) -> Model<D> {
    let dx = 0.01;
    let setting = setting_for(D);
    let spec = ModelSpec {
        arrangement: pdfem::lattice::Arrangement::Regular,
        body: Shape::cuboid(&vec![0.0; D], &vec![n as f64 * dx; D]),
        spacing: dx,
        horizon: 3.0 * dx,
        material: material(setting, Fracture::None),
        kernel,
        setting,
        fem: FemLayout {
            layer: layer as f64 * dx,
            faces: BoundaryFace::all(D),
            regions: vec![],
        },
        cracks: vec![],
        no_fail: vec![],
        calibrate,
        surface_correction: false,
        formulation: Default::default(),
        adaptive: None,
        coarsen: None,
    };
    Model::build(&spec).unwrap()
}

#[test]
fn fem_patch_test_on_a_mesh_gives_zero_interior_force() {
    fn check<const D: usize>(n: usize) {
        // All-FEM body: every node is an FEM node.
        let m: Model<D> = fem_box(n, n, Kernel::Constant, false);
        assert_eq!(m.counts().0, 0);
        let mut u: [Vec<f64>; D] = std::array::from_fn(|_| vec![0.0; m.slots()]);
        for i in m.nodes() {
            let x = m.grid.position(i);
            for d in 0..D {
                u[d][i] = 1e-4 * (d as f64 + 1.0)
                    + (0..D)
                        .map(|b| (1e-3 * (b + 2 * d + 1) as f64) * x[b])
                        .sum::<f64>();
            }
        }
        let mut f: [Vec<f64>; D] = std::array::from_fn(|_| vec![0.0; m.slots()]);
        m.linear_force(&u, &mut f);
        let scale = m
            .fem
            .element
            .stiffness
            .iter()
            .fold(0.0f64, |a, v| a.max(v.abs()))
            * 1e-3
            * 0.01;
        for i in m.nodes() {
            let interior = (0..D).all(|d| {
                let x = m.grid.position(i)[d];
                x > 0.01 && x < (n as f64 - 1.0) * 0.01
            });
            if interior {
                for d in 0..D {
                    assert!(
                        f[d][i].abs() < 1e-12 * scale,
                        "interior FEM force {}",
                        f[d][i]
                    );
                }
            }
        }
    }
    check::<1>(12);
    check::<2>(8);
    check::<3>(5);
}

/// Linearised PD force density (N/m³) that the continuum integral of `kernel` gives
/// under `u_a = ½ H_abc x_b x_c`, against the Navier–Cauchy value of the equivalent
/// solid. Returns (continuum error, lattice-sum error, calibrated lattice-sum error),
/// each relative to the Navier value's magnitude.
fn quadratic_field_errors<const D: usize>(kernel: Kernel) -> (f64, f64, f64) {
    let setting = setting_for(D);
    let (e, dx) = (E, 0.01);
    let delta = 3.0 * dx;
    // A general quadratic field, small enough to stay linear.
    let h = |a: usize, b: usize, c: usize| {
        1e-2 * (1.0 + a as f64 + 0.5 * b as f64 * c as f64 + 0.25 * (b + c) as f64)
    };
    let nu = setting.poisson_ratio().unwrap_or(0.0);
    let mu = e / (2.0 * (1.0 + nu));
    let lambda = match setting {
        Setting::PlaneStress { .. } => e * nu / (1.0 - nu * nu),
        _ => e * nu / ((1.0 + nu) * (1.0 - 2.0 * nu)),
    };
    let navier: [f64; D] = std::array::from_fn(|d| {
        if D == 1 {
            e * h(0, 0, 0)
        } else {
            (lambda + mu) * (0..D).map(|a| h(a, a, d)).sum::<f64>()
                + mu * (0..D).map(|b| h(d, b, b)).sum::<f64>()
        }
    });
    let scale = navier.iter().map(|v| v * v).sum::<f64>().sqrt();
    // Continuum: ½ ∫ c g(ξ)/|ξ| (n·(ξᵀHξ)) n dV, done in polar/spherical quadrature.
    let c0 = micromodulus(kernel, setting, e, delta);
    let mut cont = [0.0; D];
    for d in 0..D {
        let f = |dir: &[f64], r: f64| -> f64 {
            let xi: Vec<f64> = dir.iter().map(|v| v * r).collect();
            let eta: Vec<f64> = (0..D)
                .map(|a| {
                    0.5 * (0..D)
                        .flat_map(|b| (0..D).map(move |c| (b, c)))
                        .map(|(b, c)| h(a, b, c) * xi[b] * xi[c])
                        .sum::<f64>()
                })
                .collect();
            let proj: f64 = (0..D).map(|a| dir[a] * eta[a]).sum();
            c0 * kernel.shape(r, delta) / r * proj * dir[d]
        };
        cont[d] = directional_integral::<D>(setting, delta, f);
    }
    let cont_err = (0..D)
        .map(|d| (cont[d] - navier[d]).powi(2))
        .sum::<f64>()
        .sqrt()
        / scale;
    let lattice = |calibrate: bool| -> f64 {
        let n = 13;
        let m: Model<D> = pd_box(
            [n; D],
            dx,
            kernel,
            setting,
            Fracture::None,
            vec![],
            calibrate,
        );
        let mut u: [Vec<f64>; D] = std::array::from_fn(|_| vec![0.0; m.slots()]);
        for i in m.nodes() {
            let x = m.grid.position(i);
            for a in 0..D {
                u[a][i] = 0.5
                    * (0..D)
                        .flat_map(|b| (0..D).map(move |c| (b, c)))
                        .map(|(b, c)| h(a, b, c) * x[b] * x[c])
                        .sum::<f64>();
            }
        }
        let mut f: [Vec<f64>; D] = std::array::from_fn(|_| vec![0.0; m.slots()]);
        m.linear_force(&u, &mut f);
        let centre = m.grid.slot_of_cell([n / 2; D]);
        assert!(complete_horizon(&m, centre));
        (0..D)
            .map(|d| (f[d][centre] / m.volume - navier[d]).powi(2))
            .sum::<f64>()
            .sqrt()
            / scale
    };
    (cont_err, lattice(false), lattice(true))
}

/// ∫_H f(n, |ξ|) dV over the horizon, n the unit direction.
fn directional_integral<const D: usize>(
    setting: Setting,
    delta: f64,
    f: impl Fn(&[f64], f64) -> f64,
) -> f64 {
    use pdfem::quadrature::gauss_legendre;
    use std::f64::consts::PI;
    let radial = gauss_legendre(24, 0.0, delta);
    match setting {
        Setting::Bar { area } => radial
            .iter()
            .map(|&(r, w)| w * area * (f(&[1.0], r) + f(&[-1.0], r)))
            .sum(),
        Setting::PlaneStress { thickness: h } | Setting::PlaneStrain { thickness: h } => {
            let th = gauss_legendre(24, 0.0, 2.0 * PI);
            th.iter()
                .map(|&(t, wt)| {
                    wt * radial
                        .iter()
                        .map(|&(r, w)| w * h * r * f(&[t.cos(), t.sin()], r))
                        .sum::<f64>()
                })
                .sum()
        }
        Setting::Solid => {
            let th = gauss_legendre(24, 0.0, 2.0 * PI);
            let ph = gauss_legendre(24, 0.0, PI);
            th.iter()
                .map(|&(t, wt)| {
                    wt * ph
                        .iter()
                        .map(|&(p, wp)| {
                            let dir = [p.sin() * t.cos(), p.sin() * t.sin(), p.cos()];
                            wp * p.sin()
                                * radial
                                    .iter()
                                    .map(|&(r, w)| w * r * r * f(&dir, r))
                                    .sum::<f64>()
                        })
                        .sum::<f64>()
                })
                .sum()
        }
    }
}

#[test]
fn quadratic_field_force_matches_navier_cauchy() {
    for kernel in [Kernel::Constant, Kernel::LongRange] {
        let r1 = quadratic_field_errors::<1>(kernel);
        let r2 = quadratic_field_errors::<2>(kernel);
        let r3 = quadratic_field_errors::<3>(kernel);
        for (d, (c, l, lc)) in [(1, r1), (2, r2), (3, r3)] {
            println!("{:>10} {d}D: continuum error {c:.1e}, lattice-sum error {:.2} %, calibrated lattice-sum error {:.2} %", kernel.name(), 100.0 * l, 100.0 * lc);
            // The continuum integral of either kernel is the Navier–Cauchy operator.
            assert!(c < 1e-10, "{kernel:?} {d}D continuum error {c:e}");
        }
        // The two-factor calibration matches the lattice's fourth moment to the
        // continuum's: the quadratic-field force becomes exact in every dimension.
        for (d, r) in [(1, r1), (2, r2), (3, r3)] {
            assert!(r.2 < 1e-10, "{kernel:?} {d}D calibrated error {}", r.2);
        }
    }
}

/// A 1D bar of `n` nodes, FEM `layer` nodes deep at both ends, PD between.
fn coupled_bar(n: usize, layer: usize, kernel: Kernel, calibrate: bool) -> Model<1> {
    let dx = 0.01;
    let setting = Setting::Bar { area: 1e-4 };
    let spec = ModelSpec {
        arrangement: pdfem::lattice::Arrangement::Regular,
        body: Shape::cuboid(&[0.0], &[n as f64 * dx]),
        spacing: dx,
        horizon: 3.0 * dx,
        material: material(setting, Fracture::None),
        kernel,
        setting,
        fem: FemLayout {
            layer: layer as f64 * dx,
            faces: BoundaryFace::all(1),
            regions: vec![],
        },
        cracks: vec![],
        no_fail: vec![],
        calibrate,
        surface_correction: false,
        formulation: Default::default(),
        adaptive: None,
        coarsen: None,
    };
    Model::build(&spec).unwrap()
}

fn fix_first_node(m: &Model<1>) -> Loading<1> {
    let first = m.nodes().next().unwrap();
    Loading {
        constraints: vec![Constraint {
            slots: vec![first],
            axis: 0,
            kind: Prescribed::Displacement,
            value: 0.0,
            ramp: Ramp::Constant,
        }],
        loads: vec![],
    }
}

/// The Fig. 1 bar held at its first node and pulled by 10 kN at its last, solved by
/// `method`; returns the solution and the largest relative error against the exact
/// `u = F (x − x₁)/(EA)`.
fn end_loaded_bar(
    m: &Model<1>,
    method: Method,
    tol: f64,
) -> (pdfem::solver::statics::StaticSolution<1>, f64) {
    let mut loading = fix_first_node(m);
    let last = m.nodes().last().unwrap();
    let force = 1.0e4;
    loading.loads.push(NodalLoad {
        forces: vec![(last, [force])],
        ramp: Ramp::Constant,
    });
    let sol = solve(m, &loading, method, tol).unwrap();
    let x1 = m.grid.position(m.nodes().next().unwrap())[0];
    let ea = E * 1e-4;
    let worst = m
        .nodes()
        .skip(1)
        .map(|i| {
            let exact = force * (m.grid.position(i)[0] - x1) / ea;
            ((sol.u[0][i] - exact) / exact).abs()
        })
        .fold(0.0f64, f64::max);
    (sol, worst)
}

#[test]
fn coupled_bar_of_fig_1_is_exact_under_an_end_load() {
    // PD in the middle, FEM at both ends, end force F: u = F (x − x₁)/(EA) at every
    // node, with no ghost forces at the two interfaces.
    for kernel in [Kernel::Constant, Kernel::LongRange] {
        let m = coupled_bar(60, 3, kernel, false);
        let (pd, fem) = m.counts();
        assert!(pd > 0 && fem > 0);
        let (_, worst) = end_loaded_bar(&m, Method::Direct, 1e-14);
        println!(
            "Fig. 1 bar, {}: max relative error {worst:.2e}",
            kernel.name()
        );
        assert!(worst < 1e-12, "{kernel:?}: {worst:e}");
    }
}

#[test]
fn coupled_bar_under_body_force_matches_the_quadratic_closed_form() {
    // −E u'' = b, u(x₁) = 0, E u'(L) = 0 (the free end's cell face at L):
    // u = (b/E) (L (x − x₁) − (x² − x₁²)/2). Constant kernel: its 1D lattice sum is
    // exact; long-range: exact once calibrated (and 13.6 % soft in the PD part if not).
    for (kernel, calibrate) in [(Kernel::Constant, false), (Kernel::LongRange, true)] {
        let n = 60;
        let m = coupled_bar(n, 3, kernel, calibrate);
        let mut loading = fix_first_node(&m);
        let b = 7.85e4 * 9.81;
        loading.loads.push(NodalLoad {
            forces: m.nodes().map(|i| (i, [b * m.volume])).collect(),
            ramp: Ramp::Constant,
        });
        let sol = solve(&m, &loading, Method::Direct, 1e-14).unwrap();
        let l = n as f64 * 0.01;
        let x1 = m.grid.position(m.nodes().next().unwrap())[0];
        let mut worst = 0.0f64;
        for i in m.nodes().skip(1) {
            let x = m.grid.position(i)[0];
            let exact = b / E * (l * (x - x1) - 0.5 * (x * x - x1 * x1));
            worst = worst.max(((sol.u[0][i] - exact) / exact).abs());
        }
        println!(
            "body-force bar, {} (calibrated {calibrate}): max relative error {worst:.2e}",
            kernel.name()
        );
        assert!(worst < 1e-10, "{kernel:?}: {worst:e}");
    }
}

#[test]
fn coupled_block_in_3d_is_exact_under_uniaxial_tension() {
    let case = example(
        "examples/plate_tension.toml",
        &[
            "model.setting=\"3d\"",
            "lattice.spacing=0.01",
            "geometry.body={type=\"box\", min=[-0.07,-0.07,-0.07], max=[0.07,0.07,0.07]}",
            "sets.left={type=\"box\", min=[-0.07,-0.07,-0.07], max=[-0.06,0.07,0.07]}",
            "sets.right={type=\"box\", min=[0.06,-0.07,-0.07], max=[0.07,0.07,0.07]}",
            "load.0.traction=[-200.0e6, 0.0, 0.0]",
            "load.1.traction=[200.0e6, 0.0, 0.0]",
            "reference.origin=[0.0, 0.0, 0.0]",
            "material.poisson_ratio=0.25",
        ],
    );
    let su = setup::<3>(&case).unwrap();
    let (pd, fem) = su.model.counts();
    assert!(pd > 0 && fem > 0);
    let sol = solve(&su.model, &su.loading, Method::Direct, 1e-12).unwrap();
    let errs = pdfem::simulation::reference_errors(&case, &su.model, &sol.u, true)
        .unwrap()
        .unwrap();
    println!("3D block ({pd} PD points, {fem} FEM nodes): {errs:?}");
    for (key, v) in [
        ("max_rel_error_x", errs.max_rel_error_x),
        ("max_rel_error_y", errs.max_rel_error_y),
        ("max_rel_error_z", errs.max_rel_error_z),
        ("max_norm_error", Some(errs.max_norm_error)),
    ] {
        let v = v.unwrap_or_else(|| panic!("{key} missing"));
        assert!(v < 1e-9, "{key} = {v:e}");
    }
}

fn run_example(path: &str, sets: &[&str]) -> pdfem::simulation::Summary {
    run_example_in(path, sets, &sets.len().to_string())
}

/// [`run_example`] into a folder named by `tag`, for tests that run one example with
/// as many overrides in several ways.
fn run_example_in(path: &str, sets: &[&str], tag: &str) -> pdfem::simulation::Summary {
    let case = example(path, sets);
    let out = std::env::temp_dir().join(format!("pdfem-test-{}-{tag}", case.name));
    let _ = std::fs::remove_dir_all(&out);
    pdfem::simulation::run(
        &case,
        &pdfem::simulation::RunOptions {
            out,
            quiet: true,
            ..Default::default()
        },
    )
    .unwrap()
    .summary
}

fn reference_figure(summary: &pdfem::simulation::Summary, key: &str) -> f64 {
    let r = summary.reference.as_ref().expect("a reference section");
    match key {
        "max_rel_error_x" => r.max_rel_error_x,
        "max_rel_error_y" => r.max_rel_error_y,
        "max_rel_error_z" => r.max_rel_error_z,
        "max_norm_error" => Some(r.max_norm_error),
        _ => None,
    }
    .unwrap_or_else(|| panic!("{key} missing"))
}

#[test]
fn plate_tension_coupled_adr_beats_the_papers_figures() {
    let s = run_example(
        "examples/plate_tension.toml",
        &["solver={type=\"adr\", stopping=\"increment\"}"],
    );
    let (x, y) = (
        reference_figure(&s, "max_rel_error_x"),
        reference_figure(&s, "max_rel_error_y"),
    );
    println!("coupled ADR: x {x:.2e}, y {y:.2e}");
    // The paper: 3.7e-5 in x, 1.0e-4 in y with the same stopping rule (1e-10 m).
    assert!(x <= 3.7e-5 && y <= 1.0e-4);
}

#[test]
fn a_converged_adr_answer_does_not_hang_on_the_summation_order() {
    // The coupled plate is exact (the direct solve is within 1e-10), so what ADR leaves
    // is its own convergence error. Summing each point's bonds in opposite pairs
    // (model.symmetric_sums) changes the force sums in the last bits only. Under the
    // default rule (out-of-balance force 1e-8 of the loads and reactions, damping from
    // the Rayleigh quotient along the increment) the two must stop at the same
    // iteration with the same error to 1e-3 of itself. The paper's rule (1e-10 m, the
    // local damping estimate) moved it 1.6x (x: 1.31e-5 against 8.26e-6;
    // docs/validation.md).
    let figures = |paired: bool, rule: &str| {
        let sums = format!("model.symmetric_sums={paired}");
        let s = run_example_in(
            "examples/plate_tension.toml",
            &[rule, &sums],
            &format!("order-{paired}-{}", rule.len()),
        );
        let f: Vec<f64> = ["max_rel_error_x", "max_rel_error_y", "max_norm_error"]
            .iter()
            .map(|k| reference_figure(&s, k))
            .collect();
        (f, s.steps)
    };
    let default = "solver={type=\"adr\"}";
    let (plain, its) = figures(false, default);
    let (paired, its_paired) = figures(true, default);
    let e = |v: &[f64]| {
        v.iter()
            .map(|x| format!("{x:.6e}"))
            .collect::<Vec<_>>()
            .join(" ")
    };
    println!(
        "default rule: {} in {its} iterations, paired {} in {its_paired}",
        e(&plain),
        e(&paired)
    );
    let (a, _) = figures(false, "solver={type=\"adr\", stopping=\"increment\"}");
    let (b, _) = figures(true, "solver={type=\"adr\", stopping=\"increment\"}");
    println!("paper's rule: {}, paired {}", e(&a), e(&b));
    assert_eq!(its, its_paired);
    for (p, q) in plain.iter().zip(&paired) {
        // Converged: the error is about the tolerance (5e-8 in the norm at 1e-8), and
        // the same figure both ways.
        assert!(
            *p < 1e-6 && (p - q).abs() <= 1e-3 * p,
            "{p:e} against {q:e}"
        );
    }
}

#[test]
fn plate_tension_pure_pd_reproduces_the_papers_baseline() {
    // Paper: 3.38 % (x), 9.82 % (y); an independent implementation: 3.37 %, 9.83 %
    // (docs/model.md §5.1). Within a few tenths of a percent, largest at corners and edges.
    let s = run_example("examples/plate_tension_pd.toml", &[]);
    let (x, y) = (
        reference_figure(&s, "max_rel_error_x"),
        reference_figure(&s, "max_rel_error_y"),
    );
    println!(
        "pure PD, long-range + surface correction: x {:.3} %, y {:.3} %",
        100.0 * x,
        100.0 * y
    );
    assert!((x - 0.0338).abs() < 0.002 && (y - 0.0982).abs() < 0.002);
    for (kernel, ex, ey) in [("long-range", 0.158, 0.193), ("constant", 0.057, 0.110)] {
        let k = format!("model.kernel=\"{kernel}\"");
        let s = run_example(
            "examples/plate_tension_pd.toml",
            &["model.surface_correction=false", &k],
        );
        let (x, y) = (
            reference_figure(&s, "max_rel_error_x"),
            reference_figure(&s, "max_rel_error_y"),
        );
        println!(
            "pure PD, {kernel}, uncorrected: x {:.2} %, y {:.2} %",
            100.0 * x,
            100.0 * y
        );
        assert!((x - ex).abs() < 0.003 && (y - ey).abs() < 0.003);
    }
}

#[test]
fn calibrated_models_have_the_classical_expansion_energy() {
    fn check<const D: usize>(kernel: Kernel) {
        let setting = setting_for(D);
        let m: Model<D> = pd_box([9; D], 0.01, kernel, setting, Fracture::None, vec![], true);
        // ¼ Σ_k coef_k |ξ_k| s² / V at a complete-horizon point, s = 1.
        let w: f64 = m
            .bonds
            .stencil
            .offsets
            .iter()
            .enumerate()
            .map(|(k, o)| 0.25 * m.bonds.coef[k] * o.length / m.volume)
            .sum();
        let exact = setting.expansion_energy_density(E, 1.0);
        println!(
            "{} {D}D: calibration factors {:?}, W / W_classical = {:.15}",
            kernel.name(),
            m.calibration,
            w / exact
        );
        assert!((w / exact - 1.0).abs() < 1e-12);
    }
    for kernel in [Kernel::Constant, Kernel::LongRange] {
        check::<1>(kernel);
        check::<2>(kernel);
        check::<3>(kernel);
    }
}

/// Largest |a − b| over the nodes, relative to the largest |b|.
fn max_rel_diff<const D: usize>(m: &Model<D>, a: &[Vec<f64>; D], b: &[Vec<f64>; D]) -> f64 {
    let (mut num, mut den) = (0.0f64, 0.0f64);
    for i in m.nodes() {
        for d in 0..D {
            num = num.max((a[d][i] - b[d][i]).abs());
            den = den.max(b[d][i].abs());
        }
    }
    num / den
}

/// The Krylov path (BiCGSTAB with the multigrid V-cycle) against the direct solve, on
/// the coupled plate at three sizes, the pure-PD plate, the plate with a hole under
/// prescribed edge displacements, and the coupled 3D block. Multigrid's point is that
/// its iteration count does not grow with the lattice: 50² to 200² may add at most 5.
/// At a relative residual of 1e-11 the solutions must agree to 1e-8 (the condition
/// number of these stiffness matrices is below 1e3 per decade of residual here; the
/// measured differences are ~1e-10).
#[test]
fn krylov_multigrid_matches_direct_with_size_independent_iterations() {
    let mut its = Vec::new();
    for (side, dx) in [(50, "0.02"), (100, "0.01"), (200, "0.005")] {
        let case = example(
            "examples/plate_tension.toml",
            &[
                &format!("lattice.spacing={dx}"),
                &format!(
                    "sets.left={{type=\"box\", min=[-0.5,-0.5], max=[{},0.5]}}",
                    -0.5 + 1.0 / side as f64
                ),
                &format!(
                    "sets.right={{type=\"box\", min=[{},-0.5], max=[0.5,0.5]}}",
                    0.5 - 1.0 / side as f64
                ),
            ],
        );
        let su = setup::<2>(&case).unwrap();
        let k = solve(&su.model, &su.loading, Method::Krylov, 1e-11).unwrap();
        // The coupled plate reproduces uniaxial tension exactly (direct solve: 1e-10),
        // so the exact field stands in for the direct solution at every size.
        let (p, e, nu) = (200e6, 200e9, 1.0 / 3.0);
        let exact: [Vec<f64>; 2] = std::array::from_fn(|d| {
            (0..su.model.slots())
                .map(|i| {
                    let x = su.model.grid.position(i);
                    if d == 0 {
                        p * x[0] / e
                    } else {
                        -nu * p * x[1] / e
                    }
                })
                .collect()
        });
        let diff = max_rel_diff(&su.model, &k.u, &exact);
        println!(
            "coupled plate {side}²: {} unknowns, {} iterations, {:.3} s, residual {:.1e}, |u − u_exact|/|u| {diff:.1e}",
            k.unknowns, k.iterations, k.wall_s, k.relative_residual
        );
        assert!(
            k.relative_residual < 1e-10 && diff < 1e-8,
            "{side}²: {diff:e}"
        );
        its.push(k.iterations);
    }
    assert!(
        its[2] <= its[0] + 5 && its[2] <= 30,
        "iterations grow with the lattice: {its:?}"
    );
    // The hole plate, held in x at the bottom so that it cannot slide.
    let hole = std::fs::read_to_string("examples/hole_plate.toml").unwrap()
        + "\n[[bc]]\nset = \"bottom\"\naxis = \"x\"\nkind = \"displacement\"\nvalue = 0.0\n";
    let sets = [
        "bc.0.value=1e-5".to_string(),
        "bc.1.value=-1e-5".to_string(),
    ];
    for (path, case) in [
        (
            "examples/plate_tension_pd.toml",
            example("examples/plate_tension_pd.toml", &[]),
        ),
        (
            "hole plate",
            pdfem::case::apply_overrides(&hole, "hole_plate.toml", &sets).unwrap(),
        ),
    ] {
        let su = setup::<2>(&case).unwrap();
        let k = solve(&su.model, &su.loading, Method::Krylov, 1e-11).unwrap();
        let d = solve(&su.model, &su.loading, Method::Direct, 1e-12).unwrap();
        let diff = max_rel_diff(&su.model, &k.u, &d.u);
        println!("{path}: {} iterations, |Δu|/|u| {diff:.1e}", k.iterations);
        assert!(k.iterations <= 30 && diff < 1e-8, "{path}: {diff:e}");
    }
    let case = example(
        "examples/plate_tension.toml",
        &[
            "model.setting=\"3d\"",
            "lattice.spacing=0.01",
            "geometry.body={type=\"box\", min=[-0.1,-0.1,-0.1], max=[0.1,0.1,0.1]}",
            "sets.left={type=\"box\", min=[-0.1,-0.1,-0.1], max=[-0.09,0.1,0.1]}",
            "sets.right={type=\"box\", min=[0.09,-0.1,-0.1], max=[0.1,0.1,0.1]}",
            "load.0.traction=[-200.0e6, 0.0, 0.0]",
            "load.1.traction=[200.0e6, 0.0, 0.0]",
            "reference.origin=[0.0, 0.0, 0.0]",
            "material.poisson_ratio=0.25",
        ],
    );
    let su = setup::<3>(&case).unwrap();
    let k = solve(&su.model, &su.loading, Method::Krylov, 1e-11).unwrap();
    let d = solve(&su.model, &su.loading, Method::Direct, 1e-12).unwrap();
    let diff = max_rel_diff(&su.model, &k.u, &d.u);
    println!(
        "3D block: {} unknowns, {} iterations, |Δu|/|u| {diff:.1e}",
        k.unknowns, k.iterations
    );
    assert!(k.iterations <= 30 && diff < 1e-8, "3D: {diff:e}");
}

/// A plate pulled in y and held in y only can still slide in x: the solver pins that
/// one free rigid motion (and no more), and both solvers then agree.
#[test]
fn static_solve_pins_exactly_the_rigid_motions_the_constraints_leave_free() {
    let case = example(
        "examples/hole_plate.toml",
        &["bc.0.value=1e-5", "bc.1.value=-1e-5"],
    );
    let su = setup::<2>(&case).unwrap();
    let d = solve(&su.model, &su.loading, Method::Direct, 1e-12).unwrap();
    let k = solve(&su.model, &su.loading, Method::Krylov, 1e-11).unwrap();
    assert_eq!((d.pinned, k.pinned), (1, 1));
    assert!(!d.rigid_modes_removed);
    let diff = max_rel_diff(&su.model, &k.u, &d.u);
    println!(
        "held in y only: 1 pin, residuals {:.1e} / {:.1e}, |Δu|/|u| {diff:.1e}",
        d.relative_residual, k.relative_residual
    );
    assert!(diff < 1e-8);
    // The free-body plate of example 1 needs all three.
    let su = setup::<2>(&example("examples/plate_tension.toml", &[])).unwrap();
    assert_eq!(
        solve(&su.model, &su.loading, Method::Krylov, 1e-10)
            .unwrap()
            .pinned,
        3
    );
}

/// The Krylov path in 1D too (the multigrid's coarse levels are bar elements): the Fig. 1
/// bar of 2000 nodes under an end load, against the exact linear field.
#[test]
fn krylov_multigrid_solves_the_coupled_bar() {
    let m = coupled_bar(2000, 3, Kernel::LongRange, false);
    let (sol, worst) = end_loaded_bar(&m, Method::Krylov, 1e-12);
    println!(
        "1D bar, Krylov: {} iterations, max relative error {worst:.2e}",
        sol.iterations
    );
    assert!(
        sol.iterations <= 30 && worst < 1e-8,
        "{} iterations, {worst:e}",
        sol.iterations
    );
}
