//! Fuzzing the case parser and the model builder: mutated case files (lines deleted,
//! duplicated or truncated, keys renamed, values replaced by other types and by
//! extreme numbers, random bytes) must give an error or a model, never a panic.
//!
//! CI runs `CI_INPUTS` inputs from fixed seeds; `cargo test --release --test suite
//! fuzz:: -- --ignored` runs the long campaign whose figures are in docs/reliability.md. Inputs
//! that once panicked are kept in tests/fuzz/ and replayed every time.

use pdfem::case::{build::model_spec, CaseSpec};
use std::panic::{catch_unwind, AssertUnwindSafe};

const CI_INPUTS: u64 = 10_000;

/// xorshift64*: a small, fixed PRNG so that every seed gives the same inputs.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

const VALUES: &[&str] = &[
    "-1",
    "0",
    "1",
    "-0.0",
    "1e300",
    "-1e300",
    "1e-300",
    "nan",
    "inf",
    "-inf",
    "\"x\"",
    "\"\"",
    "[]",
    "[1]",
    "[1, 2, 3]",
    "[[0, 0]]",
    "{}",
    "true",
    "{ type = \"box\", min = [0, 0], max = [0, 0] }",
    "{ type = \"ball\", center = [0], radius = -1 }",
    "3.0",
    "1e-12",
    "999999999",
    "\"3d\"",
    "\"1d\"",
    "\"plane-strain\"",
    "\"constant\"",
    "\"static\"",
    "\"adr\"",
    "\"quasi-static\"",
    "\"velocity\"",
    "\"all\"",
    "\"z\"",
];

fn mutate(text: &str, rng: &mut Rng) -> String {
    let mut lines: Vec<String> = text.lines().map(|l| l.to_string()).collect();
    for _ in 0..1 + rng.below(3) {
        if lines.is_empty() {
            break;
        }
        let k = rng.below(lines.len());
        match rng.below(8) {
            0 => {
                lines.remove(k);
            }
            1 => {
                let l = lines[k].clone();
                lines.insert(k, l);
            }
            2 => {
                // Replace a value.
                if let Some((key, _)) = lines[k].split_once('=') {
                    lines[k] = format!("{key}= {}", VALUES[rng.below(VALUES.len())]);
                }
            }
            3 => {
                // Rename a key.
                if let Some((key, v)) = lines[k].split_once('=') {
                    let mut key: Vec<char> = key.trim().chars().collect();
                    if !key.is_empty() {
                        let i = rng.below(key.len());
                        key[i] = (b'a' + rng.below(26) as u8) as char;
                    }
                    lines[k] = format!("{} ={v}", key.into_iter().collect::<String>());
                }
            }
            4 => {
                let cut = rng.below(lines[k].len() + 1);
                let at = lines[k]
                    .char_indices()
                    .map(|(i, _)| i)
                    .take_while(|&i| i <= cut)
                    .last()
                    .unwrap_or(0);
                lines[k].truncate(at);
            }
            5 => {
                let n = rng.below(lines.len()) + 1;
                lines.truncate(n);
            }
            6 => {
                let sections = [
                    "[fem]\nlayer = 3.0",
                    "[[crack]]\ntype = \"segment\"\na = [0.0, 0.0]\nb = [1.0, 1.0]",
                    "[reference]\ntype = \"uniaxial-tension\"\ntraction = 1e6\naxis = \"y\"",
                    "no_fail = [{ type = \"ball\", center = [0.0, 0.0], radius = 0.01 }]",
                    "[[observer]]\ntype = \"probe\"\nname = \"p\"\npoint = [0.0]",
                ];
                lines.insert(k, sections[rng.below(sections.len())].to_string());
            }
            _ => {
                let b = rng.below(94) as u8 + 33;
                let at = rng.below(lines[k].len() + 1);
                if lines[k].is_char_boundary(at) {
                    lines[k].insert(at, b as char);
                }
            }
        }
    }
    lines.join("\n")
}

