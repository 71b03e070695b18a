//! Cracks read from a damage field without pre-cracks to start from: each connected set
//! of cracked points, the straight line that fits it, its two ends and the direction of
//! the crack near each end. A point set that is no lattice (a mesh's nodes) has no rows
//! for a crack to follow, so a crack is described by its points, not by lattice lines.
//!
//! Definitions (docs/validation.md repeats them):
//! - a point is *cracked* when its damage reaches [`super::crack::THRESHOLD`] (0.4);
//! - two cracked points belong to one crack when a chain of bonds joins them through
//!   cracked points;
//! - a crack's *direction* is the principal axis of its points' scatter about their
//!   centroid (the total-least-squares line), its *length* the extent of the points
//!   along it, its *band* the largest distance of a point from the line;
//! - its *ends* are the points farthest along the line each way; the *end direction* is
//!   the principal axis of the points within `window` of that end along it (a slab
//!   across the crack at its end, so that both faces' points count alike, first normal
//!   to the whole line and then twice to the end's own fit), oriented out of the crack, and the *kink* the angle (degrees) between it and the crack's own
//!   direction there.

use serde::{Deserialize, Serialize};

/// One end of a crack.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CrackEnd {
    /// The end point (m).
    pub position_m: Vec<f64>,
    /// Unit direction of the crack near this end, pointing out of the crack.
    pub direction: Vec<f64>,
    /// 2D: that direction's angle from +x, counter-clockwise (degrees).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub angle_deg: Option<f64>,
    /// Angle between the end's direction and the whole crack's there (degrees, ≥ 0).
    pub kink_deg: f64,
}

/// A crack: a connected set of cracked points and the line through them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CrackPath {
    /// Cracked points.
    pub points: usize,
    /// Their extent along the crack's direction (m).
    pub length_m: f64,
    /// Unit direction of the fitted line, from `ends[0]` to `ends[1]`; in 2D its angle
    /// lies in (−90°, 90°].
    pub direction: Vec<f64>,
    /// 2D: the direction's angle from +x (degrees).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub angle_deg: Option<f64>,
    /// Largest distance of a point from the line (m).
    pub band_m: f64,
    /// Where the crack's points end along the line, each way.
    pub ends: Vec<CrackEnd>,
}

