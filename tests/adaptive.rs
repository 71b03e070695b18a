//! Adaptive coupling (docs/model.md §9): FEM nodes that turn into PD points keep the
//! patch test exact, a run started mostly FEM finds the fixed layout's peak force and
//! crack path, the crack never outruns the PD zone, and bad `[adaptive]` input is
//! refused with the key named.

use pdfem::bc::{Constraint, Loading, Prescribed, Ramp};
use pdfem::case::{apply_overrides_text, CaseSpec};
use pdfem::coupling::{
    AdaptiveSpec, BoundaryFace, Coarsening, FemLayout, Model, ModelSpec, NodeKind,
};
use pdfem::geometry::Shape;
use pdfem::material::{Fracture, Kernel, Material, Setting};
use pdfem::simulation::{run, RunOptions, RunResult};
use pdfem::solver::statics::{solve, Method};
use std::path::PathBuf;

const E: f64 = 200e9;

/// A coupled box of `n` nodes a side (FEM layer 3Δ on every face) that starts PD only
/// in a ball at its centre.
fn adaptive_box<const D: usize>(n: usize, setting: Setting, kernel: Kernel) -> Model<D> {
    adaptive_box_graded(n, setting, kernel, None)
}

fn adaptive_box_graded<const D: usize>(
    n: usize,
    setting: Setting,
    kernel: Kernel,
    coarsen: Option<Coarsening>,
) -> Model<D> {
    let dx = 1e-3;
    let side = n as f64 * dx;
    let centre = vec![0.5 * side; D];
    let spec = ModelSpec {
        arrangement: pdfem::lattice::Arrangement::Regular,
        body: Shape::cuboid(&vec![0.0; D], &vec![side; D]),
        spacing: dx,
        horizon: 3.0 * dx,
        material: Material {
            youngs_modulus: E,
            poisson_ratio: setting.poisson_ratio().unwrap_or(0.0),
            density: 7850.0,
            fracture: Fracture::CriticalStretch(0.01),
        },
        kernel,
        setting,
        fem: FemLayout {
            layer: 3.0 * dx,
            faces: BoundaryFace::all(D),
            regions: vec![],
        },
        cracks: vec![],
        no_fail: vec![],
        calibrate: false,
        surface_correction: false,
        formulation: Default::default(),
        adaptive: Some(AdaptiveSpec {
            kappa: 0.5,
            margin: 6.0 * dx,
            every: 1,
            initial_pd: vec![Shape::Ball {
                center: centre,
                radius: 4.0 * dx,
            }],
        }),
        coarsen,
    };
    Model::<D>::build(&spec).expect("valid adaptive model")
}

/// Uniaxial stress along x at strain `eps`: `u_x = ε x`, the others `−ν ε x_d`.
fn uniform_tension<const D: usize>(m: &Model<D>, eps: f64, nu: f64) -> [Vec<f64>; D] {
    let mut u: [Vec<f64>; D] = std::array::from_fn(|_| vec![0.0; m.slots()]);
    for i in m.nodes() {
        let x = m.grid.position(i);
        u[0][i] = eps * x[0];
        for d in 1..D {
            u[d][i] = -nu * eps * x[d];
        }
    }
    u
}

/// Largest nodal force (N) at nodes more than one spacing inside the bounding box
/// (the outer rows carry the traction that the uniform field needs), both for the
/// nonlinear forces and for the static operator.
fn interior_residual<const D: usize>(m: &mut Model<D>, u: &[Vec<f64>; D]) -> f64 {
    let mut f: [Vec<f64>; D] = std::array::from_fn(|_| vec![0.0; m.slots()]);
    let mut g = f.clone();
    m.internal_force(u, &mut f);
    m.linear_force(u, &mut g);
    let (pad, cells) = (m.grid.pad, m.grid.cells);
    m.nodes()
        .filter(|&i| {
            let c = m.grid.multi_index(i);
            (0..D).all(|d| c[d] > pad && c[d] + 2 < pad + cells[d])
        })
        .flat_map(|i| (0..D).map(move |d| (i, d)))
        .map(|(i, d)| f[d][i].abs().max(g[d][i].abs()))
        .fold(0.0, f64::max)
}

/// Switches an irregular set: a second ball, a stripe one node wide, and every 7th
/// switchable node (single PD points inside FEM), the worst layouts a run could make.
fn switch_irregular<const D: usize>(m: &mut Model<D>) -> usize {
    let ad = m.adaptive.as_ref().unwrap();
    let side = m.grid.cells[0] as f64 * m.grid.spacing;
    let nodes: Vec<usize> = (0..m.slots())
        .filter(|&i| ad.switchable[i])
        .filter(|&i| {
            let x = m.grid.position(i);
            let r2: f64 = (0..D).map(|d| (x[d] - 0.3 * side).powi(2)).sum();
            r2 < (5e-3f64).powi(2) || (x[1] - 0.7 * side).abs() < 4e-4 || i % 7 == 0
        })
        .collect();
    m.switch_to_pd(&nodes);
    nodes.len()
}

