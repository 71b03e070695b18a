//! Adaptive coupling: FEM nodes that turn into PD points where a crack is coming
//! (docs/model.md §9).
//!
//! An adaptive model starts with PD points only where the case asks (around holes,
//! notches, pre-cracks) and FEM nodes everywhere else. During the run two rules turn
//! FEM nodes into PD points, never back:
//!
//! - **stretch**: an FEM node whose would-be bonds (its stencil to every present
//!   neighbour) carry a stretch of at least κ·s0 under the current displacements;
//! - **margin**: every FEM node within `margin` of a damaged point, so that the PD zone
//!   stays that far ahead of the crack.
//!
//! Either way every switchable FEM node within `margin` of the trigger switches with it.
//! A switched node gets its bonds intact at the current deformation, the elements left
//! with no FEM corner disappear, and the bond and element sweeps are re-planned. The
//! FEM layer and regions of `[fem]` are permanent: only the nodes the adaptive rules
//! made FEM can switch.

use super::{Model, NodeKind};
use crate::geometry::{PreCrack, Shape};
use rayon::prelude::*;
use std::time::Instant;

/// Default κ: a node switches when its bonds reach half the critical stretch. Under a
/// stress concentration the stretch of the most loaded bond grows in proportion to the
/// load, so at κ = ½ the node turns PD when the load is half the load that would break
/// it: early enough for the margin rule to take over before the first break, late
/// enough that only the loaded zone switches. `docs/validation.md` shows the peak force
/// of the hole plate does not move between κ = 0.3 and 0.7.
pub const DEFAULT_KAPPA: f64 = 0.5;

/// Default margin, in horizons: two horizons, the requirement; a crack moving
/// at the Rayleigh speed crosses less than half a spacing a step, so the margin rule,
/// checked every step, keeps the PD zone at least `2δ − Δ` ahead of the damage.
pub const DEFAULT_MARGIN_HORIZONS: f64 = 2.0;

/// The ball a trigger switches, in margins: 1.5, so that a crack advances half a
/// margin between two switches instead of one spacing.
pub const WIDE: f64 = 1.5;

/// What an adaptive model is built from (`[adaptive]` of the case file).
#[derive(Clone, Debug, PartialEq)]
pub struct AdaptiveSpec {
    /// κ (–): the stretch rule's threshold as a share of s0, 0 < κ < 1.
    pub kappa: f64,
    /// Margin (m): how far ahead of damage, and around a trigger, nodes switch.
    pub margin: f64,
    /// Steps (explicit, ADR iterations of the per-iteration scheme) between
    /// evaluations of the stretch rule; the margin rule runs whenever a bond broke.
    pub every: u64,
    /// Regions that start as PD points (nodes not in `[fem]` and not in these start as
    /// FEM nodes that may switch). Points within the margin of a pre-crack start PD too.
    pub initial_pd: Vec<Shape>,
}

/// One switching event: what it changed and what it cost.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SwitchReport {
    /// The FEM nodes turned into PD points, in lattice order.
    pub nodes: Vec<usize>,
    /// Bonds that broke in the first force evaluation after the switch (spurious
    /// breaks: bonds of the new points, or of points no longer at an element, already
    /// past s0). Zero when the indicator switched in time.
    pub breaks: u64,
    /// Largest change of a nodal force (N) between the old and the new model at the
    /// same displacements.
    pub force_jump: f64,
}

