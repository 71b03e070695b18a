"""Mixed mode against MTS (docs/validation.md, "Kink angles against MTS").

An inclined central crack in a square PMMA plate under remote tension: the
quickstart's plate (50 mm square, a 10 mm crack, so a/W = 0.1 with a the half-length),
its top and bottom edges pulled apart (explicit dynamics, the quickstart's loading),
the crack at beta = 0 ... 75 degrees from the load-normal axis. For an infinite plate
K_II/K_I = tan(beta), and the maximum-tangential-stress (MTS) criterion gives the kink
    theta = 2 atan((1 - sqrt(1 + 8 tan^2 beta)) / (4 tan beta))
(negative: the crack turns back toward the load-normal direction). The crack
tracker's initiation angle is the direction of its cracked points between 2 and 10
spacings from each tip (a window that shrinks with the spacing).

    python3 scripts/mts_kink.py [--out out/mts] [--spacings 5e-4,2.5e-4] [--angles 0,15,30,45,60,75]

Prints one markdown row per run: beta, spacing, m, nodes, the angle at both tips, MTS,
the difference, and the wall time.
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


def mts(beta: float) -> float:
    r = math.tan(math.radians(beta))
    if r == 0:
        return 0.0
    return math.degrees(2 * math.atan((1 - math.sqrt(1 + 8 * r * r)) / (4 * r)))


def polygon(x0: float, y0: float, x1: float, y1: float, angle: float) -> str:
    """The box [x0, x1] x [y0, y1] about the plate's centre, turned by `angle` (rad)."""
    c, s = math.cos(angle), math.sin(angle)
    pts = [(0.025 + x * c - y * s, 0.025 + x * s + y * c) for x, y in [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]]
    return "{type=\"polygon\", vertices=[" + ", ".join(f"[{x!r}, {y!r}]" for x, y in pts) + "]}"