#[test]
fn uniform_tension_stays_exact_whatever_switches() {
    // Patch test: under a linear field every interior node is in equilibrium, PD point
    // (its horizon complete, FEM nodes as virtual points) and FEM node alike, and so it
    // must stay after any switch. 1e-9 of the force one node carries, E ε V/Δ, is
    // rounding: the sums are of a few hundred terms of that size.
    let eps = 1e-4;
    for kernel in [Kernel::Constant, Kernel::LongRange] {
        let mut m = adaptive_box::<2>(40, Setting::PlaneStress { thickness: 1e-3 }, kernel);
        let scale = E * eps * m.volume / m.grid.spacing;
        let u = uniform_tension(&m, eps, 1.0 / 3.0);
        let (pd0, _) = m.counts();
        let before = interior_residual(&mut m, &u);
        assert!(before <= 1e-9 * scale, "{kernel:?}: {before:e} N before");
        let n = switch_irregular(&mut m);
        assert!(n > 100 && m.counts().0 == pd0 + n);
        let after = interior_residual(&mut m, &u);
        assert!(
            after <= 1e-9 * scale,
            "{kernel:?}: {after:e} N after {n} switches"
        );
    }
    let mut m = adaptive_box::<3>(16, Setting::Solid, Kernel::LongRange);
    let scale = E * eps * m.volume / m.grid.spacing;
    let u = uniform_tension(&m, eps, 0.25);
    switch_irregular(&mut m);
    let r = interior_residual(&mut m, &u);
    assert!(r <= 1e-9 * scale, "3D: {r:e} N");
}

/// The stretch rule's screen skips the nodes whose bound of every would-be bond's
/// stretch lies below κ·s0; the bound is rigorous, so the triggers are exactly those of
/// evaluating every node's bonds. Checked on fields whose largest stretch crosses the
/// threshold inside the body: a stretch concentration (a Gaussian bump of u_x) on a
/// uniform tension, with a rotation, at amplitudes from nothing triggered to all.
#[test]
fn the_screened_stretch_rule_triggers_exactly_the_exhaustive_one() {
    fn field<const D: usize>(m: &Model<D>, eps: f64, bump: f64, rot: f64) -> [Vec<f64>; D] {
        let side = m.grid.cells[0] as f64 * m.grid.spacing;
        let w = 0.15 * side;
        let (ux, uy): (Vec<f64>, Vec<f64>) = (0..m.slots())
            .map(|i| {
                let x = m.grid.position(i);
                let r2: f64 = (0..D).map(|d| (x[d] - 0.3 * side).powi(2)).sum();
                (
                    eps * x[0] + bump * w * (-r2 / (w * w)).exp() - rot * x[1],
                    -0.3 * eps * x[1] + rot * x[0],
                )
            })
            .unzip();
        let mut u: [Vec<f64>; D] = std::array::from_fn(|_| vec![0.0; m.slots()]);
        u[0] = ux;
        u[1] = uy;
        u
    }
    fn check<const D: usize>(m: &Model<D>) -> (usize, usize) {
        let (mut hit, mut missed) = (0, 0);
        let cases = [
            (0.0, 0.0, 0.0),
            (1e-3, 1e-3, 2e-3),
            (2e-3, 4e-3, 2e-3),
            (4e-3, 8e-3, 2e-3),
            (6e-3, 0.0, 0.0),
            // A rotation of 0.07 rad: the linearised field stretches every bond by
            // about θ²/2 = 2.4e-3, which only the bound's squared term accounts for.
            (2.0e-3, 1e-3, 0.07),
        ];
        for (eps, bump, rot) in cases {
            let u = field(m, eps, bump, rot);
            let (screened, all) = (m.stretch_triggers(&u), m.stretch_triggers_exhaustive(&u));
            assert_eq!(
                screened, all,
                "D = {D}, ε = {eps}, bump {bump}, rotation {rot}"
            );
            hit += all.len();
            missed += m.counts().1 - all.len();
        }
        (hit, missed)
    }
    let m = adaptive_box::<2>(
        40,
        Setting::PlaneStress { thickness: 1e-3 },
        Kernel::LongRange,
    );
    let (hit, missed) = check(&m);
    assert!(
        hit > 100 && missed > 100,
        "2D: {hit} triggered, {missed} not"
    );
    let m = adaptive_box::<3>(16, Setting::Solid, Kernel::Constant);
    let (hit, missed) = check(&m);
    assert!(
        hit > 100 && missed > 100,
        "3D: {hit} triggered, {missed} not"
    );
}

