//! Linear statics, solved rather than relaxed: the coupled stiffness (bonds
//! linearised about the reference configuration, FEM element matrices) assembled in
//! CSR straight from the bond stencil and the element connectivity, Dirichlet
//! components eliminated, then a sparse LU (faer) or a matrix-free BiCGSTAB with a
//! multigrid preconditioner.
//!
//! The matrix is not symmetric: a PD row sees FEM nodes through bonds, an FEM row sees
//! only its elements. Pure-traction problems have rigid-body modes; they are removed by
//! pinning D(D+1)/2 unknowns (which keeps the sparse factor free of dense rows) and
//! then subtracting the least-squares rigid motion, so the answer has zero mean
//! translation and rotation, as the exact solution of a free body has.
//!
//! The Krylov path also runs on several processes (crate::distributed): each owns the
//! free unknowns of its slabs, applies the operator to them after a halo exchange,
//! and sums the inner products in the one-process order, so the iterations and the
//! solution are those of one process to the bit. The direct method does not.

use super::multigrid::{Multigrid, Operator, RowSplit};
use crate::bc::{Loading, Prescribed};
use crate::coupling::Model;
use crate::distributed::{ops, Part};
use crate::fem::graded::Incidence;
use crate::lattice::NodeKind;
use crate::numeric::{dot, solve_dense};
use rayon::prelude::*;
use std::ops::Range;
use std::time::Instant;

/// Which linear solver.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Method {
    /// Sparse LU (faer): exact to round-off; up to a few hundred thousand unknowns.
    Direct,
    /// Matrix-free BiCGSTAB preconditioned by a geometric multigrid V-cycle
    /// (solver::multigrid): for large models; 10–25 iterations, independent of the
    /// lattice size.
    Krylov,
    /// Direct up to [`AUTO_DIRECT_LIMIT`] unknowns, Krylov beyond; direct whatever the
    /// size with graded FEM, which the multigrid does not cover.
    Auto,
}

/// Unknowns up to which `Auto` picks the direct solver.
pub const AUTO_DIRECT_LIMIT: usize = 300_000;

/// A static solution.
#[derive(Clone, Debug)]
pub struct StaticSolution<const D: usize> {
    /// Displacements per axis and slot (m).
    pub u: [Vec<f64>; D],
    /// The method actually used.
    pub method: Method,
    /// Unknowns after eliminating prescribed components.
    pub unknowns: usize,
    /// Non-zeros of the assembled matrix (0 for Krylov).
    pub nonzeros: usize,
    /// Krylov iterations (0 for direct).
    pub iterations: usize,
    /// `‖b − K_ff x‖ / ‖b‖` over the free components (`b`: the loads and the forces of
    /// the prescribed displacements), recomputed with the matrix-free operator after
    /// the solve: the quantity the Krylov tolerance bounds.
    pub relative_residual: f64,
    /// Whether rigid-body modes were pinned and removed.
    pub rigid_modes_removed: bool,
    /// Components pinned to zero because the constraints leave rigid motions free
    /// (all of them for a pure-traction problem; e.g. one for a plate held in y only).
    pub pinned: usize,
    /// Wall time (s).
    pub wall_s: f64,
}

/// Why a static solve failed.
#[derive(Clone, Debug, PartialEq)]
pub struct StaticError(pub String);

/// The start of a [`StaticError`]'s message when SIGINT or SIGTERM stopped the solve.
pub const INTERRUPTED: &str = "interrupted by a signal";

fn interrupted(during: &str) -> StaticError {
    StaticError(format!("{INTERRUPTED} during the {during}"))
}

/// Runs `work` (a factorisation that cannot poll for signals itself) on its own thread
/// and returns its result, or an interruption within 50 ms of SIGINT or SIGTERM. An
/// abandoned factorisation runs on detached until it ends; the CLI exits at once.
fn interruptible<T: Send + 'static>(
    during: &str,
    work: impl FnOnce() -> Result<T, StaticError> + Send + 'static,
) -> Result<T, StaticError> {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::Builder::new()
        .name("pdfem-lu".into())
        .spawn(move || {
            let _ = tx.send(work());
        })
        .map_err(|e| StaticError(format!("cannot start the {during}: {e}")))?;
    loop {
        match rx.recv_timeout(std::time::Duration::from_millis(50)) {
            Ok(r) => return r,
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {
                if crate::signal::requested() {
                    return Err(interrupted(during));
                }
            }
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => {
                return Err(StaticError(format!(
                    "the {during} failed (its thread ended without a result)"
                )))
            }
        }
    }
}

impl std::fmt::Display for StaticError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for StaticError {}

/// Numbering of the free components: `index[slot·D + d]` is the unknown's number, or
/// `u32::MAX` for absent slots and prescribed components.
struct Dofs {
    index: Vec<u32>,
    n: usize,
    /// Prescribed values (m) per `slot·D + d` (0 where free).
    prescribed: Vec<f64>,
}

const FIXED: u32 = u32::MAX;

fn number<const D: usize>(
    model: &Model<D>,
    loading: &Loading<D>,
    pins: &[(usize, usize)],
) -> Result<Dofs, StaticError> {
    let slots = model.slots();
    let mut fixed = vec![false; slots * D];
    let mut prescribed = vec![0.0; slots * D];
    for c in &loading.constraints {
        if c.kind != Prescribed::Displacement {
            return Err(StaticError(
                "a static solve takes prescribed displacements only, not velocities".into(),
            ));
        }
        // Statics sees the fully ramped value.
        for &i in &c.slots {
            fixed[i * D + c.axis] = true;
            prescribed[i * D + c.axis] = c.value;
        }
    }
    for &(i, d) in pins {
        fixed[i * D + d] = true;
    }
    let mut index = vec![FIXED; slots * D];
    let mut n = 0u32;
    for i in 0..slots {
        if model.kind[i] == NodeKind::Absent {
            continue;
        }
        for d in 0..D {
            if !fixed[i * D + d] {
                index[i * D + d] = n;
                n += 1;
            }
        }
    }
    Ok(Dofs {
        index,
        n: n as usize,
        prescribed,
    })
}

