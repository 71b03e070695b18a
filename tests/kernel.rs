//! The bond-force loop against a plain per-bond sum.
//!
//! The loop evaluates each bond across rows once, at its earlier end, and applies it to
//! both ends, with FEM nodes taking no bond forces; here every PD point sums its own
//! bonds one by one instead, with `sqrt` and a division. Both loops (AVX-512 where the
//! CPU has it, and the portable one) must give the same forces to rounding, break
//! exactly the same bonds, and leave every PD–PD bond intact or broken at both ends
//! alike. Rounding: `s = r/|ξ| − 1` cancels, so one ulp of `r` (ε = 2.2e-16) is a
//! relative error ε/s in the stretch; with displacements of amplitude a·Δ the
//! stretches are of order a, and the bound is 50 ε/a of the largest force (a missing
//! or doubled bond would be of order 1).

use crate::common;

use common::{material, E};
use pdfem::coupling::{BoundaryFace, FemLayout, Model, ModelSpec, NodeKind};
use pdfem::geometry::{PreCrack, Shape};
use pdfem::material::{Fracture, Kernel, Setting};
use pdfem::numeric::simd::Isa;

/// A deterministic pseudo-random number in [−1, 1).
fn noise(i: usize, d: usize) -> f64 {
    let mut x = (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (d as u64 + 1).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x ^= x >> 31;
    x = x.wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^= x >> 29;
    (x >> 11) as f64 / (1u64 << 52) as f64 - 1.0
}

/// Forces and the bonds that break, summed bond by bond from each PD point.
fn reference<const D: usize>(
    m: &Model<D>,
    u: &[Vec<f64>; D],
) -> ([Vec<f64>; D], Vec<(usize, usize)>) {
    let b = &m.bonds;
    let slots = m.slots();
    let mut f: [Vec<f64>; D] = std::array::from_fn(|_| vec![0.0; slots]);
    let mut broken = Vec::new();
    for i in (0..slots).filter(|&i| m.kind[i] == NodeKind::Pd) {
        for (k, o) in b.stencil.offsets.iter().enumerate() {
            if !b.state.intact(i, k) {
                continue;
            }
            let j = (i as isize + o.delta) as usize;
            let e: [f64; D] = std::array::from_fn(|d| o.xi[d] + (u[d][j] - u[d][i]));
            let r = e.iter().map(|x| x * x).sum::<f64>().sqrt();
            let s = r / o.length - 1.0;
            if s > b.s_crit[i].max(b.s_crit[j]) {
                broken.push((i, k));
                continue;
            }
            for d in 0..D {
                f[d][i] += b.coef_at(i, k) * s * e[d] / r;
            }
        }
    }
    (f, broken)
}

fn check<const D: usize>(name: &str, m: &Model<D>, amplitude: f64) {
    let slots = m.slots();
    let dx = m.grid.spacing;
    let u: [Vec<f64>; D] =
        std::array::from_fn(|d| (0..slots).map(|i| amplitude * dx * noise(i, d)).collect());
    let (f_ref, mut broken_ref) = reference(m, &u);
    broken_ref.sort();
    let scale = f_ref.iter().flatten().fold(0.0f64, |a, x| a.max(x.abs()));
    assert!(scale > 0.0);
    // Every form this CPU runs, widest first; all must give the same bits.
    let mut first: Option<(Isa, [Vec<f64>; D], Vec<u64>)> = None;
    for isa in [Isa::Avx512, Isa::Avx2, Isa::Portable] {
        if Isa::at_most(isa) != isa {
            continue;
        }
        let mut mm = m.clone();
        mm.bonds.limit_isa(isa);
        let mut f: [Vec<f64>; D] = std::array::from_fn(|_| vec![1.0; slots]);
        let n = mm.bonds.set_forces(&u, &mut f);
        match &first {
            None => first = Some((isa, f.clone(), mm.bonds.state.words.clone())),
            Some((wide, fw, ww)) => {
                for d in 0..D {
                    for i in 0..slots {
                        assert_eq!(
                            f[d][i].to_bits(),
                            fw[d][i].to_bits(),
                            "{name}: {} and {} differ at slot {i}, axis {d}: {:e} against {:e}",
                            isa.name(),
                            wide.name(),
                            f[d][i],
                            fw[d][i]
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
            .map(|(d, i)| (f[d][i] - f_ref[d][i]).abs())
            .fold(0.0f64, f64::max);
        println!(
            "{name}, {}: max |F − F_ref| / max |F_ref| = {:.2e}, {n} (node, offset) bonds broken",
            isa.name(),
            err / scale
        );
        let tol = 50.0 * f64::EPSILON / amplitude;
        assert!(
            err <= tol * scale,
            "{name}: forces differ by {:.2e} of the largest",
            err / scale
        );
        // Every (node, offset) bit that was cleared, against the reference's breaks
        // seen from both ends.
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
        for (i, k, j, kb) in bond_pairs(&mm) {
            assert_eq!(
                mm.bonds.state.intact(i, k),
                mm.bonds.state.intact(j, kb),
                "{name}: bond {i}→{j} is intact at one end only"
            );
        }
    }
}

/// Every PD–PD bond as (i, k, j, opposite k).
fn bond_pairs<const D: usize>(m: &Model<D>) -> Vec<(usize, usize, usize, usize)> {
    let offs = &m.bonds.stencil.offsets;
    let mut out = Vec::new();
    for i in (0..m.slots()).filter(|&i| m.kind[i] == NodeKind::Pd) {
        for (k, o) in offs.iter().enumerate() {
            let j = (i as isize + o.delta) as usize;
            if m.kind[j] == NodeKind::Pd {
                let kb = offs
                    .iter()
                    .position(|p| (0..D).all(|d| p.cell[d] == -o.cell[d]))
                    .unwrap();
                out.push((i, k, j, kb));
            }
        }
    }
    out
}

fn spec(
    body: Shape,
    dx: f64,
    setting: Setting,
    fem: FemLayout,
    cracks: Vec<PreCrack>,
) -> ModelSpec {
    ModelSpec {
        arrangement: pdfem::lattice::Arrangement::Regular,
        body,
        spacing: dx,
        horizon: 3.0 * dx,
        material: material(setting, Fracture::CriticalStretch(2e-3)),
        kernel: Kernel::LongRange,
        setting,
        fem,
        cracks,
        no_fail: vec![],
        calibrate: false,
        surface_correction: false,
        formulation: Default::default(),
        adaptive: None,
        coarsen: None,
    }
}

#[test]
fn force_loop_matches_a_per_bond_sum() {
    let _ = E;
    let dx = 1e-3;
    // 2D: a plate with a hole, a pre-crack and FEM on two faces, so that every kind of
    // bond end is there (PD–PD, PD–FEM ahead and behind, absent neighbours).
    let plate = Shape::Difference {
        base: Box::new(Shape::cuboid(&[0.0, 0.0], &[0.06, 0.04])),
        minus: vec![Shape::Ball {
            center: vec![0.03, 0.02],
            radius: 0.006,
        }],
    };
    let fem = FemLayout {
        layer: 3.0 * dx,
        faces: vec![
            BoundaryFace {
                axis: 1,
                upper: false,
            },
            BoundaryFace {
                axis: 0,
                upper: true,
            },
        ],
        regions: vec![],
    };
    let crack = PreCrack::Segment {
        a: [0.005, 0.03],
        b: [0.02, 0.03],
    };
    let setting = Setting::PlaneStress { thickness: dx };
    let m = Model::<2>::build(&spec(plate.clone(), dx, setting, fem, vec![crack])).unwrap();
    // Amplitudes: 1e-4 Δ breaks none (stretch ~1e-4 < s0); 3e-3 Δ breaks some.
    check("2D coupled, no breaks", &m, 1e-4);
    check("2D coupled, breaking", &m, 3e-3);
    // Pure PD with the surface correction (per-bond factors).
    let mut s = spec(plate, dx, setting, FemLayout::default(), vec![]);
    s.surface_correction = true;
    let m = Model::<2>::build(&s).unwrap();
    check("2D surface-corrected, breaking", &m, 3e-3);
    // 3D: a block with FEM on one face.
    let fem = FemLayout {
        layer: 2.0 * dx,
        faces: vec![BoundaryFace {
            axis: 2,
            upper: true,
        }],
        regions: vec![],
    };
    let m = Model::<3>::build(&spec(
        Shape::cuboid(&[0.0; 3], &[0.012, 0.01, 0.014]),
        dx,
        Setting::Solid,
        fem,
        vec![],
    ))
    .unwrap();
    check("3D coupled, breaking", &m, 3e-3);
    // Displacements of 3 % of the spacing squeeze bonds by more than the near range of
    // force/stretch.rs (|t| < 1/32): the intact ones there take the square root.
    check("3D coupled, far from the reference length", &m, 3e-2);
    // 1D: every bond lies along the row.
    let m = Model::<1>::build(&spec(
        Shape::cuboid(&[0.0], &[0.05]),
        dx,
        Setting::Bar { area: 1e-4 },
        FemLayout {
            layer: 2.0 * dx,
            faces: vec![BoundaryFace {
                axis: 0,
                upper: false,
            }],
            regions: vec![],
        },
        vec![],
    ))
    .unwrap();
    check("1D coupled, breaking", &m, 3e-3);
}
