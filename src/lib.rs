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

// Loops over the D components of a vector index several arrays at once; an index is
// clearer there than zipped iterators.
#![allow(clippy::needless_range_loop)]
// `!(x > 0.0)` is meant: it also rejects NaN, which `x <= 0.0` would let through.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod bc;
pub mod coupling;
pub mod error;
pub mod fem;
pub mod geometry;
pub mod lattice;
pub mod material;
pub mod observe;
pub mod pd;
pub mod quadrature;
pub mod solver;

pub use error::InputError;
pub mod bench;
pub mod case;
pub mod io;
pub mod plot;
pub mod progress;
pub mod signal;
pub mod simulation;