/// Per-run switching state of an adaptive model.
#[derive(Clone, Debug)]
pub struct Adaptivity<const D: usize> {
    /// κ (–).
    pub kappa: f64,
    /// Margin (m).
    pub margin: f64,
    /// Evaluation period of the stretch rule (steps).
    pub every: u64,
    /// Per slot: an FEM node that may still switch.
    pub switchable: Vec<bool>,
    /// Per slot: a node that has switched.
    pub switched_mask: Vec<bool>,
    /// The pre-cracks: bonds of new PD points that cross one start broken.
    pub cracks: Vec<PreCrack>,
    /// PD points when the model was built.
    pub initial_pd: usize,
    /// Nodes switched so far.
    pub switched: u64,
    /// Switching events so far.
    pub events: u64,
    /// (node, offset) bonds the switches opened.
    pub opened: u64,
    /// Smallest distance (m) from a newly damaged point to a node still FEM, taken
    /// when the damage is first seen, before the margin rule answers it: how close the
    /// crack came to outrunning the PD zone (infinite: never within the margin).
    pub min_fem_distance: f64,
    /// Spurious breaks so far ([`SwitchReport::breaks`]).
    pub breaks_at_switch: u64,
    /// Largest nodal force jump of any event (N).
    pub max_force_jump: f64,
    /// Largest stretch over s0 among the nodes a stretch rule switched (–): how close
    /// to breaking the zone was when it turned PD.
    pub max_trigger_ratio: f64,
    /// Times the stretch rule was evaluated, and their wall time (s).
    pub evaluations: u64,
    /// Wall time of the stretch rule (s).
    pub indicator_s: f64,
    /// Wall time of the switches: bonds, elements, sweep plans (s).
    pub rebuild_s: f64,
    /// Rebuilds of the graded mesh (refinements ahead of the PD zone).
    pub refinements: u64,
    /// Unknown nodes (present: PD points and FEM nodes) at the start.
    pub unknowns_initial: usize,
    /// Unknown nodes when the first bond broke (`None`: none broke yet).
    pub unknowns_at_onset: Option<usize>,
    /// Cell offsets within the margin.
    ball: Vec<[i32; D]>,
    /// Cell offsets within 1.5 margins: the ball a trigger switches, so that the zone
    /// grows in steps of half a margin rather than node by node (each switch re-plans
    /// the sweeps, O(lattice)).
    wide: Vec<[i32; D]>,
    /// Per slot: intact bonds at the last check (the margin rule's "newly damaged").
    intact: Vec<u32>,
    /// Bonds the force evaluations broke since the last check: the margin rule looks
    /// for new damage only when some did.
    pub(super) pending_breaks: u64,
}

impl<const D: usize> Adaptivity<D> {
    pub(super) fn new(spec: &AdaptiveSpec, spacing: f64, switchable: Vec<bool>) -> Self {
        let ball_of = |radius: f64| -> Vec<[i32; D]> {
            let r = (radius / spacing).floor() as i32;
            let side = (2 * r + 1) as usize;
            (0..side.pow(D as u32))
                .filter_map(|n| {
                    let mut rest = n;
                    let c: [i32; D] = std::array::from_fn(|_| {
                        let v = (rest % side) as i32 - r;
                        rest /= side;
                        v
                    });
                    let len2: i32 = c.iter().map(|v| v * v).sum();
                    ((len2 as f64).sqrt() * spacing <= radius + 1e-9 * spacing).then_some(c)
                })
                .collect()
        };
        let ball = ball_of(spec.margin);
        let wide = ball_of(WIDE * spec.margin);
        Self {
            switched_mask: vec![false; switchable.len()],
            kappa: spec.kappa,
            margin: spec.margin,
            every: spec.every.max(1),
            switchable,
            cracks: Vec::new(),
            initial_pd: 0,
            switched: 0,
            events: 0,
            opened: 0,
            min_fem_distance: f64::INFINITY,
            breaks_at_switch: 0,
            max_force_jump: 0.0,
            max_trigger_ratio: 0.0,
            evaluations: 0,
            indicator_s: 0.0,
            rebuild_s: 0.0,
            refinements: 0,
            unknowns_initial: 0,
            unknowns_at_onset: None,
            ball,
            wide,
            intact: Vec::new(),
            pending_breaks: 0,
        }
    }

