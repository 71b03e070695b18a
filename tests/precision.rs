//! `model.precision = "f32"`: the single-precision bond loop of explicit dynamics
//! (pd::force::single) against the f64 one, in every compiled form, on any thread
//! count, and where it is refused.

use crate::common::example_with as example;
use pdfem::case::build::setup;
use std::path::{Path, PathBuf};
use std::process::Command;

fn pdfem() -> Command {
    Command::new(env!("CARGO_BIN_EXE_pdfem"))
}

fn fresh(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("pdfem_precision_{tag}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn run(case: &str, out: &Path, sets: &[&str], threads: &str) {
    let mut c = pdfem();
    c.args([
        "run",
        case,
        "--out",
        out.to_str().unwrap(),
        "--quiet",
        "--threads",
        threads,
    ]);
    for s in sets {
        c.args(["--set", s]);
    }
    crate::common::assert_succeeded(&c.output().unwrap(), case);
}

/// A CSV file as its header and rows of numbers.
fn table(path: &Path) -> (Vec<String>, Vec<Vec<f64>>) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let head: Vec<String> = lines
        .next()
        .unwrap()
        .split(',')
        .map(str::to_string)
        .collect();
    let rows = lines
        .map(|l| {
            l.split(',')
                .map(|x| x.parse::<f64>().unwrap_or(f64::NAN))
                .collect()
        })
        .collect();
    (head, rows)
}

/// The f32 run's history against the f64 run's: every energy within `tol` of its
/// column's peak, every reaction component within `tol` of the peak magnitude of its
/// observer's force, the same broken-bond count at every row, and the same damage at
/// every node at the end. Returns the worst relative difference.
fn histories_agree(a: &Path, b: &Path, tol: f64) -> f64 {
    let (head, x) = table(&a.join("history.csv"));
    let (head_b, y) = table(&b.join("history.csv"));
    assert_eq!(head, head_b);
    assert_eq!(x.len(), y.len(), "the runs wrote other rows");
    let mut worst = 0.0f64;
    for (k, name) in head.iter().enumerate() {
        let peak = if name.ends_with("_J") && name != "energy_error" {
            x.iter().map(|r| r[k].abs()).fold(0.0, f64::max)
        } else if let Some(obs) = name.strip_suffix("_N") {
            let obs = &obs[..obs.rfind('_').unwrap()];
            let comps: Vec<usize> = (0..head.len())
                .filter(|&j| head[j].ends_with("_N") && head[j].starts_with(&format!("{obs}_")))
                .collect();
            x.iter()
                .map(|r| comps.iter().map(|&j| r[j] * r[j]).sum::<f64>().sqrt())
                .fold(0.0, f64::max)
        } else {
            if name == "broken_bonds" {
                for (r, s) in x.iter().zip(&y) {
                    assert_eq!(r[k], s[k], "broken bonds at step {}", r[0]);
                }
            }
            continue;
        };
        if peak == 0.0 {
            assert!(y.iter().all(|s| s[k] == 0.0), "{name} moves in f32 only");
            continue;
        }
        let d = x
            .iter()
            .zip(&y)
            .map(|(r, s)| (r[k] - s[k]).abs())
            .fold(0.0, f64::max);
        println!("{name}: {:.2e} of its peak", d / peak);
        assert!(
            d <= tol * peak,
            "{name}: {:.2e} of its peak {peak:e}",
            d / peak
        );
        worst = worst.max(d / peak);
    }
    let (fh, fa) = table(&a.join("final.csv"));
    let (_, fb) = table(&b.join("final.csv"));
    let k = fh.iter().position(|h| h == "damage").unwrap();
    let other = fa.iter().zip(&fb).filter(|(r, s)| r[k] != s[k]).count();
    assert_eq!(other, 0, "{other} nodes end with another damage");
    worst
}

/// The quickstart (a 2D plate with a pre-crack pulled apart, the crack runs) in f32:
/// its energy and reaction histories within 1e-5 of their peaks of the f64 run's
/// (measured 4.9e-6: the bonds' stretch has the relative precision of f32, 2e-7, and
/// the errors of many bonds add up in a reaction), the same bonds broken at every
/// output step and the same damage at every node; and the same bits on one thread and
/// on two.
#[test]
fn quickstart_in_f32_follows_f64_and_is_the_same_bits_on_any_thread_count() {
    let case = "examples/quickstart.toml";
    let (a, b, c) = (fresh("qs64"), fresh("qs32"), fresh("qs32_1"));
    run(case, &a, &[], "2");
    run(case, &b, &["model.precision=\"f32\""], "2");
    run(case, &c, &["model.precision=\"f32\""], "1");
    histories_agree(&a, &b, 1e-5);
    crate::common::same_tables(&b, &c);
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(b.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["precision"], "f32");
    for d in [a, b, c] {
        let _ = std::fs::remove_dir_all(d);
    }
}

/// `case` run in f64 and in f32 (2 threads): [`histories_agree`] within 1e-5.
fn f32_follows_f64(case: &str, tag: &str) {
    let (a, b) = (fresh(&format!("{tag}64")), fresh(&format!("{tag}32")));
    run(case, &a, &[], "2");
    run(case, &b, &["model.precision=\"f32\""], "2");
    histories_agree(&a, &b, 1e-5);
    for d in [a, b] {
        let _ = std::fs::remove_dir_all(d);
    }
}