/// The graded elements' incidence for [`block_row`] (`None` without graded FEM).
fn incidence<const D: usize>(model: &Model<D>) -> Option<Incidence> {
    model.graded.as_ref().map(|g| g.incidence(model.slots()))
}

/// The block row of slot `i`: `(j, K_ij)` in slot order, `K_ij` a D×D block (N/m),
/// such that the linearised internal force is `F_i = −Σ_j K_ij u_j`.
fn block_row<const D: usize>(
    model: &Model<D>,
    graded: Option<&Incidence>,
    i: usize,
) -> Vec<(usize, [[f64; D]; D])> {
    let mut row: Vec<(usize, [[f64; D]; D])> = Vec::new();
    match model.kind[i] {
        NodeKind::Absent => {}
        NodeKind::Pd => {
            let b = &model.bonds;
            let mut diag = [[0.0; D]; D];
            for (k, o) in b.stencil.offsets.iter().enumerate() {
                if !b.state.intact(i, k) {
                    continue;
                }
                let s = b.coef_at(i, k) * b.inv_len[k];
                let n: [f64; D] = std::array::from_fn(|d| o.xi[d] * b.inv_len[k]);
                let blk: [[f64; D]; D] =
                    std::array::from_fn(|p| std::array::from_fn(|q| s * n[p] * n[q]));
                for p in 0..D {
                    for q in 0..D {
                        diag[p][q] += blk[p][q];
                    }
                }
                let j = (i as isize + o.delta) as usize;
                row.push((
                    j,
                    std::array::from_fn(|p| std::array::from_fn(|q| -blk[p][q])),
                ));
            }
            row.push((i, diag));
            if let Some(dil) = &model.lps {
                let is_pd = |j: usize| model.kind[j] == NodeKind::Pd;
                row.extend(dil.block_row(b, model.fem.cells(), is_pd, i));
            }
        }
        NodeKind::Fem => {
            let f = &model.fem;
            let ke = &f.element.stiffness;
            let n = f.element.dofs();
            for (a, &da) in f.corner_delta.iter().enumerate() {
                let base = i as isize - da;
                if base < 0 || !f.has_element[base as usize] {
                    continue;
                }
                for (bb, &db) in f.corner_delta.iter().enumerate() {
                    let j = (base + db) as usize;
                    let blk: [[f64; D]; D] = std::array::from_fn(|p| {
                        std::array::from_fn(|q| ke[(a * D + p) * n + bb * D + q])
                    });
                    row.push((j, blk));
                }
            }
            if let (Some(g), Some(inc)) = (&model.graded, graded) {
                g.add_block_row(inc, i, &mut row);
            }
        }
    }
    row.sort_by_key(|e| e.0);
    // Merge entries of the same neighbour (FEM nodes shared by several elements).
    let mut merged: Vec<(usize, [[f64; D]; D])> = Vec::with_capacity(row.len());
    for (j, blk) in row {
        match merged.last_mut() {
            Some(last) if last.0 == j => {
                for p in 0..D {
                    for q in 0..D {
                        last.1[p][q] += blk[p][q];
                    }
                }
            }
            _ => merged.push((j, blk)),
        }
    }
    merged
}

/// The linearised internal forces (N) from the assembled block rows,
/// `F_i = −Σ_j K_ij u_j`: the matrix the direct solver factors, applied to `u` (m), so
/// that it can be checked against the matrix-free [`Model::linear_force`].
pub fn assembled_force<const D: usize>(model: &Model<D>, u: &[Vec<f64>; D]) -> [Vec<f64>; D] {
    let mut f: [Vec<f64>; D] = std::array::from_fn(|_| vec![0.0; model.slots()]);
    let inc = incidence(model);
    for i in model.nodes() {
        for (j, blk) in block_row(model, inc.as_ref(), i) {
            for p in 0..D {
                for q in 0..D {
                    f[p][i] -= blk[p][q] * u[q][j];
                }
            }
        }
    }
    f
}

/// The assembled free–free matrix in CSR and the right-hand side contribution of the
/// prescribed components (`−K_fp u_p`).
struct Csr {
    row_ptr: Vec<usize>,
    col: Vec<usize>,
    val: Vec<f64>,
    rhs_prescribed: Vec<f64>,
}

