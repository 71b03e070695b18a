//! The Krylov solve: matrix-free BiCGSTAB on the free components with the multigrid
//! preconditioner, on one process or split across ranks.

use super::*;

/// A distributed Krylov solve's split of the free unknowns: rank `r` owns those of
/// its slabs' slots (crate::distributed::Decomposition).
pub(super) struct FreeSplit {
    pub(super) part: Part,
    pub(super) rows: RowSplit,
}

impl FreeSplit {
    pub(super) fn new<const D: usize>(part: &Part, free: &[usize]) -> Result<Self, StaticError> {
        let of = |slots: Range<usize>| {
            free.partition_point(|&g| g < slots.start * D)
                ..free.partition_point(|&g| g < slots.end * D)
        };
        let dec = &part.dec;
        let owned: Vec<Range<usize>> = (0..dec.ranks).map(|r| of(dec.owned(r))).collect();
        if !crate::distributed::chunk_tree_fits(&owned) {
            let least = owned.iter().map(|o| o.len()).min().unwrap_or(0);
            return Err(StaticError(format!(
                "a rank of the {} owns only {least} free unknowns, too few for the inner products' fixed summation order; use fewer ranks",
                dec.ranks
            )));
        }
        let r = part.rank;
        Ok(Self {
            part: part.clone(),
            rows: RowSplit {
                rank: r,
                readable: of(dec.halo_before(r).start..dec.halo_after(r).end),
                owned,
            },
        })
    }
}

/// What Krylov solves keep between calls.
pub(super) struct KrylovState {
    pub(super) free: Vec<usize>,
    pub(super) mg: Multigrid,
    pub(super) x: Vec<f64>,
    /// The intact-bond count of the multigrid's fine diagonal
    /// (Multigrid::set_fine_diagonal).
    pub(super) softened_at: Option<u64>,
    pub(super) recycle: Option<Recycle>,
}

/// Diagonal of K per `slot·D + d` (N/m), for the multigrid's fine-level Jacobi sweeps.
pub(super) fn diagonal<const D: usize>(model: &Model<D>) -> Vec<f64> {
    let mut out = vec![0.0; model.slots() * D];
    let inc = incidence(model);
    out.par_chunks_mut(D).enumerate().for_each(|(i, o)| {
        for (j, blk) in block_row(model, inc.as_ref(), i) {
            if j == i {
                for d in 0..D {
                    o[d] = blk[d][d];
                }
            }
        }
    });
    out
}

/// The model's linearised operator on the free components, matrix-free.
pub(super) struct FreeOperator<'a, const D: usize> {
    pub(super) model: &'a Model<D>,
    pub(super) free: Vec<usize>,
    /// The free unknowns this process computes: all of them on one process.
    pub(super) rows: Range<usize>,
    pub(super) split: Option<&'a FreeSplit>,
    pub(super) full: [Vec<f64>; D],
    pub(super) fint: [Vec<f64>; D],
    /// Per free unknown: a diagonal stabilisation (StaticSolver::stabilise).
    pub(super) shift: Option<Vec<f64>>,
    /// See [`free_chunks`].
    pub(super) chunks: Vec<(usize, usize)>,
}

impl<'a, const D: usize> FreeOperator<'a, D> {
    pub(super) fn new(model: &'a Model<D>, free: Vec<usize>, split: Option<&'a FreeSplit>) -> Self {
        let slots = model.slots();
        let rows = split.map_or(0..free.len(), |s| s.rows.owned[s.rows.rank].clone());
        Self {
            model,
            chunks: free_chunks(&free[rows.clone()], D)
                .into_iter()
                .map(|(lo, hi)| (lo + rows.start, hi + rows.start))
                .collect(),
            free,
            rows,
            split,
            full: std::array::from_fn(|_| vec![0.0; slots]),
            fint: std::array::from_fn(|_| vec![0.0; slots]),
            shift: None,
        }
    }

    /// Writes this process's entries of `x` into the full planes, then (on several
    /// processes) receives the halo's from the neighbours.
    fn scatter(&mut self, x: &[f64]) {
        // In parallel, by chunks of whole slots: `free` is sorted, so chunks own
        // disjoint slot ranges of the full arrays.
        let free = &self.free;
        let base = free.get(self.rows.start).map_or(0, |&g| g / D);
        {
            let mut planes: Vec<&mut [f64]> =
                self.full.iter_mut().map(|v| &mut v[base..]).collect();
            let parts = split_planes(&mut planes, &self.chunks, free, base);
            parts.into_par_iter().for_each(|(lo, hi, slot0, mut pl)| {
                for k in lo..hi {
                    let g = free[k];
                    pl[g % D][g / D - slot0] = x[k];
                }
            });
        }
        if let Some(s) = self.split {
            let mut planes: Vec<&mut [f64]> =
                self.full.iter_mut().map(|v| v.as_mut_slice()).collect();
            ops::exchange(&s.part, &mut planes);
        }
    }
}

