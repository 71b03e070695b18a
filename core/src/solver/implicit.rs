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
pub(crate) const AT_CRITICAL: f64 = 1e-5;

/// The largest load factor that still breaks at `base`: `base (1 + margin)`, carried
/// on through every chain of factors each within the margin of the last, so that the
/// cut falls in a gap of at least that margin. Mirror-image bonds whose factors differ
/// by less than the margin then never fall on two sides of it, however close to its
/// edge they lie. (The margin itself must exceed the solution's error: see where it is
/// chosen in [`ImplicitSteps::advance`].)
pub(crate) fn tie_limit(base: f64, bonds: &[crate::pd::bonds::CriticalBond], margin: f64) -> f64 {
    let mut limit = base * (1.0 + margin);
    let mut above: Vec<f64> = bonds.iter().map(|b| b.2).filter(|&l| l > limit).collect();
    above.sort_by(f64::total_cmp);
    for l in above {
        if l > limit * (1.0 + margin) {
            break;
        }
        limit = l;
    }
    limit
}

/// Stabilisation of PD unknowns against broken-off points (StaticSolver::stabilise).
pub(crate) const STABILISE: f64 = 1e-9;

/// Relative fall of a patch's residual at which its relaxation stops: the patch's own
/// truncation (everything outside held) is the larger error. On the hole plate 1e-3 and
/// 1e-5 break the same 2,560 bonds in the same 5 whole-model solves, the 200 mm plate
/// reaches the same peak; 1e-3 takes 40 % less time.
const PATCH_TOL: f64 = 1e-3;

/// How many of the latest Krylov solves' corrections start the next solve
/// (StaticSolver::recycle): on the 200 mm plate of docs/validation.md 8 halve the
/// iterations of a cascade's whole-model solves.
pub const CASCADE_RECYCLE: usize = 8;

/// How much wider a cascade's second patch is than its first, tried before a
/// whole-model solve when the first finds nothing: the crack's recent path has opened
/// further than one patch sees, and a wider patch still costs a small fraction of a
/// solve (the 200 mm plate of docs/notes/2026-12-performance.md: 53 whole-model solves without it, 28 with it).
const WIDEN: usize = 3;

/// The next round's solve in [`ImplicitSteps::advance`].
#[derive(Clone, Debug, PartialEq)]
enum Next {
    /// The whole model, to the full tolerance.
    Full,
    /// The whole model, to the cascade tolerance.
    Loose,
    /// Patches around these slots (the ends of the bonds just broken), the patch
    /// radius widened by [`WIDEN`] this many times.
    Patches(Vec<usize>, u32),
}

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
    /// Relative residual of the solves inside a cascade (see [`Self::advance`]).
    cascade_tol: f64,
    /// Cells around the bonds just broken that a cascade's local relaxation covers
    /// (0: none, whole-model solves only).
    pub patch_radius: usize,
    /// Local relaxations made so far, over all calls of [`Self::advance`].
    pub relaxations: u64,
    /// Krylov iterations of the whole-model solves this process made (a resumed run
    /// counts from its resume: checkpoints do not keep it).
    pub iterations: u64,
    /// Check each patch round against the whole model's residual before it decides
    /// (see [`Self::advance`]); `false`: patch rounds decide on their own.
    pub certify: bool,
    /// The unit-load solution and the intact-bond count it was solved with: while no
    /// bond breaks, the next load step needs no new solve (u scales with the load).
    last: Option<(u64, [Vec<f64>; D])>,
}

impl<const D: usize> ImplicitSteps<D> {
    /// A stepper for `model` under `loading` (proportional: every prescribed value and
    /// load scales with one factor). `tol` is the Krylov relative residual of every
    /// solve whose result is kept or sets a load; `cascade_tol` (≥ `tol`) that of the
    /// re-solves in between, which only decide which further bonds break at a load
    /// already reached (see [`Self::advance`]).
    pub fn new(
        model: &Model<D>,
        loading: &Loading<D>,
        method: Method,
        (tol, cascade_tol): (f64, f64),
        rule: BreakRule,
        max_rounds: u64,
    ) -> Result<Self, StaticError> {
        let mut solver = StaticSolver::new(model, loading, method, tol)?;
        solver.stabilise(model, STABILISE);
        // Signals stop the run between load steps, where it checkpoints.
        solver.poll_signals = false;
        solver.damage_aware = true;
        solver.recycle(CASCADE_RECYCLE);
        Ok(Self {
            solver,
            factor: 0.0,
            rule,
            max_rounds,
            cascade_tol: cascade_tol.max(tol),
            patch_radius: 0,
            relaxations: 0,
            iterations: 0,
            certify: true,
            last: None,
        })
    }

    /// Starts each Krylov solve from the least-residual combination of the latest
    /// `keep` solves' corrections (StaticSolver::recycle; 0: from the last solution
    /// only). Default [`CASCADE_RECYCLE`].
    pub fn recycle(&mut self, keep: usize) {
        self.solver.recycle(keep);
    }

    /// The linear solver's method and unknowns.
    pub fn solver(&self) -> &StaticSolver<D> {
        &self.solver
    }

