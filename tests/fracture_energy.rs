//! The lattice's own fracture energy against G0 (docs/model.md §2): the energy of the
//! bonds a straight crack cuts, summed over the real stencil with partial volumes, at
//! the continuum's s0. The sum is a quadrature of the continuum integral, so as the
//! horizon holds more lattice spacings (m = δ/Δ) at fixed δ it must converge to G0.

use crate::common;

use common::material;
use pdfem::coupling::{FemLayout, Model, ModelSpec};
use pdfem::geometry::Shape;
use pdfem::material::{Fracture, Kernel, Setting};

fn ratios<const D: usize>(kernel: Kernel, setting: Setting, m: f64, calibrate: bool) -> [f64; 3] {
    let delta = 3e-3;
    let dx = delta / m;
    let n = (2.0 * m).ceil() as usize * 2 + 4;
    let max: Vec<f64> = vec![n as f64 * dx; D];
    let spec = ModelSpec {
        arrangement: pdfem::lattice::Arrangement::Regular,
        body: Shape::cuboid(&vec![0.0; D], &max),
        spacing: dx,
        horizon: delta,
        material: material(setting, Fracture::EnergyReleaseRate(100.0)),
        kernel,
        setting,
        fem: FemLayout::default(),
        cracks: vec![],
        no_fail: vec![],
        calibrate,
        surface_correction: false,
        formulation: Default::default(),
        adaptive: None,
        coarsen: None,
    };
    let r = Model::<D>::build(&spec).unwrap().fracture_energy_ratios();
    [r.axis, r.diagonal, r.mean]
}

#[test]
fn lattice_fracture_energy_converges_to_g0_with_m() {
    let settings2 = [
        ("plane stress", Setting::PlaneStress { thickness: 0.01 }),
        ("plane strain", Setting::PlaneStrain { thickness: 0.01 }),
    ];
    println!("| setting | kernel | calibrated | m | axis | diagonal | mean |");
    println!("|---|---|---|---|---|---|---|");
    for kernel in [Kernel::Constant, Kernel::LongRange] {
        for calibrate in [false, true] {
            let mut table = Vec::new();
            for (name, setting) in settings2 {
                let mut errs = Vec::new();
                for m in [2.0, 3.0, 4.0, 6.0, 8.0, 12.0] {
                    let r = ratios::<2>(kernel, setting, m, calibrate);
                    println!(
                        "| {name} | {kernel:?} | {calibrate} | {m} | {:.4} | {:.4} | {:.4} |",
                        r[0], r[1], r[2]
                    );
                    errs.push((r[2] - 1.0).abs());
                    table.push(r);
                }
                // Converging: m = 12 within 2 % of G0 on average over orientations.
                assert!(
                    *errs.last().unwrap() < 0.02,
                    "{name} {kernel:?} {calibrate}: {errs:?}"
                );
            }
            for m in [2.0, 3.0, 4.0, 6.0] {
                let r = ratios::<3>(kernel, Setting::Solid, m, calibrate);
                println!(
                    "| 3D | {kernel:?} | {calibrate} | {m} | {:.4} | {:.4} | {:.4} |",
                    r[0], r[1], r[2]
                );
            }
            for m in [2.0, 3.0, 4.0, 12.0] {
                let r = ratios::<1>(kernel, Setting::Bar { area: 1e-4 }, m, calibrate);
                println!(
                    "| 1D | {kernel:?} | {calibrate} | {m} | {:.4} | – | – |",
                    r[0]
                );
            }
        }
    }
}

/// `material.s0_calibration = "lattice"`: s0 such that the lattice's own fracture
/// energy, averaged over orientations, is G0; reported in the summary's ratios.
#[test]
fn lattice_calibrated_s0_makes_the_lattice_fracture_energy_g0() {
    for kernel in ["constant", "long-range"] {
        let mut case = pdfem::Case::from_file("examples/quickstart.toml").unwrap();
        case.set("model.kernel", kernel).unwrap();
        let plain = case.check().unwrap().model;
        case.set("material.s0_calibration", "lattice").unwrap();
        let lattice = case.check().unwrap().model;
        let (rp, rl) = (
            plain.lattice_fracture_energy_ratio.unwrap(),
            lattice.lattice_fracture_energy_ratio.unwrap(),
        );
        assert!((rl.mean - 1.0).abs() < 1e-12, "{kernel}: {}", rl.mean);
        // s0 scales as the square root of the energy deficit.
        let ratio = lattice.critical_stretch.unwrap() / plain.critical_stretch.unwrap();
        assert!((ratio * ratio * rp.mean - 1.0).abs() < 1e-12);
    }
    let mut case = pdfem::Case::from_file("examples/quickstart.toml").unwrap();
    case.set("material.s0_calibration", "lattise").unwrap();
    let e = case.check().unwrap_err();
    assert_eq!(e.key, "material.s0_calibration");
    let mut case = pdfem::Case::from_file("examples/plate_tension.toml").unwrap();
    case.set("material.s0_calibration", "lattice").unwrap();
    assert!(case
        .check()
        .unwrap_err()
        .problem
        .contains("energy_release_rate"));
}
