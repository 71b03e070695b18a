//! Linear statics on a mesh model: the element matrices assembled row by row (each
//! node gathers its own elements, so the matrix is the same bits on any thread count),
//! prescribed components eliminated into the right-hand side, and faer's sparse LU.

use super::{interruptible, lu_solve, Csr, StaticError};
use crate::coupling::mesh_model::MeshModel;
use crate::lattice::NodeKind;
use rayon::prelude::*;
use std::time::Instant;

/// A static solution on a mesh.
#[derive(Clone, Debug)]
pub struct MeshSolution<const D: usize> {
    /// Displacements (m), per axis, per node.
    pub u: [Vec<f64>; D],
    /// Unknowns after the prescribed components are eliminated.
    pub unknowns: usize,
    /// Non-zeros of the assembled matrix.
    pub nonzeros: usize,
    /// Iterations of the iterative solve; None for the direct one.
    pub iterations: Option<u64>,
    /// `‖b − K x‖ / ‖b‖` (–).
    pub relative_residual: f64,
    /// Wall time of the assembly and solve (s).
    pub solve_s: f64,
    /// A free body (no component prescribed): pinned against rigid motion, and the
    /// least-squares rigid motion taken out of `u`, as the exact solution of a free
    /// body has none.
    pub rigid_motion_removed: bool,
}

/// The most unknowns `method = "auto"` solves directly on a mesh: the lattice's limit in
/// 2D; in 3D, 20,000, because a tetrahedral mesh's LU fills as n^1.6 and already takes
/// 6× the time of BiCGSTAB + ILU(0) at 59,000 unknowns (11.9 s and 3.2 GiB against 1.9 s
/// and 0.4 GiB, scripts/mesh_static_bench.sh).
pub fn mesh_direct_limit(dim: usize) -> usize {
    if dim == 3 {
        20_000
    } else {
        super::AUTO_DIRECT_LIMIT
    }
}

/// Solves `K u = f` on `model`'s used nodes with the components `prescribed[i·D + d]`
/// (m) held and the nodal forces `loads` (N). Constraints that leave some rigid motion
/// free are refused; a body with none is pinned, solved, and given back without its
/// rigid motion (its loads must be in balance).
///
/// `method`: the direct LU, BiCGSTAB with ILU(0) to the relative residual `tolerance`,
/// or `Auto` (direct up to [`mesh_direct_limit`] unknowns).
pub fn solve_mesh<const D: usize>(
    model: &MeshModel<D>,
    prescribed: &[Option<f64>],
    loads: &[[f64; D]],
    (method, tolerance): (super::Method, f64),
) -> Result<MeshSolution<D>, StaticError> {
    solve_mesh_with(
        model,
        prescribed,
        loads,
        (method, tolerance),
        &MeshSolveExtras::default(),
    )
}

/// What a fracture run's re-solves add to [`solve_mesh`].
#[derive(Clone, Debug, Default)]
pub struct MeshSolveExtras<'a, const D: usize> {
    /// Per node and axis (`i·D + d`), a shift (N/m) added to the PD points' diagonal
    /// entries, so that a point whose bonds all broke, or a fragment cut off from every
    /// support, leaves the matrix nonsingular (as the lattice's `StaticSolver::stabilise`).
    pub shift: Option<&'a [f64]>,
    /// The iterative solve's start (m, per axis, per node): the last solution, which a
    /// re-solve after a few breaks is close to. Ignored by the direct solve.
    pub start: Option<&'a [Vec<f64>; D]>,
}