/// Assembles the free rows of K; `shift[k]`, where given, is added to the diagonal of
/// free unknown `k` (inserted if the row has none: a PD point whose bonds all broke).
fn assemble<const D: usize>(model: &Model<D>, dofs: &Dofs, shift: Option<&[f64]>) -> Csr {
    let slots = model.slots();
    let inc = incidence(model);
    // Per slot: its D rows as (cols, vals, rhs).
    type Rows = Vec<(Vec<usize>, Vec<f64>, f64)>;
    let per_slot: Vec<Rows> = (0..slots)
        .into_par_iter()
        .map(|i| {
            if model.kind[i] == NodeKind::Absent {
                return Vec::new();
            }
            let blocks = block_row(model, inc.as_ref(), i);
            (0..D)
                .filter(|&p| dofs.index[i * D + p] != FIXED)
                .map(|p| {
                    let mut cols = Vec::with_capacity(blocks.len() * D);
                    let mut vals = Vec::with_capacity(blocks.len() * D);
                    let mut rhs = 0.0;
                    for (j, blk) in &blocks {
                        for (q, kv) in blk[p].iter().enumerate() {
                            let c = dofs.index[j * D + q];
                            if c == FIXED {
                                rhs -= kv * dofs.prescribed[j * D + q];
                            } else {
                                cols.push(c as usize);
                                vals.push(*kv);
                            }
                        }
                    }
                    if let Some(sh) = shift {
                        let row = dofs.index[i * D + p] as usize;
                        match cols.iter().position(|&c| c >= row) {
                            Some(at) if cols[at] == row => vals[at] += sh[row],
                            Some(at) => {
                                cols.insert(at, row);
                                vals.insert(at, sh[row]);
                            }
                            None => {
                                cols.push(row);
                                vals.push(sh[row]);
                            }
                        }
                    }
                    (cols, vals, rhs)
                })
                .collect()
        })
        .collect();
    let mut row_ptr = Vec::with_capacity(dofs.n + 1);
    row_ptr.push(0);
    let nnz: usize = per_slot
        .iter()
        .flat_map(|r| r.iter().map(|x| x.0.len()))
        .sum();
    let mut col = Vec::with_capacity(nnz);
    let mut val = Vec::with_capacity(nnz);
    let mut rhs_prescribed = Vec::with_capacity(dofs.n);
    for rows in per_slot {
        for (c, v, r) in rows {
            col.extend(c);
            val.extend(v);
            row_ptr.push(col.len());
            rhs_prescribed.push(r);
        }
    }
    Csr {
        row_ptr,
        col,
        val,
        rhs_prescribed,
    }
}

/// Unknowns to pin so that a pure-traction problem is nonsingular: all components of
/// one node, then the components of further nodes along each axis that stop rotations.
fn rigid_pins<const D: usize>(model: &Model<D>) -> Vec<(usize, usize)> {
    let nodes: Vec<usize> = model.nodes().collect();
    let a = nodes[0];
    let pa = model.grid.position(a);
    let mut pins: Vec<(usize, usize)> = (0..D).map(|d| (a, d)).collect();
    // For axis e: the node farthest from a along e with the other coordinates equal.
    for e in 0..D.saturating_sub(1) {
        let far = nodes
            .iter()
            .copied()
            .filter(|&j| {
                let p = model.grid.position(j);
                (0..D).all(|d| d == e || (p[d] - pa[d]).abs() < 1e-9 * model.grid.spacing)
            })
            .max_by(|&x, &y| model.grid.position(x)[e].total_cmp(&model.grid.position(y)[e]));
        if let Some(j) = far {
            for d in e + 1..D {
                pins.push((j, d));
            }
        }
    }
    pins
}

/// The pins that stop the rigid motions which `loading`'s displacement constraints leave
/// free: from the candidates of [`rigid_pins`], each one that constrains a still-free
/// combination of rigid modes (the rank of the constrained modes' Gram matrix grows).
/// Empty when the constraints already hold the body.
fn unconstrained_pins<const D: usize>(
    model: &Model<D>,
    loading: &Loading<D>,
) -> Vec<(usize, usize)> {
    let modes = RigidModes::new(model);
    let nm = modes.count();
    let mut g = vec![0.0; nm * nm];
    let add = |g: &mut Vec<f64>, i: usize, d: usize| {
        let x = model.grid.position(i);
        let row: Vec<f64> = (0..nm).map(|m| modes.eval(&x, m)[d]).collect();
        for a in 0..nm {
            for b in 0..nm {
                g[a * nm + b] += row[a] * row[b];
            }
        }
    };
    for c in &loading.constraints {
        for &i in &c.slots {
            add(&mut g, i, c.axis);
        }
    }
    let mut rank = gram_rank(&g, nm);
    let mut pins = Vec::new();
    for (i, d) in rigid_pins(model) {
        if rank == nm {
            break;
        }
        let mut trial = g.clone();
        add(&mut trial, i, d);
        let r = gram_rank(&trial, nm);
        if r > rank {
            g = trial;
            rank = r;
            pins.push((i, d));
        }
    }
    pins
}

/// Rank of a symmetric positive semidefinite `n × n` matrix by pivoted Cholesky, with
/// pivots below 1e-9 of the largest diagonal counted as zero.
fn gram_rank(g: &[f64], n: usize) -> usize {
    let mut a = g.to_vec();
    let scale = (0..n).map(|i| a[i * n + i]).fold(0.0f64, f64::max);
    if scale == 0.0 {
        return 0;
    }
    let mut used = vec![false; n];
    let mut rank = 0;
    loop {
        let Some(p) = (0..n)
            .filter(|&i| !used[i])
            .max_by(|&i, &j| a[i * n + i].total_cmp(&a[j * n + j]))
        else {
            return rank;
        };
        let piv = a[p * n + p];
        if piv <= 1e-9 * scale {
            return rank;
        }
        used[p] = true;
        rank += 1;
        let col: Vec<f64> = (0..n).map(|i| a[i * n + p]).collect();
        for i in 0..n {
            for j in 0..n {
                a[i * n + j] -= col[i] * col[j] / piv;
            }
        }
    }
}

/// The rigid motions of a model: translations along each axis and rotations in each
/// coordinate plane about the centroid, the rotations scaled by the body's size so that
/// all are of order one.
struct RigidModes<const D: usize> {
    centre: [f64; D],
    size: f64,
    planes: Vec<(usize, usize)>,
}

