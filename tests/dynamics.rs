//! Explicit dynamics of the coupled model: the slowly growing modes of the
//! force-based coupling (docs/model.md §3), and the damping that tames them.
#![allow(clippy::needless_range_loop)]

use crate::common;

use common::*;
use pdfem::bc::{Constraint, Loading, Prescribed, Ramp};
use pdfem::coupling::{BoundaryFace, FemLayout, Model, ModelSpec};
use pdfem::geometry::Shape;
use pdfem::material::{Fracture, Kernel};
use pdfem::observe::{elastic_energy, kinetic_energy};
use pdfem::solver::{Explicit, State};

/// Energy history of a 16 × 16 plate, FEM layer 3 deep, bottom edge fixed, from a
/// small smooth initial velocity: (times, total energies).
fn coupled_energy(kernel: Kernel, damping: f64, steps: usize, safety: f64) -> (Vec<f64>, Vec<f64>) {
    let (n, dx) = (16, 1e-3);
    let setting = setting_for(2);
    let spec = ModelSpec {
        arrangement: pdfem::lattice::Arrangement::Regular,
        body: Shape::cuboid(&[0.0, 0.0], &[n as f64 * dx, n as f64 * dx]),
        spacing: dx,
        horizon: 3.0 * dx,
        material: material(setting, Fracture::None),
        kernel,
        setting,
        fem: FemLayout {
            layer: 3.0 * dx,
            faces: BoundaryFace::all(2),
            regions: vec![],
        },
        cracks: vec![],
        no_fail: vec![],
        calibrate: false,
        surface_correction: false,
        formulation: Default::default(),
        adaptive: None,
        coarsen: None,
    };
    let mut m = Model::<2>::build(&spec).unwrap();
    let bottom: Vec<usize> = m.nodes().filter(|&i| m.grid.position(i)[1] < dx).collect();
    let loading = Loading {
        constraints: (0..2)
            .map(|axis| Constraint {
                slots: bottom.clone(),
                axis,
                kind: Prescribed::Displacement,
                value: 0.0,
                ramp: Ramp::Constant,
            })
            .collect(),
        loads: vec![],
    };
    let dt = safety * m.stable_time_step().limit();
    let mut solver = Explicit::new(&m, dt, loading);
    solver.damping = damping;
    let mut s = State::<2>::at_rest(m.slots());
    for i in m.nodes().collect::<Vec<_>>() {
        let x = m.grid.position(i);
        s.v[0][i] = 0.01 * (x[1] / (n as f64 * dx)) * (3.0 * x[0] / (n as f64 * dx)).sin();
        s.v[1][i] = 0.01 * (x[1] / (n as f64 * dx)) * (2.0 * x[0] / (n as f64 * dx)).cos();
    }
    solver.initialise(&mut m, &mut s);
    let (mut t, mut e) = (Vec::new(), Vec::new());
    for k in 0..steps {
        if solver.step(&mut m, &mut s).is_err() {
            // The growing mode overflowed: what was recorded so far is the measurement.
            break;
        }
        if k % 100 == 0 {
            t.push(s.time);
            e.push(kinetic_energy(&m, &s) + elastic_energy(&m, &s));
        }
    }
    (t, e)
}

/// Growth rate σ (1/s) of the amplitude: half the slope of ln E over the samples
/// where the energy has grown past 10× its start (the growing mode dominates) and is
/// still finite.
fn growth_rate(t: &[f64], e: &[f64]) -> f64 {
    let pick: Vec<usize> = (0..t.len())
        .filter(|&k| e[k].is_finite() && e[k] > 10.0 * e[0] && e[k] < 1e250)
        .collect();
    if pick.len() < 4 {
        return 0.0;
    }
    let (ts, ls): (Vec<f64>, Vec<f64>) = (
        pick.iter().map(|&k| t[k]).collect(),
        pick.iter().map(|&k| e[k].ln()).collect(),
    );
    let n = ts.len() as f64;
    let (mt, ml) = (ts.iter().sum::<f64>() / n, ls.iter().sum::<f64>() / n);
    let slope = ts
        .iter()
        .zip(&ls)
        .map(|(a, b)| (a - mt) * (b - ml))
        .sum::<f64>()
        / ts.iter().map(|a| (a - mt).powi(2)).sum::<f64>();
    0.5 * slope
}

#[test]
fn undamped_coupled_dynamics_growth_is_measured_and_damping_removes_it() {
    for kernel in [Kernel::Constant, Kernel::LongRange] {
        let (t, e) = coupled_energy(kernel, 0.0, 40_000, 0.8);
        let sigma = growth_rate(&t, &e);
        println!(
            "{}: undamped, {} samples over {:.2e} s: E_end/E_0 = {:.3e}, amplitude growth rate {sigma:.1} 1/s",
            kernel.name(),
            t.len(),
            t.last().unwrap(),
            e.last().unwrap() / e[0]
        );
        // Light mass-proportional damping: α well above the growth rate and far below
        // the lowest frequency (~1e5 rad/s here), so dynamics stay nearly undamped
        // over a wave transit while the spurious growth cannot build up.
        let alpha = (4.0 * sigma).max(200.0);
        let (_, ed) = coupled_energy(kernel, alpha, 40_000, 0.8);
        println!(
            "{}: with damping {alpha:.0} 1/s: E_end/E_0 = {:.3e}",
            kernel.name(),
            ed.last().unwrap() / ed[0]
        );
        assert!(ed.last().unwrap() < &ed[0], "damped energy must not grow");
    }
}

#[test]
#[ignore = "validation run: the growth rate at two time steps (docs/validation.md)"]
fn growth_rate_is_a_property_of_the_semi_discrete_system() {
    for safety in [0.8, 0.4] {
        let (t, e) = coupled_energy(Kernel::Constant, 0.0, (32_000.0 / safety) as usize, safety);
        println!(
            "constant kernel, dt = {safety} x stable: growth rate {:.4e} 1/s",
            growth_rate(&t, &e)
        );
    }
}
