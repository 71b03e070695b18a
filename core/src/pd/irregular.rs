//! Bonds between PD points off their cell centres (crate::lattice::Arrangement): the
//! per-bond geometry, and the moment correction that keeps a uniform strain free of
//! ghost forces.
//!
//! A perturbed point keeps its slot, so a bond is still "offset `k` of slot `i`"; what
//! changes is that its reference vector `ξ_ij = ξ_k + (p_j − p_i)` (`p`: the points'
//! offsets from their cell centres), its length, and its weight `g(|ξ_ij|) β(|ξ_ij|) ω_ij`
//! are per bond. The force loop gets them by sweeping `u + p` instead of `u` (then
//! `ξ_k + (u + p)_j − (u + p)_i` is the deformed bond) with a per-bond `1/|ξ_ij|` and
//! the weight in [`BondSystem::bond_scale`].
//!
//! **The correction** (docs/model.md §1.3). In a uniform strain `ε` a bond's stretch is
//! `n·ε·n`, so point `i` feels `c0 V² Σ_j w_ij (n·ε·n) n`: zero for every `ε` exactly when
//! the third moment `Σ_j w_ij n⊗n⊗n` vanishes. A regular family is point-symmetric and
//! has none; a perturbed one does, a ghost force. The weights `ω_ij` (one per bond, the
//! same at both ends, so Newton's third law holds) are the least change `Σ (ω − 1)²` that
//! makes, at every PD point whose family is complete, the third moment zero and the
//! fourth moment's trace `Σ_j w_ij |ξ_ij|` the continuum's (the expansion stiffness the
//! elastic constants ask for; the whole fourth moment is more than the ~12 bonds a point
//! owns at δ = 3Δ can match with positive weights). That is a sparse least-norm problem
//! `A δω = r`, solved as `A Aᵀ λ = r`, `δω = Aᵀ λ` by conjugate gradients preconditioned
//! by each point's own block plus a coarse level of aggregates (`Coarse`).

use super::BondSystem;
use crate::lattice::stencil::{bond_cutoff, volume_factor};
use crate::lattice::Grid;
use crate::material::Kernel;
use rayon::prelude::*;

/// The per-bond geometry of a perturbed arrangement.
#[derive(Clone, Debug)]
pub struct Irregular<const D: usize> {
    /// Per slot: the point's offset from its cell centre (m); zero for FEM nodes.
    pub shift: [Vec<f64>; D],
    /// Per bond, offset-major (entry `k · slots + i`): `1/|ξ_ij|` (1/m); 0 where the
    /// candidate offset is no bond.
    pub inv_len: Vec<f64>,
    /// Horizon δ (m).
    pub horizon: f64,
    /// Lattice spacing Δ (m).
    pub spacing: f64,
    /// The PD points whose family is complete (no absent slot within the bond cutoff),
    /// in slot order: the constrained points of the correction, and those the
    /// fracture-energy measures average over.
    pub complete: Vec<usize>,
    /// What the moment correction did, if it ran.
    pub correction: Option<MomentReport>,
    /// An LPS model's weighted volume of a complete family, `m₀` (m⁵ in 3D; with the
    /// thickness in 2D, as the points' volumes): the continuum's, which the moment
    /// correction gives every complete family. `None` for bond-based PD.
    pub weighted_volume: Option<f64>,
    /// An LPS model's dilatation weights per bond (offset-major, as `bond_scale`):
    /// `g β |ξ| Ω` (m) with Ω the dilatation's own correction; the pair term's weights
    /// are `bond_scale`. `None` for bond-based PD.
    pub dilatation_weight: Option<Vec<f64>>,
    /// What the dilatation's moment correction did, if it ran.
    pub dilatation_correction: Option<MomentReport>,
    /// `u + shift`, rebuilt before each sweep (scratch).
    pub(crate) shifted: [Vec<f64>; D],
}

/// What the moment correction found and did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MomentReport {
    /// PD points whose family is complete (the constrained ones).
    pub constrained: usize,
    /// Conjugate-gradient iterations.
    pub iterations: usize,
    /// Largest moment error left, relative to the fourth moment's size (–).
    pub residual: f64,
    /// Largest moment error before the correction, relative likewise (–).
    pub initial_residual: f64,
    /// Smallest and largest bond factor ω.
    pub weight_range: (f64, f64),
}

/// Largest relative moment error the correction accepts: at 1e-13 the ghost force of a
/// uniform strain is 1e-13 of a bond force, below what a direct solve resolves.
const MOMENT_TOLERANCE: f64 = 1e-13;

/// Conjugate-gradient iterations before the correction gives up (it takes 300–600 on
/// the examples; docs/validation.md).
const MAX_ITERATIONS: usize = 5000;

/// The constraints of the correction in compressed rows: per constrained point its
/// bonds ("entries"). An entry keeps its bond's direction, relative length and weight
/// `g β`, from which its moment row is made when needed (four doubles a bond in 2D and
/// five in 3D, where the rows themselves would take five and eleven).
pub(crate) struct Constraints {
    /// Rows per point.
    c: usize,
    /// Per point: its first entry; one more at the end.
    start: Vec<usize>,
    /// Per entry: its bond's index in the per-bond arrays (`k · slots + i` on the
    /// lattice, the neighbour-list position on a point set).
    pos: Vec<usize>,
    /// Per entry: the node (slot) it is a bond of; of a bond's two entries the one at
    /// the lower node sums first.
    owner: Vec<usize>,
    /// Per entry: `n` (D values), `|ξ|/δ`, `g β`.
    geom: Vec<f64>,
    /// Per entry: the opposite entry where the bond's other end is constrained too
    /// (`u32::MAX`: it is not).
    partner: Vec<u32>,
    /// The moments' components.
    rows: Rows,
    dim: usize,
}

