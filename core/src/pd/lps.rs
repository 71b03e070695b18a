//! The state-based half of the linear peridynamic solid (LPS): each point's dilatation,
//! then the force it puts on the bonds (docs/model.md §8).
//!
//! The LPS force of bond `i → j` splits into a pair term and a dilatation term
//! (crate::material::state_based):
//!
//! ```text
//! F_i += V_i V_j β [ 2b ω (1/m_i + 1/m_j) e  +  D B ω |ξ| (θ_i/m_i + θ_j/m_j) ] M
//! ```
//!
//! with M the deformed bond direction. The pair term is a bond-based force: the model
//! gives it to the bond loop (crate::pd::force) as micromodulus `4bω|ξ|/m₀` and per-bond
//! factor `(m₀/m_i + m₀/m_j)/2`, so it is evaluated, broken and summed exactly like a
//! bond-based bond. This module adds the rest in two passes after the bond loop has
//! broken what it breaks: the dilatations `q = θ/m` of the PD points and of the FEM
//! nodes they see, then the dilatation forces. Both are gathers (each point sums its
//! own bonds in offset order), so the result does not depend on the thread count.
//!
//! An FEM node has no bonds. Its dilatation is the trace of the FEM strain, the mean
//! of the centre strains of its elements, and its weighted volume a complete
//! horizon's: under any linear displacement both equal what a PD point with a complete
//! horizon would have, so the coupled patch test stays exact.

use super::force::stretch::{crit, length2, stretch};
use super::BondSystem;
use crate::lattice::row_slices;
use crate::lattice::ElementCells;
use crate::numeric::simd::{isa_forms, Isa};
use rayon::prelude::*;

/// Rows per parallel task of the two passes (enough work to amortise scheduling).
const TASK_SLOTS: usize = 4096;

/// The dilatation part of an LPS model.
#[derive(Clone, Debug)]
pub struct Dilatation<const D: usize> {
    /// Per slot: 1/m (m⁻⁵ in 3D; m⁻⁴ per unit thickness in 2D), with m the weighted
    /// volume `Σ ω |ξ|² β V` over the point's bonds at build time (pre-cracks cut) for
    /// PD points, a complete horizon's for FEM nodes; 0 elsewhere.
    pub inv_m: Vec<f64>,
    /// The weighted volume of a complete horizon, m₀.
    pub m0: f64,
    /// Per offset: `D ω |ξ| β V`, so that `θ_i = (1/m_i) Σ_k theta_coef_k e_k`; on
    /// perturbed points `D V`, the bond's dilatation weight holding the rest.
    pub theta_coef: Vec<f64>,
    /// Per offset: `D B ω |ξ| β V V` (N m⁵ in 3D), the dilatation force per unit `q`;
    /// on perturbed points `D B V V`, likewise.
    pub force_coef: Vec<f64>,
    /// What the bond loop takes as `force_coef` ([`Self::bond_loop_coef`]): zeros on
    /// perturbed points, whose dilatation forces have their own pass.
    loop_coef: Vec<f64>,
    /// The dilatation modulus B (Pa).
    pub modulus: f64,
    /// Node volume V (m³).
    pub volume: f64,
    /// FEM nodes inside some PD point's horizon, in lattice order: the only FEM
    /// dilatations a force needs.
    fem_near: Vec<usize>,
    /// Per element corner: the coefficients of its displacement in the trace of the
    /// element's centre strain (1/m).
    trace: Vec<[f64; D]>,
    /// A bound on any point's `Σ_k |theta_coef_k|` (with the bond factors of perturbed
    /// points), for [`Self::row_bound`].
    theta_bound: f64,
    /// The last step's `q`, kept so that each step reuses its memory (a fresh vector
    /// every step costs a page fault per 4 KiB).
    scratch: Vec<f64>,
    /// Perturbed points: the last step's `u + p` (pd::irregular), likewise.
    shifted: [Vec<f64>; D],
}

impl<const D: usize> Dilatation<D> {
    /// The dilatation part for `bonds` (their state as built, pre-cracks cut) and an
    /// FEM layer whose elements' centre-strain trace has corner coefficients `trace`
    /// (1/m, per corner and axis: crate::fem::LatticeElement::centre_trace), with
    /// dilatation modulus `modulus` (Pa) and node volume `volume`.
    pub fn new(
        bonds: &BondSystem<D>,
        trace: Vec<[f64; D]>,
        is_fem: &[bool],
        modulus: f64,
        volume: f64,
    ) -> Self {
        let st = &bonds.stencil;
        let d = D as f64;
        let slots = bonds.state.slots;
        // Perturbed points (pd::irregular): a bond's dilatation weight `g β |ξ| Ω` is
        // per bond, so the per-offset coefficients hold the rest, `D V` and `D B V V`,
        // and `m₀` is the continuum's, which the moment correction gives a complete family.
        let irregular = bonds.irregular.as_ref().map(|ir| {
            let m0 = ir
                .weighted_volume
                .expect("perturbed LPS bonds carry the weighted volume");
            (m0, dilatation_weights(bonds))
        });
        let w: Vec<f64> = st
            .offsets
            .iter()
            .map(|o| match irregular {
                Some(_) => volume,
                None => o.shape * o.volume_factor * volume,
            })
            .collect();
        let m0: f64 = match irregular {
            Some((m0, _)) => m0,
            None => st
                .offsets
                .iter()
                .zip(&w)
                .map(|(o, w)| w * o.length * o.length)
                .sum(),
        };
        let mut inv_m = vec![0.0; slots];
        let mut near = vec![false; slots];
        let mut theta_bound = 0.0f64;
        for i in bonds.runs.iter().flatten().flat_map(|&(a, b)| a..b) {
            let (mut m, mut t) = (0.0, 0.0);
            for (k, o) in st.offsets.iter().enumerate() {
                if bonds.state.intact(i, k) {
                    match irregular {
                        Some((_, scale)) => {
                            let g = scale[k * slots + i];
                            m += w[k] * g * bonds.length_at(i, k);
                            t += d * w[k] * g.abs();
                        }
                        None => m += w[k] * o.length * o.length,
                    }
                    let j = (i as isize + o.delta) as usize;
                    near[j] |= is_fem[j];
                }
            }
            inv_m[i] = if m > 0.0 { 1.0 / m } else { 0.0 };
            theta_bound = theta_bound.max(t);
        }
        for (i, &f) in is_fem.iter().enumerate() {
            if f {
                inv_m[i] = 1.0 / m0;
            }
        }
        let theta_coef = st
            .offsets
            .iter()
            .zip(&w)
            .map(|(o, w)| match irregular {
                Some(_) => d * w,
                None => d * w * o.length,
            })
            .collect::<Vec<_>>();
        if irregular.is_none() {
            theta_bound = theta_coef.iter().map(|c| c.abs()).sum();
        }
        let force_coef: Vec<f64> = theta_coef.iter().map(|t| modulus * t * volume).collect();
        let loop_coef = match irregular {
            Some(_) => vec![0.0; force_coef.len()],
            None => force_coef.clone(),
        };
        Self {
            inv_m,
            m0,
            theta_coef,
            force_coef,
            loop_coef,
            modulus,
            volume,
            fem_near: (0..slots).filter(|&j| near[j]).collect(),
            trace,
            theta_bound,
            scratch: Vec::new(),
            shifted: std::array::from_fn(|_| Vec::new()),
        }
    }

