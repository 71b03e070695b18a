//! This process's part of a split run.

use super::{Decomposition, Peer};
use std::ops::Range;

/// This process's part in a distributed run: the split and its rank.
#[derive(Clone, Debug)]
pub struct Part {
    /// The split.
    pub dec: Decomposition,
    /// This process's rank.
    pub rank: usize,
    /// Its own slots as runs ([`Decomposition::owned_runs`]), kept: the kicks read
    /// them every step.
    own: Vec<Range<usize>>,
    /// Its halo exchange in a pencil split ([`Decomposition::peers`]), kept for the
    /// same reason; empty in a slab split.
    peers: Vec<Peer>,
}

impl Part {
    /// Rank `rank`'s part of the split `dec`.
    pub fn new(dec: Decomposition, rank: usize) -> Self {
        Self {
            own: dec.owned_runs(rank),
            peers: dec.peers(rank),
            dec,
            rank,
        }
    }

    /// Whether this is rank 0, the one that writes the outputs.
    pub fn is_root(&self) -> bool {
        self.rank == 0
    }

    /// The slots this rank owns (in a pencil split, its block's span:
    /// [`Self::owned_runs`] gives its own).
    pub fn owned(&self) -> Range<usize> {
        self.dec.owned(self.rank)
    }

    /// The slots this rank owns, as ascending disjoint ranges.
    pub fn owned_runs(&self) -> &[Range<usize>] {
        &self.own
    }

    /// Its neighbours in a pencil split's halo exchange (empty in a slab split).
    pub fn peers(&self) -> &[Peer] {
        &self.peers
    }
}