impl Constraints {
    /// `weight` multiplies every bond's `scale` in its rows (1/δ for the LPS sets, whose
    /// `scale` carries `|ξ|`).
    fn build<const D: usize>(
        bs: &BondSystem<D>,
        set: MomentSet,
        pts: &[usize],
        (scale, weight): (&[f64], f64),
    ) -> Self {
        let slots = bs.state.slots;
        let horizon = bs.stencil.horizon;
        let per_point: Vec<(Vec<usize>, Vec<f64>)> = pts
            .par_iter()
            .map(|&i| {
                let (mut pos, mut geom) = (Vec::new(), Vec::new());
                for k in 0..bs.stencil.len() {
                    if !bs.state.intact(i, k) {
                        continue;
                    }
                    let inv = bs.inv_len_at(i, k);
                    let xi = bs.xi_at(i, k);
                    pos.push(k * slots + i);
                    geom.extend((0..D).map(|d| xi[d] * inv));
                    geom.push(1.0 / (inv * horizon));
                    geom.push(scale[k * slots + i] * weight);
                }
                (pos, geom)
            })
            .collect();
        let mut start = Vec::with_capacity(pts.len() + 1);
        let (mut pos, mut geom) = (Vec::new(), Vec::new());
        for (p, g) in per_point {
            start.push(pos.len());
            pos.extend(p);
            geom.extend(g);
        }
        start.push(pos.len());
        let owner: Vec<usize> = pos.iter().map(|&at| at % slots).collect();
        // A bond's other entry: among its other end's entries, which are in offset order.
        let mut point_at = vec![u32::MAX; slots];
        for (p, &i) in pts.iter().enumerate() {
            point_at[i] = p as u32;
        }
        let partner = pos
            .par_iter()
            .map(|&at| {
                let (k, i) = (at / slots, at % slots);
                let j = (i as isize + bs.stencil.offsets[k].delta) as usize;
                let theirs = bs.stencil.opposite(k) * slots + j;
                let q = point_at[j];
                if q == u32::MAX {
                    return u32::MAX;
                }
                let q = q as usize;
                pos[start[q]..start[q + 1]]
                    .binary_search(&theirs)
                    .map_or(u32::MAX, |e| (start[q] + e) as u32)
            })
            .collect();
        Self::from_parts(set, D, start, (pos, owner), geom, partner)
    }

    /// The constraints of a point set: per constrained point its entries (`start`),
    /// each entry's bond index and node (`pos`, `owner`), its `n, |ξ|/δ, weight`
    /// (`geom`, D + 2 values) and the entry of the same bond at its other end if that
    /// end is constrained too (`partner`, `u32::MAX` if not).
    pub(crate) fn from_parts(
        set: MomentSet,
        dim: usize,
        start: Vec<usize>,
        (pos, owner): (Vec<usize>, Vec<usize>),
        geom: Vec<f64>,
        partner: Vec<u32>,
    ) -> Self {
        let rows = Rows::new(set, dim);
        Self {
            c: rows.len(),
            start,
            pos,
            owner,
            geom,
            partner,
            rows,
            dim,
        }
    }

    /// Per entry: its bond index.
    pub(crate) fn bond_of(&self, e: usize) -> usize {
        self.pos[e]
    }

    /// Whether entry `e`'s bond has a constrained other end.
    pub(crate) fn has_partner(&self, e: usize) -> bool {
        self.partner[e] != u32::MAX
    }

    /// Number of entries.
    pub(crate) fn entries(&self) -> usize {
        self.pos.len()
    }

    /// Entry `e`'s moment row times its weight.
    #[inline]
    fn row(&self, e: usize, out: &mut [f64]) {
        let g = &self.geom[e * (self.dim + 2)..(e + 1) * (self.dim + 2)];
        self.rows.fill(&g[..self.dim], g[self.dim], out);
        let w = g[self.dim + 1];
        for v in out.iter_mut() {
            *v *= w;
        }
    }

    /// The other entry of entry `e`'s bond, and whether `e` is at the lower slot.
    #[inline]
    fn partner_of(&self, e: usize) -> Option<(usize, bool)> {
        let o = self.partner[e];
        (o != u32::MAX).then(|| {
            let o = o as usize;
            (o, self.owner[e] < self.owner[o])
        })
    }

    pub(crate) fn points(&self) -> usize {
        self.start.len() - 1
    }

    /// `y = A x`: per point, Σ over its entries of row · x.
    fn apply_a(&self, x: &[f64], y: &mut [f64]) {
        let c = self.c;
        y.par_chunks_mut(c).enumerate().for_each(|(p, yp)| {
            yp.fill(0.0);
            let mut row = vec![0.0; c];
            for e in self.start[p]..self.start[p + 1] {
                self.row(e, &mut row);
                for (a, r) in yp.iter_mut().zip(&row) {
                    *a += r * x[e];
                }
            }
        });
    }

    /// `x = Aᵀ λ`: per entry, its end's row · λ plus the other end's, the lower slot's
    /// term first, so that both entries of a bond hold the same bits.
    fn apply_at(&self, lam: &[f64], x: &mut [f64]) {
        let c = self.c;
        let mut t = vec![0.0; self.pos.len()];
        let chunks: Vec<&mut [f64]> = {
            let mut rest = &mut t[..];
            let mut out = Vec::with_capacity(self.points());
            for p in 0..self.points() {
                let (a, b) = rest.split_at_mut(self.start[p + 1] - self.start[p]);
                out.push(a);
                rest = b;
            }
            out
        };
        chunks.into_par_iter().enumerate().for_each(|(p, tp)| {
            let lp = &lam[p * c..p * c + c];
            let mut row = vec![0.0; c];
            for (o, e) in tp.iter_mut().zip(self.start[p]..self.start[p + 1]) {
                self.row(e, &mut row);
                *o = row.iter().zip(lp).map(|(r, l)| r * l).sum();
            }
        });
        x.par_iter_mut().enumerate().for_each(|(e, xe)| {
            *xe = match self.partner_of(e) {
                None => t[e],
                Some((o, true)) => t[e] + t[o],
                Some((o, false)) => t[o] + t[e],
            };
        });
    }