/// [`solve_mesh`] with a diagonal shift and a warm start ([`MeshSolveExtras`]).
pub fn solve_mesh_with<const D: usize>(
    model: &MeshModel<D>,
    prescribed: &[Option<f64>],
    loads: &[[f64; D]],
    (method, tolerance): (super::Method, f64),
    extras: &MeshSolveExtras<'_, D>,
) -> Result<MeshSolution<D>, StaticError> {
    let t0 = Instant::now();
    let sys = MeshSystem::assemble(model, prescribed, loads, extras.shift)?;
    let n = sys.unknowns();
    let direct = match method {
        super::Method::Direct => true,
        super::Method::Krylov => false,
        super::Method::Auto => n <= mesh_direct_limit(D),
    };
    let (sys, x, iterations) = if direct {
        interruptible("sparse LU factorisation", move || {
            let x = lu_solve(&sys.csr, n, &sys.b)?;
            Ok((sys, x, None))
        })?
    } else {
        let x0 = extras.start.map(|u0| sys.restrict(u0));
        let it = super::ilu::bicgstab_ilu(&sys.csr, n, &sys.b, tolerance, x0)?;
        (sys, it.x, Some(it.iterations))
    };
    Ok(sys.solution(model, &x, iterations, t0))
}

/// The assembled free–free system of a mesh model: `K x = b` over the components not
/// prescribed, with the prescribed ones moved to the right-hand side.
pub struct MeshSystem {
    /// Per node and axis (`i·D + d`): the unknown's index, `usize::MAX` where prescribed
    /// or unused.
    index: Vec<usize>,
    /// The prescribed values, with a free body's pins.
    prescribed: Vec<Option<f64>>,
    free_body: bool,
    /// The matrix (rows in unknown order, columns ascending).
    csr: Csr,
    /// The right-hand side (N).
    b: Vec<f64>,
}

impl MeshSystem {
    /// Assembles `model`'s system under `prescribed` (m) and `loads` (N), with the
    /// optional diagonal `shift` of the PD points ([`MeshSolveExtras::shift`]). A free
    /// body is pinned (its loads must balance); constraints that leave some rigid motion
    /// free are refused.
    pub fn assemble<const D: usize>(
        model: &MeshModel<D>,
        prescribed: &[Option<f64>],
        loads: &[[f64; D]],
        shift: Option<&[f64]>,
    ) -> Result<Self, StaticError> {
        let nodes = model.nodes();
        let free_body =
            (0..nodes).all(|i| !model.used[i] || (0..D).all(|d| prescribed[i * D + d].is_none()));
        let prescribed = if free_body {
            balanced(model, loads)?;
            pins(model, prescribed)
        } else {
            prescribed.to_vec()
        };
        let mut index = vec![usize::MAX; nodes * D];
        let mut n = 0;
        for i in 0..nodes {
            for d in 0..D {
                if model.used[i] && prescribed[i * D + d].is_none() {
                    index[i * D + d] = n;
                    n += 1;
                }
            }
        }
        if n == 0 {
            return Err(StaticError(
                "every component is prescribed: there is nothing to solve".into(),
            ));
        }
        // A singular system with a consistent right-hand side (a pure-traction load in
        // balance) factorises without complaint and returns one solution plus an
        // arbitrary rigid motion; so a free body is found here, not left to the pivots.
        if let Some(mode) = free_rigid_mode(model, &prescribed) {
            return Err(StaticError(format!(
                "the stiffness matrix is singular: the prescribed displacements leave the body free to move ({mode})"
            )));
        }
        let rows: Vec<(Vec<usize>, Vec<f64>, [f64; D])> = (0..nodes)
            .into_par_iter()
            .map(|i| node_rows(model, i, &index, &prescribed, shift))
            .collect();
        let mut row_ptr = Vec::with_capacity(n + 1);
        row_ptr.push(0);
        let mut col = Vec::new();
        let mut val = Vec::new();
        let mut b = vec![0.0; n];
        for (i, (cols, vals, moved)) in rows.into_iter().enumerate() {
            let free: Vec<usize> = (0..D).filter(|&p| index[i * D + p] != usize::MAX).collect();
            let per_row = if free.is_empty() {
                0
            } else {
                cols.len() / free.len()
            };
            for (r, &p) in free.iter().enumerate() {
                col.extend_from_slice(&cols[r * per_row..(r + 1) * per_row]);
                val.extend_from_slice(&vals[r * per_row..(r + 1) * per_row]);
                row_ptr.push(col.len());
                b[index[i * D + p]] = loads[i][p] - moved[p];
            }
        }
        Ok(Self {
            index,
            prescribed,
            free_body,
            csr: Csr {
                row_ptr,
                col,
                val,
                rhs_prescribed: Vec::new(),
            },
            b,
        })
    }