/// The 3D notched bar, coupled to FEM at its grips, in f32: as the quickstart.
#[test]
fn notched_bar_in_f32_follows_f64() {
    f32_follows_f64("examples/notched_bar_3d.toml", "nb");
}

/// The glass branching example (64,000 points, a crack that branches twice) in f32:
/// as the quickstart. 20 s: run by `cargo test --release -- --ignored`.
#[test]
#[ignore]
fn glass_branching_in_f32_follows_f64() {
    f32_follows_f64("examples/glass_branching.toml", "gb");
}

/// Forces of a random displacement field in f32, in every compiled form this CPU has:
/// the same bits and the same broken bonds; against f64, within a few ulps of f32 of
/// the bond forces that meet at a point (the small field) and, with bonds breaking
/// (the large one), the same bonds broken.
fn forces_in_every_compiled_form<const D: usize>(path: &str) {
    let su = setup::<D>(&example(path, &["model.precision=\"f32\""])).unwrap();
    let slots = su.model.slots();
    let pd: Vec<usize> = su
        .model
        .nodes()
        .filter(|&i| su.model.kind[i] == pdfem::lattice::NodeKind::Pd)
        .collect();
    let mut state = 0x2545_f491_4f6c_dd1du64;
    for amplitude in [1e-4, 3e-2] {
        let u = crate::common::random_field(&su.model, amplitude, &mut state);
        let what = format!("{D}D amplitude {amplitude}");
        let (f32f, words32, broken32) = crate::common::forces_in_every_form(&su.model, &u, &what);
        let mut m = su.model.clone();
        m.bonds
            .set_precision(pdfem::pd::force::Precision::F64)
            .unwrap();
        let mut f: [Vec<f64>; D] = std::array::from_fn(|_| vec![0.0; slots]);
        let broken = m.internal_force_on(&u, &mut f, None);
        if amplitude > 1e-3 {
            assert!(broken > 0, "the large field must break bonds");
            assert_eq!(broken32, broken, "f32 broke other bonds");
            assert!(words32 == m.bonds.state.words, "f32 broke other bonds");
        } else {
            assert_eq!((broken32, broken), (0, 0));
            // Each bond force is within a few ulps of f32 (its stretch's relative
            // error, force/single.rs), and a point's sum of them in f32 adds a few ulps
            // of its partial sums: 16 ulps of the largest force bounds that with room
            // (measured: 2.5 ulps in 2D, 2.7 in 3D).
            let fmax = pd
                .iter()
                .map(|&i| (0..D).map(|d| f[d][i] * f[d][i]).sum::<f64>().sqrt())
                .fold(0.0, f64::max);
            let worst = pd
                .iter()
                .map(|&i| {
                    (0..D)
                        .map(|d| (f[d][i] - f32f[d][i]).abs())
                        .fold(0.0, f64::max)
                })
                .fold(0.0, f64::max);
            println!(
                "{D}D: worst force error {:.2e} of the largest force",
                worst / fmax
            );
            assert!(
                worst <= 16.0 * f32::EPSILON as f64 * fmax,
                "f32 forces off by {:.2e} of the largest",
                worst / fmax
            );
        }
    }
}

#[test]
fn f32_forces_are_the_same_bits_in_every_compiled_form_in_2d() {
    forces_in_every_compiled_form::<2>("examples/quickstart.toml");
}

#[test]
fn f32_forces_are_the_same_bits_in_every_compiled_form_in_3d() {
    forces_in_every_compiled_form::<3>("examples/notched_bar_3d.toml");
}

/// What f32 does not run is an error naming `model.precision` (or, for `pdfem bench`,
/// `--precision`), never an f64 run that claims to be f32.
#[test]
fn f32_is_refused_where_it_does_not_run() {
    let f32 = "model.precision=\"f32\"";
    for (path, more, says) in [
        ("examples/plate_tension.toml", &[][..], "explicit"),
        ("examples/hole_plate_implicit.toml", &[][..], "explicit"),
        (
            "examples/quickstart.toml",
            &["model.formulation=\"lps\"", "material.poisson_ratio=0.3"][..],
            "bond-based",
        ),
        (
            "examples/quickstart.toml",
            &["lattice.arrangement=\"perturbed\""][..],
            "regular lattice",
        ),
        (
            "examples/quickstart.toml",
            &["model.symmetric_sums=true"][..],
            "paired",
        ),
    ] {
        let sets: Vec<&str> = std::iter::once(f32).chain(more.iter().copied()).collect();
        let e = setup::<2>(&example(path, &sets))
            .err()
            .unwrap_or_else(|| panic!("{path} {more:?} ran"));
        let text = e.to_string();
        assert!(
            text.contains("model.precision") && text.contains(says),
            "{path} {more:?}: {text}"
        );
    }
    let text = std::fs::read_to_string("examples/quickstart.toml").unwrap();
    let e = pdfem::case::apply_overrides(
        &text,
        "examples/quickstart.toml",
        &["model.precision=\"f16\"".to_string()],
    );
    assert!(e.err().is_some_and(|e| e.to_string().contains("precision")));
    let out = pdfem()
        .args([
            "bench",
            "--points",
            "2500",
            "--steps",
            "2",
            "--precision",
            "f32",
            "--formulation",
            "lps",
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--precision"));
}
