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


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--out", type=Path, default=REPO / "out" / "mts")
    p.add_argument("--spacings", default="5e-4,2.5e-4")
    p.add_argument("--m", default="3")
    p.add_argument("--angles", default="0,15,30,45,60,75")
    p.add_argument("--kernel", default="long-range")
    p.add_argument("--extra", action="append", default=[], help="more --set overrides")
    p.add_argument("--implicit", action="store_true", help="quasi-static: displacement grips (0.2 mm each) in implicit load steps instead of the explicit ramp")
    a = p.parse_args()
    print("| beta (deg) | kernel | Δ (mm) | m | nodes | tip 0 (deg) | tip 1 (deg) | MTS (deg) | tip 0 − MTS | wall (s) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for m in [float(x) for x in a.m.split(",")]:
        for dx in [float(x) for x in a.spacings.split(",")]:
            for beta in [float(x) for x in a.angles.split(",")]:
                name = f"beta_{beta:g}_{a.kernel}_{dx:g}_{m:g}"
                d = a.out / name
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
                if a.implicit:
                    sets += [
                        'bc=[{set="top", axis="y", kind="displacement", value=2e-4}, {set="bottom", axis="y", kind="displacement", value=-2e-4}]',
                        # Full re-solves in every cascade, as when docs/validation.md's
                        # table was measured.
                        'solver={type="quasi-static", mode="implicit", load_steps=20, cascade_patch=0.0, cascade_tolerance=1e-8}',
                        "output.history_every=1",
                    ]
                    name += "_implicit"
                    d = a.out / name
                args = [str(BIN), "run", str(REPO / "examples" / "quickstart.toml"), "--quiet", "--overwrite", "--out", str(d)]
                for s in sets:
                    args += ["--set", s]
                t0 = time.perf_counter()
                r = subprocess.run(args, capture_output=True, text=True)
                wall = time.perf_counter() - t0
                if r.returncode != 0:
                    print(f"| {beta:g} | {a.kernel} | {dx * 1e3:g} | {m:g} | error: {r.stderr.strip().splitlines()[-1]} |")
                    continue
                s = json.loads((d / "summary.json").read_text())
                tips = [t["initiation_angle_deg"] for t in s["crack"]["tips"]]
                f = lambda v: "–" if v is None else f"{v:.1f}"
                diff = "–" if tips[0] is None else f"{tips[0] - mts(beta):+.1f}"
                print(f"| {beta:g} | {a.kernel} | {dx * 1e3:g} | {m:g} | {s['nodes']} | {f(tips[0])} | {f(tips[1])} | {mts(beta):.1f} | {diff} | {wall:.1f} |")
                sys.stdout.flush()


if __name__ == "__main__":
    main()
