//! The MPI side of a distributed run (cargo feature `mpi`): start-up, the halo
//! exchange, reductions and gathers, every wait with a deadline. [`start`] installs
//! them as the engine's [`Transport`]; the engine's drivers call them through
//! `pdfem::distributed::ops`.
//!
//! The drivers call these from one thread at a time and never from inside a parallel
//! loop, so MPI is started with `MPI_THREAD_SERIALIZED`.

use mpi::datatype::PartitionMut;
use mpi::request::{Request, Scope};
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;
use pdfem_core::distributed::{Part, Transport};
use std::ops::Range;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

static WORLD: OnceLock<(usize, usize)> = OnceLock::new();

/// Nanoseconds spent in [`exchange`] since [`take_exchange_seconds`] last read them.
static EXCHANGE_NS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

/// Seconds this rank spent in halo exchanges (waiting for its neighbours included)
/// since the last call.
fn take_exchange_seconds() -> f64 {
    EXCHANGE_NS.swap(0, std::sync::atomic::Ordering::Relaxed) as f64 * 1e-9
}

/// Tags of the messages: displacements going to the next rank, to the previous one,
/// and the owned parts going to rank 0.
const UP: i32 = 11;
const DOWN: i32 = 12;
const GATHER: i32 = 13;
const TAIL: i32 = 14;
const HALO: i32 = 15;

