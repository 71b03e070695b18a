"""Mode-I onset against LEFM (docs/validation.md, "Onset against LEFM").

A centre-cracked strip (CCT) and a double-edge-cracked strip (DENT), 2b = 36 mm wide
and 72 mm high, PMMA in plane stress (E = 2.94 GPa, G0 = 352.5 J/m^2, so
K_c = sqrt(E G0) = 1.018 MPa m^0.5), pulled apart by displacement grips on the top and
bottom rows in implicit quasi-static steps. The onset load is the top grip's reaction
when the crack runs: its first peak (`first_peak`), which is the overall peak unless an
FEM layer holds the last ligament; the LEFM load is sigma_c = K_c / (Y sqrt(pi a)) over the section 2b h, with
Tada's factors for the infinite strip: CCT
  Y = (1 - 0.025 x^2 + 0.06 x^4) sqrt(sec(pi x / 2)),            x = a/b (0.1 %),
DENT
  Y = (1.122 - 0.561 x - 0.205 x^2 + 0.471 x^3 - 0.190 x^4) / sqrt(1 - x)  (0.5 %).
(A single-edge crack under fixed grips bends the strip, and its factor depends on how
the grips hold it; the double-edge strip is symmetric.)

    python3 scripts/lefm_onset.py [--out out/lefm] [--quick] [--only cct|dent]
    python3 scripts/lefm_onset.py --lps 0.2,0.3 ...   # the state-based LPS at these Poisson ratios

(In plane stress G = K^2/E for any Poisson ratio, and the strips' factors do not depend
on it, so the LEFM load is the same for every nu.)

Prints one markdown row per run: geometry, a/b, kernel, layout, s0 basis, spacing,
m = delta/spacing, nodes, peak reaction, LEFM load, their ratio, solves, wall time.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BIN = Path(os.environ.get("PDFEM_BIN", REPO / "target" / "release" / "pdfem"))
E, G0, H_T = 2.94e9, 352.5, 0.001
B, HALF_H = 0.018, 0.036
KC = math.sqrt(E * G0)
REUSE = False
# Extra `--set`s for every run (`--arrangement perturbed --seed N` adds the point arrangement).
EXTRA_SETS: list[str] = []


def y_factor(geom: str, x: float) -> float:
    if geom == "cct":
        return (1 - 0.025 * x**2 + 0.06 * x**4) * math.sqrt(1 / math.cos(math.pi * x / 2))
    return (1.122 - 0.561 * x - 0.205 * x**2 + 0.471 * x**3 - 0.190 * x**4) / math.sqrt(1 - x)


def first_peak(history: Path, drop: float = 0.9) -> float:
    """The highest reaction before it first falls below `drop` of the highest so far (N).

    The load at which the crack runs. In a coupled layout the crack stops one horizon
    short of the FEM layer (bonds that touch FEM never fail), and the ligament left
    there can then carry more than the onset load: the overall peak is the ligament's.
    Where the crack runs through, the two are the same.
    """
    rows = history.read_text().splitlines()
    col = rows[0].split(",").index("top_fy_N")
    best = 0.0
    for line in rows[1:]:
        f = float(line.split(",")[col])
        if f < drop * best:
            break
        best = max(best, f)
    return best


def run(out: Path, geom: str, x: float, kernel: str, layout: str, basis: str, dx: float, m: float, nu: float | None = None, calibrate: bool = False) -> dict:
    a = x * B
    sc = KC / (y_factor(geom, x) * math.sqrt(math.pi * a))
    f_lefm = sc * 2 * B * H_T
    # Grip displacement at twice the LEFM load's elastic estimate (the peak comes first).
    u = 2.0 * sc / E * HALF_H * (1.5 if x >= 0.5 else 1.2)
    if geom == "cct":
        cracks = f'[{{type="segment", a=[{-a}, 0.0], b=[{a}, 0.0]}}]'
    else:
        cracks = f'[{{type="segment", a=[{-B}, 0.0], b=[{-B + a}, 0.0]}}, {{type="segment", a=[{B - a}, 0.0], b=[{B}, 0.0]}}]'
    sets = [
        f"lattice.spacing={dx}",
        f"lattice.horizon={m}",
        f'model.kernel="{kernel}"',
        f"crack={cracks}",
        f"sets.top.min=[{-B}, {HALF_H - 0.6 * dx}]",
        f"sets.bottom.max=[{B}, {-HALF_H + 0.6 * dx}]",
        f"bc.0.value={u}",
        f"bc.1.value={-u}",
        *([f'material.s0_calibration="{basis}"'] if nu is None else ['model.formulation="lps"', f"material.poisson_ratio={nu}"]),
        # The tables of docs/validation.md were measured with full re-solves in every
        # cascade (the implicit mode's only procedure then); kept so that they reproduce.
        "solver.cascade_patch=0.0",
        "solver.cascade_tolerance=1e-8",
    ]
    if calibrate:
        sets.append("model.calibrate=true")
    sets += EXTRA_SETS
    if layout == "coupled":
        # One horizon thick, so that every PD point has a complete horizon (a thinner
        # layer is refused: docs/case-format.md, [fem]).
        sets.append(f"fem.layer={max(3.0, m)}")
        if geom == "dent":
            sets.append('fem.faces=["y-", "y+"]')
    name = f"{geom}_{x:g}_{kernel}_{layout}_{basis if nu is None else f'lps{nu:g}'}_{dx:g}_{m:g}" + ("_cal" if calibrate else "")
    name += "".join("_" + e.split("=")[1].strip('"') for e in EXTRA_SETS)
    d = out / name
    args = [str(BIN), "run", str(REPO / "scripts" / "lefm" / "cct.toml"), "--quiet", "--overwrite", "--out", str(d)]
    for s in sets:
        args += ["--set", s]
    t0 = time.perf_counter()
    if (d / "summary.json").is_file() and REUSE:
        wall = json.loads((d / "summary.json").read_text())["wall_s"]
    else:
        r = subprocess.run(args, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if r.returncode != 0:
            return {"name": name, "error": r.stderr.strip().splitlines()[-1] if r.stderr else r.returncode}
    s = json.loads((d / "summary.json").read_text())
    peak = s["observers"]["top"]["peak_N"]
    onset = first_peak(d / "history.csv")
    # The load at the first break after the pre-crack (summary.json's onset_N).
    first = s["observers"]["top"].get("onset_N") or float("nan")
    return {
        "name": name, "geom": geom, "x": x, "kernel": kernel, "layout": layout, "basis": basis,
        "dx": dx, "m": m, "nodes": s["nodes"], "peak": peak, "lefm": f_lefm, "ratio": peak / f_lefm, "onset": onset / f_lefm, "first": first / f_lefm,
        "solves": s.get("solves"), "broken": s["broken_bonds"], "wall": wall,
    }


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--out", type=Path, default=REPO / "out" / "lefm")
    p.add_argument("--quick", action="store_true", help="1 and 0.5 mm only")
    p.add_argument("--only", choices=["cct", "dent"])
    p.add_argument("--basis", default="continuum,lattice")
    p.add_argument("--json", type=Path)
    p.add_argument("--m-study", default="cct:0.3", help="geometry:a/b combinations that also run m = 4, 5, 6 at delta = 1.5 mm (\"all\": every one)")
    p.add_argument("--m-only", action="store_true", help="only the m study's runs (m = 4, 5), not the refinement at m = 3")
    p.add_argument("--calibrate", action="store_true", help="model.calibrate = true: the PD points' modulus is E (the FEM layer's), as docs/case-format.md advises for coupled layouts")
    p.add_argument("--reuse", action="store_true", help="read runs already in --out instead of rerunning them")
    p.add_argument("--arrangement", default="regular", help="lattice.arrangement of every run (regular or perturbed)")
    p.add_argument("--seed", type=int, default=1, help="lattice.seed with --arrangement perturbed")
    p.add_argument("--m5", action="store_true", help="also m = 5 in the m study (slow: minutes per coupled run)")
    p.add_argument("--m6", action="store_true", help="also m = 6 in the m study (slower still)")
    p.add_argument("--coarse-at", default="0.5", help="a/b values run at 1 and 0.5 mm only")
    p.add_argument("--lps", default="", help="Poisson ratios: run the state-based LPS at each instead of bond-based PD's s0 bases")
    p.add_argument("--kernels", default="constant,long-range")
    p.add_argument("--layouts", default="pd,coupled")
    a = p.parse_args()
    a.finest = {float(v): 5e-4 for v in a.coarse_at.split(",") if v}
    global REUSE
    REUSE = a.reuse
    if a.arrangement != "regular":
        EXTRA_SETS.extend([f'lattice.arrangement="{a.arrangement}"', f"lattice.seed={a.seed}"])
    spacings = [1e-3, 5e-4] if a.quick else [1e-3, 5e-4, 2.5e-4]
    rows = []
    print("| geometry | a/b | kernel | layout | s0 | Δ (mm) | m | nodes | peak (N) | LEFM (N) | peak/LEFM | onset/LEFM | first break/LEFM | broken | wall (s) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for geom in ["cct", "dent"] if a.only is None else [a.only]:
        for x in [0.3, 0.5]:
            for kernel in a.kernels.split(","):
                for layout in a.layouts.split(","):
                    variants = [(b, None) for b in a.basis.split(",")] if not a.lps else [("continuum", float(v)) for v in a.lps.split(",")]
                    for basis, nu in variants:
                        # Refinement at fixed m = 3, then m = 4, 5 at fixed delta = 1.5 mm.
                        plan = [] if a.m_only else [(dx, 3.0) for dx in spacings if dx >= a.finest.get(x, 0.0)]
                        if a.m_study == "all" or f"{geom}:{x:g}" in a.m_study.split(","):
                            plan += [(1.5e-3 / 4, 4.0)] + ([(1.5e-3 / 5, 5.0)] if a.m5 else []) + ([(1.5e-3 / 6, 6.0)] if a.m6 else [])
                        for dx, m in plan:
                            r = run(a.out, geom, x, kernel, layout, basis, dx, m, nu, a.calibrate)
                            rows.append(r)
                            if "error" in r:
                                print(f"| {r['name']} | error: {r['error']} |")
                            else:
                                label = (basis if nu is None else f"LPS ν = {nu:g}") + (", calibrated" if a.calibrate else "")
                                print(f"| {geom.upper()} | {x:g} | {kernel} | {layout} | {label} | {dx * 1e3:g} | {m:g} | {r['nodes']} | {r['peak']:.1f} | {r['lefm']:.1f} | {r['ratio']:.3f} | {r['onset']:.3f} | {r['first']:.3f} | {r['broken']} | {r['wall']:.1f} |")
                            sys.stdout.flush()
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
