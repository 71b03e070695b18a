//! Engine: kernels, bonds, fracture, explicit dynamics (the Engine issue's checks).
#![allow(clippy::needless_range_loop)]

use crate::common;

use common::*;
use pdfem::bc::Loading;
use pdfem::coupling::{expansion_calibration, lattice_expansion_energy, Model, NodeKind};
use pdfem::geometry::PreCrack;
use pdfem::lattice::{stencil::halo_width, Grid, Stencil};
use pdfem::material::{critical_stretch, micromodulus, Fracture, Kernel, Setting};
use pdfem::observe::{elastic_energy, kinetic_energy, kinetic_energy_leapfrog};
use pdfem::quadrature::gauss_legendre;
use pdfem::solver::{Explicit, State};
use std::f64::consts::PI;

const KERNELS: [Kernel; 2] = [Kernel::Constant, Kernel::LongRange];
const SETTINGS: [Setting; 4] = [
    Setting::Bar { area: 2.5e-5 },
    Setting::PlaneStress { thickness: 0.005 },
    Setting::PlaneStrain { thickness: 0.005 },
    Setting::Solid,
];

#[test]
fn kernel_constants_recover_classical_expansion_energy() {
    // W = ¼ ∫_H c(ξ) s² |ξ| dV under uniform expansion s must equal the classical
    // strain energy density (docs/model.md §1), for all eight (kernel × setting) pairs.
    let (e, delta, s) = (72e9, 1.5e-3, 1e-3);
    for kernel in KERNELS {
        for setting in SETTINGS {
            let c0 = micromodulus(kernel, setting, e, delta);
            let w = horizon_integral(setting, delta, |r| {
                0.25 * c0 * kernel.shape(r, delta) * s * s * r
            });
            let exact = setting.expansion_energy_density(e, s);
            let rel = (w / exact - 1.0).abs();
            assert!(
                rel < 1e-10,
                "{kernel:?} {setting:?}: W = {w}, classical {exact}, rel {rel:e}"
            );
        }
    }
}

/// Energy per unit crack area of the bonds crossing a crack, at stretch s0: the
/// integral over bond length ξ and direction of the bond energy ½ c s0² ξ times the
/// depth range `ξ cos φ` of points whose bond crosses (Madenci & Oterkus 2014, with
/// the integration order swapped so the integrand is smooth).
fn fracture_energy(setting: Setting, kernel: Kernel, c0: f64, s0: f64, delta: f64) -> f64 {
    let radial = gauss_legendre(24, 0.0, delta);
    let w = |r: f64| 0.5 * c0 * kernel.shape(r, delta) * s0 * s0 * r;
    match setting {
        Setting::Bar { area } => radial.iter().map(|&(r, wr)| wr * area * w(r) * r).sum(),
        Setting::PlaneStress { thickness: h } | Setting::PlaneStrain { thickness: h } => {
            let theta = gauss_legendre(16, -PI / 2.0, PI / 2.0);
            theta
                .iter()
                .map(|&(t, wt)| {
                    wt * radial
                        .iter()
                        .map(|&(r, wr)| wr * h * r * w(r) * r * t.cos())
                        .sum::<f64>()
                })
                .sum()
        }
        Setting::Solid => {
            let theta = gauss_legendre(16, 0.0, 2.0 * PI);
            let phi = gauss_legendre(16, 0.0, PI / 2.0);
            theta
                .iter()
                .map(|&(_, wt)| {
                    wt * phi
                        .iter()
                        .map(|&(p, wp)| {
                            wp * p.sin()
                                * p.cos()
                                * radial
                                    .iter()
                                    .map(|&(r, wr)| wr * r * r * w(r) * r)
                                    .sum::<f64>()
                        })
                        .sum::<f64>()
                })
                .sum()
        }
    }
}

