//! Distributed runs (`--features mpi`, Open MPI's `mpirun`): the same bits as one
//! process on 1, 2 and 3 ranks, restarts across rank counts, and the clear stops
//! (too many ranks, a solver that does not run distributed, a rank that hangs).
//! `.ci/run` builds with the feature and runs these; without it this file is empty.
#![cfg(feature = "mpi")]

mod common;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// One job at a time: the ranks of two jobs would share the two cores.
static ONE_JOB: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn one_job() -> std::sync::MutexGuard<'static, ()> {
    ONE_JOB.lock().unwrap_or_else(|e| e.into_inner())
}

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_pdfem")
}

fn example(name: &str) -> String {
    format!("{}/examples/{name}.toml", env!("CARGO_MANIFEST_DIR"))
}

fn fresh(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("pdfem-mpi-{tag}"));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// `mpirun -np n pdfem ARGS` with one worker thread per rank (the machine has 2 cores;
/// `--oversubscribe` lets 3 ranks share them).
fn mpirun(n: usize, args: &[&str]) -> Command {
    let mut c = Command::new("mpirun");
    c.args([
        "--allow-run-as-root",
        "--oversubscribe",
        "-np",
        &n.to_string(),
        bin(),
    ])
    .args(args)
    .args(["--threads", "1"]);
    c
}