    /// Number of unknowns.
    pub fn unknowns(&self) -> usize {
        self.b.len()
    }

    /// The unknowns of the displacements `u` (m, per axis, per node).
    pub fn restrict<const D: usize>(&self, u: &[Vec<f64>; D]) -> Vec<f64> {
        let mut x = vec![0.0; self.unknowns()];
        for (g, &k) in self.index.iter().enumerate() {
            if k != usize::MAX {
                x[k] = u[g % D][g / D];
            }
        }
        x
    }

    /// The solution of unknowns `x`: the displacements with the prescribed values (and
    /// a free body's rigid motion taken out), and the residual.
    pub fn solution<const D: usize>(
        &self,
        model: &MeshModel<D>,
        x: &[f64],
        iterations: Option<u64>,
        t0: Instant,
    ) -> MeshSolution<D> {
        let (csr, b, n) = (&self.csr, &self.b, self.unknowns());
        let nodes = model.nodes();
        let mut r2 = 0.0;
        let mut b2 = 0.0;
        for k in 0..n {
            let kx: f64 = (csr.row_ptr[k]..csr.row_ptr[k + 1])
                .map(|t| csr.val[t] * x[csr.col[t]])
                .sum();
            r2 += (b[k] - kx).powi(2);
            b2 += b[k] * b[k];
        }
        let mut u: [Vec<f64>; D] = std::array::from_fn(|_| vec![0.0; nodes]);
        for i in 0..nodes {
            for d in 0..D {
                u[d][i] = match (self.index[i * D + d], self.prescribed[i * D + d]) {
                    (usize::MAX, Some(v)) if model.used[i] => v,
                    (usize::MAX, _) => 0.0,
                    (k, _) => x[k],
                };
            }
        }
        if self.free_body {
            let used: Vec<usize> = (0..nodes).filter(|&i| model.used[i]).collect();
            let fit = super::RigidFit::over(
                &used,
                |i| model.positions[i],
                |i| std::array::from_fn(|d| u[d][i]),
            );
            for &i in &used {
                let r = fit.at(&model.positions[i]);
                for d in 0..D {
                    u[d][i] -= r[d];
                }
            }
        }
        MeshSolution {
            iterations,
            rigid_motion_removed: self.free_body,
            u,
            unknowns: n,
            nonzeros: csr.val.len(),
            relative_residual: if b2 > 0.0 {
                (r2 / b2).sqrt()
            } else {
                r2.sqrt()
            },
            solve_s: t0.elapsed().as_secs_f64(),
        }
    }
}

/// Iterations a re-solve preconditioned by an older LU may take before the matrix is
/// refactored instead: one iteration applies the factor twice (on the 0.5 mm hole plate
/// mesh 2 × 16 ms, against 0.56 s for a numeric refactorisation), so ten iterations cost
/// about half a refactorisation.
const REUSE_ITERATIONS: u64 = 10;

/// Re-solves of one mesh model whose bonds break between them (solver::implicit_mesh):
/// the matrix keeps its pattern (a broken bond's entries stay, as zeros), so its LU is
/// analysed once; a re-solve first iterates from the last solution with BiCGSTAB
/// preconditioned by the last factor, exact but for the bonds broken since, and
/// refactors only when that takes more than [`REUSE_ITERATIONS`].
#[derive(Default)]
pub struct MeshResolver {
    lu: Option<super::direct::KeptLu>,
    /// Numeric factorisations made.
    pub factorisations: u64,
    /// Re-solves done by iterating on an older factor.
    pub reused: u64,
}