#[test]
fn uniform_tension_stays_exact_on_graded_fem() {
    // The same patch test on graded FEM: coarse elements of 2Δ to 16Δ, fine cells with
    // hanging corners between them, before and after a refinement and a switch. The
    // unknowns are only the present nodes; covered ones take the coarse field.
    let eps = 1e-4;
    let coarsen = Some(Coarsening {
        max_level: 4,
        keep_fine: vec![],
    });
    let mut m = adaptive_box_graded::<2>(
        160,
        Setting::PlaneStress { thickness: 1e-3 },
        Kernel::LongRange,
        coarsen.clone(),
    );
    let g = m.graded.as_ref().unwrap();
    assert!(g.leaves_per_level[1..].iter().sum::<usize>() > 0);
    assert!(
        *g.leaves_per_level.last().unwrap() > 0,
        "{:?}",
        g.leaves_per_level
    );
    let (pd, fem) = m.counts();
    assert!(
        (pd + fem) * 4 < m.lattice_nodes(),
        "{} of {}",
        pd + fem,
        m.lattice_nodes()
    );
    let scale = E * eps * m.volume / m.grid.spacing;
    let mut u = uniform_tension(&m, eps, 1.0 / 3.0);
    let r = interior_residual(&mut m, &u);
    assert!(r <= 1e-9 * scale, "graded: {r:e} N");
    // Switch a ring beyond the first band: the mesh refines around it first, and the
    // nodes it brings in start on the (exact) coarse field.
    let side = 0.16;
    let ring: Vec<usize> = (0..m.slots())
        .filter(|&i| m.adaptive.as_ref().unwrap().switchable[i])
        .filter(|&i| {
            let x = m.grid.position(i);
            let r = ((x[0] - 0.5 * side).powi(2) + (x[1] - 0.5 * side).powi(2)).sqrt();
            (0.03..0.032).contains(&r)
        })
        .collect();
    let mut v = u.clone();
    assert!(m.regrade(&ring, &[], &mut u, &mut v));
    let exact = uniform_tension(&m, eps, 1.0 / 3.0);
    for i in m.nodes() {
        for d in 0..2 {
            assert!(
                (u[d][i] - exact[d][i]).abs() <= 1e-15,
                "node {i} starts off the field"
            );
        }
    }
    let ring: Vec<usize> = ring
        .into_iter()
        .filter(|&i| m.kind[i] == NodeKind::Fem)
        .collect();
    m.switch_to_pd(&ring);
    let r = interior_residual(&mut m, &u);
    assert!(r <= 1e-9 * scale, "graded after a switch: {r:e} N");
    let mut m3 = adaptive_box_graded::<3>(64, Setting::Solid, Kernel::LongRange, coarsen);
    let scale = E * eps * m3.volume / m3.grid.spacing;
    assert!(m3.graded.as_ref().unwrap().leaves_per_level[1] > 0);
    let u3 = uniform_tension(&m3, eps, 0.25);
    let r = interior_residual(&mut m3, &u3);
    assert!(r <= 1e-9 * scale, "graded 3D: {r:e} N");
}

/// The exact uniform-tension field prescribed on the outer rows (every node that
/// [`interior_residual`] leaves out), one constraint per node and axis.
fn outer_rows_held<const D: usize>(m: &Model<D>, u: &[Vec<f64>; D]) -> Loading<D> {
    let (pad, cells) = (m.grid.pad, m.grid.cells);
    let mut constraints = Vec::new();
    for i in m.nodes() {
        let c = m.grid.multi_index(i);
        if (0..D).all(|d| c[d] > pad && c[d] + 2 < pad + cells[d]) {
            continue;
        }
        for (d, ud) in u.iter().enumerate() {
            constraints.push(Constraint {
                slots: vec![i],
                axis: d,
                kind: Prescribed::Displacement,
                value: ud[i],
                ramp: Ramp::Constant,
            });
        }
    }
    Loading {
        constraints,
        loads: vec![],
    }
}

