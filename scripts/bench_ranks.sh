#!/bin/bash
# Build first: cargo build --release --features mpi. Side by side, two rounds: 1 rank x 1 thread,
# 1 rank x 2 threads, 2 ranks x 1 thread.
#   scripts/bench_ranks.sh          the bond sweep: six pdfem_bench lines a round (2D 400^2, 3D 50^3)
#   scripts/bench_ranks.sh statics  Krylov statics: the solve's wall time, iterations and residual of
#                                   the 2D plate at 320,000 unknowns and the 3D block at 400,000
#   scripts/bench_ranks.sh pencils  3D 50^3 and 100^3, 2 ranks x 1 thread in slabs (2 x 1) against
#                                   pencils (1 x 2), and one process on one thread; then the peak
#                                   memory per rank of slabs and pencils on 2 and 4 ranks (--repeat 0)
B=${PDFEM_BIN:-target/release/pdfem}
M="mpirun --allow-run-as-root --oversubscribe --bind-to none"
if [ "$1" = pencils ]; then
  for round in 1 2; do
    for cfg in "125000 100" "1000000 12"; do
      set -- $cfg
      $B bench --dim 3 --points $1 --steps $2 --threads 1 --repeat 3
      $M -np 2 $B bench --dim 3 --points $1 --steps $2 --threads 1 --repeat 3
      $M -np 2 $B bench --dim 3 --points $1 --steps $2 --threads 1 --repeat 3 --pencils 2
    done
  done
  m="bench --dim 3 --points 1000000 --steps 5 --threads 1 --repeat 0"
  $B $m
  for np in 2 4; do
    $M -np $np $B $m
    $M -np $np $B $m --pencils 2
  done
  exit 0
fi
if [ "$1" = statics ]; then
  out=$(mktemp -d)
  solve() { # layout-name command...
    local name=$1; shift
    rm -rf "$out/r"
    "$@" --out "$out/r" --quiet >/dev/null 2>&1 || { echo "$name: failed"; return; }
    python3 -c "import json,sys; d=json.load(open('$out/r/summary.json')); print('$name', 'solve_wall_s=%.3f' % d['solve_wall_s'], 'iterations=%d' % d['iterations'], 'relative_residual=%.2e' % d['relative_residual'])"
  }
  for round in 1 2; do
    for cfg in "plate_tension lattice.spacing=0.0025" "block_tension_3d lattice.spacing=5e-4"; do
      set -- $cfg
      args="run examples/$1.toml --set solver.method=\"krylov\" --set $2"
      solve "$1 1x1" $B $args --threads 1
      solve "$1 1x2" $B $args --threads 2
      solve "$1 2x1" $M -np 2 $B $args --threads 1
    done
  done
  rm -rf "$out"
  exit 0
fi
for round in 1 2; do
for cfg in "2 160000 200" "3 125000 100"; do
  set -- $cfg
  $B bench --dim $1 --points $2 --steps $3 --threads 1 --repeat 3
  $B bench --dim $1 --points $2 --steps $3 --threads 2 --repeat 3
  $M -np 2 $B bench --dim $1 --points $2 --steps $3 --threads 1 --repeat 3
done
done
