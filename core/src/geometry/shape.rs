use serde::{Deserialize, Serialize};

/// A region of space. Points on the boundary count as inside (within 1e-12 of the
/// lattice spacing, which the caller folds into the coordinates it tests).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Shape {
    /// Axis-aligned interval / rectangle / box `[min, max]` (m).
    Box {
        /// Lower corner (m).
        min: Vec<f64>,
        /// Upper corner (m).
        max: Vec<f64>,
    },
    /// Disc (2D) or ball (3D) or interval (1D).
    Ball {
        /// Centre (m).
        center: Vec<f64>,
        /// Radius (m).
        radius: f64,
    },
    /// Simple polygon in the x–y plane (2D; in 3D a prism over all z).
    Polygon {
        /// Vertices in order (m).
        vertices: Vec<[f64; 2]>,
    },
    /// Points in any of the parts.
    Union {
        /// The parts.
        parts: Vec<Shape>,
    },
    /// Points in `base` and in none of `minus`.
    Difference {
        /// The shape to cut from.
        base: Box<Shape>,
        /// The shapes cut away.
        minus: Vec<Shape>,
    },
    /// Points in every one of the parts.
    Intersection {
        /// The parts.
        parts: Vec<Shape>,
    },
    /// The inside of a closed STL surface (3D), `file` relative to the case file. Read
    /// where the case is built (the body and its holes), into `surface`.
    Stl {
        /// The STL file, text or binary.
        file: String,
        /// The surface read from it; `None` until the case's build reads it.
        #[serde(skip)]
        surface: Option<std::sync::Arc<super::stl::Surface>>,
    },
}

impl Shape {
    /// Axis-aligned box from corners.
    pub fn cuboid(min: &[f64], max: &[f64]) -> Self {
        Shape::Box {
            min: min.to_vec(),
            max: max.to_vec(),
        }
    }

    /// Whether `x` lies in the shape, with tolerance `tol` (m) on every boundary.
    pub fn contains(&self, x: &[f64], tol: f64) -> bool {
        match self {
            Shape::Box { min, max } => x
                .iter()
                .zip(min.iter().zip(max))
                .all(|(x, (a, b))| *x >= a - tol && *x <= b + tol),
            Shape::Ball { center, radius } => {
                let r2: f64 = x.iter().zip(center).map(|(x, c)| (x - c) * (x - c)).sum();
                r2.sqrt() <= radius + tol
            }
            Shape::Polygon { vertices } => {
                point_in_polygon(vertices, [x[0], x[1]])
                    || near_polygon_edge(vertices, [x[0], x[1]], tol)
            }
            Shape::Union { parts } => parts.iter().any(|p| p.contains(x, tol)),
            Shape::Intersection { parts } => parts.iter().all(|p| p.contains(x, tol)),
            // A hole's boundary belongs to the hole: a node exactly on it is removed.
            Shape::Difference { base, minus } => {
                base.contains(x, tol) && !minus.iter().any(|m| m.contains(x, -tol))
            }
            // `check` refuses an unread surface, and one outside 3D.
            Shape::Stl { surface, .. } => surface
                .as_ref()
                .is_some_and(|s| x.len() == 3 && s.contains([x[0], x[1], x[2]], tol)),
        }
    }

    /// Reads the STL files of this shape and its parts, each path through `resolve`
    /// (relative paths from the case file's folder).
    pub fn read_surfaces(
        &mut self,
        resolve: &dyn Fn(&str) -> std::path::PathBuf,
    ) -> Result<(), String> {
        match self {
            Shape::Stl { file, surface } => {
                let path = resolve(file);
                let s =
                    super::stl::read_file(&path).map_err(|e| format!("{}: {e}", path.display()))?;
                *surface = Some(std::sync::Arc::new(s));
                Ok(())
            }
            Shape::Union { parts } | Shape::Intersection { parts } => {
                parts.iter_mut().try_for_each(|p| p.read_surfaces(resolve))
            }
            Shape::Difference { base, minus } => {
                base.read_surfaces(resolve)?;
                minus.iter_mut().try_for_each(|p| p.read_surfaces(resolve))
            }
            _ => Ok(()),
        }
    }