fn ok(out: Output, what: &str) {
    assert!(
        out.status.success(),
        "{what}: {:?}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
}

fn plain(case: &str, dir: &Path, sets: &[&str]) {
    let mut c = Command::new(bin());
    c.args(["run", case, "--out", dir.to_str().unwrap(), "--quiet"]);
    for s in sets {
        c.args(["--set", s]);
    }
    ok(c.output().unwrap(), "plain run");
}

/// The process ids of `n` ranks of `job` once they are stepping (rank 0 has written
/// `dir/case.toml`).
fn rank_pids(job: &mut std::process::Child, dir: &Path, n: usize) -> Vec<String> {
    loop {
        std::thread::sleep(std::time::Duration::from_millis(200));
        let kids = Command::new("pgrep")
            .args(["-P", &job.id().to_string()])
            .output()
            .unwrap();
        let pids: Vec<String> = String::from_utf8_lossy(&kids.stdout)
            .split_whitespace()
            .map(String::from)
            .collect();
        if pids.len() == n && dir.join("case.toml").exists() {
            return pids;
        }
        assert!(job.try_wait().unwrap().is_none(), "the job ended early");
    }
}

/// The one-process run against 1, 2 and 3 ranks: final.csv and history.csv bitwise.
/// Returns the one-process run's folder.
fn bitwise_on_ranks(name: &str, sets: &[&str], ranks: &[usize]) -> PathBuf {
    let case = example(name);
    let base = fresh(&format!("{name}-plain"));
    plain(&case, &base, sets);
    let broken: f64 = std::fs::read_to_string(base.join("summary.json"))
        .unwrap()
        .split("\"broken_bonds\":")
        .nth(1)
        .and_then(|t| t.split([',', '}']).next())
        .and_then(|t| t.trim().parse().ok())
        .expect("summary.json has broken_bonds");
    // A fracture case must break bonds; a linear static solve or relaxation has none.
    let summary = std::fs::read_to_string(base.join("summary.json")).unwrap();
    let linear = ["\"solver\": \"static\"", "\"solver\": \"adr\""]
        .iter()
        .any(|s| summary.contains(s));
    assert!(
        broken > 0.0 || linear,
        "{name}: the comparison must include fracture"
    );
    same_on_ranks(name, &base, sets, ranks);
    base
}

/// `name` with `sets` on each rank count of `ranks` against the one-process outputs
/// in `base`: tables, summary (but its wall times) and pictures, byte for byte.
fn same_on_ranks(name: &str, base: &Path, sets: &[&str], ranks: &[usize]) {
    let case = example(name);
    for &n in ranks {
        let dir = fresh(&format!("{name}-np{n}"));
        let mut c = mpirun(
            n,
            &["run", &case, "--out", dir.to_str().unwrap(), "--quiet"],
        );
        for s in sets {
            c.args(["--set", s]);
        }
        ok(c.output().unwrap(), &format!("{name} on {n} ranks"));
        common::same_tables(base, &dir);
        same_summary_and_pictures(base, &dir);
    }
}

/// summary.json equal but for its wall-clock times, and every picture equal to the
/// byte: in explicit runs every rank holds only its part, and the counts, maxima, crack
/// tips and pictures are measured over the ranks.
fn same_summary_and_pictures(base: &Path, dir: &Path) {
    let timeless = |d: &Path| -> Vec<String> {
        std::fs::read_to_string(d.join("summary.json"))
            .unwrap()
            .lines()
            .filter(|l| !l.contains("wall_s"))
            .map(String::from)
            .collect()
    };
    assert_eq!(
        timeless(base),
        timeless(dir),
        "summary.json of {}",
        dir.display()
    );
    for entry in std::fs::read_dir(base).unwrap() {
        let name = entry.unwrap().file_name();
        if name.to_string_lossy().ends_with(".png") {
            let (a, b) = (base.join(&name), dir.join(&name));
            assert!(
                std::fs::read(&a).unwrap() == std::fs::read(&b).unwrap(),
                "{} differs from {}",
                b.display(),
                a.display()
            );
        }
    }
}

#[test]
fn quickstart_is_the_same_bits_on_one_two_and_three_ranks() {
    let _one = one_job();
    bitwise_on_ranks("quickstart", &[], &[1, 2, 3]);
}

#[test]
fn coupled_3d_fracture_is_the_same_bits_on_one_two_and_three_ranks() {
    let _one = one_job();
    bitwise_on_ranks("notched_bar_3d", &[], &[1, 2, 3]);
}

/// The single-precision bond loop (model.precision = "f32") sums in the same order on
/// every rank count, as the f64 one.
#[test]
fn f32_coupled_3d_fracture_is_the_same_bits_on_one_and_two_ranks() {
    let _one = one_job();
    bitwise_on_ranks("notched_bar_3d", &["model.precision=\"f32\""], &[1, 2]);
}

#[test]
fn coupled_dlsp_with_paired_sums_is_the_same_bits_on_two_ranks() {
    let _one = one_job();
    bitwise_on_ranks("dlsp_coupled", &[], &[2]);
}

#[test]
fn quasi_static_hole_plate_in_adr_load_steps_is_the_same_bits_on_two_ranks_and_resumed_on_three() {
    let _one = one_job();
    // The shipped case at 10 µm a step instead of 2 (the same end load; 7 s here).
    let case = example("hole_plate_stepped");
    let sets = ["solver.load_steps=25"];
    let base = bitwise_on_ranks("hole_plate_stepped", &sets, &[2]);
    // Interrupted on 2 ranks in its elastic steps, resumed on 3 through the cracking:
    // the pieces carry the ADR state (masses, last forces, loads) with the fields.
    let dir = fresh("qs-resume-np2");
    interrupt_on_two_ranks(&case, &sets, (&dir, &base), 0.3);
    assert!(dir.join("checkpoint").is_dir());
    ok(
        mpirun(3, &["resume", dir.to_str().unwrap(), "--quiet"])
            .output()
            .unwrap(),
        "resume on 3 ranks",
    );
    common::same_tables(&base, &dir);
}

#[test]
fn a_static_adr_relaxation_is_the_same_bits_on_two_and_three_ranks() {
    let _one = one_job();
    // The paper's example 1 (coupled, linear ADR, no fracture): 706 iterations and the
    // validated error, whatever the rank count.
    bitwise_on_ranks("plate_tension", &["solver={type=\"adr\"}"], &[2, 3]);
    // Held bodies: every rank holds only its part, rank 0 included, and the row, the
    // reference's errors, final.csv and the pictures are measured over the ranks. The
    // plate held along y at its left edge keeps its tractions and its reference. It
    // is free to translate along x and to turn about its left edge, and ADR lets it
    // drift at a steady out-of-balance force of 2e-5 of the loads, under either
    // damping estimate: the relative rule never stops it, the paper's rule stops on
    // its increments.
    let held = "bc=[{set=\"left\", axis=\"y\", kind=\"displacement\", value=0.0}]";
    let paper = "solver={type=\"adr\", stopping=\"increment\"}";
    bitwise_on_ranks("plate_tension", &[paper, held], &[3]);
    bitwise_on_ranks("hole_plate_stepped", &["solver={type=\"adr\"}"], &[2, 3]);
}

/// Tractions on the FEM faces of the block's ends: on 3 ranks the middle rank holds no
/// loaded face, yet every rank lists the whole model's loads (a part takes the faces
/// from the node kinds), so the per-node reductions line up and the run is the
/// one-process one. Before, the middle rank refused the case ("the traction reaches no
/// FEM boundary face").
#[test]
fn tractions_on_faces_another_rank_holds_load_every_rank_alike() {
    let _one = one_job();
    let case = example("block_tension_3d");
    let sets = [
        "solver={type=\"explicit\", end_time=2e-5}",
        "output.history_every=50",
        "load=[{set=\"top\", traction=[0.0,0.0,1.0e6], ramp={type=\"linear\", duration=1e-5}}, {set=\"bottom\", traction=[0.0,0.0,-1.0e6], ramp={type=\"linear\", duration=1e-5}}]",
    ];
    let base = fresh("traction-plain");
    plain(&case, &base, &sets);
    same_on_ranks("block_tension_3d", &base, &sets, &[2, 3]);
}

#[test]
fn krylov_statics_are_the_same_bits_on_one_two_and_three_ranks() {
    let _one = one_job();
    // The paper's example 1 at 80,000 unknowns (three multigrid levels), a free 3D
    // block in tension (its rigid motion removed after the gather), and example 3.
    let fine = ["solver.method=\"krylov\"", "lattice.spacing=0.005"];
    bitwise_on_ranks("plate_tension", &fine, &[1, 2, 3]);
    bitwise_on_ranks("block_tension_3d", &[], &[2, 3]);
    // Prescribed displacements, holes (absent slots) and an FEM layer.
    let hole = ["solver={type=\"static\",method=\"krylov\"}"];
    bitwise_on_ranks("hole_plate_stepped", &hole, &[2]);
}

#[test]
fn per_iteration_hole_plate_is_the_same_bits_on_one_two_and_three_ranks() {
    let _one = one_job();
    bitwise_on_ranks("hole_plate", &[], &[1, 2, 3]);
}

#[test]
fn each_rank_writes_its_piece_of_the_paraview_series() {
    let _one = one_job();
    // The bar's rank boundaries cross PD points only, the coupled DLSP's also cross its
    // FEM columns, whose elements then span two pieces.
    for (name, ranks) in [("notched_bar_3d", 3), ("dlsp_coupled", 2)] {
        pieces_match(name, ranks);
    }
}

fn pieces_match(name: &str, ranks: usize) {
    let case = example(name);
    let sets = ["output.vtu_every=400"];
    let base = fresh(&format!("pvtu-{name}"));
    plain(&case, &base, &sets);
    let dir = fresh(&format!("pvtu-{name}-np{ranks}"));
    ok(
        mpirun(
            ranks,
            &[
                "run",
                &case,
                "--out",
                dir.to_str().unwrap(),
                "--quiet",
                "--set",
                sets[0],
            ],
        )
        .output()
        .unwrap(),
        "pieces",
    );
    common::same_tables(&base, &dir);
    same_pieces(&base, &dir, ranks, 400);
}

/// The ranks' ParaView pieces of step `step` in `dir` against the one-process snapshot
/// in `base`: every cell once, and each point with the one-process values.
fn same_pieces(base: &Path, dir: &Path, ranks: usize, step: u64) {
    let pvd = std::fs::read_to_string(dir.join("series.pvd")).unwrap();
    let one = std::fs::read_to_string(base.join(format!("vtu/step_{step:09}.vtu"))).unwrap();
    assert!(pvd.contains(&format!("vtu/step_{step:09}.pvtu")), "{pvd}");
    let pvtu = std::fs::read_to_string(dir.join(format!("vtu/step_{step:09}.pvtu"))).unwrap();
    let (mut cells, mut points) = (0.0, std::collections::BTreeMap::new());
    for r in 0..ranks {
        let name = format!("step_{step:09}_r{r}.vtu");
        assert!(pvtu.contains(&format!("Source=\"{name}\"")), "{pvtu}");
        let piece = std::fs::read_to_string(dir.join("vtu").join(&name)).unwrap();
        cells += common::vtu_array(&piece, "types").len() as f64;
        let xyz = common::vtu_array(&piece, "Points");
        let (u, dmg) = (
            common::vtu_array(&piece, "displacement"),
            common::vtu_array(&piece, "damage"),
        );
        for k in 0..dmg.len() {
            let key: Vec<u64> = xyz[3 * k..3 * k + 3].iter().map(|x| x.to_bits()).collect();
            let val = (u[3 * k..3 * k + 3].to_vec(), dmg[k]);
            if let Some(prev) = points.insert(key, val.clone()) {
                assert_eq!(prev, val, "a point two pieces share differs");
            }
        }
    }
    assert_eq!(cells, common::vtu_array(&one, "types").len() as f64);
    let xyz = common::vtu_array(&one, "Points");
    let (u, dmg) = (
        common::vtu_array(&one, "displacement"),
        common::vtu_array(&one, "damage"),
    );
    assert_eq!(points.len(), dmg.len());
    for k in 0..dmg.len() {
        let key: Vec<u64> = xyz[3 * k..3 * k + 3].iter().map(|x| x.to_bits()).collect();
        assert_eq!(points[&key], (u[3 * k..3 * k + 3].to_vec(), dmg[k]));
    }
}

/// Pencils in `pdfem run` (3D explicit): the coupled notched bar, its FEM grips'
/// elements crossing the pencils' row cuts, cracking from its notch, on 1x2, 1x3 and
/// 2x2 pencils (4 ranks share the 2 cores) against one process: tables, summary and
/// pictures byte for byte, and the ParaView pieces of every rank tile the snapshot. A
/// 2x2 run checkpointed once the crack runs resumes bitwise on one process, on 1x3
/// pencils and on 2 slabs: the pieces hold runs of rows, and a resumed rank keeps
/// those its own split holds.
#[test]
fn a_3d_run_in_pencils_is_the_same_bits_as_one_process_and_resumes_in_any_split() {
    let _one = one_job();
    let case = example("notched_bar_3d");
    let sets = ["solver.end_time=1.0e-4", "output.vtu_every=250"];
    let base = fresh("pencils-plain");
    plain(&case, &base, &sets);
    let summary = std::fs::read_to_string(base.join("summary.json")).unwrap();
    assert!(
        !summary.contains("\"broken_bonds\": 0,"),
        "the comparison must include fracture"
    );
    let run = |n: usize, pencils: usize, dir: &Path, more: &[&str]| {
        let q = pencils.to_string();
        let mut args = vec!["run", &case, "--out", dir.to_str().unwrap(), "--quiet"];
        args.extend(["--pencils", &q]);
        args.extend(more);
        let mut c = mpirun(n, &args);
        for s in sets {
            c.args(["--set", s]);
        }
        c.output().unwrap()
    };
    for (n, pencils) in [(2, 2), (3, 3), (4, 2)] {
        let dir = fresh(&format!("pencils-np{n}"));
        ok(run(n, pencils, &dir, &[]), &format!("{n} ranks in pencils"));
        common::same_tables(&base, &dir);
        same_summary_and_pictures(&base, &dir);
        same_pieces(&base, &dir, n, 250);
    }
    let ck = fresh("pencils-ck");
    ok(
        run(4, 2, &ck, &["--checkpoint-every", "400"]),
        "2x2 pencils, checkpointed",
    );
    assert!(ck.join("checkpoint/step_000000400_r3.bin").is_file());
    for (n, pencils) in [(1, 1), (3, 3), (2, 1)] {
        let dir = fresh(&format!("pencils-resume-np{n}"));
        let copied = Command::new("cp")
            .args(["-r", ck.to_str().unwrap(), dir.to_str().unwrap()])
            .status()
            .unwrap();
        assert!(copied.success());
        for f in ["final.csv", "history.csv"] {
            std::fs::remove_file(dir.join(f)).unwrap();
        }
        let d = dir.to_str().unwrap();
        let q = pencils.to_string();
        ok(
            mpirun(n, &["resume", d, "--quiet", "--pencils", &q])
                .output()
                .unwrap(),
            &format!("resumed on {n} ranks"),
        );
        common::same_tables(&base, &dir);
    }
}

/// The wall time (s) of the run whose outputs are in `dir`.
fn wall_s(dir: &Path) -> f64 {
    std::fs::read_to_string(dir.join("summary.json"))
        .unwrap()
        .split("\"wall_s\":")
        .nth(1)
        .and_then(|t| t.split([',', '}']).next())
        .and_then(|t| t.trim().parse().ok())
        .expect("summary.json has wall_s")
}

/// Runs `case` on 2 ranks into `dir` and stops it by SIGTERM to rank 1 once it has
/// stepped for `share` of the time the same run took in `plain` (a fixed delay was
/// outrun by a faster machine: the notched bar's whole run took 1.5 s, the delay 1.5 s).
fn interrupt_on_two_ranks(case: &str, sets: &[&str], (dir, plain): (&Path, &Path), share: f64) {
    let ms = (1000.0 * share * wall_s(plain)) as u64;
    let mut c = mpirun(2, &["run", case, "--out", dir.to_str().unwrap(), "--quiet"]);
    for s in sets {
        c.args(["--set", s]);
    }
    let mut job = c.stderr(std::process::Stdio::null()).spawn().unwrap();
    // Wait for the ranks to be stepping, then stop one of them.
    let ranks = rank_pids(&mut job, dir, 2);
    std::thread::sleep(std::time::Duration::from_millis(ms));
    assert!(Command::new("kill")
        .args(["-TERM", &ranks[1]])
        .status()
        .unwrap()
        .success());
    let status = job.wait().unwrap();
    assert_eq!(
        status.code(),
        Some(143),
        "a job interrupted by SIGTERM exits 128 + 15 on every rank"
    );
}

#[test]
fn a_signal_to_one_rank_checkpoints_every_rank_piece_and_the_same_rank_count_resumes_bitwise() {
    let _one = one_job();
    let case = example("notched_bar_3d");
    let sets = ["solver.end_time=4e-4"];
    let base = fresh("resume-plain");
    plain(&case, &base, &sets);
    let dir = fresh("resume-np2");
    interrupt_on_two_ranks(&case, &sets, (&dir, &base), 0.4);
    // Rank 0's checkpoint.bin (the manifest) and one piece per rank, the earlier
    // checkpoints' pieces removed.
    assert!(dir.join("checkpoint.bin").is_file());
    let mut pieces: Vec<String> = std::fs::read_dir(dir.join("checkpoint"))
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    pieces.sort();
    assert!(
        pieces.len() == 2 && pieces[0].ends_with("_r0.bin") && pieces[1].ends_with("_r1.bin"),
        "{pieces:?}"
    );
    let copy = |tag: &str| {
        let to = fresh(tag);
        let st = Command::new("cp").arg("-r").arg(&dir).arg(&to).status();
        assert!(st.unwrap().success());
        to
    };
    let damaged = copy("resume-damaged");
    // The same rank count continues to the same bits (another rank count: the
    // quasi-static test resumes on 3).
    ok(
        mpirun(2, &["resume", dir.to_str().unwrap(), "--quiet"])
            .output()
            .unwrap(),
        "resume on 2 ranks",
    );
    common::same_tables(&base, &dir);
    // A piece that is not the one the manifest lists is refused, not half-used.
    let piece = damaged.join("checkpoint").join(&pieces[1]);
    let mut bytes = std::fs::read(&piece).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 1;
    std::fs::write(&piece, bytes).unwrap();
    let out = mpirun(2, &["resume", damaged.to_str().unwrap()])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("is not the one checkpoint.bin lists"), "{err}");
}

