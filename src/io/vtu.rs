//! ParaView output: one VTK XML UnstructuredGrid (`.vtu`, ASCII) per snapshot, and a
//! `.pvd` collection that indexes them by time. Every node is a point carrying
//! displacement, velocity, damage, the largest bond stretch and kind (0 = PD, 1 = FEM); PD points are vertex
//! cells, FEM elements are line (1D), quad (2D) or hexahedron (3D) cells carrying their
//! centre strain and stress (Voigt order).

use crate::coupling::{Model, NodeKind};
use std::fmt::Write;

/// VTK's node order of a lattice element's corners (our corner `a` has axis-d offset
/// bit d of `a`; VTK goes round each face).
fn vtk_order(dim: usize) -> (&'static [usize], u8) {
    match dim {
        1 => (&[0, 1], 3),
        2 => (&[0, 1, 3, 2], 9),
        _ => (&[0, 1, 3, 2, 4, 5, 7, 6], 12),
    }
}

/// The `.vtu` text of one snapshot.
pub fn vtu<const D: usize>(model: &Model<D>, u: &[Vec<f64>; D], v: &[Vec<f64>; D]) -> String {
    let nodes: Vec<usize> = model.nodes().collect();
    let mut id = vec![u32::MAX; model.slots()];
    for (k, &i) in nodes.iter().enumerate() {
        id[i] = k as u32;
    }
    let damage = model.damage();
    let pd: Vec<usize> = nodes
        .iter()
        .copied()
        .filter(|&i| model.kind[i] == NodeKind::Pd)
        .collect();
    let elems: Vec<usize> = (0..model.slots())
        .filter(|&b| model.fem.has_element[b])
        .collect();
    let (order, vtk_type) = vtk_order(D);
    let mut s = String::new();
    let _ = writeln!(s, "<?xml version=\"1.0\"?>");
    let _ = writeln!(s, "<VTKFile type=\"UnstructuredGrid\" version=\"1.0\" byte_order=\"LittleEndian\" header_type=\"UInt64\">");
    let _ = writeln!(s, "<UnstructuredGrid>");
    let _ = writeln!(
        s,
        "<Piece NumberOfPoints=\"{}\" NumberOfCells=\"{}\">",
        nodes.len(),
        pd.len() + elems.len()
    );
    let vec3 = |s: &mut String, name: &str, f: &dyn Fn(usize, usize) -> f64| {
        let _ = writeln!(s, "<DataArray type=\"Float64\" Name=\"{name}\" NumberOfComponents=\"3\" format=\"ascii\">");
        for &i in &nodes {
            let c: [f64; 3] = std::array::from_fn(|d| if d < D { f(d, i) } else { 0.0 });
            let _ = writeln!(s, "{:e} {:e} {:e}", c[0], c[1], c[2]);
        }
        let _ = writeln!(s, "</DataArray>");
    };
    let _ = writeln!(s, "<PointData Vectors=\"displacement\" Scalars=\"damage\">");
    vec3(&mut s, "displacement", &|d, i| u[d][i]);
    vec3(&mut s, "velocity", &|d, i| v[d][i]);
    let _ = writeln!(
        s,
        "<DataArray type=\"Float64\" Name=\"damage\" format=\"ascii\">"
    );
    for &i in &nodes {
        let _ = writeln!(s, "{:e}", damage[i]);
    }
    let _ = writeln!(s, "</DataArray>");
    let stretch = model.bonds.max_stretch(u);
    let _ = writeln!(
        s,
        "<DataArray type=\"Float64\" Name=\"max_stretch\" format=\"ascii\">"
    );
    for &i in &nodes {
        let _ = writeln!(s, "{:e}", stretch[i]);
    }
    let _ = writeln!(s, "</DataArray>");
    let _ = writeln!(
        s,
        "<DataArray type=\"Int32\" Name=\"kind\" format=\"ascii\">"
    );
    for &i in &nodes {
        let _ = writeln!(s, "{}", u8::from(model.kind[i] == NodeKind::Fem));
    }
    let _ = writeln!(s, "</DataArray>\n</PointData>");
    // Element strain and stress at the centre (Voigt order: normal components, then
    // engineering shears / shear stresses); zero on the PD vertex cells.
    let nv = crate::fem::element::voigt(D);
    let el = &model.fem.element;
    let mut strains: Vec<Vec<f64>> = Vec::with_capacity(pd.len() + elems.len());
    strains.extend(pd.iter().map(|_| vec![0.0; nv]));
    strains.extend(elems.iter().map(|&b| model.fem.element_strain(b, u)));
    let stress = |e: &[f64]| -> Vec<f64> {
        (0..nv)
            .map(|r| (0..nv).map(|c| el.elasticity[r * nv + c] * e[c]).sum())
            .collect()
    };
    let _ = writeln!(s, "<CellData>");
    for (name, f) in [("strain", 0), ("stress_Pa", 1)] {
        let _ = writeln!(s, "<DataArray type=\"Float64\" Name=\"{name}\" NumberOfComponents=\"{nv}\" format=\"ascii\">");
        for e in &strains {
            let v = if f == 0 { e.clone() } else { stress(e) };
            let line: Vec<String> = v.iter().map(|x| format!("{x:e}")).collect();
            let _ = writeln!(s, "{}", line.join(" "));
        }
        let _ = writeln!(s, "</DataArray>");
    }
    let _ = writeln!(s, "</CellData>");
    let _ = writeln!(s, "<Points>");
    vec3(&mut s, "Points", &|d, i| model.grid.position(i)[d]);
    let _ = writeln!(s, "</Points>\n<Cells>");
    let _ = writeln!(
        s,
        "<DataArray type=\"Int64\" Name=\"connectivity\" format=\"ascii\">"
    );
    for &i in &pd {
        let _ = writeln!(s, "{}", id[i]);
    }
    for &b in &elems {
        let ids: Vec<String> = order
            .iter()
            .map(|&a| id[(b as isize + model.fem.corner_delta[a]) as usize].to_string())
            .collect();
        let _ = writeln!(s, "{}", ids.join(" "));
    }
    let _ = writeln!(
        s,
        "</DataArray>\n<DataArray type=\"Int64\" Name=\"offsets\" format=\"ascii\">"
    );
    let mut off = 0usize;
    for _ in &pd {
        off += 1;
        let _ = writeln!(s, "{off}");
    }
    for _ in &elems {
        off += order.len();
        let _ = writeln!(s, "{off}");
    }
    let _ = writeln!(
        s,
        "</DataArray>\n<DataArray type=\"UInt8\" Name=\"types\" format=\"ascii\">"
    );
    for _ in &pd {
        let _ = writeln!(s, "1");
    }
    for _ in &elems {
        let _ = writeln!(s, "{vtk_type}");
    }
    let _ = writeln!(
        s,
        "</DataArray>\n</Cells>\n</Piece>\n</UnstructuredGrid>\n</VTKFile>"
    );
    s
}

/// The `.pvd` text indexing `(time s, file name)` snapshots.
pub fn pvd(snapshots: &[(f64, String)]) -> String {
    let mut s = String::from(
        "<?xml version=\"1.0\"?>\n<VTKFile type=\"Collection\" version=\"0.1\">\n<Collection>\n",
    );
    for (t, f) in snapshots {
        let _ = writeln!(s, "<DataSet timestep=\"{t:e}\" part=\"0\" file=\"{f}\"/>");
    }
    s.push_str("</Collection>\n</VTKFile>\n");
    s
}
