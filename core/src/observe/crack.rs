//! Crack tracking in 2D: where each pre-crack tip's crack goes, when it starts, and at
//! what angle.
//!
//! Definitions (docs/validation.md repeats them):
//! - a point is *cracked* when its damage φ reaches [`CrackTracker::threshold`] (0.4:
//!   a point on one side of a straight crack through a complete horizon has φ ≈ 0.5)
//!   and it was below it at the start (pre-crack damage is not crack growth);
//! - the *initiation step* is the first step with a bond broken during the run; the
//!   *first cracked step* the first with a cracked point;
//! - a cracked point belongs to the nearer pre-crack tip; the tip's *position* is its
//!   cracked point farthest from the tip;
//! - the *initiation angle* at a tip is the direction of the total-least-squares line
//!   (the principal axis of the points' scatter about their centroid, oriented from the
//!   tip towards the centroid) of its cracked points between 2Δ and `radius` (default
//!   10Δ) from the tip, measured from the pre-crack's outward direction at that tip,
//!   counter-clockwise positive, in degrees. The annulus is centred on the tip, so a
//!   straight crack from the tip is cut symmetrically and the pre-crack's own points
//!   next to the tip stay out. The line is not forced through the tip: on a lattice a
//!   crack runs along a row of points up to Δ/2 off the tip, which would tilt a pinned
//!   line by up to atan(1/12) ≈ 5° at this radius. On synthetic fields (a band of
//!   points within Δ of a ray) the measurement is within 1.6° for 0°, ±15°, ±30°,
//!   45°, ±60° and ±90°;
//! - the *tip speed* (explicit runs) is how fast the tip's distance r from its pre-crack
//!   end grows, over a window of [`CrackTracker::speed_window`] (10Δ) of crack length:
//!   `(r(t) − r(t_a)) / (t − t_a)`, t_a the last record at least one window behind
//!   (a lattice tip advances in jumps of Δ, so a shorter window is mostly noise);
//! - a tip has *branched* when its cracked points, taken in rings of width Δ around the
//!   tip, fall into two or more clusters (gaps of more than 3Δ of arc between them) on
//!   5 successive rings farther than 2δ from the tip; the *branch point* is the centroid of
//!   the last single-cluster ring before that run.

/// Damage at which a point counts as cracked ([`CrackTracker::threshold`]).
pub const THRESHOLD: f64 = 0.4;

/// One pre-crack tip being followed.
#[derive(Clone, Debug, PartialEq)]
pub struct Tip {
    /// The tip (m).
    pub origin: [f64; 2],
    /// Unit vector along the pre-crack, pointing out of it at this tip.
    pub outward: [f64; 2],
    /// (step, time s, position m) of the tip after growth began.
    pub path: Vec<(u64, f64, [f64; 2])>,
}

/// Follows the tips of the pre-cracks.
#[derive(Clone, Debug)]
pub struct CrackTracker {
    /// Tips, two per segment pre-crack.
    pub tips: Vec<Tip>,
    /// Damage at which a point counts as cracked.
    pub threshold: f64,
    /// Outer radius of the initiation-angle fit (m).
    pub radius: f64,
    /// Inner radius of the fit (m): points closer to the tip are left out.
    pub inner: f64,
    /// Per node: already past the threshold at the start. Empty: the caller passes only
    /// points that were not (a run split across ranks sends rank 0 only those).
    pub initial: Vec<bool>,
    /// First step with a broken bond, and its time.
    pub initiation: Option<(u64, f64)>,
    /// First step with a cracked point, and its time.
    pub first_cracked: Option<(u64, f64)>,
    /// Lattice spacing Δ (m).
    pub spacing: f64,
    /// Crack length over which the tip speed is measured (m): 10Δ.
    pub speed_window: f64,
}

