//! A closed triangulated surface read from an STL file (text or binary), as a body:
//! which points lie inside it.
//!
//! The inside test is the winding number along a ray in +x: each triangle whose
//! projection on the y–z plane covers the point and whose plane lies ahead of it adds
//! the sign of its normal's x component. Points on shared edges of the projection are
//! given to exactly one of the triangles by the top-left rule of rasterisers, so a ray
//! through an edge or a vertex counts once, and the sum is exact for every point not
//! on the surface itself. Triangles are binned on a y–z grid so that a query looks at
//! a few of them. The surface must be closed and consistently oriented (every edge
//! shared by exactly two triangles that run it in opposite directions); an open one
//! has no inside and is refused naming an open edge.

use std::collections::HashMap;
use std::fmt;
use std::path::Path;

/// A closed, consistently oriented triangulated surface (m).
#[derive(Clone, PartialEq)]
pub struct Surface {
    /// The triangles, in file order, with their vertices in file order.
    pub triangles: Vec<[[f64; 3]; 3]>,
    /// Lower and upper corner of the bounding box (m).
    pub lo: [f64; 3],
    /// Upper corner (m).
    pub hi: [f64; 3],
    /// How far outside its bins a triangle is listed (m): 1e-9 of the box's diagonal,
    /// the largest boundary tolerance [`Self::contains`] honours exactly.
    margin: f64,
    /// Bins of the y–z grid over the bounding box: `bin_start[b]..bin_start[b+1]` in
    /// `bin_items`, triangle indices.
    bins: usize,
    bin_start: Vec<usize>,
    bin_items: Vec<u32>,
}

impl fmt::Debug for Surface {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "Surface {{ {} triangles, box {:?}–{:?} }}",
            self.triangles.len(),
            self.lo,
            self.hi
        )
    }
}

/// Why an STL file cannot be a body.
#[derive(Clone, Debug, PartialEq)]
pub struct StlError {
    /// What is wrong, with the line (text) or triangle (binary) where it is.
    pub problem: String,
    /// How to fix it.
    pub hint: String,
}

impl fmt::Display for StlError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.problem)?;
        if !self.hint.is_empty() {
            write!(f, " (hint: {})", self.hint)?;
        }
        Ok(())
    }
}

fn err(problem: impl Into<String>, hint: &str) -> StlError {
    StlError {
        problem: problem.into(),
        hint: hint.into(),
    }
}

const HINT_EXPORT: &str =
    "export the part as STL (text or binary) from the CAD tool, or with Gmsh: gmsh part.geo -2 -format stl";

/// Reads the STL file at `path`.
pub fn read_file(path: &Path) -> Result<Surface, StlError> {
    // A FIFO or a device would be read until it ends, which may be never.
    if std::fs::metadata(path).is_ok_and(|m| !m.is_file()) {
        return Err(err(
            format!("{} is not a regular file", path.display()),
            "give the path of an .stl file",
        ));
    }
    let bytes = std::fs::read(path).map_err(|e| {
        err(
            format!("cannot read {}: {e}", path.display()),
            "check the path (relative to the case file) and the file's permissions",
        )
    })?;
    parse(&bytes)
}

/// Reads a surface from the bytes of an STL file: binary when the triangle count in
/// its header matches its length (a binary header may itself begin with "solid"),
/// text when it begins with `solid`.
pub fn parse(bytes: &[u8]) -> Result<Surface, StlError> {
    let binary_count = (bytes.len() >= 84)
        .then(|| u32::from_le_bytes([bytes[80], bytes[81], bytes[82], bytes[83]]) as usize);
    let triangles = match binary_count {
        Some(n) if n.checked_mul(50).and_then(|b| b.checked_add(84)) == Some(bytes.len()) => {
            parse_binary(bytes, n)?
        }
        _ if bytes.trim_ascii_start().starts_with(b"solid") => parse_text(bytes)?,
        Some(n) => {
            return Err(err(
                format!(
                    "neither text STL (it does not begin with `solid`) nor binary STL: the header counts {n} triangles, which need {} bytes, and the file has {}",
                    84u128 + 50 * n as u128,
                    bytes.len()
                ),
                "the file may be truncated; export it again",
            ))
        }
        None => {
            return Err(err(
                format!(
                    "too short for binary STL ({} bytes) and does not begin with `solid`",
                    bytes.len()
                ),
                HINT_EXPORT,
            ))
        }
    };
    Surface::new(triangles)
}

