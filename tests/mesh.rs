//! Mesh cases (`geometry.mesh`): Gmsh files read in both encodings, the patch test on
//! every element type, Howland's stress concentration, the same bits on any thread
//! count, the errors a user meets, fracture in implicit load steps and explicit
//! dynamics, and the LPS on a mesh (its patch test, the hole strip, the hatch corner).

use pdfem::{Case, RunOptions, RunResult};
use std::path::PathBuf;

fn out(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("pdfem-mesh-{name}-{}", std::process::id()))
}

fn run(case: &Case, name: &str, threads: Option<usize>) -> RunResult {
    let dir = out(name);
    let r = case
        .run_with(RunOptions {
            out: dir.clone(),
            quiet: true,
            overwrite: true,
            threads,
            ..Default::default()
        })
        .unwrap_or_else(|e| panic!("{name}: {e}"));
    let _ = std::fs::remove_dir_all(&dir);
    r
}

/// The uniaxial case of examples/plate_tension_mesh.toml on another mesh: rollers on the
/// low faces, a traction on the high x face.
fn uniaxial(mesh: &str, dim: usize) -> Case {
    let (setting, lows, high, t) = match dim {
        2 => (
            "setting = \"plane-stress\"\nthickness = 0.01",
            vec![("left", "x"), ("bottom", "y")],
            "right",
            "[200.0e6, 0.0]",
        ),
        _ => (
            "setting = \"3d\"",
            vec![("x_min", "x"), ("y_min", "y"), ("z_min", "z")],
            "x_max",
            "[200.0e6, 0.0, 0.0]",
        ),
    };
    let mut text = format!(
        "name = \"patch\"\n[model]\n{setting}\n[material]\nyoungs_modulus = 200.0e9\npoisson_ratio = 0.3\ndensity = 7850.0\n[geometry]\nmesh = \"{mesh}\"\n[sets]\n"
    );
    for (s, _) in &lows {
        text += &format!("{s} = {{ physical = \"{s}\" }}\n");
    }
    text += &format!("{high} = {{ physical = \"{high}\" }}\n");
    for (s, a) in &lows {
        text += &format!("[[bc]]\nset = \"{s}\"\naxis = \"{a}\"\nkind = \"displacement\"\n");
    }
    text += &format!("[[load]]\nset = \"{high}\"\ntraction = {t}\n[solver]\ntype = \"static\"\n");
    text += &format!(
        "[[observer]]\ntype = \"reaction\"\nname = \"low\"\nset = \"{}\"\n",
        lows[0].0
    );
    let origin = vec!["-0.5"; dim].join(", ");
    text += &format!("[reference]\ntype = \"uniaxial-tension\"\ntraction = 200.0e6\naxis = \"x\"\norigin = [{origin}]\n");
    Case::from_toml(&text, mesh).unwrap()
}

#[test]
fn every_element_type_passes_the_patch_test_on_gmsh_meshes() {
    // Linear and bilinear/trilinear isoparametric elements reproduce a linear field
    // exactly: what is left is round-off of the direct solve (κ ≈ 1e4 here), far below
    // the 1e-8. The reaction balances the applied traction × area to round-off.
    for (mesh, dim, area) in [
        ("examples/meshes/plate_tri.msh", 2, 0.01),
        ("examples/meshes/plate_tri_binary.msh", 2, 0.01),
        ("examples/meshes/plate_quad.msh", 2, 0.01),
        ("examples/meshes/block_tet.msh", 3, 1.0),
        ("examples/meshes/block_tet_binary.msh", 3, 1.0),
        ("examples/meshes/block_hex.msh", 3, 1.0),
    ] {
        let r = run(&uniaxial(mesh, dim), &format!("patch{dim}"), None);
        let e = r.summary.reference.as_ref().unwrap();
        assert!(
            e.max_norm_error < 1e-8,
            "{mesh}: norm error {:e}",
            e.max_norm_error
        );
        let m = r.summary.model.mesh.as_ref().unwrap();
        assert!(
            m.elements > 0 && m.nodes * dim == r.nodes.displacement.len(),
            "{mesh}"
        );
        let reaction = r.summary.observers.as_ref().unwrap()["low"].peak_n;
        assert!(
            (reaction / (200.0e6 * area) - 1.0).abs() < 1e-10,
            "{mesh}: reaction {reaction}"
        );
    }
}

#[test]
fn text_and_binary_files_hold_the_same_mesh() {
    for (a, b) in [
        (
            "examples/meshes/plate_tri.msh",
            "examples/meshes/plate_tri_binary.msh",
        ),
        (
            "examples/meshes/block_tet.msh",
            "examples/meshes/block_tet_binary.msh",
        ),
    ] {
        let ma = pdfem::mesh::msh::read_file(a.as_ref()).unwrap();
        let mb = pdfem::mesh::msh::read_file(b.as_ref()).unwrap();
        // Gmsh writes 16 significant digits in text and every bit in binary.
        assert_eq!(ma.nodes.len(), mb.nodes.len(), "{a}");
        let worst = ma
            .nodes
            .iter()
            .flatten()
            .zip(mb.nodes.iter().flatten())
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max);
        assert!(worst < 1e-15, "{a}: coordinates differ by {worst:e} m");
        assert_eq!(ma.connectivity, mb.connectivity, "{a}");
        assert_eq!(ma.kinds, mb.kinds, "{a}");
        assert_eq!(ma.physical, mb.physical, "{a}");
        assert_eq!(ma.entity_physicals, mb.entity_physicals, "{a}");
    }
}

/// K_t on the gross section (100 MPa) of a strip with a hole of R = 5 mm at the origin
/// (examples/hole_strip_mesh.toml, hole_strip_coupled.toml): the hoop strain of the
/// hole's edge between its node nearest x = 0 on the `side` of y (±1) and that node's
/// nearest neighbour on the edge, times E (on a free edge σ_tt = E ε_tt in plane
/// stress), over the traction.
fn stress_concentration(r: &RunResult, side: f64) -> f64 {
    let n = &r.nodes;
    let radius = 0.005;
    let at = |k: usize| [n.position[2 * k], n.position[2 * k + 1]];
    let mut hole: Vec<usize> = (0..n.damage.len())
        .filter(|&k| {
            let [x, y] = at(k);
            (x.hypot(y) - radius).abs() < 1e-8 && y * side > 0.0
        })
        .collect();
    hole.sort_by(|&a, &b| at(a)[0].abs().total_cmp(&at(b)[0].abs()));
    let a = hole[0];
    let dist = |k: usize| (at(k)[0] - at(a)[0]).hypot(at(k)[1] - at(a)[1]);
    let b = *hole[1..]
        .iter()
        .min_by(|&&p, &&q| dist(p).total_cmp(&dist(q)))
        .unwrap();
    let dx = [at(b)[0] - at(a)[0], at(b)[1] - at(a)[1]];
    let du = [
        n.displacement[2 * b] - n.displacement[2 * a],
        n.displacement[2 * b + 1] - n.displacement[2 * a + 1],
    ];
    let strain = (dx[0] * du[0] + dx[1] * du[1]) / (dx[0] * dx[0] + dx[1] * dx[1]);
    200.0e9 * strain / 100.0e6
}

