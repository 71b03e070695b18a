//! The `pdfem` command.

use clap::{Parser, Subcommand};
use pdfem::simulation::{self, RunError, RunOptions};
use pdfem::Case;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "pdfem",
    version,
    about = "Bond-based peridynamics coupled to FEM, for brittle fracture"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// What `run` and `resume` share.
#[derive(clap::Args)]
struct RunFlags {
    /// Threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// No progress output.
    #[arg(long)]
    quiet: bool,
    /// Write a checkpoint every N steps, or every N seconds with a trailing `s`
    /// (`--checkpoint-every 600s`); `pdfem resume DIR` continues from it.
    #[arg(long, value_name = "N|Ns")]
    checkpoint_every: Option<String>,
    /// Under mpirun, 3D explicit runs: split in pencils instead of slabs, every
    /// plane's rows cut into this many pieces and the last axis into ranks / pieces
    /// blocks (a divisor of the rank count; 1: slabs). The same bits either way.
    #[arg(long, default_value_t = 1)]
    pencils: usize,
}

#[derive(Subcommand)]
enum Command {
    /// Run a case and write its outputs.
    Run {
        /// The case file (TOML).
        case: PathBuf,
        /// Output folder.
        #[arg(long, default_value = "out")]
        out: PathBuf,
        /// Override a key: --set lattice.spacing=0.002 (repeatable).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        sets: Vec<String>,
        /// Clear the outputs of an earlier run in the output folder first (without it,
        /// such a folder is refused).
        #[arg(long)]
        overwrite: bool,
        #[command(flatten)]
        flags: RunFlags,
    },
    /// Continue an interrupted run from DIR/checkpoint.bin (its case is DIR/case.toml).
    Resume {
        /// The output folder of the interrupted run.
        dir: PathBuf,
        #[command(flatten)]
        flags: RunFlags,
    },
    /// Check a case and print its size, time step and estimated cost, without running.
    Check {
        /// The case file (TOML).
        case: PathBuf,
        /// Override a key (repeatable).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        sets: Vec<String>,
        /// For scripts: stdout is one JSON object, the report or `{"error": MESSAGE}`,
        /// and nothing else is printed but the refusal on stderr.
        #[arg(long)]
        json: bool,
    },
    /// List the shipped example cases.
    Examples {
        /// Folder to look in (default: ./examples, else the repository's examples
        /// beside the binary, as `cargo build` and `cargo install --path .` leave it).
        #[arg(long)]
        dir: Option<PathBuf>,
    },
    /// Time the bond loop (explicit steps) on a square or cubic lattice.
    Bench(BenchArgs),
}

#[derive(clap::Args)]
struct BenchArgs {
    /// 2 or 3.
    #[arg(long, default_value_t = 2)]
    dim: usize,
    /// About this many points.
    #[arg(long, default_value_t = 160_000)]
    points: usize,
    /// Steps.
    #[arg(long, default_value_t = 200)]
    steps: u64,
    /// Threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Timed repetitions after a warm-up; the best is reported, the median beside it.
    #[arg(long, default_value_t = 3)]
    repeat: usize,
    /// Kernel: constant or long-range.
    #[arg(long, default_value = "constant")]
    kernel: String,
    /// Final stretch of the block, in units of the critical stretch: at 0.9 the
    /// bonds at the grips' edges start to break near the end of the run (about 1 %
    /// of them); at 1.05 a crack crosses the block and ~15 % break.
    #[arg(long, default_value_t = 0.9)]
    stretch: f64,
    /// FEM layer on every face, in lattice spacings (0: pure PD): a coupled model
    /// costs an element sweep per FEM node instead of a bond sweep.
    #[arg(long, default_value_t = 0.0)]
    fem_layer: f64,
    /// Formulation: bond-based, or lps (the state-based linear peridynamic solid,
    /// at ν = 0.3).
    #[arg(long, default_value = "bond-based")]
    formulation: String,
    /// Point arrangement: regular (cell centres) or perturbed (each point moved by
    /// up to 0.25 spacings, seed 1, with the moment correction; docs/model.md §1.3).
    #[arg(long, default_value = "regular")]
    arrangement: String,
    /// Bond sweep: auto (the widest this CPU has), avx512, avx2 or portable; a form
    /// the CPU lacks falls back to the widest it has (the `kernel=` field says which
    /// ran), so one machine can time all of its forms.
    #[arg(long, default_value = "auto")]
    isa: String,
    /// The bond loop's arithmetic: f64, or f32 (bond stretch and force in single
    /// precision, sums and time integration in f64; bond-based, regular lattice).
    #[arg(long, default_value = "f64")]
    precision: String,
    /// explicit (bond loop), or a static solve of the paper's example 1 with
    /// `--side` nodes per side: direct, krylov, adr.
    #[arg(long, default_value = "explicit")]
    mode: String,
    /// Nodes per side of the static benchmark plate.
    #[arg(long, default_value_t = 100)]
    side: usize,
    /// Relative residual target of the Krylov and ADR benchmarks.
    #[arg(long, default_value_t = 1e-9)]
    tol: f64,
    /// Under mpirun, 3D: split in pencils instead of slabs, every plane's rows cut
    /// into this many pieces and the last axis into ranks / pieces blocks (a
    /// divisor of the rank count; 1: slabs).
    #[arg(long, default_value_t = 1)]
    pencils: usize,
}

