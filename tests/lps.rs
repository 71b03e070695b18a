//! The state-based linear peridynamic solid (docs/model.md §8): the coupled patch test
//! at any Poisson ratio, the Navier–Cauchy operator on quadratic fields, wave speeds,
//! the bond-based limit, its critical stretch, and the input checks.
#![allow(clippy::needless_range_loop)]

use crate::common;

use common::complete_horizon;
use pdfem::case::build::setup;
use pdfem::case::CaseSpec;
use pdfem::coupling::{FemLayout, Model, ModelSpec};
use pdfem::geometry::Shape;
use pdfem::material::state_based::{continuum_weighted_volume, Formulation};
use pdfem::material::{lps_moduli, Fracture, Kernel, Material, Setting};
use pdfem::solver::statics::{solve, Method};

const E: f64 = 200e9;
const RHO: f64 = 7850.0;

use crate::common::example_with as case;

fn lame(setting: Setting, nu: f64) -> (f64, f64) {
    let mu = E / (2.0 * (1.0 + nu));
    let lambda = match setting {
        Setting::PlaneStress { .. } => E * nu / (1.0 - nu * nu),
        _ => E * nu / ((1.0 + nu) * (1.0 - 2.0 * nu)),
    };
    (lambda, mu)
}

/// A pure-PD LPS box of `n + 1` nodes per side, spacing `dx`, horizon 3Δ.
fn lps_box<const D: usize>(
    n: usize,
    kernel: Kernel,
    setting: Setting,
    nu: f64,
    calibrate: bool,
) -> Model<D> {
    let dx = 0.01;
    let spec = ModelSpec {
        arrangement: pdfem::lattice::Arrangement::Regular,
        body: Shape::cuboid(&vec![0.0; D], &vec![n as f64 * dx; D]),
        spacing: dx,
        horizon: 3.0 * dx,
        material: Material {
            youngs_modulus: E,
            poisson_ratio: nu,
            density: RHO,
            fracture: Fracture::None,
        },
        kernel,
        setting,
        fem: FemLayout::default(),
        cracks: vec![],
        no_fail: vec![],
        calibrate,
        surface_correction: false,
        formulation: Formulation::Lps,
        adaptive: None,
        coarsen: None,
    };
    Model::<D>::build(&spec).expect("valid model")
}

#[test]
fn coupled_plate_is_exact_in_uniform_tension_at_any_poisson_ratio() {
    for setting in ["plane-stress", "plane-strain"] {
        for nu in [0.2, 0.3] {
            for method in ["direct", "krylov"] {
                let c = case(
                    "examples/plate_tension_lps.toml",
                    &[
                        &format!("model.setting=\"{setting}\""),
                        &format!("material.poisson_ratio={nu}"),
                        &format!("solver.method=\"{method}\""),
                        "lattice.spacing=0.025",
                        "sets.left={type=\"box\", min=[-0.5,-0.5], max=[-0.475,0.5]}",
                        "sets.right={type=\"box\", min=[0.475,-0.5], max=[0.5,0.5]}",
                    ],
                );
                let su = setup::<2>(&c).unwrap();
                let method = if method == "direct" {
                    Method::Direct
                } else {
                    Method::Krylov
                };
                let sol = solve(&su.model, &su.loading, method, 1e-13).unwrap();
                let errs = pdfem::simulation::reference_errors(&c, &su.model, &sol.u, true)
                    .unwrap()
                    .unwrap();
                let (ex, ey) = (errs.max_rel_error_x.unwrap(), errs.max_rel_error_y.unwrap());
                // The dilatation the ParaView series shows: the trace of the exact
                // strain at every node, PD points and FEM nodes alike (linear field,
                // nonlinear extensions: to the strain's square, 1e-3 relative here).
                let dil = su.model.lps.as_ref().unwrap();
                let theta = dil.theta(&su.model.bonds, su.model.fem.cells(), &sol.u);
                let (e, p) = (200e9, 200e6);
                let trace = match setting {
                    "plane-stress" => p / e * (1.0 - nu),
                    _ => p / e * (1.0 + nu) * (1.0 - 2.0 * nu),
                };
                let worst = su
                    .model
                    .nodes()
                    .map(|i| (theta[i] / trace - 1.0).abs())
                    .fold(0.0, f64::max);
                assert!(worst < 2e-3, "{setting} {nu}: dilatation off by {worst:e}");
                println!("{setting} nu = {nu} {method:?}: max rel error x {ex:.2e}, y {ey:.2e}");
                assert!(
                    ex < 1e-9 && ey < 1e-9,
                    "{setting} {nu} {method:?}: {ex:e} {ey:e}"
                );
            }
        }
    }
}

