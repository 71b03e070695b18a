//! Bond storage: one bit per (node, stencil offset), in word planes.
//!
//! Plane `w` holds bit `k − 64w` of every node's bonds for offsets `64w ≤ k < 64w+64`;
//! a plane is one `u64` per slot in lattice order, so the force loop reads a node's
//! bond word with the same stride as its displacement. A node whose bit `k` is set
//! has an intact bond to slot `i + delta[k]`; absent neighbours, broken bonds and
//! non-PD nodes have the bit clear.

use crate::geometry::PreCrack;
use crate::lattice::{Grid, Stencil};
use crate::numeric::simd::Isa;
use rayon::prelude::*;

/// A bond that can break: its slot, its offset, and the load factor at which it
/// reaches its critical stretch ([`BondSystem::critical_factors`]).
pub type CriticalBond = (usize, usize, f64);

/// Bond bits of every slot.
#[derive(Clone, Debug, PartialEq)]
pub struct BondState {
    /// Number of slots.
    pub slots: usize,
    /// Word planes, `planes × slots` words.
    pub words: Vec<u64>,
    /// Number of word planes.
    pub planes: usize,
}

impl BondState {
    /// All bonds broken (every bit clear).
    pub fn empty(slots: usize, offsets: usize) -> Self {
        let planes = offsets.div_ceil(64).max(1);
        Self {
            slots,
            words: vec![0; planes * slots],
            planes,
        }
    }

    /// A copy of the words of the slots in `runs` only, the rest all broken and never
    /// written: a part's reference state, which takes the part's memory, not the
    /// lattice's.
    pub fn copy_of(&self, runs: &[std::ops::Range<usize>]) -> Self {
        let mut c = Self {
            slots: self.slots,
            words: vec![0; self.words.len()],
            planes: self.planes,
        };
        for p in 0..self.planes {
            let at = p * self.slots;
            for r in runs {
                c.words[at + r.start..at + r.end]
                    .copy_from_slice(&self.words[at + r.start..at + r.end]);
            }
        }
        c
    }

    /// Intact (node, offset) bonds of the slots in `range`, counted as
    /// [`Self::count_intact`] counts them.
    pub fn count_intact_in(&self, range: std::ops::Range<usize>) -> u64 {
        range.map(|i| self.node_intact(i) as u64).sum()
    }

    /// Whether bond `k` of slot `i` is intact.
    #[inline]
    pub fn intact(&self, i: usize, k: usize) -> bool {
        (self.words[(k / 64) * self.slots + i] >> (k % 64)) & 1 == 1
    }

    /// Calls `f(k)` for each offset `k` of slot `i`, in ascending order, whose bit is set
    /// in `pick(plane, word)` of the slot's word of each plane: a scan of the bonds that
    /// skips the 64 offsets of a word at once where none is picked.
    #[inline]
    pub fn each_picked(
        &self,
        i: usize,
        pick: impl Fn(usize, u64) -> u64,
        mut f: impl FnMut(usize),
    ) {
        for p in 0..self.planes {
            let mut w = pick(p, self.words[p * self.slots + i]);
            while w != 0 {
                f(p * 64 + w.trailing_zeros() as usize);
                w &= w - 1;
            }
        }
    }

    /// The word of plane `p` of slot `i`: the bits of offsets `64 p ..`.
    #[inline]
    pub fn word(&self, p: usize, i: usize) -> u64 {
        self.words[p * self.slots + i]
    }

    /// Set bond `k` of slot `i` intact or broken.
    #[inline]
    pub fn set(&mut self, i: usize, k: usize, intact: bool) {
        let w = &mut self.words[(k / 64) * self.slots + i];
        let bit = 1u64 << (k % 64);
        if intact {
            *w |= bit;
        } else {
            *w &= !bit;
        }
    }

    /// Number of intact (node, offset) bonds: each PD–PD bond counts twice, once from
    /// each end, as the force loop evaluates it.
    pub fn count_intact(&self) -> u64 {
        self.words.iter().map(|w| w.count_ones() as u64).sum()
    }

    /// Intact bonds of slot `i`.
    pub fn node_intact(&self, i: usize) -> u32 {
        (0..self.planes)
            .map(|p| self.words[p * self.slots + i].count_ones())
            .sum()
    }

