#!/usr/bin/env python3
"""Compares the crack paths of two runs of the same lattice: every damaged point of
each run against the nearest damaged point of the other (docs/validation.md,
"Adaptive coupling").

    scripts/compare_paths.py RUN_A RUN_B [--threshold 0.0]

RUN_A and RUN_B are output folders (their final.csv). Prints the number of damaged
points of each, and the largest distance from a damaged point of one run to the
nearest damaged point of the other, in metres and in spacings."""
import argparse
import csv
import math
import sys


def damaged(folder, threshold):
    pts = []
    with open(f"{folder}/final.csv") as f:
        rows = list(csv.DictReader(f))
    axes = [k for k in ("x_m", "y_m", "z_m") if k in rows[0]]
    for r in rows:
        if float(r["damage"]) > threshold:
            pts.append(tuple(float(r[a]) for a in axes))
    xs = sorted({float(r[axes[0]]) for r in rows})
    spacing = min(b - a for a, b in zip(xs, xs[1:]) if b - a > 1e-12)
    return pts, spacing


def farthest(a, b):
    """Largest distance from a point of `a` to its nearest point of `b` (grid hash)."""
    if not a:
        return 0.0
    if not b:
        return math.inf
    cell = 1e-3
    grid = {}
    for p in b:
        grid.setdefault(tuple(int(math.floor(c / cell)) for c in p), []).append(p)
    worst = 0.0
    for p in a:
        key = tuple(int(math.floor(c / cell)) for c in p)
        best = math.inf
        r = 0
        while best == math.inf or (r - 1) * cell < best:
            for off in _shell(len(p), r):
                for q in grid.get(tuple(k + o for k, o in zip(key, off)), ()):
                    best = min(best, math.dist(p, q))
            r += 1
            if r > 10000:
                break
        worst = max(worst, best)
    return worst


def _shell(dim, r):
    import itertools
    for off in itertools.product(range(-r, r + 1), repeat=dim):
        if max(abs(o) for o in off) == r:
            yield off


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("--threshold", type=float, default=0.0)
    args = ap.parse_args()
    pa, dx = damaged(args.a, args.threshold)
    pb, _ = damaged(args.b, args.threshold)
    ab, ba = farthest(pa, pb), farthest(pb, pa)
    print(f"damaged points: {len(pa)} ({args.a}), {len(pb)} ({args.b}); spacing {dx:.4e} m")
    print(f"farthest from the other run: {ab:.4e} m = {ab / dx:.2f} spacings ({args.a} -> {args.b}), "
          f"{ba:.4e} m = {ba / dx:.2f} spacings ({args.b} -> {args.a})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
