//! Adaptive dynamic relaxation (Kilic & Madenci 2010) over the coupled model.
//!
//! Fictitious time step 1, diagonal fictitious masses `λ_ii = ¼ Σ_j |K_ij|` from the
//! row sums of the coupled stiffness (PD and FEM rows alike), a damping coefficient `c`
//! re-estimated every iteration ([`DampingEstimate`]), reduced over the whole model with
//! a fixed summation order (never per chunk or per thread: the result does not depend
//! on the thread count), and `u̇ⁿ⁺½ = ((2 − c) u̇ⁿ⁻½ + 2 Fⁿ/λ)/(2 + c)`.

use super::State;
use crate::bc::Loading;
use crate::coupling::Model;
use crate::lattice::NodeKind;
use crate::numeric::{max_by, sum_by, CHUNK};
use rayon::prelude::*;
use std::time::Instant;

/// What ADR relaxes: a model of nodes in slots, with the forces of a displacement
/// field and the row sums of its stiffness. The lattice's coupled model and a mesh's
/// (crate::coupling::MeshModel, through solver::mesh_relax) both are one.
pub trait Relaxed<const D: usize>: Sync {
    /// Slots (the length of every plane).
    fn slots(&self) -> usize;
    /// The slots this process holds (all of them on one process).
    fn held(&self) -> std::ops::Range<usize>;
    /// Whether slot `i` holds a node.
    fn is_node(&self, i: usize) -> bool;
    /// `Σ_j |K_ij|` of node `i`'s rows (N/m), the fictitious masses' basis.
    fn row_abs_sum(&self, i: usize) -> [f64; D];
    /// The nodes, when they are so few of the slots that a sweep should visit them
    /// alone; `None`: sweep every slot.
    fn node_list(&self) -> Option<Vec<usize>>;
    /// Writes the internal forces at `u` (N) to `f`, the linearised ones with
    /// `linear`; `act`: the node list, where only those slots need writing. Returns the
    /// bonds broken.
    fn forces(
        &mut self,
        u: &[Vec<f64>; D],
        f: &mut [Vec<f64>; D],
        linear: bool,
        act: Option<&[usize]>,
    ) -> u64;
    /// After an iteration: whether the model changed its layout (an adaptive model's FEM
    /// nodes turned PD), at `s.u`, with `s.f_int` recomputed.
    fn adapt(&mut self, _s: &mut State<D>) -> bool {
        false
    }
}

impl<const D: usize> Relaxed<D> for Model<D> {
    fn slots(&self) -> usize {
        Model::slots(self)
    }
    fn held(&self) -> std::ops::Range<usize> {
        self.bonds.held.clone()
    }
    fn is_node(&self, i: usize) -> bool {
        self.kind[i] != NodeKind::Absent
    }
    fn row_abs_sum(&self, i: usize) -> [f64; D] {
        Model::row_abs_sum(self, i)
    }
    fn node_list(&self) -> Option<Vec<usize>> {
        sparse_nodes(self)
    }
    fn forces(
        &mut self,
        u: &[Vec<f64>; D],
        f: &mut [Vec<f64>; D],
        linear: bool,
        act: Option<&[usize]>,
    ) -> u64 {
        if linear {
            self.linear_force_on(u, f, act);
            0
        } else {
            self.internal_force_on(u, f, act)
        }
    }
    // An adaptive model's PD zone must keep ahead of a crack that runs within one
    // relaxation: the margin rule after every iteration that broke a bond. The stretch
    // rule waits for equilibrium (the caller's, between relaxations): an unconverged
    // field's stretches say little, and it costs a sweep.
    fn adapt(&mut self, s: &mut State<D>) -> bool {
        self.adaptive.is_some()
            && Model::adapt(self, &mut s.u, &mut s.v, &mut s.f_int, false).is_some()
    }
}

/// The rule that ends a relaxation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Stopping {
    /// Stop when the out-of-balance force is this small a fraction of the forces the
    /// boundary applies: ‖f_ext + f_int‖ over the free components ≤ tol × ‖(f_ext,
    /// reactions)‖, the reactions being −(f_int + f_ext) on the prescribed components.
    /// Scale-free, so the converged answer is the same fraction of the result on any
    /// model, and a reordering of the force sums moves it by round-off only.
    Relative(f64),
    /// The paper's rule: stop when the largest displacement increment of an iteration
    /// is below this (m). How far from equilibrium that is depends on the model's
    /// size, stiffness and load, and on round-off near the stop.
    Increment(f64),
}

