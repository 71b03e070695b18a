//! The TOML case file: one readable file describes a whole run. Every key is listed,
//! with its unit, default and allowed values, in `docs/case-format.md`.
//!
//! Reading goes in two steps: [`CaseSpec::from_toml`] checks the text against the schema
//! (unknown keys and wrong types fail with TOML's line and column), then
//! [`build`] checks the physics (a negative modulus, a horizon
//! below Δ, a Poisson ratio bond-based PD cannot represent, a crack through an FEM
//! region) and names the key at fault.

pub mod build;
pub mod mesh;
mod overrides;
pub mod solver;

pub use overrides::{apply_overrides, apply_overrides_text, merge, override_value, set_value};

use crate::bc::{Prescribed, Ramp};
use crate::geometry::{PreCrack, Shape};
use crate::material::Kernel;
use serde::Deserialize;
use std::collections::BTreeMap;

/// A whole case.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct CaseSpec {
    /// Name, reported in outputs.
    pub name: String,
    /// One line on what the case is (listed by `pdfem examples`).
    #[serde(default)]
    pub description: String,
    /// Setting, kernel, calibration.
    pub model: ModelSection,
    /// Spacing and horizon (a mesh case, `geometry.mesh`, leaves it out): read it
    /// through [`CaseSpec::lattice`].
    #[serde(rename = "lattice")]
    pub lattice_section: Option<LatticeSection>,
    /// Elastic and fracture constants.
    pub material: MaterialSection,
    /// Body and holes.
    pub geometry: GeometrySection,
    /// FEM layer and regions.
    #[serde(default)]
    pub fem: FemSection,
    /// A mesh case's PD region and horizon.
    pub pd: Option<PdSection>,
    /// Adaptive coupling: FEM nodes that turn into PD points where a crack is coming.
    pub adaptive: Option<AdaptiveSection>,
    /// Pre-cracks.
    #[serde(default, rename = "crack")]
    pub cracks: Vec<PreCrack>,
    /// Regions whose bonds cannot fail.
    #[serde(default)]
    pub no_fail: Vec<Shape>,
    /// Named node sets: `name = shape`, or `name = { physical = "GROUP" }` on a mesh.
    #[serde(default)]
    pub sets: BTreeMap<String, Selection>,
    /// Prescribed components.
    #[serde(default, rename = "bc")]
    pub bcs: Vec<BcEntry>,
    /// Loads.
    #[serde(default, rename = "load")]
    pub loads: Vec<LoadEntry>,
    /// Initial velocities.
    #[serde(default)]
    pub initial_velocity: Vec<InitialVelocity>,
    /// Solver and its controls.
    pub solver: SolverSection,
    /// Observers.
    #[serde(default, rename = "observer")]
    pub observers: Vec<ObserverEntry>,
    /// Outputs.
    #[serde(default)]
    pub output: OutputSection,
    /// An analytical solution to compare the result with.
    pub reference: Option<ReferenceSection>,
    /// The folder relative paths in the case (`geometry.mesh`) are read from: the case
    /// file's own, set by [`CaseSpec::read`]; `None` (text cases): the working folder.
    #[serde(skip)]
    pub base_dir: Option<std::path::PathBuf>,
}

/// The largest case file read (bytes): the shipped ones are under 5 KB.
pub const MAX_CASE_BYTES: u64 = 16 << 20;

/// What a node set or region selects: a shape of space, or a mesh's physical group.
#[derive(Clone, Debug, PartialEq)]
pub enum Selection {
    /// The nodes inside a shape.
    Shape(Shape),
    /// The nodes of a physical group's elements (mesh cases): `{ physical = "NAME" }`.
    Physical(String),
}

impl Selection {
    /// The shape, or None for a physical group.
    pub fn shape(&self) -> Option<&Shape> {
        match self {
            Selection::Shape(s) => Some(s),
            Selection::Physical(_) => None,
        }
    }
}

