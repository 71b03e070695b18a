//! ParaView output: one VTK XML UnstructuredGrid (`.vtu`) per snapshot, its arrays in
//! VTK's inline binary form (base64 of a 64-bit byte count and the little-endian
//! values: 10.7 characters a number against about 22 in ASCII, and exact to the bit), and
//! a `.pvd` collection that indexes them by time. Every node is a point carrying
//! displacement, velocity, damage, the largest bond stretch and kind (0 = PD, 1 = FEM);
//! PD points are vertex cells, FEM elements are line (1D), quad (2D) or hexahedron (3D)
//! cells carrying their centre strain and stress (Voigt order). A PD point has no
//! element strain, so its strain and stress are NaN (ParaView shows them as "no
//! value"), never a stress-free zero.

use crate::coupling::Model;
use crate::lattice::NodeKind;
use base64::write::EncoderWriter;
use std::fmt::Write as _;
use std::io::{self, Write};

/// VTK's node order of a lattice element's corners (our corner `a` has axis-d offset
/// bit d of `a`; VTK goes round each face).
fn vtk_order(dim: usize) -> (&'static [usize], u8) {
    match dim {
        1 => (&[0, 1], 3),
        2 => (&[0, 1, 3, 2], 9),
        _ => (&[0, 1, 3, 2, 4, 5, 7, 6], 12),
    }
}

/// Writes one binary `DataArray` of `count` values of VTK type `ty` (`size` bytes each,
/// `comps` to a tuple), streaming `values`' little-endian bytes through the base64
/// encoder: no array is held in memory, whole or encoded. The text is that of encoding
/// the byte count and the values in one piece.
fn array<W: Write + ?Sized, const N: usize>(
    w: &mut W,
    (ty, name, comps): (&str, &str, usize),
    count: usize,
    values: impl Iterator<Item = [u8; N]>,
) -> io::Result<()> {
    writeln!(
        w,
        "<DataArray type=\"{ty}\" Name=\"{name}\" NumberOfComponents=\"{comps}\" format=\"binary\">"
    )?;
    {
        let engine = &base64::engine::general_purpose::STANDARD;
        // The buffer hands the encoder long runs, not one value at a time.
        let mut b = io::BufWriter::with_capacity(1 << 16, EncoderWriter::new(&mut *w, engine));
        b.write_all(&((count * N) as u64).to_le_bytes())?;
        let mut written = 0;
        for v in values {
            b.write_all(&v)?;
            written += 1;
        }
        debug_assert_eq!(written, count, "{name}: values against the count written");
        b.into_inner().map_err(|e| e.into_error())?.finish()?;
    }
    w.write_all(b"\n</DataArray>\n")
}

fn f64s(v: impl Iterator<Item = f64>) -> impl Iterator<Item = [u8; 8]> {
    v.map(f64::to_le_bytes)
}

fn i32s(v: impl Iterator<Item = i32>) -> impl Iterator<Item = [u8; 4]> {
    v.map(i32::to_le_bytes)
}

fn i64s(v: impl Iterator<Item = i64>) -> impl Iterator<Item = [u8; 8]> {
    v.map(i64::to_le_bytes)
}

/// A point field's three components per node (zero past `D`), as bytes.
fn vec3<'a, const D: usize>(
    nodes: &'a [usize],
    f: &'a dyn Fn(usize, usize) -> f64,
) -> impl Iterator<Item = [u8; 8]> + 'a {
    f64s(
        nodes
            .iter()
            .flat_map(move |&i| (0..3).map(move |d| if d < D { f(d, i) } else { 0.0 })),
    )
}

/// A per-slot scalar at the nodes, as bytes.
fn scalars<'a>(nodes: &'a [usize], f: &'a [f64]) -> impl Iterator<Item = [u8; 8]> + 'a {
    f64s(nodes.iter().map(move |&i| f[i]))
}

/// Writes the `.vtu` of one snapshot to `w`.
pub fn write_vtu<const D: usize, W: Write + ?Sized>(
    w: &mut W,
    model: &Model<D>,
    u: &[Vec<f64>; D],
    v: &[Vec<f64>; D],
) -> io::Result<()> {
    let fields = PointFields {
        u,
        v,
        damage: &model.damage(),
        stretch: &model.bonds.max_stretch(u),
    };
    write_vtu_piece(w, model, fields, None)
}

/// What a snapshot shows at the points, per slot: displacement and velocity (m, m/s),
/// damage and the largest bond stretch (1), valid on every point written.
pub struct PointFields<'a, const D: usize> {
    /// Displacement planes (m).
    pub u: &'a [Vec<f64>; D],
    /// Velocity planes (m/s).
    pub v: &'a [Vec<f64>; D],
    /// Damage, the broken share of a point's bonds (1).
    pub damage: &'a [f64],
    /// The largest stretch of a point's intact bonds (1).
    pub stretch: &'a [f64],
}

