//! Quasi-static fracture in implicit load steps (solver.mode = "implicit"): the first
//! break load is the linear model's exact one, and the peak and crack path agree with
//! ADR load steps.

use pdfem::case::build::setup;
use pdfem::case::CaseSpec;
use pdfem::simulation::{run, RunOptions, Summary};
use pdfem::solver::patch::spans_around;
use pdfem::solver::statics::{remove_rigid_motion, solve, Method, StaticSolver};
use std::path::PathBuf;
use std::process::Command;

const HOLE: &str = "examples/hole_plate_implicit.toml";

use crate::common::example_with as case;

fn run_case(c: &CaseSpec, name: &str) -> (PathBuf, Summary) {
    let out = std::env::temp_dir().join(format!("pdfem-implicit-{name}"));
    let _ = std::fs::remove_dir_all(&out);
    let s = run(
        c,
        &RunOptions {
            out: out.clone(),
            quiet: true,
            ..Default::default()
        },
    )
    .unwrap();
    (out, s.summary)
}

/// Damaged points (φ ≥ 0.1) of a run's final.csv.
fn cracked(out: &std::path::Path) -> Vec<(f64, f64)> {
    let text = std::fs::read_to_string(out.join("final.csv")).unwrap();
    let head: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    let col = |n: &str| head.iter().position(|h| *h == n).unwrap();
    let (x, y, d) = (col("x_m"), col("y_m"), col("damage"));
    text.lines()
        .skip(1)
        .filter_map(|l| {
            let v: Vec<f64> = l
                .split(',')
                .map(|t| t.parse().unwrap_or(f64::NAN))
                .collect();
            (v[d] >= 0.1).then_some((v[x], v[y]))
        })
        .collect()
}

/// The largest distance from a point of `a` to the nearest point of `b` (m).
fn farthest(a: &[(f64, f64)], b: &[(f64, f64)]) -> f64 {
    a.iter()
        .map(|p| {
            b.iter()
                .map(|q| (p.0 - q.0).hypot(p.1 - q.1))
                .fold(f64::INFINITY, f64::min)
        })
        .fold(0.0, f64::max)
}

#[test]
fn the_first_break_is_the_linear_models_exact_critical_load() {
    // Coarse hole plate (Δ = 1 mm). The first bond breaks at λ_c = min s_c/s(u1) of the
    // full-load solution u1, with the reaction λ_c R(u1); the stepper records the state
    // just before that break as a history row. Both are linear: a match to solver
    // precision.
    let c = case(HOLE, &["lattice.spacing=1e-3"]);
    let (out, _) = run_case(&c, "exact");
    let su = setup::<2>(&c).unwrap();
    let sol = solve(&su.model, &su.loading, Method::Direct, 1e-12).unwrap();
    let lam = su
        .model
        .bonds
        .critical_factors(&sol.u)
        .iter()
        .map(|b| b.2)
        .fold(f64::INFINITY, f64::min);
    let mut f = [vec![0.0; su.model.slots()], vec![0.0; su.model.slots()]];
    su.model.linear_force(&sol.u, &mut f);
    let top = &su.sets["top"];
    let predicted = lam * top.iter().map(|&i| f[1][i]).sum::<f64>().abs();
    // The first-break row: the highest load with no bond broken yet.
    let text = std::fs::read_to_string(out.join("history.csv")).unwrap();
    let head: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    let col = |n: &str| head.iter().position(|h| *h == n).unwrap();
    let (lf, bb, fy) = (col("load_factor"), col("broken_bonds"), col("top_fy_N"));
    let row = text
        .lines()
        .skip(1)
        .map(|l| {
            l.split(',')
                .map(|t| t.parse::<f64>().unwrap())
                .collect::<Vec<_>>()
        })
        .filter(|r| r[bb] == 0.0)
        .max_by(|a, b| a[lf].total_cmp(&b[lf]))
        .unwrap();
    assert!(
        (row[lf] - lam).abs() <= 1e-6 * lam,
        "λ {} against {lam}",
        row[lf]
    );
    assert!(
        (row[fy].abs() - predicted).abs() <= 1e-6 * predicted,
        "reaction {} N against the predicted first break at {predicted} N",
        row[fy]
    );
}

