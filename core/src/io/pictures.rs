//! The PNG pictures a run writes: damage map, displacement magnitude on the deformed
//! shape, error against an analytical reference, load–displacement curves.

use crate::coupling::Model;
use crate::plot::{FieldMap, LineChart};
use std::path::Path;

/// An analytical displacement field: position (m) → displacement (m).
pub type ExactField<'a, const D: usize> = &'a dyn Fn(&[f64; D]) -> [f64; D];

/// The slots a picture shows: the nodes, and with graded FEM also the lattice nodes
/// that coarse elements cover (drawn with the coarse field), so that the maps have no
/// holes where the elements are large.
fn shown<const D: usize>(model: &Model<D>) -> Box<dyn Iterator<Item = usize> + '_> {
    match &model.graded {
        Some(g) => Box::new((0..model.slots()).filter(|&i| g.in_body[i])),
        None => Box::new(model.nodes()),
    }
}

/// Points of the plotted plane (2D: all nodes; 3D: the layer nearest the middle of z;
/// 1D: none) as (slot, x, y).
fn plane<const D: usize>(model: &Model<D>) -> Vec<(usize, [f64; 2])> {
    if D < 2 {
        return Vec::new();
    }
    // Two passes over the shown slots rather than lists of them: on every rank of a
    // split run that was 16 bytes a node of the whole lattice.
    let zmid = if D == 3 {
        let z = |i: usize| model.grid.position(i)[2];
        let (lo, hi) = shown(model).fold((f64::INFINITY, f64::NEG_INFINITY), |a, i| {
            (a.0.min(z(i)), a.1.max(z(i)))
        });
        let mid = 0.5 * (lo + hi);
        shown(model)
            .map(z)
            .min_by(|a, b| (a - mid).abs().total_cmp(&(b - mid).abs()))
            .unwrap_or(mid)
    } else {
        0.0
    };
    shown(model)
        .filter(|&i| D == 2 || (model.grid.position(i)[2] - zmid).abs() < 0.25 * model.grid.spacing)
        .map(|i| {
            let x = model.grid.position(i);
            (i, [x[0], x[1]])
        })
        .collect()
}

fn save(path: &Path, png: Vec<u8>) -> std::io::Result<()> {
    super::write_atomic(path, &png)
}

/// Writes `damage.png` and `displacement.png` (and `error.png` when `exact` is given)
/// into `dir`. Returns the names written.
pub fn fields<const D: usize>(
    dir: &Path,
    name: &str,
    model: &Model<D>,
    u: &[Vec<f64>; D],
    exact: Option<ExactField<'_, D>>,
) -> std::io::Result<Vec<String>> {
    let filled;
    let u = match &model.graded {
        Some(g) => {
            let mut c = u.clone();
            g.fill_covered(&model.grid, &mut c);
            filled = c;
            &filled
        }
        None => u,
    };
    let damage = model.damage();
    let at = |i: usize| -> ([f64; D], f64) { (std::array::from_fn(|d| u[d][i]), damage[i]) };
    fields_at(dir, name, model, &at, exact)
}

/// The slots the field pictures read, in slot order: every node in 2D, the middle
/// layer in 3D. A run split across ranks gathers their values only.
pub fn plane_slots<const D: usize>(model: &Model<D>) -> Vec<usize> {
    plane(model).into_iter().map(|p| p.0).collect()
}

/// The displacement (m) and damage (–) of a slot, for [`fields_at`].
pub type FieldsAt<'a, const D: usize> = &'a dyn Fn(usize) -> ([f64; D], f64);

