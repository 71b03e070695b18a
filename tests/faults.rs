//! The reliability cases of docs/reliability.md ("No silent wrong answer"), each as the
//! user meets it: a command, its exit code, and the words its message must contain.

use std::path::PathBuf;
use std::process::Command;

fn pdfem() -> Command {
    Command::new(env!("CARGO_BIN_EXE_pdfem"))
}

fn fresh(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("pdfem-fault-{name}"));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// Runs `pdfem ARGS`; returns (exit code, stderr).
fn outcome(args: &[&str]) -> (i32, String) {
    let out = pdfem().args(args).output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).to_string(),
    )
}

fn expect(args: &[&str], code: i32, words: &[&str]) {
    let (c, err) = outcome(args);
    assert_eq!(c, code, "pdfem {args:?}: exit {c}\n{err}");
    for w in words {
        assert!(err.contains(w), "pdfem {args:?}: no `{w}` in\n{err}");
    }
    assert!(!err.contains("panicked"), "{err}");
}

const Q: &str = "examples/quickstart.toml";
const PLATE: &str = "examples/plate_tension.toml";

#[test]
fn a_time_step_above_the_stable_limit_is_refused_by_check_and_run() {
    for cmd in ["check", "run"] {
        let out = fresh(&format!("dt-{cmd}"));
        let mut args = vec![cmd, Q, "--set", "solver.dt=3.2e-6"];
        if cmd == "run" {
            args.extend(["--quiet", "--out", out.to_str().unwrap()]);
        }
        expect(
            &args,
            2,
            &["solver.dt", "stable limit", "allow_unstable_time_step"],
        );
    }
}

#[test]
fn an_opted_in_unstable_step_is_stopped_by_the_energy_balance() {
    let out = fresh("energy");
    let o = out.to_str().unwrap();
    expect(
        &[
            "run",
            Q,
            "--quiet",
            "--out",
            o,
            "--set",
            "solver.dt=3.2e-6",
            "--set",
            "solver.allow_unstable_time_step=true",
        ],
        3,
        &["energy balance broken", "step ", "stable limit"],
    );
    // It keeps what it wrote, and says it did not complete.
    let summary = std::fs::read_to_string(out.join("summary.json")).unwrap();
    let j: serde_json::Value = serde_json::from_str(&summary).unwrap();
    assert_eq!(j["completed"], serde_json::Value::Bool(false));
    assert!(std::fs::read_to_string(out.join("history.csv"))
        .unwrap()
        .contains("energy_error"));
}

#[test]
fn a_healthy_run_keeps_its_energy_balance_and_writes_integer_counts() {
    let out = fresh("healthy");
    let o = out.to_str().unwrap();
    let sets = ["lattice.spacing=1e-3", "solver.end_time=5e-5"];
    let mut args = vec!["run", Q, "--quiet", "--out", o];
    for s in &sets {
        args.extend(["--set", s]);
    }
    expect(&args, 0, &[]);
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let err = j["energy_balance"]["max_relative_error"].as_f64().unwrap();
    // Velocity Verlet at 0.8 of the stable step: the ledger closes to about 1 %.
    assert!(err < 0.02, "energy balance error {err}");
    let csv = std::fs::read_to_string(out.join("history.csv")).unwrap();
    let second = csv.lines().nth(2).unwrap();
    let step = second.split(',').next().unwrap();
    assert!(
        step.parse::<u64>().is_ok(),
        "step column `{step}` is not an integer"
    );
}