    /// Slots of the cells within the margin of slot `i` (those inside the lattice).
    pub(super) fn around(&self, grid: &crate::lattice::Grid<D>, i: usize) -> Vec<usize> {
        Self::within(&self.ball, grid, i)
    }

    /// Slots of the cells within [`WIDE`] margins of slot `i`.
    pub(super) fn around_wide(&self, grid: &crate::lattice::Grid<D>, i: usize) -> Vec<usize> {
        Self::within(&self.wide, grid, i)
    }

    fn within(ball: &[[i32; D]], grid: &crate::lattice::Grid<D>, i: usize) -> Vec<usize> {
        let m = grid.multi_index(i);
        ball.iter()
            .filter_map(|c| {
                let mut n = [0usize; D];
                for d in 0..D {
                    let v = m[d] as i64 + c[d] as i64;
                    if v < 0 || v as usize >= grid.dims[d] {
                        return None;
                    }
                    n[d] = v as usize;
                }
                Some(grid.slot(n))
            })
            .collect()
    }
}

impl<const D: usize> Model<D> {
    /// Whether some FEM node may still turn into a PD point.
    pub fn can_switch(&self) -> bool {
        self.adaptive
            .as_ref()
            .is_some_and(|a| a.switchable.iter().any(|&s| s))
    }

    /// Share of the lattice's nodes that are PD points (–): of the body's lattice
    /// nodes, unknowns or not (graded FEM leaves most of them out).
    pub fn pd_share(&self) -> f64 {
        let (pd, _) = self.counts();
        let n = self.lattice_nodes();
        if n == 0 {
            0.0
        } else {
            pd as f64 / n as f64
        }
    }

    /// The body's lattice nodes, unknowns or covered by coarse elements.
    pub fn lattice_nodes(&self) -> usize {
        match &self.graded {
            Some(g) => g.in_body.iter().filter(|&&b| b).count(),
            None => {
                let (pd, fem) = self.counts();
                pd + fem
            }
        }
    }

    /// The stretch rule: the switchable FEM nodes whose largest would-be bond stretch
    /// under `u` is at least κ·s0, in lattice order, with that stretch over s0. A
    /// would-be bond is one of the stencil's offsets to a present neighbour; it is
    /// evaluated like a real one (`|ξ + η|/|ξ| − 1`). Rows are scanned in parallel and
    /// joined in order, so the list does not depend on the thread count.
    ///
    /// Nodes whose [`Self::stretch_bound`] is below the threshold are skipped
    /// without evaluating their bonds: the bound is rigorous, so the list is the one
    /// [`Self::stretch_triggers_exhaustive`] gives, at a fraction of the cost where
    /// the strain is low (most of an adaptive model).
    pub fn stretch_triggers(&self, u: &[Vec<f64>; D]) -> Vec<(usize, f64)> {
        let Some(ad) = &self.adaptive else {
            return Vec::new();
        };
        // 1e-12 below the threshold: the rounding of a stretch near 1e-4 is 1e-16.
        let cut = ad.kappa * self.critical_stretch - 1e-12;
        let bound = self.stretch_bound(u);
        self.triggers_where(u, |i| bound[i] >= cut)
    }

    /// [`Self::stretch_triggers`] evaluating every switchable FEM node's bonds: the
    /// reference the screened version is tested against.
    #[doc(hidden)]
    pub fn stretch_triggers_exhaustive(&self, u: &[Vec<f64>; D]) -> Vec<(usize, f64)> {
        self.triggers_where(u, |_| true)
    }