#[test]
fn coupled_block_in_3d_is_exact_in_uniform_tension() {
    let c = case(
        "examples/plate_tension_lps.toml",
        &[
            "model.setting=\"3d\"",
            "lattice.spacing=0.01",
            "geometry.body={type=\"box\", min=[-0.07,-0.07,-0.07], max=[0.07,0.07,0.07]}",
            "sets.left={type=\"box\", min=[-0.07,-0.07,-0.07], max=[-0.06,0.07,0.07]}",
            "sets.right={type=\"box\", min=[0.06,-0.07,-0.07], max=[0.07,0.07,0.07]}",
            "load.0.traction=[-200.0e6, 0.0, 0.0]",
            "load.1.traction=[200.0e6, 0.0, 0.0]",
            "reference.origin=[0.0, 0.0, 0.0]",
            "solver.method=\"krylov\"",
        ],
    );
    let su = setup::<3>(&c).unwrap();
    let sol = solve(&su.model, &su.loading, Method::Krylov, 1e-13).unwrap();
    let errs = pdfem::simulation::reference_errors(&c, &su.model, &sol.u, true)
        .unwrap()
        .unwrap();
    println!("3D LPS block, nu = 0.3: {errs:?}");
    for v in [
        errs.max_rel_error_x,
        errs.max_rel_error_y,
        errs.max_rel_error_z,
    ] {
        assert!(v.unwrap() < 1e-9, "{v:?}");
    }
}

/// The quadratic field `u_a = ½ H_abc x_b x_c` of tests/coupling.rs.
fn h(a: usize, b: usize, c: usize) -> f64 {
    1e-2 * (1.0 + a as f64 + 0.5 * b as f64 * c as f64 + 0.25 * (b + c) as f64)
}

fn quadratic<const D: usize>(x: &[f64]) -> [f64; D] {
    std::array::from_fn(|a| {
        0.5 * (0..D)
            .flat_map(|b| (0..D).map(move |c| (b, c)))
            .map(|(b, c)| h(a, b, c) * x[b] * x[c])
            .sum::<f64>()
    })
}

fn navier<const D: usize>(setting: Setting, nu: f64) -> [f64; D] {
    let (lambda, mu) = lame(setting, nu);
    std::array::from_fn(|d| {
        (lambda + mu) * (0..D).map(|a| h(a, a, d)).sum::<f64>()
            + mu * (0..D).map(|b| h(d, b, b)).sum::<f64>()
    })
}

/// Directions and weights of a product rule over the unit circle or sphere, and a
/// radial rule on (0, δ): `∫_H f dV ≈ Σ w f(r n)`.
fn horizon_rule<const D: usize>(delta: f64, nr: usize, na: usize) -> Vec<([f64; D], f64)> {
    use pdfem::quadrature::gauss_legendre;
    use std::f64::consts::PI;
    let radial = gauss_legendre(nr, 0.0, delta);
    let th = gauss_legendre(na, 0.0, 2.0 * PI);
    let mut out = Vec::new();
    if D == 2 {
        for &(t, wt) in &th {
            for &(r, w) in &radial {
                let mut x = [0.0; D];
                x[0] = r * t.cos();
                x[1] = r * t.sin();
                out.push((x, wt * w * r));
            }
        }
    } else {
        for &(p, wp) in &gauss_legendre(na, 0.0, PI) {
            for &(t, wt) in &th {
                for &(r, w) in &radial {
                    let mut x = [0.0; D];
                    x[0] = r * p.sin() * t.cos();
                    x[1] = r * p.sin() * t.sin();
                    x[2] = r * p.cos();
                    out.push((x, wp * wt * w * r * r * p.sin()));
                }
            }
        }
    }
    out
}

