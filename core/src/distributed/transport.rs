//! The message layer: a [`Transport`] installed once per process, and the collective
//! operations ([`ops`]) the engine calls, local when there is none.

use super::Part;
use std::ops::Range;
use std::sync::OnceLock;

/// The message layer of a distributed run: the collective operations of [`ops`] on
/// more than one process. Implemented on MPI by `pdfem::mpi` (cargo feature `mpi` of the
/// `pdfem` package); every wait has a deadline there, so that a rank that died or hangs
/// stops the job with a message instead of leaving the others waiting.
///
/// Implementations are called from one thread at a time, never from inside a parallel
/// loop. Each method's contract is that of the function of the same name in [`ops`].
pub trait Transport: Send + Sync {
    /// `(rank, ranks)` of this process.
    fn world(&self) -> (usize, usize);
    /// Whether every rank reports `ok`.
    fn agree(&self, ok: bool) -> bool;
    /// Element-wise sum over the ranks, in place.
    fn all_sum(&self, buf: &mut [f64]);
    /// Element-wise maximum over the ranks, in place.
    fn all_max(&self, buf: &mut [f64]);
    /// Every rank's `local`, concatenated in rank order, on every rank.
    fn gather_vec(&self, local: &[f64], counts: &[usize]) -> Vec<f64>;
    /// Every rank's `local`, concatenated in rank order, on rank 0 only.
    fn gather_root(&self, local: &[f64], counts: &[usize]) -> Vec<f64>;
    /// The halo exchange of `planes` (per-slot arrays).
    fn exchange(&self, part: &Part, planes: &mut [&mut [f64]]);
    /// The halo exchange of a vector split by rows.
    fn share_rows(
        &self,
        part: &Part,
        v: &mut [f64],
        own: &[Range<usize>],
        readable: &[Range<usize>],
    );
    /// Gathers every rank's owned part of `planes` on rank 0.
    fn gather_f64(&self, part: &Part, planes: &mut [&mut [f64]]);
    /// Gathers every rank's owned part of `planes` on rank 0.
    fn gather_u64(&self, part: &Part, planes: &mut [&mut [u64]]);
    /// Sends `up` to the previous rank; returns the `n` values the next rank sent.
    fn pass_down(&self, part: &Part, up: &[f64], n: usize) -> Vec<f64>;
    /// Seconds spent in halo exchanges since the last call (s).
    fn take_exchange_seconds(&self) -> f64;
}

static TRANSPORT: OnceLock<Box<dyn Transport>> = OnceLock::new();

/// Installs the message layer, once per process, before any run starts; a second call
/// is refused (returns false) and changes nothing.
pub fn install(transport: Box<dyn Transport>) -> bool {
    TRANSPORT.set(transport).is_ok()
}

fn transport() -> Option<&'static dyn Transport> {
    TRANSPORT.get().map(|t| t.as_ref())
}

/// The world this process runs in, when it was started under `mpirun` (by a binary
/// built with the `mpi` feature): `(rank, ranks)`; `None` for a plain process.
pub fn world() -> Option<(usize, usize)> {
    transport().map(|t| t.world())
}

/// The collective operations a distributed run needs, each a no-op on one process.
pub mod ops {
    use super::{transport, Part};
    use std::ops::Range;

    /// Whether every rank reports `ok`.
    pub fn agree(ok: bool) -> bool {
        transport().map_or(ok, |t| t.agree(ok))
    }
    /// Element-wise sum over the ranks, in place. Exact where each entry is nonzero on
    /// at most one rank (the assembly of per-node values).
    pub fn all_sum(buf: &mut [f64]) {
        if let Some(t) = transport() {
            t.all_sum(buf)
        }
    }
    /// Element-wise maximum over the ranks, in place.
    pub fn all_max(buf: &mut [f64]) {
        if let Some(t) = transport() {
            t.all_max(buf)
        }
    }
    /// Every rank's `local`, concatenated in rank order, on every rank; `counts[r]` is
    /// rank r's length (each rank derives them from the split, so they need no message).
    pub fn gather_vec(local: &[f64], counts: &[usize]) -> Vec<f64> {
        match transport() {
            Some(t) => t.gather_vec(local, counts),
            None => local.to_vec(),
        }
    }
    /// Every rank's `local`, concatenated in rank order, on rank 0 (empty elsewhere):
    /// for what only rank 0 reads, such as the fields of a picture.
    pub fn gather_root(local: &[f64], counts: &[usize]) -> Vec<f64> {
        match transport() {
            Some(t) => t.gather_root(local, counts),
            None => local.to_vec(),
        }
    }
    /// The halo exchange: sends this rank's owned slots that its neighbours need and
    /// receives theirs into `planes` (each a per-slot array).
    pub fn exchange(part: &Part, planes: &mut [&mut [f64]]) {
        if let Some(t) = transport() {
            t.exchange(part, planes)
        }
    }
    /// The halo exchange of a vector split by rows: rank `q` computes `own[q]` and
    /// reads `readable[q]`, which reaches no further than its neighbours' rows.
    pub fn share_rows(part: &Part, v: &mut [f64], own: &[Range<usize>], readable: &[Range<usize>]) {
        if let Some(t) = transport() {
            t.share_rows(part, v, own, readable)
        }
    }
    /// Gathers every rank's owned part of `planes` on rank 0.
    pub fn gather_f64(part: &Part, planes: &mut [&mut [f64]]) {
        if let Some(t) = transport() {
            t.gather_f64(part, planes)
        }
    }
    /// Gathers every rank's owned part of `planes` on rank 0.
    pub fn gather_u64(part: &Part, planes: &mut [&mut [u64]]) {
        if let Some(t) = transport() {
            t.gather_u64(part, planes)
        }
    }
    /// What the next rank sent down (`n` values); zeros on one process.
    pub fn pass_down(part: &Part, up: &[f64], n: usize) -> Vec<f64> {
        match transport() {
            Some(t) => t.pass_down(part, up, n),
            None => vec![0.0; n],
        }
    }
    /// Seconds spent in halo exchanges since the last call (s).
    pub fn take_exchange_seconds() -> f64 {
        transport().map_or(0.0, |t| t.take_exchange_seconds())
    }
}