/// Parses, checks and (when small enough to be quick) builds; returns a label of the
/// outcome. Panics are caught and returned as `Err`.
fn exercise(text: &str) -> Result<&'static str, String> {
    catch_unwind(AssertUnwindSafe(|| {
        let case = match CaseSpec::from_toml(text, "fuzz.toml") {
            Ok(c) => c,
            Err(_) => return "parse error",
        };
        let spec = match model_spec(&case) {
            Ok(s) => s,
            Err(_) => return "input error",
        };
        // Only build models of up to ~200,000 lattice cells: bigger ones are valid
        // but slow, and their checks were already made by `model_spec`.
        let dim = spec.setting.dim();
        if spec.body.check(dim).is_err() {
            return match pdfem::simulation::check(&case) {
                Ok(_) => "model",
                Err(_) => "model error",
            };
        }
        let cells = spec.body.bounds(dim).map(|(lo, hi)| {
            (0..dim)
                .map(|d| ((hi[d] - lo[d]) / spec.spacing).abs())
                .product::<f64>()
        });
        if !cells.is_some_and(|c| c.is_finite() && c < 2e5) {
            return "too large to build here";
        }
        match pdfem::simulation::check(&case) {
            Ok(_) => "model",
            Err(_) => "model error",
        }
    }))
    .map_err(|p| {
        p.downcast_ref::<String>()
            .cloned()
            .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
            .unwrap_or_default()
    })
}

fn campaign(inputs: u64, seed: u64) -> std::collections::BTreeMap<&'static str, u64> {
    let examples: Vec<String> = [
        "quickstart",
        "plate_tension",
        "plate_tension_pd",
        "dlsp",
        "hole_plate",
    ]
    .iter()
    .map(|n| std::fs::read_to_string(format!("examples/{n}.toml")).unwrap())
    .collect();
    let mut rng = Rng(seed | 1);
    let mut stats = std::collections::BTreeMap::new();
    std::panic::set_hook(Box::new(|_| {}));
    for n in 0..inputs {
        let base = &examples[rng.below(examples.len())];
        let text = mutate(base, &mut rng);
        match exercise(&text) {
            Ok(k) => *stats.entry(k).or_insert(0) += 1,
            Err(msg) => {
                let _ = std::panic::take_hook();
                let path = format!("tests/fuzz/panic-{seed}-{n}.toml");
                let _ = std::fs::write(&path, &text);
                panic!("input {n} (seed {seed}) panicked: {msg}; the input is saved as {path}");
            }
        }
    }
    let _ = std::panic::take_hook();
    stats
}

#[test]
fn mutated_case_files_never_panic() {
    let t = std::time::Instant::now();
    let stats = campaign(CI_INPUTS, 0x5eed_2026);
    println!(
        "{CI_INPUTS} inputs in {:.1} s: {stats:?}",
        t.elapsed().as_secs_f64()
    );
    assert!(
        stats.get("model").copied().unwrap_or(0) > 0,
        "some mutants must still build a model"
    );
    assert!(stats.get("parse error").copied().unwrap_or(0) > 0);
}

#[test]
fn kept_inputs_never_panic() {
    for e in std::fs::read_dir("tests/fuzz").unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|x| x == "toml") {
            let text = std::fs::read_to_string(&p).unwrap();
            assert!(exercise(&text).is_ok(), "{} panics", p.display());
        }
    }
}

#[test]
#[ignore = "long fuzzing campaign (docs/reliability.md)"]
fn long_campaign() {
    let t = std::time::Instant::now();
    let mut total = std::collections::BTreeMap::new();
    for seed in 1..=20u64 {
        for (k, v) in campaign(5000, seed) {
            *total.entry(k).or_insert(0) += v;
        }
    }
    println!(
        "100000 inputs in {:.1} s: {total:?}",
        t.elapsed().as_secs_f64()
    );
}
