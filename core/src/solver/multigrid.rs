//! Geometric multigrid: the preconditioner of the Krylov static solve.
//!
//! Level 0 is the model's own operator (bonds and elements, applied matrix-free).
//! Levels 1, 2, … are Q1 elasticity on lattices of spacing 2Δ, 4Δ, … with the model's
//! E and ν: at wavelengths long against the horizon the bond-based operator is the
//! Navier–Cauchy one with those constants (docs/model.md §1), and nested Q1 grids are
//! Galerkin-consistent with linear interpolation, so each coarse level corrects the
//! smooth error that its finer level's Jacobi sweeps leave. The short wavelengths that
//! differ (the nonlocal and the lattice terms) are just those the sweeps remove: at high
//! wavenumber a PD row is dominated by its diagonal.
//!
//! Transfers are (bi/tri)linear interpolation `P` and its transpose. Each node of a
//! level belongs to the coarse cell at `⌊m/2⌋` along every axis; a coarse node is a
//! corner of a cell that holds a finer node. A finer node's prescribed or pinned
//! component fixes the nearest coarse one, so the coarse problems are constrained like
//! the fine one. The coarsest level (at most [`BOTTOM_DOFS`] unknowns) is solved by a
//! sparse LU.
//!
//! On several processes (crate::distributed) each computes its own rows of the fine
//! level: its Jacobi sweeps, its residual, its rows of the restriction (which read one
//! coarse cell into its neighbours' rows, shared by [`Operator::share`]) and of the
//! prolongation. The restricted residual is gathered and every process runs the coarse
//! levels, which hold a quarter (2D) or an eighth (3D) of the unknowns and a fraction
//! of the fine level's nonzeros, on the whole vector; the result is the one-process
//! one to the bit.

use crate::coupling::Model;
use crate::fem::LatticeElement;
use crate::material::Setting;
use rayon::prelude::*;
use std::ops::Range;

/// Unknowns at which coarsening stops and the level is factored.
pub const BOTTOM_DOFS: usize = 2000;

/// Jacobi sweeps before and after each coarse correction.
const SWEEPS: usize = 2;

/// A CSR matrix (`rows × cols`).
#[derive(Clone, Debug, Default)]
struct Sparse {
    rows: usize,
    cols: usize,
    ptr: Vec<usize>,
    idx: Vec<u32>,
    val: Vec<f64>,
    /// `val` rounded to single precision, which products use: a coarse level only
    /// preconditions, and its products are bound by memory traffic (a third less).
    val32: Vec<f32>,
}

impl Sparse {
    /// The matrix whose rows the nodes `0..nodes` give in turn: `rows_of(i, out)`
    /// writes node `i`'s rows (up to three, as (column, value) lists, each empty on
    /// entry) into `out` and returns how many. Entries of one column are summed in the
    /// order they came. Chunks of nodes run in parallel, each reusing its row buffers:
    /// the fine level's rows number in the millions, and a setup that allocated each
    /// one took seconds.
    fn from_node_rows<F>(nodes: usize, cols: usize, rows_of: F) -> Self
    where
        F: Fn(usize, &mut [Vec<(u32, f64)>]) -> usize + Sync,
    {
        const CHUNK: usize = 4096;
        let chunks: Vec<(Vec<usize>, Vec<u32>, Vec<f64>)> = (0..nodes.div_ceil(CHUNK))
            .into_par_iter()
            .map(|c| {
                let mut out: Vec<Vec<(u32, f64)>> = vec![Vec::new(); 3];
                let (mut lens, mut idx, mut val) = (Vec::new(), Vec::new(), Vec::new());
                for i in c * CHUNK..((c + 1) * CHUNK).min(nodes) {
                    out.iter_mut().for_each(Vec::clear);
                    let k = rows_of(i, &mut out);
                    for row in &mut out[..k] {
                        // Stable: equal columns sum in the order they came.
                        row.sort_by_key(|e| e.0);
                        let start = idx.len();
                        for &(c, v) in row.iter() {
                            if idx.len() > start && idx[idx.len() - 1] == c {
                                *val.last_mut().expect("non-empty") += v;
                            } else {
                                idx.push(c);
                                val.push(v);
                            }
                        }
                        lens.push(idx.len() - start);
                    }
                }
                (lens, idx, val)
            })
            .collect();
        let rows = chunks.iter().map(|c| c.0.len()).sum();
        let nnz = chunks.iter().map(|c| c.1.len()).sum();
        let mut ptr = Vec::with_capacity(rows + 1);
        ptr.push(0);
        let (mut idx, mut val) = (Vec::with_capacity(nnz), Vec::with_capacity(nnz));
        for (lens, i, v) in chunks {
            for l in lens {
                ptr.push(ptr[ptr.len() - 1] + l);
            }
            idx.extend(i);
            val.extend(v);
        }
        let val32 = val.iter().map(|&v| v as f32).collect();
        Self {
            rows,
            cols,
            ptr,
            idx,
            val,
            val32,
        }
    }

