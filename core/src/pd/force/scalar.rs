//! The portable kernel, one bond at a time, and the scalar pieces every kernel shares:
//! the vector kernels' last entries of a block, and the later ends of the offsets
//! shorter than a vector. A bond's arithmetic is force/stretch.rs's; what the kernels
//! add to it is fixed here:
//!
//! ```text
//! c   = (coef s) y                                bond-based
//! c   = fma(coef s, g_i + g_j, fc (q_i + q_j)) y   LPS
//! c  ← c · scale                                  per-bond factors, after either
//! F_i = fma(c, e, F_i),   F_j = fma(−c, e, F_j)   intact bonds only, F_j at PD points
//! ```
//!
//! and the order: per block the backward, along-row and ahead passes, offsets in plan
//! order; within an offset entries in slot order, each bond's earlier end before the
//! next bond. A later end `delta ≥ LANES` slots on is updated as the loop reaches its
//! bond, which is before the loop reaches it as an earlier end in any vector width up
//! to `LANES`; a shorter offset's later ends are updated after the loop
//! ([`apply_later`]), in slot order. So the sums come out the same in every width.

use super::{Kernel, Lane, BEHIND, SCATTER, SCATTER_ROW};
use crate::pd::force::stretch::{crit, length2, stretch};

/// The portable kernel: [`bond`] for every entry.
pub(super) struct Portable;

impl Kernel for Portable {
    unsafe fn variant<
        const D: usize,
        const MODE: u8,
        const SCALED: bool,
        const LPS: bool,
        const PER_BOND: bool,
    >(
        lane: &Lane<D>,
        words: &mut [u64],
    ) -> u64 {
        // SAFETY: the caller's (Kernel::run).
        unsafe { run::<D, MODE, SCALED, LPS, PER_BOND>(lane, words) }
    }

    unsafe fn single<const D: usize, const MODE: u8, const SCALED: bool>(
        lane: &Lane<D>,
        words: &mut [u64],
    ) -> u64 {
        // SAFETY: the caller's (Kernel::run).
        unsafe { super::single::run::<D, MODE, SCALED>(lane, words) }
    }
}

/// # Safety
/// As [`Kernel::run`].
unsafe fn run<
    const D: usize,
    const MODE: u8,
    const SCALED: bool,
    const LPS: bool,
    const PER_BOND: bool,
>(
    l: &Lane<D>,
    words: &mut [u64],
) -> u64 {
    let n = words.len();
    let wp = words.as_mut_ptr();
    let mut broken = 0;
    for i in 0..n {
        // SAFETY: `i < n`; the caller's for the rest.
        broken += unsafe { bond::<D, MODE, SCALED, LPS, PER_BOND>(l, wp, i) };
    }
    if let (SCATTER_ROW, Some(later)) = (MODE, l.later) {
        // SAFETY: the caller's.
        unsafe { apply_later(l, later, 0, n) };
    }
    broken
}

/// Bond `i` of the block: breaks it (returns 1) or adds its force; writes its `e` and
/// `c` to `later` where the offset has it (`c = 0` for a bond that carries no force).
///
/// # Safety
/// As [`Kernel::run`], for entry `i`; `words` is the block's first word.
#[inline(always)]
pub(super) unsafe fn bond<
    const D: usize,
    const MODE: u8,
    const SCALED: bool,
    const LPS: bool,
    const PER_BOND: bool,
>(
    l: &Lane<D>,
    words: *mut u64,
    i: usize,
) -> u64 {
    let j = i as isize + l.delta;
    // SAFETY: every access: the caller's ranges, at `i` and at `i + delta`.
    unsafe {
        let w = *words.add(i);
        let pj = *l.pd.offset(j) != 0;
        let mut alive = (w >> l.bit) & 1 == 1;
        if MODE == BEHIND {
            alive &= !pj;
        }
        if !alive {
            if let (SCATTER_ROW, Some((_, c))) = (MODE, l.later) {
                *c.add(i) = 0.0;
            }
            return 0;
        }
        let e: [f64; D] = std::array::from_fn(|d| l.xi[d] + (*l.u[d].offset(j) - *l.u[d].add(i)));
        let (inv, inv2) = match (PER_BOND, l.bond_inv) {
            (true, Some(p)) => {
                let v = *p.add(i);
                (v, v * v)
            }
            _ => (l.inv_len, l.inv2),
        };
        let (_, y, s) = stretch(length2(&e), inv, inv2);
        // An LPS model's dilatation pass has broken, with this same arithmetic, every
        // bond this stretch would break (pd::lps): nothing to test here.
        if !LPS && s > crit(*l.s.add(i), *l.s.offset(j)) {
            *words.add(i) = w & !(1u64 << l.bit);
            if let (SCATTER_ROW, Some((_, c))) = (MODE, l.later) {
                *c.add(i) = 0.0;
            }
            return 1;
        }
        let mut c = match (LPS, l.lps) {
            (true, Some((g, q, fc))) => {
                (l.coef * s).mul_add(*g.add(i) + *g.offset(j), fc * (*q.add(i) + *q.offset(j))) * y
            }
            _ => (l.coef * s) * y,
        };
        if SCALED {
            if let Some(sc) = l.scale {
                c *= *sc.add(i);
            }
        }
        for (d, &ed) in e.iter().enumerate() {
            let p = l.f[d].add(i);
            *p = c.mul_add(ed, *p);
        }
        match (MODE, l.later) {
            (SCATTER_ROW, Some((eb, cb))) => {
                for (d, &ed) in e.iter().enumerate() {
                    *eb[d].add(i) = ed;
                }
                *cb.add(i) = c;
            }
            (SCATTER, _) if pj => {
                for (d, &ed) in e.iter().enumerate() {
                    let p = l.f[d].offset(j);
                    *p = (-c).mul_add(ed, *p);
                }
            }
            _ => {}
        }
        0
    }
}

/// The later ends of entries `[a, b)` of an offset shorter than a vector, from the
/// buffers the loop filled: `F_j = fma(−c, e, F_j)` at PD points, for the bonds that
/// carried a force (`c ≠ 0`; a force of exactly zero changes nothing either way).
///
/// # Safety
/// As [`Kernel::run`]; `later` holds entries `[a, b)`.
#[inline(always)]
pub(super) unsafe fn apply_later<const D: usize>(
    l: &Lane<D>,
    (eb, cb): ([*mut f64; D], *mut f64),
    a: usize,
    b: usize,
) {
    for i in a..b {
        let j = i as isize + l.delta;
        // SAFETY: the caller's ranges.
        unsafe {
            let c = *cb.add(i);
            if c != 0.0 && *l.pd.offset(j) != 0 {
                for d in 0..D {
                    let p = l.f[d].offset(j);
                    *p = (-c).mul_add(*eb[d].add(i), *p);
                }
            }
        }
    }
}