/// Holds MPI open: finalised when dropped, at the end of `main`.
pub struct Universe(#[allow(dead_code)] mpi::environment::Universe);

/// Starts MPI when this process was launched by `mpirun`/`mpiexec` (their environment
/// says so); `None` otherwise, and the run is one process as without the feature.
pub fn start() -> Option<Universe> {
    let launched = ["OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "PMIX_RANK"]
        .iter()
        .any(|v| std::env::var_os(v).is_some());
    if !launched {
        return None;
    }
    let (u, provided) = mpi::initialize_with_threading(mpi::Threading::Serialized)?;
    if matches!(provided, mpi::Threading::Single | mpi::Threading::Funneled) {
        eprintln!(
            "pdfem: this MPI library offers only {provided:?} threading; runs call MPI from a worker thread and may misbehave (use Open MPI or MPICH built with thread support)"
        );
    }
    let w = u.world();
    let _ = WORLD.set((w.rank() as usize, w.size() as usize));
    pdfem_core::distributed::install(Box::new(Mpi));
    Some(Universe(u))
}

/// The engine's message layer on MPI.
struct Mpi;

impl Transport for Mpi {
    fn world(&self) -> (usize, usize) {
        world().unwrap_or((0, 1))
    }
    fn agree(&self, ok: bool) -> bool {
        agree(ok)
    }
    fn all_sum(&self, buf: &mut [f64]) {
        all_sum(buf)
    }
    fn all_max(&self, buf: &mut [f64]) {
        all_max(buf)
    }
    fn gather_vec(&self, local: &[f64], counts: &[usize]) -> Vec<f64> {
        gather_vec(local, counts)
    }
    fn gather_root(&self, local: &[f64], counts: &[usize]) -> Vec<f64> {
        gather_root(local, counts)
    }
    fn exchange(&self, part: &Part, planes: &mut [&mut [f64]]) {
        exchange(part, planes)
    }
    fn share_rows(
        &self,
        part: &Part,
        v: &mut [f64],
        own: &[Range<usize>],
        readable: &[Range<usize>],
    ) {
        share_rows(part, v, own, readable)
    }
    fn gather_f64(&self, part: &Part, planes: &mut [&mut [f64]]) {
        gather(part, planes)
    }
    fn gather_u64(&self, part: &Part, planes: &mut [&mut [u64]]) {
        gather(part, planes)
    }
    fn pass_down(&self, part: &Part, up: &[f64], n: usize) -> Vec<f64> {
        pass_down(part, up, n)
    }
    fn take_exchange_seconds(&self) -> f64 {
        take_exchange_seconds()
    }
}

/// `(rank, ranks)` once [`start`] ran under `mpirun`.
fn world() -> Option<(usize, usize)> {
    WORLD.get().copied()
}

/// Whether MPI runs with more than one rank: otherwise every operation is local
/// (the feature build started without mpirun never initialises MPI).
fn several() -> bool {
    world().is_some_and(|w| w.1 > 1)
}

fn comm() -> SimpleCommunicator {
    SimpleCommunicator::world()
}

fn timeout() -> Duration {
    let s = std::env::var("PDFEM_MPI_TIMEOUT")
        .ok()
        .and_then(|v| v.parse::<f64>().ok())
        .filter(|v| *v > 0.0)
        .unwrap_or(600.0);
    Duration::from_secs_f64(s)
}

/// Waits for `req`, stopping the whole job with a message after the deadline: a rank
/// that was killed or hangs must not leave the others waiting forever. Spins briefly,
/// then yields and sleeps, so that waiting ranks leave the cores to working ones
/// (oversubscribed runs).
fn settle<'a, D: ?Sized, S: Scope<'a>>(mut req: Request<'a, D, S>, what: &str) {
    let start = Instant::now();
    let limit = timeout();
    let mut spins = 0u32;
    loop {
        match req.test() {
            Ok(_) => return,
            Err(r) => {
                req = r;
                spins = spins.saturating_add(1);
                if spins < 2000 {
                    std::hint::spin_loop();
                } else if spins < 4000 {
                    std::thread::yield_now();
                } else {
                    std::thread::sleep(Duration::from_micros(50));
                }
                if spins.is_multiple_of(1024) && start.elapsed() > limit {
                    let rank = world().map_or(0, |w| w.0);
                    eprintln!(
                        "pdfem: rank {rank}: {what} had no answer within {:.0} s (PDFEM_MPI_TIMEOUT): another rank stopped or hangs; stopping the job",
                        limit.as_secs_f64()
                    );
                    comm().abort(75);
                }
            }
        }
    }
}

/// Whether every rank reports `ok`.
fn agree(ok: bool) -> bool {
    let mut v = [if ok { 0.0 } else { 1.0 }];
    all_max(&mut v);
    v[0] == 0.0
}

/// Element-wise sum over the ranks, in place. Exact where each entry is nonzero on at
/// most one rank (the assembly of per-node values).
fn all_sum(buf: &mut [f64]) {
    reduce(
        buf,
        mpi::collective::SystemOperation::sum(),
        "a sum over the ranks",
    );
}

/// Element-wise maximum over the ranks, in place.
fn all_max(buf: &mut [f64]) {
    reduce(
        buf,
        mpi::collective::SystemOperation::max(),
        "a maximum over the ranks",
    );
}

fn reduce(buf: &mut [f64], op: mpi::collective::SystemOperation, what: &str) {
    if !several() {
        return;
    }
    let send = buf.to_vec();
    mpi::request::scope(|sc| {
        let req = comm().immediate_all_reduce_into(sc, &send[..], buf, op);
        settle(req, what);
    });
}

/// Every rank's `local`, concatenated in rank order, on every rank; `counts[r]` is
/// rank r's length (each rank derives them from the split, so they need no message).
fn gather_vec(local: &[f64], counts: &[usize]) -> Vec<f64> {
    if !several() {
        return local.to_vec();
    }
    debug_assert_eq!(counts.len(), world().map_or(1, |w| w.1));
    let counts: Vec<i32> = counts.iter().map(|&c| c as i32).collect();
    let displs: Vec<i32> = counts
        .iter()
        .scan(0, |acc, &c| {
            let d = *acc;
            *acc += c;
            Some(d)
        })
        .collect();
    let mut out = vec![0.0; counts.iter().sum::<i32>() as usize];
    {
        let mut p = PartitionMut::new(&mut out[..], &counts[..], &displs[..]);
        mpi::request::scope(|sc| {
            let req = comm().immediate_all_gather_varcount_into(sc, local, &mut p);
            settle(req, "the gather of the partial sums");
        });
    }
    out
}

/// The halo exchange: sends this rank's owned slots that its neighbours need and
/// receives theirs into `planes` (each a per-slot array).
fn exchange(part: &Part, planes: &mut [&mut [f64]]) {
    if !several() {
        return;
    }
    let t0 = Instant::now();
    let (r, d) = (part.rank, &part.dec);
    if d.is_pencils() {
        swap_with_peers(part.peers(), planes);
        EXCHANGE_NS.fetch_add(
            t0.elapsed().as_nanos() as u64,
            std::sync::atomic::Ordering::Relaxed,
        );
        return;
    }
    let to_prev = if r > 0 { d.halo_after(r - 1) } else { 0..0 };
    let to_next = if r + 1 < d.ranks {
        d.halo_before(r + 1)
    } else {
        0..0
    };
    swap_with_neighbours(
        (r, d.ranks),
        planes,
        [to_prev, to_next],
        [d.halo_before(r), d.halo_after(r)],
    );
    EXCHANGE_NS.fetch_add(
        t0.elapsed().as_nanos() as u64,
        std::sync::atomic::Ordering::Relaxed,
    );
}

/// The halo exchange of a vector split by rows: rank `q` computes `own[q]` and reads
/// `readable[q]`, which reaches no further than its neighbours' rows. Receives this
/// rank's halo into `v` and sends the neighbours theirs.
fn share_rows(part: &Part, v: &mut [f64], own: &[Range<usize>], readable: &[Range<usize>]) {
    if !several() {
        return;
    }
    let t0 = Instant::now();
    let (r, ranks) = (part.rank, part.dec.ranks);
    let mine = &own[r];
    let to_prev = match r {
        0 => 0..0,
        _ => mine.start..readable[r - 1].end.max(mine.start),
    };
    let to_next = match r + 1 < ranks {
        true => readable[r + 1].start.min(mine.end)..mine.end,
        false => 0..0,
    };
    let before = readable[r].start.min(mine.start)..mine.start;
    let after = mine.end..readable[r].end.max(mine.end);
    swap_with_neighbours((r, ranks), &mut [v], [to_prev, to_next], [before, after]);
    EXCHANGE_NS.fetch_add(
        t0.elapsed().as_nanos() as u64,
        std::sync::atomic::Ordering::Relaxed,
    );
}

/// Sends `send[0]` of every plane to the previous rank and `send[1]` to the next, and
/// receives into `recv[0]` from the previous and `recv[1]` from the next (non-blocking,
/// every wait with the deadline).
fn swap_with_neighbours(
    (r, ranks): (usize, usize),
    planes: &mut [&mut [f64]],
    send: [Range<usize>; 2],
    recv: [Range<usize>; 2],
) {
    let n = planes.len();
    let pack = |range: &Range<usize>, planes: &[&mut [f64]]| -> Vec<f64> {
        let mut v = Vec::with_capacity(range.len() * n);
        for p in planes {
            v.extend_from_slice(&p[range.clone()]);
        }
        v
    };
    let to_prev = (r > 0).then(|| pack(&send[0], planes));
    let to_next = (r + 1 < ranks).then(|| pack(&send[1], planes));
    let [before, after] = recv;
    let mut from_prev = vec![0.0; before.len() * n];
    let mut from_next = vec![0.0; after.len() * n];
    let w = comm();
    mpi::request::scope(|sc| {
        let mut recvs = Vec::new();
        if r > 0 {
            recvs.push(
                w.process_at_rank(r as i32 - 1)
                    .immediate_receive_into_with_tag(sc, &mut from_prev[..], UP),
            );
        }
        if r + 1 < ranks {
            recvs.push(
                w.process_at_rank(r as i32 + 1)
                    .immediate_receive_into_with_tag(sc, &mut from_next[..], DOWN),
            );
        }
        let mut sends = Vec::new();
        if let Some(v) = &to_prev {
            sends.push(
                w.process_at_rank(r as i32 - 1)
                    .immediate_send_with_tag(sc, &v[..], DOWN),
            );
        }
        if let Some(v) = &to_next {
            sends.push(
                w.process_at_rank(r as i32 + 1)
                    .immediate_send_with_tag(sc, &v[..], UP),
            );
        }
        for q in recvs {
            settle(q, "the halo exchange");
        }
        for q in sends {
            settle(q, "the halo exchange");
        }
    });
    for (p, plane) in planes.iter_mut().enumerate() {
        plane[before.clone()].copy_from_slice(&from_prev[p * before.len()..(p + 1) * before.len()]);
        plane[after.clone()].copy_from_slice(&from_next[p * after.len()..(p + 1) * after.len()]);
    }
}

/// A pencil split's halo exchange: every peer gets the runs of its `send` list from
/// every plane, in one message, and sends this rank its `recv` runs (non-blocking,
/// every wait with the deadline). One message per peer and exchange, so the tag need
/// not tell them apart.
fn swap_with_peers(peers: &[pdfem_core::distributed::Peer], planes: &mut [&mut [f64]]) {
    let len = |runs: &[Range<usize>]| runs.iter().map(|r| r.len()).sum::<usize>() * planes.len();
    let packed: Vec<Vec<f64>> = peers
        .iter()
        .map(|p| {
            let mut v = Vec::with_capacity(len(&p.send));
            for plane in planes.iter() {
                for r in &p.send {
                    v.extend_from_slice(&plane[r.clone()]);
                }
            }
            v
        })
        .collect();
    let mut got: Vec<Vec<f64>> = peers.iter().map(|p| vec![0.0; len(&p.recv)]).collect();
    let w = comm();
    mpi::request::scope(|sc| {
        let mut recvs = Vec::new();
        for (p, buf) in peers.iter().zip(got.iter_mut()) {
            recvs.push(
                w.process_at_rank(p.rank as i32)
                    .immediate_receive_into_with_tag(sc, &mut buf[..], HALO),
            );
        }
        let mut sends = Vec::new();
        for (p, v) in peers.iter().zip(&packed) {
            sends.push(
                w.process_at_rank(p.rank as i32)
                    .immediate_send_with_tag(sc, &v[..], HALO),
            );
        }
        for q in recvs {
            settle(q, "the halo exchange");
        }
        for q in sends {
            settle(q, "the halo exchange");
        }
    });
    for (p, buf) in peers.iter().zip(&got) {
        let mut at = 0;
        for plane in planes.iter_mut() {
            for r in &p.recv {
                plane[r.clone()].copy_from_slice(&buf[at..at + r.len()]);
                at += r.len();
            }
        }
    }
}

/// Sends `up` to the previous rank and returns the `n` values the next rank sends
/// (zero-length messages where a rank has nothing to send).
fn pass_down(part: &Part, up: &[f64], n: usize) -> Vec<f64> {
    let mut got = vec![0.0; n];
    if !several() {
        return got;
    }
    let (r, ranks) = (part.rank, part.dec.ranks);
    let w = comm();
    mpi::request::scope(|sc| {
        let recv = (r + 1 < ranks).then(|| {
            w.process_at_rank(r as i32 + 1)
                .immediate_receive_into_with_tag(sc, &mut got[..], TAIL)
        });
        let send = (r > 0).then(|| {
            w.process_at_rank(r as i32 - 1)
                .immediate_send_with_tag(sc, up, TAIL)
        });
        if let Some(q) = recv {
            settle(q, "the chunk-sum exchange");
        }
        if let Some(q) = send {
            settle(q, "the chunk-sum exchange");
        }
    });
    got
}

/// Every rank's `local` (`counts[r]` values from rank r), concatenated in rank order on
/// rank 0; empty on the others.
fn gather_root(local: &[f64], counts: &[usize]) -> Vec<f64> {
    let Some((rank, ranks)) = world().filter(|w| w.1 > 1) else {
        return local.to_vec();
    };
    let w = comm();
    if rank > 0 {
        mpi::request::scope(|sc| {
            let req = w
                .process_at_rank(0)
                .immediate_send_with_tag(sc, local, GATHER);
            settle(req, "the gather on rank 0");
        });
        return Vec::new();
    }
    let mut out = vec![0.0; counts.iter().sum()];
    out[..local.len()].copy_from_slice(local);
    let mut at = counts[0];
    for (r, &n) in counts.iter().enumerate().take(ranks).skip(1) {
        mpi::request::scope(|sc| {
            let req = w.process_at_rank(r as i32).immediate_receive_into_with_tag(
                sc,
                &mut out[at..at + n],
                GATHER,
            );
            settle(req, "the gather on rank 0");
        });
        at += n;
    }
    out
}

fn gather<T: Equivalence>(part: &Part, planes: &mut [&mut [T]]) {
    if !several() {
        return;
    }
    let d = &part.dec;
    let w = comm();
    for plane in planes.iter_mut() {
        if part.is_root() {
            for r in 1..d.ranks {
                let o = d.owned(r);
                mpi::request::scope(|sc| {
                    let req = w.process_at_rank(r as i32).immediate_receive_into_with_tag(
                        sc,
                        &mut plane[o],
                        GATHER,
                    );
                    settle(req, "the gather on rank 0");
                });
            }
        } else {
            let o = part.owned();
            mpi::request::scope(|sc| {
                let req = w
                    .process_at_rank(0)
                    .immediate_send_with_tag(sc, &plane[o], GATHER);
                settle(req, "the gather on rank 0");
            });
        }
    }
}
