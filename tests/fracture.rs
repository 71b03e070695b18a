//! Fracture: the paper's plate with a hole (docs/model.md §5.3).
#![allow(clippy::needless_range_loop)]

use std::path::PathBuf;

fn run(name: &str, sets: &[&str]) -> PathBuf {
    run_example("examples/hole_plate.toml", name, sets)
}

fn run_example(path: &str, name: &str, sets: &[&str]) -> PathBuf {
    run_summary(path, name, sets).0
}

/// Runs an example with overrides; returns its output folder and summary.
fn run_summary(path: &str, name: &str, sets: &[&str]) -> (PathBuf, pdfem::simulation::Summary) {
    let dir = std::env::temp_dir().join(format!("pdfem-fracture-{name}"));
    let _ = std::fs::remove_dir_all(&dir);
    let text = std::fs::read_to_string(path).unwrap();
    let case = pdfem::case::apply_overrides(
        &text,
        path,
        &sets.iter().map(|s| s.to_string()).collect::<Vec<_>>(),
    )
    .unwrap();
    let summary = pdfem::simulation::run(
        &case,
        &pdfem::simulation::RunOptions {
            out: dir.clone(),
            quiet: true,
            ..Default::default()
        },
    )
    .unwrap();
    (dir, summary.summary)
}

/// (x, y, damage) of every node from final.csv.
fn damage(dir: &std::path::Path) -> Vec<(f64, f64, f64)> {
    let text = std::fs::read_to_string(dir.join("final.csv")).unwrap();
    text.lines()
        .skip(1)
        .map(|l| {
            let c: Vec<&str> = l.split(',').collect();
            (
                c[1].parse().unwrap(),
                c[2].parse().unwrap(),
                c[c.len() - 1].parse().unwrap(),
            )
        })
        .collect()
}

#[test]
fn hole_plate_cracks_start_at_the_hole_and_run_horizontally() {
    let dx = 5e-4;
    for (name, sets) in [
        ("all-edges", vec![]),
        ("loaded-edges", vec!["fem.faces=[\"y-\", \"y+\"]"]),
    ] {
        let dir = run(name, &sets);
        let pts = damage(&dir);
        let cracked: Vec<_> = pts.iter().filter(|p| p.2 >= 0.4).collect();
        assert!(cracked.len() > 50, "{name}: the plate must crack");
        // Every damaged point (φ ≥ 0.1: a tenth of its family broken) within 3Δ of the
        // horizontal line through the centre. Single broken bonds (φ ≈ 0.04) reach
        // 4.5Δ where the cracks end against the unbreakable band by the FEM layer.
        for p in pts.iter().filter(|p| p.2 >= 0.1) {
            assert!(
                p.1.abs() <= 3.0 * dx + 1e-12,
                "{name}: damage at ({}, {})",
                p.0,
                p.1
            );
        }
        // Cracks on both sides of the hole, reaching out from its edge (r = 5 mm).
        let left = cracked
            .iter()
            .filter(|p| p.0 < 0.0)
            .map(|p| p.0)
            .fold(f64::INFINITY, f64::min);
        let right = cracked
            .iter()
            .filter(|p| p.0 > 0.0)
            .map(|p| p.0)
            .fold(f64::NEG_INFINITY, f64::max);
        let near_hole = |s: f64| {
            cracked
                .iter()
                .any(|p| p.0 * s > 0.0 && (p.0.abs() - 0.005).abs() < 2.0 * dx)
        };
        assert!(
            near_hole(-1.0) && near_hole(1.0),
            "{name}: cracks must start at the hole"
        );
        println!("{name}: cracks from x = {left:.4} m to {right:.4} m");
        if name == "loaded-edges" {
            // No FEM layer on the free edges: the cracks reach them.
            assert!(left < -0.024 && right > 0.024);
        } else {
            // The FEM layer (3Δ) and the unbreakable bonds next to it stop them.
            assert!(left > -0.025 + 3.0 * dx && right < 0.025 - 3.0 * dx);
        }
    }
}

/// (top displacement, reaction, broken bonds) per history row.
fn load_history(dir: &std::path::Path) -> Vec<(f64, f64, f64)> {
    let text = std::fs::read_to_string(dir.join("history.csv")).unwrap();
    let mut lines = text.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| head.iter().position(|h| *h == name).unwrap();
    let (cu, cf, cb) = (col("top_uy_m"), col("top_fy_N"), col("broken_bonds"));
    lines
        .map(|l| {
            let c: Vec<f64> = l.split(',').map(|x| x.parse().unwrap()).collect();
            (c[cu], c[cf], c[cb])
        })
        .collect()
}

