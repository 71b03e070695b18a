//! The `pdfem` command: every shipped example checks and runs; every kind of input
//! error fails with the key, the problem and a hint, never a panic.
#![allow(clippy::needless_range_loop)]

use crate::common;
use common::vtu_array;
use std::path::{Path, PathBuf};
use std::process::Command;

fn pdfem() -> Command {
    Command::new(env!("CARGO_BIN_EXE_pdfem"))
}

fn examples() -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir("examples")
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    v.sort();
    v
}

#[test]
fn every_shipped_example_passes_check() {
    let list = examples();
    for name in ["quickstart", "plate_tension", "plate_tension_pd"] {
        assert!(
            list.iter().any(|p| p.file_stem().unwrap() == name),
            "examples/{name}.toml is missing"
        );
    }
    for ex in list {
        let out = pdfem().arg("check").arg(&ex).output().unwrap();
        assert!(
            out.status.success(),
            "{}: {}",
            ex.display(),
            String::from_utf8_lossy(&out.stderr)
        );
        // stdout is one JSON object, nothing before or after it.
        let report: serde_json::Value = serde_json::from_slice(&out.stdout)
            .unwrap_or_else(|e| panic!("{}: check's stdout is not JSON: {e}", ex.display()));
        for key in [
            "nodes",
            "pd_points",
            "fem_nodes",
            "bonds",
            "memory_mib",
            "estimated_run_s",
        ] {
            assert!(
                report.get(key).is_some(),
                "{}: check output lacks {key}",
                ex.display()
            );
        }
        assert!(report["estimated_run_s"].as_f64().is_some_and(|t| t > 0.0));
    }
}

#[test]
fn quickstart_runs_and_writes_its_outputs() {
    let dir = std::env::temp_dir().join("pdfem-cli-quickstart");
    let _ = std::fs::remove_dir_all(&dir);
    let out = pdfem()
        .args([
            "run",
            "examples/quickstart.toml",
            "--quiet",
            "--set",
            "lattice.spacing=1e-3",
            "--set",
            "solver.end_time=1e-4",
            "--out",
        ])
        .arg(&dir)
        .output()
        .unwrap();
    crate::common::assert_succeeded(&out, "pdfem");
    assert!(
        String::from_utf8_lossy(&out.stdout).contains(dir.to_str().unwrap()),
        "the command must say where its outputs went"
    );
    let summary = std::fs::read_to_string(dir.join("summary.json")).unwrap();
    for key in [
        "case",
        "nodes",
        "pd_points",
        "fem_nodes",
        "bonds",
        "elements",
        "steps",
        "time_step_s",
        "wall_s",
        "broken_bonds",
        "max_damage",
    ] {
        assert!(
            summary.contains(&format!("\"{key}\"")),
            "summary.json lacks `{key}`"
        );
    }
    assert!(summary.contains("\"peak_N\""));
    let history = std::fs::read_to_string(dir.join("history.csv")).unwrap();
    assert!(history.lines().next().unwrap().contains("time_s"));
    assert!(history.lines().count() > 10);
    let fin = std::fs::read_to_string(dir.join("final.csv")).unwrap();
    // One row per node: 50 x 50 at the coarse spacing, plus the header.
    assert_eq!(fin.lines().count(), 2501);
}

fn write_case(name: &str, text: &str) -> PathBuf {
    let p = std::env::temp_dir().join(format!("pdfem-bad-{name}.toml"));
    std::fs::write(&p, text).unwrap();
    p
}

fn quickstart_with(edit: impl Fn(String) -> String) -> String {
    edit(std::fs::read_to_string("examples/quickstart.toml").unwrap())
}

/// Runs `check` on a broken case; returns stderr, asserting a clean failure (exit 2).
fn check_fails(name: &str, text: &str) -> String {
    let p = write_case(name, text);
    let out = pdfem().arg("check").arg(&p).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(
        out.status.code(),
        Some(2),
        "{name}: expected exit 2, got {:?}; stderr: {err}",
        out.status.code()
    );
    assert!(!err.contains("panicked"), "{name}: panic: {err}");
    err
}