/// The continuum LPS force density (N/m³) at the origin for the quadratic field, per
/// unit thickness, by quadrature of the model's own definitions (θ at each neighbour
/// by its own integral, not by assuming it is the trace).
fn continuum_force<const D: usize>(kernel: Kernel, setting: Setting, nu: f64) -> [f64; D] {
    let delta = 0.03;
    let k = lps_moduli(setting, E, nu);
    let m = continuum_weighted_volume(kernel, D, delta);
    let d = D as f64;
    let (nr, na_out, na_in) = if D == 2 { (16, 32, 32) } else { (8, 20, 16) };
    let outer = horizon_rule::<D>(delta, nr, na_out);
    let inner = horizon_rule::<D>(delta, nr, na_in);
    let ext = |x: &[f64; D], xi: &[f64; D]| -> (f64, f64) {
        let r = xi.iter().map(|v| v * v).sum::<f64>().sqrt();
        let y: Vec<f64> = (0..D).map(|a| x[a] + xi[a]).collect();
        let (ua, ub) = (quadratic::<D>(x), quadratic::<D>(&y));
        let e: f64 = (0..D).map(|a| xi[a] / r * (ub[a] - ua[a])).sum();
        (r, e)
    };
    let theta = |x: &[f64; D]| -> f64 {
        d / m
            * inner
                .iter()
                .map(|(xi, w)| {
                    let (r, e) = ext(x, xi);
                    w * kernel.shape(r, delta) * r * e
                })
                .sum::<f64>()
    };
    let t0 = theta(&[0.0; D]);
    let mut f = [0.0; D];
    for (xi, w) in &outer {
        let (r, e) = ext(&[0.0; D], xi);
        let om = kernel.shape(r, delta);
        let s = d * k.dilatation * om * r * (t0 + theta(xi)) / m + 4.0 * k.pair / m * om * e;
        for a in 0..D {
            f[a] += w * s * xi[a] / r;
        }
    }
    f
}

#[test]
fn quadratic_field_force_matches_navier_cauchy() {
    for kernel in [Kernel::Constant, Kernel::LongRange] {
        for nu in [0.2, 0.3] {
            for setting in [
                Setting::PlaneStress { thickness: 1.0 },
                Setting::PlaneStrain { thickness: 1.0 },
            ] {
                check_quadratic::<2>(kernel, setting, nu);
            }
            check_quadratic::<3>(kernel, Setting::Solid, nu);
        }
    }
}

fn check_quadratic<const D: usize>(kernel: Kernel, setting: Setting, nu: f64) {
    let exact = navier::<D>(setting, nu);
    let norm = |v: [f64; D]| {
        (0..D)
            .map(|a| (v[a] - exact[a]).powi(2))
            .sum::<f64>()
            .sqrt()
            / exact.iter().map(|x| x * x).sum::<f64>().sqrt()
    };
    let cont = norm(continuum_force::<D>(kernel, setting, nu));
    let lattice = |calibrate: bool| {
        let n = 13;
        let m: Model<D> = lps_box(n, kernel, setting, nu, calibrate);
        let mut u: [Vec<f64>; D] = std::array::from_fn(|_| vec![0.0; m.slots()]);
        for i in m.nodes() {
            let v = quadratic::<D>(&m.grid.position(i));
            for a in 0..D {
                u[a][i] = v[a];
            }
        }
        let mut f: [Vec<f64>; D] = std::array::from_fn(|_| vec![0.0; m.slots()]);
        m.linear_force(&u, &mut f);
        let centre = m.grid.slot_of_cell([n / 2; D]);
        assert!(complete_horizon(&m, centre));
        norm(std::array::from_fn(|a| f[a][centre] / m.volume))
    };
    let (raw, cal) = (lattice(false), lattice(true));
    println!(
        "{:>10} {} nu = {nu}: continuum error {cont:.1e}, lattice sum {:.2} %, calibrated {cal:.1e}",
        kernel.name(),
        setting.name(),
        100.0 * raw
    );
    // Both integrals are polynomial in the radius and trigonometric in the angle: the
    // rules above are exact to round-off.
    assert!(cont < 1e-10, "continuum {cont:e}");
    // The calibrated fourth moment and the lattice's isotropic second moment make the
    // lattice operator the continuum one on quadratic fields.
    assert!(cal < 1e-10, "calibrated {cal:e}");
}

/// The phase speed (m/s) of a plane wave of wavelength `lambda` (m) along x in a
/// calibrated 3D LPS lattice: the linear operator applied to `u = a cos(k(x − x_c))`
/// returns `−ρV ω² u` at an interior point of a translation-invariant lattice.
fn phase_speed(m: &Model<3>, lambda: f64, polarisation: usize) -> f64 {
    let k = 2.0 * std::f64::consts::PI / lambda;
    let n = 13;
    let centre = m.grid.slot_of_cell([n / 2; 3]);
    let xc = m.grid.position(centre)[0];
    let mut u: [Vec<f64>; 3] = std::array::from_fn(|_| vec![0.0; m.slots()]);
    for i in m.nodes() {
        u[polarisation][i] = 1e-6 * (k * (m.grid.position(i)[0] - xc)).cos();
    }
    let mut f: [Vec<f64>; 3] = std::array::from_fn(|_| vec![0.0; m.slots()]);
    m.linear_force(&u, &mut f);
    let omega2 = -f[polarisation][centre] / (RHO * m.volume * u[polarisation][centre]);
    omega2.sqrt() / k
}