#[test]
fn direct_statics_on_graded_fem_pass_the_patch_test() {
    // The assembled rows of graded elements (hanging corners included) are the same
    // operator as the matrix-free sweep, and a direct solve with the uniform field held
    // on the outer rows returns that field everywhere: the interior equations hold it
    // exactly (uniform_tension_stays_exact_on_graded_fem) and their solution is unique.
    let eps = 1e-4;
    let coarsen = Some(Coarsening {
        max_level: 4,
        keep_fine: vec![],
    });
    let m2 = adaptive_box_graded::<2>(
        160,
        Setting::PlaneStress { thickness: 1e-3 },
        Kernel::LongRange,
        coarsen.clone(),
    );
    let m3 = adaptive_box_graded::<3>(64, Setting::Solid, Kernel::Constant, coarsen);
    assert!(m3.graded.as_ref().unwrap().leaves_per_level[1] > 0);
    // 3D: the operator only. A 3D direct solve of this box (its PD ball's 122-bond
    // rows among some 10^5 unknowns) fills beyond this machine's 24 GiB.
    fn check<const D: usize>(m: &Model<D>, eps: f64, nu: f64, solve_it: bool) {
        let exact = uniform_tension(m, eps, nu);
        // An arbitrary smooth field for the operator comparison.
        let mut w = exact.clone();
        for i in m.nodes() {
            let x = m.grid.position(i);
            for (d, wd) in w.iter_mut().enumerate() {
                wd[i] = 1e-6 * (37.0 * x[0] + 11.0 * (d as f64 + 1.0) * x[D - 1]).sin();
            }
        }
        let mut f: [Vec<f64>; D] = std::array::from_fn(|_| vec![0.0; m.slots()]);
        m.linear_force(&w, &mut f);
        let g = pdfem::solver::statics::assembled_force(m, &w);
        let scale = f.iter().flatten().fold(0.0f64, |a, x| a.max(x.abs()));
        for i in m.nodes() {
            for d in 0..D {
                assert!(
                    (f[d][i] - g[d][i]).abs() <= 1e-12 * scale,
                    "{D}D node {i} axis {d}: sweep {} against assembled {}",
                    f[d][i],
                    g[d][i]
                );
            }
        }
        if !solve_it {
            return;
        }
        let loading = outer_rows_held(m, &exact);
        let sol = solve(m, &loading, Method::Auto, 1e-12).expect("graded direct solve");
        assert_eq!(sol.method, Method::Direct);
        let (pd, fem) = m.counts();
        assert!(sol.unknowns < (pd + fem) * D);
        let umax = exact.iter().flatten().fold(0.0f64, |a, x| a.max(x.abs()));
        for i in m.nodes() {
            for (d, (ud, xd)) in sol.u.iter().zip(&exact).enumerate() {
                assert!(
                    (ud[i] - xd[i]).abs() <= 1e-9 * umax,
                    "{D}D node {i} axis {d}: {} against {}",
                    ud[i],
                    xd[i]
                );
            }
        }
        assert!(
            matches!(solve(m, &loading, Method::Krylov, 1e-12), Err(e) if e.0.contains("graded"))
        );
    }
    check(&m2, eps, 1.0 / 3.0, true);
    check(&m3, eps, 0.25, false);
}

#[test]
fn graded_statics_match_the_uniform_lattice() {
    // The shipped 1 m plate with a 20 mm hole at Δ = 2 mm, one linear solve on graded
    // FEM (direct) and on every lattice node (Krylov). The graded field differs from
    // the uniform one only by the coarse elements' interpolation error: the hole
    // perturbs the uniform field by about σa²/(E r) with second derivative 2σa²/(E r³),
    // and the grading rule keeps an element of side h at least 2h from the PD square
    // (r ≥ 30 mm), so the bilinear error h²|u''|/8 ≤ σa²/(16 E r), against the largest
    // displacement σL/(2E): a²/(8 r L) = 4.2e-4 of it. The reaction, stationary in the
    // energy, errs by the square of that.
    let ex = "examples/large_plate_static.toml";
    let coarse = [
        "lattice.spacing=2e-3",
        "sets.top={type=\"box\", min=[-0.5,0.499], max=[0.5,0.5]}",
        "sets.bottom={type=\"box\", min=[-0.5,-0.5], max=[0.5,-0.499]}",
    ];
    let (g, _) = run_case(ex, &coarse, "static-graded", None);
    let mut full_sets = coarse.to_vec();
    full_sets.extend(["fem.coarsen=false", "solver.method=\"krylov\""]);
    let (f, _) = run_case(ex, &full_sets, "static-full", None);
    assert_eq!(g.summary.details.method.as_deref(), Some("direct"));
    let (ng, nf) = (g.nodes.kind.len(), f.nodes.kind.len());
    assert!(ng * 20 < nf, "{ng} graded nodes against {nf}");
    let key = |n: &pdfem::NodeFields, k: usize| {
        let p = &n.position[2 * k..2 * k + 2];
        ((p[0] * 1e6).round() as i64, (p[1] * 1e6).round() as i64)
    };
    let at: std::collections::HashMap<(i64, i64), usize> =
        (0..nf).map(|k| (key(&f.nodes, k), k)).collect();
    let umax = f
        .nodes
        .displacement
        .iter()
        .fold(0.0f64, |a, x| a.max(x.abs()));
    let mut worst = 0.0f64;
    for k in 0..ng {
        let j = at[&key(&g.nodes, k)];
        for d in 0..2 {
            worst = worst
                .max((g.nodes.displacement[2 * k + d] - f.nodes.displacement[2 * j + d]).abs());
        }
    }
    assert!(
        worst <= 1e-3 * umax,
        "graded field off by {:.2e} of the largest displacement",
        worst / umax
    );
    let peak = |r: &RunResult| r.history.column("top_fy_N").unwrap()[0];
    let (pg, pf) = (peak(&g), peak(&f));
    assert!(
        (pg - pf).abs() <= 1e-5 * pf,
        "reaction {pg} N against {pf} N"
    );
}

