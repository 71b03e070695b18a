//! The checkpoint sections the explicit and quasi-static runs share: the kinematic
//! state and bond bits, the history rows, the crack tracker; and the pieces of a
//! distributed run's checkpoint.
//!
//! On one process the per-slot fields are in `checkpoint.bin` itself. On several
//! ranks each rank writes the fields of its own slots to its piece,
//! `checkpoint/step_N_rR.bin` (a checkpoint file of its own: header, CRC-32), and
//! rank 0 writes `checkpoint.bin` with everything else and a manifest in place of the
//! fields: the step, each piece's slot runs, length and CRC-32. A piece is written
//! before the manifest that names it and removed only after a newer manifest is in
//! place, so a run killed while writing leaves the previous checkpoint whole. Resuming,
//! a process reads the pieces that overlap the slots its model holds (all of them on
//! one process, a rank's part and halo on several), so any rank count (one process
//! included) continues the run and no rank holds more than its part.

use super::crack_watch::CrackWatch;
use super::RunError;
use crate::coupling::Model;
use crate::distributed::{ops, Part};
use crate::io::checkpoint::{
    crc_of_file, CheckpointError, Decoder, Encoder, FieldSource, PieceReader,
};
use crate::io::Table;
use crate::solver::State;
use std::ops::Range;
use std::path::{Path, PathBuf};

/// The folder of a distributed checkpoint's pieces, in the output folder.
pub const PIECES: &str = "checkpoint";

/// One rank's piece, as the manifest records it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(super) struct Piece {
    /// The slots it holds, as ascending disjoint runs (one in a slab split, one a
    /// plane in a pencil split).
    pub runs: Vec<Range<usize>>,
    /// The file's length (bytes) and CRC-32.
    pub len: u64,
    pub crc: u32,
}

/// Where a distributed checkpoint's fields are: one piece per rank.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(super) struct Manifest {
    /// The step (or load step) the pieces were written at; it names their files.
    pub tag: u64,
    pub pieces: Vec<Piece>,
}

impl Manifest {
    /// The file of rank `rank`'s piece at `tag`.
    pub fn path(dir: &Path, tag: u64, rank: usize) -> PathBuf {
        dir.join(PIECES).join(format!("step_{tag:09}_r{rank}.bin"))
    }

    /// Every piece's file.
    pub fn files(&self, dir: &Path) -> Vec<PathBuf> {
        (0..self.pieces.len())
            .map(|r| Self::path(dir, self.tag, r))
            .collect()
    }

    fn put(&self, e: &mut Encoder) {
        e.u64(self.tag);
        e.u64(self.pieces.len() as u64);
        for p in &self.pieces {
            put_runs(e, &p.runs);
            e.u64(p.len);
            e.u64(p.crc as u64);
        }
    }

    fn get(d: &mut Decoder, slots: usize) -> Result<Self, CheckpointError> {
        let tag = d.u64()?;
        let n = d.u64()? as usize;
        let mut pieces = Vec::new();
        for _ in 0..n {
            let runs = get_runs(d, slots)?;
            pieces.push(Piece {
                runs,
                len: d.u64()?,
                crc: d.u64()? as u32,
            });
        }
        // The pieces' runs, in slot order, must tile the lattice.
        let mut all: Vec<&Range<usize>> = pieces.iter().flat_map(|p| &p.runs).collect();
        all.sort_by_key(|r| r.start);
        let mut next = 0;
        for r in all {
            if r.start != next {
                break;
            }
            next = r.end;
        }
        if next != slots {
            return Err(CheckpointError(
                "the checkpoint's pieces do not cover the case's lattice".into(),
            ));
        }
        Ok(Self { tag, pieces })
    }
}

fn put_runs(e: &mut Encoder, runs: &[Range<usize>]) {
    e.u64(runs.len() as u64);
    for r in runs {
        e.u64(r.start as u64);
        e.u64(r.end as u64);
    }
}