#[test]
fn a_damaged_checkpoint_is_refused() {
    let out = fresh("bitflip");
    let o = out.to_str().unwrap();
    let (c, e) = outcome(&[
        "run",
        Q,
        "--quiet",
        "--out",
        o,
        "--checkpoint-every",
        "20",
        "--set",
        "lattice.spacing=1e-3",
        "--set",
        "solver.end_time=5e-5",
    ]);
    assert_eq!(c, 0, "{e}");
    let ck = out.join("checkpoint.bin");
    let good = std::fs::read(&ck).unwrap();
    for at in [0usize, 20, good.len() / 3, good.len() / 2, good.len() - 1] {
        let mut bad = good.clone();
        bad[at] ^= 0x10;
        std::fs::write(&ck, &bad).unwrap();
        let (c, e) = outcome(&["resume", o, "--quiet"]);
        assert_eq!(c, 2, "bit at byte {at}: {e}");
        assert!(
            e.contains("damaged") || e.contains("magic"),
            "byte {at}: {e}"
        );
    }
}

#[test]
fn keys_of_another_solver_and_bad_solver_values_are_refused_by_check() {
    let cases: &[(&str, &str, &str)] = &[
        (Q, "solver.load_steps=10", "solver.load_steps"),
        (Q, "solver.method=\"direct\"", "solver.method"),
        (PLATE, "solver.steps=10", "solver.steps"),
        (Q, "solver.end_time=-1", "solver.end_time"),
        (Q, "solver.end_time=nan", "solver.end_time"),
        (Q, "solver.damping=-5", "solver.damping"),
        (Q, "solver.steps=0", "solver.steps"),
        (
            PLATE,
            "solver={type=\"adr\", tolerance=-1}",
            "solver.tolerance",
        ),
        (
            PLATE,
            "solver={type=\"adr\", method=\"direct\"}",
            "solver.method",
        ),
        (
            "examples/hole_plate_stepped.toml",
            "solver.method=\"direct\"",
            "solver.method",
        ),
        (Q, "bc.0.value=nan", "bc[0].value"),
        (Q, "bc.0.value=1e12", "wave speed"),
        // Figures that would mean nothing, and regions that select nothing: each once
        // ran to exit 0 (a zero "error" against a zero reference, FEM nowhere).
        (PLATE, "reference.traction=0", "reference.traction"),
        (PLATE, "name=\"  \"", "name"),
        (
            PLATE,
            "fem.regions=[{type=\"box\", min=[5,5], max=[6,6]}]",
            "fem.regions[0]",
        ),
        (
            "examples/hole_plate_adaptive.toml",
            "adaptive.initial_pd=[{type=\"ball\", center=[5,5], radius=0.1}]",
            "adaptive.initial_pd[0]",
        ),
        (
            Q,
            "no_fail=[{type=\"box\", min=[1,1], max=[2,2]}]",
            "no_fail[0]",
        ),
        (
            Q,
            "fem.regions=[{type=\"box\", min=[0.01,0.01], max=[0.04,0.04]}]",
            "lies in the FEM region",
        ),
    ];
    for (case, set, key) in cases {
        expect(&["check", case, "--set", set], 2, &[key]);
    }
}

#[test]
fn a_velocity_condition_in_a_static_solve_is_refused() {
    let hole = "examples/hole_plate_stepped.toml";
    for solver in ["solver={type=\"static\"}", "solver.load_steps=10"] {
        expect(
            &[
                "check",
                hole,
                "--set",
                solver,
                "--set",
                "bc.0.kind=\"velocity\"",
            ],
            2,
            &["bc[0].kind", "velocity"],
        );
    }
}

#[test]
fn overlapping_conditions_with_different_values_are_refused() {
    // Both grip the same left edge in x, with different displacements.
    expect(
        &[
            "check",
            PLATE,
            "--set",
            "bc=[{set=\"left\", axis=\"x\", kind=\"displacement\", value=0.0}, {set=\"left\", axis=\"x\", kind=\"displacement\", value=1e-3}]",
        ],
        2,
        &["bc[1]", "already prescribes"],
    );
}

#[test]
fn a_self_intersecting_polygon_is_refused() {
    expect(
        &[
            "check",
            Q,
            "--set",
            "geometry.body={type=\"polygon\", vertices=[[0,0],[0.05,0.05],[0.05,0],[0,0.05]]}",
        ],
        2,
        &["crosses itself"],
    );
}