#[test]
fn graded_implicit_steps_break_the_bonds_of_the_uniform_lattice() {
    // Implicit load steps (one direct solve per round of breaks) of the shipped plate at
    // Δ = 4 mm pulled until cracks leave the hole, on graded FEM and on every lattice
    // node. Which bonds break is decided by stretches in the PD square, where the two
    // fields differ by less than 1e-3 of the largest displacement
    // (graded_statics_match_the_uniform_lattice), far less than the load step's 2 %:
    // the same bonds break in the same steps, and the peak reaction agrees to 1e-5.
    let ex = "examples/large_plate_static.toml";
    let sets = [
        "lattice.spacing=4e-3",
        "sets.top={type=\"box\", min=[-0.5,0.498], max=[0.5,0.5]}",
        "sets.bottom={type=\"box\", min=[-0.5,-0.5], max=[0.5,-0.498]}",
        "solver={type=\"quasi-static\", mode=\"implicit\", load_steps=50, method=\"direct\"}",
        "bc.0.value=2.5e-3",
        "bc.1.value=-2.5e-3",
        "output.history_every=1",
    ];
    let (g, _) = run_case(ex, &sets, "implicit-graded", None);
    let mut full = sets.to_vec();
    full.push("fem.coarsen=false");
    let (f, _) = run_case(ex, &full, "implicit-full", None);
    let broken = |r: &RunResult| r.history.column("broken_bonds").unwrap();
    assert!(*broken(&f).last().unwrap() > 0.0, "no bond broke");
    assert_eq!(broken(&g), broken(&f), "broken bonds per load step");
    let damaged = |r: &RunResult| -> Vec<(i64, i64)> {
        let n = &r.nodes;
        let mut v: Vec<(i64, i64)> = (0..n.damage.len())
            .filter(|&k| n.damage[k] > 0.0)
            .map(|k| {
                let p = &n.position[2 * k..2 * k + 2];
                ((p[0] * 1e6).round() as i64, (p[1] * 1e6).round() as i64)
            })
            .collect();
        v.sort_unstable();
        v
    };
    assert_eq!(damaged(&g), damaged(&f));
    let peak = |r: &RunResult| {
        r.history
            .column("top_fy_N")
            .unwrap()
            .into_iter()
            .fold(0.0f64, f64::max)
    };
    let (pg, pf) = (peak(&g), peak(&f));
    assert!((pg - pf).abs() <= 1e-5 * pf, "peak {pg} N against {pf} N");
}

#[test]
fn graded_lumped_masses_keep_the_body_mass_and_its_first_moments() {
    // Each covered lattice node hands its mass to the unknowns it is interpolated from,
    // by weights that sum to 1 and reproduce linear fields: the total mass and the
    // centre of mass are the lattice's, to round-off, in 2D and 3D.
    let coarsen = Some(Coarsening {
        max_level: 4,
        keep_fine: vec![],
    });
    fn check<const D: usize>(m: &Model<D>) {
        let g = m.graded.as_ref().unwrap();
        let w = m.mass_factors().unwrap();
        let body: Vec<usize> = (0..m.slots()).filter(|&i| g.in_body[i]).collect();
        let total: f64 = w.iter().sum();
        assert!(
            (total - body.len() as f64).abs() <= 1e-9 * body.len() as f64,
            "{D}D: {total} node masses for {} lattice nodes",
            body.len()
        );
        assert!(g.unknowns().len() < body.len(), "{D}D: nothing coarsened");
        for d in 0..D {
            let lumped: f64 = g
                .unknowns()
                .iter()
                .map(|&i| w[i] * m.grid.position(i)[d])
                .sum();
            let lattice: f64 = body.iter().map(|&i| m.grid.position(i)[d]).sum();
            assert!(
                (lumped - lattice).abs() <= 1e-12 * lattice.abs().max(1.0),
                "{D}D axis {d}: first moment {lumped} against {lattice}"
            );
        }
        assert!(m.nodes().all(|i| w[i] >= 1.0 - 1e-12));
        assert!(m.node_mass_at(g.unknowns()[0]) >= m.node_mass());
    }
    check(&adaptive_box_graded::<2>(
        160,
        Setting::PlaneStress { thickness: 1e-3 },
        Kernel::LongRange,
        coarsen.clone(),
    ));
    check(&adaptive_box_graded::<3>(
        64,
        Setting::Solid,
        Kernel::Constant,
        coarsen,
    ));
}