#[test]
fn the_hole_strip_matches_howlands_stress_concentration() {
    // Howland (1930), d/W = 0.2, an infinitely long strip: K_t = 3.14 on the gross
    // section. This mesh (R/60 at the hole) gives 3.152; R/240 gives 3.153
    // (docs/validation.md): the 0.4 % is not the mesh's.
    let case = Case::from_file("examples/hole_strip_mesh.toml").unwrap();
    let kt = stress_concentration(&run(&case, "howland", None), 1.0);
    #[allow(clippy::approx_constant)] // Howland's table, not π
    let howland = 3.14;
    assert!((kt / howland - 1.0).abs() < 0.01, "K_t = {kt}");
}

#[test]
fn a_mesh_run_is_the_same_bits_on_one_and_two_threads() {
    let case = Case::from_file("examples/hole_strip_mesh.toml").unwrap();
    let a = run(&case, "bits1", Some(1));
    let b = run(&case, "bits2", Some(2));
    assert_eq!(a.nodes.displacement, b.nodes.displacement);
}

#[test]
fn adr_on_a_mesh_relaxes_to_the_exact_field_of_the_coupled_patch_test() {
    // The lattice's relaxation (solver::adr) over the mesh's forces
    // (solver::mesh_relax). Its out-of-balance rule at 1e-10 of the loads and
    // reactions leaves the coupled plate and the tetrahedral block within the issue's
    // 1e-8 of the exact uniform field (7.3e-10 on the plate): the relaxation converges
    // to the model's equilibrium, which the patch test shows is exact.
    // Its sums run in a fixed order: the plate is the same bits on one and two threads.
    let mut first = None;
    for (file, threads) in [
        ("examples/plate_tension_mesh_coupled.toml", Some(1)),
        ("examples/plate_tension_mesh_coupled.toml", Some(2)),
        ("tests/data/block_coupled_tet.toml", None),
    ] {
        let mut case = Case::from_file(file).unwrap();
        case.set_all(&["solver={type=\"adr\", tolerance=1e-10}"])
            .unwrap();
        let r = run(&case, "adr", threads);
        let s = &r.summary;
        assert_eq!(
            (s.solver.as_str(), s.converged),
            ("adr", Some(true)),
            "{file}"
        );
        let balance = s.details.relative_residual.unwrap();
        assert!(
            balance <= 1e-10 && s.steps > 100,
            "{file}: {balance:e} after {} iterations",
            s.steps
        );
        let e = s.reference.as_ref().unwrap().max_norm_error;
        assert!(e < 1e-8, "{file}: norm error {e:e}");
        match (threads, &first) {
            (Some(1), _) => first = Some(r.nodes.displacement.clone()),
            (Some(_), Some(u)) => assert_eq!(&r.nodes.displacement, u, "{file}: threads"),
            _ => {}
        }
    }
}

#[test]
fn mesh_input_errors_name_the_key_and_the_fix() {
    let base = std::fs::read_to_string("examples/plate_tension_mesh.toml").unwrap();
    let err = |changes: &[(&str, &str)]| -> String {
        let mut text = base.clone();
        for (from, to) in changes {
            assert!(text.contains(from), "{from}");
            text = text.replacen(from, to, 1);
        }
        let mut case = match Case::from_toml(&text, "case.toml") {
            Ok(c) => c,
            Err(e) => return e.to_string(),
        };
        case.set_str(
            "geometry.mesh",
            &format!("examples/{}", case.spec().geometry.mesh.clone().unwrap()),
        )
        .unwrap();
        match case.check() {
            Ok(_) => panic!("{changes:?} was accepted"),
            Err(e) => e.to_string(),
        }
    };
    type Change<'a> = &'a [(&'a str, &'a str)];
    let cases: [(Change, &[&str]); 9] = [
        (
            &[("meshes/plate_tri.msh", "../tests/data/plate_tri6.msh")],
            &["second-order", "ElementOrder = 1"],
        ),
        (
            &[("meshes/plate_tri.msh", "meshes/block_tet.msh")],
            &["3D mesh", "model.setting"],
        ),
        (
            &[("{ physical = \"left\" }", "{ physical = \"lft\" }")],
            &["no physical group \"lft\"", "\"left\" (1D)"],
        ),
        (
            &[(
                "right = { physical = \"right\" }",
                "right = { type = \"box\", min = [0.49, -0.5], max = [0.5, 0.5] }",
            )],
            &["traction", "boundary facets", "Physical Curve"],
        ),
        (
            &[(
                "[solver]\ntype = \"static\"",
                "[solver]\ntype = \"adr\"\nlinear = false",
            )],
            &["solver.linear", "nonlinear", "leave solver.linear out"],
        ),
        (
            &[(
                "[solver]\ntype = \"static\"",
                "[solver]\ntype = \"dynamic\"",
            )],
            &["solver.type"],
        ),
        (
            &[(
                "density = 7850.0",
                "density = 7850.0\ncritical_stretch = 0.01",
            )],
            &["material.critical_stretch", "no PD points", "[pd]"],
        ),
        (
            &[("poisson_ratio = 0.3", "poisson_ratio = 0.5")],
            &["material.poisson_ratio"],
        ),
        (
            &[("meshes/plate_tri.msh", "meshes/missing.msh")],
            &["geometry.mesh", "cannot read"],
        ),
    ];
    for (changes, want) in cases {
        let e = err(changes);
        for w in want {
            assert!(e.contains(w), "{changes:?}: {e}");
        }
    }
    // A body free to move is refused by the solve, with what to add.
    let free = base.replace(
        "[[bc]]\nset = \"bottom\"\naxis = \"y\"\nkind = \"displacement\"\n",
        "",
    );
    let mut case = Case::from_toml(&free, "case.toml").unwrap();
    case.set_str("geometry.mesh", "examples/meshes/plate_tri.msh")
        .unwrap();
    let e = case.run(out("free")).unwrap_err().to_string();
    let _ = std::fs::remove_dir_all(out("free"));
    assert!(
        e.contains("free to move (translation along y)") && e.contains("[[bc]]"),
        "{e}"
    );
}