impl MeshResolver {
    /// Solves `model` under `prescribed` and `loads` with the PD points' diagonal
    /// `shift`, to the relative residual `tolerance` (or exactly, where it refactors),
    /// starting from `start`.
    pub fn solve<const D: usize>(
        &mut self,
        model: &MeshModel<D>,
        (prescribed, loads): (&[Option<f64>], &[[f64; D]]),
        shift: &[f64],
        start: Option<&[Vec<f64>; D]>,
        tolerance: f64,
    ) -> Result<MeshSolution<D>, StaticError> {
        let t0 = Instant::now();
        let sys = MeshSystem::assemble(model, prescribed, loads, Some(shift))?;
        let n = sys.unknowns();
        if let (Some(lu), Some(u0)) = (self.lu.as_mut().filter(|lu| lu.fits(&sys.csr)), start) {
            let x0 = sys.restrict(u0);
            let it = super::ilu::bicgstab_with(
                &sys.csr,
                (&sys.b, tolerance),
                Some(x0),
                |r, z| lu.apply(r, z),
                REUSE_ITERATIONS,
            );
            if let Ok(it) = it {
                self.reused += 1;
                return Ok(sys.solution(model, &it.x, Some(it.iterations), t0));
            }
        }
        match self.lu.as_mut().filter(|lu| lu.fits(&sys.csr)) {
            Some(lu) => lu.refactor(&sys.csr)?,
            None => self.lu = Some(super::direct::KeptLu::new(&sys.csr, n)?),
        }
        self.factorisations += 1;
        let lu = self.lu.as_mut().expect("factored above");
        let mut x = vec![0.0; n];
        lu.apply(&sys.b, &mut x);
        if x.iter().any(|v| !v.is_finite()) {
            return Err(StaticError(
                "the direct solve produced non-finite values: the stiffness is singular".into(),
            ));
        }
        Ok(sys.solution(model, &x, None, t0))
    }
}

/// Per node: `Σ_j |K_ij|` of each of its D rows over every column (N/m), the fictitious
/// masses of a relaxation (solver::adr); zero at the nodes no element or bond holds.
pub fn row_abs_sums<const D: usize>(model: &MeshModel<D>) -> Vec<[f64; D]> {
    let n = model.nodes();
    let index: Vec<usize> = (0..n * D).collect();
    let free = vec![None; n * D];
    (0..n)
        .into_par_iter()
        .map(|i| {
            if !model.used[i] {
                return [0.0; D];
            }
            let (_, vals, _) = node_rows(model, i, &index, &free, None);
            let per_row = vals.len() / D;
            std::array::from_fn(|p| {
                vals[p * per_row..(p + 1) * per_row]
                    .iter()
                    .map(|v| v.abs())
                    .sum()
            })
        })
        .collect()
}

/// Node `i`'s D rows over the free columns (their columns and values) and what its
/// prescribed columns move to the right-hand side: a PD point's from its bonds
/// (−∂f_i/∂u: Σ K_b on itself, −K_b on the other end; with the LPS, its dilatation
/// term's, which reach 2δ), an FEM node's from its elements,
/// each column's blocks summed in a fixed order.
fn node_rows<const D: usize>(
    model: &MeshModel<D>,
    i: usize,
    index: &[usize],
    prescribed: &[Option<f64>],
    shift: Option<&[f64]>,
) -> (Vec<usize>, Vec<f64>, [f64; D]) {
    let (start, entries) = &model.incidence;
    let el = &model.elements;
    let mut blocks: Vec<(u32, [[f64; D]; D])> = Vec::new();
    if let (Some(bonds), NodeKind::Pd) = (&model.bonds, model.kind[i]) {
        let mut own = [[0.0; D]; D];
        for b in bonds.start[i]..bonds.start[i + 1] {
            let k = bonds.stiffness(b);
            for p in 0..D {
                for q in 0..D {
                    own[p][q] += k[p][q];
                }
            }
            blocks.push((
                bonds.neighbour[b],
                std::array::from_fn(|p| std::array::from_fn(|q| -k[p][q])),
            ));
        }
        if let Some(shift) = shift {
            for p in 0..D {
                own[p][p] += shift[i * D + p];
            }
        }
        blocks.push((i as u32, own));
        if let Some(lps) = &model.lps {
            blocks.extend(lps.block_row(bonds, i));
        }
    }
    let element_rows = model.kind[i] != NodeKind::Pd;
    for &(e, a) in entries[start[i]..start[i + 1]]
        .iter()
        .filter(|_| element_rows)
    {
        let e = e as usize;
        let k = el.element_stiffness(e);
        let nn = el.element(e).len() * D;
        for (b, &j) in el.element(e).iter().enumerate() {
            blocks.push((
                j,
                std::array::from_fn(|p| {
                    std::array::from_fn(|q| k[(a as usize * D + p) * nn + b * D + q])
                }),
            ));
        }
    }
    let merged = super::assembly::merge_blocks(blocks);
    // The D rows of node i over the free columns, and what the prescribed
    // columns move to the right-hand side.
    let mut cols = Vec::new();
    let mut vals = Vec::new();
    let mut moved = [0.0; D];
    for p in 0..D {
        if index[i * D + p] == usize::MAX {
            continue;
        }
        for (j, blk) in &merged {
            for q in 0..D {
                let c = *j as usize * D + q;
                match (index[c], prescribed[c]) {
                    (usize::MAX, Some(v)) => moved[p] += blk[p][q] * v,
                    (usize::MAX, None) => {}
                    (col, _) => {
                        cols.push(col);
                        vals.push(blk[p][q]);
                    }
                }
            }
        }
    }
    (cols, vals, moved)
}