/// Runs as [`put_runs`] wrote them: ascending, disjoint, within `0..slots`.
fn get_runs(d: &mut Decoder, slots: usize) -> Result<Vec<Range<usize>>, CheckpointError> {
    let n = d.u64()? as usize;
    let mut runs = Vec::new();
    let mut last = 0;
    for _ in 0..n.min(slots + 1) {
        let (a, b) = (d.u64()? as usize, d.u64()? as usize);
        if a < last || b < a || b > slots {
            return Err(CheckpointError(
                "the checkpoint's pieces do not cover the case's lattice".into(),
            ));
        }
        last = b;
        runs.push(a..b);
    }
    if runs.len() != n {
        return Err(CheckpointError(
            "the checkpoint's pieces do not cover the case's lattice".into(),
        ));
    }
    Ok(runs)
}

/// Every rank writes its piece at `tag`: a header naming it, then what `fields`
/// writes of its own slots. Returns the manifest (on every rank), or the first
/// failure (on every rank: they agree before going on).
pub(super) fn write_pieces(
    dir: &Path,
    hash: u64,
    part: &Part,
    tag: u64,
    mut fields: impl FnMut(&mut Encoder, Range<usize>),
) -> Result<Manifest, RunError> {
    let own = part.owned_runs();
    let mut e = Encoder::new(hash);
    for v in [tag, part.rank as u64, part.dec.ranks as u64] {
        e.u64(v);
    }
    put_runs(&mut e, own);
    for run in own {
        fields(&mut e, run.clone());
    }
    let bytes = e.finish();
    let path = Manifest::path(dir, tag, part.rank);
    let written = std::fs::create_dir_all(dir.join(PIECES))
        .map_err(|e| RunError::Io(dir.join(PIECES), e))
        .and_then(|_| super::write(&path, &bytes));
    if !ops::agree(written.is_ok()) {
        written?;
        return Err(RunError::Checkpoint(format!(
            "another rank could not write its checkpoint piece in {}",
            dir.join(PIECES).display()
        )));
    }
    let mine = [bytes.len() as f64, crc32fast::hash(&bytes) as f64];
    let all = ops::gather_vec(&mine, &vec![2; part.dec.ranks]);
    Ok(Manifest {
        tag,
        pieces: (0..part.dec.ranks)
            .map(|r| Piece {
                runs: part.dec.owned_runs(r),
                len: all[2 * r] as u64,
                crc: all[2 * r + 1] as u32,
            })
            .collect(),
    })
}

/// Reads the pieces `m` lists that hold slots in `keep` (the slots this process's
/// model holds: all of them on one process, a rank's part on several), checking each
/// against the manifest, and hands `fields` the reader at its fields and its slot
/// range. A rank of a resumed run reads the pieces its part overlaps only, its own
/// and its neighbours', whatever the rank count that wrote them, and streams each from
/// disk (its CRC-32 checked in a first pass), so that no piece is held whole.
pub(super) fn read_pieces(
    dir: &Path,
    hash: u64,
    m: &Manifest,
    keep: &[Range<usize>],
    mut fields: impl FnMut(&mut PieceReader, Range<usize>) -> Result<(), CheckpointError>,
) -> Result<(), CheckpointError> {
    let ranks = m.pieces.len() as u64;
    let overlaps = |a: &Range<usize>| keep.iter().any(|k| a.start < k.end && k.start < a.end);
    for (r, p) in m.pieces.iter().enumerate() {
        if !p.runs.iter().any(overlaps) {
            continue;
        }
        let path = Manifest::path(dir, m.tag, r);
        let (len, crc) = crc_of_file(&path).map_err(|e| {
            CheckpointError(format!("cannot read the piece {}: {e}", path.display()))
        })?;
        if len != p.len || crc != p.crc {
            return Err(CheckpointError(format!(
                "the piece {} is not the one checkpoint.bin lists (damaged, or from another checkpoint): start the run again, or resume from a good copy of the folder",
                path.display()
            )));
        }
        let mut d = PieceReader::open(&path, hash)
            .map_err(|e| CheckpointError(format!("{}: {e}", path.display())))?;
        let mut head = vec![d.u64()?, d.u64()?, d.u64()?, d.u64()?];
        for _ in 0..head[3].min(p.runs.len() as u64) {
            head.extend([d.u64()?, d.u64()?]);
        }
        let mut want = vec![m.tag, r as u64, ranks, p.runs.len() as u64];
        want.extend(p.runs.iter().flat_map(|x| [x.start as u64, x.end as u64]));
        if head != want {
            return Err(CheckpointError(format!(
                "the piece {} belongs to another checkpoint",
                path.display()
            )));
        }
        for run in &p.runs {
            fields(&mut d, run.clone())?;
        }
    }
    Ok(())
}

