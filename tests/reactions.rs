//! Reactions and strain energy of coupled models (docs/model.md §3, "What a coupled
//! model reports"). The shared-node coupling pulls a PD–FEM bond's PD end only and an
//! element's FEM corners only, so the force a grip feels in its own equations and the
//! force it puts into the body can differ. The reported reaction
//! (`observe::reaction_force`) and strain energy (`observe::owned_energy`) must agree
//! with the exact section force, with the force across a cut, and with each other
//! (the work of the grips) wherever the grip sits.
//!
//! The plate: 40 mm square, Δ = 0.5 mm (80 × 80 nodes), δ = 3Δ, E = 1 GPa, plane
//! stress, top and bottom grips moved by ±1 µm in y (x free, one node pinned in x),
//! static direct solve. Calibrated kernels (`model.calibrate = true`): without the
//! calibration the PD lattice's modulus differs from E (0.918 E long-range, 1.045 E
//! constant at δ = 3Δ), the coupled model then carries the FEM layer's stress and the
//! PD core's different energy density in the same uniform strain, and no single
//! reaction or energy can match both (docs/model.md §3 gives those figures).

use pdfem::case::build::{setup, Setup};
use pdfem::case::CaseSpec;
use pdfem::coupling::Model;
use pdfem::observe::{owned_energy, reaction_force, transmitted_force};
use pdfem::solver::statics::{solve, Method};
use pdfem::solver::State;

const N: f64 = 80.0;
const H: f64 = 0.04 / N;
const U: f64 = 1.0e-6;

/// The plate with `grip_rows` rows gripped at top and bottom, an FEM layer of `layer`
/// spacings on every edge, and `crack` extra TOML (a pre-crack).
fn plate(grip_rows: usize, layer: f64, kernel: &str, crack: &str) -> String {
    plate_with(grip_rows, layer, kernel, crack, "")
}

/// [`plate`] with extra `[model]` and `[material]` lines (`model_extra`, before
/// `[lattice]`; a `[material]` key goes after the table's name with `\n`).
fn plate_with(
    grip_rows: usize,
    layer: f64,
    kernel: &str,
    crack: &str,
    model_extra: &str,
) -> String {
    let l = N * H;
    let b = grip_rows as f64 * H;
    format!(
        r#"
name = "tension"
[model]
setting = "plane-stress"
thickness = 0.001
kernel = "{kernel}"
calibrate = true
{model_extra}
[lattice]
spacing = {H}
horizon = 3.0
[material]
youngs_modulus = 1.0e9
density = 1000.0
[geometry]
body = {{ type = "box", min = [0.0, 0.0], max = [{l}, {l}] }}
[fem]
layer = {layer}
{crack}
[sets]
top = {{ type = "box", min = [0.0, {top}], max = [{l}, {l}] }}
bottom = {{ type = "box", min = [0.0, 0.0], max = [{l}, {b}] }}
pin = {{ type = "box", min = [0.02, 0.0], max = [{pin}, {b}] }}
[[bc]]
set = "top"
axis = "y"
kind = "displacement"
value = {U}
[[bc]]
set = "bottom"
axis = "y"
kind = "displacement"
value = -{U}
[[bc]]
set = "pin"
axis = "x"
kind = "displacement"
value = 0.0
[solver]
type = "static"
method = "direct"
"#,
        top = l - b,
        pin = 0.02 + 0.6 * H,
    )
}

struct Solved {
    model: Model<2>,
    state: State<2>,
    top: Vec<usize>,
    bottom: Vec<usize>,
}

fn solved(text: &str) -> Solved {
    let case = CaseSpec::from_toml(text, "tension.toml").unwrap();
    let Setup {
        model,
        loading,
        sets,
        ..
    } = setup::<2>(&case).unwrap();
    let sol = solve(&model, &loading, Method::Direct, 1e-12).unwrap();
    let mut state = State::at_rest(model.slots());
    state.u = sol.u;
    model.linear_force(&state.u, &mut state.f_int);
    Solved {
        top: sets["top"].clone(),
        bottom: sets["bottom"].clone(),
        model,
        state,
    }
}

impl Solved {
    fn reaction(&self, set: &[usize]) -> f64 {
        reaction_force(&self.model, &self.state, set)[1]
    }

    /// The force the part below y = 20 mm exerts on the part above, each link counted
    /// in its receiving node's own equation.
    fn cut_force(&self) -> f64 {
        let below: Vec<usize> = self
            .model
            .nodes()
            .filter(|&i| self.model.grid.position(i)[1] < 0.02)
            .collect();
        -transmitted_force(&self.model, &self.state.u, &below)[1]
    }

    /// The grips' work in the linear loading from rest: ½ Σ R·u.
    fn work(&self) -> f64 {
        0.5 * (self.reaction(&self.top) * U - self.reaction(&self.bottom) * U)
    }

    /// −Σ f_int over the set: what the grip feels in its own equations.
    fn own_equations(&self, set: &[usize]) -> f64 {
        -set.iter().map(|&i| self.state.f_int[1][i]).sum::<f64>()
    }
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs()
}