#[test]
fn a_run_too_large_for_the_machine_is_refused_before_allocating() {
    // About 1e13 lattice slots: refused from the estimate, at once.
    expect(
        &["check", PLATE, "--set", "lattice.spacing=1e-6"],
        2,
        &["lattice.spacing", "GiB", "available"],
    );
}

#[test]
fn an_unconverged_relaxation_exits_4_with_converged_false() {
    let out = fresh("adr-cap");
    let o = out.to_str().unwrap();
    expect(
        &[
            "run",
            PLATE,
            "--quiet",
            "--out",
            o,
            "--set",
            "solver={type=\"adr\", max_iterations=50}",
        ],
        4,
        &["not converged", "max_iterations"],
    );
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(j["converged"], serde_json::Value::Bool(false));
}

#[test]
fn an_earlier_run_in_the_output_folder_is_refused_unless_overwrite() {
    let out = fresh("overwrite");
    let o = out.to_str().unwrap();
    let args = [
        "run",
        Q,
        "--quiet",
        "--out",
        o,
        "--set",
        "lattice.spacing=1e-3",
        "--set",
        "solver.end_time=2e-5",
        "--set",
        "output.vtu_every=20",
    ];
    expect(&args, 0, &[]);
    std::fs::write(out.join("notes.txt"), "mine").unwrap();
    expect(&args, 2, &["--out", "earlier run", "--overwrite"]);
    // A shorter run with --overwrite: no snapshot of the first run survives, and the
    // user's own file does.
    let mut again = args.to_vec();
    again[10] = "output.vtu_every=0";
    again.push("--overwrite");
    expect(&again, 0, &[]);
    let snaps = std::fs::read_dir(out.join("vtu")).unwrap().count();
    assert_eq!(snaps, 1, "only the final snapshot of the second run");
    assert!(out.join("notes.txt").exists());
}

#[test]
fn zero_threads_is_refused() {
    expect(&["run", Q, "--threads", "0"], 2, &["--threads"]);
}

#[test]
fn check_into_a_closed_pipe_does_not_panic() {
    use std::process::Stdio;
    let mut child = pdfem()
        .args(["check", Q])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    assert!(!String::from_utf8_lossy(&out.stderr).contains("panicked"));
}

#[test]
fn the_thickness_error_names_the_model_key() {
    expect(
        &["check", Q, "--set", "model.thickness=-1"],
        2,
        &["model.thickness"],
    );
}

#[test]
fn krylov_at_its_default_tolerance_matches_the_direct_solve_on_the_coupled_hole_plate() {
    let field = |method: &str| -> Vec<f64> {
        let out = fresh(&format!("hole-{method}"));
        let o = out.to_str().unwrap();
        let solver = format!("solver={{type=\"static\", method=\"{method}\"}}");
        expect(
            &[
                "run",
                "examples/hole_plate_stepped.toml",
                "--quiet",
                "--out",
                o,
                "--set",
                &solver,
                "--set",
                "bc.0.value=1e-5",
                "--set",
                "bc.1.value=-1e-5",
                "--set",
                "material.critical_stretch=1e9",
            ],
            0,
            &[],
        );
        let csv = std::fs::read_to_string(out.join("final.csv")).unwrap();
        let head: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
        let cols: Vec<usize> = ["ux_m", "uy_m"]
            .iter()
            .map(|c| head.iter().position(|h| h == c).unwrap())
            .collect();
        csv.lines()
            .skip(1)
            .flat_map(|l| {
                let v: Vec<&str> = l.split(',').collect();
                cols.iter()
                    .map(|&k| v[k].parse::<f64>().unwrap())
                    .collect::<Vec<_>>()
            })
            .collect()
    };
    let (d, k) = (field("direct"), field("krylov"));
    let scale = d.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let diff = d
        .iter()
        .zip(&k)
        .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
    assert!(
        diff <= 1e-10 * scale,
        "Krylov differs from direct by {:.3e} of the largest displacement",
        diff / scale
    );
}

