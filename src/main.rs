//! The `pdfem` command.

use clap::{Parser, Subcommand};
use pdfem::case::CaseSpec;
use pdfem::simulation::{self, RunError, RunOptions};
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
        /// Clear the outputs of an earlier run in the output folder first (without it,
        /// such a folder is refused).
        #[arg(long)]
        overwrite: bool,
        /// Under mpirun, 3D explicit runs: split in pencils instead of slabs, every
        /// plane's rows cut into this many pieces and the last axis into ranks / pieces
        /// blocks (a divisor of the rank count; 1: slabs). The same bits either way.
        #[arg(long, default_value_t = 1)]
        pencils: usize,
    },
    /// Continue an interrupted run from DIR/checkpoint.bin (its case is DIR/case.toml).
    Resume {
        /// The output folder of the interrupted run.
        dir: PathBuf,
        /// Threads (default: all cores).
        #[arg(long)]
        threads: Option<usize>,
        /// No progress output.
        #[arg(long)]
        quiet: bool,
        /// Checkpoint interval for the rest of the run (N steps or Ns seconds).
        #[arg(long, value_name = "N|Ns")]
        checkpoint_every: Option<String>,
        /// Under mpirun, 3D explicit runs: split in pencils instead of slabs, every
        /// plane's rows cut into this many pieces and the last axis into ranks / pieces
        /// blocks (a divisor of the rank count; 1: slabs). The same bits either way.
        #[arg(long, default_value_t = 1)]
        pencils: usize,
    },
    /// Check a case and print its size, time step and estimated cost, without running.
    Check {
        /// The case file (TOML).
        case: PathBuf,
        /// Override a key (repeatable).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        sets: Vec<String>,
    },
    /// List the shipped example cases.
    Examples {
        /// Folder to look in (default: ./examples, else the repository's examples
        /// beside the binary, as `cargo build` and `cargo install --path .` leave it).
        #[arg(long)]
        dir: Option<PathBuf>,
    },
    /// Time the bond loop (explicit steps) on a square or cubic lattice.
    Bench {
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
    },
}

fn load(case: &Path, sets: &[String]) -> Result<CaseSpec, String> {
    load_text(case, sets).map(|(c, _)| c)
}

/// The case and the text it was read from (overrides merged in).
fn load_text(case: &Path, sets: &[String]) -> Result<(CaseSpec, String), String> {
    let (c, text) = CaseSpec::read(case).map_err(|e| e.to_string())?;
    if sets.is_empty() {
        Ok((c, text))
    } else {
        pdfem::case::apply_overrides_text(&text, &case.display().to_string(), sets)
            .map_err(|e| e.to_string())
    }
}