fn parse_binary(bytes: &[u8], n: usize) -> Result<Vec<[[f64; 3]; 3]>, StlError> {
    let mut out = Vec::with_capacity(n);
    for t in 0..n {
        let rec = &bytes[84 + 50 * t..84 + 50 * (t + 1)];
        let f = |k: usize| {
            let o = 12 + 4 * k;
            f32::from_le_bytes([rec[o], rec[o + 1], rec[o + 2], rec[o + 3]]) as f64
        };
        let tri = [[f(0), f(1), f(2)], [f(3), f(4), f(5)], [f(6), f(7), f(8)]];
        if tri.iter().flatten().any(|c| !c.is_finite()) {
            return Err(err(
                format!(
                    "triangle {} has a coordinate that is not a finite number",
                    t + 1
                ),
                "the file is damaged; export it again",
            ));
        }
        out.push(tri);
    }
    Ok(out)
}

fn parse_text(bytes: &[u8]) -> Result<Vec<[[f64; 3]; 3]>, StlError> {
    let text = std::str::from_utf8(bytes).map_err(|e| {
        err(
            format!("text STL that is not UTF-8 text ({e})"),
            HINT_EXPORT,
        )
    })?;
    let mut out = Vec::new();
    let mut facet: Option<(usize, Vec<[f64; 3]>)> = None;
    for (n, line) in text.lines().enumerate() {
        let line_no = n + 1;
        let mut words = line.split_whitespace();
        match words.next() {
            Some("facet") => {
                if facet.is_some() {
                    return Err(err(
                        format!("line {line_no}: a facet begins before the last one ended"),
                        HINT_EXPORT,
                    ));
                }
                facet = Some((line_no, Vec::with_capacity(3)));
            }
            Some("vertex") => {
                let Some((_, v)) = facet.as_mut() else {
                    return Err(err(
                        format!("line {line_no}: a vertex outside a facet"),
                        HINT_EXPORT,
                    ));
                };
                let mut c = [0.0; 3];
                for x in c.iter_mut() {
                    *x = words
                        .next()
                        .and_then(|w| w.parse::<f64>().ok())
                        .filter(|x| x.is_finite())
                        .ok_or_else(|| {
                            err(
                                format!("line {line_no}: a vertex needs three finite numbers"),
                                HINT_EXPORT,
                            )
                        })?;
                }
                v.push(c);
            }
            Some("endfacet") => {
                let Some((start, v)) = facet.take() else {
                    return Err(err(
                        format!("line {line_no}: endfacet without a facet"),
                        HINT_EXPORT,
                    ));
                };
                if v.len() != 3 {
                    return Err(err(
                        format!(
                            "line {start}: a facet with {} vertices; STL facets are triangles",
                            v.len()
                        ),
                        HINT_EXPORT,
                    ));
                }
                out.push([v[0], v[1], v[2]]);
            }
            _ => {}
        }
    }
    if let Some((start, _)) = facet {
        return Err(err(
            format!("line {start}: a facet that never ends (the file is truncated?)"),
            HINT_EXPORT,
        ));
    }
    Ok(out)
}

/// 2D orientation of (a, b, q) in the y–z plane: twice the signed area.
fn orient(a: [f64; 2], b: [f64; 2], q: [f64; 2]) -> f64 {
    (b[0] - a[0]) * (q[1] - a[1]) - (b[1] - a[1]) * (q[0] - a[0])
}

/// Whether the edge a→b of a counter-clockwise triangle owns the points on it: a left
/// edge (going down) or a top edge (horizontal, going left).
fn owns_edge(a: [f64; 2], b: [f64; 2]) -> bool {
    b[1] < a[1] || (b[1] == a[1] && b[0] < a[0])
}