    /// Each point's own block `Σ row rowᵀ`, Cholesky-factored.
    fn block_factors(&self) -> Vec<Vec<f64>> {
        let c = self.c;
        (0..self.points())
            .into_par_iter()
            .map(|p| {
                let mut b = vec![0.0; c * c];
                let mut row = vec![0.0; c];
                for e in self.start[p]..self.start[p + 1] {
                    self.row(e, &mut row);
                    for a in 0..c {
                        for f in 0..c {
                            b[a * c + f] += row[a] * row[f];
                        }
                    }
                }
                cholesky(b, c)
            })
            .collect()
    }
}

/// The components of the third and fourth moments: the non-decreasing index tuples.
fn tuples(d: usize, order: usize) -> Vec<Vec<usize>> {
    let mut out = vec![vec![]];
    for _ in 0..order {
        out = out
            .into_iter()
            .flat_map(|t: Vec<usize>| {
                let from = t.last().copied().unwrap_or(0);
                (from..d).map(move |a| {
                    let mut u = t.clone();
                    u.push(a);
                    u
                })
            })
            .collect();
    }
    out
}

/// Which moments a correction fixes, and with which bond weight.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MomentSet {
    /// Bond-based PD, weight `g V_j`: the third moment zero, the fourth's trace the
    /// continuum's (docs/model.md §1.3).
    BondBased,
    /// The LPS pair term, weight `g |ξ| V_j` (its micromodulus is `∝ ω |ξ|`): the same
    /// moments as bond-based PD, so its pair force has no ghost force and its energy
    /// under a uniform expansion is the continuum's (docs/model.md §8).
    LpsPair,
    /// The LPS dilatation, weight `g |ξ| V_j`: the first moment zero (no dilatation
    /// force in a uniform strain) and the second, `Σ ω |ξ|² n⊗n V_j`, the continuum's
    /// isotropic `(m₀/D) I` (the weighted volume m₀, and θ of a uniform strain its
    /// trace).
    LpsDilatation,
}

/// The moment rows of one bond, each a product of the direction's components
/// (`n_a n_b n_c` for a third-moment tuple), times `|ξ|/δ` where the row says so; a
/// row of no components with `|ξ|/δ` is the fourth moment's trace.
struct Rows {
    rows: Vec<(Vec<usize>, bool)>,
}

impl Rows {
    fn new(set: MomentSet, d: usize) -> Self {
        let plain = |order| tuples(d, order).into_iter().map(|t| (t, false));
        let long = |order| tuples(d, order).into_iter().map(|t| (t, true));
        let rows = match set {
            MomentSet::BondBased | MomentSet::LpsPair => {
                plain(3).chain([(Vec::new(), true)]).collect()
            }
            MomentSet::LpsDilatation => plain(1).chain(long(2)).collect(),
        };
        Self { rows }
    }

    fn len(&self) -> usize {
        self.rows.len()
    }

    #[inline]
    fn fill(&self, n: &[f64], rel_len: f64, out: &mut [f64]) {
        for (o, (t, long)) in out.iter_mut().zip(&self.rows) {
            let p: f64 = t.iter().map(|&a| n[a]).product();
            *o = if *long { rel_len * p } else { p };
        }
    }
}

/// `∫₀^δ g(r) r^D dr / δ^(D+1)` for the kernel.
fn radial_moment(kernel: Kernel, d: usize) -> f64 {
    let p = d as f64 + 1.0;
    match kernel {
        Kernel::Constant => 1.0 / p,
        Kernel::LongRange => 1.0 / p - 1.0 / (p + 4.0),
    }
}

/// Surface of the unit sphere in `d` dimensions (2 points in 1D).
fn sphere(d: usize) -> f64 {
    match d {
        1 => 2.0,
        2 => 2.0 * std::f64::consts::PI,
        _ => 4.0 * std::f64::consts::PI,
    }
}

/// A candidate bond from a point offset by `pi` to one offset by `pj` along the lattice
/// offset `xi0`: its vector ξ (m), length (m) and weight β(|ξ|) g(|ξ|), 0 at or past the
/// cutoff. One arithmetic for the bonds and for the surface factors.
fn candidate<const D: usize>(
    xi0: &[f64; D],
    (pi, pj): ([f64; D], [f64; D]),
    kernel: Kernel,
    (horizon, spacing, cutoff): (f64, f64, f64),
) -> ([f64; D], f64, f64) {
    let xi: [f64; D] = std::array::from_fn(|d| xi0[d] + (pj[d] - pi[d]));
    let len = xi.iter().map(|x| x * x).sum::<f64>().sqrt();
    let w = if len < cutoff {
        volume_factor(len, horizon, spacing) * kernel.shape(len, horizon)
    } else {
        0.0
    };
    (xi, len, w)
}

