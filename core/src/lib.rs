//! # pdfem-core: the engine of pdfem
//!
//! Users link the crate `pdfem`, which re-exports this one whole (and adds the MPI
//! layer with its `mpi` feature); the examples below name it so.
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
//! # extern crate pdfem_core as pdfem;
//! let case = pdfem::Case::from_file("examples/quickstart.toml")?;
//! let result = case.run("out/quickstart")?;
//! let damaged = result.nodes.damage.iter().filter(|&&d| d > 0.0).count();
//! println!("{damaged} damaged nodes, {} bonds broken", result.summary.broken_bonds);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

// Every public item says what it is, with its units.
#![warn(missing_docs)]
// Loops over the D components of a vector index several arrays at once; an index is
// clearer there than zipped iterators.
#![allow(clippy::needless_range_loop)]
// `!(x > 0.0)` is meant: it also rejects NaN, which `x <= 0.0` would let through.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod bc;
pub mod coupling;
pub mod distributed;
pub mod error;
pub mod fem;
pub mod geometry;
pub mod lattice;
pub mod material;
pub mod memory;
pub mod mesh;
pub mod numeric;
pub mod observe;
pub mod pd;
pub mod quadrature;
pub mod solver;

pub use api::{resume, run, Case};
pub use error::InputError;
pub use simulation::{NodeFields, RunError, RunOptions, RunResult};
pub mod api;
pub mod bench;
pub mod case;
pub mod io;
pub mod plot;
pub mod progress;
pub mod signal;
pub mod simulation;