#[test]
fn a_crack_tracked_run_checkpointed_on_two_ranks_resumes_on_one_process_and_on_three() {
    let _one = one_job();
    // The quickstart at a finer spacing, so that it runs long enough to be stopped; its
    // crack tracker is rank 0's on several ranks and one list per node on one process.
    let case = example("quickstart");
    let sets = ["lattice.spacing=2.5e-4", "solver.end_time=4e-4"];
    let base = fresh("tracked-plain");
    plain(&case, &base, &sets);
    let dir = fresh("tracked-np2");
    interrupt_on_two_ranks(&case, &sets, (&dir, &base), 0.5);
    let on_three = fresh("tracked-np3");
    let st = Command::new("cp")
        .arg("-r")
        .arg(&dir)
        .arg(&on_three)
        .status();
    assert!(st.unwrap().success());
    let resumed = Command::new(bin())
        .args(["resume", dir.to_str().unwrap(), "--quiet"])
        .output()
        .unwrap();
    ok(resumed, "resume on one process");
    common::same_tables(&base, &dir);
    same_summary_and_pictures(&base, &dir);
    ok(
        mpirun(3, &["resume", on_three.to_str().unwrap(), "--quiet"])
            .output()
            .unwrap(),
        "resume on 3 ranks",
    );
    common::same_tables(&base, &on_three);
    same_summary_and_pictures(&base, &on_three);
}