impl<const D: usize> BondSystem<D> {
    /// Turns the regular bonds into those of points moved by `shift` (m, per slot) from
    /// their cell centres: per bond `1/|ξ_ij|` and weight `g β` (the offset's `coef`
    /// becomes `c0 V²`), and the candidate offsets that are too long for a bond
    /// ([`crate::lattice::Stencil::with_margin`]) lose their bits. With `lps` the
    /// weight is `g β |ξ_ij|` (m), the LPS's pair and dilatation weight alike
    /// (crate::pd::lps), and the system records the continuum's weighted volume. The
    /// bonds must be those of a candidate stencil and no pre-crack cut yet.
    pub fn make_irregular(
        &mut self,
        kernel: Kernel,
        (c0, volume, spacing): (f64, f64, f64),
        shift: [Vec<f64>; D],
        (present, lps): (&[bool], bool),
    ) {
        let slots = self.state.slots;
        let horizon = self.stencil.horizon;
        let kk = self.stencil.len();
        self.coef = vec![c0 * volume * volume; kk];
        let mut inv_len = vec![0.0; kk * slots];
        let mut scale = vec![0.0; kk * slots];
        let cutoff = bond_cutoff(horizon, spacing, kernel);
        for i in self.held_pd_slots().collect::<Vec<_>>() {
            for (k, o) in self.stencil.offsets.iter().enumerate() {
                if !self.state.intact(i, k) {
                    continue;
                }
                let j = (i as isize + o.delta) as usize;
                let p = |s: usize| std::array::from_fn(|d| shift[d][s]);
                let (_, len, w) =
                    candidate(&o.xi, (p(i), p(j)), kernel, (horizon, spacing, cutoff));
                if w > 0.0 {
                    inv_len[k * slots + i] = 1.0 / len;
                    scale[k * slots + i] = if lps { w * len } else { w };
                } else {
                    self.state.set(i, k, false);
                }
            }
        }
        self.bond_scale = Some(scale);
        self.irregular = Some(Irregular {
            shifted: std::array::from_fn(|_| Vec::new()),
            shift,
            inv_len,
            horizon,
            spacing,
            complete: Vec::new(),
            correction: None,
            dilatation_weight: None,
            dilatation_correction: None,
            weighted_volume: lps.then(|| {
                crate::material::state_based::continuum_weighted_volume(kernel, D, horizon) * volume
                    / spacing.powi(D as i32)
            }),
        });
        let complete = self.complete_points(kernel, present);
        if let Some(ir) = self.irregular.as_mut() {
            ir.complete = complete;
        }
    }

    /// The energy method's surface correction on perturbed points (docs/model.md §1.3),
    /// before the moment correction: each PD point's per-axis factor is
    /// `g_d(i) = W_d(whole family) / W_d(i)`, the strain energy density of the uniaxial
    /// strain along axis `d` with every candidate within the cutoff over that with the
    /// bonds the point has. A complete family gets exactly 1, so the correction touches
    /// the surface only and leaves the interior to the moment correction, which then
    /// starts from the surface-scaled weights. An absent partner is taken at its cell
    /// centre. Bonds get `G = [Σ_d (n_d / Ḡ_d)²]^(−½)` as on the lattice
    /// ([`BondSystem::surface_bond_factors`]), the same bits at both ends.
    pub fn correct_surface(&mut self, kernel: Kernel) {
        let slots = self.state.slots;
        let (horizon, spacing) = {
            let ir = self.irregular.as_ref().expect("an irregular system");
            (ir.horizon, ir.spacing)
        };
        let cutoff = bond_cutoff(horizon, spacing, kernel);
        let mut g = vec![[1.0; D]; slots];
        let scale = self
            .bond_scale
            .as_ref()
            .expect("an irregular system has bond weights");
        for i in self.held_pd_slots() {
            let (mut whole, mut have) = ([0.0f64; D], [0.0f64; D]);
            let own = self.shift_of(i);
            for (k, o) in self.stencil.offsets.iter().enumerate() {
                let j = (i as isize + o.delta) as usize;
                let ends = (own, self.shift_of(j));
                let (xi, len, w) = candidate(&o.xi, ends, kernel, (horizon, spacing, cutoff));
                if len >= cutoff {
                    continue;
                }
                let kept = if self.state.intact(i, k) {
                    scale[k * slots + i]
                } else {
                    0.0
                };
                for d in 0..D {
                    let n = xi[d] / len;
                    let e = n * n * n * n * len;
                    whole[d] += w * e;
                    have[d] += kept * e;
                }
            }
            g[i] = std::array::from_fn(|d| {
                if have[d] > 0.0 {
                    whole[d] / have[d]
                } else {
                    1.0
                }
            });
        }
        let factors = self.surface_bond_factors(&g);
        if let Some(scale) = self.bond_scale.as_mut() {
            for (w, f) in scale.iter_mut().zip(&factors) {
                *w *= f;
            }
        }
    }

    /// The reference bond vector ξ (m) of bond `k` of slot `i`.
    #[inline]
    pub fn xi_at(&self, i: usize, k: usize) -> [f64; D] {
        let o = &self.stencil.offsets[k];
        match &self.irregular {
            None => o.xi,
            Some(ir) => {
                let j = (i as isize + o.delta) as usize;
                std::array::from_fn(|d| o.xi[d] + (ir.shift[d][j] - ir.shift[d][i]))
            }
        }
    }

    /// `1/|ξ|` (1/m) of bond `k` of slot `i`.
    #[inline]
    pub fn inv_len_at(&self, i: usize, k: usize) -> f64 {
        match &self.irregular {
            None => self.inv_len[k],
            Some(ir) => ir.inv_len[k * self.state.slots + i],
        }
    }

    /// `|ξ|` (m) of bond `k` of slot `i` (0 for a perturbed candidate that is no bond).
    #[inline]
    pub fn length_at(&self, i: usize, k: usize) -> f64 {
        match &self.irregular {
            None => self.stencil.offsets[k].length,
            Some(ir) => {
                let v = ir.inv_len[k * self.state.slots + i];
                if v > 0.0 {
                    1.0 / v
                } else {
                    0.0
                }
            }
        }
    }

    /// The partial-volume factor β of bond `k` of slot `i`.
    #[inline]
    pub fn volume_factor_at(&self, i: usize, k: usize) -> f64 {
        match &self.irregular {
            None => self.stencil.offsets[k].volume_factor,
            Some(ir) => {
                let v = ir.inv_len[k * self.state.slots + i];
                if v > 0.0 {
                    volume_factor(1.0 / v, ir.horizon, ir.spacing)
                } else {
                    0.0
                }
            }
        }
    }

    /// A slot's offset from its cell centre (m): zero on the regular lattice.
    #[inline]
    pub fn shift_of(&self, i: usize) -> [f64; D] {
        match &self.irregular {
            None => [0.0; D],
            Some(ir) => std::array::from_fn(|d| ir.shift[d][i]),
        }
    }

