//! What every run writes: history columns, observer values, pictures, the ParaView
//! series, `final.csv`, and the errors against an analytical reference.

use super::summary::{ObserverSummary, ReferenceErrors, Summary};
use super::{write, RunError, RunOptions};
use crate::case::build::Observer;
use crate::case::CaseSpec;
use crate::coupling::Model;
use crate::io::pictures::FieldsAt;
use crate::io::Table;
use crate::lattice::NodeKind;
use crate::observe::reaction_force;
use crate::solver::State;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

pub(super) const AXES: [&str; 3] = ["x", "y", "z"];

pub(super) fn history_columns(observers: &[Observer], dim: usize) -> Vec<String> {
    let mut c: Vec<String> = [
        "step",
        "time_s",
        "kinetic_J",
        "elastic_J",
        "external_work_J",
        "broken_bonds",
        "max_damage",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    for o in observers {
        match o {
            Observer::Reaction { name, .. } => {
                c.extend((0..dim).map(|d| format!("{name}_f{}_N", AXES[d])));
                c.extend((0..dim).map(|d| format!("{name}_u{}_m", AXES[d])));
            }
            Observer::Probe { name, .. } => {
                c.extend((0..dim).map(|d| format!("{name}_u{}_m", AXES[d])))
            }
        }
    }
    c
}

/// The history columns of the observers at state `s`: per reaction observer the
/// reaction (N, [`reaction_force`]) and the set's mean displacement (m) per axis, per
/// probe its displacement.
pub(super) fn observer_values<const D: usize>(
    observers: &[Observer],
    model: &Model<D>,
    s: &State<D>,
) -> Vec<f64> {
    let mut row = Vec::new();
    for o in observers {
        match o {
            Observer::Reaction { slots, .. } => {
                row.extend(reaction_force(model, s, slots));
                row.extend(
                    (0..D).map(|d| {
                        slots.iter().map(|&i| s.u[d][i]).sum::<f64>() / slots.len() as f64
                    }),
                );
            }
            Observer::Probe { slot, .. } => row.extend((0..D).map(|d| s.u[d][*slot])),
        }
    }
    row
}

/// Writes the run's pictures and returns their names for the summary. `at`: the
/// displacement and damage of a slot where the caller gathered them (a run split across
/// ranks, crate::io::pictures::fields_at); `None`: `u` and Model::damage.
pub(super) fn pictures<const D: usize>(
    opts: &RunOptions,
    case: &CaseSpec,
    (model, u, at): (&Model<D>, &[Vec<f64>; D], Option<FieldsAt<'_, D>>),
    observers: &[Observer],
    history: &Table,
) -> Result<Vec<String>, RunError> {
    let io = |e| RunError::Io(opts.out.clone(), e);
    let mut names = match at {
        None => crate::io::pictures::fields(&opts.out, &case.name, model, u, None),
        Some(at) => crate::io::pictures::fields_at(&opts.out, &case.name, model, at, None),
    }
    .map_err(io)?;
    if model.adaptive.is_some() || model.graded.is_some() {
        if let Some(n) = crate::io::pictures::zone(&opts.out, &case.name, model).map_err(io)? {
            names.push(n);
        }
    }
    let series = load_displacement_series(observers, history);
    if !series.is_empty() {
        crate::io::pictures::load_displacement(&opts.out, &case.name, series).map_err(io)?;
        names.push("load_displacement.png".into());
    }
    // Crack-tip speeds of an explicit run, against the Rayleigh speed.
    let time = history.column("time_s").unwrap_or_default();
    let mut speeds: Vec<(String, Vec<(f64, f64)>)> = (0..)
        .map_while(|k| history.column(&format!("tip{k}_speed_m_s")).map(|v| (k, v)))
        .filter(|(_, v)| v.iter().any(|&x| x > 0.0))
        .map(|(k, v)| {
            let pts = time.iter().zip(&v).map(|(&t, &x)| (1e6 * t, x)).collect();
            (format!("tip {k}"), pts)
        })
        .collect();
    if !speeds.is_empty() {
        let c_r = crate::material::rayleigh_speed(
            model.setting,
            model.material.youngs_modulus,
            model.material.poisson_ratio,
            model.material.density,
        );
        let (t0, t1) = (
            time.first().copied().unwrap_or(0.0),
            time.last().copied().unwrap_or(0.0),
        );
        speeds.push((
            format!("Rayleigh speed {c_r:.0} m/s"),
            vec![(1e6 * t0, c_r), (1e6 * t1, c_r)],
        ));
        crate::io::pictures::tip_speed(&opts.out, &case.name, speeds).map_err(io)?;
        names.push("tip_speed.png".into());
    }
    Ok(names)
}

/// The history row of a stepping run's fracture onset: the last row before the first
/// one whose `broken_bonds` (counted from the state after the pre-cracks) is above zero,
/// or the first row if bonds break already there. `None`: no bond broke.
fn onset_row(history: &Table) -> Option<usize> {
    let broken = history.column("broken_bonds")?;
    let first = broken.iter().position(|&b| b > 0.0)?;
    Some(first.saturating_sub(1))
}

/// The step column's value in row `r`.
fn step_of(history: &Table, r: usize) -> Option<u64> {
    let k = history.columns.iter().position(|c| c == "step")?;
    Some(history.rows[r][k] as u64)
}

/// Per-row reaction values → the observer's summary: the peak of `value` (its
/// magnitude) with its row's step, and, for a stepping run, the onset of fracture.
pub(super) fn observer_summary(
    history: &Table,
    value: &[f64],
    stepping: bool,
    displacement: Option<&[f64]>,
) -> ObserverSummary {
    let peak_row = (0..value.len()).filter(|&r| value[r].is_finite()).fold(
        None::<usize>,
        |best, r| match best {
            Some(b) if value[b].abs() >= value[r].abs() => Some(b),
            _ => Some(r),
        },
    );
    let onset = stepping.then(|| onset_row(history));
    ObserverSummary {
        peak_n: peak_row.map_or(0.0, |r| value[r].abs()),
        peak_step: peak_row.and_then(|r| step_of(history, r)),
        peak_displacement_m: displacement.and_then(|u| peak_row.map(|r| u[r].abs())),
        onset_n: onset.map(|o| o.map(|r| value[r].abs())),
        onset_step: onset.map(|o| o.and_then(|r| step_of(history, r))),
    }
}

/// Per reaction observer: the largest |reaction| (N, the magnitude over the axes) of
/// the history's rows, with the onset of fracture where `stepping`; rows without
/// observer values (NaN) are passed over.
pub(super) fn reaction_peaks(
    observers: &[Observer],
    history: &Table,
    dim: usize,
    stepping: bool,
) -> BTreeMap<String, ObserverSummary> {
    let mut out = BTreeMap::new();
    for o in observers {
        let Observer::Reaction { name, .. } = o else {
            continue;
        };
        let cols: Vec<Vec<f64>> = (0..dim)
            .filter_map(|d| history.column(&format!("{name}_f{}_N", AXES[d])))
            .collect();
        let magnitude: Vec<f64> = (0..history.rows.len())
            .map(|r| cols.iter().map(|c| c[r] * c[r]).sum::<f64>().sqrt())
            .collect();
        out.insert(
            name.clone(),
            observer_summary(history, &magnitude, stepping, None),
        );
    }
    out
}

/// Per reaction observer: (mean displacement of its set, reaction) along the axis of
/// its largest |reaction|, signed, over the history.
pub(super) fn load_displacement_series(
    observers: &[Observer],
    history: &Table,
) -> Vec<(String, Vec<(f64, f64)>)> {
    let mut out = Vec::new();
    for o in observers {
        let Observer::Reaction { name, .. } = o else {
            continue;
        };
        let mut best: Option<(f64, Vec<(f64, f64)>)> = None;
        for a in AXES {
            let (Some(f), Some(u)) = (
                history.column(&format!("{name}_f{a}_N")),
                history.column(&format!("{name}_u{a}_m")),
            ) else {
                continue;
            };
            let peak = f.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            if best.as_ref().is_none_or(|b| peak > b.0) {
                best = Some((peak, u.iter().zip(&f).map(|(u, f)| (*u, *f)).collect()));
            }
        }
        if let Some((_, pts)) = best {
            out.push((name.clone(), pts));
        }
    }
    out
}

/// The ParaView time series of a run: `DIR/vtu/step_NNNNNNNNN.vtu` and `DIR/series.pvd`.
pub(super) struct Snapshots {
    dir: PathBuf,
    pub(super) list: Vec<(f64, String)>,
}

impl Snapshots {
    pub(super) fn new(out: &Path) -> Result<Self, RunError> {
        let dir = out.join("vtu");
        std::fs::create_dir_all(&dir).map_err(|e| RunError::Io(dir.clone(), e))?;
        Ok(Self {
            dir,
            list: Vec::new(),
        })
    }

    /// Whether the last snapshot listed is `entry` (written already at this step).
    fn last_is(&self, entry: &str) -> bool {
        self.list.last().is_some_and(|l| l.1 == entry)
    }

    /// [`Self::write`] on several ranks: each writes its piece
    /// (`vtu/step_N_rR.vtu`, its own nodes and elements) and rank 0 the `.pvtu` that
    /// joins them and the index; no rank gathers the field. The velocities, damage and
    /// largest stretches of the points a piece shares with the next rank come from
    /// that rank first (a halo exchange). One process: [`Self::write`].
    pub(super) fn write_ranked<const D: usize>(
        &mut self,
        model: &Model<D>,
        s: &mut State<D>,
        part: Option<&crate::distributed::Part>,
    ) -> Result<(), RunError> {
        let Some(p) = part else {
            return self.write(model, s);
        };
        let stem = format!("step_{:09}", s.step);
        if self.last_is(&format!("vtu/{stem}.pvtu")) {
            return Ok(());
        }
        let mut damage = model.damage();
        let mut stretch = model.bonds.max_stretch(&s.u);
        {
            let mut planes: Vec<&mut [f64]> = s.v.iter_mut().map(|v| v.as_mut_slice()).collect();
            planes.push(&mut damage);
            planes.push(&mut stretch);
            crate::distributed::ops::exchange(p, &mut planes);
        }
        let piece = |r: usize| format!("{stem}_r{r}.vtu");
        let fields = crate::io::vtu::PointFields {
            u: &s.u,
            v: &s.v,
            damage: &damage,
            stretch: &stretch,
        };
        let path = self.dir.join(piece(p.rank));
        crate::io::write_atomic_with(&path, |w| {
            crate::io::vtu::write_vtu_piece(w, model, fields, Some(p.owned_runs()))
        })
        .map_err(|e| RunError::Io(path.clone(), e))?;
        self.list.push((s.time, format!("vtu/{stem}.pvtu")));
        if p.is_root() {
            let pieces: Vec<String> = (0..p.dec.ranks).map(piece).collect();
            write(
                &self.dir.join(format!("{stem}.pvtu")),
                crate::io::vtu::pvtu(D, model.lps.is_some(), &pieces).as_bytes(),
            )?;
            let pvd = self
                .dir
                .parent()
                .unwrap_or(Path::new("."))
                .join("series.pvd");
            write(&pvd, crate::io::vtu::pvd(&self.list).as_bytes())?;
        }
        Ok(())
    }

    /// Writes one snapshot and rewrites the index, so both stay readable if the run
    /// is killed.
    pub(super) fn write<const D: usize>(
        &mut self,
        model: &Model<D>,
        s: &State<D>,
    ) -> Result<(), RunError> {
        let name = format!("step_{:09}.vtu", s.step);
        if self.last_is(&format!("vtu/{name}")) {
            return Ok(());
        }
        let path = self.dir.join(&name);
        crate::io::write_atomic_with(&path, |w| crate::io::vtu::write_vtu(w, model, &s.u, &s.v))
            .map_err(|e| RunError::Io(path.clone(), e))?;
        self.list.push((s.time, format!("vtu/{name}")));
        let pvd = self
            .dir
            .parent()
            .unwrap_or(Path::new("."))
            .join("series.pvd");
        write(&pvd, crate::io::vtu::pvd(&self.list).as_bytes())
    }
}

/// Writes `history.csv` and `final.csv`: what every run leaves, whatever its solver.
/// Returns the node fields final.csv was written from, for the library's result
/// (none with [`RunOptions::files_only`]).
pub(super) fn write_tables<const D: usize>(
    opts: &RunOptions,
    model: &Model<D>,
    s: &State<D>,
    history: &Table,
) -> Result<NodeFields, RunError> {
    let out = &opts.out;
    write(&out.join("history.csv"), history.to_csv().as_bytes())?;
    let path = out.join("final.csv");
    let io = |e| RunError::Io(path.clone(), e);
    if opts.files_only {
        let rows = FinalRows::new(model, s);
        crate::io::write_atomic_with(&path, |w| {
            NodeFields::write_header(D, w)?;
            rows.write(0..model.slots(), 0, w).map(|_| ())
        })
        .map_err(io)?;
        return Ok(NodeFields::default());
    }
    let nodes = NodeFields::of(model, s);
    crate::io::write_atomic_with(&path, |w| nodes.write_csv(w)).map_err(io)?;
    Ok(nodes)
}

/// Writes `summary.json`, last of a run's files (a reader that finds it finds the rest
/// complete), and says how long a completed run took.
pub(super) fn write_summary(
    opts: &RunOptions,
    summary: &Summary,
    wall: f64,
) -> Result<(), RunError> {
    write(
        &opts.out.join("summary.json"),
        summary.to_json_text().as_bytes(),
    )?;
    // One ending line: an interrupted or failed run's is its error message, and the
    // command line says where the outputs are.
    if !opts.quiet && summary.completed {
        crate::progress::line(format_args!("done in {wall:.2} s"));
    }
    Ok(())
}

/// `final.csv`: one row per node.
pub fn final_table<const D: usize>(model: &Model<D>, s: &State<D>) -> String {
    NodeFields::of(model, s).to_csv()
}

/// The state of every node at the end of a run, in `final.csv`'s row order (row `k` is
/// the node with `id = k`). Vectors are row-major `N × dim`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct NodeFields {
    /// Spatial dimension, 1 to 3.
    pub dim: usize,
    /// Reference positions (m), `N × dim`.
    pub position: Vec<f64>,
    /// Per node: [`NodeFields::PD`] or [`NodeFields::FEM`].
    pub kind: Vec<u8>,
    /// Displacements (m), `N × dim`.
    pub displacement: Vec<f64>,
    /// Largest stretch (–) over the node's intact bonds.
    pub max_stretch: Vec<f64>,
    /// Damage (–): the broken share of the node's initial bonds, 0 to 1.
    pub damage: Vec<f64>,
}

impl NodeFields {
    /// The code of a PD point in [`NodeFields::kind`].
    pub const PD: u8 = 0;
    /// The code of an FEM node in [`NodeFields::kind`].
    pub const FEM: u8 = 1;

    /// The fields of `model` at state `s`.
    pub fn of<const D: usize>(model: &Model<D>, s: &State<D>) -> Self {
        Self::of_runs(model, s, std::slice::from_ref(&(0..model.slots())))
    }

    /// The fields of the nodes in `runs` (ascending slot ranges: a rank's own, whose
    /// values its part holds), in slot order.
    pub fn of_runs<const D: usize>(
        model: &Model<D>,
        s: &State<D>,
        runs: &[std::ops::Range<usize>],
    ) -> Self {
        let rows = FinalRows::new(model, s);
        let n = runs
            .iter()
            .flat_map(|r| r.clone())
            .filter(|&i| model.kind[i] != NodeKind::Absent)
            .count();
        let mut f = NodeFields {
            dim: D,
            position: Vec::with_capacity(n * D),
            kind: Vec::with_capacity(n),
            displacement: Vec::with_capacity(n * D),
            max_stretch: Vec::with_capacity(n),
            damage: Vec::with_capacity(n),
        };
        for run in runs {
            let _ = rows.each(run.clone(), |row| {
                f.position.extend_from_slice(row.position);
                f.kind.push(if row.fem { Self::FEM } else { Self::PD });
                f.displacement.extend_from_slice(row.displacement);
                f.max_stretch.push(row.max_stretch);
                f.damage.push(row.damage);
                Ok(())
            });
        }
        f
    }

    /// Number of nodes.
    pub fn len(&self) -> usize {
        self.kind.len()
    }

    /// Whether there are no nodes.
    pub fn is_empty(&self) -> bool {
        self.kind.is_empty()
    }

    /// The `final.csv` text: `id, x_m.., kind, ux_m.., max_stretch, damage`, numbers in
    /// shortest round-trip form (reading them back gives the same bits).
    pub fn to_csv(&self) -> String {
        let mut out = Vec::with_capacity(self.len() * (24 * (2 * self.dim + 2) + 12));
        self.write_csv(&mut out).expect("writing to memory");
        String::from_utf8(out).expect("the table is ASCII")
    }

    /// [`Self::to_csv`] into `w`, a row at a time.
    pub fn write_csv(&self, w: &mut dyn std::io::Write) -> std::io::Result<()> {
        Self::write_header(self.dim, w)?;
        self.write_rows(0, w)
    }

    /// The header line of `final.csv` for `dim` dimensions.
    pub fn write_header(dim: usize, w: &mut dyn std::io::Write) -> std::io::Result<()> {
        write!(w, "id")?;
        for a in AXES.iter().take(dim) {
            write!(w, ",{a}_m")?;
        }
        write!(w, ",kind")?;
        for a in AXES.iter().take(dim) {
            write!(w, ",u{a}_m")?;
        }
        writeln!(w, ",max_stretch,damage")
    }

    /// The rows of `final.csv` for these nodes, the first with id `first`.
    pub fn write_rows(&self, first: usize, w: &mut dyn std::io::Write) -> std::io::Result<()> {
        self.write_rows_of(0..self.len(), first, w)
    }

    /// The rows of `final.csv` for nodes `nodes` of these, the first with id `first`.
    pub fn write_rows_of(
        &self,
        nodes: std::ops::Range<usize>,
        first: usize,
        w: &mut dyn std::io::Write,
    ) -> std::io::Result<()> {
        let dim = self.dim;
        for (n, k) in nodes.enumerate() {
            let row = FinalRow {
                position: &self.position[k * dim..(k + 1) * dim],
                fem: self.kind[k] == Self::FEM,
                displacement: &self.displacement[k * dim..(k + 1) * dim],
                max_stretch: self.max_stretch[k],
                damage: self.damage[k],
            };
            row.write(first + n, w)?;
        }
        Ok(())
    }
}

/// One node's line of `final.csv`.
struct FinalRow<'a> {
    position: &'a [f64],
    fem: bool,
    displacement: &'a [f64],
    max_stretch: f64,
    damage: f64,
}