def pd_only_in(shapes: str, calibrate: bool = True) -> list[str]:
    """Overrides that make everything but `shapes` graded FEM, calibrated to match on
    the regular lattice (perturbed points have the continuum's stiffness already)."""
    return [
        f'fem.regions=[{{type="difference", base={{type="box", min=[-1.0, -1.0], max=[1.0, 1.0]}}, minus=[{shapes}]}}]',
        "fem.coarsen=true",
        *(["model.calibrate=true"] if calibrate else []),
    ]


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--out", type=Path, default=REPO / "out" / "mts")
    p.add_argument("--spacings", default="5e-4,2.5e-4")
    p.add_argument("--m", default="3")
    p.add_argument("--angles", default="0,15,30,45,60,75")
    p.add_argument("--kernel", default="long-range")
    p.add_argument("--extra", action="append", default=[], help="more --set overrides")
    p.add_argument("--implicit", action="store_true", help="quasi-static: displacement grips (0.2 mm each) in implicit load steps instead of the explicit ramp")
    p.add_argument("--graded", metavar="HX,HY", help="PD only in the box of half-widths HX, HY (m) around the crack's centre, graded FEM outside (fem.coarsen, model.calibrate): finer lattices at the cost of the crack's neighbourhood")
    p.add_argument("--rotate", type=float, default=None, metavar="PHI", help="implicit: turn the whole specimen (plate, crack, grips, PD box) by PHI degrees against the lattice; the grips then hold both components (clamped), so compare with --rotate 0")
    p.add_argument("--tip-zones", type=float, metavar="R", help="PD only in discs of R spacings about the two tips, graded FEM elsewhere; the crack behind them is a notch δ + 2Δ wide cut from the body, ending 3δ behind each tip, whose last 3δ are the pre-crack (so a/δ can be large at the cost of the tips' neighbourhoods)")
    p.add_argument("--threads", type=int, help="threads per run (default: all cores)")
    p.add_argument("--cascade", choices=["full", "default"], default="full", help="implicit: full re-solves in every cascade (as the tables were measured) or the default local patches")
    p.add_argument("--arrangement", choices=["regular", "perturbed"], default="regular", help="lattice.arrangement of the PD points")
    p.add_argument("--seeds", default="1", help="perturbed: lattice.seed of each run; with several, a row of the mean over seeds and both tips follows")
    a = p.parse_args()
    perturbed = a.arrangement == "perturbed"
    seeds = [int(x) for x in a.seeds.split(",")] if perturbed else [None]
    print("| beta (deg) | kernel | Δ (mm) | m | seed | nodes | tip 0 (deg) | tip 1 (deg) | MTS (deg) | tip 0 − MTS | wall (s) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for m in [float(x) for x in a.m.split(",")]:
        for dx in [float(x) for x in a.spacings.split(",")]:
            for beta in [float(x) for x in a.angles.split(",")]:
                angles = []
                for seed in seeds:
                    angles += run_one(a, m, dx, beta, seed)
                if len(seeds) > 1:
                    got = [t for t in angles if t is not None]
                    if got:
                        mean = sum(got) / len(got)
                        print(f"| {beta:g} | {a.kernel} | {dx * 1e3:g} | {m:g} | mean of {len(seeds)} seeds, both tips ({len(got)} tips; {min(got):.1f} to {max(got):.1f}) | | {mean:.1f} | | {mts(beta):.1f} | {mean - mts(beta):+.1f} | |")
                    sys.stdout.flush()


def run_one(a: argparse.Namespace, m: float, dx: float, beta: float, seed: int | None) -> list:
    """Runs one specimen and prints its row; returns its two tips' angles."""
    name = f"beta_{beta:g}_{a.kernel}_{dx:g}_{m:g}"
    sets = [
        f"lattice.spacing={dx}",
        f"lattice.horizon={m}",
        f'model.kernel="{a.kernel}"',
        f'crack=[{{type="centered-segment", center=[0.025, 0.025], length=0.01, angle_deg={beta}}}]',
        f"sets.top.min=[0.0, {0.05 - 3 * dx}]",
        f"sets.bottom.max=[0.05, {3 * dx}]",
        "observer=[]",
        *a.extra,
    ]
    if seed is not None:
        sets += ['lattice.arrangement="perturbed"', f"lattice.seed={seed}"]
        name += f"_perturbed_{seed}"
    phi = math.radians(a.rotate or 0.0)

    def turned(x0: float, y0: float, x1: float, y1: float) -> str:
        return polygon(x0, y0, x1, y1, phi)

    if a.rotate is not None:
        h = 0.025
        sets += [
            f"geometry.body={turned(-h, -h, h, h)}",
            f"crack.0.reference_angle_deg={a.rotate}",
            # One spacing past the edge: the turned edge is a staircase.
            f"sets={{top={turned(-h - dx, h - 3 * dx, h + dx, h + dx)}, bottom={turned(-h - dx, -h - dx, h + dx, -h + 3 * dx)}}}",
        ]
        name += f"_turned_{a.rotate:g}"
    if a.tip_zones:
        # The notch: wider than the horizon, so no bond crosses it and the
        # FEM around it needs no crack; it stops 3δ short of each tip, where
        # the pre-crack carries on sharp inside the tip's PD disc.
        delta = m * dx
        half_crack, tail = 0.005, 3 * delta
        w = delta + 2 * dx
        r_pd = a.tip_zones * dx
        if r_pd < tail + 2 * delta or r_pd < 10 * dx + 2 * delta:
            sys.exit(f"--tip-zones {a.tip_zones}: the discs must reach 2δ past the notch's end and 10Δ + 2δ ahead of the tips")
        g = math.radians(beta) + phi
        notch = polygon(-(half_crack - tail), -w / 2, half_crack - tail, w / 2, g)
        body = turned(-0.025, -0.025, 0.025, 0.025) if a.rotate is not None else '{type="box", min=[0.0, 0.0], max=[0.05, 0.05]}'
        discs = ", ".join(
            f'{{type="ball", center=[{0.025 + sgn * half_crack * math.cos(g)!r}, {0.025 + sgn * half_crack * math.sin(g)!r}], radius={r_pd!r}}}'
            for sgn in (1.0, -1.0)
        )
        sets += [f'geometry.body={{type="difference", base={body}, minus=[{notch}]}}', *pd_only_in(discs, seed is None)]
        name += f"_tips_{a.tip_zones:g}"
    if a.graded:
        hx, hy = (float(v) for v in a.graded.split(","))
        sets += pd_only_in(turned(-hx, -hy, hx, hy), seed is None)
        name += "_graded"
    if a.implicit:
        # Full re-solves in every cascade, as when docs/validation.md's
        # table was measured, or the default local patches.
        cascade = ", cascade_patch=0.0, cascade_tolerance=1e-8" if a.cascade == "full" else ""
        grip = 'bc=[{set="top", axis="y", kind="displacement", value=2e-4}, {set="bottom", axis="y", kind="displacement", value=-2e-4}]'
        if a.rotate is not None:
            ux, uy = -2e-4 * math.sin(phi), 2e-4 * math.cos(phi)
            grip = "bc=[" + ", ".join(
                f'{{set="{g}", axis="{ax}", kind="displacement", value={sign * v!r}}}'
                for g, sign in [("top", 1.0), ("bottom", -1.0)]
                for ax, v in [("x", ux), ("y", uy)]
            ) + "]"
        sets += [
            grip,
            f'solver={{type="quasi-static", mode="implicit", load_steps=20{cascade}}}',
            "output.history_every=1",
        ]
        name += "_implicit" + ("" if a.cascade == "full" else "_patch")
    d = a.out / name
    args = [str(BIN), "run", str(REPO / "examples" / "quickstart.toml"), "--quiet", "--overwrite", "--out", str(d)]
    if a.threads:
        args += ["--threads", str(a.threads)]
    for s in sets:
        args += ["--set", s]
    t0 = time.perf_counter()
    r = subprocess.run(args, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    sd = "–" if seed is None else str(seed)
    if r.returncode != 0:
        print(f"| {beta:g} | {a.kernel} | {dx * 1e3:g} | {m:g} | {sd} | error: {r.stderr.strip().splitlines()[-1]} |")
        return []
    s = json.loads((d / "summary.json").read_text())
    tips = [t["initiation_angle_deg"] for t in s["crack"]["tips"]]
    f = lambda v: "–" if v is None else f"{v:.1f}"
    diff = "–" if tips[0] is None else f"{tips[0] - mts(beta):+.1f}"
    print(f"| {beta:g} | {a.kernel} | {dx * 1e3:g} | {m:g} | {sd} | {s['nodes']} | {f(tips[0])} | {f(tips[1])} | {mts(beta):.1f} | {diff} | {wall:.1f} |")
    sys.stdout.flush()
    return tips


if __name__ == "__main__":
    main()