/// `mpirun -np n pdfem run ARGS --out DIR`, which must stop at start with exit code 2;
/// returns what it printed.
fn refused_run(n: usize, args: &[&str]) -> String {
    let dir = fresh("refusals");
    let mut all = vec!["run"];
    all.extend_from_slice(args);
    all.extend(["--out", dir.to_str().unwrap()]);
    let out = mpirun(n, &all).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(out.status.code(), Some(2), "{err}");
    err
}

#[test]
fn too_many_ranks_and_solvers_not_distributed_yet_are_clear_errors() {
    let _one = one_job();
    let err = refused_run(3, &[&example("dlsp_coupled")]);
    assert!(
        err.contains("mpirun -np") && err.contains("use at most 2 ranks"),
        "{err}"
    );
    // A square frame fills less than a third of its lattice's slots: one process relaxes
    // it over its node list, in list order, which the ranks' sums do not follow.
    let frame = "geometry.holes=[{type=\"box\",min=[-0.02,-0.02],max=[0.02,0.02]}]";
    let case = example("hole_plate_stepped");
    let err = refused_run(
        2,
        &[&case, "--set", "solver={type=\"adr\"}", "--set", frame],
    );
    assert!(
        err.contains("geometry.body") && err.contains("run it on one process"),
        "{err}"
    );
    // `check` under mpirun refuses what `run` would, before any long run starts.
    let out = Command::new("mpirun")
        .args([
            "--allow-run-as-root",
            "--oversubscribe",
            "-np",
            "3",
            bin(),
            "check",
        ])
        .arg(example("dlsp_coupled"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("use at most 2 ranks"), "{err}");
    for (case, key) in [
        ("plate_tension", "solver.method"),
        ("hole_plate_implicit", "solver.mode"),
        ("hole_plate_adaptive", "adaptive"),
    ] {
        let err = refused_run(2, &[&example(case)]);
        assert!(
            err.contains(key) && err.contains("not available on 2 ranks"),
            "{case}: {err}"
        );
        // Exactly one report, from rank 0.
        assert_eq!(err.matches("not available on 2 ranks").count(), 1, "{err}");
    }
    // Pencils: 3D explicit runs, each limit named with its way out.
    for (case, want) in [
        ("quickstart", "a pencil split cuts 3D lattices"),
        ("block_tension_3d", "does not run in pencils yet"),
    ] {
        let err = refused_run(2, &[&example(case), "--pencils", "2"]);
        assert!(err.contains(want), "{case}: {err}");
        assert!(err.contains("leave out --pencils"), "{case}: {err}");
        assert_eq!(err.matches(want).count(), 1, "{err}");
    }
}

#[test]
fn a_pre_crack_that_only_another_rank_holds_is_refused_as_on_one_process() {
    let _one = one_job();
    // Every rank of an explicit run builds only its part, rank 0 included. A pre-crack
    // whose bonds reach into the upper FEM grip lies in the last rank's part; a
    // pre-crack outside the body cuts a bond in no part. Both are refused with the
    // one-process message, node and all.
    let bar = example("notched_bar_3d");
    let into_grip = "crack=[{type=\"polygon\",vertices=[[-0.001,-0.001,0.022],[0.0025,-0.001,0.022],[0.0025,0.005,0.022],[-0.001,0.005,0.022]]}]";
    let outside = "crack=[{type=\"polygon\",vertices=[[0.02,0.02,0.012],[0.03,0.02,0.012],[0.03,0.03,0.012],[0.02,0.03,0.012]]}]";
    for (set, said) in [
        (into_grip, "passes through the FEM region"),
        (outside, "cuts no bond"),
    ] {
        let dir = fresh("one-refusal");
        let out = Command::new(bin())
            .args(["run", &bar, "--set", set, "--out", dir.to_str().unwrap()])
            .output()
            .unwrap();
        let one = String::from_utf8_lossy(&out.stderr).to_string();
        assert_eq!(out.status.code(), Some(2), "{one}");
        assert!(one.contains("crack[0]") && one.contains(said), "{one}");
        let first = |t: &str| t.lines().next().unwrap_or_default().to_string();
        for n in [2, 3] {
            let err = refused_run(n, &[&bar, "--set", set]);
            assert_eq!(first(&err), first(&one), "{n} ranks: {err}");
            assert_eq!(
                err.matches(said).count(),
                1,
                "one report, from rank 0: {err}"
            );
        }
    }
}

#[test]
fn a_rank_that_hangs_stops_the_job_with_a_message() {
    let _one = one_job();
    let dir = fresh("hang");
    // `-x` passes the deadline to the ranks; it goes before the program.
    let mut c = Command::new("mpirun");
    c.args([
        "--allow-run-as-root",
        "--oversubscribe",
        "-x",
        "PDFEM_MPI_TIMEOUT",
        "-np",
        "2",
        bin(),
        "run",
        &example("notched_bar_3d"),
        "--out",
        dir.to_str().unwrap(),
        "--quiet",
        "--threads",
        "1",
        "--set",
        "solver.end_time=5e-3",
    ])
    .env("PDFEM_MPI_TIMEOUT", "2")
    .stderr(std::process::Stdio::piped());
    let mut job = c.spawn().unwrap();
    let ranks = rank_pids(&mut job, &dir, 2);
    std::thread::sleep(std::time::Duration::from_millis(1000));
    // A stopped (not killed) rank: the launcher sees nothing wrong, the deadline must.
    assert!(Command::new("kill")
        .args(["-STOP", &ranks[1]])
        .status()
        .unwrap()
        .success());
    let out = job.wait_with_output().unwrap();
    let _ = Command::new("kill").args(["-KILL", &ranks[1]]).status();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("had no answer within 2 s"), "{err}");
}