#[test]
fn wave_speeds_in_3d_match_the_continuum() {
    let nu = 0.3;
    let (lambda, mu) = lame(Setting::Solid, nu);
    let (cp, cs) = (((lambda + 2.0 * mu) / RHO).sqrt(), (mu / RHO).sqrt());
    for kernel in [Kernel::Constant, Kernel::LongRange] {
        let m: Model<3> = lps_box(13, kernel, Setting::Solid, nu, true);
        let delta = m.horizon;
        for waves in [10.0, 20.0, 40.0] {
            let (p, s) = (
                phase_speed(&m, waves * delta, 0),
                phase_speed(&m, waves * delta, 1),
            );
            println!(
                "{:>10} wavelength {waves} δ: c_P {p:.1} m/s ({:+.3} %), c_S {s:.1} m/s ({:+.3} %)",
                kernel.name(),
                100.0 * (p / cp - 1.0),
                100.0 * (s / cs - 1.0)
            );
            // Long waves (20 horizons and more): within 1 % of the continuum.
            if waves >= 20.0 {
                assert!((p / cp - 1.0).abs() < 0.01 && (s / cs - 1.0).abs() < 0.01);
            }
        }
    }
}

/// A 3D cantilever (left face held, shear traction on the right face), coupled, an
/// FEM layer all round: every PD point has a complete horizon, so the difference
/// between two formulations is that of their operators, not of surface effects.
fn cantilever(formulation: &str, kernel: &str, dx: f64) -> (Model<3>, Vec<[f64; 3]>) {
    let text = format!(
        r#"
name = "cantilever"
[model]
setting = "3d"
formulation = "{formulation}"
kernel = "{kernel}"
calibrate = true
[lattice]
spacing = {dx}
horizon = 3.0
[material]
youngs_modulus = 200e9
poisson_ratio = 0.25
density = 7850
[geometry]
body = {{ type = "box", min = [0.0, 0.0, 0.0], max = [0.3, 0.12, 0.12] }}
[fem]
layer = 3.0
[sets]
left = {{ type = "box", min = [0.0, 0.0, 0.0], max = [{dx}, 0.12, 0.12] }}
right = {{ type = "box", min = [{right}, 0.0, 0.0], max = [0.3, 0.12, 0.12] }}
[[bc]]
set = "left"
axis = "all"
kind = "displacement"
value = 0.0
[[load]]
set = "right"
traction = [0.0, 1.0e7, 0.0]
[solver]
type = "static"
method = "krylov"
"#,
        right = 0.3 - dx
    );
    let c = CaseSpec::from_toml(&text, "cantilever.toml").unwrap();
    let su = setup::<3>(&c).unwrap();
    let sol = solve(&su.model, &su.loading, Method::Krylov, 1e-12).unwrap();
    let u = su
        .model
        .nodes()
        .map(|i| std::array::from_fn(|d| sol.u[d][i]))
        .collect();
    (su.model, u)
}

#[test]
fn lps_at_the_bond_based_poisson_ratio_gives_the_bond_based_field() {
    // At ν = 1/4 in 3D the dilatation modulus B vanishes and the LPS is a bond-based
    // model with micromodulus 4bω|ξ|/m: the same continuum as bond-based PD with its
    // own kernel, so the two static fields differ by the discretisation error of the
    // two nonlocal operators (both exact on quadratic fields once calibrated).
    for kernel in ["constant", "long-range"] {
        let (m, lps) = cantilever("lps", kernel, 0.01);
        let (_, bb) = cantilever("bond-based", kernel, 0.01);
        let scale = bb.iter().map(|v| v[1].abs()).fold(0.0, f64::max);
        let diff = lps
            .iter()
            .zip(&bb)
            .map(|(a, b)| (0..3).map(|d| (a[d] - b[d]).abs()).fold(0.0, f64::max))
            .fold(0.0, f64::max);
        let (pd, fem) = m.counts();
        println!(
            "{kernel}: {pd} PD points, {fem} FEM nodes; max |u_lps − u_bb| / max |u_y| = {:.2e}",
            diff / scale
        );
        // Measured 8.8e-5 (constant) and 2.5e-5 (long-range) of the tip deflection at
        // δ = 3 cm on a 12 cm section; 0.1 % is the bound at which a user would no
        // longer call two static fields the same.
        assert!(diff / scale < 1e-3, "{kernel}: {:.3e}", diff / scale);
        assert!(m.lps.is_some());
    }
}