#[test]
fn graded_explicit_dynamics_match_the_uniform_lattice() {
    // The shipped plate at Δ = 4 mm pulled by a smooth 400 µs ramp, 600 µs of
    // undamped explicit dynamics, on graded FEM (elements up to 256 mm) and on the
    // uniform lattice. Both ledgers balance to the trapezoid rule's O(Δt²) (1.4e-4 of
    // the work, measured on either). The work differs by the coarse elements'
    // dispersion: the lowest axial mode (λ = 2 m) is slowed by (kh)²/24 = 2.7 % in the
    // coarsest elements, which hold part of the plate and act on the dynamic part of
    // the work only, so 1 % bounds it (measured: 0.04 %).
    let ex = "examples/large_plate_static.toml";
    let sets = [
        "lattice.spacing=4e-3",
        "sets.top={type=\"box\", min=[-0.5,0.498], max=[0.5,0.5]}",
        "sets.bottom={type=\"box\", min=[-0.5,-0.5], max=[0.5,-0.498]}",
        "solver={type=\"explicit\", end_time=6e-4}",
        "bc.0.ramp={type=\"smooth\", duration=4e-4}",
        "bc.1.ramp={type=\"smooth\", duration=4e-4}",
        "output.history_every=50",
    ];
    let (g, _) = run_case(ex, &sets, "explicit-graded", None);
    let mut full = sets.to_vec();
    full.push("fem.coarsen=false");
    let (f, _) = run_case(ex, &full, "explicit-full", None);
    let (ng, nf) = (g.nodes.kind.len(), f.nodes.kind.len());
    assert!(ng * 5 < nf, "{ng} graded nodes against {nf}");
    let last = |r: &RunResult, c: &str| *r.history.column(c).unwrap().last().unwrap();
    for r in [&g, &f] {
        let err = r.history.column("energy_error").unwrap();
        let worst = err.iter().fold(0.0f64, |a, x| a.max(x.abs()));
        assert!(worst < 1e-3, "energy balance off by {worst:e}");
    }
    let (wg, wf) = (last(&g, "external_work_J"), last(&f, "external_work_J"));
    assert!((wg - wf).abs() <= 0.01 * wf, "work {wg} J against {wf} J");
    let (kg, kf) = (
        last(&g, "kinetic_J") + last(&g, "elastic_J"),
        last(&f, "kinetic_J") + last(&f, "elastic_J"),
    );
    assert!((kg - kf).abs() <= 0.01 * kf, "energy {kg} J against {kf} J");
}

#[test]
fn a_switched_node_gets_every_bond_and_elements_follow() {
    let mut m = adaptive_box::<2>(
        30,
        Setting::PlaneStress { thickness: 1e-3 },
        Kernel::LongRange,
    );
    let intact0 = m.bonds.state.count_intact();
    let elements0 = m.fem.count;
    let n = switch_irregular(&mut m);
    assert!(n > 0);
    let ad = m.adaptive.as_ref().unwrap();
    for i in (0..m.slots()).filter(|&i| ad.switched_mask[i]) {
        assert_eq!(m.kind[i], NodeKind::Pd);
        for (k, o) in m.bonds.stencil.offsets.iter().enumerate() {
            let j = (i as isize + o.delta) as usize;
            assert_eq!(m.bonds.state.intact(i, k), m.kind[j] != NodeKind::Absent);
        }
    }
    // No bond broke: the model counts the opened ones against the start.
    assert_eq!(m.broken_bonds(intact0), 0);
    assert!(m.bonds.state.count_intact() > intact0);
    // An element survives exactly where a corner is still FEM.
    let mut expect = 0;
    for base in 0..m.slots() {
        let corners: Vec<usize> = m
            .fem
            .corner_delta
            .iter()
            .map(|&d| (base as isize + d) as usize)
            .filter(|&j| j < m.slots())
            .collect();
        let all = corners.len() == m.fem.corner_delta.len()
            && corners.iter().all(|&j| m.kind[j] != NodeKind::Absent);
        let has = all && corners.iter().any(|&j| m.kind[j] == NodeKind::Fem);
        assert_eq!(m.fem.has_element[base], has, "slot {base}");
        expect += has as usize;
    }
    assert_eq!(m.fem.count, expect);
    assert!(m.fem.count < elements0);
    // Critical stretch: finite exactly at PD points that are no element's corner.
    let mut corner = vec![false; m.slots()];
    for base in (0..m.slots()).filter(|&b| m.fem.has_element[b]) {
        for &d in &m.fem.corner_delta {
            corner[(base as isize + d) as usize] = true;
        }
    }
    for i in m.nodes() {
        let finite = m.bonds.s_crit[i].is_finite();
        assert_eq!(finite, m.kind[i] == NodeKind::Pd && !corner[i], "slot {i}");
    }
}