impl FinalRow<'_> {
    fn write(&self, id: usize, w: &mut dyn std::io::Write) -> std::io::Result<()> {
        write!(w, "{id}")?;
        for x in self.position {
            write!(w, ",{x:e}")?;
        }
        w.write_all(if self.fem { b",fem" } else { b",pd" })?;
        for u in self.displacement {
            write!(w, ",{u:e}")?;
        }
        writeln!(w, ",{:e},{:e}", self.max_stretch, self.damage)
    }
}

/// The rows of `final.csv` written straight from a model and its state, a node at a
/// time: a rank writes its rows without first gathering its nodes' fields (65 bytes
/// a node in 3D). [`NodeFields::of_runs`] collects the same rows.
pub(super) struct FinalRows<'a, const D: usize> {
    model: &'a Model<D>,
    s: &'a State<D>,
    damage: Vec<f64>,
    stretch: Vec<f64>,
}

impl<'a, const D: usize> FinalRows<'a, D> {
    pub(super) fn new(model: &'a Model<D>, s: &'a State<D>) -> Self {
        Self {
            model,
            s,
            damage: model.damage(),
            stretch: model.bonds.max_stretch(&s.u),
        }
    }

    /// Writes the rows of the nodes in `run` (a slot range), numbered from `first`;
    /// returns how many.
    pub(super) fn write(
        &self,
        run: std::ops::Range<usize>,
        first: usize,
        w: &mut dyn std::io::Write,
    ) -> std::io::Result<usize> {
        let mut n = 0;
        self.each(run, |row| {
            row.write(first + n, w)?;
            n += 1;
            Ok(())
        })
    }

