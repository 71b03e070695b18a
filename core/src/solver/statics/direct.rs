//! The direct solve: faer's supernodal sparse LU of the assembled free–free matrix.

use super::*;

pub(super) fn lu_solve(csr: &Csr, n: usize, b: &[f64]) -> Result<Vec<f64>, StaticError> {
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