impl<const D: usize> Operator for FreeOperator<'_, D> {
    fn apply(&mut self, x: &[f64], out: &mut [f64]) {
        self.scatter(x);
        self.model.linear_force(&self.full, &mut self.fint);
        let (free, fint, start) = (&self.free, &self.fint, self.rows.start);
        out[self.rows.clone()]
            .par_chunks_mut(CHUNK)
            .enumerate()
            .for_each(|(c, o)| {
                for (t, ok) in o.iter_mut().enumerate() {
                    let g = free[start + c * CHUNK + t];
                    *ok = -fint[g % D][g / D];
                }
            });
        if let Some(sh) = &self.shift {
            let r = self.rows.clone();
            out[r.clone()]
                .par_iter_mut()
                .zip(sh[r.clone()].par_iter().zip(x[r].par_iter()))
                .for_each(|(o, (s, xk))| *o += s * xk);
        }
    }

    fn split(&self) -> Option<&RowSplit> {
        self.split.map(|s| &s.rows)
    }

    fn dot(&mut self, a: &[f64], b: &[f64]) -> f64 {
        match self.split {
            None => dot(a, b),
            Some(s) => {
                let owned = |r: usize| s.rows.owned[r].clone();
                let f = |_: usize, i: usize| a[i] * b[i];
                crate::distributed::range_chunk_sums(Some(&s.part), a.len(), owned, 1, f)[0]
            }
        }
    }

    fn share_rows(&mut self, v: &mut [f64], own: &[Range<usize>], readable: &[Range<usize>]) {
        if let Some(s) = self.split {
            ops::share_rows(&s.part, v, own, readable);
        }
    }

    fn share(&mut self, v: &mut [f64]) {
        let Some(s) = self.split else { return };
        self.scatter(v);
        let readable = s.rows.readable.clone();
        for k in readable.filter(|k| !self.rows.contains(k)) {
            let g = self.free[k];
            v[k] = self.full[g % D][g / D];
        }
    }
}

/// Free unknowns per parallel chunk of [`FreeOperator`]'s scatter and gather.
pub(super) const CHUNK: usize = 16384;

/// Splits the full planes from slot `base` on into the slot ranges of the free-unknown
/// chunks `chunks` (`[lo, hi)` ranges of `free`, cut at slot boundaries): `(lo, hi,
/// first slot, its slices)`.
pub(super) fn split_planes<'a>(
    planes: &mut [&'a mut [f64]],
    chunks: &[(usize, usize)],
    free: &[usize],
    base: usize,
) -> Vec<(usize, usize, usize, Vec<&'a mut [f64]>)> {
    let d = planes.len();
    let mut rest: Vec<&'a mut [f64]> = planes.iter_mut().map(std::mem::take).collect();
    let mut start = base;
    let mut out = Vec::with_capacity(chunks.len());
    for &(lo, hi) in chunks {
        let end = if hi < free.len() {
            free[hi] / d
        } else {
            start + rest[0].len()
        };
        let mut mine = Vec::with_capacity(d);
        for r in rest.iter_mut() {
            let (a, b) = std::mem::take(r).split_at_mut(end - start);
            mine.push(a);
            *r = b;
        }
        out.push((lo, hi, start, mine));
        start = end;
    }
    out
}

/// Chunks of about [`CHUNK`] free unknowns, cut where a new slot begins.
pub(super) fn free_chunks(free: &[usize], d: usize) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut lo = 0;
    while lo < free.len() {
        let mut hi = (lo + CHUNK).min(free.len());
        while hi < free.len() && free[hi] / d == free[hi - 1] / d {
            hi += 1;
        }
        out.push((lo, hi));
        lo = hi;
    }
    out
}