#[test]
fn the_coupled_patch_test_holds_on_unstructured_triangles_and_tetrahedra() {
    // PD points at the mesh's nodes, FEM around them by shared nodes: under a uniform
    // strain the corrected families feel no ghost force, so the linear field is exact
    // to the solve's round-off (the issue asks ≤ 1e-8).
    for (file, pd_min) in [
        ("examples/plate_tension_mesh_coupled.toml", 1000),
        ("tests/data/block_coupled_tet.toml", 300),
    ] {
        let case = Case::from_file(file).unwrap();
        let r = run(&case, "coupled", None);
        let s = &r.summary;
        assert!(
            s.model.pd_points >= pd_min && s.model.bonds > 0,
            "{file}: {} PD points",
            s.model.pd_points
        );
        let m = s
            .model
            .mesh
            .as_ref()
            .unwrap()
            .moment_correction
            .as_ref()
            .unwrap();
        assert!(
            m.residual < 1e-12 && m.constrained_points == s.model.pd_points,
            "{file}: {m:?}"
        );
        let e = s.reference.as_ref().unwrap().max_norm_error;
        assert!(e < 1e-8, "{file}: norm error {e:e}");
    }
    // The paper's own loading: tractions on both edges, nothing prescribed. The free
    // body is pinned, solved, and its rigid motion taken out (as the exact field's).
    let mut case = Case::from_file("examples/plate_tension_mesh_coupled.toml").unwrap();
    case.set_all(&[
        "bc=[]",
        "load=[{set=\"right\", traction=[200.0e6, 0.0]}, {set=\"left\", traction=[-200.0e6, 0.0]}]",
        "reference.origin=[0.0, 0.0]",
    ])
    .unwrap();
    let s = run(&case, "free", None).summary;
    assert_eq!(s.details.rigid_motion_removed, Some(true));
    let e = s.reference.as_ref().unwrap().max_norm_error;
    assert!(e < 1e-8, "free body: norm error {e:e}");
}

#[test]
fn the_moment_correction_is_what_removes_the_ghost_forces_of_mesh_nodes() {
    let case = Case::from_file("examples/plate_tension_mesh_coupled.toml").unwrap();
    let su = pdfem::case::mesh::mesh_setup::<2>(case.spec()).unwrap();
    let mut bonds = su.model.bonds.clone().unwrap();
    let strain = [[1e-3, 2e-4], [2e-4, -5e-4]];
    let corrected = bonds.ghost_force(&su.model.complete, strain);
    bonds.omega.fill(1.0);
    let raw = bonds.ghost_force(&su.model.complete, strain);
    // A raw family of an unstructured mesh is far from point-symmetric: its ghost force
    // is a sizeable share of one bond's; corrected, it is round-off.
    println!("ghost force: uncorrected {raw:.3e}, corrected {corrected:.3e}");
    assert!(raw > 1e-2, "uncorrected ghost force {raw:e}");
    assert!(corrected < 1e-11, "corrected ghost force {corrected:e}");
}

#[test]
fn the_iterative_solve_agrees_with_the_direct_one_on_meshes() {
    // BiCGSTAB with ILU(0): on the FEM strip (symmetric) and on the coupled plate (the
    // shared-node coupling's matrix is not symmetric), to the relative residual asked.
    for file in [
        "examples/hole_strip_mesh.toml",
        "examples/plate_tension_mesh_coupled.toml",
    ] {
        let direct = run(&Case::from_file(file).unwrap(), "direct", None);
        let mut case = Case::from_file(file).unwrap();
        case.set_all(&["solver.method=\"krylov\"", "solver.tolerance=1e-12"])
            .unwrap();
        let krylov = run(&case, "krylov", None);
        assert_eq!(krylov.summary.details.method.as_deref(), Some("krylov"));
        let its = krylov.summary.details.iterations.unwrap();
        assert!(
            its > 0 && krylov.summary.details.relative_residual.unwrap() < 1e-11,
            "{file}: {its}"
        );
        let scale = direct
            .nodes
            .displacement
            .iter()
            .fold(0.0f64, |a, v| a.max(v.abs()));
        let diff = direct
            .nodes
            .displacement
            .iter()
            .zip(&krylov.nodes.displacement)
            .fold(0.0f64, |a, (x, y)| a.max((x - y).abs()));
        assert!(
            diff < 1e-9 * scale,
            "{file}: direct and iterative differ by {diff:e} m of {scale:e}"
        );
    }
}

/// The coupled plate of examples/plate_tension_mesh_coupled.toml pulled to the strain
/// `strain` at its right edge (rollers on the left and bottom), with bonds that break at
/// the critical stretch `s0`, in `steps` implicit load steps.
fn pulled_plate(strain: f64, s0: f64, steps: u64) -> Case {
    let mut case = Case::from_file("examples/plate_tension_mesh_coupled.toml").unwrap();
    case.set_all(&[
        format!("material.critical_stretch={s0}"),
        "load=[]".into(),
        format!(
            "bc=[{{set=\"left\", axis=\"x\", kind=\"displacement\"}}, {{set=\"bottom\", axis=\"y\", kind=\"displacement\"}}, {{set=\"right\", axis=\"x\", kind=\"displacement\", value={}}}]",
            strain * 1.0
        ),
        format!("solver={{type=\"quasi-static\", mode=\"implicit\", load_steps={steps}}}"),
    ])
    .unwrap();
    case
}

#[test]
fn a_uniform_stress_breaks_the_first_bonds_of_a_mesh_at_e_times_s0() {
    // Under uniaxial stress σ every bond of a corrected family stretches by
    // n·ε·n = (σ/E)(cos²θ − ν sin²θ) (the coupled patch test makes the field exact), so
    // the first bond to break is the one nearest the load's axis, at σ = E s0 / (cos²θ −
    // ν sin²θ): E s0 for an aligned bond, 1 % above it for one 4.9° off. The 1 m plate
    // (H = 1 m, t = 0.01 m) reacts σ H t at the onset. Below E s0 by more than the
    // solve's error (a stretch from displacements of 1e-8 relative error, over bonds 50
    // times shorter than the plate) would be a bond stretched past the field.
    let (e, s0, h, t) = (200.0e9, 1.0e-3, 1.0, 0.01);
    let case = pulled_plate(1.001e-3, s0, 1);
    let r = run(&case, "onset1", Some(1));
    let obs = &r.summary.observers.as_ref().unwrap()["left"];
    let onset = obs.onset_n.flatten().expect("bonds break past s0");
    let ratio = onset / (e * s0 * h * t);
    println!("onset {onset:.6e} N: σ / (E s0) = {ratio:.9}");
    assert!(
        ratio > 1.0 - 1e-5 && ratio < 1.01,
        "σ_onset / (E s0) = {ratio}"
    );
    // The field was uniform, so the first break is the peak.
    assert_eq!(obs.peak_n, onset);
    assert!(r.summary.broken_bonds > 0);
    // Load steps that straddle the onset find the same load: it is the exact break
    // factor, not a step's.
    let r4 = run(&pulled_plate(1.001e-3, s0, 4), "onset4", None);
    let onset4 = r4.summary.observers.as_ref().unwrap()["left"]
        .onset_n
        .flatten()
        .unwrap();
    assert!(
        (onset4 / onset - 1.0).abs() < 1e-9,
        "onset {onset4:e} in 4 steps, {onset:e} in one"
    );
    // The same bits on two threads: the scan of critical bonds and the re-solves are
    // gathers in a fixed order.
    let r2 = run(&case, "onset2", Some(2));
    assert_eq!(r.history.rows, r2.history.rows);
    assert_eq!(r.nodes.damage, r2.nodes.damage);
}