    /// `y = A x`.
    fn apply(&self, x: &[f64], y: &mut [f64]) {
        self.apply_rows(0..self.rows, x, y);
    }

    /// Rows `rows` of `A x` into `y` (`rows.len()` long).
    fn apply_rows(&self, rows: Range<usize>, x: &[f64], y: &mut [f64]) {
        y.par_iter_mut().enumerate().for_each(|(t, yr)| {
            let r = rows.start + t;
            let mut s = 0.0;
            for k in self.ptr[r]..self.ptr[r + 1] {
                s += f64::from(self.val32[k]) * x[self.idx[k] as usize];
            }
            *yr = s;
        });
    }

    /// `y += A x` on rows `rows` of `y`.
    fn add_apply(&self, rows: Range<usize>, x: &[f64], y: &mut [f64]) {
        let start = rows.start;
        y[rows].par_iter_mut().enumerate().for_each(|(t, yr)| {
            let r = start + t;
            for k in self.ptr[r]..self.ptr[r + 1] {
                *yr += f64::from(self.val32[k]) * x[self.idx[k] as usize];
            }
        });
    }

    /// `Aᵀ`, by counting: each of its rows comes out sorted, and holds each column once
    /// as `A`'s rows hold each of theirs once.
    fn transpose(&self) -> Self {
        let nnz = self.idx.len();
        let mut ptr = vec![0usize; self.cols + 1];
        for &c in &self.idx {
            ptr[c as usize + 1] += 1;
        }
        for c in 0..self.cols {
            ptr[c + 1] += ptr[c];
        }
        let mut next = ptr[..self.cols].to_vec();
        let (mut idx, mut val) = (vec![0u32; nnz], vec![0.0; nnz]);
        for r in 0..self.rows {
            for k in self.ptr[r]..self.ptr[r + 1] {
                let c = self.idx[k] as usize;
                idx[next[c]] = r as u32;
                val[next[c]] = self.val[k];
                next[c] += 1;
            }
        }
        let val32 = val.iter().map(|&v| v as f32).collect();
        Self {
            rows: self.cols,
            cols: self.rows,
            ptr,
            idx,
            val,
            val32,
        }
    }

    fn diagonal(&self) -> Vec<f64> {
        (0..self.rows)
            .map(|r| {
                (self.ptr[r]..self.ptr[r + 1])
                    .find(|&k| self.idx[k] as usize == r)
                    .map_or(0.0, |k| self.val[k])
            })
            .collect()
    }
}

/// The nodes of one level: which are there, and the number of each unknown.
struct Geometry<const D: usize> {
    dims: [usize; D],
    /// Per node: there is one.
    active: Vec<bool>,
    /// Per `node·D + d`: the unknown's number, or `FREE_NONE` if fixed or absent.
    dof: Vec<u32>,
    /// Per `node·D + d`: prescribed or pinned.
    fixed: Vec<bool>,
}

const FREE_NONE: u32 = u32::MAX;

fn node_of<const D: usize>(dims: &[usize; D], m: [usize; D]) -> usize {
    let mut s = 0;
    for d in (0..D).rev() {
        s = s * dims[d] + m[d];
    }
    s
}

fn index_of<const D: usize>(dims: &[usize; D], mut node: usize) -> [usize; D] {
    let mut m = [0; D];
    for d in 0..D {
        m[d] = node % dims[d];
        node /= dims[d];
    }
    m
}

impl<const D: usize> Geometry<D> {
    fn numbered(dims: [usize; D], active: Vec<bool>, fixed: Vec<bool>) -> Self {
        let mut dof = vec![FREE_NONE; active.len() * D];
        let mut n = 0u32;
        for (i, &a) in active.iter().enumerate() {
            for d in 0..D {
                if a && !fixed[i * D + d] {
                    dof[i * D + d] = n;
                    n += 1;
                }
            }
        }
        Self {
            dims,
            active,
            dof,
            fixed,
        }
    }

