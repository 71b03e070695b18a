//! No code: this crate only pins the features its dependencies are built with, so that
//! the plain, Python and MPI builds of pdfem share compiled crates (see Cargo.toml).