/// [`fields`] with the displacement (m) and damage (–) of slot `i` given by `at(i)`,
/// which is asked for the [`plane_slots`] only (a run split across ranks gathers just
/// those values on rank 0).
pub fn fields_at<const D: usize>(
    dir: &Path,
    name: &str,
    model: &Model<D>,
    at: FieldsAt<'_, D>,
    exact: Option<ExactField<'_, D>>,
) -> std::io::Result<Vec<String>> {
    let pts = plane(model);
    if pts.is_empty() {
        return Ok(Vec::new());
    }
    let u_of = |i: usize| at(i).0;
    let mut written = Vec::new();
    let slice = if D == 3 { " (mid-plane z slice)" } else { "" };
    let interface = |shift: &dyn Fn(usize) -> [f64; 2]| pd_fem_interface(model, &pts, shift);
    let outline = interface(&|_| [0.0, 0.0]);
    let xy: Vec<[f64; 2]> = pts.iter().map(|p| p.1).collect();
    // Each map's values live only while it is drawn: a large 2D model's pictures are
    // several arrays per node, and on several ranks rank 0 draws them alone.
    {
        let dv: Vec<f64> = pts.iter().map(|p| at(p.0).1).collect();
        let title = format!("{name}: damage{slice}");
        let map = FieldMap {
            title: &title,
            bar_label: "damage φ",
            points: &xy,
            values: &dv,
            cell: model.grid.spacing,
            range: Some((0.0, 1.0)),
            axes: ("x (m)", "y (m)"),
            outline: &outline,
            triangles: &[],
        };
        // A model that cannot break and has no pre-crack has nothing to show here.
        if model.critical_stretch.is_finite() || dv.iter().any(|&d| d > 0.0) {
            save(&dir.join("damage.png"), map.draw().to_png())?;
            written.push("damage.png".into());
        }
    }
    // Displacement magnitude on the deformed shape, magnified so the largest
    // displacement is 5 % of the body's size.
    let mag: Vec<f64> = pts
        .iter()
        .map(|p| u_of(p.0).iter().map(|v| v * v).sum::<f64>().sqrt())
        .collect();
    // The colour range and the magnification come from the 1st and 99th percentiles:
    // a few flying fragments of a broken body would otherwise set the whole range, and
    // the rest of the map would be one colour. Values beyond are drawn at the ends.
    let (lo, hi) = percentiles(&mag, 0.01, 0.99);
    let size = xy
        .iter()
        .fold(0.0f64, |a, p| a.max(p[0].abs()).max(p[1].abs()));
    let factor = if hi > 0.0 { 0.05 * size / hi } else { 0.0 };
    let deformed: Vec<[f64; 2]> = pts
        .iter()
        .zip(&mag)
        .map(|(p, &m)| {
            let k = if m > hi && m > 0.0 { hi / m } else { 1.0 };
            let u = u_of(p.0);
            let c: [f64; 2] = std::array::from_fn(|d| k * u[d]);
            [p.1[0] + factor * c[0], p.1[1] + factor * c[1]]
        })
        .collect();
    let moved = |i: usize| {
        let u = u_of(i);
        [factor * u[0], factor * u[1]]
    };
    let outline_deformed = interface(&moved);
    let title = format!("{name}: |u| on the deformed shape{slice}, displacements x {factor:.3e}; colours 1st-99th percentile");
    let map = FieldMap {
        title: &title,
        bar_label: "|u| (m)",
        points: &deformed,
        values: &mag,
        cell: model.grid.spacing,
        range: Some((
            lo,
            if hi > lo {
                hi
            } else {
                lo + f64::MIN_POSITIVE.max(hi.abs() * 1e-12)
            },
        )),
        axes: ("x (m)", "y (m)"),
        outline: &outline_deformed,
        triangles: &[],
    };
    save(&dir.join("displacement.png"), map.draw().to_png())?;
    written.push("displacement.png".into());
    if let Some(ex) = exact {
        let ue: Vec<[f64; D]> = pts.iter().map(|p| ex(&model.position(p.0))).collect();
        let emax = ue
            .iter()
            .map(|e| e.iter().map(|v| v * v).sum::<f64>().sqrt())
            .fold(0.0, f64::max);
        let err: Vec<f64> = pts
            .iter()
            .zip(&ue)
            .map(|(p, e)| {
                (0..D)
                    .map(|d| (u_of(p.0)[d] - e[d]).powi(2))
                    .sum::<f64>()
                    .sqrt()
                    / emax
            })
            .collect();
        let title = format!("{name}: |u − u_exact| / max |u_exact|{slice}");
        let map = FieldMap {
            title: &title,
            bar_label: "error (–)",
            points: &xy,
            values: &err,
            cell: model.grid.spacing,
            range: None,
            axes: ("x (m)", "y (m)"),
            outline: &outline,
            triangles: &[],
        };
        save(&dir.join("error.png"), map.draw().to_png())?;
        written.push("error.png".into());
    }
    Ok(written)
}

/// The `q` and `p` quantiles of `v` (nearest rank).
fn percentiles(v: &[f64], q: f64, p: f64) -> (f64, f64) {
    let mut s: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if s.is_empty() {
        return (0.0, 0.0);
    }
    s.sort_by(f64::total_cmp);
    let at = |f: f64| s[((f * (s.len() - 1) as f64).round() as usize).min(s.len() - 1)];
    (at(q), at(p))
}

