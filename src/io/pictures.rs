//! The PNG pictures a run writes: damage map, displacement magnitude on the deformed
//! shape, error against an analytical reference, load–displacement curves.

use crate::coupling::Model;
use crate::plot::{FieldMap, LineChart};
use std::path::Path;

/// An analytical displacement field: position (m) → displacement (m).
pub type ExactField<'a, const D: usize> = &'a dyn Fn(&[f64; D]) -> [f64; D];

/// Points of the plotted plane (2D: all nodes; 3D: the layer nearest the middle of z;
/// 1D: none) as (slot, x, y).
fn plane<const D: usize>(model: &Model<D>) -> Vec<(usize, [f64; 2])> {
    if D < 2 {
        return Vec::new();
    }
    let zmid = if D == 3 {
        let zs: Vec<f64> = model.nodes().map(|i| model.grid.position(i)[2]).collect();
        let (lo, hi) = zs.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |a, &z| {
            (a.0.min(z), a.1.max(z))
        });
        let mid = 0.5 * (lo + hi);
        zs.iter()
            .copied()
            .min_by(|a, b| (a - mid).abs().total_cmp(&(b - mid).abs()))
            .unwrap_or(mid)
    } else {
        0.0
    };
    model
        .nodes()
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
    let pts = plane(model);
    if pts.is_empty() {
        return Ok(Vec::new());
    }
    let mut written = Vec::new();
    let slice = if D == 3 { " (mid-plane z slice)" } else { "" };
    let damage = model.damage();
    let xy: Vec<[f64; 2]> = pts.iter().map(|p| p.1).collect();
    let dv: Vec<f64> = pts.iter().map(|p| damage[p.0]).collect();
    let title = format!("{name}: damage{slice}");
    let map = FieldMap {
        title: &title,
        bar_label: "damage φ",
        points: &xy,
        values: &dv,
        cell: model.grid.spacing,
        range: Some((0.0, 1.0)),
        axes: ("x (m)", "y (m)"),
    };
    save(&dir.join("damage.png"), map.draw().to_png())?;
    written.push("damage.png".into());
    // Displacement magnitude on the deformed shape, magnified so the largest
    // displacement is 5 % of the body's size.
    let mag: Vec<f64> = pts
        .iter()
        .map(|p| (0..D).map(|d| u[d][p.0] * u[d][p.0]).sum::<f64>().sqrt())
        .collect();
    let umax = mag.iter().fold(0.0f64, |a, &b| a.max(b));
    let size = xy
        .iter()
        .fold(0.0f64, |a, p| a.max(p[0].abs()).max(p[1].abs()));
    let factor = if umax > 0.0 { 0.05 * size / umax } else { 0.0 };
    let deformed: Vec<[f64; 2]> = pts
        .iter()
        .map(|p| [p.1[0] + factor * u[0][p.0], p.1[1] + factor * u[1][p.0]])
        .collect();
    let title = format!("{name}: |u| on the deformed shape{slice}, displacements x {factor:.3e}");
    let map = FieldMap {
        title: &title,
        bar_label: "|u| (m)",
        points: &deformed,
        values: &mag,
        cell: model.grid.spacing,
        range: None,
        axes: ("x (m)", "y (m)"),
    };
    save(&dir.join("displacement.png"), map.draw().to_png())?;
    written.push("displacement.png".into());
    if let Some(ex) = exact {
        let ue: Vec<[f64; D]> = pts.iter().map(|p| ex(&model.grid.position(p.0))).collect();
        let emax = ue
            .iter()
            .map(|e| e.iter().map(|v| v * v).sum::<f64>().sqrt())
            .fold(0.0, f64::max);
        let err: Vec<f64> = pts
            .iter()
            .zip(&ue)
            .map(|(p, e)| {
                (0..D)
                    .map(|d| (u[d][p.0] - e[d]).powi(2))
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
        };
        save(&dir.join("error.png"), map.draw().to_png())?;
        written.push("error.png".into());
    }
    Ok(written)
}

/// Writes `load_displacement.png` from (legend, (displacement m, force N)) series.
pub fn load_displacement(
    dir: &Path,
    name: &str,
    series: Vec<(String, Vec<(f64, f64)>)>,
) -> std::io::Result<()> {
    let title = format!("{name}: load–displacement");
    let chart = LineChart {
        title: &title,
        axes: ("displacement of the loaded set (m)", "reaction force (N)"),
        series,
    };
    save(&dir.join("load_displacement.png"), chart.draw().to_png())
}