    fn unknowns(&self) -> usize {
        self.dof.iter().filter(|&&k| k != FREE_NONE).count()
    }

    /// The next coarser level, its cells, and the interpolation from it to this one.
    fn coarsen(&self) -> (Geometry<D>, Vec<usize>, Sparse) {
        let dims_c: [usize; D] = std::array::from_fn(|d| self.dims[d] / 2 + 1);
        let cells_per: [usize; D] = std::array::from_fn(|d| dims_c[d] - 1);
        let nodes_c: usize = dims_c.iter().product();
        let mut cell_on = vec![false; cells_per.iter().product()];
        let mut fixed_c = vec![false; nodes_c * D];
        for (i, _) in self.active.iter().enumerate().filter(|(_, &a)| a) {
            let m = index_of(&self.dims, i);
            let cell: [usize; D] = std::array::from_fn(|d| (m[d] / 2).min(cells_per[d] - 1));
            cell_on[node_of(&cells_per, cell)] = true;
            let near: [usize; D] = std::array::from_fn(|d| m[d] / 2);
            for d in 0..D {
                if self.fixed[i * D + d] {
                    fixed_c[node_of(&dims_c, near) * D + d] = true;
                }
            }
        }
        let mut active_c = vec![false; nodes_c];
        let cells: Vec<usize> = (0..cell_on.len()).filter(|&c| cell_on[c]).collect();
        for &c in &cells {
            let m = index_of(&cells_per, c);
            for corner in 0..(1usize << D) {
                let n: [usize; D] = std::array::from_fn(|d| m[d] + ((corner >> d) & 1));
                active_c[node_of(&dims_c, n)] = true;
            }
        }
        let coarse = Geometry::numbered(dims_c, active_c, fixed_c);
        // Interpolation: rows are this level's unknowns.
        let rows_of = |i: usize, out: &mut [Vec<(u32, f64)>]| {
            let m = index_of(&self.dims, i);
            let mut k = 0;
            for d in 0..D {
                if self.dof[i * D + d] == FREE_NONE {
                    continue;
                }
                let row = &mut out[k];
                k += 1;
                for corner in 0..(1usize << D) {
                    let mut w = 1.0;
                    let mut n = [0usize; D];
                    for a in 0..D {
                        let up = (corner >> a) & 1;
                        if m[a] % 2 == 0 {
                            if up == 1 {
                                w = 0.0;
                            }
                            n[a] = m[a] / 2;
                        } else {
                            w *= 0.5;
                            n[a] = (m[a] - 1) / 2 + up;
                        }
                    }
                    if w == 0.0 {
                        continue;
                    }
                    let k = coarse.dof[node_of(&dims_c, n) * D + d];
                    if k != FREE_NONE {
                        row.push((k, w));
                    }
                }
            }
            k
        };
        let p = Sparse::from_node_rows(self.active.len(), coarse.unknowns(), rows_of);
        (coarse, cells, p)
    }

