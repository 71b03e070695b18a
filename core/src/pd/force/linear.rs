//! The linearised bond forces `−K u` about the reference configuration: the operator
//! the static and implicit solvers factor or iterate on.

use super::*;

impl<const D: usize> BondSystem<D> {
    /// Adds the *linearised* bond forces `−K u` (N) about the reference configuration,
    /// for the intact bonds, breaking none: `F_i += Σ_k (coef_k/|ξ_k|) (n_k·(u_j−u_i)) n_k`.
    /// This is the operator that the static solvers factor or iterate on, and the one a
    /// Krylov solve applies ten times an iteration, so it is written for speed: each
    /// task takes whole rows (at least `MIN_SLAB` slots, so that a small model is not
    /// all scheduling), and the inner loop over the consecutive nodes of a run is free
    /// of branches (a broken bond is multiplied by 0), so it vectorises. It is a gather
    /// (each point sums its own bonds in offset order), so the result does not depend on
    /// the thread count.
    pub fn add_linear_forces(&self, u: &[Vec<f64>; D], f: &mut [Vec<f64>; D]) {
        let row_len = self.row_len;
        let rows_per_task = MIN_SLAB.div_ceil(row_len).max(1);
        let task_len = rows_per_task * row_len;
        let mut fp: Vec<&mut [f64]> = f.iter_mut().map(|v| v.as_mut_slice()).collect();
        let tasks = row_slices(&mut fp, task_len);
        // A distributed run computes its own rows only (a gather: the same bits).
        let own = self.window.map_or(0..self.runs.len(), |w| {
            let slab = self.plan.slab;
            (w.first_slab * slab / row_len)..(w.end_slab * slab).div_ceil(row_len)
        });
        tasks.into_par_iter().enumerate().for_each(|(t, mut ft)| {
            let base = t * task_len;
            let rows = t * rows_per_task..((t + 1) * rows_per_task).min(self.runs.len());
            for r in rows.filter(|r| own.contains(r)) {
                for &(a, b) in &self.runs[r] {
                    self.linear_run(a, b, base, u, &mut ft);
                }
            }
        });
    }

    /// [`Self::add_linear_forces`] on the PD points of `spans` only (slot ranges, each
    /// inside one row), added to `f`; the rest of `f` is left as it is. The operator of
    /// a local relaxation around a crack tip (solver::patch).
    pub fn add_linear_forces_in(
        &self,
        spans: &[(usize, usize)],
        u: &[Vec<f64>; D],
        f: &mut [Vec<f64>; D],
    ) {
        let mut fp: Vec<&mut [f64]> = f.iter_mut().map(|v| v.as_mut_slice()).collect();
        for (a, b) in self.runs_in(spans) {
            self.linear_run(a, b, 0, u, &mut fp);
        }
    }

    /// The runs of PD points clipped to `spans` (slot ranges, each inside one row).
    pub fn runs_in<'a>(
        &'a self,
        spans: &'a [(usize, usize)],
    ) -> impl Iterator<Item = (usize, usize)> + 'a {
        spans.iter().flat_map(move |&(a, b)| {
            self.runs[a / self.row_len]
                .iter()
                .map(move |&(ra, rb)| (ra.max(a), rb.min(b)))
                .filter(|(lo, hi)| lo < hi)
        })
    }

    /// The diagonal of the linearised stiffness at PD point `i` (N/m per axis), from
    /// its intact bonds.
    pub fn linear_diagonal(&self, i: usize) -> [f64; D] {
        let mut out = [0.0; D];
        for k in 0..self.stencil.len() {
            if !self.state.intact(i, k) {
                continue;
            }
            let (xi, inv) = (self.xi_at(i, k), self.inv_len_at(i, k));
            let s = self.coef_at(i, k) * inv * inv * inv;
            for d in 0..D {
                out[d] += s * xi[d] * xi[d];
            }
        }
        out
    }

    /// The linearised forces of all offsets on the run `[a, b)` of PD points, added to
    /// `f` (whose slices start at slot `base`).
    fn linear_run(&self, a: usize, b: usize, base: usize, u: &[Vec<f64>; D], f: &mut [&mut [f64]]) {
        linear_run_forms(self, a, b, base, u, f)
    }
}

