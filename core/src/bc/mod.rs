//! Prescribed displacements and velocities, nodal loads, body forces, time ramps and
//! initial conditions.

use serde::{Deserialize, Serialize};

/// A time history multiplier r(t) (–) for a prescribed value.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(tag = "type", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Ramp {
    /// r = 1 at all times.
    #[default]
    Constant,
    /// r rises linearly from 0 at t = 0 to 1 at `duration` (s), then stays at 1.
    Linear {
        /// Rise time (s).
        duration: f64,
    },
    /// r rises as the smooth step `3τ² − 2τ³`, τ = t/duration, then stays at 1:
    /// no jump in velocity at either end of the rise.
    Smooth {
        /// Rise time (s).
        duration: f64,
    },
}

impl Ramp {
    /// r(t).
    pub fn value(&self, t: f64) -> f64 {
        match *self {
            Ramp::Constant => 1.0,
            Ramp::Linear { duration } => (t / duration).clamp(0.0, 1.0),
            Ramp::Smooth { duration } => {
                let x = (t / duration).clamp(0.0, 1.0);
                x * x * (3.0 - 2.0 * x)
            }
        }
    }

    /// ∫₀ᵗ r dτ (s): what a prescribed velocity integrates to.
    pub fn integral(&self, t: f64) -> f64 {
        match *self {
            Ramp::Constant => t,
            Ramp::Linear { duration } => {
                if t < duration {
                    0.5 * t * t / duration
                } else {
                    t - 0.5 * duration
                }
            }
            Ramp::Smooth { duration } => {
                if t < duration {
                    let x = t / duration;
                    duration * (x * x * x - 0.5 * x * x * x * x)
                } else {
                    t - 0.5 * duration
                }
            }
        }
    }

    /// dr/dt (1/s).
    pub fn rate(&self, t: f64) -> f64 {
        match *self {
            Ramp::Constant => 0.0,
            Ramp::Linear { duration } => {
                if t < duration {
                    1.0 / duration
                } else {
                    0.0
                }
            }
            Ramp::Smooth { duration } => {
                if t < duration {
                    let x = t / duration;
                    6.0 * x * (1.0 - x) / duration
                } else {
                    0.0
                }
            }
        }
    }
}

/// What a constraint prescribes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Prescribed {
    /// u(t) = value · r(t) (m).
    Displacement,
    /// u̇(t) = value · r(t) (m/s); u(t) = value · ∫r.
    Velocity,
}

/// One prescribed component on a set of nodes.
#[derive(Clone, Debug, PartialEq)]
pub struct Constraint {
    /// Slots of the constrained nodes.
    pub slots: Vec<usize>,
    /// Axis (0 = x, 1 = y, 2 = z).
    pub axis: usize,
    /// Displacement or velocity.
    pub kind: Prescribed,
    /// Amplitude (m or m/s).
    pub value: f64,
    /// Time history.
    pub ramp: Ramp,
}

impl Constraint {
    /// Prescribed (displacement, velocity, acceleration) at time `t`.
    pub fn at(&self, t: f64) -> (f64, f64, f64) {
        match self.kind {
            Prescribed::Displacement => (
                self.value * self.ramp.value(t),
                self.value * self.ramp.rate(t),
                0.0,
            ),
            Prescribed::Velocity => (
                self.value * self.ramp.integral(t),
                self.value * self.ramp.value(t),
                self.value * self.ramp.rate(t),
            ),
        }
    }
}

/// Nodal forces (N) applied with a ramp.
#[derive(Clone, Debug, PartialEq)]
pub struct NodalLoad<const D: usize> {
    /// (slot, force) pairs (N).
    pub forces: Vec<(usize, [f64; D])>,
    /// Time history.
    pub ramp: Ramp,
}

/// All boundary conditions and loads of a run.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Loading<const D: usize> {
    /// Prescribed components.
    pub constraints: Vec<Constraint>,
    /// Nodal loads (tractions and body forces are turned into these).
    pub loads: Vec<NodalLoad<D>>,
}

impl<const D: usize> Loading<D> {
    /// Writes the external nodal forces at time `t` (N) into `f` at the loaded slots.
    /// `f` must be zero everywhere else, as it is when this is all that writes it:
    /// only the loaded entries are cleared, so a rank of a split run writes its own
    /// loaded nodes, not every page of the lattice's force planes.
    pub fn external_force(&self, t: f64, f: &mut [Vec<f64>; D]) {
        for l in &self.loads {
            for &(i, _) in &l.forces {
                for fd in f.iter_mut() {
                    fd[i] = 0.0;
                }
            }
        }
        for l in &self.loads {
            let r = l.ramp.value(t);
            for &(i, v) in &l.forces {
                for d in 0..D {
                    f[d][i] += v[d] * r;
                }
            }
        }
    }

    /// Whether any external nodal load exists.
    pub fn has_loads(&self) -> bool {
        self.loads.iter().any(|l| !l.forces.is_empty())
    }

    /// Per slot and axis: whether the component is prescribed (`slots` long each).
    pub fn constrained_mask(&self, slots: usize) -> [Vec<bool>; D] {
        let mut m: [Vec<bool>; D] = std::array::from_fn(|_| vec![false; slots]);
        for c in &self.constraints {
            for &i in &c.slots {
                m[c.axis][i] = true;
            }
        }
        m
    }

    /// Per axis: the prescribed slots, ascending, each once.
    pub fn constrained_slots(&self) -> [Vec<usize>; D] {
        std::array::from_fn(|d| {
            let mut v: Vec<usize> = self
                .constraints
                .iter()
                .filter(|c| c.axis == d)
                .flat_map(|c| c.slots.iter().copied())
                .collect();
            v.sort_unstable();
            v.dedup();
            v
        })
    }

    /// The constraints and loads of the slots that `keep` accepts, in their order: a
    /// rank of a split run keeps its own nodes', so that no rank holds the whole
    /// model's grips (a list entry is 8 bytes, 16 + 8D for a load).
    pub fn kept(mut self, keep: impl Fn(usize) -> bool) -> Self {
        for c in &mut self.constraints {
            c.slots.retain(|&i| keep(i));
            c.slots.shrink_to_fit();
        }
        for l in &mut self.loads {
            l.forces.retain(|f| keep(f.0));
            l.forces.shrink_to_fit();
        }
        self
    }
}