    /// `q = θ/m` (m⁻⁵ in 3D) of every PD point and of the FEM nodes they see, under `u`
    /// (m); with `linear` the small-displacement extension `n·(u_j − u_i)` in place of
    /// `|ξ + u_j − u_i| − |ξ|`. Intact bonds only.
    pub fn dilatations(
        &self,
        bonds: &BondSystem<D>,
        fem: ElementCells<'_>,
        u: &[Vec<f64>; D],
        linear: bool,
    ) -> Vec<f64> {
        let row_len = bonds.row_len;
        let rows_per_task = TASK_SLOTS.div_ceil(row_len).max(1);
        let mut q = vec![0.0; bonds.state.slots];
        q.par_chunks_mut(rows_per_task * row_len)
            .enumerate()
            .for_each(|(t, qt)| {
                let base = t * rows_per_task * row_len;
                let rows = t * rows_per_task..((t + 1) * rows_per_task).min(bonds.runs.len());
                for r in rows {
                    for &(a, b) in &bonds.runs[r] {
                        let qr = &mut qt[a - base..b - base];
                        match &bonds.irregular {
                            Some(ir) => theta_run_irregular(self, bonds, ir, (a, b), u, linear, qr),
                            None => theta_run(self, bonds, a, b, u, linear, qr),
                        }
                    }
                }
            });
        for &j in &self.fem_near {
            q[j] = self.fem_trace(&fem, j, u) * self.inv_m[j];
        }
        q
    }

    /// The nonlinear [`Self::dilatations`] of an explicit or ADR step, which also breaks
    /// the bonds past their critical stretch, at each end (both ends of a PD–PD bond
    /// compute its stretch to the same bits, from either side, and with the same
    /// instructions as the bond loop, which then finds nothing more to break). Leaves
    /// `q` in [`Self::last`] and returns the number of (node, offset) bonds broken.
    pub fn dilatations_breaking(
        &mut self,
        bonds: &mut BondSystem<D>,
        fem: ElementCells<'_>,
        u: &[Vec<f64>; D],
    ) -> u64 {
        let slots = bonds.state.slots;
        let plan = &bonds.plan;
        let slab = plan.slab;
        let row_len = bonds.row_len;
        let mut q = std::mem::take(&mut self.scratch);
        q.resize(slots, 0.0);
        // Perturbed points: the pass sweeps `u + p` with each bond's own length and
        // factor, as the bond loop does (pd::force), so both get the same stretches.
        if let Some(ir) = &bonds.irregular {
            for d in 0..D {
                self.shifted[d].resize(slots, 0.0);
                self.shifted[d]
                    .par_iter_mut()
                    .zip(&u[d])
                    .zip(&ir.shift[d])
                    .with_min_len(TASK_SLOTS)
                    .for_each(|((s, u), p)| *s = u + p);
            }
        }
        let ctx = BreakCtx {
            isa: bonds.isa,
            offsets: &bonds.stencil.offsets,
            inv_len: &bonds.inv_len,
            s_crit: &bonds.s_crit,
            theta_coef: &self.theta_coef,
            opposite: &plan.opposite,
            pd: &plan.pd,
            u: if bonds.irregular.is_some() {
                &self.shifted
            } else {
                u
            },
            per_bond: bonds.irregular.as_ref().map(|ir| {
                let w = ir
                    .dilatation_weight
                    .as_deref()
                    .expect("perturbed LPS bonds carry dilatation weights");
                (&ir.inv_len[..], w)
            }),
            slots,
        };
        let runs = &bonds.runs;
        let mut broken = 0;
        // The bond loop's slabs (pd::force): phase 0 the even ones, phase 1 the odd; a
        // task owns its slab and the next, which is all its bonds reach, evaluates each
        // bond once at its earlier end and adds its extension to both ends' sums.
        for phase in 0..2 {
            let off = (phase * slab).min(slots);
            let mut wp: Vec<&mut [u64]> = bonds
                .state
                .words
                .chunks_mut(slots)
                .map(|p| &mut p[off..])
                .collect();
            let w_pairs = row_slices(&mut wp, 2 * slab);
            broken += q[off..]
                .par_chunks_mut(2 * slab)
                .zip(w_pairs.into_par_iter())
                .enumerate()
                .map(|(c, (qc, mut wc))| {
                    if phase == 0 {
                        qc.fill(0.0);
                    }
                    let base = off + c * 2 * slab;
                    let end = (base + slab).min(slots);
                    let mut n = 0;
                    for r in base / row_len..end.div_ceil(row_len) {
                        for &(a, b) in &runs[r] {
                            let mut lo = a;
                            while lo < b {
                                let hi = (lo + BLOCK).min(b);
                                for &k in plan.along.iter().chain(&plan.ahead) {
                                    n +=
                                        theta_block::<D, false>(&ctx, k, lo, hi, base, &mut wc, qc);
                                }
                                lo = hi;
                            }
                        }
                        for &(a, b) in &plan.behind_runs[r] {
                            for &k in &plan.behind {
                                n += theta_block::<D, true>(&ctx, k, a, b, base, &mut wc, qc);
                            }
                        }
                    }
                    n
                })
                .sum::<u64>();
        }
        let inv_m = &self.inv_m;
        q.par_chunks_mut(TASK_SLOTS)
            .zip(inv_m.par_chunks(TASK_SLOTS))
            .for_each(|(qc, im)| {
                for (x, m) in qc.iter_mut().zip(im) {
                    *x *= m * m;
                }
            });
        let fem_q: Vec<f64> = self
            .fem_near
            .par_iter()
            .map(|&j| self.fem_trace(&fem, j, u) * self.inv_m[j])
            .collect();
        for (&j, v) in self.fem_near.iter().zip(fem_q) {
            q[j] = v;
        }
        self.scratch = q;
        broken
    }

