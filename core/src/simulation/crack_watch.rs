//! Crack tracking for 2D runs with segment pre-cracks (observe::crack), as the run
//! loops see it: the tracker, the node positions it needs, its summary section.

use super::summary::{CrackSummary, TipSummary};
use crate::case::CaseSpec;
use crate::coupling::Model;

/// Crack tracking for 2D runs with segment pre-cracks (observe::crack).
pub(super) struct CrackWatch {
    pub(super) tracker: Option<crate::observe::crack::CrackTracker>,
    nodes: Vec<usize>,
    xy: Vec<[f64; 2]>,
    centre: [f64; 2],
    /// An explicit run: time is physical, so the tips' speeds are measured.
    dynamic: bool,
}

impl CrackWatch {
    pub(super) fn new<const D: usize>(case: &CaseSpec, model: &Model<D>) -> Self {
        // Graded FEM brings lattice nodes in as it refines ahead of a crack: watch every
        // slot of the body, so that the tracker sees the points a crack reaches later.
        let nodes: Vec<usize> = match &model.graded {
            Some(g) => (0..model.slots()).filter(|&i| g.in_body[i]).collect(),
            None => model.nodes().collect(),
        };
        let segs: Vec<([f64; 2], [f64; 2])> =
            case.cracks.iter().filter_map(|c| c.segment()).collect();
        if D != 2 || segs.is_empty() {
            return Self {
                tracker: None,
                nodes,
                xy: Vec::new(),
                centre: [0.0; 2],
                dynamic: false,
            };
        }
        let xy: Vec<[f64; 2]> = nodes
            .iter()
            .map(|&i| {
                let p = model.grid.position(i);
                [p[0], p[1]]
            })
            .collect();
        let damage = model.damage();
        let d0: Vec<f64> = nodes.iter().map(|&i| damage[i]).collect();
        let (lo, hi) = xy
            .iter()
            .fold(([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]), |(l, h), p| {
                (
                    [l[0].min(p[0]), l[1].min(p[1])],
                    [h[0].max(p[0]), h[1].max(p[1])],
                )
            });
        let centre = [0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1])];
        let tracker = crate::observe::crack::CrackTracker::new(&segs, &xy, &d0, model.grid.spacing);
        Self {
            tracker: Some(tracker),
            nodes,
            xy,
            centre,
            dynamic: case.solver.kind == "explicit",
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
        let Some(tr) = self.tracker.as_mut() else {
            return Vec::new();
        };
        let d: Vec<f64> = self.nodes.iter().map(|&i| damage[i]).collect();
        tr.update(step, t, &self.xy, &d, broken);
        let mut row: Vec<f64> = tr
            .tips
            .iter()
            .flat_map(|tip| tip.path.last().map_or([f64::NAN, f64::NAN], |p| p.2))
            .collect();
        if self.dynamic {
            row.extend((0..tr.tips.len()).map(|k| tr.speed(k)));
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
        let tr = self.tracker.as_ref()?;
        let damage = model.damage();
        let d: Vec<f64> = self.nodes.iter().map(|&i| damage[i]).collect();
        let tips: Vec<TipSummary> = tr
            .tips
            .iter()
            .enumerate()
            .map(|(k, tip)| TipSummary {
                origin_m: tip.origin.to_vec(),
                initiation_angle_deg: tr.initiation_angle(k, &self.xy, &d),
                final_position_m: tip.path.last().map(|p| p.2.to_vec()),
                growth_start_step: tip.path.first().map(|p| p.0),
                branch_point_m: tr
                    .branch_point(k, &self.xy, &d, model.horizon)
                    .map(|p| p.to_vec()),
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
        let cracked: Vec<[f64; 2]> = self
            .xy
            .iter()
            .zip(&d)
            .filter(|(_, &v)| v >= tr.threshold)
            .map(|(p, _)| *p)
            .collect();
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
            rayleigh_speed_m_s: self.dynamic.then(|| {
                crate::material::rayleigh_speed(
                    model.setting,
                    model.material.youngs_modulus,
                    model.material.poisson_ratio,
                    model.material.density,
                )
            }),
        })
    }
}
