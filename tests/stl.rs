//! STL bodies (`geometry.body = { type = "stl", file = ... }`): a closed surface's
//! inside holds the lattice, exactly the box's for a box, the inscribed polyhedron's for
//! a triangulated ball; open surfaces and misplaced STL shapes are refused; a run from
//! an STL body resumes with its file found where the first run found it.

use pdfem::case::build::setup;
use pdfem::geometry::stl;
use pdfem::simulation::{run, RunError, RunOptions};
use pdfem::Case;
use std::path::{Path, PathBuf};

fn fresh(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("pdfem-stl-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The box [lo, hi] as text STL, outward triangles, coordinates written as given.
fn box_stl(lo: [&str; 3], hi: [&str; 3], drop_last: bool) -> String {
    let v = |i: usize| {
        [
            if i & 1 == 0 { lo[0] } else { hi[0] },
            if i & 2 == 0 { lo[1] } else { hi[1] },
            if i & 4 == 0 { lo[2] } else { hi[2] },
        ]
    };
    let quads = [
        [0, 2, 3, 1],
        [4, 5, 7, 6],
        [0, 1, 5, 4],
        [2, 6, 7, 3],
        [0, 4, 6, 2],
        [1, 3, 7, 5],
    ];
    let mut tris: Vec<[usize; 3]> = quads
        .iter()
        .flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]])
        .collect();
    if drop_last {
        tris.pop();
    }
    let mut s = String::from("solid box\n");
    for t in tris {
        s += "facet normal 0 0 0\nouter loop\n";
        for i in t {
            let p = v(i);
            s += &format!("vertex {} {} {}\n", p[0], p[1], p[2]);
        }
        s += "endloop\nendfacet\n";
    }
    s + "endsolid box\n"
}