/// The case file with the `--set` overrides merged in, as a library user builds it.
fn load(case: &Path, sets: &[String]) -> Result<Case, String> {
    let mut c = Case::from_file(case).map_err(|e| e.to_string())?;
    c.set_all(sets).map_err(|e| e.to_string())?;
    Ok(c)
}

fn checkpointing(s: Option<&str>) -> Result<Option<pdfem::simulation::Checkpointing>, String> {
    use pdfem::simulation::Checkpointing;
    let Some(s) = s else { return Ok(None) };
    let bad =
        || format!("--checkpoint-every: `{s}` is neither a step count (500) nor seconds (600s)");
    if let Some(sec) = s.strip_suffix('s') {
        let t: f64 = sec.parse().map_err(|_| bad())?;
        (t > 0.0)
            .then_some(Some(Checkpointing::Seconds(t)))
            .ok_or_else(bad)
    } else {
        let n: u64 = s.parse().map_err(|_| bad())?;
        (n > 0)
            .then_some(Some(Checkpointing::Steps(n)))
            .ok_or_else(bad)
    }
}

/// The exit code of a run's outcome: 0 done, 2 bad input, 3 unstable or unwritable, 4
/// a relaxation that did not converge, 128 + the signal's number interrupted (130 for
/// Ctrl-C).
fn exit_code(outcome: &Result<pdfem::RunResult, RunError>) -> ExitCode {
    match outcome {
        Ok(_) => ExitCode::SUCCESS,
        Err(RunError::Input(_) | RunError::Checkpoint(_)) => ExitCode::from(2),
        Err(RunError::Interrupted(..) | RunError::Stopped(_) | RunError::StoppedKept(..)) => {
            ExitCode::from(pdfem::signal::interrupted_exit_code())
        }
        Err(RunError::NotConverged(..)) => ExitCode::from(simulation::NOT_CONVERGED_EXIT_CODE),
        Err(_) => ExitCode::from(3),
    }
}

/// Runs through the library's front door ([`Case::run_with`]) and reports: rank 0 for
/// the job, the other ranks only share its exit code.
fn execute(c: &Case, opts: RunOptions) -> ExitCode {
    let out = opts.out.clone();
    let outcome = c.run_with(opts);
    if !is_root() {
        return exit_code(&outcome);
    }
    match &outcome {
        Ok(_) => {
            // A closed stdout (SIGPIPE is ignored during runs) must not turn a finished
            // run into a panic.
            use std::io::Write;
            let _ = writeln!(std::io::stdout(), "outputs written to {}", out.display());
        }
        Err(e @ RunError::Input(_)) => {
            pdfem::progress::line(format_args!("error in {}: {e}", c.label()))
        }
        Err(e) => pdfem::progress::line(format_args!("{e}")),
    }
    exit_code(&outcome)
}

/// Whether this process prints for the job: a plain process, or rank 0 under mpirun.
fn is_root() -> bool {
    pdfem::distributed::world().is_none_or(|(rank, _)| rank == 0)
}

