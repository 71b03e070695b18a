#!/usr/bin/env bash
# Reruns the figures of docs/performance.md that one machine gives in a quarter of an
# hour: the explicit bond loop in f64 and in f32 (`model.precision`; pdfem and, with
# --lammps, LAMMPS's PERI package on the same lattice, alternating), the LPS step, linear statics, implicit against ADR load
# steps and the memory of a 10-million-point lattice. Nothing else should run meanwhile.
#
#   scripts/performance.sh [BIN] [--lammps]      # BIN: a pdfem binary (default target/release/pdfem)
#
# Every pdfem figure is the best of 3 timed repetitions after a warm-up (`--repeat 3`);
# LAMMPS figures are single runs (scripts/lammps/lammps_pmb.sh installs Debian's LAMMPS).
set -euo pipefail
cd "$(dirname "$0")/.."
bin=target/release/pdfem lammps=0
for a in "$@"; do
  case $a in
    --lammps) lammps=1 ;;
    *) bin=$a ;;
  esac
done
bin=$(realpath "$bin")
say() { printf '\n== %s\n' "$*"; }

lscpu | grep -E 'Model name|^CPU\(s\)|Flags' | sed 's/\(Flags:\).*\(avx2\).*/\1 … \2 …/' | head -3
grep -q avx512f /proc/cpuinfo && echo "AVX-512: yes" || echo "AVX-512: no"

for round in 1 2; do
  for t in 1 2; do
    say "round $round: 2D 400 x 400, 200 steps, $t thread(s)"
    "$bin" bench --dim 2 --points 160000 --steps 200 --threads "$t" --repeat 3
    "$bin" bench --dim 2 --points 160000 --steps 200 --threads "$t" --repeat 3 --precision f32
    if [ $lammps = 1 ]; then
      say "round $round: LAMMPS 2D, $t rank(s)"
      scripts/lammps/lammps_pmb.sh 400 --dim 2 --steps 200 --contact 0 --np "$t" | tail -3
    fi
    say "round $round: 3D 50^3, 100 steps, $t thread(s)"
    "$bin" bench --dim 3 --points 125000 --steps 100 --threads "$t" --repeat 3
    "$bin" bench --dim 3 --points 125000 --steps 100 --threads "$t" --repeat 3 --precision f32
    if [ $lammps = 1 ]; then
      say "round $round: LAMMPS 3D, $t rank(s)"
      scripts/lammps/lammps_pmb.sh 50 --dim 3 --steps 100 --contact 0 --np "$t" | tail -3
    fi
  done
done

say "LPS against bond-based, 3D 50^3, 100 steps, 2 threads"
"$bin" bench --dim 3 --points 125000 --steps 100 --threads 2 --repeat 3 --formulation lps
"$bin" bench --dim 3 --points 125000 --steps 100 --threads 2 --repeat 3

say "statics: the paper's example 1"
"$bin" bench --mode direct --side 100 --threads 2
"$bin" bench --mode krylov --side 1000 --threads 2
"$bin" bench --mode adr --side 100 --threads 2

say "quasi-static: implicit load steps against ADR load steps (the hole plate to failure)"
for c in hole_plate_implicit hole_plate_stepped; do
  out=$(mktemp -d)
  /usr/bin/time -f "$c: %e s wall, %M KiB peak" "$bin" run "examples/$c.toml" --out "$out/run" --threads 2 --quiet
  rm -rf "$out"
done

say "memory: 2D, 10 million points, 20 steps"
"$bin" bench --dim 2 --points 10000000 --steps 20 --repeat 0