    /// The PD points whose family is complete: no absent slot within the bond cutoff
    /// of the point's true position. Only these can be made free of ghost forces; a
    /// point near a free surface has the surface effect of any PD model.
    fn complete_points(&self, kernel: Kernel, present: &[bool]) -> Vec<usize> {
        let ir = self.irregular.as_ref().expect("an irregular system");
        let cutoff = bond_cutoff(ir.horizon, ir.spacing, kernel);
        self.held_pd_slots()
            .filter(|&i| {
                self.stencil.offsets.iter().all(|o| {
                    let j = (i as isize + o.delta) as usize;
                    present[j] || {
                        let r2: f64 = (0..D).map(|d| (o.xi[d] - ir.shift[d][i]).powi(2)).sum();
                        r2.sqrt() >= cutoff
                    }
                })
            })
            .collect()
    }

    /// Adjusts the bond weights so that every PD point with a complete family has no
    /// third moment and the continuum's expansion stiffness (see the module's
    /// documentation); with [`MomentSet::LpsPair`] the same for the LPS pair term, and
    /// with [`MomentSet::LpsDilatation`] the dilatation's moments, into
    /// [`Irregular::dilatation_weight`] from the bonds' weights as they are (call it
    /// first). The LPS sets need the weights of [`Self::make_irregular`]'s `lps`, which
    /// carry `|ξ|`. `grid` gives the aggregates of the coarse level.
    /// Returns what it did, or why it could not: a
    /// weight that would turn negative (a perturbation too large for the horizon).
    pub fn correct_moments(
        &mut self,
        kernel: Kernel,
        grid: &Grid<D>,
        set: MomentSet,
    ) -> Result<MomentReport, String> {
        let pts = self
            .irregular
            .as_ref()
            .map_or_else(Vec::new, |ir| ir.complete.clone());
        let (horizon, spacing) = {
            let ir = self.irregular.as_ref().expect("an irregular system");
            (ir.horizon, ir.spacing)
        };
        let measure = spacing.powi(D as i32);
        let (target, weight) = match set {
            MomentSet::BondBased => (moment_target(kernel, D, horizon, measure), 1.0),
            _ => (
                lps_moment_target(set, kernel, D, horizon, measure),
                1.0 / horizon,
            ),
        };
        let dilatation = set == MomentSet::LpsDilatation;
        let mut scale = if dilatation {
            self.bond_scale.clone()
        } else {
            self.bond_scale.take()
        }
        .expect("an irregular system has bond weights");
        let system = Constraints::build(self, set, &pts, (&scale, weight));
        let coarse = match set {
            MomentSet::BondBased => Coarse::build(&system, grid_aggregates(&pts, grid, None)),
            MomentSet::LpsPair => Coarse::build(&system, grid_aggregates(&pts, grid, None)),
            // The dilatation's first-moment rows have every smooth field near their null
            // space (Coarse::with_basis): smaller aggregates with linear modes, as on
            // meshes.
            MomentSet::LpsDilatation => {
                let h = match D {
                    1 => 16,
                    2 => 3,
                    _ => 6,
                };
                let aggregates = grid_aggregates(&pts, grid, Some(h));
                let basis = pts
                    .iter()
                    .flat_map(|&i| {
                        let m = grid.multi_index(i);
                        std::iter::once(1.0)
                            .chain((0..D).map(move |d| ((m[d] % h) as f64 + 0.5) / h as f64 - 0.5))
                    })
                    .collect();
                Coarse::with_basis(&system, aggregates, (D + 1, basis))
            }
        };
        let solved = solve_weights(&system, &target, &coarse);
        let (x, iterations, residual, initial_residual) = (
            solved.x,
            solved.iterations,
            solved.residual,
            solved.initial_residual,
        );
        // Both ends of a bond take its factor: a constrained end from its own entry
        // (the two entries hold the same bits), an unconstrained PD end from the other's.
        let mut weight_range = (1.0f64, 1.0f64);
        let slots = self.state.slots;
        for (e, &at) in system.pos.iter().enumerate() {
            let w = 1.0 + x[e];
            weight_range = (weight_range.0.min(w), weight_range.1.max(w));
            scale[at] *= w;
            if system.partner[e] == u32::MAX {
                let (k, i) = (at / slots, at % slots);
                let j = (i as isize + self.stencil.offsets[k].delta) as usize;
                let kb = self.stencil.opposite(k);
                if self.plan.pd[j] != 0 && self.state.intact(j, kb) {
                    scale[kb * slots + j] *= w;
                }
            }
        }
        let report = MomentReport {
            constrained: pts.len(),
            iterations,
            residual,
            initial_residual,
            weight_range,
        };
        if dilatation {
            if let Some(ir) = self.irregular.as_mut() {
                ir.dilatation_weight = Some(scale);
                ir.dilatation_correction = Some(report);
            }
        } else {
            self.bond_scale = Some(scale);
            if let Some(ir) = self.irregular.as_mut() {
                ir.correction = Some(report);
            }
        }
        // A dilatation weight may be negative: the dilatation energy `(B/2) θ² V` is a
        // square whatever the weights, so no bond pushes; a pair or bond-based weight
        // may not.
        if weight_range.0 <= 0.0 && !dilatation {
            return Err(format!(
                "the moment correction needs a bond weight of {:.3}, which would make that bond push: the points are perturbed too far for this horizon",
                weight_range.0
            ));
        }
        if residual > 1e3 * MOMENT_TOLERANCE {
            return Err(format!(
                "the moment correction stopped at a relative moment error of {residual:.2e} after {iterations} iterations"
            ));
        }
        Ok(report)
    }