    /// Q1 elasticity on this level's `cells` (indices into the cell grid), for
    /// elements of size `h`.
    fn elasticity(&self, cells: &[usize], setting: Setting, e: f64, nu: f64, h: f64) -> Sparse {
        let el = LatticeElement::<D>::new(setting, e, nu, h);
        let nd = el.dofs();
        let cells_per: [usize; D] = std::array::from_fn(|d| self.dims[d] - 1);
        let mut cell_on = vec![false; cells_per.iter().product()];
        for &c in cells {
            cell_on[c] = true;
        }
        // A cell's unknowns in the element's order (corner by corner): at most 8 × 3.
        let cell_dofs = |c: usize, dofs: &mut [u32; 24]| {
            let m = index_of(&cells_per, c);
            for (k, corner) in el.corners.iter().enumerate() {
                let n: [usize; D] = std::array::from_fn(|d| m[d] + corner[d] as usize);
                let node = node_of(&self.dims, n);
                for d in 0..D {
                    dofs[k * D + d] = self.dof[node * D + d];
                }
            }
        };
        // Each node gathers its rows from the cells around it, in ascending cell order:
        // the order a scatter over `cells` pushes them in, so the sums are the same.
        let rows_of = |i: usize, out: &mut [Vec<(u32, f64)>]| {
            let m = index_of(&self.dims, i);
            let mut around = [(0usize, 0usize); 8];
            let mut count = 0;
            'corners: for (a, corner) in el.corners.iter().enumerate() {
                let mut c = [0usize; D];
                for d in 0..D {
                    let k = m[d] as i64 - i64::from(corner[d]);
                    if k < 0 || k as usize >= cells_per[d] {
                        continue 'corners;
                    }
                    c[d] = k as usize;
                }
                let c = node_of(&cells_per, c);
                if cell_on[c] {
                    around[count] = (c, a);
                    count += 1;
                }
            }
            let around = &mut around[..count];
            around.sort_unstable();
            let mut dofs = [[FREE_NONE; 24]; 8];
            for (&(c, _), dofs) in around.iter().zip(dofs.iter_mut()) {
                cell_dofs(c, dofs);
            }
            let mut k = 0;
            for d in 0..D {
                if self.dof[i * D + d] == FREE_NONE {
                    continue;
                }
                let row = &mut out[k];
                k += 1;
                for (&(_, a), dofs) in around.iter().zip(&dofs) {
                    let ra = a * D + d;
                    for (b, &cb) in dofs[..nd].iter().enumerate() {
                        if cb != FREE_NONE {
                            row.push((cb, el.stiffness[ra * nd + b]));
                        }
                    }
                }
            }
            k
        };
        Sparse::from_node_rows(self.active.len(), self.unknowns(), rows_of)
    }
}

/// One coarse level: its operator, Jacobi data, and the transfers to the level above.
struct Level {
    a: Sparse,
    inv_diag: Vec<f64>,
    omega: f64,
    /// From this level to the one above.
    p: Sparse,
    /// From the level above to this one (`pᵀ`).
    r: Sparse,
}

/// The factored coarsest level, or Jacobi sweeps where it cannot be factored.
enum Bottom {
    Lu(Box<faer::sparse::linalg::solvers::Lu<usize, f64>>),
    Sweeps(usize),
}

/// How the fine unknowns are split across processes.
#[derive(Clone, Debug)]
pub struct RowSplit {
    /// This process's rank.
    pub rank: usize,
    /// Per rank, in rank order: the fine unknowns it computes (contiguous).
    pub owned: Vec<Range<usize>>,
    /// The fine unknowns this process reads after [`Operator::share`]: its own and
    /// its neighbours' next to them.
    pub readable: Range<usize>,
}

/// The model's operator on the free unknowns, `y = K x` (N for m).
pub trait Operator {
    /// `y = K x`; on several processes the rows this one owns, from `x` on those.
    fn apply(&mut self, x: &[f64], y: &mut [f64]);

    /// How the unknowns are split across processes; `None` on one process.
    fn split(&self) -> Option<&RowSplit> {
        None
    }

    /// `Σ a_i b_i` over every process's rows, summed in the one-process order.
    fn dot(&mut self, a: &[f64], b: &[f64]) -> f64 {
        crate::numeric::dot(a, b)
    }

    /// Fills the entries of `v` in [`RowSplit::readable`] that other processes own.
    fn share(&mut self, _v: &mut [f64]) {}

    /// The same for a coarse level's vector `v`, rank `q` owning `own[q]` and reading
    /// `readable[q]`.
    fn share_rows(&mut self, _v: &mut [f64], _own: &[Range<usize>], _readable: &[Range<usize>]) {}
}

/// A coarse level's own operator.
struct Coarse<'a>(&'a Sparse);

impl Operator for Coarse<'_> {
    fn apply(&mut self, x: &[f64], y: &mut [f64]) {
        self.0.apply(x, y);
    }
}

/// How the V-cycle is split across processes.
enum Split {
    /// The first `whole` coarse levels are split like the fine one: `own[l][q]` are the
    /// rows of `levels[l]` that rank `q` computes and `readable[l][q]` those it reads
    /// (its own and a halo from each neighbour). The right-hand side of
    /// `levels[whole]` is gathered (each rank its `own[whole]` rows); it and the levels
    /// below run whole on every rank.
    Rows {
        rank: usize,
        own: Vec<Vec<Range<usize>>>,
        readable: Vec<Vec<Range<usize>>>,
        whole: usize,
    },
    /// Where some rank could not read its rows' columns (a horizon of about one
    /// spacing): the whole fine residual is gathered (`counts[q]` from each rank).
    Gathered { counts: Vec<usize> },
}

