#!/bin/bash
# Build first: cargo build --release --features mpi. Side by side, two rounds: 1 rank x 1 thread,
# 1 rank x 2 threads, 2 ranks x 1 thread.
#   scripts/bench_ranks.sh          the bond sweep: six pdfem_bench lines a round (2D 400^2, 3D 50^3)
#   scripts/bench_ranks.sh statics  Krylov statics: the solve's wall time, iterations and residual of
#                                   the 2D plate at 320,000 unknowns and the 3D block at 400,000
#   scripts/bench_ranks.sh pencils  3D 50^3 and 100^3, 2 ranks x 1 thread in slabs (2 x 1) against
#                                   pencils (1 x 2), and one process on one thread; then the peak
#                                   memory per rank of slabs and pencils on 2 and 4 ranks (--repeat 0)
#   scripts/bench_ranks.sh run      pdfem run of the 3D notched bar (PD, FEM grips, notch) on 2 ranks x
#                                   1 thread in slabs and in pencils (1 x 2) at 49,152 nodes, against one
#                                   process, two rounds: wall time, peak memory per rank, and whether
#                                   final.csv and history.csv are the one-process bytes; then the memory
#                                   at 393,216 nodes on 1, 2 and 4 ranks, slabs and pencils (M1: 1 rank
#                                   under mpirun)
B=${PDFEM_BIN:-target/release/pdfem}
M="mpirun --allow-run-as-root --oversubscribe --bind-to none"
if [ "$1" = run ]; then
  tmp=$(mktemp -d)
  # Each rank's peak resident set (KiB) in $tmp/rss.RANK.
  printf '#!/bin/bash\nexec /usr/bin/time -o %s/rss.$OMPI_COMM_WORLD_RANK -f %%M "$@"\n' "$tmp" > "$tmp/wrap"
  chmod +x "$tmp/wrap"
  bar() { # label np spacing end_time extra-args...
    local label=$1 np=$2 h=$3 t=$4; shift 4
    rm -rf "$tmp/out" "$tmp"/rss.*
    local args="run examples/notched_bar_3d.toml --set lattice.spacing=$h --set solver.end_time=$t --threads 1 --quiet --out $tmp/out"
    if [ "$np" = 0 ]; then
      /usr/bin/time -o "$tmp/rss.0" -f %M $B $args "$@" >/dev/null 2>&1 || { echo "$label: failed"; return; }
    else
      $M -np $np "$tmp/wrap" $B $args "$@" >/dev/null 2>&1 || { echo "$label: failed"; return; }
    fi
    local same=""
    if [ -f "$tmp/one/final.csv" ]; then
      cmp -s "$tmp/one/final.csv" "$tmp/out/final.csv" && cmp -s "$tmp/one/history.csv" "$tmp/out/history.csv" \
        && same=" same-bytes-as-one-process" || same=" DIFFERENT-from-one-process"
    fi
    local rss=$(for f in $(ls "$tmp"/rss.* | sort -t. -k2 -n); do awk '{printf "%.1f ", $1/1024}' "$f"; done)
    python3 -c "import json; d=json.load(open('$tmp/out/summary.json')); print('$label', 'nodes=%d' % d['nodes'], 'steps=%d' % d['steps'], 'wall_s=%.2f' % d['wall_s'], end=' ')"
    echo "peak_rss_mib=[ ${rss}]$same"
  }
  for round in 1 2; do
    rm -rf "$tmp/one"
    bar "49k 1x1" 0 2.5e-4 6e-5
    cp -r "$tmp/out" "$tmp/one"
    bar "49k slabs 2x1" 2 2.5e-4 6e-5
    bar "49k pencils 1x2" 2 2.5e-4 6e-5 --pencils 2
  done
  rm -rf "$tmp/one"
  # The memory per rank is compared with one rank under mpirun (M1), which maps what
  # every rank maps of Open MPI; the plain process maps about 10 MiB less.
  bar "393k 1x1" 0 1.25e-4 2e-6
  cp -r "$tmp/out" "$tmp/one"
  bar "393k 1 rank" 1 1.25e-4 2e-6
  bar "393k slabs 2" 2 1.25e-4 2e-6
  bar "393k pencils 1x2" 2 1.25e-4 2e-6 --pencils 2
  bar "393k slabs 4" 4 1.25e-4 2e-6
  bar "393k pencils 2x2" 4 1.25e-4 2e-6 --pencils 2
  rm -rf "$tmp"
  exit 0
fi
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