impl<'de> Deserialize<'de> for Selection {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        use serde::de::Error;
        let v = toml::Value::deserialize(d)?;
        match v
            .as_table()
            .and_then(|t| t.get("physical").map(|p| (t.len(), p)))
        {
            Some((1, toml::Value::String(name))) => Ok(Selection::Physical(name.clone())),
            Some((1, _)) => Err(D::Error::custom(
                "`physical` names a physical group: a string in quotes",
            )),
            Some(_) => Err(D::Error::custom(
                "a `physical` selection has no other keys: `{ physical = \"NAME\" }`",
            )),
            None => Shape::deserialize(v)
                .map(Selection::Shape)
                .map_err(D::Error::custom),
        }
    }
}

/// `[reference]`: an analytical solution written to the summary as errors.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ReferenceSection {
    /// `"uniaxial-tension"`: `u_a = p x_a/E` along the loaded axis, `−ν p x_b/E` across.
    #[serde(rename = "type")]
    pub kind: String,
    /// Traction p (Pa).
    pub traction: f64,
    /// Loaded axis, `"x"`, `"y"` or `"z"`.
    pub axis: String,
    /// Point of zero displacement (m); default the origin.
    pub origin: Option<Vec<f64>>,
}

/// `[model]`.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ModelSection {
    /// `"1d"`, `"plane-stress"`, `"plane-strain"` or `"3d"`.
    pub setting: String,
    /// Plate thickness h (m), 2D settings.
    pub thickness: Option<f64>,
    /// Bar cross-section A (m²), 1D.
    pub area: Option<f64>,
    /// `"bond-based"` (default) or `"lps"`, the state-based linear peridynamic solid.
    #[serde(default)]
    pub formulation: crate::material::Formulation,
    /// Micromodulus kernel (for LPS: the influence function ω); default long-range
    /// (the paper's).
    #[serde(default = "default_kernel")]
    pub kernel: Kernel,
    /// Calibrate c0 to the lattice sum (default false).
    #[serde(default)]
    pub calibrate: bool,
    /// Madenci & Oterkus (2014) energy-method surface correction (default false).
    #[serde(default)]
    pub surface_correction: bool,
    /// Sum each point's bonds in opposite pairs, so that a point-symmetric problem
    /// stays point-symmetric to the last bit (default false: half the speed).
    #[serde(default)]
    pub symmetric_sums: bool,
    /// The bond loop's arithmetic: `"f64"` (default) or `"f32"` (bond stretch and force
    /// in single precision, their sums and the time integration in f64; explicit
    /// dynamics of bond-based PD on the regular lattice).
    #[serde(default)]
    pub precision: crate::pd::force::Precision,
}

fn default_kernel() -> Kernel {
    Kernel::LongRange
}

/// `[lattice]`.
#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct LatticeSection {
    /// Spacing Δ (m).
    pub spacing: f64,
    /// Horizon in spacings (default 3).
    pub horizon: Option<f64>,
    /// Horizon in metres (instead of `horizon`).
    pub horizon_m: Option<f64>,
    /// Where the PD points sit: `"regular"` (the cell centres, the default) or
    /// `"perturbed"` (moved from them by a seeded random offset).
    pub arrangement: Option<String>,
    /// Largest offset of a perturbed point from its cell centre, in spacings (default
    /// 0.25, at most 0.45).
    pub perturbation: Option<f64>,
    /// Seed of the perturbed arrangement (default 1): the same seed gives the same
    /// points, on any thread or rank count.
    pub seed: Option<i64>,
}

/// `[material]`.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct MaterialSection {
    /// Young's modulus E (Pa).
    pub youngs_modulus: f64,
    /// Poisson's ratio ν; default: the setting's own (1/3 plane stress, 1/4 otherwise).
    pub poisson_ratio: Option<f64>,
    /// Density ρ (kg/m³).
    pub density: f64,
    /// Critical energy release rate G0 (J/m²).
    pub energy_release_rate: Option<f64>,
    /// Critical stretch s0 (–), instead of G0.
    pub critical_stretch: Option<f64>,
    /// How s0 follows from G0: `"continuum"` (the integral of docs/model.md §2, the
    /// default) or `"lattice"` (the lattice's own bond sum, averaged over crack
    /// orientations, equals G0).
    pub s0_calibration: Option<String>,
}