    /// The dilatation θ (–) of every node under `u` (m): the PD points' own (nonlinear
    /// extensions, intact bonds), the FEM nodes' the trace of their FEM strain; 0
    /// elsewhere. For output.
    pub fn theta(
        &self,
        bonds: &BondSystem<D>,
        fem: ElementCells<'_>,
        u: &[Vec<f64>; D],
    ) -> Vec<f64> {
        let mut t = self.dilatations(bonds, fem, u, false);
        for (i, x) in t.iter_mut().enumerate() {
            *x = if self.inv_m[i] > 0.0 {
                *x / self.inv_m[i]
            } else {
                0.0
            };
        }
        for base in (0..fem.has_element.len()).filter(|&b| fem.has_element[b]) {
            for &d in fem.corner_delta {
                let j = (base as isize + d) as usize;
                if bonds.plan.pd[j] == 0 {
                    t[j] = self.fem_trace(&fem, j, u);
                }
            }
        }
        t
    }

    /// The `q` of the last [`Self::dilatations_breaking`].
    pub fn last(&self) -> &[f64] {
        &self.scratch
    }

    /// The per-offset coefficients of the dilatation term that the bond loop adds
    /// ([`BondSystem::set_forces_lps`]): `force_coef` on the lattice. Perturbed points
    /// weight the term with their dilatation weights, not the pair's that the loop
    /// carries: zeros here, and [`Self::add_irregular_forces`] after the loop.
    pub fn bond_loop_coef(&self) -> &[f64] {
        &self.loop_coef
    }

    /// Perturbed points: adds each PD point's dilatation forces `w_b force_coef_k (q_i +
    /// q_j) M` (N) to `f`, M the deformed bond direction, for the `q` of the last
    /// [`Self::dilatations_breaking`] (whose `u + p` it reuses) and the bonds it left
    /// intact. A gather: each end sums its own bonds, whose vectors are opposite to the
    /// bit, so the two forces of a bond cancel exactly. Nothing on the lattice.
    pub fn add_irregular_forces(&self, bonds: &BondSystem<D>, f: &mut [Vec<f64>; D]) {
        if bonds.irregular.is_none() {
            return;
        }
        let (q, sh) = (&self.scratch, &self.shifted);
        let slots = bonds.state.slots;
        let w = dilatation_weights(bonds);
        // Offsets outer, a run's points inner: the per-bond tables are read in slot
        // order. Each point still sums its own bonds in offset order.
        for_each_run(bonds, f, |(a, b), base, ft| {
            let len = b - a;
            for (k, o) in bonds.stencil.offsets.iter().enumerate() {
                let (plane, bit) = (k / 64, (k % 64) as u32);
                let words = &bonds.state.words[plane * slots + a..plane * slots + b];
                let ja = (a as isize + o.delta) as usize;
                let wk = &w[k * slots + a..k * slots + b];
                let fc = self.force_coef[k];
                for t in 0..len {
                    if (words[t] >> bit) & 1 == 0 {
                        continue;
                    }
                    let (i, j) = (a + t, ja + t);
                    let y: [f64; D] = std::array::from_fn(|d| o.xi[d] + (sh[d][j] - sh[d][i]));
                    let c = wk[t] * fc * (q[i] + q[j]) / length2(&y).sqrt();
                    for d in 0..D {
                        let p = &mut ft[d][i - base];
                        *p = c.mul_add(y[d], *p);
                    }
                }
            }
        });
    }

    /// The trace of the FEM strain at FEM node `j` (–): the mean over its elements of
    /// the element's centre strain.
    fn fem_trace(&self, fem: &ElementCells<'_>, j: usize, u: &[Vec<f64>; D]) -> f64 {
        let (mut sum, mut n) = (0.0, 0usize);
        for &da in fem.corner_delta {
            let base = j as isize - da;
            if base < 0 || !fem.has_element[base as usize] {
                continue;
            }
            for (b, &db) in fem.corner_delta.iter().enumerate() {
                let c = (base + db) as usize;
                for e in 0..D {
                    sum += self.trace[b][e] * u[e][c];
                }
            }
            n += 1;
        }
        if n > 0 {
            sum / n as f64
        } else {
            0.0
        }
    }

    /// Adds the linearised dilatation forces (N) of every PD point to `f`, for the
    /// linear dilatations `q` ([`Self::dilatations`] with `linear`): the bonds'
    /// reference directions in place of the deformed ones. (The nonlinear forces are
    /// the bond loop's, [`BondSystem::set_forces_lps`].)
    pub fn add_linear_forces(&self, bonds: &BondSystem<D>, q: &[f64], f: &mut [Vec<f64>; D]) {
        for_each_run(bonds, f, |(a, b), base, ft| {
            if bonds.irregular.is_some() {
                force_run_irregular(self, bonds, (a, b), base, q, ft);
            } else {
                force_run(self, bonds, a, b, base, q, ft);
            }
        });
    }

    /// The dilatation energy `Σ_i (B/2) θ_i² V` (J) of the PD points under `u` (m); the
    /// pair energy is the bonds' own ([`BondSystem::energy`]).
    pub fn energy(&self, bonds: &BondSystem<D>, fem: ElementCells<'_>, u: &[Vec<f64>; D]) -> f64 {
        let q = self.dilatations(bonds, fem, u, false);
        bonds
            .runs
            .iter()
            .flatten()
            .flat_map(|&(a, b)| a..b)
            .filter(|&i| self.inv_m[i] > 0.0)
            .map(|i| {
                let theta = q[i] / self.inv_m[i];
                0.5 * self.modulus * theta * theta * self.volume
            })
            .sum()
    }

