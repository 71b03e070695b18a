//! What a run reports: `summary.json` and `pdfem check`'s report as typed structs,
//! which the library returns and serde_json writes. Keys are the file's keys; a
//! quantity a run does not have (a static solve's time step, an explicit run's Krylov
//! iterations) is left out of the file, or written `null` where scripts expect the key.
//! Non-finite numbers (an infinite critical stretch: no fracture) are `null`.

use crate::case::CaseSpec;
use crate::coupling::Model;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// A finite number, or `None` (written `null`).
pub fn finite(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

/// The model's counts and constants, the head of every summary and check report.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelSummary {
    /// The case's name.
    pub case: String,
    /// 1, 2 or 3.
    pub dimension: usize,
    /// `"1d"`, `"plane-stress"`, `"plane-strain"` or `"3d"`.
    pub setting: String,
    /// `"bond-based"` or `"lps"`.
    #[serde(default = "bond_based")]
    pub formulation: String,
    /// `"constant"` or `"long-range"` (for LPS: the influence function).
    pub kernel: String,
    /// The bond loop's arithmetic: `"f64"` or `"f32"` (`model.precision`).
    #[serde(default = "f64_name")]
    pub precision: String,
    /// Nodes, PD points and FEM nodes together.
    pub nodes: usize,
    /// PD points.
    pub pd_points: usize,
    /// FEM nodes.
    pub fem_nodes: usize,
    /// Intact (node, offset) bonds at the start, pre-cracks cut.
    pub bonds: u64,
    /// FEM elements.
    pub elements: usize,
    /// Micromodulus constant c0 (N/m⁶ with the thickness or area folded in).
    pub micromodulus_c0: f64,
    /// Lattice calibration factors on c0 (1 when not calibrated).
    pub calibration_factors: Vec<f64>,
    /// Critical stretch s0 (–); `null` when bonds cannot break.
    pub critical_stretch: Option<f64>,
    /// The lattice's own fracture energy at this s0 over the continuum G0 that s0
    /// stands for (–), for cracks along a lattice axis, along the diagonal, and the
    /// orientation average (1 there with `material.s0_calibration = "lattice"`); `null`
    /// when bonds cannot break.
    pub lattice_fracture_energy_ratio: Option<crate::coupling::FractureEnergyRatios>,
    /// The stable time step the explicit solver obeys: the smaller of the two below (s).
    pub stable_time_step_s: Option<f64>,
    /// PD stable step (s); `null` without PD points.
    pub stable_time_step_pd_s: Option<f64>,
    /// FEM stable step (s); `null` without elements.
    pub stable_time_step_fem_s: Option<f64>,
    /// Where the PD points sit (`lattice.arrangement`, `lattice.seed`); a mesh case has
    /// none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lattice: Option<LatticeSummary>,
    /// A mesh case: the mesh.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mesh: Option<MeshSummary>,
}

/// The mesh of a mesh case (`geometry.mesh`).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MeshSummary {
    /// The file, as resolved.
    pub file: String,
    /// Elements of the body (FEM elements).
    pub elements: usize,
    /// Nodes that carry unknowns.
    pub nodes: usize,
    /// Element counts by type, e.g. `{"triangle": 1479}`.
    pub element_types: BTreeMap<String, usize>,
    /// The physical groups, by name, with their dimension.
    pub physical_groups: BTreeMap<String, usize>,
    /// What the moment correction of the PD points did, if the model has a PD region
    /// (with the LPS, the pair term's).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub moment_correction: Option<MomentSummary>,
    /// With the LPS, what the dilatation's own moment correction did.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub dilatation_correction: Option<MomentSummary>,
    /// With a PD region: the cracks in the final damage, largest first
    /// (crate::observe::crack_paths).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub crack_paths: Option<Vec<crate::observe::crack_paths::CrackPath>>,
}

/// The point arrangement of a run.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LatticeSummary {
    /// `"regular"` or `"perturbed"`.
    pub arrangement: String,
    /// The seed of a perturbed arrangement.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub seed: Option<u64>,
    /// Largest offset from the cell centre, in spacings.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub perturbation: Option<f64>,
    /// What the moment correction of a perturbed arrangement did (with the LPS, the
    /// pair term's).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub moment_correction: Option<MomentSummary>,
    /// With the LPS, what the dilatation's own moment correction did (its weights may
    /// be negative: docs/model.md §1.3).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub dilatation_correction: Option<MomentSummary>,
}