#[test]
#[ignore = "validation run, about 80 s: cargo test --release --test suite -- --ignored"]
fn implicit_steps_agree_with_adr_steps_on_peak_and_crack_path() {
    // The shipped hole plate (Δ = 0.5 mm) against its ADR-stepped twin (125 steps of
    // the paper's ADR, 10 s here). At Δ = 1 mm the paper's ADR differs by 10 %: there
    // the cracks grow stably past the first break and it runs them at once; the
    // default ADR does not (adr_load_steps_find_the_arrest_that_implicit_steps_find).
    let dx = 5e-4;
    let imp = case(HOLE, &[]);
    let (out_i, si) = run_case(&imp, "agree-implicit");
    let (adr, out_a) = crate::common::hole_plate_stepped();
    let (pi, pa) = (
        si.observers.unwrap()["top"].peak_n,
        adr.summary.observers.as_ref().unwrap()["top"].peak_n,
    );
    // The figure: the peaks agree within 0.5 % (ADR relaxes the nonlinear bond
    // forces and resolves the peak to one load step).
    assert!(
        (pi - pa).abs() <= 5e-3 * pa,
        "implicit {pi} N against ADR {pa} N"
    );
    // The same path: every cracked point of either run within 2Δ of the other's.
    let (ci, ca) = (cracked(&out_i), cracked(out_a));
    assert!(!ci.is_empty() && !ca.is_empty());
    let (d1, d2) = (farthest(&ci, &ca), farthest(&ca, &ci));
    assert!(
        d1 <= 2.0 * dx + 1e-9 && d2 <= 2.0 * dx + 1e-9,
        "paths {d1:.2e} / {d2:.2e} m apart"
    );
}

/// The hole plate's peak (N) and the displacement of the loaded edge there (m).
fn peak_of(s: &Summary) -> (f64, f64) {
    let top = &s.observers.as_ref().unwrap()["top"];
    (top.peak_n, top.peak_displacement_m.unwrap())
}

#[test]
fn adr_load_steps_find_the_arrest_that_implicit_steps_find() {
    // The hole plate at Δ = 1 mm: the first bonds break at 34.56 kN and the cracks
    // then grow stably to 38.48 kN (implicit steps). ADR steps with the paper's rule
    // and damping estimate ran the cracks at once (peak 34.56 kN, −10 %). The default
    // ADR (out-of-balance force 1e-8, damping from the Rayleigh quotient along the
    // increment) finds the arrest.
    let sets = ["lattice.spacing=1e-3"];
    let (_, si) = run_case(&case(HOLE, &sets), "arrest-implicit");
    let (pi, ui) = peak_of(&si);
    let stepped = |linear: bool, name: &str| {
        let solver = format!(
            "solver={{type=\"quasi-static\", mode=\"stepped\", load_steps=125, linear={linear}}}"
        );
        let c = case("examples/hole_plate_stepped.toml", &[sets[0], &solver]);
        peak_of(&run_case(&c, name).1)
    };
    // Linearised ADR steps are the implicit stepper's model: the same broken bonds
    // give the same secant stiffness, so their peak is the implicit peak scaled to the
    // load step below it (228 µm against 228.14 µm). ADR's 1e-8 residual leaves the
    // reaction within about 1e-7.
    let (pl, ul) = stepped(true, "arrest-linear");
    println!("implicit {pi:.2} N at {ui:.4e} m; linearised ADR steps {pl:.2} N at {ul:.4e} m");
    assert!(ul <= ui && ui - ul < 2e-6, "the peak's load step");
    assert!(
        (pl - pi * ul / ui).abs() <= 1e-5 * pi,
        "linearised ADR steps {pl} N against the implicit curve's {} N",
        pi * ul / ui
    );
    // The nonlinear bond forces (the stepped default) break later where the hole has
    // stretched open: on the shipped plate just below the first break the largest
    // stretch is 0.56 % below the linearised one (docs/validation.md). Their peak is
    // 0.65 % below; the paper's ADR was 10 % below.
    let (pn, _) = stepped(false, "arrest-nonlinear");
    println!("nonlinear ADR steps {pn:.2} N");
    assert!((pn - pi).abs() <= 0.01 * pi, "{pn} N against {pi} N");
}

