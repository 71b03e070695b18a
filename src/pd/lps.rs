//! The state-based half of the linear peridynamic solid (LPS): each point's dilatation,
//! then the force it puts on the bonds (docs/model.md §6).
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

use super::force::row_slices;
use super::BondSystem;
use crate::fem::FemSystem;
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
    /// Per offset: `D ω |ξ| β V`, so that `θ_i = (1/m_i) Σ_k theta_coef_k e_k`.
    pub theta_coef: Vec<f64>,
    /// Per offset: `D B ω |ξ| β V V` (N m⁵ in 3D), the dilatation force per unit `q`.
    pub force_coef: Vec<f64>,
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
}

impl<const D: usize> Dilatation<D> {
    /// The dilatation part for `bonds` (their state as built, pre-cracks cut) and the
    /// FEM layer `fem`, with dilatation modulus `modulus` (Pa) and node volume `volume`.
    pub fn new(
        bonds: &BondSystem<D>,
        fem: &FemSystem<D>,
        is_fem: &[bool],
        modulus: f64,
        volume: f64,
    ) -> Self {
        let st = &bonds.stencil;
        let d = D as f64;
        let w: Vec<f64> = st
            .offsets
            .iter()
            .map(|o| o.shape * o.volume_factor * volume)
            .collect();
        let m0: f64 = st
            .offsets
            .iter()
            .zip(&w)
            .map(|(o, w)| w * o.length * o.length)
            .sum();
        let slots = bonds.state.slots;
        let mut inv_m = vec![0.0; slots];
        let mut near = vec![false; slots];
        for i in bonds.runs.iter().flatten().flat_map(|&(a, b)| a..b) {
            let mut m = 0.0;
            for (k, o) in st.offsets.iter().enumerate() {
                if bonds.state.intact(i, k) {
                    m += w[k] * o.length * o.length;
                    let j = (i as isize + o.delta) as usize;
                    near[j] |= is_fem[j];
                }
            }
            inv_m[i] = if m > 0.0 { 1.0 / m } else { 0.0 };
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
            .map(|(o, w)| d * w * o.length)
            .collect::<Vec<_>>();
        let force_coef = theta_coef.iter().map(|t| modulus * t * volume).collect();
        let n = fem.element.dofs();
        let trace = (0..fem.corner_delta.len())
            .map(|b| {
                std::array::from_fn(|e| {
                    (0..D)
                        .map(|s| fem.element.b_centre[s * n + b * D + e])
                        .sum()
                })
            })
            .collect();
        Self {
            inv_m,
            m0,
            theta_coef,
            force_coef,
            modulus,
            volume,
            fem_near: (0..slots).filter(|&j| near[j]).collect(),
            trace,
        }
    }

    /// `q = θ/m` (m⁻⁵ in 3D) of every PD point and of the FEM nodes they see, under `u`
    /// (m); with `linear` the small-displacement extension `n·(u_j − u_i)` in place of
    /// `|ξ + u_j − u_i| − |ξ|`. Intact bonds only.
    pub fn dilatations(
        &self,
        bonds: &BondSystem<D>,
        fem: &FemSystem<D>,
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
                        theta_run(self, bonds, a, b, u, linear, &mut qt[a - base..b - base]);
                    }
                }
            });
        for &j in &self.fem_near {
            q[j] = self.fem_trace(fem, j, u) * self.inv_m[j];
        }
        q
    }

    /// The trace of the FEM strain at FEM node `j` (–): the mean over its elements of
    /// the element's centre strain.
    fn fem_trace(&self, fem: &FemSystem<D>, j: usize, u: &[Vec<f64>; D]) -> f64 {
        let (mut sum, mut n) = (0.0, 0usize);
        for &da in &fem.corner_delta {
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

    /// Adds the dilatation forces (N) of every PD point to `f`, for `u` (m) and its
    /// dilatations `q` ([`Self::dilatations`], with the same `linear`).
    pub fn add_forces(
        &self,
        bonds: &BondSystem<D>,
        u: &[Vec<f64>; D],
        q: &[f64],
        linear: bool,
        f: &mut [Vec<f64>; D],
    ) {
        let row_len = bonds.row_len;
        let rows_per_task = TASK_SLOTS.div_ceil(row_len).max(1);
        let task_len = rows_per_task * row_len;
        let mut fp: Vec<&mut [f64]> = f.iter_mut().map(|v| v.as_mut_slice()).collect();
        row_slices(&mut fp, task_len)
            .into_par_iter()
            .enumerate()
            .for_each(|(t, mut ft)| {
                let base = t * task_len;
                let rows = t * rows_per_task..((t + 1) * rows_per_task).min(bonds.runs.len());
                for r in rows {
                    for &(a, b) in &bonds.runs[r] {
                        force_run(self, bonds, a, b, base, u, q, linear, &mut ft);
                    }
                }
            });
    }

    /// The dilatation energy `Σ_i (B/2) θ_i² V` (J) of the PD points under `u` (m); the
    /// pair energy is the bonds' own ([`BondSystem::energy`]).
    pub fn energy(&self, bonds: &BondSystem<D>, fem: &FemSystem<D>, u: &[Vec<f64>; D]) -> f64 {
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
        fem: &FemSystem<D>,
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
                let c = self.inv_m[p] * self.inv_m[p] * self.theta_coef[l] * bonds.inv_len[l];
                let v: [f64; D] = std::array::from_fn(|d| c * o.xi[d]);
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
            let fcn: [f64; D] =
                std::array::from_fn(|d| self.force_coef[k] * o.xi[d] * bonds.inv_len[k]);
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
        let tsum: f64 = self.theta_coef.iter().map(|c| c.abs()).sum();
        let mut fsum = 0.0;
        for k in 0..bonds.stencil.len() {
            if bonds.state.intact(i, k) {
                fsum += self.force_coef[k].abs();
            }
        }
        let inv_m = self.inv_m[i].max(1.0 / self.m0);
        2.0 * fsum * 2.0 * inv_m * tsum
    }
}

fn outer_neg<const D: usize>(a: [f64; D], b: [f64; D]) -> [[f64; D]; D] {
    std::array::from_fn(|p| std::array::from_fn(|q| -a[p] * b[q]))
}

/// The dilatations `q = θ/m` of the PD points `[a, b)` into `q` (one entry per point).
fn theta_run<const D: usize>(
    dil: &Dilatation<D>,
    bonds: &BondSystem<D>,
    a: usize,
    b: usize,
    u: &[Vec<f64>; D],
    linear: bool,
    q: &mut [f64],
) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2.
        return unsafe { theta_run_avx2(dil, bonds, a, b, u, linear, q) };
    }
    theta_run_body(dil, bonds, a, b, u, linear, q)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn theta_run_avx2<const D: usize>(
    dil: &Dilatation<D>,
    bonds: &BondSystem<D>,
    a: usize,
    b: usize,
    u: &[Vec<f64>; D],
    linear: bool,
    q: &mut [f64],
) {
    theta_run_body(dil, bonds, a, b, u, linear, q)
}