/// Writes the `.vtu` of one snapshot to `w`, or with `own` of one rank's piece of it:
/// the PD points and the elements (by lowest corner) in those slots, and as points the
/// nodes there and the corners of those elements (a piece's boundary points repeat in
/// the next piece, as ParaView expects). The arrays are streamed: a rank holds its node
/// list, not the file.
pub fn write_vtu_piece<const D: usize, W: Write + ?Sized>(
    w: &mut W,
    model: &Model<D>,
    fields: PointFields<'_, D>,
    own: Option<&[std::ops::Range<usize>]>,
) -> io::Result<()> {
    let PointFields {
        u,
        v,
        damage,
        stretch,
    } = fields;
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
    drop(keep);
    // `nodes` ascends: a node's number is its place there.
    let id = |i: usize| nodes.binary_search(&i).expect("a kept node") as i64;
    let in_own = |i: usize| {
        let k = own.partition_point(|r| r.end <= i);
        k < own.len() && own[k].contains(&i)
    };
    let is_pd = |i: &usize| in_own(*i) && model.kind[*i] == NodeKind::Pd;
    let pd = nodes.iter().filter(|i| is_pd(i)).count();
    let pd_nodes = || nodes.iter().copied().filter(is_pd);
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
    let n = nodes.len();
    let cells = elems.len() + graded.len();
    writeln!(w, "<?xml version=\"1.0\"?>")?;
    writeln!(w, "<VTKFile type=\"UnstructuredGrid\" version=\"1.0\" byte_order=\"LittleEndian\" header_type=\"UInt64\">")?;
    writeln!(w, "<UnstructuredGrid>")?;
    writeln!(
        w,
        "<Piece NumberOfPoints=\"{n}\" NumberOfCells=\"{}\">",
        pd + cells
    )?;
    let vec3 = |f| vec3::<D>(&nodes, f);
    let scalars = |f| scalars(&nodes, f);
    writeln!(w, "<PointData Vectors=\"displacement\" Scalars=\"damage\">")?;
    let disp = |d: usize, i: usize| u[d][i];
    let vel = |d: usize, i: usize| v[d][i];
    array(w, ("Float64", "displacement", 3), 3 * n, vec3(&disp))?;
    array(w, ("Float64", "velocity", 3), 3 * n, vec3(&vel))?;
    array(w, ("Float64", "damage", 1), n, scalars(damage))?;
    array(w, ("Float64", "max_stretch", 1), n, scalars(stretch))?;
    if let Some(dil) = &model.lps {
        // The state-based model's dilatation (trace of the strain), PD points and FEM
        // nodes alike.
        let theta = dil.theta(&model.bonds, model.fem.cells(), u);
        array(w, ("Float64", "dilatation", 1), n, scalars(&theta))?;
    }
    let kind = nodes
        .iter()
        .map(|&i| i32::from(model.kind[i] == NodeKind::Fem));
    array(w, ("Int32", "kind", 1), n, i32s(kind))?;
    // Graded FEM: the coarsest element level a node is a corner of (0: one-cell).
    let level = nodes
        .iter()
        .map(|&i| i32::from(model.graded.as_ref().map_or(0, |g| g.level[i])));
    array(w, ("Int32", "level", 1), n, i32s(level))?;
    writeln!(w, "</PointData>")?;
    // Element strain and stress at the centre (Voigt order: normal components, then
    // engineering shears / shear stresses); NaN on the PD vertex cells. Each is
    // computed where it is written, once for the strains and once for the stresses.
    let nv = crate::fem::element::voigt(D);
    let el = &model.fem.element;
    let stress = |e: &[f64]| -> Vec<f64> {
        (0..nv)
            .map(|r| (0..nv).map(|c| el.elasticity[r * nv + c] * e[c]).sum())
            .collect()
    };
    writeln!(w, "<CellData>")?;
    for (name, of_stress) in [("strain", false), ("stress_Pa", true)] {
        let pd_part = std::iter::repeat_n(f64::NAN, pd * nv);
        let fem_part = elems.iter().flat_map(|&b| {
            let e = model.fem.element_strain(b, u);
            if of_stress {
                stress(&e)
            } else {
                e
            }
        });
        let graded_part = std::iter::repeat_n(f64::NAN, graded.len() * nv);
        let values = f64s(pd_part.chain(fem_part).chain(graded_part));
        array(w, ("Float64", name, nv), (pd + cells) * nv, values)?;
    }
    let cell_level =
        std::iter::repeat_n(0i32, pd + elems.len()).chain(graded.iter().map(|g| i32::from(g.0)));
    array(w, ("Int32", "level", 1), pd + cells, i32s(cell_level))?;
    writeln!(w, "</CellData>")?;
    writeln!(w, "<Points>")?;
    let position = |d: usize, i: usize| model.position(i)[d];
    array(w, ("Float64", "Points", 3), 3 * n, vec3(&position))?;
    writeln!(w, "</Points>\n<Cells>")?;
    let corners = |b: usize| {
        order
            .iter()
            .map(move |&a| (b as isize + model.fem.corner_delta[a]) as usize)
    };
    let conn = pd_nodes()
        .map(id)
        .chain(elems.iter().flat_map(|&b| corners(b).map(id)))
        .chain(
            graded
                .iter()
                .flat_map(|(_, c)| order.iter().map(|&a| id(c[a]))),
        );
    let links = pd + cells * order.len();
    array(w, ("Int64", "connectivity", 1), links, i64s(conn))?;
    let offsets =
        (1..=pd as i64).chain((1..=cells as i64).map(|k| pd as i64 + k * order.len() as i64));
    array(w, ("Int64", "offsets", 1), pd + cells, i64s(offsets))?;
    let types = std::iter::repeat_n(1u8, pd).chain(std::iter::repeat_n(vtk_type, cells));
    array(w, ("UInt8", "types", 1), pd + cells, types.map(|t| [t]))?;
    writeln!(w, "</Cells>\n</Piece>\n</UnstructuredGrid>\n</VTKFile>")
}