/// An adaptive model's summary counters, in the order a checkpoint holds them: one
/// list for writing and (as the target of an assignment) for reading them back.
macro_rules! adaptive_counts {
    ($a:expr) => {
        [
            $a.switched,
            $a.events,
            $a.opened,
            $a.breaks_at_switch,
            $a.evaluations,
            $a.refinements,
        ]
    };
}

/// The same for its summary figures.
macro_rules! adaptive_figures {
    ($a:expr) => {
        [$a.max_force_jump, $a.max_trigger_ratio, $a.min_fem_distance]
    };
}

/// What a checkpoint saves of a run's kinematics: the model (its layout and bond words)
/// and the state (u, v, f_int and, for explicit runs, f_ext).
pub(super) struct Kinematics<'a, const D: usize> {
    pub(super) model: &'a Model<D>,
    pub(super) s: &'a State<D>,
    /// Whether f_ext is saved (explicit runs).
    pub(super) f_ext: bool,
}

impl<const D: usize> Kinematics<'_, D> {
    /// The fields and the bond words of the slots `range`.
    pub(super) fn put_fields(&self, e: &mut Encoder, range: Range<usize>) {
        let (model, s) = (self.model, self.s);
        for d in 0..D {
            e.f64s(&s.u[d][range.clone()]);
            e.f64s(&s.v[d][range.clone()]);
            e.f64s(&s.f_int[d][range.clone()]);
            // Empty where no load needs it.
            if self.f_ext {
                e.f64s(s.f_ext[d].get(range.clone()).unwrap_or_default());
            }
        }
        for plane in model.bonds.state.words.chunks(model.slots()) {
            e.u64s(&plane[range.clone()]);
        }
    }

    /// The model's layout (an adaptive model's switched nodes and graded mesh), then the
    /// fields: inline on one process, a manifest of the ranks' pieces on several.
    pub(super) fn put_state(&self, e: &mut Encoder, pieces: Option<&Manifest>) {
        let model = self.model;
        // An adaptive model's layout before its bond words: restoring must switch the
        // same nodes first, or their bits would be reopened over the saved ones.
        if let Some(a) = &model.adaptive {
            // The slots whose flag is set, as ascending indices.
            let set = |flags: &[bool]| -> Vec<u64> {
                (0..model.slots())
                    .filter(|&i| flags[i])
                    .map(|i| i as u64)
                    .collect()
            };
            e.u64s(&set(&a.switched_mask));
            if let Some(g) = &model.graded {
                e.u64s(&set(&g.keep));
                e.u64s(&g.built_from.iter().map(|&i| i as u64).collect::<Vec<_>>());
            }
            // The summary's counters too: a resumed run reports the whole run's.
            let onset = a.unknowns_at_onset.map_or(u64::MAX, |n| n as u64);
            for x in adaptive_counts!(a).into_iter().chain([onset]) {
                e.u64(x);
            }
            for x in adaptive_figures!(a) {
                e.f64(x);
            }
        }
        match pieces {
            None => {
                e.u64(0);
                self.put_fields(e, 0..model.slots());
            }
            Some(m) => {
                e.u64(1);
                m.put(e);
            }
        }
    }
}