#[test]
fn lps_critical_stretch_matches_the_lattice_crack_energy() {
    // The lattice's own crack energy (pd::lps) against the continuum G0 at the same s0:
    // it converges as m = δ/Δ grows at fixed δ, as the bond-based one does.
    for (kernel, setting) in [
        (Kernel::Constant, Setting::PlaneStress { thickness: 1.0 }),
        (Kernel::LongRange, Setting::PlaneStress { thickness: 1.0 }),
        (Kernel::LongRange, Setting::PlaneStrain { thickness: 1.0 }),
    ] {
        let mut last = f64::INFINITY;
        for m_ratio in [3.0, 6.0, 12.0] {
            let dx = 0.012 / m_ratio;
            let spec = ModelSpec {
                arrangement: pdfem::lattice::Arrangement::Regular,
                body: Shape::cuboid(&[0.0, 0.0], &[0.06, 0.06]),
                spacing: dx,
                horizon: 0.012,
                material: Material {
                    youngs_modulus: E,
                    poisson_ratio: 0.3,
                    density: RHO,
                    fracture: Fracture::EnergyReleaseRate(1000.0),
                },
                kernel,
                setting,
                fem: FemLayout::default(),
                cracks: vec![],
                no_fail: vec![],
                calibrate: false,
                surface_correction: false,
                formulation: Formulation::Lps,
                adaptive: None,
                coarsen: None,
            };
            let m = Model::<2>::build(&spec).unwrap();
            let r = m.fracture_energy_ratios();
            println!(
                "{:>10} {} m = {m_ratio}: G_lattice/G0 axis {:.4}, diagonal {:.4}",
                kernel.name(),
                setting.name(),
                r.axis,
                r.diagonal
            );
            let err = (r.axis - 1.0).abs().max((r.diagonal - 1.0).abs());
            assert!(err < last, "m = {m_ratio}: no convergence");
            last = err;
        }
        assert!(last < 0.03, "{kernel:?}: {last}");
    }
}

#[test]
fn bad_lps_input_is_refused_naming_the_key() {
    let base = "examples/plate_tension_lps.toml";
    for (sets, key) in [
        (
            vec![
                "material.poisson_ratio=0.5",
                "model.setting=\"plane-strain\"",
            ],
            "material.poisson_ratio",
        ),
        (vec!["material.poisson_ratio=1.0"], "material.poisson_ratio"),
        (
            vec!["material.poisson_ratio=-1.0"],
            "material.poisson_ratio",
        ),
    ] {
        let c = case(base, &sets.to_vec());
        let err = setup::<2>(&c).err().expect("refused").to_string();
        assert!(err.contains(key), "{sets:?}: {err}");
    }
    // bond-based limits still hold for bond-based models
    let c = case(base, &["model.formulation=\"bond-based\""]);
    let err = setup::<2>(&c).err().expect("refused").to_string();
    assert!(
        err.contains("material.poisson_ratio") && err.contains("lps"),
        "{err}"
    );
    // LPS in 1D
    let text = std::fs::read_to_string("examples/plate_tension_lps.toml").unwrap();
    let c = pdfem::case::apply_overrides(
        &text,
        base,
        &["model.setting=\"1d\"".into(), "model.area=1e-4".into()],
    );
    let msg = match c {
        Err(e) => e.to_string(),
        Ok(c) => setup::<1>(&c).err().expect("refused").to_string(),
    };
    assert!(msg.contains("model.formulation"), "{msg}");
    // local relaxations in an LPS cascade
    let c = case(
        "scripts/lefm/cct.toml",
        &[
            "model.formulation=\"lps\"",
            "material.poisson_ratio=0.3",
            "solver.cascade_patch=3.5",
        ],
    );
    let out = std::env::temp_dir().join("pdfem-lps-bad-patch");
    let _ = std::fs::remove_dir_all(&out);
    let err = pdfem::simulation::run(
        &c,
        &pdfem::simulation::RunOptions {
            out,
            quiet: true,
            ..Default::default()
        },
    )
    .expect_err("refused")
    .to_string();
    assert!(err.contains("solver.cascade_patch"), "{err}");
    // an unknown formulation
    let bad = pdfem::case::apply_overrides(&text, base, &["model.formulation=\"psi\"".into()])
        .expect_err("refused")
        .to_string();
    assert!(bad.contains("formulation"), "{bad}");
}