    /// Bytes of bond state.
    pub fn bytes(&self) -> usize {
        self.words.len() * 8
    }
}

/// What a bond system is built from.
pub struct BondSystemSpec<'a, const D: usize> {
    /// The lattice.
    pub grid: &'a Grid<D>,
    /// The stencil (horizon and kernel shape per offset).
    pub stencil: Stencil<D>,
    /// Per slot: is a node present (PD or FEM)?
    pub present: &'a [bool],
    /// Per slot: is it a PD point (its bonds are evaluated)?
    pub is_pd: &'a [bool],
    /// Per slot: does it lie in a no-fail region?
    pub no_fail: &'a [bool],
    /// Micromodulus constant c0 (N/m⁶, thickness or area folded in).
    pub c0: f64,
    /// Node volume V (m³).
    pub volume: f64,
    /// Critical stretch s0 (–); `f64::INFINITY` for no fracture.
    pub critical_stretch: f64,
    /// Pre-cracks.
    pub cracks: &'a [PreCrack],
    /// The slots whose bonds and critical stretches are built, as ascending disjoint
    /// ranges (`None`: all). A rank of a distributed run builds its part only; the rest
    /// of every per-slot array is left as allocated (zeros the system never writes, so
    /// never resident memory).
    pub held: Option<Vec<std::ops::Range<usize>>>,
    /// The whole lattice's PD points, where `is_pd` holds a part's only: the sweep cuts
    /// its blocks where one process does (`None`: `is_pd`).
    pub sweep_pd: Option<&'a [bool]>,
}

/// The bonds of a model: per-offset constants, per-slot critical stretch, bond bits,
/// and the runs of PD points that the force loop sweeps.
#[derive(Clone, Debug)]
pub struct BondSystem<const D: usize> {
    /// The stencil.
    pub stencil: Stencil<D>,
    /// Per offset: force per unit stretch, `c0 g β V_i V_j` (N).
    pub coef: Vec<f64>,
    /// Per offset: 1/|ξ| (1/m).
    pub inv_len: Vec<f64>,
    /// Per slot: the critical stretch a bond needs to exceed at both ends to break;
    /// infinite in no-fail regions and outside the body.
    pub s_crit: Vec<f64>,
    /// Bond bits.
    pub state: BondState,
    /// Per lattice row: half-open slot ranges of consecutive PD points.
    pub runs: Vec<Vec<(usize, usize)>>,
    /// Slots per row.
    pub row_len: usize,
    /// Optional per-bond factor on `coef` (the surface correction of a pure-PD model),
    /// offset-major: entry `k · slots + i`. `None` for the usual uniform bonds.
    pub bond_scale: Option<Vec<f64>>,
    /// Per slot: the LPS pair factor `g_i = m₀/(2 m_i)` (pd::lps), the bond `i → j`'s
    /// factor on `coef` being `g_i + g_j`; `None` for bond-based models. Per slot
    /// rather than per bond: the factor is separable, and this costs one vector.
    pub pair_factor: Option<Vec<f64>>,
    /// How the force loop splits the stencil and the lattice (derived, not state).
    pub(crate) plan: super::force::SweepPlan,
    /// Sum each node's bonds in opposite pairs (see [`BondSystem::set_forces`]): a
    /// point-symmetric problem then stays point-symmetric to the last bit.
    pub symmetric_sums: bool,
    /// In a distributed run, the slabs this process sweeps; `None`: all of them.
    pub window: Option<crate::lattice::SweepWindow>,
    /// The slots whose bonds, critical stretches and surface factors this system
    /// holds: every slot on one process, a rank's part of the lattice in a run split
    /// across ranks (crate::coupling::Model::build_part). Outside it the arrays are
    /// zeros that nothing reads. In a pencil split the part is not one run of slots:
    /// this is its span, and [`Self::held_runs`] the runs.
    pub held: std::ops::Range<usize>,
    /// The held slots as ascending disjoint ranges (one on one process and in a slab
    /// split).
    pub held_runs: Vec<std::ops::Range<usize>>,
    /// The compiled form the sweeps run (crate::numeric::simd): the best this CPU has
    /// unless limited with [`Self::limit_isa`]. Private, so that it never names a set
    /// the CPU lacks.
    pub(crate) isa: Isa,
    /// The per-bond geometry of points off their cell centres (pd::irregular);
    /// `None` on the regular lattice, whose bonds are the stencil's.
    pub irregular: Option<super::irregular::Irregular<D>>,
    /// The arithmetic of the bond loop: f64, or stretch and force in f32
    /// (force/single.rs). Set with [`Self::set_precision`], which refuses what f32 does
    /// not run.
    pub(crate) precision: super::force::Precision,
    /// The single-precision loop's f32 copies (scratch, refilled at every sweep).
    pub(crate) single: super::force::Single<D>,
}