#[test]
fn case_rejects_unknown_key_with_line_and_column() {
    let e = check_fails(
        "unknown-key",
        &quickstart_with(|s| s.replace("youngs_modulus = 2.94e9", "youngs_modulu = 2.94e9")),
    );
    assert!(e.contains("unknown field `youngs_modulu`"), "{e}");
    assert!(e.contains("material"), "{e}");
    let text = std::fs::read_to_string("examples/quickstart.toml").unwrap();
    let line = text
        .lines()
        .position(|l| l.starts_with("youngs_modulus"))
        .unwrap()
        + 1;
    assert!(
        e.contains(&format!(":{line}:1:")),
        "line {line} expected: {e}"
    );
    assert!(e.contains("hint"), "{e}");
}

#[test]
fn case_rejects_wrong_type() {
    let e = check_fails(
        "wrong-type",
        &quickstart_with(|s| s.replace("spacing = 5.0e-4", "spacing = \"fine\"")),
    );
    assert!(e.contains("invalid type") && e.contains("lattice"), "{e}");
}

#[test]
fn case_rejects_missing_value() {
    let e = check_fails(
        "missing",
        &quickstart_with(|s| s.replace("density = 1200.0           # kg/m^3\n", "")),
    );
    assert!(e.contains("missing field `density`"), "{e}");
}

#[test]
fn case_rejects_negative_modulus() {
    let e = check_fails(
        "negative-e",
        &quickstart_with(|s| s.replace("youngs_modulus = 2.94e9", "youngs_modulus = -2.94e9")),
    );
    assert!(
        e.contains("material.youngs_modulus") && e.contains("positive"),
        "{e}"
    );
}

#[test]
fn case_rejects_horizon_below_spacing() {
    let e = check_fails(
        "horizon",
        &quickstart_with(|s| s.replace("horizon = 3.0", "horizon = 0.5")),
    );
    assert!(
        e.contains("lattice.horizon") && e.contains("smaller than the spacing"),
        "{e}"
    );
}

#[test]
fn case_rejects_an_fem_layer_thinner_than_the_bonds_reach() {
    // δ = 5Δ with a 3Δ layer (constant kernel): the PD points beside it miss the bonds
    // past its outer row, and a grip on it read 42.0 N against 29.3 N with a 5Δ layer
    // (docs/model.md §3). The long-range kernel at δ = 3Δ reaches 2 rows (it vanishes
    // at δ), so a 2Δ layer is complete there, while the constant kernel needs 3.
    let layered = |s: &str, horizon: &str, layer: &str, kernel: &str| {
        s.replace("horizon = 3.0", &format!("horizon = {horizon}"))
            .replace("kernel = \"long-range\"", &format!("kernel = \"{kernel}\""))
            .replace("[solver]", &format!("[fem]\nlayer = {layer}\n\n[solver]"))
    };
    let e = check_fails(
        "thin-layer",
        &quickstart_with(|s| layered(&s, "5.0", "3.0", "constant")),
    );
    assert!(
        e.contains("fem.layer") && e.contains("reach (5 spacings") && e.contains("fem.layer = 5"),
        "{e}"
    );
    let e = check_fails(
        "thin-layer-constant",
        &quickstart_with(|s| layered(&s, "3.0", "2.0", "constant")),
    );
    assert!(
        e.contains("fem.layer") && e.contains("reach (3 spacings"),
        "{e}"
    );
    let p = write_case(
        "thin-layer-long-range",
        &quickstart_with(|s| layered(&s, "3.0", "2.0", "long-range")),
    );
    let out = pdfem().arg("check").arg(&p).output().unwrap();
    crate::common::assert_succeeded(&out, "pdfem");
}

#[test]
fn case_rejects_poisson_ratio_bond_based_pd_cannot_represent() {
    let e = check_fails(
        "poisson",
        &quickstart_with(|s| {
            s.replace("density = 1200.0", "poisson_ratio = 0.3\ndensity = 1200.0")
        }),
    );
    assert!(
        e.contains("material.poisson_ratio") && e.contains("0.333333"),
        "{e}"
    );
}

#[test]
fn case_rejects_pre_crack_through_fem_region() {
    let e = check_fails(
        "crack-fem",
        &quickstart_with(|s| {
            s.replace("a = [0.020, 0.02505]", "a = [0.0002, 0.02505]")
                .replace("[solver]", "[fem]\nlayer = 3.0\n\n[solver]")
        }),
    );
    assert!(e.contains("crack[0]") && e.contains("FEM"), "{e}");
}