    /// The block row of PD point `i`'s linearised dilatation force: `(p, K_ip)` with
    /// `F_i = −Σ_p K_ip u_p` (N/m), unsorted, one entry per contribution.
    pub fn block_row(
        &self,
        bonds: &BondSystem<D>,
        fem: ElementCells<'_>,
        is_pd: impl Fn(usize) -> bool,
        i: usize,
    ) -> Vec<(usize, [[f64; D]; D])> {
        let st = &bonds.stencil;
        // dq_p/du as (slot, row vector) pairs, for a PD point p
        let dq_pd = |p: usize, out: &mut Vec<(usize, [f64; D])>| {
            let mut own = [0.0; D];
            for (l, o) in st.offsets.iter().enumerate() {
                if !bonds.state.intact(p, l) {
                    continue;
                }
                let c = self.inv_m[p] * self.inv_m[p] * self.theta_coef[l];
                let v: [f64; D] = match &bonds.irregular {
                    Some(_) => {
                        let (xi, inv) = (bonds.xi_at(p, l), bonds.inv_len_at(p, l));
                        let c = c * dilatation_weights(bonds)[l * bonds.state.slots + p];
                        std::array::from_fn(|d| c * (xi[d] * inv))
                    }
                    _ => {
                        let c = c * bonds.inv_len[l];
                        std::array::from_fn(|d| c * o.xi[d])
                    }
                };
                out.push(((p as isize + o.delta) as usize, v));
                for d in 0..D {
                    own[d] -= v[d];
                }
            }
            out.push((p, own));
        };
        let dq_fem = |p: usize, out: &mut Vec<(usize, [f64; D])>| {
            let bases: Vec<isize> = fem
                .corner_delta
                .iter()
                .map(|&da| p as isize - da)
                .filter(|&b| b >= 0 && fem.has_element[b as usize])
                .collect();
            let scale = self.inv_m[p] / bases.len().max(1) as f64;
            for base in bases {
                for (b, &db) in fem.corner_delta.iter().enumerate() {
                    let v: [f64; D] = std::array::from_fn(|e| scale * self.trace[b][e]);
                    out.push(((base + db) as usize, v));
                }
            }
        };
        let mut row = Vec::new();
        let mut own_dir = [0.0; D];
        let mut dq = Vec::new();
        for (k, o) in st.offsets.iter().enumerate() {
            if !bonds.state.intact(i, k) {
                continue;
            }
            let g = force_weight(bonds, i, k);
            let fcn: [f64; D] = match &bonds.irregular {
                Some(_) => {
                    let (xi, inv) = (bonds.xi_at(i, k), bonds.inv_len_at(i, k));
                    std::array::from_fn(|d| g * self.force_coef[k] * (xi[d] * inv))
                }
                None => {
                    std::array::from_fn(|d| g * self.force_coef[k] * o.xi[d] * bonds.inv_len[k])
                }
            };
            for d in 0..D {
                own_dir[d] += fcn[d];
            }
            let j = (i as isize + o.delta) as usize;
            dq.clear();
            if is_pd(j) {
                dq_pd(j, &mut dq);
            } else {
                dq_fem(j, &mut dq);
            }
            for &(p, v) in &dq {
                row.push((p, outer_neg(fcn, v)));
            }
        }
        dq.clear();
        dq_pd(i, &mut dq);
        for &(p, v) in &dq {
            row.push((p, outer_neg(own_dir, v)));
        }
        row
    }

    /// A bound on the row sums `Σ_p |K_ip|` (N/m) of PD point `i`'s linearised
    /// dilatation force, per axis: for ADR's masses and the stable time step.
    pub fn row_bound(&self, bonds: &BondSystem<D>, i: usize) -> f64 {
        // |dq/du| summed over a point's bonds is at most 2 inv_m Σ|theta_coef|; the force
        // sums |force_coef| over i's bonds, each reading q_i and q_j
        let tsum = self.theta_bound;
        let mut fsum = 0.0;
        for k in 0..bonds.stencil.len() {
            if bonds.state.intact(i, k) {
                fsum += (force_weight(bonds, i, k) * self.force_coef[k]).abs();
            }
        }
        let inv_m = self.inv_m[i].max(1.0 / self.m0);
        2.0 * fsum * 2.0 * inv_m * tsum
    }
}

/// The energy method of Madenci & Oterkus (2014) for the LPS: per point and axis `d`,
/// `g_d = (½ C_dddd) / W_d`, with `W_d` the point's LPS energy density under a unit
/// uniaxial strain along d, `(B/2) θ² + Σ_k ¼ coef_k (g_i + g_j) n_d⁴ |ξ_k| / V`
/// (`θ = D Σ ω|ξ|² n_d² β V / m`), over the bonds of `bonds` as they are now (call it
/// before the pre-cracks are cut). 1 at a complete, calibrated horizon. The bonds'
/// factors follow from these by [`BondSystem::surface_bond_factors`].
pub fn surface_factors<const D: usize>(
    bonds: &BondSystem<D>,
    moduli: crate::material::LpsModuli,
    reference_modulus: f64,
    volume: f64,
) -> Vec<[f64; D]> {
    let st = &bonds.stencil;
    let slots = bonds.state.slots;
    let w: Vec<f64> = st
        .offsets
        .iter()
        .map(|o| o.shape * o.volume_factor * volume * o.length * o.length)
        .collect();
    let m0: f64 = w.iter().sum();
    let m: Vec<f64> = (0..slots)
        .map(|i| {
            (0..st.len())
                .filter(|&k| bonds.state.intact(i, k))
                .map(|k| w[k])
                .sum()
        })
        .collect();
    // FEM neighbours are complete virtual points (m₀), as in the model
    let g_half = |i: usize| if m[i] > 0.0 { 0.5 * m0 / m[i] } else { 0.5 };
    (0..slots)
        .map(|i| {
            std::array::from_fn(|d| {
                if m[i] == 0.0 {
                    return 1.0;
                }
                let (mut m2, mut pair) = (0.0, 0.0);
                for (k, o) in st.offsets.iter().enumerate() {
                    if bonds.state.intact(i, k) {
                        let n = o.xi[d] / o.length;
                        let j = (i as isize + o.delta) as usize;
                        m2 += w[k] * n * n;
                        pair +=
                            0.25 * bonds.coef[k] * (g_half(i) + g_half(j)) * n.powi(4) * o.length
                                / volume;
                    }
                }
                let theta = D as f64 * m2 / m[i];
                let energy = 0.5 * moduli.dilatation * theta * theta + pair;
                if energy > 0.0 {
                    0.5 * reference_modulus / energy
                } else {
                    1.0
                }
            })
        })
        .collect()
}

fn outer_neg<const D: usize>(a: [f64; D], b: [f64; D]) -> [[f64; D]; D] {
    std::array::from_fn(|p| std::array::from_fn(|q| -a[p] * b[q]))
}