#[test]
fn critical_stretch_recovers_energy_release_rate() {
    let (e, delta, g0) = (2.94e9, 6e-3, 352.5);
    for kernel in KERNELS {
        for setting in SETTINGS {
            let c0 = micromodulus(kernel, setting, e, delta);
            let s0 = critical_stretch(kernel, setting, e, delta, g0);
            let g = fracture_energy(setting, kernel, c0, s0, delta);
            let rel = (g / g0 - 1.0).abs();
            assert!(
                rel < 1e-10,
                "{kernel:?} {setting:?}: G = {g}, G0 = {g0}, rel {rel:e}"
            );
        }
    }
}

/// Max |f| over complete-horizon PD points under `u = A x + b`, over the scale of one
/// bond force at that strain.
fn linear_field_residual<const D: usize>(kernel: Kernel, n: usize) -> f64 {
    let dx = 0.01;
    let setting = setting_for(D);
    let mut m: Model<D> = pd_box([n; D], dx, kernel, setting, Fracture::None, vec![], false);
    let grad: [[f64; 3]; 3] = [
        [1.0e-3, 4.0e-4, -2.0e-4],
        [-3.0e-4, 2.0e-3, 5.0e-4],
        [1.0e-4, 6.0e-4, -1.5e-3],
    ];
    let mut s = State::<D>::at_rest(m.slots());
    for i in m.nodes().collect::<Vec<_>>() {
        let x = m.grid.position(i);
        for a in 0..D {
            s.u[a][i] = 1e-5 + (0..D).map(|b| grad[a][b] * x[b]).sum::<f64>();
        }
    }
    m.internal_force(&s.u, &mut s.f_int);
    let scale = m.bonds.coef.iter().fold(0.0f64, |a, &c| a.max(c)) * 2e-3;
    let mut worst = 0.0f64;
    for i in m
        .nodes()
        .filter(|&i| m.kind[i] == NodeKind::Pd && complete_horizon(&m, i))
    {
        for d in 0..D {
            worst = worst.max(s.f_int[d][i].abs() / scale);
        }
    }
    worst
}

#[test]
fn linear_displacement_gives_zero_force_on_complete_horizons() {
    for kernel in KERNELS {
        let r1 = linear_field_residual::<1>(kernel, 40);
        let r2 = linear_field_residual::<2>(kernel, 16);
        let r3 = linear_field_residual::<3>(kernel, 10);
        // Round-off of sums of ~100 terms of unit size: ~1e-13.
        for (d, r) in [(1, r1), (2, r2), (3, r3)] {
            assert!(
                r < 1e-11,
                "{kernel:?} {d}D: residual {r:e} of one bond force"
            );
        }
    }
}

/// (max |ΔE/E| of the leapfrog energy, its secular drift, max |ΔE/E| of the full-step energy).
fn energy_drift<const D: usize>(n: usize, steps: usize) -> (f64, f64, f64) {
    let dx = 1e-3;
    let setting = setting_for(D);
    let mut m: Model<D> = pd_box(
        [n; D],
        dx,
        Kernel::Constant,
        setting,
        Fracture::None,
        vec![],
        false,
    );
    let dt = 0.8 * m.stable_time_step().limit();
    let mut s = State::<D>::at_rest(m.slots());
    let side = n as f64 * dx;
    // A smooth field of small amplitude: strain rates ~ v/side keep stretches ~1e-5.
    for i in m.nodes().collect::<Vec<_>>() {
        let x = m.grid.position(i);
        for a in 0..D {
            let mut v = 0.05;
            for (b, xb) in x.iter().enumerate() {
                v *= if a == b {
                    (PI * xb / side).sin()
                } else {
                    (PI * xb / side).cos()
                };
            }
            s.v[a][i] = v;
        }
    }
    let solver = Explicit::new(&m, dt, Loading::default());
    solver.initialise(&mut m, &mut s);
    let c = solver.constrained().clone();
    let e0 = kinetic_energy_leapfrog(&m, &s, dt, &c) + elastic_energy(&m, &s);
    let f0 = kinetic_energy(&m, &s) + elastic_energy(&m, &s);
    let mut samples = Vec::new();
    let mut full_step = 0.0f64;
    for k in 0..steps {
        solver.step(&mut m, &mut s).unwrap();
        if k % 25 == 0 {
            let se = elastic_energy(&m, &s);
            samples.push((kinetic_energy_leapfrog(&m, &s, dt, &c) + se) / e0 - 1.0);
            full_step = full_step.max(((kinetic_energy(&m, &s) + se) / f0 - 1.0).abs());
        }
    }
    let worst = samples.iter().fold(0.0f64, |a, &x| a.max(x.abs()));
    // Secular drift: the mean of the last fifth against the mean of the first fifth.
    let q = samples.len() / 5;
    let mean = |s: &[f64]| s.iter().sum::<f64>() / s.len() as f64;
    let drift = mean(&samples[samples.len() - q..]) - mean(&samples[..q]);
    (worst, drift, full_step)
}