/// The case, its text (overrides merged) and the checkpoint interval of a run.
#[allow(clippy::type_complexity)]
fn prepare(
    case: &Path,
    sets: &[String],
    every: Option<&str>,
) -> Result<(CaseSpec, String, Option<pdfem::simulation::Checkpointing>), String> {
    let (c, text) = load_text(case, sets)?;
    Ok((c, text, checkpointing(every)?))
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

/// Runs and maps the outcome to an exit code: 0 done, 2 bad input, 3 unstable or
/// unwritable, 4 a relaxation that did not converge, 130 interrupted.
fn execute(c: &CaseSpec, opts: &RunOptions, case_label: &str) -> ExitCode {
    pdfem::signal::install();
    let outcome = simulation::run(c, opts);
    if pdfem::distributed::world().is_some_and(|(rank, _)| rank > 0) {
        // Rank 0 reports for the job; the others only share its exit code.
        return match outcome {
            Ok(_) => ExitCode::SUCCESS,
            Err(RunError::Input(_) | RunError::Checkpoint(_)) => ExitCode::from(2),
            Err(RunError::Interrupted(..) | RunError::Stopped(_)) => {
                ExitCode::from(pdfem::signal::INTERRUPTED_EXIT_CODE)
            }
            Err(RunError::NotConverged(..)) => ExitCode::from(simulation::NOT_CONVERGED_EXIT_CODE),
            Err(_) => ExitCode::from(3),
        };
    }
    match outcome {
        Ok(_) => {
            println!("outputs written to {}", opts.out.display());
            ExitCode::SUCCESS
        }
        Err(e @ RunError::Input(_)) => {
            eprintln!("error in {case_label}: {e}");
            ExitCode::from(2)
        }
        Err(e @ RunError::Interrupted(..)) => {
            eprintln!("{e}");
            ExitCode::from(pdfem::signal::INTERRUPTED_EXIT_CODE)
        }
        Err(e @ RunError::NotConverged(..)) => {
            eprintln!("{e}");
            ExitCode::from(simulation::NOT_CONVERGED_EXIT_CODE)
        }
        Err(e @ RunError::Stopped(_)) => {
            eprintln!("{e}");
            ExitCode::from(pdfem::signal::INTERRUPTED_EXIT_CODE)
        }
        Err(e @ RunError::Checkpoint(_)) => {
            eprintln!("{e}");
            ExitCode::from(2)
        }
        Err(e) => {
            eprintln!("{e}");
            ExitCode::from(3)
        }
    }
}

/// Sets the thread count; 0 is refused (rayon would read it as "all cores", which is
/// not what a user who typed 0 meant).
fn threads(n: Option<usize>) -> Result<(), String> {
    match n {
        Some(0) => Err("--threads: must be at least 1 (leave it out to use all cores)".into()),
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
    let cli = Cli::parse();
    match cli.command {
        Command::Run {
            case,
            out,
            sets,
            threads: t,
            quiet,
            checkpoint_every,
            overwrite,
            pencils,
        } => {
            if let Err(e) = threads(t) {
                eprintln!("{e}");
                return ExitCode::from(2);
            }
            split_in_pencils("run", pencils);
            let (c, text, checkpoint) = match prepare(&case, &sets, checkpoint_every.as_deref()) {
                Ok(p) => p,
                Err(e) => {
                    eprintln!("{e}");
                    return ExitCode::from(2);
                }
            };
            let opts = RunOptions {
                out,
                quiet,
                checkpoint,
                case_text: text,
                resume: false,
                stop_after: None,
                overwrite,
                threads: None,
                // The command line reads the files, not the returned fields.
                files_only: true,
            };
            execute(&c, &opts, &case.display().to_string())
        }
        Command::Resume {
            dir,
            threads: t,
            quiet,
            checkpoint_every,
            pencils,
        } => {
            if let Err(e) = threads(t) {
                eprintln!("{e}");
                return ExitCode::from(2);
            }
            split_in_pencils("resume", pencils);
            let case_path = dir.join("case.toml");
            let (c, text, checkpoint) = match prepare(&case_path, &[], checkpoint_every.as_deref())
            {
                Ok(p) => p,
                Err(e) => {
                    eprintln!("cannot resume from {}: {e}", dir.display());
                    return ExitCode::from(2);
                }
            };
            let opts = RunOptions {
                out: dir,
                quiet,
                checkpoint,
                case_text: text,
                resume: true,
                stop_after: None,
                overwrite: false,
                threads: None,
                // The command line reads the files, not the returned fields.
                files_only: true,
            };
            execute(&c, &opts, &case_path.display().to_string())
        }
        Command::Check { case, sets } => {
            let c = match load(&case, &sets) {
                Ok(c) => c,
                Err(e) => {
                    eprintln!("{e}");
                    return ExitCode::from(2);
                }
            };
            let outcome = simulation::check(&c);
            if pdfem::distributed::world().is_some_and(|(rank, _)| rank > 0) {
                // Rank 0 reports for the job.
                return ExitCode::from(if outcome.is_ok() { 0 } else { 2 });
            }
            match outcome {
                Ok(j) => {
                    println!("{}: ok", case.display());
                    print!("{}", j.to_json_text());
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("error in {}: {e}", case.display());
                    ExitCode::from(2)
                }
            }
        }
        Command::Examples { dir } => {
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
                let line = CaseSpec::read(&f)
                    .map(|(c, _)| c.description)
                    .unwrap_or_else(|e| format!("(unreadable: {e})"));
                println!("{:<28} {}", f.display(), line);
            }
            ExitCode::SUCCESS
        }
        Command::Bench {
            dim,
            points,
            steps,
            threads: t,
            repeat,
            kernel,
            stretch,
            fem_layer,
            mode,
            side,
            tol,
            formulation,
            pencils,
        } => {
            if let Err(e) = threads(t) {
                eprintln!("{e}");
                return ExitCode::from(2);
            }
            if mode != "explicit" {
                return match pdfem::bench::statics(&mode, side, tol) {
                    Ok(r) => {
                        println!(
                            "pdfem_bench mode={mode} side={} unknowns={} iterations={} threads={} wall_s={:.3} relative_residual={:.2e} max_rel_error_x={:.2e} peak_rss_mib={:.1}",
                            r.side, r.unknowns, r.iterations, rayon::current_num_threads(), r.wall_s, r.relative_residual, r.max_rel_error_x, r.peak_rss_mib
                        );
                        ExitCode::SUCCESS
                    }
                    Err(e) => {
                        eprintln!("{e}");
                        ExitCode::from(2)
                    }
                };
            }
            let kernel = match kernel.as_str() {
                "constant" => pdfem::material::Kernel::Constant,
                "long-range" => pdfem::material::Kernel::LongRange,
                k => {
                    eprintln!("unknown kernel `{k}`: use constant or long-range");
                    return ExitCode::from(2);
                }
            };
            let formulation = match formulation.as_str() {
                "bond-based" => pdfem::material::Formulation::BondBased,
                "lps" if dim >= 2 => pdfem::material::Formulation::Lps,
                f => {
                    eprintln!("unknown formulation `{f}` for --dim {dim}: use bond-based, or lps in 2D and 3D");
                    return ExitCode::from(2);
                }
            };
            if !(1..=3).contains(&dim) {
                eprintln!("--dim must be 1, 2 or 3");
                return ExitCode::from(2);
            }
            split_in_pencils("bench", pencils);
            if pdfem::distributed::world().is_some_and(|(_, n)| n > 1)
                && (formulation == pdfem::material::Formulation::Lps || dim == 1)
            {
                eprintln!("--formulation lps and --dim 1 run on one process only (without mpirun)");
                return ExitCode::from(2);
            }
            let r = pdfem::bench::explicit(&pdfem::bench::BenchSpec {
                dim,
                points,
                steps,
                kernel,
                repeat,
                stretch,
                fem_layer,
                formulation,
                pencils,
            });
            let r = match r {
                Ok(r) => r,
                Err(e) => {
                    // Every rank finds the same refusal; rank 0 says it.
                    if pdfem::distributed::world().is_none_or(|(rank, _)| rank == 0) {
                        eprintln!("error in pdfem bench: {e}");
                    }
                    return ExitCode::from(2);
                }
            };
            if pdfem::distributed::world().is_some_and(|(rank, _)| rank > 0) {
                return ExitCode::SUCCESS; // rank 0 prints the job's line
            }
            let ranks = if r.ranks > 1 {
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
            } else {
                " ranks=1".to_string()
            };
            println!(
                "pdfem_bench dim={dim} formulation={} points={} bonds_per_point={:.2} steps={} threads={} wall_s={:.3} bond_evals_per_s={:.4e} median_bond_evals_per_s={:.4e} peak_rss_mib={:.1} broken={} fem_nodes={} u_crc32={:08x}{ranks}",
                formulation.name(), r.points, r.bonds_per_point, r.steps, r.threads, r.wall_s, r.bond_evals_per_s, r.median_bond_evals_per_s, r.peak_rss_mib, r.broken, r.fem_nodes, r.u_crc32
            );
            ExitCode::SUCCESS
        }
    }
}

/// Records `--pencils` for the run; one process has no split to make, and says so.
fn split_in_pencils(command: &str, pencils: usize) {
    if pencils > 1 && pdfem::distributed::world().is_none_or(|(_, n)| n == 1) {
        eprintln!("pdfem {command}: --pencils splits a run across mpirun ranks; one process sweeps the whole lattice");
    }
    pdfem::distributed::set_pencils(pencils);
}