isa_forms! {
    /// [`BondSystem::linear_run`] in the form the bonds' [`Isa`] names.
    fn linear_run_forms<const D: usize>(
        bs: &BondSystem<D>,
        a: usize,
        b: usize,
        base: usize,
        u: &[Vec<f64>; D],
        f: &mut [&mut [f64]],
    );
    isa: bs.isa, avx512: recompiled("avx512f,avx512vl,avx2");
    // See [`BondSystem::linear_run`]. Multiplication order is the same with and without
    // AVX2 (no contraction into FMA), so both give the same bits.
    {
        let st = &bs.state;
        let len = b - a;
        let mut out: [&mut [f64]; D] = {
            let mut it = f.iter_mut();
            std::array::from_fn(|_| {
                let p = it.next().expect("one force plane per axis");
                &mut p[a - base..b - base]
            })
        };
        let ui: [&[f64]; D] = std::array::from_fn(|d| &u[d][a..b]);
        if let Some(ir) = &bs.irregular {
            irregular_runs(bs, ir, a, b, &ui, u, &mut out);
            return;
        }
        if bs.symmetric_sums {
            paired_runs(bs, a, &ui, u, &mut out);
            return;
        }
        for (k, o) in bs.stencil.offsets.iter().enumerate() {
            let stiff = bs.coef[k] * bs.inv_len[k];
            let n: [f64; D] = std::array::from_fn(|d| o.xi[d] * bs.inv_len[k]);
            let (plane, bit) = (k / 64, (k % 64) as u32);
            let words = &st.words[plane * st.slots + a..plane * st.slots + b];
            let ja = (a as isize + o.delta) as usize;
            let uj: [&[f64]; D] = std::array::from_fn(|d| &u[d][ja..ja + len]);
            let scale = bs
                .bond_scale
                .as_ref()
                .map(|s| &s[k * st.slots + a..k * st.slots + b]);
            match (scale, &bs.pair_factor) {
                (Some(g), Some(p)) => {
                    let (gi, gj) = (&p[a..b], &p[ja..ja + len]);
                    offset_run(n, stiff, bit, words, &ui, &uj, &mut out, |t| {
                        g[t] * (gi[t] + gj[t])
                    })
                }
                (Some(g), None) => offset_run(n, stiff, bit, words, &ui, &uj, &mut out, |t| g[t]),
                (None, Some(p)) => {
                    let (gi, gj) = (&p[a..b], &p[ja..ja + len]);
                    offset_run(n, stiff, bit, words, &ui, &uj, &mut out, |t| gi[t] + gj[t])
                }
                (None, None) => offset_run(n, stiff, bit, words, &ui, &uj, &mut out, |_| 1.0),
            }
        }
    }
}

/// [`BondSystem::linear_run`]'s offsets for points off their cell centres: the bond's
/// direction `n = ξ_ij/|ξ_ij|` and stiffness `coef ω g β/|ξ_ij|` per bond (pd::irregular).
#[inline(always)]
fn irregular_runs<const D: usize>(
    bs: &BondSystem<D>,
    ir: &crate::pd::irregular::Irregular<D>,
    a: usize,
    b: usize,
    ui: &[&[f64]; D],
    u: &[Vec<f64>; D],
    out: &mut [&mut [f64]; D],
) {
    let st = &bs.state;
    let len = b - a;
    let scale = bs
        .bond_scale
        .as_deref()
        .expect("irregular bonds have weights");
    let si: [&[f64]; D] = std::array::from_fn(|d| &ir.shift[d][a..b]);
    for (k, o) in bs.stencil.offsets.iter().enumerate() {
        let (plane, bit) = (k / 64, (k % 64) as u32);
        let words = &st.words[plane * st.slots + a..plane * st.slots + b];
        let ja = (a as isize + o.delta) as usize;
        let uj: [&[f64]; D] = std::array::from_fn(|d| &u[d][ja..ja + len]);
        let sj: [&[f64]; D] = std::array::from_fn(|d| &ir.shift[d][ja..ja + len]);
        let inv = &ir.inv_len[k * st.slots + a..k * st.slots + b];
        let w = &scale[k * st.slots + a..k * st.slots + b];
        let coef = bs.coef[k];
        // The LPS pair term's `g_i + g_j` (pd::lps), after the weight.
        let pair = bs
            .pair_factor
            .as_deref()
            .map(|p| (&p[a..b], &p[ja..ja + len]));
        for t in 0..len {
            let m = if (words[t] >> bit) & 1 != 0 {
                match pair {
                    Some((gi, gj)) => w[t] * (gi[t] + gj[t]),
                    None => w[t],
                }
            } else {
                0.0
            };
            let n: [f64; D] = std::array::from_fn(|d| (o.xi[d] + (sj[d][t] - si[d][t])) * inv[t]);
            let mut proj = 0.0;
            for d in 0..D {
                proj += n[d] * (uj[d][t] - ui[d][t]);
            }
            let f = m * coef * inv[t] * proj;
            for d in 0..D {
                out[d][t] += f * n[d];
            }
        }
    }
}

