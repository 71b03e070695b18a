//! The integration tests, one module per concept, built as one test binary: sixteen
//! binaries each linking and monomorphising the whole library cost CI minutes.
//! Run one module with `cargo test --release --test suite adaptive::`.

mod common;

mod adaptive;
mod cli;
mod coupling;
mod dynamics;
mod engine;
mod faults;
mod fracture;
mod fracture_energy;
mod fuzz;
mod implicit;
mod irregular;
mod kernel;
mod lps;
mod lps_kernel;
mod mesh;
mod parts;
mod precision;
mod reactions;
mod reliability;
mod stl;
