//! ParaView output: one VTK XML UnstructuredGrid (`.vtu`) per snapshot, its arrays in
//! VTK's inline binary form (base64 of a 64-bit byte count and the little-endian
//! values: 10.7 characters a number against about 22 in ASCII, and exact to the bit), and
//! a `.pvd` collection that indexes them by time. Every node is a point carrying
//! displacement, velocity, damage, the largest bond stretch and kind (0 = PD, 1 = FEM);
//! PD points are vertex cells, FEM elements are line (1D), quad (2D) or hexahedron (3D)
//! cells carrying their centre strain and stress (Voigt order). A PD point has no
//! element strain, so its strain and stress are NaN (ParaView shows them as "no
//! value"), never a stress-free zero.

use crate::coupling::{Model, NodeKind};
use base64::Engine;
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

/// Appends one binary `DataArray`: `bytes` are the values, little-endian, of VTK type
/// `ty`, `comps` to a tuple.
fn array(s: &mut String, ty: &str, name: &str, comps: usize, bytes: &[u8]) {
    let mut block = Vec::with_capacity(8 + bytes.len());
    block.extend_from_slice(&(bytes.len() as u64).to_le_bytes());
    block.extend_from_slice(bytes);
    let _ = writeln!(
        s,
        "<DataArray type=\"{ty}\" Name=\"{name}\" NumberOfComponents=\"{comps}\" format=\"binary\">"
    );
    s.push_str(&base64::engine::general_purpose::STANDARD.encode(&block));
    s.push_str("\n</DataArray>\n");
}

fn f64s(v: impl Iterator<Item = f64>) -> Vec<u8> {
    v.flat_map(|x| x.to_le_bytes()).collect()
}

/// The `.vtu` text of one snapshot.
pub fn vtu<const D: usize>(model: &Model<D>, u: &[Vec<f64>; D], v: &[Vec<f64>; D]) -> String {
    vtu_piece(
        model,
        u,
        v,
        &model.damage(),
        &model.bonds.max_stretch(u),
        None,
    )
}