/// Matrix-free BiCGSTAB on the free components, preconditioned by a multigrid V-cycle
/// (solver::multigrid), or by Jacobi where the lattice is too small to coarsen.
pub(super) fn bicgstab<const D: usize>(
    model: &Model<D>,
    dofs: &Dofs,
    fext: &[f64],
    tol: f64,
    (mg, free, shift, split): (&Multigrid, &[usize], Option<&[f64]>, Option<&FreeSplit>),
    poll_signals: bool,
    (x, mut recycle): (&mut [f64], Option<&mut Recycle>),
) -> Result<usize, StaticError> {
    let n = dofs.n;
    let mut op = FreeOperator::new(model, free.to_vec(), split);
    // The unknowns this process updates: all of them on one process.
    let rows = op.rows.clone();
    op.shift = shift.map(|s| s.to_vec());
    // b = f_free + F_int(u_prescribed)
    let fp = prescribed_forces(model, dofs);
    // Each of these sweeps of a large model takes a fair part of a second.
    if poll_signals && !ops::agree(!crate::signal::requested()) {
        return Err(interrupted("Krylov iterations"));
    }
    let b: Vec<f64> = free.iter().map(|&g| fext[g] + fp[g % D][g / D]).collect();
    let bnorm = op.dot(&b, &b).sqrt();
    if bnorm == 0.0 {
        x.iter_mut().for_each(|v| *v = 0.0);
        return Ok(0);
    }
    // Start from the given x (the last solution, when bonds have broken since).
    let mut r = vec![0.0; n];
    op.apply(x, &mut r);
    for k in rows {
        r[k] = b[k] - r[k];
    }
    let mut done = op.dot(&r, &r).sqrt() / bnorm < tol;
    if let Some(rc) = recycle.as_deref_mut().filter(|_| !done) {
        if rc.begin(&mut op, x, &r) {
            op.apply(x, &mut r);
            for k in op.rows.clone() {
                r[k] = b[k] - r[k];
            }
            done = op.dot(&r, &r).sqrt() / bnorm < tol;
        }
    }
    let it = if done {
        Ok(0)
    } else {
        iterate(&mut op, (&b, bnorm, tol), (mg, poll_signals), x, r)
    };
    if let Some(rc) = recycle {
        match it {
            Ok(_) => rc.record(&mut op, x),
            Err(_) => rc.clear(),
        }
    }
    it
}

/// BiCGSTAB's iterations from `x`, whose residual is `r`, until `‖r‖ < tol·‖b‖`.
fn iterate<const D: usize>(
    op: &mut FreeOperator<'_, D>,
    (b, bnorm, tol): (&[f64], f64, f64),
    (mg, poll_signals): (&Multigrid, bool),
    x: &mut [f64],
    mut r: Vec<f64>,
) -> Result<usize, StaticError> {
    let n = b.len();
    let rows = op.rows.clone();
    let precond = |op: &mut FreeOperator<'_, D>, x: &[f64], y: &mut [f64]| {
        mg.apply(op, x, y);
    };
    let apply = |op: &mut FreeOperator<'_, D>, x: &[f64], y: &mut [f64]| op.apply(x, y);
    let r0 = r.clone();
    let (mut rho, mut alpha, mut omega) = (1.0, 1.0, 1.0);
    let mut v = vec![0.0; n];
    let mut p = vec![0.0; n];
    let mut y = vec![0.0; n];
    let mut s = vec![0.0; n];
    let mut z = vec![0.0; n];
    let mut t = vec![0.0; n];
    let max_iter = 20 * n.max(100);
    for it in 1..=max_iter {
        // On several processes they all stop together, whichever got the signal.
        if poll_signals && !ops::agree(!crate::signal::requested()) {
            return Err(interrupted("Krylov iterations"));
        }
        let rho_new = op.dot(&r0, &r);
        if rho_new == 0.0 {
            return Err(StaticError(
                "BiCGSTAB broke down (rho = 0); try the direct solver".into(),
            ));
        }
        let beta = (rho_new / rho) * (alpha / omega);
        rho = rho_new;
        for k in rows.clone() {
            p[k] = r[k] + beta * (p[k] - omega * v[k]);
        }
        precond(op, &p, &mut y);
        apply(op, &y, &mut v);
        alpha = rho / op.dot(&r0, &v);
        for k in rows.clone() {
            s[k] = r[k] - alpha * v[k];
        }
        if op.dot(&s, &s).sqrt() / bnorm < tol {
            for k in rows.clone() {
                x[k] += alpha * y[k];
            }
            return Ok(it);
        }
        // Half an iteration of a 2,000,000-unknown plate is an eighth of a second.
        if poll_signals && !ops::agree(!crate::signal::requested()) {
            return Err(interrupted("Krylov iterations"));
        }
        precond(op, &s, &mut z);
        apply(op, &z, &mut t);
        omega = op.dot(&t, &s) / op.dot(&t, &t);
        for k in rows.clone() {
            x[k] += alpha * y[k] + omega * z[k];
            r[k] = s[k] - omega * t[k];
        }
        if op.dot(&r, &r).sqrt() / bnorm < tol {
            return Ok(it);
        }
    }
    Err(StaticError(format!(
        "BiCGSTAB did not reach a relative residual of {tol:e} in {max_iter} iterations"
    )))
}