#[test]
fn adr_load_steps_on_a_mesh_hold_the_elastic_field_until_the_step_past_e_times_s0() {
    // ADR load steps (`mode = "stepped"`) on the coupled plate in uniaxial tension:
    // each relaxation starts from the last equilibrium scaled to the new load, so the
    // uniform field's bonds reach their static stretch without a transient, and none
    // breaks before the load passes E s0. Twenty steps to 1.05 s0: step 19 (0.9975 s0)
    // holds, with the reaction of the exact field σ H t; step 20 breaks. (Relaxed from
    // the grips alone, the first bonds broke at step 18, 0.945 E s0.)
    let (e, s0, h, t) = (200.0e9, 1.0e-3, 1.0, 0.01);
    let mut case = pulled_plate(1.05e-3, s0, 20);
    case.set_all(&["solver.mode=\"stepped\""]).unwrap();
    let r = run(&case, "stepped1", Some(1));
    let obs = &r.summary.observers.as_ref().unwrap()["left"];
    let exact = e * 0.9975e-3 * h * t;
    println!(
        "peak {:.6e} N at step {:?}: {:.7} of the exact field's",
        obs.peak_n,
        obs.peak_step,
        obs.peak_n / exact
    );
    assert_eq!(obs.peak_step, Some(19));
    // The relaxation stops at the default rule's residual, 1e-6 of the loads here
    // (measured: the reaction within 6e-6 of σ H t).
    assert!(
        (obs.peak_n / exact - 1.0).abs() < 1e-4,
        "peak {} N against {exact} N",
        obs.peak_n
    );
    let broken = r.history.column("broken_bonds").unwrap();
    assert_eq!(broken[18], 0.0, "bonds broke below E s0");
    assert!(r.summary.broken_bonds > 0 && r.summary.details.mode.as_deref() == Some("stepped"));
    // The same bits on two threads: the sweep gathers, the bonds past s0 break in
    // point order.
    let r2 = run(&case, "stepped2", Some(2));
    assert_eq!(r.history.rows, r2.history.rows);
    assert_eq!(r.nodes.damage, r2.nodes.damage);
}

#[test]
fn no_fail_keeps_a_meshs_bonds_past_s0() {
    // The pulled plate past its onset (1.001 E s0): bonds break, implicit and explicit.
    // With the PD core in a no_fail box none does, in either solver (its bonds give
    // force past s0 as below it), and the implicit reaction is the linear one, σ H t.
    let no_fail = "no_fail=[{type=\"box\", min=[-0.31, -0.31], max=[0.31, 0.31]}]";
    let case = pulled_plate(1.001e-3, 1.0e-3, 1);
    assert!(run(&case, "nofail-ref", None).summary.broken_bonds > 0);
    let mut kept = case.clone();
    kept.set_all(&[no_fail]).unwrap();
    let r = run(&kept, "nofail", None);
    assert_eq!(r.summary.broken_bonds, 0);
    let peak = r.summary.observers.as_ref().unwrap()["left"].peak_n;
    assert!(
        (peak / (200.0e9 * 1.001e-3 * 0.01) - 1.0).abs() < 1e-6,
        "{peak}"
    );
    let mut explicit = kept.clone();
    explicit
        .set_all(&["solver={type=\"explicit\", steps=400}"])
        .unwrap();
    assert_eq!(
        run(&explicit, "nofail-explicit", None).summary.broken_bonds,
        0
    );
    let mut outside = case.clone();
    outside
        .set_all(&["no_fail=[{type=\"box\", min=[5.0, 5.0], max=[6.0, 6.0]}]"])
        .unwrap();
    let e = outside.check().unwrap_err().to_string();
    assert!(e.contains("no_fail[0]") && e.contains("no node"), "{e}");
}

#[test]
fn fracture_on_a_mesh_asks_for_what_it_needs() {
    let base = Case::from_file("examples/hole_plate_mesh.toml").unwrap();
    let err = |sets: &[&str]| -> String {
        let mut case = base.clone();
        case.set_all(sets).unwrap();
        match case.check() {
            Ok(_) => panic!("{sets:?} was accepted"),
            Err(e) => e.to_string(),
        }
    };
    let cases: [(&[&str], &[&str]); 9] = [
        (
            &["crack=[{type=\"segment\", a=[0.0, 0.0245], b=[0.0, 0.0249]}]"],
            &["crack[0]", "FEM region", "element"],
        ),
        (
            &["crack=[{type=\"segment\", a=[0.1, 0.1], b=[0.2, 0.1]}]"],
            &["crack[0]", "cuts no bond"],
        ),
        (
            &["crack=[{type=\"polygon\", vertices=[[0,0,0],[1,0,0],[0,1,0]]}]"],
            &["crack[0]", "3D pre-crack in a 2D mesh", "segment"],
        ),
        (
            &["model.formulation=\"lps\"", "material.poisson_ratio=1.2"],
            &["material.poisson_ratio", "outside (-1, 0.5)"],
        ),
        (
            &["solver={type=\"quasi-static\", mode=\"per-iteration\", iterations=2000}"],
            &["solver.mode", "`per-iteration`", "implicit", "stepped"],
        ),
        (
            &["solver.cascade_patch=3.5"],
            &["solver.cascade_patch", "whole-model"],
        ),
        (
            &["solver.cascade_recycle=4"],
            &["solver.cascade_recycle", "whole-model"],
        ),
        (
            &["material.critical_stretch=-0.1"],
            &["material.critical_stretch", "positive"],
        ),
        (
            &["material.energy_release_rate=100.0"],
            &["energy_release_rate", "not both"],
        ),
    ];
    for (sets, want) in cases {
        let e = err(sets);
        for w in want {
            assert!(e.contains(w), "{sets:?}: {e}");
        }
    }
    // No fracture criterion: the run says which key to give.
    let mut case = Case::from_file("examples/plate_tension_mesh_coupled.toml").unwrap();
    case.set_all(&["solver={type=\"quasi-static\", mode=\"implicit\", load_steps=2}"])
        .unwrap();
    let e = case.run(out("nos0")).unwrap_err().to_string();
    let _ = std::fs::remove_dir_all(out("nos0"));
    assert!(e.contains("material.critical_stretch"), "{e}");
}