/// A V-cycle preconditioner (see the module docs).
pub struct Multigrid {
    fine_inv_diag: Vec<f64>,
    fine_omega: f64,
    /// The fine unknowns this process computes.
    rows: Range<usize>,
    /// `None` on one process.
    split: Option<Split>,
    levels: Vec<Level>,
    bottom: Bottom,
}

/// Largest eigenvalue of `D⁻¹ A` by power iteration from a fixed start (deterministic),
/// on the rows `rows` that this process computes.
/// `None` when a stop signal arrived meanwhile (polled on every rank together, before
/// each product).
fn lambda_max(
    n: usize,
    rows: Range<usize>,
    inv_diag: &[f64],
    op: &mut dyn Operator,
) -> Option<f64> {
    let mut x: Vec<f64> = (0..n)
        .map(|i| 1.0 + 0.5 * ((i * 7919) % 13) as f64)
        .collect();
    let mut y = vec![0.0; n];
    let mut lam = 1.0;
    for _ in 0..12 {
        if stop_asked() {
            return None;
        }
        let norm = op.dot(&x, &x).sqrt();
        x[rows.clone()].iter_mut().for_each(|v| *v /= norm);
        op.apply(&x, &mut y);
        y[rows.clone()]
            .iter_mut()
            .zip(&inv_diag[rows.clone()])
            .for_each(|(v, d)| *v *= d);
        lam = op.dot(&x, &y);
        std::mem::swap(&mut x, &mut y);
    }
    Some(lam)
}

/// Whether a stop signal arrived, agreed by every rank: the setup of a large hierarchy
/// takes seconds (a 2,000,000-unknown plate: 1.7 s on 2 cores, most of it the fine
/// level's power iteration), which a Ctrl-C must not have to wait out.
fn stop_asked() -> bool {
    !crate::distributed::ops::agree(!crate::signal::requested())
}

/// The rows of the restriction `r` (into the next coarser level) each rank computes,
/// given the rows `own` of the finer level: a row goes to the rank that owns its
/// median column (kept in rank order), so it reads about one coarse cell on either
/// side.
fn restriction_rows(r: &Sparse, own: &[Range<usize>]) -> Vec<Range<usize>> {
    let ranks = own.len();
    let owner_of = |k: usize| own.partition_point(|o| o.end <= k).min(ranks - 1);
    let mut counts = vec![0usize; ranks];
    let mut last = 0;
    for c in 0..r.rows {
        let cols = &r.idx[r.ptr[c]..r.ptr[c + 1]];
        if let Some(&mid) = cols.get(cols.len() / 2) {
            last = last.max(owner_of(mid as usize));
        }
        counts[last] += 1;
    }
    let mut at = 0;
    counts
        .iter()
        .map(|&n| {
            at += n;
            at - n..at
        })
        .collect()
}

/// The columns rows `rows` of `a` read, with `rows` themselves where `a` is square.
fn reach(a: &Sparse, rows: &Range<usize>, into: &mut Range<usize>) {
    for c in rows.clone() {
        for &k in &a.idx[a.ptr[c]..a.ptr[c + 1]] {
            into.start = into.start.min(k as usize);
            into.end = into.end.max(k as usize + 1);
        }
    }
}

/// Whether every rank reads only its own rows and its neighbours'.
fn neighbours_only(own: &[Range<usize>], readable: &[Range<usize>]) -> bool {
    (0..own.len()).all(|q| {
        let lo = if q > 0 {
            own[q - 1].start
        } else {
            own[q].start
        };
        let hi = own.get(q + 1).map_or(own[q].end, |o| o.end);
        readable[q].is_empty() || (readable[q].start >= lo && readable[q].end <= hi)
    })
}