isa_forms! {
    /// The dilatations `q = θ/m` of the PD points `[a, b)` into `q` (one entry per point).
    fn theta_run<const D: usize>(
        dil: &Dilatation<D>,
        bonds: &BondSystem<D>,
        a: usize,
        b: usize,
        u: &[Vec<f64>; D],
        linear: bool,
        q: &mut [f64],
    );
    isa: bonds.isa;
    // See [`theta_run`]: offsets outer, the run's consecutive points inner and free of
    // branches (a broken bond is multiplied by 0), so it vectorises; no FMA contraction,
    // so every instruction set gives the same bits.
    {
        let st = &bonds.state;
        let len = b - a;
        q.fill(0.0);
        let ui: [&[f64]; D] = std::array::from_fn(|d| &u[d][a..b]);
        for (k, o) in bonds.stencil.offsets.iter().enumerate() {
            let (plane, bit) = (k / 64, (k % 64) as u32);
            let words = &st.words[plane * st.slots + a..plane * st.slots + b];
            let ja = (a as isize + o.delta) as usize;
            let uj: [&[f64]; D] = std::array::from_fn(|d| &u[d][ja..ja + len]);
            let c = dil.theta_coef[k];
            let inv = bonds.inv_len[k];
            let len_k = o.length;
            if linear {
                let n: [f64; D] = std::array::from_fn(|d| o.xi[d] * inv);
                for t in 0..len {
                    let m = ((words[t] >> bit) & 1) as f64;
                    let mut e = 0.0;
                    for d in 0..D {
                        e += n[d] * (uj[d][t] - ui[d][t]);
                    }
                    q[t] += m * c * e;
                }
            } else {
                for t in 0..len {
                    let m = ((words[t] >> bit) & 1) as f64;
                    let mut r2 = 0.0;
                    for d in 0..D {
                        let y = o.xi[d] + (uj[d][t] - ui[d][t]);
                        r2 += y * y;
                    }
                    q[t] += m * c * (r2.sqrt() - len_k);
                }
            }
        }
        for (t, qt) in q.iter_mut().enumerate() {
            let im = dil.inv_m[a + t];
            *qt *= im * im;
        }
    }
}

isa_forms! {
    /// The linearised dilatation forces of the PD points `[a, b)`, added to `f` (whose
    /// slices start at slot `base`).
    fn force_run<const D: usize>(
        dil: &Dilatation<D>,
        bonds: &BondSystem<D>,
        a: usize,
        b: usize,
        base: usize,
        q: &[f64],
        f: &mut [&mut [f64]],
    );
    isa: bonds.isa;
    // Built like theta_run's body.
    {
        let st = &bonds.state;
        let len = b - a;
        let out: [&mut [f64]; D] = {
            let mut it = f.iter_mut();
            std::array::from_fn(|_| {
                let p = it.next().expect("one force plane per axis");
                &mut p[a - base..b - base]
            })
        };
        let qi = &q[a..b];
        for (k, o) in bonds.stencil.offsets.iter().enumerate() {
            let (plane, bit) = (k / 64, (k % 64) as u32);
            let words = &st.words[plane * st.slots + a..plane * st.slots + b];
            let ja = (a as isize + o.delta) as usize;
            let qj = &q[ja..ja + len];
            let c = dil.force_coef[k];
            let n: [f64; D] = std::array::from_fn(|d| o.xi[d] * bonds.inv_len[k]);
            let scale = bonds
                .bond_scale
                .as_ref()
                .map(|s| &s[k * st.slots + a..k * st.slots + b]);
            for t in 0..len {
                let m = ((words[t] >> bit) & 1) as f64;
                let m = scale.map_or(m, |g| m * g[t]);
                let s = m * c * (qi[t] + qj[t]);
                for d in 0..D {
                    out[d][t] += s * n[d];
                }
            }
        }
    }
}

/// What the breaking dilatation pass reads.
struct BreakCtx<'a, const D: usize> {
    offsets: &'a [crate::lattice::Offset<D>],
    inv_len: &'a [f64],
    s_crit: &'a [f64],
    theta_coef: &'a [f64],
    opposite: &'a [usize],
    pd: &'a [u8],
    u: &'a [Vec<f64>; D],
    /// Perturbed points: per bond (offset-major) `1/|ξ|` and the factor in
    /// `theta_coef`; `u` is then `u + p`.
    per_bond: Option<(&'a [f64], &'a [f64])>,
    slots: usize,
    /// The bond sweep's choice, so that both compute a stretch to the same bits.
    isa: Isa,
}

/// Slots per block of the breaking pass: a block's sums and words stay in L1.
const BLOCK: usize = 256;

