//! Adaptive dynamic relaxation on a mesh: solver::adr over a mesh model
//! (crate::coupling::MeshModel), its forces and its stiffness's row sums; and ADR load
//! steps for fracture on a mesh ([`MeshAdrSteps`], `solver.mode = "stepped"`).

use super::adr::{Adr, AdrSettings, Relaxed};
use super::State;
use crate::bc::Loading;
use crate::coupling::mesh_model::MeshModel;
use crate::fem::unstructured::ElementScratch;

/// A mesh model as ADR relaxes it: the linear forces (the static solvers' `−K u`, bonds
/// and elements alike) or the nonlinear ones of an explicit run, whose bonds past `s0`
/// break; fictitious masses from the assembled rows.
pub struct MeshRelax<'a, const D: usize> {
    model: &'a mut MeshModel<D>,
    /// Per node, `Σ_j |K_ij|` of its rows (N/m): [`row_sums`].
    rows: &'a [[f64; D]],
    /// The critical stretch of the nonlinear forces (–).
    s0: f64,
    scratch: ElementScratch,
}

/// Per node, `Σ_j |K_ij|` of the model's assembled rows (N/m), the masses' basis.
pub fn row_sums<const D: usize>(model: &MeshModel<D>) -> Vec<[f64; D]> {
    super::statics::mesh::row_abs_sums(model)
}

impl<'a, const D: usize> MeshRelax<'a, D> {
    /// The relaxation's view of `model` with its row sums `rows` ([`row_sums`]); its
    /// nonlinear forces break bonds at stretch `s0` (–; infinite: none break).
    pub fn new(model: &'a mut MeshModel<D>, rows: &'a [[f64; D]], s0: f64) -> Self {
        Self {
            model,
            rows,
            s0,
            scratch: ElementScratch::default(),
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
    /// `linear`: the forces `−K u`, nothing breaks. Otherwise the explicit run's forces
    /// ([`MeshModel::explicit_forces`]): a bond at `s0` or past gives none and breaks
    /// after the sweep, in point order (the same bits on any thread count).
    fn forces(
        &mut self,
        u: &[Vec<f64>; D],
        f: &mut [Vec<f64>; D],
        linear: bool,
        _act: Option<&[usize]>,
    ) -> u64 {
        let (fi, broken) = if linear {
            (self.model.internal_forces(u), 0)
        } else {
            self.model.explicit_forces(u, self.s0, &mut self.scratch)
        };
        for d in 0..D {
            for (x, v) in f[d].iter_mut().zip(&fi) {
                *x = v[d];
            }
        }
        broken
    }
}

/// Fracture in ADR load steps on a mesh (`solver.mode = "stepped"`), as the lattice's:
/// at each load factor the model is relaxed with its nonlinear bond forces (bonds past
/// `s0` break during the relaxation), and relaxed again at the same load while bonds
/// break, at most `cap` times. With `solver.linear = true` the relaxation is linear and
/// the bonds past `s0` at its end break after it.
pub struct MeshAdrSteps<const D: usize> {
    /// The load factor reached (–).
    pub factor: f64,
    /// Relaxations so far.
    pub relaxations: u64,
    /// ADR iterations so far.
    pub iterations: u64,
    /// Wall time in the relaxations (s).
    pub solve_s: f64,
    /// Whether every relaxation met its stopping rule.
    pub all_converged: bool,
    adr: Adr<D>,
    loading: Loading<D>,
    rows: Vec<[f64; D]>,
    state: State<D>,
    s0: f64,
    cap: u64,
}

impl<const D: usize> MeshAdrSteps<D> {
    /// The stepper of `model` under `loading` (its values those of the last step), with
    /// ADR `settings`, critical stretch `s0` (–) and at most `cap` relaxations a load.
    pub fn new(
        model: &mut MeshModel<D>,
        loading: Loading<D>,
        settings: AdrSettings,
        s0: f64,
        cap: u64,
    ) -> Self {
        let rows = row_sums(model);
        let n = model.nodes();
        let adr = Adr::new(&MeshRelax::new(model, &rows, s0), &loading, settings);
        Self {
            factor: 0.0,
            relaxations: 0,
            iterations: 0,
            solve_s: 0.0,
            all_converged: true,
            adr,
            loading,
            rows,
            state: State::at_rest(n),
            s0,
            cap,
        }
    }

    /// Relaxes `model` at load factor `target` until no bond breaks (or `cap`
    /// relaxations); `u` gets the displacements (m). Returns whether the cap was hit.
    pub fn advance(
        &mut self,
        model: &mut MeshModel<D>,
        target: f64,
        u: &mut [Vec<f64>; D],
    ) -> bool {
        let linear = self.adr.settings.linear;
        // The last equilibrium scaled to the new load is the new one while nothing
        // breaks (the model is linear but for the bonds' stretch): relaxing from it,
        // not from the last state with only its grips moved, leaves no transient whose
        // overshoot would break bonds early. (From the grips alone, the coupled plate
        // in uniform tension broke its first bonds at 0.945 E s0 with steps of 5 %.)
        if self.factor > 0.0 && target != self.factor {
            let k = target / self.factor;
            for d in 0..D {
                for x in self.state.u[d].iter_mut() {
                    *x *= k;
                }
                self.state.v[d].fill(0.0);
            }
        }
        let mut rounds = 0;
        let capped = loop {
            let mut relaxed = MeshRelax::new(model, &self.rows, self.s0);
            let mut rep = self.adr.relax(
                &mut relaxed,
                &self.loading,
                target,
                &mut self.state,
                0,
                |_, _, _| {},
            );
            if linear {
                // The bonds past s0 at the linear equilibrium (the sweep's forces are
                // not used).
                let mut f: [Vec<f64>; D] = std::array::from_fn(|_| vec![0.0; model.nodes()]);
                let mut breaking = MeshRelax::new(model, &self.rows, self.s0);
                rep.broken = breaking.forces(&self.state.u, &mut f, false, None);
            }
            self.relaxations += 1;
            self.iterations += rep.iterations;
            self.solve_s += rep.wall_s;
            self.all_converged &= rep.converged;
            rounds += 1;
            if rep.broken == 0 {
                break false;
            }
            // A signal stops the run at the next load step (mesh_run checks it there).
            if crate::signal::requested() {
                break false;
            }
            if rounds >= self.cap {
                break true;
            }
        };
        self.factor = target;
        for d in 0..D {
            u[d].clone_from(&self.state.u[d]);
        }
        capped
    }
}
