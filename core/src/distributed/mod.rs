//! Distributed runs: one case split across processes (MPI ranks) in slabs of the
//! lattice, with the same bits as one process.
//!
//! The unit of the split is the bond sweep's slab (crate::pd::force): whole groups of
//! lattice rows along the last axis, at least one bond reach thick. Rank `r` owns a
//! contiguous run of slabs; every step it
//!
//! 1. moves its own nodes (the kicks and the drift of velocity Verlet),
//! 2. exchanges displacements with its two neighbours: it receives the end of the
//!    previous rank's last slab (the groups whose bonds reach into its own first slab)
//!    and one reach of the next rank's first slab,
//! 3. sweeps its own slabs' bonds and, again, those end groups of the previous slab,
//!    and its own rows' elements.
//!
//! Step 3 is why the result does not depend on the rank count: a node's force is the
//! sum of its bond forces in the order the one-process sweep adds them, and that order
//! takes the previous slab's contributions before or after the node's own slab's (the
//! sweep's even/odd phases). Receiving those contributions as one partial sum would
//! round differently; sweeping them again costs one reach of bonds per rank and step.
//! A bond on a rank boundary is evaluated by both ranks from the same displacements,
//! so both break it in the same step without a message.
//!
//! Global quantities do not depend on the split: the sums over every node (the work
//! meters' powers, the kinetic, bond and fracture energies) are summed per lattice row
//! and the row totals added exactly ([`crate::numeric::ExactSum`]), on one process or many; the
//! prescribed and loaded components' values are assembled by an exact sum (each entry
//! comes from one rank, the others add zeros). History rows, `final.csv`, snapshots and
//! checkpoints are measured or written per rank (crate::simulation::measure); the
//! single solves that gather do so on rank 0 (docs/distributed.md gives the costs).
//!
//! A 3D lattice can also be split in pencils ([`Decomposition::pencils_of_kinds`]):
//! blocks of slabs along the last axis, each plane's rows cut along the second axis.
//!
//! The messages themselves go through a [`Transport`], which the `pdfem` binary built
//! with its `mpi` cargo feature installs at start when launched by `mpirun`
//! (`pdfem::mpi`). Without one, [`world`] is `None`, every operation in [`ops`] is
//! local, and every run is one process.

mod decomposition;
mod part;
mod reductions;
mod transport;

pub use decomposition::{square_divisor, y_reach, Decomposition, Peer, PencilCuts};
pub use part::Part;
pub use reductions::{
    chunk_sums, chunk_tree_fits, own_rows, range_chunk_sums, reduce_exact, row_exact_sums, row_sum,
    row_totals_exact,
};
pub use transport::{install, ops, world, Transport};

use crate::error::InputError;

/// What a split run cannot hold yet, refused at start naming the key and the way out:
/// FEM→PD switching (`adaptive`), graded FEM (`graded`), the LPS formulation (`lps`).
/// The one guard of the part build (crate::coupling::Model::build_part) and of the run
/// driver's check, so the two say the same.
pub fn unsupported(adaptive: bool, graded: bool, lps: bool, ranks: usize) -> Option<InputError> {
    let refuse = |key: &str, what: &str, fix: &str| {
        Some(InputError::new(
            key,
            format!("{what} is not available on {ranks} ranks yet"),
            fix,
        ))
    };
    if adaptive {
        return refuse(
            "adaptive",
            "FEM→PD switching",
            "run adaptive cases on one process (without mpirun)",
        );
    }
    if lps {
        return refuse(
            "model.formulation",
            "the LPS (state-based) formulation",
            "run LPS cases on one process, or use formulation = \"bond\"",
        );
    }
    if graded {
        return refuse(
            "fem.coarsen",
            "graded FEM",
            "leave out coarsen, or run on one process",
        );
    }
    None
}