    /// An upper bound, per slot, of the stretch of every would-be bond from it (+∞
    /// where the bound does not apply).
    ///
    /// Why it bounds: interpolate the nodal displacements multilinearly over the
    /// lattice cells. Along a bond ξ = |ξ| n from node i to j, η = u_j − u_i = Ḡ ξ with
    /// Ḡ the mean of G = ∇u over the segment, so the stretch
    /// |n + Ḡn| − 1 = √(1 + 2 n·Ḡn + |Ḡn|²) − 1 ≤ n·Ḡn + |Ḡn|²/2
    /// ≤ max λ(G) + max ‖G‖²/2 over the segment, with λ(G) the largest eigenvalue of
    /// G's symmetric part (bounded by Gershgorin's discs) and ‖·‖ Frobenius's norm: the
    /// rotation a plain norm would count enters only squared. In a cell, n·G(x)n and
    /// ⟨A, G(x)⟩ are multi-affine in x for every n and A, so both maxima are taken at
    /// a corner, where G's columns are the cell's edge differences over Δ. Every
    /// segment from i lies in the cells whose lowest corner is within `reach` of i on
    /// each axis, so windowed maxima of the cell values bound all of i's bonds at once.
    /// A cell with a corner that is not a present node (a hole, the padding, a coarse
    /// element's interior) has no interpolant: +∞, and its neighbours' bonds are
    /// evaluated exactly.
    fn stretch_bound(&self, u: &[Vec<f64>; D]) -> Vec<f64> {
        let grid = &self.grid;
        let n = grid.slots();
        let row = grid.row_len();
        let kind = &self.kind;
        let corner: Vec<usize> = (0..1usize << D)
            .map(|b| {
                (0..D)
                    .filter(|&d| b >> d & 1 == 1)
                    .map(|d| grid.strides[d])
                    .sum()
            })
            .collect();
        let inv_dx = 1.0 / grid.spacing;
        // Per cell (its lowest corner's slot): (max λ, max ‖G‖²/2) over its corners.
        let mut cell = vec![(f64::INFINITY, f64::INFINITY); n];
        cell.par_chunks_mut(row).enumerate().for_each(|(r, out)| {
            let base = r * row;
            let m = grid.multi_index(base);
            if (1..D).any(|d| m[d] + 1 >= grid.dims[d]) {
                return;
            }
            for (k, c) in out.iter_mut().enumerate().take(row - 1) {
                let s = base + k;
                if corner.iter().any(|&o| kind[s + o] == NodeKind::Absent) {
                    continue;
                }
                // In displacement differences; scaled by 1/Δ and 1/Δ² below.
                let (mut lam, mut half) = (f64::NEG_INFINITY, 0.0f64);
                for b in 0..corner.len() {
                    let mut g = [[0.0; D]; D];
                    for q in 0..D {
                        let (lo, hi) = (s + corner[b & !(1 << q)], s + corner[b | 1 << q]);
                        for (gp, up) in g.iter_mut().zip(u) {
                            gp[q] = up[hi] - up[lo];
                        }
                    }
                    let mut norm2 = 0.0;
                    for p in 0..D {
                        let mut disc = g[p][p];
                        for q in 0..D {
                            norm2 += g[p][q] * g[p][q];
                            if q != p {
                                disc += 0.5 * (g[p][q] + g[q][p]).abs();
                            }
                        }
                        lam = lam.max(disc);
                    }
                    half = half.max(norm2);
                }
                let (lam, half) = (lam * inv_dx, 0.5 * half * inv_dx * inv_dx);
                // A NaN (a run gone unstable) must not lower the bound.
                *c = if lam.is_nan() || half.is_nan() {
                    (f64::INFINITY, f64::INFINITY)
                } else {
                    (lam, half)
                };
            }
        });
        let reach = self.bonds.stencil.reach();
        for d in 0..D {
            let (stride, dim) = (grid.strides[d], grid.dims[d]);
            let src = cell;
            let mut out = vec![(f64::INFINITY, f64::INFINITY); n];
            out.par_chunks_mut(row).enumerate().for_each(|(r, o)| {
                // The index along axis d: k on axis 0, the row's own on the others.
                let row_m = grid.multi_index(r * row)[d];
                for (k, v) in o.iter_mut().enumerate() {
                    let s = r * row + k;
                    let m = if d == 0 { k } else { row_m };
                    if m < reach || m + reach > dim {
                        continue;
                    }
                    let lo = s - reach * stride;
                    *v = (0..2 * reach).fold((f64::NEG_INFINITY, 0.0f64), |w, t| {
                        let c = src[lo + t * stride];
                        (w.0.max(c.0), w.1.max(c.1))
                    });
                }
            });
            cell = out;
        }
        cell.into_iter().map(|(lam, half)| lam + half).collect()
    }

