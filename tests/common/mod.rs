//! Builders shared by the integration tests.
#![allow(dead_code)]

use pdfem::coupling::{FemLayout, Model, ModelSpec};
use pdfem::geometry::{PreCrack, Shape};
use pdfem::material::{Fracture, Kernel, Material, Setting};
use pdfem::quadrature::gauss_legendre;
use std::f64::consts::PI;

/// Steel-like values of the paper's example 1 (docs/model.md §5.1).
pub const E: f64 = 200e9;
pub const RHO: f64 = 7850.0;

pub fn material(setting: Setting, fracture: Fracture) -> Material {
    Material {
        youngs_modulus: E,
        poisson_ratio: setting.poisson_ratio().unwrap_or(0.0),
        density: RHO,
        fracture,
    }
}

/// A pure-PD box of `n` nodes per side, spacing `dx`, horizon 3Δ.
pub fn pd_box<const D: usize>(
    n: [usize; D],
    dx: f64,
    kernel: Kernel,
    setting: Setting,
    fracture: Fracture,
    cracks: Vec<PreCrack>,
    calibrate: bool,
) -> Model<D> {
    let max: Vec<f64> = n.iter().map(|&k| k as f64 * dx).collect();
    let spec = ModelSpec {
        arrangement: pdfem::lattice::Arrangement::Regular,
        body: Shape::cuboid(&vec![0.0; D], &max),
        spacing: dx,
        horizon: 3.0 * dx,
        material: material(setting, fracture),
        kernel,
        setting,
        fem: FemLayout::default(),
        cracks,
        no_fail: vec![],
        calibrate,
        surface_correction: false,
        formulation: Default::default(),
        adaptive: None,
        coarsen: None,
    };
    Model::<D>::build(&spec).expect("valid model")
}

/// An example case file with `--set` overrides (each `key=value`) applied.
pub fn example_with(path: &str, sets: &[&str]) -> pdfem::case::CaseSpec {
    let text = std::fs::read_to_string(path).unwrap();
    pdfem::case::apply_overrides(
        &text,
        path,
        &sets.iter().map(|s| s.to_string()).collect::<Vec<_>>(),
    )
    .unwrap()
}

pub fn setting_for(dim: usize) -> Setting {
    match dim {
        1 => Setting::Bar { area: 1e-4 },
        2 => Setting::PlaneStress { thickness: 0.01 },
        _ => Setting::Solid,
    }
}

/// Whether every slot within `reach` lattice steps of slot `i` is a node (a complete horizon).
pub fn complete_horizon<const D: usize>(m: &Model<D>, i: usize) -> bool {
    m.bonds
        .stencil
        .offsets
        .iter()
        .all(|o| m.kind[(i as isize + o.delta) as usize] != pdfem::coupling::NodeKind::Absent)
}

/// Volume element of the horizon in each setting, as `(rule over |ξ|, weight(ξ))`:
/// 1D `A dξ` on both sides, 2D `h ξ dξ dθ`, 3D `ξ² sinφ dξ dφ dθ`, the angles done
/// by quadrature too.
pub fn horizon_integral(setting: Setting, delta: f64, f: impl Fn(f64) -> f64) -> f64 {
    let radial = gauss_legendre(24, 0.0, delta);
    match setting {
        Setting::Bar { area } => 2.0 * radial.iter().map(|&(r, w)| w * area * f(r)).sum::<f64>(),
        Setting::PlaneStress { thickness: h } | Setting::PlaneStrain { thickness: h } => {
            let theta = gauss_legendre(16, 0.0, 2.0 * PI);
            theta
                .iter()
                .map(|&(_, wt)| wt * radial.iter().map(|&(r, w)| w * h * r * f(r)).sum::<f64>())
                .sum()
        }
        Setting::Solid => {
            let theta = gauss_legendre(16, 0.0, 2.0 * PI);
            let phi = gauss_legendre(16, 0.0, PI);
            let rad: f64 = radial.iter().map(|&(r, w)| w * r * r * f(r)).sum();
            theta
                .iter()
                .map(|&(_, wt)| wt * phi.iter().map(|&(p, wp)| wp * p.sin() * rad).sum::<f64>())
                .sum()
        }
    }
}

/// The binary `DataArray` named `name` of a VTU file (base64 of a u64 byte count and
/// the little-endian values), as numbers.
pub fn vtu_array(text: &str, name: &str) -> Vec<f64> {
    use base64::Engine;
    let tag = format!("Name=\"{name}\"");
    let start = text.find(&tag).unwrap_or_else(|| panic!("no array {name}"));
    let open_tag = text[..start].rfind("<DataArray").unwrap();
    let ty = text[open_tag..]
        .split("type=\"")
        .nth(1)
        .unwrap()
        .split('"')
        .next()
        .unwrap();
    let body = &text[start..];
    let open = body.find('>').unwrap() + 1;
    let close = body.find("</DataArray>").unwrap();
    let raw = base64::engine::general_purpose::STANDARD
        .decode(body[open..close].trim())
        .unwrap();
    let n = u64::from_le_bytes(raw[..8].try_into().unwrap()) as usize;
    let data = &raw[8..8 + n];
    match ty {
        "Float64" => data
            .chunks(8)
            .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
            .collect(),
        "Int64" => data
            .chunks(8)
            .map(|c| i64::from_le_bytes(c.try_into().unwrap()) as f64)
            .collect(),
        "Int32" => data
            .chunks(4)
            .map(|c| i32::from_le_bytes(c.try_into().unwrap()) as f64)
            .collect(),
        "UInt8" => data.iter().map(|&b| b as f64).collect(),
        t => panic!("unknown VTK type {t}"),
    }
}