#[test]
fn a_write_that_fails_midway_leaves_no_temporary_and_ends_the_run() {
    // A file-size limit of 64 KiB makes the writes fail part-way, as a full disk does:
    // the run must stop with exit 3 naming the file, and leave no `.NAME.tmp` behind.
    let out = fresh("full");
    let o = out.to_str().unwrap();
    let script = format!(
        "ulimit -f 64; exec {} run {Q} --quiet --out {o} --set lattice.spacing=5e-4 --set solver.end_time=2e-5",
        env!("CARGO_BIN_EXE_pdfem")
    );
    let run = Command::new("bash").args(["-c", &script]).output().unwrap();
    let err = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(3), "{err}");
    assert!(err.contains("cannot write"), "{err}");
    let mut left = Vec::new();
    for dir in [out.clone(), out.join("vtu")] {
        if let Ok(rd) = std::fs::read_dir(&dir) {
            for e in rd.flatten() {
                let name = e.file_name().to_string_lossy().to_string();
                if name.ends_with(".tmp") {
                    left.push(name);
                }
            }
        }
    }
    assert!(left.is_empty(), "temporaries left: {left:?}");
}

/// Starts `pdfem ARGS`, sends SIGINT after `after` seconds, and returns (exit code,
/// stderr, seconds from the signal to the exit).
fn interrupt(args: &[&str], after: f64) -> (i32, String, f64) {
    use std::process::Stdio;
    let child = pdfem()
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_secs_f64(after));
    let sent = std::time::Instant::now();
    let ok = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap()
        .success();
    assert!(ok, "kill failed");
    let out = child.wait_with_output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).to_string(),
        sent.elapsed().as_secs_f64(),
    )
}

#[test]
fn sigint_stops_a_direct_and_a_krylov_solve_within_a_second() {
    // Example 1 refined until each solve takes several seconds (direct: 45,000
    // unknowns, about 4 s; Krylov: 2,000,000 unknowns, about 6 s on the AMD EPYC VMs;
    // 500,000 once took 5 s and now takes under 1.5 s), interrupted after 1.5 s: in
    // the multigrid's setup, which polls between its sweeps as the iterations do.
    for (method, spacing) in [("direct", "0.006667"), ("krylov", "0.001")] {
        let solver = format!("solver={{type=\"static\", method=\"{method}\"}}");
        let spacing = format!("lattice.spacing={spacing}");
        let out = fresh(&format!("sig-{method}"));
        let (code, err, took) = interrupt(
            &[
                "run",
                PLATE,
                "--quiet",
                "--out",
                out.to_str().unwrap(),
                "--set",
                &solver,
                "--set",
                &spacing,
            ],
            1.5,
        );
        assert_eq!(code, 130, "{method}: {err}");
        assert!(err.contains("stopped by a signal"), "{method}: {err}");
        assert!(took < 1.0, "{method}: stopped {took:.2} s after the signal");
        assert!(!out.join("summary.json").exists(), "{method}: no outputs");
    }
}

#[test]
fn sigint_keeps_what_a_mesh_fracture_run_has_written() {
    // A mesh case keeps no checkpoint, but a stopped run of load steps writes its
    // history and the state of the last step it finished, and says so (exit 130).
    let out = fresh("sig-mesh");
    let (code, err, took) = interrupt(
        &[
            "run",
            "examples/hole_plate_mesh.toml",
            "--quiet",
            "--out",
            out.to_str().unwrap(),
            "--set",
            "geometry.mesh=\"meshes/hole_plate_coupled_1mm.msh\"",
            "--set",
            "pd.horizon=3e-3",
            "--set",
            "solver={type=\"quasi-static\", mode=\"stepped\", load_steps=50}",
        ],
        4.0,
    );
    assert_eq!(code, 130, "{err}");
    assert!(
        err.contains("stopped by a signal at load step") && err.contains("outputs so far in"),
        "{err}"
    );
    assert!(took < 2.0, "stopped {took:.2} s after the signal");
    let history = std::fs::read_to_string(out.join("history.csv")).unwrap();
    assert!(history.starts_with("step,load_factor"), "{history}");
    assert!(out.join("final.csv").exists() && !out.join("summary.json").exists());
}