impl<const D: usize> BondSystem<D> {
    /// The compiled form the bond and LPS sweeps run.
    pub fn isa(&self) -> Isa {
        self.isa
    }

    /// Runs the sweeps in `cap`'s form or a narrower one the CPU has
    /// ([`Isa::at_most`]): the tests compare the portable loop with the wide ones.
    /// Every form computes the same bits (pd::force::stretch).
    pub fn limit_isa(&mut self, cap: Isa) {
        self.isa = Isa::at_most(cap);
    }

    /// The arithmetic of the bond loop.
    pub fn precision(&self) -> super::force::Precision {
        self.precision
    }

    /// Runs the bond loop in `precision`. f32 runs bond-based PD on the regular
    /// lattice with per-bond sums in any order (not [`Self::symmetric_sums`]); the
    /// error names what else the system holds.
    pub fn set_precision(&mut self, precision: super::force::Precision) -> Result<(), String> {
        if precision == super::force::Precision::F32 {
            if self.pair_factor.is_some() {
                return Err("the LPS".into());
            }
            if self.irregular.is_some() {
                return Err("points off their cell centres".into());
            }
            if self.symmetric_sums {
                return Err("the paired gather (symmetric sums)".into());
            }
        }
        self.precision = precision;
        Ok(())
    }

    /// Builds bonds for every PD point to every present neighbour in its stencil, then
    /// breaks those that cross a pre-crack.
    pub fn new(spec: BondSystemSpec<'_, D>) -> Self {
        let grid = spec.grid;
        let st = spec.stencil;
        let slots = grid.slots();
        let vv = spec.volume * spec.volume;
        let coef = st
            .offsets
            .iter()
            .map(|o| spec.c0 * o.shape * o.volume_factor * vv)
            .collect();
        let inv_len = st.offsets.iter().map(|o| 1.0 / o.length).collect();
        let held_runs = spec
            .held
            .clone()
            .unwrap_or_else(|| std::iter::once(0..slots).collect());
        let held = match (held_runs.first(), held_runs.last()) {
            (Some(a), Some(b)) => a.start..b.end,
            _ => 0..0,
        };
        let held_slots = || held_runs.iter().flat_map(|r| r.clone());
        // Zeros first, written in the held slots only: pages never written take no memory.
        let mut s_crit = vec![0.0; slots];
        for i in held_slots() {
            s_crit[i] = if spec.no_fail[i] || !spec.present[i] {
                f64::INFINITY
            } else {
                spec.critical_stretch
            };
        }
        let mut state = BondState::empty(slots, st.len());
        let row_len = grid.row_len();
        let runs = crate::lattice::runs_of(spec.is_pd, row_len);
        for i in held_slots().filter(|&i| spec.is_pd[i]) {
            for (k, o) in st.offsets.iter().enumerate() {
                let j = (i as isize + o.delta) as usize;
                if spec.present[j] {
                    state.set(i, k, true);
                }
            }
        }
        let plan = super::force::SweepPlan::new(
            grid,
            &st,
            spec.present,
            spec.is_pd,
            spec.sweep_pd.unwrap_or(spec.is_pd),
        );
        let mut sys = Self {
            plan,
            stencil: st,
            coef,
            inv_len,
            s_crit,
            state,
            runs,
            row_len,
            bond_scale: None,
            pair_factor: None,
            symmetric_sums: false,
            window: None,
            held,
            held_runs,
            isa: Isa::detected(),
            irregular: None,
            precision: super::force::Precision::F64,
            single: Default::default(),
        };
        sys.cut(grid, spec.cracks);
        sys
    }