impl CrackTracker {
    /// Tips of the segment pre-cracks `segments` ((a, b) pairs), for points `xy` with
    /// initial damage `damage0`; `spacing` sets the fit radius (10Δ).
    pub fn new(
        segments: &[([f64; 2], [f64; 2])],
        xy: &[[f64; 2]],
        damage0: &[f64],
        spacing: f64,
    ) -> Self {
        let threshold = THRESHOLD;
        let mut tips = Vec::new();
        for &(a, b) in segments {
            let l = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
            let t = [(b[0] - a[0]) / l, (b[1] - a[1]) / l];
            tips.push(Tip {
                origin: b,
                outward: t,
                path: Vec::new(),
            });
            tips.push(Tip {
                origin: a,
                outward: [-t[0], -t[1]],
                path: Vec::new(),
            });
        }
        let _ = xy;
        Self {
            tips,
            threshold,
            radius: 10.0 * spacing,
            inner: 2.0 * spacing,
            initial: damage0.iter().map(|&d| d >= threshold).collect(),
            initiation: None,
            first_cracked: None,
            spacing,
            speed_window: 10.0 * spacing,
        }
    }

    /// Speed (m/s) of tip `k` at time `now` (s): the growth of its distance from the
    /// pre-crack end over its last [`Self::speed_window`] of growth, over the time from
    /// where that window began to `now`; 0 before it grows that far. While the crack
    /// runs this is the window's mean speed; once it arrests, the speed falls as the
    /// time since grows (it once held its last value as a flat line).
    pub fn speed(&self, k: usize, now: f64) -> f64 {
        let tip = &self.tips[k];
        let Some(&(_, t, p)) = tip.path.last() else {
            return 0.0;
        };
        let r = dist(tip.origin, p);
        let now = now.max(t);
        tip.path
            .iter()
            .rev()
            .find(|e| dist(tip.origin, e.2) <= r - self.speed_window)
            .map_or(0.0, |&(_, ta, pa)| {
                if now > ta {
                    (r - dist(tip.origin, pa)) / (now - ta)
                } else {
                    0.0
                }
            })
    }

    /// Where tip `k`'s crack splits in two (m), from the damage field: see the module
    /// notes for the rule. `None` if it does not branch.
    pub fn branch_point(
        &self,
        k: usize,
        xy: &[[f64; 2]],
        damage: &[f64],
        horizon: f64,
    ) -> Option<[f64; 2]> {
        let tip = &self.tips[k];
        let h = self.spacing;
        let mut rings: Vec<Vec<[f64; 2]>> = Vec::new();
        for (i, p) in xy.iter().enumerate() {
            if self.was_cracked(i) || damage[i] < self.threshold || self.owner(*p) != Some(k) {
                continue;
            }
            let r = dist(tip.origin, *p);
            let n = (r / h) as usize;
            if rings.len() <= n {
                rings.resize(n + 1, Vec::new());
            }
            rings[n].push(*p);
        }
        let clusters = |pts: &[[f64; 2]], r: f64| -> usize {
            if pts.is_empty() {
                return 0;
            }
            let mut a: Vec<f64> = pts
                .iter()
                .map(|p| (p[1] - tip.origin[1]).atan2(p[0] - tip.origin[0]))
                .collect();
            a.sort_by(f64::total_cmp);
            let gap = 3.0 * h / r.max(h);
            let mut n = a.windows(2).filter(|w| w[1] - w[0] > gap).count();
            // The wrap-around gap joins the first and last clusters unless it is wide.
            if a[0] + std::f64::consts::TAU - a[a.len() - 1] > gap {
                n += 1;
            }
            n.max(1)
        };
        let start = ((2.0 * horizon) / h).ceil() as usize;
        let counts: Vec<usize> = (0..rings.len())
            .map(|n| clusters(&rings[n], (n as f64 + 0.5) * h))
            .collect();
        let run = 5;
        for n in start.max(1)..counts.len().saturating_sub(run - 1) {
            if counts[n..n + run].iter().all(|&c| c >= 2) && counts[n - 1] == 1 {
                let pts = &rings[n - 1];
                let m = pts.len() as f64;
                let c = pts
                    .iter()
                    .fold([0.0, 0.0], |a, p| [a[0] + p[0] / m, a[1] + p[1] / m]);
                return Some(c);
            }
        }
        None
    }

