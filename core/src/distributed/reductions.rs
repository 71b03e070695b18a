//! Sums over a split run's nodes with the one-process bits: per-row exact sums joined
//! in one collective, and the fixed chunk tree of the static solvers and ADR.

use super::{ops, Part};
use crate::numeric::ExactSum;
use std::ops::Range;

/// The lattice rows (of `row_len` slots) whose terms this process sums: every row on
/// one process, its own on several ranks (a slab and a pencil own whole rows).
pub fn own_rows(part: Option<&Part>, slots: usize, row_len: usize) -> Vec<Range<usize>> {
    let rows_of = |o: &Range<usize>| o.start / row_len..o.end.div_ceil(row_len);
    match part {
        None => vec![rows_of(&(0..slots))],
        Some(p) => p.owned_runs().iter().map(rows_of).collect(),
    }
}

/// Per quantity `q < nq` (at most 4), the sum over the slots of `rows` of `f(q, i)`:
/// each lattice row summed in slot order, the row totals added exactly
/// ([`ExactSum`]). No thread count and no split into slabs or pencils changes the
/// bits, since the rows are units that no split cuts and exact sums have no order.
/// Not yet joined across ranks ([`reduce_exact`]).
pub fn row_exact_sums(
    rows: &[Range<usize>],
    row_len: usize,
    nq: usize,
    f: impl Fn(usize, usize) -> f64 + Sync + Send,
) -> Vec<ExactSum> {
    row_totals_exact(rows, nq, |row, t| {
        for i in row * row_len..(row + 1) * row_len {
            for (q, tq) in t.iter_mut().enumerate().take(nq) {
                *tq += f(q, i);
            }
        }
    })
}

/// [`row_exact_sums`] with each row's totals from `total(row, &mut t)` (`t` zeroed,
/// its first `nq` entries the row's totals).
pub fn row_totals_exact(
    rows: &[Range<usize>],
    nq: usize,
    total: impl Fn(usize, &mut [f64; 4]) + Sync + Send,
) -> Vec<ExactSum> {
    use rayon::prelude::*;
    assert!(nq <= 4, "at most 4 quantities");
    rows.par_iter()
        .flat_map_iter(|r| r.clone())
        .fold(
            || vec![ExactSum::new(); nq],
            |mut acc, row| {
                let mut t = [0.0; 4];
                total(row, &mut t);
                for (a, &v) in acc.iter_mut().zip(&t) {
                    a.add(v);
                }
                acc
            },
        )
        .reduce(
            || vec![ExactSum::new(); nq],
            |mut a, b| {
                for (x, y) in a.iter_mut().zip(&b) {
                    x.merge(y);
                }
                a
            },
        )
}

/// Joins every rank's `sums` into the whole run's, on every rank, and sums `extra`
/// over the ranks in the same message (values that add exactly: each from one rank,
/// or integers). One collective; nothing on one process.
pub fn reduce_exact(part: Option<&Part>, sums: &mut [ExactSum], extra: &mut [f64]) {
    if part.is_none() {
        return;
    }
    let mut words = Vec::with_capacity(sums.len() * ExactSum::WORDS + extra.len());
    for s in sums.iter() {
        s.to_words(&mut words);
    }
    words.extend_from_slice(extra);
    ops::all_sum(&mut words);
    for (s, w) in sums.iter_mut().zip(words.chunks(ExactSum::WORDS)) {
        *s = ExactSum::from_words(w);
    }
    let at = sums.len() * ExactSum::WORDS;
    extra.copy_from_slice(&words[at..]);
}

/// `Σ_i f(q, i)` over every slot, for each quantity `q < nq`, with the summation tree of
/// [`crate::numeric::sum_by`]: chunks of 4,096 slots, each summed in slot
/// order, then the chunk sums in order. On several ranks each chunk is summed by the
/// rank its first slot belongs to; a chunk that runs into the next rank's slots gets
/// their terms from that rank (one message of at most 4,095 × `nq` values), so the
/// result is the one-process sum to the bit. ADR's damping estimate is sensitive
/// enough to its rounding that a different tree changes where it stops (the coupled
/// plate in tension took 405 instead of 517 iterations and ended 4× less accurate), so
/// this keeps the tree the solver was validated with.
pub fn chunk_sums(
    part: Option<&Part>,
    slots: usize,
    nq: usize,
    f: impl Fn(usize, usize) -> f64 + Sync + Send,
) -> Vec<f64> {
    match part {
        None => range_chunk_sums(None, slots, |_| 0..slots, nq, f),
        Some(p) => range_chunk_sums(Some(p), slots, |r| p.dec.owned(r), nq, f),
    }
}