/// The cracks among `positions` (m) with damage `damage`: the connected sets of at least
/// three cracked points, joined through `neighbours(i, out)` (which lists point `i`'s
/// bonded points), largest first; the end directions fitted over `window` (m).
pub fn crack_paths<const D: usize>(
    positions: &[[f64; D]],
    damage: &[f64],
    neighbours: impl Fn(usize, &mut Vec<usize>),
    window: f64,
) -> Vec<CrackPath> {
    let n = positions.len();
    let cracked: Vec<bool> = damage
        .iter()
        .map(|&d| d >= super::crack::THRESHOLD)
        .collect();
    let mut parent: Vec<usize> = (0..n).collect();
    fn root(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    let mut list = Vec::new();
    for i in (0..n).filter(|&i| cracked[i]) {
        list.clear();
        neighbours(i, &mut list);
        for &j in list.iter().filter(|&&j| cracked[j]) {
            let (a, b) = (root(&mut parent, i), root(&mut parent, j));
            if a != b {
                parent[a.max(b)] = a.min(b);
            }
        }
    }
    let mut groups: std::collections::BTreeMap<usize, Vec<usize>> = Default::default();
    for i in (0..n).filter(|&i| cracked[i]) {
        groups.entry(root(&mut parent, i)).or_default().push(i);
    }
    let mut paths: Vec<CrackPath> = groups
        .into_values()
        .filter(|g| g.len() >= 3)
        .map(|g| {
            let pts: Vec<[f64; D]> = g.iter().map(|&i| positions[i]).collect();
            path_of(&pts, window)
        })
        .collect();
    paths.sort_by_key(|p| std::cmp::Reverse(p.points));
    paths
}

/// The line, extent and ends of one crack's points.
fn path_of<const D: usize>(pts: &[[f64; D]], window: f64) -> CrackPath {
    let (centre, mut t) = principal_axis(pts);
    // A fixed orientation: the first non-zero component positive.
    if let Some(&c) = t.iter().find(|c| c.abs() > 1e-12) {
        if c < 0.0 {
            t.iter_mut().for_each(|c| *c = -*c);
        }
    }
    let along = |p: &[f64; D]| -> f64 { (0..D).map(|d| (p[d] - centre[d]) * t[d]).sum() };
    let s: Vec<f64> = pts.iter().map(along).collect();
    let lo = (0..pts.len())
        .min_by(|&a, &b| s[a].total_cmp(&s[b]))
        .unwrap_or(0);
    let hi = (0..pts.len())
        .max_by(|&a, &b| s[a].total_cmp(&s[b]))
        .unwrap_or(0);
    let band = pts
        .iter()
        .zip(&s)
        .map(|(p, &sp)| {
            (0..D)
                .map(|d| (p[d] - centre[d] - sp * t[d]).powi(2))
                .sum::<f64>()
                .sqrt()
        })
        .fold(0.0, f64::max);
    let end = |k: usize, outward: [f64; D]| -> CrackEnd {
        let e = pts[k];
        // The slab across the crack at its end, first normal to the whole line, then
        // (twice) normal to the end's own fit, so that a kinked end is cut square.
        let mut u = outward;
        for _ in 0..3 {
            let near: Vec<[f64; D]> = pts
                .iter()
                .filter(|p| (0..D).map(|d| (p[d] - e[d]) * u[d]).sum::<f64>().abs() <= window)
                .copied()
                .collect();
            let (c, mut v) = principal_axis(&near);
            // Out of the crack: from the slab's centroid towards the end.
            let sign: f64 = (0..D).map(|d| (e[d] - c[d]) * v[d]).sum();
            let toward: f64 = (0..D).map(|d| v[d] * outward[d]).sum();
            if sign < 0.0 || (sign == 0.0 && toward < 0.0) {
                v.iter_mut().for_each(|x| *x = -*x);
            }
            u = v;
        }
        let cos: f64 = (0..D)
            .map(|d| u[d] * outward[d])
            .sum::<f64>()
            .clamp(-1.0, 1.0);
        CrackEnd {
            position_m: e.to_vec(),
            direction: u.to_vec(),
            angle_deg: (D == 2).then(|| u[1].atan2(u[0]).to_degrees()),
            kink_deg: cos.acos().to_degrees(),
        }
    };
    let back: [f64; D] = std::array::from_fn(|d| -t[d]);
    CrackPath {
        points: pts.len(),
        length_m: s[hi] - s[lo],
        direction: t.to_vec(),
        angle_deg: (D == 2).then(|| t[1].atan2(t[0]).to_degrees()),
        band_m: band,
        ends: vec![end(lo, back), end(hi, t)],
    }
}

/// The centroid of `pts` and the unit principal axis of their scatter about it (power
/// iteration from the coordinate axis of largest spread; the x axis for a single point).
fn principal_axis<const D: usize>(pts: &[[f64; D]]) -> ([f64; D], [f64; D]) {
    let n = pts.len().max(1) as f64;
    let mut c = [0.0; D];
    for p in pts {
        for d in 0..D {
            c[d] += p[d] / n;
        }
    }
    let mut m = [[0.0; D]; D];
    for p in pts {
        for a in 0..D {
            for b in 0..D {
                m[a][b] += (p[a] - c[a]) * (p[b] - c[b]);
            }
        }
    }
    let first = (0..D)
        .max_by(|&a, &b| m[a][a].total_cmp(&m[b][b]))
        .unwrap_or(0);
    let mut t = [0.0; D];
    t[first] = 1.0;
    for _ in 0..200 {
        let mut v = [0.0; D];
        for a in 0..D {
            for b in 0..D {
                v[a] += m[a][b] * t[b];
            }
        }
        let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        if !(norm > 0.0) {
            break;
        }
        v.iter_mut().for_each(|x| *x /= norm);
        t = v;
    }
    (c, t)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Points of a band along a ray at `angle` from the origin, with a kink of `kink`
    /// degrees after `bend` m, joined by their nearness.
    fn band(angle: f64, kink: f64, bend: f64) -> Vec<CrackPath> {
        let h = 1e-3;
        let mut pts: Vec<[f64; 2]> = Vec::new();
        let (a, b) = (angle.to_radians(), (angle + kink).to_radians());
        for k in 0..60 {
            let s = k as f64 * 0.5 * h;
            let (base, dir, r) = if s <= bend {
                ([0.0, 0.0], a, s)
            } else {
                ([bend * a.cos(), bend * a.sin()], b, s - bend)
            };
            for off in [-0.5 * h, 0.5 * h] {
                pts.push([
                    base[0] + r * dir.cos() - off * dir.sin(),
                    base[1] + r * dir.sin() + off * dir.cos(),
                ]);
            }
        }
        // Two far-away points: no crack of their own (fewer than three).
        pts.push([1.0, 1.0]);
        pts.push([1.0, 1.0005]);
        let damage = vec![0.5; pts.len()];
        let p = pts.clone();
        crack_paths(
            &pts,
            &damage,
            |i, out| {
                out.extend((0..p.len()).filter(|&j| {
                    j != i
                        && ((p[j][0] - p[i][0]).powi(2) + (p[j][1] - p[i][1]).powi(2)).sqrt()
                            < 1.5 * h
                }))
            },
            8.2 * h,
        )
    }

    #[test]
    fn a_straight_band_reads_as_one_crack_along_its_own_direction() {
        for angle in [0.0, 30.0, 75.0, 90.0, -40.0] {
            let paths = band(angle, 0.0, 1.0);
            assert_eq!(paths.len(), 1, "{angle}");
            let p = &paths[0];
            let got = p.angle_deg.unwrap();
            // (−90°, 90°]: −40° stays, 90° stays.
            assert!((got - angle).abs() < 1e-6, "{angle}: {got}");
            assert!(
                (p.length_m - 29.5e-3).abs() < 1e-9,
                "{angle}: {}",
                p.length_m
            );
            assert!((p.band_m - 0.5e-3).abs() < 1e-9, "{angle}: {}", p.band_m);
            assert!(
                p.ends.iter().all(|e| e.kink_deg < 1e-6),
                "{angle}: {:?}",
                p.ends
            );
        }
    }

    #[test]
    fn a_kinked_band_reports_the_kink_at_its_end() {
        // 10 mm at 0°, then 19.5 mm at 30°: the far end's direction is 30° (its slab
        // of 8.2 mm holds only the kinked leg), the near end's 0°.
        let paths = band(0.0, 30.0, 10e-3);
        let p = &paths[0];
        let far = p.ends.iter().find(|e| e.position_m[0] > 0.01).unwrap();
        let near = p.ends.iter().find(|e| e.position_m[0] < 0.005).unwrap();
        assert!((far.angle_deg.unwrap() - 30.0).abs() < 1e-6, "{far:?}");
        assert!(
            (near.angle_deg.unwrap().abs() - 180.0).abs() < 1e-6,
            "{near:?}"
        );
        // The whole line lies between the legs; each end's kink is its leg against it.
        let whole = p.angle_deg.unwrap();
        assert!(whole > 0.0 && whole < 30.0, "{whole}");
        assert!((far.kink_deg - (30.0 - whole)).abs() < 1e-6);
        assert!((near.kink_deg - whole).abs() < 1e-6);
    }
}
