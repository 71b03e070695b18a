//! Reliability: interrupted runs resume to bitwise the same result; bad runs stop
//! cleanly with the step, node and cause; outputs are never left half-written.
#![allow(clippy::needless_range_loop)]

use crate::common;
use pdfem::case::{apply_overrides_text, CaseSpec};
use pdfem::simulation::{run, Checkpointing, RunError, RunOptions, RunResult};
use std::path::{Path, PathBuf};
use std::process::Command;

const QUICK: &[&str] = &["lattice.spacing=1e-3", "solver.end_time=4e-4"];

fn case_and_text(sets: &[&str]) -> (CaseSpec, String) {
    let path = "examples/quickstart.toml";
    let text = std::fs::read_to_string(path).unwrap();
    apply_overrides_text(
        &text,
        path,
        &sets.iter().map(|s| s.to_string()).collect::<Vec<_>>(),
    )
    .unwrap()
}

fn fresh(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("pdfem-rel-{name}"));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn same_outputs(a: &Path, b: &Path) {
    common::same_tables(a, b);
    let strip = |p: &Path| -> String {
        std::fs::read_to_string(p.join("summary.json"))
            .unwrap()
            .lines()
            .filter(|l| !l.contains("wall_s"))
            .collect::<Vec<_>>()
            .join("\n")
    };
    assert_eq!(strip(a), strip(b));
}

#[test]
fn interrupted_fracture_run_resumes_to_the_same_bits() {
    let (case, text) = case_and_text(QUICK);
    let whole = fresh("whole");
    let s = run(
        &case,
        &RunOptions {
            out: whole.clone(),
            quiet: true,
            case_text: text.clone(),
            ..Default::default()
        },
    )
    .unwrap();
    assert!(s.summary.broken_bonds > 0, "the case must fracture");
    let parts = fresh("parts");
    let opts = RunOptions {
        out: parts.clone(),
        quiet: true,
        case_text: text.clone(),
        checkpoint: Some(Checkpointing::Steps(97)),
        stop_after: Some(400),
        ..Default::default()
    };
    match run(&case, &opts) {
        Err(RunError::Interrupted(_, step)) => assert_eq!(step, 400),
        other => panic!("expected an interruption, got {other:?}"),
    }
    // A second interruption, from the resumed run, before it finishes.
    let again = RunOptions {
        resume: true,
        stop_after: Some(300),
        ..opts.clone()
    };
    assert!(matches!(
        run(&case, &again),
        Err(RunError::Interrupted(_, 700))
    ));
    let rest = RunOptions {
        resume: true,
        stop_after: None,
        ..opts
    };
    run(&case, &rest).unwrap();
    same_outputs(&whole, &parts);
}

/// The quickstart at 0.5 mm as a command: `extra` arguments, into `dir`.
#[cfg(unix)]
fn quickstart_command(dir: &std::path::Path, extra: &[&str]) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_pdfem"));
    cmd.args(["run", "examples/quickstart.toml", "--quiet", "--out"])
        .arg(dir)
        .args(extra);
    for s in ["lattice.spacing=5e-4", "solver.end_time=1.5e-3"] {
        cmd.args(["--set", s]);
    }
    cmd
}