#[test]
fn a_closed_stl_box_is_the_box_body_to_the_bit() {
    // examples/block_tension_3d.toml (nodes on every face of the box) with its body
    // given as a 12-triangle STL of the same box: the same nodes, so the same solve, on
    // the regular lattice and on perturbed points.
    let dir = fresh("box");
    let file = dir.join("block.stl");
    std::fs::write(
        &file,
        box_stl(["0.0", "0.0", "0.0"], ["0.02", "0.02", "0.04"], false),
    )
    .unwrap();
    for arrangement in ["regular", "perturbed"] {
        let mut shape = Case::from_file("examples/block_tension_3d.toml").unwrap();
        shape
            .set_all(&[&format!("lattice.arrangement=\"{arrangement}\"")])
            .unwrap();
        let mut from_stl = shape.clone();
        from_stl
            .set_all(&[&format!(
                "geometry.body={{type=\"stl\", file=\"{}\"}}",
                file.display()
            )])
            .unwrap();
        let opts = |name: &str| RunOptions {
            out: dir.join(format!("{arrangement}-{name}")),
            quiet: true,
            ..Default::default()
        };
        let a = shape.run_with(opts("shape")).unwrap();
        let b = from_stl.run_with(opts("stl")).unwrap();
        assert_eq!(a.nodes.position, b.nodes.position, "{arrangement}");
        assert_eq!(a.nodes.displacement, b.nodes.displacement, "{arrangement}");
        for f in ["final.csv", "history.csv"] {
            assert_eq!(
                std::fs::read(dir.join(format!("{arrangement}-shape")).join(f)).unwrap(),
                std::fs::read(dir.join(format!("{arrangement}-stl")).join(f)).unwrap(),
                "{arrangement}: {f}"
            );
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// A lattice case of the ball of examples/meshes/ball.stl (R = 10 mm) at spacing `dx`.
fn ball_case(stl: &str, dx: f64, solver: &str) -> String {
    format!(
        r#"name = "ball"
[model]
setting = "3d"
[lattice]
spacing = {dx}
horizon = 3.0
[material]
youngs_modulus = 72.0e9
density = 2440.0
energy_release_rate = 8.0
[geometry]
body = {{ type = "stl", file = "{stl}" }}
[sets]
top = {{ type = "box", min = [-0.01, -0.01, 0.0085], max = [0.01, 0.01, 0.01] }}
bottom = {{ type = "box", min = [-0.01, -0.01, -0.01], max = [0.01, 0.01, -0.0085] }}
[[bc]]
set = "top"
axis = "z"
kind = "velocity"
value = 2.0
[[bc]]
set = "bottom"
axis = "z"
kind = "velocity"
value = -2.0
{solver}
"#
    )
}

#[test]
fn a_triangulated_ball_holds_the_lattice_points_of_its_polyhedron() {
    // ball.stl: 3,152 facets inscribed in the sphere of 10 mm (Gmsh puts the
    // vertices on it). A node is in the body exactly where it is inside the
    // polyhedron: every slot nearer the centre than the nearest facet plane is a node,
    // none beyond the sphere is, and the enclosed volume is the sphere's less the
    // facets' caps.
    let s = stl::read_file(Path::new("examples/meshes/ball.stl")).unwrap();
    assert_eq!(s.triangles.len(), 3152);
    let r = 0.01;
    let inner = s
        .triangles
        .iter()
        .map(|[a, b, c]| {
            let (u, v) = (
                [b[0] - a[0], b[1] - a[1], b[2] - a[2]],
                [c[0] - a[0], c[1] - a[1], c[2] - a[2]],
            );
            let n = [
                u[1] * v[2] - u[2] * v[1],
                u[2] * v[0] - u[0] * v[2],
                u[0] * v[1] - u[1] * v[0],
            ];
            let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
            (n[0] * a[0] + n[1] * a[1] + n[2] * a[2]).abs() / len
        })
        .fold(f64::INFINITY, f64::min);
    // Facets of about 1 mm: a facet of circumradius ρ lies ρ²/(2R) inside the sphere,
    // 0.017 mm for an equilateral one of 1 mm; Gmsh's largest are about 1.6 mm
    // (0.043 mm).
    assert!(
        inner > r - 1e-4 && inner < r,
        "nearest facet plane at {inner:e} m"
    );
    let ball = 4.0 / 3.0 * std::f64::consts::PI * r.powi(3);
    assert!(
        s.volume() < ball && s.volume() > 0.995 * ball,
        "{:e} of {ball:e}",
        s.volume()
    );
    let dir = fresh("ball");
    let text = ball_case(
        &std::fs::canonicalize("examples/meshes/ball.stl")
            .unwrap()
            .display()
            .to_string(),
        5e-4,
        "[solver]\ntype = \"explicit\"\nend_time = 1e-7",
    );
    std::fs::write(dir.join("ball.toml"), &text).unwrap();
    let case = Case::from_file(dir.join("ball.toml")).unwrap();
    let su = setup::<3>(case.spec()).unwrap();
    let present = su.model.present();
    let (mut nodes, mut checked) = (0, 0);
    for (i, &p) in present.iter().enumerate() {
        let x = su.model.position(i);
        let d = (x[0] * x[0] + x[1] * x[1] + x[2] * x[2]).sqrt();
        if p {
            nodes += 1;
            assert!(
                d <= r * (1.0 + 1e-12),
                "node {i} at {d:e} m from the centre"
            );
            assert!(s.contains(x, 1e-12));
        } else if d < inner {
            panic!("slot {i} at {d:e} m from the centre, inside the polyhedron, is not a node");
        }
        checked += 1;
    }
    // The nodes fill the polyhedron: its volume over Δ³ to within the surface layer.
    let expected = s.volume() / 5e-4f64.powi(3);
    assert!(
        (nodes as f64 / expected - 1.0).abs() < 0.03,
        "{nodes} nodes, {expected:.0} expected, {checked} slots"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn stl_bodies_that_cannot_hold_a_lattice_are_refused_by_name() {
    let dir = fresh("bad");
    let open = dir.join("open.stl");
    std::fs::write(
        &open,
        box_stl(["0", "0", "0"], ["0.01", "0.01", "0.01"], true),
    )
    .unwrap();
    let with = |body: &str| {
        let text = ball_case(
            "x.stl",
            1e-3,
            "[solver]\ntype = \"explicit\"\nend_time = 1e-7",
        )
        .replace("body = { type = \"stl\", file = \"x.stl\" }", body);
        let p = dir.join("case.toml");
        std::fs::write(&p, text).unwrap();
        Case::from_file(&p)
            .unwrap()
            .check()
            .unwrap_err()
            .to_string()
    };
    let e = with("body = { type = \"stl\", file = \"open.stl\" }");
    assert!(
        e.contains("geometry.body.file") && e.contains("open: 3 edges"),
        "{e}"
    );
    let e = with("body = { type = \"stl\", file = \"missing.stl\" }");
    assert!(
        e.contains("geometry.body.file") && e.contains("missing.stl") && e.contains("cannot read"),
        "{e}"
    );
    let e = with("body = { type = \"stl\", file = \".\" }");
    assert!(e.contains("not a regular file"), "{e}");
    std::fs::write(dir.join("junk.stl"), [7u8; 300]).unwrap();
    let e = with("body = { type = \"stl\", file = \"junk.stl\" }");
    assert!(e.contains("neither text STL"), "{e}");
    // Only the body and its holes are read from files.
    let e = with("body = { type = \"ball\", center = [0, 0, 0], radius = 0.01 }\nholes = []\n[fem]\nregions = [{ type = \"stl\", file = \"open.stl\" }]");
    assert!(
        e.contains("fem.regions") && e.contains("geometry.body or one of geometry.holes"),
        "{e}"
    );
    // A 2D case.
    let p = dir.join("plane.toml");
    let plate = std::fs::read_to_string("examples/plate_tension.toml").unwrap();
    std::fs::write(&p, plate).unwrap();
    let mut c = Case::from_file(&p).unwrap();
    c.set_all(&[&format!(
        "geometry.body={{type=\"stl\", file=\"{}\"}}",
        std::fs::canonicalize("examples/meshes/ball.stl")
            .unwrap()
            .display()
    )])
    .unwrap();
    let e = c.check().unwrap_err().to_string();
    assert!(e.contains("3D body"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_run_of_an_stl_body_resumes_with_its_file_read_from_the_case_folder() {
    // The case names its STL relative to its own folder; the resume reads DIR/case.toml
    // from the output folder, and finds the file where the first run did.
    let dir = fresh("resume");
    std::fs::copy("examples/meshes/ball.stl", dir.join("ball.stl")).unwrap();
    let text = ball_case(
        "ball.stl",
        1e-3,
        "[solver]\ntype = \"explicit\"\nend_time = 1e-5",
    );
    std::fs::write(dir.join("ball.toml"), &text).unwrap();
    let case = Case::from_file(dir.join("ball.toml")).unwrap();
    let opts = |out: &str| RunOptions {
        out: dir.join(out),
        quiet: true,
        case_text: text.clone(),
        ..Default::default()
    };
    let whole = run(case.spec(), &opts("whole")).unwrap();
    assert!(whole.summary.steps > 40, "{} steps", whole.summary.steps);
    let stop = RunOptions {
        stop_after: Some(20),
        ..opts("parts")
    };
    assert!(matches!(
        run(case.spec(), &stop),
        Err(RunError::Interrupted(_, 20))
    ));
    let resumed = pdfem::resume(
        dir.join("parts"),
        RunOptions {
            quiet: true,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(resumed.nodes.displacement, whole.nodes.displacement);
    let _ = std::fs::remove_dir_all(&dir);
}
