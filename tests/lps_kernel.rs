//! The LPS step's forces (the breaking dilatation pass, then the bond loop with the
//! dilatation term) against a plain per-bond sum, for both instruction sets.
//!
//! Here every PD point sums its own bonds one by one with `sqrt` and a division:
//! breaks first (stretch past the larger critical stretch of the two ends), then each
//! point's dilatation over its intact bonds, then its force, pair term and dilatation
//! term. The step must break exactly the same bonds, at both ends alike, and give the
//! same forces to rounding: with displacements of amplitude a·Δ the stretches are of
//! order a, so one ulp of a length is a relative error ε/a in a stretch, and the bound
//! is 100 ε/a of the largest force (a missing or doubled bond would be of order 1).
//! A file of its own: it switches the process-wide instruction-set flag.

use pdfem::coupling::{FemLayout, Model, ModelSpec, NodeKind};
use pdfem::geometry::{PreCrack, Shape};
use pdfem::material::state_based::Formulation;
use pdfem::material::{Fracture, Kernel, Material, Setting};
use pdfem::numeric::simd::Isa;

fn noise(i: usize, d: usize) -> f64 {
    let mut x = (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (d as u64 + 1).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x ^= x >> 31;
    x = x.wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^= x >> 29;
    (x >> 11) as f64 / (1u64 << 52) as f64 - 1.0
}

fn model<const D: usize>(
    kernel: Kernel,
    setting: Setting,
    n: usize,
    s0: f64,
    corrected: bool,
) -> Model<D> {
    let dx = 1e-3;
    let max = vec![n as f64 * dx; D];
    let mid = 0.5 * n as f64 * dx + 0.3 * dx;
    let crack = if D == 2 {
        PreCrack::Segment {
            a: [0.3 * n as f64 * dx, mid],
            b: [0.6 * n as f64 * dx, mid],
        }
    } else {
        PreCrack::Polygon {
            vertices: vec![
                [0.4 * n as f64 * dx, mid, -1.0],
                [0.7 * n as f64 * dx, mid, -1.0],
                [0.7 * n as f64 * dx, mid, 1.0],
                [0.4 * n as f64 * dx, mid, 1.0],
            ],
        }
    };
    let spec = ModelSpec {
        arrangement: pdfem::lattice::Arrangement::Regular,
        body: Shape::cuboid(&vec![0.0; D], &max),
        spacing: dx,
        horizon: 3.0 * dx,
        material: Material {
            youngs_modulus: 70e9,
            poisson_ratio: 0.22,
            density: 2500.0,
            fracture: Fracture::CriticalStretch(s0),
        },
        kernel,
        setting,
        // an FEM layer on one face: PD points read FEM dilatations there
        fem: FemLayout {
            layer: 3.0 * dx,
            faces: vec![pdfem::coupling::BoundaryFace {
                axis: 0,
                upper: false,
            }],
            regions: vec![],
        },
        cracks: vec![crack],
        no_fail: vec![],
        calibrate: true,
        surface_correction: corrected,
        formulation: Formulation::Lps,
        adaptive: None,
        coarsen: None,
    };
    Model::<D>::build(&spec).expect("valid model")
}

/// Breaks, then forces, bond by bond.
fn reference<const D: usize>(
    m: &Model<D>,
    u: &[Vec<f64>; D],
) -> ([Vec<f64>; D], Vec<(usize, usize)>) {
    let b = &m.bonds;
    let dil = m.lps.as_ref().unwrap();
    let g = b.pair_factor.as_ref().unwrap();
    let slots = m.slots();
    let geom = |i: usize, k: usize| {
        let o = &b.stencil.offsets[k];
        let j = (i as isize + o.delta) as usize;
        let y: [f64; D] = std::array::from_fn(|d| o.xi[d] + (u[d][j] - u[d][i]));
        let r = y.iter().map(|v| v * v).sum::<f64>().sqrt();
        (j, y, r, r / o.length - 1.0)
    };
    let mut state = b.state.clone();
    let mut broken = Vec::new();
    for i in (0..slots).filter(|&i| m.kind[i] == NodeKind::Pd) {
        for k in 0..b.stencil.len() {
            if b.state.intact(i, k) {
                let (j, _, _, s) = geom(i, k);
                if s > b.s_crit[i].max(b.s_crit[j]) {
                    state.set(i, k, false);
                    broken.push((i, k));
                }
            }
        }
    }
    // q = θ/m of PD points over their intact bonds; FEM nodes' from their elements
    let mut q = dil.theta(b, m.fem.cells(), u);
    for (qi, im) in q.iter_mut().zip(&dil.inv_m) {
        *qi *= im;
    }
    for i in (0..slots).filter(|&i| m.kind[i] == NodeKind::Pd) {
        let mut t = 0.0;
        for (k, o) in b.stencil.offsets.iter().enumerate() {
            if state.intact(i, k) {
                let (_, _, r, _) = geom(i, k);
                t += dil.theta_coef[k] * (r - o.length);
            }
        }
        q[i] = t * dil.inv_m[i] * dil.inv_m[i];
    }
    let mut f: [Vec<f64>; D] = std::array::from_fn(|_| vec![0.0; slots]);
    for i in (0..slots).filter(|&i| m.kind[i] == NodeKind::Pd) {
        for k in 0..b.stencil.len() {
            if state.intact(i, k) {
                let (j, y, r, s) = geom(i, k);
                let sc = b.bond_scale.as_ref().map_or(1.0, |v| v[k * slots + i]);
                let c =
                    sc * (b.coef[k] * (g[i] + g[j]) * s + dil.force_coef[k] * (q[i] + q[j])) / r;
                for d in 0..D {
                    f[d][i] += c * y[d];
                }
            }
        }
    }
    m.fem.add_forces(u, &mut f);
    broken.sort();
    (f, broken)
}

fn check<const D: usize>(name: &str, m: &Model<D>, amplitude: f64) {
    let slots = m.slots();
    let dx = m.grid.spacing;
    let u: [Vec<f64>; D] =
        std::array::from_fn(|d| (0..slots).map(|i| amplitude * dx * noise(i, d)).collect());
    let (f_ref, broken_ref) = reference(m, &u);
    let scale = f_ref.iter().flatten().fold(0.0f64, |a, x| a.max(x.abs()));
    assert!(
        scale > 0.0 && !broken_ref.is_empty(),
        "{name}: nothing breaks"
    );
    // Every form this CPU runs, widest first; all must give the same bits.
    let mut first: Option<(Isa, [Vec<f64>; D], Vec<u64>)> = None;
    for isa in [Isa::Avx512, Isa::Avx2, Isa::Portable] {
        if Isa::at_most(isa) != isa {
            continue;
        }
        let mut mm = m.clone();
        mm.bonds.limit_isa(isa);
        let mut f: [Vec<f64>; D] = std::array::from_fn(|_| vec![1.0; slots]);
        let n = mm.internal_force(&u, &mut f);
        match &first {
            None => first = Some((isa, f.clone(), mm.bonds.state.words.clone())),
            Some((wide, fw, ww)) => {
                for d in 0..D {
                    for i in (0..slots).filter(|&i| m.kind[i] != NodeKind::Absent) {
                        assert_eq!(
                            f[d][i].to_bits(),
                            fw[d][i].to_bits(),
                            "{name}: {} and {} differ at slot {i}, axis {d}",
                            isa.name(),
                            wide.name()
                        );
                    }
                }
                assert!(
                    &mm.bonds.state.words == ww,
                    "{name}: {} breaks other bonds than {}",
                    isa.name(),
                    wide.name()
                );
            }
        }
        let err = (0..D)
            .flat_map(|d| (0..slots).map(move |i| (d, i)))
            .filter(|&(_, i)| m.kind[i] != NodeKind::Absent)
            .map(|(d, i)| (f[d][i] - f_ref[d][i]).abs())
            .fold(0.0f64, f64::max);
        println!(
            "{name}, {}: max |F − F_ref| / max |F_ref| = {:.2e}, {n} (node, offset) bonds broken",
            isa.name(),
            err / scale
        );
        assert!(
            err <= 100.0 * f64::EPSILON / amplitude * scale,
            "{name}: forces differ by {:.2e} of the largest",
            err / scale
        );
        let mut cleared = Vec::new();
        for i in 0..slots {
            for k in 0..m.bonds.stencil.len() {
                if m.bonds.state.intact(i, k) && !mm.bonds.state.intact(i, k) {
                    cleared.push((i, k));
                }
            }
        }
        cleared.sort();
        assert_eq!(cleared, broken_ref, "{name}: other bonds broke");
        assert_eq!(n as usize, broken_ref.len());
    }
}

#[test]
fn lps_step_matches_a_plain_per_bond_sum() {
    // Displacements of 1e-3 Δ: stretches up to about 2e-3 against s0 = 8e-4, so a share
    // of the bonds breaks.
    // With and without the surface correction's per-bond factors.
    for kernel in [Kernel::Constant, Kernel::LongRange] {
        for corrected in [false, true] {
            let name = |d: usize| format!("{d}D {} corrected {corrected}", kernel.name());
            let ps = Setting::PlaneStress { thickness: 1e-3 };
            let m2: Model<2> = model(kernel, ps, 40, 8e-4, corrected);
            check(&name(2), &m2, 1e-3);
            let m3: Model<3> = model(kernel, Setting::Solid, 16, 8e-4, corrected);
            check(&name(3), &m3, 1e-3);
        }
    }
}