#[test]
#[ignore = "validation run, about 160 s: cargo test --release --test suite -- --ignored"]
fn lps_adr_load_steps_agree_with_implicit_steps() {
    // The LPS hole plate at ν = 0.3 (Δ = 0.5 mm): 16 bonds break at 35.8 kN, the crack
    // arrests, and the peak is the second growth at 38.79 kN. With the paper's ADR the
    // ADR steps ran the first crack through (35.9 kN, −7.5 %). Linearised ADR steps (the
    // same model) of 0.5 µm: the peak within one load step's force (0.23 %).
    let lps = ["model.formulation=\"lps\"", "material.poisson_ratio=0.3"];
    let (_, si) = run_case(&case(HOLE, &lps), "lps-implicit");
    let solver = "solver={type=\"quasi-static\", mode=\"stepped\", load_steps=500, linear=true}";
    let c = case(
        "examples/hole_plate_stepped.toml",
        &[lps[0], lps[1], solver],
    );
    let (_, sa) = run_case(&c, "lps-stepped");
    let ((pi, ui), (pa, ua)) = (peak_of(&si), peak_of(&sa));
    println!("LPS: implicit {pi:.1} N at {ui:.4e} m, ADR steps {pa:.1} N at {ua:.4e} m");
    let step = 2.5e-4 / 500.0;
    assert!((ua - ui).abs() <= step, "peak at {ua} m against {ui} m");
    assert!((pa - pi).abs() <= pi * step / ui, "{pa} N against {pi} N");
}

#[test]
fn a_static_solve_reports_its_observers_at_equilibrium() {
    // Example 1 with a reaction observer on the loaded left edge: in equilibrium its
    // internal forces balance the applied traction.
    let c = case(
        "examples/plate_tension.toml",
        &["observer=[{type=\"reaction\", name=\"left\", set=\"left\"}]"],
    );
    let (out, s) = run_case(&c, "static-observer");
    let peak = s.observers.unwrap()["left"].peak_n;
    // The applied force is p h (L − Δ): the FEM edge of a cell-centred lattice lies Δ/2
    // inside the plate's.
    let applied = s.details.applied_load_positive_n.unwrap()[0];
    assert!((applied - 200e6 * 0.01 * 0.99).abs() <= 1e-6 * applied);
    assert!(
        (peak - applied).abs() <= 1e-8 * applied,
        "{peak} N against {applied} N"
    );
    let history = std::fs::read_to_string(out.join("history.csv")).unwrap();
    assert!(history.lines().next().unwrap().contains("left_fx_N"));
    assert_eq!(history.lines().count(), 2, "one row: the equilibrium");
}