    /// The largest ghost force of a uniform strain: `max_i |Σ_j w_ij (n·ε·n) n|` over the
    /// constrained points, relative to `max |w_ij (n·ε·n)|` (the largest single bond's).
    /// For the tests and `pdfem check`: zero to round-off after [`Self::correct_moments`].
    pub fn ghost_force(&self, strain: [[f64; D]; D]) -> f64 {
        let pts = self
            .irregular
            .as_ref()
            .map_or_else(Vec::new, |ir| ir.complete.clone());
        let (mut worst, mut bond) = (0.0f64, 0.0f64);
        for i in pts {
            let mut f = [0.0; D];
            for k in 0..self.stencil.len() {
                if !self.state.intact(i, k) {
                    continue;
                }
                let inv = self.inv_len_at(i, k);
                let xi = self.xi_at(i, k);
                let n: [f64; D] = std::array::from_fn(|d| xi[d] * inv);
                let s: f64 = (0..D)
                    .map(|a| (0..D).map(|b| n[a] * strain[a][b] * n[b]).sum::<f64>())
                    .sum();
                let t = self.coef_at(i, k) * s;
                bond = bond.max(t.abs());
                for d in 0..D {
                    f[d] += t * n[d];
                }
            }
            worst = worst.max(f.iter().map(|v| v * v).sum::<f64>().sqrt());
        }
        if bond > 0.0 {
            worst / bond
        } else {
            0.0
        }
    }
}

/// The coarse level of the preconditioner: per aggregate of `H^D` cells and per
/// component, the constraints' sum; its operator `Pᵀ A Aᵀ P` is banded in the
/// aggregates' lattice order and factored by band Cholesky.
/// The moment targets of one constrained point: no third moment, and the fourth's
/// trace the continuum's, `(1/V) ∫ g r dξ` over δ as in the rows, for a point
/// volume `measure` (m^D: Δ^D on the lattice).
pub(crate) fn moment_target(kernel: Kernel, d: usize, horizon: f64, measure: f64) -> Vec<f64> {
    // The fourth moment's trace, (1/Δ^D) ∫ g r/δ dξ = δ^D R |S| / Δ^D, as the trace of
    // the isotropic fourth moment δ^(D+1) R |S| / (D (D+2)) (δδ + δδ + δδ) / Δ^D over δ
    // (so computed, to keep the bits of the full fourth moment's form).
    let iso = horizon.powi(d as i32 + 1) * radial_moment(kernel, d) * sphere(d)
        / (d * (d + 2)) as f64
        / measure
        / horizon;
    let trace = iso * (d * (d + 2)) as f64;
    targets(MomentSet::BondBased, d, trace)
}

/// The LPS's moment targets ([`MomentSet::LpsPair`], [`MomentSet::LpsDilatation`]) of
/// one constrained point, for rows weighted `g (|ξ|/δ) V_j / measure`: the trace
/// `(1/measure) ∫ g (r/δ)² dξ = m₀ / (δ² measure)` (m₀ the continuum's weighted volume
/// per the measure's thickness, as `measure`: m^D), the second moment a D-th of it on
/// its diagonal, the odd moments zero.
pub(crate) fn lps_moment_target(
    set: MomentSet,
    kernel: Kernel,
    d: usize,
    horizon: f64,
    measure: f64,
) -> Vec<f64> {
    let m0 = crate::material::state_based::continuum_weighted_volume(kernel, d, horizon);
    targets(set, d, m0 / (horizon * horizon * measure))
}

/// Per row of `set`: zero for odd moments, `trace` for the trace row, `trace / D` on the
/// second moment's diagonal.
fn targets(set: MomentSet, d: usize, trace: f64) -> Vec<f64> {
    Rows::new(set, d)
        .rows
        .iter()
        .map(|(t, _)| match t.len() {
            0 => trace,
            2 if t[0] == t[1] => trace / d as f64,
            _ => 0.0,
        })
        .collect()
}

/// The least-norm weight changes of a correction and how the solve went.
pub(crate) struct SolvedWeights {
    /// Per entry: ω − 1 (both entries of a bond hold the same bits).
    pub x: Vec<f64>,
    /// Conjugate-gradient iterations.
    pub iterations: usize,
    /// Largest moment error left and before, relative to the targets' size.
    pub residual: f64,
    /// See `residual`.
    pub initial_residual: f64,
}

/// Solves `A Aᵀ λ = target − A 1` by preconditioned conjugate gradients and returns
/// `Aᵀ λ`, the weights' change.
pub(crate) fn solve_weights(
    system: &Constraints,
    target: &[f64],
    coarse: &Coarse,
) -> SolvedWeights {
    let c = system.c;
    let npts = system.points();
    // The residual of the uncorrected weights (ω = 1).
    let mut m = vec![0.0; npts * c];
    system.apply_a(&vec![1.0; system.pos.len()], &mut m);
    let mut r: Vec<f64> = m
        .iter()
        .enumerate()
        .map(|(e, v)| target[e % c] - v)
        .collect();
    let size = target.iter().fold(0.0f64, |a, b| a.max(b.abs()));
    let norm = |v: &[f64]| v.iter().fold(0.0f64, |a, b| a.max(b.abs())) / size;
    let initial_residual = norm(&r);
    let factors = system.block_factors();
    // Two levels, added: each point's own block, and the aggregates' constant
    // modes, which carry a residual across the body (the constraints' near-null
    // space: a third moment summed over a region is a flux through its boundary,
    // so a correction has to travel, and one level alone needs O(side) iterations).
    let precondition = |r: &[f64], z: &mut [f64]| {
        z.par_chunks_mut(c)
            .zip(r.par_chunks(c))
            .zip(&factors)
            .for_each(|((z, r), l)| {
                z.copy_from_slice(r);
                cholesky_solve(l, c, z);
            });
        coarse.add_correction(r, z);
    };
    let dot = |a: &[f64], b: &[f64]| crate::numeric::dot(a, b);
    let mut lam = vec![0.0; npts * c];
    let mut z = vec![0.0; npts * c];
    precondition(&r, &mut z);
    let mut p = z.clone();
    let mut rz = dot(&r, &z);
    let mut x = vec![0.0; system.pos.len()];
    let mut q = vec![0.0; npts * c];
    let mut iterations = 0;
    let mut residual = initial_residual;
    while residual > MOMENT_TOLERANCE && iterations < MAX_ITERATIONS {
        system.apply_at(&p, &mut x);
        system.apply_a(&x, &mut q);
        let pq = dot(&p, &q);
        if !(pq > 0.0) {
            break;
        }
        let alpha = rz / pq;
        lam.iter_mut().zip(&p).for_each(|(l, p)| *l += alpha * p);
        r.iter_mut().zip(&q).for_each(|(r, q)| *r -= alpha * q);
        residual = norm(&r);
        iterations += 1;
        precondition(&r, &mut z);
        let rz_new = dot(&r, &z);
        let beta = rz_new / rz;
        rz = rz_new;
        p.iter_mut().zip(&z).for_each(|(p, z)| *p = z + beta * *p);
    }
    system.apply_at(&lam, &mut x);
    SolvedWeights {
        x,
        iterations,
        residual,
        initial_residual,
    }
}

