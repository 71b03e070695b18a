//! Rigid-body modes of a pure-traction problem: the pins that make it nonsingular and
//! the least-squares rigid motion removed afterwards.

use super::*;

/// Unknowns to pin so that a pure-traction problem is nonsingular: all components of
/// one node, then the components of further nodes along each axis that stop rotations.
pub(super) fn rigid_pins<const D: usize>(model: &Model<D>) -> Vec<(usize, usize)> {
    let nodes: Vec<usize> = model.nodes().collect();
    let a = nodes[0];
    // Chosen by cell centre: perturbed points share no coordinate, and any node far
    // along e stops the rotation as well.
    let pa = model.grid.position(a);
    let mut pins: Vec<(usize, usize)> = (0..D).map(|d| (a, d)).collect();
    // For axis e: the node farthest from a along e with the other coordinates equal.
    for e in 0..D.saturating_sub(1) {
        let far = nodes
            .iter()
            .copied()
            .filter(|&j| {
                let p = model.grid.position(j);
                (0..D).all(|d| d == e || (p[d] - pa[d]).abs() < 1e-9 * model.grid.spacing)
            })
            .max_by(|&x, &y| model.grid.position(x)[e].total_cmp(&model.grid.position(y)[e]));
        if let Some(j) = far {
            for d in e + 1..D {
                pins.push((j, d));
            }
        }
    }
    pins
}

/// The pins that stop the rigid motions which `loading`'s displacement constraints leave
/// free: from the candidates of [`rigid_pins`], each one that constrains a still-free
/// combination of rigid modes (the rank of the constrained modes' Gram matrix grows).
/// Empty when the constraints already hold the body.
pub(super) fn unconstrained_pins<const D: usize>(
    model: &Model<D>,
    loading: &Loading<D>,
) -> Vec<(usize, usize)> {
    let modes = RigidModes::new(model);
    let nm = modes.count();
    let mut g = vec![0.0; nm * nm];
    let add = |g: &mut Vec<f64>, i: usize, d: usize| {
        let x = model.position(i);
        let row: Vec<f64> = (0..nm).map(|m| modes.eval(&x, m)[d]).collect();
        for a in 0..nm {
            for b in 0..nm {
                g[a * nm + b] += row[a] * row[b];
            }
        }
    };
    for c in &loading.constraints {
        for &i in &c.slots {
            add(&mut g, i, c.axis);
        }
    }
    let mut rank = gram_rank(&g, nm);
    let mut pins = Vec::new();
    for (i, d) in rigid_pins(model) {
        if rank == nm {
            break;
        }
        let mut trial = g.clone();
        add(&mut trial, i, d);
        let r = gram_rank(&trial, nm);
        if r > rank {
            g = trial;
            rank = r;
            pins.push((i, d));
        }
    }
    pins
}

/// Rank of a symmetric positive semidefinite `n × n` matrix by pivoted Cholesky, with
/// pivots below 1e-9 of the largest diagonal counted as zero.
pub(super) fn gram_rank(g: &[f64], n: usize) -> usize {
    let mut a = g.to_vec();
    let scale = (0..n).map(|i| a[i * n + i]).fold(0.0f64, f64::max);
    if scale == 0.0 {
        return 0;
    }
    let mut used = vec![false; n];
    let mut rank = 0;
    loop {
        let Some(p) = (0..n)
            .filter(|&i| !used[i])
            .max_by(|&i, &j| a[i * n + i].total_cmp(&a[j * n + j]))
        else {
            return rank;
        };
        let piv = a[p * n + p];
        if piv <= 1e-9 * scale {
            return rank;
        }
        used[p] = true;
        rank += 1;
        let col: Vec<f64> = (0..n).map(|i| a[i * n + p]).collect();
        for i in 0..n {
            for j in 0..n {
                a[i * n + j] -= col[i] * col[j] / piv;
            }
        }
    }
}

/// The rigid motions of a model: translations along each axis and rotations in each
/// coordinate plane about the centroid, the rotations scaled by the body's size so that
/// all are of order one.
pub(super) struct RigidModes<const D: usize> {
    pub(super) centre: [f64; D],
    pub(super) size: f64,
    pub(super) planes: Vec<(usize, usize)>,
}

impl<const D: usize> RigidModes<D> {
    fn new(model: &Model<D>) -> Self {
        let nodes: Vec<usize> = model.nodes().collect();
        let nn = nodes.len().max(1) as f64;
        let mut centre = [0.0; D];
        for &i in &nodes {
            let x = model.position(i);
            for d in 0..D {
                centre[d] += x[d] / nn;
            }
        }
        let size = nodes
            .iter()
            .map(|&i| {
                let x = model.position(i);
                (0..D)
                    .map(|d| (x[d] - centre[d]).powi(2))
                    .sum::<f64>()
                    .sqrt()
            })
            .fold(0.0f64, f64::max)
            .max(f64::MIN_POSITIVE);
        let planes = (0..D)
            .flat_map(|p| (p + 1..D).map(move |q| (p, q)))
            .collect();
        Self {
            centre,
            size,
            planes,
        }
    }