#[test]
fn implicit_keys_are_checked() {
    let check = |sets: &[&str]| {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_pdfem"));
        cmd.args(["check", HOLE]);
        for s in sets {
            cmd.args(["--set", s]);
        }
        let out = cmd.output().unwrap();
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stderr).to_string(),
        )
    };
    for (sets, key) in [
        (&["solver.break_rule=\"random\""][..], "solver.break_rule"),
        (&["solver.mode=\"stepped\""][..], "solver.break_rule"),
        (
            &["solver={type=\"quasi-static\", mode=\"implicit\"}"][..],
            "solver.load_steps",
        ),
        (
            &["solver.residual_tolerance=1e-4"][..],
            "solver.residual_tolerance",
        ),
        (&["bc.0.kind=\"velocity\""][..], "bc[0].kind"),
        (&["solver.cascade_patch=-1.0"][..], "solver.cascade_patch"),
        (
            &["solver.cascade_recycle=1000"][..],
            "solver.cascade_recycle",
        ),
        (
            &["solver={type=\"quasi-static\", mode=\"stepped\", load_steps=5, cascade_recycle=4}"]
                [..],
            "solver.cascade_recycle",
        ),
        (
            &["solver.cascade_tolerance=0.0"][..],
            "solver.cascade_tolerance",
        ),
        (
            &["solver={type=\"quasi-static\", mode=\"stepped\", load_steps=5, cascade_patch=2.0}"]
                [..],
            "solver.cascade_patch",
        ),
    ] {
        let (code, err) = check(sets);
        assert_eq!(code, Some(2), "{sets:?}: {err}");
        assert!(err.contains(key), "{sets:?}: no `{key}` in {err}");
    }
    assert_eq!(check(&[]).0, Some(0));
}

#[test]
fn a_patch_over_the_whole_body_relaxes_to_the_static_solution() {
    // relax_patch is conjugate gradients on the block of the stiffness that its patch
    // holds, everything else held. With the whole of a pure-PD body in the patch that
    // block is the static problem itself, so from u = 0 it must reach the direct
    // solution (both then freed of rigid motion, which the pins leave undetermined).
    let c = case(
        "examples/plate_tension_pd.toml",
        &[
            "lattice.spacing=0.025",
            "sets.left={type=\"box\", min=[-0.5, -0.5], max=[-0.475, 0.5]}",
            "sets.right={type=\"box\", min=[0.475, -0.5], max=[0.5, 0.5]}",
        ],
    );
    let su = setup::<2>(&c).unwrap();
    let m = &su.model;
    let mut solver = StaticSolver::new(m, &su.loading, Method::Direct, 1e-12).unwrap();
    let exact = solver.solve(m).unwrap().u;
    let g = &m.grid;
    let centre = g.slot(std::array::from_fn(|d| g.dims[d] / 2));
    let all = spans_around(g, std::iter::once(centre), g.dims[0].max(g.dims[1]));
    let mut u = [vec![0.0; m.slots()], vec![0.0; m.slots()]];
    let iterations = solver.relax_patch(m, &mut u, &all, 1e-13);
    remove_rigid_motion(m, &mut u);
    let scale = exact[0].iter().fold(0.0f64, |a, v| a.max(v.abs()));
    let err = (0..2)
        .flat_map(|d| exact[d].iter().zip(&u[d]).map(|(a, b)| (a - b).abs()))
        .fold(0.0f64, f64::max);
    assert!(iterations > 10, "{iterations} iterations");
    assert!(
        err <= 1e-9 * scale,
        "max |u − u_direct| = {err:e} of {scale:e}"
    );

    // A patch around one point moves nothing outside it, and lowers the residual of
    // what it holds: from the exact solution disturbed at that point, it takes the
    // disturbance back out.
    let small = spans_around(g, std::iter::once(centre), 4);
    let mut v = exact.clone();
    v[0][centre] += 0.1 * scale;
    let before = v.clone();
    solver.relax_patch(m, &mut v, &small, 1e-10);
    let inside = |i: usize| small.iter().any(|&(a, b)| a <= i && i < b);
    for i in 0..m.slots() {
        if !inside(i) {
            assert_eq!((v[0][i], v[1][i]), (before[0][i], before[1][i]));
        }
    }
    assert!(
        (v[0][centre] - exact[0][centre]).abs() < 1e-2 * scale,
        "the disturbance stays: {:e} of {scale:e}",
        v[0][centre] - exact[0][centre]
    );
}