impl Surface {
    /// A surface of `triangles` (m), checked to be closed and consistently oriented.
    pub fn new(triangles: Vec<[[f64; 3]; 3]>) -> Result<Self, StlError> {
        if triangles.len() < 4 {
            return Err(err(
                format!(
                    "{} triangles cannot close a volume (a tetrahedron needs 4)",
                    triangles.len()
                ),
                HINT_EXPORT,
            ));
        }
        if triangles.len() > u32::MAX as usize {
            return Err(err("more than 2^32 triangles", "coarsen the surface"));
        }
        check_closed(&triangles)?;
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for v in triangles.iter().flatten() {
            for d in 0..3 {
                lo[d] = lo[d].min(v[d]);
                hi[d] = hi[d].max(v[d]);
            }
        }
        if (0..3).any(|d| !(hi[d] > lo[d])) {
            return Err(err(
                "the surface is flat: it encloses no volume",
                HINT_EXPORT,
            ));
        }
        let bins = ((triangles.len() as f64 / 2.0).sqrt().ceil() as usize).clamp(1, 1024);
        let diagonal = (0..3).map(|d| (hi[d] - lo[d]).powi(2)).sum::<f64>().sqrt();
        let mut s = Self {
            triangles,
            lo,
            hi,
            margin: 1e-9 * diagonal,
            bins,
            bin_start: Vec::new(),
            bin_items: Vec::new(),
        };
        s.fill_bins();
        Ok(s)
    }

    fn bin_of(&self, y: f64, z: f64) -> (usize, usize) {
        let f = |v: f64, d: usize| {
            let t = (v - self.lo[d]) / (self.hi[d] - self.lo[d]) * self.bins as f64;
            (t.max(0.0) as usize).min(self.bins - 1)
        };
        (f(y, 1), f(z, 2))
    }

    fn fill_bins(&mut self) {
        let nb = self.bins;
        let ranges: Vec<((usize, usize), (usize, usize))> = self
            .triangles
            .iter()
            .map(|t| {
                let (lo, hi) = triangle_box(t, self.margin);
                (self.bin_of(lo[1], lo[2]), self.bin_of(hi[1], hi[2]))
            })
            .collect();
        let mut count = vec![0usize; nb * nb + 1];
        for &((y0, z0), (y1, z1)) in &ranges {
            for by in y0..=y1 {
                for bz in z0..=z1 {
                    count[by * nb + bz + 1] += 1;
                }
            }
        }
        for b in 0..nb * nb {
            count[b + 1] += count[b];
        }
        let mut next = count.clone();
        let mut items = vec![0u32; count[nb * nb]];
        for (t, &((y0, z0), (y1, z1))) in ranges.iter().enumerate() {
            for by in y0..=y1 {
                for bz in z0..=z1 {
                    let b = by * nb + bz;
                    items[next[b]] = t as u32;
                    next[b] += 1;
                }
            }
        }
        self.bin_start = count;
        self.bin_items = items;
    }

    /// The winding number of the surface about `x` (m): ±1 inside (the sign is the
    /// surface's orientation), 0 outside. Points on the surface itself may count
    /// either way.
    pub fn winding(&self, x: [f64; 3]) -> i32 {
        if (0..3).any(|d| x[d] < self.lo[d] || x[d] > self.hi[d]) {
            return 0;
        }
        let q = [x[1], x[2]];
        let (by, bz) = self.bin_of(x[1], x[2]);
        let b = by * self.bins + bz;
        let mut w = 0;
        for &t in &self.bin_items[self.bin_start[b]..self.bin_start[b + 1]] {
            let [a3, mut b3, mut c3] = self.triangles[t as usize];
            let (a, mut bb, mut c) = ([a3[1], a3[2]], [b3[1], b3[2]], [c3[1], c3[2]]);
            let area = orient(a, bb, c);
            if area == 0.0 {
                // Parallel to the ray: it never crosses it.
                continue;
            }
            let sign = if area > 0.0 { 1 } else { -1 };
            if area < 0.0 {
                std::mem::swap(&mut bb, &mut c);
                std::mem::swap(&mut b3, &mut c3);
            }
            let (e0, e1, e2) = (orient(a, bb, q), orient(bb, c, q), orient(c, a, q));
            let covers =
                |e: f64, p: [f64; 2], r: [f64; 2]| e > 0.0 || (e == 0.0 && owns_edge(p, r));
            if !(covers(e0, a, bb) && covers(e1, bb, c) && covers(e2, c, a)) {
                continue;
            }
            let area = area.abs();
            // Barycentric weights of the vertices opposite each edge.
            let hit = (e1 * a3[0] + e2 * b3[0] + e0 * c3[0]) / area;
            if hit > x[0] {
                w += sign;
            }
        }
        w
    }

