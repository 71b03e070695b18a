//! Explicit dynamics: velocity Verlet (central difference) with lumped masses.

use super::State;
use crate::bc::Loading;
use crate::coupling::Model;
use crate::lattice::NodeKind;
use crate::numeric::simd::{by_isa, Isa};
use rayon::prelude::*;
use std::fmt;

/// Slots per parallel chunk of the element-wise updates.
const CHUNK: usize = 8192;

/// An explicit run's settings.
#[derive(Clone, Debug)]
pub struct Explicit<const D: usize> {
    /// Time step (s).
    pub dt: f64,
    /// Boundary conditions and loads.
    pub loading: Loading<D>,
    /// Mass-proportional damping coefficient (1/s): adds `−α m v` to every node. 0 for
    /// undamped runs; a light value tames the coupling's slowly growing modes.
    pub damping: f64,
    /// In a distributed run, this process's part: it moves only its own nodes and
    /// receives its neighbours' displacements before each force evaluation.
    pub part: Option<crate::distributed::Part>,
    constrained: [Vec<bool>; D],
    constrained_slots: [Vec<usize>; D],
}

/// A run that went wrong.
#[derive(Clone, Debug, PartialEq)]
pub struct StepError {
    /// The step at which it was found.
    pub step: u64,
    /// The node (slot) where it was found.
    pub slot: usize,
    /// The node's reference position (m).
    pub position: Vec<f64>,
    /// What happened and the likely cause.
    pub message: String,
}

impl fmt::Display for StepError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "step {}: node {} at {:?} m: {}",
            self.step, self.slot, self.position, self.message
        )
    }
}

impl std::error::Error for StepError {}

impl<const D: usize> Explicit<D> {
    /// A solver with time step `dt` (s) for `model` under `loading`.
    pub fn new(model: &Model<D>, dt: f64, loading: Loading<D>) -> Self {
        let constrained = loading.constrained_mask(model.slots());
        let constrained_slots = loading.constrained_slots();
        Self {
            dt,
            loading,
            damping: 0.0,
            part: None,
            constrained,
            constrained_slots,
        }
    }

    /// Forces of the initial state (call once before stepping).
    pub fn initialise(&self, model: &mut Model<D>, s: &mut State<D>) -> u64 {
        self.apply_constraints(s, s.time);
        self.exchange(s);
        let broken = model.internal_force(&s.u, &mut s.f_int);
        if self.loading.has_loads() {
            for f in s.f_ext.iter_mut() {
                f.resize(model.slots(), 0.0);
            }
            self.loading.external_force(s.time, &mut s.f_ext);
        }
        broken
    }

    /// Whether component `d` of slot `i` is prescribed.
    pub fn is_constrained(&self, d: usize, i: usize) -> bool {
        self.constrained[d][i]
    }

    /// Per axis and slot: whether the component is prescribed.
    pub fn constrained(&self) -> &[Vec<bool>; D] {
        &self.constrained
    }

    /// Receives the neighbour ranks' displacements (distributed runs only).
    fn exchange(&self, s: &mut State<D>) {
        if let Some(p) = &self.part {
            let mut planes: Vec<&mut [f64]> = s.u.iter_mut().map(|v| v.as_mut_slice()).collect();
            crate::distributed::ops::exchange(p, &mut planes);
        }
    }

    /// Per axis: the prescribed slots, ascending.
    pub fn constrained_slots(&self) -> &[Vec<usize>; D] {
        &self.constrained_slots
    }

    fn apply_constraints(&self, s: &mut State<D>, t: f64) {
        for c in &self.loading.constraints {
            let (u, v, _) = c.at(t);
            for &i in &c.slots {
                s.u[c.axis][i] = u;
                s.v[c.axis][i] = v;
            }
        }
    }

