//! Implicit load steps on a mesh model (`geometry.mesh`): the lattice's stepper
//! ([`super::implicit`]) on a model whose bonds are neighbour lists. Each equilibrium
//! is one linear solve of the small-strain system with the broken bonds removed; in a
//! linear model the displacement at load factor λ is `λ u1`, so the load at which the
//! next bond breaks is exact, `λ_c = min s0 / s(u1)` over the intact bonds, and the
//! stepper goes from break to break. Bonds at or past their critical stretch break
//! (all of them, or the worst, with the lattice's tie margin), and the same load is
//! re-solved until none is past it.
//!
//! Every re-solve is of the whole model to the full tolerance: the exact path, which
//! the lattice's cascade certifies its patches against. A mesh has no slot grid for
//! patches. Direct re-solves keep the LU's analysis and iterate on the last factor
//! before refactoring ([`MeshResolver`]); Krylov ones start from the last solution.

use super::implicit::{tie_limit, Advance, BreakRule, AT_CRITICAL, STABILISE};
use super::statics::mesh::{mesh_direct_limit, solve_mesh_with, MeshResolver, MeshSolveExtras};
use super::statics::{Method, StaticError};
use crate::coupling::mesh_model::MeshModel;
use crate::lattice::NodeKind;
use crate::pd::bonds::CriticalBond;
use rayon::prelude::*;

/// The implicit stepper on a mesh: its solves' settings, the load reached, the last
/// unit-load solution.
pub struct MeshImplicitSteps<const D: usize> {
    /// Load factor reached (fraction of the prescribed values and loads).
    pub factor: f64,
    /// Linear solves made, over all calls of [`Self::advance`].
    pub solves: u64,
    /// Wall time of those solves (s).
    pub solve_s: f64,
    /// Unknowns of the solves.
    pub unknowns: usize,
    /// Iterations of the last iterative solve (`None` for the direct one).
    pub iterations: Option<u64>,
    method: Method,
    tolerance: f64,
    /// The kept LU of direct re-solves (`None`: BiCGSTAB + ILU(0)).
    pub resolver: Option<MeshResolver>,
    rule: BreakRule,
    max_rounds: u64,
    /// Critical stretch of every bond (–).
    s0: f64,
    /// The PD points' diagonal shift (N/m, per node and axis).
    shift: Vec<f64>,
    /// The unit-load solution and the intact-bond count it was solved with: while no
    /// bond breaks, the next load step needs no new solve (u scales with the load).
    last: Option<(u64, [Vec<f64>; D])>,
}

impl<const D: usize> MeshImplicitSteps<D> {
    /// A stepper for `model` whose bonds break at the critical stretch `s0` (–); its
    /// solves use `method` to the relative residual `tolerance`; `rule` and
    /// `max_rounds` (re-solves at one load) as the lattice's.
    pub fn new(
        model: &MeshModel<D>,
        prescribed: &[Option<f64>],
        (method, tolerance): (Method, f64),
        rule: BreakRule,
        max_rounds: u64,
        s0: f64,
    ) -> Self {
        // The lattice's stabilisation: a shift of STABILISE times each PD unknown's
        // diagonal with every bond intact. A point cut loose carries no load, so the
        // shift holds it in place; elsewhere it changes the answer by about 1e-9.
        let mut shift = vec![0.0; model.nodes() * D];
        if let Some(b) = &model.bonds {
            for i in (0..model.nodes()).filter(|&i| model.kind[i] == NodeKind::Pd) {
                for k in b.start[i]..b.start[i + 1] {
                    let kb = b.intact_stiffness(k);
                    for p in 0..D {
                        shift[i * D + p] += STABILISE * kb[p][p];
                    }
                }
            }
        }
        let unknowns = (0..model.nodes() * D)
            .filter(|&g| model.used[g / D] && prescribed[g].is_none())
            .count();
        let direct = match method {
            Method::Direct => true,
            Method::Krylov => false,
            Method::Auto => unknowns <= mesh_direct_limit(D),
        };
        Self {
            resolver: direct.then(MeshResolver::default),
            factor: 0.0,
            solves: 0,
            solve_s: 0.0,
            unknowns: 0,
            iterations: None,
            method,
            tolerance,
            rule,
            max_rounds,
            s0,
            shift,
            last: None,
        }
    }