    /// Whether `x` (m) lies inside, points within `tol` (m) of the surface counted as
    /// inside; with a negative `tol`, only points farther than `−tol` inside (how a hole
    /// keeps its boundary). |tol| is capped at 1e-9 of the bounding box's diagonal.
    pub fn contains(&self, x: [f64; 3], tol: f64) -> bool {
        let inside = self.winding(x) != 0;
        let near = |t: f64| t > 0.0 && self.near(x, t.min(self.margin));
        if tol >= 0.0 {
            inside || near(tol)
        } else {
            inside && !near(-tol)
        }
    }

    /// Whether some triangle lies within `tol` (m) of `x`.
    fn near(&self, x: [f64; 3], tol: f64) -> bool {
        if (0..3).any(|d| x[d] < self.lo[d] - tol || x[d] > self.hi[d] + tol) {
            return false;
        }
        let (by, bz) = self.bin_of(x[1], x[2]);
        let b = by * self.bins + bz;
        self.bin_items[self.bin_start[b]..self.bin_start[b + 1]]
            .iter()
            .any(|&t| {
                let tri = &self.triangles[t as usize];
                let (lo, hi) = triangle_box(tri, tol);
                (0..3).all(|d| x[d] >= lo[d] && x[d] <= hi[d]) && {
                    let c = closest_point(x, tri);
                    (0..3).map(|d| (x[d] - c[d]).powi(2)).sum::<f64>() <= tol * tol
                }
            })
    }

    /// The enclosed volume (m³), by the divergence theorem.
    pub fn volume(&self) -> f64 {
        self.triangles
            .iter()
            .map(|[a, b, c]| {
                let cross = [
                    b[1] * c[2] - b[2] * c[1],
                    b[2] * c[0] - b[0] * c[2],
                    b[0] * c[1] - b[1] * c[0],
                ];
                (a[0] * cross[0] + a[1] * cross[1] + a[2] * cross[2]) / 6.0
            })
            .sum::<f64>()
            .abs()
    }
}

/// A triangle's bounding box grown by `pad` (m).
fn triangle_box(t: &[[f64; 3]; 3], pad: f64) -> ([f64; 3], [f64; 3]) {
    let lo = std::array::from_fn(|d| t[0][d].min(t[1][d]).min(t[2][d]) - pad);
    let hi = std::array::from_fn(|d| t[0][d].max(t[1][d]).max(t[2][d]) + pad);
    (lo, hi)
}

