#!/bin/bash
# Build first: cargo build --release --features mpi. Prints six pdfem_bench lines a round, two rounds.
# Side by side: 1 rank x 1 thread, 1 rank x 2 threads, 2 ranks x 1 thread; 2D 400^2 and 3D 50^3.
B=${PDFEM_BIN:-target/release/pdfem}
M="mpirun --allow-run-as-root --oversubscribe --bind-to none"
for round in 1 2; do
for cfg in "2 160000 200" "3 125000 100"; do
  set -- $cfg
  $B bench --dim $1 --points $2 --steps $3 --threads 1 --repeat 3
  $B bench --dim $1 --points $2 --steps $3 --threads 2 --repeat 3
  $M -np 2 $B bench --dim $1 --points $2 --steps $3 --threads 1 --repeat 3
done
done