/// [`chunk_sums`] over any index space `0..n` split in contiguous ranges, rank `r`
/// holding the terms of `owned(r)` (the free unknowns of a distributed static solve,
/// say). A chunk may cross into the next rank but no further: every rank that has a
/// next one must own the rest of the chunk its range starts in
/// ([`chunk_tree_fits`]).
pub fn range_chunk_sums(
    part: Option<&Part>,
    n: usize,
    owned: impl Fn(usize) -> Range<usize>,
    nq: usize,
    f: impl Fn(usize, usize) -> f64 + Sync + Send,
) -> Vec<f64> {
    use crate::numeric::{sum_by, CHUNK};
    use rayon::prelude::*;
    let Some(p) = part else {
        return (0..nq).map(|q| sum_by(n, |i| f(q, i))).collect();
    };
    let own = owned(p.rank);
    // The terms of the previous rank's last chunk that lie here.
    let head = own.start..(own.start.div_ceil(CHUNK) * CHUNK).min(own.end);
    let first = own.start.div_ceil(CHUNK);
    let end = own.end.div_ceil(CHUNK);
    let tail_len = (end * CHUNK).min(n).saturating_sub(own.end);
    let sent: Vec<f64> = (0..nq)
        .flat_map(|q| head.clone().map(move |i| (q, i)))
        .map(|(q, i)| f(q, i))
        .collect();
    let tail = ops::pass_down(p, &sent, nq * tail_len);
    let local: Vec<f64> = (0..nq)
        .flat_map(|q| (first..end).map(move |c| (q, c)))
        .collect::<Vec<_>>()
        .into_par_iter()
        .map(|(q, c)| {
            let (lo, hi) = (c * CHUNK, ((c + 1) * CHUNK).min(n));
            let mine = (lo..hi.min(own.end)).map(|i| f(q, i));
            let theirs = if hi > own.end {
                &tail[q * tail_len..(q + 1) * tail_len]
            } else {
                &tail[0..0]
            };
            mine.chain(theirs.iter().copied()).sum()
        })
        .collect();
    let chunks = |r: usize| {
        let o = owned(r);
        o.end.div_ceil(CHUNK) - o.start.div_ceil(CHUNK)
    };
    let counts: Vec<usize> = (0..p.dec.ranks).map(|r| nq * chunks(r)).collect();
    let all = ops::gather_vec(&local, &counts);
    let mut ordered: Vec<Vec<f64>> = vec![Vec::new(); nq];
    let mut at = 0;
    for r in 0..p.dec.ranks {
        let n = chunks(r);
        for list in ordered.iter_mut() {
            list.extend_from_slice(&all[at..at + n]);
            at += n;
        }
    }
    ordered.iter().map(|l| l.iter().sum()).collect()
}

/// `Σ` of per-row totals, for rows of `row_len` slots: `totals(rows)` gives the totals
/// of the rows in `rows`, each summed on its own, and they are added exactly
/// ([`ExactSum`]). On several ranks each rank gives its own rows' and one reduction
/// joins them: the one-process sum to the bit, in slabs or pencils. Collective.
pub fn row_sum(
    part: Option<&Part>,
    slots: usize,
    row_len: usize,
    totals: impl Fn(Range<usize>) -> Vec<f64>,
) -> f64 {
    let mut acc = [ExactSum::new()];
    for rows in own_rows(part, slots, row_len) {
        for t in totals(rows) {
            acc[0].add(t);
        }
    }
    reduce_exact(part, &mut acc, &mut []);
    acc[0].value()
}

/// Whether contiguous ranges `owned` (in rank order) suit [`range_chunk_sums`]: no
/// 4,096-term chunk spans more than two ranks. The bond sweep's slabs hold at least
/// that many slots, so a slot split always fits; a split of the free unknowns can
/// fail only where a rank owns almost none.
pub fn chunk_tree_fits(owned: &[Range<usize>]) -> bool {
    use crate::numeric::CHUNK;
    owned
        .iter()
        .take(owned.len().saturating_sub(1))
        .all(|o| o.end >= o.start.div_ceil(CHUNK) * CHUNK)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn row_sums_do_not_depend_on_the_split() {
        let row_len = 37;
        let x: Vec<f64> = (0..row_len * 271)
            .map(|i| ((i * 7919) % 1000) as f64 * 1e-3 + 1e-9)
            .collect();
        let rows = x.len() / row_len;
        let sum = |runs: &[Range<usize>]| {
            row_exact_sums(
                runs,
                row_len,
                2,
                |q, i| if q == 0 { x[i] * x[i] } else { -x[i] },
            )
        };
        let whole = sum(std::slice::from_ref(&(0..rows)));
        // Any rows in any pieces, joined exactly: pencils cut each plane's rows.
        for parts in 1..=5 {
            let mut joined = vec![ExactSum::new(); 2];
            for p in 0..parts {
                let runs: Vec<Range<usize>> = (p..rows).step_by(parts).map(|r| r..r + 1).collect();
                for (j, s) in joined.iter_mut().zip(sum(&runs)) {
                    j.merge(&s);
                }
            }
            for (j, w) in joined.iter().zip(&whole) {
                assert_eq!(j.value().to_bits(), w.value().to_bits());
            }
        }
        let plain: f64 = x.iter().map(|v| v * v).sum();
        assert!((whole[0].value() - plain).abs() <= 1e-12 * plain);
    }
}
