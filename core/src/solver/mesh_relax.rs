//! Adaptive dynamic relaxation on a mesh: solver::adr over a mesh model
//! (crate::coupling::MeshModel), its forces `−K u` and its stiffness's row sums.

use super::adr::Relaxed;
use crate::coupling::mesh_model::MeshModel;

/// A mesh model as ADR relaxes it: linear forces (the static solvers' `−K u`, bonds
/// and elements alike), fictitious masses from the assembled rows.
pub struct MeshRelax<'a, const D: usize> {
    model: &'a MeshModel<D>,
    /// Per node, `Σ_j |K_ij|` of its rows (N/m).
    rows: Vec<[f64; D]>,
}

impl<'a, const D: usize> MeshRelax<'a, D> {
    /// The relaxation's view of `model`; its row sums are assembled here, once.
    pub fn new(model: &'a MeshModel<D>) -> Self {
        Self {
            model,
            rows: super::statics::mesh::row_abs_sums(model),
        }
    }
}

impl<const D: usize> Relaxed<D> for MeshRelax<'_, D> {
    fn slots(&self) -> usize {
        self.model.nodes()
    }
    fn held(&self) -> std::ops::Range<usize> {
        0..self.model.nodes()
    }
    fn is_node(&self, i: usize) -> bool {
        self.model.used[i]
    }
    fn row_abs_sum(&self, i: usize) -> [f64; D] {
        self.rows[i]
    }
    fn node_list(&self) -> Option<Vec<usize>> {
        None
    }
    /// The linear forces only: a mesh relaxation breaks no bond (the run refuses
    /// `solver.linear = false` on a mesh).
    fn forces(
        &mut self,
        u: &[Vec<f64>; D],
        f: &mut [Vec<f64>; D],
        _linear: bool,
        _act: Option<&[usize]>,
    ) -> u64 {
        let fi = self.model.internal_forces(u);
        for d in 0..D {
            for (x, v) in f[d].iter_mut().zip(&fi) {
                *x = v[d];
            }
        }
        0
    }
}