impl Stopping {
    /// The case's name of the rule.
    pub fn name(self) -> &'static str {
        match self {
            Stopping::Relative(_) => "relative",
            Stopping::Increment(_) => "increment",
        }
    }
}

/// How the damping coefficient `c = 2 ω₀` is estimated from the last increment, `ω₀²`
/// being the lowest eigenvalue of `Λ⁻¹K` that the motion carries (docs/model.md, "Adaptive
/// dynamic relaxation").
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DampingEstimate {
    /// The Rayleigh quotient along the last increment, `ω₀² = vᵀKv / vᵀΛv` with
    /// `Kv = −(Fⁿ − Fⁿ⁻¹)` (time step 1). It divides by no single component of `v`, so
    /// round-off in a force difference stays round-off in `c`, and two summation orders
    /// follow the same path to the same iteration.
    Velocity,
    /// Kilic & Madenci's (Underwood's) local diagonal stiffness, `ω₀² = Σ uᵢ² ¹Kᵢᵢ / Σ uᵢ²`
    /// with `¹Kᵢᵢ = −(Fᵢⁿ − Fᵢⁿ⁻¹)/(λᵢ vᵢ)`: the paper's. Where `vᵢ` is near zero,
    /// round-off in the force difference is divided by it, and near convergence `c`
    /// jumps from iteration to iteration: a last-bit change of the force sum then
    /// moves the path (docs/validation.md, "The paper's example 1").
    Local,
}

impl DampingEstimate {
    /// The case's name of the estimate.
    pub fn name(self) -> &'static str {
        match self {
            DampingEstimate::Velocity => "velocity",
            DampingEstimate::Local => "local",
        }
    }
}

/// When relaxation stops.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdrSettings {
    /// The stopping rule.
    pub stopping: Stopping,
    /// How the damping is estimated.
    pub estimate: DampingEstimate,
    /// With [`Stopping::Increment`], also stop when ‖f_ext + f_int‖ / ‖f_ext‖ (free
    /// components; the absolute norm in N where no load is applied) is below this.
    pub residual_tolerance: Option<f64>,
    /// Iteration cap.
    pub max_iterations: u64,
    /// Relax the linearised bond forces (linear statics) instead of the nonlinear ones.
    pub linear: bool,
    /// End the relaxation, unconverged, within a few hundred iterations of SIGINT or
    /// SIGTERM (a single static relaxation, which keeps no checkpoint). Off for
    /// quasi-static load steps: they stop between steps, at a resumable state.
    pub stop_on_signal: bool,
}

impl Default for AdrSettings {
    fn default() -> Self {
        Self {
            stopping: Stopping::Increment(1e-10),
            estimate: DampingEstimate::Local,
            residual_tolerance: None,
            max_iterations: 1_000_000,
            linear: true,
            stop_on_signal: false,
        }
    }
}

/// How a relaxation ended.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdrReport {
    /// Iterations taken.
    pub iterations: u64,
    /// Whether a stopping rule was met (false: the cap was hit).
    pub converged: bool,
    /// Largest displacement increment of the last iteration (m).
    pub last_increment: f64,
    /// ‖f_ext + f_int‖ / ‖f_ext‖ at the end (the absolute norm, N, where no load is
    /// applied): what `residual_tolerance` compares with.
    pub relative_residual: f64,
    /// ‖f_ext + f_int‖ / ‖(f_ext, reactions)‖ at the end: what [`Stopping::Relative`]
    /// compares with.
    pub balance: f64,
    /// Bonds broken during the relaxation (nonlinear mode).
    pub broken: u64,
    /// Wall time (s).
    pub wall_s: f64,
}

/// Relaxation state that persists between calls (quasi-static load steps reuse it).
pub struct Adr<const D: usize> {
    /// Settings.
    pub settings: AdrSettings,
    lambda: [Vec<f64>; D],
    free: [Vec<bool>; D],
    constrained: [Vec<bool>; D],
    /// The present nodes, when they are a small part of the lattice (graded FEM
    /// leaves most slots empty): the iteration then visits them only.
    active: Option<Vec<usize>>,
    /// The node list's masses, loads, last forces and free flags in list order, while
    /// it stands (built by the first iteration after a change): the loops over
    /// scattered nodes then read them in sequence and only u, v and f at the slots.
    /// The last forces live here, not in `f_prev`, until [`Self::unpack`].
    packed: Option<Packed<D>>,
    f_prev: [Vec<f64>; D],
    fext: [Vec<f64>; D],
    fnorm: f64,
    /// In a distributed run, this process's part: it moves its own nodes, receives its
    /// neighbours' displacements before each force evaluation, and the reductions run
    /// over the ranks in slab order (crate::distributed).
    pub part: Option<crate::distributed::Part>,
}