/// The lattice's aggregates for the coarse level: blocks of H × H (× H) cells (`h`,
/// or the default).
fn grid_aggregates<const D: usize>(
    pts: &[usize],
    grid: &Grid<D>,
    h: Option<usize>,
) -> (Vec<usize>, Vec<usize>) {
    // Aggregates of about 64 points (2D) or 216 (3D): the coarse band stays small
    // enough to factor in a fraction of the fine iterations' time.
    let h = h.unwrap_or(match D {
        1 => 16,
        2 => 8,
        _ => 6,
    });
    let dims: [usize; D] = std::array::from_fn(|d| grid.dims[d].div_ceil(h));
    let agg: Vec<usize> = pts
        .iter()
        .map(|&i| {
            let m = grid.multi_index(i);
            let mut g = 0;
            for d in (0..D).rev() {
                g = g * dims[d] + m[d] / h;
            }
            g
        })
        .collect();
    (agg, dims.to_vec())
}

/// The coarse level of the correction's preconditioner: each aggregate's constant
/// modes, factored by band Cholesky.
pub(crate) struct Coarse {
    c: usize,
    /// Per constrained point: its aggregate.
    agg: Vec<usize>,
    /// Modes per aggregate and component, and per constrained point their values
    /// (`nb` each): the constant alone, or also the coordinates.
    nb: usize,
    basis: Vec<f64>,
    /// Unknowns (aggregates × c) and half-bandwidth.
    n: usize,
    band: usize,
    /// The band Cholesky factor, row `i` holding columns `i − band ..= i`.
    l: Vec<f64>,
}

impl Coarse {
    /// The level over aggregates `agg` (per constrained point) numbered along a box
    /// of `dims` aggregates, neighbours differing by at most one along each axis, with
    /// each aggregate's constant modes.
    pub(crate) fn build(sys: &Constraints, aggregates: (Vec<usize>, Vec<usize>)) -> Self {
        let points = aggregates.0.len();
        Self::with_basis(sys, aggregates, (1, vec![1.0; points]))
    }

    /// [`Self::build`] with `nb` modes per aggregate and component, whose values at the
    /// constrained points are `basis` (`nb` per point, the first the constant 1). Linear
    /// modes (the point's coordinates about its aggregate's centre) carry what constant
    /// ones cannot: a first moment's multiplier that grows linearly across a region
    /// against a constant second-moment one cancels on every interior bond (a discrete
    /// divergence theorem), a near-null mode of the LPS dilatation's constraints.
    pub(crate) fn with_basis(
        sys: &Constraints,
        (agg, dims): (Vec<usize>, Vec<usize>),
        (nb, mut basis): (usize, Vec<f64>),
    ) -> Self {
        if nb > 1 {
            orthonormalise(&agg, nb, &mut basis);
        }
        let c = sys.c * nb;
        let aggs: usize = dims.iter().product();
        let n = aggs * c;
        // Neighbouring aggregates differ by at most one along each axis.
        let reach: usize = (0..dims.len())
            .map(|d| dims[..d].iter().product::<usize>())
            .sum();
        let band = (reach + 1) * c;
        let w = band + 1;
        let mut a = vec![0.0; n * w];
        let mut add = |i: usize, j: usize, v: f64| {
            let (i, j) = if i >= j { (i, j) } else { (j, i) };
            a[i * w + (j + band - i)] += v;
        };
        // Σ over bonds of v vᵀ, v = the bond's column of Aᵀ P (both ends' rows on their
        // aggregates); each bond once, at its lower end or its only constrained one.
        let mut point_of = vec![0u32; sys.pos.len()];
        for p in 0..sys.points() {
            point_of[sys.start[p]..sys.start[p + 1]].fill(p as u32);
        }
        let cf = sys.c;
        let (mut row_e, mut row_o) = (vec![0.0; cf], vec![0.0; cf]);
        // The coarse unknowns a fine row of point p touches: per component r and mode k,
        // (aggregate · c + r · nb + k, row_r φ_k(p)).
        let spread = |p: usize, row: &[f64], v: &mut Vec<(usize, f64)>| {
            let phi = &basis[p * nb..(p + 1) * nb];
            for r in 0..cf {
                for (k, f) in phi.iter().enumerate() {
                    let at = agg[p] * c + r * nb + k;
                    let add = row[r] * f;
                    match v.iter_mut().find(|x| x.0 == at) {
                        Some(x) => x.1 += add,
                        None => v.push((at, add)),
                    }
                }
            }
        };
        let mut v: Vec<(usize, f64)> = Vec::new();
        for e in 0..sys.pos.len() {
            sys.row(e, &mut row_e);
            let other = match sys.partner_of(e) {
                Some((_, false)) => continue,
                Some((o, true)) => {
                    sys.row(o, &mut row_o);
                    Some(point_of[o] as usize)
                }
                None => None,
            };
            v.clear();
            spread(point_of[e] as usize, &row_e, &mut v);
            if let Some(q) = other {
                spread(q, &row_o, &mut v);
            }
            for &(i, vi) in &v {
                for &(j, vj) in &v {
                    if j <= i {
                        add(i, j, vi * vj);
                    }
                }
            }
        }
        // Aggregates without constrained points (and any mode no bond reaches) get a
        // unit diagonal: they are never read, and the factor stays defined.
        let diag_max = (0..n).map(|i| a[i * w + band]).fold(0.0f64, f64::max);
        for i in 0..n {
            let d = &mut a[i * w + band];
            *d = if *d > 1e-14 * diag_max {
                *d * (1.0 + 1e-12)
            } else {
                diag_max.max(1.0)
            };
        }
        // Band Cholesky, in place.
        for i in 0..n {
            let j0 = i.saturating_sub(band);
            for j in j0..=i {
                let k0 = j0.max(j.saturating_sub(band));
                let mut s = a[i * w + (j + band - i)];
                for k in k0..j {
                    s -= a[i * w + (k + band - i)] * a[j * w + (k + band - j)];
                }
                if j == i {
                    a[i * w + band] = s.max(f64::MIN_POSITIVE).sqrt();
                } else {
                    a[i * w + (j + band - i)] = s / a[j * w + band];
                }
            }
        }
        Self {
            c,
            agg,
            nb,
            basis,
            n,
            band,
            l: a,
        }
    }

