//! # pdfem
//!
//! Bond-based peridynamics (PD) coupled to the finite element method (FEM) on one
//! uniform lattice, for brittle fracture. The physics is `docs/model.md` in the
//! repository; the modules follow the data flow:
//!
//! case → [`geometry`] and [`lattice`] → [`pd`] bonds and [`fem`] elements →
//! [`coupling`] model → [`solver`] → [`observe`] → [`io`].
//!
//! Units are SI throughout. The lattice is cell-centred (see [`lattice`]).
//!
//! To use pdfem as a library, start from [`Case`]: read a case file, change keys as
//! `--set` does, [`Case::check`] it and [`Case::run`] it; the [`RunResult`] holds the
//! summary, the history table and the final node fields as numbers.
//!
//! ```no_run
//! let case = pdfem::Case::from_file("examples/quickstart.toml")?;
//! let result = case.run("out/quickstart")?;
//! let damaged = result.nodes.damage.iter().filter(|&&d| d > 0.0).count();
//! println!("{damaged} damaged nodes, {} bonds broken", result.summary.broken_bonds);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! The engine is the crate `pdfem-core` (folder `core/`), re-exported here whole. This
//! crate adds the message layer of distributed runs with the cargo feature `mpi`
//! ([`mpi`]): keeping it out of the engine means that building with and without MPI
//! compiles the engine once.

#![warn(missing_docs)]

pub use pdfem_core::*;

#[cfg(feature = "mpi")]
pub mod mpi;