/// What one ADR iteration did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdrStep {
    /// Largest displacement increment of the iteration (m).
    pub increment: f64,
    /// ‖f_ext + f_int‖ / ‖f_ext‖ over the free components after it (the absolute norm,
    /// N, where there is no external load).
    pub residual: f64,
    /// ‖f_ext + f_int‖ over the free components against the norm of the loads and the
    /// reactions together (0 where all three are zero).
    pub balance: f64,
    /// Bonds broken in it.
    pub broken: u64,
}

impl<const D: usize> Adr<D> {
    /// Fictitious masses for the model's current bonds and the loading's constraints.
    pub fn new(model: &impl Relaxed<D>, loading: &Loading<D>, settings: AdrSettings) -> Self {
        let slots = model.slots();
        let constrained = loading.constrained_mask(slots);
        // The slots the model holds (all of them, or a rank's part of a distributed
        // run); the rest of each array stays unwritten.
        let held = model.held();
        let mut lambda: [Vec<f64>; D] = std::array::from_fn(|_| vec![0.0; slots]);
        let rows = row_sums(model, held.clone());
        for (i, r) in held.clone().zip(&rows) {
            for d in 0..D {
                lambda[d][i] = if r[d] > 0.0 { 0.25 * r[d] } else { 1.0 };
            }
        }
        let mut free: [Vec<bool>; D] = std::array::from_fn(|_| vec![false; slots]);
        for d in 0..D {
            for i in held.clone() {
                free[d][i] = model.is_node(i) && !constrained[d][i];
            }
        }
        let z = || std::array::from_fn(|_| vec![0.0; slots]);
        Self {
            active: model.node_list(),
            packed: None,
            settings,
            lambda,
            free,
            constrained,
            f_prev: z(),
            fext: z(),
            fnorm: 0.0,
            part: None,
        }
    }

    /// Forces at `s.u`; `act`: the node list, where only those slots need zeroing.
    fn forces(&self, model: &mut impl Relaxed<D>, s: &mut State<D>, act: Option<&[usize]>) -> u64 {
        model.forces(&s.u, &mut s.f_int, self.settings.linear, act)
    }

    /// Sets the prescribed displacements and external loads for load factor `factor`.
    pub fn set_load(&mut self, loading: &Loading<D>, factor: f64, s: &mut State<D>) {
        let slots = s.u[0].len();
        for c in &loading.constraints {
            for &i in &c.slots {
                s.u[c.axis][i] = factor * c.value;
            }
        }
        // Only the loaded nodes ever hold a load: clearing them clears every entry.
        for l in &loading.loads {
            for &(i, _) in &l.forces {
                for f in self.fext.iter_mut() {
                    f[i] = 0.0;
                }
            }
        }
        for l in &loading.loads {
            for &(i, f) in &l.forces {
                for d in 0..D {
                    self.fext[d][i] += factor * f[d];
                }
            }
        }
        if let (Some(p), Some(a)) = (&mut self.packed, &self.active) {
            p.fe = pick(a, &self.fext);
        }
        // Over every slot, on every rank alike: the loads are the whole case's, and a
        // component is free where a node is and no constraint holds it, which is what
        // `free` holds where it is written.
        let (fe, cm) = (&self.fext, &self.constrained);
        self.fnorm = (0..D)
            .map(|d| {
                sum_by(slots, |i| {
                    if fe[d][i] != 0.0 && !cm[d][i] {
                        fe[d][i] * fe[d][i]
                    } else {
                        0.0
                    }
                })
            })
            .sum::<f64>()
            .sqrt();
    }

