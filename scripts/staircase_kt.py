#!/usr/bin/env python3
"""The stress concentration at a hole on the lattice, whose curved edge is a staircase
of cells, beside the mesh's (examples/hole_strip_mesh.toml, docs/validation.md).

    python3 scripts/staircase_kt.py [BIN]

The strip of examples/hole_strip_coupled.toml (W = 50 mm, d/W = 0.2, length 4W, 100 MPa
on both ends, nothing held: a free body) as a lattice case at spacings R/5, R/10 and
R/20: FEM everywhere (fem.regions = the body), and PD in a 3 mm ring around the hole
with FEM beyond. K_t on the gross section is E times the hoop strain at the top of the
hole, measured as on the mesh: the x-stretch between the two nodes that straddle x = 0
in the lowest row above the hole (on a free edge sigma_tt = E eps_tt in plane stress).
Prints one row per model; Howland (1930) gives 3.14, the refined mesh 3.153.
"""
import csv
import subprocess
import sys
import tempfile
from pathlib import Path

BIN = sys.argv[1] if len(sys.argv) > 1 else "target/release/pdfem"
W, R, L, E, P = 0.05, 0.005, 0.2, 200.0e9, 100.0e6


def case(dx: float, ring: float | None) -> str:
    box = f'{{ type = "box", min = [{-L / 2}, {-W / 2}], max = [{L / 2}, {W / 2}] }}'
    if ring is None:
        regions = f"regions = [{box}]"
    else:
        regions = (
            f'regions = [{{ type = "difference", base = {box}, '
            f'minus = [{{ type = "ball", center = [0.0, 0.0], radius = {R + ring} }}] }}]'
        )
    return f"""name = "staircase"
[model]
setting = "plane-stress"
thickness = 0.001
kernel = "long-range"
[lattice]
spacing = {dx}
horizon = 3.0
[material]
youngs_modulus = {E}
poisson_ratio = 0.3333333333333333
density = 7850.0
[geometry]
body = {box}
holes = [{{ type = "ball", center = [0.0, 0.0], radius = {R} }}]
[fem]
layer = 0.0
{regions}
[sets]
left = {{ type = "box", min = [{-L / 2}, {-W / 2}], max = [{-L / 2 + dx}, {W / 2}] }}
right = {{ type = "box", min = [{L / 2 - dx}, {-W / 2}], max = [{L / 2}, {W / 2}] }}
[[load]]
set = "left"
traction = [{-P}, 0.0]
[[load]]
set = "right"
traction = [{P}, 0.0]
[solver]
type = "static"
"""


def kt(dx: float, ring: float | None, work: Path) -> tuple[float, int]:
    name = f"{'fem' if ring is None else 'pd'}-{dx:.6f}"
    (work / f"{name}.toml").write_text(case(dx, ring))
    out = work / name
    subprocess.run([BIN, "run", str(work / f"{name}.toml"), "--out", str(out), "--quiet"],
                   check=True, stdout=subprocess.DEVNULL)
    rows = list(csv.DictReader(open(out / "final.csv")))
    top = [r for r in rows if abs(float(r["x_m"])) < dx and float(r["y_m"]) > 0]
    y0 = min(float(r["y_m"]) for r in top)
    pair = sorted((r for r in top if float(r["y_m"]) == y0), key=lambda r: float(r["x_m"]))
    a, b = pair[0], pair[-1]
    strain = (float(b["ux_m"]) - float(a["ux_m"])) / (float(b["x_m"]) - float(a["x_m"]))
    return E * strain / P, len(rows)


def main() -> None:
    print("| model | spacing | nodes | K_t | against 3.153 (the mesh) |")
    print("|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as d:
        for ring, label in [(None, "lattice, FEM only"), (0.003, "lattice, PD ring of 3 mm")]:
            for div in (5, 10, 20):
                dx = R / div
                k, n = kt(dx, ring, Path(d))
                print(f"| {label} | R/{div} | {n:,} | {k:.3f} | {100 * (k / 3.153 - 1):+.1f} % |")


if __name__ == "__main__":
    main()