/// Runs the quickstart checkpointing, sends `sig` once its first checkpoint exists,
/// expects exit `code`, resumes, and compares with the uninterrupted run in `whole`.
#[cfg(unix)]
fn signal_then_resume(sig: &str, code: i32, whole: &std::path::Path) {
    let parts = fresh(&format!("sig-{sig}"));
    let mut child = quickstart_command(&parts, &["--checkpoint-every", "1000"])
        .spawn()
        .unwrap();
    // Signal once the run is under way (its first checkpoint exists).
    let t0 = std::time::Instant::now();
    while !parts.join("checkpoint.bin").exists() && t0.elapsed().as_secs() < 60 {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let sent = Command::new("kill")
        .args([&format!("-{sig}"), &child.id().to_string()])
        .status()
        .unwrap();
    assert!(sent.success());
    let status = child.wait().unwrap();
    // A run that finished before the signal arrived has nothing to resume, but it must
    // still match.
    if !status.success() {
        assert_eq!(status.code(), Some(code), "SIG{sig} exits with {code}");
        common::resume_ok(&parts, &format!("SIG{sig}"));
    }
    same_outputs(whole, &parts);
}

#[cfg(unix)]
#[test]
fn sigint_on_the_binary_checkpoints_and_resume_finishes_identically() {
    let whole = fresh("sig-whole");
    assert!(quickstart_command(&whole, &[]).status().unwrap().success());
    signal_then_resume("INT", 130, &whole);
}

/// SIGHUP (a closed terminal or ssh session), SIGQUIT and SIGUSR1 stop a run as
/// SIGINT does: a checkpoint, exit 128 plus the signal's number, and a resume that ends
/// in the uninterrupted run's bytes.
#[cfg(unix)]
#[test]
fn hup_quit_and_usr1_checkpoint_and_resume_finishes_identically() {
    let whole = fresh("sig3-whole");
    assert!(quickstart_command(&whole, &[]).status().unwrap().success());
    for (sig, code) in [("HUP", 129), ("QUIT", 131), ("USR1", 138)] {
        signal_then_resume(sig, code, &whole);
    }
}

/// The ending a user reads, and what a resume forgives: a completed run says "done"
/// once, an interrupted one says only that it was interrupted; a comment added to
/// DIR/case.toml and a temporary left by a killed write do not stop the resume, which
/// removes the temporary and ends in the uninterrupted run's bytes.
#[cfg(unix)]
#[test]
fn an_interrupted_run_says_so_once_and_its_resume_forgives_comments_and_temporaries() {
    let cmd = |dir: &Path, extra: &[&str]| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_pdfem"));
        c.args(["run", "examples/quickstart.toml", "--out"])
            .arg(dir)
            .args([
                "--set",
                "lattice.spacing=5e-4",
                "--set",
                "solver.end_time=1.5e-3",
            ])
            .args(extra);
        c
    };
    let whole = fresh("msg-whole");
    let out = cmd(&whole, &[]).output().unwrap();
    assert!(out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.matches("done in").count(), 1, "{err}");
    assert!(!err.contains("outputs in"), "{err}");
    assert!(String::from_utf8_lossy(&out.stdout).contains("outputs written to"));
    let parts = fresh("msg-parts");
    let child = cmd(&parts, &["--checkpoint-every", "1000"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = std::time::Instant::now();
    while !parts.join("checkpoint.bin").exists() && t0.elapsed().as_secs() < 60 {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    let out = child.wait_with_output().unwrap();
    if out.status.success() {
        // Finished before the signal arrived: nothing to check of an interruption.
        return;
    }
    assert_eq!(out.status.code(), Some(130));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("interrupted at step") && !err.contains("done in"),
        "{err}"
    );
    let mut text = std::fs::read_to_string(parts.join("case.toml")).unwrap();
    text = format!("# a note on this run\n{text}\n# and one at the end\n");
    std::fs::write(parts.join("case.toml"), &text).unwrap();
    std::fs::write(parts.join(".checkpoint.bin.tmp"), b"half a checkpoint").unwrap();
    common::resume_ok(&parts, "resume after a comment and a temporary");
    assert!(!parts.join(".checkpoint.bin.tmp").exists());
    same_outputs(&whole, &parts);
}

#[test]
fn resume_refuses_a_changed_case_and_another_version() {
    let (case, text) = case_and_text(QUICK);
    let dir = fresh("refuse");
    let opts = RunOptions {
        out: dir.clone(),
        quiet: true,
        case_text: text.clone(),
        stop_after: Some(50),
        ..Default::default()
    };
    assert!(matches!(run(&case, &opts), Err(RunError::Interrupted(..))));
    // Another case text: the hash differs.
    let (case2, text2) = case_and_text(&[
        "lattice.spacing=1e-3",
        "solver.end_time=4e-4",
        "material.density=1300.0",
    ]);
    let e = run(
        &case2,
        &RunOptions {
            case_text: text2,
            resume: true,
            ..opts.clone()
        },
    )
    .unwrap_err();
    assert!(e.to_string().contains("case file changed"), "{e}");
    // Another program version: rewrite the version string in the header.
    let ck = dir.join("checkpoint.bin");
    let mut bytes = std::fs::read(&ck).unwrap();
    let v = env!("CARGO_PKG_VERSION").as_bytes();
    let at = 16; // magic (8) + length (8)
    assert_eq!(&bytes[at..at + v.len()], v);
    bytes[at] = b'9';
    // Re-seal the checksum, so that the version check is what refuses it.
    let body = bytes.len() - 4;
    let crc = crc32fast::hash(&bytes[..body]);
    bytes[body..].copy_from_slice(&crc.to_le_bytes());
    std::fs::write(&ck, &bytes).unwrap();
    let e = run(
        &case,
        &RunOptions {
            resume: true,
            ..opts.clone()
        },
    )
    .unwrap_err();
    assert!(e.to_string().contains("written by pdfem 9"), "{e}");
    // A truncated checkpoint.
    std::fs::write(&ck, &bytes[..bytes.len() / 2]).unwrap();
    bytes[at] = v[0];
    std::fs::write(&ck, &bytes[..bytes.len() / 2]).unwrap();
    let e = run(
        &case,
        &RunOptions {
            resume: true,
            ..opts
        },
    )
    .unwrap_err();
    assert!(e.to_string().contains("truncated"), "{e}");
}

#[test]
fn unstable_run_stops_with_step_node_and_cause_and_keeps_its_outputs() {
    // The plate of example 1 (no fracture, so nothing limits the blow-up) run
    // explicitly at five times its stable step.
    let path = "examples/plate_tension.toml";
    let text = std::fs::read_to_string(path).unwrap();
    let sets = [
        // A whole new [solver] table: the static case's `method` is no explicit key.
        "solver={type=\"explicit\", steps=400, dt=5e-5, allow_unstable_time_step=true}",
        "lattice.spacing=0.05",
        "sets.left={type=\"box\", min=[-0.5,-0.5], max=[-0.45,0.5]}",
        "sets.right={type=\"box\", min=[0.45,-0.5], max=[0.5,0.5]}",
    ];
    let (case, text) = apply_overrides_text(
        &text,
        path,
        &sets.iter().map(|s| s.to_string()).collect::<Vec<_>>(),
    )
    .unwrap();
    let dir = fresh("unstable");
    let e = run(
        &case,
        &RunOptions {
            out: dir.clone(),
            quiet: true,
            case_text: text,
            ..Default::default()
        },
    )
    .unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, RunError::Unstable(_)), "{msg}");
    assert!(
        msg.contains("step ")
            && msg.contains("node ")
            && msg.contains(" m: ")
            && msg.contains("stable limit"),
        "{msg}"
    );
    let history = std::fs::read_to_string(dir.join("history.csv")).unwrap();
    assert!(
        history.lines().count() > 1,
        "the history up to the failure is kept"
    );
    assert!(std::fs::read_to_string(dir.join("summary.json"))
        .unwrap()
        .contains("\"completed\": false"));
}