/// The moment correction's figures (crate::pd::irregular::MomentReport).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MomentSummary {
    /// PD points with a complete family, made free of ghost forces.
    pub constrained_points: usize,
    /// Conjugate-gradient iterations.
    pub iterations: usize,
    /// Moment error before and after, relative to the fourth moment's size (–).
    pub initial_residual: f64,
    /// See `initial_residual`.
    pub residual: f64,
    /// Smallest and largest bond factor ω (–).
    pub weight_range: [f64; 2],
}

impl LatticeSummary {
    /// The arrangement of `model`.
    pub fn of<const D: usize>(model: &Model<D>) -> Self {
        use crate::lattice::Arrangement;
        let (seed, perturbation) = match model.arrangement {
            Arrangement::Regular => (None, None),
            Arrangement::Perturbed { amplitude, seed } => (Some(seed), Some(amplitude)),
        };
        let summary = |r: crate::pd::irregular::MomentReport| MomentSummary {
            constrained_points: r.constrained,
            iterations: r.iterations,
            initial_residual: r.initial_residual,
            residual: r.residual,
            weight_range: [r.weight_range.0, r.weight_range.1],
        };
        let ir = model.bonds.irregular.as_ref();
        Self {
            arrangement: model.arrangement.name().to_string(),
            seed,
            perturbation,
            moment_correction: ir.and_then(|ir| ir.correction).map(summary),
            dilatation_correction: ir.and_then(|ir| ir.dilatation_correction).map(summary),
        }
    }
}

fn f64_name() -> String {
    "f64".into()
}

fn bond_based() -> String {
    "bond-based".to_string()
}

impl ModelSummary {
    /// The summary of `model`, with `bonds` intact bonds at the start.
    pub fn of<const D: usize>(case: &CaseSpec, model: &Model<D>, bonds: u64) -> Self {
        let (pd, fem) = model.counts();
        let ts = model.stable_time_step();
        Self {
            case: case.name.clone(),
            dimension: D,
            setting: model.setting.name().to_string(),
            formulation: model.formulation.name().to_string(),
            precision: model.bonds.precision().name().to_string(),
            kernel: model.kernel.name().to_string(),
            nodes: pd + fem,
            pd_points: pd,
            fem_nodes: fem,
            bonds,
            elements: model.element_count(),
            micromodulus_c0: model.c0,
            calibration_factors: model.calibration.to_vec(),
            critical_stretch: finite(model.critical_stretch),
            lattice_fracture_energy_ratio: model.critical_stretch.is_finite().then(|| {
                // The ratios are at equal s0; at the run's s0 they scale with s0².
                let s_cont =
                    model
                        .material
                        .critical_stretch(model.kernel, model.setting, model.horizon);
                let k = (model.critical_stretch / s_cont).powi(2);
                let r = model.fracture_energy_ratios();
                crate::coupling::FractureEnergyRatios {
                    axis: r.axis * k,
                    diagonal: r.diagonal * k,
                    mean: r.mean * k,
                }
            }),
            stable_time_step_s: finite(ts.limit()),
            stable_time_step_pd_s: finite(ts.pd),
            stable_time_step_fem_s: finite(ts.fem),
            lattice: Some(LatticeSummary::of(model)),
            mesh: None,
        }
    }
}

/// A reaction observer's peak, and the onset of fracture.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
pub struct ObserverSummary {
    /// Largest reaction over the history (N).
    #[serde(rename = "peak_N")]
    pub peak_n: f64,
    /// The step (load step of a quasi-static run, time step of an explicit one) of the
    /// history row that holds the peak; the first such row if several do.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub peak_step: Option<u64>,
    /// Mean displacement of the set at the peak (m), quasi-static runs.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub peak_displacement_m: Option<f64>,
    /// The reaction (N) in the last history row before the first bond breaks (the
    /// pre-cracks not counted): with implicit load steps exactly the load at the first
    /// break, which is where LEFM's onset is compared; with ADR load steps and explicit
    /// runs the row before it, at most one load step (or history interval) low.
    /// `Some(None)` (`null`) where no bond breaks; `None` (left out) in static solves.
    #[serde(rename = "onset_N", skip_serializing_if = "Option::is_none", default)]
    pub onset_n: Option<Option<f64>>,
    /// That row's step, reported as `onset_N` is.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub onset_step: Option<Option<u64>>,
}

/// How well an explicit run kept its energy balance (observe::EnergyLedger).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EnergyBalance {
    /// Largest `energy_error` of the history (–).
    pub max_relative_error: f64,
    /// The error at which a run is stopped (–).
    pub tolerance: f64,
}