/// A run's cracked points (damage ≥ 0.3), their positions (m) in `D` dimensions.
fn cracked_points<const D: usize>(r: &RunResult) -> Vec<[f64; D]> {
    let n = &r.nodes;
    (0..n.damage.len())
        .filter(|&k| n.damage[k] >= 0.3)
        .map(|k| std::array::from_fn(|d| n.position[D * k + d]))
        .collect()
}

/// A 2D run's cracked points (damage ≥ 0.3): their count, x range (m) and largest |y|
/// (m).
fn cracked_band(r: &RunResult) -> (usize, f64, f64, f64) {
    let cracked = cracked_points::<2>(r);
    let x_lo = cracked.iter().map(|p| p[0]).fold(f64::INFINITY, f64::min);
    let x_hi = cracked
        .iter()
        .map(|p| p[0])
        .fold(f64::NEG_INFINITY, f64::max);
    let y_max = cracked.iter().map(|p| p[1].abs()).fold(0.0, f64::max);
    (cracked.len(), x_lo, x_hi, y_max)
}

#[test]
#[ignore = "about 45 s: the 0.5 mm mesh's 90 re-solves; docs/validation.md, Meshes"]
fn the_hole_plate_on_a_mesh_peaks_with_the_lattices() {
    // The paper's example 3 on a triangle mesh of the lattice's spacing against the
    // lattice: the issue asks the peak within 3 %, and the crack through the same band.
    let lattice = Case::from_file("examples/hole_plate_implicit.toml").unwrap();
    let mesh = Case::from_file("examples/hole_plate_mesh.toml").unwrap();
    let l = run(&lattice, "hp-lattice", None);
    let m = run(&mesh, "hp-mesh", None);
    let peak = |r: &RunResult| r.summary.observers.as_ref().unwrap()["top"].peak_n;
    let (pl, pm) = (peak(&l), peak(&m));
    println!(
        "peak: lattice {pl:.2} N, mesh {pm:.2} N ({:+.2} %)",
        100.0 * (pm / pl - 1.0)
    );
    assert!((pm / pl - 1.0).abs() < 0.03, "lattice {pl} N, mesh {pm} N");
    // The cracked points (damage ≥ 0.3): a band along y = 0 from the hole to the FEM
    // frame on both sides, as the lattice's.
    for (name, r) in [("lattice", &l), ("mesh", &m)] {
        let (count, x_lo, x_hi, y_max) = cracked_band(r);
        println!(
            "{name}: {count} cracked points, x in [{x_lo:.4}, {x_hi:.4}] m, |y| ≤ {y_max:.5} m"
        );
        assert!(
            x_lo < -0.022 && x_hi > 0.022,
            "{name}: the crack stops short"
        );
        // Within 1.5 mm (three spacings) of the load-normal line through the hole.
        assert!(
            y_max <= 1.5e-3,
            "{name}: the crack leaves the band (|y| = {y_max})"
        );
    }
}

#[test]
fn a_kept_lu_and_bicgstab_break_the_same_bonds_on_a_mesh() {
    // The direct re-solves iterate on an LU some breaks old before they refactor
    // (statics::mesh::MeshResolver); BiCGSTAB + ILU(0) restarts from the last solution.
    // Both stop at the relative residual 1e-8, far inside the tie margin of 1e-5 that
    // decides which bonds break together: the same bonds break, and the loads agree
    // to the solves' error. The hole plate at 1 mm (3,090 nodes, about 100 solves).
    let mut case = Case::from_file("examples/hole_plate_mesh.toml").unwrap();
    case.set_all(&[
        "geometry.mesh=\"meshes/hole_plate_coupled_1mm.msh\"",
        "pd.horizon=3e-3",
    ])
    .unwrap();
    let direct = run(&case, "kept-lu", None);
    case.set_all(&["solver.method=\"krylov\""]).unwrap();
    let krylov = run(&case, "bicgstab", None);
    let d = &direct.summary;
    assert!(
        d.details.factorisations.unwrap() < d.details.solves.unwrap() / 4,
        "{:?} factorisations for {:?} solves",
        d.details.factorisations,
        d.details.solves
    );
    assert_eq!(d.broken_bonds, krylov.summary.broken_bonds);
    assert_eq!(direct.nodes.damage, krylov.nodes.damage);
    let peak = |r: &RunResult| r.summary.observers.as_ref().unwrap()["top"].peak_n;
    let (a, b) = (peak(&direct), peak(&krylov));
    assert!((a / b - 1.0).abs() < 1e-6, "peaks {a} and {b}");
}

#[test]
fn a_damped_explicit_run_on_a_mesh_settles_on_the_static_answer() {
    // Velocity Verlet with lumped masses on the coupled plate, the right edge moved by
    // 10 µm on a smooth 2 ms ramp, then held, with mass-proportional damping of
    // 8000 /s (about half the lowest mode's critical value): 4 ms later the slowest
    // mode has decayed by e^-16 and the plate is at rest in the static state. The
    // explicit forces use the bonds' nonlinear stretch and the static solve their
    // linearisation, which differ at a strain of 1e-5 by its square: the reactions agree
    // far inside 1e-6 (measured 6e-8). Bond-based and the LPS (whose explicit forces
    // add the dilatation term along the deformed bonds); the LPS run is also the same
    // bits on one and two threads.
    for (formulation, nu) in [("bond-based", "0.3333333333333333"), ("lps", "0.3")] {
        let mut case = Case::from_file("examples/plate_tension_mesh_coupled.toml").unwrap();
        case.set_all(&[
            "load=[]",
            "bc=[{set=\"left\", axis=\"x\", kind=\"displacement\"}, {set=\"bottom\", axis=\"y\", kind=\"displacement\"}, {set=\"right\", axis=\"x\", kind=\"displacement\", value=1.0e-5, ramp={type=\"smooth\", duration=2.0e-3}}]",
            &format!("model.formulation=\"{formulation}\""),
            &format!("material.poisson_ratio={nu}"),
        ])
        .unwrap();
        let mut explicit = case.clone();
        explicit
            .set_all(&["solver={type=\"explicit\", end_time=6.0e-3, damping=8000.0}"])
            .unwrap();
        let d = run(&explicit, "damped", None);
        let s = run(&case, "damped-static", None);
        let reaction = |r: &RunResult| *r.history.column("left_fx_N").unwrap().last().unwrap();
        let (rd, rs) = (reaction(&d), reaction(&s));
        println!("{formulation}: reaction: explicit {rd:.9e} N, static {rs:.9e} N");
        assert!(
            (rd / rs - 1.0).abs() < 1e-6,
            "{formulation}: explicit {rd}, static {rs}"
        );
        let ke = *d
            .history
            .column("kinetic_energy_J")
            .unwrap()
            .last()
            .unwrap();
        assert!(ke < 1e-15, "{formulation}: kinetic energy left: {ke:e} J");
        let dt = d.summary.time_step_s.unwrap();
        let limit = d.summary.model.stable_time_step_s.unwrap();
        assert!(
            (dt / limit - 0.8).abs() < 1e-12,
            "dt {dt:e} of the limit {limit:e}"
        );
        if formulation == "lps" {
            let one = run(&explicit, "damped-1", Some(1));
            assert_eq!(one.nodes.displacement, d.nodes.displacement);
        }
    }
}