/// The PD/FEM interface in the picture's plane: for every FEM node, the cell edge it
/// shares with each PD neighbour along x or y, moved by `shift` (m) of the two nodes'
/// mean (for the deformed map).
/// Writes `zone.png` (2D models): the PD points and the FEM element levels over the
/// whole body, for an adaptive or graded model at the end of its run: every lattice
/// node of the body is drawn, a node that coarse elements cover with their level.
pub fn zone<const D: usize>(
    dir: &Path,
    name: &str,
    model: &Model<D>,
) -> std::io::Result<Option<String>> {
    use crate::lattice::NodeKind;
    if D != 2 {
        return Ok(None);
    }
    let mut value = vec![f64::NAN; model.slots()];
    for i in model.nodes() {
        value[i] = match model.kind[i] {
            NodeKind::Pd => -1.0,
            _ => model.graded.as_ref().map_or(0.0, |g| g.level[i] as f64),
        };
    }
    let mut top = 0u8;
    if let Some(g) = &model.graded {
        top = g.max_level;
        for e in g.elements().iter().filter(|e| e.level > 0) {
            for s in crate::fem::GradedMesh::<D>::leaf_nodes(&model.grid, e.base, e.level) {
                if g.covered[s] {
                    value[s] = e.level as f64;
                }
            }
        }
    }
    let (xy, v): (Vec<[f64; 2]>, Vec<f64>) = (0..model.slots())
        .filter(|&i| value[i].is_finite())
        .map(|i| {
            let x = model.grid.position(i);
            ([x[0], x[1]], value[i])
        })
        .unzip();
    let title =
        format!("{name}: PD points (-1) and FEM element levels (0: one cell, L: 2^L cells)");
    let map = FieldMap {
        title: &title,
        bar_label: "level",
        points: &xy,
        values: &v,
        cell: model.grid.spacing,
        range: Some((-1.0, top.max(1) as f64)),
        axes: ("x (m)", "y (m)"),
        outline: &[],
        triangles: &[],
    };
    save(&dir.join("zone.png"), map.draw().to_png())?;
    Ok(Some("zone.png".into()))
}

fn pd_fem_interface<const D: usize>(
    model: &Model<D>,
    pts: &[(usize, [f64; 2])],
    shift: &dyn Fn(usize) -> [f64; 2],
) -> Vec<([f64; 2], [f64; 2])> {
    use crate::lattice::NodeKind;
    let h = 0.5 * model.grid.spacing;
    let mut out = Vec::new();
    for &(i, x) in pts {
        if model.kind[i] != NodeKind::Fem {
            continue;
        }
        for axis in 0..2 {
            let st = model.grid.strides[axis];
            for j in [i.wrapping_sub(st), i + st] {
                if j < model.kind.len() && model.kind[j] == NodeKind::Pd {
                    let (a, b) = (shift(i), shift(j));
                    let m = [0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1])];
                    let sign = if j > i { 1.0 } else { -1.0 };
                    let mut c = [x[0] + m[0], x[1] + m[1]];
                    c[axis] += sign * h;
                    let other = 1 - axis;
                    let (mut p, mut q) = (c, c);
                    p[other] -= h;
                    q[other] += h;
                    out.push((p, q));
                }
            }
        }
    }
    out
}

/// Writes `load_displacement.png` from (legend, (displacement m, force N)) series.
pub fn load_displacement(
    dir: &Path,
    name: &str,
    series: Vec<(String, Vec<(f64, f64)>)>,
) -> std::io::Result<()> {
    let axes = (
        "mean displacement of the loaded set (m)",
        "reaction force on the set (N, signed)",
    );
    chart(
        dir,
        "load_displacement.png",
        &format!("{name}: load–displacement"),
        axes,
        series,
    )
}

/// Writes `tip_speed.png` from (legend, (time µs, speed m/s)) series.
pub fn tip_speed(
    dir: &Path,
    name: &str,
    series: Vec<(String, Vec<(f64, f64)>)>,
) -> std::io::Result<()> {
    let axes = (
        "time (µs)",
        "mean tip speed over its last 10 spacings of growth (m/s)",
    );
    chart(
        dir,
        "tip_speed.png",
        &format!("{name}: crack-tip speed"),
        axes,
        series,
    )
}

fn chart(
    dir: &Path,
    file: &str,
    title: &str,
    axes: (&str, &str),
    series: Vec<(String, Vec<(f64, f64)>)>,
) -> std::io::Result<()> {
    let c = LineChart {
        title,
        axes,
        series,
    };
    save(&dir.join(file), c.draw().to_png())
}

/// A 3D mesh seen from +z: its boundary faces as triangles over the nodes' x–y
/// positions, lowest first, so that a painter's drawing shows the top surfaces (a
/// plate's top face and its stiffeners') over those below.
fn top_view<const D: usize>(model: &crate::coupling::mesh_model::MeshModel<D>) -> Vec<[usize; 3]> {
    let mut count: std::collections::HashMap<Vec<u32>, (u32, Vec<u32>)> =
        std::collections::HashMap::new();
    for c in model.mesh.cells() {
        for f in crate::fem::unstructured::cell_faces(model.mesh.kinds[c], model.mesh.element(c)) {
            let mut key = f.clone();
            key.sort_unstable();
            count.entry(key).or_insert((0, f)).0 += 1;
        }
    }
    let z = |i: u32| model.positions[i as usize][D - 1];
    let mut faces: Vec<(f64, [usize; 3])> = Vec::new();
    for (_, (n, f)) in count {
        if n != 1 {
            continue;
        }
        let mean = f.iter().map(|&i| z(i)).sum::<f64>() / f.len() as f64;
        let t = |a: usize, b: usize, c: usize| [f[a] as usize, f[b] as usize, f[c] as usize];
        faces.push((mean, t(0, 1, 2)));
        if f.len() == 4 {
            faces.push((mean, t(0, 2, 3)));
        }
    }
    // Sorted by height, then by corners: the drawing does not depend on the map's order.
    faces.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    faces.into_iter().map(|f| f.1).collect()
}

