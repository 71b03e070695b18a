//! Explicit dynamics: velocity Verlet (central difference) with lumped masses.

use super::State;
use crate::bc::Loading;
use crate::coupling::{Model, NodeKind};
use std::fmt;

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
    constrained: [Vec<bool>; D],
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
        Self {
            dt,
            loading,
            damping: 0.0,
            constrained,
        }
    }

    /// Forces and accelerations of the initial state (call once before stepping).
    pub fn initialise(&self, model: &mut Model<D>, s: &mut State<D>) -> u64 {
        self.apply_constraints(s, s.time);
        let broken = model.internal_force(&s.u, &mut s.f_int);
        self.loading.external_force(s.time, &mut s.f_ext);
        self.accelerations(model, s);
        broken
    }

    fn apply_constraints(&self, s: &mut State<D>, t: f64) {
        for c in &self.loading.constraints {
            let (u, v, a) = c.at(t);
            for &i in &c.slots {
                s.u[c.axis][i] = u;
                s.v[c.axis][i] = v;
                s.a[c.axis][i] = a;
            }
        }
    }

    fn accelerations(&self, model: &Model<D>, s: &mut State<D>) {
        let inv_m = 1.0 / model.node_mass();
        let alpha = self.damping;
        for d in 0..D {
            let (a, fi, fe, v, cm) = (
                &mut s.a[d],
                &s.f_int[d],
                &s.f_ext[d],
                &s.v[d],
                &self.constrained[d],
            );
            for i in 0..a.len() {
                if !cm[i] {
                    a[i] = (fi[i] + fe[i]) * inv_m - alpha * v[i];
                }
            }
        }
    }

    /// One velocity-Verlet step. Returns the bonds broken in it.
    pub fn step(&self, model: &mut Model<D>, s: &mut State<D>) -> Result<u64, StepError> {
        let dt = self.dt;
        let h = 0.5 * dt;
        for d in 0..D {
            let (u, v, a) = (&mut s.u[d], &mut s.v[d], &s.a[d]);
            for i in 0..u.len() {
                v[i] += h * a[i];
                u[i] += dt * v[i];
            }
        }
        s.time += dt;
        s.step += 1;
        self.apply_constraints(s, s.time);
        let broken = model.internal_force(&s.u, &mut s.f_int);
        if self.loading.has_loads() {
            self.loading.external_force(s.time, &mut s.f_ext);
        }
        // Half-step velocity enters the damping term: explicit, first order in α.
        self.accelerations(model, s);
        for d in 0..D {
            let (v, a, cm) = (&mut s.v[d], &s.a[d], &self.constrained[d]);
            for i in 0..v.len() {
                if !cm[i] {
                    v[i] += h * a[i];
                }
            }
        }
        self.check(model, s)?;
        Ok(broken)
    }

    /// Stops the run on a non-finite displacement, naming the node and a likely cause.
    fn check(&self, model: &Model<D>, s: &State<D>) -> Result<(), StepError> {
        for d in 0..D {
            if let Some(i) = s.u[d].iter().position(|x| !x.is_finite()) {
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
                    "a free node, a load far beyond the material's strength, or a wrong material value".to_string()
                };
                return Err(StepError {
                    step: s.step,
                    slot: i,
                    position: model.grid.position(i).to_vec(),
                    message: format!(
                        "displacement of this {kind} is not finite; likely cause: {cause}"
                    ),
                });
            }
        }
        Ok(())
    }
}