#[test]
fn explicit_dynamics_conserves_energy_in_2d_and_3d() {
    let (w2, d2, f2) = energy_drift::<2>(24, 5000);
    let (w3, d3, f3) = energy_drift::<3>(9, 5000);
    println!("2D: max |ΔE/E| = {w2:.3e}, drift {d2:.3e} (full-step kinetic energy: {f2:.3e}); 3D: max {w3:.3e}, drift {d3:.3e} (full-step {f3:.3e})");
    assert!(w2 < 1e-3 && w3 < 1e-3);
    // No secular drift: whatever moves between the first and last fifth is well inside
    // the oscillation band of a symplectic integrator.
    assert!(d2.abs() < 1e-4 && d3.abs() < 1e-4);
}

/// Speed (m/s) of the right-going half of a Gaussian pulse in a 1D bar.
fn pulse_speed(kernel: Kernel, calibrate: bool) -> f64 {
    let (n, dx) = (1200, 1e-3);
    let setting = Setting::Bar { area: 1e-4 };
    let mut m: Model<1> = pd_box([n], dx, kernel, setting, Fracture::None, vec![], calibrate);
    let dt = 0.8 * m.stable_time_step().limit();
    let mut s = State::<1>::at_rest(m.slots());
    let (x0, sigma) = (0.3, 0.02);
    let nodes: Vec<usize> = m.nodes().collect();
    for &i in &nodes {
        let x = m.grid.position(i)[0];
        s.u[0][i] = 1e-6 * (-(x - x0).powi(2) / (2.0 * sigma * sigma)).exp();
    }
    let solver = Explicit::new(&m, dt, Loading::default());
    solver.initialise(&mut m, &mut s);
    let xs: Vec<f64> = nodes.iter().map(|&i| m.grid.position(i)[0]).collect();
    let peak = |s: &State<1>| -> f64 {
        // Parabola through the largest sample right of x0 and its two neighbours.
        let (mut best, mut bi) = (f64::MIN, 0);
        for (k, &i) in nodes.iter().enumerate() {
            if xs[k] > x0 + 3.0 * sigma && s.u[0][i] > best {
                best = s.u[0][i];
                bi = k;
            }
        }
        let (a, b, c) = (
            s.u[0][nodes[bi - 1]],
            s.u[0][nodes[bi]],
            s.u[0][nodes[bi + 1]],
        );
        xs[bi] + 0.5 * dx * (a - c) / (a - 2.0 * b + c)
    };
    let wave = (E / RHO).sqrt();
    let t1 = 0.12 / wave;
    let t2 = 0.42 / wave;
    while s.time < t1 {
        solver.step(&mut m, &mut s).unwrap();
    }
    let (xa, ta) = (peak(&s), s.time);
    while s.time < t2 {
        solver.step(&mut m, &mut s).unwrap();
    }
    (peak(&s) - xa) / (s.time - ta)
}