#[test]
fn an_explicit_crack_on_a_mesh_runs_from_the_hole_and_is_the_same_bits_on_two_threads() {
    // The hole plate at 1 mm pulled apart at 2 m/s: bonds break where their nonlinear
    // stretch passes s0, the crack leaves the hole's sides along the load-normal line
    // and reaches the FEM frame, and the run (a gather per point, bonds broken in point
    // order) is the same bits on one and two threads.
    let mut case = Case::from_file("examples/hole_plate_mesh.toml").unwrap();
    case.set_all(&[
        "geometry.mesh=\"meshes/hole_plate_coupled_1mm.msh\"",
        "pd.horizon=3e-3",
        "solver={type=\"explicit\", end_time=1.5e-4}",
        "bc=[{set=\"top\", axis=\"y\", kind=\"velocity\", value=2.0, ramp={type=\"linear\", duration=1e-5}}, {set=\"bottom\", axis=\"y\", kind=\"velocity\", value=-2.0, ramp={type=\"linear\", duration=1e-5}}, {set=\"pin\", axis=\"x\", kind=\"displacement\"}]",
    ])
    .unwrap();
    let one = run(&case, "explicit1", Some(1));
    let two = run(&case, "explicit2", Some(2));
    assert_eq!(one.nodes.displacement, two.nodes.displacement);
    assert_eq!(one.nodes.damage, two.nodes.damage);
    assert!(one.summary.broken_bonds > 1000);
    let (count, x_lo, x_hi, y_max) = cracked_band(&one);
    println!("{count} cracked points, x in [{x_lo:.4}, {x_hi:.4}] m, |y| ≤ {y_max:.4} m");
    assert!(x_lo < -0.02 && x_hi > 0.02, "the crack stops short");
    assert!(y_max <= 3e-3, "the crack leaves the band: |y| = {y_max}");
}

#[test]
fn the_stiffened_panel_cracks_from_its_cutout_towards_the_stiffeners() {
    // examples/stiffened_panel_3d.toml: tension along x on a plate with a circular
    // cutout. The hoop stress at a hole in uniaxial tension peaks at the two points on
    // the diameter normal to the load (Kirsch: 3σ at θ = ±90°) and is compressive on
    // the load axis (−σ at θ = 0°, 180°): the cracks start at (0, ±R) and run normal to
    // the load, across the PD rectangle (|y| ≤ 44 mm) towards the stiffeners; none
    // starts at (±R, 0).
    let case = Case::from_file("examples/stiffened_panel_3d.toml").unwrap();
    let r = run(&case, "panel", None);
    let cracked = cracked_points::<3>(&r);
    let (r0, h) = (0.02, 0.002);
    for side in [1.0, -1.0] {
        let arm: Vec<&[f64; 3]> = cracked.iter().filter(|p| p[1] * side > 0.0).collect();
        let from_edge = arm
            .iter()
            .any(|p| (p[1].abs() - r0).abs() < 2.0 * h && p[0].abs() < 2.0 * h);
        let reach = arm.iter().map(|p| p[1].abs()).fold(0.0, f64::max);
        let off = arm.iter().map(|p| p[0].abs()).fold(0.0, f64::max);
        println!(
            "side {side}: {} cracked points, reach |y| = {reach:.4} m, |x| ≤ {off:.4} m",
            arm.len()
        );
        assert!(from_edge, "side {side}: no crack at the cutout's edge");
        assert!(
            reach > 0.04,
            "side {side}: the crack stops at |y| = {reach}"
        );
        assert!(
            off < 5.0 * h,
            "side {side}: the crack leaves the load-normal line: |x| = {off}"
        );
    }
    assert!(
        !cracked.iter().any(|p| p[1].abs() < 4.0 * h),
        "a crack at the cutout's compressive points (±R, 0)"
    );
    let obs = &r.summary.observers.as_ref().unwrap()["right"];
    assert!(obs.onset_n.flatten().unwrap() < obs.peak_n);
}

/// The largest force (N) a uniform strain `eps` puts on the corrected (complete) PD
/// points of `model`, over the largest pair-bond force there.
fn lps_ghost_force(model: &pdfem::coupling::mesh_model::MeshModel<2>, eps: [[f64; 2]; 2]) -> f64 {
    let u: [Vec<f64>; 2] = std::array::from_fn(|d| {
        model
            .positions
            .iter()
            .map(|p| eps[d][0] * p[0] + eps[d][1] * p[1])
            .collect()
    });
    let f = model.internal_forces(&u);
    let b = model.bonds.as_ref().unwrap();
    let mut worst = 0.0f64;
    let mut bond = 0.0f64;
    for &i in &model.complete {
        worst = worst.max(f[i][0].hypot(f[i][1]));
        for k in b.start[i]..b.start[i + 1] {
            bond = bond.max((b.omega[k] * b.coef[k] * b.stretch(k, i, &u)).abs());
        }
    }
    worst / bond
}

