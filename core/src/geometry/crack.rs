use serde::{Deserialize, Serialize};

/// A pre-existing crack: every bond whose reference segment `X_i X_j` crosses it
/// starts broken.
///
/// Crossing is decided with strict orientation tests, so a bond that only touches the
/// crack's line at an end point is not cut; put cracks between lattice lines (the
/// lattice is cell-centred, so a crack along a grid line `x = k Δ` never passes
/// through a node).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "kebab-case", deny_unknown_fields)]
pub enum PreCrack {
    /// 1D: a cut at `x` (m).
    Point {
        /// Position of the cut (m).
        x: f64,
    },
    /// 2D: the segment from `a` to `b` (m).
    Segment {
        /// One end (m).
        a: [f64; 2],
        /// The other end (m).
        b: [f64; 2],
    },
    /// 2D: a segment of `length` (m) centred at `center`, at `reference_angle_deg +
    /// angle_deg` degrees counter-clockwise from the x axis; the form to sweep a
    /// crack's angle with `--set crack.0.angle_deg=30`.
    CenteredSegment {
        /// Midpoint (m).
        center: [f64; 2],
        /// Length (m).
        length: f64,
        /// Direction, degrees from the reference direction.
        angle_deg: f64,
        /// The reference direction, degrees from the x axis (default 0).
        #[serde(default)]
        reference_angle_deg: f64,
    },
    /// 3D: a planar convex or simple polygon, vertices in order (m).
    Polygon {
        /// Vertices (m), all in one plane.
        vertices: Vec<[f64; 3]>,
    },
}

impl PreCrack {
    /// Whether the bond from `p` to `q` crosses the crack.
    pub fn cuts(&self, p: &[f64], q: &[f64]) -> bool {
        match self {
            PreCrack::Point { x } => (p[0] - x) * (q[0] - x) < 0.0,
            PreCrack::Segment { .. } | PreCrack::CenteredSegment { .. } => {
                let (a, b) = self.segment().expect("a 2D segment");
                segments_cross([p[0], p[1]], [q[0], q[1]], a, b)
            }
            PreCrack::Polygon { vertices } => {
                segment_crosses_polygon([p[0], p[1], p[2]], [q[0], q[1], q[2]], vertices)
            }
        }
    }

    /// The spatial dimension this crack is for.
    pub fn dim(&self) -> usize {
        match self {
            PreCrack::Point { .. } => 1,
            PreCrack::Segment { .. } | PreCrack::CenteredSegment { .. } => 2,
            PreCrack::Polygon { .. } => 3,
        }
    }

    /// Checks that the crack is well formed (finite coordinates, a positive length, a
    /// polygon of at least 3 vertices); the error says what is wrong.
    pub fn check(&self) -> Result<(), String> {
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        match self {
            PreCrack::Point { x } if !x.is_finite() => {
                Err("`x` must be a finite number (m)".into())
            }
            PreCrack::Point { .. } => Ok(()),
            PreCrack::Segment { a, b } => {
                if !finite(a) || !finite(b) {
                    Err("`a` and `b` must be finite coordinates (m)".into())
                } else if a == b {
                    Err("`a` and `b` are the same point: the crack has no length".into())
                } else {
                    Ok(())
                }
            }
            PreCrack::CenteredSegment {
                center,
                length,
                angle_deg,
                reference_angle_deg,
            } => {
                if !finite(center) || !angle_deg.is_finite() || !reference_angle_deg.is_finite() {
                    Err("`center` and `angle_deg` must be finite".into())
                } else if !(*length > 0.0 && length.is_finite()) {
                    Err(format!(
                        "`length` must be a positive length (m), got {length:e}"
                    ))
                } else {
                    Ok(())
                }
            }
            PreCrack::Polygon { vertices } => {
                if vertices.len() < 3 {
                    Err("a polygon crack needs at least 3 vertices".into())
                } else if !vertices.iter().all(|v| finite(v)) {
                    Err("polygon vertices must be finite coordinates (m)".into())
                } else {
                    Ok(())
                }
            }
        }
    }

    /// The two ends of a 2D segment crack (m).
    pub fn segment(&self) -> Option<([f64; 2], [f64; 2])> {
        match *self {
            PreCrack::Segment { a, b } => Some((a, b)),
            PreCrack::CenteredSegment {
                center,
                length,
                angle_deg,
                reference_angle_deg,
            } => {
                let (s, c) = (angle_deg + reference_angle_deg).to_radians().sin_cos();
                let h = 0.5 * length;
                Some((
                    [center[0] - h * c, center[1] - h * s],
                    [center[0] + h * c, center[1] + h * s],
                ))
            }
            _ => None,
        }
    }