    /// Follows a change of the model's layout (an adaptive model's FEM nodes turned
    /// PD) at the current displacements, whose forces `s.f_int` the caller recomputed:
    /// a fictitious mass grows where the new row sum needs it (never shrinks: the
    /// masses of rows that lost bonds or elements stay those the run started with, as
    /// for broken bonds), and the last forces become the new ones, so the next damping
    /// estimate sees no jump.
    pub fn after_switch(&mut self, model: &impl Relaxed<D>, s: &State<D>) {
        self.unpack();
        let rows = row_sums(model, 0..model.slots());
        for (i, r) in rows.iter().enumerate() {
            for d in 0..D {
                self.lambda[d][i] = self.lambda[d][i].max(0.25 * r[d]);
                self.f_prev[d][i] = s.f_int[d][i] + self.fext[d][i];
            }
        }
        self.refresh_free(model);
    }

    /// The free components for the model's current nodes: graded FEM brings nodes in
    /// and takes them out.
    pub fn refresh_free(&mut self, model: &impl Relaxed<D>) {
        self.unpack();
        self.active = model.node_list();
        for d in 0..D {
            for i in 0..model.slots() {
                self.free[d][i] = model.is_node(i) && !self.constrained[d][i];
            }
        }
    }

    /// Starts a relaxation from rest at the current displacements: forces, and the
    /// first half-step velocity `F⁰/(2λ)`. Returns the bonds broken.
    pub fn begin(&mut self, model: &mut impl Relaxed<D>, s: &mut State<D>) -> u64 {
        self.packed = None;
        let slots = s.u[0].len();
        let broken = self.forces(model, s, None);
        // A distributed run's rank starts its own nodes only.
        let own = self.part.as_ref().map_or(0..slots, |p| p.owned());
        for d in 0..D {
            for i in own.clone() {
                let f = s.f_int[d][i] + self.fext[d][i];
                s.v[d][i] = if self.free[d][i] {
                    0.5 * f / self.lambda[d][i]
                } else {
                    0.0
                };
                self.f_prev[d][i] = f;
            }
        }
        broken
    }

    /// One ADR iteration: drift, forces, damping from the local stiffness (one global
    /// reduction, fixed order), velocity update.
    pub fn iterate(&mut self, model: &mut impl Relaxed<D>, s: &mut State<D>) -> AdrStep {
        if let (None, Some(a)) = (&self.packed, &self.active) {
            self.packed = Some(Packed {
                lam: pick(a, &self.lambda),
                fe: pick(a, &self.fext),
                fp: pick(a, &self.f_prev),
                free: pick(a, &self.free),
            });
        }
        let active = self.active.take();
        let mut packed = self.packed.take();
        let list = match (&active, &mut packed) {
            (Some(a), Some(p)) => Some((a.as_slice(), p)),
            _ => None,
        };
        let step = self.iterate_on(list, model, s);
        self.active = active;
        self.packed = packed;
        step
    }

    /// Writes the packed last forces back to `f_prev` and drops the packing (before
    /// the node list, the masses or the last forces change).
    fn unpack(&mut self) {
        if let (Some(p), Some(a)) = (self.packed.take(), &self.active) {
            for (k, &i) in a.iter().enumerate() {
                for d in 0..D {
                    self.f_prev[d][i] = p.fp[k][d];
                }
            }
        }
    }

    /// Moves the free components by their velocities (over the node list, or over the
    /// own slots) and returns the largest increment (m) of this process.
    fn advance_displacements(
        &self,
        act: Option<(&[usize], &Packed<D>)>,
        s: &mut State<D>,
        own: &std::ops::Range<usize>,
    ) -> f64 {
        match act {
            // One pass over the node list (scattered over the lattice: each node's
            // lines are loaded once): the drift and the largest increment, exact in
            // any order.
            Some((a, p)) => {
                let mut m = 0.0f64;
                for (&i, fr) in a.iter().zip(&p.free) {
                    for d in 0..D {
                        let vi = s.v[d][i];
                        if fr[d] {
                            s.u[d][i] += vi;
                        }
                        m = m.max(vi.abs());
                    }
                }
                m
            }
            None => {
                for d in 0..D {
                    let (u, v, fr) = (&mut s.u[d], &s.v[d], &self.free[d]);
                    u[own.clone()]
                        .par_chunks_mut(4096)
                        .enumerate()
                        .for_each(|(c, uc)| {
                            for (k, x) in uc.iter_mut().enumerate() {
                                let i = own.start + c * 4096 + k;
                                if fr[i] {
                                    *x += v[i];
                                }
                            }
                        });
                }
                (0..D)
                    .map(|d| max_by(own.len(), |k| s.v[d][own.start + k].abs()))
                    .fold(0.0, f64::max)
            }
        }
    }