    /// The stretch rule over the switchable FEM nodes that `candidate` admits.
    fn triggers_where(
        &self,
        u: &[Vec<f64>; D],
        candidate: impl Fn(usize) -> bool + Sync,
    ) -> Vec<(usize, f64)> {
        let Some(ad) = &self.adaptive else {
            return Vec::new();
        };
        let s0 = self.critical_stretch;
        let threshold = ad.kappa * s0;
        let offsets = &self.bonds.stencil.offsets;
        let inv_len = &self.bonds.inv_len;
        let row = self.grid.row_len();
        let kind = &self.kind;
        let sw = &ad.switchable;
        let candidate = &candidate;
        (0..self.slots() / row)
            .into_par_iter()
            .flat_map_iter(|r| {
                (r * row..(r + 1) * row).filter_map(move |i| {
                    if !sw[i] || kind[i] != NodeKind::Fem || !candidate(i) {
                        return None;
                    }
                    let mut worst = f64::NEG_INFINITY;
                    for (k, o) in offsets.iter().enumerate() {
                        let j = (i as isize + o.delta) as usize;
                        if kind[j] == NodeKind::Absent {
                            continue;
                        }
                        let mut r2 = 0.0;
                        for d in 0..D {
                            let y = o.xi[d] + (u[d][j] - u[d][i]);
                            r2 += y * y;
                        }
                        worst = worst.max(r2.sqrt() * inv_len[k] - 1.0);
                    }
                    (worst >= threshold).then_some((i, worst / s0))
                })
            })
            .collect()
    }