/// The hole plate loaded in equilibrium steps (examples/hole_plate_stepped.toml,
/// coarser here: 40 steps of 6 µm, 1 kN of force each, 3 % of the peak): linear up to
/// the first break, the peak within 15 % of the paper's 33.1 kN (the elastic estimate,
/// Kirsch's hole-edge strain reaching s0, is 34 kN), then a drop once the cracks run,
/// to the FEM ligaments' share with the layer on all edges, to nothing with it on the
/// loaded edges only.
#[test]
fn hole_plate_in_equilibrium_steps_peaks_at_the_papers_force() {
    for (name, sets, end_below) in [
        ("stepped-all-edges", vec![], 0.4),
        (
            "stepped-loaded-edges",
            vec!["fem.faces=[\"y-\", \"y+\"]"],
            0.01,
        ),
    ] {
        let mut sets = sets;
        sets.extend([
            "solver.load_steps=40",
            "bc.0.value=2.4e-4",
            "bc.1.value=-2.4e-4",
        ]);
        let dir = run_example("examples/hole_plate_stepped.toml", name, &sets);
        let h = load_history(&dir);
        let (ip, peak) = h
            .iter()
            .enumerate()
            .map(|(i, r)| (i, r.1))
            .fold((0, 0.0), |a, b| if b.1 > a.1 { b } else { a });
        let first_break = h
            .iter()
            .position(|r| r.2 > 0.0)
            .expect("the plate must crack");
        // Linear before the first break: the secant stiffness is the same at a quarter
        // and at the peak load.
        let k_quarter = h[ip / 4].1 / h[ip / 4].0;
        let k_peak = h[ip].1 / h[ip].0;
        let end = h.last().unwrap().1;
        println!(
            "{name}: peak {:.2} kN at {:.3e} m (paper 33.1 kN), first break in step {}, end {:.2} kN",
            peak / 1e3,
            h[ip].0,
            first_break + 1,
            end / 1e3
        );
        assert!((peak / 33.1e3 - 1.0).abs() <= 0.15, "{name}: peak {peak}");
        assert_eq!(
            first_break,
            ip + 1,
            "{name}: the peak is the last load before a break"
        );
        assert!(
            (k_peak / k_quarter - 1.0).abs() < 1e-3,
            "{name}: not linear before the peak"
        );
        assert!(
            end < end_below * peak,
            "{name}: the force must drop, to {end}"
        );
        // The cracks run horizontally: every damaged point within 3Δ of y = 0.
        assert!(damage(&dir)
            .iter()
            .filter(|p| p.2 >= 0.1)
            .all(|p| p.1.abs() <= 1.5e-3 + 1e-12));
    }
}

/// Runs the DLSP example at crack angle `alpha` (deg) and returns its crack summary:
/// (initiation angle at each tip in degrees, point-symmetry distance in m).
fn dlsp(alpha: f64) -> (Vec<f64>, f64) {
    let path = "examples/dlsp.toml";
    let (_, json) = run_summary(
        path,
        &format!("dlsp-{alpha}"),
        &[&format!("crack.0.angle_deg={alpha}")],
    );
    let crack = json.crack.expect("a crack summary");
    let angles = crack
        .tips
        .iter()
        .map(|t| t.initiation_angle_deg.expect("an angle at every tip"))
        .collect();
    let sym = crack.symmetry_max_distance_m.expect("a symmetry figure");
    (angles, sym)
}

/// The DLSP (docs/model.md §5.2) at α = 0° and 45°, the full example (Δ = 1 mm): mode I
/// grows straight along the pre-crack (|angle| ≤ 5°), the mixed mode kinks by about the
/// paper's 54° (MTS for the infinite-plate mode mix: 53.1°; within 10°), and both
/// paths are point-symmetric about the plate centre to within a lattice spacing (the
/// computation is symmetric to the bit, so the distance is round-off).
#[test]
fn dlsp_cracks_are_point_symmetric_straight_in_mode_one_and_kinked_in_mixed_mode() {
    let dx = 1e-3;
    let (a0, s0) = dlsp(0.0);
    println!("α = 0°: angles {a0:?}, symmetry {s0:e} m");
    assert_eq!(a0.len(), 2);
    assert!(a0.iter().all(|a| a.abs() <= 5.0), "α = 0°: {a0:?}");
    assert!(s0 <= dx, "α = 0°: paths differ by {s0} m");
    let (a45, s45) = dlsp(45.0);
    println!("α = 45°: angles {a45:?}, symmetry {s45:e} m");
    assert!(
        a45.iter().all(|a| (a.abs() - 54.0).abs() <= 10.0),
        "α = 45°: {a45:?}"
    );
    assert!(s45 <= dx, "α = 45°: paths differ by {s45} m");
}