/// The `key=value` fields of a `pdfem_bench` line.
fn bench_fields(out: &Output) -> std::collections::BTreeMap<String, String> {
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text
        .lines()
        .find(|l| l.starts_with("pdfem_bench"))
        .unwrap_or_else(|| panic!("no pdfem_bench line in {text}"));
    line.split_whitespace()
        .filter_map(|f| f.split_once('='))
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect()
}

/// A distributed bench line `f` against the one-process `whole`: the same field and
/// counts, and node shares that add up to the lattice.
fn same_bench(
    f: &std::collections::BTreeMap<String, String>,
    whole: &std::collections::BTreeMap<String, String>,
    what: &str,
) {
    for key in ["u_crc32", "broken", "points", "bonds_per_point"] {
        assert_eq!(f[key], whole[key], "{what}: {key}");
    }
    let share: f64 = f["rank_node_share"]
        .split('/')
        .map(|x| x.parse::<f64>().unwrap())
        .sum();
    assert!(
        (share - 1.0).abs() < 1e-3,
        "{what}: node shares sum to {share}"
    );
}

#[test]
fn bench_builds_a_part_on_every_rank_and_steps_to_the_same_bits() {
    let _one = one_job();
    let args = [
        "bench", "--dim", "3", "--points", "27000", "--steps", "20", "--repeat", "0",
    ];
    let one = Command::new(bin()).args(args).output().unwrap();
    let whole = bench_fields(&one);
    assert!(
        whole["broken"].parse::<u64>().unwrap() > 0,
        "the bench breaks bonds"
    );
    for n in [2, 3] {
        let out = mpirun(n, &args).output().unwrap();
        let f = bench_fields(&out);
        assert_eq!(f["ranks"], n.to_string());
        // Every rank built and swept only its part; the field and the counts are the
        // one-process ones.
        same_bench(&f, &whole, &format!("{n} ranks"));
        assert_eq!(f["rank_rss_mib"].split('/').count(), n);
    }
}