    /// `z += P A_c⁻¹ Pᵀ r`.
    fn add_correction(&self, r: &[f64], z: &mut [f64]) {
        let (c, band, w, nb) = (self.c, self.band, self.band + 1, self.nb);
        let cf = c / nb;
        let mut y = vec![0.0; self.n];
        for (p, &g) in self.agg.iter().enumerate() {
            let phi = &self.basis[p * nb..(p + 1) * nb];
            for k in 0..cf {
                for (m, f) in phi.iter().enumerate() {
                    y[g * c + k * nb + m] += r[p * cf + k] * f;
                }
            }
        }
        for i in 0..self.n {
            let j0 = i.saturating_sub(band);
            let mut s = y[i];
            for j in j0..i {
                s -= self.l[i * w + (j + band - i)] * y[j];
            }
            y[i] = s / self.l[i * w + band];
        }
        for i in (0..self.n).rev() {
            let mut s = y[i];
            for j in i + 1..(i + band + 1).min(self.n) {
                s -= self.l[j * w + (i + band - j)] * y[j];
            }
            y[i] = s / self.l[i * w + band];
        }
        for (p, &g) in self.agg.iter().enumerate() {
            let phi = &self.basis[p * nb..(p + 1) * nb];
            for k in 0..cf {
                let mut add = 0.0;
                for (m, f) in phi.iter().enumerate() {
                    add += y[g * c + k * nb + m] * f;
                }
                z[p * cf + k] += add;
            }
        }
    }
}

/// Makes each aggregate's `nb` modes orthonormal over its points (modified Gram–Schmidt,
/// in mode order); a mode that depends on the earlier ones there (an aggregate of one
/// point, or of points on a line) becomes zero, so that the coarse matrix stays
/// nonsingular (its zero rows get a unit diagonal).
fn orthonormalise(agg: &[usize], nb: usize, basis: &mut [f64]) {
    let mut members: std::collections::BTreeMap<usize, Vec<usize>> = Default::default();
    for (p, &g) in agg.iter().enumerate() {
        members.entry(g).or_default().push(p);
    }
    for pts in members.values() {
        for k in 0..nb {
            let size: f64 = pts.iter().map(|&p| basis[p * nb + k].powi(2)).sum::<f64>();
            for m in 0..k {
                let dot: f64 = pts
                    .iter()
                    .map(|&p| basis[p * nb + k] * basis[p * nb + m])
                    .sum();
                for &p in pts {
                    basis[p * nb + k] -= dot * basis[p * nb + m];
                }
            }
            let norm = pts
                .iter()
                .map(|&p| basis[p * nb + k].powi(2))
                .sum::<f64>()
                .sqrt();
            let keep = norm > 1e-6 * size.sqrt();
            for &p in pts {
                basis[p * nb + k] = if keep { basis[p * nb + k] / norm } else { 0.0 };
            }
        }
    }
}

/// Cholesky factor (lower, row-major `c × c`) of the SPD matrix `a`; a block that is
/// singular (a point with too few bonds to fix all its moments) is regularised by a
/// millionth of its mean diagonal.
fn cholesky(mut a: Vec<f64>, c: usize) -> Vec<f64> {
    let tr = (0..c).map(|i| a[i * c + i]).sum::<f64>() / c as f64;
    for i in 0..c {
        a[i * c + i] += 1e-12 * tr;
    }
    let orig = a.clone();
    for attempt in 0..2 {
        if attempt == 1 {
            a = orig.clone();
            for i in 0..c {
                a[i * c + i] += 1e-6 * tr;
            }
        }
        let mut ok = true;
        for j in 0..c {
            let mut d = a[j * c + j];
            for k in 0..j {
                d -= a[j * c + k] * a[j * c + k];
            }
            if !(d > 0.0) {
                ok = false;
                break;
            }
            let d = d.sqrt();
            a[j * c + j] = d;
            for i in j + 1..c {
                let mut s = a[i * c + j];
                for k in 0..j {
                    s -= a[i * c + k] * a[j * c + k];
                }
                a[i * c + j] = s / d;
            }
        }
        if ok {
            return a;
        }
    }
    // No factor: the identity scaled to the block's size (plain Jacobi).
    let mut id = vec![0.0; c * c];
    for i in 0..c {
        id[i * c + i] = tr.max(f64::MIN_POSITIVE).sqrt();
    }
    id
}

/// Solves `L Lᵀ z = z` in place.
fn cholesky_solve(l: &[f64], c: usize, z: &mut [f64]) {
    for i in 0..c {
        let mut s = z[i];
        for k in 0..i {
            s -= l[i * c + k] * z[k];
        }
        z[i] = s / l[i * c + i];
    }
    for i in (0..c).rev() {
        let mut s = z[i];
        for k in i + 1..c {
            s -= l[k * c + i] * z[k];
        }
        z[i] = s / l[i * c + i];
    }
}