/// The options `run` and `resume` share; the command line reads the files, not the
/// returned fields.
fn run_options(out: PathBuf, flags: &RunFlags) -> Result<RunOptions, String> {
    threads(flags.threads)?;
    if flags.pencils > 1 && pdfem::distributed::world().is_none_or(|(_, n)| n == 1) {
        pdfem::progress::line(format_args!("pdfem: --pencils splits a run across mpirun ranks; one process sweeps the whole lattice"));
    }
    Ok(RunOptions {
        out,
        quiet: flags.quiet,
        checkpoint: checkpointing(flags.checkpoint_every.as_deref())?,
        pencils: flags.pencils,
        files_only: true,
        ..Default::default()
    })
}

fn run(case: &Path, sets: &[String], out: PathBuf, overwrite: bool, flags: &RunFlags) -> ExitCode {
    let prepared = run_options(out, flags).and_then(|o| Ok((load(case, sets)?, o)));
    match prepared {
        Ok((c, opts)) => execute(&c, RunOptions { overwrite, ..opts }),
        Err(e) => {
            pdfem::progress::line(format_args!("{e}"));
            ExitCode::from(2)
        }
    }
}

fn resume(dir: PathBuf, flags: &RunFlags) -> ExitCode {
    let case = dir.join("case.toml");
    let prepared = run_options(dir.clone(), flags).and_then(|o| {
        let c =
            load(&case, &[]).map_err(|e| format!("cannot resume from {}: {e}", dir.display()))?;
        Ok((c, o))
    });
    match prepared {
        Ok((c, opts)) => execute(
            &c,
            RunOptions {
                resume: true,
                ..opts
            },
        ),
        Err(e) => {
            pdfem::progress::line(format_args!("{e}"));
            ExitCode::from(2)
        }
    }
}

fn check(case: &Path, sets: &[String], json: bool) -> ExitCode {
    let refuse = |message: String| {
        eprintln!("{message}");
        if json && is_root() {
            println!("{}", serde_json::json!({ "error": message }));
        }
        ExitCode::from(2)
    };
    let c = match load(case, sets) {
        Ok(c) => c,
        Err(e) => return refuse(e.to_string()),
    };
    let outcome = c.check();
    if !is_root() {
        return ExitCode::from(if outcome.is_ok() { 0 } else { 2 });
    }
    match outcome {
        Ok(j) => {
            // stdout is the report alone, so that it can be piped into a JSON parser.
            if !json {
                eprintln!("{}: ok", case.display());
            }
            print!("{}", j.to_json_text());
            ExitCode::SUCCESS
        }
        Err(e) => refuse(format!("error in {}: {e}", case.display())),
    }
}

fn examples(dir: Option<PathBuf>) -> ExitCode {
    let dir = dir.unwrap_or_else(examples_dir);
    let mut files: Vec<PathBuf> = match std::fs::read_dir(&dir) {
        Ok(r) => r
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "toml"))
            .collect(),
        Err(e) => {
            eprintln!("cannot list {}: {e}", dir.display());
            return ExitCode::from(2);
        }
    };
    files.sort();
    for f in files {
        let line = Case::from_file(&f)
            .map(|c| c.spec().description.clone())
            .unwrap_or_else(|e| format!("(unreadable: {e})"));
        println!("{:<28} {}", f.display(), line);
    }
    ExitCode::SUCCESS
}

/// Sets the thread count; 0 is refused (rayon would read it as "all cores", which is
/// not what a user who typed 0 meant).
fn threads(n: Option<usize>) -> Result<(), String> {
    match n {
        Some(0) => Err("--threads: must be at least 1 (leave it out to use all cores)".into()),
        Some(n) if n > pdfem::simulation::max_threads() => Err(format!(
            "--threads: {n} is more than {} (4 per core of this machine); more threads than cores only slow a run down (leave it out to use all cores)",
            pdfem::simulation::max_threads()
        )),
        Some(n) => {
            let _ = rayon::ThreadPoolBuilder::new()
                .num_threads(n)
                .build_global();
            Ok(())
        }
        None => Ok(()),
    }
}