/// The pencil split (every plane's rows cut too, docs/distributed.md): the bench's 3D
/// block, cracking (a stretch past s0 breaks about a tenth of the bonds), steps to the
/// one-process bits on 2 pencils of one block (1 × 2), on 3 (1 × 3) and on 4 as 2 × 2,
/// so that a rank exchanges with neighbours along both cut axes and across the corner.
#[test]
fn bench_in_pencils_steps_to_the_same_bits_as_one_process() {
    let _one = one_job();
    let args = [
        "bench",
        "--dim",
        "3",
        "--points",
        "27000",
        "--steps",
        "40",
        "--repeat",
        "0",
        "--stretch",
        "1.05",
    ];
    let one = Command::new(bin()).args(args).output().unwrap();
    let whole = bench_fields(&one);
    assert!(
        whole["broken"].parse::<u64>().unwrap() > 10_000,
        "the block cracks"
    );
    for (n, pieces, grid) in [(2, "2", "1x2"), (3, "3", "1x3"), (4, "2", "2x2")] {
        let mut c = mpirun(n, &args);
        c.args(["--pencils", pieces]);
        let out = c.output().unwrap();
        let f = bench_fields(&out);
        assert_eq!(f["pencils"], grid, "{n} ranks");
        same_bench(&f, &whole, &format!("{n} ranks in {grid} pencils"));
    }
    // A pencil split that the ranks do not fit is refused at start, naming the flag.
    let mut c = mpirun(3, &args);
    c.args(["--pencils", "2"]);
    let out = c.output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("--pencils") && err.contains("do not divide 3 ranks"),
        "{err}"
    );
}
