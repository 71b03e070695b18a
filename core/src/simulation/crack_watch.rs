//! Crack tracking for 2D runs with segment pre-cracks (observe::crack), as the run
//! loops see it: the tracker, the node positions it needs, its summary section.

use super::summary::{CrackSummary, TipSummary};
use crate::case::CaseSpec;
use crate::coupling::Model;
use crate::distributed::{ops, Part};

/// The Rayleigh speed (m/s) of `model`'s material in its setting.
fn rayleigh<const D: usize>(model: &Model<D>) -> f64 {
    crate::material::rayleigh_speed(
        model.setting,
        model.material.youngs_modulus,
        model.material.poisson_ratio,
        model.material.density,
    )
}

/// Crack tracking for 2D runs with segment pre-cracks (observe::crack).
pub(super) struct CrackWatch {
    pub(super) tracker: Option<crate::observe::crack::CrackTracker>,
    nodes: Vec<usize>,
    xy: Vec<[f64; 2]>,
    centre: [f64; 2],
    /// An explicit run: time is physical, so the tips' speeds are measured.
    dynamic: bool,
    /// The horizon (m), for the branch test.
    horizon: f64,
    /// The material's Rayleigh speed (m/s), reported beside an explicit run's tip speeds.
    rayleigh_m_s: f64,
    /// On several ranks, each holding its part: the own slots cracked at the start.
    /// Every rank then sends rank 0 only its points cracked since, and rank 0's
    /// tracker holds no per-node list.
    spread: Option<(Part, Vec<usize>)>,
}

impl CrackWatch {
    pub(super) fn new<const D: usize>(case: &CaseSpec, model: &Model<D>) -> Self {
        if !Self::wanted::<D>(case) {
            return Self::none();
        }
        // Graded FEM brings lattice nodes in as it refines ahead of a crack: watch every
        // slot of the body, so that the tracker sees the points a crack reaches later.
        let nodes: Vec<usize> = match &model.graded {
            Some(g) => (0..model.slots()).filter(|&i| g.in_body[i]).collect(),
            None => model.nodes().collect(),
        };
        let xy: Vec<[f64; 2]> = nodes
            .iter()
            .map(|&i| {
                let p = model.position(i);
                [p[0], p[1]]
            })
            .collect();
        let damage = model.damage();
        let d0: Vec<f64> = nodes.iter().map(|&i| damage[i]).collect();
        Self::over(
            case,
            (nodes, xy, &d0),
            model.grid.spacing,
            (model.horizon, rayleigh(model)),
        )
    }

    /// The tracker of a point set that is no lattice (a mesh's nodes): the points `xy`
    /// (m) with damage `d0` at the start, indices `0..` into the damage later updates
    /// pass; `spacing` (m) sets the fit radius, `horizon` (m) the branch test, and
    /// `rayleigh_m_s` is reported beside an explicit run's tip speeds.
    pub(super) fn on_points(
        case: &CaseSpec,
        (xy, d0): (Vec<[f64; 2]>, &[f64]),
        spacing: f64,
        (horizon, rayleigh_m_s): (f64, f64),
    ) -> Self {
        if !case.cracks.iter().any(|c| c.segment().is_some()) {
            return Self::none();
        }
        let nodes = (0..xy.len()).collect();
        Self::over(case, (nodes, xy, d0), spacing, (horizon, rayleigh_m_s))
    }