    /// Half a velocity kick `v += (Δt/2) a` on the free components, with
    /// `a = f/m − α v` (mass-proportional damping, explicit in v), fused with the drift
    /// `u += Δt v` when `drift` is set. Element-wise, so parallel chunks give the same
    /// bits as a serial loop. Returns whether every new velocity is finite.
    fn kick(&self, model: &Model<D>, s: &mut State<D>, drift: bool) -> bool {
        let h = 0.5 * self.dt;
        let dt = self.dt;
        let inv_m = 1.0 / model.node_mass();
        let alpha = self.damping;
        let mut finite = true;
        // A distributed run moves only its own nodes; element-wise, so the same bits.
        let whole = 0..model.slots();
        let runs = self
            .part
            .as_ref()
            .map_or(std::slice::from_ref(&whole), |p| p.owned_runs());
        if let Some(g) = &model.graded {
            return self.kick_graded(s, inv_m, g, drift);
        }
        let k = Kick {
            h,
            dt,
            inv_m,
            alpha,
            drift,
        };
        for d in 0..D {
            let (fi, fe, cm) = (&s.f_int[d], &s.f_ext[d], &self.constrained[d]);
            // Every run cut in chunks, all in one parallel pass: a pencil owns one short
            // run per plane, and a pass per run costs a thread wake-up each.
            let work: Vec<(usize, &mut [f64], &mut [f64])> = runs
                .iter()
                .zip(split_runs(&mut s.u[d], runs))
                .zip(split_runs(&mut s.v[d], runs))
                .flat_map(|((r, u), v)| {
                    let chunks = u.chunks_mut(CHUNK).zip(v.chunks_mut(CHUNK));
                    chunks
                        .enumerate()
                        .map(move |(c, (uc, vc))| (r.start + c * CHUNK, uc, vc))
                })
                .collect();
            finite &= work
                .into_par_iter()
                .map(|(o, uc, vc)| {
                    let n = vc.len();
                    let fe = (!fe.is_empty()).then(|| &fe[o..o + n]);
                    k.chunk(uc, vc, &fi[o..o + n], fe, &cm[o..o + n])
                })
                .reduce(|| true, |a, b| a & b);
        }
        finite
    }

    /// [`Self::kick`] with per-node masses (graded FEM, one process), over the
    /// mesh's unknowns only: `inv_f` is each slot's inverse mass in lattice-node
    /// masses. Serial: the list is a few per cent of the lattice's slots, scattered,
    /// and waking a second thread costs more than it saves (as in ADR's node lists).
    /// A covered slot is left as it is: its displacement is the element's field, which
    /// a refinement writes in (Model::regrade) before it becomes an unknown.
    fn kick_graded(
        &self,
        s: &mut State<D>,
        inv_m: f64,
        g: &crate::fem::GradedMesh<D>,
        drift: bool,
    ) -> bool {
        let (h, dt, alpha) = (0.5 * self.dt, self.dt, self.damping);
        let inv_f = g.inverse_mass_factors();
        let mut finite = true;
        for d in 0..D {
            let (u, v, fi, fe, cm) = (
                &mut s.u[d],
                &mut s.v[d],
                &s.f_int[d],
                &s.f_ext[d],
                &self.constrained[d],
            );
            for &i in g.unknowns() {
                if !cm[i] {
                    let f = fi[i] + if fe.is_empty() { 0.0 } else { fe[i] };
                    v[i] += h * (f * (inv_m * inv_f[i]) - alpha * v[i]);
                    finite &= v[i].is_finite();
                }
                if drift {
                    u[i] += dt * v[i];
                }
            }
        }
        finite
    }

    /// One velocity-Verlet step. Returns the bonds broken in it.
    pub fn step(&self, model: &mut Model<D>, s: &mut State<D>) -> Result<u64, StepError> {
        let (broken, finite) = self.step_flagged(model, s);
        if !finite {
            self.check(model, s)?;
        }
        Ok(broken)
    }

    /// [`Self::step`] without the search for the bad node: returns the bonds broken and
    /// whether every new velocity (of this process's nodes) is finite. A distributed run
    /// agrees on the flag across ranks before any of them stops.
    pub fn step_flagged(&self, model: &mut Model<D>, s: &mut State<D>) -> (u64, bool) {
        let dt = self.dt;
        self.kick(model, s, true);
        s.time += dt;
        s.step += 1;
        self.apply_constraints(s, s.time);
        self.exchange(s);
        // On graded FEM the forces are zeroed at the unknowns only: the covered slots,
        // most of the lattice, hold zeros from the start (initialise).
        let unknowns = model.graded.as_ref().map(|g| g.unknowns_shared());
        let broken = model.internal_force_on(&s.u, &mut s.f_int, unknowns.as_deref());
        if self.loading.has_loads() {
            self.loading.external_force(s.time, &mut s.f_ext);
        }
        (broken, self.kick(model, s, false))
    }

    /// Acceleration of component `d` of slot `i` (m/s²).
    pub fn acceleration(&self, model: &Model<D>, s: &State<D>, d: usize, i: usize) -> f64 {
        if self.constrained[d][i] {
            self.loading
                .constraints
                .iter()
                .rev()
                .find(|c| c.axis == d && c.slots.contains(&i))
                .map_or(0.0, |c| c.at(s.time).2)
        } else {
            s.force(d, i) / model.node_mass_at(i) - self.damping * s.v[d][i]
        }
    }

