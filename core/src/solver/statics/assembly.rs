//! The unknowns' numbering and the coupled stiffness assembled in CSR from the bond
//! stencil and the element connectivity, block row by block row.

use super::*;

/// Numbering of the free components: `index[slot·D + d]` is the unknown's number, or
/// `u32::MAX` for absent slots and prescribed components.
pub(super) struct Dofs {
    pub(super) index: Vec<u32>,
    pub(super) n: usize,
    /// Prescribed values (m) per `slot·D + d` (0 where free).
    pub(super) prescribed: Vec<f64>,
}

pub(super) const FIXED: u32 = u32::MAX;

pub(super) fn number<const D: usize>(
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
pub(super) fn incidence<const D: usize>(model: &Model<D>) -> Option<Incidence> {
    model.graded.as_ref().map(|g| g.incidence(model.slots()))
}

/// The block row of slot `i`: `(j, K_ij)` in slot order, `K_ij` a D×D block (N/m),
/// such that the linearised internal force is `F_i = −Σ_j K_ij u_j`.
pub(super) fn block_row<const D: usize>(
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
                let (xi, inv) = (b.xi_at(i, k), b.inv_len_at(i, k));
                let s = b.coef_at(i, k) * inv;
                let n: [f64; D] = std::array::from_fn(|d| xi[d] * inv);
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
    // Merge entries of the same neighbour (FEM nodes shared by several elements).
    merge_blocks(row)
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
pub(super) struct Csr {
    pub(super) row_ptr: Vec<usize>,
    pub(super) col: Vec<usize>,
    pub(super) val: Vec<f64>,
    pub(super) rhs_prescribed: Vec<f64>,
}

/// Assembles the free rows of K; `shift[k]`, where given, is added to the diagonal of
/// free unknown `k` (inserted if the row has none: a PD point whose bonds all broke).
pub(super) fn assemble<const D: usize>(
    model: &Model<D>,
    dofs: &Dofs,
    shift: Option<&[f64]>,
) -> Csr {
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

/// The linearised internal forces (N) of the prescribed displacements alone, per axis
/// and slot: `−K_fp u_p` on the free rows, the part of `b` they contribute.
pub(super) fn prescribed_forces<const D: usize>(model: &Model<D>, dofs: &Dofs) -> [Vec<f64>; D] {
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

pub(super) fn scatter<const D: usize>(model: &Model<D>, dofs: &Dofs, x: &[f64]) -> [Vec<f64>; D] {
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

/// A node's row of `(neighbour, D×D block)` entries sorted by neighbour, the blocks of
/// one neighbour summed in the order they were listed (a stable sort), so that the sums
/// are the same bits however the row was gathered.
pub(super) fn merge_blocks<K: Ord + Copy, const D: usize>(
    mut row: Vec<(K, [[f64; D]; D])>,
) -> Vec<(K, [[f64; D]; D])> {
    row.sort_by_key(|e| e.0);
    let mut merged: Vec<(K, [[f64; D]; D])> = Vec::with_capacity(row.len());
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