/// The whole α sweep of docs/validation.md (about a minute): the kink angle grows
/// monotonically with α, and every case is point-symmetric.
#[test]
#[ignore = "validation run, about 60 s: cargo test --release -- --ignored"]
fn dlsp_kink_angle_grows_monotonically_with_alpha() {
    let mut last = -1.0;
    for alpha in [0.0, 15.0, 30.0, 45.0, 62.5] {
        let (a, sym) = dlsp(alpha);
        let kink = a.iter().map(|x| x.abs()).fold(0.0, f64::max);
        println!("α = {alpha}°: angles {a:?}, symmetry {sym:e} m");
        assert!(kink > last, "α = {alpha}°: {kink} after {last}");
        assert!(sym <= 1e-3);
        last = kink;
    }
}

/// Dynamic branching (examples/glass_branching.toml, Ha & Bobaru 2010): the crack from
/// the notch tip runs straight along the centre line, splits in two in the right half
/// of the plate, and runs below the Rayleigh speed.
#[test]
fn glass_plate_crack_branches_below_the_rayleigh_speed() {
    let (dir, s) = run_summary("examples/glass_branching.toml", "glass", &[]);
    let c = s.crack.expect("a crack summary");
    assert!(c.branched, "the crack must branch");
    let tip = &c.tips[0];
    assert_eq!(tip.origin_m, vec![0.05, 0.02]);
    let b = tip
        .branch_point_m
        .clone()
        .expect("a branch point at the notch tip's crack");
    // On the centre line, past the notch tip by more than 2δ and before the far edge.
    assert!(
        (b[1] - 0.02).abs() <= 2.5e-4,
        "branch point off the centre line: {b:?}"
    );
    assert!(b[0] > 0.052 && b[0] < 0.09, "branch point at x = {}", b[0]);
    let v = c
        .max_tip_speed_m_s
        .expect("explicit runs measure the tip speed");
    let c_r = c.rayleigh_speed_m_s.unwrap();
    assert!(
        v > 0.3 * c_r && v < c_r,
        "tip speed {v} m/s against c_R = {c_r} m/s"
    );
    // The history carries the speed, and its largest value is the summary's.
    let text = std::fs::read_to_string(dir.join("history.csv")).unwrap();
    let head: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    let k = head
        .iter()
        .position(|h| *h == "tip0_speed_m_s")
        .expect("a speed column");
    let max = text
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(k).unwrap().parse::<f64>().unwrap())
        .fold(0.0, f64::max);
    assert_eq!(max, v);
    assert!(dir.join("tip_speed.png").is_file());
    // Symmetric about the centre line: the two branches mirror each other.
    let d = damage(&dir);
    let cracked: Vec<(f64, f64)> = d
        .iter()
        .filter(|p| p.2 >= 0.4 && p.0 > 0.05)
        .map(|p| (p.0, p.1))
        .collect();
    let mirrored = cracked
        .iter()
        .filter(|p| {
            cracked
                .iter()
                .any(|q| (q.0 - p.0).abs() < 1e-9 && (q.1 - (0.04 - p.1)).abs() < 3e-4)
        })
        .count();
    assert!(
        mirrored as f64 >= 0.95 * cracked.len() as f64,
        "{mirrored} of {} cracked points have a mirror image",
        cracked.len()
    );
}

#[test]
fn a_tip_s_speed_falls_once_its_crack_has_stopped() {
    // The quickstart's central crack runs to the plate's edges in about 30 µs and then
    // stands; its tips' speeds must fall from then on (they once held their last value
    // as a flat line to the end of the run) and the summary's largest speed is the
    // running crack's.
    let (dir, s) = run_summary(
        "examples/quickstart.toml",
        "tip-speed",
        &["solver.end_time=1.2e-3"],
    );
    let text = std::fs::read_to_string(dir.join("history.csv")).unwrap();
    let head: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    let rows: Vec<Vec<f64>> = text
        .lines()
        .skip(1)
        .map(|l| {
            l.split(',')
                .map(|v| v.parse().unwrap_or(f64::NAN))
                .collect()
        })
        .collect();
    let col = |n: &str| head.iter().position(|h| *h == n).unwrap();
    for k in 0..2 {
        let (x, v) = (
            col(&format!("tip{k}_x_m")),
            col(&format!("tip{k}_speed_m_s")),
        );
        let last_x = rows.last().unwrap()[x];
        let stopped = rows.iter().position(|r| r[x] == last_x).unwrap();
        assert!(
            stopped < rows.len() / 2,
            "tip {k} still growing at row {stopped}"
        );
        let after: Vec<f64> = rows[stopped + 1..].iter().map(|r| r[v]).collect();
        assert!(
            after.windows(2).all(|w| w[1] <= w[0]),
            "tip {k}: speed rose after the arrest"
        );
        let top = rows.iter().map(|r| r[v]).fold(0.0, f64::max);
        assert!(
            *after.last().unwrap() < 0.05 * top,
            "tip {k}: {} of {top}",
            after.last().unwrap()
        );
        let reported = s.crack.as_ref().unwrap().tips[k].max_speed_m_s.unwrap();
        assert_eq!(reported, top);
    }
}