/// Reads what [`Kinematics::put_fields`] wrote of the slots `range`, keeping those the model
/// holds (`model.bonds.held`): a part writes no page beyond its own.
pub(super) fn get_fields<const D: usize, F: FieldSource>(
    d: &mut F,
    model: &mut Model<D>,
    s: &mut State<D>,
    f_ext: bool,
    range: Range<usize>,
) -> Result<(), CheckpointError> {
    const LATTICE: &str = "the checkpoint's lattice differs from the case's";
    let keep = model.bonds.held_runs.clone();
    // An empty array (f_ext where no load needs it) was written empty.
    let into = |v: &mut Vec<f64>, d: &mut F| -> Result<(), CheckpointError> {
        match v.is_empty() {
            true => d.f64s_kept(&mut [], &(0..0), &[], LATTICE),
            false => d.f64s_kept(v, &range, &keep, LATTICE),
        }
    };
    for k in 0..D {
        into(&mut s.u[k], d)?;
        into(&mut s.v[k], d)?;
        into(&mut s.f_int[k], d)?;
        if f_ext {
            into(&mut s.f_ext[k], d)?;
        }
    }
    let slots = model.slots();
    const BONDS: &str = "the checkpoint's bonds differ from the case's";
    for plane in model.bonds.state.words.chunks_mut(slots) {
        d.u64s_kept(plane, &range, &keep, BONDS)?;
    }
    Ok(())
}

/// Reads what [`Kinematics::put_state`] wrote, checking it fits the case's lattice and bonds:
/// the fields themselves, or the manifest of the pieces that hold them (the caller
/// reads those with [`read_pieces`], then calls `Model::note_intact`).
pub(super) fn get_state<const D: usize>(
    d: &mut Decoder,
    model: &mut Model<D>,
    s: &mut State<D>,
    f_ext: bool,
) -> Result<Option<Manifest>, CheckpointError> {
    let slots = model.slots();
    if model.adaptive.is_some() {
        let switched = d.u64s()?;
        let nodes: Vec<usize> = switched.iter().map(|&i| i as usize).collect();
        let ok = model.adaptive.as_ref().is_some_and(|a| {
            nodes
                .iter()
                .all(|&i| i < slots && (a.switchable[i] || a.switched_mask[i]))
        });
        if !ok {
            return Err(CheckpointError(
                "the checkpoint's switched nodes are not the case's FEM nodes".into(),
            ));
        }
        if model.graded.is_some() {
            let keep = d.u64s()?;
            let built = d.u64s()?;
            if keep.iter().chain(&built).any(|&i| i as usize >= slots) {
                return Err(CheckpointError(
                    "the checkpoint's graded mesh is not the case's lattice".into(),
                ));
            }
            if let Some(g) = model.graded.as_mut() {
                g.keep = vec![false; slots];
                for &i in &keep {
                    g.keep[i as usize] = true;
                }
            }
            let mut fine = vec![false; slots];
            for &i in &built {
                fine[i as usize] = true;
            }
            model.rebuild_graded(&fine);
        }
        let fresh: Vec<usize> = nodes
            .into_iter()
            .filter(|&i| model.kind[i] == crate::lattice::NodeKind::Fem)
            .collect();
        model.switch_to_pd(&fresh);
        let counts = [d.u64()?, d.u64()?, d.u64()?, d.u64()?, d.u64()?, d.u64()?];
        let onset = d.u64()?;
        let figures = [d.f64()?, d.f64()?, d.f64()?];
        if let Some(a) = model.adaptive.as_mut() {
            adaptive_counts!(a) = counts;
            a.unknowns_at_onset = (onset != u64::MAX).then_some(onset as usize);
            adaptive_figures!(a) = figures;
        }
    }
    if d.u64()? == 1 {
        return Manifest::get(d, slots).map(Some);
    }
    get_fields(d, model, s, f_ext, 0..slots)?;
    model.note_intact();
    Ok(None)
}

pub(super) fn put_rows(e: &mut crate::io::checkpoint::Encoder, t: &Table) {
    e.u64(t.rows.len() as u64);
    for row in &t.rows {
        e.f64s(row);
    }
}

pub(super) fn get_rows(
    d: &mut crate::io::checkpoint::Decoder,
    t: &mut Table,
) -> Result<(), crate::io::checkpoint::CheckpointError> {
    let rows = d.u64()?;
    t.rows = (0..rows).map(|_| d.f64s()).collect::<Result<_, _>>()?;
    Ok(())
}

