//! Fracture: the paper's plate with a hole (MODEL.md §5.3).
#![allow(clippy::needless_range_loop)]

use std::path::PathBuf;

fn run(name: &str, sets: &[&str]) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("pdfem-fracture-{name}"));
    let path = "examples/hole_plate.toml";
    let text = std::fs::read_to_string(path).unwrap();
    let case = pdfem::case::apply_overrides(
        &text,
        path,
        &sets.iter().map(|s| s.to_string()).collect::<Vec<_>>(),
    )
    .unwrap();
    pdfem::simulation::run(
        &case,
        &pdfem::simulation::RunOptions {
            out: dir.clone(),
            quiet: true,
            ..Default::default()
        },
    )
    .unwrap();
    dir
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