    /// [`Self::iterate`] over the nodes `act` with their packed data (`None`: every
    /// slot, swept in parallel chunks). The reductions run over the list in its order, so with `None` they are
    /// the sums over `0..slots` and a graded model's are over its nodes alone.
    fn iterate_on(
        &mut self,
        mut act: Option<(&[usize], &mut Packed<D>)>,
        model: &mut impl Relaxed<D>,
        s: &mut State<D>,
    ) -> AdrStep {
        let slots = s.u[0].len();
        // Every slot, or this rank's own in a distributed run (element-wise: the
        // same bits).
        let own = self.part.as_ref().map_or(0..slots, |p| p.owned());
        let mut inc = [self.advance_displacements(act.as_ref().map(|(a, p)| (*a, &**p)), s, &own)];
        crate::distributed::ops::all_max(&mut inc);
        let inc = inc[0];
        if let Some(p) = &self.part {
            let mut planes: Vec<&mut [f64]> = s.u.iter_mut().map(|v| v.as_mut_slice()).collect();
            crate::distributed::ops::exchange(p, &mut planes);
        }
        let broken = self.forces(model, s, act.as_ref().map(|(a, _)| *a));
        // Per axis: the damping estimate's two sums, the squared residual and the squared
        // reactions, over the node list or
        // over every slot in the one-process summation tree (any thread or rank count
        // alike: crate::distributed::chunk_sums).
        let velocity = self.settings.estimate == DampingEstimate::Velocity;
        let (u, v, fi, fe, fp, lam, fr) = (
            &s.u,
            &s.v,
            &s.f_int,
            &self.fext,
            &self.f_prev,
            &self.lambda,
            &self.free,
        );
        let at_slot = |i: usize, d: usize| {
            damping_terms(
                velocity,
                fr[d][i],
                u[d][i],
                v[d][i],
                fi[d][i] + fe[d][i],
                fp[d][i],
                lam[d][i],
            )
        };
        let term = |q: usize, i: usize| -> f64 { at_slot(i, q / TERMS)[q % TERMS] };
        let sums: Vec<f64> = match act {
            // All 3D sums in one pass, over the list or every slot, in sum_by's chunks
            // and order: the same bits as one sum_by per term, each entry's data read
            // once instead of 3D times. A distributed run keeps chunk_sums, whose chunks
            // cross ranks.
            Some((a, ref p)) => fused_sums::<D>(a.len(), |k, d| {
                let i = a[k];
                damping_terms(
                    velocity,
                    p.free[k][d],
                    u[d][i],
                    v[d][i],
                    fi[d][i] + p.fe[k][d],
                    p.fp[k][d],
                    p.lam[k][d],
                )
            }),
            None if self.part.is_none() => fused_sums::<D>(slots, at_slot),
            None => crate::distributed::chunk_sums(self.part.as_ref(), slots, TERMS * D, term),
        };
        let (mut num, mut den, mut r2, mut reactions) = (0.0, 0.0, 0.0, 0.0);
        for d in 0..D {
            num += sums[TERMS * d];
            den += sums[TERMS * d + 1];
            r2 += sums[TERMS * d + 2];
            reactions += sums[TERMS * d + 3];
        }
        let c_damp = if den > 0.0 && num > 0.0 {
            (2.0 * (num / den).sqrt()).min(1.999)
        } else {
            0.0
        };
        match act {
            // One pass over the scattered nodes, all axes of a node together.
            Some((a, ref mut p)) => {
                let (v, fi) = (&mut s.v, &s.f_int);
                for (k, &i) in a.iter().enumerate() {
                    for d in 0..D {
                        let f = fi[d][i] + p.fe[k][d];
                        if p.free[k][d] {
                            v[d][i] =
                                ((2.0 - c_damp) * v[d][i] + 2.0 * f / p.lam[k][d]) / (2.0 + c_damp);
                        }
                        p.fp[k][d] = f;
                    }
                }
            }
            None => {
                for d in 0..D {
                    let lam = &self.lambda[d];
                    let fr = &self.free[d];
                    let (v, fi, fe, fp) =
                        (&mut s.v[d], &s.f_int[d], &self.fext[d], &mut self.f_prev[d]);
                    let update = |i: usize, v: &mut f64, fp: &mut f64| {
                        let f = fi[i] + fe[i];
                        if fr[i] {
                            *v = ((2.0 - c_damp) * *v + 2.0 * f / lam[i]) / (2.0 + c_damp);
                        }
                        *fp = f;
                    };
                    v[own.clone()]
                        .par_chunks_mut(4096)
                        .zip(fp[own.clone()].par_chunks_mut(4096))
                        .enumerate()
                        .for_each(|(ch, (vc, fc))| {
                            for k in 0..vc.len() {
                                update(own.start + ch * 4096 + k, &mut vc[k], &mut fc[k]);
                            }
                        });
                }
            }
        }
        let residual = if self.fnorm > 0.0 {
            r2.sqrt() / self.fnorm
        } else {
            r2.sqrt()
        };
        let boundary = (self.fnorm * self.fnorm + reactions).sqrt();
        let balance = match (boundary > 0.0, r2 > 0.0) {
            (true, _) => r2.sqrt() / boundary,
            (false, false) => 0.0,
            (false, true) => f64::INFINITY,
        };
        AdrStep {
            increment: inc,
            residual,
            balance,
            broken,
        }
    }