impl<const D: usize> RigidModes<D> {
    fn new(model: &Model<D>) -> Self {
        let nodes: Vec<usize> = model.nodes().collect();
        let nn = nodes.len().max(1) as f64;
        let mut centre = [0.0; D];
        for &i in &nodes {
            let x = model.grid.position(i);
            for d in 0..D {
                centre[d] += x[d] / nn;
            }
        }
        let size = nodes
            .iter()
            .map(|&i| {
                let x = model.grid.position(i);
                (0..D)
                    .map(|d| (x[d] - centre[d]).powi(2))
                    .sum::<f64>()
                    .sqrt()
            })
            .fold(0.0f64, f64::max)
            .max(f64::MIN_POSITIVE);
        let planes = (0..D)
            .flat_map(|p| (p + 1..D).map(move |q| (p, q)))
            .collect();
        Self {
            centre,
            size,
            planes,
        }
    }

    fn count(&self) -> usize {
        D + self.planes.len()
    }

    /// Mode `m` at position `x`: `e_m` for a translation, `(−r_q, r_p)/size` for a
    /// rotation in the (p, q) plane.
    fn eval(&self, x: &[f64; D], m: usize) -> [f64; D] {
        let mut v = [0.0; D];
        if m < D {
            v[m] = 1.0;
        } else {
            let (p, q) = self.planes[m - D];
            v[p] = -(x[q] - self.centre[q]) / self.size;
            v[q] = (x[p] - self.centre[p]) / self.size;
        }
        v
    }
}

/// Removes the least-squares rigid motion from `u` (zero mean translation and rotation
/// about the centroid), by a (D + D(D−1)/2)-unknown normal-equation solve.
pub fn remove_rigid_motion<const D: usize>(model: &Model<D>, u: &mut [Vec<f64>; D]) {
    let nodes: Vec<usize> = model.nodes().collect();
    let nn = nodes.len() as f64;
    let mut c = [0.0; D];
    for &i in &nodes {
        let x = model.grid.position(i);
        for d in 0..D {
            c[d] += x[d] / nn;
        }
    }
    // Modes: translations e_d, rotations in the (p, q) planes: (−r_q, r_p).
    let planes: Vec<(usize, usize)> = (0..D)
        .flat_map(|p| (p + 1..D).map(move |q| (p, q)))
        .collect();
    let nm = D + planes.len();
    let mode = |x: &[f64; D], m: usize| -> [f64; D] {
        let r: [f64; D] = std::array::from_fn(|d| x[d] - c[d]);
        let mut v = [0.0; D];
        if m < D {
            v[m] = 1.0;
        } else {
            let (p, q) = planes[m - D];
            v[p] = -r[q];
            v[q] = r[p];
        }
        v
    };
    let mut g = vec![0.0; nm * nm];
    let mut b = vec![0.0; nm];
    for &i in &nodes {
        let x = model.grid.position(i);
        let ms: Vec<[f64; D]> = (0..nm).map(|m| mode(&x, m)).collect();
        for a in 0..nm {
            for bb in 0..nm {
                g[a * nm + bb] += (0..D).map(|d| ms[a][d] * ms[bb][d]).sum::<f64>();
            }
            b[a] += (0..D).map(|d| ms[a][d] * u[d][i]).sum::<f64>();
        }
    }
    if let Some(coef) = solve_dense(g, b) {
        for &i in &nodes {
            let x = model.grid.position(i);
            for (m, cm) in coef.iter().enumerate() {
                let v = mode(&x, m);
                for d in 0..D {
                    u[d][i] -= cm * v[d];
                }
            }
        }
    }
}

/// Full external force vector per `slot·D + d` at full load (N).
fn external<const D: usize>(model: &Model<D>, loading: &Loading<D>) -> Vec<f64> {
    let mut f = vec![0.0; model.slots() * D];
    for l in &loading.loads {
        for &(i, v) in &l.forces {
            for d in 0..D {
                f[i * D + d] += v[d];
            }
        }
    }
    f
}

/// The relative residual `‖b − (K_ff + S) x‖ / ‖b‖` over the free components (S the
/// optional stabilisation shift, StaticSolver::stabilise), with
/// `b = f_free − K_fp u_p` (the applied loads and the forces of the prescribed
/// displacements): the quantity both solvers are asked to make small, so what is
/// reported is what was asked for. Computed with the matrix-free linearised operator,
/// independently of the solver.
///
/// On several processes (`part`) `u` must hold the halo too; the sums run in the
/// one-process order.
fn residual<const D: usize>(
    model: &Model<D>,
    dofs: &Dofs,
    fext: &[f64],
    u: &[Vec<f64>; D],
    (shift, part): (Option<&[f64]>, Option<&Part>),
) -> f64 {
    let slots = model.slots();
    let mut fint: [Vec<f64>; D] = std::array::from_fn(|_| vec![0.0; slots]);
    model.linear_force(u, &mut fint);
    let fp = prescribed_forces(model, dofs);
    // Per slot: [Σ_d r², Σ_d b²] over its free components.
    let term = |q: usize, i: usize| {
        let mut s = 0.0;
        if model.kind[i] != NodeKind::Absent {
            for d in 0..D {
                let k = dofs.index[i * D + d];
                if k != FIXED {
                    let v = if q == 0 {
                        fext[i * D + d] + fint[d][i]
                            - shift.map_or(0.0, |sh| sh[k as usize] * u[d][i])
                    } else {
                        fext[i * D + d] + fp[d][i]
                    };
                    s += v * v;
                }
            }
        }
        s
    };
    let sums = crate::distributed::chunk_sums(part, slots, 2, term);
    let (r2, b2) = (sums[0], sums[1]);
    if b2 > 0.0 {
        (r2 / b2).sqrt()
    } else {
        r2.sqrt()
    }
}