/// Asserts that two runs' `final.csv` and `history.csv` are the same bytes.
pub fn same_tables(a: &std::path::Path, b: &std::path::Path) {
    for f in ["final.csv", "history.csv"] {
        let (x, y) = (
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
        );
        assert!(
            x == y,
            "{f} differs between {} and {}",
            a.display(),
            b.display()
        );
    }
}

/// The shipped examples/hole_plate_stepped.toml as it is, run once for the whole test
/// binary (25–45 s): the adaptive and the implicit fracture tests both compare against
/// it, and a second run would give the same bits (runs are deterministic). Returns the
/// result and the output folder.
pub fn hole_plate_stepped() -> &'static (pdfem::simulation::RunResult, std::path::PathBuf) {
    static RUN: std::sync::OnceLock<(pdfem::simulation::RunResult, std::path::PathBuf)> =
        std::sync::OnceLock::new();
    RUN.get_or_init(|| {
        let path = "examples/hole_plate_stepped.toml";
        let text = std::fs::read_to_string(path).unwrap();
        let (case, text) = pdfem::case::apply_overrides_text(&text, path, &[]).unwrap();
        let out = std::env::temp_dir().join("pdfem-shared-hole-plate-stepped");
        let _ = std::fs::remove_dir_all(&out);
        let options = pdfem::simulation::RunOptions {
            out: out.clone(),
            quiet: true,
            case_text: text,
            ..Default::default()
        };
        (pdfem::simulation::run(&case, &options).unwrap(), out)
    })
}

/// Fails the test, with the command's stderr and `what`, unless the command succeeded.
pub fn assert_succeeded(out: &std::process::Output, what: &str) {
    assert!(
        out.status.success(),
        "{what}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// `pdfem resume --quiet DIR` with the test's binary; fails the test, with the
/// command's stderr and `what`, unless it succeeds.
pub fn resume_ok(dir: &std::path::Path, what: &str) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_pdfem"))
        .args(["resume", "--quiet"])
        .arg(dir)
        .output()
        .unwrap();
    assert_succeeded(&out, what);
}

/// A seeded random displacement field: every node's components uniform in
/// `±amplitude/2` spacings, drawn node by node from the xorshift stream `state` (a
/// seed, then the stream's position: the same seed gives the same fields).
pub fn random_field<const D: usize>(
    m: &Model<D>,
    amplitude: f64,
    state: &mut u64,
) -> [Vec<f64>; D] {
    let mut next = || {
        *state ^= *state << 13;
        *state ^= *state >> 7;
        *state ^= *state << 17;
        (*state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    };
    let mut u: [Vec<f64>; D] = std::array::from_fn(|_| vec![0.0; m.slots()]);
    for i in m.nodes() {
        for ud in u.iter_mut() {
            ud[i] = amplitude * m.grid.spacing * next();
        }
    }
    u
}

/// The model's internal forces for `u` in every compiled form of the sweeps this CPU
/// has, asserted to be the same bits, with the same bonds broken: returns the forces,
/// the bond bits after the sweep and the number broken.
pub fn forces_in_every_form<const D: usize>(
    m: &Model<D>,
    u: &[Vec<f64>; D],
    what: &str,
) -> ([Vec<f64>; D], Vec<u64>, u64) {
    use pdfem::numeric::simd::Isa;
    let mut first: Option<([Vec<f64>; D], Vec<u64>, u64)> = None;
    for isa in [Isa::Avx512, Isa::Avx2, Isa::Portable] {
        if Isa::at_most(isa) != isa {
            continue;
        }
        let mut m = m.clone();
        m.bonds.limit_isa(isa);
        let mut f: [Vec<f64>; D] = std::array::from_fn(|_| vec![0.0; m.slots()]);
        let broken = m.internal_force_on(u, &mut f, None);
        println!("{what}: {} breaks {broken}", isa.name());
        let Some((fw, ww, bw)) = &first else {
            first = Some((f, m.bonds.state.words.clone(), broken));
            continue;
        };
        assert_eq!(broken, *bw, "{what}, {}: other breaks", isa.name());
        assert!(
            &m.bonds.state.words == ww,
            "{what}, {}: other bonds",
            isa.name()
        );
        for d in 0..D {
            for i in m.nodes() {
                assert_eq!(
                    f[d][i].to_bits(),
                    fw[d][i].to_bits(),
                    "{what}, {}: slot {i}",
                    isa.name()
                );
            }
        }
    }
    first.expect("the portable form runs everywhere")
}