    /// Re-plans the sweeps for new node kinds (an adaptive model's FEM nodes turned
    /// PD): the runs of PD points and the force loop's plan. The bond bits are the
    /// caller's.
    pub fn relayout(&mut self, grid: &Grid<D>, present: &[bool], is_pd: &[bool]) {
        self.runs = crate::lattice::runs_of(is_pd, self.row_len);
        self.plan = super::force::SweepPlan::new(grid, &self.stencil, present, is_pd, is_pd);
    }

    /// Breaks every intact bond that crosses one of `cracks`. Returns how many
    /// (node, offset) bonds it broke.
    ///
    /// Each bond is decided once, from its lower slot to its higher one, and both
    /// ends' bits follow: a bond whose crossing point lies on a crack's edge would
    /// otherwise round one way from one end and the other way from the other (in 3D a
    /// polygon's edge halfway between two lattice planes does), and the two ends would
    /// disagree on whether it exists.
    pub fn cut(&mut self, grid: &Grid<D>, cracks: &[PreCrack]) -> usize {
        self.cut_listed(grid, cracks).len()
    }

    /// [`Self::cut`], returning the (node, offset) bonds it broke.
    pub fn cut_listed(&mut self, grid: &Grid<D>, cracks: &[PreCrack]) -> Vec<(usize, usize)> {
        let mut n = Vec::new();
        if cracks.is_empty() {
            return n;
        }
        for i in 0..self.state.slots {
            if self.state.node_intact(i) == 0 {
                continue;
            }
            for (k, o) in self.stencil.offsets.iter().enumerate() {
                if !self.state.intact(i, k) {
                    continue;
                }
                let j = (i as isize + o.delta) as usize;
                let j_has_bits = self.plan.pd[j] != 0;
                // From a PD neighbour's side the bond is its own forward one.
                if j_has_bits && o.delta < 0 {
                    continue;
                }
                let at = |s: usize| {
                    let (c, p) = (grid.position(s), self.shift_of(s));
                    std::array::from_fn::<f64, D, _>(|d| c[d] + p[d])
                };
                let (a, b) = (at(i.min(j)), at(i.max(j)));
                if cracks.iter().any(|c| c.cuts(&a, &b)) {
                    self.state.set(i, k, false);
                    n.push((i, k));
                    let kb = self.stencil.opposite(k);
                    if j_has_bits && self.state.intact(j, kb) {
                        self.state.set(j, kb, false);
                        n.push((j, kb));
                    }
                }
            }
        }
        n
    }

    /// Damage φ of every slot (docs/model.md §2): the share of the family's partial volume
    /// whose bonds are broken; 0 for nodes that are not PD points. A rank's part gives
    /// the slots it holds, and zeros (unwritten) elsewhere. `present(j)`: slot `j` is a
    /// node; `is_pd(i)`: slot `i` is a PD point.
    pub fn damage(
        &self,
        present: impl Fn(usize) -> bool + Sync,
        is_pd: impl Fn(usize) -> bool + Sync,
    ) -> Vec<f64> {
        let mut out = vec![0.0; self.state.slots];
        // The held runs, not their span: a pencil's span holds every other pencil's
        // rows of its planes too.
        for run in &self.held_runs {
            out[run.clone()]
                .par_iter_mut()
                .with_min_len(4096)
                .enumerate()
                .for_each(|(k, out)| *out = self.damage_at(run.start + k, &present, &is_pd));
        }
        out
    }

    fn damage_at(
        &self,
        i: usize,
        present: &impl Fn(usize) -> bool,
        is_pd: &impl Fn(usize) -> bool,
    ) -> f64 {
        if !is_pd(i) {
            return 0.0;
        }
        let (mut fam, mut alive) = (0.0, 0.0);
        for (k, o) in self.stencil.offsets.iter().enumerate() {
            let j = (i as isize + o.delta) as usize;
            if present(j) {
                let beta = if self.irregular.is_none() {
                    o.volume_factor
                } else {
                    self.volume_factor_at(i, k)
                };
                fam += beta;
                if self.state.intact(i, k) {
                    alive += beta;
                }
            }
        }
        if fam > 0.0 {
            1.0 - alive / fam
        } else {
            0.0
        }
    }