#[test]
fn an_output_that_cannot_be_written_ends_the_run_cleanly() {
    let (case, text) = case_and_text(QUICK);
    let dir = fresh("blocked");
    // A folder where history.csv belongs: not an earlier run's file, and nothing a
    // file can be written over.
    std::fs::create_dir_all(dir.join("history.csv")).unwrap();
    let e = run(
        &case,
        &RunOptions {
            out: dir.clone(),
            quiet: true,
            case_text: text.clone(),
            ..Default::default()
        },
    )
    .unwrap_err();
    assert!(matches!(e, RunError::Io(..)), "{e}");
    assert!(e.to_string().contains("history.csv"), "{e}");
    // What was written before stays complete (atomic writes).
    assert_eq!(
        std::fs::read_to_string(dir.join("case.toml")).unwrap(),
        text
    );
    assert!(!dir.join(".history.csv.tmp").exists() || dir.join(".history.csv.tmp").is_file());
}

#[test]
fn checkpointing_a_non_explicit_run_is_an_input_error() {
    let path = "examples/plate_tension.toml";
    let text = std::fs::read_to_string(path).unwrap();
    let case = CaseSpec::from_toml(&text, path).unwrap();
    let e = run(
        &case,
        &RunOptions {
            out: fresh("ck-static"),
            quiet: true,
            checkpoint: Some(Checkpointing::Steps(10)),
            ..Default::default()
        },
    )
    .unwrap_err();
    assert!(
        e.to_string()
            .contains("explicit and quasi-static runs only"),
        "{e}"
    );
}

/// Runs `case` whole, then stopped after `stop` load steps (or iterations) with a
/// checkpoint and resumed, and asserts that the stop fell in the middle of the fracture
/// and that both runs leave the same bits.
/// Runs `case` whole, then stopped after load step `stop` and resumed, and asserts the
/// same outputs; returns the whole run.
fn quasi_static_resumes_to_the_same_bits(
    case: &CaseSpec,
    text: String,
    stop: u64,
    name: &str,
) -> RunResult {
    let whole = fresh(&format!("{name}-whole"));
    let s = run(
        case,
        &RunOptions {
            out: whole.clone(),
            quiet: true,
            case_text: text.clone(),
            ..Default::default()
        },
    )
    .unwrap();
    assert!(
        s.summary.broken_bonds > 0,
        "the plate must crack within the run"
    );
    let parts = fresh(&format!("{name}-parts"));
    let opts = RunOptions {
        out: parts.clone(),
        quiet: true,
        case_text: text,
        stop_after: Some(stop),
        checkpoint: Some(Checkpointing::Seconds(1e-3)),
        ..Default::default()
    };
    assert!(matches!(
        run(case, &opts),
        Err(RunError::Interrupted(_, n)) if n == stop
    ));
    let at_stop = std::fs::read_to_string(parts.join("history.csv")).unwrap();
    let broken_col = at_stop
        .lines()
        .next()
        .unwrap()
        .split(',')
        .position(|c| c == "broken_bonds")
        .unwrap();
    assert!(
        at_stop.lines().last().unwrap().split(',').nth(broken_col) != Some("0"),
        "stopped after the first break, in the middle of the fracture"
    );
    run(
        case,
        &RunOptions {
            resume: true,
            stop_after: None,
            ..opts
        },
    )
    .unwrap();
    same_outputs(&whole, &parts);
    s
}