impl Multigrid {
    /// The split of the coarse levels (see [`Split`]), or the fallback where the
    /// first restriction reaches beyond a rank's halo.
    fn split_levels(levels: &[Level], fine: &RowSplit) -> Split {
        let ranks = fine.owned.len();
        let mut own = vec![restriction_rows(&levels[0].r, &fine.owned)];
        // Every rank's rows of the first restriction must lie in its fine halo.
        let mut fits = true;
        for c in own[0][fine.rank].clone() {
            let cols = &levels[0].r.idx[levels[0].r.ptr[c]..levels[0].r.ptr[c + 1]];
            fits &= cols.iter().all(|&k| fine.readable.contains(&(k as usize)));
        }
        if !crate::distributed::ops::agree(fits) {
            return Split::Gathered {
                counts: fine.owned.iter().map(|o| o.len()).collect(),
            };
        }
        // Split level l while it is not the bottom, its reads stay with the
        // neighbours, and every rank has rows of it; every rank decides alike.
        let mut readable: Vec<Vec<Range<usize>>> = Vec::new();
        let mut l = 0;
        while l + 1 < levels.len() {
            let next = restriction_rows(&levels[l + 1].r, &own[l]);
            let read: Vec<Range<usize>> = (0..ranks)
                .map(|q| {
                    let mut h = own[l][q].clone();
                    // Its smoothing, the restriction from it, the prolongation to the
                    // level above (`levels[l].p`: rows of that level, columns of this).
                    reach(&levels[l].a, &own[l][q], &mut h);
                    let above = if l == 0 {
                        &fine.owned[q]
                    } else {
                        &own[l - 1][q]
                    };
                    reach(&levels[l].p, above, &mut h);
                    reach(&levels[l + 1].r, &next[q], &mut h);
                    h
                })
                .collect();
            if own[l].iter().any(|o| o.is_empty()) || !neighbours_only(&own[l], &read) {
                break;
            }
            readable.push(read);
            own.push(next);
            l += 1;
        }
        Split::Rows {
            rank: fine.rank,
            whole: readable.len(),
            own,
            readable,
        }
    }
    /// Builds the hierarchy for `model`, whose free unknowns are numbered by
    /// `dof[slot·D + d]` (`u32::MAX` for fixed or absent), with `fixed[slot·D + d]`
    /// for prescribed and pinned components and the fine diagonal `diag` (per free
    /// unknown, N/m). `None` when a stop signal arrived during the setup (every rank
    /// returns `None` together).
    pub fn new<const D: usize>(
        model: &Model<D>,
        dof: &[u32],
        fixed: &[bool],
        diag: &[f64],
        fine: &mut dyn Operator,
    ) -> Option<Self> {
        let grid = &model.grid;
        // The fine level in our node numbering (axis 0 fastest), which is the slot order.
        let dims = grid.dims;
        let slots = grid.slots();
        let active: Vec<bool> = (0..slots)
            .map(|i| {
                (0..D).any(|d| dof[i * D + d] != FREE_NONE)
                    || model.kind[i] != crate::lattice::NodeKind::Absent
            })
            .collect();
        let mut geo = Geometry {
            dims,
            active,
            dof: dof.to_vec(),
            fixed: fixed.to_vec(),
        };
        debug_assert!((0..slots).all(|i| node_of(&dims, grid.multi_index(i)) == i));
        let fine_inv_diag: Vec<f64> = diag
            .iter()
            .map(|&d| if d > 0.0 { 1.0 / d } else { 0.0 })
            .collect();
        let n0 = diag.len();
        let rows = fine.split().map_or(0..n0, |s| s.owned[s.rank].clone());
        let lam = lambda_max(n0, rows.clone(), &fine_inv_diag, fine)?;
        let fine_omega = 4.0 / (3.0 * lam);
        let (e, nu) = (model.material.youngs_modulus, model.material.poisson_ratio);
        let mut h = grid.spacing;
        let mut levels = Vec::new();
        let mut n = n0;
        // At least one coarse level, so that a small model still gets its smooth error
        // corrected (by the factored level) rather than by Jacobi alone.
        while (n > BOTTOM_DOFS || levels.is_empty()) && geo.dims.iter().all(|&d| d > 4) {
            let (coarse, cells, p) = geo.coarsen();
            h *= 2.0;
            if stop_asked() {
                return None;
            }
            let a = coarse.elasticity(&cells, model.setting, e, nu, h);
            let inv_diag: Vec<f64> = a
                .diagonal()
                .iter()
                .map(|&d| if d > 0.0 { 1.0 / d } else { 0.0 })
                .collect();
            let lam = lambda_max(a.rows, 0..a.rows, &inv_diag, &mut Coarse(&a))?;
            let r = p.transpose();
            n = a.rows;
            levels.push(Level {
                a,
                inv_diag,
                omega: 4.0 / (3.0 * lam),
                p,
                r,
            });
            geo = coarse;
        }
        let bottom = match levels.last() {
            Some(l) => factor(&l.a).map_or(Bottom::Sweeps(20), |lu| Bottom::Lu(Box::new(lu))),
            None => Bottom::Sweeps(0),
        };
        let split = match (fine.split(), levels.first()) {
            (Some(f), Some(_)) => Some(Self::split_levels(&levels, f)),
            _ => None,
        };
        Some(Self {
            fine_inv_diag,
            fine_omega,
            rows,
            split,
            levels,
            bottom,
        })
    }