/// Offset `k` over the PD points `[lo, hi)`: the bond's extension times `theta_coef`
/// added to the sums `θ m` of both ends (of the earlier end only with `BEHIND`, the
/// bonds to earlier FEM nodes), breaking the bonds past their critical stretch at both
/// ends. `w` and `q` are the task's chunks, from slot `base`. The bond loop's choice
/// of instructions (pd::force::sweep), so that both compute each stretch to the same
/// bits and the bond loop finds nothing more to break.
fn theta_block<const D: usize, const BEHIND: bool>(
    ctx: &BreakCtx<'_, D>,
    k: usize,
    lo: usize,
    hi: usize,
    base: usize,
    w: &mut [&mut [u64]],
    q: &mut [f64],
) -> u64 {
    let o = &ctx.offsets[k];
    let j0 = (lo as isize + o.delta) as usize;
    let n = hi - lo;
    if !BEHIND {
        assert!(
            j0 + n - base <= q.len(),
            "a slab reaches past its neighbour"
        );
    }
    let _ = (
        &ctx.u[0][j0..j0 + n],
        &ctx.s_crit[j0..j0 + n],
        &ctx.pd[j0..j0 + n + 8],
    );
    if ctx.per_bond.is_some() {
        return theta_scalar::<D, BEHIND>(ctx, k, lo, hi, base, w, q);
    }
    match ctx.isa {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: an Isa value never names a set the CPU lacks (Isa::at_most); the
        // ranges were checked above.
        Isa::Avx512 => unsafe { theta_block_avx512::<D, BEHIND>(ctx, k, lo, hi, base, w, q) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above, for AVX2 and FMA.
        Isa::Avx2 => unsafe { theta_block_avx2::<D, BEHIND>(ctx, k, lo, hi, base, w, q) },
        _ => theta_scalar::<D, BEHIND>(ctx, k, lo, hi, base, w, q),
    }
}

/// The block's pointers for the vector forms of [`theta_block`].
#[cfg(target_arch = "x86_64")]
struct ThetaPtrs<const D: usize> {
    /// Displacements, critical stretches and PD flags at the block's first slot.
    ui: [*const f64; D],
    si: *const f64,
    pd: *const u8,
    /// The opposite offset, whose bit a broken bond clears at its later end.
    kb: usize,
    /// The block's own bond words, and the word plane of the later ends' bits (from
    /// the task's first slot).
    words: *mut u64,
    later_words: *mut u64,
    /// The block's dilatation sums.
    qi: *mut f64,
}

/// Raw pointers from the whole chunks, since a bond's two ends are written through the
/// same planes: entry t of the block at `lo − base + t`, its later end at
/// `lo − base + delta + t`, inside the task's chunk for forward offsets.
///
/// # Safety
/// The ranges [`theta_block`] checks: `lo − base + n` lies inside the task's chunk.
#[cfg(target_arch = "x86_64")]
unsafe fn theta_ptrs<const D: usize>(
    ctx: &BreakCtx<'_, D>,
    k: usize,
    lo: usize,
    hi: usize,
    base: usize,
    w: &mut [&mut [u64]],
    q: &mut [f64],
) -> ThetaPtrs<D> {
    let kb = ctx.opposite[k];
    let own_plane = w[k / 64].as_mut_ptr();
    let later_words = if kb / 64 == k / 64 {
        own_plane
    } else {
        w[kb / 64].as_mut_ptr()
    };
    ThetaPtrs {
        ui: std::array::from_fn(|d| ctx.u[d][lo..hi].as_ptr()),
        si: ctx.s_crit[lo..hi].as_ptr(),
        pd: ctx.pd[lo..hi].as_ptr(),
        kb,
        // SAFETY: the caller's: `lo − base + n` lies inside the task's chunk.
        words: unsafe { own_plane.add(lo - base) },
        later_words,
        // SAFETY: as above, for the dilatation sums.
        qi: unsafe { q.as_mut_ptr().add(lo - base) },
    }
}

/// [`theta_block`] with AVX2 and FMA, four bonds a vector: the bond loop's geometry
/// (pd::force::avx2), whole vectors with the lanes that add nothing zeroed (a sum here
/// is never −0, so adding +0 keeps its bits), the block's last `n mod 4` bonds by
/// [`theta_scalar`].
///
/// # Safety
/// AVX2 and FMA; the ranges [`theta_block`] checks.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn theta_block_avx2<const D: usize, const BEHIND: bool>(
    ctx: &BreakCtx<'_, D>,
    k: usize,
    lo: usize,
    hi: usize,
    base: usize,
    w: &mut [&mut [u64]],
    q: &mut [f64],
) -> u64 {
    use super::force::avx2::{bond_geometry, pd_lanes};
    use std::arch::x86_64::*;
    let o = &ctx.offsets[k];
    let n = hi - lo;
    let n4 = n / 4 * 4;
    let delta = o.delta;
    // SAFETY: the caller's ranges.
    let ThetaPtrs {
        ui,
        si,
        pd,
        kb,
        words,
        later_words,
        qi,
    } = unsafe { theta_ptrs(ctx, k, lo, hi, base, w, q) };
    let (inv, len, tc) = (ctx.inv_len[k], o.length, ctx.theta_coef[k]);
    let inv2 = inv * inv;
    let vxi: [__m256d; D] = std::array::from_fn(|d| _mm256_set1_pd(o.xi[d]));
    let (vinv, vinv2) = (_mm256_set1_pd(inv), _mm256_set1_pd(inv2));
    let (vlen, vtc) = (_mm256_set1_pd(len), _mm256_set1_pd(tc));
    let bit = (k % 64) as u32;
    let vbit = _mm256_set1_epi64x((1u64 << bit) as i64);
    let along = delta.unsigned_abs() < 8;
    let mut later = [0.0f64; BLOCK];
    let qj = if along {
        later.as_mut_ptr()
    } else {
        qi.wrapping_offset(delta)
    };
    let mut broken = 0u64;
    // SAFETY: every access: entries `t < n` of the block and their later ends, inside
    // the ranges the caller checked (`pd` 8 past them), or the `later` buffer.
    unsafe {
        let mut t = 0;
        while t < n4 {
            let j = t as isize + delta;
            let wp = words.add(t);
            let wv = _mm256_loadu_si256(wp as *const __m256i);
            let mut alive =
                _mm256_castsi256_pd(_mm256_cmpeq_epi64(_mm256_and_si256(wv, vbit), vbit));
            let pj = pd_lanes(pd.offset(j));
            if BEHIND {
                alive = _mm256_andnot_pd(pj, alive);
            }
            if _mm256_movemask_pd(alive) == 0 {
                t += 4;
                continue;
            }
            let (_, _, r, s) = bond_geometry(&vxi, vinv, vinv2, ui, t, j, alive);
            let crit = _mm256_max_pd(_mm256_loadu_pd(si.add(t)), _mm256_loadu_pd(si.offset(j)));
            let breaks = _mm256_and_pd(_mm256_cmp_pd::<_CMP_GT_OQ>(s, crit), alive);
            let bm = _mm256_movemask_pd(breaks);
            if bm != 0 {
                let cleared =
                    _mm256_andnot_si256(_mm256_and_si256(_mm256_castpd_si256(breaks), vbit), wv);
                _mm256_storeu_si256(wp as *mut __m256i, cleared);
                broken += bm.count_ones() as u64;
                if !BEHIND {
                    let mut ends = bm & _mm256_movemask_pd(pj);
                    while ends != 0 {
                        let lane = ends.trailing_zeros() as usize;
                        ends &= ends - 1;
                        let jj = (lo + t + lane) as isize + delta;
                        *later_words.add(jj as usize - base) &= !(1u64 << (kb % 64));
                        broken += 1;
                    }
                }
            }
            let keep = _mm256_andnot_pd(breaks, alive);
            let v = _mm256_and_pd(_mm256_mul_pd(vtc, _mm256_sub_pd(r, vlen)), keep);
            let p = qi.add(t);
            _mm256_storeu_pd(p, _mm256_add_pd(_mm256_loadu_pd(p), v));
            if !BEHIND && _mm256_movemask_pd(_mm256_and_pd(keep, pj)) != 0 {
                let p = qj.add(t);
                _mm256_storeu_pd(p, _mm256_add_pd(_mm256_loadu_pd(p), _mm256_and_pd(v, pj)));
            }
            t += 4;
        }
    }
    // The last `n mod 4` bonds one at a time, then the vectors' buffered later ends:
    // every earlier end before any buffered later end, as in the portable form.
    broken += theta_scalar::<D, BEHIND>(ctx, k, lo + n4, hi, base, w, q);
    if !BEHIND && along {
        for (t, v) in later[..n4].iter().enumerate() {
            // SAFETY: the later ends `lo + δ .. hi + δ` lie in the task's chunk
            // (asserted by the caller).
            unsafe { *qi.offset(t as isize + delta) += v };
        }
    }
    broken
}