/// The first rigid motion (a translation along an axis, a rotation in a plane, or a
/// combination) that no prescribed component holds, if any: the Gram matrix of the
/// rigid modes over the prescribed components must be positive definite.
fn free_rigid_mode<const D: usize>(
    model: &MeshModel<D>,
    prescribed: &[Option<f64>],
) -> Option<String> {
    const AXES: [&str; 3] = ["x", "y", "z"];
    let used = || (0..model.nodes()).filter(|&i| model.used[i]);
    let count = used().count().max(1) as f64;
    let centre: [f64; D] =
        std::array::from_fn(|d| used().map(|i| model.positions[i][d]).sum::<f64>() / count);
    let size = used()
        .flat_map(|i| (0..D).map(move |d| (model.positions[i][d] - centre[d]).abs()))
        .fold(0.0f64, f64::max)
        .max(1e-300);
    let pairs = crate::fem::element::shear_pairs(D);
    let modes = D + pairs.len();
    // Mode m's displacement component d at node i.
    let mode = |m: usize, i: usize, d: usize| -> f64 {
        if m < D {
            (m == d) as u8 as f64
        } else {
            let (p, q) = pairs[m - D];
            let x = |a: usize| (model.positions[i][a] - centre[a]) / size;
            if d == p {
                -x(q)
            } else if d == q {
                x(p)
            } else {
                0.0
            }
        }
    };
    let mut g = vec![0.0; modes * modes];
    for i in used() {
        for d in 0..D {
            if prescribed[i * D + d].is_some() {
                for a in 0..modes {
                    for b in 0..modes {
                        g[a * modes + b] += mode(a, i, d) * mode(b, i, d);
                    }
                }
            }
        }
    }
    let name = |m: usize| {
        if m < D {
            format!("translation along {}", AXES[m])
        } else {
            let (p, q) = pairs[m - D];
            format!("rotation in the {}-{} plane", AXES[p], AXES[q])
        }
    };
    // Cholesky with a pivot floor: a pivot that falls to round-off is a free mode.
    let floor = 1e-10
        * (0..modes)
            .map(|a| g[a * modes + a])
            .fold(0.0f64, f64::max)
            .max(1e-300);
    for k in 0..modes {
        if g[k * modes + k] <= floor {
            return Some(name(k));
        }
    }
    let mut l = vec![0.0; modes * modes];
    for a in 0..modes {
        for b in 0..=a {
            let s = g[a * modes + b]
                - (0..b)
                    .map(|k| l[a * modes + k] * l[b * modes + k])
                    .sum::<f64>();
            if a == b {
                if s <= floor {
                    return Some(format!("a {} combined with the others", name(a)));
                }
                l[a * modes + a] = s.sqrt();
            } else {
                l[a * modes + b] = s / l[b * modes + b];
            }
        }
    }
    None
}