/// One crack tip followed by the crack tracker.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TipSummary {
    /// The pre-crack end it grows from (m).
    pub origin_m: Vec<f64>,
    /// Direction of growth where it starts, from the pre-crack (degrees).
    pub initiation_angle_deg: Option<f64>,
    /// Where the tip ended (m).
    pub final_position_m: Option<Vec<f64>>,
    /// The step at which it started to grow.
    pub growth_start_step: Option<u64>,
    /// Where its crack split in two (m), if it did (observe::crack states the rule).
    pub branch_point_m: Option<Vec<f64>>,
    /// Its largest speed (m/s), explicit runs.
    pub max_speed_m_s: Option<f64>,
}

/// `crack`: initiation, tips, and how far the cracked set is from point symmetry.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CrackSummary {
    /// Step at which the crack started to grow from a pre-crack tip.
    pub initiation_step: Option<u64>,
    /// Time (s) or load factor (quasi-static) of initiation.
    pub initiation_time_s: Option<f64>,
    /// Step of the first newly cracked point anywhere.
    pub first_cracked_step: Option<u64>,
    /// Its time (s) or load factor.
    pub first_cracked_time_s: Option<f64>,
    /// The tips.
    pub tips: Vec<TipSummary>,
    /// Points whose damage reached the tracker's threshold.
    pub cracked_points: usize,
    /// Largest distance from a cracked point's mirror image (through the body's
    /// centre) to the nearest cracked point (m).
    pub symmetry_max_distance_m: Option<f64>,
    /// The annulus around each tip whose cracked points set its initiation angle:
    /// inner and outer radius (m), 2Δ and 10Δ.
    pub initiation_angle_window_m: [f64; 2],
    /// Whether any tip's crack split in two.
    pub branched: bool,
    /// The largest tip speed (m/s) of an explicit run (tip{k}_speed_m_s in history.csv).
    pub max_tip_speed_m_s: Option<f64>,
    /// The Rayleigh wave speed of the material in the model's setting (m/s), the bound
    /// a running crack's speed should stay below; explicit runs.
    pub rayleigh_speed_m_s: Option<f64>,
}

/// `reference`: errors against the analytical solution (uniaxial tension).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ReferenceErrors {
    /// The reference's type.
    #[serde(rename = "type")]
    pub kind: String,
    /// Largest pointwise relative error of u_x (–).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub max_rel_error_x: Option<f64>,
    /// Where it is (m).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub max_rel_error_x_at_m: Option<Vec<f64>>,
    /// Largest pointwise relative error of u_y (–).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub max_rel_error_y: Option<f64>,
    /// Where it is (m).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub max_rel_error_y_at_m: Option<Vec<f64>>,
    /// Largest pointwise relative error of u_z (–).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub max_rel_error_z: Option<f64>,
    /// Where it is (m).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub max_rel_error_z_at_m: Option<Vec<f64>>,
    /// max |u − u_exact| / max |u_exact| (–).
    pub max_norm_error: f64,
}

/// What one solver family adds to the summary; unset fields are left out.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SolverDetails {
    /// Explicit: the simulated time reached (s).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub end_time_s: Option<f64>,
    /// Explicit: total applied load per axis at full ramp (N).
    #[serde(
        rename = "total_load_N",
        skip_serializing_if = "Option::is_none",
        default
    )]
    pub total_load_n: Option<Vec<f64>>,
    /// Static: `"direct"` or `"krylov"`.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub method: Option<String>,
    /// Static: unknowns after the prescribed components are eliminated.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub unknowns: Option<usize>,
    /// Static direct: non-zeros of the assembled matrix.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub nonzeros: Option<usize>,
    /// Static Krylov and ADR: iterations.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub iterations: Option<u64>,
    /// Static: `‖b − K x‖/‖b‖`; ADR: `‖f_ext + f_int‖/‖f_ext‖` at the end (–).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub relative_residual: Option<f64>,
    /// ADR: the largest displacement increment of the last iteration (m).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub last_increment_m: Option<f64>,
    /// Static and ADR: wall time of the solve alone (s).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub solve_wall_s: Option<f64>,
    /// Static and ADR: whether rigid-body motion was removed (a free body).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub rigid_motion_removed: Option<bool>,
    /// Static and ADR: the sum of the positive applied loads per axis (N).
    #[serde(
        rename = "applied_load_positive_N",
        skip_serializing_if = "Option::is_none",
        default
    )]
    pub applied_load_positive_n: Option<Vec<f64>>,
    /// Quasi-static: `"stepped"` or `"per-iteration"`.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub mode: Option<String>,
    /// Quasi-static: ADR iterations over all load steps.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub adr_iterations: Option<u64>,
    /// Quasi-static, implicit: linear solves over all load steps.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub solves: Option<u64>,
    /// Quasi-static, implicit: local relaxations around running cracks (the cheap
    /// re-solves of a cascade, solver::patch).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub local_relaxations: Option<u64>,
    /// Quasi-static, implicit on a mesh with the direct method: numeric LU
    /// factorisations (the other solves iterated on an older factor).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub factorisations: Option<u64>,
    /// Quasi-static: load steps whose re-equilibrations hit `max_relaxations`.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub steps_at_relaxation_cap: Option<u64>,
}