    /// Relaxes `s` to equilibrium under `loading` at load factor `factor` (constraints
    /// and loads scaled by it), from rest. `progress(iteration, increment, balance)`
    /// ([`AdrStep::balance`]) is called every `every` iterations.
    pub fn relax(
        &mut self,
        model: &mut impl Relaxed<D>,
        loading: &Loading<D>,
        factor: f64,
        s: &mut State<D>,
        every: u64,
        mut progress: impl FnMut(u64, f64, f64),
    ) -> AdrReport {
        let t0 = Instant::now();
        self.set_load(loading, factor, s);
        let mut broken = self.begin(model, s);
        let mut it = 0u64;
        let (mut inc, mut res, mut balance) = (f64::INFINITY, f64::INFINITY, f64::INFINITY);
        let mut converged = false;
        while it < self.settings.max_iterations {
            it += 1;
            let st = self.iterate(model, s);
            if model.adapt(s) {
                self.after_switch(model, s);
            }
            inc = st.increment;
            res = st.residual;
            balance = st.balance;
            broken += st.broken;
            if every > 0 && it.is_multiple_of(every) {
                progress(it, inc, balance);
            }
            if self.settings.stop_on_signal
                && it.is_multiple_of(256)
                && !crate::distributed::ops::agree(!crate::signal::requested())
            {
                break;
            }
            let met = match self.settings.stopping {
                Stopping::Relative(t) => balance <= t,
                Stopping::Increment(t) => {
                    (inc < t && it > 1) || self.settings.residual_tolerance.is_some_and(|t| res < t)
                }
            };
            if met {
                converged = true;
                break;
            }
        }
        // A bond on a rank boundary breaks on both of its ranks: what all agree on is
        // whether any broke (the caller re-relaxes on it), counted as the largest.
        let mut most = [broken as f64];
        crate::distributed::ops::all_max(&mut most);
        let broken = most[0] as u64;
        AdrReport {
            iterations: it,
            converged,
            last_increment: inc,
            relative_residual: res,
            balance,
            broken,
            wall_s: t0.elapsed().as_secs_f64(),
        }
    }
}

impl<const D: usize> Adr<D> {
    /// Writes the relaxation state of the slots `range` (fictitious masses, last
    /// forces, loads) to a checkpoint: all of them on one process, its own on a rank.
    /// The masses must travel: they were built from the bonds intact when the run
    /// started, not from those intact now.
    pub fn save(&self, e: &mut crate::io::checkpoint::Encoder, range: std::ops::Range<usize>) {
        for d in 0..D {
            e.f64s(&self.lambda[d][range.clone()]);
            match (&self.packed, &self.active) {
                (Some(p), Some(a)) => {
                    let mut fp = self.f_prev[d][range.clone()].to_vec();
                    for (k, &i) in a.iter().enumerate() {
                        if range.contains(&i) {
                            fp[i - range.start] = p.fp[k][d];
                        }
                    }
                    e.f64s(&fp);
                }
                _ => e.f64s(&self.f_prev[d][range.clone()]),
            }
            e.f64s(&self.fext[d][range.clone()]);
        }
        e.f64(self.fnorm);
    }