    /// Applies the adaptive rules at displacements `u`, whose internal forces `f` the
    /// caller last computed: the margin rule always, the stretch rule when `indicator`
    /// is set. When nodes switch, `f` is recomputed for the new model at the same `u`
    /// (which breaks any bond already past its critical stretch: counted as spurious).
    /// Returns `None` when nothing switched, and always for a model that is not
    /// adaptive.
    ///
    /// With graded FEM, coarse elements whose strain reaches κ·s0 are refined (their
    /// nodes kept fine from then on), and so are the coarse elements near the nodes
    /// about to switch; the nodes a refinement brings in start on the coarse field of
    /// `u` and `v`.
    pub fn adapt(
        &mut self,
        u: &mut [Vec<f64>; D],
        v: &mut [Vec<f64>; D],
        f: &mut [Vec<f64>; D],
        indicator: bool,
    ) -> Option<SwitchReport> {
        let ad = self.adaptive.as_ref()?;
        if !ad.switchable.iter().any(|&s| s) {
            return None;
        }
        let mut triggers: Vec<usize> = Vec::new();
        if ad.pending_breaks > 0 {
            if ad.unknowns_at_onset.is_none() {
                let (pd, fem) = self.counts();
                if let Some(a) = self.adaptive.as_mut() {
                    a.unknowns_at_onset = Some(pd + fem);
                }
            }
            triggers.extend(self.newly_damaged());
            let ad = self.adaptive.as_ref()?;
            let grid = &self.grid;
            let near = triggers
                .iter()
                .flat_map(|&t| {
                    let xt = grid.position(t);
                    ad.around(grid, t)
                        .into_iter()
                        .filter(|&j| ad.switchable[j] && self.kind[j] != NodeKind::Pd)
                        .map(move |j| {
                            let xj = grid.position(j);
                            (0..D).map(|d| (xj[d] - xt[d]).powi(2)).sum::<f64>().sqrt()
                        })
                })
                .fold(f64::INFINITY, f64::min);
            let ad = self.adaptive.as_mut()?;
            ad.min_fem_distance = ad.min_fem_distance.min(near);
        }
        let mut worst = 0.0f64;
        let mut refine = false;
        let mut refined: Vec<usize> = Vec::new();
        if indicator {
            let t0 = Instant::now();
            let hit = self.stretch_triggers(u);
            let coarse = self.coarse_strain_triggers(u);
            let ad = self.adaptive.as_mut()?;
            ad.evaluations += 1;
            ad.indicator_s += t0.elapsed().as_secs_f64();
            for (i, r) in hit {
                worst = worst.max(r);
                triggers.push(i);
            }
            if let Some(g) = self.graded.as_mut() {
                for (base, level) in coarse {
                    refine = true;
                    for n in crate::fem::GradedMesh::<D>::leaf_nodes(&self.grid, base, level) {
                        g.keep[n] = true;
                        refined.push(n);
                    }
                }
            }
        }
        if triggers.is_empty() && !refine {
            return None;
        }
        let t0 = Instant::now();
        let ad = self.adaptive.as_ref()?;
        let mut mark = vec![false; self.slots()];
        let open = |j: usize| ad.switchable[j] && self.kind[j] != NodeKind::Pd;
        for &t in &triggers {
            if ad.around(&self.grid, t).into_iter().any(open) {
                for j in ad.around_wide(&self.grid, t) {
                    mark[j] |= open(j);
                }
            }
        }
        let nodes: Vec<usize> = (0..self.slots()).filter(|&i| mark[i]).collect();
        // Coarse elements give way first: the nodes about to switch, and the band around
        // them, must be fine FEM nodes.
        let regraded = self.regrade(&nodes, &refined, u, v);
        if regraded {
            if let Some(a) = self.adaptive.as_mut() {
                a.refinements += 1;
            }
        }
        if nodes.is_empty() {
            if regraded {
                self.internal_force(u, f);
                self.note_intact();
                let ad = self.adaptive.as_mut()?;
                ad.rebuild_s += t0.elapsed().as_secs_f64();
                return Some(SwitchReport::default());
            }
            return None;
        }
        self.switch_to_pd(&nodes);
        // The jump is the layout's alone: measured with every bond kept, then the
        // forces are evaluated again with the break test, which counts (and makes) the
        // spurious breaks.
        let before = f.clone();
        let s_crit =
            std::mem::replace(&mut self.bonds.s_crit, vec![f64::INFINITY; before[0].len()]);
        self.internal_force(u, f);
        self.bonds.s_crit = s_crit;
        let jump = (0..D)
            .flat_map(|d| f[d].iter().zip(&before[d]).map(|(a, b)| (a - b).abs()))
            .fold(0.0, f64::max);
        let breaks = self.internal_force(u, f);
        self.note_intact();
        let ad = self.adaptive.as_mut()?;
        ad.events += 1;
        ad.switched += nodes.len() as u64;
        ad.breaks_at_switch += breaks;
        ad.max_force_jump = ad.max_force_jump.max(jump);
        ad.max_trigger_ratio = ad.max_trigger_ratio.max(worst);
        ad.rebuild_s += t0.elapsed().as_secs_f64();
        Some(SwitchReport {
            nodes,
            breaks,
            force_jump: jump,
        })
    }

    /// PD points that lost a bond since the last check, and a fresh record of the
    /// intact counts.
    fn newly_damaged(&mut self) -> Vec<usize> {
        let slots = self.slots();
        let st = &self.bonds.state;
        let now: Vec<u32> = (0..slots)
            .into_par_iter()
            .map(|i| st.node_intact(i))
            .collect();
        let Some(ad) = self.adaptive.as_mut() else {
            return Vec::new();
        };
        ad.pending_breaks = 0;
        let out = (0..slots)
            .filter(|&i| self.kind[i] == NodeKind::Pd && now[i] < ad.intact[i])
            .collect();
        ad.intact = now;
        out
    }