    /// The intact bonds whose break factor `s0 / s(u1)` is at most `cap`, in point and
    /// bond order, and the smallest factor over all intact bonds (∞ if none stretches).
    fn critical(
        &self,
        model: &MeshModel<D>,
        u1: &[Vec<f64>; D],
        cap: f64,
    ) -> (f64, Vec<CriticalBond>) {
        let Some(b) = &model.bonds else {
            return (f64::INFINITY, Vec::new());
        };
        let per_point: Vec<(f64, Vec<CriticalBond>)> = (0..model.nodes())
            .into_par_iter()
            .map(|i| {
                let mut min = f64::INFINITY;
                let mut out = Vec::new();
                if model.kind[i] != NodeKind::Pd {
                    return (min, out);
                }
                for k in b.start[i]..b.start[i + 1] {
                    if !b.intact[k] || b.unbreakable[k] {
                        continue;
                    }
                    let s = b.stretch(k, i, u1);
                    if s > 0.0 {
                        let l = self.s0 / s;
                        min = min.min(l);
                        if l <= cap {
                            out.push((i, k, l));
                        }
                    }
                }
                (min, out)
            })
            .collect();
        let min = per_point.iter().map(|p| p.0).fold(f64::INFINITY, f64::min);
        (min, per_point.into_iter().flat_map(|p| p.1).collect())
    }

    /// Raises the load to `target` (a factor of the full `prescribed` displacements and
    /// `loads`), breaking bonds on the way and re-solving at each break load until no
    /// intact bond is past its critical stretch (or `max_rounds` re-solves at one
    /// load). `u` ends in equilibrium at the factor reached. `at_break` sees the state
    /// just before bonds break at each new, higher break load (the points of the
    /// load–displacement curve between steps, the peak among them), with the factor
    /// and the solves made so far.
    pub fn advance(
        &mut self,
        model: &mut MeshModel<D>,
        (prescribed, loads): (&[Option<f64>], &[[f64; D]]),
        target: f64,
        u: &mut [Vec<f64>; D],
        mut at_break: impl FnMut(&MeshModel<D>, &[Vec<f64>; D], f64, u64),
    ) -> Result<Advance, StaticError> {
        let mut rep = Advance::default();
        let count = |m: &MeshModel<D>| m.bonds.as_ref().map_or(0, |b| b.count_intact());
        let intact0 = count(model);
        let mut rounds_here = 0u64;
        // The last solution, the next iterative solve's start.
        let mut current: Option<[Vec<f64>; D]> = None;
        loop {
            let intact = count(model);
            let u1 = match self.last.take() {
                Some((n, u1)) if n == intact => u1,
                last => {
                    let start = current.take().or(last.map(|l| l.1));
                    let sol = match &mut self.resolver {
                        Some(r) => r.solve(
                            model,
                            (prescribed, loads),
                            &self.shift,
                            start.as_ref(),
                            self.tolerance,
                        )?,
                        None => solve_mesh_with(
                            model,
                            prescribed,
                            loads,
                            (self.method, self.tolerance),
                            &MeshSolveExtras {
                                shift: Some(&self.shift),
                                start: start.as_ref(),
                            },
                        )?,
                    };
                    self.solves += 1;
                    rep.solves += 1;
                    self.solve_s += sol.solve_s;
                    self.unknowns = sol.unknowns;
                    self.iterations = sol.iterations;
                    sol.u
                }
            };
            let cap = target.max(self.factor) * (1.0 + AT_CRITICAL);
            let (lam_min, bonds) = self.critical(model, &u1, cap);
            if lam_min > target {
                self.set(u, &u1, target);
                rep.broken = intact0 - count(model);
                self.last = Some((intact, u1));
                return Ok(rep);
            }
            let lam = lam_min.max(self.factor);
            if lam > self.factor {
                rounds_here = 0;
                self.set(u, &u1, lam);
                at_break(model, u, lam, self.solves);
            }
            if rounds_here >= self.max_rounds {
                rep.capped = true;
                self.set(u, &u1, target.max(lam));
                rep.broken = intact0 - count(model);
                return Ok(rep);
            }
            let base = match self.rule {
                BreakRule::All => lam,
                BreakRule::Worst => lam_min,
            };
            let limit = tie_limit(base, &bonds, AT_CRITICAL);
            let pd = model.bonds.as_mut().expect("bonds past s0 exist");
            for &(i, k, l) in &bonds {
                if l <= limit && pd.intact[k] {
                    pd.break_bond(i, k);
                }
            }
            rounds_here += 1;
            current = Some(u1);
        }
    }

    /// The displacements at load factor `lam` from the unit-load solution `u1`.
    fn set(&mut self, u: &mut [Vec<f64>; D], u1: &[Vec<f64>; D], lam: f64) {
        for d in 0..D {
            for (u, &v) in u[d].iter_mut().zip(&u1[d]) {
                *u = lam * v;
            }
        }
        self.factor = lam;
    }
}