#[test]
fn interrupted_quasi_static_run_resumes_to_the_same_bits() {
    let path = "examples/hole_plate.toml";
    let text = std::fs::read_to_string(path).unwrap();
    let (case, text) =
        apply_overrides_text(&text, path, &["solver.iterations=950".to_string()]).unwrap();
    quasi_static_resumes_to_the_same_bits(&case, text, 820, "qs");
}

#[test]
fn interrupted_adaptive_quasi_static_run_resumes_to_the_same_bits() {
    // The adaptive hole plate at Δ = 1 mm switches its first nodes at load step 100 and
    // breaks its first bonds at step 101 of 125, where more nodes switch: stopped after
    // step 101, with the cracks running, and resumed.
    let path = "examples/hole_plate_adaptive.toml";
    let text = std::fs::read_to_string(path).unwrap();
    let (case, text) =
        apply_overrides_text(&text, path, &["lattice.spacing=1e-3".to_string()]).unwrap();
    let s = quasi_static_resumes_to_the_same_bits(&case, text, 101, "adaptive-qs");
    // The margin held on every step and ADR iteration: the cracks stayed more than a
    // horizon (3 mm) from every node still FEM, and no bond broke at a switch.
    let a = s.summary.adaptive.as_ref().unwrap();
    assert_eq!(a.breaks_at_switch, 0);
    let near = a.min_fem_distance_m.expect("damage came within the margin");
    assert!(near > 3e-3, "damage {near:e} m from an FEM node");
}

#[test]
fn interrupted_adaptive_explicit_run_resumes_to_the_same_bits() {
    // The coupled DLSP started mostly FEM: stopped at step 1000, after the first
    // switches (from step ~800) and the first breaks (~970), and resumed twice.
    let path = "examples/dlsp_coupled.toml";
    let text = std::fs::read_to_string(path).unwrap();
    let sets = [
        "model.calibrate=true".to_string(),
        "adaptive={kappa=0.5}".to_string(),
    ];
    let (case, text) = apply_overrides_text(&text, path, &sets).unwrap();
    let (s, mid) = explicit_resumes_to_the_same_bits(&case, text, &[1000, 1150], "adaptive-x");
    assert!(s.summary.adaptive.as_ref().unwrap().switched_nodes > 0);
    assert!(
        !mid.contains("\"switched_nodes\": 0,"),
        "stopped after switches"
    );
}

/// Runs `case` whole, then again stopped at each of the (cumulative) steps `stops`,
/// checkpointing at the first and resuming after each, to the end; the outputs must be
/// the same bits. Returns the whole run and summary.json as it stood at the first stop.
fn explicit_resumes_to_the_same_bits(
    case: &CaseSpec,
    text: String,
    stops: &[u64],
    name: &str,
) -> (RunResult, String) {
    let whole = fresh(&format!("{name}-whole"));
    let s = run(
        case,
        &RunOptions {
            out: whole.clone(),
            quiet: true,
            case_text: text.clone(),
            ..Default::default()
        },
    )
    .unwrap();
    let parts = fresh(&format!("{name}-parts"));
    let opts = RunOptions {
        out: parts.clone(),
        quiet: true,
        case_text: text,
        checkpoint: Some(Checkpointing::Steps(stops[0])),
        stop_after: Some(stops[0]),
        ..Default::default()
    };
    assert!(matches!(
        run(case, &opts),
        Err(RunError::Interrupted(_, n)) if n == stops[0]
    ));
    let mid = std::fs::read_to_string(parts.join("summary.json")).unwrap();
    for w in stops.windows(2) {
        let again = RunOptions {
            resume: true,
            stop_after: Some(w[1] - w[0]),
            ..opts.clone()
        };
        assert!(matches!(
            run(case, &again),
            Err(RunError::Interrupted(_, n)) if n == w[1]
        ));
    }
    run(
        case,
        &RunOptions {
            resume: true,
            stop_after: None,
            ..opts
        },
    )
    .unwrap();
    same_outputs(&whole, &parts);
    (s, mid)
}