/// The examples folder: `./examples` when run from the repository, else the one the
/// binary was built from (its path is compiled in), so the list works from anywhere.
fn examples_dir() -> PathBuf {
    let here = PathBuf::from("examples");
    if here.is_dir() {
        return here;
    }
    Path::new(env!("CARGO_MANIFEST_DIR")).join("examples")
}

fn main() -> ExitCode {
    // Under mpirun (built with `--features mpi`): MPI stays open until main returns.
    #[cfg(feature = "mpi")]
    let _mpi = pdfem::mpi::start();
    pdfem::signal::cli_dispositions();
    pdfem::memory::keep_large_arrays_lazy();
    match Cli::parse().command {
        Command::Run {
            case,
            out,
            sets,
            overwrite,
            flags,
        } => {
            pdfem::signal::ignore_broken_pipes();
            run(&case, &sets, out, overwrite, &flags)
        }
        Command::Resume { dir, flags } => {
            pdfem::signal::ignore_broken_pipes();
            resume(dir, &flags)
        }
        Command::Check { case, sets, json } => check(&case, &sets, json),
        Command::Examples { dir } => examples(dir),
        Command::Bench(args) => match threads(args.threads) {
            Ok(()) => bench(&args),
            Err(e) => {
                eprintln!("{e}");
                ExitCode::from(2)
            }
        },
    }
}

/// `pdfem bench`: one line of `key=value` figures on stdout.
fn bench(a: &BenchArgs) -> ExitCode {
    if a.mode != "explicit" {
        return match pdfem::bench::statics(&a.mode, a.side, a.tol) {
            Ok(r) => {
                println!(
                    "pdfem_bench mode={} side={} unknowns={} iterations={} threads={} wall_s={:.3} relative_residual={:.2e} max_rel_error_x={:.2e} peak_rss_mib={:.1} cpu={} kernel={}",
                    a.mode, r.side, r.unknowns, r.iterations, rayon::current_num_threads(), r.wall_s, r.relative_residual, r.max_rel_error_x, r.peak_rss_mib, pdfem::numeric::simd::cpu(), pdfem::numeric::simd::Isa::detected().name()
                );
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("{e}");
                ExitCode::from(2)
            }
        };
    }
    let spec = match bench_spec(a) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("{e}");
            return ExitCode::from(2);
        }
    };
    let r = match pdfem::bench::explicit(&spec) {
        Ok(r) => r,
        Err(e) => {
            // Every rank finds the same refusal; rank 0 says it.
            if is_root() {
                eprintln!("error in pdfem bench: {e}");
            }
            return ExitCode::from(2);
        }
    };
    if is_root() {
        println!(
            "pdfem_bench dim={} formulation={} arrangement={} precision={} points={} bonds_per_point={:.2} steps={} threads={} wall_s={:.3} bond_evals_per_s={:.4e} median_bond_evals_per_s={:.4e} peak_rss_mib={:.1} bytes_per_point={:.0} broken={} fem_nodes={} u_crc32={:08x} cpu={} kernel={}{}",
            a.dim, spec.formulation.name(), spec.arrangement.name(), spec.precision.name(), r.points, r.bonds_per_point, r.steps, r.threads, r.wall_s, r.bond_evals_per_s, r.median_bond_evals_per_s, r.peak_rss_mib, r.peak_rss_mib * 1048576.0 / r.points as f64, r.broken, r.fem_nodes, r.u_crc32, pdfem::numeric::simd::cpu(), r.kernel.name(), rank_figures(&r)
        );
    }
    ExitCode::SUCCESS
}