    /// Records the intact counts the margin rule compares with.
    pub fn note_intact(&mut self) {
        if self.adaptive.is_none() {
            return;
        }
        let st = &self.bonds.state;
        let now: Vec<u32> = (0..self.slots())
            .into_par_iter()
            .map(|i| st.node_intact(i))
            .collect();
        if let Some(ad) = self.adaptive.as_mut() {
            ad.intact = now;
            ad.pending_breaks = 0;
        }
    }

    /// Turns the FEM nodes `nodes` (switchable ones, in any order) into PD points: their
    /// bonds to every present neighbour start intact (except across a pre-crack), the
    /// elements left without an FEM corner disappear, and the critical stretches and
    /// the sweep plans follow the new layout.
    pub fn switch_to_pd(&mut self, nodes: &[usize]) {
        let Some(ad) = self.adaptive.as_mut() else {
            return;
        };
        for &i in nodes {
            debug_assert!(self.kind[i] == NodeKind::Fem && ad.switchable[i]);
            self.kind[i] = NodeKind::Pd;
            ad.switchable[i] = false;
            ad.switched_mask[i] = true;
        }
        let kind = &self.kind;
        let present: Vec<bool> = kind.iter().map(|k| *k != NodeKind::Absent).collect();
        let is_pd: Vec<bool> = kind.iter().map(|k| *k == NodeKind::Pd).collect();
        let is_fem: Vec<bool> = kind.iter().map(|k| *k == NodeKind::Fem).collect();
        for &i in nodes {
            for k in 0..self.bonds.stencil.len() {
                let open = fresh_bond(&self.grid, &self.bonds, &present, &ad.cracks, i, k);
                self.bonds.state.set(i, k, open);
                ad.opened += open as u64;
            }
        }
        let _ = (&is_pd, &is_fem);
        self.refresh_layout();
    }

    /// Rebuilds what follows from the node kinds: the one-cell elements, the bond and
    /// element sweep plans, the critical stretches.
    fn refresh_layout(&mut self) {
        let present: Vec<bool> = self.kind.iter().map(|k| *k != NodeKind::Absent).collect();
        let is_pd: Vec<bool> = self.kind.iter().map(|k| *k == NodeKind::Pd).collect();
        let is_fem: Vec<bool> = self.kind.iter().map(|k| *k == NodeKind::Fem).collect();
        self.fem = crate::fem::FemSystem::new(
            &self.grid,
            self.setting,
            self.material.youngs_modulus,
            self.material.poisson_ratio,
            &present,
            &is_fem,
        );
        self.bonds.relayout(&self.grid, &present, &is_pd);
        self.set_critical_stretches();
    }

    /// Coarse elements whose strain along a bond direction reaches κ·s0, as (base
    /// slot, level).
    fn coarse_strain_triggers(&self, u: &[Vec<f64>; D]) -> Vec<(usize, u8)> {
        let (Some(g), Some(ad)) = (&self.graded, &self.adaptive) else {
            return Vec::new();
        };
        let dirs: Vec<[f64; D]> = self
            .bonds
            .stencil
            .offsets
            .iter()
            .map(|o| std::array::from_fn(|d| o.xi[d] / o.length))
            .collect();
        let bases = g.strain_triggers(u, &dirs, ad.kappa * self.critical_stretch);
        g.elements()
            .iter()
            .filter(|e| e.level > 0 && bases.contains(&e.base))
            .map(|e| (e.base, e.level))
            .collect()
    }