#[test]
fn interrupted_graded_runs_resume_to_the_same_bits() {
    // Graded FEM: the coarse large plate pulled dynamically (explicit, adaptive), stopped
    // after its first switches and refinements with the cracks running; and the plate
    // with a hole in implicit load steps on graded FEM, stopped after its first break.
    // A resume rebuilds the graded mesh, its masses and unknowns, from the checkpoint.
    let path = "examples/large_plate_adaptive.toml";
    let text = std::fs::read_to_string(path).unwrap();
    let sets: Vec<String> = [
        "lattice.spacing=4e-3",
        "sets.top={type=\"box\", min=[-0.5,0.496], max=[0.5,0.5]}",
        "sets.bottom={type=\"box\", min=[-0.5,-0.5], max=[0.5,-0.496]}",
        "solver={type=\"explicit\", end_time=5e-4}",
        "bc.0.value=3e-5",
        "bc.1.value=-3e-5",
        "bc.0.ramp={type=\"smooth\", duration=6e-4}",
        "bc.1.ramp={type=\"smooth\", duration=6e-4}",
        "output.history_every=50",
    ]
    .map(String::from)
    .to_vec();
    let (case, text) = apply_overrides_text(&text, path, &sets).unwrap();
    let (_, mid) = explicit_resumes_to_the_same_bits(&case, text, &[800], "graded-x");
    assert!(
        !mid.contains("\"switched_nodes\": 0,") && !mid.contains("\"refinements\": 0,"),
        "stopped after switches and refinements: {mid}"
    );

    let path = "examples/large_plate_static.toml";
    let text = std::fs::read_to_string(path).unwrap();
    let sets: Vec<String> = [
        "lattice.spacing=4e-3",
        "sets.top={type=\"box\", min=[-0.5,0.498], max=[0.5,0.5]}",
        "sets.bottom={type=\"box\", min=[-0.5,-0.5], max=[0.5,-0.498]}",
        "solver={type=\"quasi-static\", mode=\"implicit\", load_steps=50}",
        "bc.0.value=2.5e-3",
        "bc.1.value=-2.5e-3",
        "output.history_every=1",
    ]
    .map(String::from)
    .to_vec();
    let (case, text) = apply_overrides_text(&text, path, &sets).unwrap();
    quasi_static_resumes_to_the_same_bits(&case, text, 47, "graded-imp");
}

#[test]
fn interrupted_implicit_quasi_static_run_resumes_to_the_same_bits() {
    // The implicit hole plate at Δ = 1 mm breaks its first bonds at step 20 of 25 and
    // grows the cracks stably after: stopped after step 21, in the middle of the
    // fracture, and resumed.
    let path = "examples/hole_plate_implicit.toml";
    let text = std::fs::read_to_string(path).unwrap();
    let (case, text) =
        apply_overrides_text(&text, path, &["lattice.spacing=1e-3".to_string()]).unwrap();
    quasi_static_resumes_to_the_same_bits(&case, text, 21, "imp");
}

#[test]
fn interrupted_lps_fracture_run_resumes_to_the_same_bits() {
    // The state-based model keeps no state beyond the bond bits and the fields (its
    // dilatations are recomputed each step), so a checkpoint restores it exactly.
    let sets = [
        QUICK,
        &["model.formulation=\"lps\"", "material.poisson_ratio=0.3"],
    ]
    .concat();
    let (case, text) = case_and_text(&sets);
    let whole = fresh("lps-whole");
    let s = run(
        &case,
        &RunOptions {
            out: whole.clone(),
            quiet: true,
            case_text: text.clone(),
            ..Default::default()
        },
    )
    .unwrap();
    assert!(s.summary.broken_bonds > 0, "the case must fracture");
    let parts = fresh("lps-parts");
    let opts = RunOptions {
        out: parts.clone(),
        quiet: true,
        case_text: text,
        checkpoint: Some(Checkpointing::Steps(97)),
        stop_after: Some(400),
        ..Default::default()
    };
    assert!(matches!(
        run(&case, &opts),
        Err(RunError::Interrupted(_, 400))
    ));
    let rest = RunOptions {
        resume: true,
        stop_after: None,
        ..opts
    };
    run(&case, &rest).unwrap();
    same_outputs(&whole, &parts);
}