#[test]
fn case_rejects_pre_crack_outside_the_body() {
    let e = check_fails(
        "crack-out",
        &quickstart_with(|s| {
            s.replace("a = [0.020, 0.02505]", "a = [0.2, 0.3]")
                .replace("b = [0.030, 0.02505]", "b = [0.3, 0.3]")
        }),
    );
    assert!(e.contains("crack[0]") && e.contains("cuts no bond"), "{e}");
}

#[test]
fn case_rejects_node_set_that_selects_nothing() {
    let e = check_fails(
        "empty-set",
        &quickstart_with(|s| s.replace("min = [0.0, 0.0485]", "min = [0.0, 0.0499]")),
    );
    assert!(
        e.contains("sets.top") && e.contains("selects no node"),
        "{e}"
    );
}

#[test]
fn case_rejects_unknown_node_set_and_unknown_setting() {
    let e = check_fails(
        "no-set",
        &quickstart_with(|s| s.replace("set = \"bottom\"", "set = \"botom\"")),
    );
    assert!(
        e.contains("no node set named `botom`") && e.contains("bottom"),
        "{e}"
    );
    let e = check_fails(
        "setting",
        &quickstart_with(|s| s.replace("setting = \"plane-stress\"", "setting = \"plane\"")),
    );
    assert!(e.contains("model.setting"), "{e}");
}

#[test]
fn truncated_and_empty_files_fail_cleanly() {
    let full = std::fs::read_to_string("examples/quickstart.toml").unwrap();
    for cut in [0, 10, full.len() / 3, full.len() / 2, full.len() - 20] {
        check_fails(&format!("truncated-{cut}"), &full[..cut]);
    }
}