#[test]
fn cascade_approximations_leave_the_peak_where_full_solves_put_it() {
    // Coarse hole plate: past the first break its cracks grow stably over several break
    // loads (docs/validation.md), so the peak comes after cascades. Local relaxations
    // and loose re-solves only decide which bonds break at a load already reached; the
    // loads themselves come from full solves. Against full re-solves only (no patches,
    // the cascade at the full tolerance): the same peak to 1e-5, and the cracked points
    // within Δ.
    let coarse = [
        "lattice.spacing=1e-3",
        "sets.top={type=\"box\", min=[-0.025, 0.024], max=[0.025, 0.025]}",
        "sets.bottom={type=\"box\", min=[-0.025, -0.025], max=[0.025, -0.024]}",
    ];
    let (out_d, sd) = run_case(&case(HOLE, &coarse), "cascade-default");
    let mut full = coarse.to_vec();
    full.extend(["solver.cascade_patch=0.0", "solver.cascade_tolerance=1e-8"]);
    let (out_f, sf) = run_case(&case(HOLE, &full), "cascade-full");
    // Recycled starts (the default) change where each Krylov solve starts, never where
    // it ends: the run without them is held to the same measures.
    let mut plain = coarse.to_vec();
    plain.push("solver.cascade_recycle=0");
    let (out_p, sp) = run_case(&case(HOLE, &plain), "cascade-plain");
    let (pd, pf) = (
        sd.observers.unwrap()["top"].peak_n,
        sf.observers.unwrap()["top"].peak_n,
    );
    println!(
        "peak {pd} N against {pf} N; {} solves and {} patches against {} solves",
        sd.details.solves.unwrap(),
        sd.details.local_relaxations.unwrap(),
        sf.details.solves.unwrap()
    );
    assert!((pd - pf).abs() <= 1e-5 * pf, "{pd} N against {pf} N");
    let pp = sp.observers.unwrap()["top"].peak_n;
    assert!(
        (pp - pf).abs() <= 1e-5 * pf,
        "without recycling {pp} N against {pf} N"
    );
    assert!(sd.details.local_relaxations.unwrap() > 0);
    assert_eq!(sf.details.local_relaxations, Some(0));
    // Certified patch rounds keep the cracked set within Δ (the measure).
    let (a, b) = (cracked(&out_d), cracked(&out_f));
    let (d1, d2) = (farthest(&a, &b), farthest(&b, &a));
    println!(
        "cracked points {} against {}, {d1:e} / {d2:e} m apart",
        a.len(),
        b.len()
    );
    assert!(d1 <= 1e-3 + 1e-9 && d2 <= 1e-3 + 1e-9, "{d1:e} / {d2:e} m");
    let c = cracked(&out_p);
    let (d1, d2) = (farthest(&c, &b), farthest(&b, &c));
    assert!(
        d1 <= 1e-3 + 1e-9 && d2 <= 1e-3 + 1e-9,
        "without recycling: {d1:e} / {d2:e} m"
    );
}

#[test]
fn the_default_cascade_kinks_where_full_re_solves_kink() {
    // The inclined crack of scripts/mts_kink.py at β = 30°, Δ = 0.5 mm, in implicit steps.
    // Patch rounds that decided on their own kinked it at −37.2° against the full
    // re-solves' −31.1°; the default certifies each patch round by the whole model's
    // residual (docs/model.md §4) and must kink within 1° of full re-solves, both tips.
    let kink = |cascade: &str, name: &str| {
        let sets = [
            "lattice.spacing=5e-4",
            "crack=[{type=\"centered-segment\", center=[0.025, 0.025], length=0.01, angle_deg=30.0}]",
            "sets.top.min=[0.0, 0.0485]",
            "sets.bottom.max=[0.05, 0.0015]",
            "observer=[]",
            "bc=[{set=\"top\", axis=\"y\", kind=\"displacement\", value=2e-4}, {set=\"bottom\", axis=\"y\", kind=\"displacement\", value=-2e-4}]",
            &format!("solver={{type=\"quasi-static\", mode=\"implicit\", load_steps=20{cascade}}}"),
        ];
        let (_, s) = run_case(&case("examples/quickstart.toml", &sets), name);
        let tips: Vec<f64> = s
            .crack
            .unwrap()
            .tips
            .iter()
            .map(|t| t.initiation_angle_deg.unwrap())
            .collect();
        (tips, s.details.solves.unwrap())
    };
    let (full, nf) = kink(", cascade_patch=0.0, cascade_tolerance=1e-8", "kink-full");
    let (default, nd) = kink("", "kink-default");
    println!("β = 30°: full re-solves {full:?} ({nf} solves), default {default:?} ({nd} solves)");
    assert_eq!(full.len(), 2);
    for (a, b) in full.iter().zip(&default) {
        assert!((a - b).abs() <= 1.0, "{b}° against {a}°");
    }
}