    /// Axis-aligned bounding box `(lo, hi)` in `dim` dimensions, if bounded.
    pub fn bounds(&self, dim: usize) -> Option<(Vec<f64>, Vec<f64>)> {
        match self {
            Shape::Box { min, max } => Some((min.clone(), max.clone())),
            Shape::Ball { center, radius } => Some((
                center.iter().map(|c| c - radius).collect(),
                center.iter().map(|c| c + radius).collect(),
            )),
            Shape::Polygon { vertices } => {
                if dim != 2 {
                    return None;
                }
                let lo = vec![
                    vertices.iter().map(|v| v[0]).fold(f64::INFINITY, f64::min),
                    vertices.iter().map(|v| v[1]).fold(f64::INFINITY, f64::min),
                ];
                let hi = vec![
                    vertices
                        .iter()
                        .map(|v| v[0])
                        .fold(f64::NEG_INFINITY, f64::max),
                    vertices
                        .iter()
                        .map(|v| v[1])
                        .fold(f64::NEG_INFINITY, f64::max),
                ];
                Some((lo, hi))
            }
            Shape::Union { parts } => {
                let mut acc: Option<(Vec<f64>, Vec<f64>)> = None;
                for p in parts {
                    let (l, h) = p.bounds(dim)?;
                    acc = Some(match acc {
                        None => (l, h),
                        Some((al, ah)) => (
                            al.iter().zip(&l).map(|(a, b)| a.min(*b)).collect(),
                            ah.iter().zip(&h).map(|(a, b)| a.max(*b)).collect(),
                        ),
                    });
                }
                acc
            }
            Shape::Intersection { parts } => {
                let mut acc: Option<(Vec<f64>, Vec<f64>)> = None;
                for p in parts {
                    if let Some((l, h)) = p.bounds(dim) {
                        acc = Some(match acc {
                            None => (l, h),
                            Some((al, ah)) => (
                                al.iter().zip(&l).map(|(a, b)| a.max(*b)).collect(),
                                ah.iter().zip(&h).map(|(a, b)| a.min(*b)).collect(),
                            ),
                        });
                    }
                }
                acc
            }
            Shape::Difference { base, .. } => base.bounds(dim),
            Shape::Stl { surface, .. } => surface
                .as_ref()
                .filter(|_| dim == 3)
                .map(|s| (s.lo.to_vec(), s.hi.to_vec())),
        }
    }

    /// Checks that every coordinate list has `dim` entries and every size is positive;
    /// the error names the problem.
    pub fn check(&self, dim: usize) -> Result<(), String> {
        match self {
            Shape::Box { min, max } => {
                if min.len() != dim || max.len() != dim {
                    return Err(format!("a box needs {dim} coordinates in `min` and `max`"));
                }
                if min.iter().zip(max).any(|(a, b)| !(b > a)) {
                    return Err("a box needs `max` > `min` on every axis".into());
                }
                Ok(())
            }
            Shape::Ball { center, radius } => {
                if center.len() != dim {
                    return Err(format!("a ball needs {dim} coordinates in `center`"));
                }
                if !(*radius > 0.0) {
                    return Err("a ball needs `radius` > 0".into());
                }
                Ok(())
            }
            Shape::Polygon { vertices } => {
                if dim == 1 {
                    return Err("a polygon needs at least 2 dimensions".into());
                }
                if vertices.len() < 3 {
                    return Err("a polygon needs at least 3 vertices".into());
                }
                if vertices.iter().flatten().any(|c| !c.is_finite()) {
                    return Err("a polygon's vertices must be finite numbers".into());
                }
                if let Some((a, b)) = self_intersection(vertices) {
                    return Err(format!(
                        "the polygon crosses itself: edge {a} (from vertex {a}) meets edge {b}; list the vertices in order around the outline"
                    ));
                }
                Ok(())
            }
            Shape::Union { parts } | Shape::Intersection { parts } => {
                if parts.is_empty() {
                    return Err("a union or intersection needs at least one part".into());
                }
                parts.iter().try_for_each(|p| p.check(dim))
            }
            Shape::Difference { base, minus } => {
                base.check(dim)?;
                minus.iter().try_for_each(|p| p.check(dim))
            }
            Shape::Stl { surface, .. } => {
                if dim != 3 {
                    return Err("an STL surface is a 3D body; in 2D use a polygon".into());
                }
                if surface.is_none() {
                    return Err(
                        "an STL surface can be geometry.body or one of geometry.holes, not a set or region; select with a box, ball or polygon"
                            .into(),
                    );
                }
                Ok(())
            }
        }
    }
}