/// `summary.json` → `adaptive`: the growth of an adaptive model's PD zone.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AdaptiveSummary {
    /// κ (–).
    pub kappa: f64,
    /// Margin (m).
    pub margin_m: f64,
    /// Share of the lattice's nodes that were PD points at the start (–).
    pub pd_share_initial: f64,
    /// Share at the end (–).
    pub pd_share_final: f64,
    /// FEM nodes turned into PD points.
    pub switched_nodes: u64,
    /// Switching events.
    pub events: u64,
    /// Bonds that broke in the first evaluation after a switch (0: every zone switched
    /// before its bonds reached s0).
    pub breaks_at_switch: u64,
    /// Largest change of a nodal force at a switch, same displacements (N).
    pub max_force_jump_n: f64,
    /// The same over the force a node carries at the trigger strain, `E κ s0 V/Δ` (–).
    pub max_force_jump_relative: f64,
    /// Largest stretch over s0 at a node the stretch rule switched (–).
    pub max_trigger_stretch_ratio: f64,
    /// Smallest distance from a newly damaged point to a node still FEM, before the
    /// margin rule answered (m); `null` if no damage ever came within the margin.
    pub min_fem_distance_m: Option<f64>,
    /// Evaluations of the stretch rule, and their wall time (s).
    pub indicator_evaluations: u64,
    /// Wall time of the stretch rule (s).
    pub indicator_wall_s: f64,
    /// Wall time of the switches (s).
    pub switch_wall_s: f64,
    /// Rebuilds of the graded mesh ahead of the PD zone.
    pub refinements: u64,
    /// The body's lattice nodes (unknowns or covered by coarse elements).
    pub lattice_nodes: usize,
    /// Unknown nodes (PD points and FEM nodes) at the start.
    pub unknowns_initial: usize,
    /// Unknown nodes when the first bond broke; `null` if none broke.
    pub unknowns_at_onset: Option<usize>,
    /// Unknown nodes at the end.
    pub unknowns_final: usize,
}

/// `summary.json` → `graded`: the graded FEM at the end of the run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GradedSummary {
    /// Coarsest level allowed (elements of 2^level cells).
    pub max_level: u8,
    /// Cells around PD points and kept regions that stay fine.
    pub band_cells: usize,
    /// Leaves (elements) per level, finest first.
    pub elements_per_level: Vec<usize>,
    /// The body's lattice nodes.
    pub lattice_nodes: usize,
    /// Unknown nodes (PD points and FEM nodes).
    pub unknowns: usize,
}

impl GradedSummary {
    /// The graded mesh of `model` (`None` without coarsening).
    pub fn of<const D: usize>(model: &Model<D>) -> Option<Self> {
        let g = model.graded.as_ref()?;
        let (pd, fem) = model.counts();
        Some(Self {
            max_level: g.max_level,
            band_cells: g.band,
            elements_per_level: g.leaves_per_level.clone(),
            lattice_nodes: model.lattice_nodes(),
            unknowns: pd + fem,
        })
    }
}

impl AdaptiveSummary {
    /// The summary of `model`'s switching so far (`None`: not adaptive).
    pub fn of<const D: usize>(model: &Model<D>) -> Option<Self> {
        let a = model.adaptive.as_ref()?;
        let (pd, fem) = model.counts();
        let n = model.lattice_nodes().max(1) as f64;
        let scale = model.material.youngs_modulus * a.kappa * model.critical_stretch * model.volume
            / model.grid.spacing;
        Some(Self {
            kappa: a.kappa,
            margin_m: a.margin,
            pd_share_initial: a.initial_pd as f64 / n,
            pd_share_final: model.pd_share(),
            switched_nodes: a.switched,
            events: a.events,
            breaks_at_switch: a.breaks_at_switch,
            max_force_jump_n: a.max_force_jump,
            max_force_jump_relative: if scale.is_finite() && scale > 0.0 {
                a.max_force_jump / scale
            } else {
                0.0
            },
            max_trigger_stretch_ratio: a.max_trigger_ratio,
            min_fem_distance_m: a.min_fem_distance.is_finite().then_some(a.min_fem_distance),
            indicator_evaluations: a.evaluations,
            indicator_wall_s: a.indicator_s,
            switch_wall_s: a.rebuild_s,
            refinements: a.refinements,
            lattice_nodes: model.lattice_nodes(),
            unknowns_initial: a.unknowns_initial,
            unknowns_at_onset: a.unknowns_at_onset,
            unknowns_final: pd + fem,
        })
    }
}