/// See [`theta_run`]: offsets outer, the run's consecutive points inner and free of
/// branches (a broken bond is multiplied by 0), so it vectorises; no FMA contraction,
/// so every instruction set gives the same bits.
#[inline(always)]
fn theta_run_body<const D: usize>(
    dil: &Dilatation<D>,
    bonds: &BondSystem<D>,
    a: usize,
    b: usize,
    u: &[Vec<f64>; D],
    linear: bool,
    q: &mut [f64],
) {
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

/// The dilatation forces of the PD points `[a, b)`, added to `f` (whose slices start at
/// slot `base`).
#[allow(clippy::too_many_arguments)]
fn force_run<const D: usize>(
    dil: &Dilatation<D>,
    bonds: &BondSystem<D>,
    a: usize,
    b: usize,
    base: usize,
    u: &[Vec<f64>; D],
    q: &[f64],
    linear: bool,
    f: &mut [&mut [f64]],
) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2.
        return unsafe { force_run_avx2(dil, bonds, a, b, base, u, q, linear, f) };
    }
    force_run_body(dil, bonds, a, b, base, u, q, linear, f)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
unsafe fn force_run_avx2<const D: usize>(
    dil: &Dilatation<D>,
    bonds: &BondSystem<D>,
    a: usize,
    b: usize,
    base: usize,
    u: &[Vec<f64>; D],
    q: &[f64],
    linear: bool,
    f: &mut [&mut [f64]],
) {
    force_run_body(dil, bonds, a, b, base, u, q, linear, f)
}

/// See [`force_run`]; built like [`theta_run_body`].
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn force_run_body<const D: usize>(
    dil: &Dilatation<D>,
    bonds: &BondSystem<D>,
    a: usize,
    b: usize,
    base: usize,
    u: &[Vec<f64>; D],
    q: &[f64],
    linear: bool,
    f: &mut [&mut [f64]],
) {
    let st = &bonds.state;
    let len = b - a;
    let out: [&mut [f64]; D] = {
        let mut it = f.iter_mut();
        std::array::from_fn(|_| {
            let p = it.next().expect("one force plane per axis");
            &mut p[a - base..b - base]
        })
    };
    let ui: [&[f64]; D] = std::array::from_fn(|d| &u[d][a..b]);
    let qi = &q[a..b];
    for (k, o) in bonds.stencil.offsets.iter().enumerate() {
        let (plane, bit) = (k / 64, (k % 64) as u32);
        let words = &st.words[plane * st.slots + a..plane * st.slots + b];
        let ja = (a as isize + o.delta) as usize;
        let uj: [&[f64]; D] = std::array::from_fn(|d| &u[d][ja..ja + len]);
        let qj = &q[ja..ja + len];
        let c = dil.force_coef[k];
        if linear {
            let n: [f64; D] = std::array::from_fn(|d| o.xi[d] * bonds.inv_len[k]);
            for t in 0..len {
                let m = ((words[t] >> bit) & 1) as f64;
                let s = m * c * (qi[t] + qj[t]);
                for d in 0..D {
                    out[d][t] += s * n[d];
                }
            }
        } else {
            for t in 0..len {
                let m = ((words[t] >> bit) & 1) as f64;
                let mut y = [0.0; D];
                let mut r2 = 0.0;
                for d in 0..D {
                    y[d] = o.xi[d] + (uj[d][t] - ui[d][t]);
                    r2 += y[d] * y[d];
                }
                let s = m * c * (qi[t] + qj[t]) / r2.sqrt();
                for d in 0..D {
                    out[d][t] += s * y[d];
                }
            }
        }
    }
}