/// The linearised internal forces (N) of the prescribed displacements alone, per axis
/// and slot: `−K_fp u_p` on the free rows, the part of `b` they contribute.
fn prescribed_forces<const D: usize>(model: &Model<D>, dofs: &Dofs) -> [Vec<f64>; D] {
    let slots = model.slots();
    let mut up: [Vec<f64>; D] = std::array::from_fn(|_| vec![0.0; slots]);
    for k in 0..slots * D {
        if dofs.index[k] == FIXED {
            up[k % D][k / D] = dofs.prescribed[k];
        }
    }
    let mut fp: [Vec<f64>; D] = std::array::from_fn(|_| vec![0.0; slots]);
    model.linear_force(&up, &mut fp);
    fp
}

fn scatter<const D: usize>(model: &Model<D>, dofs: &Dofs, x: &[f64]) -> [Vec<f64>; D] {
    let mut u: [Vec<f64>; D] = std::array::from_fn(|_| vec![0.0; model.slots()]);
    for i in 0..model.slots() {
        for d in 0..D {
            let k = dofs.index[i * D + d];
            u[d][i] = if k == FIXED {
                dofs.prescribed[i * D + d]
            } else {
                x[k as usize]
            };
        }
    }
    u
}

/// Solves linear statics `K u = f` for the model under `loading` (displacement
/// constraints at their full value, loads at full ramp). `tol` is the Krylov relative
/// residual target.
pub fn solve<const D: usize>(
    model: &Model<D>,
    loading: &Loading<D>,
    method: Method,
    tol: f64,
) -> Result<StaticSolution<D>, StaticError> {
    StaticSolver::new(model, loading, method, tol)?.solve(model)
}

/// A linear static solve that can be repeated on the same model as its bonds break
/// (quasi-static fracture): the unknowns' numbering, the loads and, for Krylov, the
/// multigrid hierarchy are built once, and each Krylov solve starts from the last
/// solution. The coarse levels are Q1 elasticity of the uncracked body and the fine
/// smoother's diagonal is the one at construction: both only precondition, so broken
/// bonds cost iterations, never accuracy (the true residual is checked every time).
pub struct StaticSolver<const D: usize> {
    dofs: Dofs,
    fext: Vec<f64>,
    pins: usize,
    free_body: bool,
    method: Method,
    tol: f64,
    krylov: Option<KrylovState>,
    shift: Option<Vec<f64>>,
    /// Stop a solve on SIGINT/SIGTERM (a single static solve); off where the caller
    /// stops between solves instead, at a state it can checkpoint.
    pub poll_signals: bool,
    /// Give the multigrid's fine smoother the diagonal of the bonds still intact before
    /// each Krylov solve (Multigrid::set_fine_diagonal): for quasi-static fracture.
    pub damage_aware: bool,
    /// [`Self::relax_patch`]'s whole-lattice scratch (displacements, forces).
    patch_scratch: Option<PatchScratch<D>>,
    /// On several processes: this one's share of the unknowns.
    split: Option<FreeSplit>,
}

/// A distributed Krylov solve's split of the free unknowns: rank `r` owns those of
/// its slabs' slots (crate::distributed::Decomposition).
struct FreeSplit {
    part: Part,
    rows: RowSplit,
}