pub(super) fn put_tracker(e: &mut crate::io::checkpoint::Encoder, w: &CrackWatch) {
    use crate::io::checkpoint::Encoder;
    let opt = |e: &mut Encoder, v: Option<(u64, f64)>| match v {
        None => e.u64(0),
        Some((a, b)) => {
            e.u64(1);
            e.u64(a);
            e.f64(b);
        }
    };
    match &w.tracker {
        None => e.u64(0),
        Some(t) => {
            e.u64(1);
            // The points cracked at the start come from the case, and a resume
            // recomputes them for its own layout (one process keeps a list per node,
            // ranks their own): none are stored. Older checkpoints stored the list.
            e.bools(&[]);
            opt(e, t.initiation);
            opt(e, t.first_cracked);
            e.u64(t.tips.len() as u64);
            for tip in &t.tips {
                e.u64(tip.path.len() as u64);
                for p in &tip.path {
                    e.u64(p.0);
                    e.f64(p.1);
                    e.f64(p.2[0]);
                    e.f64(p.2[1]);
                }
            }
        }
    }
}

pub(super) fn get_tracker(
    d: &mut crate::io::checkpoint::Decoder,
    w: &mut CrackWatch,
) -> Result<(), crate::io::checkpoint::CheckpointError> {
    use crate::io::checkpoint::{CheckpointError, Decoder};
    let opt = |d: &mut Decoder| -> Result<Option<(u64, f64)>, CheckpointError> {
        Ok(if d.u64()? == 1 {
            Some((d.u64()?, d.f64()?))
        } else {
            None
        })
    };
    if d.u64()? == 1 {
        // The ranks of a split run read rank 0's tracker and drop it: rank 0 tracks.
        let mut dropped = None;
        let spread = w.is_spread();
        let t = match (w.tracker.as_mut(), spread) {
            (Some(t), _) => t,
            (None, true) => {
                dropped.insert(crate::observe::crack::CrackTracker::new(&[], &[], &[], 1.0))
            }
            (None, false) => {
                return Err(CheckpointError(
                    "crack tracking differs from the case's".into(),
                ))
            }
        };
        let _stored_by_older_versions = d.bools()?;
        t.initiation = opt(d)?;
        t.first_cracked = opt(d)?;
        let n = d.u64()? as usize;
        if !(spread && t.tips.is_empty()) && n != t.tips.len() {
            return Err(CheckpointError("crack tips differ from the case's".into()));
        }
        for k in 0..n {
            let m = d.u64()?;
            let path = (0..m)
                .map(|_| Ok((d.u64()?, d.f64()?, [d.f64()?, d.f64()?])))
                .collect::<Result<_, CheckpointError>>()?;
            if let Some(tip) = t.tips.get_mut(k) {
                tip.path = path;
            }
        }
    }
    Ok(())
}

/// After rank 0 wrote (`written`) the checkpoint.bin that lists `m`: every rank learns
/// the outcome, and rank 0 removes the pieces of older checkpoints.
pub(super) fn commit_pieces(
    dir: &Path,
    part: &Part,
    m: &Manifest,
    written: Result<(), RunError>,
) -> Result<(), RunError> {
    if !ops::agree(written.is_ok()) {
        written?;
        return Err(RunError::Checkpoint(format!(
            "rank 0 could not write {}",
            dir.join("checkpoint.bin").display()
        )));
    }
    if part.is_root() {
        let keep = m.files(dir);
        let old = std::fs::read_dir(dir.join(PIECES)).into_iter().flatten();
        for f in old.flatten().map(|e| e.path()) {
            if !keep.contains(&f) {
                let _ = std::fs::remove_file(f);
            }
        }
    }
    Ok(())
}

/// After a one-process run wrote an inline checkpoint: the pieces of a distributed one
/// it resumed from are no longer needed.
pub(super) fn drop_pieces(dir: &Path) {
    let _ = std::fs::remove_dir_all(dir.join(PIECES));
}
