//! Quasi-static fracture by implicit load steps: each equilibrium is one linear solve of
//! the small-strain system with the broken bonds removed, instead of thousands of ADR
//! iterations. In a linear model the displacement at load factor λ is `λ u1`, with `u1`
//! the solution at the full prescribed values, so the load at which the next bond
//! breaks is known exactly: `λ_c = min over intact bonds of s_c / s(u1)`. The stepper
//! goes from break to break: to `λ_c` if it comes before the step's target, breaks
//! bonds there, re-solves at the same load until none is past its critical stretch,
//! then goes on. The peak is therefore found without a fine load ramp, and the
//! softening branch follows under displacement control.

use super::statics::{Method, StaticError, StaticSolver};
use super::State;
use crate::bc::Loading;
use crate::coupling::Model;

/// Which bonds break at a load where several are past their critical stretch.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BreakRule {
    /// All of them, then re-solve.
    All,
    /// Only the most overstressed one (and exact ties), then re-solve: slower, and the
    /// crack path cannot depend on how many bonds one solve breaks.
    Worst,
}

/// Relative margin within which bonds count as reaching their critical stretch at the
/// same load. It must exceed the linear solve's own error: mirror-image bonds of a
/// point-symmetric problem reach s0 at loads that differ only by that error, and
/// breaking one before the other lets the two cracks part ways (the DLSP at 2 mm: the
/// paths 34 mm from point symmetry with 1e-12, exactly symmetric with 1e-5, at α = 0
/// and 45). A load resolved to 1e-5 is far inside any fracture figure.
const AT_CRITICAL: f64 = 1e-5;

/// Stabilisation of PD unknowns against broken-off points (StaticSolver::stabilise).
const STABILISE: f64 = 1e-9;

/// What one call of [`ImplicitSteps::advance`] did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Advance {
    /// Linear solves made.
    pub solves: u64,
    /// Bonds broken (each PD–PD bond counted at both ends, as elsewhere).
    pub broken: u64,
    /// Whether the re-solve cap stopped bonds still past their critical stretch.
    pub capped: bool,
}

/// The implicit quasi-static stepper: a reusable static solver and the load reached.
pub struct ImplicitSteps<const D: usize> {
    solver: StaticSolver<D>,
    /// Load factor reached (fraction of the prescribed values).
    pub factor: f64,
    rule: BreakRule,
    max_rounds: u64,
    /// The unit-load solution and the intact-bond count it was solved with: while no
    /// bond breaks, the next load step needs no new solve (u scales with the load).
    last: Option<(u64, [Vec<f64>; D])>,
}

impl<const D: usize> ImplicitSteps<D> {
    /// A stepper for `model` under `loading` (proportional: every prescribed value and
    /// load scales with one factor).
    pub fn new(
        model: &Model<D>,
        loading: &Loading<D>,
        method: Method,
        tol: f64,
        rule: BreakRule,
        max_rounds: u64,
    ) -> Result<Self, StaticError> {
        let mut solver = StaticSolver::new(model, loading, method, tol)?;
        solver.stabilise(model, STABILISE);
        // Signals stop the run between load steps, where it checkpoints.
        solver.poll_signals = false;
        Ok(Self {
            solver,
            factor: 0.0,
            rule,
            max_rounds,
            last: None,
        })
    }

    /// The linear solver's method and unknowns.
    pub fn solver(&self) -> &StaticSolver<D> {
        &self.solver
    }

    /// Writes the stepper's state (load reached, the last unit-load solution, the
    /// solver's warm start) to a checkpoint, so that a resumed run repeats no solve.
    pub fn save(&self, e: &mut crate::io::checkpoint::Encoder) {
        e.f64(self.factor);
        e.f64s(self.solver.warm_start());
        match &self.last {
            None => e.u64(0),
            Some((n, u1)) => {
                e.u64(1);
                e.u64(*n);
                for v in u1 {
                    e.f64s(v);
                }
            }
        }
    }

    /// Reads what [`Self::save`] wrote.
    pub fn restore(
        &mut self,
        d: &mut crate::io::checkpoint::Decoder,
    ) -> Result<(), crate::io::checkpoint::CheckpointError> {
        use crate::io::checkpoint::CheckpointError;
        self.factor = d.f64()?;
        self.solver
            .set_warm_start(d.f64s()?)
            .map_err(|e| CheckpointError(e.0))?;
        self.last = if d.u64()? == 1 {
            let n = d.u64()?;
            let mut u1: [Vec<f64>; D] = std::array::from_fn(|_| Vec::new());
            for v in u1.iter_mut() {
                *v = d.f64s()?;
            }
            Some((n, u1))
        } else {
            None
        };
        Ok(())
    }

    /// Raises the load to `target`, breaking bonds on the way and re-solving at each
    /// break load until no intact bond is past its critical stretch (or `max_rounds`
    /// re-solves at one load). `s.u` and `s.f_int` end in equilibrium at `target`.
    /// `at_break` sees the state just before bonds break at each new, higher break load
    /// (the points of the load–displacement curve between steps, the peak among them).
    pub fn advance(
        &mut self,
        model: &mut Model<D>,
        target: f64,
        s: &mut State<D>,
        mut at_break: impl FnMut(&Model<D>, &State<D>, f64),
    ) -> Result<Advance, StaticError> {
        let mut rep = Advance::default();
        let is_pd = model.is_pd();
        let intact0 = model.bonds.state.count_intact();
        let mut rounds_here = 0u64;
        loop {
            let intact = model.bonds.state.count_intact();
            let u1 = match self.last.take() {
                Some((n, u1)) if n == intact => u1,
                _ => {
                    rep.solves += 1;
                    self.solver.solve(model)?.u
                }
            };
            let bonds = model.bonds.critical_factors(&u1);
            let lam_min = bonds.iter().map(|b| b.2).fold(f64::INFINITY, f64::min);
            if lam_min > target {
                self.set(model, s, &u1, target);
                rep.broken = intact0 - model.bonds.state.count_intact();
                self.last = Some((intact, u1));
                return Ok(rep);
            }
            let lam = lam_min.max(self.factor);
            if lam > self.factor {
                rounds_here = 0;
                self.set(model, s, &u1, lam);
                at_break(model, s, lam);
            }
            if rounds_here >= self.max_rounds {
                rep.capped = true;
                self.set(model, s, &u1, target.max(lam));
                rep.broken = intact0 - model.bonds.state.count_intact();
                return Ok(rep);
            }
            let limit = match self.rule {
                BreakRule::All => lam,
                BreakRule::Worst => lam_min,
            } * (1.0 + AT_CRITICAL);
            for &(i, k, l) in &bonds {
                if l <= limit && model.bonds.state.intact(i, k) {
                    model.bonds.break_bond(i, k, &is_pd);
                }
            }
            rounds_here += 1;
        }
    }

    /// Equilibrium at load factor `lam` from the unit-load solution `u1`.
    fn set(&mut self, model: &Model<D>, s: &mut State<D>, u1: &[Vec<f64>; D], lam: f64) {
        for d in 0..D {
            for (u, &v) in s.u[d].iter_mut().zip(&u1[d]) {
                *u = lam * v;
            }
        }
        model.linear_force(&s.u, &mut s.f_int);
        self.factor = lam;
    }
}