    /// Whether point `i` was past the threshold at the start.
    fn was_cracked(&self, i: usize) -> bool {
        self.initial.get(i).copied().unwrap_or(false)
    }

    fn owner(&self, p: [f64; 2]) -> Option<usize> {
        (0..self.tips.len())
            .min_by(|&i, &j| dist(self.tips[i].origin, p).total_cmp(&dist(self.tips[j].origin, p)))
    }

    /// Updates with the damage at `step` (time `t`); `broken` is the number of bonds
    /// broken during the run so far.
    pub fn update(&mut self, step: u64, t: f64, xy: &[[f64; 2]], damage: &[f64], broken: u64) {
        if broken > 0 && self.initiation.is_none() {
            self.initiation = Some((step, t));
        }
        let mut far: Vec<Option<(f64, [f64; 2])>> = vec![None; self.tips.len()];
        for (k, p) in xy.iter().enumerate() {
            if self.was_cracked(k) || damage[k] < self.threshold {
                continue;
            }
            if self.first_cracked.is_none() {
                self.first_cracked = Some((step, t));
            }
            if let Some(o) = self.owner(*p) {
                let d = dist(self.tips[o].origin, *p);
                if far[o].is_none_or(|f| d > f.0) {
                    far[o] = Some((d, *p));
                }
            }
        }
        for (tip, f) in self.tips.iter_mut().zip(far) {
            if let Some((_, p)) = f {
                if tip.path.last().is_none_or(|l| l.2 != p) {
                    tip.path.push((step, t, p));
                }
            }
        }
    }

    /// The initiation angle (degrees) at tip `k` from the final damage field, or `None`
    /// if fewer than two cracked points lie within the fit radius.
    pub fn initiation_angle(&self, k: usize, xy: &[[f64; 2]], damage: &[f64]) -> Option<f64> {
        let tip = &self.tips[k];
        let pts: Vec<[f64; 2]> = xy
            .iter()
            .enumerate()
            .filter(|(i, p)| {
                let r = dist(tip.origin, **p);
                !self.was_cracked(*i)
                    && damage[*i] >= self.threshold
                    && r >= self.inner
                    && r <= self.radius
                    && self.owner(**p) == Some(k)
            })
            .map(|(_, p)| [p[0] - tip.origin[0], p[1] - tip.origin[1]])
            .collect();
        fit_angle(&pts, tip.outward)
    }
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// Angle (degrees, counter-clockwise from `reference`) of the total-least-squares line
/// of the points `r` (relative to the tip), oriented from the tip towards their mean.
pub fn fit_angle(r: &[[f64; 2]], reference: [f64; 2]) -> Option<f64> {
    if r.len() < 2 {
        return None;
    }
    let n = r.len() as f64;
    let mean = r
        .iter()
        .fold([0.0, 0.0], |a, p| [a[0] + p[0] / n, a[1] + p[1] / n]);
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for p in r {
        let (x, y) = (p[0] - mean[0], p[1] - mean[1]);
        sxx += x * x;
        sxy += x * y;
        syy += y * y;
    }
    // Principal axis of the 2 × 2 scatter matrix about the centroid.
    let theta = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    let mut t = [theta.cos(), theta.sin()];
    if t[0] * mean[0] + t[1] * mean[1] < 0.0 {
        t = [-t[0], -t[1]];
    }
    let cross = reference[0] * t[1] - reference[1] * t[0];
    let dot = reference[0] * t[0] + reference[1] * t[1];
    Some(cross.atan2(dot).to_degrees())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A synthetic field: a pre-crack along x ending at the origin, plus a damaged band
    /// one spacing wide leaving the tip at `angle` degrees.
    fn synthetic(angle: f64) -> f64 {
        let dx = 1e-3;
        let n = 41;
        let mut xy = Vec::new();
        let mut dmg0 = Vec::new();
        let mut dmg = Vec::new();
        let a = angle.to_radians();
        for j in 0..n {
            for i in 0..n {
                let p = [(i as f64 - 20.0 + 0.5) * dx, (j as f64 - 20.0 + 0.5) * dx];
                // The pre-crack from (−20Δ, 0) to (0, 0): points next to it start damaged.
                let pre = p[0] < 0.0 && p[1].abs() < 0.6 * dx;
                // Distance from the ray leaving the origin at the angle.
                let along = p[0] * a.cos() + p[1] * a.sin();
                let across = (-p[0] * a.sin() + p[1] * a.cos()).abs();
                let grown = along > 0.0 && along < 14.0 * dx && across < 1.0 * dx;
                xy.push(p);
                dmg0.push(if pre { 0.5 } else { 0.0 });
                dmg.push(if pre || grown { 0.5 } else { 0.0 });
            }
        }
        let mut tr = CrackTracker::new(&[([-20.0 * dx, 0.0], [0.0, 0.0])], &xy, &dmg0, dx);
        tr.update(1, 1e-6, &xy, &dmg, 1);
        tr.initiation_angle(0, &xy, &dmg).expect("a fit")
    }

    #[test]
    fn initiation_angle_of_synthetic_cracks() {
        for angle in [0.0, 30.0, -30.0, 60.0, -60.0, 90.0, -90.0, 15.0, 45.0] {
            let got = synthetic(angle);
            println!("{angle}: {got:.2}");
            assert!((got - angle).abs() < 2.0, "{angle}: measured {got}");
        }
    }
}

#[cfg(test)]
mod branch_tests {
    use super::*;