/// `summary.json`: what a run did and found.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// The model.
    #[serde(flatten)]
    pub model: ModelSummary,
    /// `"explicit"`, `"static"`, `"adr"` or `"quasi-static"`.
    pub solver: String,
    /// Steps, iterations or load steps taken.
    pub steps: u64,
    /// Explicit: the time step (s); `null` for the others.
    pub time_step_s: Option<f64>,
    /// Wall time of the whole run (s).
    pub wall_s: f64,
    /// Bonds broken during the run, of `bonds` (the model's at the start) and, in an
    /// adaptive model, `bonds_opened`.
    pub broken_bonds: u64,
    /// Bonds that adaptive switching opened during the run (FEM nodes turned PD points);
    /// absent where the model does not switch.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub bonds_opened: Option<u64>,
    /// Largest damage of any point (–).
    pub max_damage: f64,
    /// The run reached its end (not stopped by a failure or a signal).
    pub completed: bool,
    /// Stopped by a signal (a checkpoint was written).
    pub interrupted: bool,
    /// Static, ADR and quasi-static: whether every solve met its stopping rule.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub converged: Option<bool>,
    /// Reaction observers, by name.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub observers: Option<BTreeMap<String, ObserverSummary>>,
    /// Explicit runs: the energy balance.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub energy_balance: Option<EnergyBalance>,
    /// 2D runs with segment pre-cracks: the crack tracker's findings.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub crack: Option<CrackSummary>,
    /// Errors against the case's analytical reference.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub reference: Option<ReferenceErrors>,
    /// Adaptive runs: how the PD zone grew.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub adaptive: Option<AdaptiveSummary>,
    /// Graded FEM: the element levels at the end.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub graded: Option<GradedSummary>,
    /// The pictures written.
    pub pictures: Vec<String>,
    /// The solver family's own figures.
    #[serde(flatten)]
    pub details: SolverDetails,
}

impl Summary {
    /// A summary of a run of `model` that has not reported anything yet.
    pub fn new<const D: usize>(case: &CaseSpec, model: &Model<D>, bonds: u64) -> Self {
        Self {
            model: ModelSummary::of(case, model, bonds),
            solver: case.solver.kind.clone(),
            steps: 0,
            time_step_s: None,
            wall_s: 0.0,
            broken_bonds: model.broken_bonds(bonds),
            bonds_opened: model.adaptive.as_ref().map(|a| a.opened),
            max_damage: model.damage().into_iter().fold(0.0, f64::max),
            completed: true,
            interrupted: false,
            converged: None,
            observers: None,
            energy_balance: None,
            crack: None,
            reference: None,
            adaptive: AdaptiveSummary::of(model),
            graded: GradedSummary::of(model),
            pictures: Vec::new(),
            details: SolverDetails::default(),
        }
    }

    /// Pretty JSON text with a final newline.
    pub fn to_json_text(&self) -> String {
        let mut s = serde_json::to_string_pretty(self).expect("a summary always serialises");
        s.push('\n');
        s
    }
}

/// What `pdfem check` prints: the model, the solver's plan and its cost.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CheckReport {
    /// The model.
    #[serde(flatten)]
    pub model: ModelSummary,
    /// The solver family.
    pub solver: String,
    /// Explicit: the time step (s).
    pub time_step_s: Option<f64>,
    /// Explicit: steps; quasi-static: load steps or iterations.
    pub steps: u64,
    /// Estimated peak memory (MiB).
    pub memory_mib: f64,
    /// Estimated wall time on 2 cores (s), good to a factor of about 3.
    pub estimated_run_s: f64,
    /// How the estimate was made.
    pub estimate_basis: String,
    /// Memory this machine has available now (MiB).
    pub available_memory_mib: Option<f64>,
    /// The node sets, with their sizes.
    pub node_sets: Vec<String>,
}

impl CheckReport {
    /// Pretty JSON text with a final newline.
    pub fn to_json_text(&self) -> String {
        let mut s = serde_json::to_string_pretty(self).expect("a report always serialises");
        s.push('\n');
        s
    }
}