fn run_case(
    path: &str,
    sets: &[&str],
    threads: usize,
    tag: &str,
) -> (pdfem::simulation::Summary, std::path::PathBuf) {
    let c = case(path, sets);
    let out = std::env::temp_dir().join(format!("pdfem-lps-{}-{tag}-{threads}", c.name));
    let _ = std::fs::remove_dir_all(&out);
    let r = pdfem::simulation::run(
        &c,
        &pdfem::simulation::RunOptions {
            out: out.clone(),
            quiet: true,
            threads: Some(threads),
            ..Default::default()
        },
    )
    .unwrap();
    (r.summary, out)
}

#[test]
fn explicit_lps_fracture_is_thread_independent_and_keeps_its_energy_balance() {
    // The quickstart (pure PD, running cracks) and the coupled DLSP (FEM dilatations
    // read by PD points) at ν = 0.3: the same bits on one and two threads, and the
    // energy ledger (kinetic + internal work = external work) closed as well as the
    // bond-based model closes it on the same lattice (coarse lattices: about 1 %,
    // docs/reliability.md).
    for (path, sets) in [
        (
            "examples/quickstart.toml",
            vec!["lattice.spacing=1e-3", "solver.end_time=4e-4"],
        ),
        (
            "examples/dlsp_coupled.toml",
            vec!["lattice.spacing=0.005", "solver.end_time=2e-3"],
        ),
    ] {
        let (bb, _) = run_case(path, &sets, 2, "bond-based");
        let e_bb = bb
            .energy_balance
            .as_ref()
            .expect("an energy ledger")
            .max_relative_error;
        let mut sets = sets.clone();
        sets.extend(["model.formulation=\"lps\"", "material.poisson_ratio=0.3"]);
        let (s1, d1) = run_case(path, &sets, 1, "explicit");
        let (s2, d2) = run_case(path, &sets, 2, "explicit");
        for f in ["final.csv", "history.csv"] {
            assert!(
                std::fs::read(d1.join(f)).unwrap() == std::fs::read(d2.join(f)).unwrap(),
                "{path}: {f} differs between 1 and 2 threads"
            );
        }
        let e = s2
            .energy_balance
            .as_ref()
            .expect("an energy ledger")
            .max_relative_error;
        println!(
            "{path}: {} bonds broken, energy error {e:.2e} (bond-based {e_bb:.2e})",
            s2.broken_bonds
        );
        assert!(s1.broken_bonds > 0, "{path}: nothing broke");
        assert!(
            e < 1.25 * e_bb + 1e-3,
            "{path}: energy error {e} against {e_bb}"
        );
    }
}

#[test]
fn adr_on_the_coupled_lps_plate_matches_the_exact_solution() {
    // The paper's figures for the bond-based plate, 3.7e-5 (x) and 1e-4 (y) of the
    // exact field: the LPS plate must do as well under the default rule (it is within
    // 2.2e-7).
    let (s, _) = run_case(
        "examples/plate_tension_lps.toml",
        &["solver={type=\"adr\"}"],
        2,
        "adr",
    );
    let r = s.reference.expect("a reference section");
    let (x, y) = (r.max_rel_error_x.unwrap(), r.max_rel_error_y.unwrap());
    println!("coupled LPS ADR: x {x:.2e}, y {y:.2e}");
    assert!(x <= 3.7e-5 && y <= 1.0e-4);
}

/// The LEFM onset load (N) of the centre-cracked strip of scripts/lefm/cct.toml at
/// a/b = `x`: `σ_c = K_c/(Y √(πa))` over the section 2b h, Tada's factor (0.1 %).
fn cct_lefm_load(x: f64) -> f64 {
    let (e, g0, h, b): (f64, f64, f64, f64) = (2.94e9, 352.5, 0.001, 0.018);
    let kc = (e * g0).sqrt();
    let y = (1.0 - 0.025 * x * x + 0.06 * x.powi(4))
        * (1.0 / (std::f64::consts::PI * x / 2.0).cos()).sqrt();
    kc / (y * (std::f64::consts::PI * x * b).sqrt()) * 2.0 * b * h
}

