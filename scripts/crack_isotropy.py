"""Does the crack path depend on how the specimen sits on the lattice?
(docs/validation.md, "Crack paths on perturbed points".)

The quickstart's PMMA plate (50 mm square, a central crack 10 mm long, the two
grip edges pulled apart by 0.5 m/s in explicit dynamics) turned as a whole by phi
against the lattice, its crack at beta from the plate's own load-normal axis. For each
(arrangement, phi, beta, seed) the script writes a case, runs it, and reads the cracked
points (damage >= 0.35) from final.csv in the crack's own frame, both tips folded onto
one by the plate's point symmetry:

- the kink: the direction of the cracked points 2 to 10 spacings ahead of each tip
  (measured along the pre-crack's line),
  relative to the pre-crack (MTS: theta = 2 atan((1 - sqrt(1 + 8 tan^2 b)) / (4 tan b)));
- for beta = 0 (pure mode I, which must run straight): the mean direction of the path
  2 to 22 spacings beyond each tip, and its largest lateral offset there (spacings).

    python3 scripts/crack_isotropy.py [--phis 0,22.5,45] [--betas 0,30] [--seeds 1,2,3]
        [--arrangements regular,perturbed] [--perturbation 0.25] [--spacing 5e-4]
        [--horizon 3] [--jobs 2] [--out out/isotropy]

Prints one markdown row per run and, per (arrangement, beta), the mean and spread of
the kink over the seeds at each phi and the largest difference between orientations.
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import statistics
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BIN = Path(os.environ.get("PDFEM_BIN", REPO / "target" / "release" / "pdfem"))
W, C, HALF = 0.05, 0.025, 0.005  # plate side, centre, crack half-length (m)
GRIP = 0.0015  # grip strip depth (m)


def mts(beta: float) -> float:
    r = math.tan(math.radians(beta))
    if r == 0:
        return 0.0
    return math.degrees(2 * math.atan((1 - math.sqrt(1 + 8 * r * r)) / (4 * r)))


def turn(x: float, y: float, a: float) -> tuple[float, float]:
    c, s = math.cos(a), math.sin(a)
    return C + x * c - y * s, C + x * s + y * c


def polygon(pts: list[tuple[float, float]], phi: float) -> str:
    v = ", ".join(f"[{x!r}, {y!r}]" for x, y in (turn(px, py, phi) for px, py in pts))
    return f'{{ type = "polygon", vertices = [{v}] }}'


def case_text(arr: str, phi_deg: float, beta_deg: float, seed: int, a: argparse.Namespace) -> str:
    phi, beta = math.radians(phi_deg), math.radians(beta_deg)
    h = W / 2
    body = polygon([(-h, -h), (h, -h), (h, h), (-h, h)], phi)
    top = polygon([(-h - 1e-3, h - GRIP), (h + 1e-3, h - GRIP), (h + 1e-3, h + 1e-3), (-h - 1e-3, h + 1e-3)], phi)
    bottom = polygon([(-h - 1e-3, -h - 1e-3), (h + 1e-3, -h - 1e-3), (h + 1e-3, -h + GRIP), (-h - 1e-3, -h + GRIP)], phi)
    # A small offset off the lattice rows, as in the quickstart (its crack at y = 25.05 mm).
    ca = turn(-HALF * math.cos(beta), -HALF * math.sin(beta) + 5e-5, phi)
    cb = turn(HALF * math.cos(beta), HALF * math.sin(beta) + 5e-5, phi)
    nx, ny = -math.sin(phi), math.cos(phi)  # the grips' pull direction
    lattice = f"spacing = {a.spacing!r}\nhorizon = {a.horizon!r}\n"
    if arr != "regular":
        lattice += f'arrangement = "{arr}"\nperturbation = {a.perturbation!r}\nseed = {seed}\n'
    bcs = ""
    for name, sign in (("top", 1.0), ("bottom", -1.0)):
        for axis, comp in (("x", nx), ("y", ny)):
            bcs += (
                f'[[bc]]\nset = "{name}"\naxis = "{axis}"\nkind = "velocity"\nvalue = {0.5 * sign * comp!r}\n'
                'ramp = { type = "linear", duration = 2.0e-5 }\n\n'
            )
    return f"""name = "isotropy"
[model]
setting = "plane-stress"
thickness = 0.005
kernel = "long-range"

[lattice]
{lattice}
[material]
youngs_modulus = 2.94e9
density = 1200.0
energy_release_rate = 352.5

[geometry]
body = {body}

[[crack]]
type = "segment"
a = [{ca[0]!r}, {ca[1]!r}]
b = [{cb[0]!r}, {cb[1]!r}]

[sets]
top = {top}
bottom = {bottom}