    /// A pre-crack along x ending at the origin, a straight stem of `stem` spacings,
    /// then (if `fork`) two arms at ±`half_angle` degrees: the bands of damaged points
    /// are one spacing wide on each side of each line.
    fn field(stem: f64, fork: bool, half_angle: f64) -> (CrackTracker, Vec<[f64; 2]>, Vec<f64>) {
        let dx = 1e-3;
        let (nx, ny) = (90, 61);
        let mut xy = Vec::new();
        let mut d0 = Vec::new();
        let mut d = Vec::new();
        let near = |p: [f64; 2], o: [f64; 2], a: f64, len: f64| {
            let (c, s) = (a.cos(), a.sin());
            let (x, y) = (p[0] - o[0], p[1] - o[1]);
            let along = x * c + y * s;
            along >= 0.0 && along <= len && (-x * s + y * c).abs() < 1.0 * dx
        };
        for j in 0..ny {
            for i in 0..nx {
                let p = [(i as f64 - 20.0 + 0.5) * dx, (j as f64 - 30.0 + 0.5) * dx];
                let pre = p[0] < 0.0 && p[1].abs() < dx;
                let fork_at = [stem * dx, 0.0];
                let a = half_angle.to_radians();
                let grown = near(p, [0.0, 0.0], 0.0, stem * dx)
                    || (fork
                        && (near(p, fork_at, a, 40.0 * dx) || near(p, fork_at, -a, 40.0 * dx)));
                xy.push(p);
                d0.push(if pre { 0.5 } else { 0.0 });
                d.push(if pre || grown { 0.5 } else { 0.0 });
            }
        }
        let tr = CrackTracker::new(&[([-20.0 * dx, 0.0], [0.0, 0.0])], &xy, &d0, dx);
        (tr, xy, d)
    }

    #[test]
    fn a_fork_is_found_near_where_it_splits() {
        let dx = 1e-3;
        let (tr, xy, d) = field(15.0, true, 15.0);
        let b = tr.branch_point(0, &xy, &d, 3.0 * dx).expect("a branch");
        // The arms are 6Δ apart (two bands and the 3Δ gap) about 11Δ past the fork at
        // ±15°, so the split is found within that of the fork, on the centre line.
        assert!(b[1].abs() < dx, "{b:?}");
        assert!(b[0] > 15.0 * dx && b[0] < 27.0 * dx, "{b:?}");
    }

    #[test]
    fn a_straight_crack_does_not_branch() {
        let dx = 1e-3;
        let (tr, xy, d) = field(60.0, false, 0.0);
        assert_eq!(tr.branch_point(0, &xy, &d, 3.0 * dx), None);
    }
}