/// [`BondSystem::linear_run`] with `model.symmetric_sums`: each point adds the two
/// forces of an opposite pair `(k, −k)` first, then the pair sums in the order of
/// [`SweepPlan::pairs`], as the paired gather of the nonlinear forces does
/// (force/paired.rs): the bond forces of a point-symmetric field are point-symmetric to
/// the bit in the linear operator too. (A solve's reductions and the FEM sweep are not
/// paired, so a static or ADR solution need not be.) It is also a second summation
/// order of the same operator, with which tests/coupling.rs checks that a converged ADR
/// answer does not hang on round-off.
fn paired_runs<const D: usize>(
    bs: &BondSystem<D>,
    a: usize,
    ui: &[&[f64]; D],
    u: &[Vec<f64>; D],
    out: &mut [&mut [f64]; D],
) {
    let st = &bs.state;
    let slots = st.slots;
    let (scale, pair) = (bs.bond_scale.as_deref(), bs.pair_factor.as_deref());
    let force = |k: usize, t: usize| -> [f64; D] {
        let o = &bs.stencil.offsets[k];
        let i = a + t;
        let j = (i as isize + o.delta) as usize;
        let m = if (st.words[(k / 64) * slots + i] >> (k % 64)) & 1 != 0 {
            let g = scale.map_or(1.0, |s| s[k * slots + i]);
            pair.map_or(g, |p| g * (p[i] + p[j]))
        } else {
            0.0
        };
        let stiff = bs.coef[k] * bs.inv_len[k];
        let n: [f64; D] = std::array::from_fn(|d| o.xi[d] * bs.inv_len[k]);
        let mut proj = 0.0;
        for d in 0..D {
            proj += n[d] * (u[d][j] - ui[d][t]);
        }
        std::array::from_fn(|d| m * stiff * proj * n[d])
    };
    for (k, kb) in bs.plan.pairs() {
        for t in 0..ui[0].len() {
            let (fa, fb) = (force(k, t), force(kb, t));
            for d in 0..D {
                out[d][t] += fa[d] + fb[d];
            }
        }
    }
}

/// One offset over a run: `out[d][t] += g(t) stiff (n·(u_j − u_i)) n_d` for the intact
/// bonds (bit set in `words[t]`), in that order of multiplication. `g` is the bond's
/// calibration factor (1 without one: `1.0 · stiff` is exact, so both forms give the
/// bits of the loop they replace). Generic in `g`, so each form compiles to its own
/// branch-free loop.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn offset_run<const D: usize>(
    n: [f64; D],
    stiff: f64,
    bit: u32,
    words: &[u64],
    ui: &[&[f64]; D],
    uj: &[&[f64]; D],
    out: &mut [&mut [f64]; D],
    g: impl Fn(usize) -> f64,
) {
    for t in 0..words.len() {
        let m = if (words[t] >> bit) & 1 != 0 {
            g(t)
        } else {
            0.0
        };
        let mut proj = 0.0;
        for d in 0..D {
            proj += n[d] * (uj[d][t] - ui[d][t]);
        }
        for d in 0..D {
            out[d][t] += m * stiff * proj * n[d];
        }
    }
}