/// `[geometry]`.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct GeometrySection {
    /// The body (a lattice case).
    pub body: Option<Shape>,
    /// A mesh file instead of `body` (Gmsh MSH 4.1), relative to the case file: its
    /// elements are the model's.
    pub mesh: Option<String>,
    /// Holes cut from it.
    #[serde(default)]
    pub holes: Vec<Shape>,
}

/// `[fem]`.
#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct FemSection {
    /// Layer thickness in spacings (0: none).
    #[serde(default)]
    pub layer: f64,
    /// Faces that carry the layer (default all): `"x-"`, `"x+"`, `"y-"`, …
    pub faces: Option<Vec<String>>,
    /// Further FEM regions.
    #[serde(default)]
    pub regions: Vec<Shape>,
    /// Graded FEM: elements of 2Δ, 4Δ, 8Δ… away from the PD zone and the node sets
    /// (docs/model.md §9).
    #[serde(default)]
    pub coarsen: bool,
    /// Coarsest level with `coarsen` (elements of 2^level cells; default 6).
    pub coarsen_levels: Option<u8>,
}

/// `[pd]` (mesh cases): which nodes are PD points, and their horizon; every other
/// node is an FEM node.
#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PdSection {
    /// The PD region: physical groups (`{ physical = "NAME" }`, the nodes of its
    /// elements) or shapes (the nodes inside).
    #[serde(default)]
    pub regions: Vec<Selection>,
    /// Horizon δ (m).
    pub horizon: f64,
    /// Partial volumes (default false): each bond counts the share of its neighbour's
    /// volume inside the horizon by the lattice's rule (docs/model.md §1), the node's
    /// cell taken as a square or cube of its volume, of side `(V/t)^(1/D)` (`t` the
    /// thickness or area). On a structured mesh of side Δ this is the lattice's factor.
    #[serde(default)]
    pub partial_volumes: bool,
    /// The moment correction of whole families (docs/model.md §1.3; default true).
    /// Without it an unstructured mesh's families feel ghost forces in a uniform
    /// strain; a structured mesh's whole families are point-symmetric and need none.
    pub moment_correction: Option<bool>,
}

/// `[adaptive]`: start FEM outside `initial_pd` and switch FEM nodes to PD points where
/// a crack is coming (docs/model.md §9).
#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct AdaptiveSection {
    /// The switching indicator: `"stretch"` (the largest would-be bond stretch).
    pub indicator: Option<String>,
    /// κ: a node switches when its would-be bonds reach κ·s0 (0 < κ < 1, default 0.5).
    pub kappa: Option<f64>,
    /// Margin in horizons (default 2, at least 1): nodes within it of a damaged point
    /// or of a trigger switch too.
    pub margin: Option<f64>,
    /// Steps (explicit) or ADR iterations (per-iteration scheme) between evaluations of
    /// the stretch rule (default 10; quasi-static load steps evaluate it after every
    /// relaxation).
    pub every: Option<u64>,
    /// Regions that start as PD points.
    #[serde(default)]
    pub initial_pd: Vec<Shape>,
}

/// `[[bc]]`: one prescribed component on a node set.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct BcEntry {
    /// Node set name.
    pub set: String,
    /// `"x"`, `"y"`, `"z"` or `"all"`.
    pub axis: String,
    /// `"displacement"` or `"velocity"`.
    pub kind: Prescribed,
    /// Amplitude (m or m/s; default 0).
    #[serde(default)]
    pub value: f64,
    /// Time history (default constant).
    #[serde(default)]
    pub ramp: Ramp,
}

/// `[[load]]`: a load on a node set.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct LoadEntry {
    /// Node set name.
    pub set: String,
    /// Uniform traction (Pa) on the set's FEM boundary faces (consistent nodal forces);
    /// on PD points, the usual body force `t/Δ` over the set's nodes.
    pub traction: Option<Vec<f64>>,
    /// Body force density (N/m³) on every node of the set.
    pub body_force: Option<Vec<f64>>,
    /// Total force (N), shared equally among the set's nodes.
    pub force: Option<Vec<f64>>,
    /// Time history (default constant).
    #[serde(default)]
    pub ramp: Ramp,
}