#[test]
fn a_point_symmetric_problem_stays_point_symmetric_through_its_cascades() {
    // The DLSP at 1 mm and α = 45° (pure PD, implicit): mirror-image bonds reach s0 at
    // loads that differ by the approximate solutions' error, and the tie margins must
    // keep them together (with the full solves' margin in the loose rounds too, it
    // ended one diagonal cell, 1.4 mm, from point symmetry). Pulled to 0.135 mm, just
    // past the cracks' start (600 bonds, 68 solves, 16 s): to 0.3 mm, as before the
    // cascade was certified, its 471 solves took 150 s for the same check.
    let c = case(
        "examples/dlsp.toml",
        &[
            "crack.0.angle_deg=45.0",
            "bc=[{set=\"upper_corner\", axis=\"all\", kind=\"displacement\", value=1.35e-4}, {set=\"lower_corner\", axis=\"all\", kind=\"displacement\", value=-1.35e-4}]",
            "solver={type=\"quasi-static\", mode=\"implicit\", load_steps=4}",
        ],
    );
    let (_, s) = run_case(&c, "dlsp-symmetry");
    let crack = s.crack.unwrap();
    assert!(
        crack.cracked_points > 20,
        "{} cracked",
        crack.cracked_points
    );
    let off = crack.symmetry_max_distance_m.expect("a symmetry figure");
    assert!(off < 1e-9, "{off} m from point symmetry");
}

#[test]
fn the_onset_is_the_first_break_load_and_comes_before_a_stable_crack_s_peak() {
    // The centre-cracked strip of scripts/lefm/cct.toml pulled to 0.8 mm in 40 implicit
    // steps: the crack first grows stably (the load rises after the first breaks), so
    // the onset, where LEFM is compared, lies below the peak.
    let c = case(
        "scripts/lefm/cct.toml",
        &[
            "bc.0.value=4e-4",
            "bc.1.value=-4e-4",
            "solver.load_steps=40",
        ],
    );
    let (out, s) = run_case(&c, "onset");
    let top = &s.observers.unwrap()["top"];
    let (onset, at) = (
        top.onset_n.unwrap().unwrap(),
        top.onset_step.unwrap().unwrap(),
    );
    let peak_step = top.peak_step.unwrap();
    assert!(onset < 0.97 * top.peak_n && at < peak_step, "{top:?}");
    // Before the first break the model is linear: the onset load and every earlier row
    // lie on one line through the origin; the onset's row is the last with no bond
    // broken, and the next row has some.
    let text = std::fs::read_to_string(out.join("history.csv")).unwrap();
    let head: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    let col = |n: &str| head.iter().position(|h| *h == n).unwrap();
    let rows: Vec<Vec<f64>> = text
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    let (lf, broken, fy) = (col("load_factor"), col("broken_bonds"), col("top_fy_N"));
    let r = rows.iter().position(|row| row[broken] > 0.0).unwrap() - 1;
    assert_eq!((rows[r][fy], rows[r][0] as u64), (onset, at));
    let stiffness = rows[0][fy] / rows[0][lf];
    assert!((onset / rows[r][lf] - stiffness).abs() < 1e-9 * stiffness);
    // The onset is not on a load step's grid: it is the exact break load between two.
    let step = 1.0 / 40.0;
    assert!(
        (rows[r][lf] / step).fract() > 1e-6,
        "onset at load factor {}",
        rows[r][lf]
    );
}