    /// Reads what [`Self::save`] wrote of the slots `range`, keeping those in `keep`
    /// (the slots the model holds: a rank that resumes drops the rest).
    pub fn restore(
        &mut self,
        d: &mut impl crate::io::checkpoint::FieldSource,
        range: std::ops::Range<usize>,
        keep: &[std::ops::Range<usize>],
    ) -> Result<(), crate::io::checkpoint::CheckpointError> {
        const LATTICE: &str = "the checkpoint's lattice differs from the case's";
        self.packed = None;
        for k in 0..D {
            for v in [&mut self.lambda[k], &mut self.f_prev[k], &mut self.fext[k]] {
                d.f64s_kept(v, &range, keep, LATTICE)?;
            }
        }
        self.fnorm = d.f64()?;
        Ok(())
    }
}

/// ADR's terms of one component ([`TERMS`]): the damping estimate's two, the squared
/// residual of a free one, the squared reaction of a prescribed one.
#[inline(always)]
fn damping_terms(
    velocity: bool,
    free: bool,
    u: f64,
    v: f64,
    f: f64,
    fp: f64,
    lam: f64,
) -> [f64; TERMS] {
    // A component that is not free is prescribed (its force is the reaction) or
    // belongs to no node (its force is zero).
    if !free {
        return [0.0, 0.0, 0.0, f * f];
    }
    if velocity {
        return [-v * (f - fp), lam * v * v, f * f, 0.0];
    }
    let k1 = if v != 0.0 {
        u * (-(f - fp) / (lam * v)) * u
    } else {
        0.0
    };
    [k1, u * u, f * f, 0.0]
}

/// The sums an iteration reduces per axis: the numerator and denominator of the damping
/// estimate (vᵀKv and vᵀΛv, or uᵀ¹Ku and uᵀu), the
/// squared residual over the free components, and the squared reactions over the
/// prescribed ones.
const TERMS: usize = 4;

/// The `TERMS · D` sums of `terms(k, d)` (each axis' [`damping_terms`]) over `0..n` in
/// one pass, each in the chunks and order of [`sum_by`]: the same bits as one `sum_by`
/// per term, with each entry's data read once instead of `TERMS · D` times.
fn fused_sums<const D: usize>(
    n: usize,
    terms: impl Fn(usize, usize) -> [f64; TERMS] + Sync + Send,
) -> Vec<f64> {
    let parts: Vec<[f64; 3 * TERMS]> = (0..n.div_ceil(CHUNK))
        .into_par_iter()
        .map(|c| {
            let mut acc = [-0.0; 3 * TERMS];
            for k in c * CHUNK..((c + 1) * CHUNK).min(n) {
                for d in 0..D {
                    let t = terms(k, d);
                    for (q, x) in t.iter().enumerate() {
                        acc[TERMS * d + q] += x;
                    }
                }
            }
            acc
        })
        .collect();
    (0..TERMS * D)
        .map(|q| parts.iter().map(|p| p[q]).sum())
        .collect()
}

/// The values of the planes at the slots `a`, per slot all axes together, in `a`'s order.
fn pick<T: Copy, const D: usize>(a: &[usize], planes: &[Vec<T>; D]) -> Vec<[T; D]> {
    a.iter()
        .map(|&i| std::array::from_fn(|d| planes[d][i]))
        .collect()
}

/// What [`Adr::packed`] holds, per node of the list, in its order.
struct Packed<const D: usize> {
    lam: Vec<[f64; D]>,
    fe: Vec<[f64; D]>,
    fp: Vec<[f64; D]>,
    free: Vec<[bool; D]>,
}

/// The present nodes in lattice order, when fewer than a third of the slots hold one
/// (graded FEM); `None` otherwise, where sweeping every slot is as fast.
fn sparse_nodes<const D: usize>(model: &Model<D>) -> Option<Vec<usize>> {
    is_sparse(model).then(|| model.nodes().collect())
}

/// Whether fewer than a third of the model's slots hold a node: ADR then relaxes over
/// the node list ([`sparse_nodes`]), counted without building it.
pub(crate) fn is_sparse<const D: usize>(model: &Model<D>) -> bool {
    model.nodes().count() * 3 < model.slots()
}

/// For the slots `range`: the coupled stiffness's row sums `Σ_j |K_ij|` (N/m), the
/// fictitious masses' basis.
fn row_sums<const D: usize>(
    model: &impl Relaxed<D>,
    range: std::ops::Range<usize>,
) -> Vec<[f64; D]> {
    range
        .into_par_iter()
        .map(|i| model.row_abs_sum(i))
        .collect()
}
