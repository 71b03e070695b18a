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

mod assembly;
mod direct;
mod ilu;
mod krylov;
pub mod mesh;
mod rigid;

pub use assembly::assembled_force;
use assembly::*;
use direct::lu_solve;
use krylov::*;
pub use mesh::{mesh_direct_limit, solve_mesh, MeshSolution};
use rigid::*;
pub use rigid::{remove_rigid_motion, RigidFit};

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

type PatchScratch<const D: usize> = ([Vec<f64>; D], [Vec<f64>; D]);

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
        let krylov = if method == Method::Krylov {
            let diag = diagonal(model);
            let diag_free: Vec<f64> = free.iter().map(|&k| diag[k]).collect();
            let fixed: Vec<bool> = (0..slots * D)
                .map(|k| dofs.index[k] == FIXED && model.kind[k / D] != NodeKind::Absent)
                .collect();
            let mut op = FreeOperator::new(model, free.clone(), split.as_ref());
            let mg = Multigrid::new(model, &dofs.index, &fixed, &diag_free, &mut op)
                .ok_or_else(|| interrupted("Krylov setup"))?;
            Some(KrylovState {
                x: vec![0.0; dofs.n],
                free,
                mg,
                softened_at: None,
                recycle: None,
            })
        } else {
            None
        };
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

    /// The relative residual `‖b − K u‖/‖b‖` of `u` (m, per axis and slot) over the free
    /// components, of the system this solver solves (with its stabilisation shift), as
    /// a solve reports it: two operator applications.
    pub fn relative_residual(&self, model: &Model<D>, u: &[Vec<f64>; D]) -> f64 {
        let part = self.split.as_ref().map(|s| &s.part);
        residual(
            model,
            &self.dofs,
            &self.fext,
            u,
            (self.shift.as_deref(), part),
        )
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

    /// Keeps the corrections of the latest `keep` Krylov solves and starts each solve
    /// from the least-residual combination of them (krylov::Recycle): for a sequence of solves of a model whose bonds break
    /// a few at a time. One process only (the products are of the whole model); 0 or a
    /// distributed solve: off.
    pub fn recycle(&mut self, keep: usize) {
        if let Some(k) = &mut self.krylov {
            k.recycle = (keep > 0 && self.split.is_none()).then(|| Recycle::new(keep));
        }
    }

    /// Forgets the kept corrections (see [`Self::recycle`]).
    pub fn forget_recycled(&mut self) {
        if let Some(rc) = self.krylov.as_mut().and_then(|k| k.recycle.as_mut()) {
            rc.clear();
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
                    (&mut k.x, k.recycle.as_mut()),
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