/// The `.vtu` text of one snapshot, or with `own` of one rank's piece of it: the PD
/// points and the elements (by lowest corner) in those slots, and as points the nodes
/// there and the corners of those elements (a piece's boundary points repeat in the
/// next piece, as ParaView expects). `damage` and `stretch` are per slot, valid on
/// every point written.
pub fn vtu_piece<const D: usize>(
    model: &Model<D>,
    u: &[Vec<f64>; D],
    v: &[Vec<f64>; D],
    damage: &[f64],
    stretch: &[f64],
    own: Option<&[std::ops::Range<usize>]>,
) -> String {
    let slots = model.slots();
    let whole = 0..slots;
    let own = own.unwrap_or(std::slice::from_ref(&whole));
    let own_slots = || own.iter().flat_map(|r| r.clone());
    let elems: Vec<usize> = own_slots().filter(|&b| model.fem.has_element[b]).collect();
    let mut keep = vec![false; slots];
    for i in own_slots() {
        keep[i] = model.kind[i] != NodeKind::Absent;
    }
    for &b in &elems {
        for &dd in &model.fem.corner_delta {
            keep[(b as isize + dd) as usize] = true;
        }
    }
    // The kept slots lie in `own` and one element reach past it: scan and number
    // those only, so that a rank's piece touches its part of the lattice alone (the
    // unwritten `false` pages of `keep` read as the shared zero page).
    let reach: usize = model.grid.strides.iter().sum();
    let (lo, hi) = match (own.first(), own.last()) {
        (Some(a), Some(b)) => (a.start, b.end),
        _ => (0, 0),
    };
    let span = lo.saturating_sub(reach)..(hi + reach).min(slots);
    let nodes: Vec<usize> = span.clone().filter(|&i| keep[i]).collect();
    // `nodes` ascends: a node's number is its place there.
    let id = |i: usize| nodes.binary_search(&i).expect("a kept node") as u32;
    let in_own = |i: usize| {
        let k = own.partition_point(|r| r.end <= i);
        k < own.len() && own[k].contains(&i)
    };
    let pd: Vec<usize> = nodes
        .iter()
        .copied()
        .filter(|&i| in_own(i) && model.kind[i] == NodeKind::Pd)
        .collect();
    // Graded elements whose corners are all nodes (a corner on a coarser element's
    // edge is not a node: its cell is left out, its nodes still show).
    let graded: Vec<(u8, Vec<usize>)> = model.graded.as_ref().map_or_else(Vec::new, |g| {
        g.elements()
            .iter()
            .filter(|e| e.corners.iter().all(|c| c.len() == 1))
            .map(|e| (e.level, e.corners.iter().map(|c| c[0].0).collect()))
            .collect()
    });
    let (order, vtk_type) = vtk_order(D);
    let mut s = String::new();
    let _ = writeln!(s, "<?xml version=\"1.0\"?>");
    let _ = writeln!(s, "<VTKFile type=\"UnstructuredGrid\" version=\"1.0\" byte_order=\"LittleEndian\" header_type=\"UInt64\">");
    let _ = writeln!(s, "<UnstructuredGrid>");
    let _ = writeln!(
        s,
        "<Piece NumberOfPoints=\"{}\" NumberOfCells=\"{}\">",
        nodes.len(),
        pd.len() + elems.len() + graded.len()
    );
    let vec3 = |f: &dyn Fn(usize, usize) -> f64| {
        f64s(
            nodes
                .iter()
                .flat_map(|&i| (0..3).map(move |d| if d < D { f(d, i) } else { 0.0 })),
        )
    };
    let _ = writeln!(s, "<PointData Vectors=\"displacement\" Scalars=\"damage\">");
    array(&mut s, "Float64", "displacement", 3, &vec3(&|d, i| u[d][i]));
    array(&mut s, "Float64", "velocity", 3, &vec3(&|d, i| v[d][i]));
    array(
        &mut s,
        "Float64",
        "damage",
        1,
        &f64s(nodes.iter().map(|&i| damage[i])),
    );
    array(
        &mut s,
        "Float64",
        "max_stretch",
        1,
        &f64s(nodes.iter().map(|&i| stretch[i])),
    );
    if let Some(dil) = &model.lps {
        // The state-based model's dilatation (trace of the strain), PD points and FEM
        // nodes alike.
        let theta = dil.theta(&model.bonds, &model.fem, u);
        array(
            &mut s,
            "Float64",
            "dilatation",
            1,
            &f64s(nodes.iter().map(|&i| theta[i])),
        );
    }
    let kind: Vec<u8> = nodes
        .iter()
        .flat_map(|&i| i32::from(model.kind[i] == NodeKind::Fem).to_le_bytes())
        .collect();
    array(&mut s, "Int32", "kind", 1, &kind);
    // Graded FEM: the coarsest element level a node is a corner of (0: one-cell).
    let level: Vec<u8> = nodes
        .iter()
        .flat_map(|&i| i32::from(model.graded.as_ref().map_or(0, |g| g.level[i])).to_le_bytes())
        .collect();
    array(&mut s, "Int32", "level", 1, &level);
    let _ = writeln!(s, "</PointData>");
    // Element strain and stress at the centre (Voigt order: normal components, then
    // engineering shears / shear stresses); NaN on the PD vertex cells.
    let nv = crate::fem::element::voigt(D);
    let el = &model.fem.element;
    let strains: Vec<Vec<f64>> = elems
        .iter()
        .map(|&b| model.fem.element_strain(b, u))
        .collect();
    let stress = |e: &[f64]| -> Vec<f64> {
        (0..nv)
            .map(|r| (0..nv).map(|c| el.elasticity[r * nv + c] * e[c]).sum())
            .collect()
    };
    let _ = writeln!(s, "<CellData>");
    for (name, of_stress) in [("strain", false), ("stress_Pa", true)] {
        let pd_part = std::iter::repeat_n(f64::NAN, pd.len() * nv);
        let fem_part = strains
            .iter()
            .flat_map(|e| if of_stress { stress(e) } else { e.clone() });
        let graded_part = std::iter::repeat_n(f64::NAN, graded.len() * nv);
        array(
            &mut s,
            "Float64",
            name,
            nv,
            &f64s(pd_part.chain(fem_part).chain(graded_part)),
        );
    }
    let cell_level: Vec<u8> = std::iter::repeat_n(0i32, pd.len() + elems.len())
        .chain(graded.iter().map(|g| i32::from(g.0)))
        .flat_map(|l| l.to_le_bytes())
        .collect();
    array(&mut s, "Int32", "level", 1, &cell_level);
    let _ = writeln!(s, "</CellData>");
    let _ = writeln!(s, "<Points>");
    array(
        &mut s,
        "Float64",
        "Points",
        3,
        &vec3(&|d, i| model.grid.position(i)[d]),
    );
    let _ = writeln!(s, "</Points>\n<Cells>");
    let mut conn: Vec<u8> = pd
        .iter()
        .flat_map(|&i| (id(i) as i64).to_le_bytes())
        .collect();
    for &b in &elems {
        for &a in order {
            let c = id((b as isize + model.fem.corner_delta[a]) as usize) as i64;
            conn.extend_from_slice(&c.to_le_bytes());
        }
    }
    for (_, corners) in &graded {
        for &a in order {
            conn.extend_from_slice(&(id(corners[a]) as i64).to_le_bytes());
        }
    }
    array(&mut s, "Int64", "connectivity", 1, &conn);
    let cells = (elems.len() + graded.len()) as i64;
    let offsets: Vec<u8> = (1..=pd.len() as i64)
        .chain((1..=cells).map(|k| pd.len() as i64 + k * order.len() as i64))
        .flat_map(|o| o.to_le_bytes())
        .collect();
    array(&mut s, "Int64", "offsets", 1, &offsets);
    let types: Vec<u8> = std::iter::repeat_n(1u8, pd.len())
        .chain(std::iter::repeat_n(vtk_type, cells as usize))
        .collect();
    array(&mut s, "UInt8", "types", 1, &types);
    let _ = writeln!(s, "</Cells>\n</Piece>\n</UnstructuredGrid>\n</VTKFile>");
    s
}