/// `[[initial_velocity]]`.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct InitialVelocity {
    /// Node set name (`"all"` for every node).
    pub set: String,
    /// Velocity (m/s).
    pub value: Vec<f64>,
}

/// `[solver]`.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SolverSection {
    /// `"explicit"`, `"static"`, `"adr"` or `"quasi-static"`; each reads only its own
    /// keys below (simulation::plan lists them), and any other given key is an error.
    #[serde(rename = "type")]
    pub kind: String,
    /// Steps to take (explicit).
    pub steps: Option<u64>,
    /// End time (s), instead of `steps`.
    pub end_time: Option<f64>,
    /// Time step (s); default `safety ×` the stable limit.
    pub dt: Option<f64>,
    /// Fraction of the stable step to use when `dt` is not given (default 0.8).
    pub safety: Option<f64>,
    /// Mass-proportional damping (1/s), default 0.
    pub damping: Option<f64>,
    /// Run with a `dt` above the stable limit (default false: that is an input error).
    pub allow_unstable_time_step: Option<bool>,
    /// Linear solver of `"static"`: `"direct"`, `"krylov"` or `"auto"` (default).
    pub method: Option<String>,
    /// `"static"` with Krylov: relative residual target `‖b − K x‖/‖b‖` (default 1e-12).
    /// `"adr"`: the out-of-balance force, as a fraction of the loads and reactions, that
    /// ends the relaxation (default 1e-8), or with `stopping = "increment"` the largest
    /// displacement increment (m) (default 1e-10, the paper's rule).
    pub tolerance: Option<f64>,
    /// `"adr"` and stepped quasi-static: `"relative"` (default for `"adr"`: stop when
    /// the out-of-balance force is `tolerance` times the loads and reactions) or
    /// `"increment"` (the paper's: stop when the largest increment is below
    /// `tolerance` m).
    pub stopping: Option<String>,
    /// `"adr"` and stepped quasi-static: how the damping is estimated, `"velocity"`
    /// (default with the relative rule) or `"local"` (the paper's, default with the
    /// increment rule).
    pub damping_estimate: Option<String>,
    /// `"adr"` with `stopping = "increment"`: also stop when ‖f_ext + f_int‖/‖f_ext‖
    /// falls below this (default: off).
    pub residual_tolerance: Option<f64>,
    /// `"adr"`: iteration cap (default 1,000,000).
    pub max_iterations: Option<u64>,
    /// `"adr"`: relax the linearised bond forces (true, default) or the full nonlinear
    /// ones (false). Stepped quasi-static: the nonlinear ones (false, default), or the
    /// linearised ones with bonds broken by their linearised stretch after each
    /// relaxation (true: the small-strain model of implicit load steps).
    pub linear: Option<bool>,
    /// `"quasi-static"`: `"stepped"` (default: load steps, relax, re-equilibrate until
    /// no bond breaks), `"implicit"` (the same load steps, each equilibrium one linear
    /// solve, from bond break to bond break) or `"per-iteration"` (the paper's: the
    /// prescribed displacements grow by their `value` every relaxation iteration).
    pub mode: Option<String>,
    /// `"quasi-static"`, stepped: number of equal load steps to the full `value`s.
    pub load_steps: Option<u64>,
    /// `"quasi-static"`, stepped: cap on re-equilibrations at one load (default 50).
    pub max_relaxations: Option<u64>,
    /// `"quasi-static"`, implicit: which bonds break at a load where several are past
    /// their critical stretch: `"all"` (default) or `"worst"` (the most overstressed
    /// one, then a re-solve).
    pub break_rule: Option<String>,
    /// `"quasi-static"`, implicit: relative residual of the whole-model Krylov solves
    /// inside a cascade, the re-solves at one load of a running crack (default 1e-5;
    /// never tighter than `tolerance`). Every load that is kept or recorded comes from
    /// a solve to `tolerance` (docs/model.md §4).
    pub cascade_tolerance: Option<f64>,
    /// `"quasi-static"`, implicit: half-width, in horizons, of the patches of PD points
    /// around the bonds just broken that a cascade relaxes locally before it solves the
    /// whole model again (default 3.5; 0: whole-model re-solves only).
    pub cascade_patch: Option<f64>,
    /// `"quasi-static"`, implicit: accept a patch round only when the whole model's
    /// residual is within `cascade_tolerance`, else solve the whole model from it
    /// (default true); false lets patch rounds decide alone (faster, another path).
    pub cascade_certificate: Option<bool>,
    /// `"quasi-static"`, implicit: how many of the latest Krylov solves' corrections
    /// start the next one (default 8; 0: none).
    pub cascade_recycle: Option<u64>,
    /// `"quasi-static"`, per-iteration: how many iterations.
    pub iterations: Option<u64>,
}