    /// Replaces the fine level's Jacobi diagonal (N/m per free unknown; entries ≤ 0
    /// keep the old one): as bonds break, the diagonal of a point on a crack face falls
    /// to about half, and sweeps with the intact one under-relax just where the error
    /// is. (Softening the coarse Q1 cells along a crack as well was tried and made it
    /// worse: the hole plate took 84 iterations with neither, 71 with the new diagonal,
    /// 95 with both. A soft coarse band, interpolated back, strains the intact fine
    /// bonds beside the crack.)
    pub fn set_fine_diagonal(&mut self, diag: &[f64]) {
        for (inv, &d) in self.fine_inv_diag.iter_mut().zip(diag) {
            if d > 0.0 {
                *inv = 1.0 / d;
            }
        }
    }

    /// Number of coarse levels.
    pub fn depth(&self) -> usize {
        self.levels.len()
    }

    /// `x ≈ K⁻¹ b` by one V-cycle.
    pub fn apply(&self, fine: &mut dyn Operator, b: &[f64], x: &mut [f64]) {
        let n = b.len();
        let mut r = vec![0.0; n];
        let (d, w, rows) = (&self.fine_inv_diag, self.fine_omega, &self.rows);
        jacobi(b, x, &mut r, d, w, SWEEPS, (true, rows), |x, y| {
            fine.apply(x, y)
        });
        if let Some(first) = self.levels.first() {
            fine.apply(x, &mut r);
            r[rows.clone()]
                .iter_mut()
                .zip(&b[rows.clone()])
                .for_each(|(ri, bi)| *ri = bi - *ri);
            let bc = match &self.split {
                None => {
                    let mut bc = vec![0.0; first.a.rows];
                    first.r.apply(&r, &mut bc);
                    bc
                }
                Some(Split::Gathered { counts }) => {
                    let whole = crate::distributed::ops::gather_vec(&r[rows.clone()], counts);
                    let mut bc = vec![0.0; first.a.rows];
                    first.r.apply(&whole, &mut bc);
                    bc
                }
                Some(Split::Rows { .. }) => {
                    fine.share(&mut r);
                    self.restrict(0, &r)
                }
            };
            let mut xc = vec![0.0; first.a.rows];
            self.coarse_cycle(fine, 0, &bc, &mut xc);
            self.share_level(fine, 0, &mut xc);
            first.p.add_apply(rows.clone(), &xc, x);
        }
        jacobi(b, x, &mut r, d, w, SWEEPS, (false, rows), |x, y| {
            fine.apply(x, y)
        });
    }

    /// The rows of `levels[l]` this process computes: all unless that level is split.
    fn level_rows(&self, l: usize) -> Range<usize> {
        match &self.split {
            Some(Split::Rows {
                rank, own, whole, ..
            }) if l < *whole => own[l][*rank].clone(),
            _ => 0..self.levels[l].a.rows,
        }
    }

    /// Brings the halo of a split level's vector `v` from the neighbours.
    fn share_level(&self, fine: &mut dyn Operator, l: usize, v: &mut [f64]) {
        if let Some(Split::Rows {
            own,
            readable,
            whole,
            ..
        }) = &self.split
        {
            if l < *whole {
                fine.share_rows(v, &own[l], &readable[l]);
            }
        }
    }

    /// The right-hand side of `levels[l]` from the residual `r` of the level above:
    /// this process's rows where `levels[l]` is split, the whole vector (each rank's
    /// rows, gathered) where it is the first level run whole, the whole product below.
    fn restrict(&self, l: usize, r: &[f64]) -> Vec<f64> {
        let lev = &self.levels[l];
        let mut bc = vec![0.0; lev.a.rows];
        match &self.split {
            Some(Split::Rows {
                rank, own, whole, ..
            }) if l <= *whole => {
                let mine = own[l][*rank].clone();
                let mut local = vec![0.0; mine.len()];
                lev.r.apply_rows(mine.clone(), r, &mut local);
                if l < *whole {
                    bc[mine].copy_from_slice(&local);
                } else {
                    let counts: Vec<usize> = own[l].iter().map(|o| o.len()).collect();
                    bc = crate::distributed::ops::gather_vec(&local, &counts);
                }
            }
            _ => lev.r.apply(r, &mut bc),
        }
        bc
    }