    /// Rebuilds the graded mesh when a coarse element lies too close to `extra` (nodes
    /// about to switch) or `refined` (nodes just added to the kept regions); the PD
    /// points and kept regions of the current mesh already satisfy the rule. The
    /// nodes it brings in start on the coarse field of `u` and `v`. Returns whether it
    /// rebuilt.
    pub fn regrade(
        &mut self,
        extra: &[usize],
        refined: &[usize],
        u: &mut [Vec<f64>; D],
        v: &mut [Vec<f64>; D],
    ) -> bool {
        let Some(g) = &self.graded else { return false };
        if !g.violated_near(&self.grid, extra, refined) {
            return false;
        }
        let mut fine: Vec<bool> = self.kind.iter().map(|k| *k == NodeKind::Pd).collect();
        for &i in extra {
            fine[i] = true;
        }
        g.fill_covered(&self.grid, u);
        g.fill_covered(&self.grid, v);
        self.rebuild_graded(&fine);
        true
    }

    /// Builds the graded mesh from the must-be-fine slots `fine` and sets the node
    /// kinds to follow it (covered slots absent, uncovered body slots FEM unless PD).
    pub fn rebuild_graded(&mut self, fine: &[bool]) {
        let Some(g) = &self.graded else { return };
        let new = crate::fem::GradedMesh::build(
            &self.grid,
            self.setting,
            self.material.youngs_modulus,
            self.material.poisson_ratio,
            g.in_body.clone(),
            fine,
            g.keep.clone(),
            g.max_level,
            g.band,
        );
        for i in 0..self.slots() {
            if new.covered[i] {
                self.kind[i] = NodeKind::Absent;
            } else if new.in_body[i] && self.kind[i] == NodeKind::Absent {
                self.kind[i] = NodeKind::Fem;
            }
        }
        self.graded = Some(new);
        self.refresh_layout();
    }

    /// Sets in `reference` the bonds every switched node had when it switched: the
    /// reference that "broken during the run" (bond counts, fracture energy) is taken
    /// against. The same after a resume as in the run that wrote the checkpoint.
    pub fn reference_bonds(&self, reference: &mut crate::pd::BondState) {
        let Some(ad) = &self.adaptive else { return };
        let present = self.present();
        for i in (0..self.slots()).filter(|&i| ad.switched_mask[i]) {
            for k in 0..self.bonds.stencil.len() {
                let open = fresh_bond(&self.grid, &self.bonds, &present, &ad.cracks, i, k);
                reference.set(i, k, open);
            }
        }
    }

    /// Per slot critical stretch: s0 at PD points, infinite in no-fail regions, at FEM
    /// nodes and at the corners of FEM elements (docs/model.md §3: cracks stop short of
    /// FEM).
    pub(super) fn set_critical_stretches(&mut self) {
        let s0 = self.critical_stretch;
        let held = self.bonds.held.clone();
        // The runs, not their span: a pencil's span is most of its block's slabs.
        let runs = self.bonds.held_runs.clone();
        for i in runs.into_iter().flatten() {
            self.bonds.s_crit[i] =
                if self.kind[i] != NodeKind::Pd || self.no_fail[i] || !s0.is_finite() {
                    f64::INFINITY
                } else {
                    s0
                };
        }
        for base in (0..self.slots()).filter(|&b| self.fem.has_element[b]) {
            for &d in &self.fem.corner_delta {
                let j = (base as isize + d) as usize;
                if held.contains(&j) {
                    self.bonds.s_crit[j] = f64::INFINITY;
                }
            }
        }
    }
}

/// Whether a node that switches gets bond `k`: to a present neighbour, unless the bond
/// crosses a pre-crack (decided from the lower slot to the higher, as
/// [`crate::pd::BondSystem::cut`] does, so both ends agree).
fn fresh_bond<const D: usize>(
    grid: &crate::lattice::Grid<D>,
    bonds: &crate::pd::BondSystem<D>,
    present: &[bool],
    cracks: &[PreCrack],
    i: usize,
    k: usize,
) -> bool {
    let j = (i as isize + bonds.stencil.offsets[k].delta) as usize;
    present[j] && {
        let (a, b) = (grid.position(i.min(j)), grid.position(i.max(j)));
        !cracks.iter().any(|c| c.cuts(&a, &b))
    }
}