{bcs}[solver]
type = "explicit"
end_time = {a.end_time!r}
"""


def cracked(final: Path) -> list[tuple[float, float]]:
    with final.open() as f:
        return [(float(r["x_m"]), float(r["y_m"])) for r in csv.DictReader(f) if float(r["damage"]) >= 0.35]


def fit_slope(pts: list[tuple[float, float]]) -> float | None:
    if len(pts) < 3:
        return None
    ms = statistics.fmean(p[0] for p in pts)
    mt = statistics.fmean(p[1] for p in pts)
    sss = sum((p[0] - ms) ** 2 for p in pts)
    if sss == 0:
        return None
    return sum((p[0] - ms) * (p[1] - mt) for p in pts) / sss


def measure(pts: list[tuple[float, float]], phi_deg: float, beta_deg: float, dx: float) -> dict:
    """Kink, mean direction and lateral offset in the pre-crack's frame (tip at s = HALF)."""
    a = math.radians(phi_deg + beta_deg)
    c, s = math.cos(a), math.sin(a)
    local = []
    for x, y in pts:
        # About the pre-crack's centre (off the plate's by 0.05 mm, turned by phi).
        u = x - C + 5e-5 * math.sin(math.radians(phi_deg))
        v = y - C - 5e-5 * math.cos(math.radians(phi_deg))
        sl, tl = u * c + v * s, -u * s + v * c
        # Both tips onto the right one (the plate is point-symmetric).
        local.append((sl, tl) if sl >= 0 else (-sl, -tl))
    ahead = [(sl - HALF, tl) for sl, tl in local if sl > HALF]
    # Along the pre-crack's line, so that the damage its own cut bonds leave beside the
    # tip (up to two spacings off the line) stays out of the window.
    near = [p for p in ahead if 2 * dx <= p[0] <= 10 * dx]
    k = fit_slope(near)
    out = {"kink": None if k is None else math.degrees(math.atan(k))}
    if beta_deg == 0:
        grown = [p for p in ahead if 2 * dx <= p[0] <= 22 * dx]
        m = fit_slope(grown)
        out["direction"] = None if m is None else math.degrees(math.atan(m))
        bins: dict[int, list[float]] = {}
        for sl, tl in grown:
            bins.setdefault(int(sl / dx), []).append(tl)
        out["offset"] = max((abs(statistics.fmean(v)) / dx for v in bins.values()), default=None)
        out["growth"] = max((p[0] for p in ahead), default=0.0) / dx
    return out


def run(arr: str, phi: float, beta: float, seed: int, a: argparse.Namespace) -> dict:
    d = a.out / f"{arr}_phi{phi:g}_beta{beta:g}_seed{seed}"
    d.mkdir(parents=True, exist_ok=True)
    (d / "case.toml").write_text(case_text(arr, phi, beta, seed, a))
    t = time.time()
    r = subprocess.run(
        [str(BIN), "run", str(d / "case.toml"), "--out", str(d / "run"), "--overwrite", "--threads", "1"],
        capture_output=True, text=True,
    )
    if r.returncode != 0:
        sys.exit(f"{d}: pdfem failed:\n{r.stderr}")
    m = measure(cracked(d / "run" / "final.csv"), phi, beta, a.spacing)
    m.update(arrangement=arr, phi=phi, beta=beta, seed=seed, wall=time.time() - t)
    return m


def fmt(v: float | None, p: int = 1) -> str:
    return "–" if v is None else f"{v:.{p}f}"


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--out", type=Path, default=REPO / "out" / "isotropy")
    p.add_argument("--phis", default="0,22.5,45")
    p.add_argument("--betas", default="0,30")
    p.add_argument("--seeds", default="1,2,3,4,5")
    p.add_argument("--arrangements", default="regular,perturbed")
    p.add_argument("--perturbation", type=float, default=0.25)
    p.add_argument("--spacing", type=float, default=5e-4)
    p.add_argument("--horizon", type=float, default=3.0)
    p.add_argument("--end-time", type=float, default=6e-4)
    p.add_argument("--jobs", type=int, default=2)
    a = p.parse_args()
    phis = [float(x) for x in a.phis.split(",")]
    betas = [float(x) for x in a.betas.split(",")]
    seeds = [int(x) for x in a.seeds.split(",")]
    jobs = []
    for arr in a.arrangements.split(","):
        for beta in betas:
            for phi in phis:
                for seed in seeds if arr != "regular" else [0]:
                    jobs.append((arr, phi, beta, seed))
    with ThreadPoolExecutor(a.jobs) as ex:
        rows = list(ex.map(lambda j: run(*j, a), jobs))
    print("| arrangement | phi | beta | seed | kink (deg) | MTS | direction (deg) | offset (spacings) | growth (spacings) | wall (s) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['arrangement']} | {r['phi']:g} | {r['beta']:g} | {r['seed']} | {fmt(r['kink'])} | {mts(r['beta']):.1f} "
            f"| {fmt(r.get('direction'))} | {fmt(r.get('offset'))} | {fmt(r.get('growth'), 0)} | {r['wall']:.1f} |"
        )
    print()
    print("| arrangement | beta | phi | kink mean (deg) | spread (min–max) | seeds | mode I: worst direction, offset |")
    print("|---|---|---|---|---|---|---|")
    for arr in a.arrangements.split(","):
        for beta in betas:
            means = []
            for phi in phis:
                rs = [r for r in rows if r["arrangement"] == arr and r["beta"] == beta and r["phi"] == phi]
                ks = [r["kink"] for r in rs if r["kink"] is not None]
                mean = statistics.fmean(ks) if ks else None
                means.append(mean)
                extra = ""
                if beta == 0:
                    dirs = [abs(r["direction"]) for r in rs if r.get("direction") is not None]
                    offs = [r["offset"] for r in rs if r.get("offset") is not None]
                    extra = f"{fmt(max(dirs, default=None))}°, {fmt(max(offs, default=None))} Δ"
                spread = f"{fmt(min(ks, default=None))}–{fmt(max(ks, default=None))}"
                print(f"| {arr} | {beta:g} | {phi:g} | {fmt(mean)} | {spread} | {len(ks)} | {extra} |")
            ok = [m for m in means if m is not None]
            if len(ok) > 1:
                print(f"| {arr} | {beta:g} | all | largest difference between orientations: {max(ok) - min(ok):.1f}° | | | |")


if __name__ == "__main__":
    main()