/// `[[observer]]`.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(tag = "type", rename_all = "kebab-case", deny_unknown_fields)]
pub enum ObserverEntry {
    /// Reaction force on a node set.
    Reaction {
        /// Column prefix in history.csv and key in summary.json.
        name: String,
        /// Node set.
        set: String,
    },
    /// Displacement of the node nearest a point.
    Probe {
        /// Column prefix.
        name: String,
        /// Point (m).
        point: Vec<f64>,
    },
}

/// `[output]`.
#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct OutputSection {
    /// Steps between history rows (default: 200 rows over the run).
    pub history_every: Option<u64>,
    /// Steps between ParaView snapshots (0: only the last; default 0).
    #[serde(default)]
    pub vtu_every: u64,
}

/// A case file that could not be read: where and why.
#[derive(Clone, Debug, PartialEq)]
pub struct CaseError {
    /// File name, if any.
    pub file: String,
    /// 1-based line and column, where TOML gives them.
    pub position: Option<(usize, usize)>,
    /// Dotted key path, where known.
    pub key: String,
    /// What was wrong and what was expected.
    pub message: String,
    /// How to fix it.
    pub hint: String,
}

impl std::fmt::Display for CaseError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "error in {}", self.file)?;
        if let Some((l, c)) = self.position {
            write!(f, ":{l}:{c}")?;
        }
        if !self.key.is_empty() {
            write!(f, ": `{}`", self.key)?;
        }
        write!(f, ": {}", self.message)?;
        if !self.hint.is_empty() {
            write!(f, "\n  hint: {}", self.hint)?;
        }
        Ok(())
    }
}

impl std::error::Error for CaseError {}

/// The first NaN or infinite float in `v` (depth first, in key order) and its key path
/// as the other input errors name it (`crack[0].b[1]`).
fn non_finite(v: &toml::Value, path: String) -> Option<(String, f64)> {
    match v {
        toml::Value::Float(x) if !x.is_finite() => Some((path, *x)),
        toml::Value::Table(t) => t.iter().find_map(|(k, v)| {
            let key = match path.is_empty() {
                true => k.clone(),
                false => format!("{path}.{k}"),
            };
            non_finite(v, key)
        }),
        toml::Value::Array(a) => a
            .iter()
            .enumerate()
            .find_map(|(i, v)| non_finite(v, format!("{path}[{i}]"))),
        _ => None,
    }
}

impl CaseSpec {
    /// Parses and schema-checks `text` (from `file`, for messages). A NaN or infinite
    /// number anywhere (TOML writes them `nan`, `inf`) is refused, naming its key: no
    /// field of a case has a meaning for one, and a check downstream that compares
    /// (`layer > 0`) would read NaN as "absent" and run another case.
    pub fn from_toml(text: &str, file: &str) -> Result<Self, CaseError> {
        if let Ok(tree) = text.parse::<toml::Table>() {
            if let Some((key, v)) = non_finite(&toml::Value::Table(tree), String::new()) {
                return Err(CaseError {
                    file: file.to_string(),
                    position: None,
                    key,
                    message: format!("{v} is not a number a case can use"),
                    hint: "give a finite number".into(),
                });
            }
        }
        toml::from_str::<CaseSpec>(text).map_err(|e| {
            let position = e.span().map(|s| line_col(text, s.start));
            let message = e.message().to_string();
            let key = key_at(text, e.span().map_or(0, |s| s.start));
            let hint = if message.contains("unknown field") {
                "check the spelling against docs/case-format.md; the expected keys are listed above"
                    .to_string()
            } else if message.contains("missing field") {
                "add the key; docs/case-format.md lists what each section needs".to_string()
            } else if message.contains("invalid type") {
                "numbers are written without quotes, names with quotes, lists in [ ]".to_string()
            } else {
                String::new()
            };
            CaseError {
                file: file.to_string(),
                position,
                key,
                message,
                hint,
            }
        })
    }