#[test]
#[ignore = "minutes: four implicit fracture runs of 28,800 nodes (docs/validation.md)"]
fn lps_mode_i_onset_converges_to_lefm() {
    // CCT a/b = 0.3 in pure PD at δ = 1.5 mm, m = δ/Δ = 5 (scripts/lefm_onset.py
    // --lps 0.2,0.3 --m5): the peak within 5 % of LEFM for both influence functions and
    // ν = 0.2 and 0.3 (measured 1.036–1.040; at m = 3 it reads 1.09–1.21, and the
    // excess falls with m, docs/validation.md).
    let (x, b, half_h, dx, m) = (0.3, 0.018, 0.036, 0.3e-3, 5.0);
    let f_lefm = cct_lefm_load(x);
    let sc = f_lefm / (2.0 * b * 0.001);
    let u = 2.0 * sc / 2.94e9 * half_h * 1.2;
    let a = x * b;
    for kernel in ["constant", "long-range"] {
        for nu in [0.2, 0.3] {
            let sets = [
                format!("lattice.spacing={dx}"),
                format!("lattice.horizon={m}"),
                format!("model.kernel=\"{kernel}\""),
                "model.formulation=\"lps\"".to_string(),
                format!("material.poisson_ratio={nu}"),
                format!(
                    "crack=[{{type=\"segment\", a=[{}, 0.0], b=[{a}, 0.0]}}]",
                    -a
                ),
                format!("sets.top.min=[{}, {}]", -b, half_h - 0.6 * dx),
                format!("sets.bottom.max=[{b}, {}]", -half_h + 0.6 * dx),
                format!("bc.0.value={u}"),
                format!("bc.1.value={}", -u),
                "solver.cascade_patch=0.0".to_string(),
                "solver.cascade_tolerance=1e-8".to_string(),
            ];
            let refs: Vec<&str> = sets.iter().map(|s| s.as_str()).collect();
            let (s, _) = run_case(
                "scripts/lefm/cct.toml",
                &refs,
                2,
                &format!("lefm-{kernel}-{nu}"),
            );
            let peak = s.observers.as_ref().expect("observers")["top"].peak_n;
            println!(
                "{kernel} nu = {nu}: peak {peak:.1} N, LEFM {f_lefm:.1} N, ratio {:.3}",
                peak / f_lefm
            );
            assert!(
                (peak / f_lefm - 1.0).abs() < 0.05,
                "{kernel} {nu}: {}",
                peak / f_lefm
            );
        }
    }
}

#[test]
fn nonlinear_lps_forces_linearise_to_the_static_operator() {
    // The step's forces (the breaking dilatation pass and the bond loop) against the
    // static solvers' linear operator (pd::lps linear passes, assembled rows): at
    // displacements of 1e-7 of a bond the two differ by the geometric nonlinearity,
    // of that order. A plate with a pre-crack, a hole and FEM layers on two faces: free surfaces,
    // cracked families, FEM dilatations, both ω, 2D and 3D. The assembled matrix
    // (direct solves) is checked against the matrix-free operator too.
    // Bond-based models too: the pre-crack's bonds must be cut alike at both ends
    // (a 3D polygon's edge halfway between lattice planes once cut 48 bonds at one end
    // only, and the step's scatter and the static gather then disagreed by 11 %).
    for (kernel, formulation, corrected) in [
        ("constant", "lps", false),
        ("long-range", "lps", false),
        ("long-range", "lps", true),
        ("long-range", "bond-based", false),
    ] {
        for setting in ["plane-stress", "3d"] {
            let nu = match (formulation, setting) {
                ("lps", _) => 0.3,
                (_, "3d") => 0.25,
                _ => 1.0 / 3.0,
            };
            let mut sets = vec![
                format!("model.surface_correction={corrected}"),
                format!("model.formulation=\"{formulation}\""),
                format!("material.poisson_ratio={nu}"),
                format!("model.kernel=\"{kernel}\""),
                format!("model.setting=\"{setting}\""),
                "lattice.spacing=0.05".to_string(),
                "crack=[{type=\"segment\", a=[-0.2, 0.05], b=[0.1, 0.05]}]".to_string(),
                "sets.left={type=\"box\", min=[-0.5,-0.5], max=[-0.45,0.5]}".to_string(),
                "sets.right={type=\"box\", min=[0.45,-0.5], max=[0.5,0.5]}".to_string(),
                "geometry.holes=[{type=\"ball\", center=[0.2,-0.2], radius=0.12}]".to_string(),
                "fem.faces=[\"x-\", \"x+\"]".to_string(),
            ];
            if setting == "3d" {
                sets.extend([
                    "geometry.body={type=\"box\", min=[-0.5,-0.5,-0.15], max=[0.5,0.5,0.15]}".to_string(),
                    "sets.left={type=\"box\", min=[-0.5,-0.5,-0.15], max=[-0.45,0.5,0.15]}".to_string(),
                    "sets.right={type=\"box\", min=[0.45,-0.5,-0.15], max=[0.5,0.5,0.15]}".to_string(),
                    "crack=[{type=\"polygon\", vertices=[[-0.2,0.05,-0.2],[0.1,0.05,-0.2],[0.1,0.05,0.2],[-0.2,0.05,0.2]]}]".to_string(),
                    "geometry.holes=[{type=\"ball\", center=[0.2,-0.2,0.0], radius=0.12}]".to_string(),
                    "load.0.traction=[-1.0, 0.0, 0.0]".to_string(),
                    "load.1.traction=[1.0, 0.0, 0.0]".to_string(),
                    "reference.origin=[0.0, 0.0, 0.0]".to_string(),
                    "fem.faces=[\"x-\", \"x+\"]".to_string(),
                ]);
            }
            let refs: Vec<&str> = sets.iter().map(|s| s.as_str()).collect();
            let c = case("examples/plate_tension_lps.toml", &refs);
            if setting == "3d" {
                check_linearisation::<3>(&c, formulation, kernel);
            } else {
                check_linearisation::<2>(&c, formulation, kernel);
            }
        }
    }
}

