#!/usr/bin/env bash
# The DLSP crack-angle sweep of docs/validation.md: alpha = 0, 15, 30, 45, 62.5 deg.
# usage: scripts/dlsp_sweep.sh [OUT] [EXAMPLE]; EXAMPLE = dlsp (default: pure PD at
# 1 mm, s0 from K_IC at delta = 3 mm) or dlsp_coupled (the paper's layout: 2 mm with
# an FEM layer, s0 from K_IC at delta = 6 mm).
# A third argument `implicit` solves it as the quasi-static problem it is: the loaded
# corners displaced by ±0.3 mm in implicit load steps (solver.mode = "implicit"), the
# initiation "time" then being the load factor.
# Further arguments are `--set` overrides for every run, e.g.
#   scripts/dlsp_sweep.sh out/dlsp_p dlsp explicit 'lattice.arrangement="perturbed"' lattice.seed=2
# Prints one table row per alpha: initiation step, time, angle at both tips, the MTS
# angle for the infinite-plate mode mix K_II/K_I = tan(alpha), and the wall time.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -q
out=${1:-out/dlsp}
example=${2:-dlsp}
extra=()
if [ "${3:-}" = implicit ]; then
  extra=(--set 'bc=[{set="upper_corner", axis="all", kind="displacement", value=3e-4}, {set="lower_corner", axis="all", kind="displacement", value=-3e-4}]'
         --set 'solver={type="quasi-static", mode="implicit", load_steps=10}')
fi
for s in "${@:4}"; do
  extra+=(--set "$s")
done
echo "| alpha (deg) | initiation step | initiation time (ms) | angle tip 0 (deg) | angle tip 1 (deg) | MTS, infinite plate (deg) | symmetry (mm) | wall (s) |"
echo "|---|---|---|---|---|---|---|---|"
for a in 0 15 30 45 62.5; do
  dir="$out/alpha_$a"
  t0=$(date +%s.%N)
  ./target/release/pdfem run "examples/$example.toml" --quiet --out "$dir" --set "crack.0.angle_deg=$a" --overwrite "${extra[@]}" >/dev/null
  t1=$(date +%s.%N)
  python3 - "$dir/summary.json" "$a" "$t0" "$t1" <<'P'
import json, math, sys
s = json.load(open(sys.argv[1])); a = float(sys.argv[2]); wall = float(sys.argv[4]) - float(sys.argv[3])
c = s["crack"]
r = math.tan(math.radians(a))
mts = 0.0 if r == 0 else math.degrees(2 * math.atan((1 - math.sqrt(1 + 8 * r * r)) / (4 * r)))
ang = [t["initiation_angle_deg"] for t in c["tips"]]
f = lambda v: "–" if v is None else f"{v:.1f}"
sym = c["symmetry_max_distance_m"]
t = c['initiation_time_s']
t = '–' if t is None else (f"{t:.4f}" if s["solver"] == "quasi-static" else f"{1e3 * t:.3f}")
print(f"| {a:g} | {c['initiation_step']} | {t} | {f(ang[0])} | {f(ang[1])} | {mts:.1f} | {'–' if sym is None else f'{1e3*sym:.1f}'} | {wall:.1f} |")
P
done