    /// Elastic energy stored in the intact bonds (J) under displacement `u`: each
    /// (node, offset) evaluation carries half of its bond's `½ c s² |ξ| β V_i V_j`,
    /// so a PD–PD bond is counted once in all (and a bond to an FEM node, which
    /// evaluates none, half). A PD–PD bond is evaluated once, at its earlier end, for
    /// both halves: its two ends hold the same bit, coefficient and stretch.
    ///
    /// Summed per lattice row, the rows then added exactly: the same bits on any thread
    /// count, rank count or split.
    pub fn energy(&self, u: &[Vec<f64>; D]) -> f64 {
        crate::numeric::ExactSum::sum(self.energy_rows(u, 0..self.runs.len()))
    }

    /// [`Self::energy`] per lattice row of `rows`, each summed in lattice order: the
    /// whole sum is these added exactly (crate::numeric::ExactSum), on one process
    /// or across ranks.
    pub fn energy_rows(&self, u: &[Vec<f64>; D], rows: std::ops::Range<usize>) -> Vec<f64> {
        let pd = &self.plan.pd;
        let offsets = &self.stencil.offsets;
        self.row_totals(rows, |i, total| {
            self.state.each_picked(
                i,
                |_, w| w,
                |k| {
                    let o = &offsets[k];
                    let other_pd = pd[(i as isize + o.delta) as usize] != 0;
                    if o.delta > 0 || !other_pd {
                        let s = self.stretch(u, i, k);
                        let half = if other_pd { 0.5 } else { 0.25 };
                        *total += half * self.coef_at(i, k) * s * s * self.length_at(i, k);
                    }
                },
            )
        })
    }

    /// `Σ` over the PD points of what `add(i, &mut row_total)` adds: each lattice row
    /// summed in lattice order on one thread (the callers add the row totals exactly), so
    /// that the result does not depend on the thread count (the diagnostics that history
    /// rows carry are serial sweeps otherwise, as costly as several steps).
    fn row_totals(
        &self,
        rows: std::ops::Range<usize>,
        add: impl Fn(usize, &mut f64) + Sync,
    ) -> Vec<f64> {
        self.runs[rows]
            .par_iter()
            .map(|runs| {
                let mut total = 0.0;
                for &(a, b) in runs {
                    for i in a..b {
                        add(i, &mut total);
                    }
                }
                total
            })
            .collect()
    }

    /// Energy the bonds broken since `initial` held when they broke (J), taken at
    /// their critical stretch (a bond breaks in the first step its stretch exceeds it,
    /// so this is the energy at breaking to within one step's stretch increment): the
    /// fracture energy the run has dissipated, counted like [`Self::energy`].
    pub fn broken_energy(&self, initial: &BondState) -> f64 {
        crate::numeric::ExactSum::sum(self.broken_energy_rows(initial, 0..self.runs.len()))
    }

    /// [`Self::broken_energy`] per lattice row of `rows` (as [`Self::energy_rows`]).
    pub fn broken_energy_rows(
        &self,
        initial: &BondState,
        rows: std::ops::Range<usize>,
    ) -> Vec<f64> {
        let offsets = &self.stencil.offsets;
        self.row_totals(rows, |i, total| {
            self.state.each_picked(
                i,
                |p, w| initial.word(p, i) & !w,
                |k| {
                    let o = &offsets[k];
                    let j = (i as isize + o.delta) as usize;
                    let sc = self.s_crit[i].max(self.s_crit[j]);
                    if sc.is_finite() {
                        *total += 0.25 * self.coef_at(i, k) * sc * sc * self.length_at(i, k);
                    }
                },
            )
        })
    }

    /// The intact bonds that can break, with the load factor at which each reaches its
    /// critical stretch under the displacement `u1` scaled by it: `λ = s_c / s(u1)` with
    /// the small-strain stretch `s = ξ·(u_j − u_i)/|ξ|²`, exact for a linear model.
    /// Only bonds in tension under `u1` are listed, each once per evaluating end.
    pub fn critical_factors(&self, u1: &[Vec<f64>; D]) -> Vec<(usize, usize, f64)> {
        self.critical_factors_below(u1, f64::INFINITY, None).1
    }

