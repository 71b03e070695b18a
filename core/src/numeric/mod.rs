//! The numeric ground floor: sums whose bits do not depend on the thread count (a fixed
//! tree of [`CHUNK`]-element partial sums), exact sums that do not depend on any order
//! ([`ExactSum`]), and dense elimination for the tiny bordered systems of the static
//! solvers; which compiled form of a hot loop runs ([`simd`]). Nothing here knows the
//! lattice or the model.

use rayon::prelude::*;

mod exact_sum;
pub mod simd;
pub use exact_sum::ExactSum;

/// Elements per partial sum: the summation tree is fixed by this, not by the threads.
pub const CHUNK: usize = 4096;

/// `Σ a_i b_i`, the same bits for any number of threads.
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    let parts: Vec<f64> = a
        .par_chunks(CHUNK)
        .zip(b.par_chunks(CHUNK))
        .map(|(x, y)| x.iter().zip(y).map(|(p, q)| p * q).sum())
        .collect();
    parts.iter().sum()
}

/// `Σ f(i)` over `0..n`, the same bits for any number of threads.
pub fn sum_by(n: usize, f: impl Fn(usize) -> f64 + Sync + Send) -> f64 {
    let chunks = n.div_ceil(CHUNK);
    let parts: Vec<f64> = (0..chunks)
        .into_par_iter()
        .map(|c| (c * CHUNK..((c + 1) * CHUNK).min(n)).map(&f).sum())
        .collect();
    parts.iter().sum()
}

/// Max of `f(i)` over `0..n` (exact in any order).
pub fn max_by(n: usize, f: impl Fn(usize) -> f64 + Sync + Send) -> f64 {
    (0..n).into_par_iter().map(f).reduce(|| 0.0, f64::max)
}

/// Solves the small dense system `A x = b` (row-major `n × n`) by Gaussian
/// elimination with partial pivoting. Returns `None` if singular.
pub fn solve_dense(mut a: Vec<f64>, mut b: Vec<f64>) -> Option<Vec<f64>> {
    let n = b.len();
    for c in 0..n {
        let p = (c..n).max_by(|&i, &j| a[i * n + c].abs().total_cmp(&a[j * n + c].abs()))?;
        if a[p * n + c] == 0.0 {
            return None;
        }
        for k in 0..n {
            a.swap(c * n + k, p * n + k);
        }
        b.swap(c, p);
        for r in c + 1..n {
            let f = a[r * n + c] / a[c * n + c];
            for k in c..n {
                a[r * n + k] -= f * a[c * n + k];
            }
            b[r] -= f * b[c];
        }
    }
    let mut x = vec![0.0; n];
    for r in (0..n).rev() {
        let s: f64 = (r + 1..n).map(|k| a[r * n + k] * x[k]).sum();
        x[r] = (b[r] - s) / a[r * n + r];
    }
    Some(x)
}