    /// Hands `f` the row of each node in `run`, in slot order; returns how many.
    fn each(
        &self,
        run: std::ops::Range<usize>,
        mut f: impl FnMut(FinalRow<'_>) -> std::io::Result<()>,
    ) -> std::io::Result<usize> {
        let model = self.model;
        let mut n = 0;
        for i in run.filter(|&i| model.kind[i] != NodeKind::Absent) {
            let u: [f64; D] = std::array::from_fn(|d| self.s.u[d][i]);
            f(FinalRow {
                position: &model.position(i),
                fem: model.kind[i] == NodeKind::Fem,
                displacement: &u,
                max_stretch: self.stretch[i],
                damage: self.damage[i],
            })?;
            n += 1;
        }
        Ok(n)
    }
}

/// The analytical displacement field of the case's reference, if any.
#[allow(clippy::type_complexity)]
pub fn exact_field<const D: usize>(
    case: &CaseSpec,
    model: &Model<D>,
) -> Result<Option<Box<dyn Fn(&[f64; D]) -> [f64; D]>>, crate::InputError> {
    exact_field_for(case, model.setting, &model.material)
}

/// An owned analytical displacement field: position (m) to displacement (m).
pub type BoxedField<const D: usize> = Box<dyn Fn(&[f64; D]) -> [f64; D]>;

/// [`exact_field`] for a model of this setting and material (a lattice's or a mesh's).
pub fn exact_field_for<const D: usize>(
    case: &CaseSpec,
    setting: crate::material::Setting,
    material: &crate::material::Material,
) -> Result<Option<BoxedField<D>>, crate::InputError> {
    let Some(r) = &case.reference else {
        return Ok(None);
    };
    if r.kind != "uniaxial-tension" {
        return Err(crate::InputError::new(
            "reference.type",
            format!("unknown reference `{}`", r.kind),
            "use \"uniaxial-tension\"",
        ));
    }
    let axis = match r.axis.as_str() {
        "x" => 0,
        "y" => 1,
        "z" => 2,
        _ => usize::MAX,
    };
    if axis >= D {
        return Err(crate::InputError::new(
            "reference.axis",
            format!("axis `{}` does not exist in {D}D", r.axis),
            "use \"x\", \"y\" or \"z\"",
        ));
    }
    let o = r.origin.clone().unwrap_or(vec![0.0; D]);
    if o.len() != D {
        return Err(crate::InputError::new(
            "reference.origin",
            format!("needs {D} coordinates"),
            "",
        ));
    }
    let (p, e, nu) = (r.traction, material.youngs_modulus, material.poisson_ratio);
    // Plane strain holds ε_zz = 0: the in-plane response is plane stress's with
    // E' = E/(1 − ν²) and ν' = ν/(1 − ν).
    let (e, nu) = match setting {
        crate::material::Setting::PlaneStrain { .. } => (e / (1.0 - nu * nu), nu / (1.0 - nu)),
        _ => (e, nu),
    };
    Ok(Some(Box::new(move |x: &[f64; D]| {
        std::array::from_fn(|d| {
            if d == axis {
                p * (x[d] - o[d]) / e
            } else {
                -nu * p * (x[d] - o[d]) / e
            }
        })
    })))
}

/// Largest point-wise relative errors per axis and the norm error against the case's
/// analytical reference, if it has one.
pub fn reference_errors<const D: usize>(
    case: &CaseSpec,
    model: &Model<D>,
    u: &[Vec<f64>; D],
    rigid_free: bool,
) -> Result<Option<ReferenceErrors>, crate::InputError> {
    let Some(exact) = exact_field::<D>(case, model)? else {
        return Ok(None);
    };
    // `u` had its mean rigid motion removed (a pure-traction solve): so has the exact
    // field compared with it. On the uniform regular lattice the examples' exact fields
    // have none (their nodes are point-symmetric), so only perturbed points and graded
    // FEM (whose nodes thin out away from the PD zone) need the fit, and the uniform
    // lattice's figures keep their bits.
    let fit = (rigid_free && (model.arrangement.is_irregular() || model.graded.is_some()))
        .then(|| crate::solver::statics::RigidFit::of(model, |i| exact(&model.position(i))));
    let rigid_free_exact = |x: &[f64; D]| {
        let mut e = exact(x);
        if let Some(f) = &fit {
            let r = f.at(x);
            for d in 0..D {
                e[d] -= r[d];
            }
        }
        e
    };
    let exact: ExactField<'_, D> = &rigid_free_exact;
    let position = |i| model.position(i);
    let scale = reference_scale(&position, &exact, model.nodes());
    let scan = ReferenceScan::of(&position, u, (&exact, scale), model.nodes());
    Ok(Some(scan.errors(&position)))
}

/// The analytical field's largest component over `nodes` (m): relative errors are
/// taken where the exact component exceeds 1e-12 of it.
pub(super) fn reference_scale<const D: usize>(
    position: &dyn Fn(usize) -> [f64; D],
    exact: ExactField<'_, D>,
    nodes: impl Iterator<Item = usize>,
) -> f64 {
    nodes
        .map(|i| {
            exact(&position(i))
                .iter()
                .fold(0.0f64, |a, v| a.max(v.abs()))
        })
        .fold(0.0, f64::max)
}

/// An analytical displacement field: position (m) to displacement (m).
pub(super) type ExactField<'a, const D: usize> = &'a dyn Fn(&[f64; D]) -> [f64; D];

/// What [`reference_errors`] finds over some nodes, taken in slot order: per axis the
/// largest relative error and the first slot that has it, and the largest
/// `|u − u_exact|` and `|u_exact|` (m). Scans of consecutive slot ranges join in
/// order ([`Self::then`]) to the scan of their union.
#[derive(Clone, Copy, Debug)]
pub(super) struct ReferenceScan<const D: usize> {
    pub(super) max_rel: [f64; D],
    pub(super) at: [Option<usize>; D],
    pub(super) max_diff: f64,
    pub(super) max_exact: f64,
}

impl<const D: usize> ReferenceScan<D> {
    pub(super) fn of(
        position: &dyn Fn(usize) -> [f64; D],
        u: &[Vec<f64>; D],
        (exact, scale): (ExactField<'_, D>, f64),
        nodes: impl Iterator<Item = usize>,
    ) -> Self {
        let mut s = Self {
            max_rel: [0.0; D],
            at: [None; D],
            max_diff: 0.0,
            max_exact: 0.0,
        };
        for i in nodes {
            let x = position(i);
            let ue = exact(&x);
            let mut d2 = 0.0;
            let mut e2 = 0.0;
            for d in 0..D {
                if ue[d].abs() > 1e-12 * scale {
                    let rel = ((u[d][i] - ue[d]) / ue[d]).abs();
                    if rel > s.max_rel[d] {
                        s.max_rel[d] = rel;
                        s.at[d] = Some(i);
                    }
                }
                d2 += (u[d][i] - ue[d]).powi(2);
                e2 += ue[d] * ue[d];
            }
            s.max_diff = s.max_diff.max(d2.sqrt());
            s.max_exact = s.max_exact.max(e2.sqrt());
        }
        s
    }

    /// This scan joined with `other`'s, over other nodes: the larger error, and of
    /// equal errors the one at the lower slot, as one scan in slot order finds it, in
    /// whatever order the scans come (a pencil's nodes interleave with its
    /// neighbours').
    pub(super) fn then(mut self, other: &Self) -> Self {
        for d in 0..D {
            let lower = match (other.at[d], self.at[d]) {
                (Some(a), Some(b)) => a < b,
                _ => false,
            };
            let tie = other.max_rel[d] == self.max_rel[d] && lower;
            if other.max_rel[d] > self.max_rel[d] || tie {
                self.max_rel[d] = other.max_rel[d];
                self.at[d] = other.at[d];
            }
        }
        self.max_diff = self.max_diff.max(other.max_diff);
        self.max_exact = self.max_exact.max(other.max_exact);
        self
    }

    pub(super) fn errors(&self, position: &dyn Fn(usize) -> [f64; D]) -> ReferenceErrors {
        let mut r = ReferenceErrors {
            kind: "uniaxial-tension".into(),
            max_norm_error: self.max_diff / self.max_exact,
            ..Default::default()
        };
        let slots = [
            (&mut r.max_rel_error_x, &mut r.max_rel_error_x_at_m),
            (&mut r.max_rel_error_y, &mut r.max_rel_error_y_at_m),
            (&mut r.max_rel_error_z, &mut r.max_rel_error_z_at_m),
        ];
        for (d, (err, place)) in slots.into_iter().take(D).enumerate() {
            *err = Some(self.max_rel[d]);
            *place = self.at[d].map(|i| position(i).to_vec());
        }
        r
    }
}
