//! The checkpoint sections the explicit and quasi-static runs share: the kinematic
//! state and bond bits, the history rows, the crack tracker.

use super::crack_watch::CrackWatch;
use crate::coupling::Model;
use crate::io::Table;
use crate::solver::State;

/// The kinematic state (u, v, f_int and, for explicit runs, f_ext) and the bond words.
pub(super) fn put_state<const D: usize>(
    e: &mut crate::io::checkpoint::Encoder,
    model: &Model<D>,
    s: &State<D>,
    f_ext: bool,
) {
    for d in 0..D {
        e.f64s(&s.u[d]);
        e.f64s(&s.v[d]);
        e.f64s(&s.f_int[d]);
        if f_ext {
            e.f64s(&s.f_ext[d]);
        }
    }
    // An adaptive model's layout before its bond words: restoring must switch the
    // same nodes first, or their bits would be reopened over the saved ones.
    if let Some(a) = &model.adaptive {
        let switched: Vec<u64> = (0..model.slots())
            .filter(|&i| a.switched_mask[i])
            .map(|i| i as u64)
            .collect();
        e.u64s(&switched);
        if let Some(g) = &model.graded {
            let keep: Vec<u64> = (0..model.slots())
                .filter(|&i| g.keep[i])
                .map(|i| i as u64)
                .collect();
            e.u64s(&keep);
            e.u64s(&g.built_from.iter().map(|&i| i as u64).collect::<Vec<_>>());
        }
        for x in [
            a.switched,
            a.events,
            a.opened,
            a.breaks_at_switch,
            a.evaluations,
        ] {
            e.u64(x);
        }
        for x in [a.max_force_jump, a.max_trigger_ratio, a.min_fem_distance] {
            e.f64(x);
        }
    }
    e.u64s(&model.bonds.state.words);
}

/// Reads what [`put_state`] wrote, checking it fits the case's lattice and bonds.
pub(super) fn get_state<const D: usize>(
    d: &mut crate::io::checkpoint::Decoder,
    model: &mut Model<D>,
    s: &mut State<D>,
    f_ext: bool,
) -> Result<(), crate::io::checkpoint::CheckpointError> {
    use crate::io::checkpoint::CheckpointError;
    let slots = model.slots();
    for k in 0..D {
        s.u[k] = d.f64s()?;
        s.v[k] = d.f64s()?;
        s.f_int[k] = d.f64s()?;
        if f_ext {
            s.f_ext[k] = d.f64s()?;
        }
        if s.u[k].len() != slots || s.v[k].len() != slots || s.f_int[k].len() != slots {
            return Err(CheckpointError(
                "the checkpoint's lattice differs from the case's".into(),
            ));
        }
    }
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
            .filter(|&i| model.kind[i] == crate::coupling::NodeKind::Fem)
            .collect();
        model.switch_to_pd(&fresh);
        let counts = [d.u64()?, d.u64()?, d.u64()?, d.u64()?, d.u64()?];
        let figures = [d.f64()?, d.f64()?, d.f64()?];
        if let Some(a) = model.adaptive.as_mut() {
            [
                a.switched,
                a.events,
                a.opened,
                a.breaks_at_switch,
                a.evaluations,
            ] = counts;
            [a.max_force_jump, a.max_trigger_ratio, a.min_fem_distance] = figures;
        }
    }
    let words = d.u64s()?;
    if words.len() != model.bonds.state.words.len() {
        return Err(CheckpointError(
            "the checkpoint's bonds differ from the case's".into(),
        ));
    }
    model.bonds.state.words = words;
    model.note_intact();
    Ok(())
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
            e.bools(&t.initial);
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
        let t = w
            .tracker
            .as_mut()
            .ok_or_else(|| CheckpointError("crack tracking differs from the case's".into()))?;
        t.initial = d.bools()?;
        t.initiation = opt(d)?;
        t.first_cracked = opt(d)?;
        let n = d.u64()? as usize;
        if n != t.tips.len() {
            return Err(CheckpointError("crack tips differ from the case's".into()));
        }
        for tip in t.tips.iter_mut() {
            let m = d.u64()?;
            tip.path = (0..m)
                .map(|_| Ok((d.u64()?, d.f64()?, [d.f64()?, d.f64()?])))
                .collect::<Result<_, CheckpointError>>()?;
        }
    }
    Ok(())
}
