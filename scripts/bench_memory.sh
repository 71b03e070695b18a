#!/bin/bash
# Memory per rank of a distributed run (docs/notes/2026-12-performance.md, "Memory per rank").
# Build first: cargo build --release --features mpi. For each lattice: one process, then
# 2 and 3 ranks of one thread each; every line gives each rank's peak RSS, node share
# and halo share. The first two lines are a 1,000-point lattice: the empty process's
# memory (the binary and Open MPI) that no split can divide.
B=${PDFEM_BIN:-target/release/pdfem}
M="mpirun --allow-run-as-root --oversubscribe --bind-to none"
for np in 1 2; do
  $M -np $np $B bench --dim 3 --points 1000 --steps 3 --threads 1 --repeat 0
done
for cfg in "2 160000 20" "3 125000 10" "2 1000000 10" "3 1000000 5" "3 3375000 3"; do
  set -- $cfg
  for np in 1 2 3; do
    $M -np $np $B bench --dim $1 --points $2 --steps $3 --threads 1 --repeat 0
  done
done
