//! The paired gather: each node sums its bonds in opposite pairs, so that a
//! point-symmetric problem stays symmetric to the bit (model.symmetric_sums).

use super::*;

/// What the paired gather ([`BondSystem::set_forces_paired`]) reads, for one row at a
/// time.
struct PairedRows<'a, const D: usize> {
    runs: &'a [Vec<(usize, usize)>],
    pairs: &'a [(usize, usize)],
    offsets: &'a [crate::lattice::Offset<D>],
    coef: &'a [f64],
    inv_len: &'a [f64],
    s_crit: &'a [f64],
    u: &'a [Vec<f64>; D],
    row_len: usize,
    /// Zero the row's forces first (false: the caller has).
    clear: bool,
}

impl<const D: usize> PairedRows<'_, D> {
    /// Row `r`'s forces into `fr` and breaks into `wr` (the row's slices); returns the
    /// (node, offset) bonds broken. `factors(k, i, j)` gives bond k's factor g and LPS
    /// dilatation term at (i, j).
    #[inline(always)]
    fn row(
        &self,
        r: usize,
        fr: &mut [&mut [f64]],
        wr: &mut [&mut [u64]],
        factors: impl Fn(usize, usize, usize) -> (f64, f64),
    ) -> u64 {
        let (u, offsets, coef, inv_len, s_crit) =
            (self.u, self.offsets, self.coef, self.inv_len, self.s_crit);
        if self.clear {
            for plane in fr.iter_mut() {
                plane.fill(0.0);
            }
        }
        let base = r * self.row_len;
        let mut broken = 0;
        for &(a, b) in &self.runs[r] {
            for &(k, kb) in self.pairs {
                let (oa, ob) = (&offsets[k], &offsets[kb]);
                for i in a..b {
                    let li = i - base;
                    let bond = |o: &crate::lattice::Offset<D>, kk: usize, w: u64| {
                        let j = (i as isize + o.delta) as usize;
                        let e: [f64; D] = std::array::from_fn(|d| o.xi[d] + (u[d][j] - u[d][i]));
                        let r2: f64 = e.iter().map(|x| x * x).sum();
                        let rr = r2.sqrt();
                        let s = rr * inv_len[kk] - 1.0;
                        let alive = (w >> (kk % 64)) & 1 == 1;
                        let breaks = alive && s > s_crit[i].max(s_crit[j]);
                        let (g, dil) = factors(kk, i, j);
                        let c = if alive && !breaks {
                            (coef[kk] * g * s + dil) / rr
                        } else {
                            0.0
                        };
                        (e, c, breaks)
                    };
                    let (ea, ca, ba) = bond(oa, k, wr[k / 64][li]);
                    let (eb, cb, bb) = bond(ob, kb, wr[kb / 64][li]);
                    wr[k / 64][li] &= !((ba as u64) << (k % 64));
                    wr[kb / 64][li] &= !((bb as u64) << (kb % 64));
                    broken += ba as u64 + bb as u64;
                    for d in 0..D {
                        fr[d][li] += ca * ea[d] + cb * eb[d];
                    }
                }
            }
        }
        broken
    }
}

impl<const D: usize> BondSystem<D> {
    /// The same forces as [`BondSystem::set_forces`], summed so that the 180° rotation
    /// of the lattice about its centre maps the result onto itself bit for bit.
    ///
    /// Floating-point addition is commutative but not associative. The scatter loop
    /// adds a node's bonds in lattice order, so a node and its mirror image add the same
    /// bond forces in opposite orders and round differently; in a fracture run that
    /// branches, such last-bit differences grow until the two crack tips of a symmetric
    /// problem take visibly different paths (6 mm in the DLSP at α = 0° and 45°,
    /// docs/validation.md). Here every node gathers its bonds in opposite pairs
    /// `(k, −k)`: it adds the two forces of a pair first (`a + b` at a node is `−(b + a)`
    /// at its mirror, exactly) and then the pair sums in one fixed order of `k`, so the
    /// mirror node's force is the exact negative. Each bond is evaluated from both
    /// ends (half the speed of the scatter loop), and with the surface correction the
    /// per-bond factors are not symmetric to the bit, so neither is the result.
    pub fn set_forces_paired(
        &mut self,
        u: &[Vec<f64>; D],
        f: &mut [Vec<f64>; D],
        lps: Option<(&[f64], &[f64])>,
    ) -> u64 {
        self.paired(u, f, lps, true)
    }

    pub(super) fn paired(
        &mut self,
        u: &[Vec<f64>; D],
        f: &mut [Vec<f64>; D],
        lps: Option<(&[f64], &[f64])>,
        clear: bool,
    ) -> u64 {
        let row_len = self.row_len;
        let slots = self.state.slots;
        let plan = &self.plan;
        let pairs = plan.pairs();
        let mut fp: Vec<&mut [f64]> = f.iter_mut().map(|v| v.as_mut_slice()).collect();
        let f_rows = row_slices(&mut fp, row_len);
        let mut wp: Vec<&mut [u64]> = self.state.words.chunks_mut(slots).collect();
        let w_rows = row_slices(&mut wp, row_len);
        let (runs, offsets, coef, inv_len, s_crit) = (
            &self.runs,
            &self.stencil.offsets,
            &self.coef,
            &self.inv_len,
            &self.s_crit,
        );
        let scale = self.bond_scale.as_deref();
        let pair = self.pair_factor.as_deref();
        // A distributed run gathers its own rows only (every node sums its own bonds).
        let own = self.window.map_or(0..slots, |w| {
            (w.first_slab * plan.slab).min(slots)..(w.end_slab * plan.slab).min(slots)
        });
        // The bond factor g and the LPS dilatation term of bond kk at (i, j). Without
        // scale, pair factor or LPS they are the constants (1, 0), and the row loop is
        // compiled again for them: `x·1` folds away and the branch-free loop vectorises,
        // with the same arithmetic, so the same bits.
        let factors = |kk: usize, i: usize, j: usize| -> (f64, f64) {
            let g = scale.map_or(1.0, |sc| sc[kk * slots + i]);
            let g = pair.map_or(g, |p| g * (p[i] + p[j]));
            let dil = lps.map_or(0.0, |(q, fc)| {
                scale.map_or(1.0, |sc| sc[kk * slots + i]) * fc[kk] * (q[i] + q[j])
            });
            (g, dil)
        };
        let plain = scale.is_none() && pair.is_none() && lps.is_none();
        let rows = PairedRows {
            runs,
            pairs: &pairs,
            offsets,
            coef,
            inv_len,
            s_crit,
            u,
            row_len,
            clear,
        };
        f_rows
            .into_par_iter()
            .zip(w_rows.into_par_iter())
            .enumerate()
            .filter(|(r, _)| own.contains(&(r * row_len)))
            .map(|(r, (mut fr, mut wr))| {
                if plain {
                    rows.row(r, &mut fr, &mut wr, |_, _, _| (1.0, 0.0))
                } else {
                    rows.row(r, &mut fr, &mut wr, factors)
                }
            })
            .sum()
    }
}