/// The point of triangle `t` closest to `p` (Ericson, Real-Time Collision Detection,
/// §5.1.5: by the Voronoi regions of its vertices, edges and face).
fn closest_point(p: [f64; 3], t: &[[f64; 3]; 3]) -> [f64; 3] {
    let sub = |u: [f64; 3], v: [f64; 3]| [u[0] - v[0], u[1] - v[1], u[2] - v[2]];
    let dot = |u: [f64; 3], v: [f64; 3]| u[0] * v[0] + u[1] * v[1] + u[2] * v[2];
    let along =
        |o: [f64; 3], e: [f64; 3], s: f64| [o[0] + s * e[0], o[1] + s * e[1], o[2] + s * e[2]];
    let [a, b, c] = *t;
    let (ab, ac, ap) = (sub(b, a), sub(c, a), sub(p, a));
    let (d1, d2) = (dot(ab, ap), dot(ac, ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return a;
    }
    let bp = sub(p, b);
    let (d3, d4) = (dot(ab, bp), dot(ac, bp));
    if d3 >= 0.0 && d4 <= d3 {
        return b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return along(a, ab, d1 / (d1 - d3));
    }
    let cp = sub(p, c);
    let (d5, d6) = (dot(ab, cp), dot(ac, cp));
    if d6 >= 0.0 && d5 <= d6 {
        return c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return along(a, ac, d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return along(b, sub(c, b), (d4 - d3) / ((d4 - d3) + (d5 - d6)));
    }
    let denom = va + vb + vc;
    if denom == 0.0 {
        // A degenerate (zero-area) triangle: its vertices' nearest.
        return *t
            .iter()
            .min_by(|u, v| dot(sub(p, **u), sub(p, **u)).total_cmp(&dot(sub(p, **v), sub(p, **v))))
            .expect("three vertices");
    }
    let (v, w) = (vb / denom, vc / denom);
    [
        a[0] + ab[0] * v + ac[0] * w,
        a[1] + ab[1] * v + ac[1] * w,
        a[2] + ab[2] * v + ac[2] * w,
    ]
}

/// Every edge is shared by exactly two triangles that run it in opposite directions.
fn check_closed(triangles: &[[[f64; 3]; 3]]) -> Result<(), StlError> {
    let key = |v: &[f64; 3]| v.map(|c| (c + 0.0).to_bits());
    let mut ids: HashMap<[u64; 3], u32> = HashMap::new();
    let mut corner = |v: &[f64; 3]| {
        let n = ids.len() as u32;
        *ids.entry(key(v)).or_insert(n)
    };
    let tri: Vec<[u32; 3]> = triangles
        .iter()
        .map(|t| [corner(&t[0]), corner(&t[1]), corner(&t[2])])
        .collect();
    // Per undirected edge: uses from its lower vertex to its higher, and back.
    let mut edges: HashMap<(u32, u32), (u32, u32, usize)> = HashMap::new();
    for (k, t) in tri.iter().enumerate() {
        for (a, b) in [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])] {
            if a == b {
                continue;
            }
            let e = edges.entry((a.min(b), a.max(b))).or_insert((0, 0, k));
            if a < b {
                e.0 += 1;
            } else {
                e.1 += 1;
            }
        }
    }
    let at = |k: usize| {
        let t = triangles[k][0];
        format!(
            "triangle {} (at {:.6e}, {:.6e}, {:.6e} m)",
            k + 1,
            t[0],
            t[1],
            t[2]
        )
    };
    let open = edges.values().filter(|e| e.0 + e.1 == 1).count();
    if let Some(e) = edges
        .values()
        .filter(|e| e.0 + e.1 == 1)
        .min_by_key(|e| e.2)
    {
        return Err(err(
            format!(
                "the surface is open: {open} edges belong to one triangle only, e.g. an edge of {}; an open surface has no inside",
                at(e.2)
            ),
            "close the surface (the CAD tool's solid export, or a mesh repair such as meshlab's), and export it again",
        ));
    }
    if let Some(e) = edges.values().filter(|e| e.0 + e.1 > 2).min_by_key(|e| e.2) {
        return Err(err(
            format!(
                "an edge of {} is shared by {} triangles: the surface is not a manifold",
                at(e.2),
                e.0 + e.1
            ),
            "give each body its own closed surface",
        ));
    }
    if let Some(e) = edges
        .values()
        .filter(|e| e.0 != 1 || e.1 != 1)
        .min_by_key(|e| e.2)
    {
        return Err(err(
            format!(
                "the triangles beside an edge of {} are not oriented alike (both run the edge the same way)",
                at(e.2)
            ),
            "orient every triangle outward (meshlab: Filters > Normals > Re-orient all faces coherently)",
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The 12 triangles of the box [lo, hi], outward.
    fn cube(lo: [f64; 3], hi: [f64; 3]) -> Vec<[[f64; 3]; 3]> {
        let v = |i: usize| {
            [
                if i & 1 == 0 { lo[0] } else { hi[0] },
                if i & 2 == 0 { lo[1] } else { hi[1] },
                if i & 4 == 0 { lo[2] } else { hi[2] },
            ]
        };
        let quads = [
            [0, 2, 3, 1],
            [4, 5, 7, 6],
            [0, 1, 5, 4],
            [2, 6, 7, 3],
            [0, 4, 6, 2],
            [1, 3, 7, 5],
        ];
        quads
            .iter()
            .flat_map(|q| [[v(q[0]), v(q[1]), v(q[2])], [v(q[0]), v(q[2]), v(q[3])]])
            .collect()
    }

    #[test]
    fn a_cube_holds_its_interior_and_its_volume() {
        let s = Surface::new(cube([0.0; 3], [1.0, 2.0, 3.0])).unwrap();
        assert!((s.volume() - 6.0).abs() < 1e-12);
        // Rays through the diagonal edges of the faces' triangles and through
        // vertices of the projection count once.
        for p in [
            [0.5, 1.0, 1.5],
            [0.5, 0.5, 0.5],
            [0.1, 1.0, 1.5],
            [0.9, 2.0 - 1e-9, 3.0 - 1e-9],
        ] {
            assert_eq!(s.winding(p), 1, "{p:?}");
        }
        for p in [
            [-0.5, 1.0, 1.5],
            [1.5, 1.0, 1.5],
            [0.5, 2.5, 1.5],
            [0.5, 1.0, -0.1],
        ] {
            assert_eq!(s.winding(p), 0, "{p:?}");
        }
        // On the faces, edges and corners: inside within a tolerance, as a box's are;
        // out of a hole's.
        for p in [
            [1.0, 1.0, 1.5],
            [0.0, 1.0, 1.5],
            [0.5, 2.0, 1.5],
            [0.5, 1.0, 3.0],
            [1.0, 2.0, 3.0],
            [0.0, 0.0, 0.0],
        ] {
            assert!(s.contains(p, 1e-12) && !s.contains(p, -1e-12), "{p:?}");
        }
        assert!(!s.contains([1.0 + 1e-9, 1.0, 1.5], 1e-12));
        // Reversed: the winding changes sign, the inside does not.
        let flipped: Vec<_> = cube([0.0; 3], [1.0, 2.0, 3.0])
            .into_iter()
            .map(|[a, b, c]| [a, c, b])
            .collect();
        let f = Surface::new(flipped).unwrap();
        assert_eq!(f.winding([0.5, 1.0, 1.5]), -1);
    }

    #[test]
    fn open_and_inconsistent_surfaces_are_refused() {
        let mut t = cube([0.0; 3], [1.0; 3]);
        t.pop();
        let e = Surface::new(t).unwrap_err();
        assert!(e.problem.contains("open"), "{e}");
        let mut t = cube([0.0; 3], [1.0; 3]);
        let [a, b, c] = t[3];
        t[3] = [a, c, b];
        let e = Surface::new(t).unwrap_err();
        assert!(e.problem.contains("oriented"), "{e}");
    }

    #[test]
    fn text_and_binary_files_read_alike() {
        let tris = cube([0.0; 3], [1.0, 0.5, 0.25]);
        let mut text = String::from("solid box\n");
        let mut bin = vec![0u8; 80];
        bin.extend((tris.len() as u32).to_le_bytes());
        for t in &tris {
            text.push_str("  facet normal 0 0 0\n    outer loop\n");
            bin.extend([0u8; 12]);
            for v in t {
                text.push_str(&format!("      vertex {} {} {}\n", v[0], v[1], v[2]));
                for c in v {
                    bin.extend((*c as f32).to_le_bytes());
                }
            }
            text.push_str("    endloop\n  endfacet\n");
            bin.extend([0u8; 2]);
        }
        text.push_str("endsolid box\n");
        let a = parse(text.as_bytes()).unwrap();
        let b = parse(&bin).unwrap();
        assert_eq!(a.triangles, b.triangles);
        // Truncated: each one refused, none panics.
        for cut in [10, 83, 84, 200, bin.len() - 1] {
            assert!(parse(&bin[..cut]).is_err(), "{cut}");
        }
        for cut in [5, 40, text.len() / 2, text.len() - 30] {
            assert!(parse(&text.as_bytes()[..cut]).is_err(), "{cut}");
        }
    }
}