fn check_linearisation<const D: usize>(c: &CaseSpec, formulation: &str, kernel: &str) {
    let su = setup::<D>(c).unwrap();
    let mut m = su.model;
    assert!(m.lps.is_some() == (formulation == "lps") && m.counts().1 > 0);
    let amp = 1e-7 * m.grid.spacing;
    let mut u: [Vec<f64>; D] = std::array::from_fn(|_| vec![0.0; m.slots()]);
    // a smooth field with every gradient component, plus a rough part
    for i in m.nodes() {
        let x = m.grid.position(i);
        for d in 0..D {
            let rough = (((i * 2654435761 + d * 40503) % 1000) as f64 / 1000.0) - 0.5;
            u[d][i] = amp * ((3.0 * x[0] + d as f64).sin() + (2.0 * x[1]).cos() + 0.3 * rough);
        }
    }
    let mut fl: [Vec<f64>; D] = std::array::from_fn(|_| vec![0.0; m.slots()]);
    m.linear_force(&u, &mut fl);
    let fa = pdfem::solver::statics::assembled_force::<D>(&m, &u);
    let mut fn_: [Vec<f64>; D] = std::array::from_fn(|_| vec![0.0; m.slots()]);
    let broken = m.internal_force(&u, &mut fn_);
    assert_eq!(broken, 0);
    let scale = (0..D)
        .flat_map(|d| fl[d].iter().map(|v| v.abs()))
        .fold(0.0, f64::max);
    let (mut dn, mut da) = (0.0f64, 0.0f64);
    for d in 0..D {
        for i in m.nodes() {
            dn = dn.max((fn_[d][i] - fl[d][i]).abs());
            da = da.max((fa[d][i] - fl[d][i]).abs());
        }
    }
    println!("{formulation} {kernel} {D}D: nonlinear − linear {:.2e}, assembled − matrix-free {:.2e} of max |f|", dn / scale, da / scale);
    // The relative size of the displacements is 1e-7 (measured differences 7e-9 to
    // 1.5e-8): the nonlinear terms are of that order or below.
    assert!(
        dn / scale < 1e-7,
        "{kernel} {D}D nonlinear: {:e}",
        dn / scale
    );
    assert!(
        da / scale < 1e-10,
        "{kernel} {D}D assembled: {:e}",
        da / scale
    );
}

#[test]
fn the_surface_correction_reduces_the_pure_pd_surface_effect() {
    // The paper's plate in pure PD at ν = 0.3 (plate_tension_pd.toml): the energy
    // method's factors on both LPS terms bring every error down (docs/validation.md:
    // long-range 4.43 / 15.8 / 4.04 % to 2.19 / 11.6 / 3.08 % in x, y and norm).
    let errors = |corrected: bool| {
        let c = case(
            "examples/plate_tension_pd.toml",
            &[
                "model.formulation=\"lps\"",
                "material.poisson_ratio=0.3",
                &format!("model.surface_correction={corrected}"),
            ],
        );
        let su = setup::<2>(&c).unwrap();
        let mut sol = solve(&su.model, &su.loading, Method::Direct, 1e-12).unwrap();
        pdfem::solver::statics::remove_rigid_motion(&su.model, &mut sol.u);
        let e = pdfem::simulation::reference_errors(&c, &su.model, &sol.u, true)
            .unwrap()
            .unwrap();
        [
            e.max_rel_error_x.unwrap(),
            e.max_rel_error_y.unwrap(),
            e.max_norm_error,
        ]
    };
    let (raw, cor) = (errors(false), errors(true));
    println!("uncorrected {raw:?}, corrected {cor:?}");
    for k in 0..3 {
        assert!(cor[k] < raw[k], "error {k}: {} against {}", cor[k], raw[k]);
    }
}