#[test]
fn run_reports_an_unwritable_output_folder() {
    let out = pdfem()
        .args([
            "run",
            "examples/quickstart.toml",
            "--quiet",
            "--out",
            "/proc/pdfem-cannot-write",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("cannot write") && !err.contains("panicked"),
        "{err}"
    );
}

#[test]
fn set_override_reports_a_bad_path() {
    let out = pdfem()
        .args([
            "check",
            "examples/quickstart.toml",
            "--set",
            "lattice.spacingg=1e-3",
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("spacingg"));
    let _ = Path::new("examples");
}

#[test]
fn paraview_series_reads_back() {
    let dir = std::env::temp_dir().join("pdfem-cli-vtu");
    let _ = std::fs::remove_dir_all(&dir);
    let out = pdfem()
        .args([
            "run",
            "examples/plate_tension.toml",
            "--quiet",
            "--set",
            "lattice.spacing=0.05",
            "--set",
            "sets.left={type=\"box\", min=[-0.5,-0.5], max=[-0.45,0.5]}",
            "--set",
            "sets.right={type=\"box\", min=[0.45,-0.5], max=[0.5,0.5]}",
            "--out",
        ])
        .arg(&dir)
        .output()
        .unwrap();
    crate::common::assert_succeeded(&out, "pdfem");
    let pvd = std::fs::read_to_string(dir.join("series.pvd")).unwrap();
    let file = pvd
        .split("file=\"")
        .nth(1)
        .unwrap()
        .split('"')
        .next()
        .unwrap();
    let text = std::fs::read_to_string(dir.join(file)).unwrap();
    let head = text.split("<Piece ").nth(1).unwrap();
    let npts: usize = head
        .split("NumberOfPoints=\"")
        .nth(1)
        .unwrap()
        .split('"')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    let ncells: usize = head
        .split("NumberOfCells=\"")
        .nth(1)
        .unwrap()
        .split('"')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    let summary = std::fs::read_to_string(dir.join("summary.json")).unwrap();
    let count = |key: &str| -> usize {
        summary
            .split(&format!("\"{key}\": "))
            .nth(1)
            .unwrap()
            .split(|c: char| !c.is_ascii_digit())
            .next()
            .unwrap()
            .parse()
            .unwrap()
    };
    assert_eq!(npts, count("nodes"));
    assert_eq!(ncells, count("pd_points") + count("elements"));
    let pts = vtu_array(&text, "Points");
    let disp = vtu_array(&text, "displacement");
    let kind = vtu_array(&text, "kind");
    assert_eq!(pts.len(), 3 * npts);
    assert_eq!(disp.len(), 3 * npts);
    assert_eq!(
        kind.iter().filter(|k| **k == 1.0).count(),
        count("fem_nodes")
    );
    // The coupled plate in tension: u_x = p x / E at every point, to solver precision.
    for k in 0..npts {
        let ux = 200e6 * pts[3 * k] / 200e9;
        assert!(
            (disp[3 * k] - ux).abs() <= 1e-9 * 5e-4,
            "point {k}: {} vs {ux}",
            disp[3 * k]
        );
    }
    // Element stress in the FEM cells: σ_xx = p = 200 MPa, uniform.
    let stress = vtu_array(&text, "stress_Pa");
    let n_pd = count("pd_points");
    for (k, c) in stress.chunks(3).enumerate().skip(n_pd) {
        assert!(
            (c[0] - 200e6).abs() < 1e-6 * 200e6
                && c[1].abs() < 1e-3 * 200e6
                && c[2].abs() < 1e-3 * 200e6,
            "cell {k}: {c:?}"
        );
    }
    let types = vtu_array(&text, "types");
    assert_eq!(
        types.iter().filter(|t| **t == 9.0).count(),
        count("elements")
    );
    let conn = vtu_array(&text, "connectivity");
    assert!(conn.iter().all(|&c| (c as usize) < npts));
    for png in ["displacement.png", "error.png"] {
        let bytes = std::fs::read(dir.join(png)).unwrap();
        assert_eq!(&bytes[1..4], b"PNG", "{png}");
    }
    // No fracture and no pre-crack: no blank damage map.
    assert!(!dir.join("damage.png").exists());
}

#[test]
fn every_shipped_example_runs_in_a_coarse_variant() {
    // Coarse variants of the full cases (their full run times are in the README).
    let coarse: &[(&str, &[&str])] = &[
        (
            "quickstart",
            &["lattice.spacing=1e-3", "solver.end_time=5e-5"],
        ),
        (
            "plate_tension",
            &[
                "lattice.spacing=0.05",
                "sets.left={type=\"box\", min=[-0.5,-0.5], max=[-0.45,0.5]}",
                "sets.right={type=\"box\", min=[0.45,-0.5], max=[0.5,0.5]}",
            ],
        ),
        (
            "plate_tension_lps",
            &[
                "lattice.spacing=0.05",
                "sets.left={type=\"box\", min=[-0.5,-0.5], max=[-0.45,0.5]}",
                "sets.right={type=\"box\", min=[0.45,-0.5], max=[0.5,0.5]}",
            ],
        ),
        (
            "plate_tension_pd",
            &[
                "lattice.spacing=0.05",
                "sets.left={type=\"box\", min=[-0.5,-0.5], max=[-0.45,0.5]}",
                "sets.right={type=\"box\", min=[0.45,-0.5], max=[0.5,0.5]}",
            ],
        ),
        ("dlsp", &["lattice.spacing=0.005", "solver.end_time=2e-4"]),
        (
            "dlsp_coupled",
            &["lattice.spacing=0.005", "solver.end_time=2e-4"],
        ),
        ("hole_plate", &["solver.iterations=60"]),
        (
            "hole_plate_stepped",
            &["solver.load_steps=3", "bc.0.value=3e-5", "bc.1.value=-3e-5"],
        ),
        ("hole_plate_implicit", &["lattice.spacing=1e-3"]),
        (
            "large_plate_adaptive",
            &[
                // Past onset at this spacing (switches and fracture, 25 s); the shipped
                // 26 µm took 42 s for nothing more.
                "lattice.spacing=4e-3",
                "solver.load_steps=2",
                "bc.0.value=2.3e-5",
                "bc.1.value=-2.3e-5",
                "sets.top={type=\"box\", min=[-0.5,0.496], max=[0.5,0.5]}",
                "sets.bottom={type=\"box\", min=[-0.5,-0.5], max=[0.5,-0.496]}",
            ],
        ),
        (
            "hole_block_adaptive_3d",
            &[
                "lattice.spacing=2e-3",
                "solver.load_steps=2",
                "bc.0.value=1e-5",
                "bc.1.value=-1e-5",
                "sets.top={type=\"box\", min=[-0.06,0.058,0.0], max=[0.06,0.06,0.012]}",
                "sets.bottom={type=\"box\", min=[-0.06,-0.06,0.0], max=[0.06,-0.058,0.012]}",
            ],
        ),
        (
            "hole_plate_adaptive",
            &[
                "solver.load_steps=3",
                "bc.0.value=1.5e-4",
                "bc.1.value=-1.5e-4",
            ],
        ),
        (
            "large_plate_static",
            &[
                "lattice.spacing=4e-3",
                "sets.top={type=\"box\", min=[-0.5,0.498], max=[0.5,0.5]}",
                "sets.bottom={type=\"box\", min=[-0.5,-0.5], max=[0.5,-0.498]}",
            ],
        ),
        ("glass_branching", &["solver.end_time=5e-6"]),
        ("notched_bar_3d", &["solver.end_time=2e-5"]),
        ("block_tension_3d", &[]),
        ("plate_tension_mesh", &[]),
        ("hole_strip_mesh", &[]),
        ("plate_tension_mesh_coupled", &[]),
        ("hole_strip_coupled", &[]),
        (
            "hole_plate_mesh",
            &[
                "geometry.mesh=\"meshes/hole_plate_coupled_1mm.msh\"",
                "pd.horizon=3e-3",
            ],
        ),
        ("stiffened_panel_3d", &["solver.end_time=5e-5"]),
        ("hatch_corner", &["solver.load_steps=2", "bc.2.value=2e-4"]),
    ];
    for ex in examples() {
        let stem = ex.file_stem().unwrap().to_str().unwrap().to_string();
        let sets = coarse
            .iter()
            .find(|c| c.0 == stem)
            .unwrap_or_else(|| panic!("no coarse variant for {stem}"))
            .1;
        let dir = std::env::temp_dir().join(format!("pdfem-coarse-{stem}"));
        let _ = std::fs::remove_dir_all(&dir);
        let mut cmd = pdfem();
        cmd.arg("run")
            .arg(&ex)
            .arg("--quiet")
            .arg("--out")
            .arg(&dir);
        for s in sets {
            cmd.arg("--set").arg(s);
        }
        let out = cmd.output().unwrap();
        crate::common::assert_succeeded(&out, &stem);
        let summary = std::fs::read_to_string(dir.join("summary.json")).unwrap();
        assert!(summary.contains(&format!("\"case\": \"{stem}\"")));
        assert!(dir.join("displacement.png").exists() && dir.join("series.pvd").exists());
        if stem == "large_plate_adaptive" {
            // The central crack runs to both edges of the 1 m plate, through lattice
            // nodes the graded mesh brought in on the way: the tracker follows both.
            let v: serde_json::Value = serde_json::from_str(&summary).unwrap();
            for tip in v["crack"]["tips"].as_array().unwrap() {
                let x = tip["final_position_m"][0].as_f64().unwrap();
                assert!(x.abs() > 0.45, "a tip stopped at x = {x} m: {tip}");
            }
        }
    }
}

#[test]
fn case_rejects_a_horizon_too_large_and_an_empty_geometry() {
    let e = check_fails(
        "horizon-huge",
        &quickstart_with(|s| s.replace("horizon = 3.0", "horizon = 1e300")),
    );
    assert!(
        e.contains("lattice.horizon") && e.contains("too large"),
        "{e}"
    );
    let e = check_fails(
        "empty-body",
        &quickstart_with(|s| s.replace("max = [0.05, 0.05]", "max = [0.0002, 0.0002]")),
    );
    assert!(
        e.contains("geometry.body") && e.contains("no lattice node"),
        "{e}"
    );
}

/// The command line writes `final.csv` a node at a time from the state
/// (`RunOptions::files_only`); the library first builds the node fields it returns and
/// writes those. Both must be the same table, to the byte: a 3D coupled bar that cracks
/// from its notch and a 2D plate with a pre-crack.
#[test]
fn final_csv_streamed_from_the_state_is_the_node_table_the_library_returns() {
    let cases: [(&str, &[&str]); 2] = [
        ("examples/notched_bar_3d.toml", &["output.vtu_every=0"]),
        ("examples/quickstart.toml", &["solver.end_time=2e-4"]),
    ];
    for (path, sets) in cases {
        let text = std::fs::read_to_string(path).unwrap();
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        let (case, text) = pdfem::case::apply_overrides_text(&text, path, &sets).unwrap();
        let run = |files_only: bool| {
            let out =
                std::env::temp_dir().join(format!("pdfem-final-rows-{}-{files_only}", case.name));
            let _ = std::fs::remove_dir_all(&out);
            let options = pdfem::simulation::RunOptions {
                out: out.clone(),
                quiet: true,
                case_text: text.clone(),
                files_only,
                ..Default::default()
            };
            let result = pdfem::simulation::run(&case, &options).unwrap();
            (
                result,
                std::fs::read_to_string(out.join("final.csv")).unwrap(),
            )
        };
        let (fields, table) = run(false);
        let (none, streamed) = run(true);
        assert!(
            fields.summary.broken_bonds > 0,
            "{path}: a case that cracks"
        );
        assert_eq!(streamed, table, "{path}: final.csv");
        assert_eq!(fields.nodes.to_csv(), table, "{path}: the returned fields");
        assert!(
            none.nodes.is_empty(),
            "{path}: files only returns no fields"
        );
    }
}

/// The value of `key=` on a `pdfem bench` line.
fn bench_field(text: &str, key: &str) -> String {
    text.split_whitespace()
        .find_map(|f| f.strip_prefix(&format!("{key}=")).map(str::to_string))
        .unwrap_or_else(|| panic!("no {key}= in {text}"))
}

/// Every `pdfem bench` figure says where it was measured: the CPU's vendor, family and
/// model (CPUID), and the compiled form of the sweep that ran, which is the widest this
/// CPU has.
#[test]
fn bench_names_the_cpu_and_the_kernel() {
    let out = pdfem()
        .args([
            "bench", "--dim", "2", "--points", "2500", "--steps", "5", "--repeat", "0",
        ])
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    let field = |key: &str| bench_field(&text, key);
    let cpu = field("cpu");
    assert_eq!(cpu, pdfem::numeric::simd::cpu());
    if cfg!(target_arch = "x86_64") {
        let parts: Vec<&str> = cpu.split(':').collect();
        assert_eq!(parts.len(), 3, "{cpu}");
        assert_eq!(
            parts[0].len(),
            12,
            "CPUID's vendor string is 12 bytes: {cpu}"
        );
        let family: u32 = parts[1].parse().unwrap();
        // Every x86-64 CPU reports family 6 (Intel) or 15 plus an extended family.
        assert!(family == 6 || family >= 15, "{cpu}");
    }
    assert_eq!(
        field("kernel"),
        pdfem::numeric::simd::Isa::detected().name()
    );
}

/// `pdfem bench --isa FORM` runs the sweep in that form, or the widest the CPU has
/// below it, and says which. The AVX2 form is the portable loop compiled for AVX2: the
/// two must end in the same bits (the CRC of the final displacements), with bonds
/// breaking (`--stretch 1.05`).
#[test]
fn bench_runs_the_form_it_is_asked_for() {
    use pdfem::numeric::simd::Isa;
    let run = |isa: &str| {
        let out = pdfem()
            .args([
                "bench",
                "--dim",
                "2",
                "--points",
                "2500",
                "--steps",
                "40",
                "--repeat",
                "0",
                "--stretch",
                "1.05",
                "--threads",
                "2",
                "--isa",
                isa,
            ])
            .output()
            .unwrap();
        crate::common::assert_succeeded(&out, "pdfem");
        let text = String::from_utf8_lossy(&out.stdout);
        let field = |key: &str| bench_field(&text, key);
        (field("kernel"), field("u_crc32"), field("broken"))
    };
    let (k, crc, broken) = run("portable");
    assert_eq!(k, "portable");
    assert_ne!(broken, "0", "the block must fracture");
    let (k2, crc2, broken2) = run("avx2");
    assert_eq!(k2, Isa::at_most(Isa::Avx2).name());
    assert_eq!((crc2, broken2), (crc, broken));
    let out = pdfem().args(["bench", "--isa", "sse9"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--isa"));
}