#[test]
fn the_lps_on_a_mesh_passes_the_coupled_patch_test_at_any_poisson_ratio() {
    // The LPS's two terms each get their own moment correction (docs/model.md §10):
    // the dilatation's makes every complete family's weighted volume m₀, its second
    // moment isotropic and its first zero, so θ of a uniform strain is its trace and
    // the dilatation force vanishes; the pair term's takes its third moment out. The
    // coupled patch test is then exact to the solve's round-off (the issue asks
    // ≤ 1e-8) at ν = 0.2 and 0.3 in plane stress and in a 3D block of tetrahedra.
    for (file, nu) in [
        ("examples/plate_tension_mesh_coupled.toml", "0.3"),
        ("examples/plate_tension_mesh_coupled.toml", "0.2"),
        ("tests/data/block_coupled_tet.toml", "0.3"),
    ] {
        let mut case = Case::from_file(file).unwrap();
        case.set_all(&[
            "model.formulation=\"lps\"",
            &format!("material.poisson_ratio={nu}"),
        ])
        .unwrap();
        let s = run(&case, "lps-patch", None).summary;
        assert_eq!(s.model.formulation, "lps");
        let e = s.reference.as_ref().unwrap().max_norm_error;
        println!("{file}, nu = {nu}: norm error {e:e}");
        assert!(e < 1e-8, "{file}, nu = {nu}: norm error {e:e}");
    }
    // Without the corrections a uniform strain pushes the mesh's points; with them the
    // push is round-off.
    let mut case = Case::from_file("examples/plate_tension_mesh_coupled.toml").unwrap();
    case.set_all(&["model.formulation=\"lps\"", "material.poisson_ratio=0.3"])
        .unwrap();
    let su = pdfem::case::mesh::mesh_setup::<2>(case.spec()).unwrap();
    let eps = [[1e-3, 2e-4], [2e-4, -5e-4]];
    let corrected = lps_ghost_force(&su.model, eps);
    let mut raw = su.model.clone();
    let moduli = pdfem::material::lps_moduli(raw.setting, 200.0e9, 0.3);
    let mut bonds = raw.bonds.take().unwrap();
    bonds.omega.fill(1.0);
    let is_pd: Vec<bool> = raw
        .kind
        .iter()
        .map(|k| *k == pdfem::lattice::NodeKind::Pd)
        .collect();
    let ones = vec![1.0; bonds.len()];
    let dil = pdfem::pd::point_lps::PointDilatation::new(
        (&bonds, &ones),
        (&raw.volume, &is_pd),
        (&raw.elements, &raw.incidence),
        moduli,
        0.01,
    );
    dil.set_pair(&mut bonds, &raw.volume, moduli);
    raw.bonds = Some(bonds);
    raw.lps = Some(dil);
    let uncorrected = lps_ghost_force(&raw, eps);
    println!("LPS ghost force: uncorrected {uncorrected:.3e}, corrected {corrected:.3e}");
    assert!(uncorrected > 1e-2, "uncorrected {uncorrected:e}");
    assert!(corrected < 1e-11, "corrected {corrected:e}");
}

#[test]
fn the_lps_reads_the_hole_strips_stress_concentration_through_its_pd_ring() {
    // examples/hole_strip_coupled.toml: a PD ring around the hole, FEM beyond. The PD
    // points at the hole's edge miss part of their horizon. Bond-based, they are
    // softer than the continuum and the edge strains 5 % more than the FEM mesh's
    // (3.30 against 3.153, docs/validation.md). The LPS normalises each point's
    // dilatation by its own weighted volume, so a truncated family still expands as
    // the continuum does: at ν = 0.3 the ring reads within 1 % of the FEM mesh
    // (measured 3.171 and 3.129 at the hole's top and bottom).
    let mut case = Case::from_file("examples/hole_strip_coupled.toml").unwrap();
    case.set_all(&["model.formulation=\"lps\"", "material.poisson_ratio=0.3"])
        .unwrap();
    let r = run(&case, "lps-kt", None);
    for side in [1.0, -1.0] {
        let kt = stress_concentration(&r, side);
        println!("side {side}: E eps_tt / sigma = {kt:.4}");
        assert!((kt / 3.153 - 1.0).abs() < 0.01, "side {side}: {kt}");
    }
}

#[test]
fn a_pre_cracked_strip_on_a_mesh_breaks_at_the_lefm_load() {
    // tests/data/cct_strip_mesh.toml: the centre-cracked PMMA strip of docs/validation.md
    // ("Onset against LEFM", a/b = 0.3, LEFM load 266.06 N) on 0.5 mm triangles, all PD,
    // the long-range kernel at δ = 3h, the crack a `[[crack]]` segment. The lattice at
    // the same Δ and m reaches 1.082 of LEFM (perturbed points 1.10–1.14): the m = 3
    // discretisation's own excess. 10 % holds it, and the mesh's 1.061. The crack runs
    // from both tips to both edges.
    let case = Case::from_file("tests/data/cct_strip_mesh.toml").unwrap();
    let r = run(&case, "cct", None);
    let top = r.history.column("top_fy_N").unwrap();
    let mut first_peak = 0.0f64;
    for f in top {
        if f < 0.9 * first_peak {
            break;
        }
        first_peak = first_peak.max(f);
    }
    let lefm = 266.06;
    let paths = r
        .summary
        .model
        .mesh
        .as_ref()
        .unwrap()
        .crack_paths
        .clone()
        .unwrap();
    println!(
        "first peak {first_peak:.2} N = {:.4} of LEFM; paths {paths:?}",
        first_peak / lefm
    );
    assert!((first_peak / lefm - 1.0).abs() < 0.1, "{first_peak} N");
    let reach = |side: f64| {
        paths
            .iter()
            .flat_map(|p| &p.ends)
            .any(|e| e.position_m[0] * side > 0.0175)
    };
    assert!(reach(1.0) && reach(-1.0), "{paths:?}");
    // The pre-crack tip tracker runs on the mesh's nodes too: both tips, both grown to
    // the edges, with their initiation angles.
    let crack = r.summary.crack.as_ref().unwrap();
    assert_eq!(crack.tips.len(), 2);
    for tip in &crack.tips {
        let end = tip.final_position_m.as_ref().unwrap();
        println!(
            "tip at {:?}: initiation {:?}°, end {end:?}",
            tip.origin_m, tip.initiation_angle_deg
        );
        assert!(
            end[0].abs() > 0.0175 && tip.initiation_angle_deg.is_some(),
            "{tip:?}"
        );
    }
}

#[test]
fn the_hatch_corner_cracks_from_its_stress_peak_to_the_deck_edge() {
    // examples/hatch_corner.toml: the deck beside a hatch pulled along the ship. The
    // net section above the hatch carries the load, and the rounded corner (R = 10 mm,
    // centre (50, 30) mm) concentrates it where the arc meets the hatch's long edge.
    // The crack starts on the arc there and runs across the net section, normal to
    // the load, to the deck's edge at y = 100 mm; nothing cracks on the far side of the
    // corner (x > 70 mm) or below the long edge.
    let case = Case::from_file("examples/hatch_corner.toml").unwrap();
    let r = run(&case, "hatch", None);
    let cracked = cracked_points::<2>(&r);
    let (cx, cy, radius, h) = (0.05, 0.03, 0.01, 0.001);
    let on_arc = cracked.iter().any(|p| {
        ((p[0] - cx).hypot(p[1] - cy) - radius).abs() < 2.0 * h && p[0] >= cx && p[1] >= cy
    });
    let reach = cracked.iter().map(|p| p[1]).fold(0.0, f64::max);
    let (x_lo, x_hi) = cracked
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
            (a.min(p[0]), b.max(p[0]))
        });
    let o = &r.summary.observers.as_ref().unwrap()["right"];
    println!(
        "{} cracked points, x in [{x_lo:.4}, {x_hi:.4}] m, up to y = {reach:.4} m; onset {:?} N, peak {:?} N",
        cracked.len(),
        o.onset_n,
        o.peak_n
    );
    assert!(on_arc, "no crack at the corner's arc");
    assert!(reach > 0.097, "the crack stops at y = {reach}");
    assert!(
        x_lo > 0.04 && x_hi < 0.07,
        "the crack leaves the corner's band: x in [{x_lo}, {x_hi}]"
    );
    assert!(
        cracked.iter().all(|p| p[1] > cy - h),
        "a crack below the corner"
    );
}