#[test]
fn pulse_travels_at_the_bar_wave_speed() {
    let c = (E / RHO).sqrt();
    let constant = pulse_speed(Kernel::Constant, false) / c;
    let long = pulse_speed(Kernel::LongRange, false) / c;
    let long_cal = pulse_speed(Kernel::LongRange, true) / c;
    println!("pulse speed / sqrt(E/rho): constant {constant:.4}, long-range {long:.4}, long-range calibrated {long_cal:.4}");
    assert!((constant - 1.0).abs() < 0.02);
    assert!((long_cal - 1.0).abs() < 0.02);
    // Without calibration the long-range lattice sum is 2.593/3 of the continuum one
    // (docs/model.md §1 and the Engine issue): the speed is √0.864 = 0.930 of the bar's.
    assert!((long - (2.5926f64 / 3.0).sqrt()).abs() < 0.02);
}

#[test]
fn lattice_energy_density_error_and_its_calibration() {
    fn report<const D: usize>(setting: Setting) {
        let dx = 1e-3;
        let delta = 3.0 * dx;
        let grid = Grid::<D>::new([0.0; D], [8; D], dx, halo_width(delta, dx));
        let e = 1e9;
        for kernel in KERNELS {
            let st = Stencil::new(&grid, delta, kernel);
            let c0 = micromodulus(kernel, setting, e, delta);
            let v = setting.cell_volume(dx);
            let w = lattice_expansion_energy(&st, c0, v, 1e-3);
            let exact = setting.expansion_energy_density(e, 1e-3);
            let f = expansion_calibration(&st, c0, v, setting, e);
            let w_cal = lattice_expansion_energy(&st, c0 * f, v, 1e-3);
            println!(
                "{:>12} {:>10}: lattice W / classical W = {:.5} (error {:+.2} %), calibration factor {:.5}",
                setting.name(),
                kernel.name(),
                w / exact,
                100.0 * (w / exact - 1.0),
                f
            );
            assert!((w_cal / exact - 1.0).abs() < 1e-12);
        }
    }
    report::<1>(Setting::Bar { area: 1e-4 });
    report::<2>(Setting::PlaneStress { thickness: 0.01 });
    report::<2>(Setting::PlaneStrain { thickness: 0.01 });
    report::<3>(Setting::Solid);
}

/// The (slot, offset) bonds a brute-force search over every node pair finds cut.
fn brute_force_cut<const D: usize>(m: &Model<D>, cracks: &[PreCrack]) -> Vec<(usize, usize)> {
    let nodes: Vec<usize> = m.nodes().collect();
    let mut out = Vec::new();
    let reach = 3.5 * m.grid.spacing;
    for &i in &nodes {
        let p = m.grid.position(i);
        for &j in &nodes {
            if i == j {
                continue;
            }
            let q = m.grid.position(j);
            let r = (0..D).map(|d| (q[d] - p[d]).powi(2)).sum::<f64>().sqrt();
            if r > reach + 1e-12 {
                continue;
            }
            if cracks.iter().any(|c| c.cuts(&p, &q)) {
                if let Some(k) = m
                    .bonds
                    .stencil
                    .offsets
                    .iter()
                    .position(|o| (i as isize + o.delta) as usize == j)
                {
                    out.push((i, k));
                }
            }
        }
    }
    out.sort();
    out
}