    /// Writes the stepper's state (load reached, the last unit-load solution, the
    /// solver's warm start) to a checkpoint, so that a resumed run repeats no solve.
    pub fn save(&self, e: &mut crate::io::checkpoint::Encoder) {
        e.f64(self.factor);
        e.u64(self.relaxations);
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
        self.relaxations = d.u64()?;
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
    ///
    /// A running crack breaks bonds at one load round after round (a cascade: about one
    /// lattice cell a round), and most of the solves are those re-solves. They only
    /// decide which bonds are past their critical stretch at a load already reached, so
    /// they are approximate, in grades (docs/model.md §4): a patch around the bonds just
    /// broken ([`Self::patch_radius`], solver::patch), then one `WIDEN` (3) times as wide,
    /// then the whole model to `cascade_tol`, each tried only when the one before finds
    /// nothing more; bonds within ten times `cascade_tol` of the same load break
    /// together in those rounds. Whenever they all find no bond past at the current
    /// load, a solve to the full tolerance decides: the next break load (so the peak),
    /// the state returned and every history row come from full solves. With
    /// [`Self::certify`] a patch round decides only if the whole model's relative
    /// residual after it is within `cascade_tol`; otherwise that round is a whole-model
    /// solve to `cascade_tol` from the patch's field, so that the path is that of
    /// whole-model re-solves.
    pub fn advance(
        &mut self,
        model: &mut Model<D>,
        target: f64,
        s: &mut State<D>,
        mut at_break: impl FnMut(&Model<D>, &State<D>, f64),
    ) -> Result<Advance, StaticError> {
        let mut rep = Advance::default();
        // A resumed run starts a load step without them.
        self.solver.forget_recycled();
        let is_pd = model.is_pd();
        let intact0 = model.bonds.state.count_intact();
        let mut rounds_here = 0u64;
        let full_tol = self.solver.tolerance();
        let reach = model.bonds.stencil.reach();
        // What the next round solves: the whole model to the full tolerance, the whole
        // model to the cascade's, or patches around the bonds the last round broke.
        let mut next = Next::Full;
        // The approximation a cascade carries from round to round.
        let mut current: Option<[Vec<f64>; D]> = None;
        loop {
            let intact = model.bonds.state.count_intact();
            let mut fell_back = false;
            let (u1, scan) = match (self.last.take(), &next) {
                (Some((n, u1)), _) if n == intact => (u1, None),
                (_, Next::Patches(ends, widened)) => {
                    let mut u1 = current.take().expect("a cascade carries its solution");
                    let radius = self.patch_radius * WIDEN.pow(*widened);
                    let spans =
                        super::patch::spans_around(&model.grid, ends.iter().copied(), radius);
                    self.solver.relax_patch(model, &mut u1, &spans, PATCH_TOL);
                    self.relaxations += 1;
                    // The certificate: a patch round may decide what breaks only if it
                    // left the whole model as close to equilibrium as a cascade's
                    // whole-model solve must come (the same residual, the same
                    // tolerance). Otherwise the load it shed has gone further than the
                    // patch reaches: solve the whole model, starting from the patch.
                    if self.certify && self.solver.relative_residual(model, &u1) > self.cascade_tol
                    {
                        self.solver.start_from(&u1);
                        rep.solves += 1;
                        fell_back = true;
                        let sol = self.solver.solve_to(model, self.cascade_tol)?;
                        self.iterations += sol.iterations as u64;
                        (sol.u, None)
                    } else {
                        let scan = super::patch::spans_around(
                            &model.grid,
                            ends.iter().copied(),
                            radius + reach,
                        );
                        (u1, Some(scan))
                    }
                }
                (_, n) => {
                    if let Some(u) = current.take() {
                        self.solver.start_from(&u);
                    }
                    rep.solves += 1;
                    let tol = if *n == Next::Loose {
                        self.cascade_tol
                    } else {
                        full_tol
                    };
                    let sol = self.solver.solve_to(model, tol)?;
                    self.iterations += sol.iterations as u64;
                    (sol.u, None)
                }
            };
            if fell_back {
                next = Next::Loose;
            }
            // Every bond that can break in this call has λ ≤ max(target, λ reached)·(1 + AT_CRITICAL).
            let cap = target.max(self.factor) * (1.0 + AT_CRITICAL);
            let (lam_min, bonds) = model
                .bonds
                .critical_factors_below(&u1, cap, scan.as_deref());
            let approximate =
                scan.is_some() || (next == Next::Loose && self.cascade_tol > full_tol);
            if approximate && lam_min >= self.factor {
                // This approximation breaks nothing more at the load reached: go on
                // with a better one (patches → whole model, loose → full tolerance),
                // starting from it.
                next = match (&next, scan.is_some()) {
                    (Next::Patches(ends, 0), true) => Next::Patches(ends.clone(), 1),
                    (_, true) if self.cascade_tol > full_tol => Next::Loose,
                    _ => Next::Full,
                };
                current = Some(u1);
                continue;
            }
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
            let limit = tie_limit(
                match self.rule {
                    BreakRule::All => lam,
                    BreakRule::Worst => lam_min,
                },
                &bonds,
                // A cascade's approximate solutions set stretches to about the cascade
                // tolerance: ties are counted to ten times that, so that its error
                // cannot split mirror-image bonds (the 45° DLSP: 1.4 mm from point
                // symmetry with the full solves' margin, exactly symmetric with this).
                if approximate {
                    AT_CRITICAL.max(10.0 * self.cascade_tol)
                } else {
                    AT_CRITICAL
                },
            );
            let mut ends = Vec::new();
            for &(i, k, l) in &bonds {
                if l <= limit && model.bonds.state.intact(i, k) {
                    model.bonds.break_bond(i, k, &is_pd);
                    ends.push(i);
                    ends.push((i as isize + model.bonds.stencil.offsets[k].delta) as usize);
                }
            }
            if scan.is_none() {
                rounds_here += 1;
            }
            // Patches need every bond past s0 broken each round (they look nowhere
            // else), which the `worst` rule does not do.
            next = if self.patch_radius > 0 && self.rule == BreakRule::All {
                Next::Patches(ends, 0)
            } else if self.cascade_tol > full_tol {
                Next::Loose
            } else {
                Next::Full
            };
            current = Some(u1);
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
