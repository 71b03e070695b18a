#!/usr/bin/env bash
# Cost of implicit quasi-static fracture against the lattice size (docs/notes/2026-12-performance.md):
# the hole plate of examples/hole_plate_implicit.toml to failure at Δ = 1 mm down to
# 0.1 mm (2,400 to 240,000 nodes: two decades; its 0.5 mm grips hold no node at 2 mm),
# Krylov at every size and direct up to 0.2 mm (62,500 nodes; a factorisation per
# whole-model solve grows too fast beyond), then ADR steps at 0.5 mm beside them.
# usage: scripts/implicit_scaling.sh [OUT]
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -q
out=${1:-out/implicit_scaling}
echo "| spacing (mm) | nodes | solver | solves | local relaxations | broken bonds | peak (N) | wall (s) |"
echo "|---|---|---|---|---|---|---|---|"
row() { # spacing, label, case, sets...
  local dx=$1 label=$2 case=$3
  shift 3
  local dir="$out/${label}_$dx"
  # Grips one spacing deep at every size (the example's are 0.5 mm).
  local edge
  edge=$(python3 -c "print(0.025 - $dx * 1e-3)")
  ./target/release/pdfem run "$case" --quiet --overwrite --out "$dir" --set "lattice.spacing=${dx}e-3" \
    --set "sets.top={type=\"box\", min=[-0.025, $edge], max=[0.025, 0.025]}" \
    --set "sets.bottom={type=\"box\", min=[-0.025, -0.025], max=[0.025, -$edge]}" "$@" >/dev/null
  python3 - "$dir/summary.json" "$dx" "$label" <<'P'
import json, sys
s = json.load(open(sys.argv[1]))
solves = s.get("solves", s.get("adr_iterations", "–"))
local = s.get("local_relaxations", "–")
print(f"| {sys.argv[2]} | {s['nodes']} | {sys.argv[3]} | {solves} | {local} | {s['broken_bonds']} | {s['observers']['top']['peak_N']:.1f} | {s['wall_s']:.2f} |")
P
}
for dx in 1 0.5 0.3125 0.25 0.2 0.125 0.1; do
  row $dx krylov examples/hole_plate_implicit.toml
  case $dx in 0.125 | 0.1) ;; *) row $dx direct examples/hole_plate_implicit.toml --set 'solver.method="direct"' ;; esac
done
row 0.5 adr-stepped examples/hole_plate_stepped.toml