/// The `.pvtu` text that joins one snapshot's `pieces` (file names beside it), with the
/// arrays [`write_vtu_piece`] writes for a `dim`-dimensional model.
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

/// Writes the `.vtu` of a mesh model's solution to `w`: the mesh's own cells
/// (triangles, quadrilaterals, tetrahedra, hexahedra; their node order is Gmsh's, which
/// for these types is VTK's), the displacement and the smoothed stress at the points,
/// and each cell's centroid stress. `stress` is per node, `cell_stress` per element,
/// both Voigt order.
pub fn write_mesh_vtu<const D: usize, W: Write + ?Sized>(
    w: &mut W,
    model: &crate::coupling::mesh_model::MeshModel<D>,
    u: &[Vec<f64>; D],
    stress: &[Vec<f64>],
    cell_stress: &[Vec<f64>],
    damage: Option<&[f64]>,
) -> io::Result<()> {
    let el = &model.elements;
    let n = model.nodes();
    let nv = crate::fem::element::voigt(D);
    writeln!(w, "<?xml version=\"1.0\"?>")?;
    writeln!(
        w,
        "<VTKFile type=\"UnstructuredGrid\" version=\"1.0\" byte_order=\"LittleEndian\" header_type=\"UInt64\">"
    )?;
    writeln!(w, "<UnstructuredGrid>")?;
    writeln!(
        w,
        "<Piece NumberOfPoints=\"{n}\" NumberOfCells=\"{}\">",
        el.len()
    )?;
    writeln!(w, "<Points>")?;
    let nodes: Vec<usize> = (0..n).collect();
    let pos = |d: usize, i: usize| model.positions[i][d];
    array(w, ("Float64", "Points", 3), 3 * n, vec3::<D>(&nodes, &pos))?;
    writeln!(w, "</Points>")?;
    writeln!(w, "<PointData Vectors=\"displacement\">")?;
    let disp = |d: usize, i: usize| u[d][i];
    array(
        w,
        ("Float64", "displacement", 3),
        3 * n,
        vec3::<D>(&nodes, &disp),
    )?;
    array(
        w,
        ("Float64", "stress", nv),
        nv * n,
        f64s(stress.iter().flat_map(|s| s.iter().copied())),
    )?;
    let mises: Vec<f64> = stress
        .iter()
        .map(|s| {
            crate::coupling::mesh_model::von_mises(s, model.setting, model.material.poisson_ratio)
        })
        .collect();
    array(w, ("Float64", "von_mises", 1), n, scalars(&nodes, &mises))?;
    if let Some(damage) = damage {
        array(w, ("Float64", "damage", 1), n, scalars(&nodes, damage))?;
    }
    writeln!(w, "</PointData>")?;
    writeln!(w, "<CellData>")?;
    array(
        w,
        ("Float64", "stress", nv),
        nv * el.len(),
        f64s(cell_stress.iter().flat_map(|s| s.iter().copied())),
    )?;
    writeln!(w, "</CellData>")?;
    writeln!(w, "<Cells>")?;
    array(
        w,
        ("Int64", "connectivity", 1),
        el.nodes.len(),
        i64s(el.nodes.iter().map(|&i| i as i64)),
    )?;
    array(
        w,
        ("Int64", "offsets", 1),
        el.len(),
        i64s(el.offsets[1..].iter().map(|&o| o as i64)),
    )?;
    writeln!(
        w,
        "<DataArray type=\"UInt8\" Name=\"types\" format=\"ascii\">"
    )?;
    let mut line = String::new();
    for k in &el.kinds {
        let _ = write!(line, "{} ", k.vtk_type());
    }
    writeln!(w, "{}", line.trim_end())?;
    writeln!(w, "</DataArray>")?;
    writeln!(w, "</Cells>")?;
    writeln!(w, "</Piece>")?;
    writeln!(w, "</UnstructuredGrid>")?;
    writeln!(w, "</VTKFile>")?;
    Ok(())
}