    /// The smallest load factor of [`Self::critical_factors`] (infinite if no bond is in
    /// tension) and the bonds whose factor is at most `cap`, in lattice order. A
    /// quasi-static stepper needs only the bonds that can break before its target load,
    /// a few hundred of the millions in tension. Rows are scanned in parallel and joined
    /// in order, so the list does not depend on the thread count. With `spans` (slot
    /// ranges, each inside one row) only the bonds of the PD points in them are seen.
    pub fn critical_factors_below(
        &self,
        u1: &[Vec<f64>; D],
        cap: f64,
        spans: Option<&[(usize, usize)]>,
    ) -> (f64, Vec<CriticalBond>) {
        use rayon::prelude::*;
        // Only a patch's spans need clipped runs; the whole lattice scans its own.
        let clipped: Vec<Vec<(usize, usize)>> = spans.map_or_else(Vec::new, |sp| {
            sp.iter()
                .map(|s| self.runs_in(std::slice::from_ref(s)).collect())
                .collect()
        });
        let rows: &[Vec<(usize, usize)>] = if spans.is_some() {
            &clipped
        } else {
            &self.runs
        };
        let per_row: Vec<(f64, Vec<CriticalBond>)> = rows
            .par_iter()
            .map(|runs| {
                let mut min = f64::INFINITY;
                let mut out = Vec::new();
                for i in runs.iter().flat_map(|&(a, b)| a..b) {
                    for (k, o) in self.stencil.offsets.iter().enumerate() {
                        if !self.state.intact(i, k) {
                            continue;
                        }
                        let j = (i as isize + o.delta) as usize;
                        let sc = self.s_crit[i].max(self.s_crit[j]);
                        if !sc.is_finite() {
                            continue;
                        }
                        let (xi, inv) = (self.xi_at(i, k), self.inv_len_at(i, k));
                        let proj: f64 = (0..D).map(|d| xi[d] * (u1[d][j] - u1[d][i])).sum();
                        let s = proj * inv * inv;
                        if s > 0.0 {
                            let l = sc / s;
                            min = min.min(l);
                            if l <= cap {
                                out.push((i, k, l));
                            }
                        }
                    }
                }
                (min, out)
            })
            .collect();
        let min = per_row.iter().map(|r| r.0).fold(f64::INFINITY, f64::min);
        (min, per_row.into_iter().flat_map(|r| r.1).collect())
    }

    /// Breaks bond `k` of slot `i`, at both ends when the other end is a PD point too
    /// (the force loop keeps the two bits of a PD–PD bond equal).
    pub fn break_bond(&mut self, i: usize, k: usize, is_pd: &[bool]) {
        self.state.set(i, k, false);
        let j = (i as isize + self.stencil.offsets[k].delta) as usize;
        if is_pd[j] {
            self.state.set(j, self.stencil.opposite(k), false);
        }
    }