/// The `.pvtu` text that joins one snapshot's `pieces` (file names beside it), with the
/// arrays [`vtu_piece`] writes for a `dim`-dimensional model.
pub fn pvtu(dim: usize, lps: bool, pieces: &[String]) -> String {
    let nv = crate::fem::element::voigt(dim);
    let mut s = String::from("<?xml version=\"1.0\"?>\n<VTKFile type=\"PUnstructuredGrid\" version=\"1.0\" byte_order=\"LittleEndian\" header_type=\"UInt64\">\n<PUnstructuredGrid GhostLevel=\"0\">\n<PPointData Vectors=\"displacement\" Scalars=\"damage\">\n");
    let mut point = vec![
        ("Float64", "displacement", 3),
        ("Float64", "velocity", 3),
        ("Float64", "damage", 1),
        ("Float64", "max_stretch", 1),
    ];
    if lps {
        point.push(("Float64", "dilatation", 1));
    }
    point.extend([("Int32", "kind", 1), ("Int32", "level", 1)]);
    for (ty, name, comps) in point {
        let _ = writeln!(
            s,
            "<PDataArray type=\"{ty}\" Name=\"{name}\" NumberOfComponents=\"{comps}\"/>"
        );
    }
    s.push_str("</PPointData>\n<PCellData>\n");
    for (ty, name, comps) in [
        ("Float64", "strain", nv),
        ("Float64", "stress_Pa", nv),
        ("Int32", "level", 1),
    ] {
        let _ = writeln!(
            s,
            "<PDataArray type=\"{ty}\" Name=\"{name}\" NumberOfComponents=\"{comps}\"/>"
        );
    }
    s.push_str("</PCellData>\n<PPoints>\n<PDataArray type=\"Float64\" Name=\"Points\" NumberOfComponents=\"3\"/>\n</PPoints>\n");
    for p in pieces {
        let _ = writeln!(s, "<Piece Source=\"{p}\"/>");
    }
    s.push_str("</PUnstructuredGrid>\n</VTKFile>\n");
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