fn cut_by_model<const D: usize>(m: &Model<D>) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    for i in m.nodes() {
        for (k, o) in m.bonds.stencil.offsets.iter().enumerate() {
            let j = (i as isize + o.delta) as usize;
            if m.kind[j] != NodeKind::Absent && !m.bonds.state.intact(i, k) {
                out.push((i, k));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn pre_crack_breaks_exactly_the_crossing_bonds() {
    let dx = 1e-3;
    let c2 = vec![PreCrack::Segment {
        a: [4.37e-3, 5.13e-3],
        b: [14.21e-3, 11.74e-3],
    }];
    let m2: Model<2> = pd_box(
        [20, 18],
        dx,
        Kernel::Constant,
        setting_for(2),
        Fracture::None,
        c2.clone(),
        false,
    );
    let model = cut_by_model(&m2);
    assert!(!model.is_empty());
    assert_eq!(model, brute_force_cut(&m2, &c2));
    let c3 = vec![PreCrack::Polygon {
        vertices: vec![
            [2.1e-3, 2.2e-3, 5.05e-3],
            [8.3e-3, 3.0e-3, 5.4e-3],
            [6.0e-3, 9.1e-3, 4.7e-3],
        ],
    }];
    let m3: Model<3> = pd_box(
        [10, 11, 10],
        dx,
        Kernel::LongRange,
        setting_for(3),
        Fracture::None,
        c3.clone(),
        false,
    );
    let model = cut_by_model(&m3);
    assert!(!model.is_empty());
    assert_eq!(model, brute_force_cut(&m3, &c3));
}

/// Displacements after `steps` of a plate with a centre crack pulled apart fast.
fn fracturing_run(threads: usize, steps: usize) -> (Vec<u64>, u64) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let dx = 1e-3;
        let n = [60, 40];
        let crack = vec![PreCrack::Segment {
            a: [20e-3, 20e-3],
            b: [40e-3, 20e-3],
        }];
        let setting = setting_for(2);
        let mut m: Model<2> = pd_box(
            n,
            dx,
            Kernel::LongRange,
            setting,
            Fracture::CriticalStretch(2e-4),
            crack,
            false,
        );
        let top: Vec<usize> = m
            .nodes()
            .filter(|&i| m.grid.position(i)[1] > 37e-3)
            .collect();
        let bottom: Vec<usize> = m
            .nodes()
            .filter(|&i| m.grid.position(i)[1] < 3e-3)
            .collect();
        let mut loading = Loading::default();
        for (set, v) in [(top, 2.0), (bottom, -2.0)] {
            loading.constraints.push(pdfem::bc::Constraint {
                slots: set,
                axis: 1,
                kind: pdfem::bc::Prescribed::Velocity,
                value: v,
                ramp: pdfem::bc::Ramp::Constant,
            });
        }
        let dt = 0.8 * m.stable_time_step().limit();
        let solver = Explicit::new(&m, dt, loading);
        let mut s = State::<2>::at_rest(m.slots());
        solver.initialise(&mut m, &mut s);
        let mut broken = 0;
        for _ in 0..steps {
            broken += solver.step(&mut m, &mut s).unwrap();
        }
        let bits =
            s.u.iter()
                .flat_map(|c| c.iter().map(|x| x.to_bits()))
                .chain(m.bonds.state.words.iter().copied())
                .collect();
        (bits, broken)
    })
}

#[test]
fn one_and_two_threads_give_identical_bits() {
    let (a, broken_a) = fracturing_run(1, 200);
    let (b, broken_b) = fracturing_run(2, 200);
    assert!(broken_a > 0, "the case must fracture to test anything");
    assert_eq!(broken_a, broken_b);
    assert!(
        a == b,
        "displacements or bond states differ between 1 and 2 threads"
    );
}

#[test]
fn stable_step_matches_silling_askari_for_a_complete_horizon() {
    let dx = 1e-3;
    let setting = setting_for(2);
    let m: Model<2> = pd_box(
        [12, 12],
        dx,
        Kernel::Constant,
        setting,
        Fracture::None,
        vec![],
        false,
    );
    // √(2ρ / Σ_j V_j β_j c/|ξ_j|) over the full stencil, straight from the formula.
    let c = micromodulus(Kernel::Constant, setting, E, 3.0 * dx);
    let v = setting.cell_volume(dx);
    let sum: f64 = m
        .bonds
        .stencil
        .offsets
        .iter()
        .map(|o| v * o.volume_factor * c / o.length)
        .sum();
    let expected = (2.0 * RHO / sum).sqrt();
    let got = m.stable_time_step().pd;
    assert!((got / expected - 1.0).abs() < 1e-12, "{got} vs {expected}");
}