impl FreeSplit {
    fn new<const D: usize>(part: &Part, free: &[usize]) -> Result<Self, StaticError> {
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

type PatchScratch<const D: usize> = ([Vec<f64>; D], [Vec<f64>; D]);

/// What Krylov solves keep between calls.
struct KrylovState {
    free: Vec<usize>,
    mg: Multigrid,
    x: Vec<f64>,
    /// The intact-bond count of the multigrid's fine diagonal
    /// (Multigrid::set_fine_diagonal).
    softened_at: Option<u64>,
}

impl<const D: usize> StaticSolver<D> {
    /// Numbers the unknowns of `model` under `loading` and, for Krylov, builds the
    /// preconditioner. `Method::Auto` is resolved here, by the unknown count.
    pub fn new(
        model: &Model<D>,
        loading: &Loading<D>,
        method: Method,
        tol: f64,
    ) -> Result<Self, StaticError> {
        Self::new_on(model, loading, method, tol, None)
    }

    /// [`Self::new`] for this process's `part` of a distributed solve (every rank
    /// calls it; `None` on one process). Krylov only: `Auto` picks it, `Direct` is
    /// refused. The model must sweep that part only (crate::coupling::Model::split).
    pub fn new_on(
        model: &Model<D>,
        loading: &Loading<D>,
        method: Method,
        tol: f64,
        part: Option<&Part>,
    ) -> Result<Self, StaticError> {
        let pins = unconstrained_pins(model, loading);
        let dofs = number(model, loading, &pins)?;
        let fext = external(model, loading);
        let graded = model.graded.is_some();
        let method = match (method, part) {
            (Method::Krylov, _) if graded => {
                return Err(StaticError(
                    "static method krylov is not available with graded FEM (fem.coarsen): its multigrid works on the uniform lattice; use method = \"direct\" or \"auto\"".into(),
                ))
            }
            (Method::Auto, None) if graded => Method::Direct,
            (Method::Direct, Some(p)) => {
                return Err(StaticError(format!(
                    "static method direct is not available on {} ranks: use method = \"krylov\"",
                    p.dec.ranks
                )))
            }
            (Method::Auto, Some(_)) => Method::Krylov,
            (Method::Auto, None) if dofs.n <= AUTO_DIRECT_LIMIT => Method::Direct,
            (Method::Auto, None) => Method::Krylov,
            (m, _) => m,
        };
        let slots = model.slots();
        let free: Vec<usize> = (0..slots * D).filter(|&k| dofs.index[k] != FIXED).collect();
        let split = part.map(|p| FreeSplit::new::<D>(p, &free)).transpose()?;
        let krylov = (method == Method::Krylov).then(|| {
            let diag = diagonal(model);
            let diag_free: Vec<f64> = free.iter().map(|&k| diag[k]).collect();
            let fixed: Vec<bool> = (0..slots * D)
                .map(|k| dofs.index[k] == FIXED && model.kind[k / D] != NodeKind::Absent)
                .collect();
            let mut op = FreeOperator::new(model, free.clone(), split.as_ref());
            let mg = Multigrid::new(model, &dofs.index, &fixed, &diag_free, &mut op);
            KrylovState {
                x: vec![0.0; dofs.n],
                free,
                mg,
                softened_at: None,
            }
        });
        Ok(Self {
            pins: pins.len(),
            free_body: loading.constraints.is_empty(),
            dofs,
            fext,
            method,
            tol,
            krylov,
            shift: None,
            poll_signals: true,
            damage_aware: false,
            patch_scratch: None,
            split,
        })
    }

    /// Adds `eps` times the intact model's diagonal stiffness to every PD point's
    /// unknowns, so that the system stays nonsingular as bonds break: a PD point whose
    /// bonds all broke (or whose remaining bonds are collinear), or a fragment cut off
    /// from every support, would otherwise make K singular. They carry no load, so the
    /// shift holds them in place; elsewhere it changes the solution by about `eps`
    /// relative. For quasi-static fracture; plain linear statics use none.
    pub fn stabilise(&mut self, model: &Model<D>, eps: f64) {
        let diag = diagonal(model);
        let mut shift = vec![0.0; self.dofs.n];
        for (g, &k) in self.dofs.index.iter().enumerate() {
            if k != FIXED && model.kind[g / D] == NodeKind::Pd {
                shift[k as usize] = eps * diag[g];
            }
        }
        self.shift = Some(shift);
    }

    /// The last Krylov solution (the next solve's start), for checkpoints; empty for
    /// the direct method.
    pub fn warm_start(&self) -> &[f64] {
        self.krylov.as_ref().map_or(&[], |k| &k.x)
    }

    /// Restores [`Self::warm_start`] from a checkpoint.
    pub fn set_warm_start(&mut self, x: Vec<f64>) -> Result<(), StaticError> {
        match &mut self.krylov {
            Some(k) if x.len() == k.x.len() => {
                k.x = x;
                Ok(())
            }
            None if x.is_empty() => Ok(()),
            _ => Err(StaticError(
                "the checkpoint's solver state differs from the case's".into(),
            )),
        }
    }

    /// The relative residual that [`Self::solve`] asks of the Krylov method.
    pub fn tolerance(&self) -> f64 {
        self.tol
    }

    /// The method in use (never `Auto`).
    pub fn method(&self) -> Method {
        self.method
    }

    /// Unknowns after eliminating prescribed components.
    pub fn unknowns(&self) -> usize {
        self.dofs.n
    }

    /// Solves with the model's bonds as they are now.
    pub fn solve(&mut self, model: &Model<D>) -> Result<StaticSolution<D>, StaticError> {
        self.solve_to(model, self.tol)
    }

    /// Starts the next Krylov solve from `u` (m, per axis and slot) rather than from
    /// the last solution: after a local relaxation (solver::patch) it is the better
    /// guess. Nothing to do for the direct method.
    pub fn start_from(&mut self, u: &[Vec<f64>; D]) {
        if let Some(k) = &mut self.krylov {
            for (x, &g) in k.x.iter_mut().zip(&k.free) {
                *x = u[g % D][g / D];
            }
        }
    }

    /// Relaxes `u` (the displacement, m, per axis and slot) on the free components of
    /// the PD points in `spans` (slot ranges, each inside one row), everything else
    /// held: conjugate gradients with a Jacobi preconditioner on that block of the
    /// (stabilised) stiffness, which is symmetric and positive definite since it holds
    /// PD points only, until the block's residual has fallen by `tol`. Returns the
    /// iterations.
    pub fn relax_patch(
        &mut self,
        model: &Model<D>,
        u: &mut [Vec<f64>; D],
        spans: &[(usize, usize)],
        tol: f64,
    ) -> usize {
        let bonds = &model.bonds;
        let slots = model.slots();
        // The patch's unknowns: (slot, axis), their shift and inverse diagonal.
        let mut dof: Vec<(usize, usize)> = Vec::new();
        let mut sh: Vec<f64> = Vec::new();
        let mut inv_diag: Vec<f64> = Vec::new();
        for (a, b) in bonds.runs_in(spans) {
            for i in a..b {
                let diag = bonds.linear_diagonal(i);
                for (d, &dg) in diag.iter().enumerate() {
                    let k = self.dofs.index[i * D + d];
                    if k != FIXED {
                        let s = self.shift.as_ref().map_or(0.0, |s| s[k as usize]);
                        dof.push((i, d));
                        sh.push(s);
                        inv_diag.push(if dg + s > 0.0 { 1.0 / (dg + s) } else { 0.0 });
                    }
                }
            }
        }
        let n = dof.len();
        if n == 0 {
            return 0;
        }
        // Whole-lattice scratch, kept between calls (a patch is small, the lattice is
        // not) and left all zero again on return.
        let (full, f) = self.patch_scratch.get_or_insert_with(|| {
            (
                std::array::from_fn(|_| vec![0.0; slots]),
                std::array::from_fn(|_| vec![0.0; slots]),
            )
        });
        // Sequential sums: a patch is too small to share, and their order is fixed.
        let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
        // The residual b − K u on the patch, with u as it is everywhere.
        let mut r = vec![0.0; n];
        bonds.add_linear_forces_in(spans, u, f);
        for (k, (rk, &(i, d))) in r.iter_mut().zip(&dof).enumerate() {
            *rk = self.fext[i * D + d] + f[d][i] - sh[k] * u[d][i];
        }
        // y = K_pp x on the patch (x held in `full`, zero elsewhere).
        let apply = |x: &[f64], y: &mut [f64], full: &mut [Vec<f64>; D], f: &mut [Vec<f64>; D]| {
            for (&(i, d), &v) in dof.iter().zip(x) {
                full[d][i] = v;
                f[d][i] = 0.0;
            }
            bonds.add_linear_forces_in(spans, full, f);
            for (k, (yk, &(i, d))) in y.iter_mut().zip(&dof).enumerate() {
                *yk = -f[d][i] + sh[k] * x[k];
            }
        };
        let r0 = dot(&r, &r).sqrt();
        let mut x = vec![0.0; n];
        let mut it = 0;
        if r0 > 0.0 {
            let mut z: Vec<f64> = r.iter().zip(&inv_diag).map(|(a, b)| a * b).collect();
            let mut p = z.clone();
            let mut q = vec![0.0; n];
            let mut rz = dot(&r, &z);
            while it < 10 * n {
                it += 1;
                apply(&p, &mut q, full, f);
                let alpha = rz / dot(&p, &q);
                for k in 0..n {
                    x[k] += alpha * p[k];
                    r[k] -= alpha * q[k];
                }
                if dot(&r, &r).sqrt() <= tol * r0 {
                    break;
                }
                for k in 0..n {
                    z[k] = r[k] * inv_diag[k];
                }
                let rz_new = dot(&r, &z);
                let beta = rz_new / rz;
                rz = rz_new;
                for k in 0..n {
                    p[k] = z[k] + beta * p[k];
                }
            }
        }
        for (&(i, d), &v) in dof.iter().zip(&x) {
            u[d][i] += v;
            full[d][i] = 0.0;
        }
        for (a, b) in bonds.runs_in(spans) {
            for fd in f.iter_mut() {
                fd[a..b].iter_mut().for_each(|v| *v = 0.0);
            }
        }
        it
    }

    /// [`Self::solve`] to the relative residual `tol` instead of the solver's own (the
    /// direct method is exact whatever `tol` is).
    pub fn solve_to(
        &mut self,
        model: &Model<D>,
        tol: f64,
    ) -> Result<StaticSolution<D>, StaticError> {
        let t0 = Instant::now();
        let (dofs, fext, method) = (&self.dofs, &self.fext, self.method);
        let shift = self.shift.as_deref();
        let (x, nonzeros, iterations) = match &mut self.krylov {
            None => {
                let csr = assemble(model, dofs, shift);
                if self.poll_signals && crate::signal::requested() {
                    return Err(interrupted("assembly"));
                }
                let b: Vec<f64> = (0..model.slots() * D)
                    .filter(|&k| dofs.index[k] != FIXED)
                    .zip(&csr.rhs_prescribed)
                    .map(|(k, r)| fext[k] + r)
                    .collect();
                let (n, nnz) = (dofs.n, csr.val.len());
                let x = if self.poll_signals {
                    interruptible("direct factorisation", move || lu_solve(&csr, n, &b))?
                } else {
                    lu_solve(&csr, n, &b)?
                };
                (x, nnz, 0)
            }
            Some(k) => {
                let intact = model.bonds.state.count_intact();
                if self.damage_aware && k.softened_at != Some(intact) {
                    let diag: Vec<f64> = k
                        .free
                        .iter()
                        .map(|&g| match model.kind[g / D] {
                            NodeKind::Pd => model.bonds.linear_diagonal(g / D)[g % D],
                            _ => 0.0,
                        })
                        .collect();
                    k.mg.set_fine_diagonal(&diag);
                    k.softened_at = Some(intact);
                }
                let it = bicgstab(
                    model,
                    dofs,
                    fext,
                    tol,
                    (&k.mg, &k.free, shift, self.split.as_ref()),
                    self.poll_signals,
                    &mut k.x,
                )?;
                (k.x.clone(), 0, it)
            }
        };
        let mut u = scatter(model, dofs, &x);
        let part = self.split.as_ref().map(|s| &s.part);
        if let Some(p) = part {
            let mut planes: Vec<&mut [f64]> = u.iter_mut().map(|v| v.as_mut_slice()).collect();
            ops::exchange(p, &mut planes);
        }
        // Of the system solved: with the stabilisation shift where there is one.
        let rel = residual(model, dofs, fext, &u, (shift, part));
        // The iteration's own residual can drift from the true one; a direct solve of a
        // nearly singular matrix returns garbage with a small pivot. Either way: say so.
        let limit = match method {
            Method::Direct => 1e-6,
            _ => (1e3 * tol).max(1e-8),
        };
        if !(rel <= limit) {
            return Err(StaticError(format!(
                "the {method:?} solve ended with a true relative residual of {rel:.2e} (limit {limit:.0e}): the stiffness is singular or nearly so; look for parts that can move freely (a region cut off by a crack or hole, or too few displacement constraints)"
            )));
        }
        // On several processes `u` holds this one's slabs only: the caller removes the
        // rigid motion once the field is gathered.
        if self.free_body && part.is_none() {
            remove_rigid_motion(model, &mut u);
        }
        Ok(StaticSolution {
            u,
            method,
            unknowns: dofs.n,
            nonzeros,
            iterations,
            relative_residual: rel,
            rigid_modes_removed: self.free_body,
            pinned: self.pins,
            wall_s: t0.elapsed().as_secs_f64(),
        })
    }
}

fn lu_solve(csr: &Csr, n: usize, b: &[f64]) -> Result<Vec<f64>, StaticError> {
    use faer::dyn_stack::{MemBuffer, MemStack};
    use faer::sparse::linalg::lu::{factorize_symbolic_lu, LuSymbolicParams, NumericLu};
    use faer::sparse::linalg::SymbolicSupernodalParams;
    use faer::sparse::{SparseRowMatRef, SymbolicSparseRowMatRef};
    let singular = |e: &dyn std::fmt::Debug| {
        StaticError(format!(
            "the stiffness matrix is singular ({e:?}): part of the body can move freely; add displacement constraints or remove floating pieces"
        ))
    };
    let sym = SymbolicSparseRowMatRef::new_checked(n, n, &csr.row_ptr, None, &csr.col);
    let a = SparseRowMatRef::new(sym, &csr.val)
        .to_col_major()
        .map_err(|e| singular(&e))?;
    // Larger supernodes than faer's default amalgamation: a lattice stencil has ~50
    // entries a row, so the factor is dense in blocks anyway, and bigger dense blocks
    // run faster (about 20 % less numeric time on example 1, docs/performance.md).
    let relax: &[(usize, f64)] = &[(8, 1.0), (32, 0.8), (128, 0.3), (usize::MAX, 0.1)];
    let params = LuSymbolicParams {
        supernodal_params: SymbolicSupernodalParams { relax: Some(relax) },
        ..Default::default()
    };
    let symbolic = factorize_symbolic_lu(a.symbolic(), params).map_err(|e| singular(&e))?;
    // faer's parallel supernodal LU loses to its sequential one up to this size on
    // the 2-core machine (example 1: 0.86 s against 0.96 s, mean of 6 alternating
    // runs; 80,000 unknowns: 6.0 s against 7.9 s): the supernodes of a 2D stencil
    // matrix are too small for the synchronisation to pay. Larger systems go parallel.
    let par = if n <= AUTO_DIRECT_LIMIT {
        faer::Par::Seq
    } else {
        faer::get_global_parallelism()
    };
    let mut mem = MemBuffer::new(
        symbolic
            .factorize_numeric_lu_scratch::<f64>(par, Default::default())
            .or(symbolic.solve_in_place_scratch::<f64>(1, par)),
    );
    let mut numeric = NumericLu::<usize, f64>::new();
    let lu = symbolic
        .factorize_numeric_lu(
            &mut numeric,
            a.as_ref(),
            par,
            MemStack::new(&mut mem),
            Default::default(),
        )
        .map_err(|e| singular(&e))?;
    let mut x = faer::Mat::<f64>::from_fn(n, 1, |i, _| b[i]);
    lu.solve_in_place_with_conj(faer::Conj::No, x.as_mut(), par, MemStack::new(&mut mem));
    let out: Vec<f64> = (0..n).map(|i| x[(i, 0)]).collect();
    if out.iter().any(|v| !v.is_finite()) {
        return Err(StaticError(
            "the direct solve produced non-finite values: the stiffness is singular".into(),
        ));
    }
    Ok(out)
}

/// Diagonal of K per `slot·D + d` (N/m), for the multigrid's fine-level Jacobi sweeps.
fn diagonal<const D: usize>(model: &Model<D>) -> Vec<f64> {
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
struct FreeOperator<'a, const D: usize> {
    model: &'a Model<D>,
    free: Vec<usize>,
    /// The free unknowns this process computes: all of them on one process.
    rows: Range<usize>,
    split: Option<&'a FreeSplit>,
    full: [Vec<f64>; D],
    fint: [Vec<f64>; D],
    /// Per free unknown: a diagonal stabilisation (StaticSolver::stabilise).
    shift: Option<Vec<f64>>,
    /// See [`free_chunks`].
    chunks: Vec<(usize, usize)>,
}

impl<'a, const D: usize> FreeOperator<'a, D> {
    fn new(model: &'a Model<D>, free: Vec<usize>, split: Option<&'a FreeSplit>) -> Self {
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
const CHUNK: usize = 16384;

/// Splits the full planes from slot `base` on into the slot ranges of the free-unknown
/// chunks `chunks` (`[lo, hi)` ranges of `free`, cut at slot boundaries): `(lo, hi,
/// first slot, its slices)`.
fn split_planes<'a>(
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
fn free_chunks(free: &[usize], d: usize) -> Vec<(usize, usize)> {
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
fn bicgstab<const D: usize>(
    model: &Model<D>,
    dofs: &Dofs,
    fext: &[f64],
    tol: f64,
    (mg, free, shift, split): (&Multigrid, &[usize], Option<&[f64]>, Option<&FreeSplit>),
    poll_signals: bool,
    x: &mut [f64],
) -> Result<usize, StaticError> {
    let n = dofs.n;
    let mut op = FreeOperator::new(model, free.to_vec(), split);
    // The unknowns this process updates: all of them on one process.
    let rows = op.rows.clone();
    op.shift = shift.map(|s| s.to_vec());
    let precond = |op: &mut FreeOperator<'_, D>, x: &[f64], y: &mut [f64]| {
        mg.apply(op, x, y);
    };
    let apply = |op: &mut FreeOperator<'_, D>, x: &[f64], y: &mut [f64]| op.apply(x, y);
    // b = f_free + F_int(u_prescribed)
    let fp = prescribed_forces(model, dofs);
    let b: Vec<f64> = free.iter().map(|&g| fext[g] + fp[g % D][g / D]).collect();
    let bnorm = op.dot(&b, &b).sqrt();
    if bnorm == 0.0 {
        x.iter_mut().for_each(|v| *v = 0.0);
        return Ok(0);
    }
    // Start from the given x (the last solution, when bonds have broken since).
    let mut r = vec![0.0; n];
    apply(&mut op, x, &mut r);
    for k in rows.clone() {
        r[k] = b[k] - r[k];
    }
    if op.dot(&r, &r).sqrt() / bnorm < tol {
        return Ok(0);
    }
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
        precond(&mut op, &p, &mut y);
        apply(&mut op, &y, &mut v);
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
        precond(&mut op, &s, &mut z);
        apply(&mut op, &z, &mut t);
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