/// [`theta_block`] one bond at a time, in the order of the AVX-512 form: an offset
/// shorter than a vector (|δ| < 8) adds to its later ends after the loop.
#[inline(always)]
fn theta_scalar<const D: usize, const BEHIND: bool>(
    ctx: &BreakCtx<'_, D>,
    k: usize,
    lo: usize,
    hi: usize,
    base: usize,
    w: &mut [&mut [u64]],
    q: &mut [f64],
) -> u64 {
    let o = &ctx.offsets[k];
    let n = hi - lo;
    let (bit, inv, len, tc) = ((k % 64) as u32, ctx.inv_len[k], o.length, ctx.theta_coef[k]);
    let inv2 = inv * inv;
    let kb = ctx.opposite[k];
    let along = o.delta.unsigned_abs() < 8;
    let mut later = [0.0f64; BLOCK];
    let mut broken = 0;
    let per_bond = ctx
        .per_bond
        .map(|(iv, sc)| (&iv[k * ctx.slots..], &sc[k * ctx.slots..]));
    for i in lo..hi {
        let j = (i as isize + o.delta) as usize;
        let e: [f64; D] = std::array::from_fn(|d| o.xi[d] + (ctx.u[d][j] - ctx.u[d][i]));
        let (inv, inv2, len, tc) = match per_bond {
            // A candidate that is no bond (1/|ξ| = 0) has no bit: never alive below.
            Some((iv, sc)) if iv[i] > 0.0 => (iv[i], iv[i] * iv[i], 1.0 / iv[i], tc * sc[i]),
            _ => (inv, inv2, len, tc),
        };
        let (r, _, s) = stretch(length2(&e), inv, inv2);
        let word = w[k / 64][i - base];
        let pdj = ctx.pd[j] != 0;
        let alive = (word >> bit) & 1 == 1 && !(BEHIND && pdj);
        let breaks = alive & (s > crit(ctx.s_crit[i], ctx.s_crit[j]));
        if breaks {
            w[k / 64][i - base] = word & !(1u64 << bit);
            broken += 1;
            if !BEHIND && pdj {
                w[kb / 64][j - base] &= !(1u64 << (kb % 64));
                broken += 1;
            }
        } else if alive {
            let v = tc * (r - len);
            q[i - base] += v;
            if !BEHIND && pdj {
                if along {
                    later[i - lo] += v;
                } else {
                    q[j - base] += v;
                }
            }
        }
    }
    if !BEHIND && along {
        let j0 = (lo as isize + o.delta) as usize - base;
        for (x, v) in q[j0..j0 + n].iter_mut().zip(&later[..n]) {
            *x += v;
        }
    }
    broken
}

/// [`theta_block`] with AVX-512, eight bonds a vector: the bond loop's geometry
/// (pd::force::avx512), so its stretches are the other forms' bits.
///
/// # Safety
/// AVX-512 F/DQ/BW/VL and FMA; the ranges [`theta_block`] checks.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512dq,avx512bw,avx512vl,avx2,fma,popcnt")]
unsafe fn theta_block_avx512<const D: usize, const BEHIND: bool>(
    ctx: &BreakCtx<'_, D>,
    k: usize,
    lo: usize,
    hi: usize,
    base: usize,
    w: &mut [&mut [u64]],
    q: &mut [f64],
) -> u64 {
    use std::arch::x86_64::*;
    let o = &ctx.offsets[k];
    let n = hi - lo;
    let delta = o.delta;
    // SAFETY: the caller's ranges.
    let ThetaPtrs {
        ui,
        si,
        pd,
        kb,
        words,
        later_words,
        qi,
    } = unsafe { theta_ptrs(ctx, k, lo, hi, base, w, q) };
    let vxi: [__m512d; D] = std::array::from_fn(|d| _mm512_set1_pd(o.xi[d]));
    let vinv = _mm512_set1_pd(ctx.inv_len[k]);
    let vinv2 = _mm512_set1_pd(ctx.inv_len[k] * ctx.inv_len[k]);
    let vlen = _mm512_set1_pd(o.length);
    let vtc = _mm512_set1_pd(ctx.theta_coef[k]);
    let vbit = _mm512_set1_epi64((1u64 << (k % 64)) as i64);
    // Along the row (|δ| < 8) the later ends' vector overlaps the one just stored, and a
    // load that straddles a pending store stalls; those sums go through `later` first.
    let along = delta.unsigned_abs() < 8;
    // Zeroed only where it is used: a 2 KiB memset per call would cost more than
    // the stall it avoids.
    let mut later = std::mem::MaybeUninit::<[f64; BLOCK]>::uninit();
    let qj = if along {
        let p = later.as_mut_ptr() as *mut f64;
        // SAFETY: n ≤ BLOCK entries of the buffer.
        unsafe { std::ptr::write_bytes(p, 0, n) };
        p
    } else {
        qi.wrapping_offset(delta)
    };
    let mut broken = 0u64;
    let mut t = 0;
    while t < n {
        let m: __mmask8 = if n - t >= 8 {
            0xff
        } else {
            ((1u32 << (n - t)) - 1) as __mmask8
        };
        let j = t as isize + delta;
        // SAFETY (all loads and stores): lanes past `n` are masked off; `j` indexes the
        // neighbours the caller checked.
        // SAFETY: `t < n`: inside the block's words.
        let wp = unsafe { words.add(t) } as *mut i64;
        // SAFETY: lanes past `n` are masked off.
        let wv = unsafe { _mm512_maskz_loadu_epi64(m, wp) };
        let mut alive = _mm512_mask_test_epi64_mask(m, wv, vbit);
        let pj: __mmask8 = {
            // SAFETY: `pd` holds the later ends' range plus 8, which the caller checked.
            let b = unsafe { _mm_loadl_epi64(pd.offset(j) as *const __m128i) };
            (_mm_test_epi8_mask(b, b) as u8) & m
        };
        if BEHIND {
            alive &= !pj;
        }
        if alive == 0 {
            t += 8;
            continue;
        }
        let (_, _, r, s) =
            // SAFETY: lanes past `n` masked off; `t + j` lies in the neighbours' range the caller checked.
            unsafe { super::force::avx512::bond_geometry(&vxi, vinv, vinv2, ui, t, j, m, alive) };
        // SAFETY: as above.
        let crit = unsafe {
            _mm512_max_pd(
                _mm512_maskz_loadu_pd(m, si.add(t)),
                _mm512_maskz_loadu_pd(m, si.offset(j)),
            )
        };
        let breaks = _mm512_mask_cmp_pd_mask::<_CMP_GT_OQ>(alive, s, crit);
        if breaks != 0 {
            let wv = _mm512_mask_andnot_epi64(wv, breaks, vbit, wv);
            // SAFETY: the same `m`-masked lanes of `wp` as the load above.
            unsafe { _mm512_mask_storeu_epi64(wp, m, wv) };
            broken += breaks.count_ones() as u64;
            if !BEHIND {
                let mut later = breaks & pj;
                while later != 0 {
                    let lane = later.trailing_zeros() as usize;
                    later &= later - 1;
                    let jj = (lo + t + lane) as isize + delta;
                    // SAFETY: `jj − base` is a later end inside the task's chunk (forward offsets, asserted by the caller).
                    unsafe { *later_words.add(jj as usize - base) &= !(1u64 << (kb % 64)) };
                    broken += 1;
                }
            }
        }
        let keep = alive & !breaks;
        let v = _mm512_mul_pd(vtc, _mm512_sub_pd(r, vlen));
        // SAFETY: `keep` lanes of the block's own sums.
        unsafe {
            let p = qi.add(t);
            _mm512_mask_storeu_pd(p, keep, _mm512_add_pd(_mm512_maskz_loadu_pd(keep, p), v));
        }
        if !BEHIND {
            let sm = keep & pj;
            // SAFETY: `sm` lanes of the later ends: inside the chunk, or the `later` buffer of `BLOCK` entries.
            unsafe {
                let p = qj.add(t);
                _mm512_mask_storeu_pd(p, sm, _mm512_add_pd(_mm512_maskz_loadu_pd(sm, p), v));
            }
        }
        t += 8;
    }
    if !BEHIND && along {
        // SAFETY: the later ends `lo + δ .. hi + δ` lie in the task's chunk (asserted).
        let dst = unsafe { std::slice::from_raw_parts_mut(qi.wrapping_offset(delta), n) };
        // SAFETY: the first n entries were zeroed above and only added to since.
        let src = unsafe { std::slice::from_raw_parts(later.as_ptr() as *const f64, n) };
        for (x, v) in dst.iter_mut().zip(src) {
            *x += v;
        }
    }
    broken
}