/// The explicit benchmark's lattice and loop from the flags, or why they are refused.
fn bench_spec(a: &BenchArgs) -> Result<pdfem::bench::BenchSpec, String> {
    use pdfem::material::{Formulation, Kernel};
    let kernel = match a.kernel.as_str() {
        "constant" => Kernel::Constant,
        "long-range" => Kernel::LongRange,
        k => return Err(format!("unknown kernel `{k}`: use constant or long-range")),
    };
    let dim = a.dim;
    let formulation = match a.formulation.as_str() {
        "bond-based" => Formulation::BondBased,
        "lps" if dim >= 2 => Formulation::Lps,
        f => {
            return Err(format!(
                "unknown formulation `{f}` for --dim {dim}: use bond-based, or lps in 2D and 3D"
            ))
        }
    };
    if !(1..=3).contains(&dim) {
        return Err("--dim must be 1, 2 or 3".into());
    }
    // A block needs an interior between its two grips, each a horizon (3 spacings) thick.
    const MIN_POINTS: usize = 1000;
    if a.points < MIN_POINTS {
        return Err(format!(
            "--points: {} is too few for the benchmark block (its grips alone are 6 layers); give at least {MIN_POINTS}",
            a.points
        ));
    }
    if a.steps == 0 {
        return Err("--steps: must be at least 1".into());
    }
    let arrangement = match a.arrangement.as_str() {
        "regular" => pdfem::lattice::Arrangement::Regular,
        "perturbed" => pdfem::lattice::Arrangement::Perturbed {
            amplitude: pdfem::lattice::arrangement::DEFAULT_PERTURBATION,
            seed: 1,
        },
        other => {
            return Err(format!(
                "--arrangement: unknown `{other}`: use regular or perturbed"
            ))
        }
    };
    let isa = match a.isa.as_str() {
        "auto" => None,
        "avx512" => Some(pdfem::numeric::simd::Isa::Avx512),
        "avx2" => Some(pdfem::numeric::simd::Isa::Avx2),
        "portable" => Some(pdfem::numeric::simd::Isa::Portable),
        other => {
            return Err(format!(
                "--isa: unknown `{other}`: use auto, avx512, avx2 or portable"
            ))
        }
    };
    let precision = match a.precision.as_str() {
        "f64" => pdfem::pd::force::Precision::F64,
        "f32" => pdfem::pd::force::Precision::F32,
        other => return Err(format!("--precision: unknown `{other}`: use f64 or f32")),
    };
    if !(a.stretch.is_finite() && a.stretch > 0.0) {
        return Err(format!(
            "--stretch: must be a positive number (units of the critical stretch), got {}",
            a.stretch
        ));
    }
    if !(a.fem_layer.is_finite() && a.fem_layer >= 0.0) {
        return Err(format!(
            "--fem-layer: must be 0 or a positive number of spacings, got {}",
            a.fem_layer
        ));
    }
    if a.pencils > 1 && pdfem::distributed::world().is_none_or(|(_, n)| n == 1) {
        eprintln!("pdfem bench: --pencils splits a run across mpirun ranks; one process sweeps the whole lattice");
    }
    if pdfem::distributed::world().is_some_and(|(_, n)| n > 1)
        && (formulation == Formulation::Lps || dim == 1)
    {
        return Err(
            "--formulation lps and --dim 1 run on one process only (without mpirun)".into(),
        );
    }
    Ok(pdfem::bench::BenchSpec {
        dim,
        points: a.points,
        steps: a.steps,
        kernel,
        repeat: a.repeat,
        stretch: a.stretch,
        fem_layer: a.fem_layer,
        formulation,
        pencils: a.pencils,
        arrangement,
        isa,
        precision,
    })
}

/// The benchmark line's figures of a run over several ranks (` ranks=1` on one).
fn rank_figures(r: &pdfem::bench::BenchResult) -> String {
    if r.ranks <= 1 {
        return " ranks=1".to_string();
    }
    let list = |v: &[f64], p: usize| {
        v.iter()
            .map(|x| format!("{x:.p$}"))
            .collect::<Vec<_>>()
            .join("/")
    };
    format!(
        " ranks={}{} halo_bytes_per_step={} exchange_s={:.3} max_rank_rss_mib={:.1} rank_rss_mib={} rank_node_share={} rank_halo_share={}",
        r.ranks,
        match r.pencils {
            Some((blocks, pieces)) => format!(" pencils={blocks}x{pieces}"),
            None => String::new(),
        },
        r.halo_bytes_per_step,
        r.exchange_s,
        r.max_rank_rss_mib,
        list(&r.rank_rss_mib, 1),
        list(&r.rank_node_share, 4),
        list(&r.rank_halo_share, 4)
    )
}