fn case_with(path: &str, sets: &[&str]) -> (CaseSpec, String) {
    let text = std::fs::read_to_string(path).unwrap();
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    apply_overrides_text(&text, path, &sets).unwrap()
}

fn run_case(path: &str, sets: &[&str], name: &str, threads: Option<usize>) -> (RunResult, PathBuf) {
    let (case, text) = case_with(path, sets);
    let out = std::env::temp_dir().join(format!("pdfem-adaptive-{name}"));
    let _ = std::fs::remove_dir_all(&out);
    let r = run(
        &case,
        &RunOptions {
            out: out.clone(),
            quiet: true,
            case_text: text,
            threads,
            ..Default::default()
        },
    )
    .unwrap();
    (r, out)
}

/// Damaged points (position) of a run.
fn damaged(r: &RunResult) -> Vec<Vec<f64>> {
    let n = &r.nodes;
    (0..n.damage.len())
        .filter(|&k| n.damage[k] > 0.0)
        .map(|k| n.position[k * n.dim..(k + 1) * n.dim].to_vec())
        .collect()
}

/// The largest distance from a point of `a` to the nearest point of `b` (m).
fn farthest(a: &[Vec<f64>], b: &[Vec<f64>]) -> f64 {
    a.iter()
        .map(|p| {
            b.iter()
                .map(|q| {
                    p.iter()
                        .zip(q)
                        .map(|(x, y)| (x - y) * (x - y))
                        .sum::<f64>()
                        .sqrt()
                })
                .fold(f64::INFINITY, f64::min)
        })
        .fold(0.0, f64::max)
}

fn peak(r: &RunResult, name: &str) -> f64 {
    r.summary.observers.as_ref().unwrap()[name].peak_n
}

/// The adaptive run against the fixed layout: peak force within 1 %, every damaged
/// point within 2Δ of the fixed run's, no spurious break at a switch, and the crack
/// never within a horizon of a node still FEM (the margin rule checks on every step
/// and every ADR iteration, before it answers, so the recorded minimum covers all).
fn compare(adaptive: &RunResult, fixed: &RunResult, observer: &str, dx: f64, horizon: f64) {
    let (pa, pf) = (peak(adaptive, observer), peak(fixed, observer));
    assert!(
        (pa / pf - 1.0).abs() < 0.01,
        "peak {pa:.1} N adaptive against {pf:.1} N fixed"
    );
    let (da, df) = (damaged(adaptive), damaged(fixed));
    assert!(da.len() > 50 && df.len() > 50, "both runs must crack");
    let far = farthest(&da, &df);
    assert!(
        far <= 2.0 * dx + 1e-12,
        "a damaged point {far:e} m from the fixed run's"
    );
    let a = adaptive.summary.adaptive.as_ref().unwrap();
    assert_eq!(a.breaks_at_switch, 0);
    assert!(a.switched_nodes > 0 && a.pd_share_final > a.pd_share_initial);
    let near = a.min_fem_distance_m.expect("damage came within the margin");
    assert!(near > horizon, "damage {near:e} m from an FEM node");
    let share = adaptive.history.column("pd_share").unwrap();
    assert!(
        share.windows(2).all(|w| w[1] >= w[0]),
        "the PD share never falls"
    );
}

#[test]
#[ignore = "validation run, about 100 s: cargo test --release --test suite -- --ignored"]
fn hole_plate_started_mostly_fem_finds_the_fixed_layout_peak_and_path() {
    // At the shipped Δ = 0.5 mm. At 1 mm the first crack arrests after a few bonds in
    // some layouts and runs in others, and the peak is that of the second growth:
    // docs/validation.md shows both.
    let (a, _) = run_case("examples/hole_plate_adaptive.toml", &[], "hole-a", None);
    let (f, _) = crate::common::hole_plate_stepped();
    compare(&a, f, "top", 5e-4, 1.5e-3);
    assert!(a.summary.adaptive.as_ref().unwrap().pd_share_final < 0.4);
}