    /// Reads a case file from disk: a regular file of at most [`MAX_CASE_BYTES`].
    pub fn read(path: &std::path::Path) -> Result<(Self, String), CaseError> {
        use std::io::Read;
        let file = path.display().to_string();
        let refuse = |message: String, hint: &str| CaseError {
            file: file.clone(),
            position: None,
            key: String::new(),
            message,
            hint: hint.into(),
        };
        // A FIFO or a device (/dev/zero) would be read until memory runs out.
        if std::fs::metadata(path).is_ok_and(|m| !m.is_file()) {
            return Err(refuse(
                "is not a regular file".into(),
                "give the path of a case file (.toml)",
            ));
        }
        let mut bytes = Vec::new();
        std::fs::File::open(path)
            .and_then(|f| f.take(MAX_CASE_BYTES + 1).read_to_end(&mut bytes))
            .map_err(|e| refuse(format!("cannot read the file: {e}"), "check the path"))?;
        if bytes.len() as u64 > MAX_CASE_BYTES {
            return Err(refuse(
                format!(
                    "is larger than {} MiB: not a case file",
                    MAX_CASE_BYTES >> 20
                ),
                "a case names its data files (geometry.mesh, an STL body) rather than holding them",
            ));
        }
        let text = String::from_utf8(bytes).map_err(|e| {
            refuse(
                format!("is not UTF-8 text (byte {})", e.utf8_error().valid_up_to()),
                "save the case file as UTF-8",
            )
        })?;
        let mut spec = Self::from_toml(&text, &file)?;
        spec.base_dir = path.parent().map(std::path::Path::to_path_buf);
        Ok((spec, text))
    }

    /// Where a path given in the case (`geometry.mesh`) is: relative paths from the
    /// case file's folder.
    pub fn resolve(&self, path: &str) -> std::path::PathBuf {
        let p = std::path::Path::new(path);
        match &self.base_dir {
            Some(dir) if p.is_relative() => dir.join(p),
            _ => p.to_path_buf(),
        }
    }

    /// The `[lattice]` section; an empty one (spacing 0) where the case has none.
    pub fn lattice(&self) -> &LatticeSection {
        const NONE: LatticeSection = LatticeSection {
            spacing: 0.0,
            horizon: None,
            horizon_m: None,
            arrangement: None,
            perturbation: None,
            seed: None,
        };
        self.lattice_section.as_ref().unwrap_or(&NONE)
    }

    /// Spatial dimension from the setting (0 if the setting is unknown).
    pub fn dim(&self) -> usize {
        match self.model.setting.as_str() {
            "1d" => 1,
            "plane-stress" | "plane-strain" => 2,
            "3d" => 3,
            _ => 0,
        }
    }
}

fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let col = before
        .rfind('\n')
        .map_or(before.len(), |p| before.len() - p - 1)
        + 1;
    (line, col)
}

/// Best-effort key path at a byte offset: the section header above it and the key on
/// its line.
fn key_at(text: &str, offset: usize) -> String {
    // Up to the end of the offending line: TOML may point at a table header itself.
    let end = text[offset.min(text.len())..]
        .find('\n')
        .map_or(text.len(), |p| offset + p);
    let before = &text[..end];
    let section = before
        .lines()
        .rev()
        .find_map(|l| {
            let t = l.trim();
            t.starts_with('[')
                .then(|| t.trim_matches(|c| c == '[' || c == ']').to_string())
        })
        .unwrap_or_default();
    let line_start = text[..offset.min(text.len())]
        .rfind('\n')
        .map_or(0, |p| p + 1);
    let line = text[line_start..].lines().next().unwrap_or("");
    let key = line.split('=').next().unwrap_or("").trim();
    match (section.is_empty(), key.is_empty() || key.starts_with('[')) {
        (true, _) => key.to_string(),
        (false, true) => section,
        (false, false) => format!("{section}.{key}"),
    }
}
