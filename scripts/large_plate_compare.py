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
        [--set KEY=VALUE ...]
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


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=float, default=0.5)
    ap.add_argument("--strip", type=float, default=0.015)
    ap.add_argument("--steps", type=int, default=130)
    ap.add_argument("--top", type=float, default=1.3e-5)
    ap.add_argument("--out", default="/tmp/pdfem-large-plate")
    ap.add_argument("--only", choices=["adaptive", "fixed"])
    ap.add_argument("--set", action="append", default=[], help="KEY=VALUE for both runs")
    a = ap.parse_args()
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