    fn count(&self) -> usize {
        D + self.planes.len()
    }

    /// Mode `m` at position `x`: `e_m` for a translation, `(−r_q, r_p)/size` for a
    /// rotation in the (p, q) plane.
    fn eval(&self, x: &[f64; D], m: usize) -> [f64; D] {
        let mut v = [0.0; D];
        if m < D {
            v[m] = 1.0;
        } else {
            let (p, q) = self.planes[m - D];
            v[p] = -(x[q] - self.centre[q]) / self.size;
            v[q] = (x[p] - self.centre[p]) / self.size;
        }
        v
    }
}

/// Removes the least-squares rigid motion from `u` (zero mean translation and rotation
/// about the centroid), by a (D + D(D−1)/2)-unknown normal-equation solve.
pub fn remove_rigid_motion<const D: usize>(model: &Model<D>, u: &mut [Vec<f64>; D]) {
    let fit = RigidFit::of(model, |i| std::array::from_fn(|d| u[d][i]));
    if fit.coef.is_empty() {
        return;
    }
    for i in model.nodes() {
        let x = model.position(i);
        // Mode by mode, in this order: the bits of the solutions before RigidFit.
        for (m, cm) in fit.coef.iter().enumerate() {
            let v = fit.mode(&x, m);
            for d in 0..D {
                u[d][i] -= cm * v[d];
            }
        }
    }
}

/// The least-squares rigid motion of a field over a model's nodes: zero mean
/// translation and rotation about the centroid is what [`remove_rigid_motion`] leaves.
pub struct RigidFit<const D: usize> {
    centre: [f64; D],
    planes: Vec<(usize, usize)>,
    coef: Vec<f64>,
}

impl<const D: usize> RigidFit<D> {
    /// The fit of `field` (m, per slot) over `model`'s nodes at their true positions.
    pub fn of(model: &Model<D>, field: impl Fn(usize) -> [f64; D]) -> Self {
        let nodes: Vec<usize> = model.nodes().collect();
        Self::over(&nodes, |i| model.position(i), field)
    }

    /// The fit of `field` over the points `nodes` at `position` (m), each weighing the
    /// same.
    pub fn over(
        nodes: &[usize],
        position: impl Fn(usize) -> [f64; D],
        field: impl Fn(usize) -> [f64; D],
    ) -> Self {
        let nn = nodes.len() as f64;
        let mut c = [0.0; D];
        for &i in nodes {
            let x = position(i);
            for d in 0..D {
                c[d] += x[d] / nn;
            }
        }
        // Modes: translations e_d, rotations in the (p, q) planes: (−r_q, r_p).
        let planes: Vec<(usize, usize)> = (0..D)
            .flat_map(|p| (p + 1..D).map(move |q| (p, q)))
            .collect();
        let mut fit = Self {
            centre: c,
            planes,
            coef: Vec::new(),
        };
        let nm = D + fit.planes.len();
        let mut g = vec![0.0; nm * nm];
        let mut b = vec![0.0; nm];
        for &i in nodes {
            let x = position(i);
            let ms: Vec<[f64; D]> = (0..nm).map(|m| fit.mode(&x, m)).collect();
            let u = field(i);
            for a in 0..nm {
                for bb in 0..nm {
                    g[a * nm + bb] += (0..D).map(|d| ms[a][d] * ms[bb][d]).sum::<f64>();
                }
                b[a] += (0..D).map(|d| ms[a][d] * u[d]).sum::<f64>();
            }
        }
        fit.coef = solve_dense(g, b).unwrap_or_default();
        fit
    }

    fn mode(&self, x: &[f64; D], m: usize) -> [f64; D] {
        let r: [f64; D] = std::array::from_fn(|d| x[d] - self.centre[d]);
        let mut v = [0.0; D];
        if m < D {
            v[m] = 1.0;
        } else {
            let (p, q) = self.planes[m - D];
            v[p] = -r[q];
            v[q] = r[p];
        }
        v
    }

    /// The fitted rigid motion at `x` (m).
    pub fn at(&self, x: &[f64; D]) -> [f64; D] {
        let mut out = [0.0; D];
        for (m, cm) in self.coef.iter().enumerate() {
            let v = self.mode(x, m);
            for d in 0..D {
                out[d] += cm * v[d];
            }
        }
        out
    }
}