/// A key for a point's position (m), to 1 nm: the structured meshes' nodes are the
/// lattice's points to a few ulps.
fn key<const D: usize>(x: &[f64]) -> [i64; D] {
    std::array::from_fn(|d| (x[d] * 1e9).round() as i64)
}

/// The largest difference (relative to the largest force) between the lattice's and the
/// mesh's internal forces, both at the same displacements: a seeded field of up to
/// 0.1 mm (bond stretches up to 1e-2: a stretch `|ξ + η|/|ξ| − 1` is good to an ulp of
/// 1, so a smaller field would compare the two codes' round-off of it, 2e-12 of a
/// stretch of 1e-4; the cases have no fracture, so nothing breaks). The lattice's
/// nonlinear bond forces and FEM forces against the mesh's explicit forces, node by
/// node.
fn force_difference<const D: usize>(lattice: &str, mesh: &str) -> f64 {
    let lat = Case::from_file(lattice).unwrap();
    let mut su = pdfem::case::build::setup::<D>(lat.spec()).unwrap();
    let msh = Case::from_file(mesh).unwrap();
    let mut ms = pdfem::case::mesh::mesh_setup::<D>(msh.spec()).unwrap();
    let m = &mut su.model;
    let mm = &mut ms.model;
    let present = m.present();
    let mut seed = 0x2545_f491_4f6c_dd1du64;
    let mut next = move || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    };
    let slot_of: std::collections::HashMap<[i64; D], usize> = (0..m.slots())
        .filter(|&s| present[s])
        .map(|s| (key::<D>(&m.grid.position(s)), s))
        .collect();
    let mut u: [Vec<f64>; D] = std::array::from_fn(|_| vec![0.0; m.slots()]);
    let mut um: [Vec<f64>; D] = std::array::from_fn(|_| vec![0.0; mm.nodes()]);
    let mut pairs = Vec::new();
    for (i, p) in mm.positions.iter().enumerate() {
        let s = *slot_of
            .get(&key::<D>(p))
            .unwrap_or_else(|| panic!("{mesh}: node {i} at {p:?} is no lattice point"));
        for d in 0..D {
            let v = 2e-4 * next();
            u[d][s] = v;
            um[d][i] = v;
        }
        pairs.push((s, i));
    }
    assert_eq!(
        pairs.len(),
        slot_of.len(),
        "{mesh}: a lattice point has no node"
    );
    let mut f: [Vec<f64>; D] = std::array::from_fn(|_| vec![0.0; m.slots()]);
    assert_eq!(m.internal_force(&u, &mut f), 0);
    let (fm, broken) = mm.explicit_forces(&um, f64::INFINITY, &mut Default::default());
    assert_eq!(broken, 0);
    let (mut largest, mut diff) = (0.0f64, 0.0f64);
    for &(s, i) in &pairs {
        for d in 0..D {
            largest = largest.max(f[d][s].abs());
            diff = diff.max((f[d][s] - fm[i][d]).abs());
        }
    }
    diff / largest
}

#[test]
fn a_structured_mesh_with_partial_volumes_is_the_lattices_model() {
    // The check: a structured quad/hex mesh of a box through the lattice's
    // points, with the lattice's partial volumes and without the moment correction,
    // is the lattice's coupled model: the same forces for the same displacements, and
    // the same static answer.
    for (lattice, mesh, dim) in [
        (
            "tests/data/structured_plate_lattice.toml",
            "tests/data/structured_plate_mesh.toml",
            2,
        ),
        (
            "tests/data/structured_block_lattice.toml",
            "tests/data/structured_block_mesh.toml",
            3,
        ),
    ] {
        let df = match dim {
            2 => force_difference::<2>(lattice, mesh),
            _ => force_difference::<3>(lattice, mesh),
        };
        let a = run(
            &Case::from_file(lattice).unwrap(),
            "structured-lattice",
            None,
        );
        let b = run(&Case::from_file(mesh).unwrap(), "structured-mesh", None);
        assert_eq!(
            a.summary.model.pd_points, b.summary.model.pd_points,
            "{mesh}"
        );
        assert_eq!(
            a.summary.model.fem_nodes, b.summary.model.fem_nodes,
            "{mesh}"
        );
        let at: std::collections::HashMap<Vec<i64>, usize> = (0..a.nodes.damage.len())
            .map(|k| {
                let p = &a.nodes.position[dim * k..dim * (k + 1)];
                (p.iter().map(|x| (x * 1e9).round() as i64).collect(), k)
            })
            .collect();
        let (mut largest, mut du) = (0.0f64, 0.0f64);
        for k in 0..b.nodes.damage.len() {
            let p = &b.nodes.position[dim * k..dim * (k + 1)];
            let key: Vec<i64> = p.iter().map(|x| (x * 1e9).round() as i64).collect();
            let j = at[&key];
            for d in 0..dim {
                largest = largest.max(a.nodes.displacement[dim * j + d].abs());
                du = du.max(
                    (a.nodes.displacement[dim * j + d] - b.nodes.displacement[dim * k + d]).abs(),
                );
            }
        }
        let residual = |r: &RunResult| r.summary.details.relative_residual.unwrap();
        let floor = residual(&a) + residual(&b);
        println!(
            "{mesh}: forces {df:.2e}, displacements {:.2e} (relative residuals {:.1e} and {:.1e})",
            du / largest,
            residual(&a),
            residual(&b)
        );
        // The models: their forces differ by round-off (the bonds' summation order, and
        // Gmsh's coordinates, a few ulps off the lattice's, which give the bonds at
        // exactly δ a force of 1e-16 of a whole bond's).
        assert!(df < 1e-12, "{mesh}: forces differ by {df:e} of the largest");
        // The solutions: a direct solve's error is its residual times the condition
        // number, so each answer is the model's to about 1e-13 here; the two agree to
        // 1e-12 (the figure) and to within ten times the solves' residuals.
        assert!(
            du / largest < 1e-12 && du / largest < 10.0 * floor,
            "{mesh}: displacements differ by {:e}",
            du / largest
        );
    }
    // The LPS's two terms take whole volumes: partial volumes with it are refused.
    let mut lps = Case::from_file("tests/data/structured_plate_mesh.toml").unwrap();
    lps.set_all(&["model.formulation=\"lps\"", "material.poisson_ratio=0.3"])
        .unwrap();
    let e = lps.check().unwrap_err().to_string();
    assert!(e.contains("pd.partial_volumes"), "{e}");
}
