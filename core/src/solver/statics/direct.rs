//! The direct solve: faer's supernodal sparse LU of the assembled free–free matrix.

use super::*;

pub(super) fn lu_solve(csr: &Csr, n: usize, b: &[f64]) -> Result<Vec<f64>, StaticError> {
    // One solve: the pattern is not kept (it would be a copy of the matrix's indices).
    let mut lu = KeptLu::build(csr, n, false)?;
    let mut out = vec![0.0; n];
    lu.apply(b, &mut out);
    if out.iter().any(|v| !v.is_finite()) {
        return Err(StaticError(
            "the direct solve produced non-finite values: the stiffness is singular".into(),
        ));
    }
    Ok(out)
}

/// A sparse LU kept between solves of matrices of one pattern: the symbolic analysis
/// done once, the numeric factor of the last matrix factored, and the scratch memory.
/// A fracture run's re-solves refactor with it, or precondition with a factor some
/// breaks old ([`super::mesh::MeshResolver`]).
pub(super) struct KeptLu {
    n: usize,
    /// The pattern factored: row starts and columns of the CSR matrix.
    pattern: (Vec<usize>, Vec<usize>),
    symbolic: faer::sparse::linalg::lu::SymbolicLu<usize>,
    numeric: faer::sparse::linalg::lu::NumericLu<usize, f64>,
    mem: faer::dyn_stack::MemBuffer,
    par: faer::Par,
}

impl KeptLu {
    /// Analyses and factors `csr` (n × n), keeping its pattern for [`Self::fits`].
    pub(super) fn new(csr: &Csr, n: usize) -> Result<Self, StaticError> {
        Self::build(csr, n, true)
    }

    /// [`Self::new`]; without `keep`, the pattern is not copied and [`Self::fits`] is
    /// false for every matrix.
    fn build(csr: &Csr, n: usize, keep: bool) -> Result<Self, StaticError> {
        use faer::dyn_stack::MemBuffer;
        use faer::sparse::linalg::lu::{factorize_symbolic_lu, LuSymbolicParams, NumericLu};
        use faer::sparse::linalg::SymbolicSupernodalParams;
        let a = col_major(csr, n)?;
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
        let mem = MemBuffer::new(
            symbolic
                .factorize_numeric_lu_scratch::<f64>(par, Default::default())
                .or(symbolic.solve_in_place_scratch::<f64>(1, par)),
        );
        let mut lu = Self {
            n,
            pattern: if keep {
                (csr.row_ptr.clone(), csr.col.clone())
            } else {
                (Vec::new(), Vec::new())
            },
            symbolic,
            numeric: NumericLu::new(),
            mem,
            par,
        };
        lu.factor(&a)?;
        Ok(lu)
    }

    /// Whether `csr` has the pattern this factor was analysed for.
    pub(super) fn fits(&self, csr: &Csr) -> bool {
        !self.pattern.0.is_empty() && self.pattern.0 == csr.row_ptr && self.pattern.1 == csr.col
    }

    /// Refactors with the values of `csr`, whose pattern [`Self::fits`].
    pub(super) fn refactor(&mut self, csr: &Csr) -> Result<(), StaticError> {
        let a = col_major(csr, self.n)?;
        self.factor(&a)
    }

    fn factor(&mut self, a: &faer::sparse::SparseColMat<usize, f64>) -> Result<(), StaticError> {
        use faer::dyn_stack::MemStack;
        self.symbolic
            .factorize_numeric_lu(
                &mut self.numeric,
                a.as_ref(),
                self.par,
                MemStack::new(&mut self.mem),
                Default::default(),
            )
            .map_err(|e| singular(&e))?;
        Ok(())
    }

    /// `z = (LU)⁻¹ r` with the last factor.
    pub(super) fn apply(&mut self, r: &[f64], z: &mut [f64]) {
        use faer::dyn_stack::MemStack;
        use faer::sparse::linalg::lu::LuRef;
        let mut x = faer::Mat::<f64>::from_fn(self.n, 1, |i, _| r[i]);
        LuRef::new_unchecked(&self.symbolic, &self.numeric).solve_in_place_with_conj(
            faer::Conj::No,
            x.as_mut(),
            self.par,
            MemStack::new(&mut self.mem),
        );
        for (i, z) in z.iter_mut().enumerate() {
            *z = x[(i, 0)];
        }
    }
}

fn singular(e: &dyn std::fmt::Debug) -> StaticError {
    StaticError(format!(
        "the stiffness matrix is singular ({e:?}): part of the body can move freely; add displacement constraints or remove floating pieces"
    ))
}

fn col_major(csr: &Csr, n: usize) -> Result<faer::sparse::SparseColMat<usize, f64>, StaticError> {
    use faer::sparse::{SparseRowMatRef, SymbolicSparseRowMatRef};
    let sym = SymbolicSparseRowMatRef::new_checked(n, n, &csr.row_ptr, None, &csr.col);
    SparseRowMatRef::new(sym, &csr.val)
        .to_col_major()
        .map_err(|e| singular(&e))
}