#[test]
fn uniform_tension_reaction_matches_the_section_force_and_the_work_wherever_the_grip_sits() {
    for kernel in ["long-range", "constant"] {
        for (rows, label) in [(1, "outer FEM row"), (3, "whole FEM layer")] {
            let s = solved(&plate(rows, 3.0, kernel, ""));
            // Exact: uniform uniaxial stress between the innermost gripped rows, over
            // the FEM section (the layer's elements span N − 1 spacings).
            let free = (N - 2.0 * rows as f64 + 1.0) * H;
            let exact = 1.0e9 * 2.0 * U / free * (N - 1.0) * H * 0.001;
            let (rt, rb) = (s.reaction(&s.top), s.reaction(&s.bottom));
            println!(
                "{kernel} {label}: reaction {rt:.5} N (own equations {:.5}), exact {exact:.5}, cut {:.5}, energy {:.5e} J, work {:.5e} J",
                s.own_equations(&s.top),
                s.cut_force(),
                owned_energy(&s.model, &s.state.u),
                s.work()
            );
            assert!(rel(-rb, rt) < 1e-9, "{kernel} {label}: {rt} vs {rb}");
            assert!(
                rel(rt, exact) < 5e-3,
                "{kernel} {label}: {rt} vs exact {exact}"
            );
            assert!(
                rel(s.cut_force(), rt) < 5e-3,
                "{kernel} {label}: cut {}",
                s.cut_force()
            );
            let e = owned_energy(&s.model, &s.state.u);
            assert!(
                rel(e, s.work()) < 5e-3,
                "{kernel} {label}: energy {e} vs work {}",
                s.work()
            );
            if rows == 3 {
                // What the grip feels in its own equations is the interface elements'
                // pull, 28–48 % above the load that enters the body: not the reaction.
                assert!(s.own_equations(&s.top) > 1.2 * exact);
            }
        }
        // Pure PD, gripped on PD points: every link is seen alike from both ends, so
        // reaction, cut force and work agree up to the bonds' geometric nonlinearity
        // (the cut and the energy take the exact stretch of a field solved linearly:
        // relative differences of the order of the strain, 5e-5). The values carry the
        // PD surface effect, which is not the point here.
        let s = solved(&plate(1, 0.0, kernel, ""));
        let r = s.reaction(&s.top);
        assert!(rel(r, s.own_equations(&s.top)) < 1e-9);
        assert!(
            rel(s.cut_force(), r) < 1e-4,
            "pure PD cut {} vs {r}",
            s.cut_force()
        );
        assert!(rel(owned_energy(&s.model, &s.state.u), s.work()) < 1e-4);
    }
}

/// With a central pre-crack the field is no longer uniform, but the reaction is still
/// the work conjugate of the grip displacement (linear: R = dW/du = 2E/u for the pair
/// of grips moving ±u) and the force across the crack's plane.
#[test]
fn cracked_plate_reaction_is_the_work_conjugate_of_the_grip_displacement() {
    let crack = "[[crack]]\ntype = \"segment\"\na = [0.015, 0.02]\nb = [0.025, 0.02]";
    for kernel in ["long-range", "constant"] {
        for rows in [1, 3] {
            let s = solved(&plate(rows, 3.0, kernel, crack));
            let r = s.reaction(&s.top);
            let e = owned_energy(&s.model, &s.state.u);
            let conjugate = 2.0 * e / (2.0 * U);
            println!("{kernel} {rows} rows, cracked: reaction {r:.5} N, 2E/Δu {conjugate:.5} N, cut {:.5} N", s.cut_force());
            assert!(
                rel(r, conjugate) < 5e-3,
                "{kernel} {rows}: {r} vs {conjugate}"
            );
            assert!(
                rel(s.cut_force(), r) < 5e-3,
                "{kernel} {rows}: cut {}",
                s.cut_force()
            );
            // The crack softens the plate: less than the uncracked reaction.
            let whole = solved(&plate(rows, 3.0, kernel, ""));
            assert!(r < whole.reaction(&whole.top));
        }
    }
}

/// The same checks for the state-based LPS at ν = 0.3: a PD point's force is the sum of
/// its bonds' LPS forces (pair and dilatation terms), so the transmitted force, the
/// work and the strain energy (pair and dilatation energies) keep agreeing.
#[test]
fn lps_reaction_matches_the_section_force_and_the_work_wherever_the_grip_sits() {
    for kernel in ["long-range", "constant"] {
        for (rows, label) in [(1, "outer FEM row"), (3, "whole FEM layer")] {
            let s = solved(
                &plate_with(rows, 3.0, kernel, "", "formulation = \"lps\"")
                    .replace("[material]\n", "[material]\npoisson_ratio = 0.3\n"),
            );
            assert!(s.model.lps.is_some());
            let free = (N - 2.0 * rows as f64 + 1.0) * H;
            let exact = 1.0e9 * 2.0 * U / free * (N - 1.0) * H * 0.001;
            let rt = s.reaction(&s.top);
            let e = owned_energy(&s.model, &s.state.u);
            println!(
                "LPS {kernel} {label}: reaction {rt:.5} N, exact {exact:.5}, cut {:.5}, energy {e:.5e} J, work {:.5e} J",
                s.cut_force(),
                s.work()
            );
            // The outer-row grip is exact (measured to 1e-6). A grip over the whole
            // layer holds three rows at one u_y, and the field next to it is not the
            // uniform one `exact` assumes; the LPS, whose PD points also read the
            // grip's FEM dilatations, departs further there than bond-based PD:
            // measured −0.25 % (long-range) and −0.67 % (constant), against −0.04 % and
            // −0.41 %. The bound is 1 %; cut force and energy stay within 0.5 %.
            let tol = if rows == 1 { 1e-5 } else { 1e-2 };
            assert!(
                rel(rt, exact) < tol,
                "{kernel} {label}: {rt} vs exact {exact}"
            );
            assert!(
                rel(s.cut_force(), rt) < 5e-3,
                "{kernel} {label}: cut {}",
                s.cut_force()
            );
            assert!(
                rel(e, s.work()) < 5e-3,
                "{kernel} {label}: energy {e} vs work {}",
                s.work()
            );
        }
    }
}
