#!/usr/bin/env python3
"""Adaptive coupling on graded FEM against the full-lattice coupled layout
(docs/validation.md, "Adaptive coupling"): the large plate of
examples/large_plate_adaptive.toml scaled to SIZE (m), run twice at the same load
steps: adaptive + graded (the example), and the fixed layout a user would build
today: a PD strip |y| <= STRIP around the crack plane across the plate, one-cell FEM
everywhere else. Prints the first-break load step, the peak reaction, the crack path
distance between the runs, the unknowns and the wall times.

    PDFEM_BIN=target/release/pdfem scripts/large_plate_compare.py \\
        [--size 0.5] [--strip 0.015] [--steps 130] [--top 1.3e-5] [--only adaptive|fixed] \\
        [--side-by-side] [--set KEY=VALUE ...]

With --side-by-side the two runs share the machine for the whole measurement, one
thread each: the fixed layout once, the adaptive run again and again while it lasts,
so that the adaptive samples tile the same minutes and a drift of the machine's speed
slows both alike. The wall ratio is the fixed run's wall over the adaptive runs' mean.
"""
import argparse
import csv
import json
import os
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)
from compare_paths import damaged, farthest  # noqa: E402


def case_text(size, strip, steps, top, adaptive):
    text = open(os.path.join(ROOT, "examples/large_plate_adaptive.toml")).read()
    h = size / 2
    text = text.replace('min = [-0.5, -0.5], max = [0.5, 0.5]', f'min = [{-h}, {-h}], max = [{h}, {h}]')
    text = text.replace('top = { type = "box", min = [-0.5, 0.499], max = [0.5, 0.5] }',
                        f'top = {{ type = "box", min = [{-h}, {h - 0.001}], max = [{h}, {h}] }}')
    text = text.replace('bottom = { type = "box", min = [-0.5, -0.5], max = [0.5, -0.499] }',
                        f'bottom = {{ type = "box", min = [{-h}, {-h}], max = [{h}, {-h + 0.001}] }}')
    text = text.replace("value = 2.6e-5 ", f"value = {top} ").replace("value = -2.6e-5", f"value = {-top}")
    text = text.replace("load_steps = 130 ", f"load_steps = {steps} ")
    if not adaptive:
        start = text.index("[fem]")
        end = text.index("[[crack]]")
        fixed = ("[fem]\nregions = [\n"
                 f"  {{ type = \"box\", min = [{-h}, {strip}], max = [{h}, {h}] }},\n"
                 f"  {{ type = \"box\", min = [{-h}, {-h}], max = [{h}, {-strip}] }},\n]\n\n")
        text = text[:start] + fixed + text[end:]
        text = text.replace('name = "large_plate_adaptive"', 'name = "large_plate_fixed"')
    return text


def run(name, text, out, sets=()):
    os.makedirs(out, exist_ok=True)
    path = os.path.join(out, f"{name}.toml")
    open(path, "w").write(text)
    binary = os.environ.get("PDFEM_BIN", os.path.join(ROOT, "target/release/pdfem"))
    t0 = time.time()
    cmd = [binary, "run", path, "--out", os.path.join(out, name), "--overwrite", "--quiet"]
    for kv in sets:
        cmd += ["--set", kv]
    subprocess.run(cmd, check=True)
    wall = time.time() - t0
    s = json.load(open(os.path.join(out, name, "summary.json")))
    rows = list(csv.DictReader(open(os.path.join(out, name, "history.csv"))))
    first = next((r for r in rows if float(r["broken_bonds"]) > 0), None)
    return s, rows, first, wall


def side_by_side(a):
    binary = os.environ.get("PDFEM_BIN", os.path.join(ROOT, "target/release/pdfem"))
    os.makedirs(a.out, exist_ok=True)
    cmds = {}
    for kind in ("adaptive", "fixed"):
        path = os.path.join(a.out, f"{kind}.toml")
        open(path, "w").write(case_text(a.size, a.strip, a.steps, a.top, kind == "adaptive"))
        cmds[kind] = [binary, "run", path, "--out", os.path.join(a.out, kind), "--overwrite",
                      "--quiet", "--threads", "1"] + [x for kv in a.set for x in ("--set", kv)]
    t0 = time.time()
    fixed = subprocess.Popen(cmds["fixed"])
    walls = []
    while fixed.poll() is None:
        t = time.time()
        subprocess.run(cmds["adaptive"], check=True)
        if fixed.poll() is None:  # a sample that ends after the fixed run is not side by side
            walls.append(time.time() - t)
            print(f"adaptive run {len(walls)}: {walls[-1]:.1f} s", flush=True)
    if fixed.returncode != 0:
        raise SystemExit(f"the fixed run failed ({fixed.returncode})")
    wall = time.time() - t0
    if not walls:
        print(f"fixed: {wall:.1f} s, shorter than one adaptive run: nothing to compare side by side")
        return 1
    mean = sum(walls) / len(walls)
    print(f"fixed: {wall:.1f} s; adaptive: mean {mean:.1f} s over {len(walls)} runs "
          f"({min(walls):.1f}-{max(walls):.1f} s); wall ratio {wall / mean:.2f}")
    return 0


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=float, default=0.5)
    ap.add_argument("--strip", type=float, default=0.015)
    ap.add_argument("--steps", type=int, default=130)
    ap.add_argument("--top", type=float, default=1.3e-5)
    ap.add_argument("--out", default="/tmp/pdfem-large-plate")
    ap.add_argument("--only", choices=["adaptive", "fixed"])
    ap.add_argument("--set", action="append", default=[], help="KEY=VALUE for both runs")
    ap.add_argument("--side-by-side", action="store_true",
                    help="one thread each, the adaptive run repeated while the fixed one lasts")
    a = ap.parse_args()
    if a.side_by_side:
        return side_by_side(a)
    res = {}
    for kind in ("adaptive", "fixed"):
        if a.only and a.only != kind:
            continue
        s, rows, first, wall = run(kind, case_text(a.size, a.strip, a.steps, a.top, kind == "adaptive"),
                                   a.out, a.set)
        peak = s["observers"]["top"]["peak_N"]
        onset = (int(float(first["step"])), float(first["load_factor"])) if first else None
        unknowns = s["nodes"]
        ad = s.get("adaptive") or {}
        res[kind] = (peak, onset, wall)
        print(f"{kind}: peak {peak:.1f} N, first break at step {onset}, wall {wall:.1f} s, "
              f"unknowns {unknowns} at the end, at onset {ad.get('unknowns_at_onset')}, "
              f"lattice {ad.get('lattice_nodes', unknowns)}, PD share {ad.get('pd_share_final')}")
    if len(res) == 2:
        pa, _ = damaged(os.path.join(a.out, "adaptive"), 0.0)
        pf, dx = damaged(os.path.join(a.out, "fixed"), 0.0)
        print(f"peak ratio {res['adaptive'][0] / res['fixed'][0]:.5f}; wall ratio "
              f"{res['fixed'][2] / res['adaptive'][2]:.2f}; path: adaptive -> fixed "
              f"{farthest(pa, pf) / dx:.2f} spacings, fixed -> adaptive {farthest(pf, pa) / dx:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