    /// Stops the run on a non-finite displacement, naming the node and a likely cause.
    pub fn check(&self, model: &Model<D>, s: &State<D>) -> Result<(), StepError> {
        for d in 0..D {
            // Called only once a kick has seen a non-finite velocity: find the node.
            let bad = s.u[d]
                .iter()
                .zip(&s.v[d])
                .position(|(u, v)| !u.is_finite() || !v.is_finite());
            if let Some(i) = bad {
                return Err(self.non_finite_at(model, s.step, i));
            }
        }
        Ok(())
    }

    /// The report of a non-finite displacement or velocity at slot `i` after `step`.
    pub fn non_finite_at(&self, model: &Model<D>, step: u64, i: usize) -> StepError {
        let kind = match model.kind[i] {
            NodeKind::Pd => "PD point",
            NodeKind::Fem => "FEM node",
            NodeKind::Absent => "absent slot",
        };
        let limit = model.stable_time_step().limit();
        let cause = if self.dt > limit {
            format!(
                "the time step {:.3e} s exceeds the stable limit {:.3e} s; lower it",
                self.dt, limit
            )
        } else {
            "a free node, a load far beyond the material's strength, or a wrong material value"
                .to_string()
        };
        StepError {
            step,
            slot: i,
            position: model.position(i).to_vec(),
            message: format!(
                "displacement or velocity of this {kind} is not finite; likely cause: {cause}"
            ),
        }
    }
}

/// The slices of `s` at `runs` (ascending, disjoint).
fn split_runs<'a>(mut s: &'a mut [f64], runs: &[std::ops::Range<usize>]) -> Vec<&'a mut [f64]> {
    let mut out = Vec::with_capacity(runs.len());
    let mut at = 0;
    for r in runs {
        let (_, rest) = std::mem::take(&mut s).split_at_mut(r.start - at);
        let (piece, rest) = rest.split_at_mut(r.len());
        out.push(piece);
        s = rest;
        at = r.end;
    }
    out
}

/// The constants of one half kick (see [`Explicit::kick`]).
#[derive(Clone, Copy)]
struct Kick {
    h: f64,
    dt: f64,
    inv_m: f64,
    alpha: f64,
    drift: bool,
}

impl Kick {
    /// One chunk, compiled for AVX2 where the CPU has it (the baseline's two lanes made
    /// the kicks a sixth of a 2D step); no FMA contraction either way, so the bits are
    /// the same. Returns whether every new velocity is finite.
    fn chunk(
        self,
        u: &mut [f64],
        v: &mut [f64],
        fi: &[f64],
        fe: Option<&[f64]>,
        fixed: &[bool],
    ) -> bool {
        by_isa!(Isa::detected(),
            avx2: self.chunk_avx2(u, v, fi, fe, fixed),
            portable: self.chunk_body(u, v, fi, fe, fixed),
        )
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn chunk_avx2(
        self,
        u: &mut [f64],
        v: &mut [f64],
        fi: &[f64],
        fe: Option<&[f64]>,
        fixed: &[bool],
    ) -> bool {
        self.chunk_body(u, v, fi, fe, fixed)
    }

    /// Branch-free (a select, not a skip) so that it vectorises; the finiteness flag is
    /// an AND, which needs no reassociation; the drift rides in the same pass.
    #[inline(always)]
    fn chunk_body(
        self,
        u: &mut [f64],
        v: &mut [f64],
        fi: &[f64],
        fe: Option<&[f64]>,
        fixed: &[bool],
    ) -> bool {
        let Kick {
            h,
            dt,
            inv_m,
            alpha,
            drift,
        } = self;
        let n = v.len();
        let (u, fi, fixed) = (&mut u[..n], &fi[..n], &fixed[..n]);
        let mut finite = true;
        match fe {
            None => {
                for i in 0..n {
                    let kicked = v[i] + h * (fi[i] * inv_m - alpha * v[i]);
                    v[i] = if fixed[i] { v[i] } else { kicked };
                    finite &= v[i].is_finite();
                    if drift {
                        u[i] += dt * v[i];
                    }
                }
            }
            Some(fe) => {
                let fe = &fe[..n];
                for i in 0..n {
                    let kicked = v[i] + h * ((fi[i] + fe[i]) * inv_m - alpha * v[i]);
                    v[i] = if fixed[i] { v[i] } else { kicked };
                    finite &= v[i].is_finite();
                    if drift {
                        u[i] += dt * v[i];
                    }
                }
            }
        }
        finite
    }
}