/// [`theta_run`] on perturbed points (pd::irregular): each bond's own vector
/// `ξ_k + p_j − p_i`, length and factor; the nonlinear extension from `u + p` as the
/// bond loop computes it.
fn theta_run_irregular<const D: usize>(
    dil: &Dilatation<D>,
    bonds: &BondSystem<D>,
    ir: &super::irregular::Irregular<D>,
    (a, b): (usize, usize),
    u: &[Vec<f64>; D],
    linear: bool,
    q: &mut [f64],
) {
    let slots = bonds.state.slots;
    let scale = dilatation_weights(bonds);
    let p = &ir.shift;
    // Offsets outer, the run's points inner: the per-bond tables in slot order.
    q.fill(0.0);
    for (k, o) in bonds.stencil.offsets.iter().enumerate() {
        let (plane, bit) = (k / 64, (k % 64) as u32);
        let words = &bonds.state.words[plane * slots + a..plane * slots + b];
        let ja = (a as isize + o.delta) as usize;
        let (inv, wk) = (&ir.inv_len[k * slots + a..], &scale[k * slots + a..]);
        let c = dil.theta_coef[k];
        for (t, qt) in q.iter_mut().enumerate() {
            if (words[t] >> bit) & 1 == 0 {
                continue;
            }
            let (i, j) = (a + t, ja + t);
            let e = if linear {
                let mut e = 0.0;
                for d in 0..D {
                    e += (o.xi[d] + (p[d][j] - p[d][i])) * inv[t] * (u[d][j] - u[d][i]);
                }
                e
            } else {
                let y: [f64; D] =
                    std::array::from_fn(|d| o.xi[d] + ((u[d][j] + p[d][j]) - (u[d][i] + p[d][i])));
                let (r, _, _) = stretch(length2(&y), inv[t], inv[t] * inv[t]);
                r - 1.0 / inv[t]
            };
            *qt += c * wk[t] * e;
        }
    }
    for (t, qt) in q.iter_mut().enumerate() {
        let im = dil.inv_m[a + t];
        *qt *= im * im;
    }
}

/// [`force_run`] on perturbed points: each bond's own reference direction.
fn force_run_irregular<const D: usize>(
    dil: &Dilatation<D>,
    bonds: &BondSystem<D>,
    (a, b): (usize, usize),
    base: usize,
    q: &[f64],
    f: &mut [&mut [f64]],
) {
    let slots = bonds.state.slots;
    let scale = dilatation_weights(bonds);
    // Offsets outer, the run's points inner, as [`theta_run_irregular`].
    for (k, o) in bonds.stencil.offsets.iter().enumerate() {
        let (plane, bit) = (k / 64, (k % 64) as u32);
        let words = &bonds.state.words[plane * slots + a..plane * slots + b];
        let ja = (a as isize + o.delta) as usize;
        let inv = &bonds.irregular.as_ref().expect("perturbed bonds").inv_len[k * slots + a..];
        let sh = &bonds.irregular.as_ref().expect("perturbed bonds").shift;
        let wk = &scale[k * slots + a..];
        for t in 0..b - a {
            if (words[t] >> bit) & 1 == 0 {
                continue;
            }
            let (i, j) = (a + t, ja + t);
            let s = wk[t] * dil.force_coef[k] * (q[i] + q[j]);
            for d in 0..D {
                f[d][i - base] += s * ((o.xi[d] + (sh[d][j] - sh[d][i])) * inv[t]);
            }
        }
    }
}

/// Perturbed points: the dilatation's weights per bond (pd::irregular).
fn dilatation_weights<const D: usize>(bonds: &BondSystem<D>) -> &[f64] {
    bonds
        .irregular
        .as_ref()
        .and_then(|ir| ir.dilatation_weight.as_deref())
        .expect("perturbed LPS bonds carry dilatation weights")
}

/// The factor of bond `k` of point `i` on its dilatation force `force_coef_k (q_i +
/// q_j)`: its dilatation weight on perturbed points, its surface-correction factor (or
/// 1) on the lattice.
pub fn force_weight<const D: usize>(bonds: &BondSystem<D>, i: usize, k: usize) -> f64 {
    let at = k * bonds.state.slots + i;
    match &bonds.irregular {
        Some(_) => dilatation_weights(bonds)[at],
        None => bonds.bond_scale.as_ref().map_or(1.0, |s| s[at]),
    }
}

/// Calls `body` on every run `(a, b)` of PD points with the force planes' chunk that
/// holds it (its first slot `base`), tasks of whole rows in parallel: each point's
/// force is written by its own task only.
fn for_each_run<const D: usize>(
    bonds: &BondSystem<D>,
    f: &mut [Vec<f64>; D],
    body: impl Fn((usize, usize), usize, &mut [&mut [f64]]) + Sync,
) {
    let row_len = bonds.row_len;
    let rows_per_task = TASK_SLOTS.div_ceil(row_len).max(1);
    let task_len = rows_per_task * row_len;
    let mut fp: Vec<&mut [f64]> = f.iter_mut().map(|v| v.as_mut_slice()).collect();
    row_slices(&mut fp, task_len)
        .into_par_iter()
        .enumerate()
        .for_each(|(t, mut ft)| {
            let rows = t * rows_per_task..((t + 1) * rows_per_task).min(bonds.runs.len());
            for &run in rows.flat_map(|r| bonds.runs[r].iter()) {
                body(run, t * task_len, &mut ft);
            }
        });
}