/// Writes `displacement.png` (the magnitude on the deformed mesh, magnified so the
/// largest displacement is 5 % of the part's size) and `stress.png` (von Mises, Pa) of
/// a 2D mesh model into `dir`; returns the names written. Each cell is drawn as
/// triangles shaded between its nodes' values.
pub fn mesh_fields<const D: usize>(
    dir: &Path,
    name: &str,
    model: &crate::coupling::mesh_model::MeshModel<D>,
    u: &[Vec<f64>; D],
    von_mises: &[f64],
    damage: Option<&[f64]>,
) -> std::io::Result<Vec<String>> {
    let triangles = if D == 2 {
        let mut triangles = Vec::new();
        for c in model.mesh.cells() {
            let n: Vec<usize> = model.mesh.element(c).iter().map(|&i| i as usize).collect();
            triangles.push([n[0], n[1], n[2]]);
            if n.len() == 4 {
                triangles.push([n[0], n[2], n[3]]);
            }
        }
        triangles
    } else {
        top_view(model)
    };
    let mag: Vec<f64> = (0..model.nodes())
        .map(|i| (0..D).map(|d| u[d][i] * u[d][i]).sum::<f64>().sqrt())
        .collect();
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for (p, _) in model
        .positions
        .iter()
        .zip(&model.used)
        .filter(|(_, &used)| used)
    {
        for d in 0..2 {
            lo[d] = lo[d].min(p[d]);
            hi[d] = hi[d].max(p[d]);
        }
    }
    let size = (hi[0] - lo[0]).max(hi[1] - lo[1]);
    let umax = mag.iter().copied().fold(0.0, f64::max);
    let k = if umax > 0.0 { 0.05 * size / umax } else { 0.0 };
    let deformed: Vec<[f64; 2]> = (0..model.nodes())
        .map(|i| {
            [
                model.positions[i][0] + k * u[0][i],
                model.positions[i][1] + k * u[1][i],
            ]
        })
        .collect();
    let reference: Vec<[f64; 2]> = model.positions.iter().map(|p| [p[0], p[1]]).collect();
    let mut written = Vec::new();
    let view = if D == 3 { ", seen from +z" } else { "" };
    let title = format!("{name}: |u| (m), shape magnified {k:.3e}×{view}");
    let map = FieldMap {
        title: &title,
        bar_label: "|u| (m)",
        points: &deformed,
        values: &mag,
        cell: 0.0,
        range: None,
        axes: ("x (m)", "y (m)"),
        outline: &[],
        triangles: &triangles,
    };
    save(&dir.join("displacement.png"), map.draw().to_png())?;
    written.push("displacement.png".to_string());
    // A uniform field (a patch test) varies by round-off only: drawn over ±1 % of its
    // value it shows as uniform, not as noise stretched over the whole colour bar.
    let finite = || von_mises.iter().copied().filter(|v| v.is_finite());
    let (lo, hi) = (
        finite().fold(f64::INFINITY, f64::min),
        finite().fold(f64::NEG_INFINITY, f64::max),
    );
    let range = (hi - lo < 1e-9 * hi.abs()).then(|| (lo - 0.01 * hi.abs(), hi + 0.01 * hi.abs()));
    let title = format!("{name}: von Mises stress (Pa){view}");
    let map = FieldMap {
        title: &title,
        bar_label: "σ_vM (Pa)",
        points: &reference,
        values: von_mises,
        cell: 0.0,
        range,
        axes: ("x (m)", "y (m)"),
        outline: &[],
        triangles: &triangles,
    };
    save(&dir.join("stress.png"), map.draw().to_png())?;
    written.push("stress.png".to_string());
    if let Some(damage) = damage {
        let title = format!("{name}: damage (fraction of a point's bonds broken){view}");
        let map = FieldMap {
            title: &title,
            bar_label: "damage",
            points: &reference,
            values: damage,
            cell: 0.0,
            range: Some((0.0, 1.0)),
            axes: ("x (m)", "y (m)"),
            outline: &[],
            triangles: &triangles,
        };
        save(&dir.join("damage.png"), map.draw().to_png())?;
        written.push("damage.png".to_string());
    }
    Ok(written)
}