/// The corrections of the latest solves of a slowly changing system, kept to start the
/// next one better. A quasi-static cascade breaks a few bonds between solves, and the
/// load they shed spreads over the whole model in much the same shape each time, which
/// the multigrid's coarse levels (of the uncracked body) correct slowly. A start `x` is
/// moved to `x + V c` with `c` the least-squares coefficients of its residual on
/// `Q = K V` (Fischer's projection for a sequence of right-hand sides). Only the start
/// changes: the solve still ends at its tolerance.
///
/// The pairs `(v, q = K v)` are kept with the `q` orthonormal, each `q` with `K` as it
/// was when it was added: breaking bonds since changes `K v` only at their ends, so an
/// old `q` gives a slightly worse start, never a wrong answer, and a start costs a few
/// inner products instead of one product with `K` per kept correction. Dropping the
/// oldest pair leaves the others orthonormal.
pub(super) struct Recycle {
    keep: usize,
    /// `(v, q)`, oldest first (free unknowns; m and N).
    basis: std::collections::VecDeque<(Vec<f64>, Vec<f64>)>,
    /// The field the current solve began from; empty between solves.
    start: Vec<f64>,
}

impl Recycle {
    pub(super) fn new(keep: usize) -> Self {
        Self {
            keep,
            basis: std::collections::VecDeque::with_capacity(keep),
            start: Vec::new(),
        }
    }

    /// Forgets every correction (the start of a load step, so that a resumed run,
    /// which does not keep them, repeats the uninterrupted one to the bit).
    pub(super) fn clear(&mut self) {
        self.basis.clear();
        self.start.clear();
    }

    /// Begins a solve at `x`, whose residual is `r = b − K x`, and moves `x` by the
    /// kept corrections' least-squares combination. Returns whether `x` moved (then
    /// `r` is stale).
    pub(super) fn begin<const D: usize>(
        &mut self,
        op: &mut FreeOperator<'_, D>,
        x: &mut [f64],
        r: &[f64],
    ) -> bool {
        self.start = x.to_vec();
        for (v, q) in &self.basis {
            let c = op.dot(q, r);
            axpy(c, v, x);
        }
        !self.basis.is_empty()
    }

    /// Ends the solve at `x`: its whole correction `d` (from the start before
    /// [`Self::begin`] moved it) joins the kept ones, with
    /// `K d` by one product and Gram–Schmidt against the others (twice, for
    /// orthogonality to round-off); a correction in their span adds nothing.
    pub(super) fn record<const D: usize>(&mut self, op: &mut FreeOperator<'_, D>, x: &[f64]) {
        if self.start.len() == x.len() {
            let mut v: Vec<f64> = x.iter().zip(&self.start).map(|(a, b)| a - b).collect();
            let mut q = vec![0.0; v.len()];
            op.apply(&v, &mut q);
            let before = op.dot(&q, &q).sqrt();
            for _ in 0..2 {
                for (vi, qi) in &self.basis {
                    let c = op.dot(qi, &q);
                    axpy(-c, qi, &mut q);
                    axpy(-c, vi, &mut v);
                }
            }
            let norm = op.dot(&q, &q).sqrt();
            if norm > 1e-6 * before {
                q.iter_mut().for_each(|a| *a /= norm);
                v.iter_mut().for_each(|a| *a /= norm);
                if self.basis.len() == self.keep {
                    self.basis.pop_front();
                }
                self.basis.push_back((v, q));
            }
        }
        self.start.clear();
    }
}

/// `y += a x`, in parallel (elementwise, so the same bits on any thread count).
fn axpy(a: f64, x: &[f64], y: &mut [f64]) {
    y.par_iter_mut()
        .zip(x.par_iter())
        .for_each(|(yi, xi)| *yi += a * xi);
}