#[test]
#[ignore = "validation run, about 60 s: cargo test --release --test suite -- --ignored"]
fn dlsp_started_mostly_fem_finds_the_fixed_layout_peak_and_path() {
    // Explicit dynamics, calibrated (an uncalibrated long-range lattice is 8 % softer
    // than the FEM it replaces, and the dynamic crack feels that stiffness step:
    // docs/validation.md), at Δ = 1 mm.
    let sets = ["model.calibrate=true", "lattice.spacing=1e-3"];
    let mut with = sets.to_vec();
    with.push("adaptive={kappa=0.5}");
    let (a, _) = run_case("examples/dlsp_coupled.toml", &with, "dlsp-a", None);
    let (f, _) = run_case("examples/dlsp_coupled.toml", &sets, "dlsp-f", None);
    compare(&a, &f, "upper", 1e-3, 3e-3);
    let e = a
        .summary
        .energy_balance
        .as_ref()
        .unwrap()
        .max_relative_error;
    assert!(e < 0.01, "energy balance {e}");
}

/// The adaptive DLSP at the shipped Δ = 2 mm: the same bits on 1 and 2 threads, and the
/// rules that hold at any resolution (the peak-and-path comparison with the fixed
/// layout needs 1 mm: the ignored test above): no break at a switch, the PD share
/// never falls, the crack stays more than a horizon (6 mm) from every FEM node, and
/// the energy balance closes within 1 %.
#[test]
fn adaptive_runs_do_not_depend_on_the_thread_count() {
    let sets = ["model.calibrate=true", "adaptive={kappa=0.5}"];
    let (_, one) = run_case("examples/dlsp_coupled.toml", &sets, "t1", Some(1));
    let (r, two) = run_case("examples/dlsp_coupled.toml", &sets, "t2", Some(2));
    assert!(r.summary.broken_bonds > 1000, "the plate must crack");
    // The broken bonds are counted of the start's and those the switches opened, and
    // the summary gives both, so that the share broken reads right.
    let opened = r
        .summary
        .bonds_opened
        .expect("an adaptive run reports bonds_opened");
    assert!(opened > 0 && r.summary.broken_bonds < r.summary.model.bonds + opened);
    let a = r.summary.adaptive.as_ref().unwrap();
    assert_eq!(a.breaks_at_switch, 0);
    assert!(a.switched_nodes > 0 && a.pd_share_final > a.pd_share_initial);
    let near = a.min_fem_distance_m.expect("damage came within the margin");
    assert!(near > 6e-3, "damage {near:e} m from an FEM node");
    let share = r.history.column("pd_share").unwrap();
    assert!(share.windows(2).all(|w| w[1] >= w[0]), "the PD share fell");
    let e = r
        .summary
        .energy_balance
        .as_ref()
        .unwrap()
        .max_relative_error;
    assert!(e < 0.01, "energy balance {e}");
    for f in ["final.csv", "history.csv"] {
        assert!(
            std::fs::read(one.join(f)).unwrap() == std::fs::read(two.join(f)).unwrap(),
            "{f} differs between 1 and 2 threads"
        );
    }
}

fn check_error(path: &str, sets: &[&str]) -> String {
    let (case, _) = case_with(path, sets);
    match pdfem::simulation::check(&case) {
        Err(e) => e.to_string(),
        Ok(_) => panic!("{sets:?} should be refused"),
    }
}

#[test]
fn bad_adaptive_input_names_the_key() {
    let hole = "examples/hole_plate_adaptive.toml";
    for (set, key) in [
        ("adaptive.kappa=0.0", "adaptive.kappa"),
        ("adaptive.kappa=1.0", "adaptive.kappa"),
        ("adaptive.kappa=-0.5", "adaptive.kappa"),
        ("adaptive.margin=0.5", "adaptive.margin"),
        ("adaptive.every=0", "adaptive.every"),
        ("adaptive.indicator=\"damage\"", "adaptive.indicator"),
        ("model.surface_correction=true", "model.surface_correction"),
        (
            "solver={type=\"quasi-static\", mode=\"implicit\", load_steps=10}",
            "solver.mode",
        ),
        ("solver={type=\"static\"}", "solver.type"),
    ] {
        let msg = check_error(hole, &[set]);
        assert!(msg.contains(key), "{set}: {msg}");
    }
    let lps = check_error(
        hole,
        &["model.formulation=\"lps\"", "material.poisson_ratio=0.3"],
    );
    assert!(lps.contains("model.formulation"), "{lps}");
    let bad_shape = check_error(
        hole,
        &["adaptive.initial_pd=[{type=\"ball\", center=[0.0], radius=1.0}]"],
    );
    assert!(bad_shape.contains("adaptive.initial_pd[0]"), "{bad_shape}");
}

#[test]
fn graded_fem_refuses_the_krylov_solver_naming_the_key() {
    let ex = "examples/large_plate_static.toml";
    for (set, key) in [
        ("solver.method=\"krylov\"", "solver.method"),
        (
            "solver={type=\"quasi-static\", mode=\"implicit\", load_steps=10, method=\"krylov\"}",
            "solver.method",
        ),
    ] {
        let msg = check_error(ex, &[set]);
        assert!(msg.contains(key), "{set}: {msg}");
    }
}