    /// The PD slots of the held runs, in slot order: a part's own and halo points, whose
    /// displacements it knows (all of them on one process). Writing a per-slot array
    /// there only leaves the rest of the lattice's pages unwritten.
    pub(crate) fn held_pd_slots(&self) -> impl Iterator<Item = usize> + '_ {
        let row_len = self.row_len;
        self.held_runs.iter().flat_map(move |h| {
            let rows = h.start / row_len..h.end.div_ceil(row_len);
            self.runs[rows]
                .iter()
                .flatten()
                .flat_map(move |&(a, b)| a.max(h.start)..b.min(h.end))
        })
    }

    /// Stretch of bond `k` of slot `i` under `u` (the force loop computes the same
    /// inline, vectorised).
    #[inline]
    fn stretch(&self, u: &[Vec<f64>; D], i: usize, k: usize) -> f64 {
        let o = &self.stencil.offsets[k];
        let j = (i as isize + o.delta) as usize;
        let xi = self.xi_at(i, k);
        let r2: f64 = (0..D).map(|d| (xi[d] + (u[d][j] - u[d][i])).powi(2)).sum();
        r2.sqrt() * self.inv_len_at(i, k) - 1.0
    }

    /// Force (N) on slot `i` from its bond `k` under `u`, whether or not `i`'s
    /// neighbour feels the opposite (an FEM node does not): `coef s (ξ + η)/|ξ + η|`,
    /// zero for a broken bond.
    pub fn bond_force(&self, u: &[Vec<f64>; D], i: usize, k: usize) -> [f64; D] {
        if !self.state.intact(i, k) {
            return [0.0; D];
        }
        let o = &self.stencil.offsets[k];
        let j = (i as isize + o.delta) as usize;
        let xi = self.xi_at(i, k);
        let y: [f64; D] = std::array::from_fn(|d| xi[d] + (u[d][j] - u[d][i]));
        let r = y.iter().map(|v| v * v).sum::<f64>().sqrt();
        let t = self.coef_at(i, k) * (r * self.inv_len_at(i, k) - 1.0) / r;
        std::array::from_fn(|d| t * y[d])
    }

    /// The lattice's own fracture energy per unit s0²: the energy (J/m²) of the bonds
    /// that a straight crack with unit normal `normal` cuts per unit area when each
    /// breaks at stretch 1, `Σ_{k: ξ_k·n > 0} (ξ_k·n) ½ coef_k |ξ_k| / V` over the
    /// stencil of an interior point (partial volumes and calibration included in
    /// `coef`; a slab of thickness ξ·n below the crack holds ξ·n/V points per unit
    /// area whose bond k crosses it). `volume` is the point volume V (m³). Times s0²
    /// this is what a lattice crack dissipates; docs/model.md §2 compares it with G0.
    pub fn crack_energy_coefficient(&self, normal: [f64; D], volume: f64) -> f64 {
        if let Some(ir) = &self.irregular {
            return self.family_mean(&ir.complete, |i, k| {
                let xi = self.xi_at(i, k);
                let along: f64 = (0..D).map(|d| xi[d] * normal[d]).sum();
                along.max(0.0) * 0.5 * self.coef_at(i, k) * self.length_at(i, k) / volume
            });
        }
        self.stencil
            .offsets
            .iter()
            .zip(&self.coef)
            .map(|(o, &c)| {
                let along: f64 = (0..D).map(|d| o.xi[d] * normal[d]).sum();
                if along > 0.0 {
                    along * 0.5 * c * o.length
                } else {
                    0.0
                }
            })
            .sum::<f64>()
            / volume
    }

    /// [`Self::crack_energy_coefficient`] averaged over all crack orientations: the
    /// mean of max(ξ·n, 0) over unit normals n is |ξ| times ½ (1D), 1/π (2D), ¼ (3D).
    pub fn crack_energy_coefficient_mean(&self, volume: f64) -> f64 {
        let a = match D {
            1 => 0.5,
            2 => 1.0 / std::f64::consts::PI,
            _ => 0.25,
        };
        if let Some(ir) = &self.irregular {
            return self.family_mean(&ir.complete, |i, k| {
                let l = self.length_at(i, k);
                a * l * 0.5 * self.coef_at(i, k) * l / volume
            });
        }
        self.stencil
            .offsets
            .iter()
            .zip(&self.coef)
            .map(|(o, &c)| a * o.length * 0.5 * c * o.length)
            .sum::<f64>()
            / volume
    }

    /// The mean over the points `pts` of `Σ_k f(i, k)` over each point's intact bonds
    /// (0 for no points).
    fn family_mean(&self, pts: &[usize], f: impl Fn(usize, usize) -> f64) -> f64 {
        let total: f64 = pts
            .iter()
            .map(|&i| {
                (0..self.stencil.len())
                    .filter(|&k| self.state.intact(i, k))
                    .map(|k| f(i, k))
                    .sum::<f64>()
            })
            .sum();
        total / pts.len().max(1) as f64
    }

    /// Per slot: the largest stretch (–) over its intact bonds under `u` (0 for slots
    /// that are not PD points): where bonds will break first.
    pub fn max_stretch(&self, u: &[Vec<f64>; D]) -> Vec<f64> {
        let mut out = vec![0.0; self.state.slots];
        for i in self.held_pd_slots() {
            let mut m = f64::NEG_INFINITY;
            self.state
                .each_picked(i, |_, w| w, |k| m = m.max(self.stretch(u, i, k)));
            out[i] = if m.is_finite() { m } else { 0.0 };
        }
        out
    }

    /// Per slot: Σ_k coef_k/|ξ_k| over intact bonds (N/m), the bond stiffness that
    /// sets the stable time step (docs/model.md §4).
    pub fn stiffness_sum(&self, i: usize) -> f64 {
        (0..self.stencil.len())
            .filter(|&k| self.state.intact(i, k))
            .map(|k| self.coef_at(i, k) * self.inv_len_at(i, k))
            .sum()
    }

    /// Force per unit stretch of bond `k` of slot `i` (N): the offset's `coef`, times the
    /// bond's surface-correction factor or LPS pair factor if there is one.
    #[inline]
    pub fn coef_at(&self, i: usize, k: usize) -> f64 {
        let c = match &self.bond_scale {
            None => self.coef[k],
            Some(s) => self.coef[k] * s[k * self.state.slots + i],
        };
        match &self.pair_factor {
            None => c,
            Some(g) => {
                let j = (i as isize + self.stencil.offsets[k].delta) as usize;
                c * (g[i] + g[j])
            }
        }
    }

    /// The surface correction of Madenci & Oterkus (2014), energy method: for each
    /// axis `d`, the factor `g_d(i) = W_classical / W_PD(i)` that makes point `i`'s
    /// strain energy density under the uniaxial strain `u_d = ζ x_d` the classical one
    /// (`reference_modulus · ζ²/2`, with `reference_modulus = C_dddd`); a bond along
    /// unit vector `n` between `i` and `j` gets
    /// `G = [Σ_d (n_d / Ḡ_d)²]^(−½)`, `Ḡ_d = (g_d(i) + g_d(j))/2`.
    pub fn apply_surface_correction(&mut self, volume: f64, reference_modulus: f64) {
        let slots = self.state.slots;
        let zeta = 1e-3;
        let w_ref = 0.5 * reference_modulus * zeta * zeta;
        let mut g = vec![[0.0; D]; slots];
        for (i, gi) in g
            .iter_mut()
            .enumerate()
            .take(self.held.end)
            .skip(self.held.start)
        {
            *gi = {
                std::array::from_fn(|d| {
                    let mut w = 0.0;
                    for (k, o) in self.stencil.offsets.iter().enumerate() {
                        if self.state.intact(i, k) {
                            let n = o.xi[d] * self.inv_len[k];
                            let s = zeta * n * n;
                            w += 0.25 * self.coef[k] * s * s * o.length / volume;
                        }
                    }
                    if w > 0.0 {
                        w_ref / w
                    } else {
                        1.0
                    }
                })
            };
        }
        self.bond_scale = Some(self.surface_bond_factors(&g));
    }

    /// The energy method's per-bond factors from per-point, per-axis ones `g`,
    /// offset-major (entry `k · slots + i`, 1 for bonds not intact):
    /// `G = [Σ_d (n_d / Ḡ_d)²]^(−½)`, `Ḡ_d = (g_d(i) + g_d(j))/2`. Shared by the
    /// bond-based correction and the LPS one (pd::lps::surface_factors).
    pub fn surface_bond_factors(&self, g: &[[f64; D]]) -> Vec<f64> {
        let slots = self.state.slots;
        let mut scale = vec![0.0; self.stencil.len() * slots];
        for k in 0..self.stencil.len() {
            scale[k * slots + self.held.start..k * slots + self.held.end].fill(1.0);
        }
        for i in self.held.clone() {
            for (k, o) in self.stencil.offsets.iter().enumerate() {
                if !self.state.intact(i, k) {
                    continue;
                }
                let j = (i as isize + o.delta) as usize;
                // The bond's own direction: the offset's on the regular lattice.
                let (xi, inv) = (self.xi_at(i, k), self.inv_len_at(i, k));
                let mut acc = 0.0;
                for d in 0..D {
                    let gbar = 0.5 * (g[i][d] + g[j][d]);
                    let n = xi[d] * inv;
                    acc += (n / gbar) * (n / gbar);
                }
                scale[k * slots + i] = 1.0 / acc.sqrt();
            }
        }
        scale
    }

    /// Scales every bond's micromodulus by `factor` (the opt-in lattice calibration).
    pub fn scale(&mut self, factor: f64) {
        for c in &mut self.coef {
            *c *= factor;
        }
    }
}