/// A free body's loads must be in balance (no net force or moment), or the static
/// problem has no solution.
fn balanced<const D: usize>(model: &MeshModel<D>, loads: &[[f64; D]]) -> Result<(), StaticError> {
    let used = || (0..model.nodes()).filter(|&i| model.used[i]);
    let scale: f64 = used()
        .map(|i| loads[i].iter().map(|v| v.abs()).sum::<f64>())
        .sum();
    let size = used()
        .flat_map(|i| model.positions[i])
        .fold(0.0f64, |a, v| a.max(v.abs()))
        .max(1e-300);
    let net: [f64; D] = std::array::from_fn(|d| used().map(|i| loads[i][d]).sum());
    let mut moment = 0.0f64;
    for (p, q) in crate::fem::element::shear_pairs(D) {
        let m: f64 = used()
            .map(|i| model.positions[i][p] * loads[i][q] - model.positions[i][q] * loads[i][p])
            .sum();
        moment = moment.max(m.abs() / size);
    }
    let worst = net.iter().fold(moment, |a, v| a.max(v.abs()));
    if worst > 1e-9 * scale.max(1e-300) {
        return Err(StaticError(format!(
            "the body is free (no displacement is prescribed) and its loads are not in balance (net force {:?} N): a free body has no static solution",
            net
        )));
    }
    Ok(())
}

/// D(D+1)/2 components that hold a free body's rigid motions, set to zero: every
/// component of the node nearest the centroid, the components across the line to the
/// node farthest from it, and in 3D one more off that line.
fn pins<const D: usize>(model: &MeshModel<D>, prescribed: &[Option<f64>]) -> Vec<Option<f64>> {
    let used: Vec<usize> = (0..model.nodes()).filter(|&i| model.used[i]).collect();
    let x = |i: usize| model.positions[i];
    let n = used.len().max(1) as f64;
    let c: [f64; D] = std::array::from_fn(|d| used.iter().map(|&i| x(i)[d]).sum::<f64>() / n);
    let dist2 = |a: [f64; D], b: [f64; D]| (0..D).map(|d| (a[d] - b[d]).powi(2)).sum::<f64>();
    let pick = |f: &dyn Fn(usize) -> f64| {
        used.iter()
            .copied()
            .fold((usize::MAX, f64::NEG_INFINITY), |best, i| {
                let v = f(i);
                if v > best.1 {
                    (i, v)
                } else {
                    best
                }
            })
            .0
    };
    let a = pick(&|i| -dist2(x(i), c));
    let b = pick(&|i| dist2(x(i), x(a)));
    let mut out = prescribed.to_vec();
    for d in 0..D {
        out[a * D + d] = Some(0.0);
    }
    let ab: [f64; D] = std::array::from_fn(|d| x(b)[d] - x(a)[d]);
    let along = (0..D)
        .max_by(|&p, &q| ab[p].abs().total_cmp(&ab[q].abs()))
        .unwrap_or(0);
    for d in (0..D).filter(|&d| d != along) {
        out[b * D + d] = Some(0.0);
    }
    if D == 3 {
        // The node farthest from the line a–b holds the rotation about it.
        let off = |i: usize| {
            let r: [f64; D] = std::array::from_fn(|d| x(i)[d] - x(a)[d]);
            let t = (0..D).map(|d| r[d] * ab[d]).sum::<f64>() / dist2(x(b), x(a)).max(1e-300);
            (0..D).map(|d| (r[d] - t * ab[d]).powi(2)).sum::<f64>()
        };
        let k = pick(&off);
        let r: [f64; D] = std::array::from_fn(|d| x(k)[d] - x(a)[d]);
        let normal = [
            ab[1] * r[2] - ab[2] * r[1],
            ab[2] * r[0] - ab[0] * r[2],
            ab[0] * r[1] - ab[1] * r[0],
        ];
        let axis = (0..3)
            .max_by(|&p, &q| normal[p].abs().total_cmp(&normal[q].abs()))
            .unwrap_or(2);
        out[k * D + axis] = Some(0.0);
    }
    out
}
