//! An iterative solve for assembled matrices of any sparsity (a mesh's): BiCGSTAB with
//! an incomplete LU factor of no fill, ILU(0), as the preconditioner. The lattice's
//! Krylov path has a geometric multigrid instead, which needs the lattice's levels; a
//! mesh has none. ILU(0) works on any matrix whose pivots stay away from zero, which
//! the coupled matrix's do (its diagonal blocks are an element's or a bond family's
//! stiffness). The factor and the triangular solves are serial and in row order, and
//! the inner products use the fixed-order sums of `crate::numeric`, so the iterations are
//! the same bits on any thread count.

use super::{Csr, StaticError};
use rayon::prelude::*;

/// ILU(0) of a CSR matrix (columns ascending in each row): L (unit diagonal) and U in
/// the matrix's own pattern.
pub(super) struct Ilu0 {
    row_ptr: Vec<usize>,
    col: Vec<usize>,
    val: Vec<f64>,
    /// Per row, the position of its diagonal entry.
    diag: Vec<usize>,
}

impl Ilu0 {
    pub(super) fn new(a: &Csr, n: usize) -> Result<Self, StaticError> {
        let (row_ptr, col) = (a.row_ptr.clone(), a.col.clone());
        let mut val = a.val.clone();
        let mut diag = vec![usize::MAX; n];
        for i in 0..n {
            for p in row_ptr[i]..row_ptr[i + 1] {
                if col[p] == i {
                    diag[i] = p;
                }
            }
            if diag[i] == usize::MAX {
                return Err(StaticError(format!(
                    "row {i} of the matrix has no diagonal entry"
                )));
            }
        }
        // Where column j sits in the row being factored (usize::MAX: not there).
        let mut at = vec![usize::MAX; n];
        for i in 0..n {
            let (s, e) = (row_ptr[i], row_ptr[i + 1]);
            for p in s..e {
                at[col[p]] = p;
            }
            for p in s..e {
                let k = col[p];
                if k >= i {
                    break;
                }
                let pivot = val[diag[k]];
                if pivot.abs() < f64::MIN_POSITIVE {
                    return Err(StaticError(format!(
                        "the incomplete factor has a zero pivot at row {k}"
                    )));
                }
                let l = val[p] / pivot;
                val[p] = l;
                for q in diag[k] + 1..row_ptr[k + 1] {
                    let t = at[col[q]];
                    if t != usize::MAX {
                        val[t] -= l * val[q];
                    }
                }
            }
            for p in s..e {
                at[col[p]] = usize::MAX;
            }
        }
        Ok(Self {
            row_ptr,
            col,
            val,
            diag,
        })
    }

    /// z = (LU)⁻¹ r.
    fn solve(&self, r: &[f64], z: &mut [f64]) {
        let n = r.len();
        for i in 0..n {
            let mut s = r[i];
            for p in self.row_ptr[i]..self.diag[i] {
                s -= self.val[p] * z[self.col[p]];
            }
            z[i] = s;
        }
        for i in (0..n).rev() {
            let mut s = z[i];
            for p in self.diag[i] + 1..self.row_ptr[i + 1] {
                s -= self.val[p] * z[self.col[p]];
            }
            z[i] = s / self.val[self.diag[i]];
        }
    }
}

fn apply(a: &Csr, x: &[f64], y: &mut [f64]) {
    y.par_iter_mut().enumerate().for_each(|(i, yi)| {
        *yi = (a.row_ptr[i]..a.row_ptr[i + 1])
            .map(|p| a.val[p] * x[a.col[p]])
            .sum();
    });
}

/// What an iterative solve did.
pub(super) struct Iterated {
    pub(super) x: Vec<f64>,
    pub(super) iterations: u64,
}

/// Solves `A x = b` to `‖b − A x‖ ≤ tolerance ‖b‖` by right-preconditioned BiCGSTAB,
/// from `x0` (zero if `None`).
pub(super) fn bicgstab_ilu(
    a: &Csr,
    n: usize,
    b: &[f64],
    tolerance: f64,
    x0: Option<Vec<f64>>,
) -> Result<Iterated, StaticError> {
    let m = Ilu0::new(a, n)?;
    bicgstab_with(a, (b, tolerance), x0, |r, z| m.solve(r, z), MAX_ITERATIONS)
}

/// Iterations after which BiCGSTAB gives up.
const MAX_ITERATIONS: u64 = 20_000;

/// Solves `A x = b` to `‖b − A x‖ ≤ tolerance ‖b‖` by BiCGSTAB right-preconditioned with
/// `precondition(r, z)` (z ≈ A⁻¹ r), from `x0` (zero if `None`), in at most
/// `max_iterations`.
pub(super) fn bicgstab_with(
    a: &Csr,
    (b, tolerance): (&[f64], f64),
    x0: Option<Vec<f64>>,
    mut precondition: impl FnMut(&[f64], &mut [f64]),
    max_iterations: u64,
) -> Result<Iterated, StaticError> {
    let n = b.len();
    let dot = |u: &[f64], v: &[f64]| crate::numeric::dot(u, v);
    let bnorm = dot(b, b).sqrt();
    let mut x = x0.unwrap_or_else(|| vec![0.0; n]);
    if bnorm == 0.0 {
        return Ok(Iterated {
            x: vec![0.0; n],
            iterations: 0,
        });
    }
    let mut r = b.to_vec();
    if x.iter().any(|&v| v != 0.0) {
        let mut ax = vec![0.0; n];
        apply(a, &x, &mut ax);
        r.iter_mut().zip(&ax).for_each(|(r, ax)| *r -= ax);
        if dot(&r, &r).sqrt() <= tolerance * bnorm {
            return Ok(Iterated { x, iterations: 0 });
        }
    }
    let r0 = r.clone();
    let (mut rho, mut alpha, mut omega) = (1.0, 1.0, 1.0);
    let (mut v, mut p) = (vec![0.0; n], vec![0.0; n]);
    let (mut ph, mut sh, mut t) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
    for it in 1..=max_iterations {
        if crate::signal::requested() {
            return Err(super::interrupted("iterative solve"));
        }
        let rho_new = dot(&r0, &r);
        if rho_new == 0.0 {
            return Err(StaticError("BiCGSTAB broke down (ρ = 0)".into()));
        }
        let beta = (rho_new / rho) * (alpha / omega);
        rho = rho_new;
        p.par_iter_mut()
            .zip(&r)
            .zip(&v)
            .for_each(|((p, r), v)| *p = r + beta * (*p - omega * v));
        precondition(&p, &mut ph);
        apply(a, &ph, &mut v);
        alpha = rho / dot(&r0, &v);
        // s = r − α v, kept in r.
        r.par_iter_mut().zip(&v).for_each(|(r, v)| *r -= alpha * v);
        if dot(&r, &r).sqrt() <= tolerance * bnorm {
            x.par_iter_mut().zip(&ph).for_each(|(x, p)| *x += alpha * p);
            return Ok(Iterated { x, iterations: it });
        }
        precondition(&r, &mut sh);
        apply(a, &sh, &mut t);
        omega = dot(&t, &r) / dot(&t, &t);
        x.par_iter_mut()
            .zip(&ph)
            .zip(&sh)
            .for_each(|((x, p), s)| *x += alpha * p + omega * s);
        r.par_iter_mut().zip(&t).for_each(|(r, t)| *r -= omega * t);
        if dot(&r, &r).sqrt() <= tolerance * bnorm {
            return Ok(Iterated { x, iterations: it });
        }
    }
    Err(StaticError(format!(
        "BiCGSTAB did not reach the relative residual {tolerance:e} in {max_iterations} iterations"
    )))
}