/// Even–odd rule.
fn point_in_polygon(v: &[[f64; 2]], p: [f64; 2]) -> bool {
    let mut inside = false;
    let n = v.len();
    let mut j = n - 1;
    for i in 0..n {
        let (a, b) = (v[i], v[j]);
        if (a[1] > p[1]) != (b[1] > p[1]) {
            let x = a[0] + (p[1] - a[1]) / (b[1] - a[1]) * (b[0] - a[0]);
            if p[0] < x {
                inside = !inside;
            }
        }
        j = i;
    }
    inside
}

fn near_polygon_edge(v: &[[f64; 2]], p: [f64; 2], tol: f64) -> bool {
    if tol <= 0.0 {
        return false;
    }
    let n = v.len();
    (0..n).any(|i| {
        let (a, b) = (v[i], v[(i + 1) % n]);
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let l2 = dx * dx + dy * dy;
        let t = if l2 > 0.0 {
            (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / l2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let (cx, cy) = (a[0] + t * dx - p[0], a[1] + t * dy - p[1]);
        (cx * cx + cy * cy).sqrt() <= tol
    })
}

/// The first pair of non-adjacent edges (edge k runs from vertex k to k+1) that touch
/// or cross, if any: the inside of such an outline is not defined. O(n²), for the
/// few vertices a case file lists.
fn self_intersection(v: &[[f64; 2]]) -> Option<(usize, usize)> {
    let n = v.len();
    let orient = |a: [f64; 2], b: [f64; 2], c: [f64; 2]| {
        let x = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
        (x > 0.0) as i8 - (x < 0.0) as i8
    };
    let on = |a: [f64; 2], b: [f64; 2], c: [f64; 2]| {
        c[0] >= a[0].min(b[0])
            && c[0] <= a[0].max(b[0])
            && c[1] >= a[1].min(b[1])
            && c[1] <= a[1].max(b[1])
    };
    for i in 0..n {
        let (p1, p2) = (v[i], v[(i + 1) % n]);
        for j in i + 1..n {
            // Neighbouring edges share a vertex by construction.
            if j == i + 1 || (i == 0 && j == n - 1) {
                continue;
            }
            let (q1, q2) = (v[j], v[(j + 1) % n]);
            let (o1, o2) = (orient(p1, p2, q1), orient(p1, p2, q2));
            let (o3, o4) = (orient(q1, q2, p1), orient(q1, q2, p2));
            let crosses = o1 != o2 && o3 != o4;
            let touches = (o1 == 0 && on(p1, p2, q1))
                || (o2 == 0 && on(p1, p2, q2))
                || (o3 == 0 && on(q1, q2, p1))
                || (o4 == 0 && on(q1, q2, p2));
            if crosses || touches {
                return Some((i, j));
            }
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plate_with_hole_excludes_the_hole() {
        let plate = Shape::Difference {
            base: Box::new(Shape::cuboid(&[0.0, 0.0], &[1.0, 1.0])),
            minus: vec![Shape::Ball {
                center: vec![0.5, 0.5],
                radius: 0.1,
            }],
        };
        assert!(plate.contains(&[0.1, 0.1], 0.0));
        assert!(!plate.contains(&[0.5, 0.55], 0.0));
        assert!(!plate.contains(&[1.5, 0.5], 0.0));
        assert_eq!(plate.bounds(2).unwrap().1, vec![1.0, 1.0]);
    }

    #[test]
    fn polygon_containment() {
        let tri = Shape::Polygon {
            vertices: vec![[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]],
        };
        assert!(tri.contains(&[0.2, 0.2], 0.0));
        assert!(!tri.contains(&[0.8, 0.8], 0.0));
        assert!(tri.contains(&[0.5, 0.5], 1e-9));
    }

    #[test]
    fn check_names_the_problem() {
        let e = Shape::Ball {
            center: vec![0.0, 0.0],
            radius: -1.0,
        }
        .check(2)
        .unwrap_err();
        assert!(e.contains("radius"));
        let e = Shape::cuboid(&[0.0], &[1.0]).check(2).unwrap_err();
        assert!(e.contains("2 coordinates"));
        // A bow tie crosses itself; the same four corners in order do not.
        let bow = Shape::Polygon {
            vertices: vec![[0.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 1.0]],
        };
        assert!(bow.check(2).unwrap_err().contains("crosses itself"));
        let square = Shape::Polygon {
            vertices: vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]],
        };
        assert!(square.check(2).is_ok());
    }
}