/// Two runs started together into one folder: exactly one runs, the other is refused
/// at once with the lock's name, and the folder holds the first run's files only (the
/// two cases differ in `solver.end_time`, which `case.toml` and the history show).
#[test]
fn two_runs_into_one_folder_at_once_one_runs_and_the_other_is_refused() {
    let out = fresh("two-runs");
    let dir = out.to_str().unwrap();
    let ends = ["5.0e-4", "4.0e-4"];
    let jobs: Vec<_> = ends
        .iter()
        .map(|t| {
            pdfem()
                .args(["run", Q, "--out", dir, "--quiet", "--set"])
                .arg(format!("solver.end_time={t}"))
                .stderr(std::process::Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    let done: Vec<_> = jobs
        .into_iter()
        .map(|j| j.wait_with_output().unwrap())
        .collect();
    let ok: Vec<usize> = (0..2).filter(|&i| done[i].status.success()).collect();
    assert_eq!(ok.len(), 1, "exactly one of the two runs ends well");
    let (won, lost) = (ok[0], 1 - ok[0]);
    let err = String::from_utf8_lossy(&done[lost].stderr);
    assert_eq!(done[lost].status.code(), Some(2), "{err}");
    assert!(
        err.contains(".pdfem.lock") && err.contains("another pdfem run"),
        "{err}"
    );
    let case = std::fs::read_to_string(out.join("case.toml")).unwrap();
    let written = ["end_time = 0.0005", "end_time = 0.0004"];
    assert!(case.contains(written[won]), "{case}");
    assert!(
        !case.contains(written[lost]),
        "the refused run wrote its case:\n{case}"
    );
    // The history is the winner's: it ends at its end time (time_s, the second column).
    let history = std::fs::read_to_string(out.join("history.csv")).unwrap();
    let last_time: f64 = history
        .lines()
        .last()
        .and_then(|l| l.split(',').nth(1))
        .and_then(|t| t.parse().ok())
        .unwrap();
    let end: f64 = ends[won].parse().unwrap();
    assert!(
        (last_time - end).abs() < 0.01 * end,
        "history ends at {last_time}, not {end}"
    );
}

/// The same from the library, as two Python threads do: two `Case::run_with` calls
/// into one folder at once; one returns the run, the other the lock error.
#[test]
fn two_library_runs_into_one_folder_at_once_one_is_refused() {
    let out = fresh("two-library-runs");
    let case = pdfem::Case::from_file(Q).unwrap();
    let barrier = std::sync::Barrier::new(2);
    let results: Vec<Result<_, String>> = std::thread::scope(|s| {
        let runs: Vec<_> = (0..2)
            .map(|_| {
                s.spawn(|| {
                    barrier.wait();
                    let opts = pdfem::RunOptions {
                        out: out.clone(),
                        quiet: true,
                        ..Default::default()
                    };
                    case.run_with(opts).map(|_| ()).map_err(|e| e.to_string())
                })
            })
            .collect();
        runs.into_iter().map(|r| r.join().unwrap()).collect()
    });
    let refused: Vec<&String> = results.iter().filter_map(|r| r.as_ref().err()).collect();
    assert_eq!(refused.len(), 1, "{results:?}");
    assert!(refused[0].contains(".pdfem.lock"), "{}", refused[0]);
}

/// A run whose stdout and stderr pipes are closed (the reader gone: `pdfem run … | head
/// -0`, a dead log collector) neither dies of SIGPIPE nor panics on the failed writes:
/// it runs to the end and writes every file, the same bytes as a run with its streams.
#[cfg(unix)]
#[test]
fn a_run_with_its_output_pipes_closed_finishes_and_writes_its_files() {
    use std::process::Stdio;
    let (closed, open) = (fresh("closed-pipes"), fresh("open-pipes"));
    let args = |dir: &PathBuf| {
        let mut cmd = pdfem();
        cmd.args(["run", Q, "--out"])
            .arg(dir)
            .args(["--set", "solver.end_time=2e-4"]);
        cmd
    };
    let mut child = args(&closed)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Close the read ends before the run writes anything.
    drop(child.stdout.take());
    drop(child.stderr.take());
    let status = child.wait().unwrap();
    assert!(status.success(), "exit {status:?}");
    assert!(args(&open).output().unwrap().status.success());
    for f in ["final.csv", "history.csv", "damage.png"] {
        assert_eq!(
            std::fs::read(closed.join(f)).unwrap(),
            std::fs::read(open.join(f)).unwrap(),
            "{f}"
        );
    }
}

/// Numbers that would run another case than the one written, or none: NaN and infinity
/// in any field (NaN compared as "absent" made `fem.layer = nan` a plate without FEM),
/// step counts past any run (a float cast saturated to 2^64 − 1 steps), thread counts
/// far past the cores, and benchmark sizes that build no block.
#[test]
fn non_finite_numbers_huge_counts_and_empty_benchmarks_are_refused_naming_the_key() {
    for (set, key) in [
        ("fem.layer=nan", "`fem.layer`: NaN is not a number"),
        (
            "material.youngs_modulus=inf",
            "`material.youngs_modulus`: inf is not a number",
        ),
        (
            "crack.0.a=[-inf, 0.0]",
            "`crack[0].a[0]`: -inf is not a number",
        ),
        (
            "solver.end_time=1e20",
            "`solver.end_time`: 3.940e26 steps are more than a run can take",
        ),
    ] {
        let out = fresh("nonfinite");
        let dir = out.to_str().unwrap();
        expect(&["check", Q, "--set", set], 2, &[key]);
        expect(&["run", Q, "--out", dir, "--set", set], 2, &[key]);
    }
    // `steps` itself past the limit, which `check` used to estimate at 4.3e15 s.
    let text = std::fs::read_to_string(Q)
        .unwrap()
        .replace("end_time = 6.0e-4", "steps = 9223372036854775807");
    let case = std::env::temp_dir().join("pdfem-fault-huge-steps.toml");
    std::fs::write(&case, text).unwrap();
    expect(
        &["check", case.to_str().unwrap()],
        2,
        &["`solver.steps`", "more than a run can take"],
    );
    let out = fresh("many-threads");
    expect(
        &[
            "run",
            Q,
            "--out",
            out.to_str().unwrap(),
            "--threads",
            "100000",
        ],
        2,
        &["--threads: 100000 is more than", "per core"],
    );
    assert!(!out.exists(), "a refused thread count created the folder");
    for (args, words) in [
        (&["--points", "0"][..], "--points: 0 is too few"),
        (&["--steps", "0"][..], "--steps: must be at least 1"),
        (
            &["--stretch", "nan"][..],
            "--stretch: must be a positive number",
        ),
        (
            &["--mode", "krylov", "--side", "3"][..],
            "--side: 3 nodes a side is too few",
        ),
        (
            &["--mode", "adr", "--tol", "0"][..],
            "--tol: must be a relative residual",
        ),
    ] {
        let mut a = vec!["bench"];
        a.extend_from_slice(args);
        expect(&a, 2, &[words]);
    }
}

#[test]
fn check_json_is_one_json_object_whether_the_case_is_good_or_not() {
    let out = pdfem().args(["check", "--json", Q]).output().unwrap();
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["case"], "quickstart");
    assert!(
        out.stderr.is_empty(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = pdfem()
        .args(["check", "--json", Q, "--set", "lattice.spacing=-1"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(
        v["error"].as_str().unwrap().contains("lattice.spacing"),
        "{v}"
    );
}