    fn over(
        case: &CaseSpec,
        (nodes, xy, d0): (Vec<usize>, Vec<[f64; 2]>, &[f64]),
        spacing: f64,
        (horizon, rayleigh_m_s): (f64, f64),
    ) -> Self {
        let segs: Vec<([f64; 2], [f64; 2])> =
            case.cracks.iter().filter_map(|c| c.segment()).collect();
        let (lo, hi) = xy
            .iter()
            .fold(([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]), |(l, h), p| {
                (
                    [l[0].min(p[0]), l[1].min(p[1])],
                    [h[0].max(p[0]), h[1].max(p[1])],
                )
            });
        let centre = [0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1])];
        let tracker = crate::observe::crack::CrackTracker::new(&segs, &xy, d0, spacing);
        Self {
            tracker: Some(tracker),
            nodes,
            xy,
            centre,
            dynamic: case.solver.kind == "explicit",
            horizon,
            rayleigh_m_s,
            spread: None,
        }
    }

    /// The tracker of a run split across ranks, each holding its part: rank 0 tracks,
    /// from the points each rank sends it (its own nodes cracked since the start, in
    /// slot order), which are the points the one-process tracker looks at, in the same
    /// order: the same tips, angles and speeds. Collective; `None` tracker on a case
    /// with nothing to track.
    pub(super) fn spread<const D: usize>(case: &CaseSpec, model: &Model<D>, part: &Part) -> Self {
        if !Self::wanted::<D>(case) {
            return Self::none();
        }
        let segs: Vec<([f64; 2], [f64; 2])> =
            case.cracks.iter().filter_map(|c| c.segment()).collect();
        let tracker = crate::observe::crack::CrackTracker::new(&segs, &[], &[], model.grid.spacing);
        let own = part.owned();
        let damage = model.damage();
        let own_nodes = || model.nodes().filter(|i| own.contains(i));
        let initial: Vec<usize> = own_nodes()
            .filter(|&i| damage[i] >= crate::observe::crack::THRESHOLD)
            .collect();
        // The body's centre, from the bounds of every rank's nodes.
        let mut bounds = [f64::NEG_INFINITY; 4];
        for i in own_nodes() {
            let p = model.position(i);
            bounds = [
                bounds[0].max(-p[0]),
                bounds[1].max(-p[1]),
                bounds[2].max(p[0]),
                bounds[3].max(p[1]),
            ];
        }
        ops::all_max(&mut bounds);
        let centre = [
            0.5 * (-bounds[0] + bounds[2]),
            0.5 * (-bounds[1] + bounds[3]),
        ];
        Self {
            tracker: part.is_root().then_some(tracker),
            nodes: Vec::new(),
            xy: Vec::new(),
            centre,
            dynamic: case.solver.kind == "explicit",
            horizon: model.horizon,
            rayleigh_m_s: rayleigh(model),
            spread: Some((part.clone(), initial)),
        }
    }

    /// Whether this is a [`Self::spread`] tracker: its rows and summary are collective.
    pub(super) fn is_spread(&self) -> bool {
        self.spread.is_some()
    }

    /// The positions of this rank's own nodes past the threshold in `damage` (per
    /// slot), those cracked at the start included or not, gathered on rank 0 in slot
    /// order.
    fn gather_cracked<const D: usize>(
        &self,
        model: &Model<D>,
        damage: &[f64],
        with_initial: bool,
    ) -> Vec<[f64; 2]> {
        let Some((part, initial)) = &self.spread else {
            return Vec::new();
        };
        let own = part.owned();
        let threshold = crate::observe::crack::THRESHOLD;
        let mut local = Vec::new();
        for i in model.nodes().filter(|i| own.contains(i)) {
            if damage[i] >= threshold && (with_initial || initial.binary_search(&i).is_err()) {
                let p = model.position(i);
                local.extend([p[0], p[1]]);
            }
        }
        let counts: Vec<usize> = ops::gather_vec(&[local.len() as f64], &vec![1; part.dec.ranks])
            .iter()
            .map(|&n| n as usize)
            .collect();
        ops::gather_root(&local, &counts)
            .chunks(2)
            .map(|p| [p[0], p[1]])
            .collect()
    }

    /// [`Self::update`] of a [`Self::spread`] tracker, `damage` per slot. Collective;
    /// the row's columns on rank 0.
    pub(super) fn update_spread<const D: usize>(
        &mut self,
        model: &Model<D>,
        damage: &[f64],
        (step, t, broken): (u64, f64, u64),
    ) -> Vec<f64> {
        let xy = self.gather_cracked(model, damage, false);
        let Some(tr) = self.tracker.as_mut() else {
            return Vec::new();
        };
        tr.update(step, t, &xy, &vec![1.0; xy.len()], broken);
        self.tip_columns(t)
    }

    /// [`Self::summary`] of a [`Self::spread`] tracker, `damage` per slot. Collective;
    /// `Some` on rank 0.
    pub(super) fn summary_spread<const D: usize>(
        &self,
        model: &Model<D>,
        history: &crate::io::Table,
        damage: &[f64],
    ) -> Option<CrackSummary> {
        let fresh = self.gather_cracked(model, damage, false);
        let cracked = self.gather_cracked(model, damage, true);
        let ones = vec![1.0; fresh.len()];
        self.summary_of(history, (&fresh, &ones), cracked)
    }

    /// Whether a run of `case` in `D` dimensions tracks crack tips: 2D, with segment
    /// pre-cracks.
    fn wanted<const D: usize>(case: &CaseSpec) -> bool {
        D == 2 && case.cracks.iter().any(|c| c.segment().is_some())
    }

    /// No tracking: the case has nothing to track, or this rank leaves it to rank 0.
    pub(super) fn none() -> Self {
        Self {
            tracker: None,
            nodes: Vec::new(),
            xy: Vec::new(),
            centre: [0.0; 2],
            dynamic: false,
            horizon: 0.0,
            rayleigh_m_s: 0.0,
            spread: None,
        }
    }

    pub(super) fn columns(&self) -> Vec<String> {
        let n = self.tracker.as_ref().map_or(0, |t| t.tips.len());
        let mut c: Vec<String> = (0..n)
            .flat_map(|k| [format!("tip{k}_x_m"), format!("tip{k}_y_m")])
            .collect();
        if self.dynamic {
            c.extend((0..n).map(|k| format!("tip{k}_speed_m_s")));
        }
        c
    }

    /// The history row's tip columns after step `step` at time or load factor `t`;
    /// `damage` is the model's per-slot damage (the row's caller has it already).
    pub(super) fn update(&mut self, damage: &[f64], step: u64, t: f64, broken: u64) -> Vec<f64> {
        if self.tracker.is_none() {
            return Vec::new();
        }
        let d: Vec<f64> = self.nodes.iter().map(|&i| damage[i]).collect();
        self.update_nodes(&d, step, t, broken)
    }

    /// [`Self::update`] from the damage `d` of the watched nodes, in their order.
    fn update_nodes(&mut self, d: &[f64], step: u64, t: f64, broken: u64) -> Vec<f64> {
        let Some(tr) = self.tracker.as_mut() else {
            return Vec::new();
        };
        tr.update(step, t, &self.xy, d, broken);
        self.tip_columns(t)
    }

    /// The tip columns of a history row at time `t` (s), from the tracker's latest state.
    fn tip_columns(&self, t: f64) -> Vec<f64> {
        let Some(tr) = self.tracker.as_ref() else {
            return Vec::new();
        };
        let mut row: Vec<f64> = tr
            .tips
            .iter()
            .flat_map(|tip| tip.path.last().map_or([f64::NAN, f64::NAN], |p| p.2))
            .collect();
        if self.dynamic {
            row.extend((0..tr.tips.len()).map(|k| tr.speed(k, t)));
        }
        row
    }

    /// `crack.*` keys: initiation, tips with their angles, and how far the cracked set
    /// is from point symmetry about the body's centre.
    /// The tips' largest speeds come from `history`'s speed columns, so that a resumed
    /// run reports the whole run's.
    pub(super) fn summary<const D: usize>(
        &self,
        model: &Model<D>,
        history: &crate::io::Table,
    ) -> Option<CrackSummary> {
        self.tracker.as_ref()?;
        let damage = model.damage();
        let d: Vec<f64> = self.nodes.iter().map(|&i| damage[i]).collect();
        self.summary_nodes(history, &d)
    }

    /// [`Self::summary`] of an [`Self::on_points`] tracker from the points' damage now.
    pub(super) fn summary_points(
        &self,
        history: &crate::io::Table,
        damage: &[f64],
    ) -> Option<CrackSummary> {
        self.tracker.as_ref()?;
        let d: Vec<f64> = self.nodes.iter().map(|&i| damage[i]).collect();
        self.summary_nodes(history, &d)
    }

    /// [`Self::summary`] from the damage `d` of the watched nodes, in their order.
    fn summary_nodes(&self, history: &crate::io::Table, d: &[f64]) -> Option<CrackSummary> {
        let tr = self.tracker.as_ref()?;
        let cracked: Vec<[f64; 2]> = self
            .xy
            .iter()
            .zip(d)
            .filter(|(_, &v)| v >= tr.threshold)
            .map(|(p, _)| *p)
            .collect();
        self.summary_of(history, (&self.xy, d), cracked)
    }

    /// The summary from the points `xy` with damage `d` that the tracker reads, and
    /// every cracked point (cracked at the start or since), in node order.
    fn summary_of(
        &self,
        history: &crate::io::Table,
        (xy, d): (&[[f64; 2]], &[f64]),
        cracked: Vec<[f64; 2]>,
    ) -> Option<CrackSummary> {
        let tr = self.tracker.as_ref()?;
        let tips: Vec<TipSummary> = tr
            .tips
            .iter()
            .enumerate()
            .map(|(k, tip)| TipSummary {
                origin_m: tip.origin.to_vec(),
                initiation_angle_deg: tr.initiation_angle(k, xy, d),
                final_position_m: tip.path.last().map(|p| p.2.to_vec()),
                growth_start_step: tip.path.first().map(|p| p.0),
                branch_point_m: tr.branch_point(k, xy, d, self.horizon).map(|p| p.to_vec()),
                max_speed_m_s: self.dynamic.then(|| {
                    history
                        .column(&format!("tip{k}_speed_m_s"))
                        .unwrap_or_default()
                        .into_iter()
                        .fold(0.0, f64::max)
                }),
            })
            .collect();
        let branched = tips.iter().any(|t| t.branch_point_m.is_some());
        let max_tip_speed_m_s = self.dynamic.then(|| {
            tips.iter()
                .filter_map(|t| t.max_speed_m_s)
                .fold(0.0, f64::max)
        });
        // Point symmetry: for every cracked point, the distance from its mirror image
        // through the centre to the nearest cracked point.
        let mut worst = 0.0f64;
        for p in &cracked {
            let m = [2.0 * self.centre[0] - p[0], 2.0 * self.centre[1] - p[1]];
            let near = cracked
                .iter()
                .map(|q| ((q[0] - m[0]).powi(2) + (q[1] - m[1]).powi(2)).sqrt())
                .fold(f64::INFINITY, f64::min);
            worst = worst.max(near);
        }
        Some(CrackSummary {
            initiation_step: tr.initiation.map(|x| x.0),
            initiation_time_s: tr.initiation.map(|x| x.1),
            first_cracked_step: tr.first_cracked.map(|x| x.0),
            first_cracked_time_s: tr.first_cracked.map(|x| x.1),
            tips,
            cracked_points: cracked.len(),
            symmetry_max_distance_m: (!cracked.is_empty()).then_some(worst),
            initiation_angle_window_m: [tr.inner, tr.radius],
            branched,
            max_tip_speed_m_s,
            rayleigh_speed_m_s: self.dynamic.then_some(self.rayleigh_m_s),
        })
    }
}