    fn coarse_cycle(&self, fine: &mut dyn Operator, l: usize, b: &[f64], x: &mut [f64]) {
        let lev = &self.levels[l];
        let mut r = vec![0.0; b.len()];
        if l + 1 == self.levels.len() {
            match &self.bottom {
                Bottom::Lu(lu) => {
                    use faer::linalg::solvers::Solve;
                    let mut m = faer::Mat::<f64>::from_fn(b.len(), 1, |i, _| b[i]);
                    lu.solve_in_place(m.as_mut());
                    for (i, xi) in x.iter_mut().enumerate() {
                        *xi = m[(i, 0)];
                    }
                }
                Bottom::Sweeps(s) => jacobi(
                    b,
                    x,
                    &mut r,
                    &lev.inv_diag,
                    lev.omega,
                    *s,
                    (true, &(0..b.len())),
                    |x, y| lev.a.apply(x, y),
                ),
            }
            return;
        }
        let rows = self.level_rows(l);
        let (d, w) = (&lev.inv_diag, lev.omega);
        jacobi(b, x, &mut r, d, w, SWEEPS, (true, &rows), |x, y| {
            self.product(fine, l, x, y)
        });
        self.product(fine, l, x, &mut r);
        r[rows.clone()]
            .iter_mut()
            .zip(&b[rows.clone()])
            .for_each(|(ri, bi)| *ri = bi - *ri);
        self.share_level(fine, l, &mut r);
        let next = &self.levels[l + 1];
        let bc = self.restrict(l + 1, &r);
        let mut xc = vec![0.0; next.a.rows];
        self.coarse_cycle(fine, l + 1, &bc, &mut xc);
        self.share_level(fine, l + 1, &mut xc);
        next.p.add_apply(rows.clone(), &xc, x);
        jacobi(b, x, &mut r, d, w, SWEEPS, (false, &rows), |x, y| {
            self.product(fine, l, x, y)
        });
    }

    /// `y = A x` of `levels[l]` on this process's rows, after the halo of `x` came in.
    fn product(&self, fine: &mut dyn Operator, l: usize, x: &mut [f64], y: &mut [f64]) {
        self.share_level(fine, l, x);
        let rows = self.level_rows(l);
        self.levels[l].a.apply_rows(rows.clone(), x, &mut y[rows]);
    }
}

fn factor(a: &Sparse) -> Option<faer::sparse::linalg::solvers::Lu<usize, f64>> {
    use faer::sparse::{SparseRowMatRef, SymbolicSparseRowMatRef};
    let idx: Vec<usize> = a.idx.iter().map(|&c| c as usize).collect();
    let sym = SymbolicSparseRowMatRef::new_checked(a.rows, a.cols, &a.ptr, None, &idx);
    SparseRowMatRef::new(sym, &a.val).sp_lu().ok()
}

/// `sweeps` damped Jacobi sweeps `x ← x + ω D⁻¹ (b − A x)` on the rows `rows` this
/// process computes; from `x = 0` when `from_zero` (the first sweep then needs no
/// product), else from the current `x`.
#[allow(clippy::too_many_arguments)]
fn jacobi(
    b: &[f64],
    x: &mut [f64],
    r: &mut [f64],
    inv_diag: &[f64],
    omega: f64,
    sweeps: usize,
    (from_zero, rows): (bool, &Range<usize>),
    mut apply: impl FnMut(&mut [f64], &mut [f64]),
) {
    let mut left = sweeps;
    let (b, d) = (&b[rows.clone()], &inv_diag[rows.clone()]);
    if from_zero && sweeps > 0 {
        x[rows.clone()]
            .par_iter_mut()
            .zip(b)
            .zip(d)
            .for_each(|((xi, bi), di)| *xi = omega * di * bi);
        left -= 1;
    }
    for _ in 0..left {
        apply(x, r);
        x[rows.clone()]
            .par_iter_mut()
            .zip(r[rows.clone()].par_iter())
            .zip(b)
            .zip(d)
            .for_each(|(((xi, ri), bi), di)| *xi += omega * di * (bi - ri));
    }
}