    /// Points along the crack every `step` metres, for checking where it runs.
    pub fn sample_points(&self, step: f64) -> Vec<Vec<f64>> {
        match self {
            PreCrack::Point { x } => vec![vec![*x]],
            PreCrack::Segment { .. } | PreCrack::CenteredSegment { .. } => {
                let (a, b) = self.segment().expect("a 2D segment");
                let len = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
                // At most 100,000 samples, whatever the length (the check keeps it finite).
                let n = (len / step).ceil().clamp(1.0, 1e5) as usize;
                (0..=n)
                    .map(|i| {
                        let t = i as f64 / n as f64;
                        vec![a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])]
                    })
                    .collect()
            }
            PreCrack::Polygon { vertices } => vertices.iter().map(|v| v.to_vec()).collect(),
        }
    }
}

fn orient(a: [f64; 2], b: [f64; 2], c: [f64; 2]) -> f64 {
    (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
}

/// Whether segments pq (a bond) and ab (the crack) cross, touching included.
///
/// A point within 1e-9 of a bond length of the other segment's line counts as on it.
/// On-the-line cases are common, not rare: a crack along a lattice diagonal passes
/// through nodes, and a crack tip can sit exactly on a bond. Deciding them by the sign
/// of a rounding error would cut a bond at one tip and keep its mirror image at the
/// other, and a point-symmetric problem would crack asymmetrically (the DLSP at α = 0°
/// did, by 6 mm). Touching counts as crossing, the only rule that the 180° rotation
/// (which swaps the sides) leaves unchanged and that still separates the faces: a node
/// on the crack line keeps only its bonds along the line. A bond lying along the crack
/// line is not cut.
fn segments_cross(p: [f64; 2], q: [f64; 2], a: [f64; 2], b: [f64; 2]) -> bool {
    let len = |u: [f64; 2], v: [f64; 2]| ((v[0] - u[0]).powi(2) + (v[1] - u[1]).powi(2)).sqrt();
    let tol = 1e-9 * len(p, q) * len(a, b);
    let sign = |d: f64| {
        if d > tol {
            1
        } else if d < -tol {
            -1
        } else {
            0
        }
    };
    let (s1, s2) = (sign(orient(a, b, p)), sign(orient(a, b, q)));
    let (s3, s4) = (sign(orient(p, q, a)), sign(orient(p, q, b)));
    let collinear = s1 == 0 && s2 == 0;
    !collinear && s1 * s2 <= 0 && s3 * s4 <= 0
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn segment_crosses_polygon(p: [f64; 3], q: [f64; 3], v: &[[f64; 3]]) -> bool {
    if v.len() < 3 {
        return false;
    }
    // Newell normal: robust for any simple planar polygon.
    let mut n = [0.0; 3];
    for i in 0..v.len() {
        let (a, b) = (v[i], v[(i + 1) % v.len()]);
        n[0] += (a[1] - b[1]) * (a[2] + b[2]);
        n[1] += (a[2] - b[2]) * (a[0] + b[0]);
        n[2] += (a[0] - b[0]) * (a[1] + b[1]);
    }
    let dp = dot(n, sub(p, v[0]));
    let dq = dot(n, sub(q, v[0]));
    if dp * dq >= 0.0 {
        return false;
    }
    let t = dp / (dp - dq);
    let x = [
        p[0] + t * (q[0] - p[0]),
        p[1] + t * (q[1] - p[1]),
        p[2] + t * (q[2] - p[2]),
    ];
    // Project onto the plane's dominant axes and use the even-odd rule.
    let ax = (0..3)
        .max_by(|&i, &j| n[i].abs().total_cmp(&n[j].abs()))
        .unwrap_or(2);
    let (i0, i1) = match ax {
        0 => (1, 2),
        1 => (2, 0),
        _ => (0, 1),
    };
    let mut inside = false;
    let mut j = v.len() - 1;
    for i in 0..v.len() {
        let (a, b) = (v[i], v[j]);
        if (a[i1] > x[i1]) != (b[i1] > x[i1]) {
            let xc = a[i0] + (x[i1] - a[i1]) / (b[i1] - a[i1]) * (b[i0] - a[i0]);
            if x[i0] < xc {
                inside = !inside;
            }
        }
        j = i;
    }
    inside
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn segment_crack_cuts_crossing_bonds_only() {
        let c = PreCrack::Segment {
            a: [0.0, 0.0],
            b: [0.0, 1.0],
        };
        assert!(c.cuts(&[-0.1, 0.5], &[0.1, 0.5]));
        assert!(!c.cuts(&[-0.1, 1.5], &[0.1, 1.5]));
        assert!(!c.cuts(&[0.1, 0.5], &[0.2, 0.5]));
    }

    #[test]
    fn polygon_crack_cuts_through_its_face() {
        let c = PreCrack::Polygon {
            vertices: vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [1.0, 1.0, 0.0],
                [0.0, 1.0, 0.0],
            ],
        };
        assert!(c.cuts(&[0.5, 0.5, -0.1], &[0.5, 0.5, 0.1]));
        assert!(!c.cuts(&[1.5, 0.5, -0.1], &[1.5, 0.5, 0.1]));
        assert!(!c.cuts(&[0.5, 0.5, 0.1], &[0.5, 0.5, 0.2]));
    }
}
